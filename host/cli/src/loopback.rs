//! `groundenc loopback`: the protocol end to end over a pseudo-terminal pair.
//!
//! A board end writes the nominal sensor mix, packed into frames as the firmware does, and
//! reads the host's commands; the host end sends `Configure`, `Start` and `Ping` and reads the
//! stream with the same [`BoardReader`] that reads a real board. Frames can be damaged on
//! purpose to show that exactly their messages are counted lost.

use anyhow::{bail, ensure, Context, Result};
use groundenc_link::{BoardReader, CommandWriter, LinkEvent};
use groundenc_protocol::budget::{pack_frames, LinkBudget, PackedFrame, NOMINAL_MIX};
use groundenc_protocol::{BoardMessage, Configure, Deframer, Envelope, HostMessage, Ping, Stream};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Options of `groundenc loopback`.
#[derive(clap::Args)]
pub struct Args {
    /// Seconds of sensor traffic to send.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Damage every Nth frame (flip one bit) to show loss accounting; 0 damages none.
    #[arg(long, default_value_t = 0)]
    corrupt_every: usize,
    /// Print one JSON object instead of the report.
    #[arg(long)]
    json: bool,
    /// Also write the bytes the board end sent to this frame log.
    #[arg(long)]
    record: Option<std::path::PathBuf>,
}

/// What the host end saw.
struct Outcome {
    received: Vec<Envelope<BoardMessage>>,
    damaged_frames: u64,
    lost_per_stream: Vec<(Stream, u64)>,
    bytes: u64,
    elapsed: Duration,
    commands_seen: Vec<HostMessage>,
}

/// Runs the loopback and prints its figures.
pub fn run(args: &Args) -> Result<()> {
    ensure!(
        args.seconds.is_finite() && args.seconds > 0.0 && args.seconds <= 3600.0,
        "--seconds must be within (0, 3600], got {}",
        args.seconds
    );
    let mut frames: Vec<PackedFrame> = pack_frames(
        NOMINAL_MIX.messages(args.seconds),
        NOMINAL_MIX.clock_hz,
        0.01,
    )
    .collect();
    let sent: Vec<_> = frames.iter().flat_map(|f| f.messages.clone()).collect();
    let mut expected = Vec::with_capacity(sent.len());
    for (i, frame) in frames.iter_mut().enumerate() {
        // Never damage the first frame: it carries the Hello.
        if args.corrupt_every > 0 && i > 0 && i % args.corrupt_every == 0 {
            let middle = frame.wire.len() / 2;
            frame.wire[middle] ^= 0x08;
            if frame.wire[middle] == 0 {
                frame.wire[middle] = 0x5A;
            }
        } else {
            expected.extend(frame.messages.iter().cloned());
        }
    }
    if let Some(path) = &args.record {
        let bytes: Vec<u8> = frames.iter().flat_map(|f| f.wire.iter().copied()).collect();
        std::fs::write(path, bytes).with_context(|| format!("cannot write {}", path.display()))?;
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let outcome = runtime.block_on(exchange(frames, expected.len()))?;

    ensure!(
        outcome.received == expected,
        "received {} messages, expected {}: the link changed or lost a message it should not",
        outcome.received.len(),
        expected.len()
    );
    let commands_sent = 3;
    ensure!(
        outcome.commands_seen.len() == commands_sent,
        "the board end decoded {} of {commands_sent} commands",
        outcome.commands_seen.len()
    );
    let lost_total: u64 = outcome.lost_per_stream.iter().map(|(_, n)| n).sum();
    // Gaps are only visible once a later message of the stream arrives.
    let lost_expected = (sent.len() - expected.len()) as u64;
    ensure!(
        lost_total <= lost_expected,
        "counted {lost_total} lost, but only {lost_expected} were in damaged frames"
    );
    report(args, &outcome, sent.len(), lost_expected)
}

async fn exchange(frames: Vec<PackedFrame>, expected: usize) -> Result<Outcome> {
    let (board, host) =
        tokio_serial::SerialStream::pair().context("cannot open a pseudo-terminal pair")?;
    let (mut board_rx, mut board_tx) = tokio::io::split(board);
    let (host_rx, host_tx) = tokio::io::split(host);

    // Board end, receive side: decode host commands with the protocol's deframer.
    let commands = tokio::spawn(async move {
        let mut deframer: Deframer = Deframer::new();
        let mut seen = Vec::new();
        let mut chunk = [0u8; 256];
        while seen.len() < 3 {
            let n = board_rx.read(&mut chunk).await?;
            if n == 0 {
                break;
            }
            let mut rest = &chunk[..n];
            while !rest.is_empty() {
                let (event, remaining) = deframer.feed(rest);
                rest = remaining;
                if let Some(frame) = event {
                    for m in frame?.messages::<Envelope<HostMessage>>() {
                        seen.push(m?.message);
                    }
                }
            }
        }
        anyhow::Ok(seen)
    });

    let mut writer = CommandWriter::new(host_tx);
    writer
        .send(HostMessage::Configure(Configure::default()))
        .await?;
    writer.send(HostMessage::Start).await?;
    writer
        .send(HostMessage::Ping(Ping {
            host_send_ns: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)?
                .as_nanos() as u64,
        }))
        .await?;

    let started = Instant::now();
    let board_tx_task = tokio::spawn(async move {
        for f in &frames {
            board_tx.write_all(&f.wire).await?;
        }
        board_tx.flush().await?;
        anyhow::Ok(board_tx)
    });

    let mut reader = BoardReader::new(host_rx);
    let mut received = Vec::with_capacity(expected);
    let mut damaged_frames = 0;
    while received.len() < expected {
        // The board end writes without pause: two quiet seconds mean it is done.
        let event = match tokio::time::timeout(Duration::from_secs(2), reader.next()).await {
            Ok(event) => event?,
            Err(_) => bail!(
                "no byte for 2 s after {} of {expected} messages",
                received.len()
            ),
        };
        match event {
            Some(LinkEvent::Message(m, _)) => received.push(m),
            Some(LinkEvent::Damaged(e)) => {
                tracing::debug!("damaged frame: {e}");
                damaged_frames += 1;
            }
            None => break,
        }
    }
    let elapsed = started.elapsed();
    // Keep the board's end open until here, so the pseudo-terminal does not hang up early.
    let _board_tx = board_tx_task.await??;
    let commands_seen = commands.await??;
    let lost_per_stream = Stream::ALL
        .iter()
        .map(|&s| (s, reader.sequences().counts(s).lost))
        .collect();
    Ok(Outcome {
        received,
        damaged_frames,
        lost_per_stream,
        bytes: reader.frame_counts().bytes,
        elapsed,
        commands_seen,
    })
}

