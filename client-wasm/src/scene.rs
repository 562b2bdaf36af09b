//! What to draw: the scene as a list of shaded primitive instances, built from plain data.
//!
//! ```text
//!   ArmModel + joints --FK--> link visuals ---------+
//!   task plate (tracks, holes) ----------------------+
//!   hand joints (client space) ----------------------+--> Vec<Instance{mesh, model, colour}>
//!   commanded path / actual path / forecast ghost ---+        (client space, y up, metres)
//!   contact test: hand joint inside a link's capsule -> link drawn highlighted
//! ```
//!
//! Frames: the robot's base frame is REP 103 (x forward, y left, z up); the render world is
//! the WebXR reference space (local-floor: y up, -z ahead of the operator). [`Placement`]
//! maps one to the other. The default is the server's default registration (the robot faces
//! the way the operator faces, so "left" is the same for both; see [`Placement::default`]);
//! a calibration result replaces it.
//!
//! The task plate mirrors the robot crate's trajectory plate (300 x 500 x 10 mm, frame at base
//! (0.45, 0, 0.05); square and semicircle tracks; 16 holes of 20 to 17 mm).

use glam::{Affine3A, Mat3, Mat4, Quat, Vec3};

use crate::arm::{ArmModel, Shape};
use farhand_protocol::message::HAND_JOINTS;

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

/// Size of the trajectory plate (x, y, z), metres.
pub const PLATE_SIZE: [f32; 3] = [0.30, 0.50, 0.01];
/// Centre of the plate's top surface in the base frame.
pub const PLATE_TOP: [f32; 3] = [0.45, 0.0, 0.05];

/// The plate's top corners in the base frame, counter-clockwise from front-left.
pub fn plate_corners() -> [[f32; 3]; 4] {
    let (hx, hy) = (PLATE_SIZE[0] / 2.0, PLATE_SIZE[1] / 2.0);
    let [cx, cy, cz] = PLATE_TOP;
    [
        [cx + hx, cy + hy, cz],
        [cx - hx, cy + hy, cz],
        [cx - hx, cy - hy, cz],
        [cx + hx, cy - hy, cz],
    ]
}

/// Plate-frame tracks (centre lines), as in the robot crate.
fn plate_tracks() -> Vec<(Vec<[f32; 2]>, bool)> {
    let semi = (0..=30)
        .map(|i| {
            let a = -std::f32::consts::FRAC_PI_2 + std::f32::consts::PI * i as f32 / 30.0;
            [-0.03 + 0.1 * a.cos(), 0.125 + 0.1 * a.sin()]
        })
        .collect();
    let (cx, cy, hx, hy) = (0.0, -0.11, 0.07, 0.055);
    let square = vec![
        [cx - hx, cy - hy],
        [cx + hx, cy - hy],
        [cx + hx, cy + hy],
        [cx - hx, cy + hy],
    ];
    vec![(semi, false), (square, true)]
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
    // Plate.
    let top = Vec3::from_array(PLATE_TOP);
    let size = Vec3::from_array(PLATE_SIZE);
    out.push(Instance {
        mesh: Mesh::Cube,
        model: b2c
            * Mat4::from_scale_rotation_translation(
                size,
                Quat::IDENTITY,
                top - Vec3::Z * size.z / 2.0,
            ),
        color: colors::PLATE,
    });
    let on_plate = |p: [f32; 2], dz: f32| top + Vec3::new(p[0], p[1], dz);
    for (line, closed) in plate_tracks() {
        let mut pts: Vec<Vec3> = line.iter().map(|p| on_plate(*p, 0.001)).collect();
        if closed {
            pts.push(pts[0]);
        }
        path(out, pl, &pts, 0.004, colors::TRACK);
    }
    let diameters = [0.020f32, 0.019, 0.018, 0.017];
    for i in 0..16 {
        let c = on_plate([-0.115, 0.21 - 0.028 * i as f32], 0.0005);
        let r = diameters[i / 4] / 2.0;
        out.push(Instance {
            mesh: Mesh::Cylinder,
            model: b2c
                * Mat4::from_scale_rotation_translation(Vec3::new(r, r, 0.002), Quat::IDENTITY, c),
            color: colors::HOLE,
        });
    }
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

    #[test]
    fn plate_corners_span_the_plate() {
        let c = plate_corners();
        assert!(((c[0][1] - c[2][1]).abs() - PLATE_SIZE[1]).abs() < 1e-6);
        assert!(((c[0][0] - c[2][0]).abs() - PLATE_SIZE[0]).abs() < 1e-6);
    }
}
