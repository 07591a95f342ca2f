//! `groundenc inspect --json` on every shared GPR file agrees with the peer readers.

use serde_json::Value;
use std::path::Path;
use std::process::Command;

#[test]
fn inspect_agrees_with_peer_reference_on_every_shared_file() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/gpr-files");
    let reference: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("peer-reference.json")).unwrap())
            .unwrap();
    for (name, peer) in reference.as_object().unwrap() {
        let out = Command::new(env!("CARGO_BIN_EXE_groundenc"))
            .args(["inspect", "--json"])
            .arg(dir.join(name))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let got: Value = serde_json::from_slice(&out.stdout).unwrap();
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
    let out = Command::new(env!("CARGO_BIN_EXE_groundenc"))
        .arg("inspect")
        .arg(&path)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("short.DZT: at byte 100"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}
