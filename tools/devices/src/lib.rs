//! # groundenc-devices: the board's peripherals, simulated
//!
//! Each device speaks its real wire format, byte for byte ([`wire`], written from the
//! devices' documentation, not from the firmware's parsers), so the firmware cannot tell it
//! from the rig: the same code drives the firmware's core in-process (virtual time) and the
//! firmware image in QEMU (over sockets). Devices are plain state machines: bytes in, bytes
//! out, at times the caller chooses.
//!
//! - [`NogginEmulator`]: answers `T\r` with a trace of `2 * points + 6` bytes, or misbehaves
//!   on request (never answers, answers short).
//! - [`MtiEmulator`]: XBus MTData2 messages at a fixed rate.
//! - [`EncoderStimulus`]: the ×4 count of a wheel on a cart moving along a speed profile, and
//!   the tiny record format the QEMU board reads the count from.

pub mod wire;

use groundenc_dataset::ImuRecord;

use wire::{imu_message, noggin_reply, NOGGIN_REQUEST};

/// How the simulated radar behaves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RadarBehaviour {
    /// Answers every request in full.
    Normal,
    /// Never answers.
    Silent,
    /// Answers with only this many bytes.
    Short(usize),
}

/// A Sensors & Software Noggin on its serial port.
pub struct NogginEmulator {
    points: usize,
    behaviour: RadarBehaviour,
    request: Vec<u8>,
    traces: u32,
}

impl NogginEmulator {
    /// A radar taking `points` samples a trace.
    pub fn new(points: usize, behaviour: RadarBehaviour) -> Self {
        Self {
            points,
            behaviour,
            request: Vec::new(),
            traces: 0,
        }
    }

    /// Traces taken so far.
    pub fn traces(&self) -> u32 {
        self.traces
    }

    /// Takes bytes from the board; returns the reply to every complete request among them.
    /// `trace(index)` gives the samples of the `index`-th trace.
    pub fn receive(&mut self, bytes: &[u8], mut trace: impl FnMut(u32) -> Vec<i16>) -> Vec<u8> {
        let mut out = Vec::new();
        for &b in bytes {
            self.request.push(b);
            if !self.request.ends_with(NOGGIN_REQUEST) {
                continue;
            }
            self.request.clear();
            let index = self.traces;
            self.traces += 1;
            let mut samples = trace(index);
            samples.resize(self.points, 0);
            let reply = noggin_reply(index, &samples);
            match self.behaviour {
                RadarBehaviour::Normal => out.extend_from_slice(&reply),
                RadarBehaviour::Silent => {}
                RadarBehaviour::Short(n) => out.extend_from_slice(&reply[..n.min(reply.len())]),
            }
        }
        out
    }
}

/// A synthetic trace: direct wave then a reflection whose time depends on `index`, so that
/// consecutive traces differ and a test can tell which trace it got.
pub fn synthetic_trace(points: usize, index: u32) -> Vec<i16> {
    (0..points)
        .map(|i| {
            let t = i as f32;
            let direct = 20_000.0 * (-((t - 20.0) / 3.0).powi(2)).exp();
            let apex = 80.0 + (index % 50) as f32;
            let reflection = -6_000.0 * (-((t - apex) / 4.0).powi(2)).exp();
            (direct + reflection) as i16
        })
        .collect()
}

/// Where an emulated IMU's values come from.
enum ImuSource {
    /// A level IMU turning slowly, at a rate.
    Turning { rate_hz: u32 },
    /// Samples measured in a simulated world, in time order.
    Samples(Vec<ImuRecord>),
}

/// An XSENS MTi-30 streaming MTData2.
pub struct MtiEmulator {
    source: ImuSource,
    sent: u64,
}

impl MtiEmulator {
    /// A level IMU turning slowly at 0.1 rad/s, at `rate_hz`.
    pub fn new(rate_hz: u32) -> Self {
        Self {
            source: ImuSource::Turning { rate_hz },
            sent: 0,
        }
    }

    /// An IMU that sends `samples` (in time order), each at its time.
    pub fn replaying(samples: Vec<ImuRecord>) -> Self {
        Self {
            source: ImuSource::Samples(samples),
            sent: 0,
        }
    }

    /// Messages sent so far.
    pub fn sent(&self) -> u64 {
        self.sent
    }

