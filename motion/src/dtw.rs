//! Multivariate dynamic time warping with a Sakoe-Chiba band, and the 1-NN DTW classifier
//! used as the baseline.
//!
//! ```text
//!  D(i,j) = |aᵢ − bⱼ|² + min(D(i−1,j), D(i,j−1), D(i−1,j−1)),   |i·m/n − j| ≤ w
//!  1-NN: label of argmin_train D(n,m)  (early abandoning once a row exceeds the best so far)
//! ```
//!
//! "Dependent" DTW: one warping path for all dimensions, squared Euclidean frame cost. Written
//! here because it is a dozen lines and needs the early abandoning of the 1-NN search.

use nalgebra::DMatrix;

use crate::error::{MotionError, Result, check_sequence};

/// Window of a DTW computation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DtwParams {
    /// Sakoe-Chiba band half-width as a fraction of the longer length (0 = Euclidean on the
    /// diagonal, 1 = unconstrained). The band always covers the length difference.
    pub window: f64,
}

impl Default for DtwParams {
    fn default() -> Self {
        Self { window: 0.1 }
    }
}

impl DtwParams {
    /// Validates the parameters.
    pub fn check(&self) -> Result<()> {
        if !(self.window.is_finite() && (0.0..=1.0).contains(&self.window)) {
            return Err(MotionError::InvalidParam(
                "DTW window must be in [0, 1]".into(),
            ));
        }
        Ok(())
    }

    /// Sum of squared frame distances along the best warping path (rows = frames).
    pub fn distance(&self, a: &DMatrix<f64>, b: &DMatrix<f64>) -> Result<f64> {
        self.check()?;
        check_sequence(a, a.ncols(), "DTW")?;
        check_sequence(b, a.ncols(), "DTW")?;
        Ok(self.distance_bounded(a, b, f64::INFINITY))
    }

    /// DTW that stops early (returning +inf) once the cost must exceed `bound`.
    fn distance_bounded(&self, a: &DMatrix<f64>, b: &DMatrix<f64>, bound: f64) -> f64 {
        let (n, m) = (a.nrows(), b.nrows());
        let dim = a.ncols();
        let w = ((self.window * n.max(m) as f64).ceil() as usize).max(n.abs_diff(m));
        let mut prev = vec![f64::INFINITY; m + 1];
        let mut cur = vec![f64::INFINITY; m + 1];
        prev[0] = 0.0;
        for i in 1..=n {
            cur.fill(f64::INFINITY);
            // Band centred on the diagonal scaled to the two lengths.
            let centre = (i * m) / n;
            let lo = centre.saturating_sub(w).max(1);
            let hi = (centre + w).min(m);
            let mut row_min = f64::INFINITY;
            for j in lo..=hi {
                let mut c = 0.0;
                for d in 0..dim {
                    let e = a[(i - 1, d)] - b[(j - 1, d)];
                    c += e * e;
                }
                let best = prev[j - 1].min(prev[j]).min(cur[j - 1]);
                let v = c + best;
                cur[j] = v;
                row_min = row_min.min(v);
            }
            if row_min > bound {
                return f64::INFINITY;
            }
            core::mem::swap(&mut prev, &mut cur);
        }
        prev[m]
    }

    /// Label of the training sequence nearest to `x` under DTW (ties: the first).
    pub fn nearest(
        &self,
        train: &[DMatrix<f64>],
        labels: &[usize],
        x: &DMatrix<f64>,
    ) -> Result<usize> {
        self.check()?;
        if train.is_empty() || train.len() != labels.len() {
            return Err(MotionError::InvalidData(
                "1-NN needs a non-empty training set with one label per sequence".into(),
            ));
        }
        check_sequence(x, train[0].ncols(), "1-NN DTW")?;
        let mut best = f64::INFINITY;
        let mut label = labels[0];
        for (s, &l) in train.iter().zip(labels) {
            check_sequence(s, x.ncols(), "1-NN DTW training")?;
            let d = self.distance_bounded(s, x, best);
            if d < best {
                best = d;
                label = l;
            }
        }
        if !best.is_finite() {
            // every distance overflowed: the first label would be no nearest neighbour
            return Err(MotionError::Numerical(
                "1-NN DTW: every distance overflows (values too large)".into(),
            ));
        }
        Ok(label)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warping_absorbs_a_time_shift_and_unequal_lengths() {
        let a = DMatrix::from_row_slice(5, 1, &[0.0, 0.0, 1.0, 2.0, 1.0]);
        let b = DMatrix::from_row_slice(6, 1, &[0.0, 1.0, 2.0, 2.0, 1.0, 1.0]);
        let full = DtwParams { window: 1.0 };
        assert!(full.distance(&a, &b).unwrap() < 1e-12);
        assert_eq!(full.distance(&a, &a).unwrap(), 0.0);
        // Diagonal only (band 0 widened to the length difference) costs more.
        let c = DMatrix::from_row_slice(5, 1, &[0.0, 1.0, 2.0, 1.0, 0.0]);
        assert!(
            DtwParams { window: 0.0 }.distance(&a, &c).unwrap() > full.distance(&a, &c).unwrap()
        );
    }

    #[test]
    fn nearest_neighbour_picks_the_closer_class() {
        let up = DMatrix::from_fn(8, 2, |t, d| t as f64 * (d as f64 + 1.0));
        let down = DMatrix::from_fn(8, 2, |t, d| -(t as f64) * (d as f64 + 1.0));
        let probe = DMatrix::from_fn(9, 2, |t, d| 0.9 * t as f64 * (d as f64 + 1.0));
        let p = DtwParams::default();
        assert_eq!(
            p.nearest(&[up.clone(), down.clone()], &[3, 7], &probe)
                .unwrap(),
            3
        );
        assert!(p.nearest(&[up], &[1], &DMatrix::zeros(4, 3)).is_err());
        assert!(DtwParams { window: 2.0 }.check().is_err());
    }

    #[test]
    fn nearest_neighbour_of_overflowing_distances_is_an_error() {
        // both distances are infinite: label 0 came back though label 1's sequence is nearer
        let a = DMatrix::from_element(4, 1, 1e200);
        let b = DMatrix::from_element(4, 1, 2e200);
        let x = DMatrix::from_element(4, 1, 1.9e200);
        let p = DtwParams::default();
        assert_eq!(p.distance(&b, &x).unwrap(), f64::INFINITY);
        assert!(matches!(
            p.nearest(&[a, b], &[0, 1], &x),
            Err(MotionError::Numerical(_))
        ));
    }
}
