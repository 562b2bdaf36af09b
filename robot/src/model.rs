//! The arm model: a serial chain of six revolute joints read from a URDF string.
//!
//! The URDF is parsed with `urdf-rs` (from a `&str`; this crate never touches files). The chain is
//! the path from the URDF root link to a named tip link (the tool centre point). Fixed joints before
//! the first revolute joint fold into [`ArmModel::base_offset`]; fixed joints after the last one
//! fold into [`ArmModel::tool_offset`]. Joint limits (position, velocity, and — URDF 1.2 —
//! acceleration) come from each joint's `<limit>` tag; a joint without an acceleration limit
//! gets [`DEFAULT_ACCELERATION`] (one of 0 is refused, like a velocity limit of 0).
//!
//! Frames follow ROS REP 103: x forward, y left, z up, metres and radians.

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use std::collections::HashMap;

use crate::error::ModelError;

/// Number of movable joints the model supports (a 6-axis arm).
pub const DOF: usize = 6;

/// Joint positions, velocities or accelerations of the six axes (radians, rad/s, rad/s²).
pub type Joints = [f64; DOF];

/// Largest URDF text accepted, in bytes.
pub const MAX_URDF_BYTES: usize = 1 << 20;

/// Largest number of joints (movable or fixed) accepted in a URDF.
pub const MAX_URDF_JOINTS: usize = 256;

/// Deepest element nesting accepted in a URDF. A URDF needs five levels (robot, link, visual,
/// geometry, mesh); the XML reader under urdf-rs recurses once per level, and a few hundred
/// thousand levels (a megabyte of `<a>`) overflowed the stack and aborted the process.
pub const MAX_URDF_DEPTH: usize = 64;

/// Largest size (m) of a link's visual (a cylinder's radius or length, a box's side): far
/// beyond any arm, and where the collision queries' squares stay finite (a radius of 1e200
/// panicked in parry's EPA when the arm's body was first checked).
pub const MAX_VISUAL_SIZE_M: f64 = 1e6;

/// Acceleration limit (rad/s²) used for a joint whose URDF gives none.
pub const DEFAULT_ACCELERATION: f64 = 10.0;

/// The committed model of the Farhand FH-6 arm (`robot/urdf/farhand_arm.urdf`).
pub const FARHAND_ARM_URDF: &str = include_str!("../urdf/farhand_arm.urdf");

/// Name of the tool-centre-point link of the committed model (the tip of the held peg).
pub const FARHAND_TCP_LINK: &str = "tcp";

/// One revolute joint of the chain.
#[derive(Debug, Clone, PartialEq)]
pub struct JointSpec {
    /// Joint name from the URDF.
    pub name: String,
    /// Name of the link the joint moves.
    pub child_link: String,
    /// Pose of the joint frame in its parent link frame, at zero joint position
    /// (includes the fixed joints between the previous movable joint and this one).
    pub origin: Isometry3<f64>,
    /// Rotation axis in the joint frame (unit).
    pub axis: Unit<Vector3<f64>>,
    /// Lower position limit (rad).
    pub lower: f64,
    /// Upper position limit (rad).
    pub upper: f64,
    /// Velocity limit (rad/s), finite and positive.
    pub max_velocity: f64,
    /// Acceleration limit (rad/s²), finite and positive.
    pub max_acceleration: f64,
}

impl JointSpec {
    /// Clamp a position into this joint's limits.
    pub fn clamp(&self, q: f64) -> f64 {
        q.clamp(self.lower, self.upper)
    }
}

/// A 6-axis serial arm: its joints, fixed offsets and the parsed URDF (for renderers).
#[derive(Debug, Clone)]
pub struct ArmModel {
    name: String,
    base_link: String,
    tip_link: String,
    base_offset: Isometry3<f64>,
    joints: Vec<JointSpec>,
    tool_offset: Isometry3<f64>,
    chain_links: Vec<ChainLink>,
    urdf: urdf_rs::Robot,
}

