//! Forward passes of every tensor op. Primitive ops record one [`Op`] node; composite ops (mean, var,
//! RMS norm, group norm, losses, dropout, softmax over a non-last axis) are built from primitives and
//! get their gradients for free.
//!
//! Elementwise work goes to `rigel_kernels::elementwise` as slices with strides: this layer computes the
//! broadcast shape and the operands' strides (an expanded view has stride 0 where it repeats), the
//! kernels read through them without materialising a copy, and sums over an axis set become sums over
//! merged runs of axes.

use rigel_kernels::attention::{attention_forward, AttentionShape};
use rigel_kernels::elementwise::{self, Binary, Strided};
use rigel_kernels::gemm::{sgemm, Accum, MatMut, MatRef};
use rigel_kernels::{norm, pool, softmax, Par};

use super::autograd::{Node, Op};
use super::{layout, shape_err, IndexTensor, Result, Tensor, TensorError};
use crate::rng::Rng;
use std::sync::Arc;

/// Elementwise one-input ops: the kernels' enum, whose scalar `reference` and `derivative_reference`
/// are the plain definitions.
pub use rigel_kernels::elementwise::Unary as UnaryOp;

/// Geometry of a fused attention call on `q: [Lq, H, D]`, `k: [Lk, H, D]`, `v: [Lk, H, Dv]`.
/// Offsets (length `segments + 1`, from 0) split tokens into block-diagonal segments; see
/// `rigel_kernels::attention` for the causal rule (suffix-aligned, so a KV-cache step sees all keys).
#[derive(Clone, Debug, PartialEq)]
pub struct AttentionSpec {
    pub q_offsets: Vec<usize>,
    pub kv_offsets: Vec<usize>,
    pub causal: bool,
    /// `None` means `1 / sqrt(D)`.
    pub scale: Option<f32>,
}

impl AttentionSpec {
    /// One segment of `q_len` queries over `kv_len` keys.
    pub fn single(q_len: usize, kv_len: usize, causal: bool) -> Self {
        AttentionSpec { q_offsets: vec![0, q_len], kv_offsets: vec![0, kv_len], causal, scale: None }
    }

    /// `batch` equal segments (a dense batch flattened to tokens).
    pub fn batched(batch: usize, q_len: usize, kv_len: usize, causal: bool) -> Self {
        AttentionSpec {
            q_offsets: (0..=batch).map(|b| b * q_len).collect(),
            kv_offsets: (0..=batch).map(|b| b * kv_len).collect(),
            causal,
            scale: None,
        }
    }

    pub(crate) fn kernel_shape(&self, heads: usize, head_dim: usize, value_dim: usize) -> AttentionShape<'_> {
        AttentionShape {
            heads,
            head_dim,
            value_dim,
            q_offsets: &self.q_offsets,
            kv_offsets: &self.kv_offsets,
            causal: self.causal,
            scale: self.scale.unwrap_or(1.0 / (head_dim as f32).sqrt()),
        }
    }

    fn check(&self, q_len: usize, kv_len: usize) -> Result<()> {
        let valid = |o: &[usize], len: usize| {
            o.first() == Some(&0) && o.last() == Some(&len) && o.windows(2).all(|w| w[0] <= w[1])
        };
        if self.q_offsets.len() != self.kv_offsets.len()
            || !valid(&self.q_offsets, q_len)
            || !valid(&self.kv_offsets, kv_len)
        {
            return shape_err(
                "attention",
                format!(
                    "offsets {:?} / {:?} do not split {q_len} queries / {kv_len} keys",
                    self.q_offsets, self.kv_offsets
                ),
            );
        }
        Ok(())
    }
}

/// `(outer, size, inner)` of an axis: the tensor as `[outer, size, inner]` in row-major order.
pub(crate) fn split_at_axis(shape: &[usize], axis: usize) -> (usize, usize, usize) {
    (shape[..axis].iter().product(), shape[axis], shape[axis + 1..].iter().product())
}

impl Tensor {
    /// Wraps a freshly computed contiguous output and records `op` if any input tracks gradients.
    pub(crate) fn record(data: Vec<f32>, shape: Vec<usize>, op: Op, inputs: Vec<Tensor>) -> Tensor {
        Tensor::from_parts(data, shape).with_node(op, inputs)
    }

    fn with_node(mut self, op: Op, inputs: Vec<Tensor>) -> Tensor {
        if super::is_grad_enabled() && inputs.iter().any(Tensor::tracks_grad) {
            self.node = Some(Node::op(op, inputs));
        }
        self
    }

