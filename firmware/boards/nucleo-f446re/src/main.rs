//! The sensor-sync firmware on an ST NUCLEO-F446RE: wiring only, the logic is
//! `groundenc-firmware`'s.
//!
//! | signal | pin | peripheral |
//! |---|---|---|
//! | host link TX / RX | PA2 / PA3 | USART2 (the ST-LINK's virtual COM port), 921 600 baud |
//! | GPR TX / RX | PA9 / PA10 | USART1, 115 200 baud (RS-232 level shifter to the Noggin) |
//! | IMU TX / RX | PC6 / PC7 | USART6, 921 600 baud (MTi-30) |
//! | encoder A / B | PA15 / PB3 | TIM2 in encoder mode (×4, 32-bit) |
//! | encoder A, again | PA0 | TIM5 channel 1: captures the time of every A edge |
//! | radar trigger out | PA8 | push-pull, a 10 µs high pulse per trace (`TriggerOutput::Pulse`) |
//!
//! TIM5 runs free at 84 MHz over 32 bits and is the board clock. Received bytes land in
//! circular DMA buffers that the main loop drains, so no byte waits on an interrupt; frames
//! to the host go out whole by DMA (DMA1 stream 6).
#![no_std]
#![no_main]

use panic_halt as _;

use core::sync::atomic::{compiler_fence, Ordering};
use cortex_m_rt::entry;
use groundenc_firmware::clock::{ExtendedClock, HardwareCounter};
use groundenc_firmware::encoder::{EncoderTimer, HardwareEncoder};
use groundenc_firmware::gpr::{PulseTrigger, RadarPort};
use groundenc_firmware::sync::SensorSync;
use groundenc_protocol::MAX_FRAME_LEN;
use stm32f4xx_hal::dma::traits::{PeriAddress, Stream};
use stm32f4xx_hal::dma::{DmaChannel, DmaDirection, StreamsTuple};
use stm32f4xx_hal::pac;
use stm32f4xx_hal::prelude::*;
use stm32f4xx_hal::qei::Qei;
use stm32f4xx_hal::rcc::{Config, Enable};
use stm32f4xx_hal::serial::{config::Config as SerialConfig, config::DmaConfig, Serial, TxISR};

/// TIM5's clock: APB1 timers at twice the 42 MHz APB1 clock.
const CLOCK_HZ: u32 = 84_000_000;
/// Bytes of each circular receive buffer: milliseconds of traffic at the highest baud.
const RX_BUFFER_LEN: usize = 1024;

/// TIM5, free-running: the board clock, and the capture of encoder A's edges.
struct Tim5;

impl Tim5 {
    fn start(tim: &pac::TIM5) -> Self {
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

/// TIM2 in encoder mode, with TIM5's capture of the last A edge.
struct Encoder<'c> {
    qei: Qei<pac::TIM2>,
    clock: &'c ExtendedClock<Tim5>,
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
        // Reading CCR1 clears the flag; the capture is at most one wrap old.
        let captured = tim.ccr1().read().bits();
        let now = self.clock.now();
        Some(now - u64::from((now as u32).wrapping_sub(captured)))
    }
}

/// A USART receiver draining a circular DMA buffer.
struct DmaRx<S> {
    stream: S,
    buffer: &'static [u8; RX_BUFFER_LEN],
    read: usize,
}

impl<S: Stream> DmaRx<S> {
    /// Starts `stream` copying from `peripheral` into `buffer` forever.
    fn start(
        mut stream: S,
        channel: DmaChannel,
        peripheral: u32,
        buffer: &'static mut [u8; RX_BUFFER_LEN],
    ) -> Self {
        stream.set_channel(channel);
        stream.set_direction(DmaDirection::PeripheralToMemory);
        stream.set_peripheral_address(peripheral);
        stream.set_memory_address(buffer.as_ptr() as u32);
        stream.set_number_of_transfers(RX_BUFFER_LEN as u16);
        stream.set_memory_increment(true);
        stream.set_peripheral_increment(false);
        stream.set_circular_mode(true);
        compiler_fence(Ordering::SeqCst);
        // SAFETY: the stream is configured and `buffer` lives forever.
        unsafe { stream.enable() };
        Self {
            stream,
            buffer,
            read: 0,
        }
    }

