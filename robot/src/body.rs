//! The arm's own body against the scene and against itself: the links' shapes, from the
//! URDF's visual geometry (the cylinders and boxes the client draws), kept above the table plane
//! (z = 0 in the base frame, where the base stands), out of the plates and out of each other;
//! and the tool's parts kept above the table and out of the links.
//!
//! The scene's contacts ([`crate::scene`]) are the tool's with the plates, which it may touch
//! on purpose (a peg going into its hole). An arm link touching a plate, any part of the arm or
//! tool below the table, or two parts of the arm in each other is a collision:
//! [`crate::SimArm`]'s guard refuses a step whose stopping point would put a part deeper into
//! one than it already is (a protective stop), and its plans do not ask for such a pose (see
//! [`ArmBody::self_contact`]).
//!
//! ```text
//!  q --FK--> link poses --x local visual origin--> shapes (parry3d)
//!     |-- lowest point (exact AABB) below z = 0 ?     -> "table"
//!     |-- contact with each plate's shape (links only) -> the plate
//!     '-- contact with every part two or more places away along the chain -> that part
//!  tool parts at the TCP (ToolGeometry) -- lowest point below z = 0 ? -> "table"
//! ```
//!
//! Self-collision pairs: each part is ranked by the movable joint it moves with (the base
//! and what is fixed to it 0, the links after joint i i + 1; a link fixed to another, a cover
//! or a flange, shares its rank; the tool's parts, mounted at the TCP, share the last link's).
//! Parts of one rank are one rigid body; parts one rank apart share a joint, and their shapes
//! overlap there, so neither is checked; every other pair is, whether or not the links
//! between them have shapes. Over 20 000 random configurations of the FH-6 within its joint
//! limits every pair of neighbouring links overlapped in all of them and every other pair in
//! at most a third (the wrist against the column in 16 %, the forearm against the upper arm in
//! 32 %): the "always in collision" pairs a MoveIt setup assistant would disable are exactly
//! the neighbours. Pairs whose bounding boxes do not meet are not queried.
//!
//! The links after the last movable joint other than the first (the flange's `tool0`, the
//! `tcp`) are the tool's and stand for [`ToolGeometry`]'s parts, which are checked instead.
//! The base and what is fixed to it stand on the table, so they are not checked against it;
//! nor is the tool against the plates (the scene's contacts are its).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use parry3d_f64::bounding_volume::BoundingVolume;
use parry3d_f64::query;
use parry3d_f64::shape::SharedShape;

use crate::model::{ArmModel, Joints};
use crate::scene::{Scene, ToolGeometry, to_pose};

/// The name the table goes by in collisions.
pub const TABLE: &str = "table";

/// What an operator calls a part of the FH-6 arm (the committed URDF's links), for messages;
/// other names (the tool's parts, plates, other URDFs' links) with spaces for underscores.
pub fn part_label(name: &str) -> String {
    match name {
        "base_link" => "base",
        "link_1" => "column",
        "link_2" => "upper arm",
        "link_3" => "elbow",
        "link_4" => "forearm",
        "link_5" => "wrist",
        "link_6" => "flange",
        other => return other.replace('_', " "),
    }
    .to_owned()
}

/// One link's collision shape.
#[derive(Debug, Clone)]
struct LinkShape {
    /// Index into [`ArmModel::link_poses`].
    link: usize,
    /// The movable joint the link moves with, plus one (0: fixed to the base): parts less
    /// than two apart are not checked against each other.
    rank: usize,
    name: String,
    /// Shape pose in the link frame.
    local: Isometry3<f64>,
    shape: SharedShape,
}

/// The arm's links as collision shapes.
#[derive(Debug, Clone)]
pub struct ArmBody {
    links: Vec<LinkShape>,
    /// The tool's parts' rank (the last link's: they are mounted on it).
    tool_rank: usize,
}

