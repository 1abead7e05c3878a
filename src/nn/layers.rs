//! Generic dense layers: Linear, LayerNorm, GroupNorm, multi-head RMS norm and an MLP of chosen widths
//! and activation. Each takes its parameters from a [`VarBuilder`] and implements [`Forward`].

use super::{BuildResult, Forward, Init, Param, VarBuilder};
use crate::tensor::{shape_err, Result, Tensor};

/// `y = x W^T + b` over the last axis; `weight: [out, in]` (PyTorch layout), `bias: [out]`.
#[derive(Clone)]
pub struct Linear {
    pub weight: Param,
    pub bias: Option<Param>,
}

impl Linear {
    /// Xavier-uniform weight and zero bias (the TRELLIS default), named `weight` and `bias`.
    pub fn new(vb: &VarBuilder, input: usize, output: usize) -> BuildResult<Linear> {
        Linear::with_init(vb, input, output, Init::XavierUniform, Some(Init::Zeros))
    }

    /// A Linear with the given weight initialiser, and a bias (with its initialiser) unless `None`.
    pub fn with_init(
        vb: &VarBuilder,
        input: usize,
        output: usize,
        weight: Init,
        bias: Option<Init>,
    ) -> BuildResult<Linear> {
        Ok(Linear {
            weight: vb.get("weight", &[output, input], weight)?,
            bias: bias.map(|init| vb.get("bias", &[output], init)).transpose()?,
        })
    }

    pub fn in_features(&self) -> usize {
        self.weight.shape()[1]
    }

    pub fn out_features(&self) -> usize {
        self.weight.shape()[0]
    }

    /// Outputs `start..start + len` only: `x: [.., in] -> [.., len]` by that row block of the weight
    /// (a contiguous view) and of the bias; leading axes are flattened into one GEMM.
    pub fn forward_rows(&self, x: &Tensor, start: usize, len: usize) -> Result<Tensor> {
        let (input, output) = (self.in_features(), self.out_features());
        if x.shape().last() != Some(&input) || start + len > output {
            return shape_err(
                "Linear",
                format!("input {:?}, outputs {start}..{} of {input} -> {output}", x.shape(), start + len),
            );
        }
        let rows = x.numel() / input.max(1);
        // All outputs need no view (whose backward would pad the gradient back to the full shape).
        let block = |p: &Param| match len == output {
            true => Ok(p.get()),
            false => p.get().narrow(0, start, len),
        };
        let y = x.reshape(&[rows, input])?.matmul(&block(&self.weight)?.t()?)?;
        let y = match &self.bias {
            Some(b) => y.add(&block(b)?)?,
            None => y,
        };
        let mut shape = x.shape().to_vec();
        *shape.last_mut().expect("checked rank") = len;
        y.reshape(&shape)
    }
}

impl Forward for Linear {
    /// `x: [.., in] -> [.., out]`; leading axes are flattened into one GEMM.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_rows(x, 0, self.out_features())
    }
}

/// The options of a [`LayerNorm`], named as PyTorch's `nn.LayerNorm` arguments.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LayerNormConfig {
    pub eps: f32,
    /// Learned per-channel `weight` (init 1) and `bias` (init 0).
    pub elementwise_affine: bool,
}

impl LayerNormConfig {
    /// With learned weight and bias.
    pub fn affine(eps: f32) -> LayerNormConfig {
        LayerNormConfig { eps, elementwise_affine: true }
    }

    /// Normalisation only, no parameters.
    pub fn plain(eps: f32) -> LayerNormConfig {
        LayerNormConfig { eps, elementwise_affine: false }
    }
}

/// Layer norm over the last axis, optionally with affine `weight`, `bias` of `[C]`.
#[derive(Clone)]
pub struct LayerNorm {
    pub weight: Option<Param>,
    pub bias: Option<Param>,
    pub eps: f32,
}

impl LayerNorm {
    pub fn new(vb: &VarBuilder, channels: usize, config: LayerNormConfig) -> BuildResult<LayerNorm> {
        let affine =
            |name, init| config.elementwise_affine.then(|| vb.get(name, &[channels], init)).transpose();
        Ok(LayerNorm {
            weight: affine("weight", Init::Ones)?,
            bias: affine("bias", Init::Zeros)?,
            eps: config.eps,
        })
    }
}

