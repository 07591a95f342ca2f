//! The paper's trajectory evaluation: every method on every sequence, ATE against the
//! total station, per environment and combined, and what the loop closures let through.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use groundenc_dataset::{BadRows, DatasetError};
pub use groundenc_model::dataset::NamedSequence;
#[cfg(feature = "learned")]
use groundenc_model::model::ModelError;
use groundenc_model::splits::{splits, Split};
use nalgebra::UnitQuaternion;
use serde::Serialize;

use crate::ate::{ate, Alignment, Ate, AteError, StampedPose};
use crate::closures::Detection;
use crate::localizer::{
    Closure, ClosureStatus, Counts, GroundTruth, LearnedModel, Localizer, LocalizerConfig, Method,
    Run,
};
use crate::measurement::{from_frame_log, from_sequence, BoardUnits};

/// The methods, in the order reports list them.
pub const METHODS: [&str; 4] = ["odometry", "engineered", "learned", "oracle"];

/// Reads a sequence folder (simulated, or real CMU-GPR) for localizing: a row that cannot
/// be taken (a NaN, a short row, time going back) is left out and named in the log, and
/// the localizer goes on with the rest. Returns the sequence and how many rows were left
/// out.
pub fn read_sequence(dir: &Path) -> Result<(NamedSequence, usize), DatasetError> {
    let (sequence, skipped) = NamedSequence::read_with(dir, BadRows::Skip)?;
    for e in &skipped {
        tracing::warn!("left out: {e}");
    }
    Ok((sequence, skipped.len()))
}

/// Reads every sequence folder in `dir` as `read_sequence` does.
pub fn read_sequences(dir: &Path) -> Result<Vec<NamedSequence>, DatasetError> {
    NamedSequence::folders(dir)?
        .iter()
        .map(|f| read_sequence(f).map(|(s, _)| s))
        .collect()
}

/// Runs the localizer over a recorded sequence with `method`.
pub fn localize(sequence: &NamedSequence, method: Method, config: &LocalizerConfig) -> Run {
    let mut localizer = Localizer::new(*config, method, sequence.radar)
        .with_truth(GroundTruth::of(&sequence.sequence));
    for m in from_sequence(&sequence.sequence) {
        localizer.push(m);
    }
    localizer.finish()
}

/// Runs the localizer over a board's frame log (as `groundenc loopback --record` or a
/// recording writes it), in `units` (from the `Configure` the host sent). A log has no
/// truth: the oracle refuses every pair.
pub fn localize_frame_log(
    log: &groundenc_link::FrameLog,
    units: BoardUnits,
    radar: groundenc_dataset::RadarSettings,
    method: Method,
    config: &LocalizerConfig,
) -> Run {
    let mut localizer = Localizer::new(*config, method, radar);
    for m in from_frame_log(log, units) {
        localizer.push(m);
    }
    localizer.finish()
}

/// The truth at the times of `poses` (positions interpolated from the total station; the
/// orientation is not measured and is written as the identity).
pub fn truth_at(sequence: &NamedSequence, poses: &[StampedPose]) -> Vec<StampedPose> {
    poses
        .iter()
        .filter_map(|p| {
            let position = sequence.sequence.ground_truth_at(p.time_s)?;
            Some(StampedPose {
                time_s: p.time_s,
                position_m: position.into(),
                rotation: UnitQuaternion::identity(),
            })
        })
        .collect()
}

/// How long a sequence lasts, s (its IMU's first to last sample).
pub fn duration_s(sequence: &NamedSequence) -> f64 {
    match (sequence.sequence.imu.first(), sequence.sequence.imu.last()) {
        (Some(a), Some(b)) => b.time_s - a.time_s,
        _ => 0.0,
    }
}

/// The run's ATE against the sequence's truth (SE(3) alignment, as `evo_ape -a`).
pub fn run_ate(sequence: &NamedSequence, run: &Run) -> Result<Ate, AteError> {
    ate(&truth_at(sequence, &run.poses), &run.poses, Alignment::Se3)
}

