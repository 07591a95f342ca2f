//! The whole rig, simulated: the firmware's core on a virtual clock with its radar, IMU
//! and wheel driven by a simulated drive (the forward model's trace where the antenna truly
//! is when the board asks, the MTi-30's measurements, the encoder's counts), and the host
//! localizing what the board sent, from its messages and live over the link (clean, and
//! damaged). Either way it must localize as the replay of the same drive from its folder.

use groundenc_dataset::RadarSettings;
use groundenc_hil_tests::drive::{
    add_garbage, configure, drop_seven_bytes, factory_l, flip_a_bit, live_over, Fault,
};
use groundenc_hil_tests::{VirtualRig, CLOCK_HZ};
use groundenc_localizer::evaluate::{localize, run_ate, NamedSequence};
use groundenc_localizer::live::{Ended, LiveRun};
use groundenc_localizer::measurement::{BoardDecoder, BoardUnits};
use groundenc_localizer::{Localizer, LocalizerConfig, Method, Run};
use groundenc_protocol::*;
use groundenc_sim::sequence::Simulated;

/// The ATE of a run through the board beside the replay's, which it must be within 1 cm of.
fn assert_as_replayed(named: &NamedSequence, through_the_board: &Run) {
    let replay = localize(named, Method::Engineered, &LocalizerConfig::default());
    let ate = |run| run_ate(named, run).unwrap().stats.rmse_m;
    let (board_m, replay_m) = (ate(through_the_board), ate(&replay));
    let counts = &through_the_board.counts;
    assert!(counts.accepted >= 3, "{counts:?}");
    assert_eq!(
        counts.time_backwards + counts.traces_without_wheel,
        0,
        "{counts:?}"
    );
    // The board sends a trace ~35 ms after its trigger (the radar's latency and its
    // 115 200-baud reply): the localizer must still see every stream in time order.
    assert!(counts.imu_bridged_intervals <= 1, "{counts:?}");
    assert!(
        (board_m - replay_m).abs() < 0.01,
        "through the board {board_m:.4} m, replay {replay_m:.4} m"
    );
}

/// A live run's ATE within `within_m` of the engineered replay of the drive's folder.
fn assert_localizes_as_the_folder(named: &NamedSequence, live: &Run, within_m: f64) {
    let ate = |run| run_ate(named, run).unwrap().stats.rmse_m;
    let folder = localize(named, Method::Engineered, &LocalizerConfig::default());
    let (live_m, folder_m) = (ate(live), ate(&folder));
    assert!(
        live_m < folder_m + within_m,
        "live {live_m:.4} m, the folder's replay {folder_m:.4} m"
    );
}

/// The drive through the firmware's core configured so, and what the host received.
fn through_the_board(world: &Simulated, configure: Configure) -> VirtualRig<'_> {
    let mut rig = VirtualRig::driving(921_600, world);
    rig.command(HostMessage::Configure(configure));
    rig.command(HostMessage::Start);
    // A little past the drive, for its last messages to cross the links, then stopped
    // (which sends a running IMU increment).
    rig.run_until(world.trajectory.duration_s() + 0.05, 100);
    rig.command(HostMessage::Stop);
    rig.run_until(world.trajectory.duration_s() + 0.1, 100);
    assert_eq!(rig.damaged_frames, 0);
    for stream in [Stream::Encoder, Stream::Imu, Stream::Gpr] {
        let counts = rig.sequences.counts(stream);
        assert_eq!(counts.lost, 0, "{stream:?}: {counts:?}");
    }
    rig
}

fn count(rig: &VirtualRig, pick: fn(&BoardMessage) -> bool) -> usize {
    rig.received.iter().filter(|e| pick(&e.message)).count()
}

