//! The board image in QEMU (mps2-an386) on the simulated rig: its four UARTs on sockets,
//! the simulated Noggin, MTi-30 and wheel on three of them, driven by a simulated drive on
//! the board's time, and its host link handed to the host through a pseudo-terminal that the
//! host opens with tokio-serial by its path, as a USB serial adapter's, with faults done
//! on the way.
//!
//! Pacing: QEMU runs with `-icount`, so its clock (the board's timers) counts the
//! instructions the board executed, and the board writes that clock on its stimulus UART
//! every millisecond ([`BoardTime`]). The devices keep the drive's time by it, not by the
//! host's clock: a loaded host slows the board and its devices down together, where it
//! used to leave the devices' bytes queued on QEMU's sockets while the board's clock ran on
//! with the host's. What still depends on the host is how long QEMU takes to hand over a
//! byte once sent, a few of the board's milliseconds (docs/firmware.md).

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use groundenc_devices::{stimulus, EncoderStimulus, MtiEmulator, NogginEmulator, RadarBehaviour};
use groundenc_link::SerialConnector;
use groundenc_localizer::live::{localize_live, LiveConfig, LiveError, LiveRun};
use groundenc_localizer::Method;
use groundenc_protocol::{
    Ack, BoardMessage, Deframer, Envelope, HostMessage, SequenceTracker, Stream,
};
use groundenc_sim::sequence::{Radar, Simulated};
use tokio::io::{AsyncReadExt, AsyncWriteExt, ReadHalf, WriteHalf};
use tokio::net::unix::OwnedWriteHalf;
use tokio::net::{UnixListener, UnixStream};
use tokio_serial::SerialStream;

use crate::drive::{configure, Fault};
use crate::{transmission_ticks, wheel_of};

