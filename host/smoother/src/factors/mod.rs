//! Factors: each a small struct with one line of maths, its error and analytic Jacobians.

mod along_track;
mod between;
mod body_velocity;
mod combined_imu;
mod ground_offset;
mod information;
mod marginal;
mod prior;

pub use along_track::AlongTrackFactor;
pub use between::BetweenFactor;
pub use body_velocity::BodyVelocityFactor;
pub use combined_imu::CombinedImuFactor;
pub use ground_offset::GroundOffsetFactor;
pub use information::{checked_information, InformationForm, Unusable};
pub use marginal::MarginalFactor;
pub use prior::PriorFactor;

use nalgebra::{DMatrix, DVector, SMatrix, SVector};

use crate::noise::NoiseModel;
use crate::values::{Key, Values};
use crate::variables::Variable;

/// Why a factor could not be evaluated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FactorError {
    /// A key the factor needs has no value.
    #[error("variable {0} has no value")]
    MissingValue(Key),
    /// The noise model's dimension is not the error's.
    #[error("a factor on {keys:?} has a {error}-dimensional error but a {noise}-dimensional noise model")]
    NoiseDimension {
        /// The factor's variables.
        keys: Vec<Key>,
        /// Its error's dimension.
        error: usize,
        /// Its noise model's.
        noise: usize,
    },
    /// A factor names no variable.
    #[error("a factor names no variable")]
    NoVariables,
    /// A factor names one variable twice.
    #[error("a factor names variable {0} twice")]
    DuplicateKey(Key),
    /// A factor's Jacobians do not match its variables and error (a factor's own bug).
    #[error(
        "a factor on variable {0} gave Jacobians whose shapes do not match its variables and error"
    )]
    BadLinearization(Key),
    /// The value has another type than the factor expects.
    #[error("variable {key} is a {found}, the factor expects a {expected}")]
    WrongType {
        /// The variable.
        key: Key,
        /// What it holds.
        found: &'static str,
        /// What the factor needs.
        expected: &'static str,
    },
}

/// Checks what a factor's maths cannot: that its noise model has its error's dimension and
/// that it names some variables, each once.
pub fn validate(factor: &dyn Factor) -> Result<(), FactorError> {
    let keys = factor.keys();
    if keys.is_empty() {
        return Err(FactorError::NoVariables);
    }
    let twice = (1..keys.len()).find(|&i| keys[..i].contains(&keys[i]));
    if let Some(i) = twice {
        return Err(FactorError::DuplicateKey(keys[i]));
    }
    if factor.noise().dim() != factor.dim() {
        return Err(FactorError::NoiseDimension {
            keys: keys.to_vec(),
            error: factor.dim(),
            noise: factor.noise().dim(),
        });
    }
    Ok(())
}

/// A factor linearised at the current values: whitened error `b` and Jacobians `A`, so that
/// the local problem is `min ‖A δ + b‖²`.
#[derive(Debug, Clone)]
pub struct LinearFactor {
    /// The variables, in the order of `jacobians`.
    pub keys: Vec<Key>,
    /// Whitened error.
    pub error: DVector<f64>,
    /// Whitened Jacobians, one per key.
    pub jacobians: Vec<DMatrix<f64>>,
}

impl LinearFactor {
    /// True when its error and every Jacobian are finite.
    pub fn is_finite(&self) -> bool {
        self.error.iter().all(|v| v.is_finite())
            && self
                .jacobians
                .iter()
                .all(|j| j.iter().all(|v| v.is_finite()))
    }

    /// The variable to name when it is not finite: the first whose value at `values` is not
    /// finite, else the first whose Jacobian is not, else its first (the error alone is not).
    pub fn non_finite_key(&self, values: &Values) -> Key {
        let bad_value = |k: &Key| values.get_dyn(*k).is_some_and(|v| !v.is_finite_dyn());
        let bad_jacobian = |(_, j): &(&Key, &DMatrix<f64>)| j.iter().any(|v| !v.is_finite());
        self.keys
            .iter()
            .copied()
            .find(bad_value)
            .or_else(|| {
                let mut pairs = self.keys.iter().zip(&self.jacobians);
                pairs.find(bad_jacobian).map(|(k, _)| *k)
            })
            .unwrap_or(self.keys[0])
    }
}

