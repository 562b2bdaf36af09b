//! Robot state snapshots (latest-wins stream).

use super::hand::Pose;
use crate::wire::{Malformed, Reader, Writer, i24_to_m, m_to_i24, u8_to_unit, unit_to_u8};

/// Status flags of a robot. On the wire a `u16` bit field (bit order as the fields).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct StatusFlags {
    /// The arm is moving.
    pub moving: bool,
    /// The gripper holds an object.
    pub holding: bool,
    /// The tool touches an obstacle (plate, peg).
    pub collision: bool,
    /// Emergency stop latched.
    pub estop: bool,
    /// Paused by the operator.
    pub paused: bool,
    /// Following the operator's hand.
    pub following: bool,
    /// Holding position because operator data went stale (dead-man).
    pub deadman: bool,
    /// The last command was refused or failed.
    pub error: bool,
}

impl StatusFlags {
    const COUNT: u32 = 8;

    /// The bit field.
    pub fn bits(self) -> u16 {
        [
            self.moving,
            self.holding,
            self.collision,
            self.estop,
            self.paused,
            self.following,
            self.deadman,
            self.error,
        ]
        .iter()
        .enumerate()
        .fold(0u16, |acc, (i, b)| acc | (u16::from(*b) << i))
    }

    /// Flags from a bit field; `None` when undefined bits are set.
    pub fn from_bits(b: u16) -> Option<Self> {
        if u32::from(b) >> Self::COUNT != 0 {
            return None;
        }
        let f = |i: u32| b & (1 << i) != 0;
        Some(StatusFlags {
            moving: f(0),
            holding: f(1),
            collision: f(2),
            estop: f(3),
            paused: f(4),
            following: f(5),
            deadman: f(6),
            error: f(7),
        })
    }
}

/// Most joints a robot state carries.
pub const MAX_JOINTS: usize = 16;

/// Joint angle quantum on the wire: one microradian.
pub const JOINT_QUANTUM_RAD: f64 = 1e-6;

/// A robot's state at one instant.
///
/// Wire layout: `time_us u48`, `flags u16`, `gripper u8` (0 closed .. 255 open),
/// end-effector position `3 × i24` in 0.1 mm, orientation `quat48`, `joint count u8`
/// (at most 16), then `count × i32` joint positions in microradians. 25 + 4n bytes.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RobotState {
    /// Robot clock, microseconds.
    pub time_us: u64,
    /// Joint positions, radians.
    pub joints: Vec<f32>,
    /// End-effector pose in the base frame (metres).
    pub ee: Pose,
    /// Gripper opening, 0 closed to 1 open.
    pub gripper: f32,
    /// Status flags.
    pub flags: StatusFlags,
}

impl RobotState {
    pub(crate) fn encode(&self, w: &mut Writer<'_>) {
        w.u48(self.time_us);
        w.u16(self.flags.bits());
        w.u8(unit_to_u8(self.gripper));
        for c in self.ee.position {
            w.i24(m_to_i24(c));
        }
        w.quat48(self.ee.orientation);
        let n = self.joints.len().min(MAX_JOINTS);
        w.u8(n as u8);
        for j in &self.joints[..n] {
            let q = (f64::from(*j) / JOINT_QUANTUM_RAD).round();
            let q = if q.is_nan() { 0.0 } else { q };
            w.u32(q.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32 as u32);
        }
    }

    pub(crate) fn decode(r: &mut Reader<'_>) -> Result<Self, Malformed> {
        let time_us = r.u48()?;
        let flags = StatusFlags::from_bits(r.u16()?).ok_or(Malformed::ReservedBits)?;
        let gripper = u8_to_unit(r.u8()?);
        let position = [i24_to_m(r.i24()?), i24_to_m(r.i24()?), i24_to_m(r.i24()?)];
        let orientation = r.quat48()?;
        let n = usize::from(r.u8()?);
        if n > MAX_JOINTS {
            return Err(Malformed::TooLong);
        }
        let mut joints = Vec::with_capacity(n);
        for _ in 0..n {
            joints.push((f64::from(r.u32()? as i32) * JOINT_QUANTUM_RAD) as f32);
        }
        Ok(RobotState {
            time_us,
            joints,
            ee: Pose {
                position,
                orientation,
            },
            gripper,
            flags,
        })
    }
}
