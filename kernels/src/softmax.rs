//! Row-wise softmax and log-softmax over contiguous rows of length `cols`.
//!
//! The fast path makes three vector passes per row: the max, then `exp(x - max)` (stored for softmax,
//! only summed for log-softmax), then the normalisation. `exp` is [`crate::vecmath`]'s (<= 2 ulp).
//! The backward passes take the saved output `y` and make two: the row's `sum(dy y)` (softmax) or
//! `sum(dy)` (log-softmax), then `dx`. Rows split over the rayon pool in fixed groups
//! (whole rows adding up to about [`crate::elementwise::CHUNK`] elements); each row is computed whole by one thread, so the bits never depend
//! on the thread count.
//!
//! A row whose entries are all `-inf` (every position masked out) has no defined distribution; rather
//! than the NaN of `-inf - -inf`, it gets the empty distribution: softmax all zeros, log-softmax all
//! `-inf` (probability 0 everywhere), in the fast paths and the references alike.

use crate::elementwise::whole_rows;
use crate::isa::{self, Isa};
use crate::par::for_each_chunk;
use crate::simd::{dispatch, Simd, SimdOp};
use crate::vecmath::exp_v;
use crate::Par;

/// `out[r] = softmax(x[r])` for each row; max-subtracted, so large inputs do not overflow. An all-`-inf`
/// row gives all zeros (see the module doc).
pub fn softmax_rows(x: &[f32], out: &mut [f32], cols: usize) {
    softmax_rows_with(isa::active(), x, out, cols)
}

/// `out[r] = log_softmax(x[r])` for each row. An all-`-inf` row gives all `-inf`.
pub fn log_softmax_rows(x: &[f32], out: &mut [f32], cols: usize) {
    log_softmax_rows_with(isa::active(), x, out, cols)
}

/// [`softmax_rows`] on an explicit instruction set.
pub fn softmax_rows_with(isa: Isa, x: &[f32], out: &mut [f32], cols: usize) {
    rows_with(isa, x, out, cols, false)
}

/// [`log_softmax_rows`] on an explicit instruction set.
pub fn log_softmax_rows_with(isa: Isa, x: &[f32], out: &mut [f32], cols: usize) {
    rows_with(isa, x, out, cols, true)
}

fn rows_with(isa: Isa, x: &[f32], out: &mut [f32], cols: usize, log: bool) {
    assert_eq!(x.len(), out.len());
    if cols > 0 {
        for_each_chunk(Par::Rayon, out, whole_rows(cols), |start, out| {
            dispatch(isa, SoftmaxRows { x: &x[start..start + out.len()], out, cols, log })
        })
    }
}

/// Gradient of [`softmax_rows`] (`log = false`: `dx = y (dy - sum(dy y))`) or of [`log_softmax_rows`]
/// (`log = true`: `dx = dy - exp(y) sum(dy)`) from the forward's output `y`, row by row.
pub fn softmax_backward_rows(y: &[f32], dy: &[f32], dx: &mut [f32], cols: usize, log: bool) {
    softmax_backward_rows_with(isa::active(), y, dy, dx, cols, log)
}

/// [`softmax_backward_rows`] on an explicit instruction set.
pub fn softmax_backward_rows_with(isa: Isa, y: &[f32], dy: &[f32], dx: &mut [f32], cols: usize, log: bool) {
    assert!(y.len() == dx.len() && dy.len() == dx.len(), "softmax backward: lengths differ");
    if cols > 0 {
        for_each_chunk(Par::Rayon, dx, whole_rows(cols), |start, dx| {
            let rows = start..start + dx.len();
            dispatch(isa, BackwardRows { y: &y[rows.clone()], dy: &dy[rows], dx, cols, log })
        })
    }
}

struct BackwardRows<'a> {
    y: &'a [f32],
    dy: &'a [f32],
    dx: &'a mut [f32],
    cols: usize,
    log: bool,
}

impl SimdOp for BackwardRows<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let n = self.cols;
        for r in 0..self.dx.len() / n {
            let (y, dy, dx) =
                (self.y.as_ptr().add(r * n), self.dy.as_ptr().add(r * n), self.dx.as_mut_ptr().add(r * n));
            let mut sum = S::splat(0.0);
            for i in (0..n).step_by(S::LANES) {
                let g = S::load_n(dy.add(i), S::LANES.min(n - i), 0.0);
                sum = if self.log {
                    S::add(sum, g)
                } else {
                    S::fma(g, S::load_n(y.add(i), S::LANES.min(n - i), 0.0), sum)
                };
            }
            let sum = S::splat(S::reduce_add(sum));
            for i in (0..n).step_by(S::LANES) {
                let lanes = S::LANES.min(n - i);
                let (v, g) = (S::load_n(y.add(i), lanes, 0.0), S::load_n(dy.add(i), lanes, 0.0));
                let d =
                    if self.log { S::sub(g, S::mul(exp_v::<S>(v), sum)) } else { S::mul(v, S::sub(g, sum)) };
                S::store_n(dx.add(i), lanes, d);
            }
        }
    }
}

