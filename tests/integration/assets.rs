//! Asset import and export: the 157 real rigged files, round trips through GLB, glTF, OBJ and RigNet, the
//! Khronos validator on every GLB written, bad input through the library and the CLI, and the fuzz corpora.
//!
//! The validator runs as `node tools/validator/validate.mjs` (installed with `npm ci --prefix
//! tools/validator`, as `.ci/run` does). Without it every validating test fails and says how to install
//! it, so no run skips validation unnoticed; `RIGEL_SKIP_VALIDATOR=1` is the explicit way to run them
//! without it.

use crate::cli::rigel;
use crate::rigged_data_dir;
use glam::{Mat4, Vec3};
use rigel::asset::{self, AssetError, ExportOptions, ImportOptions, RiggedAsset};
use std::path::{Path, PathBuf};
use std::process::Command;

mod files;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Every `.glb` in the shared data, sorted, with its manifest row.
fn real_assets() -> Vec<(PathBuf, serde_json::Value)> {
    let data = rigged_data_dir();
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

/// Whether the person running the tests chose to run them without the validator.
fn validator_skip_requested() -> bool {
    std::env::var("RIGEL_SKIP_VALIDATOR").as_deref() == Ok("1")
}

/// Runs the Khronos validator over `paths` in one node process. Without the validator installed this
/// fails, unless `RIGEL_SKIP_VALIDATOR=1` asked for `None`: a skip is never silent.
fn validate(paths: &[PathBuf]) -> Option<Vec<Report>> {
    let script = Path::new(ROOT).join("tools/validator/validate.mjs");
    let installed = Path::new(ROOT).join("tools/validator/node_modules/gltf-validator").is_dir();
    let node_works = Command::new("node").arg("--version").output().is_ok_and(|o| o.status.success());
    if !(installed && node_works) {
        assert!(
            validator_skip_requested(),
            "the Khronos glTF validator is missing (node, or tools/validator/node_modules/gltf-validator): \
             install it with `npm ci --prefix tools/validator`, or set RIGEL_SKIP_VALIDATOR=1 to run the \
             tests without validating the files they write"
        );
        eprintln!("SKIP (RIGEL_SKIP_VALIDATOR=1): files not validated");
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
                    .map(|m| {
                        let field = |k: &str| m[k].as_str().unwrap_or_default().to_string();
                        format!("{} {} {}", field("severity"), field("code"), field("pointer"))
                    })
                    .collect(),
            }
        })
        .collect();
    assert_eq!(reports.len(), paths.len());
    Some(reports)
}

/// Validates and requires 0 errors and 0 warnings for every file; returns (files, infos, hints).
pub fn assert_valid(paths: &[PathBuf]) -> Option<(usize, u64, u64)> {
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
        // The only remark allowed: UVs written for a mesh without a texture are "possibly unused".
        let allowed = "info UNUSED_OBJECT /meshes/0/primitives/0/attributes/TEXCOORD_0";
        if let Some(code) = r.codes.iter().find(|c| c.as_str() != allowed) {
            panic!("{}: unexpected validator message {code}", r.path);
        }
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
pub fn assert_same_rig(before: &RiggedAsset, after: &RiggedAsset, tolerance: f32, what: &str) {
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

/// Global positions of skin 0's joints computed straight from the file's node TRS (an oracle independent
/// of the importer, which uses the inverse bind matrices).
fn joint_positions_from_nodes(path: &Path) -> Vec<(String, Vec3)> {
    let bytes = std::fs::read(path).unwrap();
    let json: serde_json::Value =
        serde_json::from_slice(asset::container::parse_glb(&bytes).unwrap().json).unwrap();
    let nodes = json["nodes"].as_array().unwrap();
    let mut parent = vec![None; nodes.len()];
    for (n, node) in nodes.iter().enumerate() {
        for c in node["children"].as_array().into_iter().flatten() {
            parent[c.as_u64().unwrap() as usize] = Some(n);
        }
    }
    let floats = |v: &serde_json::Value, default: &[f32]| -> Vec<f32> {
        v.as_array().map_or(default.to_vec(), |a| a.iter().map(|x| x.as_f64().unwrap() as f32).collect())
    };
    let local = |n: usize| {
        let node = &nodes[n];
        if node.get("matrix").is_some() {
            return Mat4::from_cols_slice(&floats(&node["matrix"], &[]));
        }
        let t = floats(&node["translation"], &[0.0; 3]);
        let r = floats(&node["rotation"], &[0.0, 0.0, 0.0, 1.0]);
        let s = floats(&node["scale"], &[1.0; 3]);
        Mat4::from_scale_rotation_translation(
            Vec3::from_slice(&s),
            glam::Quat::from_slice(&r),
            Vec3::from_slice(&t),
        )
    };
    let global = |mut n: usize| {
        let mut m = local(n);
        while let Some(p) = parent[n] {
            m = local(p) * m;
            n = p;
        }
        m
    };
    json["skins"][0]["joints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| {
            let n = j.as_u64().unwrap() as usize;
            (nodes[n]["name"].as_str().unwrap_or_default().to_string(), global(n).w_axis.truncate())
        })
        .collect()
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
        let scale = extent(&original).max(1.0);
        for (joint, (name_in_file, position)) in skeleton.joints.iter().zip(joint_positions_from_nodes(path))
        {
            assert_eq!(joint.name, name_in_file, "{name}: joint name");
            assert!(
                (joint.rest_position - position).abs().max_element() <= 1e-4 * scale,
                "{name}: joint {} at {} but its node is at {position}",
                joint.name,
                joint.rest_position
            );
        }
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
        assert_same_rig(&original, &again, 1e-5 * scale, name);
        written.push(out);
    }
    eprintln!("157 assets: {deform_total} deform joints in total");
    if let Some((files, infos, hints)) = assert_valid(&written) {
        eprintln!("validator: {files} exported GLBs, 0 errors, 0 warnings, {infos} infos, {hints} hints");
    }
}

