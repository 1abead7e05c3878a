//! The rig area: tokenizer fuzz-corpus replay, and (with real assets) tokenizer and metrics end to end.

use rigel::rig::tokenizer::fuzz_case;
use std::path::Path;

/// Every file of the decoder's fuzz corpus decodes without a panic; files named `valid_*` decode to a
/// skeleton that re-encodes to the same tokens (they are written in canonical order).
#[test]
fn skeleton_token_fuzz_corpus_replays() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz/corpus/skeleton_tokens"));
    let mut files = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        let (tokenizer, tokens) = fuzz_case(&std::fs::read(&path).unwrap());
        let decoded = tokenizer.decode(&tokens);
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        if name.starts_with("valid_") {
            let skeleton = decoded.unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(tokenizer.encode(&skeleton).unwrap().tokens, tokens, "{name}");
        } else {
            assert!(decoded.is_err(), "{name} should be rejected");
        }
        files += 1;
    }
    assert!(files >= 10, "corpus has {files} files");
}

use glam::Vec3;
use rigel::asset::{load, ImportOptions};
use rigel::rig::evaluate::{evaluate_asset, EvalError, Side, SkinAlignment};
use rigel::rig::metrics::{skin_metrics, DenseWeights};
use rigel::rig::tokenizer::{dequantise, quantise, Tokenizer};
use serde_json::json;
use std::process::Command;

/// A file of the shared rigged data.
fn real(path: &str) -> std::path::PathBuf {
    crate::rigged_data_dir().join(path)
}

fn real_assets() -> Vec<std::path::PathBuf> {
    let manifest = std::fs::read_to_string(real("manifest.jsonl")).unwrap();
    manifest
        .lines()
        .map(|l| real(serde_json::from_str::<serde_json::Value>(l).unwrap()["path"].as_str().unwrap()))
        .collect()
}

/// Every real deform skeleton that is one tree tokenises, and decodes to its quantised self.
#[test]
fn real_skeletons_round_trip_through_the_tokenizer() {
    let tokenizer = Tokenizer::new(128);
    let options = ImportOptions { deform_only: true, ..ImportOptions::default() };
    let (mut encoded, mut total) = (0, 0);
    for path in real_assets() {
        let mut asset = rigel::asset::load_with(&path, &options).unwrap().asset;
        asset.normalize();
        let skeleton = asset.skeleton.unwrap();
        total += 1;
        let Ok(tokens) = tokenizer.encode(&skeleton) else { continue };
        encoded += 1;
        let decoded = tokenizer.decode(&tokens.tokens).unwrap();
        for (k, &j) in tokens.order.iter().enumerate() {
            let p = skeleton.joints[j].rest_position;
            let q = decoded.joints[k].rest_position;
            assert_eq!(q.to_array(), [p.x, p.y, p.z].map(|c| dequantise(quantise(c))), "{}", path.display());
        }
    }
    assert_eq!(total, 157);
    assert!(encoded * 10 >= total * 9, "only {encoded} of {total} real skeletons are single trees");
}

fn rigel() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rigel"))
}

/// A real asset against itself scores zero everywhere; with every joint moved it does not.
#[test]
fn evaluate_asset_is_zero_on_itself_and_sees_moved_joints() {
    let gt = load(real("0ad/skeletal__Croc.glb")).unwrap();
    let same = evaluate_asset(&gt, &gt).unwrap();
    for (name, value) in
        [("j2j", same.j2j), ("j2b", same.j2b), ("b2b", same.b2b), ("l1", same.skin_l1), ("kl", same.skin_kl)]
    {
        assert_eq!(value, Some(0.0), "{name}");
    }
    assert_eq!((same.joint_iou, same.skin_precision, same.skin_recall), (Some(1.0), Some(1.0), Some(1.0)));
    assert!(same.ot_w1.is_none() && !same.weights_transferred);
    assert_eq!(same.skin_alignment, Some(SkinAlignment::Index));
    let mut moved = gt.clone();
    let extent = {
        let (lo, hi) = gt.bounds().unwrap();
        (hi - lo).max_element()
    };
    // A generic direction: OT is indifferent between joints lying on a line along the shift.
    let shift = glam::Vec3::new(0.6, 0.3, 0.742).normalize() * 0.01 * extent;
    for joint in &mut moved.skeleton.as_mut().unwrap().joints {
        joint.rest_position += shift;
    }
    let d = evaluate_asset(&moved, &gt).unwrap();
    assert_eq!(d.skin_alignment, Some(SkinAlignment::OptimalTransport));
    assert!((d.j2j.unwrap() - 1.0).abs() < 0.2, "{d:?}"); // every joint 0.01 away, nearest neighbours mostly themselves
    assert!(d.ot_w1.unwrap() > 0.0 && d.skin_l1.unwrap() < 0.05, "{d:?}");
}

