//! The arm model for drawing: a URDF subset parsed in the client, and forward kinematics.
//!
//! ```text
//!   URDF text --parse--> Element tree --ArmModel::from_urdf--> links + joints (root first)
//!   joint angles q --link_transforms(q)--> base-frame pose of every link --> visuals to draw
//! ```
//!
//! Why a small parser here instead of `urdf-rs` (which the robot crate uses): `urdf-rs`
//! pulls in three XML libraries and `regex`, which would add several hundred kilobytes to
//! the wasm bundle a headset downloads over a slow link. The client needs only the
//! elements a renderer uses (`link/visual/origin/geometry/material`, `joint` with
//! `origin/axis/parent/child`), and a unit test checks the result against the robot's URDF
//! file. Unsupported geometry (meshes) is skipped, not an error.

use glam::{Affine3A, EulerRot, Quat, Vec3};

/// Largest URDF text accepted.
pub const MAX_URDF_BYTES: usize = 512 * 1024;
/// Deepest element nesting accepted.
pub const MAX_DEPTH: usize = 32;
/// Most links or joints accepted.
pub const MAX_PARTS: usize = 256;

/// Why a URDF could not be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ArmError {
    /// The text is larger than [`MAX_URDF_BYTES`].
    #[error("URDF of {0} bytes exceeds the limit of {MAX_URDF_BYTES}")]
    TooLarge(usize),
    /// The XML is not well formed (for the subset read here).
    #[error("URDF XML error at byte {at}: {what}")]
    Xml {
        /// Byte offset.
        at: usize,
        /// What was wrong.
        what: &'static str,
    },
    /// There is no `<robot>` element.
    #[error("no <robot> element")]
    NoRobot,
    /// A required attribute is missing or not a number list.
    #[error("{element}: bad or missing attribute `{attr}`")]
    BadAttribute {
        /// Element name.
        element: &'static str,
        /// Attribute name.
        attr: &'static str,
    },
    /// A joint names a link that does not exist, or the tree has no single root.
    #[error("kinematic tree: {0}")]
    Tree(String),
}

/// A parsed XML element (the subset: tags and attributes; text is ignored).
#[derive(Debug, Clone, PartialEq, Default)]
struct Element {
    name: String,
    attrs: Vec<(String, String)>,
    children: Vec<Element>,
}

impl Element {
    fn attr(&self, k: &str) -> Option<&str> {
        self.attrs
            .iter()
            .find(|(n, _)| n == k)
            .map(|(_, v)| v.as_str())
    }
    fn child(&self, name: &str) -> Option<&Element> {
        self.children.iter().find(|c| c.name == name)
    }
    fn children_named<'a>(&'a self, name: &'a str) -> impl Iterator<Item = &'a Element> + 'a {
        self.children.iter().filter(move |c| c.name == name)
    }
}

fn parse_xml(text: &str) -> Result<Element, ArmError> {
    let b = text.as_bytes();
    let mut stack: Vec<Element> = vec![Element::default()];
    let mut i = 0;
    let err = |at, what| ArmError::Xml { at, what };
    while i < b.len() {
        if b[i] != b'<' {
            i += 1;
            continue;
        }
        let rest = &text[i..];
        if rest.starts_with("<!--") {
            i += rest.find("-->").ok_or(err(i, "unterminated comment"))? + 3;
            continue;
        }
        if rest.starts_with("<?") || rest.starts_with("<!") {
            i += rest.find('>').ok_or(err(i, "unterminated declaration"))? + 1;
            continue;
        }
        let end = i + rest.find('>').ok_or(err(i, "unterminated tag"))?;
        let inner = &text[i + 1..end];
        if let Some(name) = inner.strip_prefix('/') {
            let el = stack.pop().ok_or(err(i, "unbalanced close"))?;
            if el.name != name.trim() || stack.is_empty() {
                return Err(err(i, "mismatched closing tag"));
            }
            stack
                .last_mut()
                .ok_or(err(i, "unbalanced close"))?
                .children
                .push(el);
        } else {
            let self_closing = inner.ends_with('/');
            let inner = inner.trim_end_matches('/');
            let el = parse_tag(inner).ok_or(err(i, "bad tag"))?;
            if self_closing {
                stack
                    .last_mut()
                    .ok_or(err(i, "bad nesting"))?
                    .children
                    .push(el);
            } else {
                if stack.len() > MAX_DEPTH {
                    return Err(err(i, "nesting too deep"));
                }
                stack.push(el);
            }
        }
        i = end + 1;
    }
    if stack.len() != 1 {
        return Err(err(b.len(), "unclosed element"));
    }
    Ok(stack.pop().unwrap_or_default())
}

