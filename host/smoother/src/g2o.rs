//! g2o pose-graph files: `VERTEX_SE2`, `EDGE_SE2`, `VERTEX_SE3:QUAT`, `EDGE_SE3:QUAT`.
//!
//! Conventions are GTSAM's `readG2o`: vertex ids are keys, SE(3) information matrices are
//! reordered from g2o's (translation, rotation) to GTSAM's (rotation, translation), and a
//! solver adds a unit-noise prior on the first pose at its file value.

use std::io::Write;
use std::path::Path;

use nalgebra::{DMatrix, Matrix3, Matrix6, Quaternion, UnitQuaternion, Vector3};

use crate::factors::{BetweenFactor, FactorError, PriorFactor};
use crate::graph::FactorGraph;
use crate::noise::NoiseModel;
use crate::values::{Key, Values};
use crate::variables::{AnyVariable, Pose2, Pose3, Variable};

/// What is wrong at one line of a g2o file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum G2oErrorKind {
    /// The file could not be read.
    #[error("cannot read: {0}")]
    Io(String),
    /// A line has the wrong number of fields for its tag.
    #[error("{tag} needs {expected} fields after the tag, found {found}")]
    FieldCount {
        /// The tag.
        tag: String,
        /// How many it needs.
        expected: usize,
        /// How many it has.
        found: usize,
    },
    /// A field is not a number.
    #[error("field {field} ({text:?}) is not a number")]
    NotANumber {
        /// 1-based field after the tag.
        field: usize,
        /// The text.
        text: String,
    },
    /// A number is NaN or infinite.
    #[error("field {field} is not finite")]
    NotFinite {
        /// 1-based field after the tag.
        field: usize,
    },
    /// An edge's information matrix is not positive definite.
    #[error("the information matrix is not positive definite")]
    NotPositiveDefinite,
    /// A quaternion of zero length.
    #[error("the quaternion has zero length")]
    ZeroQuaternion,
    /// An edge names a vertex the file does not define.
    #[error("vertex {0} is not defined")]
    MissingVertex(u64),
    /// An edge joins a vertex to itself.
    #[error("the edge joins vertex {0} to itself")]
    SelfLoop(u64),
    /// A vertex is defined twice.
    #[error("vertex {0} is defined twice")]
    DuplicateVertex(u64),
    /// 2D and 3D lines in one file.
    #[error("SE2 and SE3 lines are mixed")]
    MixedDimensions,
    /// No vertex at all.
    #[error("no VERTEX_SE2 or VERTEX_SE3:QUAT line")]
    Empty,
}

/// A g2o problem that cannot be read, with where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{source_name}:{line}: {kind}")]
pub struct G2oError {
    /// The file (or other source) name.
    pub source_name: String,
    /// 1-based line; 0 for the whole file.
    pub line: usize,
    /// What is wrong.
    pub kind: G2oErrorKind,
}

/// One edge as the file gives it.
#[derive(Debug, Clone, PartialEq)]
pub enum G2oEdge {
    /// A planar relative pose with its information in (x, y, θ) order.
    Se2 {
        /// First vertex.
        from: u64,
        /// Second vertex.
        to: u64,
        /// Relative pose.
        measured: Pose2,
        /// Information matrix.
        information: Matrix3<f64>,
    },
    /// A relative pose in space with its information in GTSAM's (rotation, translation) order.
    Se3 {
        /// First vertex.
        from: u64,
        /// Second vertex.
        to: u64,
        /// Relative pose.
        measured: Pose3,
        /// Information matrix (boxed: it is large beside the 2D edge).
        information: Box<Matrix6<f64>>,
    },
}

/// The vertices and edges of a g2o file.
#[derive(Debug, Clone, Default)]
pub struct G2oProblem {
    /// Initial values, keyed by vertex id.
    pub values: Values,
    /// Edges in file order.
    pub edges: Vec<G2oEdge>,
}

/// g2o's (translation, rotation) blocks ↔ GTSAM's (rotation, translation).
fn swap_blocks(m: &Matrix6<f64>) -> Matrix6<f64> {
    let mut out = Matrix6::zeros();
    for i in 0..6 {
        for j in 0..6 {
            out[((i + 3) % 6, (j + 3) % 6)] = m[(i, j)];
        }
    }
    out
}

/// Symmetric matrix from its upper triangle, row by row.
fn from_upper<const N: usize>(upper: &[f64]) -> nalgebra::SMatrix<f64, N, N> {
    let mut m = nalgebra::SMatrix::<f64, N, N>::zeros();
    let mut k = 0;
    for i in 0..N {
        for j in i..N {
            m[(i, j)] = upper[k];
            m[(j, i)] = upper[k];
            k += 1;
        }
    }
    m
}

