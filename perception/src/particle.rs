//! The improved particle filter for palm orientation (eq 31-37).
//!
//! Each particle is a unit quaternion (eq 32). Between evidence periods the particles are
//! propagated by the angular velocity with eq 34 (body-frame rate, first order, then
//! renormalised); the process noise is a small random rotation applied when resampling
//! (roughening). Over each period
//! `Delta T_s` every particle accumulates a discrepancy `D_s^i` (eq 36); at the end of the
//! period the weights are eq 37, `w ∝ exp(-(D - min D)^2 / (2 sigma(D)^2))`, and the
//! particles are resampled (systematic resampling).
//!
//! Two kinds of evidence feed `D_s^i`:
//! - the paper's position term (eq 35-36): with a palm-IMU specific force `A_b` (body
//!   frame), each particle dead-reckons a position with its own rotation,
//!   `dv = (C_i A_b + g) dt`, starting each period from the Kalman estimate; the squared
//!   distance to the Kalman position is accumulated (scaled by `position_std_m`);
//! - the tracker's measured orientation (WebXR gives the palm joint's pose but no IMU): the
//!   squared angle between particle and measurement (scaled by `measurement_std_rad`).
//!
//! Without a rate input the angular velocity is estimated from the innovation between the
//! filter's estimate and the measured orientation (an alpha-beta step on the sphere, gain
//! `omega_gain`). Initialisation uses the factored-quaternion conversion of eq 31 from
//! the measured Euler angles; when the hand is slow (|omega| below `slow_speed_rad_s`) and
//! the estimate stays more than `reinit_angle_rad` away from the measurement for 0.25 s,
//! the cloud is re-initialised the same way (the paper: FQA is right for slow
//! motion).
//!
//! ```text
//!  omega (gyro | innovation) --eq 34--> particles q_i --+--> D_i += angle(q_i, z)^2/sm^2
//!                                                       +--> D_i += |p_i - p_kf|^2/sp^2 (eq 35-36)
//!  every Delta T_s: w_i (eq 37) -> systematic resampling;   estimate = sign-aligned mean
//! ```

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::error::{PerceptionError, Result, check_positive, check_range, param};
use crate::quat;
use crate::rng::SeededRng;

/// How long (s) the estimate must stay far from a slow hand's measurement before the
/// cloud is re-initialised from it (longer than any tracker glitch).
const REINIT_AFTER_S: f64 = 0.25;

/// Largest particle count accepted.
pub const PARTICLE_MAX: usize = 100_000;

/// Unit quaternion from roll, pitch, yaw (rad) written out as in eq 31
/// (`q = q_z(yaw) q_y(pitch) q_x(roll)`), the factored-quaternion initialisation.
pub fn quaternion_from_euler(roll: f64, pitch: f64, yaw: f64) -> UnitQuaternion<f64> {
    let (sr, cr) = (roll * 0.5).sin_cos();
    let (sp, cp) = (pitch * 0.5).sin_cos();
    let (sy, cy) = (yaw * 0.5).sin_cos();
    let q0 = cr * cp * cy + sr * sp * sy;
    let q1 = sr * cp * cy - cr * sp * sy;
    let q2 = cr * sp * cy + sr * cp * sy;
    let q3 = cr * cp * sy - sr * sp * cy;
    quat::normalize_or_identity(Quaternion::new(q0, q1, q2, q3))
}

/// Eq 34: first-order propagation of `q` by the body-frame rate `w` over `dt`, renormalised.
pub fn propagate_quaternion(
    q: &UnitQuaternion<f64>,
    w: &Vector3<f64>,
    dt: f64,
) -> UnitQuaternion<f64> {
    let (q0, q1, q2, q3) = (q.w, q.i, q.j, q.k);
    let (wx, wy, wz) = (w.x * dt * 0.5, w.y * dt * 0.5, w.z * dt * 0.5);
    let n0 = q0 - wx * q1 - wy * q2 - wz * q3;
    let n1 = wx * q0 + q1 + wz * q2 - wy * q3;
    let n2 = wy * q0 - wz * q1 + q2 + wx * q3;
    let n3 = wz * q0 + wy * q1 - wx * q2 + q3;
    quat::normalize_or_identity(Quaternion::new(n0, n1, n2, n3))
}

