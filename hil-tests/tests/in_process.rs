//! The firmware's core on a virtual clock against simulated peripherals: nominal streaming,
//! a host link too slow for the mix, a radar that never answers, a reversal, bad commands.

use groundenc_devices::RadarBehaviour;
use groundenc_hil_tests::{VirtualRig, CLOCK_HZ};
use groundenc_protocol::*;

const STEP_US: u64 = 50;

fn started(host_baud: u32, radar: RadarBehaviour, profile: Vec<(f64, f64)>) -> VirtualRig<'static> {
    let mut rig = VirtualRig::new(host_baud, radar, profile);
    rig.command(HostMessage::Configure(Configure::default()));
    rig.command(HostMessage::Start);
    rig
}

fn last_stats(rig: &VirtualRig) -> Stats {
    rig.messages(|m| match m {
        BoardMessage::Stats(s) => Some(s),
        _ => None,
    })
    .last()
    .cloned()
    .expect("a Stats report")
}

#[test]
fn nominal_streaming_delivers_every_stream_at_its_rate_with_no_loss() {
    // A cart at 0.4 m/s: 20 traces a second at 2 cm spacing.
    let mut rig = started(921_600, RadarBehaviour::Normal, vec![(0.0, 0.4)]);
    rig.run_until(5.0, STEP_US);

    let hellos = rig.messages(|m| match m {
        BoardMessage::Hello(h) => Some(h),
        _ => None,
    });
    assert_eq!(hellos.count(), 2, "at boot and at Start");
    let acks: Vec<u32> = rig
        .messages(|m| match m {
            BoardMessage::Ack(a) => Some(&a.command_seq),
            _ => None,
        })
        .copied()
        .collect();
    assert_eq!(acks, [0, 1]);

    let encoder: Vec<&EncoderSample> = rig
        .messages(|m| match m {
            BoardMessage::EncoderSample(s) => Some(s),
            _ => None,
        })
        .collect();
    assert!(
        (995..=1001).contains(&encoder.len()),
        "{} encoder samples",
        encoder.len()
    );
    let imu: Vec<&ImuSample> = rig
        .messages(|m| match m {
            BoardMessage::ImuSample(s) => Some(s),
            _ => None,
        })
        .collect();
    assert!(
        (995..=1001).contains(&imu.len()),
        "{} IMU samples",
        imu.len()
    );
    // Stamped when each message began to arrive (the IMU's own SampleTimeFine, 10 kHz, says
    // when that was), to within the byte time's rounding.
    for s in &imu {
        let sent_tick = u64::from(s.device_time.unwrap()) * u64::from(CLOCK_HZ) / 10_000;
        assert!(
            s.tick.abs_diff(sent_tick) <= 2_500 + 100,
            "{} vs {sent_tick}",
            s.tick
        );
    }

    let traces: Vec<&GprTrace> = rig
        .messages(|m| match m {
            BoardMessage::GprTrace(t) => Some(t),
            _ => None,
        })
        .collect();
    assert!(
        (97..=101).contains(&traces.len()),
        "{} traces",
        traces.len()
    );
    let spacing = rig.sync.wheel().m_to_counts(0.02) as i64;
    for pair in traces.windows(2) {
        let moved = pair[1].encoder_count - pair[0].encoder_count;
        assert!(moved >= spacing && moved <= spacing + 2, "moved {moved}");
        assert_eq!(pair[1].trace_index, pair[0].trace_index + 1);
        assert_eq!(pair[1].samples.len(), 201);
    }

    let stats = last_stats(&rig);
    assert_eq!(stats.dropped, DropCounts::default());
    assert_eq!(
        (
            stats.gpr_timeouts,
            stats.gpr_malformed,
            stats.imu_checksum_errors
        ),
        (0, 0, 0)
    );
    assert_eq!(rig.sequences.total_lost(), 0);
    assert_eq!(rig.damaged_frames, 0);
}