fn parse_tag(inner: &str) -> Option<Element> {
    let inner = inner.trim();
    let name_end = inner.find(char::is_whitespace).unwrap_or(inner.len());
    let name = &inner[..name_end];
    if name.is_empty() {
        return None;
    }
    let mut attrs = Vec::new();
    let mut rest = inner[name_end..].trim_start();
    while !rest.is_empty() {
        let eq = rest.find('=')?;
        let key = rest[..eq].trim();
        let after = rest[eq + 1..].trim_start();
        let quote = after.chars().next()?;
        if quote != '"' && quote != '\'' {
            return None;
        }
        let close = after[1..].find(quote)?;
        attrs.push((key.to_owned(), after[1..1 + close].to_owned()));
        rest = after[close + 2..].trim_start();
    }
    Some(Element {
        name: name.to_owned(),
        attrs,
        children: Vec::new(),
    })
}

fn numbers<const N: usize>(s: Option<&str>, default: [f32; N]) -> Option<[f32; N]> {
    let Some(s) = s else { return Some(default) };
    let mut out = [0.0f32; N];
    let mut it = s.split_whitespace();
    for o in &mut out {
        *o = it.next()?.parse().ok()?;
        if !o.is_finite() {
            return None;
        }
    }
    it.next().is_none().then_some(out)
}

fn origin(el: Option<&Element>, element: &'static str) -> Result<Affine3A, ArmError> {
    let Some(el) = el else {
        return Ok(Affine3A::IDENTITY);
    };
    let xyz = numbers::<3>(el.attr("xyz"), [0.0; 3]).ok_or(ArmError::BadAttribute {
        element,
        attr: "xyz",
    })?;
    let rpy = numbers::<3>(el.attr("rpy"), [0.0; 3]).ok_or(ArmError::BadAttribute {
        element,
        attr: "rpy",
    })?;
    Ok(Affine3A::from_rotation_translation(
        rpy_quat(rpy),
        Vec3::from_array(xyz),
    ))
}

/// URDF roll-pitch-yaw (fixed axes x, y, z) as a quaternion: `Rz(yaw) Ry(pitch) Rx(roll)`.
pub fn rpy_quat(rpy: [f32; 3]) -> Quat {
    Quat::from_euler(EulerRot::ZYX, rpy[2], rpy[1], rpy[0])
}

/// A drawable primitive, in its own frame (URDF conventions: cylinders along z).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A box with full side lengths.
    Box {
        /// Side lengths in metres.
        size: Vec3,
    },
    /// A cylinder along z, centred.
    Cylinder {
        /// Radius in metres.
        radius: f32,
        /// Length in metres.
        length: f32,
    },
    /// A sphere.
    Sphere {
        /// Radius in metres.
        radius: f32,
    },
}

/// One visual of a link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Visual {
    /// Pose of the shape in the link frame.
    pub origin: Affine3A,
    /// The shape.
    pub shape: Shape,
    /// Linear RGBA colour.
    pub color: [f32; 4],
}

/// How a joint moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis (revolute and continuous).
    Revolute,
    /// Translation along the axis.
    Prismatic,
    /// No motion.
    Fixed,
}

/// A joint of the tree.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmJoint {
    /// Joint name.
    pub name: String,
    /// Index of the parent link.
    pub parent: usize,
    /// Index of the child link.
    pub child: usize,
    /// Child frame relative to the parent at zero position.
    pub origin: Affine3A,
    /// Motion axis in the joint frame.
    pub axis: Vec3,
    /// Motion kind.
    pub kind: JointKind,
    /// Lower and upper limit (radians or metres).
    pub limits: (f32, f32),
}

/// A link with its visuals.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmLink {
    /// Link name.
    pub name: String,
    /// What to draw.
    pub visuals: Vec<Visual>,
}

/// A robot model ready for drawing.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmModel {
    /// Robot name.
    pub name: String,
    /// Links; index 0 is the root.
    pub links: Vec<ArmLink>,
    /// Joints ordered so that every parent link is placed before its children.
    pub joints: Vec<ArmJoint>,
}

/// The project's arm, the same file the robot crate and the server use.
pub const FARHAND_ARM_URDF: &str = include_str!("../../robot/urdf/farhand_arm.urdf");

impl ArmModel {
    /// The project's arm.
    pub fn farhand_arm() -> Result<Self, ArmError> {
        Self::from_urdf(FARHAND_ARM_URDF)
    }

