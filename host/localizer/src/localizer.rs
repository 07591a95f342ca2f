//! The streaming core: time-ordered measurements in, a pose per keyframe out, with no I/O
//! and no clock of its own (a replayed folder and a frame log run the same code, and so
//! will the live port).
//!
//! Per keyframe the state is a `Pose3` (the IMU's), a velocity and an IMU bias. Between
//! keyframes: a `CombinedImuFactor` (gravity in a Z-up navigation frame); the wheel's travel
//! as an `AlongTrackFactor` (dead-reckoned along the gyro's heading, so that an arc's chord
//! is measured, not its length); and at each keyframe a `BodyVelocityFactor` (the wheel's
//! speed along x, none sideways or up: a cart does not slide). A keyframe is made at every
//! trace that opens a submap (every `length_m / stagger` of travel), on the wheel every
//! `keyframe_interval_s` otherwise. Each keyframe is one `Isam2::update`.
//!
//! Each submap, once cut, is encoded (both directions) and kept. The loop-closure stage
//! ([`crate::closures`]) proposes earlier submaps it could lie over, the method registers
//! them, and a consistent match becomes a GPR factor between the antennas (the lever arm)
//! at the keyframes of the two submaps' first columns (in A's direction), under a Cauchy
//! kernel: a `GroundOffsetFactor` (the model's shift and sigma along track, no offset
//! across: the pairs the models accept share ground) where the estimate knows the pair's
//! offset across well enough to check that, else an `AlongTrackFactor`.

use std::collections::{HashMap, VecDeque};
use std::time::Instant;

use groundenc_dataset::{RadarSettings, Sequence};
use groundenc_gpr::cutter::{CutSubmap, SubmapCutter};
use groundenc_gpr::processing::ProcessingConfig;
use groundenc_gpr::submap::{Rejected, SubmapConfig};
use groundenc_model::engineered::Engineered;
use groundenc_model::pairs::{PairRules, Relation, SubmapImage};
use groundenc_smoother::factors::{
    AlongTrackFactor, BetweenFactor, BodyVelocityFactor, CombinedImuFactor, Factor,
    GroundOffsetFactor, PriorFactor,
};
use groundenc_smoother::imu::{
    ImuBias, NavState, PreintegratedCombinedMeasurements, PreintegrationParams,
};
use groundenc_smoother::isam2::{Isam2, Isam2Params};
use groundenc_smoother::noise::{NoiseModel, RobustKernel};
use groundenc_smoother::{FactorGraph, Key, Pose3, Values};
use nalgebra::{Matrix2, Rotation3, UnitQuaternion, Vector2, Vector3};

use crate::ate::StampedPose;
use crate::closures::{
    gate, judge, ClosureConfig, Detection, Gate, GateMiss, Innovation, Predicted, Verdict,
};
use crate::measurement::Measurement;

mod keyframes;
use keyframes::{factors_of, GapTurn};
mod loop_closures;

/// Gravity, m/s².
pub const GRAVITY_MPS2: f64 = 9.81;

/// The IMU's noise: continuous-time densities and random walks (the MTi-30's Allan
/// variance by default).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuNoise {
    /// Accelerometer noise density, m/s²/√Hz.
    pub accel: f64,
    /// Gyroscope noise density, rad/s/√Hz.
    pub gyro: f64,
    /// Accelerometer bias random walk, m/s³/√Hz.
    pub accel_random_walk: f64,
    /// Gyroscope bias random walk, rad/s²/√Hz.
    pub gyro_random_walk: f64,
    /// Integration noise, m/√s.
    pub integration: f64,
    /// Prior sigma of the accelerometer bias, m/s².
    pub accel_bias_prior: f64,
    /// Prior sigma of the gyroscope bias, rad/s.
    pub gyro_bias_prior: f64,
}

impl Default for ImuNoise {
    fn default() -> Self {
        Self {
            accel: 8.27e-3,
            gyro: 2.28e-3,
            accel_random_walk: 1.33e-4,
            gyro_random_walk: 5.02e-5,
            integration: 1e-4,
            accel_bias_prior: 0.05,
            gyro_bias_prior: 0.005,
        }
    }
}

/// The localizer's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalizerConfig {
    /// How submaps are cut (the learned model's: 2 m on a 2 cm grid).
    pub submap: SubmapConfig,
    /// Staggered submaps per length (one opens every `length_m / stagger`).
    pub stagger: usize,
    /// Longest time between keyframes, s.
    pub keyframe_interval_s: f64,
    /// The antenna's position in the IMU's frame, m.
    pub lever_arm_m: [f64; 3],
    /// The IMU.
    pub imu: ImuNoise,
    /// Wheel travel's sigma: this, m …
    pub wheel_sigma_m: f64,
    /// … plus this share of the travel.
    pub wheel_sigma_per_m: f64,
    /// Sigmas of the body velocity (along, across, up), m/s, standing still …
    pub body_velocity_sigmas_mps: [f64; 3],
    /// … and across grows by this share of the speed (a swaying cart's body is not
    /// quite aligned with its path).
    pub body_velocity_across_per_speed: f64,
    /// An IMU stream silent for longer than this is a gap, s: the last sample is held no
    /// longer, and the keyframe interval is bridged.
    pub imu_gap_s: f64,
    /// A measurement waits for the other streams to pass its time for at most this long, s
    /// (the board sends a trace tens of ms after its trigger, when the radar has answered).
    pub reorder_wait_s: f64,
    /// Loop closures.
    pub closures: ClosureConfig,
    /// Which pairs are proposed.
    pub detection: Detection,
}

