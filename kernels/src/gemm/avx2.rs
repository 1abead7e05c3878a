//! AVX2 + FMA micro-kernel: 6 x 16 (12 ymm accumulators, 2 B vectors, 1 broadcast A = 15 of 16 registers).
//! Twelve independent FMA chains cover the 2 ports x 4-cycle latency of FMA.

use super::kernel::{store_block, CTile, MicroKernel};
use super::pack;
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

pub(crate) struct Avx2Kernel;

const MR: usize = 6;
const NR: usize = 16;

impl MicroKernel for Avx2Kernel {
    const MR: usize = MR;
    const NR: usize = NR;
    const KC: usize = 256;
    const MC: usize = 504;
    const NC: usize = 4096;

    unsafe fn run(kc: usize, a: *const f32, b: *const f32, tile: CTile) {
        kernel_6x16(kc, a, b, tile)
    }

    unsafe fn pack_rows(rows: &[*const f32], kc: usize, out: &mut [f32]) {
        pack_rows_6(rows, kc, out)
    }
}

/// [`pack::pack_rows`] with one masked gather per depth column and one masked store of its MR floats.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn pack_rows_6(rows: &[*const f32], kc: usize, out: &mut [f32]) {
    debug_assert!(!rows.is_empty() && rows.len() <= MR && out.len() == MR * kc);
    let Some(offsets) = pack::gather_offsets::<8>(rows) else {
        return pack::pack_rows(rows, kc, MR, out);
    };
    let offsets = _mm256_loadu_si256(offsets.as_ptr().cast());
    let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    // Missing rows read nothing and store zeros.
    let rows_mask = _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(rows.len() as i32), lane));
    let panel_mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(MR as i32), lane);
    for p in 0..kc {
        let column = _mm256_mask_i32gather_ps::<4>(_mm256_setzero_ps(), rows[0].add(p), offsets, rows_mask);
        _mm256_maskstore_ps(out.as_mut_ptr().add(p * MR), panel_mask, column);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn kernel_6x16(kc: usize, a: *const f32, b: *const f32, tile: CTile) {
    let mut acc = [[_mm256_setzero_ps(); 2]; MR];
    for p in 0..kc {
        let b0 = _mm256_loadu_ps(b.add(p * NR));
        let b1 = _mm256_loadu_ps(b.add(p * NR + 8));
        for (i, row) in acc.iter_mut().enumerate() {
            let ai = _mm256_broadcast_ss(&*a.add(p * MR + i));
            row[0] = _mm256_fmadd_ps(ai, b0, row[0]);
            row[1] = _mm256_fmadd_ps(ai, b1, row[1]);
        }
    }
    if tile.col_stride == 1 {
        // Masked store of the column tail: lanes `< cols` of each half.
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let mask0 = _mm256_cmpgt_epi32(_mm256_set1_epi32(tile.cols as i32), lane);
        let mask1 = _mm256_cmpgt_epi32(_mm256_set1_epi32(tile.cols as i32 - 8), lane);
        for (i, row) in acc.iter().enumerate().take(tile.rows) {
            let dst = tile.ptr.add(i * tile.row_stride);
            for (half, mask) in [(0usize, mask0), (1, mask1)] {
                let mut value = row[half];
                if !tile.overwrite {
                    value = _mm256_add_ps(value, _mm256_maskload_ps(dst.add(8 * half), mask));
                }
                _mm256_maskstore_ps(dst.add(8 * half), mask, value);
            }
        }
    } else {
        let mut block = [0.0f32; MR * NR];
        for (i, row) in acc.iter().enumerate() {
            _mm256_storeu_ps(block.as_mut_ptr().add(i * NR), row[0]);
            _mm256_storeu_ps(block.as_mut_ptr().add(i * NR + 8), row[1]);
        }
        store_block(&block, NR, tile);
    }
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn pack_rows_6(_: &[*const f32], _: usize, _: &mut [f32]) {
    unreachable!("AVX2 is never selected off x86-64")
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn kernel_6x16(_: usize, _: *const f32, _: *const f32, _: CTile) {
    unreachable!("AVX2 is never selected off x86-64")
}
