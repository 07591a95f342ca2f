//! # groundenc-sim: the simulated world
//!
//! The rig is not here, so groundenc needs a world with ground truth. [`scene`] is the ground
//! under the path (layers, rebar, pipes, voids, clutter, cars) with presets for the paper's
//! three sites; [`gpr`] is the radar's forward model over it; [`trajectory`] the paper's
//! paths driven by a hand-pulled cart; [`sensors`] what the wheel encoder, the MTi-30 IMU and
//! the total station measure of it, with the rig's errors and noise; [`sequence`] puts them
//! together into CMU-GPR sequence folders and the benchmark suite. Everything is
//! reproducible from a seed, bit for bit.

pub mod gpr;
pub mod gprmax;
pub mod scene;
pub mod sensors;
pub mod sequence;
pub mod trajectory;
