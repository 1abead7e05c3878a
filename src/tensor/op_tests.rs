//! Every op through the one harness ([`super::harness::OpCase`]) over proptest-generated shapes,
//! broadcasts and strided layouts. Each test names the ops it covers.

use proptest::prelude::*;

use super::harness::{
    broadcast, for_each_index, make_tensor, ref_binary, ref_reduce, InputSpec, Layout, OpCase, RefArray,
};
use super::{AttentionSpec, IndexTensor, Tensor, UnaryOp};
use crate::rng::Rng;

const CASES: u32 = 12;

fn shape(rank_lo: usize, rank_hi: usize) -> impl Strategy<Value = Vec<usize>> {
    prop::collection::vec(1usize..5, rank_lo..=rank_hi)
}

/// A shape that broadcasts against `shape`: some axes set to 1, some leading axes dropped.
fn broadcast_partner(shape: &[usize], ones: &[bool], drop: usize) -> Vec<usize> {
    let drop = drop.min(shape.len());
    shape[drop..].iter().zip(ones).map(|(&d, &one)| if one { 1 } else { d }).collect()
}

fn reference_unary(op: UnaryOp, x: f64) -> f64 {
    let sigmoid = |x: f64| 1.0 / (1.0 + (-x).exp());
    match op {
        UnaryOp::Neg => -x,
        UnaryOp::Exp => x.exp(),
        UnaryOp::Log => x.ln(),
        UnaryOp::Sqrt => x.sqrt(),
        UnaryOp::Rsqrt => 1.0 / x.sqrt(),
        UnaryOp::Abs => x.abs(),
        UnaryOp::Sigmoid => sigmoid(x),
        UnaryOp::Tanh => x.tanh(),
        UnaryOp::Relu => x.max(0.0),
        UnaryOp::GeluErf => 0.5 * x * (1.0 + rigel_kernels::vecmath::erf_f64(x / std::f64::consts::SQRT_2)),
        UnaryOp::GeluTanh => {
            0.5 * x * (1.0 + ((2.0 / std::f64::consts::PI).sqrt() * (x + 0.044715 * x * x * x)).tanh())
        }
        UnaryOp::Silu => x * sigmoid(x),
        UnaryOp::Powf(p) => x.powf(p as f64),
        UnaryOp::Clamp(lo, hi) => x.clamp(lo as f64, hi as f64),
        UnaryOp::Affine { mul, add } => mul as f64 * x + add as f64,
    }
}

fn reference_matmul(a: &RefArray, b: &RefArray) -> RefArray {
    let (ra, rb) = (a.rank(), b.rank());
    let (m, k, n) = (a.shape[ra - 2], a.shape[ra - 1], b.shape[rb - 1]);
    let batch = broadcast(&[&a.shape[..ra - 2], &b.shape[..rb - 2]]);
    let out_shape = [batch.as_slice(), &[m, n]].concat();
    let a_full = RefArray::from_fn(&[batch.as_slice(), &[m, k]].concat(), |i| a.at_broadcast(i));
    let b_full = RefArray::from_fn(&[batch.as_slice(), &[k, n]].concat(), |i| b.at_broadcast(i));
    RefArray::from_fn(&out_shape, |i| {
        let r = i.len();
        (0..k)
            .map(|p| {
                let (mut ia, mut ib) = (i.to_vec(), i.to_vec());
                ia[r - 1] = p;
                ib[r - 2] = p;
                a_full.at(&ia) * b_full.at(&ib)
            })
            .sum()
    })
}

/// Softmax (or log-softmax) of `x` along `axis`.
fn reference_softmax(x: &RefArray, axis: usize, log: bool) -> RefArray {
    let max = ref_reduce(x, &[axis], |v| v.iter().copied().fold(f64::NEG_INFINITY, f64::max));
    let total = ref_reduce(&ref_binary(x, &max, |a, m| (a - m).exp()), &[axis], |v| v.iter().sum());
    RefArray::from_fn(&x.shape, |i| {
        let (a, m, s) = (x.at(i), max.at_broadcast(i), total.at_broadcast(i));
        if log {
            a - m - s.ln()
        } else {
            (a - m).exp() / s
        }
    })
}

