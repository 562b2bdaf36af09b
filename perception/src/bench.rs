//! `farhand bench filter`: synthetic operator data through every filter, measured the same
//! way.
//!
//! Data (seeded): the paper's task paths — a semicircle of radius 100 mm and a 110 x 140 mm
//! rectangle, traced with minimum-jerk profiles (stopping at the corners, as people do) —
//! at slow, medium and fast mean speeds (0.05, 0.10, 0.20 m/s by default), with rests in between; the palm turns while it
//! moves. Samples arrive at about 90 Hz with timing jitter. Tracker noise is Gaussian per
//! axis, 0.2 mm at rest and 0.4 mm in motion (the Leap Motion figures the gesture paper
//! cites), orientation noise 0.5 deg / 1.5 deg; occasional jumps (2-8 cm, 1-3 frames, with a
//! flipped orientation) and dropouts (0.1-0.8 s). Head-motion episodes are generated in
//! separate streams (one per reference kind of [`crate::head_motion`]), long enough to hold
//! at least `head_motion_min_episodes` (100) episodes, so the detection rate is measured to a
//! few percent (its 95 % Wilson interval is reported with it).
//!
//! ```text
//!  trajectory(t) --sample @90 Hz + jitter--> noise, jumps, dropouts --> filter --> output(t_k)
//!     | truth(t_k)                                                             |
//!     +---- rms (all clean frames) / jitter (rest, after 0.3 s) / lag (xcorr) -+
//! ```
//!
//! Metrics, per filter: `rms_mm` — RMS 3-D position error against the true path over every
//! sample that is not itself a corrupted (jump) sample, so a filter disturbed by a jump is
//! still charged for its aftermath; `lag_ms` — the shift maximising the normalised
//! cross-correlation between the output and the (analytic) true path over the moving
//! segments, on a 2 ms grid refined to 0.1 ms; `jitter_mm` — RMS deviation of the output from its own
//! mean within each rest, after 0.3 s of settling; `orient_deg` — RMS orientation error;
//! `ns_per_update` — wall time per update from the caller's clock on the fast stream.
//! Head-motion rates (per reference kind): episodes caught, still-head samples flagged, and
//! for the headset reference a control stream whose head motion is perfectly compensated,
//! where every flag would discard real hand motion. `ukf_bounds` ([`causal_linear_bounds`])
//! puts the UKF next to oracle causal linear filters fitted to the truth.
//! `pipeline_breakdown` splits the pipeline's error into the samples where it re-acquires
//! (blends from the held pose after a dropout or relocation, so the arm never jumps) and
//! the ones where it tracks: nearly all of the `pipeline` row's error is the former.
//! The `particle` row is the paper's combination (UKF position, particle-filter
//! orientation; its cost is the particle filter's alone); `pipeline` is the whole
//! [`crate::pipeline::OperatorPipeline`] (gates, hold and blend on track
//! loss, head-motion test).

use nalgebra::{UnitQuaternion, Vector3};

use crate::error::{Result, check_positive, check_range, param};
use crate::fingertip_kf::FingertipKfParams;
use crate::head_motion::HeadMotionParams;
use crate::moving_average::MovingAverageParams;
use crate::one_euro::OneEuroParams;
use crate::outlier::{GateDecision, JumpGate, JumpGateParams};
use crate::particle::{OrientationInput, ParticleFilter, ParticleParams};
use crate::pipeline::{OperatorPipeline, PalmSample, PipelineParams};
use crate::quat;
use crate::registration::{RegistrationEvalConfig, RegistrationEvalReport, run_registration_eval};
use crate::rng::SeededRng;
#[cfg(test)]
use crate::ukf::default_modes;
use crate::ukf::{Ukf, UkfParams};

/// Configuration of [`run_filter_bench`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FilterBenchConfig {
    /// Seed of all synthetic data.
    pub seed: u64,
    /// Duration of each speed's stream (s); each head-motion stream lasts at least as long.
    pub duration_s: f64,
    /// Head-motion episodes each head-motion stream holds at least: a detection rate needs
    /// about a hundred episodes to be measured to a few percent (with 16, one miss moves it
    /// by 6 %). The streams are made long enough ([`FilterBenchConfig::head_motion_duration_s`]).
    pub head_motion_min_episodes: usize,
    /// Nominal sample rate (Hz).
    pub rate_hz: f64,
    /// Uniform timing jitter on each sample interval (+/- s).
    pub rate_jitter_s: f64,
    /// Mean path speeds (m/s) for `slow`, `medium`, `fast`.
    pub speeds_m_s: [f64; 3],
    /// Position noise at rest, per axis (m).
    pub noise_static_m: f64,
    /// Position noise in motion, per axis (m).
    pub noise_dynamic_m: f64,
    /// Orientation noise at rest / in motion, per axis (deg).
    pub orient_noise_deg: [f64; 2],
    /// Probability that a sample starts a jump.
    pub jump_probability: f64,
    /// Dropouts per second.
    pub dropout_rate_hz: f64,
    /// Repetitions of the timing loop (the median is reported).
    pub timing_repeats: usize,
    /// Particles in the particle filter.
    pub particles: usize,
    /// Registration trials (30 x 20 cm target, 1 mm noise).
    pub registration_trials: usize,
    /// One Euro sweep: minimum cutoffs (Hz).
    pub one_euro_min_cutoffs: Vec<f64>,
    /// One Euro sweep: betas (Hz per m/s).
    pub one_euro_betas: Vec<f64>,
}

impl Default for FilterBenchConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            duration_s: 60.0,
            head_motion_min_episodes: 100,
            rate_hz: 90.0,
            rate_jitter_s: 0.001,
            speeds_m_s: [0.05, 0.10, 0.20],
            noise_static_m: 0.0002,
            noise_dynamic_m: 0.0004,
            orient_noise_deg: [0.5, 1.5],
            jump_probability: 0.003,
            dropout_rate_hz: 0.1,
            timing_repeats: 5,
            particles: 500,
            registration_trials: 500,
            one_euro_min_cutoffs: vec![0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0],
            one_euro_betas: vec![0.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 300.0],
        }
    }
}

/// Still time before each head-motion episode (s, uniform range).
const HEAD_STILL_S: (f64, f64) = (2.0, 4.0);
/// Duration of a head-motion episode (s, uniform range).
const HEAD_EPISODE_S: (f64, f64) = (0.6, 1.5);
/// Longest gap between the starts of two head-motion episodes (s).
const HEAD_EPISODE_MAX_PERIOD_S: f64 = HEAD_STILL_S.1 + HEAD_EPISODE_S.1;
/// Margin of a head-motion stream before its first and after its last episode start (s).
const HEAD_STREAM_MARGIN_S: f64 = 7.0;

impl FilterBenchConfig {
    /// Length of each head-motion stream (s): `duration_s`, or longer when it needs to be
    /// to hold `head_motion_min_episodes` episodes.
    pub fn head_motion_duration_s(&self) -> f64 {
        self.duration_s.max(
            HEAD_STREAM_MARGIN_S + HEAD_EPISODE_MAX_PERIOD_S * self.head_motion_min_episodes as f64,
        )
    }

    fn validate(&self) -> Result<()> {
        check_range("duration_s", self.duration_s, 5.0, 3600.0)?;
        if self.head_motion_min_episodes > 600 {
            return Err(param("head_motion_min_episodes", "must be at most 600"));
        }
        check_range("rate_hz", self.rate_hz, 10.0, 1000.0)?;
        check_range("rate_jitter_s", self.rate_jitter_s, 0.0, 0.4 / self.rate_hz)?;
        for s in self.speeds_m_s {
            check_range("speeds_m_s", s, 0.005, 5.0)?;
        }
        check_range("noise_static_m", self.noise_static_m, 0.0, 0.05)?;
        check_range("noise_dynamic_m", self.noise_dynamic_m, 0.0, 0.05)?;
        for s in self.orient_noise_deg {
            check_range("orient_noise_deg", s, 0.0, 30.0)?;
        }
        check_range("jump_probability", self.jump_probability, 0.0, 0.1)?;
        check_range("dropout_rate_hz", self.dropout_rate_hz, 0.0, 1.0)?;
        if self.timing_repeats == 0 || self.timing_repeats > 1000 {
            return Err(param("timing_repeats", "must be in 1..=1000"));
        }
        if self.one_euro_min_cutoffs.is_empty()
            || self.one_euro_betas.is_empty()
            || self.one_euro_min_cutoffs.len() * self.one_euro_betas.len() > 400
        {
            return Err(param(
                "one_euro_min_cutoffs",
                "the sweep needs 1..=400 (min_cutoff, beta) pairs",
            ));
        }
        for &m in &self.one_euro_min_cutoffs {
            check_positive("one_euro_min_cutoffs", m)?;
        }
        for &b in &self.one_euro_betas {
            check_range("one_euro_betas", b, 0.0, 1e6)?;
        }
        if self.registration_trials == 0 || self.registration_trials > 100_000 {
            return Err(param("registration_trials", "must be in 1..=100000"));
        }
        Ok(())
    }
}

/// One row of the filter table (field names are part of the `--json` contract).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FilterBenchRow {
    /// Filter name: `raw`, `moving_average`, `one_euro`, `fingertip_kf`, `ukf`, `particle`,
    /// `pipeline`.
    pub filter: String,
    /// Position RMS error against the true path (mm).
    pub rms_mm: f64,
    /// Lag by cross-correlation (ms).
    pub lag_ms: f64,
    /// Jitter at rest (mm RMS).
    pub jitter_mm: f64,
    /// Orientation RMS error (deg), `None` for position-only filters.
    pub orient_deg: Option<f64>,
    /// Cost per update (ns).
    pub ns_per_update: f64,
}

/// One filter at one speed.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SpeedRow {
    /// `slow`, `medium` or `fast`.
    pub speed: String,
    /// Mean path speed (m/s).
    pub speed_m_s: f64,
    /// Filter name.
    pub filter: String,
    /// Position RMS error (mm).
    pub rms_mm: f64,
    /// Lag (ms).
    pub lag_ms: f64,
    /// Jitter at rest (mm).
    pub jitter_mm: f64,
    /// Orientation RMS error (deg).
    pub orient_deg: Option<f64>,
}

/// One point of the One Euro parameter sweep.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct OneEuroSweepPoint {
    /// Minimum cutoff (Hz).
    pub min_cutoff_hz: f64,
    /// Beta (Hz per m/s).
    pub beta: f64,
    /// Position RMS error over all speeds (mm).
    pub rms_mm: f64,
    /// Mean lag over the speeds (ms).
    pub lag_ms: f64,
    /// Jitter at rest (mm).
    pub jitter_mm: f64,
}

