//! Maximum-entropy classifier: multinomial logistic regression on sparse TF-IDF rows, with
//! temperature scaling for calibrated confidence.
//!
//! ```text
//!  x (sparse, L2 = 1) ──> z_c = b_c + Σ_f W[c,f] x_f ──> p = softmax(z / T)
//!  fit:        minimise  mean_i -ln p(y_i | x_i)  +  l2/2 ||W||²      (T = 1; full-batch Adam)
//!  calibrate:  choose T minimising the NLL on a validation split       (golden section on ln T)
//! ```
//!
//! Written here instead of `linfa-logistic`: that crate works on dense `ndarray` matrices and
//! pulls in `ndarray` + `argmin` (a long build on this two-core machine), while the inputs here
//! are sparse (a dozen non-zeros out of thousands of features) and the problem is small. The fit
//! is full-batch with a fixed iteration count and a fixed summation order, so the same corpus and
//! parameters give the same weights bit for bit; no random numbers are involved (the weights start
//! at zero, which is fine for a convex objective). Weights are rounded to 1e-4 after fitting so
//! that the model stored as JSON is exactly the model that was evaluated.

use serde::{Deserialize, Serialize};

use crate::IntentError;
use crate::tfidf::SparseRow;

/// Most classes a model may have.
pub const MAX_CLASSES: usize = 64;

/// Parameters of the fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MaxEntParams {
    /// L2 penalty on the weights (not on the biases).
    pub l2: f64,
    /// Full-batch Adam iterations.
    pub iterations: usize,
    /// Adam step size.
    pub learning_rate: f64,
}

impl Default for MaxEntParams {
    fn default() -> Self {
        MaxEntParams {
            l2: 1e-4,
            iterations: 300,
            learning_rate: 0.1,
        }
    }
}

impl MaxEntParams {
    /// Checks the parameters.
    pub fn check(&self) -> Result<(), IntentError> {
        if !(self.l2.is_finite() && self.l2 >= 0.0) {
            return Err(IntentError::InvalidParam(
                "l2 must be finite and >= 0".into(),
            ));
        }
        if self.iterations == 0 || self.iterations > 100_000 {
            return Err(IntentError::InvalidParam(
                "iterations must be 1 to 100000".into(),
            ));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(IntentError::InvalidParam(
                "learning_rate must be > 0".into(),
            ));
        }
        Ok(())
    }

    /// Fits the classifier on rows `x` with labels `y` (class indices below `n_classes`).
    pub fn fit(
        &self,
        x: &[SparseRow],
        y: &[usize],
        n_classes: usize,
        n_features: usize,
    ) -> Result<MaxEnt, IntentError> {
        self.check()?;
        if x.is_empty() || x.len() != y.len() {
            return Err(IntentError::Data(format!(
                "need as many labels as rows and at least one row (rows {}, labels {})",
                x.len(),
                y.len()
            )));
        }
        if !(2..=MAX_CLASSES).contains(&n_classes) {
            return Err(IntentError::Data(format!(
                "need 2 to {MAX_CLASSES} classes"
            )));
        }
        if y.iter().any(|&c| c >= n_classes) {
            return Err(IntentError::Data("a label is not a class index".into()));
        }
        if x.iter()
            .flatten()
            .any(|&(f, v)| f as usize >= n_features || !v.is_finite())
        {
            return Err(IntentError::Data(
                "a feature index is out of range or not finite".into(),
            ));
        }
        let c = n_classes;
        let nw = c * n_features;
        let mut w = vec![0.0f64; nw];
        let mut b = vec![0.0f64; c];
        let (mut mw, mut vw) = (vec![0.0f64; nw], vec![0.0f64; nw]);
        let (mut mb, mut vb) = (vec![0.0f64; c], vec![0.0f64; c]);
        let mut gw = vec![0.0f64; nw];
        let mut gb = vec![0.0f64; c];
        let mut z = vec![0.0f64; c];
        let inv_n = 1.0 / x.len() as f64;
        let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8f64);
        for it in 1..=self.iterations {
            gw.iter_mut().for_each(|g| *g = 0.0);
            gb.iter_mut().for_each(|g| *g = 0.0);
            for (row, &yi) in x.iter().zip(y) {
                logits_into(&w, &b, n_features, row, &mut z);
                softmax_in_place(&mut z);
                z[yi] -= 1.0;
                for k in 0..c {
                    let g = z[k] * inv_n;
                    gb[k] += g;
                    let base = k * n_features;
                    for &(f, v) in row {
                        gw[base + f as usize] += g * v;
                    }
                }
            }
            let lr_t =
                self.learning_rate * (1.0 - b2.powi(it as i32)).sqrt() / (1.0 - b1.powi(it as i32));
            for i in 0..nw {
                let g = gw[i] + self.l2 * w[i];
                mw[i] = b1 * mw[i] + (1.0 - b1) * g;
                vw[i] = b2 * vw[i] + (1.0 - b2) * g * g;
                w[i] -= lr_t * mw[i] / (vw[i].sqrt() + eps);
            }
            for k in 0..c {
                let g = gb[k];
                mb[k] = b1 * mb[k] + (1.0 - b1) * g;
                vb[k] = b2 * vb[k] + (1.0 - b2) * g * g;
                b[k] -= lr_t * mb[k] / (vb[k].sqrt() + eps);
            }
        }
        let round = |v: f64| ((v * 1e4).round() / 1e4) as f32;
        Ok(MaxEnt {
            n_classes: c,
            n_features,
            weights: w.into_iter().map(round).collect(),
            bias: b.into_iter().map(round).collect(),
            temperature: 1.0,
        })
    }
}

