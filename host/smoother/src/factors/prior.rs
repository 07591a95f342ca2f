//! Prior: `e = log(z⁻¹ · x)`.

use nalgebra::{DMatrix, DVector};

use super::{fixed_information, value_of, Dense, Factor, FactorError, InformationForm};
use crate::noise::NoiseModel;
use crate::values::{Key, Values};
use crate::variables::Variable;

/// A prior on one variable: it should be `prior`.
pub struct PriorFactor<G> {
    keys: [Key; 1],
    prior: G,
    noise: NoiseModel,
}

impl<G: Variable> PriorFactor<G> {
    /// `key` should be `prior`, with `noise`.
    pub fn new(key: Key, prior: G, noise: NoiseModel) -> Self {
        Self {
            keys: [key],
            prior,
            noise,
        }
    }
}

impl<G: Variable> Factor for PriorFactor<G> {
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
        let (e, [j]) = self.fixed(values)?;
        Ok((e.dynamic_vector(), vec![j.dynamic()]))
    }

    fn linearize_information(&self, values: &Values) -> Result<InformationForm, FactorError> {
        let (e, jacobians) = self.fixed(values)?;
        fixed_information(&self.keys, e.entries(), jacobians, &self.noise)
    }
}

impl<G: Variable> PriorFactor<G> {
    /// The error alone, at its fixed size.
    fn fixed_error(&self, values: &Values) -> Result<G::Tangent, FactorError> {
        let x: G = value_of(values, self.keys[0])?;
        Ok(self.prior.inverse().compose(&x).log())
    }

    /// The error and its Jacobian, at their fixed size.
    fn fixed(&self, values: &Values) -> Result<(G::Tangent, [G::TangentMap; 1]), FactorError> {
        let e = self.fixed_error(values)?;
        Ok((e, [G::right_jacobian_inverse(&e)]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::factors::assert_linearization_matches;
    use crate::variables::{Pose2, Pose3};
    use nalgebra::{Vector3, Vector6};

    #[test]
    fn prior_jacobians_match_numerical_differentiation() {
        let mut values = Values::new();
        values.insert(Key(0), Pose2::new(1.0, 2.0, 2.5));
        values.insert(
            Key(1),
            Pose3::exp(&Vector6::new(0.4, -1.2, 0.3, 1.0, 2.0, 3.0)),
        );
        let f2 = PriorFactor::new(
            Key(0),
            Pose2::exp(&Vector3::new(0.2, 0.1, -2.0)),
            NoiseModel::unit(3),
        );
        let f3 = PriorFactor::new(Key(1), Pose3::identity(), NoiseModel::unit(6));
        for f in [&f2 as &dyn Factor, &f3] {
            assert_linearization_matches(f, &values);
        }
    }
}
