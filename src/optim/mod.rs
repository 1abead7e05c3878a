//! Training utilities: the [`Optimizer`] trait with AdamW (decoupled weight decay) and SGD with
//! momentum, parameter groups chosen by name ([`groups`]), cosine learning rate with linear warmup,
//! global gradient-norm clipping, an EMA of weights, and checkpoints ([`checkpoint`]).
//!
//! Everything iterates parameters in the model's visiting order and accumulates in f64 where it
//! reduces, so a step is bit-identical for a given state whatever the thread count. Gradient
//! accumulation is the autodiff's own: call `backward` on each micro-batch loss (scaled by
//! `1 / micro_batches`) before one `step`, since gradients add up until zeroed.

pub mod checkpoint;
pub mod groups;

use std::collections::BTreeMap;

use rigel_kernels::adamw::{adamw_step, AdamWHyper, AdamWTensor};
use rigel_kernels::Par;
use serde::{Deserialize, Serialize};

pub use groups::{GroupOptions, GroupRule, ParamGroups};

use crate::nn::Module;

/// What an optimiser keeps between steps, in the form a checkpoint stores.
#[derive(Clone, Debug, PartialEq)]
pub struct OptimizerState {
    /// Which optimiser wrote it (`"adamw"`, `"sgd"`); also the tensor-name prefix in checkpoints.
    pub kind: String,
    /// Hyper-parameters and per-parameter scalars.
    pub meta: serde_json::Value,
    /// Per-parameter vectors as `(slot, parameter name, values)`, e.g. `("m", "head.weight", ..)`.
    pub slots: Vec<(String, String, Vec<f32>)>,
}

/// Why an [`OptimizerState`] does not load.
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    #[error("optimizer state of `{found}`, this optimizer is `{expected}`")]
    Kind { expected: String, found: String },
    #[error("bad {kind} state: {detail}")]
    Invalid { kind: String, detail: String },
}

/// An optimiser over named parameter groups.
pub trait Optimizer {
    /// One update of every trainable parameter of `groups` that has a gradient, at the current
    /// learning rate times its group's `lr_scale`; frozen groups are neither stepped nor given state.
    fn step(&mut self, groups: &ParamGroups);

    fn lr(&self) -> f32;

    /// The base learning rate of the following steps (a schedule sets it before each).
    fn set_lr(&mut self, lr: f32);

    fn save_state(&self) -> OptimizerState;

    /// Replaces the state by one [`Optimizer::save_state`] wrote; on error nothing changes.
    fn load_state(&mut self, state: OptimizerState) -> Result<(), StateError>;
}

/// Per-parameter state vectors of `slot` from `state`, keyed by parameter name.
fn take_slot(state: &mut OptimizerState, slot: &str) -> BTreeMap<String, Vec<f32>> {
    let (taken, kept) = std::mem::take(&mut state.slots).into_iter().partition(|(s, _, _)| s == slot);
    state.slots = kept;
    taken.into_iter().map(|(_, name, values)| (name, values)).collect()
}

fn check_kind(state: &OptimizerState, expected: &str) -> Result<(), StateError> {
    if state.kind == expected {
        Ok(())
    } else {
        Err(StateError::Kind { expected: expected.to_string(), found: state.kind.clone() })
    }
}

fn parse_meta<T: serde::de::DeserializeOwned>(state: &OptimizerState) -> Result<T, StateError> {
    serde_json::from_value(state.meta.clone())
        .map_err(|e| StateError::Invalid { kind: state.kind.clone(), detail: e.to_string() })
}

/// Per-parameter AdamW state: its own step count (a parameter without gradient is not stepped) and
/// the first and second moments.
#[derive(Clone, Debug, PartialEq)]
pub struct AdamState {
    pub step: u64,
    pub m: Vec<f32>,
    pub v: Vec<f32>,
}

/// AdamW hyper-parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamWConfig {
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    pub weight_decay: f32,
}

impl Default for AdamWConfig {
    /// PyTorch's defaults.
    fn default() -> Self {
        AdamWConfig { beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.01 }
    }
}

/// AdamW as in PyTorch: `p *= 1 - lr wd`, then `p -= lr m_hat / (sqrt(v_hat) + eps)`.
#[derive(Clone, Debug, PartialEq)]
pub struct AdamW {
    pub config: AdamWConfig,
    pub lr: f32,
    pub state: BTreeMap<String, AdamState>,
}

/// AdamW's checkpoint metadata: hyper-parameters, learning rate and per-parameter step counts.
#[derive(Serialize, Deserialize)]
struct AdamMeta {
    config: AdamWConfig,
    lr: f32,
    steps: BTreeMap<String, u64>,
}

impl AdamW {
    /// At PyTorch's default learning rate 1e-3 until [`Optimizer::set_lr`].
    pub fn new(config: AdamWConfig) -> AdamW {
        AdamW { config, lr: 1e-3, state: BTreeMap::new() }
    }

