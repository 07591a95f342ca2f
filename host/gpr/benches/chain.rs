//! Processing-chain throughput: traces per second through the whole chain (time zero,
//! dewow, band-pass, SEC gain, background, normalisation) for 201- and 512-sample traces,
//! and the peak heap memory of doing it. `cargo xtask bench gpr`.

// criterion_group! makes an undocumented public function.
#![allow(missing_docs)]
// The counting allocator below must implement GlobalAlloc.
#![allow(unsafe_code)]

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use groundenc_gpr::processing::{ProcessingConfig, Processor};
use std::alloc::{GlobalAlloc, Layout, System};
use std::hint::black_box;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Counts live and peak heap bytes.
struct PeakAlloc;
static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for PeakAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let live = LIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
        PEAK.fetch_max(live, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: PeakAlloc = PeakAlloc;

const SITE: &str = "normalize = true
[time_zero]
threshold = 0.3
[dewow]
window_ns = 4.0
[bandpass]
centre_mhz = 500.0
bandwidth_mhz = 400.0
[sec_gain]
a_per_ns = 0.02
b = 1.0
flatten_ns = 30.0
[background]
";

fn synthetic(samples: usize, k: usize) -> Vec<f64> {
    (0..samples)
        .map(|i| {
            let t = i as f64;
            20_000.0 * (-((t - 20.0) / 3.0).powi(2)).exp()
                + 3_000.0 * ((t + k as f64) * 0.4).sin() * (-t / 80.0).exp()
        })
        .collect()
}

fn chain(c: &mut Criterion) {
    let config = ProcessingConfig::from_toml(SITE, "bench").expect("valid");
    for samples in [201usize, 512] {
        // The Noggin's 201 samples span 50 ns here: 0.25 ns a sample.
        let dt_ns = 50.0 / samples as f64;
        let traces: Vec<Vec<f64>> = (0..64).map(|k| synthetic(samples, k)).collect();
        let before = LIVE.load(Ordering::Relaxed);
        PEAK.store(before, Ordering::Relaxed);
        let mut processor = Processor::new(config.clone(), samples, dt_ns).expect("valid");
        for (k, t) in traces.iter().cycle().take(10_000).enumerate() {
            black_box(processor.process(t));
            if k % 100 == 99 {
                processor.end_submap();
            }
        }
        println!(
            "{samples}-sample traces: peak heap while processing 10000 traces: {} KiB",
            (PEAK.load(Ordering::Relaxed) - before) / 1024
        );
        let mut group = c.benchmark_group(format!("chain/{samples}"));
        group.throughput(Throughput::Elements(traces.len() as u64));
        group.bench_function("traces", |b| {
            b.iter(|| {
                for t in &traces {
                    black_box(processor.process(black_box(t)));
                }
            })
        });
        group.finish();
    }
}

criterion_group!(benches, chain);
criterion_main!(benches);
