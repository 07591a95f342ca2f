//! The forward model against gprMax (FDTD) on the same scene: `shared/data/gprmax/slab-80`.
//!
//! Both B-scans lose their mean trace (the direct waves hide the shallow rebar otherwise);
//! then each hyperbola's apex is picked in both, in the apex trace, as the extremum of the
//! target's polarity. After one delay shared by all targets (gprMax's line source in 2-D
//! and its wavelet's phase), the apex times must agree within 0.1 ns, and the velocity the
//! apex times imply (the slope of gprMax's times against the model's) within 1 %.

use std::path::PathBuf;

use groundenc_sim::gpr::AntennaPose;
use groundenc_sim::gprmax::{self, ANTENNA, APEXES};
use groundenc_sim::scene::Scene;

fn gprmax_bscan() -> Vec<Vec<f64>> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/gprmax/slab-80/ez_f32le.bin");
    gprmax::read_bscan(&path).unwrap()
}

/// The analytic two-way time of the target alone at its apex trace, ns from sample 0.
fn analytic_ns(index: usize) -> f64 {
    let full = gprmax::scene();
    let alone = Scene {
        targets: vec![full.targets[[0, 1, 2, 3, 5, 6][index]]],
        interfaces: full.interfaces.clone(),
        ..full
    };
    let pose = AntennaPose {
        x_m: APEXES[index].x_m,
        y_m: 0.0,
        heading_rad: 0.0,
    };
    let arrivals = ANTENNA.arrivals(&alone, pose, 0.0, 1.0);
    arrivals.last().unwrap().0 + ANTENNA.time_zero_ns
}

#[test]
fn apex_times_and_velocity_agree_with_gprmax() {
    let model = gprmax::without_mean_trace(&gprmax::model_bscan());
    let fdtd = gprmax::without_mean_trace(&gprmax_bscan());
    let picks: Vec<(f64, f64)> = APEXES
        .iter()
        .enumerate()
        .map(|(i, apex)| {
            let k = gprmax::trace_at(apex.x_m);
            let want = analytic_ns(i);
            let ours = gprmax::pick(&model[k], ANTENNA.dt_ns, want, 0.5, apex.polarity);
            // gprMax's delay is unknown here: a wider window, later.
            let theirs = gprmax::pick(&fdtd[k], ANTENNA.dt_ns, want + 0.3, 0.7, apex.polarity);
            let (Some(ours), Some(theirs)) = (ours, theirs) else {
                panic!(
                    "{}: no apex in the model ({ours:?}) or gprMax ({theirs:?})",
                    apex.name
                )
            };
            println!(
                "{:>8}: model {ours:.3} ns, gprMax {theirs:.3} ns",
                apex.name
            );
            (ours, theirs)
        })
        .collect();
    let n = picks.len() as f64;
    let delay = picks.iter().map(|(a, b)| b - a).sum::<f64>() / n;
    println!("shared delay {delay:.3} ns");
    for ((ours, theirs), apex) in picks.iter().zip(&APEXES) {
        let off = theirs - ours - delay;
        assert!(
            off.abs() <= 0.1,
            "{}: {off:+.3} ns after the shared delay",
            apex.name
        );
    }
    // gprMax's time against ours: a slope of 1 is the same velocity.
    let (mx, my) = (
        picks.iter().map(|p| p.0).sum::<f64>() / n,
        picks.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let slope = picks.iter().map(|(a, b)| (a - mx) * (b - my)).sum::<f64>()
        / picks.iter().map(|(a, _)| (a - mx).powi(2)).sum::<f64>();
    println!("velocity ratio model/gprMax {slope:.4}");
    assert!(
        (slope - 1.0).abs() <= 0.01,
        "velocity differs by {:.2} %",
        100.0 * (slope - 1.0)
    );
}

#[test]
fn a_file_of_the_wrong_size_is_refused_with_its_name() {
    let dir = std::env::temp_dir().join(format!("groundenc-gprmax-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("short.bin");
    std::fs::write(&path, [0u8; 100]).unwrap();
    let e = gprmax::read_bscan(&path).unwrap_err().to_string();
    assert!(e.contains("short.bin") && e.contains("100 bytes"), "{e}");
}