    /// One update of every parameter of `model` that has a gradient, at learning rate `lr`, as one
    /// group with the configured weight decay.
    pub fn step(&mut self, model: &dyn Module, lr: f32) {
        self.lr = lr;
        Optimizer::step(self, &ParamGroups::single(model.named_params()));
    }
}

impl Optimizer for AdamW {
    /// All parameters with a gradient in multi-tensor kernel passes (`rigel_kernels::adamw`, the scalar
    /// formula's bits), one pass per distinct (learning rate, decay) of their groups.
    fn step(&mut self, groups: &ParamGroups) {
        let AdamWConfig { beta1, beta2, eps, .. } = self.config;
        let mut updates = Vec::new();
        for (name, param, options) in groups.trainable_params() {
            let Some(grad) = param.grad() else { continue };
            let n = param.get().numel();
            let st = self.state.entry(name.to_string()).or_insert_with(|| AdamState {
                step: 0,
                m: vec![0.0; n],
                v: vec![0.0; n],
            });
            st.step += 1;
            let hyper = AdamWHyper {
                lr: self.lr * options.lr_scale,
                beta1,
                beta2,
                eps,
                weight_decay: options.weight_decay.unwrap_or(self.config.weight_decay),
            };
            updates.push((name.to_string(), param.get().to_vec(), grad.to_vec(), param.clone(), hyper));
        }
        // The moments of the updated parameters, found in the state map's (name) order.
        let index: BTreeMap<&str, usize> =
            updates.iter().enumerate().map(|(i, u)| (u.0.as_str(), i)).collect();
        let mut moments: Vec<Option<&mut AdamState>> = (0..updates.len()).map(|_| None).collect();
        for (name, st) in self.state.iter_mut() {
            if let Some(&i) = index.get(name.as_str()) {
                moments[i] = Some(st);
            }
        }
        let mut pending: Vec<(AdamWHyper, AdamWTensor)> = updates
            .iter_mut()
            .zip(moments)
            .map(|((_, p, g, _, hyper), st)| {
                let st = st.expect("every updated parameter has a state");
                (*hyper, AdamWTensor { param: p, grad: g, m: &mut st.m, v: &mut st.v, step: st.step })
            })
            .collect();
        while let Some(&(hyper, _)) = pending.first() {
            let (same, rest): (Vec<_>, Vec<_>) = pending.into_iter().partition(|(h, _)| *h == hyper);
            let mut tensors: Vec<AdamWTensor> = same.into_iter().map(|(_, t)| t).collect();
            adamw_step(hyper, &mut tensors, Par::Rayon);
            pending = rest;
        }
        for (_, p, _, param, _) in updates {
            param.set(p).expect("same shape as the parameter");
        }
    }

    fn lr(&self) -> f32 {
        self.lr
    }

    fn set_lr(&mut self, lr: f32) {
        self.lr = lr;
    }

    fn save_state(&self) -> OptimizerState {
        let meta = AdamMeta {
            config: self.config,
            lr: self.lr,
            steps: self.state.iter().map(|(n, s)| (n.clone(), s.step)).collect(),
        };
        let mut slots = Vec::new();
        for (name, st) in &self.state {
            slots.push(("m".to_string(), name.clone(), st.m.clone()));
            slots.push(("v".to_string(), name.clone(), st.v.clone()));
        }
        OptimizerState {
            kind: "adamw".to_string(),
            meta: serde_json::to_value(meta).expect("AdamW metadata serialises"),
            slots,
        }
    }

    fn load_state(&mut self, mut state: OptimizerState) -> Result<(), StateError> {
        check_kind(&state, "adamw")?;
        let meta: AdamMeta = parse_meta(&state)?;
        let (mut m, mut v) = (take_slot(&mut state, "m"), take_slot(&mut state, "v"));
        let invalid = |detail: String| StateError::Invalid { kind: "adamw".to_string(), detail };
        let mut restored = BTreeMap::new();
        for (name, step) in meta.steps {
            let (Some(m), Some(v)) = (m.remove(&name), v.remove(&name)) else {
                return Err(invalid(format!("moments of `{name}` missing")));
            };
            if m.len() != v.len() {
                return Err(invalid(format!("moments of `{name}` differ in length")));
            }
            restored.insert(name, AdamState { step, m, v });
        }
        if let Some((slot, name)) = m.keys().map(|n| ("m", n)).chain(v.keys().map(|n| ("v", n))).next() {
            return Err(invalid(format!("`{slot}` of `{name}` without a step count")));
        }
        if let Some((slot, name, _)) = state.slots.first() {
            return Err(invalid(format!("unknown slot `{slot}` of `{name}`")));
        }
        *self = AdamW { config: meta.config, lr: meta.lr, state: restored };
        Ok(())
    }
}

