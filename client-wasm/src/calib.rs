//! The calibration flow (coordinate registration, Du et al. section II): touch four known
//! points with the right index fingertip; the server solves the rigid transform.
//!
//! ```text
//!   start() -> Touching(0) --hold still DWELL_US (or record())--> sample 0 sent
//!           -> Touching(1) ... Touching(3) --> Waiting --CalibrationResult--> Done(result)
//! ```
//!
//! A sample is taken when the fingertip has stayed within [`DWELL_RADIUS_M`] of where it
//! was for [`DWELL_US`], or when the operator presses "record" (desktop, or a pinch). The
//! targets are the corners of the task plate's top surface in the robot base frame; the
//! measured points are fingertip positions in the client's reference space.

use farhand_protocol::message::{CalibrationResult, CalibrationSample};

use crate::scene::plate_corners;

/// How long the fingertip must stay put to take a sample.
pub const DWELL_US: u64 = 1_000_000;
/// How still "put" is.
pub const DWELL_RADIUS_M: f32 = 0.01;

/// Where the flow is.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum CalibState {
    /// Not calibrating.
    Idle,
    /// Waiting for the fingertip on target `index`.
    Touching {
        /// Target index.
        index: u8,
    },
    /// All samples sent; waiting for the server's answer.
    Waiting,
    /// The server answered.
    Done {
        /// The server's answer.
        result: CalibrationResult,
    },
}

/// The calibration flow.
#[derive(Debug)]
pub struct Calibration {
    targets: Vec<[f32; 3]>,
    state: CalibState,
    anchor: Option<([f32; 3], u64)>,
    measured: Vec<[f32; 3]>,
}

impl Default for Calibration {
    fn default() -> Self {
        Self::new(plate_corners().to_vec())
    }
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

impl Calibration {
    /// A flow over these targets (robot base frame, metres; at most 255).
    pub fn new(mut targets: Vec<[f32; 3]>) -> Self {
        targets.truncate(255);
        Calibration {
            targets,
            state: CalibState::Idle,
            anchor: None,
            measured: Vec::new(),
        }
    }

    /// The targets.
    pub fn targets(&self) -> &[[f32; 3]] {
        &self.targets
    }

    /// Where the flow is.
    pub fn state(&self) -> &CalibState {
        &self.state
    }

    /// Fingertip positions recorded so far (client space).
    pub fn measured(&self) -> &[[f32; 3]] {
        &self.measured
    }

    /// Starts (or restarts) the flow.
    pub fn start(&mut self) {
        self.measured.clear();
        self.anchor = None;
        self.state = if self.targets.is_empty() {
            CalibState::Idle
        } else {
            CalibState::Touching { index: 0 }
        };
    }

    /// Cancels the flow.
    pub fn cancel(&mut self) {
        self.state = CalibState::Idle;
        self.anchor = None;
    }

    /// Feeds the fingertip position; returns a sample when the dwell completes.
    pub fn fingertip(&mut self, now_us: u64, tip: [f32; 3]) -> Option<CalibrationSample> {
        let CalibState::Touching { .. } = self.state else {
            return None;
        };
        if tip.iter().any(|c| !c.is_finite()) {
            self.anchor = None;
            return None;
        }
        match self.anchor {
            Some((a, since)) if dist(a, tip) <= DWELL_RADIUS_M => {
                if now_us.saturating_sub(since) >= DWELL_US {
                    return self.record(now_us, tip);
                }
                None
            }
            _ => {
                self.anchor = Some((tip, now_us));
                None
            }
        }
    }

    /// Takes a sample at `tip` now (the operator pressed "record").
    pub fn record(&mut self, _now_us: u64, tip: [f32; 3]) -> Option<CalibrationSample> {
        let CalibState::Touching { index } = self.state else {
            return None;
        };
        if tip.iter().any(|c| !c.is_finite()) {
            return None;
        }
        let i = usize::from(index);
        self.measured.push(tip);
        self.anchor = None;
        let total = self.targets.len() as u8;
        self.state = if i + 1 < self.targets.len() {
            CalibState::Touching { index: index + 1 }
        } else {
            CalibState::Waiting
        };
        Some(CalibrationSample {
            index,
            total,
            measured: tip,
            target: self.targets[i],
        })
    }

    /// The server's answer.
    pub fn on_result(&mut self, result: CalibrationResult) {
        self.state = CalibState::Done { result };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn targets() -> Vec<[f32; 3]> {
        vec![
            [0.3, 0.25, 0.05],
            [0.6, 0.25, 0.05],
            [0.6, -0.25, 0.05],
            [0.3, -0.25, 0.05],
        ]
    }

    #[test]
    fn dwell_collects_four_samples_in_order() {
        let mut c = Calibration::new(targets());
        assert_eq!(c.fingertip(0, [0.0; 3]), None, "idle flow ignores the hand");
        c.start();
        let mut samples = Vec::new();
        let mut t = 0;
        for k in 0..4 {
            let p = [k as f32 * 0.2, 1.0, -0.5];
            // moving hand: no sample
            for j in 0..5 {
                t += 100_000;
                let q = [p[0] + 0.05 * j as f32, p[1], p[2]];
                assert_eq!(c.fingertip(t, q), None);
            }
            // still (within 5 mm jitter) for a second: one sample
            let start = t;
            while t - start <= DWELL_US + 50_000 {
                t += 50_000;
                let jitter = if (t / 50_000) % 2 == 0 { 0.004 } else { -0.004 };
                if let Some(s) = c.fingertip(t, [p[0] + 0.2 + jitter, p[1], p[2]]) {
                    samples.push(s);
                    break;
                }
            }
        }
        assert_eq!(samples.len(), 4);
        for (i, s) in samples.iter().enumerate() {
            assert_eq!(usize::from(s.index), i);
            assert_eq!(s.total, 4);
            assert_eq!(s.target, targets()[i]);
        }
        assert_eq!(c.state(), &CalibState::Waiting);
        assert_eq!(c.fingertip(t + 10 * DWELL_US, [0.0; 3]), None);
        c.on_result(CalibrationResult {
            ok: true,
            points: 4,
            residual_mm: 2.5,
            rotation: [0.0, 0.0, 0.0, 1.0],
            translation: [0.0; 3],
            reason: String::new(),
        });
        assert!(matches!(c.state(), CalibState::Done { result } if result.residual_mm == 2.5));
    }

    #[test]
    fn manual_record_and_restart() {
        let mut c = Calibration::new(targets());
        c.start();
        let s = c.record(0, [1.0, 2.0, 3.0]).unwrap();
        assert_eq!((s.index, s.measured), (0, [1.0, 2.0, 3.0]));
        assert_eq!(c.record(0, [f32::NAN, 0.0, 0.0]), None);
        c.start();
        assert!(c.measured().is_empty());
        assert_eq!(c.state(), &CalibState::Touching { index: 0 });
        c.cancel();
        assert_eq!(c.record(0, [0.0; 3]), None);
    }

    #[test]
    fn default_targets_are_the_plate_corners() {
        let c = Calibration::default();
        assert_eq!(c.targets().len(), 4);
        assert!(c.targets().iter().all(|t| (t[2] - 0.05).abs() < 1e-6));
    }
}