/// Why a QEMU run could not be made.
#[derive(Debug, thiserror::Error)]
pub enum QemuError {
    /// `qemu-system-arm` would not start.
    #[error("cannot run qemu-system-arm (cargo xtask setup installs it)")]
    Spawn(#[source] std::io::Error),
    /// QEMU did not connect a UART's socket.
    #[error("QEMU did not connect UART {0} within 20 s")]
    NoUart(usize),
    /// A socket, the scratch folder or a device's port failed.
    #[error("the rig's I/O: {0}")]
    Io(#[from] std::io::Error),
    /// The pseudo-terminal for the host link could not be made.
    #[error("the host link's pseudo-terminal: {0}")]
    Pty(#[from] tokio_serial::Error),
    /// The host could not localize live.
    #[error(transparent)]
    Live(#[from] LiveError),
    /// QEMU ended before the host had finished.
    #[error("the board's QEMU exited during the drive")]
    BoardExited,
    /// The board wrote no clock line for a while: it hangs, or its stimulus UART does.
    #[error("the board's clock lines stopped for {} s", CLOCK_SILENCE.as_secs())]
    BoardClockStopped,
    /// The rig's thread ended before it said where the host link is.
    #[error("the rig stopped before the host link was up")]
    NoHostLink,
}

/// The board's four UARTs, as QEMU connected them.
pub struct Uarts {
    /// UART0: the host link.
    pub host: UnixStream,
    /// UART1: the Noggin.
    pub gpr: UnixStream,
    /// UART2: the MTi-30.
    pub imu: UnixStream,
    /// UART3: the encoder stimulus.
    pub stimulus: UnixStream,
}

/// The board's machine, with no display and no monitor, as QEMU's arguments.
const HEADLESS_AN386: &str = "-machine mps2-an386 -display none -monitor none";

/// QEMU's clock counts instructions, 8 ns each (a 125 MHz board at an instruction a cycle):
/// the board's time is then what it executed, whatever the host's speed. This machine runs
/// the board at about 35 M instructions a second so counted, a third of its real time.
const ICOUNT: &str = "shift=3,align=off,sleep=off";

/// QEMU running the board image `elf`, its UARTs on sockets in `dir` (killed when dropped).
pub async fn boot(elf: &Path, dir: &Path) -> Result<(tokio::process::Child, Uarts), QemuError> {
    let paths: Vec<PathBuf> = (0..4).map(|i| dir.join(format!("uart{i}.sock"))).collect();
    let listeners = paths
        .iter()
        .map(UnixListener::bind)
        .collect::<Result<Vec<_>, _>>()?;
    let mut qemu = tokio::process::Command::new("qemu-system-arm");
    qemu.args(HEADLESS_AN386.split(' '))
        .args(["-semihosting-config", "enable=on,target=native"])
        .args(["-icount", ICOUNT])
        .arg("-kernel")
        .arg(elf)
        .kill_on_drop(true);
    for (i, p) in paths.iter().enumerate() {
        qemu.arg("-chardev")
            .arg(format!("socket,id=u{i},path={}", p.display()))
            .arg("-serial")
            .arg(format!("chardev:u{i}"));
    }
    let child = qemu.spawn().map_err(QemuError::Spawn)?;
    let mut streams = VecDeque::new();
    for (i, l) in listeners.iter().enumerate() {
        let accepted = tokio::time::timeout(Duration::from_secs(20), l.accept()).await;
        streams.push_back(accepted.map_err(|_| QemuError::NoUart(i))??.0);
    }
    let mut next = || streams.pop_front().expect("four UARTs");
    let uarts = Uarts {
        host: next(),
        gpr: next(),
        imu: next(),
        stimulus: next(),
    };
    Ok((child, uarts))
}

/// A simulated drive localized live through the board image in QEMU.
pub struct QemuDrive {
    /// What the host localized, on the board's time.
    pub live: LiveRun,
    /// What the link carried.
    pub wire: WireCounts,
    /// The board's time at the drive's start, s: a pose's drive time is its time less this.
    pub drive_zero_s: f64,
}

/// What the board sent on the host link and what the host read of it, counted from the
/// host's first command to the Ack of its last Stop.
#[derive(Debug, Clone, Default)]
pub struct WireCounts {
    /// The board's messages as it sent them, per stream: the gaps are what it dropped
    /// before they reached the link.
    pub sent: SequenceTracker,
    /// Frames that reached the host intact (after the faults), read from its port.
    pub intact_frames: u64,
    /// For each IMU sample before any reset, how much later than the earliest the board
    /// stamped it against the drive's time, s: what QEMU's and the host's delays did.
    pub imu_lateness_s: Vec<f64>,
    /// The CPU time QEMU took over the run, both its threads, s.
    pub qemu_cpu_s: f64,
    /// The host's time from the host's Start to its finish, s: the board's time runs at
    /// the pace QEMU executes the board.
    pub host_s: f64,
}

/// The host link's baud rate, as a USB adapter's port is opened.
const HOST_BAUD: u32 = 921_600;

/// The drive in `world` through the board image `elf` in QEMU, localized live by `method`
/// from a pseudo-terminal as `groundenc live` does from a serial port, with `faults` done
/// at their times into the drive; the host stops at the end of the drive.
pub fn live_through_qemu(
    elf: &Path,
    world: &Simulated,
    method: Method<'_>,
    faults: &[(f64, Fault)],
) -> Result<QemuDrive, QemuError> {
    let dir = std::env::temp_dir().join(format!("groundenc-qemu-drive-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let (port_tx, port_rx) = std::sync::mpsc::channel();
    let (over_tx, over_rx) = tokio::sync::oneshot::channel();
    let (finished_tx, finished_rx) = tokio::sync::oneshot::channel();
    let outcome = std::thread::scope(|scope| {
        let rig = scope.spawn(|| {
            let devices = Devices::new(world, faults);
            current_thread().block_on(devices.run(elf, &dir, port_tx, over_tx, finished_rx))
        });
        let Ok(path) = port_rx.recv() else {
            return Err(rig
                .join()
                .expect("the rig's thread")
                .err()
                .unwrap_or(QemuError::NoHostLink));
        };
        let connector = SerialConnector {
            path: path.display().to_string(),
            baud: HOST_BAUD,
        };
        let config = LiveConfig {
            configure: configure(),
            ..LiveConfig::default()
        };
        let over = async {
            let _ = over_rx.await;
        };
        let live =
            current_thread().block_on(localize_live(connector, method, &config, over, |_| {}));
        let _ = finished_tx.send(());
        let (wire, drive_zero_s) = rig.join().expect("the rig's thread")?;
        Ok(QemuDrive {
            live: live?,
            wire,
            drive_zero_s,
        })
    });
    std::fs::remove_dir_all(&dir).ok();
    outcome
}

/// The user and system CPU time of process `pid` so far, s (Linux's /proc; NaN elsewhere).
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // The fields after the command's closing parenthesis; utime and stime are 12 and 13.
    let fields: Vec<&str> = stat
        .rsplit(')')
        .next()
        .unwrap_or("")
        .split_whitespace()
        .collect();
    let ticks = |i: usize| fields.get(i).and_then(|f| f.parse::<f64>().ok());
    match (ticks(11), ticks(12)) {
        // The kernel's USER_HZ, 100 on every Linux target.
        (Some(user), Some(system)) => (user + system) / 100.0,
        _ => f64::NAN,
    }
}

fn current_thread() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("a tokio runtime")
}

/// The host's end of the board's link: a pseudo-terminal the host finds at a fixed path (a
/// symlink, as udev names a USB adapter in /dev/serial/by-id), made anew when plugged in.
struct HostPort {
    path: PathBuf,
    pty: Option<Pty>,
    // Until the host has written on a port just plugged in, the board's bytes are not
    // handed over: the host opening the port later could flush them unread.
    host_seen: bool,
}

/// A pseudo-terminal's master, and its slave held open so that the master reads no hang-up
/// while the host has its own end closed (and to ask how much the host has yet to read).
struct Pty {
    rx: ReadHalf<SerialStream>,
    tx: WriteHalf<SerialStream>,
    slave: SerialStream,
    // Bytes written that the host may not have read yet, oldest first.
    unread: Vec<u8>,
}

impl HostPort {
    /// A port plugged in at `path`.
    fn plug_in(path: PathBuf) -> Result<Self, QemuError> {
        let mut port = Self {
            path,
            pty: None,
            host_seen: false,
        };
        port.replug()?;
        Ok(port)
    }

    /// Plugged in again: a new pseudo-terminal, the path pointed at it.
    fn replug(&mut self) -> Result<(), QemuError> {
        let (master, slave) = SerialStream::pair()?;
        let slave_path = tokio_serial::SerialPort::name(&slave).ok_or(QemuError::NoHostLink)?;
        let link = self.path.with_extension("new");
        std::os::unix::fs::symlink(slave_path, &link)?;
        std::fs::rename(&link, &self.path)?;
        let (rx, tx) = tokio::io::split(master);
        self.pty = Some(Pty {
            rx,
            tx,
            slave,
            unread: Vec::new(),
        });
        self.host_seen = false;
        Ok(())
    }

    /// Unplugged: the host's end reads a hang-up (what it had not read yet is lost in the
    /// cable), and the path is gone.
    fn unplug(&mut self) {
        self.pty = None;
        let _ = std::fs::remove_file(&self.path);
    }

    /// The host's next bytes; pending while unplugged.
    async fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        match &mut self.pty {
            Some(p) => p.rx.read(buf).await,
            None => std::future::pending().await,
        }
    }

    /// Hands the board's bytes to the host, if it is there to take them.
    async fn write(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        match &mut self.pty {
            Some(p) if self.host_seen => {
                p.unread.extend_from_slice(bytes);
                p.tx.write_all(bytes).await
            }
            _ => Ok(()),
        }
    }

    /// The bytes the host has read since the last call (its port's input queue says how
    /// many it has not).
    fn read_by_host(&mut self) -> Vec<u8> {
        let Some(p) = &mut self.pty else {
            return Vec::new();
        };
        let queued = tokio_serial::SerialPort::bytes_to_read(&p.slave).unwrap_or(0) as usize;
        let read = p.unread.len().saturating_sub(queued);
        p.unread.drain(..read).collect()
    }
}

/// Counts the frames and messages of the board's byte stream (as the host's decoder does,
/// a Hello starting the streams' numbers again) up to the frame with the Ack of a command.
#[derive(Default)]
struct Tally {
    deframer: Box<Deframer>,
    frames: u64,
    sequences: SequenceTracker,
    until_ack_of: Option<u32>,
    done: bool,
    // The board's time less the IMU's own (its SampleTimeFine is the drive's time), s, per
    // sample: the least is when the drive started on the board's clock, and each one's
    // excess over it is how late the board stamped that sample.
    imu_offsets_s: Vec<f64>,
    // Set once the board has reset: its clock started again.
    offset_frozen: bool,
}

impl Tally {
    /// The board's time at the drive's start, s, and how late after it each IMU sample of
    /// the first boot was stamped, s.
    fn drive_zero_and_lateness_s(&self) -> (f64, Vec<f64>) {
        let zero_s = self
            .imu_offsets_s
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        let late_s = self.imu_offsets_s.iter().map(|o| o - zero_s).collect();
        (if zero_s.is_finite() { zero_s } else { 0.0 }, late_s)
    }

    /// Takes the board's bytes; returns those it counted (all, unless the Ack came).
    fn feed<'b>(&mut self, bytes: &'b [u8], clock_hz: f64) -> &'b [u8] {
        let mut rest = bytes;
        while !rest.is_empty() && !self.done {
            let (event, remaining) = self.deframer.feed(rest);
            rest = remaining;
            let Some(Ok(frame)) = event else { continue };
            self.frames += 1;
            for envelope in frame.messages::<Envelope<BoardMessage>>().flatten() {
                let stream = envelope.message.stream();
                if stream == Stream::Hello {
                    self.sequences.reset();
                }
                self.sequences.observe(stream, envelope.seq);
                match envelope.message {
                    BoardMessage::Ack(Ack { command_seq }) => {
                        self.done |= Some(command_seq) == self.until_ack_of;
                    }
                    BoardMessage::ImuSample(s) if !self.offset_frozen => {
                        if let Some(device) = s.device_time {
                            let offset = s.tick as f64 / clock_hz - f64::from(device) / 1e4;
                            self.imu_offsets_s.push(offset);
                        }
                    }
                    _ => {}
                }
            }
        }
        &bytes[..bytes.len() - rest.len()]
    }
}

/// How long the board may write no clock line, on the host's clock, before the run is given
/// up: it takes well under a second even with both cores busy.
const CLOCK_SILENCE: Duration = Duration::from_secs(10);

/// The bytes read from one of the board's sockets: none is QEMU gone.
fn from_board_socket(read: std::io::Result<usize>) -> Result<usize, QemuError> {
    match read? {
        0 => Err(QemuError::BoardExited),
        n => Ok(n),
    }
}

/// The board's time, from the clock lines it writes on the stimulus UART, made continuous
/// across its resets (its clock starts from zero again at each): the devices' clock.
#[derive(Debug, Default)]
pub struct BoardTime {
    lines: stimulus::ClockLines,
    // The board's time at its last power-on, and at its last line, s.
    boot_s: f64,
    now_s: f64,
}

impl BoardTime {
    /// The board's time at its last clock line, s (0 before the first).
    pub fn now_s(&self) -> f64 {
        self.now_s
    }

