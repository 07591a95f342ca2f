//! Frames waiting for the host link: bounded queues per stream, an explicit drop policy, and
//! a transmitter that drains them without blocking.
//!
//! Sequence numbers are given when a message is queued, so a message dropped here shows on
//! the host as a gap in its stream, as if the link had lost it. When a queue is full its
//! oldest message goes (the newest IMU and encoder samples are worth more). Frames are packed
//! in priority order (replies and status, then GPR traces, then IMU, then encoder), so
//! when the link cannot keep up, encoder and IMU queues overflow first and GPR traces are
//! the last to go.

use groundenc_protocol::framing::{FrameBuilder, MAX_FRAME_LEN};
use groundenc_protocol::{
    BoardMessage, DropCounts, EncoderSample, Envelope, GprTrace, ImuIncrement, ImuSample, Stream,
    TimeSync,
};
use heapless::Deque;

/// Replies and status messages waiting.
pub const CONTROL_QUEUE_LEN: usize = 8;
/// `TimeSync` replies waiting (a ping's reply is small; a queue of its own takes it out
/// first without moving the other replies, each the size of a trace).
pub const TIME_SYNC_QUEUE_LEN: usize = 4;
/// GPR traces waiting (about 400 bytes each at 201 samples).
pub const GPR_QUEUE_LEN: usize = 4;
/// IMU samples waiting (80 ms at 400 Hz), or increments.
pub const IMU_QUEUE_LEN: usize = 32;
/// Encoder samples waiting: 160 ms at 200 Hz.
pub const ENCODER_QUEUE_LEN: usize = 32;

/// The queues.
pub struct Outbox {
    control: Deque<Envelope<BoardMessage>, CONTROL_QUEUE_LEN>,
    time_syncs: Deque<Envelope<TimeSync>, TIME_SYNC_QUEUE_LEN>,
    gpr: Deque<Envelope<GprTrace>, GPR_QUEUE_LEN>,
    imu: Deque<Envelope<ImuMessage>, IMU_QUEUE_LEN>,
    encoder: Deque<Envelope<EncoderSample>, ENCODER_QUEUE_LEN>,
    next_seq: [u32; Stream::ALL.len()],
    dropped: DropCounts,
    oldest_tick: Option<u64>,
}

impl Default for Outbox {
    fn default() -> Self {
        Self::new()
    }
}

/// What the IMU stream carries, as configured.
enum ImuMessage {
    Sample(ImuSample),
    Increment(ImuIncrement),
}

impl ImuMessage {
    fn into_board(self) -> BoardMessage {
        match self {
            ImuMessage::Sample(s) => BoardMessage::ImuSample(s),
            ImuMessage::Increment(i) => BoardMessage::ImuIncrement(i),
        }
    }

    fn from_board(message: BoardMessage) -> Option<Self> {
        match message {
            BoardMessage::ImuSample(s) => Some(ImuMessage::Sample(s)),
            BoardMessage::ImuIncrement(i) => Some(ImuMessage::Increment(i)),
            _ => None,
        }
    }
}

/// Pushes to the back of a bounded queue, dropping the front when full; true if it dropped.
fn push_dropping_oldest<T, const N: usize>(queue: &mut Deque<T, N>, item: T) -> bool {
    let dropped = queue.is_full() && queue.pop_front().is_some();
    // Cannot fail: there is room now.
    let _ = queue.push_back(item);
    dropped
}

impl Outbox {
    /// Empty queues, sequence numbers from 0.
    pub const fn new() -> Self {
        Self {
            control: Deque::new(),
            time_syncs: Deque::new(),
            gpr: Deque::new(),
            imu: Deque::new(),
            encoder: Deque::new(),
            next_seq: [0; Stream::ALL.len()],
            dropped: DropCounts {
                encoder: 0,
                imu: 0,
                gpr: 0,
                other: 0,
            },
            oldest_tick: None,
        }
    }

    fn seq(&mut self, stream: Stream) -> u32 {
        let seq = &mut self.next_seq[stream.index()];
        let s = *seq;
        *seq = s.wrapping_add(1);
        s
    }

    fn touch(&mut self, tick: u64) {
        self.oldest_tick.get_or_insert(tick);
    }

    /// Queues a reply or status message (Hello, TimeSync, Stats, Ack, Nack).
    pub fn push_control(&mut self, message: BoardMessage, tick: u64) {
        let seq = self.seq(message.stream());
        self.touch(tick);
        let dropped = match message {
            BoardMessage::TimeSync(message) => {
                push_dropping_oldest(&mut self.time_syncs, Envelope { seq, message })
            }
            message => push_dropping_oldest(&mut self.control, Envelope { seq, message }),
        };
        if dropped {
            self.dropped.other += 1;
        }
    }

