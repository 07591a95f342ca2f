//! The localizer end to end on simulated sequences that no model was trained on: its own
//! loop closures must beat odometry (on ground no setting was chosen on either), must not
//! join neighbouring passes, and bad input must be survived and counted.

use groundenc_localizer::evaluate::{localize, run_ate, NamedSequence};
use groundenc_localizer::measurement::from_sequence;
use groundenc_localizer::{Localizer, LocalizerConfig, Measurement, Method};
use groundenc_sim::scene::Environment;
use groundenc_sim::sequence::SequenceConfig;
use groundenc_sim::trajectory::PathKind;

fn simulated(environment: Environment, path: PathKind, seed: u64) -> NamedSequence {
    let config = SequenceConfig::new(environment, path, seed);
    NamedSequence::simulated(
        &format!("{}-{}-{seed}", environment.name(), path.name()),
        &config,
    )
}

#[cfg(feature = "learned")]
#[test]
fn learned_loop_closures_found_by_the_localizer_beat_odometry() {
    // A seed outside the suite: no model, threshold or setting was chosen on this ground.
    let sequence = simulated(Environment::Factory, PathKind::LShape, 7301);
    let config = LocalizerConfig::default();
    let checkpoint = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../model/checkpoints/corr-feat.safetensors");
    let mut model = groundenc_localizer::LearnedModel::load(&checkpoint, tch::Device::Cpu).unwrap();
    let odometry = localize(&sequence, Method::Odometry, &config);
    let learned = localize(&sequence, Method::Learned(&model), &config);
    let oracle = localize(&sequence, Method::Oracle, &config);
    let ate = |run| run_ate(&sequence, run).unwrap().stats.rmse_m;
    let (o, l, t) = (ate(&odometry), ate(&learned), ate(&oracle));
    assert_eq!(odometry.counts.accepted, 0);
    assert!(learned.counts.accepted >= 5, "{:?}", learned.counts);
    assert_eq!(
        learned.counts.accepted_false_matches, 0,
        "{:?}",
        learned.counts
    );
    assert!(l < 0.9 * o, "learned {l:.3} m, odometry {o:.3} m");
    assert!(t < o, "oracle {t:.3} m, odometry {o:.3} m");
    // A checkpoint whose gates accept nothing closes nothing inside a window either.
    model.calibration.min_overlap = groundenc_model::model::NONE_ACCEPTED;
    let refused = localize(&sequence, Method::Learned(&model), &config);
    assert_eq!(refused.counts.accepted, 0, "{:?}", refused.counts);
    // One keyframe per half metre of travel or second, all of them finite.
    assert!(learned.poses.len() > 40);
    assert!(learned
        .poses
        .iter()
        .all(|p| p.position_m.iter().all(|v| v.is_finite())));
}

/// A lawnmower of the localizer's validation set (a regression test: the rule was chosen
/// on that set): passes 1 m apart over the garage's regular mat look alike and never share
/// ground, and after the U-turns the estimate knows their offset across only to 0.6-0.9 m,
/// within 2 σ of one line. Before the gate took 1 σ there, both models joined them
/// (learned 0.83 m, engineered 0.86 m of ATE against odometry's 0.23 m).
fn neighbouring_passes_are_not_closed(method: Method) {
    let sequence = simulated(Environment::Garage, PathKind::Lawnmower, 7341);
    let run = localize(&sequence, method, &LocalizerConfig::default());
    assert_eq!(run.counts.accepted, 0, "{:?}", run.counts);
}

#[test]
fn the_engineered_model_does_not_close_neighbouring_lawnmower_passes() {
    neighbouring_passes_are_not_closed(Method::Engineered);
}

#[cfg(feature = "learned")]
#[test]
fn the_learned_model_does_not_close_neighbouring_lawnmower_passes() {
    let checkpoint = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../model/checkpoints/corr-feat.safetensors");
    let model = groundenc_localizer::LearnedModel::load(&checkpoint, tch::Device::Cpu).unwrap();
    neighbouring_passes_are_not_closed(Method::Learned(&model));
}

