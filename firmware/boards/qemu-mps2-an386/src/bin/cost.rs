//! What the firmware's work costs, in instructions, measured in QEMU with `-icount shift=0`:
//! one instruction is one nanosecond of virtual time, so the 25 MHz dual timer counts one
//! tick per 40 instructions. Each item is repeated and averaged. Printed on the semihosting
//! console; `cargo xtask bench` runs it and adds the CPU share on a 168 MHz Cortex-M4.
//!
//! The stack below the entry point is painted first; the deepest word overwritten after the
//! run gives the worst-case stack of this workload.
#![no_std]
#![no_main]

use core::convert::Infallible;
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use groundenc_board_qemu::cmsdk::DualTimer;
use groundenc_board_qemu::measure::{command, imu_message};
use groundenc_firmware::clock::{ExtendedClock, HardwareCounter};
use groundenc_firmware::encoder::EncoderReading;
use groundenc_firmware::gpr::{reply_len, NoPulse, RadarPort, SAMPLES_OFFSET};
use groundenc_firmware::sync::SensorSync;
use groundenc_protocol::{Configure, HostMessage, ImuOutput};

const CLOCK_HZ: u32 = 25_000_000;
const INSTRUCTIONS_PER_TICK: u64 = 1_000_000_000 / CLOCK_HZ as u64;
const REPEAT: u64 = 200;
const STACK_PAINT: u32 = 0xDEAD_BEEF;
const PAINTED_WORDS: usize = 8 * 1024;

/// A port that takes every byte at once (the cost of the UART itself is the board's).
struct Sink;
impl embedded_io::ErrorType for Sink {
    type Error = Infallible;
}
impl embedded_io::Write for Sink {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Infallible> {
        Ok(buf.len())
    }
    fn flush(&mut self) -> Result<(), Infallible> {
        Ok(())
    }
}
impl embedded_io::WriteReady for Sink {
    fn write_ready(&mut self) -> Result<bool, Infallible> {
        Ok(true)
    }
}

fn stack_pointer() -> usize {
    let sp: usize;
    // SAFETY: reads the stack pointer register, nothing else.
    unsafe { core::arch::asm!("mov {}, sp", out(reg) sp) };
    sp
}

/// Paints `PAINTED_WORDS` below the current stack frame.
fn paint_stack() -> usize {
    let top = stack_pointer() - 64;
    for i in 0..PAINTED_WORDS {
        // SAFETY: below the live stack, inside RAM (4 MiB), not yet used.
        unsafe { core::ptr::write_volatile((top - 4 * (i + 1)) as *mut u32, STACK_PAINT) };
    }
    top
}

/// Bytes of painted stack that were overwritten.
fn stack_used(top: usize) -> usize {
    (0..PAINTED_WORDS)
        .rev()
        // SAFETY: the painted region.
        .find(|&i| unsafe { core::ptr::read_volatile((top - 4 * (i + 1)) as *const u32) } != STACK_PAINT)
        .map_or(0, |i| 4 * (i + 1))
}

fn instructions<C: HardwareCounter>(clock: &ExtendedClock<C>, from: u64) -> u64 {
    (clock.now() - from) * INSTRUCTIONS_PER_TICK
}

