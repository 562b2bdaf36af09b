//! Forward kinematics, the geometric Jacobian and a damped-least-squares inverse kinematics.
//!
//! ```text
//!   q (6) --FK--> joint frames --> TCP pose (Isometry3, base frame)
//!   target pose, seed q --IK (Levenberg-Marquardt DLS, limits clamped each step)--> q
//!        \__ fails from the seed? retry from a few fixed seeds, keep the one nearest the seed
//! ```
//!
//! Why our own solver instead of the `k` crate: `k` 0.32 pins nalgebra 0.30 and urdf-rs 0.9 while
//! the workspace uses nalgebra 0.35 and urdf-rs 0.10, so it would bring a second copy of both and
//! conversions at every call. A 6-joint chain needs only a 6x6 Jacobian; damped least squares on
//! nalgebra's fixed-size matrices is short, allocation-free and builds for wasm32.

use nalgebra::{Isometry3, Matrix6, Point3, UnitQuaternion, Vector3, Vector6};

use crate::error::IkError;
use crate::model::{ArmModel, DOF, Joints};

/// Pose of every movable joint frame (after its rotation) and of the TCP, base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainFrames {
    /// Frame of joint i's child link, i = 0..6.
    pub links: [Isometry3<f64>; DOF],
    /// Tool centre point.
    pub tcp: Isometry3<f64>,
}

impl ArmModel {
    /// Forward kinematics: the TCP pose in the base frame.
    pub fn fk(&self, q: &Joints) -> Isometry3<f64> {
        self.frames(q).tcp
    }

    /// Forward kinematics of every link frame of the chain (for drawing the arm).
    pub fn frames(&self, q: &Joints) -> ChainFrames {
        let mut t = *self.base_offset();
        let mut links = [Isometry3::identity(); DOF];
        for (i, (j, qi)) in self.joints().iter().zip(q).enumerate() {
            t = t * j.origin * UnitQuaternion::from_axis_angle(&j.axis, *qi);
            links[i] = t;
        }
        ChainFrames {
            links,
            tcp: t * self.tool_offset(),
        }
    }

    /// Geometric Jacobian at `q` for the TCP: rows 0-2 linear velocity, rows 3-5 angular
    /// velocity, both in the base frame.
    pub fn jacobian(&self, q: &Joints) -> (Matrix6<f64>, Isometry3<f64>) {
        let f = self.frames(q);
        let p = f.tcp.translation.vector;
        let mut jac = Matrix6::zeros();
        for (i, j) in self.joints().iter().enumerate() {
            let frame = f.links[i];
            let z = frame.rotation * j.axis.into_inner();
            let o = frame.translation.vector;
            let lin = z.cross(&(p - o));
            for r in 0..3 {
                jac[(r, i)] = lin[r];
                jac[(r + 3, i)] = z[r];
            }
        }
        (jac, f.tcp)
    }
}