fn logits_into(w: &[f64], b: &[f64], nf: usize, row: &SparseRow, z: &mut [f64]) {
    for (k, zk) in z.iter_mut().enumerate() {
        let base = k * nf;
        let mut s = b[k];
        for &(f, v) in row {
            s += w[base + f as usize] * v;
        }
        *zk = s;
    }
}

fn softmax_in_place(z: &mut [f64]) {
    let m = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut s = 0.0;
    for v in z.iter_mut() {
        *v = (*v - m).exp();
        s += *v;
    }
    for v in z.iter_mut() {
        *v /= s;
    }
}

/// A fitted multinomial logistic regression.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MaxEnt {
    n_classes: usize,
    n_features: usize,
    /// Class-major weights: `weights[c * n_features + f]`.
    weights: Vec<f32>,
    bias: Vec<f32>,
    temperature: f64,
}

impl MaxEnt {
    /// Checks a deserialised model.
    pub fn check(&self) -> Result<(), IntentError> {
        // (checked: a model file's n_features of 2^60 overflowed the product, a panic in
        // debug builds, and in release wrapped to 0, the length of no weights)
        if !(2..=MAX_CLASSES).contains(&self.n_classes)
            || self.n_classes.checked_mul(self.n_features) != Some(self.weights.len())
            || self.bias.len() != self.n_classes
        {
            return Err(IntentError::Model(
                "classifier dimensions do not match".into(),
            ));
        }
        if self
            .weights
            .iter()
            .chain(&self.bias)
            .any(|v| !v.is_finite())
            || !(self.temperature.is_finite() && self.temperature > 0.0)
        {
            return Err(IntentError::Model(
                "classifier values must be finite".into(),
            ));
        }
        Ok(())
    }

    /// Number of classes.
    pub fn n_classes(&self) -> usize {
        self.n_classes
    }

    /// Number of input features.
    pub fn n_features(&self) -> usize {
        self.n_features
    }

    /// The calibration temperature (1 before calibration).
    pub fn temperature(&self) -> f64 {
        self.temperature
    }

    /// Raw logits of one row (features beyond the model's are ignored).
    pub fn logits(&self, row: &SparseRow) -> Vec<f64> {
        let nf = self.n_features;
        (0..self.n_classes)
            .map(|k| {
                let base = k * nf;
                let mut s = f64::from(self.bias[k]);
                for &(f, v) in row {
                    if (f as usize) < nf {
                        s += f64::from(self.weights[base + f as usize]) * v;
                    }
                }
                s
            })
            .collect()
    }

    /// Calibrated class probabilities of one row.
    pub fn predict_proba(&self, row: &SparseRow) -> Vec<f64> {
        let mut z = self.logits(row);
        for v in &mut z {
            *v /= self.temperature;
        }
        softmax_in_place(&mut z);
        z
    }

    /// Mean negative log-likelihood at temperature `t`.
    fn nll(logits: &[Vec<f64>], y: &[usize], t: f64) -> f64 {
        let mut s = 0.0;
        let mut z = Vec::new();
        for (l, &yi) in logits.iter().zip(y) {
            z.clear();
            z.extend(l.iter().map(|v| v / t));
            let m = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let lse = m + z.iter().map(|v| (v - m).exp()).sum::<f64>().ln();
            s += lse - z[yi];
        }
        s / logits.len().max(1) as f64
    }

