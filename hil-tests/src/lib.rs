//! # groundenc-hil-tests: the firmware against simulated hardware
//!
//! [`VirtualRig`] runs the firmware's core in-process on a virtual clock, wired to the
//! simulated Noggin, MTi-30 and wheel of `groundenc-devices` and to a host UART of a given
//! baud rate, and collects what the host receives; [`drive`] drives it by a simulated drive
//! and localizes it live. The QEMU tests (`tests/qemu.rs`) run the real board image with the
//! same devices over sockets.

pub mod drive;
pub mod qemu;
pub mod scenarios;

use groundenc_devices::{
    synthetic_trace, EncoderStimulus, MtiEmulator, NogginEmulator, RadarBehaviour,
};
use groundenc_firmware::encoder::EncoderReading;
use groundenc_firmware::gpr::{Pulse, RadarPort};
use groundenc_firmware::sync::SensorSync;
use groundenc_link::clock::{BoardClock, Exchange};
use groundenc_link::{LinkDecoder, LinkEvent};
use groundenc_protocol::{
    encode_frame, BoardMessage, Configure, Deframer, Envelope, HostMessage, Ping, SequenceTracker,
    MAX_FRAME_LEN,
};
use groundenc_sim::sequence::Simulated;

/// Board clock of the virtual rig, Hz (the QEMU board's too).
pub const CLOCK_HZ: u32 = 25_000_000;

/// The firmware's core as the board powers on.
fn powered_on() -> SensorSync {
    SensorSync::new("virtual-rig", env!("CARGO_PKG_VERSION"), CLOCK_HZ)
        .expect("names fit")
        .with_pulse_trigger()
}

/// A UART with a transmit FIFO that moves bytes at its baud rate (8N1): each byte arrives
/// at the far end one byte time after the one before it (or after it was written).
struct VirtualUart {
    byte_ticks: u64,
    now: u64,
    // Written bytes with the tick each has fully arrived, in order.
    in_flight: std::collections::VecDeque<(u64, u8)>,
}

/// The transmit FIFO's depth, bytes.
const UART_FIFO: usize = 64;

impl VirtualUart {
    /// The bytes that have arrived by `now`, each with the tick it started to leave.
    fn arrived(&mut self, now: u64) -> Vec<(u64, u8)> {
        let n = self.in_flight.partition_point(|&(at, _)| at <= now);
        let byte_ticks = self.byte_ticks;
        self.in_flight
            .drain(..n)
            .map(|(at, b)| (at - byte_ticks, b))
            .collect()
    }

    /// Bytes written that have not left the FIFO yet (a byte leaves as it starts to go).
    fn queued(&self) -> usize {
        self.in_flight
            .iter()
            .filter(|&&(at, _)| at > self.now + self.byte_ticks)
            .count()
    }
}

impl embedded_io::ErrorType for VirtualUart {
    type Error = core::convert::Infallible;
}

impl embedded_io::Write for VirtualUart {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        let n = buf.len().min(UART_FIFO.saturating_sub(self.queued()));
        for &b in &buf[..n] {
            let after = self
                .in_flight
                .back()
                .map_or(self.now, |&(at, _)| at.max(self.now));
            self.in_flight.push_back((after + self.byte_ticks, b));
        }
        Ok(n)
    }
    fn flush(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}

impl embedded_io::WriteReady for VirtualUart {
    fn write_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(self.queued() < UART_FIFO)
    }
}

/// A radar's trigger input: counts the pulses it receives.
#[derive(Debug, Default)]
pub struct TriggerInput {
    /// Pulses received.
    pub pulses: u32,
}

impl Pulse for &mut TriggerInput {
    fn pulse(&mut self) -> Result<(), embedded_io::ErrorKind> {
        self.pulses += 1;
        Ok(())
    }
}

/// Ticks that `len` bytes take on a UART at `baud` (8N1).
pub(crate) fn transmission_ticks(len: usize, baud: u32) -> u64 {
    len as u64 * 10 * u64::from(CLOCK_HZ) / u64::from(baud)
}

/// Bytes on their way from a device, delivered at a tick.
struct InFlight {
    at_tick: u64,
    bytes: Vec<u8>,
}

/// What the radar records when asked at a time: `(trace index, request s)` → the time its
/// trace is ready (s) and its samples.
type TraceSource<'w> = Box<dyn FnMut(u32, f64) -> (f64, Vec<i16>) + 'w>;

