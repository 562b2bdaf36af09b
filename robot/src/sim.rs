//! The simulated arm: fixed-step, time as an argument, limits enforced inside.
//!
//! ```text
//!  command() ---> plan: Linear (move by/along/to, rotate, undo; home's straight legs)
//!                       Joint  (home's legs in joint space) | Follow (push_target stream) | Idle
//!  step(dt):
//!    held? (e-stop | pause | dead-man | protective stop) -> brake the joints together (the
//!          fastest at stop_deceleration, the others in proportion: the arm stops on its way)
//!    else  plan -> Cartesian setpoint (trapezoid on the path, its speed and acceleration kept
//!          to what every joint can follow along it, or speed-limited pursuit of the
//!          interpolated target through the streamed targets not yet passed) -> IK seeded from
//!          the last goal -> joint goal (refused if it brings two parts of the arm within
//!          SELF_CLEARANCE_M of each other, or a part more than TOUCH_SLACK_M into the table
//!          (a link into a plate), closer or deeper than they are: the setpoint waits, as where
//!          the arm cannot reach)
//!          -> joint limiter: velocity (x speed scale) and acceleration by one factor common to
//!             all joints, braking envelope before position limits per joint -> candidate joints
//!          -> the candidate, the poses its braking would pass and its stopping point refused
//!             by the same test? brake instead (the joints lag their goal and may cut across:
//!             a follow setpoint starts again from the tool, a move ends)
//!          -> guard: the joints' stopping point must keep the TCP in the workspace box and out of
//!             the plates, the arm's links out of the table, the plates and each other
//!             (`body`), no deeper than they already are (else a protective stop brakes instead)
//!    contacts of the tool with the scene at the new pose -> status
//! ```
//!
//! Stopping: `Pause`, `Stop` and a stale operator (`set_operator_fresh(false)`) all take effect on
//! the next `step`: the plan stops advancing and the joints brake together, the fastest at
//! `stop_deceleration` (100 rad/s² by default) and every other in proportion, so that all stop
//! at once and the tool stops along the way it was going (braking each on its own, the slow
//! joints stopped first and the arm cut across: 0.5 mm off a line along the box's face, out of
//! the box, a protective stop); an arm whose joints move at up to `stop_deceleration * dt`
//! (1 rad/s at the default 100 Hz) stands still after one control period. `Stop` is an emergency
//! stop: it cancels the plan and follow mode and stays latched — every motion command and
//! `Resume` are refused with [`SimError::EStopLatched`] — until `Reset`; the gripper's fingers
//! stop where they are too.
//! `Pause` keeps the plan (and the fingers' target); `Resume` continues it from where the arm
//! stands. A stale operator holds the arm (flag `deadman_hold`) until it is fresh
//! again; the timeout that decides freshness belongs to the caller.
//!
//! Following over a real link: targets often arrive late and several at once (a stalled link,
//! retransmitted or repaired samples, a busy task). The setpoint then walks through every target
//! it has not passed yet, in order, at up to the speed limit, so the arm keeps to the operator's
//! path while it catches up instead of cutting across to the newest target; and when the catch-up
//! saturates a joint, all joints slow down together so the path is not bent. A hold (pause,
//! dead-man, protective stop) forgets the targets not yet passed: after it the arm goes straight to
//! the current target rather than replaying the path.
//!
//! The setpoint never asks more of the tool than its limits: it speeds up and slows down at the
//! linear (and, turning, the angular) acceleration limit, keeps enough room to stop at the newest
//! target, and slows down before each sharp corner of the received path to the corner's speed
//! (zero where the hand turned back; see `CORNER_DEVIATION_M`), so the tool stops where the hand
//! turned instead of running past it. The joints' own catch-up never moves the tool faster than
//! the speed limits either (the joint limiter's step is scaled down). Where the path leaves the
//! arm's reach (a pose it cannot take), the setpoint waits at the last pose the arm could take
//! and forgets the path not passed, the error stays in the status until it is in reach again,
//! and the arm then goes straight for the newest target.
//!
//! The plates have no feel: a hand tracing one dips below its surface. A streamed target that
//! would bring the tool within [`FOLLOW_STANDOFF_M`] of a plate, or into it, is set down on it
//! instead (raised along the plate's normal to where the tool, held as asked and let down
//! from above, first comes that close: onto the surface, onto a hole's rim, or into a hole it
//! fits), so the tool slides along the plate and the arm keeps following; before, the guard's
//! protective stop ended follow mode at the first millimetre. Where the straight way from one
//! such target to the next would cut into the plate (from a hole onto its rim), the tool
//! passes by a point raised along the plate's normal ([`Scene::detour`]).
//!
//! A commanded move (move by/along/to, rotate, undo, home) whose tool (the gripper, the peg or
//! the object it holds) would go into a plate on the way is refused before anything moves, with
//! the reason ("the peg would hit the trajectory plate"), as one into the table: the tool is
//! carried along the whole way against the plates when the move is commanded, and a part may
//! go no more than [`TOUCH_SLACK_M`] into a plate, nor deeper than it is (a tool touching a
//! plate may slide along it or back out); a peg or shape that fits its hole goes in. The
//! guard's protective stop stays the last resort (a plate the plan did not know of).
//!
//! Straight moves and rotations keep the TCP on their line (a rotation: on its spot) however
//! the joints must move for it: the move is solved along its whole length when it is commanded
//! (in steps of 2 mm or 0.01 rad), and its setpoint goes no faster, and speeds up and slows down
//! no harder, than every joint can follow at the worst point of the way ([`PathRates`]; 80 % of
//! each joint's limits). Near the wrist's singularity a slow turn of the tool needs fast wrist
//! joints: the move takes longer there instead of leaving the joints behind their goals, which
//! then cut across in joint space (a 30 degree tilt beside the plate swung the TCP 20 mm off
//! its spot and into the plate).
//!
//! Home is the operator's way out, from any pose the arm can be in: it takes the first of these
//! ways that is clear, each checked as a whole (the arm, the tool against the plates and the
//! table, the box, a change of configuration) before anything moves: the straight line to the
//! home pose, then the joints to the home configuration; where the tool is lower than 10 mm
//! above a plate's top (a peg in a hole, the tool beside a plate), the same after rising along
//! the plate's normal to 10 mm above it ([`Scene::rise_clear`]); a straight line to the home
//! position without turning the tool, then the joints (a wrist turned more than half a turn,
//! or over, turns back at home); the same after the rise; the joints' own way; the rise, then
//! the joints' way; the wrist's joints first, then the rest; the arm's first. A move in joint
//! space goes along the straight line between the joint vectors (every joint in proportion,
//! within its limits), the way that was checked. Refused with the straight way's reason when
//! none is clear.
//!
//! Turns: a relative rotation turns the way it was asked, however far ("270 degrees
//! counterclockwise" is not 90 clockwise), and one given while another is still turning adds to
//! it (two quick 170 degree turns make 340, not 20 back); less than a full turn per command.
//! Undo turns a move back the way it went; an absolute goal (`MoveTo`, home) turns the shortest
//! way.
//!
//! Rejections: a move whose goal (or any target) lies outside the workspace box (a commanded
//! goal within 0.05 mm of a face counts as on it: the wire gives positions in 0.1 mm), or that
//! the arm cannot reach along the way (out of reach, or only by bringing two of its parts
//! within `SELF_CLEARANCE_M`, a part into the table or the tool into a plate: "the forearm
//! would hit the upper arm", "the gripper would hit the table", "the held object would hit the
//! shapes plate"), is refused with an error before anything moves; it is never clipped. A
//! refusal stays in the status (`last_error`) until the next accepted command, whatever that
//! is (`Resume`, the gripper, `Faster` too).

use std::collections::VecDeque;

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::body::{self, ArmBody};
use crate::error::SimError;
use crate::kinematics::{IkParams, IkSolver, unit};
use crate::model::{ArmModel, DOF, JointSpec, Joints};
use crate::scene::{Contact, Scene, ToolGeometry};
use crate::state::{
    Activity, GripperCommand, GripperParams, GripperState, Pose, RobotStatus, StatusFlags,
    Workspace,
};

/// A command to the arm, SI units, base frame (REP 103: x forward, y left, z up).
///
/// Relative moves start from the goal of a straight move still running (so two quick "move 10 cm
/// left" make 20 cm), else from the current TCP pose. Any move, `Home` or `Undo` ends follow
/// mode; a protective stop ends it too (send `Follow` again).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Command {
    /// Move the TCP in a straight line by `delta` (m), keeping its orientation.
    MoveBy {
        /// Displacement (m).
        delta: [f64; 3],
    },
    /// Move the TCP `distance` (m) along `direction` (any length, normalised here).
    MoveAlong {
        /// Direction.
        direction: [f64; 3],
        /// Distance (m); negative moves backwards.
        distance: f64,
    },
    /// Move the TCP in a straight line to an absolute pose.
    MoveTo {
        /// Goal pose.
        pose: Pose,
    },
    /// Rotate the tool about `axis` (base frame, through the TCP) by `angle` (rad).
    Rotate {
        /// Rotation axis.
        axis: [f64; 3],
        /// Angle (rad).
        angle: f64,
    },
    /// Enter follow mode: track the targets given to [`SimArm::push_target`].
    Follow,
    /// Leave follow mode and hold the last target.
    StopFollow,
    /// Hold motion (plan kept) until `Resume`.
    Pause,
    /// Continue after `Pause` (or after a protective stop).
    Resume,
    /// Emergency stop, latched until `Reset`.
    Stop,
    /// Clear the emergency stop, pause and protective stop.
    Reset,
    /// Go to the home configuration: the first clear one of a few ways, each checked as a
    /// whole before it starts (straight to the home pose, then joint space; first rising clear
    /// of the plates; the joints' own way...): see the module docs.
    Home,
    /// Move the gripper.
    Gripper(GripperCommand),
    /// Multiply the speed scale by the speed step.
    Faster,
    /// Divide the speed scale by the speed step.
    Slower,
    /// Set the speed scale, in (0, 1].
    SetSpeed(f64),
    /// Return to the pose before the last move.
    Undo,
}

impl Command {
    /// Unit vector (base frame, REP 103) of a named direction: `forward` +x, `back`/`backward`
    /// -x, `left` +y, `right` -y, `up` +z, `down` -z, or their initials `F B L R U D`
    /// (case-insensitive). `None` for anything else.
    pub fn named_direction(name: &str) -> Option<[f64; 3]> {
        let n = name.trim().to_ascii_lowercase();
        Some(match n.as_str() {
            "forward" | "forwards" | "front" | "f" => [1.0, 0.0, 0.0],
            "back" | "backward" | "backwards" | "b" => [-1.0, 0.0, 0.0],
            "left" | "l" => [0.0, 1.0, 0.0],
            "right" | "r" => [0.0, -1.0, 0.0],
            "up" | "u" => [0.0, 0.0, 1.0],
            "down" | "d" => [0.0, 0.0, -1.0],
            _ => return None,
        })
    }
}

