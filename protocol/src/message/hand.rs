//! Hand frames and motion targets: the quantized high-rate streams.

use crate::wire::{
    Malformed, Reader, Writer, i16_to_m, i24_to_m, m_to_i16, m_to_i24, normalize_quat, u8_to_unit,
    unit_to_u8,
};

/// Number of WebXR hand joints.
pub const HAND_JOINTS: usize = 25;

/// WebXR `XRHandJoint` names, in the order joints are stored and sent.
pub const JOINT_NAMES: [&str; HAND_JOINTS] = [
    "wrist",
    "thumb-metacarpal",
    "thumb-phalanx-proximal",
    "thumb-phalanx-distal",
    "thumb-tip",
    "index-finger-metacarpal",
    "index-finger-phalanx-proximal",
    "index-finger-phalanx-intermediate",
    "index-finger-phalanx-distal",
    "index-finger-tip",
    "middle-finger-metacarpal",
    "middle-finger-phalanx-proximal",
    "middle-finger-phalanx-intermediate",
    "middle-finger-phalanx-distal",
    "middle-finger-tip",
    "ring-finger-metacarpal",
    "ring-finger-phalanx-proximal",
    "ring-finger-phalanx-intermediate",
    "ring-finger-phalanx-distal",
    "ring-finger-tip",
    "pinky-finger-metacarpal",
    "pinky-finger-phalanx-proximal",
    "pinky-finger-phalanx-intermediate",
    "pinky-finger-phalanx-distal",
    "pinky-finger-tip",
];

/// A position (metres) and a unit quaternion `[x, y, z, w]`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Pose {
    /// Position in metres.
    pub position: [f32; 3],
    /// Orientation as a unit quaternion `[x, y, z, w]`.
    pub orientation: [f32; 4],
}

impl Default for Pose {
    fn default() -> Self {
        Pose {
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
        }
    }
}

/// Which hand.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Hand {
    /// The left hand.
    Left,
    /// The right hand.
    Right,
}

/// One tracked hand at one instant, in the client's reference space (metres).
///
/// Wire layout (payload): `flags u8` (bit 0: right hand, bit 1: joints present, bits 2-7:
/// confidence × 63), `time_us u48`, palm position `3 × i24` in 0.1 mm, palm orientation
/// `quat48`, then if present 25 joints as `3 × i16` in 0.1 mm relative to the quantized palm
/// position. 22 bytes without joints, 172 with.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HandFrame {
    /// Which hand.
    pub hand: Hand,
    /// Capture time on the sender's clock, microseconds.
    pub time_us: u64,
    /// Tracking confidence in `[0, 1]` (sent in 1/63 steps).
    pub confidence: f32,
    /// Palm pose.
    pub palm: Pose,
    /// The 25 WebXR joint positions (absolute, metres) in [`JOINT_NAMES`] order.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joints: Option<Box<[[f32; 3]; HAND_JOINTS]>>,
}

fn write_pos24(w: &mut Writer<'_>, p: [f32; 3]) -> [i32; 3] {
    let q = p.map(m_to_i24);
    for c in q {
        w.i24(c);
    }
    q
}