/// SGD with momentum as in PyTorch (no dampening): `g += wd p`, `b = mu b + g` (`b = g` at first),
/// `p -= lr b`.
#[derive(Clone, Debug, PartialEq)]
pub struct Sgd {
    pub config: SgdConfig,
    pub lr: f32,
    /// Momentum buffers by parameter name.
    pub momentum: BTreeMap<String, Vec<f32>>,
}

/// SGD hyper-parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SgdConfig {
    pub momentum: f32,
    /// L2 penalty added to the gradient (PyTorch's coupled form).
    pub weight_decay: f32,
}

#[derive(Serialize, Deserialize)]
struct SgdMeta {
    config: SgdConfig,
    lr: f32,
}

impl Sgd {
    pub fn new(config: SgdConfig, lr: f32) -> Sgd {
        Sgd { config, lr, momentum: BTreeMap::new() }
    }
}

impl Optimizer for Sgd {
    fn step(&mut self, groups: &ParamGroups) {
        let mu = self.config.momentum;
        for (name, param, options) in groups.trainable_params() {
            let Some(grad) = param.grad() else { continue };
            let lr = self.lr * options.lr_scale;
            let weight_decay = options.weight_decay.unwrap_or(self.config.weight_decay);
            let mut p = param.get().to_vec();
            let g: Vec<f32> = grad.values().iter().zip(&p).map(|(&g, &p)| g + weight_decay * p).collect();
            let buffer = self.momentum.entry(name.to_string()).or_default();
            if buffer.len() == g.len() && mu != 0.0 {
                buffer.iter_mut().zip(&g).for_each(|(b, &g)| *b = mu * *b + g);
            } else {
                *buffer = g;
            }
            p.iter_mut().zip(buffer.iter()).for_each(|(p, &b)| *p -= lr * b);
            param.set(p).expect("same shape as the parameter");
        }
    }

    fn lr(&self) -> f32 {
        self.lr
    }

    fn set_lr(&mut self, lr: f32) {
        self.lr = lr;
    }

    fn save_state(&self) -> OptimizerState {
        let meta = SgdMeta { config: self.config, lr: self.lr };
        OptimizerState {
            kind: "sgd".to_string(),
            meta: serde_json::to_value(meta).expect("SGD metadata serialises"),
            slots: self
                .momentum
                .iter()
                .map(|(n, b)| ("momentum".to_string(), n.clone(), b.clone()))
                .collect(),
        }
    }

    fn load_state(&mut self, mut state: OptimizerState) -> Result<(), StateError> {
        check_kind(&state, "sgd")?;
        let meta: SgdMeta = parse_meta(&state)?;
        let momentum = take_slot(&mut state, "momentum");
        if let Some((slot, name, _)) = state.slots.first() {
            let detail = format!("unknown slot `{slot}` of `{name}`");
            return Err(StateError::Invalid { kind: "sgd".to_string(), detail });
        }
        *self = Sgd { config: meta.config, lr: meta.lr, momentum };
        Ok(())
    }
}

/// Linear warmup from `base_lr / warmup` to `base_lr` over `warmup` steps, then a cosine decay to
/// `min_lr` at `total` steps (held there after).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CosineSchedule {
    pub base_lr: f32,
    pub min_lr: f32,
    pub warmup: u64,
    pub total: u64,
}

impl CosineSchedule {
    /// The learning rate of step `step` (0-based).
    pub fn lr(&self, step: u64) -> f32 {
        if step < self.warmup {
            return self.base_lr * (step + 1) as f32 / self.warmup as f32;
        }
        let span = self.total.saturating_sub(self.warmup).max(1);
        let progress = ((step - self.warmup) as f64 / span as f64).min(1.0);
        let cosine = 0.5 * (1.0 + (std::f64::consts::PI * progress).cos());
        (self.min_lr as f64 + (self.base_lr - self.min_lr) as f64 * cosine) as f32
    }
}

/// The global L2 norm of all gradients of `model` (f64 accumulation in parameter order).
pub fn grad_norm(model: &dyn Module) -> f32 {
    let total: f64 = model
        .named_params()
        .iter()
        .filter_map(|(_, p)| p.grad())
        .map(|g| g.values().iter().map(|&v| v as f64 * v as f64).sum::<f64>())
        .sum();
    total.sqrt() as f32
}

/// Scales all gradients so their global norm is at most `max_norm`; returns the norm before clipping.
pub fn clip_grad_norm(model: &dyn Module, max_norm: f32) -> f32 {
    let norm = grad_norm(model);
    if norm > max_norm {
        let factor = max_norm / (norm + 1e-6);
        model.named_params().iter().for_each(|(_, p)| p.scale_grad(factor));
    }
    norm
}

