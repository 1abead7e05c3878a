//! Elementwise kernels: unary maps and their backward passes within stated bounds of f64 on every ISA,
//! binary broadcasts and strided copies bit-equal to their twins, sums against f64, and every parallel
//! kernel bit-identical on 1 and 2 threads and `Par::Seq`.

use crate::support::{bits, values, with_threads, ErrorBound, Tolerance};
use rigel_kernels::elementwise::*;
use rigel_kernels::isa;
use rigel_kernels::vecmath::erf_f64;
use rigel_kernels::Par;

const EPS: f64 = f32::EPSILON as f64;

/// A shape or a list of axes.
type Axes = &'static [usize];

/// Each op with its input range and the bound on its error against [`exact`].
fn cases() -> Vec<(Unary, (f32, f32), ErrorBound)> {
    let close = ErrorBound { abs: 1e-6, rel: 4.0 * EPS };
    let exact_ops = ErrorBound { abs: 0.0, rel: EPS };
    let ops = [
        (Unary::Neg, (-4.0, 4.0), exact_ops),
        (Unary::Exp, (-8.0, 8.0), ErrorBound { abs: 0.0, rel: 4.0 * EPS }),
        (Unary::Log, (0.05, 8.0), close),
        (Unary::Sqrt, (0.05, 8.0), ErrorBound { abs: 0.0, rel: 2.0 * EPS }),
        (Unary::Rsqrt, (0.05, 8.0), ErrorBound { abs: 0.0, rel: 4.0 * EPS }),
        (Unary::Abs, (-4.0, 4.0), exact_ops),
        (Unary::Sigmoid, (-12.0, 12.0), ErrorBound { abs: 1e-7, rel: 6.0 * EPS }),
        (Unary::Tanh, (-10.0, 10.0), ErrorBound { abs: 1e-7, rel: 6.0 * EPS }),
        (Unary::Relu, (-4.0, 4.0), exact_ops),
        (Unary::GeluErf, (-8.0, 8.0), ErrorBound { abs: 2e-6, rel: 4.0 * EPS }),
        (Unary::GeluTanh, (-8.0, 8.0), ErrorBound { abs: 1e-7, rel: 8.0 * EPS }),
        (Unary::Silu, (-12.0, 12.0), ErrorBound { abs: 2e-7, rel: 8.0 * EPS }),
        (Unary::Powf(1.7), (0.05, 4.0), close),
        (Unary::Clamp(-0.5, 0.7), (-2.0, 2.0), exact_ops),
        (Unary::Affine { mul: -1.5, add: 0.25 }, (-4.0, 4.0), close),
    ];
    ops.to_vec()
}

