//! iSAM2 against the batch solver: the same optimum on the shared pose graphs, partial
//! re-elimination and wildfire back-substitution on a growing chain, marginal covariances
//! against the inverse of the full information matrix, and bad updates refused whole.

use groundenc_smoother::factors::{BetweenFactor, PriorFactor};
use groundenc_smoother::g2o::G2oProblem;
use groundenc_smoother::isam2::{
    FactorId, Isam2, Isam2Error, Isam2Params, RelinearizationThresholds,
};
use groundenc_smoother::linear::Ordering;
use groundenc_smoother::noise::NoiseModel;
use groundenc_smoother::optimizers::{optimize, Method, StoppingRule};
use groundenc_smoother::{FactorGraph, Key, Pose2, Values};
use nalgebra::DMatrix;
use nalgebra::Vector3;
use std::path::Path;

fn x(i: u64) -> Key {
    Key::symbol('x', i)
}

/// Runs the incremental protocol of `gtsam_posegraph.py` on a shared pose graph.
fn replay(name: &str) -> (G2oProblem, FactorGraph, Isam2) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/posegraphs")
        .join(name);
    let problem = G2oProblem::read(&path).unwrap();
    let graph = problem.factor_graph(true).unwrap();
    let mut isam = Isam2::new(Isam2Params::default());
    for step in problem.incremental_steps().unwrap() {
        let mut values = Values::new();
        values.insert_dyn(step.key, step.initial_value(|k| isam.estimate_dyn(k)));
        isam.update(step.factors, values).unwrap();
    }
    (problem, graph, isam)
}

fn relative(ours: f64, optimum: f64) -> f64 {
    (ours - optimum).abs() / optimum
}

/// Asserts that iSAM2's estimate is within `tolerance` (relative) of the error of the batch
/// optimum of `graph` from `initial`.
fn assert_near_batch_optimum(graph: &FactorGraph, initial: &Values, isam: &Isam2, tolerance: f64) {
    let batch = optimize(graph, initial, Method::GaussNewton, StoppingRule::default()).unwrap();
    let error = graph.error(&isam.calculate_estimate()).unwrap();
    assert!(
        relative(error, batch.final_error) < tolerance,
        "{error} vs {}",
        batch.final_error
    );
}

#[test]
fn m3500_incrementally_reaches_the_batch_optimum() {
    let (problem, graph, mut isam) = replay("M3500.g2o");
    let batch = optimize(
        &graph,
        &problem.values,
        Method::GaussNewton,
        StoppingRule::default(),
    )
    .unwrap();
    // Straight after the last update the estimate is as close as GTSAM's iSAM2 gets
    // (68.9735, 0.023 % above the optimum, with the same thresholds).
    let last = graph.error(&isam.calculate_estimate()).unwrap();
    assert!(
        relative(last, batch.final_error) < 1e-3,
        "{last} vs {}",
        batch.final_error
    );
    let best = graph.error(&isam.calculate_best_estimate()).unwrap();
    assert!(
        best <= last + 1e-9,
        "full back-substitution {best} > {last}"
    );
    // Relinearising everything a few times reaches the optimum itself.
    let mut error = last;
    for _ in 0..5 {
        isam.relinearize_all().unwrap();
        error = graph.error(&isam.calculate_estimate()).unwrap();
    }
    assert!(
        relative(error, batch.final_error) < 1e-4,
        "{error} vs {}",
        batch.final_error
    );
}

/// A robot driving a 10 × 10 square, odometry with a small bias, and optionally a loop
/// closure back to the start after each lap.
fn square_drive(poses: u64) -> Vec<(FactorGraph, Values)> {
    let noise = NoiseModel::diagonal(&[0.05, 0.05, 0.02]).unwrap();
    let mut truth = Pose2::new(0.0, 0.0, 0.0);
    let mut guess = truth;
    let mut steps = Vec::new();
    let mut first = FactorGraph::new();
    first
        .add(PriorFactor::new(
            x(0),
            truth,
            NoiseModel::isotropic(3, 1e-3).unwrap(),
        ))
        .unwrap();
    let mut values = Values::new();
    values.insert(x(0), truth);
    steps.push((first, values));
    let mut path = vec![truth];
    for i in 1..poses {
        let turn = if i % 10 == 0 {
            std::f64::consts::FRAC_PI_2
        } else {
            0.0
        };
        let step = Pose2::new(1.0, 0.0, turn);
        truth = truth.compose(&step);
        path.push(truth);
        let measured = Pose2::new(1.02, 0.01 * (i as f64).sin(), turn + 0.005);
        guess = guess.compose(&measured);
        let mut factors = FactorGraph::new();
        factors
            .add(BetweenFactor::new(x(i - 1), x(i), measured, noise.clone()))
            .unwrap();
        if i % 40 == 0 {
            // Back at a corner seen one lap ago.
            let back = path[(i - 40) as usize].between(&truth);
            factors
                .add(BetweenFactor::new(x(i - 40), x(i), back, noise.clone()))
                .unwrap();
        }
        let mut values = Values::new();
        values.insert(x(i), guess);
        steps.push((factors, values));
    }
    steps
}

