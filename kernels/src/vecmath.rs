//! Vectorised elementwise maths: `exp`, `erf`, GELU (erf form), SiLU, and their derivatives, each with a
//! plain reference twin (`*_reference`, on `f64` std functions where std has them).
//!
//! Algorithms (the tests measure the bounds stated here over dense sweeps of the input range):
//! - `exp`: Cephes-style range reduction `x = n ln2 + r`, `|r| <= ln2 / 2`, degree-7 polynomial, then
//!   `2^n` applied with one rounding (`Simd::mul_pow2`: `vscalefps` on AVX-512, two exact power-of-two
//!   factors elsewhere, same bits) so results from 2^-149 to f32::MAX come out right.
//!   Relative error <= 2 ulp (2.4e-7) where the result is normal; results underflow to 0 below about
//!   -103.97 and overflow to inf above 88.72, like the exact values.
//! - `exp2` (attention's softmax, which works in base 2 so the scale folds into the scores): `x = n + f`,
//!   `|f| <= 1/2`, `n` rounded with the 1.5 * 2^23 shift (two adds instead of a rounding instruction),
//!   degree-5 near-minimax polynomial (truncation 9.2e-8 relative), `2^n` applied as for `exp`.
//!   Relative error <= 3 ulp where the result is normal; exactly 0 at and below -150, inf above 128.
//!   The softmax's variant (`exp2_softmax_with`, for `x <= 126`) applies `2^n` by one multiply and is
//!   exactly 0 at and below -127, with the same bound where the result is at least 2^-126.
//! - `erf`: Taylor series to `x^15` for `|x| < 0.8` (relative error <= 3 ulp there), Abramowitz-Stegun
//!   7.1.26 beyond (1.5e-7 in exact arithmetic). Absolute error <= 3e-7 everywhere (measured 2.2e-7).
//! - `tanh`: the odd 13/6 rational fit of Eigen and MLAS, the argument clamped to +-9 (as MLAS does; the
//!   fit rounds to +-1 there). Error <= 1e-7 absolute plus 6 ulp relative everywhere.
//! - `gelu(x) = x/2 (1 + erf(x / sqrt 2))`; `gelu_tanh(x) = x/2 (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3)))`,
//!   computed as `x / (1 + e^{-2u})` so its derivative takes the forward's one exponential and stays
//!   accurate where `tanh u` is near +-1; `silu(x) = x / (1 + exp(-x))`. Derivative kernels take
//!   the upstream gradient: `dx = dy * f'(x)`.
//!
//! The `*_v` functions are the vector bodies shared with softmax, norms, attention and the elementwise
//! kernels ([`crate::elementwise`]).

use crate::isa::{self, Isa};
use crate::simd::{dispatch, Simd, SimdOp};

const LOG2_E: f32 = std::f32::consts::LOG2_E;
/// ln 2 split so `n * LN2_HI` is exact for the `n` that occur.
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
/// Taylor coefficients of `exp(r) - 1 - r` over `r^2`: 1/2!, 1/3!, ... 1/7!.
const EXP_POLY: [f32; 6] = [1.0 / 5040.0, 1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5];
/// Clamp of the argument: below it the result is 0 (under 2^-150), above it `2^128 > f32::MAX`.
const EXP_MIN: f32 = -104.5;
const EXP_MAX: f32 = 88.8;

/// `e^x` per lane.
#[inline(always)]
pub(crate) unsafe fn exp_v<S: Simd>(x: S::V) -> S::V {
    // max/min put `x` second so NaN propagates.
    let x = S::min(S::splat(EXP_MAX), S::max(S::splat(EXP_MIN), x));
    let n = S::round(S::mul(x, S::splat(LOG2_E)));
    let r = S::fma(n, S::splat(-LN2_LO), S::fma(n, S::splat(-LN2_HI), x));
    let mut p = S::splat(EXP_POLY[0]);
    for &c in &EXP_POLY[1..] {
        p = S::fma(p, r, S::splat(c));
    }
    let y = S::add(S::fma(p, S::mul(r, r), r), S::splat(1.0));
    // n in [-150, 128], y in [0.7, 1.42].
    S::mul_pow2(y, n)
}

