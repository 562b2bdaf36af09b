//! Task scenes as data: the paper's steel plates, their drawing geometry and tool collision.
//!
//! ```text
//!  plate frame (origin: centre of the top surface; x forward, y left, z up = plate normal)
//!
//!   trajectory plate, 300 x 500 x 10 mm          shapes plate, 210 x 450 x 10 mm
//!   +------------------------------------+       +-----------------------------------+
//!   |  __square__        semicircle      |  x    |  /\      ( )      *       []      |
//!   | |  140x110 |          r=100  )     |  ^    | tri 50  circ 40  star 70  sq 40   |
//!   | |__________|                 )     |  |    +-----------------------------------+
//!   | o o o o o o o o o o o o o o o o    |  |     (circumradius / radius / side, +1 mm clearance)
//!   +------------------------------------+  +--> -y (robot's right is to the right here)
//!     16 holes: 4 x 20, 4 x 19, 4 x 18, 4 x 17 mm (for the 15 mm peg)
//! ```
//!
//! Both plates are placed with their frame at base (0.45, 0, 0.05) m, axes parallel to the base
//! axes: 0.45 m in front of the robot, the top surface 50 mm above the base plane (the plate sits
//! on 40 mm spacers, so a peg can pass through a hole).
//!
//! The paper (Du et al., Fig. 7) gives the feature sizes but not their layout, nor the trajectory
//! plate's outer size; the layout above is ours. The 450 x 210 mm outer size is the one the paper
//! states (for its irregular-trajectory plate) and is used for the shapes plate. Trajectories are
//! 20 mm wide bands drawn on the surface (no relief); holes and cut-outs go through the plate.
//!
//! Collision uses `parry3d-f64` 0.31 (glam `DVec3`/`DPose3` math; converted from nalgebra only in
//! this module). A plate with holes is not convex, so it is split into convex pieces: each
//! cut-out sits in a square cell, and the cell minus the (star-shaped) cut-out is cut into one
//! convex piece per cut-out edge (the wedge from the centre through that edge, outside the edge);
//! the plate outside all cells is a grid of cuboids. The pieces form one parry `Compound`.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use parry3d_f64::math::{Pose, Vector};
use parry3d_f64::query::{self, ShapeCastOptions};
use parry3d_f64::shape::SharedShape;
use serde::Serialize;

use crate::state::Pose as WirePose;

/// Segments used to draw and model a round hole (inscribed polygon; 0.01 mm sagitta at r = 10 mm).
pub const CIRCLE_SEGMENTS: usize = 64;

/// Largest number of cut-outs accepted on a plate.
pub const MAX_CUTOUTS: usize = 64;

/// Shape of a cut-out through a plate (metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum CutoutShape {
    /// A round hole of this diameter.
    Round {
        /// Diameter (m).
        diameter: f64,
    },
    /// An equilateral triangle with this circumradius, a vertex towards +x.
    Triangle {
        /// Circumradius (m).
        circumradius: f64,
    },
    /// A five-pointed star with outer and inner radii, a point towards +x.
    Star {
        /// Outer radius (m).
        outer_radius: f64,
        /// Inner radius (m).
        inner_radius: f64,
    },
    /// An axis-aligned square of this side.
    Square {
        /// Side (m).
        side: f64,
    },
}

impl CutoutShape {
    /// Outline polygon around the origin, counter-clockwise, in metres.
    pub fn outline(&self) -> Vec<[f64; 2]> {
        let ring = |n: usize, r: &dyn Fn(usize) -> f64| -> Vec<[f64; 2]> {
            (0..n)
                .map(|i| {
                    let a = std::f64::consts::TAU * i as f64 / n as f64;
                    [r(i) * a.cos(), r(i) * a.sin()]
                })
                .collect()
        };
        match *self {
            CutoutShape::Round { diameter } => ring(CIRCLE_SEGMENTS, &|_| diameter / 2.0),
            CutoutShape::Triangle { circumradius } => ring(3, &|_| circumradius),
            CutoutShape::Star {
                outer_radius,
                inner_radius,
            } => ring(10, &|i| {
                if i % 2 == 0 {
                    outer_radius
                } else {
                    inner_radius
                }
            }),
            CutoutShape::Square { side } => {
                let h = side / 2.0;
                vec![[h, -h], [h, h], [-h, h], [-h, -h]]
            }
        }
    }

    /// Largest distance from the centre to the outline (m).
    pub fn radius(&self) -> f64 {
        match *self {
            CutoutShape::Round { diameter } => diameter / 2.0,
            CutoutShape::Triangle { circumradius } => circumradius,
            CutoutShape::Star { outer_radius, .. } => outer_radius,
            CutoutShape::Square { side } => side * std::f64::consts::FRAC_1_SQRT_2,
        }
    }
}

/// A hole or cut-out through a plate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cutout {
    /// Name, e.g. `hole_20mm_1` or `star`.
    pub name: String,
    /// Group label (the paper's frame colour for round holes: red, yellow, green, purple).
    pub group: String,
    /// Shape and size.
    pub shape: CutoutShape,
    /// Centre in the plate frame (m).
    pub centre: [f64; 2],
    /// Half side of the square cell reserved around it for the convex split (m).
    pub cell_half: f64,
}

/// A trajectory band drawn on a plate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Track {
    /// Name: `semicircle` or `square`.
    pub name: String,
    /// Band width (m).
    pub width: f64,
    /// Centre line in the plate frame (m).
    pub centre_line: Vec<[f64; 2]>,
    /// Whether the centre line closes on itself.
    pub closed: bool,
}

/// A steel plate of the task scene.
#[derive(Debug, Clone)]
pub struct Plate {
    name: String,
    pose: Isometry3<f64>,
    size: [f64; 3],
    cutouts: Vec<Cutout>,
    tracks: Vec<Track>,
    shape: SharedShape,
    pieces: usize,
}

/// Parts of the tool checked for contact.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum ToolPart {
    /// The 15 mm peg held by the gripper (its tip is the TCP).
    Peg,
    /// The gripper body between flange and fingers.
    Gripper,
    /// A flat object held instead of the peg (experiment 3).
    Object,
}

impl std::fmt::Display for ToolPart {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ToolPart::Peg => "peg",
            ToolPart::Gripper => "gripper",
            ToolPart::Object => "held object",
        })
    }
}

/// A contact between a tool part and a plate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Contact {
    /// Plate touched.
    pub object: String,
    /// Tool part touching it.
    pub part: ToolPart,
    /// Contact point on the plate (m, base frame).
    pub point: [f64; 3],
    /// Contact normal pointing from the plate towards the tool (base frame).
    pub normal: [f64; 3],
    /// Penetration depth (m, >= 0).
    pub depth: f64,
}

