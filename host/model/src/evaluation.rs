//! The analogue of the paper's Table I: the validation error of each model per environment.
//!
//! The learned model registers only the pairs its gates accept (both submaps salient, and
//! the overlap classifier sure they share features); the paper's pipeline predicts only
//! then. So the table compares every model on those pairs, and beside it, on every
//! validation revisit.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::dataset::PairSet;
use crate::pairs::SubmapPair;

/// The error every table entry is.
pub const METRIC: &str = "RMSE of the along-track shift, cm, over the validation revisits \
    the learned model's gates accept (every model on the same pairs); all_revisits: over \
    every validation revisit";

/// Each model's error on some pairs, cm (`None` where a model gives no prediction for one
/// of them, or there is no pair).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Errors {
    /// The correlation baseline.
    pub engineered: Option<f64>,
    /// The mean training shift.
    pub zeroth: Option<f64>,
    /// Correlation features, linear head.
    pub linear: Option<f64>,
    /// Correlation features, nonlinear head.
    pub nonlinear: Option<f64>,
}

/// One environment's row.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Row {
    /// On the revisits the gates accept.
    #[serde(flatten)]
    pub on_accepted: Errors,
    /// How many revisits the gates accept.
    pub accepted: usize,
    /// On every revisit.
    pub all_revisits: Errors,
    /// Validation revisits.
    pub pairs: usize,
}

/// The table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Table {
    /// What the numbers are.
    pub metric: &'static str,
    /// Per environment, and `combined` over all.
    pub environments: BTreeMap<String, Row>,
}

/// Each model's prediction for one pair, `[engineered, zeroth, linear, nonlinear]`, m
/// (`None` where a model gives none).
pub type Predictions = [Option<f64>; 4];

/// One validation revisit, scored.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scored {
    /// The pair.
    pub pair: SubmapPair,
    /// What each model predicts.
    pub predictions: Predictions,
    /// Whether the learned model's gates accept it.
    pub accepted: bool,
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
        zeroth: rmse(1),
        linear: rmse(2),
        nonlinear: rmse(3),
    }
}

/// Builds the table from the scored validation revisits.
pub fn table(set: &PairSet, scored: &[Scored]) -> Table {
    let mut groups: BTreeMap<String, Vec<&Scored>> = BTreeMap::new();
    for entry in scored {
        groups
            .entry(set.environment(&entry.pair).to_owned())
            .or_default()
            .push(entry);
        groups.entry("combined".into()).or_default().push(entry);
    }
    let environments = groups
        .into_iter()
        .map(|(name, entries)| {
            let accepted: Vec<&Scored> = entries.iter().copied().filter(|s| s.accepted).collect();
            let row = Row {
                on_accepted: errors(&accepted),
                accepted: accepted.len(),
                all_revisits: errors(&entries),
                pairs: entries.len(),
            };
            (name, row)
        })
        .collect();
    Table {
        metric: METRIC,
        environments,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pairs::{GroundSubmap, SubmapImage};

    fn submap(environment: &str) -> GroundSubmap {
        GroundSubmap {
            sequence: format!("{environment}-01"),
            environment: environment.into(),
            index: 0,
            time_s: [0.0, 1.0],
            image: SubmapImage {
                rows: 1,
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
            predictions: [Some(shift_m + 0.3), Some(0.0), Some(learned_m), None],
            accepted,
        }
    }

    #[test]
    fn every_model_is_judged_on_the_accepted_revisits_and_on_all() {
        let set = PairSet {
            submaps: vec![submap("garage"), submap("factory")],
            pairs: Vec::new(),
        };
        let table = table(
            &set,
            &[
                scored(0, 0.5, 0.52, true),
                scored(0, 1.0, 0.0, false),
                scored(1, 0.2, 0.2, false),
            ],
        );
        let garage = table.environments["garage"];
        assert_eq!((garage.accepted, garage.pairs), (1, 2));
        let cm = |v: Option<f64>| v.unwrap();
        assert!((cm(garage.on_accepted.linear) - 2.0).abs() < 1e-9);
        assert!((cm(garage.on_accepted.engineered) - 30.0).abs() < 1e-9);
        // Over both: sqrt((0.02² + 1²) / 2).
        let all = cm(garage.all_revisits.linear);
        assert!((all - 100.0 * (0.5f64 * (0.0004 + 1.0)).sqrt()).abs() < 1e-9);
        // A model that gives nothing, and an environment with nothing accepted.
        assert_eq!(garage.on_accepted.nonlinear, None);
        let factory = table.environments["factory"];
        assert_eq!(factory.on_accepted.linear, None);
        assert_eq!(factory.accepted, 0);
        assert_eq!(table.environments["combined"].pairs, 3);
    }
}
