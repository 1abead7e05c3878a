//! The five BLIS loops around a micro-kernel, generic over [`MicroKernel`].
//!
//! ```text
//! jc: columns of C in steps of NC          B panel (KC x NC) packed once per (jc, pc): lives in L3
//!  pc: depth in steps of KC
//!   ic: rows of C in steps of MC  ─┐ tasks  A block (MC x KC) packed by its task just before use: in L2
//!                                 │        (MC scaled from the kernel's tuned value to the detected L2)
//!    jr: columns in steps of NR    │        one KC x NR micro-panel of B: in L1 or streamed from L2
//!     ir: rows in steps of MR     ─┘        micro-kernel: MR x NR of C in registers
//! ```
//!
//! Parallelism splits the ic loop of each (jc, pc) step into tasks over disjoint row blocks of C (and
//! into column chunks too only when A is too short), after a parallel pack of that step's B panel. The
//! depth loop pc stays sequential and outermost of the reduction, so every C element sums its KC blocks
//! in the same order whatever the number of threads: results are bit-identical for any pool.

use super::kernel::{mc, CTile, MicroKernel};
use super::pack::{pack_a_panel, pack_b_panel, MAX_MR};
use crate::gemm::{Accum, MatMut, MatRef};
use crate::par::Par;
use crate::simd::prefetch_floats;
use rayon::prelude::*;
use std::cell::Cell;

/// A raw pointer to C shared among tasks that write disjoint tiles.
#[derive(Clone, Copy)]
struct SharedC(*mut f32);
// SAFETY: tasks write disjoint elements of C (checked non-overlapping view), so sharing is race-free.
unsafe impl Send for SharedC {}
unsafe impl Sync for SharedC {}

impl SharedC {
    /// # Safety
    /// `offset` lies inside C.
    unsafe fn at(self, offset: usize) -> *mut f32 {
        self.0.add(offset)
    }
}

/// Below this many multiply-adds a call runs on the calling thread (thread hand-off would dominate).
const PARALLEL_MIN_FLOPS: usize = 1 << 18;

thread_local! {
    /// The packed B panel buffer, reused across calls on one thread (taken out during a call, so a nested call on
    /// the same thread simply allocates its own).
    static PACK_BUFFERS: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
    /// The packed MC x KC block of A of the task running on this thread (same take/set discipline).
    static A_BLOCK_BUFFER: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
}

/// Up to this size C is taken to be in cache already, so the micro-kernels do not prefetch it (half the
/// 512 KiB L2 of Zen 3, a quarter of Skylake-SP's 1 MiB).
const C_CACHED_BYTES: usize = 256 << 10;

/// Size of a transparent huge page on x86-64 Linux.
const HUGE_PAGE: usize = 2 << 20;

/// Returns a 64-byte aligned slice of `len` floats inside `buf`. A slice of 1 MiB or more (the packed B
/// panel, 1-4 MiB at n = 512-2048, which every A block of a (jc, pc) step sweeps) starts on a 2 MiB
/// boundary of an allocation advised for huge pages: its TLB reach stays within a few entries (measured
/// 1-2 % faster at n = 1024 and 2048). Smaller slices (the A blocks) are not worth 2 MiB of padding.
fn aligned(buf: &mut Vec<f32>, len: usize) -> &mut [f32] {
    let huge = len * 4 >= HUGE_PAGE / 2;
    let align = if huge { HUGE_PAGE } else { 64 };
    let slack = align / 4;
    if buf.capacity() < len + slack {
        // A fresh allocation, advised before its pages are first touched by the resize below.
        *buf = Vec::with_capacity(len + slack);
        if huge {
            advise_huge_pages(buf.as_mut_ptr(), buf.capacity() * 4);
        }
    }
    buf.resize(len + slack, 0.0);
    let offset = buf.as_ptr().align_offset(align).min(slack);
    &mut buf[offset..offset + len]
}