/// Collision geometry of the tool, in the TCP frame (z along the peg, pointing out of the tool).
///
/// By default the gripper holds the 15 mm peg of experiment 2 (its tip is the TCP). For
/// experiment 3, [`ToolGeometry::holding`] replaces the peg by a flat object (triangle, circle,
/// star or square plate) gripped flat, its bottom face at the TCP, its outline's +x vertex along
/// TCP x.
#[derive(Debug, Clone)]
pub struct ToolGeometry {
    /// Peg radius (m).
    pub peg_radius: f64,
    /// Peg length from the tip back into the gripper (m).
    pub peg_length: f64,
    /// Gripper body half extents (m).
    pub gripper_half_extents: [f64; 3],
    /// Gripper body centre on the TCP z axis (m, negative: behind the tip).
    pub gripper_centre_z: f64,
    /// The held object instead of the peg: shape and thickness (m).
    pub held: Option<(CutoutShape, f64)>,
    tip: SharedShape,
    body: SharedShape,
}

impl Default for ToolGeometry {
    /// The committed tool: 15 mm peg, 70 mm long; 80 x 50 x 60 mm gripper body from the flange.
    fn default() -> Self {
        Self::build(0.0075, 0.07, [0.04, 0.025, 0.03], -0.08)
    }
}

fn prism(poly: &[[f64; 2]], z0: f64, z1: f64) -> Option<SharedShape> {
    let pts: Vec<Vector> = poly
        .iter()
        .flat_map(|p| [Vector::new(p[0], p[1], z0), Vector::new(p[0], p[1], z1)])
        .collect();
    SharedShape::convex_hull(&pts)
}

impl ToolGeometry {
    /// A tool with the given peg and gripper body (metres, TCP frame); the sizes must be
    /// finite and positive, the body's centre finite.
    pub fn new(
        peg_radius: f64,
        peg_length: f64,
        gripper_half_extents: [f64; 3],
        gripper_centre_z: f64,
    ) -> Result<Self, SceneError> {
        // a negative peg radius or length panicked in parry's `Cylinder::new`, a peg radius or
        // gripper side of 1e155 (its squares overflowing) in parry's EPA
        let max = crate::model::MAX_VISUAL_SIZE_M;
        let sizes = [peg_radius, peg_length]
            .into_iter()
            .chain(gripper_half_extents);
        if !(sizes
            .into_iter()
            .all(|v| v.is_finite() && v > 0.0 && v <= max)
            && gripper_centre_z.is_finite())
        {
            return Err(SceneError::Invalid {
                plate: "tool".into(),
                reason: format!(
                    "peg and gripper sizes must be positive and at most {max} m, the gripper's \
                     centre finite"
                ),
            });
        }
        Ok(Self::build(
            peg_radius,
            peg_length,
            gripper_half_extents,
            gripper_centre_z,
        ))
    }

    fn build(
        peg_radius: f64,
        peg_length: f64,
        gripper_half_extents: [f64; 3],
        gripper_centre_z: f64,
    ) -> Self {
        let [hx, hy, hz] = gripper_half_extents;
        Self {
            peg_radius,
            peg_length,
            gripper_half_extents,
            gripper_centre_z,
            held: None,
            tip: SharedShape::cylinder(peg_length / 2.0, peg_radius),
            body: SharedShape::cuboid(hx, hy, hz),
        }
    }

    /// The default gripper holding a flat object of `shape` and `thickness` (m) instead of the
    /// peg (the paper's objects: triangle circumradius 50 mm, circle r = 40 mm, star
    /// circumradius 70 mm, square side 40 mm).
    pub fn holding(shape: CutoutShape, thickness: f64) -> Result<Self, SceneError> {
        let bad = |r: &str| SceneError::Invalid {
            plate: "held object".into(),
            reason: r.into(),
        };
        let r = shape.radius();
        if !(r.is_finite() && r > 0.0 && r < 0.5 && thickness.is_finite() && thickness > 0.0) {
            return Err(bad(
                "size and thickness must be finite, positive and below 0.5 m",
            ));
        }
        if let CutoutShape::Star {
            outer_radius,
            inner_radius,
        } = shape
            && !(inner_radius > 0.0 && inner_radius < outer_radius)
        {
            return Err(bad("star inner radius must be in (0, outer radius)"));
        }
        let outline = shape.outline();
        let (z0, z1) = (-thickness, 0.0);
        let tip = match shape {
            CutoutShape::Star { .. } => {
                // convex split: the inner pentagon plus one triangle per point
                let inner: Vec<[f64; 2]> = outline.iter().skip(1).step_by(2).copied().collect();
                let mut parts = vec![(
                    Pose::identity(),
                    prism(&inner, z0, z1).ok_or_else(|| bad("degenerate"))?,
                )];
                for k in 0..5 {
                    let tri = [
                        outline[2 * k],
                        outline[(2 * k + 1) % 10],
                        outline[(2 * k + 9) % 10],
                    ];
                    parts.push((
                        Pose::identity(),
                        prism(&tri, z0, z1).ok_or_else(|| bad("degenerate"))?,
                    ));
                }
                SharedShape::compound(parts)
            }
            _ => prism(&outline, z0, z1).ok_or_else(|| bad("degenerate"))?,
        };
        Ok(Self {
            held: Some((shape, thickness)),
            tip,
            ..Self::default()
        })
    }

    /// How far from the TCP the tool reaches (m): the radius of a sphere about the TCP that
    /// holds every part (a turn of the tool by `a` rad about an axis through the TCP moves
    /// none of its points further than `a` times this).
    pub fn reach(&self) -> f64 {
        self.parts(&Isometry3::identity())
            .iter()
            .map(|(_, pose, shape)| {
                let s = shape.compute_bounding_sphere(pose);
                Vector3::new(s.center.x, s.center.y, s.center.z).norm() + s.radius
            })
            .fold(0.0, f64::max)
    }

