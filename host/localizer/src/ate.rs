//! Absolute trajectory error, as evo computes it (`evo_ape tum GT EST -a` / `-as`):
//! trajectories in the TUM format, poses associated by timestamp (Sturm et al. 2012: each
//! pose of the shorter trajectory with the nearest of the longer within 10 ms), the estimate
//! aligned to the truth by Umeyama's method, and statistics of the position errors.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// Why a trajectory could not be read or compared.
#[derive(Debug, thiserror::Error)]
pub enum AteError {
    /// The file could not be read or written.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A line is not `t x y z qx qy qz qw`.
    #[error("{path}:{line}: {why}")]
    Format {
        /// The file.
        path: PathBuf,
        /// Its line, from 1.
        line: usize,
        /// What is wrong.
        why: String,
    },
    /// Too few poses matched in time to align or compare.
    #[error("only {matched} poses match in time (within {max_diff_s} s); at least 3 are needed")]
    TooFewMatches {
        /// Matched poses.
        matched: usize,
        /// The association's tolerance, s.
        max_diff_s: f64,
    },
    /// The matched positions span less than a plane: no rotation can be fitted.
    #[error("the matched positions lie on a line or a point: the alignment is undetermined")]
    Degenerate,
}

/// A stamped pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StampedPose {
    /// Time, s.
    pub time_s: f64,
    /// Position, m.
    pub position_m: Vector3<f64>,
    /// Orientation.
    pub rotation: UnitQuaternion<f64>,
}

/// Reads a TUM trajectory: `timestamp tx ty tz qx qy qz qw` per line, `#` comments.
pub fn read_tum(path: &Path) -> Result<Vec<StampedPose>, AteError> {
    let text = std::fs::read_to_string(path).map_err(|e| AteError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let bad = |why: String| AteError::Format {
            path: path.to_path_buf(),
            line: n + 1,
            why,
        };
        let fields: Vec<f64> = line
            .split_whitespace()
            .map(|f| {
                f.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| bad(format!("{f:?} is not a finite number")))
            })
            .collect::<Result<_, _>>()?;
        let [t, x, y, z, qx, qy, qz, qw] = fields[..] else {
            return Err(bad(format!(
                "{} fields, a TUM line has 8 (t x y z qx qy qz qw)",
                fields.len()
            )));
        };
        let q = nalgebra::Quaternion::new(qw, qx, qy, qz);
        if q.norm() < 1e-9 {
            return Err(bad("the quaternion is zero".into()));
        }
        out.push(StampedPose {
            time_s: t,
            position_m: Vector3::new(x, y, z),
            rotation: UnitQuaternion::from_quaternion(q),
        });
    }
    Ok(out)
}

/// The TUM text of a trajectory.
pub fn tum_text(poses: &[StampedPose]) -> String {
    let mut out = String::from("# timestamp tx ty tz qx qy qz qw\n");
    for p in poses {
        let (t, q) = (p.position_m, p.rotation.quaternion());
        out.push_str(&format!(
            "{:.6} {:.6} {:.6} {:.6} {:.9} {:.9} {:.9} {:.9}\n",
            p.time_s, t.x, t.y, t.z, q.i, q.j, q.k, q.w
        ));
    }
    out
}

/// Writes a TUM trajectory.
pub fn write_tum(path: &Path, poses: &[StampedPose]) -> Result<(), AteError> {
    std::fs::write(path, tum_text(poses)).map_err(|e| AteError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// How the estimate is aligned to the truth before comparing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Alignment {
    /// Rotation and translation (evo's `-a`).
    Se3,
    /// Rotation, translation and scale (evo's `-as`).
    Sim3,
    /// None: both in one frame already.
    None,
}

/// The rigid (or similarity) transform `y ≈ s R x + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    /// Rotation.
    pub rotation: Matrix3<f64>,
    /// Translation, m.
    pub translation_m: Vector3<f64>,
    /// Scale.
    pub scale: f64,
}

impl Transform {
    /// The identity.
    pub fn identity() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation_m: Vector3::zeros(),
            scale: 1.0,
        }
    }

    /// A point moved by it.
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.scale * self.rotation * p + self.translation_m
    }
}