    /// Takes the board's bytes on the stimulus UART; true if they completed a clock line.
    pub fn feed(&mut self, bytes: &[u8]) -> bool {
        let Some(tick) = self.lines.feed(bytes) else {
            return false;
        };
        let since_boot_s = tick as f64 / CLOCK_HZ;
        if self.boot_s + since_boot_s < self.now_s {
            // A clock gone back has started again: at the last time it told, near enough
            // (its lines come a millisecond apart, so the new boot's first is well below
            // the old boot's last).
            self.boot_s = self.now_s;
        }
        self.now_s = self.boot_s + since_boot_s;
        true
    }
}

/// The simulated devices on the board's UARTs and the host link between the board and the
/// host, all on one thread and paced by the board's clock.
struct Devices<'w> {
    world: &'w Simulated,
    imu: MtiEmulator,
    wheel: EncoderStimulus,
    noggin: NogginEmulator,
    gpr_baud: u32,
    radar: Radar<'w>,
    // Replies the radar has yet to send, with the drive time each has arrived by.
    replies: VecDeque<(f64, Vec<u8>)>,
    // The wheel's count at the board's last power-on, the last count sent, and when the
    // next may go.
    boot_count: i64,
    sent_count: i64,
    next_count_s: f64,
    faults: &'w [(f64, Fault)],
    replug_at_s: Option<f64>,
    board: BoardTime,
    // The board's time when the host started it, s.
    drive_zero_s: Option<f64>,
    // The host's clock then.
    host_started_at: Option<Instant>,
    drive_over: bool,
    // What the board sent, what was written to the host's port after the faults, and
    // what the host read of that.
    sent: Tally,
    written: Tally,
    read: Tally,
    // The board's bytes since the last round, and the host's commands' frames.
    outgoing: Vec<u8>,
    commands: Box<Deframer>,
}

