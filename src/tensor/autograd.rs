//! Reverse-mode autodiff: graph nodes, the grad-mode switch ([`no_grad`], which also holds on the rayon
//! workers of work it spawns), activation checkpointing ([`checkpoint`]), and the one backward `match`
//! over the primitive op set.
//!
//! Node ids increase with creation, and an op's inputs always exist before it, so walking the nodes
//! reachable from the loss in decreasing id order is a reverse topological order: that ordered set is the
//! tape. Backward rules are written with forward tensor ops (run under [`no_grad`]).

use std::cell::Cell;
use std::cmp::Reverse;
use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use rigel_kernels::attention::attention_backward;
use rigel_kernels::{elementwise, norm, pool, softmax, Par};

use super::ops::{split_at_axis, AttentionSpec, UnaryOp};
use super::{IndexTensor, Result, Tensor, TensorError};

thread_local! {
    static GRAD_ENABLED: Cell<bool> = const { Cell::new(true) };
}

/// Whether ops on this thread record graph nodes.
pub fn is_grad_enabled() -> bool {
    GRAD_ENABLED.with(Cell::get)
}

/// Runs `f` with this thread's recording set to `enabled`, restoring the previous mode even if `f`
/// panics.
fn with_grad_mode<R>(enabled: bool, f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            GRAD_ENABLED.with(|g| g.set(self.0));
        }
    }
    let _restore = Restore(GRAD_ENABLED.with(|g| g.replace(enabled)));
    f()
}

/// Rayon pools whose workers never record, one per thread count, made on first use.
static NO_GRAD_POOLS: Mutex<Vec<(usize, Arc<rayon::ThreadPool>)>> = Mutex::new(Vec::new());

/// The no-grad pool as wide as the current pool; `None` if its threads cannot be started.
fn no_grad_pool() -> Option<Arc<rayon::ThreadPool>> {
    let threads = rayon::current_num_threads();
    let mut pools = NO_GRAD_POOLS.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, pool)) = pools.iter().find(|(n, _)| *n == threads) {
        return Some(pool.clone());
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("rigel-no-grad-{i}"))
        .start_handler(|_| GRAD_ENABLED.with(|g| g.set(false)))
        .build()
        .ok()?;
    let pool = Arc::new(pool);
    pools.push((threads, pool.clone()));
    Some(pool)
}

/// Runs `f` with recording switched off (inference, optimiser updates), including in work `f` spawns
/// on rayon workers (`join`, `par_iter`), then restores the previous mode even if `f` panics.
///
/// A thread-local switch alone would not reach the workers, so `f` runs inside a rayon pool of the same
/// width whose workers never record; other threads keep recording meanwhile. Inside it (or on any
/// thread with recording off) `f` just runs, so nesting costs nothing.
pub fn no_grad<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    if !is_grad_enabled() {
        return f();
    }
    match no_grad_pool() {
        Some(pool) => pool.install(|| with_grad_mode(false, f)),
        // Without the pool's threads, at least this thread stops recording.
        None => with_grad_mode(false, f),
    }
}

/// Runs `f` with recording switched on for this thread (the recomputation of [`checkpoint`] inside a
/// backward pass). Work it spawns on rayon workers from inside [`no_grad`] does not record.
pub fn enable_grad<R>(f: impl FnOnce() -> R) -> R {
    with_grad_mode(true, f)
}

/// The backward of [`checkpoint`]: recomputes the block with recording on and backpropagates the
/// output gradient through the recomputation, which also accumulates the gradients of every parameter
/// the block reads.
struct Recompute<F>(F);

impl<F: Fn(&Tensor) -> Result<Tensor> + Send + Sync> CustomBackward for Recompute<F> {
    fn backward(&self, inputs: &[Tensor], grad: &Tensor) -> Result<Vec<Option<Tensor>>> {
        let x = inputs[0].detach().requires_grad();
        enable_grad(|| {
            // d sum(y * g) / dy is exactly g (the scalar root's 1 times g), so this is y's backward.
            (self.0)(&x)?.mul(&grad.detach())?.sum_all().backward()
        })?;
        Ok(vec![x.grad()])
    }
}

