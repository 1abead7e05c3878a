//! Elementwise kernels of the tensor layer, forward and backward: unary maps ([`Unary`]: activations and
//! the rest), their backward passes from saved values (GELU-tanh from `x` with one vector `tanh`; exp,
//! sqrt, sigmoid and tanh from the output), binary ops broadcasting through strides ([`binary`]), strided
//! copies ([`copy_strided`]: `contiguous()`, transposes by register-tile blocks) and sums over the middle
//! axis of an `[outer, mid, inner]` array ([`sum_axis`]; any axis set is a sequence of these).
//!
//! Operands are slices with element strides ([`Strided`]); outputs are contiguous row-major. Before the
//! work, axes of size 1 are dropped and neighbouring axes that every operand steps through as one are
//! merged, so a same-shape op is one long row and a bias add `[N, C] + [C]` is `N` rows of `C`.
//!
//! Memory: maps and broadcasts write outputs of at least the last-level cache's size with non-temporal
//! stores (no read of each output line before it is written); every kernel reads and writes each
//! element once, except sums, which add fixed blocks of rows into partial rows.
//!
//! Parallelism: outputs split at fixed boundaries ([`CHUNK`] elements, or whole rows), and sums add fixed
//! blocks of rows ([`SUM_BLOCK_ROWS`] or `CHUNK` elements) whose partial sums are then added in block
//! order, so `Par::Seq` and `Par::Rayon` give the same bits on any thread count. Results differ between
//! instruction sets only where the vector maths (`crate::vecmath`) or a sum's lane order does.

use rayon::prelude::*;

use crate::isa::{self, Isa};
use crate::par::for_each_chunk;
use crate::simd::{aligned_head, dispatch, store_fence, store_out, Simd, SimdOp, Transpose};
use crate::vecmath::{
    erf_f64, exp_v, gelu_grad_v, gelu_tanh_grad_v, gelu_tanh_v, gelu_v, sigmoid_v, silu_grad_v, silu_v,
    tanh_v, GELU_CUBIC, SQRT_2_OVER_PI,
};
use crate::Par;

/// Elements per parallel task: 64 KiB of output, large enough that scheduling costs are noise and small
/// enough that two threads share a `[16384, 1024]` op evenly.
pub const CHUNK: usize = 1 << 14;

/// Rows a sum adds per block when its rows are at least [`CHUNK`] / 64 long (bias gradients over a
/// batch): each block's partial sum is one row, so a `[16384, 1024]` sum over rows has 256 partials.
pub const SUM_BLOCK_ROWS: usize = 64;

/// Elementwise one-input functions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Unary {
    Neg,
    Exp,
    Log,
    Sqrt,
    Rsqrt,
    Abs,
    Sigmoid,
    Tanh,
    Relu,
    /// `x * Phi(x)` with the exact normal CDF.
    GeluErf,
    /// `0.5 x (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3)))`, the form TRELLIS uses.
    GeluTanh,
    Silu,
    Powf(f32),
    /// Clamp to `[lo, hi]`; the gradient passes where `lo <= x <= hi`.
    Clamp(f32, f32),
    /// `mul * x + add` (two roundings).
    Affine {
        mul: f32,
        add: f32,
    },
}

impl Unary {
    /// Whether the backward reads the forward's output `y` (its derivative is cheapest from it); the
    /// others read the input `x`.
    pub fn backward_uses_output(self) -> bool {
        matches!(self, Unary::Exp | Unary::Sqrt | Unary::Rsqrt | Unary::Sigmoid | Unary::Tanh)
    }

    /// The plain scalar function: libm, or f64 where libm has no f32 form (the reference twin).
    pub fn reference(self, x: f32) -> f32 {
        match self {
            Unary::Neg => -x,
            Unary::Exp => x.exp(),
            Unary::Log => x.ln(),
            Unary::Sqrt => x.sqrt(),
            Unary::Rsqrt => 1.0 / x.sqrt(),
            Unary::Abs => x.abs(),
            Unary::Sigmoid => 1.0 / (1.0 + (-x).exp()),
            Unary::Tanh => x.tanh(),
            Unary::Relu => x.max(0.0),
            Unary::GeluErf => {
                (0.5 * x as f64 * (1.0 + erf_f64(x as f64 * std::f64::consts::FRAC_1_SQRT_2))) as f32
            }
            Unary::GeluTanh => 0.5 * x * (1.0 + (SQRT_2_OVER_PI * (x + GELU_CUBIC * x * x * x)).tanh()),
            Unary::Silu => x / (1.0 + (-x).exp()),
            Unary::Powf(p) => x.powf(p),
            Unary::Clamp(lo, hi) => x.clamp(lo, hi),
            Unary::Affine { mul, add } => mul * x + add,
        }
    }