/// `rigel skin` re-skins a real asset with its own skeleton: valid weights on every vertex, close to the
/// artist's weights on this simple rig.
#[test]
fn skin_cli_reskins_a_real_asset() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("croc.glb");
    let src = real("0ad/skeletal__Croc.glb");
    let status =
        rigel().arg("skin").arg(&src).arg("--skeleton").arg(&src).arg("-o").arg(&out).status().unwrap();
    assert!(status.success());
    let (ours, theirs) = (load(&out).unwrap(), load(&src).unwrap());
    let (a, b) = (&ours.skeleton.as_ref().unwrap().joints, &theirs.skeleton.as_ref().unwrap().joints);
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert!(x.name == y.name && x.parent == y.parent && x.rest_position.distance(y.rest_position) < 1e-4);
    }
    let joints = theirs.skeleton.as_ref().unwrap().joints.len();
    let skin = ours.skin.as_ref().unwrap();
    assert_eq!(skin.influences.len(), ours.mesh.positions.len());
    for row in &skin.influences {
        assert!(row.iter().all(|i| i.weight >= 0.0 && i.weight.is_finite()));
        assert!((row.iter().map(|i| i.weight).sum::<f32>() - 1.0).abs() < 1e-5);
    }
    let m = skin_metrics(
        &DenseWeights::from_skin(skin, joints).unwrap(),
        &DenseWeights::from_skin(theirs.skin.as_ref().unwrap(), joints).unwrap(),
    )
    .unwrap();
    // Far from the artist's weights on this rig (see the baseline numbers), but far better than chance
    // (l1_point near 2, no shared influences).
    assert!(m.l1_point < 1.4 && m.recall > 0.4, "{m:?}");
    // Bad input: a missing mesh fails with a message and writes nothing.
    let missing = dir.path().join("missing.glb");
    let bad = dir.path().join("bad.glb");
    let output =
        rigel().arg("skin").arg(&missing).arg("--skeleton").arg(&src).arg("-o").arg(&bad).output().unwrap();
    assert!(!output.status.success() && !bad.exists());
    assert!(String::from_utf8_lossy(&output.stderr).starts_with("error:"));
}

/// Bone heat used to starve leaf joints (glTF leaves have no tails): the hawk's Head, Tail and both Digit
/// joints got no weight (5 of 9 weighted). Every joint now moves vertices, and a joint with no region of
/// its own (far outside the mesh) is reported, by the library and by `rigel skin`.
#[test]
fn skin_pipeline_weights_every_hawk_joint_and_reports_a_starved_one() {
    use rigel::pipeline::skin::{skin, SkinOptions};
    let hawk = load(real("0ad/skeletal__hawk.glb")).unwrap();
    let (_, report) = skin(&hawk, &hawk, &SkinOptions::default()).unwrap();
    assert_eq!(report.heated.len(), 9);
    assert!(report.vertices_per_joint.iter().all(|&n| n > 0), "{:?}", report.vertices_per_joint);
    assert!(report.unweighted().is_empty());

    let mut far = hawk.clone();
    let skeleton = far.skeleton.as_mut().unwrap();
    let body = skeleton.joints.iter().position(|j| j.name == "Body").unwrap();
    let mut lost = skeleton.joints[body].clone();
    (lost.name, lost.parent, lost.rest_position) = ("lost".into(), Some(body), Vec3::splat(100.0));
    skeleton.joints.push(lost);
    let (_, report) = skin(&hawk, &far, &SkinOptions { all_joints: true, ..Default::default() }).unwrap();
    assert_eq!(report.unweighted(), [9]);

    let dir = tempfile::tempdir().unwrap();
    let (skeleton_file, out) = (dir.path().join("far.glb"), dir.path().join("out.glb"));
    rigel::asset::save(&skeleton_file, &far, &Default::default()).unwrap();
    let src = real("0ad/skeletal__hawk.glb");
    let output = rigel()
        .arg("skin")
        .arg(&src)
        .args(["--all-joints", "--skeleton"])
        .arg(&skeleton_file)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert!(
        stderr.contains("joint 9 (lost) moves no vertex") && stderr.contains("9 of 10 heated joints"),
        "{stderr}"
    );
}

