//! Every message on the link, board → host first, then host → board.
//!
//! Times on the board are *ticks* of its one monotonic clock (`Hello::clock_hz` per second,
//! extended to 64 bits by the firmware), so encoder, IMU and GPR samples share a time base.
//! Each message travels in an [`Envelope`] whose sequence number counts per [`Stream`], so the
//! host can tell exactly which stream lost what.

use heapless::{String, Vec};
use postcard_schema::Schema;
use serde::{Deserialize, Serialize};

/// Most samples one GPR trace can carry (the Noggin sends 201; other radars up to 512).
pub const MAX_TRACE_SAMPLES: usize = 512;
/// Longest board name in [`Hello`], in bytes of UTF-8.
pub const MAX_BOARD_NAME_LEN: usize = 24;
/// Longest firmware version string in [`Hello`], in bytes of UTF-8.
pub const MAX_FIRMWARE_VERSION_LEN: usize = 16;

/// A message with its sequence number.
///
/// Board messages count per [`Stream`] (wrapping at `u32::MAX`); host commands count once for
/// the host, and the board's [`Ack`]/[`Nack`] name the command by that number.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, PartialEq)]
pub struct Envelope<M> {
    /// Position of this message in its stream.
    pub seq: u32,
    /// The message itself.
    pub message: M,
}

/// The board → host streams, each with its own sequence counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Stream {
    /// [`Hello`] announcements.
    Hello,
    /// [`EncoderSample`]s.
    Encoder,
    /// [`ImuSample`]s or [`ImuIncrement`]s (as `Configure::imu_output` asks).
    Imu,
    /// [`GprTrace`]s.
    Gpr,
    /// [`TimeSync`] answers to pings.
    TimeSync,
    /// [`Stats`] reports.
    Stats,
    /// [`Ack`] and [`Nack`] replies to commands.
    Reply,
}

impl Stream {
    /// Every stream, in the order of their indices.
    pub const ALL: [Stream; 7] = [
        Stream::Hello,
        Stream::Encoder,
        Stream::Imu,
        Stream::Gpr,
        Stream::TimeSync,
        Stream::Stats,
        Stream::Reply,
    ];

    /// A dense index, `0..Stream::ALL.len()`, for per-stream tables.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The stream's name as logs and reports print it.
    pub const fn name(self) -> &'static str {
        match self {
            Stream::Hello => "hello",
            Stream::Encoder => "encoder",
            Stream::Imu => "imu",
            Stream::Gpr => "gpr",
            Stream::TimeSync => "time_sync",
            Stream::Stats => "stats",
            Stream::Reply => "reply",
        }
    }
}

/// Everything the board sends.
// A trace is large beside the rest, but without an allocator there is no boxing it; the board
// queues each stream's own type and builds a `BoardMessage` only to encode it.
#[allow(clippy::large_enum_variant)]
#[derive(Serialize, Deserialize, Schema, Debug, Clone, PartialEq)]
pub enum BoardMessage {
    /// Sent at boot and after every `Start`: who is talking, and in which dialect.
    Hello(Hello),
    /// One reading of the wheel encoder.
    EncoderSample(EncoderSample),
    /// One IMU sample, timestamped on the board's clock.
    ImuSample(ImuSample),
    /// One GPR trace with the encoder count at its trigger.
    GprTrace(GprTrace),
    /// The answer to a [`Ping`].
    TimeSync(TimeSync),
    /// Health counters, sent periodically.
    Stats(Stats),
    /// A command was accepted.
    Ack(Ack),
    /// A command was refused.
    Nack(Nack),
    /// The IMU integrated over an interval on the board, instead of its samples.
    ImuIncrement(ImuIncrement),
}

impl BoardMessage {
    /// The stream this message is counted in.
    pub const fn stream(&self) -> Stream {
        match self {
            BoardMessage::Hello(_) => Stream::Hello,
            BoardMessage::EncoderSample(_) => Stream::Encoder,
            BoardMessage::ImuSample(_) | BoardMessage::ImuIncrement(_) => Stream::Imu,
            BoardMessage::GprTrace(_) => Stream::Gpr,
            BoardMessage::TimeSync(_) => Stream::TimeSync,
            BoardMessage::Stats(_) => Stream::Stats,
            BoardMessage::Ack(_) | BoardMessage::Nack(_) => Stream::Reply,
        }
    }
}