/// What one method did on one sequence.
#[derive(Debug, Clone, Serialize)]
pub struct MethodResult {
    /// RMSE of the absolute trajectory error, m (`null` when it could not be computed).
    pub ate_rmse_m: Option<f64>,
    /// Keyframes estimated.
    pub keyframes: usize,
    /// Seconds of sequence.
    pub duration_s: f64,
    /// Seconds the localizer took.
    pub replay_s: f64,
    /// Of those, in the GPR model.
    pub model_s: f64,
    /// Per keyframe: how long the measurement that made it took to process, ms (median,
    /// 99th percentile, largest).
    pub keyframe_latency_ms: Option<Latency>,
    /// What it counted.
    pub counts: Counts,
    /// How good the accepted closures were (simulated truth).
    pub closures: ClosureQuality,
    /// The accepted closures against the truth, for pooling; not printed.
    #[serde(skip)]
    pub judged: Vec<Judged>,
    /// The proposed revisits' true shifts against the prediction, in its sigmas, for
    /// pooling; not printed.
    #[serde(skip)]
    pub prediction_z: Vec<f64>,
    /// Per-pose errors (time, error in m), for pooling; not printed.
    #[serde(skip)]
    pub errors: Vec<(f64, f64)>,
}

/// A latency's distribution, ms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Latency {
    /// Median.
    pub median_ms: f64,
    /// 99th percentile (numpy's linear interpolation).
    pub p99_ms: f64,
    /// Largest.
    pub max_ms: f64,
}

/// The `q` quantile of `sorted` (ascending, not empty), as numpy's linear interpolation.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let x = q * (sorted.len() - 1) as f64;
    let (i, w) = (x.floor() as usize, x - x.floor());
    sorted[i] + w * (sorted[(i + 1).min(sorted.len() - 1)] - sorted[i])
}

impl Latency {
    /// Of `seconds`; `None` when empty.
    pub fn of(seconds: &[f64]) -> Option<Self> {
        let mut ms: Vec<f64> = seconds.iter().map(|s| s * 1e3).collect();
        ms.sort_by(f64::total_cmp);
        (!ms.is_empty()).then(|| Self {
            median_ms: quantile(&ms, 0.5),
            p99_ms: quantile(&ms, 0.99),
            max_ms: ms[ms.len() - 1],
        })
    }
}

/// How far the true shifts of the proposed revisits lay from the estimate's along-track
/// prediction, in its sigmas (simulated truth): the calibration that the search window
/// and the shift gate rest on. A Gaussian gives a median |z| of 0.67, a 90th percentile of
/// 1.64, and 32 %, 4.6 % and 0.27 % beyond 1, 2 and 3 sigmas.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct PredictionCalibration {
    /// Proposed pairs that truly share ground.
    pub revisits: usize,
    /// Median |z|.
    pub median_abs_z: Option<f64>,
    /// 90th percentile of |z|.
    pub p90_abs_z: Option<f64>,
    /// Share with |z| > 1.
    pub beyond_1_sigma: Option<f64>,
    /// Share with |z| > 2.
    pub beyond_2_sigma: Option<f64>,
    /// Share with |z| > 3.
    pub beyond_3_sigma: Option<f64>,
}

impl PredictionCalibration {
    /// Of the revisits' `z`.
    pub fn of(z: &[f64]) -> Self {
        let mut abs: Vec<f64> = z.iter().map(|z| z.abs()).collect();
        abs.sort_by(f64::total_cmp);
        if abs.is_empty() {
            return Self::default();
        }
        let beyond =
            |k: f64| Some(abs.iter().filter(|&&z| z > k).count() as f64 / abs.len() as f64);
        Self {
            revisits: abs.len(),
            median_abs_z: Some(quantile(&abs, 0.5)),
            p90_abs_z: Some(quantile(&abs, 0.9)),
            beyond_1_sigma: beyond(1.0),
            beyond_2_sigma: beyond(2.0),
            beyond_3_sigma: beyond(3.0),
        }
    }
}

/// What the accepted closures were worth, against the truth.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ClosureQuality {
    /// Accepted closures with a truth to compare.
    pub accepted: usize,
    /// RMS of measured minus true, m.
    pub rmse_m: Option<f64>,
    /// Share within 5 cm of the truth (the precision).
    pub within_5cm: Option<f64>,
    /// Share whose error is within their 1 sigma, and 2 sigma (calibration: a Gaussian
    /// gives 0.68 and 0.95).
    pub within_1_sigma: Option<f64>,
    /// See `within_1_sigma`.
    pub within_2_sigma: Option<f64>,
    /// Of those, ran the other way.
    pub reversed: usize,
    /// Mean of measured minus true over the reversed ones, m.
    pub reversed_bias_m: Option<f64>,
}

