//! `groundenc ate`, `groundenc localize` and `groundenc evaluate`: trajectories estimated
//! from recorded sequences, and their error against the truth.

use anyhow::{bail, Context, Result};
use groundenc_dataset::RadarSettings;
use groundenc_localizer::ate::{ate, read_tum, write_tum, Alignment, Ate};
use groundenc_localizer::closures::Detection;
use groundenc_localizer::evaluate::{
    duration_s, evaluate, in_split, localize, localize_frame_log, read_sequence, read_sequences,
    run_ate, truth_at, EvaluationConfig, MethodSummary, NamedSequence,
};
use groundenc_localizer::measurement::{from_frame_log, from_sequence};
use groundenc_localizer::{foxglove, LearnedModel, LocalizerConfig, Method, Run};
use groundenc_model::splits::Split;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::bscan::register_font;

/// How the estimate is aligned before comparing.
#[derive(Clone, Copy, clap::ValueEnum)]
enum AlignChoice {
    /// Rotation and translation (evo's `-a`).
    Se3,
    /// Rotation, translation and scale (evo's `-as`).
    Sim3,
    /// None.
    None,
}

/// Options of `groundenc ate`.
#[derive(clap::Args)]
pub struct AteArgs {
    /// The estimate (TUM: `t x y z qx qy qz qw`).
    estimate: PathBuf,
    /// The truth (TUM).
    truth: PathBuf,
    /// How the estimate is aligned to the truth first.
    #[arg(long, value_enum, default_value_t = AlignChoice::Se3)]
    align: AlignChoice,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Prints the ATE of one trajectory against another.
pub fn ate_command(args: &AteArgs) -> Result<()> {
    let estimate = read_tum(&args.estimate)?;
    let truth = read_tum(&args.truth)?;
    let alignment = match args.align {
        AlignChoice::Se3 => Alignment::Se3,
        AlignChoice::Sim3 => Alignment::Sim3,
        AlignChoice::None => Alignment::None,
    };
    let result = ate(&truth, &estimate, alignment)?;
    let s = result.stats;
    if args.json {
        let mut json = serde_json::to_value(s)?;
        json["scale"] = result.alignment.scale.into();
        println!("{json}");
    } else {
        println!(
            "ATE over {} poses: rmse {:.4} m, mean {:.4} m, median {:.4} m, max {:.4} m",
            s.poses, s.rmse_m, s.mean_m, s.median_m, s.max_m
        );
    }
    Ok(())
}

/// Which GPR measurements the localizer uses.
#[derive(Clone, Copy, PartialEq, clap::ValueEnum)]
pub enum MethodChoice {
    /// None: IMU and wheel only.
    Odometry,
    /// The engineered correlation model.
    Engineered,
    /// The learned model.
    #[cfg(feature = "learned")]
    Learned,
    /// The true shifts (simulated sequences only).
    Oracle,
}

impl MethodChoice {
    /// The learned model, where this build has it.
    #[cfg(feature = "learned")]
    pub const DEFAULT: MethodChoice = MethodChoice::Learned;
    /// The engineered model: this build has no learned one.
    #[cfg(not(feature = "learned"))]
    pub const DEFAULT: MethodChoice = MethodChoice::Engineered;

    /// The localizer's method (the learned one with `model`, as [`Checkpoint::load_for`]
    /// gave it).
    #[cfg_attr(
        not(feature = "learned"),
        expect(unused_variables, reason = "only the learned method takes a model")
    )]
    pub fn method(self, model: Option<&LearnedModel>) -> Method<'_> {
        match self {
            MethodChoice::Odometry => Method::Odometry,
            MethodChoice::Engineered => Method::Engineered,
            #[cfg(feature = "learned")]
            MethodChoice::Learned => Method::Learned(model.expect("loaded for the learned method")),
            MethodChoice::Oracle => Method::Oracle,
        }
    }
}

/// The learned model's checkpoint, where this build has the learned model.
#[derive(clap::Args)]
pub struct Checkpoint {
    /// The learned model's checkpoint (by default the one shipped).
    #[cfg(feature = "learned")]
    #[arg(long)]
    checkpoint: Option<PathBuf>,
}

impl Checkpoint {
    /// The learned model, loaded where `choice` needs it.
    pub fn load_for(&self, choice: MethodChoice) -> Result<Option<LearnedModel>> {
        match choice {
            #[cfg(feature = "learned")]
            MethodChoice::Learned => crate::model::load_model(self.checkpoint.as_deref()).map(Some),
            _ => Ok(None),
        }
    }

