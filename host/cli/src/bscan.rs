//! `groundenc bscan FILE -o out.png [--config site.toml]`: the raw and the processed B-scan
//! side by side, distance along track across, two-way time down.

use anyhow::{bail, Context, Result};
use groundenc_gpr::processing::{ProcessingConfig, Processor};
use groundenc_gpr::GprLine;
use plotters::prelude::*;
use std::path::PathBuf;

/// Where the text's font is looked for (Debian's fonts-dejavu-core, installed by setup).
const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";
/// Most cells drawn per axis: finer than this is not visible at the picture's size.
const MAX_CELLS: usize = 500;

/// Options of `groundenc bscan`.
#[derive(clap::Args)]
pub struct Args {
    /// A GPR file: `.DT1` (with its `.HD`), `.DZT`, or a CMU-GPR sequence folder.
    file: PathBuf,
    /// The PNG to write.
    #[arg(short, long)]
    output: PathBuf,
    /// Processing settings (TOML); without it a default chain (dewow, SEC gain, background).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Channel to show.
    #[arg(long, default_value_t = 0)]
    channel: usize,
}

/// A default chain that suits most lines: dewow over a tenth of the window, a gentle gain.
pub(crate) fn default_config(line: &GprLine) -> ProcessingConfig {
    ProcessingConfig::default_chain(line.time_window_ns)
}

/// Runs the chain over the line and draws both B-scans.
pub fn run(args: &Args) -> Result<()> {
    let line = groundenc_gpr::read(&args.file)?;
    if args.channel >= line.channels {
        bail!(
            "--channel {} but {} has {} channel(s)",
            args.channel,
            args.file.display(),
            line.channels
        );
    }
    let config = match &args.config {
        Some(path) => ProcessingConfig::read(path)?,
        None => default_config(&line),
    };
    let mut processor = Processor::new(config, line.samples_per_trace, line.sample_interval_ns)?;
    let traces = line.traces();
    let raw = raw_traces(&line, args.channel);
    // The whole line is one submap here: its background is its own mean.
    raw.iter().for_each(|t| {
        processor.process(t);
    });
    processor.end_submap();
    let processed: Vec<Vec<f64>> = raw.iter().map(|t| processor.process(t)).collect();
    let (positions, axis_label) = axis(&line);
    register_font()?;
    let root = BitMapBackend::new(&args.output, (1600, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let (left, right) = root.split_horizontally(800);
    let name = args
        .file
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    for (area, title, data) in [
        (&left, format!("{name}: raw"), &raw),
        (&right, format!("{name}: processed"), &processed),
    ] {
        draw(
            area,
            &title,
            axis_label,
            data,
            &positions,
            line.sample_interval_ns,
        )?;
    }
    root.present()
        .with_context(|| format!("cannot write {}", args.output.display()))?;
    println!(
        "{}: {} traces × {} samples, raw and processed, written to {}",
        args.file.display(),
        traces,
        line.samples_per_trace,
        args.output.display()
    );
    Ok(())
}

/// The across axis: the positions along the track; travel along the path where the line
/// turns back (a wheel that reverses); trace numbers without positions.
fn axis(line: &GprLine) -> (Vec<f64>, &'static str) {
    let p = &line.positions_m;
    if p.len() != line.traces() {
        return ((0..line.traces()).map(|i| i as f64).collect(), "trace");
    }
    if p.windows(2).all(|w| w[1] >= w[0]) {
        return (p.clone(), "distance along track (m)");
    }
    let travel = std::iter::once(0.0)
        .chain(p.windows(2).scan(0.0, |s, w| {
            *s += (w[1] - w[0]).abs();
            Some(*s)
        }))
        .collect();
    (travel, "travel along the path (m)")
}

/// The samples of every trace of `channel` as numbers, header samples zeroed.
pub(crate) fn raw_traces(line: &GprLine, channel: usize) -> Vec<Vec<f64>> {
    (0..line.traces())
        .map(|t| {
            let trace = line.trace(channel, t).unwrap_or(&[]);
            let value = |(i, &v): (usize, &i32)| {
                if i < line.header_samples {
                    0.0
                } else {
                    f64::from(v)
                }
            };
            trace.iter().enumerate().map(value).collect()
        })
        .collect()
}

/// Registers the font plotters draws text with.
pub(crate) fn register_font() -> Result<()> {
    let font = std::fs::read(FONT)
        .with_context(|| format!("cannot read the font {FONT} (cargo xtask setup installs it)"))?;
    plotters::style::register_font(
        "sans-serif",
        FontStyle::Normal,
        Box::leak(font.into_boxed_slice()),
    )
    .map_err(|_| anyhow::anyhow!("{FONT} is not a usable font"))
}

/// Draws `traces` (columns at `positions`) as a grey-scale B-scan with axes.
pub(crate) fn draw(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    title: &str,
    x_label: &str,
    traces: &[Vec<f64>],
    positions: &[f64],
    dt_ns: f64,
) -> Result<()> {
    let samples = traces.first().map_or(0, Vec::len);
    let (x0, x1) = (
        positions.first().copied().unwrap_or(0.0),
        positions.last().copied().unwrap_or(1.0),
    );
    let t1 = samples as f64 * dt_ns;
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1.max(x0 + 1e-9), t1..0.0)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(x_label)
        .y_desc("two-way time (ns)")
        .label_style(("sans-serif", 15))
        .draw()?;
    // Symmetric grey scale clipped at the 98th percentile of |amplitude|.
    let mut magnitudes: Vec<f64> = traces.iter().flatten().map(|v| v.abs()).collect();
    magnitudes.sort_by(f64::total_cmp);
    let clip = magnitudes
        .get(magnitudes.len() * 98 / 100)
        .copied()
        .filter(|c| *c > 0.0)
        .unwrap_or(1.0);
    let (cols, rows) = (traces.len().min(MAX_CELLS), samples.min(MAX_CELLS));
    let cell_x = (x1 - x0) / cols.max(1) as f64;
    let cell_t = t1 / rows.max(1) as f64;
    chart.draw_series((0..cols).flat_map(|c| {
        let trace = &traces[c * traces.len() / cols.max(1)];
        (0..rows).map(move |r| {
            let v = trace[r * samples / rows.max(1)];
            let grey = (127.5 * (1.0 - (v / clip).clamp(-1.0, 1.0))) as u8;
            let (x, t) = (x0 + c as f64 * cell_x, r as f64 * cell_t);
            Rectangle::new(
                [(x, t), (x + cell_x, t + cell_t)],
                RGBColor(grey, grey, grey).filled(),
            )
        })
    }))?;
    Ok(())
}
