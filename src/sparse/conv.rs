//! Submanifold sparse convolution (spconv `SubMConv3d`, trellis.md §3.2): output sites equal input
//! sites and `y_p = b + Σ_δ W_δ x_{p+δ}` over the active neighbours `p + δ`, `δ ∈ {-r..r}^3`.
//!
//! Shapes: features `x: [N, C_in]`, weight `[k^3, C_in, C_out]` (one `C_in x C_out` matrix per offset of
//! the kernel map's order, x-major), bias `[C_out]`, output `[N, C_out]` on the same coordinate set.
//!
//! Forward: one [`gathered_conv`] call over all taps, the centre first (its identity pairing is one plain
//! GEMM per block of output rows), then every other offset (gather -> GEMM -> scatter-add); then the bias.
//! Backward (the same map, transposed by mirroring the offset):
//! `dX = dY W_cᵀ + Σ_δ scatter(gather(dY) W_δᵀ)` (again one [`gathered_conv`], over `W_δᵀ` views),
//! `dW_δ = gather(X)ᵀ gather(dY)` (offsets in parallel, pair chunks in order), `db = Σ_rows dY`.
//! Every sum runs in a fixed order over fixed chunks, so results are bit-identical for any thread count.

use std::sync::Arc;

use rayon::prelude::*;
use rigel_kernels::gathered::{gathered_conv, Tap};
use rigel_kernels::gemm::{sgemm, Accum, MatMut, MatRef};
use rigel_kernels::Par;

use super::kernel_map::KernelMap;
use super::{bias_grad, shape_err, Result, SparseTensor};
use crate::nn::{BuildResult, Init, Param, VarBuilder};
use crate::tensor::autograd::CustomBackward;
use crate::tensor::Tensor;

/// Pairs per gathered block in the weight gradient: its gathered copies (at most 2 x 256 KiB at 128
/// channels) are reused from L2 for every block, never freshly faulted-in pages.
const WEIGHT_GRAD_CHUNK: usize = 512;

/// Submanifold convolution of `x` by `weight: [k^3, C_in, C_out]` (`k` odd) and an optional bias; the
/// kernel map comes from (and is cached on) `x`'s coordinate set.
pub fn submanifold_conv(x: &SparseTensor, weight: &Tensor, bias: Option<&Tensor>) -> Result<SparseTensor> {
    let taps = weight.shape().first().copied().unwrap_or(0);
    let kernel = (1..=super::kernel_map::MAX_KERNEL).step_by(2).find(|k| k * k * k == taps);
    let (Some(kernel), 3) = (kernel, weight.rank()) else {
        return shape_err(
            "submanifold_conv",
            format!("weight {:?} is not [k^3, C_in, C_out]", weight.shape()),
        );
    };
    let (c_in, c_out) = (weight.shape()[1], weight.shape()[2]);
    if x.channels() != c_in || c_in == 0 || c_out == 0 {
        return shape_err(
            "submanifold_conv",
            format!("features {:?} for weight {:?}", x.feats().shape(), weight.shape()),
        );
    }
    if let Some(b) = bias {
        if b.shape() != [c_out] {
            return shape_err(
                "submanifold_conv",
                format!("bias {:?} for {c_out} output channels", b.shape()),
            );
        }
    }
    let map = x.coord_set().kernel_map(kernel)?;
    let n = x.len();
    let xv = x.feats().values();
    let wv = weight.values();
    let mut y = vec![0.0f32; n * c_out];
    let taps = conv_taps(&map, &wv, c_in, c_out, false);
    gathered_conv(&xv, c_in, &taps, c_out, &mut y, Par::Rayon);
    if let Some(b) = bias {
        let bv = b.values();
        y.chunks_exact_mut(c_out).for_each(|row| row.iter_mut().zip(bv.iter()).for_each(|(v, b)| *v += b));
    }
    let mut inputs = vec![x.feats().clone(), weight.clone()];
    inputs.extend(bias.cloned());
    let out = Tensor::from_custom_op(y, &[n, c_out], SubmConvBackward { map }, inputs)?;
    x.with_feats(out)
}

/// Weight matrix of offset `o`.
fn tap(w: &[f32], o: usize, c_in: usize, c_out: usize) -> &[f32] {
    &w[o * c_in * c_out..][..c_in * c_out]
}

/// The layer's taps for [`gathered_conv`]: the centre (identity pairing) first, then every other offset
/// in map order. `transposed`: the input-gradient taps, `W_oᵀ` (a strided view, no copy) over the map's
/// transposed pairs.
fn conv_taps<'a>(
    map: &'a KernelMap,
    w: &'a [f32],
    c_in: usize,
    c_out: usize,
    transposed: bool,
) -> Vec<Tap<'a>> {
    let centre = map.centre();
    std::iter::once(centre)
        .chain((0..map.taps()).filter(|&o| o != centre))
        .map(|o| {
            let weight = MatRef::row_major(tap(w, o, c_in, c_out), c_in, c_out);
            let (weight, pairs) =
                if transposed { (weight.t(), map.transposed_pairs(o)) } else { (weight, map.pairs(o)) };
            Tap { weight, pairs: (o != centre).then_some(pairs) }
        })
        .collect()
}

