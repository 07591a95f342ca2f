//! `groundenc ate`, `localize` and `evaluate` on simulated sequences.

mod common;

use common::{run, stdout};
use std::path::{Path, PathBuf};

fn temp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("groundenc-{name}-{}", std::process::id()))
}

fn simulate(dir: &Path, env: &str, path: &str, seed: &str) -> PathBuf {
    let out = dir.join(format!("{env}-{path}-{seed}"));
    stdout(run([
        "simulate",
        "sequence",
        "--env",
        env,
        "--path",
        path,
        "--seed",
        seed,
        out.to_str().unwrap(),
    ]));
    out
}

#[test]
fn localize_writes_trajectories_and_pictures_and_ate_reads_them_back() {
    let dir = temp("localize");
    let sequence = simulate(&dir, "factory", "forward-back", "7303");
    let out = dir.join("out");
    let json = stdout(run([
        "localize",
        sequence.to_str().unwrap(),
        "--method",
        "engineered",
        "-o",
        out.to_str().unwrap(),
        "--json",
    ]));
    let summary: serde_json::Value = serde_json::from_slice(&json).unwrap();
    assert_eq!(summary["method"], "engineered");
    for file in [
        "estimate.tum",
        "odometry.tum",
        "truth.tum",
        "plan.png",
        "ate.png",
    ] {
        assert!(out.join(file).is_file(), "{file}");
    }
    // `ate` on what `localize` wrote gives what `localize` printed.
    let ate: serde_json::Value = serde_json::from_slice(&stdout(run([
        "ate",
        out.join("estimate.tum").to_str().unwrap(),
        out.join("truth.tum").to_str().unwrap(),
        "--json",
    ])))
    .unwrap();
    let (a, b) = (
        ate["rmse_m"].as_f64().unwrap(),
        summary["ate_rmse_m"].as_f64().unwrap(),
    );
    assert!((a - b).abs() < 1e-5, "{a} vs {b}");
    let none: serde_json::Value = serde_json::from_slice(&stdout(run([
        "ate",
        out.join("estimate.tum").to_str().unwrap(),
        out.join("truth.tum").to_str().unwrap(),
        "--align",
        "none",
        "--json",
    ])))
    .unwrap();
    assert!(none["rmse_m"].as_f64().unwrap() >= a);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn evaluate_reports_every_method_per_sequence_environment_and_combined() {
    let dir = temp("evaluate");
    simulate(&dir, "garage", "forward-back", "7104");
    simulate(&dir, "basement", "l-shape", "7202");
    simulate(&dir, "factory", "lawnmower", "7303");
    let json = stdout(run(["evaluate", dir.to_str().unwrap(), "--json"]));
    let e: serde_json::Value = serde_json::from_slice(&json).unwrap();
    assert_eq!(e["detection"], "own");
    // What it ran with is recorded beside what it measured.
    assert_eq!(e["split"], serde_json::Value::Null);
    assert_eq!(e["learned_min_overlap_windowed"], 0.3);
    assert_eq!(e["checkpoint"].is_string(), cfg!(feature = "learned"));
    assert_eq!(e["sequences"].as_array().unwrap().len(), 3);
    // The lawnmower's passes never share ground: no GPR closure can remove its drift.
    assert_eq!(e["revisiting"]["sequences"], 2);
    let learned = cfg!(feature = "learned");
    assert_eq!(
        e["combined"].get("learned").is_some(),
        learned,
        "only where built"
    );
    let methods = ["odometry", "engineered", "oracle"];
    for method in methods.into_iter().chain(learned.then_some("learned")) {
        assert!(
            e["sequences"][0][method]["ate_rmse_m"].as_f64().is_some(),
            "{method}"
        );
        assert!(
            e["combined"][method]["ate_rmse_m"].as_f64().is_some(),
            "{method}"
        );
        assert!(e["environments"]["garage"][method]["ate_rmse_m"].is_number());
    }
    for key in ["proposed", "accepted", "accepted_false_matches"] {
        assert!(e[key].is_u64(), "{key}");
    }
    // The search window and the shift gate rest on the estimate's along-track sigma: the
    // true shifts of the garage's and the basement's revisits lie closer to the prediction
    // than a Gaussian's would (a median of 0.67σ, 4.6 % beyond 2σ).
    let prediction = &e["methods"]["oracle"]["prediction"];
    assert!(
        prediction["revisits"].as_u64().unwrap() > 20,
        "{prediction}"
    );
    assert!(
        prediction["median_abs_z"].as_f64().unwrap() < 0.67,
        "{prediction}"
    );
    assert!(
        prediction["beyond_2_sigma"].as_f64().unwrap() < 0.046,
        "{prediction}"
    );
    let oracle = stdout(run([
        "evaluate",
        dir.to_str().unwrap(),
        "--json",
        "--detection",
        "oracle",
    ]));
    let o: serde_json::Value = serde_json::from_slice(&oracle).unwrap();
    assert_eq!(o["detection"], "oracle");
    // No sequence is the suite's, so none is of the validation split nor of the
    // training split; a gate is a probability, and oracle pairs have none inside a window.
    let folder = dir.to_str().unwrap();
    let gate = "--learned-min-overlap-windowed";
    for (flags, error) in [
        (
            ["--split", "validation"],
            "no sequence of the validation split",
        ),
        (["--split", "training"], "no sequence of the training split"),
        ([gate, "1.5"], "must be within 0..=1"),
        ([gate, "NaN"], "must be within 0..=1"),
        (["--detection", "oracle"], "oracle pairs search every shift"),
    ] {
        let mut args = vec!["evaluate", folder, flags[0], flags[1]];
        if flags[0] == "--detection" {
            args.extend([gate, "0.3"]);
        }
        let out = run(args);
        assert!(!out.status.success(), "{flags:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(error), "{flags:?}: {stderr}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
#[cfg(feature = "learned")]
fn a_lawnmowers_neighbouring_pass_is_off_the_prediction() {
    // Passes 1 m apart over a mat at an angle (a validation lawnmower): without the shift
    // gate the learned model took three registrations a share of a bar spacing off the
    // prediction, near the window's edge, and the run went from 0.150 to 0.428 m.
    let dir = temp("lawnmower");
    let sequence = simulate(&dir, "garage", "lawnmower", "7421");
    let json = stdout(run([
        "localize",
        sequence.to_str().unwrap(),
        "--method",
        "learned",
        "-o",
        dir.join("out").to_str().unwrap(),
        "--json",
    ]));
    let summary: serde_json::Value = serde_json::from_slice(&json).unwrap();
    let counts = &summary["counts"];
    assert!(counts["off_prediction"].as_u64().unwrap() >= 3, "{counts}");
    assert_eq!(counts["accepted_false_matches"], 0, "{counts}");
    let (ate, odometry) = (&summary["ate_rmse_m"], &summary["odometry_ate_rmse_m"]);
    assert!(ate.as_f64().unwrap() <= odometry.as_f64().unwrap() + 1e-3);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
#[cfg(feature = "learned")]
fn the_readmes_test_split_rows_are_what_evaluate_prints() {
    let dir = temp("test-split");
    stdout(run(["simulate", "test-split", dir.to_str().unwrap()]));
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../README.md")).unwrap();
    for detection in ["own", "oracle"] {
        let json = stdout(run([
            "evaluate",
            dir.to_str().unwrap(),
            "--json",
            "--detection",
            detection,
        ]));
        let e: serde_json::Value = serde_json::from_slice(&json).unwrap();
        assert_eq!(e["combined"]["sequences"], 9);
        let label = format!("| {detection} | test split (9) |");
        let printed = common::row_of(&readme, &label);
        let methods = ["odometry", "engineered", "learned", "oracle"];
        assert_eq!(printed.len(), methods.len(), "{label}");
        // Printed to the millimetre: a change beyond the rounding fails here.
        for (m, method) in printed.iter().zip(methods) {
            let measured = e["combined"][method]["ate_rmse_m"].as_f64().unwrap();
            assert!(
                (m - measured).abs() <= 0.0005 + 1e-9,
                "README {label} {method}: {m} m, evaluate {measured:.4} m"
            );
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_folder_without_sequences_and_a_bad_trajectory_are_clear_errors() {
    let dir = temp("empty");
    std::fs::create_dir_all(&dir).unwrap();
    let out = run(["evaluate", dir.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("holds no sequence folder"));
    let bad = dir.join("bad.tum");
    std::fs::write(&bad, "0 0 0 0 0 0 0 1\n1 nan 0 0 0 0 0 1\n").unwrap();
    let out = run(["ate", bad.to_str().unwrap(), bad.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.tum:2: \"nan\" is not a finite number"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_frame_log_from_the_board_localizes_through_the_same_core() {
    let dir = temp("frames");
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("run.frames");
    stdout(run(["loopback", "--record", log.to_str().unwrap()]));
    let out = dir.join("out");
    let text = String::from_utf8(stdout(run([
        "localize",
        log.to_str().unwrap(),
        "--method",
        "odometry",
        "-o",
        out.to_str().unwrap(),
    ])))
    .unwrap();
    assert!(text.contains("6211 messages (0 damaged frames)"), "{text}");
    let poses = std::fs::read_to_string(out.join("estimate.tum")).unwrap();
    assert!(poses.lines().count() > 5, "{poses}");

    // The same recording as a sequence folder: every record kept, and it localizes alike.
    let folder = dir.join("sequence");
    let text = String::from_utf8(stdout(run([
        "convert",
        log.to_str().unwrap(),
        "-o",
        folder.to_str().unwrap(),
    ])))
    .unwrap();
    assert!(
        text.contains("200 traces, 4000 IMU samples, 2000 wheel readings; 0 damaged frames"),
        "{text}"
    );
    let inspected: serde_json::Value = serde_json::from_slice(&stdout(run([
        "inspect",
        folder.to_str().unwrap(),
        "--json",
    ])))
    .unwrap();
    assert_eq!(inspected["traces"], 200);
    assert_eq!(inspected["samples_per_trace"], 201);
    let again = dir.join("again");
    stdout(run([
        "localize",
        folder.to_str().unwrap(),
        "--method",
        "odometry",
        "-o",
        again.to_str().unwrap(),
    ]));
    let replayed = std::fs::read_to_string(again.join("estimate.tum")).unwrap();
    let (a, b) = (poses.lines().count(), replayed.lines().count());
    assert!(a.abs_diff(b) <= 1, "{a} vs {b} keyframes");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_sequence_with_bad_rows_is_localized_with_what_it_has() {
    let dir = temp("bad-rows");
    let sequence = simulate(&dir, "garage", "l-shape", "7105");
    let edit = |file: &str, f: &dyn Fn(usize, &str) -> Option<String>| {
        let path = sequence.join(file);
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<String> = text
            .lines()
            .enumerate()
            .filter_map(|(i, l)| f(i, l))
            .collect();
        std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    };
    // A NaN in the IMU, a wheel reading from the past, and two seconds of GPR lost.
    edit("imu_meas.csv", &|i, l| {
        Some(if i == 600 {
            let mut f: Vec<&str> = l.split(',').collect();
            f[1] = "nan";
            f.join(",")
        } else {
            l.to_owned()
        })
    });
    edit("we_odom_meas.csv", &|i, l| {
        Some(if i == 900 {
            "0.5,0.0".to_owned()
        } else {
            l.to_owned()
        })
    });
    edit("gpr_meas.csv", &|i, l| {
        (!(200..240).contains(&i)).then(|| l.to_owned())
    });
    let out = run([
        "localize",
        sequence.to_str().unwrap(),
        "--method",
        "engineered",
        "-o",
        dir.join("out").to_str().unwrap(),
        "--json",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let summary: serde_json::Value = serde_json::from_slice(&stdout(out)).unwrap();
    assert_eq!(summary["skipped_rows"], 2, "{stderr}");
    assert!(
        stderr.contains("imu_meas.csv:601: column 2 (\"nan\") is not a finite number"),
        "{stderr}"
    );
    assert!(
        stderr.contains("we_odom_meas.csv:901: time 0.5 s comes before"),
        "{stderr}"
    );
    // Piped, the logs carry no colour codes.
    assert!(
        stderr.contains("WARN") && !stderr.contains('\x1b'),
        "{stderr:?}"
    );
    assert!(summary["ate_rmse_m"].as_f64().unwrap() < 1.0);
    assert!(
        summary["counts"]["submaps_rejected"]["gap between traces"]
            .as_u64()
            .unwrap()
            >= 1
    );
    std::fs::remove_dir_all(&dir).ok();
}