    /// Queues a GPR trace.
    pub fn push_gpr(&mut self, message: GprTrace, tick: u64) {
        let seq = self.seq(Stream::Gpr);
        self.touch(tick);
        if push_dropping_oldest(&mut self.gpr, Envelope { seq, message }) {
            self.dropped.gpr += 1;
        }
    }

    /// Queues an IMU sample.
    pub fn push_imu(&mut self, message: ImuSample, tick: u64) {
        self.push_imu_message(ImuMessage::Sample(message), tick);
    }

    /// Queues an IMU increment.
    pub fn push_imu_increment(&mut self, message: ImuIncrement, tick: u64) {
        self.push_imu_message(ImuMessage::Increment(message), tick);
    }

    fn push_imu_message(&mut self, message: ImuMessage, tick: u64) {
        let seq = self.seq(Stream::Imu);
        self.touch(tick);
        if push_dropping_oldest(&mut self.imu, Envelope { seq, message }) {
            self.dropped.imu += 1;
        }
    }

    /// Queues an encoder sample.
    pub fn push_encoder(&mut self, message: EncoderSample, tick: u64) {
        let seq = self.seq(Stream::Encoder);
        self.touch(tick);
        if push_dropping_oldest(&mut self.encoder, Envelope { seq, message }) {
            self.dropped.encoder += 1;
        }
    }

    /// Messages dropped so far, per stream.
    pub fn dropped(&self) -> DropCounts {
        self.dropped.clone()
    }

    /// Tick at which the oldest waiting message was queued.
    pub fn oldest_tick(&self) -> Option<u64> {
        self.oldest_tick
    }

    /// Messages waiting.
    pub fn len(&self) -> usize {
        self.time_syncs.len()
            + self.control.len()
            + self.gpr.len()
            + self.imu.len()
            + self.encoder.len()
    }

    /// True when nothing waits.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// At `Start`: forgets waiting sensor data (numbered in the run before) and restarts
    /// sequence numbers and drop counts. Replies still waiting go out as they are: they come
    /// before the new `Hello`, which tells the host to restart its counting.
    pub fn restart(&mut self) {
        self.gpr.clear();
        self.imu.clear();
        self.encoder.clear();
        self.next_seq = [0; Stream::ALL.len()];
        self.dropped = DropCounts::default();
        let replies_wait = !(self.control.is_empty() && self.time_syncs.is_empty());
        self.oldest_tick = replies_wait.then(|| self.oldest_tick.unwrap_or(0));
    }

    /// Moves waiting messages into `frame`, in priority order, while they fit. A waiting
    /// `TimeSync` goes first and alone, stamped with `now`, when its frame starts to leave
    /// (the host's two-way time transfer needs the send time, not the time it was queued):
    /// only its own short encoding lies between the stamp and its first byte, and it goes
    /// when the link is idle, not behind a frame still in a UART's FIFO.
    pub fn pack(&mut self, frame: &mut FrameBuilder, now: u64) {
        // Err only says that the frame is closed; what did not go in stays queued.
        let _ = self.pack_while_it_fits(frame, now);
        if self.is_empty() {
            self.oldest_tick = None;
        }
    }

    fn pack_while_it_fits(
        &mut self,
        frame: &mut FrameBuilder,
        now: u64,
    ) -> Result<(), FrameClosed> {
        if let Some(Envelope { seq, mut message }) = self.time_syncs.pop_front() {
            message.board_send_tick = now;
            let message = BoardMessage::TimeSync(message);
            // Cannot fail: a TimeSync fits an empty frame.
            let _ = frame.push(&Envelope { seq, message });
            return Err(FrameClosed);
        }
        drain(&mut self.control, frame, |m| m, Some)?;
        drain(&mut self.gpr, frame, BoardMessage::GprTrace, |m| match m {
            BoardMessage::GprTrace(t) => Some(t),
            _ => None,
        })?;
        drain(
            &mut self.imu,
            frame,
            ImuMessage::into_board,
            ImuMessage::from_board,
        )?;
        drain(
            &mut self.encoder,
            frame,
            BoardMessage::EncoderSample,
            |m| match m {
                BoardMessage::EncoderSample(s) => Some(s),
                _ => None,
            },
        )
    }
}

/// Nothing more goes in this frame: it has no room for the next message, or it carries a
/// `TimeSync`.
struct FrameClosed;

