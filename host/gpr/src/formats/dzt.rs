//! GSSI DZT (SIR-3000 and others): a 1024-byte header per channel, then scans of
//! `channels × samples` unsigned 8/16/32-bit little-endian words.
//!
//! The data begin at `1024 · rh_data` when `rh_data < 1024`, else at `1024 · rh_nchan`. On
//! a SIR-3000 (system code 3) the first two samples of every scan are a trace counter and a
//! user-mark flag, not radar data: they are counted in `raw_sum` and zeroed in `samples`.

use std::path::Path;

use super::{read_bytes, Format, ReadError, ReadErrorKind};

use crate::GprLine;

const HEADER_LEN: usize = 1024;
const SIR_3000: u8 = 3;

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn f32_at(b: &[u8], at: usize) -> f32 {
    f32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// The centre frequency in an antenna name like `400MHz` or `D50800`; `None` when unknown.
fn antenna_frequency_mhz(name: &str) -> Option<f64> {
    let digits: String = name
        .chars()
        .skip_while(|c| !c.is_ascii_digit())
        .take_while(|c| c.is_ascii_digit())
        .collect();
    let mhz: f64 = digits.parse().ok()?;
    (name.to_ascii_lowercase().contains("mhz") && mhz > 0.0).then_some(mhz)
}

/// Reads a DZT file.
pub fn read(path: &Path) -> Result<GprLine, ReadError> {
    parse(&read_bytes(path)?, path)
}

/// Parses the bytes of a DZT file; `path` names it in errors.
pub fn parse(bytes: &[u8], path: &Path) -> Result<GprLine, ReadError> {
    let err = |offset: usize, kind| ReadError::new(path, offset as u64, kind);
    if bytes.len() < HEADER_LEN {
        return Err(err(
            bytes.len(),
            ReadErrorKind::Truncated {
                trace: 0,
                complete: 0,
            },
        ));
    }
    let bad = |offset: usize, field: &'static str, value: String, why: &'static str| {
        err(offset, ReadErrorKind::BadField { field, value, why })
    };
    let rh_data = usize::from(u16_at(bytes, 2));
    let samples = usize::from(u16_at(bytes, 4));
    let bits = u16_at(bytes, 6);
    let range_ns = f64::from(f32_at(bytes, 26));
    let scans_per_m = f64::from(f32_at(bytes, 14));
    let channels = usize::from(u16_at(bytes, 52));
    if samples == 0 {
        return Err(bad(4, "rh_nsamp", samples.to_string(), "must be positive"));
    }
    let word = match bits {
        8 => 1,
        16 => 2,
        32 => 4,
        _ => return Err(bad(6, "rh_bits", bits.to_string(), "must be 8, 16 or 32")),
    };
    if channels == 0 || channels > 16 {
        return Err(bad(52, "rh_nchan", channels.to_string(), "must be 1 to 16"));
    }
    if !(range_ns.is_finite() && range_ns > 0.0) {
        return Err(bad(
            26,
            "rhf_range",
            range_ns.to_string(),
            "must be finite and positive",
        ));
    }
    let data_offset = HEADER_LEN
        * if rh_data < HEADER_LEN {
            rh_data
        } else {
            channels
        };
    if data_offset > bytes.len() {
        return Err(err(
            2,
            ReadErrorKind::Inconsistent(format!(
                "data begin at byte {data_offset}, past the end of the file"
            )),
        ));
    }
    let system = bytes[113] >> 3;
    let header_samples = if system == SIR_3000 {
        2.min(samples)
    } else {
        0
    };
    let antenna = String::from_utf8_lossy(&bytes[98..112])
        .trim_end_matches('\0')
        .to_owned();
    let scan_len = channels * samples * word;
    let data = &bytes[data_offset..];
    let complete = data.len() / scan_len;
    if data.len() % scan_len != 0 {
        return Err(err(
            data_offset + complete * scan_len,
            ReadErrorKind::Truncated {
                trace: complete,
                complete,
            },
        ));
    }
    let centre = 1i64 << (bits - 1);
    let mut values = Vec::with_capacity(complete * channels * samples);
    let mut raw_sum = 0i64;
    for (i, w) in data.chunks_exact(word).enumerate() {
        let v = match word {
            1 => i64::from(w[0]),
            2 => i64::from(u16::from_le_bytes([w[0], w[1]])),
            _ => i64::from(u32::from_le_bytes([w[0], w[1], w[2], w[3]])),
        };
        raw_sum += v;
        let radar = i % samples >= header_samples;
        // 32-bit words beyond i32 after centring are clamped (they do not occur in practice).
        values.push(if radar {
            (v - centre).clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
        } else {
            0
        });
    }
    let spacing = (scans_per_m.is_finite() && scans_per_m > 0.0).then(|| 1.0 / scans_per_m);
    Ok(GprLine {
        format: Format::Dzt,
        samples_per_trace: samples,
        channels,
        sample_interval_ns: range_ns / samples as f64,
        time_window_ns: range_ns,
        trace_spacing_m: spacing,
        frequency_mhz: antenna_frequency_mhz(&antenna),
        positions_m: spacing
            .map_or_else(Vec::new, |d| (0..complete).map(|i| i as f64 * d).collect()),
        samples: values,
        header_samples,
        raw_sum,
    })
}