/// Parameters of the simulated arm (`SimParams -> SimArm::new` checks them).
#[derive(Debug, Clone)]
pub struct SimParams {
    /// Nominal control rate (Hz); `step` accepts any dt up to `max_dt`.
    pub control_rate_hz: f64,
    /// Longest accepted step (s).
    pub max_dt: f64,
    /// TCP speed limit of straight moves and following at speed scale 1 (m/s).
    pub max_linear_speed: f64,
    /// TCP acceleration of straight moves (m/s²).
    pub max_linear_acceleration: f64,
    /// Tool rotation speed limit at speed scale 1 (rad/s).
    pub max_angular_speed: f64,
    /// Tool rotation acceleration (rad/s²).
    pub max_angular_acceleration: f64,
    /// Deceleration of the fastest joint when held or stopped (rad/s²; the others brake in
    /// proportion, all stopping together).
    pub stop_deceleration: f64,
    /// Workspace box of the TCP.
    pub workspace: Workspace,
    /// Starting speed scale.
    pub default_speed_scale: f64,
    /// Factor of `Faster` / `Slower`.
    pub speed_step: f64,
    /// Smallest speed scale.
    pub min_speed_scale: f64,
    /// Home configuration (rad).
    pub home: Joints,
    /// IK solver parameters.
    pub ik: IkParams,
    /// Largest joint change accepted between consecutive IK goals (rad); a larger one would be a
    /// configuration flip and is refused as unreachable.
    pub max_ik_jump: f64,
    /// Gripper parameters.
    pub gripper: GripperParams,
    /// Penetration depth that triggers a protective stop (m).
    pub contact_tolerance: f64,
    /// Longest interval used to interpolate between two streamed targets (s).
    pub max_target_interval: f64,
    /// Moves remembered for `Undo`.
    pub undo_depth: usize,
    /// Tool collision geometry.
    pub tool: ToolGeometry,
}

impl Default for SimParams {
    fn default() -> Self {
        Self {
            control_rate_hz: 100.0,
            max_dt: 0.05,
            max_linear_speed: 0.5,
            max_linear_acceleration: 1.0,
            max_angular_speed: 1.5,
            max_angular_acceleration: 6.0,
            stop_deceleration: 100.0,
            workspace: Workspace::default(),
            default_speed_scale: 0.5,
            speed_step: 1.5,
            min_speed_scale: 0.05,
            home: [0.0, 0.2, 0.6, 0.0, std::f64::consts::FRAC_PI_2 - 0.8, 0.0],
            ik: IkParams::default(),
            max_ik_jump: 0.5,
            gripper: GripperParams::default(),
            contact_tolerance: 0.0005,
            max_target_interval: 0.2,
            undo_depth: 32,
            tool: ToolGeometry::default(),
        }
    }
}

impl SimParams {
    /// Control period (s) at the nominal rate.
    pub fn control_period(&self) -> f64 {
        1.0 / self.control_rate_hz
    }

    fn check(&self, model: &ArmModel) -> Result<IkSolver, SimError> {
        let bad = |m: String| Err(SimError::InvalidParams(m));
        for (v, n) in [
            (self.control_rate_hz, "control_rate_hz"),
            (self.max_dt, "max_dt"),
            (self.max_linear_speed, "max_linear_speed"),
            (self.max_linear_acceleration, "max_linear_acceleration"),
            (self.max_angular_speed, "max_angular_speed"),
            (self.max_angular_acceleration, "max_angular_acceleration"),
            (self.stop_deceleration, "stop_deceleration"),
            (self.default_speed_scale, "default_speed_scale"),
            (self.min_speed_scale, "min_speed_scale"),
            (self.max_ik_jump, "max_ik_jump"),
            (self.gripper.max_opening, "gripper.max_opening"),
            (self.gripper.speed, "gripper.speed"),
            (self.contact_tolerance, "contact_tolerance"),
            (self.max_target_interval, "max_target_interval"),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{n} must be finite and positive"));
            }
        }
        if !(self.speed_step.is_finite() && self.speed_step > 1.0) {
            return bad("speed_step must be > 1".into());
        }
        if self.default_speed_scale > 1.0 || self.min_speed_scale > self.default_speed_scale {
            return bad("need min_speed_scale <= default_speed_scale <= 1".into());
        }
        if self.undo_depth > 1024 {
            return bad("undo_depth must be at most 1024".into());
        }
        self.workspace.check()?;
        if !model.within_limits(&self.home) {
            return bad("home is outside the joint limits".into());
        }
        if !self
            .workspace
            .contains(&model.fk(&self.home).translation.vector, 0.0)
        {
            return bad("home pose is outside the workspace box".into());
        }
        self.ik
            .clone()
            .check()
            .map_err(|e| SimError::InvalidParams(e.to_string()))
    }
}

#[derive(Debug, Clone)]
struct Linear {
    start: Isometry3<f64>,
    goal: Isometry3<f64>,
    /// The turn from `start` to `goal` (rotation vector, base frame), possibly the long way
    /// round or more than half a turn: the way the operator asked for.
    turn: Vector3<f64>,
    s: f64,
    s_dot: f64,
    restart: bool,
    /// What comes after this move (home's next legs).
    then: Option<Box<Plan>>,
    /// What the joints' limits allow along the path (of `s` from 0 to 1).
    rates: PathRates,
}

impl Linear {
    /// A straight move from `start` to `goal` turning by `turn`, not begun, nothing after it.
    fn new(
        start: Isometry3<f64>,
        goal: Isometry3<f64>,
        turn: Vector3<f64>,
        rates: PathRates,
    ) -> Self {
        Linear {
            start,
            goal,
            turn,
            s: 0.0,
            s_dot: 0.0,
            restart: true,
            then: None,
            rates,
        }
    }
}

/// A move in joint space: every joint in proportion along the straight line from `start` to
/// `goal` (`s` from 0 to 1, a trapezoid in time within every joint's limits), so that the way
/// checked before it starts is the way the joints go.
#[derive(Debug, Clone)]
struct JointMove {
    start: Joints,
    goal: Joints,
    s: f64,
    s_dot: f64,
    restart: bool,
    /// What comes after this move (home's next legs).
    then: Option<Box<Plan>>,
}

/// A leg of a way planned as a whole before it starts (home's).
#[derive(Debug, Clone, Copy)]
enum Leg {
    /// A straight move to this pose, turning the shortest way.
    Line(Isometry3<f64>),
    /// A move in joint space to these joints.
    Joints(Joints),
}

/// How far above the plane of a plate's top `Home`'s first leg lifts the tool (m) where the
/// straight way home is not clear.
const HOME_RISE_CLEARANCE_M: f64 = 0.01;

/// How fast the joints must move along a straight move per unit of its parameter `s` (0 at the
/// start, 1 at the goal), relative to their limits, at the worst point of the path: the
/// setpoint's speed and acceleration along the path are kept to what every joint can follow
/// (near the wrist's singularity a slow turn of the tool needs fast wrist joints; a setpoint
/// going faster left them behind their goals, cutting across in joint space, and the TCP swung
/// off the spot a rotation holds: 20 mm). Zero: no bound.
#[derive(Debug, Clone, Copy, Default)]
struct PathRates {
    /// max over the path and joints of `|dq/ds| / max_velocity` (s).
    velocity: f64,
    /// max of `|dq/ds| / max_acceleration` (s²).
    acceleration: f64,
    /// max of `|d²q/ds²| / max_acceleration` (s²).
    curvature: f64,
}

impl PathRates {
    /// The bounds for what is left of the path after a fraction `s` of it, taken as a path of
    /// its own (`s` from 0 to 1 again).
    fn rest(self, s: f64) -> Self {
        let r = (1.0 - s).clamp(0.0, 1.0);
        Self {
            velocity: self.velocity * r,
            acceleration: self.acceleration * r,
            curvature: self.curvature * r * r,
        }
    }
}

/// The share of each joint's velocity limit, and of its acceleration limit, that a straight
/// move's setpoint may ask of it ([`PathRates`]): the rest is room for what the samples of the
/// path do not see between them.
const JOINT_RATE_SHARE: f64 = 0.8;

#[derive(Debug, Clone)]
struct Follow {
    setpoint: Isometry3<f64>,
    prev: Option<(f64, Isometry3<f64>)>,
    latest: Option<(f64, Isometry3<f64>)>,
    /// Targets received before `latest` that the setpoint has not passed yet, oldest first
    /// (at most [`MAX_PENDING_TARGETS`]).
    pending: VecDeque<Isometry3<f64>>,
    resync: bool,
    /// The setpoint's speed along the received path, m/s.
    speed: f64,
    /// The setpoint's turning rate toward the target orientation, rad/s.
    turn_rate: f64,
    /// A point on the setpoint's own way, [`CORNER_SPAN_M`] behind it once it has gone that
    /// far (the path behind it, for judging the corners just ahead).
    trail: Option<Vector3<f64>>,
}

/// How close the plans let two parts of the arm come (m), pair by pair: a move or followed
/// pose that would bring a pair closer than this and closer than it is now is refused (the
/// setpoint waits), and a step that would, or whose braking would, is braked instead, so the
/// arm stops short of itself; the guard, which protective-stops at contact, is the last
/// resort.
pub const SELF_CLEARANCE_M: f64 = 0.005;

/// How far the plans let a part of the arm or tool into the table or a plate (m),
/// before they refuse the pose (the guard's protective stop comes at `contact_tolerance`,
/// 0.5 mm by default): a tool set down on the table, its tip at the box's floor, is not refused
/// for the solver's micrometres.
pub const TOUCH_SLACK_M: f64 = 0.0002;

/// The shortest step (m) by which a straight move's way is checked for the tool against the
/// plates (where the tool is already deeper in one than the guard's `contact_tolerance`, it
/// may go that much deeper between two checks).
const TOOL_WAY_STEP_M: f64 = 0.00005;

/// How far above a plate a followed target sets the tool down (m): a streamed target that
/// would bring the tool closer to a plate, or into it, is raised along the plate's normal to
/// where the tool, let down from above, would stand this far off it (a hand tracing the
/// plate dips below a surface it cannot feel; the arm slides along it and keeps following
/// instead of a protective stop). A commanded move into a plate is refused instead.
pub const FOLLOW_STANDOFF_M: f64 = 0.0001;

/// How far past the workspace box's faces the guard lets the stopping point of the joints lie
/// (m). Goals and targets must be inside the box itself; this is for the joints' way there.
const GUARD_BOX_SLACK_M: f64 = 0.0005;

/// How far outside a face of the workspace box a commanded goal may lie and still count as on
/// it (m): half the 0.1 mm in which the wire gives positions (the home TCP is at x = 0.394018,
/// shown as 394.0 mm: "226 mm forward" to the front face at 0.62 came to 0.620018 and was
/// refused while 225.9 mm was taken).
const BOX_FACE_TOLERANCE_M: f64 = 0.00005;

