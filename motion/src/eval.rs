//! Evaluation: recognition accuracy of `hmm`, `hmm_ss` and `dtw_1nn` on a train/test pair, and
//! forecasting quality (Theil's U, RMSE) of the GOM against naive forecasts.
//!
//! ```text
//!  (train, test) ─► HmmSsParams::fit ─► hmm, hmm_ss predictions ─┐
//!                 └► DtwParams::nearest ──► dtw_1nn predictions ─┴► EvalRow {method, accuracy, macro_f1, confusion}
//!  (train, test) ─► per-class / pooled GOM ─► forecast from 2 frames ─► ForecastRow (Theil, RMSE)
//! ```

use nalgebra::DMatrix;
use serde::Serialize;

use crate::data::Dataset;
use crate::dtw::DtwParams;
use crate::error::{MotionError, Result};
use crate::forecast::{TheilStats, theil};
use crate::gom::{Ar2Predictor, GomParams};
use crate::hybrid::{Features, HmmSsParams};

/// One method's recognition result. Serialises as `{"method", "accuracy", "macro_f1", "confusion"}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalRow {
    /// `hmm`, `hmm_ss` or `dtw_1nn`.
    pub method: String,
    /// Fraction of test sequences classified correctly.
    pub accuracy: f64,
    /// Mean F1 over the classes that occur in the truth or the predictions.
    pub macro_f1: f64,
    /// `confusion[true][predicted]` counts.
    pub confusion: Vec<Vec<usize>>,
}

/// Parameters of [`evaluate`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EvalParams {
    /// The HMM / HMM^SS recogniser.
    pub classifier: HmmSsParams,
    /// The DTW baseline.
    pub dtw: DtwParams,
}

impl EvalParams {
    /// Defaults for UCR/UEA `.ts` data of `dim` channels: channels are levels (no joint
    /// structure), so the HMMs see the raw values and their steps and each GOM equation is a pure
    /// AR(2) on its channel; channels come in joints of 3 when `dim` is a multiple of 3.
    pub fn for_ts(dim: usize) -> Self {
        let components = if dim.is_multiple_of(3) { 3 } else { 1 };
        Self {
            classifier: HmmSsParams {
                features: Features::WithVelocity,
                gom: GomParams {
                    components,
                    ..GomParams::default()
                },
                ..HmmSsParams::default()
            },
            dtw: DtwParams::default(),
        }
    }

    /// Defaults for MediaPipe point histories (16 fingertip points relative to the first).
    pub fn for_point_history() -> Self {
        Self {
            classifier: HmmSsParams {
                features: Features::WithVelocity,
                gom: GomParams {
                    components: 2,
                    ..GomParams::default()
                },
                ..HmmSsParams::default()
            },
            dtw: DtwParams::default(),
        }
    }

    /// Defaults for the synthetic 3-D palm + fingertip gestures of [`crate::synth`].
    pub fn for_synth() -> Self {
        Self {
            classifier: HmmSsParams {
                features: Features::RelativeWithVelocity,
                gom: GomParams {
                    components: 3,
                    ..GomParams::default()
                },
                ..HmmSsParams::default()
            },
            dtw: DtwParams::default(),
        }
    }

    /// Validates the parameters.
    pub fn check(&self) -> Result<()> {
        self.classifier.check()?;
        self.dtw.check()
    }
}

