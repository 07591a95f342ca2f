//! SE(2): planar poses, tangent `(vx, vy, ω)` as GTSAM orders it.

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

/// Angles below this use Taylor series.
const SMALL_ANGLE: f64 = 1e-5;

/// A planar pose: position in metres and heading in radians (kept in (-π, π]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose2 {
    /// Position, metres.
    pub t: Vector2<f64>,
    /// Heading, radians.
    pub theta: f64,
}

/// Wraps an angle into (-π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let w = a.sin().atan2(a.cos());
    if w <= -std::f64::consts::PI {
        w + 2.0 * std::f64::consts::PI
    } else {
        w
    }
}

fn rotation(theta: f64) -> Matrix2<f64> {
    let (s, c) = theta.sin_cos();
    Matrix2::new(c, -s, s, c)
}

/// `(sin θ / θ, (1 - cos θ) / θ)`, the entries of SE(2)'s `V`.
fn v_coefficients(theta: f64) -> (f64, f64) {
    if theta.abs() < SMALL_ANGLE {
        let t2 = theta * theta;
        (1.0 - t2 / 6.0, theta / 2.0 - theta * t2 / 24.0)
    } else {
        (theta.sin() / theta, (1.0 - theta.cos()) / theta)
    }
}

impl Pose2 {
    /// The pose at `(x, y)` with heading `theta`.
    pub fn new(x: f64, y: f64, theta: f64) -> Self {
        Self {
            t: Vector2::new(x, y),
            theta: wrap_angle(theta),
        }
    }

    /// The identity.
    pub fn identity() -> Self {
        Self::new(0.0, 0.0, 0.0)
    }

    /// `self · other`.
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        Pose2 {
            t: self.t + rotation(self.theta) * other.t,
            theta: wrap_angle(self.theta + other.theta),
        }
    }

    /// `self⁻¹`.
    pub fn inverse(&self) -> Pose2 {
        Pose2 {
            t: -(rotation(self.theta).transpose() * self.t),
            theta: wrap_angle(-self.theta),
        }
    }

    /// `self⁻¹ · other`: `other` seen from `self`.
    pub fn between(&self, other: &Pose2) -> Pose2 {
        self.inverse().compose(other)
    }

    /// The exponential map.
    pub fn exp(xi: &Vector3<f64>) -> Pose2 {
        let (a, b) = v_coefficients(xi.z);
        let v = Matrix2::new(a, -b, b, a);
        Pose2 {
            t: v * Vector2::new(xi.x, xi.y),
            theta: wrap_angle(xi.z),
        }
    }

    /// The logarithm map, heading in (-π, π].
    pub fn log(&self) -> Vector3<f64> {
        let theta = self.theta;
        let (a, b) = v_coefficients(theta);
        let inv = Matrix2::new(a, b, -b, a) / (a * a + b * b);
        let rho = inv * self.t;
        Vector3::new(rho.x, rho.y, theta)
    }

    /// True when every number in it is finite.
    pub fn is_finite(&self) -> bool {
        self.t.iter().all(|v| v.is_finite()) && self.theta.is_finite()
    }

    /// Adjoint: `self · exp(ξ) · self⁻¹ = exp(Ad ξ)`.
    pub fn adjoint(&self) -> Matrix3<f64> {
        let r = rotation(self.theta);
        Matrix3::new(
            r[(0, 0)],
            r[(0, 1)],
            self.t.y,
            r[(1, 0)],
            r[(1, 1)],
            -self.t.x,
            0.0,
            0.0,
            1.0,
        )
    }

    /// Inverse of the right Jacobian: `log(exp(ξ) · exp(δ)) ≈ ξ + Jr⁻¹(ξ) δ`.
    pub fn right_jacobian_inverse(xi: &Vector3<f64>) -> Matrix3<f64> {
        let (r1, r2, theta) = (xi.x, xi.y, xi.z);
        let (a, b) = v_coefficients(theta);
        // Jr = [[a, b, c1], [-b, a, c2], [0, 0, 1]].
        let (c1, c2) = if theta.abs() < SMALL_ANGLE {
            (r1 * theta / 6.0 - r2 / 2.0, r1 / 2.0 + r2 * theta / 6.0)
        } else {
            let (s, c, t2) = (theta.sin(), theta.cos(), theta * theta);
            (
                (r1 * (theta - s) - r2 * (1.0 - c)) / t2,
                (r1 * (1.0 - c) + r2 * (theta - s)) / t2,
            )
        };
        let det = a * a + b * b;
        let inv = Matrix2::new(a, -b, b, a) / det;
        let top = -(inv * Vector2::new(c1, c2));
        Matrix3::new(
            inv[(0, 0)],
            inv[(0, 1)],
            top.x,
            inv[(1, 0)],
            inv[(1, 1)],
            top.y,
            0.0,
            0.0,
            1.0,
        )
    }
}
