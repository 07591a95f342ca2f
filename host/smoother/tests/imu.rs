//! IMU preintegration and the combined IMU factor's error against GTSAM 4.3.0's golden values
//! (`../shared/data/imu/gtsam-combined-imu-reference.json`, default backend, Logmap mode).

use groundenc_smoother::imu::{
    ImuBias, ImuError, NavState, PreintegratedCombinedMeasurements, PreintegrationParams,
};
use nalgebra::{Rotation3, SMatrix, Vector3};
use serde_json::Value;

fn golden() -> Value {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/imu/gtsam-combined-imu-reference.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn vec3(v: &Value) -> Vector3<f64> {
    Vector3::new(
        v[0].as_f64().unwrap(),
        v[1].as_f64().unwrap(),
        v[2].as_f64().unwrap(),
    )
}

fn mat<const N: usize>(v: &Value) -> SMatrix<f64, N, N> {
    SMatrix::from_fn(|i, j| v[i][j].as_f64().unwrap())
}

fn state(v: &Value) -> NavState {
    NavState {
        rot: Rotation3::from_matrix_unchecked(mat::<3>(&v["R"])),
        p: vec3(&v["p"]),
        v: vec3(&v["v"]),
    }
}

fn bias(acc: &Value, gyro: &Value) -> ImuBias {
    ImuBias {
        accel: vec3(acc),
        gyro: vec3(gyro),
    }
}

fn integrated(g: &Value) -> PreintegratedCombinedMeasurements {
    let p = &g["params"];
    let s = |k: &str| p[k].as_f64().unwrap();
    let params = PreintegrationParams::z_up(9.81).with_sigmas(
        s("acc_sigma"),
        s("gyro_sigma"),
        s("int_sigma"),
        s("bias_acc_rw_sigma"),
        s("bias_gyro_rw_sigma"),
    );
    let b = bias(&g["bias_acc"], &g["bias_gyro"]);
    let mut pim = PreintegratedCombinedMeasurements::new(params, b);
    let accel = vec3(&g["specific_force_true"]) + b.accel;
    let gyro = vec3(&g["omega_true"]) + b.gyro;
    for _ in 0..g["n"].as_u64().unwrap() {
        pim.integrate(accel, gyro, g["dt"].as_f64().unwrap())
            .unwrap();
    }
    pim
}

fn assert_matrix_close<const N: usize>(
    ours: &SMatrix<f64, N, N>,
    gtsam: &SMatrix<f64, N, N>,
    what: &str,
) {
    let scale = gtsam.abs().max();
    let diff = (ours - gtsam).abs().max();
    assert!(
        diff <= 1e-9 * scale,
        "{what}: max difference {diff:e} of {scale:e}"
    );
}

#[test]
fn preintegrated_deltas_match_gtsam() {
    let g = golden();
    let pim = integrated(&g);
    assert!((pim.delta_t() - g["deltaTij"].as_f64().unwrap()).abs() < 1e-12);
    let log = pim.delta_rotation().scaled_axis();
    assert!((log - vec3(&g["deltaRij_logmap"])).norm() < 1e-12);
    assert_matrix_close(
        &pim.delta_rotation().into_inner(),
        &mat::<3>(&g["deltaRij_matrix"]),
        "ΔR",
    );
    assert!((pim.delta_position() - vec3(&g["deltaPij"])).norm() < 1e-12);
    assert!((pim.delta_velocity() - vec3(&g["deltaVij"])).norm() < 1e-12);
}

#[test]
fn the_15x15_covariances_match_gtsam() {
    let g = golden();
    let pim = integrated(&g);
    assert_matrix_close(
        pim.covariance(),
        &mat::<15>(&g["preintMeasCov_15x15"]),
        "preintMeasCov",
    );
    assert_matrix_close(
        &pim.residual_covariance(),
        &mat::<15>(&g["residualCovariance_15x15"]),
        "residualCovariance",
    );
}

#[test]
fn prediction_matches_gtsam_with_the_same_and_a_perturbed_bias() {
    let g = golden();
    let pim = integrated(&g);
    let si = state(&g["state_i"]);
    for (b, expected) in [
        (
            bias(&g["bias_acc"], &g["bias_gyro"]),
            &g["predict_same_bias"],
        ),
        (
            bias(&g["bias_perturbed"]["acc"], &g["bias_perturbed"]["gyro"]),
            &g["predict_perturbed_bias_first_order"],
        ),
    ] {
        let got = pim.predict(&si, &b);
        let want = state(expected);
        assert!((got.rot.into_inner() - want.rot.into_inner()).abs().max() < 1e-12);
        assert!((got.p - want.p).norm() < 1e-12 && (got.v - want.v).norm() < 1e-12);
    }
}

#[test]
fn the_combined_factor_error_matches_gtsams_logmap_mode() {
    let g = golden();
    let pim = integrated(&g);
    let reference = &g["factor"]["Logmap"];
    let si = state(&g["state_i"]);
    let bi = bias(&g["bias_acc"], &g["bias_gyro"]);
    let predicted = pim.predict(&si, &bi);
    assert!(pim.combined_error(&si, &bi, &predicted, &bi).norm() < 1e-12);
    let pj = &g["perturbed_j"];
    let sj = state(pj);
    let bj = bias(&pj["bias_acc"], &pj["bias_gyro"]);
    let e = pim.combined_error(&si, &bi, &sj, &bj);
    for (k, want) in reference["unwhitened_at_perturbed"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
    {
        assert!(
            (e[k] - want.as_f64().unwrap()).abs() < 1e-12,
            "component {k}: {} vs {want}",
            e[k]
        );
    }
    let information = pim.residual_covariance().try_inverse().unwrap();
    let error = 0.5 * (e.transpose() * information * e)[(0, 0)];
    let want = reference["error_at_perturbed"].as_f64().unwrap();
    assert!((error - want).abs() < 1e-6 * want, "{error} vs {want}");
}

#[test]
fn bad_samples_are_refused_and_change_nothing() {
    let g = golden();
    let mut pim = integrated(&g);
    let before = pim.delta_position();
    let z = Vector3::zeros();
    assert_eq!(pim.integrate(z, z, 0.0), Err(ImuError::BadTimeStep(0.0)));
    assert!(matches!(
        pim.integrate(Vector3::new(f64::NAN, 0.0, 0.0), z, 0.01),
        Err(ImuError::NotFinite { .. })
    ));
    assert_eq!(pim.delta_position(), before);
}

/// Four held samples at 400 Hz of a cart braking as it turns and rolls (at 1 rad/s, across
/// gravity): (accel, gyro).
fn braking_in_a_turn() -> Vec<(Vector3<f64>, Vector3<f64>)> {
    (0..4)
        .map(|k| {
            let k = f64::from(k);
            (
                Vector3::new(-2.0 + 1.5 * k, 0.4 * k, 9.81 - 0.2 * k),
                Vector3::new(1.0 - 0.2 * k, 0.1, 0.8 + 0.3 * k),
            )
        })
        .collect()
}

fn held(samples: &[(Vector3<f64>, Vector3<f64>)], dt: f64) -> PreintegratedCombinedMeasurements {
    let mut pim = PreintegratedCombinedMeasurements::new(
        PreintegrationParams::z_up(9.81),
        ImuBias {
            accel: Vector3::zeros(),
            gyro: Vector3::zeros(),
        },
    );
    for &(accel, gyro) in samples {
        pim.integrate_held(accel, gyro, dt).unwrap();
    }
    pim
}

/// The largest difference of two preintegrations' Δθ (rad), Δv (m/s) and Δp (m).
fn deltas_apart(
    a: &PreintegratedCombinedMeasurements,
    b: &PreintegratedCombinedMeasurements,
) -> [f64; 3] {
    [
        (a.delta_rotation().inverse() * b.delta_rotation()).angle(),
        (a.delta_velocity() - b.delta_velocity()).amax(),
        (a.delta_position() - b.delta_position()).amax(),
    ]
}

#[test]
fn a_held_sample_split_in_steps_integrates_as_one_to_second_order() {
    let (dt, samples) = (0.0025, braking_in_a_turn());
    let whole = held(&samples, dt);
    let split: Vec<_> = samples.iter().flat_map(|&s| [s; 5]).collect();
    let apart = deltas_apart(&whole, &held(&split, dt / 5.0));
    // GTSAM's first-order step, split so, moves Δv by the turn within each sample.
    let mut first_order = held(&[], dt);
    for &(accel, gyro) in &split {
        first_order.integrate(accel, gyro, dt / 5.0).unwrap();
    }
    let first_order_apart = deltas_apart(&whole, &first_order);
    assert!(
        apart[1] < first_order_apart[1] / 20.0,
        "{apart:?} vs {first_order_apart:?}"
    );
    assert!(apart.iter().all(|&d| d < 1e-6), "{apart:?}");
}

#[test]
fn an_increment_through_its_held_halves_integrates_as_its_samples() {
    use groundenc_smoother::imu::held_halves_of_increment;
    let (dt, samples) = (0.0025, braking_in_a_turn());
    let truth = held(&samples, dt);
    let (theta, v, p) = (
        truth.delta_rotation().scaled_axis(),
        truth.delta_velocity(),
        truth.delta_position(),
    );
    let interval_s = 4.0 * dt;
    let halves = held(
        &held_halves_of_increment(theta, v, p, interval_s),
        interval_s / 2.0,
    );
    let apart = deltas_apart(&truth, &halves);
    // One held mean rate puts the braking at the interval's middle (Δp is off) and turns
    // its Δv, already sculling-corrected, once more.
    let mean = held(&[(v / interval_s, theta / interval_s)], interval_s);
    let mean_apart = deltas_apart(&truth, &mean);
    assert!(mean_apart[2] > 1e-5, "{mean_apart:?}");
    assert!(
        apart[1] < mean_apart[1] / 20.0,
        "{apart:?} vs {mean_apart:?}"
    );
    assert!(
        apart[2] < mean_apart[2] / 200.0,
        "{apart:?} vs {mean_apart:?}"
    );
    // What is left is third order in the turn over the interval (Δp's turn term counted
    // twice was 1.2e-6 m here).
    assert!(apart[0] < 1e-12, "{apart:?}");
    assert!(apart[1] < 3e-6 && apart[2] < 1e-7, "{apart:?}");
}

use groundenc_smoother::factors::{CombinedImuFactor, Factor, InformationForm, PriorFactor};
use groundenc_smoother::isam2::{Isam2, Isam2Params};
use groundenc_smoother::noise::NoiseModel;
use groundenc_smoother::optimizers::{optimize, Method, StoppingRule};
use groundenc_smoother::{FactorGraph, Key, Pose3, Values};
use nalgebra::{DMatrix, UnitQuaternion};

fn pose(s: &NavState) -> Pose3 {
    Pose3::new(UnitQuaternion::from_rotation_matrix(&s.rot), s.p)
}

const KEYS: [Key; 6] = [Key(0), Key(1), Key(2), Key(3), Key(4), Key(5)];

/// Values at the golden perturbed state j.
fn perturbed_values(g: &Value) -> Values {
    let (si, pj) = (state(&g["state_i"]), &g["perturbed_j"]);
    let sj = state(pj);
    let mut values = Values::new();
    values.insert(KEYS[0], pose(&si));
    values.insert(KEYS[1], si.v);
    values.insert(KEYS[2], pose(&sj));
    values.insert(KEYS[3], sj.v);
    values.insert(KEYS[4], bias(&g["bias_acc"], &g["bias_gyro"]));
    values.insert(KEYS[5], bias(&pj["bias_acc"], &pj["bias_gyro"]));
    values
}

#[test]
fn the_combined_imu_factor_gives_gtsams_error() {
    let g = golden();
    let factor = CombinedImuFactor::new(KEYS, integrated(&g)).unwrap();
    let values = perturbed_values(&g);
    let want = g["factor"]["Logmap"]["error_at_perturbed"]
        .as_f64()
        .unwrap();
    let got = factor.error(&values).unwrap();
    assert!((got - want).abs() < 1e-6 * want, "{got} vs {want}");
}

#[test]
fn the_combined_imu_factor_jacobians_match_numerical_differentiation() {
    let g = golden();
    let factor = CombinedImuFactor::new(KEYS, integrated(&g)).unwrap();
    let values = perturbed_values(&g);
    let (_, analytic) = factor.evaluate(&values).unwrap();
    let h = 1e-6;
    for (k, key) in KEYS.iter().enumerate() {
        let x = values.get_dyn(*key).unwrap();
        let mut numeric = DMatrix::zeros(15, x.dim());
        for c in 0..x.dim() {
            let mut d = vec![0.0; x.dim()];
            let mut side = |s: f64| {
                d[c] = s * h;
                let mut v = values.clone();
                v.insert_dyn(*key, x.retract_dyn(&d));
                factor.evaluate(&v).unwrap().0
            };
            let diff = side(1.0) - side(-1.0);
            numeric.set_column(c, &(diff / (2.0 * h)));
        }
        let worst = (&analytic[k] - &numeric).abs().max();
        assert!(
            worst < 1e-5,
            "variable {k}: {worst:e}\n{}\n{numeric}",
            analytic[k]
        );
    }
}

#[test]
fn the_combined_imu_factors_information_form_is_its_dynamic_linearisations() {
    let g = golden();
    let factor = CombinedImuFactor::new(KEYS, integrated(&g)).unwrap();
    let values = perturbed_values(&g);
    let ours = factor.linearize_information(&values).unwrap();
    let dynamic = InformationForm::from_linear(&factor.linearize(&values).unwrap()).unwrap();
    assert_eq!(ours.offsets, vec![0, 6, 9, 15, 18, 24, 30]);
    assert_eq!(ours.offsets, dynamic.offsets);
    let pairs = ours.information.iter().chain(&ours.linear);
    for (a, b) in pairs.zip(dynamic.information.iter().chain(&dynamic.linear)) {
        assert!((a - b).abs() <= 1e-9 * (1.0 + b.abs()), "{a} vs {b}");
    }
}

/// Priors on state i and bias i, and the IMU factor to state j; with the predicted state j.
fn imu_problem() -> (FactorGraph, FactorGraph, Values, NavState) {
    let g = golden();
    let pim = integrated(&g);
    let si = state(&g["state_i"]);
    let bi = bias(&g["bias_acc"], &g["bias_gyro"]);
    let predicted = pim.predict(&si, &bi);
    let mut priors = FactorGraph::new();
    priors
        .add(PriorFactor::new(
            KEYS[0],
            pose(&si),
            NoiseModel::isotropic(6, 1e-3).unwrap(),
        ))
        .unwrap();
    priors
        .add(PriorFactor::new(
            KEYS[1],
            si.v,
            NoiseModel::isotropic(3, 1e-3).unwrap(),
        ))
        .unwrap();
    priors
        .add(PriorFactor::new(
            KEYS[4],
            bi,
            NoiseModel::isotropic(6, 1e-3).unwrap(),
        ))
        .unwrap();
    let mut imu = FactorGraph::new();
    imu.add(CombinedImuFactor::new(KEYS, pim).unwrap()).unwrap();
    let mut values = perturbed_values(&g);
    values.insert(KEYS[5], bi);
    (priors, imu, values, predicted)
}

/// State j of `values` is the predicted one.
fn assert_state_j(values: &Values, predicted: &NavState) {
    let Some(xj) = values.get::<Pose3>(KEYS[2]) else {
        panic!("pose j")
    };
    assert!(
        (xj.t - predicted.p).norm() < 1e-6,
        "{} vs {}",
        xj.t,
        predicted.p
    );
    let Some(vj) = values.get::<Vector3<f64>>(KEYS[3]) else {
        panic!("velocity j")
    };
    assert!((vj - predicted.v).norm() < 1e-6);
}

#[test]
fn an_imu_factor_and_priors_on_state_i_recover_the_predicted_state_j() {
    let (mut graph, imu, values, predicted) = imu_problem();
    graph.extend(imu);
    let s = optimize(
        &graph,
        &values,
        Method::GaussNewton,
        StoppingRule::default(),
    )
    .unwrap();
    assert_state_j(&s.values, &predicted);
    assert!(s.final_error < 1e-9);
}

#[test]
fn isam2_estimates_poses_velocities_and_biases_step_by_step() {
    let (priors, imu, values, predicted) = imu_problem();
    let mut isam = Isam2::new(Isam2Params::default());
    // State i first, as the rig would add it; then the IMU factor brings state j.
    let (mut first, mut second) = (Values::new(), Values::new());
    for (key, value) in values.iter() {
        let target = if [KEYS[0], KEYS[1], KEYS[4]].contains(&key) {
            &mut first
        } else {
            &mut second
        };
        target.insert_dyn(key, value.clone_dyn());
    }
    isam.update(priors, first).unwrap();
    isam.update(imu, second).unwrap();
    for _ in 0..3 {
        isam.relinearize_all().unwrap();
    }
    assert_state_j(&isam.calculate_estimate(), &predicted);
    // The pose's marginal is 6 × 6, in GTSAM's (rotation, translation) order, and tighter
    // at state i, which has a prior, than at state j.
    let (ci, cj) = (
        isam.marginal_covariance(KEYS[0]).unwrap(),
        isam.marginal_covariance(KEYS[2]).unwrap(),
    );
    assert_eq!(cj.shape(), (6, 6));
    assert!(cj.trace() > ci.trace());
}
