//! Noise models: how a factor's error is whitened, and robust kernels.

use nalgebra::{DMatrix, DVector, DVectorView, SMatrix, SVector};

/// Why a noise model cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoiseError {
    /// The information (or covariance) matrix is not symmetric positive definite.
    #[error("the {dim}x{dim} information matrix is not positive definite")]
    NotPositiveDefinite {
        /// Its size.
        dim: usize,
    },
    /// A sigma is zero, negative or not finite.
    #[error("sigma {index} is {value}: it must be finite and positive")]
    BadSigma {
        /// Which.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// The information (or covariance) matrix is not square.
    #[error("the information matrix is {rows}x{cols}: it must be square")]
    NotSquare {
        /// Its rows.
        rows: usize,
        /// Its columns.
        cols: usize,
    },
    /// A robust kernel's threshold is not finite and positive.
    #[error("robust kernel threshold {0} must be finite and positive")]
    BadThreshold(f64),
}

/// A robust kernel: the loss `ρ` of a whitened residual's norm, and the weight `ρ'(x)/x`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RobustKernel {
    /// Quadratic within `k`, linear beyond.
    Huber {
        /// Threshold, in whitened units.
        k: f64,
    },
    /// `k²/2 · log(1 + x²/k²)`.
    Cauchy {
        /// Scale, in whitened units.
        k: f64,
    },
}

impl RobustKernel {
    /// The loss of a whitened residual of norm `x`.
    pub fn loss(&self, x: f64) -> f64 {
        match *self {
            RobustKernel::Huber { k } if x.abs() <= k => 0.5 * x * x,
            RobustKernel::Huber { k } => k * (x.abs() - 0.5 * k),
            RobustKernel::Cauchy { k } => 0.5 * k * k * (1.0 + x * x / (k * k)).ln(),
        }
    }

    /// The weight of iteratively reweighted least squares at norm `x`.
    pub fn weight(&self, x: f64) -> f64 {
        match *self {
            RobustKernel::Huber { k } if x.abs() <= k => 1.0,
            RobustKernel::Huber { k } => k / x.abs(),
            RobustKernel::Cauchy { k } => 1.0 / (1.0 + x * x / (k * k)),
        }
    }
}

/// The size of a square matrix; an error for another shape.
fn square(m: &DMatrix<f64>) -> Result<usize, NoiseError> {
    if m.is_square() {
        Ok(m.nrows())
    } else {
        Err(NoiseError::NotSquare {
            rows: m.nrows(),
            cols: m.ncols(),
        })
    }
}

/// A noise model: Gaussian with a square-root information matrix, optionally robust.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseModel {
    // Upper-triangular R with RᵀR = information: whitening is r ↦ R r.
    sqrt_information: DMatrix<f64>,
    robust: Option<RobustKernel>,
}

impl NoiseModel {
    /// From an information matrix (inverse covariance).
    pub fn from_information(information: DMatrix<f64>) -> Result<Self, NoiseError> {
        let dim = square(&information)?;
        let symmetric = (&information - information.transpose()).abs().max()
            <= 1e-9 * information.abs().max().max(1.0);
        let finite = information.iter().all(|v| v.is_finite());
        let chol = (symmetric && finite)
            .then(|| information.cholesky())
            .flatten()
            .ok_or(NoiseError::NotPositiveDefinite { dim })?;
        Ok(Self {
            sqrt_information: chol.l().transpose(),
            robust: None,
        })
    }

    /// From a covariance matrix.
    pub fn from_covariance(covariance: DMatrix<f64>) -> Result<Self, NoiseError> {
        let dim = square(&covariance)?;
        let information = covariance
            .try_inverse()
            .ok_or(NoiseError::NotPositiveDefinite { dim })?;
        Self::from_information(information)
    }

    /// Independent errors with standard deviations `sigmas`.
    pub fn diagonal(sigmas: &[f64]) -> Result<Self, NoiseError> {
        for (index, &value) in sigmas.iter().enumerate() {
            if !(value.is_finite() && value > 0.0) {
                return Err(NoiseError::BadSigma { index, value });
            }
        }
        let inv = DVector::from_iterator(sigmas.len(), sigmas.iter().map(|s| 1.0 / s));
        Ok(Self {
            sqrt_information: DMatrix::from_diagonal(&inv),
            robust: None,
        })
    }

