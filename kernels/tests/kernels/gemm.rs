//! SGEMM: every instruction set against the reference and an f64 product; layouts, accumulation, threads.

use crate::support::{bits, values, with_threads, Tolerance};
use proptest::prelude::*;
use rigel_kernels::gemm::{
    sgemm_packed, sgemm_packed_a, sgemm_packed_ab, sgemm_reference, sgemm_with, Accum, MatMut, MatRef,
    PackedA, PackedB,
};
use rigel_kernels::isa::{self, Isa};
use rigel_kernels::Par;

/// Storage of a `rows x cols` operand: transposed or not, with `pad` unused floats after each line.
#[derive(Clone, Copy, Debug)]
struct Layout {
    transposed: bool,
    pad: usize,
}

impl Layout {
    const PLAIN: Layout = Layout { transposed: false, pad: 0 };

    /// `(len, row_stride, col_stride)` of a `rows x cols` matrix.
    fn strides(self, rows: usize, cols: usize) -> (usize, usize, usize) {
        if self.transposed {
            let ld = rows + self.pad;
            (ld * cols.max(1), 1, ld)
        } else {
            let ld = cols + self.pad;
            (ld * rows.max(1), ld, 1)
        }
    }
}

fn view(data: &[f32], rows: usize, cols: usize, layout: Layout) -> MatRef<'_> {
    let (_, row_stride, col_stride) = layout.strides(rows, cols);
    MatRef { data, rows, cols, row_stride, col_stride }
}

fn view_mut(data: &mut [f32], rows: usize, cols: usize, layout: Layout) -> MatMut<'_> {
    let (_, row_stride, col_stride) = layout.strides(rows, cols);
    MatMut { data, rows, cols, row_stride, col_stride }
}

/// One GEMM problem with its inputs.
struct Case {
    m: usize,
    n: usize,
    k: usize,
    layouts: [Layout; 3],
    a: Vec<f32>,
    b: Vec<f32>,
    c0: Vec<f32>,
}

impl Case {
    fn new(m: usize, n: usize, k: usize, layouts: [Layout; 3], seed: u64) -> Case {
        let a = values(seed, layouts[0].strides(m, k).0);
        let b = values(seed + 1, layouts[1].strides(k, n).0);
        let c0 = values(seed + 2, layouts[2].strides(m, n).0);
        Case { m, n, k, layouts, a, b, c0 }
    }

    fn run(&self, accum: Accum, gemm: impl FnOnce(Accum, MatRef, MatRef, MatMut)) -> Vec<f32> {
        let [la, lb, lc] = self.layouts;
        let mut c = self.c0.clone();
        gemm(
            accum,
            view(&self.a, self.m, self.k, la),
            view(&self.b, self.k, self.n, lb),
            view_mut(&mut c, self.m, self.n, lc),
        );
        c
    }

    /// Exact result and per-element error scale `|c0| + sum |a_ip b_pj|` over the whole buffer
    /// (padding elements are expected untouched).
    fn exact(&self, accum: Accum) -> (Vec<f64>, Vec<f64>) {
        let [la, lb, lc] = self.layouts;
        let (a, b) = (view(&self.a, self.m, self.k, la), view(&self.b, self.k, self.n, lb));
        let (_, rs, cs) = lc.strides(self.m, self.n);
        let mut exact: Vec<f64> = self.c0.iter().map(|&x| x as f64).collect();
        let mut scale = vec![1.0; exact.len()];
        for i in 0..self.m {
            for j in 0..self.n {
                let (mut sum, mut mag) = (0.0f64, 0.0f64);
                for p in 0..self.k {
                    let term = a.at(i, p) as f64 * b.at(p, j) as f64;
                    sum += term;
                    mag += term.abs();
                }
                let slot = i * rs + j * cs;
                if accum == Accum::Add {
                    mag += exact[slot].abs();
                    sum += exact[slot];
                }
                exact[slot] = sum;
                scale[slot] = mag.max(f64::MIN_POSITIVE);
            }
        }
        (exact, scale)
    }

