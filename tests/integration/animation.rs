//! Animation clips through import, export and the commands that rewrite assets: the hand-made
//! `tests/data/clip.gltf` (STEP, LINEAR and CUBICSPLINE on translation, rotation and scale, under a scaled
//! and turned group node; made by `tests/data/make_clip.py`) and the 54 real 0 A.D. clips in
//! `../shared/data/motion` (skipped with a notice when absent).
//!
//! "Moves as the file does" is checked on skinning matrices: per joint, global(t) * inverse bind in the
//! file (glTF rules, node channels sampled here) against global(t) * rest frame^-1 in Rigel's data model
//! (the library's `clip_transforms`).

use crate::assets::assert_valid;
use crate::cli::rigel;
use glam::{Mat4, Quat, Vec3};
use rigel::asset::{self, Channel, ExportOptions, ImportOptions, Interpolation, Property, RiggedAsset};
use rigel::geometry::pose::clip_transforms;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

const CLIP: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/clip.gltf");

/// The shared motion clips, or `None` with a visible notice.
pub fn motion_dir() -> Option<PathBuf> {
    let dir = crate::rigged_data_dir().join("../motion");
    if dir.join("manifest.jsonl").is_file() {
        Some(dir)
    } else {
        eprintln!("SKIP: {} not found; real-clip tests not run", dir.display());
        None
    }
}

fn motion_files(dir: &Path) -> Vec<(PathBuf, serde_json::Value)> {
    let manifest = std::fs::read_to_string(dir.join("manifest.jsonl")).unwrap();
    manifest
        .lines()
        .map(|line| {
            let row: serde_json::Value = serde_json::from_str(line).unwrap();
            (dir.join(row["path"].as_str().unwrap()), row)
        })
        .collect()
}

/// A channel's value at time `t` by the glTF interpolation rules (clamped outside the keys): the file
/// side's sampler, written apart from `Channel::sample` so that the library's is checked against it.
fn sample(c: &Channel, t: f32) -> Vec<f32> {
    let width = c.property.width();
    let per_key = c.interpolation.elements_per_key();
    let element = |k: usize, e: usize| &c.values[(k * per_key + e) * width..][..width];
    let value = |k: usize| element(k, per_key / 2).to_vec();
    let last = c.times.len() - 1;
    if t <= c.times[0] {
        return value(0);
    }
    if t >= c.times[last] {
        return value(last);
    }
    let k = c.times.iter().rposition(|&x| x <= t).unwrap();
    let (t0, t1) = (c.times[k], c.times[k + 1]);
    let s = (t - t0) / (t1 - t0);
    let mut out: Vec<f32> = match c.interpolation {
        Interpolation::Step => value(k),
        Interpolation::Linear if c.property == Property::Rotation => {
            Quat::from_slice(&value(k)).slerp(Quat::from_slice(&value(k + 1)), s).to_array().to_vec()
        }
        Interpolation::Linear => (0..width).map(|i| value(k)[i] * (1.0 - s) + value(k + 1)[i] * s).collect(),
        Interpolation::CubicSpline => {
            let (s2, s3, d) = (s * s, s * s * s, t1 - t0);
            let (out_tangent, in_tangent) = (element(k, 2), element(k + 1, 0));
            (0..width)
                .map(|i| {
                    (2.0 * s3 - 3.0 * s2 + 1.0) * value(k)[i]
                        + (s3 - 2.0 * s2 + s) * d * out_tangent[i]
                        + (-2.0 * s3 + 3.0 * s2) * value(k + 1)[i]
                        + (s3 - s2) * d * in_tangent[i]
                })
                .collect()
        }
    };
    if c.property == Property::Rotation {
        let q = Quat::from_slice(&out).normalize();
        out = q.to_array().to_vec();
    }
    out
}

/// Local TRS with the channels of `target` at time `t` applied.
fn animated(rest: (Vec3, Quat, Vec3), channels: &[&Channel], t: f32) -> Mat4 {
    let (mut tr, mut r, mut s) = rest;
    for c in channels {
        let v = sample(c, t);
        match c.property {
            Property::Translation => tr = Vec3::from_slice(&v),
            Property::Rotation => r = Quat::from_slice(&v),
            Property::Scale => s = Vec3::from_slice(&v),
        }
    }
    Mat4::from_scale_rotation_translation(s, r, tr)
}

/// The file's clips read by the gltf crate, as channels whose `joint` is the target node index, and the
/// skinning matrix of each joint (by name) at time `t` of clip `clip`, channels on non-joint nodes left out.
struct Source {
    document: gltf::Document,
    clips: Vec<(String, Vec<Channel>)>,
    inverse_binds: Vec<Mat4>,
}