/// All of `square_drive(poses)` as one graph and its initial values.
fn whole(poses: u64) -> (FactorGraph, Values) {
    let mut graph = FactorGraph::new();
    let mut values = Values::new();
    for (factors, v) in square_drive(poses) {
        graph.extend(factors);
        values.extend(v);
    }
    (graph, values)
}

#[test]
fn each_update_re_eliminates_only_the_top_and_back_substitutes_only_what_changed() {
    let steps = square_drive(200);
    let (graph, initial) = whole(200);
    let mut isam = Isam2::new(Isam2Params::default());
    let mut odometry_only = Vec::new();
    let mut closures = Vec::new();
    for (i, (factors, values)) in steps.into_iter().enumerate() {
        let closure = factors.len() > 1;
        let report = isam.update(factors, values).unwrap();
        let back_substituted = isam.update_delta();
        if closure {
            closures.push(report);
        } else if (i + 1) % 10 != 0 {
            odometry_only.push((report, back_substituted));
        }
    }
    // A pose appended by odometry touches only the newest cliques (relinearisation every
    // tenth update aside), and the wildfire stops well short of the whole tree.
    let typical = &odometry_only[odometry_only.len() / 2..];
    assert!(
        typical.iter().all(|(r, _)| r.reeliminated <= 4),
        "{:?}",
        typical
            .iter()
            .map(|(r, _)| r.reeliminated)
            .collect::<Vec<_>>()
    );
    // Nearly every odometry update back-substitutes only the newest cliques (the few after a
    // loop closure still carry its correction down the tree).
    let short = typical.iter().filter(|(_, b)| *b <= 4).count();
    assert!(
        short * 10 >= typical.len() * 9,
        "{:?}",
        typical.iter().map(|(_, b)| b).collect::<Vec<_>>()
    );
    // A loop closure re-eliminates the path back to the pose it closes on.
    assert!(closures.iter().any(|r| r.reeliminated >= 10));
    // And the estimate is the batch optimum's, to iSAM2's thresholds.
    assert_near_batch_optimum(&graph, &initial, &isam, 1e-2);
}

#[test]
fn relinearisation_thresholds_apply_per_variable_type() {
    let run = |threshold: f64| {
        let mut isam = Isam2::new(Isam2Params {
            relinearize_threshold: RelinearizationThresholds::all(0.0).with::<Pose2>(threshold),
            relinearize_skip: 1,
            ..Isam2Params::default()
        });
        square_drive(120)
            .into_iter()
            .map(|(f, v)| isam.update(f, v).unwrap().relinearized)
            .sum::<usize>()
    };
    assert_eq!(run(f64::INFINITY), 0, "poses never relinearised");
    assert!(
        run(0.01) > run(0.1),
        "a smaller threshold relinearises more"
    );
}

/// `H = Σ JᵀJ` of the graph linearised at `values`, dense.
fn information(graph: &FactorGraph, values: &Values) -> (DMatrix<f64>, Ordering) {
    let ordering = Ordering::from_values(values);
    let n = ordering.total_dim();
    let mut h = DMatrix::zeros(n, n);
    for lf in graph.linearize(values).unwrap() {
        for (a, &ka) in lf.keys.iter().enumerate() {
            for (b, &kb) in lf.keys.iter().enumerate() {
                let (oa, da) = ordering.get(ka).unwrap();
                let (ob, db) = ordering.get(kb).unwrap();
                let block = lf.jacobians[a].transpose() * &lf.jacobians[b];
                let mut view = h.view_mut((oa, ob), (da, db));
                view += block;
            }
        }
    }
    (h, ordering)
}

