//! What to draw: the scene as a list of shaded primitive instances, built from plain data.
//!
//! ```text
//!   ArmModel + joints --FK--> link visuals ------------+
//!   farhand_robot PlateDrawing (slab, bands, holes) ---+
//!   hand joints (client space) ------------------------+--> Vec<Instance{mesh, model, colour}>
//!   commanded path / actual path / forecast ghost -----+        (client space, y up, metres)
//!   contact test: hand joint inside a link's capsule -> link drawn highlighted
//! ```
//!
//! Frames: the robot's base frame is REP 103 (x forward, y left, z up); the render world is
//! the WebXR reference space (local-floor: y up, -z ahead of the operator). [`Placement`]
//! maps one to the other. The default is the server's default registration (the robot faces
//! the way the operator faces, so "left" is the same for both; see [`Placement::default`]);
//! a calibration result replaces it.
//!
//! The task plate is the robot crate's own data (`farhand_robot::Scene::trajectory_plate`,
//! the plate its simulated arm collides with), drawn from its `PlateDrawing`: the client keeps
//! no copy of the plate geometry, so the two cannot drift.

use std::sync::OnceLock;

use glam::{Affine3A, Mat3, Mat4, Quat, Vec3};

use crate::arm::{ArmModel, Shape};
use farhand_protocol::message::HAND_JOINTS;
use farhand_robot::scene::{PlateDrawing, Scene as TaskScene};

/// A unit primitive mesh.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mesh {
    /// Cube of side 1 centred at the origin.
    Cube,
    /// Sphere of radius 1.
    Sphere,
    /// Cylinder of radius 1 and length 1 along z, centred.
    Cylinder,
}

/// One thing to draw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Instance {
    /// Which unit mesh.
    pub mesh: Mesh,
    /// Model matrix (unit mesh -> client space).
    pub model: Mat4,
    /// Linear RGBA; alpha < 1 is drawn blended after the opaque instances.
    pub color: [f32; 4],
}

/// Where the robot base stands in client space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// Robot base frame -> client space.
    pub base_to_client: Affine3A,
}

/// Client-space point the default registration maps to [`ROBOT_ANCHOR`] (the server's
/// default: 1.2 m high, 0.4 m ahead of the reference origin).
pub const CLIENT_ANCHOR: [f32; 3] = [0.0, 1.2, -0.4];
/// Robot base-frame point the client anchor maps to by default.
pub const ROBOT_ANCHOR: [f32; 3] = [0.42, 0.0, 0.25];

impl Default for Placement {
    /// The server's default registration: the operator faces the way the robot faces,
    /// client -z is robot +x, client +x is robot -y, client +y is robot +z, and
    /// [`CLIENT_ANCHOR`] maps to [`ROBOT_ANCHOR`]. The robot's tool is then where the hand is.
    fn default() -> Self {
        let rot = Mat3::from_cols(Vec3::NEG_Z, Vec3::NEG_X, Vec3::Y);
        let base = Vec3::from_array(CLIENT_ANCHOR) - rot * Vec3::from_array(ROBOT_ANCHOR);
        Placement {
            base_to_client: Affine3A::from_mat3_translation(rot, base),
        }
    }
}

impl Placement {
    /// From a solved registration `p_robot = R p_client + t` (quaternion `[x, y, z, w]`).
    pub fn from_client_to_robot(rotation: [f32; 4], translation: [f32; 3]) -> Option<Self> {
        let q = Quat::from_array(rotation);
        if !q.is_finite() || q.length() < 0.5 || translation.iter().any(|c| !c.is_finite()) {
            return None;
        }
        let c2r = Affine3A::from_rotation_translation(q.normalize(), Vec3::from_array(translation));
        Some(Placement {
            base_to_client: c2r.inverse(),
        })
    }

    /// A robot base-frame point in client space.
    pub fn to_client(&self, p: Vec3) -> Vec3 {
        self.base_to_client.transform_point3(p)
    }

    /// A client-space point in the robot base frame.
    pub fn to_base(&self, p: Vec3) -> Vec3 {
        self.base_to_client.inverse().transform_point3(p)
    }
}

/// Thickness of a drawn trajectory band, standing on the plate's top surface (m).
pub const TRACK_THICKNESS_M: f32 = 0.001;
/// Thickness of the dark disc drawn for a round hole, centred just above the top surface (m).
pub const HOLE_DISC_M: f32 = 0.002;
/// How far the hole disc's centre sits above the top surface (m).
pub const HOLE_LIFT_M: f32 = 0.0005;
/// Radius of the lines tracing a cut-out that is not round (m).
pub const OUTLINE_RADIUS_M: f32 = 0.0015;
/// Longest corner extension of a band, in band widths (a miter limit for sharp turns).
pub const MITER_LIMIT: f32 = 1.0;

fn v3(p: [f64; 3]) -> Vec3 {
    Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32)
}

/// Rotation of a plate's frame in the base frame (identity if the quaternion is unusable).
fn plate_rotation(d: &PlateDrawing) -> Quat {
    let [x, y, z, w] = d.pose.quaternion;
    let q = Quat::from_xyzw(x as f32, y as f32, z as f32, w as f32);
    if q.is_finite() && q.length() > 0.5 {
        q.normalize()
    } else {
        Quat::IDENTITY
    }
}

/// A polyline without consecutive repeats (and, when closed, without a repeated first point).
fn dedup_line(pts: &[Vec3], closed: bool) -> Vec<Vec3> {
    let mut out: Vec<Vec3> = Vec::with_capacity(pts.len());
    for p in pts {
        if p.is_finite() && out.last().is_none_or(|q| (*q - *p).length() > 1e-6) {
            out.push(*p);
        }
    }
    if closed && out.len() > 2 && (out[0] - out[out.len() - 1]).length() <= 1e-6 {
        out.pop();
    }
    out
}

