//! `groundenc train` and `groundenc eval-model`: the learned GPR sensor model on the
//! simulated suite (built with the `learned` feature only).

use anyhow::{bail, Context, Result};
use groundenc_model::dataset::{NamedSequence, PairSet};
use groundenc_model::evaluation::{
    score, table, Errors, Scored, BOOTSTRAP_RESAMPLES, ENGINEERED_WINDOW, LINEAR,
};
use groundenc_model::fdtd::{fdtd_submaps, FdtdLine};
use groundenc_model::model::{Augmentation, Model, Progress, TrainConfig};
use groundenc_model::splits::{extra_drives, simulated, splits, Split};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The checkpoint that ships with the repository.
pub fn shipped_checkpoint() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../model/checkpoints/corr-feat.safetensors")
}

/// The learned model from `checkpoint` (by default the shipped one), on the CPU.
pub fn load_model(checkpoint: Option<&Path>) -> Result<Model> {
    let path = checkpoint.map_or_else(shipped_checkpoint, Path::to_owned);
    Model::load(&path, tch::Device::Cpu).with_context(|| {
        format!(
            "cannot load the learned model {} (train one with `groundenc train`)",
            path.display()
        )
    })
}

/// Where the data come from.
#[derive(clap::Args)]
pub struct DataArgs {
    /// A folder of sequences (as `groundenc simulate suite` writes); by default the suite
    /// is simulated in memory, which gives the same sequences.
    #[arg(long)]
    suite: Option<PathBuf>,
}

/// Which device libtorch runs on.
#[derive(Clone, Copy, clap::ValueEnum)]
enum DeviceChoice {
    /// CUDA when a GPU and the CUDA libraries are there, else the CPU.
    Auto,
    /// The CPU.
    Cpu,
    /// The first GPU (an error without one).
    Cuda,
}

impl DeviceChoice {
    fn device(self) -> Result<tch::Device> {
        Ok(match self {
            DeviceChoice::Auto => tch::Device::cuda_if_available(),
            DeviceChoice::Cpu => tch::Device::Cpu,
            DeviceChoice::Cuda if tch::Cuda::is_available() => tch::Device::Cuda(0),
            DeviceChoice::Cuda => bail!("--device cuda, but libtorch sees no CUDA device"),
        })
    }
}

/// Options of `groundenc train`.
#[derive(clap::Args)]
pub struct TrainArgs {
    #[command(flatten)]
    data: DataArgs,
    /// The checkpoint to write (safetensors), after every epoch.
    #[arg(short, long, default_value = "target/model/corr-feat.safetensors")]
    output: PathBuf,
    /// Go on from the checkpoint at `--output` (its epochs count).
    #[arg(long)]
    resume: bool,
    /// Seed of the weights, the shuffling and the crops.
    #[arg(long, default_value_t = TrainConfig::default().seed)]
    seed: u64,
    /// Autoencoder epochs.
    #[arg(long, default_value_t = TrainConfig::default().epochs)]
    epochs: usize,
    /// Then epochs of the encoder on the revisits' cost curves (without augmentation it
    /// learns the training ground by heart).
    #[arg(long, default_value_t = TrainConfig::default().correlation_epochs)]
    correlation_epochs: usize,
    /// Extra simulated drives over new ground per training sequence of the suite (the
    /// suite simulated or read from `--suite`).
    #[arg(long, default_value_t = 3)]
    extra_drives: usize,
    /// White noise (standard deviation, in the inputs' z-scored units) added to the
    /// autoencoder's inputs, which it learns to reconstruct clean (0: none).
    #[arg(long, default_value_t = TrainConfig::default().input_noise, value_parser = non_negative)]
    input_noise: f64,
    /// How the training views are warped, drawn anew each epoch: `days` as another day on
    /// site might record the ground (time zero, moisture stretching the time axis, the
    /// depth gain's slope), or `none`.
    #[arg(long, value_enum, default_value_t = AugmentationChoice::of(TrainConfig::default().augmentation))]
    augmentation: AugmentationChoice,
    /// The share of the calibration pairs the gates accept that must be revisits
    /// registered within 5 cm: sets the overlap classifier's operating point.
    #[arg(long, default_value_t = TrainConfig::default().target_precision, value_parser = share)]
    target_precision: f64,
    /// Where libtorch runs.
    #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
    device: DeviceChoice,
}

/// How `train` warps its training views.
#[derive(Clone, Copy, PartialEq, clap::ValueEnum)]
enum AugmentationChoice {
    /// As another day on site ([`Augmentation::DAYS`]).
    Days,
    /// Not at all.
    None,
}

