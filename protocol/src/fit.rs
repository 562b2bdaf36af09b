//! Gap fitting: filling missing samples of a trajectory from the samples around the gap.
//!
//! ```text
//!   before (<= 3 delivered)      gap (times to fill)        after (<= 2 received)
//!   o----o----o                  x    x    x                o----o
//!                  GapFitter::fill(before, after, times) -> samples at the x's
//! ```
//!
//! Every method implements [`GapFitter`]; a channel picks one with [`FitMethod`]:
//! - [`HoldLast`]: repeat the last sample (the baseline every teleoperation stack has);
//! - [`Linear`]: straight line between the neighbours, slerp for the orientation;
//! - [`CubicHermite`]: Catmull-Rom tangents from two samples on each side (an outer one out
//!   of time order is left out: its tangent is unbounded), squad for the
//!   orientation;
//! - [`Ar2`]: the state-space AR(2) transition `x_k = c + A1 x_{k-1} + A2 x_{k-2}` of the
//!   Gesture Operational Model, run forward from the samples before the gap and backward
//!   from the samples after it, blended across the gap (forward only when nothing follows).
//!
//! Orientations are unit quaternions `[x, y, z, w]` and are always interpolated on the
//! sphere (slerp or squad), never component-wise. The handful of quaternion functions are
//! written here rather than taken from `nalgebra` to keep this crate dependency-light for
//! the wasm client; they are tested against closed-form rotations.

use serde::{Deserialize, Serialize};

/// One trajectory sample in SI units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Time, seconds.
    pub t: f64,
    /// Position, metres.
    pub p: [f64; 3],
    /// Orientation, unit quaternion `[x, y, z, w]`.
    pub q: [f64; 4],
    /// A scalar carried along (gripper opening, tracking confidence), interpolated linearly.
    pub g: f64,
}

/// A way of filling a gap.
pub trait GapFitter {
    /// Appends one sample per entry of `times` to `out`.
    ///
    /// `before` holds up to three samples preceding the gap (oldest first), `after` up to
    /// two samples following it (oldest first). Either may be empty, not both; with both
    /// empty nothing is appended.
    fn fill(&self, before: &[Sample], after: &[Sample], times: &[f64], out: &mut Vec<Sample>);
}

/// Errors of fitter parameters.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// A coefficient is NaN or infinite.
    #[error("AR(2) coefficient {0} is not finite")]
    NonFinite(&'static str),
    /// The sample period is not positive.
    #[error("AR(2) sample period must be positive, got {0} s")]
    BadPeriod(f64),
}

/// Fitting method of a channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitMethod {
    /// See [`HoldLast`].
    Hold,
    /// See [`Linear`].
    Linear,
    /// See [`CubicHermite`].
    Hermite,
    /// See [`Ar2`].
    Ar2(Ar2),
}

impl FitMethod {
    /// The fitter behind this method.
    pub fn fitter(&self) -> &dyn GapFitter {
        match self {
            FitMethod::Hold => &HoldLast,
            FitMethod::Linear => &Linear,
            FitMethod::Hermite => &CubicHermite,
            FitMethod::Ar2(a) => a,
        }
    }
}

/// Repeats the last sample before the gap (or the first after it).
#[derive(Debug, Clone, Copy, Default)]
pub struct HoldLast;

/// Linear interpolation between the neighbours (slerp for the orientation).
#[derive(Debug, Clone, Copy, Default)]
pub struct Linear;

/// Cubic Hermite (Catmull-Rom) through the neighbours, squad for the orientation.
#[derive(Debug, Clone, Copy, Default)]
pub struct CubicHermite;

/// State-space AR(2) predictor on positions: `x_k = c + A1 x_{k-1} + A2 x_{k-2}` at the
/// sample period `period_s`. Coefficients come from the caller (for instance a model
/// fitted by the perception crate); [`Ar2::constant_velocity`] is `A1 = 2I, A2 = -I`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ar2 {
    /// Transition matrix on `x_{k-1}` (row-major).
    pub a1: [[f64; 3]; 3],
    /// Transition matrix on `x_{k-2}` (row-major).
    pub a2: [[f64; 3]; 3],
    /// Constant term, metres.
    pub c: [f64; 3],
    /// Sample period the coefficients were fitted at, seconds.
    pub period_s: f64,
}

