//! AVX-512 micro-kernel: 14 x 32, i.e. 14 rows x 2 zmm of C = 28 accumulators, plus 2 B vectors and a
//! broadcast A operand: 31 of the 32 zmm registers.
//!
//! Each k step issues 28 independent FMAs against 2 vector loads and 14 scalar broadcasts, so both
//! 512-bit FMA ports stay busy (28 chains >> 2 ports x 4 cycles latency) and the loads (16 per 14 cycles)
//! fit the load ports. The column tail is a `__mmask16` store; the row tail simply skips rows. A panels
//! are packed with gathers.

use super::kernel::{store_block, CTile, MicroKernel};
use super::pack;
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

pub(crate) struct Avx512Kernel;

const MR: usize = 14;
const NR: usize = 32;
/// How many k steps (of MR floats each) ahead the packed A is prefetched: a few hundred cycles of lead.
const A_PREFETCH_STEPS: usize = 12;

impl MicroKernel for Avx512Kernel {
    const MR: usize = MR;
    const NR: usize = NR;
    const KC: usize = 256;
    const MC: usize = 504;
    const NC: usize = 4096;

    unsafe fn run(kc: usize, a: *const f32, b: *const f32, tile: CTile) {
        kernel_14x32(kc, a, b, tile)
    }

    unsafe fn pack_rows(rows: &[*const f32], kc: usize, out: &mut [f32]) {
        pack_rows_14(rows, kc, out)
    }
}

/// [`pack::pack_rows`] with one masked gather per depth column and one masked store of its MR floats,
/// instead of MR scalar copies (the store port bounds those).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn pack_rows_14(rows: &[*const f32], kc: usize, out: &mut [f32]) {
    debug_assert!(!rows.is_empty() && rows.len() <= MR && out.len() == MR * kc);
    let Some(offsets) = pack::gather_offsets::<16>(rows) else {
        return pack::pack_rows(rows, kc, MR, out);
    };
    let offsets = _mm512_loadu_si512(offsets.as_ptr().cast());
    // Missing rows read nothing and store zeros.
    let rows_mask: __mmask16 = (1 << rows.len()) - 1;
    let panel_mask: __mmask16 = (1 << MR) - 1;
    for p in 0..kc {
        let column = _mm512_mask_i32gather_ps::<4>(_mm512_setzero_ps(), rows_mask, offsets, rows[0].add(p));
        _mm512_mask_storeu_ps(out.as_mut_ptr().add(p * MR), panel_mask, column);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn kernel_14x32(kc: usize, a: *const f32, b: *const f32, tile: CTile) {
    // Start fetching the C block now so its lines arrive while the k loop runs (C is touched only at
    // the end, and with large leading dimensions each row is a likely L1/L2 miss).
    if tile.col_stride == 1 {
        for i in 0..tile.rows {
            let row = tile.ptr.add(i * tile.row_stride) as *const i8;
            _mm_prefetch::<_MM_HINT_T0>(row);
            _mm_prefetch::<_MM_HINT_T0>(row.wrapping_add(64));
            _mm_prefetch::<_MM_HINT_T0>(row.wrapping_add(127));
        }
    }
    let mut acc = [[_mm512_setzero_ps(); 2]; MR];
    for p in 0..kc {
        // Packed A streams from L2 (B's micro-panel stays in L1): fetch A_PREFETCH_STEPS k steps ahead,
        // which runs on into the next A micro-panel, contiguous in the packed block. A prefetch past the
        // buffer's end is harmless (it never faults), hence the wrapping address.
        _mm_prefetch::<_MM_HINT_T0>(a.wrapping_add((p + A_PREFETCH_STEPS) * MR) as *const i8);
        let b0 = _mm512_loadu_ps(b.add(p * NR));
        let b1 = _mm512_loadu_ps(b.add(p * NR + 16));
        for (i, row) in acc.iter_mut().enumerate() {
            let ai = _mm512_set1_ps(*a.add(p * MR + i));
            row[0] = _mm512_fmadd_ps(ai, b0, row[0]);
            row[1] = _mm512_fmadd_ps(ai, b1, row[1]);
        }
    }
    if tile.col_stride == 1 {
        let cols = tile.cols as u32;
        let mask0: __mmask16 = if cols >= 16 { 0xffff } else { (1u16 << cols) - 1 };
        let mask1: __mmask16 = if cols >= 32 {
            0xffff
        } else if cols > 16 {
            (1u16 << (cols - 16)) - 1
        } else {
            0
        };
        for (i, row) in acc.iter().enumerate().take(tile.rows) {
            let dst = tile.ptr.add(i * tile.row_stride);
            for (half, mask) in [(0usize, mask0), (1, mask1)] {
                let mut value = row[half];
                if !tile.overwrite {
                    value = _mm512_add_ps(value, _mm512_maskz_loadu_ps(mask, dst.add(16 * half)));
                }
                _mm512_mask_storeu_ps(dst.add(16 * half), mask, value);
            }
        }
    } else {
        let mut block = [0.0f32; MR * NR];
        for (i, row) in acc.iter().enumerate() {
            _mm512_storeu_ps(block.as_mut_ptr().add(i * NR), row[0]);
            _mm512_storeu_ps(block.as_mut_ptr().add(i * NR + 16), row[1]);
        }
        store_block(&block, NR, tile);
    }
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn pack_rows_14(_: &[*const f32], _: usize, _: &mut [f32]) {
    unreachable!("AVX-512 is never selected off x86-64")
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn kernel_14x32(_: usize, _: *const f32, _: *const f32, _: CTile) {
    unreachable!("AVX-512 is never selected off x86-64")
}