    /// Copies the bytes the DMA wrote since the last call into `out`; returns how many.
    fn read_available(&mut self, out: &mut [u8]) -> usize {
        let write =
            (RX_BUFFER_LEN - usize::from(self.stream.number_of_transfers())) % RX_BUFFER_LEN;
        let mut n = 0;
        while self.read != write && n < out.len() {
            compiler_fence(Ordering::SeqCst);
            // SAFETY: the DMA writes ahead of `write`; this byte is behind it.
            out[n] = unsafe { core::ptr::read_volatile(&self.buffer[self.read]) };
            self.read = (self.read + 1) % RX_BUFFER_LEN;
            n += 1;
        }
        n
    }
}

/// The host link's transmitter: whole frames by DMA, from a buffer the frame is copied to.
struct DmaTx<S> {
    stream: S,
    buffer: &'static mut [u8; MAX_FRAME_LEN],
}

impl<S: Stream> DmaTx<S> {
    /// `stream` writing to `peripheral` (a USART's data register) on `channel`.
    fn new(
        mut stream: S,
        channel: DmaChannel,
        peripheral: u32,
        buffer: &'static mut [u8; MAX_FRAME_LEN],
    ) -> Self {
        stream.set_channel(channel);
        stream.set_direction(DmaDirection::MemoryToPeripheral);
        stream.set_peripheral_address(peripheral);
        stream.set_memory_address(buffer.as_ptr() as u32);
        stream.set_memory_increment(true);
        stream.set_peripheral_increment(false);
        stream.set_circular_mode(false);
        Self { stream, buffer }
    }

    /// True when the last frame has been handed to the USART.
    fn is_idle(&self) -> bool {
        !self.stream.is_enabled()
    }

    /// Starts sending `frame` (at most `MAX_FRAME_LEN` bytes; the caller waits for idle).
    fn send(&mut self, frame: &[u8]) {
        let n = frame.len().min(MAX_FRAME_LEN);
        self.buffer[..n].copy_from_slice(&frame[..n]);
        self.stream.clear_all_flags();
        self.stream.set_number_of_transfers(n as u16);
        compiler_fence(Ordering::SeqCst);
        // SAFETY: the stream is idle and configured, and the buffer lives forever.
        unsafe { self.stream.enable() };
    }
}

/// A USART transmitter that blocks for its first byte, as embedded-io asks.
struct BlockingTx<T>(T);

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