/// A small rig: a strip of quads along +Y bent over three joints (root -> mid -> tip) plus an unweighted
/// helper joint under the root; each vertex is weighted to one or two joints.
fn strip_rig() -> RiggedAsset {
    let mut mesh = asset::Mesh::default();
    let rows = 5;
    for r in 0..rows {
        for x in [-0.25f32, 0.25] {
            mesh.positions.push(Vec3::new(x, r as f32 * 0.5, 0.0));
            mesh.normals.push(Vec3::Z);
            mesh.uvs.push(glam::Vec2::new(x + 0.5, r as f32 / (rows - 1) as f32));
            mesh.colors.push(glam::Vec4::new(r as f32 / rows as f32, 0.5, 0.2, 1.0));
        }
    }
    for r in 0..rows as u32 - 1 {
        let (a, b, c, d) = (2 * r, 2 * r + 1, 2 * r + 2, 2 * r + 3);
        mesh.triangles.push([a, b, d]);
        mesh.triangles.push([a, d, c]);
    }
    let joint = |name: &str, parent, y: f32| asset::Joint {
        name: name.into(),
        parent,
        rest_position: Vec3::new(0.0, y, 0.0),
        rest_rotation: None,
        tail: None,
    };
    let skeleton = asset::Skeleton {
        joints: vec![
            joint("root", None, 0.0),
            joint("mid", Some(0), 1.0),
            joint("tip", Some(1), 2.0),
            joint("helper", Some(0), -0.5),
        ],
    };
    let influences = (0..mesh.positions.len())
        .map(|v| {
            let y = mesh.positions[v].y;
            let t = (y / 2.0).clamp(0.0, 1.0);
            let (a, b) = if t < 0.5 { (0, 1) } else { (1, 2) };
            let w = (t * 2.0).fract();
            if w == 0.0 {
                vec![asset::Influence { joint: if t < 0.5 { 0 } else { 2 }, weight: 1.0 }]
            } else {
                vec![asset::Influence { joint: a, weight: 1.0 - w }, asset::Influence { joint: b, weight: w }]
            }
        })
        .collect();
    mesh.base_color_texture =
        Some(image::RgbaImage::from_fn(4, 4, |x, y| image::Rgba([(x * 60) as u8, (y * 80) as u8, 200, 255])));
    RiggedAsset {
        mesh,
        skeleton: Some(skeleton),
        skin: Some(asset::Skin { influences }),
        animations: Vec::new(),
        to_source: Mat4::IDENTITY,
    }
}

/// A GLB taken apart for editing: its JSON and BIN chunk.
struct GlbParts {
    json: serde_json::Value,
    bin: Vec<u8>,
}

impl GlbParts {
    fn of(asset: &RiggedAsset) -> GlbParts {
        let glb = asset::to_glb(asset, &ExportOptions::default()).unwrap();
        let parts = asset::container::parse_glb(&glb).unwrap();
        GlbParts { json: serde_json::from_slice(parts.json).unwrap(), bin: parts.bin.unwrap().to_vec() }
    }

    fn bytes(&self) -> Vec<u8> {
        let mut json = self.json.clone();
        json["buffers"][0]["byteLength"] = serde_json::json!(self.bin.len());
        asset::container::write_glb(&serde_json::to_vec(&json).unwrap(), &self.bin)
    }

    /// Byte offset in BIN of element `index`, component `component` of a primitive attribute.
    fn attribute_offset(
        &self,
        attribute: &str,
        index: usize,
        component: usize,
        size: usize,
        width: usize,
    ) -> usize {
        let accessor =
            self.json["meshes"][0]["primitives"][0]["attributes"][attribute].as_u64().unwrap() as usize;
        let view = self.json["accessors"][accessor]["bufferView"].as_u64().unwrap() as usize;
        let start = self.json["bufferViews"][view]["byteOffset"].as_u64().unwrap() as usize;
        start + (index * width + component) * size
    }

    fn set_f32(&mut self, attribute: &str, index: usize, component: usize, width: usize, value: f32) {
        let at = self.attribute_offset(attribute, index, component, 4, width);
        self.bin[at..at + 4].copy_from_slice(&value.to_le_bytes());
    }

    fn get_f32(&self, attribute: &str, index: usize, component: usize, width: usize) -> f32 {
        let at = self.attribute_offset(attribute, index, component, 4, width);
        f32::from_le_bytes(self.bin[at..at + 4].try_into().unwrap())
    }

    /// Appends a tightly packed accessor; returns its index.
    fn add_accessor(
        &mut self,
        bytes: &[u8],
        component_type: u32,
        kind: &str,
        count: usize,
        normalized: bool,
    ) -> usize {
        self.bin.resize(self.bin.len().next_multiple_of(4), 0);
        let views = self.json["bufferViews"].as_array_mut().unwrap();
        views.push(
            serde_json::json!({ "buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len() }),
        );
        let view = views.len() - 1;
        self.bin.extend_from_slice(bytes);
        let accessors = self.json["accessors"].as_array_mut().unwrap();
        let mut accessor = serde_json::json!({ "bufferView": view, "componentType": component_type, "count": count, "type": kind });
        if normalized {
            accessor["normalized"] = serde_json::json!(true);
        }
        accessors.push(accessor);
        accessors.len() - 1
    }
}

#[test]
fn gltf_export_with_a_non_utf8_name_fails_without_output() {
    use std::os::unix::ffi::OsStrExt;
    let rig = strip_rig();
    let dir = tempfile::tempdir().unwrap();
    // A `.gltf` whose `.bin` name cannot go into a URI: an error, and neither file.
    let bad_name = dir.path().join(std::ffi::OsStr::from_bytes(b"strip\xff.gltf"));
    let err = asset::save(&bad_name, &rig, &ExportOptions::default()).unwrap_err();
    assert!(matches!(err.cause(), AssetError::Export(_)), "{err}");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "no file, temporary or final, is left");
}

#[test]
fn strip_rig_round_trips_through_glb_gltf_rignet_and_validates() {
    let rig = strip_rig();
    let dir = tempfile::tempdir().unwrap();
    let glb = dir.path().join("strip.glb");
    asset::save(&glb, &rig, &ExportOptions { animate: true, ..Default::default() }).unwrap();
    let back = asset::load(&glb).unwrap();
    assert_same_rig(&rig, &back, 1e-6, "glb");
    assert_eq!(back.mesh.colors.len(), rig.mesh.colors.len());
    assert_eq!(back.mesh.uvs, rig.mesh.uvs);
    assert_eq!(back.mesh.base_color_texture, rig.mesh.base_color_texture);
    // glTF JSON with its buffer in a content-named `.bin` beside it (`files::pair_outputs_...` checks the name).
    let gltf = dir.path().join("strip rig.gltf");
    asset::save(&gltf, &rig, &ExportOptions::default()).unwrap();
    assert_same_rig(&rig, &asset::load(&gltf).unwrap(), 1e-6, "gltf + bin");
    assert!(asset::load_glb_bytes(&std::fs::read(&gltf).unwrap()).is_err(), "the buffer is external");
    // RigNet text + OBJ: positions at 8 decimals, weights at 4.
    let txt = dir.path().join("strip_rig.txt");
    asset::save(&txt, &rig, &ExportOptions::default()).unwrap();
    let rignet = asset::load(&txt).unwrap();
    assert_same_rig(&rig, &rignet, 1e-6, "rignet");
    // No temporary files are left behind.
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty());
    assert_valid(&[glb, gltf]);
    // The validator does reject a broken file, so a clean report means something.
    let truncated = Path::new(ROOT).join("fuzz/corpus/gltf_import/truncated.glb");
    if let Some(reports) = validate(&[truncated]) {
        assert!(reports[0].errors > 0, "{:?}", reports[0]);
    }
}

