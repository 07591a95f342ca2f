//! Ground offset: `e = (x, y)((X_a T)⁻¹ · X_b T) − (z_along, z_across)`, where `b`'s sensor
//! lies on the ground, along and across `a`'s sensor frame (`T = (I, l)`, the lever arm).
//!
//! The localizer predicts with it where one submap lies from another (and, through its
//! Jacobians and the joint marginal, how sure it is of that) before it asks a GPR model.

use nalgebra::{DMatrix, DVector, Matrix2x6, Vector2, Vector3};

use super::along_track::sensor_offset;
use super::{fixed_information, value_of, Dense, Factor, FactorError, InformationForm};
use crate::noise::NoiseModel;
use crate::values::{Key, Values};
use crate::variables::Pose3;

/// A measured offset on the ground between two poses' sensors.
pub struct GroundOffsetFactor {
    keys: [Key; 2],
    offset_m: [f64; 2],
    lever_arm_m: Vector3<f64>,
    noise: NoiseModel,
}

impl GroundOffsetFactor {
    /// `to`'s sensor lies `offset_m` (along, across) from `from`'s in `from`'s frame, with
    /// `noise` (2-D) and the sensor at `lever_arm_m` in each body frame.
    pub fn new(
        from: Key,
        to: Key,
        offset_m: [f64; 2],
        lever_arm_m: Vector3<f64>,
        noise: NoiseModel,
    ) -> Self {
        Self {
            keys: [from, to],
            offset_m,
            lever_arm_m,
            noise,
        }
    }
}

impl Factor for GroundOffsetFactor {
    fn keys(&self) -> &[Key] {
        &self.keys
    }

    fn dim(&self) -> usize {
        2
    }

    fn noise(&self) -> &NoiseModel {
        &self.noise
    }

    fn evaluate(&self, values: &Values) -> Result<(DVector<f64>, Vec<DMatrix<f64>>), FactorError> {
        let (e, [ja, jb]) = self.fixed(values)?;
        Ok((e.dynamic_vector(), vec![ja.dynamic(), jb.dynamic()]))
    }

    fn linearize_information(&self, values: &Values) -> Result<InformationForm, FactorError> {
        let (e, jacobians) = self.fixed(values)?;
        fixed_information(&self.keys, e.entries(), jacobians, &self.noise)
    }
}

impl GroundOffsetFactor {
    /// The error and its Jacobians, at their fixed size.
    fn fixed(&self, values: &Values) -> Result<(Vector2<f64>, [Matrix2x6<f64>; 2]), FactorError> {
        let a: Pose3 = value_of(values, self.keys[0])?;
        let b: Pose3 = value_of(values, self.keys[1])?;
        let (s, ja, jb) = sensor_offset(&a, &b, &self.lever_arm_m);
        let e = Vector2::new(s.x - self.offset_m[0], s.y - self.offset_m[1]);
        Ok((
            e,
            [ja.fixed_rows::<2>(0).into(), jb.fixed_rows::<2>(0).into()],
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::factors::assert_linearization_matches;
    use nalgebra::Vector6;

    #[test]
    fn ground_offset_jacobians_match_numerical_differentiation() {
        let mut values = Values::new();
        values.insert(
            Key(0),
            Pose3::exp(&Vector6::new(0.1, -0.3, 0.7, 1.0, 2.0, 0.5)),
        );
        values.insert(
            Key(1),
            Pose3::exp(&Vector6::new(0.2, 0.1, 2.9, 1.8, 2.4, 0.4)),
        );
        let f = GroundOffsetFactor::new(
            Key(0),
            Key(1),
            [0.75, 0.0],
            Vector3::new(0.3, -0.1, 0.2),
            NoiseModel::diagonal(&[0.02, 0.05]).unwrap(),
        );
        assert_linearization_matches(&f, &values);
    }

    #[test]
    fn a_pose_ahead_and_to_the_left_has_that_offset() {
        let mut values = Values::new();
        values.insert(Key(0), Pose3::identity());
        let b = Pose3::new(
            nalgebra::UnitQuaternion::identity(),
            Vector3::new(0.5, 0.2, 0.0),
        );
        values.insert(Key(1), b);
        let f = GroundOffsetFactor::new(
            Key(0),
            Key(1),
            [0.5, 0.0],
            Vector3::zeros(),
            NoiseModel::unit(2),
        );
        let (e, _) = f.evaluate(&values).unwrap();
        assert!((e[0]).abs() < 1e-12 && (e[1] - 0.2).abs() < 1e-12, "{e}");
    }
}
