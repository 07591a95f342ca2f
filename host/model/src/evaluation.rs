//! The analogue of the paper's Table I: the validation error of each model per environment.
//!
//! The learned model registers only the pairs its gates accept (both submaps salient, and
//! the overlap classifier sure they share features); the paper's pipeline predicts only
//! then. So the table compares every model on those pairs, and beside it, on every
//! validation revisit; and it says what the gates let through: coverage, precision, false
//! accepts among the negatives, and how often the errors stay within the model's sigma.

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::dataset::PairSet;
use crate::pairs::SubmapPair;
use crate::splits::Split;

/// The error every table entry is.
pub const METRIC: &str = "RMSE of the along-track shift, cm, over the split's revisits \
    the learned model's gates accept (every model on the same pairs); all_revisits: over \
    every revisit of the split; gates: what the learned model's gates let through, over \
    the split's revisits and negatives";

/// Each model's error on some pairs, cm (`None` where a model gives no prediction for one
/// of them, or there is no pair).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Errors {
    /// The correlation baseline, on every row of the processed submaps.
    pub engineered: Option<f64>,
    /// The correlation baseline on the learned model's input window only: like for like.
    pub engineered_window: Option<f64>,
    /// The mean training shift.
    pub zeroth: Option<f64>,
    /// Correlation features, linear head.
    pub linear: Option<f64>,
    /// Correlation features, nonlinear head.
    pub nonlinear: Option<f64>,
}

/// One environment's row (or all of them combined).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Row {
    /// Revisits of the split.
    pub revisits: usize,
    /// Negatives of the split (pairs that share no ground).
    pub negatives: usize,
    /// Every model over every revisit.
    pub rmse_all_cm: Errors,
    /// Every model over the revisits the learned model's gates accept.
    pub rmse_accepted_cm: Errors,
    /// Revisits the gates accept.
    pub accepted: usize,
    /// Accepted / revisits.
    pub coverage: Option<f64>,
    /// Share of the accepted revisits within 5 cm of the truth (linear head).
    pub precision_5cm: Option<f64>,
    /// Negatives the gates accept.
    pub false_accepts: usize,
    /// Share of the accepted revisits whose error is within one sigma (linear head).
    pub within_1sigma: Option<f64>,
    /// Within two sigma.
    pub within_2sigma: Option<f64>,
    /// 95 % intervals of the main figures, from resampling the row's grounds.
    pub intervals_95: Intervals,
}

/// 95 % intervals from a bootstrap over grounds: the row's grounds (each a sequence's, with
/// the other days over it) drawn with replacement [`BOOTSTRAP_RESAMPLES`] times (seeded,
/// so a table is reproducible), each draw's figure computed over the pairs of the grounds
/// drawn, and the 2.5 and 97.5 percentiles taken. Pairs over one ground share its
/// features, and within a day its conditions and drive, so the ground, not the pair, is
/// the unit that varies. `None` with fewer than two grounds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Intervals {
    /// Of `rmse_all_cm.linear`.
    pub rmse_all_linear_cm: Option<[f64; 2]>,
    /// Of `rmse_accepted_cm.linear`.
    pub rmse_accepted_linear_cm: Option<[f64; 2]>,
    /// Of `rmse_accepted_cm.engineered_window`.
    pub rmse_accepted_engineered_window_cm: Option<[f64; 2]>,
    /// Of `coverage`.
    pub coverage: Option<[f64; 2]>,
    /// Of `precision_5cm`.
    pub precision_5cm: Option<[f64; 2]>,
}

/// Resamplings of a bootstrap.
pub const BOOTSTRAP_RESAMPLES: usize = 1000;

/// The figures [`Intervals`] bounds, of one row.
fn bootstrapped(row: &Row) -> [Option<f64>; 5] {
    [
        row.rmse_all_cm.linear,
        row.rmse_accepted_cm.linear,
        row.rmse_accepted_cm.engineered_window,
        row.coverage,
        row.precision_5cm,
    ]
}

/// The 2.5 and 97.5 percentiles of `values` (nearest rank), if there are any.
fn interval(mut values: Vec<f64>) -> Option<[f64; 2]> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let at = |q: f64| values[((q * values.len() as f64) as usize).min(values.len() - 1)];
    Some([at(0.025), at(0.975)])
}

