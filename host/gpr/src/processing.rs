//! The trace processing chain: composable stages, configured per site in TOML, run trace by
//! trace with bounded memory so that it serves live streams and files alike.
//!
//! Order: time-zero alignment → dewow → band-pass → SEC gain → background removal →
//! normalisation → threshold. Every stage is optional. Before them, [`LocalAverager`]
//! merges traces recorded closer together than a given distance.
//!
//! ```toml
//! normalize = true         # peak |amplitude| of every trace scaled to 1
//! threshold = 0.05         # |x| below this (after normalisation) becomes 0
//! [time_zero]
//! threshold = 0.3          # of the trace's peak |amplitude|
//! [dewow]
//! window_ns = 4.0          # running-mean window removed from every sample
//! [bandpass]
//! centre_mhz = 500.0
//! bandwidth_mhz = 400.0
//! [sec_gain]
//! a_per_ns = 0.02          # G(t) = exp(a·t) · t^b, held at its value at flatten_ns
//! b = 1.0
//! flatten_ns = 30.0
//! [background]             # the mean trace of all prior submaps is removed (in the
//!                            # first submap, its own running mean)
//! ```

use serde::Deserialize;
use std::path::Path;

/// Why a configuration cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: cannot read: {message}")]
    Io {
        /// The file.
        path: String,
        /// What the OS said.
        message: String,
    },
    /// The TOML does not parse or has an unknown or ill-typed key.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// What and where, from the TOML parser.
        message: String,
    },
    /// A value is out of range.
    #[error("{field} = {value}: {why}")]
    OutOfRange {
        /// The key, e.g. `bandpass.centre_mhz`.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        why: &'static str,
    },
}

/// Time-zero alignment: the first sample whose |amplitude| reaches `threshold` of the
/// trace's peak becomes sample 0 (the direct wave's onset), later samples move up.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeZero {
    /// Fraction of the peak, (0, 1].
    pub threshold: f64,
}

/// Dewow: subtracts the centred running mean over `window_ns`, the low-frequency "wow".
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dewow {
    /// Window length, ns.
    pub window_ns: f64,
}

/// Zero-phase band-pass: a symmetric windowed-sinc FIR (Hamming), centred so it delays nothing.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bandpass {
    /// Centre frequency, MHz.
    pub centre_mhz: f64,
    /// Width of the pass band, MHz.
    pub bandwidth_mhz: f64,
    /// Filter length in samples (odd); by default four periods of the lower edge.
    pub taps: Option<usize>,
}

/// Spreading and exponential compensation gain: `G(t) = exp(a·t) · t^b`, constant after
/// `flatten_ns` so that late noise is not blown up.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SecGain {
    /// Exponential rate, 1/ns.
    pub a_per_ns: f64,
    /// Power of time.
    pub b: f64,
    /// Time after which the gain is held, ns.
    pub flatten_ns: f64,
}

/// Background removal: the mean trace of every prior submap is subtracted (in the first
/// submap, which has none, its own running mean), which removes
/// horizontal banding (antenna ringing, direct waves) while keeping what changes along track.
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Background {}

/// The whole chain's settings.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessingConfig {
    /// Time-zero alignment.
    pub time_zero: Option<TimeZero>,
    /// Dewow.
    pub dewow: Option<Dewow>,
    /// Band-pass.
    pub bandpass: Option<Bandpass>,
    /// SEC gain.
    pub sec_gain: Option<SecGain>,
    /// Background removal.
    pub background: Option<Background>,
    /// Scale every trace to a peak |amplitude| of 1.
    #[serde(default)]
    pub normalize: bool,
    /// Zero samples whose |amplitude| is below this (after normalisation).
    pub threshold: Option<f64>,
}

fn check(field: &'static str, value: f64, ok: bool, why: &'static str) -> Result<(), ConfigError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange { field, value, why })
    }
}

impl ProcessingConfig {
    /// The default chain for traces spanning `time_window_ns`: dewow over a tenth of the
    /// window, SEC gain rising by e² over it (flat over its last fifth), background removal.
    pub fn default_chain(time_window_ns: f64) -> Self {
        Self {
            dewow: Some(Dewow {
                window_ns: time_window_ns / 10.0,
            }),
            sec_gain: Some(SecGain {
                a_per_ns: 2.0 / time_window_ns,
                b: 1.0,
                flatten_ns: 0.8 * time_window_ns,
            }),
            background: Some(Background {}),
            ..Self::default()
        }
    }

