//! Asset import and export: the 157 real rigged files, round trips through GLB, glTF, OBJ and RigNet, the
//! Khronos validator on every GLB written, bad input through the library and the CLI, and the fuzz corpora.
//!
//! The validator runs as `node tools/validator/validate.mjs` (installed by `.ci/run` with npm). Without it
//! the validation steps print a skip notice, unless `RIGEL_REQUIRE_VALIDATOR=1` (set by `.ci/run`) makes
//! them fail.

use glam::{Mat4, Vec3};
use rigel::asset::{self, AssetError, ExportOptions, ImportOptions, RiggedAsset};
use std::path::{Path, PathBuf};
use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// The shared rigged data: `../shared` beside the repository (CI), or two levels up from a worktree.
fn data_dir() -> PathBuf {
    let beside = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/rigged"));
    let above = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/rigged"));
    if beside.is_dir() {
        beside.to_path_buf()
    } else {
        above.to_path_buf()
    }
}

fn rigel() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rigel"))
}

/// Every `.glb` in the shared data, sorted, with its manifest row.
fn real_assets() -> Vec<(PathBuf, serde_json::Value)> {
    let data = data_dir();
    let manifest = std::fs::read_to_string(data.join("manifest.jsonl")).expect("shared data manifest");
    manifest
        .lines()
        .map(|line| {
            let row: serde_json::Value = serde_json::from_str(line).unwrap();
            (data.join(row["path"].as_str().unwrap()), row)
        })
        .collect()
}

/// One validator report per file.
#[derive(Debug)]
struct Report {
    path: String,
    errors: u64,
    warnings: u64,
    infos: u64,
    hints: u64,
    codes: Vec<String>,
}

/// Runs the Khronos validator over `paths` in one node process; `None` (with a notice) when it is not
/// installed and not required.
fn validate(paths: &[PathBuf]) -> Option<Vec<Report>> {
    let script = Path::new(ROOT).join("tools/validator/validate.mjs");
    let installed = Path::new(ROOT).join("tools/validator/node_modules/gltf-validator").is_dir();
    let node_works = Command::new("node").arg("--version").output().is_ok_and(|o| o.status.success());
    if !(installed && node_works) {
        assert!(
            std::env::var("RIGEL_REQUIRE_VALIDATOR").as_deref() != Ok("1"),
            "RIGEL_REQUIRE_VALIDATOR=1 but node or tools/validator/node_modules/gltf-validator is missing \
             (run: npm ci --prefix tools/validator)"
        );
        eprintln!(
            "SKIP: glTF validator not installed (npm ci --prefix tools/validator); files not validated"
        );
        return None;
    }
    let out = Command::new("node").arg(&script).args(paths).output().expect("run node");
    assert!(out.status.success(), "validator failed: {}", String::from_utf8_lossy(&out.stderr));
    let reports: Vec<Report> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|line| {
            let v: serde_json::Value = serde_json::from_str(line).unwrap();
            Report {
                path: v["path"].as_str().unwrap().to_string(),
                errors: v["errors"].as_u64().unwrap(),
                warnings: v["warnings"].as_u64().unwrap(),
                infos: v["infos"].as_u64().unwrap(),
                hints: v["hints"].as_u64().unwrap(),
                codes: v["messages"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|m| format!("{} {} {}", m["severity"], m["code"], m["pointer"]))
                    .collect(),
            }
        })
        .collect();
    assert_eq!(reports.len(), paths.len());
    Some(reports)
}

/// Validates and requires 0 errors and 0 warnings for every file; returns (files, infos, hints).
fn assert_valid(paths: &[PathBuf]) -> Option<(usize, u64, u64)> {
    let reports = validate(paths)?;
    for r in &reports {
        assert!(
            r.errors == 0 && r.warnings == 0,
            "{}: {} errors, {} warnings: {:?}",
            r.path,
            r.errors,
            r.warnings,
            r.codes
        );
    }
    Some((reports.len(), reports.iter().map(|r| r.infos).sum(), reports.iter().map(|r| r.hints).sum()))
}

/// The top-4 renormalised influences of a vertex, sorted by joint: what a GLB round trip keeps.
fn top4(influences: &[asset::Influence]) -> Vec<(u32, f32)> {
    let kept = &influences[..influences.len().min(4)];
    let total: f32 = kept.iter().map(|i| i.weight).sum();
    let mut out: Vec<(u32, f32)> = kept.iter().map(|i| (i.joint, i.weight / total)).collect();
    out.sort_by_key(|&(j, _)| j);
    out
}

