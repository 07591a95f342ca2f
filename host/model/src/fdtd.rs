//! Revisits cut from an FDTD (gprMax) B-scan of known ground: the sensor model judged on
//! electromagnetics it was never trained, tuned or calibrated on.
//!
//! A gprMax line steps its antenna 1 cm, half the submap grid. Its even and its odd traces
//! are two passes over the same ground, each 2 cm apart and 1 cm from the other, so that no
//! pair compares a trace with itself and every shift falls between grid columns. Each pass
//! is processed on its own (as a drive would be, with the rig's chain) and cut into short
//! staggered submaps, the line being under a metre long; the odd pass is also driven back,
//! for reversed revisits. Pairs follow the suite's rules: revisits share half their length,
//! negatives share no ground.

use std::path::Path;

use groundenc_gpr::cutter::{CutSubmap, SubmapCutter};
use groundenc_gpr::processing::ProcessingConfig;
use groundenc_gpr::submap::SubmapConfig;
use groundenc_sim::gpr::{to_noggin_raw, Antenna};
use groundenc_sim::gprmax;

use crate::dataset::SUBMAP;
use crate::pairs::{GroundSubmap, PairError, SubmapImage};

/// The environment an FDTD line's pairs are reported under.
pub const ENVIRONMENT: &str = "fdtd";

/// Submaps cut from an FDTD line: the suite's grid, short enough that a line of 0.8 m
/// holds two that share no ground (0.36 m each), a new one every 6 cm of a pass.
pub const FDTD_SUBMAP: SubmapConfig = SubmapConfig {
    length_m: 0.36,
    min_length_m: 0.34,
    ..SUBMAP
};

/// Staggered sets of submaps per pass: one opening every 6 cm.
const FDTD_STAGGER: usize = 6;

/// The rate the rig requests traces at, Hz: a pass's trace times.
const TRACE_RATE_HZ: f64 = 20.0;

/// One FDTD line as computed: traces of the field at the receiver, stepped along track.
#[derive(Debug, Clone, PartialEq)]
pub struct FdtdLine {
    /// Traces in the order of the antenna's steps, each of samples from the source's start.
    pub traces: Vec<Vec<f64>>,
    /// Time between samples, ns.
    pub sample_interval_ns: f64,
    /// Where the source's wavelet peaks in a trace, ns (the recorder's time zero).
    pub time_zero_ns: f64,
    /// Midpoint of the first trace along track, m.
    pub first_x_m: f64,
    /// Step between traces, m.
    pub spacing_m: f64,
}

impl FdtdLine {
    /// Reads the gprMax run of `shared/data/gprmax/slab-80` from its folder.
    pub fn slab_80(dir: &Path) -> Result<Self, gprmax::GprMaxError> {
        Ok(Self {
            traces: gprmax::read_bscan(&dir.join("ez_f32le.bin"))?,
            sample_interval_ns: gprmax::ANTENNA.dt_ns,
            time_zero_ns: gprmax::ANTENNA.time_zero_ns,
            first_x_m: gprmax::FIRST_MIDPOINT_M,
            spacing_m: gprmax::TRACE_SPACING_M,
        })
    }

    /// The traces as the rig's Noggin would record them: the samples before its time
    /// zero (2 ns into its traces) dropped, so that a row means the same time after the
    /// direct wave as in the radar the model learned from; and the line's largest
    /// |sample| (the direct wave) at the Noggin's direct-wave level, in its int16 counts.
    fn as_recorded(&self) -> Vec<Vec<f64>> {
        let early_ns = (self.time_zero_ns - Antenna::noggin().time_zero_ns).max(0.0);
        let drop = (early_ns / self.sample_interval_ns).round() as usize;
        let peak = self
            .traces
            .iter()
            .flatten()
            .fold(0.0f64, |m, v| m.max(v.abs()))
            .max(f64::MIN_POSITIVE);
        self.traces
            .iter()
            .map(|t| {
                let scaled: Vec<f64> = t[drop.min(t.len())..].iter().map(|v| v / peak).collect();
                to_noggin_raw(&scaled).into_iter().map(f64::from).collect()
            })
            .collect()
    }
}

/// One pass over the line: its traces with where they were taken, in the order driven.
struct Pass<'a> {
    sequence: String,
    start_s: f64,
    sample_interval_ns: f64,
    traces: Vec<(f64, &'a [f64])>,
}

