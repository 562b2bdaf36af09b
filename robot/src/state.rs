//! Plain data at the crate's edge: poses, the workspace box, the gripper and the state snapshot.
//!
//! All fields are SI (metres, radians, seconds) in the base frame (REP 103); the only millimetre
//! field is [`RobotStatus::ee_mm`], named so.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::SimError;
use crate::model::Joints;
use crate::scene::Contact;

/// A pose: position (m) and unit quaternion `[x, y, z, w]`, base frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position (m).
    pub position: [f64; 3],
    /// Orientation as a unit quaternion `[x, y, z, w]`.
    pub quaternion: [f64; 4],
}

impl Pose {
    /// A pose from a position and a quaternion `[x, y, z, w]` (normalised here).
    pub fn new(position: [f64; 3], quaternion: [f64; 4]) -> Self {
        Self {
            position,
            quaternion,
        }
    }

    /// Convert to an isometry; `None` if a number is not finite or the quaternion is zero or
    /// so large that its norm is not finite.
    pub fn to_isometry(&self) -> Option<Isometry3<f64>> {
        let [x, y, z] = self.position;
        let [qx, qy, qz, qw] = self.quaternion;
        if ![x, y, z, qx, qy, qz, qw].iter().all(|v| v.is_finite()) {
            return None;
        }
        let q = Quaternion::new(qw, qx, qy, qz);
        // A norm that overflows (components near f64::MAX) would normalise to zero.
        let n = q.norm();
        if !(n.is_finite() && n >= 1e-9) {
            return None;
        }
        Some(Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_quaternion(q),
        ))
    }
}

impl From<&Isometry3<f64>> for Pose {
    fn from(i: &Isometry3<f64>) -> Self {
        let t = i.translation.vector;
        let q = i.rotation.coords;
        Self {
            position: [t.x, t.y, t.z],
            quaternion: [q.x, q.y, q.z, q.w],
        }
    }
}

impl From<Isometry3<f64>> for Pose {
    fn from(i: Isometry3<f64>) -> Self {
        Self::from(&i)
    }
}

/// An axis-aligned box in the base frame that the tool centre point must stay inside (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Workspace {
    /// Lower corner (m).
    pub min: [f64; 3],
    /// Upper corner (m).
    pub max: [f64; 3],
}

impl Default for Workspace {
    /// The FH-6 workspace: x 0.20..0.62, y -0.30..0.30, z 0.00..0.40 m (in front of the base,
    /// covering the task plates, kept inside 90 % of the wrist reach).
    fn default() -> Self {
        Self {
            min: [0.20, -0.30, 0.0],
            max: [0.62, 0.30, 0.40],
        }
    }
}

impl Workspace {
    /// Check that the box is finite and non-empty.
    pub fn check(&self) -> Result<(), SimError> {
        let ok = (0..3).all(|i| {
            self.min[i].is_finite() && self.max[i].is_finite() && self.min[i] < self.max[i]
        });
        if ok {
            Ok(())
        } else {
            Err(SimError::InvalidParams(
                "workspace box must be finite with min < max".into(),
            ))
        }
    }

    /// Whether `p` (m) is inside the box, with `tol` (m) slack on every face.
    pub fn contains(&self, p: &Vector3<f64>, tol: f64) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] - tol && p[i] <= self.max[i] + tol)
    }

    /// Centre of the box (m).
    pub fn centre(&self) -> [f64; 3] {
        [0, 1, 2].map(|i| (self.min[i] + self.max[i]) / 2.0)
    }
}

/// Gripper positions of the paper's tasks (and of the rock-paper-scissors game).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum GripperCommand {
    /// Fully open.
    Open,
    /// Half open.
    Half,
    /// Closed.
    Close,
}

/// Gripper parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GripperParams {
    /// Finger opening when open (m).
    pub max_opening: f64,
    /// Finger speed (m/s): open to closed takes `max_opening / speed`.
    pub speed: f64,
}

impl Default for GripperParams {
    /// 80 mm stroke in 0.8 s, like a small electric parallel gripper.
    fn default() -> Self {
        Self {
            max_opening: 0.08,
            speed: 0.1,
        }
    }
}

/// State of the gripper.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GripperState {
    /// Current opening (m).
    pub opening: f64,
    /// Opening it is moving to (m).
    pub target: f64,
    /// Last command given.
    pub command: GripperCommand,
}

impl GripperState {
    /// Open gripper at rest.
    pub fn open(p: &GripperParams) -> Self {
        Self {
            opening: p.max_opening,
            target: p.max_opening,
            command: GripperCommand::Open,
        }
    }

    /// Set a new target.
    pub fn command(&mut self, p: &GripperParams, c: GripperCommand) {
        self.command = c;
        self.target = match c {
            GripperCommand::Open => p.max_opening,
            GripperCommand::Half => p.max_opening / 2.0,
            GripperCommand::Close => 0.0,
        };
    }

