//! # groundenc-firmware: the sensor-sync board's portable core
//!
//! Everything the board does, with no board in it: generic over embedded-hal and
//! embedded-io, and tested on the host. A board image (in `boards/`) only wires pins, clocks
//! and interrupts to these parts.
//!
//! - [`clock`]: 64-bit ticks from a wrapping hardware counter, safe from interrupts.
//! - [`encoder`]: quadrature counts (timer or software ×4 decoding) and wheel geometry.
//! - [`imu`]: the XSENS MTi-30's XBus MTData2 messages.
//! - [`increments`]: IMU samples integrated into coning- and sculling-corrected increments.
//! - [`gpr`]: when to take a trace, the Noggin's serial protocol, a pulse trigger.
//! - [`ring`]: circular DMA reception: laps detected, bytes lost counted, bursts stamped.
//! - [`outbox`]: bounded per-stream queues, the drop policy, packing frames for the host.
//! - [`sync`]: the board's logic: commands, sampling, triggering, statistics.
#![cfg_attr(not(test), no_std)]

pub mod clock;
pub mod encoder;
pub mod gpr;
pub mod imu;
pub mod increments;
pub mod outbox;
pub mod ring;
pub mod sync;
