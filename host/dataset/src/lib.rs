//! # groundenc-dataset: sequence folders in the CMU-GPR layout
//!
//! A sequence is a folder of four CSV files, one header row each, times in seconds:
//!
//! | file | columns |
//! |---|---|
//! | `gpr_meas.csv` | `tstamp, amp1 … ampN` (a trace per row) |
//! | `imu_meas.csv` | `tstamp, ax, ay, az, gx, gy, gz, qw, qx, qy, qz` (m/s², rad/s) |
//! | `we_odom_meas.csv` | `tstamp, distx` (wheel distance, m) |
//! | `ts_meas.csv` | `tstamp, px, py, pz` (total-station position, m) |
//!
//! The simulated world writes this layout, so a real CMU-GPR sequence drops in wherever a
//! simulated one goes. A malformed row is an error naming the file, line and column.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The GPR traces file.
pub const GPR_FILE: &str = "gpr_meas.csv";
/// The IMU file.
pub const IMU_FILE: &str = "imu_meas.csv";
/// The wheel-odometry file.
pub const ODOMETRY_FILE: &str = "we_odom_meas.csv";
/// The ground-truth file.
pub const GROUND_TRUTH_FILE: &str = "ts_meas.csv";
/// What made the sequence (the simulator writes it; a real CMU-GPR sequence has none).
pub const METADATA_FILE: &str = "metadata.json";

/// What a GPR reader needs to know of the radar, under `radar` in `metadata.json`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RadarSettings {
    /// Time between samples, ns.
    pub sample_interval_ns: f64,
    /// Antenna centre frequency, MHz.
    pub frequency_mhz: f64,
    /// Transmitter–receiver separation, m.
    pub tx_rx_offset_m: f64,
}

impl RadarSettings {
    /// The rig's Noggin 500 (201 samples of 0.2 ns, 0.18 m separation): what a CMU-GPR
    /// sequence without metadata is taken to be.
    pub const NOGGIN_500: RadarSettings = RadarSettings {
        sample_interval_ns: 0.2,
        frequency_mhz: 500.0,
        tx_rx_offset_m: 0.18,
    };

    /// The settings in `dir`'s `metadata.json`, or `None` when it has none.
    pub fn read(dir: &Path) -> Result<Option<Self>, DatasetError> {
        let path = dir.join(METADATA_FILE);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => {
                return Err(DatasetError::Io {
                    path,
                    message: e.to_string(),
                })
            }
        };
        #[derive(serde::Deserialize)]
        struct Metadata {
            radar: RadarSettings,
        }
        let m: Metadata = serde_json::from_str(&text).map_err(|e| DatasetError::Metadata {
            path: path.clone(),
            line: e.line(),
            message: e.to_string(),
        })?;
        let r = m.radar;
        if !(r.sample_interval_ns > 0.0 && r.sample_interval_ns.is_finite()) {
            return Err(DatasetError::Metadata {
                path,
                line: 0,
                message: format!(
                    "radar.sample_interval_ns is {}: it must be a positive number",
                    r.sample_interval_ns
                ),
            });
        }
        Ok(Some(r))
    }
}

/// What is wrong with a sequence.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DatasetError {
    /// A file could not be read or written.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        message: String,
    },
    /// `metadata.json` is not what the simulator writes.
    #[error("{path}:{line}: {message}")]
    Metadata {
        /// The file.
        path: PathBuf,
        /// The line (0: not known).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A row has the wrong number of columns.
    #[error("{path}:{line}: {found} columns, expected {expected}")]
    Columns {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// Columns found.
        found: usize,
        /// Columns expected.
        expected: usize,
    },
    /// A field is not a finite number.
    #[error("{path}:{line}: column {column} ({text:?}) is not a finite number")]
    NotANumber {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// The text.
        text: String,
    },
    /// Time went backwards.
    #[error("{path}:{line}: time {time_s} s comes before the previous row's {previous_s} s")]
    TimeBackwards {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// This row's time.
        time_s: f64,
        /// The previous row's.
        previous_s: f64,
    },
}

/// One GPR trace.
#[derive(Debug, Clone, PartialEq)]
pub struct GprRecord {
    /// Time, s.
    pub time_s: f64,
    /// Amplitudes (the rig: mV, 201 samples).
    pub amplitudes: Vec<f64>,
}