/// Accuracy, macro F1 and confusion matrix of predictions against the truth.
pub fn metrics(
    truth: &[usize],
    pred: &[usize],
    n_classes: usize,
) -> Result<(f64, f64, Vec<Vec<usize>>)> {
    if truth.len() != pred.len() || truth.is_empty() {
        return Err(MotionError::InvalidData(
            "truth and predictions must be non-empty and of equal length".into(),
        ));
    }
    if truth.iter().chain(pred).any(|&c| c >= n_classes) {
        return Err(MotionError::InvalidData("class index out of range".into()));
    }
    let mut conf = vec![vec![0usize; n_classes]; n_classes];
    for (&t, &p) in truth.iter().zip(pred) {
        conf[t][p] += 1;
    }
    let correct: usize = (0..n_classes).map(|c| conf[c][c]).sum();
    let mut f1_sum = 0.0;
    let mut n_f1 = 0;
    for c in 0..n_classes {
        let tp = conf[c][c] as f64;
        let support: usize = conf[c].iter().sum();
        let predicted: usize = (0..n_classes).map(|r| conf[r][c]).sum();
        if support == 0 && predicted == 0 {
            continue;
        }
        let f1 = 2.0 * tp / (support + predicted) as f64;
        f1_sum += f1;
        n_f1 += 1;
    }
    Ok((
        correct as f64 / truth.len() as f64,
        f1_sum / n_f1.max(1) as f64,
        conf,
    ))
}

fn row(method: &str, truth: &[usize], pred: &[usize], n: usize) -> Result<EvalRow> {
    let (accuracy, macro_f1, confusion) = metrics(truth, pred, n)?;
    Ok(EvalRow {
        method: method.into(),
        accuracy,
        macro_f1,
        confusion,
    })
}

/// Trains on `train`, classifies `test` with plain HMMs (`hmm`), the hybrid rule (`hmm_ss`) and
/// the 1-NN DTW baseline (`dtw_1nn`), and returns one row per method in that order. The two
/// sets must share class names and dimension. Deterministic.
pub fn evaluate(train: &Dataset, test: &Dataset, params: &EvalParams) -> Result<Vec<EvalRow>> {
    params.check()?;
    train.check()?;
    test.check()?;
    if test.is_empty() {
        return Err(MotionError::InvalidData("empty test set".into()));
    }
    if train.class_names != test.class_names || train.dim() != test.dim() {
        return Err(MotionError::InvalidData(
            "train and test sets differ in classes or dimension".into(),
        ));
    }
    let n = train.class_names.len();
    let clf = params.classifier.fit(train)?;
    let mut hmm = Vec::with_capacity(test.len());
    let mut hyb = Vec::with_capacity(test.len());
    let mut dtw = Vec::with_capacity(test.len());
    for x in &test.series {
        let s = clf.score(x)?;
        hmm.push(s.hmm_class);
        hyb.push(s.hybrid_class);
        dtw.push(params.dtw.nearest(&train.series, &train.labels, x)?);
    }
    Ok(vec![
        row("hmm", &test.labels, &hmm, n)?,
        row("hmm_ss", &test.labels, &hyb, n)?,
        row("dtw_1nn", &test.labels, &dtw, n)?,
    ])
}

/// `farhand eval gesture --format ts`: parses the `NAME_TRAIN.ts` and `NAME_TEST.ts` texts,
/// fills missing values by interpolation and runs [`evaluate`] with [`EvalParams::for_ts`].
pub fn eval_ts(train_text: &str, test_text: &str) -> Result<Vec<EvalRow>> {
    let mut train = crate::data::parse_ts(train_text)?;
    let mut test = crate::data::parse_ts(test_text)?;
    train.impute_missing();
    test.impute_missing();
    if train.class_names != test.class_names {
        // Files without a declared label list number classes by first appearance: align them.
        let mut names = train.class_names.clone();
        for n in &test.class_names {
            if !names.contains(n) {
                names.push(n.clone());
            }
        }
        let remap = |d: &mut Dataset| {
            d.labels = d
                .labels
                .iter()
                .map(|&l| {
                    names
                        .iter()
                        .position(|n| *n == d.class_names[l])
                        .unwrap_or(0)
                })
                .collect();
            d.class_names = names.clone();
        };
        remap(&mut train);
        remap(&mut test);
    }
    evaluate(&train, &test, &EvalParams::for_ts(train.dim()))
}

/// Result of [`eval_point_history`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PointHistoryReport {
    /// Sequences in the training part of the split.
    pub train: usize,
    /// Sequences in the test part.
    pub test: usize,
    /// Recognition rows (`hmm`, `hmm_ss`, `dtw_1nn`).
    pub rows: Vec<EvalRow>,
    /// Forecasting rows: 8 frames forecast from the first two of every test sequence.
    pub forecast: Vec<ForecastRow>,
}

