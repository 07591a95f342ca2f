//! Marginal: what marginalising variables leaves on the variables they touched,
//! `e = R · local(θ₀, x) − d`, a Gaussian fixed at the values `θ₀` it was made at (GTSAM's
//! `LinearContainerFactor`), in a chart where a turn of the whole trajectory about the
//! vertical leaves a vehicle's velocity unchanged.

use nalgebra::{DMatrix, DVector, Matrix3, SymmetricEigen, Vector3};

use super::{value_of, Factor, FactorError};
use crate::noise::NoiseModel;
use crate::values::{Key, Values};
use crate::variables::{so3, AnyVariable, Pose3};

/// The Gaussian that marginalised variables left on their neighbours, in square-root form
/// about the linearisation point it was computed at.
///
/// A velocity that belongs to one of its poses (the pairs a factor names with
/// [`Factor::body_velocities`]) is kept in that pose's body frame, `Rᵀ v`, not in the
/// navigation frame. The heading of an IMU chain is not observable: were the marginal to
/// hold the velocity fixed in the navigation frame, a later turn of the window's estimate
/// would meet that velocity information as heading information no measurement gave.
pub struct MarginalFactor {
    keys: Vec<Key>,
    /// Where it was linearised, one value per key.
    origins: Vec<Box<dyn AnyVariable>>,
    /// For a velocity kept in a pose's body frame, that pose's index in `keys`.
    frames: Vec<Option<usize>>,
    /// `R`, its columns in the keys' order.
    r: DMatrix<f64>,
    d: DVector<f64>,
    noise: NoiseModel,
}

impl MarginalFactor {
    /// The Gaussian `½ δᵀ H δ + gᵀ δ` over `keys` (their tangent spaces at `origins`,
    /// stacked, a velocity's in the navigation frame), with the `(velocity, pose)` pairs of
    /// `body_velocities` among its keys moved to the body frame, kept in the directions `H`
    /// constrains: `R = Λ^½ Vᵀ` over the eigenvalues above round-off. `None` when it
    /// constrains nothing.
    pub fn from_information(
        keys: Vec<Key>,
        origins: Vec<Box<dyn AnyVariable>>,
        information: DMatrix<f64>,
        linear: &DVector<f64>,
        body_velocities: &[(Key, Key)],
    ) -> Option<Self> {
        let frames: Vec<Option<usize>> = keys
            .iter()
            .map(|k| {
                let pose = body_velocities.iter().find(|(v, _)| v == k)?.1;
                let j = keys.iter().position(|&p| p == pose)?;
                origins[j].downcast::<Pose3>().is_some().then_some(j)
            })
            .collect();
        // δ_body = T δ_nav: the quadratic in the body chart is T⁻ᵀ H T⁻¹, its gradient T⁻ᵀ g.
        let t = body_chart(&origins, &frames);
        let t_inv = t.try_inverse()?;
        let information = t_inv.transpose() * information * &t_inv;
        let linear = t_inv.transpose() * linear;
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
            -eigen.eigenvectors.column(i).dot(&linear) / eigen.eigenvalues[i].sqrt()
        });
        let noise = NoiseModel::unit(kept.len());
        Some(Self {
            keys,
            origins,
            frames,
            r,
            d,
            noise,
        })
    }
}

/// Where each key's tangent block starts, and the total.
fn offsets(origins: &[Box<dyn AnyVariable>]) -> Vec<usize> {
    crate::linear::offsets(origins.iter().map(|o| o.dim()))
}

/// The Jacobian at the origins of the body chart in the navigation one:
/// `δ(Rᵀv) = Rᵀ δv + [Rᵀv]× δθ` for a velocity kept in its pose's frame, the identity
/// elsewhere.
fn body_chart(origins: &[Box<dyn AnyVariable>], frames: &[Option<usize>]) -> DMatrix<f64> {
    let at = offsets(origins);
    let mut t = DMatrix::identity(at[at.len() - 1], at[at.len() - 1]);
    for (k, frame) in frames.iter().enumerate() {
        let (Some(j), Some(v)) = (frame, origins[k].downcast::<Vector3<f64>>()) else {
            continue;
        };
        let Some(pose) = origins[*j].downcast::<Pose3>() else {
            continue;
        };
        let rt = rotation(pose).transpose();
        t.view_mut((at[k], at[k]), (3, 3)).copy_from(&rt);
        t.view_mut((at[k], at[*j]), (3, 3))
            .copy_from(&so3::hat(&(rt * v)));
    }
    t
}