    /// The view as the kernels read it.
    pub(crate) fn strided(&self) -> Strided<'_> {
        Strided { data: &self.data, offset: self.offset, strides: &self.strides }
    }

    /// The elements in row-major order as a new vector (a strided, transposing or broadcasting copy).
    pub(crate) fn gather_contiguous(&self) -> Vec<f32> {
        let mut out = pool::take(self.numel());
        elementwise::copy_strided(&self.shape, self.strided(), &mut out, Par::Rayon);
        out
    }

    fn view(&self, shape: Vec<usize>, strides: Vec<usize>, offset: usize, op: Op) -> Tensor {
        let t = Tensor { data: Arc::clone(&self.data), shape, strides, offset, node: None };
        t.with_node(op, vec![self.clone()])
    }

    // ---------------------------------------------------------------- views

    /// Same elements in a new shape; a view when the layout is contiguous, otherwise a copy.
    pub fn reshape(&self, shape: &[usize]) -> Result<Tensor> {
        if shape.iter().product::<usize>() != self.numel() {
            return shape_err("reshape", format!("{:?} to {shape:?}", self.shape));
        }
        let (data, offset) = if self.is_contiguous() {
            (Arc::clone(&self.data), self.offset)
        } else {
            (Arc::new(super::Storage(self.to_vec())), 0)
        };
        let t = Tensor {
            data,
            shape: shape.to_vec(),
            strides: layout::contiguous_strides(shape),
            offset,
            node: None,
        };
        Ok(t.with_node(Op::Reshape, vec![self.clone()]))
    }

    /// Flattens everything into one axis.
    pub fn flatten(&self) -> Result<Tensor> {
        self.reshape(&[self.numel()])
    }

    /// Reorders axes: output axis `i` is input axis `perm[i]`.
    pub fn permute(&self, perm: &[usize]) -> Result<Tensor> {
        let mut seen = vec![false; self.rank()];
        if perm.len() != self.rank()
            || perm.iter().any(|&p| p >= self.rank() || std::mem::replace(&mut seen[p], true))
        {
            return shape_err("permute", format!("{perm:?} is not a permutation of {} axes", self.rank()));
        }
        let shape = perm.iter().map(|&p| self.shape[p]).collect();
        let strides = perm.iter().map(|&p| self.strides[p]).collect();
        Ok(self.view(shape, strides, self.offset, Op::Permute(perm.to_vec())))
    }

    /// Swaps two axes (negative axes count from the end).
    pub fn transpose(&self, a: isize, b: isize) -> Result<Tensor> {
        let (a, b) = (self.axis(a)?, self.axis(b)?);
        let mut perm: Vec<usize> = (0..self.rank()).collect();
        perm.swap(a, b);
        self.permute(&perm)
    }

    /// Swaps the last two axes (a matrix transpose, no copy).
    pub fn t(&self) -> Result<Tensor> {
        self.transpose(-2, -1)
    }

    /// `len` entries of `axis` starting at `start` (a view).
    pub fn narrow(&self, axis: isize, start: usize, len: usize) -> Result<Tensor> {
        let a = self.axis(axis)?;
        if start + len > self.shape[a] {
            return shape_err("narrow", format!("{start}..{} of axis {a} in {:?}", start + len, self.shape));
        }
        let mut shape = self.shape.clone();
        shape[a] = len;
        let offset = self.offset + start * self.strides[a];
        Ok(self.view(shape, self.strides.clone(), offset, Op::Narrow { axis: a, start }))
    }

    /// Splits `axis` into consecutive pieces of the given sizes (views).
    pub fn split(&self, axis: isize, sizes: &[usize]) -> Result<Vec<Tensor>> {
        let a = self.axis(axis)?;
        if sizes.iter().sum::<usize>() != self.shape[a] {
            return shape_err(
                "split",
                format!("sizes {sizes:?} do not add up to axis {a} of {:?}", self.shape),
            );
        }
        let mut start = 0;
        sizes
            .iter()
            .map(|&len| {
                let piece = self.narrow(a as isize, start, len);
                start += len;
                piece
            })
            .collect()
    }

    /// Splits `axis` into `n` equal pieces.
    pub fn chunk(&self, n: usize, axis: isize) -> Result<Vec<Tensor>> {
        let size = self.dim(axis)?;
        if n == 0 || !size.is_multiple_of(n) {
            return shape_err("chunk", format!("axis of size {size} into {n} equal pieces"));
        }
        self.split(axis, &vec![size / n; n])
    }

    /// Broadcasts to `shape` (numpy rules) as a view with zero strides on repeated axes.
    pub fn expand(&self, shape: &[usize]) -> Result<Tensor> {
        if shape == self.shape.as_slice() {
            return Ok(self.clone());
        }
        let lead = shape.len().checked_sub(self.rank());
        let fail = || shape_err("expand", format!("{:?} does not broadcast to {shape:?}", self.shape));
        let Some(lead) = lead else { return fail() };
        let mut strides = vec![0; shape.len()];
        for (i, &d) in shape.iter().enumerate().skip(lead) {
            let (own, stride) = (self.shape[i - lead], self.strides[i - lead]);
            strides[i] = match own {
                _ if own == d => stride,
                1 => 0,
                _ => return fail(),
            };
        }
        Ok(self.view(shape.to_vec(), strides, self.offset, Op::Expand))
    }

    /// A row-major copy (or `self` when already contiguous).
    pub fn contiguous(&self) -> Tensor {
        if self.is_contiguous() {
            return self.clone();
        }
        Tensor::record(self.gather_contiguous(), self.shape.clone(), Op::Contiguous, vec![self.clone()])
    }

    /// Inserts an axis of size 1 at `axis` (0..=rank).
    pub fn unsqueeze(&self, axis: usize) -> Result<Tensor> {
        if axis > self.rank() {
            return shape_err("unsqueeze", format!("axis {axis} for rank {}", self.rank()));
        }
        let mut shape = self.shape.clone();
        shape.insert(axis, 1);
        self.reshape(&shape)
    }

    /// Removes an axis of size 1.
    pub fn squeeze(&self, axis: isize) -> Result<Tensor> {
        let a = self.axis(axis)?;
        if self.shape[a] != 1 {
            return shape_err("squeeze", format!("axis {a} of {:?} is not 1", self.shape));
        }
        let mut shape = self.shape.clone();
        shape.remove(a);
        self.reshape(&shape)
    }

    // ---------------------------------------------------------------- elementwise

    fn broadcast_pair(&self, other: &Tensor, op: &'static str) -> Result<(Tensor, Tensor)> {
        let Some(shape) = layout::broadcast_shape(&self.shape, &other.shape) else {
            return shape_err(op, format!("shapes {:?} and {:?} do not broadcast", self.shape, other.shape));
        };
        Ok((self.expand(&shape)?, other.expand(&shape)?))
    }

    /// `op(self, other)` over the broadcast shape, both read through their (broadcast) strides.
    fn binary(&self, other: &Tensor, op: Op, kernel: Binary, name: &'static str) -> Result<Tensor> {
        let (a, b) = self.broadcast_pair(other, name)?;
        let mut data = pool::take(a.numel());
        elementwise::binary(kernel, &a.shape, a.strided(), b.strided(), &mut data, Par::Rayon);
        Ok(Tensor::record(data, a.shape.clone(), op, vec![a, b]))
    }

    pub fn add(&self, other: &Tensor) -> Result<Tensor> {
        self.binary(other, Op::Add, Binary::Add, "add")
    }

    pub fn sub(&self, other: &Tensor) -> Result<Tensor> {
        self.binary(other, Op::Sub, Binary::Sub, "sub")
    }

    pub fn mul(&self, other: &Tensor) -> Result<Tensor> {
        self.binary(other, Op::Mul, Binary::Mul, "mul")
    }

    pub fn div(&self, other: &Tensor) -> Result<Tensor> {
        self.binary(other, Op::Div, Binary::Div, "div")
    }

    /// `cond != 0 ? on_true : on_false`, all three broadcast together; `cond` gets no gradient.
    pub fn where_cond(cond: &Tensor, on_true: &Tensor, on_false: &Tensor) -> Result<Tensor> {
        let (a, b) = on_true.broadcast_pair(on_false, "where")?;
        let Some(shape) = layout::broadcast_shape(&cond.shape, &a.shape) else {
            return shape_err(
                "where",
                format!("condition {:?} does not broadcast to {:?}", cond.shape, a.shape),
            );
        };
        let (a, b) = (a.expand(&shape)?, b.expand(&shape)?);
        let mask: Vec<bool> = cond.expand(&shape)?.values().iter().map(|&c| c != 0.0).collect();
        let data = mask
            .iter()
            .zip(a.values().iter().zip(b.values().iter()))
            .map(|(&m, (&x, &y))| if m { x } else { y })
            .collect();
        Ok(Tensor::record(data, shape, Op::Where { mask }, vec![a, b]))
    }

    /// `op` elementwise; the node keeps the output when the derivative is read from it (exp, sqrt,
    /// rsqrt, sigmoid, tanh), so the backward evaluates no transcendental function again.
    pub fn unary(&self, op: UnaryOp) -> Tensor {
        let x = self.values();
        let mut data = pool::take(x.len());
        elementwise::unary(op, &x, &mut data, Par::Rayon);
        let out = Tensor::from_parts(data, self.shape.clone());
        let saved = op.backward_uses_output().then(|| out.clone());
        out.with_node(Op::Unary { op, out: saved }, vec![self.clone()])
    }

    /// `op(self + bias)` for `bias: [C]` along the last axis of `self: [.., C]`: a layer's bias and
    /// activation in one pass, forward and backward (the pre-activation is formed again in registers,
    /// never stored); the same values as `self.add(bias)?.unary(op)`.
    pub fn add_bias_unary(&self, bias: &Tensor, op: UnaryOp) -> Result<Tensor> {
        let cols = self.shape.last().copied().unwrap_or(0);
        if cols == 0 || bias.shape != [cols] {
            return shape_err(
                "add_bias_unary",
                format!("bias {:?} for rows of {:?}", bias.shape, self.shape),
            );
        }
        let (x, b) = (self.values(), bias.values());
        let mut data = pool::take(x.len());
        elementwise::bias_unary(op, &x, &b, &mut data, Par::Rayon);
        let out = Tensor::from_parts(data, self.shape.clone());
        let saved = op.backward_uses_output().then(|| out.clone());
        Ok(out.with_node(Op::BiasUnary { op, out: saved }, vec![self.clone(), bias.clone()]))
    }

    pub fn neg(&self) -> Tensor {
        self.unary(UnaryOp::Neg)
    }
    pub fn exp(&self) -> Tensor {
        self.unary(UnaryOp::Exp)
    }
    pub fn log(&self) -> Tensor {
        self.unary(UnaryOp::Log)
    }
    pub fn sqrt(&self) -> Tensor {
        self.unary(UnaryOp::Sqrt)
    }
    pub fn rsqrt(&self) -> Tensor {
        self.unary(UnaryOp::Rsqrt)
    }
    pub fn abs(&self) -> Tensor {
        self.unary(UnaryOp::Abs)
    }
    pub fn sigmoid(&self) -> Tensor {
        self.unary(UnaryOp::Sigmoid)
    }
    pub fn tanh(&self) -> Tensor {
        self.unary(UnaryOp::Tanh)
    }
    pub fn relu(&self) -> Tensor {
        self.unary(UnaryOp::Relu)
    }
    pub fn gelu(&self) -> Tensor {
        self.unary(UnaryOp::GeluErf)
    }
    pub fn gelu_tanh(&self) -> Tensor {
        self.unary(UnaryOp::GeluTanh)
    }
    pub fn silu(&self) -> Tensor {
        self.unary(UnaryOp::Silu)
    }
    pub fn powf(&self, p: f32) -> Tensor {
        self.unary(UnaryOp::Powf(p))
    }
    pub fn clamp(&self, lo: f32, hi: f32) -> Tensor {
        self.unary(UnaryOp::Clamp(lo, hi))
    }
    pub fn scale(&self, mul: f32) -> Tensor {
        self.unary(UnaryOp::Affine { mul, add: 0.0 })
    }
    pub fn add_scalar(&self, add: f32) -> Tensor {
        self.unary(UnaryOp::Affine { mul: 1.0, add })
    }
    /// `mul * x + add`.
    pub fn affine(&self, mul: f32, add: f32) -> Tensor {
        self.unary(UnaryOp::Affine { mul, add })
    }

    // ---------------------------------------------------------------- reductions

    fn axes(&self, axes: &[isize]) -> Result<Vec<usize>> {
        let mut out: Vec<usize> = axes.iter().map(|&a| self.axis(a)).collect::<Result<_>>()?;
        out.sort_unstable();
        out.dedup();
        Ok(out)
    }

    fn drop_axes(&self, kept: Tensor, axes: &[usize], keepdim: bool) -> Result<Tensor> {
        if keepdim {
            return Ok(kept);
        }
        let shape: Vec<usize> =
            self.shape.iter().enumerate().filter(|(i, _)| !axes.contains(i)).map(|(_, &d)| d).collect();
        kept.reshape(&shape)
    }

    /// Sum over `axes` (the kernels' blocked order: deterministic whatever the thread count).
    pub fn sum_axes(&self, axes: &[isize], keepdim: bool) -> Result<Tensor> {
        let axes = self.axes(axes)?;
        let mut out_shape = self.shape.clone();
        axes.iter().for_each(|&a| out_shape[a] = 1);
        let data = sum_over_axes(&self.values(), &self.shape, &axes);
        let kept = Tensor::record(data, out_shape, Op::Sum, vec![self.clone()]);
        self.drop_axes(kept, &axes, keepdim)
    }

    pub fn sum(&self, axis: isize, keepdim: bool) -> Result<Tensor> {
        self.sum_axes(&[axis], keepdim)
    }

    /// Sum of every element, as a 0-d tensor.
    pub fn sum_all(&self) -> Tensor {
        let axes: Vec<isize> = (0..self.rank() as isize).collect();
        self.sum_axes(&axes, false).expect("all axes are valid")
    }

    pub fn mean_axes(&self, axes: &[isize], keepdim: bool) -> Result<Tensor> {
        let count: usize = self.axes(axes)?.iter().map(|&a| self.shape[a]).product();
        Ok(self.sum_axes(axes, keepdim)?.scale(1.0 / count.max(1) as f32))
    }

    pub fn mean(&self, axis: isize, keepdim: bool) -> Result<Tensor> {
        self.mean_axes(&[axis], keepdim)
    }

    pub fn mean_all(&self) -> Tensor {
        self.sum_all().scale(1.0 / self.numel().max(1) as f32)
    }

    /// Biased variance over `axis`.
    pub fn var(&self, axis: isize, keepdim: bool) -> Result<Tensor> {
        let centred = self.sub(&self.mean(axis, true)?)?;
        centred.mul(&centred)?.mean(axis, keepdim)
    }

    /// Index of the largest (`max = true`) or smallest entry along `axis`, first one on ties;
    /// NaN counts as largest so it is never hidden.
    fn arg_extremum(&self, axis: usize, max: bool) -> Vec<usize> {
        let (outer, size, inner) = split_at_axis(&self.shape, axis);
        let values = self.values();
        let mut best = vec![0usize; outer * inner];
        for o in 0..outer {
            for i in 0..inner {
                let at = |j: usize| values[(o * size + j) * inner + i];
                let mut b = 0;
                for j in 1..size {
                    let (v, w) = (at(j), at(b));
                    let better = if max {
                        v > w || (v.is_nan() && !w.is_nan())
                    } else {
                        v < w || (v.is_nan() && !w.is_nan())
                    };
                    if better {
                        b = j;
                    }
                }
                best[o * inner + i] = b;
            }
        }
        best
    }

    fn extremum(&self, axis: isize, keepdim: bool, max: bool) -> Result<Tensor> {
        let a = self.axis(axis)?;
        if self.shape[a] == 0 {
            return shape_err(if max { "max" } else { "min" }, "reduction over an empty axis");
        }
        let arg = self.arg_extremum(a, max);
        let (_, size, inner) = split_at_axis(&self.shape, a);
        let values = self.values();
        let data = arg
            .iter()
            .enumerate()
            .map(|(p, &j)| values[((p / inner) * size + j) * inner + p % inner])
            .collect();
        let mut shape = self.shape.clone();
        shape[a] = 1;
        let kept = Tensor::record(data, shape, Op::Extremum { axis: a, arg }, vec![self.clone()]);
        self.drop_axes(kept, &[a], keepdim)
    }

    pub fn max(&self, axis: isize, keepdim: bool) -> Result<Tensor> {
        self.extremum(axis, keepdim, true)
    }

    pub fn min(&self, axis: isize, keepdim: bool) -> Result<Tensor> {
        self.extremum(axis, keepdim, false)
    }

    /// Indices of the maxima along `axis` (the axis removed from the shape).
    pub fn argmax(&self, axis: isize) -> Result<IndexTensor> {
        let a = self.axis(axis)?;
        let mut shape = self.shape.clone();
        shape.remove(a);
        IndexTensor::new(self.arg_extremum(a, true), &shape)
    }

    pub fn argmin(&self, axis: isize) -> Result<IndexTensor> {
        let a = self.axis(axis)?;
        let mut shape = self.shape.clone();
        shape.remove(a);
        IndexTensor::new(self.arg_extremum(a, false), &shape)
    }

    // ---------------------------------------------------------------- matmul

    /// `[.., m, k] x [.., k, n] -> [.., m, n]` with broadcast batch axes; strided views (transposes)
    /// go to the GEMM kernel as strides, without copies.
    pub fn matmul(&self, other: &Tensor) -> Result<Tensor> {
        let fail = || shape_err("matmul", format!("{:?} x {:?}", self.shape, other.shape));
        if self.rank() < 2 || other.rank() < 2 {
            return fail();
        }
        let (ra, rb) = (self.rank(), other.rank());
        let (m, k, k2, n) =
            (self.shape[ra - 2], self.shape[ra - 1], other.shape[rb - 2], other.shape[rb - 1]);
        if k != k2 {
            return fail();
        }
        let Some(batch) = layout::broadcast_shape(&self.shape[..ra - 2], &other.shape[..rb - 2]) else {
            return fail();
        };
        let a = self.expand(&[batch.as_slice(), &[m, k]].concat())?;
        let b = other.expand(&[batch.as_slice(), &[k, n]].concat())?;
        let data = matmul_forward(&a, &b);
        Ok(Tensor::record(data, [batch.as_slice(), &[m, n]].concat(), Op::Matmul, vec![a, b]))
    }

    // ---------------------------------------------------------------- softmax, norms

    fn last_axis_op(&self, axis: isize, f: impl Fn(&Tensor) -> Tensor) -> Result<Tensor> {
        let a = self.axis(axis)?;
        if a + 1 == self.rank() {
            return Ok(f(self));
        }
        let last = self.rank() as isize - 1;
        f(&self.transpose(a as isize, last)?).transpose(a as isize, last)
    }

    fn softmax_last(&self, log: bool) -> Tensor {
        let cols = *self.shape.last().unwrap_or(&1);
        let x = self.values();
        let mut out = pool::take(x.len());
        if log {
            softmax::log_softmax_rows(&x, &mut out, cols);
        } else {
            softmax::softmax_rows(&x, &mut out, cols);
        }
        let out = Tensor::from_parts(out, self.shape.clone());
        let saved = out.clone();
        let op = if log { Op::LogSoftmax { out: saved } } else { Op::Softmax { out: saved } };
        out.with_node(op, vec![self.clone()])
    }

    pub fn softmax(&self, axis: isize) -> Result<Tensor> {
        self.last_axis_op(axis, |t| t.softmax_last(false))
    }

    pub fn log_softmax(&self, axis: isize) -> Result<Tensor> {
        self.last_axis_op(axis, |t| t.softmax_last(true))
    }

    /// Layer norm over the last axis (biased variance), optional affine `gamma`/`beta` of shape `[C]`;
    /// one fused node (the kernel saves mean and rstd for its backward).
    pub fn layer_norm(&self, gamma: Option<&Tensor>, beta: Option<&Tensor>, eps: f32) -> Result<Tensor> {
        let cols = *self.shape.last().unwrap_or(&1);
        for p in [gamma, beta].into_iter().flatten() {
            if p.shape != [cols] {
                return shape_err("layer_norm", format!("affine shape {:?} for rows of {cols}", p.shape));
            }
        }
        let rows = self.numel() / cols.max(1);
        let x = self.values();
        let (g, b) = (gamma.map(|g| g.values()), beta.map(|b| b.values()));
        let (mut y, mut mean, mut rstd) = (pool::take(x.len()), vec![0.0; rows], vec![0.0; rows]);
        norm::layer_norm_forward(&x, cols, g.as_deref(), b.as_deref(), eps, &mut y, &mut mean, &mut rstd);
        let mut inputs = vec![self.clone()];
        inputs.extend(gamma.cloned());
        inputs.extend(beta.cloned());
        let op = Op::LayerNorm { mean, rstd, gamma: gamma.is_some(), beta: beta.is_some() };
        Ok(Tensor::record(y, self.shape.clone(), op, inputs))
    }

    /// RMS norm over the last axis: `x / sqrt(mean(x^2) + eps) * gamma`.
    pub fn rms_norm(&self, gamma: Option<&Tensor>, eps: f32) -> Result<Tensor> {
        let normed = self.mul(&self.mul(self)?.mean(-1, true)?.add_scalar(eps).rsqrt())?;
        match gamma {
            Some(g) => normed.mul(g),
            None => Ok(normed),
        }
    }

    /// Group norm of `[B, C, *]` (channels second): statistics per item and group of `C / groups`
    /// channels over all spatial positions; optional per-channel `gamma`/`beta` of shape `[C]`.
    pub fn group_norm(
        &self,
        groups: usize,
        gamma: Option<&Tensor>,
        beta: Option<&Tensor>,
        eps: f32,
    ) -> Result<Tensor> {
        if self.rank() < 2 || groups == 0 || !self.shape[1].is_multiple_of(groups) {
            return shape_err("group_norm", format!("{groups} groups for shape {:?}", self.shape));
        }
        let (b, c) = (self.shape[0], self.shape[1]);
        let grouped = self.reshape(&[b, groups, self.numel() / (b * groups).max(1)])?;
        let centred = grouped.sub(&grouped.mean(-1, true)?)?;
        let var = centred.mul(&centred)?.mean(-1, true)?;
        let normed = centred.mul(&var.add_scalar(eps).rsqrt())?.reshape(&self.shape)?;
        let mut channel_shape = vec![1; self.rank()];
        channel_shape[1] = c;
        let scaled = match gamma {
            Some(g) => normed.mul(&g.reshape(&channel_shape)?)?,
            None => normed,
        };
        match beta {
            Some(bt) => scaled.add(&bt.reshape(&channel_shape)?),
            None => Ok(scaled),
        }
    }

    /// Fused multi-head attention over segments: `q: [Lq, H, D]`, `k: [Lk, H, D]`, `v: [Lk, H, Dv]`
    /// gives `[Lq, H, Dv]`; the node saves the output and the per-row log-sum-exp for the backward.
    pub fn attention(q: &Tensor, k: &Tensor, v: &Tensor, spec: &AttentionSpec) -> Result<Tensor> {
        let ok = q.rank() == 3
            && k.rank() == 3
            && v.rank() == 3
            && k.shape[1..] == q.shape[1..]
            && v.shape[..2] == k.shape[..2];
        if !ok {
            return shape_err("attention", format!("q {:?}, k {:?}, v {:?}", q.shape, k.shape, v.shape));
        }
        spec.check(q.shape[0], k.shape[0])?;
        let (heads, head_dim, value_dim) = (q.shape[1], q.shape[2], v.shape[2]);
        let shape = spec.kernel_shape(heads, head_dim, value_dim);
        let mut out = vec![0.0; q.shape[0] * heads * value_dim];
        let mut lse = vec![0.0; q.shape[0] * heads];
        attention_forward(&shape, &q.values(), &k.values(), &v.values(), &mut out, &mut lse, Par::Rayon);
        let op = Op::Attention { spec: spec.clone(), out: out.clone(), lse };
        Ok(Tensor::record(out, vec![q.shape[0], heads, value_dim], op, vec![q.clone(), k.clone(), v.clone()]))
    }

    // ---------------------------------------------------------------- joining and indexing

    /// Joins tensors along `axis`; all other axes must agree.
    pub fn concat(tensors: &[Tensor], axis: isize) -> Result<Tensor> {
        let Some(first) = tensors.first() else { return shape_err("concat", "no tensors") };
        let a = first.axis(axis)?;
        let mut shape = first.shape.clone();
        shape[a] = 0;
        for t in tensors {
            let same =
                t.rank() == first.rank() && (0..t.rank()).all(|i| i == a || t.shape[i] == first.shape[i]);
            if !same {
                return shape_err("concat", format!("{:?} and {:?} along axis {a}", first.shape, t.shape));
            }
            shape[a] += t.shape[a];
        }
        let (outer, _, inner) = split_at_axis(&shape, a);
        let values: Vec<_> = tensors.iter().map(|t| t.values()).collect();
        let mut data = Vec::with_capacity(shape.iter().product());
        for o in 0..outer {
            for (t, v) in tensors.iter().zip(&values) {
                let chunk = t.shape[a] * inner;
                data.extend_from_slice(&v[o * chunk..(o + 1) * chunk]);
            }
        }
        Ok(Tensor::record(data, shape, Op::Concat { axis: a }, tensors.to_vec()))
    }

    /// Stacks equal-shaped tensors along a new axis.
    pub fn stack(tensors: &[Tensor], axis: usize) -> Result<Tensor> {
        let expanded: Vec<Tensor> = tensors.iter().map(|t| t.unsqueeze(axis)).collect::<Result<_>>()?;
        Tensor::concat(&expanded, axis as isize)
    }

    /// Entries `indices` (1-D) of `axis`, in that order (repeats allowed).
    pub fn index_select(&self, axis: isize, indices: &IndexTensor) -> Result<Tensor> {
        let a = self.axis(axis)?;
        let (outer, size, inner) = split_at_axis(&self.shape, a);
        if let Some(&bad) = indices.data.iter().find(|&&i| i >= size) {
            return Err(TensorError::Index { op: "index_select", index: bad, size });
        }
        let values = self.values();
        let mut data = Vec::with_capacity(outer * indices.data.len() * inner);
        for o in 0..outer {
            for &j in &indices.data {
                data.extend_from_slice(&values[(o * size + j) * inner..][..inner]);
            }
        }
        let mut shape = self.shape.clone();
        shape[a] = indices.data.len();
        let op = Op::IndexSelect { axis: a, indices: indices.data.clone() };
        Ok(Tensor::record(data, shape, op, vec![self.clone()]))
    }

    /// Rows of an embedding table `self: [V, D]` for `ids` of any shape: `ids.shape + [D]`.
    pub fn embedding(&self, ids: &IndexTensor) -> Result<Tensor> {
        if self.rank() != 2 {
            return shape_err("embedding", format!("table must be [V, D], got {:?}", self.shape));
        }
        let rows = self.index_select(0, &IndexTensor::from_slice(&ids.data))?;
        rows.reshape(&[ids.shape.as_slice(), &[self.shape[1]]].concat())
    }

    /// Storage offsets (into a contiguous tensor of `shape`) addressed by `index` along `axis`.
    fn indexed_offsets(
        shape: &[usize],
        axis: usize,
        index: &IndexTensor,
        op: &'static str,
    ) -> Result<Vec<usize>> {
        let ok = index.shape.len() == shape.len()
            && index.shape.iter().zip(shape).enumerate().all(|(d, (&i, &s))| d == axis || i <= s);
        if !ok {
            return shape_err(
                op,
                format!("index shape {:?} for tensor {shape:?} on axis {axis}", index.shape),
            );
        }
        let strides = layout::contiguous_strides(shape);
        let mut base_strides = strides.clone();
        base_strides[axis] = 0;
        let mut offsets = Vec::with_capacity(index.data.len());
        let mut k = 0;
        let mut bad = None;
        layout::for_each_offset(&index.shape, &base_strides, 0, |base| {
            let j = index.data[k];
            if j >= shape[axis] {
                bad.get_or_insert(j);
            }
            offsets.push(base + j * strides[axis]);
            k += 1;
        });
        match bad {
            Some(index) => Err(TensorError::Index { op, index, size: shape[axis] }),
            None => Ok(offsets),
        }
    }

    /// `out[.., i, ..] = self[.., index[.., i, ..], ..]` along `axis` (PyTorch `gather`); output has
    /// the index's shape.
    pub fn gather(&self, axis: isize, index: &IndexTensor) -> Result<Tensor> {
        let a = self.axis(axis)?;
        let offsets = Tensor::indexed_offsets(&self.shape, a, index, "gather")?;
        let values = self.values();
        let data = offsets.iter().map(|&o| values[o]).collect();
        let op = Op::Gather { axis: a, index: index.clone() };
        Ok(Tensor::record(data, index.shape.clone(), op, vec![self.clone()]))
    }

    /// `self` plus `src` added at `index` along `axis` (PyTorch `scatter_add`); `src` has the index's
    /// shape. Repeated indices accumulate in row-major order of `src`.
    pub fn scatter_add(&self, axis: isize, index: &IndexTensor, src: &Tensor) -> Result<Tensor> {
        let a = self.axis(axis)?;
        if src.shape != index.shape {
            return shape_err(
                "scatter_add",
                format!("source {:?} and index {:?} differ", src.shape, index.shape),
            );
        }
        let offsets = Tensor::indexed_offsets(&self.shape, a, index, "scatter_add")?;
        let mut data = self.to_vec();
        for (&o, &v) in offsets.iter().zip(src.values().iter()) {
            data[o] += v;
        }
        let op = Op::ScatterAdd { axis: a, index: index.clone() };
        Ok(Tensor::record(data, self.shape.clone(), op, vec![self.clone(), src.clone()]))
    }

    // ---------------------------------------------------------------- losses and regularisers

    /// Mean cross-entropy of `logits: [N, C]` against class indices `targets: [N]`.
    pub fn cross_entropy(&self, targets: &IndexTensor) -> Result<Tensor> {
        if self.rank() != 2 || targets.shape != [self.shape[0]] {
            return shape_err(
                "cross_entropy",
                format!("logits {:?}, targets {:?}", self.shape, targets.shape),
            );
        }
        let index = IndexTensor::new(targets.data.clone(), &[self.shape[0], 1])?;
        Ok(self.log_softmax(-1)?.gather(1, &index)?.mean_all().neg())
    }

    /// Mean over rows of `-sum_c p_c log softmax(logits)_c` for target distributions `probs: [N, C]`.
    pub fn cross_entropy_soft(&self, probs: &Tensor) -> Result<Tensor> {
        if self.rank() != 2 || probs.shape != self.shape {
            return shape_err(
                "cross_entropy_soft",
                format!("logits {:?}, targets {:?}", self.shape, probs.shape),
            );
        }
        Ok(self.log_softmax(-1)?.mul(probs)?.sum(-1, false)?.mean_all().neg())
    }

    /// Mean squared error over all elements (shapes broadcast).
    pub fn mse(&self, target: &Tensor) -> Result<Tensor> {
        let d = self.sub(target)?;
        Ok(d.mul(&d)?.mean_all())
    }

    /// Inverted dropout: zeroes each element with probability `p` and scales the rest by `1/(1-p)`;
    /// identity when `p == 0`. The mask is drawn from `rng` in row-major order.
    pub fn dropout(&self, p: f32, rng: &mut Rng) -> Result<Tensor> {
        if !(0.0..1.0).contains(&p) {
            return shape_err("dropout", format!("probability {p} outside [0, 1)"));
        }
        if p == 0.0 {
            return Ok(self.clone());
        }
        let keep = 1.0 / (1.0 - p);
        let mask: Vec<f32> = (0..self.numel()).map(|_| if rng.uniform() < p { 0.0 } else { keep }).collect();
        self.mul(&Tensor::from_parts(mask, self.shape.clone()))
    }
}