#[entry]
fn main() -> ! {
    let (Some(dp), Some(cp)) = (pac::Peripherals::take(), cortex_m::Peripherals::take()) else {
        panic!("peripherals taken twice");
    };
    // The ST-LINK feeds an 8 MHz clock to HSE (bypass).
    let mut rcc = dp.RCC.freeze(
        Config::hse(8.MHz())
            .bypass_hse_oscillator()
            .sysclk(168.MHz()),
    );
    let gpioa = dp.GPIOA.split(&mut rcc);
    let gpiob = dp.GPIOB.split(&mut rcc);
    let gpioc = dp.GPIOC.split(&mut rcc);

    pac::TIM5::enable(&mut rcc);
    let _capture_pin = gpioa.pa0.into_alternate::<2>();
    let clock = cortex_m::singleton!(: ExtendedClock<Tim5> =
        ExtendedClock::new(Tim5::start(&dp.TIM5), CLOCK_HZ));
    let Some(clock) = clock else {
        panic!("clock made twice")
    };
    // PA15 and PB3 come out of reset as JTAG pins: make them plain inputs first.
    let encoder_pins = (gpioa.pa15.into_input(), gpiob.pb3.into_input());
    let qei = Qei::new(dp.TIM2, encoder_pins, &mut rcc);
    let mut encoder = HardwareEncoder::new(Encoder { qei, clock });

    // This board wires a trigger pin (PA8), so pulses may be configured.
    let sync = cortex_m::singleton!(: Option<SensorSync> =
        SensorSync::new("nucleo-f446re", env!("CARGO_PKG_VERSION"), CLOCK_HZ)
            .map(SensorSync::with_pulse_trigger));
    let Some(Some(sync)) = sync else {
        panic!("board name too long for Hello")
    };
    let config = sync.config().clone();
    let serial = |baud: u32| {
        SerialConfig::default()
            .baudrate(baud.bps())
            .dma(DmaConfig::TxRx)
    };
    let Ok(host) = Serial::new(
        dp.USART2,
        (gpioa.pa2, gpioa.pa3),
        serial(config.host_baud),
        &mut rcc,
    ) else {
        panic!("USART2")
    };
    let Ok(gpr) = Serial::new(
        dp.USART1,
        (gpioa.pa9, gpioa.pa10),
        serial(config.gpr_baud),
        &mut rcc,
    ) else {
        panic!("USART1")
    };
    let Ok(imu) = Serial::new(
        dp.USART6,
        (gpioc.pc6, gpioc.pc7),
        serial(config.imu_baud),
        &mut rcc,
    ) else {
        panic!("USART6")
    };
    let (host_tx, host_rx) = host.split();
    let (gpr_tx, gpr_rx) = gpr.split();
    let (_imu_tx, imu_rx) = imu.split();
    let pulse = PulseTrigger::new(
        gpioa.pa8.into_push_pull_output(),
        cp.SYST.delay(&rcc.clocks),
        10_000,
    );
    let (host_tx_address, mut radar) = (
        host_tx.address(),
        RadarPort {
            serial: BlockingTx(gpr_tx),
            pulse,
        },
    );

    let dma1 = StreamsTuple::new(dp.DMA1, &mut rcc);
    let dma2 = StreamsTuple::new(dp.DMA2, &mut rcc);
    let buffers = cortex_m::singleton!(: [[u8; RX_BUFFER_LEN]; 3] = [[0; RX_BUFFER_LEN]; 3]);
    let Some([host_buf, gpr_buf, imu_buf]) = buffers.map(|b| b.each_mut()) else {
        panic!("buffers made twice")
    };
    let mut host_rx = DmaRx::start(dma1.5, DmaChannel::Channel4, host_rx.address(), host_buf);
    let Some(tx_buf) = cortex_m::singleton!(: [u8; MAX_FRAME_LEN] = [0; MAX_FRAME_LEN]) else {
        panic!("buffer made twice")
    };
    let mut host_tx = DmaTx::new(dma1.6, DmaChannel::Channel4, host_tx_address, tx_buf);
    let mut gpr_rx = DmaRx::start(dma2.2, DmaChannel::Channel4, gpr_rx.address(), gpr_buf);
    let mut imu_rx = DmaRx::start(dma2.1, DmaChannel::Channel5, imu_rx.address(), imu_buf);

    let mut buf = [0u8; 128];
    loop {
        clock.catch_up();
        let now = clock.now();
        let n = host_rx.read_available(&mut buf);
        if n > 0 {
            sync.on_host_bytes(&buf[..n], now);
        }
        let n = gpr_rx.read_available(&mut buf);
        if n > 0 {
            sync.on_gpr_bytes(&buf[..n], now);
        }
        let n = imu_rx.read_available(&mut buf);
        if n > 0 {
            sync.on_imu_bytes(&buf[..n], now);
        }
        let reading = encoder.update();
        // A UART error leaves the request unsent; the radar's timeout counts it.
        let _ = sync.poll_sensors(now, reading, &mut radar);
        if host_tx.is_idle() {
            if let Some(frame) = sync.next_frame(now) {
                host_tx.send(frame);
            }
        }
    }
}
