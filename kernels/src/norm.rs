//! Layer normalisation over contiguous rows of length `cols`, forward and backward.
//!
//! Forward saves per-row `mean` and `rstd = 1 / sqrt(var + eps)` (biased variance) for the backward.
//! The fast path is two vector passes per row forward (mean, then centred variance, then the output in
//! the same sweep as nothing else needs it) and two backward; tails are masked loads whose padding lanes
//! contribute zero.
//!
//! Rows split over the rayon pool in fixed groups. The backward's `dgamma`/`dbeta` are summed per block of
//! rows ([`crate::elementwise::SUM_BLOCK_ROWS`] or more), then the blocks' partials added in block order,
//! so the bits never depend on the thread count.

use rayon::prelude::*;

use crate::elementwise::{whole_rows, CHUNK, SUM_BLOCK_ROWS};
use crate::isa::{self, Isa};
use crate::par::for_each_chunk;
use crate::simd::{dispatch, Simd, SimdOp};
use crate::Par;

/// `y = (x - mean) * rstd * gamma + beta`; `gamma`/`beta` of length `cols`, or `None` for no affine.
#[allow(clippy::too_many_arguments)]
pub fn layer_norm_forward(
    x: &[f32],
    cols: usize,
    gamma: Option<&[f32]>,
    beta: Option<&[f32]>,
    eps: f32,
    y: &mut [f32],
    mean: &mut [f32],
    rstd: &mut [f32],
) {
    layer_norm_forward_with(isa::active(), x, cols, gamma, beta, eps, y, mean, rstd)
}

/// [`layer_norm_forward`] on an explicit instruction set.
#[allow(clippy::too_many_arguments)]
pub fn layer_norm_forward_with(
    isa: Isa,
    x: &[f32],
    cols: usize,
    gamma: Option<&[f32]>,
    beta: Option<&[f32]>,
    eps: f32,
    y: &mut [f32],
    mean: &mut [f32],
    rstd: &mut [f32],
) {
    let rows = mean.len();
    assert_eq!(x.len(), rows * cols);
    assert_eq!(y.len(), rows * cols);
    assert_eq!(rstd.len(), rows);
    assert!(gamma.is_none_or(|g| g.len() == cols) && beta.is_none_or(|b| b.len() == cols));
    if cols == 0 {
        return dispatch(isa, Forward { x, cols, gamma, beta, eps, y, mean, rstd });
    }
    let rows = whole_rows(cols) / cols;
    y.par_chunks_mut(rows * cols)
        .zip(mean.par_chunks_mut(rows))
        .zip(rstd.par_chunks_mut(rows))
        .enumerate()
        .for_each(|(i, ((y, mean), rstd))| {
            let x = &x[i * rows * cols..][..y.len()];
            dispatch(isa, Forward { x, cols, gamma, beta, eps, y, mean, rstd })
        })
}

/// Gradients of [`layer_norm_forward`]: writes `dx`, and accumulates `dgamma`/`dbeta` when given.
#[allow(clippy::too_many_arguments)]
pub fn layer_norm_backward(
    x: &[f32],
    dy: &[f32],
    cols: usize,
    gamma: Option<&[f32]>,
    mean: &[f32],
    rstd: &[f32],
    dx: &mut [f32],
    dgamma: Option<&mut [f32]>,
    dbeta: Option<&mut [f32]>,
) {
    layer_norm_backward_with(isa::active(), x, dy, cols, gamma, mean, rstd, dx, dgamma, dbeta)
}