/// Time between the wheel's count records, s: under 0.6 cm of travel at cart speeds, finer
/// than the 2 cm trace spacing, and a fifth of the stimulus UART's traffic at one a round
/// (QEMU hands its UARTs a byte per turn of its I/O loop, which is what the host's cores
/// spend most on).
const COUNT_PERIOD_S: f64 = 0.005;

/// The board's clock, Hz.
const CLOCK_HZ: f64 = crate::CLOCK_HZ as f64;

impl<'w> Devices<'w> {
    fn new(world: &'w Simulated, faults: &'w [(f64, Fault)]) -> Self {
        let config = configure();
        Self {
            world,
            imu: MtiEmulator::replaying(world.sequence.imu.clone()),
            wheel: wheel_of(world),
            noggin: NogginEmulator::new(usize::from(config.gpr_points), RadarBehaviour::Normal),
            gpr_baud: config.gpr_baud,
            radar: world.radar(),
            replies: VecDeque::new(),
            boot_count: 0,
            sent_count: 0,
            next_count_s: 0.0,
            faults,
            replug_at_s: None,
            board: BoardTime::default(),
            drive_zero_s: None,
            host_started_at: None,
            drive_over: false,
            sent: Tally::default(),
            written: Tally::default(),
            read: Tally::default(),
            outgoing: Vec::new(),
            commands: Box::new(Deframer::new()),
        }
    }

