//! `rigel label`: joints renamed to a vocabulary by the rule-based labeler, nothing else changed, output
//! refused when it cannot hold the rig or is the input.

use crate::assets::{assert_same_rig, assert_valid};
use crate::cli::rigel;
use rigel::asset::{self, RiggedAsset};
use std::path::{Path, PathBuf};

/// Runs `rigel label INPUT -o OUT --vocab VOCAB --json REPORT`; returns the output's import and the report.
fn label(input: &Path, dir: &Path, vocab: &str) -> (PathBuf, RiggedAsset, serde_json::Value) {
    let output = dir.join(format!("{vocab}.glb"));
    let report = dir.join(format!("{vocab}.json"));
    let out = rigel()
        .arg("label")
        .arg(input)
        .arg("-o")
        .arg(&output)
        .args(["--vocab", vocab, "--json"])
        .arg(&report)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(
        stdout.lines().count(),
        report["joints"].as_u64().unwrap() as usize,
        "one mapping line per joint"
    );
    (output.clone(), asset::load(&output).unwrap(), report)
}

/// The input with the report's names: what the output must import as.
fn renamed(input: &Path, report: &serde_json::Value) -> RiggedAsset {
    let mut expected = asset::load(input).unwrap();
    let labels = report["labels"].as_array().unwrap();
    let skeleton = expected.skeleton.as_mut().unwrap();
    assert_eq!(skeleton.joints.len(), labels.len());
    for (joint, label) in skeleton.joints.iter_mut().zip(labels) {
        assert_eq!(joint.name, label["raw"].as_str().unwrap());
        joint.name = label["name"].as_str().unwrap().to_string();
    }
    expected
}

/// Mesh, joints (names included), parents, weights and clips of `after` are `before`'s through a GLB round
/// trip (positions and key values within 1e-5 of the asset's size).
fn assert_same_unless_named(before: &RiggedAsset, after: &RiggedAsset, what: &str) {
    let (lo, hi) = before.bounds().unwrap();
    let tolerance = 1e-5 * (hi - lo).max_element();
    assert_same_rig(before, after, tolerance, what);
    assert_eq!(before.animations.len(), after.animations.len(), "{what}: clips");
    for (a, b) in before.animations.iter().zip(&after.animations) {
        assert_eq!(a.name, b.name, "{what}: clip name");
        assert_eq!(a.channels.len(), b.channels.len(), "{what}: {} channels", a.name);
        for (x, y) in a.channels.iter().zip(&b.channels) {
            assert!(x.joint == y.joint && x.property == y.property && x.interpolation == y.interpolation);
            assert_eq!(x.times, y.times, "{what}: {} key times", a.name);
            let close = x.values.iter().zip(&y.values).all(|(u, v)| (u - v).abs() <= tolerance.max(1e-5));
            assert!(x.values.len() == y.values.len() && close, "{what}: {} key values", a.name);
        }
    }
}

fn names(asset: &RiggedAsset) -> Vec<String> {
    asset.skeleton.as_ref().unwrap().joints.iter().map(|j| j.name.clone()).collect()
}

#[test]
fn label_renames_only_joints_of_mpfb_and_0ad_rigs() {
    let dir = tempfile::tempdir().unwrap();
    let data = crate::rigged_data_dir();
    let mpfb = data.join("mpfb/mpfb_game_engine_female_child_averagemuscle_averageweight.glb");
    let biped = data.join("0ad/skeletal__new__f_armor_dress.glb");
    let motion = data.join("../motion/0ad/skeletal__animal_lion__walk-run-idle.glb");
    let mut written = Vec::new();
    for (input, vocab) in [(&mpfb, "ue4"), (&mpfb, "mixamo"), (&biped, "unity"), (&motion, "mixamo")] {
        let sub = dir.path().join(input.file_stem().unwrap());
        std::fs::create_dir_all(&sub).unwrap();
        let (output, relabelled, report) = label(input, &sub, vocab);
        let what = format!("{} to {vocab}", input.display());
        assert_same_unless_named(&renamed(input, &report), &relabelled, &what);
        let unique: std::collections::HashSet<_> = names(&relabelled).into_iter().collect();
        assert_eq!(unique.len(), names(&relabelled).len(), "names are unique");
        written.push(output);
    }
    // MPFB's names are the UE4 mannequin's: labelling to UE4 keeps all 53 but `Root`, which becomes `root`.
    let expected: Vec<String> = names(&asset::load(&mpfb).unwrap())
        .into_iter()
        .map(|n| if n == "Root" { "root".into() } else { n })
        .collect();
    assert_eq!(names(&asset::load(&written[0]).unwrap()), expected);
    let mixamo = names(&asset::load(&written[1]).unwrap());
    for name in ["Hips", "Spine2", "LeftUpLeg", "RightForeArm", "LeftToeBase", "RightHandPinky3", "Root"] {
        assert!(mixamo.iter().any(|n| n == name), "MPFB to Mixamo lacks {name}: {mixamo:?}");
    }
    let unity = names(&asset::load(&written[2]).unwrap());
    for name in
        ["Hips", "Spine", "Chest", "UpperChest", "LeftShoulder", "RightLowerArm", "LeftLowerLeg", "Head"]
    {
        assert!(unity.iter().any(|n| n == name), "0 A.D. biped to Unity lacks {name}: {unity:?}");
    }
    assert!(!asset::load(&written[3]).unwrap().animations.is_empty(), "clips are kept");
    assert_valid(&written);
}

#[test]
fn label_refuses_outputs_without_a_rig_and_the_input_itself() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("biped.glb");
    std::fs::copy(crate::rigged_data_dir().join("0ad/skeletal__new__f_armor_dress.glb"), &input).unwrap();
    let before = std::fs::read(&input).unwrap();
    let obj = dir.path().join("biped.obj");
    for (output, extra, what) in
        [(&obj, None, "cannot hold"), (&input, None, "--force"), (&obj, Some("--vocab=vroid"), "vroid")]
    {
        let out = rigel().arg("label").arg(&input).arg("-o").arg(output).args(extra).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && stderr.contains(what), "{output:?}: {stderr}");
    }
    assert!(!obj.exists());
    assert_eq!(std::fs::read(&input).unwrap(), before);
    // A mesh without a skeleton has nothing to label.
    assert!(rigel().arg("convert").arg(&input).arg("-o").arg(&obj).status().unwrap().success());
    let unrigged = dir.path().join("unrigged.glb");
    let out = rigel().arg("label").arg(&obj).arg("-o").arg(&unrigged).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("biped.obj has no skeleton"), "{stderr}");
    assert!(!unrigged.exists());
    let out = rigel().arg("label").arg(&input).arg("-o").arg(&input).arg("--force").output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(names(&asset::load(&input).unwrap())[0], "Hips");
}