#[test]
fn an_undecodable_texture_is_left_out_with_a_warning() {
    let mut parts = GlbParts::of(&strip_rig());
    let view = parts.json["images"][0]["bufferView"].as_u64().unwrap() as usize;
    let start = parts.json["bufferViews"][view]["byteOffset"].as_u64().unwrap() as usize;
    parts.bin[start..start + 8].copy_from_slice(b"notapng!");
    let imported = asset::load_gltf_bytes(&parts.bytes(), None, &ImportOptions::default()).unwrap();
    assert!(imported.asset.mesh.base_color_texture.is_none());
    assert!(imported.warnings.iter().any(|w| w.contains("base colour texture")), "{:?}", imported.warnings);
    assert_same_rig(&strip_rig(), &imported.asset, 1e-6, "broken texture");
}

#[test]
fn external_buffers_with_escaped_uris_load_and_bytes_alone_report_them_missing() {
    let parts = GlbParts::of(&strip_rig());
    let dir = tempfile::tempdir().unwrap();
    let mut json = parts.json.clone();
    json["buffers"] = serde_json::json!([{ "byteLength": parts.bin.len(), "uri": "strip%20data.bin" }]);
    let gltf = dir.path().join("strip.gltf");
    std::fs::write(&gltf, serde_json::to_vec(&json).unwrap()).unwrap();
    std::fs::write(dir.path().join("strip data.bin"), &parts.bin).unwrap();
    assert_same_rig(&strip_rig(), &asset::load(&gltf).unwrap(), 1e-6, "external buffer");
    let err = asset::load_glb_bytes(&std::fs::read(&gltf).unwrap()).unwrap_err();
    assert!(matches!(err, AssetError::MissingBuffer { index: 0, .. }), "{err}");
    std::fs::remove_file(dir.path().join("strip data.bin")).unwrap();
    let err = asset::load(&gltf).unwrap_err();
    assert!(
        matches!(err.cause(), AssetError::MissingBuffer { .. }) && err.to_string().contains("strip data.bin"),
        "{err}"
    );
}

#[test]
fn second_skin_set_and_normalised_u8_weights_are_read() {
    let rig = strip_rig();
    // u8 joints and normalised u8 weights summing to exactly 255.
    let mut parts = GlbParts::of(&rig);
    let vertices = rig.mesh.positions.len();
    let mut joints = Vec::new();
    let mut weights = Vec::new();
    for v in 0..vertices {
        let w: Vec<f32> = (0..4).map(|c| parts.get_f32("WEIGHTS_0", v, c, 4)).collect();
        let mut q: Vec<u8> = w.iter().map(|x| (x * 255.0).round() as u8).collect();
        q[0] = 255 - q[1..].iter().map(|&x| x as u32).sum::<u32>() as u8;
        weights.extend(q);
        let at = parts.attribute_offset("JOINTS_0", v, 0, 2, 4);
        joints.extend((0..4).map(|c| parts.bin[at + 2 * c]));
    }
    let j = parts.add_accessor(&joints, 5121, "VEC4", vertices, false);
    let w = parts.add_accessor(&weights, 5121, "VEC4", vertices, true);
    parts.json["meshes"][0]["primitives"][0]["attributes"]["JOINTS_0"] = serde_json::json!(j);
    parts.json["meshes"][0]["primitives"][0]["attributes"]["WEIGHTS_0"] = serde_json::json!(w);
    let quantised = asset::load_glb_bytes(&parts.bytes()).unwrap();
    for (a, b) in rig.skin.as_ref().unwrap().influences.iter().zip(&quantised.skin.unwrap().influences) {
        let (a, b) = (top4(a), top4(b));
        assert!(
            a.iter().zip(&b).all(|(x, y)| x.0 == y.0 && (x.1 - y.1).abs() <= 0.5 / 255.0 + 1e-6),
            "{a:?} vs {b:?}"
        );
    }
    // JOINTS_1/WEIGHTS_1 repeating set 0: each joint appears twice, merged and renormalised with a warning.
    let mut parts = GlbParts::of(&rig);
    let attributes = &mut parts.json["meshes"][0]["primitives"][0]["attributes"];
    attributes["JOINTS_1"] = attributes["JOINTS_0"].clone();
    attributes["WEIGHTS_1"] = attributes["WEIGHTS_0"].clone();
    let imported = asset::load_gltf_bytes(&parts.bytes(), None, &ImportOptions::default()).unwrap();
    assert!(imported.warnings.iter().any(|w| w.contains("renormalised")), "{:?}", imported.warnings);
    assert_same_rig(&rig, &imported.asset, 1e-6, "two skin sets");
}