/// How far outside the workspace box the TCP may go on a move in joint space (m; `Home`'s
/// joint way): the way is not a straight line, and one between two poses near a face bulges
/// out by micrometres; half the guard's slack.
const JOINT_PATH_BOX_SLACK_M: f64 = GUARD_BOX_SLACK_M / 2.0;

/// How far from a sharp corner of the received path the setpoint may cut it in principle
/// (m): it sets the speed at which the setpoint passes a corner, `v^2 = a d s / (1 - s)` with
/// `s = sin(theta / 2)` for the angle theta between the incoming and outgoing legs (the
/// junction-deviation rule of CNC motion planners), so the speed comes down to zero at a
/// reversal and stays at the limit on a gently curving path. The setpoint itself goes through
/// the corner; the rule bounds the sudden change of velocity there (`sqrt(8 a d)`: 0.13 m/s at
/// most with 2 mm), which the joints absorb within a millimetre or so (the tests: none past a
/// right-angled corner or a reversal at the speed limit).
const CORNER_DEVIATION_M: f64 = 0.002;

/// How far (m) along the received path, at least, the directions a corner is judged between
/// reach on either side of it: a tracker's noise (0.4 mm on the 1 mm steps of a 90 Hz stream)
/// then makes no corner of every target (it slowed the tool to a crawl behind a noisy hand),
/// while a real corner or reversal is still found at its own target.
const CORNER_SPAN_M: f64 = 0.01;

/// How far the setpoint at `pos` may go along `path` before it must stand still, when it must
/// also slow down to each corner's speed ([`CORNER_DEVIATION_M`]) by the time it gets there:
/// the least, over the corners and the path's end, of the distance to it plus the distance
/// needed to stop from its corner speed (`v^2 / 2a`, which does not depend on `a`). A target's
/// corner is the angle between the directions from the last point at least
/// [`CORNER_SPAN_M`] before it and to the first point that far after it.
/// `behind`: a point on the setpoint's own way, about [`CORNER_SPAN_M`] back, which stands for
/// the path behind it.
fn stopping_room(
    pos: Vector3<f64>,
    behind: Option<Vector3<f64>>,
    path: impl Iterator<Item = Vector3<f64>>,
) -> f64 {
    let pts: Vec<Vector3<f64>> = behind
        .into_iter()
        .chain(std::iter::once(pos))
        .chain(path)
        .collect();
    let mut along = Vec::with_capacity(pts.len());
    let mut d = behind.map_or(0.0, |b| -(pos - b).norm());
    along.push(d);
    for w in pts.windows(2) {
        d += (w[1] - w[0]).norm();
        along.push(d);
    }
    let total = d;
    let mut room = f64::INFINITY;
    for k in 1..pts.len().saturating_sub(1) {
        if along[k] >= room {
            break;
        }
        // (where the setpoint stands is no corner ahead of it)
        if along[k] <= 0.0 {
            continue;
        }
        let p = pts[k];
        // (too near the setpoint for a span behind it: no corner judged, the setpoint keeps
        // its room to stop anyway; the short way to it would make noise a corner)
        let Some(back) = (0..k).rev().find(|&j| (p - pts[j]).norm() >= CORNER_SPAN_M) else {
            continue;
        };
        let Some(ahead) = (k + 1..pts.len()).find(|&j| (pts[j] - p).norm() >= CORNER_SPAN_M) else {
            // the rest of the path never gets a span away from here: the hand stopped here
            // (or is only now getting going again), and what it still adds is its tracker's
            // noise, whose length is no way on; the setpoint keeps its room to stop within
            // how far the rest gets from here (taken for the room, the noise's length let it
            // come down onto a plate at speed: 0.55-0.58 mm into it behind a hand landing at
            // 0.2-0.25 m/s with 0.2 mm of sideways noise, a protective stop)
            let spread = pts[k + 1..]
                .iter()
                .map(|q| (q - p).norm())
                .fold(0.0, f64::max);
            room = room.min(along[k] + spread);
            break;
        };
        let (u_in, u_out) = (p - pts[back], pts[ahead] - p);
        let (n_in, n_out) = (u_in.norm(), u_out.norm());
        if n_in < 1e-9 || n_out < 1e-9 {
            continue;
        }
        let c = (u_in.dot(&u_out) / (n_in * n_out)).clamp(-1.0, 1.0);
        let s = ((1.0 + c) / 2.0).sqrt();
        if s < 1.0 - 1e-12 {
            room = room.min(along[k] + CORNER_DEVIATION_M * s / (2.0 * (1.0 - s)));
        }
    }
    room.min(total)
}

/// Most streamed targets kept for the setpoint to pass through on its way to the newest
/// (2.8 s of a 90 Hz stream); older ones are dropped and the setpoint cuts across them.
const MAX_PENDING_TARGETS: usize = 256;

#[derive(Debug, Clone)]
enum Plan {
    Idle,
    Linear(Box<Linear>),
    Joint(Box<JointMove>),
    Follow(Box<Follow>),
}

/// The simulated arm.
#[derive(Debug, Clone)]
pub struct SimArm {
    model: ArmModel,
    scene: Scene,
    p: SimParams,
    ik: IkSolver,
    time: f64,
    q: Joints,
    v: Joints,
    q_goal: Joints,
    q_goal_prev: Joints,
    tcp: Isometry3<f64>,
    ee_speed: f64,
    plan: Plan,
    estop: bool,
    paused: bool,
    fresh: bool,
    protective: bool,
    speed_scale: f64,
    /// The speed scale the joints' velocity caps use: follows `speed_scale` up at once and
    /// down no faster than the linear acceleration limit slows the tool, so that `Slower`
    /// in mid-move brakes the arm at that limit rather than in one control period.
    limit_scale: f64,
    gripper: GripperState,
    /// Poses before the remembered moves, with what each move turned from there.
    undo: Vec<(Isometry3<f64>, Vector3<f64>)>,
    contacts: Vec<Contact>,
    /// The arm's links (and the tool's parts against the table) as collision shapes.
    body: ArmBody,
    /// How deep the arm's body is in a collision at the current pose (m, 0: none).
    body_depth: f64,
    last_error: Option<SimError>,
}

/// Largest speed a joint may have `d` (>= 0) before a limit and still stop in time when braking
/// by `a * dt` per step, exactly, for the step order `v` then `q += v * dt`.
fn brake_speed(d: f64, a: f64, dt: f64) -> f64 {
    if d <= 0.0 {
        return 0.0;
    }
    let u = a * dt * dt;
    let big_d = d / u;
    let n = ((-1.0 + (1.0 + 8.0 * big_d).sqrt()) / 2.0).floor().max(0.0);
    let f = ((big_d - n * (n + 1.0) / 2.0) / (n + 1.0)).clamp(0.0, 1.0);
    (n + f) * a * dt
}

/// One control step along a path's parameter `s` (0 to 1) at up to `vmax` and `amax` (per
/// second, per second squared): a trapezoid that can still stop at the end. Over a lowered
/// speed limit (`Slower`, `SetSpeed` in mid-move) it slows down at the acceleration limit, not
/// in one step; an infinite `vmax` (nothing to move) ends at once.
fn advance(s: &mut f64, s_dot: &mut f64, vmax: f64, amax: f64, dt: f64) {
    if !vmax.is_finite() {
        *s = 1.0;
        return;
    }
    let r = 1.0 - *s;
    let cruise = if *s_dot > vmax {
        (*s_dot - amax * dt).max(vmax)
    } else {
        (*s_dot + amax * dt).min(vmax)
    };
    let sd = cruise.min(brake_speed(r, amax, dt));
    *s_dot = sd;
    *s = if r <= sd * dt { 1.0 } else { *s + sd * dt };
}

/// One control step of braking: the fastest joint's speed comes down by `m` (to zero at most)
/// and every other joint's in proportion, so that all stop together and the arm stops along
/// the way it was going (each joint braking on its own, the slow ones stopped first and the
/// arm cut across: 0.5 mm off a straight line at the box's face, out of the box); each moves
/// on at its new speed for `dt`, within its limits.
fn brake_step(joints: &[JointSpec], q: &mut Joints, v: &mut Joints, m: f64, dt: f64) {
    let fastest = v.iter().fold(0.0, |a: f64, b| a.max(b.abs()));
    let keep = if fastest > m {
        (fastest - m) / fastest
    } else {
        0.0
    };
    for i in 0..DOF {
        v[i] *= keep;
        q[i] = joints[i].clamp(q[i] + v[i] * dt);
    }
}

/// The rotation vector (base frame) that turns `from` into `to` and lies nearest to `intended`:
/// of the turns `axis * (angle + 2 pi k)` that end at `to`, the one the operator meant ("rotate
/// 270 degrees counterclockwise" turns 270 degrees that way, not 90 the other; two quick 170
/// degree turns make 340, not 20 back).
fn turn_toward(
    from: &UnitQuaternion<f64>,
    to: &UnitQuaternion<f64>,
    intended: &Vector3<f64>,
) -> Vector3<f64> {
    let short = (to * from.inverse()).scaled_axis();
    let angle = short.norm();
    let axis = if angle > 1e-9 {
        short / angle
    } else if intended.norm() > 1e-9 {
        intended.normalize()
    } else {
        return short;
    };
    let k = ((intended.dot(&axis) - angle) / core::f64::consts::TAU).round();
    axis * (angle + k * core::f64::consts::TAU)
}

/// The pose a fraction `s` of the way along a straight move that turns by `turn`.
fn along_line(
    start: &Isometry3<f64>,
    goal: &Isometry3<f64>,
    turn: &Vector3<f64>,
    s: f64,
) -> Isometry3<f64> {
    let t = start.translation.vector.lerp(&goal.translation.vector, s);
    let r = if s >= 1.0 {
        goal.rotation
    } else {
        UnitQuaternion::from_scaled_axis(turn * s) * start.rotation
    };
    Isometry3::from_parts(Translation3::from(t), r)
}

fn lerp_pose(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    let r = a
        .rotation
        .try_slerp(&b.rotation, s, 1e-9)
        .unwrap_or(b.rotation);
    Isometry3::from_parts(Translation3::from(t), r)
}

fn vec3(a: [f64; 3], what: &str) -> Result<Vector3<f64>, SimError> {
    if a.iter().all(|v| v.is_finite()) {
        Ok(Vector3::new(a[0], a[1], a[2]))
    } else {
        Err(SimError::InvalidCommand(format!("{what} is not finite")))
    }
}