#[test]
fn bytes_the_receivers_lose_reach_the_host_in_the_boards_stats() {
    // What a board's drivers report: 40 bytes a lapped DMA reader skipped, then an overrun
    // (a byte at least). Both show in the next Stats, and the streams go on.
    let mut rig = started(921_600, RadarBehaviour::Normal, vec![(0.0, 0.4)]);
    rig.run_until(1.5, STEP_US);
    assert_eq!(last_stats(&rig).uart_overruns, 0);
    rig.sync.on_bytes_lost(40);
    rig.sync.on_bytes_lost(1);
    rig.run_until(3.5, STEP_US);
    assert_eq!(last_stats(&rig).uart_overruns, 41);
    assert_eq!(rig.sequences.total_lost(), 0);
}

#[test]
fn a_link_too_slow_for_the_mix_drops_imu_and_encoder_first_and_counts_every_drop() {
    // 115 200 baud carries 11.5 kB/s: the traces (about 8.4 kB/s at 20 Hz) fit, the IMU and
    // encoder samples (about 15 kB/s) do not.
    let mut rig = started(115_200, RadarBehaviour::Normal, vec![(0.0, 0.4)]);
    rig.run_until(5.0, STEP_US);
    let stats = last_stats(&rig);
    assert!(
        stats.dropped.imu > 500 && stats.dropped.encoder > 500,
        "{stats:?}"
    );
    let sent_traces = rig.radar.traces();
    let got_traces = rig
        .messages(|m| match m {
            BoardMessage::GprTrace(t) => Some(t),
            _ => None,
        })
        .count() as u32;
    // Every trace arrived but those still queued at the end.
    assert_eq!(rig.sequences.counts(Stream::Gpr).lost, 0);
    assert!(
        got_traces + 4 >= sent_traces,
        "{got_traces} of {sent_traces} traces"
    );
    assert_eq!(stats.dropped.gpr, 0, "{stats:?}");
    // Every drop shows on the host as a gap in its stream (up to the last Stats report).
    let lost_imu = rig.sequences.counts(Stream::Imu).lost;
    assert!(
        lost_imu >= u64::from(stats.dropped.imu),
        "{lost_imu} vs {stats:?}"
    );
}

#[test]
fn a_radar_that_never_answers_is_counted_and_the_rest_streams_on() {
    let mut rig = started(921_600, RadarBehaviour::Silent, vec![(0.0, 0.4)]);
    rig.run_until(3.0, STEP_US);
    let stats = last_stats(&rig);
    // One timeout per 155 ms (twice the reply time plus 50 ms, then the reply's time of
    // quiet on the line before the next request), up to the last report at 2 s.
    assert!((11..=14).contains(&stats.gpr_timeouts), "{stats:?}");
    let imu = rig
        .messages(|m| match m {
            BoardMessage::ImuSample(s) => Some(s),
            _ => None,
        })
        .count();
    assert!(imu >= 590, "{imu}");
}

#[test]
fn reversing_the_cart_triggers_by_distance_both_ways() {
    // 1 s forward at 0.4 m/s (3277 counts), stop, 1 s back to the start, stop: 20 traces out,
    // none while stopped, and back from the last trigger point (3116) one every 164 counts.
    let profile = vec![(0.0, 0.4), (1.0, 0.0), (2.0, -0.4), (3.0, 0.0)];
    let mut rig = started(921_600, RadarBehaviour::Normal, profile);
    rig.run_until(3.5, STEP_US);
    let counts: Vec<i64> = rig
        .messages(|m| match m {
            BoardMessage::GprTrace(t) => Some(&t.encoder_count),
            _ => None,
        })
        .copied()
        .collect();
    let peak = counts.iter().copied().max().unwrap();
    let backward = counts.windows(2).filter(|w| w[1] < w[0]).count();
    assert!(
        (18..=19).contains(&backward),
        "{backward} traces backward: {counts:?}"
    );
    assert!(
        counts.last().unwrap().abs() < 300 && peak > 3000,
        "{counts:?}"
    );
}

