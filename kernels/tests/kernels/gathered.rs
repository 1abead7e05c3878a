//! Gathered GEMM (sparse-convolution gather -> GEMM -> scatter-add) against its reference and f64.

use crate::support::{bits, values, with_threads, Tolerance};
use rigel_kernels::gathered::*;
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
        for &(i, o) in &self.pairs {
            for j in 0..c_out {
                for p in 0..c_in {
                    let term = self.x[i as usize * c_in + p] as f64 * self.w[p * c_out + j] as f64;
                    exact[o as usize * c_out + j] += term;
                    scale[o as usize * c_out + j] += term.abs();
                }
            }
        }
        let what = format!("{isa:?} c_in {c_in} c_out {c_out} pairs {}", self.pairs.len());
        Tolerance::REORDERED.check(
            &what,
            &exact,
            &self.run(None, Par::Seq),
            &self.run(Some(isa), Par::Rayon),
            &scale,
        );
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