impl SimArm {
    /// A simulated arm at its home configuration, gripper open, in `scene`.
    pub fn new(model: ArmModel, scene: Scene, params: SimParams) -> Result<Self, SimError> {
        let ik = params.check(&model)?;
        let q = params.home;
        let tcp = model.fk(&q);
        let body = ArmBody::of(&model);
        let mut arm = Self {
            gripper: GripperState::open(&params.gripper),
            speed_scale: params.default_speed_scale,
            limit_scale: params.default_speed_scale,
            model,
            scene,
            ik,
            time: 0.0,
            q,
            v: [0.0; DOF],
            q_goal: q,
            q_goal_prev: q,
            tcp,
            ee_speed: 0.0,
            plan: Plan::Idle,
            estop: false,
            paused: false,
            fresh: true,
            protective: false,
            undo: Vec::new(),
            contacts: Vec::new(),
            body,
            body_depth: 0.0,
            last_error: None,
            p: params,
        };
        arm.refresh_contacts();
        Ok(arm)
    }

    /// The committed FH-6 arm with default parameters in front of the paper's trajectory plate.
    pub fn farhand_default() -> Self {
        // Defaults are validated by a unit test.
        match Self::new(
            ArmModel::farhand_arm(),
            Scene::trajectory_plate(),
            SimParams::default(),
        ) {
            Ok(a) => a,
            Err(e) => panic!("default arm parameters are invalid: {e}"),
        }
    }

    /// Arm model.
    pub fn model(&self) -> &ArmModel {
        &self.model
    }

    /// Task scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Parameters.
    pub fn params(&self) -> &SimParams {
        &self.p
    }

    /// Simulation time (s): the sum of the steps taken.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Joint positions (rad).
    pub fn joints(&self) -> Joints {
        self.q
    }

    /// Joint velocities (rad/s).
    pub fn joint_velocities(&self) -> Joints {
        self.v
    }

    /// TCP pose, base frame.
    pub fn tcp_pose(&self) -> Isometry3<f64> {
        self.tcp
    }

    /// Replace the tool geometry (e.g. [`ToolGeometry::holding`] an experiment-3 object).
    pub fn set_tool(&mut self, tool: ToolGeometry) {
        self.p.tool = tool;
        self.refresh_contacts();
    }

    /// The tool's contacts and the body's collision depth at the current pose.
    fn refresh_contacts(&mut self) {
        self.contacts = self.scene.contacts(&self.p.tool, &self.tcp);
        self.body_depth = self
            .body
            .deepest(&self.model, &self.q, &self.tcp, &self.p.tool, &self.scene)
            .map_or(0.0, |c| c.depth);
    }

    /// Replace the task scene (e.g. [`Scene::shapes_plate`]).
    pub fn set_scene(&mut self, scene: Scene) {
        self.scene = scene;
        self.refresh_contacts();
    }

    /// Tell the arm whether the operator's stream is fresh (dead-man input). While not fresh the
    /// arm holds and reports `deadman_hold`. Starts fresh.
    pub fn set_operator_fresh(&mut self, fresh: bool) {
        self.fresh = fresh;
    }

    fn held(&self) -> bool {
        self.estop || self.paused || !self.fresh || self.protective
    }

    fn following(&self) -> bool {
        matches!(self.plan, Plan::Follow(_))
    }

    fn reject<T>(&mut self, e: SimError) -> Result<T, SimError> {
        self.last_error = Some(e.clone());
        Err(e)
    }

    /// Stream a TCP target pose (base frame) in follow mode. Targets are stamped with the current
    /// simulation time and interpolated over the interval between consecutive targets.
    pub fn push_target(&mut self, pose: &Pose) -> Result<(), SimError> {
        if self.estop {
            return self.reject(SimError::EStopLatched);
        }
        let Some(iso) = pose.to_isometry() else {
            return self.reject(SimError::InvalidCommand("target pose is not finite".into()));
        };
        let p = iso.translation.vector;
        if !self.p.workspace.contains(&p, 0.0) {
            return self.reject(SimError::OutsideWorkspace {
                target_m: [p.x, p.y, p.z],
            });
        }
        let from = match &self.plan {
            Plan::Follow(f) => f.latest.map_or(f.setpoint, |l| l.1),
            _ => return self.reject(SimError::NotFollowing),
        };
        let iso = self
            .scene
            .rest_on_plates(&self.p.tool, &iso, FOLLOW_STANDOFF_M);
        let p = iso.translation.vector;
        if !self.p.workspace.contains(&p, 0.0) {
            return self.reject(SimError::OutsideWorkspace {
                target_m: [p.x, p.y, p.z],
            });
        }
        let now = self.time;
        // where the straight way from the last target cuts into a plate (a target set down
        // in a hole, the next one on its rim), the tool goes round by a point that keeps it out
        let via = self.scene.detour(&self.p.tool, &from, &iso);
        let Plan::Follow(f) = &mut self.plan else {
            return self.reject(SimError::NotFollowing);
        };
        let pass = |f: &mut Follow, w: Isometry3<f64>| {
            if f.pending.len() == MAX_PENDING_TARGETS {
                f.pending.pop_front();
            }
            f.pending.push_back(w);
        };
        f.prev = match f.latest {
            Some(l) => {
                pass(f, l.1);
                Some((
                    l.0,
                    via.map_or(l.1, |v| {
                        pass(f, v);
                        v
                    }),
                ))
            }
            None => {
                if let Some(v) = via {
                    pass(f, v);
                }
                Some((now, via.unwrap_or(f.setpoint)))
            }
        };
        f.latest = Some((now, iso));
        Ok(())
    }

    /// Base pose for relative moves: the goal of the running straight move, else the TCP.
    fn reference_pose(&self) -> Isometry3<f64> {
        match &self.plan {
            Plan::Linear(l) if l.then.is_none() => l.goal,
            _ => self.tcp,
        }
    }

    /// The turn still ahead of the straight move that relative commands start from (zero if
    /// none is running).
    fn turn_ahead(&self) -> Vector3<f64> {
        match &self.plan {
            Plan::Linear(l) if l.then.is_none() => l.turn * (1.0 - l.s).max(0.0),
            _ => Vector3::zeros(),
        }
    }

    fn check_motion_allowed(&mut self) -> Result<(), SimError> {
        if self.estop {
            return self.reject(SimError::EStopLatched);
        }
        if self.paused {
            return self.reject(SimError::Paused);
        }
        Ok(())
    }

    /// Check that the straight path from `start` (the arm at joints `q0`) to `goal` stays in
    /// the box and is reachable, by the arm and its tool; what the joints must do along it
    /// ([`PathRates`]) and where they end.
    ///
    /// The path is solved step by step from `q0` (each step seeded from the one
    /// before, so the solution keeps to one configuration as the run-time setpoint does), in
    /// steps of at most 2 mm or 0.01 rad; the collision checks and the test for a change of
    /// configuration are made every 20 mm or 0.1 rad.
    fn check_line(
        &self,
        q0: &Joints,
        start: &Isometry3<f64>,
        goal: &Isometry3<f64>,
        turn: &Vector3<f64>,
    ) -> Result<(PathRates, Joints), SimError> {
        let g = goal.translation.vector;
        if !self.p.workspace.contains(&g, BOX_FACE_TOLERANCE_M) {
            return Err(SimError::OutsideWorkspace {
                target_m: [g.x, g.y, g.z],
            });
        }
        let d = g - start.translation.vector;
        let (len, ang) = (d.norm(), turn.norm());
        let n = ((len / 0.02).max(ang / 0.1).ceil() as usize).clamp(1, 200);
        let sub = (((len / 0.002).max(ang / 0.01) / n as f64).ceil() as usize).clamp(1, 10);
        let total = (n * sub) as f64;
        // the tool's velocity along the path per unit of s: constant (the translation is
        // interpolated linearly, the turn about a fixed axis at a constant rate)
        let twist = nalgebra::Vector6::new(d.x, d.y, d.z, turn.x, turn.y, turn.z);
        let joints = self.model.joints();
        let mut rates = PathRates::default();
        let mut dq_prev: Option<nalgebra::Vector6<f64>> = None;
        let mut rate_at = |q: &Joints, rates: &mut PathRates| -> bool {
            let (jac, _) = self.model.jacobian(q);
            let Some(dq) = jac.lu().solve(&twist) else {
                return false;
            };
            for i in 0..DOF {
                let (v, a) = (joints[i].max_velocity, joints[i].max_acceleration);
                rates.velocity = rates.velocity.max(dq[i].abs() / v);
                rates.acceleration = rates.acceleration.max(dq[i].abs() / a);
                if let Some(p) = dq_prev {
                    rates.curvature = rates.curvature.max((dq[i] - p[i]).abs() * total / a);
                }
            }
            dq_prev = Some(dq);
            true
        };
        let singular = |pt: Vector3<f64>| SimError::Unreachable {
            target_m: [pt.x, pt.y, pt.z],
            reason: "the path passes through a singularity of the arm".into(),
        };
        if !rate_at(q0, &mut rates) {
            let pt = start.translation.vector;
            return Err(singular(pt));
        }
        let mut seed = *q0;
        let mut fine = seed;
        for i in 1..=n {
            let mut pose = *start;
            for k in 1..=sub {
                pose = along_line(start, goal, turn, ((i - 1) * sub + k) as f64 / total);
                let pt = pose.translation.vector;
                let flip = || SimError::Unreachable {
                    target_m: [pt.x, pt.y, pt.z],
                    reason: "the path needs a change of arm configuration".into(),
                };
                match self.ik.solve(&self.model, &pose, &fine) {
                    Ok(s) if max_abs_diff(&s.joints, &fine) <= self.p.max_ik_jump => {
                        fine = s.joints;
                        if !rate_at(&fine, &mut rates) {
                            return Err(singular(pt));
                        }
                    }
                    Ok(_) => return Err(flip()),
                    Err(e) => {
                        return Err(SimError::Unreachable {
                            target_m: [pt.x, pt.y, pt.z],
                            reason: e.to_string(),
                        });
                    }
                }
                if k == sub && max_abs_diff(&fine, &seed) > self.p.max_ik_jump {
                    return Err(flip());
                }
            }
            let pt = pose.translation.vector;
            if let Some(reason) = self.would_hit(&fine, &pose) {
                return Err(SimError::Unreachable {
                    target_m: [pt.x, pt.y, pt.z],
                    reason,
                });
            }
            seed = fine;
        }
        if let Some((reason, pt)) = self.tool_way_blocked(start, goal, turn) {
            return Err(SimError::Unreachable {
                target_m: [pt.x, pt.y, pt.z],
                reason,
            });
        }
        Ok((rates, seed))
    }

