//! Live localization over a byte stream: a board played in-process (a simulated drive as
//! the board would frame it, answering the host's commands and pings) and the host's
//! `localize_live` at the other end. The live run must give the replay's trajectory.

use groundenc_dataset::Sequence;
use groundenc_link::OpenedOnce;
use groundenc_localizer::evaluate::{localize, run_ate, NamedSequence};
use groundenc_localizer::live::{localize_live, Ended, LiveConfig};
use groundenc_localizer::measurement::BoardUnits;
use groundenc_localizer::{LocalizerConfig, Method};
use groundenc_protocol::budget::pack_frames;
use groundenc_protocol::*;
use groundenc_sim::scene::Environment;
use groundenc_sim::sequence::SequenceConfig;
use groundenc_sim::trajectory::PathKind;
use tokio::io::{AsyncReadExt, AsyncWriteExt, DuplexStream};

const CLOCK_HZ: u32 = 1_000_000;

fn simulated() -> NamedSequence {
    let config = SequenceConfig::new(Environment::Factory, PathKind::LShape, 7301);
    NamedSequence::simulated("factory-l-shape-7301", &config)
}

/// The drive's records as the board's messages with their ticks, in the replay's order
/// (time; wheel, IMU, trace at a tie), each stream numbered from 0.
fn board_messages(s: &Sequence, counts_per_m: f64) -> Vec<(u64, BoardMessage)> {
    let tick = |t: f64| (t * f64::from(CLOCK_HZ)).round() as u64;
    let count = |d: f64| (d * counts_per_m).round() as i64;
    let mut out: Vec<(f64, u8, BoardMessage)> = Vec::new();
    out.extend(s.odometry.iter().map(|o| {
        let m = BoardMessage::EncoderSample(EncoderSample {
            tick: tick(o.time_s),
            count: count(o.distance_m),
            last_edge_tick: tick(o.time_s),
            illegal_transitions: 0,
        });
        (o.time_s, 0, m)
    }));
    out.extend(s.imu.iter().map(|i| {
        let m = BoardMessage::ImuSample(ImuSample {
            tick: tick(i.time_s),
            accel_mps2: i.accel_mps2.map(|v| v as f32),
            gyro_radps: i.gyro_radps.map(|v| v as f32),
            orientation_wxyz: Some(i.orientation_wxyz.map(|v| v as f32)),
            device_time: None,
            status: 0,
        });
        (i.time_s, 1, m)
    }));
    out.extend(s.gpr.iter().enumerate().map(|(k, g)| {
        let samples: Vec<i16> = g.amplitudes.iter().map(|&a| a as i16).collect();
        let m = BoardMessage::GprTrace(GprTrace {
            trigger_tick: tick(g.time_s),
            trace_index: k as u32,
            encoder_count: count(s.wheel_distance_at(g.time_s).unwrap_or(0.0)),
            samples: TraceSamples::from_samples(&samples).unwrap(),
        });
        (g.time_s, 2, m)
    }));
    out.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    out.into_iter().map(|(t, _, m)| (tick(t), m)).collect()
}

/// A board on `port`: acknowledges commands, answers pings, and after `Start` sends its
/// `Hello` and the drive's frames, but after its first `silent_starts` starts nothing more
/// (as if stuck); it ends when the host stops it after the drive.
async fn board(
    mut port: DuplexStream,
    messages: Vec<(u64, BoardMessage)>,
    done: tokio::sync::oneshot::Sender<()>,
    mut silent_starts: usize,
) {
    let mut seqs = [0u32; 8];
    let mut envelope = move |message: BoardMessage| {
        let stream = message.stream() as usize;
        let seq = seqs[stream];
        seqs[stream] += 1;
        Envelope { seq, message }
    };
    let started = std::time::Instant::now();
    let mut deframer: Box<Deframer> = Box::default();
    let mut buf = vec![0u8; 1024];
    let mut wire = vec![0u8; MAX_FRAME_LEN];
    let mut done = Some(done);
    let mut messages = Some(messages);
    loop {
        let n = port.read(&mut buf).await.unwrap();
        if n == 0 {
            return;
        }
        let mut rest = &buf[..n];
        while !rest.is_empty() {
            let (frame, remaining) = deframer.feed(rest);
            rest = remaining;
            let Some(Ok(frame)) = frame else { continue };
            for command in frame.messages::<Envelope<HostMessage>>() {
                let command = command.unwrap();
                let ack = BoardMessage::Ack(Ack {
                    command_seq: command.seq,
                });
                match command.message {
                    HostMessage::Ping(ping) => {
                        let now = (started.elapsed().as_secs_f64() * f64::from(CLOCK_HZ)) as u64;
                        let reply = envelope(BoardMessage::TimeSync(TimeSync {
                            ping_seq: command.seq,
                            host_send_ns: ping.host_send_ns,
                            board_receive_tick: now,
                            board_send_tick: now,
                        }));
                        let n = encode_frame(&reply, &mut wire).unwrap();
                        port.write_all(&wire[..n]).await.unwrap();
                    }
                    HostMessage::Start => {
                        let hello = Hello::for_this_build("test-board", "0.1.0", CLOCK_HZ).unwrap();
                        let mut frames = vec![
                            (0, envelope(BoardMessage::Hello(hello))),
                            (0, envelope(ack)),
                        ];
                        let drive = match silent_starts {
                            0 => messages.take().unwrap_or_default(),
                            _ => Vec::new(),
                        };
                        frames.extend(drive.into_iter().map(|(t, m)| (t, envelope(m))));
                        for frame in pack_frames(frames, CLOCK_HZ, 0.01) {
                            port.write_all(&frame.wire).await.unwrap();
                        }
                        if silent_starts > 0 {
                            silent_starts -= 1;
                        } else if let Some(done) = done.take() {
                            let _ = done.send(());
                        }
                    }
                    HostMessage::Stop => {
                        let n = encode_frame(&envelope(ack), &mut wire).unwrap();
                        port.write_all(&wire[..n]).await.unwrap();
                        if done.is_none() {
                            return;
                        }
                    }
                    HostMessage::Configure(_) => {
                        let n = encode_frame(&envelope(ack), &mut wire).unwrap();
                        port.write_all(&wire[..n]).await.unwrap();
                    }
                }
            }
        }
    }
}

