//! Wire benchmark: framing throughput both ways, and the nominal mix's link budget.
//!
//! `cargo xtask bench` (or `cargo bench -p groundenc-protocol --bench wire`). Prints the link
//! budget first, then criterion's throughput figures (MiB/s and frames/s).

// criterion_group! makes an undocumented public function.
#![allow(missing_docs)]

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use groundenc_protocol::budget::{
    pack_frames, LinkBudget, NOMINAL_MIX, NOMINAL_MIX_WITH_INCREMENTS,
};
use groundenc_protocol::{BoardMessage, Deframer, Envelope, FrameBuilder, MAX_FRAME_LEN};
use std::hint::black_box;

/// One second of the nominal mix, grouped as the board packs it (one frame per 10 ms).
fn frames_of_one_second() -> Vec<Vec<Envelope<BoardMessage>>> {
    pack_frames(NOMINAL_MIX.messages(1.0), NOMINAL_MIX.clock_hz, 0.01)
        .map(|f| f.messages)
        .collect()
}

fn encode(frames: &[Vec<Envelope<BoardMessage>>], out: &mut Vec<u8>) {
    let mut wire = [0u8; MAX_FRAME_LEN];
    let mut builder = FrameBuilder::new();
    out.clear();
    for messages in frames {
        for m in messages {
            builder.push(m).expect("packed to fit");
        }
        let n = builder.finish(&mut wire).expect("buffer fits a frame");
        out.extend_from_slice(&wire[..n]);
    }
}

fn decode(wire: &[u8]) -> usize {
    let mut deframer: Deframer = Deframer::new();
    let mut messages = 0;
    let mut rest = wire;
    while !rest.is_empty() {
        let (event, remaining) = deframer.feed(rest);
        rest = remaining;
        if let Some(Ok(frame)) = event {
            for m in frame.messages::<Envelope<BoardMessage>>() {
                black_box(m.expect("valid"));
                messages += 1;
            }
        }
    }
    messages
}

fn print_link_budget() {
    println!("link budget (GPR 201 samples at 20 Hz, IMU 400 Hz, encoder 200 Hz, stats 1 Hz):");
    for (imu, mix) in [
        ("IMU samples at 400 Hz", NOMINAL_MIX),
        ("IMU increments at 100 Hz", NOMINAL_MIX_WITH_INCREMENTS),
    ] {
        for (label, flush_s) in [
            ("one frame per 10 ms", 0.01),
            ("one frame per message", 0.0),
        ] {
            let b = LinkBudget::measure(&mix, 60.0, flush_s);
            println!(
                "  {imu:<25} {label:<22} {:>7.0} B/s wire, {:>7.0} B/s payload, {:>6.1} frames/s, overhead {:>5.2} %, {:>5.1} % of 921600, {:>5.1} % of 460800, {:>6.1} % of 115200 baud",
                b.wire_bytes_per_s(),
                b.payload_bytes as f64 / b.duration_s,
                b.frames as f64 / b.duration_s,
                100.0 * b.overhead(),
                100.0 * b.share_of_baud(921_600),
                100.0 * b.share_of_baud(460_800),
                100.0 * b.share_of_baud(115_200),
            );
        }
    }
}

fn wire(c: &mut Criterion) {
    print_link_budget();
    let frames = frames_of_one_second();
    let mut wire = Vec::new();
    encode(&frames, &mut wire);
    let messages = decode(&wire);
    let bytes = wire.len() as u64;
    let frame_count = frames.len() as u64;
    println!("one second of the mix: {frame_count} frames, {messages} messages, {bytes} bytes");

    for (unit, throughput) in [
        ("bytes", Throughput::Bytes(bytes)),
        ("frames", Throughput::Elements(frame_count)),
    ] {
        let mut group = c.benchmark_group(format!("wire/{unit}"));
        group.throughput(throughput);
        group.bench_function("encode+frame", |b| {
            b.iter_batched_ref(Vec::new, |out| encode(&frames, out), BatchSize::SmallInput)
        });
        group.bench_function("deframe+decode", |b| b.iter(|| decode(black_box(&wire))));
        group.finish();
    }
}

criterion_group!(benches, wire);
criterion_main!(benches);
