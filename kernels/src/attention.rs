//! Multi-head scaled dot-product attention over variable-length segments, forward and backward.
//!
//! Shapes (row-major, tokens outermost): `q: [Lq, H, D]`, `k: [Lk, H, D]`, `v: [Lk, H, Dv]`,
//! `out: [Lq, H, Dv]`, `lse: [Lq, H]` (natural-log log-sum-exp of the scaled scores, saved by the forward
//! for the backward). Tokens are grouped into segments by offset arrays (`q_offsets`, `kv_offsets`, each of
//! length `segments + 1`, starting at 0): queries of segment `s` attend only to keys of segment `s`, which
//! gives block-diagonal (windowed, batched varlen) attention. With `causal`, query `i` of a segment attends
//! to keys `j <= i + (kv_len - q_len)` of it, so a KV-cache step (one query, all past keys) sees every key.

use crate::par::Par;

/// Geometry of one attention call.
#[derive(Clone, Copy, Debug)]
pub struct AttentionShape<'a> {
    pub heads: usize,
    pub head_dim: usize,
    pub value_dim: usize,
    pub q_offsets: &'a [usize],
    pub kv_offsets: &'a [usize],
    pub causal: bool,
    /// Multiplies `q . k`; usually `1 / sqrt(head_dim)`.
    pub scale: f32,
}

impl AttentionShape<'_> {
    pub fn q_len(&self) -> usize {
        *self.q_offsets.last().unwrap_or(&0)
    }

    pub fn kv_len(&self) -> usize {
        *self.kv_offsets.last().unwrap_or(&0)
    }

    fn check(&self, q: usize, k: usize, v: usize, out: usize, lse: usize) {
        assert_eq!(self.q_offsets.len(), self.kv_offsets.len(), "attention: offset arrays differ in length");
        assert!(!self.q_offsets.is_empty() && self.q_offsets[0] == 0 && self.kv_offsets[0] == 0);
        assert!(
            self.q_offsets.windows(2).all(|w| w[0] <= w[1])
                && self.kv_offsets.windows(2).all(|w| w[0] <= w[1])
        );
        let (lq, lk, h) = (self.q_len(), self.kv_len(), self.heads);
        assert_eq!(q, lq * h * self.head_dim, "attention: q size");
        assert_eq!(k, lk * h * self.head_dim, "attention: k size");
        assert_eq!(v, lk * h * self.value_dim, "attention: v size");
        assert_eq!(out, lq * h * self.value_dim, "attention: out size");
        assert_eq!(lse, lq * h, "attention: lse size");
    }

    /// Key range of query `i` (global index) in segment `s`.
    fn key_range(&self, s: usize, i: usize) -> std::ops::Range<usize> {
        let (q0, q1) = (self.q_offsets[s], self.q_offsets[s + 1]);
        let (k0, k1) = (self.kv_offsets[s], self.kv_offsets[s + 1]);
        if self.causal {
            let visible = (i - q0) + 1 + (k1 - k0).saturating_sub(q1 - q0);
            k0..(k0 + visible).min(k1)
        } else {
            k0..k1
        }
    }
}

/// Forward attention with the active kernels.
pub fn attention_forward(
    shape: &AttentionShape,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    out: &mut [f32],
    lse: &mut [f32],
    par: Par,
) {
    let _ = par;
    attention_forward_reference(shape, q, k, v, out, lse)
}

/// Backward attention: writes `dq`, `dk`, `dv` (overwritten, not accumulated).
#[allow(clippy::too_many_arguments)]
pub fn attention_backward(
    shape: &AttentionShape,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    out: &[f32],
    lse: &[f32],
    dout: &[f32],
    dq: &mut [f32],
    dk: &mut [f32],
    dv: &mut [f32],
    par: Par,
) {
    let _ = par;
    attention_backward_reference(shape, q, k, v, out, lse, dout, dq, dk, dv)
}