/// One IMU sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuRecord {
    /// Time, s.
    pub time_s: f64,
    /// Specific force, m/s².
    pub accel_mps2: [f64; 3],
    /// Angular rate, rad/s.
    pub gyro_radps: [f64; 3],
    /// Orientation quaternion (w, x, y, z).
    pub orientation_wxyz: [f64; 4],
}

/// One wheel-odometry reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryRecord {
    /// Time, s.
    pub time_s: f64,
    /// Distance travelled, m.
    pub distance_m: f64,
}

/// One total-station position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundTruthRecord {
    /// Time, s.
    pub time_s: f64,
    /// Prism position, m.
    pub position_m: [f64; 3],
}

/// A whole sequence.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Sequence {
    /// GPR traces.
    pub gpr: Vec<GprRecord>,
    /// IMU samples.
    pub imu: Vec<ImuRecord>,
    /// Wheel odometry.
    pub odometry: Vec<OdometryRecord>,
    /// Ground truth.
    pub ground_truth: Vec<GroundTruthRecord>,
}

/// Linear interpolation of `value` over records sorted by `time`, held at the ends; `None`
/// when there is no record.
fn interpolate<R>(
    records: &[R],
    time_s: f64,
    time: impl Fn(&R) -> f64,
    value: impl Fn(&R) -> f64,
) -> Option<f64> {
    let after = records.partition_point(|r| time(r) <= time_s);
    match (
        after.checked_sub(1).map(|i| &records[i]),
        records.get(after),
    ) {
        (Some(a), Some(b)) if time(b) > time(a) => {
            let w = (time_s - time(a)) / (time(b) - time(a));
            Some(value(a) + w * (value(b) - value(a)))
        }
        (Some(a), _) => Some(value(a)),
        (None, Some(b)) => Some(value(b)),
        (None, None) => None,
    }
}

impl Sequence {
    /// The wheel odometry's distance at `time_s`, interpolated.
    pub fn wheel_distance_at(&self, time_s: f64) -> Option<f64> {
        interpolate(&self.odometry, time_s, |o| o.time_s, |o| o.distance_m)
    }

    /// The ground-truth (prism) position at `time_s`, interpolated.
    pub fn ground_truth_at(&self, time_s: f64) -> Option<[f64; 3]> {
        let axis = |k: usize| {
            interpolate(
                &self.ground_truth,
                time_s,
                |g| g.time_s,
                |g| g.position_m[k],
            )
        };
        Some([axis(0)?, axis(1)?, axis(2)?])
    }

    /// The gyroscope's yaw rate (about the body z axis) at `time_s`, interpolated, rad/s.
    pub fn yaw_rate_at(&self, time_s: f64) -> Option<f64> {
        interpolate(&self.imu, time_s, |i| i.time_s, |i| i.gyro_radps[2])
    }
}

/// What a reader does with a row it cannot take.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BadRows {
    /// The file is refused at its first bad row.
    Refuse,
    /// The row is left out and reported; the rows around it are kept.
    Skip,
}

/// Rows of numbers of one CSV file (header skipped), each checked for width and time order;
/// bad rows are refused or, skipped, pushed to `skipped`.
fn rows(
    path: &Path,
    width: Option<usize>,
    bad_rows: BadRows,
    skipped: &mut Vec<DatasetError>,
) -> Result<Vec<Vec<f64>>, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|e| DatasetError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let mut out: Vec<Vec<f64>> = Vec::new();
    let mut expected = width;
    for (n, line) in text.lines().enumerate().skip(1) {
        if line.trim().is_empty() {
            continue;
        }
        let line_no = n + 1;
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let want = *expected.get_or_insert(fields.len());
        let mut bad = |e: DatasetError| match bad_rows {
            BadRows::Refuse => Err(e),
            BadRows::Skip => {
                skipped.push(e);
                Ok(())
            }
        };
        if fields.len() != want {
            bad(DatasetError::Columns {
                path: path.to_path_buf(),
                line: line_no,
                found: fields.len(),
                expected: want,
            })?;
            continue;
        }
        let parsed: Result<Vec<f64>, usize> = fields
            .iter()
            .enumerate()
            .map(|(c, f)| f.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or(c))
            .collect();
        let values = match parsed {
            Ok(values) => values,
            Err(c) => {
                bad(DatasetError::NotANumber {
                    path: path.to_path_buf(),
                    line: line_no,
                    column: c + 1,
                    text: fields[c].to_owned(),
                })?;
                continue;
            }
        };
        if let Some(previous) = out.last() {
            if values[0] < previous[0] {
                bad(DatasetError::TimeBackwards {
                    path: path.to_path_buf(),
                    line: line_no,
                    time_s: values[0],
                    previous_s: previous[0],
                })?;
                continue;
            }
        }
        out.push(values);
    }
    Ok(out)
}

