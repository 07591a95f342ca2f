//! Marginal: what marginalising variables leaves on the variables they touched,
//! `e = R · local(θ₀, x) − d`, a Gaussian fixed at the values `θ₀` it was made at (GTSAM's
//! `LinearContainerFactor`).

use nalgebra::{DMatrix, DVector, SymmetricEigen, Vector3};

use super::{value_of, Factor, FactorError, LieGroup};
use crate::imu::ImuBias;
use crate::noise::NoiseModel;
use crate::values::{Key, Values};
use crate::variables::{Pose2, Pose3, Variable};

/// The Gaussian that marginalised variables left on their neighbours, in square-root form
/// about the linearisation point it was computed at.
pub struct MarginalFactor {
    keys: Vec<Key>,
    /// Where it was linearised, one value per key.
    origins: Vec<Variable>,
    /// `R`, its columns in the keys' order.
    r: DMatrix<f64>,
    d: DVector<f64>,
    noise: NoiseModel,
}

impl MarginalFactor {
    /// The Gaussian `½ δᵀ H δ + gᵀ δ` over `keys` (their tangent spaces at `origins`,
    /// stacked), kept in the directions `H` constrains: `R = Λ^½ Vᵀ` over the eigenvalues
    /// above round-off. `None` when it constrains nothing.
    pub fn from_information(
        keys: Vec<Key>,
        origins: Vec<Variable>,
        information: DMatrix<f64>,
        linear: &DVector<f64>,
    ) -> Option<Self> {
        let eigen = SymmetricEigen::new(information);
        let largest = eigen.eigenvalues.iter().copied().fold(0.0, f64::max);
        let floor = f64::EPSILON * eigen.eigenvalues.len() as f64 * largest;
        let kept: Vec<usize> = (0..eigen.eigenvalues.len())
            .filter(|&i| eigen.eigenvalues[i] > floor)
            .collect();
        if kept.is_empty() {
            return None;
        }
        let n = eigen.eigenvalues.len();
        let r = DMatrix::from_fn(kept.len(), n, |row, col| {
            let i = kept[row];
            eigen.eigenvalues[i].sqrt() * eigen.eigenvectors[(col, i)]
        });
        // ½‖Rδ − d‖² = ½ δᵀHδ − dᵀRδ + c, so Rᵀd = −g.
        let d = DVector::from_fn(kept.len(), |row, _| {
            let i = kept[row];
            -eigen.eigenvectors.column(i).dot(linear) / eigen.eigenvalues[i].sqrt()
        });
        let noise = NoiseModel::unit(kept.len());
        Some(Self {
            keys,
            origins,
            r,
            d,
            noise,
        })
    }
}

impl Factor for MarginalFactor {
    fn keys(&self) -> &[Key] {
        &self.keys
    }

    fn dim(&self) -> usize {
        self.r.nrows()
    }

    fn noise(&self) -> &NoiseModel {
        &self.noise
    }

    fn evaluate(&self, values: &Values) -> Result<(DVector<f64>, Vec<DMatrix<f64>>), FactorError> {
        let mut error = -self.d.clone();
        let mut jacobians = Vec::with_capacity(self.keys.len());
        let mut column = 0;
        for (&key, origin) in self.keys.iter().zip(&self.origins) {
            let (delta, j) = local(origin, values, key)?;
            let block = self.r.columns(column, delta.len());
            error += block * &delta;
            jacobians.push(block * j);
            column += delta.len();
        }
        Ok((error, jacobians))
    }
}