impl Default for LocalizerConfig {
    fn default() -> Self {
        Self {
            submap: groundenc_model::dataset::SUBMAP,
            stagger: groundenc_model::dataset::STAGGER,
            keyframe_interval_s: 1.0,
            lever_arm_m: [0.0; 3],
            imu: ImuNoise::default(),
            wheel_sigma_m: 0.002,
            wheel_sigma_per_m: 0.01,
            body_velocity_sigmas_mps: [0.05, 0.04, 0.01],
            body_velocity_across_per_speed: 0.06,
            imu_gap_s: 0.05,
            reorder_wait_s: 0.5,
            closures: ClosureConfig::default(),
            detection: Detection::Own,
        }
    }
}

/// The learned GPR model.
#[cfg(feature = "learned")]
pub use groundenc_model::model::Model as LearnedModel;
#[cfg(feature = "learned")]
use groundenc_model::model::NONE_ACCEPTED;

/// Built without the `learned` feature (no libtorch), there is no learned model: this type
/// has no values, so [`Method::Learned`] cannot be made.
#[cfg(not(feature = "learned"))]
#[derive(Debug)]
pub enum LearnedModel {}

/// Where the GPR measurements come from.
pub enum Method<'m> {
    /// None: IMU and wheel only.
    Odometry,
    /// The engineered correlation model (the paper's rule: of a submap's candidates, the
    /// best correlation).
    Engineered,
    /// The learned model, its gates deciding.
    Learned(&'m LearnedModel),
    /// The true shift (simulated truth) as the measurement.
    Oracle,
}

impl Method<'_> {
    /// Its name in reports.
    pub fn name(&self) -> &'static str {
        match self {
            Method::Odometry => "odometry",
            Method::Engineered => "engineered",
            Method::Learned(_) => "learned",
            Method::Oracle => "oracle",
        }
    }
}

/// What the localizer counted: inputs it refused or bridged, submaps, closures.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Counts {
    /// Measurements taken.
    pub measurements: u64,
    /// Refused: a time or value that is not finite.
    pub not_finite: u64,
    /// Refused: earlier than the last of its stream.
    pub time_backwards: u64,
    /// IMU gaps (the stream silent for longer than `imu_gap_s`).
    pub imu_gaps: u64,
    /// Keyframe intervals the IMU did not cover, bridged by loose factors.
    pub imu_bridged_intervals: u64,
    /// Traces placed without a wheel reading after them (the wheel silent).
    pub traces_without_wheel: u64,
    /// Wheel readings after a stretch the wheel did not count (a board restarted), their
    /// travel extrapolated and its uncertainty added to the keyframe interval's.
    pub wheel_extrapolated: u64,
    /// Keyframes.
    pub keyframes: u64,
    /// Keyframe updates the smoother refused (each named in the log).
    pub update_failures: u64,
    /// Updates whose relinearisation the smoother skipped (the moved points left the
    /// system indeterminate), each named in the log.
    pub relinearizations_skipped: u64,
    /// Submaps kept.
    pub submaps: u64,
    /// Stretches rejected by the submap rules, by reason.
    pub submaps_rejected: std::collections::BTreeMap<String, u64>,
    /// Pairs proposed to the method.
    pub proposed: u64,
    /// Proposals the model refused (gates, low correlation, or truth for the oracle).
    pub refused_by_model: u64,
    /// Matches whose shift lies farther from the estimate's prediction than its sigmas
    /// allow.
    pub off_prediction: u64,
    /// Accepted by the model but a better candidate of the same submap was taken.
    pub superseded: u64,
    /// Closures that entered the graph.
    pub accepted: u64,
    /// Closures that disagreed with accepted ones near them.
    pub inconsistent: u64,
    /// Closures that found no support and expired.
    pub unsupported: u64,
    /// Closures the smoother refused (each named in the log).
    pub refused_by_smoother: u64,
    /// Pairs the gate did not propose, by reason (heading, across, along).
    pub not_proposed: std::collections::BTreeMap<String, u64>,
    /// Accepted closures whose submaps share no ground (simulated truth).
    pub accepted_false_matches: u64,
    /// Accepted closures whose measurement is within 5 cm of the truth.
    pub accepted_within_5cm: u64,
}

/// What became of a proposed closure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ClosureStatus {
    /// It is in the graph.
    Accepted,
    /// It waits for support.
    Pending,
    /// It disagreed with accepted closures near it.
    Inconsistent,
    /// It expired without support.
    Unsupported,
    /// The smoother refused the update that carried it (or the graph the factor).
    Refused,
}

