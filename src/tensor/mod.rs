//! f32 tensors with reverse-mode autodiff.
//!
//! A [`Tensor`] is shared immutable storage (`Arc<Storage>`, a `Vec<f32>` whose large buffers go back to
//! `rigel_kernels::pool` when the last view drops, for the next step's outputs) plus a view (shape,
//! element strides, offset), so reshape (when the layout allows), permute/transpose, narrow and expand (broadcast) are free
//! views; [`Tensor::contiguous`] copies explicitly. Every op allocates its output; nothing is written in
//! place except parameters by the optimiser ([`Tensor::assign`]).
//!
//! Autodiff: while gradients are enabled ([`no_grad`] turns them off for a closure and the rayon work it
//! spawns) and an
//! input requires grad, an op records a node (the op from the one primitive enum `autograd::Op`, its
//! inputs and what its backward needs). The nodes reachable from a loss are the tape; [`Tensor::backward`]
//! walks it in reverse creation order and accumulates into leaf gradients until [`Tensor::zero_grad`].
//! Composite ops (mean, RMS norm, group norm, GELU-based layers, losses) are compositions of primitives;
//! attention and layer norm are fused nodes with hand-written backward passes.
//!
//! Shape conventions: row-major, batch axes first; matmul contracts the last axis of the left operand
//! with the second-to-last of the right; numpy broadcasting everywhere elementwise.

pub mod autograd;
#[cfg(test)]
pub(crate) mod harness;
pub mod layout;
#[cfg(test)]
mod op_tests;
mod ops;

pub use autograd::{checkpoint, enable_grad, is_grad_enabled, no_grad};
pub use ops::{AttentionSpec, UnaryOp};

use std::borrow::Cow;
use std::sync::Arc;

use autograd::Node;

/// Errors of tensor construction and ops (shape clashes, bad indices).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TensorError {
    #[error("{op}: {detail}")]
    Shape { op: &'static str, detail: String },
    #[error("{op}: index {index} out of range for an axis of size {size}")]
    Index { op: &'static str, index: usize, size: usize },
    #[error("backward: the loss must have one element, got shape {0:?}")]
    NotScalar(Vec<usize>),
}

pub type Result<T> = std::result::Result<T, TensorError>;

pub(crate) fn shape_err<T>(op: &'static str, detail: impl Into<String>) -> Result<T> {
    Err(TensorError::Shape { op, detail: detail.into() })
}

/// Integer indices with a shape (for gather, scatter-add, index-select, embeddings, argmax results).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct IndexTensor {
    pub data: Vec<usize>,
    pub shape: Vec<usize>,
}

impl IndexTensor {
    pub fn new(data: Vec<usize>, shape: &[usize]) -> Result<Self> {
        if data.len() != shape.iter().product::<usize>() {
            return shape_err("IndexTensor::new", format!("{} indices for shape {shape:?}", data.len()));
        }
        Ok(IndexTensor { data, shape: shape.to_vec() })
    }

    /// A 1-D index list.
    pub fn from_slice(indices: &[usize]) -> Self {
        IndexTensor { data: indices.to_vec(), shape: vec![indices.len()] }
    }
}

/// The values behind tensor views; a large buffer returns to the kernels' pool when dropped.
pub(crate) struct Storage(Vec<f32>);

impl std::ops::Deref for Storage {
    type Target = Vec<f32>;
    fn deref(&self) -> &Vec<f32> {
        &self.0
    }
}

impl Drop for Storage {
    fn drop(&mut self) {
        rigel_kernels::pool::give(std::mem::take(&mut self.0));
    }
}

/// An f32 tensor view; cloning is cheap (shared storage and graph node).
#[derive(Clone)]
pub struct Tensor {
    data: Arc<Storage>,
    shape: Vec<usize>,
    strides: Vec<usize>,
    offset: usize,
    node: Option<Arc<Node>>,
}

impl std::fmt::Debug for Tensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let values = self.values();
        let shown = &values[..values.len().min(8)];
        write!(f, "Tensor{:?} {:?}{}", self.shape, shown, if values.len() > 8 { " .." } else { "" })
    }
}

impl Tensor {
    /// A contiguous tensor owning `data` in row-major order.
    pub fn from_vec(data: Vec<f32>, shape: &[usize]) -> Result<Tensor> {
        if data.len() != shape.iter().product::<usize>() {
            return shape_err("Tensor::from_vec", format!("{} values for shape {shape:?}", data.len()));
        }
        Ok(Tensor::from_parts(data, shape.to_vec()))
    }

    pub(crate) fn from_parts(data: Vec<f32>, shape: Vec<usize>) -> Tensor {
        debug_assert_eq!(data.len(), shape.iter().product::<usize>());
        let strides = layout::contiguous_strides(&shape);
        Tensor { data: Arc::new(Storage(data)), shape, strides, offset: 0, node: None }
    }

    pub fn full(shape: &[usize], value: f32) -> Tensor {
        Tensor::from_parts(vec![value; shape.iter().product()], shape.to_vec())
    }

    pub fn zeros(shape: &[usize]) -> Tensor {
        Tensor::full(shape, 0.0)
    }

