//! Submaps over known ground, and the pairs of them the sensor model learns from.
//!
//! A sequence's traces go through the processing chain and are cut into submaps on wheel
//! travel, as the localizer cuts them; each submap is tied to the ground by the total
//! station's positions of its first and last column. Two submaps of one sequence that are
//! not consecutive and lie over the same line of ground make a *revisit*, with a true
//! along-track shift; two that share no ground make a negative.

use groundenc_dataset::{RadarSettings, Sequence};
use groundenc_gpr::processing::{ProcessingConfig, Processor};
use groundenc_gpr::submap::{SubmapBuilder, SubmapConfig};

/// Why a sequence gave no submaps.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PairError {
    /// The processing chain refused the radar's settings.
    #[error("processing chain: {0}")]
    Processing(String),
    /// A record the submaps need is missing.
    #[error("sequence {sequence}: {what}")]
    Missing {
        /// The sequence.
        sequence: String,
        /// What is missing.
        what: &'static str,
    },
}

/// A processed submap image: `rows` samples by `columns` along-track positions.
#[derive(Debug, Clone, PartialEq)]
pub struct SubmapImage {
    /// Time samples per column.
    pub rows: usize,
    /// Along-track positions.
    pub columns: usize,
    /// Column after column.
    pub data: Vec<f32>,
}

impl SubmapImage {
    /// Column `c`.
    pub fn column(&self, c: usize) -> &[f32] {
        &self.data[c * self.rows..(c + 1) * self.rows]
    }

    /// The image with its columns in the opposite order (the same ground, driven the other
    /// way).
    pub fn reversed(&self) -> Self {
        let data = (0..self.columns)
            .rev()
            .flat_map(|c| self.column(c).iter().copied())
            .collect();
        Self { data, ..*self }
    }
}

/// A submap and where it truly lies.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundSubmap {
    /// The sequence it comes from.
    pub sequence: String,
    /// The site's kind (`garage`, `basement`, `factory`).
    pub environment: String,
    /// Its place among its sequence's submaps.
    pub index: usize,
    /// When its first and last traces were recorded, s.
    pub time_s: [f64; 2],
    /// The image, columns in the order of travel.
    pub image: SubmapImage,
    /// Grid spacing along track, m.
    pub resolution_m: f64,
    /// How much the ground changes along it (the submap's saliency).
    pub saliency: f64,
    /// True position of its first column (x, y), m.
    pub start_m: [f64; 2],
    /// True position of its last column, m.
    pub end_m: [f64; 2],
}

impl GroundSubmap {
    /// Unit vector of travel on the ground, and the distance covered.
    fn direction(&self) -> ([f64; 2], f64) {
        let (dx, dy) = (
            self.end_m[0] - self.start_m[0],
            self.end_m[1] - self.start_m[1],
        );
        let length = dx.hypot(dy);
        ([dx / length, dy / length], length)
    }
}

/// Cuts a sequence into submaps over known ground. Traces are placed by the wheel odometry;
/// where the wheel reverses a new run of submaps begins, its columns in the new direction of
/// travel. `stagger` sets of submaps are cut, each starting `length_m / stagger` further
/// along, so that stretches between turns give more than one. Submaps whose true track is
/// not straight are left out.
pub fn ground_submaps(
    name: &str,
    environment: &str,
    sequence: &Sequence,
    radar: &RadarSettings,
    config: &SubmapConfig,
    stagger: usize,
) -> Result<Vec<GroundSubmap>, PairError> {
    let missing = |what| PairError::Missing {
        sequence: name.to_owned(),
        what,
    };
    let samples = sequence
        .gpr
        .first()
        .ok_or_else(|| missing("no GPR trace"))?
        .amplitudes
        .len();
    let window_ns = radar.sample_interval_ns * samples.saturating_sub(1) as f64;
    let mut processor = Processor::new(
        ProcessingConfig::default_chain(window_ns),
        samples,
        radar.sample_interval_ns,
    )
    .map_err(|e| PairError::Processing(e.to_string()))?;
    let mut out = Vec::new();
    let stagger = stagger.max(1);
    let offsets: Vec<f64> = (0..stagger)
        .map(|k| k as f64 * config.length_m / stagger as f64)
        .collect();
    let new_builders = || -> Vec<SubmapBuilder> {
        offsets
            .iter()
            .map(|_| SubmapBuilder::new(*config))
            .collect()
    };
    let mut builders = new_builders();
    // The current run: its direction of wheel travel, where it started, how far it got.
    let (mut sign, mut origin, mut extreme) = (1.0, 0.0, 0.0);
    let keep = |result: Option<Result<groundenc_gpr::submap::Submap, _>>,
                out: &mut Vec<GroundSubmap>|
     -> Result<(), PairError> {
        let Some(Ok(submap)) = result else {
            return Ok(());
        };
        let at = |t| {
            sequence
                .ground_truth_at(t)
                .ok_or_else(|| missing("no total-station position"))
        };
        let (start, end) = (at(submap.start_time_s)?, at(submap.end_time_s)?);
        let travelled = submap.end_distance_m - submap.start_distance_m;
        let straight = (end[0] - start[0]).hypot(end[1] - start[1]);
        if straight > 0.95 * travelled {
            let image = SubmapImage {
                rows: submap.rows,
                columns: submap.columns,
                data: submap.image.iter().map(|&v| v as f32).collect(),
            };
            out.push(GroundSubmap {
                sequence: name.to_owned(),
                environment: environment.to_owned(),
                index: out.len(),
                time_s: [submap.start_time_s, submap.end_time_s],
                image,
                resolution_m: config.resolution_m,
                saliency: submap.saliency,
                start_m: [start[0], start[1]],
                end_m: [end[0], end[1]],
            });
        }
        Ok(())
    };
    for (k, trace) in sequence.gpr.iter().enumerate() {
        let d = sequence
            .wheel_distance_at(trace.time_s)
            .ok_or_else(|| missing("no wheel odometry"))?;
        // A reversal of more than 2 cm ends the run (less is the cart rocking at a stop).
        if sign * (d - extreme) < -0.02 {
            for builder in &mut builders {
                keep(builder.flush(), &mut out)?;
            }
            processor.end_submap();
            builders = new_builders();
            (sign, origin) = (-sign, extreme);
        }
        if sign * (d - extreme) > 0.0 {
            extreme = d;
        }
        let yaw_rate = sequence.yaw_rate_at(trace.time_s).unwrap_or(0.0);
        let processed = processor.process(&trace.amplitudes);
        let travel = sign * (d - origin);
        let mut ended = false;
        for (builder, offset) in builders.iter_mut().zip(&offsets) {
            if travel < *offset {
                continue;
            }
            let result = builder.push(trace.time_s, travel, yaw_rate, k as u64, &processed);
            ended |= result.is_some();
            keep(result, &mut out)?;
        }
        if ended {
            processor.end_submap();
        }
    }
    for builder in &mut builders {
        keep(builder.flush(), &mut out)?;
    }
    out.sort_by(|a, b| a.time_s[0].total_cmp(&b.time_s[0]));
    for (i, s) in out.iter_mut().enumerate() {
        s.index = i;
    }
    Ok(out)
}