/// A link of the chain and where it sits: `offset` after the child frame of movable joint
/// `after_joint` (`None`: after the base link).
#[derive(Debug, Clone, PartialEq)]
struct ChainLink {
    name: String,
    after_joint: Option<usize>,
    offset: Isometry3<f64>,
}

/// Whether the elements of the XML text `text` nest deeper than `max` (comments, CDATA,
/// processing instructions and declarations skipped; quoted attribute values may hold `>`).
fn xml_depth_exceeds(text: &str, max: usize) -> bool {
    fn after(hay: &[u8], needle: &[u8]) -> usize {
        hay.windows(needle.len())
            .position(|w| w == needle)
            .map_or(hay.len(), |p| p + needle.len())
    }
    let b = text.as_bytes();
    let mut i = 0;
    let mut depth = 0usize;
    while let Some(off) = b[i..].iter().position(|&c| c == b'<') {
        let rest = &b[i + off..];
        let skip = if rest.starts_with(b"<!--") {
            after(rest, b"-->")
        } else if rest.starts_with(b"<![CDATA[") {
            after(rest, b"]]>")
        } else if rest.starts_with(b"<?") {
            after(rest, b"?>")
        } else if rest.starts_with(b"<!") {
            after(rest, b">")
        } else if rest.starts_with(b"</") {
            depth = depth.saturating_sub(1);
            after(rest, b">")
        } else {
            // a start tag: its end is the first `>` outside quotes
            let mut quote = None;
            let mut end = rest.len();
            for (j, &c) in rest.iter().enumerate().skip(1) {
                match quote {
                    Some(q) if c == q => quote = None,
                    Some(_) => {}
                    None if c == b'"' || c == b'\'' => quote = Some(c),
                    None if c == b'>' => {
                        end = j;
                        break;
                    }
                    None => {}
                }
            }
            if end < rest.len() && rest[end - 1] != b'/' {
                depth += 1;
                if depth > max {
                    return true;
                }
            }
            end + 1
        };
        i += off + skip.min(rest.len());
    }
    false
}

fn pose_of(p: &urdf_rs::Pose) -> Result<Isometry3<f64>, ModelError> {
    let [x, y, z] = p.xyz.0;
    let [r, pi, ya] = p.rpy.0;
    if ![x, y, z, r, pi, ya].iter().all(|v| v.is_finite()) {
        return Err(ModelError::Invalid("non-finite origin".into()));
    }
    Ok(Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, pi, ya),
    ))
}

impl ArmModel {
    /// The committed Farhand FH-6 model with its tool centre point at the peg tip.
    pub fn farhand_arm() -> Self {
        // The committed file is parsed by a unit test, so this cannot fail at run time.
        match Self::from_urdf_str(FARHAND_ARM_URDF, FARHAND_TCP_LINK) {
            Ok(m) => m,
            Err(e) => panic!("committed URDF is invalid: {e}"),
        }
    }