/// `farhand eval gesture --format mediapipe-history`: parses `point_history.csv` (and the
/// optional `point_history_labels.csv` text, may be empty), splits it with
/// [`Dataset::blocked_split`]`(0.3, 15)` (the rows are overlapping sliding windows, so a random
/// split would leak near-copies of test rows into training) and runs [`evaluate`] with
/// [`EvalParams::for_point_history`] and [`forecast_eval`].
pub fn eval_point_history(text: &str, labels_text: &str) -> Result<PointHistoryReport> {
    let ds = crate::data::parse_point_history(text, &crate::data::parse_labels(labels_text))?;
    let (train, test) = ds.blocked_split(0.3, 15)?;
    let rows = evaluate(&train, &test, &EvalParams::for_point_history())?;
    let fp = ForecastParams {
        horizon: 8,
        origin_stride: 0,
        gom: GomParams {
            components: 2,
            ..GomParams::default()
        },
    };
    let forecast = forecast_eval(&train, &test, &fp)?;
    Ok(PointHistoryReport {
        train: train.len(),
        test: test.len(),
        rows,
        forecast,
    })
}

/// Result of [`eval_synthetic`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SyntheticReport {
    /// Recognition rows on held-out synthetic people.
    pub rows: Vec<EvalRow>,
    /// One-second forecasts from the first two frames of each test gesture.
    pub forecast_from_start: Vec<ForecastRow>,
    /// One-second forecasts from every fifth frame (two observed frames each).
    pub forecast_rolling: Vec<ForecastRow>,
    /// Shock sensitivity of the `swipe_left` model: palm y of the two initial frames +80 %.
    pub shock: crate::forecast::ShockResponse,
}

/// Recognition and forecasting on synthetic teleoperation gestures: trains on 8 people × 3
/// repetitions (seed `seed`), tests on 4 other people × 3 repetitions (seed `seed + 1`), 30 Hz.
pub fn eval_synthetic(seed: u64) -> Result<SyntheticReport> {
    use crate::synth::{SynthParams, generate};
    let train = generate(
        &SynthParams {
            persons: 8,
            reps: 3,
            ..SynthParams::default()
        },
        seed,
    )?;
    let test = generate(
        &SynthParams {
            persons: 4,
            reps: 3,
            ..SynthParams::default()
        },
        seed.wrapping_add(1),
    )?;
    let rows = evaluate(&train, &test, &EvalParams::for_synth())?;
    let fp = ForecastParams::default();
    let forecast_from_start = forecast_eval(&train, &test, &fp)?;
    let forecast_rolling = forecast_eval(
        &train,
        &test,
        &ForecastParams {
            origin_stride: 5,
            ..fp.clone()
        },
    )?;
    let swipes: Vec<DMatrix<f64>> = (0..train.len())
        .filter(|&i| train.labels[i] == 0)
        .map(|i| train.series[i].clone())
        .collect();
    let p = fp.gom.fit(&swipes)?.predictor();
    let x = &test.series[0];
    let r0: Vec<f64> = x.row(0).iter().copied().collect();
    let r1: Vec<f64> = x.row(1).iter().copied().collect();
    let shock = crate::forecast::shock_response(&p, &r0, &r1, 1, 0.8, fp.horizon)?;
    Ok(SyntheticReport {
        rows,
        forecast_from_start,
        forecast_rolling,
        shock,
    })
}

/// Parameters of [`forecast_eval`].
#[derive(Debug, Clone, PartialEq)]
pub struct ForecastParams {
    /// Frames forecast after the two observed ones (30 = one second at 30 Hz).
    pub horizon: usize,
    /// Forecast origins every this many frames (origin 1 = from the first two frames); 0 = only
    /// from the first two frames.
    pub origin_stride: usize,
    /// GOM fitting parameters.
    pub gom: GomParams,
}

