//! `farhand train gesture --seed S`: trains the committed models and reports on them.
//!
//! ```text
//! seed ─> SynthExperiment::default() ─> hand3d-lstm.safetensors   (coordinate+length+angle, T = 4)
//!      └> keypoint.csv text (optional) ─> keypoint2d-lstm.safetensors (T = 1, open/close/pointer)
//! ```
//!
//! The function returns the files' names and bytes; the caller writes them (into
//! `gesture/models/`). Same seed and same CSV text, same bytes. The committed files were made,
//! from the workspace root, by
//!
//! ```text
//! cargo run --release -p farhand-gesture --example train_gesture -- --seed 0 \
//!     --keypoint ../shared/data/mediapipe-hand-gestures/keypoint.csv --out gesture/models
//! ```
//!
//! which calls [`train_gesture`] and also writes `train-report.json` (the [`TrainReport`]).

use crate::GestureError;
use crate::features::FeatureSet;
use crate::lstm::{LstmModel, TrainMetrics};
use crate::report::{
    EarlyCurve, KeypointExperiment, MethodReport, SynthExperiment, early_curve, train_keypoint,
};
use serde::{Deserialize, Serialize};

/// File name of the 3-D hand-shape model.
pub const HAND3D_MODEL: &str = "hand3d-lstm.safetensors";
/// File name of the 2-D MediaPipe model.
pub const KEYPOINT2D_MODEL: &str = "keypoint2d-lstm.safetensors";

/// The committed 3-D hand model's bytes (made by `farhand train gesture --seed 0`).
pub const BUNDLED_HAND3D: &[u8] = include_bytes!("../models/hand3d-lstm.safetensors");

/// The committed 2-D MediaPipe model's bytes (same command, with the keypoint data).
pub const BUNDLED_KEYPOINT2D: &[u8] = include_bytes!("../models/keypoint2d-lstm.safetensors");

/// The committed 3-D hand model.
pub fn bundled_hand_model() -> Result<LstmModel, GestureError> {
    LstmModel::from_bytes(BUNDLED_HAND3D)
}

/// The committed 2-D MediaPipe model.
pub fn bundled_keypoint_model() -> Result<LstmModel, GestureError> {
    LstmModel::from_bytes(BUNDLED_KEYPOINT2D)
}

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Shape;
    use crate::features::{Handedness, Joints};
    use crate::lstm::InputKind;
    use crate::report::KeypointExperiment;
    use crate::stream::HandStream;
    use crate::synth::{HandModel, Pose, rigid_transform};

    #[test]
    fn bundled_models_load_and_describe_themselves() {
        let m = bundled_hand_model().unwrap();
        assert_eq!(m.meta().seq_len, 4);
        assert_eq!(m.meta().hidden, 100);
        assert_eq!(m.meta().classes.len(), 5);
        assert!(
            matches!(m.meta().input, InputKind::Hand3d { feature_set, .. } if feature_set == FeatureSet::COORD_LENGTH_ANGLE)
        );
        let k = bundled_keypoint_model().unwrap();
        assert_eq!(k.meta().input, InputKind::Keypoint2d);
        assert_eq!(k.meta().classes, vec!["open", "close", "pointer"]);
    }

    /// The committed model recognises clean canonical shapes streamed at 90 Hz.
    #[test]
    fn bundled_model_streams_canonical_shapes() {
        let model = bundled_hand_model().unwrap();
        let hand = HandModel::reference();
        for shape in [Shape::Rock, Shape::Paper, Shape::Scissors, Shape::Point] {
            let joints: Joints = rigid_transform(
                &hand.joints(&Pose::canonical(shape)),
                [0.1, 1.2, -0.4],
                [0.3, 2.0, 0.1],
            );
            let mut stream = HandStream::new(Handedness::Right);
            let mut last = None;
            for i in 0..60 {
                if let Some(p) = stream.push(&model, f64::from(i) / 90.0, &joints).unwrap() {
                    last = Some(p);
                }
            }
            let p = last.expect("a prediction after 60 frames");
            assert_eq!(p.shape, shape, "{:?}", p.probs);
        }
    }

    #[test]
    fn train_gesture_is_deterministic_on_a_tiny_experiment() {
        let exp = SynthExperiment {
            seed: 11,
            train_players: 1,
            test_players: 1,
            train_repeats: 1,
            test_repeats: 1,
            lstm: crate::lstm::LstmParams {
                hidden: 6,
                epochs: 2,
                ..crate::lstm::LstmParams::default()
            },
            ..SynthExperiment::default()
        };
        let csv = crate::keypoint::tests::synthetic_csv(10, 3);
        let kexp = KeypointExperiment {
            seed: 11,
            lstm: crate::lstm::LstmParams {
                hidden: 6,
                epochs: 2,
                ..crate::lstm::LstmParams::default()
            },
            ..KeypointExperiment::default()
        };
        let a = train_gesture_with(&exp, Some((&csv, kexp.clone()))).unwrap();
        let b = train_gesture_with(&exp, Some((&csv, kexp))).unwrap();
        assert_eq!(a.files.len(), 2);
        assert_eq!(a.files, b.files);
        assert_eq!(a.files[0].name, HAND3D_MODEL);
        assert!(LstmModel::from_bytes(&a.files[1].bytes).is_ok());
    }
}
