//! The fingertip Kalman filter of the gesture-prediction paper (Wu et al., eq 1-22).
//!
//! Per axis the state is `[p, v]` with `p_t = p_{t-1} + dt v_{t-1}` (eq 3) and
//! `v_t = alpha v_{t-1}` (eq 4), the velocity decaying at rate `alpha`. The paper's
//! covariance prediction (eq 7) has no process noise, which makes the gain go to zero and
//! the filter stop following the hand; a white-acceleration process noise is added here.
//! With a variable time step the decay is applied as `alpha^(dt / nominal_dt_s)`.
//! The update is the textbook form that eq 20-22 reduce to. The three axes are independent
//! 2-state filters sharing one parameter set.
//!
//! ```text
//!  z (position) --> [ predict: F = [1 dt; 0 alpha'] , Y = F Y F' + Q ]
//!                   [ update : K = Y H' (H Y H' + R)^-1 ; X += K (z - H X) ] --> p, v
//! ```

use nalgebra::{Matrix2, Vector2, Vector3};

use crate::error::{PerceptionError, Result, check_positive, check_range};

/// Parameters of [`FingertipKf`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FingertipKfParams {
    /// Velocity decay per nominal frame (eq 4), in (0, 1].
    pub alpha: f64,
    /// The frame interval `alpha` refers to (s).
    pub nominal_dt_s: f64,
    /// Position measurement noise std (m).
    pub measurement_std_m: f64,
    /// White-acceleration process noise spectral density (m^2/s^3).
    pub accel_density: f64,
    /// Initial velocity std (m/s).
    pub initial_velocity_std: f64,
}

impl Default for FingertipKfParams {
    fn default() -> Self {
        Self {
            alpha: 0.98,
            nominal_dt_s: 1.0 / 90.0,
            measurement_std_m: 0.0004,
            accel_density: 0.5,
            initial_velocity_std: 0.5,
        }
    }
}

impl FingertipKfParams {
    /// Validates and builds the filter.
    pub fn check(&self) -> Result<FingertipKf> {
        check_range("alpha", self.alpha, 1e-6, 1.0)?;
        check_positive("nominal_dt_s", self.nominal_dt_s)?;
        check_positive("measurement_std_m", self.measurement_std_m)?;
        check_positive("accel_density", self.accel_density)?;
        check_positive("initial_velocity_std", self.initial_velocity_std)?;
        Ok(FingertipKf {
            params: self.clone(),
            x: [Vector2::zeros(); 3],
            y: [Matrix2::identity(); 3],
            last_t: None,
        })
    }
}

/// Fingertip position/velocity Kalman filter; build it with [`FingertipKfParams::check`].
#[derive(Debug, Clone)]
pub struct FingertipKf {
    params: FingertipKfParams,
    x: [Vector2<f64>; 3],
    y: [Matrix2<f64>; 3],
    last_t: Option<f64>,
}

impl FingertipKf {
    /// Forgets the state.
    pub fn reset(&mut self) {
        self.last_t = None;
    }

    /// Estimated position (m).
    pub fn position(&self) -> Vector3<f64> {
        Vector3::new(self.x[0][0], self.x[1][0], self.x[2][0])
    }

    /// Estimated velocity (m/s).
    pub fn velocity(&self) -> Vector3<f64> {
        Vector3::new(self.x[0][1], self.x[1][1], self.x[2][1])
    }

    /// Covariance of one axis (0 = x).
    pub fn axis_covariance(&self, axis: usize) -> Option<Matrix2<f64>> {
        self.y.get(axis).copied()
    }

    /// Fuses a position measurement at time `t`; returns the filtered position.
    pub fn update(&mut self, t: f64, z: &Vector3<f64>) -> Result<Vector3<f64>> {
        if !t.is_finite() {
            return Err(PerceptionError::NonFinite { what: "time" });
        }
        crate::quat::check_position(z, "position")?;
        let r = self.params.measurement_std_m.powi(2);
        let Some(t0) = self.last_t else {
            let v0 = self.params.initial_velocity_std.powi(2);
            for i in 0..3 {
                self.x[i] = Vector2::new(z[i], 0.0);
                self.y[i] = Matrix2::new(r, 0.0, 0.0, v0);
            }
            self.last_t = Some(t);
            return Ok(*z);
        };
        if t < t0 {
            return Err(PerceptionError::TimeWentBackwards { t, last: t0 });
        }
        let dt = t - t0;
        let a = self.params.alpha.powf(dt / self.params.nominal_dt_s);
        let f = Matrix2::new(1.0, dt, 0.0, a);
        let q = self.params.accel_density;
        let qm = Matrix2::new(dt.powi(3) / 3.0, dt * dt / 2.0, dt * dt / 2.0, dt) * q;
        for i in 0..3 {
            let x = f * self.x[i];
            let mut y = f * self.y[i] * f.transpose() + qm;
            let s = y[(0, 0)] + r;
            let k = Vector2::new(y[(0, 0)], y[(1, 0)]) / s;
            let e = z[i] - x[0];
            self.x[i] = x + k * e;
            // Y' = (I - K H) Y
            let kh = Matrix2::new(k[0], 0.0, k[1], 0.0);
            y = (Matrix2::identity() - kh) * y;
            let yt = y.transpose();
            self.y[i] = (y + yt) * 0.5;
        }
        self.last_t = Some(t);
        Ok(self.position())
    }
}
