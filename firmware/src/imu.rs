//! The XSENS MTi-30's XBus protocol: MTData2 messages in, IMU samples out.
//!
//! A message is `0xFA 0xFF MID LEN [LEN_HI LEN_LO] DATA… CHECKSUM`: preamble, bus id, message
//! id, a length (0xFF announces a two-byte extended length), and a checksum that makes the
//! sum of every byte after the preamble 0 modulo 256. MTData2 (MID 0x36) data is a list of
//! packets `DATA_ID (u16 BE) SIZE (u8) VALUE…`, values big-endian.

/// XBus preamble.
pub const PREAMBLE: u8 = 0xFA;
/// XBus bus id of the master device.
pub const BUS_ID: u8 = 0xFF;
/// Message id of MTData2.
pub const MID_MTDATA2: u8 = 0x36;
/// Longest MTData2 data field this parser keeps (a full inertial set uses ~80 bytes).
pub const MAX_DATA_LEN: usize = 255;

/// MTData2 data ids (type part, without the format bits in the low nibble).
pub mod data_id {
    /// SampleTimeFine, u32, 10 kHz.
    pub const SAMPLE_TIME_FINE: u16 = 0x1060;
    /// Orientation quaternion (w, x, y, z).
    pub const QUATERNION: u16 = 0x2010;
    /// Acceleration, m/s².
    pub const ACCELERATION: u16 = 0x4020;
    /// Rate of turn, rad/s.
    pub const RATE_OF_TURN: u16 = 0x8020;
    /// StatusWord, u32.
    pub const STATUS_WORD: u16 = 0xE020;
}

/// One IMU sample as parsed from an MTData2 message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuReading {
    /// When the message's first byte began to arrive, in board ticks.
    pub tick: u64,
    /// Acceleration, m/s².
    pub accel_mps2: [f32; 3],
    /// Rate of turn, rad/s.
    pub gyro_radps: [f32; 3],
    /// Quaternion (w, x, y, z), when sent.
    pub orientation_wxyz: Option<[f32; 4]>,
    /// SampleTimeFine, when sent.
    pub sample_time_fine: Option<u32>,
    /// StatusWord, 0 when not sent.
    pub status: u32,
}

/// Counters of what the parser had to skip.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ImuCounters {
    /// Messages whose checksum did not add up.
    pub checksum_errors: u32,
    /// MTData2 messages that were too long, cut short, or lacked acceleration or rate of turn.
    pub malformed: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Preamble,
    BusId,
    MessageId,
    Length,
    LengthHigh,
    LengthLow,
    Data,
    Checksum,
}

/// Streaming XBus parser: takes bytes as the UART delivers them, one at a time or in DMA
/// chunks, and resynchronises on the next preamble after anything it cannot use.
pub struct XbusParser {
    state: State,
    message_id: u8,
    len: usize,
    data: heapless::Vec<u8, MAX_DATA_LEN>,
    // Extended-length data longer than we keep is skipped, then counted malformed.
    overlong: bool,
    sum: u8,
    start_tick: u64,
    byte_ticks: u64,
    counters: ImuCounters,
}

impl XbusParser {
    /// A parser for a UART at `baud` (8N1) on a `clock_hz` board clock.
    pub fn new(baud: u32, clock_hz: u32) -> Self {
        Self {
            state: State::Preamble,
            message_id: 0,
            len: 0,
            data: heapless::Vec::new(),
            overlong: false,
            sum: 0,
            start_tick: 0,
            byte_ticks: u64::from(clock_hz) * 10 / u64::from(baud.max(1)),
            counters: ImuCounters::default(),
        }
    }

    /// Takes bytes whose last one arrived at `last_byte_tick`; calls `sample` for every
    /// complete MTData2 message among them.
    ///
    /// Each byte's arrival is placed one byte-time before the next, and a sample is stamped
    /// one byte-time before its preamble arrived: when the IMU began to send it.
    pub fn push(&mut self, bytes: &[u8], last_byte_tick: u64, mut sample: impl FnMut(ImuReading)) {
        let n = bytes.len() as u64;
        for (i, &byte) in bytes.iter().enumerate() {
            let arrival = last_byte_tick.saturating_sub((n - 1 - i as u64) * self.byte_ticks);
            if let Some(reading) = self.take(byte, arrival) {
                sample(reading);
            }
        }
    }