#[test]
fn several_skins_merge_when_they_share_a_tree_and_the_largest_wins_otherwise() {
    let rig = strip_rig();
    let vertices = rig.mesh.positions.len();
    // Shared tree: a second mesh node using a copy of skin 0.
    let mut parts = GlbParts::of(&rig);
    let skin = parts.json["skins"][0].clone();
    parts.json["skins"].as_array_mut().unwrap().push(skin);
    parts.json["nodes"].as_array_mut().unwrap().push(serde_json::json!({ "mesh": 0, "skin": 1 }));
    let extra = parts.json["nodes"].as_array().unwrap().len() - 1;
    parts.json["scenes"][0]["nodes"].as_array_mut().unwrap().push(serde_json::json!(extra));
    let merged = asset::load_gltf_bytes(&parts.bytes(), None, &ImportOptions::default()).unwrap();
    assert_eq!(merged.asset.mesh.positions.len(), 2 * vertices);
    assert_eq!(merged.asset.skeleton.as_ref().unwrap().joints.len(), 4);
    assert!(merged.warnings.is_empty(), "{:?}", merged.warnings);

    // Unrelated tree: a copy of the joint nodes under a new root, with a skin over the copy's first 2 joints.
    let mut parts = GlbParts::of(&rig);
    let nodes = parts.json["nodes"].as_array().unwrap().clone();
    let offset = nodes.len() - 1; // copies of joint nodes 1..=4 land at offset+1..
    let mut copies = Vec::new();
    for node in &nodes[1..] {
        let mut copy = node.clone();
        if let Some(children) = copy.get_mut("children") {
            *children = serde_json::json!(children
                .as_array()
                .unwrap()
                .iter()
                .map(|c| c.as_u64().unwrap() as usize + offset)
                .collect::<Vec<_>>());
        }
        copies.push(copy);
    }
    parts.json["nodes"].as_array_mut().unwrap().extend(copies);
    let ibm = parts.json["skins"][0]["inverseBindMatrices"].clone();
    parts.json["skins"]
        .as_array_mut()
        .unwrap()
        .push(serde_json::json!({ "joints": [offset + 1, offset + 2], "inverseBindMatrices": ibm }));
    parts.json["nodes"].as_array_mut().unwrap().push(serde_json::json!({ "mesh": 0, "skin": 1 }));
    let mesh_node = parts.json["nodes"].as_array().unwrap().len() - 1;
    parts.json["scenes"][0]["nodes"]
        .as_array_mut()
        .unwrap()
        .extend([serde_json::json!(offset + 1), serde_json::json!(mesh_node)]);
    let picked = asset::load_gltf_bytes(&parts.bytes(), None, &ImportOptions::default());
    // The copy's mesh uses joint indices up to 2, beyond its 2-joint skin; only the larger skin 0 is read.
    let picked = picked.unwrap();
    assert_eq!(picked.asset.mesh.positions.len(), vertices);
    assert_eq!(picked.asset.skeleton.as_ref().unwrap().joints.len(), 4);
    assert!(picked.warnings.iter().any(|w| w.contains("unrelated hierarchies")), "{:?}", picked.warnings);
}

#[test]
fn static_meshes_get_node_transforms_baked() {
    let mut rig = strip_rig();
    rig.skeleton = None;
    rig.skin = None;
    let mut parts = GlbParts::of(&rig);
    assert!(parts.json.get("skins").is_none());
    parts.json["nodes"][0]["translation"] = serde_json::json!([1.0, 2.0, 3.0]);
    parts.json["nodes"][0]["scale"] = serde_json::json!([-1.0, 1.0, 1.0]);
    let moved = asset::load_glb_bytes(&parts.bytes()).unwrap();
    for (a, b) in rig.mesh.positions.iter().zip(&moved.mesh.positions) {
        assert_eq!(*b, Vec3::new(1.0 - a.x, a.y + 2.0, a.z + 3.0));
    }
    // A mirroring transform flips the winding so faces stay counter-clockwise.
    assert_eq!(
        moved.mesh.triangles[0],
        [rig.mesh.triangles[0][0], rig.mesh.triangles[0][2], rig.mesh.triangles[0][1]]
    );
    assert_eq!(moved.mesh.normals[0], Vec3::Z);
}

#[test]
fn deform_option_drops_the_unweighted_helper() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("strip.glb");
    asset::save(&path, &strip_rig(), &ExportOptions::default()).unwrap();
    let options = ImportOptions { deform_only: true, ..Default::default() };
    let deform = asset::load_with(&path, &options).unwrap().asset;
    let names: Vec<&str> = deform.skeleton.as_ref().unwrap().joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(names, ["root", "mid", "tip"]);
}

fn import_error(bytes: &[u8]) -> AssetError {
    asset::load_glb_bytes(bytes).expect_err("bad input must be rejected")
}

#[test]
fn truncated_and_corrupt_glbs_give_errors_not_panics() {
    let smallest = real_assets().into_iter().min_by_key(|(_, row)| row["verts"].as_u64().unwrap()).unwrap().0;
    for bytes in [std::fs::read(&smallest).unwrap(), GlbParts::of(&strip_rig()).bytes()] {
        for cut in (0..bytes.len()).step_by(bytes.len() / 97 + 1) {
            let err = import_error(&bytes[..cut]);
            assert!(!err.to_string().is_empty());
        }
        // Deterministic byte corruption anywhere in the file: an error or a valid asset, never a panic.
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        for _ in 0..1500 {
            let mut corrupt = bytes.clone();
            for _ in 0..3 {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let at = (state >> 33) as usize % corrupt.len();
                corrupt[at] ^= (state >> 25) as u8 | 1;
            }
            if let Ok(asset) = asset::load_glb_bytes(&corrupt) {
                assert!(asset.mesh.positions.iter().all(|p| p.is_finite()));
            }
        }
    }
    assert!(
        matches!(import_error(b"glTF\x02\0\0\0\xff\xff\0\0"), AssetError::CorruptGlb(m) if m.contains("truncated"))
    );
    assert!(matches!(import_error(b"glTF\x02\0\0\0\x04\0\0\0"), AssetError::CorruptGlb(_)));
    assert!(matches!(import_error(b"{\"asset\": "), AssetError::InvalidGltf(_)));
    assert!(matches!(import_error(b""), AssetError::NotGltf(_)));
}