    /// The plain scalar derivative `dy/dx` at input `x`, output `y` (the reference twin's backward).
    pub fn derivative_reference(self, x: f32, y: f32) -> f32 {
        match self {
            Unary::Neg => -1.0,
            Unary::Exp => y,
            Unary::Log => 1.0 / x,
            Unary::Sqrt => 0.5 / y,
            Unary::Rsqrt => -0.5 * y * y * y,
            Unary::Abs => {
                if x > 0.0 {
                    1.0
                } else if x < 0.0 {
                    -1.0
                } else {
                    0.0
                }
            }
            Unary::Sigmoid => y * (1.0 - y),
            Unary::Tanh => 1.0 - y * y,
            Unary::Relu => (x > 0.0) as u8 as f32,
            Unary::GeluErf => {
                let x = x as f64;
                let cdf = 0.5 * (1.0 + erf_f64(x * std::f64::consts::FRAC_1_SQRT_2));
                let pdf = (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
                (cdf + x * pdf) as f32
            }
            Unary::GeluTanh => {
                let t = (SQRT_2_OVER_PI * (x + GELU_CUBIC * x * x * x)).tanh();
                0.5 * (1.0 + t) + 0.5 * x * (1.0 - t * t) * SQRT_2_OVER_PI * (1.0 + 3.0 * GELU_CUBIC * x * x)
            }
            Unary::Silu => {
                let s = 1.0 / (1.0 + (-x).exp());
                s * (1.0 + x * (1.0 - s))
            }
            Unary::Powf(p) => p * x.powf(p - 1.0),
            Unary::Clamp(lo, hi) => (lo <= x && x <= hi) as u8 as f32,
            Unary::Affine { mul, .. } => mul,
        }
    }

    #[inline(always)]
    unsafe fn forward_v<S: Simd>(self, x: S::V) -> S::V {
        match self {
            Unary::Neg => S::mul(x, S::splat(-1.0)),
            Unary::Exp => exp_v::<S>(x),
            Unary::Sqrt => S::sqrt(x),
            Unary::Rsqrt => S::div(S::splat(1.0), S::sqrt(x)),
            Unary::Abs => S::abs(x),
            Unary::Sigmoid => sigmoid_v::<S>(x),
            Unary::Tanh => tanh_v::<S>(x),
            Unary::Relu => S::max(x, S::splat(0.0)),
            Unary::GeluErf => gelu_v::<S>(x),
            Unary::GeluTanh => gelu_tanh_v::<S>(x),
            Unary::Silu => silu_v::<S>(x),
            // max/min put `x` second so NaN propagates.
            Unary::Clamp(lo, hi) => S::min(S::splat(hi), S::max(S::splat(lo), x)),
            Unary::Affine { mul, add } => S::add(S::mul(x, S::splat(mul)), S::splat(add)),
            // No vector logarithm or power: libm per lane (rare in a training step).
            Unary::Log | Unary::Powf(_) => per_lane::<S>(x, |v| self.reference(v)),
        }
    }

    /// `dy * f'(x)` from the saved values the derivative reads: the output `y = f(x)` where
    /// [`Unary::backward_uses_output`], else the input `x`.
    #[inline(always)]
    unsafe fn backward_v<S: Simd>(self, saved: S::V, dy: S::V) -> S::V {
        let (x, y, zero) = (saved, saved, S::splat(0.0));
        match self {
            Unary::Neg => S::mul(dy, S::splat(-1.0)),
            Unary::Exp => S::mul(dy, y),
            Unary::Log => S::div(dy, x),
            Unary::Sqrt => S::mul(dy, S::div(S::splat(0.5), y)),
            Unary::Rsqrt => S::mul(dy, S::mul(S::splat(-0.5), S::mul(y, S::mul(y, y)))),
            Unary::Abs => {
                S::select(S::lt(zero, x), dy, S::select(S::lt(x, zero), S::mul(dy, S::splat(-1.0)), zero))
            }
            Unary::Sigmoid => S::mul(dy, S::mul(y, S::sub(S::splat(1.0), y))),
            Unary::Tanh => S::mul(dy, S::sub(S::splat(1.0), S::mul(y, y))),
            Unary::Relu => S::select(S::lt(zero, x), dy, zero),
            Unary::GeluErf => S::mul(dy, gelu_grad_v::<S>(x)),
            Unary::GeluTanh => S::mul(dy, gelu_tanh_grad_v::<S>(x)),
            Unary::Silu => S::mul(dy, silu_grad_v::<S>(x)),
            Unary::Clamp(lo, hi) => {
                let inside = S::select(S::lt(S::splat(hi), x), zero, dy);
                S::select(S::lt(x, S::splat(lo)), zero, inside)
            }
            Unary::Affine { mul, .. } => S::mul(dy, S::splat(mul)),
            Unary::Powf(_) => S::mul(dy, per_lane::<S>(x, |v| self.derivative_reference(v, 0.0))),
        }
    }
}

/// `f` applied to each lane through a lane array.
#[inline(always)]
unsafe fn per_lane<S: Simd>(x: S::V, f: impl Fn(f32) -> f32) -> S::V {
    let mut lanes = [0.0f32; 16];
    S::store(lanes.as_mut_ptr(), x);
    lanes.iter_mut().take(S::LANES).for_each(|v| *v = f(*v));
    S::load(lanes.as_ptr())
}

/// Whether an output of `len` floats is written with non-temporal stores: when it is at least the size
/// of the last-level cache (detected; 32 MiB where unknown), it cannot stay in cache for its reader, so
/// writing it past the caches saves reading every line before writing it (one third of the traffic of
/// a bias add): `[16384, 1024]` bias add 3.28 ms vs 3.51, GELU 4.21 vs 4.51 (medians of 4 alternating
/// runs, Zen 5, one thread's worth of CPU). The stored bits are the same either way.
fn streams(len: usize) -> bool {
    len * 4 >= crate::cache::detected().l3.unwrap_or(32 << 20)
}

// ---------------------------------------------------------------- unary

/// `out = op(x)` elementwise.
pub fn unary(op: Unary, x: &[f32], out: &mut [f32], par: Par) {
    unary_with(isa::active(), op, x, out, par)
}

/// [`unary`] on an explicit instruction set.
pub fn unary_with(isa: Isa, op: Unary, x: &[f32], out: &mut [f32], par: Par) {
    assert_eq!(x.len(), out.len(), "{op:?}: input and output lengths differ");
    let stream = streams(out.len());
    for_each_chunk(par, out, CHUNK, |start, out| {
        dispatch(isa, UnaryMap { op, x: &x[start..start + out.len()], bias: None, dy: None, out, stream });
        store_fence();
    })
}

/// `dx = dy * op'(x)` from the saved values its derivative reads: the forward's output where
/// [`Unary::backward_uses_output`], else its input.
pub fn unary_backward(op: Unary, saved: &[f32], dy: &[f32], dx: &mut [f32], par: Par) {
    unary_backward_with(isa::active(), op, saved, dy, dx, par)
}

/// [`unary_backward`] on an explicit instruction set.
pub fn unary_backward_with(isa: Isa, op: Unary, saved: &[f32], dy: &[f32], dx: &mut [f32], par: Par) {
    assert!(saved.len() == dx.len() && dy.len() == dx.len(), "{op:?} backward: lengths differ");
    let stream = streams(dx.len());
    for_each_chunk(par, dx, CHUNK, |start, dx| {
        let range = start..start + dx.len();
        let x = &saved[range.clone()];
        dispatch(isa, UnaryMap { op, x, bias: None, dy: Some(&dy[range]), out: dx, stream });
        store_fence();
    })
}

/// `out = op(x + bias)`, `x` rows of `bias.len()` (a layer's bias and activation in one pass over its
/// product): the bits of [`binary`]'s add followed by [`unary`], without the intermediate array.
pub fn bias_unary(op: Unary, x: &[f32], bias: &[f32], out: &mut [f32], par: Par) {
    bias_unary_with(isa::active(), op, x, bias, out, par)
}

/// [`bias_unary`] on an explicit instruction set.
pub fn bias_unary_with(isa: Isa, op: Unary, x: &[f32], bias: &[f32], out: &mut [f32], par: Par) {
    assert_eq!(x.len(), out.len(), "{op:?}: input and output lengths differ");
    check_bias_rows(op, x, bias);
    let stream = streams(out.len());
    for_each_chunk(par, out, whole_rows(bias.len()), |start, out| {
        let x = &x[start..start + out.len()];
        dispatch(isa, UnaryMap { op, x, bias: Some(bias), dy: None, out, stream });
        store_fence();
    })
}

/// Panics unless `x` is whole rows of a non-empty `bias`.
fn check_bias_rows(op: Unary, x: &[f32], bias: &[f32]) {
    let whole = !bias.is_empty() && x.len().is_multiple_of(bias.len());
    assert!(whole, "{op:?}: {} values in rows of {}", x.len(), bias.len());
}

/// The backward of [`bias_unary`]: `dz = dy op'(x + bias)`, from the output `y` where
/// [`Unary::backward_uses_output`] (then `x` and `bias` are not read), else from `x + bias` formed again
/// in registers. `dz` is the gradient of `x`; the bias's is its sum over rows.
pub fn bias_unary_backward(
    op: Unary,
    x: &[f32],
    bias: &[f32],
    y: &[f32],
    dy: &[f32],
    dz: &mut [f32],
    par: Par,
) {
    bias_unary_backward_with(isa::active(), op, x, bias, y, dy, dz, par)
}

/// [`bias_unary_backward`] on an explicit instruction set.
#[allow(clippy::too_many_arguments)]
pub fn bias_unary_backward_with(
    isa: Isa,
    op: Unary,
    x: &[f32],
    bias: &[f32],
    y: &[f32],
    dy: &[f32],
    dz: &mut [f32],
    par: Par,
) {
    if op.backward_uses_output() {
        return unary_backward_with(isa, op, y, dy, dz, par);
    }
    assert!(x.len() == dz.len() && dy.len() == dz.len(), "{op:?} backward: lengths differ");
    check_bias_rows(op, x, bias);
    let stream = streams(dz.len());
    for_each_chunk(par, dz, whole_rows(bias.len()), |start, dz| {
        let range = start..start + dz.len();
        let x = &x[range.clone()];
        dispatch(isa, UnaryMap { op, x, bias: Some(bias), dy: Some(&dy[range]), out: dz, stream });
        store_fence();
    })
}

/// `out = op(x [+ bias])`, or with `dy`: `out = dy op'(x [+ bias])` from the saved values `x` the
/// derivative reads; with a bias, `x` is rows of `bias.len()`.
struct UnaryMap<'a> {
    op: Unary,
    x: &'a [f32],
    bias: Option<&'a [f32]>,
    dy: Option<&'a [f32]>,
    out: &'a mut [f32],
    /// Stream the output past the caches ([`streams`]); the caller fences.
    stream: bool,
}

