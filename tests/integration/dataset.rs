//! `rigel dataset build` end to end: records and manifest, incremental rebuilds, shards, failures.

use crate::cli::rigel;
use rigel::dataset::Record;
use std::path::Path;

/// A small, fast build: 32^3, few views and samples.
fn build(out: &Path, extra: &[&str]) -> std::process::Output {
    let mut cmd = rigel();
    cmd.args(["dataset", "build", "--synth", "quadruped:2", "--synth", "bird:1", "--poses", "1"])
        .args(["--resolution", "32", "--samples", "128", "--views", "4", "--image-size", "48", "--out"])
        .arg(out)
        .args(extra);
    cmd.output().unwrap()
}

fn manifest(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

#[test]
fn dataset_build_writes_records_and_a_manifest_then_keeps_them_when_up_to_date() {
    let dir = tempfile::tempdir().unwrap();
    let out = build(dir.path(), &[]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        String::from_utf8_lossy(&out.stdout).starts_with("6 records written, 0 up to date, 0 sources failed")
    );
    let rows = manifest(&dir.path().join("manifest.jsonl"));
    assert_eq!(rows.len(), 6);
    for row in &rows {
        let record = Record::load(&dir.path().join(row["record"].as_str().unwrap())).unwrap();
        assert_eq!(row["source"].as_str().unwrap(), record.source_id);
        assert_eq!(row["joints"].as_u64().unwrap() as usize, record.joints());
        assert!(["train", "val", "test"].contains(&row["split"].as_str().unwrap()));
    }
    let again = build(dir.path(), &[]);
    assert!(String::from_utf8_lossy(&again.stdout).starts_with("0 records written, 6 up to date"));
    assert_eq!(manifest(&dir.path().join("manifest.jsonl")), rows);
    // Another config rebuilds every record.
    let other = build(dir.path(), &["--seed", "1"]);
    assert!(String::from_utf8_lossy(&other.stdout).starts_with("6 records written"));
}

#[test]
fn shards_together_give_the_records_of_one_build() {
    let (whole, split) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    assert!(build(whole.path(), &[]).status.success());
    for shard in ["0/2", "1/2"] {
        assert!(build(split.path(), &["--shard", shard]).status.success());
    }
    let mut rows = manifest(&split.path().join("manifest.0-of-2.jsonl"));
    rows.extend(manifest(&split.path().join("manifest.1-of-2.jsonl")));
    let hashes = |rows: &[serde_json::Value]| {
        let mut h: Vec<(String, String)> =
            rows.iter().map(|r| (r["record"].to_string(), r["record_hash"].to_string())).collect();
        h.sort();
        h
    };
    assert_eq!(hashes(&rows), hashes(&manifest(&whole.path().join("manifest.jsonl"))));
}

#[test]
fn a_bad_source_is_listed_with_its_reason_and_nothing_buildable_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("input");
    std::fs::create_dir(&input).unwrap();
    std::fs::write(input.join("broken.glb"), b"not a glb").unwrap();
    let out = build(&dir.path().join("out"), &["--input", input.to_str().unwrap()]);
    assert!(out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("failed: broken:") && stderr.contains("broken.glb"), "{stderr}");
    let failures = manifest(&dir.path().join("out/failures.jsonl"));
    assert_eq!(failures.len(), 1);
    assert_eq!(failures[0]["source"], "broken");
    let only_bad = rigel()
        .args(["dataset", "build", "--resolution", "32", "--input"])
        .arg(&input)
        .arg("--out")
        .arg(dir.path().join("none"))
        .output()
        .unwrap();
    assert!(!only_bad.status.success());
    let bad_resolution = rigel()
        .args(["dataset", "build", "--resolution", "48", "--synth", "bird:1", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!bad_resolution.status.success());
    assert!(String::from_utf8_lossy(&bad_resolution.stderr).contains("32 or 64"));
}
