//! A factor linearised in information form, as elimination takes it: built straight from
//! fixed-size Jacobians where a factor has them, with no dynamic matrix in between.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use nalgebra::{SMatrix, SVector, SVectorView};

use super::{Factor, FactorError, LinearFactor};
use crate::noise::NoiseModel;
use crate::values::{Key, Values};

/// Why a factor's information form cannot be used.
#[derive(Debug, Clone, PartialEq)]
pub enum Unusable {
    /// The factor could not be linearised, or its blocks are not its variables'.
    Factor(FactorError),
    /// Its information is not finite; the variable to blame, as
    /// [`LinearFactor::non_finite_key`] names it.
    NotFinite(Key),
}

impl From<FactorError> for Unusable {
    fn from(e: FactorError) -> Self {
        Unusable::Factor(e)
    }
}

/// `factor`'s information form at `values`, checked: its blocks are its variables'
/// dimensions, its matrix and vector are of their size, and it is finite.
pub fn checked_information(
    factor: &dyn Factor,
    values: &Values,
) -> Result<InformationForm, Unusable> {
    let form = factor.linearize_information(values)?;
    let dim = |k: &Key| values.get_dyn(*k).map_or(0, |v| v.dim());
    let blocks = form.offsets.windows(2).map(|o| o[1].checked_sub(o[0]));
    let n = form.offsets.last().copied().unwrap_or(0);
    let shaped = form.offsets.first() == Some(&0)
        && form.offsets.len() == factor.keys().len() + 1
        && blocks.eq(factor.keys().iter().map(|k| Some(dim(k))))
        && form.linear.len() == n
        && form.information.len() == n * n;
    if !shaped {
        return Err(FactorError::BadLinearization(factor.keys()[0]).into());
    }
    if !form.is_finite() {
        // Named by the Jacobians, which the information form mixes.
        let linear = factor.linearize(values)?;
        return Err(Unusable::NotFinite(linear.non_finite_key(values)));
    }
    Ok(form)
}

/// `½ δᵀ H δ + gᵀ δ` over `keys`, with `H = AᵀA` and `g = Aᵀb` of the whitened
/// linearisation `‖A δ + b‖²`.
#[derive(Debug, Clone, PartialEq)]
pub struct InformationForm {
    /// The variables, in the order of their blocks.
    pub keys: Vec<Key>,
    /// Where each key's block starts; one more entry, the size.
    pub offsets: Vec<usize>,
    /// `H`, column-major, both triangles.
    pub information: Vec<f64>,
    /// `g`.
    pub linear: Vec<f64>,
}

impl InformationForm {
    /// From a whitened linearisation; an error where a Jacobian's rows are not the error's.
    pub fn from_linear(linear: &LinearFactor) -> Result<Self, FactorError> {
        let rows = linear.error.len();
        if linear.jacobians.iter().any(|j| j.nrows() != rows) || linear.keys.is_empty() {
            let key = linear.keys.first().copied().unwrap_or(Key(0));
            return Err(FactorError::BadLinearization(key));
        }
        let offsets = crate::linear::offsets(linear.jacobians.iter().map(|j| j.ncols()));
        let n = offsets[offsets.len() - 1];
        let mut a = Vec::with_capacity(rows * n);
        for jacobian in &linear.jacobians {
            a.extend_from_slice(jacobian.as_slice());
        }
        let a = MatRef::from_column_major_slice(&a, rows, n);
        let mut information = vec![0.0; n * n];
        matmul(
            MatMut::from_column_major_slice_mut(&mut information, n, n),
            Accum::Replace,
            a.transpose(),
            a,
            1.0,
            Par::Seq,
        );
        let mut g = vec![0.0; n];
        matmul(
            MatMut::from_column_major_slice_mut(&mut g, n, 1),
            Accum::Replace,
            a.transpose(),
            MatRef::from_column_major_slice(linear.error.as_slice(), rows, 1),
            1.0,
            Par::Seq,
        );
        Ok(Self {
            keys: linear.keys.clone(),
            offsets,
            information,
            linear: g,
        })
    }

