//! Property tests: any message round-trips, and no byte stream can make the deframer panic,
//! invent a frame, or lose a frame that was not itself damaged.

use groundenc_protocol::*;
use proptest::collection::vec;
use proptest::option;
use proptest::prelude::*;

fn finite() -> impl Strategy<Value = f32> {
    -1.0e6f32..1.0e6f32
}

fn name<const N: usize>() -> impl Strategy<Value = heapless::String<N>> {
    proptest::string::string_regex(&format!("[a-z0-9.-]{{0,{N}}}"))
        .unwrap()
        .prop_map(|s| s.as_str().try_into().unwrap())
}

fn config_field() -> impl Strategy<Value = ConfigField> {
    prop_oneof![
        Just(ConfigField::TraceSpacing),
        Just(ConfigField::TraceRate),
        Just(ConfigField::GprPoints),
        Just(ConfigField::ImuRate),
        Just(ConfigField::ImuIncrementRate),
        Just(ConfigField::EncoderRate),
        Just(ConfigField::EncoderPpr),
        Just(ConfigField::WheelCircumference),
        Just(ConfigField::Baud),
    ]
}

fn board_message() -> impl Strategy<Value = BoardMessage> {
    let hello = (any::<u16>(), any::<[u8; 8]>(), name(), name(), any::<u32>()).prop_map(
        |(protocol_version, schema_key, board, firmware_version, clock_hz)| {
            BoardMessage::Hello(Hello {
                protocol_version,
                schema_key,
                board,
                firmware_version,
                clock_hz,
            })
        },
    );
    let encoder = (any::<u64>(), any::<i64>(), any::<u64>(), any::<u32>()).prop_map(
        |(tick, count, last_edge_tick, illegal_transitions)| {
            BoardMessage::EncoderSample(EncoderSample {
                tick,
                count,
                last_edge_tick,
                illegal_transitions,
            })
        },
    );
    let imu = (
        any::<u64>(),
        [finite(), finite(), finite()],
        [finite(), finite(), finite()],
        option::of([finite(), finite(), finite(), finite()]),
        option::of(any::<u32>()),
        any::<u32>(),
    )
        .prop_map(
            |(tick, accel_mps2, gyro_radps, orientation_wxyz, device_time, status)| {
                BoardMessage::ImuSample(ImuSample {
                    tick,
                    accel_mps2,
                    gyro_radps,
                    orientation_wxyz,
                    device_time,
                    status,
                })
            },
        );
    let increment = (
        (any::<u64>(), any::<u32>()),
        [finite(), finite(), finite()],
        [finite(), finite(), finite()],
        [finite(), finite(), finite()],
        any::<u16>(),
        option::of([finite(), finite(), finite(), finite()]),
        any::<u32>(),
    )
        .prop_map(
            |((start_tick, interval_ticks), dtheta, dv, dp, samples, orientation_wxyz, status)| {
                BoardMessage::ImuIncrement(ImuIncrement {
                    start_tick,
                    interval_ticks,
                    delta_theta_rad: dtheta,
                    delta_v_mps: dv,
                    delta_p_m: dp,
                    samples,
                    orientation_wxyz,
                    status,
                })
            },
        );
    let gpr = (
        any::<u64>(),
        any::<u32>(),
        any::<i64>(),
        vec(any::<i16>(), 0..=MAX_TRACE_SAMPLES),
    )
        .prop_map(|(trigger_tick, trace_index, encoder_count, s)| {
            BoardMessage::GprTrace(GprTrace {
                trigger_tick,
                trace_index,
                encoder_count,
                samples: TraceSamples::from_samples(&s).unwrap(),
            })
        });
    let time_sync = any::<(u32, u64, u64, u64)>().prop_map(|(ping_seq, host_send_ns, rx, tx)| {
        BoardMessage::TimeSync(TimeSync {
            ping_seq,
            host_send_ns,
            board_receive_tick: rx,
            board_send_tick: tx,
        })
    });
    let stats = (any::<u64>(), any::<[u32; 13]>()).prop_map(|(tick, c)| {
        BoardMessage::Stats(Stats {
            tick,
            frames_sent: c[0],
            dropped: DropCounts {
                encoder: c[1],
                imu: c[2],
                gpr: c[3],
                other: c[4],
            },
            uart_overruns: c[5],
            imu_checksum_errors: c[6],
            imu_malformed: c[7],
            gpr_timeouts: c[8],
            gpr_malformed: c[9],
            encoder_illegal_transitions: c[10],
            host_frame_errors: c[11] ^ c[12],
        })
    });
    let reason = prop_oneof![
        Just(NackReason::Undecodable),
        Just(NackReason::Busy),
        Just(NackReason::Unsupported),
        config_field().prop_map(NackReason::InvalidConfig),
    ];
    let reply = prop_oneof![
        any::<u32>().prop_map(|command_seq| BoardMessage::Ack(Ack { command_seq })),
        (option::of(any::<u32>()), reason).prop_map(|(command_seq, reason)| BoardMessage::Nack(
            Nack {
                command_seq,
                reason
            }
        )),
    ];
    prop_oneof![hello, encoder, imu, increment, gpr, time_sync, stats, reply]
}