/// Adding then subtracting it rounds an `|x| < 2^22` to an integer (round to nearest even).
const ROUND_SHIFT: f32 = 12_582_912.0;
/// `2^f` on `[-1/2, 1/2]`: near-minimax (relative) degree-5 coefficients of `f^1..f^5`, highest first
/// (`f^0` is exactly 1, so `2^-150 * 1` rounds to 0 at the lower clamp).
/// The last is near, not equal to, ln 2: the fit trades it against the other terms.
#[allow(clippy::approx_constant)]
const EXP2_POLY: [f32; 5] = [0.001_326_473_2, 0.009_671_505, 0.055_507_336, 0.240_222_42, 0.693_147];
/// Clamp of the `exp2` argument: the `n` range of `Simd::mul_pow2`.
const EXP2_MIN: f32 = -150.0;
const EXP2_MAX: f32 = 128.0;

/// `2^x` per lane, cheaper than `exp_v` (see the module header).
#[inline(always)]
pub(crate) unsafe fn exp2_v<S: Simd>(x: S::V) -> S::V {
    let (n, f) = split_nearest_v::<S>(S::max(S::splat(EXP2_MIN), S::min(S::splat(EXP2_MAX), x)));
    S::mul_pow2(exp2_fraction_v::<S>(f), n)
}

/// `2^f` for `|f| <= 1/2` (in `[0.7, 1.42]`).
#[inline(always)]
unsafe fn exp2_fraction_v<S: Simd>(f: S::V) -> S::V {
    let mut p = S::splat(EXP2_POLY[0]);
    for &c in &EXP2_POLY[1..] {
        p = S::fma(p, f, S::splat(c));
    }
    S::fma(p, f, S::splat(1.0))
}

/// `x = n + f` with `n` the nearest integer (ties to even) and `|f| <= 1/2`, for `|x| < 2^22`.
#[inline(always)]
unsafe fn split_nearest_v<S: Simd>(x: S::V) -> (S::V, S::V) {
    let n = S::sub(S::add(x, S::splat(ROUND_SHIFT)), S::splat(ROUND_SHIFT));
    (n, S::sub(x, n))
}

/// Lower clamp of [`exp2_softmax_v`]: `n = -127`, where [`Simd::mul_pow2_or_zero`] gives 0.
const EXP2_SOFTMAX_MIN: f32 = -127.0;

/// `2^x` for attention's softmax, whose arguments (scores minus their running max, or minus their
/// log-sum-exp) are never positive: valid for `x <= 126` (or NaN), with the bound of [`exp2_v`] where the
/// result is at least 2^-126, and exactly 0 at and below -127 (-inf included, which masked keys rely on);
/// between, 0 or the subnormal. One multiply applies `2^n` instead of [`Simd::mul_pow2`]'s two powers
/// (AVX2: 13 vector operations per call instead of 20; the forward took 0.975 of the time on Zen 3, the
/// median of 12 alternating runs at L = 2048).
#[inline(always)]
pub(crate) unsafe fn exp2_softmax_v<S: Simd>(x: S::V) -> S::V {
    let (n, f) = split_nearest_v::<S>(S::max(S::splat(EXP2_SOFTMAX_MIN), x));
    S::mul_pow2_or_zero(exp2_fraction_v::<S>(f), n)
}

/// `2/sqrt(pi) * (-1)^k / (k! (2k+1))`, k = 0..=7: the Taylor series of erf in `x^2`.
const ERF_TAYLOR: [f32; 8] = [
    std::f32::consts::FRAC_2_SQRT_PI,
    -0.376_126_4,
    0.112_837_92,
    -0.026_866_17,
    0.005_223_978,
    -0.000_854_832_7,
    0.000_120_553_33,
    -0.000_014_925_65,
];
/// Below this `|x|` the series is used (its truncation error there is < 4e-8).
const ERF_SERIES_MAX: f32 = 0.8;
/// Abramowitz-Stegun 7.1.26: `erf x = 1 - t (a1 + t (a2 + ...)) e^{-x^2}`, `t = 1 / (1 + p x)`.
const ERF_AS_P: f32 = 0.327_591_1;
const ERF_AS_A: [f32; 5] = [0.254_829_6, -0.284_496_74, 1.421_413_7, -1.453_152, 1.061_405_4];

