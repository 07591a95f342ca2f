//! Small dense matrices on an ordinary `Vec`, viewed as faer matrices for the kernels.
//! (faer's own `Mat` is over-aligned, and an update makes and drops thousands of small
//! matrices; the system allocator serves plain ones several times faster.)

use std::ops::Range;

use faer::{MatMut, MatRef};

/// A column-major matrix.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Dense {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

impl Dense {
    /// Zeros.
    pub fn zeros(rows: usize, cols: usize) -> Self {
        Self {
            rows,
            cols,
            data: vec![0.0; rows * cols],
        }
    }

    /// A copy of the block `rows × cols` of the column-major matrix `source` whose columns
    /// are `stride` apart.
    pub fn block(source: &[f64], stride: usize, rows: Range<usize>, cols: Range<usize>) -> Self {
        let mut data = Vec::with_capacity(rows.len() * cols.len());
        for j in cols.clone() {
            data.extend_from_slice(&source[j * stride + rows.start..j * stride + rows.end]);
        }
        Self {
            rows: rows.len(),
            cols: cols.len(),
            data,
        }
    }

    /// A copy of the block `rows × cols`.
    pub fn sub(&self, rows: Range<usize>, cols: Range<usize>) -> Self {
        Self::block(&self.data, self.rows, rows, cols)
    }

    /// Rows.
    pub fn nrows(&self) -> usize {
        self.rows
    }

    /// Columns.
    pub fn ncols(&self) -> usize {
        self.cols
    }

    /// Column `j`.
    pub fn col(&self, j: usize) -> &[f64] {
        &self.data[j * self.rows..(j + 1) * self.rows]
    }

    /// Column `j`, to change.
    pub fn col_mut(&mut self, j: usize) -> &mut [f64] {
        &mut self.data[j * self.rows..(j + 1) * self.rows]
    }

    /// A faer view.
    pub fn as_ref(&self) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice(&self.data, self.rows, self.cols)
    }

    /// A faer view, to change.
    pub fn as_mut(&mut self) -> MatMut<'_, f64> {
        MatMut::from_column_major_slice_mut(&mut self.data, self.rows, self.cols)
    }
}

/// A column vector's faer view.
pub(crate) fn column(v: &[f64]) -> MatRef<'_, f64> {
    MatRef::from_column_major_slice(v, v.len(), 1)
}

/// A column vector's faer view, to change.
pub(crate) fn column_mut(v: &mut [f64]) -> MatMut<'_, f64> {
    let n = v.len();
    MatMut::from_column_major_slice_mut(v, n, 1)
}
