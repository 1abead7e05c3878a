//! Multi-head scaled dot-product attention over variable-length segments, forward and backward.
//!
//! Shapes (row-major, tokens outermost): `q: [Lq, H, D]`, `k: [Lk, H, D]`, `v: [Lk, H, Dv]`,
//! `out: [Lq, H, Dv]`, `lse: [Lq, H]` (natural-log log-sum-exp of the scaled scores, saved by the forward
//! for the backward). Tokens are grouped into segments by offset arrays (`q_offsets`, `kv_offsets`, each of
//! length `segments + 1`, starting at 0): queries of segment `s` attend only to keys of segment `s`, which
//! gives block-diagonal (windowed, batched varlen) attention. With `causal`, query `i` of a segment attends
//! to keys `j <= i + (kv_len - q_len)` of it, so a KV-cache step (one query, all past keys) sees every key.
//!
//! # Forward (flash-style, transposed)
//! The forward works transposed, so the softmax runs down columns with whole vectors: tasks are blocks of
//! `FORWARD_BLOCK = 288` queries of one (segment, head), split into sub-tiles of `width` queries (48 on
//! AVX-512, 16 on AVX2, 2 scalar). Every key tile (`FORWARD_BC = 54` keys) is packed once up front, `K` in
//! panels of `key_panel` keys and `V` in panels of `value_panel` value dims, for all heads of a tile at
//! once (`TokenTiles`: one head's rows lie `heads * dim` floats apart, where no prefetcher follows), into
//! cache-line-aligned buffers (`AlignedFloats`), by register block transposes. A task walks the key tiles
//! outermost and, for each sub-tile, runs one fused `ForwardStep`: `S^T = K Q^T` in register tiles (`Q^T`
//! pre-scaled by `scale * log2 e`, so the softmax works in base 2 with the cheap `exp2`), the tile max from
//! the registers, the online-softmax update with queries across vector lanes (running max and sum are
//! vectors: no horizontal reductions), `P^T` written over `S^T`, then `O^T = c O^T + V^T P^T` with the
//! rescale `c` folded into loading `O^T`. The forward saves `lse = m ln 2 + ln l`; `O^T` is normalised in
//! place and transposed into `out` once at the end.
//!
//! Tile sizes (for D = 64): AVX-512 register tiles of 9 keys x 3 query vectors for scores and 8 value dims
//! x 3 query vectors for values (`Simd::outer_products`, hand-scheduled assembly on AVX-512); 8 divides
//! the head dims 32, 64, 128. A sub-tile's `S^T` (54 x 48: 10 KiB) and `Q^T` (12 KiB) stay in L1 beside
//! the streamed K and V panels; a key tile's packed K and V plus the block's sub-tiles stay in L2, so each
//! key tile comes from memory once per 288 queries. 54 is a multiple of the AVX-512 and AVX2 key panels
//! (9, 6; the scalar path pads each tile by 2 keys) and 288 of every width. Any head dim runs through the
//! same kernels (padded to whole panels).
//!
//! # Backward
//! Starts with `D_i = rowsum(dO_i * O_i)` and recomputes `P = exp(S - lse)` tile by tile (base 2, as the
//! forward). With `dS = P * (dO V^T - D)`, `dV += P^T dO` and `dK += scale dS^T Q` are summed over the
//! query tiles in order, `dQ += scale dS K` over the key tiles in order, with no atomics: every output
//! element is owned by one task. When there are enough (segment, head) units for the threads, each unit is
//! one task that walks its key tiles and, for each, its query tiles, so `P` and `dS` are computed once
//! (5 tile products); otherwise two passes over finer tasks, (segment, head, key tile) for `dK` and `dV`,
//! then (segment, head, query tile) for `dQ`, which recompute them (7 products). Both sum in the same
//! order, so any thread count gives the same bits. The query tiles are packed once as left operands (`Q`,
//! `dO` and their transposes) and `dK`, `dV` are accumulated transposed, so score tiles enter the products
//! as stored rows, never as strided columns.
//!
//! Why these choices, with the measurements behind them and the alternatives that measured no better:
//! `kernels/benches/PERF_NOTES.md`.

use crate::gemm::{sgemm_packed, sgemm_packed_a, sgemm_packed_ab, Accum, MatMut, MatRef, PackedA, PackedB};
use crate::isa::{self, Isa};
use crate::par::Par;
use crate::simd::{copy, dispatch, transpose, AlignedFloats, Simd, SimdOp, Transpose};
use crate::vecmath::exp2_softmax_v;
use rayon::prelude::*;
use std::cell::Cell;

/// Queries per forward task: its `FORWARD_BLOCK / width` sub-tiles share each key tile from L2.
const FORWARD_BLOCK: usize = 288;
/// Keys per streamed forward tile (a multiple of the AVX-512 and AVX2 `key_panel`s: 9, 6).
const FORWARD_BC: usize = 54;
/// Queries per backward tile (a multiple of every micro-kernel's MR). The backward's tiles hold
/// `P`, `dS` (`84 x 128`, 42 KiB each) and the packed K/V tiles (32 KiB each) in L2.
const BR: usize = 84;
/// Keys per streamed backward tile.
const BC: usize = 128;

/// Geometry of one attention call.
#[derive(Clone, Copy, Debug)]
pub struct AttentionShape<'a> {
    pub heads: usize,
    pub head_dim: usize,
    pub value_dim: usize,
    pub q_offsets: &'a [usize],
    pub kv_offsets: &'a [usize],
    pub causal: bool,
    /// Multiplies `q . k`; usually `1 / sqrt(head_dim)`.
    pub scale: f32,
}

