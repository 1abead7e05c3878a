//! Embeddings: token tables, the TRELLIS sinusoidal absolute position embedding over integer voxel
//! coordinates (§3.5) and the timestep embedding (§3.7).

use super::{child, Init, Linear, Module, Param};
use crate::rng::Rng;
use crate::tensor::{IndexTensor, Result, Tensor};

/// A learned table `weight: [V, D]` looked up by token id.
pub struct Embedding {
    pub weight: Param,
}

impl Embedding {
    /// N(0, 1) rows, as PyTorch's default.
    pub fn new(vocab: usize, dim: usize, rng: &mut Rng) -> Embedding {
        Embedding { weight: Init::Normal { std: 1.0 }.param(&[vocab, dim], rng) }
    }

    /// `ids` of any shape -> `ids.shape + [D]`.
    pub fn forward(&self, ids: &IndexTensor) -> Result<Tensor> {
        self.weight.get().embedding(ids)
    }
}

impl Module for Embedding {
    fn visit_params(&self, prefix: &str, f: &mut dyn FnMut(&str, &Param)) {
        f(&child(prefix, "weight"), &self.weight);
    }
}

/// TRELLIS `AbsolutePositionEmbedder` with `in_channels = 3`: `F = C / 3 / 2` frequencies
/// `f_j = 1 / 10000^(j / F)` (f32, as torch computes them); each axis value `a` (an integer voxel
/// coordinate) gives `[sin(a f_0..), cos(a f_0..)]`; axes x, y, z are concatenated and zero-padded to C.
pub struct AbsolutePositionEmbedder {
    channels: usize,
    freqs: Vec<f32>,
}

impl AbsolutePositionEmbedder {
    pub fn new(channels: usize) -> Self {
        let freq_dim = channels / 3 / 2;
        let freqs = (0..freq_dim).map(|j| 1.0 / 10000f32.powf(j as f32 / freq_dim as f32)).collect();
        AbsolutePositionEmbedder { channels, freqs }
    }

    /// `coords: [N]` of `(x, y, z)` -> `[N, C]`.
    pub fn forward(&self, coords: &[[i32; 3]]) -> Tensor {
        let f = self.freqs.len();
        let mut data = vec![0.0; coords.len() * self.channels];
        for (row, c) in data.chunks_exact_mut(self.channels).zip(coords) {
            for (axis, &a) in c.iter().enumerate() {
                let base = axis * 2 * f;
                for (j, &freq) in self.freqs.iter().enumerate() {
                    let arg = a as f32 * freq;
                    row[base + j] = arg.sin();
                    row[base + f + j] = arg.cos();
                }
            }
        }
        Tensor::from_vec(data, &[coords.len(), self.channels]).expect("sized above")
    }
}

/// TRELLIS `timestep_embedding`: `freq_j = exp(-ln(10000) j / half)`, `[cos(s freq), sin(s freq)]`
/// (cosine first), a zero column when `dim` is odd. `s` is the network's time input (`1000 t`).
pub fn timestep_sinusoid(s: &[f32], dim: usize) -> Tensor {
    let half = dim / 2;
    let freqs: Vec<f32> = (0..half).map(|j| (-(10000f32.ln()) * j as f32 / half as f32).exp()).collect();
    let mut data = vec![0.0; s.len() * dim];
    for (row, &t) in data.chunks_exact_mut(dim.max(1)).zip(s) {
        for (j, &freq) in freqs.iter().enumerate() {
            row[j] = (t * freq).cos();
            row[half + j] = (t * freq).sin();
        }
    }
    Tensor::from_vec(data, &[s.len(), dim]).expect("sized above")
}

/// TRELLIS `TimestepEmbedder`: 256-d sinusoid -> `Linear(256, C)` -> SiLU -> `Linear(C, C)`, weights
/// N(0, 0.02), zero biases (§3.8); parameters `mlp.0.*`, `mlp.2.*`.
pub struct TimestepEmbedder {
    pub fc1: Linear,
    pub fc2: Linear,
    pub frequency_dim: usize,
}

impl TimestepEmbedder {
    pub fn new(channels: usize, rng: &mut Rng) -> Self {
        let init = Init::Normal { std: 0.02 };
        TimestepEmbedder {
            fc1: Linear::with_init(256, channels, true, init, rng),
            fc2: Linear::with_init(channels, channels, true, init, rng),
            frequency_dim: 256,
        }
    }

    /// `s: [B]` network times (`1000 t`) -> `[B, C]`.
    pub fn forward(&self, s: &[f32]) -> Result<Tensor> {
        self.fc2.forward(&self.fc1.forward(&timestep_sinusoid(s, self.frequency_dim))?.silu())
    }
}

impl Module for TimestepEmbedder {
    fn visit_params(&self, prefix: &str, f: &mut dyn FnMut(&str, &Param)) {
        self.fc1.visit_params(&child(prefix, "mlp.0"), f);
        self.fc2.visit_params(&child(prefix, "mlp.2"), f);
    }
}