/// The deepest collision of the arm's body found at a configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct BodyContact {
    /// The link or tool part.
    pub part: String,
    /// [`TABLE`] or the plate's name.
    pub object: String,
    /// How deep (m, > 0).
    pub depth: f64,
}

impl ArmBody {
    /// The links' shapes from `model`'s URDF visuals (cylinders and boxes; other geometry is
    /// not in the committed URDF and is left out).
    pub fn of(model: &ArmModel) -> ArmBody {
        let mut links = Vec::new();
        let rank_of = |joint: Option<usize>| joint.map_or(0, |j| j + 1);
        let last = model.link_joints().flatten().max();
        let mut seen_last = false;
        for (link, (name, joint)) in model.link_names().zip(model.link_joints()).enumerate() {
            // after the last movable joint: its child link, then the tool's links
            if joint.is_some() && joint == last {
                if seen_last {
                    continue;
                }
                seen_last = true;
            }
            let rank = rank_of(joint);
            let Some(l) = model.urdf().links.iter().find(|l| l.name == name) else {
                continue;
            };
            for v in &l.visual {
                let [x, y, z] = v.origin.xyz.0;
                let [r, p, yaw] = v.origin.rpy.0;
                let origin = Isometry3::from_parts(
                    Translation3::new(x, y, z),
                    UnitQuaternion::from_euler_angles(r, p, yaw),
                );
                let (local, shape) = match &v.geometry {
                    // parry's cylinders stand along y, the URDF's along z
                    urdf_rs::Geometry::Cylinder { radius, length } => (
                        origin
                            * UnitQuaternion::from_axis_angle(
                                &Vector3::x_axis(),
                                std::f64::consts::FRAC_PI_2,
                            ),
                        SharedShape::cylinder(length / 2.0, *radius),
                    ),
                    urdf_rs::Geometry::Box { size } => {
                        let [a, b, c] = size.0;
                        (origin, SharedShape::cuboid(a / 2.0, b / 2.0, c / 2.0))
                    }
                    _ => continue,
                };
                links.push(LinkShape {
                    link,
                    rank,
                    name: name.to_owned(),
                    local,
                    shape,
                });
            }
        }
        ArmBody {
            links,
            tool_rank: rank_of(last),
        }
    }