fn positive_definite<const N: usize>(m: &nalgebra::SMatrix<f64, N, N>) -> bool {
    m.cholesky().is_some()
}

impl G2oProblem {
    /// Reads a g2o file.
    pub fn read(path: &Path) -> Result<Self, G2oError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| G2oError {
            source_name: name.clone(),
            line: 0,
            kind: G2oErrorKind::Io(e.to_string()),
        })?;
        Self::parse(&text, &name)
    }

    /// Parses g2o text; `source_name` names it in errors. Unknown tags are skipped.
    pub fn parse(text: &str, source_name: &str) -> Result<Self, G2oError> {
        let mut problem = G2oProblem::default();
        let mut three_d = None;
        let mut edge_lines = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let err = |kind| G2oError {
                source_name: source_name.to_owned(),
                line: n + 1,
                kind,
            };
            let mut fields = line.split_whitespace();
            let Some(tag) = fields.next() else { continue };
            let rest: Vec<&str> = fields.collect();
            let (is_3d, expected) = match tag {
                "VERTEX_SE2" => (false, 4),
                "EDGE_SE2" => (false, 11),
                "VERTEX_SE3:QUAT" => (true, 8),
                "EDGE_SE3:QUAT" => (true, 30),
                _ => continue,
            };
            if *three_d.get_or_insert(is_3d) != is_3d {
                return Err(err(G2oErrorKind::MixedDimensions));
            }
            if rest.len() != expected {
                return Err(err(G2oErrorKind::FieldCount {
                    tag: tag.to_owned(),
                    expected,
                    found: rest.len(),
                }));
            }
            let mut numbers = Vec::with_capacity(rest.len());
            for (i, text) in rest.iter().enumerate() {
                let v: f64 = text.parse().map_err(|_| {
                    err(G2oErrorKind::NotANumber {
                        field: i + 1,
                        text: (*text).to_owned(),
                    })
                })?;
                if !v.is_finite() {
                    return Err(err(G2oErrorKind::NotFinite { field: i + 1 }));
                }
                numbers.push(v);
            }
            let id = |i: usize| -> Result<u64, G2oError> {
                let v = numbers[i];
                if v < 0.0 || v.fract() != 0.0 {
                    return Err(err(G2oErrorKind::NotANumber {
                        field: i + 1,
                        text: rest[i].to_owned(),
                    }));
                }
                Ok(v as u64)
            };
            match tag {
                "VERTEX_SE2" | "VERTEX_SE3:QUAT" => {
                    let key = id(0)?;
                    let vertex = if tag == "VERTEX_SE2" {
                        Vertex::Se2(Pose2::new(numbers[1], numbers[2], numbers[3]))
                    } else {
                        let pose = pose3(&numbers[1..8]);
                        Vertex::Se3(pose.ok_or_else(|| err(G2oErrorKind::ZeroQuaternion))?)
                    };
                    if problem
                        .values
                        .insert_dyn(Key(key), vertex.boxed())
                        .is_some()
                    {
                        return Err(err(G2oErrorKind::DuplicateVertex(key)));
                    }
                }
                "EDGE_SE2" => {
                    let information = from_upper::<3>(&numbers[5..11]);
                    if !positive_definite(&information) {
                        return Err(err(G2oErrorKind::NotPositiveDefinite));
                    }
                    problem.edges.push(G2oEdge::Se2 {
                        from: id(0)?,
                        to: id(1)?,
                        measured: Pose2::new(numbers[2], numbers[3], numbers[4]),
                        information,
                    });
                    edge_lines.push(n + 1);
                }
                _ => {
                    let g2o_order = from_upper::<6>(&numbers[9..30]);
                    if !positive_definite(&g2o_order) {
                        return Err(err(G2oErrorKind::NotPositiveDefinite));
                    }
                    let measured =
                        pose3(&numbers[2..9]).ok_or_else(|| err(G2oErrorKind::ZeroQuaternion))?;
                    problem.edges.push(G2oEdge::Se3 {
                        from: id(0)?,
                        to: id(1)?,
                        measured,
                        information: Box::new(swap_blocks(&g2o_order)),
                    });
                    edge_lines.push(n + 1);
                }
            }
        }
        if problem.values.is_empty() {
            return Err(G2oError {
                source_name: source_name.to_owned(),
                line: 0,
                kind: G2oErrorKind::Empty,
            });
        }
        for (edge, &line) in problem.edges.iter().zip(&edge_lines) {
            let (from, to) = match edge {
                G2oEdge::Se2 { from, to, .. } | G2oEdge::Se3 { from, to, .. } => (*from, *to),
            };
            if from == to {
                return Err(G2oError {
                    source_name: source_name.to_owned(),
                    line,
                    kind: G2oErrorKind::SelfLoop(from),
                });
            }
            for v in [from, to] {
                if !problem.values.contains(Key(v)) {
                    return Err(G2oError {
                        source_name: source_name.to_owned(),
                        line,
                        kind: G2oErrorKind::MissingVertex(v),
                    });
                }
            }
        }
        Ok(problem)
    }

    /// The factor graph: one between factor per edge, plus (when `prior_on_first`) a
    /// unit-noise prior on the first vertex at its file value, as GTSAM's benchmarks do.
    /// (A file read by [`G2oProblem::read`] always gives one; edges built by hand may join
    /// a vertex to itself, which is refused.)
    pub fn factor_graph(&self, prior_on_first: bool) -> Result<FactorGraph, FactorError> {
        let mut graph = FactorGraph::new();
        if prior_on_first {
            if let Some((key, first)) = self.values.iter().next() {
                add_prior(&mut graph, key, first)?;
            }
        }
        for edge in &self.edges {
            add_edge(&mut graph, edge)?;
        }
        Ok(graph)
    }

    /// The incremental protocol of `gtsam_posegraph.py` (GTSAM's `timeIncremental`): one
    /// step per vertex in key order, adding the unit prior (first vertex) or every edge
    /// whose later vertex it is.
    pub fn incremental_steps(&self) -> Result<Vec<IncrementalStep>, FactorError> {
        let keys: Vec<Key> = self.values.iter().map(|(k, _)| k).collect();
        let step_of: std::collections::HashMap<Key, usize> =
            keys.iter().enumerate().map(|(i, &k)| (k, i)).collect();
        let mut steps: Vec<IncrementalStep> = self
            .values
            .iter()
            .map(|(key, value)| IncrementalStep {
                key,
                factors: FactorGraph::new(),
                odometry: None,
                file_value: value.clone_dyn(),
            })
            .collect();
        if let (Some(first), Some(&key)) = (steps.first_mut(), keys.first()) {
            add_prior(&mut first.factors, key, first.file_value.as_ref())?;
        }
        for edge in &self.edges {
            let (from, to) = edge.vertices();
            let (Some(&a), Some(&b)) = (step_of.get(&Key(from)), step_of.get(&Key(to))) else {
                continue;
            };
            let step = &mut steps[a.max(b)];
            add_edge(&mut step.factors, edge)?;
            if step.odometry.is_none() && a.max(b) == a.min(b) + 1 {
                step.odometry = Some(IncrementalOdometry {
                    previous: keys[a.min(b)],
                    relative: edge.relative(a < b),
                });
            }
        }
        Ok(steps)
    }

    /// Writes the problem with `values` as its vertices, in g2o's conventions (g2o has
    /// vertices for poses only: other variables are left out).
    pub fn write(&self, values: &Values, out: &mut impl Write) -> std::io::Result<()> {
        for (key, v) in values.iter() {
            match Vertex::of(v) {
                Some(Vertex::Se2(p)) => {
                    writeln!(out, "VERTEX_SE2 {} {} {} {}", key.0, p.t.x, p.t.y, p.theta)?
                }
                Some(Vertex::Se3(p)) => {
                    writeln!(out, "VERTEX_SE3:QUAT {} {}", key.0, pose3_fields(&p))?
                }
                None => {}
            }
        }
        for edge in &self.edges {
            match edge {
                G2oEdge::Se2 {
                    from,
                    to,
                    measured: m,
                    information,
                } => {
                    write!(out, "EDGE_SE2 {from} {to} {} {} {}", m.t.x, m.t.y, m.theta)?;
                    write_upper(out, information)?;
                }
                G2oEdge::Se3 {
                    from,
                    to,
                    measured,
                    information,
                } => {
                    write!(out, "EDGE_SE3:QUAT {from} {to} {}", pose3_fields(measured))?;
                    write_upper(out, &swap_blocks(information))?;
                }
            }
            writeln!(out)?;
        }
        Ok(())
    }
}

