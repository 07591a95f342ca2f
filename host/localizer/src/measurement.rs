//! What the localizer takes: one time-ordered stream of wheel, IMU and GPR measurements,
//! from any source. A sequence folder and a board's frame log give the same stream (the
//! live serial port, still to come, will feed the same decoder).

use groundenc_dataset::{GprRecord, ImuRecord, OdometryRecord, Sequence};
use groundenc_protocol::{BoardMessage, ImuIncrement};
use groundenc_smoother::imu::held_halves_of_increment;
use nalgebra::Vector3;

/// One measurement with its time on the host's clock.
#[derive(Debug, Clone, PartialEq)]
pub enum Measurement {
    /// The wheel encoder's signed distance since the start.
    Wheel {
        /// When, s.
        time_s: f64,
        /// Distance, m.
        distance_m: f64,
        /// Travel since the last reading that the wheel did not count, as a sigma, m: 0 but
        /// after a board restart, across which the distance is extrapolated.
        uncounted_m: f64,
    },
    /// One IMU sample in the IMU's frame, whose rates hold until the next; or one of the two
    /// held halves of a board's increment, which integrate to the increment itself.
    Imu {
        /// When, s.
        time_s: f64,
        /// Specific force, m/s².
        accel_mps2: [f64; 3],
        /// Angular rate, rad/s.
        gyro_radps: [f64; 3],
        /// The IMU's own orientation estimate (w, x, y, z), where it sends one (kept for
        /// the record; the localizer integrates the rates).
        orientation_wxyz: Option<[f64; 4]>,
    },
    /// One GPR trace as the radar sent it (the Noggin's raw values).
    Trace {
        /// When it was triggered, s.
        time_s: f64,
        /// Its samples.
        samples: Vec<f64>,
    },
}

impl Measurement {
    /// Its stream: 0 the wheel, 1 the IMU, 2 the radar (the order of an instant's
    /// measurements: a trace is placed by the wheel and the IMU of its instant).
    pub fn stream(&self) -> usize {
        match self {
            Measurement::Wheel { .. } => 0,
            Measurement::Imu { .. } => 1,
            Measurement::Trace { .. } => 2,
        }
    }

    /// Its time, s.
    pub fn time_s(&self) -> f64 {
        match self {
            Measurement::Wheel { time_s, .. }
            | Measurement::Imu { time_s, .. }
            | Measurement::Trace { time_s, .. } => *time_s,
        }
    }
}

/// A sequence folder's records as one stream, in time order (at equal times: wheel, IMU,
/// then the trace, so that a trace finds the wheel reading of its instant).
pub fn from_sequence(sequence: &Sequence) -> Vec<Measurement> {
    let mut out: Vec<(u8, Measurement)> =
        Vec::with_capacity(sequence.odometry.len() + sequence.imu.len() + sequence.gpr.len());
    out.extend(sequence.odometry.iter().map(|o| {
        (
            0,
            Measurement::Wheel {
                time_s: o.time_s,
                distance_m: o.distance_m,
                uncounted_m: 0.0,
            },
        )
    }));
    out.extend(sequence.imu.iter().map(|i| {
        (
            1,
            Measurement::Imu {
                time_s: i.time_s,
                accel_mps2: i.accel_mps2,
                gyro_radps: i.gyro_radps,
                // What `to_sequence` wrote for a sample without one reads back as none.
                orientation_wxyz: (i.orientation_wxyz != NO_ORIENTATION_WXYZ)
                    .then_some(i.orientation_wxyz),
            },
        )
    }));
    out.extend(sequence.gpr.iter().map(|g| {
        (
            2,
            Measurement::Trace {
                time_s: g.time_s,
                samples: g.amplitudes.clone(),
            },
        )
    }));
    // By time, the streams interleaved; a stable sort keeps each file's own order where
    // times tie (a file whose time goes back is refused or cleaned by its reader).
    out.sort_by(|a, b| a.1.time_s().total_cmp(&b.1.time_s()).then(a.0.cmp(&b.0)));
    out.into_iter().map(|(_, m)| m).collect()
}