impl AttentionShape<'_> {
    pub fn q_len(&self) -> usize {
        *self.q_offsets.last().unwrap_or(&0)
    }

    pub fn kv_len(&self) -> usize {
        *self.kv_offsets.last().unwrap_or(&0)
    }

    fn check(&self, q: usize, k: usize, v: usize, out: usize, lse: usize) {
        assert_eq!(self.q_offsets.len(), self.kv_offsets.len(), "attention: offset arrays differ in length");
        assert!(!self.q_offsets.is_empty() && self.q_offsets[0] == 0 && self.kv_offsets[0] == 0);
        assert!(
            self.q_offsets.windows(2).all(|w| w[0] <= w[1])
                && self.kv_offsets.windows(2).all(|w| w[0] <= w[1])
        );
        let (lq, lk, h) = (self.q_len(), self.kv_len(), self.heads);
        assert_eq!(q, lq * h * self.head_dim, "attention: q size");
        assert_eq!(k, lk * h * self.head_dim, "attention: k size");
        assert_eq!(v, lk * h * self.value_dim, "attention: v size");
        assert_eq!(out, lq * h * self.value_dim, "attention: out size");
        assert_eq!(lse, lq * h, "attention: lse size");
    }

    /// Queries and keys of segment `s`.
    fn segment_lens(&self, s: usize) -> (usize, usize) {
        (self.q_offsets[s + 1] - self.q_offsets[s], self.kv_offsets[s + 1] - self.kv_offsets[s])
    }

    /// Number of keys of segment `s` visible to its local query `i`.
    fn visible(&self, s: usize, i: usize) -> usize {
        let (q_len, k_len) = self.segment_lens(s);
        if self.causal {
            (i + 1 + k_len.saturating_sub(q_len)).min(k_len)
        } else {
            k_len
        }
    }

    /// Tiles `(segment, head, first local row, rows)` over the query (or, with `keys`, key) axis.
    fn tiles(&self, keys: bool, size: usize) -> Vec<(usize, usize, usize, usize)> {
        let offsets = if keys { self.kv_offsets } else { self.q_offsets };
        let mut tiles = Vec::new();
        for s in 0..offsets.len() - 1 {
            let len = offsets[s + 1] - offsets[s];
            for head in 0..self.heads {
                tiles.extend((0..len).step_by(size).map(|r0| (s, head, r0, size.min(len - r0))));
            }
        }
        tiles
    }

    /// Key range of query `i` (global index) in segment `s`.
    fn key_range(&self, s: usize, i: usize) -> std::ops::Range<usize> {
        let (q0, q1) = (self.q_offsets[s], self.q_offsets[s + 1]);
        let (k0, k1) = (self.kv_offsets[s], self.kv_offsets[s + 1]);
        if self.causal {
            let visible = (i - q0) + 1 + (k1 - k0).saturating_sub(q1 - q0);
            k0..(k0 + visible).min(k1)
        } else {
            k0..k1
        }
    }
}

/// Forward attention with the active kernels.
pub fn attention_forward(
    shape: &AttentionShape,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    out: &mut [f32],
    lse: &mut [f32],
    par: Par,
) {
    attention_forward_with(isa::active(), shape, q, k, v, out, lse, par)
}

/// [`attention_forward`] on an explicit instruction set.
#[allow(clippy::too_many_arguments)]
pub fn attention_forward_with(
    isa: Isa,
    shape: &AttentionShape,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    out: &mut [f32],
    lse: &mut [f32],
    par: Par,
) {
    shape.check(q.len(), k.len(), v.len(), out.len(), lse.len());
    let (h, dv) = (shape.heads, shape.value_dim);
    let (out_ptr, lse_ptr) = (Shared(out.as_mut_ptr()), Shared(lse.as_mut_ptr()));
    let keys = pack_key_tiles(isa, shape, k, v, par);
    let queries = pack_query_tiles(isa, shape, q, query_vectors(vector_lanes(isa)) * vector_lanes(isa), par);
    let task = |&(s, head, b0, block): &(usize, usize, usize, usize)| {
        forward_block(isa, shape, (&queries, &keys), (s, head, b0, block), |r0, rows, width, o_t, m, l| {
            let first = (shape.q_offsets[s] + r0) * h + head;
            // SAFETY: each (query, head) row belongs to exactly one task; indices are in bounds by check().
            let (out, lse) = unsafe { (out_ptr.at(first * dv), lse_ptr.at(first)) };
            dispatch(
                isa,
                FinishRows {
                    o_t,
                    m,
                    l,
                    width,
                    rows,
                    value_dim: dv,
                    out,
                    out_stride: h * dv,
                    lse,
                    lse_stride: h,
                },
            );
        })
    };
    let tiles = shape.tiles(false, FORWARD_BLOCK);
    match par {
        Par::Seq => tiles.iter().for_each(task),
        Par::Rayon => tiles.par_iter().for_each(task),
    }
}

/// A raw pointer to an output shared by tasks that write disjoint elements.
#[derive(Clone, Copy)]
struct Shared(*mut f32);
// SAFETY: every task writes only the elements it owns.
unsafe impl Send for Shared {}
unsafe impl Sync for Shared {}

impl Shared {
    /// # Safety
    /// `offset` is inside the output and owned by the calling task.
    unsafe fn at(self, offset: usize) -> *mut f32 {
        self.0.add(offset)
    }
}

/// `rows x dim` view of rows `first..first + rows` of head `head` in a `[tokens, heads, dim]` array.
fn head_rows(data: &[f32], first: usize, rows: usize, heads: usize, head: usize, dim: usize) -> MatRef<'_> {
    let start = (first * heads + head) * dim;
    let end = if rows == 0 { start } else { start + (rows - 1) * heads * dim + dim };
    MatRef { data: &data[start..end], rows, cols: dim, row_stride: heads * dim, col_stride: 1 }
}

/// Every key (or query) tile of every (segment, head) packed once as GEMM operands, so the tiles of the
/// other axis that stream past it do not repack it (packing was a third of the run time before).
struct PackedTiles<T> {
    /// Tokens per tile.
    size: usize,
    /// Index of the first tile of segment `s` (tiles follow `AttentionShape::tiles` order), and tiles per
    /// head of it.
    first: Vec<usize>,
    per_head: Vec<usize>,
    tiles: Vec<T>,
}

impl<T: Send> PackedTiles<T> {
    /// Packs each key tile (with `keys`, else each query tile) with `pack(first global token, tokens,
    /// head)`.
    fn new(
        shape: &AttentionShape,
        (keys, size): (bool, usize),
        par: Par,
        pack: impl Fn(usize, usize, usize) -> T + Sync,
    ) -> Self {
        let offsets = if keys { shape.kv_offsets } else { shape.q_offsets };
        let pack = |&(s, head, t0, len): &(usize, usize, usize, usize)| pack(offsets[s] + t0, len, head);
        let list = shape.tiles(keys, size);
        let tiles = match par {
            Par::Seq => list.iter().map(pack).collect(),
            Par::Rayon => list.par_iter().map(pack).collect(),
        };
        let per_head: Vec<usize> = offsets.windows(2).map(|w| (w[1] - w[0]).div_ceil(size)).collect();
        let mut first = vec![0];
        for &tiles in &per_head {
            first.push(first.last().unwrap() + shape.heads * tiles);
        }
        PackedTiles { size, first, per_head, tiles }
    }

    /// The packed operands of the tile starting at local token `t0` of (segment `s`, `head`).
    fn get(&self, s: usize, head: usize, t0: usize) -> &T {
        &self.tiles[self.first[s] + head * self.per_head[s] + t0 / self.size]
    }
}

/// One key tile of the forward, packed for [`ForwardStep`]'s register tiles: `keys` in panels of
/// `key_panel` keys (`[panel][dim][key]`), `values` in panels of `value_panel` value dims
/// (`[panel][key][dim]`), both zero-padded to whole panels.
struct ForwardKeys<'a> {
    keys: &'a [f32],
    values: &'a [f32],
    /// Keys of the tile, and that count padded to whole key panels (the stride of a value panel).
    len: usize,
    padded: usize,
}