#[test]
fn marginal_covariances_match_the_inverse_of_the_information_matrix() {
    let steps = square_drive(90);
    let (graph, _) = whole(90);
    let mut isam = Isam2::new(Isam2Params::default());
    for (f, v) in steps {
        isam.update(f, v).unwrap();
    }
    // At convergence the step is zero, so the linearisation point is the estimate.
    for _ in 0..4 {
        isam.relinearize_all().unwrap();
    }
    let (h, ordering) = information(&graph, &isam.calculate_estimate());
    let covariance = h.try_inverse().unwrap();
    for i in [89, 88, 60, 0] {
        let (o, d) = ordering.get(x(i)).unwrap();
        let expected = covariance.view((o, o), (d, d)).into_owned();
        let ours = isam.marginal_covariance(x(i)).unwrap();
        let worst = (&ours - &expected).abs().max() / expected.abs().max();
        assert!(worst < 1e-6, "x{i}: {worst:e}\n{ours}\n{expected}");
    }
    // Jointly: the cross-covariance of two poses far apart in the tree, too.
    let joint = isam.joint_marginal_covariance(&[x(89), x(3)]).unwrap();
    let ((o89, d), (o3, _)) = (ordering.get(x(89)).unwrap(), ordering.get(x(3)).unwrap());
    let expected_cross = covariance.view((o89, o3), (d, d)).into_owned();
    let cross = joint.view((0, d), (d, d)).into_owned();
    let worst = (&cross - &expected_cross).abs().max() / expected_cross.abs().max();
    assert!(worst < 1e-6, "x89–x3: {worst:e}\n{cross}\n{expected_cross}");
    assert!(matches!(
        isam.marginal_covariance(x(1000)),
        Err(Isam2Error::UnknownVariable(_))
    ));
}

/// One between factor `a → b` measuring `dx` along x.
fn between(a: u64, b: u64, dx: f64) -> FactorGraph {
    let mut f = FactorGraph::new();
    let noise = NoiseModel::isotropic(3, 0.1).unwrap();
    f.add(BetweenFactor::new(
        x(a),
        x(b),
        Pose2::new(dx, 0.0, 0.0),
        noise,
    ))
    .unwrap();
    f
}

/// Values for poses `keys`, at `x0` along x.
fn poses(keys: &[u64], x0: f64) -> Values {
    let mut v = Values::new();
    for &k in keys {
        v.insert(x(k), Pose2::new(x0, 0.0, 0.0));
    }
    v
}

#[test]
fn bad_updates_are_refused_whole_and_the_smoother_goes_on() {
    let steps = square_drive(30);
    let mut isam = Isam2::new(Isam2Params::default());
    // The first update without a prior: nothing fixes the frame.
    assert!(matches!(
        isam.update(between(0, 1, 1.0), poses(&[0, 1], 0.0)),
        Err(Isam2Error::Indeterminate(_))
    ));
    assert!(isam.is_empty());
    for (i, (factors, values)) in steps.into_iter().enumerate() {
        if i == 29 {
            // The 30th update relinearises before it fails: all of that is undone too.
            let (before, covariance) = (
                isam.calculate_estimate(),
                isam.marginal_covariance(x(28)).unwrap(),
            );
            assert!(matches!(
                isam.update(between(27, 28, f64::NAN), Values::new()),
                Err(Isam2Error::NotFinite(_))
            ));
            assert_eq!(isam.calculate_estimate(), before);
            assert_eq!(isam.marginal_covariance(x(28)).unwrap(), covariance);
        }
        if i == 20 {
            // A factor on a pose that does not exist.
            let err = isam
                .update(between(3, 999, 1.0), Values::new())
                .unwrap_err();
            assert_eq!(err, Isam2Error::MissingValue(x(999)));
            assert_eq!(
                err.to_string(),
                "a factor names variable x999, which has no value"
            );
            // A value that is already a variable.
            assert_eq!(
                isam.update(between(4, 5, 1.0), poses(&[5], 0.0)),
                Err(Isam2Error::DuplicateVariable(x(5)))
            );
            // A NaN initial value.
            assert_eq!(
                isam.update(between(19, 500, 1.0), poses(&[500], f64::NAN)),
                Err(Isam2Error::NotFinite(x(500)))
            );
            // A NaN measurement, found when the factor is linearised.
            assert!(matches!(
                isam.update(between(18, 19, f64::NAN), Values::new()),
                Err(Isam2Error::NotFinite(_))
            ));
            // A new pose no factor touches.
            assert_eq!(
                isam.update(FactorGraph::new(), poses(&[600], 0.0)),
                Err(Isam2Error::Unconstrained(x(600)))
            );
            // Two new poses tied to each other but to nothing else.
            assert!(matches!(
                isam.update(between(700, 701, 1.0), poses(&[700, 701], 0.0)),
                Err(Isam2Error::Indeterminate(_))
            ));
            assert_eq!(isam.len(), 20);
        }
        isam.update(factors, values).unwrap();
    }
    // Every refusal left the smoother as it was: it reaches the optimum of the good updates.
    assert_eq!(isam.len(), 30);
    let (graph, initial) = whole(30);
    assert_near_batch_optimum(&graph, &initial, &isam, 1e-2);
}