    /// Parses TOML; `source` names it in errors.
    pub fn from_toml(text: &str, source: &str) -> Result<Self, ConfigError> {
        let config: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: source.to_owned(),
            message: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Reads a TOML file.
    pub fn read(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if let Some(t) = self.time_zero {
            check(
                "time_zero.threshold",
                t.threshold,
                t.threshold > 0.0 && t.threshold <= 1.0,
                "must be in (0, 1]",
            )?;
        }
        if let Some(d) = self.dewow {
            check(
                "dewow.window_ns",
                d.window_ns,
                d.window_ns > 0.0,
                "must be positive",
            )?;
        }
        if let Some(b) = self.bandpass {
            check(
                "bandpass.bandwidth_mhz",
                b.bandwidth_mhz,
                b.bandwidth_mhz > 0.0,
                "must be positive",
            )?;
            let low = b.centre_mhz - b.bandwidth_mhz / 2.0;
            check(
                "bandpass.centre_mhz",
                b.centre_mhz,
                low > 0.0,
                "must exceed half the bandwidth",
            )?;
            if let Some(taps) = b.taps {
                check(
                    "bandpass.taps",
                    taps as f64,
                    taps % 2 == 1 && taps >= 3,
                    "must be odd and at least 3",
                )?;
            }
        }
        if let Some(g) = self.sec_gain {
            check(
                "sec_gain.a_per_ns",
                g.a_per_ns,
                g.a_per_ns >= 0.0,
                "must be non-negative",
            )?;
            check("sec_gain.b", g.b, g.b >= 0.0, "must be non-negative")?;
            check(
                "sec_gain.flatten_ns",
                g.flatten_ns,
                g.flatten_ns > 0.0,
                "must be positive",
            )?;
        }
        if let Some(t) = self.threshold {
            check("threshold", t, t >= 0.0, "must be non-negative")?;
        }
        Ok(())
    }
}

/// The chain, ready for traces of one length and sample interval.
pub struct Processor {
    config: ProcessingConfig,
    samples: usize,
    dt_ns: f64,
    dewow_half: usize,
    bandpass: Vec<f64>,
    gain: Vec<f64>,
    // Mean of every trace of the submaps ended so far, and of the current one.
    background_sum: Vec<f64>,
    background_count: u64,
    submap_sum: Vec<f64>,
    submap_count: u64,
}

/// Windowed-sinc band-pass taps (Hamming), normalised to unit gain at the centre frequency.
fn bandpass_taps(b: &Bandpass, dt_ns: f64) -> Vec<f64> {
    let fs_mhz = 1e3 / dt_ns;
    let (low, high) = (
        b.centre_mhz - b.bandwidth_mhz / 2.0,
        b.centre_mhz + b.bandwidth_mhz / 2.0,
    );
    let default_taps = ((4.0 * fs_mhz / low).ceil() as usize) | 1;
    let n = b.taps.unwrap_or(default_taps).max(3);
    let m = (n / 2) as f64;
    let sinc = |f: f64, k: f64| {
        if k == 0.0 {
            2.0 * f
        } else {
            (2.0 * std::f64::consts::PI * f * k).sin() / (std::f64::consts::PI * k)
        }
    };
    let (fl, fh) = (low / fs_mhz, (high / fs_mhz).min(0.5));
    let mut taps: Vec<f64> = (0..n)
        .map(|i| {
            let k = i as f64 - m;
            let window =
                0.54 - 0.46 * (2.0 * std::f64::consts::PI * i as f64 / (n - 1) as f64).cos();
            (sinc(fh, k) - sinc(fl, k)) * window
        })
        .collect();
    // Unit gain at the centre: divide by the response there.
    let fc = b.centre_mhz / fs_mhz;
    let (re, im) = taps
        .iter()
        .enumerate()
        .fold((0.0, 0.0), |(re, im), (i, &h)| {
            let phase = 2.0 * std::f64::consts::PI * fc * (i as f64 - m);
            (re + h * phase.cos(), im - h * phase.sin())
        });
    let gain = (re * re + im * im).sqrt();
    if gain > 0.0 {
        taps.iter_mut().for_each(|h| *h /= gain);
    }
    taps
}

impl Processor {
    /// A chain for traces of `samples` samples `dt_ns` apart.
    pub fn new(config: ProcessingConfig, samples: usize, dt_ns: f64) -> Result<Self, ConfigError> {
        config.validate()?;
        check(
            "sample interval (ns)",
            dt_ns,
            dt_ns > 0.0,
            "must be positive",
        )?;
        let dewow_half = config
            .dewow
            .map_or(0, |d| ((d.window_ns / dt_ns / 2.0).round() as usize).max(1));
        let bandpass = config
            .bandpass
            .map(|b| bandpass_taps(&b, dt_ns))
            .unwrap_or_default();
        let gain = config.sec_gain.map_or_else(Vec::new, |g| {
            (0..samples)
                .map(|i| {
                    let t = (i as f64 * dt_ns).min(g.flatten_ns);
                    (g.a_per_ns * t).exp() * t.powf(g.b)
                })
                .collect()
        });
        Ok(Self {
            config,
            samples,
            dt_ns,
            dewow_half,
            bandpass,
            gain,
            background_sum: vec![0.0; samples],
            background_count: 0,
            submap_sum: vec![0.0; samples],
            submap_count: 0,
        })
    }

