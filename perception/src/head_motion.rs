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
//!   own acceleration, and a hand stroke (a 0.1 m/s stroke lasts about as long as a slow
//!   head move and has the same bump-shaped speed profile) can even make the fitted gain
//!   negative. An optional second, *long* window addresses it (off by default):
//!
//!   ```text
//!    long window (long_window_s), only if |v_hd| > min_head_speed on long_moving_fraction of it
//!      signal: velocities (v_l, v_hd) or displacements (tracker p, integral of v_hd)
//!      remove a polynomial of long_detrend_degree in time from both (Gram-Schmidt basis)
//!      optionally project both off the hand's direction u = mean v_l / |mean v_l|
//!        (when |mean v_l| > long_orth_min_hand_speed: the stroke lives along u)
//!      flag also if R^2_long > long_r2_threshold and 0 < g_long <= max_gain
//!   ```
//!
//!   The filter bench measures both what it catches and the price: the `control` stream
//!   has the same head motion perfectly compensated, so every flag there discards real
//!   hand motion (`bench::HeadMotionRates::control_flag_rate`). Measured with
//!   `tune_head` (`bench.rs`; parameters chosen on seeds 77-80, checked on 81-88, 120 s
//!   each; "bench" is `farhand bench filter --seed 1`, 60 s), caught / control flagged:
//!
//!   ```text
//!                                         77-80           81-88           bench seed 1
//!    short window only (default)          124/126  7.7 %  242/246  8.8 %  15/16   9.2 %
//!    + long 0.6 s, displacement, orth.    126/126  9.6 %  244/246 10.8 %  16/16  11.4 %
//!    + long 0.8 s, same                   125/126  8.3 %  242/246  9.5 %  16/16  10.5 %
//!   ```
//!
//!   No still-head window was flagged in any of these. Also measured, for the record:
//!   velocities instead of displacements in the long window, a quadratic or cubic
//!   detrend, windows of 0.6-1.2 s, a looser moving-head condition (75 % of the window),
//!   requiring both halves of the long window to agree, and the orthogonal projection in
//!   the short window. None caught more on 81-88 than the preset, and none caught more
//!   there than the default without flagging 1-4 points more of the control. The slow
//!   episodes still missed have 2-5 cm/s of coupled velocity on top of 9-16 cm/s hand
//!   strokes of the same shape: the evidence in a window is weak, and any test loose
//!   enough to find it finds the hand's own motion as often.
//!   [`HeadMotionParams::headset_velocity_with_long_window`] is the preset for a deployment
//!   that prefers catching every head move to keeping every hand motion.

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
    /// `HeadsetVelocity`: length (s) of the second, long window, used only while the head
    /// has been moving along it (`long_moving_fraction`); 0: no long window (the default).
    /// Must be at least `window_s`.
    pub long_window_s: f64,
    /// `HeadsetVelocity`: what the long window regresses.
    pub long_signal: LongWindowSignal,
    /// `HeadsetVelocity`: degree of the polynomial in time removed from both signals over
    /// the long window (0: the mean only; at most 3).
    pub long_detrend_degree: usize,
    /// `HeadsetVelocity`: R^2 above which the long window flags.
    pub long_r2_threshold: f64,
    /// `HeadsetVelocity`: fraction of the long window's samples whose headset speed must
    /// exceed `min_head_speed` before the long window is used (1: all of them).
    pub long_moving_fraction: f64,
    /// `HeadsetVelocity`: mean tracker speed (m/s) over the long window above which the
    /// long window's regression is made orthogonally to the hand's direction of motion
    /// (the mean tracker velocity), where the hand's own stroke does not reach (0: never).
    pub long_orth_min_hand_speed: f64,
}