thread_local! {
    /// The buffers of [`TokenTiles`] (packed key tiles, packed query sub-tiles), kept between calls on the
    /// calling thread (fresh pages cost a fault and a clearing each) and taken out during a call, so a
    /// nested call simply allocates its own.
    static KEY_TILE_BUFFER: Cell<AlignedFloats> = const { Cell::new(AlignedFloats::new()) };
    static QUERY_TILE_BUFFER: Cell<AlignedFloats> = const { Cell::new(AlignedFloats::new()) };
}

/// Packed operands of token tiles (runs of at most `size` tokens of a segment) for every head, in one
/// buffer of fixed-size slots ordered (segment, tile, head). One packing task fills all heads of a tile
/// from whole `[token][heads * dim]` rows, which it reads in order as the hardware prefetchers expect; a
/// single head's rows alone lie `heads * dim` floats apart, beyond their reach.
struct TokenTiles {
    buffer: AlignedFloats,
    home: &'static std::thread::LocalKey<Cell<AlignedFloats>>,
    /// Tokens per tile, heads, floats per slot (whole cache lines) and the first tile of each segment.
    size: usize,
    heads: usize,
    slot: usize,
    first: Vec<usize>,
}

impl TokenTiles {
    /// Calls `pack(slots, first global token, tokens)` once per tile with its `heads` slots (`heads *
    /// slot` floats, holding what the buffer last held: `pack` writes every float it will read).
    fn new(
        offsets: &[usize],
        (size, heads, slot): (usize, usize, usize),
        home: &'static std::thread::LocalKey<Cell<AlignedFloats>>,
        par: Par,
        pack: impl Fn(&mut [f32], usize, usize) + Sync,
    ) -> Self {
        let slot = slot.next_multiple_of(16);
        let mut first = vec![0];
        let mut tiles = Vec::new();
        for w in offsets.windows(2) {
            tiles.extend((w[0]..w[1]).step_by(size).map(|t| (t, size.min(w[1] - t))));
            first.push(tiles.len());
        }
        let mut buffer = home.take();
        buffer.resize(tiles.len() * heads * slot);
        let pack = |(slots, &(t0, tokens)): (&mut [f32], &(usize, usize))| pack(slots, t0, tokens);
        if heads * slot > 0 {
            match par {
                Par::Seq => buffer.chunks_exact_mut(heads * slot).zip(&tiles).for_each(pack),
                Par::Rayon => buffer.par_chunks_exact_mut(heads * slot).zip(&tiles).for_each(pack),
            }
        }
        TokenTiles { buffer, home, size, heads, slot, first }
    }

    /// The slot of (segment `s`, `head`) for the tile holding local token `t`.
    fn slot(&self, s: usize, head: usize, t: usize) -> &[f32] {
        let start = ((self.first[s] + t / self.size) * self.heads + head) * self.slot;
        &self.buffer[start..start + self.slot]
    }
}

impl Drop for TokenTiles {
    fn drop(&mut self) {
        self.home.set(std::mem::take(&mut self.buffer));
    }
}

/// Where a key tile's operands lie in its [`TokenTiles`] slot: `K` panels first, then `V` panels from the
/// first cache line after room for a full tile's `K`.
struct KeyTileLayout {
    key_step: usize,
    value_step: usize,
    /// Value dims padded to whole value panels, and the offset of the `V` panels in the slot.
    value_dims: usize,
    values_at: usize,
}

impl KeyTileLayout {
    fn new(isa: Isa, shape: &AttentionShape) -> Self {
        let lanes = vector_lanes(isa);
        let (key_step, value_step) = (key_panel(lanes), value_panel(lanes));
        let values_at = (FORWARD_BC.next_multiple_of(key_step) * shape.head_dim).next_multiple_of(16);
        KeyTileLayout {
            key_step,
            value_step,
            value_dims: shape.value_dim.next_multiple_of(value_step),
            values_at,
        }
    }

    /// Floats per slot: room for a full tile.
    fn slot(&self) -> usize {
        self.values_at + self.value_dims * FORWARD_BC.next_multiple_of(self.key_step)
    }

    /// The `K` and `V` panels of a tile of `len` keys in `slot` (`padded` keys: whole key panels).
    fn split<'a>(&self, slot: &'a mut [f32], d: usize, len: usize) -> (&'a mut [f32], &'a mut [f32]) {
        let padded = len.next_multiple_of(self.key_step);
        let (keys, values) = slot.split_at_mut(self.values_at);
        (&mut keys[..padded * d], &mut values[..self.value_dims * padded])
    }
}

/// Packs every key tile of the forward for every head ([`ForwardKeys`] layout, placed by
/// [`KeyTileLayout`]).
fn pack_key_tiles(isa: Isa, shape: &AttentionShape, k: &[f32], v: &[f32], par: Par) -> TokenTiles {
    let layout = KeyTileLayout::new(isa, shape);
    TokenTiles::new(
        shape.kv_offsets,
        (FORWARD_BC, shape.heads, layout.slot()),
        &KEY_TILE_BUFFER,
        par,
        |slots, j0, len| dispatch(isa, PackKeyTile { layout: &layout, shape, k, v, slots, j0, len }),
    )
}

/// Packs the `len` keys from global key `j0` for every head into `slots`: per key panel (its `key_step`
/// token rows, read in order across the heads), `K` by register-block transposes and `V` by row copies.
struct PackKeyTile<'a> {
    layout: &'a KeyTileLayout,
    shape: &'a AttentionShape<'a>,
    k: &'a [f32],
    v: &'a [f32],
    slots: &'a mut [f32],
    j0: usize,
    len: usize,
}

impl SimdOp for PackKeyTile<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let (h, d, dv) = (self.shape.heads, self.shape.head_dim, self.shape.value_dim);
        let (key_step, value_step) = (self.layout.key_step, self.layout.value_step);
        let padded = self.len.next_multiple_of(key_step);
        let mut heads: Vec<(&mut [f32], &mut [f32])> = self
            .slots
            .chunks_exact_mut(self.slots.len() / h)
            .map(|slot| {
                let (keys, values) = self.layout.split(slot, d, self.len);
                // A whole tile of whole value panels writes every float; a tail leaves padding.
                if padded != self.len || self.layout.value_dims != dv {
                    keys.fill(0.0);
                    values.fill(0.0);
                }
                (keys, values)
            })
            .collect();
        for first in (0..self.len).step_by(key_step) {
            let keys_here = key_step.min(self.len - first);
            for (head, (keys, values)) in heads.iter_mut().enumerate() {
                if d > 0 {
                    let rows = &self.k[((self.j0 + first) * h + head) * d..][..(keys_here - 1) * h * d + d];
                    let panel = &mut keys[first * d..][..(d - 1) * key_step + keys_here];
                    transpose::<S>(rows.as_ptr(), h * d, panel.as_mut_ptr(), key_step, (d, keys_here));
                }
                for j in first..first + keys_here {
                    let row = &self.v[((self.j0 + j) * h + head) * dv..][..dv];
                    for (c, chunk) in row.chunks(value_step).enumerate() {
                        copy::<S>(chunk, &mut values[(c * padded + j) * value_step..]);
                    }
                }
            }
        }
    }
}

