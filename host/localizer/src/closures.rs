//! Loop closures found by the localizer itself: which earlier submaps a new one could lie
//! over (the gate), and which verified matches may enter the graph (the consistency check).
//!
//! **The gate.** From the current estimate, B's first column (in A's direction) is
//! predicted to lie `s` along and `l` across A's line. The uncertainty of that prediction
//! comes from the joint marginal covariance of the two poses (iSAM2's Bayes tree), through
//! the GPR factor's own Jacobians: how the two poses move *together*, not each on its own,
//! which would count the drift both share since the start. A candidate must agree in
//! heading (same or reversed, within a tolerance widened by the relative yaw's uncertainty),
//! pass a Mahalanobis test across track (2 σ, or 1 σ where the estimate does not know the
//! offset to `lateral_check_m`), be predicted to share most of its length, and
//! leave an along-track window (`s ± (2σ + 10 cm)`) that meets the shifts the models can
//! search; the registration then searches that window only, which keeps rebar aliases out,
//! and its shift is taken only within 1.5 sigmas (the estimate's and the model's) of `s`,
//! which keeps out the peaks beside the window's edge that neighbouring passes give.
//!
//! **Consistency** (pairwise, as in PCM, restricted to neighbours): a closure's innovation
//! `ν = z − h(x̂)` is how far the estimate is from what it measures. Two closures over the
//! same stretch of two passes see the same drift, so their innovations agree within their
//! joint uncertainty, while a false match stands alone. A closure enters the graph only
//! when it agrees with at least half the accepted closures near it, or, where there are
//! none, when at least `min_support` closures near each other agree (`min_support_unchecked`
//! where the estimate cannot check the pair across track); a lone match waits for support
//! and expires without it. The factor then has a Cauchy kernel besides.

use nalgebra::Matrix2;

/// How closures are found and checked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosureConfig {
    /// A candidate begins at least this long after the earlier submap ends, s (another
    /// pass, not the next stretch).
    pub min_gap_s: f64,
    /// Pairs whose headings differ (or differ from reversed) by more than this are not
    /// looked at further, rad (a cheap test before the joint marginal).
    pub heading_prefilter_rad: f64,
    /// Headings may differ (or differ from reversed) by this much, rad, before the yaw
    /// uncertainty is added.
    pub heading_tolerance_rad: f64,
    /// Squared Mahalanobis distance across track that a candidate must be within (2 σ: a
    /// pass the estimate puts farther aside is more likely a neighbouring one than drift).
    pub gate_chi2: f64,
    /// Squared Mahalanobis distance across track where the estimate does not know the
    /// offset to `lateral_check_m` (1 σ: its mean is then the better guess of which pass B
    /// is on).
    pub gate_chi2_unchecked: f64,
    /// Only earlier submaps that the estimate puts at most this far along track are
    /// proposed, m (staggered submaps leave one within a quarter length of any revisit;
    /// farther ones share too little for their true shift to be searched at all).
    pub max_predicted_shift_m: f64,
    /// Standard deviations of the along-track prediction that the search window spans (2:
    /// the estimate's along-track sigma is conservative, 99.6 % of the validation set's
    /// true shifts lying within 2σ of it, and every rebar spacing a wider window holds is
    /// one more alias to refuse: docs/localizer.md).
    pub window_sigmas: f64,
    /// A registered shift must lie within this many sigmas (the estimate's and the
    /// model's together) of the predicted one (1.5: the estimate's along-track sigma is
    /// conservative, and on the localizer's lawnmowers 2 let neighbouring passes through:
    /// docs/localizer.md).
    pub shift_gate_sigmas: f64,
    /// Lateral offset a revisit may have besides the estimate's uncertainty, m (the sway).
    pub lateral_tolerance_m: f64,
    /// The learned model's sigma is floored at this, m (a checkpoint's own, 6 mm and up for
    /// the one before the shipped one, left 12 % of the suite's accepted closure errors
    /// beyond 2 sigma: docs/localizer.md).
    pub learned_sigma_floor_m: f64,
    /// The learned model's overlap classifier must give a pair searched within the
    /// estimate's window at least this (the shipped checkpoint's own operating point, 0.88,
    /// is set for a search over every shift; inside the window the aliases beyond it cannot
    /// win, and the consistency check stands behind). Kept at 0.30: lower gates let
    /// closures far off the truth, agreeing with each other, bend a wide-windowed garage loop
    /// (docs/localizer.md). A pair searched over every shift keeps the model's, as does a
    /// checkpoint whose own point is lower or whose gates accept nothing.
    pub learned_min_overlap_windowed: f64,
    /// The engineered model's fixed sigma, m.
    pub engineered_sigma_m: f64,
    /// The engineered model's match needs at least this correlation.
    pub engineered_min_score: f64,
    /// The oracle's sigma, m.
    pub oracle_sigma_m: f64,
    /// Sigma across track of a GPR factor, m: the pairs the models accept share ground, so
    /// they lie on one line within the antennas' footprint and the cart's sway.
    pub lateral_sigma_m: f64,
    /// The estimate checks a pair across track where it knows their offset to this (1 σ),
    /// m. Elsewhere the gate is stricter, more closures must agree, and the GPR factor
    /// says the pair lies on one line only where the method verified shared ground.
    pub lateral_check_m: f64,
    /// Cauchy kernel scale of every GPR factor, in sigmas.
    pub cauchy_k: f64,
    /// Closures that must agree before any of a stretch enters the graph …
    pub min_support: usize,
    /// … and where the estimate cannot check the pair across track (neighbouring passes
    /// over a regular mat can agree on a false match).
    pub min_support_unchecked: usize,
    /// Closures are neighbours when both their ends lie within this much wheel travel, m.
    pub neighbourhood_m: f64,
    /// Innovations agree within this many joint sigmas (each closure's the model's own,
    /// not the factor's floor, so that an alias one bar spacing off stands out).
    pub consistency_sigmas: f64,
    /// The relative odometry between neighbours drifts by this share of the travel (the
    /// wheel's own 1 %).
    pub drift_per_m: f64,
}

