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
}

/// What the deframer's frames gave (apart from it: a frame borrows the deframer).
#[derive(Default)]
struct Decoded {
    pending: VecDeque<LinkEvent>,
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
            rest = remaining;
            match event {
                None => {}
                Some(Err(e)) => {
                    decoded.count_error(&e);
                    decoded.pending.push_back(LinkEvent::Damaged(e));
                }
                Some(Ok(frame)) => {
                    decoded.counts.frames += 1;
                    for message in frame.messages::<Envelope<BoardMessage>>() {
                        decoded.take(message);
                    }
                }
            }
        }
    }

    /// The next event decoded so far; an incompatible `Hello` is an error once everything
    /// before it was returned.
    pub fn next_event(&mut self) -> Option<Result<LinkEvent, Incompatible>> {
        match self.decoded.pending.pop_front() {
            Some(event) => Some(Ok(event)),
            None => self.decoded.refused.map(Err),
        }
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
    fn take(&mut self, message: Result<Envelope<BoardMessage>, FrameError>) {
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
                self.pending.push_back(LinkEvent::Message(envelope, seq));
            }
            Err(e) => {
                self.counts.decode_errors += 1;
                self.pending.push_back(LinkEvent::Damaged(e));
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