/// The frame the rate gain is stated for (s): 90 Hz.
const NOMINAL_FRAME_S: f64 = 1.0 / 90.0;
/// Fastest turning rate the filter estimates (rad/s): well over a hand's (about 20).
const MAX_OMEGA_RAD_S: f64 = 30.0;

/// Parameters of [`ParticleFilter`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ParticleParams {
    /// Number of particles N (eq 33).
    pub particles: usize,
    /// Seed of the filter's random generator.
    pub seed: u64,
    /// Process noise: random-walk rotation std per sqrt(second) (rad/sqrt(s)).
    pub process_std: f64,
    /// Measured-orientation noise std (rad), scales the orientation evidence.
    pub measurement_std_rad: f64,
    /// Dead-reckoning tolerance (m), scales the position evidence of eq 36.
    pub position_std_m: f64,
    /// Evidence period Delta T_s (s); weights (eq 37) and resampling happen once per period.
    pub period_s: f64,
    /// Spread of the initial cloud around the factored-quaternion estimate (rad).
    pub init_spread_rad: f64,
    /// Gain (per 1/90 s frame) of the angular-velocity estimate from the innovation, used when no rate
    /// is supplied: `omega += log(predicted^-1 z) * min(omega_gain * min(dt / frame, 1), 1/dt)`
    /// with a nominal frame of 1/90 s, the rate kept within 30 rad/s.
    pub omega_gain: f64,
    /// Below this angular speed (rad/s) the hand counts as slow (FQA re-initialisation).
    pub slow_speed_rad_s: f64,
    /// Re-initialise from FQA when slow and this far (rad) from the measurement.
    pub reinit_angle_rad: f64,
    /// Gravity in the world frame (m/s^2), for eq 35; WebXR spaces are y-up.
    pub gravity: [f64; 3],
}

impl Default for ParticleParams {
    fn default() -> Self {
        Self {
            particles: 500,
            seed: 7,
            process_std: 0.15,
            measurement_std_rad: 0.02,
            position_std_m: 0.002,
            period_s: 0.01,
            init_spread_rad: 0.03,
            omega_gain: 0.5,
            slow_speed_rad_s: 0.3,
            reinit_angle_rad: 0.35,
            gravity: [0.0, -9.81, 0.0],
        }
    }
}

impl ParticleParams {
    /// Validates and builds the filter (it initialises on the first orientation).
    pub fn check(&self) -> Result<ParticleFilter> {
        if self.particles < 2 || self.particles > PARTICLE_MAX {
            return Err(param(
                "particles",
                format!("must be in 2..={PARTICLE_MAX}, got {}", self.particles),
            ));
        }
        check_range("process_std", self.process_std, 0.0, 100.0)?;
        check_positive("measurement_std_rad", self.measurement_std_rad)?;
        check_positive("position_std_m", self.position_std_m)?;
        check_positive("period_s", self.period_s)?;
        check_range("init_spread_rad", self.init_spread_rad, 0.0, 3.2)?;
        check_range("omega_gain", self.omega_gain, 0.0, 1e4)?;
        check_range("slow_speed_rad_s", self.slow_speed_rad_s, 0.0, 1e3)?;
        check_positive("reinit_angle_rad", self.reinit_angle_rad)?;
        if !self.gravity.iter().all(|g| g.is_finite()) {
            return Err(param("gravity", "must be finite"));
        }
        let n = self.particles;
        Ok(ParticleFilter {
            params: self.clone(),
            rng: SeededRng::new(self.seed),
            q: vec![UnitQuaternion::identity(); n],
            d: vec![0.0; n],
            w: vec![1.0 / n as f64; n],
            pos: vec![Vector3::zeros(); n],
            vel: vec![Vector3::zeros(); n],
            scratch: Vec::with_capacity(n),
            estimate: UnitQuaternion::identity(),
            omega: Vector3::zeros(),
            last_t: None,
            period_start: 0.0,
            period_frames: 0,
            far_frames: 0,
            far_since: 0.0,
            period_has_position: false,
            last_kf: None,
            resamples: 0,
            reinits: 0,
        })
    }
}