/// The drive localized live by `method` from the board above, silent after its first
/// `silent_starts` starts; stopped once the drive has been sent, or after 20 s.
fn drive_live(
    sequence: &NamedSequence,
    config: &LiveConfig,
    method: Method<'_>,
    silent_starts: usize,
) -> groundenc_localizer::live::LiveRun {
    let units = BoardUnits::new(&config.configure, f64::from(CLOCK_HZ)).unwrap();
    let messages = board_messages(&sequence.sequence, units.counts_per_m);
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let (host, board_end) = tokio::io::duplex(64 * 1024);
        let (done_tx, done_rx) = tokio::sync::oneshot::channel();
        let board = tokio::spawn(board(board_end, messages, done_tx, silent_starts));
        let (port_in, port_out) = tokio::io::split(host);
        let stop = async {
            let _ = tokio::time::timeout(std::time::Duration::from_secs(20), done_rx).await;
        };
        let link = OpenedOnce::new(port_in, port_out);
        let live = localize_live(link, method, config, stop, |_| {})
            .await
            .unwrap();
        // A board that never got the drive out waits on: its panics still count.
        board.abort();
        match board.await {
            Err(e) if e.is_cancelled() => {}
            finished => finished.unwrap(),
        }
        live
    })
}

#[test]
fn a_drive_localized_live_from_the_board_gives_the_replays_trajectory() {
    let sequence = simulated();
    let config = LiveConfig::default();
    let live = drive_live(&sequence, &config, Method::Engineered, 0);
    assert_eq!(live.ended, Ended::Stopped);
    assert_eq!(live.status.damaged_frames, 0, "{:?}", live.frames);
    assert_eq!(live.status.lost, 0);

    let replay = localize(&sequence, Method::Engineered, &LocalizerConfig::default());
    let (a, b) = (live.run.poses.len(), replay.poses.len());
    assert!(a.abs_diff(b) <= 2, "{a} live vs {b} replayed keyframes");
    let ate = |run| run_ate(&sequence, run).unwrap().stats.rmse_m;
    let (live_m, replay_m) = (ate(&live.run), ate(&replay));
    assert!(
        (live_m - replay_m).abs() < 0.005,
        "live {live_m:.4} m, replay {replay_m:.4} m"
    );
    assert!(live.run.counts.accepted >= 3, "{:?}", live.run.counts);
    assert_eq!(live.run.counts.accepted, replay.counts.accepted);
    // The pings were answered and the board's clock followed.
    // (How close it is depends on this process's scheduling; the clock's accuracy is
    // tested against the firmware in hil-tests' time_sync.)
    let clock = live.clock.estimate().expect("TimeSync replies");
    assert!(clock.exchanges_fitted >= 2, "{clock:?}");
}

#[test]
fn a_board_silent_after_its_start_is_started_again() {
    let sequence = simulated();
    let config = LiveConfig {
        restart_silent_after: std::time::Duration::from_millis(300),
        status_interval: std::time::Duration::from_millis(100),
        ..LiveConfig::default()
    };
    let live = drive_live(&sequence, &config, Method::Odometry, 1);
    assert_eq!(live.ended, Ended::Stopped);
    assert_eq!(live.status.silent_restarts, 1);
    assert_eq!(live.status.board_restarts, 0);
    // The drive after the second start, whole.
    let replay = localize(&sequence, Method::Odometry, &LocalizerConfig::default());
    let (a, b) = (live.run.poses.len(), replay.poses.len());
    assert!(a.abs_diff(b) <= 2, "{a} live vs {b} replayed keyframes");
}