impl Default for ClosureConfig {
    fn default() -> Self {
        Self {
            min_gap_s: 2.0,
            heading_prefilter_rad: 45f64.to_radians(),
            heading_tolerance_rad: 10f64.to_radians(),
            gate_chi2: 4.0,
            gate_chi2_unchecked: 1.0,
            max_predicted_shift_m: 0.5,
            window_sigmas: 2.0,
            shift_gate_sigmas: 1.5,
            lateral_tolerance_m: 0.1,
            learned_sigma_floor_m: 0.05,
            learned_min_overlap_windowed: 0.3,
            engineered_sigma_m: 0.05,
            engineered_min_score: 0.2,
            oracle_sigma_m: 0.01,
            lateral_sigma_m: 0.1,
            lateral_check_m: 0.3,
            cauchy_k: 2.0,
            min_support: 2,
            min_support_unchecked: 3,
            neighbourhood_m: 4.0,
            consistency_sigmas: 3.0,
            drift_per_m: 0.01,
        }
    }
}

/// Which submap pairs are proposed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Detection {
    /// The localizer's own: gated by the estimate and its covariance.
    Own,
    /// The pairs that truly overlap (simulated truth), as the paper's evaluation gave them.
    Oracle,
}

/// What the current estimate predicts of a candidate pair: where B's first column (in A's
/// direction) lies from A's first, and how sure it is of that.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Predicted {
    /// Along A's direction of travel, m: the shift the models measure.
    pub shift_m: f64,
    /// Across it, m.
    pub across_m: f64,
    /// Covariance of (along, across), m², from the joint marginal of both poses.
    pub covariance: Matrix2<f64>,
    /// Cosine of the angle between the two directions of travel.
    pub heading_cos: f64,
    /// Variance of the relative yaw, rad².
    pub yaw_variance: f64,
}

/// A candidate that passed the gate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gate {
    /// The shifts to search, columns (both ends included).
    pub window: (isize, isize),
    /// The estimate knows the pair's offset across to `lateral_check_m`, so a match
    /// between neighbouring passes would show in it.
    pub across_checked: bool,
    /// The predicted shift, m …
    pub predicted_shift_m: f64,
    /// … and its sigma (the estimate's along track, as the window's), m.
    pub predicted_sigma_m: f64,
}

