//! Gathered GEMM (sparse-convolution gather -> GEMM -> scatter-add) against its reference and f64.

use crate::support::{bits, values, with_threads, Tolerance};
use rigel_kernels::gathered::*;
use rigel_kernels::gemm::MatRef;
use rigel_kernels::isa::{self, Isa};
use rigel_kernels::Par;

struct Case {
    c_in: usize,
    c_out: usize,
    x: Vec<f32>,
    w: Vec<f32>,
    y0: Vec<f32>,
    pairs: Vec<(u32, u32)>,
}

impl Case {
    /// `pairs` pseudo-random pairs over `n_in` and `n_out` rows, unsorted and with repeated outputs.
    fn new(n_in: usize, n_out: usize, c_in: usize, c_out: usize, pairs: usize, seed: u64) -> Case {
        let r = values(seed + 3, 2 * pairs);
        let pick = |v: f32, n: usize| (((v + 1.0) * 0.5 * n as f32) as usize).min(n - 1) as u32;
        let pairs = (0..pairs).map(|p| (pick(r[2 * p], n_in), pick(r[2 * p + 1], n_out))).collect();
        Case {
            c_in,
            c_out,
            x: values(seed, n_in * c_in),
            w: values(seed + 1, c_in * c_out),
            y0: values(seed + 2, n_out * c_out),
            pairs,
        }
    }

    fn run(&self, isa: Option<Isa>, par: Par) -> Vec<f32> {
        let mut y = self.y0.clone();
        match isa {
            Some(isa) => {
                gathered_gemm_with(isa, &self.x, self.c_in, &self.w, self.c_out, &self.pairs, &mut y, par)
            }
            None => gathered_gemm_reference(&self.x, self.c_in, &self.w, self.c_out, &self.pairs, &mut y),
        }
        y
    }

    fn check(&self, isa: Isa) {
        let (c_in, c_out) = (self.c_in, self.c_out);
        let mut exact: Vec<f64> = self.y0.iter().map(|&v| v as f64).collect();
        let mut scale: Vec<f64> = exact.iter().map(|v| v.abs()).collect();
        let w = |p: usize, j: usize| self.w[p * c_out + j];
        accumulate_exact(&mut exact, &mut scale, &self.x, (c_in, c_out), w, &self.pairs);
        let what = format!("{isa:?} c_in {c_in} c_out {c_out} pairs {}", self.pairs.len());
        check_fast(&what, &exact, &scale, isa, |isa, par| self.run(isa, par));
    }
}

/// `run` on `isa` (threaded) within [`Tolerance::REORDERED`] of the f64 `exact`, measured against `run`'s
/// reference (`None`).
fn check_fast(
    what: &str,
    exact: &[f64],
    scale: &[f64],
    isa: Isa,
    run: impl Fn(Option<Isa>, Par) -> Vec<f32>,
) {
    Tolerance::REORDERED.check(what, exact, &run(None, Par::Seq), &run(Some(isa), Par::Rayon), scale);
}

/// Adds `X[i] W` (in f64) to `exact[o]` and the terms' magnitudes to `scale[o]` for every pair `(i, o)`.
fn accumulate_exact(
    exact: &mut [f64],
    scale: &mut [f64],
    x: &[f32],
    (c_in, c_out): (usize, usize),
    w: impl Fn(usize, usize) -> f32,
    pairs: &[(u32, u32)],
) {
    for &(i, o) in pairs {
        for j in 0..c_out {
            for p in 0..c_in {
                let term = x[i as usize * c_in + p] as f64 * w(p, j) as f64;
                exact[o as usize * c_out + j] += term;
                scale[o as usize * c_out + j] += term.abs();
            }
        }
    }
}

