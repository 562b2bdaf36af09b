//! Head-motion rejection by the coefficient of determination R^2 (eq 38-42).
//!
//! Over a sliding window the tracker's hand velocity `v_l` (a difference of tracker
//! positions over `velocity_span_s`) is compared with an independent reference velocity,
//! averaged over the same span so both describe the same interval:
//!
//! ```text
//!  tracker p_t --diff over span--> v_l ---+
//!                                         +--> window (window_s) --> SS_tot, SS_res, R^2 --> flag
//!  reference v_t --mean over span--> v_r -+
//! ```
//!
//! Two references, one per deployment:
//!
//! - [`HeadMotionReference::HandVelocity`] is the paper's set-up: a tracker fixed on the head
//!   and a palm IMU giving the hand's own velocity `v_h`. `SS_tot = sum |v_l - mean v_l|^2`
//!   (eq 39), `SS_res = sum |v_l - v_h|^2` (eq 41), `R^2 = 1 - SS_res / SS_tot` (eq 42).
//!   A low R^2 means the tracker saw motion the hand did not make: the head moved. The
//!   window is flagged when `R^2 < r2_threshold` and the residual is above a noise floor
//!   (`min_residual_speed`): with a still hand `SS_tot` is pure noise and eq 42 means
//!   nothing, so the floor keeps still-hand windows from being flagged. While flagged, the
//!   tracker's velocity is discarded and `v_h` is the substitute.
//! - [`HeadMotionReference::HeadsetVelocity`] is WebXR: hand joints already come in a
//!   world-fixed reference space, because the runtime subtracts the headset's own motion.
//!   Head motion then shows up only where that compensation is imperfect (latency between
//!   the head pose and the hand pose, or drift of the hand tracker), and such an error moves
//!   *with the head*. The reference is the headset's velocity `v_hd`; the tracker velocity
//!   is regressed on it within the window, both centred on their window means (the hand's
//!   own smooth motion mostly sits in the mean): `v_l - mean ≈ g (v_hd - mean)`, and
//!   `R^2 = 1 - SS_res / SS_tot` with `SS_res = sum |(v_l - mean) - g (v_hd - mean)|^2`. A *high* R^2 while
//!   the head is moving (`min_head_speed`) means the "hand" motion is tracker error coupled
//!   to the head: the window is flagged and `v_l - g v_hd` (the part not explained by the
//!   head) is the substitute. A real hand motion that happens to copy the head's (walking
//!   with the hand held still relative to the body) is indistinguishable and is flagged too.

use std::collections::VecDeque;

use nalgebra::Vector3;

use crate::error::{PerceptionError, Result, check_positive, check_range, param};
use crate::quat;

/// Largest number of samples a window may hold.
pub const HEAD_MOTION_MAX_SAMPLES: usize = 4096;

/// Which independent velocity the test compares against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum HeadMotionReference {
    /// The paper: head-mounted tracker, palm IMU velocity as reference; low R^2 flags.
    HandVelocity,
    /// WebXR: world-fixed joints, headset velocity as reference; high R^2 flags.
    HeadsetVelocity,
}

/// Parameters of [`HeadMotionDetector`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct HeadMotionParams {
    /// Reference velocity kind.
    pub reference: HeadMotionReference,
    /// Sliding window length (s).
    pub window_s: f64,
    /// Span over which tracker positions are differenced into a velocity (s).
    pub velocity_span_s: f64,
    /// R^2 threshold (flag below it for `HandVelocity`, above it for `HeadsetVelocity`).
    pub r2_threshold: f64,
    /// `HandVelocity`: RMS residual speed (m/s) below which a window is never flagged.
    pub min_residual_speed: f64,
    /// `HeadsetVelocity`: RMS head speed (m/s) below which a window is never flagged.
    pub min_head_speed: f64,
    /// Fewest velocity pairs in a window before a decision is made.
    pub min_samples: usize,
}

