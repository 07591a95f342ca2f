//! The learned model's inference on the CPU, one thread: encoding one submap, and a pair's
//! correlation features and heads once both are encoded, and the whole pair from two
//! submaps. `cargo xtask bench model`.

// criterion_group! makes an undocumented public function.
#![allow(missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use groundenc_model::model::Model;
use groundenc_model::pairs::SubmapImage;
use std::hint::black_box;
use std::path::Path;

/// A submap-sized image with hyperbola-like structure.
fn image(offset: usize) -> SubmapImage {
    let (rows, columns) = (201, 101);
    let data = (0..columns)
        .flat_map(|c| {
            (0..rows).map(move |r| ((c + offset) as f32 * 0.3).sin() * (r as f32 * 0.2).cos())
        })
        .collect();
    SubmapImage {
        rows,
        sample_interval_ns: 0.2,
        columns,
        data,
    }
}

fn inference(c: &mut Criterion) {
    tch::set_num_threads(1);
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("checkpoints/corr-feat.safetensors");
    let model = Model::load(&path, tch::Device::Cpu).expect("the shipped checkpoint");
    let (a, b) = (image(0), image(12));
    let (fa, fb) = (model.features(&a), model.features(&b));
    let mut group = c.benchmark_group("learned model (CPU, one thread)");
    group.bench_function("encode one submap", |bench| {
        bench.iter(|| model.features(black_box(&a)))
    });
    group.bench_function("pair from encoded submaps", |bench| {
        bench.iter(|| {
            let f = model.correlate(black_box(&fa), black_box(&fb));
            model.predict(&f, [1.0, 1.0])
        })
    });
    group.bench_function("pair from two submaps", |bench| {
        bench.iter(|| {
            let f = model.correlate(
                &model.features(black_box(&a)),
                &model.features(black_box(&b)),
            );
            model.predict(&f, [1.0, 1.0])
        })
    });
    group.finish();
}

criterion_group!(benches, inference);
criterion_main!(benches);
