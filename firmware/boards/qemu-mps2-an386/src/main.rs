//! The sensor-sync firmware on QEMU's mps2-an386 board: wiring only, the logic is
//! `groundenc-firmware`'s.
//!
//! | UART | role | baud |
//! |---|---|---|
//! | 0 | host link (frames out, commands in) | 921 600 |
//! | 1 | Noggin GPR | 115 200 |
//! | 2 | XSENS MTi-30 | 921 600 |
//! | 3 | encoder stimulus: QEMU has no quadrature timer, so the harness sends the count | 115 200 |
//!
//! Stimulus records: `b'C'` + `i32` little-endian sets the encoder timer's count; `b'Q'`
//! ends the run: the board drains its frames for 10 ms and exits QEMU (semihosting).
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use cortex_m_semihosting::debug;
use groundenc_board_qemu::cmsdk::{DualTimer, Uart, UART_BASES};
use groundenc_firmware::clock::ExtendedClock;
use groundenc_firmware::encoder::{EncoderTimer, HardwareEncoder};
use groundenc_firmware::sync::SensorSync;

/// The board's peripheral clock (and the clock of every timestamp).
const CLOCK_HZ: u32 = 25_000_000;

/// The encoder "timer": the count the harness last sent on the stimulus UART.
#[derive(Default)]
struct StimulusCounter {
    count: u32,
    changed_at: Option<u64>,
    record: [u8; 5],
    len: usize,
}

impl StimulusCounter {
    /// Takes stimulus bytes; returns true when the harness asked to quit.
    fn take(&mut self, bytes: &[u8], now: u64) -> bool {
        for &b in bytes {
            if self.len == 0 {
                match b {
                    b'Q' => return true,
                    b'C' => self.len = 1,
                    _ => {} // not a record start: skip
                }
                continue;
            }
            self.record[self.len] = b;
            self.len += 1;
            if self.len == 5 {
                self.len = 0;
                let [_, a, b, c, d] = self.record;
                let count = u32::from_le_bytes([a, b, c, d]);
                if count != self.count {
                    self.count = count;
                    self.changed_at = Some(now);
                }
            }
        }
        false
    }
}

impl EncoderTimer for StimulusCounter {
    const BITS: u32 = 32;
    fn count(&mut self) -> u32 {
        self.count
    }
    fn captured_edge_tick(&mut self) -> Option<u64> {
        self.changed_at.take()
    }
}

#[entry]
fn main() -> ! {
    let clock = ExtendedClock::new(DualTimer::start(), CLOCK_HZ);
    let sync = cortex_m::singleton!(: Option<SensorSync> =
        SensorSync::new("qemu-mps2-an386", env!("CARGO_PKG_VERSION"), CLOCK_HZ));
    let Some(Some(sync)) = sync else {
        panic!("board name too long for Hello");
    };
    let config = sync.config().clone();
    let mut host = Uart::new(UART_BASES[0], config.host_baud, CLOCK_HZ);
    let mut gpr = Uart::new(UART_BASES[1], config.gpr_baud, CLOCK_HZ);
    let mut imu = Uart::new(UART_BASES[2], config.imu_baud, CLOCK_HZ);
    let mut stimulus = Uart::new(UART_BASES[3], 115_200, CLOCK_HZ);
    let mut encoder = HardwareEncoder::new(StimulusCounter::default());
    let mut quit_at = None;
    let mut buf = [0u8; 64];
    loop {
        clock.catch_up();
        let now = clock.now();
        let n = host.read_available(&mut buf);
        if n > 0 {
            sync.on_host_bytes(&buf[..n], now);
        }
        let n = gpr.read_available(&mut buf);
        if n > 0 {
            sync.on_gpr_bytes(&buf[..n], now);
        }
        let n = imu.read_available(&mut buf);
        if n > 0 {
            sync.on_imu_bytes(&buf[..n], now);
        }
        for uart in [&mut host, &mut gpr, &mut imu] {
            if uart.take_overrun() {
                sync.on_uart_overrun();
            }
        }
        let n = stimulus.read_available(&mut buf);
        if encoder.timer_mut().take(&buf[..n], now) && quit_at.is_none() {
            quit_at = Some(now + u64::from(CLOCK_HZ) / 100);
        }
        let reading = encoder.update();
        // The UARTs cannot fail (their error type is Infallible).
        let _ = sync.poll(now, reading, &mut gpr, &mut host);
        if quit_at.is_some_and(|t| now >= t) {
            debug::exit(debug::EXIT_SUCCESS);
        }
    }
}
