//! The small GPT of `rigel bench train-step` (and of its PyTorch twin in `benches/vs_reference.sh`):
//! token embedding (vocab 512) plus a learned position embedding (128 positions), 4 pre-LN blocks of
//! width 256 with 4 heads and causal self-attention, MLP ratio 4 with GELU(tanh), a final LayerNorm, a
//! linear head and cross-entropy; AdamW at lr 1e-3, weight decay 0.01, on batches of 4 x 128 tokens.
//! `gpt-cross` adds to every block, after self-attention, a pre-LN cross-attention to 1024 condition
//! tokens of width 256 per batch item (constants: no gradient flows into them).
//!
//! Shapes: `B` items of `T` tokens as rows `[B*T, C]`; the condition `[B*M, C]`; logits `[B*T, V]`.
//! Weight names (the twin's too): `wte.weight`, `wpe.weight`, `blocks.{i}.ln_1.*`,
//! `blocks.{i}.attn.{to_qkv,to_out}.*`, `blocks.{i}.ln_cross.*`,
//! `blocks.{i}.cross_attn.{to_q,to_kv,to_out}.*`, `blocks.{i}.ln_2.*`, `blocks.{i}.mlp.{0,2}.*`,
//! `ln_f.*`, `head.*`.

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::nn::{
    Activation, BuildResult, Embedding, Forward, Init, LayerNorm, LayerNormConfig, Linear, Mlp, Module,
    MultiHeadAttention, ParamStore, VarBuilder,
};
use crate::optim::{AdamW, AdamWConfig};
use crate::rng::Rng;
use crate::tensor::{checkpoint, AttentionSpec, IndexTensor, Result, Tensor};

/// The architecture and batch; [`GptConfig::gpt`] and [`GptConfig::gpt_cross`] are the benchmark's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GptConfig {
    pub vocab: usize,
    /// Tokens per item (`T`), also the number of learned positions.
    pub context: usize,
    pub layers: usize,
    pub width: usize,
    pub heads: usize,
    pub mlp_ratio: usize,
    /// Condition tokens per item for the cross-attention (`M`); none without cross-attention.
    pub condition_tokens: Option<usize>,
    pub batch: usize,
    pub ln_eps: f32,
    /// Recompute each block in the backward instead of keeping its activations.
    #[serde(default)]
    pub checkpoint_blocks: bool,
}

impl GptConfig {
    pub fn gpt() -> GptConfig {
        GptConfig {
            vocab: 512,
            context: 128,
            layers: 4,
            width: 256,
            heads: 4,
            mlp_ratio: 4,
            condition_tokens: None,
            batch: 4,
            ln_eps: 1e-5,
            checkpoint_blocks: false,
        }
    }

    pub fn gpt_cross() -> GptConfig {
        GptConfig { condition_tokens: Some(1024), ..GptConfig::gpt() }
    }

    /// Multiply-adds x 2 of one forward pass (GEMMs and attention; the backward is about twice it).
    pub fn forward_flops(&self) -> f64 {
        let (b, t, c) = (self.batch as f64, self.context as f64, self.width as f64);
        let rows = b * t;
        let hidden = (self.mlp_ratio * self.width) as f64;
        // qkv + out + MLP per token; causal attention touches half the T x T scores (QK^T and PV).
        let mut block = 2.0 * rows * (3.0 * c * c + c * c + 2.0 * c * hidden) + 2.0 * b * t * t * c;
        if let Some(m) = self.condition_tokens {
            let m = m as f64;
            block += 2.0 * rows * 2.0 * c * c + 2.0 * b * m * 2.0 * c * c + 4.0 * b * t * m * c;
        }
        self.layers as f64 * block + 2.0 * rows * c * self.vocab as f64
    }
}