/// Asks the kernel to back the whole pages of `bytes` at `ptr` with huge pages (transparent huge pages
/// are often `madvise`-only); a refusal only leaves them small.
#[cfg(target_os = "linux")]
fn advise_huge_pages(ptr: *mut f32, bytes: usize) {
    extern "C" {
        fn madvise(addr: *mut std::ffi::c_void, len: usize, advice: i32) -> i32;
    }
    const MADV_HUGEPAGE: i32 = 14;
    let start = ptr.align_offset(4096).min(bytes / 4);
    // SAFETY: advice on whole pages of our own allocation; it never changes their contents.
    unsafe { madvise(ptr.add(start).cast(), (bytes - start * 4) & !4095, MADV_HUGEPAGE) };
}

#[cfg(not(target_os = "linux"))]
fn advise_huge_pages(_: *mut f32, _: usize) {}

/// The A operand: a strided view, rows of a row-major matrix picked by index (sparse-conv gather), or
/// panels packed beforehand in [`pack_a_all`]'s layout.
pub(crate) enum ASource<'a> {
    View(MatRef<'a>),
    Gathered { x: &'a [f32], cols: usize, rows: &'a [u32] },
    Packed { data: &'a [f32], rows: usize, cols: usize },
}

impl ASource<'_> {
    fn rows(&self) -> usize {
        match self {
            ASource::View(a) => a.rows,
            ASource::Gathered { rows, .. } => rows.len(),
            ASource::Packed { rows, .. } => *rows,
        }
    }

    fn cols(&self) -> usize {
        match self {
            ASource::View(a) => a.cols,
            ASource::Gathered { cols, .. } | ASource::Packed { cols, .. } => *cols,
        }
    }

    /// The packed `mc x kc` block of A at rows `ic..`, depth `pc..`, as `ceil(mc / MR)` panels: packed
    /// into `buf` now, or a slice of the pre-packed data.
    fn block<'s, K: MicroKernel>(
        &'s self,
        ic: usize,
        mc: usize,
        pc: usize,
        kc: usize,
        buf: &'s mut Vec<f32>,
    ) -> &'s [f32] {
        let len = mc.div_ceil(K::MR) * K::MR * kc;
        if let ASource::Packed { data, rows, .. } = self {
            // Depth block pc starts after pc columns of every panel (see pack_a_all).
            return &data[pc * rows.div_ceil(K::MR) * K::MR + ic * kc..][..len];
        }
        let packed = aligned(buf, len);
        self.pack_panels::<K>(ic, pc, kc, packed);
        packed
    }

    /// Packs the panels of rows `ic..`, depth `pc..pc + kc` into `out` (one `MR * kc` chunk each) from a
    /// view or gathered rows.
    fn pack_panels<K: MicroKernel>(&self, ic: usize, pc: usize, kc: usize, out: &mut [f32]) {
        let null = std::ptr::null::<f32>();
        for (q, panel) in out.chunks_mut(K::MR * kc).enumerate() {
            let r0 = ic + q * K::MR;
            match self {
                ASource::View(a) if a.col_stride == 1 => {
                    let valid = a.rows.saturating_sub(r0).min(K::MR);
                    let first = a.data.as_ptr().wrapping_add(r0 * a.row_stride + pc);
                    let starts: [_; MAX_MR] = std::array::from_fn(|i| first.wrapping_add(i * a.row_stride));
                    // SAFETY: the `valid` rows, depth pc..pc + kc, lie inside the checked view; the
                    // dispatcher checked the ISA.
                    unsafe { K::pack_rows(&starts[..valid], kc, panel) }
                }
                ASource::View(a) => pack_a_panel(a, r0, pc, kc, K::MR, panel),
                ASource::Gathered { x, cols, rows } => {
                    let ahead = r0 + GATHER_PREFETCH_PANELS * K::MR;
                    prefetch_row_starts(
                        x,
                        *cols,
                        &rows[ahead.min(rows.len())..rows.len().min(ahead + K::MR)],
                        pc,
                        kc,
                    );
                    let picked = &rows[r0.min(rows.len())..rows.len().min(r0 + K::MR)];
                    let starts: [_; MAX_MR] = std::array::from_fn(|i| {
                        picked.get(i).map_or(null, |&row| x.as_ptr().wrapping_add(row as usize * cols + pc))
                    });
                    // SAFETY: every picked row is a whole row of `x` (checked by the caller) and
                    // pc + kc <= cols; the dispatcher checked the ISA.
                    unsafe { K::pack_rows(&starts[..picked.len()], kc, panel) }
                }
                ASource::Packed { .. } => unreachable!("pre-packed A is never packed again"),
            }
        }
    }
}

