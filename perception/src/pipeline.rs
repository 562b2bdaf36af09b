//! The per-operator pipeline the server runs for each tracked palm.
//!
//! ```text
//!  PalmSample --confidence / finite check--+--> head-motion test (R^2)
//!   (t, p, q, c, head, imu)                |      paper (palm IMU):  flagged --> UKF velocity update (IMU)
//!                                          |                         else    --> UKF position update (gated)
//!                                          |      WebXR (headset):   flagged --> offset c += g v_head dt
//!                                          |                         head still --> c decays (release_s)
//!                                          |                         UKF position update of p - c (gated)
//!                                          +--> particle filter (orientation, gated by angle)
//!  output = filtered pose (blended from the held pose after a re-acquisition), raw pose, state, flags
//!
//!  states:  Tracking --no sample for coast--> Coasting (hold) --lost_after_s--> Lost (hold)
//!           Coasting/Lost --sample near hold--> Tracking (continue)
//!           Lost or too many gated jumps --> re-initialise, blend over reacquire_blend_s
//!           gated samples that move as a hand can (manoeuvre rule) --> re-initialise moving, blend
//! ```
//!
//! Head motion with WebXR joints: the detector's gain `g` says how much of the headset's
//! velocity leaks into the world-fixed joints; while it flags, that part is integrated into
//! an offset `c` and taken off the tracker's positions, so the UKF keeps its position
//! anchor and the hand's own motion (the part the head does not explain) is kept whole.
//! Once the head is still the runtime's compensation error goes away, and `c` decays with
//! `head_release_s`; `head_max_offset_m` bounds what a wrongly flagged window can take off.
//! Integrating a substitute velocity instead (the paper's way, right for a palm IMU) drifts
//! here: the tracker's differenced velocity lags a stroke by half its span, and when the
//! flag drops the first true positions can be gated as a jump, leaving the filter coasting
//! on that velocity (excursions of 5 cm were seen on the bench).
//!
//! Measured with `farhand bench filter` (seed 1, headset stream, `HeadMotionRates::
//! pipeline_rms_mm`: RMS error against the true hand over the head-motion episodes and the
//! second after each):
//!
//! ```text
//!                                      coupled stream   control (nothing to compensate)
//!   no head-motion test                    23.1 mm            0.41 mm
//!   substitute velocity (the paper's)      19.3 mm            3.9 mm
//!   offset, uncapped                       11.2 mm            5.5 mm
//!   offset, capped at 4 cm (default)       12.0 mm            5.5 mm
//!   offset, capped at 1 cm                 18.6 mm            3.6 mm
//! ```
//!
//! The price on the control stream is the test's wrongly flagged windows (9 % of its
//! head-moving samples), each taking a spurious share of the head's motion off the hand;
//! the cap trades one column for the other (seeds 77-80: 11.1-13.0 mm coupled, 2.5-7.8 mm
//! control at 4 cm). A head that follows the hand (eye-hand coordination: a third of the
//! hand's speed, 0.1 s behind) is not flagged (0 %): the fitted gain is about 3, beyond
//! `max_gain`. What the test cannot tell from a leak is the head moving as much as the
//! hand or more, e.g. the operator leaning or stepping with the hand held to the body:
//! with the head at 0.8x / 1.5x the hand's speed, 10 % / 42 % of the samples are flagged
//! and the output is off by 4.9 / 30 mm RMS (0.4 mm without the test; the cap bounds it).
//! A deployment whose runtime compensates head motion well can turn the
//! test off (`head_motion: None`; `farhand serve --head-motion off`).
//!
//! The output never jumps: while samples are missing the last filtered pose is held (not
//! extrapolated); a re-initialised filter is faded in from the held pose with a smoothstep
//! over `reacquire_blend_s`; isolated jumps are rejected by the UKF innovation gate and by
//! an angle gate on orientation, and only a jump that persists for
//! `max_consecutive_rejects` samples is taken as a real relocation (then blended).
//!
//! Gated samples are not only glitches. A hand that turns round faster than the bank's
//! models allow (a reversal from one frame to the next, a stalled client's longer step)
//! is gated too, and while it is the filter predicts on at its old velocity, while the
//! bank's mode weights, which only accepted samples move, stay where they were. Measured on
//! a hand going back and forth along a 10 cm semicircle at 0.63 m/s, 60 Hz with every 13th
//! frame late (`a_sharp_reversal_is_followed_not_extrapolated`): the output ran 21 cm off
//! the path before two rules were added. (1) Gated samples count as missing for the output
//! once they have gone on for longer than `coast_after_s`: the pose is held, not
//! extrapolated, and faded back in afterwards. (2) The manoeuvre rule: a run of gated
//! samples that starts where the hand could have got to from the last accepted sample
//! (at 1.5x the speed it had there, or `manoeuvre_start_step_m` from rest, or on the line
//! through that sample and the one before it, bent no sharper than a hand), whose steps are
//! no faster than `manoeuvre_max_speed_m_s` and whose newest three samples bend no sharper
//! than `manoeuvre_max_accel_m_s2`, is the hand; from its second sample the filter starts
//! over there with the run's velocity (then blended). A tracker glitch is a step in
//! position (2-8 cm on the bench), so it fails the first test and is still gated for up to
//! `max_consecutive_rejects` samples (`a_glitch_that_persists_is_not_taken_for_a_manoeuvre`).
//! With both, the semicircle stays within 13 mm of the path (the fades after the turns and
//! the stalls), and `farhand bench filter` prints the same figures as without them. The
//! property test `a_hand_like_path_is_followed_at_irregular_rates` (random paths up to about
//! 2.5 m/s and 40 m/s^2, seen at an irregular 33-125 Hz) holds the output within 30 mm of
//! the hand; without the rules a quarter of such paths were followed over 13 cm off. (Tried
//! and not kept: widening the UKF's smallest gated innovation with the step, `a dt^2 / 2`,
//! for brisk hands at low rates; it let the first sample after an abrupt start through
//! the gate, after which the bank swung between modes for a quarter of a second.)

