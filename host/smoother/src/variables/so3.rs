//! SO(3) helpers on rotation vectors: exp, log, hat, right Jacobians.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// Angles below this use Taylor series (the closed forms lose precision).
const SMALL_ANGLE: f64 = 1e-5;

/// The skew-symmetric matrix of `w`: `hat(w) * v = w × v`.
pub fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// Rotation of the rotation vector `w`.
pub fn exp(w: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*w)
}

/// Rotation vector of `q`, with angle in [0, π].
pub fn log(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    // The quaternion with w >= 0 has half-angle in [0, π/2].
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let n = v.norm();
    if n < 1e-10 {
        // θ ≈ 2 |v| / w, direction v: 2 v / w to second order.
        return v * (2.0 / w);
    }
    let theta = 2.0 * n.atan2(w);
    v * (theta / n)
}

/// Right Jacobian: `exp(w + δ) ≈ exp(w) · exp(Jr(w) δ)`.
pub fn right_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = w.norm_squared();
    let k = hat(w);
    if theta2 < SMALL_ANGLE * SMALL_ANGLE {
        return Matrix3::identity() - 0.5 * k + k * k / 6.0;
    }
    let theta = theta2.sqrt();
    Matrix3::identity() - (1.0 - theta.cos()) / theta2 * k
        + (theta - theta.sin()) / (theta2 * theta) * k * k
}

/// Inverse of the right Jacobian: `log(exp(w) · exp(δ)) ≈ w + Jr⁻¹(w) δ`.
pub fn right_jacobian_inverse(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = w.norm_squared();
    let k = hat(w);
    if theta2 < SMALL_ANGLE * SMALL_ANGLE {
        return Matrix3::identity() + 0.5 * k + k * k / 12.0;
    }
    let theta = theta2.sqrt();
    Matrix3::identity()
        + 0.5 * k
        + (1.0 / theta2 - (1.0 + theta.cos()) / (2.0 * theta * theta.sin())) * k * k
}

/// Left Jacobian (`Jl(w) = Jr(-w)`): the `V` of SE(3)'s exponential.
pub fn left_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    right_jacobian(&-w)
}

/// Inverse of the left Jacobian.
pub fn left_jacobian_inverse(w: &Vector3<f64>) -> Matrix3<f64> {
    right_jacobian_inverse(&-w)
}