/// The stream with a NaN, a sample from the past, a second of IMU lost and three seconds
/// without GPR.
fn damaged(stream: Vec<Measurement>) -> Vec<Measurement> {
    let mut out = Vec::with_capacity(stream.len());
    let mut poisoned = false;
    for m in stream {
        let t = m.time_s();
        match &m {
            Measurement::Imu { .. } if (10.0..11.0).contains(&t) => continue,
            Measurement::Trace { .. } if (20.0..23.0).contains(&t) => continue,
            Measurement::Imu {
                time_s, gyro_radps, ..
            } if t > 5.0 && !poisoned => {
                poisoned = true;
                out.push(Measurement::Imu {
                    time_s: *time_s,
                    accel_mps2: [f64::NAN, 0.0, 9.81],
                    gyro_radps: *gyro_radps,
                    orientation_wxyz: None,
                });
                out.push(Measurement::Wheel {
                    time_s: time_s - 3.0,
                    distance_m: 0.0,
                    uncounted_m: 0.0,
                });
                continue;
            }
            _ => {}
        }
        out.push(m);
    }
    out
}

#[test]
fn a_damaged_stream_is_survived_every_fault_counted() {
    let sequence = simulated(Environment::Garage, PathKind::ForwardBack, 7302);
    let config = LocalizerConfig::default();
    let clean = localize(&sequence, Method::Engineered, &config);
    let mut localizer = Localizer::new(config, Method::Engineered, sequence.radar);
    for m in damaged(from_sequence(&sequence.sequence)) {
        localizer.push(m);
    }
    let run = localizer.finish();
    let c = &run.counts;
    assert_eq!(c.not_finite, 1, "{c:?}");
    assert_eq!(c.time_backwards, 1, "{c:?}");
    assert!(c.imu_gaps >= 1, "{c:?}");
    assert!(c.imu_bridged_intervals >= 1, "{c:?}");
    assert!(
        c.submaps_rejected.contains_key("gap between traces"),
        "{c:?}"
    );
    assert_eq!(c.update_failures, 0, "{c:?}");
    // It went on: as many keyframes as the clean run, within a few, every one finite, and
    // a trajectory as good as odometry's within centimetres.
    assert!(
        run.poses.len() + 5 >= clean.poses.len(),
        "{} vs {}",
        run.poses.len(),
        clean.poses.len()
    );
    assert!(run
        .poses
        .iter()
        .all(|p| p.position_m.iter().all(|v| v.is_finite())));
    let ate = run_ate(&sequence, &run).unwrap().stats.rmse_m;
    let odometry = run_ate(&sequence, &localize(&sequence, Method::Odometry, &config))
        .unwrap()
        .stats
        .rmse_m;
    assert!(
        ate < odometry + 0.05,
        "damaged {ate:.3} m, odometry {odometry:.3} m"
    );
}

/// The stream as it arrives when the measurements that `late` picks come `delay_s` late.
fn arriving(
    stream: &[Measurement],
    late: fn(&Measurement) -> bool,
    delay_s: f64,
) -> Vec<Measurement> {
    let mut arrivals: Vec<(f64, Measurement)> = stream
        .iter()
        .map(|m| (m.time_s() + if late(m) { delay_s } else { 0.0 }, m.clone()))
        .collect();
    arrivals.sort_by(|a, b| a.0.total_cmp(&b.0));
    arrivals.into_iter().map(|(_, m)| m).collect()
}

fn localized(sequence: &NamedSequence, stream: Vec<Measurement>) -> groundenc_localizer::Run {
    let mut localizer = Localizer::new(
        LocalizerConfig::default(),
        Method::Engineered,
        sequence.radar,
    );
    for m in stream {
        localizer.push(m);
    }
    localizer.finish()
}

#[test]
fn a_trace_that_arrives_late_changes_nothing() {
    // The board sends a trace when the radar has answered, ~35 ms after its trigger, so
    // later wheel readings and IMU samples come before it.
    let sequence = simulated(Environment::Factory, PathKind::ForwardBack, 7304);
    let stream = from_sequence(&sequence.sequence);
    let late = arriving(&stream, |m| matches!(m, Measurement::Trace { .. }), 0.035);
    let (in_order, as_sent) = (localized(&sequence, stream), localized(&sequence, late));
    assert_eq!(as_sent.counts, in_order.counts);
    assert_eq!(as_sent.poses, in_order.poses);
}

