//! `groundenc simulate`: the simulated world on the command line: the benchmark suite, one
//! sequence, a picture of a scene with its path, and the forward model beside gprMax.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use anyhow::{anyhow, Context, Result};
use groundenc_sim::gprmax;
use groundenc_sim::scene::{Environment, Target};
use groundenc_sim::sequence::{
    localizer_garage_loops, localizer_lawnmowers, localizer_test, localizer_validation, simulate,
    SequenceConfig, Simulated, Trigger, SUITE,
};
use groundenc_sim::trajectory::PathKind;
use indicatif::{ProgressBar, ProgressStyle};
use plotters::prelude::*;

use crate::bscan;

/// Options of `groundenc simulate`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

/// Which sequence: site, path and seed.
#[derive(clap::Args)]
struct Which {
    /// The site: basement, factory or garage.
    #[arg(long, value_parser = parse_environment)]
    env: Environment,
    /// The path: loop, forward-back, l-shape or lawnmower.
    #[arg(long, value_parser = parse_path)]
    path: PathKind,
    /// The seed of all randomness: the same seed gives the same sequence, bit for bit.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(clap::Subcommand)]
enum What {
    /// The benchmark suite: 15 sequences (7 garage, 5 basement, 3 factory) with fixed seeds.
    Suite {
        /// Where the sequence folders go.
        out_dir: PathBuf,
        /// Sequences simulated at once (default: the machine's cores).
        #[arg(long)]
        jobs: Option<usize>,
    },
    /// The learned model's test split (`host/model/splits.toml`): 9 sequences of new ground
    /// and seeds that no choice of the model or the localizer looked at.
    TestSplit {
        /// Where the sequence folders go.
        out_dir: PathBuf,
        /// Sequences simulated at once (default: the machine's cores).
        #[arg(long)]
        jobs: Option<usize>,
    },
    /// The localizer's validation set: 36 sequences, every site and path with three seeds of
    /// new ground, on which the localizer's own choices are made.
    LocalizerValidation {
        /// Where the sequence folders go.
        out_dir: PathBuf,
        /// Sequences simulated at once (default: the machine's cores).
        #[arg(long)]
        jobs: Option<usize>,
    },
    /// More of the localizer's validation ground: 24 garage loops (seeds 7351–7374), where a
    /// search window is widest.
    LocalizerGarageLoops {
        /// Where the sequence folders go.
        out_dir: PathBuf,
        /// Sequences simulated at once (default: the machine's cores).
        #[arg(long)]
        jobs: Option<usize>,
    },
    /// More of the localizer's validation ground: 60 garage lawnmowers (seeds 7401–7460),
    /// whose neighbouring passes over a regular mat look alike.
    LocalizerLawnmowers {
        /// Where the sequence folders go.
        out_dir: PathBuf,
        /// Sequences simulated at once (default: the machine's cores).
        #[arg(long)]
        jobs: Option<usize>,
    },
    /// The localizer's test set: 16 sequences, every site and path on one seed and four more
    /// garage loops, that no choice looked at; reported on once per change.
    LocalizerTest {
        /// Where the sequence folders go.
        out_dir: PathBuf,
        /// Sequences simulated at once (default: the machine's cores).
        #[arg(long)]
        jobs: Option<usize>,
    },
    /// One sequence, in the CMU-GPR layout with its metadata.json.
    Sequence {
        #[command(flatten)]
        which: Which,
        /// Trigger the radar every this many metres of wheel travel instead of at 20 Hz.
        #[arg(long)]
        trigger_spacing_m: Option<f64>,
        /// Drive over the ground of this seed instead (another pass over the same ground,
        /// another day: other drive, conditions and noise).
        #[arg(long)]
        scene_seed: Option<u64>,
        /// The sequence folder to write.
        out_dir: PathBuf,
    },
    /// A plan view of a scene with the path driven over it (PNG).
    Scene {
        #[command(flatten)]
        which: Which,
        /// The PNG to write.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// The forward model's B-scan of gprMax's slab-80 scene beside gprMax's own (PNG).
    Gprmax {
        /// The folder of the gprMax run.
        #[arg(long, default_value = "../shared/data/gprmax/slab-80")]
        dir: PathBuf,
        /// The PNG to write.
        #[arg(short, long)]
        output: PathBuf,
    },
}

fn parse_environment(s: &str) -> Result<Environment, String> {
    Environment::from_name(s).ok_or_else(|| format!("{s:?}: expected basement, factory or garage"))
}

fn parse_path(s: &str) -> Result<PathKind, String> {
    PathKind::from_name(s)
        .ok_or_else(|| format!("{s:?}: expected loop, forward-back, l-shape or lawnmower"))
}

/// Runs the subcommand.
pub fn run(args: &Args) -> Result<()> {
    match &args.what {
        What::Suite { out_dir, jobs } => {
            let suite = SUITE.iter().map(|e| (e.name.to_owned(), e.config()));
            write_sequences(out_dir, &suite.collect::<Vec<_>>(), *jobs)
        }
        What::TestSplit { out_dir, jobs } => {
            let test = groundenc_model::splits::splits().test.iter();
            let configs = test
                .map(|t| Ok((t.name.clone(), t.config()?)))
                .collect::<Result<Vec<_>>>()?;
            write_sequences(out_dir, &configs, *jobs)
        }
        What::LocalizerValidation { out_dir, jobs } => {
            write_sequences(out_dir, &localizer_validation(), *jobs)
        }
        What::LocalizerGarageLoops { out_dir, jobs } => {
            write_sequences(out_dir, &localizer_garage_loops(), *jobs)
        }
        What::LocalizerLawnmowers { out_dir, jobs } => {
            write_sequences(out_dir, &localizer_lawnmowers(), *jobs)
        }
        What::LocalizerTest { out_dir, jobs } => write_sequences(out_dir, &localizer_test(), *jobs),
        What::Sequence {
            which,
            trigger_spacing_m,
            scene_seed,
            out_dir,
        } => {
            let mut config = SequenceConfig::new(which.env, which.path, which.seed);
            config.scene_seed = *scene_seed;
            if let Some(spacing_m) = *trigger_spacing_m {
                if !(spacing_m > 0.0 && spacing_m.is_finite()) {
                    return Err(anyhow!("--trigger-spacing-m {spacing_m}: must be positive"));
                }
                config.trigger = Trigger::Distance { spacing_m };
            }
            let simulated = simulate(&config);
            simulated.write(out_dir)?;
            report(out_dir, &simulated);
            Ok(())
        }
        What::Scene { which, output } => {
            let simulated = simulate(&SequenceConfig::new(which.env, which.path, which.seed));
            draw_scene(&simulated, output)?;
            println!("scene with its path written to {}", output.display());
            Ok(())
        }
        What::Gprmax { dir, output } => draw_gprmax(dir, output),
    }
}

fn report(dir: &Path, s: &Simulated) {
    let m = &s.metadata;
    println!(
        "{}: {} {} seed {}: {:.1} s, {} traces, {} IMU samples, {} targets",
        dir.display(),
        m.config.environment.name(),
        m.config.path.name(),
        m.config.seed,
        m.duration_s,
        m.traces,
        s.sequence.imu.len(),
        s.scene.targets.len()
    );
}

/// Simulates named sequences into folders of `out_dir`, `jobs` at a time; each is seeded
/// on its own, so the result does not depend on the order.
fn write_sequences(
    out_dir: &Path,
    sequences: &[(String, SequenceConfig)],
    jobs: Option<usize>,
) -> Result<()> {
    let jobs = jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, sequences.len().max(1));
    let bar = ProgressBar::new(sequences.len() as u64).with_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} sequences, {elapsed} ({msg})")
            .expect("a valid template"),
    );
    let next = AtomicUsize::new(0);
    let failures = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some((name, config)) = sequences.get(i) else {
                    break;
                };
                let simulated = simulate(config);
                match simulated.write(&out_dir.join(name)) {
                    Ok(()) => bar.println(format!(
                        "{name}: {:.1} s, {} traces",
                        simulated.metadata.duration_s, simulated.metadata.traces
                    )),
                    Err(e) => failures.lock().expect("no panics hold it").push(e),
                }
                bar.set_message(name.clone());
                bar.inc(1);
            });
        }
    });
    bar.finish_with_message("done");
    let failures = failures.into_inner().expect("no panics hold it");
    if let Some(first) = failures.into_iter().next() {
        return Err(first).context("writing the sequences");
    }
    println!(
        "{} sequences written to {}",
        sequences.len(),
        out_dir.display()
    );
    Ok(())
}