/// A verified match between two submaps, and what became of it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Closure {
    /// The earlier submap.
    pub a: usize,
    /// The later one.
    pub b: usize,
    /// B ran the other way.
    pub reversed: bool,
    /// The model's shift, m.
    pub shift_m: f64,
    /// Its sigma, m.
    pub sigma_m: f64,
    /// The model's own sigma, m: the learned model's calibrated one before the factor's
    /// floor, the configured one for the others; the consistency check judges by it.
    pub model_sigma_m: f64,
    /// The factor's keyframes.
    pub keyframes: [usize; 2],
    /// The factor's measurement (along the first keyframe's x, between the antennas), m.
    pub measured_m: f64,
    /// The factor also says B lies on A's line: where the estimate can check it, or where
    /// the method's verification itself says the two share ground.
    pub on_one_line: bool,
    /// The estimate knows the pair's offset across track (to `lateral_check_m`; or the
    /// truth proposed the pair), so a match between neighbouring passes would show; where
    /// not, it needs more support.
    pub across_checked: bool,
    /// What the truth says the factor should measure, m (simulated sequences).
    pub true_m: Option<f64>,
    /// The submaps share no ground (simulated truth).
    pub false_match: Option<bool>,
    /// Its fate.
    pub status: ClosureStatus,
    /// Wheel travel at its two keyframes, m.
    pub odometer_m: [f64; 2],
}

/// One output of the core.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A keyframe was estimated.
    Keyframe {
        /// Its index.
        index: usize,
        /// Its pose as estimated when it was made.
        pose: StampedPose,
    },
    /// A closure entered the graph (the smoother took the update that carried it).
    Closure(Closure),
}

/// A finished run.
#[derive(Debug, Clone)]
pub struct Run {
    /// The smoothed pose of every keyframe (the IMU's frame).
    pub poses: Vec<StampedPose>,
    /// Every verified closure with its fate.
    pub closures: Vec<Closure>,
    /// What was counted.
    pub counts: Counts,
    /// Seconds each keyframe-making measurement took to process.
    pub keyframe_latencies_s: Vec<f64>,
    /// Seconds spent in the GPR model (encoding and registering).
    pub model_s: f64,
    /// Seconds spent in all.
    pub total_s: f64,
    /// Per proposed pair that truly shares ground (simulated truth): how far its true shift
    /// lay from the estimate's prediction, in the prediction's sigmas.
    pub prediction_z: Vec<f64>,
}

/// The simulated (or surveyed) truth: total-station positions by time.
pub struct GroundTruth(Sequence);

impl GroundTruth {
    /// The truth of a sequence (only its total-station records are kept).
    pub fn of(sequence: &Sequence) -> Option<Self> {
        (!sequence.ground_truth.is_empty()).then(|| {
            Self(Sequence {
                ground_truth: sequence.ground_truth.clone(),
                ..Sequence::default()
            })
        })
    }

    /// The true position at `time_s`.
    pub fn at(&self, time_s: f64) -> Option<Vector3<f64>> {
        self.0.ground_truth_at(time_s).map(Vector3::from)
    }
}

struct Keyframe {
    time_s: f64,
    distance_m: f64,
    odometer_m: f64,
    // The IMU's own orientation (its filter's) then, where a sample was close enough.
    reported_orientation: Option<UnitQuaternion<f64>>,
}

struct KeptSubmap {
    start_key: usize,
    end_key: Option<usize>,
    time_s: [f64; 2],
    wheel_direction: f64,
    length_m: f64,
    images: [SubmapImage; 2],
    /// The learned model's feature maps of both images, encoded once.
    #[cfg(feature = "learned")]
    features: Option<[Vec<SubmapImage>; 2]>,
    #[cfg(feature = "learned")]
    saliency: f64,
}

/// A proposed pair: the earlier submap, whether the later ran the other way, and the
/// estimate's gate (none where the truth proposed the pair: every shift is searched).
struct Candidate {
    a: usize,
    reversed: bool,
    gate: Option<Gate>,
}

impl Candidate {
    /// The estimate knows the pair's offset across track, or the truth proposed it.
    fn across_checked(&self) -> bool {
        self.gate.is_none_or(|g| g.across_checked)
    }
}

/// A registered candidate.
struct Match {
    a: usize,
    reversed: bool,
    shift_m: f64,
    sigma_m: f64,
    model_sigma_m: f64,
    score: f64,
    /// The method's verification says the pair shares ground (not only that it looks
    /// alike), so the factor may say it lies on one line wherever the pair is.
    shares_ground: bool,
    /// The candidate's: the estimate knows the pair's offset across track.
    across_checked: bool,
}

fn pose_key(k: usize) -> Key {
    Key::symbol('x', k as u64)
}
fn velocity_key(k: usize) -> Key {
    Key::symbol('v', k as u64)
}
fn bias_key(k: usize) -> Key {
    Key::symbol('b', k as u64)
}

