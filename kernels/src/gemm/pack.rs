//! Packing: copies a block of A or B into the panel layout a micro-kernel reads with unit stride.
//!
//! A block of `rows x kc` becomes `ceil(rows / MR)` panels, each `kc` groups of `MR` floats (column `p` of
//! the panel, rows in order). A block of `kc x cols` becomes `ceil(cols / NR)` panels, each `kc` groups of
//! `NR` floats (row `p`). Missing rows/columns of the last panel are zero, so the kernel needs no edge code.
//! Any strides work; the loop order follows the unit-stride direction of the source when there is one.

use crate::gemm::MatRef;

/// Packs rows `r0..r0 + panels * mr` (those past `a.rows` as zeros), depth `p0..p0 + kc`, into `out`
/// (`panels * mr * kc` floats), one `mr`-panel per `out` chunk.
pub(crate) fn pack_a_panel(a: &MatRef, r0: usize, p0: usize, kc: usize, mr: usize, out: &mut [f32]) {
    debug_assert_eq!(out.len(), mr * kc);
    let valid = a.rows.saturating_sub(r0).min(mr);
    if valid < mr {
        out.fill(0.0);
    }
    // SAFETY: rows r0..r0 + valid and depth p0..p0 + kc lie inside the view, whose bounds were checked.
    // Writes go out sequentially; the `valid` source rows are read as parallel streams (for row-major A
    // each row's cache line serves 16 consecutive p), which beats scattering the writes.
    unsafe {
        let base = a.data.as_ptr().add(r0 * a.row_stride + p0 * a.col_stride);
        for p in 0..kc {
            let src = base.add(p * a.col_stride);
            let dst = out.as_mut_ptr().add(p * mr);
            for i in 0..valid {
                *dst.add(i) = *src.add(i * a.row_stride);
            }
        }
    }
}

/// [`pack_a_panel`] for an A whose row `r` is row `rows[r]` of the row-major `x` (`cols` wide): the
/// gather of a sparse convolution happens inside the packing, with no gathered copy.
#[allow(clippy::too_many_arguments)]
pub(crate) fn pack_gathered_a_panel(
    x: &[f32],
    cols: usize,
    rows: &[u32],
    r0: usize,
    p0: usize,
    kc: usize,
    mr: usize,
    out: &mut [f32],
) {
    debug_assert_eq!(out.len(), mr * kc);
    let picked = &rows[r0.min(rows.len())..rows.len().min(r0 + mr)];
    if picked.len() < mr {
        out.fill(0.0);
    }
    for (i, &row) in picked.iter().enumerate() {
        let src = &x[row as usize * cols + p0..][..kc];
        for (p, &v) in src.iter().enumerate() {
            out[p * mr + i] = v;
        }
    }
}

/// Packs depth `p0..p0 + kc`, columns `c0..c0 + nr` (those past `b.cols` as zeros) into `out`
/// (`nr * kc` floats).
pub(crate) fn pack_b_panel(b: &MatRef, p0: usize, c0: usize, kc: usize, nr: usize, out: &mut [f32]) {
    debug_assert_eq!(out.len(), nr * kc);
    let valid = b.cols.saturating_sub(c0).min(nr);
    if valid < nr {
        out.fill(0.0);
    }
    // SAFETY: depth p0..p0 + kc and columns c0..c0 + valid lie inside the checked view.
    unsafe {
        if b.col_stride == 1 {
            for p in 0..kc {
                let src = b.data.as_ptr().add((p0 + p) * b.row_stride + c0);
                std::ptr::copy_nonoverlapping(src, out.as_mut_ptr().add(p * nr), valid);
            }
        } else {
            // Sequential writes, `valid` strided read streams (see pack_a_panel).
            let base = b.data.as_ptr().add(p0 * b.row_stride + c0 * b.col_stride);
            for p in 0..kc {
                let src = base.add(p * b.row_stride);
                let dst = out.as_mut_ptr().add(p * nr);
                for j in 0..valid {
                    *dst.add(j) = *src.add(j * b.col_stride);
                }
            }
        }
    }
}