impl SimdOp for UnaryMap<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let (n, x, out) = (self.x.len(), self.x.as_ptr(), self.out.as_mut_ptr());
        let cols = self.bias.map_or(n, <[f32]>::len).max(1);
        for row in (0..n).step_by(cols) {
            let head = aligned_head::<S>(out.add(row), cols, self.stream);
            let mut i = 0;
            while i < cols {
                let (at, lanes) = (row + i, if i < head { head } else { S::LANES.min(cols - i) });
                // Tails padded with 1 (0 for the bias): in range of every function.
                let mut v = S::load_n(x.add(at), lanes, 1.0);
                if let Some(bias) = self.bias {
                    v = S::add(v, S::load_n(bias.as_ptr().add(i), lanes, 0.0));
                }
                let result = match self.dy {
                    None => self.op.forward_v::<S>(v),
                    Some(dy) => self.op.backward_v::<S>(v, S::load_n(dy.as_ptr().add(at), lanes, 0.0)),
                };
                store_out::<S>(out.add(at), lanes, result, self.stream);
                i += lanes;
            }
        }
    }
}

/// Plain twin of [`unary`].
pub fn unary_reference(op: Unary, x: &[f32], out: &mut [f32]) {
    out.iter_mut().zip(x).for_each(|(o, &v)| *o = op.reference(v));
}