fn host_message() -> impl Strategy<Value = HostMessage> {
    let trigger = prop_oneof![
        finite().prop_map(|spacing_m| TraceTrigger::Distance { spacing_m }),
        finite().prop_map(|rate_hz| TraceTrigger::Periodic { rate_hz }),
    ];
    let output = prop_oneof![Just(TriggerOutput::Serial), Just(TriggerOutput::Pulse)];
    let imu_output = prop_oneof![
        Just(ImuOutput::Samples),
        any::<u16>().prop_map(|rate_hz| ImuOutput::Increments { rate_hz }),
    ];
    let configure = (
        trigger,
        output,
        any::<[u16; 4]>(),
        finite(),
        any::<[u32; 3]>(),
        imu_output,
    )
        .prop_map(
            |(trace_trigger, trigger_output, r, wheel_circumference_m, b, imu_output)| {
                HostMessage::Configure(Configure {
                    trace_trigger,
                    trigger_output,
                    gpr_points: r[0],
                    imu_rate_hz: r[1],
                    encoder_rate_hz: r[2],
                    encoder_ppr: r[3],
                    wheel_circumference_m,
                    host_baud: b[0],
                    gpr_baud: b[1],
                    imu_baud: b[2],
                    imu_output,
                })
            },
        );
    prop_oneof![
        configure,
        Just(HostMessage::Start),
        Just(HostMessage::Stop),
        any::<u64>().prop_map(|host_send_ns| HostMessage::Ping(Ping { host_send_ns })),
    ]
}

fn envelopes() -> impl Strategy<Value = Vec<Envelope<BoardMessage>>> {
    vec(
        (any::<u32>(), board_message()).prop_map(|(seq, message)| Envelope { seq, message }),
        1..4,
    )
}

/// Frames `messages` into one frame.
fn frame_of(messages: &[Envelope<BoardMessage>]) -> Option<Vec<u8>> {
    let mut frame = FrameBuilder::new();
    for m in messages {
        frame.push(m).ok()?;
    }
    let mut wire = vec![0u8; MAX_FRAME_LEN];
    let n = frame.finish(&mut wire).unwrap();
    wire.truncate(n);
    Some(wire)
}

/// Feeds `wire` in chunks of the given sizes (cycled) and returns every frame's messages.
fn receive(wire: &[u8], chunks: &[usize]) -> Vec<Vec<Envelope<BoardMessage>>> {
    let mut deframer: Deframer = Deframer::new();
    let mut frames = Vec::new();
    let mut at = 0;
    for &size in chunks.iter().cycle() {
        if at >= wire.len() {
            break;
        }
        let mut rest = &wire[at..(at + size).min(wire.len())];
        at += rest.len();
        while !rest.is_empty() {
            let (event, remaining) = deframer.feed(rest);
            rest = remaining;
            if let Some(Ok(frame)) = event {
                // A frame whose CRC passed but whose messages do not decode is an error too:
                // keep only frames that decode whole.
                if let Ok(messages) = frame.messages().collect::<Result<Vec<_>, _>>() {
                    frames.push(messages);
                }
            }
        }
    }
    frames
}

/// Damage to one frame on the wire.
#[derive(Debug, Clone)]
struct Damage {
    garbage_before: Vec<u8>,
    flips: Vec<(usize, u8)>,
}

