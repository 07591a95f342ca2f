//! Every shared real GPR file read as GPRPy and readgssi read it
//! (`../shared/data/gpr-files/peer-reference.json`).

use groundenc_gpr::{read, Format};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/gpr-files")
}

fn reference() -> serde_json::Map<String, Value> {
    let text = std::fs::read_to_string(shared().join("peer-reference.json")).unwrap();
    serde_json::from_str::<Value>(&text)
        .unwrap()
        .as_object()
        .unwrap()
        .clone()
}

#[test]
fn every_shared_file_agrees_with_the_peer_readers() {
    let files = reference();
    assert_eq!(files.len(), 7);
    for (name, peer) in &files {
        let line = read(&shared().join(name)).unwrap_or_else(|e| panic!("{e}"));
        let n = |k: &str| peer[k].as_f64().unwrap();
        assert_eq!(
            line.samples_per_trace as f64,
            n("samples_per_trace"),
            "{name}"
        );
        assert_eq!(line.traces() as f64, n("traces"), "{name}");
        match peer["format"].as_str().unwrap() {
            "dt1" => {
                assert_eq!(line.format, Format::Dt1);
                assert_eq!(line.raw_sum as f64, n("raw_sum"), "{name}");
                let hd = &peer["hd"];
                let h = |k: &str| hd[k].as_f64().unwrap();
                assert!(
                    (line.time_window_ns - h("Total_time_window")).abs() < 1e-9,
                    "{name}"
                );
                assert!(
                    (line.trace_spacing_m.unwrap() - h("Step_size")).abs() < 1e-9,
                    "{name}"
                );
                assert_eq!(line.frequency_mhz, Some(h("Freq")), "{name}");
                let (first, last) = (line.positions_m[0], *line.positions_m.last().unwrap());
                assert!(
                    (first - h("Start_pos")).abs() < 1e-3,
                    "{name}: first {first}"
                );
                assert!((last - h("Final_pos")).abs() < 1e-3, "{name}: last {last}");
            }
            _ => {
                assert_eq!(line.format, Format::Dzt);
                assert_eq!(line.raw_sum as f64, n("readgssi_raw_sum"), "{name}");
                assert_eq!(line.channels as f64, n("channels"), "{name}");
                assert!((line.time_window_ns - n("range_ns")).abs() < 1e-9, "{name}");
                assert_eq!(line.frequency_mhz, Some(400.0), "{name}");
                assert_eq!(
                    line.header_samples, 2,
                    "{name}: a SIR-3000's header samples"
                );
                // GPRPy's sum: every stored sample less 2^(bits-1), header samples included.
                let stored = (line.traces() * line.samples_per_trace * line.channels) as i64;
                let ours = line.raw_sum - stored * 32768;
                let header_zeroed =
                    (0..line.traces()).all(|t| line.trace(0, t).unwrap()[..2] == [0, 0]);
                assert!(
                    header_zeroed,
                    "{name}: header samples kept out of the radar data"
                );
                assert_eq!(ours as f64, n("gprpy_offset_sum"), "{name}");
            }
        }
    }
}
