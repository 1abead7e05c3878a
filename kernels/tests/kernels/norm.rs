//! Layer norm forward and backward: every ISA against the reference and f64, with and without affine.

use crate::support::{values, Tolerance};
use rigel_kernels::isa::{self, Isa};
use rigel_kernels::norm::*;

struct Exact {
    y: Vec<f64>,
    dx: Vec<f64>,
    dgamma: Vec<f64>,
    dbeta: Vec<f64>,
}

fn exact(x: &[f32], dy: &[f32], cols: usize, gamma: Option<&[f32]>, beta: Option<&[f32]>, eps: f32) -> Exact {
    let rows = x.len() / cols;
    let g = |c: usize| gamma.map_or(1.0, |g| g[c] as f64);
    let (mut y, mut dx) = (vec![0.0; x.len()], vec![0.0; x.len()]);
    let (mut dgamma, mut dbeta) = (vec![0.0; cols], vec![0.0; cols]);
    for r in 0..rows {
        let row: Vec<f64> = x[r * cols..][..cols].iter().map(|&v| v as f64).collect();
        let m = row.iter().sum::<f64>() / cols as f64;
        let var = row.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / cols as f64;
        let s = 1.0 / (var + eps as f64).sqrt();
        let xhat: Vec<f64> = row.iter().map(|v| (v - m) * s).collect();
        let dxhat: Vec<f64> = (0..cols).map(|c| dy[r * cols + c] as f64 * g(c)).collect();
        let mean_dxhat = dxhat.iter().sum::<f64>() / cols as f64;
        let mean_dxhat_xhat = dxhat.iter().zip(&xhat).map(|(a, b)| a * b).sum::<f64>() / cols as f64;
        for c in 0..cols {
            y[r * cols + c] = xhat[c] * g(c) + beta.map_or(0.0, |b| b[c] as f64);
            dx[r * cols + c] = s * (dxhat[c] - mean_dxhat - xhat[c] * mean_dxhat_xhat);
            dgamma[c] += dy[r * cols + c] as f64 * xhat[c];
            dbeta[c] += dy[r * cols + c] as f64;
        }
    }
    Exact { y, dx, dgamma, dbeta }
}

/// Error scale per element: the largest exact magnitude of its row (layer norm mixes a whole row).
fn row_scale(v: &[f64], cols: usize) -> Vec<f64> {
    v.chunks(cols)
        .flat_map(|row| {
            let m = row.iter().fold(1e-30f64, |m, x| m.max(x.abs()));
            std::iter::repeat_n(m, row.len())
        })
        .collect()
}

fn check(isa: Isa, rows: usize, cols: usize, affine: bool, seed: u64) {
    // Offset inputs, so the mean is not ~0 and centring matters.
    let x: Vec<f32> = values(seed, rows * cols).iter().map(|v| 3.0 + 2.0 * v).collect();
    let dy = values(seed + 1, rows * cols);
    let gamma = values(seed + 2, cols);
    let beta = values(seed + 3, cols);
    let (gamma, beta) = if affine { (Some(&gamma[..]), Some(&beta[..])) } else { (None, None) };
    let eps = 1e-5;
    let run = |fast: bool| {
        let (mut y, mut mean, mut rstd) = (vec![0.0; x.len()], vec![0.0; rows], vec![0.0; rows]);
        let (mut dx, mut dgamma, mut dbeta) = (vec![0.0; x.len()], vec![0.5; cols], vec![0.25; cols]);
        if fast {
            layer_norm_forward_with(isa, &x, cols, gamma, beta, eps, &mut y, &mut mean, &mut rstd);
            layer_norm_backward_with(
                isa,
                &x,
                &dy,
                cols,
                gamma,
                &mean,
                &rstd,
                &mut dx,
                Some(&mut dgamma),
                Some(&mut dbeta),
            );
        } else {
            layer_norm_forward_reference(&x, cols, gamma, beta, eps, &mut y, &mut mean, &mut rstd);
            layer_norm_backward_reference(
                &x,
                &dy,
                cols,
                gamma,
                &mean,
                &rstd,
                &mut dx,
                Some(&mut dgamma),
                Some(&mut dbeta),
            );
        }
        (y, dx, dgamma, dbeta)
    };
    let (fast, reference) = (run(true), run(false));
    let e = exact(&x, &dy, cols, gamma, beta, eps);
    let what = format!("{isa:?} {rows}x{cols} affine {affine}");
    let shifted = |v: &[f64], by: f64| v.iter().map(|x| x + by).collect::<Vec<_>>();
    Tolerance::REORDERED.check(&format!("{what} y"), &e.y, &reference.0, &fast.0, &row_scale(&e.y, cols));
    Tolerance::REORDERED.check(&format!("{what} dx"), &e.dx, &reference.1, &fast.1, &row_scale(&e.dx, cols));
    let dgamma = shifted(&e.dgamma, 0.5);
    let dbeta = shifted(&e.dbeta, 0.25);
    let scale = vec![rows as f64; cols];
    Tolerance::REORDERED.check(&format!("{what} dgamma"), &dgamma, &reference.2, &fast.2, &scale);
    Tolerance::REORDERED.check(&format!("{what} dbeta"), &dbeta, &reference.3, &fast.3, &scale);
}

#[test]
fn forward_and_backward_match_reference_on_every_isa() {
    for isa in isa::supported() {
        for cols in (1..=34).chain([63, 64, 65, 768, 16389]) {
            for affine in [false, true] {
                check(isa, 5, cols, affine, cols as u64);
            }
        }
    }
}
