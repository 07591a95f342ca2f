//! The board image in QEMU (mps2-an386) against the simulated Noggin, MTi-30 and wheel, with
//! the host's own link code on UART0, over a clean link and a damaged one.
//!
//! Needs the image and `qemu-system-arm`, so it is ignored by a plain `cargo test`;
//! `cargo xtask test` builds the image and runs it with
//! `GROUNDENC_QEMU_ELF=… cargo test -p groundenc-hil-tests --test qemu -- --ignored
//! --test-threads=1` (one QEMU at a time).

use groundenc_devices::{
    stimulus, synthetic_trace, EncoderStimulus, MtiEmulator, NogginEmulator, RadarBehaviour,
};
use groundenc_hil_tests::drive::{add_garbage, drop_seven_bytes, flip_a_bit};
use groundenc_hil_tests::qemu::{boot, BoardTime};
use groundenc_hil_tests::CLOCK_HZ;
use groundenc_link::{BoardReader, BoardSession, CommandWriter, LinkEvent, StreamEnd};
use groundenc_protocol::*;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::UnixStream;

/// The simulated Noggin, MTi-30 and wheel on the board's UARTs, on the board's time.
struct Devices {
    radar: tokio::task::JoinHandle<u32>,
    sensors: tokio::task::JoinHandle<(u64, i64, UnixStream, UnixStream)>,
    stop: tokio::sync::watch::Sender<bool>,
    // Stimulus records to send besides the wheel's counts (a reset).
    records: tokio::sync::mpsc::UnboundedSender<&'static [u8]>,
}

impl Devices {
    /// The radar answering every request, the IMU at 200 Hz and the wheel at 0.4 m/s from
    /// the board's first clock line.
    fn start(gpr: UnixStream, imu: UnixStream, stim: UnixStream) -> Self {
        // The radar: answers every request.
        let radar = tokio::spawn(async move {
            let (mut rx, mut tx) = gpr.into_split();
            let mut noggin = NogginEmulator::new(201, RadarBehaviour::Normal);
            let mut buf = [0u8; 64];
            while let Ok(n) = rx.read(&mut buf).await {
                if n == 0 {
                    break;
                }
                let reply = noggin.receive(&buf[..n], |i| synthetic_trace(201, i));
                if tx.write_all(&reply).await.is_err() {
                    break;
                }
            }
            noggin.traces()
        });
        // The IMU at 200 Hz, and the wheel at 0.4 m/s, on the board's time.
        let (stop, mut stop_rx) = tokio::sync::watch::channel(false);
        let (records, mut records_rx) = tokio::sync::mpsc::unbounded_channel();
        let sensors = tokio::spawn(async move {
            let (mut stim_rx, mut stim) = stim.into_split();
            let mut imu = imu;
            let mut mti = MtiEmulator::new(200);
            let wheel = EncoderStimulus::new(1024, 0.5, vec![(0.0, 0.4)]);
            let (mut board, mut lines) = (BoardTime::default(), [0u8; 256]);
            let (mut started_s, mut next_s, mut sent_count) = (None, 0.0, 0);
            loop {
                tokio::select! {
                    n = stim_rx.read(&mut lines) => match n.unwrap() {
                        0 => break, // QEMU has gone
                        n if !board.feed(&lines[..n]) => continue,
                        _ => {}
                    },
                    _ = stop_rx.changed() => break,
                    Some(record) = records_rx.recv() => {
                        stim.write_all(record).await.unwrap();
                        continue;
                    }
                }
                let t = board.now_s() - *started_s.get_or_insert(board.now_s());
                // A count every 5 ms is finer than the 2 cm trace spacing at cart speeds
                // (under 0.6 cm of travel between counts) and keeps the stimulus UART's
                // traffic light.
                if t < next_s {
                    continue;
                }
                next_s = t + 0.005;
                for (_, m) in mti.messages_until(t) {
                    imu.write_all(&m).await.unwrap();
                }
                sent_count = wheel.count(t);
                stim.write_all(&stimulus::count_record(sent_count))
                    .await
                    .unwrap();
            }
            stim.write_all(stimulus::QUIT).await.unwrap();
            // Returned, not dropped: QEMU discards what the guest has not read yet when the
            // other end hangs up.
            (mti.sent(), sent_count, stim_rx.reunite(stim).unwrap(), imu)
        });

        Self {
            radar,
            sensors,
            stop,
            records,
        }
    }