    /// Seconds into the drive, on the board's clock: it starts when the host starts the
    /// board.
    fn drive_s(&self) -> f64 {
        self.drive_zero_s.map_or(0.0, |z| self.board.now_s - z)
    }

    /// Boots the board, plugs its host link in (its path sent on `port`), and serves it
    /// until the host has `finished`; `over` is told when the drive is.
    async fn run(
        mut self,
        elf: &Path,
        dir: &Path,
        port: std::sync::mpsc::Sender<PathBuf>,
        over: tokio::sync::oneshot::Sender<()>,
        mut finished: tokio::sync::oneshot::Receiver<()>,
    ) -> Result<(WireCounts, f64), QemuError> {
        let (mut qemu, uarts) = boot(elf, dir).await?;
        let mut host = HostPort::plug_in(dir.join("ttyBOARD"))?;
        let _ = port.send(host.path.clone());
        let (mut board_rx, mut board_tx) = uarts.host.into_split();
        let (mut gpr_rx, mut gpr_tx) = uarts.gpr.into_split();
        let (mut stim_rx, mut stim) = uarts.stimulus.into_split();
        let mut imu = uarts.imu;
        let mut over = Some(over);
        let (mut from_board, mut from_host) = ([0; 4096], [0; 4096]);
        // Read whole: after a stall, the round runs on the latest of the lines queued.
        let (mut from_radar, mut from_stim) = ([0; 256], [0; 4096]);
        let mut last_clock_line = tokio::time::Instant::now();
        loop {
            tokio::select! {
                // A round each time the board's clock has moved on.
                n = stim_rx.read(&mut from_stim) => {
                    if !self.board.feed(&from_stim[..from_board_socket(n)?]) {
                        continue;
                    }
                    last_clock_line = tokio::time::Instant::now();
                    self.round(&mut host, &mut imu, &mut stim, &mut gpr_tx).await?;
                    if self.drive_over {
                        if let Some(over) = over.take() {
                            let _ = over.send(());
                        }
                    }
                }
                n = board_rx.read(&mut from_board) => {
                    self.outgoing.extend_from_slice(&from_board[..from_board_socket(n)?]);
                }
                n = host.read(&mut from_host) => match n {
                    // The host hung up: what it sent is delivered, the port stays.
                    Ok(0) | Err(_) => host.host_seen = false,
                    Ok(n) => {
                        host.host_seen = true;
                        self.commands(&from_host[..n]);
                        board_tx.write_all(&from_host[..n]).await?;
                    }
                },
                n = gpr_rx.read(&mut from_radar) => {
                    self.radar_request(&from_radar[..from_board_socket(n)?]);
                }
                _ = tokio::time::sleep_until(last_clock_line + CLOCK_SILENCE) => {
                    return Err(QemuError::BoardClockStopped);
                }
                _ = &mut finished => break,
            }
        }
        let qemu_cpu_s = qemu.id().map_or(f64::NAN, cpu_s);
        let host_s = self
            .host_started_at
            .map_or(f64::NAN, |s| s.elapsed().as_secs_f64());
        stim.write_all(stimulus::QUIT).await?;
        // The board exits once it has sent what it holds; a board that does not is killed.
        let _ = tokio::time::timeout(Duration::from_secs(10), qemu.wait()).await;
        self.read.feed(&host.read_by_host(), CLOCK_HZ);
        let (drive_zero_s, imu_lateness_s) = self.sent.drive_zero_and_lateness_s();
        let wire = WireCounts {
            sent: self.sent.sequences,
            intact_frames: self.read.frames,
            imu_lateness_s,
            qemu_cpu_s,
            host_s,
        };
        Ok((wire, drive_zero_s))
    }

