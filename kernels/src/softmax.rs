//! Row-wise softmax and log-softmax over contiguous rows of length `cols`.

/// `out[r] = softmax(x[r])` for each row; max-subtracted, so large inputs do not overflow.
pub fn softmax_rows(x: &[f32], out: &mut [f32], cols: usize) {
    softmax_rows_reference(x, out, cols)
}

/// `out[r] = log_softmax(x[r])` for each row.
pub fn log_softmax_rows(x: &[f32], out: &mut [f32], cols: usize) {
    log_softmax_rows_reference(x, out, cols)
}

/// Plain twin of [`softmax_rows`].
pub fn softmax_rows_reference(x: &[f32], out: &mut [f32], cols: usize) {
    assert_eq!(x.len(), out.len());
    if cols == 0 {
        return;
    }
    for (row, dst) in x.chunks_exact(cols).zip(out.chunks_exact_mut(cols)) {
        let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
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
        let sum: f32 = row.iter().map(|&v| (v - max).exp()).sum();
        let log_norm = max + sum.ln();
        for (d, &v) in dst.iter_mut().zip(row) {
            *d = v - log_norm;
        }
    }
}