impl HeadMotionParams {
    /// Defaults for the paper's palm-IMU set-up.
    pub fn hand_velocity() -> Self {
        Self {
            reference: HeadMotionReference::HandVelocity,
            window_s: 0.3,
            velocity_span_s: 0.05,
            r2_threshold: 0.5,
            min_residual_speed: 0.03,
            min_head_speed: 0.0,
            min_samples: 8,
        }
    }

    /// Defaults for WebXR (headset velocity reference).
    pub fn headset_velocity() -> Self {
        Self {
            reference: HeadMotionReference::HeadsetVelocity,
            window_s: 0.3,
            velocity_span_s: 0.1,
            r2_threshold: 0.25,
            min_residual_speed: 0.0,
            min_head_speed: 0.05,
            min_samples: 8,
        }
    }

    /// Validates and builds the detector.
    pub fn check(&self) -> Result<HeadMotionDetector> {
        check_positive("window_s", self.window_s)?;
        check_positive("velocity_span_s", self.velocity_span_s)?;
        if self.velocity_span_s >= self.window_s {
            return Err(param("velocity_span_s", "must be shorter than window_s"));
        }
        check_range("r2_threshold", self.r2_threshold, -1e6, 1.0)?;
        check_range("min_residual_speed", self.min_residual_speed, 0.0, 1e3)?;
        check_range("min_head_speed", self.min_head_speed, 0.0, 1e3)?;
        if self.min_samples < 2 || self.min_samples > HEAD_MOTION_MAX_SAMPLES {
            return Err(param(
                "min_samples",
                format!("must be in 2..={HEAD_MOTION_MAX_SAMPLES}"),
            ));
        }
        Ok(HeadMotionDetector {
            params: self.clone(),
            raw: VecDeque::new(),
            pairs: VecDeque::new(),
            last_t: None,
        })
    }
}

/// Decision for one sample.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct HeadMotionState {
    /// Whether the tracker's motion in this window is attributed to the head.
    pub flagged: bool,
    /// R^2 of the current window (`None` until enough samples).
    pub r2: Option<f64>,
    /// Least-squares gain of tracker velocity on headset velocity (`HeadsetVelocity` only).
    pub gain: Option<f64>,
    /// Velocity to use instead of the tracker's while flagged (m/s).
    pub substitute_velocity: Option<[f64; 3]>,
}

#[derive(Debug, Clone, Copy)]
struct Raw {
    t: f64,
    p: Vector3<f64>,
    r: Vector3<f64>,
}

#[derive(Debug, Clone, Copy)]
struct Pair {
    t: f64,
    vl: Vector3<f64>,
    vr: Vector3<f64>,
}

/// Sliding-window R^2 head-motion test; build it with [`HeadMotionParams::check`].
#[derive(Debug, Clone)]
pub struct HeadMotionDetector {
    params: HeadMotionParams,
    raw: VecDeque<Raw>,
    pairs: VecDeque<Pair>,
    last_t: Option<f64>,
}

impl HeadMotionDetector {
    /// Forgets all samples (e.g. after the track was lost).
    pub fn reset(&mut self) {
        self.raw.clear();
        self.pairs.clear();
        self.last_t = None;
    }

