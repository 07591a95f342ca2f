//! Framing: how messages become bytes on the UART and back.
//!
//! A frame carries one or more postcard-encoded messages back to back, then a CRC-32C of
//! those bytes (little-endian), all COBS-encoded and closed by a `0x00` delimiter:
//!
//! ```text
//! COBS( postcard(m1) ‖ postcard(m2) ‖ … ‖ crc32c_le ) ‖ 0x00
//! ```
//!
//! Packing several messages in one frame keeps the per-frame cost (CRC, COBS code, delimiter:
//! 6 bytes) small beside the 200 Hz IMU and encoder samples. A receiver that joins mid-stream
//! or sees a damaged frame loses only that frame and resynchronises at the next delimiter.

use serde::{Deserialize, Serialize};

/// Most bytes of messages one frame carries, before its CRC.
pub const MAX_PAYLOAD_LEN: usize = 1200;
/// Bytes of the CRC-32C that closes every payload.
pub const CRC_LEN: usize = 4;
/// The byte that ends every frame (and never occurs inside one).
pub const FRAME_DELIMITER: u8 = 0x00;
/// Most bytes one frame takes on the wire, delimiter included.
pub const MAX_FRAME_LEN: usize = cobs_max_encoded_len(MAX_PAYLOAD_LEN + CRC_LEN) + 1;

/// CRC-32C (Castagnoli, iSCSI): better error detection than CRC-32 for short frames.
const CRC32C: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

/// Most bytes COBS turns `len` bytes into: one code byte per 254 data bytes, plus one.
pub const fn cobs_max_encoded_len(len: usize) -> usize {
    len + len / 254 + 1
}

/// Why a frame could not be made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// The message does not fit in what is left of the frame's payload.
    #[error("message does not fit in the frame ({used} of {MAX_PAYLOAD_LEN} payload bytes used)")]
    FrameFull {
        /// Payload bytes already used by earlier messages.
        used: usize,
    },
    /// The output buffer is smaller than the encoded frame.
    #[error("output buffer of {got} bytes is too small for a frame of up to {needed} bytes")]
    OutputTooSmall {
        /// Bytes the frame may need.
        needed: usize,
        /// Bytes offered.
        got: usize,
    },
}

/// Packs messages into one frame.
///
/// `push` appends messages until one no longer fits; `finish` writes the frame and empties the
/// builder. Nothing allocates, so the firmware uses the same code.
pub struct FrameBuilder {
    // Payload followed by room for its CRC.
    buf: [u8; MAX_PAYLOAD_LEN + CRC_LEN],
    len: usize,
    messages: usize,
}

impl Default for FrameBuilder {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameBuilder {
    /// An empty frame.
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_PAYLOAD_LEN + CRC_LEN],
            len: 0,
            messages: 0,
        }
    }

    /// Appends one message; on error the frame is unchanged.
    pub fn push<T: Serialize + ?Sized>(&mut self, message: &T) -> Result<(), EncodeError> {
        let free = &mut self.buf[self.len..MAX_PAYLOAD_LEN];
        let used = postcard::to_slice(message, free)
            .map_err(|_| EncodeError::FrameFull { used: self.len })?
            .len();
        self.len += used;
        self.messages += 1;
        Ok(())
    }

    /// Payload bytes used so far.
    pub fn payload_len(&self) -> usize {
        self.len
    }

    /// Messages packed so far.
    pub fn message_count(&self) -> usize {
        self.messages
    }

    /// True when no message has been pushed.
    pub fn is_empty(&self) -> bool {
        self.messages == 0
    }

    /// The most bytes `finish` may write for what is packed now.
    pub fn max_encoded_len(&self) -> usize {
        cobs_max_encoded_len(self.len + CRC_LEN) + 1
    }

    /// Writes the frame (COBS, delimiter included) into `out`, returns its length and empties
    /// the builder. On error the builder is unchanged.
    pub fn finish(&mut self, out: &mut [u8]) -> Result<usize, EncodeError> {
        let needed = self.max_encoded_len();
        if out.len() < needed {
            return Err(EncodeError::OutputTooSmall {
                needed,
                got: out.len(),
            });
        }
        let crc = CRC32C.checksum(&self.buf[..self.len]);
        self.buf[self.len..self.len + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
        let n = cobs_encode(&self.buf[..self.len + CRC_LEN], out);
        out[n] = FRAME_DELIMITER;
        self.len = 0;
        self.messages = 0;
        Ok(n + 1)
    }
}