/// Plain twin of [`bias_unary`].
pub fn bias_unary_reference(op: Unary, x: &[f32], bias: &[f32], out: &mut [f32]) {
    for (row, out) in x.chunks(bias.len()).zip(out.chunks_mut(bias.len())) {
        out.iter_mut().zip(row.iter().zip(bias)).for_each(|(o, (&v, &b))| *o = op.reference(v + b));
    }
}

/// Plain twin of [`unary_backward`], recomputing the output from `x`.
pub fn unary_backward_reference(op: Unary, x: &[f32], dy: &[f32], dx: &mut [f32]) {
    for ((d, &v), &g) in dx.iter_mut().zip(x).zip(dy) {
        *d = g * op.derivative_reference(v, op.reference(v));
    }
}

// ---------------------------------------------------------------- strided operands

/// A strided view: the element at multi-index `i` of the op's shape is `data[offset + sum_k i_k
/// strides[k]]` (a stride of 0 repeats the element along that axis: a broadcast).
#[derive(Clone, Copy, Debug)]
pub struct Strided<'a> {
    pub data: &'a [f32],
    pub offset: usize,
    pub strides: &'a [usize],
}

impl Strided<'_> {
    /// Storage index of the element at row-major position `flat` of `shape` (`row_major` its strides).
    fn element(&self, shape: &[usize], row_major: &[usize], flat: usize) -> usize {
        let steps = row_major.iter().zip(shape).zip(self.strides);
        self.offset + steps.map(|((&r, &d), &s)| flat / r % d * s).sum::<usize>()
    }

    /// Panics unless every element of `shape` lies inside `data` (the kernels then read unchecked).
    fn check(&self, shape: &[usize], what: &str) {
        assert_eq!(
            self.strides.len(),
            shape.len(),
            "{what}: {} strides for shape {shape:?}",
            self.strides.len()
        );
        if shape.contains(&0) {
            return;
        }
        let last: usize = shape.iter().zip(self.strides).map(|(&d, &s)| (d - 1) * s).sum();
        assert!(
            self.offset + last < self.data.len(),
            "{what}: view of shape {shape:?}, strides {:?} at {} overruns {} elements",
            self.strides,
            self.offset,
            self.data.len()
        );
    }
}

