//! Dense 3D convolution for the sparse-structure VAE (trellis.md §4) on channels-last grids
//! `[B, X, Y, Z, C]`.
//!
//! - [`conv3d`]: kernel 3, padding 1, weight `[27, C_in, C_out]` (offsets x-major, like the sparse kernel
//!   map), bias `[C_out]`. Im2col-free: the input is copied once into a zero-padded grid
//!   `[B, X+2, Y+2, Z+2, C_in]`; in that flattened row space the neighbour `δ` of output row `j` is row
//!   `j + off(δ)` for every `j`, so each offset is ONE GEMM of all rows (`Y_pad[0..M] += X_pad[off..off+M]
//!   W_δ`), computing also pad rows that are dropped afterwards (~10% extra at 64^3). Backward: `dX_pad
//!   [off..off+M] += dY_pad W_δᵀ` (pad rows of `dY_pad` are zero) and `dW_δ = X_pad[off..off+M]ᵀ dY_pad`.
//! - [`conv3d_down2`]: kernel 2, stride 2 = space-to-depth then one matmul (weight `[8, C_in, C_out]`,
//!   child `(i, j, k)` z fastest).
//! - [`pixel_shuffle_3d`]: depth-to-space, channel `c' * 8 + (4i + 2j + k)` goes to child `(i, j, k)`
//!   (TRELLIS's view `(C', 2, 2, 2)`).
//! - [`channel_layer_norm`]: LayerNorm over channels at each voxel (`ChannelLayerNorm32`).
//!
//! Everything runs through the SGEMM kernels in a fixed order: results do not depend on the thread count.

use rayon::prelude::*;
use rigel_kernels::gemm::{sgemm, sgemm_packed, Accum, MatMut, MatRef, PackedB};
use rigel_kernels::Par;

use super::{bias_grad, shape_err, Result};
use crate::tensor::autograd::CustomBackward;
use crate::tensor::Tensor;

/// `[B, X, Y, Z, C]` dimensions of a channels-last grid.
fn grid_dims(op: &'static str, x: &Tensor) -> Result<[usize; 5]> {
    match x.shape() {
        &[b, gx, gy, gz, c] => Ok([b, gx, gy, gz, c]),
        s => shape_err(op, format!("input {s:?} is not [B, X, Y, Z, C]")),
    }
}

/// Padded-grid geometry of a kernel-3 convolution.
#[derive(Clone, Copy)]
struct Padded {
    dims: [usize; 5],
}

impl Padded {
    fn rows_per_item(&self) -> usize {
        let [_, x, y, z, _] = self.dims;
        (x + 2) * (y + 2) * (z + 2)
    }

    /// Row of padded coordinate `(b, x, y, z)`.
    fn row(&self, b: usize, x: usize, y: usize, z: usize) -> usize {
        let [_, _, gy, gz, _] = self.dims;
        b * self.rows_per_item() + (x * (gy + 2) + y) * (gz + 2) + z
    }

    /// Row distance of offset `o` (x-major over {0, 1, 2}^3 in padded coordinates).
    fn offset(&self, o: usize) -> usize {
        self.row(0, o / 9, o / 3 % 3, o % 3)
    }

    /// Output rows computed per offset: up to the last real voxel.
    fn computed_rows(&self) -> usize {
        let [b, x, y, z, _] = self.dims;
        self.row(b - 1, x - 1, y - 1, z - 1) + 1
    }

    /// Calls `f(dense_row, padded_row)` for every voxel, padded rows taken at offset `shift` (1 for the
    /// interior of the input grid, 0 for output rows).
    fn for_each_voxel(&self, shift: usize, mut f: impl FnMut(usize, usize)) {
        let [b, gx, gy, gz, _] = self.dims;
        let mut dense = 0;
        for bi in 0..b {
            for x in 0..gx {
                for y in 0..gy {
                    let start = self.row(bi, x + shift, y + shift, shift);
                    for z in 0..gz {
                        f(dense, start + z);
                        dense += 1;
                    }
                }
            }
        }
    }
}

