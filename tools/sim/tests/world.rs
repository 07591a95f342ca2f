//! The trajectories and sensors checked against physics and against each other.

use groundenc_sim::sensors::{seeded, EncoderModel, ImuModel, TotalStationModel};
use groundenc_sim::trajectory::{PathKind, Trajectory};
use groundenc_smoother::imu::{
    ImuBias, NavState, PreintegratedCombinedMeasurements, PreintegrationParams,
};
use nalgebra::Vector3;

#[test]
fn every_path_is_driven_at_cart_speeds_with_stops_and_loops_close() {
    let mut stopped_on_the_way = 0;
    for kind in PathKind::ALL {
        let t = Trajectory::new(kind, &mut seeded(7));
        let states: Vec<_> = (0..(t.duration_s() * 20.0) as usize)
            .map(|k| t.state(k as f64 / 20.0))
            .collect();
        let top = states
            .iter()
            .map(|s| s.velocity_mps.norm())
            .fold(0.0, f64::max);
        assert!(
            (0.3..=1.25).contains(&top),
            "{}: top speed {top}",
            kind.name()
        );
        // A person pulls at a walking pace, stops included: no creeping.
        let mean = states.iter().map(|s| s.velocity_mps.norm()).sum::<f64>() / states.len() as f64;
        assert!(mean > 0.35, "{}: mean speed {mean}", kind.name());
        let end = states.last().unwrap();
        match kind {
            PathKind::Loop | PathKind::ForwardBack => {
                assert!(
                    end.position_m.norm() < 0.1,
                    "{} ends at {}",
                    kind.name(),
                    end.position_m
                )
            }
            _ => {}
        }
        if kind == PathKind::ForwardBack {
            assert!(
                end.wheel_m.abs() < 0.01,
                "the wheel comes back to 0 when reversing"
            );
            assert!(states.iter().any(|s| s.wheel_m > 11.9));
        }
        let on_the_way = &states[20..states.len() - 40];
        if on_the_way.iter().any(|s| s.velocity_mps.norm() < 0.01) {
            stopped_on_the_way += 1;
        }
    }
    assert!(
        stopped_on_the_way >= 2,
        "the cart stops now and then ({stopped_on_the_way} of 4 paths)"
    );
}

#[test]
fn the_same_seed_makes_the_same_world_and_another_seed_another() {
    let run = |seed| {
        let mut rng = seeded(seed);
        let t = Trajectory::new(PathKind::LShape, &mut rng);
        (
            ImuModel::default().measure(&t, &mut rng),
            EncoderModel::default().measure(&t, &mut rng),
        )
    };
    assert_eq!(run(3), run(3));
    assert_ne!(run(3).0, run(4).0);
}

#[test]
fn noise_free_imu_samples_preintegrate_to_the_true_motion() {
    // If the specific force and rates are right, GTSAM-style preintegration of noise-free
    // samples carries the true state at i to the true state at j.
    let mut rng = seeded(11);
    let t = Trajectory::new(PathKind::Loop, &mut rng);
    let quiet = ImuModel {
        gyro_noise: 0.0,
        gyro_random_walk: 0.0,
        accel_noise: 0.0,
        accel_random_walk: 0.0,
        gyro_turn_on: 0.0,
        accel_turn_on: 0.0,
        rate_hz: 200.0,
    };
    let samples = quiet.measure(&t, &mut rng);
    let zero = ImuBias {
        accel: Vector3::zeros(),
        gyro: Vector3::zeros(),
    };
    let (i, j) = (400usize, 600usize); // 2 s to 3 s
    let mut pim = PreintegratedCombinedMeasurements::new(PreintegrationParams::z_up(9.81), zero);
    for s in &samples[i..j] {
        pim.integrate(
            Vector3::from(s.accel_mps2),
            Vector3::from(s.gyro_radps),
            0.005,
        )
        .unwrap();
    }
    let nav = |time: f64| {
        let s = t.state(time);
        NavState {
            rot: s.rot,
            p: s.position_m,
            v: s.velocity_mps,
        }
    };
    let predicted = pim.predict(&nav(samples[i].time_s), &zero);
    let truth = nav(samples[j].time_s);
    assert!(
        (predicted.p - truth.p).norm() < 0.01,
        "position off by {}",
        (predicted.p - truth.p).norm()
    );
    assert!(
        (predicted.v - truth.v).norm() < 0.02,
        "velocity off by {}",
        (predicted.v - truth.v).norm()
    );
    let angle = (predicted.rot.transpose() * truth.rot).angle();
    assert!(angle < 1e-3, "heading off by {angle}");
}

#[test]
fn the_encoder_reads_the_wheel_with_its_size_error_and_the_total_station_its_noise() {
    let mut rng = seeded(5);
    let t = Trajectory::new(PathKind::Lawnmower, &mut rng);
    let exact = EncoderModel {
        radius_error: 0.0,
        slip_sigma: 0.0,
        ..EncoderModel::default()
    };
    let odo = exact.measure(&t, &mut rng);
    let last = odo.last().unwrap();
    let truth = t.state(last.time_s).wheel_m;
    assert!(
        (last.distance_m - truth).abs() <= 1.0 / exact.counts_per_m(),
        "{} vs {truth}",
        last.distance_m
    );
    let big = EncoderModel {
        radius_error: 0.01,
        slip_sigma: 0.0,
        ..EncoderModel::default()
    };
    let scaled = big.measure(&t, &mut rng).last().unwrap().distance_m;
    assert!(
        (scaled / truth - 1.0 / 1.01).abs() < 1e-3,
        "a 1 % larger wheel reads 1 % short: {scaled} vs {truth}"
    );
    let ts = TotalStationModel::default().measure(&t, &mut rng);
    assert_eq!(ts.len() as f64, (t.duration_s() * 10.0).floor() + 1.0);
    let errors: Vec<f64> = ts
        .iter()
        .map(|r| (Vector3::from(r.position_m) - t.state(r.time_s).position_m).x)
        .collect();
    let sd = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    assert!((sd - 0.002).abs() < 0.0005, "total station noise {sd}");
}