/// Normalise over the last axis by `stats(row) -> (centre, scale)`.
fn reference_row_norm(x: &RefArray, stats: impl Fn(&[f64]) -> (f64, f64)) -> RefArray {
    let last = x.rank() - 1;
    let centre = ref_reduce(x, &[last], |row| stats(row).0);
    let scale = ref_reduce(x, &[last], |row| stats(row).1);
    RefArray::from_fn(&x.shape, |i| (x.at(i) - centre.at_broadcast(i)) * scale.at_broadcast(i))
}

fn mean_var(v: &[f64]) -> (f64, f64) {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (m, v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64)
}

fn reference_attention(q: &RefArray, k: &RefArray, v: &RefArray, spec: &AttentionSpec) -> RefArray {
    let (h, d, dv) = (q.shape[1], q.shape[2], v.shape[2]);
    let scale = 1.0 / (d as f64).sqrt();
    let mut out = RefArray::from_fn(&[q.shape[0], h, dv], |_| 0.0);
    for s in 0..spec.q_offsets.len() - 1 {
        let (q0, q1, k0, k1) =
            (spec.q_offsets[s], spec.q_offsets[s + 1], spec.kv_offsets[s], spec.kv_offsets[s + 1]);
        for i in q0..q1 {
            let visible = if spec.causal {
                ((i - q0) + 1 + (k1 - k0).saturating_sub(q1 - q0)).min(k1 - k0)
            } else {
                k1 - k0
            };
            for head in 0..h {
                let scores: Vec<f64> = (k0..k0 + visible)
                    .map(|j| scale * (0..d).map(|c| q.at(&[i, head, c]) * k.at(&[j, head, c])).sum::<f64>())
                    .collect();
                let max = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let total: f64 = scores.iter().map(|s| (s - max).exp()).sum();
                for c in 0..dv {
                    let value: f64 = scores
                        .iter()
                        .enumerate()
                        .map(|(j, s)| (s - max).exp() / total * v.at(&[k0 + j, head, c]))
                        .sum();
                    out.data[(i * h + head) * dv + c] = value;
                }
            }
        }
    }
    out
}

