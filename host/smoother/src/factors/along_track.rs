//! Along-track: `e = x(X_a⁻¹ · X_b) − z`, the distance `X_b` lies ahead of `X_a` along `X_a`'s
//! body x axis.
//!
//! One factor serves two sensors: the rig's wheel encoder, which measures distance along the
//! body's x axis only, and the GPR model, which predicts the along-track shift between two
//! submaps of the same ground (the paper's Eq. 8 restricted to x), each with its own (fixed
//! or per-match) standard deviation.

use nalgebra::{DMatrix, DVector};

use super::{value_of, Factor, FactorError};
use crate::noise::NoiseModel;
use crate::values::{Key, Values};
use crate::variables::so3;
use crate::variables::Pose3;

/// A measured along-track distance between two poses.
pub struct AlongTrackFactor {
    keys: [Key; 2],
    distance_m: f64,
    noise: NoiseModel,
}

impl AlongTrackFactor {
    /// `to` lies `distance_m` ahead of `from` along `from`'s x axis, with `noise` (1-D).
    pub fn new(from: Key, to: Key, distance_m: f64, noise: NoiseModel) -> Self {
        Self {
            keys: [from, to],
            distance_m,
            noise,
        }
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

    fn noise(&self) -> &NoiseModel {
        &self.noise
    }

    fn evaluate(&self, values: &Values) -> Result<(DVector<f64>, Vec<DMatrix<f64>>), FactorError> {
        let a: Pose3 = value_of(values, self.keys[0])?;
        let b: Pose3 = value_of(values, self.keys[1])?;
        let relative = a.between(&b);
        let t = relative.t;
        let e = DVector::from_element(1, t.x - self.distance_m);
        // Tangent order (ω, ρ). Perturbing a: t ↦ t − ρ_a − ω_a × t; perturbing b: t ↦ t + R ρ_b.
        let dt_dw_a = so3::hat(&t);
        let rotation = relative.rot.to_rotation_matrix().into_inner();
        let mut ja = DMatrix::zeros(1, 6);
        let mut jb = DMatrix::zeros(1, 6);
        for k in 0..3 {
            ja[(0, k)] = dt_dw_a[(0, k)];
            ja[(0, 3 + k)] = if k == 0 { -1.0 } else { 0.0 };
            jb[(0, 3 + k)] = rotation[(0, k)];
        }
        Ok((e, vec![ja, jb]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::factors::numerical_jacobians;
    use crate::variables::Variable;
    use nalgebra::Vector6;

    #[test]
    fn along_track_jacobians_match_numerical_differentiation() {
        let mut values = Values::new();
        values.insert(
            Key(0),
            Variable::Pose3(Pose3::exp(&Vector6::new(0.1, -0.3, 0.7, 1.0, 2.0, 0.5))),
        );
        values.insert(
            Key(1),
            Variable::Pose3(Pose3::exp(&Vector6::new(0.2, 0.1, 0.9, 1.8, 2.4, 0.4))),
        );
        let f = AlongTrackFactor::new(
            Key(0),
            Key(1),
            0.75,
            NoiseModel::isotropic(1, 0.02).unwrap(),
        );
        let analytic = f.evaluate(&values).unwrap().1;
        let numeric = numerical_jacobians(&f, &values);
        for (a, n) in analytic.iter().zip(&numeric) {
            assert!((a - n).abs().max() < 1e-6, "{a}\n{n}");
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
        values.insert(Key(0), Variable::Pose3(heading));
        // One metre along world y is one metre along the first pose's x (it faces +y).
        let ahead = Pose3::new(heading.rot, nalgebra::Vector3::new(0.0, 1.0, 0.0));
        values.insert(Key(1), Variable::Pose3(ahead));
        let f = AlongTrackFactor::new(Key(0), Key(1), 0.8, NoiseModel::unit(1));
        let (e, _) = f.evaluate(&values).unwrap();
        assert!((e[0] - 0.2).abs() < 1e-12);
    }
}