#[test]
fn bad_commands_are_refused_with_their_reason() {
    let mut rig = VirtualRig::new(921_600, RadarBehaviour::Normal, vec![(0.0, 0.0)]);
    let bad = rig.command(HostMessage::Configure(Configure {
        gpr_points: 0,
        ..Configure::default()
    }));
    let start = rig.command(HostMessage::Start);
    let busy = rig.command(HostMessage::Configure(Configure::default()));
    let ping = rig.command(HostMessage::Ping(Ping { host_send_ns: 42 }));
    rig.run_until(0.1, STEP_US);
    let replies: Vec<&BoardMessage> = rig
        .received
        .iter()
        .map(|e| &e.message)
        .filter(|m| {
            matches!(
                m,
                BoardMessage::Ack(_) | BoardMessage::Nack(_) | BoardMessage::TimeSync(_)
            )
        })
        .collect();
    assert_eq!(
        replies,
        [
            // A TimeSync goes first and alone; its frame left at the 10 ms flush.
            &BoardMessage::TimeSync(TimeSync {
                ping_seq: ping,
                host_send_ns: 42,
                board_receive_tick: 0,
                board_send_tick: u64::from(CLOCK_HZ) / 100
            }),
            &BoardMessage::Nack(Nack {
                command_seq: Some(bad),
                reason: NackReason::InvalidConfig(ConfigField::GprPoints)
            }),
            &BoardMessage::Ack(Ack { command_seq: start }),
            &BoardMessage::Nack(Nack {
                command_seq: Some(busy),
                reason: NackReason::Busy
            }),
        ]
    );
}

#[test]
fn a_pulse_trigger_fires_by_distance_and_sends_trigger_records() {
    let mut rig = VirtualRig::new(921_600, RadarBehaviour::Normal, vec![(0.0, 0.4)]);
    let pulse = Configure {
        trigger_output: TriggerOutput::Pulse,
        ..Configure::default()
    };
    rig.command(HostMessage::Configure(pulse));
    rig.command(HostMessage::Start);
    rig.run_until(2.0, STEP_US);
    let records: Vec<&GprTrace> = rig
        .messages(|m| match m {
            BoardMessage::GprTrace(t) => Some(t),
            _ => None,
        })
        .collect();
    assert!(
        (38..=41).contains(&records.len()),
        "{} records",
        records.len()
    );
    assert!(records.iter().all(|t| t.samples.is_empty()));
    assert_eq!(rig.trigger_input.pulses as usize, records.len());
    assert_eq!(rig.radar.traces(), 0, "nothing asked on the serial port");
    let spacing = rig.sync.wheel().m_to_counts(0.02) as i64;
    assert!(records
        .windows(2)
        .all(|w| w[1].encoder_count - w[0].encoder_count >= spacing));
}

#[test]
fn a_time_sync_is_stamped_when_its_frame_starts_to_leave() {
    let mut rig = started(921_600, RadarBehaviour::Normal, vec![(0.0, 0.4)]);
    // Pings every 50 ms among the nominal traffic, on 5 µs steps.
    for k in 0..20u64 {
        rig.run_until(0.05 * (k + 1) as f64, 5);
        rig.command(HostMessage::Ping(Ping { host_send_ns: k }));
    }
    rig.run_until(1.1, 5);
    let stamped: Vec<(u64, u64)> = rig
        .received
        .iter()
        .zip(&rig.frame_start_ticks)
        .filter_map(|(e, &start)| match &e.message {
            BoardMessage::TimeSync(t) => Some((t.board_send_tick, start)),
            _ => None,
        })
        .collect();
    assert_eq!(stamped.len(), 20);
    // Within 5 µs of when its frame's first byte went out (not when it was queued, up to
    // the 10 ms flush interval before).
    let five_us = u64::from(CLOCK_HZ) / 200_000;
    for (stamp, start) in stamped {
        assert!(
            stamp.abs_diff(start) <= five_us,
            "stamp {stamp}, frame left at {start}"
        );
    }
}