/// Detection rates of the head-motion test for one reference kind.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct HeadMotionRates {
    /// `hand_velocity` (paper, palm IMU) or `headset_velocity` (WebXR).
    pub reference: String,
    /// Head-motion episodes in the stream.
    pub episodes: usize,
    /// Episodes with at least one flagged sample.
    pub caught: usize,
    /// `caught / episodes`.
    pub caught_rate: f64,
    /// 95 % Wilson score interval of `caught_rate`.
    pub caught_rate_ci95: [f64; 2],
    /// Samples inside episodes.
    pub episode_samples: usize,
    /// Fraction of samples inside episodes that were flagged.
    pub episode_samples_flagged: f64,
    /// Samples whose whole window had a still head.
    pub still_windows: usize,
    /// Fraction of those flagged.
    pub false_flag_rate: f64,
    /// Median delay from episode start to the first flag (ms).
    pub median_delay_ms: f64,
    /// Headset reference only: samples inside the head-motion episodes of a control stream
    /// whose head motion is perfectly compensated (the joints do not move with the head).
    pub control_samples: Option<usize>,
    /// Fraction of those flagged: real hand motion wrongly discarded while the head moves.
    pub control_flag_rate: Option<f64>,
    /// Headset reference only: what the arm would follow. RMS error (mm) against the true
    /// hand of the whole [`OperatorPipeline`] (UKF, particle filter, this test) over the
    /// episodes and the second after each (where the compensation error relaxes).
    pub pipeline_rms_mm: Option<f64>,
    /// The same pipeline without the head-motion test, on the same samples.
    pub pipeline_rms_mm_without_test: Option<f64>,
    /// `pipeline_rms_mm` on the control stream (no coupling): what false flags cost.
    pub control_pipeline_rms_mm: Option<f64>,
    /// `pipeline_rms_mm_without_test` on the control stream.
    pub control_pipeline_rms_mm_without_test: Option<f64>,
    /// Headset reference only: a stream where the head follows the hand (eye-hand
    /// coordination: the head moves along with each stroke at a third of the hand's speed,
    /// 0.1 s behind) and nothing leaks into the joints. Fraction of its samples with a
    /// moving head that are flagged.
    pub eye_hand_flag_rate: Option<f64>,
    /// The pipeline's RMS error (mm) on that stream, over samples with a moving head, with
    /// the test.
    pub eye_hand_pipeline_rms_mm: Option<f64>,
    /// The same without the test.
    pub eye_hand_pipeline_rms_mm_without_test: Option<f64>,
}

/// The default pipeline with the given head-motion test.
fn pipeline_with(head_motion: Option<HeadMotionParams>) -> Result<OperatorPipeline> {
    PipelineParams {
        head_motion,
        ..PipelineParams::default()
    }
    .check()
}

/// What the head-motion test does on a stream where the head follows the hand.
#[derive(Debug, Clone, Copy)]
struct EyeHand {
    flag_rate: f64,
    rms_mm: f64,
    rms_mm_without_test: f64,
}

/// Head speed relative to the hand's in [`eye_hand_run`].
const EYE_HAND_GAIN: f64 = 1.0 / 3.0;
/// How far the head lags the hand in [`eye_hand_run`] (s).
const EYE_HAND_DELAY_S: f64 = 0.1;

/// The medium-speed task path with the head following the hand (`EYE_HAND_GAIN` of its
/// velocity, `EYE_HAND_DELAY_S` behind), joints perfectly compensated: every flag takes
/// real hand motion away.
fn eye_hand_run(cfg: &FilterBenchConfig, params: &HeadMotionParams, seed: u64) -> Result<EyeHand> {
    let mut rng = SeededRng::new(seed);
    let traj = task_trajectory(&mut rng, cfg.speeds_m_s[1], cfg.head_motion_duration_s());
    let t_end = traj.end_time();
    let (mut with, mut without) = (pipeline_with(Some(params.clone()))?, pipeline_with(None)?);
    let mut det = params.check()?;
    let dt = 1.0 / cfg.rate_hz;
    let velocity = |t: f64| (traj.eval(t).0 - traj.eval(t - 0.005).0) / 0.005;
    let (mut n, mut flagged, mut se_with, mut se_without) = (0usize, 0usize, 0.0f64, 0.0f64);
    let mut t = 0.0;
    while t < t_end {
        t += dt + rng.range(-cfg.rate_jitter_s, cfg.rate_jitter_s);
        let (hand, q) = traj.eval(t);
        let head_v = velocity(t - EYE_HAND_DELAY_S) * EYE_HAND_GAIN;
        let noise = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * cfg.noise_dynamic_m;
        let tracker = hand + noise;
        let st = det.push(t, &tracker, &head_v)?;
        let sample = PalmSample {
            head_velocity: Some(head_v),
            ..PalmSample::new(t, tracker, q)
        };
        let (a, b) = (with.push(&sample)?, without.push(&sample)?);
        if head_v.norm() > params.min_head_speed {
            n += 1;
            flagged += usize::from(st.flagged);
            se_with += (a.position - hand).norm_squared();
            se_without += (b.position - hand).norm_squared();
        }
    }
    let nf = n.max(1) as f64;
    Ok(EyeHand {
        flag_rate: flagged as f64 / nf,
        rms_mm: (se_with / nf).sqrt() * 1e3,
        rms_mm_without_test: (se_without / nf).sqrt() * 1e3,
    })
}

/// The goals of the filtering work, evaluated on this run.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GoalCheck {
    /// UKF RMS at most half of raw at every speed.
    pub ukf_rms_half_of_raw_every_speed: bool,
    /// UKF lag at most one frame at the nominal rate, at every speed.
    pub ukf_lag_within_one_frame: bool,
    /// UKF jitter at rest at least 5x lower than raw.
    pub ukf_jitter_5x_lower: bool,
    /// No One Euro sweep point has both lower (or equal) lag and jitter than the UKF.
    pub ukf_not_dominated_by_one_euro: bool,
    /// Every head-motion reference catches at least 95 % of episodes.
    pub head_motion_caught_95: bool,
    /// Every head-motion reference flags at most 2 % of still-head windows.
    pub head_motion_false_flags_2: bool,
    /// Registration: p95 rotation error <= 1 deg and p95 translation error <= 1.5 mm.
    pub registration_within: bool,
}

/// Everything [`run_filter_bench`] measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FilterBenchReport {
    /// The configuration run.
    pub config: FilterBenchConfig,
    /// One row per filter, all speeds pooled.
    pub rows: Vec<FilterBenchRow>,
    /// The same per speed.
    pub per_speed: Vec<SpeedRow>,
    /// The One Euro sweep (jitter-lag points).
    pub one_euro_sweep: Vec<OneEuroSweepPoint>,
    /// The One Euro parameters of the `one_euro` row (lowest RMS in the sweep).
    pub one_euro_tuned: OneEuroParams,
    /// Head-motion detection rates.
    pub head_motion: Vec<HeadMotionRates>,
    /// Registration accuracy.
    pub registration: RegistrationEvalReport,
    /// Goal checks.
    pub goals: GoalCheck,
    /// Parameters of the UKF under test.
    pub ukf_params: UkfParams,
    /// Oracle lower bounds for causal linear filtering, per speed (see
    /// [`causal_linear_bounds`]).
    pub ukf_bounds: Vec<CausalBoundRow>,
    /// The `pipeline` row's error split into re-acquisition and tracking, per speed.
    pub pipeline_breakdown: Vec<PipelineBreakdownRow>,
}

/// Where the whole pipeline's error comes from, at one speed. After a dropout or a
/// relocation the pipeline does not jump to the new measurement: it blends from the held
/// pose over `reacquire_blend_s`, so the arm never jumps; a hand that moved on during the
/// dropout is behind the truth for that blend. Those samples are counted apart from the
/// ones where the pipeline simply tracks.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PipelineBreakdownRow {
    /// `slow`, `medium` or `fast`.
    pub speed: String,
    /// Clean samples evaluated (as in the `pipeline` row).
    pub samples: usize,
    /// RMS error over all of them (mm): the `pipeline` row at this speed.
    pub rms_mm: f64,
    /// Samples at which the filter was re-initialised or the output was blending from the
    /// held pose.
    pub reacquiring_samples: usize,
    /// RMS error over those samples (mm).
    pub reacquiring_rms_mm: f64,
    /// Their share of the squared error.
    pub reacquiring_error_share: f64,
    /// RMS error over the other samples (mm): the pipeline while it tracks.
    pub tracking_rms_mm: f64,
}

/// Splits the pipeline's error at each speed into re-acquisition and tracking.
fn pipeline_breakdown(
    params: &PipelineParams,
    streams: &[(Trajectory, Vec<Meas>)],
    names: &[&str],
) -> Result<Vec<PipelineBreakdownRow>> {
    let mut rows = Vec::new();
    for ((traj, data), name) in streams.iter().zip(names) {
        let mut pipe = params.check()?;
        let (mut se, mut n) = ([0.0f64; 2], [0usize; 2]);
        for m in data {
            let o = pipe.push(&PalmSample::new(m.t, m.p, m.q))?;
            if m.corrupt {
                continue;
            }
            let k = usize::from(o.flags.blending || o.flags.reinitialized);
            se[k] += (o.position - traj.eval(m.t).0).norm_squared();
            n[k] += 1;
        }
        let rms = |se: f64, n: usize| (se / n.max(1) as f64).sqrt() * 1e3;
        let total = se[0] + se[1];
        rows.push(PipelineBreakdownRow {
            speed: (*name).into(),
            samples: n[0] + n[1],
            rms_mm: rms(total, n[0] + n[1]),
            reacquiring_samples: n[1],
            reacquiring_rms_mm: rms(se[1], n[1]),
            reacquiring_error_share: if total > 0.0 { se[1] / total } else { 0.0 },
            tracking_rms_mm: rms(se[0], n[0]),
        });
    }
    Ok(rows)
}

/// How close to the raw error a causal linear filter can get on the bench's motion, per
/// speed, against what the UKF achieves on the same samples.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CausalBoundRow {
    /// `slow`, `medium` or `fast`.
    pub speed: String,
    /// Samples evaluated (those with a clean, gap-free history of `history` samples).
    pub samples: usize,
    /// Length of the oracle filters' history (samples).
    pub history: usize,
    /// Raw RMS error on these samples (mm).
    pub raw_rms_mm: f64,
    /// The UKF's RMS error on these samples (mm) and its ratio to raw.
    pub ukf_rms_mm: f64,
    /// `ukf_rms_mm / raw_rms_mm`.
    pub ukf_ratio: f64,
    /// Best causal FIR filters fitted to the truth, one for rest and one for motion (the
    /// filter told exactly when the hand moves): a bound for any fixed linear filter in
    /// motion (any Kalman filter with fixed noise, any order) with perfect rest detection.
    pub rest_or_moving_ratio: f64,
    /// The same with one FIR per stroke phase (tenths of each stroke, lines and arcs apart,
    /// four settling bins at rest): a bound for linear filters whose gain is scheduled by
    /// perfect knowledge of where in the stroke the hand is.
    pub phase_scheduled_ratio: f64,
}

// ---------------------------------------------------------------------------------------
// Synthetic trajectories

fn min_jerk(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
}

#[derive(Debug, Clone, Copy)]
enum Shape {
    Rest(Vector3<f64>),
    Line(Vector3<f64>, Vector3<f64>),
    /// centre, radius, start angle, end angle (x-z plane at the centre's height)
    Arc(Vector3<f64>, f64, f64, f64),
}

#[derive(Debug, Clone, Copy)]
struct Segment {
    t0: f64,
    t1: f64,
    shape: Shape,
    q0: UnitQuaternion<f64>,
    dq: Vector3<f64>,
}

impl Segment {
    fn eval(&self, t: f64) -> (Vector3<f64>, UnitQuaternion<f64>) {
        let u = if self.t1 > self.t0 {
            (t - self.t0) / (self.t1 - self.t0)
        } else {
            1.0
        };
        let s = min_jerk(u);
        let p = match self.shape {
            Shape::Rest(p) => p,
            Shape::Line(a, b) => a + (b - a) * s,
            Shape::Arc(c, r, a0, a1) => {
                let a = a0 + (a1 - a0) * s;
                c + Vector3::new(r * a.cos(), 0.0, r * a.sin())
            }
        };
        let q = if matches!(self.shape, Shape::Rest(_)) {
            self.q0
        } else {
            self.q0 * quat::exp(&(self.dq * s))
        };
        (p, q)
    }
    fn end(&self) -> (Vector3<f64>, UnitQuaternion<f64>) {
        self.eval(self.t1)
    }
}

