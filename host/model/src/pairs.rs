//! Submaps over known ground, and the pairs of them the sensor model learns from.
//!
//! A sequence's traces go through the processing chain and are cut into submaps on wheel
//! travel, as the localizer cuts them; each submap is tied to the ground by the total
//! station's positions of its first and last column. Two submaps of another pass over the
//! same line of ground (later in one sequence, or another day's sequence over the same
//! ground) make a *revisit*, with a true along-track shift; two that share no ground make
//! a negative.

use crate::dataset::NamedSequence;
use groundenc_gpr::cutter::{CutSubmap, SubmapCutter};
use groundenc_gpr::processing::ProcessingConfig;
use groundenc_gpr::submap::{Rejected, Submap, SubmapConfig};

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
    /// Time between rows, ns. Row 0 of a processed submap is time zero, which
    /// [`crate::learned::input`] relies on; a window of rows ([`SubmapImage::rows_between`])
    /// or a feature map keeps the spacing but starts later, and is not an input.
    pub sample_interval_ns: f64,
    /// Along-track positions.
    pub columns: usize,
    /// Column after column.
    pub data: Vec<f32>,
}

impl From<&Submap> for SubmapImage {
    /// A processed submap's image, in the models' single precision.
    fn from(submap: &Submap) -> Self {
        Self {
            rows: submap.rows,
            sample_interval_ns: submap.sample_interval_ns,
            columns: submap.columns,
            data: submap.image.iter().map(|&v| v as f32).collect(),
        }
    }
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

    /// The image's rows `first..last` only (a window in time of every trace; its row 0 is
    /// row `first` of this one).
    pub fn rows_between(&self, first: usize, last: usize) -> Self {
        let last = last.min(self.rows);
        let first = first.min(last);
        let data = (0..self.columns)
            .flat_map(|c| self.column(c)[first..last].iter().copied())
            .collect();
        Self {
            rows: last - first,
            data,
            ..*self
        }
    }
}

/// A submap and where it truly lies.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundSubmap {
    /// The sequence it comes from.
    pub sequence: String,
    /// The site's kind (`garage`, `basement`, `factory`).
    pub environment: String,
    /// The ground its sequence drives over (see [`NamedSequence::ground`]).
    pub ground: String,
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