#[test]
fn a_wheel_that_starts_after_the_imu_changes_nothing() {
    // A board's first encoder sample can come after its first IMU samples: they must wait
    // for it, not be integrated before the first keyframe exists.
    let sequence = simulated(Environment::Factory, PathKind::ForwardBack, 7304);
    let stream = from_sequence(&sequence.sequence);
    let late = arriving(&stream, |m| matches!(m, Measurement::Wheel { .. }), 0.02);
    let (in_order, as_sent) = (localized(&sequence, stream), localized(&sequence, late));
    assert_eq!(as_sent.counts.imu_bridged_intervals, 0);
    assert_eq!(as_sent.counts, in_order.counts);
    assert_eq!(as_sent.poses, in_order.poses);
}

#[test]
fn the_first_keyframe_takes_roll_and_pitch_from_the_imus_own_orientation() {
    // The simulated cart starts at speed: the first specific force is a 10 m/s² impulse
    // forward, which read as gravity would tilt the first keyframe by 45°.
    let sequence = simulated(Environment::Factory, PathKind::ForwardBack, 7304);
    let first = &sequence.sequence.imu[0];
    assert!(first.accel_mps2[0] > 5.0, "{first:?}");
    let mut stream = from_sequence(&sequence.sequence);
    // Without the wheel reading at 0 s, the first keyframe comes after that sample.
    let at_start = stream
        .iter()
        .position(|m| matches!(m, Measurement::Wheel { .. }))
        .unwrap();
    stream.remove(at_start);
    let run = localized(&sequence, stream);
    let (roll, pitch, _) = run.poses[0].rotation.euler_angles();
    assert!(
        roll.abs() < 0.01 && pitch.abs() < 0.01,
        "roll {roll}, pitch {pitch}"
    );
}

/// The stream with the wheel silent over `lost_s` and the IMU 10 ms longer (a board down,
/// whose streams come back one after the other), and the IMU's own orientation kept or not.
fn silent(
    stream: &[Measurement],
    lost_s: std::ops::Range<f64>,
    orientation: bool,
) -> Vec<Measurement> {
    let imu_lost_s = lost_s.start..lost_s.end + 0.01;
    stream
        .iter()
        .filter(|m| match m {
            Measurement::Trace { .. } => true,
            Measurement::Imu { .. } => !imu_lost_s.contains(&m.time_s()),
            Measurement::Wheel { .. } => !lost_s.contains(&m.time_s()),
        })
        .cloned()
        .map(|m| match m {
            Measurement::Imu {
                time_s,
                accel_mps2,
                gyro_radps,
                ..
            } if !orientation => Measurement::Imu {
                time_s,
                accel_mps2,
                gyro_radps,
                orientation_wxyz: None,
            },
            m => m,
        })
        .collect()
}

#[test]
fn a_second_lost_in_a_turn_is_bridged_by_the_imus_own_orientation() {
    // The factory L turns at 0.7 rad/s from 12 to 14 s, and ends its turn by 14.2 s: the
    // last rate held through the stretch lost would turn on.
    let sequence = simulated(Environment::Factory, PathKind::LShape, 7301);
    let config = LocalizerConfig::default();
    let stream = from_sequence(&sequence.sequence);
    let run = |stream: Vec<Measurement>| {
        let mut localizer = Localizer::new(config, Method::Odometry, sequence.radar);
        for m in stream {
            localizer.push(m);
        }
        let run = localizer.finish();
        let ate = run_ate(&sequence, &run).unwrap().stats.rmse_m;
        (run.counts, ate)
    };
    let (_, clean) = run(stream.clone());
    let (counts, reported) = run(silent(&stream, 13.6..14.8, true));
    let (_, held) = run(silent(&stream, 13.6..14.8, false));
    eprintln!("clean {clean:.3} m, orientation {reported:.3} m, held rate {held:.3} m");
    // The interval the board was down in, and no other: the first sample after stands for
    // the few ms back to the keyframe the wheel made just before it.
    assert_eq!(counts.imu_bridged_intervals, 1, "{counts:?}");
    assert_eq!(counts.update_failures, 0, "{counts:?}");
    assert!(
        reported < clean + 0.03,
        "{reported:.3} m vs clean {clean:.3} m"
    );
    assert!(reported < 0.5 * held, "{reported:.3} m vs held {held:.3} m");
}