/// `shape` with size-1 axes dropped and neighbouring axes merged where every operand steps through
/// them as one (`stride[k] == stride[k + 1] * shape[k + 1]`), so most ops become a few long rows. The
/// output's row-major strides always merge, so only the operands' are given. At least one axis remains.
fn coalesce<const N: usize>(shape: &[usize], strides: [&[usize]; N]) -> (Vec<usize>, [Vec<usize>; N]) {
    let mut dims: Vec<usize> = Vec::with_capacity(shape.len());
    let mut out: [Vec<usize>; N] = std::array::from_fn(|_| Vec::with_capacity(shape.len()));
    for (k, &d) in shape.iter().enumerate() {
        if d == 1 {
            continue;
        }
        let merges = dims.last().is_some() && (0..N).all(|o| *out[o].last().unwrap() == strides[o][k] * d);
        if merges {
            *dims.last_mut().unwrap() *= d;
            for o in 0..N {
                *out[o].last_mut().unwrap() = strides[o][k];
            }
        } else {
            dims.push(d);
            for o in 0..N {
                out[o].push(strides[o][k]);
            }
        }
    }
    if dims.is_empty() {
        dims.push(1);
        out.iter_mut().for_each(|s| s.push(0));
    }
    (dims, out)
}

/// Storage offset of the first element of row `row` (a row-major index over all axes but the last).
#[inline]
fn row_offset(dims: &[usize], strides: &[usize], mut row: usize) -> usize {
    let mut offset = 0;
    for k in (0..dims.len() - 1).rev() {
        offset += (row % dims[k]) * strides[k];
        row /= dims[k];
    }
    offset
}

/// Output chunk length for rows of `n`: whole rows adding up to about [`CHUNK`], or [`CHUNK`]-long
/// pieces of one long row, so a chunk's segments never straddle a row boundary mid-piece.
pub(crate) fn row_chunk(n: usize) -> usize {
    if n >= CHUNK {
        CHUNK
    } else {
        n * (CHUNK / n)
    }
}

/// Output chunk length of whole rows of `n`: as many as add up to about [`CHUNK`], at least one (for
/// kernels that need every row in one piece: row softmax and norms, a bias row).
pub(crate) fn whole_rows(n: usize) -> usize {
    n * (CHUNK / n.max(1)).max(1)
}

/// Calls `f(row, first column, output segment)` for the row pieces of `out[start..start + len]`, rows of
/// length `n`.
#[inline(always)]
fn for_each_segment(start: usize, out: &mut [f32], n: usize, mut f: impl FnMut(usize, usize, &mut [f32])) {
    let mut done = 0;
    while done < out.len() {
        let (row, col) = ((start + done) / n, (start + done) % n);
        let len = (n - col).min(out.len() - done);
        f(row, col, &mut out[done..done + len]);
        done += len;
    }
}

// ---------------------------------------------------------------- binary

/// Elementwise two-input functions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Binary {
    Add,
    Sub,
    Mul,
    Div,
}

impl Binary {
    #[inline(always)]
    fn scalar(self, a: f32, b: f32) -> f32 {
        match self {
            Binary::Add => a + b,
            Binary::Sub => a - b,
            Binary::Mul => a * b,
            Binary::Div => a / b,
        }
    }

    #[inline(always)]
    unsafe fn vector<S: Simd>(self, a: S::V, b: S::V) -> S::V {
        match self {
            Binary::Add => S::add(a, b),
            Binary::Sub => S::sub(a, b),
            Binary::Mul => S::mul(a, b),
            Binary::Div => S::div(a, b),
        }
    }
}

/// `out = op(a, b)` over `shape` (row-major, contiguous), each operand read through its strides: a
/// broadcast is a stride of 0, a transpose permuted strides; nothing is materialised. Every path rounds
/// once per element, so all instruction sets give the same bits.
pub fn binary(op: Binary, shape: &[usize], a: Strided, b: Strided, out: &mut [f32], par: Par) {
    binary_with(isa::active(), op, shape, a, b, out, par)
}

/// [`binary`] on an explicit instruction set.
pub fn binary_with(isa: Isa, op: Binary, shape: &[usize], a: Strided, b: Strided, out: &mut [f32], par: Par) {
    assert_eq!(out.len(), shape.iter().product::<usize>(), "{op:?}: output length for shape {shape:?}");
    a.check(shape, "binary: left operand");
    b.check(shape, "binary: right operand");
    if out.is_empty() {
        return;
    }
    let (dims, [sa, sb]) = coalesce(shape, [a.strides, b.strides]);
    let n = *dims.last().unwrap();
    let (ia, ib) = (*sa.last().unwrap(), *sb.last().unwrap());
    let stream = streams(out.len());
    for_each_chunk(par, out, row_chunk(n), |start, out| {
        for_each_segment(start, out, n, |row, col, seg| {
            let pa = a.offset + row_offset(&dims, &sa, row) + col * ia;
            let pb = b.offset + row_offset(&dims, &sb, row) + col * ib;
            // SAFETY of the reads inside: `check` bounded every element of both views.
            dispatch(isa, BinaryRow { op, a: (a.data, pa, ia), b: (b.data, pb, ib), out: seg, stream })
        });
        store_fence();
    })
}

