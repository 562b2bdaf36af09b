//! The paper's 9-state unscented Kalman filter for palm position (eq 7-30).
//!
//! State, as in eq 12: `[p_x, v_x, a_x, p_y, v_y, a_y, p_z, v_z, a_z]` in the world frame
//! (metres, m/s, m/s^2). The transition is eq 9/11 per axis, `p += v dt + a dt^2/2`,
//! `v += a dt`, `a` a random walk driven by white jerk. The paper's `M_H2W` rotation and
//! gravity input `Gamma` (eq 10, 14, 15) convert a palm-IMU acceleration into the world
//! frame; here the acceleration is a state estimated in the world frame directly (WebXR
//! gives no palm IMU), so `M = I` and `Gamma = 0`. The filter still runs the full unscented
//! transform (eq 19-30), so a nonlinear measurement model can be plugged in unchanged.
//!
//! ```text
//!  (x, P) --sigma points (eq 19-20, Cholesky of (n+lambda)P)--> chi_i
//!     chi_i --f (eq 21)--> (x-, P- = sum wc.. + Q(dt))        predict(t)
//!     redraw sigma points from (x-, P-)
//!     y_i = h(chi_i) (eq 22) --> y-, Pyy + R, Pxy (eq 24-28)
//!     gate: d^2 = e' Pyy^-1 e  > chi2 gate ?  -> reject (jump)
//!     K = Pxy Pyy^-1 (eq 29);  x += K e;  P -= K Pyy K' (eq 30);  P <- (P + P')/2
//! ```
//!
//! The process noise is the continuous white-jerk model (`Q_continuous_white_noise(3, dt, q)`
//! in filterpy), so it scales correctly with variable time steps. Every covariance is
//! symmetrised after each step and its Cholesky factor is guarded: on failure, jitter of
//! growing size is added to the diagonal; if that fails too, the covariance is reset to its
//! diagonal (counted in [`Ukf::cholesky_repairs`]).
//!
//! Jumps: an innovation beyond the chi-square gate (and at least `gate_min_distance_m`
//! long) is rejected. A track younger than three updates that disagrees with the next
//! sample restarts on it instead (it was probably started on a glitch), and a measurement
//! after a gap longer than `reinit_gap_s` re-initialises the filter.
//!
//! Adaptivity (`maneuver_gain`, an innovation-driven adaptive process noise): the jerk
//! density is scaled up by the recent excess of the normalised innovation, with a fast
//! attack and a slow release, so the filter follows fast moves closely and smooths hard
//! once the hand has been still for a moment.

use nalgebra::{Cholesky, SMatrix, SVector, Vector3};

use crate::error::{PerceptionError, Result, check_positive, check_range, param};

/// State dimension (eq 12).
pub const UKF_STATE_DIM: usize = 9;
const N: usize = UKF_STATE_DIM;
const NSIG: usize = 2 * N + 1;

type State = SVector<f64, N>;
type Cov = SMatrix<f64, N, N>;
type Mat3 = SMatrix<f64, 3, 3>;

/// Parameters of [`Ukf`]. Start from [`UkfParams::default`] and call [`UkfParams::check`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct UkfParams {
    /// Sigma-point spread alpha (eq 20), in (0, 1].
    pub alpha: f64,
    /// beta (eq 27); 2 is optimal for Gaussian priors.
    pub beta: f64,
    /// kappa (eq 20); `n + kappa` must be > 0.
    pub kappa: f64,
    /// Position measurement noise, standard deviation per axis (m).
    pub measurement_std_m: f64,
    /// Velocity measurement noise for [`Ukf::update_velocity`] (m/s).
    pub velocity_measurement_std: f64,
    /// Spectral density of the white jerk driving the acceleration (m^2/s^5).
    pub jerk_density: f64,
    /// Initial velocity standard deviation (m/s).
    pub initial_velocity_std: f64,
    /// Initial acceleration standard deviation (m/s^2).
    pub initial_acceleration_std: f64,
    /// Innovation gate: a measurement whose squared Mahalanobis distance exceeds this is
    /// rejected as a jump (chi-square with 3 dof; 16.27 = 99.9 %). `None` disables the gate.
    pub gate_chi2: Option<f64>,
    /// A measurement is only rejected if its innovation is also at least this long (m):
    /// an over-confident covariance must not make the filter refuse real motion.
    pub gate_min_distance_m: f64,
    /// Adaptive process noise: the jerk density is multiplied by `1 + maneuver_gain * m`,
    /// where `m` is the excess of the normalised innovation over `maneuver_threshold`,
    /// taken at once when it rises and released with `maneuver_tau_s` (0 = off).
    pub maneuver_gain: f64,
    /// Normalised innovation per degree of freedom below which nothing counts as a
    /// manoeuvre (its mean is 1 under the model, so noise alone rarely exceeds 3).
    pub maneuver_threshold: f64,
    /// Release time constant (s) of the manoeuvre level used by `maneuver_gain`.
    pub maneuver_tau_s: f64,
    /// Zero-velocity update: while no manoeuvre is detected and the estimated speed is
    /// below this (m/s), a pseudo-measurement `v = 0` is fused after each position update,
    /// so a still hand is averaged like a constant and the velocity and acceleration
    /// states stop adding noise (0 = off).
    pub zupt_speed_m_s: f64,
    /// Standard deviation of the zero-velocity pseudo-measurement (m/s).
    pub zupt_velocity_std: f64,
    /// A measurement arriving after a gap longer than this (s) re-initialises the filter at
    /// the measurement instead of extrapolating a constant-acceleration model across the
    /// gap (which runs away within a few hundred milliseconds). Plain `predict` calls over
    /// a longer gap are refused with an error.
    pub reinit_gap_s: f64,
}