/// A piecewise trajectory with analytic evaluation.
#[derive(Debug, Clone)]
struct Trajectory {
    segs: Vec<Segment>,
}

impl Trajectory {
    fn index(&self, t: f64) -> usize {
        let i = self.segs.partition_point(|s| s.t1 < t);
        i.min(self.segs.len() - 1)
    }
    fn eval(&self, t: f64) -> (Vector3<f64>, UnitQuaternion<f64>) {
        if t <= self.segs[0].t0 {
            return self.segs[0].eval(self.segs[0].t0);
        }
        self.segs[self.index(t)].eval(t)
    }
    /// (segment index, is rest, time since segment start)
    fn phase(&self, t: f64) -> (usize, bool, f64) {
        let i = self.index(t);
        let s = &self.segs[i];
        (i, matches!(s.shape, Shape::Rest(_)), t - s.t0)
    }
    fn end_time(&self) -> f64 {
        self.segs.last().map(|s| s.t1).unwrap_or(0.0)
    }
}

fn random_turn(rng: &mut SeededRng, max_rad: f64) -> Vector3<f64> {
    let axis = Vector3::new(rng.normal(), rng.normal(), rng.normal());
    let n = axis.norm().max(1e-9);
    axis / n * rng.range(0.3 * max_rad, max_rad)
}

/// The paper's paths at `speed` (m/s mean), alternating with rests, until `duration`.
fn task_trajectory(rng: &mut SeededRng, speed: f64, duration: f64) -> Trajectory {
    let mut segs = Vec::new();
    let mut t = 0.0;
    let mut p = Vector3::new(-0.1, 1.0, -0.4);
    let mut q = UnitQuaternion::from_euler_angles(-1.2, 0.1, 0.3);
    let mut k = 0usize;
    let push = |segs: &mut Vec<Segment>,
                t: &mut f64,
                shape: Shape,
                dur: f64,
                q: &mut UnitQuaternion<f64>,
                dq: Vector3<f64>| {
        let s = Segment {
            t0: *t,
            t1: *t + dur,
            shape,
            q0: *q,
            dq,
        };
        *t += dur;
        let (_, qe) = s.end();
        *q = qe;
        segs.push(s);
    };
    while t < duration {
        let rest = rng.range(1.5, 2.5);
        push(
            &mut segs,
            &mut t,
            Shape::Rest(p),
            rest,
            &mut q,
            Vector3::zeros(),
        );
        match k % 4 {
            0 | 2 => {
                // semicircle r = 100 mm, forward then back
                let r = 0.1;
                let (c, a0, a1) = if k.is_multiple_of(4) {
                    (p + Vector3::new(r, 0.0, 0.0), core::f64::consts::PI, 0.0)
                } else {
                    (p - Vector3::new(r, 0.0, 0.0), 0.0, core::f64::consts::PI)
                };
                let dur = core::f64::consts::PI * r / speed;
                let dq = random_turn(rng, 0.8);
                push(&mut segs, &mut t, Shape::Arc(c, r, a0, a1), dur, &mut q, dq);
                p = c + Vector3::new(r * a1.cos(), 0.0, r * a1.sin());
            }
            _ => {
                // 110 x 140 mm rectangle, corner to corner with short stops
                let (a, b) = (0.11, 0.14);
                let corners = [
                    p + Vector3::new(a, 0.0, 0.0),
                    p + Vector3::new(a, 0.0, b),
                    p + Vector3::new(0.0, 0.0, b),
                    p,
                ];
                let mut from = p;
                for c in corners {
                    let len = (c - from).norm();
                    let dq = random_turn(rng, 0.5);
                    push(
                        &mut segs,
                        &mut t,
                        Shape::Line(from, c),
                        len / speed,
                        &mut q,
                        dq,
                    );
                    push(
                        &mut segs,
                        &mut t,
                        Shape::Rest(c),
                        0.08,
                        &mut q,
                        Vector3::zeros(),
                    );
                    from = c;
                }
            }
        }
        k += 1;
    }
    let rest = 1.2;
    push(
        &mut segs,
        &mut t,
        Shape::Rest(p),
        rest,
        &mut q,
        Vector3::zeros(),
    );
    Trajectory { segs }
}

#[derive(Debug, Clone, Copy)]
struct Meas {
    t: f64,
    p: Vector3<f64>,
    q: UnitQuaternion<f64>,
    corrupt: bool,
}

fn sample_times(rng: &mut SeededRng, cfg: &FilterBenchConfig, t_end: f64) -> Vec<f64> {
    let mut out = Vec::new();
    let mut t = 0.0;
    let dt = 1.0 / cfg.rate_hz;
    let mut drop_until = -1.0;
    while t < t_end {
        if t >= drop_until && rng.uniform() < cfg.dropout_rate_hz * dt {
            drop_until = t + rng.range(0.1, 0.8);
        }
        if t >= drop_until {
            out.push(t);
        }
        t += dt + rng.range(-cfg.rate_jitter_s, cfg.rate_jitter_s);
    }
    out
}

fn measure(rng: &mut SeededRng, cfg: &FilterBenchConfig, traj: &Trajectory) -> Vec<Meas> {
    let times = sample_times(rng, cfg, traj.end_time());
    let mut out = Vec::with_capacity(times.len());
    let mut jump_left = 0u32;
    let mut jump_off = Vector3::zeros();
    let mut jump_rot = UnitQuaternion::identity();
    let mut clean_run = 0u32;
    for t in times {
        let (p, q) = traj.eval(t);
        let (_, rest, _) = traj.phase(t);
        let (sp, sq) = if rest {
            (cfg.noise_static_m, cfg.orient_noise_deg[0].to_radians())
        } else {
            (cfg.noise_dynamic_m, cfg.orient_noise_deg[1].to_radians())
        };
        let mut pm = p + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * sp;
        let mut qm = q * quat::exp(&(Vector3::new(rng.normal(), rng.normal(), rng.normal()) * sq));
        if jump_left == 0 && clean_run >= 10 && rng.uniform() < cfg.jump_probability {
            jump_left = 1 + (rng.uniform() * 3.0) as u32;
            let d = Vector3::new(rng.normal(), rng.normal(), rng.normal());
            jump_off = d / d.norm().max(1e-9) * rng.range(0.02, 0.08);
            jump_rot = quat::exp(&random_turn(rng, 1.5));
        }
        let corrupt = jump_left > 0;
        clean_run = if corrupt { 0 } else { clean_run + 1 };
        if corrupt {
            pm += jump_off;
            qm = jump_rot * qm;
            jump_left -= 1;
        }
        out.push(Meas {
            t,
            p: pm,
            q: qm,
            corrupt,
        });
    }
    out
}

// ---------------------------------------------------------------------------------------
// Filters under test

/// Position (and optionally orientation) output per measurement.
type Outputs = Vec<(Vector3<f64>, Option<UnitQuaternion<f64>>)>;

#[derive(Debug, Clone)]
enum Candidate {
    Raw,
    MovingAverage(MovingAverageParams),
    OneEuro(OneEuroParams, OneEuroParams),
    FingertipKf(FingertipKfParams),
    Ukf(UkfParams),
    Particle(UkfParams, ParticleParams),
    Pipeline(Box<PipelineParams>),
}

/// Consecutive rejections after which a displacement is taken as real (about 0.1 s).
const GATE_MAX_REJECTS: u32 = 8;

/// The UKF as the pipeline uses it: gated, re-initialised after persistent rejection or a
/// gap longer than `max_dt_s`.
struct GatedUkf {
    ukf: Ukf,
    rejects: u32,
}

impl GatedUkf {
    fn new(p: &UkfParams) -> Result<Self> {
        Ok(Self {
            ukf: p.check()?,
            rejects: 0,
        })
    }
    fn step(&mut self, t: f64, z: &Vector3<f64>) -> Result<Vector3<f64>> {
        match self.ukf.update(t, z) {
            Ok(u) if u.accepted => self.rejects = 0,
            Ok(_) => {
                self.rejects += 1;
                if self.rejects >= GATE_MAX_REJECTS {
                    self.ukf.initialize(t, z)?;
                    self.rejects = 0;
                }
            }
            Err(e) => return Err(e),
        }
        Ok(self.ukf.position())
    }
}

/// One filter (or filter pair) under test, fed sample by sample.
trait Runner {
    fn step(
        &mut self,
        t: f64,
        p: &Vector3<f64>,
        q: &UnitQuaternion<f64>,
    ) -> Result<(Vector3<f64>, Option<UnitQuaternion<f64>>)>;
}

struct RawRunner;
impl Runner for RawRunner {
    fn step(
        &mut self,
        _t: f64,
        p: &Vector3<f64>,
        q: &UnitQuaternion<f64>,
    ) -> Result<(Vector3<f64>, Option<UnitQuaternion<f64>>)> {
        Ok((core::hint::black_box(*p), Some(*q)))
    }
}

/// A baseline behind the shared jump gate: a rejected sample holds the last output, a
/// relocation resets the filter.
struct Gated<F> {
    gate: JumpGate,
    last: Option<(Vector3<f64>, Option<UnitQuaternion<f64>>)>,
    filter: F,
}

type StepFn<S> = fn(
    &mut S,
    f64,
    &Vector3<f64>,
    &UnitQuaternion<f64>,
) -> Result<(Vector3<f64>, Option<UnitQuaternion<f64>>)>;

struct Baseline<S> {
    state: S,
    fresh: S,
    step: StepFn<S>,
}

impl<S: Clone> Runner for Gated<Baseline<S>> {
    fn step(
        &mut self,
        t: f64,
        p: &Vector3<f64>,
        q: &UnitQuaternion<f64>,
    ) -> Result<(Vector3<f64>, Option<UnitQuaternion<f64>>)> {
        match self.gate.check_sample(t, p)? {
            GateDecision::Reject => {
                if let Some(o) = self.last {
                    return Ok(o);
                }
            }
            GateDecision::Relocate => self.filter.state = self.filter.fresh.clone(),
            GateDecision::Accept => {}
        }
        let o = (self.filter.step)(&mut self.filter.state, t, p, q)?;
        self.last = Some(o);
        Ok(o)
    }
}

fn gated<S: Clone + 'static>(state: S, step: StepFn<S>) -> Result<Box<dyn Runner>> {
    Ok(Box::new(Gated {
        gate: JumpGateParams {
            max_consecutive: GATE_MAX_REJECTS,
            ..JumpGateParams::default()
        }
        .check()?,
        last: None,
        filter: Baseline {
            fresh: state.clone(),
            state,
            step,
        },
    }))
}

struct UkfRunner(GatedUkf);
impl Runner for UkfRunner {
    fn step(
        &mut self,
        t: f64,
        p: &Vector3<f64>,
        _q: &UnitQuaternion<f64>,
    ) -> Result<(Vector3<f64>, Option<UnitQuaternion<f64>>)> {
        Ok((self.0.step(t, p)?, None))
    }
}