/// One output row segment of [`binary`]: operands as (storage, first element, element step).
struct BinaryRow<'a> {
    op: Binary,
    a: (&'a [f32], usize, usize),
    b: (&'a [f32], usize, usize),
    out: &'a mut [f32],
    /// Stream the output past the caches ([`streams`]); the caller fences.
    stream: bool,
}

impl SimdOp for BinaryRow<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let (op, n, out, stream) = (self.op, self.out.len(), self.out.as_mut_ptr(), self.stream);
        let (pa, pb) = (self.a.0.as_ptr().add(self.a.1), self.b.0.as_ptr().add(self.b.1));
        match (self.a.2, self.b.2) {
            (sa @ (0 | 1), sb @ (0 | 1)) => {
                let head = aligned_head::<S>(out, n, stream);
                let mut i = 0;
                while i < n {
                    let lanes = if i < head { head } else { S::LANES.min(n - i) };
                    let v = op.vector::<S>(operand::<S>(pa, sa, i, lanes), operand::<S>(pb, sb, i, lanes));
                    store_out::<S>(out.add(i), lanes, v, stream);
                    i += lanes;
                }
            }
            (sa, sb) => {
                for i in 0..n {
                    *out.add(i) = op.scalar(*pa.add(i * sa), *pb.add(i * sb));
                }
            }
        }
    }
}

/// `lanes` elements of an operand from element `i`: loaded at unit stride, broadcast at stride 0.
#[inline(always)]
unsafe fn operand<S: Simd>(p: *const f32, step: usize, i: usize, lanes: usize) -> S::V {
    if step == 1 {
        S::load_n(p.add(i), lanes, 1.0)
    } else {
        S::splat(*p)
    }
}

/// Plain twin of [`binary`]: every element by its multi-index.
pub fn binary_reference(op: Binary, shape: &[usize], a: Strided, b: Strided, out: &mut [f32]) {
    let strides = row_major(shape);
    for (flat, o) in out.iter_mut().enumerate() {
        *o = op.scalar(a.data[a.element(shape, &strides, flat)], b.data[b.element(shape, &strides, flat)]);
    }
}

/// Row-major strides of `shape`.
fn row_major(shape: &[usize]) -> Vec<usize> {
    let mut strides = vec![1; shape.len()];
    for k in (0..shape.len().saturating_sub(1)).rev() {
        strides[k] = strides[k + 1] * shape[k + 1];
    }
    strides
}

// ---------------------------------------------------------------- strided copy

/// A transposing copy's task: a tile of 256 x 256 destination elements, so both the source rows and
/// the destination rows it touches are runs of 1 KiB (16 cache lines, which the prefetchers follow).
/// `[16384, 1024]` transposed: 12.4 ms against 14.5-15 ms for tasks of 64 whole destination rows, and
/// 17.3 ms for 1024 x 64 tiles (one thread's worth of CPU time each, Zen 5, in-process alternation).
const TRANSPOSE_TILE: (usize, usize) = (256, 256);

/// `out` = the elements of `src` over `shape` in row-major order (`contiguous()` of a view). Rows with
/// unit stride are copied, broadcast rows filled; a view whose unit-stride axis is not the last (a
/// transpose) is copied by `LANES x LANES` register-tile transposes, a tile of 256 x 256 destination
/// elements per task.
pub fn copy_strided(shape: &[usize], src: Strided, out: &mut [f32], par: Par) {
    copy_strided_with(isa::active(), shape, src, out, par)
}

/// [`copy_strided`] on an explicit instruction set.
pub fn copy_strided_with(isa: Isa, shape: &[usize], src: Strided, out: &mut [f32], par: Par) {
    assert_eq!(out.len(), shape.iter().product::<usize>(), "copy: output length for shape {shape:?}");
    src.check(shape, "copy: source");
    if out.is_empty() {
        return;
    }
    let (dims, [strides]) = coalesce(shape, [src.strides]);
    let (rank, n) = (dims.len(), *dims.last().unwrap());
    let inner = *strides.last().unwrap();
    // The transposed axis: the innermost other axis the source steps through contiguously.
    match (inner > 1).then(|| (0..rank - 1).rev().find(|&k| strides[k] == 1)).flatten() {
        Some(axis) => transposing_copy(isa, &dims, &strides, axis, src, out, par),
        None => for_each_chunk(par, out, row_chunk(n), |start, out| {
            for_each_segment(start, out, n, |row, col, seg| {
                let first = src.offset + row_offset(&dims, &strides, row) + col * inner;
                dispatch(isa, CopyRow { src: src.data, first, step: inner, out: seg })
            })
        }),
    }
}