    /// Why the tool (the gripper and what it holds), carried along the straight move from
    /// `start` to `goal` turning by `turn`, cannot go that way: somewhere along it a part
    /// would go more than [`TOUCH_SLACK_M`] into a plate and deeper than the tool is at
    /// `start` (a tool touching a plate may slide along it or back out, not go further in). `None`
    /// when it can; else the reason and where the TCP would be.
    ///
    /// Checked at poses along the way (conservative advancement): from each the way goes on
    /// by as much as no point of the tool can take it deeper than the guard lets by (its
    /// `contact_tolerance`, or the depth now where deeper) in between: the gap to the plates
    /// plus that depth (no point moves further than the TCP plus the tool's reach times the
    /// turn), at least [`TOOL_WAY_STEP_M`]; far from the plates (20 mm or more) in steps of
    /// 20 mm.
    fn tool_way_blocked(
        &self,
        start: &Isometry3<f64>,
        goal: &Isometry3<f64>,
        turn: &Vector3<f64>,
    ) -> Option<(String, Vector3<f64>)> {
        const FAR_M: f64 = 0.02;
        if self.scene.plates().is_empty() {
            return None;
        }
        let tool = &self.p.tool;
        let len = (goal.translation.vector - start.translation.vector).norm();
        // how far a point of the tool can move over the whole way
        let travel = len + tool.reach() * turn.norm();
        let now = self
            .scene
            .contacts(tool, start)
            .iter()
            .map(|c| c.depth)
            .fold(0.0, f64::max);
        let limit = now.max(TOUCH_SLACK_M) + 1e-9;
        // between two checks the depth stays within what the guard lets by
        let room = now.max(self.p.contact_tolerance).max(limit);
        let mut s = 0.0;
        loop {
            let pose = along_line(start, goal, turn, s);
            let gap = match self.scene.gap(tool, &pose, FAR_M) {
                Some((d, part, plate)) if -d > limit => {
                    let reason = format!("the {part} would hit the {}", body::part_label(plate));
                    return Some((reason, pose.translation.vector));
                }
                Some((d, ..)) => d,
                None => FAR_M,
            };
            if s >= 1.0 || travel < 1e-12 {
                return None;
            }
            s = (s + (gap + room).max(TOOL_WAY_STEP_M) / travel).min(1.0);
        }
    }

    /// The contacts the plans keep the arm out of at `q` (with the tool at `tcp`): pairs of
    /// its parts closer than [`SELF_CLEARANCE_M`], parts more than [`TOUCH_SLACK_M`] into the
    /// table, links more than that into a plate; `depth` how far past those limits.
    fn plan_contacts(&self, q: &Joints, tcp: &Isometry3<f64>) -> Vec<body::BodyContact> {
        let mut c = self.body.contacts(
            &self.model,
            q,
            tcp,
            &self.p.tool,
            &self.scene,
            SELF_CLEARANCE_M,
        );
        for c in &mut c {
            if c.object == body::TABLE || self.scene.plate(&c.object).is_some() {
                c.depth -= TOUCH_SLACK_M;
            }
        }
        c.retain(|c| c.depth > 0.0);
        c
    }

    /// The deepest of `then` that goes further past its limit than the same pair does in
    /// `now` (an arm past a limit may move along it or back, not further), as a reason.
    fn closer_than(then: Vec<body::BodyContact>, now: &[body::BodyContact]) -> Option<String> {
        let closer = then
            .into_iter()
            .filter(|c| {
                let was = now
                    .iter()
                    .filter(|n| n.part == c.part && n.object == c.object)
                    .map(|n| n.depth)
                    .fold(0.0, f64::max);
                c.depth > was + 1e-9
            })
            .max_by(|a, b| a.depth.total_cmp(&b.depth))?;
        Some(format!(
            "the {} would hit the {}",
            body::part_label(&closer.part),
            body::part_label(&closer.object)
        ))
    }

    /// Why the arm cannot take `q` (with the tool at `tcp`): two of its parts would come
    /// closer than [`SELF_CLEARANCE_M`], or a part would go more than [`TOUCH_SLACK_M`] into
    /// the table (a link into a plate), and that pair closer or deeper than it is now.
    /// `None` when it can.
    fn would_hit(&self, q: &Joints, tcp: &Isometry3<f64>) -> Option<String> {
        let then = self.plan_contacts(q, tcp);
        if then.is_empty() {
            return None;
        }
        Self::closer_than(then, &self.plan_contacts(&self.q, &self.tcp))
    }

    /// [`Self::would_hit`] for a step to `qn` moving at `vn`: at `qn`, at every pose the
    /// brake would pass through from there (what `brake` does, step by step: a slow joint
    /// stops within one step while a fast one goes on, so the way is not a straight line)
    /// and at the guard's stopping point, so that neither a stop nor the guard's own test
    /// takes the arm where the plans do not let it go.
    fn step_would_hit(&self, qn: &Joints, vn: &Joints, dt: f64) -> Option<String> {
        let mut poses = vec![*qn];
        let (mut q, mut v) = (*qn, *vn);
        let m = self.p.stop_deceleration * dt;
        // (a few steps: joint speeds are bounded and the stop deceleration is high)
        for _ in 0..64 {
            if v.iter().all(|v| *v == 0.0) {
                break;
            }
            brake_step(self.model.joints(), &mut q, &mut v, m, dt);
            poses.push(q);
        }
        poses.push(self.stopping_point(qn, vn));
        let mut now = None;
        for (k, q) in poses.iter().enumerate() {
            if k > 0 && max_abs_diff(q, &poses[k - 1]) < 1e-12 {
                continue;
            }
            let then = self.plan_contacts(q, &self.model.fk(q));
            if then.is_empty() {
                continue;
            }
            let now = now.get_or_insert_with(|| self.plan_contacts(&self.q, &self.tcp));
            if let Some(reason) = Self::closer_than(then, now) {
                return Some(reason);
            }
        }
        None
    }

    /// Check the move in joint space from `from` to `to` (every joint in proportion): the arm
    /// as [`Self::would_hit`] every 0.02 rad, the tool against the plates as
    /// [`Self::tool_way_blocked`] and the TCP in the workspace box (by conservative
    /// advancement: no point of the tool moves further between two checks than keeps it
    /// within the guard's depth, nor the TCP further than its room to the box's faces).
    fn check_joint_path(&self, from: &Joints, to: &Joints) -> Result<(), SimError> {
        let lerp = |u: f64| {
            let mut q = *from;
            for i in 0..DOF {
                q[i] += (to[i] - from[i]) * u;
            }
            q
        };
        let n = ((max_abs_diff(from, to) / 0.02).ceil() as usize).clamp(1, 500);
        for k in 1..=n {
            let q = lerp(k as f64 / n as f64);
            let tcp = self.model.fk(&q);
            if let Some(reason) = self.would_hit(&q, &tcp) {
                let t = tcp.translation.vector;
                return Err(SimError::Unreachable {
                    target_m: [t.x, t.y, t.z],
                    reason,
                });
            }
        }
        const FAR_M: f64 = 0.02;
        let tool = &self.p.tool;
        let reach = tool.reach();
        let now = self
            .scene
            .contacts(tool, &self.model.fk(from))
            .iter()
            .map(|c| c.depth)
            .fold(0.0, f64::max);
        let limit = now.max(TOUCH_SLACK_M) + 1e-9;
        let room = now.max(self.p.contact_tolerance).max(limit);
        let ws = &self.p.workspace;
        let mut u = 0.0;
        loop {
            let f = self.model.frames(&lerp(u));
            let p = f.tcp.translation.vector;
            if !ws.contains(&p, JOINT_PATH_BOX_SLACK_M) {
                return Err(SimError::OutsideWorkspace {
                    target_m: [p.x, p.y, p.z],
                });
            }
            let gap = match self.scene.gap(tool, &f.tcp, FAR_M) {
                Some((d, part, plate)) if -d > limit => {
                    return Err(SimError::Unreachable {
                        target_m: [p.x, p.y, p.z],
                        reason: format!("the {part} would hit the {}", body::part_label(plate)),
                    });
                }
                Some((d, ..)) => d,
                None => FAR_M,
            };
            if u >= 1.0 {
                return Ok(());
            }
            // how fast the TCP and the tool's farthest points move per unit of u, here
            let (mut tcp_rate, mut tool_rate) = (0.0, 0.0);
            for (i, j) in self.model.joints().iter().enumerate() {
                let axis = f.links[i].rotation * j.axis.into_inner();
                let r = (p - f.links[i].translation.vector).cross(&axis).norm();
                let d = (to[i] - from[i]).abs();
                tcp_rate += d * r;
                tool_rate += d * (r + reach);
            }
            let to_faces = (0..3)
                .map(|k| (p[k] - ws.min[k]).min(ws.max[k] - p[k]))
                .fold(f64::INFINITY, f64::min)
                + JOINT_PATH_BOX_SLACK_M;
            // (positive: the numerators are; infinite where nothing moves)
            let du = ((gap + room).max(TOOL_WAY_STEP_M) / tool_rate)
                .min(to_faces.max(TOOL_WAY_STEP_M) / tcp_rate);
            u = (u + du).min(1.0);
        }
    }

    /// The plan that goes along `legs` from where the arm stands, each leg checked from where
    /// the one before ends (a straight leg as [`Self::check_line`], one in joint space as
    /// [`Self::check_joint_path`]).
    fn plan_legs(&self, legs: &[Leg]) -> Result<Plan, SimError> {
        let (mut q, mut pose) = (self.q, self.tcp);
        let mut plans = Vec::new();
        for leg in legs {
            match *leg {
                Leg::Line(goal) => {
                    let turn = turn_toward(&pose.rotation, &goal.rotation, &Vector3::zeros());
                    let (rates, end) = self.check_line(&q, &pose, &goal, &turn)?;
                    plans.push(Plan::Linear(Box::new(Linear::new(pose, goal, turn, rates))));
                    (q, pose) = (end, goal);
                }
                Leg::Joints(goal) => {
                    self.check_joint_path(&q, &goal)?;
                    plans.push(Plan::Joint(Box::new(JointMove {
                        start: q,
                        goal,
                        s: 0.0,
                        s_dot: 0.0,
                        restart: true,
                        then: None,
                    })));
                    (q, pose) = (goal, self.model.fk(&goal));
                }
            }
        }
        let mut plan = Plan::Idle;
        for mut p in plans.into_iter().rev() {
            let then = (!matches!(plan, Plan::Idle)).then(|| Box::new(plan));
            match &mut p {
                Plan::Linear(l) => l.then = then,
                Plan::Joint(j) => j.then = then,
                _ => {}
            }
            plan = p;
        }
        Ok(plan)
    }

