//! Seeded generator of synthetic teleoperation gestures: 3-D palm and index-fingertip
//! trajectories (6 values a frame, metres, headset frame: x right, y up, −z forward) with
//! per-person variation and tracker noise.
//!
//! ```text
//!  seed ─► person (origin, hand length, speed, amplitude, yaw of the gesture plane)
//!       ─► repetition (±10 % duration and size, ±2 cm origin)
//!       ─► gesture path p(u), fingertip offset f(u), u ∈ [0,1] along a minimum-jerk profile
//!       ─► rotate by yaw, add origin, then a 0.6 s hold, then N(0, noise_sd²) tracker noise
//! ```
//!
//! Classes, in label order: see [`GESTURES`].

use nalgebra::DMatrix;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::data::Dataset;
use crate::error::{MotionError, Result};

/// The teleoperation gestures, in label order.
pub const GESTURES: [&str; 9] = [
    "swipe_left",
    "swipe_right",
    "swipe_up",
    "swipe_down",
    "circle_cw",
    "circle_ccw",
    "wave",
    "stop",
    "come_here",
];

/// Generator parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthParams {
    /// Number of people.
    pub persons: usize,
    /// Repetitions of every gesture by every person.
    pub reps: usize,
    /// Frame rate in Hz.
    pub fps: f64,
    /// Standard deviation of the tracker noise, metres.
    pub noise_sd: f64,
}

impl Default for SynthParams {
    fn default() -> Self {
        Self {
            persons: 8,
            reps: 3,
            fps: 30.0,
            noise_sd: 0.002,
        }
    }
}

impl SynthParams {
    /// Validates the parameters (at most 10 000 people, 1 000 repetitions, 1-1000 Hz).
    pub fn check(&self) -> Result<()> {
        if self.persons == 0 || self.persons > 10_000 || self.reps == 0 || self.reps > 1_000 {
            return Err(MotionError::InvalidParam(
                "persons must be in 1..=10000 and reps in 1..=1000".into(),
            ));
        }
        if !(self.fps.is_finite() && (1.0..=1000.0).contains(&self.fps)) {
            return Err(MotionError::InvalidParam("fps must be in [1, 1000]".into()));
        }
        if !(self.noise_sd.is_finite() && self.noise_sd >= 0.0) {
            return Err(MotionError::InvalidParam(
                "noise_sd must be finite and >= 0".into(),
            ));
        }
        Ok(())
    }
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * core::f64::consts::PI * u2).cos()
}

