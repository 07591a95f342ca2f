//! Live localization's latency in the in-process HIL run: the firmware's core driving the
//! simulated factory L, the host localizing its link live (`groundenc_localizer::live`), the
//! time each keyframe-making measurement took beside the keyframe period, per method.
//! Run by `cargo xtask bench live`; build it in release (`cargo bench`).

use groundenc_hil_tests::drive::{factory_l, live_over};
use groundenc_hil_tests::VirtualRig;
use groundenc_localizer::evaluate::Latency;
use groundenc_localizer::{LearnedModel, Method};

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
        let Some(latency) = Latency::of(&live.run.keyframe_latencies_s) else {
            println!("live {name:<10} factory L: no keyframe");
            continue;
        };
        let periods_s: Vec<f64> = live
            .run
            .poses
            .windows(2)
            .map(|w| w[1].time_s - w[0].time_s)
            .collect();
        let period_ms = Latency::of(&periods_s).map_or(f64::NAN, |p| p.median_ms);
        println!(
            "live {name:<10} factory L, {} keyframes over {:.0} s: per-keyframe latency median {:.2} ms, p99 {:.2} ms, max {:.2} ms; keyframe period median {period_ms:.0} ms (p99 is {:.1} % of it); the GPR model {:.2} s in all",
            live.run.poses.len(),
            world.trajectory.duration_s(),
            latency.median_ms,
            latency.p99_ms,
            latency.max_ms,
            100.0 * latency.p99_ms / period_ms,
            live.run.model_s,
        );
    }
}