    /// Starts `Home`: the first of these ways that is clear, each checked as a whole before it
    /// starts: the straight line to the home pose, then the joints to the home configuration;
    /// where the tool is below 10 mm above a plate's top, the same after rising clear of the
    /// plates ([`Scene::rise_clear`]: along the plate's normal to 10 mm above its top); a
    /// straight line to the home position without turning the tool, then the joints (the
    /// wrist turns the tool at home, high above everything; the line to the home pose may
    /// need a change of configuration on the way, a wrist turned over); the same after the
    /// rise; the joints' own way home; the rise, then the joints' way; the wrist's joints
    /// first, then the rest; the arm's first, then the wrist's. Refused with the straight way's
    /// reason when none is clear.
    fn start_home(&mut self) -> Result<(), SimError> {
        let home = self.p.home;
        let goal = self.model.fk(&home);
        let rise = self
            .scene
            .rise_clear(&self.p.tool, &self.tcp, HOME_RISE_CLEARANCE_M);
        // the home position, the tool held as it is
        let above = |from: &Isometry3<f64>| Isometry3::from_parts(goal.translation, from.rotation);
        let mut ways = vec![vec![Leg::Line(goal), Leg::Joints(home)]];
        if let Some(r) = rise {
            ways.push(vec![Leg::Line(r), Leg::Line(goal), Leg::Joints(home)]);
        }
        ways.push(vec![Leg::Line(above(&self.tcp)), Leg::Joints(home)]);
        if let Some(r) = rise {
            ways.push(vec![Leg::Line(r), Leg::Line(above(&r)), Leg::Joints(home)]);
        }
        ways.push(vec![Leg::Joints(home)]);
        if let Some(r) = rise {
            ways.push(vec![Leg::Line(r), Leg::Joints(home)]);
        }
        // the joints in two steps: the wrist first, or the arm first
        let (mut wrist, mut arm) = (self.q, home);
        wrist[3..].copy_from_slice(&home[3..]);
        arm[3..].copy_from_slice(&self.q[3..]);
        ways.push(vec![Leg::Joints(wrist), Leg::Joints(home)]);
        ways.push(vec![Leg::Joints(arm), Leg::Joints(home)]);
        let mut first = None;
        for way in &ways {
            match self.plan_legs(way) {
                Ok(plan) => {
                    if self.p.undo_depth > 0 {
                        if self.undo.len() >= self.p.undo_depth {
                            self.undo.remove(0);
                        }
                        let start = self.reference_pose();
                        self.undo.push((
                            start,
                            turn_toward(&start.rotation, &goal.rotation, &Vector3::zeros()),
                        ));
                    }
                    self.plan = plan;
                    self.protective = false;
                    self.last_error = None;
                    return Ok(());
                }
                Err(e) => {
                    first.get_or_insert(e);
                }
            }
        }
        match first {
            Some(e) => self.reject(e),
            None => Ok(()),
        }
    }

    /// The joints' own way toward their goal would take the arm where [`Self::would_hit`]
    /// refuses to go (the goal is clear, but the joints lag behind it and cut across, as near
    /// the wrist's singularity): every joint brakes, the follow setpoint starts again from
    /// where the tool is (the path not passed forgotten) and a move ends; the reason stays in
    /// the status.
    fn short_of_a_collision(&mut self, reason: String, dt: f64) {
        self.brake(dt);
        let t = self.tcp.translation.vector;
        self.last_error = Some(SimError::Unreachable {
            target_m: [t.x, t.y, t.z],
            reason,
        });
        match &mut self.plan {
            Plan::Follow(f) => f.resync = true,
            _ => self.plan = Plan::Idle,
        }
        self.q_goal = self.q;
        self.q_goal_prev = self.q;
    }

    /// Where the joints would stand if they braked from `qn` moving at `vn` (together, as
    /// `brake_step`: every joint stops when the fastest does).
    fn stopping_point(&self, qn: &Joints, vn: &Joints) -> Joints {
        let fastest = vn.iter().fold(0.0, |a: f64, b| a.max(b.abs()));
        let mut qs = *qn;
        for i in 0..DOF {
            let d = vn[i] * fastest / (2.0 * self.p.stop_deceleration);
            qs[i] = self.model.joints()[i].clamp(qs[i] + d);
        }
        qs
    }

    /// Starts a straight move from the TCP to `goal`, turning by (the nearest turn to)
    /// `turn`: for a `relative` command (a move or rotation by some amount, which starts from
    /// the goal of a move still running) on top of what that move has still to turn; for an
    /// absolute goal by `turn` alone (zero: the shortest way).
    fn start_line(
        &mut self,
        goal: Isometry3<f64>,
        remember: bool,
        turn: Vector3<f64>,
        relative: bool,
    ) -> Result<(), SimError> {
        let start = self.reference_pose();
        let from = self.tcp;
        let intended = if relative {
            self.turn_ahead() + turn
        } else {
            turn
        };
        let path_turn = turn_toward(&from.rotation, &goal.rotation, &intended);
        let rates = match self.check_line(&self.q, &from, &goal, &path_turn) {
            Ok((rates, _)) => rates,
            Err(e) => return self.reject(e),
        };
        if remember && self.p.undo_depth > 0 {
            if self.undo.len() >= self.p.undo_depth {
                self.undo.remove(0);
            }
            // what this command turns from where it starts, so that undo turns it back
            let own = if relative {
                turn
            } else {
                turn_toward(&start.rotation, &goal.rotation, &turn)
            };
            self.undo.push((start, own));
        }
        let turn = path_turn;
        self.plan = Plan::Linear(Box::new(Linear::new(self.tcp, goal, turn, rates)));
        self.protective = false;
        self.last_error = None;
        Ok(())
    }

    /// Execute a command. Rejected commands change nothing and are also kept as `last_error`;
    /// an accepted one, whatever it is (a move, `Resume`, the gripper, `Faster`...), clears it.
    pub fn command(&mut self, cmd: Command) -> Result<(), SimError> {
        let r = self.execute(cmd);
        if r.is_ok() {
            self.last_error = None;
        }
        r
    }

    fn execute(&mut self, cmd: Command) -> Result<(), SimError> {
        match cmd {
            Command::Stop => {
                self.estop = true;
                self.plan = Plan::Idle;
                // The fingers stop where they are, and do not go on after the reset.
                self.gripper.target = self.gripper.opening;
                Ok(())
            }
            Command::Reset => {
                self.estop = false;
                self.paused = false;
                self.protective = false;
                self.last_error = None;
                Ok(())
            }
            Command::Pause => {
                self.paused = true;
                Ok(())
            }
            Command::Resume => {
                if self.estop {
                    return self.reject(SimError::EStopLatched);
                }
                self.paused = false;
                self.protective = false;
                Ok(())
            }
            Command::Faster | Command::Slower | Command::SetSpeed(_) => {
                let s = match cmd {
                    Command::Faster => self.speed_scale * self.p.speed_step,
                    Command::Slower => self.speed_scale / self.p.speed_step,
                    Command::SetSpeed(s) if s.is_finite() && s > 0.0 => s,
                    _ => {
                        return self.reject(SimError::InvalidCommand(
                            "speed scale must be finite and positive".into(),
                        ));
                    }
                };
                self.speed_scale = s.clamp(self.p.min_speed_scale, 1.0);
                Ok(())
            }
            Command::Gripper(g) => {
                self.check_motion_allowed()?;
                self.gripper.command(&self.p.gripper, g);
                Ok(())
            }
            Command::Follow => {
                self.check_motion_allowed()?;
                if !self.following() {
                    self.plan = Plan::Follow(Box::new(Follow {
                        setpoint: self.tcp,
                        prev: None,
                        latest: None,
                        pending: VecDeque::new(),
                        speed: 0.0,
                        turn_rate: 0.0,
                        trail: None,
                        resync: true,
                    }));
                }
                self.protective = false;
                Ok(())
            }
            Command::StopFollow => {
                if self.following() {
                    self.plan = Plan::Idle;
                }
                Ok(())
            }
            Command::MoveBy { delta } => {
                self.check_motion_allowed()?;
                let d = vec3(delta, "delta")?;
                let r = self.reference_pose();
                self.start_line(
                    Isometry3::from_parts(Translation3::from(r.translation.vector + d), r.rotation),
                    true,
                    Vector3::zeros(),
                    true,
                )
            }
            Command::MoveAlong {
                direction,
                distance,
            } => {
                self.check_motion_allowed()?;
                let dir = vec3(direction, "direction")?;
                let Some(u) = unit(dir) else {
                    return self
                        .reject(SimError::InvalidCommand("direction has zero length".into()));
                };
                if !distance.is_finite() {
                    return self.reject(SimError::InvalidCommand("distance is not finite".into()));
                }
                let r = self.reference_pose();
                self.start_line(
                    Isometry3::from_parts(
                        Translation3::from(r.translation.vector + u * distance),
                        r.rotation,
                    ),
                    true,
                    Vector3::zeros(),
                    true,
                )
            }
            Command::MoveTo { pose } => {
                self.check_motion_allowed()?;
                let Some(goal) = pose.to_isometry() else {
                    return self.reject(SimError::InvalidCommand("pose is not finite".into()));
                };
                self.start_line(goal, true, Vector3::zeros(), false)
            }
            Command::Rotate { axis, angle } => {
                self.check_motion_allowed()?;
                let a = vec3(axis, "axis")?;
                let Some(u) = unit(a) else {
                    return self.reject(SimError::InvalidCommand("axis has zero length".into()));
                };
                if !angle.is_finite() {
                    return self.reject(SimError::InvalidCommand("angle is not finite".into()));
                }
                if angle.abs() >= core::f64::consts::TAU - 1e-9 {
                    // (a full turn leaves the tool as it was, and the wrist's range is one
                    // full turn either way from its middle)
                    return self.reject(SimError::InvalidCommand(
                        "a rotation turns less than a full turn".into(),
                    ));
                }
                let r = self.reference_pose();
                let rot =
                    UnitQuaternion::from_axis_angle(&Unit::new_unchecked(u), angle) * r.rotation;
                self.start_line(
                    Isometry3::from_parts(r.translation, rot),
                    true,
                    u * angle,
                    true,
                )
            }
            Command::Home => {
                self.check_motion_allowed()?;
                self.start_home()
            }
            Command::Undo => {
                self.check_motion_allowed()?;
                let Some((goal, turned)) = self.undo.last().copied() else {
                    return self.reject(SimError::NothingToUndo);
                };
                // back the way it went ("rotate 270 degrees" is undone by 270 the other way)
                self.start_line(goal, false, -turned, false)?;
                self.undo.pop();
                Ok(())
            }
        }
    }