impl Ar2 {
    /// The constant-velocity AR(2) at `period_s`.
    pub fn constant_velocity(period_s: f64) -> Ar2 {
        let i = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        Ar2 {
            a1: i.map(|r| r.map(|v| 2.0 * v)),
            a2: i.map(|r| r.map(|v| -v)),
            c: [0.0; 3],
            period_s,
        }
    }

    /// Validates the coefficients.
    pub fn check(self) -> Result<Ar2, FitError> {
        if !(self.period_s.is_finite() && self.period_s > 0.0) {
            return Err(FitError::BadPeriod(self.period_s));
        }
        let all = |m: &[[f64; 3]; 3]| m.iter().flatten().all(|v| v.is_finite());
        if !all(&self.a1) {
            return Err(FitError::NonFinite("a1"));
        }
        if !all(&self.a2) {
            return Err(FitError::NonFinite("a2"));
        }
        if !self.c.iter().all(|v| v.is_finite()) {
            return Err(FitError::NonFinite("c"));
        }
        Ok(self)
    }

    fn step(&self, x1: [f64; 3], x2: [f64; 3]) -> [f64; 3] {
        let mut out = self.c;
        for (r, o) in out.iter_mut().enumerate() {
            for k in 0..3 {
                *o += self.a1[r][k] * x1[k] + self.a2[r][k] * x2[k];
            }
        }
        out
    }

    /// Runs the recursion from `(x2, x1)` (older, newer, spaced one period) to the
    /// positions at offsets `d` (seconds after `x1`, positive).
    fn run(&self, x2: [f64; 3], x1: [f64; 3], d: &[f64]) -> Vec<[f64; 3]> {
        let mut out = Vec::with_capacity(d.len());
        let (mut a, mut b) = (x2, x1);
        let mut traj = vec![x1];
        let far = d.iter().cloned().fold(0.0f64, f64::max);
        let steps = ((far / self.period_s).ceil() as usize).min(100_000);
        for _ in 0..steps {
            let n = self.step(b, a);
            a = b;
            b = n;
            traj.push(n);
        }
        for &dt in d {
            let x = (dt / self.period_s).max(0.0);
            let i = (x.floor() as usize).min(traj.len() - 1);
            let j = (i + 1).min(traj.len() - 1);
            let f = x - i as f64;
            out.push(lerp3(traj[i], traj[j], f));
        }
        out
    }
}

impl GapFitter for HoldLast {
    fn fill(&self, before: &[Sample], after: &[Sample], times: &[f64], out: &mut Vec<Sample>) {
        let Some(s) = before.last().or(after.first()) else {
            return;
        };
        out.extend(times.iter().map(|&t| Sample { t, ..*s }));
    }
}

fn lerp3(a: [f64; 3], b: [f64; 3], f: f64) -> [f64; 3] {
    [0, 1, 2].map(|i| a[i] + (b[i] - a[i]) * f)
}

