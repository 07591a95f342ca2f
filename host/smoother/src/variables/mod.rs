//! The variables a factor graph estimates: an open set of types, each a Lie group (a vector
//! space is one) with the maths its factors need. A new kind of variable (a wheel scale, an
//! extrinsic) is one new type that implements [`Variable`]; [`Values`](crate::Values) keeps
//! any such type behind [`AnyVariable`], and the solvers need nothing more.

pub mod pose2;
pub mod pose3;
pub mod so3;

use std::any::Any;
use std::fmt::Debug;
use std::ops::{Mul, Neg};

use nalgebra::{DMatrix, DVector, Matrix3, Matrix6, Vector3, Vector6};
pub use pose2::Pose2;
pub use pose3::Pose3;

use crate::factors::Dense;
use crate::imu::ImuBias;

/// A type the smoother estimates: a Lie group at fixed size, so that a factor's maths
/// allocates nothing until its result. Perturbations are on the right: `x ⊕ δ = x · exp(δ)`.
pub trait Variable: Copy + Debug + PartialEq + Send + Sync + 'static {
    /// Tangent dimension: its degrees of freedom.
    const DIM: usize;
    /// Name, for errors.
    const NAME: &'static str;
    /// A tangent vector.
    type Tangent: Dense;
    /// A linear map of the tangent space (an adjoint, a Jacobian).
    type TangentMap: Dense + Mul<Output = Self::TangentMap> + Neg<Output = Self::TangentMap>;
    /// `self · other`.
    fn compose(&self, other: &Self) -> Self;
    /// `self⁻¹`.
    fn inverse(&self) -> Self;
    /// Exponential map.
    fn exp(xi: &Self::Tangent) -> Self;
    /// Logarithm map.
    fn log(&self) -> Self::Tangent;
    /// Adjoint matrix.
    fn adjoint(&self) -> Self::TangentMap;
    /// Inverse right Jacobian at tangent `xi`.
    fn right_jacobian_inverse(xi: &Self::Tangent) -> Self::TangentMap;
    /// True when every number in it is finite.
    fn is_finite(&self) -> bool;
    /// The variable moved by `delta` in its tangent space.
    fn retract(&self, delta: &Self::Tangent) -> Self {
        self.compose(&Self::exp(delta))
    }
}

/// A variable of any type, as [`Values`](crate::Values) keep it: what the solvers need of
/// it without knowing its type. Every [`Variable`] is one.
pub trait AnyVariable: Debug + Send + Sync {
    /// Degrees of freedom: the length of its tangent vector.
    fn dim(&self) -> usize;
    /// What type of variable it is, for errors.
    fn kind(&self) -> &'static str;
    /// The variable moved by `delta` in its tangent space.
    ///
    /// # Panics
    /// When `delta`'s length is not [`AnyVariable::dim`] (the solvers' steps always are).
    fn retract_dyn(&self, delta: &[f64]) -> Box<dyn AnyVariable>;
    /// True when every number in it is finite.
    fn is_finite_dyn(&self) -> bool;
    /// `log(self⁻¹ x)` and its Jacobian in `x` (a prior's at `self`); `None` when `x` is of
    /// another type.
    fn local_dyn(&self, x: &dyn AnyVariable) -> Option<(DVector<f64>, DMatrix<f64>)>;
    /// As `Any`, to downcast.
    fn as_any(&self) -> &dyn Any;
    /// A boxed copy.
    fn clone_dyn(&self) -> Box<dyn AnyVariable>;
    /// True when `other` is the same type and value.
    fn eq_dyn(&self, other: &dyn AnyVariable) -> bool;
}

impl<V: Variable> AnyVariable for V {
    fn dim(&self) -> usize {
        const {
            assert!(
                V::DIM == V::Tangent::LEN,
                "a variable's DIM is its tangent's length"
            )
        };
        V::DIM
    }
    fn kind(&self) -> &'static str {
        V::NAME
    }
    fn retract_dyn(&self, delta: &[f64]) -> Box<dyn AnyVariable> {
        Box::new(self.retract(&V::Tangent::from_entries(delta)))
    }
    fn is_finite_dyn(&self) -> bool {
        self.is_finite()
    }
    fn local_dyn(&self, x: &dyn AnyVariable) -> Option<(DVector<f64>, DMatrix<f64>)> {
        let delta = self.inverse().compose(x.downcast::<V>()?).log();
        let j = V::right_jacobian_inverse(&delta);
        Some((delta.dynamic_vector(), j.dynamic()))
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
    fn clone_dyn(&self) -> Box<dyn AnyVariable> {
        Box::new(*self)
    }
    fn eq_dyn(&self, other: &dyn AnyVariable) -> bool {
        other.downcast::<V>() == Some(self)
    }
}