/// The localizer.
pub struct Localizer<'m> {
    config: LocalizerConfig,
    method: Method<'m>,
    radar: RadarSettings,
    truth: Option<GroundTruth>,
    isam: Isam2,
    params: PreintegrationParams,
    // Input ordering: every measurement waits, in time order, for the other streams to pass
    // its time.
    held: VecDeque<Measurement>,
    last_time_s: [f64; 3],
    latest_time_s: f64,
    // The first measurement's time: a stream not heard from yet holds everything until it
    // has been silent for `reorder_wait_s` since then, so that the first wheel reading
    // waits for an IMU whose first sample comes a little later, and the reverse.
    first_time_s: f64,
    // The wheel.
    wheel: Option<(f64, f64)>,
    wheel_history: VecDeque<(f64, f64)>,
    odometer_m: f64,
    // The IMU and dead reckoning since the last keyframe.
    last_imu: Option<(Vector3<f64>, Vector3<f64>)>,
    last_imu_time_s: f64,
    integrated_until_s: f64,
    gravity_sum: Vector3<f64>,
    // The IMU's own orientation (its filter's) at its latest sample that reported one.
    reported_orientation: Option<(f64, UnitQuaternion<f64>)>,
    pim: Option<PreintegratedCombinedMeasurements>,
    heading_since_keyframe: Rotation3<f64>,
    travel_since_keyframe: Vector3<f64>,
    dead_reckoned_to_m: f64,
    // The sigma of travel the wheel did not count since the last keyframe, m.
    uncounted_since_keyframe_m: f64,
    // Keyframes, submaps, closures.
    keyframes: Vec<Keyframe>,
    trace_keyframe: HashMap<u64, usize>,
    traces: u64,
    cutter: Option<SubmapCutter>,
    /// The processing chain refused the radar's traces (said once).
    cutter_refused: bool,
    submaps: Vec<KeptSubmap>,
    closures: Vec<Closure>,
    pending_factors: FactorGraph,
    /// The closures whose factors are in `pending_factors`.
    pending_closures: Vec<usize>,
    // The IMU's turns across gaps, for the next keyframe's update.
    pending_turns: Vec<GapTurn>,
    counts: Counts,
    prediction_z: Vec<f64>,
    model_s: f64,
    keyframe_latencies_s: Vec<f64>,
    started: Instant,
}

impl<'m> Localizer<'m> {
    /// A localizer with `config`, its GPR measurements from `method`, for traces of `radar`.
    pub fn new(config: LocalizerConfig, method: Method<'m>, radar: RadarSettings) -> Self {
        let n = config.imu;
        let params = PreintegrationParams::z_up(GRAVITY_MPS2).with_sigmas(
            n.accel,
            n.gyro,
            n.integration,
            n.accel_random_walk,
            n.gyro_random_walk,
        );
        Self {
            config,
            method,
            radar,
            truth: None,
            isam: Isam2::new(Isam2Params::for_imu_chains()),
            params,
            held: VecDeque::new(),
            last_time_s: [f64::NEG_INFINITY; 3],
            latest_time_s: f64::NEG_INFINITY,
            first_time_s: f64::INFINITY,
            wheel: None,
            wheel_history: VecDeque::new(),
            odometer_m: 0.0,
            last_imu: None,
            last_imu_time_s: f64::NAN,
            integrated_until_s: f64::NAN,
            gravity_sum: Vector3::zeros(),
            reported_orientation: None,
            pim: None,
            heading_since_keyframe: Rotation3::identity(),
            travel_since_keyframe: Vector3::zeros(),
            dead_reckoned_to_m: 0.0,
            uncounted_since_keyframe_m: 0.0,
            keyframes: Vec::new(),
            trace_keyframe: HashMap::new(),
            traces: 0,
            cutter: None,
            cutter_refused: false,
            submaps: Vec::new(),
            closures: Vec::new(),
            pending_factors: FactorGraph::new(),
            pending_turns: Vec::new(),
            pending_closures: Vec::new(),
            counts: Counts::default(),
            prediction_z: Vec::new(),
            model_s: 0.0,
            keyframe_latencies_s: Vec::new(),
            started: Instant::now(),
        }
    }

    /// Gives the localizer the truth: for the oracle, oracle detection and counting false
    /// matches. It never reaches the estimate otherwise.
    pub fn with_truth(mut self, truth: Option<GroundTruth>) -> Self {
        self.truth = truth;
        self
    }

    /// What was counted so far.
    pub fn counts(&self) -> &Counts {
        &self.counts
    }

    /// Takes one measurement; returns what it produced.
    pub fn push(&mut self, m: Measurement) -> Vec<Event> {
        let started = Instant::now();
        let keyframes = self.keyframes.len();
        let mut events = Vec::new();
        self.counts.measurements += 1;
        if let Some(m) = self.admit(m) {
            self.latest_time_s = self.latest_time_s.max(m.time_s());
            self.first_time_s = self.first_time_s.min(m.time_s());
            self.hold(m);
            self.release(&mut events);
        }
        if self.keyframes.len() > keyframes {
            self.keyframe_latencies_s
                .push(started.elapsed().as_secs_f64());
        }
        events
    }

    /// Refuses what is not finite or goes back in time (counted), passes the rest.
    fn admit(&mut self, m: Measurement) -> Option<Measurement> {
        let stream = m.stream();
        let finite = match &m {
            Measurement::Wheel {
                distance_m,
                uncounted_m,
                ..
            } => distance_m.is_finite() && uncounted_m.is_finite() && *uncounted_m >= 0.0,
            Measurement::Imu {
                accel_mps2,
                gyro_radps,
                ..
            } => accel_mps2.iter().chain(gyro_radps).all(|v| v.is_finite()),
            Measurement::Trace { samples, .. } => samples.iter().all(|v| v.is_finite()),
        };
        let t = m.time_s();
        if !(finite && t.is_finite()) {
            self.counts.not_finite += 1;
            tracing::warn!("refused a measurement at {t} s: a value is not finite");
            return None;
        }
        if t < self.last_time_s[stream] {
            self.counts.time_backwards += 1;
            tracing::warn!(
                "refused a measurement at {t:.4} s: its stream was already at {:.4} s",
                self.last_time_s[stream]
            );
            return None;
        }
        self.last_time_s[stream] = t;
        Some(m)
    }