/// The packed key tile of (segment `s`, `head`) starting at local key `j0` (see [`pack_key_tiles`]).
fn key_tile<'a>(
    layout: &KeyTileLayout,
    shape: &AttentionShape,
    tiles: &'a TokenTiles,
    (s, head, j0): (usize, usize, usize),
) -> ForwardKeys<'a> {
    let len = FORWARD_BC.min(shape.kv_offsets[s + 1] - shape.kv_offsets[s] - j0);
    let padded = len.next_multiple_of(layout.key_step);
    let (slot, d) = (tiles.slot(s, head, j0), shape.head_dim);
    let values = &slot[layout.values_at..][..layout.value_dims * padded];
    ForwardKeys { keys: &slot[..padded * d], values, len, padded }
}

/// Packs every query sub-tile (`width` queries) of the forward for every head: `Q^T` (`D x width`, zero
/// past the sub-tile's queries) times `scale * log2 e`, so the scores come out in base 2.
fn pack_query_tiles(isa: Isa, shape: &AttentionShape, q: &[f32], width: usize, par: Par) -> TokenTiles {
    let (h, d) = (shape.heads, shape.head_dim);
    TokenTiles::new(shape.q_offsets, (width, h, d * width), &QUERY_TILE_BUFFER, par, |slots, i0, rows| {
        dispatch(isa, PackQueryTile { shape, q, slots, width, i0, rows })
    })
}

/// Packs `Q^T` of the `rows` queries from global query `i0` for every head into `slots`, `LANES` token rows
/// at a time (read in order across the heads) by register-block transposes, then scales it.
struct PackQueryTile<'a> {
    shape: &'a AttentionShape<'a>,
    q: &'a [f32],
    slots: &'a mut [f32],
    width: usize,
    i0: usize,
    rows: usize,
}

impl SimdOp for PackQueryTile<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let (h, d, width) = (self.shape.heads, self.shape.head_dim, self.width);
        let mut heads: Vec<&mut [f32]> = self.slots.chunks_exact_mut(self.slots.len() / h).collect();
        if self.rows < width {
            heads.iter_mut().for_each(|q_t| q_t.fill(0.0));
        }
        for first in (0..self.rows).step_by(S::LANES) {
            let queries = S::LANES.min(self.rows - first);
            for (head, q_t) in heads.iter_mut().enumerate() {
                let rows = &self.q[((self.i0 + first) * h + head) * d..][..(queries - 1) * h * d + d];
                let columns = &mut q_t[first..][..(d - 1) * width + queries];
                transpose::<S>(rows.as_ptr(), h * d, columns.as_mut_ptr(), width, (d, queries));
            }
        }
        let factor = S::splat(self.shape.scale * std::f32::consts::LOG2_E);
        for q_t in heads {
            for x in q_t[..d * width].chunks_exact_mut(S::LANES) {
                S::store(x.as_mut_ptr(), S::mul(S::load(x.as_ptr()), factor));
            }
        }
    }
}

/// Query vectors across a forward sub-tile (its `width` is this times the vector lanes): AVX-512 3, so
/// each loaded `Q^T` / `P^T` row feeds three FMAs per broadcast; narrower vectors 2.
const fn query_vectors(lanes: usize) -> usize {
    match lanes {
        16 => 3,
        _ => 2,
    }
}
/// Keys per score panel (`key_panel x query_vectors` accumulators) for a vector width: AVX-512 9 (27 of
/// 32 zmm, with 3 query vectors and a broadcast), AVX2 6 (12 of 16 ymm), scalar 4.
const fn key_panel(lanes: usize) -> usize {
    match lanes {
        16 => 9,
        8 => 6,
        _ => 4,
    }
}
/// Value dims per output panel for a vector width: AVX-512 8 (24 accumulators; divides the head dims 32,
/// 64 and 128), narrower vectors 4.
const fn value_panel(lanes: usize) -> usize {
    match lanes {
        16 => 8,
        _ => 4,
    }
}
/// The largest `query_vectors`, `key_panel` and `value_panel`: register-tile arrays are this long, the
/// kernel uses a prefix.
const MAX_QUERY_VECTORS: usize = 3;
const MAX_KEY_PANEL: usize = 9;
const MAX_VALUE_PANEL: usize = 8;

fn vector_lanes(isa: Isa) -> usize {
    match isa {
        Isa::Scalar => 1,
        Isa::Avx2 => 8,
        Isa::Avx512 => 16,
    }
}

/// The running state of one sub-tile of at most `width` queries.
struct QueryTile<'a> {
    /// Local index of the first query and number of queries.
    r0: usize,
    rows: usize,
    /// `Q^T` (`D x width`, zero past `rows`) times `scale * log2 e` (see [`pack_query_tiles`]).
    q_t: &'a [f32],
    /// Visible keys per query lane (as floats, for a vector compare; lanes past `rows` see `keys`), and
    /// their minimum and maximum.
    visible: Vec<f32>,
    fewest: usize,
    keys: usize,
    /// `O^T` (`Dv` padded to whole value panels `x width`, unnormalised), running max (base 2) and running
    /// sum per query lane.
    o_t: AlignedFloats,
    m: Vec<f32>,
    l: Vec<f32>,
}

