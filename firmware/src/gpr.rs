//! The GPR: when to take a trace, and the Sensors & Software Noggin's serial protocol.
//!
//! The Noggin takes a trace when it receives `T\r` and answers with `2 * points + 6` bytes:
//! three header bytes, the samples as big-endian `i16`, three trailer bytes. Radars with a
//! trigger input get a GPIO pulse instead ([`PulseTrigger`]); their samples are recorded by
//! the radar itself and the board sends each trigger as a trace with no samples.
//! [`RadarPort`] sends a request either way.

use embedded_hal::delay::DelayNs;
use embedded_hal::digital::OutputPin;
use embedded_io::ErrorKind;
use groundenc_protocol::{GprTrace, TraceSamples, TraceTrigger, TriggerOutput, MAX_TRACE_SAMPLES};

use crate::encoder::WheelGeometry;

/// What the board sends to ask the Noggin for a trace.
pub const TRACE_REQUEST: &[u8] = b"T\r";
/// Where the samples start in a Noggin reply.
pub const SAMPLES_OFFSET: usize = 3;

/// Length of a Noggin reply for `points` samples.
pub const fn reply_len(points: usize) -> usize {
    2 * points + 6
}

/// Decides when a trace is due.
#[derive(Debug, Clone)]
pub struct TraceScheduler {
    rule: Rule,
    last_count: Option<i64>,
    last_tick: Option<u64>,
}

#[derive(Debug, Clone, Copy)]
enum Rule {
    Distance { spacing_counts: u32 },
    Periodic { period_ticks: u64 },
}

impl TraceScheduler {
    /// A scheduler for `trigger` on `wheel` with a `clock_hz` clock.
    pub fn new(trigger: TraceTrigger, wheel: WheelGeometry, clock_hz: u32) -> Self {
        let rule = match trigger {
            TraceTrigger::Distance { spacing_m } => Rule::Distance {
                spacing_counts: wheel.m_to_counts(spacing_m),
            },
            TraceTrigger::Periodic { rate_hz } => Rule::Periodic {
                period_ticks: ((f64::from(clock_hz) / f64::from(rate_hz)) as u64).max(1),
            },
        };
        Self {
            rule,
            last_count: None,
            last_tick: None,
        }
    }

    /// Whether a trace is due at `tick` with the wheel at `count`; the caller asks only when
    /// the radar is idle, and calls [`TraceScheduler::requested`] when it sends the request.
    ///
    /// By distance: the wheel has moved `spacing` either way since the last request (so a
    /// reversal at the trigger point waits until it has gone a full spacing back). The first
    /// trace is due at once.
    pub fn due(&self, tick: u64, count: i64) -> bool {
        match self.rule {
            Rule::Distance { spacing_counts } => self
                .last_count
                .is_none_or(|last| count.abs_diff(last) >= u64::from(spacing_counts)),
            Rule::Periodic { period_ticks } => self
                .last_tick
                .is_none_or(|last| tick.saturating_sub(last) >= period_ticks),
        }
    }

    /// Records that a trace was requested at `tick` with the wheel at `count`.
    pub fn requested(&mut self, tick: u64, count: i64) {
        // Periodic: keep the grid even when a request is late, unless it is a period behind.
        self.last_tick = Some(match (self.rule, self.last_tick) {
            (Rule::Periodic { period_ticks }, Some(last)) if tick - last < 2 * period_ticks => {
                last + period_ticks
            }
            _ => tick,
        });
        self.last_count = Some(count);
    }
}

/// Counters of what went wrong with the radar.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GprCounters {
    /// Requests the radar never answered in time.
    pub timeouts: u32,
    /// Replies cut short, or bytes that came when no reply was due.
    pub malformed: u32,
}

/// A trace request in flight.
#[derive(Debug, Clone, Copy)]
struct Request {
    tick: u64,
    count: i64,
    index: u32,
}

/// The Noggin's side of the board: sends requests, collects replies.
pub struct NogginRadar {
    points: usize,
    timeout_ticks: u64,
    quiet_ticks: u64,
    // No request before this tick: a reply that comes after its timeout must not become the
    // head of the next trace (the reply has no framing to tell them apart).
    quiet_until: u64,
    pending: Option<Request>,
    reply: heapless::Vec<u8, { reply_len(MAX_TRACE_SAMPLES) }>,
    // Unsolicited bytes are counted once per burst, not once per byte.
    stray: bool,
    next_index: u32,
    counters: GprCounters,
}