/// `dX [N, C_in] = Σ_o scatter(gather(dY) W_oᵀ)` for weight `w: [k^3, C_in, C_out]` and output gradient
/// `grad: [N, C_out]` (the backward of [`submanifold_conv`] with respect to its features).
pub fn input_grad(map: &KernelMap, w: &[f32], c_in: usize, c_out: usize, grad: &[f32]) -> Vec<f32> {
    let mut dx = vec![0.0f32; grad.len() / c_out * c_in];
    let taps = conv_taps(map, w, c_in, c_out, true);
    gathered_conv(grad, c_out, &taps, c_in, &mut dx, Par::Rayon);
    dx
}

/// `dW_o [C_in, C_out] = gather(X)ᵀ gather(dY)` over offset `o`'s pairs, for features `x: [N, C_in]` and
/// output gradient `grad: [N, C_out]`; returns `[k^3, C_in, C_out]` (the weight backward of
/// [`submanifold_conv`]). Offsets run in parallel, each summing its pair chunks in order.
pub fn weight_grad(map: &KernelMap, x: &[f32], c_in: usize, grad: &[f32], c_out: usize) -> Vec<f32> {
    let (n, centre) = (x.len() / c_in, map.centre());
    let per_tap: Vec<Vec<f32>> = (0..map.taps())
        .into_par_iter()
        .map(|o| {
            let mut dw = vec![0.0f32; c_in * c_out];
            if o == centre {
                sgemm(
                    Accum::Replace,
                    MatRef::row_major(x, n, c_in).t(),
                    MatRef::row_major(grad, n, c_out),
                    MatMut::row_major(&mut dw, c_in, c_out),
                    Par::Seq,
                );
                return dw;
            }
            let mut xs = vec![0.0f32; WEIGHT_GRAD_CHUNK * c_in];
            let mut gs = vec![0.0f32; WEIGHT_GRAD_CHUNK * c_out];
            for chunk in map.pairs(o).chunks(WEIGHT_GRAD_CHUNK) {
                let rows = xs.chunks_exact_mut(c_in).zip(gs.chunks_exact_mut(c_out));
                for (&(i, out), (x_row, g_row)) in chunk.iter().zip(rows) {
                    x_row.copy_from_slice(&x[i as usize * c_in..][..c_in]);
                    g_row.copy_from_slice(&grad[out as usize * c_out..][..c_out]);
                }
                let (xs, gs) = (&xs[..chunk.len() * c_in], &gs[..chunk.len() * c_out]);
                sgemm(
                    Accum::Add,
                    MatRef::row_major(xs, chunk.len(), c_in).t(),
                    MatRef::row_major(gs, chunk.len(), c_out),
                    MatMut::row_major(&mut dw, c_in, c_out),
                    Par::Seq,
                );
            }
            dw
        })
        .collect();
    per_tap.concat()
}

struct SubmConvBackward {
    map: Arc<KernelMap>,
}

impl CustomBackward for SubmConvBackward {
    fn backward(&self, inputs: &[Tensor], grad: &Tensor) -> crate::tensor::Result<Vec<Option<Tensor>>> {
        let (x, weight) = (&inputs[0], &inputs[1]);
        let (n, c_in, c_out) = (x.shape()[0], weight.shape()[1], weight.shape()[2]);
        let map = &self.map;
        let (xv, wv, gv) = (x.values(), weight.values(), grad.values());
        let mut grads = Vec::with_capacity(inputs.len());

        grads.push(x.tracks_grad().then(|| {
            let dx = input_grad(map, &wv, c_in, c_out, &gv);
            Tensor::from_vec(dx, &[n, c_in]).expect("dx has the input's shape")
        }));
        grads.push(weight.tracks_grad().then(|| {
            let dw = weight_grad(map, &xv, c_in, &gv, c_out);
            Tensor::from_vec(dw, weight.shape()).expect("dW has the weight's shape")
        }));
        if let Some(bias) = inputs.get(2) {
            grads.push(bias.tracks_grad().then(|| bias_grad(&gv, c_out)));
        }
        Ok(grads)
    }
}

/// A submanifold convolution layer (`SparseConv3d(in, out, k)` of TRELLIS with stride 1).
pub struct SparseConv3d {
    /// `[k^3, C_in, C_out]`.
    pub weight: Param,
    pub bias: Option<Param>,
}

impl SparseConv3d {
    /// Kaiming-uniform-like init (spconv's default: bound `1 / sqrt(fan_in)` for weight and bias).
    pub fn new(vb: &VarBuilder, c_in: usize, c_out: usize, kernel: usize) -> BuildResult<SparseConv3d> {
        let taps = kernel * kernel * kernel;
        let init = Init::Uniform { bound: 1.0 / ((c_in * taps).max(1) as f32).sqrt() };
        Ok(SparseConv3d {
            weight: vb.get("weight", &[taps, c_in, c_out], init)?,
            bias: Some(vb.get("bias", &[c_out], init)?),
        })
    }

    pub fn forward(&self, x: &SparseTensor) -> Result<SparseTensor> {
        let bias = self.bias.as_ref().map(Param::get);
        submanifold_conv(x, &self.weight.get(), bias.as_ref())
    }
}