/// The firmware core with simulated peripherals, on a virtual clock.
pub struct VirtualRig<'w> {
    /// The firmware's core.
    pub sync: SensorSync,
    /// The radar.
    pub radar: NogginEmulator,
    /// The radar's trigger input, for `TriggerOutput::Pulse`.
    pub trigger_input: TriggerInput,
    /// The IMU.
    pub imu: MtiEmulator,
    /// The wheel.
    pub wheel: EncoderStimulus,
    traces: TraceSource<'w>,
    host_uart: VirtualUart,
    gpr_baud: u32,
    imu_baud: u32,
    in_flight: Option<InFlight>,
    imu_in_flight: std::collections::VecDeque<InFlight>,
    now: u64,
    // When the board last powered on, and the wheel's count then: its clock and its
    // encoder timer count from there.
    boot_tick: u64,
    boot_count: i64,
    deframer: Box<Deframer>,
    next_command_seq: u32,
    /// Everything the host received, in order.
    pub received: Vec<Envelope<BoardMessage>>,
    /// For each of `received`, the tick the first byte of its frame left the board.
    pub frame_start_ticks: Vec<u64>,
    // The tick the frame now arriving began to leave, once its first byte has.
    frame_started: Option<u64>,
    /// Sequence accounting of what the host received.
    pub sequences: SequenceTracker,
    /// Frames that arrived damaged (none expected: the virtual link is clean).
    pub damaged_frames: u64,
    // The host link's bytes not yet taken by `take_wire`.
    wire: Vec<u8>,
}

impl VirtualRig<'static> {
    /// A rig whose host link runs at `host_baud`, radar as `behaviour` (synthetic traces
    /// at once), a level IMU turning slowly, and the wheel on a speed `profile`.
    pub fn new(host_baud: u32, behaviour: RadarBehaviour, profile: Vec<(f64, f64)>) -> Self {
        let config = Configure::default();
        let wheel = EncoderStimulus::new(
            config.encoder_ppr,
            f64::from(config.wheel_circumference_m),
            profile,
        );
        let traces = Box::new(|index, request_s| (request_s, synthetic_trace(201, index)));
        VirtualRig::with_devices(host_baud, behaviour, traces, MtiEmulator::new(200), wheel)
    }
}

impl<'w> VirtualRig<'w> {
    /// A rig in a simulated world: the radar answers with the forward model's trace where
    /// the antenna truly is a latency after each request, the IMU sends what the simulated
    /// MTi-30 measured, and the wheel turns as the simulated encoder counted.
    pub fn driving(host_baud: u32, world: &'w Simulated) -> Self {
        let imu = MtiEmulator::replaying(world.sequence.imu.clone());
        let mut radar = world.radar();
        let traces = Box::new(move |_, request_s| radar.trace(request_s));
        VirtualRig::with_devices(
            host_baud,
            RadarBehaviour::Normal,
            traces,
            imu,
            wheel_of(world),
        )
    }

    fn with_devices(
        host_baud: u32,
        behaviour: RadarBehaviour,
        traces: TraceSource<'w>,
        imu: MtiEmulator,
        wheel: EncoderStimulus,
    ) -> Self {
        let sync = powered_on();
        let config = sync.config().clone();
        Self {
            radar: NogginEmulator::new(usize::from(config.gpr_points), behaviour),
            trigger_input: TriggerInput::default(),
            imu,
            wheel,
            traces,
            host_uart: VirtualUart {
                byte_ticks: transmission_ticks(1, host_baud),
                now: 0,
                in_flight: std::collections::VecDeque::new(),
            },
            gpr_baud: config.gpr_baud,
            imu_baud: config.imu_baud,
            sync,
            in_flight: None,
            imu_in_flight: std::collections::VecDeque::new(),
            now: 0,
            boot_tick: 0,
            boot_count: 0,
            deframer: Box::new(Deframer::new()),
            next_command_seq: 0,
            received: Vec::new(),
            frame_start_ticks: Vec::new(),
            frame_started: None,
            sequences: SequenceTracker::new(),
            damaged_frames: 0,
            wire: Vec::new(),
        }
    }

