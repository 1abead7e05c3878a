//! The core's fp32 FMA ceiling: a probe that runs `iterations` rounds of [`ACCUMULATORS`] independent
//! register-resident FMA chains (`acc = acc * MULTIPLIER + ADDEND`, one vector per chain, no memory
//! traffic) and returns the final accumulators, `[ACCUMULATORS][lanes]` (a checksum the compiler cannot
//! drop). A probe does `2 x len(result) x iterations` flops.
//!
//! Why: attention and GEMM ratios against other libraries swing with the host (a neighbour's cache
//! pressure slows memory-fed kernels while leaving the arithmetic units alone). Timing this probe in the
//! same run gives the ceiling each kernel's GFLOP/s is a fraction of, so a change in that fraction is the
//! kernel's doing and not the host's. 12 chains cover the FMA latency (4 cycles) on both ports of an
//! AVX-512 core (8 in flight) with margin, and fit AVX2's 16 ymm registers beside the two constants.

use crate::isa::{self, Isa};
use crate::simd::{dispatch, Simd, SimdOp};

/// Independent FMA chains per probe.
pub const ACCUMULATORS: usize = 12;
/// Chain constants: the chains converge to `ADDEND / (1 - MULTIPLIER) = 1`, so no value overflows or
/// turns subnormal however long the probe runs.
const MULTIPLIER: f32 = 0.999_9;
const ADDEND: f32 = 1.0e-4;

/// Lane `lane` of chain `chain` starts here (exact in f32, different per lane and chain).
fn start(chain: usize, lane: usize) -> f32 {
    1.0 + (chain * 16 + lane) as f32 / 256.0
}

/// Runs the probe with the active instruction set.
pub fn fma_peak(iterations: usize) -> Vec<f32> {
    fma_peak_with(isa::active(), iterations)
}

/// [`fma_peak`] on an explicit instruction set.
pub fn fma_peak_with(isa: Isa, iterations: usize) -> Vec<f32> {
    dispatch(isa, FmaChains { iterations })
}

/// Plain twin of [`fma_peak_with`] for `lanes` lanes: the same chains one element at a time.
pub fn fma_peak_reference(lanes: usize, iterations: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(ACCUMULATORS * lanes);
    for chain in 0..ACCUMULATORS {
        for lane in 0..lanes {
            let mut acc = start(chain, lane);
            for _ in 0..iterations {
                acc = acc.mul_add(MULTIPLIER, ADDEND);
            }
            out.push(acc);
        }
    }
    out
}

struct FmaChains {
    iterations: usize,
}

impl SimdOp for FmaChains {
    type Output = Vec<f32>;

    #[inline(always)]
    unsafe fn run<S: Simd>(self) -> Vec<f32> {
        let lanes = S::LANES;
        let mut acc = [S::splat(0.0); ACCUMULATORS];
        for (chain, acc) in acc.iter_mut().enumerate() {
            let first: Vec<f32> = (0..lanes).map(|lane| start(chain, lane)).collect();
            *acc = S::load(first.as_ptr());
        }
        let (multiplier, addend) = (S::splat(MULTIPLIER), S::splat(ADDEND));
        for _ in 0..self.iterations {
            for acc in &mut acc {
                *acc = S::fma(*acc, multiplier, addend);
            }
        }
        let mut out = vec![0.0; ACCUMULATORS * lanes];
        for (chain, &acc) in acc.iter().enumerate() {
            S::store(out.as_mut_ptr().add(chain * lanes), acc);
        }
        out
    }
}