#[test]
fn matches_reference_with_repeated_and_unsorted_outputs() {
    for isa in isa::supported() {
        for (c_in, c_out) in [(1, 1), (3, 17), (16, 16), (64, 64), (65, 33), (7, 130)] {
            for (n_in, n_out, pairs) in [(10, 10, 0), (50, 7, 300), (400, 900, 700), (30, 600, 1000)] {
                Case::new(n_in, n_out, c_in, c_out, pairs, (c_in * 1000 + pairs) as u64).check(isa);
            }
        }
    }
}

#[test]
fn sorted_pairs_give_the_same_bits_as_unsorted() {
    let case = Case::new(300, 200, 32, 48, 2000, 4);
    let mut sorted = Case { pairs: case.pairs.clone(), ..Case::new(300, 200, 32, 48, 0, 4) };
    sorted.pairs.sort_by_key(|p| p.1);
    for isa in isa::supported() {
        assert_eq!(bits(&case.run(Some(isa), Par::Seq)), bits(&sorted.run(Some(isa), Par::Seq)), "{isa:?}");
    }
}

#[test]
fn one_and_two_threads_are_bit_identical() {
    let case = Case::new(3000, 2500, 64, 64, 9000, 5);
    for isa in isa::supported() {
        let seq = case.run(Some(isa), Par::Seq);
        let one = with_threads(1, || case.run(Some(isa), Par::Rayon));
        let two = with_threads(2, || case.run(Some(isa), Par::Rayon));
        assert_eq!(bits(&seq), bits(&one), "{isa:?}");
        assert_eq!(bits(&one), bits(&two), "{isa:?}");
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]
    #[test]
    fn random_shapes_and_pair_lists(
        n_in in 1usize..200, n_out in 1usize..200, c_in in 1usize..70, c_out in 1usize..70,
        pairs in 0usize..800, seed in 0u64..1000,
    ) {
        let case = Case::new(n_in, n_out, c_in, c_out, pairs, seed);
        for isa in isa::supported() {
            case.check(isa);
        }
    }
}

/// A convolution-like layer: an identity tap first, then `taps` tapped pair lists (unsorted, repeated
/// outputs), weights stored transposed (`[c_out, c_in]`) so the views are strided.
struct ConvCase {
    n: usize,
    c_in: usize,
    c_out: usize,
    x: Vec<f32>,
    /// Per tap, `W_tᵀ` row-major.
    w_t: Vec<Vec<f32>>,
    pairs: Vec<Vec<(u32, u32)>>,
    y0: Vec<f32>,
}

impl ConvCase {
    fn new(n: usize, c_in: usize, c_out: usize, taps: usize, pairs_per_tap: usize, seed: u64) -> ConvCase {
        let pair_list = |t: usize| Case::new(n, n, 1, 1, pairs_per_tap, seed + 10 * t as u64).pairs;
        ConvCase {
            n,
            c_in,
            c_out,
            x: values(seed, n * c_in),
            w_t: (0..=taps).map(|t| values(seed + 100 + t as u64, c_in * c_out)).collect(),
            pairs: (0..taps).map(pair_list).collect(),
            y0: values(seed + 1, n * c_out),
        }
    }

    fn taps(&self) -> Vec<Tap<'_>> {
        let weight = |t: usize| MatRef::row_major(&self.w_t[t], self.c_out, self.c_in).t();
        std::iter::once(Tap { weight: weight(0), pairs: None })
            .chain(self.pairs.iter().enumerate().map(|(t, p)| Tap { weight: weight(t + 1), pairs: Some(p) }))
            .collect()
    }

    fn run(&self, isa: Option<Isa>, par: Par) -> Vec<f32> {
        let mut y = self.y0.clone();
        match isa {
            Some(isa) => gathered_conv_with(isa, &self.x, self.c_in, &self.taps(), self.c_out, &mut y, par),
            None => gathered_conv_reference(&self.x, self.c_in, &self.taps(), self.c_out, &mut y),
        }
        y
    }

    fn check(&self, isa: Isa) {
        let (c_in, c_out) = (self.c_in, self.c_out);
        let mut exact: Vec<f64> = self.y0.iter().map(|&v| v as f64).collect();
        let mut scale: Vec<f64> = exact.iter().map(|v| v.abs()).collect();
        let identity: Vec<(u32, u32)> = (0..self.n as u32).map(|r| (r, r)).collect();
        for (t, pairs) in std::iter::once(&identity).chain(&self.pairs).enumerate() {
            let w = |p: usize, j: usize| self.w_t[t][j * c_in + p];
            accumulate_exact(&mut exact, &mut scale, &self.x, (c_in, c_out), w, pairs);
        }
        let what =
            format!("{isa:?} conv n {} c_in {c_in} c_out {c_out} taps {}", self.n, self.pairs.len() + 1);
        check_fast(&what, &exact, &scale, isa, |isa, par| self.run(isa, par));
    }
}