    /// Every part's shape placed at `q` with the tool at `tcp`: the links, then the tool's.
    fn placed<'a>(
        &'a self,
        model: &ArmModel,
        q: &Joints,
        tcp: &Isometry3<f64>,
        tool: &'a ToolGeometry,
    ) -> Vec<Placed<'a>> {
        let poses = model.link_poses(q);
        let mut out = Vec::with_capacity(self.links.len() + 2);
        for l in &self.links {
            let Some(frame) = poses.get(l.link) else {
                continue;
            };
            let pose = to_pose(&(frame * l.local));
            out.push(Placed {
                name: l.name.clone(),
                rank: l.rank,
                aabb: l.shape.0.compute_aabb(&pose),
                pose,
                shape: &l.shape,
                link: l.rank > 0,
                on_table: l.rank == 0,
            });
        }
        for (part, pose, shape) in tool.parts(tcp) {
            out.push(Placed {
                name: part.to_string(),
                rank: self.tool_rank,
                aabb: shape.0.compute_aabb(&pose),
                pose,
                shape,
                link: false,
                on_table: false,
            });
        }
        out
    }

    /// Every pair of parts of the arm (tool included) that are not neighbours along the
    /// chain and are closer than `clearance` (m) at `q` with the tool at `tcp`: `depth` is how
    /// far inside the clearance the pair is (with a clearance of 0, how far one part is in the
    /// other), `object` the other part.
    pub fn self_contacts(
        &self,
        model: &ArmModel,
        q: &Joints,
        tcp: &Isometry3<f64>,
        tool: &ToolGeometry,
        clearance: f64,
    ) -> Vec<BodyContact> {
        let parts = self.placed(model, q, tcp, tool);
        let mut out = Vec::new();
        self_pairs(&parts, clearance, &mut |part, object, depth| {
            push_contact(&mut out, part, object, depth)
        });
        out
    }

    /// The deepest of [`Self::self_contacts`]; `None` when the arm is that clear of itself.
    pub fn self_contact(
        &self,
        model: &ArmModel,
        q: &Joints,
        tcp: &Isometry3<f64>,
        tool: &ToolGeometry,
        clearance: f64,
    ) -> Option<BodyContact> {
        self.self_contacts(model, q, tcp, tool, clearance)
            .into_iter()
            .max_by(|a, b| a.depth.total_cmp(&b.depth))
    }

    /// Every collision at `q` with the tool at `tcp`: a link or tool part below the table, a
    /// link in a plate (`depth` how deep), two parts of the arm closer than `self_clearance`
    /// (`depth` how far inside it; with 0, how far one is in the other).
    pub fn contacts(
        &self,
        model: &ArmModel,
        q: &Joints,
        tcp: &Isometry3<f64>,
        tool: &ToolGeometry,
        scene: &Scene,
        self_clearance: f64,
    ) -> Vec<BodyContact> {
        let parts = self.placed(model, q, tcp, tool);
        let mut out = Vec::new();
        let mut found =
            |part: &str, object: &str, depth: f64| push_contact(&mut out, part, object, depth);
        // each plate's bounds: its slab (outer size, top surface at the plate frame)
        let slabs: Vec<_> = scene
            .plates()
            .iter()
            .map(|plate| {
                let [sx, sy, t] = plate.size();
                let centre = plate.pose() * Translation3::new(0.0, 0.0, -t / 2.0);
                parry3d_f64::shape::Cuboid::new(parry3d_f64::math::Vector::new(
                    sx / 2.0,
                    sy / 2.0,
                    t / 2.0,
                ))
                .aabb(&to_pose(&centre))
            })
            .collect();
        for p in &parts {
            if p.on_table {
                continue;
            }
            found(&p.name, TABLE, -p.aabb.mins.z);
            if !p.link {
                continue;
            }
            for (plate, slab) in scene.plates().iter().zip(&slabs) {
                // the exact query only where the bounds meet (most links are far above the
                // plate: the query over its holes costs microseconds)
                if !p.aabb.intersects(slab) {
                    continue;
                }
                let plate_pose = to_pose(plate.pose());
                if let Ok(Some(c)) =
                    query::contact(&plate_pose, &*plate.shape().0, &p.pose, &*p.shape.0, 0.0)
                {
                    found(&p.name, plate.name(), -c.dist);
                }
            }
        }
        self_pairs(&parts, self_clearance, &mut found);
        out
    }

    /// The deepest collision at `q` with the tool at `tcp`: a link or tool part below the
    /// table, a link in a plate, or two parts of the arm in each other. `None` when there is
    /// none.
    pub fn deepest(
        &self,
        model: &ArmModel,
        q: &Joints,
        tcp: &Isometry3<f64>,
        tool: &ToolGeometry,
        scene: &Scene,
    ) -> Option<BodyContact> {
        self.contacts(model, q, tcp, tool, scene, 0.0)
            .into_iter()
            .max_by(|a, b| a.depth.total_cmp(&b.depth))
    }
}

/// One part's shape where it is.
struct Placed<'a> {
    name: String,
    rank: usize,
    pose: parry3d_f64::math::Pose,
    aabb: parry3d_f64::bounding_volume::Aabb,
    shape: &'a SharedShape,
    /// An arm link that moves (checked against the plates).
    link: bool,
    /// Stands on the table (not checked against it).
    on_table: bool,
}

/// Adds a contact of `part` with `object` to `out` if it is `depth` (> 0) deep.
fn push_contact(out: &mut Vec<BodyContact>, part: &str, object: &str, depth: f64) {
    if depth > 0.0 {
        out.push(BodyContact {
            part: part.to_owned(),
            object: object.to_owned(),
            depth,
        });
    }
}