/// `rigel eval` on a small real set: all zeros against itself, non-zero against a copy with moved joints,
/// both methods side by side in one report; a missing prediction directory is an error.
#[test]
fn eval_cli_reports_zeros_on_itself_and_errors_on_a_perturbed_copy() {
    let dir = tempfile::tempdir().unwrap();
    let (gt, moved) = (dir.path().join("gt"), dir.path().join("moved"));
    std::fs::create_dir_all(gt.join("0ad")).unwrap();
    std::fs::create_dir_all(moved.join("0ad")).unwrap();
    let names = ["0ad/skeletal__Croc.glb", "0ad/skeletal__animal_tuna.glb"];
    let mut manifest = String::new();
    for (k, name) in names.iter().enumerate() {
        std::fs::copy(real(name), gt.join(name)).unwrap();
        let mut asset = load(real(name)).unwrap();
        for joint in &mut asset.skeleton.as_mut().unwrap().joints {
            joint.rest_position.x += 0.05;
        }
        rigel::asset::save(moved.join(name), &asset, &Default::default()).unwrap();
        manifest
            .push_str(&format!("{{\"path\": \"{name}\", \"category\": \"{}\"}}\n", ["quadruped", "fish"][k]));
    }
    std::fs::write(gt.join("manifest.jsonl"), manifest).unwrap();
    let (json, md) = (dir.path().join("report.json"), dir.path().join("report.md"));
    let output = rigel()
        .args(["eval", "--pred"])
        .arg(&gt)
        .arg("--pred")
        .arg(&moved)
        .arg("--gt")
        .arg(&gt)
        .arg("--json")
        .arg(&json)
        .arg("--markdown")
        .arg(&md)
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let (itself, perturbed) = (&report["methods"][0], &report["methods"][1]);
    for key in ["j2j", "j2b", "b2b", "skin_l1", "skin_l2", "skin_kl"] {
        assert_eq!(itself["mean"][key], 0.0, "{key}");
    }
    assert!(itself["mean"]["mesh_chamfer"].as_f64().unwrap() < 1e-6); // closest-point round-off only
    for key in ["skin_precision", "skin_recall", "joint_iou"] {
        assert_eq!(itself["mean"][key], 1.0, "{key}");
    }
    // Identical skeletons need no transport: ot_w1 does not apply there, and the report says so.
    assert_eq!((&itself["failures"]["ot_w1"], &itself["not_applicable"]["ot_w1"]), (&json!(0), &json!(2)));
    assert!(itself["notes"][0].as_str().unwrap().contains("joint index"), "{}", itself["notes"]);
    assert_eq!((&itself["coverage"], &itself["missing"]), (&json!(1.0), &json!([])));
    // Nothing fails on a set against itself; facts like weights_transferred are no metric.
    assert!(itself["failures"].as_object().unwrap().values().all(|v| v == 0), "{}", itself["failures"]);
    assert!(itself["mean"].get("weights_transferred").is_none());
    assert!(perturbed["mean"]["j2j"].as_f64().unwrap() > 0.5);
    assert_eq!(perturbed["failures"]["ot_w1"], 0);
    assert!(perturbed["mean"]["ot_w1"].as_f64().unwrap() > 0.0);
    assert_eq!(perturbed["per_category"]["fish"]["assets"], 1);
    let table = std::fs::read_to_string(&md).unwrap();
    assert!(table.contains("| quadruped | 1 |") && table.contains("skeletal__animal_tuna.glb"));
    let missing = rigel().args(["eval", "--pred", "/no/such/dir", "--gt"]).arg(&gt).output().unwrap();
    assert!(!missing.status.success());
}

