//! The linear step: sparse normal equations `(AᵀA + λI) δ = -Aᵀb` on faer.
//!
//! The sparsity pattern depends only on which variables each factor touches, so it, its
//! fill-reducing (AMD) ordering and its symbolic Cholesky factorisation are computed once per
//! graph, from the graph of its variables rather than of their scalars; each iteration only
//! refills the numbers and factorises them.

use std::collections::HashMap;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::prelude::*;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, SymbolicCholesky, SymmetricOrdering,
};
use faer::sparse::linalg::{amd, SupernodalThreshold};
use faer::sparse::{Pair, SparseColMat, SymbolicSparseColMat};
use faer::{Conj, Side};
use nalgebra::DVector;

use crate::factors::InformationForm;
use crate::values::{Key, Values};

/// Why the linear step failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LinearError {
    /// The normal equations are not positive definite: some direction is unconstrained.
    #[error("indeterminate system: the normal equations are not positive definite (a variable is unconstrained in some direction)")]
    NotPositiveDefinite,
    /// A factor names a variable the system does not have.
    #[error("variable {0} is not in the system")]
    UnknownKey(Key),
    /// faer could not allocate or build the matrix.
    #[error("sparse linear algebra failed: {0}")]
    Sparse(String),
    /// The factors solved are not those the system was analysed for.
    #[error("the factors are not those the system was built for")]
    OtherFactors,
    /// A factor's information form is not shaped as its variables are.
    #[error("a factor on variable {0} has blocks of other sizes than its variables'")]
    BadBlocks(Key),
}

/// Where each variable's tangent lives in the stacked vector δ.
#[derive(Debug, Clone)]
pub struct Ordering {
    offsets: HashMap<Key, (usize, usize)>,
    total: usize,
}

impl Ordering {
    /// Variables in key order.
    pub fn from_values(values: &Values) -> Self {
        let mut offsets = HashMap::with_capacity(values.len());
        let mut total = 0;
        for (key, v) in values.iter() {
            offsets.insert(key, (total, v.dim()));
            total += v.dim();
        }
        Self { offsets, total }
    }

    /// Offset and dimension of `key`.
    pub fn get(&self, key: Key) -> Option<(usize, usize)> {
        self.offsets.get(&key).copied()
    }

    /// Length of δ.
    pub fn total_dim(&self) -> usize {
        self.total
    }

    /// The same variables laid out in `order`: each variable's `(offset, dim)` here, first
    /// to last.
    fn laid_out(&self, order: &[(usize, usize)]) -> Self {
        let mut moved = HashMap::with_capacity(order.len());
        let mut total = 0;
        for &(offset, dim) in order {
            moved.insert(offset, total);
            total += dim;
        }
        let offsets = self
            .offsets
            .iter()
            .map(|(&key, &(offset, dim))| (key, (moved[&offset], dim)))
            .collect();
        Self { offsets, total }
    }
}

/// Running offsets of blocks of the given sizes, with the total last.
pub(crate) fn offsets(dims: impl Iterator<Item = usize>) -> Vec<usize> {
    let mut out = Vec::with_capacity(dims.size_hint().0 + 1);
    out.push(0);
    let mut total = 0;
    out.extend(dims.map(|d| {
        total += d;
        total
    }));
    out
}

/// `to += from`, entry by entry.
pub(crate) fn add(to: &mut [f64], from: &[f64]) {
    for (t, x) in to.iter_mut().zip(from) {
        *t += x;
    }
}

/// Where each factor's blocks go in δ: `(offset, dim)` per key, factor by factor, resolved
/// once so that refilling the matrix needs no lookup. A factor's block of another dimension
/// than its variable's is refused.
fn block_positions(
    ordering: &Ordering,
    factors: &[InformationForm],
) -> Result<Vec<(usize, usize)>, LinearError> {
    let mut positions = Vec::new();
    for f in factors {
        let first = f.keys.first().copied().unwrap_or(Key(0));
        if !shaped(f) {
            return Err(LinearError::BadBlocks(first));
        }
        for (k, &key) in f.keys.iter().enumerate() {
            let (offset, dim) = ordering.get(key).ok_or(LinearError::UnknownKey(key))?;
            if f.offsets[k + 1] - f.offsets[k] != dim {
                return Err(LinearError::BadBlocks(key));
            }
            positions.push((offset, dim));
        }
    }
    Ok(positions)
}

/// True when a form has an offset per key and one more, and a matrix and vector of the
/// size its offsets end at.
fn shaped(f: &InformationForm) -> bool {
    let n = f.linear.len();
    f.offsets.len() == f.keys.len() + 1
        && f.offsets.last() == Some(&n)
        && f.information.len() == n * n
}