fn random_indices(seed: u64, count: usize, below: usize) -> Vec<usize> {
    let mut rng = Rng::new(seed);
    (0..count).map(|_| rng.below(below as u64) as usize).collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(CASES))]

    /// neg exp log sqrt rsqrt abs sigmoid tanh relu gelu(erf) gelu(tanh) silu powf clamp affine
    #[test]
    fn unary_ops(dims in shape(0, 3), strided in any::<bool>(), seed in any::<u64>()) {
        let ops = [
            (UnaryOp::Neg, -2.0, 2.0), (UnaryOp::Exp, -2.0, 2.0), (UnaryOp::Log, 0.3, 3.0),
            (UnaryOp::Sqrt, 0.3, 3.0), (UnaryOp::Rsqrt, 0.3, 3.0), (UnaryOp::Abs, -2.0, 2.0),
            (UnaryOp::Sigmoid, -3.0, 3.0), (UnaryOp::Tanh, -2.0, 2.0), (UnaryOp::Relu, -2.0, 2.0),
            (UnaryOp::GeluErf, -3.0, 3.0), (UnaryOp::GeluTanh, -3.0, 3.0), (UnaryOp::Silu, -3.0, 3.0),
            (UnaryOp::Powf(1.7), 0.3, 2.0), (UnaryOp::Powf(-0.5), 0.3, 2.0), (UnaryOp::Clamp(-0.5, 0.7), -2.0, 2.0),
            (UnaryOp::Affine { mul: -1.5, add: 0.25 }, -2.0, 2.0),
        ];
        for (op, lo, hi) in ops {
            OpCase::new(
                format!("{op:?}"),
                vec![InputSpec::new(&dims).range(lo, hi).strided(strided)],
                move |x| Ok(x[0].unary(op)),
                move |x| x[0].map(|v| reference_unary(op, v)),
            )
            .check(seed);
        }
    }

    /// add_bias_unary: bias and activation fused, for the activations a layer uses
    #[test]
    fn bias_activation(rows in shape(0, 2), cols in 1usize..6, strided in any::<bool>(), seed in any::<u64>()) {
        let dims = [rows.as_slice(), &[cols]].concat();
        let ops = [
            (UnaryOp::GeluTanh, -3.0, 3.0), (UnaryOp::GeluErf, -3.0, 3.0), (UnaryOp::Silu, -3.0, 3.0),
            (UnaryOp::Tanh, -2.0, 2.0), (UnaryOp::Sigmoid, -3.0, 3.0), (UnaryOp::Relu, -2.0, 2.0),
            (UnaryOp::Exp, -2.0, 2.0),
        ];
        for (op, lo, hi) in ops {
            OpCase::new(
                format!("bias+{op:?}"),
                vec![InputSpec::new(&dims).range(lo, hi).strided(strided), InputSpec::new(&[cols]).range(-0.5, 0.5)],
                move |x| x[0].add_bias_unary(&x[1], op),
                move |x| ref_binary(&x[0], &x[1], |a, b| reference_unary(op, a + b)),
            )
            .check(seed);
        }
    }

    /// add sub mul div with numpy broadcasting either way round
    #[test]
    fn binary_broadcast(dims in shape(1, 3), ones in prop::collection::vec(any::<bool>(), 3), drop in 0usize..3,
                        swap in any::<bool>(), strided in any::<bool>(), seed in any::<u64>()) {
        let partner = broadcast_partner(&dims, &ones, drop);
        let (sa, sb) = if swap { (partner, dims.clone()) } else { (dims.clone(), partner) };
        type Bin = (&'static str, fn(&Tensor, &Tensor) -> super::Result<Tensor>, fn(f64, f64) -> f64);
        let ops: [Bin; 4] = [
            ("add", |a, b| a.add(b), |a, b| a + b),
            ("sub", |a, b| a.sub(b), |a, b| a - b),
            ("mul", |a, b| a.mul(b), |a, b| a * b),
            ("div", |a, b| a.div(b), |a, b| a / b),
        ];
        for (name, f, r) in ops {
            OpCase::new(
                name,
                vec![InputSpec::new(&sa).strided(strided), InputSpec::new(&sb).range(0.5, 2.0)],
                move |x| f(&x[0], &x[1]),
                move |x| ref_binary(&x[0], &x[1], r),
            )
            .check(seed);
        }
    }

    /// where (condition broadcast, no gradient), expand
    #[test]
    fn where_and_expand(dims in shape(1, 3), ones in prop::collection::vec(any::<bool>(), 3), seed in any::<u64>()) {
        let partner = broadcast_partner(&dims, &ones, 0);
        let cond_values: Vec<f32> = random_indices(seed, partner.iter().product(), 2).iter().map(|&c| c as f32).collect();
        let cond = Tensor::from_vec(cond_values.clone(), &partner).unwrap();
        let cond_ref = RefArray { shape: partner.clone(), data: cond_values.iter().map(|&c| c as f64).collect() };
        OpCase::new(
            "where",
            vec![InputSpec::new(&dims), InputSpec::new(&partner)],
            |x| Tensor::where_cond(&cond, &x[0], &x[1]),
            |x| RefArray::from_fn(&x[0].shape, |i| if cond_ref.at_broadcast(i) != 0.0 { x[0].at(i) } else { x[1].at_broadcast(i) }),
        )
        .check(seed);
        let target = [&[2usize][..], &dims].concat();
        OpCase::new(
            "expand",
            vec![InputSpec::new(&partner).strided(true)],
            |x| x[0].expand(&target),
            |x| RefArray::from_fn(&target, |i| x[0].at_broadcast(i)),
        )
        .check(seed);
    }

    /// sum mean var over axis sets, max min over an axis (keepdim or not), argmax
    #[test]
    fn reductions(dims in shape(1, 3), pick in prop::collection::vec(any::<bool>(), 3), keepdim in any::<bool>(),
                  strided in any::<bool>(), seed in any::<u64>()) {
        let mut axes: Vec<usize> = (0..dims.len()).filter(|&a| pick[a]).collect();
        if axes.is_empty() { axes.push(dims.len() - 1); }
        let iaxes: Vec<isize> = axes.iter().map(|&a| a as isize).collect();
        let squeeze = |r: RefArray, axes: &[usize]| if keepdim { r } else {
            let shape: Vec<usize> = r.shape.iter().enumerate().filter(|(i, _)| !axes.contains(i)).map(|(_, &d)| d).collect();
            RefArray { shape, data: r.data }
        };
        let spec = vec![InputSpec::new(&dims).strided(strided)];
        OpCase::new("sum", spec.clone(), |x| x[0].sum_axes(&iaxes, keepdim),
            |x| squeeze(ref_reduce(&x[0], &axes, |v| v.iter().sum()), &axes)).check(seed);
        OpCase::new("mean", spec.clone(), |x| x[0].mean_axes(&iaxes, keepdim),
            |x| squeeze(ref_reduce(&x[0], &axes, |v| v.iter().sum::<f64>() / v.len() as f64), &axes)).check(seed);
        let a = axes[0];
        OpCase::new("var", spec.clone(), |x| x[0].var(a as isize, keepdim),
            |x| squeeze(ref_reduce(&x[0], &[a], |v| mean_var(v).1), &[a])).check(seed);
        OpCase::new("max", spec.clone(), |x| x[0].max(a as isize, keepdim),
            |x| squeeze(ref_reduce(&x[0], &[a], |v| v.iter().copied().fold(f64::NEG_INFINITY, f64::max)), &[a])).check(seed);
        OpCase::new("min", spec, |x| x[0].min(a as isize, keepdim),
            |x| squeeze(ref_reduce(&x[0], &[a], |v| v.iter().copied().fold(f64::INFINITY, f64::min)), &[a])).check(seed);
    }

    /// matmul and batched matmul with broadcast batch axes and transposed (strided) operands
    #[test]
    fn matmul(batch in shape(0, 2), ones in prop::collection::vec(any::<bool>(), 2), m in 1usize..6, k in 1usize..6,
              n in 1usize..6, strided_a in any::<bool>(), strided_b in any::<bool>(), seed in any::<u64>()) {
        let batch_b = broadcast_partner(&batch, &ones, 0);
        let sa = [batch.as_slice(), &[m, k]].concat();
        let sb = [batch_b.as_slice(), &[k, n]].concat();
        OpCase::new(
            "matmul",
            vec![InputSpec::new(&sa).strided(strided_a), InputSpec::new(&sb).strided(strided_b)],
            |x| x[0].matmul(&x[1]),
            |x| reference_matmul(&x[0], &x[1]),
        )
        .check(seed);
    }

    /// softmax and log-softmax over any axis
    #[test]
    fn softmaxes(dims in shape(1, 3), axis_pick in 0usize..3, strided in any::<bool>(), seed in any::<u64>()) {
        let axis = axis_pick % dims.len();
        for log in [false, true] {
            OpCase::new(
                if log { "log_softmax" } else { "softmax" },
                vec![InputSpec::new(&dims).range(-3.0, 3.0).strided(strided)],
                move |x| if log { x[0].log_softmax(axis as isize) } else { x[0].softmax(axis as isize) },
                move |x| reference_softmax(&x[0], axis, log),
            )
            .check(seed);
        }
    }

    /// layer norm (no affine, gamma, gamma + beta), RMS norm, group norm
    #[test]
    fn norms(rows in shape(1, 2), cols in 2usize..7, groups in 1usize..3, per_group in 1usize..3, len in 1usize..4,
             strided in any::<bool>(), seed in any::<u64>()) {
        let dims = [rows.as_slice(), &[cols]].concat();
        let x = InputSpec::new(&dims).strided(strided);
        let p = InputSpec::new(&[cols]);
        let ln = |x: &RefArray| reference_row_norm(x, |r| { let (m, v) = mean_var(r); (m, 1.0 / (v + 1e-5).sqrt()) });
        OpCase::new("layer_norm", vec![x.clone()], |x| x[0].layer_norm(None, None, 1e-5), move |x| ln(&x[0])).check(seed);
        OpCase::new("layer_norm_gamma", vec![x.clone(), p.clone()], |x| x[0].layer_norm(Some(&x[1]), None, 1e-5),
            move |x| ref_binary(&ln(&x[0]), &x[1], |a, g| a * g)).check(seed);
        OpCase::new("layer_norm_affine", vec![x.clone(), p.clone(), p.clone()],
            |x| x[0].layer_norm(Some(&x[1]), Some(&x[2]), 1e-5),
            move |x| ref_binary(&ref_binary(&ln(&x[0]), &x[1], |a, g| a * g), &x[2], |a, b| a + b)).check(seed);
        OpCase::new("rms_norm", vec![x, p], |x| x[0].rms_norm(Some(&x[1]), 1e-6),
            |x| {
                let normed = reference_row_norm(&x[0], |r| (0.0, 1.0 / (r.iter().map(|v| v * v).sum::<f64>() / r.len() as f64 + 1e-6).sqrt()));
                ref_binary(&normed, &x[1], |a, g| a * g)
            }).check(seed);
        let c = groups * per_group;
        let gshape = [2, c, len];
        OpCase::new(
            "group_norm",
            vec![InputSpec::new(&gshape).strided(strided), InputSpec::new(&[c]), InputSpec::new(&[c])],
            |x| x[0].group_norm(groups, Some(&x[1]), Some(&x[2]), 1e-5),
            |x| RefArray::from_fn(&gshape, |i| {
                let g = i[1] / per_group;
                let members: Vec<f64> = (g * per_group..(g + 1) * per_group)
                    .flat_map(|ch| (0..len).map(move |l| (ch, l)))
                    .map(|(ch, l)| x[0].at(&[i[0], ch, l]))
                    .collect();
                let (m, v) = mean_var(&members);
                (x[0].at(i) - m) / (v + 1e-5).sqrt() * x[1].at(&[i[1]]) + x[2].at(&[i[1]])
            }),
        )
        .check(seed);
    }

    /// fused attention: segments (block diagonal), causal and not, heads, value dim != head dim
    #[test]
    fn attention(q_lens in prop::collection::vec(0usize..4, 1..4), kv_extra in prop::collection::vec(0usize..3, 3),
                 heads in 1usize..3, d in 1usize..5, dv in 1usize..4, causal in any::<bool>(), seed in any::<u64>()) {
        let kv_lens: Vec<usize> = q_lens.iter().zip(&kv_extra).map(|(&q, &e)| (q + e).max(1)).collect();
        let offsets = |lens: &[usize]| std::iter::once(0).chain(lens.iter().scan(0, |s, &l| { *s += l; Some(*s) })).collect::<Vec<_>>();
        let spec = AttentionSpec { q_offsets: offsets(&q_lens), kv_offsets: offsets(&kv_lens), causal, scale: None };
        let (lq, lk) = (*spec.q_offsets.last().unwrap(), *spec.kv_offsets.last().unwrap());
        OpCase::new(
            "attention",
            vec![InputSpec::new(&[lq, heads, d]), InputSpec::new(&[lk, heads, d]), InputSpec::new(&[lk, heads, dv])],
            |x| Tensor::attention(&x[0], &x[1], &x[2], &spec),
            |x| reference_attention(&x[0], &x[1], &x[2], &spec),
        )
        .check(seed);
    }

    /// reshape, permute/transpose, narrow, split, contiguous, concat, stack
    #[test]
    fn views_and_joins(dims in shape(2, 3), strided in any::<bool>(), seed in any::<u64>()) {
        let rank = dims.len();
        let spec = vec![InputSpec::new(&dims).strided(strided)];
        let total: usize = dims.iter().product();
        OpCase::new("reshape", spec.clone(), |x| x[0].reshape(&[total]),
            |x| RefArray { shape: vec![total], data: x[0].data.clone() }).check(seed);
        let perm: Vec<usize> = (0..rank).rev().collect();
        let permuted: Vec<usize> = perm.iter().map(|&p| dims[p]).collect();
        OpCase::new("permute+contiguous", spec.clone(), |x| Ok(x[0].permute(&perm)?.contiguous()),
            |x| RefArray::from_fn(&permuted, |i| { let j: Vec<usize> = i.iter().rev().copied().collect(); x[0].at(&j) })).check(seed);
        let len0 = dims[0];
        OpCase::new("split", spec.clone(),
            |x| { let parts = x[0].split(0, &[len0 / 2, len0 - len0 / 2])?; Tensor::concat(&[parts[1].clone(), parts[0].clone()], 0) },
            |x| RefArray::from_fn(&dims, |i| { let mut j = i.to_vec(); j[0] = (i[0] + len0 / 2) % len0; x[0].at(&j) })).check(seed);
        let mut joined = dims.clone();
        joined[rank - 1] += 2;
        let other = [&dims[..rank - 1], &[2]].concat();
        OpCase::new("concat", vec![spec[0].clone(), InputSpec::new(&other)], |x| Tensor::concat(&x[..2], -1),
            |x| RefArray::from_fn(&joined, |i| { let last = i[rank - 1]; let c = dims[rank - 1];
                if last < c { x[0].at(i) } else { let mut j = i.to_vec(); j[rank - 1] = last - c; x[1].at(&j) } })).check(seed);
        let stacked = [&dims[..1], &[2], &dims[1..]].concat();
        OpCase::new("stack", vec![spec[0].clone(), InputSpec::new(&dims)], |x| Tensor::stack(&x[..2], 1),
            |x| RefArray::from_fn(&stacked, |i| { let mut j = i.to_vec(); let which = j.remove(1); x[which].at(&j) })).check(seed);
    }

    /// index_select, embedding, gather, scatter_add, one_hot
    #[test]
    fn indexing(dims in shape(2, 3), count in 1usize..6, strided in any::<bool>(), seed in any::<u64>()) {
        let rank = dims.len();
        let axis = rank - 1;
        let picks = random_indices(seed, count, dims[axis]);
        let ids = IndexTensor::from_slice(&picks);
        let mut selected = dims.clone();
        selected[axis] = count;
        OpCase::new("index_select", vec![InputSpec::new(&dims).strided(strided)], |x| x[0].index_select(-1, &ids),
            |x| RefArray::from_fn(&selected, |i| { let mut j = i.to_vec(); j[axis] = picks[i[axis]]; x[0].at(&j) })).check(seed);
        let table = [dims[0], dims[1]];
        let tokens = IndexTensor::new(random_indices(seed ^ 5, count * 2, dims[0]), &[2, count]).unwrap();
        OpCase::new("embedding", vec![InputSpec::new(&table)], |x| x[0].embedding(&tokens),
            |x| RefArray::from_fn(&[2, count, dims[1]], |i| x[0].at(&[tokens.data[i[0] * count + i[1]], i[2]]))).check(seed);
        // gather/scatter along axis 0 with an index no larger than the tensor elsewhere
        let mut ishape = dims.clone();
        ishape[0] = count;
        let n: usize = ishape.iter().product();
        let index = IndexTensor::new(random_indices(seed ^ 9, n, dims[0]), &ishape).unwrap();
        let flat = |i: &[usize]| i.iter().zip(&ishape).fold(0, |f, (&a, &d)| f * d + a);
        OpCase::new("gather", vec![InputSpec::new(&dims).strided(strided)], |x| x[0].gather(0, &index),
            |x| RefArray::from_fn(&ishape, |i| { let mut j = i.to_vec(); j[0] = index.data[flat(i)]; x[0].at(&j) })).check(seed);
        OpCase::new("scatter_add", vec![InputSpec::new(&dims).strided(strided), InputSpec::new(&ishape)],
            |x| x[0].scatter_add(0, &index, &x[1]),
            |x| {
                let mut out = x[0].clone();
                for_each_index(&ishape, |i| {
                    let mut j = i.to_vec(); j[0] = index.data[flat(i)];
                    let target = j.iter().zip(&dims).fold(0, |f, (&a, &d)| f * d + a);
                    out.data[target] += x[1].at(i);
                });
                out
            }).check(seed);
        let hot = Tensor::one_hot(&ids, dims[axis]).unwrap();
        prop_assert_eq!(hot.shape(), &[count, dims[axis]]);
        prop_assert!(hot.sum(-1, false).unwrap().to_vec().iter().all(|&v| v == 1.0));
        prop_assert!(Tensor::one_hot(&IndexTensor::from_slice(&[dims[axis]]), dims[axis]).is_err());
    }

    /// cross-entropy (hard and soft targets), MSE, dropout with its RNG
    #[test]
    fn losses(rows in 1usize..5, classes in 2usize..6, strided in any::<bool>(), seed in any::<u64>()) {
        let targets = IndexTensor::from_slice(&random_indices(seed, rows, classes));
        let logits = InputSpec::new(&[rows, classes]).range(-3.0, 3.0).strided(strided);
        OpCase::new("cross_entropy", vec![logits.clone()], |x| x[0].cross_entropy(&targets),
            |x| {
                let ls = reference_softmax(&x[0], 1, true);
                RefArray::scalar(-(0..rows).map(|r| ls.at(&[r, targets.data[r]])).sum::<f64>() / rows as f64)
            }).check(seed);
        OpCase::new("cross_entropy_soft", vec![logits.clone(), InputSpec::new(&[rows, classes]).range(0.0, 1.0)],
            |x| x[0].cross_entropy_soft(&x[1]),
            |x| {
                let ls = reference_softmax(&x[0], 1, true);
                RefArray::scalar(-ls.data.iter().zip(&x[1].data).map(|(a, p)| a * p).sum::<f64>() / rows as f64)
            }).constant(1).check(seed);
        OpCase::new("mse", vec![logits.clone(), InputSpec::new(&[classes])], |x| x[0].mse(&x[1]),
            |x| { let d = ref_binary(&x[0], &x[1], |a, b| (a - b) * (a - b)); RefArray::scalar(d.data.iter().sum::<f64>() / d.data.len() as f64) })
            .check(seed);
        let p = 0.3;
        OpCase::new("dropout", vec![logits], |x| x[0].dropout(p, &mut Rng::new(seed)),
            |x| { let mut r = Rng::new(seed); x[0].map(|v| if r.uniform() < p { 0.0 } else { v / (1.0 - p as f64) }) })
            .check(seed);
    }
}

