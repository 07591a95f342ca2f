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

/// `d/dθ [Jr(θ) c]` for a fixed vector `c`: how the right Jacobian's action changes with the
/// rotation vector (GTSAM's `DexpFunctor::applyDexp` derivative).
pub fn right_jacobian_action_derivative(theta: &Vector3<f64>, c: &Vector3<f64>) -> Matrix3<f64> {
    // Jr(θ) c = c - b(t) θ×c + a(t) θ×(θ×c), t = |θ|.
    let t = theta.norm();
    let (b, a, grad_b, grad_a) = if t < SMALL_ANGLE {
        (
            0.5 - t * t / 24.0,
            1.0 / 6.0 - t * t / 120.0,
            -theta / 12.0,
            -theta / 60.0,
        )
    } else {
        let (s, co) = t.sin_cos();
        let b = (1.0 - co) / (t * t);
        let a = (t - s) / (t * t * t);
        let db = s / (t * t) - 2.0 * (1.0 - co) / (t * t * t);
        let da = (1.0 - co) / (t * t * t) - 3.0 * (t - s) / (t * t * t * t);
        (b, a, theta * (db / t), theta * (da / t))
    };
    let txc = theta.cross(c);
    let ttc = theta.cross(&txc);
    -txc * grad_b.transpose()
        + b * hat(c)
        + ttc * grad_a.transpose()
        + a * (theta.dot(c) * Matrix3::identity() + theta * c.transpose()
            - 2.0 * c * theta.transpose())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_right_jacobian_action_derivative_matches_numerical_differentiation() {
        let c = Vector3::new(0.3, -0.7, 1.1);
        for theta in [
            Vector3::new(0.1, 0.2, 0.3),
            Vector3::new(1e-7, 0.0, -2e-7),
            Vector3::new(-1.2, 0.4, 2.0),
        ] {
            let analytic = right_jacobian_action_derivative(&theta, &c);
            let h = 1e-6;
            let mut numeric = Matrix3::zeros();
            for k in 0..3 {
                let mut d = Vector3::zeros();
                d[k] = h;
                let diff = right_jacobian(&(theta + d)) * c - right_jacobian(&(theta - d)) * c;
                numeric.set_column(k, &(diff / (2.0 * h)));
            }
            assert!(
                (analytic - numeric).abs().max() < 1e-8,
                "{theta:?}\n{analytic}\n{numeric}"
            );
        }
    }
}
