//! A variable of the user's own type, one new type and nothing else: a wheel's scale, a
//! positive number under multiplication, estimated by the batch solver, iSAM2 and a
//! marginalisation with the library's own factors.

use groundenc_smoother::factors::{BetweenFactor, Factor, FactorError, PriorFactor};
use groundenc_smoother::isam2::{Isam2, Isam2Params, RelinearizationThresholds};
use groundenc_smoother::noise::NoiseModel;
use groundenc_smoother::optimizers::{optimize, Method, StoppingRule};
use groundenc_smoother::{FactorGraph, Key, Pose2, Values, Variable};
use nalgebra::{Matrix1, Vector1};

/// A wheel's scale: distance travelled over distance counted. A group under multiplication
/// whose tangent is the log scale, so that 2× and 0.5× are equally far from 1.
#[derive(Debug, Clone, Copy, PartialEq)]
struct WheelScale(f64);

impl Variable for WheelScale {
    const DIM: usize = 1;
    const NAME: &'static str = "WheelScale";
    type Tangent = Vector1<f64>;
    type TangentMap = Matrix1<f64>;
    fn compose(&self, other: &Self) -> Self {
        WheelScale(self.0 * other.0)
    }
    fn inverse(&self) -> Self {
        WheelScale(1.0 / self.0)
    }
    fn exp(xi: &Vector1<f64>) -> Self {
        WheelScale(xi.x.exp())
    }
    fn log(&self) -> Vector1<f64> {
        Vector1::new(self.0.ln())
    }
    fn adjoint(&self) -> Matrix1<f64> {
        Matrix1::identity()
    }
    fn right_jacobian_inverse(_: &Vector1<f64>) -> Matrix1<f64> {
        Matrix1::identity()
    }
    fn is_finite(&self) -> bool {
        self.0.is_finite()
    }
}

fn s(i: u64) -> Key {
    Key::symbol('s', i)
}

/// Two days' calibrations of the scale (1.02 and 1.05, 1 % each in log) and a tight claim
/// that it did not change between them: both are their geometric mean.
fn calibrations() -> (FactorGraph, Values, f64) {
    let mut graph = FactorGraph::new();
    let day = NoiseModel::isotropic(1, 0.01).unwrap();
    graph
        .add(PriorFactor::new(s(0), WheelScale(1.02), day.clone()))
        .unwrap();
    graph
        .add(PriorFactor::new(s(1), WheelScale(1.05), day))
        .unwrap();
    let unchanged = NoiseModel::isotropic(1, 1e-4).unwrap();
    graph
        .add(BetweenFactor::new(s(0), s(1), WheelScale(1.0), unchanged))
        .unwrap();
    let mut values = Values::new();
    values.insert(s(0), WheelScale(1.0));
    values.insert(s(1), WheelScale(1.0));
    // The claim's information is 10⁴ times a day's: the two differ by a 20 001st of it.
    let mean = (1.02_f64 * 1.05).sqrt();
    (graph, values, mean)
}

#[test]
fn a_variable_of_its_own_type_is_kept_and_read_back_by_type() {
    let mut values = Values::new();
    values.insert(s(0), WheelScale(1.03));
    assert_eq!(values.get::<WheelScale>(s(0)), Some(&WheelScale(1.03)));
    assert_eq!(
        values.get::<Pose2>(s(0)),
        None,
        "another type reads as none"
    );
    let any = values.get_dyn(s(0)).unwrap();
    assert_eq!((any.dim(), any.kind()), (1, "WheelScale"));
    let moved = any.retract_dyn(&[0.5_f64.ln()]);
    assert!((moved.downcast::<WheelScale>().unwrap().0 - 0.515).abs() < 1e-12);
    let on_a_pose = PriorFactor::new(s(0), Pose2::identity(), NoiseModel::unit(3));
    assert_eq!(
        on_a_pose.error(&values),
        Err(FactorError::WrongType {
            key: s(0),
            found: "WheelScale",
            expected: "Pose2",
        })
    );
}

