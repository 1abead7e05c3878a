//! Dense layers: Linear, LayerNorm, GroupNorm, multi-head RMS norm, MLP, adaLN modulation and the
//! pre-norm transformer block (TRELLIS §3.6).

use super::{child, Init, KvCache, Module, MultiHeadAttention, Param};
use crate::rng::Rng;
use crate::tensor::{shape_err, AttentionSpec, Result, Tensor};

/// `y = x W^T + b` over the last axis; `weight: [out, in]` (PyTorch layout), `bias: [out]`.
pub struct Linear {
    pub weight: Param,
    pub bias: Option<Param>,
}

impl Linear {
    /// Xavier-uniform weight and zero bias, the TRELLIS default.
    pub fn new(input: usize, output: usize, rng: &mut Rng) -> Linear {
        Linear::with_init(input, output, true, Init::XavierUniform, rng)
    }

    pub fn with_init(input: usize, output: usize, bias: bool, weight: Init, rng: &mut Rng) -> Linear {
        Linear {
            weight: weight.param(&[output, input], rng),
            bias: bias.then(|| Init::Zeros.param(&[output], rng)),
        }
    }

    pub fn in_features(&self) -> usize {
        self.weight.shape()[1]
    }

    pub fn out_features(&self) -> usize {
        self.weight.shape()[0]
    }

    /// `x: [.., in] -> [.., out]`; leading axes are flattened into one GEMM.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (input, output) = (self.in_features(), self.out_features());
        if x.shape().last() != Some(&input) {
            return shape_err("Linear", format!("input {:?} for {input} -> {output}", x.shape()));
        }
        let rows = x.numel() / input.max(1);
        let y = x.reshape(&[rows, input])?.matmul(&self.weight.get().t()?)?;
        let y = match &self.bias {
            Some(b) => y.add(&b.get())?,
            None => y,
        };
        let mut shape = x.shape().to_vec();
        *shape.last_mut().expect("checked rank") = output;
        y.reshape(&shape)
    }
}

impl Module for Linear {
    fn visit_params(&self, prefix: &str, f: &mut dyn FnMut(&str, &Param)) {
        f(&child(prefix, "weight"), &self.weight);
        if let Some(b) = &self.bias {
            f(&child(prefix, "bias"), b);
        }
    }
}

/// Layer norm over the last axis, with or without affine (`weight`, `bias` of `[C]`).
pub struct LayerNorm {
    pub weight: Option<Param>,
    pub bias: Option<Param>,
    pub eps: f32,
}

impl LayerNorm {
    pub fn new(channels: usize, affine: bool, eps: f32) -> LayerNorm {
        let mut rng = Rng::new(0);
        LayerNorm {
            weight: affine.then(|| Init::Ones.param(&[channels], &mut rng)),
            bias: affine.then(|| Init::Zeros.param(&[channels], &mut rng)),
            eps,
        }
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (w, b) = (self.weight.as_ref().map(Param::get), self.bias.as_ref().map(Param::get));
        x.layer_norm(w.as_ref(), b.as_ref(), self.eps)
    }
}

impl Module for LayerNorm {
    fn visit_params(&self, prefix: &str, f: &mut dyn FnMut(&str, &Param)) {
        self.weight.visit_params(&child(prefix, "weight"), f);
        self.bias.visit_params(&child(prefix, "bias"), f);
    }
}

/// Group norm of `[B, C, *]` with per-channel affine (TRELLIS uses 32 groups, eps 1e-5).
pub struct GroupNorm {
    pub groups: usize,
    pub weight: Param,
    pub bias: Param,
    pub eps: f32,
}

impl GroupNorm {
    pub fn new(groups: usize, channels: usize, eps: f32) -> GroupNorm {
        let mut rng = Rng::new(0);
        GroupNorm {
            groups,
            weight: Init::Ones.param(&[channels], &mut rng),
            bias: Init::Zeros.param(&[channels], &mut rng),
            eps,
        }
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.group_norm(self.groups, Some(&self.weight.get()), Some(&self.bias.get()), self.eps)
    }
}

impl Module for GroupNorm {
    fn visit_params(&self, prefix: &str, f: &mut dyn FnMut(&str, &Param)) {
        f(&child(prefix, "weight"), &self.weight);
        f(&child(prefix, "bias"), &self.bias);
    }
}

/// Per-head RMS norm of `[.., H, D]` (qk-norm): `x / |x| * gamma * sqrt(D)`, `gamma: [H, D]` init 1,
/// as TRELLIS `MultiHeadRMSNorm` (`F.normalize(x, dim=-1) * gamma * sqrt(D)`).
pub struct MultiHeadRmsNorm {
    pub gamma: Param,
}

impl MultiHeadRmsNorm {
    pub fn new(heads: usize, head_dim: usize) -> MultiHeadRmsNorm {
        MultiHeadRmsNorm { gamma: Init::Ones.param(&[heads, head_dim], &mut Rng::new(0)) }
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        // x / max(|x|, 1e-12) * sqrt(D) equals x / sqrt(mean(x^2)) away from 0; eps keeps 0 finite.
        x.rms_norm(Some(&self.gamma.get()), 1e-24)
    }
}

impl Module for MultiHeadRmsNorm {
    fn visit_params(&self, prefix: &str, f: &mut dyn FnMut(&str, &Param)) {
        f(&child(prefix, "gamma"), &self.gamma);
    }
}

/// `Linear(C, hidden) -> GELU(tanh) -> Linear(hidden, C)` (TRELLIS FeedForwardNet, `mlp.0`, `mlp.2`).
pub struct Mlp {
    pub fc1: Linear,
    pub fc2: Linear,
}

