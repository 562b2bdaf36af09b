//! Hand features of the gesture paper (eq 23-35) from the 25 WebXR hand joints.
//!
//! # Joint layouts
//!
//! The input is one `XRHand` frame: 25 joints in the WebXR order, metres, any world frame.
//! The paper works on the Leap Motion's 21 points: point 0 is the palm centre and points 1-20 are
//! the finger joints (four per finger, the thumb's metacarpal given zero length), numbered like
//! MediaPipe's 21 landmarks (where point 0 is the wrist instead). The mapping used here:
//!
//! ```text
//!  paper / Leap (21)            WebXR XRHand (25)
//!  0  palm centre          <-   midpoint of 10 middle-finger-metacarpal and 11 middle-finger-phalanx-proximal
//!                               (the OpenXR palm joint: centre of the middle metacarpal)
//!  1  thumb CMC            <-    1 thumb-metacarpal
//!  2  thumb MCP            <-    2 thumb-phalanx-proximal
//!  3  thumb IP             <-    3 thumb-phalanx-distal
//!  4  thumb tip            <-    4 thumb-tip
//!  5  6  7  8  index       <-    6  7  8  9  index-finger  phalanx-proximal, -intermediate, -distal, -tip
//!  9 10 11 12  middle      <-   11 12 13 14  middle-finger ...
//! 13 14 15 16  ring        <-   16 17 18 19  ring-finger ...
//! 17 18 19 20  pinky       <-   21 22 23 24  pinky-finger ...
//!  (unused)                      0 wrist, 5 10 15 20 finger metacarpals (bases of the metacarpal bones)
//! ```
//!
//! A WebXR joint sits at the proximal end of the bone it names, so `index-finger-phalanx-proximal`
//! is the knuckle (MCP), which is Leap/MediaPipe point 5.
//!
//! # Palm frame
//!
//! Origin at the palm centre, y towards the root of the middle finger (point 9), eq 23.
//! [`FrameConvention::Paper`] takes the paper's x and z (eq 24-25): x horizontal in the sensor
//! frame, which makes the features depend on the hand's roll and is undefined when
//! `y9 == y0`. [`FrameConvention::Palm`] (the default) keeps the same origin and y but takes x along
//! the knuckle line (pinky knuckle to index knuckle, made orthogonal to y) and z = the palm normal,
//! so the features do not change when the whole hand turns, and a left hand gives the coordinates
//! of the mirrored right hand. Both frames are orthonormal, so eq 28-30 reduce to dot products
//! with the unit axes.
//!
//! # Features (one frame)
//!
//! ```text
//! coordinate        60  points 1-20 in the palm frame (eq 26-30), metres
//! length             5  fingertip (4, 8, 12, 16, 20) to palm centre (eq 31), metres
//! angle              5  angle at s between s->j and s->i (eq 32-34), radians; pi = straight finger
//!                       (i, s, j) = (4,3,2) thumb, (7,6,5), (11,10,9), (15,14,13), (19,18,17)
//! angular velocity   5  (alpha_t - alpha_{t-dt}) / dt (eq 35), rad/s; 0 without a previous frame
//! ```

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// One WebXR hand frame: 25 joint positions in the `XRHand` order, metres.
pub type Joints = [[f32; 3]; 25];

/// The 21 points of the paper's layout (point 0 = palm centre).
pub type HandPoints = [[f32; 3]; 21];