    /// The sample interval this chain was made for, ns.
    pub fn dt_ns(&self) -> f64 {
        self.dt_ns
    }

    /// Processes one trace (of the length given at `new`; others are cut or zero-padded).
    pub fn process(&mut self, raw: &[f64]) -> Vec<f64> {
        let mut x: Vec<f64> = (0..self.samples)
            .map(|i| raw.get(i).copied().unwrap_or(0.0))
            .collect();
        if let Some(tz) = self.config.time_zero {
            let peak = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if let Some(onset) = x
                .iter()
                .position(|v| v.abs() >= tz.threshold * peak)
                .filter(|_| peak > 0.0)
            {
                x.rotate_left(onset);
                let n = x.len();
                x[n - onset..].iter_mut().for_each(|v| *v = 0.0);
            }
        }
        if self.config.dewow.is_some() {
            x = running_mean_removed(&x, self.dewow_half);
        }
        if !self.bandpass.is_empty() {
            x = centred_convolution(&x, &self.bandpass);
        }
        if !self.gain.is_empty() {
            x.iter_mut().zip(&self.gain).for_each(|(v, g)| *v *= g);
        }
        if self.config.background.is_some() {
            for (v, s) in x.iter_mut().zip(self.submap_sum.iter_mut()) {
                *s += *v;
            }
            self.submap_count += 1;
            // Before any submap has ended, the first one's own running mean stands in.
            let (sum, n) = if self.background_count > 0 {
                (&self.background_sum, self.background_count)
            } else {
                (&self.submap_sum, self.submap_count)
            };
            let n = n as f64;
            x.iter_mut().zip(sum).for_each(|(v, s)| *v -= s / n);
        }
        if self.config.normalize {
            let peak = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if peak > 0.0 {
                x.iter_mut().for_each(|v| *v /= peak);
            }
        }
        if let Some(t) = self.config.threshold {
            x.iter_mut().filter(|v| v.abs() < t).for_each(|v| *v = 0.0);
        }
        x
    }

    /// Ends a submap: its traces join the background that later traces have removed.
    pub fn end_submap(&mut self) {
        for (b, s) in self
            .background_sum
            .iter_mut()
            .zip(self.submap_sum.iter_mut())
        {
            *b += *s;
            *s = 0.0;
        }
        self.background_count += self.submap_count;
        self.submap_count = 0;
    }
}

/// Local averaging: traces recorded closer together than `min_spacing_m` (a cart standing
/// still, or slower than the trigger spacing) are averaged into one, placed at their mean
/// distance. Runs before the chain, on raw traces with their wheel distance.
pub struct LocalAverager {
    min_spacing_m: f64,
    sum: Vec<f64>,
    distance_sum: f64,
    time_s: f64,
    count: usize,
    anchor_m: Option<f64>,
}

/// A trace (or the average of several) with where and when it begins.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacedTrace {
    /// Time of the first trace averaged, s.
    pub time_s: f64,
    /// Mean wheel distance of the traces averaged, m.
    pub distance_m: f64,
    /// The (averaged) samples.
    pub samples: Vec<f64>,
    /// How many traces were averaged.
    pub count: usize,
}

impl LocalAverager {
    /// Averages traces within `min_spacing_m` of the first of their group.
    pub fn new(min_spacing_m: f64) -> Result<Self, ConfigError> {
        check(
            "min_spacing_m",
            min_spacing_m,
            min_spacing_m >= 0.0,
            "must be non-negative",
        )?;
        Ok(Self {
            min_spacing_m,
            sum: Vec::new(),
            distance_sum: 0.0,
            time_s: 0.0,
            count: 0,
            anchor_m: None,
        })
    }