impl Default for UkfParams {
    fn default() -> Self {
        Self {
            alpha: 1.0,
            beta: 2.0,
            kappa: 0.0,
            measurement_std_m: 0.0004,
            velocity_measurement_std: 0.02,
            jerk_density: 0.01,
            initial_velocity_std: 0.5,
            initial_acceleration_std: 5.0,
            gate_chi2: Some(25.0),
            gate_min_distance_m: 0.01,
            maneuver_gain: 1000.0,
            maneuver_threshold: 4.0,
            maneuver_tau_s: 0.1,
            zupt_speed_m_s: 0.01,
            zupt_velocity_std: 0.0002,
            reinit_gap_s: 0.1,
        }
    }
}

impl UkfParams {
    /// Validates the parameters and builds an uninitialised filter (it initialises on the
    /// first measurement, eq 17-18).
    pub fn check(&self) -> Result<Ukf> {
        check_range("alpha", self.alpha, 1e-4, 1.0)?;
        check_range("beta", self.beta, 0.0, 10.0)?;
        if !self.kappa.is_finite() || N as f64 + self.kappa <= 0.0 {
            return Err(param("kappa", format!("n + kappa must be > 0 (n = {N})")));
        }
        check_positive("measurement_std_m", self.measurement_std_m)?;
        check_positive("velocity_measurement_std", self.velocity_measurement_std)?;
        check_positive("jerk_density", self.jerk_density)?;
        check_positive("initial_velocity_std", self.initial_velocity_std)?;
        check_positive("initial_acceleration_std", self.initial_acceleration_std)?;
        if let Some(g) = self.gate_chi2 {
            check_positive("gate_chi2", g)?;
        }
        check_range("gate_min_distance_m", self.gate_min_distance_m, 0.0, 10.0)?;
        check_range("maneuver_gain", self.maneuver_gain, 0.0, 1e12)?;
        check_range("maneuver_threshold", self.maneuver_threshold, 0.0, 1e6)?;
        check_positive("maneuver_tau_s", self.maneuver_tau_s)?;
        check_positive("reinit_gap_s", self.reinit_gap_s)?;
        check_range("zupt_speed_m_s", self.zupt_speed_m_s, 0.0, 10.0)?;
        check_positive("zupt_velocity_std", self.zupt_velocity_std)?;
        let n = N as f64;
        let lambda = self.alpha * self.alpha * (n + self.kappa) - n;
        let wm0 = lambda / (n + lambda);
        let wc0 = wm0 + (1.0 - self.alpha * self.alpha + self.beta);
        let wi = 1.0 / (2.0 * (n + lambda));
        Ok(Ukf {
            params: self.clone(),
            lambda,
            wm0,
            wc0,
            wi,
            x: State::zeros(),
            p: Cov::identity(),
            last_t: None,
            cholesky_repairs: 0,
            maneuver: 0.0,
            zupt_active: false,
            updates_since_init: 0,
        })
    }
}

/// Outcome of one measurement update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UkfUpdate {
    /// Whether the measurement was used (false: rejected by the innovation gate).
    pub accepted: bool,
    /// Squared Mahalanobis distance of the innovation (0 for the initialising sample).
    pub mahalanobis2: f64,
    /// The filter was (re-)initialised at this measurement (first sample or a long gap).
    pub reinitialized: bool,
}

