//! The board's logic: host commands, encoder sampling, GPR triggering, IMU samples, stats.
//!
//! [`SensorSync`] owns no peripheral. The board calls it from its main loop with what the
//! peripherals delivered (bytes and ticks) and the ports to write to; interrupt handlers only
//! move bytes into queues, so nothing here runs in, or blocks, an interrupt.

use embedded_io::{Error as _, ErrorKind};
use groundenc_protocol::{
    Ack, BoardMessage, Configure, Deframer, EncoderSample, Envelope, GprTrace, Hello, HostMessage,
    ImuOutput, ImuSample, Nack, NackReason, Stats, TimeSync, TraceSamples, TriggerOutput,
};

use crate::encoder::{EncoderReading, WheelGeometry};
use crate::gpr::{NogginRadar, Pulse, RadarPort, TraceScheduler};
use crate::imu::{ImuReading, XbusParser};
use crate::increments::IncrementIntegrator;
use crate::outbox::{Outbox, Transmitter};

/// Longest host command frame the board accepts, decoded (a `Configure` is about 40 bytes).
pub const MAX_COMMAND_LEN: usize = 96;
/// How long a message may wait for the next frame: 10 ms.
pub const FLUSH_INTERVAL_NS: u64 = 10_000_000;

/// A port that could not be written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PortFault {
    /// The host link.
    Host(ErrorKind),
    /// The GPR's serial port.
    Gpr(ErrorKind),
}

/// The sensor-sync logic of one board.
pub struct SensorSync {
    hello: Hello,
    config: Configure,
    streaming: bool,
    wheel: WheelGeometry,
    scheduler: TraceScheduler,
    radar: NogginRadar,
    imu: XbusParser,
    // Some when `Configure` asks for increments instead of samples.
    imu_increments: Option<IncrementIntegrator>,
    commands: Deframer<MAX_COMMAND_LEN>,
    outbox: Outbox,
    tx: Transmitter,
    next_encoder_tick: u64,
    next_stats_tick: u64,
    last_encoder: EncoderReading,
    host_frame_errors: u32,
    uart_overruns: u32,
    // Whether the board wires a trigger pin, and the index of the next pulse.
    pulse_wired: bool,
    next_pulse_index: u32,
}

impl SensorSync {
    /// The board's logic, configured as the rig ([`Configure::default`]); queues a `Hello`.
    /// `None` when a name is longer than `Hello` allows.
    pub fn new(board: &str, firmware_version: &str, clock_hz: u32) -> Option<Self> {
        let hello = Hello::for_this_build(board, firmware_version, clock_hz)?;
        let config = Configure::default();
        let mut sync = Self {
            wheel: wheel_of(&config),
            scheduler: scheduler_of(&config, clock_hz),
            radar: radar_of(&config, clock_hz),
            imu: XbusParser::new(config.imu_baud, clock_hz),
            imu_increments: increments_of(&config, clock_hz),
            config,
            hello,
            streaming: false,
            commands: Deframer::new(),
            outbox: Outbox::new(),
            tx: Transmitter::new(),
            next_encoder_tick: 0,
            next_stats_tick: 0,
            last_encoder: EncoderReading::default(),
            host_frame_errors: 0,
            uart_overruns: 0,
            pulse_wired: false,
            next_pulse_index: 0,
        };
        sync.outbox
            .push_control(BoardMessage::Hello(sync.hello.clone()), 0);
        Some(sync)
    }

    /// Says that this board wires a radar trigger pin, so `Configure` may ask for pulses.
    pub fn with_pulse_trigger(mut self) -> Self {
        self.pulse_wired = true;
        self
    }

    /// The configuration in force.
    pub fn config(&self) -> &Configure {
        &self.config
    }

    /// True between `Start` and `Stop`.
    pub fn is_streaming(&self) -> bool {
        self.streaming
    }

    /// True when nothing waits to be sent and no frame is half-written.
    pub fn is_drained(&self) -> bool {
        self.outbox.is_empty() && self.tx.is_idle()
    }

