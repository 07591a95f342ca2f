//! SE(3): poses in space, tangent `(ω, v)` as GTSAM orders it (rotation first).

use nalgebra::{Matrix3, Matrix6, UnitQuaternion, Vector3, Vector6};

use super::so3;

/// Rotation angles below this use Taylor series.
const SMALL_ANGLE: f64 = 1e-5;

/// A pose in space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose3 {
    /// Orientation.
    pub rot: UnitQuaternion<f64>,
    /// Position, metres.
    pub t: Vector3<f64>,
}

fn split(xi: &Vector6<f64>) -> (Vector3<f64>, Vector3<f64>) {
    (xi.fixed_rows::<3>(0).into(), xi.fixed_rows::<3>(3).into())
}

fn join(w: &Vector3<f64>, v: &Vector3<f64>) -> Vector6<f64> {
    Vector6::new(w.x, w.y, w.z, v.x, v.y, v.z)
}

/// GTSAM's `Q` block of SE(3)'s right Jacobian, for tangent `(ω, v)`.
pub(crate) fn q_block(w: &Vector3<f64>, v: &Vector3<f64>) -> Matrix3<f64> {
    let (ww, vv) = (so3::hat(w), so3::hat(v));
    let wvw = ww * vv * ww;
    let theta2 = w.norm_squared();
    if theta2 < SMALL_ANGLE * SMALL_ANGLE {
        return -0.5 * vv + (ww * vv + vv * ww - wvw) / 6.0;
    }
    let theta = theta2.sqrt();
    let (s, c) = theta.sin_cos();
    let (t3, t4, t5) = (theta2 * theta, theta2 * theta2, theta2 * theta2 * theta);
    let a = (theta - s) / t3;
    let b = (1.0 - theta2 / 2.0 - c) / t4;
    let d = -0.5 * (b - 3.0 * (theta - s - t3 / 6.0) / t5);
    -0.5 * vv
        + a * (ww * vv + vv * ww - wvw)
        + b * (ww * ww * vv + vv * ww * ww - 3.0 * wvw)
        + d * (wvw * ww + ww * wvw)
}

impl Pose3 {
    /// The pose at `t` with orientation `rot`.
    pub fn new(rot: UnitQuaternion<f64>, t: Vector3<f64>) -> Self {
        Self { rot, t }
    }

    /// The identity.
    pub fn identity() -> Self {
        Self::new(UnitQuaternion::identity(), Vector3::zeros())
    }

    /// `self · other`.
    pub fn compose(&self, other: &Pose3) -> Pose3 {
        Pose3::new(self.rot * other.rot, self.t + self.rot * other.t)
    }

    /// `self⁻¹`.
    pub fn inverse(&self) -> Pose3 {
        let r = self.rot.inverse();
        Pose3::new(r, -(r * self.t))
    }

    /// `self⁻¹ · other`.
    pub fn between(&self, other: &Pose3) -> Pose3 {
        self.inverse().compose(other)
    }

    /// The exponential map of `(ω, v)`.
    pub fn exp(xi: &Vector6<f64>) -> Pose3 {
        let (w, v) = split(xi);
        Pose3::new(so3::exp(&w), so3::left_jacobian(&w) * v)
    }

    /// The logarithm map, `(ω, v)`.
    pub fn log(&self) -> Vector6<f64> {
        let w = so3::log(&self.rot);
        join(&w, &(so3::left_jacobian_inverse(&w) * self.t))
    }

    /// True when every number in it is finite.
    pub fn is_finite(&self) -> bool {
        self.t.iter().all(|v| v.is_finite()) && self.rot.coords.iter().all(|v| v.is_finite())
    }

    /// Adjoint in `(ω, v)` order: `[[R, 0], [t^ R, R]]`.
    pub fn adjoint(&self) -> Matrix6<f64> {
        let r = self.rot.to_rotation_matrix().into_inner();
        let mut ad = Matrix6::zeros();
        ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
        ad.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&(so3::hat(&self.t) * r));
        ad
    }

    /// Inverse of the right Jacobian: `log(exp(ξ) · exp(δ)) ≈ ξ + Jr⁻¹(ξ) δ`.
    pub fn right_jacobian_inverse(xi: &Vector6<f64>) -> Matrix6<f64> {
        let (w, v) = split(xi);
        let jinv = so3::right_jacobian_inverse(&w);
        let q = q_block(&w, &v);
        let mut out = Matrix6::zeros();
        out.fixed_view_mut::<3, 3>(0, 0).copy_from(&jinv);
        out.fixed_view_mut::<3, 3>(3, 3).copy_from(&jinv);
        out.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&(-jinv * q * jinv));
        out
    }
}
