//! The shared benchmark pose graphs: our batch optimum against GTSAM 4.3.0's (figures from
//! `../shared/data/posegraphs/README.md`, same error convention and prior).

use groundenc_smoother::g2o::G2oProblem;
use groundenc_smoother::optimizers::{optimize, Method, StoppingRule};
use std::path::Path;

fn solve(name: &str, method: Method) -> (f64, f64, usize) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/posegraphs")
        .join(name);
    let problem = G2oProblem::read(&path).unwrap();
    let graph = problem.factor_graph(true).unwrap();
    let s = optimize(&graph, &problem.values, method, StoppingRule::default()).unwrap();
    (s.initial_error, s.final_error, s.iterations)
}

fn assert_close(ours: f64, gtsam: f64) {
    let rel = (ours - gtsam).abs() / gtsam;
    assert!(
        rel < 1e-4,
        "ours {ours}, GTSAM {gtsam}: relative difference {rel:e}"
    );
}

#[test]
fn m3500_gauss_newton_reaches_gtsams_optimum() {
    let (_, final_error, _) = solve("M3500.g2o", Method::GaussNewton);
    assert_close(final_error, 68.957439);
}

#[test]
fn m3500_levenberg_marquardt_reaches_the_same_optimum() {
    let (_, final_error, _) = solve("M3500.g2o", Method::levenberg_marquardt());
    assert_close(final_error, 68.957439);
}

#[test]
fn sphere2500_gauss_newton_reaches_gtsams_optimum() {
    let (_, final_error, _) = solve("sphere2500.g2o", Method::GaussNewton);
    assert_close(final_error, 675.700963);
}
