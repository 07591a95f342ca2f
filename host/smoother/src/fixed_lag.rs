//! A fixed-lag smoother on iSAM2 (as GTSAM's `IncrementalFixedLagSmoother`): after each
//! update, the variables older than the lag behind the newest are marginalised into factors
//! on what remains, so that a run of hours keeps its per-update time and memory flat.
//!
//! A loop closure to a marginalised pose can no longer be a factor on it. The caller names
//! the poses it may close loops to ([`FixedLagSmoother::keep_covariance`]); when one is
//! marginalised its estimate and marginal covariance are handed back
//! ([`Marginalized`]), and [`closure_prior`] turns a later closure to it into a prior on the
//! new pose.

use nalgebra::{DMatrix, Matrix6};

use crate::factors::PriorFactor;
use crate::graph::FactorGraph;
use crate::isam2::{Isam2, Isam2Error, Isam2Params, MarginalizationReport, UpdateReport};
use crate::noise::{NoiseError, NoiseModel};
use crate::values::{Key, Values};
use crate::variables::{AnyVariable, Pose3};

/// Why a fixed-lag update was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FixedLagError {
    /// A new variable came without a timestamp.
    #[error("variable {0} has no timestamp")]
    MissingStamp(Key),
    /// A timestamp is NaN or infinite.
    #[error("variable {key} has a timestamp that is not finite ({time_s})")]
    NotFiniteStamp {
        /// The variable.
        key: Key,
        /// Its timestamp, s.
        time_s: f64,
    },
    /// The smoother refused the update or the marginalisation.
    #[error(transparent)]
    Isam2(#[from] Isam2Error),
}

/// A variable that left the smoother: its last estimate, and its marginal covariance (in
/// its tangent space) when it was asked for.
#[derive(Debug, Clone)]
pub struct Marginalized {
    /// The variable.
    pub key: Key,
    /// Its timestamp, s.
    pub time_s: f64,
    /// Its estimate when it left.
    pub estimate: Box<dyn AnyVariable>,
    /// Its marginal covariance then, for the keys named by `keep_covariance`.
    pub covariance: Option<DMatrix<f64>>,
}

// By hand: a derived comparison of the boxed estimate does not compile.
impl PartialEq for Marginalized {
    fn eq(&self, other: &Self) -> bool {
        self.key == other.key
            && self.time_s == other.time_s
            && self.estimate.eq_dyn(other.estimate.as_ref())
            && self.covariance == other.covariance
    }
}

/// What one fixed-lag update did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FixedLagReport {
    /// The iSAM2 update.
    pub update: UpdateReport,
    /// The marginalisation after it.
    pub marginalization: MarginalizationReport,
    /// The variables that left.
    pub marginalized: Vec<Marginalized>,
}

/// The fixed-lag smoother's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct FixedLagParams {
    /// iSAM2's.
    pub smoother: Isam2Params,
    /// How far behind the newest variable the window reaches, s.
    pub lag_s: f64,
}

impl Default for FixedLagParams {
    fn default() -> Self {
        Self {
            smoother: Isam2Params::default(),
            lag_s: 10.0,
        }
    }
}

/// iSAM2 over a sliding window of `lag_s` seconds.
pub struct FixedLagSmoother {
    smoother: Isam2,
    params: FixedLagParams,
    /// The timestamp of every variable in the smoother.
    stamps: Vec<(Key, f64)>,
    /// Whose covariance is kept when they leave.
    keep_covariance: std::collections::HashSet<Key>,
}

impl FixedLagSmoother {
    /// A smoother that keeps the variables of the last `params.lag_s` seconds.
    pub fn new(params: FixedLagParams) -> Self {
        Self {
            smoother: Isam2::new(params.smoother.clone()),
            params,
            stamps: Vec::new(),
            keep_covariance: std::collections::HashSet::new(),
        }
    }

    /// Adds `factors` and `values` (each new variable with its timestamp in `stamps`),
    /// updates the estimate, and marginalises every variable older than the lag behind the
    /// newest timestamp. A refused update changes nothing; a refused marginalisation leaves
    /// the update in and is tried again after the next one.
    pub fn update(
        &mut self,
        factors: FactorGraph,
        values: Values,
        stamps: &[(Key, f64)],
    ) -> Result<FixedLagReport, FixedLagError> {
        let stamp_of = |key: Key| stamps.iter().find(|(k, _)| *k == key).map(|(_, t)| *t);
        let mut new = Vec::with_capacity(values.len());
        for (key, _) in values.iter() {
            let time_s = stamp_of(key).ok_or(FixedLagError::MissingStamp(key))?;
            if !time_s.is_finite() {
                return Err(FixedLagError::NotFiniteStamp { key, time_s });
            }
            new.push((key, time_s));
        }
        let update = self.smoother.update(factors, values)?;
        self.stamps.extend(new);
        let newest = self.stamps.iter().map(|(_, t)| *t).fold(f64::MIN, f64::max);
        let oldest_kept_s = newest - self.params.lag_s;
        let old: Vec<(Key, f64)> = self
            .stamps
            .iter()
            .copied()
            .filter(|(_, t)| *t < oldest_kept_s)
            .collect();
        if old.is_empty() {
            return Ok(FixedLagReport {
                update,
                ..FixedLagReport::default()
            });
        }
        let marginalized = old
            .iter()
            .map(|&(key, time_s)| self.leaving(key, time_s))
            .collect::<Result<Vec<_>, _>>()?;
        let keys: Vec<Key> = old.iter().map(|(k, _)| *k).collect();
        let marginalization = self.smoother.marginalize(&keys)?;
        self.stamps.retain(|(_, t)| *t >= oldest_kept_s);
        for key in &keys {
            self.keep_covariance.remove(key);
        }
        Ok(FixedLagReport {
            update,
            marginalization,
            marginalized,
        })
    }

