//! The gprMax run in `shared/data/gprmax/slab-80` (an FDTD solution of a known scene),
//! modelled with this crate's forward model so the two can be compared.
//!
//! The scene (`scene.in`): a 20 cm concrete slab (ε 5.5–7.5, here its mean 6.5) on a
//! granular base (ε 8) over subgrade (ε 12) whose interface dips from 0.36 m to 0.30 m deep,
//! four 16 mm rebars at 6 cm cover and 0.20 m spacing, an air void at the slab's base, an
//! air-filled PVC conduit in the base and a steel pipe in the subgrade. gprMax's y is up and
//! its ground surface at y = 0.60 m; here depth = 0.60 − y, and the 2-D scene's invariant
//! axis is the lateral axis.

use std::path::Path;

use crate::gpr::{Antenna, AntennaPose, Wavelet};
use crate::scene::{Cylinder, Interface, Medium, Plate, Scene, Target};

/// Traces in the run.
pub const TRACES: usize = 80;
/// Midpoint of the first trace, m.
pub const FIRST_MIDPOINT_M: f64 = 0.10;
/// Trace spacing, m.
pub const TRACE_SPACING_M: f64 = 0.01;

/// The recorder as gprMax ran it: 141 samples of 0.1 ns from the source's start; its
/// Ricker peaks √2/f = 2.83 ns later; a 2-D run radiates from a line.
pub const ANTENNA: Antenna = Antenna {
    centre_mhz: 500.0,
    offset_m: 0.10,
    samples: 141,
    dt_ns: 0.1,
    time_zero_ns: std::f64::consts::SQRT_2 / 0.5,
    wavelet: Wavelet::LineSource,
};

/// A target of the scene that draws a hyperbola, for checks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Apex {
    /// What it is.
    pub name: &'static str,
    /// Along-track position of the apex, m.
    pub x_m: f64,
    /// Sign of its reflection (−1: a metal target inverts the wavelet).
    pub polarity: f64,
}

/// The targets with a hyperbola: the four rebars, the conduit and the pipe.
pub const APEXES: [Apex; 6] = [
    Apex {
        name: "rebar 1",
        x_m: 0.15,
        polarity: -1.0,
    },
    Apex {
        name: "rebar 2",
        x_m: 0.35,
        polarity: -1.0,
    },
    Apex {
        name: "rebar 3",
        x_m: 0.55,
        polarity: -1.0,
    },
    Apex {
        name: "rebar 4",
        x_m: 0.75,
        polarity: -1.0,
    },
    Apex {
        name: "conduit",
        x_m: 0.28,
        polarity: 1.0,
    },
    Apex {
        name: "pipe",
        x_m: 0.85,
        polarity: -1.0,
    },
];

/// The scene of `scene.in`.
pub fn scene() -> Scene {
    let medium = |eps_r, conductivity_s_per_m| Medium {
        eps_r,
        conductivity_s_per_m,
    };
    // Along the invariant axis the targets run "for ever".
    let across = |x: f64, depth: f64, radius_m: f64, reflection: f64| {
        Target::Cylinder(Cylinder {
            from_m: [x, -10.0, depth],
            to_m: [x, 10.0, depth],
            radius_m,
            reflection,
        })
    };
    let mut targets: Vec<Target> = [0.15, 0.35, 0.55, 0.75]
        .iter()
        .map(|&x| across(x, 0.06, 0.008, -1.0))
        .collect();
    // Concrete (√6.5) over air: the void's top face.
    let air = medium(1.0, 0.0);
    let concrete = medium(6.5, 0.01);
    targets.push(Target::Plate(Plate {
        extent_m: [0.60, 0.72, -10.0, 10.0],
        depth_m: 0.185,
        reflection: crate::gpr::reflection(&concrete, &air),
    }));
    // The conduit's PVC wall (ε 3) in the base (ε 8), air inside: a positive reflection.
    targets.push(across(
        0.28,
        0.28,
        0.04,
        crate::gpr::reflection(&medium(8.0, 0.0), &medium(3.0, 0.0)),
    ));
    targets.push(across(0.85, 0.40, 0.03, -1.0));
    Scene {
        media: vec![concrete, medium(8.0, 0.005), medium(12.0, 0.02)],
        interfaces: vec![
            Interface::flat(0.20),
            Interface {
                depth_m: 0.36,
                dip: (-0.06, 0.0),
                undulations: Vec::new(),
            },
        ],
        targets,
        above_ground: Vec::new(),
        bounds_m: [0.0, 1.0, -0.5, 0.5],
    }
}

