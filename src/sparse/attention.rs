//! Sparse self-attention partitions (trellis.md §3.4), run through the fused segment attention.
//!
//! - Windowed (swin): window key `(b, ⌊(x+s)/w⌋, ⌊(y+s)/w⌋, ⌊(z+s)/w⌋)` with an additive, non-cyclic
//!   shift `s` ([`swin_shift`]: `w/2` on odd blocks); the batch index is part of the key. Rows are stably
//!   sorted by key, each window is one variable-length segment (at most `w^3` voxels), and results are
//!   scattered back to the original row order.
//! - Full: each batch item's rows are one segment (rows of an item are already contiguous).
//!
//! Shapes: tokens `[N, C]`; `q`, `k`, `v` `[N, H, D]`.

use super::hash::pack_coord;
use super::{shape_err, Result, SparseCoords, SparseTensor};
use crate::nn::MultiHeadAttention;
use crate::tensor::{AttentionSpec, IndexTensor, Tensor};

/// Shift of block `block` in TRELLIS's swin schedule: `window / 2` on odd blocks.
pub fn swin_shift(block: usize, window: usize) -> usize {
    window / 2 * (block % 2)
}

/// Rows grouped into attention segments.
#[derive(Clone, Debug, PartialEq)]
pub struct Partition {
    /// `order[i]`: original row of sorted position `i`.
    pub order: Vec<usize>,
    /// `inverse[row]`: sorted position of original row `row`.
    pub inverse: Vec<usize>,
    /// Segment boundaries in sorted positions, `[0, .., N]`.
    pub offsets: Vec<usize>,
}

impl Partition {
    fn from_order(order: Vec<usize>, offsets: Vec<usize>) -> Partition {
        let mut inverse = vec![0; order.len()];
        order.iter().enumerate().for_each(|(i, &row)| inverse[row] = i);
        Partition { order, inverse, offsets }
    }

    /// Swin windows of size `window` shifted by `shift` over `coords`.
    pub fn windows(coords: &SparseCoords, window: usize, shift: usize) -> Result<Partition> {
        if window == 0 || shift >= window {
            return shape_err("window partition", format!("window {window}, shift {shift}"));
        }
        let (w, s) = (window as i32, shift as i32);
        let keys: Vec<u64> = coords
            .coords()
            .iter()
            .map(|c| {
                pack_coord([c[0], (c[1] + s) / w, (c[2] + s) / w, (c[3] + s) / w]).expect("window of a voxel")
            })
            .collect();
        let mut order: Vec<usize> = (0..keys.len()).collect();
        order.sort_by_key(|&r| keys[r]);
        let mut offsets = vec![0];
        offsets.extend((1..order.len()).filter(|&i| keys[order[i]] != keys[order[i - 1]]));
        if !order.is_empty() {
            offsets.push(order.len());
        }
        Ok(Partition::from_order(order, offsets))
    }

    /// One segment per batch item (empty items give empty segments).
    pub fn items(coords: &SparseCoords) -> Partition {
        Partition::from_order((0..coords.len()).collect(), coords.item_offsets())
    }

    pub fn spec(&self) -> AttentionSpec {
        AttentionSpec {
            q_offsets: self.offsets.clone(),
            kv_offsets: self.offsets.clone(),
            causal: false,
            scale: None,
        }
    }

    /// Rows of `t` (first axis) in sorted order.
    pub fn gather(&self, t: &Tensor) -> Result<Tensor> {
        Ok(t.index_select(0, &IndexTensor::from_slice(&self.order))?)
    }

    /// Sorted rows of `t` back in the original order.
    pub fn scatter(&self, t: &Tensor) -> Result<Tensor> {
        Ok(t.index_select(0, &IndexTensor::from_slice(&self.inverse))?)
    }

    /// Fused attention of `q, k, v: [N, H, D]` within each segment, in the original row order.
    pub fn attention(&self, q: &Tensor, k: &Tensor, v: &Tensor) -> Result<Tensor> {
        let out = Tensor::attention(&self.gather(q)?, &self.gather(k)?, &self.gather(v)?, &self.spec())?;
        self.scatter(&out)
    }
}

/// Multi-head self-attention of `x` within the segments of `partition` (same coordinates out).
pub fn sparse_self_attention(
    attn: &MultiHeadAttention,
    x: &SparseTensor,
    partition: &Partition,
) -> Result<SparseTensor> {
    if partition.order.len() != x.len() {
        return shape_err(
            "sparse_self_attention",
            format!("partition of {} rows for {} voxels", partition.order.len(), x.len()),
        );
    }
    let sorted = partition.gather(x.feats())?;
    let out = attn.forward(&sorted, None, &partition.spec())?;
    x.with_feats(partition.scatter(&out)?)
}

/// Swin-window self-attention (window `w`, shift `s`).
pub fn windowed_self_attention(
    attn: &MultiHeadAttention,
    x: &SparseTensor,
    window: usize,
    shift: usize,
) -> Result<SparseTensor> {
    sparse_self_attention(attn, x, &Partition::windows(x.coord_set(), window, shift)?)
}

/// Self-attention over all voxels of each batch item.
pub fn full_self_attention(attn: &MultiHeadAttention, x: &SparseTensor) -> Result<SparseTensor> {
    sparse_self_attention(attn, x, &Partition::items(x.coord_set()))
}