    /// Temperature scaling: sets the temperature minimising the NLL on a validation split
    /// (searched in `[0.05, 20]`) and returns it.
    pub fn calibrate(&mut self, x: &[SparseRow], y: &[usize]) -> Result<f64, IntentError> {
        if x.is_empty() || x.len() != y.len() || y.iter().any(|&c| c >= self.n_classes) {
            return Err(IntentError::Data("calibration needs labelled rows".into()));
        }
        let logits: Vec<Vec<f64>> = x.iter().map(|r| self.logits(r)).collect();
        let (mut lo, mut hi) = (0.05f64.ln(), 20.0f64.ln());
        let g = (5.0f64.sqrt() - 1.0) / 2.0;
        let mut a = hi - g * (hi - lo);
        let mut bb = lo + g * (hi - lo);
        let mut fa = Self::nll(&logits, y, a.exp());
        let mut fb = Self::nll(&logits, y, bb.exp());
        for _ in 0..60 {
            if fa < fb {
                hi = bb;
                bb = a;
                fb = fa;
                a = hi - g * (hi - lo);
                fa = Self::nll(&logits, y, a.exp());
            } else {
                lo = a;
                a = bb;
                fa = fb;
                bb = lo + g * (hi - lo);
                fb = Self::nll(&logits, y, bb.exp());
            }
        }
        self.temperature = ((lo + hi) / 2.0).exp();
        Ok(self.temperature)
    }

    /// Mean NLL of labelled rows at the current temperature.
    pub fn mean_nll(&self, x: &[SparseRow], y: &[usize]) -> f64 {
        let logits: Vec<Vec<f64>> = x.iter().map(|r| self.logits(r)).collect();
        Self::nll(&logits, y, self.temperature)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_model_whose_dimensions_overflow_is_refused() {
        // 16 classes x 2^60 features is 2^64: the check's product overflowed
        let json = format!(
            r#"{{"n_classes":16,"n_features":{},"weights":[],"bias":[{}],"temperature":1.0}}"#,
            1u64 << 60,
            vec!["0.0"; 16].join(",")
        );
        let m: MaxEnt = serde_json::from_str(&json).unwrap();
        assert!(matches!(m.check(), Err(IntentError::Model(_))));
    }

    fn toy() -> (Vec<SparseRow>, Vec<usize>) {
        // class 0 has feature 0, class 1 feature 1, class 2 feature 2; feature 3 is noise
        let mut x = Vec::new();
        let mut y = Vec::new();
        for i in 0..60 {
            let c = i % 3;
            let mut row = vec![(c as u32, 0.9)];
            if i % 4 == 0 {
                row.push((3, 0.43));
            }
            x.push(row);
            y.push(c);
        }
        (x, y)
    }

    #[test]
    fn learns_separable_classes_deterministically() {
        let (x, y) = toy();
        let p = MaxEntParams {
            iterations: 200,
            ..MaxEntParams::default()
        };
        let m = p.fit(&x, &y, 3, 4).unwrap();
        m.check().unwrap();
        for (r, &c) in x.iter().zip(&y) {
            let pr = m.predict_proba(r);
            let best = (0..3).max_by(|&a, &b| pr[a].total_cmp(&pr[b])).unwrap();
            assert_eq!(best, c);
            assert!((pr.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        }
        let again = p.fit(&x, &y, 3, 4).unwrap();
        assert_eq!(m, again);
    }

    #[test]
    fn temperature_scaling_lowers_validation_nll() {
        let (x, mut y) = toy();
        let m0 = MaxEntParams {
            iterations: 300,
            ..MaxEntParams::default()
        }
        .fit(&x, &y, 3, 4)
        .unwrap();
        // a validation split with some label noise: the raw model is overconfident on it
        for k in (0..y.len()).step_by(7) {
            y[k] = (y[k] + 1) % 3;
        }
        let before = m0.mean_nll(&x, &y);
        let mut m = m0.clone();
        let t = m.calibrate(&x, &y).unwrap();
        let after = m.mean_nll(&x, &y);
        assert!(t > 1.0, "temperature {t}");
        assert!(after < before, "{after} !< {before}");
    }

    #[test]
    fn bad_input_is_an_error() {
        let (x, y) = toy();
        let p = MaxEntParams::default();
        assert!(p.fit(&x, &y[..3], 3, 4).is_err());
        assert!(p.fit(&x, &y, 2, 4).is_err());
        assert!(p.fit(&x, &y, 3, 2).is_err());
        assert!(p.fit(&[], &[], 3, 4).is_err());
        assert!(MaxEntParams { iterations: 0, ..p }.check().is_err());
        assert!(MaxEntParams { l2: f64::NAN, ..p }.check().is_err());
    }
}
