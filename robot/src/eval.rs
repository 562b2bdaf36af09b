//! Measurements the `farhand eval` command can print: IK accuracy over the workspace.
//!
//! [`ik_accuracy`] solves a grid of TCP poses covering the workspace box (tool pointing down, plus
//! tilted variants) from the home configuration, checks FK(IK(p)) against p and reports the
//! worst errors. Pure: returns a serialisable report.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

use crate::kinematics::IkSolver;
use crate::model::{ArmModel, Joints};
use crate::state::Workspace;

/// Result of [`ik_accuracy`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IkAccuracyReport {
    /// Poses tried.
    pub samples: usize,
    /// Poses solved within the solver's tolerances.
    pub converged: usize,
    /// Largest |FK(IK(p)) - p| over solved poses (m).
    pub max_position_error_m: f64,
    /// Largest orientation error over solved poses (rad).
    pub max_orientation_error_rad: f64,
    /// Mean solver iterations per pose.
    pub mean_iterations: f64,
    /// Positions (m) of poses that did not converge (at most 32 listed).
    pub failures: Vec<[f64; 3]>,
}

/// The tool-down orientation (TCP z along base -z), turned by `yaw` about base z, then tilted by
/// `tilt` about base x.
pub fn tool_down(yaw: f64, tilt: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), tilt)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI)
}

/// Solve `n`^3 grid points of `ws` for each orientation in `orientations`, seeded from `seed`.
/// `n` is clamped to 2..=50.
pub fn ik_accuracy(
    model: &ArmModel,
    solver: &IkSolver,
    ws: &Workspace,
    n: usize,
    orientations: &[UnitQuaternion<f64>],
    seed: &Joints,
) -> IkAccuracyReport {
    let n = n.clamp(2, 50);
    let mut r = IkAccuracyReport {
        samples: 0,
        converged: 0,
        max_position_error_m: 0.0,
        max_orientation_error_rad: 0.0,
        mean_iterations: 0.0,
        failures: Vec::new(),
    };
    let mut iters = 0usize;
    for rot in orientations {
        for i in 0..n {
            for j in 0..n {
                for k in 0..n {
                    let f = |a: usize, axis: usize| {
                        ws.min[axis] + (ws.max[axis] - ws.min[axis]) * a as f64 / (n - 1) as f64
                    };
                    let p = Vector3::new(f(i, 0), f(j, 1), f(k, 2));
                    let target = Isometry3::from_parts(Translation3::from(p), *rot);
                    r.samples += 1;
                    match solver.solve(model, &target, seed) {
                        Ok(s) => {
                            iters += s.iterations;
                            let got = model.fk(&s.joints);
                            r.converged += 1;
                            r.max_position_error_m = r
                                .max_position_error_m
                                .max((got.translation.vector - p).norm());
                            r.max_orientation_error_rad =
                                r.max_orientation_error_rad.max(got.rotation.angle_to(rot));
                        }
                        Err(_) => {
                            if r.failures.len() < 32 {
                                r.failures.push([p.x, p.y, p.z]);
                            }
                        }
                    }
                }
            }
        }
    }
    r.mean_iterations = if r.converged > 0 {
        iters as f64 / r.converged as f64
    } else {
        0.0
    };
    r
}

/// [`ik_accuracy`] for the committed FH-6 arm over the default workspace: an `n`^3 grid times
/// four tool orientations (down; yawed 0.8 rad; yawed -1.2 rad and tilted 0.25 rad; yawed
/// 0.3 rad and tilted -0.25 rad), seeded from home. This is what `farhand eval robot-ik` prints.
pub fn ik_accuracy_default(n: usize) -> IkAccuracyReport {
    let model = ArmModel::farhand_arm();
    let params = crate::sim::SimParams::default();
    let orientations = [
        tool_down(0.0, 0.0),
        tool_down(0.8, 0.0),
        tool_down(-1.2, 0.25),
        tool_down(0.3, -0.25),
    ];
    ik_accuracy(
        &model,
        &IkSolver::default(),
        &params.workspace,
        n,
        &orientations,
        &params.home,
    )
}