/// What the long window of the `HeadsetVelocity` test regresses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum LongWindowSignal {
    /// Tracker velocity on headset velocity, as the short window.
    Velocity,
    /// Tracker position on headset displacement (the reference velocity integrated).
    Displacement,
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
            long_window_s: 0.0,
            long_signal: LongWindowSignal::Velocity,
            long_detrend_degree: 1,
            long_r2_threshold: 0.5,
            long_moving_fraction: 1.0,
            long_orth_min_hand_speed: 0.0,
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
            // no long window (its settings as in the paper's set-up, where it is off too)
            ..Self::hand_velocity()
        }
    }

    /// WebXR defaults plus the long window (0.6 s, head displacement, linear detrend,
    /// R^2 > 0.2, head moving all along it, orthogonal to the hand's direction above
    /// 0.1 m/s): catches slow head moves during hand strokes that the short window misses,
    /// at the price of discarding more real hand motion while the head moves (module docs).
    pub fn headset_velocity_with_long_window() -> Self {
        Self {
            long_window_s: 0.6,
            long_signal: LongWindowSignal::Displacement,
            long_detrend_degree: 1,
            long_r2_threshold: 0.2,
            long_moving_fraction: 1.0,
            long_orth_min_hand_speed: 0.1,
            ..Self::headset_velocity()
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
        check_range("long_window_s", self.long_window_s, 0.0, 10.0)?;
        if self.long_window_s > 0.0 && self.long_window_s < self.window_s {
            return Err(param("long_window_s", "must be 0 or at least window_s"));
        }
        if self.long_detrend_degree > 3 {
            return Err(param("long_detrend_degree", "must be at most 3"));
        }
        check_range("long_r2_threshold", self.long_r2_threshold, -1e6, 1.0)?;
        check_range("long_moving_fraction", self.long_moving_fraction, 0.0, 1.0)?;
        check_range(
            "long_orth_min_hand_speed",
            self.long_orth_min_hand_speed,
            0.0,
            1e3,
        )?;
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
            head_disp: Vector3::zeros(),
        })
    }
}

/// Decision for one sample.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct HeadMotionState {
    /// Whether the tracker's motion in this window is attributed to the head.
    pub flagged: bool,
    /// R^2 of the current (short) window (`None` until enough samples).
    pub r2: Option<f64>,
    /// Least-squares gain of tracker velocity on headset velocity (`HeadsetVelocity` only;
    /// the long window's gain when only the long window flagged).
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
    /// Tracker position.
    p: Vector3<f64>,
    /// Reference velocity integrated since the detector started (m).
    d: Vector3<f64>,
}

/// Sliding-window R^2 head-motion test; build it with [`HeadMotionParams::check`].
#[derive(Debug, Clone)]
pub struct HeadMotionDetector {
    params: HeadMotionParams,
    raw: VecDeque<Raw>,
    pairs: VecDeque<Pair>,
    last_t: Option<f64>,
    head_disp: Vector3<f64>,
}

impl HeadMotionDetector {
    /// Forgets all samples (e.g. after the track was lost).
    pub fn reset(&mut self) {
        self.raw.clear();
        self.pairs.clear();
        self.last_t = None;
        self.head_disp = Vector3::zeros();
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
        if let (Some(l), Some(prev)) = (self.last_t, self.raw.back()) {
            // trapezoid integration of the reference velocity
            self.head_disp += (prev.r + reference_velocity) * (0.5 * (t - l));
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
            self.pairs.push_back(Pair {
                t,
                vl,
                vr,
                p: *tracker_position,
                d: self.head_disp,
            });
        }
        while self.pairs.len() > HEAD_MOTION_MAX_SAMPLES
            || self
                .pairs
                .front()
                .is_some_and(|p| p.t <= t - self.params.window_s.max(self.params.long_window_s))
        {
            self.pairs.pop_front();
        }
        Ok(self.decide())
    }

    fn decide(&self) -> HeadMotionState {
        let total = self.pairs.len();
        let Some(last) = self.pairs.back().copied() else {
            return HeadMotionState::default();
        };
        // the short window: pairs of the last `window_s` (more are kept for the long one)
        let start = self
            .pairs
            .iter()
            .position(|p| p.t > last.t - self.params.window_s)
            .unwrap_or(total);
        let short: Vec<Pair> = self.pairs.range(start..).copied().collect();
        let n = short.len();
        if n < self.params.min_samples {
            return HeadMotionState::default();
        }
        let nf = n as f64;
        match self.params.reference {
            HeadMotionReference::HandVelocity => {
                let mean_l = short.iter().map(|p| p.vl).sum::<Vector3<f64>>() / nf; // eq 38
                let ss_tot: f64 = short.iter().map(|p| (p.vl - mean_l).norm_squared()).sum(); // eq 39
                let ss_res: f64 = short.iter().map(|p| (p.vl - p.vr).norm_squared()).sum(); // eq 41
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
                let rms_head = (short.iter().map(|p| p.vr.norm_squared()).sum::<f64>() / nf).sqrt();
                let degree = usize::from(self.params.detrend);
                let samples: Vec<_> = short.iter().map(|p| (p.t, p.vl, p.vr)).collect();
                let (r2, g) = partial_fit(&samples, degree, None);
                let bound = |g: f64| g > 0.0 && g <= self.params.max_gain;
                let short_flag = rms_head > self.params.min_head_speed
                    && r2 > self.params.r2_threshold
                    && bound(g);
                let long = self.long_fit();
                let long_flag =
                    long.is_some_and(|(r2l, gl)| r2l > self.params.long_r2_threshold && bound(gl));
                let (flagged, g) = match long {
                    Some((_, gl)) if long_flag && !short_flag => (true, gl),
                    _ => (short_flag, g),
                };
                HeadMotionState {
                    flagged,
                    r2: Some(r2),
                    gain: Some(g),
                    substitute_velocity: flagged.then(|| (last.vl - last.vr * g).into()),
                }
            }
        }
    }

