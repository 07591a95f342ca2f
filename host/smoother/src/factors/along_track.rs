//! Along-track: `e = x(X_a⁻¹ · X_b) − z`, the distance `X_b` lies ahead of `X_a` along `X_a`'s
//! body x axis.
//!
//! One factor serves two sensors: the rig's wheel encoder, which measures distance along the
//! body's x axis only, and the GPR model, which predicts the along-track shift between two
//! submaps of the same ground (the paper's Eq. 8 restricted to x), each with its own (fixed
//! or per-match) standard deviation. A lever arm `l` (the sensor's position in the body
//! frame) makes it the distance between the sensors rather than the bodies:
//! `e = x((X_a T)⁻¹ · X_b T) − z` with `T = (I, l)`.

use nalgebra::{DMatrix, DVector, Matrix1x6, Matrix3x6, Vector1, Vector3};

use super::{fixed_information, value_of, Dense, Factor, FactorError, InformationForm};
use crate::noise::NoiseModel;
use crate::values::{Key, Values};
use crate::variables::so3;
use crate::variables::Pose3;

/// A measured along-track distance between two poses.
pub struct AlongTrackFactor {
    keys: [Key; 2],
    distance_m: f64,
    lever_arm_m: Vector3<f64>,
    noise: NoiseModel,
}

impl AlongTrackFactor {
    /// `to` lies `distance_m` ahead of `from` along `from`'s x axis, with `noise` (1-D).
    pub fn new(from: Key, to: Key, distance_m: f64, noise: NoiseModel) -> Self {
        Self {
            keys: [from, to],
            distance_m,
            lever_arm_m: Vector3::zeros(),
            noise,
        }
    }

    /// The same, between the sensors at `lever_arm_m` in each body's frame.
    pub fn with_lever_arm(mut self, lever_arm_m: Vector3<f64>) -> Self {
        self.lever_arm_m = lever_arm_m;
        self
    }

    /// The measured distance, metres.
    pub fn distance_m(&self) -> f64 {
        self.distance_m
    }
}

impl Factor for AlongTrackFactor {
    fn keys(&self) -> &[Key] {
        &self.keys
    }

    fn dim(&self) -> usize {
        1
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

impl AlongTrackFactor {
    /// The error and its Jacobians, at their fixed size.
    fn fixed(&self, values: &Values) -> Result<(Vector1<f64>, [Matrix1x6<f64>; 2]), FactorError> {
        let a: Pose3 = value_of(values, self.keys[0])?;
        let b: Pose3 = value_of(values, self.keys[1])?;
        let (s, ja, jb) = sensor_offset(&a, &b, &self.lever_arm_m);
        let e = Vector1::new(s.x - self.distance_m);
        Ok((
            e,
            [ja.fixed_rows::<1>(0).into(), jb.fixed_rows::<1>(0).into()],
        ))
    }
}

/// Where `b`'s sensor lies in `a`'s sensor frame, `s = x((X_a T)⁻¹ · X_b T)`'s translation,
/// and its Jacobians (3 × 6) in right perturbations of `a` and `b` (tangent order (ω, ρ)).
pub(super) fn sensor_offset(
    a: &Pose3,
    b: &Pose3,
    lever_arm_m: &Vector3<f64>,
) -> (Vector3<f64>, Matrix3x6<f64>, Matrix3x6<f64>) {
    let relative = a.between(b);
    let rotation = relative.rot.to_rotation_matrix().into_inner();
    let l = *lever_arm_m;
    let arm_b = rotation * l;
    let s = relative.t + arm_b - l;
    // Perturbing a: s ↦ s + (t + R l) × ω_a − ρ_a; perturbing b: s ↦ s + R ρ_b − R (l × ω_b).
    let mut ja = Matrix3x6::zeros();
    let mut jb = Matrix3x6::zeros();
    ja.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&so3::hat(&(relative.t + arm_b)));
    ja.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-nalgebra::Matrix3::identity()));
    jb.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(-rotation * so3::hat(&l)));
    jb.fixed_view_mut::<3, 3>(0, 3).copy_from(&rotation);
    (s, ja, jb)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::factors::assert_linearization_matches;
    use nalgebra::{Vector3, Vector6};

    #[test]
    fn along_track_jacobians_match_numerical_differentiation() {
        let mut values = Values::new();
        values.insert(
            Key(0),
            Pose3::exp(&Vector6::new(0.1, -0.3, 0.7, 1.0, 2.0, 0.5)),
        );
        values.insert(
            Key(1),
            Pose3::exp(&Vector6::new(0.2, 0.1, 0.9, 1.8, 2.4, 0.4)),
        );
        for lever_arm in [Vector3::zeros(), Vector3::new(0.4, -0.1, 0.3)] {
            let f = AlongTrackFactor::new(
                Key(0),
                Key(1),
                0.75,
                NoiseModel::isotropic(1, 0.02).unwrap(),
            )
            .with_lever_arm(lever_arm);
            assert_linearization_matches(&f, &values);
        }
    }

    #[test]
    fn the_error_is_the_distance_along_the_first_poses_heading() {
        let mut values = Values::new();
        let heading = Pose3::exp(&Vector6::new(
            0.0,
            0.0,
            std::f64::consts::FRAC_PI_2,
            0.0,
            0.0,
            0.0,
        ));
        values.insert(Key(0), heading);
        // One metre along world y is one metre along the first pose's x (it faces +y).
        let ahead = Pose3::new(heading.rot, nalgebra::Vector3::new(0.0, 1.0, 0.0));
        values.insert(Key(1), ahead);
        let f = AlongTrackFactor::new(Key(0), Key(1), 0.8, NoiseModel::unit(1));
        let (e, _) = f.evaluate(&values).unwrap();
        assert!((e[0] - 0.2).abs() < 1e-12);
    }

    #[test]
    fn with_a_lever_arm_a_reversed_pose_measures_between_its_sensors() {
        // Two bodies facing each other 1 m apart, each with its sensor 0.3 m ahead: the
        // sensors are 0.4 m apart.
        let mut values = Values::new();
        values.insert(Key(0), Pose3::identity());
        let facing_back = Pose3::new(
            nalgebra::UnitQuaternion::from_axis_angle(
                &nalgebra::Vector3::z_axis(),
                std::f64::consts::PI,
            ),
            nalgebra::Vector3::new(1.0, 0.0, 0.0),
        );
        values.insert(Key(1), facing_back);
        let f = AlongTrackFactor::new(Key(0), Key(1), 0.0, NoiseModel::unit(1))
            .with_lever_arm(Vector3::new(0.3, 0.0, 0.0));
        let (e, _) = f.evaluate(&values).unwrap();
        assert!((e[0] - 0.4).abs() < 1e-12, "{}", e[0]);
    }
}