    /// Resets the board, as its reset pin would.
    fn reset_board(&self) {
        self.records.send(stimulus::RESET).unwrap();
    }

    /// Stops the sensors (the wheel's quit record ends the board's run): the radar, which
    /// counts its traces until the board exits and its line closes (the board first sends
    /// what it holds, so its host link must be read meanwhile), and what the sensors sent.
    async fn stop(
        self,
    ) -> (
        tokio::task::JoinHandle<u32>,
        (u64, i64, UnixStream, UnixStream),
    ) {
        self.stop.send(true).unwrap();
        (self.radar, self.sensors.await.unwrap())
    }
}

/// The board image booted in QEMU (`GROUNDENC_QEMU_ELF`), its sockets in a scratch folder
/// named for `run`, the devices started on its UARTs: QEMU, the folder and the devices,
/// and the host link.
async fn booted(run: &str) -> (tokio::process::Child, PathBuf, Devices, UnixStream) {
    let elf = std::env::var("GROUNDENC_QEMU_ELF").expect("GROUNDENC_QEMU_ELF names the image");
    let dir = std::env::temp_dir().join(format!("groundenc-hil-{run}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (qemu, uarts) = boot(elf.as_ref(), &dir)
        .await
        .expect("QEMU boots the image");
    let devices = Devices::start(uarts.gpr, uarts.imu, uarts.stimulus);
    (qemu, dir, devices, uarts.host)
}

/// The next message from the board; `None` when the link closed.
async fn next<R: tokio::io::AsyncRead + Unpin>(
    reader: &mut BoardReader<R>,
) -> Option<Envelope<BoardMessage>> {
    match tokio::time::timeout(Duration::from_secs(10), reader.next()).await {
        Ok(Ok(Some(LinkEvent::Message(m, _)))) => Some(m),
        Ok(Ok(Some(LinkEvent::Damaged(e)))) => panic!("damaged frame: {e}"),
        Ok(Ok(None)) => None,
        Ok(Err(e)) => panic!("link: {e}"),
        Err(_) => panic!("no frame for 10 s after {:?}", reader.frame_counts()),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the board image and QEMU: run by cargo xtask test"]
async fn the_board_boots_streams_every_sensor_and_exits_cleanly() {
    let (mut qemu, dir, devices, host) = booted("clean").await;
    let (host_rx, host_tx) = host.into_split();
    let mut reader = BoardReader::new(host_rx);
    let mut writer = CommandWriter::new(host_tx);
    let mut received = Vec::new();
    let boot_hello = next(&mut reader).await.expect("a frame at boot");
    assert!(
        matches!(boot_hello.message, BoardMessage::Hello(ref h) if h.board.as_str() == "qemu-mps2-an386")
    );
    let configure = writer
        .send(HostMessage::Configure(Configure::default()))
        .await
        .unwrap();
    let start = writer.send(HostMessage::Start).await.unwrap();
    // Stream until enough of every sensor has come, however fast this machine runs QEMU
    // (the devices keep the board's time: under load it takes longer).
    let enough = |received: &[Envelope<BoardMessage>]| {
        let count =
            |f: fn(&BoardMessage) -> bool| received.iter().filter(|e| f(&e.message)).count();
        count(|m| matches!(m, BoardMessage::ImuSample(_))) > 300
            && count(|m| matches!(m, BoardMessage::EncoderSample(_))) > 100
            && count(|m| matches!(m, BoardMessage::GprTrace(_))) >= 10
    };
    let streaming = Instant::now();
    while !enough(&received) {
        assert!(
            streaming.elapsed() < Duration::from_secs(120),
            "not enough streamed in 120 s"
        );
        received.extend(next(&mut reader).await);
    }
    let stop = writer.send(HostMessage::Stop).await.unwrap();
    // Wait for the Stop's Ack before ending the run: the quit record travels on another UART
    // and could overtake it.
    loop {
        let m = next(&mut reader).await.expect("the Ack of Stop");
        let acked =
            matches!(m.message, BoardMessage::Ack(Ack { command_seq }) if command_seq == stop);
        received.push(m);
        if acked {
            break;
        }
    }
    let (radar, (imu_sent, final_count, _stim, _imu)) = devices.stop().await;
    // The board answers the quit record once it has worked through the bytes before it.
    let rest = tokio::time::timeout(Duration::from_secs(60), async {
        let mut rest = Vec::new();
        while let Ok(Some(event)) = reader.next().await {
            if let LinkEvent::Message(m, _) = event {
                rest.push(m);
            }
        }
        rest
    });
    received.extend(rest.await.expect("the link closes when the board exits"));
    let radar_traces = tokio::time::timeout(Duration::from_secs(10), radar)
        .await
        .expect("the radar's line closes when the board exits")
        .unwrap();
    let status = tokio::time::timeout(Duration::from_secs(10), qemu.wait())
        .await
        .expect("QEMU exits after the quit record")
        .unwrap();
    std::fs::remove_dir_all(&dir).ok();
    assert!(
        status.success(),
        "the board exits through semihosting with success: {status}"
    );

    let acks: Vec<u32> = received
        .iter()
        .filter_map(|e| match &e.message {
            BoardMessage::Ack(a) => Some(a.command_seq),
            _ => None,
        })
        .collect();
    assert_eq!(acks, [configure, start, stop]);
    let count = |f: fn(&BoardMessage) -> bool| received.iter().filter(|e| f(&e.message)).count();
    assert_eq!(
        count(|m| matches!(m, BoardMessage::Hello(_))),
        1,
        "the Hello after Start"
    );
    let encoder = count(|m| matches!(m, BoardMessage::EncoderSample(_)));
    let imu = count(|m| matches!(m, BoardMessage::ImuSample(_)));
    let traces: Vec<&GprTrace> = received
        .iter()
        .filter_map(|e| match &e.message {
            BoardMessage::GprTrace(t) => Some(t),
            _ => None,
        })
        .collect();
    assert!(count(|m| matches!(m, BoardMessage::Stats(_))) >= 1);
    assert!(encoder > 100, "{encoder} encoder samples");
    // The IMU streamed before Start too: only samples while streaming are sent.
    assert!(
        imu > 300 && imu as u64 <= imu_sent,
        "{imu} of {imu_sent} IMU samples"
    );
    assert!(traces.len() >= 10, "{} traces", traces.len());
    assert!(traces.len() as u32 <= radar_traces);
    let spacing = 164;
    for pair in traces.windows(2) {
        let moved = pair[1].encoder_count - pair[0].encoder_count;
        assert!(moved >= spacing, "traces {moved} counts apart");
        assert_eq!(
            pair[1].samples.iter().collect::<Vec<_>>(),
            synthetic_trace(201, pair[1].trace_index)
        );
    }
    assert!(traces.last().unwrap().encoder_count <= final_count);
    assert_eq!(reader.sequences().total_lost(), 0, "no message lost");
}

/// A fault on the host link: done to the bytes read once the stream has passed its offset.
type Fault = (u64, fn(&mut Vec<u8>));

/// Copies the board's host-link bytes from `from` to `to`, doing each of `faults` to the
/// chunk in which the stream passes its offset.
async fn damaged_link(
    mut from: tokio::net::unix::OwnedReadHalf,
    mut to: tokio::io::DuplexStream,
    mut faults: &'static [Fault],
) {
    let mut buf = vec![0u8; 4096];
    let mut offset = 0u64;
    while let Ok(n) = from.read(&mut buf).await {
        if n == 0 {
            return;
        }
        offset += n as u64;
        let mut chunk = buf[..n].to_vec();
        while let Some((&(at, fault), rest)) = faults.split_first() {
            if offset < at {
                break;
            }
            fault(&mut chunk);
            faults = rest;
        }
        if to.write_all(&chunk).await.is_err() {
            return;
        }
    }
}

/// Seven bytes dropped, a bit flipped, a burst of garbage, and a whole read lost.
const LINK_FAULTS: [Fault; 4] = [
    (20_000, drop_seven_bytes),
    (40_000, flip_a_bit),
    (60_000, add_garbage),
    (80_000, |chunk| chunk.clear()),
];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the board image and QEMU: run by cargo xtask test"]
async fn the_host_survives_a_damaged_link_counts_every_loss_and_keeps_the_rest() {
    let (_qemu, dir, devices, host) = booted("faults").await;
    let (host_rx, host_tx) = host.into_split();
    let (damaged_rx, damaged_tx) = tokio::io::duplex(64 * 1024);
    tokio::spawn(damaged_link(host_rx, damaged_tx, &LINK_FAULTS));
    let mut reader = BoardReader::new(damaged_rx);
    let mut writer = CommandWriter::new(host_tx);
    writer
        .send(HostMessage::Configure(Configure::default()))
        .await
        .unwrap();
    writer.send(HostMessage::Start).await.unwrap();
    // Stream past the last fault, and a thousand messages more.
    let (mut damaged, mut after_faults) = (0, 0);
    let streaming = Instant::now();
    while after_faults < 1000 {
        assert!(
            streaming.elapsed() < Duration::from_secs(120),
            "{damaged} damaged, {after_faults} after the faults, {:?}",
            reader.frame_counts()
        );
        let event = tokio::time::timeout(Duration::from_secs(10), reader.next()).await;
        match event.expect("a frame within 10 s").expect("the link reads") {
            Some(LinkEvent::Damaged(_)) => damaged += 1,
            Some(LinkEvent::Message(..)) => {
                if reader.frame_counts().bytes > 81_000 {
                    after_faults += 1;
                }
            }
            None => panic!("the link closed"),
        }
    }
    devices.stop().await;
    std::fs::remove_dir_all(&dir).ok();
    // Every fault damages a frame (the garbage may make more, a lost read a partial one).
    assert!((3..=8).contains(&damaged), "{damaged} damaged frames");
    // What they held is lost and counted by stream; everything after the faults arrives.
    let lost = reader.sequences().total_lost();
    assert!((1..200).contains(&lost), "{lost} messages lost");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the board image and QEMU: run by cargo xtask test"]
async fn a_board_reset_mid_stream_is_started_again_and_streams_on() {
    let (_qemu, dir, devices, host) = booted("reset").await;
    let (host_rx, host_tx) = host.into_split();
    let mut session = BoardSession::new(
        BoardReader::new(host_rx),
        CommandWriter::new(host_tx),
        Duration::from_secs(20),
    );
    session.start(&Configure::default(), |_| {}).await.unwrap();
    // 300 IMU samples, a reset, and 300 more once the session has started the board again.
    let (mut before, mut after, mut hellos) = (0, 0, 0);
    // The board's tick at the first sample it streamed again: its clock started at the reset.
    let mut first_after_reset = None;
    let enough = tokio::sync::Notify::new();
    let stop = async {
        enough.notified().await;
    };
    let streaming = session.stream_until(stop, |m| match m {
        BoardMessage::Hello(_) => hellos += 1,
        BoardMessage::ImuSample(_) if hellos == 0 => {
            before += 1;
            if before == 300 {
                devices.reset_board();
            }
        }
        BoardMessage::ImuSample(s) => {
            first_after_reset.get_or_insert(s.tick);
            after += 1;
            if after == 300 {
                enough.notify_one();
            }
        }
        _ => {}
    });
    let streamed = tokio::time::timeout(Duration::from_secs(120), streaming)
        .await
        .expect("300 IMU samples each side of the reset within 120 s")
        .unwrap();
    devices.stop().await;
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(streamed.ended, StreamEnd::Stopped);
    assert_eq!(streamed.restarts, 1);
    // The boot Hello, then the one after the session's Start.
    assert_eq!(hellos, 2);
    assert!(after >= 300);
    // Stopped, configured and started again at once, on the board's clock: each command
    // answered at its first send, 36 ms after the reset. (QEMU's UART took no input after a
    // reset until its model was read, so the restart waited while the IMU's bytes queued:
    // 0.49 and 0.55 s of the board's time on an image without that read.)
    let restart_s = first_after_reset.unwrap() as f64 / f64::from(CLOCK_HZ);
    assert!(
        restart_s < 0.2,
        "streaming again {restart_s:.3} s after the reset"
    );
}