/// The board's introduction; the host refuses to go on when the dialect differs.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, PartialEq)]
pub struct Hello {
    /// [`crate::PROTOCOL_VERSION`] the firmware was built with.
    pub protocol_version: u16,
    /// [`crate::SCHEMA_KEY`] the firmware was built with: a hash of every message type.
    pub schema_key: [u8; 8],
    /// Which board this is, e.g. `qemu-mps2-an386` or `nucleo-f446re`.
    pub board: String<MAX_BOARD_NAME_LEN>,
    /// The firmware's version, e.g. `0.1.0`.
    pub firmware_version: String<MAX_FIRMWARE_VERSION_LEN>,
    /// Ticks per second of the board clock that stamps every sample.
    pub clock_hz: u32,
}

/// A wheel-encoder reading.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, PartialEq)]
pub struct EncoderSample {
    /// When the count was read, in board ticks.
    pub tick: u64,
    /// Quadrature count since `Start` (×4 decoding: four counts per encoder line), signed so
    /// that reversing is visible.
    pub count: i64,
    /// When the last edge was seen, in board ticks: gives a velocity finer than the sample rate.
    pub last_edge_tick: u64,
    /// Illegal quadrature transitions (both channels changed at once) since `Start`.
    pub illegal_transitions: u32,
}

/// One IMU sample.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, PartialEq)]
pub struct ImuSample {
    /// When the sample's message began to arrive, corrected for its transmission time, in ticks.
    pub tick: u64,
    /// Specific force in the IMU frame, m/s².
    pub accel_mps2: [f32; 3],
    /// Angular rate in the IMU frame, rad/s.
    pub gyro_radps: [f32; 3],
    /// Orientation quaternion (w, x, y, z) when the IMU reports one.
    pub orientation_wxyz: Option<[f32; 4]>,
    /// The IMU's own sample time when it reports one (XSENS SampleTimeFine, 10 kHz).
    pub device_time: Option<u32>,
    /// The IMU's status word (XSENS StatusWord), 0 when it has none.
    pub status: u32,
}

/// The IMU's rates integrated on the board over an interval, coning- and sculling-corrected
/// (the strapdown increments an MTi's own Δq/Δv output gives): what a preintegration takes.
///
/// Each sample's rates hold until the next sample (as the host integrates raw samples), so
/// an increment covers its samples from `start_tick` to the tick of the sample after its
/// last; the next increment starts there, unless the IMU fell silent in between.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, PartialEq)]
pub struct ImuIncrement {
    /// The interval's start: the tick of its first sample.
    pub start_tick: u64,
    /// The interval's length, ticks.
    pub interval_ticks: u32,
    /// Rotation vector from the IMU frame at the end to the frame at the start, rad.
    pub delta_theta_rad: [f32; 3],
    /// Change of velocity from specific force, in the IMU frame at the start, m/s.
    pub delta_v_mps: [f32; 3],
    /// Change of position from specific force, from rest, in the IMU frame at the start, m:
    /// when within the interval the force acted, which `delta_v_mps` alone does not say.
    pub delta_p_m: [f32; 3],
    /// IMU samples integrated.
    pub samples: u16,
    /// The orientation quaternion (w, x, y, z) at the start, the first sample's, when the
    /// IMU reports one: the attitude the increment turns from.
    pub orientation_wxyz: Option<[f32; 4]>,
    /// The samples' status words, or-ed together.
    pub status: u32,
}

/// One GPR trace.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, PartialEq)]
pub struct GprTrace {
    /// When the trace was requested from the radar, in board ticks.
    pub trigger_tick: u64,
    /// Traces requested since `Start`, counting ones that timed out.
    pub trace_index: u32,
    /// Encoder count at the trigger.
    pub encoder_count: i64,
    /// The radar's samples.
    pub samples: TraceSamples,
}