    /// The same standard deviation `sigma` for all `dim` errors.
    pub fn isotropic(dim: usize, sigma: f64) -> Result<Self, NoiseError> {
        Self::diagonal(&vec![sigma; dim])
    }

    /// Unit noise: the error is already whitened.
    pub fn unit(dim: usize) -> Self {
        Self {
            sqrt_information: DMatrix::identity(dim, dim),
            robust: None,
        }
    }

    /// This model with a robust kernel on the whitened error.
    pub fn robust(mut self, kernel: RobustKernel) -> Result<Self, NoiseError> {
        let k = match kernel {
            RobustKernel::Huber { k } | RobustKernel::Cauchy { k } => k,
        };
        if !(k.is_finite() && k > 0.0) {
            return Err(NoiseError::BadThreshold(k));
        }
        self.robust = Some(kernel);
        Ok(self)
    }

    /// Length of the error this model whitens.
    pub fn dim(&self) -> usize {
        self.sqrt_information.nrows()
    }

    /// The factor's share of the graph error for a raw error `e`: `0.5‖R e‖²`, or the robust
    /// loss of `‖R e‖`.
    pub fn loss(&self, error: &DVector<f64>) -> f64 {
        self.loss_in_place(error.clone().as_mut_slice())
    }

    /// The same for a raw error given as a slice of this model's dimension, whitened in
    /// place: nothing is allocated.
    pub fn loss_in_place(&self, error: &mut [f64]) -> f64 {
        self.whiten_in_place(error);
        let x = DVectorView::from_slice(error, error.len()).norm();
        match self.robust {
            None => 0.5 * x * x,
            Some(kernel) => kernel.loss(x),
        }
    }

    /// Whitens an error and its Jacobians in place; a robust model also scales both by the
    /// square root of the kernel's weight (GTSAM's reweighting).
    pub fn whiten_system(&self, error: &mut DVector<f64>, jacobians: &mut [DMatrix<f64>]) {
        self.whiten_in_place(error.as_mut_slice());
        for j in jacobians.iter_mut() {
            let rows = j.nrows();
            for column in j.as_mut_slice().chunks_exact_mut(rows) {
                self.whiten_in_place(column);
            }
        }
        let entries = jacobians.iter_mut().flat_map(|j| j.iter_mut());
        self.reweight(error.as_mut_slice(), entries);
    }

    /// Whitens a fixed-size error and its Jacobians in place, as
    /// [`NoiseModel::whiten_system`]; `None` where this model is not `R`-dimensional.
    pub fn whiten_fixed<const R: usize, const C: usize>(
        &self,
        error: &mut SVector<f64, R>,
        jacobians: &mut [SMatrix<f64, R, C>],
    ) -> Option<()> {
        if self.dim() != R {
            return None;
        }
        let r = SMatrix::<f64, R, R>::from_column_slice(self.sqrt_information.as_slice());
        *error = r * *error;
        for j in jacobians.iter_mut() {
            *j = r * *j;
        }
        let entries = jacobians.iter_mut().flat_map(|j| j.iter_mut());
        self.reweight(error.as_mut_slice(), entries);
        Some(())
    }

    /// Whitens a fixed-size error and its Jacobians of any widths in place, as
    /// [`NoiseModel::whiten_system`], each Jacobian column-major with the error's `R` rows;
    /// `None` (and nothing changed) where this model is not `R`-dimensional or a Jacobian's
    /// entries are not whole columns.
    pub fn whiten_columns<const R: usize>(
        &self,
        error: &mut SVector<f64, R>,
        jacobians: &mut [&mut [f64]],
    ) -> Option<()> {
        if self.dim() != R || R == 0 || jacobians.iter().any(|j| j.len() % R != 0) {
            return None;
        }
        let r = SMatrix::<f64, R, R>::from_column_slice(self.sqrt_information.as_slice());
        *error = r * *error;
        for column in jacobians.iter_mut().flat_map(|j| j.chunks_exact_mut(R)) {
            let whitened = r * SVector::<f64, R>::from_column_slice(column);
            column.copy_from_slice(whitened.as_slice());
        }
        let entries = jacobians.iter_mut().flat_map(|j| j.iter_mut());
        self.reweight(error.as_mut_slice(), entries);
        Some(())
    }