    /// Pose of each part's shape given the TCP pose (parry's cylinder axis is y).
    pub(crate) fn parts(&self, tcp: &Isometry3<f64>) -> [(ToolPart, Pose, &SharedShape); 2] {
        let body_local = Isometry3::translation(0.0, 0.0, self.gripper_centre_z);
        let tip = match self.held {
            Some(_) => (ToolPart::Object, to_pose(tcp), &self.tip),
            None => {
                let peg_local = Isometry3::from_parts(
                    Translation3::new(0.0, 0.0, -self.peg_length / 2.0),
                    UnitQuaternion::from_axis_angle(
                        &Vector3::x_axis(),
                        std::f64::consts::FRAC_PI_2,
                    ),
                );
                (ToolPart::Peg, to_pose(&(tcp * peg_local)), &self.tip)
            }
        };
        [
            tip,
            (ToolPart::Gripper, to_pose(&(tcp * body_local)), &self.body),
        ]
    }
}

pub(crate) fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.coords; // (x, y, z, w)
    Pose::from_parts(
        Vector::new(t.x, t.y, t.z),
        parry3d_f64::math::Rotation::from_xyzw(q.x, q.y, q.z, q.w),
    )
}

fn arr(v: Vector) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// Clip a convex polygon by the half-plane `n · p <= c`.
fn clip(poly: &[[f64; 2]], n: [f64; 2], c: f64) -> Vec<[f64; 2]> {
    let side = |p: &[f64; 2]| n[0] * p[0] + n[1] * p[1] - c;
    let mut out = Vec::with_capacity(poly.len() + 1);
    for i in 0..poly.len() {
        let a = poly[i];
        let b = poly[(i + 1) % poly.len()];
        let (sa, sb) = (side(&a), side(&b));
        if sa <= 0.0 {
            out.push(a);
        }
        if (sa < 0.0 && sb > 0.0) || (sa > 0.0 && sb < 0.0) {
            let t = sa / (sa - sb);
            out.push([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]);
        }
    }
    out
}

fn area(poly: &[[f64; 2]]) -> f64 {
    let mut s = 0.0;
    for i in 0..poly.len() {
        let a = poly[i];
        let b = poly[(i + 1) % poly.len()];
        s += a[0] * b[1] - b[0] * a[1];
    }
    s / 2.0
}

/// Errors building a plate from data.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneError {
    /// The plate or a feature is malformed.
    #[error("invalid plate `{plate}`: {reason}")]
    Invalid {
        /// Plate name.
        plate: String,
        /// What is wrong.
        reason: String,
    },
}

impl Plate {
    /// Build a plate: outer size `[x, y, thickness]` (m), pose of its frame in the base frame,
    /// cut-outs and drawn tracks (plate frame). Cells of cut-outs must lie inside the plate and
    /// must not overlap; each cut-out must fit its cell.
    pub fn new(
        name: &str,
        pose: Isometry3<f64>,
        size: [f64; 3],
        cutouts: Vec<Cutout>,
        tracks: Vec<Track>,
    ) -> Result<Self, SceneError> {
        let bad = |r: String| {
            Err(SceneError::Invalid {
                plate: name.to_owned(),
                reason: r,
            })
        };
        // bounded as a link's visual is: a plate of 3e155 m, its squares overflowing, panicked
        // in parry's EPA once a followed tool came down on it
        let max = crate::model::MAX_VISUAL_SIZE_M;
        if !size.iter().all(|v| v.is_finite() && *v > 0.0 && *v <= max) {
            return bad(format!("size must be positive and at most {max} m"));
        }
        if cutouts.len() > MAX_CUTOUTS {
            return bad(format!("{} cut-outs, at most {MAX_CUTOUTS}", cutouts.len()));
        }
        // a NaN in the pose took the plate out of every collision query without a word
        let t = pose.translation.vector;
        let q = pose.rotation.coords;
        if !(t.iter().chain(q.iter()).all(|v| v.is_finite()) && t.norm() <= max) {
            return bad(format!("pose must be finite, within {max} m"));
        }
        let [sx, sy, th] = size;
        let (hx, hy) = (sx / 2.0, sy / 2.0);
        for (i, c) in cutouts.iter().enumerate() {
            let [cx, cy] = c.centre;
            let h = c.cell_half;
            // (a NaN size passed the fit test below, which compares with it)
            let sizes_ok = match c.shape {
                CutoutShape::Star {
                    outer_radius,
                    inner_radius,
                } => inner_radius > 0.0 && inner_radius < outer_radius,
                _ => true,
            } && c.shape.radius().is_finite()
                && c.shape.radius() > 0.0;
            if !(cx.is_finite() && cy.is_finite() && h.is_finite() && h > 0.0 && sizes_ok) {
                return bad(format!("cut-out `{}`: non-finite geometry", c.name));
            }
            if cx - h < -hx || cx + h > hx || cy - h < -hy || cy + h > hy {
                return bad(format!("cut-out `{}`: cell leaves the plate", c.name));
            }
            if c.shape.radius() >= h {
                return bad(format!("cut-out `{}`: shape does not fit its cell", c.name));
            }
            for d in &cutouts[..i] {
                let s = h + d.cell_half;
                if (cx - d.centre[0]).abs() < s && (cy - d.centre[1]).abs() < s {
                    return bad(format!("cut-outs `{}` and `{}` overlap", d.name, c.name));
                }
            }
        }
        let mut pieces: Vec<(Pose, SharedShape)> = Vec::new();
        let extrude = |poly: &[[f64; 2]]| -> Option<SharedShape> {
            let pts: Vec<Vector> = poly
                .iter()
                .flat_map(|p| [Vector::new(p[0], p[1], 0.0), Vector::new(p[0], p[1], -th)])
                .collect();
            SharedShape::convex_hull(&pts)
        };
        // cells: one convex piece per cut-out edge
        for c in &cutouts {
            let [cx, cy] = c.centre;
            let h = c.cell_half;
            let cell = [[-h, -h], [h, -h], [h, h], [-h, h]];
            let outline = c.shape.outline();
            for i in 0..outline.len() {
                let a = outline[i];
                let b = outline[(i + 1) % outline.len()];
                // wedge: left of ray to a, right of ray to b (counter-clockwise outline)
                let mut p = clip(&cell, [a[1], -a[0]], 0.0);
                p = clip(&p, [-b[1], b[0]], 0.0);
                // outside the edge a->b: right side of the edge
                let e = [b[0] - a[0], b[1] - a[1]];
                let n = [e[1], -e[0]];
                p = clip(&p, [-n[0], -n[1]], -(n[0] * a[0] + n[1] * a[1]));
                if p.len() < 3 || area(&p).abs() < 1e-12 {
                    continue;
                }
                let moved: Vec<[f64; 2]> = p.iter().map(|q| [q[0] + cx, q[1] + cy]).collect();
                match extrude(&moved) {
                    Some(s) => pieces.push((Pose::identity(), s)),
                    None => return bad(format!("cut-out `{}`: degenerate piece", c.name)),
                }
            }
        }
        // the rest: grid of cuboids between all cell boundaries
        let mut xs = vec![-hx, hx];
        let mut ys = vec![-hy, hy];
        for c in &cutouts {
            xs.extend([c.centre[0] - c.cell_half, c.centre[0] + c.cell_half]);
            ys.extend([c.centre[1] - c.cell_half, c.centre[1] + c.cell_half]);
        }
        for v in [&mut xs, &mut ys] {
            v.sort_by(f64::total_cmp);
            v.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
        }
        for wx in xs.windows(2) {
            for wy in ys.windows(2) {
                let (mx, my) = ((wx[0] + wx[1]) / 2.0, (wy[0] + wy[1]) / 2.0);
                let inside_cell = cutouts.iter().any(|c| {
                    (mx - c.centre[0]).abs() < c.cell_half && (my - c.centre[1]).abs() < c.cell_half
                });
                if inside_cell {
                    continue;
                }
                pieces.push((
                    Pose::translation(mx, my, -th / 2.0),
                    SharedShape::cuboid((wx[1] - wx[0]) / 2.0, (wy[1] - wy[0]) / 2.0, th / 2.0),
                ));
            }
        }
        // parry's `Compound::new` panics on no shapes: a plate narrower than the 1 nm the grid
        // merges its edges at (size [1e-10, 0.5, 0.01]), or one its cut-outs' cells cover whole
        // with no wedge of area left, had none
        if pieces.is_empty() {
            return bad(
                "no solid piece: the plate is too small, or its cut-outs take all of it".into(),
            );
        }
        let count = pieces.len();
        Ok(Self {
            name: name.to_owned(),
            pose,
            size,
            cutouts,
            tracks,
            shape: SharedShape::compound(pieces),
            pieces: count,
        })
    }

