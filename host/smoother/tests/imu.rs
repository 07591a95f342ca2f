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
