//! Safetensors files of named tensors: whole-model save (F32, F16 or BF16, [`StorageDtype`], committed by
//! [`crate::fs::write_atomic`], the same bytes on every run) and a checked load (any of the three,
//! converted to f32).
//!
//! Loading into a built model checks every name, dtype and shape against the model and reports every
//! mismatch in one error; nothing is assigned unless all of them match. Building a model straight from
//! a file goes through [`super::VarBuilder::from_safetensors`].

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use super::half::{bf16_to_f32, f16_to_f32, f32_to_bf16, f32_to_f16};
use super::Module;
use crate::tensor::Tensor;

#[derive(Debug, thiserror::Error)]
pub enum IoError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: not a valid safetensors file: {detail}")]
    Format { path: PathBuf, detail: String },
    #[error("{path}: {} problem(s) loading into the model:\n  {}", problems.len(), problems.join("\n  "))]
    Mismatch { path: PathBuf, problems: Vec<String> },
    #[error("two tensors are both named `{0}`")]
    DuplicateName(String),
}

impl From<crate::fs::WriteError> for IoError {
    fn from(e: crate::fs::WriteError) -> Self {
        IoError::Io { path: e.path, source: e.source }
    }
}

/// A tensor read from a file: row-major f32 values and their shape.
#[derive(Clone, Debug, PartialEq)]
pub struct StoredTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// How tensors are stored in a file; F16 and BF16 round each value to nearest, ties to even.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StorageDtype {
    F32,
    F16,
    Bf16,
}

impl StorageDtype {
    fn dtype(self) -> Dtype {
        match self {
            StorageDtype::F32 => Dtype::F32,
            StorageDtype::F16 => Dtype::F16,
            StorageDtype::Bf16 => Dtype::BF16,
        }
    }

    /// Little-endian bytes of `values` in this format.
    fn encode(self, values: &[f32]) -> Vec<u8> {
        match self {
            StorageDtype::F32 => values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            StorageDtype::F16 => values.iter().flat_map(|&v| f32_to_f16(v).to_le_bytes()).collect(),
            StorageDtype::Bf16 => values.iter().flat_map(|&v| f32_to_bf16(v).to_le_bytes()).collect(),
        }
    }
}

/// Serialises named tensors (as F32) with string metadata and writes them atomically.
pub fn save_tensors(
    path: &Path,
    tensors: &[(String, Tensor)],
    metadata: HashMap<String, String>,
) -> Result<(), IoError> {
    save_tensors_as(path, tensors, metadata, StorageDtype::F32)
}

/// [`save_tensors`] storing every tensor as `dtype`.
pub fn save_tensors_as(
    path: &Path,
    tensors: &[(String, Tensor)],
    metadata: HashMap<String, String>,
    dtype: StorageDtype,
) -> Result<(), IoError> {
    let mut bytes: BTreeMap<&str, (Vec<usize>, Vec<u8>)> = BTreeMap::new();
    for (name, t) in tensors {
        let data = dtype.encode(&t.values());
        if bytes.insert(name, (t.shape().to_vec(), data)).is_some() {
            return Err(IoError::DuplicateName(name.clone()));
        }
    }
    let format =
        |e: safetensors::SafeTensorError| IoError::Format { path: path.to_path_buf(), detail: e.to_string() };
    let views: Vec<(&str, TensorView)> = bytes
        .iter()
        .map(|(name, (shape, data))| {
            Ok((*name, TensorView::new(dtype.dtype(), shape.clone(), data).map_err(format)?))
        })
        .collect::<Result<_, IoError>>()?;
    let meta = (!metadata.is_empty()).then_some(metadata);
    let serialized = safetensors::serialize(views, meta).map_err(format)?;
    Ok(crate::fs::write_atomic(path, &canonical_header(serialized))?)
}

/// The file with its JSON header's keys sorted (the safetensors crate writes metadata in `HashMap` order,
/// which changes from run to run), re-padded with spaces to 8 bytes as the format requires, so the same
/// tensors and metadata always give the same bytes. Tensor offsets are relative to the data, so they hold.
fn canonical_header(file: Vec<u8>) -> Vec<u8> {
    fn sorted(value: serde_json::Value) -> serde_json::Value {
        match value {
            serde_json::Value::Object(map) => {
                let entries: BTreeMap<String, serde_json::Value> =
                    map.into_iter().map(|(k, v)| (k, sorted(v))).collect();
                serde_json::Value::Object(entries.into_iter().collect())
            }
            other => other,
        }
    }
    let header_len = u64::from_le_bytes(file[..8].try_into().expect("8-byte length")) as usize;
    let header: serde_json::Value =
        serde_json::from_slice(&file[8..8 + header_len]).expect("the crate wrote valid JSON");
    let mut json = serde_json::to_vec(&sorted(header)).expect("JSON serialises");
    json.resize(json.len().next_multiple_of(8), b' ');
    let mut out = Vec::with_capacity(8 + json.len() + file.len() - 8 - header_len);
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    out.extend_from_slice(&file[8 + header_len..]);
    out
}

