//! Body velocity: `e = R⁻¹ v − z`, the velocity seen in the body frame.
//!
//! A ground vehicle rolls along its body x axis: its wheel gives the speed along x, and it
//! neither slides sideways nor lifts off (the non-holonomic constraint), so `z = (speed, 0,
//! 0)` with a sigma per axis. Without it an IMU's lateral drift is bounded by nothing.

use nalgebra::{DMatrix, DVector, Matrix3, Matrix3x6, Vector3};

use super::{raw_information, value_of, Dense, Factor, FactorError, InformationForm};
use crate::noise::NoiseModel;
use crate::values::{Key, Values};
use crate::variables::{so3, Pose3};

/// A measured velocity in the body frame of a pose.
pub struct BodyVelocityFactor {
    // pose, velocity (navigation frame)
    keys: [Key; 2],
    velocity_body_mps: Vector3<f64>,
    noise: NoiseModel,
}

impl BodyVelocityFactor {
    /// The velocity `velocity` (navigation frame) seen from `pose` is `velocity_body_mps`,
    /// with `noise` (3-D).
    pub fn new(
        pose: Key,
        velocity: Key,
        velocity_body_mps: Vector3<f64>,
        noise: NoiseModel,
    ) -> Self {
        Self {
            keys: [pose, velocity],
            velocity_body_mps,
            noise,
        }
    }
}

impl Factor for BodyVelocityFactor {
    fn keys(&self) -> &[Key] {
        &self.keys
    }

    fn dim(&self) -> usize {
        3
    }

    fn noise(&self) -> &NoiseModel {
        &self.noise
    }

    fn body_velocities(&self) -> Vec<(Key, Key)> {
        let [pose, velocity] = self.keys;
        vec![(velocity, pose)]
    }

    fn evaluate(&self, values: &Values) -> Result<(DVector<f64>, Vec<DMatrix<f64>>), FactorError> {
        let (e, jp, jv) = self.fixed(values)?;
        Ok((e.dynamic_vector(), vec![jp.dynamic(), jv.dynamic()]))
    }

    fn linearize_information(&self, values: &Values) -> Result<InformationForm, FactorError> {
        let (e, mut jp, mut jv) = self.fixed(values)?;
        let jacobians = &mut [jp.entries_mut(), jv.entries_mut()];
        raw_information(&self.keys, e, jacobians, &self.noise)
    }
}

/// The error and its Jacobians in the pose and the velocity.
type Linearized = (Vector3<f64>, Matrix3x6<f64>, Matrix3<f64>);

impl BodyVelocityFactor {
    /// The error and its Jacobians in the pose and the velocity, at their fixed size.
    fn fixed(&self, values: &Values) -> Result<Linearized, FactorError> {
        let pose: Pose3 = value_of(values, self.keys[0])?;
        let v: Vector3<f64> = value_of(values, self.keys[1])?;
        let rt = pose.rot.to_rotation_matrix().into_inner().transpose();
        let body = rt * v;
        // Perturbing the rotation by ω: R⁻¹v ↦ exp(−ω) R⁻¹v ≈ R⁻¹v + (R⁻¹v) × ω.
        let mut jp = Matrix3x6::zeros();
        jp.fixed_view_mut::<3, 3>(0, 0).copy_from(&so3::hat(&body));
        Ok((body - self.velocity_body_mps, jp, rt))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::factors::assert_linearization_matches;
    use nalgebra::Vector6;

    #[test]
    fn body_velocity_jacobians_match_numerical_differentiation() {
        let mut values = Values::new();
        values.insert(
            Key(0),
            Pose3::exp(&Vector6::new(0.1, -0.3, 0.7, 1.0, 2.0, 0.5)),
        );
        values.insert(Key(1), Vector3::new(0.4, -0.2, 0.05));
        let f = BodyVelocityFactor::new(
            Key(0),
            Key(1),
            Vector3::new(0.5, 0.0, 0.0),
            NoiseModel::diagonal(&[0.05, 0.1, 0.05]).unwrap(),
        );
        assert_linearization_matches(&f, &values);
    }

    #[test]
    fn a_vehicle_facing_its_velocity_has_no_sideways_error() {
        let mut values = Values::new();
        let facing_y = Pose3::exp(&Vector6::new(
            0.0,
            0.0,
            std::f64::consts::FRAC_PI_2,
            0.0,
            0.0,
            0.0,
        ));
        values.insert(Key(0), facing_y);
        values.insert(Key(1), Vector3::new(0.0, 0.8, 0.0));
        let f = BodyVelocityFactor::new(
            Key(0),
            Key(1),
            Vector3::new(0.8, 0.0, 0.0),
            NoiseModel::unit(3),
        );
        let (e, _) = f.evaluate(&values).unwrap();
        assert!(e.norm() < 1e-12, "{e}");
    }
}