impl Default for ForecastParams {
    fn default() -> Self {
        Self {
            horizon: 30,
            origin_stride: 0,
            gom: GomParams {
                components: 3,
                ..GomParams::default()
            },
        }
    }
}

/// Forecasting quality of one method, averaged over forecast windows. The proportions are
/// averages of per-window proportions, so they still sum to 1.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ForecastRow {
    /// `gom_class` (the GOM of the sequence's class), `gom_pooled` (one GOM for all classes),
    /// `constant_velocity` or `hold` (last value).
    pub method: String,
    /// Theil statistics on the positions as given (as the paper's Table 8).
    pub theil: TheilStats,
    /// Theil statistics on the displacement from the last observed frame, which a constant
    /// offset of the coordinates cannot make look good.
    pub theil_displacement: TheilStats,
    /// Number of forecast windows.
    pub windows: usize,
}

fn mean_stats(v: &[TheilStats]) -> TheilStats {
    let n = v.len().max(1) as f64;
    TheilStats {
        u: v.iter().map(|s| s.u).sum::<f64>() / n,
        bias: v.iter().map(|s| s.bias).sum::<f64>() / n,
        variance: v.iter().map(|s| s.variance).sum::<f64>() / n,
        covariance: v.iter().map(|s| s.covariance).sum::<f64>() / n,
        rmse: v.iter().map(|s| s.rmse).sum::<f64>() / n,
        n: v.iter().map(|s| s.n).sum(),
    }
}