    /// Plate name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Pose of the plate frame (centre of the top surface) in the base frame.
    pub fn pose(&self) -> &Isometry3<f64> {
        &self.pose
    }

    /// The plate's collision shape (plate frame: holes and cut-outs open).
    pub(crate) fn shape(&self) -> &SharedShape {
        &self.shape
    }

    /// Outer size `[x, y, thickness]` (m).
    pub fn size(&self) -> [f64; 3] {
        self.size
    }

    /// Holes and cut-outs.
    pub fn cutouts(&self) -> &[Cutout] {
        &self.cutouts
    }

    /// Trajectory bands.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// Number of convex pieces in the collision model.
    pub fn collision_pieces(&self) -> usize {
        self.pieces
    }

    /// A plate-frame point (m) in the base frame; `z` is height above the top surface.
    pub fn to_base(&self, p: [f64; 2], z: f64) -> [f64; 3] {
        let v = self.pose * Point3::new(p[0], p[1], z);
        [v.x, v.y, v.z]
    }

    /// Centre of a cut-out by name, on the top surface, in the base frame (m).
    pub fn cutout_centre(&self, name: &str) -> Option<[f64; 3]> {
        self.cutouts
            .iter()
            .find(|c| c.name == name)
            .map(|c| self.to_base(c.centre, 0.0))
    }

    /// A track's centre line in the base frame, `z` above the top surface (m).
    pub fn track_in_base(&self, name: &str, z: f64) -> Option<Vec<[f64; 3]>> {
        let t = self.tracks.iter().find(|t| t.name == name)?;
        Some(t.centre_line.iter().map(|p| self.to_base(*p, z)).collect())
    }