    /// The next sample to send, if there is one.
    fn next_sample(&self) -> Option<ImuRecord> {
        match &self.source {
            ImuSource::Turning { rate_hz } => {
                let t = self.sent as f64 / f64::from(*rate_hz);
                Some(ImuRecord {
                    time_s: t,
                    accel_mps2: [0.05 * t.sin(), 0.0, 9.806_65],
                    gyro_radps: [0.0, 0.0, 0.1],
                    orientation_wxyz: [(0.05 * t).cos(), 0.0, 0.0, (0.05 * t).sin()],
                })
            }
            ImuSource::Samples(samples) => samples.get(self.sent as usize).copied(),
        }
    }

    /// Every message due by `time_s` since start, with the time it starts to be sent
    /// (SampleTimeFine at 10 kHz).
    pub fn messages_until(&mut self, time_s: f64) -> Vec<(f64, Vec<u8>)> {
        let mut out = Vec::new();
        while let Some(s) = self.next_sample().filter(|s| s.time_s <= time_s) {
            let message = imu_message(
                // The IMU samples at its own clock's ticks: rounded, as float times drift
                // off them (0.57 s is 5699.99… ticks).
                (s.time_s * 10_000.0).round() as u32,
                s.orientation_wxyz,
                s.accel_mps2,
                s.gyro_radps,
                0x3,
            );
            out.push((s.time_s, message));
            self.sent += 1;
        }
        out
    }
}

/// A wheel on a cart: its distance over time, linear between knots.
pub struct EncoderStimulus {
    counts_per_m: f64,
    // (time s, distance m), sorted by time; the last speed holds after the last knot.
    knots: Vec<(f64, f64)>,
    final_speed_mps: f64,
}

/// The QEMU board's stimulus port (UART3): one line per record, so that a receiver that
/// missed bytes (at boot, say) is back in step at the next newline. `C<count>\n` sets the
/// encoder timer to a decimal ×4 count; `Q\n` ends the run (the board exits QEMU).
pub mod stimulus {
    /// The record that ends the run.
    pub const QUIT: &[u8] = b"Q\n";

    /// The record that resets the board, as its reset pin would.
    pub const RESET: &[u8] = b"R\n";

    /// The record that sets the counter to `count`.
    pub fn count_record(count: i64) -> Vec<u8> {
        format!("C{}\n", count as i32).into_bytes()
    }

    /// The board's clock as it writes it back on the same port, `T<ticks>\n` a millisecond
    /// of its time apart, read line by line.
    #[derive(Debug, Default)]
    pub struct ClockLines {
        line: Vec<u8>,
        // A line longer than any clock line: skipped up to its newline.
        overlong: bool,
    }

    /// The longest clock line: `T` and a `u64`'s 20 digits.
    const LONGEST_LINE: usize = 21;

    impl ClockLines {
        /// Takes the board's bytes; returns the tick of the last whole clock line among
        /// them, if any (anything else is skipped).
        pub fn feed(&mut self, bytes: &[u8]) -> Option<u64> {
            let mut latest = None;
            for &b in bytes {
                if b != b'\n' {
                    self.overlong |= self.line.len() == LONGEST_LINE;
                    if !self.overlong {
                        self.line.push(b);
                    }
                    continue;
                }
                if !self.overlong {
                    latest = self.tick().or(latest);
                }
                self.line.clear();
                self.overlong = false;
            }
            latest
        }

        fn tick(&self) -> Option<u64> {
            let digits = self.line.strip_prefix(b"T")?;
            std::str::from_utf8(digits).ok()?.parse().ok()
        }
    }
}

impl EncoderStimulus {
    /// A wheel of `circumference_m` with `ppr` lines (×4 counts), moving as `profile` says:
    /// `(from time s, speed m/s)` steps; negative speeds reverse.
    pub fn new(ppr: u16, circumference_m: f64, profile: Vec<(f64, f64)>) -> Self {
        // Still until the profile's first step, then a knot at every step.
        let mut knots = vec![(profile.first().map_or(0.0, |p| p.0), 0.0)];
        for pair in profile.windows(2) {
            let ((start, speed), (end, _)) = (pair[0], pair[1]);
            let d = knots.last().map_or(0.0, |k| k.1);
            knots.push((end, d + speed * (end - start)));
        }
        let final_speed_mps = profile.last().map_or(0.0, |p| p.1);
        Self {
            counts_per_m: 4.0 * f64::from(ppr) / circumference_m,
            knots,
            final_speed_mps,
        }
    }