/// Two submaps of one sequence and how they lie on the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubmapPair {
    /// The first (earlier) submap, by index into the list the pairs were made from.
    pub a: usize,
    /// The second.
    pub b: usize,
    /// B was driven the other way: its image is compared reversed.
    pub reversed: bool,
    /// Where B's first column (in A's direction) lies along A's line from A's first
    /// column, m: the quantity the models predict.
    pub shift_m: f64,
    /// How far B's line is from A's, m.
    pub lateral_m: f64,
    /// They share ground (a revisit); otherwise a negative.
    pub overlap: bool,
}

/// What makes a pair a revisit or a negative.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairRules {
    /// A revisit's lines lie closer than this, m.
    pub max_lateral_m: f64,
    /// A revisit's submaps share at least this fraction of their length.
    pub min_shared: f64,
    /// A negative's lines lie farther apart than this, or share no ground, m.
    pub negative_lateral_m: f64,
    /// Lines are parallel when the cosine of the angle between them exceeds this.
    pub min_cos: f64,
    /// B begins at least this long after A ends, s.
    pub min_gap_s: f64,
}

impl Default for PairRules {
    fn default() -> Self {
        Self {
            max_lateral_m: 0.05,
            min_shared: 0.5,
            negative_lateral_m: 1.0,
            min_cos: 0.985,
            min_gap_s: 2.0,
        }
    }
}

/// Every revisit and negative among `submaps`: pairs of one sequence, not sequential (B
/// begins at least `min_gap_s` after A ends: another pass over the ground).
pub fn pairs(submaps: &[GroundSubmap], rules: &PairRules) -> Vec<SubmapPair> {
    let mut out = Vec::new();
    for (a, sa) in submaps.iter().enumerate() {
        let (dir, length) = sa.direction();
        for (b, sb) in submaps.iter().enumerate() {
            if sb.sequence != sa.sequence || sb.time_s[0] < sa.time_s[1] + rules.min_gap_s {
                continue;
            }
            let (dir_b, _) = sb.direction();
            let cos = dir[0] * dir_b[0] + dir[1] * dir_b[1];
            let reversed = cos < 0.0;
            let (first, last) = if reversed {
                (sb.end_m, sb.start_m)
            } else {
                (sb.start_m, sb.end_m)
            };
            // Along and across A's line from A's first column.
            let along_across = |p: [f64; 2]| {
                let (dx, dy) = (p[0] - sa.start_m[0], p[1] - sa.start_m[1]);
                (dx * dir[0] + dy * dir[1], dx * dir[1] - dy * dir[0])
            };
            let ((shift_m, across), (_, across_last)) = (along_across(first), along_across(last));
            let lateral_m = across.abs();
            let shared = (length - shift_m.abs()) / length;
            let parallel = cos.abs() > rules.min_cos;
            let overlap = parallel && lateral_m < rules.max_lateral_m && shared >= rules.min_shared;
            // Negatives: B wholly to one side of A's line, far from it, or parallel and
            // beyond its ends.
            let aside = across.min(across_last) > rules.negative_lateral_m
                || across.max(across_last) < -rules.negative_lateral_m;
            let apart = aside || (parallel && lateral_m < rules.max_lateral_m && shared < 0.0);
            if overlap || apart {
                out.push(SubmapPair {
                    a,
                    b,
                    reversed,
                    shift_m,
                    lateral_m,
                    overlap,
                });
            }
        }
    }
    out
}