impl<'a> dyn AnyVariable + 'a {
    /// The variable as a `V`, when it is one.
    pub fn downcast<V: Variable>(&self) -> Option<&V> {
        self.as_any().downcast_ref()
    }
}

impl Clone for Box<dyn AnyVariable> {
    fn clone(&self) -> Self {
        self.clone_dyn()
    }
}

impl PartialEq for Box<dyn AnyVariable> {
    fn eq(&self, other: &Self) -> bool {
        self.eq_dyn(other.as_ref())
    }
}

/// Implements [`Variable`] for a pose type with its own (inherent) group operations.
macro_rules! pose_variable {
    ($type:ty, $dim:literal, $name:literal, $tangent:ty, $map:ty) => {
        impl Variable for $type {
            const DIM: usize = $dim;
            const NAME: &'static str = $name;
            type Tangent = $tangent;
            type TangentMap = $map;
            fn compose(&self, other: &Self) -> Self {
                <$type>::compose(self, other)
            }
            fn inverse(&self) -> Self {
                <$type>::inverse(self)
            }
            fn exp(xi: &$tangent) -> Self {
                <$type>::exp(xi)
            }
            fn log(&self) -> $tangent {
                <$type>::log(self)
            }
            fn adjoint(&self) -> $map {
                <$type>::adjoint(self)
            }
            fn right_jacobian_inverse(xi: &$tangent) -> $map {
                <$type>::right_jacobian_inverse(xi)
            }
            fn is_finite(&self) -> bool {
                <$type>::is_finite(self)
            }
        }
    };
}

pose_variable!(Pose2, 3, "Pose2", Vector3<f64>, Matrix3<f64>);
pose_variable!(Pose3, 6, "Pose3", Vector6<f64>, Matrix6<f64>);

/// A velocity in the navigation frame, m/s: a vector space, where composition adds and every
/// Jacobian is the identity.
impl Variable for Vector3<f64> {
    const DIM: usize = 3;
    const NAME: &'static str = "Velocity";
    type Tangent = Vector3<f64>;
    type TangentMap = Matrix3<f64>;
    fn compose(&self, other: &Self) -> Self {
        self + other
    }
    fn inverse(&self) -> Self {
        -self
    }
    fn exp(xi: &Vector3<f64>) -> Self {
        *xi
    }
    fn log(&self) -> Vector3<f64> {
        *self
    }
    fn adjoint(&self) -> Matrix3<f64> {
        Matrix3::identity()
    }
    fn right_jacobian_inverse(_: &Vector3<f64>) -> Matrix3<f64> {
        Matrix3::identity()
    }
    fn is_finite(&self) -> bool {
        self.iter().all(|x| x.is_finite())
    }
}

/// IMU biases are a vector space too, accelerometer first.
impl Variable for ImuBias {
    const DIM: usize = 6;
    const NAME: &'static str = "ImuBias";
    type Tangent = Vector6<f64>;
    type TangentMap = Matrix6<f64>;
    fn compose(&self, other: &Self) -> Self {
        Self {
            accel: self.accel + other.accel,
            gyro: self.gyro + other.gyro,
        }
    }
    fn inverse(&self) -> Self {
        Self {
            accel: -self.accel,
            gyro: -self.gyro,
        }
    }
    fn exp(xi: &Vector6<f64>) -> Self {
        Self {
            accel: xi.fixed_rows::<3>(0).into(),
            gyro: xi.fixed_rows::<3>(3).into(),
        }
    }
    fn log(&self) -> Vector6<f64> {
        Vector6::from_iterator(self.accel.iter().chain(self.gyro.iter()).copied())
    }
    fn adjoint(&self) -> Matrix6<f64> {
        Matrix6::identity()
    }
    fn right_jacobian_inverse(_: &Vector6<f64>) -> Matrix6<f64> {
        Matrix6::identity()
    }
    fn is_finite(&self) -> bool {
        self.log().iter().all(|x| x.is_finite())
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