/// `erf(x)` per lane.
#[inline(always)]
pub(crate) unsafe fn erf_v<S: Simd>(x: S::V) -> S::V {
    let x2 = S::mul(x, x);
    let mut series = S::splat(ERF_TAYLOR[7]);
    for &c in ERF_TAYLOR[..7].iter().rev() {
        series = S::fma(series, x2, S::splat(c));
    }
    let small = S::mul(series, x);
    let ax = S::abs(x);
    let t = S::div(S::splat(1.0), S::fma(S::splat(ERF_AS_P), ax, S::splat(1.0)));
    let mut poly = S::splat(ERF_AS_A[4]);
    for &c in ERF_AS_A[..4].iter().rev() {
        poly = S::fma(poly, t, S::splat(c));
    }
    poly = S::mul(poly, t);
    let tail = S::mul(poly, exp_v::<S>(S::sub(S::splat(0.0), x2)));
    let large = S::copysign(S::sub(S::splat(1.0), tail), x);
    S::select(S::lt(ax, S::splat(ERF_SERIES_MAX)), small, large)
}

/// `1 / (1 + e^-x)` per lane.
#[inline(always)]
pub(crate) unsafe fn sigmoid_v<S: Simd>(x: S::V) -> S::V {
    S::div(S::splat(1.0), S::add(S::splat(1.0), exp_v::<S>(S::sub(S::splat(0.0), x))))
}

/// At this `|x|` the rational fit of `tanh` rounds to +-1; the argument is clamped to it.
const TANH_CLAMP: f32 = 9.0;
/// Numerator of the `tanh` fit (odd: these times `x^13, x^11, .., x`), highest first.
const TANH_NUM: [f32; 7] = [
    -2.760_768_5e-16,
    2.000_188e-13,
    -8.604_672e-11,
    5.122_297e-8,
    1.485_722_4e-5,
    6.372_619_3e-4,
    4.893_524_6e-3,
];
/// Denominator of the `tanh` fit (even: `x^6, x^4, x^2, 1`), highest first.
const TANH_DEN: [f32; 4] = [1.198_258_4e-6, 1.185_347_1e-4, 2.268_434_6e-3, 4.893_525e-3];

/// `tanh(x)` per lane (see the module header).
#[inline(always)]
pub(crate) unsafe fn tanh_v<S: Simd>(x: S::V) -> S::V {
    // max/min put `x` second so NaN propagates.
    let x = S::min(S::splat(TANH_CLAMP), S::max(S::splat(-TANH_CLAMP), x));
    let x2 = S::mul(x, x);
    let mut num = S::splat(TANH_NUM[0]);
    for &c in &TANH_NUM[1..] {
        num = S::fma(num, x2, S::splat(c));
    }
    let mut den = S::splat(TANH_DEN[0]);
    for &c in &TANH_DEN[1..] {
        den = S::fma(den, x2, S::splat(c));
    }
    S::div(S::mul(num, x), den)
}

/// `sqrt(2 / pi)` and the cubic coefficient of the tanh form of GELU.
pub(crate) const SQRT_2_OVER_PI: f32 = 0.797_884_6;
pub(crate) const GELU_CUBIC: f32 = 0.044_715;

/// `x/2 (1 + tanh(u))`, `u = sqrt(2/pi) (x + 0.044715 x^3)`, per lane, as `x s` with `s = (1 + tanh u)/2
/// = 1 / (1 + e^{-2u})` (see [`gelu_tanh_sigmoid_v`]).
#[inline(always)]
pub(crate) unsafe fn gelu_tanh_v<S: Simd>(x: S::V) -> S::V {
    S::mul(x, gelu_tanh_sigmoid_v::<S>(x).0)
}

