//! Gaussian factors in information form, the currency of elimination.

use faer::linalg::matmul::matmul;
use faer::{Accum, Col, Mat, Par};

use crate::factors::LinearFactor;

/// `½ δᵀ H δ + gᵀ δ` over some variables (by slot), their blocks laid out in `vars` order.
#[derive(Debug, Clone)]
pub(crate) struct HessianFactor {
    /// The variables, by slot.
    pub vars: Vec<usize>,
    /// Where each variable's block starts in `information` (one more entry: the size).
    pub offsets: Vec<usize>,
    /// `H`, both triangles.
    pub information: Mat<f64>,
    /// `g`.
    pub linear: Col<f64>,
}

impl HessianFactor {
    /// `H = AᵀA`, `g = Aᵀb` of a whitened linearisation `‖A δ + b‖²` over `vars`.
    pub fn from_linear(linear: &LinearFactor, vars: Vec<usize>) -> Self {
        let offsets = offsets(linear.jacobians.iter().map(|j| j.ncols()));
        let (rows, n) = (linear.error.len(), offsets[offsets.len() - 1]);
        let mut a = Mat::<f64>::zeros(rows, n);
        for (block, jacobian) in linear.jacobians.iter().enumerate() {
            for c in 0..jacobian.ncols() {
                for r in 0..rows {
                    a[(r, offsets[block] + c)] = jacobian[(r, c)];
                }
            }
        }
        let b = Col::<f64>::from_fn(rows, |r| linear.error[r]);
        let mut information = Mat::<f64>::zeros(n, n);
        matmul(
            information.as_mut(),
            Accum::Replace,
            a.transpose(),
            a.as_ref(),
            1.0,
            Par::Seq,
        );
        let mut g = Col::<f64>::zeros(n);
        matmul(
            g.as_mat_mut(),
            Accum::Replace,
            a.transpose(),
            b.as_mat(),
            1.0,
            Par::Seq,
        );
        Self {
            vars,
            offsets,
            information,
            linear: g,
        }
    }
}

/// Running offsets of blocks of the given sizes, with the total last.
pub(crate) fn offsets(dims: impl Iterator<Item = usize>) -> Vec<usize> {
    let mut out = vec![0];
    for d in dims {
        out.push(out[out.len() - 1] + d);
    }
    out
}