/// One pre-LN block: `x += SelfAttn(LN1 x)`, optionally `x += CrossAttn(LNc x, cond)`, `x += MLP(LN2 x)`.
#[derive(Clone)]
struct Block {
    ln_1: LayerNorm,
    attn: MultiHeadAttention,
    cross: Option<(LayerNorm, MultiHeadAttention)>,
    ln_2: LayerNorm,
    mlp: Mlp,
}

/// What a block attends to beyond its own rows: the causal self spec and the condition with its spec.
#[derive(Clone)]
struct Context {
    causal: AttentionSpec,
    condition: Option<(Tensor, AttentionSpec)>,
}

impl Block {
    fn new(vb: &VarBuilder, config: &GptConfig) -> BuildResult<Block> {
        let (c, ln) = (config.width, LayerNormConfig::affine(config.ln_eps));
        // Struct fields are evaluated in order: parameters are recorded in forward order.
        Ok(Block {
            ln_1: LayerNorm::new(&vb.pp("ln_1"), c, ln)?,
            attn: MultiHeadAttention::self_attention(&vb.pp("attn"), c, config.heads, false)?,
            cross: match config.condition_tokens {
                Some(_) => Some((
                    LayerNorm::new(&vb.pp("ln_cross"), c, ln)?,
                    MultiHeadAttention::cross_attention(&vb.pp("cross_attn"), c, c, config.heads)?,
                )),
                None => None,
            },
            ln_2: LayerNorm::new(&vb.pp("ln_2"), c, ln)?,
            mlp: Mlp::new(&vb.pp("mlp"), &[c, config.mlp_ratio * c, c], Activation::GeluTanh)?,
        })
    }

    fn forward(&self, x: &Tensor, context: &Context) -> Result<Tensor> {
        let mut x = x.add(&self.attn.forward(&self.ln_1.forward(x)?, None, &context.causal)?)?;
        if let (Some((ln, attn)), Some((cond, spec))) = (&self.cross, &context.condition) {
            x = x.add(&attn.forward(&ln.forward(&x)?, Some(cond), spec)?)?;
        }
        x.add(&self.mlp.forward(&self.ln_2.forward(&x)?)?)
    }
}

pub struct Gpt {
    pub config: GptConfig,
    wte: Embedding,
    wpe: Embedding,
    blocks: Vec<Block>,
    ln_f: LayerNorm,
    head: Linear,
}

impl Gpt {
    /// Embeddings N(0, 0.02), Linears Xavier-uniform with zero biases, LayerNorms 1 and 0.
    pub fn new(vb: &VarBuilder, config: &GptConfig) -> BuildResult<Gpt> {
        let (c, embed) = (config.width, Init::Normal { std: 0.02 });
        Ok(Gpt {
            config: config.clone(),
            wte: Embedding::with_init(&vb.pp("wte"), config.vocab, c, embed)?,
            wpe: Embedding::with_init(&vb.pp("wpe"), config.context, c, embed)?,
            blocks: (0..config.layers)
                .map(|i| Block::new(&vb.pp("blocks").pp(i), config))
                .collect::<BuildResult<_>>()?,
            ln_f: LayerNorm::new(&vb.pp("ln_f"), c, LayerNormConfig::affine(config.ln_eps))?,
            head: Linear::new(&vb.pp("head"), c, config.vocab)?,
        })
    }

    /// Logits `[B*T, V]` of `tokens: [B*T]` (items of `config.context` tokens), with `condition:
    /// [B*M, C]` when the model has cross-attention.
    pub fn forward(&self, tokens: &IndexTensor, condition: Option<&Tensor>) -> Result<Tensor> {
        let (t, c) = (self.config.context, self.config.width);
        let batch = tokens.data.len() / t;
        let positions = self.wpe.forward(&IndexTensor::from_slice(&(0..t).collect::<Vec<_>>()))?;
        let x = self.wte.forward(tokens)?.reshape(&[batch, t, c])?.add(&positions)?;
        let mut x = x.reshape(&[batch * t, c])?;
        let context = Context {
            causal: AttentionSpec::batched(batch, t, t, true),
            condition: match (self.config.condition_tokens, condition) {
                (Some(m), Some(cond)) => Some((cond.detach(), AttentionSpec::batched(batch, t, m, false))),
                _ => None,
            },
        };
        for block in &self.blocks {
            x = if self.config.checkpoint_blocks {
                let (block, context) = (block.clone(), context.clone());
                checkpoint(move |x| block.forward(x, &context), &x)?
            } else {
                block.forward(&x, &context)?
            };
        }
        self.head.forward(&self.ln_f.forward(&x)?)
    }
}

