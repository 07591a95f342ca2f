//! A simulated hour of keyframes (`drive.rs`) through full iSAM2 or the fixed-lag smoother:
//! per-update time and resident memory over time, one JSON line per simulated minute and a
//! summary line. One smoother per process, so that resident memory is its own;
//! `cargo xtask bench smoother` runs both and prints them side by side.
//!
//! `cargo bench -p groundenc-smoother --bench long_run -- --smoother fixed-lag [--minutes 60] [--lag-s 30]`

mod drive;

use std::collections::HashMap;

use clap::{Parser, ValueEnum};
use cpu_time::ThreadTime;
use drive::{x, Drive, Keyframe, KEYFRAME_INTERVAL_S};
use groundenc_smoother::fixed_lag::{
    closure_prior, FixedLagError, FixedLagParams, FixedLagSmoother, Marginalized,
};
use groundenc_smoother::isam2::{Isam2, Isam2Params};
use groundenc_smoother::{Key, Pose3};
use serde_json::json;

#[derive(Clone, Copy, PartialEq, ValueEnum)]
enum Which {
    /// iSAM2 over everything.
    Full,
    /// iSAM2 over the last `--lag-s` seconds.
    FixedLag,
}

#[derive(Parser)]
struct Args {
    /// Which smoother.
    #[arg(long, value_enum)]
    smoother: Which,
    /// Simulated minutes.
    #[arg(long, default_value_t = 60)]
    minutes: u64,
    /// The fixed-lag smoother's window, s.
    #[arg(long, default_value_t = 30.0)]
    lag_s: f64,
    /// GTSAM's iSAM2 defaults (relinearise past 0.1, every 10th update) instead of the
    /// localizer's.
    #[arg(long)]
    gtsam_defaults: bool,
    /// cargo bench passes this.
    #[arg(long, hide = true)]
    bench: bool,
}

enum Smoother {
    Full(Isam2),
    FixedLag {
        smoother: FixedLagSmoother,
        /// Anchors that left, with their covariance, for later closures.
        anchors: HashMap<Key, Marginalized>,
    },
}

/// What one keyframe's update did.
struct Update {
    /// Its closure went in as a prior through a marginalised anchor.
    closure_as_prior: bool,
    /// The poses that left the window, with their estimate then.
    left: Vec<(u64, Pose3)>,
}

impl Smoother {
    fn isam2(&self) -> &Isam2 {
        match self {
            Smoother::Full(s) => s,
            Smoother::FixedLag { smoother, .. } => smoother.smoother(),
        }
    }

    /// Adds one keyframe and its closure.
    fn update(&mut self, keyframe: Keyframe) -> Result<Update, FixedLagError> {
        let Keyframe {
            k,
            time_s,
            mut factors,
            values,
            closure,
            anchor,
            ..
        } = keyframe;
        match self {
            Smoother::Full(s) => {
                if let Some(c) = closure {
                    factors.add(c.factor()).expect("a closure factor");
                }
                s.update(factors, values)?;
                Ok(Update {
                    closure_as_prior: false,
                    left: Vec::new(),
                })
            }
            Smoother::FixedLag { smoother, anchors } => {
                let mut as_prior = false;
                if let Some(c) = closure {
                    match anchors.get(&x(c.from)) {
                        None => factors.add(c.factor()).expect("a closure factor"),
                        Some(a) => {
                            let prior = closure_prior(a, x(c.to), &c.z, &c.covariance)
                                .expect("an anchor keeps its covariance")
                                .expect("a positive definite covariance");
                            factors.add(prior).expect("a prior");
                            as_prior = true;
                        }
                    }
                }
                if anchor {
                    smoother.keep_covariance(x(k));
                }
                let stamps: Vec<(Key, f64)> = values.iter().map(|(key, _)| (key, time_s)).collect();
                let report = smoother.update(factors, values, &stamps)?;
                let mut left = Vec::new();
                for m in report.marginalized {
                    if let Some(p) = m.estimate.downcast::<Pose3>() {
                        left.push((m.key.index(), *p));
                    }
                    if m.covariance.is_some() {
                        anchors.insert(m.key, m);
                    }
                }
                Ok(Update {
                    closure_as_prior: as_prior,
                    left,
                })
            }
        }
    }
}

/// numpy's default percentile (linear between the closest ranks).
fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = q / 100.0 * (sorted.len() - 1) as f64;
    let (lo, hi) = (rank.floor() as usize, rank.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (rank - lo as f64)
}

fn stats(ms: &[f64]) -> (f64, f64, f64) {
    let mut sorted = ms.to_vec();
    sorted.sort_by(f64::total_cmp);
    (
        percentile(&sorted, 50.0),
        percentile(&sorted, 99.0),
        sorted.last().copied().unwrap_or(0.0),
    )
}