/// Each factor with its blocks' places in δ (`positions`, as [`block_positions`] gave them).
fn with_blocks<'a>(
    factors: &'a [InformationForm],
    positions: &'a [(usize, usize)],
) -> impl Iterator<Item = (&'a InformationForm, &'a [(usize, usize)])> {
    let mut at = 0;
    factors.iter().map(move |f| {
        let blocks = &positions[at..at + f.keys.len()];
        at += f.keys.len();
        (f, blocks)
    })
}

/// Visits the lower triangle of `AᵀA` factor by factor and block column by block column,
/// always in the same order: each block column's entries on and below the diagonal as one
/// run of rows, `(first row, column, entries)`.
fn for_each_run(
    positions: &[(usize, usize)],
    factors: &[InformationForm],
    mut run: impl FnMut(usize, usize, &[f64]),
) {
    for (f, blocks) in with_blocks(factors, positions) {
        let n = f.linear.len();
        for (&fa, &(oa, da)) in f.offsets.iter().zip(blocks) {
            for (&fb, &(ob, db)) in f.offsets.iter().zip(blocks) {
                if ob > oa {
                    continue;
                }
                for j in 0..db {
                    let column = &f.information[(fb + j) * n..(fb + j + 1) * n];
                    let first = if oa == ob { j } else { 0 };
                    run(oa + first, ob + j, &column[fa + first..fa + da]);
                }
            }
        }
    }
}

/// Which variables share a factor: the lower triangle of a symmetric pattern over the
/// variables in δ's order, each with itself. A variable's entries share their pattern, so
/// the scalar system's pattern and ordering follow from this one, which has a 36th of the
/// entries for poses in 3-D (6×6 blocks).
struct VariableGraph {
    // Each variable's (offset, dim) in δ, by offset.
    variables: Vec<(usize, usize)>,
    pattern: SymbolicSparseColMat<usize>,
}

impl VariableGraph {
    fn new(
        ordering: &Ordering,
        factors: &[InformationForm],
        positions: &[(usize, usize)],
    ) -> Result<Self, LinearError> {
        let mut variables: Vec<(usize, usize)> = ordering.offsets.values().copied().collect();
        variables.sort_unstable();
        let index = |offset: usize| variables.partition_point(|&(o, _)| o < offset);
        let mut pairs: Vec<_> = (0..variables.len()).map(|v| Pair::new(v, v)).collect();
        for (_, blocks) in with_blocks(factors, positions) {
            for &(oa, _) in blocks {
                for &(ob, _) in blocks.iter().filter(|&&(ob, _)| ob <= oa) {
                    pairs.push(Pair::new(index(oa), index(ob)));
                }
            }
        }
        let m = variables.len();
        let (pattern, _) = SymbolicSparseColMat::try_new_from_indices(m, m, &pairs)
            .map_err(|e| LinearError::Sparse(format!("{e:?}")))?;
        Ok(Self { variables, pattern })
    }

    /// The variables sharing a factor with variable `v`, from `v` on.
    fn below(&self, v: usize) -> &[usize] {
        let (col_ptr, row_idx) = (self.pattern.col_ptr(), self.pattern.row_idx());
        &row_idx[col_ptr[v]..col_ptr[v + 1]]
    }

    /// The lower triangle of `AᵀA`'s pattern, `n` by `n`: every entry of each pair's block.
    fn scalar_pattern(&self, n: usize) -> SymbolicSparseColMat<usize> {
        let (mut col_ptr, mut row_idx) = (vec![0], Vec::new());
        for (b, &(_, db)) in self.variables.iter().enumerate() {
            for j in 0..db {
                for &a in self.below(b) {
                    let (oa, da) = self.variables[a];
                    let first = if a == b { j } else { 0 };
                    row_idx.extend(oa + first..oa + da);
                }
                col_ptr.push(row_idx.len());
            }
        }
        SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx)
    }

    /// The variables' `(offset, dim)` in their fill-reducing order, by AMD.
    fn amd(&self) -> Result<Vec<(usize, usize)>, LinearError> {
        let m = self.variables.len();
        let (mut order, mut order_inv) = (vec![0usize; m], vec![0usize; m]);
        let nnz = self.pattern.row_idx().len();
        let mut scratch = MemBuffer::new(amd::order_scratch::<usize>(m, nnz));
        amd::order(
            &mut order,
            &mut order_inv,
            self.pattern.as_ref(),
            amd::Control::default(),
            MemStack::new(&mut scratch),
        )
        .map_err(|e| LinearError::Sparse(format!("{e:?}")))?;
        Ok(order.iter().map(|&v| self.variables[v]).collect())
    }
}

