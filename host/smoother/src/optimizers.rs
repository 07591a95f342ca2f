//! Batch optimizers: Gauss-Newton and Levenberg-Marquardt, with GTSAM's stopping rules.

use nalgebra::DVector;

use crate::graph::{FactorGraph, GraphError};
use crate::linear::{LinearError, NormalEquations, Ordering};
use crate::values::Values;

/// Why an optimisation failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolveError {
    /// The graph is malformed or indeterminate.
    #[error(transparent)]
    Graph(#[from] GraphError),
    /// The linear step failed.
    #[error(transparent)]
    Linear(#[from] LinearError),
}

/// When to stop (GTSAM's defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StoppingRule {
    /// Most iterations.
    pub max_iterations: usize,
    /// Stop when the error decreases by less than this fraction.
    pub relative_error_tol: f64,
    /// Stop when the error decreases by less than this.
    pub absolute_error_tol: f64,
}

impl Default for StoppingRule {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            relative_error_tol: 1e-5,
            absolute_error_tol: 1e-5,
        }
    }
}

impl StoppingRule {
    /// True when a step from error `before` to `after` is too small to go on.
    pub fn converged(&self, before: f64, after: f64) -> bool {
        let decrease = before - after;
        after <= 0.0
            || decrease.abs() < self.absolute_error_tol
            || decrease.abs() / before.max(f64::MIN_POSITIVE) < self.relative_error_tol
    }
}

/// Which batch method.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Method {
    /// Gauss-Newton: the full step each iteration.
    GaussNewton,
    /// Levenberg-Marquardt: a damped step, accepted only when the error drops.
    LevenbergMarquardt {
        /// First damping.
        lambda_initial: f64,
        /// Damping is multiplied or divided by this.
        lambda_factor: f64,
        /// Damping above which it gives up.
        lambda_upper: f64,
    },
}

impl Method {
    /// Levenberg-Marquardt with GTSAM's defaults.
    pub fn levenberg_marquardt() -> Self {
        Method::LevenbergMarquardt {
            lambda_initial: 1e-5,
            lambda_factor: 10.0,
            lambda_upper: 1e5,
        }
    }
}

/// The outcome of a batch optimisation.
#[derive(Debug, Clone)]
pub struct Solution {
    /// The estimate.
    pub values: Values,
    /// Error at the initial values.
    pub initial_error: f64,
    /// Error at the estimate.
    pub final_error: f64,
    /// Linear solves done.
    pub iterations: usize,
}

/// `values` moved by the stacked tangent step `delta`.
pub fn retract(values: &Values, ordering: &Ordering, delta: &DVector<f64>) -> Values {
    let mut out = Values::new();
    for (key, v) in values.iter() {
        let moved = match ordering.get(key) {
            Some((offset, dim)) => v.retract_dyn(&delta.as_slice()[offset..offset + dim]),
            None => v.clone_dyn(),
        };
        out.insert_dyn(key, moved);
    }
    out
}

/// Minimises the graph's error from `initial`.
pub fn optimize(
    graph: &FactorGraph,
    initial: &Values,
    method: Method,
    stop: StoppingRule,
) -> Result<Solution, SolveError> {
    graph.check_determined(initial)?;
    let mut values = initial.clone();
    let initial_error = graph.error(&values)?;
    let mut error = initial_error;
    let mut linear = graph.linearize_information(&values)?;
    let mut system = NormalEquations::new(Ordering::from_values(&values), &linear)?;
    let mut lambda = match method {
        Method::GaussNewton => 0.0,
        Method::LevenbergMarquardt { lambda_initial, .. } => lambda_initial,
    };
    let mut iterations = 0;
    while iterations < stop.max_iterations {
        iterations += 1;
        let delta = system.solve(&linear, lambda)?;
        let candidate = retract(&values, system.ordering(), &delta);
        let new_error = graph.error(&candidate)?;
        match method {
            Method::GaussNewton => {
                let done = stop.converged(error, new_error);
                values = candidate;
                error = new_error;
                if done {
                    break;
                }
            }
            Method::LevenbergMarquardt {
                lambda_factor,
                lambda_upper,
                ..
            } => {
                if new_error < error {
                    let done = stop.converged(error, new_error);
                    values = candidate;
                    error = new_error;
                    lambda /= lambda_factor;
                    if done {
                        break;
                    }
                } else {
                    lambda *= lambda_factor;
                    if lambda > lambda_upper {
                        break;
                    }
                    continue;
                }
            }
        }
        linear = graph.linearize_information(&values)?;
    }
    Ok(Solution {
        values,
        initial_error,
        final_error: error,
        iterations,
    })
}
