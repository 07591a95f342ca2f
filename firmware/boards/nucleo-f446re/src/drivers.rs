//! The NUCLEO-F446RE's drivers: TIM5 as the clock and encoder A's edge capture, TIM2's
//! encoder mode, USART reception by circular DMA with its interrupts, the host link's DMA
//! transmitter. The bookkeeping (laps, lost bytes, stamps) is `groundenc_firmware::ring`'s,
//! tested on the host; this module reads the registers it needs.

use core::cell::{RefCell, UnsafeCell};
use core::sync::atomic::{compiler_fence, AtomicU32, Ordering};

use cortex_m::interrupt::Mutex;
use groundenc_firmware::clock::{ExtendedClock, HardwareCounter};
use groundenc_firmware::encoder::EncoderTimer;
use groundenc_firmware::ring::{self, DmaRing, IdleMark, IdleMarks, RingRead, UsartFlags};
use groundenc_protocol::MAX_FRAME_LEN;
use stm32f4xx_hal::dma::traits::Stream;
use stm32f4xx_hal::dma::{DmaChannel, DmaDirection};
use stm32f4xx_hal::pac;
use stm32f4xx_hal::prelude::*;
use stm32f4xx_hal::qei::Qei;
use stm32f4xx_hal::serial::TxISR;

/// TIM5's clock: APB1 timers at twice the 42 MHz APB1 clock.
pub const CLOCK_HZ: u32 = 84_000_000;

/// Bytes of each circular receive buffer. The worst main-loop pass that `cargo xtask bench
/// firmware` measures is about 30 000 instructions (a GPR reply, four IMU messages and a
/// frame), 0.3 ms at 168 MHz; a lap of 1024 bytes at 921 600 baud takes 11 ms. A lap
/// therefore means a stall some 40 times the worst pass, and is counted when it happens.
pub const RX_BUFFER_LEN: usize = 1024;

/// TIM5, free-running: the board clock, and the capture of encoder A's edges.
pub struct Tim5;

impl Tim5 {
    /// Starts TIM5 counting at 84 MHz over 32 bits, capturing both edges on channel 1.
    pub fn start(tim: &pac::TIM5) -> Self {
        tim.psc().write(|w| w.psc().set(0));
        tim.arr().write(|w| w.arr().set(u32::MAX));
        // Channel 1 captures TI1 on both edges.
        tim.ccmr1_input().modify(|_, w| w.cc1s().ti1());
        tim.ccer()
            .modify(|_, w| w.cc1p().set_bit().cc1np().set_bit().cc1e().set_bit());
        tim.egr().write(|w| w.ug().set_bit());
        tim.cr1().modify(|_, w| w.cen().set_bit());
        Self
    }

    fn regs() -> &'static pac::tim5::RegisterBlock {
        // SAFETY: read-only uses of TIM5's counter and capture registers after `start`.
        unsafe { &*pac::TIM5::ptr() }
    }
}

impl HardwareCounter for Tim5 {
    const BITS: u32 = 32;
    fn count(&self) -> u32 {
        Self::regs().cnt().read().bits()
    }
}

/// Bursts whose idle marks a port keeps until they are read: 16 IMU messages, 40 ms at 400 Hz.
const IDLE_MARKS: usize = 16;

/// A 32-bit TIM5 reading from the last wrap, as 64-bit ticks (it is at most one wrap old).
fn extend(clock: &ExtendedClock<Tim5>, count: u32) -> u64 {
    let now = clock.now();
    now - u64::from((now as u32).wrapping_sub(count))
}

/// TIM2 in encoder mode, with TIM5's capture of the last A edge.
pub struct Encoder<'c> {
    /// TIM2's quadrature count.
    pub qei: Qei<pac::TIM2>,
    /// The board clock.
    pub clock: &'c ExtendedClock<Tim5>,
}

impl EncoderTimer for Encoder<'_> {
    const BITS: u32 = 32;
    fn count(&mut self) -> u32 {
        self.qei.count()
    }
    fn captured_edge_tick(&mut self) -> Option<u64> {
        let tim = Tim5::regs();
        if tim.sr().read().cc1if().bit_is_clear() {
            return None;
        }
        // Reading CCR1 clears the flag.
        Some(extend(self.clock, tim.ccr1().read().bits()))
    }
}