#[entry]
fn main() -> ! {
    let top = paint_stack();
    let clock = ExtendedClock::new(DualTimer::start(), CLOCK_HZ);
    let Some(Some(sync)) = cortex_m::singleton!(: Option<SensorSync> =
        SensorSync::new("qemu-cost", env!("CARGO_PKG_VERSION"), CLOCK_HZ))
    else {
        panic!("no SensorSync");
    };
    let (mut gpr, mut host) = (
        RadarPort {
            serial: Sink,
            pulse: NoPulse,
        },
        Sink,
    );
    command(sync, 0, HostMessage::Start, 0);
    let still = EncoderReading::default();

    // IMU: one MTData2 message.
    let mut message = [0u8; 128];
    let len = imu_message(&mut message);
    let t = clock.now();
    for i in 0..REPEAT {
        sync.on_imu_bytes(&message[..len], i);
    }
    let per_imu = instructions(&clock, t) / REPEAT;

    // Encoder: a poll at which one encoder sample is due and nothing else.
    let period = u64::from(CLOCK_HZ) / 200;
    let mut now = 1;
    let t = clock.now();
    for _ in 0..REPEAT {
        now += period;
        let _ = sync.poll(now, still, &mut gpr, &mut host);
    }
    let per_encoder_poll = instructions(&clock, t) / REPEAT;

    // A poll with nothing due: the idle main loop's share.
    let t = clock.now();
    for _ in 0..REPEAT {
        let _ = sync.poll(now, still, &mut gpr, &mut host);
    }
    let per_idle_poll = instructions(&clock, t) / REPEAT;

    // GPR: a poll that triggers a trace, then the whole 201-sample reply.
    let mut reply = [0u8; reply_len(201)];
    for (i, b) in reply[SAMPLES_OFFSET..].iter_mut().enumerate() {
        *b = i as u8;
    }
    let mut count = 0;
    let t = clock.now();
    for _ in 0..REPEAT {
        count += 200;
        now += 1;
        let reading = EncoderReading { count, ..still };
        let _ = sync.poll(now, reading, &mut gpr, &mut host);
        sync.on_gpr_bytes(&reply, now);
    }
    let per_trace = instructions(&clock, t) / REPEAT - per_idle_poll;

    // Frames: 10 ms of the nominal mix (4 IMU, 2 encoder samples, a fifth of a trace) packed,
    // encoded and written, per frame.
    let flush = u64::from(CLOCK_HZ) / 100;
    let t = clock.now();
    let mut queueing = 0;
    for k in 0..REPEAT {
        let q = clock.now();
        for i in 0..4 {
            sync.on_imu_bytes(&message[..len], now + i);
        }
        queueing += clock.now() - q;
        now += flush;
        let _ = sync.poll(now, still, &mut gpr, &mut host);
        if k % 5 == 0 {
            count += 200;
            let _ = sync.poll(
                now + 1,
                EncoderReading { count, ..still },
                &mut gpr,
                &mut host,
            );
            sync.on_gpr_bytes(&reply, now + 1);
        }
    }
    let per_frame = ((clock.now() - t - queueing) * INSTRUCTIONS_PER_TICK) / REPEAT;

    // The same IMU messages integrated into increments at 100 Hz (one per 4 samples at
    // 400 Hz): the cost per message, and 10 ms of the mix packed with one increment.
    command(sync, 1, HostMessage::Stop, 0);
    let increments = Configure {
        imu_rate_hz: 400,
        imu_output: ImuOutput::Increments { rate_hz: 100 },
        ..Configure::default()
    };
    command(sync, 2, HostMessage::Configure(increments), 0);
    command(sync, 3, HostMessage::Start, 0);
    let sample_ticks = u64::from(CLOCK_HZ) / 400;
    let t = clock.now();
    for i in 0..REPEAT {
        sync.on_imu_bytes(&message[..len], now + i * sample_ticks);
    }
    let per_imu_integrated = instructions(&clock, t) / REPEAT;
    now += REPEAT * sample_ticks;
    let t = clock.now();
    let mut queueing = 0;
    for _ in 0..REPEAT {
        let q = clock.now();
        for i in 0..4 {
            sync.on_imu_bytes(&message[..len], now + i * sample_ticks);
        }
        queueing += clock.now() - q;
        now += flush;
        let _ = sync.poll(now, still, &mut gpr, &mut host);
    }
    let per_frame_increments = ((clock.now() - t - queueing) * INSTRUCTIONS_PER_TICK) / REPEAT;

    hprintln!("cost.imu_message_instructions {}", per_imu);
    hprintln!(
        "cost.encoder_sample_instructions {}",
        per_encoder_poll - per_idle_poll
    );
    hprintln!("cost.gpr_trace_instructions {}", per_trace);
    hprintln!("cost.frame_10ms_instructions {}", per_frame);
    hprintln!("cost.idle_poll_instructions {}", per_idle_poll);
    hprintln!(
        "cost.imu_message_integrated_instructions {}",
        per_imu_integrated
    );
    hprintln!(
        "cost.frame_10ms_increments_instructions {}",
        per_frame_increments
    );
    hprintln!("cost.stack_bytes {}", stack_used(top));
    debug::exit(debug::EXIT_SUCCESS);
    loop {}
}