/// Activation checkpointing: `block(x)` without keeping the block's graph. The forward runs under
/// [`no_grad`] and the node saves only `x`; the backward recomputes `block(x)` with recording on and
/// backpropagates through it, trading one more forward of the block for its activations. Gradients
/// equal those without checkpointing bit for bit when `x` feeds nothing but the block (the block being
/// deterministic); `block` owns what it reads (clones of the layer: parameters are shared handles).
pub fn checkpoint<F>(block: F, x: &Tensor) -> Result<Tensor>
where
    F: Fn(&Tensor) -> Result<Tensor> + Send + Sync + 'static,
{
    let y = no_grad(|| block(&x.detach()))?;
    if !is_grad_enabled() {
        return Ok(y);
    }
    // The node must exist even when only the block's parameters need gradients: a stand-in leaf
    // for an `x` that tracks none receives (and drops) its gradient.
    let input = if x.tracks_grad() { x.clone() } else { x.requires_grad() };
    Ok(Tensor { node: Some(Node::op(Op::Custom(Box::new(Recompute(block))), vec![input])), ..y.detach() })
}

static NEXT_NODE_ID: AtomicU64 = AtomicU64::new(0);

pub(crate) struct Node {
    id: u64,
    kind: NodeKind,
}

enum NodeKind {
    /// A tensor whose gradient is accumulated (parameters, differentiated inputs).
    Leaf(Mutex<Option<Tensor>>),
    Op {
        op: Op,
        inputs: Vec<Tensor>,
    },
}

impl Node {
    fn new(kind: NodeKind) -> Arc<Node> {
        Arc::new(Node { id: NEXT_NODE_ID.fetch_add(1, Ordering::Relaxed), kind })
    }

    pub(crate) fn leaf() -> Arc<Node> {
        Node::new(NodeKind::Leaf(Mutex::new(None)))
    }

    pub(crate) fn op(op: Op, inputs: Vec<Tensor>) -> Arc<Node> {
        Node::new(NodeKind::Op { op, inputs })
    }

    fn slot(&self) -> Option<std::sync::MutexGuard<'_, Option<Tensor>>> {
        match &self.kind {
            NodeKind::Leaf(slot) => Some(slot.lock().unwrap_or_else(|e| e.into_inner())),
            NodeKind::Op { .. } => None,
        }
    }

    pub(crate) fn leaf_grad(&self) -> Option<Tensor> {
        self.slot().and_then(|g| g.clone())
    }

    /// Replaces a leaf's accumulated gradient by `f(gradient)`. Runs on this thread alone: the slot
    /// stays locked meanwhile, and a no-grad pool hand-off could steal work that waits on it.
    pub(crate) fn map_grad(&self, f: impl FnOnce(Tensor) -> Tensor) {
        if let Some(mut g) = self.slot() {
            *g = g.take().map(|t| with_grad_mode(false, || f(t)));
        }
    }

    pub(crate) fn clear_grad(&self) {
        if let Some(mut g) = self.slot() {
            *g = None;
        }
    }
}

/// The primitive ops; each variant holds what its backward needs beyond the inputs.
pub(crate) enum Op {
    Reshape,
    Permute(Vec<usize>),
    Narrow {
        axis: usize,
        start: usize,
    },
    /// Broadcast view; the backward sums over the repeated axes.
    Expand,
    Contiguous,
    Add,
    Sub,
    Mul,
    Div,
    Where {
        mask: Vec<bool>,
    },
    /// `out`: the output, kept when the derivative is read from it ([`UnaryOp::backward_uses_output`]).
    Unary {
        op: UnaryOp,
        out: Option<Tensor>,
    },
    /// `op(x + bias)` over rows (inputs: x, bias); `out` as for `Unary`.
    BiasUnary {
        op: UnaryOp,
        out: Option<Tensor>,
    },
    /// Sum over some axes, kept as size-1 axes (the input shape says which).
    Sum,
    /// Max or min along `axis` (kept); `arg` is the winning index per output element.
    Extremum {
        axis: usize,
        arg: Vec<usize>,
    },
    Matmul,
    Softmax {
        out: Tensor,
    },
    LogSoftmax {
        out: Tensor,
    },
    LayerNorm {
        mean: Vec<f32>,
        rstd: Vec<f32>,
        gamma: bool,
        beta: bool,
    },
    Attention {
        spec: AttentionSpec,
        out: Vec<f32>,
        lse: Vec<f32>,
    },
    Concat {
        axis: usize,
    },
    IndexSelect {
        axis: usize,
        indices: Vec<usize>,
    },
    Gather {
        axis: usize,
        index: IndexTensor,
    },
    ScatterAdd {
        axis: usize,
        index: IndexTensor,
    },
    /// A fused op defined outside this module (sparse convolution, dense conv3d, ...).
    Custom(Box<dyn CustomBackward>),
}

