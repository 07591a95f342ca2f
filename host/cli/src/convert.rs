//! `groundenc convert RUN.frames -o SEQUENCE_DIR`: a recorded board link as a sequence
//! folder (CMU-GPR layout) that `localize`, `evaluate`, `inspect` and `bscan` read.

use anyhow::{Context, Result};
use groundenc_dataset::{RadarSettings, METADATA_FILE};
use groundenc_localizer::measurement::{to_sequence, BoardDecoder, BoardUnits};
use std::path::{Path, PathBuf};

/// Options of `groundenc convert`.
#[derive(clap::Args)]
pub struct Args {
    /// A frame log (the bytes a board sent, as `groundenc loopback --record` writes them).
    frames: PathBuf,
    /// The sequence folder to write (created if missing).
    #[arg(short, long)]
    output: PathBuf,
}

/// The units of a recording: the encoder's from the `Configure` kept beside it (the
/// default one, said, where there is none), the clock rate from its `Hello`.
pub fn recording_units(log: &groundenc_link::FrameLog, frames: &Path) -> Result<BoardUnits> {
    let configure = log.configure.clone().unwrap_or_else(|| {
        tracing::warn!(
            "{} is missing: the encoder's units are the default Configure's",
            groundenc_link::FrameLog::configure_path(frames).display()
        );
        groundenc_protocol::Configure::default()
    });
    Ok(BoardUnits::new(&configure, 1e6)?)
}

/// Converts the frame log and says what it kept and what it could not.
pub fn run(args: &Args) -> Result<()> {
    let log = groundenc_link::FrameLog::read(&args.frames)
        .with_context(|| format!("cannot read the frame log {}", args.frames.display()))?;
    let mut decoder = BoardDecoder::new(recording_units(&log, &args.frames)?);
    let (sequence, counts) =
        to_sequence(log.messages.iter().flat_map(|e| decoder.decode(&e.message)));
    sequence
        .write(&args.output)
        .with_context(|| format!("cannot write the sequence {}", args.output.display()))?;
    let metadata = serde_json::json!({
        "source": args.frames.display().to_string(),
        "radar": RadarSettings::NOGGIN_500,
        "imu_without_orientation": counts.without_orientation,
        "imu_orientation_note": "samples without orientation are written as 1,0,0,0; \
            a board's IMU increment is written as its two held halves, the second without",
        "left_out_time_backwards": counts.time_backwards,
        "board_restarts": decoder.restarts(),
        "wheel_extrapolated_across_restarts": counts.extrapolated_wheel,
        "damaged_frames": log.damaged.len(),
    });
    let path = args.output.join(METADATA_FILE);
    std::fs::write(&path, serde_json::to_string_pretty(&metadata)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    let lost: u64 = groundenc_protocol::Stream::ALL
        .iter()
        .map(|&s| log.sequences.counts(s).lost)
        .sum();
    println!(
        "{}: {} traces, {} IMU samples, {} wheel readings; {} damaged frames, {} messages lost \
         by sequence gaps, {} left out as earlier than their stream's last, {} board restarts; {}",
        args.frames.display(),
        sequence.gpr.len(),
        sequence.imu.len(),
        sequence.odometry.len(),
        log.damaged.len(),
        lost,
        counts.time_backwards,
        decoder.restarts(),
        args.output.display()
    );
    Ok(())
}