    /// Holds a measurement in time order (at one instant: the wheel, the IMU, then the
    /// trace, so that a trace finds the wheel and the IMU of its instant).
    fn hold(&mut self, m: Measurement) {
        let key = |m: &Measurement| (m.time_s(), m.stream());
        let (t, s) = key(&m);
        let at = self.held.partition_point(|h| {
            let (th, sh) = key(h);
            th < t || (th == t && sh <= s)
        });
        self.held.insert(at, m);
    }

    /// Processes the held measurements that every stream still sending has passed (or that
    /// waited `reorder_wait_s`), in time order.
    fn release(&mut self, events: &mut Vec<Event>) {
        let wait = self.config.reorder_wait_s;
        while let Some(front) = self.held.front() {
            let t = front.time_s();
            let silent_since = |last: f64| last < self.latest_time_s - wait;
            let passed = self.last_time_s.iter().all(|&last| {
                if last == f64::NEG_INFINITY {
                    silent_since(self.first_time_s)
                } else {
                    last >= t || silent_since(last)
                }
            });
            let stale = t < self.latest_time_s - wait;
            if !(passed || stale) {
                break;
            }
            match self.held.pop_front().expect("a front") {
                Measurement::Wheel {
                    time_s,
                    distance_m,
                    uncounted_m,
                } => {
                    if uncounted_m > 0.0 {
                        self.counts.wheel_extrapolated += 1;
                        self.uncounted_since_keyframe_m += uncounted_m;
                    }
                    self.wheel_reading(time_s, distance_m, events)
                }
                Measurement::Imu {
                    time_s,
                    accel_mps2,
                    gyro_radps,
                    orientation_wxyz,
                } => {
                    let orientation = orientation_wxyz.and_then(attitude_of);
                    self.imu_sample(time_s, accel_mps2.into(), gyro_radps.into(), orientation)
                }
                Measurement::Trace { time_s, samples } => {
                    let next = self.held.iter().find_map(|m| match m {
                        Measurement::Wheel {
                            time_s, distance_m, ..
                        } => Some((*time_s, *distance_m)),
                        _ => None,
                    });
                    let at_or_after = next.is_some() || self.wheel.is_some_and(|w| w.0 >= time_s);
                    if !at_or_after {
                        self.counts.traces_without_wheel += 1;
                    }
                    let distance = self.wheel_distance_at(time_s, next);
                    self.trace(time_s, distance, &samples, events);
                }
            }
        }
    }

    /// The wheel's distance at `time_s`, between the last reading and `next`.
    fn wheel_distance_at(&self, time_s: f64, next: Option<(f64, f64)>) -> f64 {
        match (self.wheel, next) {
            (Some((t0, d0)), Some((t1, d1))) if t1 > t0 => {
                d0 + (d1 - d0) * ((time_s - t0) / (t1 - t0)).clamp(0.0, 1.0)
            }
            (_, Some((_, d1))) => d1,
            (Some((_, d0)), None) => d0,
            (None, None) => 0.0,
        }
    }

    fn imu_sample(
        &mut self,
        time_s: f64,
        accel: Vector3<f64>,
        gyro: Vector3<f64>,
        orientation: Option<UnitQuaternion<f64>>,
    ) {
        let gap = time_s - self.last_imu_time_s > self.config.imu_gap_s;
        if let Some(q) = orientation {
            self.reported_orientation = Some((time_s, q));
        }
        if gap {
            self.counts.imu_gaps += 1;
            tracing::warn!(
                "IMU gap of {:.3} s before {time_s:.3} s",
                time_s - self.last_imu_time_s
            );
            if let Some(after) = orientation {
                self.turn_across_gap(time_s, after);
            }
        }
        if self.last_imu.is_none() {
            self.integrated_until_s = time_s;
        }
        self.integrate_to(time_s);
        if gap || self.last_imu.is_none() {
            self.hold_back_to_keyframe(time_s, accel, gyro);
        }
        if self.keyframes.is_empty() {
            self.gravity_sum += accel;
        }
        self.last_imu = Some((accel, gyro));
        self.last_imu_time_s = time_s;
    }

    /// The first sample after a silence stands for the moments before it too, back to the
    /// keyframe just made, if that is within `imu_gap_s`: the stream and the wheel that
    /// resume together do not leave a keyframe interval a few ms short (and bridged).
    fn hold_back_to_keyframe(&mut self, time_s: f64, accel: Vector3<f64>, gyro: Vector3<f64>) {
        let Some(keyframe_s) = self.keyframes.last().map(|k| k.time_s) else {
            return;
        };
        let dt = time_s - keyframe_s;
        if let Some(pim) = &mut self.pim {
            if dt > 0.0 && dt <= self.config.imu_gap_s && pim.delta_t() == 0.0 {
                if let Err(e) = pim.integrate_held(accel, gyro, dt) {
                    tracing::warn!("IMU sample not held back to its keyframe: {e}");
                }
            }
        }
    }

    /// The IMU's own orientation at `time_s`: its latest sample's, if within `imu_gap_s`.
    fn reported_orientation_at(&self, time_s: f64) -> Option<UnitQuaternion<f64>> {
        self.reported_orientation
            .filter(|&(t, _)| (t - time_s).abs() <= self.config.imu_gap_s)
            .map(|(_, q)| q)
    }