struct ParticleRunner(GatedUkf, ParticleFilter);
impl Runner for ParticleRunner {
    fn step(
        &mut self,
        t: f64,
        p: &Vector3<f64>,
        q: &UnitQuaternion<f64>,
    ) -> Result<(Vector3<f64>, Option<UnitQuaternion<f64>>)> {
        let pos = self.0.step(t, p)?;
        let pf = &mut self.1;
        // the pipeline's angle gate
        let far = pf.is_initialized() && quat::angle_between(&pf.estimate(), q) > 1.0;
        let input = if far {
            OrientationInput::default()
        } else {
            OrientationInput {
                measured: Some(*q),
                ..OrientationInput::default()
            }
        };
        Ok((pos, Some(pf.update(t, &input)?)))
    }
}

struct PipelineRunner(OperatorPipeline);
impl Runner for PipelineRunner {
    fn step(
        &mut self,
        t: f64,
        p: &Vector3<f64>,
        q: &UnitQuaternion<f64>,
    ) -> Result<(Vector3<f64>, Option<UnitQuaternion<f64>>)> {
        let o = self.0.push(&PalmSample::new(t, *p, *q))?;
        Ok((o.position, Some(o.orientation)))
    }
}

fn runner(c: &Candidate) -> Result<Box<dyn Runner>> {
    Ok(match c {
        Candidate::Raw => Box::new(RawRunner),
        Candidate::MovingAverage(p) => gated((p.check()?, p.check_quat()?), |s, t, p, q| {
            Ok((s.0.filter(t, p)?, Some(s.1.filter(t, q)?)))
        })?,
        Candidate::OneEuro(pp, pq) => gated((pp.check_vec3()?, pq.check_quat()?), |s, t, p, q| {
            Ok((s.0.filter(t, p)?, Some(s.1.filter(t, q)?)))
        })?,
        Candidate::FingertipKf(p) => gated(p.check()?, |s, t, p, _q| Ok((s.update(t, p)?, None)))?,
        Candidate::Ukf(p) => Box::new(UkfRunner(GatedUkf::new(p)?)),
        Candidate::Particle(pu, pp) => Box::new(ParticleRunner(GatedUkf::new(pu)?, pp.check()?)),
        Candidate::Pipeline(p) => Box::new(PipelineRunner(p.check()?)),
    })
}

fn run_candidate(c: &Candidate, data: &[Meas]) -> Result<Outputs> {
    let mut r = runner(c)?;
    data.iter().map(|m| r.step(m.t, &m.p, &m.q)).collect()
}

/// Cost of one update in ns on `data`, median of `repeats`.
fn time_candidate(
    c: &Candidate,
    data: &[Meas],
    repeats: usize,
    now_ns: &mut dyn FnMut() -> u64,
) -> Result<f64> {
    let mut per = Vec::with_capacity(repeats);
    let n = data.len().max(1) as f64;
    for _ in 0..repeats {
        let mut r = runner(c)?;
        let mut sink = 0.0f64;
        let start = now_ns();
        for m in data {
            sink += r.step(m.t, &m.p, &m.q)?.0.x;
        }
        let end = now_ns();
        core::hint::black_box(sink);
        per.push(end.saturating_sub(start) as f64 / n);
    }
    per.sort_by(f64::total_cmp);
    Ok(per[per.len() / 2])
}

// ---------------------------------------------------------------------------------------
// Metrics

#[derive(Debug, Clone, Copy, Default)]
struct Sums {
    err2: f64,
    n: usize,
    err2_move: f64,
    n_move: usize,
    jit2: f64,
    njit: usize,
    ang2: f64,
    nang: usize,
}

struct Metrics {
    sums: Sums,
    lag_ms: f64,
}

const SETTLE_S: f64 = 0.5;

fn metrics(traj: &Trajectory, data: &[Meas], out: &Outputs) -> Metrics {
    metrics_opt(traj, data, out, true)
}

fn metrics_opt(traj: &Trajectory, data: &[Meas], out: &Outputs, with_lag: bool) -> Metrics {
    let mut s = Sums::default();
    // rms + orientation
    for (m, (p, q)) in data.iter().zip(out) {
        if m.corrupt {
            continue;
        }
        let (tp, tq) = traj.eval(m.t);
        s.err2 += (p - tp).norm_squared();
        s.n += 1;
        if !traj.phase(m.t).1 {
            s.err2_move += (p - tp).norm_squared();
            s.n_move += 1;
        }
        if let Some(q) = q {
            let a = quat::angle_between(q, &tq);
            s.ang2 += a * a;
            s.nang += 1;
        }
    }
    // jitter: per rest segment, after settling
    let mut i = 0;
    while i < data.len() {
        let (seg, rest, since) = traj.phase(data[i].t);
        if !rest {
            i += 1;
            continue;
        }
        let mut j = i;
        let mut pts = Vec::new();
        while j < data.len() && traj.phase(data[j].t).0 == seg {
            let (_, _, since_j) = traj.phase(data[j].t);
            if since_j >= SETTLE_S && !data[j].corrupt {
                pts.push(out[j].0);
            }
            j += 1;
        }
        let _ = since;
        if pts.len() >= 10 {
            let mean = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
            for p in &pts {
                s.jit2 += (p - mean).norm_squared();
            }
            s.njit += pts.len();
        }
        i = j.max(i + 1);
    }
    Metrics {
        sums: s,
        lag_ms: if with_lag {
            lag_ms(traj, data, out)
        } else {
            f64::NAN
        },
    }
}

/// Normalised cross-correlation between output and truth shifted by `tau`, pooled over
/// the moving segments (segment means removed).
fn xcorr(traj: &Trajectory, groups: &[Vec<(f64, Vector3<f64>)>], tau: f64) -> f64 {
    let (mut sfg, mut sff, mut sgg) = (0.0, 0.0, 0.0);
    let mut g = Vec::new();
    for grp in groups {
        let n = grp.len() as f64;
        g.clear();
        g.extend(grp.iter().map(|(t, _)| traj.eval(t - tau).0));
        let mf = grp.iter().map(|(_, p)| *p).sum::<Vector3<f64>>() / n;
        let mg = g.iter().sum::<Vector3<f64>>() / n;
        for ((_, f), gv) in grp.iter().zip(&g) {
            let (df, dg) = (f - mf, gv - mg);
            sfg += df.dot(&dg);
            sff += df.norm_squared();
            sgg += dg.norm_squared();
        }
    }
    if sff > 0.0 && sgg > 0.0 {
        sfg / (sff * sgg).sqrt()
    } else {
        0.0
    }
}

fn lag_ms(traj: &Trajectory, data: &[Meas], out: &Outputs) -> f64 {
    let mut groups: Vec<Vec<(f64, Vector3<f64>)>> = Vec::new();
    let mut last_seg = usize::MAX;
    for (m, (p, _)) in data.iter().zip(out) {
        let (seg, rest, _) = traj.phase(m.t);
        if rest || m.corrupt {
            continue;
        }
        if seg != last_seg {
            groups.push(Vec::new());
            last_seg = seg;
        }
        if let Some(g) = groups.last_mut() {
            g.push((m.t, *p));
        }
    }
    groups.retain(|g| g.len() >= 5);
    if groups.is_empty() {
        return f64::NAN;
    }
    let mut best = (f64::NEG_INFINITY, 0.0);
    let mut tau = -0.05;
    while tau <= 0.15 + 1e-12 {
        let c = xcorr(traj, &groups, tau);
        if c > best.0 {
            best = (c, tau);
        }
        tau += 0.002;
    }
    let centre = best.1;
    let mut tau = centre - 0.002;
    while tau <= centre + 0.002 + 1e-12 {
        let c = xcorr(traj, &groups, tau);
        if c > best.0 {
            best = (c, tau);
        }
        tau += 0.0001;
    }
    best.1 * 1000.0
}

/// Per-episode trace of a head-motion run (for tuning and tests).
#[derive(Debug, Clone, Copy)]
#[cfg_attr(not(test), allow(dead_code))]
struct EpisodeTrace {
    peak: f64,
    coupling: f64,
    duration: f64,
    flagged: bool,
    mean_hand_speed: f64,
}

fn head_motion_rates(
    cfg: &FilterBenchConfig,
    params: &HeadMotionParams,
    seed: u64,
) -> Result<HeadMotionRates> {
    let (mut rates, _) = head_motion_run(cfg, params, seed, 1.0)?;
    if params.reference == crate::head_motion::HeadMotionReference::HeadsetVelocity {
        // Control: the same kind of stream with the headset's motion perfectly compensated
        // (no coupling), so every flag inside a head-motion episode discards real hand
        // motion. A detector that flags whenever the head moves passes the still-head
        // check; this one catches it.
        let (control, _) = head_motion_run(cfg, params, seed ^ 0xC0C0_C0C0, 0.0)?;
        rates.control_samples = Some(control.episode_samples);
        rates.control_flag_rate = Some(control.episode_samples_flagged);
        rates.control_pipeline_rms_mm = control.pipeline_rms_mm;
        rates.control_pipeline_rms_mm_without_test = control.pipeline_rms_mm_without_test;
        let e = eye_hand_run(cfg, params, seed ^ 0xE7E0_4A4D)?;
        rates.eye_hand_flag_rate = Some(e.flag_rate);
        rates.eye_hand_pipeline_rms_mm = Some(e.rms_mm);
        rates.eye_hand_pipeline_rms_mm_without_test = Some(e.rms_mm_without_test);
    }
    Ok(rates)
}

/// Time after each head-motion episode (s) still counted in the pipeline's error: the
/// bench's compensation error relaxes with a 0.5 s time constant after the head stops.
const PIPELINE_SETTLE_S: f64 = 1.0;

