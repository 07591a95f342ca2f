//! The link's decoding with no I/O and no runtime: bytes in, events out. [`BoardReader`]
//! drives it from an async port; a frame log is decoded by it directly.
//!
//! [`BoardReader`]: crate::BoardReader

use groundenc_protocol::{
    BoardMessage, Deframer, Envelope, FrameError, Incompatible, SequenceTracker,
};
use std::collections::VecDeque;

use crate::{FrameCounts, LinkEvent};

/// Turns the board's bytes, in chunks of any size, into [`LinkEvent`]s.
pub struct LinkDecoder {
    deframer: Box<Deframer>,
    decoded: Decoded,
    // Bytes of the frame now arriving, so far; and the wire length of the frame the last
    // event returned came in.
    frame_bytes: usize,
    last_frame_len: usize,
}

/// What the deframer's frames gave (apart from it: a frame borrows the deframer).
#[derive(Default)]
struct Decoded {
    // Each event with the wire length of its frame.
    pending: VecDeque<(LinkEvent, usize)>,
    sequences: SequenceTracker,
    counts: FrameCounts,
    // Set by an incompatible Hello; returned once the messages before it are out.
    refused: Option<Incompatible>,
}

impl Default for LinkDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl LinkDecoder {
    /// A decoder at the start of a stream.
    pub fn new() -> Self {
        Self {
            deframer: Box::new(Deframer::new()),
            decoded: Decoded::default(),
            frame_bytes: 0,
            last_frame_len: 0,
        }
    }

    /// Takes the next bytes of the stream. Once a board of another dialect was refused,
    /// bytes are counted but no longer decoded.
    pub fn feed(&mut self, bytes: &[u8]) {
        let decoded = &mut self.decoded;
        decoded.counts.bytes += bytes.len() as u64;
        let mut rest = bytes;
        while !rest.is_empty() && decoded.refused.is_none() {
            let (event, remaining) = self.deframer.feed(rest);
            self.frame_bytes += rest.len() - remaining.len();
            rest = remaining;
            let Some(event) = event else { continue };
            let frame_len = std::mem::take(&mut self.frame_bytes);
            match event {
                Err(e) => {
                    decoded.count_error(&e);
                    decoded
                        .pending
                        .push_back((LinkEvent::Damaged(e), frame_len));
                }
                Ok(frame) => {
                    decoded.counts.frames += 1;
                    for message in frame.messages::<Envelope<BoardMessage>>() {
                        decoded.take(message, frame_len);
                    }
                }
            }
        }
    }

    /// The next event decoded so far; an incompatible `Hello` is an error once everything
    /// before it was returned.
    pub fn next_event(&mut self) -> Option<Result<LinkEvent, Incompatible>> {
        match self.decoded.pending.pop_front() {
            Some((event, frame_len)) => {
                self.last_frame_len = frame_len;
                Some(Ok(event))
            }
            None => self.decoded.refused.map(Err),
        }
    }

    /// The wire length of the frame the last event came in, delimiter included: how long
    /// that frame took on the link, which a `TimeSync`'s receive time needs.
    pub fn last_frame_len(&self) -> usize {
        self.last_frame_len
    }

    /// Losses and arrivals per stream.
    pub fn sequences(&self) -> &SequenceTracker {
        &self.decoded.sequences
    }

    /// Bytes and frames seen.
    pub fn frame_counts(&self) -> FrameCounts {
        self.decoded.counts
    }
}

impl Decoded {
    fn take(&mut self, message: Result<Envelope<BoardMessage>, FrameError>, frame_len: usize) {
        if self.refused.is_some() {
            return;
        }
        match message {
            Ok(envelope) => {
                if let BoardMessage::Hello(hello) = &envelope.message {
                    if let Err(refused) = hello.check_compatible() {
                        self.refused = Some(refused);
                        return;
                    }
                    // A new Hello is a (re)started board: its streams count from zero.
                    self.sequences.reset();
                }
                let seq = self
                    .sequences
                    .observe(envelope.message.stream(), envelope.seq);
                self.pending
                    .push_back((LinkEvent::Message(envelope, seq), frame_len));
            }
            Err(e) => {
                self.counts.decode_errors += 1;
                self.pending.push_back((LinkEvent::Damaged(e), frame_len));
            }
        }
    }

    fn count_error(&mut self, e: &FrameError) {
        let counter = match e {
            FrameError::CrcMismatch { .. } => &mut self.counts.crc_mismatches,
            FrameError::Truncated { .. } => &mut self.counts.truncated,
            FrameError::Oversize { .. } => &mut self.counts.oversize,
            FrameError::Decode { .. } => &mut self.counts.decode_errors,
        };
        *counter += 1;
    }
}