/// Indices of the WebXR `XRHand` joints.
pub mod joint {
    /// `wrist`.
    pub const WRIST: usize = 0;
    /// `thumb-metacarpal`.
    pub const THUMB_METACARPAL: usize = 1;
    /// `thumb-phalanx-proximal`.
    pub const THUMB_PHALANX_PROXIMAL: usize = 2;
    /// `thumb-phalanx-distal`.
    pub const THUMB_PHALANX_DISTAL: usize = 3;
    /// `thumb-tip`.
    pub const THUMB_TIP: usize = 4;
    /// `index-finger-metacarpal`; the other fingers follow with a stride of 5
    /// (metacarpal, phalanx-proximal, phalanx-intermediate, phalanx-distal, tip).
    pub const INDEX_METACARPAL: usize = 5;
    /// `middle-finger-metacarpal`.
    pub const MIDDLE_METACARPAL: usize = 10;
    /// `middle-finger-phalanx-proximal` (the middle knuckle).
    pub const MIDDLE_PHALANX_PROXIMAL: usize = 11;
    /// `ring-finger-metacarpal`.
    pub const RING_METACARPAL: usize = 15;
    /// `pinky-finger-metacarpal`.
    pub const PINKY_METACARPAL: usize = 20;
    /// Number of joints.
    pub const COUNT: usize = 25;
}

/// WebXR joint index of each paper point 1-20 (`PAPER_FROM_WEBXR[k]` is paper point `k + 1`).
pub const PAPER_FROM_WEBXR: [usize; 20] = [
    1, 2, 3, 4, // thumb
    6, 7, 8, 9, // index
    11, 12, 13, 14, // middle
    16, 17, 18, 19, // ring
    21, 22, 23, 24, // pinky
];

/// Fingertip points of the paper layout (eq 31).
pub const FINGERTIPS: [usize; 5] = [4, 8, 12, 16, 20];

/// `(i, s, j)` of the angle feature (eq 32-34), thumb first.
pub const ANGLE_TRIPLES: [(usize, usize, usize); 5] = [
    (4, 3, 2),
    (7, 6, 5),
    (11, 10, 9),
    (15, 14, 13),
    (19, 18, 17),
];

/// Which hand a frame belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Handedness {
    /// Left hand (mirrored into the right-hand convention by [`FrameConvention::Palm`]).
    Left,
    /// Right hand.
    #[default]
    Right,
}

/// How the palm frame's x and z axes are chosen (the origin and y are always eq 23).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum FrameConvention {
    /// x along the knuckle line, z the palm normal (orientation invariant).
    #[default]
    Palm,
    /// The paper's eq 24-25 (x horizontal in the sensor frame).
    Paper,
}

/// Errors of feature extraction.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FeatureError {
    /// A coordinate was NaN or infinite.
    #[error("joint {joint} has a non-finite coordinate")]
    NonFinite {
        /// The offending joint (input index).
        joint: usize,
    },
    /// The palm frame cannot be built (coincident or collinear joints).
    #[error("degenerate palm frame: {0}")]
    DegeneratePalm(&'static str),
    /// The time step between frames must be positive and finite.
    #[error("time step {0} s must be positive and finite")]
    BadTimeStep(f32),
    /// A feature vector request with no feature selected.
    #[error("the feature set is empty")]
    EmptyFeatureSet,
}

/// A selection of the four feature kinds (the paper's Figs 10-11 compare them and their
/// combinations).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct FeatureSet {
    /// Palm-frame coordinates of points 1-20.
    pub coordinates: bool,
    /// Fingertip-to-palm lengths.
    pub lengths: bool,
    /// Proximal-intermediate joint angles.
    pub angles: bool,
    /// Angular velocities of those angles.
    pub angular_velocities: bool,
}

impl FeatureSet {
    /// Coordinate + length + angle: the paper's best combination (99.31 %).
    pub const COORD_LENGTH_ANGLE: FeatureSet = FeatureSet {
        coordinates: true,
        lengths: true,
        angles: true,
        angular_velocities: false,
    };

    /// All four kinds.
    pub const ALL: FeatureSet = FeatureSet {
        coordinates: true,
        lengths: true,
        angles: true,
        angular_velocities: true,
    };

    /// Builds a set from a 4-bit mask (bit 0 coordinates, 1 lengths, 2 angles, 3 angular velocities).
    pub fn from_mask(mask: u8) -> FeatureSet {
        FeatureSet {
            coordinates: mask & 1 != 0,
            lengths: mask & 2 != 0,
            angles: mask & 4 != 0,
            angular_velocities: mask & 8 != 0,
        }
    }