/// Named tensors and string metadata of one file.
pub type TensorFile = (BTreeMap<String, StoredTensor>, HashMap<String, String>);

/// Reads every tensor of a safetensors file (F32, F16 or BF16, as f32) and its metadata.
pub fn load_tensors(path: &Path) -> Result<TensorFile, IoError> {
    let bytes = std::fs::read(path).map_err(|source| IoError::Io { path: path.to_path_buf(), source })?;
    parse_tensors(&bytes, path)
}

/// Parses safetensors bytes (F32, F16 or BF16 tensors, widened to f32); `path` only names the source in
/// errors.
pub fn parse_tensors(bytes: &[u8], path: &Path) -> Result<TensorFile, IoError> {
    let format = |detail: String| IoError::Format { path: path.to_path_buf(), detail };
    let file = SafeTensors::deserialize(bytes).map_err(|e| format(e.to_string()))?;
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| format(e.to_string()))?;
    let mut out = BTreeMap::new();
    let mut problems = Vec::new();
    for (name, view) in file.tensors() {
        let bytes = view.data();
        let halves = || bytes.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]]));
        let data = match view.dtype() {
            Dtype::F32 => {
                bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
            }
            Dtype::F16 => halves().map(f16_to_f32).collect(),
            Dtype::BF16 => halves().map(bf16_to_f32).collect(),
            other => {
                problems.push(format!("`{name}`: dtype {other:?} in file, expected F32, F16 or BF16"));
                continue;
            }
        };
        out.insert(name, StoredTensor { shape: view.shape().to_vec(), data });
    }
    if !problems.is_empty() {
        return Err(IoError::Mismatch { path: path.to_path_buf(), problems });
    }
    Ok((out, header.metadata().clone().unwrap_or_default()))
}

/// Saves every parameter of `model` under its hierarchical name, as F32.
pub fn save_model(model: &dyn Module, path: &Path) -> Result<(), IoError> {
    save_model_as(model, path, StorageDtype::F32)
}

/// [`save_model`] storing the parameters as `dtype`.
pub fn save_model_as(model: &dyn Module, path: &Path, dtype: StorageDtype) -> Result<(), IoError> {
    let named: Vec<(String, Tensor)> = model.named_params().into_iter().map(|(n, p)| (n, p.get())).collect();
    save_tensors_as(path, &named, HashMap::new(), dtype)
}

/// Assigns `stored` tensors named `prefix + parameter name` to `model`'s parameters after checking
/// every name and shape; with `strict`, tensors under `prefix` that the model lacks are errors too.
pub fn assign_checked(
    model: &dyn Module,
    stored: &BTreeMap<String, StoredTensor>,
    prefix: &str,
    strict: bool,
    path: &Path,
) -> Result<(), IoError> {
    let params = model.named_params();
    let mut problems = Vec::new();
    for (name, param) in &params {
        let key = format!("{prefix}{name}");
        match stored.get(&key) {
            None => {
                problems.push(format!("missing tensor `{key}` (model expects shape {:?})", param.shape()))
            }
            Some(t) if t.shape != param.shape() => problems.push(format!(
                "`{key}`: shape {:?} in file, model expects {:?}",
                t.shape,
                param.shape()
            )),
            Some(_) => {}
        }
    }
    if strict {
        let known: std::collections::HashSet<String> =
            params.iter().map(|(n, _)| format!("{prefix}{n}")).collect();
        for (key, t) in stored.range(prefix.to_string()..).take_while(|(k, _)| k.starts_with(prefix)) {
            if !known.contains(key) {
                problems.push(format!("unexpected tensor `{key}` (shape {:?}) is not in the model", t.shape));
            }
        }
    }
    if !problems.is_empty() {
        return Err(IoError::Mismatch { path: path.to_path_buf(), problems });
    }
    for (name, param) in params {
        let values = stored[&format!("{prefix}{name}")].data.clone();
        param.set(values).expect("shape checked above");
    }
    Ok(())
}

/// Loads a file written by [`save_model`] into `model`, failing (and changing nothing) unless the
/// file holds exactly the model's names with the model's shapes.
pub fn load_model(model: &dyn Module, path: &Path) -> Result<(), IoError> {
    let (stored, _) = load_tensors(path)?;
    assign_checked(model, &stored, "", true, path)
}
