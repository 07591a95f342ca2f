//! The engineered model, the paper's baseline (its Eq. 7 and 8): the Pearson correlation of
//! two submaps over their shared columns, maximised over along-track shifts; the best shift
//! in columns times the grid spacing `K` is the prediction.

use crate::pairs::SubmapImage;

/// A predicted shift and how good the match is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Registration {
    /// Where B's first column lies along A from A's first column, m.
    pub shift_m: f64,
    /// The correlation at that shift, in [-1, 1].
    pub score: f64,
}

/// The Pearson correlation of A and B over the columns they share when B's first column
/// lies at A's column `k` (negative: before A's first); `None` when they share none.
pub fn correlation(a: &SubmapImage, b: &SubmapImage, k: isize) -> Option<f64> {
    let rows = a.rows.min(b.rows);
    let (start_a, start_b) = (k.max(0) as usize, (-k).max(0) as usize);
    if start_a >= a.columns || start_b >= b.columns || rows == 0 {
        return None;
    }
    let n = (a.columns - start_a).min(b.columns - start_b);
    let (mut sa, mut sb, mut saa, mut sbb, mut sab) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for c in 0..n {
        let (ca, cb) = (a.column(start_a + c), b.column(start_b + c));
        for (&x, &y) in ca[..rows].iter().zip(&cb[..rows]) {
            let (x, y) = (f64::from(x), f64::from(y));
            sa += x;
            sb += y;
            saa += x * x;
            sbb += y * y;
            sab += x * y;
        }
    }
    let count = (n * rows) as f64;
    let cov = sab - sa * sb / count;
    let (va, vb) = (saa - sa * sa / count, sbb - sb * sb / count);
    (va > 0.0 && vb > 0.0).then(|| cov / (va * vb).sqrt())
}

/// A cost curve's best shift and its correlation; `None` for an empty curve.
pub fn peak(curve: &[(isize, f64)]) -> Option<(isize, f64)> {
    curve.iter().copied().max_by(|x, y| x.1.total_cmp(&y.1))
}

/// The engineered model's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Engineered {
    /// Shifts are searched while the submaps share at least this fraction of A's columns.
    pub min_shared: f64,
}

impl Default for Engineered {
    fn default() -> Self {
        Self { min_shared: 0.5 }
    }
}

impl Engineered {
    /// The cost curve: the correlation at every shift (B's first column at A's column `k`)
    /// that leaves enough columns shared.
    pub fn curve(&self, a: &SubmapImage, b: &SubmapImage) -> Vec<(isize, f64)> {
        self.curve_within(a, b, None)
    }

    /// The cost curve over the shifts that leave enough columns shared and lie in `window`
    /// (columns, both ends included), when one is given: where a localizer's estimate says
    /// B can be.
    pub fn curve_within(
        &self,
        a: &SubmapImage,
        b: &SubmapImage,
        window: Option<(isize, isize)>,
    ) -> Vec<(isize, f64)> {
        let (first, last) = self.shifts(a, b);
        let (first, last) = match window {
            Some((low, high)) => (first.max(low), last.min(high)),
            None => (first, last),
        };
        (first..=last)
            .filter_map(|k| correlation(a, b, k).map(|r| (k, r)))
            .collect()
    }

    /// The range of shifts (columns) that leave at least `min_shared` of A shared.
    pub fn shifts(&self, a: &SubmapImage, b: &SubmapImage) -> (isize, isize) {
        let min = ((self.min_shared * a.columns as f64).ceil() as isize).max(1);
        (min - b.columns as isize, a.columns as isize - min)
    }

    /// The shift of best correlation; `None` when no shift leaves enough shared columns.
    pub fn register(
        &self,
        a: &SubmapImage,
        b: &SubmapImage,
        resolution_m: f64,
    ) -> Option<Registration> {
        self.register_within(a, b, resolution_m, None)
    }

    /// The shift of best correlation within `window` (columns); `None` when no shift there
    /// leaves enough shared columns.
    pub fn register_within(
        &self,
        a: &SubmapImage,
        b: &SubmapImage,
        resolution_m: f64,
        window: Option<(isize, isize)>,
    ) -> Option<Registration> {
        peak(&self.curve_within(a, b, window)).map(|(k, score)| Registration {
            shift_m: k as f64 * resolution_m,
            score,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An image whose columns are a pattern that changes along track.
    fn image(columns: usize, offset: usize) -> SubmapImage {
        let rows = 16;
        let data = (0..columns)
            .flat_map(|c| {
                (0..rows).map(move |r| ((c + offset) as f32 * 0.37).sin() * (r as f32 * 0.5).cos())
            })
            .collect();
        SubmapImage {
            rows,
            sample_interval_ns: 0.2,
            columns,
            data,
        }
    }

    #[test]
    fn the_correlation_is_one_where_the_images_coincide_and_the_shift_is_found() {
        let a = image(40, 0);
        let b = image(40, 12);
        assert!((correlation(&a, &b, 12).unwrap() - 1.0).abs() < 1e-9);
        assert!(correlation(&a, &b, 3).unwrap() < 0.9);
        assert_eq!(correlation(&a, &b, 40), None);
        let found = Engineered::default().register(&a, &b, 0.02).unwrap();
        assert!((found.shift_m - 0.24).abs() < 1e-12, "{found:?}");
        // And backwards: B starting before A.
        let found = Engineered::default().register(&b, &a, 0.02).unwrap();
        assert!((found.shift_m + 0.24).abs() < 1e-12, "{found:?}");
        // A window that leaves the truth out finds the best shift inside it.
        let within = Engineered::default()
            .register_within(&a, &b, 0.02, Some((-5, 5)))
            .unwrap();
        assert!(within.shift_m.abs() <= 0.1 + 1e-12, "{within:?}");
        let empty = Engineered::default().register_within(&a, &b, 0.02, Some((80, 90)));
        assert_eq!(empty, None);
    }
}
