//! `groundenc simulate`: a sequence written by the simulator reads back as a GPR line, and
//! bad arguments are refused by name.

mod common;
use common::run as groundenc;

#[test]
fn a_simulated_sequence_inspects_as_a_cmu_gpr_line() {
    let dir = std::env::temp_dir().join(format!("groundenc-sim-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_str().unwrap();
    common::stdout(groundenc([
        "simulate",
        "sequence",
        "--env",
        "basement",
        "--path",
        "forward-back",
        "--seed",
        "4",
        "--trigger-spacing-m",
        "0.05",
        d,
    ]));
    let out = common::stdout(groundenc(["inspect", d, "--json"]));
    let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(v["format"], "cmu-gpr");
    assert_eq!(v["samples_per_trace"], 201);
    assert_eq!(v["sample_interval_ns"], 0.2);
    // Distance-triggered every 5 cm over 12 m out and back: about 480 traces.
    let traces = v["traces"].as_u64().unwrap();
    assert!((440..=520).contains(&traces), "{traces} traces");
    // Out 12 m and back to the start, by the wheel.
    assert!(v["last_position_m"].as_f64().unwrap().abs() < 0.1);
    let png = dir.join("b.png");
    common::stdout(groundenc(["bscan", d, "-o", png.to_str().unwrap()]));
    assert!(std::fs::metadata(&png).unwrap().len() > 10_000);
}

#[test]
fn an_unknown_environment_is_refused_by_name() {
    let out = groundenc([
        "simulate", "sequence", "--env", "moon", "--path", "loop", "/tmp/x",
    ]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        e.contains("moon") && e.contains("basement, factory or garage"),
        "{e}"
    );
}

#[test]
fn a_corrupt_sequence_names_the_file_and_line() {
    let dir = std::env::temp_dir().join(format!("groundenc-sim-bad-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_str().unwrap();
    common::stdout(groundenc([
        "simulate", "sequence", "--env", "garage", "--path", "loop", d,
    ]));
    let gpr = dir.join("gpr_meas.csv");
    let mut text = std::fs::read_to_string(&gpr).unwrap();
    text = text.replacen("\n0.05,", "\n0.05,NaN,", 1);
    std::fs::write(&gpr, text).unwrap();
    let out = groundenc(["inspect", d, "--json"]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("gpr_meas.csv:3"), "{e}");
}