/// [`layer_norm_backward`] on an explicit instruction set.
#[allow(clippy::too_many_arguments)]
pub fn layer_norm_backward_with(
    isa: Isa,
    x: &[f32],
    dy: &[f32],
    cols: usize,
    gamma: Option<&[f32]>,
    mean: &[f32],
    rstd: &[f32],
    dx: &mut [f32],
    mut dgamma: Option<&mut [f32]>,
    mut dbeta: Option<&mut [f32]>,
) {
    let rows = mean.len();
    assert_eq!(x.len(), rows * cols);
    assert_eq!(dy.len(), rows * cols);
    assert_eq!(dx.len(), rows * cols);
    assert_eq!(rstd.len(), rows);
    assert!(gamma.is_none_or(|g| g.len() == cols));
    assert!(
        dgamma.as_ref().is_none_or(|g| g.len() == cols) && dbeta.as_ref().is_none_or(|b| b.len() == cols)
    );
    if rows == 0 || cols == 0 {
        return;
    }
    let block = (CHUNK / cols).max(SUM_BLOCK_ROWS);
    let block_of = |start: usize, len: usize| {
        let r = start / cols..(start + len) / cols;
        (&x[start..start + len], &dy[start..start + len], &mean[r.clone()], &rstd[r])
    };
    if dgamma.is_none() && dbeta.is_none() {
        return for_each_chunk(Par::Rayon, dx, block * cols, |start, dx| {
            let (x, dy, mean, rstd) = block_of(start, dx.len());
            dispatch(isa, Backward { x, dy, cols, gamma, mean, rstd, dx, dgamma: None, dbeta: None })
        });
    }
    // Per block: its dgamma and dbeta partials side by side.
    let (want_gamma, want_beta) = (dgamma.is_some(), dbeta.is_some());
    let mut partials = vec![0.0; rows.div_ceil(block) * 2 * cols];
    dx.par_chunks_mut(block * cols).zip(partials.par_chunks_mut(2 * cols)).enumerate().for_each(
        |(b, (dx, part))| {
            let (x, dy, mean, rstd) = block_of(b * block * cols, dx.len());
            let (pg, pb) = part.split_at_mut(cols);
            let (dgamma, dbeta) = (want_gamma.then_some(pg), want_beta.then_some(pb));
            dispatch(isa, Backward { x, dy, cols, gamma, mean, rstd, dx, dgamma, dbeta })
        },
    );
    for part in partials.chunks_exact(2 * cols) {
        let (pg, pb) = part.split_at(cols);
        if let Some(dg) = dgamma.as_deref_mut() {
            dg.iter_mut().zip(pg).for_each(|(d, p)| *d += p);
        }
        if let Some(db) = dbeta.as_deref_mut() {
            db.iter_mut().zip(pb).for_each(|(d, p)| *d += p);
        }
    }
}

struct Forward<'a> {
    x: &'a [f32],
    cols: usize,
    gamma: Option<&'a [f32]>,
    beta: Option<&'a [f32]>,
    eps: f32,
    y: &'a mut [f32],
    mean: &'a mut [f32],
    rstd: &'a mut [f32],
}

impl SimdOp for Forward<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let n = self.cols;
        let gamma = self.gamma.map(|g| g.as_ptr());
        let beta = self.beta.map(|b| b.as_ptr());
        for r in 0..self.mean.len() {
            let src = self.x.as_ptr().add(r * n);
            let dst = self.y.as_mut_ptr().add(r * n);
            let mut sum = S::splat(0.0);
            for i in (0..n).step_by(S::LANES) {
                sum = S::add(sum, S::load_n(src.add(i), S::LANES.min(n - i), 0.0));
            }
            let m = S::reduce_add(sum) / n as f32;
            let mut sq = S::splat(0.0);
            for i in (0..n).step_by(S::LANES) {
                let d = S::sub(S::load_n(src.add(i), S::LANES.min(n - i), m), S::splat(m));
                sq = S::fma(d, d, sq);
            }
            let s = 1.0 / (S::reduce_add(sq) / n as f32 + self.eps).sqrt();
            self.mean[r] = m;
            self.rstd[r] = s;
            for i in (0..n).step_by(S::LANES) {
                let lanes = S::LANES.min(n - i);
                let mut v = S::mul(S::sub(S::load_n(src.add(i), lanes, 0.0), S::splat(m)), S::splat(s));
                if let Some(g) = gamma {
                    v = S::mul(v, S::load_n(g.add(i), lanes, 0.0));
                }
                if let Some(b) = beta {
                    v = S::add(v, S::load_n(b.add(i), lanes, 0.0));
                }
                S::store_n(dst.add(i), lanes, v);
            }
        }
    }
}

struct Backward<'a> {
    x: &'a [f32],
    dy: &'a [f32],
    cols: usize,
    gamma: Option<&'a [f32]>,
    mean: &'a [f32],
    rstd: &'a [f32],
    dx: &'a mut [f32],
    dgamma: Option<&'a mut [f32]>,
    dbeta: Option<&'a mut [f32]>,
}

