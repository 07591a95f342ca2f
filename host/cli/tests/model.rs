//! `groundenc eval-model --json` and `groundenc register --json`, with the shipped model.

use groundenc_dataset::Sequence;
use groundenc_model::dataset::{NamedSequence, PairSet};
use groundenc_model::engineered::Engineered;
use groundenc_sim::sequence::SUITE;
use serde_json::Value;

mod common;

fn groundenc(args: &[&str]) -> Value {
    serde_json::from_slice(&common::stdout(common::run(args))).unwrap()
}

/// The models `eval-model` reports, in the README's column order.
const MODELS: [&str; 5] = [
    "engineered",
    "engineered_window",
    "zeroth",
    "linear",
    "nonlinear",
];

/// `eval-model --json` on the test split, run once for the tests that read it.
fn test_split_table() -> &'static Value {
    static TABLE: std::sync::OnceLock<Value> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| groundenc(&["eval-model", "--json"]))
}

#[test]
fn eval_model_prints_the_table_of_every_model_per_environment() {
    let table = test_split_table();
    assert!(table["metric"].as_str().unwrap().contains("RMSE"));
    let rows = ["basement", "factory", "garage"]
        .map(|env| (env, &table["environments"][env]))
        .into_iter()
        .chain([("combined", &table["combined"])]);
    for (env, row) in rows {
        for model in MODELS {
            let cm = row["rmse_all_cm"][model].as_f64();
            assert!(
                cm.is_some_and(|v| v > 0.0 && v < 300.0),
                "{env} {model}: {table}"
            );
        }
        assert!(row["accepted"].as_u64().unwrap() <= row["revisits"].as_u64().unwrap());
        // What the gates let through, counted over every revisit and negative.
        assert!(row["negatives"].as_u64().unwrap() > 0, "{env}: {row}");
        assert!(row["false_accepts"].as_u64().unwrap() <= row["negatives"].as_u64().unwrap());
        for key in [
            "coverage",
            "precision_5cm",
            "within_1sigma",
            "within_2sigma",
        ] {
            let share = row[key].as_f64();
            assert!(
                share.is_none_or(|v| (0.0..=1.0).contains(&v)),
                "{env} {key}: {row}"
            );
        }
    }
    // On the revisits its gates accept, the shipped model beats the correlation baseline.
    let combined = &table["combined"];
    assert!(combined["accepted"].as_u64().unwrap() > 0, "{table}");
    let cm = |model: &str| combined["rmse_accepted_cm"][model].as_f64().unwrap();
    assert!(cm("linear") < cm("engineered") / 2.0, "{table}");
    // By default, the test split: new ground that no choice looked at.
    assert_eq!(table["split"], "test");
    let judged = table["sequences"].as_array().unwrap();
    assert!(
        judged.iter().any(|s| s == "factory-l-shape-9303-over-9302"),
        "{judged:?}"
    );
}

/// The first `count` numbers in `text` after `before`.
fn numbers_after(text: &str, before: &str, count: usize) -> Vec<f64> {
    let at = text
        .find(before)
        .unwrap_or_else(|| panic!("README: no {before:?}"))
        + before.len();
    let numbers: Vec<f64> = text[at..]
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .filter_map(|w| w.trim_end_matches('.').parse().ok())
        .take(count)
        .collect();
    assert_eq!(
        numbers.len(),
        count,
        "README: {count} numbers after {before:?}"
    );
    numbers
}

#[test]
fn the_readmes_test_split_figures_are_what_eval_model_prints() {
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../README.md")).unwrap();
    let combined = &test_split_table()["combined"];
    // Printed to 0.01 cm and 1 %: a change beyond the rounding fails here.
    let close = |printed: f64, measured: f64, step: f64| (printed - measured).abs() <= step;
    let accepted = combined["accepted"].as_u64().unwrap();
    let revisits = combined["revisits"].as_u64().unwrap();
    let label = format!("| on the {accepted} of {revisits} revisits the gates accept |");
    for (row, key) in [
        (label.as_str(), "rmse_accepted_cm"),
        ("| on every revisit |", "rmse_all_cm"),
    ] {
        let printed = common::row_of(&readme, row);
        assert_eq!(printed.len(), MODELS.len(), "{row}");
        for (cm, model) in printed.iter().zip(MODELS) {
            let measured = combined[key][model].as_f64().unwrap();
            assert!(
                close(*cm, measured, 0.01),
                "README {row} {model}: {cm} cm, eval-model {measured:.3}"
            );
        }
    }
    // "precision within 5 cm is 100 %, 98 % of the accepted errors are within 2 σ, and they
    // accept 0 of the 4779 negatives; 74 % are within 1 σ": said[2] is the 2 of "2 σ".
    let said = numbers_after(&readme, "precision within 5 cm is", 7);
    let share = |key: &str| 100.0 * combined[key].as_f64().unwrap();
    assert!(
        close(said[0], share("precision_5cm"), 1.0),
        "precision: {said:?}"
    );
    assert!(
        close(said[1], share("within_2sigma"), 1.0),
        "within 2 sigma: {said:?}"
    );
    assert_eq!(
        said[3],
        combined["false_accepts"].as_f64().unwrap(),
        "{said:?}"
    );
    assert_eq!(said[4], combined["negatives"].as_f64().unwrap(), "{said:?}");
    assert!(
        close(said[5], share("within_1sigma"), 1.0),
        "within 1 sigma: {said:?}"
    );
}

