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
//!     K = Pxy Pyy^-1 (eq 29);  x += K e;  P -= K Pyy K' = W W' (eq 30, W = Pxy L'^-1)
//! ```
//!
//! The process noise is the continuous white-jerk model (`Q_continuous_white_noise(3, dt, q)`
//! in filterpy), so it scales correctly with variable time steps. Every covariance is kept
//! exactly symmetric (accumulated on its lower triangle and mirrored, or summed from terms
//! that are symmetric as rounded) and its Cholesky factor is guarded: on failure, jitter of
//! growing size is added to the diagonal; if that fails too, the covariance is reset to its
//! diagonal (counted in [`Ukf::cholesky_repairs`]). The measurement update uses the
//! factor `Pyy = L L'` of the innovation covariance: `u = L^-1 e` gives the Mahalanobis
//! distance `u'u`, and with `W = Pxy L'^-1` the update is `x += W u`, `P -= W W'` (the
//! same as `K Pyy K'`, since `K = W L^-1`).
//!
//! Jumps: an innovation beyond the chi-square gate (and at least `gate_min_distance_m`
//! long) is rejected. A track younger than three updates that disagrees with the next
//! sample restarts on it instead (it was probably started on a glitch), and a measurement
//! after a gap longer than `reinit_gap_s` re-initialises the filter.
//!
//! Adaptive process noise. How much to trust the constant-acceleration model depends on
//! the moment: a held hand is best averaged over seconds, the middle of a slow stroke over
//! a few hundred milliseconds, the onset of a fast stroke hardly at all. No single jerk
//! density fits (on the bench, the best fixed density per speed still leaves 0.47 / 0.61 /
//! 0.73 of the raw error at slow / medium / fast). The default filter is therefore an
//! interacting-multiple-model (IMM) bank of the paper's UKF (Blom and Bar-Shalom's IMM;
//! [`UkfParams::modes`]): each mode is the same 9-state UKF with its own process noise,
//!
//! ```text
//!   mode 0  constant position (held hand), R = (0.2 mm)^2    -- the tracker's noise at rest
//!   mode 1  white jerk q = 1e-3 m^2/s^5,  R = (0.4 mm)^2      -- the tracker's noise in motion
//!   mode 2  white jerk q = 5 m^2/s^5 (onsets, stops, fast strokes)
//!   mode 3  white jerk q = 1000 m^2/s^5, entered rarely (entry weight 0.01): brisk reaches
//!
//!   mu_i, (x_i, P_i) --mix with pi_ij(dt) = exp(-dt/tau_i) stay, else by entry weight w_j--> (x0_j, P0_j)
//!      --UKF time update per mode (sigma points, eq 19-25)--> (x_j-, P_j-)
//!      --innovation per mode, gate on the best mode--> update per mode (eq 29-30)
//!      --mu_j ~ c_j N(e_j; 0, S_j)--> output: moment-matched mixture (x, P)
//! ```
//!
//! Cross-track shaping. A hand moving along a path changes its speed much more than its
//! direction, so each moving mode's white jerk is shaped by the direction `u` of that mode's
//! velocity: `Q = Q_axis (x) A`, `A = I - s (1 - rho) (I - u u')`, with `rho = 0.1`
//! ([`UkfMode::cross_track_ratio`]) and `s = v^2 / (v^2 + (0.01 m/s)^2)` fading it out as the
//! hand slows (the direction of a hand at rest means nothing). The noise across the path is
//! then averaged over longer than the noise along it. Measured on the bench (RMS error /
//! raw at slow / medium / fast): 0.476 / 0.576 / 0.653 without, 0.455 / 0.562 / 0.630 with;
//! in the unit test, error across straight strokes -8 %, semicircles overall -1 %. Stronger
//! shaping (`rho = 0.001`) gains more on the bench (0.446 / 0.549 / 0.628), whose paths are
//! half straight lines, but follows semicircles 11 % worse, whose centripetal acceleration
//! the cross-track jerk must build: real hands rarely move that straight, so it is not the
//! default. The shaping couples the axes through the estimated direction, so the filter
//! is no longer linear in the measurements (which is how it gets under the per-axis linear
//! bound of `bench::causal_linear_bounds` at fast speed).
//!
//! Only the mixture's mean is formed at each step; its covariance, which nothing in the
//! filter reads, is formed from the modes when [`Ukf::covariance`] is called.
//!
//! The mode probabilities schedule the gain causally, sample by sample: no look-ahead, no
//! added lag. The measurement in the bank is the linear position selection, for which the
//! unscented transform of eq 22-28 is exact; the bank computes those moments directly
//! (`linear_innovation`) rather than drawing a second sigma set per mode. The time update
//! keeps the sigma points, so a nonlinear transition (the paper's `M_H2W`) plugs in.
//!
//! Cost. The default bank does per update four 9x9 Cholesky factorisations, four
//! sigma-point covariance sums (19 points) and four 9x9 mixings. These few small kernels
//! are written here on fixed-size arrays instead of calling nalgebra's `Cholesky` and
//! `gemm`: measured on the project's machine, three 9x9 factorisations took about 0.5 µs
//! with nalgebra and 0.26 µs here, one 19-point covariance sum 0.3-0.5 µs with `gemm`
//! (a full 9x19x9 product where a triangle is needed) and 0.19 µs here. The factorisation
//! reads the lower triangle (as nalgebra's does) and is right-looking on unscaled
//! columns, as in an LDL' factorisation, so that the square roots stay off the chain of
//! dependent operations from one pivot to the next; the covariance sum takes the dot
//! products of the rows of the deviations. Unit tests compare each kernel with the
//! nalgebra formulation. With these kernels, the factored measurement update and the
//! mixture covariance formed only when read, the three-mode bank's update cost about 2 µs
//! instead of about 4 µs, and the four-mode default costs about 2.7 µs
//! (`cargo bench -p farhand-perception --bench filters -- update/ukf`, `farhand bench
//! filter`; the figures vary by a third with the load on the shared machine).
//!
//! The single-model filter ([`UkfParams::single_model`], the one compared with filterpy)
//! keeps the older innovation-driven adaptivity (`maneuver_gain`: the jerk density scaled up
//! by the recent excess of the normalised innovation, fast attack and slow release) and the
//! zero-velocity update.

use nalgebra::{SMatrix, SVector, Vector3};

use crate::error::{PerceptionError, Result, check_positive, check_range, param};

/// State dimension (eq 12).
pub const UKF_STATE_DIM: usize = 9;
/// Largest number of modes in the interacting-multiple-model bank.
pub const UKF_MAX_MODES: usize = 6;
const N: usize = UKF_STATE_DIM;
const NSIG: usize = 2 * N + 1;
const MAXM: usize = UKF_MAX_MODES;

type State = SVector<f64, N>;
type Cov = SMatrix<f64, N, N>;
type Mat3 = SMatrix<f64, 3, 3>;

/// Spread (m/s) the velocity keeps in a [`MotionModel::ConstantPosition`] mode, which pulls
/// it to zero at every step.
pub const HOLD_VELOCITY_STD: f64 = 0.001;
/// Spread (m/s^2) the acceleration keeps in a [`MotionModel::ConstantPosition`] mode.
pub const HOLD_ACCELERATION_STD: f64 = 0.05;

/// Process model of one mode of the bank.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum MotionModel {
    /// Eq 9/11 per axis, the acceleration a random walk driven by white jerk;
    /// `process_density` is the jerk's spectral density (m^2/s^5).
    ConstantAcceleration,
    /// A held hand: the position a slow random walk (`process_density` in m^2/s), velocity
    /// and acceleration pulled to zero at every step (spreads [`HOLD_VELOCITY_STD`],
    /// [`HOLD_ACCELERATION_STD`]).
    ConstantPosition,
}