/// The submaps of every pass of `line`, named `name/forward` (the even pass, then the odd
/// one) and `name/reversed` (the even pass, then the odd one driven back).
pub fn fdtd_submaps(line: &FdtdLine, name: &str) -> Result<Vec<GroundSubmap>, PairError> {
    let recorded = line.as_recorded();
    let traces: Vec<(f64, &[f64])> = recorded
        .iter()
        .enumerate()
        .map(|(k, t)| (line.first_x_m + k as f64 * line.spacing_m, t.as_slice()))
        .collect();
    let every_other = |first: usize| traces.iter().skip(first).step_by(2).copied();
    // The second pass a minute after the first: another drive over the ground. A pass
    // lasts 2 s, under the pair rules' gap, so no pair falls within one pass.
    let passes = [
        ("forward", 0.0, every_other(0).collect()),
        ("forward", 60.0, every_other(1).collect()),
        ("reversed", 0.0, every_other(0).collect()),
        ("reversed", 60.0, every_other(1).rev().collect::<Vec<_>>()),
    ];
    let mut out = Vec::new();
    for (sequence, start_s, traces) in passes {
        out.extend(pass_submaps(&Pass {
            sequence: format!("{name}/{sequence}"),
            start_s,
            sample_interval_ns: line.sample_interval_ns,
            traces,
        })?);
    }
    Ok(out)
}

/// One pass processed with the rig's chain and cut into submaps on the true ground.
fn pass_submaps(pass: &Pass) -> Result<Vec<GroundSubmap>, PairError> {
    let missing = |what| PairError::Missing {
        sequence: pass.sequence.clone(),
        what,
    };
    let (Some(&(x0, first)), Some(&(x1, _))) = (pass.traces.first(), pass.traces.last()) else {
        return Err(missing("no trace"));
    };
    let direction = (x1 - x0).signum();
    // The chain the model's training submaps went through (the Noggin's 40 ns window), not
    // one scaled to this line's shorter window: its dewow would cut into the wavelet.
    let noggin = Antenna::noggin();
    let noggin_window_ns = noggin.dt_ns * (noggin.samples - 1) as f64;
    let mut cutter = SubmapCutter::with_chain(
        ProcessingConfig::default_chain(noggin_window_ns),
        first.len(),
        pass.sample_interval_ns,
        FDTD_SUBMAP,
        FDTD_STAGGER,
    )
    .map_err(|e| PairError::Processing(e.to_string()))?;
    let mut cut = Vec::new();
    for (k, &(x, trace)) in pass.traces.iter().enumerate() {
        let time_s = pass.start_s + k as f64 / TRACE_RATE_HZ;
        cut.extend(
            cutter
                .push(time_s, (x - x0).abs(), 0.0, k as u64, trace)
                .submaps,
        );
    }
    cut.extend(cutter.flush());
    let at = |travel_m: f64| [x0 + direction * travel_m, 0.0];
    Ok(cut
        .into_iter()
        .filter_map(Result::ok)
        .enumerate()
        .map(|(index, CutSubmap { submap, .. })| GroundSubmap {
            sequence: pass.sequence.clone(),
            environment: ENVIRONMENT.to_owned(),
            // Each sequence its own ground: the passes of both share traces.
            ground: pass.sequence.clone(),
            index,
            time_s: [submap.start_time_s, submap.end_time_s],
            image: SubmapImage::from(&submap),
            resolution_m: FDTD_SUBMAP.resolution_m,
            saliency: submap.saliency,
            start_m: at(submap.start_distance_m),
            end_m: at(submap.end_distance_m),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::dataset::PairSet;

    fn slab_80() -> FdtdLine {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/gprmax/slab-80");
        FdtdLine::slab_80(&dir).unwrap()
    }

    #[test]
    fn the_slab_line_gives_revisits_both_ways_and_negatives_between_passes() {
        let submaps = fdtd_submaps(&slab_80(), "slab-80").unwrap();
        assert_eq!(submaps.len(), 4 * 8, "8 submaps from each of 4 passes");
        assert!(submaps.iter().all(|s| s.image.columns == 19));
        let set = PairSet::from_submaps(submaps, BTreeMap::new());
        let count = |f: &dyn Fn(&crate::pairs::SubmapPair) -> bool| {
            set.pairs.iter().filter(|p| f(p)).count()
        };
        assert!(count(&|p| p.overlap && !p.reversed) >= 30);
        assert!(count(&|p| p.overlap && p.reversed) >= 30);
        assert!(count(&|p| !p.overlap) >= 4);
        for p in &set.pairs {
            let (a, b) = (&set.submaps[p.a], &set.submaps[p.b]);
            // A is on the even traces, B on the odd ones: an odd number of centimetres apart.
            assert!(a.time_s[0] < 60.0 && b.time_s[0] >= 60.0);
            let cm = (100.0 * p.shift_m).round();
            assert!(
                (100.0 * p.shift_m - cm).abs() < 1e-9 && cm.rem_euclid(2.0) == 1.0,
                "{p:?}"
            );
            assert_eq!(p.overlap, p.shift_m.abs() <= 0.18, "{p:?}");
        }
    }

    #[test]
    fn the_line_is_recorded_as_the_noggin_would() {
        let line = slab_80();
        let recorded = line.as_recorded();
        // 2.83 ns of gprMax's delay against the Noggin's 2 ns: 8 samples of 0.1 ns dropped.
        assert_eq!(recorded[0].len(), line.traces[0].len() - 8);
        let peak = recorded
            .iter()
            .flatten()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        assert_eq!(peak, (32767.0f64 / 2.0).round());
        assert!(recorded.iter().flatten().all(|v| v.fract() == 0.0));
    }
}
