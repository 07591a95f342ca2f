//! The nonlinear factor graph.

use std::collections::HashMap;

use crate::factors::{
    checked_information, validate, Factor, FactorError, InformationForm, LinearFactor, Unusable,
};
use crate::values::{Key, Values};

/// Why a graph cannot be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GraphError {
    /// A factor could not be evaluated or linearised.
    #[error(transparent)]
    Factor(#[from] FactorError),
    /// A part of the graph has no prior (no unary factor): its position is arbitrary.
    #[error("indeterminate system: variable {key} and the {size} variables connected to it have no prior; add a prior to one of them")]
    NoPrior {
        /// The smallest key of that part.
        key: Key,
        /// How many variables it has.
        size: usize,
    },
    /// A value or an error is NaN or infinite.
    #[error("variable {0} is not finite")]
    NotFinite(Key),
    /// A variable no factor touches.
    #[error("indeterminate system: no factor constrains variable {0}")]
    Unconstrained(Key),
}

impl From<Unusable> for GraphError {
    fn from(e: Unusable) -> Self {
        match e {
            Unusable::Factor(e) => GraphError::Factor(e),
            Unusable::NotFinite(key) => GraphError::NotFinite(key),
        }
    }
}

/// Factors over keyed variables; the error is the sum of the factors' errors.
#[derive(Default)]
pub struct FactorGraph {
    factors: Vec<Box<dyn Factor>>,
}

impl FactorGraph {
    /// An empty graph.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a factor; refuses one whose noise model is not its error's dimension or that
    /// names a variable twice ([`validate`]).
    pub fn add(&mut self, factor: impl Factor + 'static) -> Result<(), FactorError> {
        validate(&factor)?;
        self.factors.push(Box::new(factor));
        Ok(())
    }

    /// The factors.
    pub fn factors(&self) -> &[Box<dyn Factor>] {
        &self.factors
    }

    /// Adds every factor of `other`.
    pub fn extend(&mut self, other: FactorGraph) {
        self.factors.extend(other.factors);
    }

    /// The factors, owned.
    pub fn into_factors(self) -> Vec<Box<dyn Factor>> {
        self.factors
    }

    /// Number of factors.
    pub fn len(&self) -> usize {
        self.factors.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.factors.is_empty()
    }

    /// GTSAM's error: `0.5 · Σ‖whitened error‖²` (robust factors add their loss).
    pub fn error(&self, values: &Values) -> Result<f64, GraphError> {
        let mut sum = 0.0;
        for f in &self.factors {
            sum += f.error(values)?;
        }
        Ok(sum)
    }

    /// Every factor linearised at `values`.
    pub fn linearize(&self, values: &Values) -> Result<Vec<LinearFactor>, GraphError> {
        let linear = self
            .factors
            .iter()
            .map(|f| f.linearize(values))
            .collect::<Result<Vec<_>, _>>()?;
        if let Some(l) = linear.iter().find(|l| !l.is_finite()) {
            return Err(GraphError::NotFinite(l.non_finite_key(values)));
        }
        Ok(linear)
    }

    /// Every factor linearised at `values` in information form, as the batch solver takes
    /// it.
    pub fn linearize_information(
        &self,
        values: &Values,
    ) -> Result<Vec<InformationForm>, GraphError> {
        let forms = self
            .factors
            .iter()
            .map(|f| checked_information(f.as_ref(), values));
        Ok(forms.collect::<Result<Vec<_>, _>>()?)
    }