#[test]
fn eval_model_takes_a_folder_as_unseen_test_data_and_refuses_an_empty_one() {
    let dir = std::env::temp_dir().join(format!("groundenc-test-dir-{}", std::process::id()));
    let simulate = |folder: &str, seed: &str| {
        let path = dir.join(folder);
        common::stdout(common::run([
            "simulate",
            "sequence",
            "--env",
            "factory",
            "--path",
            "loop",
            "--seed",
            seed,
            path.to_str().unwrap(),
        ]));
    };
    // A one-drive suite gives the training revisits for the zeroth baseline (and keeps the
    // test short); a drive named as a suite sequence is still judged as test.
    simulate("suite/garage-02-l-shape", "9402");
    simulate("sequences/garage-01-loop", "9401");
    let (suite, tests, empty) = (dir.join("suite"), dir.join("sequences"), dir.join("empty"));
    std::fs::create_dir_all(&empty).unwrap();
    let out = common::run([
        "eval-model",
        "--suite",
        suite.to_str().unwrap(),
        "--test-dir",
        empty.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("holds no sequence folder to test on"),
        "{stderr}"
    );
    let eval_model = [
        "eval-model",
        "--suite",
        suite.to_str().unwrap(),
        "--test-dir",
        tests.to_str().unwrap(),
    ];
    let table = groundenc(&[&eval_model[..], &["--json"]].concat());
    assert_eq!(table["split"], "test");
    assert_eq!(
        table["sequences"],
        serde_json::json!(["test-dir/garage-01-loop"])
    );
    assert!(
        table["environments"]["factory"]["revisits"]
            .as_u64()
            .unwrap()
            > 0,
        "{table}"
    );
    // A real folder names no site: the flag says it (and only a known one).
    let eval_as =
        |site: &str| common::run([&eval_model[..], &["--environment", site, "--json"]].concat());
    let named: serde_json::Value = serde_json::from_slice(&eval_as("garage").stdout).unwrap();
    let sites: Vec<&String> = named["environments"].as_object().unwrap().keys().collect();
    assert_eq!(sites, ["garage"]);
    let moon = eval_as("moon");
    assert!(!moon.status.success());
    assert!(String::from_utf8_lossy(&moon.stderr).contains("no site called moon"));
    std::fs::remove_dir_all(&dir).ok();
}

/// The records of `sequence` recorded within `[from_s, to_s]`.
fn window(sequence: &Sequence, from_s: f64, to_s: f64) -> Sequence {
    let inside = |t: f64| (from_s..=to_s).contains(&t);
    Sequence {
        gpr: sequence
            .gpr
            .iter()
            .filter(|r| inside(r.time_s))
            .cloned()
            .collect(),
        imu: sequence
            .imu
            .iter()
            .filter(|r| inside(r.time_s))
            .cloned()
            .collect(),
        odometry: sequence
            .odometry
            .iter()
            .filter(|r| inside(r.time_s))
            .cloned()
            .collect(),
        ground_truth: sequence
            .ground_truth
            .iter()
            .filter(|r| inside(r.time_s))
            .cloned()
            .collect(),
    }
}

#[test]
fn register_finds_where_a_second_pass_lies_along_the_first() {
    // Two passes over one side of a loop, each written as a sequence folder: a GPR line
    // whose positions come from the wheel.
    let entry = SUITE.iter().find(|e| e.name == "garage-01-loop").unwrap();
    let named = NamedSequence::simulated(entry.name, &entry.config());
    let sequence = named.sequence.clone();
    let set = PairSet::mine(&[named]).unwrap();
    // The revisit the correlation is surest of.
    let best = set
        .pairs
        .iter()
        .filter(|p| p.overlap && !p.reversed)
        .max_by(|x, y| {
            let score = |p| {
                let (a, b) = set.images(p);
                Engineered::default()
                    .register(a, &b, 0.02)
                    .map_or(-1.0, |r| r.score)
            };
            score(x).total_cmp(&score(y))
        })
        .unwrap();
    let dir = std::env::temp_dir().join(format!("groundenc-register-{}", std::process::id()));
    let (a, b) = (dir.join("a"), dir.join("b"));
    for (path, s) in [(&a, &set.submaps[best.a]), (&b, &set.submaps[best.b])] {
        std::fs::create_dir_all(path).unwrap();
        window(&sequence, s.time_s[0], s.time_s[1])
            .write(path)
            .unwrap();
    }
    let (a_dir, b_dir) = (a.clone(), b.clone());
    let (a, b) = (a.to_str().unwrap(), b.to_str().unwrap());
    let engineered = groundenc(&["register", a, b, "--json", "--model", "engineered"]);
    let shift = engineered["shift_m"].as_f64().unwrap();
    assert!(
        (shift - best.shift_m).abs() < 0.05,
        "{engineered} vs {}",
        best.shift_m
    );
    assert_eq!(engineered["model"], "engineered");
    let learned = groundenc(&["register", a, b, "--json"]);
    assert_eq!(learned["model"], "learned");
    assert!(learned["shift_m"].as_f64().unwrap().is_finite());
    assert!((0.0..=1.0).contains(&learned["overlap"].as_f64().unwrap()));
    assert!(learned["accepted"].is_boolean());
    assert!(learned["sigma_m"].as_f64().unwrap() > 0.0);
    // Traces of 0.2 ns samples that end inside the learned model's 3.9–19.9 ns: it says
    // how much of its window it reads, or that it reads none of it.
    for (samples, said) in [
        (60, "reads only 3.9–11.9 ns of these"),
        (
            20,
            "before the learned model's 3.9–19.9 ns: it sees nothing of them",
        ),
    ] {
        for (path, s) in [
            (&a_dir, &set.submaps[best.a]),
            (&b_dir, &set.submaps[best.b]),
        ] {
            let mut short = window(&sequence, s.time_s[0], s.time_s[1]);
            for record in &mut short.gpr {
                record.amplitudes.truncate(samples);
            }
            short.write(path).unwrap();
        }
        let out = common::run(["register", a, b, "--json"]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success() && stderr.contains(said), "{stderr}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_fdtd_line_is_judged_pair_by_pair_as_the_readme_says() {
    let slab = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/gprmax/slab-80"
    );
    let table = groundenc(&["eval-model", "--fdtd", slab, "--json"]);
    let sites: Vec<&String> = table["environments"].as_object().unwrap().keys().collect();
    assert_eq!(sites, ["fdtd"], "only the line is judged");
    let row = &table["environments"]["fdtd"];
    let pairs = table["pairs"].as_array().unwrap();
    assert_eq!(
        pairs.len() as u64,
        row["revisits"].as_u64().unwrap() + row["negatives"].as_u64().unwrap()
    );
    let worst_m = pairs
        .iter()
        .filter(|p| p["overlap"] == true && p["accepted"] == true)
        .map(|p| (p["linear_m"].as_f64().unwrap() - p["shift_m"].as_f64().unwrap()).abs())
        .fold(0.0, f64::max);
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../README.md")).unwrap();
    // "the gates accept 66 of its 78 revisits at 0.95 cm RMSE (engineered 4–20 ns: 1.00 cm),
    // the worst error 1.3 cm, 48 % within 1 σ and 100 % within 2 σ, and 2 of its 8
    // negatives": said[3] and said[4] are the "4–20".
    let said = numbers_after(&readme, "driven back), the gates accept", 13);
    let number = |key: &str| row[key].as_f64().unwrap();
    let share = |key: &str| (100.0 * number(key)).round();
    let measured = [
        number("accepted"),
        number("revisits"),
        row["rmse_accepted_cm"]["linear"].as_f64().unwrap(),
        4.0,
        20.0,
        row["rmse_accepted_cm"]["engineered_window"]
            .as_f64()
            .unwrap(),
        (100.0 * worst_m * 10.0).round() / 10.0,
        share("within_1sigma"),
        1.0,
        share("within_2sigma"),
        2.0,
        number("false_accepts"),
        number("negatives"),
    ];
    for (k, (s, m)) in said.iter().zip(measured).enumerate() {
        assert!(
            (s - m).abs() <= 0.005 + 1e-9,
            "README figure {k}: {s}, eval-model {m} ({said:?})"
        );
    }
    // The goal (shifts within 2 cm with a sigma that covers them, no negative accepted) is
    // said met exactly when it is.
    let met = worst_m <= 0.02 && number("within_2sigma") >= 0.95 && number("false_accepts") == 0.0;
    let words = readme.split_whitespace().collect::<Vec<_>>().join(" ");
    let said_met = !words.contains("the issue's FDTD goal is not met");
    assert!(words.contains("the issue's FDTD goal is "));
    assert_eq!(
        said_met, met,
        "the README says the FDTD goal is met: {said_met}"
    );
}