/// How far a band segment must run past a joint turning by the angle between unit directions
/// `a` and `b` so that the outer corner is filled: `w/2 * tan(theta/2)`, capped at
/// [`MITER_LIMIT`] band widths.
fn miter(a: Vec3, b: Vec3, width: f32) -> f32 {
    let c = a.dot(b).clamp(-1.0, 1.0);
    let t = ((1.0 - c) / (1.0 + c).max(1e-6)).sqrt();
    (width / 2.0 * t).min(MITER_LIMIT * width)
}

/// Flat boxes for a band of `width` along `line` on a surface of normal `up` (base frame).
fn band(out: &mut Vec<Instance>, line: &[Vec3], closed: bool, width: f32, up: Vec3) {
    let pts = dedup_line(line, closed);
    let n = pts.len();
    if n < 2 || !(width.is_finite() && width > 0.0) {
        return;
    }
    let segs = if closed && n > 2 { n } else { n - 1 };
    let dir = |i: usize| (pts[(i + 1) % n] - pts[i % n]).normalize();
    for i in 0..segs {
        let (a, b) = (pts[i], pts[(i + 1) % n]);
        let u = dir(i);
        let before = (closed || i > 0).then(|| miter(dir((i + segs - 1) % segs), u, width));
        let after = (closed || i + 1 < segs).then(|| miter(u, dir((i + 1) % segs), width));
        let (e0, e1) = (before.unwrap_or(0.0), after.unwrap_or(0.0));
        let len = (b - a).length() + e0 + e1;
        let centre = a - u * e0 + u * (len / 2.0) + up * (TRACK_THICKNESS_M / 2.0);
        let y = up.cross(u).normalize();
        let rot = Quat::from_mat3(&Mat3::from_cols(u, y, u.cross(y)));
        out.push(Instance {
            mesh: Mesh::Cube,
            model: Mat4::from_scale_rotation_translation(
                Vec3::new(len, width, TRACK_THICKNESS_M),
                rot,
                centre,
            ),
            color: colors::TRACK,
        });
    }
}

/// The primitives that draw one plate, in the robot base frame: the steel slab (a box below
/// the top surface), one flat box per segment of each trajectory band (its true width, corners
/// filled), a dark disc per round hole and a traced outline per other cut-out.
pub fn plate_primitives(d: &PlateDrawing) -> Vec<Instance> {
    let rot = plate_rotation(d);
    let up = rot * Vec3::Z;
    let origin = v3(d.pose.position);
    let size = v3(d.size);
    let mut out = vec![Instance {
        mesh: Mesh::Cube,
        model: Mat4::from_scale_rotation_translation(size, rot, origin - up * (size.z / 2.0)),
        color: colors::PLATE,
    }];
    for t in &d.tracks {
        let line: Vec<Vec3> = t.centre_line.iter().map(|p| v3(*p)).collect();
        band(&mut out, &line, t.closed, t.width as f32, up);
    }
    for c in &d.cutouts {
        let centre = v3(c.centre);
        match c.radius {
            Some(r) => out.push(Instance {
                mesh: Mesh::Cylinder,
                model: Mat4::from_scale_rotation_translation(
                    Vec3::new(r as f32, r as f32, HOLE_DISC_M),
                    rot,
                    centre + up * HOLE_LIFT_M,
                ),
                color: colors::HOLE,
            }),
            None => {
                let pts = dedup_line(&c.outline.iter().map(|p| v3(*p)).collect::<Vec<_>>(), true);
                for i in 0..pts.len() {
                    let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
                    if let Some(m) = segment(a, b, OUTLINE_RADIUS_M) {
                        out.push(Instance {
                            mesh: Mesh::Cylinder,
                            model: m,
                            color: colors::HOLE,
                        });
                    }
                }
            }
        }
    }
    out
}

/// The task scene drawn around the arm: the robot crate's trajectory plate (the one its
/// simulated arm collides with), as renderer geometry.
pub fn task_plates() -> &'static [PlateDrawing] {
    static PLATES: OnceLock<Vec<PlateDrawing>> = OnceLock::new();
    PLATES.get_or_init(|| TaskScene::trajectory_plate().drawings())
}

/// [`plate_primitives`] of every [`task_plates`] plate, built once (base frame).
fn task_plate_primitives() -> &'static [Instance] {
    static PRIMS: OnceLock<Vec<Instance>> = OnceLock::new();
    PRIMS.get_or_init(|| task_plates().iter().flat_map(plate_primitives).collect())
}

/// The first task plate's top corners in the base frame, counter-clockwise seen from above,
/// starting front-left (+x, +y in the plate frame); empty without a plate.
pub fn plate_corners() -> Vec<[f32; 3]> {
    let Some(d) = task_plates().first() else {
        return Vec::new();
    };
    let (rot, origin) = (plate_rotation(d), v3(d.pose.position));
    let (hx, hy) = (d.size[0] as f32 / 2.0, d.size[1] as f32 / 2.0);
    [[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]]
        .iter()
        .map(|[x, y]| (origin + rot * Vec3::new(*x, *y, 0.0)).to_array())
        .collect()
}

/// Everything the scene depends on for one frame.
#[derive(Debug, Clone, Copy)]
pub struct SceneInput<'a> {
    /// The robot model.
    pub arm: &'a ArmModel,
    /// Actual joint positions from the latest robot state.
    pub joints: &'a [f32],
    /// Robot placement.
    pub placement: &'a Placement,
    /// Tracked hands' joints (client space); drawn when `show_hands`.
    pub hands: &'a [[[f32; 3]; HAND_JOINTS]],
    /// Draw the hands (off in AR by default).
    pub show_hands: bool,
    /// Commanded end-effector path (base frame).
    pub commanded: &'a [Vec3],
    /// Actual end-effector path (base frame).
    pub actual: &'a [Vec3],
    /// Forecast target (base frame), drawn as a ghost when present.
    pub ghost: Option<Vec3>,
    /// The robot reports a tool collision.
    pub tool_collision: bool,
    /// Draw the floor and table (off in AR: the real room shows through).
    pub show_room: bool,
    /// The status lamp beside the robot.
    pub lamp: Lamp,
}