#[test]
fn a_simulated_drive_through_the_firmware_localizes_as_its_replay() {
    let (world, named) = factory_l();
    let rig = through_the_board(&world, configure());
    let traces = count(&rig, |m| matches!(m, BoardMessage::GprTrace(_)));
    let expected = (20.0 * world.trajectory.duration_s()) as usize;
    assert!(
        traces.abs_diff(expected) <= 12,
        "{traces} traces, {expected} expected"
    );
    let imu = count(&rig, |m| matches!(m, BoardMessage::ImuSample(_)));
    assert_eq!(imu, world.sequence.imu.len());
    let samples_run = localized(&rig.received);
    assert_as_replayed(&named, &samples_run);

    // The same drive with the IMU integrated on the board into increments of two and of
    // four samples (the IMU is at 200 Hz here).
    let ate = |run: &Run| run_ate(&named, run).unwrap().stats.rmse_m;
    let samples_m = ate(&samples_run);
    for rate_hz in [100, 50] {
        let increments = Configure {
            imu_output: ImuOutput::Increments { rate_hz },
            ..configure()
        };
        let rig = through_the_board(&world, increments);
        let sent = count(&rig, |m| matches!(m, BoardMessage::ImuIncrement(_)));
        let per_increment = 200 / usize::from(rate_hz);
        assert!(
            sent.abs_diff(imu / per_increment) <= 2,
            "{sent} increments from {imu} samples at 200 Hz"
        );
        assert_eq!(count(&rig, |m| matches!(m, BoardMessage::ImuSample(_))), 0);
        let increments_m = ate(&localized(&rig.received));
        println!("ATE from samples {samples_m:.5} m, from increments at {rate_hz} Hz {increments_m:.5} m");
        // The goal: the same trajectory, within 1 mm of ATE.
        assert!(
            (samples_m - increments_m).abs() <= 0.001,
            "ATE from samples {samples_m:.5} m, from increments at {rate_hz} Hz {increments_m:.5} m"
        );
    }
}

/// The board's messages through the host's decoder and localizer, as a frame log's.
fn localized(messages: &[Envelope<BoardMessage>]) -> Run {
    let units = BoardUnits::new(&configure(), f64::from(CLOCK_HZ)).unwrap();
    let mut decoder = BoardDecoder::new(units);
    let config = LocalizerConfig::default();
    let mut localizer = Localizer::new(config, Method::Engineered, RadarSettings::NOGGIN_500);
    for envelope in messages {
        for m in decoder.decode(&envelope.message) {
            localizer.push(m);
        }
    }
    localizer.finish()
}

#[test]
fn a_simulated_drive_localized_live_over_the_boards_link_gives_the_replays_trajectory() {
    let (world, named) = factory_l();
    let mut rig = VirtualRig::driving(921_600, &world);
    let live = live_over(&mut rig, &world, Method::Engineered, &[]);
    assert_eq!(live.ended, Ended::Stopped);
    assert_eq!((live.status.lost, live.status.damaged_frames), (0, 0));
    // Live, the host localizes what a replay of the board's own stream gives, but for the
    // last few milliseconds, which came after the host had stopped reading (how many
    // depends on the race, and the smoothed end moves by a millimetre or so).
    let replayed = localized(&rig.received);
    assert_eq!(live.run.poses.len(), replayed.poses.len());
    assert_eq!(live.run.counts.accepted, replayed.counts.accepted);
    let last = live.run.poses.len() - 1;
    for (k, (l, r)) in live.run.poses.iter().zip(&replayed.poses).enumerate() {
        let bound_m = if k == last { 0.02 } else { 0.005 };
        let off_m = (l.position_m - r.position_m).norm();
        assert!(off_m < bound_m, "{l:?} vs {r:?}");
    }
    // The board started some tens of ms into the drive (the handshake takes its time), so
    // against the folder's replay, which starts at 0, only the same quality is asked.
    assert!(live.run.counts.accepted >= 3, "{:?}", live.run.counts);
    assert_localizes_as_the_folder(&named, &live.run, 0.03);
}

const LINK_FAULTS: [(f64, Fault); 4] = [
    (5.0, Fault::Wire(drop_seven_bytes)),
    (10.0, Fault::Wire(flip_a_bit)),
    (15.0, Fault::Wire(add_garbage)),
    // Everything of a round lost: the cable pulled for 10 ms.
    (20.0, Fault::Wire(|wire| wire.clear())),
];