use nalgebra::{UnitQuaternion, Vector3};

use crate::error::{PerceptionError, Result, check_positive, check_range, param};
use crate::head_motion::{HeadMotionDetector, HeadMotionParams, HeadMotionReference};
use crate::particle::{OrientationInput, ParticleFilter, ParticleParams};
use crate::quat;
use crate::ukf::{Ukf, UkfParams};

/// One raw palm pose sample as the server receives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PalmSample {
    /// Sample time (s), any monotonic origin.
    pub t: f64,
    /// Palm position (m) in the headset's reference space.
    pub position: Vector3<f64>,
    /// Palm orientation.
    pub orientation: UnitQuaternion<f64>,
    /// Tracker confidence in [0, 1] (1 when the tracker gives none).
    pub confidence: f64,
    /// Headset position (m) at the same time, if known.
    pub head_position: Option<Vector3<f64>>,
    /// Headset velocity (m/s), if known; otherwise differenced from `head_position`.
    pub head_velocity: Option<Vector3<f64>>,
    /// Palm velocity from an independent sensor (IMU, m/s): the paper's reference.
    pub hand_velocity: Option<Vector3<f64>>,
}

impl PalmSample {
    /// A sample with full confidence and no head or IMU data.
    pub fn new(t: f64, position: Vector3<f64>, orientation: UnitQuaternion<f64>) -> Self {
        Self {
            t,
            position,
            orientation,
            confidence: 1.0,
            head_position: None,
            head_velocity: None,
            hand_velocity: None,
        }
    }
}

/// Tracking state of the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum TrackState {
    /// No sample yet.
    Idle,
    /// Samples arriving and used.
    Tracking,
    /// Samples missing for less than `lost_after_s`; the pose is held.
    Coasting,
    /// Samples missing for `lost_after_s` or more; the pose is held.
    Lost,
}

/// Per-output flags.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct PoseFlags {
    /// The head-motion test attributed this sample's motion to the head.
    pub head_motion: bool,
    /// The position was rejected as a jump (gate).
    pub rejected_jump: bool,
    /// The orientation was rejected as a jump (angle gate).
    pub rejected_orientation: bool,
    /// The sample was below `min_confidence` (treated as missing).
    pub low_confidence: bool,
    /// The filters were re-initialised at this sample.
    pub reinitialized: bool,
    /// The output is blending from the held pose into the filter's.
    pub blending: bool,
}

