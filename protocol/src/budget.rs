//! The link budget: what the nominal sensor mix costs on the wire.
//!
//! [`SensorMix`] produces the messages of a mix in time order (plausible values, so varints
//! are sized as in the field), and [`LinkBudget::measure`] packs them into frames the way the
//! board does, one frame per flush interval, to give wire bytes per second and overhead.

use crate::framing::{FrameBuilder, MAX_FRAME_LEN};
use crate::messages::*;
use crate::Hello;

/// Message rates of a sensor mix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorMix {
    /// GPR traces per second.
    pub gpr_hz: u32,
    /// Samples per trace.
    pub gpr_points: usize,
    /// IMU samples per second.
    pub imu_hz: u32,
    /// What goes on the wire of the IMU: every sample, or increments.
    pub imu_output: ImuOutput,
    /// Encoder samples per second.
    pub encoder_hz: u32,
    /// Stats reports per second.
    pub stats_hz: u32,
    /// Board clock, ticks per second.
    pub clock_hz: u32,
}

/// The mix the link is sized for: 201-sample traces at 20 Hz, IMU at 400 Hz (twice the rig's
/// MTi-30 rate, for headroom), encoder at 200 Hz, stats at 1 Hz, on a 25 MHz clock.
pub const NOMINAL_MIX: SensorMix = SensorMix {
    gpr_hz: 20,
    gpr_points: 201,
    imu_hz: 400,
    imu_output: ImuOutput::Samples,
    encoder_hz: 200,
    stats_hz: 1,
    clock_hz: 25_000_000,
};

/// The nominal mix with the IMU integrated on the board into increments at 100 Hz.
pub const NOMINAL_MIX_WITH_INCREMENTS: SensorMix = SensorMix {
    imu_output: ImuOutput::Increments { rate_hz: 100 },
    ..NOMINAL_MIX
};

impl SensorMix {
    /// The `Hello` and then `duration_s` seconds of messages, in time order, with their tick.
    pub fn messages(&self, duration_s: f64) -> impl Iterator<Item = (u64, Envelope<BoardMessage>)> {
        let end_tick = (duration_s * f64::from(self.clock_hz)) as u64;
        let hello = Hello::for_this_build("nominal-mix", env!("CARGO_PKG_VERSION"), self.clock_hz)
            .map(|h| {
                (
                    0,
                    Envelope {
                        seq: 0,
                        message: BoardMessage::Hello(h),
                    },
                )
            });
        let mix = *self;
        let imu_messages_hz = match self.imu_output {
            ImuOutput::Samples => self.imu_hz,
            ImuOutput::Increments { rate_hz } => u32::from(rate_hz),
        };
        let rates = [self.encoder_hz, imu_messages_hz, self.gpr_hz, self.stats_hz];
        let mut next_index = [0u64; 4];
        let samples = std::iter::from_fn(move || {
            // The stream whose next message is earliest (ties: in the order of `rates`).
            let (stream, tick) = rates
                .iter()
                .enumerate()
                .filter(|(_, &hz)| hz > 0)
                .map(|(s, &hz)| (s, next_index[s] * u64::from(mix.clock_hz) / u64::from(hz)))
                .min_by_key(|&(s, tick)| (tick, s))?;
            if tick >= end_tick {
                return None;
            }
            let k = next_index[stream];
            next_index[stream] += 1;
            let seq = k as u32;
            let message = match stream {
                0 => mix.encoder_sample(tick),
                1 => mix.imu_message(tick, k),
                2 => mix.gpr_trace(tick, k),
                _ => mix.stats(tick, k),
            };
            Some((tick, Envelope { seq, message }))
        });
        hello.into_iter().chain(samples)
    }

    /// Wheel counts of a cart at 0.8 m/s with 4096 counts per 0.5 m revolution.
    fn count_at(&self, tick: u64) -> i64 {
        (tick as f64 / f64::from(self.clock_hz) * 0.8 / 0.5 * 4096.0) as i64
    }

    fn encoder_sample(&self, tick: u64) -> BoardMessage {
        BoardMessage::EncoderSample(EncoderSample {
            tick,
            count: self.count_at(tick),
            last_edge_tick: tick.saturating_sub(3_000),
            illegal_transitions: 0,
        })
    }