    /// Takes a trace; returns the previous group's average once this trace is far enough away.
    pub fn push(&mut self, time_s: f64, distance_m: f64, trace: &[f64]) -> Option<PlacedTrace> {
        let out = match self.anchor_m {
            Some(anchor) if (distance_m - anchor).abs() < self.min_spacing_m => None,
            Some(_) => self.take(),
            None => None,
        };
        if self.count == 0 {
            self.anchor_m = Some(distance_m);
            self.time_s = time_s;
            self.sum = vec![0.0; trace.len()];
        }
        for (s, v) in self.sum.iter_mut().zip(trace) {
            *s += v;
        }
        self.distance_sum += distance_m;
        self.count += 1;
        out
    }

    /// The group in progress, at the end of a stream.
    pub fn flush(&mut self) -> Option<PlacedTrace> {
        self.take()
    }

    fn take(&mut self) -> Option<PlacedTrace> {
        if self.count == 0 {
            return None;
        }
        let n = self.count as f64;
        let out = PlacedTrace {
            time_s: self.time_s,
            distance_m: self.distance_sum / n,
            samples: self.sum.iter().map(|s| s / n).collect(),
            count: self.count,
        };
        self.count = 0;
        self.distance_sum = 0.0;
        self.anchor_m = None;
        Some(out)
    }
}

/// `x` less its centred running mean over `2·half + 1` samples (shorter at the ends).
fn running_mean_removed(x: &[f64], half: usize) -> Vec<f64> {
    let mut prefix = Vec::with_capacity(x.len() + 1);
    prefix.push(0.0);
    for v in x {
        prefix.push(prefix.last().copied().unwrap_or(0.0) + v);
    }
    (0..x.len())
        .map(|i| {
            let (lo, hi) = (i.saturating_sub(half), (i + half + 1).min(x.len()));
            x[i] - (prefix[hi] - prefix[lo]) / (hi - lo) as f64
        })
        .collect()
}

