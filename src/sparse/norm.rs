//! Norms on sparse features (trellis.md §3.1, §3.9): GroupNorm with statistics per batch item over all of
//! its voxels (the item's `[N_b, C]` rows viewed as `[1, C, N_b]`), and LayerNorm per voxel over channels.
//! Both reuse the tensor layer's differentiable norms.

use super::{shape_err, Result, SparseTensor};
use crate::tensor::Tensor;

/// Per-item group norm of `x`'s features: `groups` groups of `C / groups` channels, optional `[C]`
/// affine `gamma` and `beta`.
pub fn sparse_group_norm(
    x: &SparseTensor,
    groups: usize,
    gamma: Option<&Tensor>,
    beta: Option<&Tensor>,
    eps: f32,
) -> Result<SparseTensor> {
    let c = x.channels();
    if groups == 0 || !c.is_multiple_of(groups) {
        return shape_err("sparse_group_norm", format!("{groups} groups for {c} channels"));
    }
    let mut items = Vec::with_capacity(x.batch_size());
    for rows in x.layout().iter().filter(|r| !r.is_empty()) {
        let item = x.feats().narrow(0, rows.start, rows.len())?.t()?.reshape(&[1, c, rows.len()])?;
        let normed = item.group_norm(groups, gamma, beta, eps)?;
        items.push(normed.reshape(&[c, rows.len()])?.t()?);
    }
    let feats = if items.is_empty() { x.feats().clone() } else { Tensor::concat(&items, 0)? };
    x.with_feats(feats.contiguous())
}

/// Layer norm of each voxel's features over channels, optional `[C]` affine.
pub fn sparse_layer_norm(
    x: &SparseTensor,
    gamma: Option<&Tensor>,
    beta: Option<&Tensor>,
    eps: f32,
) -> Result<SparseTensor> {
    x.map_feats(|f| f.layer_norm(gamma, beta, eps))
}