#[test]
fn conv_matches_reference_with_identity_and_strided_weights() {
    for isa in isa::supported() {
        for (c_in, c_out) in [(1, 1), (3, 17), (32, 32), (64, 64), (65, 33)] {
            for (n, taps, pairs) in [(1, 1, 1), (40, 3, 0), (300, 4, 500), (1500, 2, 3000)] {
                ConvCase::new(n, c_in, c_out, taps, pairs, (c_in * 100 + n) as u64).check(isa);
            }
        }
    }
}

#[test]
fn conv_equals_its_taps_one_gathered_gemm_at_a_time_and_is_thread_count_independent() {
    // 3000 rows: many output blocks, so a block split or thread count that changed a sum would show.
    let case = ConvCase::new(3000, 48, 40, 5, 6000, 9);
    let identity: Vec<(u32, u32)> = (0..case.n as u32).map(|r| (r, r)).collect();
    for isa in isa::supported() {
        let mut one_by_one = case.y0.clone();
        for (t, pairs) in std::iter::once(&identity).chain(&case.pairs).enumerate() {
            let mut w = vec![0.0f32; case.c_in * case.c_out];
            for (j, row) in case.w_t[t].chunks_exact(case.c_in).enumerate() {
                row.iter().enumerate().for_each(|(p, &v)| w[p * case.c_out + j] = v);
            }
            gathered_gemm_with(isa, &case.x, case.c_in, &w, case.c_out, pairs, &mut one_by_one, Par::Seq);
        }
        let seq = case.run(Some(isa), Par::Seq);
        let one = with_threads(1, || case.run(Some(isa), Par::Rayon));
        let two = with_threads(2, || case.run(Some(isa), Par::Rayon));
        assert_eq!(bits(&seq), bits(&one_by_one), "{isa:?}: conv vs one tap at a time");
        assert_eq!(bits(&seq), bits(&one), "{isa:?}");
        assert_eq!(bits(&one), bits(&two), "{isa:?}");
    }
}

/// One pair per output row in output order with scrambled inputs (a prime stride), then the same map
/// with gaps: chunks of consecutive outputs accumulate straight into Y, the others through the product
/// buffer. c_in = 600 spans two KC blocks of every kernel.
#[test]
fn one_to_one_maps_with_and_without_gaps_match_reference_on_any_thread_count() {
    for isa in isa::supported() {
        for (n, c_in, c_out) in [(1300, 64, 64), (600, 600, 40), (37, 5, 9)] {
            for gaps in [false, true] {
                let mut case = Case::new(n, n, c_in, c_out, 0, n as u64);
                let pairs = (0..n).map(|o| ((o * 7919 % n) as u32, o as u32));
                case.pairs = pairs.filter(|&(_, o)| !gaps || o % 401 != 7).collect();
                case.check(isa);
                let one = with_threads(1, || case.run(Some(isa), Par::Rayon));
                let two = with_threads(2, || case.run(Some(isa), Par::Rayon));
                assert_eq!(bits(&one), bits(&two), "{isa:?} n {n} gaps {gaps}");
            }
        }
    }
}
