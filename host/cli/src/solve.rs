//! `groundenc solve FILE.g2o`: batch optimisation of a pose graph, GTSAM's conventions.

use anyhow::{Context, Result};
use groundenc_smoother::g2o::G2oProblem;
use groundenc_smoother::optimizers::{optimize, Method, StoppingRule};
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

/// Runs the optimisation and prints the figures.
pub fn run(args: &Args) -> Result<()> {
    let problem = G2oProblem::read(&args.file)?;
    let graph = problem.factor_graph(true);
    let method = match args.optimizer {
        Optimizer::Gn => Method::GaussNewton,
        Optimizer::Lm => Method::levenberg_marquardt(),
    };
    // One thread, so that the CPU time measured is all the work done.
    faer::set_global_parallelism(faer::Par::Seq);
    let (wall, cpu) = (Instant::now(), thread_cpu_s());
    let solution = optimize(&graph, &problem.values, method, StoppingRule::default())
        .with_context(|| format!("cannot solve {}", args.file.display()))?;
    let (solve_cpu_s, solve_wall_s) = (thread_cpu_s() - cpu, wall.elapsed().as_secs_f64());
    if let Some(out) = &args.output {
        let mut file = std::io::BufWriter::new(
            std::fs::File::create(out)
                .with_context(|| format!("cannot create {}", out.display()))?,
        );
        problem
            .write(&solution.values, &mut file)
            .with_context(|| format!("cannot write {}", out.display()))?;
    }
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "file": args.file.display().to_string(),
                "poses": problem.values.len(),
                "factors": graph.len(),
                "initial_error": solution.initial_error,
                "final_error": solution.final_error,
                "iterations": solution.iterations,
                "solve_cpu_s": solve_cpu_s,
                "solve_wall_s": solve_wall_s,
            })
        );
    } else {
        println!(
            "{}: {} poses, {} factors; error {:.6} → {:.6} in {} iterations, {:.3} s CPU",
            args.file.display(),
            problem.values.len(),
            graph.len(),
            solution.initial_error,
            solution.final_error,
            solution.iterations,
            solve_cpu_s
        );
    }
    Ok(())
}