/// Kernel-3, padding-1 convolution of `x: [B, X, Y, Z, C_in]` by `weight: [27, C_in, C_out]`.
pub fn conv3d(x: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
    let dims = grid_dims("conv3d", x)?;
    let c_in = dims[4];
    let (&[27, wc_in, c_out], true) = (weight.shape(), weight.rank() == 3) else {
        return shape_err("conv3d", format!("weight {:?} is not [27, C_in, C_out]", weight.shape()));
    };
    if wc_in != c_in || c_in == 0 || c_out == 0 || bias.is_some_and(|b| b.shape() != [c_out]) {
        return shape_err("conv3d", format!("input {:?}, weight {:?}", x.shape(), weight.shape()));
    }
    let mut out_shape = dims;
    out_shape[4] = c_out;
    if dims[..4].contains(&0) {
        return Ok(Tensor::zeros(&out_shape));
    }
    let pad = Padded { dims };
    let xp = pad_input(&pad, &x.values(), c_in);
    let m = pad.computed_rows();
    let mut yp = vec![0.0f32; m * c_out];
    let weights = packed_taps(&weight.values(), c_in, c_out, false);
    // Output row r takes input row r + off(δ) for every offset: all 27 products of a block of rows, so
    // the block's outputs stay in cache across its offsets.
    yp.par_chunks_mut(BLOCK_ROWS * c_out).enumerate().for_each(|(block, y_block)| {
        let (r0, rows) = (block * BLOCK_ROWS, y_block.len() / c_out);
        for (o, w) in weights.iter().enumerate() {
            let accum = if o == 0 { Accum::Replace } else { Accum::Add };
            let a = MatRef::row_major(&xp[(r0 + pad.offset(o)) * c_in..][..rows * c_in], rows, c_in);
            sgemm_packed(accum, a, w, MatMut::row_major(y_block, rows, c_out), Par::Seq);
        }
    });
    let mut y = vec![0.0f32; dims[..4].iter().product::<usize>() * c_out];
    let bv = bias.map(|b| b.values().into_owned());
    pad.for_each_voxel(0, |dense, row| {
        let dst = &mut y[dense * c_out..][..c_out];
        dst.copy_from_slice(&yp[row * c_out..][..c_out]);
        if let Some(b) = &bv {
            dst.iter_mut().zip(b).for_each(|(v, b)| *v += b);
        }
    });
    let mut inputs = vec![x.clone(), weight.clone()];
    inputs.extend(bias.cloned());
    Ok(Tensor::from_custom_op(y, &out_shape, Conv3dBackward { pad }, inputs)?)
}

/// Rows per parallel task of the blocked products (a block's output rows stay in L2 across the offsets).
const BLOCK_ROWS: usize = 1024;

/// The 27 weight matrices `W_δ` of `w: [27, C_in, C_out]` packed once for the GEMM kernels, or their
/// transposes `W_δᵀ` (the input gradient's).
fn packed_taps(w: &[f32], c_in: usize, c_out: usize, transposed: bool) -> Vec<PackedB> {
    let isa = rigel_kernels::isa::active();
    (0..27)
        .map(|o| {
            let w = MatRef::row_major(&w[o * c_in * c_out..][..c_in * c_out], c_in, c_out);
            PackedB::new(isa, if transposed { w.t() } else { w })
        })
        .collect()
}

/// `x` copied into the interior of a zero grid padded by one voxel on every side.
fn pad_input(pad: &Padded, x: &[f32], c: usize) -> Vec<f32> {
    let mut xp = vec![0.0f32; pad.dims[0] * pad.rows_per_item() * c];
    pad.for_each_voxel(1, |dense, row| xp[row * c..][..c].copy_from_slice(&x[dense * c..][..c]));
    xp
}

struct Conv3dBackward {
    pad: Padded,
}