/// An error whose Jacobian vanishes where one Gauss-Newton step from zero lands:
/// `[v.x − v.x³/3 − 1, v.y, v.z]` on a velocity (the step from 0 is 1, where `1 − v.x²` is 0).
struct FlatAtTheStep {
    keys: [Key; 1],
    noise: NoiseModel,
}

impl groundenc_smoother::factors::Factor for FlatAtTheStep {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn dim(&self) -> usize {
        3
    }
    fn noise(&self) -> &NoiseModel {
        &self.noise
    }
    fn evaluate(
        &self,
        values: &Values,
    ) -> Result<(nalgebra::DVector<f64>, Vec<DMatrix<f64>>), groundenc_smoother::factors::FactorError>
    {
        let Some(v) = values.get::<Vector3<f64>>(self.keys[0]) else {
            panic!("the test gives a velocity");
        };
        let error = nalgebra::DVector::from_vec(vec![v.x - v.x.powi(3) / 3.0 - 1.0, v.y, v.z]);
        let jacobian = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![
            1.0 - v.x * v.x,
            1.0,
            1.0,
        ]));
        Ok((error, vec![jacobian]))
    }
}

#[test]
fn a_relinearisation_that_leaves_the_system_indeterminate_is_skipped_not_fatal() {
    let v = Key::symbol('v', 0);
    let mut isam = Isam2::new(Isam2Params {
        relinearize_skip: 1,
        ..Isam2Params::default()
    });
    let mut graph = FactorGraph::new();
    graph
        .add(FlatAtTheStep {
            keys: [v],
            noise: NoiseModel::isotropic(3, 1.0).unwrap(),
        })
        .unwrap();
    let mut values = Values::new();
    values.insert(v, nalgebra::Vector3::zeros());
    let first = isam.update(graph, values).unwrap();
    assert!(!first.relinearization_skipped);
    // The step is 1 in x: relinearising there leaves x unconstrained.
    let second = isam.update(FactorGraph::new(), Values::new()).unwrap();
    assert!(second.relinearization_skipped);
    let Some(estimate) = isam.estimate::<Vector3<f64>>(v) else {
        panic!("a velocity");
    };
    assert!((estimate.x - 1.0).abs() < 1e-12, "{estimate}");
}

#[test]
fn a_removed_loop_closure_leaves_the_estimate_of_a_smoother_that_never_had_it() {
    let false_closure = || {
        BetweenFactor::new(
            x(5),
            x(30),
            Pose2::new(7.0, 0.0, 0.0),
            NoiseModel::diagonal(&[0.05, 0.05, 0.02]).unwrap(),
        )
    };
    let (mut with, mut without) = (
        Isam2::new(Isam2Params::default()),
        Isam2::new(Isam2Params::default()),
    );
    let mut false_id = None;
    let mut gap_while_in = 0.0_f64;
    let gap = |a: &Isam2, b: &Isam2| {
        let (a, b) = (a.calculate_best_estimate(), b.calculate_best_estimate());
        a.iter()
            .map(|(k, v)| match (v.downcast::<Pose2>(), b.get::<Pose2>(k)) {
                (Some(p), Some(q)) => (p.t - q.t).norm(),
                _ => panic!("poses"),
            })
            .fold(0.0, f64::max)
    };
    for (i, ((mut factors, values), (theirs, their_values))) in square_drive(120)
        .into_iter()
        .zip(square_drive(120))
        .enumerate()
    {
        if i == 60 {
            let n = factors.len() as u64;
            factors.add(false_closure()).unwrap();
            let report = with.update(factors, values).unwrap();
            false_id = Some(FactorId(report.first_factor.0 + n));
        } else {
            with.update(factors, values).unwrap();
        }
        without.update(theirs, their_values).unwrap();
        if i == 79 {
            gap_while_in = gap(&with, &without);
            with.remove_factors(&[false_id.unwrap()]).unwrap();
        }
    }
    for _ in 0..4 {
        with.relinearize_all().unwrap();
        without.relinearize_all().unwrap();
    }
    assert!(
        gap_while_in > 0.5,
        "the false closure moved the poses by {gap_while_in} m"
    );
    let after = gap(&with, &without);
    assert!(
        after < 1e-6,
        "{after} m from the smoother that never had it"
    );
    assert_eq!(with.factor_count(), without.factor_count());
    // Gone is gone; and removing the only prior would leave the drive free, so it is
    // refused and nothing changes.
    let false_id = false_id.unwrap();
    assert_eq!(
        with.remove_factors(&[false_id]),
        Err(Isam2Error::UnknownFactor(false_id))
    );
    let before = with.calculate_estimate();
    assert!(matches!(
        with.remove_factors(&[FactorId(0)]),
        Err(Isam2Error::Indeterminate(_))
    ));
    assert_eq!(with.calculate_estimate(), before);
    assert_eq!(with.factor_count(), without.factor_count());
}