/// One update of the incremental protocol: a new pose and the factors that arrive with it.
pub struct IncrementalStep {
    /// The new pose.
    pub key: Key,
    /// The factors whose later vertex is this pose.
    pub factors: FactorGraph,
    /// The odometry edge from the previous pose, if there is one.
    odometry: Option<IncrementalOdometry>,
    /// The pose's value in the file.
    file_value: Box<dyn AnyVariable>,
}

/// The previous pose and the relative pose from it to the new one.
struct IncrementalOdometry {
    previous: Key,
    relative: Vertex,
}

impl IncrementalStep {
    /// The new pose's initial value: the previous pose's current estimate composed with the
    /// odometry edge, or the file's value when there is no such edge or estimate.
    pub fn initial_value(
        &self,
        estimate: impl Fn(Key) -> Option<Box<dyn AnyVariable>>,
    ) -> Box<dyn AnyVariable> {
        let composed = self.odometry.as_ref().and_then(|o| {
            match (Vertex::of(estimate(o.previous)?.as_ref())?, o.relative) {
                (Vertex::Se2(p), Vertex::Se2(m)) => Some(Vertex::Se2(p.compose(&m))),
                (Vertex::Se3(p), Vertex::Se3(m)) => Some(Vertex::Se3(p.compose(&m))),
                _ => None,
            }
        });
        composed.map_or_else(|| self.file_value.clone(), Vertex::boxed)
    }
}