/// The backward of a fused op defined outside the tensor module: maps the gradient of its output to
/// the gradients of its inputs (`None` for inputs that need none). It runs with recording off.
pub trait CustomBackward: Send + Sync {
    fn backward(&self, inputs: &[Tensor], grad: &Tensor) -> Result<Vec<Option<Tensor>>>;
}

impl Tensor {
    /// Wraps the output `data` (row-major, `shape`) of a fused op and records `backward` as its node
    /// when gradients are on and an input tracks them.
    pub fn from_custom_op(
        data: Vec<f32>,
        shape: &[usize],
        backward: impl CustomBackward + 'static,
        inputs: Vec<Tensor>,
    ) -> Result<Tensor> {
        if data.len() != shape.iter().product::<usize>() {
            return super::shape_err("from_custom_op", format!("{} values for shape {shape:?}", data.len()));
        }
        if !(is_grad_enabled() && inputs.iter().any(Tensor::tracks_grad)) {
            return Ok(Tensor::from_parts(data, shape.to_vec()));
        }
        Ok(Tensor::record(data, shape.to_vec(), Op::Custom(Box::new(backward)), inputs))
    }
}

/// A zero tensor of `shape` with `g` added at entries `[o, start + j, i]` of the `[outer, size, inner]`
/// view: the common backward of narrow, index-select and extremum.
fn add_along_axis(shape: &[usize], axis: usize, g: &Tensor, target: impl Fn(usize) -> usize) -> Tensor {
    let (outer, size, inner) = split_at_axis(shape, axis);
    let g_size = g.shape()[axis];
    let gv = g.values();
    let mut out = vec![0.0; outer * size * inner];
    for o in 0..outer {
        for j in 0..g_size {
            let src = &gv[(o * g_size + j) * inner..][..inner];
            let dst = &mut out[(o * size + target(j)) * inner..][..inner];
            dst.iter_mut().zip(src).for_each(|(d, s)| *d += s);
        }
    }
    Tensor::from_parts(out, shape.to_vec())
}

/// The gradient of a last-axis softmax (or log-softmax) from its output, row by row.
fn softmax_grad(out: &Tensor, g: &Tensor, log: bool) -> Tensor {
    let cols = *out.shape().last().unwrap_or(&1);
    let mut dx = pool::take(out.numel());
    softmax::softmax_backward_rows(&out.values(), &g.values(), &mut dx, cols, log);
    Tensor::from_parts(dx, out.shape().to_vec())
}

/// Sums a broadcast gradient back to the shape of the tensor that was expanded.
fn reduce_to_shape(g: &Tensor, shape: &[usize]) -> Result<Tensor> {
    let lead = g.rank() - shape.len();
    let axes: Vec<isize> = (0..g.rank())
        .filter(|&i| i < lead || (shape[i - lead] == 1 && g.shape()[i] != 1))
        .map(|i| i as isize)
        .collect();
    if axes.is_empty() {
        return g.reshape(shape);
    }
    g.sum_axes(&axes, true)?.reshape(shape)
}