/// Umeyama's least-squares transform taking `from` onto `to` (as evo's
/// `umeyama_alignment`), with scale when `with_scale`.
pub fn umeyama(
    from: &[Vector3<f64>],
    to: &[Vector3<f64>],
    with_scale: bool,
) -> Result<Transform, AteError> {
    let n = from.len().min(to.len());
    let mean = |v: &[Vector3<f64>]| v.iter().sum::<Vector3<f64>>() / n as f64;
    let (mx, my) = (mean(&from[..n]), mean(&to[..n]));
    let sigma_x = from[..n]
        .iter()
        .map(|x| (x - mx).norm_squared())
        .sum::<f64>()
        / n as f64;
    let cov = from[..n]
        .iter()
        .zip(&to[..n])
        .map(|(x, y)| (y - my) * (x - mx).transpose())
        .sum::<Matrix3<f64>>()
        / n as f64;
    let svd = cov.svd(true, true);
    let (u, v_t) = (
        svd.u.ok_or(AteError::Degenerate)?,
        svd.v_t.ok_or(AteError::Degenerate)?,
    );
    let d = svd.singular_values;
    // Rank below 2 (evo's test): the points lie on a line.
    let tolerance = d.max() * 1e-12;
    if d.iter().filter(|&&s| s > tolerance).count() < 2 {
        return Err(AteError::Degenerate);
    }
    let mut s = Matrix3::identity();
    if u.determinant() * v_t.determinant() < 0.0 {
        s[(2, 2)] = -1.0;
    }
    let rotation = u * s * v_t;
    let scale = if with_scale {
        (Matrix3::from_diagonal(&d) * s).trace() / sigma_x
    } else {
        1.0
    };
    Ok(Transform {
        rotation,
        translation_m: my - scale * rotation * mx,
        scale,
    })
}

/// Index pairs `(truth, estimate)` matched in time as evo's `associate_trajectories`: each
/// pose of the shorter trajectory with the nearest-in-time pose of the longer, when within
/// `max_diff_s`.
pub fn associate(
    truth: &[StampedPose],
    estimate: &[StampedPose],
    max_diff_s: f64,
) -> Vec<(usize, usize)> {
    let estimate_longer = estimate.len() > truth.len();
    let (short, long) = if estimate_longer {
        (truth, estimate)
    } else {
        (estimate, truth)
    };
    let mut out = Vec::new();
    for (i, s) in short.iter().enumerate() {
        // The first of equally near poses, as numpy's argmin.
        let nearest = long
            .iter()
            .enumerate()
            .map(|(j, l)| (j, (l.time_s - s.time_s).abs()))
            .fold(None::<(usize, f64)>, |best, (j, d)| match best {
                Some((_, bd)) if bd <= d => best,
                _ => Some((j, d)),
            });
        if let Some((j, _)) = nearest.filter(|&(_, d)| d <= max_diff_s) {
            out.push(if estimate_longer { (i, j) } else { (j, i) });
        }
    }
    out
}

/// Statistics of the position errors, m, as evo prints them.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct AteStats {
    /// Root mean square.
    pub rmse_m: f64,
    /// Mean.
    pub mean_m: f64,
    /// Median (the mean of the middle two for an even count, as numpy's).
    pub median_m: f64,
    /// Standard deviation.
    pub std_m: f64,
    /// Smallest.
    pub min_m: f64,
    /// Largest.
    pub max_m: f64,
    /// Poses compared.
    pub poses: usize,
}

