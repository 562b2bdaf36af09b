//! The per-operator pipeline: hand frames in, motion targets out; transcripts in,
//! instructions out.
//!
//! ```text
//!   HandFrame (client space, metres, WebXR local-floor, y up)
//!     -> OperatorPipeline::on_hand
//!          [filter]                      -> filtered palm pose (client space)
//!          [gesture]                     -> optional GestureText
//!          Registration (client -> robot base, REP 103)
//!     -> MotionTarget (robot base frame) -> hub -> robot (while following)
//!
//!   SpeechText (final) + recent GestureText
//!     -> IntentStage::interpret -> Instruction + Feedback
//! ```
//!
//! Both stages are traits so the transports do not know which filters, recognizers or
//! parsers run: [`PassThrough`] relays the palm pose through the [`Registration`]; the
//! stages the server uses (perception filter, hand-shape LSTM, the `farhand_intent`
//! parser) are in [`crate::perceive`].
//!
//! Default registration (used until the client calibrates): the operator stands facing
//! the same way as the robot, with the robot working in front of them; client `-z`
//! (forward) is robot `+x`, client `+x` (right) is robot `-y`, client `+y` (up) is robot
//! `+z`, and the client point [`DEFAULT_CLIENT_ANCHOR`] (1.2 m high, 0.4 m in front of the
//! reference origin) maps to [`DEFAULT_ROBOT_ANCHOR`] in the robot base frame. Palm
//! rotations are expressed in the robot frame by the same rotation and applied on top of
//! the neutral tool orientation (the arm's home tool orientation).

use farhand_intent::slots::{Limits, Quantity};
use farhand_protocol::message::{
    CalibrationResult, CalibrationSample, Direction, GestureText, HandFrame, Instruction, MAX_PATH,
    MotionTarget, Op, Pose, SpeechText, Unit,
};
use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};

/// Client-space point (metres) the default registration maps to the robot anchor.
pub const DEFAULT_CLIENT_ANCHOR: [f64; 3] = [0.0, 1.2, -0.4];
/// Robot base-frame point (metres) the client anchor maps to by default.
pub const DEFAULT_ROBOT_ANCHOR: [f64; 3] = [0.42, 0.0, 0.25];
/// Most calibration points accepted.
pub const MAX_CALIBRATION_POINTS: usize = 32;

/// Largest RMS residual (metres) of a calibration that is applied. Touches that fit the
/// target's shape this badly are mistakes (a wrong corner, a moved target), and applying
/// them would send the arm somewhere the operator does not expect.
pub const MAX_CALIBRATION_RESIDUAL_M: f64 = 0.02;
/// Least spread (metres) of the touched points across their main line for a calibration to
/// be applied: the turn about that line is only as good as the touches' noise over it (the
/// client's target is 30 x 20 cm; nearly collinear touches fit with a tiny residual and a
/// rotation tens of degrees off).
pub const MIN_CALIBRATION_SPREAD_M: f64 = 0.03;
/// Largest angle (degrees) between the robot's up and the image of the client's up (WebXR's
/// +y, gravity-aligned like the robot base's +z) in an applied calibration. Touches of the
/// four corners of a flat target in mirrored order fit it as well as the right order (a
/// reflection of points in one plane is a rotation), with up turned to down: the hand lifted
/// would send the arm down.
pub const MAX_CALIBRATION_TILT_DEG: f64 = 30.0;

/// The angle between the robot's up and where `reg` sends the client's up, degrees.
fn up_tilt_deg(reg: &Registration) -> f64 {
    let up = reg.rotation * Vector3::y();
    up.z.clamp(-1.0, 1.0).acos().to_degrees()
}

/// Pinch distance (thumb tip to index tip) at or below which the gripper is closed, m.
pub const PINCH_CLOSED_M: f32 = 0.02;
/// Pinch distance at or above which the gripper is fully open, m.
pub const PINCH_OPEN_M: f32 = 0.08;

/// A rigid transform client space -> robot base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Registration {
    /// Rotation client -> robot.
    pub rotation: UnitQuaternion<f64>,
    /// Translation (metres, robot frame).
    pub translation: Vector3<f64>,
}