/// `d/dx gelu_tanh(x) = s + x s (1 - s) 2 u'(x)` from the one exponential of the forward.
#[inline(always)]
pub(crate) unsafe fn gelu_tanh_grad_v<S: Simd>(x: S::V) -> S::V {
    let (s, one_minus_s) = gelu_tanh_sigmoid_v::<S>(x);
    let du2 = S::mul(
        S::splat(2.0 * SQRT_2_OVER_PI),
        S::fma(S::splat(3.0 * GELU_CUBIC), S::mul(x, x), S::splat(1.0)),
    );
    S::fma(S::mul(x, S::mul(s, one_minus_s)), du2, s)
}

/// `(s, 1 - s)` for `s = 1 / (1 + e)`, `e = e^{-2u}`: `1 - s = e s` keeps its relative accuracy where
/// `s` is near 1, and `s` where it is near 0, so GELU's forward and derivative stay accurate where `tanh u`
/// is near -1 or 1 (`1 + tanh u` and `1 - tanh^2 u` from a rounded `tanh` lose everything there). `2u` is
/// clamped to +-80 so `e` stays finite.
#[inline(always)]
unsafe fn gelu_tanh_sigmoid_v<S: Simd>(x: S::V) -> (S::V, S::V) {
    let u2 = S::mul(
        S::mul(S::splat(2.0 * SQRT_2_OVER_PI), x),
        S::fma(S::splat(GELU_CUBIC), S::mul(x, x), S::splat(1.0)),
    );
    let e = exp_v::<S>(S::min(S::splat(80.0), S::max(S::splat(-80.0), S::sub(S::splat(0.0), u2))));
    let s = S::div(S::splat(1.0), S::add(S::splat(1.0), e));
    (s, S::mul(e, s))
}

const FRAC_1_SQRT_2: f32 = std::f32::consts::FRAC_1_SQRT_2;
/// `1 / sqrt(2 pi)`.
const FRAC_1_SQRT_2PI: f32 = 0.398_942_3;

#[inline(always)]
pub(crate) unsafe fn gelu_v<S: Simd>(x: S::V) -> S::V {
    let cdf2 = S::add(S::splat(1.0), erf_v::<S>(S::mul(x, S::splat(FRAC_1_SQRT_2))));
    S::mul(S::mul(S::splat(0.5), x), cdf2)
}

#[inline(always)]
pub(crate) unsafe fn gelu_grad_v<S: Simd>(x: S::V) -> S::V {
    let cdf = S::mul(S::splat(0.5), S::add(S::splat(1.0), erf_v::<S>(S::mul(x, S::splat(FRAC_1_SQRT_2)))));
    let pdf = S::mul(S::splat(FRAC_1_SQRT_2PI), exp_v::<S>(S::mul(S::splat(-0.5), S::mul(x, x))));
    S::fma(x, pdf, cdf)
}

#[inline(always)]
pub(crate) unsafe fn silu_v<S: Simd>(x: S::V) -> S::V {
    S::mul(x, sigmoid_v::<S>(x))
}

#[inline(always)]
pub(crate) unsafe fn silu_grad_v<S: Simd>(x: S::V) -> S::V {
    let s = sigmoid_v::<S>(x);
    S::mul(s, S::fma(x, S::sub(S::splat(1.0), s), S::splat(1.0)))
}

/// Which elementwise function a [`Map`] applies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Func {
    Exp,
    Exp2,
    Exp2Softmax,
    Erf,
    Tanh,
    Gelu,
    GeluGrad,
    Silu,
    SiluGrad,
}

impl Func {
    #[inline(always)]
    unsafe fn apply<S: Simd>(self, x: S::V) -> S::V {
        match self {
            Func::Exp => exp_v::<S>(x),
            Func::Exp2 => exp2_v::<S>(x),
            Func::Exp2Softmax => exp2_softmax_v::<S>(x),
            Func::Erf => erf_v::<S>(x),
            Func::Tanh => tanh_v::<S>(x),
            Func::Gelu => gelu_v::<S>(x),
            Func::GeluGrad => gelu_grad_v::<S>(x),
            Func::Silu => silu_v::<S>(x),
            Func::SiluGrad => silu_grad_v::<S>(x),
        }
    }
}