/// One head-motion stream: the medium-speed task path with head-motion episodes. With the
/// headset reference, `coupling_scale` scales how much of the head's motion leaks into the
/// world-fixed joints (1: the bench's 10-30 %; 0: perfect compensation, the control).
fn head_motion_run(
    cfg: &FilterBenchConfig,
    params: &HeadMotionParams,
    seed: u64,
    coupling_scale: f64,
) -> Result<(HeadMotionRates, Vec<EpisodeTrace>)> {
    use crate::head_motion::HeadMotionReference as R;
    let mut rng = SeededRng::new(seed);
    let traj = task_trajectory(&mut rng, cfg.speeds_m_s[1], cfg.head_motion_duration_s());
    let t_end = traj.end_time();
    // Episodes: still 2-4 s, then 0.6-1.5 s of head motion (sin^2 velocity bump).
    let mut episodes = Vec::new();
    let mut t = 1.0;
    while t < t_end - 3.0 {
        t += rng.range(HEAD_STILL_S.0, HEAD_STILL_S.1);
        let dur = rng.range(HEAD_EPISODE_S.0, HEAD_EPISODE_S.1);
        let d = Vector3::new(rng.normal(), 0.3 * rng.normal(), rng.normal());
        let dir = d / d.norm().max(1e-9);
        let peak = rng.range(0.15, 0.5);
        let coupling = rng.range(0.1, 0.3) * coupling_scale;
        episodes.push((t, t + dur, dir * peak, coupling));
        t += dur;
    }
    let head_vel = |t: f64| -> Vector3<f64> {
        for (a, b, v, _) in &episodes {
            if t >= *a && t < *b {
                let u = (t - a) / (b - a);
                return v * (core::f64::consts::PI * u).sin().powi(2);
            }
        }
        Vector3::zeros()
    };
    let mut det = params.check()?;
    let dt = 1.0 / cfg.rate_hz;
    let mut head_disp = Vector3::zeros(); // head displacement (paper: enters the tracker)
    let mut drift = Vector3::zeros(); // WebXR: compensation error
    let mut flagged_in = vec![false; episodes.len()];
    let mut first_flag = vec![f64::NAN; episodes.len()];
    let (mut ep_samples, mut ep_flagged) = (0usize, 0usize);
    let (mut still, mut still_flagged) = (0usize, 0usize);
    let mut t = 0.0;
    let guard = params.window_s + params.velocity_span_s + 0.05;
    let mut prev_hand = traj.eval(0.0).0;
    let mut hand_speed = vec![(0.0f64, 0usize); episodes.len()];
    // WebXR: the pipeline the server runs, with and without this test, on the same samples
    let headset = params.reference == R::HeadsetVelocity;
    let mut pipes = if headset {
        Some((pipeline_with(Some(params.clone()))?, pipeline_with(None)?))
    } else {
        None
    };
    let (mut se_with, mut se_without, mut se_n) = (0.0f64, 0.0f64, 0usize);
    while t < t_end {
        let step = dt + rng.range(-cfg.rate_jitter_s, cfg.rate_jitter_s);
        t += step;
        let vh = head_vel(t);
        let (hand, _) = traj.eval(t);
        let hand_v = (hand - prev_hand) / step;
        prev_hand = hand;
        let ep = episodes.iter().position(|(a, b, _, _)| t >= *a && t < *b);
        let noise_p = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * cfg.noise_dynamic_m;
        let tremor = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.003;
        let (tracker, reference) = match params.reference {
            R::HandVelocity => {
                head_disp += vh * step;
                let imu = hand_v + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.01;
                (hand - head_disp + noise_p, imu)
            }
            R::HeadsetVelocity => {
                let k = ep.map(|i| episodes[i].3).unwrap_or(0.0);
                // drift moves with the head during an episode, relaxes after it
                drift += vh * k * step
                    - drift * (step / 0.5).min(1.0) * if ep.is_some() { 0.0 } else { 1.0 };
                (hand + drift + noise_p, vh + tremor)
            }
        };
        let st = det.push(t, &tracker, &reference)?;
        if let Some((with, without)) = pipes.as_mut() {
            let sample = PalmSample {
                head_velocity: Some(reference),
                ..PalmSample::new(t, tracker, traj.eval(t).1)
            };
            let (a, b) = (with.push(&sample)?, without.push(&sample)?);
            if episodes
                .iter()
                .any(|(a, b, _, _)| t >= *a && t < *b + PIPELINE_SETTLE_S)
            {
                se_with += (a.position - hand).norm_squared();
                se_without += (b.position - hand).norm_squared();
                se_n += 1;
            }
        }
        if let Some(i) = ep {
            ep_samples += 1;
            hand_speed[i].0 += hand_v.norm();
            hand_speed[i].1 += 1;
            if st.flagged {
                ep_flagged += 1;
                if !flagged_in[i] {
                    flagged_in[i] = true;
                    first_flag[i] = t - episodes[i].0;
                }
            }
        } else {
            let near = episodes
                .iter()
                .any(|(a, b, _, _)| t >= *a - 0.01 && t < *b + guard);
            if !near {
                still += 1;
                if st.flagged {
                    still_flagged += 1;
                }
            }
        }
    }
    let caught = flagged_in.iter().filter(|f| **f).count();
    let mut delays: Vec<f64> = first_flag
        .iter()
        .cloned()
        .filter(|d| d.is_finite())
        .collect();
    delays.sort_by(f64::total_cmp);
    let median_delay_ms = if delays.is_empty() {
        f64::NAN
    } else {
        delays[delays.len() / 2] * 1000.0
    };
    let traces = episodes
        .iter()
        .enumerate()
        .map(|(i, (a, b, v, k))| EpisodeTrace {
            peak: v.norm(),
            coupling: *k,
            duration: b - a,
            flagged: flagged_in[i],
            mean_hand_speed: hand_speed[i].0 / hand_speed[i].1.max(1) as f64,
        })
        .collect();
    let rates = HeadMotionRates {
        reference: match params.reference {
            R::HandVelocity => "hand_velocity".into(),
            R::HeadsetVelocity => "headset_velocity".into(),
        },
        episodes: episodes.len(),
        caught,
        caught_rate: caught as f64 / episodes.len().max(1) as f64,
        caught_rate_ci95: wilson95(caught, episodes.len()),
        episode_samples: ep_samples,
        episode_samples_flagged: ep_flagged as f64 / ep_samples.max(1) as f64,
        still_windows: still,
        false_flag_rate: still_flagged as f64 / still.max(1) as f64,
        median_delay_ms,
        control_samples: None,
        control_flag_rate: None,
        pipeline_rms_mm: (headset && se_n > 0).then(|| (se_with / se_n as f64).sqrt() * 1e3),
        pipeline_rms_mm_without_test: (headset && se_n > 0)
            .then(|| (se_without / se_n as f64).sqrt() * 1e3),
        control_pipeline_rms_mm: None,
        control_pipeline_rms_mm_without_test: None,
        eye_hand_flag_rate: None,
        eye_hand_pipeline_rms_mm: None,
        eye_hand_pipeline_rms_mm_without_test: None,
    };
    Ok((rates, traces))
}

/// 95 % Wilson score interval of a proportion `k / n` (`[0, 1]` when `n` is 0).
fn wilson95(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let (z, n) = (1.959_963_984_540_054_f64, n as f64);
    let p = k as f64 / n;
    let centre = (p + z * z / (2.0 * n)) / (1.0 + z * z / n);
    let half = z / (1.0 + z * z / n) * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
    [(centre - half).max(0.0), (centre + half).min(1.0)]
}

fn make_streams(cfg: &FilterBenchConfig) -> Vec<(Trajectory, Vec<Meas>)> {
    let mut streams = Vec::new();
    for (i, speed) in cfg.speeds_m_s.iter().enumerate() {
        let mut rng = SeededRng::new(
            cfg.seed
                .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                .wrapping_add(i as u64),
        );
        let traj = task_trajectory(&mut rng, *speed, cfg.duration_s);
        let data = measure(&mut rng, cfg, &traj);
        streams.push((traj, data));
    }
    streams
}

/// The UKF parameters the bench evaluates (the pipeline's defaults).
pub fn bench_ukf_params() -> UkfParams {
    UkfParams::default()
}

/// Runs the whole filter benchmark. `now_ns` is the caller's monotonic clock in
/// nanoseconds (the crate reads no clock); it is only used for `ns_per_update`.
pub fn run_filter_bench(
    cfg: &FilterBenchConfig,
    now_ns: &mut dyn FnMut() -> u64,
) -> Result<FilterBenchReport> {
    cfg.validate()?;
    check_positive("rate_hz", cfg.rate_hz)?;
    let names = ["slow", "medium", "fast"];
    let streams = make_streams(cfg);
    let ukf = bench_ukf_params();
    let particle = ParticleParams {
        particles: cfg.particles,
        seed: cfg.seed,
        ..ParticleParams::default()
    };

    // One Euro sweep on positions.
    let mut sweep = Vec::new();
    for &mc in &cfg.one_euro_min_cutoffs {
        for &beta in &cfg.one_euro_betas {
            let p = OneEuroParams {
                min_cutoff_hz: mc,
                beta,
                d_cutoff_hz: 1.0,
                initial_rate_hz: cfg.rate_hz,
            };
            let c = Candidate::OneEuro(p, OneEuroParams::default());
            let (mut tot, mut lag) = (Sums::default(), 0.0);
            for (traj, data) in &streams {
                let out = run_candidate(&c, data)?;
                let m = metrics(traj, data, &out);
                add(&mut tot, &m.sums);
                lag += m.lag_ms / streams.len() as f64;
            }
            sweep.push(OneEuroSweepPoint {
                min_cutoff_hz: mc,
                beta,
                rms_mm: rms_mm(&tot),
                lag_ms: lag,
                jitter_mm: jitter_mm(&tot),
            });
        }
    }
    let best = sweep
        .iter()
        .min_by(|a, b| a.rms_mm.total_cmp(&b.rms_mm))
        .cloned()
        .ok_or_else(|| param("sweep", "empty"))?;
    let one_euro_pos = OneEuroParams {
        min_cutoff_hz: best.min_cutoff_hz,
        beta: best.beta,
        d_cutoff_hz: 1.0,
        initial_rate_hz: cfg.rate_hz,
    };
    // Orientation One Euro: small sweep on the medium stream, lowest orientation error.
    let mut best_q = (f64::INFINITY, OneEuroParams::default());
    for &mc in &[0.5, 1.0, 2.0, 4.0] {
        for &beta in &[0.0, 0.3, 1.0] {
            let pq = OneEuroParams {
                min_cutoff_hz: mc,
                beta,
                d_cutoff_hz: 1.0,
                initial_rate_hz: cfg.rate_hz,
            };
            let (traj, data) = &streams[1];
            let out = run_candidate(&Candidate::OneEuro(one_euro_pos, pq), data)?;
            let m = metrics_opt(traj, data, &out, false);
            let e = orient_deg(&m.sums).unwrap_or(f64::INFINITY);
            if e < best_q.0 {
                best_q = (e, pq);
            }
        }
    }
    let pipeline = PipelineParams {
        ukf: ukf.clone(),
        particle: Some(particle.clone()),
        head_motion: None,
        ..PipelineParams::default()
    };
    let candidates: Vec<(&str, Candidate)> = vec![
        ("raw", Candidate::Raw),
        (
            "moving_average",
            Candidate::MovingAverage(MovingAverageParams::default()),
        ),
        ("one_euro", Candidate::OneEuro(one_euro_pos, best_q.1)),
        (
            "fingertip_kf",
            Candidate::FingertipKf(FingertipKfParams::default()),
        ),
        ("ukf", Candidate::Ukf(ukf.clone())),
        (
            "particle",
            Candidate::Particle(ukf.clone(), particle.clone()),
        ),
        ("pipeline", Candidate::Pipeline(Box::new(pipeline.clone()))),
    ];
    let mut rows = Vec::new();
    let mut per_speed = Vec::new();
    for (name, c) in &candidates {
        let (mut tot, mut lag) = (Sums::default(), 0.0);
        for (i, (traj, data)) in streams.iter().enumerate() {
            let out = run_candidate(c, data)?;
            let m = metrics(traj, data, &out);
            add(&mut tot, &m.sums);
            lag += m.lag_ms / streams.len() as f64;
            per_speed.push(SpeedRow {
                speed: names[i].into(),
                speed_m_s: cfg.speeds_m_s[i],
                filter: (*name).into(),
                rms_mm: rms_mm(&m.sums),
                lag_ms: m.lag_ms,
                jitter_mm: jitter_mm(&m.sums),
                orient_deg: orient_deg(&m.sums),
            });
        }
        let ns = time_candidate(c, &streams[2].1, cfg.timing_repeats, now_ns)?;
        rows.push(FilterBenchRow {
            filter: (*name).into(),
            rms_mm: rms_mm(&tot),
            lag_ms: lag,
            jitter_mm: jitter_mm(&tot),
            orient_deg: orient_deg(&tot),
            ns_per_update: ns,
        });
    }

    let head_motion = vec![
        head_motion_rates(cfg, &HeadMotionParams::hand_velocity(), cfg.seed ^ 0xA5A5)?,
        head_motion_rates(
            cfg,
            &HeadMotionParams::headset_velocity(),
            cfg.seed ^ 0x5A5A,
        )?,
    ];
    let registration = run_registration_eval(&RegistrationEvalConfig {
        seed: cfg.seed,
        trials: cfg.registration_trials,
        ..RegistrationEvalConfig::default()
    })?;

    let row = |n: &str| rows.iter().find(|r| r.filter == n);
    let speed_row = |n: &str, s: &str| per_speed.iter().find(|r| r.filter == n && r.speed == s);
    let frame_ms = 1000.0 / cfg.rate_hz;
    let ukf_rms_half = names.iter().all(|s| {
        matches!((speed_row("ukf", s), speed_row("raw", s)), (Some(u), Some(r)) if u.rms_mm <= 0.5 * r.rms_mm)
    });
    let ukf_lag = names
        .iter()
        .all(|s| speed_row("ukf", s).is_some_and(|u| u.lag_ms.abs() <= frame_ms));
    let ukf_jit =
        matches!((row("ukf"), row("raw")), (Some(u), Some(r)) if u.jitter_mm * 5.0 <= r.jitter_mm);
    let not_dominated = row("ukf").is_some_and(|u| {
        !sweep.iter().any(|p| {
            p.lag_ms <= u.lag_ms.abs()
                && p.jitter_mm <= u.jitter_mm
                && (p.lag_ms < u.lag_ms.abs() || p.jitter_mm < u.jitter_mm)
        })
    });
    let goals = GoalCheck {
        ukf_rms_half_of_raw_every_speed: ukf_rms_half,
        ukf_lag_within_one_frame: ukf_lag,
        ukf_jitter_5x_lower: ukf_jit,
        ukf_not_dominated_by_one_euro: not_dominated,
        head_motion_caught_95: head_motion.iter().all(|h| h.caught_rate >= 0.95),
        head_motion_false_flags_2: head_motion.iter().all(|h| h.false_flag_rate <= 0.02),
        registration_within: registration.rot_err_deg_p95 <= 1.0
            && registration.trans_err_mm_p95 <= 1.5,
    };
    Ok(FilterBenchReport {
        config: cfg.clone(),
        rows,
        per_speed,
        one_euro_sweep: sweep,
        one_euro_tuned: one_euro_pos,
        head_motion,
        registration,
        goals,
        ukf_params: ukf.clone(),
        ukf_bounds: causal_linear_bounds(cfg, &ukf)?,
        pipeline_breakdown: pipeline_breakdown(&pipeline, &streams, &names)?,
    })
}