    /// Geometry for a renderer, in the base frame (m).
    pub fn drawing(&self) -> PlateDrawing {
        let [sx, sy, th] = self.size;
        let (hx, hy) = (sx / 2.0, sy / 2.0);
        let outline = [[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]
            .iter()
            .map(|p| self.to_base(*p, 0.0))
            .collect();
        PlateDrawing {
            name: self.name.clone(),
            pose: WirePose::from(&self.pose),
            size: [sx, sy, th],
            outline,
            cutouts: self
                .cutouts
                .iter()
                .map(|c| CutoutDrawing {
                    name: c.name.clone(),
                    group: c.group.clone(),
                    centre: self.to_base(c.centre, 0.0),
                    radius: match c.shape {
                        CutoutShape::Round { diameter } => Some(diameter / 2.0),
                        _ => None,
                    },
                    outline: c
                        .shape
                        .outline()
                        .iter()
                        .map(|p| self.to_base([p[0] + c.centre[0], p[1] + c.centre[1]], 0.0))
                        .collect(),
                })
                .collect(),
            tracks: self
                .tracks
                .iter()
                .map(|t| TrackDrawing {
                    name: t.name.clone(),
                    width: t.width,
                    closed: t.closed,
                    centre_line: t
                        .centre_line
                        .iter()
                        .map(|p| self.to_base(*p, 0.0))
                        .collect(),
                })
                .collect(),
        }
    }

    /// How far the tool at `tcp` (base frame) must rise along the plate's normal for none of
    /// its parts to come within `standoff` of the plate: the tool, held as at `tcp`, let down
    /// from above the plate's top along the normal until it first comes that close (into a
    /// hole it fits, onto the surface or a hole's rim where it does not); 0 when it gets down
    /// to `tcp` first, as beside the plate or above it.
    pub fn lift_clear(&self, tool: &ToolGeometry, tcp: &Isometry3<f64>, standoff: f64) -> f64 {
        let below = self.reach_below_top(tool, tcp);
        if below < -standoff {
            return 0.0;
        }
        let up = self.up();
        let rise = below + standoff + 1e-3;
        let start = Translation3::from(up * rise) * tcp;
        tool.parts(&start)
            .iter()
            .filter_map(|(_, pose, shape)| self.cast(pose, shape, -up, rise, standoff))
            .map(|toi| rise - toi)
            .fold(0.0, f64::max)
    }

    /// Whether the tool, held as at `from`, moved in a straight line to `to`'s position stays
    /// out of the plate (a shape cast along the way; both ends are taken to be clear of it).
    pub fn path_clear(
        &self,
        tool: &ToolGeometry,
        from: &Isometry3<f64>,
        to: &Isometry3<f64>,
    ) -> bool {
        // the way lies above the top's plane where both ends do
        if self.reach_below_top(tool, from) < 0.0 && self.reach_below_top(tool, to) < 0.0 {
            return true;
        }
        let d = to.translation.vector - from.translation.vector;
        tool.parts(from)
            .iter()
            .all(|(_, pose, shape)| self.cast(pose, shape, d, 1.0, 0.0).is_none())
    }

    /// The plate's normal (base frame), out of its top.
    fn up(&self) -> Vector3<f64> {
        self.pose.rotation * Vector3::z()
    }

    /// How far below the plane of the plate's top the tool at `tcp` reaches, by its parts'
    /// bounding spheres (negative when it stays above it; the plate lies wholly below that
    /// plane, so a tool above it cannot touch the plate).
    fn reach_below_top(&self, tool: &ToolGeometry, tcp: &Isometry3<f64>) -> f64 {
        let up = self.up();
        let top = self.pose.translation.vector.dot(&up);
        tool.parts(tcp)
            .iter()
            .map(|(_, pose, shape)| {
                let s = shape.compute_bounding_sphere(pose);
                top - (Vector3::new(s.center.x, s.center.y, s.center.z).dot(&up) - s.radius)
            })
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// The time (in units of `velocity`) at which a tool part at `pose` moving at `velocity`
    /// first comes within `distance` of the plate, up to `max_time`; `None` if it does not.
    fn cast(
        &self,
        pose: &Pose,
        shape: &SharedShape,
        velocity: Vector3<f64>,
        max_time: f64,
        distance: f64,
    ) -> Option<f64> {
        let options = ShapeCastOptions {
            max_time_of_impact: max_time,
            target_distance: distance,
            stop_at_penetration: true,
            compute_impact_geometry_on_penetration: false,
        };
        query::cast_shapes(
            &to_pose(&self.pose),
            Vector::ZERO,
            &*self.shape.0,
            pose,
            Vector::new(velocity.x, velocity.y, velocity.z),
            &*shape.0,
            options,
        )
        .ok()
        .flatten()
        .map(|hit| hit.time_of_impact)
    }

    /// The tool's part nearest to this plate at `tcp` (base frame) if one comes within
    /// `within` (m) of it: its signed distance (negative: how deep it is in) and the part.
    pub fn gap(
        &self,
        tool: &ToolGeometry,
        tcp: &Isometry3<f64>,
        within: f64,
    ) -> Option<(f64, ToolPart)> {
        // (above the plane of the top by more than `within`, the tool is that far from it)
        if self.reach_below_top(tool, tcp) < -within {
            return None;
        }
        let plate_pose = to_pose(&self.pose);
        tool.parts(tcp)
            .into_iter()
            .filter_map(|(part, pose, shape)| {
                query::contact(&plate_pose, &*self.shape.0, &pose, &*shape.0, within)
                    .ok()
                    .flatten()
                    .map(|c| (c.dist, part))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
    }

    /// How far below the plane of the plate's top the tool at `tcp` (base frame) reaches
    /// (m, by its parts' bounding boxes in the plate's frame; negative: it stays above it).
    pub fn depth_below_top(&self, tool: &ToolGeometry, tcp: &Isometry3<f64>) -> f64 {
        let local = self.pose.inverse() * tcp;
        tool.parts(&local)
            .iter()
            .map(|(_, pose, shape)| -shape.compute_aabb(pose).mins.z)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// Contacts of the tool (TCP pose, base frame) with this plate.
    pub fn contacts(&self, tool: &ToolGeometry, tcp: &Isometry3<f64>, out: &mut Vec<Contact>) {
        let plate_pose = to_pose(&self.pose);
        for (part, pose, shape) in tool.parts(tcp) {
            if let Ok(Some(c)) = query::contact(&plate_pose, &*self.shape.0, &pose, &*shape.0, 0.0)
            {
                out.push(Contact {
                    object: self.name.clone(),
                    part,
                    point: arr(c.point1),
                    normal: arr(c.normal1),
                    depth: (-c.dist).max(0.0),
                });
            }
        }
    }
}

/// Renderer geometry of a plate, base frame, metres.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlateDrawing {
    /// Plate name.
    pub name: String,
    /// Pose of the plate frame (centre of the top surface).
    pub pose: WirePose,
    /// Outer size `[x, y, thickness]`.
    pub size: [f64; 3],
    /// Top-surface outline (closed, 4 corners).
    pub outline: Vec<[f64; 3]>,
    /// Holes and cut-outs.
    pub cutouts: Vec<CutoutDrawing>,
    /// Trajectory bands.
    pub tracks: Vec<TrackDrawing>,
}

/// Renderer geometry of a cut-out.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CutoutDrawing {
    /// Name.
    pub name: String,
    /// Group label (colour frame).
    pub group: String,
    /// Centre on the top surface.
    pub centre: [f64; 3],
    /// Radius for round holes.
    pub radius: Option<f64>,
    /// Closed outline on the top surface.
    pub outline: Vec<[f64; 3]>,
}

/// Renderer geometry of a trajectory band.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackDrawing {
    /// Name.
    pub name: String,
    /// Band width.
    pub width: f64,
    /// Whether the centre line is closed.
    pub closed: bool,
    /// Centre line on the top surface.
    pub centre_line: Vec<[f64; 3]>,
}

/// The set of plates around the arm.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    plates: Vec<Plate>,
}

/// Where the paper plates are placed: plate frame origin in the base frame (m).
pub const PLATE_ORIGIN: [f64; 3] = [0.45, 0.0, 0.05];

/// Peg diameter of the paper's peg-in-hole task (m).
pub const PEG_DIAMETER: f64 = 0.015;

fn plate_pose() -> Isometry3<f64> {
    Isometry3::translation(PLATE_ORIGIN[0], PLATE_ORIGIN[1], PLATE_ORIGIN[2])
}

impl Scene {
    /// No obstacles.
    pub fn empty() -> Self {
        Self::default()
    }

    /// A scene of the given plates.
    pub fn new(plates: Vec<Plate>) -> Self {
        Self { plates }
    }

