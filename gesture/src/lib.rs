//! Static hand shapes for Farhand: features of the gesture paper (Wu, Zhong, Yang 2022,
//! sections II.D-E, III), a procedural 3-D hand generator, early prediction with an LSTM, a 2-D
//! variant on MediaPipe landmarks, the paper's reports (Figs 10-11) and the finger-guessing game.
//!
//! ```text
//!  WebXR XRHand (25 joints, world)            MediaPipe keypoint.csv (21 x (x, y))
//!        │ features: palm frame, eq 23-35           │ keypoint: parser over &str, 2-D features
//!        ▼                                          ▼
//!  per-frame vector (coordinate 60 | length 5 | angle 5 | angular velocity 5)
//!        │ dataset: windows of T = 4 frames (synth: seeded players and throws)
//!        ▼
//!  lstm: fit (candle-nn LSTM, 100 hidden, softmax)  ──bytes (safetensors)──>  LstmModel (plain f32
//!        │                                                                   inference, no candle)
//!        ▼                                                                         │
//!  report: accuracy per feature set, accuracy vs fraction of the transition seen   │
//!                                                                                  ▼
//!                        stream::HandStream (decimates to the model's frame rate) ──> game::Game
//!                        (commits the robot's winning shape before the operator's hand settles)
//! ```
//!
//! Labels follow the paper's stages of a throw (§II.E, Fig. 7; [`synth::Stage`]): a window is
//! trained with the gesture the throw completes once its last frame has left the original stage
//! (a third of the way), and with the start shape before; "none" is a relaxed hand that does not
//! throw (see [`synth`] for why a fist opening half-way is not "none"). Training draws new
//! throws of the training players for every epoch and decays the learning rate on a cosine.
//!
//! The crate is pure: no files, no clock (times are arguments), no printing. Training is
//! deterministic for a seed: initial weights and batch order come from `ChaCha8Rng`, and the same
//! seed gives the same model bytes.

#![warn(missing_docs)]

pub mod dataset;
pub mod features;
pub mod game;
pub mod keypoint;
pub mod lstm;
pub mod metrics;
pub mod report;
pub mod stream;
pub mod synth;
pub mod train;

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The hand-shape classes, in the model's output order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    /// A fist.
    Rock,
    /// An open palm.
    Paper,
    /// Index and middle finger out.
    Scissors,
    /// Index finger out.
    Point,
    /// No throw: a relaxed, half-bent hand at rest (see [`synth`] for why a fist opening
    /// half-way is not "none").
    None,
}

impl Shape {
    /// All classes in output order.
    pub const ALL: [Shape; 5] = [
        Shape::Rock,
        Shape::Paper,
        Shape::Scissors,
        Shape::Point,
        Shape::None,
    ];

    /// Output index of the class.
    pub fn index(self) -> usize {
        self as usize
    }

    /// Class of an output index.
    pub fn from_index(i: usize) -> Option<Shape> {
        Shape::ALL.get(i).copied()
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Shape::Rock => "rock",
            Shape::Paper => "paper",
            Shape::Scissors => "scissors",
            Shape::Point => "point",
            Shape::None => "none",
        }
    }
}

/// Errors of this crate.
#[derive(Debug, Error)]
pub enum GestureError {
    /// Feature extraction failed.
    #[error(transparent)]
    Feature(#[from] features::FeatureError),
    /// A parameter is out of range.
    #[error("invalid parameter: {0}")]
    InvalidParam(String),
    /// Input data is malformed.
    #[error("bad data: {0}")]
    Data(String),
    /// A model file could not be read.
    #[error("bad model: {0}")]
    Model(String),
    /// The training backend failed.
    #[error("training failed: {0}")]
    Backend(String),
}

impl From<candle_core::Error> for GestureError {
    fn from(e: candle_core::Error) -> Self {
        GestureError::Backend(e.to_string())
    }
}
