//! Between: `e = log(z⁻¹ · x₁⁻¹ · x₂)`, the odometry and loop-closure factor.

use nalgebra::{DMatrix, DVector};

use super::{fixed_information, value_of, Dense, Factor, FactorError, InformationForm};
use crate::noise::NoiseModel;
use crate::values::{Key, Values};
use crate::variables::Variable;

/// A measured relative pose between two variables.
pub struct BetweenFactor<G> {
    keys: [Key; 2],
    measured: G,
    noise: NoiseModel,
}

impl<G: Variable> BetweenFactor<G> {
    /// `from⁻¹ · to` should be `measured`, with `noise`.
    pub fn new(from: Key, to: Key, measured: G, noise: NoiseModel) -> Self {
        Self {
            keys: [from, to],
            measured,
            noise,
        }
    }

    /// The measured relative pose.
    pub fn measured(&self) -> &G {
        &self.measured
    }
}

impl<G: Variable> Factor for BetweenFactor<G> {
    fn keys(&self) -> &[Key] {
        &self.keys
    }

    fn dim(&self) -> usize {
        G::DIM
    }

    fn noise(&self) -> &NoiseModel {
        &self.noise
    }

    fn error_vector(&self, values: &Values) -> Result<DVector<f64>, FactorError> {
        Ok(self.fixed_error(values)?.dynamic_vector())
    }

    fn error(&self, values: &Values) -> Result<f64, FactorError> {
        Ok(self
            .noise
            .loss_in_place(self.fixed_error(values)?.entries_mut()))
    }

    fn evaluate(&self, values: &Values) -> Result<(DVector<f64>, Vec<DMatrix<f64>>), FactorError> {
        let (e, [j1, j2]) = self.fixed(values)?;
        Ok((e.dynamic_vector(), vec![j1.dynamic(), j2.dynamic()]))
    }

    fn linearize_information(&self, values: &Values) -> Result<InformationForm, FactorError> {
        let (e, jacobians) = self.fixed(values)?;
        fixed_information(&self.keys, e.entries(), jacobians, &self.noise)
    }
}

impl<G: Variable> BetweenFactor<G> {
    /// `x₁⁻¹ · x₂`.
    fn relative(&self, values: &Values) -> Result<G, FactorError> {
        let x1: G = value_of(values, self.keys[0])?;
        let x2: G = value_of(values, self.keys[1])?;
        Ok(x1.inverse().compose(&x2))
    }

    /// The error at the relative pose `x₁⁻¹ · x₂`.
    fn error_at(&self, relative: &G) -> G::Tangent {
        self.measured.inverse().compose(relative).log()
    }

    /// The error alone, at its fixed size.
    fn fixed_error(&self, values: &Values) -> Result<G::Tangent, FactorError> {
        Ok(self.error_at(&self.relative(values)?))
    }

    /// The error and its Jacobians, at their fixed size.
    fn fixed(&self, values: &Values) -> Result<(G::Tangent, [G::TangentMap; 2]), FactorError> {
        let relative = self.relative(values)?;
        let e = self.error_at(&relative);
        let jr_inv = G::right_jacobian_inverse(&e);
        // Perturbing x₁ on the right moves the relative pose by -Ad(relative⁻¹) δ₁.
        let j1 = -(jr_inv * relative.inverse().adjoint());
        Ok((e, [j1, jr_inv]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::factors::assert_linearization_matches;
    use crate::variables::{Pose2, Pose3};
    use nalgebra::{Vector3, Vector6};

    #[test]
    fn between_jacobians_match_numerical_differentiation() {
        let mut values = Values::new();
        values.insert(Key(0), Pose2::new(1.0, 2.0, 2.5));
        values.insert(Key(1), Pose2::new(-1.0, 0.5, -2.9));
        values.insert(
            Key(2),
            Pose3::exp(&Vector6::new(0.4, -1.2, 0.3, 1.0, 2.0, 3.0)),
        );
        values.insert(
            Key(3),
            Pose3::exp(&Vector6::new(-2.0, 0.5, 0.9, -1.0, 0.0, 2.0)),
        );
        let f2 = BetweenFactor::new(
            Key(0),
            Key(1),
            Pose2::exp(&Vector3::new(0.3, -0.2, 1.0)),
            NoiseModel::unit(3),
        );
        let f3 = BetweenFactor::new(
            Key(2),
            Key(3),
            Pose3::exp(&Vector6::new(0.1, 0.2, -0.3, 0.5, 0.5, 0.5)),
            NoiseModel::unit(6),
        );
        for f in [&f2 as &dyn Factor, &f3] {
            assert_linearization_matches(f, &values);
        }
    }

    #[test]
    fn a_wrong_variable_type_is_a_clear_error() {
        let mut values = Values::new();
        values.insert(Key(0), Pose2::identity());
        values.insert(Key(1), Pose3::identity());
        let f = BetweenFactor::new(Key(0), Key(1), Pose2::identity(), NoiseModel::unit(3));
        let err = f.evaluate(&values).unwrap_err();
        assert_eq!(
            err.to_string(),
            "variable 1 is a Pose3, the factor expects a Pose2"
        );
    }
}