/// Frames one message on its own: the common case for host commands.
pub fn encode_frame<T: Serialize + ?Sized>(
    message: &T,
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    let mut frame = FrameBuilder::new();
    frame.push(message)?;
    frame.finish(out)
}

/// COBS-encodes `src` into `dst`, which holds at least `cobs_max_encoded_len(src.len())`.
fn cobs_encode(src: &[u8], dst: &mut [u8]) -> usize {
    let mut code_at = 0;
    let mut out = 1;
    let mut code = 1u8;
    for &byte in src {
        if byte == 0 {
            dst[code_at] = code;
            code_at = out;
            out += 1;
            code = 1;
        } else {
            dst[out] = byte;
            out += 1;
            code += 1;
            if code == 0xFF {
                dst[code_at] = code;
                code_at = out;
                out += 1;
                code = 1;
            }
        }
    }
    dst[code_at] = code;
    out
}

/// Why bytes off the wire did not give a frame, or a frame did not give its messages.
///
/// `frame_start` is the offset in the byte stream (since the deframer was made) of the
/// frame's first byte, so a log can name where the damage was.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// The frame's CRC does not match its bytes: it was damaged on the way.
    #[error("frame at byte {frame_start}: CRC mismatch (received {received:#010x}, computed {computed:#010x})")]
    CrcMismatch {
        /// Stream offset of the frame.
        frame_start: u64,
        /// CRC carried by the frame.
        received: u32,
        /// CRC of the bytes received.
        computed: u32,
    },
    /// More bytes arrived before a delimiter than any frame holds; skipped to the next one.
    #[error(
        "frame at byte {frame_start}: longer than {limit} bytes, skipped to the next delimiter"
    )]
    Oversize {
        /// Stream offset of the frame.
        frame_start: u64,
        /// Most decoded bytes a frame may hold here.
        limit: usize,
    },
    /// The frame ended inside a COBS block or is shorter than its CRC.
    #[error("frame at byte {frame_start}: truncated after {len} decoded bytes")]
    Truncated {
        /// Stream offset of the frame.
        frame_start: u64,
        /// Bytes decoded before it ended.
        len: usize,
    },
    /// The CRC was right but a message did not decode: a different schema or a bug.
    #[error("frame at byte {frame_start}: message {message_index} at payload byte {payload_offset} does not decode")]
    Decode {
        /// Stream offset of the frame.
        frame_start: u64,
        /// Which message in the frame, from 0.
        message_index: usize,
        /// Where in the payload it starts.
        payload_offset: usize,
    },
}

/// Bytes decoded per frame at most: the payload and its CRC.
pub const MAX_DECODED_LEN: usize = MAX_PAYLOAD_LEN + CRC_LEN;

/// Turns a byte stream, in chunks of any size, back into frames.
///
/// It decodes COBS as bytes arrive into one fixed buffer (`N` bytes, payload and CRC), so it
/// never allocates and never panics; a smaller `N` suits a board that only reads commands.
/// After any error it resynchronises at the next delimiter.
pub struct Deframer<const N: usize = MAX_DECODED_LEN> {
    buf: [u8; N],
    len: usize,
    // Data bytes still to come in the current COBS block; 0 means the next byte is a code.
    block_left: u8,
    // Whether the block before ended with an implicit zero (its code was below 0xFF).
    zero_pending: bool,
    in_frame: bool,
    discarding: bool,
    offset: u64,
    frame_start: u64,
}

