//! Combined IMU: `e = (log(X_j⁻¹ · X_i · D(X_i, v_i, b_i)), b_i − b_j)`, GTSAM's
//! `CombinedImuFactor` in `Logmap` mode, with its noise from the preintegration.

use nalgebra::{DMatrix, DVector, SMatrix, SVector, Vector3};

use super::{raw_information, value_of, Dense, Factor, FactorError, InformationForm};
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
        let (e, (j0, j1, j2, j3, j4, j5)) = self.fixed(values)?;
        let jacobians = vec![
            j0.dynamic(),
            j1.dynamic(),
            j2.dynamic(),
            j3.dynamic(),
            j4.dynamic(),
            j5.dynamic(),
        ];
        Ok((e.dynamic_vector(), jacobians))
    }

    fn linearize_information(&self, values: &Values) -> Result<InformationForm, FactorError> {
        let (e, (mut j0, mut j1, mut j2, mut j3, mut j4, mut j5)) = self.fixed(values)?;
        let jacobians = &mut [
            j0.entries_mut(),
            j1.entries_mut(),
            j2.entries_mut(),
            j3.entries_mut(),
            j4.entries_mut(),
            j5.entries_mut(),
        ];
        raw_information(&self.keys, e, jacobians, &self.noise)
    }
}

/// A Jacobian of the 15-dimensional error in a pose or a bias.
type Rows6 = SMatrix<f64, 15, 6>;
/// A Jacobian of the 15-dimensional error in a velocity.
type Rows3 = SMatrix<f64, 15, 3>;
/// The Jacobians in the keys' order.
type Jacobians = (Rows6, Rows3, Rows6, Rows3, Rows6, Rows6);

/// The 15 rows of a Jacobian from its 9 navigation rows and `sign · I` in the bias rows
/// (`sign` 0 but for a bias).
fn stacked<const C: usize>(nav_rows: SMatrix<f64, 9, C>, bias_sign: f64) -> SMatrix<f64, 15, C> {
    debug_assert!(bias_sign == 0.0 || C == 6, "a bias block is 6 wide");
    let mut j = SMatrix::<f64, 15, C>::zeros();
    j.fixed_rows_mut::<9>(0).copy_from(&nav_rows);
    for k in 0..C.min(6) {
        j[(9 + k, k)] = bias_sign;
    }
    j
}

impl CombinedImuFactor {
    /// The error and its Jacobians (in the keys' order), at their fixed size.
    fn fixed(&self, values: &Values) -> Result<(SVector<f64, 15>, Jacobians), FactorError> {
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

        let jacobians = (
            stacked(jr_inv * pred_h_pose_i, 0.0),
            stacked(jr_inv * pred_h_vel_i, 0.0),
            stacked(d_nj.fixed_view::<9, 6>(0, 0).into_owned(), 0.0),
            stacked(d_nj.fixed_view::<9, 3>(0, 6) * rj_t, 0.0),
            stacked(jr_inv * pred_h_bias_i, 1.0),
            stacked(SMatrix::<f64, 9, 6>::zeros(), -1.0),
        );
        let mut e = SVector::<f64, 15>::zeros();
        e.fixed_rows_mut::<9>(0).copy_from(&e9);
        e.fixed_rows_mut::<3>(9).copy_from(&(bi.accel - bj.accel));
        e.fixed_rows_mut::<3>(12).copy_from(&(bi.gyro - bj.gyro));
        Ok((e, jacobians))
    }
}