/// Bin of a sample for the oracle filters: without `phase`, 0 (rest) or 1 (moving); with
/// `phase`, four settling bins at rest and ten phase bins per stroke kind (line, arc).
fn oracle_bin(traj: &Trajectory, t: f64, phase: bool) -> usize {
    let (i, rest, since) = traj.phase(t);
    if !phase {
        return usize::from(!rest);
    }
    let s = &traj.segs[i];
    if rest {
        return match since {
            x if x >= 0.5 => 0,
            x if x >= 0.25 => 1,
            x if x >= 0.1 => 2,
            _ => 3,
        };
    }
    let u = ((t - s.t0) / (s.t1 - s.t0).max(1e-9)).clamp(0.0, 0.999);
    let arc = matches!(s.shape, Shape::Arc(..));
    4 + (u * 10.0) as usize + if arc { 10 } else { 0 }
}

const ORACLE_BINS: usize = 24;
/// History of the oracle FIR filters (samples, about 0.67 s at 90 Hz).
pub const ORACLE_HISTORY: usize = 60;

/// Oracle lower bounds for causal linear filtering of the bench's streams.
///
/// The same task paths, tracker noise, jumps and dropouts as the bench, sampled without
/// timing jitter (so a fixed-tap filter is exact in time). For every sample with a clean,
/// gap-free history of [`ORACLE_HISTORY`] samples, the estimate is
/// `z_n + sum_k h_k (z_(n-k) - z_n)`, `k = 1..H-1` (unbiased on a constant, same taps on
/// every axis), and the taps are the least-squares fit *to the true path itself* within each
/// bin ([`CausalBoundRow`]). Fitted in-sample on the truth, these errors are lower than
/// any causal linear filter of that class can reach on this data; a filter that does not
/// know the schedule does worse still. The UKF is run on the same streams and scored on the
/// same samples.
pub fn causal_linear_bounds(
    cfg: &FilterBenchConfig,
    ukf: &UkfParams,
) -> Result<Vec<CausalBoundRow>> {
    use nalgebra::{DMatrix, DVector};
    cfg.validate()?;
    let clean = FilterBenchConfig {
        rate_jitter_s: 0.0,
        ..cfg.clone()
    };
    let names = ["slow", "medium", "fast"];
    let l = ORACLE_HISTORY;
    let m = l - 1;
    let mut rows = Vec::new();
    for (si, (traj, data)) in make_streams(&clean).iter().enumerate() {
        let out = run_candidate(&Candidate::Ukf(ukf.clone()), data)?;
        let max_span = (l as f64 - 0.5) / clean.rate_hz;
        let usable: Vec<usize> = (l..data.len())
            .filter(|&n| {
                (n + 1 - l..=n).all(|k| !data[k].corrupt)
                    && data[n].t - data[n + 1 - l].t < max_span
            })
            .collect();
        let regressors = |n: usize, ax: usize| -> DVector<f64> {
            DVector::from_iterator(m, (1..l).map(|k| data[n - k].p[ax] - data[n].p[ax]))
        };
        let mut sse = [0.0f64; 2];
        for (pi, phase) in [false, true].into_iter().enumerate() {
            let mut ata = vec![DMatrix::<f64>::zeros(m, m); ORACLE_BINS];
            let mut atb = vec![DVector::<f64>::zeros(m); ORACLE_BINS];
            for &n in &usable {
                let b = oracle_bin(traj, data[n].t, phase);
                let truth = traj.eval(data[n].t).0;
                for ax in 0..3 {
                    let a = regressors(n, ax);
                    ata[b].ger(1.0, &a, &a, 1.0);
                    atb[b].axpy(truth[ax] - data[n].p[ax], &a, 1.0);
                }
            }
            let taps: Vec<DVector<f64>> = ata
                .iter()
                .zip(&atb)
                .map(|(a, b)| {
                    let ridge = a.trace().abs() / m as f64 * 1e-9 + 1e-30;
                    (a + DMatrix::<f64>::identity(m, m) * ridge)
                        .cholesky()
                        .map(|c| c.solve(b))
                        .unwrap_or_else(|| DVector::zeros(m))
                })
                .collect();
            for &n in &usable {
                let b = oracle_bin(traj, data[n].t, phase);
                let truth = traj.eval(data[n].t).0;
                for ax in 0..3 {
                    let est = data[n].p[ax] + taps[b].dot(&regressors(n, ax));
                    sse[pi] += (est - truth[ax]).powi(2);
                }
            }
        }
        let (mut raw, mut filt) = (0.0, 0.0);
        for &n in &usable {
            let truth = traj.eval(data[n].t).0;
            raw += (data[n].p - truth).norm_squared();
            filt += (out[n].0 - truth).norm_squared();
        }
        let k = usable.len().max(1) as f64;
        let rms = |x: f64| (x / k).sqrt() * 1000.0;
        let ratio = |x: f64| {
            if raw > 0.0 {
                (x / raw).sqrt()
            } else {
                f64::NAN
            }
        };
        rows.push(CausalBoundRow {
            speed: names[si].into(),
            samples: usable.len(),
            history: l,
            raw_rms_mm: rms(raw),
            ukf_rms_mm: rms(filt),
            ukf_ratio: ratio(filt),
            rest_or_moving_ratio: ratio(sse[0]),
            phase_scheduled_ratio: ratio(sse[1]),
        });
    }
    Ok(rows)
}

fn add(a: &mut Sums, b: &Sums) {
    a.err2 += b.err2;
    a.n += b.n;
    a.err2_move += b.err2_move;
    a.n_move += b.n_move;
    a.jit2 += b.jit2;
    a.njit += b.njit;
    a.ang2 += b.ang2;
    a.nang += b.nang;
}

fn rms_mm(s: &Sums) -> f64 {
    (s.err2 / s.n.max(1) as f64).sqrt() * 1000.0
}

fn jitter_mm(s: &Sums) -> f64 {
    (s.jit2 / s.njit.max(1) as f64).sqrt() * 1000.0
}

fn orient_deg(s: &Sums) -> Option<f64> {
    (s.nang > 0).then(|| (s.ang2 / s.nang as f64).sqrt().to_degrees())
}

#[cfg(test)]
mod tuning {
    use super::*;

    fn env(name: &str, d: &str) -> Vec<f64> {
        std::env::var(name)
            .unwrap_or_else(|_| d.into())
            .split(',')
            .map(|x| x.parse().unwrap())
            .collect()
    }

