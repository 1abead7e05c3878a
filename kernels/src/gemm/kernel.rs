//! The register micro-kernel contract shared by every instruction set.
//!
//! A micro-kernel multiplies one packed `MR x kc` panel of A by one packed `kc x NR` panel of B, keeping
//! the whole `MR x NR` block of C in registers, then writes the valid `rows x cols` corner of it to C
//! (overwriting or adding). Panels are zero-padded by the packing, so the inner loop never branches on
//! edges; only the final store is masked. The k-reduction of every C element runs in k order inside one
//! register, so its rounding depends only on the KC blocking, never on how C is split among threads.

use super::pack::pack_rows;

/// Where and how a micro-kernel writes its `MR x NR` block.
#[derive(Clone, Copy)]
pub(crate) struct CTile {
    /// Address of element (0, 0) of the block in C.
    pub ptr: *mut f32,
    pub row_stride: usize,
    pub col_stride: usize,
    /// Valid rows (`<= MR`) and columns (`<= NR`).
    pub rows: usize,
    pub cols: usize,
    /// `true`: C = acc; `false`: C += acc.
    pub overwrite: bool,
    /// Whether to start fetching the block into L2 before the k loop: only for a C larger than L2 keeps
    /// (a small C, like attention's score tiles, is in cache already; the prefetches then cost 1.5 % of
    /// its backward, and skipping them for the 5 MiB C of a 20000 x 64 x 64 product measured 1-3 % slower).
    pub prefetch: bool,
}

/// One register-blocked kernel with its cache blocking (a zero-sized type per instruction set).
pub(crate) trait MicroKernel {
    /// Rows of C held in registers.
    const MR: usize;
    /// Columns of C held in registers.
    const NR: usize;
    /// Depth of one packed panel: ideally a `KC x NR` B micro-panel stays in L1 while A panels stream
    /// past it (each kernel says where its panels really live).
    const KC: usize;
    /// Rows of a packed A block: `MC x KC` floats stay in L2 while the jr loop sweeps B micro-panels.
    /// The value tuned on a CPU with an L2 of [`MicroKernel::TUNED_L2`]; [`mc`] scales it to the L2 at
    /// hand.
    const MC: usize;
    /// The per-core L2 (bytes) `MC` was tuned with; `None`: `MC` is used as it is.
    const TUNED_L2: Option<usize>;
    /// Columns of a packed B panel: `KC x NC` floats live in L3 across the whole ic loop.
    const NC: usize;

    /// `tile = [tile +] a_panel * b_panel` over depth `kc`.
    ///
    /// # Safety
    /// `a` holds `kc * MR` and `b` holds `kc * NR` floats; `tile` addresses `rows x cols` writable floats;
    /// the CPU supports the kernel's instruction set.
    unsafe fn run(kc: usize, a: *const f32, b: *const f32, tile: CTile);

    /// Packs `kc` floats from each start in `rows` (at most `MR`) into one A panel, as the plain
    /// [`pack_rows`] does (AVX-512 and AVX2 override it with register transposes).
    ///
    /// # Safety
    /// As for [`pack_rows`]; the CPU supports the kernel's instruction set.
    unsafe fn pack_rows(rows: &[*const f32], kc: usize, out: &mut [f32]) {
        pack_rows(rows, kc, Self::MR, out)
    }
}

/// Rows of a packed A block for a per-core L2 of `l2` bytes: the tuned `MC` scaled by `l2 / TUNED_L2`
/// (the block keeps the share of L2 it was tuned to), in whole MR panels, between one panel and four
/// times the tuned value; the tuned `MC` when either size is unknown. MC only splits rows of C among
/// tasks, so it never changes a result.
pub(crate) fn mc<K: MicroKernel>(l2: Option<usize>) -> usize {
    match (l2, K::TUNED_L2) {
        (Some(l2), Some(tuned)) => {
            let scaled = (K::MC as u128 * l2 as u128 / tuned as u128) as usize;
            (scaled.min(4 * K::MC) / K::MR * K::MR).max(K::MR)
        }
        _ => K::MC,
    }
}

/// Writes an `MR x NR` accumulator block held in a row-major array to C, used by the paths whose C is not
/// unit-column-stride and by the scalar kernel.
///
/// # Safety
/// As for [`MicroKernel::run`]; `acc` holds `tile.rows` rows of `nr` floats.
#[inline(always)]
pub(crate) unsafe fn store_block(acc: &[f32], nr: usize, tile: CTile) {
    for i in 0..tile.rows {
        for j in 0..tile.cols {
            let dst = tile.ptr.add(i * tile.row_stride + j * tile.col_stride);
            let value = acc[i * nr + j];
            *dst = if tile.overwrite { value } else { *dst + value };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{mc, MicroKernel};
    use crate::gemm::avx2::Avx2Kernel;
    use crate::gemm::avx512::Avx512Kernel;
    use crate::gemm::scalar::ScalarKernel;

    #[test]
    fn mc_is_the_tuned_value_at_the_tuned_l2_and_follows_other_l2_sizes_in_whole_panels() {
        assert_eq!(mc::<Avx512Kernel>(Some(1 << 20)), Avx512Kernel::MC);
        assert_eq!(mc::<Avx2Kernel>(Some(512 << 10)), Avx2Kernel::MC);
        // Zen 5's 1 MiB L2 on the AVX2 path: twice the block; Zen 3's 512 KiB on AVX-512: half, in MR panels.
        assert_eq!(mc::<Avx2Kernel>(Some(1 << 20)), 192);
        assert_eq!(mc::<Avx512Kernel>(Some(512 << 10)), 126);
        // Unknown sizes keep the tuned value; extremes stay within one panel and four times the tuned value.
        assert_eq!(mc::<Avx512Kernel>(None), Avx512Kernel::MC);
        assert_eq!(mc::<Avx512Kernel>(Some(1 << 10)), Avx512Kernel::MR);
        assert_eq!(mc::<Avx512Kernel>(Some(1 << 30)), 4 * Avx512Kernel::MC);
        assert_eq!(mc::<ScalarKernel>(Some(1 << 20)), ScalarKernel::MC);
    }
}