    /// The checkpoint to evaluate with; `None` in a build without the learned model.
    pub fn path(&self) -> Option<PathBuf> {
        #[cfg(feature = "learned")]
        return Some(
            self.checkpoint
                .clone()
                .unwrap_or_else(crate::model::shipped_checkpoint),
        );
        #[cfg(not(feature = "learned"))]
        None
    }
}

/// Which pairs are proposed.
#[derive(Clone, Copy, clap::ValueEnum)]
enum DetectionChoice {
    /// The localizer's own (gated by its estimate and covariance).
    Own,
    /// The truly overlapping pairs (simulated sequences only), as the paper's evaluation.
    Oracle,
}

impl DetectionChoice {
    fn config(self) -> LocalizerConfig {
        LocalizerConfig {
            detection: match self {
                DetectionChoice::Own => Detection::Own,
                DetectionChoice::Oracle => Detection::Oracle,
            },
            ..LocalizerConfig::default()
        }
    }
}

/// Options of `groundenc localize`.
#[derive(clap::Args)]
pub struct LocalizeArgs {
    /// A sequence folder (CMU-GPR layout, simulated or real), or a board's frame log (as
    /// `groundenc loopback --record` writes one).
    sequence: PathBuf,
    /// Where the GPR measurements come from.
    #[arg(long, value_enum, default_value_t = MethodChoice::DEFAULT)]
    method: MethodChoice,
    /// Which pairs are proposed.
    #[arg(long, value_enum, default_value_t = DetectionChoice::Own)]
    detection: DetectionChoice,
    #[command(flatten)]
    checkpoint: Checkpoint,
    /// The folder to write the trajectories and pictures into.
    #[arg(short, long, default_value = "target/localize")]
    output: PathBuf,
    /// Print one JSON object as the summary.
    #[arg(long)]
    json: bool,
}

/// Localizes a board's frame log: writes the estimate, prints a summary.
fn localize_frames(args: &LocalizeArgs, method: Method) -> Result<()> {
    let log = groundenc_link::FrameLog::read(&args.sequence)
        .with_context(|| format!("cannot read the frame log {}", args.sequence.display()))?;
    let units = crate::convert::recording_units(&log, &args.sequence)?;
    let name = method.name();
    let run = localize_frame_log(
        &log,
        units,
        RadarSettings::NOGGIN_500,
        method,
        &args.detection.config(),
    );
    std::fs::create_dir_all(&args.output)
        .with_context(|| format!("cannot create {}", args.output.display()))?;
    write_tum(&args.output.join("estimate.tum"), &run.poses)?;
    let mcap = args.output.join("run.mcap");
    foxglove::write_run(&mcap, from_frame_log(&log, units), &run)
        .with_context(|| format!("cannot write {}", mcap.display()))?;
    println!(
        "{}: {name}, {} messages ({} damaged frames), {} keyframes, {} loop closures; {}",
        args.sequence.display(),
        log.messages.len(),
        log.damaged.len(),
        run.poses.len(),
        run.counts.accepted,
        args.output.display()
    );
    Ok(())
}

/// Localizes one sequence (or a frame log), writes the trajectories and pictures, prints a
/// summary.
pub fn localize_command(args: &LocalizeArgs) -> Result<()> {
    let sequence = match args.sequence.is_file() {
        true => None,
        false => Some(
            read_sequence(&args.sequence)
                .with_context(|| format!("cannot read the sequence {}", args.sequence.display()))?,
        ),
    };
    let has_truth = sequence
        .as_ref()
        .is_some_and(|(s, _)| !s.sequence.ground_truth.is_empty());
    if !has_truth
        && (args.method == MethodChoice::Oracle
            || matches!(args.detection, DetectionChoice::Oracle))
    {
        bail!(
            "{} has no ground truth (a frame log, or no ts_meas.csv): the oracle needs it",
            args.sequence.display()
        );
    }
    let model = args.checkpoint.load_for(args.method)?;
    let method = args.method.method(model.as_ref());
    match sequence {
        None => localize_frames(args, method),
        Some((sequence, skipped_rows)) => {
            localize_sequence(args, &sequence, skipped_rows, has_truth, method)
        }
    }
}

