//! Marginalisation and the fixed-lag smoother against full iSAM2: on a linear problem the
//! window's estimate and covariance are the full smoother's to round-off (marginalising a
//! Gaussian is exact), on a nonlinear one close to it, and the window's size stays flat.

use groundenc_smoother::factors::{BetweenFactor, PriorFactor};
use groundenc_smoother::fixed_lag::{FixedLagError, FixedLagParams, FixedLagSmoother};
use groundenc_smoother::isam2::{Isam2, Isam2Error, Isam2Params};
use groundenc_smoother::noise::NoiseModel;
use groundenc_smoother::optimizers::{optimize, Method, StoppingRule};
use groundenc_smoother::{FactorGraph, Key, Pose2, Pose3, Values};
use nalgebra::Vector3;

fn v(i: u64) -> Key {
    Key::symbol('v', i)
}

/// A number in [-1, 1) from an index, the same on every run.
fn noise(i: u64) -> f64 {
    let h = (i.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11) as f64 / (1u64 << 53) as f64;
    2.0 * h - 1.0
}

/// Step `i` of a chain of 3-vectors: a prior on the first, a between factor from the last,
/// and loop closures 5 and 9 back every 7th and 13th step.
fn linear_step(i: u64) -> (FactorGraph, Values) {
    let unit = || NoiseModel::isotropic(3, 0.1).unwrap();
    let z = |k: u64| Vector3::new(1.0 + 0.1 * noise(k), 0.1 * noise(k + 1), 0.1 * noise(k + 2));
    let mut graph = FactorGraph::new();
    if i == 0 {
        graph
            .add(PriorFactor::new(v(0), Vector3::zeros(), unit()))
            .unwrap();
    } else {
        graph
            .add(BetweenFactor::new(v(i - 1), v(i), z(3 * i), unit()))
            .unwrap();
    }
    for (every, back) in [(7, 5), (13, 9)] {
        if i % every == 0 && i >= back {
            let mut sum = Vector3::zeros();
            for k in i - back + 1..=i {
                sum += z(3 * k + 1000);
            }
            graph
                .add(BetweenFactor::new(v(i - back), v(i), sum, unit()))
                .unwrap();
        }
    }
    let mut values = Values::new();
    values.insert(v(i), Vector3::new(i as f64, 0.0, 0.0));
    (graph, values)
}

fn vector(value: Option<&Vector3<f64>>) -> Vector3<f64> {
    *value.expect("a velocity")
}

fn params(lag_s: f64) -> FixedLagParams {
    FixedLagParams {
        lag_s,
        ..FixedLagParams::default()
    }
}

#[test]
fn on_a_linear_chain_the_window_is_the_full_smoother_to_round_off() {
    let mut full = Isam2::new(Isam2Params::default());
    let mut window = FixedLagSmoother::new(params(10.0));
    let (mut at_the_bottom, mut sunk) = (0, 0);
    for i in 0..300 {
        let (graph, values) = linear_step(i);
        full.update(graph, values).unwrap();
        let (graph, values) = linear_step(i);
        let report = window.update(graph, values, &[(v(i), i as f64)]).unwrap();
        if report.marginalization.variables > 0 {
            assert_eq!(report.marginalized.len(), 1);
            assert_eq!(report.marginalized[0].key, v(i - 11));
            if report.marginalization.reeliminated == 0 {
                at_the_bottom += 1;
            } else {
                sunk += 1;
            }
        }
        let smoother = window.smoother();
        assert!(
            smoother.len() <= 11,
            "{} variables at step {i}",
            smoother.len()
        );
        assert!(
            smoother.factor_count() <= 16,
            "{} factors",
            smoother.factor_count()
        );
        let theirs = full.calculate_best_estimate();
        for (key, value) in smoother.calculate_best_estimate().iter() {
            let gap = (vector(value.downcast()) - vector(theirs.get(key))).norm();
            assert!(gap < 1e-9, "{key} off by {gap} at step {i}");
        }
        let (ours, theirs) = (
            smoother.marginal_covariance(v(i)).unwrap(),
            full.marginal_covariance(v(i)).unwrap(),
        );
        assert!((ours - &theirs).abs().max() < 1e-9 * theirs.abs().max());
    }
    // Both ways out are taken: straight from the bottom of the tree, and sunk there first
    // after a loop closure reordered the window.
    assert!(at_the_bottom > 100, "{at_the_bottom} from the bottom");
    assert!(sunk > 10, "{sunk} sunk first");
}

fn x(i: u64) -> Key {
    Key::symbol('x', i)
}

