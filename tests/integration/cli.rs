//! The `rigel` binary end to end.

use std::process::Command;

pub fn rigel() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rigel"))
}

#[test]
fn info_reports_an_isa_as_json() {
    let out = rigel().args(["info", "--json"]).output().unwrap();
    assert!(out.status.success());
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(["scalar", "avx2", "avx512"].contains(&report["isa"].as_str().unwrap()));
}

#[test]
fn unknown_subcommand_fails() {
    let out = rigel().arg("no-such-command").output().unwrap();
    assert!(!out.status.success());
}

/// A stdout whose reader is gone before anything is written.
fn closed_stdout() -> std::io::PipeWriter {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    writer
}

/// A closed stdout (`rigel info | head -0`) is a normal end, not a panic (exit 101).
#[test]
fn closed_stdout_ends_info_inspect_bench_and_eval_normally() {
    let asset = crate::rigged_data_dir().join("0ad/skeletal__Croc.glb");
    let mut inspect = rigel();
    inspect.arg("inspect").arg(&asset);
    let mut info = rigel();
    info.arg("info");
    let mut bench = rigel();
    bench.args(["bench", "gemm", "--size", "8", "--repeats", "1"]);
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(&asset, dir.path().join("croc.glb")).unwrap();
    let mut eval = rigel();
    eval.args(["eval", "--pred"]).arg(dir.path()).arg("--gt").arg(dir.path());
    for command in [&mut info, &mut inspect, &mut bench, &mut eval] {
        let out = command.stdout(closed_stdout()).stderr(std::process::Stdio::piped()).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            out.status.success() && !stderr.contains("panicked"),
            "{command:?}: {:?} {stderr}",
            out.status
        );
    }
}

/// A full stderr (`2>/dev/full`) loses the messages, not the work: convert still writes its output.
#[test]
fn full_stderr_does_not_stop_convert() {
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("croc.glb");
    let full = std::fs::OpenOptions::new().write(true).open("/dev/full").unwrap();
    let status = rigel()
        .arg("convert")
        .arg(crate::rigged_data_dir().join("0ad/skeletal__Croc.glb"))
        .arg("-o")
        .arg(&output)
        .stderr(full)
        .status()
        .unwrap();
    assert!(status.success() && output.is_file(), "{status:?}");
}
