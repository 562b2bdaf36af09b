//! Hand input: WebXR joints, the desktop's synthetic hand and replayed recordings, all
//! turned into [`HandFrame`]s; local pinch/point detection for UI feedback only.
//!
//! ```text
//!   XRHand joint poses (25 x [px py pz qx qy qz qw r]) --from_xr_joints--+
//!   mouse/keys palm on a plane --synthetic_hand--------------------------+--> HandFrame --> RateGate --> HAND
//!   recorded file (JSON lines / CSV) --Replay::sample(t)-----------------+
//! ```
//!
//! The palm is not one of the 25 WebXR joints: its position is the midpoint of the wrist and
//! the middle finger's proximal phalanx, its orientation the middle metacarpal's.

use farhand_protocol::message::{HAND_JOINTS, Hand, HandFrame, Pose};

/// Floats per joint in the page's joint array: position, quaternion, radius.
pub const JOINT_STRIDE: usize = 8;
/// Index of the wrist.
pub const WRIST: usize = 0;
/// Index of the thumb tip.
pub const THUMB_TIP: usize = 4;
/// Index of the middle metacarpal.
pub const MIDDLE_METACARPAL: usize = 10;
/// Index of the index fingertip.
pub const INDEX_TIP: usize = 9;
/// Index of the middle finger's proximal phalanx.
pub const MIDDLE_PROXIMAL: usize = 11;
/// Thumb-index distance below which the hand pinches.
pub const PINCH_M: f32 = 0.025;
/// Longest replay file, in lines.
pub const MAX_REPLAY_LINES: usize = 200_000;

/// Why hand data was not usable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HandError {
    /// The joint array has the wrong length.
    #[error("joint array of {0} floats, expected {n}", n = HAND_JOINTS * JOINT_STRIDE)]
    BadLength(usize),
    /// A value is NaN or infinite.
    #[error("non-finite joint data")]
    NonFinite,
    /// A replay line could not be read.
    #[error("replay line {line}: {what}")]
    Replay {
        /// 1-based line number.
        line: usize,
        /// What was wrong.
        what: String,
    },
    /// A replay has no samples or too many lines.
    #[error("replay: {0}")]
    ReplaySize(String),
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn len(a: [f32; 3]) -> f32 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

/// Builds a hand frame from the page's joint array (`25 × JOINT_STRIDE` floats, WebXR order).
pub fn from_xr_joints(hand: Hand, time_us: u64, data: &[f32]) -> Result<HandFrame, HandError> {
    if data.len() != HAND_JOINTS * JOINT_STRIDE {
        return Err(HandError::BadLength(data.len()));
    }
    if data.iter().any(|v| !v.is_finite()) {
        return Err(HandError::NonFinite);
    }
    let mut joints = Box::new([[0.0f32; 3]; HAND_JOINTS]);
    for (i, j) in joints.iter_mut().enumerate() {
        j.copy_from_slice(&data[i * JOINT_STRIDE..i * JOINT_STRIDE + 3]);
    }
    let w = joints[WRIST];
    let m = joints[MIDDLE_PROXIMAL];
    let q0 = MIDDLE_METACARPAL * JOINT_STRIDE + 3;
    let mut orientation = [0.0; 4];
    orientation.copy_from_slice(&data[q0..q0 + 4]);
    Ok(HandFrame {
        hand,
        time_us,
        confidence: 1.0,
        palm: Pose {
            position: [
                (w[0] + m[0]) / 2.0,
                (w[1] + m[1]) / 2.0,
                (w[2] + m[2]) / 2.0,
            ],
            orientation: farhand_protocol::normalize_quat(orientation),
        }
        .normalized(),
        joints: Some(joints),
    })
}

/// Local hand-shape cue, for UI feedback.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Cue {
    /// Thumb and index tips touch.
    Pinch,
    /// Index extended, the other fingers curled.
    Point,
    /// Anything else.
    Open,
}

