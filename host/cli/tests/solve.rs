//! `groundenc solve`: batch and incremental on a shared pose graph, and a bad file named.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Output;

mod common;

fn solve(args: &[&str]) -> Output {
    common::run(["solve"].iter().chain(args))
}

fn intel() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/posegraphs/intel.g2o")
}

fn json(out: Output) -> Value {
    serde_json::from_slice(&common::stdout(out)).unwrap()
}

/// GTSAM 4.3.0's batch optimum on intel.g2o (`cargo xtask bench smoother`).
const INTEL_OPTIMUM: f64 = 22.502117;

#[test]
fn batch_and_incremental_reach_gtsams_optimum_and_report_update_times() {
    let file = intel();
    let batch = json(solve(&[file.to_str().unwrap(), "--json"]));
    assert_eq!(batch["poses"], 1728);
    assert!((batch["final_error"].as_f64().unwrap() - INTEL_OPTIMUM).abs() < 1e-5);
    assert!(batch["iterations"].as_u64().unwrap() >= 2);

    let inc = json(solve(&[file.to_str().unwrap(), "--json", "--incremental"]));
    let num = |k: &str| {
        inc[k]
            .as_f64()
            .unwrap_or_else(|| panic!("{k} missing: {inc}"))
    };
    assert!((num("final_error") - INTEL_OPTIMUM).abs() / INTEL_OPTIMUM < 1e-4);
    // Straight after the last update: GTSAM's iSAM2 ends at 22.5198 on this file.
    assert!((num("last_update_error") - INTEL_OPTIMUM).abs() / INTEL_OPTIMUM < 1e-2);
    let (median, p99, max) = (
        num("update_ms_median"),
        num("update_ms_p99"),
        num("update_ms_max"),
    );
    assert!(0.0 < median && median <= p99 && p99 <= max, "{inc}");
    assert!(num("solve_cpu_s") > 0.0);
}

#[test]
fn a_bad_line_is_named_and_nothing_is_printed_on_stdout() {
    let dir = std::env::temp_dir().join(format!("groundenc-solve-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.g2o");
    std::fs::write(
        &bad,
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 nan 1 0 0 1 0 1\n",
    )
    .unwrap();
    for extra in [&[][..], &["--incremental"][..]] {
        let mut args = vec![bad.to_str().unwrap(), "--json"];
        args.extend_from_slice(extra);
        let out = solve(&args);
        assert!(!out.status.success());
        assert!(out.stdout.is_empty());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("bad.g2o:3"), "{stderr}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