    /// What is handed back of a variable about to leave.
    fn leaving(&self, key: Key, time_s: f64) -> Result<Marginalized, Isam2Error> {
        let estimate = self
            .smoother
            .estimate_dyn(key)
            .ok_or(Isam2Error::UnknownVariable(key))?;
        let covariance = if self.keep_covariance.contains(&key) {
            Some(self.smoother.marginal_covariance(key)?)
        } else {
            None
        };
        Ok(Marginalized {
            key,
            time_s,
            estimate,
            covariance,
        })
    }

    /// Asks for `key`'s marginal covariance when it leaves (a pose a later loop closure
    /// may reach).
    pub fn keep_covariance(&mut self, key: Key) {
        self.keep_covariance.insert(key);
    }

    /// The iSAM2 smoother over the window: estimates, covariances, sizes.
    pub fn smoother(&self) -> &Isam2 {
        &self.smoother
    }

    /// Its settings.
    pub fn params(&self) -> &FixedLagParams {
        &self.params
    }
}

/// A loop closure from a marginalised pose to pose `key`, as a prior on `key`: it should be
/// `anchor · z`. Its covariance is the anchor's carried through `z` plus the measurement's,
/// `Ad(z⁻¹) Σ_a Ad(z⁻¹)ᵀ + Σ_z`. The anchor's correlation with the window is lost: what
/// uncertainty they share (the start's, say) is counted twice, so the prior is overconfident
/// by that share; it is small where the drift since the anchor dominates. `None` when the
/// anchor is not a pose with a kept covariance.
pub fn closure_prior(
    anchor: &Marginalized,
    key: Key,
    z: &Pose3,
    z_covariance: &Matrix6<f64>,
) -> Option<Result<PriorFactor<Pose3>, NoiseError>> {
    let (Some(pose), Some(covariance)) = (anchor.estimate.downcast::<Pose3>(), &anchor.covariance)
    else {
        return None;
    };
    let covariance = Matrix6::from_iterator(covariance.iter().copied());
    let ad = z.inverse().adjoint();
    let total = ad * covariance * ad.transpose() + z_covariance;
    let noise = NoiseModel::from_covariance(DMatrix::from_iterator(6, 6, total.iter().copied()));
    Some(noise.map(|noise| PriorFactor::new(key, pose.compose(z), noise)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::factors::Factor;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn a_closure_prior_carries_the_anchors_heading_into_the_sideways_position() {
        let anchor_pose = Pose3::new(UnitQuaternion::identity(), Vector3::new(5.0, 0.0, 0.0));
        let yaw_sigma = 0.01;
        let mut covariance = DMatrix::zeros(6, 6);
        covariance[(2, 2)] = yaw_sigma * yaw_sigma;
        let anchor = Marginalized {
            key: Key(1),
            time_s: 0.0,
            estimate: Box::new(anchor_pose),
            covariance: Some(covariance),
        };
        let ten_ahead = Pose3::new(UnitQuaternion::identity(), Vector3::new(10.0, 0.0, 0.0));
        let z_covariance = Matrix6::identity() * 1e-6;
        let prior = closure_prior(&anchor, Key(2), &ten_ahead, &z_covariance)
            .unwrap()
            .unwrap();
        let mut values = Values::new();
        values.insert(Key(2), anchor_pose.compose(&ten_ahead));
        assert!(
            prior.error(&values).unwrap() < 1e-20,
            "its mean is anchor · z"
        );
        // The anchor turned by its yaw sigma moves the pose 10 m ahead sideways and turns
        // it alike: one sigma along the prior's own direction, half a unit of error …
        let turned = Pose3::exp(&nalgebra::Vector6::new(0.0, 0.0, yaw_sigma, 0.0, 0.0, 0.0));
        values.insert(Key(2), anchor_pose.compose(&turned).compose(&ten_ahead));
        let along = 101.0 / (101.0 + 1e-6 / (yaw_sigma * yaw_sigma));
        assert!((prior.error(&values).unwrap() - 0.5 * along).abs() < 1e-6);
        // … while the same 0.1 m sideways without the turn is far off it.
        values.insert(
            Key(2),
            Pose3::new(UnitQuaternion::identity(), Vector3::new(15.0, 0.1, 0.0)),
        );
        assert!(prior.error(&values).unwrap() > 25.0);
        let no_covariance = Marginalized {
            covariance: None,
            ..anchor
        };
        assert!(closure_prior(&no_covariance, Key(2), &ten_ahead, &z_covariance).is_none());
    }
}