/// 6-vector pose error (position m, rotation vector rad), base frame, from `current` to `target`.
pub fn pose_error(current: &Isometry3<f64>, target: &Isometry3<f64>) -> Vector6<f64> {
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

/// Parameters of the IK solver (`IkParams -> check() -> IkSolver -> solve`).
#[derive(Debug, Clone, PartialEq)]
pub struct IkParams {
    /// Iterations per seed.
    pub max_iterations: usize,
    /// Position tolerance (m).
    pub position_tolerance: f64,
    /// Orientation tolerance (rad).
    pub orientation_tolerance: f64,
    /// Initial damping λ of the Levenberg-Marquardt step.
    pub initial_damping: f64,
    /// Largest joint change per iteration (rad).
    pub max_step: f64,
    /// Length (m) that converts rotation error to position error when weighting the two.
    pub rotation_scale: f64,
    /// Extra seeds tried, in order, when the caller's seed does not converge.
    pub extra_seeds: Vec<Joints>,
}

impl Default for IkParams {
    fn default() -> Self {
        Self {
            max_iterations: 60,
            position_tolerance: 1e-6,
            orientation_tolerance: 1e-5,
            initial_damping: 1e-3,
            max_step: 0.4,
            rotation_scale: 0.2,
            extra_seeds: vec![
                [0.0, 0.2, 0.6, 0.0, 0.77, 0.0],
                [0.0, 0.5, 0.9, 0.0, 0.17, 0.0],
                [0.0, -0.2, 0.9, 0.0, 0.87, 0.0],
                [0.0, 0.3, 0.3, 0.0, 0.97, 0.0],
                [0.0, 0.6, 0.2, 0.0, 0.77, 0.0],
                // the wrist bent the other way: targets close to the base at table height
                // (x 0.20-0.23 m, z under 2 cm, tool nearly straight down), where descents
                // from the seeds above stop a few millimetres short
                [0.0, 0.9, 0.9, 0.0, -0.3, 0.0],
                [0.0, 0.6, 1.2, 0.0, -0.6, 0.0],
                [0.0, 1.0, 0.6, 0.0, -0.2, 0.0],
            ],
        }
    }
}

impl IkParams {
    /// Validate the parameters.
    pub fn check(self) -> Result<IkSolver, IkError> {
        let bad = |m: &str| Err(IkError::InvalidParams(m.to_owned()));
        if self.max_iterations == 0 || self.max_iterations > 10_000 {
            return bad("max_iterations must be in 1..=10000");
        }
        for (v, n) in [
            (self.position_tolerance, "position_tolerance"),
            (self.orientation_tolerance, "orientation_tolerance"),
            (self.initial_damping, "initial_damping"),
            (self.max_step, "max_step"),
            (self.rotation_scale, "rotation_scale"),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(&format!("{n} must be finite and positive"));
            }
        }
        if self.extra_seeds.len() > 64 {
            return bad("at most 64 extra seeds");
        }
        if self.extra_seeds.iter().flatten().any(|v| !v.is_finite()) {
            return bad("extra seeds must be finite");
        }
        Ok(IkSolver { p: self })
    }
}

/// A validated IK solver.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct IkSolver {
    p: IkParams,
}

/// A converged IK solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// Joint positions, inside the limits.
    pub joints: Joints,
    /// Iterations used (all seeds).
    pub iterations: usize,
    /// Remaining position error (m).
    pub position_error: f64,
    /// Remaining orientation error (rad).
    pub orientation_error: f64,
}

impl IkSolver {
    /// The parameters in use.
    pub fn params(&self) -> &IkParams {
        &self.p
    }

    /// Solve for `target` (TCP pose, base frame), starting from `seed` (normally the current
    /// joints). The answer respects the joint limits. When the seed does not converge, the extra
    /// seeds are tried and the converged answer nearest to `seed` is returned.
    pub fn solve(
        &self,
        model: &ArmModel,
        target: &Isometry3<f64>,
        seed: &Joints,
    ) -> Result<IkSolution, IkError> {
        let t = target.translation.vector;
        let r = target.rotation.coords;
        if !(t.iter().all(|v| v.is_finite()) && r.iter().all(|v| v.is_finite())) {
            return Err(IkError::NonFinite);
        }
        let seed = if seed.iter().all(|v| v.is_finite()) {
            model.clamp(seed)
        } else {
            [0.0; DOF]
        };
        let mut total = 0;
        let mut best_err = (f64::INFINITY, f64::INFINITY);
        let mut best: Option<IkSolution> = None;
        let seeds = std::iter::once(seed).chain(self.p.extra_seeds.iter().map(|s| model.clamp(s)));
        for (k, s) in seeds.enumerate() {
            let (q, it, pe, oe) = self.descend(model, target, s);
            total += it;
            if pe <= self.p.position_tolerance && oe <= self.p.orientation_tolerance {
                let sol = IkSolution {
                    joints: q,
                    iterations: total,
                    position_error: pe,
                    orientation_error: oe,
                };
                if k == 0 {
                    return Ok(sol);
                }
                let d = dist(&q, &seed);
                if best.is_none_or(|b| d < dist(&b.joints, &seed)) {
                    best = Some(sol);
                }
            } else if pe + oe * self.p.rotation_scale
                < best_err.0 + best_err.1 * self.p.rotation_scale
            {
                best_err = (pe, oe);
            }
        }
        match best {
            Some(mut b) => {
                b.iterations = total;
                Ok(b)
            }
            None => Err(IkError::NotConverged {
                position_error_m: best_err.0,
                orientation_error_rad: best_err.1,
            }),
        }
    }