/// The unscented Kalman filter; build it with [`UkfParams::check`].
#[derive(Debug, Clone)]
pub struct Ukf {
    params: UkfParams,
    lambda: f64,
    wm0: f64,
    wc0: f64,
    wi: f64,
    x: State,
    p: Cov,
    last_t: Option<f64>,
    cholesky_repairs: u64,
    maneuver: f64,
    zupt_active: bool,
    updates_since_init: u32,
}

/// Updates after (re-)initialisation during which a gated sample restarts the track.
const YOUNG_TRACK_UPDATES: u32 = 3;

/// Symmetrises in place.
fn symmetrize(p: &mut Cov) {
    let t = p.transpose();
    *p = (*p + t) * 0.5;
}

/// Lower Cholesky factor of a symmetric matrix, with jitter and a diagonal fallback.
/// Returns the factor and whether a repair was needed.
fn guarded_cholesky(p: &mut Cov) -> (Cov, bool) {
    symmetrize(p);
    if let Some(c) = Cholesky::new(*p) {
        return (c.l(), false);
    }
    let scale = (p.trace().abs() / N as f64).max(1e-18);
    let mut jitter = scale * 1e-10;
    for _ in 0..12 {
        let q = *p + Cov::identity() * jitter;
        if let Some(c) = Cholesky::new(q) {
            *p = q;
            return (c.l(), true);
        }
        jitter *= 10.0;
    }
    // Last resort: keep only the (absolute) diagonal.
    let mut d = Cov::zeros();
    for i in 0..N {
        let v = p[(i, i)].abs();
        d[(i, i)] = if v.is_finite() && v > 0.0 { v } else { scale };
    }
    *p = d;
    let l = Cholesky::new(d)
        .map(|c| c.l())
        .unwrap_or_else(Cov::identity);
    (l, true)
}

fn transition(x: &State, dt: f64) -> State {
    let mut y = *x;
    for axis in 0..3 {
        let i = axis * 3;
        let (p, v, a) = (x[i], x[i + 1], x[i + 2]);
        y[i] = p + v * dt + 0.5 * a * dt * dt;
        y[i + 1] = v + a * dt;
        y[i + 2] = a;
    }
    y
}

/// Continuous white-jerk process noise per axis, block diagonal.
fn process_noise(dt: f64, q: f64) -> Cov {
    let (d2, d3, d4, d5) = (dt * dt, dt * dt * dt, dt.powi(4), dt.powi(5));
    let b = Mat3::new(
        d5 / 20.0,
        d4 / 8.0,
        d3 / 6.0,
        d4 / 8.0,
        d3 / 3.0,
        d2 / 2.0,
        d3 / 6.0,
        d2 / 2.0,
        dt,
    ) * q;
    let mut out = Cov::zeros();
    for axis in 0..3 {
        out.fixed_view_mut::<3, 3>(axis * 3, axis * 3).copy_from(&b);
    }
    out
}

fn position_of(x: &State) -> Vector3<f64> {
    Vector3::new(x[0], x[3], x[6])
}

fn velocity_of(x: &State) -> Vector3<f64> {
    Vector3::new(x[1], x[4], x[7])
}

impl Ukf {
    /// The parameters this filter was built with.
    pub fn params(&self) -> &UkfParams {
        &self.params
    }

    /// Whether the filter has seen its first measurement.
    pub fn is_initialized(&self) -> bool {
        self.last_t.is_some()
    }

    /// Forgets the state; the next measurement re-initialises it.
    pub fn reset(&mut self) {
        self.last_t = None;
        self.maneuver = 0.0;
    }

    /// Initialises at a position with zero velocity and acceleration (eq 17-18).
    pub fn initialize(&mut self, t: f64, z: &Vector3<f64>) -> Result<()> {
        if !t.is_finite() {
            return Err(PerceptionError::NonFinite { what: "time" });
        }
        if !crate::quat::vec_finite(z) {
            return Err(PerceptionError::NonFinite { what: "position" });
        }
        self.x = State::zeros();
        let r = self.params.measurement_std_m.powi(2);
        let v = self.params.initial_velocity_std.powi(2);
        let a = self.params.initial_acceleration_std.powi(2);
        self.p = Cov::zeros();
        for axis in 0..3 {
            self.x[axis * 3] = z[axis];
            self.p[(axis * 3, axis * 3)] = r;
            self.p[(axis * 3 + 1, axis * 3 + 1)] = v;
            self.p[(axis * 3 + 2, axis * 3 + 2)] = a;
        }
        self.last_t = Some(t);
        self.maneuver = 0.0;
        self.updates_since_init = 0;
        Ok(())
    }

