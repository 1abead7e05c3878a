//! Fused attention forward/backward: every ISA against the reference and an f64 computation, causal,
//! varlen with empty segments, KV-cache shapes, tile edges, and thread-count independence.

use crate::support::{bits, values, with_threads, Tolerance};
use rigel_kernels::attention::*;
use rigel_kernels::isa::{self, Isa};
use rigel_kernels::Par;

struct Problem {
    heads: usize,
    d: usize,
    dv: usize,
    q_offsets: Vec<usize>,
    kv_offsets: Vec<usize>,
    causal: bool,
    q: Vec<f32>,
    k: Vec<f32>,
    v: Vec<f32>,
    dout: Vec<f32>,
}

/// Forward and backward results of one implementation.
struct Outputs {
    out: Vec<f32>,
    lse: Vec<f32>,
    dq: Vec<f32>,
    dk: Vec<f32>,
    dv: Vec<f32>,
}

impl Problem {
    fn new(
        heads: usize,
        d: usize,
        dv: usize,
        q_lens: &[usize],
        kv_lens: &[usize],
        causal: bool,
        seed: u64,
    ) -> Self {
        let offsets = |lens: &[usize]| {
            std::iter::once(0)
                .chain(lens.iter().scan(0, |acc, l| {
                    *acc += l;
                    Some(*acc)
                }))
                .collect::<Vec<_>>()
        };
        let (q_offsets, kv_offsets) = (offsets(q_lens), offsets(kv_lens));
        let (lq, lk) = (*q_offsets.last().unwrap(), *kv_offsets.last().unwrap());
        // Scaled so scores spread over several units and the softmax is not flat.
        let scaled = |seed, len| values(seed, len).iter().map(|x| 2.0 * x).collect::<Vec<f32>>();
        Problem {
            heads,
            d,
            dv,
            q: scaled(seed, lq * heads * d),
            k: scaled(seed + 1, lk * heads * d),
            v: values(seed + 2, lk * heads * dv),
            dout: values(seed + 3, lq * heads * dv),
            q_offsets,
            kv_offsets,
            causal,
        }
    }