    /// Advance by `dt` seconds at the gripper speed.
    pub fn step(&mut self, p: &GripperParams, dt: f64) {
        let d = self.target - self.opening;
        let m = p.speed * dt;
        self.opening += d.clamp(-m, m);
    }

    /// Whether the fingers are still travelling.
    pub fn moving(&self) -> bool {
        (self.target - self.opening).abs() > 1e-9
    }
}

/// What the arm is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Activity {
    /// At rest, nothing to do.
    Idle,
    /// Executing a straight-line move (move by, along, rotate, undo).
    Moving,
    /// Executing a joint-space move (home).
    Homing,
    /// Tracking streamed targets.
    Following,
}

/// Status flags of the arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct StatusFlags {
    /// Any joint is moving, or the gripper's fingers are travelling (not while stopped or
    /// paused, when they stand).
    pub moving: bool,
    /// Motion is held (paused, dead-man, protective or emergency stop) and the arm stands still
    /// or is braking.
    pub holding: bool,
    /// The tool touches the scene now.
    pub collision: bool,
    /// A protective stop (collision or workspace guard) is in force until the next motion command.
    pub protective_stop: bool,
    /// Emergency stop latched (until `Reset`).
    pub estop: bool,
    /// Paused (until `Resume`).
    pub paused: bool,
    /// In follow mode.
    pub following: bool,
    /// Holding because the operator's stream is not fresh.
    pub deadman_hold: bool,
}

impl StatusFlags {
    /// One word for the most important condition, in priority order: `estop`,
    /// `protective_stop`, `paused`, `deadman_hold`, `collision`, `following`, `moving`, `idle`
    /// (for the API's robot `status` field).
    pub fn label(&self) -> &'static str {
        if self.estop {
            "estop"
        } else if self.protective_stop {
            "protective_stop"
        } else if self.paused {
            "paused"
        } else if self.deadman_hold {
            "deadman_hold"
        } else if self.collision {
            "collision"
        } else if self.following {
            "following"
        } else if self.moving {
            "moving"
        } else {
            "idle"
        }
    }
}

/// A snapshot of the arm, for the robot-state channel, the API and the renderer.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotStatus {
    /// Simulation time (s).
    pub time: f64,
    /// Joint positions (rad).
    pub joints: Joints,
    /// Joint velocities (rad/s).
    pub joint_velocities: Joints,
    /// Tool-centre-point pose (m, quaternion), base frame.
    pub ee: Pose,
    /// Tool-centre-point position in millimetres (for the API's `ee_mm`).
    pub ee_mm: [f64; 3],
    /// Tool-centre-point linear speed (m/s).
    pub ee_speed: f64,
    /// Gripper state.
    pub gripper: GripperState,
    /// What the arm is doing.
    pub activity: Activity,
    /// Status flags.
    pub flags: StatusFlags,
    /// Speed scale in (0, 1].
    pub speed_scale: f64,
    /// Contacts of the tool with the scene.
    pub contacts: Vec<Contact>,
    /// Last error (rejected command or protective stop), if any.
    pub last_error: Option<SimError>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_quaternion_whose_norm_overflows_is_refused() {
        let p = |q| Pose {
            position: [0.4, 0.0, 0.3],
            quaternion: q,
        };
        assert!(p([1e300, 1e300, 0.0, 0.0]).to_isometry().is_none());
        assert!(p([0.0, 0.0, 0.0, 1e-12]).to_isometry().is_none());
        let big = p([0.0, 0.0, 0.0, 1e150])
            .to_isometry()
            .expect("finite norm");
        assert!(big.rotation.angle() < 1e-12);
    }

    #[test]
    fn pose_round_trip_and_bad_input() {
        let i = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.3),
            UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
        );
        let p = Pose::from(&i);
        let j = p.to_isometry().unwrap();
        assert!((i.translation.vector - j.translation.vector).norm() < 1e-12);
        assert!(i.rotation.angle_to(&j.rotation) < 1e-12);
        assert!(
            Pose::new([f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
                .to_isometry()
                .is_none()
        );
        assert!(Pose::new([0.0; 3], [0.0; 4]).to_isometry().is_none());
    }

    #[test]
    fn status_label_priority() {
        let mut f = StatusFlags::default();
        assert_eq!(f.label(), "idle");
        f.moving = true;
        f.following = true;
        assert_eq!(f.label(), "following");
        f.deadman_hold = true;
        assert_eq!(f.label(), "deadman_hold");
        f.estop = true;
        assert_eq!(f.label(), "estop");
    }

    #[test]
    fn gripper_travel_time() {
        let p = GripperParams::default();
        let mut g = GripperState::open(&p);
        g.command(&p, GripperCommand::Close);
        let mut t: f64 = 0.0;
        while g.moving() {
            g.step(&p, 0.01);
            t += 0.01;
            assert!(t < 2.0);
        }
        assert!((t - 0.8).abs() < 0.011, "{t}");
        g.command(&p, GripperCommand::Half);
        g.step(&p, 1.0);
        assert!((g.opening - 0.04).abs() < 1e-12);
    }
}