    /// State mean (eq 12 ordering).
    pub fn state(&self) -> [f64; N] {
        self.x.into()
    }

    /// State covariance (row-major 9x9).
    pub fn covariance(&self) -> SMatrix<f64, N, N> {
        self.p
    }

    /// Estimated position (m).
    pub fn position(&self) -> Vector3<f64> {
        position_of(&self.x)
    }

    /// Estimated velocity (m/s).
    pub fn velocity(&self) -> Vector3<f64> {
        velocity_of(&self.x)
    }

    /// Time of the last prediction or update (s).
    pub fn last_time(&self) -> Option<f64> {
        self.last_t
    }

    /// Current manoeuvre level (0 when the innovations look like noise).
    pub fn maneuver_level(&self) -> f64 {
        self.maneuver
    }

    /// Whether the last update applied the zero-velocity pseudo-measurement.
    pub fn zupt_active(&self) -> bool {
        self.zupt_active
    }

    /// How many times a covariance needed jitter or a diagonal reset to stay factorable.
    pub fn cholesky_repairs(&self) -> u64 {
        self.cholesky_repairs
    }

    /// Position extrapolated to time `t` without changing the filter.
    pub fn predict_position_at(&self, t: f64) -> Vector3<f64> {
        match self.last_t {
            Some(t0) if t > t0 => position_of(&transition(&self.x, t - t0)),
            _ => self.position(),
        }
    }

    fn sigma_points(&mut self) -> [State; NSIG] {
        let mut scaled = self.p * (N as f64 + self.lambda);
        let (l, repaired) = guarded_cholesky(&mut scaled);
        if repaired {
            self.cholesky_repairs += 1;
            self.p = scaled / (N as f64 + self.lambda);
        }
        let mut pts = [self.x; NSIG];
        for i in 0..N {
            let col: State = l.column(i).into_owned();
            pts[1 + i] = self.x + col;
            pts[1 + N + i] = self.x - col;
        }
        pts
    }

    fn weights(&self, i: usize) -> (f64, f64) {
        if i == 0 {
            (self.wm0, self.wc0)
        } else {
            (self.wi, self.wi)
        }
    }

    /// Time update to `t` (eq 19-25). A `t` equal to the last time does nothing.
    pub fn predict(&mut self, t: f64) -> Result<()> {
        let Some(t0) = self.last_t else {
            return Ok(());
        };
        if !t.is_finite() {
            return Err(PerceptionError::NonFinite { what: "time" });
        }
        if t < t0 {
            return Err(PerceptionError::TimeWentBackwards { t, last: t0 });
        }
        let dt = t - t0;
        if dt == 0.0 {
            return Ok(());
        }
        if dt > self.params.reinit_gap_s {
            return Err(param(
                "reinit_gap_s",
                format!("gap of {dt} s exceeds reinit_gap_s; re-initialise the filter"),
            ));
        }
        let pts = self.sigma_points();
        let prop: [State; NSIG] = core::array::from_fn(|i| transition(&pts[i], dt));
        let mut mean = State::zeros();
        for (i, s) in prop.iter().enumerate() {
            mean += s * self.weights(i).0;
        }
        let q = self.params.jerk_density * (1.0 + self.params.maneuver_gain * self.maneuver);
        let mut cov = process_noise(dt, q);
        for (i, s) in prop.iter().enumerate() {
            let d = s - mean;
            cov += d * d.transpose() * self.weights(i).1;
        }
        symmetrize(&mut cov);
        self.x = mean;
        self.p = cov;
        self.last_t = Some(t);
        Ok(())
    }