/// One block of at most `FORWARD_BLOCK` queries of the forward, in the transposed layout (see the module
/// header): key tiles outermost, so each packed key tile is read from memory once per block and reused
/// from L2 by its sub-tiles. Calls `emit(r0, rows, width, O^T, m, l)` per sub-tile (`O^T` unnormalised,
/// `m` the base-2 running max, `l` the running sum per query lane).
#[allow(clippy::too_many_arguments)]
fn forward_block(
    isa: Isa,
    shape: &AttentionShape,
    (queries, keys): (&TokenTiles, &TokenTiles),
    (s, head, b0, block): (usize, usize, usize, usize),
    mut emit: impl FnMut(usize, usize, usize, &mut [f32], &[f32], &[f32]),
) {
    let (d, dv) = (shape.head_dim, shape.value_dim);
    let lanes = vector_lanes(isa);
    let (key_step, width) = (key_panel(lanes), query_vectors(lanes) * lanes);
    let dv_padded = dv.next_multiple_of(value_panel(lanes));
    let mut tiles: Vec<QueryTile> = (b0..b0 + block)
        .step_by(width)
        .map(|r0| {
            let rows = width.min(b0 + block - r0);
            let q_t = &queries.slot(s, head, r0)[..d * width];
            let visible: Vec<usize> = (r0..r0 + rows).map(|i| shape.visible(s, i)).collect();
            let keys = visible.iter().copied().max().unwrap_or(0);
            let mut lanes = vec![keys as f32; width];
            lanes.iter_mut().zip(&visible).for_each(|(lane, &n)| *lane = n as f32);
            QueryTile {
                r0,
                rows,
                q_t,
                keys,
                fewest: visible.iter().copied().min().unwrap_or(0),
                visible: lanes,
                o_t: AlignedFloats::zeroed(dv_padded * width),
                m: vec![f32::NEG_INFINITY; width],
                l: vec![0.0; width],
            }
        })
        .collect();
    let layout = KeyTileLayout::new(isa, shape);
    let visible = tiles.iter().map(|t| t.keys).max().unwrap_or(0);
    let mut scores = AlignedFloats::zeroed(FORWARD_BC.next_multiple_of(key_step) * width);
    for j0 in (0..visible).step_by(FORWARD_BC) {
        let keys_tile = key_tile(&layout, shape, keys, (s, head, j0));
        for t in tiles.iter_mut().filter(|t| t.keys > j0) {
            // The packed tile holds all its keys; a causal tile may need only the first panels of them.
            let used = t.keys.saturating_sub(j0).min(keys_tile.len);
            let used_panels = used.next_multiple_of(key_step);
            dispatch(
                isa,
                ForwardStep {
                    keys: keys_tile.keys,
                    values: keys_tile.values,
                    tile_keys: keys_tile.padded,
                    used_keys: used_panels,
                    head_dim: d,
                    q_t: t.q_t,
                    visible: &t.visible,
                    first_key: j0,
                    seen_keys: used,
                    mask_from: t.fewest.saturating_sub(j0).min(used),
                    scores: &mut scores[..used_panels * width],
                    o_t: &mut t.o_t,
                    m: &mut t.m,
                    l: &mut t.l,
                },
            );
        }
    }
    for t in &mut tiles {
        emit(t.r0, t.rows, width, &mut t.o_t, &t.m, &t.l);
    }
}

/// One (sub-tile, key tile) step of the forward, fused so the scores never leave L1:
/// 1. `S^T = K Q^T` (base-2 scores, `used_keys x width`) panel by panel in registers, keys at or past each
///    lane's limit set to -inf, the tile's max per query taken from the registers, `S^T` stored once;
/// 2. the online-softmax update: `m_new = max(m, tile max)`, `c = 2^(m - m_new)`;
/// 3. `P^T = 2^(S^T - m_new)` in place and `l = c l + rowsum P`;
/// 4. `O^T = c O^T + V^T P^T`, value panel by value panel, the rescale folded into loading `O^T`.
struct ForwardStep<'a> {
    keys: &'a [f32],
    values: &'a [f32],
    /// Padded keys of the packed tile (the stride of its value panels), and keys used here (whole panels).
    tile_keys: usize,
    used_keys: usize,
    head_dim: usize,
    q_t: &'a [f32],
    /// Visible keys of the segment per query lane, the tile's first key and how many of its keys some
    /// lane sees: a lane's limit is `min(visible - first_key, seen_keys)`; panels from key `mask_from`
    /// on (the smallest limit) need the mask.
    visible: &'a [f32],
    first_key: usize,
    seen_keys: usize,
    mask_from: usize,
    scores: &'a mut [f32],
    o_t: &'a mut [f32],
    m: &'a mut [f32],
    l: &'a mut [f32],
}

impl SimdOp for ForwardStep<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let lanes = S::LANES;
        let (key_step, value_step, vectors) = (key_panel(lanes), value_panel(lanes), query_vectors(lanes));
        let width = vectors * lanes;
        let (d, used) = (self.head_dim, self.used_keys);
        debug_assert!(used.is_multiple_of(key_step) && used <= self.tile_keys);
        debug_assert!(self.keys.len() == self.tile_keys * d && self.q_t.len() == d * width);
        debug_assert!(self.scores.len() == used * width && self.o_t.len().is_multiple_of(value_step * width));
        debug_assert!(self.values.len() * width == self.o_t.len() * self.tile_keys);
        let (zero, neg_inf) = (S::splat(0.0), S::splat(f32::NEG_INFINITY));
        let (q_t, scores) = (self.q_t.as_ptr(), self.scores.as_mut_ptr());
        let mut limit = [zero; MAX_QUERY_VECTORS];
        for (v, limit) in limit.iter_mut().enumerate().take(vectors) {
            let visible = S::load(self.visible.as_ptr().add(v * lanes));
            *limit =
                S::min(S::sub(visible, S::splat(self.first_key as f32)), S::splat(self.seen_keys as f32));
        }

        // 1. Scores and their max.
        let mut tile_max = [neg_inf; MAX_QUERY_VECTORS];
        for first in (0..used).step_by(key_step) {
            let panel = self.keys.as_ptr().add(first * d);
            let mut acc = [[zero; MAX_QUERY_VECTORS]; MAX_KEY_PANEL];
            S::outer_products(&mut acc, (key_step, vectors), panel, q_t, d);
            if first + key_step > self.mask_from {
                for (i, row) in acc.iter_mut().enumerate().take(key_step) {
                    let key = S::splat((first + i) as f32);
                    for (acc, &limit) in row.iter_mut().zip(&limit).take(vectors) {
                        *acc = S::select(S::lt(key, limit), *acc, neg_inf);
                    }
                }
            }
            // Pairs first: a max chain half as long.
            for i in (0..key_step).step_by(2) {
                for v in 0..vectors {
                    let pair = if i + 1 < key_step { S::max(acc[i][v], acc[i + 1][v]) } else { acc[i][v] };
                    tile_max[v] = S::max(tile_max[v], pair);
                }
            }
            for (i, row) in acc.iter().enumerate().take(key_step) {
                for (v, &acc) in row.iter().enumerate().take(vectors) {
                    S::store(scores.add((first + i) * width + v * lanes), acc);
                }
            }
        }

        // 2. New max and the rescale of the old state.
        let (mut base, mut correction) = ([zero; MAX_QUERY_VECTORS], [zero; MAX_QUERY_VECTORS]);
        for v in 0..vectors {
            let m = self.m.as_mut_ptr().add(v * lanes);
            let (m_old, m_new) = (S::load(m), S::max(S::load(m), tile_max[v]));
            // A query with nothing visible yet keeps m = -inf; subtract 0 then so exp2 gives 0, not NaN.
            base[v] = S::select(S::lt(m_new, S::splat(f32::MIN)), zero, m_new);
            correction[v] = exp2_softmax_v::<S>(S::sub(m_old, base[v]));
            S::store(m, m_new);
        }

        // 3. Probabilities in place, and the running sum.
        let mut sum = [zero; MAX_QUERY_VECTORS];
        for j in 0..used {
            for v in 0..vectors {
                let score = scores.add(j * width + v * lanes);
                let p = exp2_softmax_v::<S>(S::sub(S::load(score), base[v]));
                S::store(score, p);
                sum[v] = S::add(sum[v], p);
            }
        }
        for v in 0..vectors {
            let l = self.l.as_mut_ptr().add(v * lanes);
            S::store(l, S::fma(S::load(l), correction[v], sum[v]));
        }

        // 4. O^T = c O^T + V^T P^T.
        for (p, out) in self.o_t.chunks_exact_mut(value_step * width).enumerate() {
            let out = out.as_mut_ptr();
            let panel = self.values.as_ptr().add(p * self.tile_keys * value_step);
            let mut acc = [[zero; MAX_QUERY_VECTORS]; MAX_VALUE_PANEL];
            for (i, row) in acc.iter_mut().enumerate().take(value_step) {
                for (v, acc) in row.iter_mut().enumerate().take(vectors) {
                    *acc = S::mul(S::load(out.add(i * width + v * lanes)), correction[v]);
                }
            }
            S::outer_products(&mut acc, (value_step, vectors), panel, scores, used);
            for (i, row) in acc.iter().enumerate().take(value_step) {
                for (v, &acc) in row.iter().enumerate().take(vectors) {
                    S::store(out.add(i * width + v * lanes), acc);
                }
            }
        }
    }
}