    fn run_fast(&self, isa: Isa, accum: Accum, par: Par) -> Vec<f32> {
        self.run(accum, |acc, a, b, c| sgemm_with(isa, acc, a, b, c, par))
    }

    fn check(&self, isa: Isa, accum: Accum, par: Par) {
        let reference = self.run(accum, sgemm_reference);
        let fast = self.run_fast(isa, accum, par);
        let (exact, scale) = self.exact(accum);
        let what = format!("{isa:?} {accum:?} m={} n={} k={} {:?}", self.m, self.n, self.k, self.layouts);
        Tolerance::REORDERED.check(&what, &exact, &reference, &fast, &scale);
    }
}

const LAYOUTS: [[Layout; 3]; 4] = [
    [Layout::PLAIN; 3],
    [Layout { transposed: true, pad: 0 }, Layout::PLAIN, Layout::PLAIN],
    [Layout::PLAIN, Layout { transposed: true, pad: 3 }, Layout { transposed: true, pad: 0 }],
    [
        Layout { transposed: false, pad: 5 },
        Layout { transposed: false, pad: 1 },
        Layout { transposed: false, pad: 2 },
    ],
];

#[test]
fn exhaustive_small_shapes_every_isa() {
    for isa in isa::supported() {
        for m in 0..=20 {
            for n in 0..=20 {
                for k in 0..=20 {
                    let case = Case::new(m, n, k, [Layout::PLAIN; 3], (m * 441 + n * 21 + k) as u64);
                    case.check(isa, Accum::Replace, Par::Seq);
                }
            }
        }
    }
}

#[test]
fn small_shapes_strided_transposed_and_accumulating() {
    for isa in isa::supported() {
        for (l, layouts) in LAYOUTS.iter().enumerate() {
            for m in [0, 1, 3, 7, 13, 20] {
                for n in [0, 1, 5, 9, 16, 19] {
                    for k in [0, 1, 2, 7, 20] {
                        let case = Case::new(m, n, k, *layouts, (l * 10_000 + m * 100 + n * 10 + k) as u64);
                        case.check(isa, Accum::Replace, Par::Seq);
                        case.check(isa, Accum::Add, Par::Seq);
                    }
                }
            }
        }
    }
}

/// Register- and cache-block edges of each kernel: multiples of 7, MR/NR +-1, and past KC and MC.
#[test]
fn block_edges_every_isa() {
    let (mrs, nrs) = ([4, 6, 14], [8, 16, 32]);
    let mut dims: Vec<usize> = (1..=10).map(|i| 7 * i).collect();
    for r in mrs.iter().chain(&nrs) {
        dims.extend([r - 1, r + 1, 2 * r + 1]);
    }
    for isa in isa::supported() {
        for (t, &d) in dims.iter().enumerate() {
            let (m, n, k) = (d, dims[(t * 7 + 3) % dims.len()], dims[(t * 5 + 1) % dims.len()]);
            let layouts = LAYOUTS[t % LAYOUTS.len()];
            Case::new(m, n, k, layouts, t as u64).check(isa, Accum::Add, Par::Rayon);
            Case::new(n, k, m, layouts, t as u64 + 99).check(isa, Accum::Replace, Par::Seq);
        }
        // Depth beyond KC (several pc steps), rows beyond MC (several ic blocks), odd everything.
        Case::new(509, 37, 515, LAYOUTS[0], 1).check(isa, Accum::Replace, Par::Rayon);
        Case::new(33, 71, 777, LAYOUTS[1], 2).check(isa, Accum::Add, Par::Rayon);
        Case::new(130, 4099, 3, LAYOUTS[2], 3).check(isa, Accum::Replace, Par::Rayon);
    }
}