/// The scene in plan: the first interface's depth as a colour, targets drawn by kind, cars
/// in orange, the path in red.
fn draw_scene(s: &Simulated, output: &Path) -> Result<()> {
    bscan::register_font()?;
    let [x0, x1, y0, y1] = s.scene.bounds_m;
    let width = 1200u32;
    let height = ((width as f64 * (y1 - y0) / (x1 - x0)) as u32).clamp(300, 1200) + 80;
    let root = BitMapBackend::new(output, (width, height)).into_drawing_area();
    root.fill(&WHITE)?;
    let title = format!(
        "{} / {} / seed {}: plan view (blue: deeper slab base)",
        s.metadata.config.environment.name(),
        s.metadata.config.path.name(),
        s.metadata.config.seed
    );
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style(("sans-serif", 15))
        .draw()?;
    if let Some(interface) = s.scene.interfaces.first() {
        let n = 120;
        let (dx, dy) = ((x1 - x0) / n as f64, (y1 - y0) / n as f64);
        let depths: Vec<f64> = (0..n * n)
            .map(|k| interface.depth_at(x0 + (k % n) as f64 * dx, y0 + (k / n) as f64 * dy))
            .collect();
        let (lo, hi) = depths
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &d| {
                (a.min(d), b.max(d))
            });
        chart.draw_series(depths.iter().enumerate().map(|(k, d)| {
            let u = if hi > lo { (d - lo) / (hi - lo) } else { 0.5 };
            let (x, y) = (x0 + (k % n) as f64 * dx, y0 + (k / n) as f64 * dy);
            let shade = RGBColor((235.0 - 60.0 * u) as u8, (240.0 - 40.0 * u) as u8, 255);
            Rectangle::new([(x, y), (x + dx, y + dy)], shade.filled())
        }))?;
    }
    for target in &s.scene.targets {
        match target {
            Target::Cylinder(c) => {
                let colour = if c.radius_m < 0.01 {
                    RGBColor(90, 90, 90)
                } else if c.reflection < 0.0 {
                    RGBColor(20, 20, 160)
                } else {
                    RGBColor(0, 140, 60)
                };
                chart.draw_series(std::iter::once(PathElement::new(
                    vec![(c.from_m[0], c.from_m[1]), (c.to_m[0], c.to_m[1])],
                    colour.stroke_width(if c.radius_m < 0.01 { 1 } else { 3 }),
                )))?;
            }
            Target::Sphere(sphere) => {
                let size = if sphere.radius_m < 0.01 { 1 } else { 4 };
                chart.draw_series(std::iter::once(Circle::new(
                    (sphere.centre_m[0], sphere.centre_m[1]),
                    size,
                    RGBColor(120, 80, 40).filled(),
                )))?;
            }
            Target::Plate(p) => {
                let [a, b, c, d] = p.extent_m;
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(a, c), (b, d)],
                    RGBColor(160, 0, 160).stroke_width(2),
                )))?;
            }
        }
    }
    for car in &s.scene.above_ground {
        let c = car.target;
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(c.from_m[0], c.from_m[1]), (c.to_m[0], c.to_m[1])],
            RGBColor(240, 140, 0).stroke_width(6),
        )))?;
    }
    let t = &s.trajectory;
    let steps = (t.duration_s() * 20.0) as usize;
    let path: Vec<(f64, f64)> = (0..=steps)
        .map(|k| {
            let p = t.state(k as f64 / 20.0).position_m;
            (p.x, p.y)
        })
        .collect();
    chart.draw_series(std::iter::once(PathElement::new(path, RED.stroke_width(2))))?;
    root.present()
        .with_context(|| format!("cannot write {}", output.display()))?;
    Ok(())
}

/// gprMax's B-scan and the model's of the same scene, each less its mean trace.
fn draw_gprmax(dir: &Path, output: &Path) -> Result<()> {
    let fdtd = gprmax::read_bscan(&dir.join("ez_f32le.bin"))?;
    let model = gprmax::model_bscan();
    bscan::register_font()?;
    let root = BitMapBackend::new(output, (1600, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let (left, right) = root.split_horizontally(800);
    let positions: Vec<f64> = (0..gprmax::TRACES)
        .map(|i| gprmax::FIRST_MIDPOINT_M + i as f64 * gprmax::TRACE_SPACING_M)
        .collect();
    for (area, title, data) in [
        (&left, "gprMax (FDTD), less the mean trace", &fdtd),
        (
            &right,
            "groundenc forward model, less the mean trace",
            &model,
        ),
    ] {
        bscan::draw(
            area,
            title,
            "Tx-Rx midpoint x (m)",
            &gprmax::without_mean_trace(data),
            &positions,
            gprmax::ANTENNA.dt_ns,
        )?;
    }
    root.present()
        .with_context(|| format!("cannot write {}", output.display()))?;
    println!(
        "gprMax and the model side by side written to {}",
        output.display()
    );
    Ok(())
}
