//! Skinning under real motion (`rigel::rig::motion`, `rigel eval --motion`) on the shared 0 A.D. clips
//! (skipped with a notice when `../shared/data/motion` is absent): the reference's own weights score 0
//! exactly, one vertex moved to another joint scores the distance its two joints' transforms put between
//! it, and the CLI pairs, reports and refuses as `rigel eval` does.

use crate::animation::motion_dir;
use crate::cli::rigel;
use rigel::asset::{load, Influence};
use rigel::geometry::pose::clip_transforms;
use rigel::rig::motion::motion_errors;
use serde_json::json;
use std::path::Path;

const HAWK: &str = "0ad/skeletal__hawk__fly-glide.glb";
const CROW: &str = "0ad/skeletal__crow__fly-glide.glb";

/// The hawk with one vertex's weights moved wholly onto another joint: per clip, the mean error is the
/// sum over frames of the distance between that vertex under its two joints' transforms (x100 in the
/// normalised frame) over frames x vertices, positive exactly on clips where the joints move apart.
#[test]
fn one_vertex_moved_to_another_joint_scores_its_displacement() {
    let Some(dir) = motion_dir() else { return };
    let reference = load(dir.join(HAWK)).unwrap();
    assert_eq!(motion_errors(&reference, &reference).unwrap().all.max, 0.0);
    let skin = reference.skin.as_ref().unwrap();
    let v = skin.influences.iter().position(|i| i.len() == 1).expect("a vertex with one joint");
    let from = skin.influences[v][0].joint;
    let to = (from + 1) % reference.skeleton.as_ref().unwrap().joints.len() as u32;
    let mut pred = reference.clone();
    pred.skin.as_mut().unwrap().influences[v] = vec![Influence { joint: to, weight: 1.0 }];
    let errors = motion_errors(&pred, &reference).unwrap();

    let mut normalised = reference.clone();
    normalised.normalize();
    let (skeleton, p) = (normalised.skeleton.as_ref().unwrap(), normalised.mesh.positions[v]);
    let vertices = normalised.mesh.positions.len();
    let mut moved_clips = 0;
    for (clip, stats) in normalised.animations.iter().zip(&errors.clips) {
        let times = clip.key_times();
        let by_hand: f64 = times
            .iter()
            .map(|&t| {
                let s = clip_transforms(skeleton, clip, t).unwrap();
                let apart = s[to as usize].transform_point3(p) - s[from as usize].transform_point3(p);
                100.0 * apart.length() as f64
            })
            .sum();
        assert_eq!(stats.stats.frames, times.len());
        let expected = by_hand / (times.len() * vertices) as f64;
        assert!((stats.stats.mean - expected).abs() <= 1e-4 * expected + 1e-9, "{}: {stats:?}", clip.name);
        assert_eq!(stats.stats.max > 0.0, by_hand > 0.0, "{}", clip.name);
        moved_clips += usize::from(by_hand > 0.0);
    }
    assert!(moved_clips > 0, "the hawk's joints {from} and {to} move apart in some clip");
    assert!(errors.all.max > 0.0 && errors.all.p95 == 0.0, "one vertex of many: {:?}", errors.all);
}

fn copy_motion(dir: &Path, to: &Path) {
    std::fs::create_dir_all(to.join("0ad")).unwrap();
    for name in [HAWK, CROW] {
        std::fs::copy(dir.join(name), to.join(name)).unwrap();
    }
}

/// `rigel eval --motion` scores the rigged assets themselves (named `skeletal__hawk.glb` and
/// `0ad__skeletal__crow.glb`, both pairings) at 0 exactly with every key frame; a prediction directory
/// lacking one fails the run unless `--allow-missing`, which reports coverage 0.5; nothing pairing is an
/// error that says how files pair.
#[test]
fn eval_motion_cli_scores_pairs_and_reports_missing_predictions() {
    let Some(dir) = motion_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let (motion, exact, partial, other) = (
        tmp.path().join("motion"),
        tmp.path().join("exact"),
        tmp.path().join("partial"),
        tmp.path().join("x"),
    );
    copy_motion(&dir, &motion);
    for d in [&exact, &partial, &other] {
        std::fs::create_dir_all(d).unwrap();
    }
    let rigged = crate::rigged_data_dir().join("0ad");
    std::fs::copy(rigged.join("skeletal__hawk.glb"), exact.join("skeletal__hawk.glb")).unwrap();
    std::fs::copy(rigged.join("skeletal__crow.glb"), exact.join("0ad__skeletal__crow.glb")).unwrap();
    std::fs::copy(rigged.join("skeletal__crow.glb"), partial.join("skeletal__crow.glb")).unwrap();
    std::fs::copy(rigged.join("skeletal__crow.glb"), other.join("crow.glb")).unwrap();
    let (json, md) = (tmp.path().join("report.json"), tmp.path().join("report.md"));
    let eval = |preds: &[&Path], extra: &[&str]| {
        let mut command = rigel();
        command.arg("eval").arg("--motion").arg(&motion).arg("--json").arg(&json).arg("--markdown").arg(&md);
        for p in preds {
            command.arg("--pred").arg(p);
        }
        command.args(extra).output().unwrap()
    };

    let out = eval(&[&exact, &exact], &[]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let method = &report["methods"][0];
    assert_eq!((&method["coverage"], &method["scored"]), (&json!(1.0), &json!(2)));
    assert_eq!(method["mean"], json!({ "mean": 0.0, "p95": 0.0, "max": 0.0 }));
    // Every key of every clip: the crow's 99 + 49 and the hawk's 29 + 34 source frames, each clip with its
    // closing key.
    assert_eq!(method["frames"], 99 + 49 + 29 + 34 + 4);
    let crow = &method["per_asset"][0];
    assert_eq!(
        (&crow["asset"], &crow["clips"][0]["clip"]),
        (&json!("0ad/skeletal__crow"), &json!("crow_flight"))
    );
    assert!(crow["pred_file"].as_str().unwrap().ends_with("0ad__skeletal__crow.glb"));
    let table = std::fs::read_to_string(&md).unwrap();
    assert!(
        table.contains("| 0ad/skeletal__hawk | hawk_glide |") && table.contains("every key time"),
        "{table}"
    );
    std::fs::remove_file(&json).unwrap();

    let out = eval(&[&partial], &[]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && !json.exists(), "{stderr}");
    assert!(stderr.contains("--allow-missing") && stderr.contains("no prediction"), "{stderr}");
    let out = eval(&[&partial], &["--allow-missing"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let method = &report["methods"][0];
    assert_eq!(
        (&method["coverage"], &method["missing"][0]["asset"]),
        (&json!(0.5), &json!("0ad/skeletal__hawk"))
    );
    assert_eq!(method["failures"]["mean"], 1);

    let out = eval(&[&other], &["--allow-missing"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("pairs") && stderr.contains("__"), "{stderr}");
    let neither = rigel().args(["eval", "--pred"]).arg(&exact).output().unwrap();
    assert!(!neither.status.success());
}