/// The bootstrap over `grounds` (each its pairs).
fn intervals(grounds: &[Vec<&Scored>]) -> Intervals {
    if grounds.len() < 2 {
        return Intervals::default();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut draws: [Vec<f64>; 5] = Default::default();
    for _ in 0..BOOTSTRAP_RESAMPLES {
        let drawn: Vec<&Scored> = (0..grounds.len())
            .flat_map(|_| grounds[rng.random_range(0..grounds.len())].iter().copied())
            .collect();
        for (figure, draw) in bootstrapped(&point_row(&drawn)).iter().zip(&mut draws) {
            draw.extend(*figure);
        }
    }
    let [all, accepted, engineered, coverage, precision] = draws.map(interval);
    Intervals {
        rmse_all_linear_cm: all,
        rmse_accepted_linear_cm: accepted,
        rmse_accepted_engineered_window_cm: engineered,
        coverage,
        precision_5cm: precision,
    }
}

/// The table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Table {
    /// What the numbers are.
    pub metric: &'static str,
    /// The split judged.
    pub split: Split,
    /// Per environment.
    pub environments: BTreeMap<String, Row>,
    /// Over every environment.
    pub combined: Row,
    /// Over the pairs between two sequences over one ground: the same floor on another
    /// day, in other conditions (a row of nothing where the split has none).
    pub across_days: Row,
}

/// Each model's prediction for one pair, m (`None` where a model gives none), in the order
/// of [`Errors`]: engineered, engineered on the window, zeroth, linear, nonlinear.
pub type Predictions = [Option<f64>; 5];

/// Where the linear head's prediction is in [`Predictions`]: the gates and sigma are its.
pub const LINEAR: usize = 3;
/// Where the engineered model's on the learned model's window is in [`Predictions`].
pub const ENGINEERED_WINDOW: usize = 1;

/// One pair of the split (a revisit or a negative), scored.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scored {
    /// The pair.
    pub pair: SubmapPair,
    /// What each model predicts (for a negative, what there is: nothing is judged on it).
    pub predictions: Predictions,
    /// Whether the learned model's gates accept it.
    pub accepted: bool,
    /// The learned model's sigma, m.
    pub sigma_m: f64,
}

/// Each model's RMSE over `entries`, cm.
fn errors(entries: &[&Scored]) -> Errors {
    let rmse = |model: usize| -> Option<f64> {
        if entries.is_empty() {
            return None;
        }
        let squares: Vec<f64> = entries
            .iter()
            .map(|s| s.predictions[model].map(|x| (x - s.pair.shift_m).powi(2)))
            .collect::<Option<_>>()?;
        Some(100.0 * (squares.iter().sum::<f64>() / squares.len() as f64).sqrt())
    };
    Errors {
        engineered: rmse(0),
        engineered_window: rmse(ENGINEERED_WINDOW),
        zeroth: rmse(2),
        linear: rmse(LINEAR),
        nonlinear: rmse(4),
    }
}

/// The row of some pairs (revisits and negatives), with the intervals of a bootstrap over
/// their grounds (`ground_of` names a pair's).
fn row<'s>(entries: &[&'s Scored], ground_of: impl Fn(&Scored) -> &'s str) -> Row {
    let mut grounds: BTreeMap<&str, Vec<&Scored>> = BTreeMap::new();
    for &entry in entries {
        grounds.entry(ground_of(entry)).or_default().push(entry);
    }
    let grounds: Vec<Vec<&Scored>> = grounds.into_values().collect();
    Row {
        intervals_95: intervals(&grounds),
        ..point_row(entries)
    }
}

/// The row of some pairs, its intervals left empty.
fn point_row(entries: &[&Scored]) -> Row {
    let revisits: Vec<&Scored> = entries.iter().copied().filter(|s| s.pair.overlap).collect();
    let accepted: Vec<&Scored> = revisits.iter().copied().filter(|s| s.accepted).collect();
    let errors_m: Vec<(f64, f64)> = accepted
        .iter()
        .filter_map(|s| Some(((s.predictions[LINEAR]? - s.pair.shift_m).abs(), s.sigma_m)))
        .collect();
    let share = |n: usize, of: usize| (of > 0).then(|| n as f64 / of as f64);
    let within = |k: f64| {
        share(
            errors_m.iter().filter(|(e, sigma)| *e <= k * sigma).count(),
            errors_m.len(),
        )
    };
    Row {
        revisits: revisits.len(),
        negatives: entries.len() - revisits.len(),
        rmse_all_cm: errors(&revisits),
        rmse_accepted_cm: errors(&accepted),
        accepted: accepted.len(),
        coverage: share(accepted.len(), revisits.len()),
        precision_5cm: share(
            errors_m.iter().filter(|(e, _)| *e <= 0.05).count(),
            errors_m.len(),
        ),
        false_accepts: entries
            .iter()
            .filter(|s| !s.pair.overlap && s.accepted)
            .count(),
        within_1sigma: within(1.0),
        within_2sigma: within(2.0),
        intervals_95: Intervals::default(),
    }
}