/// An accepted closure against the truth: its error (m), sigma (m), and whether it ran
/// the other way.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Judged {
    /// Measured minus true, m.
    pub error_m: f64,
    /// Its sigma, m.
    pub sigma_m: f64,
    /// B ran the other way.
    pub reversed: bool,
}

impl Judged {
    /// The accepted closures of a run that have a truth.
    pub fn of(closures: &[Closure]) -> Vec<Judged> {
        closures
            .iter()
            .filter(|c| c.status == ClosureStatus::Accepted)
            .filter_map(|c| {
                Some(Judged {
                    error_m: c.measured_m - c.true_m?,
                    sigma_m: c.sigma_m,
                    reversed: c.reversed,
                })
            })
            .collect()
    }
}

impl ClosureQuality {
    /// The quality of `judged` closures.
    pub fn of(judged: &[Judged]) -> Self {
        let n = judged.len();
        let share = |f: &dyn Fn(&Judged) -> bool| {
            (n > 0).then(|| judged.iter().filter(|j| f(j)).count() as f64 / n as f64)
        };
        let reversed: Vec<f64> = judged
            .iter()
            .filter(|j| j.reversed)
            .map(|j| j.error_m)
            .collect();
        Self {
            accepted: n,
            rmse_m: (n > 0).then(|| {
                (judged.iter().map(|j| j.error_m * j.error_m).sum::<f64>() / n as f64).sqrt()
            }),
            within_5cm: share(&|j| j.error_m.abs() <= 0.05),
            within_1_sigma: share(&|j| j.error_m.abs() <= j.sigma_m),
            within_2_sigma: share(&|j| j.error_m.abs() <= 2.0 * j.sigma_m),
            reversed: reversed.len(),
            reversed_bias_m: (!reversed.is_empty())
                .then(|| reversed.iter().sum::<f64>() / reversed.len() as f64),
        }
    }
}

/// One method over every sequence: what its closures let through.
#[derive(Debug, Clone, Serialize)]
pub struct MethodSummary {
    /// Pairs proposed.
    pub proposed: u64,
    /// Refused by the model.
    pub refused_by_model: u64,
    /// Registered farther from the estimate's prediction than its sigmas allow.
    pub off_prediction: u64,
    /// Accepted into the graph.
    pub accepted: u64,
    /// Refused by the consistency check.
    pub inconsistent: u64,
    /// Expired without support.
    pub unsupported: u64,
    /// Accepted although their submaps share no ground.
    pub accepted_false_matches: u64,
    /// The accepted closures against the truth.
    pub closures: ClosureQuality,
    /// The estimate's along-track prediction of the revisits it proposed.
    pub prediction: PredictionCalibration,
    /// Sequences where its ATE is below the engineered model's, equal (within 0.5 mm: most
    /// often neither closed a loop), above.
    pub against_engineered: [usize; 3],
}

impl MethodSummary {
    fn of(name: &str, sequences: &[SequenceResult]) -> Self {
        let runs: Vec<&MethodResult> = sequences
            .iter()
            .filter_map(|s| s.methods.get(name))
            .collect();
        let sum = |f: fn(&Counts) -> u64| runs.iter().map(|r| f(&r.counts)).sum();
        let judged: Vec<Judged> = runs.iter().flat_map(|r| r.judged.iter().copied()).collect();
        let z: Vec<f64> = runs
            .iter()
            .flat_map(|r| r.prediction_z.iter().copied())
            .collect();
        let mut against_engineered = [0; 3];
        for s in sequences {
            let ate = |m: &str| s.methods.get(m).and_then(|r| r.ate_rmse_m);
            if let (Some(this), Some(engineered)) = (ate(name), ate("engineered")) {
                let k = if (this - engineered).abs() < 5e-4 {
                    1
                } else if this < engineered {
                    0
                } else {
                    2
                };
                against_engineered[k] += 1;
            }
        }
        Self {
            proposed: sum(|c| c.proposed),
            refused_by_model: sum(|c| c.refused_by_model),
            off_prediction: sum(|c| c.off_prediction),
            accepted: sum(|c| c.accepted),
            inconsistent: sum(|c| c.inconsistent),
            unsupported: sum(|c| c.unsupported),
            accepted_false_matches: sum(|c| c.accepted_false_matches),
            closures: ClosureQuality::of(&judged),
            prediction: PredictionCalibration::of(&z),
            against_engineered,
        }
    }
}

