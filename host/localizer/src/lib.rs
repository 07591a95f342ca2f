//! # groundenc-localizer: poses from GPR, IMU and wheel odometry
//!
//! The product the other crates exist for. A [`Localizer`] takes one time-ordered stream
//! of [`Measurement`]s (wheel distance, IMU sample, GPR trace) from any source (a sequence
//! folder, a board's frame log, the board's port live: [`live`]), cuts submaps as the rig
//! drives, finds its own loop closures ([`closures`]), and fuses everything in iSAM2: one
//! update per keyframe. [`ate`] measures the result as evo does; [`evaluate`] runs every
//! method on folders of sequences, as the paper's evaluation; [`foxglove`] writes a run as
//! MCAP to look at in Foxglove.
//!
//! The learned GPR method needs the default cargo feature `learned` (libtorch); without it
//! [`LearnedModel`] has no values and the localizer runs odometry, engineered and oracle.
//!
//! ```no_run
//! use groundenc_localizer::{evaluate, Method};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let (sequence, _bad_rows) = evaluate::read_sequence(std::path::Path::new("suite/factory-03-loop"))?;
//! let run = evaluate::localize(&sequence, Method::Engineered, &Default::default());
//! println!("{} keyframes, {} loop closures", run.poses.len(), run.counts.accepted);
//! # Ok(()) }
//! ```

pub mod ate;
pub mod closures;
pub mod evaluate;
pub mod foxglove;
pub mod live;
pub mod localizer;
pub mod measurement;

pub use localizer::{
    Closure, ClosureStatus, Counts, Event, GroundTruth, LearnedModel, Localizer, LocalizerConfig,
    Method, Run,
};
pub use measurement::Measurement;
