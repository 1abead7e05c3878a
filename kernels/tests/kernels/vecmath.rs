//! Elementwise maths: stated error bounds of exp/erf/GELU/SiLU on every ISA, edge values, references.

use crate::support::{values, ErrorBound};
use rigel_kernels::isa::{self, Isa};
use rigel_kernels::vecmath::*;

const EPS: f64 = f32::EPSILON as f64;

/// `count` evenly spaced points over `[lo, hi]`, plus every lane-tail length.
fn sweep(lo: f32, hi: f32, count: usize) -> Vec<f32> {
    (0..count).map(|i| lo + (hi - lo) * (i as f32 / (count - 1) as f32)).collect()
}

/// `fast` on every ISA within `ulps` (relative) of `exact` over `x`.
fn check_relative(
    name: &str,
    fast: fn(Isa, &[f32], &mut [f32]),
    exact: fn(f64) -> f64,
    x: &[f32],
    ulps: f64,
) {
    let exact: Vec<f64> = x.iter().map(|&v| exact(v as f64)).collect();
    for isa in isa::supported() {
        let mut out = vec![0.0; x.len()];
        fast(isa, x, &mut out);
        ErrorBound { abs: 0.0, rel: ulps * EPS }.check(&format!("{name} {isa:?}"), x, &exact, &out);
    }
}

#[test]
fn exp_is_within_two_ulp_where_normal() {
    check_relative("exp", exp_with, f64::exp, &sweep(-87.3, 88.7, 400_001), 2.0);
}

#[test]
fn exp2_is_within_three_ulp_where_normal() {
    check_relative("exp2", exp2_with, f64::exp2, &sweep(-126.0, 127.9, 400_001), 3.0);
    // Attention's arguments: scores minus their running max.
    check_relative("exp2", exp2_with, f64::exp2, &sweep(-8.0, 0.0, 400_001), 3.0);
}

#[test]
fn exp2_underflows_to_zero_overflows_and_propagates_nan() {
    let x = [f32::NEG_INFINITY, -1000.0, -150.0, -149.5, -140.0, 128.5, f32::INFINITY, f32::NAN, 0.0, -1.0];
    for isa in isa::supported() {
        let mut out = [1.0; 10];
        exp2_with(isa, &x, &mut out);
        assert_eq!(out[..3], [0.0, 0.0, 0.0], "{isa:?}");
        // Subnormal results: within one subnormal step (2^-149) of exact.
        for i in 3..5 {
            assert!(((out[i] as f64) - (x[i] as f64).exp2()).abs() <= 1.5e-45, "{isa:?} exp2({})", x[i]);
        }
        assert!(out[5..7].iter().all(|v| *v == f32::INFINITY), "{isa:?} {out:?}");
        assert!(out[7].is_nan() && out[8] == 1.0 && out[9] == 0.5, "{isa:?}");
    }
}

#[test]
fn softmax_exp2_is_within_three_ulp_where_normal_and_zero_below() {
    check_relative("exp2_softmax", exp2_softmax_with, f64::exp2, &sweep(-126.0, 126.0, 400_001), 3.0);
    check_relative("exp2_softmax", exp2_softmax_with, f64::exp2, &sweep(-8.0, 0.0, 400_001), 3.0);
    let x = [f32::NEG_INFINITY, -1000.0, -127.0, -126.75, -126.25, f32::NAN, 0.0, -1.0];
    for isa in isa::supported() {
        let mut out = [1.0; 8];
        exp2_softmax_with(isa, &x, &mut out);
        assert_eq!(out[..3], [0.0, 0.0, 0.0], "{isa:?}");
        // Between -127 and -126: 0, or the subnormal within one subnormal step.
        for i in 3..5 {
            let exact = (x[i] as f64).exp2();
            assert!(out[i] == 0.0 || ((out[i] as f64) - exact).abs() <= 1.5e-45, "{isa:?} {}", x[i]);
        }
        assert!(out[5].is_nan() && out[6] == 1.0 && out[7] == 0.5, "{isa:?}");
    }
}

#[test]
fn exp_underflows_overflows_and_propagates_nan() {
    let x =
        [-1000.0, -104.0, -103.0, -95.0, f32::NEG_INFINITY, 88.8, 89.0, 1000.0, f32::INFINITY, f32::NAN, 0.0];
    for isa in isa::supported() {
        let mut out = [1.0; 11];
        exp_with(isa, &x, &mut out);
        assert_eq!(out[..2], [0.0, 0.0], "{isa:?}");
        // Subnormal results: within one subnormal step (2^-149) of exact.
        for i in 2..4 {
            assert!(((out[i] as f64) - (x[i] as f64).exp()).abs() <= 1.5e-45, "{isa:?} exp({})", x[i]);
        }
        assert_eq!(out[4], 0.0);
        assert!(out[5..9].iter().all(|v| *v == f32::INFINITY), "{isa:?} {out:?}");
        assert!(out[9].is_nan() && out[10] == 1.0, "{isa:?}");
    }
}

