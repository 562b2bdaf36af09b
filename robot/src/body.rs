//! The arm's own body against the scene: the links' shapes, from the URDF's visual geometry
//! (the cylinders and boxes the client draws), kept above the table plane (z = 0 in the base
//! frame, where the base stands) and out of the plates; and the tool's parts kept above the
//! table.
//!
//! The scene's contacts ([`crate::scene`]) are the tool's with the plates, which it may touch
//! on purpose (a peg going into its hole). An arm link touching a plate, or any part of the
//! arm or tool below the table, is a collision: [`crate::SimArm`]'s guard refuses a step whose
//! stopping point would put a part deeper into one than it already is (a protective stop).
//!
//! ```text
//!  q --FK--> link poses --x local visual origin--> shapes (parry3d)
//!     |-- lowest point (exact AABB) below z = 0 ?     -> "table"
//!     '-- contact with each plate's shape (links only) -> the plate
//!  tool parts at the TCP (ToolGeometry) -- lowest point below z = 0 ? -> "table"
//! ```
//!
//! The base link stands on the table and the tool's own parts are the tool geometry's (its
//! held object too), so neither is among the links checked.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use parry3d_f64::bounding_volume::BoundingVolume;
use parry3d_f64::query;
use parry3d_f64::shape::SharedShape;

use crate::model::{ArmModel, FARHAND_TCP_LINK, Joints};
use crate::scene::{Scene, ToolGeometry, to_pose};

/// The name the table goes by in collisions.
pub const TABLE: &str = "table";

/// One link's collision shape.
#[derive(Debug, Clone)]
struct LinkShape {
    /// Index into [`ArmModel::link_poses`].
    link: usize,
    name: String,
    /// Shape pose in the link frame.
    local: Isometry3<f64>,
    shape: SharedShape,
}

/// The arm's links as collision shapes.
#[derive(Debug, Clone)]
pub struct ArmBody {
    links: Vec<LinkShape>,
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

/// Links not checked here: the base stands on the table; the tool's parts are
/// [`ToolGeometry`]'s.
fn skipped(name: &str) -> bool {
    name == "base_link" || name == "tool0" || name == FARHAND_TCP_LINK
}

impl ArmBody {
    /// The links' shapes from `model`'s URDF visuals (cylinders and boxes; other geometry is
    /// not in the committed URDF and is left out).
    pub fn of(model: &ArmModel) -> ArmBody {
        let mut links = Vec::new();
        for (link, name) in model.link_names().enumerate() {
            if skipped(name) {
                continue;
            }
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
                    name: name.to_owned(),
                    local,
                    shape,
                });
            }
        }
        ArmBody { links }
    }

    /// The deepest collision at `q` with the tool at `tcp`: a link or tool part below the
    /// table, or a link in a plate. `None` when there is none.
    pub fn deepest(
        &self,
        model: &ArmModel,
        q: &Joints,
        tcp: &Isometry3<f64>,
        tool: &ToolGeometry,
        scene: &Scene,
    ) -> Option<BodyContact> {
        let poses = model.link_poses(q);
        let mut deepest: Option<BodyContact> = None;
        let mut keep = |part: &str, object: &str, depth: f64| {
            if depth > 0.0 && deepest.as_ref().is_none_or(|d| depth > d.depth) {
                deepest = Some(BodyContact {
                    part: part.to_owned(),
                    object: object.to_owned(),
                    depth,
                });
            }
        };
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
        for l in &self.links {
            let Some(frame) = poses.get(l.link) else {
                continue;
            };
            let pose = to_pose(&(frame * l.local));
            let aabb = l.shape.0.compute_aabb(&pose);
            keep(&l.name, TABLE, -aabb.mins.z);
            for (plate, slab) in scene.plates().iter().zip(&slabs) {
                // the exact query only where the bounds meet (most links are far above the
                // plate: the query over its holes costs microseconds)
                if !aabb.intersects(slab) {
                    continue;
                }
                let plate_pose = to_pose(plate.pose());
                if let Ok(Some(c)) =
                    query::contact(&plate_pose, &*plate.shape().0, &pose, &*l.shape.0, 0.0)
                {
                    keep(&l.name, plate.name(), -c.dist);
                }
            }
        }
        for (part, pose, shape) in tool.parts(tcp) {
            keep(
                &part.to_string(),
                TABLE,
                -shape.0.compute_aabb(&pose).mins.z,
            );
        }
        deepest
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
        // link_1 .. link_6
        assert_eq!(body.links.len(), 6, "{:?}", body.links);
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
}
