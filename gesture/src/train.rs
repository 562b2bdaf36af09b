//! `farhand train gesture --seed S`: trains the committed models and reports on them.
//!
//! ```text
//! seed ─> SynthExperiment::default() ─> hand3d-lstm.safetensors   (coordinate+length+angle, T = 4)
//!      └> keypoint.csv text (optional) ─> keypoint2d-lstm.safetensors (T = 1, open/close/pointer)
//! ```
//!
//! The function returns the files' names and bytes; the caller writes them (into
//! `gesture/models/`). Same seed and same CSV text, same bytes.

use crate::GestureError;
use crate::features::FeatureSet;
use crate::lstm::TrainMetrics;
use crate::report::{
    EarlyCurve, KeypointExperiment, MethodReport, SynthExperiment, early_curve, train_keypoint,
};
use serde::{Deserialize, Serialize};

/// File name of the 3-D hand-shape model.
pub const HAND3D_MODEL: &str = "hand3d-lstm.safetensors";
/// File name of the 2-D MediaPipe model.
pub const KEYPOINT2D_MODEL: &str = "keypoint2d-lstm.safetensors";

/// A model file to write.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelFile {
    /// File name (no directory).
    pub name: String,
    /// Contents.
    pub bytes: Vec<u8>,
}

/// Summary of the 3-D model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hand3dSummary {
    /// The experiment (players, throws, LSTM parameters).
    pub experiment: SynthExperiment,
    /// Training summary.
    pub metrics: TrainMetrics,
    /// Held-out players: completion accuracy and the early-prediction curve.
    pub held_out: EarlyCurve,
}

/// Summary of the 2-D model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Keypoint2dSummary {
    /// The experiment.
    pub experiment: KeypointExperiment,
    /// Training summary.
    pub metrics: TrainMetrics,
    /// Held-out scores.
    pub held_out: MethodReport,
    /// Training rows.
    pub train_rows: usize,
    /// Held-out rows.
    pub test_rows: usize,
}

/// What training produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    /// The seed.
    pub seed: u64,
    /// The 3-D model.
    pub hand3d: Hand3dSummary,
    /// The 2-D model, when keypoint data was given.
    pub keypoint2d: Option<Keypoint2dSummary>,
}

/// Files and report of [`train_gesture`].
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOutput {
    /// Model files.
    pub files: Vec<ModelFile>,
    /// Report (serialisable).
    pub report: TrainReport,
}

/// Trains the 3-D model on synthetic players (and the 2-D model when `keypoint_csv` holds the
/// text of `keypoint.csv`), deterministically for `seed`.
pub fn train_gesture(seed: u64, keypoint_csv: Option<&str>) -> Result<TrainOutput, GestureError> {
    let experiment = SynthExperiment {
        seed,
        ..SynthExperiment::default()
    };
    train_gesture_with(
        &experiment,
        keypoint_csv.map(|c| {
            (
                c,
                KeypointExperiment {
                    seed,
                    ..KeypointExperiment::default()
                },
            )
        }),
    )
}

/// [`train_gesture`] with explicit experiments (smaller ones for tests).
pub fn train_gesture_with(
    experiment: &SynthExperiment,
    keypoint: Option<(&str, KeypointExperiment)>,
) -> Result<TrainOutput, GestureError> {
    let (model, metrics) = experiment.train(FeatureSet::COORD_LENGTH_ANGLE)?;
    let held_out = early_curve(&model, &experiment.test_trials()?)?;
    let mut files = vec![ModelFile {
        name: HAND3D_MODEL.to_string(),
        bytes: model.to_bytes()?,
    }];
    let keypoint2d = match keypoint {
        Some((csv, kexp)) => {
            let r = train_keypoint(csv, &kexp)?;
            files.push(ModelFile {
                name: KEYPOINT2D_MODEL.to_string(),
                bytes: r.model.to_bytes()?,
            });
            Some(Keypoint2dSummary {
                experiment: kexp,
                metrics: r.metrics,
                held_out: r.report,
                train_rows: r.train_rows,
                test_rows: r.test_rows,
            })
        }
        None => None,
    };
    Ok(TrainOutput {
        files,
        report: TrainReport {
            seed: experiment.seed,
            hand3d: Hand3dSummary {
                experiment: experiment.clone(),
                metrics,
                held_out,
            },
            keypoint2d,
        },
    })
}
