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
//! Stimulus records, one per line so that bytes lost at boot cost one record: `C<count>`
//! sets the encoder timer to a decimal count; `Q` ends the run: the board sends what it
//! still holds, then exits QEMU (semihosting); `R` resets the board (`SYSRESETREQ`), as a
//! watchdog would.
//!
//! The board writes its clock back on UART3 as `T<ticks>\n` every millisecond of its
//! time. Run under `-icount`, QEMU's clock (the board's timers) counts the instructions the
//! board executes, whatever the host's speed, and the harness paces the devices by these
//! lines, so that a loaded host slows the whole rig down instead of delaying its bytes.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use cortex_m_semihosting::debug;
use groundenc_board_qemu::cmsdk::{DualTimer, Uart, UART_BASES};
use groundenc_firmware::clock::ExtendedClock;
use groundenc_firmware::encoder::{EncoderTimer, HardwareEncoder};
use groundenc_firmware::gpr::{NoPulse, RadarPort};
use groundenc_firmware::sync::SensorSync;

/// The board's peripheral clock (and the clock of every timestamp).
const CLOCK_HZ: u32 = 25_000_000;

/// Board ticks between the clock lines on the stimulus UART: 1 ms.
const CLOCK_LINE_TICKS: u64 = CLOCK_HZ as u64 / 1000;

/// The board's clock written back to the harness, a line at a time, never waiting: a line
/// the UART has not taken whole yet is not followed by another.
#[derive(Default)]
struct ClockLines {
    line: heapless::String<24>,
    written: usize,
    next_tick: u64,
}

impl ClockLines {
    /// Writes what the UART takes now of the line due by `now`.
    fn poll(&mut self, now: u64, uart: &mut Uart) {
        use core::fmt::Write as _;
        if self.written == self.line.len() && now >= self.next_tick {
            self.line.clear();
            // `T`, 20 digits at most and the newline: the line always fits.
            let _ = write!(self.line, "T{now}\n");
            self.written = 0;
            self.next_tick = now + CLOCK_LINE_TICKS;
        }
        let rest = &self.line.as_bytes()[self.written..];
        if !rest.is_empty() && embedded_io::WriteReady::write_ready(uart) == Ok(true) {
            self.written += embedded_io::Write::write(uart, rest).unwrap_or(0);
        }
    }
}

/// The encoder "timer": the count the harness last sent on the stimulus UART.
#[derive(Default)]
struct StimulusCounter {
    count: u32,
    changed_at: Option<u64>,
    line: heapless::Vec<u8, 16>,
    // A line longer than any record: skipped up to its newline.
    overlong: bool,
}

impl StimulusCounter {
    /// Takes stimulus bytes; returns true when the harness asked to quit.
    fn take(&mut self, bytes: &[u8], now: u64) -> bool {
        let mut quit = false;
        for &b in bytes {
            if b != b'\n' {
                self.overlong |= self.line.push(b).is_err();
                continue;
            }
            if !self.overlong {
                match self.line.split_first() {
                    Some((b'Q', [])) => quit = true,
                    // A reset as a watchdog's or a brown-out's: the whole machine starts
                    // again from its reset vector.
                    Some((b'R', [])) => cortex_m::peripheral::SCB::sys_reset(),
                    Some((b'C', digits)) => {
                        if let Some(count) = parse_i32(digits) {
                            self.set(count as u32, now);
                        }
                    }
                    _ => {} // not a record: skipped
                }
            }
            self.line.clear();
            self.overlong = false;
        }
        quit
    }

    fn set(&mut self, count: u32, now: u64) {
        if count != self.count {
            self.count = count;
            self.changed_at = Some(now);
        }
    }
}

/// A decimal `i32` with an optional minus sign.
fn parse_i32(text: &[u8]) -> Option<i32> {
    let (negative, digits) = match text.split_first()? {
        (b'-', rest) => (true, rest),
        _ => (false, text),
    };
    if digits.is_empty() {
        return None;
    }
    let mut value: i32 = 0;
    for &d in digits {
        if !d.is_ascii_digit() {
            return None;
        }
        value = value.checked_mul(10)?.checked_add(i32::from(d - b'0'))?;
    }
    Some(if negative { -value } else { value })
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
    // QEMU has no trigger pin: serial requests only.
    let mut radar = RadarPort {
        serial: Uart::new(UART_BASES[1], config.gpr_baud, CLOCK_HZ),
        pulse: NoPulse,
    };
    let mut imu = Uart::new(UART_BASES[2], config.imu_baud, CLOCK_HZ);
    let mut stimulus = Uart::new(UART_BASES[3], 115_200, CLOCK_HZ);
    let mut encoder = HardwareEncoder::new(StimulusCounter::default());
    let mut clock_lines = ClockLines::default();
    let mut quitting = false;
    let mut buf = [0u8; 64];
    loop {
        clock.catch_up();
        let now = clock.now();
        let n = host.read_available(&mut buf);
        if n > 0 {
            sync.on_host_bytes(&buf[..n], now);
        }
        let n = radar.serial.read_available(&mut buf);
        if n > 0 {
            sync.on_gpr_bytes(&buf[..n], now);
        }
        let n = imu.read_available(&mut buf);
        if n > 0 {
            sync.on_imu_bytes(&buf[..n], now);
        }
        for uart in [&mut host, &mut radar.serial, &mut imu] {
            if uart.take_overrun() {
                sync.on_bytes_lost(1);
            }
        }
        let n = stimulus.read_available(&mut buf);
        quitting |= encoder.timer_mut().take(&buf[..n], now);
        clock_lines.poll(now, &mut stimulus);
        let reading = encoder.update();
        // The UARTs cannot fail (their error type is Infallible).
        let _ = sync.poll_sensors(now, reading, &mut radar);
        // The clock read again: a TimeSync in the next frame is stamped as it leaves.
        let _ = sync.transmit(clock.now(), &mut host);
        if quitting && sync.is_drained() {
            debug::exit(debug::EXIT_SUCCESS);
        }
    }
}