/// One mode of the interacting-multiple-model bank: the paper's 9-state UKF with its own
/// process noise (and measurement noise).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct UkfMode {
    /// Process model.
    pub model: MotionModel,
    /// Process-noise spectral density (units depend on `model`).
    pub process_density: f64,
    /// Position measurement noise in this mode, per axis (m).
    pub measurement_std_m: f64,
    /// Mean time the hand stays in this mode (s): the mode switches with probability
    /// `1 - exp(-dt / mean_sojourn_s)` per step, to the other modes in proportion to their
    /// `entry_weight`.
    pub mean_sojourn_s: f64,
    /// Relative share of the other modes' switching probability that goes to this mode
    /// (1 for every mode: evenly).
    pub entry_weight: f64,
    /// Share of the white jerk across the direction of motion, as a fraction of the jerk
    /// along it (1: the same in every direction, the paper's model). A hand moving along a
    /// path changes its speed far more than its direction, so below 1 the filter averages
    /// the cross-track noise over longer than the along-track noise. Only for
    /// [`MotionModel::ConstantAcceleration`]; the direction is the mode's velocity, and the
    /// shaping fades out as the speed falls below `cross_track_speed_m_s`.
    pub cross_track_ratio: f64,
    /// Speed (m/s) at which half of the cross-track shaping applies (it goes with
    /// `v^2 / (v^2 + this^2)`): below it the direction of motion is not known well enough.
    pub cross_track_speed_m_s: f64,
}

/// The default bank: a held hand (the tracker's noise at rest, 0.2 mm), smooth motion,
/// and onsets, stops and fast strokes (the tracker's noise in motion, 0.4 mm). Tuned on the
/// filter bench (`bench::run_filter_bench`, `tune_ukf`): jerk densities more than three
/// decades apart let the mode probabilities schedule the gain within a movement. A mode
/// between them (q = 0.1) gains about 0.01 of the raw error at medium speed for a third
/// more cost per update. The fourth mode follows brisk reaches (20 cm in 0.3 s, 1.25 m/s
/// at the peak, 13 m/s^2) that the third takes for jumps: without it the gate held the
/// output back by up to 13 cm; it is entered rarely (entry weight 0.01), so it does not
/// add noise to slow motion (bench RMS slow / medium / fast 0.294 / 0.343 / 0.359 mm
/// without it, 0.297 / 0.342 / 0.358 with it), and a glitch of 2 cm in one frame is still
/// far outside it.
pub fn default_modes() -> Vec<UkfMode> {
    let moving = |process_density: f64, mean_sojourn_s: f64, entry_weight: f64| UkfMode {
        model: MotionModel::ConstantAcceleration,
        process_density,
        measurement_std_m: 0.0004,
        mean_sojourn_s,
        entry_weight,
        cross_track_ratio: 0.1,
        cross_track_speed_m_s: 0.01,
    };
    vec![
        UkfMode {
            model: MotionModel::ConstantPosition,
            process_density: 1e-9,
            measurement_std_m: 0.0002,
            mean_sojourn_s: 3.0,
            entry_weight: 1.0,
            cross_track_ratio: 1.0,
            cross_track_speed_m_s: 0.01,
        },
        moving(1e-3, 1.0, 1.0),
        moving(5.0, 0.3, 1.0),
        moving(1000.0, 0.3, 0.01),
    ]
}

/// Parameters of [`Ukf`]. Start from [`UkfParams::default`] and call [`UkfParams::check`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct UkfParams {
    /// Sigma-point spread alpha (eq 20), in (0, 1].
    pub alpha: f64,
    /// beta (eq 27); 2 is optimal for Gaussian priors.
    pub beta: f64,
    /// kappa (eq 20); `n + kappa` must be > 0.
    pub kappa: f64,
    /// Position measurement noise, standard deviation per axis (m), of the single-model
    /// filter; with a bank it is the initial position spread only.
    pub measurement_std_m: f64,
    /// Velocity measurement noise for [`Ukf::update_velocity`] (m/s).
    pub velocity_measurement_std: f64,
    /// Spectral density of the white jerk driving the acceleration (m^2/s^5), single-model
    /// filter only.
    pub jerk_density: f64,
    /// Initial velocity standard deviation (m/s).
    pub initial_velocity_std: f64,
    /// Initial acceleration standard deviation (m/s^2).
    pub initial_acceleration_std: f64,
    /// Innovation gate: a measurement whose squared Mahalanobis distance exceeds this is
    /// rejected as a jump (chi-square with 3 dof; 16.27 = 99.9 %). `None` disables the gate.
    /// With a bank, the smallest distance over the modes counts.
    pub gate_chi2: Option<f64>,
    /// A measurement is only rejected if its innovation is also at least this long (m):
    /// an over-confident covariance must not make the filter refuse real motion.
    pub gate_min_distance_m: f64,
    /// Adaptive process noise of the single-model filter: the jerk density is multiplied
    /// by `1 + maneuver_gain * m`, where `m` is the excess of the normalised innovation
    /// over `maneuver_threshold`, taken at once when it rises and released with
    /// `maneuver_tau_s` (0 = off). Unused with a bank.
    pub maneuver_gain: f64,
    /// Normalised innovation per degree of freedom below which nothing counts as a
    /// manoeuvre (its mean is 1 under the model, so noise alone rarely exceeds 3).
    pub maneuver_threshold: f64,
    /// Release time constant (s) of the manoeuvre level used by `maneuver_gain`.
    pub maneuver_tau_s: f64,
    /// Zero-velocity update of the single-model filter: while no manoeuvre is detected and
    /// the estimated speed is below this (m/s), a pseudo-measurement `v = 0` is fused after
    /// each position update (0 = off). Unused with a bank (its constant-position mode
    /// plays this part).
    pub zupt_speed_m_s: f64,
    /// Standard deviation of the zero-velocity pseudo-measurement (m/s).
    pub zupt_velocity_std: f64,
    /// A measurement arriving after a gap longer than this (s) re-initialises the filter at
    /// the measurement instead of extrapolating a constant-acceleration model across the
    /// gap (which runs away within a few hundred milliseconds). Plain `predict` calls over
    /// a longer gap are refused with an error.
    pub reinit_gap_s: f64,
    /// Interacting-multiple-model bank (adaptive process noise): one UKF per mode, mixed
    /// at every step by the modes' likelihoods. Empty: the single-model UKF with the
    /// `maneuver_*` and `zupt_*` adaptivity.
    pub modes: Vec<UkfMode>,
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
            modes: default_modes(),
        }
    }
}

impl UkfParams {
    /// The single-model UKF of the paper (no bank), with the innovation-driven adaptive
    /// jerk noise and the zero-velocity update.
    pub fn single_model() -> Self {
        Self {
            modes: Vec::new(),
            ..Self::default()
        }
    }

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
        if self.modes.len() > MAXM {
            return Err(param("modes", format!("at most {MAXM} modes")));
        }
        for m in &self.modes {
            check_range("modes.process_density", m.process_density, 1e-30, 1e9)?;
            check_range("modes.measurement_std_m", m.measurement_std_m, 1e-12, 1.0)?;
            check_range("modes.mean_sojourn_s", m.mean_sojourn_s, 1e-3, 1e6)?;
            check_range("modes.entry_weight", m.entry_weight, 1e-9, 1e9)?;
            check_range("modes.cross_track_ratio", m.cross_track_ratio, 1e-6, 1.0)?;
            check_range(
                "modes.cross_track_speed_m_s",
                m.cross_track_speed_m_s,
                1e-6,
                10.0,
            )?;
        }
        let n = N as f64;
        let lambda = self.alpha * self.alpha * (n + self.kappa) - n;
        let wm0 = lambda / (n + lambda);
        let wc0 = wm0 + (1.0 - self.alpha * self.alpha + self.beta);
        let wi = 1.0 / (2.0 * (n + lambda));
        let m = self.modes.len();
        Ok(Ukf {
            params: self.clone(),
            w: Weights {
                lambda,
                wm0,
                wc0,
                wi,
            },
            x: State::zeros(),
            p: Cov::identity(),
            mixture_pending: false,
            last_t: None,
            cholesky_repairs: 0,
            maneuver: 0.0,
            zupt_active: false,
            updates_since_init: 0,
            young_candidate: None,
            young_restarted: false,
            bank_x: vec![State::zeros(); m],
            bank_p: vec![Cov::identity(); m],
            mix_x: vec![State::zeros(); m],
            mix_p: vec![Cov::identity(); m],
            mu: vec![1.0 / m.max(1) as f64; m],
        })
    }
}

/// Outcome of one measurement update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UkfUpdate {
    /// Whether the measurement was used (false: rejected by the innovation gate).
    pub accepted: bool,
    /// Squared Mahalanobis distance of the innovation (0 for the initialising sample; the
    /// smallest over the modes with a bank).
    pub mahalanobis2: f64,
    /// The filter was (re-)initialised at this measurement (first sample or a long gap).
    pub reinitialized: bool,
}