    /// Parse a URDF string and extract the chain from its root link to `tip_link`.
    ///
    /// The chain must contain exactly [`DOF`] revolute (or continuous) joints and any number of
    /// fixed joints; prismatic, floating and planar joints are rejected.
    pub fn from_urdf_str(urdf: &str, tip_link: &str) -> Result<Self, ModelError> {
        if urdf.len() > MAX_URDF_BYTES {
            return Err(ModelError::TooLarge {
                bytes: urdf.len(),
                max: MAX_URDF_BYTES,
            });
        }
        if xml_depth_exceeds(urdf, MAX_URDF_DEPTH) {
            return Err(ModelError::Parse(format!(
                "elements nested more than {MAX_URDF_DEPTH} deep"
            )));
        }
        let robot =
            urdf_rs::read_from_string(urdf).map_err(|e| ModelError::Parse(e.to_string()))?;
        if robot.joints.len() > MAX_URDF_JOINTS {
            return Err(ModelError::Invalid(format!(
                "{} joints, at most {MAX_URDF_JOINTS} accepted",
                robot.joints.len()
            )));
        }
        // child link -> joint index
        let mut by_child: HashMap<&str, usize> = HashMap::new();
        for (i, j) in robot.joints.iter().enumerate() {
            if by_child.insert(j.child.link.as_str(), i).is_some() {
                return Err(ModelError::Invalid(format!(
                    "link `{}` has two parent joints",
                    j.child.link
                )));
            }
        }
        // the links' shapes are placed by their visuals' origins (`body`): a NaN one never
        // collided with anything
        for l in &robot.links {
            for v in &l.visual {
                pose_of(&v.origin).map_err(|_| {
                    ModelError::Invalid(format!(
                        "link `{}`: a visual's origin is not finite",
                        l.name
                    ))
                })?;
                // and shaped by their sizes: urdf-rs checks them only in a URDF 1.2 file, and
                // a cylinder of negative radius or length panicked in parry's `Cylinder::new`
                // when the arm's body was built (`SimArm::new`)
                let sizes = match &v.geometry {
                    urdf_rs::Geometry::Cylinder { radius, length } => vec![*radius, *length],
                    urdf_rs::Geometry::Box { size } => size.0.to_vec(),
                    _ => Vec::new(),
                };
                if !sizes
                    .iter()
                    .all(|s| s.is_finite() && *s > 0.0 && *s <= MAX_VISUAL_SIZE_M)
                {
                    return Err(ModelError::Invalid(format!(
                        "link `{}`: a visual's size must be positive and at most {MAX_VISUAL_SIZE_M} m",
                        l.name
                    )));
                }
            }
        }
        if !robot.links.iter().any(|l| l.name == tip_link) {
            return Err(ModelError::UnknownLink(tip_link.to_owned()));
        }
        // walk from tip to root
        let mut path = Vec::new();
        let mut link = tip_link;
        while let Some(&ji) = by_child.get(link) {
            if path.len() > MAX_URDF_JOINTS {
                return Err(ModelError::Invalid("joint graph has a cycle".into()));
            }
            path.push(ji);
            link = robot.joints[ji].parent.link.as_str();
        }
        let base_link = link.to_owned();
        path.reverse();
        // urdf-rs does not check that a joint's links exist: a missing base was taken for the
        // root, and the real base's shape left the chain
        for &ji in &path {
            let j = &robot.joints[ji];
            for (which, name) in [("parent", &j.parent.link), ("child", &j.child.link)] {
                if !robot.links.iter().any(|l| &l.name == name) {
                    return Err(ModelError::Invalid(format!(
                        "joint `{}`: its {which} link `{name}` is not in the URDF",
                        j.name
                    )));
                }
            }
        }

        let mut base_offset = Isometry3::identity();
        let mut pending = Isometry3::identity();
        let mut joints: Vec<JointSpec> = Vec::new();
        let mut chain_links = vec![ChainLink {
            name: base_link.clone(),
            after_joint: None,
            offset: Isometry3::identity(),
        }];
        for &ji in &path {
            let j = &robot.joints[ji];
            let origin = pose_of(&j.origin)?;
            match j.joint_type {
                urdf_rs::JointType::Fixed => {
                    let (after_joint, offset) = if joints.is_empty() {
                        base_offset *= origin;
                        (None, base_offset)
                    } else {
                        pending *= origin;
                        (Some(joints.len() - 1), pending)
                    };
                    chain_links.push(ChainLink {
                        name: j.child.link.clone(),
                        after_joint,
                        offset,
                    });
                }
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                    let [ax, ay, az] = j.axis.xyz.0;
                    let axis = Vector3::new(ax, ay, az);
                    if !axis.iter().all(|v| v.is_finite()) || axis.norm() < 1e-9 {
                        return Err(ModelError::Invalid(format!(
                            "joint `{}`: zero axis",
                            j.name
                        )));
                    }
                    // scaled first: the length of an axis of huge components overflows
                    let axis = axis / axis.amax();
                    let (lower, upper) = if j.joint_type == urdf_rs::JointType::Continuous {
                        (-2.0 * std::f64::consts::TAU, 2.0 * std::f64::consts::TAU)
                    } else {
                        (j.limit.lower, j.limit.upper)
                    };
                    if !(lower.is_finite() && upper.is_finite() && lower < upper) {
                        return Err(ModelError::Invalid(format!(
                            "joint `{}`: position limits must be finite with lower < upper",
                            j.name
                        )));
                    }
                    let v = j.limit.velocity;
                    if !(v.is_finite() && v > 0.0) {
                        return Err(ModelError::Invalid(format!(
                            "joint `{}`: velocity limit must be finite and positive",
                            j.name
                        )));
                    }
                    // urdf-rs reads a missing acceleration as infinity
                    let a = j.limit.acceleration;
                    let max_acceleration = if a == f64::INFINITY {
                        DEFAULT_ACCELERATION
                    } else if a.is_finite() && a > 0.0 {
                        a
                    } else {
                        return Err(ModelError::Invalid(format!(
                            "joint `{}`: acceleration limit must be finite and positive (or left out)",
                            j.name
                        )));
                    };
                    let joint_origin = if joints.is_empty() {
                        origin
                    } else {
                        pending * origin
                    };
                    pending = Isometry3::identity();
                    chain_links.push(ChainLink {
                        name: j.child.link.clone(),
                        after_joint: Some(joints.len()),
                        offset: Isometry3::identity(),
                    });
                    joints.push(JointSpec {
                        name: j.name.clone(),
                        child_link: j.child.link.clone(),
                        origin: joint_origin,
                        axis: Unit::new_normalize(axis),
                        lower,
                        upper,
                        max_velocity: v,
                        max_acceleration,
                    });
                }
                ref other => {
                    return Err(ModelError::Invalid(format!(
                        "joint `{}`: type {other:?} is not supported (revolute, continuous, fixed)",
                        j.name
                    )));
                }
            }
        }
        if joints.len() != DOF {
            return Err(ModelError::Dof {
                found: joints.len(),
                expected: DOF,
            });
        }
        Ok(Self {
            name: robot.name.clone(),
            base_link,
            tip_link: tip_link.to_owned(),
            base_offset,
            joints,
            tool_offset: pending,
            chain_links,
            urdf: robot,
        })
    }

    /// Robot name from the URDF.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The root link (the base frame all poses are expressed in).
    pub fn base_link(&self) -> &str {
        &self.base_link
    }

    /// The tool-centre-point link.
    pub fn tip_link(&self) -> &str {
        &self.tip_link
    }

    /// Fixed transform from the base link to the first joint's parent frame.
    pub fn base_offset(&self) -> &Isometry3<f64> {
        &self.base_offset
    }

    /// Fixed transform from the last joint's child link to the tool centre point.
    pub fn tool_offset(&self) -> &Isometry3<f64> {
        &self.tool_offset
    }

    /// The six movable joints, base to tip.
    pub fn joints(&self) -> &[JointSpec] {
        &self.joints
    }

    /// Names of the chain's links, base to tip (movable and fixed), in [`Self::link_poses`] order.
    pub fn link_names(&self) -> impl Iterator<Item = &str> {
        self.chain_links.iter().map(|l| l.name.as_str())
    }

    /// Pose of every link of the chain in the base frame at `q`, base to tip, in
    /// [`Self::link_names`] order. With the URDF's `<visual>` origins (see [`Self::urdf`]) this
    /// is what a renderer needs to draw the arm.
    pub fn link_poses(&self, q: &Joints) -> Vec<Isometry3<f64>> {
        let f = self.frames(q);
        self.chain_links
            .iter()
            .map(|l| match l.after_joint {
                None => l.offset,
                Some(i) => f.links[i] * l.offset,
            })
            .collect()
    }

    /// For each link of the chain, in [`Self::link_names`] order: the movable joint it moves
    /// with (the last one before it along the chain), `None` for the base and the links fixed
    /// to it.
    pub fn link_joints(&self) -> impl Iterator<Item = Option<usize>> + '_ {
        self.chain_links.iter().map(|l| l.after_joint)
    }

    /// The parsed URDF (links with visual geometry, for renderers).
    pub fn urdf(&self) -> &urdf_rs::Robot {
        &self.urdf
    }

    /// True when every position is finite and inside its joint's limits.
    pub fn within_limits(&self, q: &Joints) -> bool {
        q.iter()
            .zip(&self.joints)
            .all(|(v, j)| v.is_finite() && *v >= j.lower && *v <= j.upper)
    }

    /// Clamp positions into the joint limits.
    pub fn clamp(&self, q: &Joints) -> Joints {
        let mut out = *q;
        for (v, j) in out.iter_mut().zip(&self.joints) {
            *v = j.clamp(*v);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn committed_model_parses() {
        let m = ArmModel::from_urdf_str(FARHAND_ARM_URDF, FARHAND_TCP_LINK).unwrap();
        assert_eq!(m.joints().len(), DOF);
        assert_eq!(m.base_link(), "base_link");
        assert_eq!(m.joints()[0].name, "joint_1");
        assert!((m.joints()[0].max_acceleration - 8.0).abs() < 1e-12);
        assert!((m.tool_offset().translation.vector.norm() - 0.12).abs() < 1e-9);
        let names: Vec<&str> = m.link_names().collect();
        assert_eq!(names.len(), 9);
        assert_eq!(
            (names[0], names[7], names[8]),
            ("base_link", "tool0", "tcp")
        );
        let q = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6];
        let poses = m.link_poses(&q);
        let tcp = m.fk(&q);
        assert!((poses[8].translation.vector - tcp.translation.vector).norm() < 1e-12);
        assert!(poses[8].rotation.angle_to(&tcp.rotation) < 1e-12);
        // tool0 is 0.11 m behind the TCP along the tool axis
        let d = tcp.translation.vector - poses[7].translation.vector;
        assert!((d - tcp.rotation * nalgebra::Vector3::z() * 0.11).norm() < 1e-12);
    }

    #[test]
    fn bad_urdf_is_an_error() {
        assert!(matches!(
            ArmModel::from_urdf_str("<robot", "tcp"),
            Err(ModelError::Parse(_))
        ));
        assert!(matches!(
            ArmModel::from_urdf_str(FARHAND_ARM_URDF, "nope"),
            Err(ModelError::UnknownLink(_))
        ));
        // a shorter chain is not a 6-axis arm
        assert!(matches!(
            ArmModel::from_urdf_str(FARHAND_ARM_URDF, "link_3"),
            Err(ModelError::Dof { found: 3, .. })
        ));
        // nesting under the size limit: the XML reader overflowed the stack and aborted
        let mut deep = String::from("<robot name=\"x\"><link name=\"tcp\">");
        deep.push_str(&"<a>".repeat(100_000));
        deep.push_str(&"</a>".repeat(100_000));
        deep.push_str("</link></robot>");
        assert!(deep.len() < MAX_URDF_BYTES);
        assert_eq!(
            ArmModel::from_urdf_str(&deep, "tcp").unwrap_err(),
            ModelError::Parse(format!("elements nested more than {MAX_URDF_DEPTH} deep"))
        );
        // the depth is counted by elements, not by brackets in comments or attributes
        let nested = |n: usize| {
            format!(
                "<?xml version=\"1.0\"?><!-- <<<< --><robot name=\"x{}\">{}{}</robot>",
                ">".repeat(3),
                "<a b='<c>'><![CDATA[<d>]]><e/>".repeat(n),
                "</a>".repeat(n)
            )
        };
        assert!(!xml_depth_exceeds(
            &nested(MAX_URDF_DEPTH - 1),
            MAX_URDF_DEPTH
        ));
        assert!(xml_depth_exceeds(&nested(MAX_URDF_DEPTH), MAX_URDF_DEPTH));
        let huge = "x".repeat(MAX_URDF_BYTES + 1);
        assert!(matches!(
            ArmModel::from_urdf_str(&huge, "tcp"),
            Err(ModelError::TooLarge { .. })
        ));
    }
}
