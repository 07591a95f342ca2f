//! The submap cutter: raw traces with their wheel distance in, processed submaps out, as the
//! rig drives. One piece of code for every user: the localizer, the pair miner, `groundenc
//! submaps` and `groundenc register`.
//!
//! Traces go through the processing chain and into `stagger` staggered [`SubmapBuilder`]s,
//! one opening every `length_m / stagger` of travel, so that a stretch gives overlapping
//! submaps. Where the wheel reverses by more than [`REVERSAL_M`], a new *run* begins: the
//! builders start again, and the new run's columns are in its own direction of travel (the
//! same ground, seen the other way).

use crate::processing::{ConfigError, Processor};
use crate::submap::{Rejected, Submap, SubmapBuilder, SubmapConfig};

/// A reversal of the wheel by more than this ends a run, m (less is the cart rocking at a
/// stop).
pub const REVERSAL_M: f64 = 0.02;

/// A submap from the cutter, and which way the wheel turned while it was recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct CutSubmap {
    /// The submap; its distances are travel along its run (growing in its columns' order).
    pub submap: Submap,
    /// +1 when the wheel turned forward (the body's x axis) while it was recorded, −1 when
    /// it turned backward (the cart reversing).
    pub wheel_direction: f64,
}

/// What one trace gave.
#[derive(Debug, Default)]
pub struct Cut {
    /// The trace opens a submap (the localizer puts a keyframe at it).
    pub opens_submap: bool,
    /// Submaps completed by it (or why their stretch was rejected).
    pub submaps: Vec<Result<CutSubmap, Rejected>>,
}

/// Cuts a stream of raw traces into processed submaps.
pub struct SubmapCutter {
    processor: Processor,
    config: SubmapConfig,
    offsets: Vec<f64>,
    builders: Vec<SubmapBuilder>,
    /// The current run: its direction of wheel travel, where it started, how far it got.
    sign: f64,
    origin_m: f64,
    extreme_m: f64,
}

impl SubmapCutter {
    /// A cutter of `stagger` staggered sets of submaps cut by `config`, processing traces
    /// with `processor`.
    pub fn new(processor: Processor, config: SubmapConfig, stagger: usize) -> Self {
        let stagger = stagger.max(1);
        let offsets = (0..stagger)
            .map(|k| k as f64 * config.length_m / stagger as f64)
            .collect();
        let mut cutter = Self {
            processor,
            config,
            offsets,
            builders: Vec::new(),
            sign: 1.0,
            origin_m: 0.0,
            extreme_m: 0.0,
        };
        cutter.builders = cutter.new_builders();
        cutter
    }

    /// A cutter for traces of `samples` samples `dt_ns` apart with the processing `chain`.
    pub fn with_chain(
        chain: crate::processing::ProcessingConfig,
        samples: usize,
        dt_ns: f64,
        config: SubmapConfig,
        stagger: usize,
    ) -> Result<Self, ConfigError> {
        Ok(Self::new(
            Processor::new(chain, samples, dt_ns)?,
            config,
            stagger,
        ))
    }

    fn new_builders(&self) -> Vec<SubmapBuilder> {
        self.offsets
            .iter()
            .map(|_| SubmapBuilder::new(self.config, self.processor.dt_ns()))
            .collect()
    }

    /// How submaps are cut.
    pub fn config(&self) -> &SubmapConfig {
        &self.config
    }

