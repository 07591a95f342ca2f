//! `groundenc`: the host's command line.

mod bscan;
mod convert;
mod inspect;
mod live;
mod localize;
mod loopback;
#[cfg(feature = "learned")]
mod model;
mod record;
mod register;
mod simulate;
mod solve;
mod submaps;

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{CommandFactory, Parser, Subcommand};

/// The smoother makes and drops many small matrices per update (cliques, linearised
/// factors); mimalloc serves them faster than glibc's allocator (docs/smoother.md).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Localize a ground robot with GPR, wheel odometry and an IMU.
#[derive(Parser)]
#[command(name = "groundenc", version, about, after_help = after_help())]
struct Cli {
    /// Debug logs, and an error's backtrace (as `GROUNDENC_BACKTRACE=1` does).
    #[arg(short, long, global = true)]
    verbose: bool,
    #[command(subcommand)]
    command: Command,
}

/// The help's closing words: logs and errors, and what a build without libtorch leaves out.
fn after_help() -> String {
    let mut text = "Logs go to stderr (RUST_LOG filters them; coloured only on a terminal, and \
                    never with NO_COLOR set). An error prints its message and causes; -v or \
                    GROUNDENC_BACKTRACE=1 adds where it arose."
        .to_owned();
    if !cfg!(feature = "learned") {
        text.push_str(
            "\n\nThis build has no learned model (cargo feature `learned`, which needs \
             libtorch): `train` and `eval-model` are left out, and `--method`/`--model` offer \
             the other models.",
        );
    }
    text
}

#[derive(Subcommand)]
enum Command {
    /// Localize a recorded sequence folder or a board's frame log (GPR, IMU, wheel) and write
    /// its trajectory, the odometry-only one, a plan view and the error over time.
    Localize(localize::LocalizeArgs),
    /// Localize live from the sensor-sync board on a serial port, until Ctrl-C.
    Live(live::Args),
    /// Record the board's link as a frame log, until Ctrl-C.
    Record(record::Args),
    /// Every method on every sequence of a folder: the ATE table (the paper's Fig. 6).
    Evaluate(localize::EvaluateArgs),
    /// The absolute trajectory error of an estimate against the truth (TUM files), as evo.
    Ate(localize::AteArgs),
    /// Write a board's frame log as a sequence folder (CMU-GPR layout).
    Convert(convert::Args),
    /// Stream the nominal sensor mix through a pseudo-terminal pair with the real framing, and
    /// check that every message arrives intact (or is counted lost where frames were damaged).
    Loopback(loopback::Args),
    /// Draw a GPR line's raw and processed B-scans side by side (PNG).
    Bscan(bscan::Args),
    /// Cut a GPR line into submaps, check them and draw each (PNG), for tuning a site.
    Submaps(submaps::Args),
    /// Describe a GPR file (DT1/HD or DZT), a sequence folder or a frame log.
    Inspect(inspect::Args),
    /// The simulated world: the benchmark suite, one sequence, a scene's picture, gprMax.
    Simulate(simulate::Args),
    /// Optimise a g2o pose graph (batch Gauss-Newton or Levenberg-Marquardt, or iSAM2 one
    /// pose at a time) and report it.
    Solve(solve::Args),
    /// Train the learned GPR sensor model on the simulated suite (resumable).
    #[cfg(feature = "learned")]
    Train(model::TrainArgs),
    /// The learned model and the baselines on the validation revisits (the paper's Table I).
    #[cfg(feature = "learned")]
    EvalModel(model::EvalArgs),
    /// Where GPR line B lies along line A, from the radar data alone.
    Register(register::Args),
    /// Print a shell completion script (for example `groundenc completions bash >
    /// ~/.local/share/bash-completion/completions/groundenc`).
    Completions(CompletionsArgs),
    /// Write the man pages: `groundenc.1` and one per command.
    Man(ManArgs),
}

/// `groundenc completions SHELL`.
#[derive(clap::Args)]
struct CompletionsArgs {
    /// The shell.
    shell: clap_complete::Shell,
}

/// `groundenc man -o DIR`.
#[derive(clap::Args)]
struct ManArgs {
    /// Folder to write the pages into (for example `~/.local/share/man/man1`).
    #[arg(short, long, default_value = ".")]
    output: PathBuf,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let backtrace = cli.verbose || env_flag("GROUNDENC_BACKTRACE");
    // anyhow captures a backtrace where RUST_LIB_BACKTRACE (before RUST_BACKTRACE) asks for
    // one; a user's error needs none. Set before any thread or error exists.
    std::env::set_var("RUST_LIB_BACKTRACE", if backtrace { "1" } else { "0" });
    init_logging(cli.verbose);
    match run(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            report(&error, backtrace);
            ExitCode::FAILURE
        }
    }
}

fn run(command: Command) -> Result<()> {
    match command {
        Command::Localize(args) => localize::localize_command(&args),
        Command::Live(args) => live::run(&args),
        Command::Record(args) => record::run(&args),
        Command::Evaluate(args) => localize::evaluate_command(&args),
        Command::Ate(args) => localize::ate_command(&args),
        Command::Convert(args) => convert::run(&args),
        Command::Loopback(args) => loopback::run(&args),
        Command::Solve(args) => solve::run(&args),
        Command::Inspect(args) => inspect::run(&args),
        Command::Bscan(args) => bscan::run(&args),
        Command::Submaps(args) => submaps::run(&args),
        Command::Simulate(args) => simulate::run(&args),
        #[cfg(feature = "learned")]
        Command::Train(args) => model::train(&args),
        #[cfg(feature = "learned")]
        Command::EvalModel(args) => model::eval(&args),
        Command::Register(args) => register::run(&args),
        Command::Completions(args) => {
            let mut command = Cli::command();
            clap_complete::generate(
                args.shell,
                &mut command,
                "groundenc",
                &mut std::io::stdout(),
            );
            Ok(())
        }
        Command::Man(args) => {
            std::fs::create_dir_all(&args.output)
                .with_context(|| format!("creating {}", args.output.display()))?;
            clap_mangen::generate_to(Cli::command(), &args.output)
                .with_context(|| format!("writing the man pages into {}", args.output.display()))
        }
    }
}

/// Whether an environment variable is set to something other than empty or `0`.
fn env_flag(name: &str) -> bool {
    std::env::var_os(name).is_some_and(|v| !v.is_empty() && v != "0")
}

/// Logs on stderr: `info` (`debug` for groundenc's crates with `-v`) unless `RUST_LOG` says
/// otherwise; ANSI colour only on a terminal and without `NO_COLOR`.
fn init_logging(verbose: bool) {
    let default = if verbose {
        "info,groundenc=debug"
    } else {
        "info"
    };
    let colour = std::io::stderr().is_terminal()
        && std::env::var_os("NO_COLOR").is_none_or(|v| v.is_empty());
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| default.into()),
        )
        .with_ansi(colour)
        .with_writer(std::io::stderr)
        .init();
}

/// An error as a user reads it: the message and its causes, and where it arose if asked.
fn report(error: &anyhow::Error, backtrace: bool) {
    eprintln!("error: {error}");
    for cause in error.chain().skip(1) {
        eprintln!("  caused by: {cause}");
    }
    if backtrace {
        eprintln!("\n{}", error.backtrace());
    }
}
