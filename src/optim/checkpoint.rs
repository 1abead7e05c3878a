//! Training checkpoints: model weights, optimiser state, EMA weights, step, RNG state and the caller's
//! progress data in one safetensors file (committed by [`crate::fs::write_atomic`]), so a resumed run
//! continues bit-identically.
//!
//! Layout: tensors `model.<param>`, `<optimizer kind>.<slot>.<param>` (AdamW: `adamw.m.<param>`,
//! `adamw.v.<param>`), `ema.<param>`; the string metadata key `rigel.checkpoint` holds JSON with the
//! format, step, RNG state, the optimiser's kind, metadata and slot list, the EMA decay, and `extra`
//! (whatever the caller keeps there, e.g. the trainer's data position).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Ema, Optimizer, OptimizerState, StateError};
use crate::nn::io::{assign_checked, load_tensors, save_tensors, IoError, StoredTensor};
use crate::nn::Module;
use crate::rng::{Rng, RngState};
use crate::tensor::Tensor;

const METADATA_KEY: &str = "rigel.checkpoint";
const FORMAT: u32 = 2;

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{path}: bad checkpoint: {detail}")]
    Invalid { path: PathBuf, detail: String },
    #[error("{path}: {source}")]
    Optimizer { path: PathBuf, source: StateError },
}

#[derive(Serialize, Deserialize)]
struct OptimizerMeta {
    kind: String,
    meta: serde_json::Value,
    /// `(slot, parameter)` of every stored state vector.
    slots: Vec<(String, String)>,
}

#[derive(Serialize, Deserialize)]
struct Metadata {
    format: u32,
    step: u64,
    rng: RngState,
    optimizer: OptimizerMeta,
    ema_decay: Option<f32>,
    extra: serde_json::Value,
}

/// Where a run stands besides its weights and optimiser: the step, its random stream and the
/// caller's own data.
#[derive(Clone, Debug, PartialEq)]
pub struct Progress {
    pub step: u64,
    pub rng: Rng,
    pub extra: serde_json::Value,
}

/// What a checkpoint restores besides the model weights and the optimiser.
#[derive(Clone, Debug, PartialEq)]
pub struct Resumed {
    pub progress: Progress,
    pub ema: Option<Ema>,
}

fn tensor(data: &[f32]) -> Tensor {
    Tensor::from_vec(data.to_vec(), &[data.len()]).expect("1-D")
}

/// Writes the full training state to `path` (atomically and durably, through `nn::io::save_tensors`).
pub fn save_checkpoint(
    path: &Path,
    model: &dyn Module,
    optimizer: &dyn Optimizer,
    ema: Option<&Ema>,
    progress: &Progress,
) -> Result<(), CheckpointError> {
    let mut tensors: Vec<(String, Tensor)> = Vec::new();
    for (name, p) in model.named_params() {
        tensors.push((format!("model.{name}"), p.get()));
    }
    let state = optimizer.save_state();
    for (slot, name, values) in &state.slots {
        tensors.push((format!("{}.{slot}.{name}", state.kind), tensor(values)));
    }
    if let Some(ema) = ema {
        tensors.extend(ema.shadow.iter().map(|(name, s)| (format!("ema.{name}"), tensor(s))));
    }
    let meta = Metadata {
        format: FORMAT,
        step: progress.step,
        rng: progress.rng.state(),
        optimizer: OptimizerMeta {
            slots: state.slots.iter().map(|(slot, name, _)| (slot.clone(), name.clone())).collect(),
            kind: state.kind,
            meta: state.meta,
        },
        ema_decay: ema.map(|e| e.decay),
        extra: progress.extra.clone(),
    };
    let json = serde_json::to_string(&meta).expect("metadata serialises");
    save_tensors(path, &tensors, HashMap::from([(METADATA_KEY.to_string(), json)]))?;
    Ok(())
}

