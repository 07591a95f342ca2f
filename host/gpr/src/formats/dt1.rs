//! Sensors & Software DT1 + HD: the pulseEKKO's and the Noggin's format.
//!
//! The HD file is text, `KEY = value` lines. The DT1 file is traces one after another: a
//! 128-byte header (25 little-endian `f32`s and a comment; field 1 is the position, field 2
//! the number of points) and the samples as little-endian `i16`. The trace header's time
//! window disagrees with the HD's `TOTAL TIME WINDOW` in real files: the HD's is trusted, and
//! so are its start and final positions. Positions in feet are converted to metres.

use std::path::{Path, PathBuf};

use super::{read_bytes, Format, ReadError, ReadErrorKind};
use crate::GprLine;

const TRACE_HEADER_LEN: usize = 128;
const FEET_TO_M: f64 = 0.3048;

/// The HD fields the reader uses.
struct Hd {
    traces: usize,
    points: usize,
    time_window_ns: f64,
    step: Option<f64>,
    start_end: Option<(f64, f64)>,
    to_metres: f64,
    frequency_mhz: Option<f64>,
}

/// The HD beside a DT1: same stem, `.HD` or `.hd`.
fn hd_path(dt1: &Path) -> Option<PathBuf> {
    ["HD", "hd", "Hd"]
        .iter()
        .map(|ext| dt1.with_extension(ext))
        .find(|p| p.exists())
}

fn parse_hd(path: &Path, text: &str) -> Result<Hd, ReadError> {
    let field = |key: &str| {
        text.lines().find_map(|l| {
            let (k, v) = l.split_once('=')?;
            (k.trim().eq_ignore_ascii_case(key)).then(|| v.trim().to_owned())
        })
    };
    let bad = |field: &'static str, value: String, why: &'static str| {
        ReadError::new(path, 0, ReadErrorKind::BadField { field, value, why })
    };
    let number = |key: &'static str| -> Result<Option<f64>, ReadError> {
        match field(key) {
            None => Ok(None),
            Some(v) => match v.parse::<f64>() {
                Ok(x) if x.is_finite() => Ok(Some(x)),
                _ => Err(bad(key, v, "not a finite number")),
            },
        }
    };
    let count = |key: &'static str| -> Result<usize, ReadError> {
        let v = number(key)?
            .ok_or_else(|| ReadError::new(path, 0, ReadErrorKind::MissingField(key)))?;
        if v < 1.0 || v.fract() != 0.0 || v > 1e9 {
            return Err(bad(key, v.to_string(), "must be a positive whole number"));
        }
        Ok(v as usize)
    };
    let points = count("NUMBER OF PTS/TRC")?;
    let traces = count("NUMBER OF TRACES")?;
    let time_window_ns = number("TOTAL TIME WINDOW")?
        .ok_or_else(|| ReadError::new(path, 0, ReadErrorKind::MissingField("TOTAL TIME WINDOW")))?;
    if time_window_ns <= 0.0 {
        return Err(bad(
            "TOTAL TIME WINDOW",
            time_window_ns.to_string(),
            "must be positive",
        ));
    }
    let to_metres = match field("POSITION UNITS").map(|u| u.to_ascii_lowercase()) {
        Some(u) if u.starts_with("ft") || u.starts_with("feet") => FEET_TO_M,
        _ => 1.0,
    };
    Ok(Hd {
        traces,
        points,
        time_window_ns,
        step: number("STEP SIZE USED")?.filter(|s| *s > 0.0),
        start_end: number("STARTING POSITION")?.zip(number("FINAL POSITION")?),
        to_metres,
        frequency_mhz: number("NOMINAL FREQUENCY")?.filter(|f| *f > 0.0),
    })
}

fn f32_at(bytes: &[u8], at: usize) -> f32 {
    f32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
}

/// Reads a DT1 file and its HD.
pub fn read(path: &Path) -> Result<GprLine, ReadError> {
    let hd_file = hd_path(path).ok_or_else(|| {
        ReadError::new(path, 0, ReadErrorKind::Io("no .HD file beside it".into()))
    })?;
    let hd_text = String::from_utf8_lossy(&read_bytes(&hd_file)?).into_owned();
    parse(&read_bytes(path)?, path, &hd_text, &hd_file)
}

/// Parses a DT1 file's bytes with its HD's text; the paths name them in errors.
pub fn parse(
    bytes: &[u8],
    path: &Path,
    hd_text: &str,
    hd_file: &Path,
) -> Result<GprLine, ReadError> {
    let hd = parse_hd(hd_file, hd_text)?;
    let trace_len = TRACE_HEADER_LEN + 2 * hd.points;
    let complete = bytes.len() / trace_len;
    if bytes.len() % trace_len != 0 {
        return Err(ReadError::new(
            path,
            (complete * trace_len) as u64,
            ReadErrorKind::Truncated {
                trace: complete,
                complete,
            },
        ));
    }
    if complete != hd.traces {
        return Err(ReadError::new(
            path,
            0,
            ReadErrorKind::Inconsistent(format!(
                "the HD says {} traces of {} points, the file holds {complete}",
                hd.traces, hd.points
            )),
        ));
    }
    let mut samples = Vec::with_capacity(complete * hd.points);
    let mut positions_m = Vec::with_capacity(complete);
    let mut raw_sum = 0i64;
    for (i, trace) in bytes.chunks_exact(trace_len).enumerate() {
        let offset = (i * trace_len) as u64;
        let points = f32_at(trace, 8);
        if points as usize != hd.points || points.fract() != 0.0 {
            return Err(ReadError::new(
                path,
                offset + 8,
                ReadErrorKind::Inconsistent(format!(
                    "trace {i} says {points} points, the HD {}",
                    hd.points
                )),
            ));
        }
        let position = f64::from(f32_at(trace, 4));
        if !position.is_finite() {
            return Err(ReadError::new(
                path,
                offset + 4,
                ReadErrorKind::BadField {
                    field: "trace position",
                    value: position.to_string(),
                    why: "not finite",
                },
            ));
        }
        positions_m.push(position * hd.to_metres);
        for pair in trace[TRACE_HEADER_LEN..].chunks_exact(2) {
            let v = i16::from_le_bytes([pair[0], pair[1]]);
            raw_sum += i64::from(v);
            samples.push(i32::from(v));
        }
    }
    // The HD's start and end, spread evenly, as GPRPy places traces; else the trace headers'.
    if let Some((start, end)) = hd.start_end {
        let n = complete.max(2) - 1;
        for (i, p) in positions_m.iter_mut().enumerate() {
            *p = (start + (end - start) * i as f64 / n as f64) * hd.to_metres;
        }
    }
    Ok(GprLine {
        format: Format::Dt1,
        samples_per_trace: hd.points,
        channels: 1,
        sample_interval_ns: hd.time_window_ns / (hd.points.max(2) - 1) as f64,
        time_window_ns: hd.time_window_ns,
        trace_spacing_m: hd.step.map(|s| s * hd.to_metres),
        frequency_mhz: hd.frequency_mhz,
        positions_m,
        samples,
        header_samples: 0,
        raw_sum,
    })
}