/// How many MR-row panels ahead of its packing the gathered rows are prefetched.
const GATHER_PREFETCH_PANELS: usize = 2;

/// Asks for the first (up to four) cache lines of depth `pc..pc + kc` of each picked row of `x`: gathered
/// rows arrive in scrambled order, so no hardware prefetcher sees them coming.
fn prefetch_row_starts(x: &[f32], cols: usize, picked: &[u32], pc: usize, kc: usize) {
    for &row in picked {
        prefetch_floats(x.as_ptr().wrapping_add(row as usize * cols + pc), kc.min(64));
    }
}

/// Packs all of `a` in the order [`gemm`] consumes it: KC-deep blocks (pc), each all its MR panels.
pub(crate) fn pack_a_all<K: MicroKernel>(a: MatRef) -> Vec<f32> {
    let panels_len = a.rows.div_ceil(K::MR) * K::MR;
    let mut packed = vec![0.0; panels_len * a.cols];
    let source = ASource::View(a);
    for pc in (0..a.cols).step_by(K::KC) {
        let kc = K::KC.min(a.cols - pc);
        source.pack_panels::<K>(0, pc, kc, &mut packed[pc * panels_len..][..panels_len * kc]);
    }
    packed
}

/// The B operand: a view packed on the fly, or panels packed beforehand by [`pack_b_all`].
pub(crate) enum BSource<'a> {
    View(MatRef<'a>),
    Packed(&'a [f32]),
}

/// Packs all of `b` in the order [`gemm`] consumes it: (jc, pc) blocks, each its NR panels.
pub(crate) fn pack_b_all<K: MicroKernel>(b: MatRef) -> Vec<f32> {
    let (k, n) = (b.rows, b.cols);
    let mut packed = Vec::with_capacity(k * n.next_multiple_of(K::NR));
    for jc in (0..n).step_by(K::NC) {
        let b_panels = K::NC.min(n - jc).div_ceil(K::NR);
        for pc in (0..k).step_by(K::KC) {
            let kc = K::KC.min(k - pc);
            for q in 0..b_panels {
                let start = packed.len();
                packed.resize(start + K::NR * kc, 0.0);
                pack_b_panel(&b, pc, jc + q * K::NR, kc, K::NR, &mut packed[start..]);
            }
        }
    }
    packed
}

/// `C = A B` or `C += A B` with kernel `K`. Dimensions and bounds are checked by the caller.
pub(crate) fn gemm<K: MicroKernel>(accum: Accum, a: ASource, b: BSource, c: MatMut, par: Par) {
    let (m, n, k) = (a.rows(), c.cols, a.cols());
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if accum == Accum::Replace {
            for i in 0..m {
                for j in 0..n {
                    c.data[i * c.row_stride + j * c.col_stride] = 0.0;
                }
            }
        }
        return;
    }
    let par = if m * n * k < PARALLEL_MIN_FLOPS { Par::Seq } else { par };
    let threads = match par {
        Par::Seq => 1,
        Par::Rayon => rayon::current_num_threads(),
    };
    let c_ptr = SharedC(c.data.as_mut_ptr());
    let (rs_c, cs_c) = (c.row_stride, c.col_stride);
    let prefetch = m * n * 4 > C_CACHED_BYTES;
    // Loop 3's block height for this CPU's L2 (the tuned MC where it is not reported).
    let block_rows = mc::<K>(crate::cache::detected().l2);
    let mut buf_b = PACK_BUFFERS.take();
    let mut prepacked_offset = 0;

    // Loop 5 (jc): NC-wide column panels of B and C.
    for jc in (0..n).step_by(K::NC) {
        let nc = K::NC.min(n - jc);
        let b_panels = nc.div_ceil(K::NR);
        // Loop 4 (pc): KC-deep slices of the reduction, in increasing order (fixed rounding).
        for pc in (0..k).step_by(K::KC) {
            let kc = K::KC.min(k - pc);
            let overwrite = pc == 0 && accum == Accum::Replace;
            let b_len = b_panels * K::NR * kc;
            let packed_b: &[f32] = match b {
                BSource::View(ref view) => {
                    let packed = aligned(&mut buf_b, b_len);
                    let pack = |(q, out): (usize, &mut [f32])| {
                        pack_b_panel(view, pc, jc + q * K::NR, kc, K::NR, out)
                    };
                    match par {
                        Par::Seq => packed.chunks_mut(K::NR * kc).enumerate().for_each(pack),
                        Par::Rayon => packed.par_chunks_mut(K::NR * kc).enumerate().for_each(pack),
                    }
                    packed
                }
                BSource::Packed(all) => {
                    prepacked_offset += b_len;
                    &all[prepacked_offset - b_len..prepacked_offset]
                }
            };
            // Tasks: row blocks of at most MC rows (loop 3, ic), each packing its A block once. With
            // several threads, about four blocks per thread (a multiple of the thread count, sizes within
            // one MR panel of each other) so that work stealing evens out a preempted thread; a shorter
            // block only streams the B panel from L3 once more. Only when A has too few MR panels are the
            // blocks also split into column chunks of whole NR panels. The task shape never changes a
            // result.
            let wanted_tasks = if threads == 1 { 1 } else { 4 * threads };
            let m_panels = m.div_ceil(K::MR);
            let row_blocks = m.div_ceil(block_rows).max(wanted_tasks).next_multiple_of(threads).min(m_panels);
            let col_chunks = wanted_tasks.div_ceil(row_blocks).min(b_panels);
            let panels_per_chunk = b_panels.div_ceil(col_chunks);
            let col_chunks = b_panels.div_ceil(panels_per_chunk);
            let task = |t: usize| {
                let (block, chunk) = (t / col_chunks, t % col_chunks);
                let ic = block * m_panels / row_blocks * K::MR;
                let mc = ((block + 1) * m_panels / row_blocks * K::MR).min(m) - ic;
                let q_end = ((chunk + 1) * panels_per_chunk).min(b_panels);
                // Loop 3 body: pack this MC x KC block of A just before use, so it is still in L2 for
                // every jr step (packing all of A first would evict the early blocks).
                let mut buf_a = A_BLOCK_BUFFER.take();
                let packed_a = a.block::<K>(ic, mc, pc, kc, &mut buf_a);
                // Loop 2 (jr): NR-wide micro-panels of packed B (one stays in L1 during loop 1).
                for q in chunk * panels_per_chunk..q_end {
                    let j0 = q * K::NR;
                    let b_panel = &packed_b[q * K::NR * kc..][..K::NR * kc];
                    // Loop 1 (ir): MR-tall micro-panels of packed A, streamed from L2.
                    for i0 in (ic..ic + mc).step_by(K::MR) {
                        let a_panel = &packed_a[(i0 - ic) / K::MR * K::MR * kc..][..K::MR * kc];
                        let tile = CTile {
                            // SAFETY: (i0, jc + j0) is inside C; the kernel writes only the valid corner.
                            ptr: unsafe { c_ptr.at(i0 * rs_c + (jc + j0) * cs_c) },
                            row_stride: rs_c,
                            col_stride: cs_c,
                            rows: K::MR.min(m - i0),
                            cols: K::NR.min(nc - j0),
                            overwrite,
                            prefetch,
                        };
                        // SAFETY: panels hold MR*kc and NR*kc floats; the ISA was checked by the dispatcher.
                        unsafe { K::run(kc, a_panel.as_ptr(), b_panel.as_ptr(), tile) };
                    }
                }
                A_BLOCK_BUFFER.set(buf_a);
            };
            let tasks = row_blocks * col_chunks;
            match par {
                Par::Seq => (0..tasks).for_each(task),
                Par::Rayon => (0..tasks).into_par_iter().for_each(task),
            }
        }
    }
    PACK_BUFFERS.set(buf_b);
}