impl HandFrame {
    /// A frame with only the palm: at `position` (client space, metres), neutral
    /// orientation, full confidence, no joints (what scripted operators and tests send).
    pub fn palm_only(hand: Hand, time_us: u64, position: [f32; 3]) -> HandFrame {
        HandFrame {
            hand,
            time_us,
            confidence: 1.0,
            palm: Pose {
                position,
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
            joints: None,
        }
    }

    pub(crate) fn encode(&self, w: &mut Writer<'_>) {
        let conf = (self.confidence.clamp(0.0, 1.0) * 63.0).round() as u8;
        let conf = if self.confidence.is_nan() { 0 } else { conf };
        let flags = u8::from(self.hand == Hand::Right)
            | (u8::from(self.joints.is_some()) << 1)
            | (conf << 2);
        w.u8(flags);
        w.u48(self.time_us);
        let palm_q = write_pos24(w, self.palm.position);
        w.quat48(self.palm.orientation);
        if let Some(joints) = &self.joints {
            for j in joints.iter() {
                for (axis, c) in j.iter().enumerate() {
                    let rel = f64::from(*c) - f64::from(i24_to_m(palm_q[axis]));
                    w.i16(m_to_i16(rel as f32));
                }
            }
        }
    }

    pub(crate) fn decode(r: &mut Reader<'_>) -> Result<Self, Malformed> {
        let flags = r.u8()?;
        let hand = if flags & 1 == 1 {
            Hand::Right
        } else {
            Hand::Left
        };
        let has_joints = flags & 2 != 0;
        let confidence = f32::from(flags >> 2) / 63.0;
        let time_us = r.u48()?;
        let palm_q = [r.i24()?, r.i24()?, r.i24()?];
        let orientation = r.quat48()?;
        let palm_m = palm_q.map(i24_to_m);
        let joints = if has_joints {
            let mut j = Box::new([[0.0f32; 3]; HAND_JOINTS]);
            for joint in j.iter_mut() {
                for (axis, c) in joint.iter_mut().enumerate() {
                    *c = palm_m[axis] + i16_to_m(r.i16()?);
                }
            }
            Some(j)
        } else {
            None
        };
        Ok(HandFrame {
            hand,
            time_us,
            confidence,
            palm: Pose {
                position: palm_m,
                orientation,
            },
            joints,
        })
    }
}

/// An end-effector target for a robot, in the robot's base frame (REP 103: x forward,
/// y left, z up; metres).
///
/// Wire layout: `time_us u48`, position `3 × i16` in 0.1 mm (±3.2767 m), orientation
/// `quat48`, gripper opening `u8` (0 closed .. 255 open). 19 bytes.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MotionTarget {
    /// Time of the hand sample this target comes from, sender clock, microseconds.
    pub time_us: u64,
    /// Target pose.
    pub pose: Pose,
    /// Gripper opening, 0 closed to 1 open.
    pub gripper: f32,
}

impl MotionTarget {
    pub(crate) fn encode(&self, w: &mut Writer<'_>) {
        w.u48(self.time_us);
        for c in self.pose.position {
            w.i16(m_to_i16(c));
        }
        w.quat48(self.pose.orientation);
        w.u8(unit_to_u8(self.gripper));
    }

    pub(crate) fn decode(r: &mut Reader<'_>) -> Result<Self, Malformed> {
        let time_us = r.u48()?;
        let position = [i16_to_m(r.i16()?), i16_to_m(r.i16()?), i16_to_m(r.i16()?)];
        let orientation = r.quat48()?;
        let gripper = u8_to_unit(r.u8()?);
        Ok(MotionTarget {
            time_us,
            pose: Pose {
                position,
                orientation,
            },
            gripper,
        })
    }
}

/// The operator's headset (the WebXR viewer) in the client's reference space, sampled with
/// the hand frames, so that the server's head-motion test (Du et al. eq 38-42, WebXR mode)
/// has the head's own motion to compare the hand tracker's with.
///
/// Wire layout: `time_us u48`, position `3 × i16` in 0.1 mm (±3.2767 m), orientation
/// `quat48`. 18 bytes.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ViewerPose {
    /// Capture time, sender clock (the same clock as its hand frames), microseconds.
    pub time_us: u64,
    /// Viewer pose.
    pub pose: Pose,
}

impl ViewerPose {
    pub(crate) fn encode(&self, w: &mut Writer<'_>) {
        w.u48(self.time_us);
        for c in self.pose.position {
            w.i16(m_to_i16(c));
        }
        w.quat48(self.pose.orientation);
    }

    pub(crate) fn decode(r: &mut Reader<'_>) -> Result<Self, Malformed> {
        let time_us = r.u48()?;
        let position = [i16_to_m(r.i16()?), i16_to_m(r.i16()?), i16_to_m(r.i16()?)];
        let orientation = r.quat48()?;
        Ok(ViewerPose {
            time_us,
            pose: Pose {
                position,
                orientation,
            },
        })
    }
}

impl Pose {
    /// This pose with its quaternion normalised (identity when degenerate).
    pub fn normalized(self) -> Pose {
        Pose {
            position: self.position,
            orientation: normalize_quat(self.orientation),
        }
    }
}