/// Where each run [`for_each_run`] visits starts among the values of `pattern`: a
/// variable's rows are consecutive in every column, sorted.
fn run_slots(
    pattern: &SymbolicSparseColMat<usize>,
    positions: &[(usize, usize)],
    factors: &[InformationForm],
) -> Vec<usize> {
    let (col_ptr, row_idx) = (pattern.col_ptr(), pattern.row_idx());
    let mut slots = Vec::new();
    for_each_run(positions, factors, |i, j, _| {
        let (start, end) = (col_ptr[j], col_ptr[j + 1]);
        let row = row_idx[start..end].binary_search(&i);
        slots.push(start + row.expect("the pattern holds every run"));
    });
    slots
}

/// The symbolic Cholesky factorisation of the lower-triangular `pattern`, unpermuted.
fn symbolic_cholesky(
    pattern: &SymbolicSparseColMat<usize>,
) -> Result<SymbolicCholesky<usize>, LinearError> {
    // Pose graphs are chains of 3×3 or 6×6 blocks: the supernodal factorisation's dense
    // kernels beat the simplicial one that faer's heuristic picks for such sparse factors.
    let params = CholeskySymbolicParams {
        supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL,
        ..Default::default()
    };
    // Unpermuted, faer's analysis reads the upper triangle (whatever side it is told).
    let upper = pattern
        .as_ref()
        .transpose()
        .to_col_major()
        .map_err(|e| LinearError::Sparse(format!("{e:?}")))?;
    factorize_symbolic_cholesky(
        upper.as_ref(),
        Side::Upper,
        SymmetricOrdering::Identity,
        params,
    )
    .map_err(|e| LinearError::Sparse(format!("{e:?}")))
}

/// The normal equations of one graph structure, with their symbolic factorisation.
pub struct NormalEquations {
    ordering: Ordering,
    // The factors' keys and their blocks' places in δ, factor by factor, as `new` found
    // them (flat, for `solve` to check at the speed of a scan).
    keys: Vec<Key>,
    positions: Vec<(usize, usize)>,
    // The matrix, its pattern fixed; the `k`th run visited starts at `slots[k]` of its
    // values.
    matrix: SparseColMat<usize, f64>,
    slots: Vec<usize>,
    symbolic: SymbolicCholesky<usize>,
    // The factor's numbers and the scratch of factorising and solving, kept across iterations.
    factor: Vec<f64>,
    scratch: MemBuffer,
}

impl NormalEquations {
    /// Analyses the structure of `factors` (linearised anywhere: only their keys and block
    /// sizes matter). δ is laid out again, in the fill-reducing order, so that the matrix is
    /// factorised as it is filled, with no permuted copy.
    pub fn new(ordering: Ordering, factors: &[InformationForm]) -> Result<Self, LinearError> {
        let positions = block_positions(&ordering, factors)?;
        let order = VariableGraph::new(&ordering, factors, &positions)?.amd()?;
        let ordering = ordering.laid_out(&order);
        let n = ordering.total_dim();
        let positions = block_positions(&ordering, factors)?;
        let pattern = VariableGraph::new(&ordering, factors, &positions)?.scalar_pattern(n);
        let slots = run_slots(&pattern, &positions, factors);
        let symbolic = symbolic_cholesky(&pattern)?;
        let par = faer::get_global_parallelism();
        let scratch = MemBuffer::new(
            symbolic
                .factorize_numeric_llt_scratch::<f64>(par, Default::default())
                .or(symbolic.solve_in_place_scratch::<f64>(1, par)),
        );
        let nnz = pattern.row_idx().len();
        Ok(Self {
            ordering,
            keys: factors
                .iter()
                .flat_map(|f| f.keys.iter().copied())
                .collect(),
            positions,
            matrix: SparseColMat::new(pattern, vec![0.0; nnz]),
            slots,
            factor: vec![0.0; symbolic.len_val()],
            symbolic,
            scratch,
        })
    }

    /// The ordering of δ.
    pub fn ordering(&self) -> &Ordering {
        &self.ordering
    }

