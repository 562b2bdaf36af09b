//! Per-frame prediction from a live WebXR hand stream.
//!
//! ```text
//! XRHand frames (e.g. 90 Hz, time t) ─> decimate to the model's frame interval (50 ms)
//!   ─> frame features (+ eq 35 against the previous kept frame, actual dt)
//!   ─> last T vectors ─> LstmModel::predict_proba ─> Prediction (per kept frame)
//! ```
//!
//! A frame is kept when it is no earlier than 20 % of an interval before the next due time; the
//! due time then advances by one interval, so the kept rate averages the model's rate whatever
//! the headset's. A gap of more than four intervals, or time going backwards, starts over.

use crate::features::{FrameFeatures, Handedness, Joints, frame_features, push_feature_vector};
use crate::lstm::{InputKind, LstmModel, argmax};
use crate::{GestureError, Shape};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// One prediction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    /// Time of the frame, seconds.
    pub t: f64,
    /// Probabilities in the model's class order.
    pub probs: Vec<f32>,
    /// The most likely class.
    pub shape: Shape,
    /// Its probability.
    pub confidence: f32,
}

/// Streaming state for one hand.
#[derive(Debug, Clone)]
pub struct HandStream {
    handedness: Handedness,
    next_due: Option<f64>,
    last: Option<(f64, FrameFeatures)>,
    window: VecDeque<Vec<f32>>,
    flat: Vec<f32>,
}

impl HandStream {
    /// A stream for one hand.
    pub fn new(handedness: Handedness) -> HandStream {
        HandStream {
            handedness,
            next_due: None,
            last: None,
            window: VecDeque::new(),
            flat: Vec::new(),
        }
    }

    /// Forgets the history (hand lost).
    pub fn reset(&mut self) {
        self.next_due = None;
        self.last = None;
        self.window.clear();
    }

    /// Feeds one frame at time `t` (seconds); returns a prediction when the frame is kept and a
    /// full window of `T` frames is available. The model must be a 3-D hand model with classes
    /// in [`Shape`] order.
    pub fn push(
        &mut self,
        model: &LstmModel,
        t: f64,
        joints: &Joints,
    ) -> Result<Option<Prediction>, GestureError> {
        self.push_frame(model, t, joints, true)
    }

    /// [`StreamClassifier::push`], running the model only when `predict` is true: a kept
    /// frame always joins the window, so a caller that budgets the model's runs (the
    /// server, against a peer that sends many samples at once) keeps the window whole.
    pub fn push_frame(
        &mut self,
        model: &LstmModel,
        t: f64,
        joints: &Joints,
        predict: bool,
    ) -> Result<Option<Prediction>, GestureError> {
        let meta = model.meta();
        let InputKind::Hand3d {
            feature_set,
            convention,
        } = meta.input
        else {
            return Err(GestureError::Model("not a 3-D hand model".into()));
        };
        if meta.classes.len() != Shape::ALL.len() {
            return Err(GestureError::Model(
                "the model's classes are not the hand shapes".into(),
            ));
        }
        if !t.is_finite() {
            return Err(GestureError::Data("non-finite time".into()));
        }
        let interval = f64::from(meta.frame_interval);
        if let Some((last_t, _)) = self.last
            && (t <= last_t || t - last_t > 4.0 * interval)
        {
            self.reset();
        }
        if let Some(due) = self.next_due
            && t + 0.2 * interval < due
        {
            return Ok(None);
        }
        self.next_due = Some(self.next_due.map_or(t, |d| d.max(t - interval)) + interval);
        let f = frame_features(joints, self.handedness, convention)?;
        let mut v = Vec::with_capacity(feature_set.dim());
        let prev = self.last.as_ref().map(|(lt, lf)| (lf, (t - lt) as f32));
        push_feature_vector(feature_set, &f, prev, &mut v)?;
        let had_prev = self.last.is_some();
        self.last = Some((t, f));
        if !had_prev {
            // the first frame has no angular velocity; it only seeds eq 35
            return Ok(None);
        }
        self.window.push_back(v);
        while self.window.len() > meta.seq_len {
            self.window.pop_front();
        }
        if self.window.len() < meta.seq_len || !predict {
            return Ok(None);
        }
        self.flat.clear();
        for w in &self.window {
            self.flat.extend_from_slice(w);
        }
        let probs = model.predict_proba(&self.flat)?;
        let (i, confidence) = argmax(&probs);
        Ok(Some(Prediction {
            t,
            shape: Shape::from_index(i).unwrap_or(Shape::None),
            confidence,
            probs,
        }))
    }
}
