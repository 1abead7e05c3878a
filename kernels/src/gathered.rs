//! Gathered GEMM for sparse convolution: for each pair `(input row i, output row o)`,
//! `Y[o, :] += X[i, :] W`, with `X: [n_in, c_in]`, `W: [c_in, c_out]`, `Y: [n_out, c_out]`, row-major.
//!
//! Pairs are visited in order of output row (a stable sort when the caller's list is not already so),
//! then cut into chunks of about [`CHUNK_PAIRS`] pairs that never split an output row. Each chunk
//! multiplies its input rows by `W` (packed once) with the SGEMM micro-kernels, the gather happening
//! inside the A packing, and adds the product rows into `Y` in pair order. Chunks own disjoint output rows, so they run in
//! parallel, and every output row receives its contributions in the same order whatever the thread
//! count: bit-identical results.

use crate::gemm::{sgemm_gathered, Accum, MatMut, MatRef, PackedB};
use crate::isa::{self, Isa};
use crate::par::Par;
use rayon::prelude::*;

/// Target pairs per chunk: its packed 256 x 64 input block (64 KiB) and product stay in L2.
const CHUNK_PAIRS: usize = 256;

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

fn check(x: &[f32], c_in: usize, w: &[f32], c_out: usize, pairs: &[(u32, u32)], y: &[f32]) {
    assert_eq!(w.len(), c_in * c_out, "gathered gemm: weight is not c_in x c_out");
    assert!(c_in > 0 && x.len().is_multiple_of(c_in), "gathered gemm: input is not a whole number of rows");
    assert!(
        c_out > 0 && y.len().is_multiple_of(c_out),
        "gathered gemm: output is not a whole number of rows"
    );
    let (n_in, n_out) = (x.len() / c_in, y.len() / c_out);
    assert!(
        pairs.iter().all(|&(i, o)| (i as usize) < n_in && (o as usize) < n_out),
        "gathered gemm: a pair indexes past the input ({n_in} rows) or output ({n_out} rows)"
    );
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
    check(x, c_in, w, c_out, pairs, y);
    let sorted;
    let pairs = if pairs.is_sorted_by_key(|p| p.1) {
        pairs
    } else {
        let mut copy = pairs.to_vec();
        copy.sort_by_key(|p| p.1);
        sorted = copy;
        &sorted[..]
    };
    let mut chunks = Vec::new();
    let mut start = 0;
    while start < pairs.len() {
        let mut end = (start + CHUNK_PAIRS).min(pairs.len());
        while end < pairs.len() && pairs[end].1 == pairs[end - 1].1 {
            end += 1;
        }
        chunks.push(&pairs[start..end]);
        start = end;
    }
    let y_ptr = SharedRows(y.as_mut_ptr());
    let weight = PackedB::new(isa, MatRef::row_major(w, c_in, c_out));
    let run = |(rows, product): &mut (Vec<u32>, Vec<f32>), chunk: &&[(u32, u32)]| {
        rows.clear();
        rows.extend(chunk.iter().map(|&(i, _)| i));
        product.resize(rows.len() * c_out, 0.0);
        let out = MatMut::row_major(product, rows.len(), c_out);
        sgemm_gathered(Accum::Replace, x, c_in, rows, &weight, out, Par::Seq);
        for (r, &(_, o)) in chunk.iter().enumerate() {
            // SAFETY: output row `o` belongs to this chunk only; `check` bounded it.
            let dst = unsafe { std::slice::from_raw_parts_mut(y_ptr.row(o as usize * c_out), c_out) };
            dst.iter_mut().zip(&product[r * c_out..][..c_out]).for_each(|(d, p)| *d += p);
        }
    };
    match par {
        Par::Seq => {
            let mut buffers = (Vec::new(), Vec::new());
            chunks.iter().for_each(|chunk| run(&mut buffers, chunk));
        }
        Par::Rayon => chunks.par_iter().for_each_init(|| (Vec::new(), Vec::new()), run),
    }
}

/// Output rows shared by chunks that own disjoint rows.
#[derive(Clone, Copy)]
struct SharedRows(*mut f32);
// SAFETY: chunks never share an output row.
unsafe impl Send for SharedRows {}
unsafe impl Sync for SharedRows {}

impl SharedRows {
    /// # Safety
    /// `offset` starts a row inside `Y` owned by the caller.
    unsafe fn row(self, offset: usize) -> *mut f32 {
        self.0.add(offset)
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
    check(x, c_in, w, c_out, pairs, y);
    for &(i, o) in pairs {
        let src = &x[i as usize * c_in..][..c_in];
        for j in 0..c_out {
            let mut sum = 0.0f32;
            for (p, &xv) in src.iter().enumerate() {
                sum += xv * w[p * c_out + j];
            }
            y[o as usize * c_out + j] += sum;
        }
    }
}