/// Writes a finished forward sub-tile: row `r` of `out` is column `r` of `O^T` times `1 / l_r` (`O^T` is
/// scaled in place, then transposed a vector-square block at a time) and `lse_r = m_r ln 2 + ln l_r`; a
/// query that saw no key gets 0 and -inf.
struct FinishRows<'a> {
    o_t: &'a mut [f32],
    m: &'a [f32],
    l: &'a [f32],
    width: usize,
    rows: usize,
    value_dim: usize,
    /// The sub-tile's first `out` row and `lse` entry, and their strides from one query to the next.
    out: *mut f32,
    out_stride: usize,
    lse: *mut f32,
    lse_stride: usize,
}

impl SimdOp for FinishRows<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let (lanes, width, dv) = (S::LANES, self.width, self.value_dim);
        debug_assert!(width.is_multiple_of(lanes) && self.rows <= width && self.o_t.len() >= dv * width);
        let o_t = self.o_t.as_mut_ptr();
        for q0 in (0..width).step_by(lanes) {
            let l = S::load(self.l.as_ptr().add(q0));
            let norm = S::select(S::lt(S::splat(0.0), l), S::div(S::splat(1.0), l), S::splat(0.0));
            for x in 0..dv {
                let o = o_t.add(x * width + q0);
                S::store(o, S::mul(S::load(o), norm));
            }
        }
        transpose::<S>(o_t, width, self.out, self.out_stride, (self.rows, dv));
        for r in 0..self.rows {
            let l = self.l[r];
            let lse = if l > 0.0 { self.m[r] * std::f32::consts::LN_2 + l.ln() } else { f32::NEG_INFINITY };
            *self.lse.add(r * self.lse_stride) = lse;
        }
    }
}

/// Backward attention: writes `dq`, `dk`, `dv` (overwritten, not accumulated).
#[allow(clippy::too_many_arguments)]
pub fn attention_backward(
    shape: &AttentionShape,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    out: &[f32],
    lse: &[f32],
    dout: &[f32],
    dq: &mut [f32],
    dk: &mut [f32],
    dv: &mut [f32],
    par: Par,
) {
    attention_backward_with(isa::active(), shape, q, k, v, out, lse, dout, dq, dk, dv, par)
}

/// Inputs of the backward shared by its tasks.
struct BackwardInputs<'a> {
    isa: Isa,
    shape: &'a AttentionShape<'a>,
    lse: &'a [f32],
    /// `D_i = rowsum(dO_i * O_i)`, `[Lq, H]`.
    delta: Vec<f32>,
    /// Per key tile: `K^T`, `V^T`, `K`.
    keys: PackedTiles<[PackedB; 3]>,
    queries: PackedTiles<QueryOperands>,
}

/// One query tile of the backward packed as left GEMM operands: `Q` and `dO` (of `S = Q K^T` and
/// `dP = dO V^T`) and their transposes (of `dK^T += Q^T dS` and `dV^T += dO^T P`, which take `dS` and
/// `P` row-major as they are stored, where `dS^T` and `P^T` would be packed from strided columns).
struct QueryOperands {
    q: PackedA,
    dout: PackedA,
    q_t: PackedA,
    dout_t: PackedA,
}

impl BackwardInputs<'_> {
    /// For the query tile at local row `r0` (`rows` rows, `r0` a multiple of `BR`) and the key tile at
    /// local key `j0` of (segment, head): `P` (in `p`) and `dS * scale` (in `ds`), both `rows x bc`
    /// row-major; returns `bc`, the packed `K` tile and the packed query tile.
    #[allow(clippy::too_many_arguments)]
    fn score_grads(
        &self,
        s: usize,
        head: usize,
        r0: usize,
        rows: usize,
        j0: usize,
        p: &mut Vec<f32>,
        ds: &mut Vec<f32>,
    ) -> (usize, &PackedB, &QueryOperands) {
        let shape = self.shape;
        let h = shape.heads;
        let i0 = shape.q_offsets[s] + r0;
        let [keys_t, values_t, keys] = self.keys.get(s, head, j0);
        let query = self.queries.get(s, head, r0);
        let bc = keys_t.cols();
        p.resize(rows * bc, 0.0);
        ds.resize(rows * bc, 0.0);
        sgemm_packed_ab(Accum::Replace, &query.q, keys_t, MatMut::row_major(p, rows, bc), Par::Seq);
        sgemm_packed_ab(Accum::Replace, &query.dout, values_t, MatMut::row_major(ds, rows, bc), Par::Seq);
        let cols: Vec<usize> =
            (r0..r0 + rows).map(|i| shape.visible(s, i).saturating_sub(j0).min(bc)).collect();
        let rows_lse: Vec<f32> = (i0..i0 + rows).map(|i| self.lse[i * h + head]).collect();
        let rows_delta: Vec<f32> = (i0..i0 + rows).map(|i| self.delta[i * h + head]).collect();
        dispatch(
            self.isa,
            ScoreGrads { p, ds, bc, cols: &cols, lse: &rows_lse, delta: &rows_delta, scale: shape.scale },
        );
        (bc, keys, query)
    }
}