#[test]
fn missing_bin_chunk_is_a_missing_buffer() {
    let parts = GlbParts::of(&strip_rig());
    let mut json = parts.json.clone();
    json["buffers"][0]["byteLength"] = serde_json::json!(parts.bin.len());
    let glb = asset::container::write_glb(&serde_json::to_vec(&json).unwrap(), &[]);
    assert!(matches!(import_error(&glb), AssetError::MissingBuffer { index: 0, .. }));
    // A BIN chunk shorter than the buffer's byteLength.
    let short =
        asset::container::write_glb(&serde_json::to_vec(&json).unwrap(), &parts.bin[..parts.bin.len() / 2]);
    assert!(matches!(import_error(&short), AssetError::MissingBuffer { index: 0, .. }));
}

#[test]
fn non_finite_positions_are_rejected() {
    for value in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut parts = GlbParts::of(&strip_rig());
        parts.set_f32("POSITION", 3, 1, 3, value);
        let err = import_error(&parts.bytes());
        assert!(matches!(err, AssetError::NonFinitePosition { vertex: 3, .. }), "{err}");
    }
}

#[test]
fn joint_indices_out_of_range_are_rejected() {
    let mut parts = GlbParts::of(&strip_rig());
    let at = parts.attribute_offset("JOINTS_0", 2, 0, 2, 4);
    parts.bin[at..at + 2].copy_from_slice(&9u16.to_le_bytes());
    let err = import_error(&parts.bytes());
    assert!(matches!(err, AssetError::JointIndexOutOfRange { vertex: 2, joint: 9, joints: 4 }), "{err}");
    assert!(err.to_string().contains("joint 9"), "{err}");
}

#[test]
fn weights_off_one_are_renormalised_with_a_warning_and_negative_or_zero_weights_rejected() {
    let mut parts = GlbParts::of(&strip_rig());
    for c in 0..4 {
        let w = parts.get_f32("WEIGHTS_0", 4, c, 4);
        parts.set_f32("WEIGHTS_0", 4, c, 4, w * 0.5);
    }
    let imported = asset::load_gltf_bytes(&parts.bytes(), None, &ImportOptions::default()).unwrap();
    assert!(
        imported.warnings.iter().any(|w| w.contains("1 vertices") && w.contains("renormalised")),
        "{:?}",
        imported.warnings
    );
    let sum: f32 = imported.asset.skin.as_ref().unwrap().influences[4].iter().map(|i| i.weight).sum();
    assert!((sum - 1.0).abs() < 1e-6);

    let mut parts = GlbParts::of(&strip_rig());
    parts.set_f32("WEIGHTS_0", 5, 1, 4, -0.25);
    let err = import_error(&parts.bytes());
    assert!(matches!(err, AssetError::InvalidWeight { vertex: 5, .. }), "{err}");

    let mut parts = GlbParts::of(&strip_rig());
    for c in 0..4 {
        parts.set_f32("WEIGHTS_0", 6, c, 4, 0.0);
    }
    assert!(matches!(import_error(&parts.bytes()), AssetError::UnweightedVertex { vertex: 6 }));
}

/// Load errors name the file; bytes that are neither GLB nor JSON are "not a GLB or glTF file", not a JSON
/// parse error.
#[test]
fn load_errors_name_the_file_and_non_gltf_bytes_say_so() {
    let dir = tempfile::tempdir().unwrap();
    let zip = dir.path().join("model.glb");
    std::fs::write(&zip, b"PK\x03\x04 a zip archive, not a GLB").unwrap();
    let err = asset::load(&zip).unwrap_err();
    let text = err.to_string();
    assert!(matches!(err.cause(), AssetError::NotGltf(_)), "{text}");
    assert!(
        text.starts_with(&zip.display().to_string()) && text.contains("not a GLB or glTF file"),
        "{text}"
    );
    let truncated = dir.path().join("cut.glb");
    std::fs::write(&truncated, &GlbParts::of(&strip_rig()).bytes()[..40]).unwrap();
    let err = asset::load(&truncated).unwrap_err();
    assert!(matches!(err.cause(), AssetError::CorruptGlb(_)) && err.to_string().contains("cut.glb"), "{err}");
    // Save errors name the output; read errors keep their one mention of the path.
    let mut empty = strip_rig();
    empty.mesh.triangles.clear();
    let err = asset::save(dir.path().join("empty.glb"), &empty, &ExportOptions::default()).unwrap_err();
    assert!(matches!(err.cause(), AssetError::EmptyMesh) && err.to_string().contains("empty.glb"), "{err}");
    let err = asset::load(dir.path().join("absent.glb")).unwrap_err().to_string();
    assert_eq!(err.matches("absent.glb").count(), 1, "{err}");
}