/// Step `i` of a planar drive in a circle of about 16 m, with closures 6 back every 5th.
fn planar_step(i: u64, previous: Option<Pose2>) -> (FactorGraph, Values) {
    let noise = |s: &[f64]| NoiseModel::diagonal(s).unwrap();
    let z = |k: u64| {
        Pose2::new(
            1.0 + 0.02 * self::noise(k),
            0.0,
            0.4 + 0.01 * self::noise(k + 7),
        )
    };
    let mut graph = FactorGraph::new();
    let start = Pose2::identity();
    if i == 0 {
        graph
            .add(PriorFactor::new(x(0), start, noise(&[0.01, 0.01, 0.01])))
            .unwrap();
    } else {
        graph
            .add(BetweenFactor::new(
                x(i - 1),
                x(i),
                z(i),
                noise(&[0.05, 0.05, 0.02]),
            ))
            .unwrap();
    }
    if i % 5 == 0 && i >= 6 {
        let truth = Pose2::new(1.0, 0.0, 0.4);
        let mut back = Pose2::identity();
        for _ in 0..6 {
            back = back.compose(&truth);
        }
        graph
            .add(BetweenFactor::new(
                x(i - 6),
                x(i),
                back,
                noise(&[0.02, 0.02, 0.01]),
            ))
            .unwrap();
    }
    let mut values = Values::new();
    // A poor guess, so that both smoothers relinearise.
    let off = Pose2::new(0.3 * self::noise(i + 3), 0.3, 0.15 * self::noise(i + 5));
    let guess = previous.map_or(start, |p| p.compose(&z(i)).compose(&off));
    values.insert(x(i), guess);
    (graph, values)
}

fn pose(value: Option<Pose2>) -> Pose2 {
    value.expect("a pose")
}

#[test]
fn on_a_nonlinear_drive_the_window_stays_at_the_optimum() {
    let n = 400;
    let tight = Isam2Params {
        relinearize_skip: 1,
        relinearize_threshold: groundenc_smoother::isam2::RelinearizationThresholds::all(0.01),
        ..Isam2Params::default()
    };
    let mut full = Isam2::new(tight.clone());
    let mut window = FixedLagSmoother::new(FixedLagParams {
        smoother: tight,
        lag_s: 12.0,
    });
    let (mut all, mut initial) = (FactorGraph::new(), Values::new());
    for i in 0..n {
        let previous = (i > 0).then(|| pose(full.estimate(x(i - 1))));
        let (graph, values) = planar_step(i, previous);
        all.extend(graph);
        initial.extend(values);
        let (graph, values) = planar_step(i, previous);
        full.update(graph, values).unwrap();
        let (graph, values) = planar_step(i, previous);
        window.update(graph, values, &[(x(i), i as f64)]).unwrap();
        assert!(window.smoother().len() <= 13);
    }
    let optimum = optimize(&all, &initial, Method::GaussNewton, StoppingRule::default())
        .unwrap()
        .values;
    let worst = |estimate: &Values| {
        (n - 12..n)
            .map(|i| {
                (pose(estimate.get(x(i)).copied()).t - pose(optimum.get(x(i)).copied()).t).norm()
            })
            .fold(0.0, f64::max)
    };
    let (full, window) = (
        worst(&full.calculate_best_estimate()),
        worst(&window.smoother().calculate_best_estimate()),
    );
    // With the rig's tight relinearisation both are 0.08 mm from the optimum of the whole
    // drive, the window as close as full iSAM2.
    assert!(full < 1e-3, "full iSAM2 {full} m from the optimum");
    assert!(
        window < full + 1e-6,
        "the window {window} m from the optimum"
    );
}

#[test]
fn bad_input_is_refused_and_changes_nothing() {
    let mut window = FixedLagSmoother::new(params(10.0));
    let (graph, values) = linear_step(0);
    assert_eq!(
        window.update(graph, values, &[]),
        Err(FixedLagError::MissingStamp(v(0)))
    );
    let (graph, values) = linear_step(0);
    assert!(matches!(
        window.update(graph, values, &[(v(0), f64::NAN)]),
        Err(FixedLagError::NotFiniteStamp { .. })
    ));
    assert!(window.smoother().is_empty());
    let (graph, values) = linear_step(0);
    window.update(graph, values, &[(v(0), 0.0)]).unwrap();
    let mut full = Isam2::new(Isam2Params::default());
    let (graph, values) = linear_step(0);
    full.update(graph, values).unwrap();
    assert_eq!(
        full.marginalize(&[v(0), v(1)]),
        Err(Isam2Error::UnknownVariable(v(1)))
    );
    assert_eq!(full.len(), 1);
    // Everything may go: the smoother is then empty, and takes a new start.
    full.marginalize(&[v(0)]).unwrap();
    assert!(full.is_empty());
    assert_eq!(full.factor_count(), 0);
    let (graph, values) = linear_step(0);
    full.update(graph, values).unwrap();
    assert_eq!(full.len(), 1);
}