/// Row-major `x` of `shape` summed over `axes` (row-major result with those axes of size 1): neighbouring
/// axes of one kind merge into runs, then the innermost summed run is summed away, one
/// `[outer, run, inner]` kernel call per summed run.
fn sum_over_axes(x: &[f32], shape: &[usize], axes: &[usize]) -> Vec<f32> {
    let out_len: usize =
        shape.iter().enumerate().filter(|(a, _)| !axes.contains(a)).map(|(_, &d)| d).product();
    if x.is_empty() {
        return vec![0.0; out_len];
    }
    // (size, summed) runs; axes of size 1 belong to neither kind.
    let mut runs: Vec<(usize, bool)> = Vec::new();
    for (a, &d) in shape.iter().enumerate().filter(|(_, &d)| d != 1) {
        let summed = axes.contains(&a);
        match runs.last_mut() {
            Some((size, kind)) if *kind == summed => *size *= d,
            _ => runs.push((d, summed)),
        }
    }
    let mut data = std::borrow::Cow::Borrowed(x);
    while let Some(k) = runs.iter().rposition(|&(_, summed)| summed) {
        let outer = runs[..k].iter().map(|r| r.0).product();
        let inner = runs[k + 1..].iter().map(|r| r.0).product();
        let mut out = pool::take(outer * inner);
        elementwise::sum_axis(&data, (outer, runs[k].0, inner), &mut out, Par::Rayon);
        data = std::borrow::Cow::Owned(out);
        runs.remove(k);
    }
    data.into_owned()
}

