//! `groundenc record --port /dev/ttyACM0 -o run.frames`: the board's link as a frame log,
//! for `groundenc convert`, `localize` and `inspect`, and the `Configure` sent, beside it
//! (`run.configure.json`).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use groundenc_link::{BoardReader, BoardSession, CommandWriter, FrameLog, StreamEnd};
use groundenc_protocol::Stream;

use crate::live::BoardPort;

/// Options of `groundenc record`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    board: BoardPort,
    /// The frame log to write.
    #[arg(short, long)]
    output: PathBuf,
}

/// Records until Ctrl-C (or `--seconds`), then stops the board.
pub fn run(args: &Args) -> Result<()> {
    let file = std::fs::File::create(&args.output)
        .with_context(|| format!("cannot create {}", args.output.display()))?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let (messages, streamed, lost) = runtime
        .block_on(async {
            let (port_in, port_out) = args.board.open()?;
            let mut reader = BoardReader::new(port_in);
            reader.record_to(Box::new(std::io::BufWriter::new(file)));
            let mut session =
                BoardSession::new(reader, CommandWriter::new(port_out), Duration::from_secs(3));
            let mut messages = 0u64;
            let configure = args.board.configure();
            session.start(&configure, |_| messages += 1).await?;
            // The board took it: kept beside the frames, for `convert` and `localize` to
            // take the encoder's units from.
            FrameLog::write_configure(&args.output, &configure)?;
            let streamed = session
                .stream_until(args.board.stop(), |_| messages += 1)
                .await?;
            let sequences = session.reader.sequences();
            let lost: u64 = Stream::ALL.iter().map(|&s| sequences.counts(s).lost).sum();
            anyhow::Ok((messages, streamed, lost))
        })
        .with_context(|| format!("recording {}", args.board.port))?;
    let ended = match streamed.ended {
        StreamEnd::Stopped => "stopped",
        StreamEnd::LinkClosed => "the link closed",
    };
    println!(
        "{}: {ended}; {messages} messages ({lost} lost, {} damaged frames, {} board restarts) in {}",
        args.board.port,
        streamed.damaged,
        streamed.restarts,
        args.output.display()
    );
    Ok(())
}