/// One output row segment of a copy: source elements `first + i step`.
struct CopyRow<'a> {
    src: &'a [f32],
    first: usize,
    step: usize,
    out: &'a mut [f32],
}

impl SimdOp for CopyRow<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let (n, out, src) = (self.out.len(), self.out.as_mut_ptr(), self.src.as_ptr().add(self.first));
        match self.step {
            1 => std::ptr::copy_nonoverlapping(src, out, n),
            0 => {
                let v = S::splat(*src);
                for i in (0..n).step_by(S::LANES) {
                    S::store_n(out.add(i), S::LANES.min(n - i), v);
                }
            }
            step => (0..n).for_each(|i| *out.add(i) = *src.add(i * step)),
        }
    }
}

/// The output pointer shared by a transposing copy's tasks, which write disjoint elements.
#[derive(Clone, Copy)]
struct SharedOut(*mut f32);
// SAFETY: tasks write disjoint elements (see `transposing_copy`) and the caller holds `&mut` to all.
unsafe impl Send for SharedOut {}
unsafe impl Sync for SharedOut {}

impl SharedOut {
    /// The pointer (a method, so closures capture the whole `Sync` wrapper, not the bare pointer).
    fn get(self) -> *mut f32 {
        self.0
    }
}

/// [`copy_strided`] of a view whose axis `axis` has source stride 1 and whose last axis does not: for
/// each index of the other axes, the `[dims[axis], n]` plane is a transpose of a source matrix.
#[allow(clippy::too_many_arguments)]
fn transposing_copy(
    isa: Isa,
    dims: &[usize],
    strides: &[usize],
    axis: usize,
    src: Strided,
    out: &mut [f32],
    par: Par,
) {
    let rank = dims.len();
    let (rows, n) = (dims[axis], dims[rank - 1]);
    let out_strides = row_major(dims);
    // The other axes (all but `axis` and the last) index the planes.
    let others: Vec<usize> = (0..rank - 1).filter(|&k| k != axis).collect();
    let planes: usize = others.iter().map(|&k| dims[k]).product();
    let (tile_rows, tile_cols) = TRANSPOSE_TILE;
    let (row_tiles, col_tiles) = (rows.div_ceil(tile_rows), n.div_ceil(tile_cols));
    let dst = SharedOut(out.as_mut_ptr());
    let task = |t: usize| {
        let (mut plane, tile) = (t / (row_tiles * col_tiles), t % (row_tiles * col_tiles));
        let (mut from, mut to) = (src.offset, 0);
        for &k in others.iter().rev() {
            from += (plane % dims[k]) * strides[k];
            to += (plane % dims[k]) * out_strides[k];
            plane /= dims[k];
        }
        let (first_row, first_col) = (tile / col_tiles * tile_rows, tile % col_tiles * tile_cols);
        let (count, cols) = (tile_rows.min(rows - first_row), tile_cols.min(n - first_col));
        let from = from + first_row + first_col * strides[rank - 1];
        let to = to + first_row * out_strides[axis] + first_col;
        // SAFETY: `check` bounded every source element; task (plane, tile) writes its tile of its plane
        // only, so no two tasks write the same element.
        dispatch(
            isa,
            Transpose {
                src: unsafe { src.data.as_ptr().add(from) },
                src_stride: strides[rank - 1],
                dst: unsafe { dst.get().add(to) },
                dst_stride: out_strides[axis],
                rows: count,
                cols,
            },
        )
    };
    let tasks = planes * row_tiles * col_tiles;
    match par {
        Par::Seq => (0..tasks).for_each(task),
        Par::Rayon => (0..tasks).into_par_iter().for_each(task),
    }
}

/// Plain twin of [`copy_strided`].
pub fn copy_strided_reference(shape: &[usize], src: Strided, out: &mut [f32]) {
    let strides = row_major(shape);
    for (flat, o) in out.iter_mut().enumerate() {
        *o = src.data[src.element(shape, &strides, flat)];
    }
}

// ---------------------------------------------------------------- sums

/// `out[o, i] = sum_m x[o, m, i]` for `x` row-major `[outer, mid, inner]` and `out` `[outer, inner]`:
/// the sum over the last axis (`inner = 1`), over leading axes (`outer = 1`, a bias gradient) or over
/// any axis between. Rows of `m` are added in blocks (of [`CHUNK`] elements when `inner = 1`, else of
/// [`SUM_BLOCK_ROWS`] rows or more), in order within a block, then the blocks' partial sums in block
/// order: fixed whatever the thread count.
pub fn sum_axis(x: &[f32], (outer, mid, inner): (usize, usize, usize), out: &mut [f32], par: Par) {
    sum_axis_with(isa::active(), x, (outer, mid, inner), out, par)
}