/// Written where an IMU sample carries no orientation (the CMU-GPR layout has the columns;
/// a converted folder's `metadata.json` counts them): the localizer then takes the first
/// keyframe's attitude from gravity and has no turn across an IMU gap.
pub const NO_ORIENTATION_WXYZ: [f64; 4] = [1.0, 0.0, 0.0, 0.0];

/// What [`to_sequence`] could not keep as it was.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ToSequenceCounts {
    /// Measurements earlier than the last of their stream (a board restarted mid-stream),
    /// left out: a sequence file's time never goes back.
    pub time_backwards: usize,
    /// IMU samples without an orientation, written as [`NO_ORIENTATION_WXYZ`].
    pub without_orientation: usize,
    /// Wheel readings extrapolated across a board restart, written as if counted.
    pub extrapolated_wheel: usize,
}

/// A stream as a sequence folder's records (the inverse of [`from_sequence`]; a stream has
/// no ground truth).
pub fn to_sequence(stream: impl IntoIterator<Item = Measurement>) -> (Sequence, ToSequenceCounts) {
    let mut sequence = Sequence::default();
    let mut counts = ToSequenceCounts::default();
    let mut last_s = [f64::NEG_INFINITY; 3];
    for m in stream {
        let stream = m.stream();
        if m.time_s() < last_s[stream] {
            counts.time_backwards += 1;
            continue;
        }
        last_s[stream] = m.time_s();
        match m {
            Measurement::Wheel {
                time_s,
                distance_m,
                uncounted_m,
            } => {
                counts.extrapolated_wheel += usize::from(uncounted_m > 0.0);
                sequence
                    .odometry
                    .push(OdometryRecord { time_s, distance_m })
            }
            Measurement::Imu {
                time_s,
                accel_mps2,
                gyro_radps,
                orientation_wxyz,
            } => {
                counts.without_orientation += usize::from(orientation_wxyz.is_none());
                sequence.imu.push(ImuRecord {
                    time_s,
                    accel_mps2,
                    gyro_radps,
                    orientation_wxyz: orientation_wxyz.unwrap_or(NO_ORIENTATION_WXYZ),
                });
            }
            Measurement::Trace { time_s, samples } => sequence.gpr.push(GprRecord {
                time_s,
                amplitudes: samples,
            }),
        }
    }
    (sequence, counts)
}

/// How a board's counts become metres and seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardUnits {
    /// Board clock ticks per second (from `Hello`; until one arrives, this).
    pub clock_hz: f64,
    /// Encoder counts (×4) per metre of wheel travel, from the `Configure` the host sent.
    pub counts_per_m: f64,
}

/// Units that would turn counts into nonsense.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum UnitsError {
    /// The clock rate is not finite and positive.
    #[error("board clock rate {0} Hz: it must be finite and positive")]
    ClockRate(f64),
    /// The encoder's lines or the wheel's circumference give no finite counts per metre.
    #[error("encoder of {ppr} lines on a {circumference_m} m wheel: no finite counts per metre")]
    Encoder {
        /// Lines per revolution.
        ppr: u16,
        /// Wheel circumference, m.
        circumference_m: f32,
    },
}

impl BoardUnits {
    /// From the `Configure` the host sent and the board's clock rate.
    pub fn new(
        configure: &groundenc_protocol::Configure,
        clock_hz: f64,
    ) -> Result<Self, UnitsError> {
        let counts_per_m =
            4.0 * f64::from(configure.encoder_ppr) / f64::from(configure.wheel_circumference_m);
        if !(clock_hz.is_finite() && clock_hz > 0.0) {
            return Err(UnitsError::ClockRate(clock_hz));
        }
        if !(counts_per_m.is_finite() && counts_per_m > 0.0) {
            return Err(UnitsError::Encoder {
                ppr: configure.encoder_ppr,
                circumference_m: configure.wheel_circumference_m,
            });
        }
        Ok(Self {
            clock_hz,
            counts_per_m,
        })
    }
}

