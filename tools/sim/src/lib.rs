//! # groundenc-sim: the simulated world
//!
//! The rig is not here, so groundenc needs a world with ground truth. So far:
//! [`trajectory`] (the paper's paths driven by a hand-pulled cart) and [`sensors`] (what the
//! wheel encoder, the MTi-30 IMU and the total station measure of it, with the rig's errors
//! and noise, reproducible from a seed), and the first part of the GPR forward model
//! ([`gpr`]: buried cylinders in one medium). Layered scenes and their presets follow.

pub mod gpr;
pub mod sensors;
pub mod trajectory;
