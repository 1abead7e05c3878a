//! AVX2 + FMA micro-kernel: 6 x 16 (12 ymm accumulators, 2 B vectors, 1 broadcast A = 15 of 16 registers).
//! Twelve independent FMA chains cover the 2 ports x 4-cycle latency of FMA. Full-width C rows are read
//! and written by plain vector moves; only a column tail uses the masked ones (`vmaskmovps` stores are
//! microcoded on AMD Zen: masking every store measured 6 % slower over a whole n = 1024 product on Zen 3).

use super::kernel::{store_block, CTile, MicroKernel};
#[cfg(target_arch = "x86_64")]
use crate::simd::transpose_8x8;
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

pub(crate) struct Avx2Kernel;

const MR: usize = 6;
const NR: usize = 16;

impl MicroKernel for Avx2Kernel {
    const MR: usize = MR;
    const NR: usize = NR;
    /// Deep panels, as on AVX-512: the 16-wide B micro-panel, 512 x 16 floats = 32 KiB, fills the L1, so
    /// it streams from L2 beside the A panel (at most 0.46 byte per flop, well within L2 bandwidth), and
    /// what depth buys is half the round trips of each C tile and of the (jc, pc) pack steps: with MC 96,
    /// 1.5-3 % faster than KC 256 with MC 168 at n = 1024 and 2048 on Zen 3, on 1 and 2 threads
    /// (in-process alternating runs).
    const KC: usize = 512;
    /// The packed A block, 96 x 512 floats = 192 KiB, takes under half of a 512 KiB L2 (Zen 3); 72 measured
    /// 2.5 % slower at n = 512.
    const MC: usize = 96;
    const TUNED_L2: Option<usize> = Some(512 << 10);
    const NC: usize = 4096;

    unsafe fn run(kc: usize, a: *const f32, b: *const f32, tile: CTile) {
        kernel_6x16(kc, a, b, tile)
    }

    unsafe fn pack_rows(rows: &[*const f32], kc: usize, out: &mut [f32]) {
        pack_rows_6(rows, kc, out)
    }
}

/// [`super::pack::pack_rows`] by 8 x 8 blocks: 8 depth floats of each row in one load (missing rows and
/// the two rows past MR zero), a register transpose, then each depth column's 6 floats by one 8-float
/// store, in increasing order so the next column overwrites its 2 zero lanes (the panel's last column
/// by a 4- and a 2-float store, which stay inside it). A depth tail of under 8 goes through the plain
/// copy. The scalar copy, one store per float, took 4 % of an n = 1024 product.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn pack_rows_6(rows: &[*const f32], kc: usize, out: &mut [f32]) {
    debug_assert!(rows.len() <= MR && out.len() == MR * kc);
    let whole = kc / 8 * 8;
    let dst = out.as_mut_ptr();
    for p0 in (0..whole).step_by(8) {
        let block = std::array::from_fn(|i| match rows.get(i) {
            Some(row) => _mm256_loadu_ps(row.add(p0)),
            None => _mm256_setzero_ps(),
        });
        for (p, column) in transpose_8x8(block).iter().enumerate() {
            let at = dst.add((p0 + p) * MR);
            if p0 + p + 1 < kc {
                _mm256_storeu_ps(at, *column);
            } else {
                _mm_storeu_ps(at, _mm256_castps256_ps128(*column));
                _mm_store_sd(at.add(4).cast(), _mm_castps_pd(_mm256_extractf128_ps::<1>(*column)));
            }
        }
    }
    if whole < kc {
        let tail: [*const f32; MR] =
            std::array::from_fn(|i| rows.get(i).map_or(std::ptr::null(), |r| r.add(whole)));
        super::pack::pack_rows(&tail[..rows.len()], kc - whole, MR, &mut out[whole * MR..]);
    }
}

/// Step `p` of the k loop: the two B vectors of row `p`, each A value of column `p` broadcast into both
/// accumulators of its row. Inlined into [`kernel_6x16`], whose instruction set it then compiles for.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn k_step(a: *const f32, b: *const f32, p: usize, acc: &mut [[__m256; 2]; MR]) {
    let b0 = _mm256_loadu_ps(b.add(p * NR));
    let b1 = _mm256_loadu_ps(b.add(p * NR + 8));
    for (i, row) in acc.iter_mut().enumerate() {
        let ai = _mm256_broadcast_ss(&*a.add(p * MR + i));
        row[0] = _mm256_fmadd_ps(ai, b0, row[0]);
        row[1] = _mm256_fmadd_ps(ai, b1, row[1]);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn kernel_6x16(kc: usize, a: *const f32, b: *const f32, tile: CTile) {
    // Start fetching the C block now so its lines arrive while the k loop runs (C is touched only at the
    // end, and with large leading dimensions each row is a likely cache miss): about 5 % at n = 1024-2048.
    if tile.prefetch && tile.col_stride == 1 {
        for i in 0..tile.rows {
            let row = tile.ptr.add(i * tile.row_stride) as *const i8;
            _mm_prefetch::<_MM_HINT_T0>(row);
            _mm_prefetch::<_MM_HINT_T0>(row.wrapping_add(63));
        }
    }
    let mut acc = [[_mm256_setzero_ps(); 2]; MR];
    // Four k steps per pass: the loop's 3 bookkeeping operations per 80 rather than per 23 (measured 1-2 %
    // faster on Zen 3, as fast as the same loop in assembly). Software prefetches of A and B ahead
    // measured the same: the hardware prefetchers follow both panels.
    let quads = kc / 4;
    for q in 0..quads {
        for p in 4 * q..4 * q + 4 {
            k_step(a, b, p, &mut acc);
        }
    }
    for p in 4 * quads..kc {
        k_step(a, b, p, &mut acc);
    }
    if tile.col_stride == 1 {
        // Lanes `< cols` of each half, for a column tail.
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let mask0 = _mm256_cmpgt_epi32(_mm256_set1_epi32(tile.cols as i32), lane);
        let mask1 = _mm256_cmpgt_epi32(_mm256_set1_epi32(tile.cols as i32 - 8), lane);
        for (i, row) in acc.iter().enumerate().take(tile.rows) {
            let dst = tile.ptr.add(i * tile.row_stride);
            for (half, mask) in [(0usize, mask0), (1, mask1)] {
                let (dst, mut value) = (dst.add(8 * half), row[half]);
                if tile.cols >= 8 * (half + 1) {
                    if !tile.overwrite {
                        value = _mm256_add_ps(value, _mm256_loadu_ps(dst));
                    }
                    _mm256_storeu_ps(dst, value);
                } else {
                    if !tile.overwrite {
                        value = _mm256_add_ps(value, _mm256_maskload_ps(dst, mask));
                    }
                    _mm256_maskstore_ps(dst, mask, value);
                }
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
