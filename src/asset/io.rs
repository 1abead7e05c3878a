//! Loading and saving by file name: the format comes from the extension (`.glb`, `.gltf`, `.obj`, RigNet
//! `.txt` paired with its OBJ), every importer's output is checked by [`super::sanity`], and every file is
//! written atomically (a temporary file in the same folder, then a rename), so a failed export leaves
//! nothing behind.

use super::sanity::Limits;
use super::{gltf_export, gltf_import, obj, rignet, AssetError, RiggedAsset};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// File formats Rigel reads and writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Glb,
    /// glTF JSON; Rigel writes it with the buffer embedded as a data URI.
    Gltf,
    Obj,
    /// RigNet rig text (`joints`, `root`, `hier`, `skin` lines) with its mesh in a sibling OBJ.
    RigNet,
}

impl Format {
    pub fn from_path(path: &Path) -> Result<Format, AssetError> {
        let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("glb") => Ok(Format::Glb),
            Some("gltf") => Ok(Format::Gltf),
            Some("obj") => Ok(Format::Obj),
            Some("txt") => Ok(Format::RigNet),
            _ => Err(AssetError::UnknownFormat(path.to_path_buf())),
        }
    }
}

/// What an importer accepts and does.
#[derive(Clone, Debug, Default)]
pub struct ImportOptions {
    pub limits: Limits,
    /// Reduce the skeleton to its deform skeleton (see [`RiggedAsset::deform_skeleton`]).
    pub deform_only: bool,
}

/// An imported asset and what was repaired or left out on the way.
#[derive(Clone, Debug)]
pub struct Imported {
    pub asset: RiggedAsset,
    pub warnings: Vec<String>,
}

/// Loads any supported file with default options, dropping warnings.
///
/// ```
/// let rig = rigel::asset::load("tests/data/clip.gltf")?;
/// assert_eq!(rig.skeleton.as_ref().map(|s| s.joints.len()), Some(3));
/// assert_eq!(rig.animations[0].name, "handmade");
/// # Ok::<(), rigel::asset::AssetError>(())
/// ```
pub fn load(path: impl AsRef<Path>) -> Result<RiggedAsset, AssetError> {
    Ok(load_with(path, &ImportOptions::default())?.asset)
}

/// Loads any supported file.
pub fn load_with(path: impl AsRef<Path>, options: &ImportOptions) -> Result<Imported, AssetError> {
    let path = path.as_ref();
    let mut warnings = Vec::new();
    let read = |p: &Path| std::fs::read(p).map_err(|e| AssetError::io(p, e));
    let mut asset = match Format::from_path(path)? {
        Format::Glb | Format::Gltf => {
            gltf_import::import(&read(path)?, path.parent(), &options.limits, &mut warnings)?
        }
        Format::Obj => obj::import(&read(path)?, &options.limits, &mut warnings)?,
        Format::RigNet => {
            let obj_bytes = read(&rignet::obj_path_for(path))?;
            rignet::import_pair(&obj_bytes, &read(path)?, &options.limits, &mut warnings)?
        }
    };
    if options.deform_only {
        asset = asset.deform_skeleton_reporting(&mut warnings);
    }
    Ok(Imported { asset, warnings })
}

/// Imports glTF JSON or GLB bytes with default options. External buffers cannot be resolved from bytes.
pub fn load_glb_bytes(bytes: &[u8]) -> Result<RiggedAsset, AssetError> {
    Ok(load_gltf_bytes(bytes, None, &ImportOptions::default())?.asset)
}

/// Imports glTF JSON or GLB bytes; `base_dir` resolves external buffer URIs.
pub fn load_gltf_bytes(
    bytes: &[u8],
    base_dir: Option<&Path>,
    options: &ImportOptions,
) -> Result<Imported, AssetError> {
    let mut warnings = Vec::new();
    let mut asset = gltf_import::import(bytes, base_dir, &options.limits, &mut warnings)?;
    if options.deform_only {
        asset = asset.deform_skeleton_reporting(&mut warnings);
    }
    Ok(Imported { asset, warnings })
}

pub use gltf_export::ExportOptions;

/// Saves in the format of the extension, in the asset's source space (`to_source` applied), atomically.
///
/// ```
/// use rigel::asset::{load, save, ExportOptions};
/// let rig = load("tests/data/clip.gltf")?;
/// let dir = tempfile::tempdir()?;
/// save(dir.path().join("rig.glb"), &rig, &ExportOptions::default())?;
/// assert_eq!(load(dir.path().join("rig.glb"))?.animations, rig.animations);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn save(path: impl AsRef<Path>, asset: &RiggedAsset, options: &ExportOptions) -> Result<(), AssetError> {
    let path = path.as_ref();
    let format = Format::from_path(path)?;
    let mut source = asset.clone();
    if source.to_source != glam::Mat4::IDENTITY {
        source.transform(source.to_source);
    }
    match format {
        Format::Glb => write_atomic(path, &gltf_export::to_glb(&source, options)?),
        Format::Gltf => {
            // The buffer is renamed into place first, so a `.gltf` never names a `.bin` that is not there.
            let bin_path = path.with_extension("bin");
            let bin_name = bin_path.file_name().and_then(|n| n.to_str()).ok_or_else(|| {
                AssetError::Export(format!("{}: the buffer's file name is not UTF-8", bin_path.display()))
            })?;
            let (json, bin) = gltf_export::to_gltf(&source, options, bin_name)?;
            write_atomic_files(&[(&bin_path, &bin), (path, &json)])
        }
        Format::Obj => write_atomic(path, &obj::export(&source)?),
        Format::RigNet => {
            let rig = rignet::export(&source)?;
            write_atomic_files(&[(&rignet::obj_path_for(path), &obj::export(&source)?), (path, &rig)])
        }
    }
}

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes `bytes` to a temporary file beside `path`, then renames it over `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), AssetError> {
    write_atomic_files(&[(path, bytes)])
}

/// Writes every file's temporary copy first and renames them into place, in order, only once all were
/// written: a failed write (full disk, bad directory) leaves no file of the set behind.
fn write_atomic_files(files: &[(&Path, &[u8])]) -> Result<(), AssetError> {
    let temp_of = |path: &Path| {
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("out");
        dir.join(format!(
            ".{name}.{}.{}.tmp",
            std::process::id(),
            TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
        ))
    };
    let temps: Vec<PathBuf> = files.iter().map(|(path, _)| temp_of(path)).collect();
    let remove_temps = || temps.iter().for_each(|t| drop(std::fs::remove_file(t)));
    for ((path, bytes), temp) in files.iter().zip(&temps) {
        if let Err(e) = std::fs::write(temp, bytes) {
            remove_temps();
            return Err(AssetError::io(path, e));
        }
    }
    for ((path, _), temp) in files.iter().zip(&temps) {
        if let Err(e) = std::fs::rename(temp, path) {
            remove_temps();
            return Err(AssetError::io(path, e));
        }
    }
    Ok(())
}