    fn shape(&self) -> AttentionShape<'_> {
        AttentionShape {
            heads: self.heads,
            head_dim: self.d,
            value_dim: self.dv,
            q_offsets: &self.q_offsets,
            kv_offsets: &self.kv_offsets,
            causal: self.causal,
            scale: 1.0 / (self.d.max(1) as f32).sqrt(),
        }
    }

    /// `isa = None` runs the reference twins.
    fn run(&self, isa: Option<Isa>, par: Par) -> Outputs {
        let shape = self.shape();
        let (lq, h) = (shape.q_len(), self.heads);
        let mut o = Outputs {
            out: vec![f32::NAN; lq * h * self.dv],
            lse: vec![f32::NAN; lq * h],
            dq: vec![f32::NAN; self.q.len()],
            dk: vec![f32::NAN; self.k.len()],
            dv: vec![f32::NAN; self.v.len()],
        };
        match isa {
            Some(isa) => {
                attention_forward_with(isa, &shape, &self.q, &self.k, &self.v, &mut o.out, &mut o.lse, par);
                attention_backward_with(
                    isa, &shape, &self.q, &self.k, &self.v, &o.out, &o.lse, &self.dout, &mut o.dq, &mut o.dk,
                    &mut o.dv, par,
                );
            }
            None => {
                attention_forward_reference(&shape, &self.q, &self.k, &self.v, &mut o.out, &mut o.lse);
                attention_backward_reference(
                    &shape, &self.q, &self.k, &self.v, &o.out, &o.lse, &self.dout, &mut o.dq, &mut o.dk,
                    &mut o.dv,
                );
            }
        }
        o
    }

    /// f64 forward and backward `(out, lse, dq, dk, dv)`, and for each of out, dq, dk, dv the largest sum
    /// of term magnitudes over its elements: the size rounding errors scale with, which stays meaningful
    /// where the terms cancel exactly (one key gives dq = dk = 0 exactly, yet sums of size |dO||V||K|).
    fn exact(&self) -> ([Vec<f64>; 5], [f64; 4]) {
        let shape = self.shape();
        let (h, d, vd) = (self.heads, self.d, self.dv);
        let scale = shape.scale as f64;
        let f = |x: &[f32]| x.iter().map(|&v| v as f64).collect::<Vec<f64>>();
        let (q, k, v, dout) = (f(&self.q), f(&self.k), f(&self.v), f(&self.dout));
        let mut out = vec![0.0; shape.q_len() * h * vd];
        let mut lse = vec![f64::NEG_INFINITY; shape.q_len() * h];
        let (mut dq, mut dk, mut dv) = (vec![0.0; q.len()], vec![0.0; k.len()], vec![0.0; v.len()]);
        let (mut out_terms, mut dq_terms, mut dk_terms, mut dv_terms) =
            (vec![0.0; out.len()], vec![0.0; q.len()], vec![0.0; k.len()], vec![0.0; v.len()]);
        for s in 0..self.q_offsets.len() - 1 {
            let (q0, q1, k0, k1) =
                (self.q_offsets[s], self.q_offsets[s + 1], self.kv_offsets[s], self.kv_offsets[s + 1]);
            for i in q0..q1 {
                let keys = if self.causal {
                    k0..(k0 + (i - q0) + 1 + (k1 - k0).saturating_sub(q1 - q0)).min(k1)
                } else {
                    k0..k1
                };
                for head in 0..h {
                    let row = i * h + head;
                    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
                    let abs_dot =
                        |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x * y).abs()).sum::<f64>();
                    let scores: Vec<f64> = keys
                        .clone()
                        .map(|j| scale * dot(&q[row * d..][..d], &k[(j * h + head) * d..][..d]))
                        .collect();
                    if scores.is_empty() {
                        continue;
                    }
                    let max = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    let sum: f64 = scores.iter().map(|s| (s - max).exp()).sum();
                    let p: Vec<f64> = scores.iter().map(|s| (s - max).exp() / sum).collect();
                    lse[row] = max + sum.ln();
                    for (pj, j) in p.iter().zip(keys.clone()) {
                        for c in 0..vd {
                            out[row * vd + c] += pj * v[(j * h + head) * vd + c];
                            out_terms[row * vd + c] += pj * v[(j * h + head) * vd + c].abs();
                        }
                    }
                    let delta = dot(&dout[row * vd..][..vd], &out[row * vd..][..vd]);
                    let delta_terms = abs_dot(&dout[row * vd..][..vd], &out[row * vd..][..vd]);
                    for (pj, j) in p.iter().zip(keys.clone()) {
                        let col = j * h + head;
                        let dp = dot(&dout[row * vd..][..vd], &v[col * vd..][..vd]);
                        let ds = pj * (dp - delta) * scale;
                        let ds_terms = pj
                            * (abs_dot(&dout[row * vd..][..vd], &v[col * vd..][..vd]) + delta_terms)
                            * scale;
                        for c in 0..vd {
                            dv[col * vd + c] += pj * dout[row * vd + c];
                            dv_terms[col * vd + c] += pj * dout[row * vd + c].abs();
                        }
                        for c in 0..d {
                            dq[row * d + c] += ds * k[col * d + c];
                            dk[col * d + c] += ds * q[row * d + c];
                            dq_terms[row * d + c] += ds_terms * k[col * d + c].abs();
                            dk_terms[col * d + c] += ds_terms * q[row * d + c].abs();
                        }
                    }
                }
            }
        }
        let largest = |terms: &[f64]| terms.iter().fold(1e-30f64, |m, &x| m.max(x));
        ([out, lse, dq, dk, dv], [&out_terms, &dq_terms, &dk_terms, &dv_terms].map(|t| largest(t)))
    }

    fn check(&self, isa: Isa) {
        let fast = self.run(Some(isa), Par::Rayon);
        let reference = self.run(None, Par::Seq);
        let (exact, term_scales) = self.exact();
        let what = format!(
            "{isa:?} h{} d{} dv{} q{:?} kv{:?} causal {}",
            self.heads, self.d, self.dv, self.q_offsets, self.kv_offsets, self.causal
        );
        let parts = [
            (&fast.out, &reference.out),
            (&fast.lse, &reference.lse),
            (&fast.dq, &reference.dq),
            (&fast.dk, &reference.dk),
            (&fast.dv, &reference.dv),
        ];
        let [out_scale, dq_scale, dk_scale, dv_scale] = term_scales;
        for (((name, (f, r)), e), whole_scale) in ["out", "lse", "dq", "dk", "dv"]
            .iter()
            .zip(parts)
            .zip(&exact)
            .zip([Some(out_scale), None, Some(dq_scale), Some(dk_scale), Some(dv_scale)])
        {
            // Outputs and gradients mix many terms: scale by the tensor's largest sum of term magnitudes;
            // lse by its own magnitude (at least 1).
            let scale: Vec<f64> = e.iter().map(|x| whole_scale.unwrap_or(x.abs().max(1.0))).collect();
            assert!(f.iter().all(|x| !x.is_nan()), "{what} {name}: NaN");
            Tolerance::APPROX_EXP.check(&format!("{what} {name}"), e, r, f, &scale);
        }
    }
}