impl NogginRadar {
    /// A radar set to `points` samples (at most [`MAX_TRACE_SAMPLES`]) that must answer within
    /// `timeout_ticks` of a request, and whose line must be quiet for `quiet_ticks` after a
    /// timeout or a stray byte before the next request.
    pub fn new(points: usize, timeout_ticks: u64, quiet_ticks: u64) -> Self {
        Self {
            points: points.min(MAX_TRACE_SAMPLES),
            timeout_ticks,
            quiet_ticks,
            quiet_until: 0,
            pending: None,
            reply: heapless::Vec::new(),
            stray: false,
            next_index: 0,
            counters: GprCounters::default(),
        }
    }

    /// The time a reply of this radar takes at `baud` on a `clock_hz` clock, in ticks.
    pub fn reply_ticks(points: usize, baud: u32, clock_hz: u32) -> u64 {
        reply_len(points) as u64 * 10 * u64::from(clock_hz) / u64::from(baud.max(1))
    }

    /// True when a request may go out at `now`: none is in flight, and the line has been
    /// quiet since the last timeout or stray byte.
    pub fn ready(&self, now: u64) -> bool {
        self.pending.is_none() && now >= self.quiet_until
    }

    /// Records that a request went out at `tick` with the wheel at `count`: the reply that
    /// follows is that trace.
    pub fn expect_reply(&mut self, tick: u64, count: i64) {
        self.reply.clear();
        self.stray = false;
        self.pending = Some(Request {
            tick,
            count,
            index: self.next_index,
        });
        self.next_index = self.next_index.wrapping_add(1);
    }

    /// Takes bytes from the radar's port, received by `now`; returns the trace when its
    /// reply is complete.
    pub fn push(&mut self, bytes: &[u8], now: u64) -> Option<GprTrace> {
        let Some(request) = self.pending else {
            if !bytes.is_empty() {
                self.quiet_until = now + self.quiet_ticks;
                if !self.stray {
                    self.stray = true;
                    self.counters.malformed += 1;
                }
            }
            return None;
        };
        let want = reply_len(self.points);
        let take = bytes.len().min(want - self.reply.len());
        // Cannot fail: the reply buffer holds the longest reply and `take` stops at `want`.
        let _ = self.reply.extend_from_slice(&bytes[..take]);
        if self.reply.len() < want {
            return None;
        }
        self.pending = None;
        if take < bytes.len() {
            // More than a reply: the trace is kept, the excess counted.
            self.stray = true;
            self.counters.malformed += 1;
        }
        let samples = &self.reply[SAMPLES_OFFSET..SAMPLES_OFFSET + 2 * self.points];
        Some(GprTrace {
            trigger_tick: request.tick,
            trace_index: request.index,
            encoder_count: request.count,
            // Cannot fail: `points` is at most MAX_TRACE_SAMPLES.
            samples: TraceSamples::from_be_bytes(samples).unwrap_or_default(),
        })
    }

    /// Gives up on a request older than the timeout, counting it.
    pub fn check_timeout(&mut self, now: u64) {
        if let Some(request) = self.pending {
            if now.saturating_sub(request.tick) > self.timeout_ticks {
                self.pending = None;
                self.quiet_until = now + self.quiet_ticks;
                if self.reply.is_empty() {
                    self.counters.timeouts += 1;
                } else {
                    self.counters.malformed += 1;
                }
            }
        }
    }

    /// What went wrong so far.
    pub fn counters(&self) -> GprCounters {
        self.counters
    }
}

/// A radar trigger input, when the board wires one.
pub trait Pulse {
    /// Pulses the trigger input once.
    fn pulse(&mut self) -> Result<(), ErrorKind>;
}

/// No trigger pin: pulses are unsupported.
pub struct NoPulse;

impl Pulse for NoPulse {
    fn pulse(&mut self) -> Result<(), ErrorKind> {
        Err(ErrorKind::Unsupported)
    }
}

