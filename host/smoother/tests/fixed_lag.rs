//! Marginalisation and the fixed-lag smoother against full iSAM2: on a linear problem the
//! window's estimate and covariance are the full smoother's to round-off (marginalising a
//! Gaussian is exact), on a nonlinear one close to it, and the window's size stays flat.

use groundenc_smoother::factors::{BetweenFactor, PriorFactor};
use groundenc_smoother::fixed_lag::{FixedLagError, FixedLagParams, FixedLagSmoother};
use groundenc_smoother::isam2::{Isam2, Isam2Error, Isam2Params};
use groundenc_smoother::noise::NoiseModel;
use groundenc_smoother::optimizers::{optimize, Method, StoppingRule};
use groundenc_smoother::{FactorGraph, Key, Pose2, Values, Variable};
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
    values.insert(v(i), Variable::Velocity(Vector3::new(i as f64, 0.0, 0.0)));
    (graph, values)
}

fn vector(value: Variable) -> Vector3<f64> {
    match value {
        Variable::Velocity(v) => v,
        other => panic!("not a vector: {other:?}"),
    }
}

fn params(lag_s: f64, marginal_relinearize_threshold: f64) -> FixedLagParams {
    FixedLagParams {
        lag_s,
        marginal_relinearize_threshold,
        ..FixedLagParams::default()
    }
}

#[test]
fn on_a_linear_chain_the_window_is_the_full_smoother_to_round_off() {
    let mut full = Isam2::new(Isam2Params::default());
    // Marginals made at the estimate, and (as GTSAM) at the linearisation point: on a
    // linear problem both are exact.
    let mut windows = [
        FixedLagSmoother::new(params(10.0, 0.001)),
        FixedLagSmoother::new(params(10.0, f64::INFINITY)),
    ];
    let (mut at_the_bottom, mut sunk) = ([0; 2], [0; 2]);
    for i in 0..300 {
        let (graph, values) = linear_step(i);
        full.update(graph, values).unwrap();
        let theirs = full.calculate_best_estimate();
        let covariance = full.marginal_covariance(v(i)).unwrap();
        for (w, window) in windows.iter_mut().enumerate() {
            let (graph, values) = linear_step(i);
            let report = window.update(graph, values, &[(v(i), i as f64)]).unwrap();
            if report.marginalization.variables > 0 {
                assert_eq!(report.marginalized.len(), 1);
                assert_eq!(report.marginalized[0].key, v(i - 11));
                if report.marginalization.reeliminated == 0 {
                    at_the_bottom[w] += 1;
                } else {
                    sunk[w] += 1;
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
            for (key, value) in smoother.calculate_best_estimate().iter() {
                let gap = (vector(*value) - vector(*theirs.get(key).unwrap())).norm();
                assert!(gap < 1e-9, "{key} off by {gap} at step {i}");
            }
            let ours = smoother.marginal_covariance(v(i)).unwrap();
            assert!((ours - &covariance).abs().max() < 1e-9 * covariance.abs().max());
        }
    }
    // Made at the estimate, a marginal re-eliminates the window more often: wherever the
    // step was not negligible.
    // At the linearisation point both ways out are taken: straight from the bottom of the
    // tree, and sunk there first after a loop closure reordered the window.
    assert!(
        at_the_bottom[1] > 100,
        "{} from the bottom",
        at_the_bottom[1]
    );
    assert!(sunk[1] > 10, "{} sunk first", sunk[1]);
    assert!(sunk[0] > sunk[1], "{sunk:?}");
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
    values.insert(x(i), Variable::Pose2(guess));
    (graph, values)
}

fn pose(value: Option<Variable>) -> Pose2 {
    match value {
        Some(Variable::Pose2(p)) => p,
        other => panic!("not a pose: {other:?}"),
    }
}

/// The newest 12 poses' worst distance from the batch optimum of the whole drive, for full
/// iSAM2 and for fixed-lag windows with each marginal relinearisation threshold.
fn drive(thresholds: &[f64]) -> (f64, Vec<f64>) {
    let n = 400;
    let mut full = Isam2::new(Isam2Params::default());
    let mut windows: Vec<FixedLagSmoother> = thresholds
        .iter()
        .map(|&t| FixedLagSmoother::new(params(12.0, t)))
        .collect();
    let (mut all, mut initial) = (FactorGraph::new(), Values::new());
    for i in 0..n {
        let previous = (i > 0).then(|| pose(full.estimate(x(i - 1))));
        let (graph, values) = planar_step(i, previous);
        all.extend(graph);
        for (k, value) in values.iter() {
            initial.insert(k, *value);
        }
        let (graph, values) = planar_step(i, previous);
        full.update(graph, values).unwrap();
        for window in &mut windows {
            let (graph, values) = planar_step(i, previous);
            window.update(graph, values, &[(x(i), i as f64)]).unwrap();
            assert!(window.smoother().len() <= 13);
        }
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
    let windows = windows
        .iter()
        .map(|w| worst(&w.smoother().calculate_best_estimate()))
        .collect();
    (worst(&full.calculate_best_estimate()), windows)
}

#[test]
fn on_a_nonlinear_drive_marginals_made_at_the_estimate_stay_at_the_optimum() {
    let (full, windows) = drive(&[0.001, f64::INFINITY]);
    // Guesses 0.3 m and 0.15 rad off, relinearised only past 0.1: made at the estimate the
    // window is as close to the optimum of the whole drive as full iSAM2 is (1.1 and
    // 1.4 mm); made where the variables were linearised, it drifts (8 cm).
    assert!(full < 2e-3, "full iSAM2 {full} m from the optimum");
    assert!(
        windows[0] < 2e-3,
        "the window {} m from the optimum",
        windows[0]
    );
    assert!(
        windows[1] > 10.0 * windows[0],
        "at the linearisation point {} m",
        windows[1]
    );
}

#[test]
fn bad_input_is_refused_and_changes_nothing() {
    let mut window = FixedLagSmoother::new(params(10.0, 0.001));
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
        full.marginalize(&[v(0), v(1)], 0.0),
        Err(Isam2Error::UnknownVariable(v(1)))
    );
    assert_eq!(full.len(), 1);
    // Everything may go: the smoother is then empty, and takes a new start.
    full.marginalize(&[v(0)], 0.0).unwrap();
    assert!(full.is_empty());
    assert_eq!(full.factor_count(), 0);
    let (graph, values) = linear_step(0);
    full.update(graph, values).unwrap();
    assert_eq!(full.len(), 1);
}