/// Exponential moving average of a model's weights: `shadow = decay shadow + (1 - decay) weight`.
#[derive(Clone, Debug, PartialEq)]
pub struct Ema {
    pub decay: f32,
    pub shadow: BTreeMap<String, Vec<f32>>,
}

impl Ema {
    /// Starts the average at the model's current weights.
    pub fn new(model: &dyn Module, decay: f32) -> Ema {
        let shadow = model.named_params().into_iter().map(|(n, p)| (n, p.get().to_vec())).collect();
        Ema { decay, shadow }
    }

    pub fn update(&mut self, model: &dyn Module) {
        for (name, param) in model.named_params() {
            let w = param.get().to_vec();
            let s = self.shadow.entry(name).or_insert_with(|| w.clone());
            s.iter_mut().zip(&w).for_each(|(s, &w)| *s = self.decay * *s + (1.0 - self.decay) * w);
        }
    }

    /// Writes the averaged weights into `model` (e.g. an evaluation copy).
    pub fn copy_to(&self, model: &dyn Module) {
        for (name, param) in model.named_params() {
            if let Some(s) = self.shadow.get(&name) {
                param.set(s.clone()).expect("EMA shadow has the parameter's shape");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::{Forward, Init, Linear, VarBuilder};
    use crate::rng::Rng;
    use crate::tensor::Tensor;

    #[test]
    fn adamw_first_step_matches_hand_computation() {
        let vb = VarBuilder::seeded(0);
        let lin = Linear::with_init(&vb, 1, 1, Init::Ones, None).unwrap();
        let x = Tensor::from_vec(vec![2.0], &[1, 1]).unwrap();
        lin.forward(&x).unwrap().sum_all().backward().unwrap(); // grad = 2
        let mut opt = AdamW::new(AdamWConfig { weight_decay: 0.1, ..Default::default() });
        opt.step(&vb.params(), 0.01);
        // m_hat = g, v_hat = g^2: p = 1 * (1 - 0.001) - 0.01 * 2 / (2 + 1e-8)
        let want = 0.999f32 - 0.01 * 2.0 / (2.0 + 1e-8);
        assert!((lin.weight.get().item().unwrap() - want).abs() < 1e-7);
        assert_eq!(opt.state["weight"].step, 1);
    }

    #[test]
    fn cosine_schedule_warms_up_then_decays() {
        let s = CosineSchedule { base_lr: 1.0, min_lr: 0.1, warmup: 4, total: 14 };
        assert_eq!(s.lr(0), 0.25);
        assert_eq!(s.lr(3), 1.0);
        assert_eq!(s.lr(4), 1.0);
        assert!((s.lr(9) - 0.55).abs() < 1e-6);
        assert!((s.lr(14) - 0.1).abs() < 1e-7 && (s.lr(100) - 0.1).abs() < 1e-7);
    }

    #[test]
    fn clipping_bounds_the_global_norm() {
        let vb = VarBuilder::seeded(1);
        let lin = Linear::new(&vb, 3, 4).unwrap();
        let x = Tensor::randn(&[5, 3], 3.0, &mut Rng::new(2));
        lin.forward(&x).unwrap().sum_all().backward().unwrap();
        let before = clip_grad_norm(&vb.params(), 0.5);
        assert!(before > 0.5);
        assert!((grad_norm(&vb.params()) - 0.5).abs() < 1e-4);
    }

    #[test]
    fn accumulated_half_batches_equal_the_full_batch_gradient() {
        let vb = VarBuilder::seeded(3);
        let lin = Linear::new(&vb, 3, 2).unwrap();
        let x = Tensor::randn(&[4, 3], 1.0, &mut Rng::new(4));
        let loss = |x: &Tensor| lin.forward(x).unwrap().powf(2.0).mean_all();
        loss(&x).backward().unwrap();
        let full = lin.weight.grad().unwrap().to_vec();
        vb.params().zero_grad();
        for half in 0..2 {
            loss(&x.narrow(0, half * 2, 2).unwrap()).scale(0.5).backward().unwrap();
        }
        let accumulated = lin.weight.grad().unwrap().to_vec();
        assert!(full.iter().zip(&accumulated).all(|(a, b)| (a - b).abs() < 1e-6));
    }

    #[test]
    fn ema_tracks_weights() {
        let vb = VarBuilder::seeded(0);
        let lin = Linear::with_init(&vb, 1, 1, Init::Zeros, None).unwrap();
        let params = vb.params();
        let mut ema = Ema::new(&params, 0.5);
        lin.weight.set(vec![4.0]).unwrap();
        ema.update(&params);
        ema.update(&params);
        assert_eq!(ema.shadow["weight"], vec![3.0]);
        ema.copy_to(&params);
        assert_eq!(lin.weight.get().item().unwrap(), 3.0);
    }
}
