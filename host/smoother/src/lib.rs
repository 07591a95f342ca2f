//! # groundenc-smoother: factor graphs and their solvers
//!
//! GTSAM's vocabulary, in Rust: [`Values`] keyed by [`Key`]s hold the [`Variable`]s
//! (Pose2, Pose3, velocities, IMU biases, or a type of your own, [`variables`]); a
//! [`FactorGraph`] holds factors ([`factors`]), each with a noise model ([`noise`]);
//! [`optimizers`] minimise GTSAM's error, `0.5 · Σ‖whitened residual‖²`, by Gauss-Newton or
//! Levenberg-Marquardt on faer's sparse Cholesky, with a fill-reducing ordering whose
//! symbolic factorisation is computed once. [`isam2`] is incremental
//! smoothing on a Bayes tree, and [`fixed_lag`] keeps it to a window of recent variables.
//! [`g2o`] reads and writes the standard pose-graph files.

pub mod factors;
pub mod fixed_lag;
pub mod g2o;
pub mod graph;
pub mod imu;
pub mod isam2;
pub mod linear;
pub mod noise;
pub mod optimizers;
pub mod values;
pub mod variables;

pub use graph::FactorGraph;
pub use values::{Key, Values};
pub use variables::{AnyVariable, Pose2, Pose3, Variable};
