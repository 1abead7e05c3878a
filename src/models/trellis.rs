//! TRELLIS building blocks (shared/spec/trellis.md §3.4-3.8) and their checkpoint names: the pre-norm
//! transformer block, the (modulated) cross block with adaLN, the sinusoidal absolute position
//! embedding over voxel coordinates and the timestep embedding.
//!
//! Shapes: `x: [N, C]` token rows split into attention segments (batch items or windows).

use crate::nn::{
    Activation, BuildResult, Forward, Init, KvCache, LayerNorm, LayerNormConfig, Linear, Mlp,
    MultiHeadAttention, VarBuilder,
};
use crate::tensor::{shape_err, AttentionSpec, IndexTensor, Result, Tensor};

/// TRELLIS `FeedForwardNet`: `mlp.0` Linear(C, 4C), GELU(tanh), `mlp.2` Linear(4C, C).
fn feed_forward(vb: &VarBuilder, channels: usize) -> BuildResult<Mlp> {
    Mlp::new(&vb.pp("mlp"), &[channels, 4 * channels, channels], Activation::GeluTanh)
}

/// adaLN: `SiLU -> Linear(C, chunks * C)` of a conditioning vector, split into `chunks` tensors
/// (TRELLIS: shift_msa, scale_msa, gate_msa, shift_mlp, scale_mlp, gate_mlp), named
/// `adaLN_modulation.1`. The Linear is zero-initialised so a fresh block is the identity.
pub struct AdaLnModulation {
    pub linear: Linear,
    pub chunks: usize,
}

impl AdaLnModulation {
    pub fn new(vb: &VarBuilder, channels: usize, chunks: usize) -> BuildResult<AdaLnModulation> {
        let linear = Linear::with_init(
            &vb.pp("adaLN_modulation").pp(1),
            channels,
            chunks * channels,
            Init::Zeros,
            Some(Init::Zeros),
        )?;
        Ok(AdaLnModulation { linear, chunks })
    }

    /// `cond: [B, C]` -> `chunks` tensors of `[B, C]`.
    pub fn forward(&self, cond: &Tensor) -> Result<Vec<Tensor>> {
        self.linear.forward(&cond.silu())?.chunk(self.chunks, -1)
    }
}

/// `x * (1 + scale) + shift`, with `shift`/`scale` broadcast against `x`.
pub fn modulate(x: &Tensor, shift: &Tensor, scale: &Tensor) -> Result<Tensor> {
    x.mul(&scale.add_scalar(1.0))?.add(shift)
}

/// Pre-norm block `x += Attn(LN1(x)); x += MLP(LN2(x))` with non-affine LNs (eps 1e-6) and a
/// 4x GELU(tanh) MLP, as TRELLIS `SparseTransformerBlock` (`attn`, `mlp.mlp.0`, `mlp.mlp.2`).
pub struct TransformerBlock {
    pub norm1: LayerNorm,
    pub attn: MultiHeadAttention,
    pub norm2: LayerNorm,
    pub mlp: Mlp,
}

impl TransformerBlock {
    pub fn new(
        vb: &VarBuilder,
        channels: usize,
        heads: usize,
        qk_rms_norm: bool,
    ) -> BuildResult<TransformerBlock> {
        let norm = LayerNormConfig::plain(1e-6);
        Ok(TransformerBlock {
            norm1: LayerNorm::new(&vb.pp("norm1"), channels, norm)?,
            attn: MultiHeadAttention::self_attention(&vb.pp("attn"), channels, heads, qk_rms_norm)?,
            norm2: LayerNorm::new(&vb.pp("norm2"), channels, norm)?,
            mlp: feed_forward(&vb.pp("mlp"), channels)?,
        })
    }

    /// `x: [N, C]` tokens split into attention segments by `spec`.
    pub fn forward(&self, x: &Tensor, spec: &AttentionSpec) -> Result<Tensor> {
        let x = x.add(&self.attn.forward(&self.norm1.forward(x)?, None, spec)?)?;
        x.add(&self.mlp.forward(&self.norm2.forward(&x)?)?)
    }

    /// Causal decoding of new tokens `x: [T, C]` of one sequence against `cache`.
    pub fn forward_step(&self, x: &Tensor, cache: &mut KvCache) -> Result<Tensor> {
        let x = x.add(&self.attn.forward_step(&self.norm1.forward(x)?, cache)?)?;
        x.add(&self.mlp.forward(&self.norm2.forward(&x)?)?)
    }
}

/// Self-attention, cross-attention to a context, then MLP, each residual (TRELLIS
/// `SparseTransformerCrossBlock`); with adaLN (`modulated`) it is `ModulatedTransformerCrossBlock`:
/// `h = LN1(x)(1 + scale_msa) + shift_msa; x += gate_msa SelfAttn(h); x += CrossAttn(LN2(x), ctx);
/// h = LN3(x)(1 + scale_mlp) + shift_mlp; x += gate_mlp MLP(h)`. LN1/LN3 have no affine, LN2 has one,
/// all eps 1e-6; qk RMS norm only on self-attention (§3.6).
pub struct TransformerCrossBlock {
    pub norm1: LayerNorm,
    pub self_attn: MultiHeadAttention,
    pub norm2: LayerNorm,
    pub cross_attn: MultiHeadAttention,
    pub norm3: LayerNorm,
    pub mlp: Mlp,
    pub modulation: Option<AdaLnModulation>,
}