/// The modelled B-scan, trace after trace.
pub fn model_bscan() -> Vec<Vec<f64>> {
    let scene = scene();
    (0..TRACES)
        .map(|i| {
            let pose = AntennaPose {
                x_m: FIRST_MIDPOINT_M + i as f64 * TRACE_SPACING_M,
                y_m: 0.0,
                heading_rad: 0.0,
            };
            ANTENNA.clean_trace(&scene, pose)
        })
        .collect()
}

/// What is wrong with a gprMax output file.
#[derive(Debug, thiserror::Error)]
pub enum GprMaxError {
    /// It could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Its size is not traces × samples × 4 bytes.
    #[error("{path}: {bytes} bytes, expected {expected} ({TRACES} traces of {} float32 samples)", ANTENNA.samples)]
    Size {
        /// The file.
        path: String,
        /// Its size.
        bytes: usize,
        /// The size it should have.
        expected: usize,
    },
}

/// Reads `ez_f32le.bin`: trace-major little-endian float32, [`TRACES`] × 141.
pub fn read_bscan(path: &Path) -> Result<Vec<Vec<f64>>, GprMaxError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| GprMaxError::Io {
        path: name.clone(),
        source,
    })?;
    let expected = TRACES * ANTENNA.samples * 4;
    if bytes.len() != expected {
        return Err(GprMaxError::Size {
            path: name,
            bytes: bytes.len(),
            expected,
        });
    }
    Ok(bytes
        .chunks_exact(ANTENNA.samples * 4)
        .map(|trace| {
            trace
                .chunks_exact(4)
                .map(|b| f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])))
                .collect()
        })
        .collect())
}

/// The B-scan less its mean trace (background removal over the whole line), which takes
/// out the direct waves that hide the shallow rebar.
pub fn without_mean_trace(bscan: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let n = bscan.len().max(1) as f64;
    let samples = bscan.first().map_or(0, Vec::len);
    let mean: Vec<f64> = (0..samples)
        .map(|k| bscan.iter().map(|t| t[k]).sum::<f64>() / n)
        .collect();
    bscan
        .iter()
        .map(|t| t.iter().zip(&mean).map(|(a, m)| a - m).collect())
        .collect()
}

/// The time (ns) of the extremum of sign `polarity` in `trace` within `window_ns` of
/// `near_ns`, refined by a parabola through its three samples; `None` when the extremum
/// is at the window's edge (no peak inside).
pub fn pick(trace: &[f64], dt_ns: f64, near_ns: f64, window_ns: f64, polarity: f64) -> Option<f64> {
    let lo = ((near_ns - window_ns) / dt_ns).round().max(1.0) as usize;
    let hi = (((near_ns + window_ns) / dt_ns).round() as usize).min(trace.len().saturating_sub(2));
    let k = (lo..=hi).max_by(|&a, &b| (polarity * trace[a]).total_cmp(&(polarity * trace[b])))?;
    if k == lo || k == hi {
        return None;
    }
    let (y0, y1, y2) = (
        polarity * trace[k - 1],
        polarity * trace[k],
        polarity * trace[k + 1],
    );
    let curvature = y0 - 2.0 * y1 + y2;
    let offset = if curvature < 0.0 {
        0.5 * (y0 - y2) / curvature
    } else {
        0.0
    };
    Some((k as f64 + offset) * dt_ns)
}

/// The trace index nearest the midpoint `x_m`.
pub fn trace_at(x_m: f64) -> usize {
    (((x_m - FIRST_MIDPOINT_M) / TRACE_SPACING_M)
        .round()
        .max(0.0) as usize)
        .min(TRACES - 1)
}