/// Cuts a sequence into submaps over known ground. Traces are placed by the wheel odometry;
/// where the wheel reverses a new run of submaps begins, its columns in the new direction of
/// travel. `stagger` sets of submaps are cut, each starting `length_m / stagger` further
/// along, so that stretches between turns give more than one. Submaps whose true track is
/// not straight are left out.
pub fn ground_submaps(
    named: &NamedSequence,
    config: &SubmapConfig,
    stagger: usize,
) -> Result<Vec<GroundSubmap>, PairError> {
    let NamedSequence {
        name,
        environment,
        sequence,
        radar,
        ground,
    } = named;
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
    let mut cutter = SubmapCutter::with_chain(
        ProcessingConfig::default_chain(window_ns),
        samples,
        radar.sample_interval_ns,
        *config,
        stagger,
    )
    .map_err(|e| PairError::Processing(e.to_string()))?;
    let mut out = Vec::new();
    let keep = |result: Result<CutSubmap, Rejected>,
                out: &mut Vec<GroundSubmap>|
     -> Result<(), PairError> {
        let Ok(CutSubmap { submap, .. }) = result else {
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
            out.push(GroundSubmap {
                sequence: name.to_owned(),
                environment: environment.to_owned(),
                ground: ground.to_owned(),
                index: out.len(),
                time_s: [submap.start_time_s, submap.end_time_s],
                image: SubmapImage::from(&submap),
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
        let yaw_rate = sequence.yaw_rate_at(trace.time_s).unwrap_or(0.0);
        for result in cutter
            .push(trace.time_s, d, yaw_rate, k as u64, &trace.amplitudes)
            .submaps
        {
            keep(result, &mut out)?;
        }
    }
    for result in cutter.flush() {
        keep(result, &mut out)?;
    }
    out.sort_by(|a, b| a.time_s[0].total_cmp(&b.time_s[0]));
    for (i, s) in out.iter_mut().enumerate() {
        s.index = i;
    }
    Ok(out)
}

/// Two submaps of one ground and how they lie on it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubmapPair {
    /// The first submap (the earlier pass in one sequence; across days, the one of the
    /// sequence first by name), by index into the list the pairs were made from.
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

/// How two straight stretches of ground lie: B's line seen from A's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Relation {
    /// B runs the other way.
    pub reversed: bool,
    /// Where B's first point (in A's direction) lies along A's line from A's first, m.
    pub shift_m: f64,
    /// How far B's first point (in A's direction) is from A's line, m.
    pub lateral_m: f64,
    /// The cosine of the angle between the lines (sign ignored).
    pub cos: f64,
    /// The share of A's length that B covers (negative: they are this far apart).
    pub shared: f64,
    /// Signed distances of B's two ends from A's line (left positive), m.
    pub across_m: [f64; 2],
}

impl Relation {
    /// How B (`b_start_m` to `b_end_m`) lies relative to A (`a_start_m` to `a_end_m`).
    pub fn between(a: [[f64; 2]; 2], b: [[f64; 2]; 2]) -> Self {
        let [a0, a1] = a;
        let length = (a1[0] - a0[0]).hypot(a1[1] - a0[1]).max(1e-9);
        let dir = [(a1[0] - a0[0]) / length, (a1[1] - a0[1]) / length];
        let [b0, b1] = b;
        let length_b = (b1[0] - b0[0]).hypot(b1[1] - b0[1]).max(1e-9);
        let dir_b = [(b1[0] - b0[0]) / length_b, (b1[1] - b0[1]) / length_b];
        let cos = dir[0] * dir_b[0] + dir[1] * dir_b[1];
        let reversed = cos < 0.0;
        let (first, last) = if reversed { (b1, b0) } else { (b0, b1) };
        // Along and across A's line from A's first point.
        let along_across = |p: [f64; 2]| {
            let (dx, dy) = (p[0] - a0[0], p[1] - a0[1]);
            (dx * dir[0] + dy * dir[1], dx * dir[1] - dy * dir[0])
        };
        let ((shift_m, across), (_, across_last)) = (along_across(first), along_across(last));
        Self {
            reversed,
            shift_m,
            lateral_m: across.abs(),
            cos: cos.abs(),
            shared: (length - shift_m.abs()) / length,
            across_m: [across, across_last],
        }
    }

    /// A revisit under `rules` (`Some(true)`), a negative (`Some(false)`), or neither.
    pub fn classify(&self, rules: &PairRules) -> Option<bool> {
        let parallel = self.cos > rules.min_cos;
        let close = parallel && self.lateral_m < rules.max_lateral_m;
        if close && self.shared >= rules.min_shared {
            return Some(true);
        }
        // Negatives: B wholly to one side of A's line, far from it, or parallel and beyond
        // its ends.
        let [across, across_last] = self.across_m;
        let aside = across.min(across_last) > rules.negative_lateral_m
            || across.max(across_last) < -rules.negative_lateral_m;
        (aside || (close && self.shared < 0.0)).then_some(false)
    }
}

/// Every revisit and negative among `submaps`: pairs over one ground, each another pass
/// over it: in one sequence, B begins at least `min_gap_s` after A ends; across sequences
/// (the same ground on another day), A's sequence is the first by name.
pub fn pairs(submaps: &[GroundSubmap], rules: &PairRules) -> Vec<SubmapPair> {
    let mut out = Vec::new();
    for (a, sa) in submaps.iter().enumerate() {
        for (b, sb) in submaps.iter().enumerate() {
            let another_pass = if sb.sequence == sa.sequence {
                sb.time_s[0] >= sa.time_s[1] + rules.min_gap_s
            } else {
                sa.sequence < sb.sequence
            };
            if sb.ground != sa.ground || !another_pass {
                continue;
            }
            let relation = Relation::between([sa.start_m, sa.end_m], [sb.start_m, sb.end_m]);
            if let Some(overlap) = relation.classify(rules) {
                out.push(SubmapPair {
                    a,
                    b,
                    reversed: relation.reversed,
                    shift_m: relation.shift_m,
                    lateral_m: relation.lateral_m,
                    overlap,
                });
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2 m submap of `sequence` over `ground`, from x = `from_m` along y = 0.
    fn submap(sequence: &str, ground: &str, time_s: f64, from_m: f64) -> GroundSubmap {
        GroundSubmap {
            sequence: sequence.into(),
            environment: "garage".into(),
            ground: ground.into(),
            index: 0,
            time_s: [time_s, time_s + 4.0],
            image: SubmapImage {
                rows: 0,
                sample_interval_ns: 0.2,
                columns: 0,
                data: Vec::new(),
            },
            resolution_m: 0.02,
            saliency: 1.0,
            start_m: [from_m, 0.0],
            end_m: [from_m + 2.0, 0.0],
        }
    }

    #[test]
    fn passes_pair_within_a_sequence_and_across_days_over_one_ground_only() {
        let submaps = [
            submap("day-1", "floor", 0.0, 0.0),
            submap("day-1", "floor", 30.0, 0.3),
            // Another day over the same floor, whose clock starts again.
            submap("day-2", "floor", 0.0, 0.5),
            // Another floor, at the same coordinates.
            submap("elsewhere", "other", 60.0, 0.2),
        ];
        let found: Vec<(usize, usize)> = pairs(&submaps, &PairRules::default())
            .iter()
            .map(|p| (p.a, p.b))
            .collect();
        // Day 1 with itself once (later after earlier), and each day-1 submap with day 2's
        // once (the first day's first).
        assert_eq!(found, [(0, 1), (0, 2), (1, 2)]);
    }
}