#[derive(Debug, Clone, Copy)]
struct Weights {
    lambda: f64,
    wm0: f64,
    wc0: f64,
    wi: f64,
}

impl Weights {
    fn of(&self, i: usize) -> (f64, f64) {
        if i == 0 {
            (self.wm0, self.wc0)
        } else {
            (self.wi, self.wi)
        }
    }
}

/// The unscented Kalman filter (a single model or an interacting-multiple-model bank);
/// build it with [`UkfParams::check`].
#[derive(Debug, Clone)]
pub struct Ukf {
    params: UkfParams,
    w: Weights,
    /// Combined state and covariance (the bank's mixture when there is a bank; its
    /// covariance is then only computed when read, see `mixture_pending`).
    x: State,
    p: Cov,
    /// `p` is stale: the covariance is the mixture of the bank's current modes (computed
    /// by [`Ukf::covariance`] on demand; nothing in the filter reads it).
    mixture_pending: bool,
    last_t: Option<f64>,
    cholesky_repairs: u64,
    maneuver: f64,
    zupt_active: bool,
    updates_since_init: u32,
    /// A young track's gated sample (time, position) that the next one may confirm.
    young_candidate: Option<(f64, Vector3<f64>)>,
    /// The track was restarted by a young track's gated sample since it was last initialised
    /// from outside (the first sample, a gap, a caller).
    young_restarted: bool,
    bank_x: Vec<State>,
    bank_p: Vec<Cov>,
    /// Scratch for the mixed initial conditions (kept to avoid work per step).
    mix_x: Vec<State>,
    mix_p: Vec<Cov>,
    mu: Vec<f64>,
}

/// Updates after (re-)initialisation during which gated samples can restart the track.
const YOUNG_TRACK_UPDATES: u32 = 3;

/// Two gated samples of a young track confirm each other (and restart it there) when they lie
/// within this distance (m) plus [`YOUNG_CONFIRM_SPEED_M_S`] times their time apart.
const YOUNG_CONFIRM_M: f64 = 0.02;
/// See [`YOUNG_CONFIRM_M`] (m/s).
const YOUNG_CONFIRM_SPEED_M_S: f64 = 3.0;

/// Symmetrises in place.
fn symmetrize(p: &mut Cov) {
    for j in 1..N {
        for i in 0..j {
            let m = 0.5 * (p[(i, j)] + p[(j, i)]);
            p[(i, j)] = m;
            p[(j, i)] = m;
        }
    }
}

/// Copies the lower triangle onto the upper one: a matrix computed on its lower triangle
/// becomes exactly symmetric.
fn mirror_lower(p: &mut Cov) {
    let a = p.as_mut_slice();
    for c in 1..N {
        for r in 0..c {
            a[c * N + r] = a[r * N + c];
        }
    }
}

/// `scale` times the lower Cholesky factor of a symmetric matrix, reading its lower
/// triangle only; `None` unless the matrix is (numerically) positive definite.
fn cholesky_lower(p: &Cov, scale: f64) -> Option<Cov> {
    // Right-looking, on the unscaled columns (as in an LDL' factorisation): pivot `d_j`,
    // then `A[r][c] -= A[r][j] A[c][j] / d_j` on the trailing lower triangle, and
    // `L[:, j] = A[:, j] / sqrt(d_j)`. The square roots stay off the chain of dependent
    // operations from one pivot to the next, which a textbook Cholesky puts on it.
    let mut a: [[f64; N]; N] = p.data.0;
    let mut l = [[0.0f64; N]; N];
    for j in 0..N {
        let d = a[j][j];
        if !(d > 0.0 && d.is_finite()) {
            return None;
        }
        let inv_d = 1.0 / d;
        let col = a[j];
        for c in j + 1..N {
            let g = col[c] * inv_d;
            for r in c..N {
                a[c][r] -= g * col[r];
            }
        }
        let sd = d.sqrt();
        let f = scale / sd;
        for r in j + 1..N {
            l[j][r] = col[r] * f;
        }
        l[j][j] = sd * scale;
    }
    Some(Cov::from_data(nalgebra::ArrayStorage(l)))
}

/// `scale` times the lower Cholesky factor of a symmetric matrix (its lower triangle is
/// read), with jitter and a diagonal fallback. Returns the factor and whether a repair was
/// needed (`p` then holds the repaired matrix).
fn guarded_cholesky(p: &mut Cov, scale: f64) -> (Cov, bool) {
    if let Some(l) = cholesky_lower(p, scale) {
        return (l, false);
    }
    symmetrize(p);
    let typical = (p.trace().abs() / N as f64).max(1e-18);
    let mut jitter = typical * 1e-10;
    for _ in 0..12 {
        let q = *p + Cov::identity() * jitter;
        if let Some(l) = cholesky_lower(&q, scale) {
            *p = q;
            return (l, true);
        }
        jitter *= 10.0;
    }
    // Last resort: keep only the (absolute) diagonal.
    let mut d = Cov::zeros();
    let mut l = Cov::zeros();
    for i in 0..N {
        let v = p[(i, i)].abs();
        d[(i, i)] = if v.is_finite() && v > 0.0 { v } else { typical };
        l[(i, i)] = d[(i, i)].sqrt() * scale;
    }
    *p = d;
    (l, true)
}

fn transition(model: MotionModel, x: &State, dt: f64) -> State {
    let mut y = *x;
    for axis in 0..3 {
        let i = axis * 3;
        let (p, v, a) = (x[i], x[i + 1], x[i + 2]);
        match model {
            MotionModel::ConstantAcceleration => {
                y[i] = p + v * dt + 0.5 * a * dt * dt;
                y[i + 1] = v + a * dt;
                y[i + 2] = a;
            }
            MotionModel::ConstantPosition => {
                y[i] = p;
                y[i + 1] = 0.0;
                y[i + 2] = 0.0;
            }
        }
    }
    y
}

/// Process noise over `dt` of one axis (the covariance is block diagonal with this block
/// on every axis): the continuous white-jerk model for constant acceleration, a position
/// random walk (with velocity and acceleration held near zero) for constant position.
fn process_noise_block(model: MotionModel, dt: f64, q: f64) -> Mat3 {
    match model {
        MotionModel::ConstantAcceleration => {
            let (d2, d3, d4, d5) = (dt * dt, dt * dt * dt, dt.powi(4), dt.powi(5));
            Mat3::new(
                d5 / 20.0,
                d4 / 8.0,
                d3 / 6.0,
                d4 / 8.0,
                d3 / 3.0,
                d2 / 2.0,
                d3 / 6.0,
                d2 / 2.0,
                dt,
            ) * q
        }
        MotionModel::ConstantPosition => Mat3::from_diagonal(&Vector3::new(
            q * dt,
            HOLD_VELOCITY_STD * HOLD_VELOCITY_STD,
            HOLD_ACCELERATION_STD * HOLD_ACCELERATION_STD,
        )),
    }
}

/// The spatial shape `A` of a mode's process noise (`Q = q (x) A`), or `None` for the
/// identity: `A = I - s (1 - rho) (I - u u')` with `u` the direction of the velocity,
/// `rho` the cross-track ratio and `s = v^2 / (v^2 + v_ref^2)`.
fn cross_track_shape(mode: &UkfMode, x: &State) -> Option<Mat3> {
    if mode.model != MotionModel::ConstantAcceleration || mode.cross_track_ratio >= 1.0 {
        return None;
    }
    let v = velocity_of(x);
    let v2 = v.norm_squared();
    let vref2 = mode.cross_track_speed_m_s * mode.cross_track_speed_m_s;
    if v2 <= 0.0 || !v2.is_finite() {
        return None;
    }
    let s = v2 / (v2 + vref2) * (1.0 - mode.cross_track_ratio);
    let uu = v * v.transpose() / v2;
    Some(Mat3::identity() - (Mat3::identity() - uu) * s)
}

fn position_of(x: &State) -> Vector3<f64> {
    Vector3::new(x[0], x[3], x[6])
}

fn velocity_of(x: &State) -> Vector3<f64> {
    Vector3::new(x[1], x[4], x[7])
}

/// Sigma points of (x, P) (eq 19-20): `x` and `x +- sqrt(n + lambda) L_i` with `L` the
/// Cholesky factor of `P` (the factor of `(n + lambda) P` is `sqrt(n + lambda) L`);
/// repairs P in place if its factor needs it.
fn sigma_points(w: &Weights, x: &State, p: &mut Cov, repairs: &mut u64) -> [State; NSIG] {
    let l = sigma_factor(w, p, repairs);
    let mut pts = [*x; NSIG];
    for i in 0..N {
        let col: State = l.column(i).into();
        pts[1 + i] = x + col;
        pts[1 + N + i] = x - col;
    }
    pts
}