/// Data the importer used to repair or truncate silently now says so: an index count that is not a
/// multiple of 3, a vertex listing a joint twice, a skin listing a node twice (an error when the two
/// entries bind it differently, since either could be meant).
#[test]
fn truncated_indices_and_repeated_joints_are_reported() {
    let warnings = |parts: &GlbParts| {
        asset::load_gltf_bytes(&parts.bytes(), None, &ImportOptions::default()).map(|i| (i.warnings, i.asset))
    };
    let mut parts = GlbParts::of(&strip_rig());
    let indices = parts.json["meshes"][0]["primitives"][0]["indices"].as_u64().unwrap() as usize;
    parts.json["accessors"][indices]["count"] = serde_json::json!(23);
    let (w, asset) = warnings(&parts).unwrap();
    assert_eq!(asset.mesh.triangles.len(), 7);
    assert!(w.iter().any(|w| w.contains("23 indices") && w.contains("last 2")), "{w:?}");

    let mut parts = GlbParts::of(&strip_rig());
    let at = parts.attribute_offset("JOINTS_0", 3, 0, 2, 4);
    for (k, joint) in [1u16, 1, 0, 0].iter().enumerate() {
        parts.bin[at + 2 * k..at + 2 * k + 2].copy_from_slice(&joint.to_le_bytes());
    }
    for (c, weight) in [0.5f32, 0.5, 0.0, 0.0].into_iter().enumerate() {
        parts.set_f32("WEIGHTS_0", 3, c, 4, weight);
    }
    let (w, asset) = warnings(&parts).unwrap();
    assert_eq!(asset.skin.unwrap().influences[3], vec![asset::Influence { joint: 1, weight: 1.0 }]);
    assert!(
        w.iter().any(|w| w.contains("1 vertices (first: vertex 3) list a joint more than once")),
        "{w:?}"
    );

    // Node 2 (joint "mid") listed again at the end of the skin, with its own or another bind matrix.
    for (ibm_of_mid, ok) in [(1usize, true), (0, false)] {
        let mut parts = GlbParts::of(&strip_rig());
        let ibm = parts.json["skins"][0]["inverseBindMatrices"].as_u64().unwrap() as usize;
        let view = parts.json["accessors"][ibm]["bufferView"].as_u64().unwrap() as usize;
        let start = parts.json["bufferViews"][view]["byteOffset"].as_u64().unwrap() as usize;
        let mut bytes = parts.bin[start..start + 4 * 64].to_vec();
        bytes.extend_from_slice(&parts.bin[start + ibm_of_mid * 64..start + (ibm_of_mid + 1) * 64]);
        let twice = parts.add_accessor(&bytes, 5126, "MAT4", 5, false);
        parts.json["skins"][0]["inverseBindMatrices"] = serde_json::json!(twice);
        parts.json["skins"][0]["joints"].as_array_mut().unwrap().push(serde_json::json!(2));
        match warnings(&parts) {
            Ok((w, asset)) => {
                assert!(ok);
                assert_eq!(asset.skeleton.unwrap().joints.len(), 4);
                assert!(w.iter().any(|w| w.contains("lists node 2 twice")), "{w:?}");
            }
            Err(err) => assert!(!ok && err.to_string().contains("different inverse bind matrices"), "{err}"),
        }
    }
}

/// A RigNet rig without `skin` lines converts to a valid GLB holding the skeleton without weights (read
/// back as such, and `inspect` says there are none).
#[test]
fn rignet_skeleton_without_skin_converts_to_glb() {
    let dir = tempfile::tempdir().unwrap();
    let obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 4\nf 1 4 3\n";
    std::fs::write(dir.path().join("bone.obj"), obj).unwrap();
    let rig = dir.path().join("bone_rig.txt");
    std::fs::write(&rig, "joints hips 0.5 0 0\njoints chest 0.5 1 0\nroot hips\nhier hips chest\n").unwrap();
    let glb = dir.path().join("bone.glb");
    let out = rigel().arg("convert").arg(&rig).arg("-o").arg(&glb).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // Valid; the one remark is the point: a skin no mesh uses is the skeleton without weights.
    for r in validate(std::slice::from_ref(&glb)).into_iter().flatten() {
        let expected = ["info UNUSED_OBJECT /skins/0"];
        assert!(r.errors == 0 && r.warnings == 0 && r.codes == expected, "{}: {:?}", r.path, r.codes);
    }
    let back = asset::load(&glb).unwrap();
    let names: Vec<&str> = back.skeleton.as_ref().unwrap().joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!((names, back.skin.is_some()), (vec!["hips", "chest"], false));
    let text = rigel().arg("inspect").arg(&glb).output().unwrap();
    let text = String::from_utf8(text.stdout).unwrap();
    assert!(text.contains("weights: none") && !text.contains("max 0 influences"), "{text}");
}

/// A problem of the whole RigNet or OBJ file (no root record, not UTF-8) names no line.
#[test]
fn whole_file_errors_have_no_line_number() {
    let obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";
    let rig = |text: &[u8]| asset::rignet::import_pair(obj, text, &Default::default(), &mut Vec::new());
    for (text, reason) in [(&b"joints a 0 0 0\n"[..], "no root record"), (b"joints \xff 0 0 0\n", "UTF-8")] {
        let err = rig(text).unwrap_err();
        assert!(matches!(err, AssetError::InvalidFile { format: "RigNet", .. }), "{err}");
        assert!(err.to_string().contains(reason) && !err.to_string().contains("line"), "{err}");
    }
    let err = asset::obj::import(b"v 0 0 \xff\n", &Default::default(), &mut Vec::new()).unwrap_err();
    assert!(matches!(err, AssetError::InvalidFile { format: "OBJ", .. }), "{err}");
}

/// `rigel skin` says which input is bad, and names it.
#[test]
fn cli_skin_names_the_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.glb");
    std::fs::write(&bad, b"not a model").unwrap();
    let good = rigged_data_dir().join("0ad/skeletal__Croc.glb");
    let output = dir.path().join("out.glb");
    for (mesh, skeleton, which) in [(&good, &bad, "--skeleton input"), (&bad, &good, "mesh input")] {
        let out = rigel()
            .arg("skin")
            .arg(mesh)
            .arg("--skeleton")
            .arg(skeleton)
            .arg("-o")
            .arg(&output)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && !output.exists(), "{which}: {stderr}");
        assert!(
            stderr.contains(which) && stderr.contains("bad.glb") && stderr.contains("not a GLB"),
            "{stderr}"
        );
    }
}