    /// Adds a tracker position (m) and the reference velocity (m/s) at `t`.
    pub fn push(
        &mut self,
        t: f64,
        tracker_position: &Vector3<f64>,
        reference_velocity: &Vector3<f64>,
    ) -> Result<HeadMotionState> {
        if !t.is_finite() {
            return Err(PerceptionError::NonFinite { what: "time" });
        }
        if !quat::vec_finite(tracker_position) || !quat::vec_finite(reference_velocity) {
            return Err(PerceptionError::NonFinite {
                what: "head-motion input",
            });
        }
        if let Some(l) = self.last_t
            && t < l
        {
            return Err(PerceptionError::TimeWentBackwards { t, last: l });
        }
        self.last_t = Some(t);
        let span = self.params.velocity_span_s;
        self.raw.push_back(Raw {
            t,
            p: *tracker_position,
            r: *reference_velocity,
        });
        while self.raw.len() > HEAD_MOTION_MAX_SAMPLES
            || self.raw.len() > 2 && self.raw[1].t <= t - span
        {
            self.raw.pop_front();
        }
        let first = self.raw[0];
        let dt = t - first.t;
        if dt >= 0.5 * span {
            let vl = (tracker_position - first.p) / dt;
            let vr = self.raw.iter().map(|s| s.r).sum::<Vector3<f64>>() / self.raw.len() as f64;
            self.pairs.push_back(Pair { t, vl, vr });
        }
        while self.pairs.len() > HEAD_MOTION_MAX_SAMPLES
            || self
                .pairs
                .front()
                .is_some_and(|p| p.t <= t - self.params.window_s)
        {
            self.pairs.pop_front();
        }
        Ok(self.decide())
    }

    fn decide(&self) -> HeadMotionState {
        let n = self.pairs.len();
        if n < self.params.min_samples {
            return HeadMotionState::default();
        }
        let nf = n as f64;
        let mean_l = self.pairs.iter().map(|p| p.vl).sum::<Vector3<f64>>() / nf; // eq 38
        let ss_tot: f64 = self
            .pairs
            .iter()
            .map(|p| (p.vl - mean_l).norm_squared())
            .sum(); // eq 39
        let last = self.pairs[n - 1];
        match self.params.reference {
            HeadMotionReference::HandVelocity => {
                let ss_res: f64 = self
                    .pairs
                    .iter()
                    .map(|p| (p.vl - p.vr).norm_squared())
                    .sum(); // eq 41
                let r2 = if ss_tot > 0.0 {
                    1.0 - ss_res / ss_tot
                } else {
                    1.0
                }; // eq 42
                let rms_res = (ss_res / nf).sqrt();
                let flagged =
                    rms_res > self.params.min_residual_speed && r2 < self.params.r2_threshold;
                HeadMotionState {
                    flagged,
                    r2: Some(r2),
                    gain: None,
                    substitute_velocity: flagged.then(|| last.vr.into()),
                }
            }
            HeadMotionReference::HeadsetVelocity => {
                // Centred regression: the window means carry most of the hand's own
                // (smooth) motion, the variation is where head-coupled drift shows.
                let mean_r = self.pairs.iter().map(|p| p.vr).sum::<Vector3<f64>>() / nf;
                let srr: f64 = self
                    .pairs
                    .iter()
                    .map(|p| (p.vr - mean_r).norm_squared())
                    .sum();
                let slr: f64 = self
                    .pairs
                    .iter()
                    .map(|p| (p.vl - mean_l).dot(&(p.vr - mean_r)))
                    .sum();
                let rms_head =
                    (self.pairs.iter().map(|p| p.vr.norm_squared()).sum::<f64>() / nf).sqrt();
                let g = if srr > 0.0 { slr / srr } else { 0.0 };
                let ss_res: f64 = self
                    .pairs
                    .iter()
                    .map(|p| ((p.vl - mean_l) - (p.vr - mean_r) * g).norm_squared())
                    .sum();
                let r2 = if ss_tot > 0.0 {
                    1.0 - ss_res / ss_tot
                } else {
                    0.0
                };
                let flagged = rms_head > self.params.min_head_speed
                    && r2 > self.params.r2_threshold
                    && g > 0.0;
                HeadMotionState {
                    flagged,
                    r2: Some(r2),
                    gain: Some(g),
                    substitute_velocity: flagged.then(|| (last.vl - last.vr * g).into()),
                }
            }
        }
    }
}

impl HeadMotionDetector {
    /// Which reference velocity this detector expects.
    pub fn reference(&self) -> HeadMotionReference {
        self.params.reference
    }
}
