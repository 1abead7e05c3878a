//! Shared test helpers: deterministic data and the one tolerance type all kernel tests use.

/// Deterministic values in `[-1, 1)` from a 64-bit LCG (tests need reproducible data, not quality).
pub fn values(seed: u64, len: usize) -> Vec<f32> {
    let mut state = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    (0..len)
        .map(|_| {
            state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// How far a fast f32 path may stray from exact (f64) results, measured against the error of the plain
/// f32 reference on the same inputs: the fast path may be `ratio` times worse than the reference, plus
/// `ulps` units of f32 epsilon (reordering a sum changes roundings even where the reference is exact).
/// Errors are normalised per element by `scale` (e.g. `sum |a_ip b_pj|` for a dot product).
#[derive(Clone, Copy, Debug)]
pub struct Tolerance {
    pub ratio: f64,
    pub ulps: f64,
}

impl Tolerance {
    /// A kernel that computes the same sums as the reference in another order (GEMM, attention).
    pub const REORDERED: Tolerance = Tolerance { ratio: 2.0, ulps: 4.0 };
    /// A kernel that also swaps the elementary functions (vectorised exp inside softmax).
    pub const APPROX_EXP: Tolerance = Tolerance { ratio: 2.0, ulps: 8.0 };

    /// Panics with the worst element when `fast` is out of bounds.
    pub fn check(&self, what: &str, exact: &[f64], reference: &[f32], fast: &[f32], scale: &[f64]) {
        assert_eq!(exact.len(), fast.len(), "{what}: length");
        assert_eq!(reference.len(), fast.len(), "{what}: length");
        let eps = f32::EPSILON as f64;
        let norm = |x: f32, e: f64, s: f64| {
            if x as f64 == e {
                0.0
            } else {
                (x as f64 - e).abs() / s.max(f64::MIN_POSITIVE)
            }
        };
        let ref_worst =
            (0..exact.len()).map(|i| norm(reference[i], exact[i], scale[i])).fold(0.0f64, f64::max);
        let bound = self.ratio * ref_worst + self.ulps * eps;
        for i in 0..exact.len() {
            let err = norm(fast[i], exact[i], scale[i]);
            assert!(
                err <= bound && fast[i].is_finite() == exact[i].is_finite(),
                "{what}: element {i}: fast {} exact {} reference {} (error {err:e} > bound {bound:e}, \
                 reference worst {ref_worst:e})",
                fast[i],
                exact[i],
                reference[i]
            );
        }
    }
}

/// Runs `f` inside a rayon pool of `threads` threads.
pub fn with_threads<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(f)
}

/// Bit patterns, for bit-identity assertions.
pub fn bits(x: &[f32]) -> Vec<u32> {
    x.iter().map(|v| v.to_bits()).collect()
}

/// An absolute bound for an elementary function: `|fast - exact| <= abs + rel * |exact|`.
#[derive(Clone, Copy, Debug)]
pub struct ErrorBound {
    pub abs: f64,
    pub rel: f64,
}

impl ErrorBound {
    /// Panics at the worst violating element; returns the worst `error / bound` ratio seen.
    pub fn check(&self, what: &str, x: &[f32], exact: &[f64], fast: &[f32]) -> f64 {
        let mut worst = 0.0f64;
        for i in 0..x.len() {
            let err = (fast[i] as f64 - exact[i]).abs();
            let bound = self.abs + self.rel * exact[i].abs();
            let ok = err <= bound || (fast[i] as f64 == exact[i]);
            assert!(
                ok,
                "{what}: x = {:e}: fast {:e}, exact {:e}, error {err:e} > {bound:e}",
                x[i], fast[i], exact[i]
            );
            if bound > 0.0 {
                worst = worst.max(err / bound);
            }
        }
        worst
    }
}