/// Detects pinch and point from the 25 joints.
pub fn cue(joints: &[[f32; 3]; HAND_JOINTS]) -> Cue {
    if len(sub(joints[THUMB_TIP], joints[INDEX_TIP])) < PINCH_M {
        return Cue::Pinch;
    }
    let w = joints[WRIST];
    let reach = |tip: usize| len(sub(joints[tip], w));
    let index = reach(INDEX_TIP);
    let others = [14, 19, 24].map(reach);
    if others.iter().all(|o| *o < 0.7 * index) {
        Cue::Point
    } else {
        Cue::Open
    }
}

/// Sends at most one frame per hand per interval.
#[derive(Debug, Clone)]
pub struct RateGate {
    interval_us: u64,
    last: [Option<u64>; 2],
}

impl RateGate {
    /// A gate letting through `hz` frames per second per hand (at least 1).
    pub fn new(hz: f32) -> Self {
        let hz = if hz.is_finite() {
            hz.clamp(1.0, 1000.0)
        } else {
            60.0
        };
        RateGate {
            interval_us: (1e6 / hz) as u64,
            last: [None; 2],
        }
    }

    /// Whether a frame of `hand` at `now_us` goes out. A small tolerance keeps a 60 Hz
    /// display from dropping every other frame of a 60 Hz gate.
    pub fn admit(&mut self, hand: Hand, now_us: u64) -> bool {
        self.admit_scaled(hand, now_us, 1)
    }

    /// [`RateGate::admit`] with the interval stretched `factor` times (a paced stream).
    pub fn admit_scaled(&mut self, hand: Hand, now_us: u64, factor: u32) -> bool {
        let interval = self.interval_us * u64::from(factor.max(1));
        let slot = &mut self.last[usize::from(hand == Hand::Right)];
        let ok = slot.is_none_or(|t| now_us.saturating_sub(t) + interval / 8 >= interval);
        if ok {
            *slot = Some(now_us);
        }
        ok
    }
}

/// Joint offsets of a relaxed right hand, palm down, fingers towards -z, relative to the
/// palm centre (metres). Used for the desktop hand.
fn canonical_offsets(pinch: bool) -> [[f32; 3]; HAND_JOINTS] {
    let mut j = [[0.0f32; 3]; HAND_JOINTS];
    j[WRIST] = [0.0, 0.0, 0.05];
    // thumb
    let thumb_end = if pinch {
        [-0.015, -0.01, -0.085]
    } else {
        [-0.075, 0.0, -0.04]
    };
    for (k, i) in (1..=4).enumerate() {
        let t = (k as f32 + 1.0) / 4.0;
        j[i] = [
            -0.03 + (thumb_end[0] + 0.03) * t,
            thumb_end[1] * t,
            0.03 + (thumb_end[2] - 0.03) * t,
        ];
    }
    // fingers: x offsets index..pinky, lengths
    let xs = [-0.025f32, 0.0, 0.02, 0.038];
    let lens = [0.075f32, 0.085, 0.078, 0.062];
    for f in 0..4 {
        let base = 5 + f * 5;
        for k in 0..5 {
            let t = k as f32 / 4.0;
            let mut p = [xs[f], 0.0, 0.04 - (0.04 + lens[f]) * t];
            if pinch && f == 0 && k >= 3 {
                p = [
                    -0.012,
                    -0.012 * (k as f32 - 2.0),
                    -0.075 - 0.006 * (k as f32 - 3.0),
                ];
            }
            j[base + k] = p;
        }
    }
    j
}

/// A synthetic right hand for the desktop: palm at `palm` (client space), fingers towards
/// -z (away from the viewer), palm down; `pinch` closes thumb and index.
pub fn synthetic_hand(time_us: u64, palm: [f32; 3], pinch: bool) -> HandFrame {
    let off = canonical_offsets(pinch);
    let mut joints = Box::new([[0.0f32; 3]; HAND_JOINTS]);
    for (j, o) in joints.iter_mut().zip(off) {
        *j = [palm[0] + o[0], palm[1] + o[1], palm[2] + o[2]];
    }
    // Recompute the palm the same way as for XR data so both paths agree.
    let w = joints[WRIST];
    let m = joints[MIDDLE_PROXIMAL];
    HandFrame {
        hand: Hand::Right,
        time_us,
        confidence: 1.0,
        palm: Pose {
            position: [
                (w[0] + m[0]) / 2.0,
                (w[1] + m[1]) / 2.0,
                (w[2] + m[2]) / 2.0,
            ],
            orientation: [0.0, 0.0, 0.0, 1.0],
        },
        joints: Some(joints),
    }
}

