//! Entry points of the fuzz targets in `fuzz/` (cargo-fuzz), shared with the integration test that replays
//! their corpora, so both run exactly the same code. Limits are small so a fuzzer cannot exhaust memory.
//! On success, [`invariants`] states what every imported asset must satisfy.

use super::sanity::Limits;
use super::{gltf_import, obj, rignet, AssetError, RiggedAsset};
use std::path::Path;

fn limits() -> Limits {
    Limits { max_vertices: 200_000, max_triangles: 400_000 }
}

/// The folder the glTF target's external URIs resolve against, so reading them is fuzzed too: `fuzz/base/`
/// holds `triangle.bin` (three positions) and `outside.bin`, a symlink leading out of it.
pub fn gltf_base_dir() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz/base"))
}

/// glTF JSON or GLB bytes, external URIs resolved in [`gltf_base_dir`].
pub fn gltf(data: &[u8]) -> Result<RiggedAsset, AssetError> {
    gltf_import::import(data, Some(gltf_base_dir()), &limits(), &mut Vec::new())
}

/// OBJ text.
pub fn obj(data: &[u8]) -> Result<RiggedAsset, AssetError> {
    obj::import(data, &limits(), &mut Vec::new())
}

/// An OBJ and its RigNet rig text, separated by the first NUL byte (no NUL: all OBJ, no rig lines).
pub fn rignet(data: &[u8]) -> Result<RiggedAsset, AssetError> {
    let (obj_bytes, rig_bytes) = match data.iter().position(|&b| b == 0) {
        Some(at) => (&data[..at], &data[at + 1..]),
        None => (data, &[][..]),
    };
    rignet::import_pair(obj_bytes, rig_bytes, &limits(), &mut Vec::new())
}

/// What every successfully imported asset satisfies; a description of the first violation otherwise.
pub fn invariants(asset: &RiggedAsset) -> Result<(), String> {
    let vertices = asset.mesh.positions.len();
    if asset.mesh.triangles.is_empty() || asset.mesh.positions.iter().any(|p| !p.is_finite()) {
        return Err("empty mesh or non-finite position accepted".into());
    }
    if asset.mesh.triangles.iter().flatten().any(|&i| i as usize >= vertices) {
        return Err("triangle index out of range accepted".into());
    }
    if let Some(skin) = &asset.skin {
        let joints = asset.skeleton.as_ref().map_or(0, |s| s.joints.len());
        for (v, influences) in skin.influences.iter().enumerate() {
            let sum: f32 = influences.iter().map(|i| i.weight).sum();
            if (sum - 1.0).abs() > 1e-4
                || influences
                    .iter()
                    .any(|i| i.weight.is_nan() || i.weight <= 0.0 || i.joint as usize >= joints)
            {
                return Err(format!("vertex {v} has invalid influences {influences:?}"));
            }
        }
    }
    Ok(())
}