/// Evidence for one orientation update.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct OrientationInput {
    /// Measured palm orientation (world from palm).
    pub measured: Option<UnitQuaternion<f64>>,
    /// Body-frame angular velocity (rad/s), e.g. a palm gyro; estimated when absent.
    pub angular_velocity: Option<Vector3<f64>>,
    /// Palm-IMU specific force in the body frame (m/s^2) and the Kalman position and
    /// velocity (m, m/s) at this time: the eq 35-36 evidence.
    pub imu: Option<ImuEvidence>,
}

/// Inputs of the paper's position-difference evidence (eq 35-36).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuEvidence {
    /// Specific force measured in the palm frame (m/s^2), as an accelerometer reports it.
    pub body_accel: Vector3<f64>,
    /// Kalman-filter position estimate in the world frame (m).
    pub kf_position: Vector3<f64>,
    /// Kalman-filter velocity estimate in the world frame (m/s).
    pub kf_velocity: Vector3<f64>,
}

/// The orientation particle filter; build it with [`ParticleParams::check`].
#[derive(Debug, Clone)]
pub struct ParticleFilter {
    params: ParticleParams,
    rng: SeededRng,
    q: Vec<UnitQuaternion<f64>>,
    d: Vec<f64>,
    w: Vec<f64>,
    pos: Vec<Vector3<f64>>,
    vel: Vec<Vector3<f64>>,
    scratch: Vec<UnitQuaternion<f64>>,
    estimate: UnitQuaternion<f64>,
    omega: Vector3<f64>,
    last_t: Option<f64>,
    period_start: f64,
    period_frames: u32,
    far_frames: u32,
    far_since: f64,
    period_has_position: bool,
    last_kf: Option<(Vector3<f64>, Vector3<f64>)>,
    resamples: u64,
    reinits: u64,
}

impl ParticleFilter {
    /// Current orientation estimate (unit quaternion).
    pub fn estimate(&self) -> UnitQuaternion<f64> {
        self.estimate
    }

    /// Current body-frame angular-velocity estimate (rad/s).
    pub fn angular_velocity(&self) -> Vector3<f64> {
        self.omega
    }

    /// Whether the filter has been initialised.
    pub fn is_initialized(&self) -> bool {
        self.last_t.is_some()
    }

    /// Number of resampling steps so far.
    pub fn resamples(&self) -> u64 {
        self.resamples
    }

    /// Number of factored-quaternion (re-)initialisations so far.
    pub fn reinitializations(&self) -> u64 {
        self.reinits
    }

    /// The particles (all unit quaternions).
    pub fn particles(&self) -> &[UnitQuaternion<f64>] {
        &self.q
    }

    /// Forgets the state; the next measured orientation re-initialises (FQA).
    pub fn reset(&mut self) {
        self.last_t = None;
    }

    /// Initialises the cloud around `q` via its Euler angles and eq 31.
    pub fn initialize(&mut self, t: f64, q: &UnitQuaternion<f64>) -> Result<()> {
        if !t.is_finite() {
            return Err(PerceptionError::NonFinite { what: "time" });
        }
        if !quat::is_finite(q) {
            return Err(PerceptionError::NonFinite {
                what: "orientation",
            });
        }
        let (roll, pitch, yaw) = q.euler_angles();
        let center = quaternion_from_euler(roll, pitch, yaw);
        let s = self.params.init_spread_rad;
        for qi in self.q.iter_mut() {
            let r = Vector3::new(self.rng.normal(), self.rng.normal(), self.rng.normal()) * s;
            *qi = center * quat::exp(&r);
        }
        let n = self.q.len() as f64;
        self.w.iter_mut().for_each(|w| *w = 1.0 / n);
        self.d.iter_mut().for_each(|d| *d = 0.0);
        self.estimate = center;
        self.omega = Vector3::zeros();
        self.last_t = Some(t);
        self.period_start = t;
        self.period_frames = 0;
        self.far_frames = 0;
        self.period_has_position = false;
        self.reinits += 1;
        Ok(())
    }