/// Asserts `after` is `before` through a GLB round trip: same mesh, joints, names, parents, and top-4
/// weights, positions within `tolerance` (absolute, in the asset's units).
fn assert_same_rig(before: &RiggedAsset, after: &RiggedAsset, tolerance: f32, what: &str) {
    assert_eq!(before.mesh.triangles, after.mesh.triangles, "{what}: triangles");
    assert_eq!(before.mesh.positions.len(), after.mesh.positions.len(), "{what}: vertex count");
    for (a, b) in before.mesh.positions.iter().zip(&after.mesh.positions) {
        assert!((*a - *b).abs().max_element() <= tolerance, "{what}: vertex {a} -> {b}");
    }
    let (Some(s0), Some(s1)) = (&before.skeleton, &after.skeleton) else {
        assert_eq!(before.skeleton.is_some(), after.skeleton.is_some(), "{what}: skeleton presence");
        return;
    };
    assert_eq!(s0.joints.len(), s1.joints.len(), "{what}: joint count");
    for (a, b) in s0.joints.iter().zip(&s1.joints) {
        assert_eq!(a.name, b.name, "{what}: names");
        assert_eq!(a.parent, b.parent, "{what}: parent of {}", a.name);
        assert!(
            (a.rest_position - b.rest_position).abs().max_element() <= tolerance,
            "{what}: joint {} {} -> {}",
            a.name,
            a.rest_position,
            b.rest_position
        );
    }
    let (w0, w1) = (&before.skin.as_ref().unwrap().influences, &after.skin.as_ref().unwrap().influences);
    for (v, (a, b)) in w0.iter().zip(w1).enumerate() {
        let (a, b) = (top4(a), top4(b));
        assert_eq!(a.len(), b.len(), "{what}: vertex {v} influences {a:?} vs {b:?}");
        for (x, y) in a.iter().zip(&b) {
            assert!(x.0 == y.0 && (x.1 - y.1).abs() < 1e-5, "{what}: vertex {v} weights {a:?} vs {b:?}");
        }
    }
}

/// Largest bounding-box side of an asset.
fn extent(asset: &RiggedAsset) -> f32 {
    let (lo, hi) = asset.bounds().unwrap();
    (hi - lo).max_element()
}

#[test]
fn all_real_assets_import_export_validate_and_round_trip() {
    let assets = real_assets();
    assert_eq!(assets.len(), 157, "the shared data set has 157 rigged GLBs");
    let dir = tempfile::tempdir().unwrap();
    let mut written = Vec::new();
    let mut deform_total = 0;
    for (k, (path, row)) in assets.iter().enumerate() {
        let name = row["id"].as_str().unwrap();
        let imported =
            asset::load_with(path, &ImportOptions::default()).unwrap_or_else(|e| panic!("{name}: {e}"));
        let original = imported.asset;
        assert_eq!(original.mesh.positions.len() as u64, row["verts"].as_u64().unwrap(), "{name}: vertices");
        assert_eq!(original.mesh.triangles.len() as u64, row["tris"].as_u64().unwrap(), "{name}: triangles");
        let skeleton = original.skeleton.as_ref().unwrap();
        assert_eq!(skeleton.joints.len() as u64, row["joints"].as_u64().unwrap(), "{name}: joints");
        let weighted = original.weighted_joints().iter().filter(|&&w| w).count();
        assert_eq!(weighted as u64, row["joints_weighted"].as_u64().unwrap(), "{name}: weighted joints");
        let max_influences = original.skin.as_ref().unwrap().influences.iter().map(Vec::len).max().unwrap();
        assert_eq!(max_influences as u64, row["influences_max"].as_u64().unwrap(), "{name}: max influences");
        let deform = original.deform_skeleton();
        let deform_count = deform.skeleton.as_ref().unwrap().joints.len();
        assert!(weighted <= deform_count && deform_count <= skeleton.joints.len(), "{name}: deform size");
        assert_eq!(
            deform.weighted_joints().iter().filter(|&&w| w).count(),
            weighted,
            "{name}: deform keeps weights"
        );
        deform_total += deform_count;

        // Round trip through the normalised frame: the export must land back in the file's space.
        let mut normalised = original.clone();
        normalised.normalize();
        let out = dir.path().join(format!("{k:03}.glb"));
        let options = ExportOptions { animate: k % 2 == 0, ..Default::default() };
        asset::save(&out, &normalised, &options).unwrap_or_else(|e| panic!("{name}: export: {e}"));
        let again = asset::load(&out).unwrap_or_else(|e| panic!("{name}: re-import: {e}"));
        assert_same_rig(&original, &again, 1e-5 * extent(&original).max(1.0), name);
        written.push(out);
    }
    eprintln!("157 assets: {deform_total} deform joints in total");
    if let Some((files, infos, hints)) = assert_valid(&written) {
        eprintln!("validator: {files} exported GLBs, 0 errors, 0 warnings, {infos} infos, {hints} hints");
    }
}