/// A board's frame log as measurements, in `units`.
pub fn from_frame_log(log: &groundenc_link::FrameLog, units: BoardUnits) -> Vec<Measurement> {
    let mut decoder = BoardDecoder::new(units);
    log.messages
        .iter()
        .flat_map(|e| decoder.decode(&e.message))
        .collect()
}

/// How far a cart's speed may stray from what it was, over the few tenths of a second a
/// board takes to restart, m/s: the sigma of the wheel's extrapolated travel per second.
pub const RESTART_SPEED_SIGMA_MPS: f64 = 0.2;

/// What [`BoardDecoder::decode`] gives for one message.
pub type Decoded = std::iter::Flatten<std::array::IntoIter<Option<Measurement>, 2>>;

/// Board messages (a frame log, or a live link) as measurements: ticks to seconds by the
/// board's clock rate (a `Hello` in the stream sets it), encoder counts to metres; other
/// messages give none. Times are the board's clock: a host-side offset is the live link's
/// business. IMU samples that carry the IMU's own sample time are timed by that clock,
/// placed on the board's by the least delayed stamps, so a backlog on the IMU's line does
/// not make them late.
///
/// A `Hello` after measurements is a board that started again: its count restarts at every
/// `Start`, and its clock at a reboot. The stream stays one: a rebooted board's time goes on
/// from the latest time before (it rebooted just after sending that), and the wheel's
/// distance from the last reading, extrapolated at the speed before over the time it was not
/// counting, with [`RESTART_SPEED_SIGMA_MPS`] as its uncertainty.
///
/// An IMU increment becomes two held samples, one per half of its interval, that integrate
/// to its Δθ, Δv and Δp ([`held_halves_of_increment`]).
pub struct BoardDecoder {
    units: BoardUnits,
    // Added to the board's seconds and metres since its latest start.
    time_offset_s: f64,
    distance_offset_m: f64,
    latest_time_s: f64,
    // The wheel's readings over the last quarter second (time, distance), for its speed.
    wheel: std::collections::VecDeque<(f64, f64)>,
    // A Hello came after measurements: the clock's next reading says whether the board
    // rebooted, and the wheel's next reading is the first of its new count.
    clock_restarted: bool,
    wheel_restarted: bool,
    restarts: u64,
    imu_clock: Option<ImuClock>,
}

/// Ticks per second of the IMU's own sample clock (XSENS SampleTimeFine).
const IMU_CLOCK_HZ: f64 = 10_000.0;

/// How fast the IMU's clock and the board's may drift apart, s/s: twice what two crystals
/// of ±50 ppm each can reach.
const IMU_CLOCK_DRIFT: f64 = 2e-4;

/// A step of the IMU's clock longer than this is not a step but the IMU restarting, s.
const IMU_CLOCK_JUMP_S: f64 = 60.0;

/// The IMU's own sample clock placed on the stream's timeline. The board stamps a sample
/// when its bytes arrive, which a backlog on the IMU's UART (a stalled main loop, a board
/// that was rebooting) delays by up to seconds; the IMU's clock does not. Each sample's
/// stamp minus its IMU time is the offset plus its delay, so the least seen is the offset
/// plus the least delay, and it may rise at the clocks' drift only.
#[derive(Debug, Clone, Copy)]
struct ImuClock {
    last_fine: u32,
    imu_s: f64,
    offset_s: f64,
    // The latest time given: a sample less delayed than any before lowers the offset, and
    // must not take the stream back in time.
    last_s: f64,
}

impl ImuClock {
    fn new(fine: u32, stamped_s: f64) -> Self {
        Self {
            last_fine: fine,
            imu_s: 0.0,
            offset_s: stamped_s,
            last_s: stamped_s,
        }
    }

    /// The time on the stream's timeline of a sample at IMU time `fine`, stamped at
    /// `stamped_s`; `None` when the IMU's clock jumped (it restarted) and must be placed anew.
    fn place(&mut self, fine: u32, stamped_s: f64) -> Option<f64> {
        let step_s = f64::from(fine.wrapping_sub(self.last_fine)) / IMU_CLOCK_HZ;
        if step_s > IMU_CLOCK_JUMP_S {
            return None;
        }
        self.last_fine = fine;
        self.imu_s += step_s;
        self.offset_s = (stamped_s - self.imu_s).min(self.offset_s + IMU_CLOCK_DRIFT * step_s);
        self.last_s = self.last_s.max(self.imu_s + self.offset_s);
        Some(self.last_s)
    }
}