    /// The paper's plate for experiments 1 and 2: semicircle (r = 100 mm) and 140 x 110 mm square
    /// trajectories, 20 mm wide, and 16 round holes of 20/19/18/17 mm.
    pub fn trajectory_plate() -> Self {
        let mut cutouts = Vec::new();
        let groups = [
            (0.020, "red"),
            (0.019, "yellow"),
            (0.018, "green"),
            (0.017, "purple"),
        ];
        for i in 0..16 {
            let (d, g) = groups[i / 4];
            cutouts.push(Cutout {
                name: format!("hole_{}mm_{}", (d * 1e3f64).round(), i % 4 + 1),
                group: g.to_owned(),
                shape: CutoutShape::Round { diameter: d },
                centre: [-0.115, 0.21 - 0.028 * i as f64],
                cell_half: 0.013,
            });
        }
        let semi: Vec<[f64; 2]> = (0..=90)
            .map(|i| {
                let a = -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * i as f64 / 90.0;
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
        let tracks = vec![
            Track {
                name: "semicircle".into(),
                width: 0.02,
                centre_line: semi,
                closed: false,
            },
            Track {
                name: "square".into(),
                width: 0.02,
                centre_line: square,
                closed: true,
            },
        ];
        let plate = Plate::new(
            "trajectory_plate",
            plate_pose(),
            [0.30, 0.50, 0.01],
            cutouts,
            tracks,
        );
        // The layout is constant data checked by a unit test.
        Self {
            plates: plate.into_iter().collect(),
        }
    }

    /// The paper's plate for experiment 3: triangle (circumradius 50 mm), circle (r = 40 mm),
    /// star (circumradius 70 mm) and square (side 40 mm) cut-outs, each 1 mm larger than its
    /// object, in a 210 x 450 mm plate.
    pub fn shapes_plate() -> Self {
        let c = 0.001;
        let cut = |name: &str, shape, y: f64, h: f64| Cutout {
            name: name.to_owned(),
            group: "shapes".to_owned(),
            shape,
            centre: [0.0, y],
            cell_half: h,
        };
        let cutouts = vec![
            cut(
                "triangle",
                CutoutShape::Triangle {
                    circumradius: 0.05 + c,
                },
                0.165,
                0.054,
            ),
            cut(
                "circle",
                CutoutShape::Round {
                    diameter: 2.0 * (0.04 + c),
                },
                0.065,
                0.044,
            ),
            cut(
                "star",
                CutoutShape::Star {
                    outer_radius: 0.07 + c,
                    inner_radius: 0.382 * (0.07 + c),
                },
                -0.07,
                0.074,
            ),
            cut(
                "square",
                CutoutShape::Square {
                    side: 0.04 + 2.0 * c,
                },
                -0.185,
                0.032,
            ),
        ];
        let plate = Plate::new(
            "shapes_plate",
            plate_pose(),
            [0.21, 0.45, 0.01],
            cutouts,
            Vec::new(),
        );
        Self {
            plates: plate.into_iter().collect(),
        }
    }

    /// The plates.
    pub fn plates(&self) -> &[Plate] {
        &self.plates
    }

    /// A plate by name.
    pub fn plate(&self, name: &str) -> Option<&Plate> {
        self.plates.iter().find(|p| p.name == name)
    }

    /// Renderer geometry of every plate.
    pub fn drawings(&self) -> Vec<PlateDrawing> {
        self.plates.iter().map(Plate::drawing).collect()
    }

    /// `tcp` raised off every plate it would bring the tool within `standoff` of, along
    /// that plate's normal ([`Plate::lift_clear`]); `tcp` itself where it brings it near none.
    pub fn rest_on_plates(
        &self,
        tool: &ToolGeometry,
        tcp: &Isometry3<f64>,
        standoff: f64,
    ) -> Isometry3<f64> {
        let mut pose = *tcp;
        // (twice: lifted off one plate, the tool could come down on another above it)
        for _ in 0..2 {
            for p in &self.plates {
                let lift = p.lift_clear(tool, &pose, standoff);
                if lift > 0.0 {
                    pose = Translation3::from(p.up() * lift) * pose;
                }
            }
        }
        pose
    }

    /// Where the tool must pass on its way from `from` to `to` (both clear of the plates) when
    /// the straight line between them cuts into a plate (out of a hole onto its rim, off the
    /// surface into a hole, across a hole's wall): straight up along that plate's normal first
    /// when `to` lies higher, else across first at `from`'s height and then down; `None` where
    /// the straight line is clear.
    pub fn detour(
        &self,
        tool: &ToolGeometry,
        from: &Isometry3<f64>,
        to: &Isometry3<f64>,
    ) -> Option<Isometry3<f64>> {
        let p = self.plates.iter().find(|p| !p.path_clear(tool, from, to))?;
        let up = p.up();
        let rise = (to.translation.vector - from.translation.vector).dot(&up);
        Some(if rise > 0.0 {
            Translation3::from(up * rise) * from
        } else {
            Translation3::from(-up * rise) * to
        })
    }

    /// The tool's part nearest to a plate at `tcp` (base frame) if one comes within `within`
    /// (m) of one ([`Plate::gap`]): its signed distance (negative: how deep it is in), the
    /// part and the plate's name.
    pub fn gap(
        &self,
        tool: &ToolGeometry,
        tcp: &Isometry3<f64>,
        within: f64,
    ) -> Option<(f64, ToolPart, &str)> {
        self.plates
            .iter()
            .filter_map(|p| {
                p.gap(tool, tcp, within)
                    .map(|(d, part)| (d, part, p.name()))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
    }

    /// `tcp` raised along the normal of every plate whose top the tool there does not stand
    /// `clearance` (m) above the plane of, to where it does ([`Plate::depth_below_top`]): out
    /// of a hole, up from beside a plate, clear to move on over it. `None` where the tool
    /// stands that high above every plate already.
    pub fn rise_clear(
        &self,
        tool: &ToolGeometry,
        tcp: &Isometry3<f64>,
        clearance: f64,
    ) -> Option<Isometry3<f64>> {
        let mut pose = *tcp;
        let mut raised = false;
        // (twice: raised off one plate, the tool could come below another's top)
        for _ in 0..2 {
            for p in &self.plates {
                let lift = p.depth_below_top(tool, &pose) + clearance;
                if lift > 1e-9 {
                    pose = Translation3::from(p.up() * lift) * pose;
                    raised = true;
                }
            }
        }
        raised.then_some(pose)
    }

    /// All contacts of the tool at `tcp` (base frame) with the scene.
    pub fn contacts(&self, tool: &ToolGeometry, tcp: &Isometry3<f64>) -> Vec<Contact> {
        let mut out = Vec::new();
        for p in &self.plates {
            p.contacts(tool, tcp, &mut out);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn down_at(p: [f64; 3]) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI),
        )
    }

    #[test]
    fn paper_plates_build() {
        let a = Scene::trajectory_plate();
        assert_eq!(a.plates().len(), 1);
        assert_eq!(a.plates()[0].cutouts().len(), 16);
        let b = Scene::shapes_plate();
        assert_eq!(b.plates().len(), 1);
        assert_eq!(b.plates()[0].cutouts().len(), 4);
        let d = a.drawings();
        assert_eq!(d[0].tracks.len(), 2);
        assert_eq!(d[0].cutouts[0].outline.len(), CIRCLE_SEGMENTS);
    }

    #[test]
    fn gap_is_the_signed_distance_of_the_nearest_part() {
        let s = Scene::trajectory_plate();
        let tool = ToolGeometry::default();
        let top = PLATE_ORIGIN[2];
        let at = |z: f64| s.gap(&tool, &down_at([0.5, -0.2, top + z]), 0.02);
        let (d, part, plate) = at(0.002).unwrap();
        assert!(
            (d - 0.002).abs() < 1e-6 && part == ToolPart::Peg,
            "{d} {part}"
        );
        assert_eq!(plate, "trajectory_plate");
        assert!((at(-0.003).unwrap().0 + 0.003).abs() < 1e-6);
        assert!(at(0.03).is_none());
        assert!(tool.reach() > 0.1 && tool.reach() < 0.2, "{}", tool.reach());
    }

    #[test]
    fn rise_clear_lifts_the_tool_to_above_the_plates_top() {
        let s = Scene::trajectory_plate();
        let tool = ToolGeometry::default();
        let top = PLATE_ORIGIN[2];
        let hole = s.plates()[0].cutout_centre("hole_20mm_1").unwrap();
        let r = s
            .rise_clear(&tool, &down_at([hole[0], hole[1], top - 0.02]), 0.01)
            .unwrap();
        assert!((r.translation.z - (top + 0.01)).abs() < 1e-6, "{r}");
        assert!((r.translation.x - hole[0]).abs() < 1e-12);
        assert!(
            s.rise_clear(&tool, &down_at([0.45, 0.0, top + 0.02]), 0.01)
                .is_none()
        );
    }

    #[test]
    fn peg_above_plate_no_contact_pushed_in_contact() {
        let s = Scene::trajectory_plate();
        let tool = ToolGeometry::default();
        let top = PLATE_ORIGIN[2];
        assert!(
            s.contacts(&tool, &down_at([0.45, 0.0, top + 0.002]))
                .is_empty()
        );
        let c = s.contacts(&tool, &down_at([0.45, 0.0, top - 0.003]));
        assert_eq!(c.len(), 1, "{c:?}");
        assert_eq!(c[0].part, ToolPart::Peg);
        assert!((c[0].depth - 0.003).abs() < 1e-6, "{}", c[0].depth);
        assert!(c[0].normal[2] > 0.99);
    }

    #[test]
    fn peg_goes_through_every_hole_but_not_off_centre() {
        let s = Scene::trajectory_plate();
        let tool = ToolGeometry::default();
        let plate = &s.plates()[0];
        for c in plate.cutouts() {
            let [x, y, z] = plate.cutout_centre(&c.name).unwrap();
            // peg tip 20 mm below the top surface: through the 10 mm plate
            assert!(
                s.contacts(&tool, &down_at([x, y, z - 0.02])).is_empty(),
                "{}",
                c.name
            );
            // 1.75 mm off centre: the 17 and 18 mm holes touch the peg, the 19 and 20 mm do not
            let hit = !s
                .contacts(&tool, &down_at([x + 0.00175, y, z - 0.02]))
                .is_empty();
            let d = match c.shape {
                CutoutShape::Round { diameter } => diameter,
                _ => unreachable!(),
            };
            assert_eq!(hit, d / 2.0 - PEG_DIAMETER / 2.0 < 0.00175, "{}", c.name);
        }
    }

    #[test]
    fn shapes_plate_holes_are_open() {
        let s = Scene::shapes_plate();
        let tool = ToolGeometry::default();
        for name in ["triangle", "circle", "star", "square"] {
            let [x, y, z] = s.plates()[0].cutout_centre(name).unwrap();
            assert!(
                s.contacts(&tool, &down_at([x, y, z - 0.02])).is_empty(),
                "{name}"
            );
        }
        // the solid part between circle and star
        let [x, y, z] = s.plates()[0].to_base([0.09, 0.0], 0.0);
        assert!(!s.contacts(&tool, &down_at([x, y, z - 0.002])).is_empty());
    }

    #[test]
    fn held_objects_fit_their_cut_outs_only_when_aligned() {
        let s = Scene::shapes_plate();
        let plate = &s.plates()[0];
        let objects = [
            (
                "triangle",
                CutoutShape::Triangle { circumradius: 0.05 },
                0.5,
            ),
            ("circle", CutoutShape::Round { diameter: 0.08 }, f64::NAN),
            (
                "star",
                CutoutShape::Star {
                    outer_radius: 0.07,
                    inner_radius: 0.382 * 0.07,
                },
                0.3,
            ),
            ("square", CutoutShape::Square { side: 0.04 }, 0.4),
        ];
        for (name, shape, off) in objects {
            let tool = ToolGeometry::holding(shape, 0.008).unwrap();
            let [x, y, z] = plate.cutout_centre(name).unwrap();
            // tool down (TCP x along base -x), turned half a turn: outlines line up with the plate
            let at = |yaw: f64| {
                Isometry3::from_parts(
                    Translation3::new(x, y, z - 0.005),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI + yaw)
                        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI),
                )
            };
            assert!(
                s.contacts(&tool, &at(0.0)).is_empty(),
                "{name} aligned: {:?}",
                s.contacts(&tool, &at(0.0))
            );
            if off.is_finite() {
                let c = s.contacts(&tool, &at(off));
                assert!(
                    c.iter().any(|c| c.part == ToolPart::Object),
                    "{name} turned {off} rad"
                );
            }
        }
        // the triangle (circumradius 50 mm) does not go through the circle's 41 mm hole
        let tool = ToolGeometry::holding(objects[0].1, 0.008).unwrap();
        let [x, y, z] = plate.cutout_centre("circle").unwrap();
        let down = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI);
        let pose = Isometry3::from_parts(Translation3::new(x, y, z - 0.005), down);
        assert!(
            s.contacts(&tool, &pose)
                .iter()
                .any(|c| c.part == ToolPart::Object)
        );
        assert!(ToolGeometry::holding(CutoutShape::Square { side: f64::NAN }, 0.01).is_err());
    }

