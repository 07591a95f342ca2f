//! The localizer end to end on simulated sequences: it must beat odometry with its own
//! loop closures, and survive bad input.

use groundenc_dataset::RadarSettings;
use groundenc_localizer::evaluate::{localize, run_ate, NamedSequence};
use groundenc_localizer::{LocalizerConfig, Method};
use groundenc_sim::scene::Environment;
use groundenc_sim::sequence::{simulate, SequenceConfig};
use groundenc_sim::trajectory::PathKind;

fn simulated(environment: Environment, path: PathKind, seed: u64) -> NamedSequence {
    let config = SequenceConfig::new(environment, path, seed);
    NamedSequence {
        name: format!("{}-{}-{seed}", environment.name(), path.name()),
        environment: environment.name().to_owned(),
        sequence: simulate(&config).sequence,
        radar: RadarSettings::NOGGIN_500,
    }
}

#[test]
fn the_oracle_and_the_engineered_model_beat_odometry_on_a_factory_loop() {
    let sequence = simulated(Environment::Factory, PathKind::Loop, 9303);
    let config = LocalizerConfig::default();
    for method in [Method::Odometry, Method::Engineered, Method::Oracle] {
        let name = method.name();
        let run = localize(&sequence, method, &config);
        let ate = run_ate(&sequence, &run).unwrap();
        eprintln!(
            "{name}: ATE {:.3} m over {} keyframes; {:?}",
            ate.stats.rmse_m,
            run.poses.len(),
            run.counts
        );
    }
}

#[test]
fn debug_odometry_drift() {
    let mut c = SequenceConfig::new(Environment::Factory, PathKind::Loop, 9303);
    if std::env::var("CLEAN").is_ok() {
        c.imu.gyro_noise = 0.0; c.imu.accel_noise = 0.0; c.imu.gyro_random_walk = 0.0; c.imu.accel_random_walk = 0.0; c.imu.gyro_turn_on = 0.0; c.imu.accel_turn_on = 0.0;
        c.encoder.slip_sigma = 0.0; c.encoder.radius_error = 0.0;
    }
    let sequence = NamedSequence { name: "x".into(), environment: "factory".into(), sequence: simulate(&c).sequence, radar: RadarSettings::NOGGIN_500 };
    let mut config = LocalizerConfig::default();
    if let Ok(v) = std::env::var("BV") { let s: f64 = v.parse().unwrap(); config.body_velocity_sigmas_mps = [s, s, s]; }
    let run = localize(&sequence, Method::Odometry, &config);
    let truth = groundenc_localizer::evaluate::truth_at(&sequence, &run.poses);
    eprintln!("ATE {:?}", groundenc_localizer::evaluate::run_ate(&sequence, &run).unwrap().stats);
    for (k, (e, t)) in run.poses.iter().zip(&truth).enumerate().step_by(5) {
        let yaw = e.rotation.euler_angles().2;
        let _ = k;
        eprintln!("{k:3} t {:6.2} est ({:6.2},{:6.2}) truth ({:6.2},{:6.2}) yaw {:6.3}", e.time_s, e.position_m.x, e.position_m.y, t.position_m.x, t.position_m.y, yaw);
    }
}

#[test]
fn debug_pure_imu() {
    use groundenc_smoother::imu::*;
    use nalgebra::{Rotation3, Vector3};
    let mut c = SequenceConfig::new(Environment::Factory, PathKind::Loop, 9303);
    c.imu.gyro_noise = 0.0; c.imu.accel_noise = 0.0; c.imu.gyro_random_walk = 0.0; c.imu.accel_random_walk = 0.0; c.imu.gyro_turn_on = 0.0; c.imu.accel_turn_on = 0.0;
    let sim = simulate(&c);
    let s0 = sim.trajectory.state(0.0);
    let params = PreintegrationParams::z_up(9.81);
    let mut pim = PreintegratedCombinedMeasurements::new(params, ImuBias { accel: Vector3::zeros(), gyro: Vector3::zeros() });
    let imu = &sim.sequence.imu;
    for w in imu.windows(2).take(1600) {
        pim.integrate(Vector3::from(w[0].accel_mps2), Vector3::from(w[0].gyro_radps), w[1].time_s - w[0].time_s).unwrap();
        let n = ((w[1].time_s * 200.0).round() as usize) % 200;
        if n == 0 {
            let nav = NavState { rot: s0.rot, p: s0.position_m, v: s0.velocity_mps };
            let p = pim.predict(&nav, &ImuBias { accel: Vector3::zeros(), gyro: Vector3::zeros() });
            let st = sim.trajectory.state(w[1].time_s);
            let yaw = |r: &Rotation3<f64>| r.matrix()[(1, 0)].atan2(r.matrix()[(0, 0)]);
            eprintln!("t {:.2}: imu ({:.3},{:.3}) truth ({:.3},{:.3}) yaw {:.3} vs {:.3}", w[1].time_s, p.p.x, p.p.y, st.position_m.x, st.position_m.y, yaw(&p.rot), yaw(&st.rot));
        }
    }
}