/// Loads weights into `model` and state into `optimizer` (names and sizes checked; on error
/// neither changes) and returns the rest.
pub fn load_checkpoint(
    path: &Path,
    model: &dyn Module,
    optimizer: &mut dyn Optimizer,
) -> Result<Resumed, CheckpointError> {
    let invalid = |detail: String| CheckpointError::Invalid { path: path.to_path_buf(), detail };
    let (stored, metadata) = load_tensors(path)?;
    let json = metadata.get(METADATA_KEY).ok_or_else(|| invalid(format!("no `{METADATA_KEY}` metadata")))?;
    let meta: Metadata = serde_json::from_str(json).map_err(|e| invalid(e.to_string()))?;
    if meta.format != FORMAT {
        return Err(invalid(format!("unknown format {}", meta.format)));
    }
    let sizes: HashMap<String, usize> =
        model.named_params().into_iter().map(|(n, p)| (n, p.get().numel())).collect();
    let fetch = |key: String, name: &str| -> Result<Vec<f32>, CheckpointError> {
        let want =
            *sizes.get(name).ok_or_else(|| invalid(format!("state for unknown parameter `{name}`")))?;
        match stored.get(&key) {
            Some(StoredTensor { data, .. }) if data.len() == want => Ok(data.clone()),
            Some(t) => Err(invalid(format!("`{key}` has {} values, parameter has {want}", t.data.len()))),
            None => Err(invalid(format!("missing tensor `{key}`"))),
        }
    };
    let OptimizerMeta { kind, meta: optimizer_meta, slots } = meta.optimizer;
    let slots = slots
        .into_iter()
        .map(|(slot, name)| Ok((slot.clone(), name.clone(), fetch(format!("{kind}.{slot}.{name}"), &name)?)))
        .collect::<Result<_, CheckpointError>>()?;
    let ema = match meta.ema_decay {
        Some(decay) => {
            let shadow: BTreeMap<String, Vec<f32>> = stored
                .keys()
                .filter_map(|key| key.strip_prefix("ema."))
                .map(|n| Ok((n.to_string(), fetch(format!("ema.{n}"), n)?)))
                .collect::<Result<_, CheckpointError>>()?;
            Some(Ema { decay, shadow })
        }
        None => None,
    };
    let before = optimizer.save_state();
    optimizer
        .load_state(OptimizerState { kind, meta: optimizer_meta, slots })
        .map_err(|source| CheckpointError::Optimizer { path: path.to_path_buf(), source })?;
    if let Err(e) = assign_checked(model, &stored, "model.", true, path) {
        optimizer.load_state(before).expect("an optimizer loads the state it saved");
        return Err(e.into());
    }
    let progress = Progress { step: meta.step, rng: Rng::from_state(meta.rng), extra: meta.extra };
    Ok(Resumed { progress, ema })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::{Forward, Init, Linear, ParamStore, VarBuilder};
    use crate::optim::{AdamW, AdamWConfig, Sgd, SgdConfig};

    /// A bias-free linear layer and its parameters.
    fn linear(input: usize, output: usize, seed: u64) -> (Linear, ParamStore) {
        let vb = VarBuilder::seeded(seed);
        (Linear::with_init(&vb, input, output, Init::XavierUniform, None).unwrap(), vb.params())
    }

    #[test]
    fn a_checkpoint_restores_its_optimizer_and_refuses_a_misfit_without_changing_anything() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.safetensors");
        let (model, model_params) = linear(2, 2, 0);
        let x = Tensor::from_vec(vec![1.0, -2.0], &[1, 2]).unwrap();
        model.forward(&x).unwrap().sum_all().backward().unwrap();
        let mut adam = AdamW::new(AdamWConfig::default());
        adam.step(&model_params, 0.1);
        let progress = Progress { step: 1, rng: Rng::new(3), extra: serde_json::json!({ "position": 8 }) };
        save_checkpoint(&path, &model_params, &adam, None, &progress).unwrap();

        let (other, other_params) = linear(2, 2, 1);
        let before = other.weight.get().to_vec();
        let mut sgd = Sgd::new(SgdConfig { momentum: 0.9, weight_decay: 0.0 }, 0.1);
        let err = load_checkpoint(&path, &other_params, &mut sgd).unwrap_err().to_string();
        assert!(err.contains("run.safetensors") && err.contains("`adamw`"), "{err}");
        assert_eq!(other.weight.get().to_vec(), before);

        // Same sizes, other shape: the optimiser state fits, the weights do not; both stay as they were.
        let (_, transposed) = linear(4, 1, 2);
        let mut fresh = AdamW::new(AdamWConfig::default());
        assert!(load_checkpoint(&path, &transposed, &mut fresh).is_err());
        assert_eq!(fresh, AdamW::new(AdamWConfig::default()));

        let mut restored = AdamW::new(AdamWConfig { weight_decay: 0.5, ..Default::default() });
        let resumed = load_checkpoint(&path, &other_params, &mut restored).unwrap();
        assert_eq!((restored, resumed.progress, resumed.ema), (adam, progress, None));
        assert_eq!(other.weight.get().to_vec(), model.weight.get().to_vec());
    }
}