#[test]
fn gradients_accumulate_until_zeroed_and_no_grad_records_nothing() {
    let w = Tensor::from_vec(vec![1.0, 2.0], &[2]).unwrap().requires_grad();
    for _ in 0..2 {
        w.mul(&w).unwrap().sum_all().backward().unwrap();
    }
    assert_eq!(w.grad().unwrap().to_vec(), vec![4.0, 8.0]);
    w.zero_grad();
    assert!(w.grad().is_none());
    let y = super::no_grad(|| w.mul(&w).unwrap().sum_all());
    assert!(!y.tracks_grad());
    assert!(super::is_grad_enabled());
    assert!(matches!(w.add(&w).unwrap().backward(), Err(super::TensorError::NotScalar(_))));
}

#[test]
fn shape_errors_are_reported_not_panicked() {
    let a = Tensor::zeros(&[2, 3]);
    let b = Tensor::zeros(&[4, 5]);
    assert!(a.add_bias_unary(&Tensor::zeros(&[2]), UnaryOp::Relu).is_err());
    assert!(a.add(&b).unwrap_err().to_string().contains("[2, 3] and [4, 5]"));
    assert!(a.matmul(&b).is_err());
    assert!(a.reshape(&[7]).is_err());
    assert!(a.narrow(1, 2, 2).is_err());
    assert!(a.index_select(0, &IndexTensor::from_slice(&[2])).is_err());
    assert!(Tensor::from_vec(vec![1.0], &[2]).is_err());
}