    /// The first sample after a gap reported `after`: the keyframe the wheel made just
    /// before it (within `imu_gap_s`), in the gap, could not know how the cart turned
    /// meanwhile, and the last rate held is a poor guess through a turn's start or end; the
    /// IMU's own filter says, from the latest keyframe that knew its orientation. The
    /// factor goes in with the next update.
    fn turn_across_gap(&mut self, time_s: f64, after: UnitQuaternion<f64>) {
        let Some(b) = self.keyframes.len().checked_sub(1) else {
            return;
        };
        let keyframe = &mut self.keyframes[b];
        if keyframe.reported_orientation.is_some()
            || time_s - keyframe.time_s > self.config.imu_gap_s
        {
            return;
        }
        keyframe.reported_orientation = Some(after);
        let before = self.keyframes[..b]
            .iter()
            .enumerate()
            .rev()
            .find_map(|(a, k)| k.reported_orientation.map(|q| (a, q)));
        if let Some((a, before)) = before {
            self.pending_turns.push(GapTurn {
                a,
                b,
                before,
                after,
            });
        }
    }

    /// Integrates the last IMU sample, held, up to `time_s`, but for no longer than
    /// `imu_gap_s` past its own time: across a gap nothing is made up, and the keyframe
    /// interval it falls in is bridged instead.
    fn integrate_to(&mut self, time_s: f64) {
        let Some((accel, gyro)) = self.last_imu else {
            return;
        };
        let until = time_s.min(self.last_imu_time_s + self.config.imu_gap_s);
        if let Some(pim) = &mut self.pim {
            let bias = *pim.bias_hat();
            let dt = until - self.integrated_until_s;
            // Refused samples were already kept out; a failure here leaves the step out.
            if dt > 0.0 {
                if let Err(e) = pim.integrate_held(accel, gyro, dt) {
                    tracing::warn!("IMU sample not integrated: {e}");
                }
            }
            // The wheel's dead reckoning holds the last rate through a gap (the bridge's
            // best guess of the turn).
            let dt = time_s - self.integrated_until_s;
            if dt > 0.0 {
                self.heading_since_keyframe *= Rotation3::new((gyro - bias.gyro) * dt);
            }
        }
        self.integrated_until_s = self.integrated_until_s.max(time_s);
    }

    /// Dead-reckons the wheel's travel up to `distance_m` along the gyro's heading.
    fn dead_reckon_to(&mut self, distance_m: f64) {
        let step = distance_m - self.dead_reckoned_to_m;
        self.travel_since_keyframe += self.heading_since_keyframe * Vector3::new(step, 0.0, 0.0);
        self.dead_reckoned_to_m = distance_m;
    }

    fn wheel_reading(&mut self, time_s: f64, distance_m: f64, events: &mut Vec<Event>) {
        self.integrate_to(time_s);
        self.dead_reckon_to(distance_m);
        if let Some((_, d)) = self.wheel {
            self.odometer_m += (distance_m - d).abs();
        }
        self.wheel = Some((time_s, distance_m));
        self.wheel_history.push_back((time_s, distance_m));
        while self
            .wheel_history
            .front()
            .is_some_and(|&(t, _)| t < time_s - 0.25)
        {
            self.wheel_history.pop_front();
        }
        let due = self
            .keyframes
            .last()
            .is_none_or(|k| time_s - k.time_s >= self.config.keyframe_interval_s);
        if due {
            self.keyframe(time_s, distance_m, events);
        }
    }

    fn trace(&mut self, time_s: f64, distance_m: f64, samples: &[f64], events: &mut Vec<Event>) {
        self.integrate_to(time_s);
        self.dead_reckon_to(distance_m);
        if self.cutter.is_none() {
            match SubmapCutter::with_chain(
                ProcessingConfig::default_chain(
                    self.radar.sample_interval_ns * samples.len().saturating_sub(1) as f64,
                ),
                samples.len(),
                self.radar.sample_interval_ns,
                self.config.submap,
                self.config.stagger,
            ) {
                Ok(c) => self.cutter = Some(c),
                Err(e) => {
                    if !self.cutter_refused {
                        tracing::error!("no submaps: the processing chain refused the radar: {e}");
                        self.cutter_refused = true;
                    }
                    *self
                        .counts
                        .submaps_rejected
                        .entry("processing chain refused the radar".to_owned())
                        .or_default() += 1;
                    return;
                }
            }
        }
        let yaw_rate = self.last_imu.map_or(0.0, |(_, g)| g.z);
        let id = self.traces;
        self.traces += 1;
        let cut = self
            .cutter
            .as_mut()
            .expect("made above")
            .push(time_s, distance_m, yaw_rate, id, samples);
        if cut.opens_submap {
            if let Some(k) = self.keyframe(time_s, distance_m, events) {
                self.trace_keyframe.insert(id, k);
            }
        }
        for result in cut.submaps {
            self.submap(result);
        }
    }

    /// The loop closures and gap turns still waiting when the stream ends; turns the
    /// smoother refuses along with the closures go in again on their own.
    fn enter_last_factors(&mut self, events: &mut Vec<Event>) {
        let turns = std::mem::take(&mut self.pending_turns);
        if !self.pending_factors.is_empty() {
            let mut graph = std::mem::take(&mut self.pending_factors);
            graph.extend(factors_of(&turns));
            match self.isam.update(graph, Values::new()) {
                Ok(_) => return self.closures_entered(events),
                Err(e) => {
                    self.counts.update_failures += 1;
                    self.closures_refused();
                    tracing::warn!("the last loop closures were refused: {e}");
                }
            }
        }
        if !turns.is_empty() {
            if let Err(e) = self.isam.update(factors_of(&turns), Values::new()) {
                self.counts.update_failures += 1;
                tracing::warn!("the last turn across a gap was refused: {e}");
            }
        }
    }