    /// The long window's partial regression `(R^2, gain)`, or `None` when it is off, not
    /// yet full, or the head has not moved faster than `min_head_speed` all along it.
    fn long_fit(&self) -> Option<(f64, f64)> {
        let w = self.params.long_window_s;
        let last = self.pairs.back()?;
        let first = self.pairs.front()?;
        if w <= 0.0
            || last.t - first.t < 0.9 * w
            || self.pairs.len() < self.params.min_samples
            || (self
                .pairs
                .iter()
                .filter(|p| p.vr.norm() > self.params.min_head_speed)
                .count() as f64)
                < self.params.long_moving_fraction * self.pairs.len() as f64
        {
            return None;
        }
        let samples: Vec<_> = match self.params.long_signal {
            LongWindowSignal::Velocity => self.pairs.iter().map(|p| (p.t, p.vl, p.vr)).collect(),
            LongWindowSignal::Displacement => self.pairs.iter().map(|p| (p.t, p.p, p.d)).collect(),
        };
        // the hand's own direction of motion (unit mean tracker velocity)
        let min_speed = self.params.long_orth_min_hand_speed;
        let mean_vl =
            self.pairs.iter().map(|p| p.vl).sum::<Vector3<f64>>() / self.pairs.len() as f64;
        let u = (min_speed > 0.0 && mean_vl.norm() > min_speed).then(|| mean_vl.normalize());
        let (r2, g) = partial_fit(&samples, self.params.long_detrend_degree, u);
        Some((r2, g))
    }
}

/// Partial regression of `l` on `r` given a polynomial of `degree` in time (Frisch-Waugh:
/// both are projected off the polynomial, then `l` is regressed on `r` through the
/// origin). Returns `(R^2, gain)`; both are 0 when nothing above rounding error is left
/// of either signal.
fn partial_fit(
    samples: &[(f64, Vector3<f64>, Vector3<f64>)],
    degree: usize,
    without: Option<Vector3<f64>>,
) -> (f64, f64) {
    let n = samples.len();
    if n == 0 {
        return (0.0, 0.0);
    }
    let mean_t = samples.iter().map(|s| s.0).sum::<f64>() / n as f64;
    let half = samples
        .iter()
        .map(|s| (s.0 - mean_t).abs())
        .fold(0.0, f64::max)
        .max(1e-12);
    // orthonormal polynomial basis over the sample times (Gram-Schmidt on 1, x, x^2, ...)
    let mut basis: Vec<Vec<f64>> = Vec::new();
    for k in 0..=degree.min(n.saturating_sub(1)) {
        let mut b: Vec<f64> = samples
            .iter()
            .map(|s| ((s.0 - mean_t) / half).powi(k as i32))
            .collect();
        for _ in 0..2 {
            for e in &basis {
                let c: f64 = b.iter().zip(e).map(|(x, y)| x * y).sum();
                b.iter_mut().zip(e).for_each(|(x, y)| *x -= c * y);
            }
        }
        let norm = b.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm > 1e-9 * (n as f64).sqrt() {
            b.iter_mut().for_each(|x| *x /= norm);
            basis.push(b);
        }
    }
    let project_off = |get: &dyn Fn(usize) -> Vector3<f64>| -> Vec<Vector3<f64>> {
        let mut v: Vec<Vector3<f64>> = (0..n).map(get).collect();
        for e in &basis {
            let c: Vector3<f64> = v.iter().zip(e).map(|(x, y)| x * *y).sum();
            v.iter_mut().zip(e).for_each(|(x, y)| *x -= c * *y);
        }
        v
    };
    let mut l = project_off(&|i| samples[i].1);
    let mut r = project_off(&|i| samples[i].2);
    if let Some(u) = without {
        for x in l.iter_mut().chain(r.iter_mut()) {
            *x -= u * u.dot(x);
        }
    }
    let (mut ss_tot, mut srr, mut slr) = (0.0, 0.0, 0.0);
    for (li, ri) in l.iter().zip(&r) {
        ss_tot += li.norm_squared();
        srr += ri.norm_squared();
        slr += li.dot(ri);
    }
    // what is left after the projection must stand above rounding error
    let raw_ll: f64 = samples.iter().map(|s| s.1.norm_squared()).sum();
    let raw_rr: f64 = samples.iter().map(|s| s.2.norm_squared()).sum();
    if srr <= 1e-20 * raw_rr || ss_tot <= 1e-20 * raw_ll {
        return (0.0, 0.0);
    }
    let g = slr / srr;
    let ss_res: f64 = l
        .iter()
        .zip(&r)
        .map(|(li, ri)| (li - ri * g).norm_squared())
        .sum();
    (1.0 - ss_res / ss_tot, g)
}

