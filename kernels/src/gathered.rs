//! Gathered GEMM for sparse convolution, `X: [n_in, c_in]`, `Y: [n_out, c_out]`, row-major.
//!
//! - [`gathered_gemm`]: one weight `W: [c_in, c_out]` and a list of `(input row i, output row o)` pairs,
//!   `Y[o, :] += X[i, :] W` for every pair.
//! - [`gathered_conv`]: a whole convolution layer in one call, `Y[o] += Σ_t Σ_{(i, o) ∈ tap t} X[i] W_t`
//!   over many taps (kernel offsets), each with its weight view (any strides, so a backward pass passes
//!   `W_tᵀ` without a copy) and its pairs, or the identity pairing `i = o` (the centre tap).
//!
//! Work is split by OUTPUT rows: fixed blocks of consecutive output rows, each one task that runs every
//! tap in order for its rows (the "implicit GEMM" of a convolution over `K = taps * c_in`, without the
//! zero rows of absent neighbours). Per tap, the block's pairs (a contiguous range: pairs are sorted by
//! output row) go through the SGEMM micro-kernels in sub-chunks of at most `CHUNK_PAIRS`, the gather
//! happening inside the A packing; the product rows are then added into `Y` in pair order. A sub-chunk
//! whose outputs are consecutive distinct rows (dense regions, one-to-one maps) and an identity tap skip
//! that product buffer: their GEMM accumulates straight into `Y`. All weights are packed once per call.
//! The block's output rows (a few hundred KiB) stay in L2 across its taps.
//!
//! Determinism: every output element receives tap 0's contribution, then tap 1's, ..., each tap's pairs
//! in their (stable, output-sorted) order, and each product is one k-ordered dot product (added per KC
//! block when it goes straight into `Y`); the block split is fixed by the output size, so the bits do
//! not depend on the thread count.

use crate::gemm::{sgemm_gathered, sgemm_packed, Accum, MatMut, MatRef, PackedB};
use crate::isa::{self, Isa};
use crate::par::Par;
use rayon::prelude::*;

/// Largest gathered sub-GEMM: its packed `252 x 64` input block (63 KiB) and product stay in L2. A
/// multiple of every micro-kernel's MR (4, 6, 14), so no panel computes padding rows (256 left a 4-row
/// panel of 14).
const CHUNK_PAIRS: usize = 252;

/// Output rows per task: large enough that each tap's sub-GEMM has a few hundred rows, small enough
/// that the block's output rows stay in L2 and a layer has tasks for every thread.
const BLOCK_ROWS: usize = 2 * CHUNK_PAIRS;

/// Fewest output rows per task (below this, per-tap call overhead dominates).
const MIN_BLOCK_ROWS: usize = 64;

/// One tap of a gathered convolution.
#[derive(Clone, Copy, Debug)]
pub struct Tap<'a> {
    /// `c_in x c_out`, any strides.
    pub weight: MatRef<'a>,
    /// `(input row, output row)` pairs, or `None` for the identity pairing (`n_in == n_out`).
    pub pairs: Option<&'a [(u32, u32)]>,
}

/// `Y[o] += X[i] W` for every `(i, o)` in `pairs`, with the active instruction set.
pub fn gathered_gemm(
    x: &[f32],
    c_in: usize,
    w: &[f32],
    c_out: usize,
    pairs: &[(u32, u32)],
    y: &mut [f32],
    par: Par,
) {
    gathered_gemm_with(isa::active(), x, c_in, w, c_out, pairs, y, par)
}

/// [`gathered_gemm`] on an explicit instruction set.
#[allow(clippy::too_many_arguments)]
pub fn gathered_gemm_with(
    isa: Isa,
    x: &[f32],
    c_in: usize,
    w: &[f32],
    c_out: usize,
    pairs: &[(u32, u32)],
    y: &mut [f32],
    par: Par,
) {
    assert_eq!(w.len(), c_in * c_out, "gathered gemm: weight is not c_in x c_out");
    let tap = Tap { weight: MatRef::row_major(w, c_in, c_out), pairs: Some(pairs) };
    gathered_conv_with(isa, x, c_in, &[tap], c_out, y, par)
}

/// `Y[o] += Σ_t Σ_{(i, o) ∈ taps[t]} X[i] W_t` with the active instruction set.
pub fn gathered_conv(x: &[f32], c_in: usize, taps: &[Tap], c_out: usize, y: &mut [f32], par: Par) {
    gathered_conv_with(isa::active(), x, c_in, taps, c_out, y, par)
}