impl<const N: usize> Default for Deframer<N> {
    fn default() -> Self {
        Self::new()
    }
}

/// One frame whose CRC checked, borrowed from the [`Deframer`] until the next `feed`.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    payload: &'a [u8],
    frame_start: u64,
}

impl<const N: usize> Deframer<N> {
    /// A deframer waiting for the first frame.
    pub const fn new() -> Self {
        Self {
            buf: [0; N],
            len: 0,
            block_left: 0,
            zero_pending: false,
            in_frame: false,
            discarding: false,
            offset: 0,
            frame_start: 0,
        }
    }

    /// Bytes taken from the stream so far.
    pub fn bytes_consumed(&self) -> u64 {
        self.offset
    }

    /// Consumes `input` up to the first completed frame or error and returns it with the
    /// bytes not yet consumed; `None` when `input` ran out first. Call again with the rest:
    ///
    /// ```
    /// # use groundenc_protocol::framing::{Deframer, encode_frame};
    /// let mut wire = [0u8; 64];
    /// let n = encode_frame(&42u32, &mut wire).unwrap();
    /// let mut deframer: Deframer = Deframer::new();
    /// let mut rest = &wire[..n];
    /// while !rest.is_empty() {
    ///     let (event, remaining) = deframer.feed(rest);
    ///     rest = remaining;
    ///     if let Some(Ok(frame)) = event {
    ///         let values: Vec<u32> = frame.messages().map(Result::unwrap).collect();
    ///         assert_eq!(values, [42]);
    ///     }
    /// }
    /// ```
    #[allow(clippy::type_complexity)]
    pub fn feed<'d, 'i>(
        &'d mut self,
        input: &'i [u8],
    ) -> (Option<Result<Frame<'d>, FrameError>>, &'i [u8]) {
        for (i, &byte) in input.iter().enumerate() {
            let rest = &input[i + 1..];
            self.offset += 1;
            if byte == FRAME_DELIMITER {
                let event = self.end_frame();
                return match event {
                    Some(Ok(len)) => (
                        Some(Ok(Frame {
                            payload: &self.buf[..len],
                            frame_start: self.frame_start,
                        })),
                        rest,
                    ),
                    Some(Err(e)) => (Some(Err(e)), rest),
                    None => continue,
                };
            }
            if !self.in_frame {
                self.in_frame = true;
                self.frame_start = self.offset - 1;
            }
            if self.discarding {
                continue;
            }
            if let Err(e) = self.take_cobs_byte(byte) {
                self.discarding = true;
                return (Some(Err(e)), rest);
            }
        }
        (None, &[])
    }

    fn take_cobs_byte(&mut self, byte: u8) -> Result<(), FrameError> {
        if self.block_left == 0 {
            if self.zero_pending {
                self.store(0)?;
            }
            self.block_left = byte - 1;
            self.zero_pending = byte != 0xFF;
            Ok(())
        } else {
            self.block_left -= 1;
            self.store(byte)
        }
    }

    fn store(&mut self, byte: u8) -> Result<(), FrameError> {
        let slot = self.buf.get_mut(self.len).ok_or(FrameError::Oversize {
            frame_start: self.frame_start,
            limit: N,
        })?;
        *slot = byte;
        self.len += 1;
        Ok(())
    }

    /// Closes the frame at a delimiter: the payload length, an error, or `None` for nothing to
    /// report (an empty frame, or the end of one already reported as oversize).
    fn end_frame(&mut self) -> Option<Result<usize, FrameError>> {
        let (was_in_frame, was_discarding, len, block_left) =
            (self.in_frame, self.discarding, self.len, self.block_left);
        self.len = 0;
        self.block_left = 0;
        self.zero_pending = false;
        self.in_frame = false;
        self.discarding = false;
        if !was_in_frame || was_discarding {
            return None;
        }
        let frame_start = self.frame_start;
        if block_left != 0 || len < CRC_LEN {
            return Some(Err(FrameError::Truncated { frame_start, len }));
        }
        let payload_len = len - CRC_LEN;
        let mut crc_bytes = [0u8; CRC_LEN];
        crc_bytes.copy_from_slice(&self.buf[payload_len..len]);
        let received = u32::from_le_bytes(crc_bytes);
        let computed = CRC32C.checksum(&self.buf[..payload_len]);
        if received != computed {
            return Some(Err(FrameError::CrcMismatch {
                frame_start,
                received,
                computed,
            }));
        }
        Some(Ok(payload_len))
    }
}