    /// What was skipped so far.
    pub fn counters(&self) -> ImuCounters {
        self.counters
    }

    fn take(&mut self, byte: u8, arrival: u64) -> Option<ImuReading> {
        match self.state {
            State::Preamble => {
                if byte == PREAMBLE {
                    self.start_tick = arrival.saturating_sub(self.byte_ticks);
                    self.state = State::BusId;
                }
            }
            State::BusId => {
                self.state = match byte {
                    BUS_ID => State::MessageId,
                    // A stray 0xFA: this byte may be the real preamble.
                    PREAMBLE => {
                        self.start_tick = arrival.saturating_sub(self.byte_ticks);
                        State::BusId
                    }
                    _ => State::Preamble,
                };
                self.sum = byte;
            }
            State::MessageId => {
                self.message_id = byte;
                self.sum = self.sum.wrapping_add(byte);
                self.state = State::Length;
            }
            State::Length => {
                self.sum = self.sum.wrapping_add(byte);
                if byte == 0xFF {
                    self.state = State::LengthHigh;
                } else {
                    self.begin_data(usize::from(byte));
                }
            }
            State::LengthHigh => {
                self.sum = self.sum.wrapping_add(byte);
                self.len = usize::from(byte) << 8;
                self.state = State::LengthLow;
            }
            State::LengthLow => {
                self.sum = self.sum.wrapping_add(byte);
                self.begin_data(self.len | usize::from(byte));
            }
            State::Data => {
                self.sum = self.sum.wrapping_add(byte);
                if self.data.push(byte).is_err() {
                    self.overlong = true;
                }
                self.len -= 1;
                if self.len == 0 {
                    self.state = State::Checksum;
                }
            }
            State::Checksum => {
                self.state = State::Preamble;
                if self.sum.wrapping_add(byte) != 0 {
                    self.counters.checksum_errors += 1;
                    return None;
                }
                if self.message_id != MID_MTDATA2 {
                    return None;
                }
                let reading = if self.overlong {
                    None
                } else {
                    parse_mtdata2(&self.data, self.start_tick)
                };
                if reading.is_none() {
                    self.counters.malformed += 1;
                }
                return reading;
            }
        }
        None
    }

    fn begin_data(&mut self, len: usize) {
        self.len = len;
        self.data.clear();
        self.overlong = false;
        self.state = if len == 0 {
            State::Checksum
        } else {
            State::Data
        };
    }
}

/// Reads the packets of an MTData2 data field; `None` when a packet runs past the end, a
/// value has an unexpected size, or acceleration or rate of turn is missing.
fn parse_mtdata2(mut data: &[u8], tick: u64) -> Option<ImuReading> {
    let (mut accel, mut gyro) = (None, None);
    let mut reading = ImuReading {
        tick,
        accel_mps2: [0.0; 3],
        gyro_radps: [0.0; 3],
        orientation_wxyz: None,
        sample_time_fine: None,
        status: 0,
    };
    while !data.is_empty() {
        let [id_hi, id_lo, size, rest @ ..] = data else {
            return None;
        };
        let size = usize::from(*size);
        let value = rest.get(..size)?;
        data = &rest[size..];
        let id = u16::from_be_bytes([*id_hi, *id_lo]);
        // Low two bits: precision (0 = float32, 3 = float64); bits 2-3: coordinate frame.
        let float64 = id & 0x3 == 0x3;
        match id & 0xFFF0 {
            data_id::ACCELERATION => accel = Some(floats::<3>(value, float64)?),
            data_id::RATE_OF_TURN => gyro = Some(floats::<3>(value, float64)?),
            data_id::QUATERNION => reading.orientation_wxyz = Some(floats::<4>(value, float64)?),
            data_id::SAMPLE_TIME_FINE => reading.sample_time_fine = Some(be_u32(value)?),
            data_id::STATUS_WORD => reading.status = be_u32(value)?,
            _ => {}
        }
    }
    reading.accel_mps2 = accel?;
    reading.gyro_radps = gyro?;
    Some(reading)
}

