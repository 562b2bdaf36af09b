//! The One Euro filter (Casiez, Roussel, Vogel, CHI 2012) for positions and orientations,
//! and the check against the authors' reference output.
//!
//! ```text
//!  x_t --(x_t - xhat_{t-1}) * rate--> dx --LPF(d_cutoff)--> edx
//!  cutoff = min_cutoff + beta * |edx|
//!  x_t --LPF(cutoff)--> xhat_t        alpha(fc, dt) = 1 / (1 + 1 / (2 pi fc dt))
//! ```
//!
//! The rate is taken from the time stamps (variable dt). Quaternions are filtered on the
//! sphere: the input is sign-aligned with the previous output (q and -q are one rotation),
//! the derivative is the angular speed, and the low-pass step is a slerp by alpha, so the
//! output is always a unit quaternion. Written here because it is twenty lines and the
//! reference check pins it down exactly.

use nalgebra::{UnitQuaternion, Vector3};

use crate::error::{PerceptionError, Result, check_positive, check_range};
use crate::quat;

/// Parameters of the One Euro filter.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct OneEuroParams {
    /// Minimum cutoff frequency (Hz).
    pub min_cutoff_hz: f64,
    /// Speed coefficient beta (cutoff Hz per unit of speed: per m/s or per rad/s).
    pub beta: f64,
    /// Cutoff of the derivative's low-pass (Hz).
    pub d_cutoff_hz: f64,
    /// Rate assumed for the second sample when no earlier interval is known (Hz).
    pub initial_rate_hz: f64,
}

impl Default for OneEuroParams {
    fn default() -> Self {
        Self {
            min_cutoff_hz: 1.0,
            beta: 10.0,
            d_cutoff_hz: 1.0,
            initial_rate_hz: 90.0,
        }
    }
}

impl OneEuroParams {
    fn validate(&self) -> Result<()> {
        check_positive("min_cutoff_hz", self.min_cutoff_hz)?;
        check_range("beta", self.beta, 0.0, 1e9)?;
        check_positive("d_cutoff_hz", self.d_cutoff_hz)?;
        check_positive("initial_rate_hz", self.initial_rate_hz)?;
        Ok(())
    }

    /// Validates and builds a scalar filter.
    pub fn check(&self) -> Result<OneEuro> {
        self.validate()?;
        Ok(OneEuro {
            p: *self,
            state: None,
        })
    }

    /// Validates and builds a 3-D position filter (the cutoff adapts to the speed norm).
    pub fn check_vec3(&self) -> Result<OneEuroVec3> {
        self.validate()?;
        Ok(OneEuroVec3 {
            p: *self,
            state: None,
        })
    }

    /// Validates and builds a unit-quaternion filter.
    pub fn check_quat(&self) -> Result<OneEuroQuat> {
        self.validate()?;
        Ok(OneEuroQuat {
            p: *self,
            state: None,
        })
    }
}

fn smoothing(cutoff: f64, dt: f64) -> f64 {
    let tau = 1.0 / (core::f64::consts::TAU * cutoff);
    1.0 / (1.0 + tau / dt)
}

fn check_time(t: f64, last: Option<f64>) -> Result<()> {
    if !t.is_finite() {
        return Err(PerceptionError::NonFinite { what: "time" });
    }
    if let Some(l) = last
        && t < l
    {
        return Err(PerceptionError::TimeWentBackwards { t, last: l });
    }
    Ok(())
}

/// Shortest time step the filters divide by (s).
const MIN_STEP_S: f64 = 1e-9;

/// Time step for this sample: from the time stamps, or the initial rate on the second
/// sample... and whenever two samples share a time stamp.
fn step(p: &OneEuroParams, t: f64, last_t: f64) -> f64 {
    let dt = t - last_t;
    if dt > 0.0 {
        // (a subnormal step made the derivative infinite and the filter NaN for good)
        dt.max(MIN_STEP_S)
    } else {
        1.0 / p.initial_rate_hz
    }
}

