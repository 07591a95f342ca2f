//! A run written as MCAP, read back by Foxglove's own reader (the `mcap` Python package that
//! `cargo xtask setup` unpacks into `target/python`), not by the crate that wrote it.

use groundenc_localizer::evaluate::{localize, NamedSequence};
use groundenc_localizer::foxglove::{write_run, BSCAN_EVERY_TRACES, BSCAN_TRACES};
use groundenc_localizer::measurement::from_sequence;
use groundenc_localizer::{ClosureStatus, LocalizerConfig, Method};
use groundenc_sim::scene::Environment;
use groundenc_sim::sequence::SequenceConfig;
use groundenc_sim::trajectory::PathKind;
use serde_json::Value;

/// Reads the file with Foxglove's reader: per topic its schema, message count and the JSON
/// of its first and last messages.
const READ: &str = r#"
import json, sys
from mcap.reader import make_reader
topics = {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    for schema, channel, message in reader.iter_messages(log_time_order=True):
        t = topics.setdefault(channel.topic, {
            "schema": schema.name, "schema_encoding": schema.encoding,
            "message_encoding": channel.message_encoding, "count": 0,
            "first": json.loads(message.data), "log_times_ns": []})
        t["count"] += 1
        t["last"] = json.loads(message.data)
        t["log_times_ns"].append(message.log_time)
json.dump(topics, sys.stdout)
"#;

#[test]
fn a_run_as_mcap_reads_back_in_foxglove_s_reader_with_its_well_known_schemas() {
    let config = SequenceConfig::new(Environment::Factory, PathKind::ForwardBack, 7303);
    let sequence = NamedSequence::simulated("factory-forward-back-7303", &config);
    let run = localize(&sequence, Method::Oracle, &LocalizerConfig::default());
    let dir = std::env::temp_dir().join(format!("groundenc-mcap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("run.mcap");
    write_run(&path, from_sequence(&sequence.sequence), &run).unwrap();

    let reader = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/python");
    assert!(
        reader.join("mcap").is_dir(),
        "no MCAP reader in {}: run cargo xtask setup",
        reader.display()
    );
    let out = std::process::Command::new("python3")
        .args(["-c", READ])
        .arg(&path)
        .env("PYTHONPATH", &reader)
        .output()
        .expect("python3 runs");
    std::fs::remove_dir_all(&dir).ok();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let topics: Value = serde_json::from_slice(&out.stdout).unwrap();
    let topic = |name: &str| &topics[name];
    for (name, schema) in [
        ("/pose", "foxglove.PoseInFrame"),
        ("/imu", "groundenc.ImuSample"),
        ("/gpr/bscan", "foxglove.RawImage"),
        ("/trajectory", "foxglove.PosesInFrame"),
        ("/loop_closures", "foxglove.SceneUpdate"),
    ] {
        assert_eq!(topic(name)["schema"], schema, "{name}");
        assert_eq!(topic(name)["schema_encoding"], "jsonschema");
        assert_eq!(topic(name)["message_encoding"], "json");
    }
    // Every keyframe's pose, at its time, and every IMU sample.
    let pose = topic("/pose");
    assert_eq!(pose["count"], run.poses.len());
    let last = run.poses.last().unwrap();
    let position = &pose["last"]["pose"]["position"];
    assert!((position["x"].as_f64().unwrap() - last.position_m.x).abs() < 1e-9);
    assert_eq!(pose["last"]["frame_id"], "map");
    let stamp = &pose["last"]["timestamp"];
    let stamp_s = stamp["sec"].as_f64().unwrap() + 1e-9 * stamp["nsec"].as_f64().unwrap();
    assert!((stamp_s - last.time_s).abs() < 1e-6);
    assert_eq!(topic("/imu")["count"], sequence.sequence.imu.len());
    // A B-scan every 64 traces, of the latest 256, one row per sample.
    let traces = sequence.sequence.gpr.len();
    let bscan = topic("/gpr/bscan");
    assert_eq!(bscan["count"], traces / BSCAN_EVERY_TRACES);
    let image = &bscan["last"];
    assert_eq!(image["encoding"], "mono8");
    assert_eq!(image["width"], BSCAN_TRACES);
    assert_eq!(image["height"], sequence.sequence.gpr[0].amplitudes.len());
    use base64::Engine;
    let pixels = base64::engine::general_purpose::STANDARD
        .decode(image["data"].as_str().unwrap())
        .unwrap();
    assert_eq!(
        pixels.len() as u64,
        image["width"].as_u64().unwrap() * image["height"].as_u64().unwrap()
    );
    assert!(
        pixels.iter().any(|&p| p != 128),
        "a B-scan with something in it"
    );
    // The smoothed trajectory, and a link per accepted closure.
    let trajectory = &topic("/trajectory")["last"];
    assert_eq!(
        trajectory["poses"].as_array().unwrap().len(),
        run.poses.len()
    );
    let accepted = run
        .closures
        .iter()
        .filter(|c| c.status == ClosureStatus::Accepted)
        .count();
    assert!(accepted >= 3, "{:?}", run.counts);
    let lines = &topic("/loop_closures")["last"]["entities"][0]["lines"][0];
    assert_eq!(lines["type"], 2);
    assert_eq!(lines["points"].as_array().unwrap().len(), 2 * accepted);
    // In time order, as Foxglove plays it.
    let times = topic("/imu")["log_times_ns"].as_array().unwrap();
    assert!(times.windows(2).all(|w| w[0].as_u64() <= w[1].as_u64()));
}