impl Default for Registration {
    fn default() -> Self {
        // Columns: images of client x, y, z in the robot frame.
        let m = Matrix3::new(0.0, 0.0, -1.0, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
        let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
        let translation =
            Vector3::from(DEFAULT_ROBOT_ANCHOR) - rotation * Vector3::from(DEFAULT_CLIENT_ANCHOR);
        Registration {
            rotation,
            translation,
        }
    }
}

impl Registration {
    /// Maps a client-space point.
    pub fn map_point(&self, p: [f32; 3]) -> [f64; 3] {
        let v = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let r = self.rotation * v + self.translation;
        [r.x, r.y, r.z]
    }

    /// Maps a client-space orientation `[x, y, z, w]` to a tool orientation.
    pub fn map_orientation(&self, q: [f32; 4]) -> [f64; 4] {
        let q = UnitQuaternion::from_quaternion(Quaternion::new(
            f64::from(q[3]),
            f64::from(q[0]),
            f64::from(q[1]),
            f64::from(q[2]),
        ));
        let in_robot = self.rotation * q * self.rotation.inverse();
        let r = in_robot * tool_neutral();
        [r.i, r.j, r.k, r.w]
    }

    /// Solves the rigid transform from correspondences (client point, robot point) by
    /// least squares (Kabsch/Umeyama, `farhand_perception::registration`). Needs three
    /// non-collinear points. Returns the transform, the RMS residual and the points' spread
    /// across their main line (`farhand_perception::registration::Registration::spread_m`),
    /// in metres.
    pub fn solve(pairs: &[([f64; 3], [f64; 3])]) -> Result<(Registration, f64, f64), String> {
        let src: Vec<Vector3<f64>> = pairs.iter().map(|(a, _)| Vector3::from(*a)).collect();
        let dst: Vec<Vector3<f64>> = pairs.iter().map(|(_, b)| Vector3::from(*b)).collect();
        let r = farhand_perception::registration::register_rigid(&src, &dst)
            .map_err(|e| e.to_string())?;
        Ok((
            Registration {
                rotation: r.transform.rotation,
                translation: r.transform.translation.vector,
            },
            r.rms_residual_m,
            r.spread_m,
        ))
    }
}

/// The neutral tool orientation: the FH-6 arm's tool orientation at its home pose.
pub fn tool_neutral() -> UnitQuaternion<f64> {
    static NEUTRAL: std::sync::OnceLock<UnitQuaternion<f64>> = std::sync::OnceLock::new();
    *NEUTRAL.get_or_init(|| {
        let model = farhand_robot::ArmModel::farhand_arm();
        model.fk(&farhand_robot::SimParams::default().home).rotation
    })
}

/// What the pipeline makes of one hand frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PipelineOutput {
    /// The filtered palm pose, client space.
    pub filtered: Option<Pose>,
    /// The target for the robot, base frame.
    pub target: Option<MotionTarget>,
    /// A recognised gesture to report to the operator and the intent stage.
    pub gesture: Option<GestureText>,
    /// The hand-shape model's prediction for the right hand on this frame, if it made one
    /// (the finger-guessing game plays on these).
    pub shape: Option<ShapePrediction>,
    /// The head-motion test's R² and verdict for this frame, when it ran (it needs the
    /// headset pose).
    pub head_motion: Option<(f64, bool)>,
    /// The filter refused this frame's palm position as a jump.
    pub gated: bool,
    /// The filter started over at this frame (a dropout, a relocation or a manoeuvre).
    pub restarted: bool,
}

/// One hand-shape prediction.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ShapePrediction {
    /// Frame time, seconds (the client's clock).
    pub t: f64,
    /// Probabilities over `farhand_gesture::Shape::ALL`.
    pub probs: Vec<f32>,
}