/// A receive DMA stream's registers, read as they are from the main loop and from its
/// USART's interrupt alike.
pub struct RxStream {
    dma: *const pac::dma2::RegisterBlock,
    stream: usize,
}

impl RxStream {
    /// Stream `stream` (0–7) of the DMA controller at `dma`.
    pub const fn new(dma: *const pac::dma2::RegisterBlock, stream: usize) -> Self {
        Self { dma, stream }
    }

    fn regs(&self) -> &pac::dma2::RegisterBlock {
        // SAFETY: a DMA controller's register block; only its stream's NDTR, CR and
        // interrupt status are read here, which has no side effect.
        unsafe { &*self.dma }
    }

    /// Transfers left in the lap.
    fn ndtr(&self) -> u16 {
        self.regs().st(self.stream).ndtr().read().ndt().bits()
    }

    /// The stream is enabled: a transfer error disables it.
    fn enabled(&self) -> bool {
        self.regs().st(self.stream).cr().read().en().bit_is_set()
    }

    /// A lap completed whose interrupt has not counted it yet (TCIF).
    fn lap_pending(&self) -> bool {
        // TCIF of streams 0–3 is in LISR, of 4–7 in HISR, at bits 5, 11, 21, 27.
        let status = if self.stream < 4 {
            self.regs().lisr().read().bits()
        } else {
            self.regs().hisr().read().bits()
        };
        status & (1 << [5, 11, 21, 27][self.stream % 4]) != 0
    }
}

/// One receiving port: the buffer its DMA writes and what its interrupts count.
///
/// The buffer is never seen through a Rust reference: the DMA writes it behind the
/// compiler's back, so every byte is read volatile through a raw pointer.
pub struct RxPort {
    buffer: UnsafeCell<[u8; RX_BUFFER_LEN]>,
    // The DMA's laps: its transfer-complete interrupt is their only writer.
    laps: AtomicU32,
    // USART overruns: the USART interrupt is their only writer.
    overruns: AtomicU32,
    // Where and when bursts ended, not yet read.
    idle: Mutex<RefCell<IdleMarks<IDLE_MARKS>>>,
}

// SAFETY: the buffer is written by the DMA only and read by volatile reads; the counters
// are atomics with one writer each; the idle marks are behind an interrupt-free mutex.
unsafe impl Sync for RxPort {}

impl RxPort {
    /// A port with nothing received.
    pub const fn new() -> Self {
        Self {
            buffer: UnsafeCell::new([0; RX_BUFFER_LEN]),
            laps: AtomicU32::new(0),
            overruns: AtomicU32::new(0),
            idle: Mutex::new(RefCell::new(IdleMarks::new())),
        }
    }

    fn byte(&self, i: usize) -> u8 {
        // SAFETY: `i` is within the buffer (the ring reduces it modulo its length).
        unsafe { core::ptr::read_volatile(self.buffer.get().cast::<u8>().add(i)) }
    }

    /// Bytes the DMA has written in all, from its laps (a lap it completed and its interrupt
    /// has not yet counted included) and its position.
    fn written(&self, stream: &RxStream) -> u64 {
        let laps = || self.laps.load(Ordering::Acquire) + u32::from(stream.lap_pending());
        let before = laps();
        let position = (RX_BUFFER_LEN - usize::from(stream.ndtr())) % RX_BUFFER_LEN;
        let after = laps();
        ring::written(before, position, after, RX_BUFFER_LEN)
    }

    /// From the DMA stream's transfer-complete interrupt: one more lap.
    pub fn on_lap(&self) {
        let laps = self.laps.load(Ordering::Relaxed);
        self.laps.store(laps.wrapping_add(1), Ordering::Release);
    }