    /// Parses the URDF subset described in the module docs.
    pub fn from_urdf(text: &str) -> Result<Self, ArmError> {
        if text.len() > MAX_URDF_BYTES {
            return Err(ArmError::TooLarge(text.len()));
        }
        let doc = parse_xml(text)?;
        let robot = doc.child("robot").ok_or(ArmError::NoRobot)?;
        let mut materials: Vec<(String, [f32; 4])> = Vec::new();
        for m in robot.children_named("material") {
            if let (Some(n), Some(c)) = (m.attr("name"), m.child("color")) {
                let rgba = numbers::<4>(c.attr("rgba"), [0.7, 0.7, 0.7, 1.0]).ok_or(
                    ArmError::BadAttribute {
                        element: "color",
                        attr: "rgba",
                    },
                )?;
                materials.push((n.to_owned(), rgba));
            }
        }
        let mut links = Vec::new();
        for l in robot.children_named("link") {
            let name = l
                .attr("name")
                .ok_or(ArmError::BadAttribute {
                    element: "link",
                    attr: "name",
                })?
                .to_owned();
            let mut visuals = Vec::new();
            for v in l.children_named("visual") {
                let Some(shape) = v.child("geometry").and_then(geometry).transpose()? else {
                    continue;
                };
                let color = v
                    .child("material")
                    .and_then(|m| {
                        m.child("color")
                            .and_then(|c| numbers::<4>(c.attr("rgba"), [0.7; 4]))
                            .or_else(|| {
                                let n = m.attr("name")?;
                                materials.iter().find(|(k, _)| k == n).map(|(_, c)| *c)
                            })
                    })
                    .unwrap_or([0.7, 0.7, 0.72, 1.0]);
                visuals.push(Visual {
                    origin: origin(v.child("origin"), "visual origin")?,
                    shape,
                    color,
                });
            }
            links.push(ArmLink { name, visuals });
        }
        if links.is_empty() || links.len() > MAX_PARTS {
            return Err(ArmError::Tree(format!("{} links", links.len())));
        }
        let index = |n: Option<&str>| -> Result<usize, ArmError> {
            let n = n.ok_or(ArmError::Tree("joint without parent/child".into()))?;
            links
                .iter()
                .position(|l| l.name == n)
                .ok_or_else(|| ArmError::Tree(format!("unknown link `{n}`")))
        };
        let mut joints = Vec::new();
        for j in robot.children_named("joint") {
            let name = j.attr("name").unwrap_or("").to_owned();
            let kind = match j.attr("type") {
                Some("revolute" | "continuous") => JointKind::Revolute,
                Some("prismatic") => JointKind::Prismatic,
                Some("fixed") => JointKind::Fixed,
                _ => {
                    return Err(ArmError::BadAttribute {
                        element: "joint",
                        attr: "type",
                    });
                }
            };
            let parent = index(j.child("parent").and_then(|p| p.attr("link")))?;
            let child = index(j.child("child").and_then(|p| p.attr("link")))?;
            let axis = numbers::<3>(j.child("axis").and_then(|a| a.attr("xyz")), [1.0, 0.0, 0.0])
                .ok_or(ArmError::BadAttribute {
                element: "axis",
                attr: "xyz",
            })?;
            let limit = j.child("limit");
            let lim = |k| limit.and_then(|l| l.attr(k)).and_then(|v| v.parse().ok());
            joints.push(ArmJoint {
                name,
                parent,
                child,
                origin: origin(j.child("origin"), "joint origin")?,
                axis: Vec3::from_array(axis).normalize_or_zero(),
                kind,
                limits: (lim("lower").unwrap_or(0.0), lim("upper").unwrap_or(0.0)),
            });
        }
        if joints.len() > MAX_PARTS {
            return Err(ArmError::Tree(format!("{} joints", joints.len())));
        }
        // Root: the one link that is nobody's child. Reorder links root-first and joints
        // breadth-first so forward kinematics is one pass.
        let roots: Vec<usize> = (0..links.len())
            .filter(|i| !joints.iter().any(|j| j.child == *i))
            .collect();
        if roots.len() != 1 {
            return Err(ArmError::Tree(format!("{} roots", roots.len())));
        }
        let mut order = vec![roots[0]];
        let mut ordered_joints = Vec::new();
        let mut k = 0;
        while k < order.len() {
            let parent = order[k];
            for j in joints.iter().filter(|j| j.parent == parent) {
                if order.contains(&j.child) {
                    return Err(ArmError::Tree("cycle".into()));
                }
                order.push(j.child);
                ordered_joints.push(j.clone());
            }
            k += 1;
        }
        if order.len() != links.len() {
            return Err(ArmError::Tree("disconnected links".into()));
        }
        let new_index = |old: usize| order.iter().position(|o| *o == old).unwrap_or(0);
        for j in &mut ordered_joints {
            j.parent = new_index(j.parent);
            j.child = new_index(j.child);
        }
        let links = order.iter().map(|o| links[*o].clone()).collect();
        Ok(ArmModel {
            name: robot.attr("name").unwrap_or("robot").to_owned(),
            links,
            joints: ordered_joints,
        })
    }

