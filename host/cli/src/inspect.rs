//! `groundenc inspect FILE [--json]`: what a GPR file holds.

use anyhow::Result;
use std::path::PathBuf;

/// Options of `groundenc inspect`.
#[derive(clap::Args)]
pub struct Args {
    /// A GPR file: `.DT1` (with its `.HD` beside it) or `.DZT`.
    file: PathBuf,
    /// Print one JSON object instead of the report.
    #[arg(long)]
    json: bool,
}

/// Reads the file and prints its description.
pub fn run(args: &Args) -> Result<()> {
    let line = groundenc_gpr::read(&args.file)?;
    let (first, last) = (line.positions_m.first(), line.positions_m.last());
    let json = serde_json::json!({
        "file": args.file.display().to_string(),
        "format": line.format.name(),
        "traces": line.traces(),
        "samples_per_trace": line.samples_per_trace,
        "channels": line.channels,
        "header_samples": line.header_samples,
        "sample_interval_ns": line.sample_interval_ns,
        "time_window_ns": line.time_window_ns,
        "trace_spacing_m": line.trace_spacing_m,
        "frequency_mhz": line.frequency_mhz,
        "raw_sum": line.raw_sum,
        "first_position_m": first,
        "last_position_m": last,
    });
    if args.json {
        println!("{json}");
    } else {
        println!("{}", serde_json::to_string_pretty(&json)?);
    }
    Ok(())
}