/// Every method on one sequence.
#[derive(Debug, Clone, Serialize)]
pub struct SequenceResult {
    /// The sequence.
    pub name: String,
    /// Its site.
    pub environment: String,
    /// By method name.
    #[serde(flatten)]
    pub methods: BTreeMap<String, MethodResult>,
}

/// A group's ATE per method.
#[derive(Debug, Clone, Serialize)]
pub struct GroupResult {
    /// Sequences in it.
    pub sequences: usize,
    /// By method: `ate_rmse_m` over every pose of the group's sequences, and the mean of
    /// the sequences' RMSEs.
    #[serde(flatten)]
    pub methods: BTreeMap<String, serde_json::Value>,
}

/// The whole evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct Evaluation {
    /// `own` or `oracle`.
    pub detection: &'static str,
    /// The split of the learned model's the sequences were taken from, if one was asked for.
    pub split: Option<Split>,
    /// The learned model's overlap gate inside a search window, as run.
    pub learned_min_overlap_windowed: f64,
    /// The learned model's checkpoint, if it ran.
    pub checkpoint: Option<PathBuf>,
    /// Per sequence.
    pub sequences: Vec<SequenceResult>,
    /// Per environment.
    pub environments: BTreeMap<String, GroupResult>,
    /// Over every sequence.
    pub combined: GroupResult,
    /// Over the sequences the learned model was never trained on (its validation split).
    pub held_out: GroupResult,
    /// Over the sequences that revisit their ground (the oracle closes a loop there): the
    /// drift a GPR can remove at all, where a lawnmower's passes never share ground.
    pub revisiting: GroupResult,
    /// Pairs proposed, summed over sequences and GPR methods.
    pub proposed: u64,
    /// Closures accepted, likewise.
    pub accepted: u64,
    /// Accepted closures whose submaps share no ground, likewise.
    pub accepted_false_matches: u64,
    /// Per GPR method over every sequence: what the closures let through.
    pub methods: BTreeMap<String, MethodSummary>,
}

/// How to evaluate.
#[derive(Debug, Clone)]
pub struct EvaluationConfig {
    /// The localizer's settings (the detection among them).
    pub localizer: LocalizerConfig,
    /// The learned model's checkpoint; `None` leaves the learned method out.
    pub checkpoint: Option<PathBuf>,
    /// Sequences localized at once (each with its own model).
    pub jobs: usize,
    /// Only the sequences of this split of the learned model's (see [`groundenc_model::splits::Splits::holds`]).
    pub split: Option<Split>,
}

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvaluationError {
    /// The learned model could not be loaded.
    #[cfg(feature = "learned")]
    #[error("the learned model {path}: {source}")]
    Model {
        /// Its checkpoint.
        path: PathBuf,
        /// Why.
        source: ModelError,
    },
    /// A checkpoint was given to a build without the learned model.
    #[cfg(not(feature = "learned"))]
    #[error("the learned model {0}: this build has no learned model (cargo feature `learned`)")]
    NoLearnedModel(PathBuf),
    /// There is nothing to evaluate.
    #[error("no sequence to evaluate")]
    NoSequences,
    /// No sequence given is of the split asked for.
    #[error("no sequence of the {0} split to evaluate")]
    NoSequenceOfSplit(Split),
    /// A sequence has no ground truth, which ATE needs.
    #[error("{0} has no ground truth (ts_meas.csv): ATE needs it")]
    NoGroundTruth(String),
}

/// The learned model from its checkpoint, for one worker.
#[cfg(feature = "learned")]
fn load_learned(path: &Path) -> Result<LearnedModel, EvaluationError> {
    // Sequences run in parallel; libtorch then keeps to one thread each.
    tch::set_num_threads(1);
    LearnedModel::load(path, tch::Device::Cpu).map_err(|source| EvaluationError::Model {
        path: path.to_owned(),
        source,
    })
}

/// Without the learned model there is nothing to load.
#[cfg(not(feature = "learned"))]
fn load_learned(path: &Path) -> Result<LearnedModel, EvaluationError> {
    Err(EvaluationError::NoLearnedModel(path.to_owned()))
}