fn rotation(pose: &Pose3) -> Matrix3<f64> {
    pose.rot.to_rotation_matrix().into_inner()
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
        let at = offsets(&self.origins);
        let mut error = -self.d.clone();
        let mut jacobians: Vec<DMatrix<f64>> = self
            .origins
            .iter()
            .map(|o| DMatrix::zeros(self.r.nrows(), o.dim()))
            .collect();
        for (k, (&key, origin)) in self.keys.iter().zip(&self.origins).enumerate() {
            let block = self.r.columns(at[k], origin.dim());
            match (self.frames[k], origin.downcast::<Vector3<f64>>()) {
                (Some(j), Some(v0)) => {
                    let (Some(pose0), pose_key) =
                        (self.origins[j].downcast::<Pose3>(), self.keys[j])
                    else {
                        unreachable!("a frame is a pose");
                    };
                    let (pose, v): (Pose3, Vector3<f64>) =
                        (value_of(values, pose_key)?, value_of(values, key)?);
                    let rt = rotation(&pose).transpose();
                    let body = rt * v;
                    error += block * (body - rotation(pose0).transpose() * v0);
                    jacobians[k] += block * DMatrix::from_column_slice(3, 3, rt.as_slice());
                    let turn = block * DMatrix::from_column_slice(3, 3, so3::hat(&body).as_slice());
                    let mut rotation_columns = jacobians[j].columns_mut(0, 3);
                    rotation_columns += turn;
                }
                _ => {
                    let (delta, j) = local(origin.as_ref(), values, key)?;
                    error += block * &delta;
                    jacobians[k] += block * j;
                }
            }
        }
        Ok((error, jacobians))
    }
}