    /// Sends a host command; returns its sequence number.
    pub fn command(&mut self, message: HostMessage) -> u32 {
        let seq = self.next_command_seq;
        self.next_command_seq += 1;
        let mut wire = [0u8; MAX_FRAME_LEN];
        let n = encode_frame(&Envelope { seq, message }, &mut wire).expect("commands fit");
        self.host_bytes(&wire[..n]);
        seq
    }

    /// Bytes from the host's side of the link, arriving now.
    pub fn host_bytes(&mut self, bytes: &[u8]) {
        self.sync.on_host_bytes(bytes, self.board_tick(self.now));
    }

    /// The board resets now (a watchdog, a brown-out): its core starts again as at power-on
    /// (its clock and encoder timer from zero, a `Hello`, waiting to be configured), and
    /// what its host UART had not sent yet is lost.
    pub fn reboot(&mut self) {
        self.sync = powered_on();
        self.boot_tick = self.now;
        self.boot_count = self.wheel.count(self.time_s());
        self.host_uart.in_flight.clear();
    }

    /// A tick of the rig's clock on the board's, which starts at power-on.
    fn board_tick(&self, tick: u64) -> u64 {
        tick.saturating_sub(self.boot_tick)
    }

    /// The bytes the board sent the host since the last call, as on the wire.
    pub fn take_wire(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.wire)
    }

    /// Seconds of virtual time so far.
    pub fn time_s(&self) -> f64 {
        self.now as f64 / f64::from(CLOCK_HZ)
    }

    /// Runs the main loop in steps of `step_us` until `until_s`.
    pub fn run_until(&mut self, until_s: f64, step_us: u64) {
        let step = step_us * u64::from(CLOCK_HZ) / 1_000_000;
        let end = (until_s * f64::from(CLOCK_HZ)) as u64;
        while self.now < end {
            self.now += step;
            let t = self.time_s();
            // Each IMU message arrives whole once its last byte is in, stamped with that time.
            for (sent_s, bytes) in self.imu.messages_until(t) {
                let sent = (sent_s * f64::from(CLOCK_HZ)) as u64;
                let at_tick = sent + transmission_ticks(bytes.len(), self.imu_baud);
                self.imu_in_flight.push_back(InFlight { at_tick, bytes });
            }
            while self
                .imu_in_flight
                .front()
                .is_some_and(|m| m.at_tick <= self.now)
            {
                if let Some(m) = self.imu_in_flight.pop_front() {
                    self.sync.on_imu_bytes(&m.bytes, self.board_tick(m.at_tick));
                }
            }
            if self
                .in_flight
                .as_ref()
                .is_some_and(|f| f.at_tick <= self.now)
            {
                if let Some(reply) = self.in_flight.take() {
                    self.sync
                        .on_gpr_bytes(&reply.bytes, self.board_tick(self.now));
                }
            }
            let board_now = self.board_tick(self.now);
            let encoder = EncoderReading {
                count: self.wheel.count(t) - self.boot_count,
                last_edge_tick: board_now,
                illegal_transitions: 0,
            };
            self.host_uart.now = self.now;
            let mut port = RadarPort {
                serial: Vec::new(),
                pulse: &mut self.trigger_input,
            };
            self.sync
                .poll(board_now, encoder, &mut port, &mut self.host_uart)
                .expect("virtual ports never fail");
            let gpr_port = port.serial;
            if !gpr_port.is_empty() {
                let (traces, mut ready_s) = (&mut self.traces, t);
                let reply = self.radar.receive(&gpr_port, |i| {
                    let (ready, samples) = traces(i, t);
                    ready_s = ready;
                    samples
                });
                if !reply.is_empty() {
                    // The reply arrives once the trace is taken, after its transmission
                    // time at the radar's baud.
                    let ready = ((ready_s * f64::from(CLOCK_HZ)) as u64).max(self.now);
                    let at_tick = ready + transmission_ticks(reply.len(), self.gpr_baud);
                    self.in_flight = Some(InFlight {
                        at_tick,
                        bytes: reply,
                    });
                }
            }
            self.take_host_bytes();
        }
    }

    fn take_host_bytes(&mut self) {
        let bytes = self.host_uart.arrived(self.now);
        self.wire.extend(bytes.iter().map(|&(_, b)| b));
        // A byte at a time, to know when each frame's first byte went out.
        for (left_at, byte) in bytes {
            let started = *self.frame_started.get_or_insert(left_at);
            let (event, _) = self.deframer.feed(&[byte]);
            if event.is_some() {
                self.frame_started = None;
            }
            match event {
                None => {}
                Some(Err(_)) => self.damaged_frames += 1,
                Some(Ok(frame)) => {
                    for m in frame.messages::<Envelope<BoardMessage>>() {
                        match m {
                            Ok(envelope) => {
                                if matches!(envelope.message, BoardMessage::Hello(_)) {
                                    self.sequences.reset();
                                }
                                self.sequences
                                    .observe(envelope.message.stream(), envelope.seq);
                                self.received.push(envelope);
                                self.frame_start_ticks.push(started);
                            }
                            Err(_) => self.damaged_frames += 1,
                        }
                    }
                }
            }
        }
    }

    /// The received messages of one kind, picked by `pick`.
    pub fn messages<'a, T: 'a>(
        &'a self,
        pick: impl Fn(&'a BoardMessage) -> Option<&'a T> + 'a,
    ) -> impl Iterator<Item = &'a T> + 'a {
        self.received.iter().filter_map(move |e| pick(&e.message))
    }
}