/// One method on one sequence.
fn method_result(
    sequence: &NamedSequence,
    method: Method,
    config: &LocalizerConfig,
) -> MethodResult {
    let run = localize(sequence, method, config);
    let ate = run_ate(sequence, &run);
    if let Err(e) = &ate {
        tracing::warn!("{}: no ATE: {e}", sequence.name);
    }
    let duration_s = duration_s(sequence);
    MethodResult {
        ate_rmse_m: ate.as_ref().ok().map(|a| a.stats.rmse_m),
        keyframes: run.poses.len(),
        duration_s,
        replay_s: run.total_s,
        model_s: run.model_s,
        keyframe_latency_ms: Latency::of(&run.keyframe_latencies_s),
        closures: ClosureQuality::of(&Judged::of(&run.closures)),
        judged: Judged::of(&run.closures),
        prediction_z: run.prediction_z,
        counts: run.counts,
        errors: ate
            .map(|a| a.matched.iter().map(|m| (m.0, m.3)).collect())
            .unwrap_or_default(),
    }
}

/// Every method on one sequence.
fn sequence_result(
    sequence: &NamedSequence,
    model: Option<&LearnedModel>,
    config: &LocalizerConfig,
) -> SequenceResult {
    let methods = [
        Some(Method::Odometry),
        Some(Method::Engineered),
        model.map(Method::Learned),
        Some(Method::Oracle),
    ];
    SequenceResult {
        name: sequence.name.clone(),
        environment: sequence.environment.clone(),
        methods: methods
            .into_iter()
            .flatten()
            .map(|m| (m.name().to_owned(), method_result(sequence, m, config)))
            .collect(),
    }
}

/// The ATE of a group of sequences per method (the methods that ran).
fn group(results: &[&SequenceResult]) -> GroupResult {
    let methods = METHODS
        .iter()
        .filter_map(|&name| {
            let runs: Vec<&MethodResult> =
                results.iter().filter_map(|r| r.methods.get(name)).collect();
            if runs.is_empty() {
                return None;
            }
            let errors: Vec<f64> = runs
                .iter()
                .flat_map(|r| r.errors.iter().map(|e| e.1))
                .collect();
            let pooled = crate::ate::stats(&errors).map(|s| s.rmse_m);
            let rmses: Vec<f64> = runs.iter().filter_map(|r| r.ate_rmse_m).collect();
            let mean = (!rmses.is_empty()).then(|| rmses.iter().sum::<f64>() / rmses.len() as f64);
            Some((
                name.to_owned(),
                serde_json::json!({ "ate_rmse_m": pooled, "mean_sequence_rmse_m": mean }),
            ))
        })
        .collect();
    GroupResult {
        sequences: results.len(),
        methods,
    }
}

/// The sequences of `split` (see [`groundenc_model::splits::Splits::holds`]), or all.
pub fn in_split(sequences: &[NamedSequence], split: Option<Split>) -> Vec<&NamedSequence> {
    sequences
        .iter()
        .filter(|s| split.is_none_or(|split| splits().holds(&s.name, split)))
        .collect()
}