    /// Advance the simulation by `dt` seconds (0 < dt <= `max_dt`).
    pub fn step(&mut self, dt: f64) -> Result<(), SimError> {
        if !(dt.is_finite() && dt > 0.0 && dt <= self.p.max_dt) {
            return Err(SimError::InvalidDt {
                dt_s: dt,
                max_s: self.p.max_dt,
            });
        }
        self.time += dt;
        let ramp = self.p.max_linear_acceleration / self.p.max_linear_speed * dt;
        self.limit_scale = if self.speed_scale >= self.limit_scale {
            self.speed_scale
        } else {
            (self.limit_scale - ramp).max(self.speed_scale)
        };
        // The fingers are an actuator like the joints: they stand while the arm is stopped or
        // paused, the states in which a gripper command is refused. A stale operator stream
        // (dead-man) and a protective stop do not hold them: gripper commands are
        // instructions of their own, accepted then (opening the fingers after a collision
        // releases what they hold).
        if !(self.estop || self.paused) {
            self.gripper.step(&self.p.gripper, dt);
        }
        let before = self.tcp.translation.vector;
        let mut body_depth = None;
        if self.held() {
            self.brake(dt);
            match &mut self.plan {
                Plan::Linear(l) => {
                    l.restart = true;
                    l.s_dot = 0.0;
                }
                Plan::Joint(j) => {
                    j.restart = true;
                    j.s_dot = 0.0;
                }
                Plan::Follow(f) => f.resync = true,
                _ => {}
            }
            self.q_goal = self.q;
            self.q_goal_prev = self.q;
        } else {
            let goal = self.plan_goal(dt);
            self.q_goal_prev = self.q_goal;
            self.q_goal = goal;
            let (qn, vn) = self.cap_tool_speed(self.limit(dt), dt);
            if let Some(reason) = self.step_would_hit(&qn, &vn, dt) {
                self.short_of_a_collision(reason, dt);
            } else {
                match self.guard(&qn, &vn) {
                    Err(e) => {
                        self.protective = true;
                        self.plan = Plan::Idle;
                        self.last_error = Some(e);
                        self.brake(dt);
                        self.q_goal = self.q;
                        self.q_goal_prev = self.q;
                    }
                    Ok(depth) => {
                        self.q = qn;
                        self.v = vn;
                        self.tcp = self.model.fk(&self.q);
                        self.finish_plan();
                        body_depth = Some(depth);
                    }
                }
            }
        }
        self.ee_speed = (self.tcp.translation.vector - before).norm() / dt;
        match body_depth {
            // the guard looked at this pose already
            Some(d) => {
                self.contacts = self.scene.contacts(&self.p.tool, &self.tcp);
                self.body_depth = d;
            }
            None => self.refresh_contacts(),
        }
        Ok(())
    }

    /// Brake the joints together, the fastest at the stop deceleration.
    fn brake(&mut self, dt: f64) {
        let m = self.p.stop_deceleration * dt;
        brake_step(self.model.joints(), &mut self.q, &mut self.v, m, dt);
        self.tcp = self.model.fk(&self.q);
    }

    /// The joint goal for this step from the plan.
    fn plan_goal(&mut self, dt: f64) -> Joints {
        // The plans' speed limits too come down no faster than the tool may brake (a
        // lowered speed in mid-move or while following).
        let scale = self.limit_scale;
        let (vl, vw) = (
            self.p.max_linear_speed * scale,
            self.p.max_angular_speed * scale,
        );
        let (al, aw) = (
            self.p.max_linear_acceleration,
            self.p.max_angular_acceleration,
        );
        let (tcp, q_now) = (self.tcp, self.q);
        let now = self.time;
        let max_interval = self.p.max_target_interval;
        let mut follow_before = None;
        let setpoint = match &mut self.plan {
            Plan::Idle => return self.q_goal,
            Plan::Joint(j) => {
                if j.restart {
                    j.start = q_now;
                    j.s = 0.0;
                    j.s_dot = 0.0;
                    j.restart = false;
                }
                // every joint within its limits (the same share as along a straight move)
                let (mut vmax, mut amax) = (f64::INFINITY, f64::INFINITY);
                for (i, spec) in self.model.joints().iter().enumerate() {
                    let d = (j.goal[i] - j.start[i]).abs();
                    if d > 1e-12 {
                        vmax = vmax.min(JOINT_RATE_SHARE * scale * spec.max_velocity / d);
                        amax = amax.min(JOINT_RATE_SHARE * spec.max_acceleration / d);
                    }
                }
                advance(&mut j.s, &mut j.s_dot, vmax, amax, dt);
                if j.s >= 1.0 {
                    return j.goal;
                }
                let mut q = j.start;
                for (q, g) in q.iter_mut().zip(&j.goal) {
                    *q += (g - *q) * j.s;
                }
                return q;
            }
            Plan::Linear(l) => {
                if l.restart {
                    // the turn still ahead, the same way round, from where the arm stands
                    l.turn = turn_toward(&tcp.rotation, &l.goal.rotation, &(l.turn * (1.0 - l.s)));
                    l.rates = l.rates.rest(l.s);
                    l.start = tcp;
                    l.s = 0.0;
                    l.s_dot = 0.0;
                    l.restart = false;
                }
                let len = (l.goal.translation.vector - l.start.translation.vector).norm();
                let ang = l.turn.norm();
                let (mut vmax, mut amax) = (f64::INFINITY, f64::INFINITY);
                if len > 1e-9 {
                    vmax = vmax.min(vl / len);
                    amax = amax.min(al / len);
                }
                if ang > 1e-9 {
                    vmax = vmax.min(vw / ang);
                    amax = amax.min(aw / ang);
                }
                // what the joints can follow: their speed (x speed scale) and acceleration,
                // the latter shared between speeding up along the path and its bends
                let r = l.rates;
                if r.velocity > 0.0 {
                    vmax = vmax.min(JOINT_RATE_SHARE * scale / r.velocity);
                }
                if r.curvature > 0.0 {
                    vmax = vmax.min((JOINT_RATE_SHARE / 2.0 / r.curvature).sqrt());
                }
                if r.acceleration > 0.0 {
                    amax = amax.min(JOINT_RATE_SHARE / 2.0 / r.acceleration);
                }
                advance(&mut l.s, &mut l.s_dot, vmax, amax, dt);
                along_line(&l.start, &l.goal, &l.turn, l.s)
            }
            Plan::Follow(f) => {
                follow_before = Some(f.setpoint);
                if f.resync {
                    f.setpoint = tcp;
                    f.pending.clear();
                    f.resync = false;
                    f.speed = 0.0;
                    f.turn_rate = 0.0;
                    f.trail = None;
                }
                let desired = match (f.prev, f.latest) {
                    (Some((tp, pp)), Some((tl, pl))) => {
                        let interval = (tl - tp).clamp(dt, max_interval);
                        lerp_pose(&pp, &pl, ((now - tl) / interval).clamp(0.0, 1.0))
                    }
                    _ => f.setpoint,
                };
                // Walk along the received path (through the targets not yet passed, then
                // toward the interpolated one) at a speed that can still stop at the newest
                // target with the linear acceleration limit, and slow down to each corner's
                // speed before it: when the hand stops or turns back, the tool stops where it
                // did instead of running past it.
                let mut pos = f.setpoint.translation.vector;
                let room = stopping_room(
                    pos,
                    f.trail,
                    f.pending
                        .iter()
                        .chain(f.latest.as_ref().map(|l| &l.1))
                        .map(|w| w.translation.vector),
                );
                let speed = (f.speed + al * dt).min(vl).min(brake_speed(room, al, dt));
                let mut budget = speed * dt;
                let before = pos;
                let heading = loop {
                    let (goal, rot) = match f.pending.front() {
                        Some(w) => (w.translation.vector, w.rotation),
                        None => (desired.translation.vector, desired.rotation),
                    };
                    let d = goal - pos;
                    let n = d.norm();
                    if n > budget {
                        pos += d * (budget / n);
                        budget = 0.0;
                        break rot;
                    }
                    pos = goal;
                    budget -= n;
                    if f.pending.pop_front().is_none() {
                        break rot;
                    }
                };
                // the speed along the path (what was walked), not the step's displacement: where
                // a tracker's noise zigzags the path, the displacement is a fraction of the walk,
                // and taken for the speed it held the setpoint back (behind a 25 mm/s hand with
                // 0.4 mm of noise it fell 30 mm behind and stayed there)
                f.speed = (speed * dt - budget) / dt;
                // the trail: a point dragged behind the setpoint on a string of CORNER_SPAN_M
                let tail = f.trail.unwrap_or(before);
                let gap = (pos - tail).norm();
                f.trail = Some(if gap > CORNER_SPAN_M {
                    pos - (pos - tail) * (CORNER_SPAN_M / gap)
                } else {
                    tail
                });
                // the orientation the same way: at up to the angular speed, speeding up and
                // slowing down at the angular acceleration limit
                let ang = f.setpoint.rotation.angle_to(&heading);
                let rate = (f.turn_rate + aw * dt)
                    .min(vw)
                    .min(brake_speed(ang, aw, dt));
                let frac = if ang > rate * dt {
                    rate * dt / ang
                } else {
                    1.0
                };
                f.turn_rate = ang * frac / dt;
                let rot = f
                    .setpoint
                    .rotation
                    .try_slerp(&heading, frac, 1e-9)
                    .unwrap_or(heading);
                f.setpoint = Isometry3::from_parts(Translation3::from(pos), rot);
                f.setpoint
            }
        };
        let seed = self.q_goal;
        let t = setpoint.translation.vector;
        let solved = match self.ik.solve(&self.model, &setpoint, &seed) {
            Ok(s) if max_abs_diff(&s.joints, &seed) <= self.p.max_ik_jump => {
                match self.would_hit(&s.joints, &setpoint) {
                    Some(reason) => Err(reason),
                    None => Ok(s.joints),
                }
            }
            Ok(_) => Err("the path needs a change of arm configuration".into()),
            Err(e) => Err(e.to_string()),
        };
        match solved {
            Ok(joints) => {
                // following again after the path left the arm's reach: that error is over
                if follow_before.is_some()
                    && matches!(self.last_error, Some(SimError::Unreachable { .. }))
                {
                    self.last_error = None;
                }
                joints
            }
            Err(reason) => {
                self.last_error = Some(SimError::Unreachable {
                    target_m: [t.x, t.y, t.z],
                    reason,
                });
                match (&mut self.plan, follow_before) {
                    // the setpoint waits where the arm could still go (the last pose it
                    // reached) instead of walking on without it, and, as after a hold, forgets
                    // the path it has not passed: it goes straight for the newest target once
                    // that is in reach (before, it walked on along the path while the joints
                    // stood, then cut across in joint space to catch up)
                    (Plan::Follow(f), Some(b)) => {
                        f.setpoint = b;
                        f.speed = 0.0;
                        f.turn_rate = 0.0;
                        f.trail = None;
                        f.pending.clear();
                    }
                    (Plan::Follow(_), None) => {}
                    _ => self.plan = Plan::Idle,
                }
                seed
            }
        }
    }