    /// From a raw error and its `R × C` Jacobians, one per key, whitened by `noise`;
    /// `None` where `noise` is not `R`-dimensional. Where every block has one width it is
    /// typed, for nalgebra to unroll at that size (fewer instructions than
    /// [`InformationForm::from_raw`]: docs/smoother.md).
    pub fn from_fixed<const R: usize, const C: usize, const K: usize>(
        keys: &[Key; K],
        mut error: SVector<f64, R>,
        mut jacobians: [SMatrix<f64, R, C>; K],
        noise: &NoiseModel,
    ) -> Option<Self> {
        noise.whiten_fixed(&mut error, &mut jacobians)?;
        let n = C * K;
        let mut information = vec![0.0; n * n];
        let mut linear = vec![0.0; n];
        for (a, ja) in jacobians.iter().enumerate() {
            linear[a * C..(a + 1) * C].copy_from_slice(ja.tr_mul(&error).as_slice());
            for (b, jb) in jacobians.iter().enumerate().take(a + 1) {
                // H_ab = J_aᵀ J_b, and H_ba its transpose.
                let block = ja.tr_mul(jb);
                for j in 0..C {
                    for i in 0..C {
                        information[(b * C + j) * n + a * C + i] = block[(i, j)];
                        information[(a * C + i) * n + b * C + j] = block[(i, j)];
                    }
                }
            }
        }
        Some(Self {
            keys: keys.to_vec(),
            offsets: (0..=K).map(|k| k * C).collect(),
            information,
            linear,
        })
    }

    /// From a raw error and its Jacobians (column-major, the error's `R` rows, one per key),
    /// whitened in place by `noise`, with no dynamic matrix in between; `None` where `noise`
    /// is not `R`-dimensional or a Jacobian's entries are not whole columns.
    pub fn from_raw<const R: usize>(
        keys: &[Key],
        mut error: SVector<f64, R>,
        jacobians: &mut [&mut [f64]],
        noise: &NoiseModel,
    ) -> Option<Self> {
        debug_assert_eq!(keys.len(), jacobians.len(), "a Jacobian per key");
        noise.whiten_columns(&mut error, jacobians)?;
        let offsets = crate::linear::offsets(jacobians.iter().map(|j| j.len() / R));
        let n = offsets[offsets.len() - 1];
        let columns: Vec<SVectorView<f64, R>> = jacobians
            .iter()
            .flat_map(|j| j.chunks_exact(R))
            .map(SVectorView::from_slice)
            .collect();
        // H = AᵀA column by column, its upper triangle mirrored, and g = Aᵀb.
        let linear = columns.iter().map(|a_q| a_q.dot(&error)).collect();
        let mut information = vec![0.0; n * n];
        for (q, h_q) in information.chunks_exact_mut(n).enumerate() {
            for (h_pq, a_p) in h_q.iter_mut().zip(&columns[..=q]) {
                *h_pq = a_p.dot(&columns[q]);
            }
        }
        for q in 0..n {
            for p in q + 1..n {
                information[q * n + p] = information[p * n + q];
            }
        }
        Some(Self {
            keys: keys.to_vec(),
            offsets,
            information,
            linear,
        })
    }

