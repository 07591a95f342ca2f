//! g2o reading, writing and bad input; indeterminate graphs.

use groundenc_smoother::g2o::{G2oErrorKind, G2oProblem};
use groundenc_smoother::graph::GraphError;
use groundenc_smoother::optimizers::{optimize, Method, Solution, SolveError, StoppingRule};
use groundenc_smoother::Key;

const SQUARE: &str = "\
VERTEX_SE2 0 0 0 0
VERTEX_SE2 1 1.1 0.1 1.5
VERTEX_SE2 2 1.0 1.2 3.0
VERTEX_SE2 3 -0.1 0.9 -1.6
EDGE_SE2 0 1 1 0 1.5707963 100 0 0 100 0 1000
EDGE_SE2 1 2 1 0 1.5707963 100 0 0 100 0 1000
EDGE_SE2 2 3 1 0 1.5707963 100 0 0 100 0 1000
EDGE_SE2 3 0 1 0 1.5707963 100 0 0 100 0 1000
";

fn kind(text: &str) -> (usize, G2oErrorKind) {
    let e = G2oProblem::parse(text, "test.g2o").unwrap_err();
    (e.line, e.kind)
}

/// Gauss-Newton on g2o text, with or without the prior on the first pose.
fn solve_text(text: &str, prior: bool) -> Result<Solution, SolveError> {
    let problem = G2oProblem::parse(text, "test.g2o").unwrap();
    let graph = problem.factor_graph(prior).unwrap();
    optimize(
        &graph,
        &problem.values,
        Method::GaussNewton,
        StoppingRule::default(),
    )
}

#[test]
fn a_consistent_square_solves_to_zero_error() {
    let s = solve_text(SQUARE, true).unwrap();
    assert!(s.initial_error > 1.0);
    assert!(s.final_error < 1e-9, "{}", s.final_error);
}

#[test]
fn writing_and_reading_back_gives_the_same_problem() {
    let problem = G2oProblem::parse(SQUARE, "square.g2o").unwrap();
    let mut out = Vec::new();
    problem.write(&problem.values, &mut out).unwrap();
    let again = G2oProblem::parse(std::str::from_utf8(&out).unwrap(), "again.g2o").unwrap();
    assert_eq!(again.values, problem.values);
    assert_eq!(again.edges, problem.edges);
    let sphere = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/posegraphs/sphere2500.g2o");
    let p3 = G2oProblem::read(&sphere).unwrap();
    let mut out = Vec::new();
    p3.write(&p3.values, &mut out).unwrap();
    let again = G2oProblem::parse(std::str::from_utf8(&out).unwrap(), "again.g2o").unwrap();
    assert_eq!(again.edges.len(), p3.edges.len());
    for (a, b) in again.edges.iter().zip(&p3.edges) {
        let (
            groundenc_smoother::g2o::G2oEdge::Se3 {
                information: ia, ..
            },
            groundenc_smoother::g2o::G2oEdge::Se3 {
                information: ib, ..
            },
        ) = (a, b)
        else {
            panic!("3D edges")
        };
        assert!((**ia - **ib).abs().max() <= 1e-9 * ib.abs().max());
    }
}

#[test]
fn malformed_lines_are_named() {
    let (line, k) = kind("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0\n");
    assert_eq!(line, 2);
    assert!(matches!(
        k,
        G2oErrorKind::FieldCount {
            expected: 4,
            found: 3,
            ..
        }
    ));
    let (line, k) = kind("VERTEX_SE2 0 0 zero 0\n");
    assert_eq!(
        (line, k),
        (
            1,
            G2oErrorKind::NotANumber {
                field: 3,
                text: "zero".into()
            }
        )
    );
    let (line, k) = kind("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 NaN 0 0\n");
    assert_eq!((line, k), (2, G2oErrorKind::NotFinite { field: 2 }));
    let (line, k) =
        kind("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 -1 0 1\n");
    assert_eq!((line, k), (3, G2oErrorKind::NotPositiveDefinite));
    let (line, k) = kind("VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 7 1 0 0 1 0 0 1 0 1\n");
    assert_eq!((line, k), (2, G2oErrorKind::MissingVertex(7)));
    let (line, k) = kind("VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 0 1 0 0 1 0 0 1 0 1\n");
    assert_eq!((line, k), (2, G2oErrorKind::SelfLoop(0)));
    let (line, k) = kind("VERTEX_SE2 0 0 0 0\nVERTEX_SE3:QUAT 1 0 0 0 0 0 0 1\n");
    assert_eq!((line, k), (2, G2oErrorKind::MixedDimensions));
    let (line, k) = kind("VERTEX_SE2 3 0 0 0\nVERTEX_SE2 3 1 0 0\n");
    assert_eq!((line, k), (2, G2oErrorKind::DuplicateVertex(3)));
    assert_eq!(kind("# nothing\n").1, G2oErrorKind::Empty);
    let e = G2oProblem::parse("VERTEX_SE2 0 0 0\n", "bad.g2o").unwrap_err();
    assert_eq!(
        e.to_string(),
        "bad.g2o:1: VERTEX_SE2 needs 4 fields after the tag, found 3"
    );
}

#[test]
fn a_graph_without_a_prior_or_with_a_loose_part_is_indeterminate() {
    let err = solve_text(SQUARE, false).unwrap_err();
    assert_eq!(
        err,
        SolveError::Graph(GraphError::NoPrior {
            key: Key(0),
            size: 3
        })
    );
    let loose =
        format!("{SQUARE}VERTEX_SE2 4 5 5 0\nVERTEX_SE2 5 6 5 0\nEDGE_SE2 4 5 1 0 0 1 0 0 1 0 1\n");
    let err = solve_text(&loose, true).unwrap_err();
    assert_eq!(
        err,
        SolveError::Graph(GraphError::NoPrior {
            key: Key(4),
            size: 1
        })
    );
    assert!(err.to_string().contains("variable 4"));
    let lonely = format!("{SQUARE}VERTEX_SE2 9 5 5 0\n");
    let err = solve_text(&lonely, true).unwrap_err();
    assert_eq!(err, SolveError::Graph(GraphError::Unconstrained(Key(9))));
}