/// A trace's samples as signed 16-bit values, at most [`MAX_TRACE_SAMPLES`].
///
/// On the wire they are a postcard byte array of big-endian `i16` (two bytes each, as the
/// Noggin sends them), so a trace's size does not depend on its amplitudes and the firmware
/// copies the radar's reply without converting it.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct TraceSamples {
    be_bytes: Vec<u8, { 2 * MAX_TRACE_SAMPLES }>,
}

/// A trace would hold more than [`MAX_TRACE_SAMPLES`] samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("a trace holds at most {max} samples, got {got}", max = MAX_TRACE_SAMPLES)]
pub struct TooManySamples {
    /// How many samples were offered.
    pub got: usize,
}

impl TraceSamples {
    /// Samples from values.
    pub fn from_samples(samples: &[i16]) -> Result<Self, TooManySamples> {
        let mut out = Self::default();
        for &s in samples {
            out.push(s)?;
        }
        Ok(out)
    }

    /// Samples from the radar's big-endian bytes (an odd trailing byte is refused).
    pub fn from_be_bytes(bytes: &[u8]) -> Result<Self, TooManySamples> {
        if bytes.len() % 2 != 0 || bytes.len() > 2 * MAX_TRACE_SAMPLES {
            return Err(TooManySamples {
                got: bytes.len().div_ceil(2),
            });
        }
        let mut be_bytes = Vec::new();
        // Cannot fail: the length was checked against the capacity above.
        let _ = be_bytes.extend_from_slice(bytes);
        Ok(Self { be_bytes })
    }

    /// Appends one sample.
    pub fn push(&mut self, sample: i16) -> Result<(), TooManySamples> {
        self.be_bytes
            .extend_from_slice(&sample.to_be_bytes())
            .map_err(|_| TooManySamples {
                got: self.len() + 1,
            })
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.be_bytes.len() / 2
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.be_bytes.is_empty()
    }

    /// Sample `i`, if there is one.
    pub fn get(&self, i: usize) -> Option<i16> {
        let b = self.be_bytes.get(2 * i..2 * i + 2)?;
        Some(i16::from_be_bytes([b[0], b[1]]))
    }

    /// The samples in order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = i16> + '_ {
        self.be_bytes
            .chunks_exact(2)
            .map(|b| i16::from_be_bytes([b[0], b[1]]))
    }

    /// The samples as the radar sent them: big-endian pairs of bytes.
    pub fn as_be_bytes(&self) -> &[u8] {
        &self.be_bytes
    }
}

impl Serialize for TraceSamples {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_bytes(&self.be_bytes)
    }
}

impl<'de> Deserialize<'de> for TraceSamples {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct BytesVisitor;
        impl serde::de::Visitor<'_> for BytesVisitor {
            type Value = TraceSamples;
            fn expecting(&self, f: &mut core::fmt::Formatter) -> core::fmt::Result {
                write!(
                    f,
                    "an even number of bytes, at most {}",
                    2 * MAX_TRACE_SAMPLES
                )
            }
            fn visit_bytes<E: serde::de::Error>(self, v: &[u8]) -> Result<Self::Value, E> {
                TraceSamples::from_be_bytes(v).map_err(|_| E::invalid_length(v.len(), &self))
            }
        }
        deserializer.deserialize_bytes(BytesVisitor)
    }
}

impl Schema for TraceSamples {
    const SCHEMA: &'static postcard_schema::schema::NamedType =
        &postcard_schema::schema::NamedType {
            name: "TraceSamples",
            ty: &postcard_schema::schema::DataModelType::ByteArray,
        };
}

/// The board's answer to a [`Ping`]: the four timestamps of a two-way time transfer.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, PartialEq)]
pub struct TimeSync {
    /// Sequence number of the ping answered.
    pub ping_seq: u32,
    /// The host's send time copied from the ping, in host nanoseconds.
    pub host_send_ns: u64,
    /// When the ping's frame was complete on the board, in ticks.
    pub board_receive_tick: u64,
    /// When the frame carrying this answer started to leave the board (handed to the UART
    /// or its DMA), in ticks.
    pub board_send_tick: u64,
}

/// Frames the board had to drop, per stream, because the host link could not keep up.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Default, PartialEq)]
pub struct DropCounts {
    /// Encoder samples dropped.
    pub encoder: u32,
    /// IMU samples dropped.
    pub imu: u32,
    /// GPR traces dropped (the last to go).
    pub gpr: u32,
    /// Every other message dropped.
    pub other: u32,
}