#[derive(Debug, Clone, Copy)]
struct Scalar {
    x: f64,
    dx: f64,
    t: f64,
}

/// Scalar One Euro filter.
#[derive(Debug, Clone)]
pub struct OneEuro {
    p: OneEuroParams,
    state: Option<Scalar>,
}

impl OneEuro {
    /// Filters `x` sampled at `t` (s).
    pub fn filter(&mut self, t: f64, x: f64) -> Result<f64> {
        check_time(t, self.state.map(|s| s.t))?;
        if !x.is_finite() {
            return Err(PerceptionError::NonFinite { what: "value" });
        }
        let Some(s) = self.state else {
            self.state = Some(Scalar { x, dx: 0.0, t });
            return Ok(x);
        };
        let dt = step(&self.p, t, s.t);
        let dx = (x - s.x) / dt;
        let edx = s.dx + smoothing(self.p.d_cutoff_hz, dt) * (dx - s.dx);
        let cutoff = self.p.min_cutoff_hz + self.p.beta * edx.abs();
        let y = s.x + smoothing(cutoff, dt) * (x - s.x);
        self.state = Some(Scalar { x: y, dx: edx, t });
        Ok(y)
    }

    /// Forgets the state.
    pub fn reset(&mut self) {
        self.state = None;
    }
}

#[derive(Debug, Clone, Copy)]
struct Vec3State {
    x: Vector3<f64>,
    dx: Vector3<f64>,
    t: f64,
}

/// One Euro filter for 3-D positions: one low-pass per axis, cutoff from the speed norm.
#[derive(Debug, Clone)]
pub struct OneEuroVec3 {
    p: OneEuroParams,
    state: Option<Vec3State>,
}

impl OneEuroVec3 {
    /// Filters position `x` (m) at `t` (s).
    pub fn filter(&mut self, t: f64, x: &Vector3<f64>) -> Result<Vector3<f64>> {
        check_time(t, self.state.map(|s| s.t))?;
        quat::check_position(x, "position")?;
        let Some(s) = self.state else {
            self.state = Some(Vec3State {
                x: *x,
                dx: Vector3::zeros(),
                t,
            });
            return Ok(*x);
        };
        let dt = step(&self.p, t, s.t);
        let dx = (x - s.x) / dt;
        let edx = s.dx + (dx - s.dx) * smoothing(self.p.d_cutoff_hz, dt);
        let cutoff = self.p.min_cutoff_hz + self.p.beta * edx.norm();
        let y = s.x + (x - s.x) * smoothing(cutoff, dt);
        self.state = Some(Vec3State { x: y, dx: edx, t });
        Ok(y)
    }

    /// Forgets the state.
    pub fn reset(&mut self) {
        self.state = None;
    }
}

#[derive(Debug, Clone, Copy)]
struct QuatState {
    q: UnitQuaternion<f64>,
    speed: f64,
    t: f64,
}

/// One Euro filter for unit quaternions (sign-consistent, slerp-based).
#[derive(Debug, Clone)]
pub struct OneEuroQuat {
    p: OneEuroParams,
    state: Option<QuatState>,
}

impl OneEuroQuat {
    /// Filters orientation `q` at `t` (s).
    pub fn filter(&mut self, t: f64, q: &UnitQuaternion<f64>) -> Result<UnitQuaternion<f64>> {
        check_time(t, self.state.map(|s| s.t))?;
        if !quat::is_finite(q) {
            return Err(PerceptionError::NonFinite {
                what: "orientation",
            });
        }
        let q = quat::normalize_or_identity(q.into_inner());
        let Some(s) = self.state else {
            self.state = Some(QuatState { q, speed: 0.0, t });
            return Ok(q);
        };
        let dt = step(&self.p, t, s.t);
        let rv = quat::rotvec_between(&s.q, &q);
        let speed = rv.norm() / dt;
        let espeed = s.speed + (speed - s.speed) * smoothing(self.p.d_cutoff_hz, dt);
        let cutoff = self.p.min_cutoff_hz + self.p.beta * espeed;
        let y = s.q * quat::exp(&(rv * smoothing(cutoff, dt)));
        let y = quat::normalize_or_identity(y.into_inner());
        self.state = Some(QuatState {
            q: y,
            speed: espeed,
            t,
        });
        Ok(y)
    }