/// The per-operator hand pipeline. One instance per operator session; `now_us` is the
/// server clock.
pub trait OperatorPipeline: Send {
    /// Processes one hand frame.
    fn on_hand(&mut self, frame: &HandFrame, now_us: u64) -> PipelineOutput;
    /// The operator's headset pose (sent with the hand frames in XR); stages that test
    /// for head motion use it, the others ignore it.
    fn on_viewer(&mut self, _viewer: &farhand_protocol::message::ViewerPose) {}
    /// Takes one calibration sample; answers when the set is complete.
    fn on_calibration(&mut self, sample: &CalibrationSample) -> Option<CalibrationResult>;
    /// The registration in force.
    fn registration(&self) -> Registration;
}

/// Relays the palm pose through the registration; the gripper opening follows the
/// pinch distance when joints are present.
#[derive(Debug, Clone)]
pub struct PassThrough {
    registration: Registration,
    samples: Vec<Option<CalibrationSample>>,
    gripper: f32,
}

impl Default for PassThrough {
    fn default() -> Self {
        PassThrough {
            registration: Registration::default(),
            samples: Vec::new(),
            gripper: 1.0,
        }
    }
}

impl PassThrough {
    /// A pass-through stage with a given registration.
    pub fn with_registration(registration: Registration) -> Self {
        PassThrough {
            registration,
            ..PassThrough::default()
        }
    }
}

fn finite_pose(p: &Pose) -> bool {
    p.position
        .iter()
        .chain(p.orientation.iter())
        .all(|v| v.is_finite())
}

impl OperatorPipeline for PassThrough {
    fn on_hand(&mut self, frame: &HandFrame, _now_us: u64) -> PipelineOutput {
        if !finite_pose(&frame.palm) {
            return PipelineOutput::default();
        }
        if let Some(j) = &frame.joints {
            let (t, i) = (j[4], j[9]);
            let d = ((t[0] - i[0]).powi(2) + (t[1] - i[1]).powi(2) + (t[2] - i[2]).powi(2)).sqrt();
            if d.is_finite() {
                self.gripper =
                    ((d - PINCH_CLOSED_M) / (PINCH_OPEN_M - PINCH_CLOSED_M)).clamp(0.0, 1.0);
            }
        }
        let p = self.registration.map_point(frame.palm.position);
        let q = self.registration.map_orientation(frame.palm.orientation);
        let target = MotionTarget {
            time_us: frame.time_us,
            pose: Pose {
                position: p.map(|v| v as f32),
                orientation: q.map(|v| v as f32),
            },
            gripper: self.gripper,
        };
        PipelineOutput {
            filtered: Some(frame.palm),
            target: Some(target),
            gesture: None,
            shape: None,
            head_motion: None,
            gated: false,
            restarted: false,
        }
    }