    fn weights_from_d(&mut self) {
        let n = self.d.len() as f64;
        let min = self.d.iter().cloned().fold(f64::INFINITY, f64::min);
        let mean = self.d.iter().sum::<f64>() / n;
        let var = self.d.iter().map(|d| (d - mean) * (d - mean)).sum::<f64>() / n;
        if var.is_nan() || var <= 1e-300 || !min.is_finite() {
            self.w.iter_mut().for_each(|w| *w = 1.0 / n);
            return;
        }
        let mut sum = 0.0;
        for (w, d) in self.w.iter_mut().zip(&self.d) {
            let e = d - min;
            *w = (-(e * e) / (2.0 * var)).exp();
            sum += *w;
        }
        if sum.is_nan() || sum <= 0.0 || !sum.is_finite() {
            self.w.iter_mut().for_each(|w| *w = 1.0 / n);
            return;
        }
        self.w.iter_mut().for_each(|w| *w /= sum);
    }

    fn mean(&self) -> UnitQuaternion<f64> {
        // Reference: the heaviest particle, so sign alignment is well defined.
        let mut best = 0;
        for (i, w) in self.w.iter().enumerate() {
            if *w > self.w[best] {
                best = i;
            }
        }
        let r = self.q[best];
        let mut sum = Quaternion::new(0.0, 0.0, 0.0, 0.0);
        for (q, w) in self.q.iter().zip(&self.w) {
            sum += quat::align(q, &r) * *w;
        }
        quat::normalize_or_identity(sum)
    }

    fn resample(&mut self, elapsed: f64) {
        let n = self.q.len();
        self.scratch.clear();
        let step = 1.0 / n as f64;
        let mut u = self.rng.uniform() * step;
        let mut c = self.w[0];
        let mut i = 0;
        // roughening: the process noise accumulated over the period, small-angle form
        let h = 0.5 * self.params.process_std * elapsed.max(0.0).sqrt();
        for _ in 0..n {
            while u > c && i + 1 < n {
                i += 1;
                c += self.w[i];
            }
            let q = self.q[i];
            if h > 0.0 {
                // uniform kernel with the same variance as N(0, h^2): three cheap draws,
                // no logarithm (the kernel shape of a regularised filter is free)
                let a = h * 3f64.sqrt();
                let r = Quaternion::new(
                    1.0,
                    self.rng.range(-a, a),
                    self.rng.range(-a, a),
                    self.rng.range(-a, a),
                );
                self.scratch
                    .push(quat::normalize_or_identity(q.into_inner() * r));
            } else {
                self.scratch.push(q);
            }
            u += step;
        }
        core::mem::swap(&mut self.q, &mut self.scratch);
        self.w.iter_mut().for_each(|w| *w = step);
        self.d.iter_mut().for_each(|d| *d = 0.0);
        self.resamples += 1;
    }

