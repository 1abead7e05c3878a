//! Neural-network layers over [`Tensor`]: parameters with hierarchical names, initialisers, and the
//! building blocks of TRELLIS-style transformers (shared/spec/trellis.md §3.4-3.8).
//!
//! A layer owns [`Param`]s (shared handles to leaf tensors) and implements [`Module::visit_params`],
//! which names each parameter by its path (`blocks.3.attn.to_qkv.weight`); saving, loading, optimisers
//! and gradient zeroing all go through that one visitor. Token-major shapes: `[N, C]` rows of features
//! (a dense batch `[B, L, C]` is flattened to `[B*L, C]` with attention segments per item).

mod attention;
mod embed;
pub mod io;
mod layers;

pub use attention::{KvCache, MultiHeadAttention};
pub use embed::{timestep_sinusoid, AbsolutePositionEmbedder, Embedding, TimestepEmbedder};
pub use layers::{
    modulate, AdaLnModulation, GroupNorm, LayerNorm, Linear, Mlp, MultiHeadRmsNorm, TransformerBlock,
    TransformerCrossBlock,
};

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

/// `prefix.name`, or `name` at the root.
pub fn child(prefix: &str, name: &str) -> String {
    if prefix.is_empty() {
        name.to_string()
    } else {
        format!("{prefix}.{name}")
    }
}

/// Anything with named parameters.
pub trait Module {
    /// Calls `f(full_name, param)` for every parameter in a fixed order.
    fn visit_params(&self, prefix: &str, f: &mut dyn FnMut(&str, &Param));

    /// Every parameter with its full name, in visiting order.
    fn named_params(&self) -> Vec<(String, Param)> {
        let mut out = Vec::new();
        self.visit_params("", &mut |name, p| out.push((name.to_string(), p.clone())));
        out
    }

    fn zero_grad(&self) {
        self.visit_params("", &mut |_, p| p.zero_grad());
    }

    fn param_count(&self) -> usize {
        self.named_params().iter().map(|(_, p)| p.get().numel()).sum()
    }
}

impl<M: Module> Module for Vec<M> {
    fn visit_params(&self, prefix: &str, f: &mut dyn FnMut(&str, &Param)) {
        for (i, m) in self.iter().enumerate() {
            m.visit_params(&child(prefix, &i.to_string()), f);
        }
    }
}

impl<M: Module> Module for Option<M> {
    fn visit_params(&self, prefix: &str, f: &mut dyn FnMut(&str, &Param)) {
        if let Some(m) = self {
            m.visit_params(prefix, f);
        }
    }
}

impl Module for Param {
    fn visit_params(&self, prefix: &str, f: &mut dyn FnMut(&str, &Param)) {
        f(prefix, self);
    }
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

    pub fn param(self, shape: &[usize], rng: &mut Rng) -> Param {
        Param::new(self.tensor(shape, rng))
    }
}

#[cfg(test)]
mod tests;