    fn on_calibration(&mut self, s: &CalibrationSample) -> Option<CalibrationResult> {
        let total = usize::from(s.total);
        let fail = |points: usize, reason: String| CalibrationResult {
            ok: false,
            points: u8::try_from(points).unwrap_or(u8::MAX),
            residual_mm: 0.0,
            rotation: [0.0, 0.0, 0.0, 1.0],
            translation: [0.0; 3],
            reason,
        };
        if total == 0 || total > MAX_CALIBRATION_POINTS || s.index >= s.total {
            return Some(fail(
                0,
                format!(
                    "sample {} of {}: index must be below total, total 1..={MAX_CALIBRATION_POINTS}",
                    s.index, s.total
                ),
            ));
        }
        if self.samples.len() != total {
            self.samples = vec![None; total];
        }
        self.samples[usize::from(s.index)] = Some(*s);
        if self.samples.iter().any(Option::is_none) {
            return None;
        }
        let pairs: Vec<_> = self
            .samples
            .iter()
            .flatten()
            .map(|s| (s.measured.map(f64::from), s.target.map(f64::from)))
            .collect();
        self.samples.clear();
        match Registration::solve(&pairs) {
            Ok((_, rms, _)) if rms.is_nan() || rms > MAX_CALIBRATION_RESIDUAL_M => {
                Some(CalibrationResult {
                    residual_mm: (rms * 1e3) as f32,
                    ..fail(
                        pairs.len(),
                        format!(
                            "the touched points do not match the target's shape (residual {:.1} mm, \
                         limit {:.0} mm); registration unchanged, touch the corners again",
                            rms * 1e3,
                            MAX_CALIBRATION_RESIDUAL_M * 1e3
                        ),
                    )
                })
            }
            Ok((_, rms, spread)) if spread < MIN_CALIBRATION_SPREAD_M => Some(CalibrationResult {
                residual_mm: (rms * 1e3) as f32,
                ..fail(
                    pairs.len(),
                    format!(
                        "the touched points lie nearly on one line ({:.0} mm across it, at least \
                         {:.0} mm needed): the turn about that line is not known; registration \
                         unchanged, touch corners that span the target",
                        spread * 1e3,
                        MIN_CALIBRATION_SPREAD_M * 1e3
                    ),
                )
            }),
            Ok((reg, rms, _)) if up_tilt_deg(&reg) > MAX_CALIBRATION_TILT_DEG => {
                Some(CalibrationResult {
                    residual_mm: (rms * 1e3) as f32,
                    ..fail(
                        pairs.len(),
                        format!(
                            "the touches would turn up {:.0} degrees away from the robot's up \
                             (at most {MAX_CALIBRATION_TILT_DEG:.0}): corners touched in another \
                             order, or mirrored? registration unchanged, touch them in the \
                             order shown",
                            up_tilt_deg(&reg)
                        ),
                    )
                })
            }
            Ok((reg, rms, _)) => {
                self.registration = reg;
                let q = reg.rotation;
                let t = reg.translation;
                Some(CalibrationResult {
                    ok: true,
                    points: u8::try_from(pairs.len()).unwrap_or(u8::MAX),
                    residual_mm: (rms * 1e3) as f32,
                    rotation: [q.i as f32, q.j as f32, q.k as f32, q.w as f32],
                    translation: [t.x as f32, t.y as f32, t.z as f32],
                    reason: String::new(),
                })
            }
            Err(e) => Some(fail(pairs.len(), e)),
        }
    }

    fn registration(&self) -> Registration {
        self.registration
    }
}

/// What the intent stage made of a transcript.
#[derive(Debug, Clone, PartialEq)]
pub struct Interpretation {
    /// The instruction, when understood.
    pub instruction: Option<Instruction>,
    /// Why not, or a short confirmation.
    pub reason: String,
}

/// Transcript (+ recent gesture) -> instruction. One instance per operator session.
pub trait IntentStage: Send {
    /// Interprets a final transcript; `gesture` is the latest gesture seen, if recent.
    fn interpret(&mut self, speech: &SpeechText, gesture: Option<&GestureText>) -> Interpretation;
}

/// A short human description of an instruction, e.g. `move left 10 cm`.
pub fn describe(i: &Instruction) -> String {
    let mut s = i.op.name().to_string();
    match i.dir {
        Some(Direction::Named(d)) => s.push_str(&format!(" {d}")),
        Some(Direction::Vector(v)) => {
            s.push_str(&format!(" along [{:.2}, {:.2}, {:.2}]", v[0], v[1], v[2]))
        }
        None => {}
    }
    if let Some(v) = i.val {
        s.push_str(&format!(" {v}"));
        if let Some(u) = i.unit {
            s.push_str(&format!(" {u}"));
        }
    }
    s
}