    /// Exploration of the UKF bank (RMS relative to raw per speed, lag, jitter relative to
    /// raw); run with `SEED=2 SQ=1e-9 Q1=1e-3 Q2=0.1 Q3=5 cargo test --release -p
    /// farhand-perception tune_ukf -- --ignored --nocapture` (comma lists sweep; `Q2` is a
    /// middle mode added to the default three, `Q2=0` leaves it out; `RHO` and `VREF` the
    /// cross-track ratio and speed of the moving modes listed in `RHOMODES`, default 1,2,3).
    #[test]
    #[ignore]
    fn tune_ukf() {
        let cfg = FilterBenchConfig {
            seed: env("SEED", "1")[0] as u64,
            duration_s: env("DUR", "60")[0],
            ..FilterBenchConfig::default()
        };
        let streams = make_streams(&cfg);
        let raw: Vec<Metrics> = streams
            .iter()
            .map(|(tr, d)| metrics(tr, d, &run_candidate(&Candidate::Raw, d).unwrap()))
            .collect();
        let base = default_modes();
        for sq in env("SQ", "1e-9") {
            for q1 in env("Q1", "1e-3") {
                for q2 in env("Q2", "0") {
                    for q3 in env("Q3", "5") {
                        let mut modes = base.clone();
                        modes.insert(2, modes[1].clone());
                        modes[2].mean_sojourn_s = 0.5;
                        for (m, q) in modes.iter_mut().zip([sq, q1, q2, q3]) {
                            m.process_density = q;
                        }
                        // Q2=0 leaves the middle mode out (the default three-mode bank).
                        modes.retain(|m| m.process_density > 0.0);
                        for rho in env("RHO", "0.1") {
                            for vref in env("VREF", "0.01") {
                                let mut modes = modes.clone();
                                let which = env("RHOMODES", "1,2,3");
                                for (k, m) in modes.iter_mut().enumerate() {
                                    if which.contains(&(k as f64)) {
                                        m.cross_track_ratio = rho;
                                        m.cross_track_speed_m_s = vref;
                                    }
                                }
                                let p = UkfParams {
                                    modes,
                                    ..bench_ukf_params()
                                };
                                let mut line = format!(
                                    "still {sq:e} q {q1:e} {q2:e} {q3:e} rho {rho} vref {vref}:"
                                );
                                for (i, (tr, d)) in streams.iter().enumerate() {
                                    let out = run_candidate(&Candidate::Ukf(p.clone()), d).unwrap();
                                    let m = metrics(tr, d, &out);
                                    line += &format!(
                                        " | rms/raw {:.3} lag {:.2} jit/raw {:.3}",
                                        rms_mm(&m.sums) / rms_mm(&raw[i].sums),
                                        m.lag_ms,
                                        jitter_mm(&m.sums) / jitter_mm(&raw[i].sums)
                                    );
                                }
                                println!("{line}");
                            }
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tune_pf {
    use super::*;
    fn env(name: &str, d: f64) -> Vec<f64> {
        std::env::var(name)
            .ok()
            .map(|s| s.split(',').map(|x| x.parse().unwrap()).collect())
            .unwrap_or(vec![d])
    }
    /// What the arm sees with each headset preset: `HSEEDS=77,78 cargo test --release -p
    /// farhand-perception head_presets_end_to_end -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn head_presets_end_to_end() {
        let seeds: Vec<u64> = env("HSEEDS", 1.0).iter().map(|s| *s as u64).collect();
        let cfg = FilterBenchConfig {
            duration_s: env("DUR", 60.0)[0],
            ..FilterBenchConfig::default()
        };
        for (name, p) in [
            ("default", HeadMotionParams::headset_velocity()),
            (
                "long",
                HeadMotionParams::headset_velocity_with_long_window(),
            ),
        ] {
            for &seed in &seeds {
                let seed = if seed == 1 { cfg.seed ^ 0x5A5A } else { seed };
                let r = head_motion_rates(&cfg, &p, seed).unwrap();
                println!(
                    "{name:8} seed {seed:6} caught {:>3}/{:<3} still {:.3} control {:.3} | rms coupled {:.3} (no test {:.3}) control {:.3} (no test {:.3})",
                    r.caught,
                    r.episodes,
                    r.false_flag_rate,
                    r.control_flag_rate.unwrap(),
                    r.pipeline_rms_mm.unwrap(),
                    r.pipeline_rms_mm_without_test.unwrap(),
                    r.control_pipeline_rms_mm.unwrap(),
                    r.control_pipeline_rms_mm_without_test.unwrap(),
                );
                println!(
                    "         eye-hand flagged {:.3}, rms {:.3} (no test {:.3})",
                    r.eye_hand_flag_rate.unwrap(),
                    r.eye_hand_pipeline_rms_mm.unwrap(),
                    r.eye_hand_pipeline_rms_mm_without_test.unwrap()
                );
            }
        }
    }

    /// Head-motion tuning on seeds the bench does not report (77-80, 120 s each):
    /// `HSEEDS=77,78 HW=0.3 HT=0.06 HS=0.1 HM=0.05 MG=1 LW=0.9 LT=0.5 LDEG=2 LM=1 LO=0.1 [LSIG=v|d]
    /// [NODT=1] [EP=1] cargo test --release -p farhand-perception tune_head -- --ignored
    /// --nocapture` (every list is swept).
    #[test]
    #[ignore]
    fn tune_head() {
        let seeds: Vec<u64> = env("HSEEDS", 77.0).iter().map(|s| *s as u64).collect();
        let seeds = if seeds == [77] {
            vec![77, 78, 79, 80]
        } else {
            seeds
        };
        let cfg = FilterBenchConfig {
            duration_s: env("DUR", 120.0)[0],
            ..FilterBenchConfig::default()
        };
        let d = HeadMotionParams::headset_velocity();
        let mut grid = vec![HeadMotionParams {
            detrend: std::env::var("NODT").is_err(),
            long_signal: match std::env::var("LSIG").as_deref() {
                Ok("d") => crate::head_motion::LongWindowSignal::Displacement,
                Ok("v") => crate::head_motion::LongWindowSignal::Velocity,
                _ => d.long_signal,
            },
            ..d.clone()
        }];
        type Set = fn(&mut HeadMotionParams, f64);
        let axes: [(&str, f64, Set); 10] = [
            ("LO", d.long_orth_min_hand_speed, |p, x| {
                p.long_orth_min_hand_speed = x
            }),
            ("HW", d.window_s, |p, x| p.window_s = x),
            ("HT", d.r2_threshold, |p, x| p.r2_threshold = x),
            ("HS", d.velocity_span_s, |p, x| p.velocity_span_s = x),
            ("HM", d.min_head_speed, |p, x| p.min_head_speed = x),
            ("MG", d.max_gain, |p, x| p.max_gain = x),
            ("LW", d.long_window_s, |p, x| p.long_window_s = x),
            ("LT", d.long_r2_threshold, |p, x| p.long_r2_threshold = x),
            ("LDEG", d.long_detrend_degree as f64, |p, x| {
                p.long_detrend_degree = x as usize
            }),
            ("LM", d.long_moving_fraction, |p, x| {
                p.long_moving_fraction = x
            }),
        ];
        for (name, default, set) in axes {
            grid = grid
                .iter()
                .flat_map(|p| {
                    env(name, default).into_iter().map(move |x| {
                        let mut q = p.clone();
                        set(&mut q, x);
                        q
                    })
                })
                .collect();
        }
        for p in &grid {
            let (mut caught, mut episodes) = (0, 0);
            let (mut ep_n, mut ep_f, mut c_n, mut c_f) = (0usize, 0.0, 0usize, 0.0);
            let mut still_false = 0.0f64;
            for &seed in &seeds {
                let (r, traces) = head_motion_run(&cfg, p, seed, 1.0).unwrap();
                let (c, _) = head_motion_run(&cfg, p, seed ^ 0xC0C0_C0C0, 0.0).unwrap();
                caught += r.caught;
                episodes += r.episodes;
                ep_n += r.episode_samples;
                ep_f += r.episode_samples_flagged * r.episode_samples as f64;
                c_n += c.episode_samples;
                c_f += c.episode_samples_flagged * c.episode_samples as f64;
                still_false = still_false.max(r.false_flag_rate);
                if std::env::var("EP").is_ok() {
                    for e in traces.iter().filter(|e| !e.flagged) {
                        println!(
                            "  missed: seed {seed} peak {:.2} m/s coupling {:.2} duration {:.2} s hand {:.3} m/s",
                            e.peak, e.coupling, e.duration, e.mean_hand_speed
                        );
                    }
                }
            }
            println!(
                "w {} th {} span {} mh {} gain {} | long {} {:?} deg {} th {} moving {} orth above {}: caught {caught}/{episodes} ({:.3}) episode samples flagged {:.3} still-head flagged (max) {still_false:.4} control flagged {:.4}",
                p.window_s,
                p.r2_threshold,
                p.velocity_span_s,
                p.min_head_speed,
                p.max_gain,
                p.long_window_s,
                p.long_signal,
                p.long_detrend_degree,
                p.long_r2_threshold,
                p.long_moving_fraction,
                p.long_orth_min_hand_speed,
                caught as f64 / episodes.max(1) as f64,
                ep_f / ep_n.max(1) as f64,
                c_f / c_n.max(1) as f64
            );
        }
    }

    #[test]
    #[ignore]
    fn tune_particle() {
        let cfg = FilterBenchConfig {
            duration_s: 30.0,
            ..FilterBenchConfig::default()
        };
        let streams = make_streams(&cfg);
        for (tr, d) in &streams {
            let m = metrics(tr, d, &run_candidate(&Candidate::Raw, d).unwrap());
            print!("raw {:.3} ", orient_deg(&m.sums).unwrap());
        }
        println!();
        for ps in env("PS", 0.15) {
            for pm in env("PM", 0.02) {
                for pp in env("PP", 0.03) {
                    for pg in env("PG", 9.0) {
                        let p = ParticleParams {
                            process_std: ps,
                            measurement_std_rad: pm,
                            period_s: pp,
                            omega_gain: pg,
                            ..ParticleParams::default()
                        };
                        let mut line = format!("ps {ps} pm {pm} pp {pp} pg {pg}:");
                        for (tr, d) in &streams {
                            let m = metrics(
                                tr,
                                d,
                                &run_candidate(
                                    &Candidate::Particle(bench_ukf_params(), p.clone()),
                                    d,
                                )
                                .unwrap(),
                            );
                            line += &format!(" {:.3}", orient_deg(&m.sums).unwrap());
                        }
                        println!("{line}");
                    }
                }
            }
        }
    }
}

/// Behavioural checks of the measured goals on the bench's own data (seed 1, 60 s): they
/// fail if the position filter or the head-motion test regresses. No timing is asserted.
#[cfg(test)]
mod goal_tests {
    use super::*;
    use crate::head_motion::HeadMotionReference;

    struct SpeedFigures {
        ratio: f64,
        lag_ms: f64,
        jitter_ratio: f64,
    }

    fn figures(p: &UkfParams) -> Vec<SpeedFigures> {
        let cfg = FilterBenchConfig::default();
        make_streams(&cfg)
            .iter()
            .map(|(tr, d)| {
                let raw = metrics(tr, d, &run_candidate(&Candidate::Raw, d).unwrap());
                let m = metrics(
                    tr,
                    d,
                    &run_candidate(&Candidate::Ukf(p.clone()), d).unwrap(),
                );
                SpeedFigures {
                    ratio: rms_mm(&m.sums) / rms_mm(&raw.sums),
                    lag_ms: m.lag_ms,
                    jitter_ratio: jitter_mm(&m.sums) / jitter_mm(&raw.sums),
                }
            })
            .collect()
    }

    #[test]
    fn ukf_bank_error_relative_to_raw_per_speed() {
        let bank = figures(&bench_ukf_params());
        let single = figures(&UkfParams::single_model());
        // measured 0.455 / 0.562 / 0.630 (0.476 / 0.576 / 0.653 with the same noise in every
        // direction, `UkfMode::cross_track_ratio` 1, which these limits refuse); the
        // single-model filter 0.60 / 0.72 / 0.92
        let limits = [0.47, 0.57, 0.645];
        let frame_ms = 1000.0 / 90.0;
        for (i, (b, s)) in bank.iter().zip(&single).enumerate() {
            assert!(b.ratio <= limits[i], "speed {i}: rms/raw {:.3}", b.ratio);
            assert!(
                b.ratio < s.ratio - 0.1,
                "speed {i}: bank {:.3} vs single {:.3}",
                b.ratio,
                s.ratio
            );
            assert!(b.lag_ms.abs() <= frame_ms, "speed {i}: lag {}", b.lag_ms);
            assert!(
                b.jitter_ratio <= 0.2,
                "speed {i}: jitter/raw {:.3}",
                b.jitter_ratio
            );
        }
    }

    #[test]
    fn ukf_is_at_the_fixed_linear_filter_bound() {
        let rows =
            causal_linear_bounds(&FilterBenchConfig::default(), &bench_ukf_params()).unwrap();
        assert_eq!(rows.len(), 3);
        for r in &rows {
            // the phase-scheduled oracle knows more than any causal filter can
            assert!(r.phase_scheduled_ratio < r.rest_or_moving_ratio, "{r:?}");
            assert!(r.ukf_ratio > r.phase_scheduled_ratio, "{r:?}");
            // within 10 % of the best fixed linear filter told exactly when the hand moves
            // (measured 4 % and 4 % above it at slow and medium, 3 % below at fast, where the
            // cross-track shaping, which is not linear, gets under it)
            assert!(r.ukf_ratio <= r.rest_or_moving_ratio * 1.10, "{r:?}");
        }
        // At fast speed even that oracle cannot halve the raw error.
        assert!(rows[2].rest_or_moving_ratio > 0.6, "{:?}", rows[2]);
    }

    fn old_headset_params() -> HeadMotionParams {
        HeadMotionParams {
            r2_threshold: 0.25,
            detrend: false,
            max_gain: f64::INFINITY,
            ..HeadMotionParams::headset_velocity()
        }
    }

    #[test]
    fn headset_head_motion_test_catches_more_and_discards_less() {
        let cfg = FilterBenchConfig::default();
        let seed = cfg.seed ^ 0x5A5A; // the bench's headset stream
        let new = head_motion_rates(&cfg, &HeadMotionParams::headset_velocity(), seed).unwrap();
        let old = head_motion_rates(&cfg, &old_headset_params(), seed).unwrap();
        assert_eq!(new.reference, "headset_velocity");
        // measured: 134 of 136 (the plain centred regression: 127)
        assert!(new.episodes >= cfg.head_motion_min_episodes);
        assert!(
            new.caught as f64 >= 0.95 * new.episodes as f64,
            "caught {}/{}",
            new.caught,
            new.episodes
        );
        assert!(new.caught > old.caught);
        assert!(new.false_flag_rate <= 0.02, "{}", new.false_flag_rate);
        let (nc, oc) = (
            new.control_flag_rate.unwrap(),
            old.control_flag_rate.unwrap(),
        );
        // measured 7.0 % (plain: 12.2 %) of uncoupled head-motion samples flagged
        assert!(nc <= 0.12 && nc < 0.7 * oc, "control {nc} vs {oc}");
        assert!(new.control_samples.unwrap_or(0) > 500);
        // the paper's set-up is unchanged: every episode, no still-head flag
        let paper =
            head_motion_rates(&cfg, &HeadMotionParams::hand_velocity(), cfg.seed ^ 0xA5A5).unwrap();
        assert_eq!(paper.caught, paper.episodes);
        assert!(paper.false_flag_rate <= 0.02);
        assert!(paper.control_flag_rate.is_none());
        assert_eq!(
            HeadMotionParams::hand_velocity().reference,
            HeadMotionReference::HandVelocity
        );
    }

    #[test]
    fn headset_compensation_lowers_what_the_arm_sees_at_a_bounded_price() {
        let cfg = FilterBenchConfig::default();
        let r = head_motion_rates(
            &cfg,
            &HeadMotionParams::headset_velocity(),
            cfg.seed ^ 0x5A5A,
        )
        .unwrap();
        let (with, without) = (
            r.pipeline_rms_mm.unwrap(),
            r.pipeline_rms_mm_without_test.unwrap(),
        );
        // measured 13.9 mm with the compensation, 23.3 mm without
        assert!(with < 0.65 * without, "{with} vs {without}");
        // the control stream (nothing to compensate): measured 5.7 mm with the test (its
        // wrongly flagged windows), 0.39 mm without
        let (cw, cwo) = (
            r.control_pipeline_rms_mm.unwrap(),
            r.control_pipeline_rms_mm_without_test.unwrap(),
        );
        assert!(cwo < 1.0 && cw < 7.0, "{cw} {cwo}");
        // the head following the hand's strokes (at a third of its speed) is not head
        // motion in the joints: measured 0 % flagged, 0.451 mm with and without the test
        let e = r.eye_hand_flag_rate.unwrap();
        let (ew, ewo) = (
            r.eye_hand_pipeline_rms_mm.unwrap(),
            r.eye_hand_pipeline_rms_mm_without_test.unwrap(),
        );
        assert!(e <= 0.01 && ew <= 1.1 * ewo, "{e} {ew} {ewo}");
        // the paper's set-up reports no pipeline figure (its tracker frame is the head's)
        let paper =
            head_motion_rates(&cfg, &HeadMotionParams::hand_velocity(), cfg.seed ^ 0xA5A5).unwrap();
        assert!(paper.pipeline_rms_mm.is_none());
    }

    #[test]
    fn headset_head_motion_test_catches_95_percent_on_held_out_seeds() {
        // 555 episodes on seeds the bench does not report
        let cfg = FilterBenchConfig::default();
        let p = HeadMotionParams::headset_velocity();
        let (mut caught, mut episodes, mut still) = (0, 0, 0.0f64);
        let (mut cn, mut cf) = (0usize, 0.0);
        let mut still_hand = (0usize, 0usize);
        for seed in 77..=80 {
            let (r, traces) = head_motion_run(&cfg, &p, seed, 1.0).unwrap();
            let (c, _) = head_motion_run(&cfg, &p, seed ^ 0xC0C0_C0C0, 0.0).unwrap();
            caught += r.caught;
            episodes += r.episodes;
            still = still.max(r.false_flag_rate);
            cn += c.episode_samples;
            cf += c.episode_samples_flagged * c.episode_samples as f64;
            for e in traces.iter().filter(|e| e.mean_hand_speed < 0.005) {
                still_hand.0 += usize::from(e.flagged);
                still_hand.1 += 1;
            }
        }
        // measured 547/555; with the hand still 162/163 (the miss: a slow, weakly coupled
        // head move whose velocity is nearly linear over the short window, so the detrended
        // fit sees little of it); 8.7 % of the control flagged
        let rate = caught as f64 / episodes as f64;
        assert!(rate >= 0.95, "caught {caught}/{episodes}");
        assert!(
            still_hand.0 as f64 >= 0.98 * still_hand.1 as f64,
            "still hand: {still_hand:?}"
        );
        assert!(still <= 0.02);
        assert!(cf / cn as f64 <= 0.10, "control {}", cf / cn as f64);
    }

    #[test]
    fn headset_long_window_catches_the_slow_head_moves_at_a_measured_price() {
        // the bench's stream: the default misses two slow head moves during hand strokes
        let cfg = FilterBenchConfig::default();
        let seed = cfg.seed ^ 0x5A5A;
        let long = HeadMotionParams::headset_velocity_with_long_window();
        let base = head_motion_rates(&cfg, &HeadMotionParams::headset_velocity(), seed).unwrap();
        let with = head_motion_rates(&cfg, &long, seed).unwrap();
        // measured 134/136 -> 135/136, no still-head flag, 8.9 % of the control flagged
        // (default 7.0 %)
        assert!(with.caught > base.caught, "{base:?} {with:?}");
        assert!(with.false_flag_rate <= 0.02);
        assert!(with.control_flag_rate.unwrap() <= 0.12, "{with:?}");
        // held out (seeds 77-80): measured 551/555 (default 547), 10.2 % of the control
        // flagged (default 8.7 %)
        let (mut caught, mut episodes, mut still) = (0, 0, 0.0f64);
        let (mut cn, mut cf) = (0usize, 0.0);
        for seed in 77..=80 {
            let (r, _) = head_motion_run(&cfg, &long, seed, 1.0).unwrap();
            let (c, _) = head_motion_run(&cfg, &long, seed ^ 0xC0C0_C0C0, 0.0).unwrap();
            caught += r.caught;
            episodes += r.episodes;
            still = still.max(r.false_flag_rate);
            cn += c.episode_samples;
            cf += c.episode_samples_flagged * c.episode_samples as f64;
        }
        assert!(
            caught as f64 >= 0.98 * episodes as f64,
            "{caught}/{episodes}"
        );
        assert!(still <= 0.02);
        assert!(cf / cn as f64 <= 0.12, "control {}", cf / cn as f64);
        // without the projection off the hand's direction the long window catches less
        // (measured 134/136)
        let no_orth = HeadMotionParams {
            long_orth_min_hand_speed: 0.0,
            ..long
        };
        let r = head_motion_rates(&cfg, &no_orth, seed).unwrap();
        assert!(r.caught < with.caught, "{r:?}");
    }
}

#[cfg(test)]
mod breakdown {
    use super::*;

    /// Where the UKF's error lies, along and across the path, by stroke tenth (or, with
    /// `BYSHAPE=1`, lines and arcs, middle and ends): `RHO=1 cargo test --release -p
    /// farhand-perception ukf_error_breakdown -- --ignored --nocapture` (`RHO` overrides the
    /// moving modes' cross-track ratio).
    #[test]
    #[ignore]
    fn ukf_error_breakdown() {
        let mut p = bench_ukf_params();
        if let Ok(rho) = std::env::var("RHO") {
            for m in p.modes.iter_mut().skip(1) {
                m.cross_track_ratio = rho.parse().unwrap();
            }
        }
        let cfg = FilterBenchConfig::default();
        for (tr, d) in make_streams(&cfg) {
            let raw = run_candidate(&Candidate::Raw, &d).unwrap();
            let out = run_candidate(&Candidate::Ukf(p.clone()), &d).unwrap();
            // buckets: 0 rest<0.5s, 1 rest settled, 2.. moving deciles; along/cross
            let mut e = [[0.0f64; 4]; 12];
            let mut n = [0usize; 12];
            let mut total = [0.0f64; 2];
            for (k, m) in d.iter().enumerate() {
                if m.corrupt {
                    continue;
                }
                let (tp, _) = tr.eval(m.t);
                let (seg, rest, since) = tr.phase(m.t);
                let s = &tr.segs[seg];
                let b = if rest {
                    if since < 0.5 { 0 } else { 1 }
                } else if std::env::var("BYSHAPE").is_ok() {
                    let mid = (since / (s.t1 - s.t0) - 0.5).abs() < 0.3;
                    match (s.shape, mid) {
                        (Shape::Line(..), true) => 2,
                        (Shape::Line(..), false) => 3,
                        (_, true) => 4,
                        (_, false) => 5,
                    }
                } else {
                    2 + ((since / (s.t1 - s.t0)) * 10.0).floor().clamp(0.0, 9.0) as usize
                };
                let (ta, _) = tr.eval(m.t + 1e-4);
                let dv = ta - tp;
                let u = if dv.norm() > 1e-9 {
                    dv / dv.norm()
                } else {
                    Vector3::x()
                };
                for (w, o) in [(0, &out), (2, &raw)] {
                    let err = o[k].0 - tp;
                    let along = err.dot(&u);
                    e[b][w] += along * along;
                    e[b][w + 1] += err.norm_squared() - along * along;
                }
                total[0] += (out[k].0 - tp).norm_squared();
                total[1] += (raw[k].0 - tp).norm_squared();
                n[b] += 1;
            }
            println!("overall ratio {:.3}", (total[0] / total[1]).sqrt());
            // what the moving samples would have to reach for 0.5 overall, with the rest as it is
            let sum = |w: usize, moving: bool| -> f64 {
                (0..12)
                    .filter(|b| (*b >= 2) == moving)
                    .map(|b| e[b][w] + e[b][w + 1])
                    .sum()
            };
            let (ukf_rest, raw_move) = (sum(0, false), sum(2, true));
            println!(
                "moving ratio {:.3}; for 0.5 overall the moving samples need {:.3}",
                (sum(0, true) / raw_move).sqrt(),
                ((0.25 * total[1] - ukf_rest) / raw_move).sqrt()
            );
            for b in 0..12 {
                if n[b] == 0 {
                    continue;
                }
                println!(
                    "bucket {b:2} n {:5} share of ukf err2 {:.3} | along rms {:.3} mm (raw {:.3}) cross rms {:.3} mm (raw {:.3})",
                    n[b],
                    (e[b][0] + e[b][1]) / total[0],
                    (e[b][0] / n[b] as f64).sqrt() * 1e3,
                    (e[b][2] / n[b] as f64).sqrt() * 1e3,
                    (e[b][1] / n[b] as f64).sqrt() * 1e3,
                    (e[b][3] / n[b] as f64).sqrt() * 1e3,
                );
            }
        }
    }
}
