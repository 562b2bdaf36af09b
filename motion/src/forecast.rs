//! Forecast quality: Theil's inequality coefficient U with its bias, variance and covariance
//! proportions, RMSE (the columns of the paper's Table 8), and the shock-sensitivity simulation.
//!
//! ```text
//!  U   = √mean((f−a)²) / (√mean(f²) + √mean(a²))
//!  MSE = (f̄−ā)² + (s_f−s_a)² + 2(1−ρ)s_f s_a          (population moments)
//!  Uᴮ = (f̄−ā)²/MSE   Uⱽ = (s_f−s_a)²/MSE   Uᶜ = 2(1−ρ)s_f s_a/MSE   Uᴮ+Uⱽ+Uᶜ = 1
//! ```

use nalgebra::DMatrix;
use serde::Serialize;

use crate::error::{MotionError, Result};
use crate::gom::Ar2Predictor;

/// Theil's U, its decomposition and the RMSE of a forecast against the actual values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TheilStats {
    /// Theil's inequality coefficient U (U1 form, in [0, 1]).
    pub u: f64,
    /// Bias proportion Uᴮ.
    pub bias: f64,
    /// Variance proportion Uⱽ.
    pub variance: f64,
    /// Covariance proportion Uᶜ.
    pub covariance: f64,
    /// Root mean squared error.
    pub rmse: f64,
    /// Number of values compared.
    pub n: usize,
}

/// Computes [`TheilStats`] of `forecast` against `actual` (same length, finite, not empty). A
/// perfect forecast has U = 0 and, by convention, Uᶜ = 1 (no systematic error).
pub fn theil(forecast: &[f64], actual: &[f64]) -> Result<TheilStats> {
    if forecast.len() != actual.len() || forecast.is_empty() {
        return Err(MotionError::InvalidData(
            "forecast and actual must be non-empty and of equal length".into(),
        ));
    }
    if forecast.iter().chain(actual).any(|v| !v.is_finite()) {
        return Err(MotionError::InvalidData(
            "forecast and actual must be finite".into(),
        ));
    }
    let n = forecast.len() as f64;
    let mf = forecast.iter().sum::<f64>() / n;
    let ma = actual.iter().sum::<f64>() / n;
    let (mut sff, mut saa, mut sfa, mut mse, mut f2, mut a2) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for (f, a) in forecast.iter().zip(actual) {
        sff += (f - mf) * (f - mf);
        saa += (a - ma) * (a - ma);
        sfa += (f - mf) * (a - ma);
        mse += (f - a) * (f - a);
        f2 += f * f;
        a2 += a * a;
    }
    let (sff, saa, sfa, mse, f2, a2) = (sff / n, saa / n, sfa / n, mse / n, f2 / n, a2 / n);
    let rmse = mse.sqrt();
    let denom = f2.sqrt() + a2.sqrt();
    let u = if denom > 0.0 { rmse / denom } else { 0.0 };
    let (sf, sa) = (sff.sqrt(), saa.sqrt());
    let (bias, variance, covariance) = if mse > 0.0 {
        let b = (mf - ma) * (mf - ma) / mse;
        let v = (sf - sa) * (sf - sa) / mse;
        // 2(1-ρ)s_f s_a = 2(s_f s_a − cov).
        let c = 2.0 * (sf * sa - sfa) / mse;
        (b, v, c)
    } else {
        (0.0, 0.0, 1.0)
    };
    Ok(TheilStats {
        u,
        bias,
        variance,
        covariance,
        rmse,
        n: forecast.len(),
    })
}

/// Response of a simulated gesture to a shock on one dimension in its two initial frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ShockResponse {
    /// The shocked dimension.
    pub shocked_dim: usize,
    /// Relative size of the shock (0.8 = the two initial values of that dimension × 1.8).
    pub factor: f64,
    /// Shocked minus baseline simulation, rows = simulated frames, one vector per frame.
    pub deviation: Vec<Vec<f64>>,
    /// Per dimension, the largest absolute deviation.
    pub peak: Vec<f64>,
    /// Per dimension, the number of frames after which the frame-to-frame step of the
    /// deviation stays below 1 % of its peak step (how long the shock keeps moving that
    /// dimension); 0 when it never moved.
    pub settle_frames: Vec<usize>,
}

