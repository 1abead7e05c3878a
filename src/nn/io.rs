//! Safetensors files of named tensors: whole-model save (F32, F16 or BF16, [`StorageDtype`]) and a
//! checked load (any of the three, converted to f32), plus the atomic write (temp file in the same
//! directory, then rename) every file writer of Rigel uses.
//!
//! Loading into a built model checks every name, dtype and shape against the model and reports every
//! mismatch in one error; nothing is assigned unless all of them match. Building a model straight from
//! a file goes through [`super::VarBuilder::from_safetensors`].

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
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

/// Writes `bytes` to `path` through a temporary sibling file and a rename, so readers never see a
/// partial file and a failed write leaves any old file in place.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), IoError> {
    let io = |source| IoError::Io { path: path.to_path_buf(), source };
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().ok_or_else(|| io(std::io::Error::other("path has no file name")))?;
    let tmp = dir.join(format!(".{}.tmp{}", name.to_string_lossy(), std::process::id()));
    let result = (|| {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io)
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
    write_atomic(path, &serialized)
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