    /// Joint limiter: velocity (scaled), acceleration, braking before position limits.
    ///
    /// Velocity and acceleration limits scale every joint's command by one common factor (the
    /// joint nearest its limit decides), so a saturated arm slows down along its path instead of
    /// bending it: clipping each joint on its own would change the joint-space direction and move
    /// the TCP off the path whenever the goal jumps ahead (a burst of late targets). The braking
    /// envelope before the position limits stays per joint: it is a safety bound.
    fn limit(&self, dt: f64) -> (Joints, Joints) {
        let joints = self.model.joints();
        let mut v_des = [0.0; DOF];
        let mut kv: f64 = 1.0;
        for i in 0..DOF {
            let j = &joints[i];
            let vmax = j.max_velocity * self.limit_scale;
            let e = self.q_goal[i] - self.q[i];
            let v_ff = (self.q_goal[i] - self.q_goal_prev[i]) / dt;
            // error not explained by the goal's own motion this step
            let e_rel = e - v_ff * dt;
            let rel = e_rel.signum()
                * (e_rel.abs() / dt).min(brake_speed(e_rel.abs(), j.max_acceleration, dt));
            v_des[i] = v_ff + rel;
            if v_des[i].abs() > vmax {
                kv = kv.min(vmax / v_des[i].abs());
            }
        }
        let mut ka: f64 = 1.0;
        for i in 0..DOF {
            v_des[i] *= kv;
            let dv = (v_des[i] - self.v[i]).abs();
            let amax = joints[i].max_acceleration * dt;
            if dv > amax {
                ka = ka.min(amax / dv);
            }
        }
        let mut qn = self.q;
        let mut vn = self.v;
        for i in 0..DOF {
            let j = &joints[i];
            let (q, v) = (self.q[i], self.v[i]);
            let a = j.max_acceleration;
            let mut v_new = v + ka * (v_des[i] - v);
            v_new = v_new.clamp(-j.max_velocity, j.max_velocity);
            v_new = v_new.clamp(
                -brake_speed(q - j.lower, a, dt),
                brake_speed(j.upper - q, a, dt),
            );
            vn[i] = v_new;
            qn[i] = j.clamp(q + v_new * dt);
        }
        (qn, vn)
    }

    /// The tool's own speed limits (linear and angular, x speed scale) on the joint limiter's
    /// step: catching up with a goal it lags behind, the joints could move the tool faster than
    /// the plan does; then the whole step is scaled down (every joint by one factor, so the
    /// path is kept).
    fn cap_tool_speed(&self, (qn, vn): (Joints, Joints), dt: f64) -> (Joints, Joints) {
        let vl = self.p.max_linear_speed * self.limit_scale;
        let vw = self.p.max_angular_speed * self.limit_scale;
        let next = self.model.fk(&qn);
        let lin = (next.translation.vector - self.tcp.translation.vector).norm() / dt;
        let ang = self.tcp.rotation.angle_to(&next.rotation) / dt;
        let mut k = (vl / lin).min(vw / ang);
        if k.is_nan() || k >= 1.0 {
            return (qn, vn);
        }
        let joints = self.model.joints();
        // no joint may change its velocity by more than its acceleration allows: scaling a
        // braking joint's velocity down further would (the limiter's step respects it, and
        // every factor between it and 1 that each joint's bound leaves is as good)
        for i in 0..DOF {
            let (v0, v1) = (self.v[i], vn[i]);
            let a = joints[i].max_acceleration * dt;
            let least = if v1 > 0.0 {
                (v0 - a) / v1
            } else if v1 < 0.0 {
                (v0 + a) / v1
            } else {
                0.0
            };
            k = k.max(least);
        }
        let k = k.min(1.0);
        let mut q = self.q;
        let mut v = vn;
        for i in 0..DOF {
            v[i] *= k;
            q[i] = joints[i].clamp(self.q[i] + (qn[i] - self.q[i]) * k);
        }
        (q, v)
    }

    /// The stopping point of a candidate state must keep the TCP in the box and out of the
    /// plates, and the arm's body out of the table, the plates and itself.
    /// `Ok` with how deep the body is in a collision at `qn` (0: none).
    fn guard(&self, qn: &Joints, vn: &Joints) -> Result<f64, SimError> {
        let qs = self.stopping_point(qn, vn);
        // the box's own edge is a valid place to go ("follow me into the corner"): the joints'
        // approach to it may bulge out by micrometres, which is no reason to stop
        let tol = GUARD_BOX_SLACK_M.max(self.p.ik.position_tolerance * 10.0);
        let mut at_qn = 0.0;
        for (k, q) in [qn, &qs].into_iter().enumerate() {
            let pose = self.model.fk(q);
            let p = pose.translation.vector;
            if !self.p.workspace.contains(&p, tol) {
                return Err(SimError::OutsideWorkspace {
                    target_m: [p.x, p.y, p.z],
                });
            }
            let deepest = self
                .scene
                .contacts(&self.p.tool, &pose)
                .into_iter()
                .max_by(|a, b| a.depth.total_cmp(&b.depth));
            if let Some(c) = deepest {
                let now = self.contacts.iter().map(|c| c.depth).fold(0.0, f64::max);
                if c.depth > self.p.contact_tolerance && c.depth > now + 1e-9 {
                    return Err(SimError::Collision {
                        part: c.part.to_string(),
                        object: c.object.clone(),
                        depth_mm: c.depth * 1e3,
                    });
                }
            }
            // the arm's links against the table, the plates and each other, the tool against
            // the table and the links (an arm already in one may move out of it, not further
            // in)
            let body = self
                .body
                .deepest(&self.model, q, &pose, &self.p.tool, &self.scene);
            let depth = body.as_ref().map_or(0.0, |c| c.depth);
            if let Some(c) = body
                && c.depth > self.p.contact_tolerance
                && c.depth > self.body_depth + 1e-9
            {
                return Err(SimError::Collision {
                    part: c.part,
                    object: c.object,
                    depth_mm: c.depth * 1e3,
                });
            }
            if k == 0 {
                at_qn = depth;
            }
        }
        Ok(at_qn)
    }

    fn finish_plan(&mut self) {
        let settled =
            max_abs_diff(&self.q, &self.q_goal) < 1e-9 && self.v.iter().all(|v| v.abs() < 1e-9);
        if !settled {
            return;
        }
        match &mut self.plan {
            Plan::Linear(l) if l.s >= 1.0 => {
                self.plan = l.then.take().map_or(Plan::Idle, |p| *p);
            }
            Plan::Joint(j) if j.s >= 1.0 => {
                self.plan = j.then.take().map_or(Plan::Idle, |p| *p);
            }
            _ => {}
        }
    }

    /// A snapshot of the arm.
    pub fn status(&self) -> RobotStatus {
        let held = self.held();
        // the fingers too: they travel unless stopped or paused (a client waiting for
        // `!moving` must not lift before they have closed)
        let fingers = self.gripper.moving() && !(self.estop || self.paused);
        let moving = fingers || self.v.iter().any(|v| v.abs() > 1e-9);
        let t = self.tcp.translation.vector;
        RobotStatus {
            time: self.time,
            joints: self.q,
            joint_velocities: self.v,
            ee: Pose::from(&self.tcp),
            ee_mm: [t.x * 1e3, t.y * 1e3, t.z * 1e3],
            ee_speed: self.ee_speed,
            gripper: self.gripper,
            activity: match self.plan {
                Plan::Idle => Activity::Idle,
                Plan::Linear(ref l) if l.then.is_some() => Activity::Homing,
                Plan::Linear(_) => Activity::Moving,
                Plan::Joint(_) => Activity::Homing,
                Plan::Follow(_) => Activity::Following,
            },
            flags: StatusFlags {
                moving,
                holding: held,
                collision: !self.contacts.is_empty(),
                protective_stop: self.protective,
                estop: self.estop,
                paused: self.paused,
                following: self.following(),
                deadman_hold: !self.fresh,
            },
            speed_scale: self.speed_scale,
            contacts: self.contacts.clone(),
            last_error: self.last_error.clone(),
        }
    }

    /// Whether the arm has nothing left to do (idle plan, joints standing still; the gripper's
    /// fingers may still be travelling: see `status().flags.moving`).
    pub fn is_settled(&self) -> bool {
        matches!(self.plan, Plan::Idle) && self.v.iter().all(|v| v.abs() < 1e-9)
    }
}

fn max_abs_diff(a: &Joints, b: &Joints) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn named_directions() {
        assert_eq!(Command::named_direction("Left"), Some([0.0, 1.0, 0.0]));
        assert_eq!(Command::named_direction(" D "), Some([0.0, 0.0, -1.0]));
        assert_eq!(Command::named_direction("sideways"), None);
    }

    #[test]
    fn defaults_are_valid() {
        let a = SimArm::farhand_default();
        assert!(a.is_settled());
        assert!(a.status().contacts.is_empty());
    }

    #[test]
    fn brake_speed_never_overshoots() {
        for &(d, a, dt) in &[
            (0.1, 8.0, 0.01),
            (1e-5, 8.0, 0.01),
            (0.37, 15.0, 0.004),
            (2.0, 1.0, 0.05),
        ] {
            let mut q = 0.0;
            let mut v: f64 = brake_speed(d, a, dt);
            loop {
                q += v * dt;
                assert!(q <= d + 1e-12, "{d} {a} {dt}: {q}");
                if v <= 0.0 {
                    break;
                }
                v = (v - a * dt).max(0.0);
            }
        }
    }

    #[test]
    fn bad_params_and_dt_rejected() {
        let m = ArmModel::farhand_arm();
        let p = SimParams {
            control_rate_hz: 0.0,
            ..Default::default()
        };
        assert!(SimArm::new(m.clone(), Scene::empty(), p).is_err());
        let p = SimParams {
            home: [0.0; DOF],
            ..Default::default()
        };
        assert!(
            SimArm::new(m, Scene::empty(), p).is_err(),
            "zero pose is outside the box"
        );
        let mut a = SimArm::farhand_default();
        assert!(a.step(0.0).is_err());
        assert!(a.step(f64::NAN).is_err());
        assert!(a.step(1.0).is_err());
    }

    #[test]
    fn home_from_beside_itself_takes_the_joints_way_when_the_straight_one_would_hit() {
        // where a review's follow left the arm, the forearm 5.0 mm from the upper arm: every
        // straight line home brings them closer (before: home refused, no way out but guessing
        // a direction to move in)
        let mut arm = SimArm::farhand_default();
        arm.q = [-0.8852, 0.4738, 1.1545, 2.1064, 1.4140, -2.9190];
        arm.q_goal = arm.q;
        arm.q_goal_prev = arm.q;
        arm.tcp = arm.model.fk(&arm.q);
        let gap = |arm: &SimArm| {
            let c = arm
                .body
                .self_contact(&arm.model, &arm.q, &arm.tcp, &arm.p.tool, 0.05);
            c.map_or(0.05, |c| 0.05 - c.depth)
        };
        let start_gap = gap(&arm);
        assert!(start_gap < SELF_CLEARANCE_M + 1e-3, "{start_gap}");
        let (home, goal) = (arm.p.home, arm.model.fk(&arm.p.home));
        let line = arm.plan_legs(&[Leg::Line(goal), Leg::Joints(home)]);
        assert!(
            matches!(&line, Err(SimError::Unreachable { reason, .. }) if reason.contains("would hit")),
            "{line:?}"
        );
        arm.command(Command::Home).unwrap();
        let mut closest = start_gap;
        for _ in 0..1000 {
            arm.step(0.01).unwrap();
            closest = closest.min(gap(&arm));
            if arm.is_settled() {
                break;
            }
        }
        assert!(max_abs_diff(&arm.q, &home) < 1e-6, "{:?}", arm.status());
        assert!(arm.last_error.is_none() && !arm.protective);
        assert!(
            closest >= start_gap.min(SELF_CLEARANCE_M) - 1e-9,
            "{closest}"
        );
    }
}