    /// The 15 non-empty sets: the four single kinds first, then pairs, triples and all four.
    pub fn all_combinations() -> Vec<FeatureSet> {
        let mut sets: Vec<FeatureSet> = (1u8..16).map(FeatureSet::from_mask).collect();
        sets.sort_by_key(|s| (s.count(), s.mask()));
        sets
    }

    /// The 4-bit mask of [`FeatureSet::from_mask`].
    pub fn mask(&self) -> u8 {
        u8::from(self.coordinates)
            | u8::from(self.lengths) << 1
            | u8::from(self.angles) << 2
            | u8::from(self.angular_velocities) << 3
    }

    /// Number of kinds selected.
    pub fn count(&self) -> u32 {
        self.mask().count_ones()
    }

    /// True when nothing is selected.
    pub fn is_empty(&self) -> bool {
        self.mask() == 0
    }

    /// Length of one frame's feature vector.
    pub fn dim(&self) -> usize {
        60 * usize::from(self.coordinates)
            + 5 * usize::from(self.lengths)
            + 5 * usize::from(self.angles)
            + 5 * usize::from(self.angular_velocities)
    }

    /// A name like `coordinate+length+angle`.
    pub fn name(&self) -> String {
        let mut parts = Vec::new();
        if self.coordinates {
            parts.push("coordinate");
        }
        if self.lengths {
            parts.push("length");
        }
        if self.angles {
            parts.push("angle");
        }
        if self.angular_velocities {
            parts.push("angular_velocity");
        }
        parts.join("+")
    }

    /// Parses [`FeatureSet::name`]'s format (`+`-separated; `all` for the four kinds).
    pub fn parse(text: &str) -> Option<FeatureSet> {
        if text.trim() == "all" {
            return Some(FeatureSet::ALL);
        }
        let mut set = FeatureSet::from_mask(0);
        for part in text.split('+') {
            match part.trim() {
                "coordinate" | "coordinates" => set.coordinates = true,
                "length" | "lengths" => set.lengths = true,
                "angle" | "angles" => set.angles = true,
                "angular_velocity" | "angular_velocities" => set.angular_velocities = true,
                _ => return None,
            }
        }
        (!set.is_empty()).then_some(set)
    }
}

/// The per-frame quantities from which every feature vector is assembled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FrameFeatures {
    /// Points 1-20 in the palm frame, metres.
    pub coordinates: [[f32; 3]; 20],
    /// Fingertip-to-palm lengths (thumb first), metres.
    pub lengths: [f32; 5],
    /// Joint angles (thumb first), radians.
    pub angles: [f32; 5],
}

pub(crate) fn sub<const N: usize>(a: &[f32; N], b: &[f32; N]) -> [f32; N] {
    std::array::from_fn(|k| a[k] - b[k])
}

