//! The one op-test harness: every differentiable op is checked by one [`OpCase`].
//!
//! A case names its inputs (shape, value range, contiguous or a strided view), an f32 forward over
//! [`Tensor`]s and an f64 reference over [`RefArray`]s. [`OpCase::check`] compares the forward with the
//! reference, then the autodiff gradient of `sum(out * w)` (random fixed `w`) with central finite
//! differences of the same loss through the f64 reference, element by element.

use super::{Result, Tensor};
use crate::rng::Rng;

/// Accepted error `|got - want| <= abs + rel * |want|`, one named value per kind of comparison.
#[derive(Clone, Copy, Debug)]
pub struct Tolerance {
    pub abs: f64,
    pub rel: f64,
}

impl Tolerance {
    /// f32 forward vs f64 reference (a few ulps of accumulated rounding).
    pub const FORWARD: Tolerance = Tolerance { abs: 2e-5, rel: 2e-4 };
    /// f32 autodiff vs f64 central differences of the reference.
    pub const GRADIENT: Tolerance = Tolerance { abs: 3e-4, rel: 3e-3 };

    fn accepts(self, got: f64, want: f64) -> bool {
        (got - want).abs() <= self.abs + self.rel * want.abs()
    }
}

/// A row-major f64 array: the reference side of a case.
#[derive(Clone, Debug, PartialEq)]
pub struct RefArray {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

impl RefArray {
    pub fn from_fn(shape: &[usize], mut f: impl FnMut(&[usize]) -> f64) -> RefArray {
        let mut data = Vec::with_capacity(shape.iter().product());
        for_each_index(shape, |i| data.push(f(i)));
        RefArray { shape: shape.to_vec(), data }
    }

    pub fn scalar(v: f64) -> RefArray {
        RefArray { shape: vec![], data: vec![v] }
    }

    pub fn rank(&self) -> usize {
        self.shape.len()
    }

    /// Element at a full index.
    pub fn at(&self, index: &[usize]) -> f64 {
        let mut flat = 0;
        for (&i, &d) in index.iter().zip(&self.shape) {
            flat = flat * d + i;
        }
        self.data[flat]
    }

    /// Element at an index of a (possibly larger) broadcast shape: numpy alignment at the end.
    pub fn at_broadcast(&self, index: &[usize]) -> f64 {
        let lead = index.len() - self.rank();
        let own: Vec<usize> =
            self.shape.iter().enumerate().map(|(a, &d)| if d == 1 { 0 } else { index[lead + a] }).collect();
        self.at(&own)
    }

    pub fn map(&self, mut f: impl FnMut(f64) -> f64) -> RefArray {
        RefArray { shape: self.shape.clone(), data: self.data.iter().map(|&v| f(v)).collect() }
    }
}

/// Calls `f` with every multi-index of `shape` in row-major order.
pub fn for_each_index(shape: &[usize], mut f: impl FnMut(&[usize])) {
    let mut index = vec![0; shape.len()];
    for _ in 0..shape.iter().product::<usize>() {
        f(&index);
        for a in (0..shape.len()).rev() {
            index[a] += 1;
            if index[a] < shape[a] {
                break;
            }
            index[a] = 0;
        }
    }
}

/// The numpy broadcast shape of reference arrays.
pub fn broadcast(shapes: &[&[usize]]) -> Vec<usize> {
    shapes
        .iter()
        .fold(vec![], |acc, s| super::layout::broadcast_shape(&acc, s).expect("case shapes broadcast"))
}

/// Elementwise binary reference with broadcasting.
pub fn ref_binary(a: &RefArray, b: &RefArray, f: impl Fn(f64, f64) -> f64) -> RefArray {
    let shape = broadcast(&[&a.shape, &b.shape]);
    RefArray::from_fn(&shape, |i| f(a.at_broadcast(i), b.at_broadcast(i)))
}

/// Reference reduction of `axes` (kept as size-1 axes) with `combine` over the reduced elements.
pub fn ref_reduce(x: &RefArray, axes: &[usize], combine: impl Fn(&[f64]) -> f64) -> RefArray {
    let mut shape = x.shape.clone();
    axes.iter().for_each(|&a| shape[a] = 1);
    RefArray::from_fn(&shape, |out| {
        let sub: Vec<usize> = axes.iter().map(|&a| x.shape[a]).collect();
        let mut items = Vec::new();
        let mut idx = out.to_vec();
        let count: usize = sub.iter().product();
        let mut pos = vec![0; sub.len()];
        for _ in 0..count {
            for (k, &a) in axes.iter().enumerate() {
                idx[a] = pos[k];
            }
            items.push(x.at(&idx));
            for k in (0..sub.len()).rev() {
                pos[k] += 1;
                if pos[k] < sub[k] {
                    break;
                }
                pos[k] = 0;
            }
        }
        combine(&items)
    })
}

/// How one input of a case is laid out in memory.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    Contiguous,
    /// A non-contiguous view: axes reversed over transposed storage (rank >= 2), or every other
    /// element of a larger buffer (rank 1).
    Strided,
}

#[derive(Clone, Debug)]
pub struct InputSpec {
    pub shape: Vec<usize>,
    pub lo: f32,
    pub hi: f32,
    pub layout: Layout,
}

impl InputSpec {
    pub fn new(shape: &[usize]) -> Self {
        InputSpec { shape: shape.to_vec(), lo: -2.0, hi: 2.0, layout: Layout::Contiguous }
    }
    pub fn range(mut self, lo: f32, hi: f32) -> Self {
        (self.lo, self.hi) = (lo, hi);
        self
    }
    pub fn layout(mut self, layout: Layout) -> Self {
        self.layout = layout;
        self
    }
    pub fn strided(self, strided: bool) -> Self {
        self.layout(if strided { Layout::Strided } else { Layout::Contiguous })
    }
}