/// A factor of the graph.
pub trait Factor: Send + Sync {
    /// The variables it constrains.
    fn keys(&self) -> &[Key];

    /// The dimension of its error.
    fn dim(&self) -> usize;

    /// Its noise model.
    fn noise(&self) -> &NoiseModel;

    /// The raw (unwhitened) error at `values`, and its Jacobians, one per key, with respect
    /// to right perturbations of the variables.
    fn evaluate(&self, values: &Values) -> Result<(DVector<f64>, Vec<DMatrix<f64>>), FactorError>;

    /// The raw error alone; factors override it when their Jacobians cost more than it.
    fn error_vector(&self, values: &Values) -> Result<DVector<f64>, FactorError> {
        Ok(self.evaluate(values)?.0)
    }

    /// Its share of the graph error: `0.5‖whitened error‖²` (or the robust loss).
    fn error(&self, values: &Values) -> Result<f64, FactorError> {
        Ok(self.noise().loss(&self.error_vector(values)?))
    }

    /// The velocities among its variables that belong to one of its poses, as
    /// `(velocity, pose)`: a marginal keeps such a velocity in its pose's body frame.
    fn body_velocities(&self) -> Vec<(Key, Key)> {
        Vec::new()
    }

    /// The whitened linearisation at `values`.
    fn linearize(&self, values: &Values) -> Result<LinearFactor, FactorError> {
        let (mut error, mut jacobians) = self.evaluate(values)?;
        self.noise().whiten_system(&mut error, &mut jacobians);
        Ok(LinearFactor {
            keys: self.keys().to_vec(),
            error,
            jacobians,
        })
    }

    /// The whitened linearisation at `values` in information form, as elimination takes
    /// it. Every factor of a fixed size overrides it to build it from its fixed-size
    /// Jacobians.
    fn linearize_information(&self, values: &Values) -> Result<InformationForm, FactorError> {
        InformationForm::from_linear(&self.linearize(values)?)
    }
}

/// A fixed-size matrix or vector, stored by a [`LinearFactor`] as a dynamic one.
pub trait Dense: Copy {
    /// How many entries it holds.
    const LEN: usize;
    /// As a dynamic matrix.
    fn dynamic(&self) -> DMatrix<f64>;
    /// Its entries, column-major, as a dynamic vector.
    fn dynamic_vector(&self) -> DVector<f64>;
    /// Its entries, column-major.
    fn entries(&self) -> &[f64];
    /// Its entries, column-major, to change.
    fn entries_mut(&mut self) -> &mut [f64];
    /// The matrix of these entries, column-major (as many as it holds).
    fn from_entries(entries: &[f64]) -> Self;
    /// The information form on `keys` of the system with raw error `error` (a column of
    /// this matrix's height) and these Jacobians, whitened by `noise`; `None` where
    /// `noise` or `error` has another height.
    fn information_form<const K: usize>(
        keys: &[Key; K],
        error: &[f64],
        jacobians: [Self; K],
        noise: &NoiseModel,
    ) -> Option<InformationForm>;
}

impl<const R: usize, const C: usize> Dense for SMatrix<f64, R, C> {
    const LEN: usize = R * C;
    fn dynamic(&self) -> DMatrix<f64> {
        DMatrix::from_column_slice(R, C, self.as_slice())
    }
    fn dynamic_vector(&self) -> DVector<f64> {
        DVector::from_column_slice(self.as_slice())
    }
    fn entries(&self) -> &[f64] {
        self.as_slice()
    }
    fn entries_mut(&mut self) -> &mut [f64] {
        self.as_mut_slice()
    }
    fn from_entries(entries: &[f64]) -> Self {
        Self::from_column_slice(entries)
    }
    fn information_form<const K: usize>(
        keys: &[Key; K],
        error: &[f64],
        jacobians: [Self; K],
        noise: &NoiseModel,
    ) -> Option<InformationForm> {
        let error = (error.len() == R).then(|| SVector::<f64, R>::from_column_slice(error))?;
        InformationForm::from_fixed(keys, error, jacobians, noise)
    }
}