/// `sqrt(n + lambda) L` with `L` the (guarded) Cholesky factor of `P`: column `i` is the
/// offset of sigma points `i` and `n + i` (eq 20).
fn sigma_factor(w: &Weights, p: &mut Cov, repairs: &mut u64) -> Cov {
    let (l, repaired) = guarded_cholesky(p, (N as f64 + w.lambda).sqrt());
    if repaired {
        *repairs += 1;
    }
    l
}

/// Process noise over one step: `block (x) shape`, entry `(3i + r, 3j + c)` is
/// `block[r][c] shape[i][j]`; without a shape (the identity) block diagonal.
#[derive(Debug, Clone, Copy)]
struct ProcessNoise {
    /// Per-axis block ([`process_noise_block`]).
    block: Mat3,
    /// Spatial shape ([`cross_track_shape`]).
    shape: Option<Mat3>,
}

/// Unscented time update (eq 19-25) of (x, P) over `dt` with process noise `noise`.
fn ut_predict(
    w: &Weights,
    x: &mut State,
    p: &mut Cov,
    model: MotionModel,
    dt: f64,
    noise: &ProcessNoise,
    repairs: &mut u64,
) {
    let q = &noise.block;
    // Sigma points (eq 19-20) through the transition (eq 21); the 2n paired points are
    // stored by state row, `dev[r][i]`, for the sums below.
    let l = sigma_factor(w, p, repairs);
    let f0 = transition(model, x, dt);
    let mut dev = [[0.0f64; NSIG - 1]; N];
    for i in 0..N {
        let col: State = l.column(i).into();
        let (a, b) = (
            transition(model, &(*x + col), dt),
            transition(model, &(*x - col), dt),
        );
        for r in 0..N {
            dev[r][i] = a[r];
            dev[r][N + i] = b[r];
        }
    }
    // Mean (eq 23): every sigma point but the first has the same weights (wm_i = wc_i = wi).
    let mut mean = State::zeros();
    for r in 0..N {
        let mut part = [0.0f64; 2];
        for k in 0..N {
            for (h, ph) in part.iter_mut().enumerate() {
                *ph += dev[r][2 * k + h];
            }
        }
        mean[r] = f0[r] * w.wm0 + (part[0] + part[1]) * w.wi;
    }
    for (row, m) in dev.iter_mut().zip(mean.iter()) {
        for v in row.iter_mut() {
            *v -= m;
        }
    }
    // P- = sum_i wc_i d_i d_i' + Q (eq 25) on the lower triangle (P- is symmetric), then
    // mirrored: entry (r, c) is wc_0 d_0r d_0c plus wi times the dot product of rows r and
    // c of the deviations of the 2n paired points (two partial sums, which vectorise).
    let d0 = f0 - mean;
    let mut acc = Cov::zeros();
    for c in 0..N {
        for r in c..N {
            let (u, v) = (&dev[r], &dev[c]);
            let mut part = [0.0f64; 2];
            for k in 0..N {
                for (h, ph) in part.iter_mut().enumerate() {
                    *ph += u[2 * k + h] * v[2 * k + h];
                }
            }
            acc[(r, c)] = (part[0] + part[1]) * w.wi + w.wc0 * d0[r] * d0[c];
        }
    }
    match &noise.shape {
        None => {
            for axis in 0..3 {
                let o = axis * 3;
                for c in 0..3 {
                    for r in c..3 {
                        acc[(o + r, o + c)] += q[(r, c)];
                    }
                }
            }
        }
        // Q = q (x) A: entry (3i + r, 3j + c) is q[r][c] A[i][j].
        Some(a) => {
            for ai in 0..3 {
                for aj in 0..=ai {
                    let s = a[(ai, aj)];
                    for r in 0..3 {
                        for c in 0..3 {
                            let (row, col) = (ai * 3 + r, aj * 3 + c);
                            if row >= col {
                                acc[(row, col)] += q[(r, c)] * s;
                            }
                        }
                    }
                }
            }
        }
    }
    mirror_lower(&mut acc);
    *x = mean;
    *p = acc;
}

/// Lower Cholesky factor of a 3x3 symmetric matrix; `None` unless positive definite.
fn cholesky3(s: &Mat3) -> Option<Mat3> {
    let l00 = s[(0, 0)].sqrt();
    let l10 = s[(1, 0)] / l00;
    let l20 = s[(2, 0)] / l00;
    let l11 = (s[(1, 1)] - l10 * l10).sqrt();
    let l21 = (s[(2, 1)] - l20 * l10) / l11;
    let l22 = (s[(2, 2)] - l20 * l20 - l21 * l21).sqrt();
    // sqrt of a negative (or NaN) is NaN: one test covers every failure.
    let ok = [l00, l11, l22].iter().all(|d| *d > 0.0 && d.is_finite());
    ok.then(|| Mat3::new(l00, 0.0, 0.0, l10, l11, 0.0, l20, l21, l22))
}

/// Solves `L u = b` for a lower-triangular 3x3 `L` given with the inverses of its diagonal.
#[inline(always)]
fn forward3(l: &Mat3, inv: &[f64; 3], b: [f64; 3]) -> [f64; 3] {
    let u0 = b[0] * inv[0];
    let u1 = (b[1] - l[(1, 0)] * u0) * inv[1];
    let u2 = (b[2] - l[(2, 0)] * u0 - l[(2, 1)] * u1) * inv[2];
    [u0, u1, u2]
}

/// Innovation of a 3-vector measurement (eq 22, 24, 26, 28), with the Cholesky factor
/// `L` of its covariance `Pyy = L L'` and the whitened innovation `u = L^-1 e`.
#[derive(Debug, Clone)]
struct Innovation {
    e: Vector3<f64>,
    d2: f64,
    log_det: f64,
    l: Mat3,
    l_inv_diag: [f64; 3],
    u: [f64; 3],
    pxy: SMatrix<f64, N, 3>,
}

impl Innovation {
    /// Log-likelihood of the innovation up to the constant `-1.5 ln(2 pi)`.
    fn log_likelihood(&self) -> f64 {
        -0.5 * (self.d2 + self.log_det)
    }
}

fn ut_innovation(
    w: &Weights,
    x: &State,
    p: &mut Cov,
    z: &Vector3<f64>,
    r: f64,
    h: fn(&State) -> Vector3<f64>,
    repairs: &mut u64,
) -> Option<Innovation> {
    let pts = sigma_points(w, x, p, repairs);
    let ys: [Vector3<f64>; NSIG] = core::array::from_fn(|i| h(&pts[i]));
    let mut y_mean = Vector3::zeros();
    for (i, y) in ys.iter().enumerate() {
        y_mean += y * w.of(i).0;
    }
    let mut pyy = Mat3::identity() * r;
    let mut pxy = SMatrix::<f64, N, 3>::zeros();
    for i in 0..NSIG {
        let wc = w.of(i).1;
        let dy = ys[i] - y_mean;
        let dx = pts[i] - x;
        pyy += dy * dy.transpose() * wc;
        pxy += dx * dy.transpose() * wc;
    }
    let t = pyy.transpose();
    pyy = (pyy + t) * 0.5;
    innovation(z - y_mean, pyy, pxy, repairs)
}

/// The innovation `e` with its covariance `pyy` (symmetric) and cross-covariance `pxy`:
/// Mahalanobis distance and log-determinant from one Cholesky factor; `None` (counted as
/// a repair) when `pyy` is not positive definite.
fn innovation(
    e: Vector3<f64>,
    pyy: Mat3,
    pxy: SMatrix<f64, N, 3>,
    repairs: &mut u64,
) -> Option<Innovation> {
    let Some(l) = cholesky3(&pyy) else {
        *repairs += 1;
        return None;
    };
    let l_inv_diag = [1.0 / l[(0, 0)], 1.0 / l[(1, 1)], 1.0 / l[(2, 2)]];
    let u = forward3(&l, &l_inv_diag, [e.x, e.y, e.z]);
    let d2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
    let det_l = l[(0, 0)] * l[(1, 1)] * l[(2, 2)];
    let log_det = if det_l.is_normal() {
        2.0 * det_l.ln()
    } else {
        2.0 * (l[(0, 0)].ln() + l[(1, 1)].ln() + l[(2, 2)].ln())
    };
    Some(Innovation {
        e,
        d2,
        log_det,
        l,
        l_inv_diag,
        u,
        pxy,
    })
}

