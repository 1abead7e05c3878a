//! Sparse voxel tensors and the ops of TRELLIS's sparse networks.
//!
//! Conventions (trellis.md §1, §3): a coordinate is `(b, x, y, z)` as `[i32; 4]`, every component in
//! `0..=65535`; features are a `[N, C]` tensor whose row `i` belongs to coordinate `i`; rows of one batch
//! item are contiguous and `layout[b]` is that item's row range. Coordinate sets are shared (`Arc`) and
//! immutable, and carry their caches (voxel hash, kernel maps), so every layer on the same coordinates
//! reuses one kernel map.
//!
//! - [`hash`]: the voxel hash, keyed by the exact packed coordinate.
//! - [`tensor`]: [`SparseTensor`] and its coordinate set [`SparseCoords`].
//! - [`kernel_map`]: cached rulebooks; [`conv`]: submanifold convolution (forward and backward).
//! - [`spatial`]: downsample / upsample / subdivide; [`norm`]: per-item GroupNorm, per-voxel LayerNorm.
//! - [`attention`]: swin-window and per-item partitions for the fused attention; [`serialize`]: z-order.
//! - [`dense`]: channels-last dense Conv3d (k3 pad 1, k2 stride 2), 3D pixel shuffle, channel LayerNorm.

pub mod attention;
pub mod conv;
pub mod dense;
pub mod hash;
pub mod kernel_map;
pub mod norm;
pub mod serialize;
pub mod spatial;
pub mod tensor;
#[cfg(test)]
mod tests;

pub use attention::{full_self_attention, swin_shift, windowed_self_attention, Partition};
pub use conv::{submanifold_conv, SparseConv3d};
pub use hash::VoxelHash;
pub use kernel_map::KernelMap;
pub use norm::{sparse_group_norm, sparse_layer_norm};
pub use spatial::{downsample, subdivide, upsample};
pub use tensor::{SparseCoords, SparseTensor};

use crate::tensor::{Tensor, TensorError};

/// A voxel coordinate `(batch, x, y, z)`.
pub type Coord = [i32; 4];

/// Errors of sparse-tensor construction and ops.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SparseError {
    #[error("voxel coordinate {0:?} has a component outside 0..=65535")]
    CoordOutOfRange(Coord),
    #[error("voxel coordinate {coord:?} appears at rows {first} and {second}")]
    DuplicateCoord { coord: Coord, first: usize, second: usize },
    #[error("{0} voxels exceed the 32-bit row index")]
    TooManyVoxels(usize),
    #[error(
        "row {row}: batch index {batch} breaks the contiguous ascending item order (batch size {batch_size})"
    )]
    BatchOrder { row: usize, batch: i32, batch_size: usize },
    #[error("{op}: {detail}")]
    Shape { op: &'static str, detail: String },
    #[error("upsample: the tensor's coordinates do not come from a downsample")]
    NoDownsampleLink,
    #[error(transparent)]
    Tensor(#[from] TensorError),
}

pub type Result<T> = std::result::Result<T, SparseError>;

/// Gradient of a per-channel bias added to every row of a `[rows, channels]` output: the column sums of
/// the output gradient `grad_out`, in row order (fixed, so the sum does not depend on threads).
pub(crate) fn bias_grad(grad_out: &[f32], channels: usize) -> Tensor {
    let mut db = vec![0.0f32; channels];
    grad_out.chunks_exact(channels).for_each(|row| db.iter_mut().zip(row).for_each(|(d, g)| *d += g));
    Tensor::from_vec(db, &[channels]).expect("the bias gradient has the bias's shape")
}

pub(crate) fn shape_err<T>(op: &'static str, detail: impl Into<String>) -> Result<T> {
    Err(SparseError::Shape { op, detail: detail.into() })
}
