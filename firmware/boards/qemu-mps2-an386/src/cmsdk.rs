//! Drivers for the two Arm CMSDK peripherals the board uses: the APB UART and the APB dual
//! timer. Just enough of each, by their register maps.

use core::convert::Infallible;
use core::ptr::{read_volatile, write_volatile};
use groundenc_firmware::clock::HardwareCounter;

/// Base addresses of UART0..3 on mps2-an386.
pub const UART_BASES: [usize; 4] = [0x4000_4000, 0x4000_5000, 0x4000_6000, 0x4000_7000];
const DUAL_TIMER_BASE: usize = 0x4000_2000;

// UART registers and bits.
const DATA: usize = 0x00;
const STATE: usize = 0x04;
const CTRL: usize = 0x08;
const BAUDDIV: usize = 0x10;
const STATE_TX_FULL: u32 = 1 << 0;
const STATE_RX_FULL: u32 = 1 << 1;
const STATE_RX_OVERRUN: u32 = 1 << 3;
const CTRL_TX_RX_ENABLE: u32 = 0b11;

fn read(addr: usize) -> u32 {
    // SAFETY: `addr` is one of this module's MMIO registers, always mapped on mps2-an386.
    unsafe { read_volatile(addr as *const u32) }
}

fn write(addr: usize, value: u32) {
    // SAFETY: as for `read`.
    unsafe { write_volatile(addr as *mut u32, value) }
}

/// One CMSDK APB UART, polled.
pub struct Uart {
    base: usize,
}

impl Uart {
    /// Enables the UART at `base` at `baud` on a `clock_hz` peripheral clock.
    pub fn new(base: usize, baud: u32, clock_hz: u32) -> Self {
        write(base + BAUDDIV, (clock_hz / baud).max(16));
        write(base + CTRL, CTRL_TX_RX_ENABLE);
        // A read of DATA is what tells QEMU's model the UART takes input again: enabling
        // it does not, and after a reset the host's bytes would wait for QEMU's next timer.
        let _ = read(base + DATA);
        Self { base }
    }

    /// Reads the bytes waiting now into `buf`; returns how many.
    pub fn read_available(&mut self, buf: &mut [u8]) -> usize {
        let mut n = 0;
        while n < buf.len() && read(self.base + STATE) & STATE_RX_FULL != 0 {
            buf[n] = read(self.base + DATA) as u8;
            n += 1;
        }
        n
    }

    /// True once per receive overrun (the flag is cleared).
    pub fn take_overrun(&mut self) -> bool {
        let overrun = read(self.base + STATE) & STATE_RX_OVERRUN != 0;
        if overrun {
            write(self.base + STATE, STATE_RX_OVERRUN);
        }
        overrun
    }

    fn tx_full(&self) -> bool {
        read(self.base + STATE) & STATE_TX_FULL != 0
    }
}

impl embedded_io::ErrorType for Uart {
    type Error = Infallible;
}

impl embedded_io::Write for Uart {
    /// Waits for room for the first byte, then writes while the UART has room.
    fn write(&mut self, buf: &[u8]) -> Result<usize, Infallible> {
        let mut n = 0;
        for &byte in buf {
            if n > 0 && self.tx_full() {
                break;
            }
            while self.tx_full() {}
            write(self.base + DATA, u32::from(byte));
            n += 1;
        }
        Ok(n)
    }

    fn flush(&mut self) -> Result<(), Infallible> {
        while self.tx_full() {}
        Ok(())
    }
}

impl embedded_io::WriteReady for Uart {
    fn write_ready(&mut self) -> Result<bool, Infallible> {
        Ok(!self.tx_full())
    }
}

/// Timer 1 of the dual timer, free-running over 32 bits at the peripheral clock.
pub struct DualTimer;

// Timer 1 registers and control bits.
const LOAD: usize = DUAL_TIMER_BASE;
const VALUE: usize = DUAL_TIMER_BASE + 0x04;
const CONTROL: usize = DUAL_TIMER_BASE + 0x08;
const CONTROL_32_BIT: u32 = 1 << 1;
const CONTROL_ENABLE: u32 = 1 << 7;

impl DualTimer {
    /// Starts timer 1 counting down from `u32::MAX`, wrapping, with no interrupt.
    pub fn start() -> Self {
        write(LOAD, u32::MAX);
        write(CONTROL, CONTROL_32_BIT | CONTROL_ENABLE);
        Self
    }
}

impl HardwareCounter for DualTimer {
    const BITS: u32 = 32;

    /// The down-counter turned into an up-counter.
    fn count(&self) -> u32 {
        u32::MAX - read(VALUE)
    }
}
