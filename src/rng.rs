//! Seeded, counter-based, splittable random numbers: every random draw of Rigel comes from here.
//!
//! A stream is a `(key, counter)` pair; draw `n` of a stream is `mix(key, n)`, a pure function, so a
//! stream can be saved (`RngState`) and resumed bit-identically, and `split` derives independent child
//! streams by name without touching the parent's counter. The mixer is SplitMix64's finaliser applied to
//! the key-offset counter (the construction of Steele et al., "Fast splittable pseudorandom number
//! generators", 2014), which passes BigCrush for this use.

use serde::{Deserialize, Serialize};

pub(crate) const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's finaliser: a bijective 64-bit mixer (also the hash of [`crate::sparse::hash`]).
#[inline]
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The complete state of a stream; what a checkpoint stores.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    pub key: u64,
    pub counter: u64,
}

/// A reproducible random stream.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rng {
    state: RngState,
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng { state: RngState { key: mix64(seed ^ GOLDEN_GAMMA), counter: 0 } }
    }

    pub fn from_state(state: RngState) -> Self {
        Rng { state }
    }

    pub fn state(&self) -> RngState {
        self.state
    }

    /// An independent child stream identified by `stream`; the parent is unchanged, so the same
    /// `(parent, stream)` always gives the same child.
    pub fn split(&self, stream: u64) -> Rng {
        let key = mix64(self.state.key ^ mix64(stream.wrapping_add(1).wrapping_mul(GOLDEN_GAMMA)));
        Rng { state: RngState { key: mix64(key.wrapping_add(self.state.counter)), counter: 0 } }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state.counter = self.state.counter.wrapping_add(1);
        mix64(self.state.key.wrapping_add(self.state.counter.wrapping_mul(GOLDEN_GAMMA)))
    }

    /// Uniform in `[0, 1)` with 24 random bits (every value is an exact f32).
    pub fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }

    /// Uniform in `[0, 1)` with 53 random bits, for picks that 24 bits would bias (e.g. by cumulative area).
    pub fn uniform_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[lo, hi)`.
    pub fn uniform_range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal by Box-Muller in f64 (one draw per call; the second value is discarded so the
    /// stream position depends only on the number of calls).
    pub fn normal(&mut self) -> f32 {
        let u1 = ((self.next_u64() >> 11) as f64 + 1.0) * (1.0 / (1u64 << 53) as f64);
        let u2 = (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
        ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
    }

    /// Uniform integer in `0..n` (`n > 0`), by rejection so every value is equally likely.
    pub fn below(&mut self, n: u64) -> u64 {
        assert!(n > 0, "Rng::below needs n > 0");
        let zone = u64::MAX - u64::MAX % n;
        loop {
            let x = self.next_u64();
            if x < zone {
                return x % n;
            }
        }
    }

    /// A uniformly chosen element, or `None` for an empty slice.
    pub fn choose<'a, T>(&mut self, items: &'a [T]) -> Option<&'a T> {
        if items.is_empty() {
            None
        } else {
            Some(&items[self.below(items.len() as u64) as usize])
        }
    }

    /// Fisher-Yates shuffle.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i as u64 + 1) as usize;
            items.swap(i, j);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_state_resumes() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        let xs: Vec<u64> = (0..5).map(|_| a.next_u64()).collect();
        let ys: Vec<u64> = (0..5).map(|_| b.next_u64()).collect();
        assert_eq!(xs, ys);
        let mut resumed = Rng::from_state(a.state());
        assert_eq!(resumed.next_u64(), a.next_u64());
        assert_ne!(Rng::new(8).next_u64(), Rng::new(7).next_u64());
    }

    #[test]
    fn split_streams_differ_and_leave_parent_alone() {
        let parent = Rng::new(1);
        let mut c0 = parent.split(0);
        let mut c1 = parent.split(1);
        assert_ne!(c0.next_u64(), c1.next_u64());
        assert_eq!(parent, Rng::new(1));
        assert_eq!(parent.split(0).next_u64(), Rng::new(1).split(0).next_u64());
    }

    #[test]
    fn uniform_and_normal_moments() {
        let mut r = Rng::new(3);
        let n = 20000;
        let u: Vec<f64> = (0..n).map(|_| r.uniform() as f64).collect();
        assert!(u.iter().all(|&x| (0.0..1.0).contains(&x)));
        let mean = u.iter().sum::<f64>() / n as f64;
        assert!((mean - 0.5).abs() < 0.01, "{mean}");
        let z: Vec<f64> = (0..n).map(|_| r.normal() as f64).collect();
        let m = z.iter().sum::<f64>() / n as f64;
        let var = z.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n as f64;
        assert!(m.abs() < 0.03 && (var - 1.0).abs() < 0.05, "{m} {var}");
        let counts = (0..3000).fold([0usize; 3], |mut c, _| {
            c[*r.choose(&[0usize, 1, 2]).unwrap()] += 1;
            c
        });
        assert!(counts.iter().all(|&c| c > 850), "{counts:?}");
    }
}
