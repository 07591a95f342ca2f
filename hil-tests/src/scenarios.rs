//! The QEMU scenarios `cargo xtask hil` runs: the simulated factory L localized live
//! through the board image, over a clean link and with each fault the host must survive,
//! each judged by what it lost, what it counted and how well it localized.

use std::path::Path;

use groundenc_localizer::evaluate::{duration_s, localize, run_ate, Latency, NamedSequence};
use groundenc_localizer::live::Ended;
use groundenc_localizer::{LocalizerConfig, Method, Run};
use groundenc_protocol::Stream;
use serde::Serialize;

use crate::drive::{add_garbage, drop_seven_bytes, factory_l, flip_a_bit, Fault};
use crate::qemu::{live_through_qemu, QemuDrive, QemuError};

/// A run of the drive with faults done on the way.
pub struct Scenario {
    /// Its name: the fault it does.
    pub name: &'static str,
    /// The faults, at their times into the drive.
    pub faults: Vec<(f64, Fault)>,
}

/// How far a QEMU run's ATE may be above the replay's, m: a bound on gross failures, not
/// on quality. Through QEMU the board triggers the radar on its own clock, at phases that
/// differ from run to run, and stamps the IMU late by as long as QEMU takes to hand it the
/// bytes (a few ms, paced by the board's clock); the closures accepted change with both,
/// and the six scenarios on an idle machine gave 9.8 to 17.7 cm against the replay's
/// 13.0 cm (docs/firmware.md).
const ATE_WITHIN_M: f64 = 0.10;

/// The scenarios, clean first.
pub fn scenarios() -> Vec<Scenario> {
    let scenario = |name, faults| Scenario { name, faults };
    let twice = |damage| vec![(10.0, Fault::Wire(damage)), (25.0, Fault::Wire(damage))];
    vec![
        scenario("nominal", vec![]),
        scenario("dropped-bytes", twice(drop_seven_bytes)),
        scenario("bit-flips", twice(flip_a_bit)),
        scenario("garbage", twice(add_garbage)),
        // On the long straight leg; what it costs is in docs/localizer.md.
        scenario("disconnect", vec![(30.0, Fault::Unplug { for_s: 0.3 })]),
        scenario("reset", vec![(12.0, Fault::Reboot)]),
    ]
}

/// What a scenario showed.
#[derive(Debug, Clone, Serialize)]
pub struct ScenarioReport {
    /// The scenario's name.
    pub name: String,
    /// Whether it met every expectation.
    pub passed: bool,
    /// Frames handed to the host intact that it did not take.
    pub intact_frames_lost: u64,
    /// Messages the host counted lost (its streams' sequence gaps).
    pub losses_counted: u64,
    /// Messages the board sent that the host did not get.
    pub losses: u64,
    /// Messages the board dropped before they reached the link (its streams' gaps as sent).
    pub dropped_on_board: u64,
    /// Frames the host found damaged.
    pub damaged_frames: u64,
    /// Times the host opened its port again.
    pub reconnects: u64,
    /// Times the host started a reset board again.
    pub board_restarts: u64,
    /// The live run's ATE (RMSE, SE(3)-aligned), m.
    pub live_ate_m: f64,
    /// How late the board stamped the IMU's samples against the drive's time (beyond the
    /// earliest), 99th percentile, ms: QEMU's and the host's delays.
    pub imu_late_ms_p99: f64,
    /// QEMU's CPU time over the host's time the drive took, as a share of one core.
    pub qemu_cores: f64,
    /// The drive's time over the host's time it took: how fast QEMU ran the board.
    pub board_pace: f64,
    /// The expectations it missed.
    pub failures: Vec<String>,
}

/// Everything `cargo xtask hil` reports.
#[derive(Debug, Clone, Serialize)]
pub struct HilReport {
    /// Each scenario.
    pub scenarios: Vec<ScenarioReport>,
    /// The host's estimate of the board's clock after a minute of pings, against the
    /// truth, µs: measured on the in-process rig, whose clock is known exactly (in QEMU
    /// the board's clock is the host's, and no truth finer than its I/O delays exists).
    pub time_offset_error_us: f64,
    /// The nominal scenario's ATE, m.
    pub live_ate_m: f64,
    /// The same drive replayed from its folder by the same method, m.
    pub replay_ate_m: f64,
    /// The folder replayed by odometry alone (IMU and wheel), m: what the GPR adds.
    pub odometry_ate_m: f64,
    /// The nominal scenario's per-keyframe latency, 99th percentile, ms.
    pub latency_ms_p99: f64,
}

/// A live run's poses on the drive's time, as the folder's truth is.
fn on_drive_time(drive: &QemuDrive) -> Run {
    let mut run = drive.live.run.clone();
    for pose in &mut run.poses {
        pose.time_s -= drive.drive_zero_s;
    }
    run
}