    fn imu_message(&self, tick: u64, k: u64) -> BoardMessage {
        let t = k as f32 * 0.013;
        let accel_mps2 = [0.2 * t.sin(), 0.05 * t.cos(), 9.806 + 0.01 * t.sin()];
        let gyro_radps = [0.001 * t.cos(), -0.002 * t.sin(), 0.05 * t.sin()];
        let orientation_wxyz = Some([t.cos(), 0.0, 0.0, t.sin()]);
        let status = 0x0000_0003;
        match self.imu_output {
            ImuOutput::Samples => BoardMessage::ImuSample(ImuSample {
                tick,
                accel_mps2,
                gyro_radps,
                orientation_wxyz,
                device_time: Some((tick / 2_500) as u32),
                status,
            }),
            ImuOutput::Increments { rate_hz } => {
                let interval_s = 1.0 / f32::from(rate_hz.max(1));
                BoardMessage::ImuIncrement(ImuIncrement {
                    start_tick: tick,
                    interval_ticks: self.clock_hz / u32::from(rate_hz.max(1)),
                    delta_theta_rad: gyro_radps.map(|w| w * interval_s),
                    delta_v_mps: accel_mps2.map(|a| a * interval_s),
                    delta_p_m: accel_mps2.map(|a| 0.5 * a * interval_s * interval_s),
                    samples: (self.imu_hz / u32::from(rate_hz.max(1))) as u16,
                    orientation_wxyz,
                    status,
                })
            }
        }
    }

    fn gpr_trace(&self, tick: u64, k: u64) -> BoardMessage {
        let mut samples = TraceSamples::default();
        for i in 0..self.gpr_points.min(MAX_TRACE_SAMPLES) {
            // A decaying 500 MHz-like ringing: full-scale values, as a Noggin trace has.
            let x = i as f32 * 0.35 + k as f32 * 0.01;
            let v = 30_000.0 * (-(i as f32) / 60.0).exp() * x.sin();
            let _ = samples.push(v as i16);
        }
        BoardMessage::GprTrace(GprTrace {
            trigger_tick: tick,
            trace_index: k as u32,
            encoder_count: self.count_at(tick),
            samples,
        })
    }

    fn stats(&self, tick: u64, k: u64) -> BoardMessage {
        BoardMessage::Stats(Stats {
            tick,
            frames_sent: (k * 100) as u32,
            ..Stats::default()
        })
    }
}

/// One frame as it goes on the wire, with the messages it carries.
#[derive(Debug, Clone, PartialEq)]
pub struct PackedFrame {
    /// The frame's bytes, delimiter included.
    pub wire: Vec<u8>,
    /// Postcard bytes of its messages.
    pub payload_len: usize,
    /// The messages, in order.
    pub messages: Vec<Envelope<BoardMessage>>,
}

/// Packs timed messages into frames as the board does: a frame closes when the next message
/// would not fit, or when that message comes `flush_interval_s` or more after the frame opened.
pub fn pack_frames(
    messages: impl IntoIterator<Item = (u64, Envelope<BoardMessage>)>,
    clock_hz: u32,
    flush_interval_s: f64,
) -> impl Iterator<Item = PackedFrame> {
    let flush_ticks = (flush_interval_s * f64::from(clock_hz)) as u64;
    let mut messages = messages.into_iter().peekable();
    let mut wire = [0u8; MAX_FRAME_LEN];
    std::iter::from_fn(move || {
        let mut frame = FrameBuilder::new();
        let mut packed = Vec::new();
        let mut opened_at = None;
        while let Some((tick, envelope)) = messages.peek() {
            let opened = *opened_at.get_or_insert(*tick);
            if !packed.is_empty() && *tick >= opened + flush_ticks {
                break;
            }
            if frame.push(envelope).is_err() {
                // Cannot loop forever: the largest message fits an empty frame (a test checks).
                if packed.is_empty() {
                    messages.next();
                    continue;
                }
                break;
            }
            packed.extend(messages.next().map(|(_, e)| e));
        }
        if packed.is_empty() {
            return None;
        }
        let payload_len = frame.payload_len();
        // Cannot fail: `wire` holds the largest frame.
        let n = frame.finish(&mut wire).unwrap_or(0);
        Some(PackedFrame {
            wire: wire[..n].to_vec(),
            payload_len,
            messages: packed,
        })
    })
}

