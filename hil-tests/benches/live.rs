//! Live localization's latency in the in-process HIL run: the firmware's core driving the
//! simulated factory L, the host localizing its link live (`groundenc_localizer::live`), the
//! time each keyframe-making measurement took beside the keyframe period, per method.
//! Run by `cargo xtask bench live`; build it in release (`cargo bench`).

use groundenc_hil_tests::drive::{factory_l, live_over};
use groundenc_hil_tests::VirtualRig;
use groundenc_localizer::{LearnedModel, Method};

/// The `q` quantile of `values` (sorted here), in the values' unit.
fn quantile(values: &mut [f64], q: f64) -> f64 {
    values.sort_by(f64::total_cmp);
    let at = ((values.len() as f64 - 1.0) * q).round() as usize;
    values.get(at).copied().unwrap_or(f64::NAN)
}

fn main() {
    let checkpoint = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../host/model/checkpoints/corr-feat.safetensors");
    let model = LearnedModel::load(&checkpoint, tch::Device::Cpu).expect("the shipped model");
    tch::set_num_threads(1);
    let (world, _) = factory_l();
    for method in [Method::Engineered, Method::Learned(&model)] {
        let name = method.name();
        let mut rig = VirtualRig::driving(921_600, &world);
        let live = live_over(&mut rig, &world, method, &[]);
        let mut latencies_ms: Vec<f64> = live
            .run
            .keyframe_latencies_s
            .iter()
            .map(|s| 1e3 * s)
            .collect();
        let mut periods_ms: Vec<f64> = live
            .run
            .poses
            .windows(2)
            .map(|w| 1e3 * (w[1].time_s - w[0].time_s))
            .collect();
        let period_ms = quantile(&mut periods_ms, 0.5);
        let p99_ms = quantile(&mut latencies_ms, 0.99);
        println!(
            "live {name:<10} factory L, {} keyframes over {:.0} s: per-keyframe latency median {:.2} ms, p99 {p99_ms:.2} ms, max {:.2} ms; keyframe period median {period_ms:.0} ms (p99 is {:.1} % of it); the GPR model {:.2} s in all",
            live.run.poses.len(),
            world.trajectory.duration_s(),
            quantile(&mut latencies_ms, 0.5),
            quantile(&mut latencies_ms, 1.0),
            100.0 * p99_ms / period_ms,
            live.run.model_s,
        );
    }
}
