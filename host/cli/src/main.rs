//! `groundenc`: the host's command line.

mod bscan;
mod inspect;
mod localize;
mod loopback;
mod model;
mod simulate;
mod solve;
mod submaps;

use anyhow::Result;
use clap::{Parser, Subcommand};

/// Localize a ground robot with GPR, wheel odometry and an IMU.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Localize a recorded sequence (GPR, IMU, wheel) and write its trajectory, the
    /// odometry-only one, a plan view and the error over time.
    Localize(localize::LocalizeArgs),
    /// Every method on every sequence of a folder: the ATE table (the paper's Fig. 6).
    Evaluate(localize::EvaluateArgs),
    /// The absolute trajectory error of an estimate against the truth (TUM files), as evo.
    Ate(localize::AteArgs),
    /// Stream the nominal sensor mix through a pseudo-terminal pair with the real framing, and
    /// check that every message arrives intact (or is counted lost where frames were damaged).
    Loopback(loopback::Args),
    /// Draw a GPR line's raw and processed B-scans side by side (PNG).
    Bscan(bscan::Args),
    /// Cut a GPR line into submaps, check them and draw each (PNG), for tuning a site.
    Submaps(submaps::Args),
    /// Describe a GPR file (DT1/HD or DZT): shape, timing, positions, sums.
    Inspect(inspect::Args),
    /// The simulated world: the benchmark suite, one sequence, a scene's picture, gprMax.
    Simulate(simulate::Args),
    /// Optimise a g2o pose graph (batch Gauss-Newton or Levenberg-Marquardt, or iSAM2 one
    /// pose at a time) and report it.
    Solve(solve::Args),
    /// Train the learned GPR sensor model on the simulated suite (resumable).
    Train(model::TrainArgs),
    /// The learned model and the baselines on the validation revisits (the paper's Table I).
    EvalModel(model::EvalArgs),
    /// Where GPR line B lies along line A, from the radar data alone.
    Register(model::RegisterArgs),
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Localize(args) => localize::localize_command(&args),
        Command::Evaluate(args) => localize::evaluate_command(&args),
        Command::Ate(args) => localize::ate_command(&args),
        Command::Loopback(args) => loopback::run(&args),
        Command::Solve(args) => solve::run(&args),
        Command::Inspect(args) => inspect::run(&args),
        Command::Bscan(args) => bscan::run(&args),
        Command::Submaps(args) => submaps::run(&args),
        Command::Simulate(args) => simulate::run(&args),
        Command::Train(args) => model::train(&args),
        Command::EvalModel(args) => model::eval(&args),
        Command::Register(args) => model::register(&args),
    }
}