fn damage() -> impl Strategy<Value = Damage> {
    prop_oneof![
        3 => Just(Damage { garbage_before: vec![], flips: vec![] }),
        1 => vec(any::<u8>(), 1..40).prop_map(|g| Damage { garbage_before: g, flips: vec![] }),
        1 => vec((any::<usize>(), 1u8..=255), 1..4).prop_map(|f| Damage { garbage_before: vec![], flips: f }),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn any_board_message_round_trips(seq in any::<u32>(), message in board_message()) {
        let sent = Envelope { seq, message };
        let wire = frame_of(std::slice::from_ref(&sent)).expect("every message fits one frame");
        prop_assert_eq!(receive(&wire, &[wire.len()]), vec![vec![sent]]);
    }

    #[test]
    fn any_host_message_round_trips(seq in any::<u32>(), message in host_message()) {
        let sent = Envelope { seq, message };
        let mut wire = [0u8; MAX_FRAME_LEN];
        let n = encode_frame(&sent, &mut wire).unwrap();
        let mut deframer: Deframer = Deframer::new();
        let (event, rest) = deframer.feed(&wire[..n]);
        prop_assert!(rest.is_empty());
        let got: Vec<Envelope<HostMessage>> =
            event.unwrap().unwrap().messages().collect::<Result<_, _>>().unwrap();
        prop_assert_eq!(got, vec![sent]);
    }

    #[test]
    fn random_bytes_never_panic(bytes in vec(any::<u8>(), 0..4000), chunk in 1usize..300) {
        let frames = receive(&bytes, &[chunk]);
        // Random bytes pass a CRC-32C with odds of 2^-32 per frame.
        prop_assert!(frames.is_empty());
    }

    #[test]
    fn damage_loses_only_the_damaged_frames(
        batches in vec((envelopes(), damage()), 1..12),
        chunks in vec(1usize..200, 1..8),
        cut_fraction in 0.0f64..1.2,
    ) {
        let mut wire = Vec::new();
        let mut sent = Vec::new();
        // Per frame: its end offset on the wire and whether it was damaged.
        let mut frames: Vec<(usize, bool)> = Vec::new();
        for (messages, d) in &batches {
            let Some(mut bytes) = frame_of(messages) else { continue };
            // Garbage that does not end in a delimiter runs into this frame.
            let mut damaged = d.garbage_before.last().is_some_and(|&b| b != 0);
            wire.extend_from_slice(&d.garbage_before);
            for &(at, mask) in &d.flips {
                let at = at % bytes.len();
                bytes[at] ^= mask;
                damaged = true;
            }
            wire.extend_from_slice(&bytes);
            // A frame whose delimiter was flipped runs into the next one: usize::MAX marks it.
            let end = if bytes.last() == Some(&0) { wire.len() } else { usize::MAX };
            frames.push((end, damaged));
            sent.push(messages.clone());
        }
        let cut = ((wire.len() as f64) * cut_fraction) as usize;
        let wire_cut = &wire[..cut.min(wire.len())];
        let received = receive(wire_cut, &chunks);

        // Only frames that were sent, in the order they were sent.
        let mut from = 0;
        for r in &received {
            let pos = sent[from..].iter().position(|s| s == r);
            prop_assert!(pos.is_some(), "received a frame that was never sent");
            from += pos.unwrap() + 1;
        }
        // Every frame undamaged, ended before the cut, and not run into by its neighbour arrived.
        let mut prev_delimiter_lost = false;
        for (i, &(end, damaged)) in frames.iter().enumerate() {
            let intact = !damaged && !prev_delimiter_lost && end != usize::MAX && end <= wire_cut.len();
            if intact {
                prop_assert!(received.contains(&sent[i]), "intact frame {} was lost", i);
            }
            prev_delimiter_lost = end == usize::MAX;
        }
    }
}

#[test]
fn the_largest_message_fits_one_frame() {
    let largest = Envelope {
        seq: u32::MAX,
        message: BoardMessage::GprTrace(GprTrace {
            trigger_tick: u64::MAX,
            trace_index: u32::MAX,
            encoder_count: i64::MIN,
            samples: TraceSamples::from_samples(&[i16::MIN; MAX_TRACE_SAMPLES]).unwrap(),
        }),
    };
    let wire = frame_of(std::slice::from_ref(&largest)).expect("fits");
    assert!(wire.len() <= MAX_FRAME_LEN);
    assert_eq!(receive(&wire, &[7]), vec![vec![largest]]);
}