    /// Relinearises everything a few times at the end, to the optimum. A relinearisation
    /// that leaves the system indeterminate changes nothing, and would again: it ends
    /// this, counted and said.
    fn relinearize_to_the_end(&mut self) {
        for _ in 0..10 {
            if self.isam.is_empty() {
                return;
            }
            match self.isam.relinearize_all() {
                Ok(report) if report.relinearization_skipped => {
                    self.counts.relinearizations_skipped += 1;
                    tracing::warn!(
                        "the final relinearisation left the system indeterminate; the estimate stays at the last linearisation"
                    );
                    return;
                }
                Ok(_) => {}
                Err(e) => {
                    self.counts.update_failures += 1;
                    tracing::warn!("the final relinearisation was refused: {e}");
                    return;
                }
            }
        }
    }

    /// Makes a keyframe at `time_s` (the wheel at `distance_m`), or finds the one there;
    /// `None` when the smoother refused it.
    fn keyframe(&mut self, time_s: f64, distance_m: f64, events: &mut Vec<Event>) -> Option<usize> {
        if let Some(last) = self.keyframes.last() {
            if time_s - last.time_s < 1e-9 {
                return Some(self.keyframes.len() - 1);
            }
        }
        let k = self.keyframes.len();
        let closures = std::mem::take(&mut self.pending_factors);
        let had_closures = !closures.is_empty();
        let (mut graph, values) = self.keyframe_factors(k, time_s, distance_m);
        graph.extend(closures);
        let mut result = self.isam.update(graph, values);
        if let (Err(e), true) = (&result, had_closures) {
            self.counts.update_failures += 1;
            tracing::warn!(
                "keyframe {k}: the smoother refused its loop closures ({e}); they are dropped"
            );
            self.closures_refused();
            let (graph, values) = self.keyframe_factors(k, time_s, distance_m);
            result = self.isam.update(graph, values);
        }
        // In, or refused with the keyframe itself.
        self.pending_turns.clear();
        if result.is_ok() {
            self.closures_entered(events);
        }
        match result {
            Err(e) => {
                self.counts.update_failures += 1;
                tracing::warn!("keyframe at {time_s:.3} s refused by the smoother: {e}");
                return None;
            }
            Ok(report) if report.relinearization_skipped => {
                self.counts.relinearizations_skipped += 1;
                tracing::warn!(
                    "keyframe {k}: relinearising left the system indeterminate; skipped"
                );
            }
            Ok(_) => {}
        }
        if let (Some(previous), Some(pim)) = (self.keyframes.last(), &self.pim) {
            if pim.delta_t() < time_s - previous.time_s - 1e-6 {
                self.counts.imu_bridged_intervals += 1;
            }
        }
        let odometer_m = self.odometer_m + self.wheel.map_or(0.0, |(_, d)| (distance_m - d).abs());
        self.keyframes.push(Keyframe {
            time_s,
            distance_m,
            odometer_m,
            reported_orientation: self.reported_orientation_at(time_s),
        });
        self.counts.keyframes += 1;
        let bias = self.bias(k).unwrap_or(ImuBias {
            accel: Vector3::zeros(),
            gyro: Vector3::zeros(),
        });
        self.pim = Some(PreintegratedCombinedMeasurements::new(
            self.params.clone(),
            bias,
        ));
        self.heading_since_keyframe = Rotation3::identity();
        self.travel_since_keyframe = Vector3::zeros();
        self.uncounted_since_keyframe_m = 0.0;
        if let Some(pose) = self.pose(k) {
            events.push(Event::Keyframe {
                index: k,
                pose: stamped(time_s, &pose),
            });
        }
        Some(k)
    }

    fn pose(&self, k: usize) -> Option<Pose3> {
        self.isam.estimate(pose_key(k))
    }

    fn velocity(&self, k: usize) -> Option<Vector3<f64>> {
        self.isam.estimate(velocity_key(k))
    }

    fn bias(&self, k: usize) -> Option<ImuBias> {
        self.isam.estimate(bias_key(k))
    }

    fn lever_arm(&self) -> Vector3<f64> {
        Vector3::from(self.config.lever_arm_m)
    }

    /// A cut submap: kept, encoded, and matched against earlier ones.
    fn submap(&mut self, result: Result<CutSubmap, Rejected>) {
        let cut = match result {
            Ok(cut) => cut,
            Err(why) => {
                let reason = match why {
                    Rejected::NotMonotonic { .. } => "wheel went backwards",
                    Rejected::Gap { .. } => "gap between traces",
                    Rejected::Turning { .. } => "turning",
                    Rejected::TooShort { .. } => "too short",
                };
                *self
                    .counts
                    .submaps_rejected
                    .entry(reason.to_owned())
                    .or_default() += 1;
                tracing::debug!("submap rejected: {why}");
                return;
            }
        };
        let s = &cut.submap;
        let key_of = |id: Option<&u64>| id.and_then(|id| self.trace_keyframe.get(id)).copied();
        let Some(start_key) = key_of(s.keyframes.first()) else {
            *self
                .counts
                .submaps_rejected
                .entry("no keyframe at its start".to_owned())
                .or_default() += 1;
            return;
        };
        let image = SubmapImage::from(s);
        let reversed = image.reversed();
        let images = [image, reversed];
        let started = Instant::now();
        #[cfg(feature = "learned")]
        let features = match self.method {
            Method::Learned(model) => {
                Some([model.features(&images[0]), model.features(&images[1])])
            }
            _ => None,
        };
        self.model_s += started.elapsed().as_secs_f64();
        self.submaps.push(KeptSubmap {
            start_key,
            end_key: key_of(s.keyframes.last()),
            time_s: [s.start_time_s, s.end_time_s],
            wheel_direction: cut.wheel_direction,
            length_m: s.end_distance_m - s.start_distance_m,
            images,
            #[cfg(feature = "learned")]
            features,
            #[cfg(feature = "learned")]
            saliency: s.saliency,
        });
        self.counts.submaps += 1;
        if !matches!(self.method, Method::Odometry) {
            self.close_loops(self.submaps.len() - 1);
        }
    }