impl Source {
    fn read(path: &Path) -> Source {
        let (document, buffers, _) = gltf::import(path).unwrap();
        let get = |b: gltf::Buffer| Some(&buffers[b.index()][..]);
        let skin = document.skins().next().unwrap();
        let inverse_binds = skin
            .reader(get)
            .read_inverse_bind_matrices()
            .unwrap()
            .map(|m| Mat4::from_cols_array_2d(&m))
            .collect();
        let clips = document
            .animations()
            .map(|a| {
                let channels = a
                    .channels()
                    .map(|c| {
                        let reader = c.reader(get);
                        let times: Vec<f32> = reader.read_inputs().unwrap().collect();
                        use gltf::animation::util::ReadOutputs;
                        let (property, values): (Property, Vec<f32>) = match reader.read_outputs().unwrap() {
                            ReadOutputs::Translations(v) => (Property::Translation, v.flatten().collect()),
                            ReadOutputs::Rotations(v) => {
                                (Property::Rotation, v.into_f32().flatten().collect())
                            }
                            ReadOutputs::Scales(v) => (Property::Scale, v.flatten().collect()),
                            ReadOutputs::MorphTargetWeights(_) => panic!("no morph targets here"),
                        };
                        let interpolation = match c.sampler().interpolation() {
                            gltf::animation::Interpolation::Step => Interpolation::Step,
                            gltf::animation::Interpolation::Linear => Interpolation::Linear,
                            gltf::animation::Interpolation::CubicSpline => Interpolation::CubicSpline,
                        };
                        Channel { joint: c.target().node().index(), property, interpolation, times, values }
                    })
                    .collect();
                (a.name().unwrap_or_default().to_string(), channels)
            })
            .collect();
        Source { document, clips, inverse_binds }
    }

    fn skinning(&self, clip: usize, t: f32) -> HashMap<String, Mat4> {
        let skin = self.document.skins().next().unwrap();
        let joints: Vec<usize> = skin.joints().map(|n| n.index()).collect();
        let mut parent = HashMap::new();
        for node in self.document.nodes() {
            for child in node.children() {
                parent.insert(child.index(), node.index());
            }
        }
        let local = |n: usize| {
            let (t_, r, s) = self.document.nodes().nth(n).unwrap().transform().decomposed();
            let mine: Vec<&Channel> =
                self.clips[clip].1.iter().filter(|c| c.joint == n && joints.contains(&n)).collect();
            animated((Vec3::from(t_), Quat::from_array(r), Vec3::from(s)), &mine, t)
        };
        let global = |mut n: usize| {
            let mut m = local(n);
            while let Some(&p) = parent.get(&n) {
                m = local(p) * m;
                n = p;
            }
            m
        };
        joints
            .iter()
            .enumerate()
            .map(|(k, &n)| {
                let name = self.document.nodes().nth(n).unwrap().name().unwrap_or_default().to_string();
                (name, global(n) * self.inverse_binds[k])
            })
            .collect()
    }
}

/// Rigel's skinning matrix of each joint (by name) at time `t` of its clip `clip`: the library's sampler
/// and forward kinematics (`Channel::sample`, `clip_transforms`), checked against the file's glTF rules.
fn skinning(asset: &RiggedAsset, clip: usize, t: f32) -> HashMap<String, Mat4> {
    let skeleton = asset.skeleton.as_ref().unwrap();
    let transforms = clip_transforms(skeleton, &asset.animations[clip], t).unwrap();
    skeleton.joints.iter().zip(transforms).map(|(j, s)| (j.name.clone(), Mat4::from(s))).collect()
}

/// Every joint of `ours` moves as in the file, at `times` of each clip (matched by name).
fn assert_moves_as_the_file(ours: &RiggedAsset, source: &Source, times: &[f32], what: &str) {
    let size = {
        let (lo, hi) = ours.bounds().unwrap();
        (hi - lo).max_element().max(1.0)
    };
    for (clip, animation) in ours.animations.iter().enumerate() {
        let theirs = source.clips.iter().position(|(n, _)| *n == animation.name).unwrap();
        for &t in times {
            let expected = source.skinning(theirs, t);
            for (name, m) in skinning(ours, clip, t) {
                let e = expected[&name];
                let diff = (m - e).to_cols_array().iter().fold(0f32, |a, d| a.max(d.abs()));
                assert!(
                    diff <= 2e-4 * size,
                    "{what}: clip {} joint {name} at t={t}: off by {diff}",
                    animation.name
                );
            }
        }
    }
}