    pub fn ones(shape: &[usize]) -> Tensor {
        Tensor::full(shape, 1.0)
    }

    /// A 0-dimensional tensor.
    pub fn scalar(value: f32) -> Tensor {
        Tensor::from_parts(vec![value], vec![])
    }

    /// `0, 1, .., n-1` as f32.
    pub fn arange(n: usize) -> Tensor {
        Tensor::from_parts((0..n).map(|i| i as f32).collect(), vec![n])
    }

    /// Independent N(0, std^2) draws in row-major order.
    pub fn randn(shape: &[usize], std: f32, rng: &mut crate::rng::Rng) -> Tensor {
        let n = shape.iter().product();
        Tensor::from_parts((0..n).map(|_| std * rng.normal()).collect(), shape.to_vec())
    }

    /// Independent U[lo, hi) draws in row-major order.
    pub fn rand_uniform(shape: &[usize], lo: f32, hi: f32, rng: &mut crate::rng::Rng) -> Tensor {
        let n = shape.iter().product();
        Tensor::from_parts((0..n).map(|_| rng.uniform_range(lo, hi)).collect(), shape.to_vec())
    }

    /// Rows of `one_hot[i, c] = (indices[i] == c)`; shape `indices.shape + [classes]`.
    pub fn one_hot(indices: &IndexTensor, classes: usize) -> Result<Tensor> {
        let mut data = vec![0.0; indices.data.len() * classes];
        for (row, &c) in indices.data.iter().enumerate() {
            if c >= classes {
                return Err(TensorError::Index { op: "one_hot", index: c, size: classes });
            }
            data[row * classes + c] = 1.0;
        }
        let mut shape = indices.shape.clone();
        shape.push(classes);
        Ok(Tensor::from_parts(data, shape))
    }

    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    pub fn strides(&self) -> &[usize] {
        &self.strides
    }

    pub fn rank(&self) -> usize {
        self.shape.len()
    }

    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }

    /// Size of `axis`, which may be negative (counted from the end).
    pub fn dim(&self, axis: isize) -> Result<usize> {
        Ok(self.shape[self.axis(axis)?])
    }

    pub(crate) fn axis(&self, axis: isize) -> Result<usize> {
        let rank = self.rank() as isize;
        let a = if axis < 0 { axis + rank } else { axis };
        if a < 0 || a >= rank {
            return shape_err("axis", format!("axis {axis} out of range for shape {:?}", self.shape));
        }
        Ok(a as usize)
    }

    pub fn is_contiguous(&self) -> bool {
        layout::is_contiguous(&self.shape, &self.strides)
    }

    /// The elements in row-major logical order, borrowed when the view is contiguous.
    pub fn values(&self) -> Cow<'_, [f32]> {
        if self.is_contiguous() {
            Cow::Borrowed(&self.data[self.offset..self.offset + self.numel()])
        } else {
            Cow::Owned(self.gather_contiguous())
        }
    }

    pub fn to_vec(&self) -> Vec<f32> {
        self.values().into_owned()
    }

    /// The value of a one-element tensor.
    pub fn item(&self) -> Result<f32> {
        if self.numel() != 1 {
            return shape_err("item", format!("needs one element, shape {:?}", self.shape));
        }
        Ok(self.values()[0])
    }

    /// The same values with no graph history (a constant).
    pub fn detach(&self) -> Tensor {
        Tensor { node: None, ..self.clone() }
    }

    /// Whether gradients flow to or through this tensor.
    pub fn tracks_grad(&self) -> bool {
        self.node.is_some()
    }

    /// A leaf that accumulates a gradient (a parameter or an input being differentiated); keeps the
    /// view's layout.
    pub fn requires_grad(&self) -> Tensor {
        Tensor { node: Some(Node::leaf()), ..self.clone() }
    }

    /// The accumulated gradient of a leaf (`None` before any backward or after `zero_grad`).
    pub fn grad(&self) -> Option<Tensor> {
        self.node.as_ref().and_then(|n| n.leaf_grad())
    }

    /// Multiplies a leaf's accumulated gradient by `factor` (gradient clipping, accumulation averaging).
    pub fn scale_grad(&self, factor: f32) {
        if let Some(n) = &self.node {
            n.map_grad(|g| g.scale(factor));
        }
    }

    pub fn zero_grad(&self) {
        if let Some(n) = &self.node {
            n.clear_grad();
        }
    }

    /// Overwrites a leaf's values in place (optimiser steps, weight loading); shapes must match.
    /// Other views of the old storage keep the old values: the leaf gets fresh storage.
    pub fn assign(&mut self, values: Vec<f32>) -> Result<()> {
        if values.len() != self.numel() {
            return shape_err("assign", format!("{} values for shape {:?}", values.len(), self.shape));
        }
        self.data = Arc::new(Storage(values));
        self.strides = layout::contiguous_strides(&self.shape);
        self.offset = 0;
        Ok(())
    }

    /// Whether two tensors hold bit-identical values and shapes.
    pub fn bit_eq(&self, other: &Tensor) -> bool {
        self.shape == other.shape
            && self.values().iter().zip(other.values().iter()).all(|(a, b)| a.to_bits() == b.to_bits())
    }
}