/// The wheel as the simulated encoder counted on `world`'s drive, on the board's default
/// wheel geometry.
pub(crate) fn wheel_of(world: &Simulated) -> EncoderStimulus {
    let config = Configure::default();
    let odometry = world.sequence.odometry.iter();
    EncoderStimulus::following(
        config.encoder_ppr,
        f64::from(config.wheel_circumference_m),
        odometry.map(|o| (o.time_s, o.distance_m)).collect(),
    )
}

/// The host's clock is the rig's, this far ahead of the board's zero.
const HOST_AHEAD_NS: u64 = 7_250_000_000;

/// The host's estimate of the board's clock after a minute of pings.
#[derive(Debug, Clone, Copy)]
pub struct ClockAfterAMinute {
    /// The estimate less the virtual rig's truth, µs (infinite with no estimate).
    pub error_us: f64,
    /// Exchanges the estimate was fitted through.
    pub exchanges_fitted: usize,
}

/// The host's estimate of the board's clock after a minute of pings among the nominal
/// traffic, each reply stamped by the firmware as its frame leaves and read by the host's
/// own decoder, against the virtual rig's truth.
pub fn board_clock_after_a_minute() -> ClockAfterAMinute {
    let mut rig = VirtualRig::new(921_600, RadarBehaviour::Normal, vec![(0.0, 0.4)]);
    rig.command(HostMessage::Configure(Configure::default()));
    rig.command(HostMessage::Start);
    let host_ns = |rig: &VirtualRig| (rig.time_s() * 1e9) as u64 + HOST_AHEAD_NS;
    let mut decoder = LinkDecoder::new();
    let mut clock = BoardClock::new(f64::from(CLOCK_HZ));
    let mut next_ping_s = 0.1;
    while rig.time_s() < 60.0 {
        if rig.time_s() >= next_ping_s {
            let ping = Ping {
                host_send_ns: host_ns(&rig),
            };
            rig.command(HostMessage::Ping(ping));
            next_ping_s += 0.1;
        }
        rig.run_until(rig.time_s() + 20e-6, 20);
        decoder.feed(&rig.take_wire());
        while let Some(event) = decoder.next_event() {
            if let Ok(LinkEvent::Message(envelope, _)) = event {
                if let BoardMessage::TimeSync(reply) = envelope.message {
                    let frame = decoder.last_frame_len();
                    let exchange = Exchange::new(&reply, host_ns(&rig), frame, 921_600);
                    // A refused exchange is counted by the clock and changes nothing.
                    let _ = clock.observe(exchange);
                }
            }
        }
    }
    let tick = (rig.time_s() * f64::from(CLOCK_HZ)) as u64;
    let truth_ns = tick as f64 / f64::from(CLOCK_HZ) * 1e9 + HOST_AHEAD_NS as f64;
    ClockAfterAMinute {
        // No estimate (no ping answered) is an infinite error.
        error_us: clock
            .host_ns(tick)
            .map_or(f64::INFINITY, |ns| (ns - truth_ns) / 1e3),
        exchanges_fitted: clock.estimate().map_or(0, |e| e.exchanges_fitted),
    }
}