impl AugmentationChoice {
    /// The warps' reach.
    fn reach(self) -> Augmentation {
        match self {
            Self::Days => Augmentation::DAYS,
            Self::None => Augmentation::NONE,
        }
    }

    /// The choice that reaches as far as `augmentation` (`days` for any reach but none).
    fn of(augmentation: Augmentation) -> Self {
        if augmentation == Augmentation::NONE {
            Self::None
        } else {
            Self::Days
        }
    }
}

/// Which split `eval-model` reports on.
#[derive(Clone, Copy, PartialEq, clap::ValueEnum)]
enum SplitChoice {
    /// The test sequences of `host/model/splits.toml` (simulated in memory): new ground
    /// that no choice looked at.
    Test,
    /// The suite's validation sequences, on which every choice was made.
    Validation,
}

/// Options of `groundenc eval-model`.
#[derive(clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    data: DataArgs,
    /// The split to report on.
    #[arg(long, value_enum, default_value_t = SplitChoice::Test)]
    split: SplitChoice,
    /// Every sequence folder in DIR as unseen test data (simulated with any seeds, or real
    /// CMU-GPR folders, their site from `metadata.json` or the folder's first word).
    #[arg(long, conflicts_with = "split")]
    test_dir: Option<PathBuf>,
    /// The site of every `--test-dir` sequence (garage, basement, factory), whatever its
    /// metadata or name says: for real folders that name none.
    #[arg(long, requires = "test_dir", value_parser = site)]
    environment: Option<String>,
    /// The folder of gprMax's slab-80 run (`shared/data/gprmax/slab-80`; its geometry is
    /// that run's): its line cut into revisits and negatives, judged as unseen test data,
    /// pair by pair.
    #[arg(long, conflicts_with_all = ["split", "test_dir"])]
    fdtd: Option<PathBuf>,
    /// The learned model's checkpoint (by default the one shipped).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
}

/// A number that must be finite and at least 0.
fn non_negative(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v >= 0.0 && v.is_finite() => Ok(v),
        _ => Err(format!("{text}: expected a finite number, at least 0")),
    }
}

/// A share, within 0..=1.
fn share(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        _ => Err(format!("{text}: expected a share within 0..=1")),
    }
}

/// A site's name, checked.
fn site(name: &str) -> Result<String, String> {
    groundenc_sim::scene::Environment::from_name(name)
        .map(|e| e.name().to_owned())
        .ok_or_else(|| format!("no site called {name}: garage, basement or factory"))
}

/// The suite's sequences, read or simulated.
pub fn sequences(args: &DataArgs) -> Result<Vec<NamedSequence>> {
    match &args.suite {
        Some(dir) => {
            let out = NamedSequence::read_all(dir)?;
            if out.is_empty() {
                bail!("{} holds no sequence folder", dir.display());
            }
            Ok(out)
        }
        None => Ok(groundenc_model::splits::suite()),
    }
}

/// What `train` learns from and calibrates on: the suite, `extra` drives per training
/// sequence, and the calibration split.
fn mine(args: &DataArgs, extra: usize) -> Result<PairSet> {
    let mut sequences = sequences(args)?;
    sequences.extend(extra_drives(extra));
    sequences.extend(simulated(Split::Calibration));
    let set = PairSet::mine(&sequences)?;
    log_pairs(&set);
    Ok(set)
}

fn log_pairs(set: &PairSet) {
    let count = |s| set.split(s).count();
    tracing::info!(
        "{} submaps from {} sequences; {} training, {} validation, {} calibration and {} test pairs",
        set.submaps.len(),
        set.splits.len(),
        count(Split::Training),
        count(Split::Validation),
        count(Split::Calibration),
        count(Split::Test)
    );
}