/// Moves a queue's messages into `frame` until one does not fit, which goes back to the front.
/// `wrap` and `unwrap` convert between the queue's type and [`BoardMessage`].
fn drain<T, const N: usize>(
    queue: &mut Deque<Envelope<T>, N>,
    frame: &mut FrameBuilder,
    wrap: fn(T) -> BoardMessage,
    unwrap: fn(BoardMessage) -> Option<T>,
) -> Result<(), FrameClosed> {
    while let Some(Envelope { seq, message }) = queue.pop_front() {
        let envelope = Envelope {
            seq,
            message: wrap(message),
        };
        if frame.push(&envelope).is_err() {
            if let Some(message) = unwrap(envelope.message) {
                // Cannot fail: the slot was just freed.
                let _ = queue.push_front(Envelope { seq, message });
            }
            return Err(FrameClosed);
        }
    }
    Ok(())
}

/// Sends frames to the host UART a byte at a time as it has room, never blocking.
pub struct Transmitter {
    frame: FrameBuilder,
    wire: [u8; MAX_FRAME_LEN],
    len: usize,
    sent: usize,
    frames_sent: u32,
}

impl Default for Transmitter {
    fn default() -> Self {
        Self::new()
    }
}

impl Transmitter {
    /// A transmitter at power-on, its first byte a frame delimiter: it ends whatever frame
    /// the host was receiving when the board reset (that one is counted damaged there), so
    /// that the boot `Hello` arrives whole.
    pub const fn new() -> Self {
        Self {
            frame: FrameBuilder::new(),
            wire: [0; MAX_FRAME_LEN],
            len: 1,
            sent: 0,
            frames_sent: 0,
        }
    }

    /// True when the last frame has gone out.
    pub fn is_idle(&self) -> bool {
        self.sent == self.len
    }

    /// Frames completely written so far.
    pub fn frames_sent(&self) -> u32 {
        self.frames_sent
    }

    /// When idle and a frame is due (its oldest message has waited `flush_ticks`, or a
    /// frame's worth waits), packs it; true when there are bytes to send.
    fn pack_if_due(&mut self, outbox: &mut Outbox, now: u64, flush_ticks: u64) -> bool {
        if self.is_idle() {
            let due = outbox
                .oldest_tick()
                .is_some_and(|t| now.saturating_sub(t) >= flush_ticks)
                || outbox.len() >= IMU_QUEUE_LEN;
            if due {
                outbox.pack(&mut self.frame, now);
                if !self.frame.is_empty() {
                    // Cannot fail: `wire` holds the largest frame.
                    self.len = self.frame.finish(&mut self.wire).unwrap_or(0);
                    self.sent = 0;
                }
            }
        }
        !self.is_idle()
    }

    /// Packs a frame if one is due, then writes what the UART takes now.
    pub fn poll<W>(
        &mut self,
        outbox: &mut Outbox,
        now: u64,
        flush_ticks: u64,
        uart: &mut W,
    ) -> Result<(), W::Error>
    where
        W: embedded_io::Write + embedded_io::WriteReady,
    {
        self.pack_if_due(outbox, now, flush_ticks);
        while !self.is_idle() && uart.write_ready()? {
            let n = uart.write(&self.wire[self.sent..self.len])?;
            if n == 0 {
                break;
            }
            self.sent += n;
            // A frame is never one byte: that is the power-on delimiter.
            if self.is_idle() && self.len > 1 {
                self.frames_sent = self.frames_sent.wrapping_add(1);
            }
        }
        Ok(())
    }