/// What the pipeline produces for one sample or poll.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PipelineOutput {
    /// Time of this output (s).
    pub t: f64,
    /// Filtered palm position (m).
    pub position: Vector3<f64>,
    /// Filtered palm orientation.
    pub orientation: UnitQuaternion<f64>,
    /// Filtered palm velocity (m/s); zero while holding.
    pub velocity: Vector3<f64>,
    /// The raw sample this output is for (`None` for a poll without a sample).
    pub raw: Option<PalmSample>,
    /// Tracking state after this step.
    pub state: TrackState,
    /// Flags for this step.
    pub flags: PoseFlags,
    /// R^2 of the head-motion window, when the test runs.
    pub head_r2: Option<f64>,
}

/// Beyond a hand's reach from the held pose (`manoeuvre_max_speed_m_s` times the time since
/// it), this much more (m) makes a young track's restart a relocation that is faded in.
const YOUNG_RESTART_SLACK_M: f64 = 0.02;

/// Parameters of [`OperatorPipeline`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PipelineParams {
    /// Position filter.
    pub ukf: UkfParams,
    /// Orientation filter; `None` passes the measured orientation through (still gated by
    /// `orientation_gate_rad`), for a tracker that fuses orientation itself (WebXR's palm
    /// orientation comes fused by the headset, and without a hand IMU the particle filter
    /// has no independent evidence to add).
    pub particle: Option<ParticleParams>,
    /// Head-motion test; `None` disables it.
    pub head_motion: Option<HeadMotionParams>,
    /// Samples below this confidence count as missing.
    pub min_confidence: f64,
    /// A gap longer than this (s) makes the state `Coasting`.
    pub coast_after_s: f64,
    /// A gap longer than this (s) makes the state `Lost`; the next sample re-initialises.
    pub lost_after_s: f64,
    /// Blend time (s) from the held pose into a re-initialised filter.
    pub reacquire_blend_s: f64,
    /// After this many consecutive gated samples the filter re-initialises at the sample.
    pub max_consecutive_rejects: u32,
    /// Orientation samples farther than this (rad) from the estimate are gated.
    pub orientation_gate_rad: f64,
    /// Manoeuvre rule: gated samples that continue from the last accepted one without a
    /// jump and move as a hand can (steps no faster than `manoeuvre_max_speed_m_s`, bends no
    /// sharper than `manoeuvre_max_accel_m_s2`, both with this allowance (m) for noise) are a
    /// motion the filter's model did not expect (a sharp turn or reversal), not a glitch: from
    /// the second such sample the filter starts over there, moving (module docs).
    pub manoeuvre_tolerance_m: f64,
    /// Manoeuvre rule: how much farther (m) than the hand's speed there explains the first
    /// gated sample may be from the last accepted one (a hand that starts abruptly from
    /// rest); a tracker glitch is a larger step (2-8 cm on the bench).
    pub manoeuvre_start_step_m: f64,
    /// Manoeuvre rule: fastest step (m/s) between gated samples taken as the hand's (0
    /// turns the rule off).
    pub manoeuvre_max_speed_m_s: f64,
    /// Manoeuvre rule: sharpest bend (m/s^2) over three samples taken as the hand's.
    pub manoeuvre_max_accel_m_s2: f64,
    /// WebXR head-motion compensation: time constant (s) with which the offset taken off
    /// the tracker's positions decays once the head is still (slower than
    /// `min_head_speed`).
    pub head_release_s: f64,
    /// WebXR head-motion compensation: largest offset (m) taken off the tracker's
    /// positions, a bound on what a wrongly flagged window can cost (module docs).
    pub head_max_offset_m: f64,
}

impl Default for PipelineParams {
    fn default() -> Self {
        Self {
            ukf: UkfParams::default(),
            particle: Some(ParticleParams::default()),
            head_motion: Some(HeadMotionParams::headset_velocity()),
            min_confidence: 0.3,
            coast_after_s: 0.05,
            lost_after_s: 0.5,
            reacquire_blend_s: 0.15,
            max_consecutive_rejects: 8,
            orientation_gate_rad: 1.0,
            manoeuvre_tolerance_m: 0.003,
            manoeuvre_start_step_m: 0.012,
            manoeuvre_max_speed_m_s: 3.0,
            manoeuvre_max_accel_m_s2: 40.0,
            head_release_s: 0.5,
            head_max_offset_m: 0.04,
        }
    }
}