    /// From the USART's interrupt at tick `now`: clears its flags (a read of SR, then at
    /// once of DR, unless a byte waits in DR for the DMA, whose read of it clears them:
    /// [`UsartFlags`]), counts an overrun and marks where the line went idle and when.
    /// An overrun's byte may come in between the two reads and be taken, uncounted: it
    /// lost a byte already, and counts one.
    pub fn on_usart(&self, usart: &pac::usart1::RegisterBlock, stream: &RxStream, now: u64) {
        let sr = usart.sr().read();
        let flags = UsartFlags {
            overrun: sr.ore().bit_is_set(),
            idle: sr.idle().bit_is_set(),
            error: sr.fe().bit_is_set() || sr.nf().bit_is_set() || sr.pe().bit_is_set(),
            rx_not_empty: sr.rxne().bit_is_set(),
            dma_running: stream.enabled(),
        };
        if flags.clear_by_reading_data() {
            let _ = usart.dr().read();
        }
        if flags.overrun {
            let n = self.overruns.load(Ordering::Relaxed);
            self.overruns.store(n.wrapping_add(1), Ordering::Release);
        }
        if flags.idle {
            let mark = IdleMark {
                written: self.written(stream),
                tick: now,
            };
            cortex_m::interrupt::free(|cs| self.idle.borrow(cs).borrow_mut().push(mark));
        }
    }
}

/// A USART receiver draining its port's circular DMA buffer.
pub struct DmaRx<S: 'static> {
    _stream: S,
    regs: RxStream,
    port: &'static RxPort,
    ring: DmaRing<RX_BUFFER_LEN>,
    overruns_seen: u32,
}

impl<S: Stream> DmaRx<S> {
    /// Starts `stream` (whose registers are `regs`) copying from the USART at `usart` into
    /// `port` forever, with the transfer-complete interrupt counting its laps; the USART's
    /// idle-line and error interrupts are enabled (their handler calls
    /// [`RxPort::on_usart`]).
    pub fn start(
        mut stream: S,
        regs: RxStream,
        channel: DmaChannel,
        usart: &pac::usart1::RegisterBlock,
        port: &'static RxPort,
    ) -> Self {
        stream.set_channel(channel);
        stream.set_direction(DmaDirection::PeripheralToMemory);
        stream.set_peripheral_address(usart.dr().as_ptr() as u32);
        stream.set_memory_address(port.buffer.get() as u32);
        stream.set_number_of_transfers(RX_BUFFER_LEN as u16);
        stream.set_memory_increment(true);
        stream.set_peripheral_increment(false);
        stream.set_circular_mode(true);
        stream.clear_all_flags();
        stream.listen_transfer_complete();
        usart.cr1().modify(|_, w| w.idleie().set_bit());
        usart.cr3().modify(|_, w| w.eie().set_bit());
        compiler_fence(Ordering::SeqCst);
        // SAFETY: the stream is configured and the port's buffer lives forever.
        unsafe { stream.enable() };
        Self {
            _stream: stream,
            regs,
            port,
            ring: DmaRing::new(),
            overruns_seen: 0,
        }
    }

    fn written(&self) -> u64 {
        self.port.written(&self.regs)
    }

    /// Copies from the ring up to `until` bytes written in all into `out`.
    fn read_until(&mut self, until: u64, out: &mut [u8]) -> RingRead {
        let (port, regs) = (self.port, &self.regs);
        self.ring
            .read(until, out, |i| port.byte(i), || port.written(regs))
    }

    /// Copies the bytes received since the last call into `out`.
    pub fn read(&mut self, out: &mut [u8]) -> RingRead {
        self.read_until(self.written(), out)
    }

    /// Hands `take` every burst that has ended (up to where the line went idle after it),
    /// in pieces as large as `out`, each with the tick at which its last byte arrived;
    /// returns the bytes lost. The bytes of a line that never idles are stamped by `clock`
    /// as they are read.
    pub fn drain_bursts(
        &mut self,
        out: &mut [u8],
        clock: &ExtendedClock<Tim5>,
        baud: u32,
        mut take: impl FnMut(&[u8], u64),
    ) -> u64 {
        let mut lost = 0;
        loop {
            let (read, last_byte_tick) = self.read_burst(out, clock.now(), baud);
            lost += read.lost;
            if read.len > 0 {
                take(&out[..read.len], last_byte_tick);
            } else if read.lost == 0 {
                return lost;
            }
        }
    }