/// Health counters since `Start`.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Default, PartialEq)]
pub struct Stats {
    /// When the report was made, in ticks.
    pub tick: u64,
    /// Frames written to the host link.
    pub frames_sent: u32,
    /// Messages dropped before they reached the link.
    pub dropped: DropCounts,
    /// Bytes lost by the receivers, all ports together: UART overruns (a byte each, at least)
    /// and bytes a circular DMA overwrote before the board read them.
    pub uart_overruns: u32,
    /// IMU messages with a bad checksum.
    pub imu_checksum_errors: u32,
    /// IMU messages that were broken or not understood.
    pub imu_malformed: u32,
    /// GPR trace requests the radar never answered in time.
    pub gpr_timeouts: u32,
    /// GPR replies of the wrong length or form.
    pub gpr_malformed: u32,
    /// Illegal quadrature transitions.
    pub encoder_illegal_transitions: u32,
    /// Host frames that failed their CRC or did not decode.
    pub host_frame_errors: u32,
}

/// A command was carried out.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, PartialEq)]
pub struct Ack {
    /// Sequence number of the command.
    pub command_seq: u32,
}

/// A command was refused.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, PartialEq)]
pub struct Nack {
    /// Sequence number of the command, when its frame could be read at all.
    pub command_seq: Option<u32>,
    /// Why.
    pub reason: NackReason,
}

/// Why the board refused a command.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq)]
pub enum NackReason {
    /// The frame failed its CRC, was cut short or did not decode.
    Undecodable,
    /// A [`Configure`] field is out of range.
    InvalidConfig(ConfigField),
    /// The command is not allowed while streaming (stop first).
    Busy,
    /// This board cannot do what was asked (for example a pulse trigger with no pin for it).
    Unsupported,
}

/// Everything the host sends.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, PartialEq)]
pub enum HostMessage {
    /// Set the acquisition parameters (only while stopped).
    Configure(Configure),
    /// Start streaming; the board answers with `Ack` then `Hello`.
    Start,
    /// Stop streaming.
    Stop,
    /// Ask for a [`TimeSync`].
    Ping(Ping),
}

/// How GPR traces are triggered.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq)]
pub enum TraceTrigger {
    /// A trace each time the wheel has advanced this far (the paper's rig).
    Distance {
        /// Along-track spacing between traces, metres.
        spacing_m: f32,
    },
    /// A trace at a fixed rate, whatever the motion.
    Periodic {
        /// Traces per second.
        rate_hz: f32,
    },
}

/// How the board asks the radar for a trace.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq)]
pub enum TriggerOutput {
    /// Send `T\r` on the radar's serial port and read the reply (Noggin).
    Serial,
    /// Pulse a GPIO for radars with a trigger input; the samples come another way.
    Pulse,
}

/// What the board sends of the IMU.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImuOutput {
    /// Every sample, as [`ImuSample`]s.
    Samples,
    /// [`ImuIncrement`]s at this rate, integrated from every sample.
    Increments {
        /// Increments per second; at most `imu_rate_hz`.
        rate_hz: u16,
    },
}

/// Acquisition parameters. [`Configure::default`] is the paper's rig.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, PartialEq)]
pub struct Configure {
    /// When traces are taken.
    pub trace_trigger: TraceTrigger,
    /// How the radar is triggered.
    pub trigger_output: TriggerOutput,
    /// Samples per trace the radar is set to.
    pub gpr_points: u16,
    /// IMU output rate, Hz.
    pub imu_rate_hz: u16,
    /// How often the encoder count is sampled and sent, Hz.
    pub encoder_rate_hz: u16,
    /// Encoder lines per revolution (pulses per revolution of one channel).
    pub encoder_ppr: u16,
    /// Wheel circumference, metres.
    pub wheel_circumference_m: f32,
    /// Host link baud rate.
    pub host_baud: u32,
    /// GPR serial baud rate.
    pub gpr_baud: u32,
    /// IMU serial baud rate.
    pub imu_baud: u32,
    /// Samples or increments.
    pub imu_output: ImuOutput,
}