/// The status lamp on a post beside the robot: what an operator in a headset, who cannot
/// see the page's panel, needs at a glance. One state at a time, the most urgent first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Lamp {
    /// No session (connecting or reconnecting): the lamp is dark.
    Offline,
    /// The robot reports an e-stop, a collision or an error (a refused command or an
    /// unreachable target, until its next accepted command): red.
    Fault,
    /// The last instruction was not understood (for [`NOT_UNDERSTOOD_SHOWN_US`]): violet.
    NotUnderstood,
    /// The robot holds: dead-man tripped (no fresh hand data) or paused: amber.
    Holding,
    /// Another session controls the robot; this one watches: white.
    Watching,
    /// The robot follows the hand: green.
    Following,
    /// Connected and in control, not following (idle or moving on an instruction): blue.
    Ready,
}

/// How long the lamp shows a "not understood" feedback, microseconds.
pub const NOT_UNDERSTOOD_SHOWN_US: u64 = 2_000_000;

impl Lamp {
    /// The lamp's state from the link and the robot's latest flags; `not_understood`: a
    /// feedback that understood nothing arrived within [`NOT_UNDERSTOOD_SHOWN_US`].
    pub fn of(
        connected: bool,
        controller: bool,
        flags: Option<&farhand_protocol::message::StatusFlags>,
        not_understood: bool,
    ) -> Lamp {
        if !connected {
            return Lamp::Offline;
        }
        let f = flags.copied().unwrap_or_default();
        if f.estop || f.error || f.collision {
            Lamp::Fault
        } else if not_understood {
            Lamp::NotUnderstood
        } else if f.deadman || f.paused {
            Lamp::Holding
        } else if !controller {
            Lamp::Watching
        } else if f.following {
            Lamp::Following
        } else {
            Lamp::Ready
        }
    }

    /// The lamp's colour.
    pub fn color(self) -> [f32; 4] {
        match self {
            Lamp::Offline => [0.12, 0.12, 0.13, 1.0],
            Lamp::Fault => [1.0, 0.08, 0.05, 1.0],
            Lamp::NotUnderstood => [0.7, 0.2, 1.0, 1.0],
            Lamp::Holding => [1.0, 0.65, 0.0, 1.0],
            Lamp::Watching => [0.95, 0.95, 0.95, 1.0],
            Lamp::Following => [0.1, 0.95, 0.2, 1.0],
            Lamp::Ready => [0.15, 0.45, 1.0, 1.0],
        }
    }
}

/// Where the lamp stands, base frame: beside the base on the operator's right of the robot,
/// clear of the plates and of the arm's usual reach, at about the height of its shoulder.
pub const LAMP_BASE: [f32; 3] = [-0.12, -0.32, 0.0];
/// Height of the lamp's post, metres.
pub const LAMP_POST_M: f32 = 0.32;
/// Radius of the lamp, metres.
pub const LAMP_RADIUS_M: f32 = 0.025;

/// The lamp's centre, client space.
pub fn lamp_center(pl: &Placement) -> Vec3 {
    pl.to_client(Vec3::from_array(LAMP_BASE) + Vec3::Z * (LAMP_POST_M + LAMP_RADIUS_M))
}

/// Colours used by the scene.
pub mod colors {
    /// Floor.
    pub const FLOOR: [f32; 4] = [0.18, 0.19, 0.21, 1.0];
    /// Table.
    pub const TABLE: [f32; 4] = [0.35, 0.27, 0.2, 1.0];
    /// Plate steel.
    pub const PLATE: [f32; 4] = [0.55, 0.57, 0.6, 1.0];
    /// Tracks on the plate.
    pub const TRACK: [f32; 4] = [0.1, 0.45, 0.9, 1.0];
    /// Holes.
    pub const HOLE: [f32; 4] = [0.03, 0.03, 0.04, 1.0];
    /// Hand joints.
    pub const HAND: [f32; 4] = [0.95, 0.8, 0.65, 1.0];
    /// Commanded path.
    pub const COMMANDED: [f32; 4] = [0.2, 0.9, 0.3, 1.0];
    /// Actual path.
    pub const ACTUAL: [f32; 4] = [0.95, 0.25, 0.85, 1.0];
    /// Forecast ghost.
    pub const GHOST: [f32; 4] = [0.4, 0.8, 1.0, 0.35];
    /// Contact highlight.
    pub const CONTACT: [f32; 4] = [1.0, 0.1, 0.1, 1.0];
    /// The status lamp's post.
    pub const POST: [f32; 4] = [0.42, 0.43, 0.46, 1.0];
}

fn segment(a: Vec3, b: Vec3, radius: f32) -> Option<Mat4> {
    let d = b - a;
    let l = d.length();
    if l.is_nan() || l <= 1e-6 || !l.is_finite() {
        return None;
    }
    let rot = Quat::from_rotation_arc(Vec3::Z, d / l);
    Some(Mat4::from_scale_rotation_translation(
        Vec3::new(radius, radius, l),
        rot,
        (a + b) * 0.5,
    ))
}

fn sphere(c: Vec3, r: f32) -> Mat4 {
    Mat4::from_scale_rotation_translation(Vec3::splat(r), Quat::IDENTITY, c)
}

