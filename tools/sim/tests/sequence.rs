//! Whole simulated sequences: reproducible bit for bit, in the rig's formats, and a revisit
//! sees the same ground.

use groundenc_dataset::{RadarSettings, Sequence};
use groundenc_sim::scene::Environment;
use groundenc_sim::sequence::{simulate, SequenceConfig, Trigger};
use groundenc_sim::trajectory::PathKind;

fn temp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("groundenc-seq-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn the_same_seed_writes_the_same_bytes_and_another_seed_does_not() {
    let config = SequenceConfig::new(Environment::Basement, PathKind::ForwardBack, 9);
    let (a, b, c) = (temp("a"), temp("b"), temp("c"));
    simulate(&config).write(&a).unwrap();
    simulate(&config).write(&b).unwrap();
    simulate(&SequenceConfig { seed: 10, ..config })
        .write(&c)
        .unwrap();
    for file in [
        "gpr_meas.csv",
        "imu_meas.csv",
        "we_odom_meas.csv",
        "ts_meas.csv",
        "metadata.json",
    ] {
        let read = |d: &std::path::Path| std::fs::read(d.join(file)).unwrap();
        assert_eq!(read(&a), read(&b), "{file} differs between two runs");
        assert_ne!(read(&a), read(&c), "{file} does not depend on the seed");
    }
    // What a reader needs comes back from the metadata.
    let radar = RadarSettings::read(&a).unwrap().unwrap();
    assert_eq!(radar.sample_interval_ns, 0.2);
    let back = Sequence::read(&a).unwrap();
    assert_eq!(back.gpr.len(), simulate(&config).metadata.traces);
}

#[test]
fn traces_are_noggin_samples_at_20_hz() {
    let s = simulate(&SequenceConfig::new(
        Environment::Garage,
        PathKind::LShape,
        3,
    ));
    let gpr = &s.sequence.gpr;
    assert!(gpr.iter().all(|g| g.amplitudes.len() == 201));
    assert!(gpr
        .iter()
        .flat_map(|g| &g.amplitudes)
        .all(|&a| a.fract() == 0.0 && a.abs() <= 32767.0));
    assert!(gpr
        .windows(2)
        .all(|w| ((w[1].time_s - w[0].time_s) - 0.05).abs() < 1e-9));
    // The direct wave is the strongest thing in a trace and sits near full scale / 2.
    let peak = gpr[0].amplitudes.iter().fold(0.0f64, |m, a| m.max(a.abs()));
    assert!((10_000.0..=32_767.0).contains(&peak), "direct wave {peak}");
}

/// Correlation of two traces after the direct waves and before the noise wins (6–20 ns).
fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let (a, b) = (&a[30..100], &b[30..100]);
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    let (ma, mb) = (mean(a), mean(b));
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let var = |x: &[f64], m: f64| x.iter().map(|v| (v - m).powi(2)).sum::<f64>();
    cov / (var(a, ma) * var(b, mb)).sqrt()
}

#[test]
fn going_back_over_the_same_ground_sees_the_same_traces() {
    let mut config = SequenceConfig::new(Environment::Factory, PathKind::ForwardBack, 5);
    config.trigger = Trigger::Distance { spacing_m: 0.02 };
    let s = simulate(&config);
    // Where the radar sampled: the trigger time plus its latency.
    let truth = |t: f64| s.trajectory.state(t + config.radar_latency_s).position_m;
    let gpr = &s.sequence.gpr;
    // Less the line's mean trace (background removal), as any processing would.
    let n = gpr.len() as f64;
    let mean: Vec<f64> = (0..201)
        .map(|k| gpr.iter().map(|g| g.amplitudes[k]).sum::<f64>() / n)
        .collect();
    // And less a running mean over 3 ns (a dewow): the wow is the electronics, not the ground.
    let clean = |i: usize| -> Vec<f64> {
        let t: Vec<f64> = gpr[i]
            .amplitudes
            .iter()
            .zip(&mean)
            .map(|(a, m)| a - m)
            .collect();
        (0..t.len())
            .map(|k| {
                let w = &t[k.saturating_sub(7)..(k + 8).min(t.len())];
                t[k] - w.iter().sum::<f64>() / w.len() as f64
            })
            .collect()
    };
    let (mut same, mut elsewhere) = (Vec::new(), Vec::new());
    for i in (0..gpr.len() / 2).step_by(25) {
        let p = truth(gpr[i].time_s);
        // The trace on the way back nearest to this one, and one 0.5 m off.
        let back = (gpr.len() / 2..gpr.len())
            .min_by(|&a, &b| {
                let d = |j: usize| (truth(gpr[j].time_s) - p).norm();
                d(a).total_cmp(&d(b))
            })
            .unwrap();
        if (truth(gpr[back].time_s) - p).norm() > 0.01 {
            continue;
        }
        let off = (gpr.len() / 2..gpr.len())
            .find(|&j| ((truth(gpr[j].time_s) - p).norm() - 0.5).abs() < 0.02)
            .unwrap();
        same.push(correlation(&clean(i), &clean(back)));
        elsewhere.push(correlation(&clean(i), &clean(off)));
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    assert!(same.len() >= 5);
    let (same, elsewhere) = (median(same), median(elsewhere));
    println!("revisit {same:.3}, 0.5 m away {elsewhere:.3}");
    assert!(same > 0.6, "revisit correlation {same}");
    assert!(
        elsewhere < same - 0.2,
        "0.5 m away {elsewhere}, revisit {same}"
    );
}

#[test]
fn a_second_pass_over_the_same_ground_sees_the_same_scene_under_other_conditions() {
    let first = SequenceConfig::new(Environment::Garage, PathKind::Loop, 1);
    let second = SequenceConfig {
        seed: 2,
        scene_seed: Some(1),
        ..first.clone()
    };
    let (a, b) = (simulate(&first), simulate(&second));
    assert_eq!(a.scene, b.scene);
    assert_ne!(a.metadata.conditions, b.metadata.conditions);
    assert_ne!(a.sequence.odometry, b.sequence.odometry);
    let other = simulate(&SequenceConfig { seed: 2, ..first });
    assert_ne!(a.scene, other.scene);
}

#[test]
fn the_radar_asked_at_the_sequences_triggers_gives_its_traces_and_elsewhere_others() {
    let s = simulate(&SequenceConfig::new(
        Environment::Factory,
        PathKind::LShape,
        11,
    ));
    let mut radar = s.radar();
    for record in s.sequence.gpr.iter().take(50) {
        let (sampled_s, trace) = radar.trace(record.time_s);
        // The radar samples 4 ms (±20 %) after its trigger.
        assert!((0.0032..=0.0048).contains(&(sampled_s - record.time_s)));
        let as_recorded: Vec<f64> = trace.iter().map(|&v| f64::from(v)).collect();
        assert_eq!(as_recorded, record.amplitudes);
    }
    // A trigger between two of the sequence's sees ground between theirs.
    let (_, between) = s.radar().trace(s.sequence.gpr[10].time_s + 0.025);
    let between: Vec<f64> = between.iter().map(|&v| f64::from(v)).collect();
    assert_ne!(between, s.sequence.gpr[10].amplitudes);
}