pub(crate) fn dot<const N: usize>(a: &[f32; N], b: &[f32; N]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

pub(crate) fn norm<const N: usize>(a: &[f32; N]) -> f32 {
    dot(a, a).sqrt()
}

fn cross(a: &[f32; 3], b: &[f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn unit(a: [f32; 3], what: &'static str) -> Result<[f32; 3], FeatureError> {
    let n = norm(&a);
    if n < 1e-7 || !n.is_finite() {
        return Err(FeatureError::DegeneratePalm(what));
    }
    Ok(a.map(|x| x / n))
}

/// Angle at `s` between `s -> i` and `s -> j` (eq 32-34), radians in `[0, pi]`; `pi` when a
/// segment has zero length (a straight, unobserved joint).
pub(crate) fn angle_at<const N: usize>(i: &[f32; N], s: &[f32; N], j: &[f32; N]) -> f32 {
    let a1 = sub(i, s);
    let a2 = sub(j, s);
    let n = norm(&a1) * norm(&a2);
    if n < 1e-12 {
        return std::f32::consts::PI;
    }
    (dot(&a1, &a2) / n).clamp(-1.0, 1.0).acos()
}

/// The palm centre of a WebXR frame (midpoint of the middle finger's metacarpal bone).
pub fn palm_centre(joints: &Joints) -> [f32; 3] {
    let a = joints[joint::MIDDLE_METACARPAL];
    let b = joints[joint::MIDDLE_PHALANX_PROXIMAL];
    std::array::from_fn(|k| 0.5 * (a[k] + b[k]))
}

/// Maps a WebXR frame onto the paper's 21 points, still in the world frame.
pub fn paper_points_world(joints: &Joints) -> HandPoints {
    let mut points = [[0.0; 3]; 21];
    points[0] = palm_centre(joints);
    for (k, &w) in PAPER_FROM_WEBXR.iter().enumerate() {
        points[k + 1] = joints[w];
    }
    points
}

/// The unit axes `(x, y, z)` of the palm frame for world-frame paper points.
pub fn palm_axes(
    points: &HandPoints,
    handedness: Handedness,
    convention: FrameConvention,
) -> Result<[[f32; 3]; 3], FeatureError> {
    let p0 = points[0];
    let p9 = points[9];
    let ay = sub(&p9, &p0); // eq 23
    let y = unit(ay, "palm centre and middle knuckle coincide")?;
    match convention {
        FrameConvention::Paper => {
            let dy = p9[1] - p0[1];
            if dy.abs() < 1e-7 {
                return Err(FeatureError::DegeneratePalm(
                    "eq 24 needs y9 != y0 (hand lies along the sensor's x axis)",
                ));
            }
            let ax = [1.0, (p0[0] - p9[0]) / dy, 0.0]; // eq 24
            let den = (p9[0] - p0[0]).powi(2) + dy.powi(2);
            let az = [
                (p9[0] - p0[0]) * (p0[2] - p9[2]) / den,
                dy * (p0[2] - p9[2]) / den,
                1.0,
            ]; // eq 25
            Ok([unit(ax, "eq 24 axis")?, y, unit(az, "eq 25 axis")?])
        }
        FrameConvention::Palm => {
            let knuckles = sub(&points[5], &points[17]);
            let along = dot(&knuckles, &y);
            let xo: [f32; 3] = std::array::from_fn(|k| knuckles[k] - along * y[k]);
            let x = unit(xo, "knuckle line parallel to the middle finger")?;
            let n = cross(&x, &y);
            let z = match handedness {
                Handedness::Right => n,
                Handedness::Left => n.map(|v| -v),
            };
            Ok([x, y, z])
        }
    }
}

/// The paper's 21 points in the palm frame (point 0 at the origin), eq 26-30.
pub fn palm_frame_points(
    joints: &Joints,
    handedness: Handedness,
    convention: FrameConvention,
) -> Result<HandPoints, FeatureError> {
    for (k, j) in joints.iter().enumerate() {
        if j.iter().any(|v| !v.is_finite()) {
            return Err(FeatureError::NonFinite { joint: k });
        }
    }
    let world = paper_points_world(joints);
    let axes = palm_axes(&world, handedness, convention)?;
    let origin = world[0];
    Ok(world.map(|p| {
        let a = sub(&p, &origin); // eq 27
        [dot(&a, &axes[0]), dot(&a, &axes[1]), dot(&a, &axes[2])] // eq 28-30
    }))
}

/// Fingertip lengths and joint angles of palm-frame (or any-frame) points.
pub(crate) fn lengths_and_angles<const N: usize>(points: &[[f32; N]; 21]) -> ([f32; 5], [f32; 5]) {
    let lengths = FINGERTIPS.map(|i| norm(&sub(&points[i], &points[0]))); // eq 31
    let angles = ANGLE_TRIPLES.map(|(i, s, j)| angle_at(&points[i], &points[s], &points[j]));
    (lengths, angles)
}

/// Everything per frame: coordinates, lengths and angles.
pub fn frame_features(
    joints: &Joints,
    handedness: Handedness,
    convention: FrameConvention,
) -> Result<FrameFeatures, FeatureError> {
    let points = palm_frame_points(joints, handedness, convention)?;
    let (lengths, angles) = lengths_and_angles(&points);
    let mut coordinates = [[0.0; 3]; 20];
    coordinates.copy_from_slice(&points[1..]);
    Ok(FrameFeatures {
        coordinates,
        lengths,
        angles,
    })
}

/// Angular velocities (eq 35) between two frames `dt` seconds apart.
pub fn angular_velocities(
    current: &FrameFeatures,
    previous: &FrameFeatures,
    dt: f32,
) -> Result<[f32; 5], FeatureError> {
    if !(dt.is_finite() && dt > 0.0) {
        return Err(FeatureError::BadTimeStep(dt));
    }
    Ok(std::array::from_fn(|k| {
        (current.angles[k] - previous.angles[k]) / dt
    }))
}

/// Appends the selected features of one frame to `out` (order: coordinates, lengths, angles,
/// angular velocities). `previous` is the frame before and the time between them; without it the
/// angular velocities are 0.
pub fn push_feature_vector(
    set: FeatureSet,
    current: &FrameFeatures,
    previous: Option<(&FrameFeatures, f32)>,
    out: &mut Vec<f32>,
) -> Result<(), FeatureError> {
    if set.is_empty() {
        return Err(FeatureError::EmptyFeatureSet);
    }
    let omega = match previous {
        Some((prev, dt)) => angular_velocities(current, prev, dt)?,
        None => [0.0; 5],
    };
    if set.coordinates {
        out.extend(current.coordinates.iter().flatten());
    }
    if set.lengths {
        out.extend(current.lengths);
    }
    if set.angles {
        out.extend(current.angles);
    }
    if set.angular_velocities {
        out.extend(omega);
    }
    Ok(())
}

/// The selected features of one frame as a new vector of length `set.dim()`.
pub fn feature_vector(
    set: FeatureSet,
    current: &FrameFeatures,
    previous: Option<(&FrameFeatures, f32)>,
) -> Result<Vec<f32>, FeatureError> {
    let mut out = Vec::with_capacity(set.dim());
    push_feature_vector(set, current, previous, &mut out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Shape;
    use crate::synth::{HandModel, Pose, rigid_transform};

    fn open_hand() -> Joints {
        HandModel::reference().joints(&Pose::canonical(Shape::Paper))
    }

    #[test]
    fn palm_frame_puts_middle_knuckle_on_positive_y() {
        let pts =
            palm_frame_points(&open_hand(), Handedness::Right, FrameConvention::Palm).unwrap();
        assert!(norm(&pts[0]) < 1e-6);
        assert!(pts[9][0].abs() < 1e-5 && pts[9][2].abs() < 1e-5 && pts[9][1] > 0.02);
        // the index knuckle is on +x (thumb side)
        assert!(pts[5][0] > 0.0);
    }

    #[test]
    fn palm_features_do_not_change_under_rigid_motion() {
        let hand = open_hand();
        let moved = rigid_transform(&hand, [0.3, -1.1, 2.0], [0.4, 1.2, -0.3]);
        let a = frame_features(&hand, Handedness::Right, FrameConvention::Palm).unwrap();
        let b = frame_features(&moved, Handedness::Right, FrameConvention::Palm).unwrap();
        for (p, q) in a
            .coordinates
            .iter()
            .flatten()
            .zip(b.coordinates.iter().flatten())
        {
            assert!((p - q).abs() < 1e-4, "{p} vs {q}");
        }
        for k in 0..5 {
            assert!((a.angles[k] - b.angles[k]).abs() < 1e-3);
            assert!((a.lengths[k] - b.lengths[k]).abs() < 1e-4);
        }
    }

    #[test]
    fn paper_frame_is_orthonormal_and_matches_eq_24_25() {
        let hand = rigid_transform(&open_hand(), [0.0, 0.0, 0.0], [0.2, 0.1, 0.3]);
        let world = paper_points_world(&hand);
        let [x, y, z] = palm_axes(&world, Handedness::Right, FrameConvention::Paper).unwrap();
        for (a, b) in [(x, y), (y, z), (x, z)] {
            assert!(dot(&a, &b).abs() < 1e-5);
        }
        assert!(x[2].abs() < 1e-7, "eq 24's x axis is horizontal");
        assert!(z[2] > 0.0, "eq 25's z has a positive third component");
    }

    #[test]
    fn paper_frame_rejects_its_singular_case() {
        let mut pts = paper_points_world(&open_hand());
        pts[9] = [pts[0][0] + 0.05, pts[0][1], pts[0][2]];
        assert!(matches!(
            palm_axes(&pts, Handedness::Right, FrameConvention::Paper),
            Err(FeatureError::DegeneratePalm(_))
        ));
    }

    #[test]
    fn fist_has_shorter_lengths_and_smaller_angles_than_open_palm() {
        let model = HandModel::reference();
        let open = frame_features(&open_hand(), Handedness::Right, FrameConvention::Palm).unwrap();
        let fist = frame_features(
            &model.joints(&Pose::canonical(Shape::Rock)),
            Handedness::Right,
            FrameConvention::Palm,
        )
        .unwrap();
        for k in 1..5 {
            assert!(fist.lengths[k] < open.lengths[k] * 0.8);
            assert!(fist.angles[k] < open.angles[k] - 0.8);
        }
        assert!(open.angles[1] > 3.0, "a straight finger is near pi");
    }

    #[test]
    fn left_hand_gives_the_mirrored_right_hand() {
        let right = open_hand();
        let left = right.map(|[x, y, z]| [-x, y, z]);
        let a = frame_features(&right, Handedness::Right, FrameConvention::Palm).unwrap();
        let b = frame_features(&left, Handedness::Left, FrameConvention::Palm).unwrap();
        for (p, q) in a
            .coordinates
            .iter()
            .flatten()
            .zip(b.coordinates.iter().flatten())
        {
            assert!((p - q).abs() < 1e-5);
        }
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        let mut hand = open_hand();
        hand[7][1] = f32::NAN;
        assert_eq!(
            frame_features(&hand, Handedness::Right, FrameConvention::Palm),
            Err(FeatureError::NonFinite { joint: 7 })
        );
        let zero = [[0.0; 3]; 25];
        assert!(frame_features(&zero, Handedness::Right, FrameConvention::Palm).is_err());
        let f = frame_features(&open_hand(), Handedness::Right, FrameConvention::Palm).unwrap();
        assert!(feature_vector(FeatureSet::ALL, &f, Some((&f, 0.0))).is_err());
        assert!(feature_vector(FeatureSet::from_mask(0), &f, None).is_err());
    }

    #[test]
    fn feature_sets_have_paper_dimensions_and_names() {
        let sets = FeatureSet::all_combinations();
        assert_eq!(sets.len(), 15);
        assert_eq!(sets[0].name(), "coordinate");
        assert_eq!(FeatureSet::ALL.dim(), 75);
        assert_eq!(FeatureSet::COORD_LENGTH_ANGLE.dim(), 70);
        for s in sets {
            assert_eq!(FeatureSet::parse(&s.name()), Some(s));
        }
        assert_eq!(FeatureSet::parse("all"), Some(FeatureSet::ALL));
        assert_eq!(FeatureSet::parse("colour"), None);
        let f = frame_features(&open_hand(), Handedness::Right, FrameConvention::Palm).unwrap();
        let mut g = f;
        g.angles[2] -= 0.5;
        let v = feature_vector(FeatureSet::from_mask(8), &g, Some((&f, 0.05))).unwrap();
        assert_eq!(v.len(), 5);
        assert!((v[2] + 10.0).abs() < 1e-3);
    }
}
