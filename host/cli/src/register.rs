//! `groundenc register A B`: where one GPR line lies along another, from the radar data
//! alone, by the engineered model or (with the `learned` feature) the learned one.

use anyhow::{bail, Context, Result};
use groundenc_gpr::cutter::SubmapCutter;
use groundenc_gpr::processing::ProcessingConfig;
use groundenc_gpr::submap::SubmapConfig;
use groundenc_model::dataset::SUBMAP;
use groundenc_model::engineered::Engineered;
use groundenc_model::pairs::SubmapImage;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Which model registers.
#[derive(Clone, Copy, PartialEq, clap::ValueEnum)]
enum ModelChoice {
    /// Correlation of the processed lines (the paper's baseline).
    Engineered,
    /// The learned corr-feat model (linear head).
    #[cfg(feature = "learned")]
    Learned,
}

impl ModelChoice {
    /// The learned model, where this build has it.
    #[cfg(feature = "learned")]
    const DEFAULT: ModelChoice = ModelChoice::Learned;
    /// The engineered model: this build has no learned one.
    #[cfg(not(feature = "learned"))]
    const DEFAULT: ModelChoice = ModelChoice::Engineered;
}

/// Options of `groundenc register`.
#[derive(clap::Args)]
pub struct Args {
    /// The first GPR line (any readable format with trace positions).
    a: PathBuf,
    /// The second, over ground that overlaps the first's.
    b: PathBuf,
    /// The model.
    #[arg(long, value_enum, default_value_t = ModelChoice::DEFAULT)]
    model: ModelChoice,
    /// The learned model's checkpoint (by default the one shipped).
    #[cfg(feature = "learned")]
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// A GPR line read whole, as one image on the submap grid placed by its trace positions.
struct Line {
    image: SubmapImage,
    /// What the learned model's gates need.
    #[cfg(feature = "learned")]
    saliency: f64,
}

/// Reads a GPR line and resamples it whole onto the submap grid.
fn read_line(path: &Path) -> Result<Line> {
    let line = groundenc_gpr::read(path)?;
    if line.positions_m.len() != line.traces() || line.traces() < 2 {
        bail!(
            "{} has no trace positions: registering needs the spacing of its traces",
            path.display()
        );
    }
    let first = line.positions_m[0];
    let length = (line.positions_m[line.traces() - 1] - first).abs();
    let forward = line.positions_m[line.traces() - 1] >= first;
    let spacing = length / (line.traces() - 1) as f64;
    let whole_line = SubmapConfig {
        length_m: f64::INFINITY,
        resolution_m: SUBMAP.resolution_m,
        min_length_m: 0.0,
        max_gap_m: 3.0 * spacing.max(SUBMAP.resolution_m),
        max_angular_rate_radps: f64::INFINITY,
        ..SUBMAP
    };
    let mut cutter = SubmapCutter::with_chain(
        ProcessingConfig::default_chain(line.time_window_ns),
        line.samples_per_trace,
        line.sample_interval_ns,
        whole_line,
        1,
    )?;
    for k in 0..line.traces() {
        let raw: Vec<f64> = line
            .trace(0, k)
            .context("a trace the line says it has")?
            .iter()
            .map(|&v| f64::from(v))
            .collect();
        let along = (line.positions_m[k] - first) * if forward { 1.0 } else { -1.0 };
        cutter.push(k as f64, along, 0.0, k as u64, &raw);
    }
    let submap = cutter
        .flush()
        .into_iter()
        .next()
        .context("an empty line")?
        .with_context(|| format!("{} cannot be resampled along track", path.display()))?
        .submap;
    Ok(Line {
        image: SubmapImage::from(&submap),
        #[cfg(feature = "learned")]
        saliency: submap.saliency,
    })
}

/// Warns where a line's traces end inside the learned model's input window, which then
/// sees only part of what it was trained on, or none of it.
#[cfg(feature = "learned")]
fn warn_on_time_window(path: &Path, line: &Line) {
    use groundenc_model::learned::INPUT_WINDOW_NS;
    let (from, to) = INPUT_WINDOW_NS;
    let image = &line.image;
    // The last sample stands for the half interval after it too; to the picosecond, so
    // that an end on the window's edge is not a sliver inside it.
    let end_ns = ((image.rows as f64 - 0.5) * image.sample_interval_ns * 1e3).round() / 1e3;
    if end_ns <= from {
        tracing::warn!(
            "{}: traces end at {end_ns:.1} ns, before the learned model's {from:.1}–{to:.1} ns: \
             it sees nothing of them",
            path.display(),
        );
    } else if end_ns < to {
        tracing::warn!(
            "{}: traces end at {end_ns:.1} ns; the learned model sees {from:.1}–{to:.1} ns and \
             reads only {from:.1}–{end_ns:.1} ns of these",
            path.display(),
        );
    }
}

/// Registers line B against line A.
pub fn run(args: &Args) -> Result<()> {
    let (a, b) = (read_line(&args.a)?, read_line(&args.b)?);
    let started = Instant::now();
    let engineered = Engineered::default()
        .register(&a.image, &b.image, SUBMAP.resolution_m)
        .with_context(|| {
            format!(
                "{} and {} cannot be compared: no shift leaves them sharing half of the first \
                 with any variation in both",
                args.a.display(),
                args.b.display()
            )
        })?;
    let (name, shift_m, overlap, sigma_m, accepted) = match args.model {
        ModelChoice::Engineered => (
            "engineered",
            engineered.shift_m,
            engineered.score,
            None::<f64>,
            None::<bool>,
        ),
        #[cfg(feature = "learned")]
        ModelChoice::Learned => {
            warn_on_time_window(&args.a, &a);
            warn_on_time_window(&args.b, &b);
            let model = crate::model::load_model(args.checkpoint.as_deref())?;
            let features = model.correlate(&model.features(&a.image), &model.features(&b.image));
            let p = model.predict(&features, [a.saliency, b.saliency]);
            let overlap = if p.salient { p.overlap } else { 0.0 };
            (
                "learned",
                p.linear_m,
                overlap,
                Some(p.sigma_m),
                Some(p.accepted),
            )
        }
    };
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "a": args.a.display().to_string(),
                "b": args.b.display().to_string(),
                "shift_m": shift_m,
                "overlap": overlap,
                "sigma_m": sigma_m,
                "accepted": accepted,
                "model": name,
                "elapsed_ms": 1e3 * started.elapsed().as_secs_f64(),
            })
        );
    } else {
        let verdict = match accepted {
            Some(true) => ", accepted",
            Some(false) => ", rejected by the gates",
            None => "",
        };
        println!(
            "{} lies {shift_m:+.3} m along {} (model {name}, overlap {overlap:.2}{verdict})",
            args.b.display(),
            args.a.display()
        );
    }
    Ok(())
}
