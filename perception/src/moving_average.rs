//! Moving-average baselines for positions and orientations (what many headset stacks use).
//!
//! A window of the last `window` samples; quaternions are sign-aligned with the newest one
//! before averaging and renormalised, a good approximation of the rotation mean while the
//! window's spread is small (it always is at tracking rates).

use std::collections::VecDeque;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::error::{PerceptionError, Result, param};
use crate::quat;

/// Largest window accepted.
pub const MOVING_AVERAGE_MAX_WINDOW: usize = 1024;

/// Parameters of the moving averages.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct MovingAverageParams {
    /// Number of samples averaged (1 = pass-through).
    pub window: usize,
}

impl Default for MovingAverageParams {
    fn default() -> Self {
        Self { window: 5 }
    }
}

impl MovingAverageParams {
    fn validate(&self) -> Result<()> {
        if self.window == 0 || self.window > MOVING_AVERAGE_MAX_WINDOW {
            return Err(param(
                "window",
                format!(
                    "must be in 1..={MOVING_AVERAGE_MAX_WINDOW}, got {}",
                    self.window
                ),
            ));
        }
        Ok(())
    }

    /// Validates and builds a position average.
    pub fn check(&self) -> Result<MovingAverageVec3> {
        self.validate()?;
        Ok(MovingAverageVec3 {
            window: self.window,
            buf: VecDeque::with_capacity(self.window),
        })
    }

    /// Validates and builds an orientation average.
    pub fn check_quat(&self) -> Result<MovingAverageQuat> {
        self.validate()?;
        Ok(MovingAverageQuat {
            window: self.window,
            buf: VecDeque::with_capacity(self.window),
        })
    }
}

/// Moving average of positions.
#[derive(Debug, Clone)]
pub struct MovingAverageVec3 {
    window: usize,
    buf: VecDeque<Vector3<f64>>,
}

impl MovingAverageVec3 {
    /// Adds a sample (time is accepted for a uniform interface; the window counts samples).
    pub fn filter(&mut self, _t: f64, x: &Vector3<f64>) -> Result<Vector3<f64>> {
        quat::check_position(x, "position")?;
        if self.buf.len() == self.window {
            self.buf.pop_front();
        }
        self.buf.push_back(*x);
        let sum: Vector3<f64> = self.buf.iter().sum();
        Ok(sum / self.buf.len() as f64)
    }

    /// Forgets the window.
    pub fn reset(&mut self) {
        self.buf.clear();
    }
}

/// Moving average of unit quaternions.
#[derive(Debug, Clone)]
pub struct MovingAverageQuat {
    window: usize,
    buf: VecDeque<UnitQuaternion<f64>>,
}

impl MovingAverageQuat {
    /// Adds a sample and returns the (unit) average.
    pub fn filter(&mut self, _t: f64, q: &UnitQuaternion<f64>) -> Result<UnitQuaternion<f64>> {
        if !quat::is_finite(q) {
            return Err(PerceptionError::NonFinite {
                what: "orientation",
            });
        }
        let q = quat::normalize_or_identity(q.into_inner());
        if self.buf.len() == self.window {
            self.buf.pop_front();
        }
        self.buf.push_back(q);
        let mut sum = Quaternion::new(0.0, 0.0, 0.0, 0.0);
        for s in &self.buf {
            sum += quat::align(s, &q);
        }
        Ok(quat::normalize_or_identity(sum))
    }

    /// Forgets the window.
    pub fn reset(&mut self) {
        self.buf.clear();
    }
}