    /// Number of movable joints (the length of a robot state's joint vector).
    pub fn dof(&self) -> usize {
        self.joints
            .iter()
            .filter(|j| j.kind != JointKind::Fixed)
            .count()
    }

    /// Index of a link by name.
    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    /// Base-frame pose of every link for joint positions `q` (movable joints in order;
    /// missing entries count as zero, extra entries are ignored).
    pub fn link_transforms(&self, q: &[f32]) -> Vec<Affine3A> {
        let mut out = vec![Affine3A::IDENTITY; self.links.len()];
        let mut m = 0;
        for j in &self.joints {
            let motion = match j.kind {
                JointKind::Fixed => Affine3A::IDENTITY,
                JointKind::Revolute => {
                    let a = q.get(m).copied().filter(|v| v.is_finite()).unwrap_or(0.0);
                    m += 1;
                    Affine3A::from_axis_angle(j.axis, a)
                }
                JointKind::Prismatic => {
                    let a = q.get(m).copied().filter(|v| v.is_finite()).unwrap_or(0.0);
                    m += 1;
                    Affine3A::from_translation(j.axis * a)
                }
            };
            out[j.child] = out[j.parent] * j.origin * motion;
        }
        out
    }
}

fn geometry(g: &Element) -> Option<Result<Shape, ArmError>> {
    let bad = |element, attr| ArmError::BadAttribute { element, attr };
    if let Some(b) = g.child("box") {
        return Some(
            numbers::<3>(b.attr("size"), [0.0; 3])
                .map(|s| Shape::Box {
                    size: Vec3::from_array(s),
                })
                .ok_or(bad("box", "size")),
        );
    }
    let num = |e: &Element, k| e.attr(k).and_then(|v| v.parse::<f32>().ok());
    if let Some(c) = g.child("cylinder") {
        return Some(match (num(c, "radius"), num(c, "length")) {
            (Some(radius), Some(length)) => Ok(Shape::Cylinder { radius, length }),
            _ => Err(bad("cylinder", "radius/length")),
        });
    }
    if let Some(s) = g.child("sphere") {
        return Some(
            num(s, "radius")
                .map(|radius| Shape::Sphere { radius })
                .ok_or(bad("sphere", "radius")),
        );
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_project_arm() {
        let arm = ArmModel::farhand_arm().unwrap();
        assert_eq!(arm.name, "farhand_fh6");
        assert_eq!(arm.links[0].name, "base_link");
        assert_eq!(arm.dof(), 6);
        assert_eq!(arm.links.len(), 9);
        assert!(arm.links.iter().all(|l| !l.visuals.is_empty()));
        // Materials by reference resolve to their colours (orange links).
        let l1 = &arm.links[arm.link_index("link_1").unwrap()];
        assert!((l1.visuals[0].color[0] - 0.95).abs() < 1e-6);
    }

    #[test]
    fn zero_pose_forward_kinematics_matches_the_urdf_geometry() {
        let arm = ArmModel::farhand_arm().unwrap();
        let t = arm.link_transforms(&[0.0; 6]);
        // tcp at zero: shoulder at z = 0.35, elbow at z = 0.75, wrist offset 0.05 up,
        // then 0.10 + 0.30 + 0.08 + 0.01 + 0.11 forward.
        let tcp = Vec3::from(t[arm.link_index("tcp").unwrap()].translation);
        assert!(
            (tcp - Vec3::new(0.60, 0.0, 0.80)).length() < 1e-5,
            "{tcp:?}"
        );
    }

    #[test]
    fn base_rotation_turns_the_tool_about_z() {
        let arm = ArmModel::farhand_arm().unwrap();
        let t = arm.link_transforms(&[std::f32::consts::FRAC_PI_2, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let tcp = Vec3::from(t[arm.link_index("tcp").unwrap()].translation);
        assert!(
            (tcp - Vec3::new(0.0, 0.60, 0.80)).length() < 1e-5,
            "{tcp:?}"
        );
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        for bad in [
            "",
            "<robot",
            "<robot><link></robot>",
            "<robot name='x'><link name='a'/><link name='b'/></robot>",
            "<robot><link name='a'/><joint name='j' type='weird'><parent link='a'/><child link='a'/></joint></robot>",
            "<robot><link name='a'><visual><geometry><box size='1 2'/></geometry></visual></link></robot>",
            "<robot><link name='a'/><link name='b'/><joint name='j' type='fixed'><parent link='a'/><child link='c'/></joint></robot>",
        ] {
            assert!(ArmModel::from_urdf(bad).is_err(), "accepted {bad:?}");
        }
        let big = "x".repeat(MAX_URDF_BYTES + 1);
        assert_eq!(
            ArmModel::from_urdf(&big),
            Err(ArmError::TooLarge(MAX_URDF_BYTES + 1))
        );
    }
}
