//! Layer normalisation over contiguous rows of length `cols`, forward and backward.
//!
//! Forward saves per-row `mean` and `rstd = 1 / sqrt(var + eps)` (biased variance) for the backward.

/// `y = (x - mean) * rstd * gamma + beta`; `gamma`/`beta` of length `cols`, or `None` for no affine.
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
    layer_norm_forward_reference(x, cols, gamma, beta, eps, y, mean, rstd)
}

/// Gradients of [`layer_norm_forward`]: writes `dx`, and accumulates `dgamma`/`dbeta` when given.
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
    layer_norm_backward_reference(x, dy, cols, gamma, mean, rstd, dx, dgamma, dbeta)
}

/// Plain twin of [`layer_norm_forward`].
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