/// Calls `found(part, other, depth)` for every pair of parts closer than `clearance` that
/// are not neighbours along the chain (`depth`: how far inside the clearance).
fn self_pairs(parts: &[Placed<'_>], clearance: f64, found: &mut dyn FnMut(&str, &str, f64)) {
    for (i, a) in parts.iter().enumerate() {
        let near = a.aabb.loosened(clearance);
        for b in &parts[i + 1..] {
            if a.rank.abs_diff(b.rank) < 2 || !near.intersects(&b.aabb) {
                continue;
            }
            if let Ok(Some(c)) =
                query::contact(&a.pose, &*a.shape.0, &b.pose, &*b.shape.0, clearance)
            {
                // the moving part first: the tool, else the part further along the chain
                found(&b.name, &a.name, clearance - c.dist);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::SimParams;

    #[test]
    fn the_home_pose_touches_nothing_and_every_link_has_a_shape() {
        let model = ArmModel::farhand_arm();
        let body = ArmBody::of(&model);
        // base_link, link_1 .. link_6, each moving with the joint before it; the tool on link_6
        // (tool0 and tcp are the tool's: its geometry stands for them)
        assert_eq!(body.links.len(), 7, "{:?}", body.links);
        assert!(body.links.iter().enumerate().all(|(i, l)| l.rank == i));
        assert_eq!(body.tool_rank, 6);
        let q = SimParams::default().home;
        let tcp = model.fk(&q);
        let scene = Scene::trajectory_plate();
        assert_eq!(
            body.deepest(&model, &q, &tcp, &ToolGeometry::default(), &scene),
            None
        );
    }

    #[test]
    fn a_link_below_the_table_is_found() {
        let model = ArmModel::farhand_arm();
        let body = ArmBody::of(&model);
        // shoulder forward and down, elbow straight: the upper arm lies along the table
        let mut q = SimParams::default().home;
        q[1] = 1.75;
        q[2] = 0.0;
        let tcp = model.fk(&q);
        let c = body
            .deepest(&model, &q, &tcp, &ToolGeometry::default(), &Scene::empty())
            .expect("a collision");
        assert_eq!(c.object, TABLE, "{c:?}");
        assert!(c.depth > 0.0);
    }

    #[test]
    fn an_elbow_folded_onto_the_upper_arm_is_a_collision_and_neighbours_are_not() {
        let model = ArmModel::farhand_arm();
        let body = ArmBody::of(&model);
        let tool = ToolGeometry::default();
        // the forearm folded back down along the upper arm
        let mut q = SimParams::default().home;
        q[1] = 0.0;
        q[2] = 2.5;
        let tcp = model.fk(&q);
        let c = body
            .self_contact(&model, &q, &tcp, &tool, 0.0)
            .expect("a collision");
        assert_eq!((c.part.as_str(), c.object.as_str()), ("link_4", "link_2"));
        assert!(c.depth > 0.01, "{c:?}");
        assert_eq!(
            body.deepest(&model, &q, &tcp, &tool, &Scene::empty()),
            Some(c)
        );
        // straight up, nothing folded: the neighbours touch at their joints, unchecked
        let q = [0.0; 6];
        let tcp = model.fk(&q);
        assert_eq!(body.self_contact(&model, &q, &tcp, &tool, 0.0), None);
        let parts = body.placed(&model, &q, &tcp, &tool);
        let mut neighbours = 0;
        for (i, a) in parts.iter().enumerate() {
            for b in &parts[i + 1..] {
                if a.rank.abs_diff(b.rank) == 1 && a.link && b.link {
                    neighbours += 1;
                    let hit = query::contact(&a.pose, &*a.shape.0, &b.pose, &*b.shape.0, 0.0);
                    assert!(matches!(hit, Ok(Some(_))), "{} {}", a.name, b.name);
                }
            }
        }
        // link_1-2, .., 5-6 (base_link stands on the table: `link` is false for it)
        assert_eq!(neighbours, 5);
    }
}