impl Op {
    /// Gradients of the inputs given the gradient `g` of the output (`None` for inputs that need none).
    fn backward(&self, inputs: &[Tensor], g: &Tensor) -> Result<Vec<Option<Tensor>>> {
        let need = |i: usize| inputs[i].tracks_grad();
        let x = &inputs[0];
        let one = |t: Tensor| Ok(vec![Some(t)]);
        match self {
            Op::Reshape => one(g.reshape(x.shape())?),
            Op::Permute(perm) => {
                let mut inverse = vec![0; perm.len()];
                perm.iter().enumerate().for_each(|(i, &p)| inverse[p] = i);
                one(g.permute(&inverse)?)
            }
            Op::Narrow { axis, start } => one(add_along_axis(x.shape(), *axis, g, |j| start + j)),
            Op::Expand => one(reduce_to_shape(g, x.shape())?),
            Op::Contiguous => one(g.clone()),
            Op::Add => Ok(vec![Some(g.clone()), Some(g.clone())]),
            Op::Sub => Ok(vec![Some(g.clone()), Some(g.neg())]),
            Op::Mul => {
                let (a, b) = (&inputs[0], &inputs[1]);
                Ok(vec![need(0).then(|| g.mul(b)).transpose()?, need(1).then(|| g.mul(a)).transpose()?])
            }
            Op::Div => {
                let (a, b) = (&inputs[0], &inputs[1]);
                let ga = need(0).then(|| g.div(b)).transpose()?;
                let gb = need(1).then(|| g.mul(a)?.div(&b.mul(b)?).map(|t| t.neg())).transpose()?;
                Ok(vec![ga, gb])
            }
            Op::Where { mask } => {
                let gv = g.values();
                let pick = |keep: bool| {
                    let data = gv.iter().zip(mask).map(|(&v, &m)| if m == keep { v } else { 0.0 }).collect();
                    Tensor::from_parts(data, g.shape().to_vec())
                };
                Ok(vec![Some(pick(true)), Some(pick(false))])
            }
            Op::Unary { op, out } => {
                let (saved, gv) = (out.as_ref().unwrap_or(x).values(), g.values());
                let mut dx = pool::take(gv.len());
                elementwise::unary_backward(*op, &saved, &gv, &mut dx, Par::Rayon);
                one(Tensor::from_parts(dx, x.shape().to_vec()))
            }
            Op::BiasUnary { op, out } => {
                let (xv, bias, gv) = (x.values(), inputs[1].values(), g.values());
                let y = out.as_ref().map(Tensor::values);
                let mut dz = pool::take(gv.len());
                let y = y.as_deref().unwrap_or(&[]);
                elementwise::bias_unary_backward(*op, &xv, &bias, y, &gv, &mut dz, Par::Rayon);
                let dz = Tensor::from_parts(dz, x.shape().to_vec());
                let rows: Vec<isize> = (0..x.rank() as isize - 1).collect();
                let dbias = need(1).then(|| dz.sum_axes(&rows, false)).transpose()?;
                Ok(vec![Some(dz), dbias])
            }
            Op::Sum => one(g.expand(x.shape())?.contiguous()),
            Op::Extremum { axis, arg } => {
                let (outer, size, inner) = split_at_axis(x.shape(), *axis);
                let gv = g.values();
                let mut out = vec![0.0; outer * size * inner];
                for (p, (&j, &gi)) in arg.iter().zip(gv.iter()).enumerate() {
                    out[((p / inner) * size + j) * inner + p % inner] += gi;
                }
                one(Tensor::from_parts(out, x.shape().to_vec()))
            }
            Op::Matmul => {
                let (a, b) = (&inputs[0], &inputs[1]);
                let ga = need(0).then(|| g.matmul(&b.t()?)).transpose()?;
                let gb = need(1).then(|| a.t()?.matmul(g)).transpose()?;
                Ok(vec![ga, gb])
            }
            Op::Softmax { out } => one(softmax_grad(out, g, false)),
            Op::LogSoftmax { out } => one(softmax_grad(out, g, true)),
            Op::LayerNorm { mean, rstd, gamma, beta } => {
                let cols = *x.shape().last().unwrap_or(&1);
                let gamma_values = gamma.then(|| inputs[1].values());
                let (xv, gv) = (x.values(), g.values());
                let mut dx = pool::take(xv.len());
                let mut dgamma = gamma.then(|| vec![0.0; cols]);
                let mut dbeta = beta.then(|| vec![0.0; cols]);
                norm::layer_norm_backward(
                    &xv,
                    &gv,
                    cols,
                    gamma_values.as_deref(),
                    mean,
                    rstd,
                    &mut dx,
                    dgamma.as_deref_mut(),
                    dbeta.as_deref_mut(),
                );
                let mut grads = vec![Some(Tensor::from_parts(dx, x.shape().to_vec()))];
                grads.extend(dgamma.map(|d| Some(Tensor::from_parts(d, vec![cols]))));
                grads.extend(dbeta.map(|d| Some(Tensor::from_parts(d, vec![cols]))));
                Ok(grads)
            }
            Op::Attention { spec, out, lse } => {
                let (q, k, v) = (&inputs[0], &inputs[1], &inputs[2]);
                let shape = spec.kernel_shape(q.shape()[1], q.shape()[2], v.shape()[2]);
                let (qv, kv, vv) = (q.values(), k.values(), v.values());
                let (mut dq, mut dk, mut dv) =
                    (vec![0.0; qv.len()], vec![0.0; kv.len()], vec![0.0; vv.len()]);
                attention_backward(
                    &shape,
                    &qv,
                    &kv,
                    &vv,
                    out,
                    lse,
                    &g.values(),
                    &mut dq,
                    &mut dk,
                    &mut dv,
                    Par::Rayon,
                );
                let wrap = |d: Vec<f32>, t: &Tensor| Some(Tensor::from_parts(d, t.shape().to_vec()));
                Ok(vec![wrap(dq, q), wrap(dk, k), wrap(dv, v)])
            }
            Op::Concat { axis } => {
                let mut start = 0;
                inputs
                    .iter()
                    .map(|t| {
                        let len = t.shape()[*axis];
                        start += len;
                        g.narrow(*axis as isize, start - len, len).map(Some)
                    })
                    .collect()
            }
            Op::IndexSelect { axis, indices } => one(add_along_axis(x.shape(), *axis, g, |j| indices[j])),
            Op::Gather { axis, index } => {
                one(Tensor::zeros(x.shape()).scatter_add(*axis as isize, index, g)?)
            }
            Op::ScatterAdd { axis, index } => {
                let src_grad = need(1).then(|| g.gather(*axis as isize, index)).transpose()?;
                Ok(vec![Some(g.clone()), src_grad])
            }
            Op::Custom(op) => op.backward(inputs, g),
        }
    }
}