impl CustomBackward for Conv3dBackward {
    fn backward(&self, inputs: &[Tensor], grad: &Tensor) -> crate::tensor::Result<Vec<Option<Tensor>>> {
        let (x, weight) = (&inputs[0], &inputs[1]);
        let pad = self.pad;
        let (c_in, c_out) = (weight.shape()[1], weight.shape()[2]);
        let m = pad.computed_rows();
        let gv = grad.values();
        let mut gp = vec![0.0f32; m * c_out];
        pad.for_each_voxel(0, |dense, row| {
            gp[row * c_out..][..c_out].copy_from_slice(&gv[dense * c_out..][..c_out])
        });
        let wv = weight.values();
        let mut grads = Vec::with_capacity(inputs.len());

        grads.push(x.tracks_grad().then(|| {
            let mut dxp = vec![0.0f32; pad.dims[0] * pad.rows_per_item() * c_in];
            let weights = packed_taps(&wv, c_in, c_out, true);
            // Input row s receives output row s - off(δ) of every offset (rows of `gp` past 0..m are
            // zero): per block of input rows, its 27 products in offset order.
            dxp.par_chunks_mut(BLOCK_ROWS * c_in).enumerate().for_each(|(block, dx_block)| {
                let (s0, rows) = (block * BLOCK_ROWS, dx_block.len() / c_in);
                for (o, w) in weights.iter().enumerate() {
                    let off = pad.offset(o);
                    let (first, last) = (s0.max(off), (s0 + rows).min(off + m));
                    if first >= last {
                        continue;
                    }
                    let a = MatRef::row_major(
                        &gp[(first - off) * c_out..][..(last - first) * c_out],
                        last - first,
                        c_out,
                    );
                    let dst = &mut dx_block[(first - s0) * c_in..][..(last - first) * c_in];
                    sgemm_packed(Accum::Add, a, w, MatMut::row_major(dst, last - first, c_in), Par::Seq);
                }
            });
            let mut dx = vec![0.0f32; x.numel()];
            pad.for_each_voxel(1, |dense, row| {
                dx[dense * c_in..][..c_in].copy_from_slice(&dxp[row * c_in..][..c_in])
            });
            Tensor::from_vec(dx, x.shape()).expect("dx has the input's shape")
        }));

        grads.push(weight.tracks_grad().then(|| {
            let xp = pad_input(&pad, &x.values(), c_in);
            let per_tap: Vec<Vec<f32>> = (0..27)
                .into_par_iter()
                .map(|o| {
                    let mut dw = vec![0.0f32; c_in * c_out];
                    let a = MatRef::row_major(&xp[pad.offset(o) * c_in..][..m * c_in], m, c_in).t();
                    let dst = MatMut::row_major(&mut dw, c_in, c_out);
                    sgemm(Accum::Replace, a, MatRef::row_major(&gp, m, c_out), dst, Par::Seq);
                    dw
                })
                .collect();
            Tensor::from_vec(per_tap.concat(), weight.shape()).expect("dW has the weight's shape")
        }));

        if let Some(bias) = inputs.get(2) {
            grads.push(bias.tracks_grad().then(|| bias_grad(&gv, c_out)));
        }
        Ok(grads)
    }
}

/// Kernel-2, stride-2 convolution of `x: [B, X, Y, Z, C_in]` (even X, Y, Z) by `weight: [8, C_in, C_out]`.
pub fn conv3d_down2(x: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
    let [b, gx, gy, gz, c_in] = grid_dims("conv3d_down2", x)?;
    let c_out = weight.shape().get(2).copied().unwrap_or(0);
    if weight.shape() != [8, c_in, c_out] || [gx, gy, gz].iter().any(|d| d % 2 == 1) {
        return shape_err("conv3d_down2", format!("input {:?}, weight {:?}", x.shape(), weight.shape()));
    }
    let (hx, hy, hz) = (gx / 2, gy / 2, gz / 2);
    let blocks = x
        .reshape(&[b, hx, 2, hy, 2, hz, 2, c_in])?
        .permute(&[0, 1, 3, 5, 2, 4, 6, 7])?
        .reshape(&[b * hx * hy * hz, 8 * c_in])?;
    let y = blocks.matmul(&weight.reshape(&[8 * c_in, c_out])?)?;
    let y = match bias {
        Some(bias) => y.add(bias)?,
        None => y,
    };
    Ok(y.reshape(&[b, hx, hy, hz, c_out])?)
}

/// Depth-to-space: `[B, X, Y, Z, 8C] -> [B, 2X, 2Y, 2Z, C]`.
pub fn pixel_shuffle_3d(x: &Tensor) -> Result<Tensor> {
    let [b, gx, gy, gz, c8] = grid_dims("pixel_shuffle_3d", x)?;
    if c8 % 8 != 0 {
        return shape_err("pixel_shuffle_3d", format!("{c8} channels are not a multiple of 8"));
    }
    let c = c8 / 8;
    Ok(x.reshape(&[b, gx, gy, gz, c, 2, 2, 2])?.permute(&[0, 1, 5, 2, 6, 3, 7, 4])?.reshape(&[
        b,
        2 * gx,
        2 * gy,
        2 * gz,
        c,
    ])?)
}

/// LayerNorm over the channels of each voxel of a channels-last grid.
pub fn channel_layer_norm(
    x: &Tensor,
    gamma: Option<&Tensor>,
    beta: Option<&Tensor>,
    eps: f32,
) -> Result<Tensor> {
    grid_dims("channel_layer_norm", x)?;
    Ok(x.layer_norm(gamma, beta, eps)?)
}