    fn measure(
        &mut self,
        z: &Vector3<f64>,
        r: f64,
        h: fn(&State) -> Vector3<f64>,
        gate: Option<f64>,
    ) -> UkfUpdate {
        let pts = self.sigma_points();
        let ys: [Vector3<f64>; NSIG] = core::array::from_fn(|i| h(&pts[i]));
        let mut y_mean = Vector3::zeros();
        for (i, y) in ys.iter().enumerate() {
            y_mean += y * self.weights(i).0;
        }
        let mut pyy = Mat3::identity() * r;
        let mut pxy = SMatrix::<f64, N, 3>::zeros();
        for i in 0..NSIG {
            let wc = self.weights(i).1;
            let dy = ys[i] - y_mean;
            let dx = pts[i] - self.x;
            pyy += dy * dy.transpose() * wc;
            pxy += dx * dy.transpose() * wc;
        }
        let t = pyy.transpose();
        pyy = (pyy + t) * 0.5;
        let Some(chol) = Cholesky::new(pyy) else {
            self.cholesky_repairs += 1;
            return UkfUpdate {
                accepted: false,
                mahalanobis2: f64::INFINITY,
                reinitialized: false,
            };
        };
        let e = z - y_mean;
        let d2 = e.dot(&chol.solve(&e));
        if let Some(g) = gate
            && (d2.is_nan() || (d2 > g && e.norm() >= self.params.gate_min_distance_m))
        {
            return UkfUpdate {
                accepted: false,
                mahalanobis2: d2,
                reinitialized: false,
            };
        }
        // K = Pxy Pyy^-1, via the factor: K' = Pyy^-1 Pxy'.
        let k = chol.solve(&pxy.transpose()).transpose();
        self.x += k * e;
        self.p -= k * pyy * k.transpose();
        symmetrize(&mut self.p);
        UkfUpdate {
            accepted: true,
            mahalanobis2: d2,
            reinitialized: false,
        }
    }

    /// Predicts to `t` and fuses a position measurement `z` (m). The first call initialises.
    /// A measurement rejected by the gate leaves the predicted state in place.
    pub fn update(&mut self, t: f64, z: &Vector3<f64>) -> Result<UkfUpdate> {
        if !crate::quat::vec_finite(z) {
            return Err(PerceptionError::NonFinite { what: "position" });
        }
        let gap = self.last_t.map(|l| t - l);
        if gap.is_some_and(|g| g < 0.0) {
            return Err(PerceptionError::TimeWentBackwards {
                t,
                last: self.last_t.unwrap_or(t),
            });
        }
        if gap.is_none_or(|g| g > self.params.reinit_gap_s) {
            self.initialize(t, z)?;
            return Ok(UkfUpdate {
                accepted: true,
                mahalanobis2: 0.0,
                reinitialized: true,
            });
        }
        let dt = gap.unwrap_or(0.0);
        self.predict(t)?;
        let r = self.params.measurement_std_m.powi(2);
        let out = self.measure(z, r, position_of, self.params.gate_chi2);
        if !out.accepted && self.updates_since_init < YOUNG_TRACK_UPDATES {
            // A young track disagreeing with the next samples was most likely started on a
            // glitch: restart on the newer sample rather than rejecting the real hand.
            self.initialize(t, z)?;
            return Ok(UkfUpdate {
                accepted: true,
                mahalanobis2: out.mahalanobis2,
                reinitialized: true,
            });
        }
        self.updates_since_init = self.updates_since_init.saturating_add(1);
        if out.accepted && self.params.maneuver_gain > 0.0 && dt > 0.0 {
            // Normalised innovation per dof has mean 1 under the model; the excess over the
            // threshold raises the manoeuvre level at once, which then decays with
            // `maneuver_tau_s` (fast attack, slow release: the filter stays agile until it
            // has settled after a stop).
            let excess = (out.mahalanobis2 / 3.0 - self.params.maneuver_threshold).max(0.0);
            let decayed = self.maneuver * (-dt / self.params.maneuver_tau_s).exp();
            self.maneuver = excess.max(decayed);
        }
        if out.accepted
            && self.params.zupt_speed_m_s > 0.0
            && self.maneuver * self.params.maneuver_gain < 1.0
            && self.velocity().norm() < self.params.zupt_speed_m_s
        {
            let r = self.params.zupt_velocity_std.powi(2);
            self.measure(&Vector3::zeros(), r, velocity_of, None);
            self.zupt_active = true;
        } else {
            self.zupt_active = false;
        }
        Ok(out)
    }

    /// Predicts to `t` and fuses a velocity measurement (m/s), e.g. from a palm IMU while
    /// the head-motion test has discarded the tracker's motion (section IV.C).
    pub fn update_velocity(&mut self, t: f64, v: &Vector3<f64>) -> Result<UkfUpdate> {
        if !crate::quat::vec_finite(v) {
            return Err(PerceptionError::NonFinite { what: "velocity" });
        }
        if self.last_t.is_none_or(|l| t - l > self.params.reinit_gap_s) {
            return Ok(UkfUpdate {
                accepted: false,
                mahalanobis2: 0.0,
                reinitialized: false,
            });
        }
        self.predict(t)?;
        let r = self.params.velocity_measurement_std.powi(2);
        Ok(self.measure(v, r, velocity_of, None))
    }
}
