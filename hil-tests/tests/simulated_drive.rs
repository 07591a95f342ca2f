//! The whole rig, simulated: the firmware's core on a virtual clock with its radar, IMU
//! and wheel driven by a simulated drive (the forward model's trace where the antenna truly
//! is when the board asks, the MTi-30's measurements, the encoder's counts), and the host
//! localizing what the board sent. It must localize as the replay of the same drive.

use groundenc_dataset::RadarSettings;
use groundenc_hil_tests::{VirtualRig, CLOCK_HZ};
use groundenc_localizer::evaluate::{localize, run_ate, NamedSequence};
use groundenc_localizer::measurement::{BoardDecoder, BoardUnits};
use groundenc_localizer::{Localizer, LocalizerConfig, Method};
use groundenc_protocol::*;
use groundenc_sim::scene::Environment;
use groundenc_sim::sequence::{simulate, SequenceConfig};
use groundenc_sim::trajectory::PathKind;

#[test]
fn a_simulated_drive_through_the_firmware_localizes_as_its_replay() {
    let world = simulate(&SequenceConfig::new(
        Environment::Factory,
        PathKind::LShape,
        7301,
    ));
    let mut rig = VirtualRig::driving(921_600, &world);
    // Traces at 20 Hz, as the simulated rig's Noggin (the board's default is by distance).
    let configure = Configure {
        trace_trigger: TraceTrigger::Periodic { rate_hz: 20.0 },
        ..Configure::default()
    };
    rig.command(HostMessage::Configure(configure.clone()));
    rig.command(HostMessage::Start);
    // A little past the drive, for its last messages to cross the links.
    rig.run_until(world.trajectory.duration_s() + 0.05, 100);

    assert_eq!(rig.damaged_frames, 0);
    for stream in [Stream::Encoder, Stream::Imu, Stream::Gpr] {
        let counts = rig.sequences.counts(stream);
        assert_eq!(counts.lost, 0, "{stream:?}: {counts:?}");
    }
    let traces = rig
        .messages(|m| match m {
            BoardMessage::GprTrace(t) => Some(t),
            _ => None,
        })
        .count();
    let expected = (20.0 * world.trajectory.duration_s()) as usize;
    assert!(
        traces.abs_diff(expected) <= 12,
        "{traces} traces, {expected} expected"
    );

    let imu = rig
        .messages(|m| match m {
            BoardMessage::ImuSample(i) => Some(i),
            _ => None,
        })
        .count();
    assert_eq!(imu, world.sequence.imu.len());

    // The host's side: the board's messages through the same decoder and localizer.
    let units = BoardUnits::new(&configure, f64::from(CLOCK_HZ)).unwrap();
    let config = LocalizerConfig::default();
    let board_run = |method| {
        let mut decoder = BoardDecoder::new(units);
        let mut localizer = Localizer::new(config, method, RadarSettings::NOGGIN_500);
        for envelope in &rig.received {
            if let Some(m) = decoder.decode(&envelope.message) {
                localizer.push(m);
            }
        }
        localizer.finish()
    };
    let through_the_board = board_run(Method::Engineered);
    let named = NamedSequence {
        name: "factory-l-shape-7301".into(),
        environment: "factory".into(),
        sequence: world.sequence.clone(),
        radar: RadarSettings::NOGGIN_500,
    };
    let replay = localize(&named, Method::Engineered, &config);
    let ate = |run| run_ate(&named, run).unwrap().stats.rmse_m;
    let (board_m, replay_m) = (ate(&through_the_board), ate(&replay));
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