/// A static mesh scores no rig metric: it is an error naming the side, not a row of nulls.
#[test]
fn evaluate_asset_refuses_unrigged_sides() {
    let gt = load(real("0ad/skeletal__animal_tuna.glb")).unwrap();
    let mut unrigged = gt.clone();
    unrigged.skin = None;
    assert_eq!(evaluate_asset(&unrigged, &gt), Err(EvalError::NoSkin(Side::Prediction)));
    unrigged.skeleton = None;
    assert_eq!(evaluate_asset(&unrigged, &gt), Err(EvalError::NoSkeleton(Side::Prediction)));
    assert_eq!(evaluate_asset(&gt, &unrigged), Err(EvalError::NoSkeleton(Side::Reference)));
    assert!(EvalError::NoSkeleton(Side::Prediction).to_string().contains("prediction has no skeleton"));
}

/// Coverage is part of `rigel eval`'s result: a missing or unrigged prediction is listed and fails the run
/// unless `--allow-missing`, then lowers `coverage`; a `.gltf` prediction pairs with a `.glb` reference by
/// stem; a method where nothing pairs is an error that says how files pair.
#[test]
fn eval_cli_reports_coverage_of_missing_and_unrigged_predictions() {
    let dir = tempfile::tempdir().unwrap();
    let (gt, partial, static_dir, unpaired) = (
        dir.path().join("gt"),
        dir.path().join("partial"),
        dir.path().join("static"),
        dir.path().join("other"),
    );
    let names = ["0ad/skeletal__animal_tuna.glb", "0ad/skeletal__Croc.glb"];
    for d in [&gt, &partial, &static_dir, &unpaired] {
        std::fs::create_dir_all(d.join("0ad")).unwrap();
    }
    for name in names {
        std::fs::copy(real(name), gt.join(name)).unwrap();
    }
    // partial: tuna as .gltf (pairs by stem), Croc missing. static: tuna unrigged, Croc as is.
    let tuna = load(real(names[0])).unwrap();
    rigel::asset::save(partial.join("0ad/skeletal__animal_tuna.gltf"), &tuna, &Default::default()).unwrap();
    let mut unrigged = tuna.clone();
    (unrigged.skeleton, unrigged.skin) = (None, None);
    rigel::asset::save(static_dir.join(names[0]), &unrigged, &Default::default()).unwrap();
    std::fs::copy(real(names[1]), static_dir.join(names[1])).unwrap();
    std::fs::copy(real(names[1]), unpaired.join("0ad/croc_v2.glb")).unwrap();

    let json = dir.path().join("report.json");
    let eval = |pred: &Path, extra: &[&str]| {
        rigel()
            .args(["eval", "--pred"])
            .arg(pred)
            .arg("--gt")
            .arg(&gt)
            .arg("--json")
            .arg(&json)
            .args(extra)
            .output()
            .unwrap()
    };
    for (pred, reason) in [(&partial, "no prediction"), (&static_dir, "no skeleton")] {
        let out = eval(pred, &[]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && !json.exists(), "{}: {stderr}", pred.display());
        assert!(stderr.contains("--allow-missing") && stderr.contains(reason), "{stderr}");
        let out = eval(pred, &["--allow-missing"]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
        let method = &report["methods"][0];
        assert_eq!((&method["coverage"], &method["scored"]), (&json!(0.5), &json!(1)), "{method}");
        let missing = method["missing"].as_array().unwrap();
        assert_eq!(missing.len(), 1);
        assert!(missing[0]["reason"].as_str().unwrap().contains(reason), "{missing:?}");
        // The unscored asset fails every metric, in the counts beside the means.
        assert_eq!((&method["failures"]["j2j"], &method["failures"]["skin_l1"]), (&json!(1), &json!(1)));
        // The one scored asset is the reference (or its re-export): a perfect score, beside coverage 0.5.
        assert!(method["mean"]["j2j"].as_f64().unwrap() < 1e-4, "{method}");
        assert!(String::from_utf8_lossy(&out.stdout).contains("0.5000"));
        std::fs::remove_file(&json).unwrap();
    }
    let out = eval(&unpaired, &["--allow-missing"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("pairs") && stderr.contains(".gltf"), "{stderr}");
}

/// `rigel synth` writes one valid rigged GLB per family sample plus a manifest, byte-identical for the same
/// seed whatever the thread count; an unknown family is an error that writes nothing.
#[test]
fn synth_cli_is_deterministic_and_writes_valid_rigs() {
    let dir = tempfile::tempdir().unwrap();
    let run = |out: &Path, threads: &str| {
        let status = rigel()
            .args(["--threads", threads, "synth", "--family", "quadruped", "--count", "2", "--seed", "5"])
            .args(["--resolution", "24", "-o"])
            .arg(out)
            .status()
            .unwrap();
        assert!(status.success());
    };
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    run(&a, "1");
    run(&b, "2");
    let manifest = std::fs::read_to_string(a.join("manifest.jsonl")).unwrap();
    assert_eq!(manifest, std::fs::read_to_string(b.join("manifest.jsonl")).unwrap());
    assert_eq!(manifest.lines().count(), 2);
    for line in manifest.lines() {
        let row: serde_json::Value = serde_json::from_str(line).unwrap();
        let name = row["path"].as_str().unwrap();
        assert_eq!(std::fs::read(a.join(name)).unwrap(), std::fs::read(b.join(name)).unwrap(), "{name}");
        let asset = load(a.join(name)).unwrap();
        let skeleton = asset.skeleton.as_ref().unwrap();
        assert_eq!(skeleton.joints.len() as u64, row["joints"].as_u64().unwrap());
        assert!(skeleton.joints.iter().any(|j| j.name == "FrontLeftLeg1"));
        for influences in &asset.skin.as_ref().unwrap().influences {
            assert!((influences.iter().map(|i| i.weight).sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }
    let bad = dir.path().join("bad");
    let output = rigel().args(["synth", "--family", "dragon", "-o"]).arg(&bad).output().unwrap();
    assert!(!output.status.success() && !bad.exists());
}

/// `rigel rig MESH --skeleton RIG` (learned skin-only mode, the built-in model): the mesh comes out as it
/// went in, every vertex weighted by at most four joints summing to 1, validator-clean, with a report.
#[test]
fn rig_weights_a_bare_mesh_for_a_skeleton_with_the_built_in_model() {
    use rigel::asset::{self, ExportOptions, RiggedAsset};
    let dir = tempfile::tempdir().unwrap();
    let creature = rigel::synth::generate(
        rigel::synth::Family::Quadruped,
        2,
        &rigel::synth::SynthOptions { resolution: 32 },
    )
    .unwrap()
    .asset;
    let (mesh, rig, out) =
        (dir.path().join("mesh.obj"), dir.path().join("rig.glb"), dir.path().join("out.glb"));
    asset::save(&mesh, &RiggedAsset::from_mesh(creature.mesh.clone()), &ExportOptions::default()).unwrap();
    asset::save(&rig, &creature, &ExportOptions::default()).unwrap();
    let (json, preview) = (dir.path().join("report.json"), dir.path().join("preview.png"));
    let run = crate::cli::rigel()
        .arg("rig")
        .arg(&mesh)
        .arg("--skeleton")
        .arg(&rig)
        .arg("-o")
        .arg(&out)
        .arg("--json")
        .arg(&json)
        .arg("--preview")
        .arg(&preview)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let input = asset::load(&mesh).unwrap();
    let rigged = asset::load(&out).unwrap();
    assert_eq!(rigged.mesh.positions.len(), input.mesh.positions.len());
    for (a, b) in rigged.mesh.positions.iter().zip(&input.mesh.positions) {
        assert!((*a - *b).abs().max_element() < 1e-5);
    }
    let skin = rigged.skin.as_ref().expect("a skin");
    for row in &skin.influences {
        assert!(!row.is_empty() && row.len() <= 4);
        assert!(row.iter().all(|i| i.weight.is_finite() && i.weight >= 0.0));
        assert!((row.iter().map(|i| i.weight).sum::<f32>() - 1.0).abs() < 1e-5);
    }
    assert_eq!(
        rigged.skeleton.as_ref().unwrap().joints.len(),
        creature.skeleton.as_ref().unwrap().joints.len()
    );
    crate::assets::assert_valid(std::slice::from_ref(&out));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert!(report["phases_ms"]["rig"].as_f64().unwrap() > 0.0);
    assert!(std::fs::metadata(&preview).unwrap().len() > 1000);

    // Mesh-only mode does not exist yet: a clear error, no output.
    let none = dir.path().join("none.glb");
    let run = crate::cli::rigel().arg("rig").arg(&mesh).arg("-o").arg(&none).output().unwrap();
    assert!(!run.status.success() && String::from_utf8_lossy(&run.stderr).contains("--skeleton"));
    assert!(!none.exists());
    // A model file that is not one names itself.
    let run = crate::cli::rigel()
        .arg("rig")
        .arg(&mesh)
        .arg("--skeleton")
        .arg(&rig)
        .arg("-o")
        .arg(&none)
        .arg("--model")
        .arg(&rig)
        .output()
        .unwrap();
    assert!(!run.status.success() && String::from_utf8_lossy(&run.stderr).contains("rig.glb"));
    assert!(!none.exists());
}

/// `rigel rig DIR --skeleton SKELDIR -o OUTDIR [--shard k/n]`: each mesh as the single-file command would
/// rig it (the same bytes), finished outputs skipped, failures listed with a non-zero exit, shards that add
/// up to the whole folder.
#[test]
fn rig_folder_mode_matches_single_files_skips_finished_and_reports_failures() {
    use rigel::asset::{self, ExportOptions, RiggedAsset};
    let dir = tempfile::tempdir().unwrap();
    let (input, skeletons) = (dir.path().join("in"), dir.path().join("skeletons"));
    std::fs::create_dir_all(&input).unwrap();
    std::fs::create_dir_all(&skeletons).unwrap();
    for (name, seed) in [("a", 2), ("b", 3)] {
        let creature = rigel::synth::generate(
            rigel::synth::Family::Quadruped,
            seed,
            &rigel::synth::SynthOptions { resolution: 24 },
        )
        .unwrap()
        .asset;
        let bare = RiggedAsset::from_mesh(creature.mesh.clone());
        asset::save(input.join(format!("{name}.obj")), &bare, &ExportOptions::default()).unwrap();
        asset::save(skeletons.join(format!("{name}.glb")), &creature, &ExportOptions::default()).unwrap();
    }
    std::fs::write(input.join("c.obj"), b"v 0 0 0\n").unwrap();
    let rig = |args: &[&std::ffi::OsStr]| crate::cli::rigel().arg("rig").args(args).output().unwrap();
    let out = dir.path().join("out");
    let run = rig(&[
        input.as_os_str(),
        "--skeleton".as_ref(),
        skeletons.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    assert!(!run.status.success(), "one mesh has no skeleton: the run fails");
    assert!(String::from_utf8_lossy(&run.stdout).starts_with("2 rigged, 0 already there, 1 failed"));
    let failures: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("failures.json")).unwrap()).unwrap();
    assert_eq!(failures.as_array().unwrap().len(), 1);
    assert!(failures[0]["error"].as_str().unwrap().contains("no skeleton for c"));
    // The same bytes as one file at a time.
    let single = dir.path().join("single.glb");
    let run = rig(&[
        input.join("a.obj").as_os_str(),
        "--skeleton".as_ref(),
        skeletons.join("a.glb").as_os_str(),
        "-o".as_ref(),
        single.as_os_str(),
    ]);
    assert!(run.status.success());
    assert_eq!(std::fs::read(&single).unwrap(), std::fs::read(out.join("a.glb")).unwrap());
    // Finished outputs are skipped.
    let again = rig(&[
        input.as_os_str(),
        "--skeleton".as_ref(),
        skeletons.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    assert!(String::from_utf8_lossy(&again.stdout).starts_with("0 rigged, 2 already there, 1 failed"));
    // Two shards together rig what one run does.
    let sharded = dir.path().join("sharded");
    for shard in ["0/2", "1/2"] {
        rig(&[
            input.as_os_str(),
            "--skeleton".as_ref(),
            skeletons.as_os_str(),
            "-o".as_ref(),
            sharded.as_os_str(),
            "--shard".as_ref(),
            shard.as_ref(),
        ]);
    }
    for name in ["a.glb", "b.glb"] {
        assert_eq!(
            std::fs::read(sharded.join(name)).unwrap(),
            std::fs::read(out.join(name)).unwrap(),
            "{name}"
        );
    }
    assert!(sharded.join("failures.0-of-2.json").exists() && sharded.join("failures.1-of-2.json").exists());
}