/// The suite (for the training split's zeroth baseline) and the sequences `args` judges,
/// mined together; and the split to report on.
fn evaluation_set(args: &EvalArgs) -> Result<(PairSet, Split)> {
    let suite = sequences(&args.data)?;
    let (tests, split) = match (&args.test_dir, args.split) {
        (Some(dir), _) => {
            let mut read = NamedSequence::read_all(dir)
                .with_context(|| format!("cannot read the test sequences in {}", dir.display()))?;
            if read.is_empty() {
                bail!("{} holds no sequence folder to test on", dir.display());
            }
            // Named apart from the suite's, whatever their folders are called, and on
            // ground of their own: a copy of a suite drive pairs with nothing of the suite.
            for s in &mut read {
                s.name = format!("test-dir/{}", s.name);
                s.ground = format!("test-dir/{}", s.ground);
                if let Some(site) = &args.environment {
                    s.environment.clone_from(site);
                }
            }
            (read, Split::Test)
        }
        // The FDTD line is the whole test set then; it joins after mining.
        (None, _) if args.fdtd.is_some() => (Vec::new(), Split::Test),
        (None, SplitChoice::Test) => (simulated(Split::Test), Split::Test),
        (None, SplitChoice::Validation) => (simulated(Split::Validation), Split::Validation),
    };
    let mut all: Vec<(Split, &NamedSequence)> =
        suite.iter().map(|s| (splits().of(&s.name), s)).collect();
    all.extend(tests.iter().map(|s| (split, s)));
    let mut set = PairSet::mine_as(&all)?;
    if let Some(dir) = &args.fdtd {
        set = with_fdtd_line(set, dir)?;
    }
    log_pairs(&set);
    if !set.split(split).any(|p| p.overlap) {
        bail!("no revisit to judge the model on in the {split:?} sequences");
    }
    Ok((set, split))
}

/// `set` with the revisits of the FDTD line in `dir` added, as test data.
fn with_fdtd_line(set: PairSet, dir: &Path) -> Result<PairSet> {
    let line = FdtdLine::slab_80(dir)
        .with_context(|| format!("cannot read the gprMax run in {}", dir.display()))?;
    let folder = dir.canonicalize().unwrap_or_else(|_| dir.to_owned());
    let name = format!(
        "fdtd/{}",
        folder.file_name().unwrap_or_default().to_string_lossy()
    );
    let lines = fdtd_submaps(&line, &name)?;
    let (mut submaps, mut splits) = (set.submaps, set.splits);
    for submap in &lines {
        splits.insert(submap.sequence.clone(), Split::Test);
    }
    submaps.extend(lines);
    Ok(PairSet::from_submaps(submaps, splits))
}

/// Trains the model and writes its checkpoint.
pub fn train(args: &TrainArgs) -> Result<()> {
    let set = mine(&args.data, args.extra_drives)?;
    let device = args.device.device()?;
    let mut model = if args.resume {
        Model::load(&args.output, device)
            .with_context(|| format!("cannot resume from {}", args.output.display()))?
    } else {
        Model::new(device, args.seed)
    };
    if let Some(dir) = args.output.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let config = TrainConfig {
        seed: args.seed,
        epochs: args.epochs,
        correlation_epochs: args.correlation_epochs,
        input_noise: args.input_noise,
        augmentation: args.augmentation.reach(),
        target_precision: args.target_precision,
        ..TrainConfig::default()
    };
    let total = config.epochs + config.correlation_epochs;
    let bar = indicatif::ProgressBar::new(total as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "training {bar:40} epoch {pos}/{len}, {msg}, {eta} left",
        )?,
    );
    bar.set_position(model.calibration.epochs_done as u64);
    let started = Instant::now();
    model.train(&set, &config, Some(&args.output), |p| match p {
        Progress::Epoch { done, loss, .. } => {
            bar.set_position(done as u64);
            let stage = if done <= config.epochs {
                "autoencoder L1"
            } else {
                "correlation cross-entropy"
            };
            bar.set_message(format!("{stage} {loss:.4}"));
        }
        Progress::Stage(stage) => {
            bar.finish_and_clear();
            tracing::info!("{stage}");
        }
    })?;
    let size = std::fs::metadata(&args.output)
        .map(|m| m.len())
        .unwrap_or(0);
    println!(
        "trained in {:.0} s on {:?}: {} parameters, checkpoint {} ({:.0} KiB)",
        started.elapsed().as_secs_f64(),
        device,
        model.parameters(),
        args.output.display(),
        size as f64 / 1024.0
    );
    Ok(())
}

/// One scored pair: its truth, the learned model's shift, sigma and gates, the baseline's.
fn pair_json(s: &Scored) -> serde_json::Value {
    serde_json::json!({
        "overlap": s.pair.overlap,
        "reversed": s.pair.reversed,
        "shift_m": s.pair.shift_m,
        "linear_m": s.predictions[LINEAR],
        "sigma_m": s.sigma_m,
        "accepted": s.accepted,
        "engineered_window_m": s.predictions[ENGINEERED_WINDOW],
    })
}

