//! Multi-head attention (TRELLIS `MultiHeadAttention`, §3.4): self or cross, optional qk RMS norm,
//! block-diagonal segments and causal masking through [`AttentionSpec`], and a KV cache whose
//! incremental decode equals the full causal forward.
//!
//! Shapes: `x: [N, C]` tokens, `C = H * D`; q/k/v as `[N, H, D]`. Parameter names (under the builder
//! given): `to_qkv` (self) or `to_q` + `to_kv` (cross), `q_rms_norm`, `k_rms_norm`, `to_out`, as the
//! TRELLIS `MultiHeadAttention` these checkpoints come from.

use super::{BuildResult, Forward, Linear, MultiHeadRmsNorm, VarBuilder};
use crate::tensor::{shape_err, AttentionSpec, Result, Tensor};

#[derive(Clone)]
enum Projection {
    SelfQkv(Linear),
    Cross { to_q: Linear, to_kv: Linear },
}

#[derive(Clone)]
pub struct MultiHeadAttention {
    heads: usize,
    head_dim: usize,
    projection: Projection,
    qk_norm: Option<(MultiHeadRmsNorm, MultiHeadRmsNorm)>,
    to_out: Linear,
}

/// Keys and values of the tokens decoded so far, `[L, H, D]` each (one sequence).
#[derive(Default)]
pub struct KvCache {
    keys: Option<Tensor>,
    values: Option<Tensor>,
}

impl KvCache {
    pub fn new() -> KvCache {
        KvCache::default()
    }

    /// Tokens cached so far.
    pub fn len(&self) -> usize {
        self.keys.as_ref().map_or(0, |k| k.shape()[0])
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn append(&mut self, k: Tensor, v: Tensor) -> Result<(Tensor, Tensor)> {
        let join = |old: &Option<Tensor>, new: Tensor| match old {
            Some(o) => Tensor::concat(&[o.clone(), new], 0),
            None => Ok(new),
        };
        let (k, v) = (join(&self.keys, k)?, join(&self.values, v)?);
        (self.keys, self.values) = (Some(k.clone()), Some(v.clone()));
        Ok((k, v))
    }
}

impl MultiHeadAttention {
    fn check_heads(channels: usize, heads: usize) -> Result<usize> {
        if heads == 0 || !channels.is_multiple_of(heads) {
            return shape_err("MultiHeadAttention", format!("{channels} channels into {heads} heads"));
        }
        Ok(channels / heads)
    }

    pub fn self_attention(
        vb: &VarBuilder,
        channels: usize,
        heads: usize,
        qk_rms_norm: bool,
    ) -> BuildResult<Self> {
        let head_dim = Self::check_heads(channels, heads)?;
        let projection = Projection::SelfQkv(Linear::new(&vb.pp("to_qkv"), channels, 3 * channels)?);
        let qk_norm = match qk_rms_norm {
            true => Some((
                MultiHeadRmsNorm::new(&vb.pp("q_rms_norm"), heads, head_dim)?,
                MultiHeadRmsNorm::new(&vb.pp("k_rms_norm"), heads, head_dim)?,
            )),
            false => None,
        };
        let to_out = Linear::new(&vb.pp("to_out"), channels, channels)?;
        Ok(MultiHeadAttention { heads, head_dim, projection, qk_norm, to_out })
    }

    /// Queries from `channels`-wide tokens, keys and values from `context_channels`-wide context.
    pub fn cross_attention(
        vb: &VarBuilder,
        channels: usize,
        context_channels: usize,
        heads: usize,
    ) -> BuildResult<Self> {
        let head_dim = Self::check_heads(channels, heads)?;
        let projection = Projection::Cross {
            to_q: Linear::new(&vb.pp("to_q"), channels, channels)?,
            to_kv: Linear::new(&vb.pp("to_kv"), context_channels, 2 * channels)?,
        };
        let to_out = Linear::new(&vb.pp("to_out"), channels, channels)?;
        Ok(MultiHeadAttention { heads, head_dim, projection, qk_norm: None, to_out })
    }

    /// The `k` projections `[N, H, D]` of `x: [N, C_in]` packed in `linear` (`[k * C, C_in]`), one GEMM
    /// per row block of its weight: each result is contiguous, where slicing the packed `[N, k * C]`
    /// product would leave strided views that attention copies in its forward and again in its
    /// backward, and whose gradients are zero-padded back to `[N, k * C]`.
    fn project_heads(&self, linear: &Linear, x: &Tensor, k: usize) -> Result<Vec<Tensor>> {
        let (n, c) = (x.shape()[0], self.heads * self.head_dim);
        (0..k).map(|i| linear.forward_rows(x, i * c, c)?.reshape(&[n, self.heads, self.head_dim])).collect()
    }

    fn project(&self, x: &Tensor, context: Option<&Tensor>) -> Result<(Tensor, Tensor, Tensor)> {
        let (q, k, v) = match (&self.projection, context) {
            (Projection::SelfQkv(to_qkv), None) => {
                let parts = self.project_heads(to_qkv, x, 3)?;
                (parts[0].clone(), parts[1].clone(), parts[2].clone())
            }
            (Projection::Cross { to_q, to_kv }, Some(ctx)) => {
                let q = self.project_heads(to_q, x, 1)?.remove(0);
                let kv = self.project_heads(to_kv, ctx, 2)?;
                (q, kv[0].clone(), kv[1].clone())
            }
            _ => {
                return shape_err(
                    "MultiHeadAttention",
                    "context given to self-attention or missing for cross",
                )
            }
        };
        match &self.qk_norm {
            Some((qn, kn)) => Ok((qn.forward(&q)?, kn.forward(&k)?, v)),
            None => Ok((q, k, v)),
        }
    }

    fn output(&self, attended: &Tensor) -> Result<Tensor> {
        let n = attended.shape()[0];
        self.to_out.forward(&attended.reshape(&[n, self.heads * self.head_dim])?)
    }

    /// `x: [N, C]` (and `context: [M, C_ctx]` for cross-attention) -> `[N, C]`; `spec` gives the
    /// segments (block-diagonal over batch items or windows) and causality.
    pub fn forward(&self, x: &Tensor, context: Option<&Tensor>, spec: &AttentionSpec) -> Result<Tensor> {
        let (q, k, v) = self.project(x, context)?;
        self.output(&Tensor::attention(&q, &k, &v, spec)?)
    }

    /// Causal self-attention of new tokens `x: [T, C]` of one sequence, appending their keys and values
    /// to `cache`; the result equals rows `L..L+T` of the full causal forward over all `L + T` tokens.
    pub fn forward_step(&self, x: &Tensor, cache: &mut KvCache) -> Result<Tensor> {
        let (q, k, v) = self.project(x, None)?;
        let (k, v) = cache.append(k, v)?;
        let spec = AttentionSpec::single(q.shape()[0], k.shape()[0], true);
        self.output(&Tensor::attention(&q, &k, &v, &spec)?)
    }
}
