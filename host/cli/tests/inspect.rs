//! `groundenc inspect --json` on every shared GPR file agrees with the peer readers.

use serde_json::Value;
use std::ffi::OsStr;
use std::path::Path;

mod common;

/// Runs `groundenc` with `args`, asserts it succeeded, and returns what it printed.
fn groundenc<I: AsRef<OsStr>>(args: impl IntoIterator<Item = I>) -> Vec<u8> {
    common::stdout(common::run(args))
}

#[test]
fn inspect_agrees_with_peer_reference_on_every_shared_file() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/gpr-files");
    let reference: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("peer-reference.json")).unwrap())
            .unwrap();
    for (name, peer) in reference.as_object().unwrap() {
        let stdout = groundenc([
            OsStr::new("inspect"),
            OsStr::new("--json"),
            dir.join(name).as_os_str(),
        ]);
        let got: Value = serde_json::from_slice(&stdout).unwrap();
        assert_eq!(got["format"], peer["format"], "{name}");
        assert_eq!(got["traces"], peer["traces"], "{name}");
        assert_eq!(
            got["samples_per_trace"], peer["samples_per_trace"],
            "{name}"
        );
        let sum = if peer["format"] == "dt1" {
            &peer["raw_sum"]
        } else {
            &peer["readgssi_raw_sum"]
        };
        assert_eq!(got["raw_sum"], *sum, "{name}");
        if peer["format"] == "dt1" {
            let hd = &peer["hd"];
            let close =
                |a: &Value, b: &Value| (a.as_f64().unwrap() - b.as_f64().unwrap()).abs() < 1e-6;
            assert!(
                close(&got["time_window_ns"], &hd["Total_time_window"]),
                "{name}"
            );
            assert!(close(&got["trace_spacing_m"], &hd["Step_size"]), "{name}");
            assert!(close(&got["frequency_mhz"], &hd["Freq"]), "{name}");
            assert!(close(&got["first_position_m"], &hd["Start_pos"]), "{name}");
            assert!(close(&got["last_position_m"], &hd["Final_pos"]), "{name}");
        } else {
            assert_eq!(got["time_window_ns"], peer["range_ns"], "{name}");
            assert_eq!(got["channels"], peer["channels"], "{name}");
        }
    }
}

#[test]
fn a_bad_file_is_a_clear_error_not_a_panic() {
    let dir = std::env::temp_dir().join(format!("groundenc-inspect-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("short.DZT");
    std::fs::write(&path, [0u8; 100]).unwrap();
    let out = common::run([OsStr::new("inspect"), path.as_os_str()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("short.DZT: at byte 100"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bscan_draws_a_png_of_a_real_line_and_refuses_a_bad_config() {
    let dir = std::env::temp_dir().join(format!("groundenc-bscan-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let line = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/gpr-files/RGPR/cornino/yyline3.DT1");
    let png = dir.join("yyline3.png");
    groundenc([
        OsStr::new("bscan"),
        line.as_os_str(),
        OsStr::new("-o"),
        png.as_os_str(),
    ]);
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    // IHDR: width and height, big-endian, at bytes 16..24.
    assert_eq!(u32::from_be_bytes(bytes[16..20].try_into().unwrap()), 1600);
    assert_eq!(u32::from_be_bytes(bytes[20..24].try_into().unwrap()), 800);
    let config = dir.join("bad.toml");
    std::fs::write(
        &config,
        "[sec_gain]\na_per_ns = -1.0\nb = 1.0\nflatten_ns = 10.0\n",
    )
    .unwrap();
    let never = dir.join("never.png");
    let out = common::run([
        OsStr::new("bscan"),
        line.as_os_str(),
        OsStr::new("-o"),
        never.as_os_str(),
        OsStr::new("--config"),
        config.as_os_str(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr)
        .contains("sec_gain.a_per_ns = -1: must be non-negative"));
}

#[test]
fn a_recorded_loopback_inspects_as_a_frame_log() {
    let path = std::env::temp_dir().join(format!("groundenc-rec-{}.frames", std::process::id()));
    let loopback = [
        "loopback",
        "--seconds",
        "1",
        "--corrupt-every",
        "10",
        "--json",
        "--record",
    ];
    groundenc(loopback.iter().map(OsStr::new).chain([path.as_os_str()]));
    let stdout = groundenc([
        OsStr::new("inspect"),
        OsStr::new("--json"),
        path.as_os_str(),
    ]);
    let got: Value = serde_json::from_slice(&stdout).unwrap();
    assert_eq!(got["format"], "frames");
    assert_eq!(
        got["damaged_frames"], 9,
        "frames 10, 20, … 90 of 100 were damaged"
    );
    assert_eq!(
        got["streams"]["imu"]["received"].as_u64().unwrap()
            + got["streams"]["imu"]["lost"].as_u64().unwrap(),
        400
    );
}

#[test]
fn submaps_cuts_a_real_line_checks_and_draws_each() {
    let dir = std::env::temp_dir().join(format!("groundenc-submaps-{}", std::process::id()));
    let line = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/gpr-files/RGPR/cornino/yyline3.DT1");
    let options = ["--length-m", "10", "--resolution-m", "0.05"].map(OsStr::new);
    let stdout = groundenc(
        [
            OsStr::new("submaps"),
            line.as_os_str(),
            OsStr::new("-o"),
            dir.as_os_str(),
        ]
        .into_iter()
        .chain(options),
    );
    let report = String::from_utf8_lossy(&stdout);
    // 97.5 m of line: nine whole 10 m submaps and a 7.5 m tail that is too short.
    assert_eq!(
        report.lines().filter(|l| l.contains("saliency")).count(),
        9,
        "{report}"
    );
    assert!(report
        .lines()
        .last()
        .unwrap()
        .contains("rejected: only 7.500 m of travel"));
    assert!(dir.join("submap-008.png").exists() && !dir.join("submap-009.png").exists());
}