struct SoftmaxRows<'a> {
    x: &'a [f32],
    out: &'a mut [f32],
    cols: usize,
    log: bool,
}

impl SimdOp for SoftmaxRows<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let n = self.cols;
        for (row, dst) in self.x.chunks_exact(n).zip(self.out.chunks_exact_mut(n)) {
            let (src, dst) = (row.as_ptr(), dst.as_mut_ptr());
            let mut max = S::splat(f32::NEG_INFINITY);
            for i in (0..n).step_by(S::LANES) {
                max = S::max(max, S::load_n(src.add(i), S::LANES.min(n - i), f32::NEG_INFINITY));
            }
            let max = S::reduce_max(max);
            if max == f32::NEG_INFINITY {
                let empty = if self.log { f32::NEG_INFINITY } else { 0.0 };
                for i in (0..n).step_by(S::LANES) {
                    S::store_n(dst.add(i), S::LANES.min(n - i), S::splat(empty));
                }
                continue;
            }
            let max = S::splat(max);
            let mut sum = S::splat(0.0);
            for i in (0..n).step_by(S::LANES) {
                let lanes = S::LANES.min(n - i);
                let e = exp_v::<S>(S::sub(S::load_n(src.add(i), lanes, f32::NEG_INFINITY), max));
                if !self.log {
                    S::store_n(dst.add(i), lanes, e);
                }
                sum = S::add(sum, e);
            }
            let sum = S::reduce_add(sum);
            if self.log {
                let log_norm = S::add(max, S::splat(sum.ln()));
                for i in (0..n).step_by(S::LANES) {
                    let lanes = S::LANES.min(n - i);
                    S::store_n(dst.add(i), lanes, S::sub(S::load_n(src.add(i), lanes, 0.0), log_norm));
                }
            } else {
                let inv = S::splat(1.0 / sum);
                for i in (0..n).step_by(S::LANES) {
                    let lanes = S::LANES.min(n - i);
                    S::store_n(dst.add(i), lanes, S::mul(S::load_n(dst.add(i), lanes, 0.0), inv));
                }
            }
        }
    }
}

/// Plain twin of [`softmax_rows`].
pub fn softmax_rows_reference(x: &[f32], out: &mut [f32], cols: usize) {
    assert_eq!(x.len(), out.len());
    if cols == 0 {
        return;
    }
    for (row, dst) in x.chunks_exact(cols).zip(out.chunks_exact_mut(cols)) {
        let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        if max == f32::NEG_INFINITY {
            dst.fill(0.0);
            continue;
        }
        let mut sum = 0.0f32;
        for (d, &v) in dst.iter_mut().zip(row) {
            *d = (v - max).exp();
            sum += *d;
        }
        let inv = 1.0 / sum;
        dst.iter_mut().for_each(|d| *d *= inv);
    }
}

/// Plain twin of [`log_softmax_rows`].
pub fn log_softmax_rows_reference(x: &[f32], out: &mut [f32], cols: usize) {
    assert_eq!(x.len(), out.len());
    if cols == 0 {
        return;
    }
    for (row, dst) in x.chunks_exact(cols).zip(out.chunks_exact_mut(cols)) {
        let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        if max == f32::NEG_INFINITY {
            dst.fill(f32::NEG_INFINITY);
            continue;
        }
        let sum: f32 = row.iter().map(|&v| (v - max).exp()).sum();
        let log_norm = max + sum.ln();
        for (d, &v) in dst.iter_mut().zip(row) {
            *d = v - log_norm;
        }
    }
}

/// Plain twin of [`softmax_backward_rows`].
pub fn softmax_backward_rows_reference(y: &[f32], dy: &[f32], dx: &mut [f32], cols: usize, log: bool) {
    if cols == 0 {
        return;
    }
    for ((y, dy), dx) in y.chunks_exact(cols).zip(dy.chunks_exact(cols)).zip(dx.chunks_exact_mut(cols)) {
        if log {
            let sum: f32 = dy.iter().sum();
            dx.iter_mut().zip(y.iter().zip(dy)).for_each(|(d, (&v, &g))| *d = g - v.exp() * sum);
        } else {
            let sum: f32 = dy.iter().zip(y).map(|(g, v)| g * v).sum();
            dx.iter_mut().zip(y.iter().zip(dy)).for_each(|(d, (&v, &g))| *d = v * (g - sum));
        }
    }
}