/// Fits GOMs on `train` and forecasts `horizon` frames of every `test` sequence from two
/// observed frames, for the per-class GOM, a pooled GOM and two naive forecasts.
pub fn forecast_eval(
    train: &Dataset,
    test: &Dataset,
    params: &ForecastParams,
) -> Result<Vec<ForecastRow>> {
    params.gom.check()?;
    train.check()?;
    test.check()?;
    if params.horizon == 0 || params.horizon > 100_000 {
        return Err(MotionError::InvalidParam(
            "horizon must be in 1..=100000".into(),
        ));
    }
    if train.class_names != test.class_names || train.dim() != test.dim() {
        return Err(MotionError::InvalidData(
            "train and test sets differ in classes or dimension".into(),
        ));
    }
    let d = train.dim();
    let mut per_class = Vec::new();
    for c in 0..train.class_names.len() {
        let seqs: Vec<DMatrix<f64>> = (0..train.len())
            .filter(|&i| train.labels[i] == c)
            .map(|i| train.series[i].clone())
            .collect();
        per_class.push(if seqs.is_empty() {
            None
        } else {
            Some(params.gom.fit(&seqs)?.predictor())
        });
    }
    let pooled = params.gom.fit(&train.series)?.predictor();
    let cv = Ar2Predictor::constant_velocity(d);
    let hold = Ar2Predictor {
        dim: d,
        a1: (0..d * d)
            .map(|i| if i % (d + 1) == 0 { 1.0 } else { 0.0 })
            .collect(),
        a2: vec![0.0; d * d],
        c: vec![0.0; d],
    };
    let names = ["gom_class", "gom_pooled", "constant_velocity", "hold"];
    let mut abs: Vec<Vec<TheilStats>> = vec![Vec::new(); 4];
    let mut rel: Vec<Vec<TheilStats>> = vec![Vec::new(); 4];
    for (x, &label) in test.series.iter().zip(&test.labels) {
        let t_n = x.nrows();
        let mut origin = 1;
        while origin + params.horizon < t_n {
            let prev2: Vec<f64> = x.row(origin - 1).iter().copied().collect();
            let prev1: Vec<f64> = x.row(origin).iter().copied().collect();
            let actual: Vec<f64> = (origin + 1..=origin + params.horizon)
                .flat_map(|t| x.row(t).iter().copied().collect::<Vec<_>>())
                .collect();
            let actual_rel: Vec<f64> = actual
                .iter()
                .enumerate()
                .map(|(i, v)| v - prev1[i % d])
                .collect();
            let class_pred = per_class[label].as_ref().unwrap_or(&pooled);
            for (m, p) in [class_pred, &pooled, &cv, &hold].into_iter().enumerate() {
                let f = p.forecast(&prev2, &prev1, params.horizon)?;
                let fv: Vec<f64> = (0..params.horizon)
                    .flat_map(|t| f.row(t).iter().copied().collect::<Vec<_>>())
                    .collect();
                let fr: Vec<f64> = fv
                    .iter()
                    .enumerate()
                    .map(|(i, v)| v - prev1[i % d])
                    .collect();
                abs[m].push(theil(&fv, &actual)?);
                rel[m].push(theil(&fr, &actual_rel)?);
            }
            if params.origin_stride == 0 {
                break;
            }
            origin += params.origin_stride;
        }
    }
    if abs[0].is_empty() {
        return Err(MotionError::InvalidData(format!(
            "no test sequence is longer than horizon + 2 = {} frames",
            params.horizon + 2
        )));
    }
    Ok((0..4)
        .map(|m| ForecastRow {
            method: names[m].into(),
            theil: mean_stats(&abs[m]),
            theil_displacement: mean_stats(&rel[m]),
            windows: abs[m].len(),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hmm::HmmParams;
    use crate::synth::{SynthParams, generate};

    #[test]
    fn metrics_on_a_known_confusion() {
        let (acc, f1, conf) = metrics(&[0, 0, 1, 1, 2], &[0, 1, 1, 1, 0], 3).unwrap();
        assert!((acc - 0.6).abs() < 1e-12);
        assert_eq!(conf, vec![vec![1, 1, 0], vec![0, 2, 0], vec![1, 0, 0]]);
        // F1: class 0 = 2·1/(2+2) = 0.5, class 1 = 2·2/(2+3) = 0.8, class 2 = 0.
        assert!((f1 - 1.3 / 3.0).abs() < 1e-12);
        assert!(metrics(&[0], &[3], 3).is_err());
    }

    #[test]
    fn evaluate_rows_serialise_with_the_agreed_names() {
        let p = SynthParams {
            persons: 2,
            reps: 1,
            ..SynthParams::default()
        };
        let train = generate(&p, 11).unwrap();
        let test = generate(&SynthParams { persons: 1, ..p }, 12).unwrap();
        let params = EvalParams {
            classifier: HmmSsParams {
                hmm: HmmParams {
                    n_states: 3,
                    n_iter: 3,
                    ..HmmParams::default()
                },
                gom: GomParams {
                    components: 3,
                    mle_evals: 0,
                    ..GomParams::default()
                },
                ..HmmSsParams::default()
            },
            dtw: DtwParams::default(),
        };
        let rows = evaluate(&train, &test, &params).unwrap();
        let names: Vec<&str> = rows.iter().map(|r| r.method.as_str()).collect();
        assert_eq!(names, ["hmm", "hmm_ss", "dtw_1nn"]);
        let json = serde_json::to_value(&rows[0]).unwrap();
        let mut keys: Vec<&String> = json.as_object().unwrap().keys().collect();
        keys.sort();
        assert_eq!(keys, ["accuracy", "confusion", "macro_f1", "method"]);
        for r in &rows {
            assert_eq!(r.confusion.iter().flatten().sum::<usize>(), test.len());
            assert!(r.accuracy > 0.5, "{r:?}");
        }
    }

    /// Writes a dataset in the `.ts` format (palm x, y, z relative to the first frame).
    fn to_ts(d: &Dataset) -> String {
        let mut out = String::from(
            "# synthetic\n@problemName Toy\n@timeStamps false\n@missing false\n@univariate false\n@dimensions 3\n@equalLength false\n@classLabel true",
        );
        for n in &d.class_names {
            out.push(' ');
            out.push_str(n);
        }
        out.push_str("\n@data\n");
        for (x, &l) in d.series.iter().zip(&d.labels) {
            let dims: Vec<String> = (0..3)
                .map(|k| {
                    x.column(k)
                        .iter()
                        .map(|v| format!("{:.5}", v - x[(0, k)]))
                        .collect::<Vec<_>>()
                        .join(",")
                })
                .collect();
            out.push_str(&format!("{}:{}\n", dims.join(":"), d.class_names[l]));
        }
        out
    }

    #[test]
    fn eval_ts_runs_on_ts_text() {
        let p = SynthParams {
            persons: 3,
            reps: 2,
            ..SynthParams::default()
        };
        let train = to_ts(&generate(&p, 31).unwrap());
        let test = to_ts(&generate(&SynthParams { persons: 1, ..p }, 32).unwrap());
        let rows = eval_ts(&train, &test).unwrap();
        assert_eq!(rows.len(), 3);
        for r in &rows {
            assert_eq!(r.confusion.len(), 9);
            assert!(r.accuracy > 0.5, "{r:?}");
        }
        assert!(eval_ts(&train, "@classLabel true a\n@data\n").is_err());
    }

    #[test]
    fn eval_ts_on_the_committed_fixture() {
        let rows = eval_ts(
            include_str!("../fixtures/toy_TRAIN.ts"),
            include_str!("../fixtures/toy_TEST.ts"),
        )
        .unwrap();
        for r in &rows {
            assert_eq!(r.confusion.iter().flatten().sum::<usize>(), 9);
            assert!(r.accuracy >= 8.0 / 9.0, "{r:?}");
        }
    }

    #[test]
    fn eval_point_history_runs_on_csv_text() {
        // Fingertip (x, y) relative to the first frame, 16 frames, four classes of synthetic
        // gestures (swipe left, circle cw, circle ccw, stop pushed as "no motion in x-y").
        let d = generate(
            &SynthParams {
                persons: 5,
                reps: 12,
                ..SynthParams::default()
            },
            41,
        )
        .unwrap();
        let mut text = String::new();
        for (x, &l) in d.series.iter().zip(&d.labels) {
            let label = match l {
                7 => 0,
                4 => 1,
                5 => 2,
                0 => 3,
                _ => continue,
            };
            text.push_str(&label.to_string());
            for t in 0..16 {
                let r = t * (x.nrows() - 1) / 15;
                text.push_str(&format!(
                    ",{:.6},{:.6}",
                    x[(r, 3)] - x[(0, 3)],
                    -(x[(r, 4)] - x[(0, 4)])
                ));
            }
            text.push('\n');
        }
        let rep = eval_point_history(&text, "Stop\nClockwise\nCounter Clockwise\nMove\n").unwrap();
        assert_eq!(rep.rows.len(), 3);
        assert_eq!((rep.train, rep.test), (4 * 27, 4 * 18));
        assert!(rep.rows[1].accuracy > 0.7, "{:?}", rep.rows[1]);
        assert_eq!(rep.forecast.len(), 4);
        assert!(eval_point_history("x\n", "").is_err());
    }

    #[test]
    fn gom_forecast_beats_naive_forecasts_on_synthetic_gestures() {
        let p = SynthParams {
            persons: 3,
            reps: 2,
            ..SynthParams::default()
        };
        let train = generate(&p, 21).unwrap();
        let test = generate(&SynthParams { persons: 2, ..p }, 22).unwrap();
        let fp = ForecastParams {
            gom: GomParams {
                components: 3,
                mle_evals: 0,
                ..GomParams::default()
            },
            ..ForecastParams::default()
        };
        let rows = forecast_eval(&train, &test, &fp).unwrap();
        let get = |m: &str| rows.iter().find(|r| r.method == m).unwrap().clone();
        let (g, cv) = (get("gom_class"), get("constant_velocity"));
        assert!(
            g.theil_displacement.rmse < cv.theil_displacement.rmse,
            "{g:?} vs {cv:?}"
        );
        for r in &rows {
            let t = r.theil;
            assert!((t.bias + t.variance + t.covariance - 1.0).abs() < 1e-9);
        }
    }
}