impl PipelineParams {
    /// Validates and builds the pipeline.
    pub fn check(&self) -> Result<OperatorPipeline> {
        let ukf = self.ukf.check()?;
        let orientation = match &self.particle {
            Some(p) => Orientation::Particle(Box::new(p.check()?)),
            None => Orientation::Measured(UnitQuaternion::identity()),
        };
        let head = self.head_motion.as_ref().map(|h| h.check()).transpose()?;
        check_range("min_confidence", self.min_confidence, 0.0, 1.0)?;
        check_positive("coast_after_s", self.coast_after_s)?;
        check_positive("lost_after_s", self.lost_after_s)?;
        if self.lost_after_s < self.coast_after_s {
            return Err(param("lost_after_s", "must be >= coast_after_s"));
        }
        check_range("reacquire_blend_s", self.reacquire_blend_s, 0.0, 10.0)?;
        if self.max_consecutive_rejects == 0 || self.max_consecutive_rejects > 1000 {
            return Err(param("max_consecutive_rejects", "must be in 1..=1000"));
        }
        check_range(
            "orientation_gate_rad",
            self.orientation_gate_rad,
            0.01,
            core::f64::consts::PI,
        )?;
        check_range(
            "manoeuvre_tolerance_m",
            self.manoeuvre_tolerance_m,
            0.0,
            0.1,
        )?;
        check_range(
            "manoeuvre_start_step_m",
            self.manoeuvre_start_step_m,
            0.0,
            0.1,
        )?;
        check_range(
            "manoeuvre_max_speed_m_s",
            self.manoeuvre_max_speed_m_s,
            0.0,
            100.0,
        )?;
        check_range(
            "manoeuvre_max_accel_m_s2",
            self.manoeuvre_max_accel_m_s2,
            0.0,
            10_000.0,
        )?;
        check_positive("head_release_s", self.head_release_s)?;
        check_range("head_max_offset_m", self.head_max_offset_m, 0.0, 1.0)?;
        Ok(OperatorPipeline {
            params: self.clone(),
            ukf,
            orientation,
            head,
            last_sample_t: None,
            last_t: None,
            last_head: None,
            held: None,
            blend: None,
            orient_rejects: 0,
            anchor: None,
            before_anchor: None,
            last_position: None,
            run: Vec::new(),
            holding_for_rejects: None,
            held_t: None,
            state: TrackState::Idle,
            head_offset: Vector3::zeros(),
        })
    }
}

#[derive(Debug, Clone, Copy)]
struct Blend {
    start_t: f64,
    from_p: Vector3<f64>,
    from_q: UnitQuaternion<f64>,
}

/// The orientation estimate: the particle filter, or the last accepted measurement.
#[derive(Debug, Clone)]
enum Orientation {
    Particle(Box<ParticleFilter>),
    Measured(UnitQuaternion<f64>),
}

impl Orientation {
    fn initialize(&mut self, t: f64, q: &UnitQuaternion<f64>) -> Result<()> {
        match self {
            Orientation::Particle(pf) => {
                pf.reset();
                pf.initialize(t, q)
            }
            Orientation::Measured(last) => {
                *last = *q;
                Ok(())
            }
        }
    }

    fn estimate(&self) -> UnitQuaternion<f64> {
        match self {
            Orientation::Particle(pf) => pf.estimate(),
            Orientation::Measured(last) => *last,
        }
    }

    fn update(&mut self, t: f64, input: &OrientationInput) -> Result<()> {
        match self {
            Orientation::Particle(pf) => pf.update(t, input).map(|_| ()),
            Orientation::Measured(last) => {
                if let Some(q) = input.measured {
                    *last = q;
                }
                Ok(())
            }
        }
    }
}