impl HeadMotionDetector {
    /// Which reference velocity this detector expects.
    pub fn reference(&self) -> HeadMotionReference {
        self.params.reference
    }

    /// The parameters in use.
    pub fn params(&self) -> &HeadMotionParams {
        &self.params
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series(
        f: impl Fn(f64) -> (Vector3<f64>, Vector3<f64>),
    ) -> Vec<(f64, Vector3<f64>, Vector3<f64>)> {
        (0..60)
            .map(|i| {
                let t = 10.0 + i as f64 / 90.0;
                let (l, r) = f(t);
                (t, l, r)
            })
            .collect()
    }

    #[test]
    fn partial_fit_sees_the_gain_past_a_polynomial_trend() {
        // l = quadratic hand motion + 0.2 r, with r not a polynomial
        let s = series(|t| {
            let r = Vector3::new((9.0 * t).sin(), 0.0, (7.0 * t).cos());
            let hand = Vector3::new(1.0 + 2.0 * t - 5.0 * (t - 10.0).powi(2), 0.3 * t, 0.0);
            (hand + r * 0.2, r)
        });
        let (r2, g) = partial_fit(&s, 2, None);
        assert!((g - 0.2).abs() < 1e-6, "{g}");
        assert!(r2 > 1.0 - 1e-6, "{r2}");
        // a linear detrend leaves part of the quadratic in l: lower R^2
        let (r2_lin, _) = partial_fit(&s, 1, None);
        assert!(r2_lin < 0.99, "{r2_lin}");
        // projecting off the x axis keeps the z coupling
        let (r2_o, g_o) = partial_fit(&s, 2, Some(Vector3::x()));
        assert!(
            (g_o - 0.2).abs() < 1e-6 && r2_o > 1.0 - 1e-6,
            "{g_o} {r2_o}"
        );
    }

    #[test]
    fn partial_fit_finds_nothing_when_the_reference_is_the_trend() {
        // a reference that is itself linear in time is removed by the detrend
        let s = series(|t| (Vector3::new(t, 0.0, 0.0), Vector3::new(2.0 * t, 0.0, 0.0)));
        let (r2, g) = partial_fit(&s, 1, None);
        assert_eq!((r2, g), (0.0, 0.0));
        assert_eq!(partial_fit(&[], 2, None), (0.0, 0.0));
    }

    #[test]
    fn long_window_parameters_are_checked() {
        let ok = HeadMotionParams::headset_velocity_with_long_window();
        assert!(ok.check().is_ok());
        for bad in [
            HeadMotionParams {
                long_window_s: 0.2, // shorter than window_s
                ..ok.clone()
            },
            HeadMotionParams {
                long_window_s: f64::NAN,
                ..ok.clone()
            },
            HeadMotionParams {
                long_detrend_degree: 4,
                ..ok.clone()
            },
            HeadMotionParams {
                long_moving_fraction: 1.5,
                ..ok.clone()
            },
            HeadMotionParams {
                long_orth_min_hand_speed: -1.0,
                ..ok.clone()
            },
        ] {
            assert!(bad.check().is_err(), "{bad:?}");
        }
    }
}