#[test]
fn handmade_clip_imports_into_joint_frames_and_moves_as_the_file_does() {
    let imported = asset::load_with(CLIP, &ImportOptions::default()).unwrap();
    let clips = &imported.asset.animations;
    let names: Vec<&str> = clips.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(names, ["handmade", "swing"]);
    // The Armature group node's channel is left out, and said so.
    assert_eq!(clips[0].channels.len(), 7);
    assert!(
        imported
            .warnings
            .iter()
            .any(|w| w.contains("handmade") && w.contains("Armature") && w.contains("not a joint")),
        "{:?}",
        imported.warnings
    );
    let kinds: Vec<(usize, Property, Interpolation)> =
        clips[0].channels.iter().map(|c| (c.joint, c.property, c.interpolation)).collect();
    use Interpolation::*;
    use Property::*;
    assert_eq!(
        kinds,
        [
            (0, Translation, Linear),
            (0, Rotation, Linear),
            (1, Rotation, Step),
            (1, Scale, Linear),
            (2, Rotation, CubicSpline),
            (2, Translation, CubicSpline),
            (2, Scale, Step)
        ]
    );
    let source = Source::read(Path::new(CLIP));
    let times = [0.0, 0.1, 0.3, 0.5, 0.6, 0.8, 1.0, 1.5, 2.0];
    assert_moves_as_the_file(&imported.asset, &source, &times, "clip.gltf");
}

#[test]
fn handmade_clip_round_trips_through_glb_and_gltf_and_validates() {
    let original = asset::load(CLIP).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let source = Source::read(Path::new(CLIP));
    let mut written = Vec::new();
    for name in ["clip.glb", "clip.gltf"] {
        let out = dir.path().join(name);
        asset::save(&out, &original, &ExportOptions::default()).unwrap();
        let again = asset::load(&out).unwrap();
        // Rigel writes clips in its own joint frames, so they come back bit for bit.
        assert_eq!(again.animations, original.animations, "{name}");
        assert_moves_as_the_file(&again, &source, &[0.0, 0.4, 0.9, 2.0], name);
        written.push(out);
    }
    // Through the normalised frame and back: equal within f32 rounding.
    let mut normalised = original.clone();
    normalised.normalize();
    let out = dir.path().join("normalised.glb");
    asset::save(&out, &normalised, &ExportOptions::default()).unwrap();
    let again = asset::load(&out).unwrap();
    for (a, b) in again
        .animations
        .iter()
        .flat_map(|a| &a.channels)
        .zip(original.animations.iter().flat_map(|a| &a.channels))
    {
        assert_eq!(
            (a.joint, a.property, a.interpolation, &a.times),
            (b.joint, b.property, b.interpolation, &b.times)
        );
        assert!(a.values.iter().zip(&b.values).all(|(x, y)| (x - y).abs() <= 1e-5 * y.abs().max(1.0)));
    }
    written.push(out);
    assert_valid(&written);
}

#[test]
fn convert_keeps_clips_beside_the_synthetic_swing_and_pose_keeps_them() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("animated.glb");
    let status = rigel().args(["convert", CLIP, "--animate", "-o"]).arg(&out).status().unwrap();
    assert!(status.success());
    let names: Vec<String> = asset::load(&out).unwrap().animations.into_iter().map(|a| a.name).collect();
    assert_eq!(names, ["handmade", "swing", "swing_2"]);
    let report = rigel().args(["inspect", "--json"]).arg(&out).output().unwrap();
    let report: serde_json::Value = serde_json::from_slice(&report.stdout).unwrap();
    assert_eq!(
        report["animations"][0],
        serde_json::json!({ "name": "handmade", "channels": 7, "duration_s": 1.0 })
    );
    let obj = dir.path().join("mesh.obj");
    let output = rigel().args(["convert", CLIP, "-o"]).arg(&obj).output().unwrap();
    assert!(output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("cannot hold animations; left out 2 clips"));
    let posed = dir.path().join("posed.glb");
    assert!(rigel().arg("pose").arg(&out).arg("-o").arg(&posed).status().unwrap().success());
    assert_eq!(asset::load(&posed).unwrap().animations.len(), 3);
    assert_valid(&[out, posed]);
}

