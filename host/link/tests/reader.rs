//! The reader against an in-memory board end and a real pseudo-terminal pair.

use groundenc_link::{
    BoardReader, BoardSession, CommandWriter, FrameLog, LinkError, LinkEvent, StreamEnd,
};
use groundenc_protocol::budget::{pack_frames, NOMINAL_MIX};
use groundenc_protocol::*;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

fn encoder(seq: u32, count: i64) -> Envelope<BoardMessage> {
    Envelope {
        seq,
        message: BoardMessage::EncoderSample(EncoderSample {
            tick: 100 * u64::from(seq),
            count,
            last_edge_tick: 0,
            illegal_transitions: 0,
        }),
    }
}

fn frame(messages: &[Envelope<BoardMessage>]) -> Vec<u8> {
    let mut builder = FrameBuilder::new();
    for m in messages {
        builder.push(m).unwrap();
    }
    let mut wire = vec![0; MAX_FRAME_LEN];
    let n = builder.finish(&mut wire).unwrap();
    wire.truncate(n);
    wire
}

async fn read_all<R: tokio::io::AsyncRead + Unpin>(
    reader: &mut BoardReader<R>,
) -> Result<Vec<LinkEvent>, LinkError> {
    let mut events = Vec::new();
    while let Some(e) = reader.next().await? {
        events.push(e);
    }
    Ok(events)
}

#[tokio::test]
async fn a_damaged_frame_shows_as_damage_then_as_a_gap_in_its_stream() {
    let hello = Envelope {
        seq: 0,
        message: BoardMessage::Hello(Hello::for_this_build("test", "0", 1000).unwrap()),
    };
    let mut wire = frame(&[hello, encoder(0, 0)]);
    let mut damaged = frame(&[encoder(1, 4), encoder(2, 8)]);
    damaged[3] ^= 0x40;
    wire.extend(damaged);
    wire.extend(frame(&[encoder(3, 12)]));

    let mut reader = BoardReader::new(&wire[..]);
    let events = read_all(&mut reader).await.unwrap();
    assert_eq!(events.len(), 4, "{events:?}");
    assert!(matches!(
        events[2],
        LinkEvent::Damaged(FrameError::CrcMismatch { .. })
    ));
    assert!(matches!(
        events[3],
        LinkEvent::Message(_, SequenceEvent::Gap { lost: 2 })
    ));
    assert_eq!(reader.sequences().counts(Stream::Encoder).lost, 2);
    let counts = reader.frame_counts();
    assert_eq!((counts.frames, counts.crc_mismatches), (2, 1));
    assert_eq!(counts.bytes, wire.len() as u64);
}

#[tokio::test]
async fn an_incompatible_board_is_refused_after_what_came_before() {
    let mut hello = Hello::for_this_build("old", "0", 1000).unwrap();
    hello.schema_key = [0; 8];
    let wire = frame(&[
        encoder(0, 0),
        Envelope {
            seq: 0,
            message: BoardMessage::Hello(hello),
        },
        encoder(1, 4),
    ]);
    let mut reader = BoardReader::new(&wire[..]);
    assert!(matches!(
        reader.next().await,
        Ok(Some(LinkEvent::Message(..)))
    ));
    let refused = reader.next().await.unwrap_err();
    assert!(matches!(
        refused,
        LinkError::Incompatible(Incompatible::SchemaKey { .. })
    ));
}