    /// A robust model's reweighting (GTSAM's): the whitened error and its Jacobians'
    /// `entries` scaled by the square root of the kernel's weight at the error's norm.
    fn reweight<'a>(&self, error: &'a mut [f64], entries: impl Iterator<Item = &'a mut f64>) {
        if let Some(kernel) = self.robust {
            let w = kernel
                .weight(DVectorView::from_slice(error, error.len()).norm())
                .sqrt();
            for v in error.iter_mut().chain(entries) {
                *v *= w;
            }
        }
    }

    /// `R v` in place, allocating nothing, column by column of the upper-triangular `R`:
    /// column k adds `v[k]`'s share to the results above it and starts result k, and
    /// `v[k]` is still unchanged when it is reached.
    fn whiten_in_place(&self, v: &mut [f64]) {
        let (n, r) = (v.len(), self.sqrt_information.as_slice());
        for k in 0..n {
            let (column, v_k) = (&r[k * n..=k * n + k], v[k]);
            for (v_i, r_ik) in v[..k].iter_mut().zip(column) {
                *v_i += r_ik * v_k;
            }
            v[k] = column[k] * v_k;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn information_and_covariance_give_the_same_loss() {
        let cov = DMatrix::from_row_slice(2, 2, &[4.0, 1.0, 1.0, 2.0]);
        let a = NoiseModel::from_covariance(cov.clone()).unwrap();
        let b = NoiseModel::from_information(cov.clone().try_inverse().unwrap()).unwrap();
        let e = DVector::from_column_slice(&[1.0, -2.0]);
        let expected = 0.5 * (e.transpose() * cov.clone().try_inverse().unwrap() * &e)[(0, 0)];
        assert!((a.loss(&e) - expected).abs() < 1e-12);
        assert!((b.loss(&e) - expected).abs() < 1e-12);
    }

    #[test]
    fn whitening_a_system_in_place_is_the_square_root_information_times_it() {
        let cov = DMatrix::from_row_slice(3, 3, &[4.0, 1.0, 0.5, 1.0, 2.0, -0.3, 0.5, -0.3, 1.0]);
        let model = NoiseModel::from_covariance(cov).unwrap();
        let e = DVector::from_column_slice(&[1.0, -2.0, 0.5]);
        let j = DMatrix::from_fn(3, 2, |i, c| (i + 2 * c) as f64 - 1.5);
        let (mut we, mut wj) = (e.clone(), [j.clone()]);
        model.whiten_system(&mut we, &mut wj);
        assert!((we - &model.sqrt_information * &e).abs().max() < 1e-12);
        let expected = &model.sqrt_information * &j;
        assert!((&wj[0] - expected).abs().max() < 1e-12);
    }

    #[test]
    fn matrices_that_are_not_positive_definite_are_refused() {
        let bad = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert_eq!(
            NoiseModel::from_information(bad),
            Err(NoiseError::NotPositiveDefinite { dim: 2 })
        );
        let nan = DMatrix::from_row_slice(1, 1, &[f64::NAN]);
        assert!(NoiseModel::from_information(nan).is_err());
        let not_square = || DMatrix::<f64>::identity(2, 3);
        let refused = Err(NoiseError::NotSquare { rows: 2, cols: 3 });
        assert_eq!(NoiseModel::from_information(not_square()), refused);
        assert_eq!(NoiseModel::from_covariance(not_square()), refused);
        assert!(matches!(
            NoiseModel::diagonal(&[1.0, 0.0]),
            Err(NoiseError::BadSigma { index: 1, .. })
        ));
    }

    #[test]
    fn huber_and_cauchy_losses_and_weights() {
        let huber = RobustKernel::Huber { k: 1.0 };
        assert_eq!(huber.loss(0.5), 0.125);
        assert_eq!(huber.loss(3.0), 2.5);
        assert_eq!(huber.weight(4.0), 0.25);
        let cauchy = RobustKernel::Cauchy { k: 2.0 };
        assert!((cauchy.loss(2.0) - 2.0 * 2f64.ln()).abs() < 1e-12);
        assert_eq!(cauchy.weight(2.0), 0.5);
        let model = NoiseModel::isotropic(2, 0.5)
            .unwrap()
            .robust(huber)
            .unwrap();
        let mut e = DVector::from_column_slice(&[2.0, 0.0]);
        let mut j = [DMatrix::identity(2, 2)];
        model.whiten_system(&mut e, &mut j);
        // Whitened norm 4 → weight 1/4 → scale 1/2.
        assert!((e[0] - 2.0).abs() < 1e-12 && (j[0][(0, 0)] - 1.0).abs() < 1e-12);
    }
}
