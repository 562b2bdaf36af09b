//! A filter-independent jump gate for position streams.
//!
//! Tracker glitches (a hand swapped, a wrong finger, a re-detection) show up as a sample
//! several centimetres away from where the hand can be. The gate predicts the next
//! position at constant velocity from the last two accepted samples and rejects a sample
//! farther than `threshold_m + max_accel * dt^2 / 2` from it. A displacement that persists
//! for `max_consecutive` samples is a real relocation and is accepted (the caller should
//! then re-initialise or blend). Right after a reset, a disagreeing second sample replaces
//! the first (which may have been the glitch). The UKF has its own Mahalanobis gate; this
//! one puts the baselines on the same footing.
//!
//! ```text
//!  z_k --> |z_k - (p1 + v dt)| > threshold + a_max dt^2/2 ?  --yes--> reject (count)
//!                                                            --no / count == max --> accept
//! ```

use nalgebra::Vector3;

use crate::error::{PerceptionError, Result, check_positive, param};

/// Parameters of [`JumpGate`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct JumpGateParams {
    /// Distance (m) from the constant-velocity prediction above which a sample is a jump.
    pub threshold_m: f64,
    /// Largest hand acceleration allowed for (m/s^2).
    pub max_accel: f64,
    /// After this many consecutive rejections the sample is accepted as a relocation.
    pub max_consecutive: u32,
    /// Gaps longer than this (s) reset the gate (no prediction across a dropout).
    pub reset_after_s: f64,
}

impl Default for JumpGateParams {
    fn default() -> Self {
        Self {
            threshold_m: 0.012,
            max_accel: 20.0,
            max_consecutive: 8,
            reset_after_s: 0.2,
        }
    }
}

impl JumpGateParams {
    /// Validates and builds the gate.
    pub fn check(&self) -> Result<JumpGate> {
        check_positive("threshold_m", self.threshold_m)?;
        check_positive("max_accel", self.max_accel)?;
        check_positive("reset_after_s", self.reset_after_s)?;
        if self.max_consecutive == 0 || self.max_consecutive > 1000 {
            return Err(param("max_consecutive", "must be in 1..=1000"));
        }
        Ok(JumpGate {
            p: *self,
            last: None,
            prev: None,
            rejects: 0,
        })
    }
}

/// Decision of the gate for one sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GateDecision {
    /// Use the sample.
    Accept,
    /// A jump: skip the sample.
    Reject,
    /// The displacement persisted: use the sample and re-initialise downstream.
    Relocate,
}

/// Constant-velocity jump gate; build it with [`JumpGateParams::check`].
#[derive(Debug, Clone)]
pub struct JumpGate {
    p: JumpGateParams,
    last: Option<(f64, Vector3<f64>)>,
    prev: Option<(f64, Vector3<f64>)>,
    rejects: u32,
}

impl JumpGate {
    /// Forgets the history.
    pub fn reset(&mut self) {
        self.last = None;
        self.prev = None;
        self.rejects = 0;
    }

    /// Classifies the sample `z` at `t`.
    pub fn check_sample(&mut self, t: f64, z: &Vector3<f64>) -> Result<GateDecision> {
        if !t.is_finite() || !crate::quat::vec_finite(z) {
            return Err(PerceptionError::NonFinite { what: "gate input" });
        }
        let Some((t1, p1)) = self.last else {
            self.last = Some((t, *z));
            return Ok(GateDecision::Accept);
        };
        if t < t1 {
            return Err(PerceptionError::TimeWentBackwards { t, last: t1 });
        }
        let dt = t - t1;
        if dt > self.p.reset_after_s {
            self.reset();
            self.last = Some((t, *z));
            return Ok(GateDecision::Accept);
        }
        let v = match self.prev {
            Some((t0, p0)) if t1 > t0 => (p1 - p0) / (t1 - t0),
            _ => Vector3::zeros(),
        };
        let pred = p1 + v * dt;
        let limit = self.p.threshold_m + 0.5 * self.p.max_accel * dt * dt;
        if (z - pred).norm() > limit {
            if self.prev.is_none() {
                // only one sample since the last reset: it may have been the glitch, so
                // the newer sample replaces it
                self.last = Some((t, *z));
                self.rejects = 0;
                return Ok(GateDecision::Relocate);
            }
            self.rejects += 1;
            if self.rejects >= self.p.max_consecutive {
                self.reset();
                self.last = Some((t, *z));
                return Ok(GateDecision::Relocate);
            }
            return Ok(GateDecision::Reject);
        }
        self.rejects = 0;
        self.prev = self.last;
        self.last = Some((t, *z));
        Ok(GateDecision::Accept)
    }
}
