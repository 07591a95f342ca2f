//! Submaps: processed traces over a stretch of wheel travel, resampled onto a uniform
//! along-track grid, checked by rule and by saliency, and tied to the trajectory.
//!
//! A [`SubmapBuilder`] takes `(time, wheel distance, trace)` as they come and closes a submap
//! every `length_m` of travel. The submap's columns are the traces linearly interpolated at
//! `start + k · resolution_m`; rows are time samples.

/// How submaps are cut and checked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubmapConfig {
    /// Travel per submap, m.
    pub length_m: f64,
    /// Along-track grid spacing, m.
    pub resolution_m: f64,
    /// Shortest travel a submap may cover, m (a stream that ends early gives a short one).
    pub min_length_m: f64,
    /// Largest distance between consecutive traces, m.
    pub max_gap_m: f64,
    /// Largest |angular rate| while the submap is recorded, rad/s (turning smears the ground).
    pub max_angular_rate_radps: f64,
    /// Rows pooled together before the saliency's mean.
    pub saliency_pool_rows: usize,
}

impl Default for SubmapConfig {
    fn default() -> Self {
        Self {
            length_m: 1.0,
            resolution_m: 0.01,
            min_length_m: 0.8,
            max_gap_m: 0.1,
            max_angular_rate_radps: 0.5,
            saliency_pool_rows: 8,
        }
    }
}

/// Why a stretch of traces gave no submap.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Rejected {
    /// The wheel went backwards inside it.
    #[error("the wheel went backwards by {back_m:.3} m at {time_s:.3} s")]
    NotMonotonic {
        /// How far back.
        back_m: f64,
        /// When.
        time_s: f64,
    },
    /// Two consecutive traces were too far apart.
    #[error("a gap of {gap_m:.3} m between traces at {time_s:.3} s")]
    Gap {
        /// The gap.
        gap_m: f64,
        /// When.
        time_s: f64,
    },
    /// The robot turned too fast.
    #[error("angular rate {rate_radps:.3} rad/s at {time_s:.3} s")]
    Turning {
        /// The rate.
        rate_radps: f64,
        /// When.
        time_s: f64,
    },
    /// It covers too little travel.
    #[error("only {length_m:.3} m of travel")]
    TooShort {
        /// Travel covered.
        length_m: f64,
    },
}

/// A submap and what ties it to the trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct Submap {
    /// Time of its first trace, s.
    pub start_time_s: f64,
    /// Time of its last trace, s.
    pub end_time_s: f64,
    /// Wheel distance of its first column, m.
    pub start_distance_m: f64,
    /// Wheel distance of its last column, m.
    pub end_distance_m: f64,
    /// The keyframes (pose ids) its traces were recorded at, in order, without repeats.
    pub keyframes: Vec<u64>,
    /// Samples per column.
    pub rows: usize,
    /// Time between samples (rows), ns: row `r` is `r · sample_interval_ns` after time zero.
    pub sample_interval_ns: f64,
    /// Columns (grid positions).
    pub columns: usize,
    /// The image, column after column.
    pub image: Vec<f64>,
    /// Average-pooled row-wise standard deviation: how much the ground changes along track.
    pub saliency: f64,
}

impl Submap {
    /// Sample `row` of column `column`.
    pub fn at(&self, row: usize, column: usize) -> f64 {
        self.image[column * self.rows + row]
    }
}

/// One trace with where and when it was taken.
#[derive(Debug, Clone)]
struct Placed {
    time_s: f64,
    distance_m: f64,
    keyframe: u64,
    trace: Vec<f64>,
}

/// Cuts a stream of processed traces into submaps.
pub struct SubmapBuilder {
    config: SubmapConfig,
    sample_interval_ns: f64,
    traces: Vec<Placed>,
    problem: Option<Rejected>,
}

impl SubmapBuilder {
    /// A builder with `config`, for traces of samples `sample_interval_ns` apart.
    pub fn new(config: SubmapConfig, sample_interval_ns: f64) -> Self {
        Self {
            config,
            sample_interval_ns,
            traces: Vec::new(),
            problem: None,
        }
    }