/// Batched strided GEMM over equal batch axes; returns the row-major `[batch.., m, n]` product.
pub(crate) fn matmul_forward(a: &Tensor, b: &Tensor) -> Vec<f32> {
    let r = a.rank();
    let (m, k, n) = (a.shape[r - 2], a.shape[r - 1], b.shape[r - 1]);
    let batch_offsets = |t: &Tensor| {
        let mut offsets = Vec::new();
        layout::for_each_offset(&t.shape[..r - 2], &t.strides[..r - 2], t.offset, |o| offsets.push(o));
        offsets
    };
    let (offs_a, offs_b) = (batch_offsets(a), batch_offsets(b));
    let mut out = vec![0.0; offs_a.len() * m * n];
    if m * n == 0 {
        return out;
    }
    for ((oa, ob), c) in offs_a.iter().zip(&offs_b).zip(out.chunks_exact_mut(m * n)) {
        let (ma, mb) = (strided_matrix(a, *oa, m, k), strided_matrix(b, *ob, k, n));
        sgemm(Accum::Replace, ma, mb, MatMut::row_major(c, m, n), Par::Rayon);
    }
    out
}

/// The last two axes of `t`, starting at storage offset `offset`, as a kernel matrix view.
fn strided_matrix(t: &Tensor, offset: usize, rows: usize, cols: usize) -> MatRef<'_> {
    let r = t.rank();
    MatRef { data: &t.data[offset..], rows, cols, row_stride: t.strides[r - 2], col_stride: t.strides[r - 1] }
}