    /// Takes one raw trace recorded at `time_s` with the wheel at `distance_m` (signed),
    /// the robot turning at `yaw_rate_radps`; `id` is kept in the submaps' `keyframes`.
    pub fn push(
        &mut self,
        time_s: f64,
        distance_m: f64,
        yaw_rate_radps: f64,
        id: u64,
        raw: &[f64],
    ) -> Cut {
        let mut cut = Cut::default();
        if self.sign * (distance_m - self.extreme_m) < -REVERSAL_M {
            cut.submaps = self.flush();
            self.builders = self.new_builders();
            (self.sign, self.origin_m) = (-self.sign, self.extreme_m);
        }
        if self.sign * (distance_m - self.extreme_m) > 0.0 {
            self.extreme_m = distance_m;
        }
        let processed = self.processor.process(raw);
        let travel = self.sign * (distance_m - self.origin_m);
        let mut ended = false;
        for (builder, offset) in self.builders.iter_mut().zip(&self.offsets) {
            if travel < *offset {
                continue;
            }
            let result = builder.push(time_s, travel, yaw_rate_radps, id, &processed);
            ended |= result.is_some();
            cut.opens_submap |= builder.traces() == 1;
            let sign = self.sign;
            cut.submaps.extend(result.map(|r| {
                r.map(|submap| CutSubmap {
                    submap,
                    wheel_direction: sign,
                })
            }));
        }
        if ended {
            self.processor.end_submap();
        }
        cut
    }

    /// Closes every submap in progress (at the end of a stream, or of a run).
    pub fn flush(&mut self) -> Vec<Result<CutSubmap, Rejected>> {
        let sign = self.sign;
        let out: Vec<_> = self
            .builders
            .iter_mut()
            .filter_map(SubmapBuilder::flush)
            .map(|r| {
                r.map(|submap| CutSubmap {
                    submap,
                    wheel_direction: sign,
                })
            })
            .collect();
        self.processor.end_submap();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::processing::ProcessingConfig;

    fn cutter(stagger: usize) -> SubmapCutter {
        let config = SubmapConfig {
            length_m: 1.0,
            resolution_m: 0.02,
            min_length_m: 0.8,
            max_gap_m: 0.1,
            ..SubmapConfig::default()
        };
        SubmapCutter::with_chain(ProcessingConfig::default(), 4, 0.2, config, stagger).unwrap()
    }

    /// Drives `distances` and returns the submaps and which traces opened one.
    fn drive(c: &mut SubmapCutter, distances: &[f64]) -> (Vec<CutSubmap>, Vec<usize>) {
        let (mut out, mut opened) = (Vec::new(), Vec::new());
        for (k, &d) in distances.iter().enumerate() {
            let cut = c.push(k as f64 * 0.05, d, 0.0, k as u64, &[d, 1.0, -d, 0.5]);
            if cut.opens_submap {
                opened.push(k);
            }
            out.extend(cut.submaps.into_iter().flatten());
        }
        out.extend(c.flush().into_iter().flatten());
        (out, opened)
    }

    #[test]
    fn staggered_submaps_open_every_quarter_of_their_length_and_tile_the_travel() {
        let distances: Vec<f64> = (0..=300).map(|k| k as f64 * 0.01).collect();
        let (submaps, opened) = drive(&mut cutter(4), &distances);
        // Every 0.25 m a submap opens, at the trace that reached it.
        assert_eq!(&opened[..5], &[0, 25, 50, 75, 100]);
        assert!(submaps.len() >= 9, "{}", submaps.len());
        for s in &submaps {
            assert_eq!(s.wheel_direction, 1.0);
            // Each submap begins at a trace that opened one.
            assert!(opened.contains(&(s.submap.keyframes[0] as usize)));
        }
    }

    #[test]
    fn a_reversal_starts_a_run_whose_columns_follow_the_new_direction() {
        let mut distances: Vec<f64> = (0..=150).map(|k| k as f64 * 0.01).collect();
        distances.extend((1..=150).map(|k| 1.5 - k as f64 * 0.01));
        let (submaps, _) = drive(&mut cutter(1), &distances);
        let back: Vec<_> = submaps.iter().filter(|s| s.wheel_direction < 0.0).collect();
        assert!(!back.is_empty());
        let first_back = back[0];
        // Its first column is the ground at 1.5 m, its travel grows along its columns.
        assert!(first_back.submap.start_distance_m.abs() < 0.03);
        assert!((first_back.submap.at(0, 0) - 1.5).abs() < 0.03);
        assert!(first_back.submap.at(0, first_back.submap.columns - 1) < 1.5 - 0.7);
    }
}
