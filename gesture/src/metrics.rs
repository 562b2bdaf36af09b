//! Classification metrics: confusion matrix, accuracy and macro-averaged F1.

use serde::{Deserialize, Serialize};

/// A confusion matrix: `counts[true][predicted]`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Confusion {
    /// Counts, rows are the true class, columns the prediction.
    pub counts: Vec<Vec<u32>>,
}

impl Confusion {
    /// An empty `classes x classes` matrix.
    pub fn new(classes: usize) -> Confusion {
        Confusion {
            counts: vec![vec![0; classes]; classes],
        }
    }

    /// Counts one prediction (out-of-range indices are ignored).
    pub fn add(&mut self, truth: usize, predicted: usize) {
        let n = self.counts.len();
        if truth < n && predicted < n {
            self.counts[truth][predicted] += 1;
        }
    }

    /// Number of samples.
    pub fn total(&self) -> u32 {
        self.counts.iter().flatten().sum()
    }

    /// Fraction correct (0 when empty).
    pub fn accuracy(&self) -> f64 {
        let total = self.total();
        if total == 0 {
            return 0.0;
        }
        let diag: u32 = (0..self.counts.len()).map(|i| self.counts[i][i]).sum();
        f64::from(diag) / f64::from(total)
    }

    /// F1 averaged over the classes that occur in the truth or the predictions
    /// (scikit-learn's `f1_score(average="macro")` over the present labels).
    pub fn macro_f1(&self) -> f64 {
        let n = self.counts.len();
        let mut sum = 0.0;
        let mut present = 0;
        for c in 0..n {
            let tp = f64::from(self.counts[c][c]);
            let row: u32 = self.counts[c].iter().sum();
            let col: u32 = (0..n).map(|r| self.counts[r][c]).sum();
            if row == 0 && col == 0 {
                continue;
            }
            present += 1;
            let denom = f64::from(row) + f64::from(col);
            if denom > 0.0 {
                sum += 2.0 * tp / denom;
            }
        }
        if present == 0 {
            0.0
        } else {
            sum / f64::from(present)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_match_hand_computed_values() {
        // truth 0 0 1 1 2 ; predicted 0 1 1 1 0
        let mut c = Confusion::new(3);
        for (t, p) in [(0, 0), (0, 1), (1, 1), (1, 1), (2, 0)] {
            c.add(t, p);
        }
        assert!((c.accuracy() - 0.6).abs() < 1e-12);
        // F1: class0 2*1/(2+2)=0.5, class1 2*2/(2+3)=0.8, class2 0 -> 0.4333
        assert!((c.macro_f1() - 1.3 / 3.0).abs() < 1e-12);
        assert_eq!(c.total(), 5);
        c.add(7, 0);
        assert_eq!(c.total(), 5);
    }
}