impl BoardDecoder {
    /// A decoder with these units.
    pub fn new(units: BoardUnits) -> Self {
        Self {
            units,
            time_offset_s: 0.0,
            distance_offset_m: 0.0,
            latest_time_s: f64::NEG_INFINITY,
            wheel: std::collections::VecDeque::new(),
            clock_restarted: false,
            wheel_restarted: false,
            restarts: 0,
            imu_clock: None,
        }
    }

    /// Times the board started again mid-stream (a reboot, or a `Stop` and a `Start`).
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    /// The measurements one message gives: none, one, or an increment's two halves.
    pub fn decode(&mut self, message: &BoardMessage) -> Decoded {
        let measurements = match message {
            BoardMessage::ImuIncrement(i) if i.interval_ticks > 0 => self.increment(i),
            other => [self.measurement(other), None],
        };
        measurements.into_iter().flatten()
    }

    /// The two held halves of an increment.
    fn increment(&mut self, i: &ImuIncrement) -> [Option<Measurement>; 2] {
        let interval_s = f64::from(i.interval_ticks) / self.units.clock_hz;
        let start_s = self.seconds(i.start_tick);
        let vector = |delta: [f32; 3]| Vector3::from(delta.map(f64::from));
        let halves = held_halves_of_increment(
            vector(i.delta_theta_rad),
            vector(i.delta_v_mps),
            vector(i.delta_p_m),
            interval_s,
        );
        // The IMU's orientation is the interval's start's, the first half's time.
        let orientation = [i.orientation_wxyz.map(|q| q.map(f64::from)), None];
        [0, 1].map(|k| {
            let (accel, gyro) = halves[k];
            Some(Measurement::Imu {
                time_s: start_s + 0.5 * interval_s * k as f64,
                accel_mps2: accel.into(),
                gyro_radps: gyro.into(),
                orientation_wxyz: orientation[k],
            })
        })
    }

    /// The measurement one message other than an increment gives, if any.
    fn measurement(&mut self, message: &BoardMessage) -> Option<Measurement> {
        match message {
            BoardMessage::Hello(hello) => {
                if hello.clock_hz > 0 {
                    self.units.clock_hz = f64::from(hello.clock_hz);
                }
                // A rebooted board says Hello at boot and again at the host's Start: one
                // restart, since no measurement came between.
                if self.latest_time_s.is_finite() && !self.clock_restarted {
                    self.restarts += 1;
                    self.clock_restarted = true;
                    self.wheel_restarted = true;
                }
                None
            }
            BoardMessage::EncoderSample(e) => {
                let time_s = self.seconds(e.tick);
                Some(self.wheel_reading(time_s, e.count as f64 / self.units.counts_per_m))
            }
            BoardMessage::ImuSample(i) => Some(Measurement::Imu {
                time_s: self.imu_seconds(i.tick, i.device_time),
                accel_mps2: i.accel_mps2.map(f64::from),
                gyro_radps: i.gyro_radps.map(f64::from),
                orientation_wxyz: i.orientation_wxyz.map(|q| q.map(f64::from)),
            }),
            // A trace sent without samples (a trigger pulse's record) has nothing to map.
            BoardMessage::GprTrace(t) if !t.samples.is_empty() => Some(Measurement::Trace {
                time_s: self.seconds(t.trigger_tick),
                samples: t.samples.iter().map(f64::from).collect(),
            }),
            _ => None,
        }
    }

    /// A board tick as seconds on the stream's one timeline.
    fn seconds(&mut self, tick: u64) -> f64 {
        let board_s = tick as f64 / self.units.clock_hz;
        if std::mem::take(&mut self.clock_restarted)
            && board_s + self.time_offset_s < self.latest_time_s
        {
            // Its clock went back: it rebooted.
            self.time_offset_s = self.latest_time_s;
        }
        let time_s = board_s + self.time_offset_s;
        self.latest_time_s = self.latest_time_s.max(time_s);
        time_s
    }