/// A fixed training batch: tokens and next-token targets `[B*T]`, and the condition `[B*M, C]`.
pub struct Batch {
    pub tokens: IndexTensor,
    pub targets: IndexTensor,
    pub condition: Option<Tensor>,
}

impl Batch {
    /// Uniform random tokens (targets: each token's successor in a sequence one longer); N(0, 1)
    /// condition tokens.
    pub fn synthetic(config: &GptConfig, seed: u64) -> Batch {
        let mut rng = Rng::new(seed);
        let (b, t) = (config.batch, config.context);
        let sequences: Vec<Vec<usize>> =
            (0..b).map(|_| (0..=t).map(|_| rng.below(config.vocab as u64) as usize).collect()).collect();
        let tokens: Vec<usize> = sequences.iter().flat_map(|s| s[..t].iter().copied()).collect();
        let targets: Vec<usize> = sequences.iter().flat_map(|s| s[1..].iter().copied()).collect();
        let condition = config.condition_tokens.map(|m| Tensor::randn(&[b * m, config.width], 1.0, &mut rng));
        Batch {
            tokens: IndexTensor::from_slice(&tokens),
            targets: IndexTensor::from_slice(&targets),
            condition,
        }
    }
}

/// Wall time of the phases of one training step.
#[derive(Clone, Copy, Debug, Default)]
pub struct StepTimes {
    /// Forward and loss.
    pub forward: Duration,
    pub backward: Duration,
    /// Gradient zeroing and the AdamW update.
    pub optimizer: Duration,
}

/// The benchmark's model, its parameters and optimiser.
pub struct TrainStep {
    pub model: Gpt,
    pub params: ParamStore,
    pub optimizer: AdamW,
    pub lr: f32,
}

impl TrainStep {
    /// The model initialised from `seed`, AdamW lr 1e-3, weight decay 0.01.
    pub fn new(config: &GptConfig, seed: u64) -> BuildResult<TrainStep> {
        TrainStep::with_builder(&VarBuilder::seeded(seed), config)
    }

    /// The model's weights from `vb` (a seed or a checkpoint), AdamW lr 1e-3, weight decay 0.01.
    pub fn with_builder(vb: &VarBuilder, config: &GptConfig) -> BuildResult<TrainStep> {
        let model = Gpt::new(vb, config)?;
        let optimizer = AdamW::new(AdamWConfig { weight_decay: 0.01, ..AdamWConfig::default() });
        Ok(TrainStep { model, params: vb.params(), optimizer, lr: 1e-3 })
    }

    /// The cross-entropy of `batch` under the current weights (recording the graph).
    pub fn loss(&self, batch: &Batch) -> Result<Tensor> {
        self.model.forward(&batch.tokens, batch.condition.as_ref())?.cross_entropy(&batch.targets)
    }

    /// Forward, loss, backward, then the optimiser; returns the loss and the phase times.
    pub fn run(&mut self, batch: &Batch) -> Result<(f32, StepTimes)> {
        let start = Instant::now();
        let loss = self.loss(batch)?;
        let forward = start.elapsed();
        loss.backward()?;
        let backward = start.elapsed() - forward;
        self.optimizer.step(&self.params, self.lr);
        self.params.zero_grad();
        let optimizer = start.elapsed() - forward - backward;
        Ok((loss.item()?, StepTimes { forward, backward, optimizer }))
    }
}

#[cfg(test)]
mod tests;