impl SimdOp for Backward<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let n = self.cols;
        let gamma = self.gamma.map(|g| g.as_ptr());
        let dgamma = self.dgamma.map(|g| g.as_mut_ptr());
        let dbeta = self.dbeta.map(|b| b.as_mut_ptr());
        for r in 0..self.mean.len() {
            let (m, s) = (S::splat(self.mean[r]), S::splat(self.rstd[r]));
            let (x, dy) = (self.x.as_ptr().add(r * n), self.dy.as_ptr().add(r * n));
            let dx = self.dx.as_mut_ptr().add(r * n);
            // xhat = (x - m) s; dxhat = dy gamma; dx = s (dxhat - mean(dxhat) - xhat mean(dxhat xhat)).
            let (mut sum_dxhat, mut sum_dxhat_xhat) = (S::splat(0.0), S::splat(0.0));
            for i in (0..n).step_by(S::LANES) {
                let lanes = S::LANES.min(n - i);
                let xhat = S::mul(S::sub(S::load_n(x.add(i), lanes, 0.0), m), s);
                let g = S::load_n(dy.add(i), lanes, 0.0);
                let dxhat = match gamma {
                    Some(gamma) => S::mul(g, S::load_n(gamma.add(i), lanes, 0.0)),
                    None => g,
                };
                sum_dxhat = S::add(sum_dxhat, dxhat);
                sum_dxhat_xhat = S::fma(dxhat, xhat, sum_dxhat_xhat);
                if let Some(dg) = dgamma {
                    S::store_n(dg.add(i), lanes, S::fma(g, xhat, S::load_n(dg.add(i), lanes, 0.0)));
                }
                if let Some(db) = dbeta {
                    S::store_n(db.add(i), lanes, S::add(g, S::load_n(db.add(i), lanes, 0.0)));
                }
            }
            let mean_dxhat = S::splat(S::reduce_add(sum_dxhat) / n as f32);
            let mean_dxhat_xhat = S::splat(S::reduce_add(sum_dxhat_xhat) / n as f32);
            for i in (0..n).step_by(S::LANES) {
                let lanes = S::LANES.min(n - i);
                let xhat = S::mul(S::sub(S::load_n(x.add(i), lanes, 0.0), m), s);
                let g = S::load_n(dy.add(i), lanes, 0.0);
                let dxhat = match gamma {
                    Some(gamma) => S::mul(g, S::load_n(gamma.add(i), lanes, 0.0)),
                    None => g,
                };
                let centred = S::sub(S::sub(dxhat, mean_dxhat), S::mul(xhat, mean_dxhat_xhat));
                S::store_n(dx.add(i), lanes, S::mul(s, centred));
            }
        }
    }
}

/// Plain twin of [`layer_norm_forward`].
#[allow(clippy::too_many_arguments)]
pub fn layer_norm_forward_reference(
    x: &[f32],
    cols: usize,
    gamma: Option<&[f32]>,
    beta: Option<&[f32]>,
    eps: f32,
    y: &mut [f32],
    mean: &mut [f32],
    rstd: &mut [f32],
) {
    let rows = mean.len();
    assert_eq!(x.len(), rows * cols);
    assert_eq!(y.len(), rows * cols);
    assert_eq!(rstd.len(), rows);
    for r in 0..rows {
        let row = &x[r * cols..(r + 1) * cols];
        let m = row.iter().sum::<f32>() / cols as f32;
        let var = row.iter().map(|&v| (v - m) * (v - m)).sum::<f32>() / cols as f32;
        let s = 1.0 / (var + eps).sqrt();
        mean[r] = m;
        rstd[r] = s;
        for c in 0..cols {
            let g = gamma.map_or(1.0, |g| g[c]);
            let b = beta.map_or(0.0, |b| b[c]);
            y[r * cols + c] = (row[c] - m) * s * g + b;
        }
    }
}

/// Plain twin of [`layer_norm_backward`].
#[allow(clippy::too_many_arguments)]
pub fn layer_norm_backward_reference(
    x: &[f32],
    dy: &[f32],
    cols: usize,
    gamma: Option<&[f32]>,
    mean: &[f32],
    rstd: &[f32],
    dx: &mut [f32],
    mut dgamma: Option<&mut [f32]>,
    mut dbeta: Option<&mut [f32]>,
) {
    let rows = mean.len();
    assert_eq!(x.len(), rows * cols);
    assert_eq!(dy.len(), rows * cols);
    assert_eq!(dx.len(), rows * cols);
    for r in 0..rows {
        let (m, s) = (mean[r], rstd[r]);
        let base = r * cols;
        // xhat = (x - m) s; dxhat = dy * gamma; dx = s (dxhat - mean(dxhat) - xhat mean(dxhat xhat)).
        let mut sum_dxhat = 0.0f32;
        let mut sum_dxhat_xhat = 0.0f32;
        for c in 0..cols {
            let xhat = (x[base + c] - m) * s;
            let dxhat = dy[base + c] * gamma.map_or(1.0, |g| g[c]);
            sum_dxhat += dxhat;
            sum_dxhat_xhat += dxhat * xhat;
            if let Some(dg) = dgamma.as_deref_mut() {
                dg[c] += dy[base + c] * xhat;
            }
            if let Some(db) = dbeta.as_deref_mut() {
                db[c] += dy[base + c];
            }
        }
        let n = cols as f32;
        for c in 0..cols {
            let xhat = (x[base + c] - m) * s;
            let dxhat = dy[base + c] * gamma.map_or(1.0, |g| g[c]);
            dx[base + c] = s * (dxhat - sum_dxhat / n - xhat * sum_dxhat_xhat / n);
        }
    }
}
