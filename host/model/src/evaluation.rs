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

/// Each model's error on some pairs, cm (`None` for a model not given, or no pair).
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