/// A tensor with logical values `values` in the requested layout.
pub fn make_tensor(values: &[f32], shape: &[usize], layout: Layout) -> Tensor {
    let plain = Tensor::from_vec(values.to_vec(), shape).expect("case values fit the shape");
    let t = match (layout, shape.len()) {
        (Layout::Contiguous, _) | (_, 0) => plain,
        (Layout::Strided, 1) => {
            let padded: Vec<f32> = values.iter().flat_map(|&v| [v, f32::NAN]).collect();
            Tensor::from_vec(padded, &[shape[0], 2]).unwrap().narrow(1, 0, 1).unwrap().squeeze(1).unwrap()
        }
        (Layout::Strided, rank) => {
            let reversed: Vec<usize> = (0..rank).rev().collect();
            let stored = plain.permute(&reversed).unwrap().to_vec();
            let rev_shape: Vec<usize> = reversed.iter().map(|&a| shape[a]).collect();
            Tensor::from_vec(stored, &rev_shape).unwrap().permute(&reversed).unwrap()
        }
    };
    debug_assert_eq!(
        t.to_vec().iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        values.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
    t
}

type Forward<'a> = Box<dyn Fn(&[Tensor]) -> Result<Tensor> + 'a>;
type Reference<'a> = Box<dyn Fn(&[RefArray]) -> RefArray + 'a>;

/// One op under test.
pub struct OpCase<'a> {
    pub name: String,
    pub inputs: Vec<InputSpec>,
    pub forward: Forward<'a>,
    pub reference: Reference<'a>,
    pub forward_tol: Tolerance,
    pub grad_tol: Tolerance,
    /// Inputs that get no gradient (e.g. fixed targets).
    pub constant_inputs: Vec<usize>,
}

impl<'a> OpCase<'a> {
    pub fn new(
        name: impl Into<String>,
        inputs: Vec<InputSpec>,
        forward: impl Fn(&[Tensor]) -> Result<Tensor> + 'a,
        reference: impl Fn(&[RefArray]) -> RefArray + 'a,
    ) -> Self {
        OpCase {
            name: name.into(),
            inputs,
            forward: Box::new(forward),
            reference: Box::new(reference),
            forward_tol: Tolerance::FORWARD,
            grad_tol: Tolerance::GRADIENT,
            constant_inputs: vec![],
        }
    }

    pub fn constant(mut self, input: usize) -> Self {
        self.constant_inputs.push(input);
        self
    }

    /// Runs the forward and gradient comparisons with inputs drawn from `seed`; panics with the case
    /// name, input, element and both values on the first mismatch.
    pub fn check(&self, seed: u64) {
        let mut rng = Rng::new(seed);
        let values: Vec<Vec<f32>> = self
            .inputs
            .iter()
            .map(|s| (0..s.shape.iter().product()).map(|_| rng.uniform_range(s.lo, s.hi)).collect())
            .collect();
        let tensors: Vec<Tensor> = self
            .inputs
            .iter()
            .zip(&values)
            .enumerate()
            .map(|(i, (s, v))| {
                let t = make_tensor(v, &s.shape, s.layout);
                if self.constant_inputs.contains(&i) {
                    t
                } else {
                    t.requires_grad()
                }
            })
            .collect();
        let refs: Vec<RefArray> = self
            .inputs
            .iter()
            .zip(&values)
            .map(|(s, v)| RefArray { shape: s.shape.clone(), data: v.iter().map(|&x| x as f64).collect() })
            .collect();
        let name = &self.name;
        let shapes: Vec<&Vec<usize>> = self.inputs.iter().map(|s| &s.shape).collect();

        let out =
            (self.forward)(&tensors).unwrap_or_else(|e| panic!("{name} {shapes:?}: forward failed: {e}"));
        let want = (self.reference)(&refs);
        assert_eq!(out.shape(), want.shape.as_slice(), "{name} {shapes:?}: output shape");
        for (j, (&got, &w)) in out.values().iter().zip(&want.data).enumerate() {
            assert!(
                self.forward_tol.accepts(got as f64, w),
                "{name} {shapes:?}: forward element {j}: got {got}, reference {w}"
            );
        }

        let weights: Vec<f64> = (0..want.data.len()).map(|_| rng.normal() as f64).collect();
        let w = Tensor::from_vec(weights.iter().map(|&x| x as f32).collect(), out.shape()).unwrap();
        out.mul(&w).unwrap().sum_all().backward().unwrap();
        let loss = |refs: &[RefArray]| -> f64 {
            (self.reference)(refs).data.iter().zip(&weights).map(|(a, b)| a * b).sum()
        };
        for (i, t) in tensors.iter().enumerate() {
            if self.constant_inputs.contains(&i) {
                continue;
            }
            let grad = t.grad().map(|g| g.to_vec()).unwrap_or_else(|| vec![0.0; t.numel()]);
            assert_eq!(grad.len(), t.numel(), "{name}: gradient size of input {i}");
            for (j, &autodiff) in grad.iter().enumerate() {
                let h = 1e-6 * (1.0 + refs[i].data[j].abs());
                let mut shifted = refs.clone();
                shifted[i].data[j] += h;
                let up = loss(&shifted);
                shifted[i].data[j] -= 2.0 * h;
                let down = loss(&shifted);
                let numeric = (up - down) / (2.0 * h);
                assert!(
                    self.grad_tol.accepts(autodiff as f64, numeric),
                    "{name} {shapes:?}: d/d input {i} element {j}: autodiff {autodiff}, finite difference {numeric}"
                );
            }
        }
    }
}