#[test]
fn cyclic_and_disconnected_hierarchies_are_rejected() {
    // glTF: joint node 1 (root) made a child of its grandchild node 3.
    let mut parts = GlbParts::of(&strip_rig());
    parts.json["nodes"][3]["children"] = serde_json::json!([1]);
    parts.json["scenes"][0]["nodes"] = serde_json::json!([0]);
    let err = import_error(&parts.bytes());
    assert!(err.to_string().contains("cyclic"), "{err}");
    // glTF: a skin whose joints live in two separate trees.
    let mut parts = GlbParts::of(&strip_rig());
    parts.json["nodes"][1]["children"] = serde_json::json!([2]);
    parts.json["scenes"][0]["nodes"] = serde_json::json!([0, 1, 4]);
    let err = import_error(&parts.bytes());
    assert!(matches!(err, AssetError::DisconnectedHierarchy(_)), "{err}");

    let obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";
    let rig =
        |text: &str| asset::rignet::import_pair(obj, text.as_bytes(), &Default::default(), &mut Vec::new());
    let joints = "joints r 0 0 0\njoints a 0 1 0\njoints b 0 2 0\nroot r\n";
    let err = rig(&format!("{joints}hier r a\nhier a b\nhier b a\n")).unwrap_err();
    assert!(err.to_string().contains("second parent"), "{err}");
    let err =
        rig("joints r 0 0 0\njoints a 0 1 0\njoints b 0 2 0\njoints c 0 3 0\nroot r\nhier b c\nhier c b\n")
            .unwrap_err();
    assert!(matches!(err, AssetError::CyclicHierarchy { .. }), "{err}");
    let err = rig(&format!("{joints}hier r a\nskin 0 r 1\nskin 1 a 1\nskin 2 b 1\n")).unwrap_err();
    assert!(matches!(&err, AssetError::DisconnectedHierarchy(m) if m.contains('b')), "{err}");
    let err = rig(&format!("{joints}hier r a\nhier a b\nskin 7 r 1\n")).unwrap_err();
    assert!(
        matches!(&err, AssetError::Parse { line: 7, .. }) && err.to_string().contains("vertex 7"),
        "{err}"
    );
    let err = rig(&format!("{joints}hier r a\nhier a b\nskin 0 r 1\nskin 1 q 1\n")).unwrap_err();
    assert!(err.to_string().contains("unknown joint q"), "{err}");
    let ok =
        rig(&format!("{joints}hier r a\nhier a b\nskin 0 r 1\nskin 1 a 0.5 b 0.5\nskin 2 b 2\n")).unwrap();
    assert_eq!(ok.skin.unwrap().influences[2], vec![asset::Influence { joint: 2, weight: 1.0 }]);
}

#[test]
fn empty_and_oversized_meshes_are_rejected() {
    let mut parts = GlbParts::of(&strip_rig());
    parts.json["meshes"][0]["primitives"][0]["mode"] = serde_json::json!(0); // points only
    assert!(matches!(import_error(&parts.bytes()), AssetError::EmptyMesh));
    let bytes = GlbParts::of(&strip_rig()).bytes();
    let small =
        ImportOptions { limits: asset::Limits { max_vertices: 9, max_triangles: 100 }, ..Default::default() };
    let err = asset::load_gltf_bytes(&bytes, None, &small).unwrap_err();
    assert!(matches!(err, AssetError::MeshTooLarge { vertices: 10, .. }), "{err}");
    assert!(err.to_string().contains("too large"));
}

#[test]
fn invalid_assets_are_not_exported_and_leave_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut nan = strip_rig();
    nan.mesh.positions[1].x = f32::NAN;
    let mut cyclic = strip_rig();
    cyclic.skeleton.as_mut().unwrap().joints[0].parent = Some(2);
    let mut empty = strip_rig();
    empty.mesh.triangles.clear();
    for (what, bad) in [("nan", nan), ("cyclic", cyclic), ("empty", empty)] {
        for ext in ["glb", "gltf", "txt"] {
            let path = dir.path().join(format!("{what}.{ext}"));
            assert!(asset::save(&path, &bad, &ExportOptions::default()).is_err(), "{what}.{ext}");
        }
    }
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "no file, not even a temporary one");
}

#[test]
fn cli_inspect_reports_counts_and_hierarchy() {
    let (path, row) =
        real_assets().into_iter().find(|(_, row)| row["joints"] != row["joints_weighted"]).unwrap();
    let out = rigel().args(["inspect", "--json"]).arg(&path).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["vertices"], row["verts"]);
    assert_eq!(report["triangles"], row["tris"]);
    assert_eq!(report["joints"], row["joints"]);
    assert_eq!(report["weighted_joints"], row["joints_weighted"]);
    assert_eq!(report["max_influences"], row["influences_max"]);
    let deform = report["deform_joints"].as_u64().unwrap();
    assert!(deform >= row["joints_weighted"].as_u64().unwrap() && deform < row["joints"].as_u64().unwrap());
    assert_eq!(report["joint_names"].as_array().unwrap().len() as u64, row["joints"].as_u64().unwrap());
    let text = rigel().arg("inspect").arg(&path).output().unwrap();
    let text = String::from_utf8(text.stdout).unwrap();
    assert!(text.contains("hierarchy:") && text.contains("└── ") && text.contains("(no weight)"), "{text}");
}

#[test]
fn cli_convert_round_trips_and_refuses_bad_input_without_output() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = real_assets().into_iter().next().unwrap();
    let glb = dir.path().join("again.glb");
    let txt = dir.path().join("again_rig.txt");
    let out = rigel().arg("convert").arg(&path).arg("-o").arg(&glb).arg("--animate").output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_same_rig(&asset::load(&path).unwrap(), &asset::load(&glb).unwrap(), 1e-5, "cli glb");
    let out = rigel().arg("convert").arg(&glb).arg("-o").arg(&txt).arg("--deform").output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let deform = asset::load(&txt).unwrap();
    assert_eq!(deform.skeleton.unwrap().joints.len(), asset::load(&path).unwrap().deform_joints().len());
    assert_valid(&[glb]);

    let bytes = std::fs::read(&path).unwrap();
    let truncated = dir.path().join("truncated.glb");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let nan = dir.path().join("nan.obj");
    std::fs::write(&nan, b"v 0 0 0\nv 1 0 0\nv 0 inf 0\nf 1 2 3\n").unwrap();
    let cases: [(&Path, &[&str], &str); 4] = [
        (&truncated, &[], "truncated"),
        (&nan, &[], "non-finite position"),
        (&path, &["--max-vertices", "10"], "too large"),
        (&dir.path().join("absent.glb"), &[], "cannot read"),
    ];
    for (input, extra, message) in cases {
        let output = dir.path().join("out.glb");
        let out = rigel().arg("convert").arg(input).arg("-o").arg(&output).args(extra).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{message}: must fail");
        assert!(stderr.contains("error:") && stderr.contains(message), "{message}: {stderr}");
        assert!(!output.exists(), "{message}: no output file");
    }
    let leftovers = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .count();
    assert_eq!(leftovers, 0);
    let out = rigel().arg("convert").arg(&path).arg("-o").arg(dir.path().join("x.fbx")).output().unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("unknown file format"));
}