    /// The host's commands to the board: a Start starts the drive, a Stop after it ends
    /// the counting at its Ack.
    fn commands(&mut self, bytes: &[u8]) {
        let mut rest = bytes;
        while !rest.is_empty() {
            let (event, remaining) = self.commands.feed(rest);
            rest = remaining;
            let Some(Ok(frame)) = event else { continue };
            for command in frame.messages::<Envelope<HostMessage>>().flatten() {
                match command.message {
                    HostMessage::Start if self.drive_zero_s.is_none() => {
                        self.drive_zero_s = Some(self.board.now_s);
                        self.host_started_at = Some(Instant::now());
                    }
                    // The first Stop's: the host may send it again, unanswered, and takes the
                    // first Ack that comes.
                    HostMessage::Stop if self.drive_over && self.sent.until_ack_of.is_none() => {
                        self.sent.until_ack_of = Some(command.seq);
                        self.written.until_ack_of = Some(command.seq);
                    }
                    _ => {}
                }
            }
        }
    }

    /// The radar takes the board's bytes; each trace's reply is sent once the radar has
    /// sampled it and its bytes have crossed the radar's line.
    fn radar_request(&mut self, bytes: &[u8]) {
        let t = self.drive_s();
        let (radar, mut ready_s) = (&mut self.radar, t);
        let reply = self.noggin.receive(bytes, |_| {
            let (sampled_s, samples) = radar.trace(t);
            ready_s = sampled_s;
            samples
        });
        if !reply.is_empty() {
            let line_s = transmission_ticks(reply.len(), self.gpr_baud) as f64 / CLOCK_HZ;
            self.replies.push_back((ready_s.max(t) + line_s, reply));
        }
    }

    /// A round: the IMU's and the wheel's news to the board, the radar's replies that are
    /// due, the faults that are due, and the board's bytes to the host.
    async fn round(
        &mut self,
        host: &mut HostPort,
        imu: &mut UnixStream,
        stim: &mut OwnedWriteHalf,
        gpr: &mut OwnedWriteHalf,
    ) -> Result<(), QemuError> {
        let t = self.drive_s();
        if self.drive_zero_s.is_some() {
            let messages: Vec<u8> = self
                .imu
                .messages_until(t)
                .into_iter()
                .flat_map(|(_, m)| m)
                .collect();
            imu.write_all(&messages).await?;
            let count = self.wheel.count(t) - self.boot_count;
            if count != self.sent_count && t >= self.next_count_s {
                self.next_count_s = t + COUNT_PERIOD_S;
                stim.write_all(&stimulus::count_record(count)).await?;
                self.sent_count = count;
            }
            while self.replies.front().is_some_and(|(at_s, _)| *at_s <= t) {
                let (_, reply) = self.replies.pop_front().expect("a reply is due");
                gpr.write_all(&reply).await?;
            }
            self.drive_over |= t >= self.world.trajectory.duration_s() + 0.05;
        }
        let mut wire = std::mem::take(&mut self.outgoing);
        if host.host_seen || self.sent.frames > 0 {
            self.sent.feed(&wire, CLOCK_HZ);
        }
        self.read.feed(&host.read_by_host(), CLOCK_HZ);
        self.faults_due(t, &mut wire, host, stim).await?;
        if host.host_seen && !self.written.done {
            let written = self.written.feed(&wire, CLOCK_HZ).len();
            host.write(&wire[..written]).await?;
        }
        Ok(())
    }