impl Mlp {
    pub fn new(channels: usize, hidden: usize, rng: &mut Rng) -> Mlp {
        Mlp { fc1: Linear::new(channels, hidden, rng), fc2: Linear::new(hidden, channels, rng) }
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.fc2.forward(&self.fc1.forward(x)?.gelu_tanh())
    }
}

impl Module for Mlp {
    fn visit_params(&self, prefix: &str, f: &mut dyn FnMut(&str, &Param)) {
        self.fc1.visit_params(&child(prefix, "mlp.0"), f);
        self.fc2.visit_params(&child(prefix, "mlp.2"), f);
    }
}

/// adaLN: `SiLU -> Linear(C, chunks * C)` of a conditioning vector, split into `chunks` tensors
/// (TRELLIS: shift_msa, scale_msa, gate_msa, shift_mlp, scale_mlp, gate_mlp). The Linear is
/// zero-initialised so a fresh block is the identity.
pub struct AdaLnModulation {
    pub linear: Linear,
    pub chunks: usize,
}

impl AdaLnModulation {
    pub fn new(channels: usize, chunks: usize, rng: &mut Rng) -> AdaLnModulation {
        AdaLnModulation {
            linear: Linear::with_init(channels, chunks * channels, true, Init::Zeros, rng),
            chunks,
        }
    }

    /// `cond: [B, C]` -> `chunks` tensors of `[B, C]`.
    pub fn forward(&self, cond: &Tensor) -> Result<Vec<Tensor>> {
        self.linear.forward(&cond.silu())?.chunk(self.chunks, -1)
    }
}

impl Module for AdaLnModulation {
    fn visit_params(&self, prefix: &str, f: &mut dyn FnMut(&str, &Param)) {
        self.linear.visit_params(&child(prefix, "adaLN_modulation.1"), f);
    }
}

/// `x * (1 + scale) + shift`, with `shift`/`scale` broadcast against `x`.
pub fn modulate(x: &Tensor, shift: &Tensor, scale: &Tensor) -> Result<Tensor> {
    x.mul(&scale.add_scalar(1.0))?.add(shift)
}

/// Pre-norm block `x += Attn(LN1(x)); x += MLP(LN2(x))` with non-affine LNs (eps 1e-6) and a
/// 4x GELU(tanh) MLP, as TRELLIS `SparseTransformerBlock`.
pub struct TransformerBlock {
    pub norm1: LayerNorm,
    pub attn: MultiHeadAttention,
    pub norm2: LayerNorm,
    pub mlp: Mlp,
}

impl TransformerBlock {
    pub fn new(channels: usize, heads: usize, qk_rms_norm: bool, rng: &mut Rng) -> Result<TransformerBlock> {
        Ok(TransformerBlock {
            norm1: LayerNorm::new(channels, false, 1e-6),
            attn: MultiHeadAttention::self_attention(channels, heads, qk_rms_norm, rng)?,
            norm2: LayerNorm::new(channels, false, 1e-6),
            mlp: Mlp::new(channels, 4 * channels, rng),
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

impl Module for TransformerBlock {
    fn visit_params(&self, prefix: &str, f: &mut dyn FnMut(&str, &Param)) {
        self.norm1.visit_params(&child(prefix, "norm1"), f);
        self.attn.visit_params(&child(prefix, "attn"), f);
        self.norm2.visit_params(&child(prefix, "norm2"), f);
        self.mlp.visit_params(&child(prefix, "mlp"), f);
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
fn item_of_rows(offsets: &[usize], rows: usize) -> Result<crate::tensor::IndexTensor> {
    let valid = offsets.first() == Some(&0)
        && offsets.last() == Some(&rows)
        && offsets.windows(2).all(|w| w[0] <= w[1]);
    if !valid {
        return shape_err("TransformerCrossBlock", format!("offsets {offsets:?} do not split {rows} rows"));
    }
    let items: Vec<usize> =
        offsets.windows(2).enumerate().flat_map(|(b, w)| std::iter::repeat_n(b, w[1] - w[0])).collect();
    Ok(crate::tensor::IndexTensor::from_slice(&items))
}

impl TransformerCrossBlock {
    pub fn new(
        channels: usize,
        context_channels: usize,
        heads: usize,
        qk_rms_norm: bool,
        modulated: bool,
        rng: &mut Rng,
    ) -> Result<TransformerCrossBlock> {
        Ok(TransformerCrossBlock {
            norm1: LayerNorm::new(channels, false, 1e-6),
            self_attn: MultiHeadAttention::self_attention(channels, heads, qk_rms_norm, rng)?,
            norm2: LayerNorm::new(channels, true, 1e-6),
            cross_attn: MultiHeadAttention::cross_attention(channels, context_channels, heads, rng)?,
            norm3: LayerNorm::new(channels, false, 1e-6),
            mlp: Mlp::new(channels, 4 * channels, rng),
            modulation: modulated.then(|| AdaLnModulation::new(channels, 6, rng)),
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

impl Module for TransformerCrossBlock {
    fn visit_params(&self, prefix: &str, f: &mut dyn FnMut(&str, &Param)) {
        self.norm1.visit_params(&child(prefix, "norm1"), f);
        self.self_attn.visit_params(&child(prefix, "self_attn"), f);
        self.norm2.visit_params(&child(prefix, "norm2"), f);
        self.cross_attn.visit_params(&child(prefix, "cross_attn"), f);
        self.norm3.visit_params(&child(prefix, "norm3"), f);
        self.mlp.visit_params(&child(prefix, "mlp"), f);
        self.modulation.visit_params(prefix, f);
    }
}