/// Plain twin of [`attention_forward`]: materialises each score row, two-pass softmax.
/// A query row with no visible key (an empty segment of keys) gets zero output and `lse = -inf`.
pub fn attention_forward_reference(
    shape: &AttentionShape,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    out: &mut [f32],
    lse: &mut [f32],
) {
    shape.check(q.len(), k.len(), v.len(), out.len(), lse.len());
    let (h, d, dv) = (shape.heads, shape.head_dim, shape.value_dim);
    let segments = shape.q_offsets.len() - 1;
    let mut scores = Vec::new();
    for s in 0..segments {
        for i in shape.q_offsets[s]..shape.q_offsets[s + 1] {
            let keys = shape.key_range(s, i);
            for head in 0..h {
                let qi = &q[(i * h + head) * d..][..d];
                scores.clear();
                scores.extend(keys.clone().map(|j| {
                    let kj = &k[(j * h + head) * d..][..d];
                    shape.scale * qi.iter().zip(kj).map(|(a, b)| a * b).sum::<f32>()
                }));
                let o = &mut out[(i * h + head) * dv..][..dv];
                o.fill(0.0);
                let max = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                if scores.is_empty() {
                    lse[i * h + head] = f32::NEG_INFINITY;
                    continue;
                }
                let sum: f32 = scores.iter().map(|&x| (x - max).exp()).sum();
                for (p, j) in scores.iter().zip(keys.clone()) {
                    let w = (p - max).exp() / sum;
                    let vj = &v[(j * h + head) * dv..][..dv];
                    o.iter_mut().zip(vj).for_each(|(o, &x)| *o += w * x);
                }
                lse[i * h + head] = max + sum.ln();
            }
        }
    }
}

/// Plain twin of [`attention_backward`]. With `P = exp(S - lse)` and `D_i = rowsum(dO_i * O_i)`:
/// `dV = P^T dO`, `dS = P * (dO V^T - D)`, `dQ = scale dS K`, `dK = scale dS^T Q`.
#[allow(clippy::too_many_arguments)]
pub fn attention_backward_reference(
    shape: &AttentionShape,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    out: &[f32],
    lse: &[f32],
    dout: &[f32],
    dq: &mut [f32],
    dk: &mut [f32],
    dv: &mut [f32],
) {
    shape.check(q.len(), k.len(), v.len(), out.len(), lse.len());
    assert_eq!(dout.len(), out.len());
    assert_eq!((dq.len(), dk.len(), dv.len()), (q.len(), k.len(), v.len()));
    let (h, d, vd) = (shape.heads, shape.head_dim, shape.value_dim);
    dq.fill(0.0);
    dk.fill(0.0);
    dv.fill(0.0);
    let segments = shape.q_offsets.len() - 1;
    for s in 0..segments {
        for i in shape.q_offsets[s]..shape.q_offsets[s + 1] {
            for head in 0..h {
                let row = i * h + head;
                let qi = &q[row * d..][..d];
                let doi = &dout[row * vd..][..vd];
                let oi = &out[row * vd..][..vd];
                let delta: f32 = doi.iter().zip(oi).map(|(a, b)| a * b).sum();
                for j in shape.key_range(s, i) {
                    let col = j * h + head;
                    let kj = &k[col * d..][..d];
                    let vj = &v[col * vd..][..vd];
                    let score = shape.scale * qi.iter().zip(kj).map(|(a, b)| a * b).sum::<f32>();
                    let p = (score - lse[row]).exp();
                    let dp: f32 = doi.iter().zip(vj).map(|(a, b)| a * b).sum();
                    let ds = p * (dp - delta);
                    for c in 0..vd {
                        dv[col * vd + c] += p * doi[c];
                    }
                    for c in 0..d {
                        dq[row * d + c] += shape.scale * ds * kj[c];
                        dk[col * d + c] += shape.scale * ds * qi[c];
                    }
                }
            }
        }
    }
}