/// `log(origin⁻¹ x)` for the value of `key`, and its Jacobian in `x` (as a prior's).
fn local(
    origin: &Variable,
    values: &Values,
    key: Key,
) -> Result<(DVector<f64>, DMatrix<f64>), FactorError> {
    fn of<G: LieGroup>(
        origin: &G,
        values: &Values,
        key: Key,
    ) -> Result<(DVector<f64>, DMatrix<f64>), FactorError> {
        let x: G = value_of(values, key)?;
        let delta = origin.inverse().compose(&x).log();
        let j = G::right_jacobian_inverse(&delta);
        Ok((delta, j))
    }
    match origin {
        Variable::Pose2(p) => of::<Pose2>(p, values, key),
        Variable::Pose3(p) => of::<Pose3>(p, values, key),
        Variable::Velocity(v) => of::<Vector3<f64>>(v, values, key),
        Variable::ImuBias(b) => of::<ImuBias>(b, values, key),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::factors::assert_jacobians_match;
    use nalgebra::Vector6;

    #[test]
    fn its_quadratic_is_the_gaussian_it_was_made_from_and_its_jacobians_are_right() {
        let (a, b) = (Key(1), Key(2));
        let origin_a = Pose3::exp(&Vector6::new(0.1, -0.2, 0.3, 1.0, 2.0, 3.0));
        let origin_b = Vector3::new(0.5, 0.0, -1.0);
        // A rank-deficient H: 9 variables, 5 directions constrained.
        let m = DMatrix::from_fn(5, 9, |i, j| ((i * 7 + j * 3) % 11) as f64 - 5.0);
        let h = m.transpose() * &m;
        let g = m.transpose() * DVector::from_fn(5, |i, _| i as f64 - 2.0);
        let f = MarginalFactor::from_information(
            vec![a, b],
            vec![Variable::Pose3(origin_a), Variable::Velocity(origin_b)],
            h.clone(),
            &g,
        )
        .unwrap();
        assert_eq!(f.dim(), 5);
        let step = DVector::from_fn(9, |i, _| 0.01 * (i as f64 - 4.0));
        let mut values = Values::new();
        values.insert(
            a,
            Variable::Pose3(origin_a.retract(&Vector6::from_column_slice(&step.as_slice()[..6]))),
        );
        values.insert(
            b,
            Variable::Velocity(origin_b + Vector3::from_column_slice(&step.as_slice()[6..])),
        );
        let mut at_origin = Values::new();
        at_origin.insert(a, Variable::Pose3(origin_a));
        at_origin.insert(b, Variable::Velocity(origin_b));
        // The error differs from ½δᵀHδ + gᵀδ by a constant.
        let quadratic = 0.5 * step.dot(&(&h * &step)) + g.dot(&step);
        let moved = f.error(&values).unwrap() - f.error(&at_origin).unwrap();
        assert!((moved - quadratic).abs() < 1e-12, "{moved} vs {quadratic}");
        assert_jacobians_match(&f, &values);
        let far = DVector::from_fn(9, |i, _| 0.3 * (i as f64 - 4.0));
        let mut values_far = Values::new();
        values_far.insert(
            a,
            Variable::Pose3(origin_a.retract(&Vector6::from_column_slice(&far.as_slice()[..6]))),
        );
        values_far.insert(
            b,
            Variable::Velocity(origin_b + Vector3::from_column_slice(&far.as_slice()[6..])),
        );
        assert_jacobians_match(&f, &values_far);
        let bias = ImuBias {
            accel: Vector3::new(0.1, 0.2, 0.3),
            gyro: Vector3::new(0.01, 0.02, 0.03),
        };
        let fb = MarginalFactor::from_information(
            vec![a],
            vec![Variable::ImuBias(bias)],
            DMatrix::identity(6, 6),
            &DVector::zeros(6),
        )
        .unwrap();
        let mut vb = Values::new();
        vb.insert(
            a,
            Variable::ImuBias(ImuBias {
                accel: Vector3::new(0.5, 0.2, 0.3),
                gyro: Vector3::new(0.01, 0.22, 0.03),
            }),
        );
        assert_jacobians_match(&fb, &vb);
        assert!(MarginalFactor::from_information(
            vec![b],
            vec![Variable::Velocity(origin_b)],
            DMatrix::zeros(3, 3),
            &DVector::zeros(3),
        )
        .is_none());
    }
}