/// The batch item of every row, for rows split into items by `offsets` (from 0, non-decreasing,
/// ending at `rows`).
fn item_of_rows(offsets: &[usize], rows: usize) -> Result<IndexTensor> {
    let valid = offsets.first() == Some(&0)
        && offsets.last() == Some(&rows)
        && offsets.windows(2).all(|w| w[0] <= w[1]);
    if !valid {
        return shape_err("TransformerCrossBlock", format!("offsets {offsets:?} do not split {rows} rows"));
    }
    let items: Vec<usize> =
        offsets.windows(2).enumerate().flat_map(|(b, w)| std::iter::repeat_n(b, w[1] - w[0])).collect();
    Ok(IndexTensor::from_slice(&items))
}

/// Whether a [`TransformerCrossBlock`] has adaLN modulation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Modulation {
    None,
    AdaLn,
}

impl TransformerCrossBlock {
    pub fn new(
        vb: &VarBuilder,
        channels: usize,
        context_channels: usize,
        heads: usize,
        qk_rms_norm: bool,
        modulation: Modulation,
    ) -> BuildResult<TransformerCrossBlock> {
        let (plain, affine) = (LayerNormConfig::plain(1e-6), LayerNormConfig::affine(1e-6));
        Ok(TransformerCrossBlock {
            norm1: LayerNorm::new(&vb.pp("norm1"), channels, plain)?,
            self_attn: MultiHeadAttention::self_attention(&vb.pp("self_attn"), channels, heads, qk_rms_norm)?,
            norm2: LayerNorm::new(&vb.pp("norm2"), channels, affine)?,
            cross_attn: MultiHeadAttention::cross_attention(
                &vb.pp("cross_attn"),
                channels,
                context_channels,
                heads,
            )?,
            norm3: LayerNorm::new(&vb.pp("norm3"), channels, plain)?,
            mlp: feed_forward(&vb.pp("mlp"), channels)?,
            modulation: match modulation {
                Modulation::AdaLn => Some(AdaLnModulation::new(vb, channels, 6)?),
                Modulation::None => None,
            },
        })
    }

    /// `x: [N, C]` rows of items split by `offsets`, `context: [M, C_ctx]` split by `context_offsets`
    /// (item `b` attends to its own rows and its own context), `cond: [B, C]` the adaLN input
    /// (required exactly when the block is modulated).
    pub fn forward(
        &self,
        x: &Tensor,
        offsets: &[usize],
        context: &Tensor,
        context_offsets: &[usize],
        cond: Option<&Tensor>,
    ) -> Result<Tensor> {
        let self_spec = AttentionSpec {
            q_offsets: offsets.to_vec(),
            kv_offsets: offsets.to_vec(),
            causal: false,
            scale: None,
        };
        let cross_spec = AttentionSpec { kv_offsets: context_offsets.to_vec(), ..self_spec.clone() };
        let mods = match (&self.modulation, cond) {
            (Some(m), Some(c)) => {
                let rows = item_of_rows(offsets, x.dim(0)?)?;
                Some(m.forward(c)?.iter().map(|t| t.index_select(0, &rows)).collect::<Result<Vec<_>>>()?)
            }
            (None, None) => None,
            _ => {
                return shape_err(
                    "TransformerCrossBlock",
                    "adaLN condition given to an unmodulated block or missing",
                )
            }
        };
        let mut h = self.norm1.forward(x)?;
        if let Some(m) = &mods {
            h = modulate(&h, &m[0], &m[1])?;
        }
        let mut branch = self.self_attn.forward(&h, None, &self_spec)?;
        if let Some(m) = &mods {
            branch = branch.mul(&m[2])?;
        }
        let x = x.add(&branch)?;
        let x = x.add(&self.cross_attn.forward(&self.norm2.forward(&x)?, Some(context), &cross_spec)?)?;
        let mut h = self.norm3.forward(&x)?;
        if let Some(m) = &mods {
            h = modulate(&h, &m[3], &m[4])?;
        }
        let mut branch = self.mlp.forward(&h)?;
        if let Some(m) = &mods {
            branch = branch.mul(&m[5])?;
        }
        x.add(&branch)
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
    pub mlp: Mlp,
    pub frequency_dim: usize,
}

impl TimestepEmbedder {
    pub fn new(vb: &VarBuilder, channels: usize) -> BuildResult<Self> {
        let frequency_dim = 256;
        let widths = [frequency_dim, channels, channels];
        let mlp = Mlp::with_init(&vb.pp("mlp"), &widths, Activation::Silu, Init::Normal { std: 0.02 })?;
        Ok(TimestepEmbedder { mlp, frequency_dim })
    }

    /// `s: [B]` network times (`1000 t`) -> `[B, C]`.
    pub fn forward(&self, s: &[f32]) -> Result<Tensor> {
        self.mlp.forward(&timestep_sinusoid(s, self.frequency_dim))
    }
}

#[cfg(test)]
mod tests;