/// Innovation of the position (`velocity == false`) or velocity selection `y = H x`.
/// For this linear `h` the unscented transform of eq 22-28 is exact (the sigma points
/// reproduce the mean and covariance, so `y = H x`, `Pyy = H P H' + R`, `Pxy = P H'`);
/// the bank computes these moments directly instead of drawing a second sigma set for
/// every mode (same numbers to rounding; a test compares both).
fn linear_innovation(
    x: &State,
    p: &Cov,
    z: &Vector3<f64>,
    r: f64,
    velocity: bool,
    repairs: &mut u64,
) -> Option<Innovation> {
    let off = usize::from(velocity);
    let idx = [off, 3 + off, 6 + off];
    let mut pyy = Mat3::identity() * r;
    let mut pxy = SMatrix::<f64, N, 3>::zeros();
    for (b, &jb) in idx.iter().enumerate() {
        for (a, &ja) in idx.iter().enumerate() {
            pyy[(a, b)] += 0.5 * (p[(ja, jb)] + p[(jb, ja)]);
        }
        for i in 0..N {
            pxy[(i, b)] = p[(i, jb)];
        }
    }
    let e = z - Vector3::new(x[idx[0]], x[idx[1]], x[idx[2]]);
    innovation(e, pyy, pxy, repairs)
}

/// Measurement update (eq 29-30) with a computed innovation, in the factored form: with
/// `Pyy = L L'` and `W = Pxy L'^-1`, the gain is `K = W L^-1`, so `K e = W u` and
/// `K Pyy K' = K Pxy' = W W'` (exactly symmetric as computed, so P stays symmetric).
fn ut_apply(x: &mut State, p: &mut Cov, inn: &Innovation) {
    let mut wt = [[0.0f64; N]; 3];
    for i in 0..N {
        let wi = forward3(
            &inn.l,
            &inn.l_inv_diag,
            [inn.pxy[(i, 0)], inn.pxy[(i, 1)], inn.pxy[(i, 2)]],
        );
        for k in 0..3 {
            wt[k][i] = wi[k];
        }
        x[i] += wi[0] * inn.u[0] + wi[1] * inn.u[1] + wi[2] * inn.u[2];
    }
    for (c, col) in p.data.0.iter_mut().enumerate() {
        let (f0, f1, f2) = (wt[0][c], wt[1][c], wt[2][c]);
        for r in 0..N {
            col[r] -= f0 * wt[0][r] + f1 * wt[1][r] + f2 * wt[2][r];
        }
    }
}

