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
//!
//!   Two refinements make the test see past the hand's own motion. `detrend`: over a
//!   window of a few hundred milliseconds the hand's velocity is close to linear in time
//!   (locally constant acceleration), so a linear trend is removed from both velocities
//!   before the regression (Frisch-Waugh: the regression on the residuals is the partial
//!   regression of `v_l` on `v_hd` given the trend), and `SS_tot` is the residual variance.
//!   Without it, a moving hand's velocity change fills `SS_tot` and buries a weak coupling;
//!   with it, the R^2 measures how much of what the hand's smooth motion does not explain
//!   moves with the head. `max_gain`: a compensation error moves the joints by at most the
//!   head's own motion (gain 1 is a tracker fixed to the head, the paper's case), so a
//!   fitted gain above 1 is the hand correlating with the head by chance.
//!
//!   ```text
//!    window (0.3 s) of (t_i, v_l,i, v_hd,i)
//!      residuals  l_i = v_l,i - mean - b_l (t_i - mean t),  r_i = v_hd,i - mean - b_r (t_i - mean t)
//!      g = sum l.r / sum |r|^2,   R^2 = 1 - sum |l - g r|^2 / sum |l|^2
//!      flag  <=>  rms |v_hd| > min_head_speed  and  R^2 > r2_threshold  and  0 < g <= max_gain
//!   ```
//!
//!   What remains hard is slow head motion (over a second or more) while the hand moves:
//!   its coupled drift is then nearly linear over the window and is taken for the hand's
//!   own acceleration; a longer window would see it but lets the hand's smooth motion
//!   correlate with the head's by chance far more often (the filter bench measures both,
//!   see `bench::HeadMotionRates::control_flag_rate`).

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
    /// `HeadsetVelocity`: remove a linear trend in time from both velocities before the
    /// regression (the hand's own motion taken as locally constant acceleration).
    pub detrend: bool,
    /// `HeadsetVelocity`: largest plausible gain of tracker velocity on headset velocity
    /// (1: the joints move at most as much as the head; infinity: no bound).
    pub max_gain: f64,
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
            detrend: false,
            max_gain: f64::INFINITY,
        }
    }

    /// Defaults for WebXR (headset velocity reference).
    pub fn headset_velocity() -> Self {
        Self {
            reference: HeadMotionReference::HeadsetVelocity,
            window_s: 0.3,
            velocity_span_s: 0.1,
            r2_threshold: 0.06,
            min_residual_speed: 0.0,
            min_head_speed: 0.05,
            min_samples: 8,
            detrend: true,
            max_gain: 1.0,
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
        if self.max_gain.is_nan() || self.max_gain <= 0.0 {
            return Err(param("max_gain", "must be > 0 (infinity: no bound)"));
        }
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
                // (smooth) motion, the variation is where head-coupled drift shows. With
                // `detrend`, a linear trend in time per axis goes too.
                let pairs = &self.pairs;
                let mean_r = pairs.iter().map(|p| p.vr).sum::<Vector3<f64>>() / nf;
                let rms_head = (pairs.iter().map(|p| p.vr.norm_squared()).sum::<f64>() / nf).sqrt();
                let mean_t = pairs.iter().map(|p| p.t).sum::<f64>() / nf;
                let (mut slope_l, mut slope_r) = (Vector3::zeros(), Vector3::zeros());
                if self.params.detrend {
                    let stt: f64 = pairs.iter().map(|p| (p.t - mean_t).powi(2)).sum();
                    if stt > 0.0 {
                        for p in pairs {
                            slope_l += (p.vl - mean_l) * ((p.t - mean_t) / stt);
                            slope_r += (p.vr - mean_r) * ((p.t - mean_t) / stt);
                        }
                    }
                }
                let residuals = |p: &Pair| {
                    let dt = p.t - mean_t;
                    (p.vl - mean_l - slope_l * dt, p.vr - mean_r - slope_r * dt)
                };
                let (mut ss_tot, mut srr, mut slr) = (0.0, 0.0, 0.0);
                for p in pairs {
                    let (l, r) = residuals(p);
                    ss_tot += l.norm_squared();
                    srr += r.norm_squared();
                    slr += l.dot(&r);
                }
                let g = if srr > 0.0 { slr / srr } else { 0.0 };
                let ss_res: f64 = pairs
                    .iter()
                    .map(|p| {
                        let (l, r) = residuals(p);
                        (l - r * g).norm_squared()
                    })
                    .sum();
                let r2 = if ss_tot > 0.0 {
                    1.0 - ss_res / ss_tot
                } else {
                    0.0
                };
                let flagged = rms_head > self.params.min_head_speed
                    && r2 > self.params.r2_threshold
                    && g > 0.0
                    && g <= self.params.max_gain;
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
