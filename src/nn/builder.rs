//! Parameter sources (candle's `VarBuilder`): layers are built from a [`VarBuilder`] that names each
//! parameter where it is created (`vb.pp("blocks").pp(3).get("weight", &[out, in], init)` is
//! `blocks.3.weight`) and either initialises it from a seed or reads it from a safetensors file, so the
//! layout of a checkpoint is the layout of the code and nothing is named twice.
//!
//! Every parameter a builder creates is recorded, with its full name and in creation order, in the
//! [`ParamStore`] its children share; the store is the model's parameter list for optimisers, saving and
//! gradient zeroing (it implements [`Module`]).
//!
//! Seeded initialisation draws each parameter from its own stream of the root RNG, keyed by its full
//! name, so a parameter's initial values depend on the seed and its name only, not on build order.
//! A file source converts F16 and BF16 to f32 on load ([`super::half`]) and checks each shape where the
//! parameter is created; [`VarBuilder::finish`] then rejects tensors of the file the model never asked
//! for. The file is read into memory once and each tensor moved out as it is claimed (a memory map
//! would need `unsafe` outside the kernels crate, and half-precision tensors need an f32 copy anyway).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use super::io::{load_tensors, IoError, StoredTensor};
use super::{Init, Module, Param};
use crate::rng::Rng;
use crate::tensor::{Tensor, TensorError};

/// Errors of building a layer: a parameter the source cannot supply, or inconsistent layer sizes.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error(transparent)]
    Tensor(#[from] TensorError),
}

pub type BuildResult<T> = std::result::Result<T, BuildError>;

/// The named parameters created by one builder tree, in creation order; cheap to clone (shared).
#[derive(Clone, Default)]
pub struct ParamStore(Arc<Mutex<Vec<(String, Param)>>>);

impl ParamStore {
    fn insert(&self, name: String, param: Param) -> Result<(), IoError> {
        let mut params = self.0.lock().unwrap_or_else(|e| e.into_inner());
        if params.iter().any(|(n, _)| *n == name) {
            return Err(IoError::DuplicateName(name));
        }
        params.push((name, param));
        Ok(())
    }
}

impl Module for ParamStore {
    fn named_params(&self) -> Vec<(String, Param)> {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }
}

enum Source {
    Seeded(Rng),
    /// Tensors of `path` not yet claimed by a parameter.
    File {
        path: PathBuf,
        tensors: Mutex<BTreeMap<String, StoredTensor>>,
    },
}

/// Names, creates and records parameters under a prefix; see the module doc.
#[derive(Clone)]
pub struct VarBuilder {
    prefix: String,
    source: Arc<Source>,
    store: ParamStore,
}

/// FNV-1a of a parameter name: the stream its initial values are drawn from.
fn name_stream(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3))
}

impl VarBuilder {
    /// Initialises every parameter by its [`Init`] from streams of `Rng::new(seed)`.
    pub fn seeded(seed: u64) -> VarBuilder {
        VarBuilder::with_source(Source::Seeded(Rng::new(seed)))
    }

    /// Reads every parameter from a safetensors file (F32, F16 or BF16); the initialisers are ignored.
    pub fn from_safetensors(path: &Path) -> Result<VarBuilder, IoError> {
        let (tensors, _) = load_tensors(path)?;
        Ok(VarBuilder::from_tensors(tensors, path))
    }

    /// Reads parameters from already parsed tensors; `path` names their source in errors.
    pub fn from_tensors(tensors: BTreeMap<String, StoredTensor>, path: &Path) -> VarBuilder {
        VarBuilder::with_source(Source::File { path: path.to_path_buf(), tensors: Mutex::new(tensors) })
    }

    fn with_source(source: Source) -> VarBuilder {
        VarBuilder { prefix: String::new(), source: Arc::new(source), store: ParamStore::default() }
    }

    /// A builder for the child `name` (a field name or a list index): `prefix.name`.
    pub fn pp(&self, name: impl std::fmt::Display) -> VarBuilder {
        let prefix =
            if self.prefix.is_empty() { name.to_string() } else { format!("{}.{name}", self.prefix) };
        VarBuilder { prefix, ..self.clone() }
    }

    /// The full name of `name` under this builder.
    fn full_name(&self, name: &str) -> String {
        self.pp(name).prefix
    }

    /// Creates, records and returns the parameter `prefix.name` of `shape`: drawn by `init` from a
    /// seeded source, or read (and shape-checked) from a file source.
    pub fn get(&self, name: &str, shape: &[usize], init: Init) -> BuildResult<Param> {
        let full = self.full_name(name);
        let value = match &*self.source {
            Source::Seeded(rng) => init.tensor(shape, &mut rng.split(name_stream(&full))),
            Source::File { path, tensors } => {
                let mut tensors = tensors.lock().unwrap_or_else(|e| e.into_inner());
                let mismatch =
                    |problem: String| IoError::Mismatch { path: path.clone(), problems: vec![problem] };
                let stored = match tensors.get(&full) {
                    None => {
                        return Err(mismatch(format!(
                            "missing tensor `{full}` (model expects shape {shape:?})"
                        ))
                        .into())
                    }
                    Some(t) if t.shape != shape => {
                        return Err(mismatch(format!(
                            "`{full}`: shape {:?} in file, model expects {shape:?}",
                            t.shape
                        ))
                        .into())
                    }
                    Some(_) => tensors.remove(&full).expect("present"),
                };
                Tensor::from_vec(stored.data, shape)?
            }
        };
        let param = Param::new(value);
        self.store.insert(full, param.clone())?;
        Ok(param)
    }

    /// The parameters created so far by this builder and every builder derived from the same root.
    pub fn params(&self) -> ParamStore {
        self.store.clone()
    }

    /// Ends a build: for a file source, every tensor under this builder's prefix must have been
    /// claimed (otherwise the file is not this model's), reported all at once.
    pub fn finish(&self) -> Result<ParamStore, IoError> {
        if let Source::File { path, tensors } = &*self.source {
            let tensors = tensors.lock().unwrap_or_else(|e| e.into_inner());
            let problems: Vec<String> = tensors
                .iter()
                .filter(|(name, _)| self.prefix.is_empty() || name.starts_with(&format!("{}.", self.prefix)))
                .map(|(name, t)| {
                    format!("unexpected tensor `{name}` (shape {:?}) is not in the model", t.shape)
                })
                .collect();
            if !problems.is_empty() {
                return Err(IoError::Mismatch { path: path.clone(), problems });
            }
        }
        Ok(self.params())
    }
}