#[test]
fn on_a_linear_chain_a_removal_is_exact_at_once() {
    // Between factors on 3-vectors are linear: one elimination is the optimum, so the
    // estimate straight after the removal must be the one without the factor.
    let v = |i: u64| Key::symbol('v', i);
    let noise = || NoiseModel::isotropic(3, 0.1).unwrap();
    let step = |i: u64, closure: bool| {
        let mut graph = FactorGraph::new();
        if i == 0 {
            graph
                .add(PriorFactor::new(v(0), nalgebra::Vector3::zeros(), noise()))
                .unwrap();
        } else {
            let z = nalgebra::Vector3::new(1.0, 0.1 * (i as f64).sin(), 0.0);
            graph
                .add(BetweenFactor::new(v(i - 1), v(i), z, noise()))
                .unwrap();
        }
        if closure {
            let wrong = nalgebra::Vector3::new(0.0, 5.0, 0.0);
            graph
                .add(BetweenFactor::new(v(2), v(i), wrong, noise()))
                .unwrap();
        }
        let mut values = Values::new();
        values.insert(v(i), nalgebra::Vector3::zeros());
        (graph, values)
    };
    let (mut with, mut without) = (
        Isam2::new(Isam2Params::default()),
        Isam2::new(Isam2Params::default()),
    );
    let mut wrong = FactorId(0);
    for i in 0..30 {
        let (graph, values) = step(i, i == 12);
        let n = graph.len() as u64;
        let report = with.update(graph, values).unwrap();
        if i == 12 {
            wrong = FactorId(report.first_factor.0 + n - 1);
        }
        let (graph, values) = step(i, false);
        without.update(graph, values).unwrap();
    }
    let gap = |a: &Isam2, b: &Isam2| {
        let (a, b) = (a.calculate_best_estimate(), b.calculate_best_estimate());
        a.iter()
            .map(
                |(k, x)| match (x.downcast::<Vector3<f64>>(), b.get::<Vector3<f64>>(k)) {
                    (Some(p), Some(q)) => (p - q).norm(),
                    _ => panic!("vectors"),
                },
            )
            .fold(0.0, f64::max)
    };
    assert!(gap(&with, &without) > 1.0);
    with.remove_factors(&[wrong]).unwrap();
    assert!(gap(&with, &without) < 1e-9, "{} off", gap(&with, &without));
}

#[test]
fn the_lazy_step_is_the_eager_one() {
    // With no wildfire threshold a back-substitution is exact, so bringing the step up to
    // date after every update, or only when asked at the end, gives the same estimate: the
    // relinearisation checks in between see the same step either way.
    let params = || Isam2Params {
        wildfire_threshold: 0.0,
        ..Isam2Params::default()
    };
    let (mut eager, mut lazy) = (Isam2::new(params()), Isam2::new(params()));
    let mut relinearized = 0;
    for ((factors, values), (same, again)) in square_drive(200).into_iter().zip(square_drive(200)) {
        relinearized += eager.update(factors, values).unwrap().relinearized;
        eager.update_delta();
        lazy.update(same, again).unwrap();
    }
    assert!(relinearized > 0, "the drive relinearises");
    assert!(
        lazy.update_delta() > 0,
        "the lazy smoother still owed its step"
    );
    let (a, b) = (eager.calculate_estimate(), lazy.calculate_estimate());
    for (key, value) in a.iter() {
        assert!(b.get_dyn(key).is_some_and(|v| v.eq_dyn(value)), "{key:?}");
    }
}