fn uni(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// Minimum-jerk position profile on [0, 1].
fn mj(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
}

struct Person {
    origin: [f64; 3],
    hand: f64,
    speed: f64,
    amp: f64,
    yaw: f64,
}

/// Palm path and fingertip offset (local frame, relative to the origin) of gesture `g` at
/// phase `u` ∈ [0, 1].
fn pose(g: usize, u: f64, amp: f64, hand: f64) -> ([f64; 3], [f64; 3]) {
    use core::f64::consts::PI;
    let s = mj(u);
    // Fingertip offset: pointing up, rotated about x (toward the user, +z) by `curl` and about
    // z (sideways) by `tilt`.
    let finger = |curl: f64, tilt: f64| {
        [
            -hand * tilt.sin() * curl.cos(),
            hand * tilt.cos() * curl.cos(),
            hand * curl.sin(),
        ]
    };
    match g {
        0 | 1 => {
            let dir = if g == 0 { -1.0 } else { 1.0 };
            let a = 0.35 * amp;
            (
                [dir * a * (s - 0.5), -0.03 * amp * (PI * s).sin(), 0.0],
                finger(0.0, -dir * 0.3 * (PI * u).sin()),
            )
        }
        2 | 3 => {
            let dir = if g == 2 { 1.0 } else { -1.0 };
            let a = 0.3 * amp;
            (
                [0.0, dir * a * (s - 0.5), 0.03 * amp * (PI * s).sin()],
                finger(dir * 0.25 * (PI * u).sin(), 0.0),
            )
        }
        4 | 5 => {
            // Clockwise as the operator sees it (looking along −z): the angle decreases.
            let dir = if g == 4 { -1.0 } else { 1.0 };
            let r = 0.12 * amp;
            let th = PI / 2.0 + dir * 2.0 * PI * (0.3 * u + 0.7 * s);
            (
                [r * th.cos(), r * th.sin() - r, 0.0],
                finger(0.0, -dir * 0.15 * (2.0 * PI * u).sin()),
            )
        }
        6 => {
            let cycles = 2.5;
            let ph = 2.0 * PI * cycles * u;
            let env = (4.0 * u).min(4.0 * (1.0 - u)).min(1.0);
            (
                [0.08 * amp * env * ph.sin(), 0.0, 0.0],
                finger(0.0, 0.35 * env * (ph + 0.5).sin()),
            )
        }
        7 => (
            [0.0, 0.02 * amp * s, -0.15 * amp * s],
            finger(-0.8 * (1.0 - s), 0.0),
        ),
        _ => {
            let curl = 1.2 * (1.0 - (2.0 * PI * 2.0 * u).cos()) / 2.0;
            ([0.0, 0.0, 0.03 * amp * s], finger(curl, 0.0))
        }
    }
}

/// Base duration in seconds of each gesture at speed 1.
const DURATION: [f64; 9] = [0.9, 0.9, 0.9, 0.9, 1.5, 1.5, 1.2, 0.8, 1.4];
/// Hold after the gesture, seconds.
const HOLD: f64 = 0.6;

/// Generates `persons × reps × 9` labelled sequences (rows = frames; columns = palm x, y, z,
/// fingertip x, y, z). The same parameters and seed give the same data.
pub fn generate(params: &SynthParams, seed: u64) -> Result<Dataset> {
    params.check()?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut ds = Dataset {
        class_names: GESTURES.iter().map(|s| s.to_string()).collect(),
        ..Dataset::default()
    };
    for _ in 0..params.persons {
        let person = Person {
            origin: [
                uni(&mut rng, -0.15, 0.15),
                uni(&mut rng, 1.15, 1.45),
                uni(&mut rng, -0.45, -0.3),
            ],
            hand: 0.09 * uni(&mut rng, 0.85, 1.15),
            speed: uni(&mut rng, 0.8, 1.25),
            amp: uni(&mut rng, 0.8, 1.2),
            yaw: uni(&mut rng, -0.2, 0.2),
        };
        for _ in 0..params.reps {
            for g in 0..GESTURES.len() {
                let dur = DURATION[g] / person.speed * uni(&mut rng, 0.9, 1.1);
                let amp = person.amp * uni(&mut rng, 0.9, 1.1);
                let o: Vec<f64> = person
                    .origin
                    .iter()
                    .map(|v| v + uni(&mut rng, -0.02, 0.02))
                    .collect();
                let n_move = (dur * params.fps).round() as usize + 1;
                let n = n_move + (HOLD * params.fps).round() as usize;
                let (cy, sy) = (person.yaw.cos(), person.yaw.sin());
                let mut x = DMatrix::<f64>::zeros(n, 6);
                for t in 0..n {
                    let u = (t as f64 / (n_move - 1).max(1) as f64).min(1.0);
                    let (p, f) = pose(g, u, amp, person.hand);
                    for (k, v) in [p, [p[0] + f[0], p[1] + f[1], p[2] + f[2]]]
                        .iter()
                        .enumerate()
                    {
                        // Yaw about the vertical axis.
                        let (rx, rz) = (cy * v[0] + sy * v[2], -sy * v[0] + cy * v[2]);
                        x[(t, 3 * k)] = o[0] + rx + params.noise_sd * gauss(&mut rng);
                        x[(t, 3 * k + 1)] = o[1] + v[1] + params.noise_sd * gauss(&mut rng);
                        x[(t, 3 * k + 2)] = o[2] + rz + params.noise_sd * gauss(&mut rng);
                    }
                }
                ds.series.push(x);
                ds.labels.push(g);
            }
        }
    }
    Ok(ds)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_data_and_gestures_do_what_they_say() {
        let p = SynthParams {
            persons: 2,
            reps: 1,
            noise_sd: 0.0,
            ..SynthParams::default()
        };
        let a = generate(&p, 5).unwrap();
        assert_eq!(a, generate(&p, 5).unwrap());
        assert_ne!(a, generate(&p, 6).unwrap());
        assert_eq!(a.len(), 18);
        let disp = |i: usize, d: usize| {
            let x = &a.series[i];
            x[(x.nrows() - 1, d)] - x[(0, d)]
        };
        // swipe_left moves the palm towards −x (yaw is at most 0.2 rad), swipe_up towards +y,
        // stop forwards (−z); a circle returns to its start.
        assert!(disp(0, 0) < -0.2);
        assert!(disp(1, 0) > 0.2);
        assert!(disp(2, 1) > 0.2);
        assert!(disp(3, 1) < -0.2);
        assert!(disp(7, 2) < -0.1);
        assert!(disp(4, 0).abs() < 1e-9 && disp(4, 1).abs() < 1e-9);
        // Clockwise: from the top the palm first moves right (+x).
        let c = &a.series[4];
        assert!(c[(5, 0)] > c[(0, 0)]);
        let cc = &a.series[5];
        assert!(cc[(5, 0)] < cc[(0, 0)]);
        assert!(SynthParams { fps: 0.0, ..p }.check().is_err());
    }
}
