//! `ate` against the numbers evo 1.38.1 printed for the same files
//! (`tests/fixtures/evo/README.md` says how they were made).

use std::path::{Path, PathBuf};

use groundenc_localizer::ate::{ate, read_tum, Alignment};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/evo")
        .join(name)
}

fn evo(name: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(fixture(name)).unwrap()).unwrap()
}

#[test]
fn ate_agrees_with_evo_to_a_micrometre_with_se3_and_sim3_alignment() {
    let truth = read_tum(&fixture("truth.tum")).unwrap();
    let estimate = read_tum(&fixture("estimate.tum")).unwrap();
    for (alignment, file) in [
        (Alignment::Se3, "evo-se3.json"),
        (Alignment::Sim3, "evo-sim3.json"),
    ] {
        let ours = ate(&truth, &estimate, alignment).unwrap().stats;
        let theirs = evo(file);
        for (name, value) in [
            ("rmse", ours.rmse_m),
            ("mean", ours.mean_m),
            ("median", ours.median_m),
            ("max", ours.max_m),
            ("min", ours.min_m),
            ("std", ours.std_m),
        ] {
            let expected = theirs[name].as_f64().unwrap();
            assert!(
                (value - expected).abs() < 1e-6,
                "{file} {name}: ours {value}, evo {expected}"
            );
        }
    }
}

#[test]
fn only_poses_within_ten_milliseconds_are_compared() {
    let truth = read_tum(&fixture("truth.tum")).unwrap();
    let estimate = read_tum(&fixture("estimate.tum")).unwrap();
    let result = ate(&truth, &estimate, Alignment::Se3).unwrap();
    // The estimate's keyframes fall on the 10 Hz truth only now and then.
    assert!(
        result.stats.poses < estimate.len(),
        "{}",
        result.stats.poses
    );
    assert!(result.stats.poses > 10);
}
