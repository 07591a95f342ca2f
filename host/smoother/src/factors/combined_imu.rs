//! Combined IMU: `e = (log(X_j⁻¹ · X_i · D(X_i, v_i, b_i)), b_i − b_j)`, GTSAM's
//! `CombinedImuFactor` in `Logmap` mode, with its noise from the preintegration.

use nalgebra::{DMatrix, DVector, SMatrix, Vector3};

use super::{value_of, Factor, FactorError};
use crate::imu::{ImuBias, Matrix9, NavState, PreintegratedCombinedMeasurements};
use crate::noise::{NoiseError, NoiseModel};
use crate::values::{Key, Values};
use crate::variables::{so3, Pose3};

/// Preintegrated IMU samples between pose, velocity and bias at `i` and at `j`.
pub struct CombinedImuFactor {
    // pose_i, vel_i, pose_j, vel_j, bias_i, bias_j
    keys: [Key; 6],
    preintegrated: PreintegratedCombinedMeasurements,
    noise: NoiseModel,
}

fn nav(pose: &Pose3, v: Vector3<f64>) -> NavState {
    NavState {
        rot: pose.rot.to_rotation_matrix(),
        p: pose.t,
        v,
    }
}

fn dmatrix<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> DMatrix<f64> {
    DMatrix::from_column_slice(R, C, m.as_slice())
}

impl CombinedImuFactor {
    /// The factor between `(pose_i, vel_i, bias_i)` and `(pose_j, vel_j, bias_j)`.
    pub fn new(
        [pose_i, vel_i, pose_j, vel_j, bias_i, bias_j]: [Key; 6],
        preintegrated: PreintegratedCombinedMeasurements,
    ) -> Result<Self, NoiseError> {
        let covariance = preintegrated.residual_covariance();
        let noise = NoiseModel::from_covariance(dmatrix(&covariance))?;
        Ok(Self {
            keys: [pose_i, vel_i, pose_j, vel_j, bias_i, bias_j],
            preintegrated,
            noise,
        })
    }
}

impl Factor for CombinedImuFactor {
    fn keys(&self) -> &[Key] {
        &self.keys
    }

    fn dim(&self) -> usize {
        15
    }

    fn noise(&self) -> &NoiseModel {
        &self.noise
    }

    fn body_velocities(&self) -> Vec<(Key, Key)> {
        let [pose_i, vel_i, pose_j, vel_j, _, _] = self.keys;
        vec![(vel_i, pose_i), (vel_j, pose_j)]
    }

    fn evaluate(&self, values: &Values) -> Result<(DVector<f64>, Vec<DMatrix<f64>>), FactorError> {
        let [ki, kvi, kj, kvj, kbi, kbj] = self.keys;
        let (xi, xj): (Pose3, Pose3) = (value_of(values, ki)?, value_of(values, kj)?);
        let (vi, vj): (Vector3<f64>, Vector3<f64>) =
            (value_of(values, kvi)?, value_of(values, kvj)?);
        let (ni, nj) = (nav(&xi, vi), nav(&xj, vj));
        let (bi, bj): (ImuBias, ImuBias) = (value_of(values, kbi)?, value_of(values, kbj)?);
        let pim = &self.preintegrated;
        let d = pim.delta_state(&ni, &bi);
        let error_state = nj.inverse().compose(&ni.compose(&d));
        let e9 = error_state.log();
        let jr_inv = NavState::right_jacobian_inverse(&e9);

        // j: right perturbations of X_j move the error by -Jr⁻¹ Ad(E⁻¹); a nav-frame velocity
        // step δv is the body-frame step R_jᵀ δv.
        let d_nj = -jr_inv * error_state.inverse().adjoint();
        let rj_t = nj.rot.transpose().into_inner();
        // i: through the prediction X_i · D, whose right perturbation is Ad(D⁻¹) ξ_i plus
        // the change of D's position and velocity with R_i and v_i.
        let ad_d_inv = d.inverse().adjoint();
        let rd_t = d.rot.transpose().into_inner();
        let ri_t = ni.rot.transpose().into_inner();
        let (t, g) = (pim.delta_t(), pim.params().gravity_n);
        let c_p = t * (ri_t * ni.v) + 0.5 * t * t * (ri_t * g);
        let c_v = t * (ri_t * g);
        let mut pred_h_pose_i = SMatrix::<f64, 9, 6>::from(ad_d_inv.fixed_view::<9, 6>(0, 0));
        let mut block = pred_h_pose_i.fixed_view_mut::<3, 3>(3, 0);
        block += rd_t * so3::hat(&c_p);
        let mut block = pred_h_pose_i.fixed_view_mut::<3, 3>(6, 0);
        block += rd_t * so3::hat(&c_v);
        let mut pred_h_vel_i = SMatrix::<f64, 9, 3>::from(ad_d_inv.fixed_view::<9, 3>(0, 6) * ri_t);
        let mut block = pred_h_vel_i.fixed_view_mut::<3, 3>(3, 0);
        block += rd_t * t * ri_t;
        // Biases move ζ; ζ's rotation, position and velocity move D on the right.
        let (h_acc, h_gyro) = pim.bias_jacobians();
        let d_theta = pim
            .bias_corrected_delta(&bi)
            .fixed_rows::<3>(0)
            .into_owned();
        let mut zeta_to_d = Matrix9::zeros();
        zeta_to_d
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&so3::right_jacobian(&d_theta));
        zeta_to_d.fixed_view_mut::<3, 3>(3, 3).copy_from(&rd_t);
        zeta_to_d.fixed_view_mut::<3, 3>(6, 6).copy_from(&rd_t);
        let mut pred_h_bias_i = SMatrix::<f64, 9, 6>::zeros();
        pred_h_bias_i
            .fixed_view_mut::<9, 3>(0, 0)
            .copy_from(&(zeta_to_d * h_acc));
        pred_h_bias_i
            .fixed_view_mut::<9, 3>(0, 3)
            .copy_from(&(zeta_to_d * h_gyro));

        let stack = |nav_rows: DMatrix<f64>, bias_rows: Option<f64>| {
            let cols = nav_rows.ncols();
            let mut j = DMatrix::zeros(15, cols);
            j.view_mut((0, 0), (9, cols)).copy_from(&nav_rows);
            if let Some(sign) = bias_rows {
                j.view_mut((9, 0), (6, 6))
                    .copy_from(&(DMatrix::identity(6, 6) * sign));
            }
            j
        };
        let jacobians = vec![
            stack(dmatrix(&(jr_inv * pred_h_pose_i)), None),
            stack(dmatrix(&(jr_inv * pred_h_vel_i)), None),
            stack(dmatrix(&d_nj.fixed_view::<9, 6>(0, 0).into_owned()), None),
            stack(dmatrix(&(d_nj.fixed_view::<9, 3>(0, 6) * rj_t)), None),
            stack(dmatrix(&(jr_inv * pred_h_bias_i)), Some(1.0)),
            stack(DMatrix::zeros(9, 6), Some(-1.0)),
        ];
        let mut e = DVector::zeros(15);
        e.rows_mut(0, 9).copy_from(&e9);
        e.rows_mut(9, 3).copy_from(&(bi.accel - bj.accel));
        e.rows_mut(12, 3).copy_from(&(bi.gyro - bj.gyro));
        Ok((e, jacobians))
    }
}