/// Localizes a sequence folder: the trajectories, the pictures where there is truth, a
/// summary.
fn localize_sequence(
    args: &LocalizeArgs,
    sequence: &NamedSequence,
    skipped_rows: usize,
    has_truth: bool,
    method: Method,
) -> Result<()> {
    let name = method.name();
    let config = args.detection.config();
    let run = localize(sequence, method, &config);
    let odometry = localize(sequence, Method::Odometry, &config);
    std::fs::create_dir_all(&args.output)
        .with_context(|| format!("cannot create {}", args.output.display()))?;
    let out = |file: &str| args.output.join(file);
    write_tum(&out("estimate.tum"), &run.poses)?;
    write_tum(&out("odometry.tum"), &odometry.poses)?;
    foxglove::write_run(&out("run.mcap"), from_sequence(&sequence.sequence), &run)
        .with_context(|| format!("cannot write {}", out("run.mcap").display()))?;
    let ates = if has_truth {
        write_tum(&out("truth.tum"), &truth_at(sequence, &run.poses))?;
        let (a, o) = (run_ate(sequence, &run)?, run_ate(sequence, &odometry)?);
        register_font()?;
        draw_plan(&out("plan.png"), sequence, &run, &a, &o, name)?;
        draw_ate_over_time(&out("ate.png"), &sequence.name, &a, &o, name)?;
        Some((a, o))
    } else {
        None
    };
    let duration = duration_s(sequence);
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "sequence": sequence.name,
                "method": name,
                "keyframes": run.poses.len(),
                "skipped_rows": skipped_rows,
                "ate_rmse_m": ates.as_ref().map(|(a, _)| a.stats.rmse_m),
                "odometry_ate_rmse_m": ates.as_ref().map(|(_, o)| o.stats.rmse_m),
                "counts": run.counts,
                "replay_s": run.total_s,
                "duration_s": duration,
                "output": args.output.display().to_string(),
            })
        );
    } else {
        let ate_text = ates.as_ref().map_or_else(
            || "no ground truth".to_owned(),
            |(a, o)| {
                format!(
                    "ATE {:.3} m (odometry {:.3} m)",
                    a.stats.rmse_m, o.stats.rmse_m
                )
            },
        );
        let left_out = match skipped_rows {
            0 => String::new(),
            n => format!(" ({n} bad rows left out)"),
        };
        println!(
            "{}{left_out}: {name}, {} keyframes, {} loop closures ({} proposed, {} false), \
             {ate_text}, {:.2} s for {:.0} s of data; {}",
            sequence.name,
            run.poses.len(),
            run.counts.accepted,
            run.counts.proposed,
            run.counts.accepted_false_matches,
            run.total_s,
            duration,
            args.output.display()
        );
    }
    Ok(())
}

/// Options of `groundenc evaluate`.
#[derive(clap::Args)]
pub struct EvaluateArgs {
    /// A folder of sequence folders (as `groundenc simulate suite` writes).
    suite: PathBuf,
    /// Which pairs are proposed.
    #[arg(long, value_enum, default_value_t = DetectionChoice::Own)]
    detection: DetectionChoice,
    #[command(flatten)]
    checkpoint: Checkpoint,
    /// Sequences localized at once (default: the cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Only the sequences of this split of the learned model's (host/model/splits.toml;
    /// training is the suite's sequences it does not name).
    #[arg(long, value_enum)]
    split: Option<SplitChoice>,
    /// The learned model's overlap gate inside a search window, 0..=1 (default: the
    /// localizer's, 0.30); own detection only, as oracle pairs search every shift.
    #[arg(long)]
    learned_min_overlap_windowed: Option<f64>,
}

/// A split of the learned model's sequences that a suite holds.
#[derive(Clone, Copy, clap::ValueEnum)]
enum SplitChoice {
    /// Learned from.
    Training,
    /// Chosen on.
    Validation,
}

impl From<SplitChoice> for Split {
    fn from(choice: SplitChoice) -> Self {
        match choice {
            SplitChoice::Training => Split::Training,
            SplitChoice::Validation => Split::Validation,
        }
    }
}