/// Convolution with a symmetric kernel centred on each sample (zero phase), zeros outside.
fn centred_convolution(x: &[f64], taps: &[f64]) -> Vec<f64> {
    let m = taps.len() / 2;
    (0..x.len())
        .map(|i| {
            taps.iter()
                .enumerate()
                .filter_map(|(k, h)| (i + k).checked_sub(m).and_then(|j| x.get(j)).map(|v| v * h))
                .sum()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine(n: usize, dt_ns: f64, f_mhz: f64) -> Vec<f64> {
        (0..n)
            .map(|i| (2.0 * std::f64::consts::PI * f_mhz * 1e-3 * i as f64 * dt_ns).sin())
            .collect()
    }

    fn rms(x: &[f64]) -> f64 {
        (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt()
    }

    fn only(config: ProcessingConfig, n: usize, dt: f64) -> Processor {
        Processor::new(config, n, dt).unwrap()
    }

    #[test]
    fn dewow_removes_an_offset_and_a_slow_trend_but_keeps_the_signal() {
        let (n, dt) = (512, 0.1);
        let signal = sine(n, dt, 500.0);
        let wowed: Vec<f64> = signal
            .iter()
            .enumerate()
            .map(|(i, s)| s + 3.0 + 0.01 * i as f64)
            .collect();
        let mut p = only(
            ProcessingConfig {
                dewow: Some(Dewow { window_ns: 4.0 }),
                ..Default::default()
            },
            n,
            dt,
        );
        let out = p.process(&wowed);
        let middle = 40..n - 40;
        let residual: Vec<f64> = middle.clone().map(|i| out[i] - signal[i]).collect();
        assert!(rms(&residual) < 0.02, "{}", rms(&residual));
    }

    #[test]
    fn the_bandpass_passes_its_band_without_delay_and_stops_the_rest() {
        let (n, dt) = (2048, 0.1); // 10 GHz sampling
        let band = Bandpass {
            centre_mhz: 500.0,
            bandwidth_mhz: 400.0,
            taps: None,
        };
        let mut p = only(
            ProcessingConfig {
                bandpass: Some(band),
                ..Default::default()
            },
            n,
            dt,
        );
        let inside = sine(n, dt, 500.0);
        let out = p.process(&inside);
        let mid = 300..n - 300;
        let err: Vec<f64> = mid.clone().map(|i| out[i] - inside[i]).collect();
        assert!(rms(&err) < 0.05, "in band, no delay: {}", rms(&err));
        for f in [50.0, 2000.0] {
            let out = p.process(&sine(n, dt, f));
            let r = rms(&out[300..n - 300]);
            assert!(r < 0.05, "{f} MHz passes {r}");
        }
    }

    #[test]
    fn sec_gain_is_exp_at_times_t_to_the_b_and_flattens() {
        let g = SecGain {
            a_per_ns: 0.05,
            b: 1.0,
            flatten_ns: 10.0,
        };
        let mut p = only(
            ProcessingConfig {
                sec_gain: Some(g),
                ..Default::default()
            },
            300,
            0.1,
        );
        let out = p.process(&[1.0; 300]);
        assert!((out[50] - (0.05f64 * 5.0).exp() * 5.0).abs() < 1e-12);
        assert_eq!(out[200], out[299]);
        assert!((out[200] - (0.5f64).exp() * 10.0).abs() < 1e-12);
    }

    #[test]
    fn time_zero_moves_the_onset_to_sample_zero() {
        let mut trace = vec![0.0; 100];
        trace[10] = 0.1;
        trace[17] = 1.0;
        trace[18] = -0.8;
        let mut p = only(
            ProcessingConfig {
                time_zero: Some(TimeZero { threshold: 0.5 }),
                ..Default::default()
            },
            100,
            0.1,
        );
        let out = p.process(&trace);
        assert_eq!((out[0], out[1]), (1.0, -0.8));
        assert!(out[83..].iter().all(|v| *v == 0.0));
    }

    #[test]
    fn background_removal_uses_prior_submaps_and_removes_banding() {
        let banding: Vec<f64> = (0..64).map(|i| (i as f64 * 0.3).sin()).collect();
        let mut p = only(
            ProcessingConfig {
                background: Some(Background {}),
                ..Default::default()
            },
            64,
            0.1,
        );
        // The first submap has no prior background: its own running mean stands in, so a
        // trace that repeats the first is banding only.
        let mut twice = banding.clone();
        twice[10] += 1.0;
        assert!(p.process(&banding).iter().all(|v| v.abs() < 1e-12));
        let second = p.process(&twice);
        assert!((second[10] - 0.5).abs() < 1e-12 && second[20].abs() < 1e-12);
        p.end_submap();
        // Then the banding is gone and a new reflection stays (the first submap's mean
        // holds half of the bump at sample 10).
        let mut with_target = banding.clone();
        with_target[30] += 2.0;
        let out = p.process(&with_target);
        assert!(out.iter().enumerate().all(|(i, v)| match i {
            30 => (v - 2.0).abs() < 1e-12,
            10 => (v + 0.5).abs() < 1e-12,
            _ => v.abs() < 1e-12,
        }));
    }

    #[test]
    fn traces_closer_than_the_spacing_are_averaged_at_their_mean_distance() {
        let mut a = LocalAverager::new(0.01).unwrap();
        assert_eq!(a.push(0.0, 0.000, &[1.0, 2.0]), None);
        assert_eq!(a.push(0.1, 0.004, &[3.0, 4.0]), None);
        assert_eq!(a.push(0.2, 0.008, &[5.0, 6.0]), None);
        let first = a.push(0.3, 0.020, &[7.0, 8.0]).unwrap();
        assert_eq!((first.count, first.samples.clone()), (3, vec![3.0, 4.0]));
        assert!((first.distance_m - 0.004).abs() < 1e-12 && first.time_s == 0.0);
        let last = a.flush().unwrap();
        assert_eq!((last.count, last.distance_m), (1, 0.020));
        assert!(a.flush().is_none());
        assert!(LocalAverager::new(-1.0).is_err());
    }

    #[test]
    fn normalisation_and_threshold() {
        let mut p = only(
            ProcessingConfig {
                normalize: true,
                threshold: Some(0.1),
                ..Default::default()
            },
            4,
            0.1,
        );
        assert_eq!(p.process(&[4.0, -2.0, 0.2, 0.5]), [1.0, -0.5, 0.0, 0.125]);
    }

    #[test]
    fn the_toml_names_what_is_wrong() {
        let ok = ProcessingConfig::from_toml(
            "normalize = true\n[dewow]\nwindow_ns = 4.0\n[background]\n",
            "site.toml",
        )
        .unwrap();
        assert!(ok.dewow.is_some() && ok.background.is_some() && ok.normalize);
        let e = ProcessingConfig::from_toml(
            "[bandpass]\ncentre_mhz = 100.0\nbandwidth_mhz = 400.0\n",
            "site.toml",
        )
        .unwrap_err();
        assert!(
            matches!(
                e,
                ConfigError::OutOfRange {
                    field: "bandpass.centre_mhz",
                    ..
                }
            ),
            "{e}"
        );
        let e = ProcessingConfig::from_toml("[dewow]\nwindow = 4.0\n", "site.toml").unwrap_err();
        assert!(
            e.to_string().contains("site.toml") && e.to_string().contains("window"),
            "{e}"
        );
        let e = ProcessingConfig::from_toml("threshold = -1.0\n", "site.toml").unwrap_err();
        assert_eq!(e.to_string(), "threshold = -1: must be non-negative");
    }
}