    /// A wheel whose distances were measured at times (sorted): linear between them, still
    /// after the last.
    pub fn following(ppr: u16, circumference_m: f64, distances: Vec<(f64, f64)>) -> Self {
        Self {
            counts_per_m: 4.0 * f64::from(ppr) / circumference_m,
            knots: distances,
            final_speed_mps: 0.0,
        }
    }

    /// Distance travelled at `time_s`, metres (signed).
    pub fn distance_m(&self, time_s: f64) -> f64 {
        let after = self.knots.partition_point(|k| k.0 <= time_s);
        match (
            after.checked_sub(1).map(|i| self.knots[i]),
            self.knots.get(after),
        ) {
            (None, _) => self.knots.first().map_or(0.0, |k| k.1),
            (Some((t, d)), None) => d + self.final_speed_mps * (time_s - t),
            (Some((t0, d0)), Some(&(t1, d1))) => d0 + (d1 - d0) * (time_s - t0) / (t1 - t0),
        }
    }

    /// The ×4 count at `time_s`.
    pub fn count(&self, time_s: f64) -> i64 {
        (self.distance_m(time_s) * self.counts_per_m).floor() as i64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use groundenc_firmware::gpr::NogginRadar;
    use groundenc_firmware::imu::XbusParser;

    #[test]
    fn clock_lines_give_the_last_whole_line_across_reads_and_skip_the_rest() {
        let mut lines = stimulus::ClockLines::default();
        assert_eq!(lines.feed(b"T25000\nT500"), Some(25_000));
        // The line cut across two reads is whole at its newline.
        assert_eq!(lines.feed(b"00\n"), Some(50_000));
        assert_eq!(lines.feed(b"T75000\nT100000\n"), Some(100_000));
        // Not a clock line, a damaged one, an overlong one: skipped, and in step after.
        assert_eq!(lines.feed(b"\nC12\nT12x\nT"), None);
        assert_eq!(lines.feed(&[b'9'; 40]), None);
        assert_eq!(lines.feed(b"\nT7\n"), Some(7));
    }

    #[test]
    fn the_noggin_answers_each_request_with_a_full_reply() {
        let mut radar = NogginEmulator::new(201, RadarBehaviour::Normal);
        let reply = radar.receive(b"T\rT", |i| synthetic_trace(201, i));
        assert_eq!(reply.len(), 2 * 201 + 6);
        let reply2 = radar.receive(b"\r", |i| synthetic_trace(201, i));
        assert_eq!(radar.traces(), 2);
        // The firmware's side reads it back.
        let mut board = NogginRadar::new(201, 1_000, 0);
        board.expect_reply(0, 0);
        let trace = board.push(&reply2, 1).unwrap();
        assert_eq!(
            trace.samples.iter().collect::<Vec<_>>(),
            synthetic_trace(201, 1)
        );
    }

    #[test]
    fn the_mti_sends_at_its_rate_and_the_firmware_parses_every_message() {
        let mut imu = MtiEmulator::new(200);
        let bytes: Vec<u8> = imu
            .messages_until(0.999)
            .into_iter()
            .flat_map(|(_, m)| m)
            .collect();
        assert_eq!(imu.sent(), 200);
        let mut parser = XbusParser::new(921_600, 25_000_000);
        let mut n = 0;
        parser.push(&bytes, 1_000_000_000, |_| n += 1);
        assert_eq!(n, 200);
        assert_eq!(parser.counters().checksum_errors, 0);
    }

    #[test]
    fn the_wheel_follows_its_profile_with_stops_and_reversal() {
        let wheel = EncoderStimulus::new(1024, 0.5, vec![(0.0, 1.0), (1.0, 0.0), (2.0, -0.5)]);
        assert_eq!(wheel.count(0.5), 4096);
        assert_eq!(wheel.count(1.5), 8192);
        assert_eq!(wheel.count(3.0), 4096);
        let late = EncoderStimulus::new(1024, 0.5, vec![(1.0, 1.0)]);
        assert_eq!((late.count(0.5), late.count(1.5)), (0, 4096));
        // Measured distances: linear between them, still after the last.
        let measured = EncoderStimulus::following(1024, 0.5, vec![(0.0, 0.0), (1.0, 0.5)]);
        assert_eq!((measured.count(0.5), measured.count(2.0)), (2048, 4096));
    }
}
