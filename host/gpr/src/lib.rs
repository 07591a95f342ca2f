//! # groundenc-gpr: ground-penetrating radar lines
//!
//! [`GprLine`] is one radar line as a file holds it: traces of samples with their timing and
//! positions. [`formats`] reads Sensors & Software DT1/HD (the Noggin's and pulseEKKO's),
//! GSSI DZT files and CMU-GPR sequence folders into it; a bad file is an error naming the file and the byte offset.
//! [`processing`] is the trace-by-trace chain (time zero, dewow, band-pass, SEC gain,
//! background removal, normalisation) configured in TOML; [`submap`] cuts processed traces
//! into submaps on a uniform along-track grid, with validity rules and saliency; [`cutter`]
//! runs both on a stream of raw traces, as the rig drives.

pub mod cutter;
pub mod formats;
pub mod processing;
pub mod submap;

pub use formats::{read, Format, ReadError, ReadErrorKind};

/// One radar line.
#[derive(Debug, Clone, PartialEq)]
pub struct GprLine {
    /// The file format it came from.
    pub format: Format,
    /// Samples per trace as stored (DZT: header samples included).
    pub samples_per_trace: usize,
    /// Channels (antenna pairs) recorded together.
    pub channels: usize,
    /// Time between samples, ns.
    pub sample_interval_ns: f64,
    /// Time window of a trace, ns.
    pub time_window_ns: f64,
    /// Along-track spacing of traces, m, when the file says.
    pub trace_spacing_m: Option<f64>,
    /// Antenna centre frequency, MHz, when the file says.
    pub frequency_mhz: Option<f64>,
    /// Position of every trace along the line, m (from the spacing when the file has no
    /// positions; empty when it has neither).
    pub positions_m: Vec<f64>,
    /// Samples, trace after trace, channel after channel, as signed values (DZT's unsigned
    /// samples are centred on zero); header samples are zero here.
    pub samples: Vec<i32>,
    /// How many leading samples of every trace are not radar data (the SIR-3000's trace
    /// counter and mark flag: 2; otherwise 0).
    pub header_samples: usize,
    /// The sum of every sample value exactly as stored in the file (DZT unsigned, header
    /// samples included; DT1 signed).
    pub raw_sum: i64,
}

impl GprLine {
    /// Number of traces (per channel).
    pub fn traces(&self) -> usize {
        if self.samples_per_trace == 0 || self.channels == 0 {
            0
        } else {
            self.samples.len() / (self.samples_per_trace * self.channels)
        }
    }

    /// The samples of trace `index` of channel `channel`.
    pub fn trace(&self, channel: usize, index: usize) -> Option<&[i32]> {
        let n = self.samples_per_trace;
        let start = (index * self.channels + channel) * n;
        (channel < self.channels)
            .then(|| self.samples.get(start..start + n))
            .flatten()
    }
}