    /// Ends the stream: the last submaps and closures, a last keyframe, and the smoother
    /// run to convergence. Returns the smoothed trajectory.
    pub fn finish(mut self) -> Run {
        let mut events = Vec::new();
        self.latest_time_s = f64::INFINITY;
        self.release(&mut events);
        let last_wheel = self.wheel;
        if let Some(cutter) = &mut self.cutter {
            for result in cutter.flush() {
                self.submap(result);
            }
        }
        let end = last_wheel.or_else(|| {
            self.keyframes
                .last()
                .map(|k| (self.integrated_until_s.max(k.time_s), k.distance_m))
        });
        if let Some((t, d)) = end {
            self.integrate_to(t);
            if self.keyframes.last().is_some_and(|k| t - k.time_s > 0.01) {
                self.dead_reckon_to(d);
                self.keyframe(t, d, &mut events);
            }
        }
        self.enter_last_factors(&mut events);
        self.relinearize_to_the_end();
        for c in &mut self.closures {
            if c.status == ClosureStatus::Pending {
                c.status = ClosureStatus::Unsupported;
                self.counts.unsupported += 1;
            }
        }
        let estimate = self.isam.calculate_estimate();
        let poses = self
            .keyframes
            .iter()
            .enumerate()
            .filter_map(|(k, kf)| Some(stamped(kf.time_s, estimate.get(pose_key(k))?)))
            .collect();
        Run {
            poses,
            closures: self.closures,
            counts: self.counts,
            keyframe_latencies_s: self.keyframe_latencies_s,
            model_s: self.model_s,
            total_s: self.started.elapsed().as_secs_f64(),
            prediction_z: self.prediction_z,
        }
    }
}

/// A reported orientation (w, x, y, z), if it is a finite, non-degenerate quaternion.
fn attitude_of(wxyz: [f64; 4]) -> Option<UnitQuaternion<f64>> {
    let [w, x, y, z] = wxyz;
    let q = nalgebra::Quaternion::new(w, x, y, z);
    let norm = q.norm();
    (norm.is_finite() && norm > 0.5).then(|| UnitQuaternion::new_normalize(q))
}

fn zero_bias() -> ImuBias {
    ImuBias {
        accel: Vector3::zeros(),
        gyro: Vector3::zeros(),
    }
}

fn stamped(time_s: f64, pose: &Pose3) -> StampedPose {
    StampedPose {
        time_s,
        position_m: pose.t,
        rotation: pose.rot,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evaluate::{run_ate, NamedSequence};
    use crate::measurement::from_sequence;
    use groundenc_sim::scene::Environment;
    use groundenc_sim::sequence::SequenceConfig;
    use groundenc_sim::trajectory::PathKind;

    #[test]
    fn a_turn_across_a_gap_survives_the_smoother_refusing_the_closures_beside_it() {
        // The factory L's IMU and wheel lost over the end of its turn (as in
        // `tests/localize.rs`): the IMU's own orientations either side give the turn.
        let config = SequenceConfig::new(Environment::Factory, PathKind::LShape, 7301);
        let sequence = NamedSequence::simulated("factory-l", &config);
        let lost_s = 13.6..14.8;
        let stream = from_sequence(&sequence.sequence)
            .into_iter()
            .filter(|m| matches!(m, Measurement::Trace { .. }) || !lost_s.contains(&m.time_s()));
        let mut localizer =
            Localizer::new(LocalizerConfig::default(), Method::Odometry, sequence.radar);
        let mut poisoned = false;
        for m in stream {
            localizer.push(m);
            if !poisoned && !localizer.pending_turns.is_empty() {
                // A closure the smoother must refuse, waiting beside the turn: it names a
                // keyframe that does not exist.
                let noise = NoiseModel::diagonal(&[1.0; 6]).unwrap();
                let closure =
                    BetweenFactor::new(pose_key(0), pose_key(1 << 20), Pose3::identity(), noise);
                localizer.pending_factors.add(closure).unwrap();
                poisoned = true;
            }
        }
        assert!(poisoned, "no turn across the gap");
        let run = localizer.finish();
        assert_eq!(run.counts.update_failures, 1, "{:?}", run.counts);
        // With the turn 0.10 m; without it (the last rate held) 1.16 m.
        let ate_m = run_ate(&sequence, &run).unwrap().stats.rmse_m;
        assert!(ate_m < 0.3, "ATE {ate_m:.3} m");
    }
}
