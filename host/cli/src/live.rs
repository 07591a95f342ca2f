//! `groundenc live --port /dev/ttyACM0`: poses from the board as the cart moves.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use groundenc_link::SerialConnector;
use groundenc_localizer::ate::write_tum;
use groundenc_localizer::live::{localize_live, Ended, LiveConfig, Status};

use crate::localize::{Checkpoint, MethodChoice};

/// The board's port and how long to use it, for `live` and `record`.
#[derive(clap::Args)]
pub struct BoardPort {
    /// The board's serial port.
    #[arg(long)]
    pub port: String,
    /// Its baud rate (the board's host link runs at 921 600).
    #[arg(long, default_value_t = 921_600)]
    baud: u32,
    /// Stop after this many seconds (default: at Ctrl-C).
    #[arg(long)]
    seconds: Option<f64>,
}

impl BoardPort {
    /// The port, opened, as its two halves.
    pub fn open(
        &self,
    ) -> Result<(
        tokio::io::ReadHalf<tokio_serial::SerialStream>,
        tokio::io::WriteHalf<tokio_serial::SerialStream>,
    )> {
        let port = self.connector()?;
        Ok(tokio::io::split(groundenc_link::open_serial(
            &port.path, port.baud,
        )?))
    }

    /// The port by its path, to be opened (and opened again after a disconnect).
    pub fn connector(&self) -> Result<SerialConnector> {
        if let Some(s) = self.seconds {
            if !(s.is_finite() && s > 0.0) {
                bail!("--seconds must be positive, got {s}");
            }
        }
        Ok(SerialConnector {
            path: self.port.clone(),
            baud: self.baud,
        })
    }

    /// The `Configure` the board is sent: the defaults, at this port's baud rate (the
    /// host's decoding of the board's clock takes its frames' time at that rate).
    pub fn configure(&self) -> groundenc_protocol::Configure {
        groundenc_protocol::Configure {
            host_baud: self.baud,
            ..Default::default()
        }
    }

    /// Resolves at Ctrl-C, or after `--seconds`.
    pub async fn stop(&self) {
        let after = async {
            match self.seconds {
                Some(s) => tokio::time::sleep(Duration::from_secs_f64(s)).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = after => {}
        }
    }
}

/// Options of `groundenc live`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    board: BoardPort,
    /// Where the GPR measurements come from (not the oracle: a live run has no truth).
    #[arg(long, value_enum, default_value_t = MethodChoice::DEFAULT)]
    method: MethodChoice,
    #[command(flatten)]
    checkpoint: Checkpoint,
    /// The folder to write the trajectory into.
    #[arg(short, long, default_value = "target/live")]
    output: PathBuf,
}

/// Localizes live until Ctrl-C (or `--seconds`), then writes `estimate.tum` (and
/// `live.mcap`, written as it goes).
pub fn run(args: &Args) -> Result<()> {
    if args.method == MethodChoice::Oracle {
        bail!("--method oracle needs the truth, which a live run has not");
    }
    let model = args.checkpoint.load_for(args.method)?;
    let method = args.method.method(model.as_ref());
    std::fs::create_dir_all(&args.output)
        .with_context(|| format!("cannot create {}", args.output.display()))?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let live = runtime.block_on(async {
        let connector = args.board.connector()?;
        let stop = args.board.stop();
        let config = LiveConfig {
            configure: args.board.configure(),
            mcap: Some(args.output.join("live.mcap")),
            ..LiveConfig::default()
        };
        let bar = status_bar();
        let live = localize_live(connector, method, &config, stop, |s| report(&bar, s)).await;
        bar.finish_and_clear();
        anyhow::Ok(live.with_context(|| format!("live localization on {}", args.board.port))?)
    })?;
    let path = args.output.join("estimate.tum");
    write_tum(&path, &live.run.poses)?;
    let ended = match &live.ended {
        Ended::Stopped => "stopped".to_owned(),
        Ended::LinkClosed => "the link closed".to_owned(),
        Ended::LinkLost(why) => format!("the link was lost ({why})"),
    };
    let s = &live.status;
    println!(
        "{}: {ended} after {:.1} s; {} keyframes, {} loop closures, {} messages ({} lost, {} \
         damaged frames, {} board restarts, {} silent restarts, {} reconnects); {}",
        args.board.port,
        s.elapsed_s,
        live.run.poses.len(),
        live.run.counts.accepted,
        s.messages,
        s.lost,
        s.damaged_frames,
        s.board_restarts,
        s.silent_restarts,
        s.reconnects,
        path.display()
    );
    Ok(())
}

/// A spinner with the status on a terminal; elsewhere a log line per report.
fn status_bar() -> indicatif::ProgressBar {
    if std::io::stderr().is_terminal() {
        indicatif::ProgressBar::new_spinner()
    } else {
        indicatif::ProgressBar::hidden()
    }
}

fn report(bar: &indicatif::ProgressBar, s: &Status) {
    let at = s.latest_pose.as_ref().map_or("—".to_owned(), |p| {
        format!("({:.2}, {:.2}) m", p.position_m.x, p.position_m.y)
    });
    let clock = s.clock.map_or("—".to_owned(), |c| {
        format!("±{:.2} ms", 1e3 * c.round_trip_bound_s)
    });
    let silent = if s.silent_s > 2.0 {
        format!(", board silent for {:.0} s", s.silent_s)
    } else {
        String::new()
    };
    let line = format!(
        "{:.0} s: {} keyframes at {at}, {} closures, {} lost, {} damaged, {} restarts, latency \
         ≤ {:.1} ms, clock {clock}{silent}",
        s.elapsed_s,
        s.keyframes,
        s.closures,
        s.lost,
        s.damaged_frames,
        s.board_restarts + s.silent_restarts,
        s.latency_ms_max
    );
    if bar.is_hidden() {
        tracing::info!("{line}");
    } else {
        bar.set_message(line);
        bar.tick();
    }
}
