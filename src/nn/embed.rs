//! Token embeddings: a learned table looked up by id.

use super::{BuildResult, Init, Param, VarBuilder};
use crate::tensor::{IndexTensor, Result, Tensor};

/// A learned table `weight: [V, D]` looked up by token id.
#[derive(Clone)]
pub struct Embedding {
    pub weight: Param,
}

impl Embedding {
    /// N(0, 1) rows, as PyTorch's default.
    pub fn new(vb: &VarBuilder, vocab: usize, dim: usize) -> BuildResult<Embedding> {
        Embedding::with_init(vb, vocab, dim, Init::Normal { std: 1.0 })
    }

    pub fn with_init(vb: &VarBuilder, vocab: usize, dim: usize, init: Init) -> BuildResult<Embedding> {
        Ok(Embedding { weight: vb.get("weight", &[vocab, dim], init)? })
    }

    /// `ids` of any shape -> `ids.shape + [D]`.
    pub fn forward(&self, ids: &IndexTensor) -> Result<Tensor> {
        self.weight.get().embedding(ids)
    }
}
