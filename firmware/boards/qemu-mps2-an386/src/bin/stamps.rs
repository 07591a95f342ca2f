//! How far a `TimeSync`'s send stamp is from the tick its frame's first byte is handed to
//! the host link, measured in QEMU with `-icount shift=0` (one instruction a nanosecond):
//! the board's own logic, clock and transmitter, with a link that notes the truth. Printed
//! on the semihosting console; `cargo xtask bench firmware` runs it. Its own image, so that
//! the cost image's inlining is not changed by it.
#![no_std]
#![no_main]

use core::convert::Infallible;
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use groundenc_board_qemu::cmsdk::DualTimer;
use groundenc_board_qemu::measure::{command, imu_message};
use groundenc_firmware::clock::ExtendedClock;
use groundenc_firmware::sync::SensorSync;
use groundenc_protocol::{BoardMessage, Deframer, Envelope, HostMessage, Ping};

const CLOCK_HZ: u32 = 25_000_000;
const PINGS: u32 = 20;

/// A host link that notes when each frame's first byte is handed to it, and how far from
/// that tick the `TimeSync` stamps in its frames are.
struct StampCheck<'c> {
    clock: &'c ExtendedClock<DualTimer>,
    deframer: Deframer,
    frame_started: Option<u64>,
    time_syncs: u32,
    worst_ticks: u64,
}

impl embedded_io::ErrorType for StampCheck<'_> {
    type Error = Infallible;
}

impl embedded_io::Write for StampCheck<'_> {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Infallible> {
        for byte in buf {
            let started = *self.frame_started.get_or_insert_with(|| self.clock.now());
            let (event, _) = self.deframer.feed(core::slice::from_ref(byte));
            if let Some(Ok(frame)) = event {
                for message in frame.messages::<Envelope<BoardMessage>>() {
                    if let Ok(Envelope {
                        message: BoardMessage::TimeSync(t),
                        ..
                    }) = message
                    {
                        self.time_syncs += 1;
                        let off = t.board_send_tick.abs_diff(started);
                        self.worst_ticks = self.worst_ticks.max(off);
                    }
                }
            }
            if *byte == 0 {
                self.frame_started = None;
            }
        }
        Ok(buf.len())
    }
    fn flush(&mut self) -> Result<(), Infallible> {
        Ok(())
    }
}

impl embedded_io::WriteReady for StampCheck<'_> {
    fn write_ready(&mut self) -> Result<bool, Infallible> {
        Ok(true)
    }
}

#[entry]
fn main() -> ! {
    let clock = ExtendedClock::new(DualTimer::start(), CLOCK_HZ);
    let Some(Some(sync)) = cortex_m::singleton!(: Option<SensorSync> =
        SensorSync::new("qemu-stamps", env!("CARGO_PKG_VERSION"), CLOCK_HZ))
    else {
        panic!("no SensorSync");
    };
    command(sync, 0, HostMessage::Start, clock.now());
    let mut message = [0u8; 128];
    let len = imu_message(&mut message);
    let mut link = StampCheck {
        clock: &clock,
        deframer: Deframer::new(),
        frame_started: None,
        time_syncs: 0,
        worst_ticks: 0,
    };
    // Each ping among IMU traffic, its reply packed when the flush interval is up.
    for k in 0..PINGS {
        let ping = HostMessage::Ping(Ping {
            host_send_ns: u64::from(k),
        });
        command(sync, 1 + k, ping, clock.now());
        for _ in 0..4 {
            sync.on_imu_bytes(&message[..len], clock.now());
        }
        while !sync.is_drained() {
            let _ = sync.transmit(clock.now(), &mut link);
        }
    }
    hprintln!("stamps.time_syncs {}", link.time_syncs);
    hprintln!(
        "stamps.worst_ns {}",
        link.worst_ticks * 1_000_000_000 / u64::from(CLOCK_HZ)
    );
    debug::exit(debug::EXIT_SUCCESS);
    loop {}
}