/// `out = f(x)`, or `out = dy * f(x)` when `dy` is given (the derivative kernels).
struct Map<'a> {
    func: Func,
    x: &'a [f32],
    dy: Option<&'a [f32]>,
    out: &'a mut [f32],
}

impl SimdOp for Map<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let n = self.x.len();
        let (x, out) = (self.x.as_ptr(), self.out.as_mut_ptr());
        let mut i = 0;
        while i < n {
            let lanes = S::LANES.min(n - i);
            let mut y = self.func.apply::<S>(S::load_n(x.add(i), lanes, 0.0));
            if let Some(dy) = self.dy {
                y = S::mul(y, S::load_n(dy.as_ptr().add(i), lanes, 0.0));
            }
            S::store_n(out.add(i), lanes, y);
            i += S::LANES;
        }
    }
}

fn map(isa: Isa, func: Func, x: &[f32], dy: Option<&[f32]>, out: &mut [f32]) {
    assert_eq!(x.len(), out.len(), "{func:?}: input and output lengths differ");
    if let Some(dy) = dy {
        assert_eq!(dy.len(), x.len(), "{func:?}: gradient length differs");
    }
    dispatch(isa, Map { func, x, dy, out })
}

/// `out = e^x` elementwise.
pub fn exp(x: &[f32], out: &mut [f32]) {
    exp_with(isa::active(), x, out)
}

/// [`exp`] on an explicit instruction set.
pub fn exp_with(isa: Isa, x: &[f32], out: &mut [f32]) {
    map(isa, Func::Exp, x, None, out)
}

/// `out = 2^x` elementwise.
pub fn exp2(x: &[f32], out: &mut [f32]) {
    exp2_with(isa::active(), x, out)
}

/// [`exp2`] on an explicit instruction set.
pub fn exp2_with(isa: Isa, x: &[f32], out: &mut [f32]) {
    map(isa, Func::Exp2, x, None, out)
}

/// `out = 2^x` elementwise as attention's softmax computes it, for `x <= 126`: exactly 0 at and below
/// -127, the bound of [`exp2`] where the result is at least 2^-126 (the kernel of attention's forward
/// and backward, exposed for its error-bound tests).
pub fn exp2_softmax_with(isa: Isa, x: &[f32], out: &mut [f32]) {
    map(isa, Func::Exp2Softmax, x, None, out)
}

/// `out = erf(x)` elementwise.
pub fn erf(x: &[f32], out: &mut [f32]) {
    erf_with(isa::active(), x, out)
}

/// [`erf`] on an explicit instruction set.
pub fn erf_with(isa: Isa, x: &[f32], out: &mut [f32]) {
    map(isa, Func::Erf, x, None, out)
}

/// `out = tanh(x)` elementwise.
pub fn tanh(x: &[f32], out: &mut [f32]) {
    tanh_with(isa::active(), x, out)
}

/// [`tanh`] on an explicit instruction set.
pub fn tanh_with(isa: Isa, x: &[f32], out: &mut [f32]) {
    map(isa, Func::Tanh, x, None, out)
}

/// `out = gelu(x)` (erf form) elementwise.
pub fn gelu(x: &[f32], out: &mut [f32]) {
    gelu_with(isa::active(), x, out)
}

/// [`gelu`] on an explicit instruction set.
pub fn gelu_with(isa: Isa, x: &[f32], out: &mut [f32]) {
    map(isa, Func::Gelu, x, None, out)
}

/// `dx = dy * gelu'(x)`.
pub fn gelu_backward(x: &[f32], dy: &[f32], dx: &mut [f32]) {
    gelu_backward_with(isa::active(), x, dy, dx)
}

/// [`gelu_backward`] on an explicit instruction set.
pub fn gelu_backward_with(isa: Isa, x: &[f32], dy: &[f32], dx: &mut [f32]) {
    map(isa, Func::GeluGrad, x, Some(dy), dx)
}

