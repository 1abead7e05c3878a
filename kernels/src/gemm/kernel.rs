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
    const MC: usize;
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