#[test]
fn values_of_several_types_merge_and_compare_by_type_and_value() {
    let mut a = Values::new();
    a.insert(s(0), WheelScale(1.0));
    let mut b = Values::new();
    b.insert(s(0), WheelScale(2.0));
    b.insert(s(1), Pose2::identity());
    a.extend(b);
    assert_eq!(a.len(), 2);
    assert_eq!(
        a.get::<WheelScale>(s(0)),
        Some(&WheelScale(2.0)),
        "extend replaces"
    );
    let mut same = Values::new();
    same.insert(s(0), WheelScale(2.0));
    same.insert(s(1), Pose2::identity());
    assert_eq!(a, same);
    same.insert(s(0), Pose2::identity());
    assert_ne!(a, same, "another type is another value");
}

#[test]
fn a_threshold_given_twice_to_one_type_is_the_second() {
    let thresholds = RelinearizationThresholds::all(0.1)
        .with::<WheelScale>(0.5)
        .with::<WheelScale>(0.2);
    assert_eq!(thresholds.of(&WheelScale(1.0)), 0.2);
    let other_order = RelinearizationThresholds::all(0.1)
        .with::<Pose2>(0.3)
        .with::<WheelScale>(0.2);
    let given_first = RelinearizationThresholds::all(0.1)
        .with::<WheelScale>(0.2)
        .with::<Pose2>(0.3);
    assert_eq!(other_order, given_first);
}

#[test]
fn the_batch_solver_and_isam2_estimate_it_with_the_librarys_factors() {
    let (graph, values, mean) = calibrations();
    let batch = optimize(
        &graph,
        &values,
        Method::GaussNewton,
        StoppingRule::default(),
    )
    .unwrap();
    let thresholds = RelinearizationThresholds::all(0.1).with::<WheelScale>(1e-6);
    assert_eq!(thresholds.of(&WheelScale(1.0)), 1e-6);
    assert_eq!(thresholds.of(&Pose2::identity()), 0.1);
    let mut isam = Isam2::new(Isam2Params {
        relinearize_threshold: thresholds,
        relinearize_skip: 1,
        ..Isam2Params::default()
    });
    isam.update(graph, values).unwrap();
    for _ in 0..3 {
        isam.update(FactorGraph::new(), Values::new()).unwrap();
    }
    assert_eq!(isam.estimate::<Pose2>(s(0)), None, "asked as another type");
    let any = isam.estimate_dyn(s(0)).unwrap();
    assert_eq!(
        any.downcast::<WheelScale>(),
        isam.estimate::<WheelScale>(s(0)).as_ref()
    );
    for i in 0..2 {
        let ours = batch.values.get::<WheelScale>(s(i)).unwrap().0;
        let incremental = isam.estimate::<WheelScale>(s(i)).unwrap().0;
        assert!((ours - mean).abs() < 1e-5, "batch s{i}: {ours} vs {mean}");
        assert!(
            (incremental - ours).abs() < 1e-9,
            "iSAM2 s{i}: {incremental}"
        );
    }
}

#[test]
fn marginalising_it_leaves_what_remains_where_it_was() {
    let (graph, values, _) = calibrations();
    let mut isam = Isam2::new(Isam2Params::default());
    isam.update(graph, values).unwrap();
    isam.relinearize_all().unwrap();
    let before = isam.estimate::<WheelScale>(s(1)).unwrap();
    let sigma_before = isam.marginal_covariance(s(1)).unwrap()[(0, 0)].sqrt();
    isam.marginalize(&[s(0)]).unwrap();
    assert_eq!(isam.len(), 1);
    let after = isam.estimate::<WheelScale>(s(1)).unwrap();
    let sigma_after = isam.marginal_covariance(s(1)).unwrap()[(0, 0)].sqrt();
    assert!(
        (after.0 - before.0).abs() < 1e-12,
        "{after:?} vs {before:?}"
    );
    assert!((sigma_after - sigma_before).abs() < 1e-12);
    // Both days' information is still there: a 1 % calibration each, so 0.71 % together.
    assert!(
        (sigma_after - 0.01 / 2.0_f64.sqrt()).abs() < 1e-5,
        "{sigma_after}"
    );
}
