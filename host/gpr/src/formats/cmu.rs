//! CMU-GPR sequence folders (the rig's recordings, and what the simulator writes): the
//! traces of `gpr_meas.csv` as raw Noggin samples, placed along the line by the wheel
//! odometry of `we_odom_meas.csv` at each trace's time. The radar's timing comes from
//! `metadata.json` when the folder has one, else it is taken to be the rig's Noggin 500.

use std::path::Path;

use groundenc_dataset::{RadarSettings, Sequence};

use super::{Format, ReadError, ReadErrorKind};
use crate::GprLine;

/// Whether `path` is a sequence folder.
pub fn is_sequence(path: &Path) -> bool {
    path.is_dir() && path.join(groundenc_dataset::GPR_FILE).is_file()
}

fn error(path: &Path, message: String) -> ReadError {
    ReadError::new(path, 0, ReadErrorKind::Sequence(message))
}

/// Reads the sequence folder `dir` as a GPR line.
pub fn read(dir: &Path) -> Result<GprLine, ReadError> {
    let sequence = Sequence::read(dir).map_err(|e| error(dir, e.to_string()))?;
    let radar = RadarSettings::read(dir)
        .map_err(|e| error(dir, e.to_string()))?
        .unwrap_or(RadarSettings::NOGGIN_500);
    let samples_per_trace = sequence.gpr.first().map_or(0, |g| g.amplitudes.len());
    let mut samples = Vec::with_capacity(sequence.gpr.len() * samples_per_trace);
    for (row, trace) in sequence.gpr.iter().enumerate() {
        for (column, &a) in trace.amplitudes.iter().enumerate() {
            if a.fract() != 0.0 || a.abs() > f64::from(i32::MAX) {
                return Err(error(
                    dir,
                    format!(
                        "{}:{}: column {}: {a} is not a raw integer sample",
                        groundenc_dataset::GPR_FILE,
                        row + 2,
                        column + 2
                    ),
                ));
            }
            samples.push(a as i32);
        }
    }
    let positions_m = sequence
        .gpr
        .iter()
        .map(|g| sequence.wheel_distance_at(g.time_s))
        .collect::<Option<Vec<f64>>>()
        .unwrap_or_default();
    Ok(GprLine {
        format: Format::CmuGpr,
        samples_per_trace,
        channels: 1,
        sample_interval_ns: radar.sample_interval_ns,
        time_window_ns: radar.sample_interval_ns * samples_per_trace.saturating_sub(1) as f64,
        trace_spacing_m: None,
        frequency_mhz: Some(radar.frequency_mhz),
        positions_m,
        raw_sum: samples.iter().map(|&s| i64::from(s)).sum(),
        samples,
        header_samples: 0,
    })
}