/// Checks that an instruction's parts fit its op and stay within the safety limits the
/// speech parser holds spoken instructions to (`farhand_intent::slots::Limits`: a move of
/// 0.5 mm to 0.5 m, a rotation of 0.5 to 180 deg), so an instruction sent as JSON or by a
/// client is refused for the same reasons as the same words spoken: a value beyond a limit
/// is refused with the reason, never clipped. The confidence must lie in `[0, 1]`, and a
/// `follow` path holds at most `MAX_PATH` displacements of at most the largest move each.
pub fn validate_instruction(i: &Instruction) -> Result<(), String> {
    let finite = i.val.is_none_or(f32::is_finite)
        && i.confidence.is_finite()
        && match i.dir {
            Some(Direction::Vector(v)) => v.iter().all(|c| c.is_finite()),
            _ => true,
        }
        && i.path.iter().flatten().all(|c| c.is_finite());
    if !finite {
        return Err("numbers must be finite".into());
    }
    if !(0.0..=1.0).contains(&i.confidence) {
        return Err(format!("confidence {} is outside [0, 1]", i.confidence));
    }
    let limits = Limits::default();
    if i.path.len() > MAX_PATH {
        return Err(format!(
            "a path holds at most {MAX_PATH} displacements, not {}",
            i.path.len()
        ));
    }
    if let Some(d) = i.path.iter().find(|d| {
        let n = d.iter().map(|c| f64::from(*c).powi(2)).sum::<f64>().sqrt();
        n > limits.max_move_m
    }) {
        return Err(format!(
            "path displacement [{:.3}, {:.3}, {:.3}] m is beyond the {} m limit",
            d[0], d[1], d[2], limits.max_move_m
        ));
    }
    let quantity = || match (i.val, i.unit) {
        (Some(val), Some(unit)) => Some(Quantity {
            val: f64::from(val),
            unit,
        }),
        _ => None,
    };
    match i.op {
        Op::Move => {
            let dir_ok = match i.dir {
                Some(Direction::Named(d)) => d.vector().is_some(),
                // (the robot normalises it: a vector too short to have a direction, like
                // [1e-30, 0, 0], was accepted here and refused there)
                Some(Direction::Vector(v)) => {
                    v.iter().map(|c| f64::from(*c).powi(2)).sum::<f64>().sqrt() >= 1e-6
                }
                None => false,
            };
            if !dir_ok {
                return Err("move needs a linear direction (left, right, up, down, forward, back or a vector)".into());
            }
            match quantity() {
                Some(q) if q.unit.is_length() => limits.check_move(&q),
                _ => Err("move needs a value with a length unit (mm, cm, m, in)".into()),
            }
        }
        Op::Rotate => {
            // (the spoken form is refused without a sense, "which way?"; so is this)
            let axis_ok = match i.dir {
                Some(Direction::Named(_)) => true,
                Some(Direction::Vector(v)) => {
                    v.iter().map(|c| f64::from(*c).powi(2)).sum::<f64>().sqrt() >= 1e-6
                }
                None => false,
            };
            if !axis_ok {
                return Err(
                    "rotate needs a direction: cw, ccw (about the tool axis) or an axis vector"
                        .into(),
                );
            }
            match quantity() {
                Some(q) if q.unit == Unit::Deg => limits.check_rotate(&q),
                _ => Err("rotate needs a value in deg".into()),
            }
        }
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn instructions_are_held_to_the_spoken_limits() {
        use farhand_protocol::message::NamedDir;
        let mv = |val, unit| Instruction::move_by(Direction::Named(NamedDir::Left), val, unit);
        assert_eq!(validate_instruction(&mv(0.5, Unit::M)), Ok(()));
        assert_eq!(validate_instruction(&mv(0.5, Unit::Mm)), Ok(()));
        let e = validate_instruction(&mv(51.0, Unit::Cm)).unwrap_err();
        assert!(e.contains("51 cm is beyond the 0.5 m limit"), "{e}");
        assert!(validate_instruction(&mv(-1.0, Unit::Cm)).is_err());
        assert!(validate_instruction(&mv(0.2, Unit::Mm)).is_err());
        let e = validate_instruction(&mv(2.0, Unit::Deg)).unwrap_err();
        assert!(e.contains("length unit"), "{e}");
        let mut rot = Instruction::simple(Op::Rotate);
        rot.dir = Some(Direction::Named(NamedDir::Cw));
        rot.val = Some(180.0);
        rot.unit = Some(Unit::Deg);
        assert_eq!(validate_instruction(&rot), Ok(()));
        let mut no_sense = rot.clone();
        no_sense.dir = None;
        let e = validate_instruction(&no_sense).unwrap_err();
        assert!(e.starts_with("rotate needs a direction"), "{e}");
        rot.val = Some(181.0);
        assert!(validate_instruction(&rot).is_err());
        // a vector too short to have a direction is refused here, not by the robot
        let tiny = Instruction::move_by(Direction::Vector([1e-30, 0.0, 0.0]), 1.0, Unit::Cm);
        assert!(validate_instruction(&tiny).is_err());
        let some = Instruction::move_by(Direction::Vector([0.0, 0.3, 0.0]), 1.0, Unit::Cm);
        assert_eq!(validate_instruction(&some), Ok(()));
        let mut low = mv(1.0, Unit::Cm);
        low.confidence = -0.1;
        assert!(
            validate_instruction(&low)
                .unwrap_err()
                .contains("outside [0, 1]")
        );
        let mut follow = Instruction::simple(Op::Follow);
        follow.path = vec![[0.0, 0.1, 0.0]; MAX_PATH];
        assert_eq!(validate_instruction(&follow), Ok(()));
        follow.path.push([0.0, 0.1, 0.0]);
        let e = validate_instruction(&follow).unwrap_err();
        assert!(e.contains("at most 32"), "{e}");
    }

    #[test]
    fn default_registration_maps_anchor_and_axes() {
        let r = Registration::default();
        let a = r.map_point(DEFAULT_CLIENT_ANCHOR.map(|v| v as f32));
        for k in 0..3 {
            assert!((a[k] - DEFAULT_ROBOT_ANCHOR[k]).abs() < 1e-6);
        }
        // 10 cm to the operator's right -> 10 cm towards robot -y.
        let b = r.map_point([0.1, 1.2, -0.4]);
        assert!((b[1] - (DEFAULT_ROBOT_ANCHOR[1] - 0.1)).abs() < 1e-6);
        // 10 cm forward (-z) -> robot +x.
        let c = r.map_point([0.0, 1.2, -0.5]);
        assert!((c[0] - (DEFAULT_ROBOT_ANCHOR[0] + 0.1)).abs() < 1e-6);
        // Identity palm -> neutral tool.
        let q = r.map_orientation([0.0, 0.0, 0.0, 1.0]);
        let n = tool_neutral();
        assert!((q[0] - n.i).abs() < 1e-9 && (q[3] - n.w).abs() < 1e-9);
    }

    #[test]
    fn kabsch_recovers_a_transform() {
        let truth = Registration {
            rotation: UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
            translation: Vector3::new(0.2, -0.1, 0.5),
        };
        let pts = [
            [0.0, 0.0, 0.0],
            [0.3, 0.0, 0.0],
            [0.0, 0.2, 0.1],
            [0.1, 0.1, 0.4],
        ];
        let pairs: Vec<_> = pts
            .iter()
            .map(|p| (*p, truth.map_point(p.map(|v| v as f32))))
            .collect();
        let (reg, rms, _) = Registration::solve(&pairs).unwrap();
        assert!(rms < 1e-6, "rms {rms}");
        assert!(reg.rotation.angle_to(&truth.rotation) < 1e-6);
        let line = [
            ([0.0; 3], [0.0; 3]),
            ([1.0, 0.0, 0.0], [1.0, 0.0, 0.0]),
            ([2.0, 0.0, 0.0], [2.0, 0.0, 0.0]),
        ];
        assert!(
            Registration::solve(&line)
                .unwrap_err()
                .contains("collinear")
        );
    }

    fn sample(index: u8, measured: [f32; 3], target: [f32; 3]) -> CalibrationSample {
        CalibrationSample {
            index,
            total: 4,
            measured,
            target,
        }
    }

    #[test]
    fn calibration_applies_good_touches_and_refuses_bad_ones() {
        let targets = [
            [0.3, 0.0, 0.2],
            [0.6, 0.0, 0.2],
            [0.6, 0.2, 0.2],
            [0.3, 0.2, 0.2],
        ];
        // Where the client (y up) sees a robot-frame point with the default registration.
        let d = Registration::default();
        let client = |t: [f32; 3]| -> [f32; 3] {
            let v = d.rotation.inverse() * (Vector3::from(t.map(f64::from)) - d.translation);
            [v.x as f32, v.y as f32, v.z as f32]
        };
        // Touches 1 mm off, the robot 5 cm further along its x than the default: applied,
        // the shift recovered.
        let mut p = PassThrough::default();
        let mut last = None;
        for (i, t) in targets.iter().enumerate() {
            let m = client([t[0] - 0.05 + 0.001 * (i % 2) as f32, t[1], t[2]]);
            last = p.on_calibration(&sample(i as u8, m, *t));
        }
        let r = last.take().expect("an answer after four samples");
        assert!(r.ok, "{r:?}");
        assert!(r.residual_mm < 2.0, "{r:?}");
        let mapped = p.registration().map_point(client([0.25, 0.0, 0.2]));
        assert!((mapped[0] - 0.3).abs() < 2e-3, "{mapped:?}");
        let calibrate = |p: &mut PassThrough, touched: &dyn Fn(usize) -> [f32; 3]| {
            let mut last = None;
            for (i, t) in targets.iter().enumerate() {
                last = p.on_calibration(&sample(i as u8, touched(i), *t));
            }
            last.expect("an answer")
        };
        let before = p.registration();
        // One corner touched 10 cm off: refused, the registration kept.
        let r = calibrate(&mut p, &|i| {
            let t = targets[i];
            client(if i == 2 { [t[0], t[1] + 0.1, t[2]] } else { t })
        });
        assert!(!r.ok && r.residual_mm > 20.0, "{r:?}");
        assert!(r.reason.contains("residual"), "{}", r.reason);
        // The corners touched in mirrored order: a perfect fit, with up turned to down
        // (before: applied, the hand lifted sent the arm down)
        let r = calibrate(&mut p, &|i| client(targets[[1, 0, 3, 2][i]]));
        assert!(!r.ok && r.residual_mm < 1.0, "{r:?}");
        assert!(r.reason.contains("up"), "{}", r.reason);
        assert_eq!(p.registration(), before);
    }

    #[test]
    fn calibration_refuses_touches_nearly_on_one_line() {
        // three targets on a 30 cm line with the middle one 1 mm off it, touched with a
        // little noise: a tiny residual, a rotation about the line far off (before: applied)
        let targets = [[0.3, 0.0, 0.2], [0.45, 0.001, 0.2], [0.6, 0.0, 0.2]];
        let d = Registration::default();
        let mut p = PassThrough::default();
        let mut last = None;
        for (i, t) in targets.iter().enumerate() {
            let noisy = [t[0], t[1], t[2] + 0.0003 * (i as f32 - 1.0)];
            let v = d.rotation.inverse() * (Vector3::from(noisy.map(f64::from)) - d.translation);
            last = p.on_calibration(&CalibrationSample {
                index: i as u8,
                total: 3,
                measured: [v.x as f32, v.y as f32, v.z as f32],
                target: *t,
            });
        }
        let r = last.expect("an answer");
        assert!(!r.ok, "{r:?}");
        assert!(r.reason.contains("line"), "{}", r.reason);
        assert_eq!(p.registration(), d);
    }

    #[test]
    fn pass_through_relays_and_pinch_sets_gripper() {
        let mut p = PassThrough::default();
        let mut joints = Box::new([[0.0f32, 1.2, -0.4]; 25]);
        joints[9] = [0.01, 1.2, -0.4];
        let f = HandFrame {
            hand: farhand_protocol::message::Hand::Right,
            time_us: 7,
            confidence: 1.0,
            palm: Pose {
                position: [0.0, 1.2, -0.4],
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
            joints: Some(joints),
        };
        let out = p.on_hand(&f, 0);
        let t = out.target.unwrap();
        assert!((t.pose.position[0] - 0.42).abs() < 1e-6);
        assert_eq!(t.gripper, 0.0);
        assert_eq!(t.time_us, 7);
        let mut bad = f.clone();
        bad.palm.position[0] = f32::NAN;
        assert!(p.on_hand(&bad, 0).target.is_none());
    }
}
