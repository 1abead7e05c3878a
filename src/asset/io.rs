//! Loading and saving by file name: the format comes from the extension (`.glb`, `.gltf`, `.obj`, RigNet
//! `.txt` paired with its OBJ), every importer's output is checked by [`super::sanity`], and every file is
//! committed by [`crate::fs`] (temporary file, fsync, rename, folder fsync), so a failed export leaves
//! nothing behind. Two-file outputs (`.gltf` + buffer, RigNet rig + OBJ) store the second file under a
//! content-derived name that the first names, so a kill at any point leaves the old pair or the new one.

use super::container::percent_decode;
use super::sanity::Limits;
use super::{gltf_export, gltf_import, obj, rignet, AssetError, RiggedAsset};
use crate::fs::{self, Commit, Companion, Oversize};
use std::path::Path;

pub use crate::fs::write_atomic;

/// Largest OBJ file a rig's `mesh` record may name (the default vertex and triangle limits fit in it).
const MAX_RIG_MESH_BYTES: u64 = 1 << 30;

/// File formats Rigel reads and writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Glb,
    /// glTF JSON; Rigel writes its buffer beside it as `NAME.HASH.bin` (content-named, so the `.gltf`
    /// rename commits the pair).
    Gltf,
    Obj,
    /// RigNet rig text (`joints`, `root`, `hier`, `skin` lines) with its mesh in a sibling OBJ.
    RigNet,
}

/// What a written file has to hold besides the mesh.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Content {
    Mesh,
    /// A skeleton and skin weights.
    Rig,
    /// A rig and an animation clip.
    Animation,
}

impl Content {
    fn describe(self) -> &'static str {
        match self {
            Content::Mesh => "a mesh",
            Content::Rig => "a skeleton and skin weights",
            Content::Animation => "an animation",
        }
    }
}

impl Format {
    pub const ALL: [Format; 4] = [Format::Glb, Format::Gltf, Format::Obj, Format::RigNet];

    /// The name users know the format by.
    pub fn name(self) -> &'static str {
        match self {
            Format::Glb => ".glb",
            Format::Gltf => ".gltf",
            Format::Obj => ".obj",
            Format::RigNet => "RigNet .txt",
        }
    }

    pub fn holds(self, content: Content) -> bool {
        match content {
            Content::Mesh => true,
            Content::Rig => self != Format::Obj,
            Content::Animation => matches!(self, Format::Glb | Format::Gltf),
        }
    }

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

/// The format of `path` if it can hold `content`; otherwise an error naming the formats that can.
pub fn output_format(path: &Path, content: Content) -> Result<Format, AssetError> {
    let format = Format::from_path(path)?;
    if format.holds(content) {
        return Ok(format);
    }
    let formats: Vec<&str> = Format::ALL.iter().filter(|f| f.holds(content)).map(|f| f.name()).collect();
    Err(AssetError::CannotHold {
        path: path.to_path_buf(),
        format: format.name(),
        what: content.describe(),
        formats: formats.join(", "),
    })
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

/// Loads any supported file; errors name it.
pub fn load_with(path: impl AsRef<Path>, options: &ImportOptions) -> Result<Imported, AssetError> {
    let path = path.as_ref();
    read_asset(path, options).map_err(|e| e.in_file(path))
}

fn read_asset(path: &Path, options: &ImportOptions) -> Result<Imported, AssetError> {
    let mut warnings = Vec::new();
    let read = |p: &Path| std::fs::read(p).map_err(|e| AssetError::io(p, e));
    let mut asset = match Format::from_path(path)? {
        Format::Glb | Format::Gltf => {
            gltf_import::import(&read(path)?, path.parent(), &options.limits, &mut warnings)?
        }
        Format::Obj => obj::import(&read(path)?, &options.limits, &mut warnings)?,
        Format::RigNet => {
            let rig = read(path)?;
            let obj_bytes = match rignet::mesh_uri(&rig) {
                Some(uri) => read_rig_mesh(path, uri)?,
                None => read(&rignet::obj_path_for(path))?,
            };
            rignet::import_pair(&obj_bytes, &rig, &options.limits, &mut warnings)?
        }
    };
    if options.deform_only {
        asset = asset.deform_skeleton_reporting(&mut warnings);
    }
    Ok(Imported { asset, warnings })
}

/// The OBJ a rig file's `mesh` record names, read only from inside the rig's folder.
fn read_rig_mesh(rig: &Path, uri: &str) -> Result<Vec<u8>, AssetError> {
    let refused = |reason: String| AssetError::ExternalFile { file: rig.to_path_buf(), reason };
    let relative = percent_decode(uri).ok_or_else(|| refused(format!("malformed URI {uri}")))?;
    let dir = rig.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    fs::read_contained(dir, &relative, MAX_RIG_MESH_BYTES, Oversize::Refuse)
        .map_err(|e| refused(e.to_string()))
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

/// Saves in the format of the extension, in the asset's source space (`to_source` applied), atomically;
/// errors name the file.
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
    let run = || -> Result<(), AssetError> { Ok(save_commit(path, asset, options)?.run()?) };
    run().map_err(|e| e.in_file(path))
}

/// The file steps [`save`] runs, encoded and ready: running a prefix of them is what a kill leaves.
pub fn save_commit(
    path: &Path,
    asset: &RiggedAsset,
    options: &ExportOptions,
) -> Result<Commit<'static>, AssetError> {
    let format = Format::from_path(path)?;
    let mut source = asset.clone();
    if source.to_source != glam::Mat4::IDENTITY {
        source.transform(source.to_source);
    }
    let not_utf8 = || AssetError::Export(format!("{}: the file name is not UTF-8", path.display()));
    Ok(match format {
        Format::Glb => Commit::file(path, gltf_export::to_glb(&source, options)?),
        Format::Gltf => {
            let (json, bin) = gltf_export::to_gltf(&source, options, |bin| {
                fs::companion_name(path, "bin", bin).ok_or_else(not_utf8)
            })?;
            Commit::pair(path, json, Companion::new(path, "bin", bin).ok_or_else(not_utf8)?)
        }
        Format::Obj => Commit::file(path, obj::export(&source)?),
        Format::RigNet => {
            let mesh = Companion::new(path, "obj", obj::export(&source)?).ok_or_else(not_utf8)?;
            Commit::pair(path, rignet::export(&source, Some(mesh.name()))?, mesh)
        }
    })
}
