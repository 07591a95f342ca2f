//! Gaussian factors in information form, the currency of elimination.

use super::dense::Dense;
use crate::factors::InformationForm;

/// `½ δᵀ H δ + gᵀ δ` over some variables (by slot), their blocks laid out in `vars` order.
#[derive(Debug, Clone)]
pub(crate) struct HessianFactor {
    /// The variables, by slot.
    pub vars: Vec<usize>,
    /// Where each variable's block starts in `information` (one more entry: the size).
    pub offsets: Vec<usize>,
    /// `H`: its lower triangle. A clique's marginal leaves the upper one holding what the
    /// elimination's scratch held before (never read), so it is read by
    /// [`HessianFactor::entry`].
    pub information: Dense,
    /// `g`.
    pub linear: Vec<f64>,
}

impl HessianFactor {
    /// `H[i, j]`, from the lower triangle.
    pub fn entry(&self, i: usize, j: usize) -> f64 {
        let (i, j) = if i >= j { (i, j) } else { (j, i) };
        self.information.col(j)[i]
    }

    /// A factor's information form, its keys' variables being `vars` (slots).
    pub fn from_form(form: InformationForm, vars: Vec<usize>) -> Self {
        let n = form.linear.len();
        Self {
            vars,
            offsets: form.offsets,
            information: Dense::from_column_major(n, n, form.information),
            linear: form.linear,
        }
    }
}
