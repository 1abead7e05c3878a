//! AVX2 + FMA micro-kernel: 6 x 16 (12 ymm accumulators, 2 B vectors, 1 broadcast A = 15 of 16 registers).
//! Twelve independent FMA chains cover the 2 ports x 4-cycle latency of FMA.

use super::kernel::{store_block, CTile, MicroKernel};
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
unsafe fn kernel_6x16(_: usize, _: *const f32, _: *const f32, _: CTile) {
    unreachable!("AVX2 is never selected off x86-64")
}
