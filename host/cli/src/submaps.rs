//! `groundenc submaps FILE -o DIR`: a GPR line cut into submaps as the localizer cuts them,
//! each checked and drawn (PNG), for debugging a site's settings.

use anyhow::{bail, Context, Result};
use groundenc_gpr::cutter::SubmapCutter;
use groundenc_gpr::processing::ProcessingConfig;
use groundenc_gpr::submap::SubmapConfig;
use plotters::prelude::*;
use std::path::PathBuf;

use crate::bscan::{default_config, draw, raw_traces, register_font};

/// Options of `groundenc submaps`.
#[derive(clap::Args)]
pub struct Args {
    /// A GPR file with trace positions (`.DT1` with its `.HD`, or `.DZT` with scans per metre).
    file: PathBuf,
    /// The folder to write `submap-NNN.png` into.
    #[arg(short, long)]
    output: PathBuf,
    /// Processing settings (TOML); without it the default chain of `groundenc bscan`.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Travel per submap, m.
    #[arg(long, default_value_t = 2.0)]
    length_m: f64,
    /// Along-track grid spacing, m.
    #[arg(long, default_value_t = 0.02)]
    resolution_m: f64,
}

/// Cuts, checks and draws the submaps, and prints a line for each.
pub fn run(args: &Args) -> Result<()> {
    let line = groundenc_gpr::read(&args.file)?;
    if line.positions_m.len() != line.traces() {
        bail!(
            "{} has no trace positions: submaps need the distance of every trace",
            args.file.display()
        );
    }
    let config = match &args.config {
        Some(path) => ProcessingConfig::read(path)?,
        None => default_config(&line),
    };
    let spacing = line.trace_spacing_m.unwrap_or(args.resolution_m);
    let submap_config = SubmapConfig {
        length_m: args.length_m,
        resolution_m: args.resolution_m,
        min_length_m: 0.8 * args.length_m,
        // Files have no IMU: the turn check is off; gaps are judged by the file's spacing.
        max_gap_m: 3.0 * spacing.max(args.resolution_m),
        max_angular_rate_radps: f64::INFINITY,
        ..SubmapConfig::default()
    };
    let mut cutter = SubmapCutter::with_chain(
        config,
        line.samples_per_trace,
        line.sample_interval_ns,
        submap_config,
        1,
    )?;
    std::fs::create_dir_all(&args.output)
        .with_context(|| format!("cannot create {}", args.output.display()))?;
    register_font()?;
    let mut results = Vec::new();
    for (k, (raw, &d)) in raw_traces(&line, 0)
        .iter()
        .zip(&line.positions_m)
        .enumerate()
    {
        // The trace index stands in for time: files carry none.
        results.extend(cutter.push(k as f64, d, 0.0, k as u64, raw).submaps);
    }
    results.extend(cutter.flush());
    for (i, result) in results.iter().enumerate() {
        match result {
            Ok(cut) => {
                let s = &cut.submap;
                let path = args.output.join(format!("submap-{i:03}.png"));
                let columns: Vec<Vec<f64>> = (0..s.columns)
                    .map(|c| (0..s.rows).map(|r| s.at(r, c)).collect())
                    .collect();
                let positions: Vec<f64> = (0..s.columns)
                    .map(|c| s.start_distance_m + c as f64 * args.resolution_m)
                    .collect();
                let root = BitMapBackend::new(&path, (800, 600)).into_drawing_area();
                root.fill(&WHITE)?;
                let title = format!(
                    "submap {i}: {:.2}–{:.2} m, saliency {:.3}",
                    s.start_distance_m, s.end_distance_m, s.saliency
                );
                draw(
                    &root,
                    &title,
                    "distance along track (m)",
                    &columns,
                    &positions,
                    line.sample_interval_ns,
                )?;
                root.present()
                    .with_context(|| format!("cannot write {}", path.display()))?;
                println!(
                    "submap {i:3}: {:7.2} – {:7.2} m, {:4} columns, saliency {:.4}, {}",
                    s.start_distance_m,
                    s.end_distance_m,
                    s.columns,
                    s.saliency,
                    path.display()
                );
            }
            Err(why) => println!("submap {i:3}: rejected: {why}"),
        }
    }
    Ok(())
}