fn frac(t0: f64, t1: f64, t: f64) -> f64 {
    if t1 > t0 {
        ((t - t0) / (t1 - t0)).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

impl GapFitter for Linear {
    fn fill(&self, before: &[Sample], after: &[Sample], times: &[f64], out: &mut Vec<Sample>) {
        match (before.last(), after.first()) {
            (Some(a), Some(b)) => out.extend(times.iter().map(|&t| {
                let f = frac(a.t, b.t, t);
                Sample {
                    t,
                    p: lerp3(a.p, b.p, f),
                    q: slerp(a.q, b.q, f),
                    g: a.g + (b.g - a.g) * f,
                }
            })),
            _ => HoldLast.fill(before, after, times, out),
        }
    }
}

impl GapFitter for CubicHermite {
    fn fill(&self, before: &[Sample], after: &[Sample], times: &[f64], out: &mut Vec<Sample>) {
        let (Some(p1), Some(p2)) = (before.last(), after.first()) else {
            return HoldLast.fill(before, after, times, out);
        };
        let p0 = before.len().checked_sub(2).map(|i| &before[i]);
        let p3 = after.get(1);
        let h = p2.t - p1.t;
        if h <= 0.0 {
            return Linear.fill(before, after, times, out);
        }
        let chord = [0, 1, 2].map(|i| (p2.p[i] - p1.p[i]) / h);
        // An outer neighbour counts only in time order (p0 no later than p1, p3 no earlier
        // than p2): then its tangent times h is at most the span of the neighbours. Out of
        // order (a sender's clock stepped back) it could divide by microseconds and throw
        // the fitted sample kilometres away.
        let m1 = match p0 {
            Some(p0) if p0.t <= p1.t => [0, 1, 2].map(|i| (p2.p[i] - p0.p[i]) / (p2.t - p0.t)),
            _ => chord,
        };
        let m2 = match p3 {
            Some(p3) if p3.t >= p2.t => [0, 1, 2].map(|i| (p3.p[i] - p1.p[i]) / (p3.t - p1.t)),
            _ => chord,
        };
        let q0 = p0.map_or(p1.q, |s| s.q);
        let q3 = p3.map_or(p2.q, |s| s.q);
        for &t in times {
            let s = frac(p1.t, p2.t, t);
            let (s2, s3) = (s * s, s * s * s);
            let h00 = 2.0 * s3 - 3.0 * s2 + 1.0;
            let h10 = s3 - 2.0 * s2 + s;
            let h01 = -2.0 * s3 + 3.0 * s2;
            let h11 = s3 - s2;
            let p = [0, 1, 2]
                .map(|i| h00 * p1.p[i] + h10 * h * m1[i] + h01 * p2.p[i] + h11 * h * m2[i]);
            out.push(Sample {
                t,
                p,
                q: squad(q0, p1.q, p2.q, q3, s),
                g: p1.g + (p2.g - p1.g) * s,
            });
        }
    }
}

impl GapFitter for Ar2 {
    fn fill(&self, before: &[Sample], after: &[Sample], times: &[f64], out: &mut Vec<Sample>) {
        let n = before.len();
        if n < 2 {
            return Linear.fill(before, after, times, out);
        }
        let (b2, b1) = (&before[n - 2], &before[n - 1]);
        let mut offsets: Vec<f64> = times.iter().map(|t| t - b1.t).collect();
        if let Some(a) = after.first() {
            offsets.push(a.t - b1.t);
        }
        let fwd = self.run(b2.p, b1.p, &offsets);
        if after.len() < 2 {
            for (i, &t) in times.iter().enumerate() {
                let (p, q, g) = match after.first() {
                    // One sample after: the forecast, with its miss at that sample
                    // corrected linearly across the gap (a bridge).
                    Some(a) => {
                        let f = frac(b1.t, a.t, t);
                        let miss = [0, 1, 2].map(|k| a.p[k] - fwd[times.len()][k]);
                        (
                            [0, 1, 2].map(|k| fwd[i][k] + f * miss[k]),
                            slerp(b1.q, a.q, f),
                            b1.g + (a.g - b1.g) * f,
                        )
                    }
                    None => (fwd[i], b1.q, b1.g),
                };
                out.push(Sample { t, p, q, g });
            }
            return;
        }
        let (a1, a2) = (&after[0], &after[1]);
        let bwd = self.run(
            a2.p,
            a1.p,
            &times.iter().map(|t| a1.t - t).collect::<Vec<_>>(),
        );
        for (i, &t) in times.iter().enumerate() {
            let f = frac(b1.t, a1.t, t);
            out.push(Sample {
                t,
                p: lerp3(fwd[i], bwd[i], f),
                q: slerp(b1.q, a1.q, f),
                g: b1.g + (a1.g - b1.g) * f,
            });
        }
    }
}

// ---- quaternions -------------------------------------------------------------------

fn qdot(a: [f64; 4], b: [f64; 4]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
}

/// Normalizes `q`; the identity when it is degenerate.
pub fn qnormalize(q: [f64; 4]) -> [f64; 4] {
    let n = qdot(q, q).sqrt();
    if n.is_finite() && n > 1e-12 {
        q.map(|c| c / n)
    } else {
        [0.0, 0.0, 0.0, 1.0]
    }
}

/// Hamilton product `a * b` of `[x, y, z, w]` quaternions.
pub fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

fn qconj(q: [f64; 4]) -> [f64; 4] {
    [-q[0], -q[1], -q[2], q[3]]
}

fn qlog(q: [f64; 4]) -> [f64; 3] {
    let v = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
    if v < 1e-12 {
        return [0.0; 3];
    }
    let a = v.atan2(q[3]) / v;
    [q[0] * a, q[1] * a, q[2] * a]
}

fn qexp(v: [f64; 3]) -> [f64; 4] {
    let a = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if a < 1e-12 {
        return [v[0], v[1], v[2], 1.0];
    }
    let s = a.sin() / a;
    [v[0] * s, v[1] * s, v[2] * s, a.cos()]
}

/// Spherical linear interpolation along the shorter arc, `f` in `[0, 1]`.
pub fn slerp(a: [f64; 4], b: [f64; 4], f: f64) -> [f64; 4] {
    let a = qnormalize(a);
    let mut b = qnormalize(b);
    let mut d = qdot(a, b);
    if d < 0.0 {
        b = b.map(|c| -c);
        d = -d;
    }
    if d > 0.9995 {
        return qnormalize([0, 1, 2, 3].map(|i| a[i] + (b[i] - a[i]) * f));
    }
    let th = d.clamp(-1.0, 1.0).acos();
    let s = th.sin();
    let wa = ((1.0 - f) * th).sin() / s;
    let wb = (f * th).sin() / s;
    [0, 1, 2, 3].map(|i| wa * a[i] + wb * b[i])
}

fn align(reference: [f64; 4], q: [f64; 4]) -> [f64; 4] {
    if qdot(reference, q) < 0.0 {
        q.map(|c| -c)
    } else {
        q
    }
}

fn squad_ctrl(prev: [f64; 4], q: [f64; 4], next: [f64; 4]) -> [f64; 4] {
    let inv = qconj(q);
    let l1 = qlog(qmul(inv, next));
    let l0 = qlog(qmul(inv, prev));
    qmul(q, qexp([0, 1, 2].map(|i| -(l1[i] + l0[i]) / 4.0)))
}

/// Spherical quadrangle interpolation between `q1` and `q2` with neighbours `q0`, `q3`
/// (C1-continuous across segments), `f` in `[0, 1]`.
pub fn squad(q0: [f64; 4], q1: [f64; 4], q2: [f64; 4], q3: [f64; 4], f: f64) -> [f64; 4] {
    let q1 = qnormalize(q1);
    let q0 = align(q1, qnormalize(q0));
    let q2 = align(q1, qnormalize(q2));
    let q3 = align(q2, qnormalize(q3));
    let s1 = squad_ctrl(q0, q1, q2);
    let s2 = squad_ctrl(q1, q2, q3);
    let a = slerp(q1, q2, f);
    let b = slerp(s1, s2, f);
    qnormalize(slerp_raw(a, b, 2.0 * f * (1.0 - f)))
}

/// Slerp without the shorter-arc flip (squad's inner interpolation needs it).
fn slerp_raw(a: [f64; 4], b: [f64; 4], f: f64) -> [f64; 4] {
    let d = qdot(a, b).clamp(-1.0, 1.0);
    if d.abs() > 0.9995 {
        return qnormalize([0, 1, 2, 3].map(|i| a[i] + (b[i] - a[i]) * f));
    }
    let th = d.acos();
    let s = th.sin();
    let wa = ((1.0 - f) * th).sin() / s;
    let wb = (f * th).sin() / s;
    [0, 1, 2, 3].map(|i| wa * a[i] + wb * b[i])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(t: f64, x: f64) -> Sample {
        Sample {
            t,
            p: [x, 2.0 * x, -x],
            q: [0.0, 0.0, 0.0, 1.0],
            g: x,
        }
    }

    fn rot_z(a: f64) -> [f64; 4] {
        [0.0, 0.0, (a / 2.0).sin(), (a / 2.0).cos()]
    }

    #[test]
    fn linear_and_hermite_are_exact_on_a_line() {
        let before = [s(0.0, 0.0), s(1.0, 1.0), s(2.0, 2.0)];
        let after = [s(5.0, 5.0), s(6.0, 6.0)];
        for f in [
            &Linear as &dyn GapFitter,
            &CubicHermite,
            &Ar2::constant_velocity(1.0),
        ] {
            let mut out = Vec::new();
            f.fill(&before, &after, &[3.0, 4.0], &mut out);
            assert_eq!(out.len(), 2);
            assert!((out[0].p[0] - 3.0).abs() < 1e-9, "{:?}", out[0]);
            assert!((out[1].p[1] - 8.0).abs() < 1e-9, "{:?}", out[1]);
        }
    }

    #[test]
    fn hermite_follows_a_parabola_better_than_linear() {
        let f = |t: f64| s(t, t * t);
        let before = [f(0.0), f(1.0)];
        let after = [f(4.0), f(5.0)];
        let (mut l, mut h) = (Vec::new(), Vec::new());
        Linear.fill(&before, &after, &[2.5], &mut l);
        CubicHermite.fill(&before, &after, &[2.5], &mut h);
        assert!((h[0].p[0] - 6.25).abs() < (l[0].p[0] - 6.25).abs());
    }

    #[test]
    fn hermite_stays_near_its_neighbours_when_their_times_are_out_of_order() {
        // Before: p0 10 s after p1 and 1 us before p2 made a tangent of 1e5 m/s and a
        // fitted sample 125 km away.
        let before = [s(10.0, 0.0), s(0.0, 0.0)];
        let after = [s(10.000_001, 0.1)];
        let mut out = Vec::new();
        CubicHermite.fill(&before, &after, &[5.0], &mut out);
        assert!((0.0..=0.1).contains(&out[0].p[0]), "{:?}", out[0]);
        // The same on the far side: p3 before p2.
        let before = [s(0.0, 0.0)];
        let after = [s(10.0, 0.1), s(0.000_001, 0.2)];
        out.clear();
        CubicHermite.fill(&before, &after, &[5.0], &mut out);
        assert!((0.0..=0.1).contains(&out[0].p[0]), "{:?}", out[0]);
    }

    #[test]
    fn hold_repeats_the_last_sample() {
        let mut out = Vec::new();
        HoldLast.fill(&[s(0.0, 1.0)], &[s(3.0, 9.0)], &[1.0, 2.0], &mut out);
        assert!(out.iter().all(|o| o.p[0] == 1.0));
        assert_eq!(out[1].t, 2.0);
    }

    #[test]
    fn slerp_and_squad_follow_a_constant_rotation() {
        let q = slerp(rot_z(0.0), rot_z(1.0), 0.25);
        let e = rot_z(0.25);
        assert!(qdot(q, e).abs() > 1.0 - 1e-12);
        // Constant angular velocity: squad reproduces it exactly.
        let q = squad(rot_z(-1.0), rot_z(0.0), rot_z(1.0), rot_z(2.0), 0.5);
        assert!(qdot(q, rot_z(0.5)).abs() > 1.0 - 1e-9, "{q:?}");
        // Sign flips of the inputs do not change the result.
        let q2 = squad(
            rot_z(-1.0).map(|c| -c),
            rot_z(0.0),
            rot_z(1.0).map(|c| -c),
            rot_z(2.0),
            0.5,
        );
        assert!(qdot(q2, rot_z(0.5)).abs() > 1.0 - 1e-9);
    }

    #[test]
    fn ar2_forecasts_without_samples_after() {
        let mut out = Vec::new();
        Ar2::constant_velocity(1.0).fill(&[s(0.0, 0.0), s(1.0, 1.0)], &[], &[2.0, 3.0], &mut out);
        assert!((out[1].p[0] - 3.0).abs() < 1e-9);
    }

    #[test]
    fn ar2_bridges_to_a_single_sample_after_the_gap() {
        let mut out = Vec::new();
        let before = [s(0.0, 0.0), s(1.0, 1.0)];
        Ar2::constant_velocity(1.0).fill(&before, &[s(4.0, 4.0)], &[2.0, 3.0], &mut out);
        assert!(
            (out[0].p[0] - 2.0).abs() < 1e-9 && (out[1].p[0] - 3.0).abs() < 1e-9,
            "{out:?}"
        );
        // A miss at the far end is spread linearly.
        out.clear();
        Ar2::constant_velocity(1.0).fill(&before, &[s(4.0, 7.0)], &[2.0, 3.0], &mut out);
        assert!((out[0].p[0] - 3.0).abs() < 1e-9, "{out:?}");
    }

    #[test]
    fn ar2_check_rejects_bad_coefficients() {
        let mut a = Ar2::constant_velocity(0.01);
        a.a1[0][0] = f64::NAN;
        assert_eq!(a.check(), Err(FitError::NonFinite("a1")));
        assert!(Ar2::constant_velocity(0.0).check().is_err());
    }
}