    /// True when `H` and `g` are finite.
    pub fn is_finite(&self) -> bool {
        self.information
            .iter()
            .chain(&self.linear)
            .all(|v| v.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{DMatrix, DVector, Vector2};

    use super::*;
    use crate::noise::RobustKernel;

    #[test]
    fn the_form_is_the_jacobians_through_the_noise_models_information() {
        let information = DMatrix::from_row_slice(2, 2, &[4.0, 1.0, 1.0, 3.0]);
        let error = Vector2::new(0.3, -1.2);
        let j = [
            DMatrix::from_row_slice(2, 3, &[1.0, 2.0, -1.0, 0.5, 0.0, 3.0]),
            DMatrix::from_row_slice(2, 2, &[-2.0, 1.0, 4.0, 1.5]),
        ];
        let columns: Vec<_> = j.iter().flat_map(|j| j.column_iter()).collect();
        let stacked = DMatrix::from_columns(&columns);
        let e = DVector::from_column_slice(error.as_slice());
        for robust in [None, Some(RobustKernel::Huber { k: 0.5 })] {
            let mut noise = NoiseModel::from_information(information.clone()).unwrap();
            let mut weight = 1.0;
            if let Some(kernel) = robust {
                noise = noise.robust(kernel).unwrap();
                weight = kernel.weight((e.transpose() * &information * &e)[0].sqrt());
            }
            // H = w JᵀΛJ and g = w JᵀΛe, whatever square root of Λ whitens them.
            let h = stacked.transpose() * &information * &stacked * weight;
            let g = stacked.transpose() * &information * &e * weight;
            let (mut j0, mut j1) = (j[0].clone(), j[1].clone());
            let jacobians = &mut [j0.as_mut_slice(), j1.as_mut_slice()];
            let keys = [Key(1), Key(2)];
            let form = InformationForm::from_raw(&keys, error, jacobians, &noise).unwrap();
            assert_eq!(form.offsets, vec![0, 3, 5]);
            let ours = form.information.iter().chain(&form.linear);
            for (a, b) in ours.zip(h.iter().chain(g.iter())) {
                assert!((a - b).abs() < 1e-12, "{a} vs {b}");
            }
        }
        // A model of another dimension is not this system's, nor are Jacobians of other rows.
        let three = NoiseModel::unit(3);
        let typed = [nalgebra::Matrix2x3::<f64>::zeros()];
        assert!(InformationForm::from_fixed(&[Key(1)], error, typed, &three).is_none());
        let six = &mut [&mut [0.0; 6][..]];
        assert!(InformationForm::from_raw(&[Key(1)], error, six, &three).is_none());
        let five = &mut [&mut [0.0; 5][..]];
        let unit = NoiseModel::unit(2);
        assert!(InformationForm::from_raw(&[Key(1)], error, five, &unit).is_none());
    }

    /// A factor on one Pose2 whose Jacobian has `columns` columns and whose error is `error`.
    struct Shaped {
        keys: [Key; 1],
        noise: NoiseModel,
        columns: usize,
        error: f64,
    }

    impl Factor for Shaped {
        fn keys(&self) -> &[Key] {
            &self.keys
        }
        fn dim(&self) -> usize {
            3
        }
        fn noise(&self) -> &NoiseModel {
            &self.noise
        }
        fn evaluate(&self, _: &Values) -> Result<(DVector<f64>, Vec<DMatrix<f64>>), FactorError> {
            let jacobian = DMatrix::identity(3, self.columns);
            Ok((DVector::repeat(3, self.error), vec![jacobian]))
        }
    }

    #[test]
    fn an_information_form_is_checked_against_its_variables() {
        let mut values = Values::new();
        values.insert(Key(3), crate::Pose2::new(0.0, 0.0, 0.0));
        let factor = |columns: usize, error: f64| Shaped {
            keys: [Key(3)],
            noise: NoiseModel::unit(3),
            columns,
            error,
        };
        assert!(checked_information(&factor(3, 1.0), &values).is_ok());
        assert_eq!(
            checked_information(&factor(2, 1.0), &values),
            Err(Unusable::Factor(FactorError::BadLinearization(Key(3))))
        );
        assert_eq!(
            checked_information(&factor(3, f64::NAN), &values),
            Err(Unusable::NotFinite(Key(3)))
        );
    }

    /// A factor on one Pose2 whose information form's linear term is one entry short.
    struct ShortLinear(Shaped);

    impl Factor for ShortLinear {
        fn keys(&self) -> &[Key] {
            self.0.keys()
        }
        fn dim(&self) -> usize {
            3
        }
        fn noise(&self) -> &NoiseModel {
            self.0.noise()
        }
        fn evaluate(
            &self,
            values: &Values,
        ) -> Result<(DVector<f64>, Vec<DMatrix<f64>>), FactorError> {
            self.0.evaluate(values)
        }
        fn linearize_information(&self, values: &Values) -> Result<InformationForm, FactorError> {
            let mut form = self.0.linearize_information(values)?;
            form.linear.pop();
            Ok(form)
        }
    }

    #[test]
    fn a_form_whose_vector_is_not_its_blocks_size_is_refused() {
        let mut values = Values::new();
        values.insert(Key(3), crate::Pose2::new(0.0, 0.0, 0.0));
        let short = ShortLinear(Shaped {
            keys: [Key(3)],
            noise: NoiseModel::unit(3),
            columns: 3,
            error: 1.0,
        });
        assert_eq!(
            checked_information(&short, &values),
            Err(Unusable::Factor(FactorError::BadLinearization(Key(3))))
        );
    }

    #[test]
    fn a_jacobian_of_another_height_than_the_error_is_refused() {
        let linear = LinearFactor {
            keys: vec![Key(4)],
            error: DVector::zeros(2),
            jacobians: vec![DMatrix::zeros(3, 3)],
        };
        assert_eq!(
            InformationForm::from_linear(&linear),
            Err(FactorError::BadLinearization(Key(4)))
        );
    }
}