    /// Levenberg-Marquardt descent from one seed: returns (q, iterations, pos err, rot err).
    fn descend(
        &self,
        model: &ArmModel,
        target: &Isometry3<f64>,
        mut q: Joints,
    ) -> (Joints, usize, f64, f64) {
        let w = 1.0 / self.p.rotation_scale;
        let weights = Vector6::new(1.0, 1.0, 1.0, w, w, w);
        let (mut jac, mut cur) = model.jacobian(&q);
        let mut e = pose_error(&cur, target);
        let mut cost = e.component_mul(&weights).norm_squared();
        let mut lambda = self.p.initial_damping;
        let mut it = 0;
        while it < self.p.max_iterations {
            let (pe, oe) = split_norms(&e);
            if pe <= self.p.position_tolerance && oe <= self.p.orientation_tolerance {
                return (q, it, pe, oe);
            }
            it += 1;
            let mut jw = jac;
            for r in 0..6 {
                for c in 0..6 {
                    jw[(r, c)] *= weights[r];
                }
            }
            let ew = e.component_mul(&weights);
            let jtj = jw.transpose() * jw;
            let jte = jw.transpose() * ew;
            let mut accepted = false;
            for _ in 0..8 {
                let a = jtj + Matrix6::identity() * lambda;
                let Some(chol) = a.cholesky() else {
                    lambda *= 10.0;
                    continue;
                };
                let mut dq = chol.solve(&jte);
                let m = dq.amax();
                if m > self.p.max_step {
                    dq *= self.p.max_step / m;
                }
                let mut qn = q;
                for (i, v) in qn.iter_mut().enumerate() {
                    *v = model.joints()[i].clamp(*v + dq[i]);
                }
                let (jn, cn) = model.jacobian(&qn);
                let en = pose_error(&cn, target);
                let costn = en.component_mul(&weights).norm_squared();
                if costn < cost {
                    q = qn;
                    jac = jn;
                    cur = cn;
                    e = en;
                    cost = costn;
                    lambda = (lambda * 0.3).max(1e-9);
                    accepted = true;
                    break;
                }
                lambda *= 8.0;
            }
            if !accepted {
                break;
            }
        }
        let _ = cur;
        let (pe, oe) = split_norms(&e);
        (q, it, pe, oe)
    }
}

fn split_norms(e: &Vector6<f64>) -> (f64, f64) {
    (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm())
}

fn dist(a: &Joints, b: &Joints) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>()
}

/// TCP position of a pose as a point (convenience for callers working with points).
pub fn position(p: &Isometry3<f64>) -> Point3<f64> {
    Point3::from(p.translation.vector)
}

/// Unit vector along `v`, or `None` when it is (near) zero or not finite.
pub fn unit(v: Vector3<f64>) -> Option<Vector3<f64>> {
    // scaled first, so a huge finite vector ([1e300, 1e300, 0]) has a direction too
    let m = v.amax();
    if !(v.iter().all(|x| x.is_finite()) && m > 0.0) {
        return None;
    }
    let w = v / m;
    let n = w.norm();
    (m * n > 1e-12).then(|| w / n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jacobian_matches_finite_differences() {
        let m = ArmModel::farhand_arm();
        let q = [0.3, 0.2, 0.5, -0.4, 0.8, 0.1];
        let (j, p0) = m.jacobian(&q);
        let h = 1e-7;
        for i in 0..DOF {
            let mut q2 = q;
            q2[i] += h;
            let e = pose_error(&p0, &m.fk(&q2)) / h;
            for r in 0..6 {
                assert!(
                    (e[r] - j[(r, i)]).abs() < 1e-5,
                    "J[{r},{i}] {} vs {}",
                    j[(r, i)],
                    e[r]
                );
            }
        }
    }

    #[test]
    fn zero_pose_geometry() {
        let m = ArmModel::farhand_arm();
        let p = m.fk(&[0.0; DOF]).translation.vector;
        // shoulder 0.35 + upper arm 0.40 + elbow offset 0.05; forearm 0.10 + 0.30 + wrist 0.08
        // + flange 0.01 + tool 0.11 along +x
        assert!((p - Vector3::new(0.60, 0.0, 0.80)).norm() < 1e-9, "{p}");
    }

    #[test]
    fn bad_params_rejected() {
        assert!(
            IkParams {
                max_iterations: 0,
                ..Default::default()
            }
            .check()
            .is_err()
        );
        assert!(
            IkParams {
                position_tolerance: f64::NAN,
                ..Default::default()
            }
            .check()
            .is_err()
        );
    }
}
