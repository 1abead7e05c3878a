//! `rigel bench`: the JSON report of a tiny run has every documented key; bad input fails cleanly.

use crate::cli::rigel;

/// Runs `rigel --threads 1 bench <kernel> --size <sizes> --repeats <repeats> --json`, which must succeed,
/// and returns its report: one JSON object per line.
pub fn bench_json(kernel: &str, sizes: &str, repeats: u32) -> Vec<serde_json::Value> {
    let repeats = repeats.to_string();
    let out = rigel()
        .args(["--threads", "1", "bench", kernel, "--size", sizes, "--repeats", &repeats, "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

#[test]
fn bench_gemm_prints_one_json_object_per_shape() {
    let lines = bench_json("gemm", "64,8x16x24", 3);
    assert_eq!(lines.len(), 2);
    for (line, shape) in lines.iter().zip(["64x64x64", "8x16x24"]) {
        assert_eq!(line["name"], "gemm");
        assert_eq!(line["shape"], shape);
        assert_eq!(line["threads"], 1);
        assert!(line["median_ms"].as_f64().unwrap() > 0.0);
        assert!(line["gflops"].as_f64().unwrap() > 0.0);
        // CPU-time figures are present together or absent together (too short a run to account).
        assert_eq!(line["cpu_ms"].is_null(), line["gflops_per_cpu_s"].is_null());
    }
}

#[test]
fn bench_rejects_unknown_kernels_and_bad_sizes() {
    for args in [
        &["bench", "no-such-kernel"][..],
        &["bench", "gemm", "--size", "12x"],
        &["bench", "gemm", "--size", "0"],
    ] {
        let out = rigel().args(args).output().unwrap();
        assert!(!out.status.success(), "{args:?}");
        assert!(String::from_utf8_lossy(&out.stderr).starts_with("error: "), "{args:?}");
    }
}

#[test]
fn bench_elementwise_times_each_op_and_its_backward() {
    let ops = ["add_bias", "gelu", "softmax", "layer_norm", "transpose", "sum_last", "bias_gelu"];
    let sizes: Vec<String> = ops.iter().map(|op| format!("{op}:33x70")).collect();
    let lines = bench_json("elementwise", &sizes.join(","), 1);
    assert_eq!(lines.len(), ops.len());
    for (line, size) in lines.iter().zip(&sizes) {
        assert_eq!(line["name"], "elementwise");
        assert_eq!(line["shape"], size.as_str());
        assert!(line["median_ms"].as_f64().unwrap() > 0.0 && line["gflops"].as_f64().unwrap() > 0.0);
        assert!(
            line["backward_ms"].as_f64().unwrap() > 0.0 && line["backward_gflops"].as_f64().unwrap() > 0.0
        );
    }
    let out = rigel().args(["bench", "elementwise", "--size", "no_such_op"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not one of add_bias"));
}