mod round_trip_properties {
    use super::*;
    use proptest::prelude::*;

    fn vec3() -> impl Strategy<Value = Vec3> {
        (-10.0f32..10.0, -10.0f32..10.0, -10.0f32..10.0).prop_map(|(x, y, z)| Vec3::new(x, y, z))
    }

    /// A random rig: a joint forest (parents precede children, some roots), optional rest rotations, a
    /// random triangle soup and 1 to 6 influences per vertex (repeats allowed).
    fn rig() -> impl Strategy<Value = RiggedAsset> {
        (1usize..10, 3usize..30).prop_flat_map(|(joints, vertices)| {
            let joint = (vec3(), proptest::option::of((vec3(), -3.0f32..3.0)), any::<u32>());
            let influence = (0..joints as u32, 0.01f32..1.0);
            (
                proptest::collection::vec(joint, joints),
                proptest::collection::vec(vec3(), vertices),
                proptest::collection::vec(
                    [0..vertices as u32, 0..vertices as u32, 0..vertices as u32],
                    1..20,
                ),
                proptest::collection::vec(proptest::collection::vec(influence, 1..7), vertices),
            )
                .prop_map(|(joints, positions, triangles, influences)| {
                    let joints = joints
                        .into_iter()
                        .enumerate()
                        .map(|(j, (position, rotation, parent_pick))| asset::Joint {
                            name: format!("joint {j}"),
                            parent: (j > 0 && parent_pick % 5 != 0).then(|| parent_pick as usize % j),
                            rest_position: position,
                            rest_rotation: rotation.map(|(axis, angle)| {
                                glam::Quat::from_axis_angle(axis.try_normalize().unwrap_or(Vec3::X), angle)
                            }),
                            tail: None,
                        })
                        .collect();
                    let influences = influences
                        .into_iter()
                        .map(|v| {
                            v.into_iter().map(|(joint, weight)| asset::Influence { joint, weight }).collect()
                        })
                        .collect();
                    RiggedAsset {
                        mesh: asset::Mesh { positions, triangles, ..Default::default() },
                        skeleton: Some(asset::Skeleton { joints }),
                        skin: Some(asset::Skin { influences }),
                        animations: Vec::new(),
                        to_source: Mat4::IDENTITY,
                    }
                })
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

        #[test]
        fn glb_round_trip_keeps_joints_names_rotations_and_top4_weights(mut rig in rig()) {
            asset::sanity::check_asset(&mut rig, &Default::default(), &mut Vec::new()).unwrap();
            let glb = asset::to_glb(&rig, &ExportOptions { animate: true, ..Default::default() }).unwrap();
            let back = asset::load_glb_bytes(&glb).unwrap();
            assert_same_rig(&rig, &back, 1e-4, "proptest");
            for (a, b) in rig.skeleton.as_ref().unwrap().joints.iter().zip(&back.skeleton.as_ref().unwrap().joints) {
                if let (Some(qa), Some(qb)) = (a.rest_rotation, b.rest_rotation) {
                    prop_assert!(qa.dot(qb).abs() > 1.0 - 1e-5, "{} rotation {qa} -> {qb}", a.name);
                }
            }
            for inf in back.skin.as_ref().unwrap().influences.iter() {
                prop_assert!(inf.len() <= 4);
                prop_assert!((inf.iter().map(|i| i.weight).sum::<f32>() - 1.0).abs() < 1e-6);
            }
        }

        #[test]
        fn normalised_assets_export_in_source_space(rig in rig(), scale in 0.01f32..100.0, offset in vec3()) {
            let mut rig = rig;
            asset::sanity::check_asset(&mut rig, &Default::default(), &mut Vec::new()).unwrap();
            let mut moved = rig.clone();
            moved.transform(Mat4::from_scale(Vec3::splat(scale)) * Mat4::from_translation(offset));
            moved.normalize();
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("out.glb");
            asset::save(&path, &moved, &ExportOptions::default()).unwrap();
            assert_same_rig(&rig, &asset::load(&path).unwrap(), 1e-3, "source space");
        }
    }
}

#[test]
fn fuzz_corpora_replay_without_panics_and_accepted_inputs_meet_the_invariants() {
    type Target = fn(&[u8]) -> Result<RiggedAsset, AssetError>;
    let targets: [(&str, Target); 3] = [
        ("gltf_import", asset::fuzzing::gltf),
        ("obj_import", asset::fuzzing::obj),
        ("rignet_import", asset::fuzzing::rignet),
    ];
    for (target, run) in targets {
        let dir = Path::new(ROOT).join("fuzz/corpus").join(target);
        let mut files: Vec<PathBuf> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
        files.sort();
        assert!(files.len() >= 3, "{target}: seed corpus too small");
        let (mut accepted, mut rejected) = (0, 0);
        for file in &files {
            match run(&std::fs::read(file).unwrap()) {
                Ok(asset) => {
                    asset::fuzzing::invariants(&asset).unwrap_or_else(|v| panic!("{}: {v}", file.display()));
                    accepted += 1;
                }
                Err(_) => rejected += 1,
            }
        }
        assert!(
            accepted > 0 && rejected > 0,
            "{target}: seeds should cover both outcomes ({accepted} ok, {rejected} errors)"
        );
    }
}

#[test]
fn sparse_accessors_triangle_strips_and_data_uris_are_read() {
    let seed = Path::new(ROOT).join("fuzz/corpus/gltf_import/sparse_strip.gltf");
    let asset = asset::load(&seed).unwrap();
    let expected = [
        Vec3::new(0.0, 0.0, 1.0),
        Vec3::new(1.0, 0.0, 1.0),
        Vec3::new(0.0, 1.0, 1.0),
        Vec3::new(1.0, 1.0, 6.0),
    ];
    assert_eq!(asset.mesh.positions, expected);
    assert_eq!(asset.mesh.triangles, vec![[0, 1, 2], [2, 1, 3]]);
    assert!(asset.skeleton.is_none());
}