    #[test]
    fn overlapping_cells_rejected() {
        let c = |n: &str, y| Cutout {
            name: n.into(),
            group: "g".into(),
            shape: CutoutShape::Round { diameter: 0.01 },
            centre: [0.0, y],
            cell_half: 0.01,
        };
        let r = Plate::new(
            "p",
            Isometry3::identity(),
            [0.1, 0.1, 0.01],
            vec![c("a", 0.0), c("b", 0.015)],
            vec![],
        );
        assert!(r.is_err());
        let r = Plate::new(
            "p",
            Isometry3::identity(),
            [0.1, 0.1, 0.01],
            vec![c("a", 0.045)],
            vec![],
        );
        assert!(r.is_err());
    }

    #[test]
    fn a_plate_with_a_nan_pose_or_cut_out_size_is_refused() {
        // each was accepted and the plate dropped out of the collision queries
        let hole = |shape| Cutout {
            name: "h".into(),
            group: "g".into(),
            shape,
            centre: [0.0, 0.0],
            cell_half: 0.02,
        };
        let mut nan_pose = Isometry3::identity();
        nan_pose.translation.vector.x = f64::NAN;
        let mut nan_turn = Isometry3::identity();
        nan_turn.rotation = nalgebra::UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(
            f64::NAN,
            0.0,
            0.0,
            0.0,
        ));
        for (pose, cutouts) in [
            (nan_pose, vec![]),
            (nan_turn, vec![]),
            (
                Isometry3::identity(),
                vec![hole(CutoutShape::Round { diameter: f64::NAN })],
            ),
            (
                Isometry3::identity(),
                vec![hole(CutoutShape::Star {
                    outer_radius: 0.01,
                    inner_radius: f64::NAN,
                })],
            ),
            (
                Isometry3::identity(),
                vec![hole(CutoutShape::Square { side: -0.01 })],
            ),
        ] {
            let r = Plate::new("p", pose, [0.3, 0.2, 0.01], cutouts, vec![]);
            assert!(r.is_err(), "{pose:?} accepted");
        }
        let ok = Plate::new(
            "p",
            Isometry3::identity(),
            [0.3, 0.2, 0.01],
            vec![hole(CutoutShape::Round { diameter: 0.02 })],
            vec![],
        );
        assert!(ok.is_ok(), "{ok:?}");
    }

