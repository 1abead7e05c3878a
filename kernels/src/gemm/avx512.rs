//! AVX-512 micro-kernel: 14 x 32, i.e. 14 rows x 2 zmm of C = 28 accumulators, plus 2 B vectors and a
//! broadcast A operand: 31 of the 32 zmm registers.
//!
//! Each k step issues 28 independent FMAs against 2 vector loads and 14 scalar broadcasts, so both
//! 512-bit FMA ports stay busy (28 chains >> 2 ports x 4 cycles latency) and the loads (16 per 14 cycles)
//! fit the load ports. The column tail is a `__mmask16` store; the row tail simply skips rows. A panels
//! of contiguous rows are packed by in-register 16 x 16 transposes.

use super::kernel::{store_block, CTile, MicroKernel};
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
    /// Deep panels: the 32-wide B micro-panel does not stay in the 32 KiB L1 even at KC = 256 (it alone
    /// fills L1, and the A panel streaming past evicts it), so A and B both stream from L2, about 0.2 byte
    /// per flop, far below L2 bandwidth. What depth buys is fewer round trips of each C tile (load, add,
    /// store, with power-of-two row strides thrashing a few L1 sets) and fewer (jc, pc) pack-and-barrier
    /// steps: 512 measured 3-5 % faster than 256 at n = 1024, 128 and 192 slower.
    const KC: usize = 512;
    /// The packed A block, 252 x 512 floats = 504 KiB, takes half the 1 MiB L2.
    const MC: usize = 252;
    const NC: usize = 4096;

    unsafe fn run(kc: usize, a: *const f32, b: *const f32, tile: CTile) {
        kernel_14x32(kc, a, b, tile)
    }

    unsafe fn pack_rows(rows: &[*const f32], kc: usize, out: &mut [f32]) {
        pack_rows_14(rows, kc, out)
    }
}

/// [`super::pack::pack_rows`] by 16 x 16 blocks: 16 depth floats of each row in one load, a register
/// transpose, one masked store of MR floats per depth column. The scalar copy is bound by one store per
/// float, and gathers are slow on this generation (microcode mitigations).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn pack_rows_14(rows: &[*const f32], kc: usize, out: &mut [f32]) {
    debug_assert!(rows.len() <= MR && out.len() == MR * kc);
    let panel_mask: __mmask16 = (1 << MR) - 1;
    for p0 in (0..kc).step_by(16) {
        let width = (kc - p0).min(16);
        let depth_mask: __mmask16 = if width == 16 { 0xffff } else { (1 << width) - 1 };
        // Missing rows are zero.
        let block = std::array::from_fn(|i| match rows.get(i) {
            Some(row) => _mm512_maskz_loadu_ps(depth_mask, row.add(p0)),
            None => _mm512_setzero_ps(),
        });
        let columns = transpose_16x16(block);
        for (p, column) in columns.iter().enumerate().take(width) {
            _mm512_mask_storeu_ps(out.as_mut_ptr().add((p0 + p) * MR), panel_mask, *column);
        }
    }
}

/// `out[j]` lane `i` = `rows[i]` lane `j`: interleaves floats, then pairs, then 128-bit lanes twice.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn transpose_16x16(rows: [__m512; 16]) -> [__m512; 16] {
    // Per 128-bit lane L: pairs[2r] = (a0 b0 a1 b1), pairs[2r + 1] = (a2 b2 a3 b3) of rows a = 2r, b = 2r + 1.
    let pairs: [__m512; 16] = std::array::from_fn(|i| {
        let (a, b) = (rows[i & !1], rows[i | 1]);
        if i % 2 == 0 {
            _mm512_unpacklo_ps(a, b)
        } else {
            _mm512_unpackhi_ps(a, b)
        }
    });
    // quads[4g + c], lane L: rows 4g..4g + 4 at column 4L + c.
    let quads: [__m512; 16] = std::array::from_fn(|i| {
        let (g, c) = (i / 4, i % 4);
        let (a, b) = (_mm512_castps_pd(pairs[4 * g + c / 2]), _mm512_castps_pd(pairs[4 * g + c / 2 + 2]));
        _mm512_castpd_ps(if c % 2 == 0 { _mm512_unpacklo_pd(a, b) } else { _mm512_unpackhi_pd(a, b) })
    });
    // halves[8h + 2c + odd]: lanes (L, L + 2) of groups 2h and 2h + 1 at column c, L = odd.
    let halves: [__m512; 16] = std::array::from_fn(|i| {
        let (h, c, odd) = (i / 8, i % 8 / 2, i % 2);
        let (a, b) = (quads[8 * h + c], quads[8 * h + 4 + c]);
        if odd == 0 {
            _mm512_shuffle_f32x4::<0x88>(a, b)
        } else {
            _mm512_shuffle_f32x4::<0xdd>(a, b)
        }
    });
    // Column j = 4L + c: lane L of groups 0, 1, 2, 3.
    std::array::from_fn(|j| {
        let (lane, c) = (j / 4, j % 4);
        let (a, b) = (halves[2 * c + lane % 2], halves[8 + 2 * c + lane % 2]);
        if lane < 2 {
            _mm512_shuffle_f32x4::<0x88>(a, b)
        } else {
            _mm512_shuffle_f32x4::<0xdd>(a, b)
        }
    })
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn kernel_14x32(kc: usize, a: *const f32, b: *const f32, tile: CTile) {
    // Start fetching the C block into L2 now so its lines arrive while the k loop runs (C is touched only
    // at the end, and with large leading dimensions each row is a likely cache miss). Not into L1: with a
    // power-of-two row stride (n = 1024, 2048) the 14 rows share a few L1 sets and would evict the B
    // micro-panel, which fills L1.
    if tile.col_stride == 1 {
        for i in 0..tile.rows {
            let row = tile.ptr.add(i * tile.row_stride) as *const i8;
            _mm_prefetch::<_MM_HINT_T1>(row);
            _mm_prefetch::<_MM_HINT_T1>(row.wrapping_add(64));
            _mm_prefetch::<_MM_HINT_T1>(row.wrapping_add(127));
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
