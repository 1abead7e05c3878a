//! Training utilities: AdamW with decoupled weight decay, cosine learning rate with linear warmup,
//! global gradient-norm clipping, an EMA of weights, and checkpoints ([`checkpoint`]).
//!
//! Everything iterates parameters in the model's visiting order and accumulates in f64 where it
//! reduces, so a step is bit-identical for a given state whatever the thread count. Gradient
//! accumulation is the autodiff's own: call `backward` on each micro-batch loss (scaled by
//! `1 / micro_batches`) before one `step`, since gradients add up until zeroed.

pub mod checkpoint;

use std::collections::BTreeMap;

use rigel_kernels::adamw::{adamw_step, AdamWHyper, AdamWTensor};
use rigel_kernels::Par;
use serde::{Deserialize, Serialize};

use crate::nn::{Module, Param};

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
    pub state: BTreeMap<String, AdamState>,
}

impl AdamW {
    pub fn new(config: AdamWConfig) -> AdamW {
        AdamW { config, state: BTreeMap::new() }
    }

    /// One update of every parameter of `model` that has a gradient, at learning rate `lr`: all of them
    /// in one multi-tensor kernel pass (`rigel_kernels::adamw`, the scalar formula's bits).
    pub fn step(&mut self, model: &dyn Module, lr: f32) {
        let AdamWConfig { beta1, beta2, eps, weight_decay } = self.config;
        let mut updates = Vec::new();
        for (name, param) in model.named_params() {
            let Some(grad) = param.grad() else { continue };
            let n = param.get().numel();
            let st = self.state.entry(name.clone()).or_insert_with(|| AdamState {
                step: 0,
                m: vec![0.0; n],
                v: vec![0.0; n],
            });
            st.step += 1;
            updates.push((name, param.get().to_vec(), grad.to_vec(), param));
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
        let mut tensors: Vec<AdamWTensor> = updates
            .iter_mut()
            .zip(moments)
            .map(|((_, p, g, _), st)| {
                let st = st.expect("every updated parameter has a state");
                AdamWTensor { param: p, grad: g, m: &mut st.m, v: &mut st.v, step: st.step }
            })
            .collect();
        adamw_step(AdamWHyper { lr, beta1, beta2, eps, weight_decay }, &mut tensors, Par::Rayon);
        drop(tensors);
        for (_, p, _, param) in updates {
            param.set(p).expect("same shape as the parameter");
        }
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
        model.visit_params("", &mut |_, p: &Param| p.scale_grad(factor));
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
    use crate::nn::Linear;
    use crate::rng::Rng;
    use crate::tensor::Tensor;

    #[test]
    fn adamw_first_step_matches_hand_computation() {
        let lin = Linear::with_init(1, 1, false, crate::nn::Init::Ones, &mut Rng::new(0));
        let x = Tensor::from_vec(vec![2.0], &[1, 1]).unwrap();
        lin.forward(&x).unwrap().sum_all().backward().unwrap(); // grad = 2
        let mut opt = AdamW::new(AdamWConfig { weight_decay: 0.1, ..Default::default() });
        opt.step(&lin, 0.01);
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
        let lin = Linear::new(3, 4, &mut Rng::new(1));
        let x = Tensor::randn(&[5, 3], 3.0, &mut Rng::new(2));
        lin.forward(&x).unwrap().sum_all().backward().unwrap();
        let before = clip_grad_norm(&lin, 0.5);
        assert!(before > 0.5);
        assert!((grad_norm(&lin) - 0.5).abs() < 1e-4);
    }

    #[test]
    fn accumulated_half_batches_equal_the_full_batch_gradient() {
        let lin = Linear::new(3, 2, &mut Rng::new(3));
        let x = Tensor::randn(&[4, 3], 1.0, &mut Rng::new(4));
        let loss = |x: &Tensor| lin.forward(x).unwrap().powf(2.0).mean_all();
        loss(&x).backward().unwrap();
        let full = lin.weight.grad().unwrap().to_vec();
        lin.zero_grad();
        for half in 0..2 {
            loss(&x.narrow(0, half * 2, 2).unwrap()).scale(0.5).backward().unwrap();
        }
        let accumulated = lin.weight.grad().unwrap().to_vec();
        assert!(full.iter().zip(&accumulated).all(|(a, b)| (a - b).abs() < 1e-6));
    }

    #[test]
    fn ema_tracks_weights() {
        let lin = Linear::with_init(1, 1, false, crate::nn::Init::Zeros, &mut Rng::new(0));
        let mut ema = Ema::new(&lin, 0.5);
        lin.weight.set(vec![4.0]).unwrap();
        ema.update(&lin);
        ema.update(&lin);
        assert_eq!(ema.shadow["weight"], vec![3.0]);
        ema.copy_to(&lin);
        assert_eq!(lin.weight.get().item().unwrap(), 3.0);
    }
}