/// Runs every method on every sequence of a folder and prints the ATE table.
pub fn evaluate_command(args: &EvaluateArgs) -> Result<()> {
    let sequences = read_sequences(&args.suite)
        .with_context(|| format!("cannot read the sequences in {}", args.suite.display()))?;
    if sequences.is_empty() {
        bail!("{} holds no sequence folder", args.suite.display());
    }
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let mut localizer = args.detection.config();
    if let Some(gate) = args.learned_min_overlap_windowed {
        if !(0.0..=1.0).contains(&gate) {
            bail!("--learned-min-overlap-windowed must be within 0..=1, not {gate}");
        }
        if matches!(args.detection, DetectionChoice::Oracle) {
            bail!("--learned-min-overlap-windowed gates own detection's windowed searches; oracle pairs search every shift");
        }
        localizer.closures.learned_min_overlap_windowed = gate;
    }
    let config = EvaluationConfig {
        localizer,
        checkpoint: args.checkpoint.path(),
        jobs,
        split: args.split.map(Split::from),
    };
    let count = in_split(&sequences, config.split).len();
    let bar = indicatif::ProgressBar::new(count as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "localizing {bar:40} {pos}/{len} sequences, {msg} {elapsed} ({eta} left)",
        )?,
    );
    let evaluation = evaluate(&sequences, &config, &|name| {
        bar.inc(1);
        bar.set_message(name.to_owned());
    })?;
    bar.finish_and_clear();
    if args.json {
        println!("{}", serde_json::to_string(&evaluation)?);
        return Ok(());
    }
    println!(
        "ATE RMSE (m), {} detection: {} proposed, {} accepted, {} false matches accepted",
        evaluation.detection,
        evaluation.proposed,
        evaluation.accepted,
        evaluation.accepted_false_matches
    );
    let methods = evaluation.methods_run();
    let print_row = |name: &str, cells: Vec<String>| {
        let cells: String = cells.iter().map(|c| format!(" {c:>10}")).collect();
        println!("  {name:<28}{cells}");
    };
    let metres = |v: Option<f64>| v.map_or("—".to_owned(), |x| format!("{x:.3}"));
    print_row("", methods.iter().map(|m| m.to_string()).collect());
    for s in &evaluation.sequences {
        print_row(
            &s.name,
            methods
                .iter()
                .map(|m| metres(s.methods[*m].ate_rmse_m))
                .collect(),
        );
    }
    let groups = evaluation
        .environments
        .iter()
        .map(|(n, g)| (n.clone(), g))
        .chain([
            ("combined".to_owned(), &evaluation.combined),
            ("held out".to_owned(), &evaluation.held_out),
            ("revisiting".to_owned(), &evaluation.revisiting),
        ]);
    for (name, g) in groups.filter(|(_, g)| g.sequences > 0) {
        print_row(
            &format!("{name} ({})", g.sequences),
            methods
                .iter()
                .map(|m| metres(g.methods[*m]["ate_rmse_m"].as_f64()))
                .collect(),
        );
    }
    println!(
        "loop closures, every sequence: proposed / refused by the model / off the prediction / accepted / \
         inconsistent / unsupported / false matches accepted; of the accepted: within 5 cm, \
         RMS error, within 1 σ / 2 σ; ATE against engineered: better / equal / worse"
    );
    let share = |v: Option<f64>| v.map_or("—".to_owned(), |x| format!("{:.0} %", 100.0 * x));
    for (name, m) in &evaluation.methods {
        let q = &m.closures;
        let [better, equal, worse] = m.against_engineered;
        // The engineered model against itself says nothing.
        let against = if name == Method::Engineered.name() {
            "—".to_owned()
        } else {
            format!("{better} / {equal} / {worse}")
        };
        println!(
            "  {name:<10} {} / {} / {} / {} / {} / {} / {}; {}, {}, {} / {}; {against}",
            m.proposed,
            m.refused_by_model,
            m.off_prediction,
            m.accepted,
            m.inconsistent,
            m.unsupported,
            m.accepted_false_matches,
            share(q.within_5cm),
            q.rmse_m
                .map_or("—".to_owned(), |x| format!("{:.1} cm", 100.0 * x)),
            share(q.within_1_sigma),
            share(q.within_2_sigma),
        );
    }
    print_predictions(&evaluation.methods);
    Ok(())
}

/// How far the truth of each method's proposed revisits lay from its estimate's
/// along-track prediction: what the search window and the shift gate rest on.
fn print_predictions(methods: &BTreeMap<String, MethodSummary>) {
    // With the true pairs given nothing is predicted.
    if methods.values().all(|m| m.prediction.revisits == 0) {
        return;
    }
    println!(
        "the proposed revisits' true shifts against the estimate's prediction, in its sigmas: \
         revisits; |z| median / 90th percentile; beyond 1σ / 2σ / 3σ (a Gaussian: 0.67 / 1.64; \
         32 % / 4.6 % / 0.3 %)"
    );
    let number = |v: Option<f64>| v.map_or("—".to_owned(), |x| format!("{x:.2}"));
    let percent = |v: Option<f64>| v.map_or("—".to_owned(), |x| format!("{:.1} %", 100.0 * x));
    for (name, m) in methods {
        let p = &m.prediction;
        println!(
            "  {name:<10} {}; {} / {}; {} / {} / {}",
            p.revisits,
            number(p.median_abs_z),
            number(p.p90_abs_z),
            percent(p.beyond_1_sigma),
            percent(p.beyond_2_sigma),
            percent(p.beyond_3_sigma),
        );
    }
}