#[tokio::test]
async fn commands_are_numbered_and_framed() {
    let (host, mut board) = tokio::io::duplex(4096);
    let mut writer = CommandWriter::new(host);
    assert_eq!(
        writer
            .send(HostMessage::Configure(Configure::default()))
            .await
            .unwrap(),
        0
    );
    assert_eq!(writer.send(HostMessage::Start).await.unwrap(), 1);
    drop(writer);
    let mut bytes = Vec::new();
    board.read_to_end(&mut bytes).await.unwrap();
    let mut deframer: Deframer = Deframer::new();
    let mut got = Vec::new();
    let mut rest = &bytes[..];
    while !rest.is_empty() {
        let (event, remaining) = deframer.feed(rest);
        rest = remaining;
        if let Some(frame) = event {
            let frame = frame.unwrap();
            got.extend(
                frame
                    .messages::<Envelope<HostMessage>>()
                    .map(Result::unwrap),
            );
        }
    }
    assert_eq!(got.len(), 2);
    assert_eq!(
        got[1],
        Envelope {
            seq: 1,
            message: HostMessage::Start
        }
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_nominal_mix_crosses_a_pseudo_terminal_intact() {
    let (mut board, host) = tokio_serial::SerialStream::pair().unwrap();
    let frames: Vec<_> =
        pack_frames(NOMINAL_MIX.messages(1.0), NOMINAL_MIX.clock_hz, 0.01).collect();
    let sent: Vec<_> = frames.iter().flat_map(|f| f.messages.clone()).collect();
    let writer = tokio::spawn(async move {
        for f in &frames {
            board.write_all(&f.wire).await.unwrap();
        }
        board.flush().await.unwrap();
        // Keep the board end open until the host has read everything.
        tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    });
    let mut reader = BoardReader::new(host);
    let mut received = Vec::new();
    while received.len() < sent.len() {
        match tokio::time::timeout(std::time::Duration::from_secs(10), reader.next()).await {
            Ok(Ok(Some(LinkEvent::Message(m, _)))) => received.push(m),
            other => panic!("after {} messages: {other:?}", received.len()),
        }
    }
    writer.await.unwrap();
    assert_eq!(received, sent);
    assert_eq!(reader.sequences().total_lost(), 0);
}

#[test]
fn a_frame_log_reads_back_with_its_damage_and_losses() {
    let hello = Envelope {
        seq: 0,
        message: BoardMessage::Hello(Hello::for_this_build("log", "0", 1000).unwrap()),
    };
    let mut bytes = frame(&[hello, encoder(0, 0)]);
    let mut damaged = frame(&[encoder(1, 4)]);
    damaged[3] ^= 0x40;
    bytes.extend(damaged);
    bytes.extend(frame(&[encoder(2, 8)]));
    let path = std::env::temp_dir().join(format!("groundenc-log-{}.frames", std::process::id()));
    std::fs::write(&path, &bytes).unwrap();
    let log = groundenc_link::FrameLog::read(&path).unwrap();
    assert_eq!(log.messages.len(), 3);
    assert_eq!(log.damaged.len(), 1);
    assert_eq!(log.sequences.counts(Stream::Encoder).lost, 1);
    assert_eq!(log.counts.bytes, bytes.len() as u64);
    assert_eq!(log.configure, None, "no Configure was kept beside it");

    // The Configure the host sent, kept beside the frames, reads back with them.
    let sent = Configure {
        encoder_ppr: 2048,
        wheel_circumference_m: 0.75,
        ..Configure::default()
    };
    FrameLog::write_configure(&path, &sent).unwrap();
    let configure_path = FrameLog::configure_path(&path);
    assert!(configure_path
        .to_string_lossy()
        .ends_with(".configure.json"));
    assert_eq!(FrameLog::read(&path).unwrap().configure, Some(sent));
    // One that holds no Configure is an error naming the file, not a silent default.
    std::fs::write(&configure_path, "{\"encoder_ppr\": \"many\"}").unwrap();
    let err = FrameLog::read(&path).unwrap_err();
    assert!(matches!(err, LinkError::RecordedConfigure { .. }), "{err}");
    assert!(err.to_string().contains(".configure.json"), "{err}");
    std::fs::remove_file(&configure_path).ok();
    std::fs::remove_file(&path).ok();
}

/// A board that never hears its first `lost` commands (their frames lost on the line),
/// acknowledges every other, answers `Start` with its `Hello` and five encoder samples,
/// tells `started`, and hangs up after the next `Stop`.
async fn scripted_board(
    mut port: tokio::io::DuplexStream,
    started: tokio::sync::oneshot::Sender<()>,
    mut lost: usize,
) {
    let mut deframer: Box<Deframer> = Box::default();
    let mut buf = vec![0u8; 256];
    let mut started = Some(started);
    let mut reply_seq = 0;
    loop {
        let n = port.read(&mut buf).await.unwrap();
        let mut rest = &buf[..n];
        while !rest.is_empty() {
            let (event, remaining) = deframer.feed(rest);
            rest = remaining;
            let Some(Ok(commands)) = event else { continue };
            for command in commands
                .messages::<Envelope<HostMessage>>()
                .map(Result::unwrap)
            {
                if lost > 0 {
                    lost -= 1;
                    continue;
                }
                let ack = Envelope {
                    seq: reply_seq,
                    message: BoardMessage::Ack(Ack {
                        command_seq: command.seq,
                    }),
                };
                reply_seq += 1;
                let mut out = vec![ack];
                if command.message == HostMessage::Start {
                    let hello = Hello::for_this_build("test", "0", 1000).unwrap();
                    out.insert(
                        0,
                        Envelope {
                            seq: 0,
                            message: BoardMessage::Hello(hello),
                        },
                    );
                    out.extend((0..5).map(|k| encoder(k, 10 * i64::from(k))));
                }
                port.write_all(&frame(&out)).await.unwrap();
                match (&command.message, started.take()) {
                    (HostMessage::Start, Some(s)) => s.send(()).unwrap(),
                    (HostMessage::Stop, None) => return,
                    (_, s) => started = s,
                }
            }
        }
    }
}

/// A sink whose bytes the test can read afterwards.
#[derive(Clone, Default)]
struct Shared(std::sync::Arc<std::sync::Mutex<Vec<u8>>>);

impl std::io::Write for Shared {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(bytes);
        Ok(bytes.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// A session over the host's end of a duplex link.
fn session_over(
    host: tokio::io::DuplexStream,
    timeout: std::time::Duration,
) -> BoardSession<
    tokio::io::ReadHalf<tokio::io::DuplexStream>,
    tokio::io::WriteHalf<tokio::io::DuplexStream>,
> {
    let (port_in, port_out) = tokio::io::split(host);
    BoardSession::new(
        BoardReader::new(port_in),
        CommandWriter::new(port_out),
        timeout,
    )
}

#[tokio::test]
async fn a_session_starts_the_board_records_its_link_and_stops_it() {
    let (host, board) = tokio::io::duplex(4096);
    let (started_tx, started_rx) = tokio::sync::oneshot::channel();
    let board = tokio::spawn(scripted_board(board, started_tx, 0));
    let recording = Shared::default();
    let mut session = session_over(host, std::time::Duration::from_secs(2));
    session.reader.record_to(Box::new(recording.clone()));
    let mut seen = Vec::new();
    session
        .start(&Configure::default(), |m| seen.push(m))
        .await
        .unwrap();
    let stop = async {
        started_rx.await.unwrap();
    };
    let streamed = session.stream_until(stop, |m| seen.push(m)).await.unwrap();
    board.await.unwrap();
    assert_eq!(streamed.ended, StreamEnd::Stopped);
    let encoders = seen
        .iter()
        .filter(|m| matches!(m, BoardMessage::EncoderSample(_)))
        .count();
    assert_eq!(encoders, 5);
    // The recording reads back as a frame log with everything the board sent.
    let log = FrameLog::decode(&recording.0.lock().unwrap()).unwrap();
    assert!(log.damaged.is_empty());
    assert_eq!(log.sequences.counts(Stream::Encoder).received, 5);
    assert!(matches!(log.messages[0].message, BoardMessage::Ack(_)));
}

#[tokio::test]
async fn a_stop_whose_frame_was_lost_is_sent_again_within_its_timeout() {
    let (host, board) = tokio::io::duplex(4096);
    let (started_tx, started_rx) = tokio::sync::oneshot::channel();
    let board = tokio::spawn(scripted_board(board, started_tx, 1));
    let timeout = std::time::Duration::from_secs(3);
    let mut session = session_over(host, timeout);
    let began = std::time::Instant::now();
    session.start(&Configure::default(), |_| {}).await.unwrap();
    // The second Stop went after a third of the timeout and was answered, well before it.
    assert!(began.elapsed() < timeout * 2 / 3, "{:?}", began.elapsed());
    started_rx.await.unwrap();
    session
        .command(HostMessage::Stop, "Stop", |_| {})
        .await
        .unwrap();
    board.await.unwrap();
}