impl Gate {
    /// Whether a registered shift agrees with the prediction: within `shift_gate_sigmas`
    /// of the estimate's and the model's sigmas together. The window reaches farther, so
    /// that the correlation sees a peak beside its edge, not so that such a peak is taken:
    /// a neighbouring pass over a mat at an angle registers a share of a bar spacing off.
    /// (The window's sway term has no place here: sway moves the antenna across track.)
    pub fn admits(&self, shift_m: f64, model_sigma_m: f64, config: &ClosureConfig) -> bool {
        (shift_m - self.predicted_shift_m).abs()
            <= config.shift_gate_sigmas * self.joint_sigma_m(model_sigma_m)
    }

    /// The estimate's and the model's sigmas together, m.
    pub fn joint_sigma_m(&self, model_sigma_m: f64) -> f64 {
        self.predicted_sigma_m.hypot(model_sigma_m)
    }
}

/// Why a pair was not proposed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum GateMiss {
    /// Headings differ.
    Heading,
    /// Too far across track.
    Lateral,
    /// No overlap along track within the window.
    Along,
}

/// The gate: could B lie over A, by the estimate? `searchable` is the range of shifts
/// (columns) the models can search for the pair.
pub fn gate(
    p: &Predicted,
    resolution_m: f64,
    searchable: (isize, isize),
    config: &ClosureConfig,
) -> Result<Gate, GateMiss> {
    let tolerance = (config.heading_tolerance_rad + 3.0 * p.yaw_variance.max(0.0).sqrt())
        .min(std::f64::consts::FRAC_PI_2);
    if p.heading_cos.abs() < tolerance.cos() {
        return Err(GateMiss::Heading);
    }
    let across_var = p.covariance[(1, 1)].max(0.0);
    // Where the estimate does not know the offset across to `lateral_check_m`, its mean is
    // still the best guess, and a pass it puts beside A is more likely a neighbouring one
    // over like ground than drift.
    let across_checked = across_var.sqrt() <= config.lateral_check_m;
    let chi2 = if across_checked {
        config.gate_chi2
    } else {
        config.gate_chi2_unchecked
    };
    let lateral_var = across_var + config.lateral_tolerance_m.powi(2);
    if p.across_m * p.across_m > chi2 * lateral_var {
        return Err(GateMiss::Lateral);
    }
    if !p.shift_m.is_finite() || p.shift_m.abs() > config.max_predicted_shift_m {
        return Err(GateMiss::Along);
    }
    let along_sigma = p.covariance[(0, 0)].max(0.0).sqrt();
    let reach = config.window_sigmas * along_sigma + config.lateral_tolerance_m;
    let low = (((p.shift_m - reach) / resolution_m).floor() as isize).max(searchable.0);
    let high = (((p.shift_m + reach) / resolution_m).ceil() as isize).min(searchable.1);
    if low > high {
        return Err(GateMiss::Along);
    }
    Ok(Gate {
        window: (low, high),
        across_checked,
        predicted_shift_m: p.shift_m,
        predicted_sigma_m: along_sigma,
    })
}

/// A verified closure as the consistency check sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Innovation {
    /// Which closure (the caller's index).
    pub id: usize,
    /// Measured minus predicted by the current estimate, m.
    pub innovation_m: f64,
    /// The measurement's sigma, m: the model's own.
    pub sigma_m: f64,
    /// Wheel travel (odometer) at its two ends, m.
    pub odometer_m: [f64; 2],
    /// Closures (itself included) that must agree before it enters without accepted
    /// neighbours.
    pub support_needed: usize,
}

impl Innovation {
    fn near(&self, other: &Innovation, config: &ClosureConfig) -> bool {
        (self.odometer_m[0] - other.odometer_m[0]).abs() < config.neighbourhood_m
            && (self.odometer_m[1] - other.odometer_m[1]).abs() < config.neighbourhood_m
    }

    fn agrees(&self, other: &Innovation, config: &ClosureConfig) -> bool {
        let travel = (self.odometer_m[0] - other.odometer_m[0]).abs()
            + (self.odometer_m[1] - other.odometer_m[1]).abs();
        let sigma =
            (self.sigma_m.powi(2) + other.sigma_m.powi(2) + (config.drift_per_m * travel).powi(2))
                .sqrt();
        (self.innovation_m - other.innovation_m).abs() <= config.consistency_sigmas * sigma
    }
}

/// The consistency check's answer for a new closure.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// These closures (the new one and pending ones it agrees with) enter the graph.
    Accept(Vec<usize>),
    /// It disagrees with the accepted closures near it.
    Inconsistent,
    /// It waits for support.
    Pending,
}