/// [`sum_axis`] on an explicit instruction set.
pub fn sum_axis_with(
    isa: Isa,
    x: &[f32],
    (outer, mid, inner): (usize, usize, usize),
    out: &mut [f32],
    par: Par,
) {
    assert_eq!(x.len(), outer * mid * inner, "sum: input length for [{outer}, {mid}, {inner}]");
    assert_eq!(out.len(), outer * inner, "sum: output length for [{outer}, {inner}]");
    if out.is_empty() {
        return;
    }
    let block = sum_block_rows(inner).min(mid.max(1));
    let blocks = mid.div_ceil(block).max(1);
    // Units (o, block) grouped so a task reads about CHUNK elements; each writes its `inner` sums.
    let units_per_task = (CHUNK / (block * inner).max(1)).max(1);
    let sum_units = |target: &mut [f32]| {
        for_each_chunk(par, target, units_per_task * inner, |start, part| {
            for (u, acc) in part.chunks_mut(inner).enumerate() {
                let unit = start / inner + u;
                let (o, b) = (unit / blocks, unit % blocks);
                let rows = b * block..mid.min((b + 1) * block);
                let first = (o * mid + rows.start) * inner;
                let x = &x[first..first + rows.len() * inner];
                dispatch(isa, SumBlock { x, inner, out: acc })
            }
        })
    };
    if blocks == 1 {
        return sum_units(out);
    }
    let mut partials = vec![0.0; outer * blocks * inner];
    sum_units(&mut partials);
    for_each_chunk(par, out, row_chunk(inner), |start, out| {
        for_each_segment(start, out, inner, |o, col, seg| {
            let len = seg.len();
            let partial = |b: usize| &partials[(o * blocks + b) * inner + col..][..len];
            seg.copy_from_slice(partial(0));
            for b in 1..blocks {
                seg.iter_mut().zip(partial(b)).for_each(|(s, p)| *s += p);
            }
        })
    })
}

/// Rows per block of a sum with rows of `inner` elements.
fn sum_block_rows(inner: usize) -> usize {
    if inner == 1 {
        CHUNK
    } else {
        (CHUNK / inner).max(SUM_BLOCK_ROWS)
    }
}

/// `out[i] = sum_m x[m inner + i]` over the rows of one block, in row order (`inner = 1`: four vector
/// accumulators over the run, added pairwise). `out` may hold anything before.
struct SumBlock<'a> {
    x: &'a [f32],
    inner: usize,
    out: &'a mut [f32],
}

impl SimdOp for SumBlock<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let (x, inner) = (self.x.as_ptr(), self.inner);
        let rows = self.x.len() / inner;
        if inner == 1 {
            let (n, step) = (rows, 4 * S::LANES);
            let mut acc = [S::splat(0.0); 4];
            let whole = n - n % step;
            for i in (0..whole).step_by(step) {
                for (k, a) in acc.iter_mut().enumerate() {
                    *a = S::add(*a, S::load(x.add(i + k * S::LANES)));
                }
            }
            for i in (whole..n).step_by(S::LANES) {
                acc[0] = S::add(acc[0], S::load_n(x.add(i), S::LANES.min(n - i), 0.0));
            }
            self.out[0] = S::reduce_add(S::add(S::add(acc[0], acc[1]), S::add(acc[2], acc[3])));
            return;
        }
        // Row after row into the accumulator row (sequential streams; four rows per pass over it, added
        // in row order, so the bits are those of one row at a time).
        let out = self.out.as_mut_ptr();
        for c in (0..inner).step_by(S::LANES) {
            S::store_n(out.add(c), S::LANES.min(inner - c), S::splat(0.0));
        }
        for first in (0..rows).step_by(4) {
            let group = (rows - first).min(4);
            for c in (0..inner).step_by(S::LANES) {
                let lanes = S::LANES.min(inner - c);
                let mut acc = S::load_n(out.add(c), lanes, 0.0);
                for r in first..first + group {
                    acc = S::add(acc, S::load_n(x.add(r * inner + c), lanes, 0.0));
                }
                S::store_n(out.add(c), lanes, acc);
            }
        }
    }
}

/// Plain twin of [`sum_axis`]: each output in f64, in order.
pub fn sum_axis_reference(x: &[f32], (outer, mid, inner): (usize, usize, usize), out: &mut [f32]) {
    for o in 0..outer {
        for i in 0..inner {
            out[o * inner + i] = (0..mid).map(|m| x[(o * mid + m) * inner + i] as f64).sum::<f64>() as f32;
        }
    }
}