impl G2oEdge {
    /// The edge's vertices, `(from, to)`.
    pub fn vertices(&self) -> (u64, u64) {
        match self {
            G2oEdge::Se2 { from, to, .. } | G2oEdge::Se3 { from, to, .. } => (*from, *to),
        }
    }

    /// The relative pose from `from` to `to` (`forward`), or back.
    fn relative(&self, forward: bool) -> Vertex {
        match self {
            G2oEdge::Se2 { measured, .. } => Vertex::Se2(if forward {
                *measured
            } else {
                measured.inverse()
            }),
            G2oEdge::Se3 { measured, .. } => Vertex::Se3(if forward {
                *measured
            } else {
                measured.inverse()
            }),
        }
    }
}

/// A vertex's value: the two pose types g2o holds.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Vertex {
    Se2(Pose2),
    Se3(Pose3),
}

impl Vertex {
    /// `value` as a vertex, when it is a pose.
    fn of(value: &dyn AnyVariable) -> Option<Vertex> {
        let se2 = value.downcast().copied().map(Vertex::Se2);
        se2.or_else(|| value.downcast().copied().map(Vertex::Se3))
    }

    /// As a value of its own pose type.
    fn boxed(self) -> Box<dyn AnyVariable> {
        match self {
            Vertex::Se2(p) => Box::new(p),
            Vertex::Se3(p) => Box::new(p),
        }
    }
}

/// Adds GTSAM's unit-noise prior at `value` (poses only: a g2o file holds nothing else).
fn add_prior(
    graph: &mut FactorGraph,
    key: Key,
    value: &dyn AnyVariable,
) -> Result<(), FactorError> {
    match Vertex::of(value) {
        Some(Vertex::Se2(p)) => graph.add(PriorFactor::new(key, p, NoiseModel::unit(3))),
        Some(Vertex::Se3(p)) => graph.add(PriorFactor::new(key, p, NoiseModel::unit(6))),
        None => Ok(()),
    }
}

/// Adds an edge's between factor.
fn add_edge(graph: &mut FactorGraph, edge: &G2oEdge) -> Result<(), FactorError> {
    match edge {
        G2oEdge::Se2 {
            from,
            to,
            measured,
            information,
        } => add_between(graph, *from, *to, *measured, information.as_slice()),
        G2oEdge::Se3 {
            from,
            to,
            measured,
            information,
        } => add_between(graph, *from, *to, *measured, information.as_slice()),
    }
}

/// Adds `from⁻¹ · to = measured` with the (column-major, square) information matrix.
fn add_between<G: Variable>(
    graph: &mut FactorGraph,
    from: u64,
    to: u64,
    measured: G,
    information: &[f64],
) -> Result<(), FactorError> {
    // Information matrices were checked positive definite when read.
    match NoiseModel::from_information(DMatrix::from_column_slice(G::DIM, G::DIM, information)) {
        Ok(noise) => graph.add(BetweenFactor::new(Key(from), Key(to), measured, noise)),
        Err(_) => Ok(()),
    }
}

fn pose3(f: &[f64]) -> Option<Pose3> {
    let q = Quaternion::new(f[6], f[3], f[4], f[5]);
    (q.norm() > 1e-12).then(|| {
        Pose3::new(
            UnitQuaternion::from_quaternion(q),
            Vector3::new(f[0], f[1], f[2]),
        )
    })
}

fn pose3_fields(p: &Pose3) -> String {
    let q = p.rot.quaternion();
    format!(
        "{} {} {} {} {} {} {}",
        p.t.x, p.t.y, p.t.z, q.i, q.j, q.k, q.w
    )
}

fn write_upper<const N: usize>(
    out: &mut impl Write,
    m: &nalgebra::SMatrix<f64, N, N>,
) -> std::io::Result<()> {
    for i in 0..N {
        for j in i..N {
            write!(out, " {}", m[(i, j)])?;
        }
    }
    Ok(())
}
