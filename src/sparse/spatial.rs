//! Resolution changes of sparse tensors (trellis.md §3.3).
//!
//! - [`downsample`]: coordinates `c -> ⌊c / s⌋` per spatial axis (batch kept), unique parents sorted
//!   lexicographically by `(b, x, y, z)`; parent features are the mean of their children. The coarse
//!   coordinate set keeps the child -> parent index and the fine coordinate set.
//! - [`upsample`]: the paired inverse: each child (in the original order, on the original coordinate set,
//!   whose kernel maps stay cached) gets its parent's features.
//! - [`subdivide`]: every voxel `c` spawns `2c + {0,1}^3` (parent-major, z fastest) carrying its features.

use std::sync::Arc;

use super::hash::{pack_coord, unpack_coord};
use super::tensor::{DownsampleLink, SparseCoords};
use super::{shape_err, Coord, Result, SparseError, SparseTensor};
use crate::tensor::autograd::CustomBackward;
use crate::tensor::{IndexTensor, Tensor};

/// Mean-pools `x` by `factor` per spatial axis onto the sorted unique parent coordinates.
pub fn downsample(x: &SparseTensor, factor: usize) -> Result<SparseTensor> {
    if factor == 0 || factor > u16::MAX as usize {
        return shape_err("downsample", format!("factor {factor}"));
    }
    let s = factor as i32;
    let parent_key =
        |c: &Coord| pack_coord([c[0], c[1] / s, c[2] / s, c[3] / s]).expect("a parent of a valid voxel");
    let mut keys: Vec<u64> = x.coords().iter().map(parent_key).collect();
    keys.sort_unstable();
    keys.dedup();
    let parent: Vec<u32> = x
        .coords()
        .iter()
        .map(|c| keys.binary_search(&parent_key(c)).expect("every parent is listed") as u32)
        .collect();
    let mut counts = vec![0u32; keys.len()];
    parent.iter().for_each(|&p| counts[p as usize] += 1);
    let coarse_coords: Vec<Coord> = keys.iter().map(|&k| unpack_coord(k)).collect();
    let link = DownsampleLink { fine: Arc::clone(x.coord_set()), factor, parent: parent.clone() };
    let coarse = Arc::new(SparseCoords::with_link(coarse_coords, x.batch_size(), link)?);

    let (n_coarse, c) = (keys.len(), x.channels());
    let xv = x.feats().values();
    let mut y = vec![0.0f32; n_coarse * c];
    for (row, &p) in parent.iter().enumerate() {
        let dst = &mut y[p as usize * c..][..c];
        dst.iter_mut().zip(&xv[row * c..][..c]).for_each(|(d, v)| *d += v);
    }
    for (row, &count) in y.chunks_exact_mut(c.max(1)).zip(&counts) {
        let inv = 1.0 / count as f32;
        row.iter_mut().for_each(|v| *v *= inv);
    }
    let feats = Tensor::from_custom_op(
        y,
        &[n_coarse, c],
        MeanPoolBackward { parent, counts },
        vec![x.feats().clone()],
    )?;
    SparseTensor::from_shared(coarse, feats)
}

struct MeanPoolBackward {
    parent: Vec<u32>,
    counts: Vec<u32>,
}

impl CustomBackward for MeanPoolBackward {
    fn backward(&self, inputs: &[Tensor], grad: &Tensor) -> crate::tensor::Result<Vec<Option<Tensor>>> {
        let c = inputs[0].shape()[1];
        let gv = grad.values();
        let mut dx = Vec::with_capacity(self.parent.len() * c);
        for &p in &self.parent {
            let inv = 1.0 / self.counts[p as usize] as f32;
            dx.extend(gv[p as usize * c..][..c].iter().map(|g| g * inv));
        }
        Ok(vec![Some(Tensor::from_vec(dx, inputs[0].shape())?)])
    }
}

/// Features of a downsampled tensor `coarse` carried back to the fine voxels it was pooled from, on the
/// fine coordinate set (original rows and order).
pub fn upsample(coarse: &SparseTensor) -> Result<SparseTensor> {
    let Some(link) = coarse.coord_set().downsample_link() else {
        return Err(SparseError::NoDownsampleLink);
    };
    let index: Vec<usize> = link.parent.iter().map(|&p| p as usize).collect();
    let feats = coarse.feats().index_select(0, &IndexTensor::from_slice(&index))?;
    SparseTensor::from_shared(Arc::clone(&link.fine), feats)
}

/// Each voxel to its 8 children `2c + (i, j, k)` (parent-major, z fastest), features copied.
pub fn subdivide(x: &SparseTensor) -> Result<SparseTensor> {
    let mut coords = Vec::with_capacity(x.len() * 8);
    for c in x.coords() {
        for child in 0..8 {
            let (i, j, k) = (child >> 2, (child >> 1) & 1, child & 1);
            coords.push([c[0], 2 * c[1] + i, 2 * c[2] + j, 2 * c[3] + k]);
        }
    }
    let index: Vec<usize> = (0..x.len() * 8).map(|r| r / 8).collect();
    let feats = x.feats().index_select(0, &IndexTensor::from_slice(&index))?;
    SparseTensor::new(coords, feats, x.batch_size())
}