    /// The wheel's geometry in force.
    pub fn wheel(&self) -> WheelGeometry {
        self.wheel
    }

    fn clock_hz(&self) -> u32 {
        self.hello.clock_hz
    }

    /// Takes bytes from the host link, completed at `now`, and answers the commands in them.
    pub fn on_host_bytes(&mut self, bytes: &[u8], now: u64) {
        let mut rest = bytes;
        while !rest.is_empty() {
            let (event, remaining) = self.commands.feed(rest);
            rest = remaining;
            // Commands are copied out of the frame, which borrows the deframer.
            let mut commands = heapless::Vec::<Option<Envelope<HostMessage>>, 4>::new();
            match event {
                None => {}
                Some(Err(_)) => {
                    let _ = commands.push(None);
                }
                Some(Ok(frame)) => {
                    for message in frame.messages::<Envelope<HostMessage>>() {
                        let bad = message.is_err();
                        if commands.push(message.ok()).is_err() || bad {
                            break;
                        }
                    }
                }
            }
            for command in commands {
                match command {
                    Some(Envelope { seq, message }) => self.handle(seq, message, now),
                    None => {
                        self.host_frame_errors += 1;
                        self.reply(None, Err(NackReason::Undecodable), now);
                    }
                }
            }
        }
    }

    fn reply(&mut self, seq: Option<u32>, result: Result<(), NackReason>, now: u64) {
        let message = match (seq, result) {
            (Some(command_seq), Ok(())) => BoardMessage::Ack(Ack { command_seq }),
            (command_seq, Err(reason)) => BoardMessage::Nack(Nack {
                command_seq,
                reason,
            }),
            (None, Ok(())) => return,
        };
        self.outbox.push_control(message, now);
    }

    fn handle(&mut self, seq: u32, command: HostMessage, now: u64) {
        let result = match command {
            HostMessage::Configure(config) => self.configure(config),
            HostMessage::Start => {
                self.start(now);
                // The Ack goes after the fresh Hello and its restarted sequence numbers.
                Ok(())
            }
            HostMessage::Stop => {
                if let Some(last) = self.imu_increments.as_mut().and_then(|i| i.finish()) {
                    self.outbox.push_imu_increment(last, now);
                }
                self.streaming = false;
                Ok(())
            }
            HostMessage::Ping(ping) => {
                self.outbox.push_control(
                    BoardMessage::TimeSync(TimeSync {
                        ping_seq: seq,
                        host_send_ns: ping.host_send_ns,
                        board_receive_tick: now,
                        board_send_tick: now,
                    }),
                    now,
                );
                return;
            }
        };
        self.reply(Some(seq), result, now);
    }

    fn configure(&mut self, config: Configure) -> Result<(), NackReason> {
        if self.streaming {
            return Err(NackReason::Busy);
        }
        config.validate().map_err(NackReason::InvalidConfig)?;
        if config.trigger_output == TriggerOutput::Pulse && !self.pulse_wired {
            return Err(NackReason::Unsupported);
        }
        let hz = self.clock_hz();
        self.wheel = wheel_of(&config);
        self.scheduler = scheduler_of(&config, hz);
        self.radar = radar_of(&config, hz);
        self.imu = XbusParser::new(config.imu_baud, hz);
        self.imu_increments = increments_of(&config, hz);
        self.config = config;
        Ok(())
    }

    fn start(&mut self, now: u64) {
        let hz = self.clock_hz();
        self.outbox.restart();
        self.scheduler = scheduler_of(&self.config, hz);
        self.radar = radar_of(&self.config, hz);
        self.imu = XbusParser::new(self.config.imu_baud, hz);
        self.imu_increments = increments_of(&self.config, hz);
        self.host_frame_errors = 0;
        self.uart_overruns = 0;
        self.next_pulse_index = 0;
        self.next_encoder_tick = now;
        self.next_stats_tick = now + u64::from(hz);
        self.streaming = true;
        self.outbox
            .push_control(BoardMessage::Hello(self.hello.clone()), now);
    }