/// Filters one operator's palm pose; build it with [`PipelineParams::check`].
#[derive(Debug, Clone)]
pub struct OperatorPipeline {
    params: PipelineParams,
    ukf: Ukf,
    orientation: Orientation,
    head: Option<HeadMotionDetector>,
    last_sample_t: Option<f64>,
    last_t: Option<f64>,
    last_head: Option<(f64, Vector3<f64>)>,
    held: Option<(Vector3<f64>, UnitQuaternion<f64>)>,
    blend: Option<Blend>,
    orient_rejects: u32,
    /// The last accepted position (after the head offset): time, position, and the speed
    /// the hand had there (m/s; the larger of the filter's and that of the accepted
    /// positions: a filter held at rest by gated samples has lost its own).
    anchor: Option<(f64, Vector3<f64>, f64)>,
    /// The position (after the head offset) before the anchor's, gated or not.
    before_anchor: Option<(f64, Vector3<f64>)>,
    /// The last position fed to the filter (after the head offset), gated or not.
    last_position: Option<(f64, Vector3<f64>)>,
    /// Gated positions since the anchor, the consecutive rejections (at most
    /// `max_consecutive_rejects`).
    run: Vec<(f64, Vector3<f64>)>,
    /// Since when (s) the output is held because samples have been gated for longer than
    /// `coast_after_s`: the time of the pose it holds.
    holding_for_rejects: Option<f64>,
    /// Time of the pose in `held`.
    held_t: Option<f64>,
    state: TrackState,
    /// Head-coupled displacement taken off the tracker's positions (WebXR mode).
    head_offset: Vector3<f64>,
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

impl OperatorPipeline {
    /// Current tracking state.
    pub fn state(&self) -> TrackState {
        self.state
    }

    /// The parameters in use.
    pub fn params(&self) -> &PipelineParams {
        &self.params
    }

    fn check_time(&self, t: f64) -> Result<()> {
        if !t.is_finite() {
            return Err(PerceptionError::NonFinite { what: "time" });
        }
        if let Some(l) = self.last_t
            && t < l
        {
            return Err(PerceptionError::TimeWentBackwards { t, last: l });
        }
        Ok(())
    }

    fn gap_state(&self, t: f64) -> TrackState {
        match self.last_sample_t {
            None => TrackState::Idle,
            Some(ls) if t - ls > self.params.lost_after_s => TrackState::Lost,
            Some(ls) if t - ls > self.params.coast_after_s => TrackState::Coasting,
            Some(_) => self.state,
        }
    }

    fn held_output(&self, t: f64, raw: Option<PalmSample>, flags: PoseFlags) -> PipelineOutput {
        let (p, q) = self
            .held
            .unwrap_or((Vector3::zeros(), UnitQuaternion::identity()));
        PipelineOutput {
            t,
            position: p,
            orientation: q,
            velocity: Vector3::zeros(),
            raw,
            state: self.state,
            flags,
            head_r2: None,
        }
    }

    /// Advances time without a sample (call it on a timer): updates the track state and
    /// returns the held pose.
    pub fn poll(&mut self, t: f64) -> Result<PipelineOutput> {
        self.check_time(t)?;
        self.last_t = Some(t);
        self.state = self.gap_state(t);
        Ok(self.held_output(t, None, PoseFlags::default()))
    }