    /// Takes one trace, recorded at `time_s` with the wheel at `distance_m`, the robot turning
    /// at `angular_rate_radps`, near keyframe `keyframe`. Returns a submap (or why the
    /// stretch was rejected) each time `length_m` of travel is complete.
    pub fn push(
        &mut self,
        time_s: f64,
        distance_m: f64,
        angular_rate_radps: f64,
        keyframe: u64,
        trace: &[f64],
    ) -> Option<Result<Submap, Rejected>> {
        if let Some(last) = self.traces.last() {
            let step = distance_m - last.distance_m;
            if step < 0.0 {
                self.problem.get_or_insert(Rejected::NotMonotonic {
                    back_m: -step,
                    time_s,
                });
            } else if step > self.config.max_gap_m {
                self.problem.get_or_insert(Rejected::Gap {
                    gap_m: step,
                    time_s,
                });
            }
        }
        if angular_rate_radps.abs() > self.config.max_angular_rate_radps {
            self.problem.get_or_insert(Rejected::Turning {
                rate_radps: angular_rate_radps,
                time_s,
            });
        }
        self.traces.push(Placed {
            time_s,
            distance_m,
            keyframe,
            trace: trace.to_vec(),
        });
        let start = self.traces[0].distance_m;
        (distance_m - start >= self.config.length_m).then(|| self.finish())
    }

    /// Traces held for the submap in progress (1 right after one closed: the trace that
    /// closed it opens the next).
    pub fn traces(&self) -> usize {
        self.traces.len()
    }

    /// Closes the submap in progress (at the end of a stream); `None` when it is empty.
    pub fn flush(&mut self) -> Option<Result<Submap, Rejected>> {
        (!self.traces.is_empty()).then(|| self.finish())
    }

