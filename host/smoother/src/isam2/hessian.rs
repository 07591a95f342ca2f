//! Gaussian factors in information form, the currency of elimination.

use faer::linalg::matmul::matmul;
use faer::{Accum, Par};

use super::dense::{column, column_mut, Dense};
use crate::factors::LinearFactor;
use crate::linear::offsets;

/// `½ δᵀ H δ + gᵀ δ` over some variables (by slot), their blocks laid out in `vars` order.
#[derive(Debug, Clone)]
pub(crate) struct HessianFactor {
    /// The variables, by slot.
    pub vars: Vec<usize>,
    /// Where each variable's block starts in `information` (one more entry: the size).
    pub offsets: Vec<usize>,
    /// `H`, both triangles.
    pub information: Dense,
    /// `g`.
    pub linear: Vec<f64>,
}

impl HessianFactor {
    /// `H = AᵀA`, `g = Aᵀb` of a whitened linearisation `‖A δ + b‖²` over `vars`.
    pub fn from_linear(linear: &LinearFactor, vars: Vec<usize>) -> Self {
        let offsets = offsets(linear.jacobians.iter().map(|j| j.ncols()));
        let (rows, n) = (linear.error.len(), offsets[offsets.len() - 1]);
        let mut a = Dense::zeros(rows, n);
        for (block, jacobian) in linear.jacobians.iter().enumerate() {
            for c in 0..jacobian.ncols() {
                a.col_mut(offsets[block] + c)
                    .copy_from_slice(jacobian.column(c).as_slice());
            }
        }
        let mut information = Dense::zeros(n, n);
        matmul(
            information.as_mut(),
            Accum::Replace,
            a.as_ref().transpose(),
            a.as_ref(),
            1.0,
            Par::Seq,
        );
        let mut g = vec![0.0; n];
        matmul(
            column_mut(&mut g),
            Accum::Replace,
            a.as_ref().transpose(),
            column(linear.error.as_slice()),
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