#[test]
fn one_and_two_threads_are_bit_identical() {
    for isa in isa::supported() {
        for (m, n, k, layouts) in
            [(301, 290, 600, LAYOUTS[0]), (1030, 70, 64, LAYOUTS[2]), (64, 700, 300, LAYOUTS[1])]
        {
            let case = Case::new(m, n, k, layouts, 7);
            for accum in [Accum::Replace, Accum::Add] {
                let seq = case.run_fast(isa, accum, Par::Seq);
                let one = with_threads(1, || case.run_fast(isa, accum, Par::Rayon));
                let two = with_threads(2, || case.run_fast(isa, accum, Par::Rayon));
                assert_eq!(bits(&seq), bits(&one), "{isa:?} {m}x{n}x{k}: seq vs 1 thread");
                assert_eq!(bits(&one), bits(&two), "{isa:?} {m}x{n}x{k}: 1 vs 2 threads");
            }
        }
    }
}

fn layout_strategy() -> impl Strategy<Value = Layout> {
    (any::<bool>(), 0usize..4).prop_map(|(transposed, pad)| Layout { transposed, pad })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    #[test]
    fn random_shapes_and_layouts(
        m in 0usize..80, n in 0usize..80, k in 0usize..300,
        la in layout_strategy(), lb in layout_strategy(), lc in layout_strategy(),
        add in any::<bool>(), seed in any::<u64>(),
    ) {
        let case = Case::new(m, n, k, [la, lb, lc], seed);
        let accum = if add { Accum::Add } else { Accum::Replace };
        for isa in isa::supported() {
            case.check(isa, accum, Par::Rayon);
        }
    }
}

#[test]
fn packed_b_gives_the_same_bits_as_on_the_fly_packing() {
    for isa in isa::supported() {
        for (m, n, k, layouts) in [
            (5, 7, 3, LAYOUTS[0]),
            (84, 128, 128, LAYOUTS[2]),
            (30, 4100, 300, LAYOUTS[1]),
            (17, 33, 520, LAYOUTS[3]),
        ] {
            let case = Case::new(m, n, k, layouts, 3);
            for accum in [Accum::Replace, Accum::Add] {
                let on_the_fly = case.run_fast(isa, accum, Par::Rayon);
                let prepacked = case
                    .run(accum, |acc, a, b, c| sgemm_packed(acc, a, &PackedB::new(isa, b), c, Par::Rayon));
                assert_eq!(bits(&on_the_fly), bits(&prepacked), "{isa:?} {m}x{n}x{k} {accum:?}");
            }
        }
    }
}

#[test]
fn pre_packed_operands_give_the_same_bits_as_on_the_fly_packing() {
    // Several KC depth blocks (k = 520 > every KC, 256 or 512), several MC row blocks (m = 521 > every MC),
    // row tails, strided layouts.
    for isa in isa::supported() {
        for (m, n, k, layouts) in [
            (5, 7, 3, LAYOUTS[0]),
            (84, 128, 64, LAYOUTS[2]),
            (521, 40, 300, LAYOUTS[1]),
            (17, 33, 520, LAYOUTS[3]),
        ] {
            let case = Case::new(m, n, k, layouts, 4);
            for accum in [Accum::Replace, Accum::Add] {
                let on_the_fly = case.run_fast(isa, accum, Par::Rayon);
                for threads in [1, 2] {
                    let prepacked = with_threads(threads, || {
                        case.run(accum, |acc, a, b, c| {
                            sgemm_packed_ab(acc, &PackedA::new(isa, a), &PackedB::new(isa, b), c, Par::Rayon)
                        })
                    });
                    let prepacked_a = with_threads(threads, || {
                        case.run(accum, |acc, a, b, c| {
                            sgemm_packed_a(acc, &PackedA::new(isa, a), b, c, Par::Rayon)
                        })
                    });
                    let what = format!("{isa:?} {m}x{n}x{k} {accum:?} {threads} threads");
                    assert_eq!(bits(&on_the_fly), bits(&prepacked), "{what}");
                    assert_eq!(bits(&on_the_fly), bits(&prepacked_a), "{what}, A pre-packed");
                }
            }
        }
    }
}
