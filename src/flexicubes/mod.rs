//! FlexiCubes: differentiable dual iso-surface extraction (TRELLIS §6.3-§7, FlexiCubes paper).
//!
//! Conventions (trellis.md §7.2): a grid of `res^3` cubes over `(res + 1)^3` vertices, cube `(x, y, z)`
//! has corner `k` at `(x, y, z) + (k & 1, k >> 1 & 1, k >> 2 & 1)`; dense arrays are x-major (linear index
//! `(x * n + y) * n + z`). A vertex is inside when its sdf is `< 0`. Vertex `v` sits at
//! `v / res - 0.5 + tanh(deform_v) / (2 res)` (each vertex moves at most half a cell; TRELLIS's factor
//! `1 - 1e-8` is 1 in f32). Non-finite inputs are rejected. Per-cube weights
//! are the 21 raw TRELLIS channels `[beta (12 edges), alpha (8 corners), gamma]`, activated as
//! `beta = 1 + 0.99 tanh`, `alpha = 1 + 0.99 tanh`, `gamma = 0.99 sigmoid + 0.005`; absent weights are
//! raw 0 (`beta = alpha = 1`, `gamma = 0.5`). Vertex colours (any channel count) go through a sigmoid.
//!
//! Every output is a [`Tensor`](crate::tensor::Tensor) built from tensor ops (index-select, scatter-add, elementwise), so
//! gradients reach sdf, deformation, weights and colours through the interpolation formulas; the case
//! selection and the topology are piecewise constant. Entries: [`extract_dense`] on a full vertex grid,
//! [`extract_sparse`] on active voxels in the TRELLIS per-voxel layout (evaluated over their one-ring
//! dilation, unowned corners at the defaults).

mod extract;
mod measure;
mod sparse;
pub mod tables;

pub use extract::{extract_dense, DenseFields, FlexiMesh};
pub use measure::{surface_stats, SurfaceStats};
pub use sparse::{extract_sparse, SparseExtraction, SparseVoxels};

use crate::tensor::TensorError;

/// `weight_scale` of the FlexiCubes weight activations.
pub const WEIGHT_SCALE: f32 = 0.99;
/// Raw weight channels per cube: beta (12), alpha (8), gamma (1).
pub const WEIGHT_CHANNELS: usize = 21;

/// Errors of FlexiCubes inputs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FlexiError {
    #[error("flexicubes: {0}")]
    Input(String),
    #[error(transparent)]
    Tensor(#[from] TensorError),
}

pub type Result<T> = std::result::Result<T, FlexiError>;
