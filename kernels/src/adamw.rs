//! AdamW over many parameter tensors in one parallel pass (PyTorch's update, decoupled weight decay):
//! per element, `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`, `p *= 1 - lr wd`, then
//! `p -= lr (m / c1) / (sqrt(v / c2) + eps)` with the bias corrections `c = 1 - b^t` of the tensor's
//! own step count `t`.
//!
//! Every tensor is cut into [`crate::elementwise::CHUNK`]-element pieces and all pieces of all tensors
//! run as one set of tasks. Each lane performs the scalar loop's operations in its order, each rounded
//! once (multiplies, adds, divides and a square root, no fused multiply-add), so every instruction set
//! and thread count gives the bits of the plain twin.

use rayon::prelude::*;

use crate::elementwise::CHUNK;
use crate::isa::{self, Isa};
use crate::simd::{dispatch, Simd, SimdOp};
use crate::Par;

/// The hyper-parameters of a step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamWHyper {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    pub weight_decay: f32,
}

/// One parameter tensor's values, gradient and moments (all the same length), and its step count
/// after this step (1 on its first).
pub struct AdamWTensor<'a> {
    pub param: &'a mut [f32],
    pub grad: &'a [f32],
    pub m: &'a mut [f32],
    pub v: &'a mut [f32],
    pub step: u64,
}

/// The per-step scalars, computed once in f32 as the scalar loop does.
#[derive(Clone, Copy)]
struct Scalars {
    lr: f32,
    beta1: f32,
    beta2: f32,
    one_minus_beta1: f32,
    one_minus_beta2: f32,
    bias1: f32,
    bias2: f32,
    decay: f32,
    eps: f32,
}

impl Scalars {
    fn new(h: AdamWHyper, step: u64) -> Scalars {
        Scalars {
            lr: h.lr,
            beta1: h.beta1,
            beta2: h.beta2,
            one_minus_beta1: 1.0 - h.beta1,
            one_minus_beta2: 1.0 - h.beta2,
            bias1: 1.0 - h.beta1.powi(step as i32),
            bias2: 1.0 - h.beta2.powi(step as i32),
            decay: 1.0 - h.lr * h.weight_decay,
            eps: h.eps,
        }
    }
}

/// Updates every tensor of `tensors` in place.
pub fn adamw_step(h: AdamWHyper, tensors: &mut [AdamWTensor], par: Par) {
    adamw_step_with(isa::active(), h, tensors, par)
}

/// [`adamw_step`] on an explicit instruction set.
pub fn adamw_step_with(isa: Isa, h: AdamWHyper, tensors: &mut [AdamWTensor], par: Par) {
    let mut pieces = Vec::new();
    for t in tensors.iter_mut() {
        let n = t.param.len();
        assert!(t.grad.len() == n && t.m.len() == n && t.v.len() == n, "adamw: tensor lengths differ");
        let s = Scalars::new(h, t.step);
        let chunks = t.param.chunks_mut(CHUNK).zip(t.grad.chunks(CHUNK)).zip(t.m.chunks_mut(CHUNK));
        for (((param, grad), m), v) in chunks.zip(t.v.chunks_mut(CHUNK)) {
            pieces.push(Piece { s, param, grad, m, v });
        }
    }
    match par {
        Par::Seq => pieces.into_iter().for_each(|piece| dispatch(isa, piece)),
        Par::Rayon => pieces.into_par_iter().for_each(|piece| dispatch(isa, piece)),
    }
}

struct Piece<'a> {
    s: Scalars,
    param: &'a mut [f32],
    grad: &'a [f32],
    m: &'a mut [f32],
    v: &'a mut [f32],
}

impl SimdOp for Piece<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let s = self.s;
        let (p, g, m, v) =
            (self.param.as_mut_ptr(), self.grad.as_ptr(), self.m.as_mut_ptr(), self.v.as_mut_ptr());
        let n = self.param.len();
        let c = |x: f32| S::splat(x);
        for i in (0..n).step_by(S::LANES) {
            let lanes = S::LANES.min(n - i);
            // Tails padded with 1 so no lane divides by zero.
            let gi = S::load_n(g.add(i), lanes, 1.0);
            let mi =
                S::add(S::mul(c(s.beta1), S::load_n(m.add(i), lanes, 1.0)), S::mul(c(s.one_minus_beta1), gi));
            let vi = S::add(
                S::mul(c(s.beta2), S::load_n(v.add(i), lanes, 1.0)),
                S::mul(S::mul(c(s.one_minus_beta2), gi), gi),
            );
            let (m_hat, v_hat) = (S::div(mi, c(s.bias1)), S::div(vi, c(s.bias2)));
            let decayed = S::mul(S::load_n(p.add(i), lanes, 1.0), c(s.decay));
            let step = S::div(S::mul(c(s.lr), m_hat), S::add(S::sqrt(v_hat), c(s.eps)));
            S::store_n(m.add(i), lanes, mi);
            S::store_n(v.add(i), lanes, vi);
            S::store_n(p.add(i), lanes, S::sub(decayed, step));
        }
    }
}

/// Plain twin of [`adamw_step`]: the scalar loop.
pub fn adamw_step_reference(h: AdamWHyper, tensors: &mut [AdamWTensor]) {
    for t in tensors.iter_mut() {
        let s = Scalars::new(h, t.step);
        for i in 0..t.param.len() {
            t.m[i] = s.beta1 * t.m[i] + s.one_minus_beta1 * t.grad[i];
            t.v[i] = s.beta2 * t.v[i] + s.one_minus_beta2 * t.grad[i] * t.grad[i];
            let m_hat = t.m[i] / s.bias1;
            let v_hat = t.v[i] / s.bias2;
            t.param[i] *= s.decay;
            t.param[i] -= s.lr * m_hat / (v_hat.sqrt() + s.eps);
        }
    }
}