/// A recorded hand trajectory.
///
/// Formats (one sample per line; `#` comments and blank lines skipped):
/// - JSON lines: the serde form of [`HandFrame`] (`{"hand":"right","time_us":..,"palm":..}`);
///   frames with `joints` replay the recorded hand shapes too (what the server's gesture
///   recognition and the finger-guessing game need);
/// - CSV: `time_s,x,y,z` (a header line is allowed), palm position in client space.
#[derive(Debug, Clone, PartialEq)]
pub struct Replay {
    samples: Vec<(u64, [f32; 3])>,
    /// Recorded joints per sample (JSON lines with joints only).
    joints: Vec<Option<Box<[[f32; 3]; HAND_JOINTS]>>>,
}

impl Replay {
    /// Parses a recording.
    pub fn parse(text: &str) -> Result<Self, HandError> {
        let mut samples = Vec::new();
        let mut joints = Vec::new();
        for (n, line) in text.lines().enumerate() {
            if n >= MAX_REPLAY_LINES {
                return Err(HandError::ReplaySize(format!(
                    "more than {MAX_REPLAY_LINES} lines"
                )));
            }
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let bad = |what: String| HandError::Replay { line: n + 1, what };
            if line.starts_with('{') {
                let f: HandFrame = serde_json::from_str(line).map_err(|e| bad(e.to_string()))?;
                if f.joints
                    .as_ref()
                    .is_some_and(|j| j.iter().flatten().any(|c| !c.is_finite()))
                {
                    return Err(HandError::NonFinite);
                }
                samples.push((f.time_us, f.palm.position));
                joints.push(f.joints);
                continue;
            }
            let cols: Vec<&str> = line.split(',').map(str::trim).collect();
            let nums: Result<Vec<f64>, _> = cols.iter().map(|c| c.parse::<f64>()).collect();
            match nums {
                Ok(v) if v.len() == 4 && v.iter().all(|x| x.is_finite()) && v[0] >= 0.0 => {
                    samples.push(((v[0] * 1e6) as u64, [v[1] as f32, v[2] as f32, v[3] as f32]));
                    joints.push(None);
                }
                Err(_) if samples.is_empty() && n == 0 => {} // header
                _ => return Err(bad(format!("expected time_s,x,y,z, got {line:?}"))),
            }
        }
        if samples.is_empty() {
            return Err(HandError::ReplaySize("no samples".into()));
        }
        if samples
            .iter()
            .any(|(_, p)| p.iter().any(|c| !c.is_finite()))
        {
            return Err(HandError::NonFinite);
        }
        let mut both: Vec<_> = samples.into_iter().zip(joints).collect();
        both.sort_by_key(|(s, _)| s.0);
        let t0 = both[0].0.0;
        let (mut samples, joints): (Vec<_>, Vec<_>) = both.into_iter().unzip();
        for s in &mut samples {
            s.0 -= t0;
        }
        Ok(Replay { samples, joints })
    }