    #[test]
    fn a_plate_with_nothing_solid_left_is_refused() {
        // each panicked in parry's `Compound::new` ("A compound shape must contain at least one
        // shape"): the grid merged the edges of a plate narrower than 1 nm, and the cut-out's
        // cell covers the 2 um plate with every wedge around the hole under the area floor
        let hole = Cutout {
            name: "h".into(),
            group: "g".into(),
            shape: CutoutShape::Round { diameter: 1.9e-6 },
            centre: [0.0, 0.0],
            cell_half: 1e-6,
        };
        for (size, cutouts) in [
            ([1e-10, 0.5, 0.01], vec![]),
            ([0.5, 1e-10, 0.01], vec![]),
            ([2e-6, 2e-6, 0.01], vec![hole]),
        ] {
            let r = Plate::new("p", Isometry3::identity(), size, cutouts, vec![]);
            assert_eq!(
                r.map(|p| p.collision_pieces()).unwrap_err(),
                SceneError::Invalid {
                    plate: "p".into(),
                    reason:
                        "no solid piece: the plate is too small, or its cut-outs take all of it"
                            .into()
                },
                "{size:?}"
            );
        }
        // small but solid is still a plate
        let p = Plate::new(
            "p",
            Isometry3::identity(),
            [1e-6, 1e-6, 1e-6],
            vec![],
            vec![],
        );
        assert_eq!(p.map(|p| p.collision_pieces()), Ok(1));
    }

    #[test]
    fn a_plate_too_large_for_the_collision_queries_is_refused() {
        use crate::{ArmModel, Command, Pose, SimArm, SimParams};
        for (size, accepted) in [
            ([3e155, 3e155, 0.01], false),
            ([0.3, 0.5, 1e200], false),
            ([1e6, 1e6, 0.01], true),
        ] {
            let plate = Plate::new(
                "p",
                Isometry3::translation(0.45, 0.0, 0.05),
                size,
                vec![],
                vec![],
            );
            let Ok(plate) = plate else {
                assert!(!accepted, "{size:?}: {plate:?}");
                assert_eq!(
                    plate.unwrap_err(),
                    SceneError::Invalid {
                        plate: "p".into(),
                        reason: "size must be positive and at most 1000000 m".into()
                    }
                );
                continue;
            };
            // was accepted: 3e155 m across, the tool followed down onto it panicked in parry's
            // EPA (an unwrap on None in epa3.rs)
            let mut arm = SimArm::new(
                ArmModel::farhand_arm(),
                Scene::new(vec![plate]),
                SimParams::default(),
            )
            .unwrap();
            arm.command(Command::Follow).unwrap();
            for k in 0..100 {
                let z = 0.08 - f64::from(k) * 0.001;
                let _ = arm.push_target(&Pose::new([0.45, 0.0, z], [1.0, 0.0, 0.0, 0.0]));
                arm.step(0.01).unwrap();
            }
            assert!(accepted, "{size:?} accepted");
        }
    }

    #[test]
    fn a_tool_of_sizes_that_are_not_positive_and_bounded_is_refused() {
        // a negative peg radius or length panicked in parry's `Cylinder::new`
        // (`half_height.is_sign_positive() && radius.is_sign_positive()`)
        let ok = ToolGeometry::new(0.0075, 0.07, [0.04, 0.025, 0.03], -0.08);
        assert_eq!(ok.map(|t| t.peg_radius), Ok(0.0075));
        for (r, l, h, z) in [
            (-0.0075, 0.07, [0.04, 0.025, 0.03], -0.08),
            (0.0075, -0.07, [0.04, 0.025, 0.03], -0.08),
            (f64::NAN, 0.07, [0.04, 0.025, 0.03], -0.08),
            (0.0075, 0.07, [0.04, -0.025, 0.03], -0.08),
            (0.0075, 0.07, [0.04, 0.025, 0.03], f64::INFINITY),
            (1e155, 0.07, [0.04, 0.025, 0.03], -0.08),
            (0.0075, 0.07, [1e200, 0.025, 0.03], -0.08),
        ] {
            match ToolGeometry::new(r, l, h, z) {
                // a peg radius or gripper side of 1e155 was taken, and SimArm::new panicked in
                // parry's EPA when it first checked the tool
                Ok(tool) => {
                    let p = crate::SimParams {
                        tool,
                        ..crate::SimParams::default()
                    };
                    let arm = crate::SimArm::new(crate::ArmModel::farhand_arm(), Scene::empty(), p);
                    panic!(
                        "{r} {l} {h:?} {z} accepted (the arm built: {})",
                        arm.is_ok()
                    );
                }
                Err(e) => assert!(
                    matches!(&e, SceneError::Invalid { plate, .. } if plate == "tool"),
                    "{r} {l} {h:?} {z}: {e}"
                ),
            }
        }
    }
}
