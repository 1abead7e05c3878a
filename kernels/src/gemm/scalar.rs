//! Portable micro-kernel (no explicit SIMD): 4 x 8 accumulators in a plain array.

use super::kernel::{store_block, CTile, MicroKernel};

pub(crate) struct ScalarKernel;

impl MicroKernel for ScalarKernel {
    const MR: usize = 4;
    const NR: usize = 8;
    const KC: usize = 256;
    const MC: usize = 128;
    const TUNED_L2: Option<usize> = None;
    const NC: usize = 4096;

    unsafe fn run(kc: usize, a: *const f32, b: *const f32, tile: CTile) {
        const MR: usize = ScalarKernel::MR;
        const NR: usize = ScalarKernel::NR;
        let mut acc = [0.0f32; MR * NR];
        for p in 0..kc {
            let a_col = std::slice::from_raw_parts(a.add(p * MR), MR);
            let b_row = std::slice::from_raw_parts(b.add(p * NR), NR);
            for i in 0..MR {
                for j in 0..NR {
                    acc[i * NR + j] = a_col[i].mul_add(b_row[j], acc[i * NR + j]);
                }
            }
        }
        store_block(&acc, NR, tile);
    }
}