/// Shock-sensitivity simulation (the paper's sensitivity analysis): simulates `steps` frames
/// from the two initial frames `prev2`, `prev1`, once as given and once with dimension `dim`
/// of both frames multiplied by `1 + factor`, and reports the difference.
pub fn shock_response(
    p: &Ar2Predictor,
    prev2: &[f64],
    prev1: &[f64],
    dim: usize,
    factor: f64,
    steps: usize,
) -> Result<ShockResponse> {
    p.check()?;
    if dim >= p.dim || !factor.is_finite() {
        return Err(MotionError::InvalidParam(
            "shock dimension out of range or factor not finite".into(),
        ));
    }
    let base = p.forecast(prev2, prev1, steps)?;
    let (mut s2, mut s1) = (prev2.to_vec(), prev1.to_vec());
    s2[dim] *= 1.0 + factor;
    s1[dim] *= 1.0 + factor;
    let shocked = p.forecast(&s2, &s1, steps)?;
    let dev: DMatrix<f64> = &shocked - &base;
    let d = p.dim;
    let mut peak = vec![0.0f64; d];
    let mut settle = vec![0usize; d];
    for k in 0..d {
        let col: Vec<f64> = dev.column(k).iter().copied().collect();
        peak[k] = col.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        // Steps of the deviation, including the step from the shocked initial frame.
        let init = s1[k] - prev1[k];
        let mut last = init;
        let steps_k: Vec<f64> = col
            .iter()
            .map(|v| {
                let s = v - last;
                last = *v;
                s.abs()
            })
            .collect();
        let peak_step = steps_k.iter().fold(0.0f64, |m, v| m.max(*v));
        if peak_step > 0.0 {
            settle[k] = steps_k
                .iter()
                .rposition(|s| *s > 0.01 * peak_step)
                .map_or(0, |i| i + 1);
        }
    }
    Ok(ShockResponse {
        shocked_dim: dim,
        factor,
        deviation: (0..dev.nrows())
            .map(|t| dev.row(t).iter().copied().collect())
            .collect(),
        peak,
        settle_frames: settle,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn proportions_sum_to_one() {
        let a: Vec<f64> = (0..50).map(|t| (t as f64 * 0.3).sin() + 2.0).collect();
        let ma = a.iter().sum::<f64>() / 50.0;
        let cases: Vec<Vec<f64>> = vec![
            a.iter().map(|v| v + 0.1).collect(),             // pure bias
            a.iter().map(|v| ma + 1.5 * (v - ma)).collect(), // variance
            (0..50)
                .map(|t| (t as f64 * 0.3 + 0.4).sin() + 2.0)
                .collect(), // phase: covariance
            (0..50).map(|t| ((t * 7919) % 13) as f64 / 13.0).collect(), // unrelated
        ];
        for f in &cases {
            let s = theil(f, &a).unwrap();
            assert!(
                (s.bias + s.variance + s.covariance - 1.0).abs() < 1e-9,
                "{s:?}"
            );
            assert!((0.0..=1.0).contains(&s.u));
        }
        let b = theil(&cases[0], &a).unwrap();
        assert!(b.bias > 0.999 && (b.rmse - 0.1).abs() < 1e-12);
        let v = theil(&cases[1], &a).unwrap();
        assert!(v.variance > 0.999, "{v:?}");
        let c = theil(&cases[2], &a).unwrap();
        assert!(c.covariance > 0.9, "{c:?}");
        let p = theil(&a, &a).unwrap();
        assert_eq!((p.u, p.rmse, p.covariance), (0.0, 0.0, 1.0));
        let neg: Vec<f64> = a.iter().map(|v| -v).collect();
        assert!((theil(&neg, &a).unwrap().u - 1.0).abs() < 1e-12);
        assert!(theil(&[1.0], &[1.0, 2.0]).is_err());
        assert!(theil(&[f64::NAN], &[1.0]).is_err());
    }

    #[test]
    fn shock_on_a_coupled_dimension_moves_the_other_one_then_settles() {
        // x follows y's steps with a lag: x(t)-x(t-1) = 0.5 (y(t-1)-y(t-2)); y decays its step by 0.5.
        let p = Ar2Predictor {
            dim: 2,
            a1: vec![1.0, 0.5, 0.0, 1.5],
            a2: vec![0.0, -0.5, 0.0, -0.5],
            c: vec![0.0, 0.0],
        };
        let r = shock_response(&p, &[0.0, 1.0], &[0.0, 2.0], 1, 0.8, 40).unwrap();
        assert!(r.peak[0] > 0.1, "{r:?}");
        assert!(r.settle_frames[0] > 1 && r.settle_frames[0] < 20, "{r:?}");
        assert!(shock_response(&p, &[0.0, 1.0], &[0.0, 2.0], 2, 0.8, 5).is_err());
    }
}