/// The plan view: truth, odometry and the estimate (aligned to the truth), loop closures
/// drawn as links between the poses they join.
fn draw_plan(
    path: &Path,
    sequence: &NamedSequence,
    run: &Run,
    estimate: &Ate,
    odometry: &Ate,
    method: &str,
) -> Result<()> {
    let truth: Vec<(f64, f64)> = estimate.matched.iter().map(|m| (m.2.x, m.2.y)).collect();
    let est: Vec<(f64, f64)> = estimate.matched.iter().map(|m| (m.1.x, m.1.y)).collect();
    let odo: Vec<(f64, f64)> = odometry.matched.iter().map(|m| (m.1.x, m.1.y)).collect();
    let all: Vec<&(f64, f64)> = truth.iter().chain(&est).chain(&odo).collect();
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &&(x, y) in &all {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    let pad = 0.05 * (x1 - x0).max(y1 - y0).max(1.0);
    let root = BitMapBackend::new(path, (900, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "{}: {method} {:.3} m, odometry {:.3} m ATE",
                sequence.name, estimate.stats.rmse_m, odometry.stats.rmse_m
            ),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(x0 - pad..x1 + pad, y0 - pad..y1 + pad)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .draw()?;
    // Loop closures: the estimate's poses at both ends (matched by time).
    let at_time = |t: f64| {
        estimate
            .matched
            .iter()
            .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))
            .map(|m| (m.1.x, m.1.y))
    };
    for c in run
        .closures
        .iter()
        .filter(|c| c.status == groundenc_localizer::ClosureStatus::Accepted)
    {
        let ends = c
            .keyframes
            .map(|k| run.poses.get(k).and_then(|p| at_time(p.time_s)));
        if let [Some(a), Some(b)] = ends {
            let colour = if c.false_match == Some(true) {
                RED.to_rgba()
            } else {
                MAGENTA.mix(0.6)
            };
            chart.draw_series(std::iter::once(PathElement::new(
                vec![a, b],
                colour.stroke_width(2),
            )))?;
        }
    }
    let lines = [
        (&truth, BLACK.to_rgba(), "truth (total station)"),
        (&odo, ODOMETRY_COLOUR.to_rgba(), "odometry (IMU + wheel)"),
        (&est, BLUE.to_rgba(), method),
    ];
    draw_lines(&mut chart, &lines)?;
    root.present()
        .with_context(|| format!("cannot write {}", path.display()))
}

/// The colour odometry is drawn in.
const ODOMETRY_COLOUR: RGBColor = RGBColor(230, 140, 0);

/// A line to draw: its points, colour and legend label.
type Line<'a> = (&'a Vec<(f64, f64)>, RGBAColor, &'a str);

/// Draws each `(points, colour, label)` as a line with a legend entry, and the legend.
fn draw_lines<'a>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    lines: &[Line<'_>],
) -> Result<()> {
    for &(points, colour, label) in lines {
        chart
            .draw_series(std::iter::once(PathElement::new(
                points.clone(),
                colour.stroke_width(2),
            )))?
            .label(label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// The position error over time of the estimate and of odometry.
fn draw_ate_over_time(
    path: &Path,
    name: &str,
    estimate: &Ate,
    odometry: &Ate,
    method: &str,
) -> Result<()> {
    let series = |a: &Ate| -> Vec<(f64, f64)> { a.matched.iter().map(|m| (m.0, m.3)).collect() };
    let (e, o) = (series(estimate), series(odometry));
    let t1 = e.iter().chain(&o).map(|p| p.0).fold(1.0, f64::max);
    let y1 = e.iter().chain(&o).map(|p| p.1).fold(0.01, f64::max) * 1.1;
    let root = BitMapBackend::new(path, (900, 400)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{name}: position error over time"),
            ("sans-serif", 20),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..t1, 0.0..y1)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("error (m)")
        .draw()?;
    let lines = [
        (&o, ODOMETRY_COLOUR.to_rgba(), "odometry"),
        (&e, BLUE.to_rgba(), method),
    ];
    draw_lines(&mut chart, &lines)?;
    root.present()
        .with_context(|| format!("cannot write {}", path.display()))
}