    /// Solves `(AᵀA + λI) δ = -Aᵀb` for factors linearised at the current values: the
    /// factors `new` analysed, in its order (others are refused).
    pub fn solve(
        &mut self,
        factors: &[InformationForm],
        lambda: f64,
    ) -> Result<DVector<f64>, LinearError> {
        // The same keys with blocks of the same sizes are the same places in δ.
        let mut at = 0;
        let same = factors.iter().all(|f| {
            let range = at..at + f.keys.len();
            at = range.end;
            let sizes = f.offsets.windows(2).map(|o| o[1].wrapping_sub(o[0]));
            let blocks = self.positions.get(range.clone()).unwrap_or_default();
            shaped(f)
                && self.keys.get(range) == Some(&f.keys[..])
                && sizes.eq(blocks.iter().map(|&(_, dim)| dim))
        });
        if !same || at != self.keys.len() {
            return Err(LinearError::OtherFactors);
        }
        let n = self.ordering.total_dim();
        let (pattern, values) = self.matrix.parts_mut();
        values.fill(0.0);
        let mut slots = self.slots.iter();
        for_each_run(&self.positions, factors, |_, _, run| {
            let start = *slots.next().expect("a slot per run");
            add(&mut values[start..start + run.len()], run);
        });
        // The diagonal leads each column of the lower triangle.
        for &start in &pattern.col_ptr()[..n] {
            values[start] += lambda;
        }
        let par = faer::get_global_parallelism();
        let llt = self
            .symbolic
            .factorize_numeric_llt::<f64>(
                &mut self.factor,
                self.matrix.as_ref(),
                Side::Lower,
                LltRegularization::default(),
                par,
                MemStack::new(&mut self.scratch),
                Default::default(),
            )
            .map_err(|_| LinearError::NotPositiveDefinite)?;
        let mut rhs = Col::<f64>::zeros(n);
        for (f, blocks) in with_blocks(factors, &self.positions) {
            for (&fa, &(offset, dim)) in f.offsets.iter().zip(blocks) {
                for i in 0..dim {
                    rhs[offset + i] -= f.linear[fa + i];
                }
            }
        }
        llt.solve_in_place_with_conj(
            Conj::No,
            rhs.as_mat_mut(),
            par,
            MemStack::new(&mut self.scratch),
        );
        let delta = DVector::from_iterator(n, rhs.iter().copied());
        if delta.iter().any(|v| !v.is_finite()) {
            return Err(LinearError::NotPositiveDefinite);
        }
        Ok(delta)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::variables::Pose2;

    #[test]
    fn a_form_shaped_otherwise_than_its_variables_is_refused() {
        let mut values = Values::new();
        values.insert(Key(1), Pose2::new(0.0, 0.0, 0.0));
        let form = |offsets: Vec<usize>, n: usize| InformationForm {
            keys: vec![Key(1)],
            offsets,
            information: vec![0.0; n * n],
            linear: vec![0.0; n],
        };
        let ordering = || Ordering::from_values(&values);
        assert!(NormalEquations::new(ordering(), &[form(vec![0, 3], 3)]).is_ok());
        for bad in [form(vec![0, 2], 2), form(vec![0, 3], 2), form(vec![0], 3)] {
            let refused = NormalEquations::new(ordering(), &[bad]).err();
            assert_eq!(refused, Some(LinearError::BadBlocks(Key(1))));
        }
    }

    #[test]
    fn solving_other_factors_than_those_analysed_is_refused() {
        let mut values = Values::new();
        for k in 1..=3 {
            values.insert(Key(k), Pose2::new(0.0, 0.0, 0.0));
        }
        let form = |keys: &[u64]| {
            let n = 3 * keys.len();
            let mut information = vec![0.0; n * n];
            for i in 0..n {
                information[i * n + i] = 1.0;
            }
            InformationForm {
                keys: keys.iter().map(|&k| Key(k)).collect(),
                offsets: (0..=keys.len()).map(|k| 3 * k).collect(),
                information,
                linear: vec![0.0; n],
            }
        };
        let analysed = [form(&[1, 2]), form(&[3])];
        let mut system = NormalEquations::new(Ordering::from_values(&values), &analysed).unwrap();
        assert!(system.solve(&analysed, 0.0).is_ok());
        // The same keys and offsets, one after the other, split otherwise between the
        // factors (each form sized by its offsets).
        let mut first = form(&[1, 2]);
        first.keys.pop();
        let mut second = form(&[2, 3]);
        second.offsets.pop();
        second.information.truncate(9);
        second.linear.truncate(3);
        let regrouped = [first, second];
        for other in [&regrouped[..], &analysed[..1]] {
            assert_eq!(
                system.solve(other, 0.0).err(),
                Some(LinearError::OtherFactors)
            );
        }
    }
}
