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
    /// The column-major matrix `data`, `rows × cols`.
    pub fn from_column_major(rows: usize, cols: usize, data: Vec<f64>) -> Self {
        assert_eq!(data.len(), rows * cols, "a {rows} × {cols} matrix");
        Self { rows, cols, data }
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

    /// Every entry, column by column.
    pub fn as_slice(&self) -> &[f64] {
        &self.data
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

#[cfg(test)]
mod tests {
    use super::Dense;

    #[test]
    fn blocks_are_copied() {
        // 3 × 3, column-major.
        let source = [1.0, 2.0, 3.0, 9.0, 5.0, 6.0, 9.0, 9.0, 8.0];
        let b = Dense::block(&source, 3, 1..3, 0..2);
        assert_eq!(b.nrows(), 2);
        assert_eq!([b.col(0), b.col(1)], [[2.0, 3.0], [5.0, 6.0]]);
    }
}