/// `log(origin⁻¹ x)` for the value of `key`, and its Jacobian in `x` (as a prior's).
fn local(
    origin: &dyn AnyVariable,
    values: &Values,
    key: Key,
) -> Result<(DVector<f64>, DMatrix<f64>), FactorError> {
    let x = values.get_dyn(key).ok_or(FactorError::MissingValue(key))?;
    origin.local_dyn(x).ok_or(FactorError::WrongType {
        key,
        found: x.kind(),
        expected: origin.kind(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::factors::assert_linearization_matches;
    use crate::variables::Variable;
    use nalgebra::Vector6;

    /// A rank-deficient Gaussian over a pose and a velocity: 9 variables, 5 directions.
    fn gaussian() -> (DMatrix<f64>, DVector<f64>) {
        let m = DMatrix::from_fn(5, 9, |i, j| ((i * 7 + j * 3) % 11) as f64 - 5.0);
        let g = m.transpose() * DVector::from_fn(5, |i, _| i as f64 - 2.0);
        (m.transpose() * &m, g)
    }

    fn origins() -> (Pose3, Vector3<f64>) {
        (
            Pose3::exp(&Vector6::new(0.1, -0.2, 0.3, 1.0, 2.0, 3.0)),
            Vector3::new(0.5, 0.0, -1.0),
        )
    }

    fn values(pose: Pose3, velocity: Vector3<f64>) -> Values {
        let mut values = Values::new();
        values.insert(Key(1), pose);
        values.insert(Key(2), velocity);
        values
    }

    /// The factor of the Gaussian, the velocity in its pose's frame when `body`.
    fn factor(body: bool) -> MarginalFactor {
        let (h, g) = gaussian();
        let (pose, velocity) = origins();
        let pairs = if body { vec![(Key(2), Key(1))] } else { vec![] };
        MarginalFactor::from_information(
            vec![Key(1), Key(2)],
            vec![Box::new(pose), Box::new(velocity)],
            h,
            &g,
            &pairs,
        )
        .unwrap()
    }

    #[test]
    fn its_quadratic_is_the_gaussian_it_was_made_from_and_its_jacobians_are_right() {
        let (h, g) = gaussian();
        let (pose, velocity) = origins();
        let f = factor(false);
        assert_eq!(f.dim(), 5);
        let step = DVector::from_fn(9, |i, _| 0.01 * (i as f64 - 4.0));
        let moved = values(
            pose.retract(&Vector6::from_column_slice(&step.as_slice()[..6])),
            velocity + Vector3::from_column_slice(&step.as_slice()[6..]),
        );
        let at_origin = values(pose, velocity);
        // The error differs from ½δᵀHδ + gᵀδ by a constant.
        let quadratic = 0.5 * step.dot(&(&h * &step)) + g.dot(&step);
        let change = f.error(&moved).unwrap() - f.error(&at_origin).unwrap();
        assert!(
            (change - quadratic).abs() < 1e-12,
            "{change} vs {quadratic}"
        );
        assert_linearization_matches(&f, &moved);
        let far = DVector::from_fn(9, |i, _| 0.3 * (i as f64 - 4.0));
        let far = values(
            pose.retract(&Vector6::from_column_slice(&far.as_slice()[..6])),
            velocity + Vector3::from_column_slice(&far.as_slice()[6..]),
        );
        assert_linearization_matches(&f, &far);
        assert!(MarginalFactor::from_information(
            vec![Key(2)],
            vec![Box::new(velocity)],
            DMatrix::zeros(3, 3),
            &DVector::zeros(3),
            &[],
        )
        .is_none());
    }

    #[test]
    fn in_the_body_chart_it_is_the_same_gaussian_at_its_origin_and_a_turn_keeps_the_velocity() {
        let (h, g) = gaussian();
        let (pose, velocity) = origins();
        let (nav, body) = (factor(false), factor(true));
        // At the origin both linearise to the Gaussian they were made from.
        let at_origin = values(pose, velocity);
        for f in [&nav, &body] {
            let linear = f.linearize(&at_origin).unwrap();
            let a = DMatrix::from_fn(linear.error.len(), 9, |i, j| {
                if j < 6 {
                    linear.jacobians[0][(i, j)]
                } else {
                    linear.jacobians[1][(i, j - 6)]
                }
            });
            let (h2, g2) = (a.transpose() * &a, a.transpose() * &linear.error);
            assert!((h2 - &h).abs().max() < 1e-9 * h.abs().max());
            assert!((g2 - &g).abs().max() < 1e-9 * g.abs().max());
        }
        let turned = values(
            pose.retract(&Vector6::new(0.2, -0.1, 0.4, 0.3, 0.0, 0.1)),
            velocity + Vector3::new(0.1, 0.2, -0.3),
        );
        assert_linearization_matches(&body, &turned);
        // Turning pose and velocity together changes the navigation-frame velocity, not the
        // body-frame one: in the body chart only the pose's share of the error moves.
        let yaw = Pose3::new(
            nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3),
            Vector3::zeros(),
        );
        let rotate = |v: Vector3<f64>| yaw.rot * v;
        let spun = values(yaw.compose(&pose), rotate(velocity));
        let velocity_only = |f: &MarginalFactor, values: &Values| {
            let (delta_pose, _) = local(f.origins[0].as_ref(), values, Key(1)).unwrap();
            let mut e = f.evaluate(values).unwrap().0;
            e -= f.r.columns(0, 6) * delta_pose;
            e
        };
        let kept = velocity_only(&body, &spun) - velocity_only(&body, &at_origin);
        let moved = velocity_only(&nav, &spun) - velocity_only(&nav, &at_origin);
        assert!(kept.norm() < 1e-12, "{kept}");
        assert!(moved.norm() > 1e-2, "{moved}");
    }
}