impl Tensor {
    /// Bytes the recorded graph behind this tensor keeps alive for the backward: the storage of every
    /// tensor an op node holds (its inputs and saved outputs; each storage counted once, in full) plus
    /// the f32 statistics layer norm and attention save. What activation checkpointing reduces.
    pub fn retained_bytes(&self) -> usize {
        let mut storages = HashSet::new();
        let mut nodes = HashSet::new();
        let mut stack: Vec<Arc<Node>> = self.node.iter().cloned().collect();
        let mut bytes = 0;
        let mut hold = |t: &Tensor, bytes: &mut usize| {
            if storages.insert(Arc::as_ptr(&t.data)) {
                *bytes += t.data.len() * std::mem::size_of::<f32>();
            }
        };
        while let Some(node) = stack.pop() {
            if !nodes.insert(node.id) {
                continue;
            }
            let NodeKind::Op { op, inputs } = &node.kind else { continue };
            for t in inputs {
                hold(t, &mut bytes);
                stack.extend(t.node.clone());
            }
            let saved_f32 = match op {
                Op::Softmax { out } | Op::LogSoftmax { out } => {
                    hold(out, &mut bytes);
                    0
                }
                Op::LayerNorm { mean, rstd, .. } => mean.len() + rstd.len(),
                Op::Attention { out, lse, .. } => out.len() + lse.len(),
                _ => 0,
            };
            bytes += saved_f32 * std::mem::size_of::<f32>();
        }
        bytes
    }
}