    /// Checks that the problem can have a unique solution as far as its structure shows:
    /// finite values, every variable constrained, every connected part anchored by a prior.
    pub fn check_determined(&self, values: &Values) -> Result<(), GraphError> {
        if let Some((key, _)) = values.iter().find(|(_, v)| !v.is_finite_dyn()) {
            return Err(GraphError::NotFinite(key));
        }
        let index: HashMap<Key, usize> = values
            .iter()
            .enumerate()
            .map(|(i, (k, _))| (k, i))
            .collect();
        let mut parent: Vec<usize> = (0..values.len()).collect();
        let mut anchored = vec![false; values.len()];
        let mut touched = vec![false; values.len()];
        fn root(parent: &mut [usize], mut i: usize) -> usize {
            while parent[i] != i {
                parent[i] = parent[parent[i]];
                i = parent[i];
            }
            i
        }
        for f in &self.factors {
            let ids: Vec<usize> = f
                .keys()
                .iter()
                .map(|k| index.get(k).copied().ok_or(FactorError::MissingValue(*k)))
                .collect::<Result<_, _>>()?;
            for &i in &ids {
                touched[i] = true;
            }
            if let [only] = ids[..] {
                anchored[only] = true;
            }
            for w in ids.windows(2) {
                let (a, b) = (root(&mut parent, w[0]), root(&mut parent, w[1]));
                parent[a] = b;
            }
        }
        let keys: Vec<Key> = values.iter().map(|(k, _)| k).collect();
        if let Some(i) = touched.iter().position(|t| !t) {
            return Err(GraphError::Unconstrained(keys[i]));
        }
        let mut parts: HashMap<usize, (Key, usize, bool)> = HashMap::new();
        for i in 0..keys.len() {
            let r = root(&mut parent, i);
            let part = parts.entry(r).or_insert((keys[i], 0, false));
            part.1 += 1;
            part.2 |= anchored[i];
        }
        let mut unanchored: Vec<_> = parts.into_values().filter(|p| !p.2).collect();
        unanchored.sort_by_key(|p| p.0);
        match unanchored.first() {
            Some(&(key, size, _)) => Err(GraphError::NoPrior {
                key,
                size: size - 1,
            }),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::factors::{BetweenFactor, PriorFactor};
    use crate::noise::NoiseModel;
    use crate::variables::Pose2;

    /// `from⁻¹ · to = pose`, unit noise.
    fn between(from: u64, to: u64, pose: Pose2) -> BetweenFactor<Pose2> {
        BetweenFactor::new(Key(from), Key(to), pose, NoiseModel::unit(3))
    }

    /// A factor on nothing.
    struct OnNothing(NoiseModel);

    impl Factor for OnNothing {
        fn keys(&self) -> &[Key] {
            &[]
        }
        fn dim(&self) -> usize {
            1
        }
        fn noise(&self) -> &NoiseModel {
            &self.0
        }
        fn evaluate(
            &self,
            _: &Values,
        ) -> Result<(nalgebra::DVector<f64>, Vec<nalgebra::DMatrix<f64>>), FactorError> {
            Ok((nalgebra::DVector::zeros(1), Vec::new()))
        }
    }

    #[test]
    fn a_factor_with_a_wrong_noise_or_a_key_twice_or_none_is_refused_when_added() {
        let mut graph = FactorGraph::new();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let wrong = graph.add(PriorFactor::new(Key(0), pose, NoiseModel::unit(2)));
        assert_eq!(
            wrong,
            Err(FactorError::NoiseDimension {
                keys: vec![Key(0)],
                error: 3,
                noise: 2
            })
        );
        let twice = graph.add(between(1, 1, pose));
        assert_eq!(twice, Err(FactorError::DuplicateKey(Key(1))));
        assert_eq!(
            graph.add(OnNothing(NoiseModel::unit(1))),
            Err(FactorError::NoVariables)
        );
        assert!(graph.is_empty(), "nothing refused is kept");
        graph.add(between(0, 1, pose)).unwrap();
        assert_eq!(graph.len(), 1);
    }

    #[test]
    fn not_finite_names_the_variable_that_is_not() {
        let mut graph = FactorGraph::new();
        let pose = Pose2::new(1.0, 0.0, 0.0);
        graph.add(between(0, 1, pose)).unwrap();
        let mut values = Values::new();
        values.insert(Key(0), pose);
        values.insert(Key(1), Pose2::new(f64::NAN, 0.0, 0.0));
        assert_eq!(
            graph.linearize(&values).err(),
            Some(GraphError::NotFinite(Key(1)))
        );
        assert_eq!(
            graph.linearize_information(&values).err(),
            Some(GraphError::NotFinite(Key(1)))
        );
    }
}