fn report(args: &Args, outcome: &Outcome, sent: usize, lost_expected: u64) -> Result<()> {
    let budget = LinkBudget::measure(&NOMINAL_MIX, args.seconds, 0.01);
    let secs = outcome.elapsed.as_secs_f64();
    let throughput_mb_s = outcome.bytes as f64 / secs / 1e6;
    let messages_per_s = outcome.received.len() as f64 / secs;
    if args.json {
        let lost: serde_json::Map<_, _> = outcome
            .lost_per_stream
            .iter()
            .map(|(s, n)| (s.name().to_owned(), (*n).into()))
            .collect();
        let json = serde_json::json!({
            "sensor_seconds": args.seconds,
            "messages_sent": sent,
            "messages_received": outcome.received.len(),
            "damaged_frames": outcome.damaged_frames,
            "lost_in_damaged_frames": lost_expected,
            "lost_by_sequence_gaps": lost,
            "commands_decoded_by_board": outcome.commands_seen.len(),
            "bytes": outcome.bytes,
            "elapsed_s": secs,
            "throughput_mb_s": throughput_mb_s,
            "messages_per_s": messages_per_s,
            "nominal_wire_bytes_per_s": budget.wire_bytes_per_s(),
            "share_of_921600_baud": budget.share_of_baud(921_600),
            "share_of_115200_baud": budget.share_of_baud(115_200),
            "framing_overhead": budget.overhead(),
        });
        println!("{json}");
        return Ok(());
    }
    println!(
        "groundenc loopback: {} s of the nominal sensor mix over a pseudo-terminal pair",
        args.seconds
    );
    println!(
        "  host → board: {} commands decoded ({})",
        outcome.commands_seen.len(),
        outcome
            .commands_seen
            .iter()
            .map(|c| match c {
                HostMessage::Configure(_) => "Configure",
                HostMessage::Start => "Start",
                HostMessage::Stop => "Stop",
                HostMessage::Ping(_) => "Ping",
            })
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "  board → host: {} of {sent} messages received, every one identical to what was sent",
        outcome.received.len()
    );
    let gaps: Vec<_> = outcome
        .lost_per_stream
        .iter()
        .filter(|(_, n)| *n > 0)
        .map(|(s, n)| format!("{} {n}", s.name()))
        .collect();
    println!(
        "  damaged frames: {} ({lost_expected} messages in them); lost by sequence gaps: {}",
        outcome.damaged_frames,
        if gaps.is_empty() {
            "none".to_owned()
        } else {
            gaps.join(", ")
        }
    );
    println!(
        "  {} bytes in {:.3} s: {throughput_mb_s:.2} MB/s, {messages_per_s:.0} messages/s",
        outcome.bytes, secs
    );
    println!(
        "  nominal link budget: {:.0} B/s on the wire = {:.1} % of 921600 baud, {:.1} % of 115200 baud; framing overhead {:.2} %",
        budget.wire_bytes_per_s(),
        100.0 * budget.share_of_baud(921_600),
        100.0 * budget.share_of_baud(115_200),
        100.0 * budget.overhead()
    );
    Ok(())
}
