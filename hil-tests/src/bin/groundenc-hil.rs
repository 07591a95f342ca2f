//! `groundenc-hil`: the simulated drive localized live through the board image in QEMU,
//! over a clean link and with each fault the host must survive (`cargo xtask hil` runs
//! it). Prints a line per scenario as it ends, then one JSON line with everything.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;
use groundenc_hil_tests::scenarios::{run_scenarios, scenarios, HilMethod};

/// The QEMU scenarios: the factory L driven live through the board image, each judged by
/// what it lost, what it counted and how well it localized.
#[derive(Parser)]
struct Args {
    /// The QEMU board image (`cargo xtask firmware` builds it).
    #[arg(long)]
    elf: PathBuf,
    /// Cores to keep busy meanwhile, to show the runs do not depend on the host's speed.
    #[arg(long, default_value_t = 0)]
    busy: usize,
    /// Only the scenarios of these names (nominal, dropped-bytes, bit-flips, garbage,
    /// disconnect, reset).
    #[arg(long)]
    only: Vec<String>,
    /// How the host localizes.
    #[arg(long, value_enum, default_value_t = HilMethod::Engineered)]
    method: HilMethod,
}

fn main() -> ExitCode {
    let args = Args::parse();
    // The host's warnings (gaps bridged, restarts, links lost) on stderr; `RUST_LOG` for more.
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let chosen: Vec<_> = scenarios()
        .into_iter()
        .filter(|s| args.only.is_empty() || args.only.iter().any(|o| o == s.name))
        .collect();
    if chosen.is_empty() {
        eprintln!("groundenc-hil: no scenario is named {:?}", args.only);
        return ExitCode::FAILURE;
    }
    let stop = AtomicBool::new(false);
    let outcome = std::thread::scope(|scope| {
        for _ in 0..args.busy {
            scope.spawn(|| {
                while !stop.load(Ordering::Relaxed) {
                    std::hint::spin_loop();
                }
            });
        }
        let outcome = run_scenarios(&args.elf, &chosen, args.method, |r| {
            let verdict = if r.passed { "passed" } else { "FAILED" };
            println!(
                "{:<14} {verdict}: ATE {:.3} m; IMU stamped {:.1} ms late at p99, QEMU {:.2} cores at {:.2}x real time; {} damaged frames, {} messages lost and {} dropped on the board ({} counted), {} intact frames lost, {} reconnects, {} board restarts{}",
                r.name,
                r.live_ate_m,
                r.imu_late_ms_p99,
                r.qemu_cores,
                r.board_pace,
                r.damaged_frames,
                r.losses,
                r.dropped_on_board,
                r.losses_counted,
                r.intact_frames_lost,
                r.reconnects,
                r.board_restarts,
                if r.failures.is_empty() { String::new() } else { format!(" ({})", r.failures.join("; ")) },
            );
        });
        stop.store(true, Ordering::Relaxed);
        outcome
    });
    match outcome {
        Ok(report) => {
            println!(
                "{}",
                serde_json::to_string(&report).expect("the report is JSON")
            );
            if report.scenarios.iter().all(|s| s.passed) {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            }
        }
        Err(e) => {
            let mut message = e.to_string();
            let mut source = std::error::Error::source(&e);
            while let Some(s) = source {
                message += &format!(": {s}");
                source = s.source();
            }
            eprintln!("groundenc-hil: {message}");
            ExitCode::FAILURE
        }
    }
}
