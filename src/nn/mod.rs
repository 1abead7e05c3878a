//! Generic neural-network layers over [`Tensor`]: Linear, LayerNorm, GroupNorm, per-head RMS norm, an
//! MLP of chosen widths and activation, multi-head attention with a KV cache, token embeddings; the
//! parameter source that builds them ([`VarBuilder`]), initialisers, half-precision formats and checked
//! safetensors IO (`nn::io`). Architectures and their weight names live in `crate::models`.
//!
//! Layers are built from a [`VarBuilder`], which names each parameter by its path
//! (`blocks.3.attn.to_qkv.weight`) where it is created and records it in a [`ParamStore`]; saving,
//! loading, optimisers and gradient zeroing take that store (a [`Module`]). Layers with one input
//! implement [`Forward`]. Token-major shapes: `[N, C]` rows of features (a dense batch `[B, L, C]` is
//! flattened to `[B*L, C]` with attention segments per item).

mod attention;
mod builder;
mod embed;
pub mod half;
pub mod io;
mod layers;

pub use attention::{KvCache, MultiHeadAttention};
pub use builder::{BuildError, BuildResult, ParamStore, VarBuilder};
pub use embed::Embedding;
pub use layers::{Activation, GroupNorm, LayerNorm, LayerNormConfig, Linear, Mlp, MultiHeadRmsNorm};

use std::sync::{Arc, RwLock};

use crate::rng::Rng;
use crate::tensor::{Result, Tensor};

/// A trainable tensor shared between its layer and whoever updates it (optimiser, loader).
#[derive(Clone)]
pub struct Param(Arc<RwLock<Tensor>>);

impl Param {
    /// Wraps `value` as a gradient-accumulating leaf.
    pub fn new(value: Tensor) -> Param {
        Param(Arc::new(RwLock::new(value.contiguous().detach().requires_grad())))
    }

    /// The current value (a cheap clone that records into the graph).
    pub fn get(&self) -> Tensor {
        self.0.read().unwrap_or_else(|e| e.into_inner()).clone()
    }

    pub fn shape(&self) -> Vec<usize> {
        self.get().shape().to_vec()
    }

    pub fn grad(&self) -> Option<Tensor> {
        self.get().grad()
    }

    pub fn zero_grad(&self) {
        self.get().zero_grad()
    }

    pub fn scale_grad(&self, factor: f32) {
        self.get().scale_grad(factor)
    }

    /// Replaces the values (same shape), keeping the gradient slot.
    pub fn set(&self, values: Vec<f32>) -> Result<()> {
        self.0.write().unwrap_or_else(|e| e.into_inner()).assign(values)
    }
}

/// Anything with named parameters: a [`ParamStore`], or a set of them.
pub trait Module {
    /// Every parameter with its full name, in a fixed order.
    fn named_params(&self) -> Vec<(String, Param)>;

    fn zero_grad(&self) {
        self.named_params().iter().for_each(|(_, p)| p.zero_grad());
    }

    fn param_count(&self) -> usize {
        self.named_params().iter().map(|(_, p)| p.get().numel()).sum()
    }
}

/// A lone parameter (optimised on its own, e.g. a field being fitted), named by the empty path.
impl Module for Param {
    fn named_params(&self) -> Vec<(String, Param)> {
        vec![(String::new(), self.clone())]
    }
}

/// The one forward signature of layers with a single tensor input.
pub trait Forward {
    fn forward(&self, x: &Tensor) -> Result<Tensor>;
}

/// Weight initialisers (TRELLIS §3.8: Xavier-uniform Linear weights, zero biases, N(0, 0.02) for the
/// timestep MLP, zero for adaLN and output heads).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Init {
    /// U(-b, b), `b = sqrt(6 / (fan_in + fan_out))`; for `[out, in, ..]` shapes as in PyTorch.
    XavierUniform,
    Normal {
        std: f32,
    },
    Uniform {
        bound: f32,
    },
    Zeros,
    Ones,
}

impl Init {
    pub fn tensor(self, shape: &[usize], rng: &mut Rng) -> Tensor {
        match self {
            Init::XavierUniform => {
                let receptive: usize = shape.iter().skip(2).product();
                let fan_out = shape.first().copied().unwrap_or(1) * receptive;
                let fan_in = shape.get(1).copied().unwrap_or(1) * receptive;
                let bound = (6.0 / (fan_in + fan_out).max(1) as f32).sqrt();
                Tensor::rand_uniform(shape, -bound, bound, rng)
            }
            Init::Normal { std } => Tensor::randn(shape, std, rng),
            Init::Uniform { bound } => Tensor::rand_uniform(shape, -bound, bound, rng),
            Init::Zeros => Tensor::zeros(shape),
            Init::Ones => Tensor::ones(shape),
        }
    }
}

#[cfg(test)]
mod tests;