/// `P = exp(scale S - lse)` and `dS = scale P (dP - D)` per row, zero past each row's visible keys.
struct ScoreGrads<'a> {
    p: &'a mut [f32],
    ds: &'a mut [f32],
    bc: usize,
    cols: &'a [usize],
    lse: &'a [f32],
    delta: &'a [f32],
    scale: f32,
}

impl SimdOp for ScoreGrads<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        // In base 2, like the forward: `P = 2^(S scale log2 e - lse log2 e)`, one FMA and the cheaper exp2.
        let (scale, scale2) = (S::splat(self.scale), S::splat(self.scale * std::f32::consts::LOG2_E));
        let zero = S::splat(0.0);
        for (r, &n) in self.cols.iter().enumerate() {
            let (p, ds) = (self.p.as_mut_ptr().add(r * self.bc), self.ds.as_mut_ptr().add(r * self.bc));
            let (lse2, delta) = (S::splat(-self.lse[r] * std::f32::consts::LOG2_E), S::splat(self.delta[r]));
            for j in (0..n).step_by(S::LANES) {
                let lanes = S::LANES.min(n - j);
                // P <= 1 in exact arithmetic; the clamp keeps a foreign `lse` from overflowing it.
                let prob =
                    exp2_softmax_v::<S>(S::min(zero, S::fma(S::load_n(p.add(j), lanes, 0.0), scale2, lse2)));
                let grad = S::mul(S::mul(prob, S::sub(S::load_n(ds.add(j), lanes, 0.0), delta)), scale);
                S::store_n(p.add(j), lanes, prob);
                S::store_n(ds.add(j), lanes, grad);
            }
            std::slice::from_raw_parts_mut(p.add(n), self.bc - n).fill(0.0);
            std::slice::from_raw_parts_mut(ds.add(n), self.bc - n).fill(0.0);
        }
    }
}

/// [`attention_backward`] on an explicit instruction set.
#[allow(clippy::too_many_arguments)]
pub fn attention_backward_with(
    isa: Isa,
    shape: &AttentionShape,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    out: &[f32],
    lse: &[f32],
    dout: &[f32],
    dq: &mut [f32],
    dk: &mut [f32],
    dv: &mut [f32],
    par: Par,
) {
    shape.check(q.len(), k.len(), v.len(), out.len(), lse.len());
    assert_eq!(dout.len(), out.len());
    assert_eq!((dq.len(), dk.len(), dv.len()), (q.len(), k.len(), v.len()));
    let (h, d, vd) = (shape.heads, shape.head_dim, shape.value_dim);
    let delta = out
        .chunks_exact(vd.max(1))
        .zip(dout.chunks_exact(vd.max(1)))
        .map(|(o, g)| o.iter().zip(g).map(|(a, b)| a * b).sum())
        .collect();
    let delta = if vd == 0 { vec![0.0; lse.len()] } else { delta };
    let keys = PackedTiles::new(shape, (true, BC), par, |j, bc, head| {
        let (keys, values) = (head_rows(k, j, bc, h, head, d), head_rows(v, j, bc, h, head, vd));
        [PackedB::new(isa, keys.t()), PackedB::new(isa, values.t()), PackedB::new(isa, keys)]
    });
    let queries = PackedTiles::new(shape, (false, BR), par, |i, rows, head| {
        let (q, dout) = (head_rows(q, i, rows, h, head, d), head_rows(dout, i, rows, h, head, vd));
        QueryOperands {
            q: PackedA::new(isa, q),
            dout: PackedA::new(isa, dout),
            q_t: PackedA::new(isa, q.t()),
            dout_t: PackedA::new(isa, dout.t()),
        }
    });
    let inputs = BackwardInputs { isa, shape, lse, delta, keys, queries };
    let (dq_ptr, dk_ptr, dv_ptr) =
        (Shared(dq.as_mut_ptr()), Shared(dk.as_mut_ptr()), Shared(dv.as_mut_ptr()));
    let write_rows = |dst: Shared, first: usize, head: usize, dim: usize, rows: &[f32]| {
        if dim == 0 {
            return;
        }
        for (r, row) in rows.chunks_exact(dim).enumerate() {
            // SAFETY: each (token, head) row of a gradient belongs to exactly one task.
            unsafe {
                std::ptr::copy_nonoverlapping(row.as_ptr(), dst.at(((first + r) * h + head) * dim), dim)
            };
        }
    };
    // dK and dV of one key tile, summed over the query tiles in order; with `dq` (the segment's `dQ` rows
    // of this head), also `dQ += dS K` for those query tiles.
    let key_tile_grads = |(s, head, j0, bc): (usize, usize, usize, usize), mut dq: Option<&mut [f32]>| {
        let (mut p, mut ds) = (Vec::new(), Vec::new());
        let (mut dk_t, mut dv_t) = (vec![0.0f32; d * bc], vec![0.0f32; vd * bc]);
        let (q_len, k_len) = shape.segment_lens(s);
        let first_row = (shape.kv_offsets[s] + j0) * h + head;
        // Query tiles before the one holding `first` see none of these keys (causal).
        let first = if shape.causal { j0.saturating_sub(k_len.saturating_sub(q_len)) } else { 0 };
        for r0 in (first / BR * BR..q_len).step_by(BR) {
            let rows = BR.min(q_len - r0);
            let (_, k_tile, query) = inputs.score_grads(s, head, r0, rows, j0, &mut p, &mut ds);
            let (p, ds) = (MatRef::row_major(&p, rows, bc), MatRef::row_major(&ds, rows, bc));
            sgemm_packed_a(Accum::Add, &query.dout_t, p, MatMut::row_major(&mut dv_t, vd, bc), Par::Seq);
            sgemm_packed_a(Accum::Add, &query.q_t, ds, MatMut::row_major(&mut dk_t, d, bc), Par::Seq);
            if let Some(dq) = dq.as_deref_mut() {
                let dq_tile = MatMut::row_major(&mut dq[r0 * d..(r0 + rows) * d], rows, d);
                sgemm_packed(Accum::Add, ds, k_tile, dq_tile, Par::Seq);
            }
        }
        // SAFETY: each (key, head) row belongs to exactly one task; the rows of `dk^T`, `dv^T` are `bc` long.
        let (dk, dv) = unsafe { (dk_ptr.at(first_row * d), dv_ptr.at(first_row * vd)) };
        for (tile, dst, dim) in [(&dk_t, dk, d), (&dv_t, dv, vd)] {
            let (src, dst_stride) = (tile.as_ptr(), h * dim);
            dispatch(isa, Transpose { src, src_stride: bc, dst, dst_stride, rows: bc, cols: dim });
        }
    };
    // One pass per (segment, head): key tiles outermost, `dQ` summed over them in order as well.
    let unit_task = |&(s, head): &(usize, usize)| {
        let (q_len, k_len) = shape.segment_lens(s);
        let mut dq_unit = vec![0.0f32; q_len * d];
        for j0 in (0..k_len).step_by(BC) {
            key_tile_grads((s, head, j0, BC.min(k_len - j0)), Some(&mut dq_unit));
        }
        write_rows(dq_ptr, shape.q_offsets[s], head, d, &dq_unit);
    };
    // Or two passes over finer tasks: per key tile dK and dV, then per query tile dQ summed over the key
    // tiles in order.
    let key_task = |&tile: &(usize, usize, usize, usize)| key_tile_grads(tile, None);
    let query_task = |&(s, head, r0, rows): &(usize, usize, usize, usize)| {
        let (mut p, mut ds) = (Vec::new(), Vec::new());
        let mut dq_tile = vec![0.0f32; rows * d];
        let keys = (r0..r0 + rows).map(|i| shape.visible(s, i)).max().unwrap_or(0);
        for j0 in (0..keys).step_by(BC) {
            let (bc, k_tile, _) = inputs.score_grads(s, head, r0, rows, j0, &mut p, &mut ds);
            let ds = MatRef::row_major(&ds, rows, bc);
            sgemm_packed(Accum::Add, ds, k_tile, MatMut::row_major(&mut dq_tile, rows, d), Par::Seq);
        }
        write_rows(dq_ptr, shape.q_offsets[s] + r0, head, d, &dq_tile);
    };
    // Both schedules sum every gradient element over the same tiles in the same order (the rows of a
    // query tile that a causal key tile does not reach add exact zeros), so they give the same bits and
    // the choice is only about speed: one pass computes `P` and `dS` once instead of twice (5 products
    // per tile pair, not 7), but has only (segment, head) units to spread over the threads.
    let units: Vec<(usize, usize)> =
        (0..shape.q_offsets.len() - 1).flat_map(|s| (0..h).map(move |head| (s, head))).collect();
    let work = |&(s, _): &(usize, usize)| {
        let (q_len, k_len) = shape.segment_lens(s);
        q_len * k_len
    };
    let threads = match par {
        Par::Seq => 1,
        Par::Rayon => rayon::current_num_threads(),
    };
    let one_pass = units.iter().map(work).max().unwrap_or(0) * threads <= units.iter().map(work).sum();
    match (par, one_pass) {
        (Par::Seq, _) => units.iter().for_each(unit_task),
        (Par::Rayon, true) => units.par_iter().for_each(unit_task),
        (Par::Rayon, false) => {
            shape.tiles(true, BC).par_iter().for_each(key_task);
            shape.tiles(false, BR).par_iter().for_each(query_task);
        }
    }
}