#[test]
fn erf_absolute_error_is_below_3e7_and_relative_below_0_8() {
    let x = sweep(-7.0, 7.0, 200_001);
    let exact: Vec<f64> = x.iter().map(|&v| erf_f64(v as f64)).collect();
    let small = sweep(-0.7999, 0.7999, 20_001);
    let small_exact: Vec<f64> = small.iter().map(|&v| erf_f64(v as f64)).collect();
    for isa in isa::supported() {
        let mut out = vec![0.0; x.len()];
        erf_with(isa, &x, &mut out);
        ErrorBound { abs: 3e-7, rel: 0.0 }.check(&format!("erf {isa:?}"), &x, &exact, &out);
        let mut out = vec![0.0; small.len()];
        erf_with(isa, &small, &mut out);
        ErrorBound { abs: 1e-45, rel: 3.0 * EPS }.check(
            &format!("erf small {isa:?}"),
            &small,
            &small_exact,
            &out,
        );
    }
}

#[test]
fn tanh_is_within_1e7_plus_six_ulp_and_saturates() {
    let x = sweep(-12.0, 12.0, 400_001);
    let exact: Vec<f64> = x.iter().map(|&v| (v as f64).tanh()).collect();
    for isa in isa::supported() {
        let mut out = vec![0.0; x.len()];
        tanh_with(isa, &x, &mut out);
        ErrorBound { abs: 1e-7, rel: 6.0 * EPS }.check(&format!("tanh {isa:?}"), &x, &exact, &out);
        let edges = [f32::NEG_INFINITY, -1e30, 0.0, 1e30, f32::INFINITY, f32::NAN];
        let mut out = [0.0; 6];
        tanh_with(isa, &edges, &mut out);
        assert_eq!(out[..5], [-1.0, -1.0, 0.0, 1.0, 1.0], "{isa:?}");
        assert!(out[5].is_nan(), "{isa:?}");
    }
}

#[test]
fn erf_f64_matches_known_values() {
    // erf(0.5), erf(1), erf(2), erf(3) from tables (Abramowitz-Stegun 7.1), 16 digits.
    for (x, want) in [
        (0.5, 0.5204998778130465),
        (1.0, 0.8427007929497149),
        (2.0, 0.9953222650189527),
        (3.0, 0.9999779095030014),
    ] {
        assert!((erf_f64(x) - want).abs() < 1e-12, "erf({x}) = {}", erf_f64(x));
        assert!((erf_f64(-x) + want).abs() < 1e-12);
    }
}

/// Exact (f64) GELU, SiLU and derivatives for the bounds below.
fn exact(f: fn(&[f32], &mut [f32]), x: &[f32]) -> Vec<f64> {
    let mut out = vec![0.0; x.len()];
    f(x, &mut out);
    out.iter().map(|&v| v as f64).collect()
}

#[test]
fn gelu_silu_and_their_derivatives_meet_bounds_on_every_isa() {
    let x = sweep(-12.0, 12.0, 100_003);
    let ones = vec![1.0f32; x.len()];
    // References round the f64 result once, so they sit within half an ulp of exact.
    let gelu_exact = exact(gelu_reference, &x);
    let silu_exact = exact(silu_reference, &x);
    let gelu_grad_exact = exact(|x, o| gelu_backward_reference(x, &vec![1.0; x.len()], o), &x);
    let silu_grad_exact = exact(|x, o| silu_backward_reference(x, &vec![1.0; x.len()], o), &x);
    for isa in isa::supported() {
        let mut out = vec![0.0; x.len()];
        gelu_with(isa, &x, &mut out);
        // erf's 3e-7 absolute error scaled by |x|/2 <= 6, plus a few ulp of the product.
        ErrorBound { abs: 2e-6, rel: 4.0 * EPS }.check(&format!("gelu {isa:?}"), &x, &gelu_exact, &out);
        gelu_backward_with(isa, &x, &ones, &mut out);
        ErrorBound { abs: 1e-6, rel: 4.0 * EPS }.check(&format!("gelu' {isa:?}"), &x, &gelu_grad_exact, &out);
        silu_with(isa, &x, &mut out);
        ErrorBound { abs: 1e-30, rel: 6.0 * EPS }.check(&format!("silu {isa:?}"), &x, &silu_exact, &out);
        silu_backward_with(isa, &x, &ones, &mut out);
        ErrorBound { abs: 2e-7, rel: 8.0 * EPS }.check(&format!("silu' {isa:?}"), &x, &silu_grad_exact, &out);
    }
}

#[test]
fn backward_kernels_scale_by_the_upstream_gradient_and_handle_tails() {
    for isa in isa::supported() {
        for len in 0..40 {
            let x = values(len as u64, len);
            let dy = values(len as u64 + 7, len);
            let (mut fast, mut reference) = (vec![0.0; len], vec![0.0; len]);
            gelu_backward_with(isa, &x, &dy, &mut fast);
            gelu_backward_reference(&x, &dy, &mut reference);
            for i in 0..len {
                assert!((fast[i] - reference[i]).abs() <= 1e-6, "{isa:?} len {len} i {i}");
            }
            silu_backward_with(isa, &x, &dy, &mut fast);
            silu_backward_reference(&x, &dy, &mut reference);
            for i in 0..len {
                assert!((fast[i] - reference[i]).abs() <= 1e-6, "{isa:?} len {len} i {i}");
            }
        }
    }
}