    /// Does the faults due by drive time `t`: to the round's `wire`, to the board, to the
    /// host's port.
    async fn faults_due(
        &mut self,
        t: f64,
        wire: &mut Vec<u8>,
        host: &mut HostPort,
        stim: &mut OwnedWriteHalf,
    ) -> Result<(), QemuError> {
        if self.replug_at_s.is_some_and(|at_s| t >= at_s) {
            self.replug_at_s = None;
            host.replug()?;
        }
        while let Some(((at_s, fault), rest)) = self.faults.split_first() {
            // A fault to the bytes waits for a round with enough of them to damage.
            if t < *at_s || (matches!(fault, Fault::Wire(_)) && wire.len() < 16) {
                break;
            }
            match fault {
                Fault::Wire(damage) => damage(wire),
                Fault::Reboot => {
                    stim.write_all(stimulus::RESET).await?;
                    // The board's encoder timer counts from zero again.
                    self.boot_count = self.wheel.count(t);
                    self.sent_count = 0;
                    self.sent.offset_frozen = true;
                }
                Fault::Unplug { for_s } => {
                    host.unplug();
                    self.replug_at_s = Some(t + for_s);
                }
            }
            self.faults = rest;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use groundenc_protocol::{encode_frame, Hello, ImuSample, MAX_FRAME_LEN};

    fn frame(seq: u32, message: BoardMessage) -> Vec<u8> {
        let mut wire = [0u8; MAX_FRAME_LEN];
        let n = encode_frame(&Envelope { seq, message }, &mut wire).unwrap();
        wire[..n].to_vec()
    }

    fn imu(seq: u32, tick: u64, device_time: u32) -> Vec<u8> {
        let sample = ImuSample {
            tick,
            accel_mps2: [0.0; 3],
            gyro_radps: [0.0; 3],
            orientation_wxyz: None,
            device_time: Some(device_time),
            status: 0,
        };
        frame(seq, BoardMessage::ImuSample(sample))
    }

    #[test]
    fn the_boards_time_runs_on_through_a_reset() {
        let mut board = BoardTime::default();
        assert!(!board.feed(b"T2500"));
        assert!(board.feed(b"0000\nT50000000\n"));
        assert_eq!(board.now_s(), 2.0);
        // The board reset: its clock starts from zero again, the devices' clock goes on.
        assert!(board.feed(b"T25000\n"));
        assert!((board.now_s() - 2.001).abs() < 1e-12);
        assert!(board.feed(b"C7\nT50000\n"));
        assert!((board.now_s() - 2.002).abs() < 1e-12);
    }

    #[test]
    fn a_tally_counts_streams_as_the_host_does_and_stops_at_the_acks_frame() {
        let hello = Hello::for_this_build("qemu", "0", 25_000_000).unwrap();
        let mut wire = frame(0, BoardMessage::Hello(hello));
        // The drive started 2 s into the board's time; the sample 10 ms later came 1 ms late.
        wire.extend(imu(0, 50_000_000, 0));
        wire.extend(imu(2, 50_275_000, 100));
        wire.extend(frame(0, BoardMessage::Ack(Ack { command_seq: 7 })));
        let after = imu(3, 50_100_000, 200);
        wire.extend(&after);
        let mut tally = Tally {
            until_ack_of: Some(7),
            ..Tally::default()
        };
        let counted = tally.feed(&wire, CLOCK_HZ);
        assert_eq!(counted.len(), wire.len() - after.len());
        assert!(tally.done);
        assert_eq!(tally.frames, 4);
        let imu_counts = tally.sequences.counts(Stream::Imu);
        assert_eq!((imu_counts.received, imu_counts.lost), (2, 1));
        let (zero_s, late_s) = tally.drive_zero_and_lateness_s();
        assert!((zero_s - 2.0).abs() < 1e-9);
        assert!((late_s.iter().copied().fold(0.0, f64::max) - 0.001).abs() < 1e-9);
        // Once done, nothing more is taken.
        assert!(tally.feed(&after, CLOCK_HZ).is_empty());
    }
}