/// [`gathered_conv`] on an explicit instruction set.
pub fn gathered_conv_with(
    isa: Isa,
    x: &[f32],
    c_in: usize,
    taps: &[Tap],
    c_out: usize,
    y: &mut [f32],
    par: Par,
) {
    check(x, c_in, taps, c_out, y);
    let n_out = y.len() / c_out;
    // Pairs in output-row order (stable, so repeated outputs keep their order).
    let sorted: Vec<Option<Vec<(u32, u32)>>> = taps
        .iter()
        .map(|t| {
            t.pairs.filter(|p| !p.is_sorted_by_key(|q| q.1)).map(|p| {
                let mut copy = p.to_vec();
                copy.sort_by_key(|q| q.1);
                copy
            })
        })
        .collect();
    let pairs: Vec<Option<&[(u32, u32)]>> =
        taps.iter().zip(&sorted).map(|(t, s)| s.as_deref().or(t.pairs)).collect();
    let weights: Vec<PackedB> = taps.iter().map(|t| PackedB::new(isa, t.weight)).collect();

    let block_rows = n_out.div_ceil(16).clamp(MIN_BLOCK_ROWS, BLOCK_ROWS);
    let run = |buffers: &mut Buffers, (block, y_block): (usize, &mut [f32])| {
        let r0 = block * block_rows;
        let rows = y_block.len() / c_out;
        for (t, weight) in weights.iter().enumerate() {
            let Some(pairs) = pairs[t] else {
                let a = MatRef::row_major(&x[r0 * c_in..][..rows * c_in], rows, c_in);
                sgemm_packed(Accum::Add, a, weight, MatMut::row_major(y_block, rows, c_out), Par::Seq);
                continue;
            };
            let start = pairs.partition_point(|p| (p.1 as usize) < r0);
            let end = start + pairs[start..].partition_point(|p| (p.1 as usize) < r0 + rows);
            for chunk in pairs[start..end].chunks(CHUNK_PAIRS) {
                add_gathered_product(x, c_in, chunk, weight, r0, y_block, buffers);
            }
        }
    };
    match par {
        Par::Seq => {
            let mut buffers = Buffers::default();
            y.chunks_mut(block_rows * c_out).enumerate().for_each(|b| run(&mut buffers, b));
        }
        Par::Rayon => y.par_chunks_mut(block_rows * c_out).enumerate().for_each_init(Buffers::default, run),
    }
}

/// A task's reused scratch: the gathered input rows of a sub-chunk and its product.
#[derive(Default)]
struct Buffers {
    rows: Vec<u32>,
    product: Vec<f32>,
}

/// `y_block[o - r0] += X[i] W` for the pairs of `chunk` (output rows inside the block), in order.
fn add_gathered_product(
    x: &[f32],
    c_in: usize,
    chunk: &[(u32, u32)],
    weight: &PackedB,
    r0: usize,
    y_block: &mut [f32],
    buffers: &mut Buffers,
) {
    let c_out = weight.cols();
    let Buffers { rows, product } = buffers;
    rows.clear();
    rows.extend(chunk.iter().map(|&(i, _)| i));
    let first = chunk[0].1 as usize - r0;
    if chunk.iter().enumerate().all(|(k, &(_, o))| o as usize - r0 == first + k) {
        // Consecutive distinct output rows: accumulate straight into Y, as an identity tap does.
        let out = MatMut::row_major(&mut y_block[first * c_out..][..chunk.len() * c_out], chunk.len(), c_out);
        sgemm_gathered(Accum::Add, x, c_in, rows, weight, out, Par::Seq);
        return;
    }
    product.resize(chunk.len() * c_out, 0.0);
    let out = MatMut::row_major(product, chunk.len(), c_out);
    sgemm_gathered(Accum::Replace, x, c_in, rows, weight, out, Par::Seq);
    for (&(_, o), p) in chunk.iter().zip(product.chunks_exact(c_out)) {
        let dst = &mut y_block[(o as usize - r0) * c_out..][..c_out];
        dst.iter_mut().zip(p).for_each(|(d, p)| *d += p);
    }
}

fn check(x: &[f32], c_in: usize, taps: &[Tap], c_out: usize, y: &[f32]) {
    assert!(c_in > 0 && x.len().is_multiple_of(c_in), "gathered gemm: input is not a whole number of rows");
    assert!(
        c_out > 0 && y.len().is_multiple_of(c_out),
        "gathered gemm: output is not a whole number of rows"
    );
    let (n_in, n_out) = (x.len() / c_in, y.len() / c_out);
    for tap in taps {
        assert_eq!(
            (tap.weight.rows, tap.weight.cols),
            (c_in, c_out),
            "gathered gemm: weight is not c_in x c_out"
        );
        tap.weight.check_bounds();
        match tap.pairs {
            Some(pairs) => assert!(
                pairs.iter().all(|&(i, o)| (i as usize) < n_in && (o as usize) < n_out),
                "gathered gemm: a pair indexes past the input ({n_in} rows) or output ({n_out} rows)"
            ),
            None => assert_eq!(n_in, n_out, "gathered gemm: an identity tap needs as many inputs as outputs"),
        }
    }
}

/// Plain twin of [`gathered_gemm`]: pairs in the given order, each dot product in k order.
pub fn gathered_gemm_reference(
    x: &[f32],
    c_in: usize,
    w: &[f32],
    c_out: usize,
    pairs: &[(u32, u32)],
    y: &mut [f32],
) {
    assert_eq!(w.len(), c_in * c_out, "gathered gemm: weight is not c_in x c_out");
    let tap = Tap { weight: MatRef::row_major(w, c_in, c_out), pairs: Some(pairs) };
    gathered_conv_reference(x, c_in, &[tap], c_out, y)
}

/// Plain twin of [`gathered_conv`]: taps in order, each tap's pairs in the given order, each dot product
/// in k order.
pub fn gathered_conv_reference(x: &[f32], c_in: usize, taps: &[Tap], c_out: usize, y: &mut [f32]) {
    check(x, c_in, taps, c_out, y);
    let identity: Vec<(u32, u32)> = (0..y.len() / c_out).map(|r| (r as u32, r as u32)).collect();
    for tap in taps {
        for &(i, o) in tap.pairs.unwrap_or(&identity) {
            let src = &x[i as usize * c_in..][..c_in];
            for j in 0..c_out {
                let mut sum = 0.0f32;
                for (p, &xv) in src.iter().enumerate() {
                    sum += xv * tap.weight.at(p, j);
                }
                y[o as usize * c_out + j] += sum;
            }
        }
    }
}