/// Judges a scenario's run against the drive's folder and its replay's ATE.
fn judge(
    scenario: &Scenario,
    named: &NamedSequence,
    drive: &QemuDrive,
    replay_ate_m: f64,
) -> ScenarioReport {
    let (live, wire) = (&drive.live, &drive.wire);
    let run = on_drive_time(drive);
    let live_ate_m = run_ate(named, &run).map_or(f64::INFINITY, |a| a.stats.rmse_m);
    let mut report = ScenarioReport {
        name: scenario.name.into(),
        passed: false,
        intact_frames_lost: wire.intact_frames.saturating_sub(live.frames.frames),
        losses_counted: live.sequences.total_lost(),
        losses: Stream::ALL
            .iter()
            .map(|&s| {
                wire.sent
                    .counts(s)
                    .received
                    .saturating_sub(live.sequences.counts(s).received)
            })
            .sum(),
        dropped_on_board: wire.sent.total_lost(),
        damaged_frames: live.status.damaged_frames,
        reconnects: live.status.reconnects,
        board_restarts: live.status.board_restarts,
        live_ate_m,
        imu_late_ms_p99: Latency::of(&wire.imu_lateness_s).map_or(f64::NAN, |l| l.p99_ms),
        qemu_cores: wire.qemu_cpu_s / wire.host_s,
        board_pace: duration_s(named) / wire.host_s,
        failures: Vec::new(),
    };
    let mut expect = |ok: bool, failure: String| {
        if !ok {
            report.failures.push(failure);
        }
    };
    expect(
        live.ended == Ended::Stopped,
        format!("ended {:?}", live.ended),
    );
    expect(
        report.intact_frames_lost == 0,
        format!(
            "{} of {} intact frames lost",
            report.intact_frames_lost, wire.intact_frames
        ),
    );
    let lost = report.losses + report.dropped_on_board;
    expect(
        report.losses_counted == lost,
        format!(
            "{lost} messages lost or dropped, {} counted",
            report.losses_counted
        ),
    );
    let end_s = run.poses.last().map_or(0.0, |p| p.time_s);
    let drive_s = named.sequence.ground_truth.last().map_or(0.0, |g| g.time_s);
    expect(
        end_s > drive_s - 1.0,
        format!("poses end at {end_s:.1} s of {drive_s:.1} s"),
    );
    expect(
        live_ate_m <= replay_ate_m + ATE_WITHIN_M,
        format!("ATE {live_ate_m:.3} m, replay {replay_ate_m:.3} m"),
    );
    for (_, fault) in &scenario.faults {
        let (ok, what) = match fault {
            Fault::Wire(_) => (report.damaged_frames > 0, "a damaged frame"),
            Fault::Unplug { .. } => (report.reconnects > 0, "a reconnect"),
            Fault::Reboot => (report.board_restarts > 0, "a board restart"),
        };
        expect(ok, format!("no {what}"));
    }
    report.passed = report.failures.is_empty();
    report
}

/// The GPR methods the scenarios can localize with (the learned one needs a model loaded).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum HilMethod {
    /// IMU and wheel only: the run's timing alone, without the closures' choices.
    Odometry,
    /// The engineered correlation model.
    Engineered,
}

impl HilMethod {
    fn method(self) -> Method<'static> {
        match self {
            HilMethod::Odometry => Method::Odometry,
            HilMethod::Engineered => Method::Engineered,
        }
    }
}

/// Runs `scenarios` through the board image `elf`, localizing by `method`, telling
/// `on_scenario` what each showed as it ends.
pub fn run_scenarios(
    elf: &Path,
    scenarios: &[Scenario],
    method: HilMethod,
    mut on_scenario: impl FnMut(&ScenarioReport),
) -> Result<HilReport, QemuError> {
    let (world, named) = factory_l();
    let replayed = |method| {
        let run = localize(&named, method, &LocalizerConfig::default());
        run_ate(&named, &run).map_or(f64::NAN, |a| a.stats.rmse_m)
    };
    let (replay_ate_m, odometry_ate_m) = (replayed(method.method()), replayed(Method::Odometry));
    let mut reports = Vec::new();
    let mut nominal = None;
    for scenario in scenarios {
        let drive = live_through_qemu(elf, &world, method.method(), &scenario.faults)?;
        let report = judge(scenario, &named, &drive, replay_ate_m);
        on_scenario(&report);
        if scenario.faults.is_empty() {
            let latency = Latency::of(&drive.live.run.keyframe_latencies_s);
            nominal = Some((report.live_ate_m, latency.map_or(f64::NAN, |l| l.p99_ms)));
        }
        reports.push(report);
    }
    let (live_ate_m, latency_ms_p99) = nominal.unwrap_or((f64::NAN, f64::NAN));
    Ok(HilReport {
        scenarios: reports,
        time_offset_error_us: crate::board_clock_after_a_minute().error_us,
        live_ate_m,
        replay_ate_m,
        odometry_ate_m,
        latency_ms_p99,
    })
}