fn be_u32(value: &[u8]) -> Option<u32> {
    Some(u32::from_be_bytes(value.try_into().ok()?))
}

fn floats<const N: usize>(value: &[u8], float64: bool) -> Option<[f32; N]> {
    let width = if float64 { 8 } else { 4 };
    if value.len() != N * width {
        return None;
    }
    let mut out = [0.0; N];
    for (o, chunk) in out.iter_mut().zip(value.chunks_exact(width)) {
        *o = if float64 {
            f64::from_be_bytes(chunk.try_into().ok()?) as f32
        } else {
            f32::from_be_bytes(chunk.try_into().ok()?)
        };
    }
    Some(out)
}

/// Writes `reading` as an XBus MTData2 message (float32 values, ENU frame) into `out` and
/// returns its length: what an MTi-30 sends, for emulators and tests. `out` holds 128 bytes.
pub fn write_mtdata2(reading: &ImuReading, out: &mut [u8; 128]) -> usize {
    let mut data = heapless::Vec::<u8, 123>::new();
    let mut packet = |id: u16, value: &[u8]| {
        // Cannot fail: the largest set of packets is 79 bytes.
        let _ = data.extend_from_slice(&id.to_be_bytes());
        let _ = data.push(value.len() as u8);
        let _ = data.extend_from_slice(value);
    };
    let be_floats = |v: &[f32]| {
        let mut b = [0u8; 16];
        for (chunk, x) in b.chunks_exact_mut(4).zip(v) {
            chunk.copy_from_slice(&x.to_be_bytes());
        }
        b
    };
    if let Some(t) = reading.sample_time_fine {
        packet(data_id::SAMPLE_TIME_FINE, &t.to_be_bytes());
    }
    if let Some(q) = reading.orientation_wxyz {
        packet(data_id::QUATERNION, &be_floats(&q));
    }
    packet(data_id::ACCELERATION, &be_floats(&reading.accel_mps2)[..12]);
    packet(data_id::RATE_OF_TURN, &be_floats(&reading.gyro_radps)[..12]);
    packet(data_id::STATUS_WORD, &reading.status.to_be_bytes());
    out[..4].copy_from_slice(&[PREAMBLE, BUS_ID, MID_MTDATA2, data.len() as u8]);
    out[4..4 + data.len()].copy_from_slice(&data);
    let sum = out[1..4 + data.len()]
        .iter()
        .fold(0u8, |s, &b| s.wrapping_add(b));
    out[4 + data.len()] = 0u8.wrapping_sub(sum);
    5 + data.len()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reading(tick: u64) -> ImuReading {
        ImuReading {
            tick,
            accel_mps2: [0.1, -0.2, 9.81],
            gyro_radps: [0.01, 0.02, -0.03],
            orientation_wxyz: Some([1.0, 0.0, 0.0, 0.0]),
            sample_time_fine: Some(123_456),
            status: 0x3,
        }
    }

    fn parse_all(
        parser: &mut XbusParser,
        bytes: &[u8],
        chunk: usize,
        tick0: u64,
    ) -> std::vec::Vec<ImuReading> {
        let mut out = std::vec::Vec::new();
        let byte_ticks = parser.byte_ticks;
        for (i, c) in bytes.chunks(chunk).enumerate() {
            let last = tick0 + ((i * chunk + c.len()) as u64) * byte_ticks;
            parser.push(c, last, |r| out.push(r));
        }
        out
    }

    #[test]
    fn a_message_round_trips_and_is_stamped_when_it_began_to_arrive() {
        let mut wire = [0u8; 128];
        let n = write_mtdata2(&reading(0), &mut wire);
        // 921600 baud on a 25 MHz clock: 271 ticks a byte.
        for chunk in [1, 7, n] {
            let mut parser = XbusParser::new(921_600, 25_000_000);
            let got = parse_all(&mut parser, &wire[..n], chunk, 1_000_000);
            assert_eq!(got.len(), 1, "chunk {chunk}");
            assert_eq!(
                got[0],
                ImuReading {
                    tick: 1_000_000,
                    ..reading(0)
                },
                "chunk {chunk}"
            );
        }
    }

    #[test]
    fn the_extended_length_form_parses() {
        let mut wire = [0u8; 128];
        let n = write_mtdata2(&reading(0), &mut wire);
        let mut long = std::vec![PREAMBLE, BUS_ID, MID_MTDATA2, 0xFF, 0x00, wire[3]];
        long.extend_from_slice(&wire[4..n - 1]);
        let sum = long[1..].iter().fold(0u8, |s, &b| s.wrapping_add(b));
        long.push(0u8.wrapping_sub(sum));
        let mut parser = XbusParser::new(921_600, 25_000_000);
        assert_eq!(parse_all(&mut parser, &long, 64, 0).len(), 1);
    }

    #[test]
    fn a_bad_checksum_is_counted_and_the_next_message_parses() {
        let mut wire = [0u8; 128];
        let n = write_mtdata2(&reading(0), &mut wire);
        let mut stream = wire[..n].to_vec();
        stream[10] ^= 0x01;
        stream.extend_from_slice(&[0x00, 0xFA, 0x12, 0xFA]); // garbage with false preambles
        stream.extend_from_slice(&wire[..n]);
        let mut parser = XbusParser::new(921_600, 25_000_000);
        let got = parse_all(&mut parser, &stream, 5, 0);
        assert_eq!(got.len(), 1);
        assert_eq!(
            parser.counters(),
            ImuCounters {
                checksum_errors: 1,
                malformed: 0
            }
        );
    }

    #[test]
    fn a_message_without_rate_of_turn_is_malformed() {
        let mut data = std::vec::Vec::new();
        data.extend_from_slice(&data_id::ACCELERATION.to_be_bytes());
        data.push(12);
        data.extend_from_slice(&[0; 12]);
        let mut msg = std::vec![PREAMBLE, BUS_ID, MID_MTDATA2, data.len() as u8];
        msg.extend_from_slice(&data);
        let sum = msg[1..].iter().fold(0u8, |s, &b| s.wrapping_add(b));
        msg.push(0u8.wrapping_sub(sum));
        let mut parser = XbusParser::new(115_200, 25_000_000);
        assert!(parse_all(&mut parser, &msg, 3, 0).is_empty());
        assert_eq!(parser.counters().malformed, 1);
    }

    #[test]
    fn other_messages_are_skipped_silently() {
        // WakeUp (MID 0x3E, no data): checksum 0xFF + 0x3E + 0x00 + cs = 0 mod 256.
        let wake = [PREAMBLE, BUS_ID, 0x3E, 0x00, 0xC3];
        let mut parser = XbusParser::new(115_200, 25_000_000);
        assert!(parse_all(&mut parser, &wake, 1, 0).is_empty());
        assert_eq!(parser.counters(), ImuCounters::default());
    }

    #[test]
    fn float64_values_are_read_too() {
        let mut data = std::vec::Vec::new();
        for id in [data_id::ACCELERATION | 0x3, data_id::RATE_OF_TURN | 0x3] {
            data.extend_from_slice(&id.to_be_bytes());
            data.push(24);
            for v in [1.5f64, -2.0, 3.25] {
                data.extend_from_slice(&v.to_be_bytes());
            }
        }
        let got = parse_mtdata2(&data, 9).unwrap();
        assert_eq!(got.accel_mps2, [1.5, -2.0, 3.25]);
        assert_eq!(got.gyro_radps, [1.5, -2.0, 3.25]);
    }
}