    /// For a DMA transmitter: the next frame whole, when one is due and the last one went;
    /// the caller copies it to its DMA buffer, so it counts as sent.
    pub fn next_frame(&mut self, outbox: &mut Outbox, now: u64, flush_ticks: u64) -> Option<&[u8]> {
        if !self.pack_if_due(outbox, now, flush_ticks) {
            return None;
        }
        if self.len > 1 {
            self.frames_sent = self.frames_sent.wrapping_add(1);
        }
        let frame = &self.wire[self.sent..self.len];
        self.sent = self.len;
        Some(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use groundenc_protocol::{Deframer, TimeSync, TraceSamples};

    fn imu(tick: u64) -> ImuSample {
        ImuSample {
            tick,
            accel_mps2: [0.0, 0.0, 9.81],
            gyro_radps: [0.0; 3],
            orientation_wxyz: None,
            device_time: None,
            status: 0,
        }
    }

    fn trace(index: u32) -> GprTrace {
        GprTrace {
            trigger_tick: 0,
            trace_index: index,
            encoder_count: 0,
            samples: TraceSamples::from_samples(&[7; 201]).unwrap(),
        }
    }

    /// A transmitter past its power-on delimiter, which is sent alone and is no frame.
    fn powered_on() -> Transmitter {
        let mut tx = Transmitter::new();
        assert_eq!(tx.next_frame(&mut Outbox::new(), 0, 10), Some(&[0u8][..]));
        assert_eq!(tx.frames_sent(), 0);
        tx
    }

    #[test]
    fn a_board_powering_on_ends_the_frame_its_reset_cut_before_its_hello() {
        // The host had half a frame when the board reset: the delimiter ends it (damaged),
        // and the boot Hello after it arrives whole.
        let mut outbox = Outbox::new();
        let hello = groundenc_protocol::Hello::for_this_build("b", "0", 1_000).unwrap();
        outbox.push_control(BoardMessage::Hello(hello), 0);
        let mut tx = Transmitter::new();
        let mut uart = SlowUart {
            room: 512,
            free: 512,
            out: std::vec::Vec::new(),
        };
        tx.poll(&mut outbox, 0, 0, &mut uart).unwrap();
        tx.poll(&mut outbox, 0, 0, &mut uart).unwrap();
        let mut wire = std::vec![0x21, 0x05, 0x33, 0x07];
        wire.extend(&uart.out);
        let mut deframer: Deframer = Deframer::new();
        let (cut, rest) = deframer.feed(&wire);
        assert!(cut.unwrap().is_err(), "the cut frame is damaged");
        let (hello, _) = deframer.feed(rest);
        let messages: std::vec::Vec<Envelope<BoardMessage>> = hello
            .unwrap()
            .unwrap()
            .messages()
            .map(Result::unwrap)
            .collect();
        assert!(matches!(messages[0].message, BoardMessage::Hello(_)));
        assert_eq!(tx.frames_sent(), 1);
    }

    fn unpack(frame: &mut FrameBuilder) -> std::vec::Vec<Envelope<BoardMessage>> {
        let mut wire = [0u8; MAX_FRAME_LEN];
        let n = frame.finish(&mut wire).unwrap();
        let mut deframer: Deframer = Deframer::new();
        let (event, _) = deframer.feed(&wire[..n]);
        event
            .unwrap()
            .unwrap()
            .messages()
            .map(Result::unwrap)
            .collect()
    }

    #[test]
    fn a_full_queue_drops_its_oldest_and_counts_it_and_the_host_sees_the_gap() {
        let mut outbox = Outbox::new();
        for t in 0..(IMU_QUEUE_LEN as u64 + 3) {
            outbox.push_imu(imu(t), t);
        }
        assert_eq!(outbox.dropped().imu, 3);
        let mut frame = FrameBuilder::new();
        outbox.pack(&mut frame, 0);
        let got = unpack(&mut frame);
        assert_eq!(got.len(), IMU_QUEUE_LEN);
        assert_eq!(got[0].seq, 3, "seq 0..2 were dropped: a gap of 3");
    }

    #[test]
    fn a_time_sync_carries_the_tick_its_frame_leaves_not_the_one_it_was_queued() {
        let mut outbox = Outbox::new();
        let reply = TimeSync {
            ping_seq: 4,
            host_send_ns: 99,
            board_receive_tick: 1_000,
            board_send_tick: 1_000,
        };
        outbox.push_control(BoardMessage::TimeSync(reply.clone()), 1_000);
        outbox.push_imu(imu(1_000), 1_000);
        let mut tx = powered_on();
        // Queued at 1 000; the frame is due 250 ticks later and leaves then.
        assert!(tx.next_frame(&mut outbox, 1_200, 250).is_none());
        let wire = tx.next_frame(&mut outbox, 1_250, 250).unwrap().to_vec();
        let mut deframer: Deframer = Deframer::new();
        let (frame, _) = deframer.feed(&wire);
        let messages: std::vec::Vec<_> = frame
            .unwrap()
            .unwrap()
            .messages::<Envelope<BoardMessage>>()
            .collect();
        let [Ok(Envelope {
            message: BoardMessage::TimeSync(sent),
            ..
        })] = &messages[..]
        else {
            panic!("the reply alone: {messages:?}")
        };
        assert_eq!(
            *sent,
            TimeSync {
                board_send_tick: 1_250,
                ..reply
            }
        );
        // The IMU sample goes in the next frame: the reply's is its own.
        assert!(tx.next_frame(&mut outbox, 1_250, 250).is_some());
        assert!(outbox.is_empty());
    }

    #[test]
    fn a_time_sync_goes_first_and_alone_ahead_of_other_replies() {
        let mut outbox = Outbox::new();
        outbox.push_control(
            BoardMessage::Ack(groundenc_protocol::Ack { command_seq: 1 }),
            0,
        );
        let reply = TimeSync {
            ping_seq: 2,
            host_send_ns: 0,
            board_receive_tick: 0,
            board_send_tick: 0,
        };
        outbox.push_control(BoardMessage::TimeSync(reply), 0);
        outbox.push_imu(imu(0), 0);
        let kinds = |frame: &mut FrameBuilder| -> std::vec::Vec<Stream> {
            unpack(frame).iter().map(|e| e.message.stream()).collect()
        };
        let mut frames = std::vec::Vec::new();
        while !outbox.is_empty() {
            let mut frame = FrameBuilder::new();
            outbox.pack(&mut frame, 7);
            frames.push(kinds(&mut frame));
        }
        assert_eq!(
            frames,
            [vec![Stream::TimeSync], vec![Stream::Reply, Stream::Imu]]
        );
    }

    #[test]
    fn traces_go_before_imu_and_encoder_when_the_frame_is_short() {
        let mut outbox = Outbox::new();
        for t in 0..IMU_QUEUE_LEN as u64 {
            outbox.push_imu(imu(t), t);
        }
        for i in 0..3 {
            outbox.push_gpr(trace(i), 0);
        }
        let mut frame = FrameBuilder::new();
        outbox.pack(&mut frame, 0);
        let got = unpack(&mut frame);
        let traces = got
            .iter()
            .filter(|e| e.message.stream() == Stream::Gpr)
            .count();
        assert_eq!(traces, 2, "two traces fill most of a frame");
        assert!(matches!(got[0].message, BoardMessage::GprTrace(_)));
        // What did not fit is still queued, in order.
        assert_eq!(outbox.gpr.front().unwrap().seq, 2);
        assert_eq!(outbox.imu.len() + got.len() - 2, IMU_QUEUE_LEN);
    }

    /// A UART that takes `room` bytes per poll.
    struct SlowUart {
        room: usize,
        free: usize,
        out: std::vec::Vec<u8>,
    }
    impl embedded_io::ErrorType for SlowUart {
        type Error = core::convert::Infallible;
    }
    impl embedded_io::Write for SlowUart {
        fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
            let n = buf.len().min(self.free);
            self.free -= n;
            self.out.extend_from_slice(&buf[..n]);
            Ok(n)
        }
        fn flush(&mut self) -> Result<(), Self::Error> {
            Ok(())
        }
    }
    impl embedded_io::WriteReady for SlowUart {
        fn write_ready(&mut self) -> Result<bool, Self::Error> {
            Ok(self.free > 0)
        }
    }

    #[test]
    fn the_transmitter_waits_for_the_flush_interval_then_drains_as_the_uart_allows() {
        let mut outbox = Outbox::new();
        let mut tx = powered_on();
        let mut uart = SlowUart {
            room: 16,
            free: 16,
            out: std::vec::Vec::new(),
        };
        outbox.push_imu(imu(100), 100);
        tx.poll(&mut outbox, 105, 10, &mut uart).unwrap();
        assert!(uart.out.is_empty(), "not due yet");
        let mut polls = 0;
        let mut now = 110;
        loop {
            tx.poll(&mut outbox, now, 10, &mut uart).unwrap();
            uart.free = uart.room;
            polls += 1;
            now += 1;
            if tx.is_idle() {
                break;
            }
        }
        assert!(polls > 1, "a frame takes several polls at 16 bytes each");
        assert_eq!(tx.frames_sent(), 1);
        assert_eq!(*uart.out.last().unwrap(), 0);
        assert!(outbox.is_empty() && outbox.oldest_tick().is_none());
    }

    #[test]
    fn a_dma_transmitter_takes_whole_frames_when_due() {
        let mut outbox = Outbox::new();
        let mut tx = powered_on();
        assert!(tx.next_frame(&mut outbox, 0, 10).is_none(), "nothing waits");
        outbox.push_imu(imu(100), 100);
        assert!(tx.next_frame(&mut outbox, 105, 10).is_none(), "not due yet");
        let frame = tx.next_frame(&mut outbox, 110, 10).expect("due").to_vec();
        assert_eq!(frame.last(), Some(&0), "a whole frame, delimiter included");
        let mut deframer: Deframer = Deframer::new();
        let (event, rest) = deframer.feed(&frame);
        assert!(rest.is_empty() && event.unwrap().is_ok());
        assert_eq!(tx.frames_sent(), 1);
        assert!(tx.is_idle() && tx.next_frame(&mut outbox, 200, 10).is_none());
    }
}