#[path = "../benches/long_run/drive.rs"]
#[allow(dead_code)]
mod drive;

#[test]
fn on_the_rigs_imu_chain_marginalising_is_exact_at_fixed_linearisation_points() {
    // Relinearisation off: both smoothers solve the same linear system, so the window must
    // be the full smoother's to round-off through every keyframe's marginalisation, with
    // pose, velocity and bias variables, IMU, wheel and velocity factors.
    let fixed = Isam2Params {
        relinearize_threshold: groundenc_smoother::isam2::RelinearizationThresholds::all(
            f64::INFINITY,
        ),
        ..Isam2Params::default()
    };
    let keyframes = 60;
    let mut full = Isam2::new(fixed.clone());
    let mut window = FixedLagSmoother::new(FixedLagParams {
        smoother: fixed,
        lag_s: 10.0,
    });
    let mut d = drive::Drive::new(7);
    let mut window_drive = drive::Drive::new(7);
    let mut worst = (0.0_f64, 0.0_f64);
    let mut marginalized = 0;
    for k in 0..keyframes {
        let previous = (k > 0).then(|| drive::state(&full, k - 1));
        let keyframe = d.next(previous);
        full.update(keyframe.factors, keyframe.values).unwrap();
        let keyframe = window_drive.next(previous);
        let stamps: Vec<(Key, f64)> = keyframe
            .values
            .iter()
            .map(|(key, _)| (key, keyframe.time_s))
            .collect();
        let report = window
            .update(keyframe.factors, keyframe.values, &stamps)
            .unwrap();
        marginalized += report.marginalization.variables;
        let (w, f) = (&window, &full);
        assert!(
            w.smoother().len() <= 3 * 21,
            "{} variables",
            w.smoother().len()
        );
        let (ours, theirs) = (w.smoother().estimate(drive::x(k)), f.estimate(drive::x(k)));
        let (Some(ours), Some(theirs)): (Option<Pose3>, Option<Pose3>) = (ours, theirs) else {
            panic!("no pose {k}");
        };
        let (ca, cb) = (
            w.smoother().marginal_covariance(drive::x(k)).unwrap(),
            f.marginal_covariance(drive::x(k)).unwrap(),
        );
        worst.0 = worst.0.max((ours.t - theirs.t).norm());
        worst.1 = worst.1.max((ca - &cb).abs().max() / cb.abs().max());
    }
    assert_eq!(marginalized, 3 * (keyframes as usize - 21));
    assert!(
        worst.0 < 1e-9,
        "the newest pose {} m from the full smoother's",
        worst.0
    );
    assert!(worst.1 < 1e-9, "its covariance {} off (relative)", worst.1);
}

/// The newest pose's yaw sigma after `keyframes` of the long run's drive, each keyframe
/// predicted from the smoother's own estimate, through full iSAM2 (`lag_s` `None`) or a
/// window.
fn yaw_sigma_after(keyframes: u64, lag_s: Option<f64>) -> f64 {
    let params = Isam2Params::for_imu_chains();
    let mut full = Isam2::new(params.clone());
    let mut window = lag_s.map(|lag_s| {
        FixedLagSmoother::new(FixedLagParams {
            smoother: params,
            lag_s,
        })
    });
    let mut d = drive::Drive::new(7);
    for k in 0..keyframes {
        let s = window.as_ref().map_or(&full, |w| w.smoother());
        let previous = (k > 0).then(|| drive::state(s, k - 1));
        let keyframe = d.next(previous);
        match &mut window {
            Some(w) => {
                let stamps: Vec<(Key, f64)> = keyframe
                    .values
                    .iter()
                    .map(|(key, _)| (key, keyframe.time_s))
                    .collect();
                w.update(keyframe.factors, keyframe.values, &stamps)
                    .unwrap();
            }
            None => {
                full.update(keyframe.factors, keyframe.values).unwrap();
            }
        }
    }
    let s = window.as_ref().map_or(&full, |w| w.smoother());
    s.marginal_covariance(drive::x(keyframes - 1)).unwrap()[(2, 2)].sqrt()
}

#[test]
fn on_the_rigs_imu_chain_the_window_is_as_unsure_of_its_heading_as_full_isam2() {
    // Nothing measures the heading: two minutes in, full iSAM2 puts its sigma at 0.60 rad.
    // A marginal that kept the velocity in the navigation frame made the window claim
    // 0.30 rad; kept in the body frame, the window agrees with full iSAM2.
    let (full, window) = (yaw_sigma_after(240, None), yaw_sigma_after(240, Some(30.0)));
    assert!(full > 0.5, "full iSAM2's yaw sigma {full} rad");
    assert!(
        (window / full - 1.0).abs() < 0.05,
        "the window's {window} rad against {full}"
    );
}