    /// An IMU sample's time: by the IMU's own clock where it reports one, placed by the
    /// board's stamps ([`ImuClock`]), else its stamp.
    fn imu_seconds(&mut self, tick: u64, device_time: Option<u32>) -> f64 {
        let stamped_s = self.seconds(tick);
        let Some(fine) = device_time else {
            return stamped_s;
        };
        let clock = self
            .imu_clock
            .get_or_insert_with(|| ImuClock::new(fine, stamped_s));
        clock.place(fine, stamped_s).unwrap_or_else(|| {
            *clock = ImuClock::new(fine, stamped_s);
            stamped_s
        })
    }

    /// A wheel reading of `counted_m` since the board's latest start, at `time_s`.
    fn wheel_reading(&mut self, time_s: f64, counted_m: f64) -> Measurement {
        let mut uncounted_m = 0.0;
        if std::mem::take(&mut self.wheel_restarted) {
            if let (Some(&(t0, d0)), Some(&(t1, d1))) = (self.wheel.front(), self.wheel.back()) {
                let speed_mps = if t1 > t0 { (d1 - d0) / (t1 - t0) } else { 0.0 };
                let uncounted_s = (time_s - t1).max(0.0);
                self.distance_offset_m = d1 + speed_mps * uncounted_s - counted_m;
                uncounted_m = RESTART_SPEED_SIGMA_MPS * uncounted_s;
            }
            self.wheel.clear();
        }
        let distance_m = counted_m + self.distance_offset_m;
        self.wheel.push_back((time_s, distance_m));
        while self.wheel.front().is_some_and(|&(t, _)| t < time_s - 0.25) {
            self.wheel.pop_front();
        }
        Measurement::Wheel {
            time_s,
            distance_m,
            uncounted_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sequence_becomes_one_stream_in_time_order_wheel_first_at_a_tie() {
        let sequence = Sequence {
            gpr: vec![GprRecord {
                time_s: 0.01,
                amplitudes: vec![1.0, 2.0],
            }],
            imu: vec![ImuRecord {
                time_s: 0.005,
                accel_mps2: [0.0, 0.0, 9.81],
                gyro_radps: [0.0; 3],
                orientation_wxyz: [0.0, 0.0, 0.0, 1.0],
            }],
            odometry: [0.0, 0.01]
                .iter()
                .map(|&t| OdometryRecord {
                    time_s: t,
                    distance_m: t,
                })
                .collect(),
            ground_truth: Vec::new(),
        };
        let stream = from_sequence(&sequence);
        let kinds: Vec<_> = stream
            .iter()
            .map(|m| match m {
                Measurement::Wheel { .. } => 'w',
                Measurement::Imu { .. } => 'i',
                Measurement::Trace { .. } => 't',
            })
            .collect();
        assert_eq!(kinds, ['w', 'i', 'w', 't']);
        // And back: every record as it was.
        let (again, counts) = to_sequence(stream);
        assert_eq!(again, sequence);
        assert_eq!(counts, ToSequenceCounts::default());
    }

    #[test]
    fn a_stream_whose_time_goes_back_keeps_its_order_and_counts_what_it_could_not_keep() {
        let wheel = |time_s| Measurement::Wheel {
            time_s,
            distance_m: 0.0,
            uncounted_m: 0.0,
        };
        let imu = Measurement::Imu {
            time_s: 0.5,
            accel_mps2: [0.0, 0.0, 9.81],
            gyro_radps: [0.0; 3],
            orientation_wxyz: None,
        };
        let across_a_restart = Measurement::Wheel {
            time_s: 2.0,
            distance_m: 0.1,
            uncounted_m: 0.04,
        };
        let (sequence, counts) =
            to_sequence([wheel(1.0), imu, wheel(0.2), wheel(1.5), across_a_restart]);
        let times: Vec<f64> = sequence.odometry.iter().map(|o| o.time_s).collect();
        assert_eq!(times, [1.0, 1.5, 2.0]);
        assert_eq!(sequence.imu[0].orientation_wxyz, NO_ORIENTATION_WXYZ);
        assert_eq!(
            counts,
            ToSequenceCounts {
                time_backwards: 1,
                without_orientation: 1,
                extrapolated_wheel: 1,
            }
        );
    }

    /// An encoder reading at `tick` of `count`, through `decoder`: (s, m, uncounted m).
    fn wheel(decoder: &mut BoardDecoder, tick: u64, count: i64) -> (f64, f64, f64) {
        let sample = BoardMessage::EncoderSample(groundenc_protocol::EncoderSample {
            tick,
            count,
            last_edge_tick: 0,
            illegal_transitions: 0,
        });
        match decoder.decode(&sample).next() {
            Some(Measurement::Wheel {
                time_s,
                distance_m,
                uncounted_m,
            }) => (time_s, distance_m, uncounted_m),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_board_that_reboots_mid_stream_stays_one_stream_its_wheel_extrapolated() {
        use groundenc_protocol::{Configure, Hello};
        let mut decoder = BoardDecoder::new(BoardUnits::new(&Configure::default(), 1e6).unwrap());
        let hello = BoardMessage::Hello(Hello::for_this_build("b", "0", 1_000_000).unwrap());
        assert_eq!(decoder.decode(&hello).next(), None);
        // 8192 counts per metre, at 0.5 m/s.
        assert_eq!(wheel(&mut decoder, 750_000, 3072), (0.75, 0.375, 0.0));
        assert_eq!(wheel(&mut decoder, 1_000_000, 4096), (1.0, 0.5, 0.0));
        assert_eq!(decoder.restarts(), 0);
        // Rebooted: its clock and its count start again; 0.2 s after boot it has counted
        // 410. Time goes on from the latest before, the distance at the speed before.
        assert_eq!(decoder.decode(&hello).next(), None);
        assert_eq!(decoder.restarts(), 1);
        // Its Hello at the host's Start is the same restart.
        assert_eq!(decoder.decode(&hello).next(), None);
        assert_eq!(decoder.restarts(), 1);
        let (time_s, distance_m, uncounted_m) = wheel(&mut decoder, 200_000, 410);
        assert!((time_s - 1.2).abs() < 1e-12, "{time_s}");
        assert!((distance_m - 0.6).abs() < 1e-12, "{distance_m}");
        assert!((uncounted_m - RESTART_SPEED_SIGMA_MPS * 0.2).abs() < 1e-12);
        // Later readings count on from there, as counted.
        let (time_s, distance_m, uncounted_m) = wheel(&mut decoder, 400_000, 1229);
        assert!((time_s - 1.4).abs() < 1e-12, "{time_s}");
        assert!((distance_m - (0.6 + 819.0 / 8192.0)).abs() < 1e-12);
        assert_eq!(uncounted_m, 0.0);
    }

    /// An IMU sample stamped at board `tick`, taken at the IMU's `fine` time.
    fn imu_at(decoder: &mut BoardDecoder, tick: u64, fine: u32) -> f64 {
        let sample = BoardMessage::ImuSample(groundenc_protocol::ImuSample {
            tick,
            accel_mps2: [0.0, 0.0, 9.81],
            gyro_radps: [0.0; 3],
            orientation_wxyz: None,
            device_time: Some(fine),
            status: 0,
        });
        decoder.decode(&sample).next().expect("a sample").time_s()
    }

    #[test]
    fn imu_samples_are_timed_by_the_imus_own_clock_through_a_backlog_and_its_wrap() {
        let units = BoardUnits::new(&groundenc_protocol::Configure::default(), 1e6).unwrap();
        let mut decoder = BoardDecoder::new(units);
        // 200 Hz for 20 s, the IMU's clock wrapping after 1 s; the board 50 ppm fast. Each
        // sample arrives 0.7 ms after it was taken, but from 5 s a second's backlog builds
        // (the board stalled) and drains over the next 4 s.
        let start_fine = u32::MAX - 10_000;
        for i in 0..4000u32 {
            let true_s = f64::from(i) * 0.005;
            let backlog_s = match true_s {
                t if (5.0..6.0).contains(&t) => t - 5.0,
                t if (6.0..10.0).contains(&t) => 1.0 - (t - 6.0) / 4.0,
                _ => 0.0,
            };
            let stamped_s = (true_s + 0.0007 + backlog_s) * (1.0 + 50e-6);
            let fine = start_fine.wrapping_add(i * 50);
            let time_s = imu_at(&mut decoder, (stamped_s * 1e6).round() as u64, fine);
            // Placed within the least delay and the drift allowed over the backlog's 5 s,
            // not a second late.
            let error_s = time_s - true_s * (1.0 + 50e-6);
            let bound_s = 0.0007 + IMU_CLOCK_DRIFT * 5.0 + 1e-6;
            assert!(
                (0.0..bound_s).contains(&error_s),
                "sample {i}: {error_s} s off"
            );
        }
        // The IMU restarted (its clock went back): the next sample is placed by its stamp.
        assert_eq!(imu_at(&mut decoder, 21_000_000, 0), 21.0);
    }

    #[test]
    fn an_increment_becomes_its_two_held_halves_timed_from_its_start() {
        use groundenc_protocol::{Configure, ImuIncrement};
        let mut decoder = BoardDecoder::new(BoardUnits::new(&Configure::default(), 1e6).unwrap());
        let increment = |interval_ticks| {
            BoardMessage::ImuIncrement(ImuIncrement {
                start_tick: 2_000_000,
                interval_ticks,
                delta_theta_rad: [0.0, 0.0, 0.01],
                delta_v_mps: [0.0, 0.0, 0.0981],
                delta_p_m: [0.0, 0.0, 4.905e-4],
                samples: 4,
                orientation_wxyz: Some([1.0, 0.0, 0.0, 0.0]),
                status: 0,
            })
        };
        let halves: Vec<_> = decoder.decode(&increment(10_000)).collect();
        let times: Vec<_> = halves.iter().map(Measurement::time_s).collect();
        assert_eq!(times, [2.0, 2.005]);
        let Measurement::Imu {
            accel_mps2,
            gyro_radps,
            orientation_wxyz,
            ..
        } = &halves[0]
        else {
            panic!("{halves:?}")
        };
        // A steady 9.81 m/s² and 1 rad/s about z: both halves hold them.
        assert!((accel_mps2[2] - 9.81).abs() < 1e-3, "{accel_mps2:?}");
        assert!((gyro_radps[2] - 1.0).abs() < 1e-6, "{gyro_radps:?}");
        // The orientation is the start's, the first half's time.
        assert!(orientation_wxyz.is_some());
        assert!(matches!(
            halves[1],
            Measurement::Imu {
                orientation_wxyz: None,
                ..
            }
        ));
        assert_eq!(
            decoder.decode(&increment(0)).count(),
            0,
            "an empty interval"
        );
    }

    #[test]
    fn board_ticks_and_counts_become_seconds_and_metres() {
        use groundenc_protocol::{Configure, EncoderSample};
        let units = BoardUnits::new(&Configure::default(), 1e6).unwrap();
        // 1024 lines ×4 on a 0.5 m wheel: 8192 counts per metre.
        assert_eq!(units.counts_per_m, 8192.0);
        let mut decoder = BoardDecoder::new(units);
        let mut m = decoder.decode(&BoardMessage::EncoderSample(EncoderSample {
            tick: 2_500_000,
            count: 4096,
            last_edge_tick: 0,
            illegal_transitions: 0,
        }));
        assert_eq!(
            m.next(),
            Some(Measurement::Wheel {
                time_s: 2.5,
                distance_m: 0.5,
                uncounted_m: 0.0
            })
        );
        let no_wheel = Configure {
            wheel_circumference_m: 0.0,
            ..Configure::default()
        };
        assert!(matches!(
            BoardUnits::new(&no_wheel, 1e6),
            Err(UnitsError::Encoder { .. })
        ));
        assert_eq!(
            BoardUnits::new(&Configure::default(), 0.0),
            Err(UnitsError::ClockRate(0.0))
        );
    }
}
