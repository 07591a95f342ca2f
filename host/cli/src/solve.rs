//! `groundenc solve FILE.g2o`: a pose graph solved in batch or incrementally (iSAM2, one
//! pose per update), GTSAM's conventions.

use anyhow::{Context, Result};
use groundenc_localizer::evaluate::Latency;
use groundenc_smoother::g2o::G2oProblem;
use groundenc_smoother::isam2::{Isam2, Isam2Params, RelinearizationThresholds};
use groundenc_smoother::optimizers::{optimize, Method, StoppingRule};
use groundenc_smoother::FactorGraph;
use std::path::PathBuf;
use std::time::Instant;

/// Options of `groundenc solve`.
#[derive(clap::Args)]
pub struct Args {
    /// The g2o file (VERTEX_SE2/EDGE_SE2 or VERTEX_SE3:QUAT/EDGE_SE3:QUAT).
    file: PathBuf,
    /// Batch method.
    #[arg(long, value_enum, default_value_t = Optimizer::Gn)]
    optimizer: Optimizer,
    /// Write the optimised graph here (g2o).
    #[arg(long)]
    output: Option<PathBuf>,
    /// Print one JSON object instead of the report.
    #[arg(long)]
    json: bool,
    /// Solve incrementally with iSAM2, one pose per update (the protocol of
    /// `gtsam_posegraph.py`): each new pose starts at the previous pose's estimate composed
    /// with the odometry edge.
    #[arg(long)]
    incremental: bool,
    /// iSAM2: relinearise every this many updates.
    #[arg(long, default_value_t = 10)]
    relinearize_skip: usize,
    /// iSAM2: relinearise variables whose step exceeds this (every variable type).
    #[arg(long, default_value_t = 0.1)]
    relinearize_threshold: f64,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Optimizer {
    /// Gauss-Newton.
    Gn,
    /// Levenberg-Marquardt.
    Lm,
}

/// CPU seconds of this thread (wall time would count the other core's work too).
fn thread_cpu_s() -> f64 {
    cpu_time::ThreadTime::now().as_duration().as_secs_f64()
}

/// What a solve produced, for the report.
struct Outcome {
    values: groundenc_smoother::Values,
    initial_error: f64,
    final_error: f64,
    fields: serde_json::Value,
}

/// Runs the optimisation and prints the figures.
pub fn run(args: &Args) -> Result<()> {
    let problem = G2oProblem::read(&args.file)?;
    let graph = problem.factor_graph(true)?;
    // One thread, so that the CPU time measured is all the work done.
    faer::set_global_parallelism(faer::Par::Seq);
    let outcome = if args.incremental {
        incremental(args, &problem, &graph)?
    } else {
        batch(args, &problem, &graph)?
    };
    if let Some(out) = &args.output {
        let mut file = std::io::BufWriter::new(
            std::fs::File::create(out)
                .with_context(|| format!("cannot create {}", out.display()))?,
        );
        problem
            .write(&outcome.values, &mut file)
            .with_context(|| format!("cannot write {}", out.display()))?;
    }
    let mut json = serde_json::json!({
        "file": args.file.display().to_string(),
        "poses": problem.values.len(),
        "factors": graph.len(),
        "initial_error": outcome.initial_error,
        "final_error": outcome.final_error,
    });
    if let (Some(all), Some(more)) = (json.as_object_mut(), outcome.fields.as_object()) {
        all.extend(more.clone());
    }
    if args.json {
        println!("{json}");
    } else {
        println!(
            "{}: {} poses, {} factors; error {:.6} → {:.6}",
            args.file.display(),
            problem.values.len(),
            graph.len(),
            outcome.initial_error,
            outcome.final_error,
        );
        for (name, value) in outcome.fields.as_object().into_iter().flatten() {
            println!("  {name}: {value}");
        }
    }
    Ok(())
}

/// Gauss-Newton or Levenberg-Marquardt from the file's values.
fn batch(args: &Args, problem: &G2oProblem, graph: &FactorGraph) -> Result<Outcome> {
    let method = match args.optimizer {
        Optimizer::Gn => Method::GaussNewton,
        Optimizer::Lm => Method::levenberg_marquardt(),
    };
    let (wall, cpu) = (Instant::now(), thread_cpu_s());
    let solution = optimize(graph, &problem.values, method, StoppingRule::default())
        .with_context(|| format!("cannot solve {}", args.file.display()))?;
    let (solve_cpu_s, solve_wall_s) = (thread_cpu_s() - cpu, wall.elapsed().as_secs_f64());
    Ok(Outcome {
        values: solution.values,
        initial_error: solution.initial_error,
        final_error: solution.final_error,
        fields: serde_json::json!({
            "iterations": solution.iterations,
            "solve_cpu_s": solve_cpu_s,
            "solve_wall_s": solve_wall_s,
        }),
    })
}

/// iSAM2, one pose per update; each update's CPU time is measured.
fn incremental(args: &Args, problem: &G2oProblem, graph: &FactorGraph) -> Result<Outcome> {
    if args.relinearize_threshold.is_nan() || args.relinearize_threshold < 0.0 {
        anyhow::bail!(
            "--relinearize-threshold {} must be a number ≥ 0",
            args.relinearize_threshold
        );
    }
    let steps = problem.incremental_steps()?;
    let progress = indicatif::ProgressBar::new(steps.len() as u64).with_style(
        indicatif::ProgressStyle::with_template("{msg} {bar:40} {pos}/{len} poses, {eta} left")?,
    );
    progress.set_message("iSAM2");
    if args.json {
        progress.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut isam = Isam2::new(Isam2Params {
        relinearize_threshold: RelinearizationThresholds::all(args.relinearize_threshold),
        relinearize_skip: args.relinearize_skip,
        ..Isam2Params::default()
    });
    let mut update_s = Vec::with_capacity(steps.len());
    // The previous pose's estimate, which each new pose starts from: untimed in the
    // protocol, as GTSAM's, but it carries the lazy back-substitution, so it is summed
    // apart.
    let mut estimate_s = 0.0;
    let wall = Instant::now();
    for step in steps {
        let mut values = groundenc_smoother::Values::new();
        let cpu = thread_cpu_s();
        values.insert_dyn(step.key, step.initial_value(|k| isam.estimate_dyn(k)));
        estimate_s += thread_cpu_s() - cpu;
        let key = step.key;
        let cpu = thread_cpu_s();
        isam.update(step.factors, values)
            .with_context(|| format!("{}: update adding pose {key}", args.file.display()))?;
        update_s.push(thread_cpu_s() - cpu);
        progress.inc(1);
    }
    progress.finish_and_clear();
    let solve_wall_s = wall.elapsed().as_secs_f64();
    let last_update_error = graph.error(&isam.calculate_estimate())?;
    // Then relinearise everything until the error settles (GTSAM's stopping rule), which
    // takes the estimate from iSAM2's thresholds to the batch optimum.
    let stop = StoppingRule::default();
    let (cpu, mut error, mut finish_updates) = (thread_cpu_s(), last_update_error, 0);
    while finish_updates < stop.max_iterations {
        isam.relinearize_all()
            .with_context(|| format!("{}: relinearising", args.file.display()))?;
        finish_updates += 1;
        let next = graph.error(&isam.calculate_estimate())?;
        let done = stop.converged(error, next);
        error = next;
        if done {
            break;
        }
    }
    let finish_cpu_s = thread_cpu_s() - cpu;
    let latency = Latency::of(&update_s);
    Ok(Outcome {
        values: isam.calculate_estimate(),
        initial_error: graph.error(&problem.values)?,
        final_error: error,
        fields: serde_json::json!({
            "solve_cpu_s": update_s.iter().sum::<f64>(),
            "estimate_cpu_s": estimate_s,
            "solve_wall_s": solve_wall_s,
            "update_ms_median": latency.map(|l| l.median_ms),
            "update_ms_p99": latency.map(|l| l.p99_ms),
            "update_ms_max": latency.map(|l| l.max_ms),
            "last_update_error": last_update_error,
            "finish_updates": finish_updates,
            "finish_cpu_s": finish_cpu_s,
            "cliques": isam.clique_count(),
        }),
    })
}