    /// The hand at `t_us` from the start, stamped `time_us`: the recorded joints
    /// interpolated between their samples when the recording has them, else the synthetic
    /// hand at the interpolated palm.
    pub fn frame_at(&self, t_us: u64, time_us: u64) -> HandFrame {
        let palm = self.palm_at(t_us);
        let i = self.samples.partition_point(|s| s.0 <= t_us);
        let (a, b) = (i.saturating_sub(1), i.min(self.samples.len() - 1));
        let (Some(ja), Some(jb)) = (&self.joints[a], &self.joints[b]) else {
            return synthetic_hand(time_us, palm, false);
        };
        let (ta, tb) = (self.samples[a].0, self.samples[b].0);
        let f = if tb > ta {
            (t_us.clamp(ta, tb) - ta) as f32 / (tb - ta) as f32
        } else {
            0.0
        };
        let mut joints = Box::new([[0.0f32; 3]; HAND_JOINTS]);
        for (k, j) in joints.iter_mut().enumerate() {
            *j = std::array::from_fn(|c| ja[k][c] + (jb[k][c] - ja[k][c]) * f);
        }
        HandFrame {
            hand: Hand::Right,
            time_us,
            confidence: 1.0,
            palm: Pose {
                position: palm,
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
            joints: Some(joints),
        }
    }

    /// Length of the recording in microseconds.
    pub fn duration_us(&self) -> u64 {
        self.samples.last().map_or(0, |s| s.0)
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether there are no samples (never true for a parsed replay).
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Palm position at `t_us` from the start (linear interpolation, clamped at the ends).
    pub fn palm_at(&self, t_us: u64) -> [f32; 3] {
        let i = self.samples.partition_point(|s| s.0 <= t_us);
        if i == 0 {
            return self.samples[0].1;
        }
        if i == self.samples.len() {
            return self.samples[i - 1].1;
        }
        let (ta, a) = self.samples[i - 1];
        let (tb, b) = self.samples[i];
        let f = (t_us - ta) as f32 / (tb - ta).max(1) as f32;
        [
            a[0] + (b[0] - a[0]) * f,
            a[1] + (b[1] - a[1]) * f,
            a[2] + (b[2] - a[2]) * f,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn xr_array(offset: [f32; 3]) -> Vec<f32> {
        let h = synthetic_hand(0, offset, false);
        let mut v = Vec::new();
        for j in h.joints.unwrap().iter() {
            v.extend_from_slice(j);
            v.extend_from_slice(&[0.0, 0.0, 0.0, 1.0, 0.01]);
        }
        v
    }

    #[test]
    fn xr_joints_make_a_hand_frame_that_survives_the_wire() {
        let data = xr_array([0.1, 1.2, -0.4]);
        let f = from_xr_joints(Hand::Right, 1234, &data).unwrap();
        assert_eq!(f.hand, Hand::Right);
        let joints = f.joints.as_ref().unwrap();
        assert_eq!(joints[INDEX_TIP], [data[72], data[73], data[74]]);
        let palm = f.palm.position;
        assert!((palm[1] - 1.2).abs() < 1e-6);
        // encode/decode keeps joints within the 0.1 mm quantum
        let bytes =
            farhand_protocol::Frame::new(3, 0, farhand_protocol::Message::HandFrame(f.clone()))
                .to_bytes();
        assert_eq!(bytes.len(), 28 + 172);
        let back = farhand_protocol::Frame::decode(&bytes).unwrap();
        let farhand_protocol::Message::HandFrame(g) = back.message else {
            panic!()
        };
        for (a, b) in g.joints.unwrap().iter().zip(joints.iter()) {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn bad_joint_arrays_are_errors() {
        assert_eq!(
            from_xr_joints(Hand::Left, 0, &[0.0; 10]),
            Err(HandError::BadLength(10))
        );
        let mut d = xr_array([0.0; 3]);
        d[17] = f32::NAN;
        assert_eq!(from_xr_joints(Hand::Left, 0, &d), Err(HandError::NonFinite));
    }

    #[test]
    fn cues() {
        let open = synthetic_hand(0, [0.0; 3], false);
        assert_eq!(cue(open.joints.as_ref().unwrap()), Cue::Open);
        let pinch = synthetic_hand(0, [0.0; 3], true);
        assert_eq!(cue(pinch.joints.as_ref().unwrap()), Cue::Pinch);
        let mut point = *open.joints.unwrap();
        let w = point[WRIST];
        for tip in [14, 19, 24] {
            point[tip] = [w[0], w[1] - 0.02, w[2] - 0.05];
        }
        assert_eq!(cue(&point), Cue::Point);
    }

    #[test]
    fn rate_gate_down_samples_per_hand() {
        let mut g = RateGate::new(30.0);
        let mut n = 0;
        for i in 0..90u64 {
            // 90 Hz input for one second
            if g.admit(Hand::Right, i * 11_111) {
                n += 1;
            }
        }
        assert!((29..=31).contains(&n), "{n}");
        assert!(g.admit(Hand::Left, 0), "hands are gated separately");
        let mut g60 = RateGate::new(60.0);
        let passed = (0..60u64)
            .filter(|i| g60.admit(Hand::Right, i * 16_600))
            .count();
        assert_eq!(passed, 60, "a 60 Hz display passes a 60 Hz gate");
    }

    #[test]
    fn replay_csv_and_json_lines() {
        let csv = "time_s,x,y,z\n0.0,0,1,-0.5\n1.0,0.2,1,-0.5\n";
        let r = Replay::parse(csv).unwrap();
        assert_eq!(r.len(), 2);
        assert_eq!(r.duration_us(), 1_000_000);
        let p = r.palm_at(250_000);
        assert!((p[0] - 0.05).abs() < 1e-6);
        assert_eq!(r.palm_at(5_000_000), [0.2, 1.0, -0.5]);
        let f = synthetic_hand(10, [0.0, 1.0, -0.3], false);
        let mut g = f.clone();
        g.time_us = 20;
        g.palm.position = [0.1, 1.0, -0.3];
        let jl = format!(
            "# recorded\n{}\n{}\n",
            serde_json::to_string(&f).unwrap(),
            serde_json::to_string(&g).unwrap()
        );
        let r = Replay::parse(&jl).unwrap();
        assert_eq!(r.duration_us(), 10);
        assert!((r.palm_at(5)[0] - 0.05).abs() < 1e-6);
    }

    #[test]
    fn recorded_hand_shapes_replay_with_their_joints() {
        let open = synthetic_hand(0, [0.0, 1.0, -0.3], false);
        let mut fist = synthetic_hand(100_000, [0.0, 1.0, -0.3], true);
        // A shape no synthetic hand makes: the index tip far out.
        fist.joints.as_mut().unwrap()[INDEX_TIP] = [0.3, 1.0, -0.3];
        let jl = format!(
            "{}\n{}\n",
            serde_json::to_string(&open).unwrap(),
            serde_json::to_string(&fist).unwrap()
        );
        let r = Replay::parse(&jl).unwrap();
        let mid = r.frame_at(50_000, 7);
        assert_eq!(mid.time_us, 7);
        let a = open.joints.as_ref().unwrap()[INDEX_TIP];
        let got = mid.joints.as_ref().unwrap()[INDEX_TIP];
        for c in 0..3 {
            let want = (a[c] + [0.3, 1.0, -0.3][c]) / 2.0;
            assert!((got[c] - want).abs() < 1e-5, "{got:?}");
        }
        let end = r.frame_at(1_000_000, 8);
        assert_eq!(end.joints.unwrap()[INDEX_TIP], [0.3, 1.0, -0.3]);
        // Palm-only recordings still replay the synthetic hand.
        let csv = Replay::parse("0,0,1,-0.5\n1,0.2,1,-0.5\n").unwrap();
        let f = csv.frame_at(0, 1);
        assert_eq!(f.joints, synthetic_hand(1, [0.0, 1.0, -0.5], false).joints);
        // Joints that are not finite are refused.
        let mut bad = open.clone();
        bad.joints.as_mut().unwrap()[3][1] = f32::NAN;
        let line = serde_json::to_string(&bad).unwrap().replace("NaN", "null");
        assert!(Replay::parse(&line).is_err());
    }

    #[test]
    fn replay_errors() {
        assert!(matches!(Replay::parse(""), Err(HandError::ReplaySize(_))));
        assert!(matches!(
            Replay::parse("0,1,2,3\nnope\n"),
            Err(HandError::Replay { line: 2, .. })
        ));
        assert!(matches!(
            Replay::parse("0,1,2\n"),
            Err(HandError::Replay { line: 1, .. })
        ));
        assert!(Replay::parse("{\"hand\":1}").is_err());
    }
}
