//! `groundenc inspect FILE [--json]`: what a GPR file, a sequence folder or a frame log holds.

use anyhow::Result;
use std::path::PathBuf;

/// Options of `groundenc inspect`.
#[derive(clap::Args)]
pub struct Args {
    /// A GPR file (`.DT1` with its `.HD` beside it, or `.DZT`), a sequence folder (CMU-GPR
    /// layout) or a frame log (`.frames`).
    file: PathBuf,
    /// Print one JSON object instead of the report.
    #[arg(long)]
    json: bool,
}

/// A frame log's summary: messages per stream, losses, damage.
fn frame_log(args: &Args) -> Result<serde_json::Value> {
    let log = groundenc_link::FrameLog::read(&args.file)?;
    let streams: serde_json::Map<String, serde_json::Value> = groundenc_protocol::Stream::ALL
        .iter()
        .map(|&s| {
            let c = log.sequences.counts(s);
            (
                s.name().to_owned(),
                serde_json::json!({ "received": c.received, "lost": c.lost }),
            )
        })
        .collect();
    Ok(serde_json::json!({
        "file": args.file.display().to_string(),
        "format": "frames",
        "bytes": log.counts.bytes,
        "frames": log.counts.frames,
        "damaged_frames": log.damaged.len(),
        "messages": log.messages.len(),
        "streams": streams,
    }))
}

/// Reads the file and prints its description.
pub fn run(args: &Args) -> Result<()> {
    if args
        .file
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("frames"))
    {
        let json = frame_log(args)?;
        println!(
            "{}",
            if args.json {
                json.to_string()
            } else {
                serde_json::to_string_pretty(&json)?
            }
        );
        return Ok(());
    }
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
