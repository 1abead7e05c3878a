//! Packing: copies a block of A or B into the panel layout a micro-kernel reads with unit stride.
//!
//! A block of `rows x kc` becomes `ceil(rows / MR)` panels, each `kc` groups of `MR` floats (column `p` of
//! the panel, rows in order). A block of `kc x cols` becomes `ceil(cols / NR)` panels, each `kc` groups of
//! `NR` floats (row `p`). Missing rows/columns of the last panel are zero, so the kernel needs no edge code.
//! Any strides work; the loop order follows the unit-stride direction of the source when there is one.
//! Rows that are contiguous (row-major or gathered A) go through [`pack_rows`], or the SIMD twin a
//! micro-kernel may provide (AVX-512 and AVX2 transpose 16 x 16 and 8 x 8 blocks in registers).

use crate::gemm::MatRef;

/// Packs rows `r0..r0 + mr` (those past `a.rows` as zeros), depth `p0..p0 + kc`, of an A with any
/// strides into the `mr`-panel `out` (`mr * kc` floats). The driver sends unit-column-stride A to the
/// micro-kernel's row packer instead (see [`pack_rows`]).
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

/// Most rows a micro-kernel panel holds (sizes the row-start arrays of [`pack_rows`]).
pub(crate) const MAX_MR: usize = 16;

/// Packs `kc` consecutive floats from each start in `rows` (at most `mr` rows, those missing as zeros) into
/// one `mr`-panel `out` (`mr * kc` floats): row-major A and the gathered rows of a sparse convolution,
/// whose gather thus needs no copy of its own. The plain twin of the micro-kernels' SIMD packers.
///
/// # Safety
/// Each `rows[i]` addresses `kc` readable floats.
pub(crate) unsafe fn pack_rows(rows: &[*const f32], kc: usize, mr: usize, out: &mut [f32]) {
    debug_assert!(rows.len() <= mr && out.len() == mr * kc);
    if rows.len() < mr {
        out.fill(0.0);
    }
    for p in 0..kc {
        for (i, &row) in rows.iter().enumerate() {
            out[p * mr + i] = *row.add(p);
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
        if b.col_stride == 1 && valid == nr && nr.is_multiple_of(8) {
            // Whole panel rows as fixed-size copies, which compile to vector moves: a `memmove` call
            // per row took 4 % of attention's backward, whose B operands are 84 x 128 score tiles.
            for p in 0..kc {
                let src = b.data.as_ptr().add((p0 + p) * b.row_stride + c0);
                let dst = out.as_mut_ptr().add(p * nr);
                for c in (0..nr).step_by(8) {
                    dst.add(c)
                        .cast::<[f32; 8]>()
                        .write_unaligned(src.add(c).cast::<[f32; 8]>().read_unaligned());
                }
            }
        } else if b.col_stride == 1 {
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
