//! The devices' own wire formats, written from the devices' documentation and not from the
//! firmware's parsers, so that a misreading of a spec cannot pass both ends.
//!
//! - Xsens MT Low Level Communication Protocol, MTData2 (message id 0x36): preamble `0xFA`,
//!   bus id `0xFF`, message id, length (one byte; `0xFF` then a big-endian `u16` for more
//!   than 254 bytes), the data, and a checksum that makes every byte after the preamble sum
//!   to zero (mod 256). The data are items of a big-endian `u16` data identifier, a one-byte
//!   size and the big-endian value.
//! - Sensors & Software Noggin, serial: a trace is asked for with `T\r`; the reply is
//!   `2 · points + 6` bytes, the samples big-endian `i16` from byte 3.

/// Xsens data identifiers (float32 values, ENU).
pub mod xdi {
    /// SampleTimeFine: `u32`, 10 kHz ticks.
    pub const SAMPLE_TIME_FINE: u16 = 0x1060;
    /// Quaternion: w, x, y, z.
    pub const QUATERNION: u16 = 0x2010;
    /// Acceleration: x, y, z, m/s².
    pub const ACCELERATION: u16 = 0x4020;
    /// RateOfTurn: x, y, z, rad/s.
    pub const RATE_OF_TURN: u16 = 0x8020;
    /// StatusWord: `u32`.
    pub const STATUS_WORD: u16 = 0xE020;
}

/// An MTData2 message with `items` (data identifier, value bytes).
pub fn mtdata2(items: &[(u16, Vec<u8>)]) -> Vec<u8> {
    let mut data = Vec::new();
    for (id, value) in items {
        data.extend_from_slice(&id.to_be_bytes());
        data.push(value.len() as u8);
        data.extend_from_slice(value);
    }
    let mut message = vec![0xFA, 0xFF, 0x36];
    match u16::try_from(data.len()) {
        Ok(n) if n < 0xFF => message.push(n as u8),
        _ => {
            message.push(0xFF);
            message.extend_from_slice(&(data.len() as u16).to_be_bytes());
        }
    }
    message.extend_from_slice(&data);
    let sum = message[1..].iter().fold(0u8, |s, &b| s.wrapping_add(b));
    message.push(0u8.wrapping_sub(sum));
    message
}

/// Big-endian float32 values.
fn floats(values: &[f64]) -> Vec<u8> {
    values
        .iter()
        .flat_map(|&v| (v as f32).to_be_bytes())
        .collect()
}

/// The MTi-30's message for one sample: time, orientation, acceleration, rate of turn and
/// status, in the order the MTi's output configuration lists them.
pub fn imu_message(
    sample_time_fine: u32,
    orientation_wxyz: [f64; 4],
    accel_mps2: [f64; 3],
    gyro_radps: [f64; 3],
    status: u32,
) -> Vec<u8> {
    mtdata2(&[
        (
            xdi::SAMPLE_TIME_FINE,
            sample_time_fine.to_be_bytes().to_vec(),
        ),
        (xdi::QUATERNION, floats(&orientation_wxyz)),
        (xdi::ACCELERATION, floats(&accel_mps2)),
        (xdi::RATE_OF_TURN, floats(&gyro_radps)),
        (xdi::STATUS_WORD, status.to_be_bytes().to_vec()),
    ])
}

/// What the host sends the Noggin for one trace.
pub const NOGGIN_REQUEST: &[u8] = b"T\r";

/// Where the samples start in the Noggin's reply.
pub const NOGGIN_SAMPLES_FROM: usize = 3;

/// The Noggin's reply to one request: `2 · samples + 6` bytes; the three bytes before the
/// samples carry a start byte and the trace's number, the three after are left zero (the
/// documentation gives their positions, not their use).
pub fn noggin_reply(index: u32, samples: &[i16]) -> Vec<u8> {
    let mut reply = vec![0x02, (index >> 8) as u8, index as u8];
    reply.extend(samples.iter().flat_map(|s| s.to_be_bytes()));
    reply.extend_from_slice(&[0; 3]);
    reply
}

#[cfg(test)]
mod tests {
    use super::*;
    use groundenc_firmware::gpr::NogginRadar;
    use groundenc_firmware::imu::XbusParser;

    /// Worked by hand from the Xsens documentation: 63 data bytes, and the checksum 0x18
    /// that brings FF + 36 + 3F + the data to zero.
    const GOLDEN_MTDATA2: &str = "faff363f1060040001e2402010103f800000000000000000000000000000\
         40200c00000000000000003f80000080200c000000000000000000000000e020040000000318";

    #[test]
    fn an_imu_message_is_the_documented_bytes_and_the_firmware_reads_it() {
        let message = imu_message(123_456, [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0; 3], 3);
        let hex: String = message.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(hex, GOLDEN_MTDATA2);
        let mut parser = XbusParser::new(921_600, 25_000_000);
        let mut readings = Vec::new();
        parser.push(&message, 1_000_000, |r| readings.push(r));
        assert_eq!(readings.len(), 1, "{:?}", parser.counters());
        let r = &readings[0];
        assert_eq!(r.sample_time_fine, Some(123_456));
        assert_eq!(r.accel_mps2, [0.0, 0.0, 1.0]);
        assert_eq!(r.orientation_wxyz, Some([1.0, 0.0, 0.0, 0.0]));
        assert_eq!(r.status, 3);
    }

    #[test]
    fn a_long_message_takes_the_extended_length() {
        let message = mtdata2(&[(0x1234, vec![7; 252])]);
        assert_eq!(&message[..6], &[0xFA, 0xFF, 0x36, 0xFF, 0x00, 255]);
        let sum = message[1..].iter().fold(0u8, |s, &b| s.wrapping_add(b));
        assert_eq!(sum, 0);
    }

    #[test]
    fn a_noggin_reply_is_the_documented_bytes_and_the_firmware_reads_it() {
        let reply = noggin_reply(5, &[0x0102, -2]);
        assert_eq!(reply, [0x02, 0x00, 0x05, 0x01, 0x02, 0xFF, 0xFE, 0, 0, 0]);
        assert_eq!(reply.len(), 2 * 2 + 6);
        let mut board = NogginRadar::new(2, 1_000, 0);
        board.expect_reply(0, 0);
        let trace = board.push(&reply, 1).unwrap();
        assert_eq!(trace.samples.iter().collect::<Vec<_>>(), [0x0102, -2]);
    }
}
