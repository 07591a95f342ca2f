//! Circular DMA reception, with no board in it: how many bytes the DMA has written, whether
//! the reader was lapped, and when bytes arrived.
//!
//! A DMA stream in circular mode writes an `N`-byte buffer round and round and tells only
//! its position in it. The board counts its laps in the transfer-complete interrupt, so
//! laps and position give every byte ever written. A reader more than a lap behind has lost
//! bytes: [`DmaRing`] counts them and resumes where the bytes are still intact, instead of
//! reading stale data as new. The line-idle interrupt marks where a burst (an IMU message)
//! ended and at which tick, so that a burst is stamped at its arrival, not when the main
//! loop drains it; the marks queue ([`IdleMarks`]), so a backlog of bursts keeps each
//! burst's own stamp.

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

/// How far to read a port, and when the byte there arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Burst {
    /// Read up to this many bytes written in all.
    pub until: u64,
    /// The tick at which byte `until - 1` arrived.
    pub last_byte_tick: u64,
}

impl Burst {
    /// The tick at which the byte before `position` arrived, for a read that stopped at
    /// `position` short of `until`: the bytes of a burst come back to back.
    pub fn tick_at(&self, position: u64, char_ticks: u64) -> u64 {
        let short = self.until.saturating_sub(position);
        self.last_byte_tick.saturating_sub(short * char_ticks)
    }
}

/// The idle marks of bursts not yet read, oldest first, so that a backlog of bursts (a main
/// loop that stalled over several IMU messages) keeps each burst's own stamp.
#[derive(Debug, Clone, Default)]
pub struct IdleMarks<const N: usize> {
    unread: heapless::Deque<IdleMark, N>,
    latest: Option<IdleMark>,
}

impl<const N: usize> IdleMarks<N> {
    /// No burst seen yet.
    pub const fn new() -> Self {
        Self {
            unread: heapless::Deque::new(),
            latest: None,
        }
    }

    /// From the line-idle interrupt: a burst ended. When `N` wait unread, the oldest goes
    /// (its bytes are then stamped from the next mark, as if back to back with them).
    pub fn push(&mut self, mark: IdleMark) {
        if self.unread.is_full() {
            self.unread.pop_front();
        }
        // Cannot fail: there is room now.
        let _ = self.unread.push_back(mark);
        self.latest = Some(mark);
    }

    /// The next burst to read from position `read`, with `written` bytes written in all:
    /// up to the oldest burst that ended past `read` (its last byte one character,
    /// `char_ticks`, before the line went idle). When no burst ended past `read`, the bytes
    /// since wait for their idle mark, unless more than `max_waiting` of them wait (a line
    /// that never idles): those are read, stamped `now`.
    pub fn next_burst(
        &mut self,
        read: u64,
        written: u64,
        now: u64,
        char_ticks: u64,
        max_waiting: u64,
    ) -> Burst {
        while self.unread.front().is_some_and(|m| m.written <= read) {
            self.unread.pop_front();
        }
        match self.unread.front() {
            Some(m) if m.written <= written => Burst {
                until: m.written,
                last_byte_tick: m.tick.saturating_sub(char_ticks),
            },
            _ => {
                let since = self.latest.map_or(read, |m| m.written.max(read));
                let until = if written.saturating_sub(since) > max_waiting {
                    written
                } else {
                    read
                };
                Burst {
                    until,
                    last_byte_tick: now,
                }
            }
        }
    }
}

/// A USART's status flags, as its interrupt reads them, and its receive DMA's state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct UsartFlags {
    /// A byte was lost: the data register was still full when the next came.
    pub overrun: bool,
    /// The line went idle after a burst.
    pub idle: bool,
    /// A framing, noise or parity error (the byte is kept; its message's checksum tells).
    pub error: bool,
    /// A byte waits in the data register for the DMA.
    pub rx_not_empty: bool,
    /// The receive DMA stream is enabled (a transfer error stops it).
    pub dma_running: bool,
}