/// `out = silu(x) = x sigmoid(x)` elementwise.
pub fn silu(x: &[f32], out: &mut [f32]) {
    silu_with(isa::active(), x, out)
}

/// [`silu`] on an explicit instruction set.
pub fn silu_with(isa: Isa, x: &[f32], out: &mut [f32]) {
    map(isa, Func::Silu, x, None, out)
}

/// `dx = dy * silu'(x)`.
pub fn silu_backward(x: &[f32], dy: &[f32], dx: &mut [f32]) {
    silu_backward_with(isa::active(), x, dy, dx)
}

/// [`silu_backward`] on an explicit instruction set.
pub fn silu_backward_with(isa: Isa, x: &[f32], dy: &[f32], dx: &mut [f32]) {
    map(isa, Func::SiluGrad, x, Some(dy), dx)
}

/// `erf` in f64 to ~1e-15: its Taylor series for `|x| <= 4.5` (largest term ~7e6, so ~1e-9 absolute
/// after cancellation, far below f32 resolution), `+-1` beyond (`erfc(4.5) < 2e-10`).
pub fn erf_f64(x: f64) -> f64 {
    if x.abs() > 4.5 {
        return x.signum();
    }
    let (x2, mut term, mut sum) = (x * x, x, x);
    for k in 1..200 {
        term *= -x2 / k as f64;
        let next = term / (2 * k + 1) as f64;
        sum += next;
        if next.abs() < 1e-17 * sum.abs() {
            break;
        }
    }
    sum * std::f64::consts::FRAC_2_SQRT_PI
}

/// Plain twin of [`exp`].
pub fn exp_reference(x: &[f32], out: &mut [f32]) {
    out.iter_mut().zip(x).for_each(|(o, &v)| *o = (v as f64).exp() as f32);
}

/// Plain twin of [`exp2`].
pub fn exp2_reference(x: &[f32], out: &mut [f32]) {
    out.iter_mut().zip(x).for_each(|(o, &v)| *o = (v as f64).exp2() as f32);
}

/// Plain twin of [`erf`].
pub fn erf_reference(x: &[f32], out: &mut [f32]) {
    out.iter_mut().zip(x).for_each(|(o, &v)| *o = erf_f64(v as f64) as f32);
}

/// Plain twin of [`tanh`].
pub fn tanh_reference(x: &[f32], out: &mut [f32]) {
    out.iter_mut().zip(x).for_each(|(o, &v)| *o = (v as f64).tanh() as f32);
}

/// Plain twin of [`gelu`].
pub fn gelu_reference(x: &[f32], out: &mut [f32]) {
    out.iter_mut().zip(x).for_each(|(o, &v)| {
        let v = v as f64;
        *o = (0.5 * v * (1.0 + erf_f64(v * std::f64::consts::FRAC_1_SQRT_2))) as f32
    });
}

/// Plain twin of [`gelu_backward`].
pub fn gelu_backward_reference(x: &[f32], dy: &[f32], dx: &mut [f32]) {
    for ((d, &v), &g) in dx.iter_mut().zip(x).zip(dy) {
        let v = v as f64;
        let cdf = 0.5 * (1.0 + erf_f64(v * std::f64::consts::FRAC_1_SQRT_2));
        let pdf = (-0.5 * v * v).exp() / (2.0 * std::f64::consts::PI).sqrt();
        *d = (g as f64 * (cdf + v * pdf)) as f32;
    }
}

/// Plain twin of [`silu`].
pub fn silu_reference(x: &[f32], out: &mut [f32]) {
    out.iter_mut().zip(x).for_each(|(o, &v)| *o = (v as f64 / (1.0 + (-v as f64).exp())) as f32);
}

/// Plain twin of [`silu_backward`].
pub fn silu_backward_reference(x: &[f32], dy: &[f32], dx: &mut [f32]) {
    for ((d, &v), &g) in dx.iter_mut().zip(x).zip(dy) {
        let s = 1.0 / (1.0 + (-v as f64).exp());
        *d = (g as f64 * s * (1.0 + v as f64 * (1.0 - s))) as f32;
    }
}