fn accumulate(existing: Option<Tensor>, g: Tensor) -> Result<Tensor> {
    match existing {
        Some(e) => e.add(&g),
        None => Ok(g),
    }
}

impl Tensor {
    /// Backpropagates from this one-element tensor, adding `d self / d leaf` to every leaf's gradient.
    /// A tensor that tracks no gradient has nothing to propagate.
    pub fn backward(&self) -> Result<()> {
        if self.numel() != 1 {
            return Err(TensorError::NotScalar(self.shape().to_vec()));
        }
        let Some(root) = self.node.clone() else { return Ok(()) };
        let mut tape = Vec::new();
        let mut seen = HashSet::new();
        let mut stack = vec![root.clone()];
        while let Some(node) = stack.pop() {
            if !seen.insert(node.id) {
                continue;
            }
            if let NodeKind::Op { inputs, .. } = &node.kind {
                stack.extend(inputs.iter().filter_map(|t| t.node.clone()));
            }
            tape.push(node);
        }
        tape.sort_by_key(|n| Reverse(n.id));
        no_grad(|| {
            let mut grads: HashMap<u64, Tensor> = HashMap::new();
            grads.insert(root.id, Tensor::ones(self.shape()));
            for node in &tape {
                let Some(g) = grads.remove(&node.id) else { continue };
                match &node.kind {
                    NodeKind::Leaf(slot) => {
                        let mut slot = slot.lock().unwrap_or_else(|e| e.into_inner());
                        let total = accumulate(slot.take(), g)?;
                        *slot = Some(total.contiguous());
                    }
                    NodeKind::Op { op, inputs } => {
                        for (input, gi) in inputs.iter().zip(op.backward(inputs, &g)?) {
                            if let (Some(n), Some(gi)) = (&input.node, gi) {
                                let total = accumulate(grads.remove(&n.id), gi)?;
                                grads.insert(n.id, total);
                            }
                        }
                    }
                }
            }
            Ok(())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Ops on every worker of the pool (`broadcast` reaches threads other than the caller) record
    /// nothing inside `no_grad`, and record again after it.
    #[test]
    fn no_grad_holds_for_work_on_rayon_workers() {
        let x = Tensor::ones(&[4]).requires_grad();
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        pool.install(|| {
            let inside = no_grad(|| rayon::broadcast(|_| x.scale(2.0).tracks_grad()));
            assert_eq!(inside, [false, false]);
            let (a, b) = no_grad(|| rayon::join(|| x.scale(2.0), || x.scale(3.0)));
            assert!(!a.tracks_grad() && !b.tracks_grad());
            assert_eq!(rayon::broadcast(|_| x.scale(2.0).tracks_grad()), [true, true]);
        });
        assert!(x.scale(2.0).tracks_grad() && !no_grad(|| x.scale(2.0)).tracks_grad());
        assert!(no_grad(|| enable_grad(|| x.scale(2.0))).tracks_grad());
    }

    #[test]
    fn checkpoint_without_recording_is_the_plain_forward() {
        let w = Tensor::from_vec(vec![0.5, -2.0], &[2]).unwrap().requires_grad();
        let x = Tensor::from_vec(vec![1.0, 3.0], &[2]).unwrap();
        let block = {
            let w = w.clone();
            move |x: &Tensor| x.mul(&w)?.tanh().add(x)
        };
        let y = checkpoint(block.clone(), &x).unwrap();
        assert!(y.bit_eq(&block(&x).unwrap()));
        // Only the parameter needs a gradient: it still arrives through the recomputation.
        y.sum_all().backward().unwrap();
        let want = w.grad().unwrap();
        w.zero_grad();
        block(&x).unwrap().sum_all().backward().unwrap();
        assert!(want.bit_eq(&w.grad().unwrap()));
        assert!(!no_grad(|| checkpoint(block, &x)).unwrap().tracks_grad());
    }
}
