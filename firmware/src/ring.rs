//! Circular DMA reception, with no board in it: how many bytes the DMA has written, whether
//! the reader was lapped, and when bytes arrived.
//!
//! A DMA stream in circular mode writes an `N`-byte buffer round and round and tells only
//! its position in it. The board counts its laps in the transfer-complete interrupt, so
//! laps and position give every byte ever written. A reader more than a lap behind has lost
//! bytes: [`DmaRing`] counts them and resumes where the bytes are still intact, instead of
//! reading stale data as new. The line-idle interrupt marks where a burst (an IMU message)
//! ended and at which tick, so that a burst is stamped at its arrival, not when the main
//! loop drains it.

/// Bytes a circular DMA has written in all, from its laps and its position.
///
/// The laps are read before and after the position: a wrap in between makes the position
/// ambiguous, and a position in the buffer's first half then belongs to the later lap.
pub fn written(laps_before: u32, position: usize, laps_after: u32, len: usize) -> u64 {
    let laps = if laps_before != laps_after && position < len / 2 {
        laps_after
    } else {
        laps_before
    };
    u64::from(laps) * len as u64 + position as u64
}

/// Where a burst of bytes ended and when: recorded by the line-idle interrupt.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IdleMark {
    /// Bytes written when the line went idle (see [`written`]).
    pub written: u64,
    /// The tick at which the line went idle, one character time after the last byte.
    pub tick: u64,
}

impl IdleMark {
    /// How far to read a port stamped by idle marks, and the tick of the last byte read:
    /// up to the last burst that ended (its last byte one character, `char_ticks`, before
    /// the line went idle), or, when more than `max_waiting` bytes wait past it (a line that
    /// never idles), up to `written`, stamped `now`.
    pub fn read_until(
        mark: Option<IdleMark>,
        written: u64,
        now: u64,
        char_ticks: u64,
        max_waiting: u64,
    ) -> (u64, u64) {
        match mark {
            Some(m) if m.written <= written && written - m.written <= max_waiting => {
                (m.written, m.tick.saturating_sub(char_ticks))
            }
            _ => (written, now),
        }
    }
}

/// What one [`DmaRing::read`] gave.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RingRead {
    /// Bytes copied out.
    pub len: usize,
    /// Bytes the DMA overwrote before they were read, skipped.
    pub lost: u64,
}

/// A reader of an `N`-byte circular DMA buffer.
#[derive(Debug, Clone, Copy, Default)]
pub struct DmaRing<const N: usize> {
    read: u64,
}

impl<const N: usize> DmaRing<N> {
    /// A reader at the buffer's start, as the DMA is when it is started.
    pub const fn new() -> Self {
        Self { read: 0 }
    }

    /// Bytes read so far (on the [`written`] scale).
    pub fn position(&self) -> u64 {
        self.read
    }

    /// Copies into `out` the bytes written since the last read, up to `until` bytes written
    /// in all, reading buffer index `i` with `byte_at(i)` (a volatile read on the board).
    ///
    /// A reader more than a lap behind resumes half a lap back from `until`, where the bytes
    /// stay intact for half a lap more, and counts what it skipped as lost.
    pub fn read(&mut self, until: u64, out: &mut [u8], byte_at: impl Fn(usize) -> u8) -> RingRead {
        let mut lost = 0;
        if until > self.read + N as u64 {
            let resume = until - (N / 2) as u64;
            lost = resume - self.read;
            self.read = resume;
        }
        let available = until.saturating_sub(self.read);
        let len = out.len().min(available as usize);
        for (k, byte) in out[..len].iter_mut().enumerate() {
            *byte = byte_at(((self.read + k as u64) % N as u64) as usize);
        }
        self.read += len as u64;
        RingRead { len, lost }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const N: usize = 16;

    /// A DMA writing byte `k` of its stream as `k as u8`, as a board's buffer holds it.
    fn buffer_after(written: u64) -> [u8; N] {
        let mut buffer = [0u8; N];
        for k in written.saturating_sub(N as u64)..written {
            buffer[(k % N as u64) as usize] = k as u8;
        }
        buffer
    }

    #[test]
    fn bytes_come_out_in_order_across_the_wrap() {
        let mut ring = DmaRing::<N>::new();
        let mut out = [0u8; 32];
        let mut got = Vec::new();
        for until in [5, 12, 20, 30, 41] {
            let buffer = buffer_after(until);
            let read = ring.read(until, &mut out, |i| buffer[i]);
            assert_eq!(read.lost, 0);
            got.extend_from_slice(&out[..read.len]);
        }
        assert_eq!(got, (0..41).map(|k| k as u8).collect::<Vec<_>>());
    }

    #[test]
    fn a_lapped_reader_counts_what_it_lost_and_reads_only_intact_bytes() {
        let mut ring = DmaRing::<N>::new();
        let mut out = [0u8; 32];
        let buffer = buffer_after(4);
        assert_eq!(ring.read(4, &mut out, |i| buffer[i]).len, 4);
        // The main loop stalls while 40 bytes arrive: 2.5 laps of the buffer.
        let buffer = buffer_after(44);
        let read = ring.read(44, &mut out, |i| buffer[i]);
        assert_eq!(
            read.lost,
            44 - 8 - 4,
            "resumed half a lap back from the writer"
        );
        assert_eq!(
            &out[..read.len],
            &(36..44).map(|k| k as u8).collect::<Vec<_>>()[..]
        );
        assert_eq!(ring.position(), 44);
    }

    #[test]
    fn a_small_out_buffer_reads_the_rest_next_time() {
        let mut ring = DmaRing::<N>::new();
        let buffer = buffer_after(10);
        let mut out = [0u8; 4];
        let first = ring.read(10, &mut out, |i| buffer[i]);
        assert_eq!((first.len, out), (4, [0, 1, 2, 3]));
        let second = ring.read(10, &mut out, |i| buffer[i]);
        assert_eq!((second.len, out), (4, [4, 5, 6, 7]));
        assert_eq!(ring.read(10, &mut out, |i| buffer[i]).len, 2);
        assert_eq!(ring.read(10, &mut out, |i| buffer[i]).len, 0);
    }

    #[test]
    fn a_burst_is_read_when_it_ends_and_stamped_at_its_last_byte() {
        let mark = Some(IdleMark {
            written: 60,
            tick: 1_000,
        });
        // A message of 60 bytes ended; 5 bytes of the next have come since: read the 60,
        // whose last byte arrived a character (27 ticks) before the line went idle.
        assert_eq!(IdleMark::read_until(mark, 65, 1_200, 27, 8), (60, 973));
        // A line that does not go idle is read all the same, stamped when it is read.
        assert_eq!(IdleMark::read_until(mark, 90, 1_500, 27, 8), (90, 1_500));
        assert_eq!(IdleMark::read_until(None, 30, 1_500, 27, 8), (30, 1_500));
    }

    #[test]
    fn a_wrap_between_reading_the_laps_and_the_position_is_resolved() {
        // No wrap: the laps agree.
        assert_eq!(written(2, 5, 2, N), 37);
        // The wrap came between the two reads of the laps: a small position is after it, a
        // large one was read before it.
        assert_eq!(written(2, 1, 3, N), 49);
        assert_eq!(written(2, 15, 3, N), 47);
    }
}
