//! AVX-512 micro-kernel: 14 x 32, i.e. 14 rows x 2 zmm of C = 28 accumulators, plus 2 B vectors and a
//! broadcast A operand: 31 of the 32 zmm registers.
//!
//! Each k step issues 28 independent FMAs against 2 vector loads and 14 scalar broadcasts of A (4 of them
//! folded into the FMAs), so both 512-bit FMA ports stay busy (28 chains >> 2 ports x 4 cycles latency)
//! and the loads fit the load ports; the k loop is inline assembly (see `k_loop_asm!`), which prefetches
//! A always and B when the panels are too deep for L1 (then B streams from L2). The column tail is a
//! `__mmask16` store; the row tail simply skips rows. A panels of contiguous rows are packed by
//! in-register 16 x 16 transposes.

use super::kernel::{store_block, CTile, MicroKernel};
#[cfg(target_arch = "x86_64")]
use crate::simd::transpose_16x16;
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

pub(crate) struct Avx512Kernel;

const MR: usize = 14;
const NR: usize = 32;
/// How many k steps (of MR floats each) ahead the packed A is prefetched: a few hundred cycles of lead.
const A_PREFETCH_STEPS: usize = 12;
/// How many k steps ahead B is prefetched when its micro-panel does not stay in L1: about 450 cycles of
/// lead, enough for the first pass over a panel, which comes from L3 (8 and 16 measured the same or lower).
const B_PREFETCH_STEPS: usize = 32;
/// The deepest panels whose A and B micro-panels fit the 32 KiB L1d together.
const L1_RESIDENT_DEPTH: usize = (32 << 10) / ((MR + NR) * 4);