/// What a stretch of traffic costs on the wire.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LinkBudget {
    /// Seconds of traffic measured.
    pub duration_s: f64,
    /// Messages sent.
    pub messages: u64,
    /// Frames sent.
    pub frames: u64,
    /// Postcard bytes of the messages themselves.
    pub payload_bytes: u64,
    /// Bytes on the wire: payload plus CRC, COBS and delimiters.
    pub wire_bytes: u64,
}

impl LinkBudget {
    /// Packs `mix`'s messages as the board does (see [`pack_frames`]) and adds up the bytes.
    pub fn measure(mix: &SensorMix, duration_s: f64, flush_interval_s: f64) -> Self {
        let frames = pack_frames(mix.messages(duration_s), mix.clock_hz, flush_interval_s);
        frames.fold(
            LinkBudget {
                duration_s,
                ..Self::default()
            },
            |mut budget, frame| {
                budget.messages += frame.messages.len() as u64;
                budget.frames += 1;
                budget.payload_bytes += frame.payload_len as u64;
                budget.wire_bytes += frame.wire.len() as u64;
                budget
            },
        )
    }

    /// Wire bytes per second.
    pub fn wire_bytes_per_s(&self) -> f64 {
        self.wire_bytes as f64 / self.duration_s
    }

    /// Share of a UART at `baud` (8N1: ten bits a byte) that the traffic fills; above 1 it
    /// does not fit.
    pub fn share_of_baud(&self, baud: u32) -> f64 {
        self.wire_bytes_per_s() * 10.0 / f64::from(baud)
    }

    /// Framing bytes over payload bytes: (wire − payload) / payload.
    pub fn overhead(&self) -> f64 {
        (self.wire_bytes - self.payload_bytes) as f64 / self.payload_bytes as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mix_has_each_stream_at_its_rate_in_time_order() {
        let messages: Vec<_> = NOMINAL_MIX.messages(2.0).collect();
        let count = |s: Stream| {
            messages
                .iter()
                .filter(|(_, e)| e.message.stream() == s)
                .count()
        };
        assert_eq!(count(Stream::Hello), 1);
        assert_eq!(count(Stream::Gpr), 40);
        assert_eq!(count(Stream::Imu), 800);
        assert_eq!(count(Stream::Encoder), 400);
        assert_eq!(count(Stream::Stats), 2);
        assert!(messages.windows(2).all(|w| w[0].0 <= w[1].0));
    }

    #[test]
    fn increments_at_100_hz_cost_a_fraction_of_400_hz_samples() {
        let samples = LinkBudget::measure(&NOMINAL_MIX, 10.0, 0.01);
        let increments = LinkBudget::measure(&NOMINAL_MIX_WITH_INCREMENTS, 10.0, 0.01);
        assert_eq!(increments.messages, 1 + 10 * (20 + 100 + 200 + 1));
        // An increment is about a sample's size: a quarter of the messages, a quarter of
        // the bytes, and the traces stay.
        let imu_saved = samples.wire_bytes - increments.wire_bytes;
        assert!(
            imu_saved > samples.wire_bytes / 4,
            "{samples:?} {increments:?}"
        );
        assert!(increments.share_of_baud(460_800) < 0.5, "{increments:?}");
    }

    #[test]
    fn packing_adds_little_over_the_payload() {
        let budget = LinkBudget::measure(&NOMINAL_MIX, 10.0, 0.01);
        assert_eq!(budget.messages, 1 + 10 * (20 + 400 + 200 + 1));
        assert!(
            budget.frames >= 1000,
            "at least one frame per 10 ms: {budget:?}"
        );
        assert!(budget.overhead() < 0.03, "{budget:?}");
        // One frame per message would cost at least 6 bytes per message.
        let unpacked = LinkBudget::measure(&NOMINAL_MIX, 10.0, 0.0);
        assert_eq!(unpacked.frames, unpacked.messages);
        assert!(unpacked.wire_bytes - unpacked.payload_bytes >= 6 * unpacked.messages);
    }
}