/// Every scored pair, one line each.
fn print_pairs(scored: &[Scored]) {
    println!("pairs (true shift; learned linear ± sigma and its gates; engineered 4–20), m:");
    let m = |v: Option<f64>| v.map_or("—".to_owned(), |v| format!("{v:+.3}"));
    for s in scored {
        let kind = match (s.pair.overlap, s.pair.reversed) {
            (false, _) => "negative",
            (true, false) => "revisit",
            (true, true) => "reversed",
        };
        println!(
            "  {kind:<9} {:+.3}  {} ± {:.3} {:<9} {}",
            s.pair.shift_m,
            m(s.predictions[LINEAR]),
            s.sigma_m,
            if s.accepted { "accepted" } else { "rejected" },
            m(s.predictions[ENGINEERED_WINDOW]),
        );
    }
}

/// The validation table.
pub fn eval(args: &EvalArgs) -> Result<()> {
    let (set, split) = evaluation_set(args)?;
    let model = load_model(args.checkpoint.as_deref())?;
    let scored = score(&model, &set, split);
    let table = table(&set, &scored, split);
    if args.json {
        let mut json = serde_json::to_value(&table)?;
        if args.fdtd.is_some() {
            json["pairs"] = scored.iter().map(pair_json).collect();
        }
        let path = args.checkpoint.clone().unwrap_or_else(shipped_checkpoint);
        json["model"] = path.display().to_string().into();
        let judged: Vec<&String> = set
            .splits
            .iter()
            .filter(|(_, s)| **s == split)
            .map(|(name, _)| name)
            .collect();
        json["sequences"] = serde_json::json!(judged);
        println!("{json}");
        return Ok(());
    }
    println!("{} ({:?} split)", table.metric, split);
    if args.fdtd.is_some() {
        print_pairs(&scored);
    }
    let show = |v: Option<f64>| v.map_or("—".to_string(), |v| format!("{v:.2}"));
    let rows = || {
        table
            .environments
            .iter()
            .map(|(name, row)| (name.as_str(), row))
            .chain([("combined", &table.combined)])
            .chain((table.across_days.revisits > 0).then_some(("across days", &table.across_days)))
    };
    let line = |name: &str, e: &Errors, pairs: String| {
        println!(
            "  {name:<11} {:>10} {:>10} {:>10} {:>10} {:>10} {pairs:>9}",
            show(e.engineered),
            show(e.engineered_window),
            show(e.zeroth),
            show(e.linear),
            show(e.nonlinear),
        )
    };
    for (title, all) in [
        ("on the revisits the gates accept", false),
        ("on every revisit", true),
    ] {
        println!("{title}:");
        println!(
            "  {:<11} {:>10} {:>10} {:>10} {:>10} {:>10} {:>9}",
            "", "engineered", "eng. 4–20", "zeroth", "linear", "nonlinear", "pairs"
        );
        for (name, row) in rows() {
            if all {
                line(name, &row.rmse_all_cm, row.revisits.to_string());
            } else {
                let pairs = format!("{}/{}", row.accepted, row.revisits);
                line(name, &row.rmse_accepted_cm, pairs);
            }
        }
    }
    println!(
        "what the gates let through (linear head): coverage, precision within 5 cm, errors \
         within 1 σ / 2 σ, false accepts / negatives:"
    );
    let share = |v: Option<f64>| v.map_or("—".to_owned(), |x| format!("{:.0} %", 100.0 * x));
    for (name, row) in rows() {
        println!(
            "  {name:<11} {:>6} {:>6} {:>6} / {:<6} {} / {}",
            share(row.coverage),
            share(row.precision_5cm),
            share(row.within_1sigma),
            share(row.within_2sigma),
            row.false_accepts,
            row.negatives
        );
    }
    println!(
        "95 % intervals, resampling sequences ({BOOTSTRAP_RESAMPLES} draws): linear over every \
         revisit, cm; linear and engineered 4–20 over the accepted, cm; coverage; precision:"
    );
    let cm =
        |v: Option<[f64; 2]>| v.map_or("—".to_owned(), |[lo, hi]| format!("{lo:.2}–{hi:.2}"));
    let pc = |v: Option<[f64; 2]>| {
        v.map_or("—".to_owned(), |[lo, hi]| {
            format!("{:.0}–{:.0} %", 100.0 * lo, 100.0 * hi)
        })
    };
    for (name, row) in rows() {
        let i = &row.intervals_95;
        println!(
            "  {name:<11} {:>13} {:>13} {:>13} {:>10} {:>10}",
            cm(i.rmse_all_linear_cm),
            cm(i.rmse_accepted_linear_cm),
            cm(i.rmse_accepted_engineered_window_cm),
            pc(i.coverage),
            pc(i.precision_5cm),
        );
    }
    Ok(())
}