#[test]
fn real_clips_import_unchanged_round_trip_and_validate() {
    let Some(dir) = motion_dir() else { return };
    let files = motion_files(&dir);
    assert_eq!(files.len(), 16);
    let out_dir = tempfile::tempdir().unwrap();
    let mut written = Vec::new();
    let mut clip_count = 0;
    for (k, (path, row)) in files.iter().enumerate() {
        let id = row["id"].as_str().unwrap();
        let imported = asset::load_with(path, &ImportOptions::default()).unwrap();
        assert!(imported.warnings.iter().all(|w| !w.contains("animation")), "{id}: {:?}", imported.warnings);
        let ours = imported.asset;
        let source = Source::read(path);
        let expected: Vec<&str> =
            row["clips"].as_array().unwrap().iter().map(|c| c["name"].as_str().unwrap()).collect();
        let names: Vec<&str> = ours.animations.iter().map(|a| a.name.as_str()).collect();
        assert_eq!(names, expected, "{id}");
        // The file's node frames are its rest frames: every key comes through bit for bit, on the joint
        // of the same name.
        let joints = &ours.skeleton.as_ref().unwrap().joints;
        for (animation, (_, theirs)) in ours.animations.iter().zip(&source.clips) {
            assert_eq!(animation.channels.len(), theirs.len(), "{id}");
            for (a, b) in animation.channels.iter().zip(theirs) {
                let node_name =
                    source.document.nodes().nth(b.joint).unwrap().name().unwrap_or_default().to_string();
                assert_eq!(joints[a.joint].name, node_name, "{id}");
                assert_eq!(
                    (a.property, a.interpolation, &a.times, &a.values),
                    (b.property, b.interpolation, &b.times, &b.values),
                    "{id}"
                );
            }
        }
        clip_count += ours.animations.len();
        let duration: f32 = ours
            .animations
            .iter()
            .map(|a| a.channels.iter().map(|c| *c.times.last().unwrap()).fold(0.0, f32::max))
            .sum();
        assert!((duration - row["duration_s"].as_f64().unwrap() as f32).abs() < 1e-3, "{id}: {duration} s");
        assert_moves_as_the_file(&ours, &source, &[0.0, 0.35], id);
        let out = out_dir.path().join(format!("{k:02}.glb"));
        asset::save(&out, &ours, &ExportOptions { animate: k % 2 == 0, ..Default::default() }).unwrap();
        let mut again = asset::load(&out).unwrap();
        again.animations.truncate(ours.animations.len());
        assert_eq!(again.animations, ours.animations, "{id}");
        written.push(out);
    }
    assert_eq!(clip_count, 54);
    if let Some((files, ..)) = assert_valid(&written) {
        eprintln!("validator: {files} GLBs with 54 real clips, 0 errors, 0 warnings");
    }
}

#[test]
fn deform_reduction_keeps_channels_on_their_joints_and_lists_the_dropped() {
    let Some(dir) = motion_dir() else { return };
    let path = dir.join("0ad/skeletal__new__m_tunic_short__walk-run-idle-attack.glb");
    let full = asset::load(&path).unwrap();
    let options = ImportOptions { deform_only: true, ..Default::default() };
    let imported = asset::load_with(&path, &options).unwrap();
    let deform = &imported.asset;
    let (kept, all) =
        (deform.skeleton.as_ref().unwrap().joints.len(), full.skeleton.as_ref().unwrap().joints.len());
    assert!(kept < all, "the biped has helper joints to drop ({kept} of {all})");
    assert!(
        imported.warnings.iter().any(|w| w.contains("outside the deform skeleton")),
        "{:?}",
        imported.warnings
    );
    for (a, b) in deform.animations.iter().zip(&full.animations) {
        assert_eq!(a.channels.len(), 2 * kept, "{}: a translation and a rotation per kept joint", a.name);
        assert!(b.channels.len() > a.channels.len());
    }
    assert_moves_as_the_file(deform, &Source::read(&path), &[0.0, 0.5], "deform");
}

#[test]
fn skin_gives_the_mesh_the_skeletons_clips() {
    let Some(dir) = motion_dir() else { return };
    let skeleton = dir.join("0ad/skeletal__hawk__fly-glide.glb");
    let mesh = crate::rigged_data_dir().join("0ad/skeletal__hawk.glb");
    let out_dir = tempfile::tempdir().unwrap();
    let out = out_dir.path().join("hawk.glb");
    let status =
        rigel().arg("skin").arg(&mesh).arg("--skeleton").arg(&skeleton).arg("-o").arg(&out).status().unwrap();
    assert!(status.success());
    let names: Vec<String> = asset::load(&out).unwrap().animations.into_iter().map(|a| a.name).collect();
    assert_eq!(names, ["hawk_flight", "hawk_glide"]);
    assert_valid(&[out]);
}