#[test]
fn a_live_run_survives_a_damaged_link_counts_its_losses_and_keeps_localizing() {
    let (world, named) = factory_l();
    let mut rig = VirtualRig::driving(921_600, &world);
    let live = live_over(&mut rig, &world, Method::Engineered, &LINK_FAULTS);
    assert_eq!(live.ended, Ended::Stopped);
    // Every fault but the lost round damages a frame (the garbage may make two).
    let damaged = live.status.damaged_frames;
    assert!((3..=8).contains(&damaged), "{damaged} damaged frames");
    // What the damaged frames and the lost round held is lost, and counted by stream.
    let sent = rig.received.len() as u64;
    let lost = live.status.lost;
    assert!(
        lost > 0 && lost < sent / 50,
        "{lost} of {sent} messages lost"
    );
    // The rest arrived (but for the last milliseconds, after the host stopped reading).
    let accounted = live.status.messages + lost;
    assert!(
        accounted <= sent && accounted + 100 >= sent,
        "{accounted} of {sent}"
    );
    // And it keeps localizing, as well as without the faults.
    let end_s = live.run.poses.last().map_or(0.0, |p| p.time_s);
    assert!(
        end_s > world.trajectory.duration_s() - 1.0,
        "poses end at {end_s} s"
    );
    assert_localizes_as_the_folder(&named, &live.run, 0.03);
}

/// The factory L driven through the rig and localized live with `faults` done on the
/// way, stopped by the host at the end of the drive.
fn live_with(faults: &[(f64, Fault)]) -> (Simulated, NamedSequence, LiveRun) {
    let (world, named) = factory_l();
    let live = live_over(
        &mut VirtualRig::driving(921_600, &world),
        &world,
        Method::Engineered,
        faults,
    );
    assert_eq!(live.ended, Ended::Stopped);
    (world, named, live)
}

#[test]
fn a_board_that_reboots_mid_drive_is_started_again_and_the_run_goes_on_as_one() {
    // A watchdog reset 12 s into the drive.
    let (world, named, live) = live_with(&[(12.0, Fault::Reboot)]);
    assert_eq!(live.status.board_restarts, 1);
    let counts = &live.run.counts;
    // One stream: time never goes back, and the wheel is extrapolated across the reboot.
    assert_eq!(counts.time_backwards, 0, "{counts:?}");
    assert_eq!(counts.wheel_extrapolated, 1, "{counts:?}");
    let times: Vec<f64> = live.run.poses.iter().map(|p| p.time_s).collect();
    assert!(times.windows(2).all(|w| w[0] < w[1]), "{times:?}");
    // The board's clock restarted; the host's timeline lands the rest of the drive within
    // the downtime of where it was driven.
    let end_s = times.last().copied().unwrap_or(0.0);
    let drive_s = world.trajectory.duration_s();
    assert!(
        (end_s - drive_s).abs() < 1.0,
        "poses end at {end_s} s of a {drive_s} s drive"
    );
    assert_localizes_as_the_folder(&named, &live.run, 0.03);
}

#[test]
fn a_live_run_whose_port_goes_away_opens_it_again_counts_what_it_missed_and_goes_on() {
    // The USB adapter unplugged 30 s into the drive (on its long straight leg: in a turn,
    // the yaw across the gap is the IMU bridge's guess), plugged back in 0.3 s later.
    let (world, named, live) = live_with(&[(30.0, Fault::Unplug { for_s: 0.3 })]);
    assert_eq!((live.status.reconnects, live.status.board_restarts), (1, 0));
    // The board streamed on meanwhile: what it sent is lost and counted by its streams'
    // gaps (a board sends about 420 messages a second here), and the frame cut by the
    // unplug is damaged.
    let lost = live.status.lost;
    assert!((100..200).contains(&lost), "{lost} messages lost");
    assert!(live.status.damaged_frames <= 2, "{:?}", live.status);
    let end_s = live.run.poses.last().map_or(0.0, |p| p.time_s);
    assert!(
        end_s > world.trajectory.duration_s() - 1.0,
        "poses end at {end_s} s"
    );
    // It localizes on, but not as well: 19.2 cm of ATE against 13.4 cm without the unplug
    // (12.8 cm from odometry alone). The 0.3 s lost cut four submaps short, and the IMU
    // bridge across the gap leaves the yaw loose for the closures after it to bend (open:
    // docs/localizer.md). Here the bound holds that figure, not the clean run's.
    assert_localizes_as_the_folder(&named, &live.run, 0.08);
}