    /// Forgets the state.
    pub fn reset(&mut self) {
        self.state = None;
    }
}

/// Result of [`one_euro_reference_check`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct OneEuroCheck {
    /// Number of samples compared.
    pub samples: usize,
    /// Largest absolute difference between our output and the reference column.
    pub max_abs_error: f64,
    /// Mean absolute difference.
    pub mean_abs_error: f64,
    /// The tolerance the check is held to (1e-3).
    pub tolerance: f64,
    /// `max_abs_error < tolerance`.
    pub pass: bool,
    /// Parameters used (those of the reference file: 1.0, 0.1, 1.0 at 120 Hz).
    pub params: OneEuroParams,
}

/// Maximum number of rows [`one_euro_reference_check`] accepts.
pub const ONE_EURO_CSV_MAX_ROWS: usize = 1_000_000;

/// Runs the scalar filter over the authors' `groundTruth.csv` (columns
/// `timestamp,signal,noisy,filtered`; mincutoff 1.0, beta 0.1, dcutoff 1.0, 120 Hz) and
/// compares with the `filtered` column. The caller reads the file; this is pure.
pub fn one_euro_reference_check(csv_text: &str) -> Result<OneEuroCheck> {
    let params = OneEuroParams {
        min_cutoff_hz: 1.0,
        beta: 0.1,
        d_cutoff_hz: 1.0,
        initial_rate_hz: 120.0,
    };
    let mut f = params.check()?;
    let mut lines = csv_text.lines().enumerate();
    let header = lines.next().map(|(_, l)| l.trim()).unwrap_or("");
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let find = |name: &str| {
        cols.iter()
            .position(|c| *c == name)
            .ok_or(PerceptionError::Csv {
                line: 1,
                reason: format!("missing column `{name}` in header `{header}`"),
            })
    };
    let (it, inoisy, ifilt) = (find("timestamp")?, find("noisy")?, find("filtered")?);
    let (mut n, mut max_err, mut sum_err) = (0usize, 0.0f64, 0.0f64);
    for (i, line) in lines {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        if n >= ONE_EURO_CSV_MAX_ROWS {
            return Err(PerceptionError::Csv {
                line: i + 1,
                reason: format!("more than {ONE_EURO_CSV_MAX_ROWS} rows"),
            });
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let get = |k: usize| -> Result<f64> {
            fields
                .get(k)
                .ok_or_else(|| PerceptionError::Csv {
                    line: i + 1,
                    reason: format!("expected at least {} fields", k + 1),
                })?
                .parse::<f64>()
                .map_err(|e| PerceptionError::Csv {
                    line: i + 1,
                    reason: e.to_string(),
                })
        };
        let (t, noisy, reference) = (get(it)?, get(inoisy)?, get(ifilt)?);
        // a NaN reference has a NaN error, which the maximum skips: a file of NaN references
        // passed with no error at all
        if !reference.is_finite() {
            return Err(PerceptionError::Csv {
                line: i + 1,
                reason: format!("the reference output {reference} is not finite"),
            });
        }
        let y = f.filter(t, noisy).map_err(|e| PerceptionError::Csv {
            line: i + 1,
            reason: e.to_string(),
        })?;
        let err = (y - reference).abs();
        max_err = max_err.max(err);
        sum_err += err;
        n += 1;
    }
    if n == 0 {
        return Err(PerceptionError::Csv {
            line: 1,
            reason: "no data rows".into(),
        });
    }
    let tolerance = 1e-3;
    Ok(OneEuroCheck {
        samples: n,
        max_abs_error: max_err,
        mean_abs_error: sum_err / n as f64,
        tolerance,
        pass: max_err < tolerance,
        params,
    })
}