/// Statistics of `errors`; `None` when there are none.
pub fn stats(errors: &[f64]) -> Option<AteStats> {
    if errors.is_empty() {
        return None;
    }
    let n = errors.len() as f64;
    let mean = errors.iter().sum::<f64>() / n;
    let mut sorted = errors.to_vec();
    sorted.sort_by(f64::total_cmp);
    let mid = sorted.len() / 2;
    let median = if sorted.len() % 2 == 0 {
        0.5 * (sorted[mid - 1] + sorted[mid])
    } else {
        sorted[mid]
    };
    Some(AteStats {
        rmse_m: (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt(),
        mean_m: mean,
        median_m: median,
        std_m: (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt(),
        min_m: sorted[0],
        max_m: sorted[sorted.len() - 1],
        poses: errors.len(),
    })
}

/// The trajectory error of `estimate` against `truth`.
#[derive(Debug, Clone, PartialEq)]
pub struct Ate {
    /// Its statistics.
    pub stats: AteStats,
    /// The alignment applied to the estimate.
    pub alignment: Transform,
    /// Per matched pose: its time, its aligned position, the true position, the error (m).
    pub matched: Vec<(f64, Vector3<f64>, Vector3<f64>, f64)>,
}

/// evo's default association tolerance, s.
pub const MAX_DIFF_S: f64 = 0.01;

/// The absolute trajectory error of `estimate` against `truth` after `alignment`.
pub fn ate(
    truth: &[StampedPose],
    estimate: &[StampedPose],
    alignment: Alignment,
) -> Result<Ate, AteError> {
    let pairs = associate(truth, estimate, MAX_DIFF_S);
    if pairs.len() < 3 {
        return Err(AteError::TooFewMatches {
            matched: pairs.len(),
            max_diff_s: MAX_DIFF_S,
        });
    }
    let est: Vec<Vector3<f64>> = pairs.iter().map(|&(_, j)| estimate[j].position_m).collect();
    let gt: Vec<Vector3<f64>> = pairs.iter().map(|&(i, _)| truth[i].position_m).collect();
    let transform = match alignment {
        Alignment::Se3 => umeyama(&est, &gt, false)?,
        Alignment::Sim3 => umeyama(&est, &gt, true)?,
        Alignment::None => Transform::identity(),
    };
    let matched: Vec<_> = pairs
        .iter()
        .zip(est.iter().zip(&gt))
        .map(|(&(_, j), (e, g))| {
            let aligned = transform.apply(e);
            (estimate[j].time_s, aligned, *g, (aligned - g).norm())
        })
        .collect();
    let errors: Vec<f64> = matched.iter().map(|m| m.3).collect();
    Ok(Ate {
        stats: stats(&errors).ok_or(AteError::TooFewMatches {
            matched: 0,
            max_diff_s: MAX_DIFF_S,
        })?,
        alignment: transform,
        matched,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(t: f64, x: f64, y: f64) -> StampedPose {
        StampedPose {
            time_s: t,
            position_m: Vector3::new(x, y, 0.0),
            rotation: UnitQuaternion::identity(),
        }
    }

    #[test]
    fn a_rotated_shifted_copy_aligns_to_zero_error_and_scale_is_found() {
        let truth: Vec<_> = (0..20)
            .map(|k| {
                let t = k as f64 * 0.1;
                pose(t, t.cos() * 3.0, t.sin() * 2.0 + 0.3 * t)
            })
            .collect();
        let r = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), 0.7);
        let moved: Vec<_> = truth
            .iter()
            .map(|p| StampedPose {
                position_m: 0.5 * (r * p.position_m) + Vector3::new(4.0, -1.0, 2.0),
                ..*p
            })
            .collect();
        let sim3 = ate(&truth, &moved, Alignment::Sim3).unwrap();
        assert!(sim3.stats.rmse_m < 1e-9, "{:?}", sim3.stats);
        assert!((sim3.alignment.scale - 2.0).abs() < 1e-9);
        let se3 = ate(&truth, &moved, Alignment::Se3).unwrap();
        assert!(se3.stats.rmse_m > 0.1);
        assert!(ate(&truth, &moved, Alignment::None).unwrap().stats.rmse_m > 1.0);
    }

    #[test]
    fn poses_match_the_nearest_within_ten_milliseconds() {
        let truth: Vec<_> = (0..10).map(|k| pose(k as f64, 0.0, 0.0)).collect();
        let estimate = vec![
            pose(0.004, 0.0, 0.0),
            pose(2.02, 0.0, 0.0),
            pose(5.0, 0.0, 0.0),
        ];
        assert_eq!(associate(&truth, &estimate, 0.01), [(0, 0), (5, 2)]);
    }

    #[test]
    fn the_median_of_an_even_count_is_the_mean_of_the_middle_two() {
        let s = stats(&[4.0, 1.0, 3.0, 2.0]).unwrap();
        assert_eq!(s.median_m, 2.5);
        assert_eq!(s.max_m, 4.0);
        assert!((s.rmse_m - (7.5f64).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn a_bad_tum_line_is_named() {
        let path = std::env::temp_dir().join(format!("ate-bad-{}.tum", std::process::id()));
        std::fs::write(&path, "# header\n0 0 0 0 0 0 0 1\n1 2 3\n").unwrap();
        let e = read_tum(&path).unwrap_err().to_string();
        assert!(
            e.ends_with(":3: 3 fields, a TUM line has 8 (t x y z qx qy qz qw)"),
            "{e}"
        );
        std::fs::remove_file(&path).ok();
    }
}
