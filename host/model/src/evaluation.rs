//! The analogue of the paper's Table I: the validation error of each model per environment.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::dataset::PairSet;
use crate::pairs::SubmapPair;

/// The error every table entry is: the root mean square of predicted minus true along-track
/// shift over the validation revisits, in centimetres.
pub const METRIC: &str = "RMSE of the along-track shift over validation revisits, cm";

/// One row of the table: each model's error, cm (`None` for a model not given).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Errors {
    /// The correlation baseline.
    pub engineered: f64,
    /// The mean training shift.
    pub zeroth: f64,
    /// Correlation features, linear head.
    pub linear: Option<f64>,
    /// Correlation features, nonlinear head.
    pub nonlinear: Option<f64>,
    /// Revisits it is measured on.
    pub pairs: usize,
}

/// The table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Table {
    /// What the numbers are.
    pub metric: &'static str,
    /// Per environment, and `combined` over all.
    pub environments: BTreeMap<String, Errors>,
}

/// Each model's prediction for one pair, m (`None` where a model gives none).
pub type Predictions = [Option<f64>; 4];

/// Builds the table from per-pair predictions `[engineered, zeroth, linear, nonlinear]` on
/// the validation revisits.
pub fn table(set: &PairSet, predictions: &[(SubmapPair, Predictions)]) -> Table {
    let mut groups: BTreeMap<String, Vec<&(SubmapPair, Predictions)>> = BTreeMap::new();
    for entry in predictions {
        groups
            .entry(set.environment(&entry.0).to_owned())
            .or_default()
            .push(entry);
        groups.entry("combined".into()).or_default().push(entry);
    }
    let environments = groups
        .into_iter()
        .map(|(name, entries)| {
            let rmse = |model: usize| -> Option<f64> {
                let errors: Vec<f64> = entries
                    .iter()
                    .map(|(p, pred)| pred[model].map(|x| x - p.shift_m))
                    .collect::<Option<_>>()?;
                let mean = errors.iter().map(|e| e * e).sum::<f64>() / errors.len().max(1) as f64;
                Some(100.0 * mean.sqrt())
            };
            let errors = Errors {
                engineered: rmse(0).unwrap_or(f64::NAN),
                zeroth: rmse(1).unwrap_or(f64::NAN),
                linear: rmse(2),
                nonlinear: rmse(3),
                pairs: entries.len(),
            };
            (name, errors)
        })
        .collect();
    Table {
        metric: METRIC,
        environments,
    }
}
