//! Counting what the link lost, per stream, from the sequence numbers in [`Envelope`]s.
//!
//! [`Envelope`]: crate::Envelope

use crate::messages::Stream;

/// What one sequence number says about its stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SequenceEvent {
    /// The first message seen on this stream.
    First,
    /// The next message, as expected.
    InOrder,
    /// `lost` messages between the last one and this one never arrived.
    Gap {
        /// How many are missing.
        lost: u32,
    },
    /// A number at or before one already seen: a duplicate or an old message, not counted.
    Stale,
}

/// Totals for one stream.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamCounts {
    /// Messages that arrived (stale ones excluded).
    pub received: u64,
    /// Messages that a gap shows were sent but never arrived.
    pub lost: u64,
    /// Messages that arrived out of order or twice.
    pub stale: u64,
}

/// Tracks the next expected sequence number of every board stream.
///
/// Numbers wrap at `u32::MAX`; a jump of more than half the range backwards counts as stale.
/// After the board restarts (a new `Hello`), call [`SequenceTracker::reset`].
#[derive(Debug, Clone, Default)]
pub struct SequenceTracker {
    next: [Option<u32>; Stream::ALL.len()],
    counts: [StreamCounts; Stream::ALL.len()],
}

impl SequenceTracker {
    /// A tracker that has seen nothing.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records one message's sequence number.
    pub fn observe(&mut self, stream: Stream, seq: u32) -> SequenceEvent {
        let i = stream.index();
        let counts = &mut self.counts[i];
        let event = match self.next[i] {
            None => SequenceEvent::First,
            Some(expected) => {
                let ahead = seq.wrapping_sub(expected);
                if ahead == 0 {
                    SequenceEvent::InOrder
                } else if ahead < 1 << 31 {
                    SequenceEvent::Gap { lost: ahead }
                } else {
                    SequenceEvent::Stale
                }
            }
        };
        match event {
            SequenceEvent::Stale => counts.stale += 1,
            SequenceEvent::Gap { lost } => {
                counts.lost += u64::from(lost);
                counts.received += 1;
                self.next[i] = Some(seq.wrapping_add(1));
            }
            SequenceEvent::First | SequenceEvent::InOrder => {
                counts.received += 1;
                self.next[i] = Some(seq.wrapping_add(1));
            }
        }
        event
    }

    /// Totals for one stream.
    pub fn counts(&self, stream: Stream) -> StreamCounts {
        self.counts[stream.index()]
    }

    /// Messages lost on all streams together.
    pub fn total_lost(&self) -> u64 {
        self.counts.iter().map(|c| c.lost).sum()
    }

    /// Forgets the expected numbers (the board restarted) but keeps the totals.
    pub fn reset(&mut self) {
        self.next = Default::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_are_counted_per_stream() {
        let mut t = SequenceTracker::new();
        assert_eq!(t.observe(Stream::Imu, 10), SequenceEvent::First);
        assert_eq!(t.observe(Stream::Imu, 11), SequenceEvent::InOrder);
        assert_eq!(t.observe(Stream::Gpr, 0), SequenceEvent::First);
        assert_eq!(t.observe(Stream::Imu, 15), SequenceEvent::Gap { lost: 3 });
        assert_eq!(t.observe(Stream::Gpr, 1), SequenceEvent::InOrder);
        assert_eq!(t.counts(Stream::Imu).lost, 3);
        assert_eq!(t.counts(Stream::Imu).received, 3);
        assert_eq!(t.counts(Stream::Gpr).lost, 0);
        assert_eq!(t.total_lost(), 3);
    }

    #[test]
    fn wrapping_is_not_a_gap_and_old_numbers_are_stale() {
        let mut t = SequenceTracker::new();
        t.observe(Stream::Encoder, u32::MAX - 1);
        assert_eq!(t.observe(Stream::Encoder, u32::MAX), SequenceEvent::InOrder);
        assert_eq!(t.observe(Stream::Encoder, 0), SequenceEvent::InOrder);
        assert_eq!(
            t.observe(Stream::Encoder, 2),
            SequenceEvent::Gap { lost: 1 }
        );
        assert_eq!(t.observe(Stream::Encoder, 2), SequenceEvent::Stale);
        assert_eq!(t.observe(Stream::Encoder, u32::MAX), SequenceEvent::Stale);
        assert_eq!(t.counts(Stream::Encoder).stale, 2);
        assert_eq!(t.observe(Stream::Encoder, 3), SequenceEvent::InOrder);
    }

    #[test]
    fn reset_starts_streams_afresh_and_keeps_totals() {
        let mut t = SequenceTracker::new();
        t.observe(Stream::Stats, 0);
        t.observe(Stream::Stats, 5);
        t.reset();
        assert_eq!(t.observe(Stream::Stats, 0), SequenceEvent::First);
        assert_eq!(t.counts(Stream::Stats).lost, 4);
    }
}