/// Plain twin of [`attention_forward`]: materialises each score row, two-pass softmax.
/// A query row with no visible key (an empty segment of keys) gets zero output and `lse = -inf`.
pub fn attention_forward_reference(
    shape: &AttentionShape,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    out: &mut [f32],
    lse: &mut [f32],
) {
    shape.check(q.len(), k.len(), v.len(), out.len(), lse.len());
    let (h, d, dv) = (shape.heads, shape.head_dim, shape.value_dim);
    let segments = shape.q_offsets.len() - 1;
    let mut scores = Vec::new();
    for s in 0..segments {
        for i in shape.q_offsets[s]..shape.q_offsets[s + 1] {
            let keys = shape.key_range(s, i);
            for head in 0..h {
                let qi = &q[(i * h + head) * d..][..d];
                scores.clear();
                scores.extend(keys.clone().map(|j| {
                    let kj = &k[(j * h + head) * d..][..d];
                    shape.scale * qi.iter().zip(kj).map(|(a, b)| a * b).sum::<f32>()
                }));
                let o = &mut out[(i * h + head) * dv..][..dv];
                o.fill(0.0);
                let max = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                if scores.is_empty() {
                    lse[i * h + head] = f32::NEG_INFINITY;
                    continue;
                }
                let sum: f32 = scores.iter().map(|&x| (x - max).exp()).sum();
                for (p, j) in scores.iter().zip(keys.clone()) {
                    let w = (p - max).exp() / sum;
                    let vj = &v[(j * h + head) * dv..][..dv];
                    o.iter_mut().zip(vj).for_each(|(o, &x)| *o += w * x);
                }
                lse[i * h + head] = max + sum.ln();
            }
        }
    }
}

/// Plain twin of [`attention_backward`]. With `P = exp(S - lse)` and `D_i = rowsum(dO_i * O_i)`:
/// `dV = P^T dO`, `dS = P * (dO V^T - D)`, `dQ = scale dS K`, `dK = scale dS^T Q`.
#[allow(clippy::too_many_arguments)]
pub fn attention_backward_reference(
    shape: &AttentionShape,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    out: &[f32],
    lse: &[f32],
    dout: &[f32],
    dq: &mut [f32],
    dk: &mut [f32],
    dv: &mut [f32],
) {
    shape.check(q.len(), k.len(), v.len(), out.len(), lse.len());
    assert_eq!(dout.len(), out.len());
    assert_eq!((dq.len(), dk.len(), dv.len()), (q.len(), k.len(), v.len()));
    let (h, d, vd) = (shape.heads, shape.head_dim, shape.value_dim);
    dq.fill(0.0);
    dk.fill(0.0);
    dv.fill(0.0);
    let segments = shape.q_offsets.len() - 1;
    for s in 0..segments {
        for i in shape.q_offsets[s]..shape.q_offsets[s + 1] {
            for head in 0..h {
                let row = i * h + head;
                let qi = &q[row * d..][..d];
                let doi = &dout[row * vd..][..vd];
                let oi = &out[row * vd..][..vd];
                let delta: f32 = doi.iter().zip(oi).map(|(a, b)| a * b).sum();
                for j in shape.key_range(s, i) {
                    let col = j * h + head;
                    let kj = &k[col * d..][..d];
                    let vj = &v[col * vd..][..vd];
                    let score = shape.scale * qi.iter().zip(kj).map(|(a, b)| a * b).sum::<f32>();
                    let p = (score - lse[row]).exp();
                    let dp: f32 = doi.iter().zip(vj).map(|(a, b)| a * b).sum();
                    let ds = p * (dp - delta);
                    for c in 0..vd {
                        dv[col * vd + c] += p * doi[c];
                    }
                    for c in 0..d {
                        dq[row * d + c] += shape.scale * ds * kj[c];
                        dk[col * d + c] += shape.scale * ds * qi[c];
                    }
                }
            }
        }
    }
}