fn array<const N: usize>(v: &[f64]) -> [f64; N] {
    let mut a = [0.0; N];
    a.copy_from_slice(&v[..N]);
    a
}

fn write_file(path: &Path, text: &str) -> Result<(), DatasetError> {
    std::fs::write(path, text).map_err(|e| DatasetError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

impl Sequence {
    /// Reads a sequence folder; a bad row is an error naming its file and line.
    pub fn read(dir: &Path) -> Result<Self, DatasetError> {
        Ok(Self::read_with(dir, BadRows::Refuse)?.0)
    }

    /// Reads a sequence folder, doing `bad_rows` with rows it cannot take; returns the rows
    /// it skipped. A file that cannot be read at all is still an error.
    pub fn read_with(
        dir: &Path,
        bad_rows: BadRows,
    ) -> Result<(Self, Vec<DatasetError>), DatasetError> {
        let mut skipped = Vec::new();
        let mut rows = |file: &str, width| rows(&dir.join(file), width, bad_rows, &mut skipped);
        let gpr = rows(GPR_FILE, None)?
            .into_iter()
            .map(|r| GprRecord {
                time_s: r[0],
                amplitudes: r[1..].to_vec(),
            })
            .collect();
        let imu = rows(IMU_FILE, Some(11))?
            .into_iter()
            .map(|r| ImuRecord {
                time_s: r[0],
                accel_mps2: array(&r[1..4]),
                gyro_radps: array(&r[4..7]),
                orientation_wxyz: array(&r[7..11]),
            })
            .collect();
        let odometry = rows(ODOMETRY_FILE, Some(2))?
            .into_iter()
            .map(|r| OdometryRecord {
                time_s: r[0],
                distance_m: r[1],
            })
            .collect();
        let ground_truth = rows(GROUND_TRUTH_FILE, Some(4))?
            .into_iter()
            .map(|r| GroundTruthRecord {
                time_s: r[0],
                position_m: array(&r[1..4]),
            })
            .collect();
        let sequence = Self {
            gpr,
            imu,
            odometry,
            ground_truth,
        };
        Ok((sequence, skipped))
    }

    /// Writes the sequence into `dir` (created if missing), full precision.
    pub fn write(&self, dir: &Path) -> Result<(), DatasetError> {
        std::fs::create_dir_all(dir).map_err(|e| DatasetError::Io {
            path: dir.to_path_buf(),
            message: e.to_string(),
        })?;
        let samples = self.gpr.first().map_or(0, |g| g.amplitudes.len());
        let mut gpr = String::from("tstamp");
        for i in 1..=samples {
            let _ = write!(gpr, ",amp{i}");
        }
        gpr.push('\n');
        for g in &self.gpr {
            let _ = write!(gpr, "{}", g.time_s);
            for a in &g.amplitudes {
                let _ = write!(gpr, ",{a}");
            }
            gpr.push('\n');
        }
        write_file(&dir.join(GPR_FILE), &gpr)?;
        let mut imu = String::from("tstamp,ax,ay,az,gx,gy,gz,qw,qx,qy,qz\n");
        for r in &self.imu {
            let values = [r.time_s]
                .into_iter()
                .chain(r.accel_mps2)
                .chain(r.gyro_radps)
                .chain(r.orientation_wxyz);
            let row: Vec<String> = values.map(|v| v.to_string()).collect();
            let _ = writeln!(imu, "{}", row.join(","));
        }
        write_file(&dir.join(IMU_FILE), &imu)?;
        let mut odometry = String::from("tstamp,distx\n");
        for r in &self.odometry {
            let _ = writeln!(odometry, "{},{}", r.time_s, r.distance_m);
        }
        write_file(&dir.join(ODOMETRY_FILE), &odometry)?;
        let mut truth = String::from("tstamp,px,py,pz\n");
        for r in &self.ground_truth {
            let [x, y, z] = r.position_m;
            let _ = writeln!(truth, "{},{x},{y},{z}", r.time_s);
        }
        write_file(&dir.join(GROUND_TRUTH_FILE), &truth)
    }
}