/// Judges `new` against the accepted closures (`accepted`, innovations at the current
/// estimate) and the pending ones.
pub fn judge(
    new: &Innovation,
    accepted: &[Innovation],
    pending: &[Innovation],
    config: &ClosureConfig,
) -> Verdict {
    let neighbours: Vec<&Innovation> = accepted.iter().filter(|a| a.near(new, config)).collect();
    if !neighbours.is_empty() {
        let agreeing = neighbours.iter().filter(|a| a.agrees(new, config)).count();
        return if 2 * agreeing >= neighbours.len() {
            Verdict::Accept(vec![new.id])
        } else {
            Verdict::Inconsistent
        };
    }
    let support: Vec<usize> = pending
        .iter()
        .filter(|p| p.near(new, config) && p.agrees(new, config))
        .map(|p| p.id)
        .collect();
    // The group must be as large as its most demanding member asks.
    let needed = pending
        .iter()
        .filter(|p| support.contains(&p.id))
        .map(|p| p.support_needed)
        .fold(new.support_needed, usize::max);
    if support.len() + 1 >= needed {
        let mut ids = support;
        ids.push(new.id);
        Verdict::Accept(ids)
    } else {
        Verdict::Pending
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn predicted(shift_m: f64, across_m: f64, heading: f64, variance: f64) -> Predicted {
        Predicted {
            shift_m,
            across_m,
            covariance: Matrix2::identity() * variance,
            heading_cos: heading.cos(),
            yaw_variance: 1e-6,
        }
    }

    #[test]
    fn the_gate_passes_a_revisit_with_a_window_about_the_prediction() {
        let config = ClosureConfig::default();
        let g = gate(&predicted(0.4, 0.02, 0.01, 0.01), 0.02, (-50, 50), &config).unwrap();
        // ±(2σ + 0.1 m) about 0.4 m with σ 0.1 m: columns 5 to 35 (3σ would give 0 to 40).
        assert!((4..=5).contains(&g.window.0), "{:?}", g.window);
        assert!((35..=36).contains(&g.window.1), "{:?}", g.window);
        // Reversed passes are proposed as well.
        assert!(gate(&predicted(0.3, 0.0, 3.1, 1e-4), 0.02, (-50, 50), &config).is_ok());
    }

    #[test]
    fn a_shift_found_near_the_windows_edge_is_off_the_prediction() {
        // A lawnmower's neighbouring pass (garage-lawnmower-7421): predicted 0.246 m ± 7.5 cm
        // along, the window reaching 0.25 m either side, and the model's peak at 0.019 m,
        // 3 σ off, with its own sigma of 1 cm.
        let config = ClosureConfig::default();
        let p = predicted(0.246, 0.0, 0.0, 0.075f64.powi(2));
        let g = gate(&p, 0.02, (-50, 50), &config).unwrap();
        // The window holds it (columns from 0 or below), the test refuses it.
        assert!(g.window.0 <= 0, "{:?}", g.window);
        assert!(!g.admits(0.019, 0.01, &config));
        // A shift within a sigma of the prediction is taken, and the model's own sigma
        // widens the test where the estimate is sure.
        assert!(g.admits(0.2, 0.01, &config));
        let sure = gate(&predicted(0.246, 0.0, 0.0, 1e-6), 0.02, (-50, 50), &config).unwrap();
        assert!(!sure.admits(0.21, 0.01, &config));
        assert!(sure.admits(0.21, 0.03, &config));
    }

    #[test]
    fn the_gate_refuses_crossing_far_and_disjoint_passes_but_widens_with_uncertainty() {
        let config = ClosureConfig::default();
        let check = |p: Predicted| gate(&p, 0.02, (-50, 50), &config);
        assert_eq!(
            check(predicted(0.5, 0.0, 1.2, 1e-4)),
            Err(GateMiss::Heading)
        );
        assert_eq!(
            check(predicted(0.5, 1.0, 0.0, 1e-4)),
            Err(GateMiss::Lateral)
        );
        assert_eq!(check(predicted(5.0, 0.0, 0.0, 1e-4)), Err(GateMiss::Along));
        // With 0.7 m of uncertainty across, a pass half a metre aside is proposed, with a
        // wide window, but one a metre aside is not: within 2 σ, yet beyond 1 σ, where a
        // neighbouring pass is the likelier reading of the estimate than drift.
        let unsure = check(predicted(0.3, 0.5, 0.0, 0.5)).unwrap();
        assert_eq!(unsure.window, (-50, 50));
        assert_eq!(check(predicted(0.3, 1.0, 0.0, 0.5)), Err(GateMiss::Lateral));
        // Where the estimate knows the offset across (0.2 m), the gate is 2 σ.
        assert!(check(predicted(0.3, 0.4, 0.0, 0.04)).is_ok());
        assert_eq!(
            check(predicted(0.3, 0.5, 0.0, 0.04)),
            Err(GateMiss::Lateral)
        );
        // A pair predicted to share too little is not proposed, however unsure.
        assert_eq!(check(predicted(0.8, 0.0, 0.0, 0.5)), Err(GateMiss::Along));
    }

    fn innovation(id: usize, innovation_m: f64, odometer_m: [f64; 2]) -> Innovation {
        Innovation {
            id,
            innovation_m,
            sigma_m: 0.02,
            odometer_m,
            support_needed: 2,
        }
    }

    #[test]
    fn a_lone_match_waits_and_agreeing_neighbours_enter_together() {
        let config = ClosureConfig::default();
        let first = innovation(0, 0.30, [1.0, 20.0]);
        assert_eq!(judge(&first, &[], &[], &config), Verdict::Pending);
        // A neighbour that sees the same drift supports it.
        let second = innovation(1, 0.31, [1.5, 20.5]);
        assert_eq!(
            judge(&second, &[], &[first], &config),
            Verdict::Accept(vec![0, 1])
        );
        // One that does not (a false match) waits alone.
        let wrong = innovation(2, -0.45, [1.5, 20.5]);
        assert_eq!(judge(&wrong, &[], &[first], &config), Verdict::Pending);
        // Once closures are accepted (their residuals now near zero), a new one must agree.
        let accepted = [
            innovation(0, 0.0, [1.0, 20.0]),
            innovation(1, 0.01, [1.5, 20.5]),
        ];
        let good = innovation(3, 0.02, [2.0, 21.0]);
        assert_eq!(
            judge(&good, &accepted, &[], &config),
            Verdict::Accept(vec![3])
        );
        let bad = innovation(4, 0.4, [2.0, 21.0]);
        assert_eq!(judge(&bad, &accepted, &[], &config), Verdict::Inconsistent);
        // A group is as large as its most demanding member asks: one the estimate cannot
        // check across track waits for a third.
        let unchecked = Innovation {
            support_needed: 3,
            ..innovation(6, 0.30, [1.0, 20.0])
        };
        assert_eq!(judge(&second, &[], &[unchecked], &config), Verdict::Pending);
        // Far from every accepted closure, it is judged on its own neighbours again.
        let elsewhere = innovation(5, 0.4, [30.0, 60.0]);
        assert_eq!(judge(&elsewhere, &accepted, &[], &config), Verdict::Pending);
    }

    #[test]
    fn an_alias_one_bar_spacing_off_does_not_agree_with_the_truth() {
        let config = ClosureConfig::default();
        // Two registrations of one revisit half a metre apart, one of them 20 cm off (a
        // rebar spacing), each with the learned model's own sigma of 1 cm.
        let truth = Innovation {
            sigma_m: 0.01,
            ..innovation(0, 0.0, [1.0, 20.0])
        };
        let alias = Innovation {
            sigma_m: 0.01,
            ..innovation(1, 0.20, [1.5, 20.5])
        };
        assert_eq!(judge(&alias, &[], &[truth], &config), Verdict::Pending);
        // Judged by the factor's 5 cm floor they would have agreed and entered together.
        let floored = |i: Innovation| Innovation { sigma_m: 0.05, ..i };
        assert_eq!(
            judge(&floored(alias), &[], &[floored(truth)], &config),
            Verdict::Accept(vec![0, 1])
        );
        // Two metres apart at both ends the wheel's 1 % still tells them apart, where twice
        // that would not.
        let farther = Innovation {
            odometer_m: [3.0, 22.0],
            ..alias
        };
        assert_eq!(judge(&farther, &[], &[truth], &config), Verdict::Pending);
        let doubled = ClosureConfig {
            drift_per_m: 0.02,
            ..config
        };
        assert_eq!(
            judge(&farther, &[], &[truth], &doubled),
            Verdict::Accept(vec![0, 1])
        );
    }
}
