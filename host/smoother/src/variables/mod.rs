//! The variables a factor graph estimates, and the Lie-group maths they need.

pub mod pose2;
pub mod pose3;
pub mod so3;

use nalgebra::{Vector3, Vector6};
pub use pose2::Pose2;
pub use pose3::Pose3;

use crate::imu::ImuBias;

/// One estimated variable.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Variable {
    /// A planar pose (3 degrees of freedom).
    Pose2(Pose2),
    /// A pose in space (6 degrees of freedom).
    Pose3(Pose3),
    /// A velocity in the navigation frame, m/s (3).
    Velocity(Vector3<f64>),
    /// Accelerometer and gyroscope biases (6: accelerometer first).
    ImuBias(ImuBias),
}

impl Variable {
    /// Degrees of freedom: the length of its tangent vector.
    pub fn dim(&self) -> usize {
        match self {
            Variable::Pose2(_) => 3,
            Variable::Pose3(_) => 6,
            Variable::Velocity(_) => 3,
            Variable::ImuBias(_) => 6,
        }
    }

    /// What kind of variable it is, for errors.
    pub fn kind(&self) -> &'static str {
        match self {
            Variable::Pose2(_) => "Pose2",
            Variable::Pose3(_) => "Pose3",
            Variable::Velocity(_) => "Velocity",
            Variable::ImuBias(_) => "ImuBias",
        }
    }

    /// The variable moved by `delta` in its tangent space (right perturbation).
    pub fn retract(&self, delta: &[f64]) -> Variable {
        match self {
            Variable::Pose2(p) => Variable::Pose2(p.retract(&Vector3::from_column_slice(delta))),
            Variable::Pose3(p) => Variable::Pose3(p.retract(&Vector6::from_column_slice(delta))),
            Variable::Velocity(v) => Variable::Velocity(v + Vector3::from_column_slice(delta)),
            Variable::ImuBias(b) => Variable::ImuBias(ImuBias {
                accel: b.accel + Vector3::from_column_slice(&delta[..3]),
                gyro: b.gyro + Vector3::from_column_slice(&delta[3..]),
            }),
        }
    }

    /// True when every number in it is finite.
    pub fn is_finite(&self) -> bool {
        match self {
            Variable::Pose2(p) => p.t.iter().all(|v| v.is_finite()) && p.theta.is_finite(),
            Variable::Pose3(p) => {
                p.t.iter().all(|v| v.is_finite()) && p.rot.coords.iter().all(|v| v.is_finite())
            }
            Variable::Velocity(v) => v.iter().all(|x| x.is_finite()),
            Variable::ImuBias(b) => b.accel.iter().chain(b.gyro.iter()).all(|x| x.is_finite()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Matrix6, UnitQuaternion};

    const H: f64 = 1e-6;

    fn tangents2() -> Vec<Vector3<f64>> {
        vec![
            Vector3::new(0.3, -0.2, 0.5),
            Vector3::new(1.0, 2.0, 3.0),
            Vector3::new(-0.5, 0.1, 1e-7),
            Vector3::new(2.0, -1.0, -2.9),
        ]
    }

    fn tangents3() -> Vec<Vector6<f64>> {
        vec![
            Vector6::new(0.1, -0.2, 0.3, 1.0, 2.0, -1.0),
            Vector6::new(1.0, 1.5, -0.7, -0.3, 0.2, 0.5),
            Vector6::new(1e-8, -2e-8, 1e-8, 0.4, -0.1, 0.3),
            Vector6::new(0.0, 2.8, 0.9, 1.0, -1.0, 2.0),
        ]
    }

    #[test]
    fn pose2_log_inverts_exp_and_composition_is_consistent() {
        for xi in tangents2() {
            let p = Pose2::exp(&xi);
            assert!((p.log() - xi).norm() < 1e-9, "{xi:?}");
            let q = Pose2::exp(&Vector3::new(0.1, 0.2, -0.4));
            assert!((p.compose(&q).between(&p.compose(&q)).log()).norm() < 1e-12);
            assert!(p.compose(&p.inverse()).log().norm() < 1e-12);
        }
    }

    #[test]
    fn pose2_right_jacobian_inverse_matches_numerical_differentiation() {
        for xi in tangents2() {
            let analytic = Pose2::right_jacobian_inverse(&xi);
            let mut numeric = Matrix3::zeros();
            for k in 0..3 {
                let mut d = Vector3::zeros();
                d[k] = H;
                let plus = Pose2::exp(&xi).retract(&d).log();
                let minus = Pose2::exp(&xi).retract(&-d).log();
                numeric.set_column(k, &((plus - minus) / (2.0 * H)));
            }
            assert!(
                (analytic - numeric).abs().max() < 1e-6,
                "{xi:?}\n{analytic}\n{numeric}"
            );
        }
    }

    #[test]
    fn pose2_adjoint_moves_a_tangent_across_the_pose() {
        let p = Pose2::new(1.0, -2.0, 0.7);
        let xi = Vector3::new(0.2, 0.1, -0.3);
        let lhs = p.compose(&Pose2::exp(&xi)).compose(&p.inverse());
        let rhs = Pose2::exp(&(p.adjoint() * xi));
        assert!(lhs.between(&rhs).log().norm() < 1e-12);
    }

    #[test]
    fn pose3_log_inverts_exp_and_handles_angles_near_pi() {
        for xi in tangents3() {
            let p = Pose3::exp(&xi);
            assert!((p.log() - xi).norm() < 1e-9, "{xi:?}: {}", p.log());
        }
        let near_pi = Pose3::new(
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, std::f64::consts::PI - 1e-9)),
            Vector3::new(1.0, 0.0, 0.0),
        );
        assert!((near_pi.log()[2] - (std::f64::consts::PI - 1e-9)).abs() < 1e-9);
    }

    #[test]
    fn pose3_right_jacobian_inverse_matches_numerical_differentiation() {
        for xi in tangents3() {
            let analytic = Pose3::right_jacobian_inverse(&xi);
            let mut numeric = Matrix6::zeros();
            for k in 0..6 {
                let mut d = Vector6::zeros();
                d[k] = H;
                let plus = Pose3::exp(&xi).retract(&d).log();
                let minus = Pose3::exp(&xi).retract(&-d).log();
                numeric.set_column(k, &((plus - minus) / (2.0 * H)));
            }
            assert!(
                (analytic - numeric).abs().max() < 1e-5,
                "{xi:?}\n{analytic}\n{numeric}"
            );
        }
    }

    #[test]
    fn pose3_adjoint_moves_a_tangent_across_the_pose() {
        let p = Pose3::exp(&Vector6::new(0.3, -0.1, 0.8, 1.0, 2.0, 3.0));
        let xi = Vector6::new(0.05, 0.1, -0.2, 0.3, -0.4, 0.1);
        let lhs = p.compose(&Pose3::exp(&xi)).compose(&p.inverse());
        let rhs = Pose3::exp(&(p.adjoint() * xi));
        assert!(lhs.between(&rhs).log().norm() < 1e-12);
    }
}