fn gated_out(gate: Option<f64>, d2: f64, e: &Vector3<f64>, min_distance: f64) -> bool {
    gate.is_some_and(|g| d2.is_nan() || (d2 > g && e.norm() >= min_distance))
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
        crate::quat::check_position(z, "position")?;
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
        let m = self.params.modes.len();
        for j in 0..m {
            self.bank_x[j] = self.x;
            self.bank_p[j] = self.p;
            self.mu[j] = 1.0 / m as f64;
        }
        self.mixture_pending = false;
        self.last_t = Some(t);
        self.maneuver = 0.0;
        self.updates_since_init = 0;
        self.young_candidate = None;
        self.young_restarted = false;
        Ok(())
    }

    /// Initialises at a position moving with velocity `v` (m/s; zero acceleration), with
    /// the same covariance as [`Ukf::initialize`]: for a hand that was already moving when
    /// the track started over (the pipeline's manoeuvre rule), so the first samples after
    /// it are not gated as a jump from a hand at rest.
    pub fn initialize_moving(&mut self, t: f64, z: &Vector3<f64>, v: &Vector3<f64>) -> Result<()> {
        if !crate::quat::vec_finite(v) {
            return Err(PerceptionError::NonFinite { what: "velocity" });
        }
        self.initialize(t, z)?;
        for axis in 0..3 {
            self.x[axis * 3 + 1] = v[axis];
        }
        let m = self.params.modes.len();
        for j in 0..m {
            self.bank_x[j] = self.x;
        }
        Ok(())
    }

    /// State mean (eq 12 ordering).
    pub fn state(&self) -> [f64; N] {
        self.x.into()
    }

    /// State covariance (9x9; the bank's moment-matched mixture when there is a bank).
    pub fn covariance(&self) -> SMatrix<f64, N, N> {
        if self.mixture_pending {
            self.mixture_covariance()
        } else {
            self.p
        }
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

    /// Current manoeuvre level of the single-model filter (0 when the innovations look
    /// like noise; always 0 with a bank, see [`Ukf::mode_probabilities`]).
    pub fn maneuver_level(&self) -> f64 {
        self.maneuver
    }

    /// Probabilities of the bank's modes, in the order of [`UkfParams::modes`] (empty for
    /// the single-model filter).
    pub fn mode_probabilities(&self) -> &[f64] {
        &self.mu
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
        let Some(t0) = self.last_t.filter(|t0| t > *t0) else {
            return self.position();
        };
        let dt = t - t0;
        if self.params.modes.is_empty() {
            return position_of(&transition(MotionModel::ConstantAcceleration, &self.x, dt));
        }
        let mut p = Vector3::zeros();
        for (j, m) in self.params.modes.iter().enumerate() {
            p += position_of(&transition(m.model, &self.bank_x[j], dt)) * self.mu[j];
        }
        p
    }

    /// Time update to `t` (eq 19-25). A `t` equal to the last time does nothing.
    pub fn predict(&mut self, t: f64) -> Result<()> {
        let Some(dt) = self.check_predict(t)? else {
            return Ok(());
        };
        if self.params.modes.is_empty() {
            let q = self.params.jerk_density * (1.0 + self.params.maneuver_gain * self.maneuver);
            let qm = process_noise_block(MotionModel::ConstantAcceleration, dt, q);
            ut_predict(
                &self.w,
                &mut self.x,
                &mut self.p,
                MotionModel::ConstantAcceleration,
                dt,
                &ProcessNoise {
                    block: qm,
                    shape: None,
                },
                &mut self.cholesky_repairs,
            );
        } else {
            let c = self.bank_predict(dt);
            let m = self.params.modes.len();
            self.mu[..m].copy_from_slice(&c[..m]);
            self.combine();
        }
        self.last_t = Some(t);
        Ok(())
    }

    /// Validates `t` for a time update; `None` when there is nothing to do.
    fn check_predict(&self, t: f64) -> Result<Option<f64>> {
        let Some(t0) = self.last_t else {
            return Ok(None);
        };
        if !t.is_finite() {
            return Err(PerceptionError::NonFinite { what: "time" });
        }
        if t < t0 {
            return Err(PerceptionError::TimeWentBackwards { t, last: t0 });
        }
        let dt = t - t0;
        if dt > self.params.reinit_gap_s {
            return Err(param(
                "reinit_gap_s",
                format!("gap of {dt} s exceeds reinit_gap_s; re-initialise the filter"),
            ));
        }
        Ok(Some(dt))
    }

    /// IMM interaction (mixing) and per-mode time update over `dt`. Returns the predicted
    /// mode probabilities.
    // Index loops: several per-mode arrays are walked in step.
    #[allow(clippy::needless_range_loop)]
    fn bank_predict(&mut self, dt: f64) -> [f64; MAXM] {
        let m = self.params.modes.len();
        // pi_ij mu_i and the predicted mode probabilities c_j.
        let mut wij = [[0.0f64; MAXM]; MAXM];
        let mut c = [0.0f64; MAXM];
        for i in 0..m {
            let stay = if m == 1 {
                1.0
            } else {
                (-dt / self.params.modes[i].mean_sojourn_s).exp()
            };
            let others: f64 = (0..m)
                .filter(|&k| k != i)
                .map(|k| self.params.modes[k].entry_weight)
                .sum();
            for (j, cj) in c.iter_mut().enumerate().take(m) {
                let pij = if i == j {
                    stay
                } else {
                    (1.0 - stay) * self.params.modes[j].entry_weight / others
                };
                wij[i][j] = pij * self.mu[i];
                *cj += wij[i][j];
            }
        }
        // Mixed initial conditions (x0_j, P0_j) into the scratch buffers, then swapped in.
        // P0_j = sum_i mu_i|j (P_i + d_ij d_ij') on the lower triangle (every P_i is kept
        // exactly symmetric), then mirrored.
        for j in 0..m {
            if c[j] <= 0.0 || !c[j].is_finite() {
                self.mix_x[j] = self.bank_x[j];
                self.mix_p[j] = self.bank_p[j];
                continue;
            }
            let mut x0 = State::zeros();
            for i in 0..m {
                x0 += self.bank_x[i] * (wij[i][j] / c[j]);
            }
            // Column by column: P0[c][r] = sum_i wm_i (P_i[c][r] + d_ic d_ir), exactly
            // symmetric because every P_i is.
            let mut wm = [0.0f64; MAXM];
            let mut d = [[0.0f64; N]; MAXM];
            for i in 0..m {
                wm[i] = wij[i][j] / c[j];
                d[i] = (self.bank_x[i] - x0).into();
            }
            let mut p0 = [[0.0f64; N]; N];
            for (col, out) in p0.iter_mut().enumerate() {
                let mut acc = [0.0f64; N];
                for i in 0..m {
                    let pi = &self.bank_p[i].data.0[col];
                    let f = d[i][col];
                    for r in 0..N {
                        acc[r] += wm[i] * (pi[r] + f * d[i][r]);
                    }
                }
                *out = acc;
            }
            let p0 = Cov::from_data(nalgebra::ArrayStorage(p0));
            self.mix_x[j] = x0;
            self.mix_p[j] = p0;
        }
        core::mem::swap(&mut self.bank_x, &mut self.mix_x);
        core::mem::swap(&mut self.bank_p, &mut self.mix_p);
        if dt > 0.0 {
            for j in 0..m {
                let mode = &self.params.modes[j];
                let noise = ProcessNoise {
                    block: process_noise_block(mode.model, dt, mode.process_density),
                    shape: cross_track_shape(mode, &self.bank_x[j]),
                };
                ut_predict(
                    &self.w,
                    &mut self.bank_x[j],
                    &mut self.bank_p[j],
                    mode.model,
                    dt,
                    &noise,
                    &mut self.cholesky_repairs,
                );
            }
        }
        c
    }

    /// Combined estimate of the bank (moment-matched mixture): the mean now, the
    /// covariance when it is read ([`Ukf::mixture_covariance`]).
    fn combine(&mut self) {
        let m = self.params.modes.len();
        let mut x = State::zeros();
        for j in 0..m {
            x += self.bank_x[j] * self.mu[j];
        }
        self.x = x;
        self.mixture_pending = true;
    }

    /// Covariance of the bank's moment-matched mixture around the combined mean `x`.
    fn mixture_covariance(&self) -> Cov {
        let m = self.params.modes.len();
        // sum_j mu_j (P_j + d_j d_j'), exactly symmetric as computed (see `bank_predict`)
        let mut p = [[0.0f64; N]; N];
        for j in 0..m {
            let d: [f64; N] = (self.bank_x[j] - self.x).into();
            let (pj, mu) = (&self.bank_p[j].data.0, self.mu[j]);
            for (c, out) in p.iter_mut().enumerate() {
                for r in 0..N {
                    out[r] += mu * (pj[c][r] + d[c] * d[r]);
                }
            }
        }
        Cov::from_data(nalgebra::ArrayStorage(p))
    }

    /// Bank measurement update: per-mode innovations, gate on the best mode, per-mode
    /// updates and mode probabilities from the likelihoods.
    // Index loops: several per-mode arrays are walked in step.
    #[allow(clippy::needless_range_loop)]
    fn bank_measure(
        &mut self,
        c: &[f64; MAXM],
        z: &Vector3<f64>,
        velocity: bool,
        gate: Option<f64>,
    ) -> UkfUpdate {
        let m = self.params.modes.len();
        let mut inns: [Option<Innovation>; MAXM] = core::array::from_fn(|_| None);
        let mut d2_min = f64::INFINITY;
        let mut e_mix = Vector3::zeros();
        for j in 0..m {
            let r = if velocity {
                self.params.velocity_measurement_std.powi(2)
            } else {
                self.params.modes[j].measurement_std_m.powi(2)
            };
            let inn = linear_innovation(
                &self.bank_x[j],
                &self.bank_p[j],
                z,
                r,
                velocity,
                &mut self.cholesky_repairs,
            );
            if let Some(inn) = &inn {
                d2_min = d2_min.min(inn.d2);
                e_mix += inn.e * c[j];
            }
            inns[j] = inn;
        }
        let rejected = inns.iter().take(m).all(Option::is_none)
            || gated_out(gate, d2_min, &e_mix, self.params.gate_min_distance_m);
        if rejected {
            self.mu[..m].copy_from_slice(&c[..m]);
            self.combine();
            return UkfUpdate {
                accepted: false,
                mahalanobis2: d2_min,
                reinitialized: false,
            };
        }
        let mut ll = [f64::NEG_INFINITY; MAXM];
        for j in 0..m {
            if let Some(inn) = &inns[j] {
                ut_apply(&mut self.bank_x[j], &mut self.bank_p[j], inn);
                ll[j] = inn.log_likelihood();
            }
        }
        let best = ll[..m].iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let mut total = 0.0;
        let mut mu = [0.0f64; MAXM];
        for j in 0..m {
            mu[j] = c[j] * (ll[j] - best).exp();
            total += mu[j];
        }
        if total > 0.0 && total.is_finite() {
            for j in 0..m {
                self.mu[j] = mu[j] / total;
            }
        } else {
            self.mu[..m].copy_from_slice(&c[..m]);
        }
        self.combine();
        UkfUpdate {
            accepted: true,
            mahalanobis2: d2_min,
            reinitialized: false,
        }
    }

    fn measure(
        &mut self,
        z: &Vector3<f64>,
        r: f64,
        h: fn(&State) -> Vector3<f64>,
        gate: Option<f64>,
    ) -> UkfUpdate {
        let Some(inn) = ut_innovation(
            &self.w,
            &self.x,
            &mut self.p,
            z,
            r,
            h,
            &mut self.cholesky_repairs,
        ) else {
            return UkfUpdate {
                accepted: false,
                mahalanobis2: f64::INFINITY,
                reinitialized: false,
            };
        };
        if gated_out(gate, inn.d2, &inn.e, self.params.gate_min_distance_m) {
            return UkfUpdate {
                accepted: false,
                mahalanobis2: inn.d2,
                reinitialized: false,
            };
        }
        ut_apply(&mut self.x, &mut self.p, &inn);
        UkfUpdate {
            accepted: true,
            mahalanobis2: inn.d2,
            reinitialized: false,
        }
    }

    /// Predicts to `t` and fuses a position measurement `z` (m). The first call initialises.
    /// A measurement rejected by the gate leaves the predicted state in place.
    pub fn update(&mut self, t: f64, z: &Vector3<f64>) -> Result<UkfUpdate> {
        crate::quat::check_position(z, "position")?;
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
        let out = if self.params.modes.is_empty() {
            self.predict(t)?;
            let r = self.params.measurement_std_m.powi(2);
            self.measure(z, r, position_of, self.params.gate_chi2)
        } else {
            if !t.is_finite() {
                return Err(PerceptionError::NonFinite { what: "time" });
            }
            let c = self.bank_predict(dt);
            self.last_t = Some(t);
            self.bank_measure(&c, z, false, self.params.gate_chi2)
        };
        if !out.accepted && self.updates_since_init < YOUNG_TRACK_UPDATES {
            // A young track disagreeing with the next sample was most likely started on a
            // glitch: restart on the newer sample rather than reject the real hand. Once;
            // after that only two gated samples agreeing with each other restart it, so
            // samples from two places in turn (a tracker swapping the hands) do not restart
            // it on every one.
            let confirmed = self.young_candidate.is_some_and(|(tc, zc)| {
                (z - zc).norm() <= YOUNG_CONFIRM_M + YOUNG_CONFIRM_SPEED_M_S * (t - tc)
            });
            if confirmed || !self.young_restarted {
                self.initialize(t, z)?;
                self.young_restarted = true;
                return Ok(UkfUpdate {
                    accepted: true,
                    mahalanobis2: out.mahalanobis2,
                    reinitialized: true,
                });
            }
            self.young_candidate = Some((t, *z));
            return Ok(out);
        }
        if out.accepted {
            self.young_candidate = None;
        }
        self.updates_since_init = self.updates_since_init.saturating_add(1);
        if !self.params.modes.is_empty() {
            self.zupt_active = false;
            return Ok(out);
        }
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
        if self.params.modes.is_empty() {
            self.predict(t)?;
            let r = self.params.velocity_measurement_std.powi(2);
            return Ok(self.measure(v, r, velocity_of, None));
        }
        let Some(dt) = self.check_predict(t)? else {
            return Ok(UkfUpdate {
                accepted: false,
                mahalanobis2: 0.0,
                reinitialized: false,
            });
        };
        let c = self.bank_predict(dt);
        self.last_t = Some(t);
        Ok(self.bank_measure(&c, v, true, None))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spd(seed: u64) -> Cov {
        // a dense, well-conditioned SPD matrix
        let mut a = Cov::zeros();
        let mut s = seed;
        for v in a.iter_mut() {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            *v = ((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 1e-3;
        }
        a * a.transpose() + Cov::identity() * 1e-7
    }

    #[test]
    fn linear_innovation_equals_the_unscented_transform() {
        let w = UkfParams::default().check().unwrap().w;
        let x = State::from_fn(|i, _| 0.1 * i as f64 - 0.3);
        for (seed, velocity) in [(1, false), (2, true), (3, false)] {
            let mut p = spd(seed);
            let z = Vector3::new(0.01, -0.02, 0.03);
            let r = 1.6e-7;
            let h: fn(&State) -> Vector3<f64> = if velocity { velocity_of } else { position_of };
            let mut repairs = 0;
            let ut = ut_innovation(&w, &x, &mut p, &z, r, h, &mut repairs).unwrap();
            let lin = linear_innovation(&x, &p, &z, r, velocity, &mut repairs).unwrap();
            assert_eq!(repairs, 0);
            let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-300);
            assert!((ut.e - lin.e).norm() <= 1e-12 * ut.e.norm());
            assert!(rel(lin.d2, ut.d2) < 1e-9, "{} vs {}", lin.d2, ut.d2);
            assert!(rel(lin.log_det, ut.log_det) < 1e-9);
            // Pyy = L L' from the stored factors
            let (ut_pyy, lin_pyy) = (ut.l * ut.l.transpose(), lin.l * lin.l.transpose());
            assert!((ut_pyy - lin_pyy).amax() <= 1e-9 * ut_pyy.amax());
            assert!((ut.pxy - lin.pxy).amax() <= 1e-9 * ut.pxy.amax());
        }
    }

    #[test]
    fn cholesky_kernels_match_nalgebra() {
        for seed in 1..20 {
            let p = spd(seed);
            let l = cholesky_lower(&p, 1.0).unwrap();
            let r = nalgebra::Cholesky::new(p).unwrap().l();
            assert!((l - r).amax() <= 1e-12 * r.amax(), "seed {seed}");
            let l3 = cholesky_lower(&p, 3.0).unwrap();
            assert!((l3 - r * 3.0).amax() <= 3e-12 * r.amax(), "seed {seed}");
            for c in 0..N {
                for row in 0..c {
                    assert_eq!(l[(row, c)], 0.0);
                }
            }
            let s = p.fixed_view::<3, 3>(3, 3).into_owned();
            let l3 = cholesky3(&s).unwrap();
            let r3 = nalgebra::Cholesky::new(s).unwrap().l();
            assert!((l3 - r3).amax() <= 1e-12 * r3.amax(), "seed {seed}");
            assert!(cholesky3(&-s).is_none());
        }
        // not positive definite, NaN, zero
        let mut p = spd(3);
        p[(4, 4)] = -1.0;
        assert!(cholesky_lower(&p, 1.0).is_none());
        let mut p = spd(3);
        p[(2, 1)] = f64::NAN;
        p[(1, 2)] = f64::NAN;
        assert!(cholesky_lower(&p, 1.0).is_none());
        assert!(cholesky_lower(&Cov::zeros(), 1.0).is_none());
        assert!(cholesky3(&Mat3::zeros()).is_none());
        // a singular covariance is repaired with jitter; the factor is of the repaired one
        let v = State::from_fn(|i, _| 1e-3 * (i as f64 + 1.0));
        let mut p = v * v.transpose();
        let (l, repaired) = guarded_cholesky(&mut p, 2.0);
        assert!(repaired);
        assert!((l * l.transpose() - p * 4.0).amax() <= 1e-12 * p.amax());
        // a matrix with NaN falls back to its diagonal
        let mut p = spd(7);
        p[(3, 3)] = f64::NAN;
        let (l, repaired) = guarded_cholesky(&mut p, 2.0);
        assert!(repaired);
        assert!(l.iter().all(|v| v.is_finite()));
        assert!((l * l.transpose() - p * 4.0).amax() <= 1e-12 * p.amax());
    }

    #[test]
    fn time_update_matches_the_weighted_sigma_point_sums() {
        // the default weights (wm0 = 0) and others (alpha 0.5, kappa 1: wm0 < 0)
        let w1 = UkfParams::default().check().unwrap().w;
        let w2 = UkfParams {
            alpha: 0.5,
            kappa: 1.0,
            ..UkfParams::default()
        }
        .check()
        .unwrap()
        .w;
        for (seed, w) in [(1, w1), (2, w2)] {
            for model in [
                MotionModel::ConstantAcceleration,
                MotionModel::ConstantPosition,
            ] {
                let x = State::from_fn(|i, _| 0.1 * i as f64 - 0.3);
                let p0 = spd(seed);
                let dt = 0.011;
                let qb = process_noise_block(model, dt, 0.7);
                let v = Vector3::new(0.3, -0.1, 0.2);
                let a = Mat3::identity()
                    - (Mat3::identity() - v * v.transpose() / v.norm_squared()) * 0.6;
                for shape in [None, Some(a)] {
                    // reference: nalgebra's factor of (n + lambda) P, the weighted sums of eq
                    // 21-25 term by term, the full Q (block diagonal, or the Kronecker product
                    // with the shape)
                    let l = nalgebra::Cholesky::new(p0 * (N as f64 + w.lambda))
                        .unwrap()
                        .l();
                    let mut pts = vec![x];
                    pts.extend((0..N).map(|i| x + l.column(i)));
                    pts.extend((0..N).map(|i| x - l.column(i)));
                    let prop: Vec<State> = pts.iter().map(|c| transition(model, c, dt)).collect();
                    let mut mean = State::zeros();
                    for (i, y) in prop.iter().enumerate() {
                        mean += y * w.of(i).0;
                    }
                    let mut cov = Cov::zeros();
                    let sh = shape.unwrap_or_else(Mat3::identity);
                    for i in 0..3 {
                        for j in 0..3 {
                            cov.fixed_view_mut::<3, 3>(i * 3, j * 3)
                                .copy_from(&(qb * sh[(i, j)]));
                        }
                    }
                    for (i, y) in prop.iter().enumerate() {
                        let d = y - mean;
                        cov += d * d.transpose() * w.of(i).1;
                    }
                    let (mut xs, mut ps, mut repairs) = (x, p0, 0);
                    let noise = ProcessNoise { block: qb, shape };
                    ut_predict(&w, &mut xs, &mut ps, model, dt, &noise, &mut repairs);
                    assert_eq!(repairs, 0);
                    assert!((xs - mean).amax() <= 1e-13 * mean.amax(), "{model:?}");
                    assert!(
                        (ps - cov).amax() <= 1e-12 * cov.amax(),
                        "{model:?} {shape:?}"
                    );
                    assert_eq!(ps, ps.transpose());
                }
            }
        }
    }

    #[test]
    fn factored_measurement_update_matches_the_gain_form() {
        for (seed, velocity) in [(4, false), (5, true), (6, false)] {
            let x = State::from_fn(|i, _| 0.05 * i as f64);
            let p = spd(seed);
            let z = Vector3::new(0.02, 0.3, -0.1);
            let r = 1.6e-7;
            let mut repairs = 0;
            let inn = linear_innovation(&x, &p, &z, r, velocity, &mut repairs).unwrap();
            // reference: K = Pxy Pyy^-1 (eq 29), P - K Pyy K' (eq 30)
            let pyy = inn.l * inn.l.transpose();
            let pyy_inv = pyy.try_inverse().unwrap();
            let k = inn.pxy * pyy_inv;
            let x_ref = x + k * inn.e;
            let p_ref = p - k * pyy * k.transpose();
            let (mut xa, mut pa) = (x, p);
            ut_apply(&mut xa, &mut pa, &inn);
            assert!((xa - x_ref).amax() <= 1e-12 * x_ref.amax());
            assert!((pa - p_ref).amax() <= 1e-10 * p.amax());
            assert_eq!(pa, pa.transpose());
            let d2_ref = inn.e.dot(&(pyy_inv * inn.e));
            assert!((inn.d2 - d2_ref).abs() <= 1e-9 * d2_ref);
            assert!((inn.log_det - pyy.determinant().ln()).abs() <= 1e-9);
        }
    }

    #[test]
    fn covariance_is_the_bank_mixture_and_every_covariance_stays_symmetric() {
        let mut f = UkfParams::default().check().unwrap();
        f.update(0.0, &Vector3::new(0.1, 1.0, -0.3)).unwrap();
        // right after initialisation: the initial covariance itself
        assert!(!f.mixture_pending);
        assert_eq!(f.covariance(), f.p);
        let mut single = UkfParams::single_model().check().unwrap();
        let mut t = 0.0f64;
        for k in 0..300 {
            // duplicate stamps, a hold, then a stroke; velocity updates and bare predictions
            t += if k % 7 == 0 { 0.0 } else { 0.011 };
            let u = (t - 1.0).max(0.0) * 3.0;
            let z = Vector3::new(0.1 + 0.05 * u.sin(), 1.0, -0.3 + 0.02 * u * u);
            if k % 11 == 5 {
                f.update_velocity(t, &Vector3::new(0.1, 0.0, 0.0)).unwrap();
            } else if k % 13 == 6 {
                f.predict(t).unwrap();
            } else {
                f.update(t, &z).unwrap();
            }
            single.update(t, &z).unwrap();
            assert_eq!(single.p, single.p.transpose(), "single model, step {k}");
            let m = f.params.modes.len();
            for j in 0..m {
                assert_eq!(f.bank_p[j], f.bank_p[j].transpose(), "mode {j} step {k}");
            }
            // the moment-matched mixture, formed here term by term
            let mut x = State::zeros();
            for j in 0..m {
                x += f.bank_x[j] * f.mu[j];
            }
            let mut p = Cov::zeros();
            for j in 0..m {
                let d = f.bank_x[j] - x;
                p += (f.bank_p[j] + d * d.transpose()) * f.mu[j];
            }
            assert!((f.x - x).amax() <= 1e-14 * x.amax(), "step {k}");
            let c = f.covariance();
            assert!((c - p).amax() <= 1e-12 * p.amax(), "step {k}");
            assert_eq!(c, c.transpose());
        }
        assert_eq!(f.cholesky_repairs(), 0);
    }

    /// Straight strokes and semicircles (minimum-jerk, 0.2 m/s mean, 0.4 mm noise, rests
    /// between): (RMS error across the path, RMS error overall) over the strokes, in mm.
    fn stroke_errors(cross_track_ratio: f64, arc: bool) -> (f64, f64) {
        let mut params = UkfParams::default();
        for m in &mut params.modes {
            if m.model == MotionModel::ConstantAcceleration {
                m.cross_track_ratio = cross_track_ratio;
            }
        }
        let mut f = params.check().unwrap();
        let mut rng = crate::rng::SeededRng::new(11);
        let dt = 1.0 / 90.0;
        let (len, dur) = if arc {
            (
                core::f64::consts::PI * 0.1,
                core::f64::consts::PI * 0.1 / 0.2,
            )
        } else {
            (0.2, 1.0)
        };
        let path = |k: usize, s: f64| -> Vector3<f64> {
            // stroke k goes forward (even) or back (odd)
            let s = if k.is_multiple_of(2) { s } else { 1.0 - s };
            if arc {
                let a = core::f64::consts::PI * (1.0 - s);
                Vector3::new(0.1 * a.cos(), 1.0, 0.1 * a.sin())
            } else {
                Vector3::new(-0.1 + len * s, 1.0, 0.0)
            }
        };
        let (mut cross2, mut all2, mut n) = (0.0, 0.0, 0usize);
        let mut t = 0.0;
        for k in 0..16 {
            let rest = path(k, 0.0);
            for _ in 0..90 {
                let z = rest + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 2e-4;
                f.update(t, &z).unwrap();
                t += dt;
            }
            let steps = (dur / dt) as usize;
            for i in 0..=steps {
                let u = i as f64 / steps as f64;
                let s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
                let truth = path(k, s);
                let z = truth + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 4e-4;
                f.update(t, &z).unwrap();
                t += dt;
                if (0.1..=0.9).contains(&u) {
                    let tangent =
                        (path(k, (s + 1e-6).min(1.0)) - path(k, (s - 1e-6).max(0.0))).normalize();
                    let e = f.position() - truth;
                    let along = e.dot(&tangent);
                    cross2 += e.norm_squared() - along * along;
                    all2 += e.norm_squared();
                    n += 1;
                }
            }
        }
        let rms = |x: f64| (x / n as f64).sqrt() * 1e3;
        (rms(cross2), rms(all2))
    }

    #[test]
    fn cross_track_shaping_averages_across_the_path_and_still_follows_curves() {
        let shaped = UkfParams::default().modes[1].cross_track_ratio;
        assert!(shaped < 1.0);
        let (line_iso, line_iso_all) = stroke_errors(1.0, false);
        let (line, line_all) = stroke_errors(shaped, false);
        // measured: 0.372 -> 0.344 mm across the path, 0.487 -> 0.460 mm overall
        assert!(line < 0.95 * line_iso, "line across: {line} vs {line_iso}");
        assert!(
            line_all < 0.97 * line_iso_all,
            "line: {line_all} vs {line_iso_all}"
        );
        // a semicircle (centripetal acceleration up to 1.4 m/s^2, which the cross-track
        // jerk must build) is followed no worse: measured 0.488 -> 0.481 mm. (A ratio of
        // 0.001 takes the line to 0.424 mm but the semicircle to 0.542.)
        let (_, arc_iso) = stroke_errors(1.0, true);
        let (_, arc) = stroke_errors(shaped, true);
        assert!(arc <= arc_iso, "arc: {arc} vs {arc_iso}");
    }

    #[test]
    fn bank_probabilities_follow_the_motion() {
        let mut f = UkfParams::default().check().unwrap();
        let dt = 1.0 / 90.0;
        let mut t = 0.0;
        // a held hand: the constant-position mode takes over
        for _ in 0..180 {
            f.update(t, &Vector3::new(0.1, 1.0, -0.3)).unwrap();
            t += dt;
        }
        let mu = f.mode_probabilities().to_vec();
        assert_eq!(mu.len(), default_modes().len());
        assert!((mu.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        assert!(mu[0] > 0.9, "{mu:?}");
        // a stroke at 1 m/s^2: the agile mode takes over within a few frames
        let (t0, p0) = (t, Vector3::new(0.1, 1.0, -0.3));
        for _ in 0..20 {
            let u = t - t0;
            f.update(t, &(p0 + Vector3::new(0.5 * u * u, 0.0, 0.0)))
                .unwrap();
            t += dt;
        }
        let mu = f.mode_probabilities();
        assert!(mu[0] < 0.01, "{mu:?}");
        assert!(mu[2] > 0.5, "{mu:?}");
        // the brisk-reach mode (entered rarely) is not needed for it (measured 9e-4; 1e-4
        // without the cross-track shaping, which takes some of the volume of its spread)
        assert!(mu[3] < 0.01, "{mu:?}");
        let u = t - dt - t0;
        assert!((f.position().x - (p0.x + 0.5 * u * u)).abs() < 1e-3);
        // the single-model filter has no bank
        assert!(
            UkfParams::single_model()
                .check()
                .unwrap()
                .mode_probabilities()
                .is_empty()
        );
    }

    #[test]
    fn bank_params_are_checked() {
        let mut p = UkfParams::default();
        p.modes[1].mean_sojourn_s = 0.0;
        assert!(p.check().is_err());
        let mut p = UkfParams::default();
        p.modes[0].process_density = f64::NAN;
        assert!(p.check().is_err());
        let p = UkfParams {
            modes: vec![default_modes()[1].clone(); UKF_MAX_MODES + 1],
            ..UkfParams::default()
        };
        assert!(p.check().unwrap_err().to_string().contains("modes"));
    }
}