impl<'a> Frame<'a> {
    /// The frame's messages as bytes, CRC removed.
    pub fn payload(&self) -> &'a [u8] {
        self.payload
    }

    /// Stream offset of the frame's first byte.
    pub fn frame_start(&self) -> u64 {
        self.frame_start
    }

    /// Decodes the messages one after another; after an error the iterator ends, since the
    /// next message's start is then unknown.
    pub fn messages<T: Deserialize<'a>>(&self) -> Messages<'a, T> {
        Messages {
            rest: self.payload,
            payload_len: self.payload.len(),
            frame_start: self.frame_start,
            index: 0,
            failed: false,
            _message: core::marker::PhantomData,
        }
    }
}

/// Iterator over a frame's messages, from [`Frame::messages`].
pub struct Messages<'a, T> {
    rest: &'a [u8],
    payload_len: usize,
    frame_start: u64,
    index: usize,
    failed: bool,
    _message: core::marker::PhantomData<T>,
}

impl<'a, T: Deserialize<'a>> Iterator for Messages<'a, T> {
    type Item = Result<T, FrameError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed || self.rest.is_empty() {
            return None;
        }
        let payload_offset = self.payload_len - self.rest.len();
        let index = self.index;
        self.index += 1;
        match postcard::take_from_bytes(self.rest) {
            Ok((message, rest)) => {
                self.rest = rest;
                Some(Ok(message))
            }
            Err(_) => {
                self.failed = true;
                Some(Err(FrameError::Decode {
                    frame_start: self.frame_start,
                    message_index: index,
                    payload_offset,
                }))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn deframe_all(wire: &[u8]) -> (std::vec::Vec<std::vec::Vec<u8>>, std::vec::Vec<FrameError>) {
        let mut deframer: Deframer = Deframer::new();
        let (mut frames, mut errors) = (std::vec::Vec::new(), std::vec::Vec::new());
        let mut rest = wire;
        while !rest.is_empty() {
            let (event, remaining) = deframer.feed(rest);
            rest = remaining;
            match event {
                Some(Ok(frame)) => frames.push(frame.payload().to_vec()),
                Some(Err(e)) => errors.push(e),
                None => {}
            }
        }
        (frames, errors)
    }

    #[test]
    fn cobs_blocks_of_exactly_254_bytes_round_trip() {
        for len in [0usize, 1, 253, 254, 255, 508, 509, MAX_PAYLOAD_LEN] {
            let payload: std::vec::Vec<u8> = (0..len).map(|i| (i % 255 + 1) as u8).collect();
            let mut frame = FrameBuilder::new();
            frame.buf[..len].copy_from_slice(&payload);
            frame.len = len;
            let mut wire = [0u8; MAX_FRAME_LEN];
            let n = frame.finish(&mut wire).unwrap();
            assert!(n <= MAX_FRAME_LEN);
            assert_eq!(
                wire[..n].iter().filter(|&&b| b == 0).count(),
                1,
                "len {len}"
            );
            let (frames, errors) = deframe_all(&wire[..n]);
            assert!(errors.is_empty(), "len {len}: {errors:?}");
            assert_eq!(frames, [payload], "len {len}");
        }
    }

    #[test]
    fn zeros_inside_the_payload_survive() {
        let mut wire = [0u8; 64];
        let n = encode_frame(&[0u8, 0, 5, 0], &mut wire).unwrap();
        let (frames, _) = deframe_all(&wire[..n]);
        assert_eq!(frames, [std::vec![0u8, 0, 5, 0]]);
    }

    #[test]
    fn a_flipped_bit_is_a_crc_mismatch_and_the_next_frame_still_arrives() {
        let mut wire = [0u8; 128];
        let a = encode_frame(&0xDEAD_BEEFu32, &mut wire).unwrap();
        let b = encode_frame(&7u8, &mut wire[a..]).unwrap();
        wire[2] ^= 0x10;
        let (frames, errors) = deframe_all(&wire[..a + b]);
        assert!(matches!(
            errors[..],
            [FrameError::CrcMismatch { frame_start: 0, .. }]
        ));
        assert_eq!(frames, [std::vec![7u8]]);
    }

    #[test]
    fn a_frame_cut_short_is_truncated_and_reports_its_offset() {
        let mut wire = [0u8; 128];
        let a = encode_frame(&[1u8; 20], &mut wire).unwrap();
        let b = encode_frame(&3u8, &mut wire[a..]).unwrap();
        // Drop the first frame's tail: its first 5 bytes, then the delimiter.
        let mut cut = wire[..5].to_vec();
        cut.push(0);
        cut.extend_from_slice(&wire[a..a + b]);
        let (frames, errors) = deframe_all(&cut);
        assert!(matches!(
            errors[..],
            [FrameError::Truncated { frame_start: 0, .. }]
        ));
        assert_eq!(frames, [std::vec![3u8]]);
    }

    #[test]
    fn an_endless_frame_is_oversize_once_then_resyncs() {
        let mut wire = std::vec![0x55u8; 5000];
        wire.push(0);
        let mut good = [0u8; 16];
        let n = encode_frame(&9u8, &mut good).unwrap();
        wire.extend_from_slice(&good[..n]);
        let (frames, errors) = deframe_all(&wire);
        assert!(matches!(
            errors[..],
            [FrameError::Oversize {
                frame_start: 0,
                limit: MAX_DECODED_LEN
            }]
        ));
        assert_eq!(frames, [std::vec![9u8]]);
    }

    #[test]
    fn a_small_deframer_refuses_big_frames() {
        let mut wire = [0u8; 128];
        let n = encode_frame(&[7u8; 40][..], &mut wire).unwrap();
        let mut deframer: Deframer<16> = Deframer::new();
        let (event, _) = deframer.feed(&wire[..n]);
        assert!(matches!(
            event,
            Some(Err(FrameError::Oversize { limit: 16, .. }))
        ));
    }

    #[test]
    fn a_full_frame_refuses_the_next_message_and_stays_intact() {
        let mut frame = FrameBuilder::new();
        let chunk = &[1u8; 100][..];
        while frame.push(chunk).is_ok() {}
        let (len, count) = (frame.payload_len(), frame.message_count());
        assert!(len <= MAX_PAYLOAD_LEN && len + 101 > MAX_PAYLOAD_LEN);
        assert_eq!(frame.push(chunk), Err(EncodeError::FrameFull { used: len }));
        assert_eq!((frame.payload_len(), frame.message_count()), (len, count));
    }

    #[test]
    fn a_bad_message_ends_decoding_with_its_index_and_offset() {
        let mut frame = FrameBuilder::new();
        frame.push(&true).unwrap();
        frame.push(&2u8).unwrap(); // not a bool
        let mut wire = [0u8; 32];
        let n = frame.finish(&mut wire).unwrap();
        let mut deframer: Deframer = Deframer::new();
        let (event, _) = deframer.feed(&wire[..n]);
        let frame = event.unwrap().unwrap();
        let decoded: std::vec::Vec<_> = frame.messages::<bool>().collect();
        assert_eq!(
            decoded,
            [
                Ok(true),
                Err(FrameError::Decode {
                    frame_start: 0,
                    message_index: 1,
                    payload_offset: 1
                })
            ]
        );
    }
}