impl MicroKernel for Avx512Kernel {
    const MR: usize = MR;
    const NR: usize = NR;
    /// Deep panels: the 32-wide B micro-panel does not stay in the 32 KiB L1 even at KC = 256 (it alone
    /// fills L1, and the A panel streaming past evicts it), so A and B both stream from L2, about 0.2 byte
    /// per flop, below L2 bandwidth once both are prefetched in the k loop. What depth buys is fewer round trips of each C tile (load, add,
    /// store, with power-of-two row strides thrashing a few L1 sets) and fewer (jc, pc) pack-and-barrier
    /// steps: 512 measured 3-5 % faster than 256 at n = 1024, 128 and 192 slower.
    const KC: usize = 512;
    /// The packed A block, 252 x 512 floats = 504 KiB, takes half the 1 MiB L2 (Skylake-SP, Zen 4, Zen 5).
    const MC: usize = 252;
    const TUNED_L2: Option<usize> = Some(1 << 20);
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

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn kernel_14x32(kc: usize, a: *const f32, b: *const f32, tile: CTile) {
    // Start fetching the C block into L2 now so its lines arrive while the k loop runs (C is touched only
    // at the end, and with large leading dimensions each row is a likely cache miss). Not into L1: with a
    // power-of-two row stride (n = 1024, 2048) the 14 rows share a few L1 sets and would evict panel
    // lines the k loop is about to read.
    if tile.prefetch && tile.col_stride == 1 {
        for i in 0..tile.rows {
            let row = tile.ptr.add(i * tile.row_stride) as *const i8;
            _mm_prefetch::<_MM_HINT_T1>(row);
            _mm_prefetch::<_MM_HINT_T1>(row.wrapping_add(64));
            _mm_prefetch::<_MM_HINT_T1>(row.wrapping_add(127));
        }
    }
    let mut acc = [[_mm512_setzero_ps(); 2]; MR];
    if kc > L1_RESIDENT_DEPTH {
        k_loop_prefetching_b(kc, a, b, &mut acc);
    } else if kc > 0 {
        k_loop(kc, a, b, &mut acc);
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

/// `acc += a_panel * b_panel` over depth `kc >= 1`, hand-scheduled: measured 3-5 % faster than the same loop
/// written with intrinsics. Each k step loads the two B vectors, then per row `i` multiplies A(i, p) into
/// both accumulators of the row. Rows 0-3 take A as an embedded broadcast operand of each FMA (no
/// register, one fused uop per FMA: LLVM merges the two broadcasts of one A value into a separate
/// broadcast instead); rows 4-13 broadcast A once into zmm30. That mix keeps the front end (about 41 uops
/// per step) and the load ports (24 loads per step) below the 14 cycles the 28 FMAs take on two ports.
/// Packed A streams from L2, so it is prefetched A_PREFETCH_STEPS k steps ahead, on into the next
/// micro-panel (a prefetch past the buffer's end never faults). The B lines to prefetch, if any, come
/// as extra instruction strings with the `b_ahead` operand they use.
macro_rules! k_loop_asm {
    ($kc:ident, $a:ident, $b:ident, $acc:ident, [$($prefetch_b:literal),*], [$($b_ahead:tt)*]) => {
        std::arch::asm!(
            "2:",
            "prefetcht0 [{a} + {a_ahead}]",
            $($prefetch_b,)*
            "vmovups zmm28, [{b}]",
            "vmovups zmm29, [{b} + 64]",
            "vfmadd231ps {c0}, zmm28, dword ptr [{a} + 0]{{1to16}}",
            "vfmadd231ps {c1}, zmm29, dword ptr [{a} + 0]{{1to16}}",
            "vfmadd231ps {c2}, zmm28, dword ptr [{a} + 4]{{1to16}}",
            "vfmadd231ps {c3}, zmm29, dword ptr [{a} + 4]{{1to16}}",
            "vfmadd231ps {c4}, zmm28, dword ptr [{a} + 8]{{1to16}}",
            "vfmadd231ps {c5}, zmm29, dword ptr [{a} + 8]{{1to16}}",
            "vfmadd231ps {c6}, zmm28, dword ptr [{a} + 12]{{1to16}}",
            "vfmadd231ps {c7}, zmm29, dword ptr [{a} + 12]{{1to16}}",
            "vbroadcastss zmm30, dword ptr [{a} + 16]",
            "vfmadd231ps {c8}, zmm28, zmm30",
            "vfmadd231ps {c9}, zmm29, zmm30",
            "vbroadcastss zmm30, dword ptr [{a} + 20]",
            "vfmadd231ps {c10}, zmm28, zmm30",
            "vfmadd231ps {c11}, zmm29, zmm30",
            "vbroadcastss zmm30, dword ptr [{a} + 24]",
            "vfmadd231ps {c12}, zmm28, zmm30",
            "vfmadd231ps {c13}, zmm29, zmm30",
            "vbroadcastss zmm30, dword ptr [{a} + 28]",
            "vfmadd231ps {c14}, zmm28, zmm30",
            "vfmadd231ps {c15}, zmm29, zmm30",
            "vbroadcastss zmm30, dword ptr [{a} + 32]",
            "vfmadd231ps {c16}, zmm28, zmm30",
            "vfmadd231ps {c17}, zmm29, zmm30",
            "vbroadcastss zmm30, dword ptr [{a} + 36]",
            "vfmadd231ps {c18}, zmm28, zmm30",
            "vfmadd231ps {c19}, zmm29, zmm30",
            "vbroadcastss zmm30, dword ptr [{a} + 40]",
            "vfmadd231ps {c20}, zmm28, zmm30",
            "vfmadd231ps {c21}, zmm29, zmm30",
            "vbroadcastss zmm30, dword ptr [{a} + 44]",
            "vfmadd231ps {c22}, zmm28, zmm30",
            "vfmadd231ps {c23}, zmm29, zmm30",
            "vbroadcastss zmm30, dword ptr [{a} + 48]",
            "vfmadd231ps {c24}, zmm28, zmm30",
            "vfmadd231ps {c25}, zmm29, zmm30",
            "vbroadcastss zmm30, dword ptr [{a} + 52]",
            "vfmadd231ps {c26}, zmm28, zmm30",
            "vfmadd231ps {c27}, zmm29, zmm30",
            "add {a}, {a_step}",
            "add {b}, {b_step}",
            "dec {k}",
            "jnz 2b",
            a = inout(reg) $a => _,
            b = inout(reg) $b => _,
            k = inout(reg) $kc => _,
            a_ahead = const A_PREFETCH_STEPS * MR * 4,
            a_step = const MR * 4,
            b_step = const NR * 4,
            c0 = inout(zmm_reg) $acc[0][0], c1 = inout(zmm_reg) $acc[0][1],
            c2 = inout(zmm_reg) $acc[1][0], c3 = inout(zmm_reg) $acc[1][1],
            c4 = inout(zmm_reg) $acc[2][0], c5 = inout(zmm_reg) $acc[2][1],
            c6 = inout(zmm_reg) $acc[3][0], c7 = inout(zmm_reg) $acc[3][1],
            c8 = inout(zmm_reg) $acc[4][0], c9 = inout(zmm_reg) $acc[4][1],
            c10 = inout(zmm_reg) $acc[5][0], c11 = inout(zmm_reg) $acc[5][1],
            c12 = inout(zmm_reg) $acc[6][0], c13 = inout(zmm_reg) $acc[6][1],
            c14 = inout(zmm_reg) $acc[7][0], c15 = inout(zmm_reg) $acc[7][1],
            c16 = inout(zmm_reg) $acc[8][0], c17 = inout(zmm_reg) $acc[8][1],
            c18 = inout(zmm_reg) $acc[9][0], c19 = inout(zmm_reg) $acc[9][1],
            c20 = inout(zmm_reg) $acc[10][0], c21 = inout(zmm_reg) $acc[10][1],
            c22 = inout(zmm_reg) $acc[11][0], c23 = inout(zmm_reg) $acc[11][1],
            c24 = inout(zmm_reg) $acc[12][0], c25 = inout(zmm_reg) $acc[12][1],
            c26 = inout(zmm_reg) $acc[13][0], c27 = inout(zmm_reg) $acc[13][1],
            out("zmm28") _,
            out("zmm29") _,
            out("zmm30") _,
            $($b_ahead)*
            options(nostack, readonly),
        )
    };
}

/// `k_loop_asm!` without B prefetches: the B micro-panel stays in L1 next to the A panel.
///
/// # Safety
/// As for [`MicroKernel::run`], with `kc >= 1`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn k_loop(kc: usize, a: *const f32, b: *const f32, acc: &mut [[__m512; 2]; MR]) {
    k_loop_asm!(kc, a, b, acc, [], [])
}

/// `k_loop_asm!` that also prefetches both lines of B B_PREFETCH_STEPS k steps ahead, for panels too deep
/// to stay in L1: B then streams from L2 on every A panel and from L3 on the first (measured 3-6 % faster
/// at n = 1024 and 2048; at kc = 64 the two extra load uops per step cost 5-9 %).
///
/// # Safety
/// As for [`MicroKernel::run`], with `kc >= 1`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn k_loop_prefetching_b(kc: usize, a: *const f32, b: *const f32, acc: &mut [[__m512; 2]; MR]) {
    k_loop_asm!(
        kc,
        a,
        b,
        acc,
        ["prefetcht0 [{b} + {b_ahead}]", "prefetcht0 [{b} + {b_ahead} + 64]"],
        [b_ahead = const B_PREFETCH_STEPS * NR * 4,]
    )
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn pack_rows_14(_: &[*const f32], _: usize, _: &mut [f32]) {
    unreachable!("AVX-512 is never selected off x86-64")
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn kernel_14x32(_: usize, _: *const f32, _: *const f32, _: CTile) {
    unreachable!("AVX-512 is never selected off x86-64")
}