/// The information form of a factor's fixed-size linearisation, or why its noise model
/// cannot whiten it.
fn fixed_information<M: Dense, const K: usize>(
    keys: &[Key; K],
    error: &[f64],
    jacobians: [M; K],
    noise: &NoiseModel,
) -> Result<InformationForm, FactorError> {
    let form = M::information_form(keys, error, jacobians, noise);
    form.ok_or_else(|| noise_dimension(keys, error.len(), noise))
}

/// The information form of a factor's fixed-size linearisation whose Jacobians (one per
/// key, column-major, as [`Dense`] entries) have several widths, or why its noise model
/// cannot whiten it.
fn raw_information<const R: usize>(
    keys: &[Key],
    error: SVector<f64, R>,
    jacobians: &mut [&mut [f64]],
    noise: &NoiseModel,
) -> Result<InformationForm, FactorError> {
    let form = InformationForm::from_raw(keys, error, jacobians, noise);
    form.ok_or_else(|| noise_dimension(keys, R, noise))
}

/// The error for a noise model that is not of the error's dimension.
fn noise_dimension(keys: &[Key], error: usize, noise: &NoiseModel) -> FactorError {
    FactorError::NoiseDimension {
        keys: keys.to_vec(),
        error,
        noise: noise.dim(),
    }
}

/// The value of `key` as a `G`.
fn value_of<V: Variable>(values: &Values, key: Key) -> Result<V, FactorError> {
    let v = values.get_dyn(key).ok_or(FactorError::MissingValue(key))?;
    v.downcast().copied().ok_or(FactorError::WrongType {
        key,
        found: v.kind(),
        expected: V::NAME,
    })
}

/// Asserts that a factor's analytic Jacobians at `values` match central differences, and
/// that its error and information form are those of its dynamic linearisation.
#[cfg(test)]
pub(crate) fn assert_linearization_matches(factor: &dyn Factor, values: &Values) {
    let analytic = factor.evaluate(values).unwrap().1;
    let numeric = numerical_jacobians(factor, values);
    for (a, n) in analytic.iter().zip(&numeric) {
        assert!((a - n).abs().max() < 1e-6, "{a}\n{n}");
    }
    let loss = factor.noise().loss(&factor.error_vector(values).unwrap());
    let error = factor.error(values).unwrap();
    assert!(
        (error - loss).abs() <= 1e-12 * (1.0 + loss),
        "{error} vs {loss}"
    );
    let ours = factor.linearize_information(values).unwrap();
    let dynamic = InformationForm::from_linear(&factor.linearize(values).unwrap()).unwrap();
    assert_eq!(ours.offsets, dynamic.offsets);
    let pairs = ours.information.iter().chain(&ours.linear);
    for (a, b) in pairs.zip(dynamic.information.iter().chain(&dynamic.linear)) {
        assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
    }
}

/// Jacobians by central differences, for tests of every factor's analytic ones.
#[cfg(test)]
pub(crate) fn numerical_jacobians(factor: &dyn Factor, values: &Values) -> Vec<DMatrix<f64>> {
    let h = 1e-6;
    let (e0, _) = factor.evaluate(values).unwrap();
    factor
        .keys()
        .iter()
        .map(|&key| {
            let x = values.get_dyn(key).unwrap();
            let mut j = DMatrix::zeros(e0.len(), x.dim());
            for k in 0..x.dim() {
                let mut d = vec![0.0; x.dim()];
                d[k] = h;
                let mut plus = values.clone();
                plus.insert_dyn(key, x.retract_dyn(&d));
                d[k] = -h;
                let mut minus = values.clone();
                minus.insert_dyn(key, x.retract_dyn(&d));
                let diff = factor.evaluate(&plus).unwrap().0 - factor.evaluate(&minus).unwrap().0;
                j.set_column(k, &(diff / (2.0 * h)));
            }
            j
        })
        .collect()
}