impl Forward for LayerNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (w, b) = (self.weight.as_ref().map(Param::get), self.bias.as_ref().map(Param::get));
        x.layer_norm(w.as_ref(), b.as_ref(), self.eps)
    }
}

/// Group norm of `[B, C, *]` with per-channel affine (TRELLIS uses 32 groups, eps 1e-5).
#[derive(Clone)]
pub struct GroupNorm {
    pub groups: usize,
    pub weight: Param,
    pub bias: Param,
    pub eps: f32,
}

impl GroupNorm {
    pub fn new(vb: &VarBuilder, groups: usize, channels: usize, eps: f32) -> BuildResult<GroupNorm> {
        Ok(GroupNorm {
            groups,
            weight: vb.get("weight", &[channels], Init::Ones)?,
            bias: vb.get("bias", &[channels], Init::Zeros)?,
            eps,
        })
    }
}

impl Forward for GroupNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.group_norm(self.groups, Some(&self.weight.get()), Some(&self.bias.get()), self.eps)
    }
}

/// Per-head RMS norm of `[.., H, D]` (qk-norm): `x / |x| * gamma * sqrt(D)`, `gamma: [H, D]` init 1,
/// as TRELLIS `MultiHeadRMSNorm` (`F.normalize(x, dim=-1) * gamma * sqrt(D)`).
#[derive(Clone)]
pub struct MultiHeadRmsNorm {
    pub gamma: Param,
}

impl MultiHeadRmsNorm {
    pub fn new(vb: &VarBuilder, heads: usize, head_dim: usize) -> BuildResult<MultiHeadRmsNorm> {
        Ok(MultiHeadRmsNorm { gamma: vb.get("gamma", &[heads, head_dim], Init::Ones)? })
    }
}

impl Forward for MultiHeadRmsNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        // x / max(|x|, 1e-12) * sqrt(D) equals x / sqrt(mean(x^2)) away from 0; eps keeps 0 finite.
        x.rms_norm(Some(&self.gamma.get()), 1e-24)
    }
}

/// The elementwise nonlinearity between the layers of an [`Mlp`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    Relu,
    /// Exact (erf) GELU.
    Gelu,
    /// GELU's tanh approximation (`nn.GELU(approximate="tanh")`).
    GeluTanh,
    Silu,
}

impl Activation {
    pub fn apply(self, x: &Tensor) -> Tensor {
        match self {
            Activation::Relu => x.relu(),
            Activation::Gelu => x.gelu(),
            Activation::GeluTanh => x.gelu_tanh(),
            Activation::Silu => x.silu(),
        }
    }
}

/// Linears of `widths[0] -> widths[1] -> .. -> widths[n]` with the activation between consecutive ones
/// (none after the last). Named as a PyTorch `nn.Sequential` of alternating Linear and activation
/// modules: the Linears are `0`, `2`, `4`, ...
#[derive(Clone)]
pub struct Mlp {
    pub layers: Vec<Linear>,
    pub activation: Activation,
}

impl Mlp {
    /// Xavier-uniform weights, zero biases.
    pub fn new(vb: &VarBuilder, widths: &[usize], activation: Activation) -> BuildResult<Mlp> {
        Mlp::with_init(vb, widths, activation, Init::XavierUniform)
    }

    /// Weights drawn by `weight`, zero biases.
    pub fn with_init(
        vb: &VarBuilder,
        widths: &[usize],
        activation: Activation,
        weight: Init,
    ) -> BuildResult<Mlp> {
        if widths.len() < 2 {
            return Err(crate::tensor::TensorError::Shape {
                op: "Mlp",
                detail: format!("widths {widths:?} need an input and an output"),
            }
            .into());
        }
        let layers = widths
            .windows(2)
            .enumerate()
            .map(|(i, w)| Linear::with_init(&vb.pp(2 * i), w[0], w[1], weight, Some(Init::Zeros)))
            .collect::<BuildResult<_>>()?;
        Ok(Mlp { layers, activation })
    }
}

impl Forward for Mlp {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (last, hidden) = self.layers.split_last().expect("at least one layer");
        let h =
            hidden.iter().try_fold(x.clone(), |h, layer| Ok(self.activation.apply(&layer.forward(&h)?)))?;
        last.forward(&h)
    }
}