/// A GPIO trigger for radars with a trigger input: a short high pulse per trace.
pub struct PulseTrigger<P, D> {
    pin: P,
    delay: D,
    width_ns: u32,
}

impl<P: OutputPin, D: DelayNs> PulseTrigger<P, D> {
    /// A trigger on `pin` with pulses `width_ns` long, timed by `delay` (a few microseconds:
    /// the pulse blocks).
    pub fn new(pin: P, delay: D, width_ns: u32) -> Self {
        Self {
            pin,
            delay,
            width_ns,
        }
    }
}

impl<P: OutputPin, D: DelayNs> Pulse for PulseTrigger<P, D> {
    fn pulse(&mut self) -> Result<(), ErrorKind> {
        use embedded_hal::digital::Error;
        self.pin.set_high().map_err(|e| map_pin(e.kind()))?;
        self.delay.delay_ns(self.width_ns);
        self.pin.set_low().map_err(|e| map_pin(e.kind()))
    }
}

fn map_pin(_: embedded_hal::digital::ErrorKind) -> ErrorKind {
    ErrorKind::Other
}

/// Where the board's trace requests go: the radar's serial port (`T\r`), and its trigger
/// input when one is wired.
pub struct RadarPort<W, P = NoPulse> {
    /// The radar's serial port.
    pub serial: W,
    /// Its trigger input.
    pub pulse: P,
}