    /// Whether the gated samples since the last accepted one are a manoeuvre (the
    /// manoeuvre rule of [`PipelineParams::manoeuvre_tolerance_m`]) rather than a glitch.
    fn manoeuvre(&self) -> bool {
        let p = &self.params;
        let tol = p.manoeuvre_tolerance_m;
        let (Some((ta, za, va)), [(t1, r1), ..]) = (self.anchor, self.run.as_slice()) else {
            return false;
        };
        if self.run.len() < 2 || *t1 <= ta || p.manoeuvre_max_speed_m_s <= 0.0 {
            return false;
        }
        // No jump where the run starts: its first sample is where the hand could have got
        // to at the speed it had, or starting from rest; or it continues the line through the
        // anchor and the sample before it (gated or not: a filter that has lost the hand
        // knows its speed no better) with no sharper bend than a hand's.
        let by_speed = (r1 - za).norm() <= va * (t1 - ta) * 1.5 + p.manoeuvre_start_step_m;
        let by_line = self.before_anchor.is_some_and(|(t0, z0)| {
            let (dt0, dt1) = (ta - t0, t1 - ta);
            dt0 > 0.0
                && (za - z0).norm() <= p.manoeuvre_max_speed_m_s * dt0 + tol
                && (r1 - (za + (za - z0) * (dt1 / dt0))).norm()
                    <= tol + p.manoeuvre_max_accel_m_s2 * dt1 * (dt0 + dt1) / 2.0
        });
        if !by_speed && !by_line {
            return false;
        }
        // Every step of the run is one a hand can make.
        let steps_ok = self.run.windows(2).all(|w| {
            let dt = w[1].0 - w[0].0;
            dt > 0.0 && (w[1].1 - w[0].1).norm() <= p.manoeuvre_max_speed_m_s * dt + tol
        });
        if !steps_ok {
            return false;
        }
        // The newest three samples (the anchor counting as one) bend no sharper than a
        // hand's acceleration: the newest lies near the line through the two before it.
        let n = self.run.len();
        let (t0, z0) = if n >= 3 { self.run[n - 3] } else { (ta, za) };
        let ((tb, zb), (tc, zc)) = (self.run[n - 2], self.run[n - 1]);
        let (dt1, dt2) = (tb - t0, tc - tb);
        if dt1 <= 0.0 || dt2 <= 0.0 {
            return false;
        }
        let predicted = zb + (zb - z0) * (dt2 / dt1);
        (zc - predicted).norm() <= tol + p.manoeuvre_max_accel_m_s2 * dt2 * (dt1 + dt2) / 2.0
    }

    fn reinitialize(&mut self, s: &PalmSample) -> Result<()> {
        self.reinitialize_moving(s, None)
    }

    /// Starts the filters over at `s`, moving with `velocity` when given.
    fn reinitialize_moving(
        &mut self,
        s: &PalmSample,
        velocity: Option<Vector3<f64>>,
    ) -> Result<()> {
        self.ukf.reset();
        match velocity {
            Some(v) => self.ukf.initialize_moving(s.t, &s.position, &v)?,
            None => self.ukf.initialize(s.t, &s.position)?,
        }
        self.anchor = Some((s.t, s.position, velocity.map_or(0.0, |v| v.norm())));
        self.before_anchor = None;
        self.last_position = Some((s.t, s.position));
        self.run.clear();
        self.orientation.initialize(s.t, &s.orientation)?;
        if let Some(h) = self.head.as_mut() {
            h.reset();
        }
        // A filter started over on a manoeuvre starts where its run of samples put the hand,
        // which is where the hand went from the held pose: no fade (it would trail a fast
        // hand by what it moved while held); after a dropout or a relocation, one.
        if velocity.is_none()
            && let Some((p, q)) = self.held
            && self.params.reacquire_blend_s > 0.0
        {
            self.blend = Some(Blend {
                start_t: s.t,
                from_p: p,
                from_q: q,
            });
        }
        self.orient_rejects = 0;
        self.head_offset = Vector3::zeros();
        Ok(())
    }

    /// Head-coupled displacement (m) currently taken off the tracker's positions (WebXR
    /// head-motion compensation; zero otherwise).
    pub fn head_offset(&self) -> Vector3<f64> {
        self.head_offset
    }