    fn finish(&mut self) -> Result<Submap, Rejected> {
        let traces = std::mem::take(&mut self.traces);
        // The last trace also opens the next submap, so that submaps tile the travel.
        if let Some(last) = traces.last() {
            self.traces.push(last.clone());
        }
        if let Some(problem) = self.problem.take() {
            return Err(problem);
        }
        let (first, last) = (&traces[0], &traces[traces.len() - 1]);
        let length_m = last.distance_m - first.distance_m;
        if length_m < self.config.min_length_m {
            return Err(Rejected::TooShort { length_m });
        }
        let rows = traces.iter().map(|t| t.trace.len()).max().unwrap_or(0);
        let columns = (length_m / self.config.resolution_m).floor() as usize + 1;
        let mut image = Vec::with_capacity(rows * columns);
        let mut j = 0;
        for c in 0..columns {
            let d = first.distance_m + c as f64 * self.config.resolution_m;
            while j + 2 < traces.len() && traces[j + 1].distance_m < d {
                j += 1;
            }
            let (a, b) = (&traces[j], &traces[(j + 1).min(traces.len() - 1)]);
            let span = b.distance_m - a.distance_m;
            let w = if span > 0.0 {
                ((d - a.distance_m) / span).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let sample = |t: &Placed, r: usize| t.trace.get(r).copied().unwrap_or(0.0);
            image.extend((0..rows).map(|r| (1.0 - w) * sample(a, r) + w * sample(b, r)));
        }
        let mut keyframes: Vec<u64> = traces.iter().map(|t| t.keyframe).collect();
        keyframes.dedup();
        let saliency = saliency(&image, rows, columns, self.config.saliency_pool_rows);
        Ok(Submap {
            start_time_s: first.time_s,
            end_time_s: last.time_s,
            start_distance_m: first.distance_m,
            end_distance_m: first.distance_m + (columns - 1) as f64 * self.config.resolution_m,
            keyframes,
            rows,
            sample_interval_ns: self.sample_interval_ns,
            columns,
            image,
            saliency,
        })
    }
}

/// The standard deviation of every row along track, averaged over pools of `pool` rows, and
/// the largest pool: one feature-rich band of depth is enough to register on.
fn saliency(image: &[f64], rows: usize, columns: usize, pool: usize) -> f64 {
    if rows == 0 || columns < 2 {
        return 0.0;
    }
    let row_std: Vec<f64> = (0..rows)
        .map(|r| {
            let values = (0..columns).map(|c| image[c * rows + r]);
            let mean = values.clone().sum::<f64>() / columns as f64;
            (values.map(|v| (v - mean).powi(2)).sum::<f64>() / columns as f64).sqrt()
        })
        .collect();
    row_std
        .chunks(pool.max(1))
        .map(|c| c.iter().sum::<f64>() / c.len() as f64)
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> SubmapConfig {
        SubmapConfig {
            length_m: 0.5,
            resolution_m: 0.01,
            min_length_m: 0.4,
            max_gap_m: 0.05,
            ..Default::default()
        }
    }

    /// A trace whose every sample is `distance · (1 + row)`: linear along track.
    fn trace_at(d: f64) -> Vec<f64> {
        (0..4).map(|r| d * (1.0 + r as f64)).collect()
    }

    #[test]
    fn irregular_traces_resample_exactly_onto_the_grid() {
        let mut b = SubmapBuilder::new(config(), 0.2);
        let mut d = 0.0;
        let mut out = None;
        for k in 0..200 {
            d += if k % 2 == 0 { 0.013 } else { 0.021 };
            if let Some(s) = b.push(k as f64 * 0.05, d, 0.0, k / 10, &trace_at(d)) {
                out = Some(s.unwrap());
                break;
            }
        }
        let s = out.expect("a submap after 0.5 m");
        assert_eq!(s.rows, 4);
        assert!(s.columns >= 51);
        for c in 0..s.columns {
            let d = s.start_distance_m + c as f64 * 0.01;
            for r in 0..4 {
                assert!(
                    (s.at(r, c) - d * (1.0 + r as f64)).abs() < 1e-9,
                    "column {c} row {r}"
                );
            }
        }
        assert_eq!(
            s.keyframes,
            (0..s.keyframes.len() as u64).collect::<Vec<_>>()
        );
        assert!(s.saliency > 0.0);
    }

    fn run(b: &mut SubmapBuilder, steps: &[(f64, f64)]) -> Vec<Result<Submap, Rejected>> {
        let mut d = 0.0;
        let mut out = Vec::new();
        for (k, &(step, rate)) in steps.iter().enumerate() {
            d += step;
            out.extend(b.push(k as f64 * 0.1, d, rate, 0, &trace_at(d)));
        }
        out
    }

    #[test]
    fn reversing_gaps_and_turning_are_rejected_and_the_next_submap_is_clean() {
        let mut b = SubmapBuilder::new(config(), 0.2);
        let mut steps = vec![(0.02, 0.0); 10];
        steps.push((-0.01, 0.0));
        steps.extend(vec![(0.02, 0.0); 60]);
        let out = run(&mut b, &steps);
        assert!(matches!(out[0], Err(Rejected::NotMonotonic { .. })));
        assert!(out[1].is_ok(), "{:?}", out[1]);

        let mut b = SubmapBuilder::new(config(), 0.2);
        let mut steps = vec![(0.02, 0.0); 5];
        steps.push((0.2, 0.0));
        steps.extend(vec![(0.02, 0.0); 20]);
        assert!(matches!(run(&mut b, &steps)[0], Err(Rejected::Gap { .. })));

        let mut b = SubmapBuilder::new(config(), 0.2);
        let mut steps = vec![(0.02, 0.0); 30];
        steps[7].1 = 0.9;
        assert!(matches!(
            run(&mut b, &steps)[0],
            Err(Rejected::Turning { .. })
        ));
    }

    #[test]
    fn a_short_tail_is_too_short_and_flat_ground_has_no_saliency() {
        let mut b = SubmapBuilder::new(config(), 0.2);
        let mut d = 0.0;
        for k in 0..10 {
            d += 0.02;
            assert!(b.push(k as f64, d, 0.0, 0, &[1.0, 2.0, 3.0]).is_none());
        }
        let tail = b.flush().unwrap();
        assert!(matches!(tail, Err(Rejected::TooShort { .. })));

        let mut b = SubmapBuilder::new(config(), 0.2);
        let mut d = 0.0;
        let flat = loop {
            d += 0.02;
            if let Some(s) = b.push(0.0, d, 0.0, 0, &[1.0, -2.0, 3.0]) {
                break s.unwrap();
            }
        };
        assert!(flat.saliency < 1e-12, "{}", flat.saliency);
    }
}