/// This process's resident memory, MiB.
fn rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kib| kib / 1024.0)
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    let name = match args.smoother {
        Which::Full => "full",
        Which::FixedLag => "fixed-lag",
    };
    let params = if args.gtsam_defaults {
        Isam2Params::default()
    } else {
        Isam2Params::for_imu_chains()
    };
    let mut smoother = match args.smoother {
        Which::Full => Smoother::Full(Isam2::new(params)),
        Which::FixedLag => Smoother::FixedLag {
            smoother: FixedLagSmoother::new(FixedLagParams {
                smoother: params,
                lag_s: args.lag_s,
            }),
            anchors: HashMap::new(),
        },
    };
    let per_minute = (60.0 / KEYFRAME_INTERVAL_S).round() as u64;
    let keyframes = args.minutes * per_minute;
    let mut drive = Drive::new(7);
    let (mut all_ms, mut minute_ms) = (Vec::new(), Vec::new());
    let (mut closures, mut as_priors, mut rss_at) = (0, 0, Vec::new());
    // The truth of the poses still to score, and the squared errors of the poses that
    // left (as they leave, so that the bench's own memory stays flat too). Every pose is
    // also scored as a live run would report it: the estimate one lag after it was made.
    let mut truth = std::collections::BTreeMap::new();
    let (mut squared_m2, mut at_lag_m2) = (0.0, 0.0);
    let lag_keyframes = (args.lag_s / KEYFRAME_INTERVAL_S).floor() as u64 + 1;
    let mut previous = None;
    for k in 0..keyframes {
        let keyframe = drive.next(previous);
        closures += usize::from(keyframe.closure.is_some());
        truth.insert(k, keyframe.truth);
        let started = ThreadTime::now();
        let update = match smoother.update(keyframe) {
            Ok(update) => update,
            Err(e) => {
                eprintln!(
                    "error: {name}: keyframe {k} ({:.1} s): {e}",
                    k as f64 * KEYFRAME_INTERVAL_S
                );
                return std::process::ExitCode::FAILURE;
            }
        };
        // The newest state, as a live run asks for it after each update: the step is
        // back-substituted then, so it is timed with the update.
        previous = Some(drive::state(smoother.isam2(), k));
        let ms = started.elapsed().as_secs_f64() * 1e3;
        as_priors += usize::from(update.closure_as_prior);
        for (k, pose) in update.left {
            let t = truth.remove(&k).expect("a pose leaves once");
            squared_m2 += (pose.t - t.t).norm_squared();
            at_lag_m2 += (pose.t - t.t).norm_squared();
        }
        if let (Smoother::Full(s), Some(past)) = (&smoother, k.checked_sub(lag_keyframes)) {
            if let Some(p) = s.estimate::<Pose3>(x(past)) {
                at_lag_m2 += (p.t - truth[&past].t).norm_squared();
            }
        }
        all_ms.push(ms);
        minute_ms.push(ms);
        if (k + 1) % per_minute == 0 {
            let (median, p99, max) = stats(&minute_ms);
            let rss = rss_mib();
            rss_at.push(rss);
            let s = smoother.isam2();
            // How sure the smoother is of the newest heading and position (yaw is the
            // rotation's third tangent component of a level cart).
            let covariance = s.marginal_covariance(x(k)).ok();
            let yaw_sigma_rad = covariance.as_ref().map_or(f64::NAN, |c| c[(2, 2)].sqrt());
            let horizontal_sigma_m = covariance
                .as_ref()
                .map_or(f64::NAN, |c| (c[(3, 3)] + c[(4, 4)]).sqrt());
            println!(
                "{}",
                json!({
                    "smoother": name, "minute": (k + 1) / per_minute,
                    "variables": s.len(), "factors": s.factor_count(), "cliques": s.clique_count(),
                    "update_ms_median": median, "update_ms_p99": p99, "update_ms_max": max,
                    "rss_mib": rss, "yaw_sigma_rad": yaw_sigma_rad, "horizontal_sigma_m": horizontal_sigma_m,
                })
            );
            eprintln!(
                "{name}: minute {} of {}: {} variables, update median {median:.3} ms, max {max:.2} ms, {rss:.1} MiB",
                (k + 1) / per_minute,
                args.minutes,
                s.len()
            );
            minute_ms.clear();
        }
    }
    for (k, t) in &truth {
        match smoother.isam2().estimate::<Pose3>(x(*k)) {
            Some(p) => {
                squared_m2 += (p.t - t.t).norm_squared();
                if *k + lag_keyframes >= keyframes {
                    at_lag_m2 += (p.t - t.t).norm_squared();
                }
            }
            _ => panic!("keyframe {k} has no pose"),
        }
    }
    let ate_m = (squared_m2 / keyframes as f64).sqrt();
    let ate_at_lag_m = (at_lag_m2 / keyframes as f64).sqrt();
    let (median, p99, max) = stats(&all_ms);
    let ten = (10 * per_minute).min(keyframes) as usize;
    let median_of = |ms: &[f64]| stats(ms).0;
    println!(
        "{}",
        json!({
            "smoother": name, "summary": true, "minutes": args.minutes, "lag_s": args.lag_s,
            "keyframes": keyframes, "closures": closures, "closures_as_priors": as_priors,
            "update_ms_median": median, "update_ms_p99": p99, "update_ms_max": max,
            "update_cpu_s": all_ms.iter().sum::<f64>() / 1e3,
            "first_10_min_median_ms": median_of(&all_ms[..ten]),
            "last_10_min_median_ms": median_of(&all_ms[all_ms.len() - ten..]),
            "rss_mib_at_10_min": rss_at.get(9).copied().unwrap_or(f64::NAN),
            "rss_mib_at_end": rss_at.last().copied().unwrap_or(f64::NAN),
            "variables_at_end": smoother.isam2().len(),
            "ate_m": ate_m, "ate_at_lag_m": ate_at_lag_m,
        })
    );
    std::process::ExitCode::SUCCESS
}