    /// Feeds one raw sample and returns the filtered pose with the raw one.
    pub fn push(&mut self, s: &PalmSample) -> Result<PipelineOutput> {
        self.check_time(s.t)?;
        let finite = quat::vec_finite(&s.position)
            && quat::is_finite(&s.orientation)
            && s.confidence.is_finite()
            && s.head_position.is_none_or(|v| quat::vec_finite(&v))
            && s.head_velocity.is_none_or(|v| quat::vec_finite(&v))
            && s.hand_velocity.is_none_or(|v| quat::vec_finite(&v));
        if !finite {
            return Err(PerceptionError::NonFinite {
                what: "palm sample",
            });
        }
        quat::check_position(&s.position, "palm position")?;
        if let Some(h) = &s.head_position {
            quat::check_position(h, "head position")?;
        }
        let t = s.t;
        let mut flags = PoseFlags::default();
        if s.confidence < self.params.min_confidence {
            flags.low_confidence = true;
            self.last_t = Some(t);
            self.state = self.gap_state(t);
            return Ok(self.held_output(t, Some(*s), flags));
        }
        let s_norm = PalmSample {
            orientation: quat::normalize_or_identity(s.orientation.into_inner()),
            ..*s
        };
        let gap = self.last_sample_t.map(|ls| t - ls);
        let lost = match gap {
            None => true,
            Some(g) => g > self.params.lost_after_s,
        };
        let mut head_r2 = None;
        let was_coasting = gap.is_some_and(|g| g > self.params.coast_after_s);
        // After a gap the filter went on predicting, and its estimate is faded in from the
        // held pose. A blend under way is not started over, and after a gap no longer than
        // the blend it counts from when the held pose was produced: a stream whose samples
        // are always further apart than `coast_after_s` (a slow client) still reaches the
        // filter's estimate, while after a longer dropout the fade starts now.
        if was_coasting
            && !lost
            && self.blend.is_none()
            && self.params.reacquire_blend_s > 0.0
            && let Some((p, q)) = self.held
        {
            let start_t = match (gap, self.last_sample_t) {
                (Some(g), Some(ls)) if g <= self.params.reacquire_blend_s => ls,
                _ => t,
            };
            self.blend = Some(Blend {
                start_t,
                from_p: p,
                from_q: q,
            });
        }
        let mut manoeuvre_velocity = None;
        if lost {
            self.reinitialize(&s_norm)?;
            flags.reinitialized = true;
        } else {
            // Head-motion test.
            let mut substitute = None;
            let dt = gap.unwrap_or(0.0);
            if let Some(det) = self.head.as_mut() {
                let kind = det_reference(det);
                let reference = match kind {
                    HeadMotionReference::HandVelocity => s.hand_velocity,
                    HeadMotionReference::HeadsetVelocity => {
                        s.head_velocity
                            .or_else(|| match (s.head_position, self.last_head) {
                                (Some(p), Some((t0, p0))) if t > t0 => Some((p - p0) / (t - t0)),
                                _ => None,
                            })
                    }
                };
                let still_speed = det.params().min_head_speed;
                let mut coupled = None;
                if let Some(r) = reference {
                    let st = det.push(t, &s.position, &r)?;
                    head_r2 = st.r2;
                    if st.flagged {
                        flags.head_motion = true;
                        match kind {
                            HeadMotionReference::HandVelocity => {
                                substitute = st.substitute_velocity.map(Vector3::from);
                            }
                            HeadMotionReference::HeadsetVelocity => {
                                coupled = st.gain.map(|g| r * g);
                            }
                        }
                    }
                }
                if kind == HeadMotionReference::HeadsetVelocity {
                    match coupled {
                        Some(v) => {
                            self.head_offset += v * dt;
                            let (n, cap) = (self.head_offset.norm(), self.params.head_max_offset_m);
                            if n > cap {
                                self.head_offset *= cap / n;
                            }
                        }
                        None if reference.is_none_or(|r| r.norm() <= still_speed) => {
                            self.head_offset *= (-dt / self.params.head_release_s).exp();
                        }
                        None => {}
                    }
                }
            }

            if let Some(v) = substitute {
                self.ukf.update_velocity(t, &v)?;
                self.run.clear();
                self.anchor = None;
            } else {
                let z = s.position - self.head_offset;
                let up = self.ukf.update(t, &z)?;
                // The filter started over by itself on a young track found to have started
                // on a glitch (after a gap it starts over too, but that is faded in above):
                // where the new start lies further than the hand could have gone since the
                // held pose (a tracker swapping the hands), it is faded in from there, never
                // a jump; a hand that simply moved on is followed at once.
                if up.reinitialized
                    && !was_coasting
                    && self.blend.is_none()
                    && self.params.reacquire_blend_s > 0.0
                    && let (Some((from_p, from_q)), Some(held_t)) = (self.held, self.held_t)
                {
                    flags.reinitialized = true;
                    let reach = self.params.manoeuvre_max_speed_m_s * (t - held_t).max(0.0)
                        + YOUNG_RESTART_SLACK_M;
                    if (z - from_p).norm() > reach {
                        self.blend = Some(Blend {
                            start_t: t,
                            from_p,
                            from_q,
                        });
                    }
                }
                if up.accepted {
                    self.run.clear();
                    let mut speed = self.ukf.velocity().norm();
                    if let Some((ta, za, _)) = self.anchor
                        && t > ta
                        && t - ta <= 2.0 * self.params.coast_after_s
                    {
                        speed = speed.max((z - za).norm() / (t - ta));
                    }
                    self.anchor = Some((t, z, speed.min(self.params.manoeuvre_max_speed_m_s)));
                    self.before_anchor = self.last_position;
                } else {
                    flags.rejected_jump = true;
                    if self.run.len() < self.params.max_consecutive_rejects as usize {
                        self.run.push((t, z));
                    }
                    if self.manoeuvre() {
                        let n = self.run.len();
                        let ((tb, zb), (tc, zc)) = (self.run[n - 2], self.run[n - 1]);
                        manoeuvre_velocity = Some((zc - zb) / (tc - tb));
                    }
                }
                self.last_position = Some((t, z));
            }
            // Orientation.
            let est = self.orientation.estimate();
            let far =
                quat::angle_between(&est, &s_norm.orientation) > self.params.orientation_gate_rad;
            let input = if far {
                flags.rejected_orientation = true;
                self.orient_rejects += 1;
                OrientationInput::default()
            } else {
                self.orient_rejects = 0;
                OrientationInput {
                    measured: Some(s_norm.orientation),
                    ..OrientationInput::default()
                }
            };
            self.orientation.update(t, &input)?;
            if manoeuvre_velocity.is_some()
                || self.run.len() >= self.params.max_consecutive_rejects as usize
                || self.orient_rejects >= self.params.max_consecutive_rejects
            {
                self.reinitialize_moving(&s_norm, manoeuvre_velocity)?;
                flags.reinitialized = true;
            }
        }
        if let Some(p) = s.head_position {
            self.last_head = Some((t, p));
        }
        self.last_sample_t = Some(t);
        self.last_t = Some(t);
        self.state = TrackState::Tracking;

        // Gated samples count as missing for the output once they have gone on for longer
        // than `coast_after_s`: the pose is held rather than extrapolated further from the
        // last accepted one, and faded back in when the filter takes samples again.
        let since_accepted = self.anchor.map(|(ta, _, _)| t - ta);
        if flags.rejected_jump
            && !flags.reinitialized
            && since_accepted.is_none_or(|g| g > self.params.coast_after_s)
            && self.held.is_some()
        {
            if self.holding_for_rejects.is_none() {
                self.holding_for_rejects = Some(self.held_t.unwrap_or(t));
            }
            return Ok(self.held_output(t, Some(*s), flags));
        }
        let manoeuvre = manoeuvre_velocity.is_some();
        if let Some(since) = self.holding_for_rejects.take() {
            // Faded in from the held pose, counted from when it was produced (as after a
            // short gap), unless a manoeuvre restarted the filter where the hand is.
            if !manoeuvre
                && self.blend.is_none()
                && self.params.reacquire_blend_s > 0.0
                && let Some((from_p, from_q)) = self.held
            {
                let start_t = if t - since <= self.params.reacquire_blend_s {
                    since
                } else {
                    t
                };
                self.blend = Some(Blend {
                    start_t,
                    from_p,
                    from_q,
                });
            }
        }
        let mut p = self.ukf.position();
        let mut q = self.orientation.estimate();
        let mut v = self.ukf.velocity();
        if let Some(b) = self.blend {
            let x = if self.params.reacquire_blend_s > 0.0 {
                (t - b.start_t) / self.params.reacquire_blend_s
            } else {
                1.0
            };
            if x >= 1.0 {
                self.blend = None;
            } else {
                let a = smoothstep(x);
                p = b.from_p + (p - b.from_p) * a;
                q = quat::slerp(&b.from_q, &q, a);
                v *= a;
                flags.blending = true;
            }
        }
        self.held = Some((p, q));
        self.held_t = Some(t);
        Ok(PipelineOutput {
            t,
            position: p,
            orientation: q,
            velocity: v,
            raw: Some(*s),
            state: self.state,
            flags,
            head_r2,
        })
    }
}

fn det_reference(d: &HeadMotionDetector) -> HeadMotionReference {
    d.reference()
}