/// Runs every method on every sequence of [`in_split`] (`config.split`), `config.jobs`
/// sequences at a time; `progress` is told each sequence's name when it is done.
pub fn evaluate(
    sequences: &[NamedSequence],
    config: &EvaluationConfig,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<Evaluation, EvaluationError> {
    if sequences.is_empty() {
        return Err(EvaluationError::NoSequences);
    }
    let sequences = in_split(sequences, config.split);
    if let Some(split) = config.split.filter(|_| sequences.is_empty()) {
        return Err(EvaluationError::NoSequenceOfSplit(split));
    }
    if let Some(s) = sequences
        .iter()
        .find(|s| s.sequence.ground_truth.is_empty())
    {
        return Err(EvaluationError::NoGroundTruth(s.name.clone()));
    }
    let load = || config.checkpoint.as_deref().map(load_learned).transpose();
    load()?;
    let next = std::sync::atomic::AtomicUsize::new(0);
    let jobs = config.jobs.clamp(1, sequences.len());
    let mut results: Vec<Option<SequenceResult>> = vec![None; sequences.len()];
    let done: Vec<Vec<(usize, SequenceResult)>> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..jobs)
            .map(|_| {
                scope.spawn(
                    || -> Result<Vec<(usize, SequenceResult)>, EvaluationError> {
                        let model = load()?;
                        let mut out = Vec::new();
                        loop {
                            let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            let Some(sequence) = sequences.get(i) else {
                                return Ok(out);
                            };
                            let result =
                                sequence_result(sequence, model.as_ref(), &config.localizer);
                            out.push((i, result));
                            progress(&sequence.name);
                        }
                    },
                )
            })
            .collect();
        workers
            .into_iter()
            .map(|w| w.join().expect("an evaluation worker panicked"))
            .collect::<Result<_, _>>()
    })?;
    for (i, r) in done.into_iter().flatten() {
        results[i] = Some(r);
    }
    let sequences: Vec<SequenceResult> = results.into_iter().flatten().collect();
    let mut environments: BTreeMap<String, Vec<&SequenceResult>> = BTreeMap::new();
    for s in &sequences {
        environments
            .entry(s.environment.clone())
            .or_default()
            .push(s);
    }
    let all: Vec<&SequenceResult> = sequences.iter().collect();
    let held_out: Vec<&SequenceResult> = sequences
        .iter()
        .filter(|s| splits().of(&s.name) == Split::Validation)
        .collect();
    let revisiting: Vec<&SequenceResult> = sequences
        .iter()
        .filter(|s| {
            s.methods
                .get("oracle")
                .is_some_and(|m| m.counts.accepted > 0)
        })
        .collect();
    let sum = |f: fn(&Counts) -> u64| -> u64 {
        sequences
            .iter()
            .flat_map(|s| s.methods.iter())
            .filter(|(name, _)| name.as_str() != "odometry")
            .map(|(_, m)| f(&m.counts))
            .sum()
    };
    Ok(Evaluation {
        detection: match config.localizer.detection {
            Detection::Own => "own",
            Detection::Oracle => "oracle",
        },
        split: config.split,
        learned_min_overlap_windowed: config.localizer.closures.learned_min_overlap_windowed,
        checkpoint: config.checkpoint.clone(),
        environments: environments
            .iter()
            .map(|(name, group_of)| (name.clone(), group(group_of)))
            .collect(),
        combined: group(&all),
        held_out: group(&held_out),
        revisiting: group(&revisiting),
        proposed: sum(|c| c.proposed),
        accepted: sum(|c| c.accepted),
        accepted_false_matches: sum(|c| c.accepted_false_matches),
        methods: METHODS[1..]
            .iter()
            .filter(|&&m| sequences.iter().any(|s| s.methods.contains_key(m)))
            .map(|&m| (m.to_owned(), MethodSummary::of(m, &sequences)))
            .collect(),
        sequences,
    })
}

impl Evaluation {
    /// The methods that ran, in the order reports list them.
    pub fn methods_run(&self) -> Vec<&'static str> {
        METHODS
            .into_iter()
            .filter(|m| self.combined.methods.contains_key(*m))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latencies_take_numpys_percentiles() {
        let seconds: Vec<f64> = (1..=100).map(|k| k as f64 * 1e-3).collect();
        let l = Latency::of(&seconds).unwrap();
        assert!((l.median_ms - 50.5).abs() < 1e-9);
        assert!((l.p99_ms - 99.01).abs() < 1e-9);
        assert_eq!(l.max_ms, 100.0);
        assert_eq!(Latency::of(&[]), None);
    }

    #[test]
    fn the_predictions_calibration_counts_either_side_alike() {
        // |z| from 0.1 to 4.0: the median of forty values, and the shares beyond.
        let z: Vec<f64> = (1..=40)
            .map(|k| if k % 2 == 0 { 1.0 } else { -1.0 } * k as f64 / 10.0)
            .collect();
        let c = PredictionCalibration::of(&z);
        assert_eq!(c.revisits, 40);
        assert!((c.median_abs_z.unwrap() - 2.05).abs() < 1e-9);
        assert!((c.p90_abs_z.unwrap() - 3.61).abs() < 1e-9);
        assert_eq!(c.beyond_1_sigma, Some(30.0 / 40.0));
        assert_eq!(c.beyond_2_sigma, Some(20.0 / 40.0));
        assert_eq!(c.beyond_3_sigma, Some(10.0 / 40.0));
        let negated: Vec<f64> = z.iter().map(|z| -z).collect();
        assert_eq!(PredictionCalibration::of(&negated), c);
        assert_eq!(
            PredictionCalibration::of(&[]),
            PredictionCalibration::default()
        );
    }
}
