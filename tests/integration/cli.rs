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