    /// Takes bytes from the IMU's port, the last of which arrived at `last_byte_tick`.
    pub fn on_imu_bytes(&mut self, bytes: &[u8], last_byte_tick: u64) {
        // One closure, so that the parser is instantiated once and its per-byte step stays
        // inlined. Bytes are parsed when not streaming too, so that the parser is in step
        // when streaming starts.
        let (streaming, outbox, increments) =
            (self.streaming, &mut self.outbox, &mut self.imu_increments);
        self.imu
            .push(bytes, last_byte_tick, |r: ImuReading| match increments {
                _ if !streaming => {}
                Some(integrator) => {
                    if let Some(increment) = integrator.push(r) {
                        outbox.push_imu_increment(increment, last_byte_tick);
                    }
                }
                None => outbox.push_imu(
                    ImuSample {
                        tick: r.tick,
                        accel_mps2: r.accel_mps2,
                        gyro_radps: r.gyro_radps,
                        orientation_wxyz: r.orientation_wxyz,
                        device_time: r.sample_time_fine,
                        status: r.status,
                    },
                    last_byte_tick,
                ),
            });
    }

    /// Takes bytes from the GPR's port, received by `now`.
    pub fn on_gpr_bytes(&mut self, bytes: &[u8], now: u64) {
        if let Some(trace) = self.radar.push(bytes, now) {
            if self.streaming {
                self.outbox.push_gpr(trace, now);
            }
        }
    }

    /// Counts bytes a receiver lost: a UART overrun (a byte at least), or bytes a circular
    /// DMA overwrote before they were read.
    pub fn on_bytes_lost(&mut self, bytes: u64) {
        let bytes = u32::try_from(bytes).unwrap_or(u32::MAX);
        self.uart_overruns = self.uart_overruns.saturating_add(bytes);
    }

    /// Runs everything that is due at `now`: encoder samples, GPR triggers and timeouts,
    /// stats, and writing frames to the host as far as its UART takes them.
    pub fn poll<G, P, H>(
        &mut self,
        now: u64,
        encoder: EncoderReading,
        radar: &mut RadarPort<G, P>,
        host: &mut H,
    ) -> Result<(), PortFault>
    where
        G: embedded_io::Write,
        P: Pulse,
        H: embedded_io::Write + embedded_io::WriteReady,
    {
        self.poll_sensors(now, encoder, radar)?;
        self.transmit(now, host)
    }

    /// Writes frames to the host as far as its UART takes them, packing the next when one
    /// is due; `now` is when this is called, which stamps a `TimeSync` (a board whose loop
    /// does other work first reads its clock again for it).
    pub fn transmit<H>(&mut self, now: u64, host: &mut H) -> Result<(), PortFault>
    where
        H: embedded_io::Write + embedded_io::WriteReady,
    {
        let flush_ticks = self.flush_ticks();
        self.tx
            .poll(&mut self.outbox, now, flush_ticks, host)
            .map_err(|e| PortFault::Host(e.kind()))
    }

    /// [`SensorSync::poll`] without the host link, which [`SensorSync::transmit`] or, for
    /// boards that send frames by DMA, [`SensorSync::next_frame`] serves.
    pub fn poll_sensors<G, P>(
        &mut self,
        now: u64,
        encoder: EncoderReading,
        radar: &mut RadarPort<G, P>,
    ) -> Result<(), PortFault>
    where
        G: embedded_io::Write,
        P: Pulse,
    {
        self.last_encoder = encoder;
        if self.streaming {
            self.sample(now, encoder, radar)?;
        }
        Ok(())
    }

    /// The next frame for the host, whole, when one is due: for a DMA transmitter, which
    /// copies it out and calls again once that transfer is done.
    pub fn next_frame(&mut self, now: u64) -> Option<&[u8]> {
        let flush_ticks = self.flush_ticks();
        self.tx.next_frame(&mut self.outbox, now, flush_ticks)
    }