#[test]
fn matches_reference_over_head_dims_and_masks() {
    for isa in isa::supported() {
        for (d, dv) in [(32, 32), (64, 64), (7, 5), (1, 3), (33, 17)] {
            for causal in [false, true] {
                Problem::new(2, d, dv, &[23], &[23], causal, d as u64).check(isa);
            }
        }
    }
}

#[test]
fn single_key_gradients_that_cancel_exactly() {
    // One visible key: P = 1, so dq and dk are exactly 0 while their terms are not; the fast paths
    // round those terms differently and leave tiny residues that must count as round-off.
    for isa in isa::supported() {
        for seed in 0..200 {
            Problem::new(1, 1, 2, &[1], &[1], seed % 2 == 0, seed).check(isa);
        }
    }
}

#[test]
fn varlen_segments_including_empty_ones() {
    for isa in isa::supported() {
        for causal in [false, true] {
            // Empty query segment, empty key segment (queries with nothing to attend to), unequal lengths.
            Problem::new(3, 16, 16, &[5, 0, 7, 4, 9], &[5, 6, 0, 11, 3], causal, 11).check(isa);
        }
    }
}

#[test]
fn kv_cache_shapes_and_tile_edges() {
    for isa in isa::supported() {
        // One new query against a long cache; several queries against a longer cache (causal offset).
        Problem::new(2, 64, 64, &[1], &[300], true, 5).check(isa);
        Problem::new(2, 32, 32, &[9, 3], &[140, 3], true, 6).check(isa);
        // Past the query tile (84) and key tile (128) in both directions.
        Problem::new(1, 64, 64, &[170], &[259], false, 7).check(isa);
        Problem::new(1, 128, 128, &[200], &[200], true, 8).check(isa);
        // Forward: past a query block (288 = 6 sub-tiles of 48 on AVX-512) into a sub-tile tail, key tile
        // edges of 54 +-1 (107 = 2 x 54 - 1, 217 = 4 x 54 + 1), a value dim that is not a whole value panel.
        Problem::new(1, 64, 64, &[300], &[337], true, 9).check(isa);
        Problem::new(1, 64, 64, &[288], &[107], false, 10).check(isa);
        Problem::new(1, 32, 20, &[290], &[217], false, 12).check(isa);
    }
}

#[test]
fn one_and_two_threads_are_bit_identical() {
    // The second problem has a single (segment, head) unit: its backward runs in one pass on one thread
    // and in two passes on two, which must give the same bits as well.
    let problems = [
        Problem::new(4, 64, 64, &[130, 90], &[130, 200], true, 9),
        Problem::new(1, 40, 24, &[300], &[260], true, 13),
    ];
    for (problem, isa) in problems.iter().flat_map(|p| isa::supported().into_iter().map(move |isa| (p, isa)))
    {
        let seq = problem.run(Some(isa), Par::Seq);
        let one = with_threads(1, || problem.run(Some(isa), Par::Rayon));
        let two = with_threads(2, || problem.run(Some(isa), Par::Rayon));
        for (a, b, c) in [
            (&seq.out, &one.out, &two.out),
            (&seq.lse, &one.lse, &two.lse),
            (&seq.dq, &one.dq, &two.dq),
            (&seq.dk, &one.dk, &two.dk),
            (&seq.dv, &one.dv, &two.dv),
        ] {
            assert_eq!(bits(a), bits(b), "{isa:?}: seq vs 1 thread");
            assert_eq!(bits(b), bits(c), "{isa:?}: 1 vs 2 threads");
        }
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(16))]
    #[test]
    fn random_segments_head_dims_and_masks(
        segments in proptest::collection::vec((0usize..40, 0usize..60), 1..4),
        heads in 1usize..3, d in 1usize..40, dv in 1usize..24, causal in proptest::bool::ANY, seed in 0u64..1000,
    ) {
        let (q_lens, kv_lens): (Vec<usize>, Vec<usize>) = segments.into_iter().unzip();
        let problem = Problem::new(heads, d, dv, &q_lens, &kv_lens, causal, seed);
        for isa in isa::supported() {
            problem.check(isa);
        }
    }
}