/// Builds the table of `split` from its scored pairs (revisits and negatives).
pub fn table(set: &PairSet, scored: &[Scored], split: Split) -> Table {
    let mut groups: BTreeMap<String, Vec<&Scored>> = BTreeMap::new();
    for entry in scored {
        groups
            .entry(set.environment(&entry.pair).to_owned())
            .or_default()
            .push(entry);
    }
    let all: Vec<&Scored> = scored.iter().collect();
    let ground_of = |s: &Scored| set.submaps[s.pair.a].ground.as_str();
    let across: Vec<&Scored> = scored
        .iter()
        .filter(|s| set.submaps[s.pair.a].sequence != set.submaps[s.pair.b].sequence)
        .collect();
    Table {
        metric: METRIC,
        split,
        environments: groups
            .into_iter()
            .map(|(name, entries)| (name, row(&entries, ground_of)))
            .collect(),
        combined: row(&all, ground_of),
        across_days: row(&across, ground_of),
    }
}

/// The learned model and its baselines on every pair of `split` in `set` (the zeroth
/// baseline from its training revisits): the table.
#[cfg(feature = "learned")]
pub fn evaluate(model: &crate::model::Model, set: &PairSet, split: Split) -> Table {
    table(set, &score(model, set, split), split)
}

/// Every pair of `split` in `set`, scored by the learned model and its baselines.
#[cfg(feature = "learned")]
pub fn score(model: &crate::model::Model, set: &PairSet, split: Split) -> Vec<Scored> {
    let revisits_of_training: Vec<f64> = set
        .split(Split::Training)
        .filter(|p| p.overlap)
        .map(|p| p.shift_m)
        .collect();
    let zeroth =
        revisits_of_training.iter().sum::<f64>() / revisits_of_training.len().max(1) as f64;
    let engineered = crate::engineered::Engineered::default();
    let window = |image: &crate::pairs::SubmapImage| {
        let rows = crate::learned::window_rows(image);
        image.rows_between(rows.start, rows.end)
    };
    let cache = model.feature_cache(set);
    set.split(split)
        .map(|pair| {
            let p = model.predict(
                &model.correlate_pair(&cache, pair),
                [set.submaps[pair.a].saliency, set.submaps[pair.b].saliency],
            );
            // The baselines are judged on revisits only.
            let resolution = set.submaps[pair.a].resolution_m;
            let (a, b) = set.images(pair);
            let register = |a: &crate::pairs::SubmapImage, b: &crate::pairs::SubmapImage| {
                pair.overlap
                    .then(|| engineered.register(a, b, resolution).map(|r| r.shift_m))
                    .flatten()
            };
            if p.accepted && !pair.overlap {
                let (sa, sb) = (&set.submaps[pair.a], &set.submaps[pair.b]);
                tracing::debug!(
                    "false accept: {} #{} and {} #{}{}, {:.2} m along and {:.2} m across, predicted {:.2} m at {:.3}",
                    sa.sequence,
                    sa.index,
                    sb.sequence,
                    sb.index,
                    if pair.reversed { " reversed" } else { "" },
                    pair.shift_m,
                    pair.lateral_m,
                    p.linear_m,
                    p.overlap
                );
            }
            Scored {
                pair: *pair,
                predictions: [
                    register(a, &b),
                    register(&window(a), &window(&b)),
                    Some(zeroth),
                    Some(p.linear_m),
                    Some(p.nonlinear_m),
                ],
                accepted: p.accepted,
                sigma_m: p.sigma_m,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pairs::{GroundSubmap, SubmapImage};

    fn submap(environment: &str) -> GroundSubmap {
        GroundSubmap {
            sequence: format!("{environment}-01"),
            environment: environment.into(),
            ground: format!("{environment}-01"),
            index: 0,
            time_s: [0.0, 1.0],
            image: SubmapImage {
                rows: 1,
                sample_interval_ns: 0.2,
                columns: 1,
                data: vec![0.0],
            },
            resolution_m: 0.02,
            saliency: 1.0,
            start_m: [0.0, 0.0],
            end_m: [2.0, 0.0],
        }
    }

    fn scored(a: usize, shift_m: f64, learned_m: f64, accepted: bool) -> Scored {
        Scored {
            pair: SubmapPair {
                a,
                b: a,
                reversed: false,
                shift_m,
                lateral_m: 0.0,
                overlap: true,
            },
            predictions: [
                Some(shift_m + 0.3),
                Some(shift_m + 0.1),
                Some(0.0),
                Some(learned_m),
                None,
            ],
            accepted,
            sigma_m: 0.01,
        }
    }

    #[test]
    fn every_model_is_judged_on_the_accepted_revisits_and_on_all() {
        let set = PairSet {
            submaps: vec![submap("garage"), submap("factory")],
            pairs: Vec::new(),
            splits: Default::default(),
        };
        let table = table(
            &set,
            &[
                scored(0, 0.5, 0.52, true),
                scored(0, 1.0, 0.0, false),
                scored(1, 0.2, 0.2, false),
            ],
            Split::Validation,
        );
        let garage = table.environments["garage"];
        assert_eq!((garage.accepted, garage.revisits), (1, 2));
        let cm = |v: Option<f64>| v.unwrap();
        assert!((cm(garage.rmse_accepted_cm.linear) - 2.0).abs() < 1e-9);
        assert!((cm(garage.rmse_accepted_cm.engineered) - 30.0).abs() < 1e-9);
        assert!((cm(garage.rmse_accepted_cm.engineered_window) - 10.0).abs() < 1e-9);
        // Over both: sqrt((0.02² + 1²) / 2).
        let all = cm(garage.rmse_all_cm.linear);
        assert!((all - 100.0 * (0.5f64 * (0.0004 + 1.0)).sqrt()).abs() < 1e-9);
        // A model that gives nothing, and an environment with nothing accepted.
        assert_eq!(garage.rmse_accepted_cm.nonlinear, None);
        let factory = table.environments["factory"];
        assert_eq!(factory.rmse_accepted_cm.linear, None);
        assert_eq!(factory.accepted, 0);
        assert_eq!(table.combined.revisits, 3);
    }

    #[test]
    fn the_gates_are_judged_by_what_they_let_through() {
        let set = PairSet {
            submaps: vec![submap("garage")],
            pairs: Vec::new(),
            splits: Default::default(),
        };
        let negative = |accepted| Scored {
            pair: SubmapPair {
                overlap: false,
                ..scored(0, 0.0, 0.0, accepted).pair
            },
            ..scored(0, 0.0, 3.0, accepted)
        };
        let table = table(
            &set,
            &[
                scored(0, 0.5, 0.505, true), // 0.5 cm off: within 1 σ (1 cm)
                scored(0, 0.5, 0.515, true), // 1.5 cm: within 2 σ
                scored(0, 0.5, 0.60, true),  // 10 cm: beyond 5 cm and 2 σ
                scored(0, 1.0, 0.0, false),
                negative(true),
                negative(false),
            ],
            Split::Validation,
        );
        let g = table.environments["garage"];
        assert_eq!((g.revisits, g.negatives, g.false_accepts), (4, 2, 1));
        assert_eq!(g.coverage, Some(0.75));
        let third = |k: f64| Some(k / 3.0);
        assert_eq!(g.precision_5cm, third(2.0));
        assert_eq!(g.within_1sigma, third(1.0));
        assert_eq!(g.within_2sigma, third(2.0));
        // The negatives are no revisits: the errors are over the four revisits.
        assert_eq!(g.accepted, 3);
    }

    #[test]
    fn intervals_come_from_resampling_grounds_not_pairs() {
        let mut garage = |k: usize| GroundSubmap {
            sequence: format!("garage-{k:02}"),
            ground: format!("garage-{k:02}"),
            ..submap("garage")
        };
        let set = PairSet {
            submaps: (0..4).map(&mut garage).collect(),
            pairs: Vec::new(),
            splits: Default::default(),
        };
        // Sequence 0 is 1 cm off on every pair, the others 3, 5 and 7 cm.
        let entries: Vec<Scored> = (0..4)
            .flat_map(|k| {
                let off = 0.01 + 0.02 * k as f64;
                (0..10).map(move |_| scored(k, 0.5, 0.5 + off, true))
            })
            .collect();
        let table = table(&set, &entries, Split::Validation);
        let row = table.combined;
        let [lo, hi] = row.intervals_95.rmse_accepted_linear_cm.unwrap();
        let point = row.rmse_accepted_cm.linear.unwrap();
        assert!(lo < point && point < hi, "{lo} < {point} < {hi}");
        // The spread of four grounds, not of forty pairs: wider than 2 cm.
        assert!(hi - lo > 2.0 && lo >= 1.0 && hi <= 7.0, "[{lo}, {hi}]");
        assert_eq!(row.intervals_95.coverage, Some([1.0, 1.0]));

        // One ground gives no interval.
        let one = &entries[..10];
        let table = super::table(&set, one, Split::Validation);
        assert_eq!(table.combined.intervals_95, Intervals::default());
    }
}