    /// Copies into `out` the next burst, or as much of it as fits: what it read and the
    /// tick at which the last byte read arrived.
    fn read_burst(&mut self, out: &mut [u8], now: u64, baud: u32) -> (RingRead, u64) {
        let char_ticks = u64::from(CLOCK_HZ) * 10 / u64::from(baud.max(1));
        let (read, written) = (self.ring.position(), self.written());
        let burst = cortex_m::interrupt::free(|cs| {
            let mut marks = self.port.idle.borrow(cs).borrow_mut();
            marks.next_burst(read, written, now, char_ticks, (RX_BUFFER_LEN / 2) as u64)
        });
        let got = self.read_until(burst.until, out);
        (got, burst.tick_at(self.ring.position(), char_ticks))
    }

    /// Overruns counted since the last call.
    pub fn take_overruns(&mut self) -> u32 {
        let total = self.port.overruns.load(Ordering::Acquire);
        let new = total.wrapping_sub(self.overruns_seen);
        self.overruns_seen = total;
        new
    }
}

/// The host link's transmitter: whole frames by DMA, from a buffer the frame is copied to.
pub struct DmaTx<S> {
    stream: S,
    usart: &'static pac::usart1::RegisterBlock,
    buffer: &'static mut [u8; MAX_FRAME_LEN],
}

impl<S: Stream> DmaTx<S> {
    /// `stream` writing to `usart`'s data register on `channel`.
    pub fn new(
        mut stream: S,
        channel: DmaChannel,
        usart: &'static pac::usart1::RegisterBlock,
        buffer: &'static mut [u8; MAX_FRAME_LEN],
    ) -> Self {
        stream.set_channel(channel);
        stream.set_direction(DmaDirection::MemoryToPeripheral);
        stream.set_peripheral_address(usart.dr().as_ptr() as u32);
        stream.set_memory_address(buffer.as_ptr() as u32);
        stream.set_memory_increment(true);
        stream.set_peripheral_increment(false);
        stream.set_circular_mode(false);
        Self {
            stream,
            usart,
            buffer,
        }
    }

    /// True when the last frame has left: handed over by the DMA, and its last byte shifted
    /// out by the USART (transmission complete), so that the next frame, and the `TimeSync`
    /// stamped as it is packed, go on the wire at once rather than up to two characters
    /// (22 µs at 921 600 baud) later.
    pub fn is_idle(&self) -> bool {
        !self.stream.is_enabled() && self.usart.sr().read().tc().bit_is_set()
    }

    /// Starts sending `frame` (at most `MAX_FRAME_LEN` bytes; the caller waits for idle).
    pub fn send(&mut self, frame: &[u8]) {
        let n = frame.len().min(MAX_FRAME_LEN);
        self.buffer[..n].copy_from_slice(&frame[..n]);
        self.stream.clear_all_flags();
        // TC (bit 6) is cleared by writing 0 before the DMA starts, as the reference manual
        // asks; 1 written to the other write-0-to-clear flags (RXNE, LBD, CTS) leaves them.
        // SAFETY: SR's other bits are read-only or cleared only by a 0.
        self.usart.sr().write(|w| unsafe { w.bits(!(1 << 6)) });
        self.stream.set_number_of_transfers(n as u16);
        compiler_fence(Ordering::SeqCst);
        // SAFETY: the stream is idle and configured, and the buffer lives forever.
        unsafe { self.stream.enable() };
    }
}

/// A USART transmitter that blocks for its first byte, as embedded-io asks.
pub struct BlockingTx<T>(pub T);

impl<T: embedded_io::ErrorType> embedded_io::ErrorType for BlockingTx<T> {
    type Error = T::Error;
}

impl<T: embedded_io::Write> embedded_io::Write for BlockingTx<T> {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        loop {
            let n = self.0.write(buf)?;
            if n > 0 || buf.is_empty() {
                return Ok(n);
            }
        }
    }
    fn flush(&mut self) -> Result<(), Self::Error> {
        self.0.flush()
    }
}

impl<T: embedded_io::Write + TxISR> embedded_io::WriteReady for BlockingTx<T> {
    fn write_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(self.0.is_tx_empty())
    }
}