impl UsartFlags {
    /// Whether the interrupt clears its flags by reading the data register (the
    /// status-then-data sequence), which it must do at once after reading the status. Not
    /// while a byte waits there for a running DMA: the CPU would take it, uncounted, and
    /// the DMA's own read of it ends the sequence as well. With the DMA stopped nothing
    /// else would, and the interrupt would fire for ever.
    pub fn clear_by_reading_data(&self) -> bool {
        let pending = self.idle || self.overrun || self.error;
        pending && !(self.rx_not_empty && self.dma_running)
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
    /// A reader more than a lap behind the DMA (`written_now`) resumes half a lap back from
    /// it, where the bytes stay intact for half a lap more, and counts what it skipped as
    /// lost (all that was to be read, when `until` is further back). After the copy the
    /// DMA's position is read again: bytes it overwrote meanwhile are dropped from `out`
    /// and counted lost too.
    pub fn read(
        &mut self,
        until: u64,
        out: &mut [u8],
        byte_at: impl Fn(usize) -> u8,
        written_now: impl Fn() -> u64,
    ) -> RingRead {
        let mut lost = 0;
        let written = written_now();
        if written > self.read + N as u64 {
            let resume = written - (N / 2) as u64;
            lost = resume - self.read;
            self.read = resume;
        }
        let start = self.read;
        let available = until.saturating_sub(start);
        let mut len = out.len().min(available as usize);
        for (k, byte) in out[..len].iter_mut().enumerate() {
            *byte = byte_at(((start + k as u64) % N as u64) as usize);
        }
        // Byte p is overwritten once byte p + N is written.
        let overwritten = written_now()
            .saturating_sub(N as u64)
            .saturating_sub(start)
            .min(len as u64);
        if overwritten > 0 {
            out.copy_within(overwritten as usize..len, 0);
            len -= overwritten as usize;
            lost += overwritten;
        }
        self.read = start + overwritten + len as u64;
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
            let read = ring.read(until, &mut out, |i| buffer[i], || until);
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
        assert_eq!(ring.read(4, &mut out, |i| buffer[i], || 4).len, 4);
        // The main loop stalls while 40 bytes arrive: 2.5 laps of the buffer.
        let buffer = buffer_after(44);
        let read = ring.read(44, &mut out, |i| buffer[i], || 44);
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
        let first = ring.read(10, &mut out, |i| buffer[i], || 10);
        assert_eq!((first.len, out), (4, [0, 1, 2, 3]));
        let second = ring.read(10, &mut out, |i| buffer[i], || 10);
        assert_eq!((second.len, out), (4, [4, 5, 6, 7]));
        assert_eq!(ring.read(10, &mut out, |i| buffer[i], || 10).len, 2);
        assert_eq!(ring.read(10, &mut out, |i| buffer[i], || 10).len, 0);
    }

    /// Marks of bursts ending at these byte counts, each `gap` ticks after the last.
    fn marks(ends: &[u64], gap: u64) -> IdleMarks<4> {
        let mut marks = IdleMarks::new();
        for (k, &written) in ends.iter().enumerate() {
            let tick = 1_000 + gap * k as u64;
            marks.push(IdleMark { written, tick });
        }
        marks
    }

    #[test]
    fn a_backlog_of_bursts_keeps_each_bursts_stamp() {
        // Two 60-byte messages 2 500 ticks apart, both waiting when the loop comes back:
        // each is read alone, stamped a character (27 ticks) before its own idle mark.
        let mut marks = marks(&[60, 120], 2_500);
        let first = marks.next_burst(0, 125, 9_000, 27, 512);
        assert_eq!((first.until, first.last_byte_tick), (60, 973));
        let second = marks.next_burst(60, 125, 9_000, 27, 512);
        assert_eq!((second.until, second.last_byte_tick), (120, 3_473));
        // The 5 bytes of a third wait for their own mark.
        assert_eq!(marks.next_burst(120, 125, 9_000, 27, 512).until, 120);
    }

    #[test]
    fn a_full_queue_drops_its_oldest_mark_and_a_mark_ahead_of_the_bytes_waits() {
        // Five bursts into four places: the first mark goes, and its bytes are read with
        // the second burst's, stamped by its mark.
        let mut marks = marks(&[10, 20, 30, 40, 50], 100);
        assert_eq!(marks.next_burst(0, 50, 9_000, 1, 512).until, 20);
        // A mark past the bytes written (read before the DMA's count caught up) waits.
        let mut ahead = IdleMarks::<4>::new();
        ahead.push(IdleMark {
            written: 30,
            tick: 500,
        });
        assert_eq!(ahead.next_burst(0, 25, 9_000, 1, 512).until, 0);
        assert_eq!(ahead.next_burst(0, 30, 9_000, 1, 512).until, 30);
    }

    #[test]
    fn a_read_short_of_its_burst_is_stamped_at_its_own_last_byte() {
        let burst = marks(&[60], 0).next_burst(0, 60, 9_000, 27, 512);
        // 40 of the 60 bytes fit: the 40th came 20 characters before the 60th.
        assert_eq!(burst.tick_at(40, 27), 973 - 20 * 27);
        assert_eq!(burst.tick_at(60, 27), 973);
    }

    #[test]
    fn a_line_that_never_idles_is_read_all_the_same_stamped_when_read() {
        let mut marks = marks(&[60], 0);
        assert_eq!(marks.next_burst(60, 90, 1_500, 27, 8).until, 90);
        assert_eq!(marks.next_burst(90, 95, 1_500, 27, 8).until, 90);
        let before_any_mark = IdleMarks::<4>::new().next_burst(0, 30, 1_500, 27, 8);
        assert_eq!(
            before_any_mark,
            Burst {
                until: 30,
                last_byte_tick: 1_500
            }
        );
    }

    /// A read `lag` bytes behind a DMA that writes `bytes` bytes for every `copies` bytes
    /// the reader copies: what it gave, and the bytes it delivered.
    fn racing(lag: u64, bytes: u64, copies: u64) -> (RingRead, Vec<u8>) {
        let written = core::cell::Cell::new(lag);
        let reads = core::cell::Cell::new(0);
        // Index i holds the latest byte k (as k as u8) written there.
        let byte_at = |i: usize| {
            let w = written.get();
            let k = (w - 1 - i as u64) / N as u64 * N as u64 + i as u64;
            reads.set(reads.get() + 1);
            if reads.get() % copies == 0 {
                written.set(w + bytes);
            }
            k as u8
        };
        let mut ring = DmaRing::<N>::new();
        let mut out = [0u8; 32];
        let read = ring.read(lag, &mut out, byte_at, || written.get());
        assert_eq!(ring.position(), lag);
        (read, out[..read.len].to_vec())
    }

    #[test]
    fn bytes_the_dma_overwrites_while_they_are_copied_are_dropped_and_counted() {
        // N - 1 behind, the DMA writing a byte per four copied: by the end bytes 16 and 17
        // are written, over 0 and 1.
        let (read, got) = racing(N as u64 - 1, 1, 4);
        assert_eq!(read.lost, 2);
        assert_eq!(got, (2..15).collect::<Vec<u8>>());
        // Two bytes written per byte copied: all 14 are overwritten by the end.
        let (read, got) = racing(N as u64 - 2, 2, 1);
        assert_eq!((read.lost, got.len()), (14, 0));
    }

    #[test]
    fn a_reader_lapped_far_past_its_burst_resumes_at_the_writer() {
        // The burst ended at 10, but the DMA has written 60 since: all of it is gone, and
        // the reader resumes half a lap behind the writer, not behind the burst.
        let buffer = buffer_after(70);
        let mut ring = DmaRing::<N>::new();
        let mut out = [0u8; 32];
        let read = ring.read(10, &mut out, |i| buffer[i], || 70);
        assert_eq!((read.len, read.lost), (0, 62));
        assert_eq!(ring.position(), 62);
    }

    #[test]
    fn usart_flags_are_cleared_without_taking_a_byte_from_the_dma() {
        let flags = |overrun, idle, rx_not_empty| UsartFlags {
            overrun,
            idle,
            rx_not_empty,
            dma_running: true,
            ..UsartFlags::default()
        };
        assert!(flags(false, true, false).clear_by_reading_data());
        assert!(flags(true, false, false).clear_by_reading_data());
        assert!(!flags(true, true, true).clear_by_reading_data());
        assert!(!flags(false, false, false).clear_by_reading_data());
        // A framing or noise error is cleared too, else its interrupt fires for ever.
        let framing = UsartFlags {
            error: true,
            dma_running: true,
            ..UsartFlags::default()
        };
        assert!(framing.clear_by_reading_data());
        // A byte that no stopped DMA will take: read it, or the interrupt never ends.
        let stopped = UsartFlags {
            dma_running: false,
            ..flags(false, true, true)
        };
        assert!(stopped.clear_by_reading_data());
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