    /// Advances to time `t` with the given evidence and returns the estimate.
    /// Before the first measured orientation the filter stays uninitialised and returns
    /// identity.
    pub fn update(&mut self, t: f64, input: &OrientationInput) -> Result<UnitQuaternion<f64>> {
        if !t.is_finite() {
            return Err(PerceptionError::NonFinite { what: "time" });
        }
        if let Some(q) = &input.measured
            && !quat::is_finite(q)
        {
            return Err(PerceptionError::NonFinite {
                what: "orientation",
            });
        }
        if let Some(w) = &input.angular_velocity
            && !quat::vec_finite(w)
        {
            return Err(PerceptionError::NonFinite {
                what: "angular velocity",
            });
        }
        if let Some(imu) = &input.imu
            && !(quat::vec_finite(&imu.body_accel)
                && quat::vec_finite(&imu.kf_position)
                && quat::vec_finite(&imu.kf_velocity))
        {
            return Err(PerceptionError::NonFinite {
                what: "imu evidence",
            });
        }
        let Some(t0) = self.last_t else {
            if let Some(q) = input.measured {
                self.initialize(t, &q)?;
                self.last_kf = input.imu.map(|i| (i.kf_position, i.kf_velocity));
            }
            return Ok(self.estimate);
        };
        if t < t0 {
            return Err(PerceptionError::TimeWentBackwards { t, last: t0 });
        }
        let dt = t - t0;
        self.last_t = Some(t);

        // Rate for eq 34.
        let omega = input.angular_velocity.unwrap_or(self.omega);
        // Propagate (eq 34). Process noise is applied as roughening at each resampling
        // (a regularised particle filter), which costs a third of the random draws.
        if dt > 0.0 {
            for qi in self.q.iter_mut() {
                *qi = propagate_quaternion(qi, &omega, dt);
            }
        }
        let predicted = propagate_quaternion(&self.estimate, &omega, dt);

        // Evidence (eq 36).
        if let Some(z) = &input.measured {
            let k = 1.0 / (self.params.measurement_std_rad * self.params.measurement_std_rad);
            // angle^2 ~ 8 (1 - |<q, z>|), exact to second order and monotone in the angle
            for (d, q) in self.d.iter_mut().zip(&self.q) {
                let c = q.coords.dot(&z.coords).abs().min(1.0);
                *d += 8.0 * (1.0 - c) * k;
            }
        }
        if let Some(imu) = &input.imu {
            // Each period dead-reckons from the Kalman state at its start (eq 35-36).
            if !self.period_has_position
                && let Some((p, v)) = self.last_kf
            {
                self.pos.iter_mut().for_each(|x| *x = p);
                self.vel.iter_mut().for_each(|x| *x = v);
                self.period_has_position = true;
            }
            if self.period_has_position && dt > 0.0 {
                let g = Vector3::from(self.params.gravity);
                let k = 1.0 / (self.params.position_std_m * self.params.position_std_m);
                for i in 0..self.q.len() {
                    let acc = self.q[i] * imu.body_accel + g; // eq 35
                    self.vel[i] += acc * dt;
                    self.pos[i] += self.vel[i] * dt;
                    self.d[i] += (self.pos[i] - imu.kf_position).norm_squared() * k;
                }
            }
            self.last_kf = Some((imu.kf_position, imu.kf_velocity));
        } else {
            self.last_kf = None;
        }
        self.period_frames += 1;
        self.weights_from_d();
        let est = self.mean();

        // Rate from the innovation when no gyro is given (alpha-beta step on the sphere).
        if let (None, Some(z)) = (input.angular_velocity, &input.measured)
            && dt > 0.0
        {
            // The gain is per nominal frame: samples much closer together than a frame
            // (a burst 1 us apart) each add as much less, or a residual that persists over
            // many of them would wind the rate up without bound (hundreds of rad/s).
            let r = quat::rotvec_between(&predicted, z);
            let per_sample = self.params.omega_gain * (dt / NOMINAL_FRAME_S).min(1.0);
            self.omega += r * per_sample.min(1.0 / dt);
            let w = self.omega.norm();
            if w > MAX_OMEGA_RAD_S {
                self.omega *= MAX_OMEGA_RAD_S / w;
            }
        }
        self.estimate = est;

        // FQA re-initialisation when slow and far from the measurement.
        if let Some(z) = input.measured {
            if self.omega.norm() < self.params.slow_speed_rad_s
                && quat::angle_between(&est, &z) > self.params.reinit_angle_rad
            {
                if self.far_frames == 0 {
                    self.far_since = t;
                }
                self.far_frames += 1;
            } else {
                self.far_frames = 0;
            }
            if t - self.far_since > REINIT_AFTER_S && self.far_frames > 2 {
                self.initialize(t, &z)?;
                return Ok(self.estimate);
            }
        }

        if t - self.period_start >= self.params.period_s {
            self.resample(t - self.period_start);
            self.period_start = t;
            self.period_frames = 0;
            self.period_has_position = false;
        }
        Ok(self.estimate)
    }
}