/// `(f(x), f'(x))` in f64.
fn exact(op: Unary, x: f64) -> (f64, f64) {
    let sigmoid = |x: f64| 1.0 / (1.0 + (-x).exp());
    let (c, a) = ((2.0 / std::f64::consts::PI).sqrt(), 0.044715);
    match op {
        Unary::Neg => (-x, -1.0),
        Unary::Exp => (x.exp(), x.exp()),
        Unary::Log => (x.ln(), 1.0 / x),
        Unary::Sqrt => (x.sqrt(), 0.5 / x.sqrt()),
        Unary::Rsqrt => (1.0 / x.sqrt(), -0.5 / (x * x.sqrt())),
        Unary::Abs => (
            x.abs(),
            if x > 0.0 {
                1.0
            } else if x < 0.0 {
                -1.0
            } else {
                0.0
            },
        ),
        Unary::Sigmoid => (sigmoid(x), sigmoid(x) * (1.0 - sigmoid(x))),
        Unary::Tanh => (x.tanh(), 1.0 - x.tanh() * x.tanh()),
        Unary::Relu => (x.max(0.0), (x > 0.0) as u8 as f64),
        Unary::GeluErf => {
            let cdf = 0.5 * (1.0 + erf_f64(x / std::f64::consts::SQRT_2));
            (x * cdf, cdf + x * (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt())
        }
        Unary::GeluTanh => {
            let t = (c * (x + a * x * x * x)).tanh();
            (0.5 * x * (1.0 + t), 0.5 * (1.0 + t) + 0.5 * x * (1.0 - t * t) * c * (1.0 + 3.0 * a * x * x))
        }
        Unary::Silu => (x * sigmoid(x), sigmoid(x) * (1.0 + x * (1.0 - sigmoid(x)))),
        Unary::Powf(p) => (x.powf(p as f64), p as f64 * x.powf(p as f64 - 1.0)),
        Unary::Clamp(lo, hi) => {
            (x.clamp(lo as f64, hi as f64), (lo as f64 <= x && x <= hi as f64) as u8 as f64)
        }
        Unary::Affine { mul, add } => (mul as f64 * x + add as f64, mul as f64),
    }
}

fn sweep((lo, hi): (f32, f32), count: usize) -> Vec<f32> {
    (0..count).map(|i| lo + (hi - lo) * (i as f32 / (count - 1) as f32)).collect()
}

#[test]
fn unary_forward_and_backward_meet_their_bounds_on_every_isa() {
    for (op, range, bound) in cases() {
        // An odd length: many chunks and a masked tail.
        let x = sweep(range, 3 * CHUNK + 7);
        let ones = vec![1.0f32; x.len()];
        let (want, want_grad): (Vec<f64>, Vec<f64>) = x.iter().map(|&v| exact(op, v as f64)).unzip();
        for isa in isa::supported() {
            let (mut y, mut dx) = (vec![0.0; x.len()], vec![0.0; x.len()]);
            unary_with(isa, op, &x, &mut y, Par::Rayon);
            bound.check(&format!("{op:?} {isa:?}"), &x, &want, &y);
            let saved = if op.backward_uses_output() { &y } else { &x };
            unary_backward_with(isa, op, saved, &ones, &mut dx, Par::Rayon);
            // The derivative from saved outputs carries the output's error, scaled by at most a few (and
            // `1 - y^2` near |y| = 1 is a few ulp of 1).
            let grad_bound =
                ErrorBound { abs: (2.0 * bound.abs).max(8.0 * EPS), rel: 4.0 * bound.rel.max(EPS) };
            grad_bound.check(&format!("{op:?}' {isa:?}"), &x, &want_grad, &dx);
        }
        let (mut reference, mut reference_grad) = (vec![0.0; x.len()], vec![0.0; x.len()]);
        unary_reference(op, &x, &mut reference);
        unary_backward_reference(op, &x, &ones, &mut reference_grad);
        ErrorBound { abs: 1e-6, rel: 4.0 * EPS }.check(&format!("{op:?} reference"), &x, &want, &reference);
    }
}

#[test]
fn unary_tails_and_threads_give_the_same_bits() {
    for (op, (lo, hi), _) in cases() {
        for len in (0..=40).chain([CHUNK - 1, CHUNK + 1]) {
            let x: Vec<f32> =
                values(len as u64, len).iter().map(|v| lo + (hi - lo) * (v + 1.0) / 2.0).collect();
            let dy = values(len as u64 + 1, len);
            for isa in isa::supported() {
                let run = |par: Par| {
                    let (mut y, mut dx) = (vec![0.0; len], vec![0.0; len]);
                    unary_with(isa, op, &x, &mut y, par);
                    let saved = if op.backward_uses_output() { &y } else { &x };
                    unary_backward_with(isa, op, saved, &dy, &mut dx, par);
                    (bits(&y), bits(&dx))
                };
                let seq = run(Par::Seq);
                assert_eq!(seq, with_threads(2, || run(Par::Rayon)), "{op:?} {isa:?} len {len}");
                // Element i of a tail equals element i computed in a full vector.
                let mut alone = [0.0f32; 1];
                if len > 0 {
                    unary_with(isa, op, &x[len - 1..], &mut alone, Par::Seq);
                    assert_eq!(alone[0].to_bits(), seq.0[len - 1], "{op:?} {isa:?} len {len} last");
                }
            }
        }
    }
}

#[test]
fn tanh_backward_reads_the_saved_output_and_gelu_tanh_reads_the_input() {
    assert!(Unary::Tanh.backward_uses_output() && !Unary::GeluTanh.backward_uses_output());
    let (x, dy) = ([0.5f32, -1.0], [1.0f32, 2.0]);
    let mut dx = [0.0; 2];
    // Tanh's derivative 1 - y^2 from the output y.
    unary_backward(Unary::Tanh, &[0.5, 0.0], &dy, &mut dx, Par::Seq);
    assert_eq!(dx, [0.75, 2.0]);
    unary_backward(Unary::GeluTanh, &x, &dy, &mut dx, Par::Seq);
    let (_, d0) = exact(Unary::GeluTanh, 0.5);
    assert!((dx[0] as f64 - d0).abs() < 1e-6, "{dx:?}");
}

#[test]
fn bias_and_activation_in_one_pass_give_the_bits_of_the_two_passes() {
    for (op, (lo, hi), _) in cases() {
        for (rows, cols) in [(3, 1), (5, 17), (40, 1000), (3, CHUNK + 3)] {
            let x: Vec<f32> =
                values(cols as u64, rows * cols).iter().map(|v| lo + (hi - lo) * (v + 1.0) / 4.0).collect();
            let bias: Vec<f32> = values(7, cols).iter().map(|v| (hi - lo) * (v + 1.0) / 4.0).collect();
            let dy = values(8, rows * cols);
            let mut reference = vec![0.0; x.len()];
            bias_unary_reference(op, &x, &bias, &mut reference);
            for isa in isa::supported() {
                // Unfused: z = x + bias (broadcast), y = op(z), dz = dy op'(saved).
                let (mut z, mut y, mut dz) = (vec![0.0; x.len()], vec![0.0; x.len()], vec![0.0; x.len()]);
                let strides = [cols, 1];
                let a = Strided { data: &x, offset: 0, strides: &strides };
                let b = Strided { data: &bias, offset: 0, strides: &[0, 1] };
                binary_with(isa, Binary::Add, &[rows, cols], a, b, &mut z, Par::Seq);
                unary_with(isa, op, &z, &mut y, Par::Seq);
                let saved = if op.backward_uses_output() { &y } else { &z };
                unary_backward_with(isa, op, saved, &dy, &mut dz, Par::Seq);
                let what = format!("{op:?} [{rows}, {cols}] {isa:?}");
                let (mut fused, mut fused_dz) = (vec![0.0; x.len()], vec![0.0; x.len()]);
                with_threads(2, || {
                    bias_unary_with(isa, op, &x, &bias, &mut fused, Par::Rayon);
                    bias_unary_backward_with(isa, op, &x, &bias, &fused, &dy, &mut fused_dz, Par::Rayon);
                });
                assert_eq!(bits(&fused), bits(&y), "{what}");
                assert_eq!(bits(&fused_dz), bits(&dz), "{what} backward");
                // The plain twin agrees with the fast path within the ops' bounds (checked above).
                assert!(
                    reference.iter().zip(&y).all(|(r, f)| (r - f).abs() <= 1e-5 * (1.0 + r.abs())),
                    "{what}"
                );
            }
        }
    }
}

/// A view of `shape` over a fresh buffer: `perm` orders the storage axes (a transpose when not the
/// identity), `broadcast` axes get stride 0, `step` spaces the elements of the last storage axis.
fn view(
    shape: &[usize],
    perm: &[usize],
    broadcast: &[usize],
    step: usize,
    seed: u64,
) -> (Vec<f32>, Vec<usize>) {
    let mut strides = vec![0; shape.len()];
    let mut size = step;
    for &axis in perm.iter().rev() {
        if broadcast.contains(&axis) {
            continue;
        }
        strides[axis] = size;
        size *= shape[axis];
    }
    (values(seed, size.max(1) + 3), strides)
}

#[test]
fn binary_broadcasts_through_strides_and_matches_its_twin_bit_for_bit() {
    let shapes: [(Axes, Axes, Axes, Axes); 7] = [
        // shape, b's broadcast axes, a's storage order, b's storage order
        (&[5, 7], &[0], &[0, 1], &[0, 1]),
        (&[37, 1000], &[0], &[0, 1], &[0, 1]),
        (&[4, 3, 33], &[1], &[2, 0, 1], &[0, 1, 2]),
        (&[9, 17], &[1], &[1, 0], &[0, 1]),
        (&[3, 5, 2], &[], &[2, 1, 0], &[0, 2, 1]),
        (&[1, 1], &[0, 1], &[0, 1], &[0, 1]),
        (&[2, CHUNK + 5], &[], &[0, 1], &[0, 1]),
    ];
    for (shape, b_broadcast, a_perm, b_perm) in shapes {
        let n: usize = shape.iter().product();
        for step in [1, 2] {
            let (a_data, a_strides) = view(shape, a_perm, &[], step, 1);
            let (b_data, b_strides) = view(shape, b_perm, b_broadcast, 1, 2);
            let b_data: Vec<f32> = b_data.iter().map(|v| v + 1.5).collect();
            let a = Strided { data: &a_data, offset: 1, strides: &a_strides };
            let b = Strided { data: &b_data, offset: 2, strides: &b_strides };
            for op in [Binary::Add, Binary::Sub, Binary::Mul, Binary::Div] {
                let mut want = vec![0.0; n];
                binary_reference(op, shape, a, b, &mut want);
                for isa in isa::supported() {
                    let mut got = vec![0.0; n];
                    binary_with(isa, op, shape, a, b, &mut got, Par::Seq);
                    assert_eq!(bits(&got), bits(&want), "{op:?} {shape:?} {isa:?} step {step}");
                    with_threads(2, || binary_with(isa, op, shape, a, b, &mut got, Par::Rayon));
                    assert_eq!(bits(&got), bits(&want), "{op:?} {shape:?} {isa:?} 2 threads");
                }
            }
        }
    }
}

#[test]
fn strided_copies_transpose_broadcast_and_step_like_their_twin() {
    let cases: [(Axes, Axes, Axes, usize); 9] = [
        (&[300, 70], &[1, 0], &[], 1),
        (&[1000, 37], &[1, 0], &[], 1),
        (&[3, 17, 20], &[0, 2, 1], &[], 1),
        (&[4, 5, 6, 7], &[0, 2, 1, 3], &[], 1),
        (&[4, 5, 6, 7], &[3, 1, 0, 2], &[], 1),
        (&[33, 65], &[0, 1], &[0], 1),
        (&[33, 65], &[0, 1], &[1], 1),
        (&[33, 65], &[0, 1], &[], 3),
        (&[2, 3], &[1, 0], &[], 2),
    ];
    for (shape, perm, broadcast, step) in cases {
        let n: usize = shape.iter().product();
        let (data, strides) = view(shape, perm, broadcast, step, 5);
        let src = Strided { data: &data, offset: 3, strides: &strides };
        let mut want = vec![0.0; n];
        copy_strided_reference(shape, src, &mut want);
        for isa in isa::supported() {
            let mut got = vec![0.0; n];
            copy_strided_with(isa, shape, src, &mut got, Par::Seq);
            assert_eq!(bits(&got), bits(&want), "{shape:?} perm {perm:?} {isa:?}");
            with_threads(2, || copy_strided_with(isa, shape, src, &mut got, Par::Rayon));
            assert_eq!(bits(&got), bits(&want), "{shape:?} perm {perm:?} {isa:?} 2 threads");
        }
    }
}

#[test]
#[should_panic(expected = "overruns")]
fn a_view_past_its_storage_is_refused() {
    let data = [0.0; 5];
    let mut out = [0.0; 6];
    copy_strided(&[2, 3], Strided { data: &data, offset: 0, strides: &[3, 1] }, &mut out, Par::Seq);
}

#[test]
fn sums_over_any_middle_axis_match_f64_and_ignore_the_thread_count() {
    let shapes = [
        (1, 1, 1),
        (3, 17, 1),
        (2, 3 * CHUNK + 5, 1),
        (1, 1000, 33),
        (1, 4099, 1024),
        (5, 130, 7),
        (7, 3, 2 * CHUNK + 1),
        (1, 0, 4),
    ];
    for (outer, mid, inner) in shapes {
        let x = values((outer * mid + inner) as u64, outer * mid * inner);
        let mut reference = vec![0.0; outer * inner];
        sum_axis_reference(&x, (outer, mid, inner), &mut reference);
        let (mut exact, mut scale) = (vec![0.0f64; outer * inner], vec![0.0f64; outer * inner]);
        for o in 0..outer {
            for m in 0..mid {
                for i in 0..inner {
                    exact[o * inner + i] += x[(o * mid + m) * inner + i] as f64;
                    scale[o * inner + i] += (x[(o * mid + m) * inner + i] as f64).abs();
                }
            }
        }
        for isa in isa::supported() {
            let run = |par: Par| {
                let mut out = vec![0.0; outer * inner];
                sum_axis_with(isa, &x, (outer, mid, inner), &mut out, par);
                out
            };
            let seq = run(Par::Seq);
            let what = format!("sum [{outer}, {mid}, {inner}] {isa:?}");
            // The blocked order: within a block's rows plus across the blocks, far below `mid` roundings.
            let rounds =
                (mid.min(SUM_BLOCK_ROWS.max(CHUNK / inner.max(1))) + mid.div_ceil(SUM_BLOCK_ROWS)) as f64;
            Tolerance { ratio: 0.0, ulps: rounds }.check(&what, &exact, &reference, &seq, &scale);
            assert_eq!(bits(&seq), bits(&with_threads(2, || run(Par::Rayon))), "{what}: 2 threads");
            assert_eq!(bits(&seq), bits(&with_threads(1, || run(Par::Rayon))), "{what}: 1 thread");
        }
    }
}

#[test]
fn outputs_larger_than_the_last_cache_are_streamed_with_the_same_bits() {
    // Just past the size from which outputs are stored past the caches, and misaligned by 3 floats.
    let l3 = rigel_kernels::cache::detected().l3.unwrap_or(32 << 20);
    let cols = 1000;
    let rows = (l3 / 4).div_ceil(cols) + 1;
    let n = rows * cols;
    let x = values(3, n);
    let bias = values(4, cols);
    let piece = 64 * cols;
    for isa in isa::supported() {
        let mut buffer = vec![0.0; n + 3];
        unary_with(isa, Unary::GeluTanh, &x, &mut buffer[3..], Par::Rayon);
        // Pieces far below the threshold take the plain stores.
        let mut pieces = vec![0.0; n];
        for (x, out) in x.chunks(piece).zip(pieces.chunks_mut(piece)) {
            unary_with(isa, Unary::GeluTanh, x, out, Par::Seq);
        }
        assert_eq!(bits(&buffer[3..]), bits(&pieces), "unary {isa:?}");
        let (strides, bias_strides) = ([cols, 1], [0, 1]);
        let a = Strided { data: &x, offset: 0, strides: &strides };
        let b = Strided { data: &bias, offset: 0, strides: &bias_strides };
        binary_with(isa, Binary::Add, &[rows, cols], a, b, &mut buffer[3..], Par::Rayon);
        for (k, out) in pieces.chunks_mut(piece).enumerate() {
            let a = Strided { data: &x, offset: k * piece, strides: &strides };
            binary_with(isa, Binary::Add, &[out.len() / cols, cols], a, b, out, Par::Seq);
        }
        assert_eq!(bits(&buffer[3..]), bits(&pieces), "bias add {isa:?}");
    }
}