impl Default for Configure {
    fn default() -> Self {
        Self {
            trace_trigger: TraceTrigger::Distance { spacing_m: 0.02 },
            trigger_output: TriggerOutput::Serial,
            gpr_points: 201,
            imu_rate_hz: 200,
            encoder_rate_hz: 200,
            encoder_ppr: 1024,
            wheel_circumference_m: 0.5,
            host_baud: 921_600,
            gpr_baud: 115_200,
            imu_baud: 921_600,
            imu_output: ImuOutput::Samples,
        }
    }
}

/// The [`Configure`] field that was out of range.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ConfigField {
    /// Trace spacing must be finite and in 1 mm ..= 10 m.
    #[error("trace_trigger.spacing_m must be finite and within 0.001..=10 m")]
    TraceSpacing,
    /// Trace rate must be finite and in 0.1 ..= 1000 Hz.
    #[error("trace_trigger.rate_hz must be finite and within 0.1..=1000 Hz")]
    TraceRate,
    /// GPR points must be in 1 ..= [`MAX_TRACE_SAMPLES`].
    #[error("gpr_points must be within 1..={max}", max = MAX_TRACE_SAMPLES)]
    GprPoints,
    /// IMU rate must be in 1 ..= 2000 Hz.
    #[error("imu_rate_hz must be within 1..=2000")]
    ImuRate,
    /// An increment rate must be in 1 ..= `imu_rate_hz`.
    #[error("imu_output's increment rate_hz must be within 1..=imu_rate_hz")]
    ImuIncrementRate,
    /// Encoder sample rate must be in 1 ..= 10 000 Hz.
    #[error("encoder_rate_hz must be within 1..=10000")]
    EncoderRate,
    /// Encoder PPR must be non-zero.
    #[error("encoder_ppr must be non-zero")]
    EncoderPpr,
    /// Wheel circumference must be finite and in 1 cm ..= 10 m.
    #[error("wheel_circumference_m must be finite and within 0.01..=10 m")]
    WheelCircumference,
    /// Baud rates must be in 1200 ..= 12 000 000.
    #[error("a baud rate must be within 1200..=12000000")]
    Baud,
}

impl Configure {
    /// Checks every field, naming the first that is out of range.
    pub fn validate(&self) -> Result<(), ConfigField> {
        let within = |v: f32, lo: f32, hi: f32| v.is_finite() && (lo..=hi).contains(&v);
        match self.trace_trigger {
            TraceTrigger::Distance { spacing_m } if !within(spacing_m, 0.001, 10.0) => {
                return Err(ConfigField::TraceSpacing)
            }
            TraceTrigger::Periodic { rate_hz } if !within(rate_hz, 0.1, 1000.0) => {
                return Err(ConfigField::TraceRate)
            }
            _ => {}
        }
        if !(1..=MAX_TRACE_SAMPLES as u16).contains(&self.gpr_points) {
            return Err(ConfigField::GprPoints);
        }
        if !(1..=2000).contains(&self.imu_rate_hz) {
            return Err(ConfigField::ImuRate);
        }
        if let ImuOutput::Increments { rate_hz } = self.imu_output {
            if !(1..=self.imu_rate_hz).contains(&rate_hz) {
                return Err(ConfigField::ImuIncrementRate);
            }
        }
        if !(1..=10_000).contains(&self.encoder_rate_hz) {
            return Err(ConfigField::EncoderRate);
        }
        if self.encoder_ppr == 0 {
            return Err(ConfigField::EncoderPpr);
        }
        if !within(self.wheel_circumference_m, 0.01, 10.0) {
            return Err(ConfigField::WheelCircumference);
        }
        let baud_ok = |b: u32| (1200..=12_000_000).contains(&b);
        if !(baud_ok(self.host_baud) && baud_ok(self.gpr_baud) && baud_ok(self.imu_baud)) {
            return Err(ConfigField::Baud);
        }
        Ok(())
    }
}

/// A request for a [`TimeSync`].
#[derive(Serialize, Deserialize, Schema, Debug, Clone, PartialEq)]
pub struct Ping {
    /// The host's clock when the ping was sent, nanoseconds; echoed back.
    pub host_send_ns: u64,
}