#[test]
fn views_share_storage_and_transposed_matmul_is_exact() {
    let a = make_tensor(&(0..6).map(|v| v as f32).collect::<Vec<_>>(), &[2, 3], Layout::Contiguous);
    let t = a.t().unwrap();
    assert!(!t.is_contiguous());
    assert_eq!(t.to_vec(), vec![0.0, 3.0, 1.0, 4.0, 2.0, 5.0]);
    let gram = a.matmul(&t).unwrap();
    assert_eq!(gram.to_vec(), vec![5.0, 14.0, 14.0, 50.0]);
    assert_eq!(a.argmax(1).unwrap().data, vec![2, 2]);
}

/// A training step's elementwise work on shapes that span many kernel chunks: bias add, GELU (both
/// forms), transposing copies, softmax, layer norm and sums, forward and backward, give the same bits on
/// 1 and 2 threads.
#[test]
fn elementwise_steps_are_bit_identical_on_one_and_two_threads() {
    let step = || {
        let mut rng = Rng::new(7);
        let x = Tensor::randn(&[300, 257], 1.0, &mut rng).requires_grad();
        let bias = Tensor::randn(&[257], 1.0, &mut rng).requires_grad();
        let gamma = Tensor::randn(&[257], 1.0, &mut rng).requires_grad();
        let h = x.add(&bias).unwrap().gelu_tanh().layer_norm(Some(&gamma), None, 1e-5).unwrap();
        let t = h.t().unwrap().contiguous().gelu().softmax(-1).unwrap();
        let loss =
            t.sum(0, false).unwrap().mul(&t.sum_axes(&[1], false).unwrap().sum_all()).unwrap().sum_all();
        loss.backward().unwrap();
        [loss, x.grad().unwrap(), bias.grad().unwrap(), gamma.grad().unwrap()]
            .map(|t| t.to_vec().iter().map(|v| v.to_bits()).collect::<Vec<_>>())
    };
    let pool = |threads| rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    assert_eq!(pool(1).install(step), pool(2).install(step));
}
