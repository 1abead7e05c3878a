//! Training checkpoints: model weights, AdamW moments, EMA weights, step and RNG state in one
//! safetensors file (committed by [`crate::fs::write_atomic`]), so a resumed run continues bit-identically.
//!
//! Layout: tensors `model.<param>`, `adamw.m.<param>`, `adamw.v.<param>`, `ema.<param>`; the string
//! metadata key `rigel.checkpoint` holds JSON with the step, RNG state, AdamW config and per-parameter
//! step counts, and the EMA decay.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{AdamState, AdamW, AdamWConfig, Ema};
use crate::nn::io::{assign_checked, load_tensors, save_tensors, IoError, StoredTensor};
use crate::nn::Module;
use crate::rng::{Rng, RngState};
use crate::tensor::Tensor;

const METADATA_KEY: &str = "rigel.checkpoint";

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{path}: bad checkpoint: {detail}")]
    Invalid { path: PathBuf, detail: String },
}

#[derive(Serialize, Deserialize)]
struct Metadata {
    format: u32,
    step: u64,
    rng: RngState,
    adamw: AdamWConfig,
    adam_steps: BTreeMap<String, u64>,
    ema_decay: Option<f32>,
}

/// What a checkpoint restores besides the model weights.
#[derive(Clone, Debug, PartialEq)]
pub struct Resumed {
    pub step: u64,
    pub rng: Rng,
    pub optimizer: AdamW,
    pub ema: Option<Ema>,
}

fn tensor(data: &[f32]) -> Tensor {
    Tensor::from_vec(data.to_vec(), &[data.len()]).expect("1-D")
}

/// Writes the full training state to `path` (atomically and durably, through `nn::io::save_tensors`).
pub fn save_checkpoint(
    path: &Path,
    model: &dyn Module,
    optimizer: &AdamW,
    ema: Option<&Ema>,
    step: u64,
    rng: &Rng,
) -> Result<(), CheckpointError> {
    let mut tensors: Vec<(String, Tensor)> = Vec::new();
    for (name, p) in model.named_params() {
        tensors.push((format!("model.{name}"), p.get()));
    }
    for (name, st) in &optimizer.state {
        tensors.push((format!("adamw.m.{name}"), tensor(&st.m)));
        tensors.push((format!("adamw.v.{name}"), tensor(&st.v)));
    }
    if let Some(ema) = ema {
        tensors.extend(ema.shadow.iter().map(|(name, s)| (format!("ema.{name}"), tensor(s))));
    }
    let meta = Metadata {
        format: 1,
        step,
        rng: rng.state(),
        adamw: optimizer.config,
        adam_steps: optimizer.state.iter().map(|(n, s)| (n.clone(), s.step)).collect(),
        ema_decay: ema.map(|e| e.decay),
    };
    let json = serde_json::to_string(&meta).expect("metadata serialises");
    save_tensors(path, &tensors, HashMap::from([(METADATA_KEY.to_string(), json)]))?;
    Ok(())
}

/// Loads weights into `model` (names and shapes checked) and returns the rest of the state.
pub fn load_checkpoint(path: &Path, model: &dyn Module) -> Result<Resumed, CheckpointError> {
    let invalid = |detail: String| CheckpointError::Invalid { path: path.to_path_buf(), detail };
    let (stored, metadata) = load_tensors(path)?;
    let json = metadata.get(METADATA_KEY).ok_or_else(|| invalid(format!("no `{METADATA_KEY}` metadata")))?;
    let meta: Metadata = serde_json::from_str(json).map_err(|e| invalid(e.to_string()))?;
    if meta.format != 1 {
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
    let mut optimizer = AdamW::new(meta.adamw);
    for (name, &step) in &meta.adam_steps {
        let (m, v) = (fetch(format!("adamw.m.{name}"), name)?, fetch(format!("adamw.v.{name}"), name)?);
        optimizer.state.insert(name.clone(), AdamState { step, m, v });
    }
    let ema = match meta.ema_decay {
        Some(decay) => {
            let shadow = sizes
                .keys()
                .map(|n| Ok((n.clone(), fetch(format!("ema.{n}"), n)?)))
                .collect::<Result<_, CheckpointError>>()?;
            Some(Ema { decay, shadow })
        }
        None => None,
    };
    assign_checked(model, &stored, "model.", true, path)?;
    Ok(Resumed { step: meta.step, rng: Rng::from_state(meta.rng), optimizer, ema })
}