    fn flush_ticks(&self) -> u64 {
        crate::clock::ns_to_ticks(FLUSH_INTERVAL_NS, self.clock_hz())
    }

    fn sample<G: embedded_io::Write, P: Pulse>(
        &mut self,
        now: u64,
        encoder: EncoderReading,
        radar: &mut RadarPort<G, P>,
    ) -> Result<(), PortFault> {
        let hz = u64::from(self.clock_hz());
        if now >= self.next_encoder_tick {
            self.outbox.push_encoder(
                EncoderSample {
                    tick: now,
                    count: encoder.count,
                    last_edge_tick: encoder.last_edge_tick,
                    illegal_transitions: encoder.illegal_transitions,
                },
                now,
            );
            let period = hz / u64::from(self.config.encoder_rate_hz).max(1);
            // Stay on the grid unless a whole period was missed.
            self.next_encoder_tick = (self.next_encoder_tick + period).max(now + 1);
        }
        self.radar.check_timeout(now);
        if self.radar.ready(now) && self.scheduler.due(now, encoder.count) {
            let output = self.config.trigger_output;
            radar.trigger(output).map_err(PortFault::Gpr)?;
            self.scheduler.requested(now, encoder.count);
            match output {
                TriggerOutput::Serial => self.radar.expect_reply(now, encoder.count),
                // The radar records the samples itself: the trigger is the record.
                TriggerOutput::Pulse => {
                    let trace = GprTrace {
                        trigger_tick: now,
                        trace_index: self.next_pulse_index,
                        encoder_count: encoder.count,
                        samples: TraceSamples::default(),
                    };
                    self.next_pulse_index = self.next_pulse_index.wrapping_add(1);
                    self.outbox.push_gpr(trace, now);
                }
            }
        }
        if now >= self.next_stats_tick {
            self.next_stats_tick = now + hz;
            let stats = self.stats(now);
            self.outbox.push_control(BoardMessage::Stats(stats), now);
        }
        Ok(())
    }

    /// The health counters now.
    pub fn stats(&self, now: u64) -> Stats {
        let imu = self.imu.counters();
        let gpr = self.radar.counters();
        Stats {
            tick: now,
            frames_sent: self.tx.frames_sent(),
            dropped: self.outbox.dropped(),
            uart_overruns: self.uart_overruns,
            imu_checksum_errors: imu.checksum_errors,
            imu_malformed: imu.malformed,
            gpr_timeouts: gpr.timeouts,
            gpr_malformed: gpr.malformed,
            encoder_illegal_transitions: self.last_encoder.illegal_transitions,
            host_frame_errors: self.host_frame_errors,
        }
    }
}

fn wheel_of(config: &Configure) -> WheelGeometry {
    WheelGeometry {
        ppr: config.encoder_ppr,
        circumference_m: config.wheel_circumference_m,
    }
}

fn increments_of(config: &Configure, clock_hz: u32) -> Option<IncrementIntegrator> {
    match config.imu_output {
        ImuOutput::Samples => None,
        ImuOutput::Increments { rate_hz } => Some(IncrementIntegrator::new(
            rate_hz,
            config.imu_rate_hz,
            clock_hz,
        )),
    }
}

fn scheduler_of(config: &Configure, clock_hz: u32) -> TraceScheduler {
    TraceScheduler::new(config.trace_trigger, wheel_of(config), clock_hz)
}

/// A radar that must answer within twice its reply's transmission time plus 50 ms, and
/// whose line must be quiet for a reply's time after a timeout or a stray byte.
fn radar_of(config: &Configure, clock_hz: u32) -> NogginRadar {
    let points = usize::from(config.gpr_points);
    let reply = NogginRadar::reply_ticks(points, config.gpr_baud, clock_hz);
    NogginRadar::new(points, 2 * reply + u64::from(clock_hz) / 20, reply)
}