impl<W: embedded_io::Write, P: Pulse> RadarPort<W, P> {
    /// Asks for a trace the way `output` says.
    pub fn trigger(&mut self, output: TriggerOutput) -> Result<(), ErrorKind> {
        match output {
            TriggerOutput::Serial => {
                use embedded_io::Error;
                self.serial.write_all(TRACE_REQUEST).map_err(|e| e.kind())
            }
            TriggerOutput::Pulse => self.pulse.pulse(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_hal_mock::eh1::delay::NoopDelay;
    use embedded_hal_mock::eh1::digital::{Mock as PinMock, State, Transaction};

    const WHEEL: WheelGeometry = WheelGeometry {
        ppr: 1024,
        circumference_m: 0.5,
    };

    fn reply(points: usize, first: i16) -> std::vec::Vec<u8> {
        let mut r = std::vec![0xA5u8; SAMPLES_OFFSET];
        for i in 0..points {
            r.extend_from_slice(&(first.wrapping_add(i as i16)).to_be_bytes());
        }
        r.extend_from_slice(&[0x5A; 3]);
        r
    }

    #[test]
    fn distance_trigger_fires_every_spacing_and_waits_out_a_reversal() {
        // 2 cm on a 0.5 m, 4096-count wheel: 164 counts.
        let mut s = TraceScheduler::new(TraceTrigger::Distance { spacing_m: 0.02 }, WHEEL, 1000);
        assert!(s.due(0, 0));
        s.requested(0, 0);
        assert!(!s.due(1, 163));
        // Reverse at the trigger point: back to 0 and on to -163 is still not a spacing.
        assert!(!s.due(2, 0));
        assert!(!s.due(3, -163));
        assert!(s.due(4, -164));
        s.requested(4, -164);
        assert!(s.due(5, 0));
    }

    #[test]
    fn back_to_back_triggers_when_the_wheel_outruns_the_radar() {
        let mut s = TraceScheduler::new(TraceTrigger::Distance { spacing_m: 0.02 }, WHEEL, 1000);
        s.requested(0, 0);
        // The radar was busy while the wheel went three spacings: one trace is due, not three.
        assert!(s.due(10, 500));
        s.requested(10, 500);
        assert!(!s.due(11, 600));
        assert!(s.due(12, 664));
    }

    #[test]
    fn periodic_trigger_keeps_its_grid() {
        let mut s = TraceScheduler::new(TraceTrigger::Periodic { rate_hz: 20.0 }, WHEEL, 1000);
        assert!(s.due(0, 0));
        s.requested(0, 0);
        assert!(!s.due(49, 0));
        assert!(s.due(53, 0));
        s.requested(53, 0); // late by 3 ticks: the next is still due at 100
        assert!(s.due(100, 0));
    }

    #[test]
    fn a_reply_in_pieces_gives_the_trace_with_its_trigger() {
        let mut radar = NogginRadar::new(201, 1000, 100);
        let mut port = RadarPort {
            serial: std::vec::Vec::new(),
            pulse: NoPulse,
        };
        port.trigger(TriggerOutput::Serial).unwrap();
        assert_eq!(port.serial, b"T\r");
        assert_eq!(
            port.trigger(TriggerOutput::Pulse),
            Err(ErrorKind::Unsupported)
        );
        radar.expect_reply(77, 1640);
        let r = reply(201, -100);
        assert!(radar.push(&r[..100], 78).is_none());
        let trace = radar.push(&r[100..], 79).expect("complete");
        assert_eq!(
            (trace.trigger_tick, trace.encoder_count, trace.trace_index),
            (77, 1640, 0)
        );
        assert_eq!(trace.samples.len(), 201);
        assert_eq!(trace.samples.get(0), Some(-100));
        assert_eq!(trace.samples.get(200), Some(100));
        assert!(radar.ready(80));
        assert_eq!(radar.counters(), GprCounters::default());
    }

    #[test]
    fn a_radar_that_never_answers_times_out_and_the_next_request_works() {
        let mut radar = NogginRadar::new(201, 1000, 100);
        radar.expect_reply(0, 0);
        radar.check_timeout(1000);
        assert!(!radar.ready(1000));
        radar.check_timeout(1001);
        // Quiet for a reply's length after giving up: a late reply may still come.
        assert!(!radar.ready(1100));
        assert!(radar.ready(1101));
        assert_eq!(radar.counters().timeouts, 1);
        radar.expect_reply(2000, 5);
        let trace = radar.push(&reply(201, 0), 2001).unwrap();
        assert_eq!(
            trace.trace_index, 1,
            "the timed-out request keeps its index"
        );
    }

    #[test]
    fn short_replies_and_stray_bytes_are_malformed() {
        let mut radar = NogginRadar::new(201, 1000, 100);
        radar.expect_reply(0, 0);
        radar.push(&[1, 2, 3], 1);
        radar.check_timeout(5000);
        assert_eq!(
            radar.counters(),
            GprCounters {
                timeouts: 0,
                malformed: 1
            }
        );
        radar.push(&[9; 10], 5001);
        radar.push(&[9; 10], 5050);
        assert_eq!(radar.counters().malformed, 2, "one burst counts once");
        // The stray bytes keep the line busy for a reply's length after the last of them.
        assert!(!radar.ready(5149) && radar.ready(5150));
        radar.expect_reply(6000, 0);
        let mut long = reply(201, 0);
        long.push(0xEE);
        assert!(radar.push(&long, 6001).is_some());
        assert_eq!(radar.counters().malformed, 3);
    }

    #[test]
    fn a_reply_after_its_timeout_never_becomes_the_next_traces_head() {
        let mut radar = NogginRadar::new(201, 1000, 500);
        radar.expect_reply(0, 0);
        radar.check_timeout(1001);
        // The late reply's tail arrives; the board waits for the line to go quiet.
        let late = reply(201, 7);
        assert!(radar.push(&late[300..], 1200).is_none());
        assert!(!radar.ready(1600));
        assert!(radar.ready(1700));
        radar.expect_reply(1700, 0);
        let trace = radar.push(&reply(201, -5), 1750).unwrap();
        assert_eq!(trace.samples.get(0), Some(-5));
    }

    #[test]
    fn a_pulse_trigger_pulses_through_the_radar_port() {
        let mut pin = PinMock::new(&[
            Transaction::set(State::High),
            Transaction::set(State::Low),
            Transaction::set(State::High),
            Transaction::set(State::Low),
        ]);
        let pulse = PulseTrigger::new(pin.clone(), NoopDelay::new(), 2_000);
        let mut port = RadarPort {
            serial: std::vec::Vec::new(),
            pulse,
        };
        port.trigger(TriggerOutput::Pulse).unwrap();
        port.trigger(TriggerOutput::Pulse).unwrap();
        assert!(
            port.serial.is_empty(),
            "a pulse sends nothing on the serial port"
        );
        pin.done();
    }
}
