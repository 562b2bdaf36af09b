//! Fixed-length windows of per-frame feature vectors: the LSTM's input (`T` frames, paper §II.E).
//!
//! ```text
//! trial frames  f0 f1 f2 f3 f4 f5 f6 f7 ...        (f0 only serves as "previous" for eq 35)
//! windows          [f1 .. f4]                       label = trial.label_at(4), progress_at(4)
//!                     [f2 .. f5]                    ...
//! ```

use crate::GestureError;
use crate::features::{FeatureSet, FrameConvention, frame_features, push_feature_vector};
use crate::synth::Trial;
use serde::{Deserialize, Serialize};

/// Upper bound on the floats a set may hold (about 1 GiB).
pub const MAX_FLOATS: usize = 1 << 28;

/// Windows of `seq_len` frames of `dim` features, with labels.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SequenceSet {
    /// Frames per window.
    pub seq_len: usize,
    /// Features per frame.
    pub dim: usize,
    /// Row-major `[window][frame][feature]`.
    pub inputs: Vec<f32>,
    /// Class index per window.
    pub labels: Vec<u32>,
    /// Fraction of the transition seen at the window's last frame (1 for static samples).
    pub progress: Vec<f32>,
    /// Source (trial or row) index per window.
    pub group: Vec<u32>,
}

impl SequenceSet {
    /// An empty set.
    pub fn new(seq_len: usize, dim: usize) -> SequenceSet {
        SequenceSet {
            seq_len,
            dim,
            ..SequenceSet::default()
        }
    }

    /// Number of windows.
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    /// True when there are no windows.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    /// Checks that the fields agree (a set is plain data, and may have been read from a
    /// file): `len() * seq_len * dim` input floats, and a label, a progress and a group per
    /// window. Training and evaluation take only such a set.
    pub fn check(&self) -> Result<(), GestureError> {
        let floats = self
            .seq_len
            .checked_mul(self.dim)
            .and_then(|w| w.checked_mul(self.len()));
        if floats != Some(self.inputs.len())
            || self.progress.len() != self.len()
            || self.group.len() != self.len()
        {
            return Err(GestureError::Data(format!(
                "the set's fields disagree: {} input floats for {} windows of {} x {}, {} \
                 progress values, {} groups",
                self.inputs.len(),
                self.len(),
                self.seq_len,
                self.dim,
                self.progress.len(),
                self.group.len()
            )));
        }
        Ok(())
    }

    /// Adds a window of `seq_len * dim` floats.
    pub fn push(
        &mut self,
        window: &[f32],
        label: u32,
        progress: f32,
        group: u32,
    ) -> Result<(), GestureError> {
        if Some(window.len()) != self.seq_len.checked_mul(self.dim) {
            return Err(GestureError::Data(format!(
                "window has {} floats, expected {} x {}",
                window.len(),
                self.seq_len,
                self.dim
            )));
        }
        if self.inputs.len() + window.len() > MAX_FLOATS {
            return Err(GestureError::Data("data set too large".into()));
        }
        self.inputs.extend_from_slice(window);
        self.labels.push(label);
        self.progress.push(progress);
        self.group.push(group);
        Ok(())
    }

    /// The floats of window `i`.
    pub fn window(&self, i: usize) -> &[f32] {
        let w = self.seq_len * self.dim;
        &self.inputs[i * w..(i + 1) * w]
    }

    /// The windows whose index satisfies `keep`.
    pub fn filter(&self, mut keep: impl FnMut(usize) -> bool) -> SequenceSet {
        let mut out = SequenceSet::new(self.seq_len, self.dim);
        for i in 0..self.len() {
            if keep(i) {
                out.inputs.extend_from_slice(self.window(i));
                out.labels.push(self.labels[i]);
                out.progress.push(self.progress[i]);
                out.group.push(self.group[i]);
            }
        }
        out
    }
}

/// How trials become windows.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowParams {
    /// Frames per window (the paper's T = 4).
    pub seq_len: usize,
    /// Features per frame.
    pub feature_set: FeatureSet,
    /// Palm-frame convention.
    pub convention: FrameConvention,
    /// Seconds between frames (the Δt of eq 35).
    pub frame_interval: f32,
}

impl Default for WindowParams {
    fn default() -> Self {
        WindowParams {
            seq_len: 4,
            feature_set: FeatureSet::COORD_LENGTH_ANGLE,
            convention: FrameConvention::Palm,
            frame_interval: 0.05,
        }
    }
}

impl WindowParams {
    /// Validates the parameters.
    pub fn check(&self) -> Result<(), GestureError> {
        if !(1..=64).contains(&self.seq_len) {
            return Err(GestureError::InvalidParam(
                "seq_len must be in 1..=64".into(),
            ));
        }
        if self.feature_set.is_empty() {
            return Err(GestureError::InvalidParam("empty feature set".into()));
        }
        if !(self.frame_interval.is_finite() && self.frame_interval > 0.0) {
            return Err(GestureError::InvalidParam(
                "frame_interval must be positive".into(),
            ));
        }
        Ok(())
    }
}

/// Per-frame feature vectors of one trial (frame 0 has zero angular velocity).
pub fn trial_features(trial: &Trial, params: &WindowParams) -> Result<Vec<Vec<f32>>, GestureError> {
    let per_frame = trial
        .frames
        .iter()
        .map(|j| frame_features(j, trial.handedness, params.convention))
        .collect::<Result<Vec<_>, _>>()?;
    let mut out = Vec::with_capacity(per_frame.len());
    for (t, f) in per_frame.iter().enumerate() {
        let prev = (t > 0).then(|| (&per_frame[t - 1], params.frame_interval));
        let mut v = Vec::with_capacity(params.feature_set.dim());
        push_feature_vector(params.feature_set, f, prev, &mut v)?;
        out.push(v);
    }
    Ok(out)
}

/// Every window of every trial whose frames all have a previous frame.
pub fn windows_from_trials(
    trials: &[Trial],
    params: &WindowParams,
) -> Result<SequenceSet, GestureError> {
    params.check()?;
    let dim = params.feature_set.dim();
    let mut set = SequenceSet::new(params.seq_len, dim);
    let mut buf = Vec::with_capacity(params.seq_len * dim);
    for (ti, trial) in trials.iter().enumerate() {
        let feats = trial_features(trial, params)?;
        for end in params.seq_len..feats.len() {
            buf.clear();
            for f in &feats[end + 1 - params.seq_len..=end] {
                buf.extend_from_slice(f);
            }
            let group =
                u32::try_from(ti).map_err(|_| GestureError::Data("too many trials".into()))?;
            set.push(
                &buf,
                trial.label_at(end).index() as u32,
                trial.progress_at(end),
                group,
            )?;
        }
    }
    Ok(set)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::SynthParams;

    #[test]
    fn windows_cover_each_trial_with_labels_and_progress() {
        let trials = SynthParams {
            players: 1,
            repeats: 1,
            ..SynthParams::default()
        }
        .generate()
        .unwrap();
        let p = WindowParams::default();
        let set = windows_from_trials(&trials, &p).unwrap();
        let expected: usize = trials.iter().map(|t| t.frames.len() - p.seq_len).sum();
        assert_eq!(set.len(), expected);
        assert_eq!(set.dim, 70);
        assert_eq!(set.inputs.len(), expected * 4 * 70);
        assert!(set.progress.contains(&0.0));
        assert!(set.progress.contains(&1.0));
        let sub = set.filter(|i| set.progress[i] == 1.0);
        assert!(sub.len() < set.len() && !sub.is_empty());
    }
}
