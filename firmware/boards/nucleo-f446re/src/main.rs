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
//! circular DMA buffers that the main loop drains; the DMA's transfer-complete interrupts
//! count its laps, so a lapped reader counts what it lost, and the USARTs' idle-line and
//! error interrupts mark when a burst ended (IMU messages are stamped at arrival) and count
//! overruns. Frames to the host go out whole by DMA (DMA1 stream 6). The drivers are in
//! `drivers.rs`; this file is wiring.
#![no_std]
#![no_main]

mod drivers;

use panic_halt as _;

use cortex_m_rt::entry;
use drivers::{BlockingTx, DmaRx, DmaTx, Encoder, RxPort, RxStream, Tim5, CLOCK_HZ};
use groundenc_firmware::clock::ExtendedClock;
use groundenc_firmware::encoder::HardwareEncoder;
use groundenc_firmware::gpr::{PulseTrigger, RadarPort};
use groundenc_firmware::sync::SensorSync;
use groundenc_protocol::MAX_FRAME_LEN;
use stm32f4xx_hal::dma::{DmaChannel, StreamsTuple};
use stm32f4xx_hal::prelude::*;
use stm32f4xx_hal::qei::Qei;
use stm32f4xx_hal::rcc::{Config, Enable};
use stm32f4xx_hal::serial::{config::Config as SerialConfig, config::DmaConfig, Serial};
use stm32f4xx_hal::{interrupt, pac};

/// The host link's, the GPR's and the IMU's receive ports, shared with their interrupts.
static HOST_RX: RxPort = RxPort::new();
static GPR_RX: RxPort = RxPort::new();
static IMU_RX: RxPort = RxPort::new();

fn usart(ptr: *const pac::usart1::RegisterBlock) -> &'static pac::usart1::RegisterBlock {
    // SAFETY: a USART's register block; its status and data registers are read by its one
    // interrupt, its control registers written once before that interrupt is unmasked.
    unsafe { &*ptr }
}

#[interrupt]
fn DMA1_STREAM5() {
    // SAFETY: the write-1-to-clear flag register of the stream this interrupt is for.
    unsafe { &*pac::DMA1::ptr() }
        .hifcr()
        .write(|w| w.ctcif5().clear());
    HOST_RX.on_lap();
}

#[interrupt]
fn DMA2_STREAM2() {
    // SAFETY: as for DMA1_STREAM5.
    unsafe { &*pac::DMA2::ptr() }
        .lifcr()
        .write(|w| w.ctcif2().clear());
    GPR_RX.on_lap();
}

#[interrupt]
fn DMA2_STREAM1() {
    // SAFETY: as for DMA1_STREAM5.
    unsafe { &*pac::DMA2::ptr() }
        .lifcr()
        .write(|w| w.ctcif1().clear());
    IMU_RX.on_lap();
}

/// The board clock, read by the main loop and the USARTs' interrupts (which stamp bursts).
static CLOCK: ExtendedClock<Tim5> = ExtendedClock::new(Tim5, CLOCK_HZ);

/// The receive streams: DMA1 stream 5 (host), DMA2 streams 2 (GPR) and 1 (IMU).
fn host_stream() -> RxStream {
    RxStream::new(pac::DMA1::ptr().cast(), 5)
}
fn gpr_stream() -> RxStream {
    RxStream::new(pac::DMA2::ptr(), 2)
}
fn imu_stream() -> RxStream {
    RxStream::new(pac::DMA2::ptr(), 1)
}

#[interrupt]
fn USART2() {
    let now = CLOCK.now();
    HOST_RX.on_usart(usart(pac::USART2::ptr()), &host_stream(), now);
}

#[interrupt]
fn USART1() {
    let now = CLOCK.now();
    GPR_RX.on_usart(usart(pac::USART1::ptr()), &gpr_stream(), now);
}