/// A visual's capsule (segment end points in the base frame and radius), for contact tests.
fn capsule(world: Affine3A, shape: &Shape) -> (Vec3, Vec3, f32) {
    let (half, r) = match *shape {
        Shape::Cylinder { radius, length } => (Vec3::Z * length / 2.0, radius),
        Shape::Sphere { radius } => (Vec3::ZERO, radius),
        Shape::Box { size } => {
            let h = size / 2.0;
            if h.z >= h.x && h.z >= h.y {
                (Vec3::Z * h.z, h.x.max(h.y))
            } else if h.x >= h.y {
                (Vec3::X * h.x, h.y.max(h.z))
            } else {
                (Vec3::Y * h.y, h.x.max(h.z))
            }
        }
    };
    (
        world.transform_point3(-half),
        world.transform_point3(half),
        r,
    )
}

fn point_segment_distance(p: Vec3, a: Vec3, b: Vec3) -> f32 {
    let ab = b - a;
    let t = if ab.length_squared() > 0.0 {
        ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * t - p).length()
}

/// Margin added to link capsules when testing hand contact (a fingertip's radius).
pub const CONTACT_MARGIN_M: f32 = 0.01;

/// Indices of the links any hand joint touches (client-space hands).
pub fn touched_links(input: &SceneInput<'_>) -> Vec<usize> {
    let links = input.arm.link_transforms(input.joints);
    let to_base = input.placement.base_to_client.inverse();
    let mut out = Vec::new();
    for (i, (link, t)) in input.arm.links.iter().zip(&links).enumerate() {
        let hit = link.visuals.iter().any(|v| {
            let (a, b, r) = capsule(*t * v.origin, &v.shape);
            input.hands.iter().flat_map(|h| h.iter()).any(|j| {
                let p = to_base.transform_point3(Vec3::from_array(*j));
                point_segment_distance(p, a, b) <= r + CONTACT_MARGIN_M
            })
        });
        if hit {
            out.push(i);
        }
    }
    out
}

/// Longest path drawn (older points are skipped).
pub const MAX_PATH_POINTS: usize = 400;

fn path(out: &mut Vec<Instance>, pl: &Placement, pts: &[Vec3], r: f32, color: [f32; 4]) {
    let start = pts.len().saturating_sub(MAX_PATH_POINTS);
    for w in pts[start..].windows(2) {
        if let Some(m) = segment(pl.to_client(w[0]), pl.to_client(w[1]), r) {
            out.push(Instance {
                mesh: Mesh::Cylinder,
                model: m,
                color,
            });
        }
    }
}

/// Builds the instance list for one frame.
pub fn build(input: &SceneInput<'_>, out: &mut Vec<Instance>) {
    out.clear();
    let pl = input.placement;
    let b2c = Mat4::from(pl.base_to_client);
    if input.show_room {
        out.push(Instance {
            mesh: Mesh::Cube,
            model: Mat4::from_scale_rotation_translation(
                Vec3::new(6.0, 0.02, 6.0),
                Quat::IDENTITY,
                Vec3::new(0.0, -0.01, 0.0),
            ),
            color: colors::FLOOR,
        });
        // Table under the robot and plate: base frame x from -0.2 to 0.7, y +-0.4, from the
        // floor up to the base plane.
        let table_h = pl.to_client(Vec3::ZERO).y.max(0.01);
        let table = b2c
            * Mat4::from_scale_rotation_translation(
                Vec3::new(0.9, 0.8, table_h),
                Quat::IDENTITY,
                Vec3::new(0.25, 0.0, -table_h / 2.0),
            );
        out.push(Instance {
            mesh: Mesh::Cube,
            model: table,
            color: colors::TABLE,
        });
    }
    // Plates.
    out.extend(task_plate_primitives().iter().map(|i| Instance {
        model: b2c * i.model,
        ..*i
    }));
    // Robot.
    let links = input.arm.link_transforms(input.joints);
    let touched = touched_links(input);
    let tool_links = ["tool0", "tcp"];
    for (i, (link, t)) in input.arm.links.iter().zip(&links).enumerate() {
        let hot = touched.contains(&i)
            || (input.tool_collision && tool_links.contains(&link.name.as_str()));
        for v in &link.visuals {
            let m = b2c * Mat4::from(*t * v.origin);
            let (mesh, scale) = match v.shape {
                Shape::Box { size } => (Mesh::Cube, size),
                Shape::Cylinder { radius, length } => {
                    (Mesh::Cylinder, Vec3::new(radius, radius, length))
                }
                Shape::Sphere { radius } => (Mesh::Sphere, Vec3::splat(radius)),
            };
            out.push(Instance {
                mesh,
                model: m * Mat4::from_scale(scale),
                color: if hot { colors::CONTACT } else { v.color },
            });
        }
    }
    // The status lamp on its post.
    let foot = Vec3::from_array(LAMP_BASE);
    let top = foot + Vec3::Z * LAMP_POST_M;
    if let Some(m) = segment(pl.to_client(foot), pl.to_client(top), 0.006) {
        out.push(Instance {
            mesh: Mesh::Cylinder,
            model: m,
            color: colors::POST,
        });
    }
    out.push(Instance {
        mesh: Mesh::Sphere,
        model: sphere(lamp_center(pl), LAMP_RADIUS_M),
        color: input.lamp.color(),
    });
    // Paths.
    path(out, pl, input.commanded, 0.003, colors::COMMANDED);
    path(out, pl, input.actual, 0.003, colors::ACTUAL);
    // Hands.
    if input.show_hands {
        for h in input.hands {
            for (k, j) in h.iter().enumerate() {
                let tip = matches!(k, 4 | 9 | 14 | 19 | 24);
                out.push(Instance {
                    mesh: Mesh::Sphere,
                    model: sphere(Vec3::from_array(*j), if tip { 0.009 } else { 0.007 }),
                    color: colors::HAND,
                });
            }
            for chain in [
                [0usize, 1, 2, 3, 4],
                [0, 5, 6, 7, 8],
                [0, 10, 11, 12, 13],
                [0, 15, 16, 17, 18],
                [0, 20, 21, 22, 23],
            ] {
                for w in chain.windows(2) {
                    if let Some(m) =
                        segment(Vec3::from_array(h[w[0]]), Vec3::from_array(h[w[1]]), 0.005)
                    {
                        out.push(Instance {
                            mesh: Mesh::Cylinder,
                            model: m,
                            color: colors::HAND,
                        });
                    }
                }
            }
        }
    }
    // Ghost last: it is blended.
    if let Some(g) = input.ghost.filter(|g| g.is_finite()) {
        out.push(Instance {
            mesh: Mesh::Sphere,
            model: sphere(pl.to_client(g), 0.03),
            color: colors::GHOST,
        });
    }
}

