//! Golden byte vectors: one framed example of every message, committed in
//! `tests/golden/frames.txt`, so that any change to the wire is deliberate.
//!
//! After a deliberate change: `GROUNDENC_BLESS=1 cargo test -p groundenc-protocol --test golden`,
//! then bump `PROTOCOL_VERSION` if the schema key cannot see the change.

use groundenc_protocol::*;
use std::fmt::Write;

const GOLDEN: &str = "tests/golden/frames.txt";

fn board_examples() -> Vec<(&'static str, BoardMessage)> {
    let hello = Hello {
        protocol_version: 1,
        schema_key: [1, 2, 3, 4, 5, 6, 7, 8],
        board: "qemu-mps2-an386".try_into().unwrap(),
        firmware_version: "0.1.0".try_into().unwrap(),
        clock_hz: 25_000_000,
    };
    vec![
        ("hello", BoardMessage::Hello(hello)),
        (
            "encoder_sample",
            BoardMessage::EncoderSample(EncoderSample {
                tick: 1_234_567_890,
                count: -4096,
                last_edge_tick: 1_234_560_000,
                illegal_transitions: 2,
            }),
        ),
        (
            "imu_sample",
            BoardMessage::ImuSample(ImuSample {
                tick: 25_000_000,
                accel_mps2: [0.5, -0.25, 9.80665],
                gyro_radps: [0.001, -0.002, 0.125],
                orientation_wxyz: Some([1.0, 0.0, 0.0, 0.0]),
                device_time: Some(10_000),
                status: 3,
            }),
        ),
        (
            "imu_sample_bare",
            BoardMessage::ImuSample(ImuSample {
                tick: 7,
                accel_mps2: [0.0, 0.0, 9.81],
                gyro_radps: [0.0; 3],
                orientation_wxyz: None,
                device_time: None,
                status: 0,
            }),
        ),
        (
            "gpr_trace",
            BoardMessage::GprTrace(GprTrace {
                trigger_tick: 50_000_000,
                trace_index: 99,
                encoder_count: 8192,
                samples: TraceSamples::from_samples(&[0, 1, -1, i16::MAX, i16::MIN, 300]).unwrap(),
            }),
        ),
        (
            "time_sync",
            BoardMessage::TimeSync(TimeSync {
                ping_seq: 3,
                host_send_ns: 1_700_000_000_000_000_000,
                board_receive_tick: 1000,
                board_send_tick: 1100,
            }),
        ),
        (
            "stats",
            BoardMessage::Stats(Stats {
                tick: 25_000_000,
                frames_sent: 100,
                dropped: DropCounts {
                    encoder: 1,
                    imu: 2,
                    gpr: 3,
                    other: 4,
                },
                uart_overruns: 5,
                imu_checksum_errors: 6,
                imu_malformed: 7,
                gpr_timeouts: 8,
                gpr_malformed: 9,
                encoder_illegal_transitions: 10,
                host_frame_errors: 11,
            }),
        ),
        ("ack", BoardMessage::Ack(Ack { command_seq: 5 })),
        (
            "nack_config",
            BoardMessage::Nack(Nack {
                command_seq: Some(6),
                reason: NackReason::InvalidConfig(ConfigField::GprPoints),
            }),
        ),
        (
            "nack_undecodable",
            BoardMessage::Nack(Nack {
                command_seq: None,
                reason: NackReason::Undecodable,
            }),
        ),
        (
            "imu_increment",
            BoardMessage::ImuIncrement(ImuIncrement {
                start_tick: 25_000_000,
                interval_ticks: 250_000,
                delta_theta_rad: [0.0001, -0.0002, 0.00125],
                delta_v_mps: [0.005, -0.0025, 0.0980665],
                delta_p_m: [2.5e-5, -1.25e-5, 4.903325e-4],
                samples: 2,
                orientation_wxyz: Some([1.0, 0.0, 0.0, 0.0]),
                status: 3,
            }),
        ),
    ]
}

fn host_examples() -> Vec<(&'static str, HostMessage)> {
    vec![
        ("configure", HostMessage::Configure(Configure::default())),
        (
            "configure_periodic",
            HostMessage::Configure(Configure {
                trace_trigger: TraceTrigger::Periodic { rate_hz: 20.0 },
                trigger_output: TriggerOutput::Pulse,
                ..Configure::default()
            }),
        ),
        ("start", HostMessage::Start),
        ("stop", HostMessage::Stop),
        (
            "ping",
            HostMessage::Ping(Ping {
                host_send_ns: 123_456_789,
            }),
        ),
        (
            "configure_increments",
            HostMessage::Configure(Configure {
                imu_output: ImuOutput::Increments { rate_hz: 100 },
                ..Configure::default()
            }),
        ),
    ]
}

fn framed<T: serde::Serialize>(seq: u32, message: T) -> Vec<u8> {
    let mut wire = [0u8; MAX_FRAME_LEN];
    let n = encode_frame(&Envelope { seq, message }, &mut wire).unwrap();
    wire[..n].to_vec()
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().fold(String::new(), |mut s, b| {
        let _ = write!(s, "{b:02x}");
        s
    })
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

fn current() -> String {
    let mut out = String::from("# name hex-of-frame (Envelope seq = position in this list)\n");
    writeln!(out, "# schema key {}", hex(&SCHEMA_KEY)).unwrap();
    for (seq, (name, m)) in board_examples().into_iter().enumerate() {
        writeln!(out, "board/{name} {}", hex(&framed(seq as u32, m))).unwrap();
    }
    for (seq, (name, m)) in host_examples().into_iter().enumerate() {
        writeln!(out, "host/{name} {}", hex(&framed(seq as u32, m))).unwrap();
    }
    out
}

#[test]
fn every_message_frames_to_its_golden_bytes() {
    let now = current();
    if std::env::var_os("GROUNDENC_BLESS").is_some() {
        std::fs::write(GOLDEN, &now).unwrap();
    }
    let golden = std::fs::read_to_string(GOLDEN).expect("tests/golden/frames.txt");
    for (want, got) in golden.lines().zip(now.lines()) {
        assert_eq!(want, got, "the wire changed: see this file's header");
    }
    assert_eq!(
        golden.lines().count(),
        now.lines().count(),
        "a message was added or removed"
    );
}

/// Decodes the next golden lines and compares them with `examples`, numbered from 0.
fn check_examples<'a, M>(
    lines: &mut impl Iterator<Item = &'a str>,
    deframer: &mut Deframer,
    examples: Vec<(&'static str, M)>,
) where
    M: serde::de::DeserializeOwned + PartialEq + std::fmt::Debug,
{
    for (seq, (name, message)) in examples.into_iter().enumerate() {
        let (_, h) = lines.next().unwrap().split_once(' ').unwrap();
        let wire = unhex(h);
        let (event, rest) = deframer.feed(&wire);
        assert!(rest.is_empty(), "{name}");
        let got: Vec<Envelope<M>> = event
            .unwrap()
            .unwrap()
            .messages()
            .map(Result::unwrap)
            .collect();
        let want = Envelope {
            seq: seq as u32,
            message,
        };
        assert_eq!(got, [want], "{name}");
    }
}

#[test]
fn golden_bytes_decode_to_their_messages() {
    let golden = std::fs::read_to_string(GOLDEN).unwrap();
    let mut lines = golden.lines().filter(|l| !l.starts_with('#'));
    let mut deframer: Deframer = Deframer::new();
    check_examples(&mut lines, &mut deframer, board_examples());
    check_examples(&mut lines, &mut deframer, host_examples());
}