#[interrupt]
fn USART6() {
    let now = CLOCK.now();
    IMU_RX.on_usart(usart(pac::USART6::ptr()), &imu_stream(), now);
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
    Tim5::start(&dp.TIM5);
    let clock = &CLOCK;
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
    // Configured here (pins, baud, DMA); the DMA streams below move its bytes.
    let Ok(_host) = Serial::<_, u8>::new(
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
    let Ok(_imu) = Serial::<_, u8>::new(
        dp.USART6,
        (gpioc.pc6, gpioc.pc7),
        serial(config.imu_baud),
        &mut rcc,
    ) else {
        panic!("USART6")
    };
    let (gpr_tx, _) = gpr.split();
    let pulse = PulseTrigger::new(
        gpioa.pa8.into_push_pull_output(),
        cp.SYST.delay(&rcc.clocks),
        10_000,
    );
    let mut radar = RadarPort {
        serial: BlockingTx(gpr_tx),
        pulse,
    };

    let dma1 = StreamsTuple::new(dp.DMA1, &mut rcc);
    let dma2 = StreamsTuple::new(dp.DMA2, &mut rcc);
    let (usart2, usart1, usart6) = (
        usart(pac::USART2::ptr()),
        usart(pac::USART1::ptr()),
        usart(pac::USART6::ptr()),
    );
    let mut host_rx = DmaRx::start(
        dma1.5,
        host_stream(),
        DmaChannel::Channel4,
        usart2,
        &HOST_RX,
    );
    let Some(tx_buf) = cortex_m::singleton!(: [u8; MAX_FRAME_LEN] = [0; MAX_FRAME_LEN]) else {
        panic!("buffer made twice")
    };
    let mut host_tx = DmaTx::new(dma1.6, DmaChannel::Channel4, usart2, tx_buf);
    let mut gpr_rx = DmaRx::start(dma2.2, gpr_stream(), DmaChannel::Channel4, usart1, &GPR_RX);
    let mut imu_rx = DmaRx::start(dma2.1, imu_stream(), DmaChannel::Channel5, usart6, &IMU_RX);
    // A lap is counted before any idle mark is taken after it: the DMA interrupts preempt
    // the USARTs' (a lower number is a higher priority; 4 bits, the top of the byte).
    let mut nvic = cp.NVIC;
    for (irq, priority) in [
        (pac::Interrupt::DMA1_STREAM5, 0x10),
        (pac::Interrupt::DMA2_STREAM2, 0x10),
        (pac::Interrupt::DMA2_STREAM1, 0x10),
        (pac::Interrupt::USART2, 0x20),
        (pac::Interrupt::USART1, 0x20),
        (pac::Interrupt::USART6, 0x20),
    ] {
        // SAFETY: each handler above touches only its own port and flags, and the
        // priorities are set before any of them is unmasked.
        unsafe {
            nvic.set_priority(irq, priority);
            cortex_m::peripheral::NVIC::unmask(irq);
        }
    }

    let (host_baud, imu_baud) = (config.host_baud, config.imu_baud);
    let mut buf = [0u8; 128];
    loop {
        clock.catch_up();
        let now = clock.now();
        // Host frames and IMU messages are read burst by burst, each stamped by its own
        // last byte: a ping's receive tick and an IMU sample's stamp are not the loop's.
        let mut lost = host_rx.drain_bursts(&mut buf, clock, host_baud, |bytes, tick| {
            sync.on_host_bytes(bytes, tick)
        });
        let gpr = gpr_rx.read(&mut buf);
        lost += gpr.lost;
        if gpr.len > 0 {
            sync.on_gpr_bytes(&buf[..gpr.len], now);
        }
        lost += imu_rx.drain_bursts(&mut buf, clock, imu_baud, |bytes, tick| {
            sync.on_imu_bytes(bytes, tick)
        });
        let overruns = host_rx.take_overruns() + gpr_rx.take_overruns() + imu_rx.take_overruns();
        lost += u64::from(overruns);
        if lost > 0 {
            sync.on_bytes_lost(lost);
        }
        let reading = encoder.update();
        // A UART error leaves the request unsent; the radar's timeout counts it.
        let _ = sync.poll_sensors(now, reading, &mut radar);
        if host_tx.is_idle() {
            // The clock read again: a TimeSync in this frame is stamped as it leaves.
            if let Some(frame) = sync.next_frame(clock.now()) {
                host_tx.send(frame);
            }
        }
    }
}