/// Forecast of where a moving target will be `horizon_us` after the last sample, from the
/// last two samples (constant velocity, capped at `max_m` of travel). `None` without motion
/// history.
pub fn forecast(samples: &[(u64, Vec3)], horizon_us: u64, max_m: f32) -> Option<Vec3> {
    let [.., (ta, a), (tb, b)] = samples else {
        return None;
    };
    if tb <= ta {
        return None;
    }
    let v = (*b - *a) / ((tb - ta) as f32 / 1e6);
    let step = (v * horizon_us as f32 / 1e6).clamp_length_max(max_m);
    Some(*b + step)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arm() -> ArmModel {
        ArmModel::farhand_arm().unwrap()
    }

    fn input<'a>(
        arm: &'a ArmModel,
        pl: &'a Placement,
        hands: &'a [[[f32; 3]; HAND_JOINTS]],
    ) -> SceneInput<'a> {
        SceneInput {
            arm,
            joints: &[0.0; 6],
            placement: pl,
            hands,
            show_hands: true,
            commanded: &[],
            actual: &[],
            ghost: None,
            tool_collision: false,
            show_room: true,
            lamp: Lamp::Ready,
        }
    }

    #[test]
    fn the_lamp_shows_the_most_urgent_state() {
        use farhand_protocol::message::StatusFlags;
        let flags = |f: fn(&mut StatusFlags)| {
            let mut s = StatusFlags::default();
            f(&mut s);
            s
        };
        let following = flags(|f| f.following = true);
        let deadman = flags(|f| {
            f.following = true;
            f.deadman = true;
        });
        let estop = flags(|f| {
            f.estop = true;
            f.paused = true;
        });
        for (connected, controller, f, not_understood, want) in [
            (false, true, Some(estop), true, Lamp::Offline),
            (true, true, Some(estop), true, Lamp::Fault),
            (
                true,
                false,
                Some(flags(|f| f.collision = true)),
                false,
                Lamp::Fault,
            ),
            (true, true, Some(deadman), true, Lamp::NotUnderstood),
            (true, true, Some(deadman), false, Lamp::Holding),
            (
                true,
                true,
                Some(flags(|f| f.paused = true)),
                false,
                Lamp::Holding,
            ),
            (true, false, Some(following), false, Lamp::Watching),
            (true, true, Some(following), false, Lamp::Following),
            (
                true,
                true,
                Some(flags(|f| f.moving = true)),
                false,
                Lamp::Ready,
            ),
            (true, true, None, false, Lamp::Ready),
        ] {
            assert_eq!(
                Lamp::of(connected, controller, f.as_ref(), not_understood),
                want,
                "{connected} {controller} {f:?} {not_understood}"
            );
        }
        let all = [
            Lamp::Offline,
            Lamp::Fault,
            Lamp::NotUnderstood,
            Lamp::Holding,
            Lamp::Watching,
            Lamp::Following,
            Lamp::Ready,
        ];
        for (i, a) in all.iter().enumerate() {
            for b in &all[i + 1..] {
                assert_ne!(a.color(), b.color(), "{a:?} and {b:?} look alike");
            }
        }
    }

    #[test]
    fn the_lamp_is_drawn_in_its_state_clear_of_the_arm_and_plates() {
        let arm = arm();
        let pl = Placement::default();
        let mut out = Vec::new();
        for lamp in [Lamp::Holding, Lamp::Following] {
            let inp = SceneInput {
                lamp,
                ..input(&arm, &pl, &[])
            };
            build(&inp, &mut out);
            let lit: Vec<_> = out.iter().filter(|i| i.color == lamp.color()).collect();
            assert_eq!(lit.len(), 1, "{lamp:?}");
            let c = lit[0].model.w_axis.truncate();
            assert!((c - lamp_center(&pl)).length() < 1e-6);
        }
        // Clear of the arm at home and of every plate's footprint.
        let links = arm.link_transforms(&[0.0; 6]);
        let c = Vec3::from_array(LAMP_BASE) + Vec3::Z * (LAMP_POST_M + LAMP_RADIUS_M);
        for (link, t) in arm.links.iter().zip(&links) {
            for v in &link.visuals {
                let (a, b, r) = capsule(*t * v.origin, &v.shape);
                assert!(
                    point_segment_distance(c, a, b) > r + LAMP_RADIUS_M + 0.05,
                    "the lamp touches {}",
                    link.name
                );
            }
        }
        for p in task_plates() {
            let span = |k: usize| {
                let v = p.outline.iter().map(|c| c[k] as f32);
                let lo = v.clone().fold(f32::INFINITY, f32::min);
                lo..=v.fold(f32::NEG_INFINITY, f32::max)
            };
            let inside = span(0).contains(&LAMP_BASE[0]) && span(1).contains(&LAMP_BASE[1]);
            assert!(!inside, "the lamp stands on plate {}", p.name);
        }
    }

    #[test]
    fn default_placement_keeps_left_left_and_up_up() {
        let pl = Placement::default();
        let base = pl.to_client(Vec3::ZERO);
        assert!(
            (pl.to_client(Vec3::from_array(ROBOT_ANCHOR)) - Vec3::from_array(CLIENT_ANCHOR))
                .length()
                < 1e-6
        );
        // robot +y (its left) is the operator's left (-x); robot +x is away (-z); z is up.
        assert!((pl.to_client(Vec3::Y) - base - Vec3::NEG_X).length() < 1e-6);
        assert!((pl.to_client(Vec3::X) - base - Vec3::NEG_Z).length() < 1e-6);
        assert!((pl.to_client(Vec3::Z) - base - Vec3::Y).length() < 1e-6);
        let p = Vec3::new(0.3, -0.2, 0.4);
        assert!((pl.to_base(pl.to_client(p)) - p).length() < 1e-6);
    }

    #[test]
    fn registration_result_places_the_robot() {
        let d = Placement::default();
        let c2r = d.base_to_client.inverse();
        let (_, r, t) = Mat4::from(c2r).to_scale_rotation_translation();
        let p = Placement::from_client_to_robot(r.to_array(), t.to_array()).unwrap();
        assert!((p.to_client(Vec3::X) - d.to_client(Vec3::X)).length() < 1e-5);
        assert!(Placement::from_client_to_robot([0.0; 4], [0.0; 3]).is_none());
        assert!(
            Placement::from_client_to_robot([0.0, 0.0, 0.0, 1.0], [f32::NAN, 0.0, 0.0]).is_none()
        );
    }

    #[test]
    fn scene_has_every_part() {
        let arm = arm();
        let pl = Placement::default();
        let hand = *crate::hand::synthetic_hand(0, [0.0, 1.2, -0.2], false)
            .joints
            .unwrap();
        let hands = [hand];
        let mut inp = input(&arm, &pl, &hands);
        let commanded = [
            Vec3::new(0.4, 0.0, 0.3),
            Vec3::new(0.4, 0.1, 0.3),
            Vec3::new(0.4, 0.2, 0.3),
        ];
        inp.commanded = &commanded;
        inp.actual = &commanded[..2];
        inp.ghost = Some(Vec3::new(0.4, 0.3, 0.3));
        let mut out = Vec::new();
        build(&inp, &mut out);
        let arm_visuals: usize = arm.links.iter().map(|l| l.visuals.len()).sum();
        let count = |out: &[Instance], c: [f32; 4]| out.iter().filter(|i| i.color == c).count();
        assert_eq!(count(&out, colors::COMMANDED), 2);
        assert_eq!(count(&out, colors::ACTUAL), 1);
        assert_eq!(count(&out, colors::HOLE), 16);
        assert_eq!(count(&out, colors::HAND), 25 + 20);
        assert_eq!(out.last().unwrap().color, colors::GHOST);
        assert!(out.len() > arm_visuals + 16 + 45);
        // Without the room and hands (AR default) those disappear.
        inp.show_room = false;
        inp.show_hands = false;
        build(&inp, &mut out);
        assert_eq!(count(&out, colors::FLOOR), 0);
        assert_eq!(count(&out, colors::HAND), 0);
    }

    #[test]
    fn hand_touching_the_arm_highlights_the_link() {
        let arm = arm();
        let pl = Placement::default();
        // A hand far away touches nothing.
        let far = *crate::hand::synthetic_hand(0, [0.0, 1.6, 0.5], false)
            .joints
            .unwrap();
        let far_hands = [far];
        assert!(touched_links(&input(&arm, &pl, &far_hands)).is_empty());
        // Put the index fingertip on the upper arm (link_2, base (0, 0, 0.55)).
        let mut near = far;
        near[crate::hand::INDEX_TIP] = pl.to_client(Vec3::new(0.0, 0.0, 0.55)).to_array();
        let hands = [near];
        let inp = input(&arm, &pl, &hands);
        let touched = touched_links(&inp);
        assert_eq!(touched, vec![arm.link_index("link_2").unwrap()]);
        let mut out = Vec::new();
        build(&inp, &mut out);
        assert_eq!(out.iter().filter(|i| i.color == colors::CONTACT).count(), 1);
    }

    #[test]
    fn forecast_extrapolates_and_caps() {
        let s = [(0u64, Vec3::ZERO), (100_000, Vec3::new(0.01, 0.0, 0.0))];
        let f = forecast(&s, 200_000, 1.0).unwrap();
        assert!((f.x - 0.03).abs() < 1e-6);
        let capped = forecast(&s, 100_000_000, 0.05).unwrap();
        assert!((capped.x - 0.06).abs() < 1e-5);
        assert_eq!(forecast(&s[..1], 1, 1.0), None);
    }

    /// The robot crate's plate drawings, straight from its data (not through the cache).
    fn robot_plate() -> PlateDrawing {
        let d = TaskScene::trajectory_plate().drawings();
        assert_eq!(d.len(), 1, "the trajectory plate builds");
        d.into_iter().next().unwrap()
    }

    fn close(a: Vec3, b: [f64; 3], tol: f32) -> bool {
        (a - v3(b)).length() <= tol
    }

    /// The plate instances of a built frame, brought back into the base frame.
    fn drawn_plate(pl: &Placement) -> Vec<Instance> {
        let arm = arm();
        let mut out = Vec::new();
        build(&input(&arm, pl, &[]), &mut out);
        let c2b = Mat4::from(pl.base_to_client.inverse());
        out.into_iter()
            .filter(|i| [colors::PLATE, colors::TRACK, colors::HOLE].contains(&i.color))
            .map(|i| Instance {
                model: c2b * i.model,
                ..i
            })
            .collect()
    }

    fn of(v: &[Instance], c: [f32; 4]) -> Vec<Instance> {
        v.iter().copied().filter(|i| i.color == c).collect()
    }

    #[test]
    fn drawn_slab_is_the_robot_plate() {
        let d = robot_plate();
        // An unusual placement, so that a missing or doubled transform shows.
        let pl = Placement::from_client_to_robot([0.1, 0.7, -0.2, 0.68], [0.3, -0.2, 0.9]).unwrap();
        let drawn = drawn_plate(&pl);
        let slab = of(&drawn, colors::PLATE);
        assert_eq!(slab.len(), 1);
        let m = slab[0].model;
        let th = d.size[2] as f32;
        // Top face corners of the unit cube are the robot's outline; bottom is one thickness down.
        for sx in [-0.5f32, 0.5] {
            for sy in [-0.5f32, 0.5] {
                let top = m.transform_point3(Vec3::new(sx, sy, 0.5));
                let bottom = m.transform_point3(Vec3::new(sx, sy, -0.5));
                let i = d
                    .outline
                    .iter()
                    .position(|o| close(top, *o, 1e-5))
                    .unwrap_or_else(|| panic!("corner {top} not in {:?}", d.outline));
                let below = v3(d.outline[i]) - Vec3::Z * th;
                assert!((bottom - below).length() < 1e-5, "{bottom} vs {below}");
            }
        }
        // The calibration marks are the same corners, counter-clockwise from front-left.
        let corners = plate_corners();
        assert_eq!(corners.len(), 4);
        for c in &corners {
            assert!(
                d.outline
                    .iter()
                    .any(|o| close(Vec3::from_array(*c), *o, 1e-6))
            );
        }
        let o = v3(d.pose.position);
        assert!(
            corners[0][0] > o.x && corners[0][1] > o.y,
            "first mark is not front-left"
        );
        let turns = (0..4).map(|i| {
            let (a, b) = (
                Vec3::from_array(corners[i]),
                Vec3::from_array(corners[(i + 1) % 4]),
            );
            (a - o).cross(b - o).z
        });
        assert!(turns.into_iter().all(|z| z > 0.0), "not counter-clockwise");
    }

    #[test]
    fn drawn_holes_are_the_robot_holes() {
        let d = robot_plate();
        let drawn = drawn_plate(&Placement::default());
        let holes = of(&drawn, colors::HOLE);
        assert_eq!(d.cutouts.len(), 16);
        assert_eq!(holes.len(), d.cutouts.len());
        for c in &d.cutouts {
            let r = c.radius.expect("trajectory plate holes are round") as f32;
            // The disc whose axis passes through the hole centre, HOLE_LIFT_M above the top.
            let h = holes
                .iter()
                .find(|h| {
                    let axis = h.model.transform_point3(Vec3::ZERO) - Vec3::Z * HOLE_LIFT_M;
                    close(axis, c.centre, 1e-5)
                })
                .unwrap_or_else(|| panic!("no disc for {}", c.name));
            // Every vertex of the robot's outline of the hole lies on the disc's rim (the
            // outline is inscribed, so exactly at radius r) at the top surface.
            let local = h.model.inverse();
            for p in &c.outline {
                let q = local.transform_point3(v3(*p));
                let rim = (q.x * q.x + q.y * q.y).sqrt();
                assert!((rim - 1.0).abs() * r < 2e-6, "{}: rim {rim}", c.name);
                assert!((q.z * HOLE_DISC_M + HOLE_LIFT_M).abs() < 1e-6, "{}", c.name);
            }
        }
    }

    #[test]
    fn drawn_bands_follow_the_robot_tracks() {
        let d = robot_plate();
        let drawn = drawn_plate(&Placement::default());
        let bands = of(&drawn, colors::TRACK);
        let segments: usize = d
            .tracks
            .iter()
            .map(|t| t.centre_line.len() - usize::from(!t.closed))
            .sum();
        assert_eq!(d.tracks.len(), 2);
        assert_eq!(bands.len(), segments);
        // Where a point falls in a band box (unit-cube coordinates).
        let inside = |p: Vec3, b: &Instance| {
            let q = b.model.inverse().transform_point3(p);
            q.x.abs() <= 0.5 + 1e-4 && q.y.abs() <= 0.5 + 1e-4 && (q.z + 0.5).abs() < 1e-3
        };
        for t in &d.tracks {
            let w = t.width as f32;
            let n = t.centre_line.len();
            let pts: Vec<Vec3> = t.centre_line.iter().map(|p| v3(*p)).collect();
            for i in 0..n - usize::from(!t.closed) {
                let (a, b) = (pts[i], pts[(i + 1) % n]);
                // The band of this segment: centred on it, as wide as the track, on the surface.
                let band = bands
                    .iter()
                    .find(|k| {
                        let q = k.model.inverse().transform_point3((a + b) / 2.0);
                        q.y.abs() < 1e-3 && q.x.abs() < 0.5
                    })
                    .unwrap_or_else(|| panic!("{}: no band for segment {i}", t.name));
                let width = band.model.transform_vector3(Vec3::Y).length();
                assert!((width - w).abs() < 1e-6, "{}: width {width}", t.name);
                let u = (b - a).normalize();
                let side = Vec3::Z.cross(u) * (w / 2.0 - 1e-4);
                for p in [a, b, a + side, b - side] {
                    assert!(inside(p, band), "{}: segment {i} point {p}", t.name);
                }
            }
            if t.closed {
                // Outer corners of a closed polyline are filled (square: half a width out).
                for i in 0..n {
                    let (prev, p, next) = (pts[(i + n - 1) % n], pts[i], pts[(i + 1) % n]);
                    let out_dir =
                        ((p - prev).normalize() - (next - p).normalize()) * (w / 2.0 - 1e-4);
                    let corner = p + out_dir;
                    assert!(
                        bands.iter().any(|b| inside(corner, b)),
                        "{}: corner {i} not filled",
                        t.name
                    );
                }
            } else {
                // Open ends stop at the end points.
                let (first, second) = (pts[0], pts[1]);
                let beyond = first + (first - second).normalize() * 0.002;
                assert!(
                    !bands.iter().any(|b| inside(beyond, b)),
                    "{} runs past its end",
                    t.name
                );
            }
        }
    }

    #[test]
    fn other_cut_outs_are_traced_by_their_outline() {
        let d = TaskScene::shapes_plate().drawings().remove(0);
        let prims = plate_primitives(&d);
        let lines = of(&prims, colors::HOLE);
        let round: Vec<_> = d.cutouts.iter().filter(|c| c.radius.is_some()).collect();
        let edges: usize = d
            .cutouts
            .iter()
            .filter(|c| c.radius.is_none())
            .map(|c| c.outline.len())
            .sum();
        assert_eq!(round.len(), 1);
        assert_eq!(lines.len(), edges + round.len());
        for c in d.cutouts.iter().filter(|c| c.radius.is_none()) {
            for w in 0..c.outline.len() {
                let (a, b) = (v3(c.outline[w]), v3(c.outline[(w + 1) % c.outline.len()]));
                let ends = |m: &Mat4| {
                    let (p, q) = (
                        m.transform_point3(Vec3::new(0.0, 0.0, -0.5)),
                        m.transform_point3(Vec3::new(0.0, 0.0, 0.5)),
                    );
                    (p - a).length() < 1e-6 && (q - b).length() < 1e-6
                };
                assert!(lines.iter().any(|l| ends(&l.model)), "{} edge {w}", c.name);
            }
        }
        assert!(of(&prims, colors::TRACK).is_empty());
    }

    #[test]
    fn band_geometry_handles_degenerate_lines() {
        let mut out = Vec::new();
        band(&mut out, &[Vec3::ZERO, Vec3::ZERO], false, 0.02, Vec3::Z);
        band(&mut out, &[Vec3::ZERO, Vec3::X], false, f32::NAN, Vec3::Z);
        band(
            &mut out,
            &[Vec3::ZERO, Vec3::NAN, Vec3::X],
            false,
            0.02,
            Vec3::Z,
        );
        assert_eq!(out.len(), 1);
        assert!(out[0].model.is_finite());
        // A hairpin turn is capped at the miter limit instead of running off.
        out.clear();
        band(
            &mut out,
            &[Vec3::ZERO, Vec3::X, Vec3::ZERO],
            false,
            0.02,
            Vec3::Z,
        );
        assert_eq!(out.len(), 2);
        for b in &out {
            let len = b.model.transform_vector3(Vec3::X).length();
            assert!(len <= 1.0 + MITER_LIMIT * 0.02 + 1e-6, "{len}");
        }
    }

    /// The client draws the arm from its own URDF reading; it must place every link where the
    /// robot crate's kinematics (urdf-rs on the same file) do, with the same visuals.
    #[test]
    fn drawn_arm_matches_the_robot_crate_model() {
        let client = arm();
        let robot = farhand_robot::ArmModel::farhand_arm();
        assert_eq!(
            crate::arm::FARHAND_ARM_URDF,
            farhand_robot::FARHAND_ARM_URDF
        );
        let qs: [[f64; 6]; 4] = [
            [0.0; 6],
            [0.3, -0.4, 0.8, -1.1, 0.5, 2.0],
            [-1.2, 0.9, -0.6, 2.1, -1.4, -0.7],
            [2.5, 0.2, 1.3, -0.2, 1.8, 3.0],
        ];
        for q in qs {
            let qf: Vec<f32> = q.iter().map(|v| *v as f32).collect();
            let mine = client.link_transforms(&qf);
            let names: Vec<&str> = robot.link_names().collect();
            let poses = robot.link_poses(&q);
            assert!(names.len() >= 7);
            for (name, pose) in names.iter().zip(&poses) {
                let t = mine[client.link_index(name).expect(name)];
                let v = pose.translation.vector;
                let p = Vec3::from(t.translation);
                assert!(
                    (p - Vec3::new(v.x as f32, v.y as f32, v.z as f32)).length() < 1e-5,
                    "{name} at {q:?}: {p} vs {v:?}"
                );
                let c = pose.rotation.coords;
                let r = Quat::from_mat3a(&t.matrix3).normalize();
                let dot = r.dot(Quat::from_xyzw(
                    c.x as f32, c.y as f32, c.z as f32, c.w as f32,
                ));
                assert!(dot.abs() > 1.0 - 1e-6, "{name} at {q:?}: rotation {dot}");
            }
        }
        // Same visuals per link, in the same place.
        for link in &robot.urdf().links {
            let mine = &client.links[client.link_index(&link.name).unwrap()].visuals;
            let theirs: Vec<_> = link
                .visual
                .iter()
                .filter(|v| !matches!(v.geometry, urdf_rs::Geometry::Mesh { .. }))
                .collect();
            assert_eq!(mine.len(), theirs.len(), "{}", link.name);
            for (m, t) in mine.iter().zip(theirs) {
                let f = |a: &[f64; 3]| Vec3::new(a[0] as f32, a[1] as f32, a[2] as f32);
                let shape = match &t.geometry {
                    urdf_rs::Geometry::Box { size } => Shape::Box { size: f(size) },
                    urdf_rs::Geometry::Cylinder { radius, length } => Shape::Cylinder {
                        radius: *radius as f32,
                        length: *length as f32,
                    },
                    urdf_rs::Geometry::Sphere { radius } => Shape::Sphere {
                        radius: *radius as f32,
                    },
                    other => panic!("{}: unexpected {other:?}", link.name),
                };
                assert_eq!(m.shape, shape, "{}", link.name);
                let [r, p, y] = *t.origin.rpy;
                let rot = Quat::from_euler(glam::EulerRot::ZYX, y as f32, p as f32, r as f32);
                let want = Affine3A::from_rotation_translation(rot, f(&t.origin.xyz));
                assert!(m.origin.abs_diff_eq(want, 1e-6), "{}", link.name);
            }
        }
    }
}
