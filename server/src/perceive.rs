//! The full per-operator stages: perception filters, hand-shape recognition and the
//! speech + gesture instruction parser, behind the traits of [`crate::pipeline`].
//!
//! ```text
//!   HandFrame (client space) ── farhand_perception::OperatorPipeline (jump gate, UKF
//!        │                        position, track-lost hold; orientation as measured,
//!        │                        gated)
//!        │                     ── Registration (client -> robot base) ── MotionTarget
//!        └─ 25 joints ──────── farhand_gesture::HandStream + bundled LSTM (T = 4 frames)
//!                              ── stable shape for >= SHAPE_FRAMES predictions ── GestureText
//!                                 (point: index-finger ray in the robot frame)
//!
//!   SpeechText (final) + recent GestureText ── farhand_intent::IntentParser
//!        ── understood? Instruction (command channel) : Feedback "not understood: why"
//! ```
//!
//! [`Perceived`] replaces the pass-through stage and [`Understood`] the canonical-command
//! stage; the transports do not change. Motion targets follow the filtered palm (jump gate,
//! UKF, track-lost hold and blend, head-motion compensation); the measured palm goes to the
//! dashboards beside it. The hand filter runs on the client's capture
//! times (`HandFrame::time_us`), so network jitter does not enter the filter's time steps;
//! when those times go backwards (a client restart) the filter goes on one frame later, so
//! the hand, if elsewhere now, is gated and faded in rather than jumped to; a frame with the
//! time of the one before is a repeat and is not filtered. Without a filtered pose (no track
//! yet, low confidence before one) a hand frame makes no motion target.
//!
//! The client sends its headset pose (`ViewerPose`) with its hand frames in an XR session;
//! the most recent one (at most [`VIEWER_MATCH_US`] apart) gives the head-motion test its
//! headset velocity (WebXR mode, `farhand_perception::head_motion`): head motion that leaks
//! into the world-fixed joints is flagged and taken off the filtered palm. A desktop session
//! sends no viewer pose and the test does not run.

use std::sync::{Arc, OnceLock};

use farhand_gesture::Shape;
use farhand_gesture::features::Handedness;
use farhand_gesture::lstm::LstmModel;
use farhand_gesture::stream::HandStream;
use farhand_intent::IntentParser;
use farhand_perception::pipeline::{
    OperatorPipeline as Filter, PalmSample, PipelineParams, TrackState,
};
use farhand_protocol::message::{
    CalibrationResult, CalibrationSample, Direction, GestureText, Hand, HandFrame, Instruction,
    MotionTarget, Pose, Source, SpeechText,
};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::pipeline::{
    IntentStage, Interpretation, OperatorPipeline, PassThrough, PipelineOutput, Registration,
    describe,
};

/// Consecutive agreeing shape predictions (at the model's 20 Hz) before a gesture is reported.
pub const SHAPE_FRAMES: usize = 3;
/// Lowest LSTM probability that counts as a prediction of a shape.
pub const SHAPE_CONFIDENCE: f32 = 0.8;

fn shape_model() -> Option<&'static LstmModel> {
    static MODEL: OnceLock<Option<LstmModel>> = OnceLock::new();
    MODEL
        .get_or_init(|| match farhand_gesture::train::bundled_hand_model() {
            Ok(m) => Some(m),
            Err(e) => {
                tracing::error!("bundled hand-shape model does not load: {e}; gestures are off");
                None
            }
        })
        .as_ref()
}

fn shared_parser() -> Arc<IntentParser> {
    static PARSER: OnceLock<Arc<IntentParser>> = OnceLock::new();
    PARSER
        .get_or_init(|| Arc::new(IntentParser::default()))
        .clone()
}

/// Gesture label on the wire for a hand shape (the names the intent fusion reads).
pub fn shape_label(s: Shape) -> &'static str {
    match s {
        Shape::Rock => "fist",
        Shape::Paper => "open_palm",
        Shape::Scissors => "scissors",
        Shape::Point => "point",
        Shape::None => "none",
    }
}

/// Filtered, recognising hand stage.
pub struct Perceived {
    /// One filter per hand (left, right): a streamed left hand never enters the right's.
    filter: [Filter; 2],
    /// The filter's time of each hand's last frame (s).
    last_t: [Option<f64>; 2],
    /// Added to each hand's capture times since its client's clock went back (s).
    clock_offset: [f64; 2],
    /// Calibration and the pinch-driven gripper are the pass-through stage's.
    base: PassThrough,
    streams: [HandStream; 2],
    /// How many hand-shape model runs each hand may still make (by arrival time).
    shape_budget: [ShapeBudget; 2],
    /// Current candidate shape per hand: (shape, first time, count, confidence).
    candidate: [Option<(Shape, f64, usize, f32)>; 2],
    /// Last shape reported per hand.
    reported: [Option<Shape>; 2],
    /// The operator's latest headset pose, for the head-motion test.
    viewer: Option<farhand_protocol::message::ViewerPose>,
}

impl std::fmt::Debug for Perceived {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Perceived")
            .field("last_t", &self.last_t)
            .field("reported", &self.reported)
            .finish_non_exhaustive()
    }
}

impl Default for Perceived {
    fn default() -> Self {
        Perceived::with_head_motion(PipelineParams::default().head_motion)
            .unwrap_or_else(|e| panic!("default perception parameters are invalid: {e}"))
    }
}

impl Perceived {
    /// The stages with the given head-motion test (`None`: off); an error when its
    /// parameters do not check.
    pub fn with_head_motion(
        head_motion: Option<farhand_perception::HeadMotionParams>,
    ) -> Result<Self, farhand_perception::PerceptionError> {
        // Orientation: WebXR reports the palm's orientation already fused by the headset's
        // tracker, and there is no hand IMU whose evidence the particle filter (eq 35-36)
        // needs; its estimate starts from a factored-quaternion guess that can differ from
        // the measured palm by tens of degrees, which makes the tool target unreachable. So
        // the measured orientation passes, gated against flips (it also spares the 500
        // particles' cost on every hand frame: `cargo bench --bench load`).
        let params = PipelineParams {
            head_motion,
            particle: None,
            ..PipelineParams::default()
        };
        let filter = params.check()?;
        Ok(Perceived {
            filter: [filter.clone(), filter],
            last_t: [None, None],
            clock_offset: [0.0, 0.0],
            base: PassThrough::default(),
            streams: [
                HandStream::new(Handedness::Left),
                HandStream::new(Handedness::Right),
            ],
            shape_budget: [ShapeBudget::default(), ShapeBudget::default()],
            candidate: [None, None],
            reported: [None, None],
            viewer: None,
        })
    }
}

/// Most hand-shape model runs per hand and second, by arrival time (the model takes frames
/// at 20 Hz of capture time, so an honest stream needs 20; a page catching up after a
/// stall needs more for a while).
pub const SHAPE_RUNS_PER_S: f64 = 50.0;
/// Runs a hand may make at once (a second of frames a stalled link releases together).
pub const SHAPE_RUNS_BURST: f64 = 20.0;

/// A token bucket over the hand-shape model's runs, in the server's microseconds. The model
/// (an LSTM over a window of frames, about 40 us) runs on every frame kept at 20 Hz of
/// *capture* time, which the peer chooses: one datagram carrying a bundle and a gap the
/// session fits, stamped 50 ms apart, once made it run 30 times or more. Over the budget the
/// frame still joins the window; the model just does not run on it.
#[derive(Debug, Clone, Copy)]
struct ShapeBudget {
    tokens: f64,
    at: Option<u64>,
}

impl Default for ShapeBudget {
    fn default() -> Self {
        ShapeBudget {
            tokens: SHAPE_RUNS_BURST,
            at: None,
        }
    }
}

impl ShapeBudget {
    /// Refills to `now_us` and says whether a run is allowed.
    fn available(&mut self, now_us: u64) -> bool {
        let dt = self.at.map_or(0, |a| now_us.saturating_sub(a)) as f64 * 1e-6;
        self.at = Some(self.at.map_or(now_us, |a| a.max(now_us)));
        self.tokens = (self.tokens + dt * SHAPE_RUNS_PER_S).min(SHAPE_RUNS_BURST);
        self.tokens >= 1.0
    }

    fn spend(&mut self) {
        self.tokens -= 1.0;
    }
}

/// One hand's filtered palm: the pose (client space), the head-motion test's R² and verdict
/// when it ran, and the filter's flags.
struct FilteredPalm {
    pose: Pose,
    head: Option<(f64, bool)>,
    flags: farhand_perception::PoseFlags,
}

fn v3(p: [f32; 3]) -> Vector3<f64> {
    Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
}

impl Perceived {
    fn filter_palm(&mut self, frame: &HandFrame) -> Option<FilteredPalm> {
        let h = usize::from(frame.hand == Hand::Right);
        let mut t = frame.time_us as f64 * 1e-6 + self.clock_offset[h];
        if let Some(last) = self.last_t[h] {
            if t == last {
                // the same capture again: nothing new to filter
                return None;
            }
            if t < last {
                // The client's clock went back (a restarted client): the filter goes on as
                // if this frame came one frame after the last, so a hand that is elsewhere
                // now is gated and faded in like any relocation (starting the filter over
                // threw the held pose away: the target jumped to the raw palm).
                self.clock_offset[h] += last + CLOCK_STEP_S - t;
                t = last + CLOCK_STEP_S;
            }
        }
        self.last_t[h] = Some(t);
        let q = frame.palm.orientation;
        let q = UnitQuaternion::from_quaternion(Quaternion::new(
            f64::from(q[3]),
            f64::from(q[0]),
            f64::from(q[1]),
            f64::from(q[2]),
        ));
        let mut sample = PalmSample::new(t, v3(frame.palm.position), q);
        sample.confidence = f64::from(frame.confidence);
        // The headset pose of the same moment (the client sends one with its hand frames):
        // the head-motion test (WebXR mode) compares the tracker's velocity with it.
        if let Some(v) = self
            .viewer
            .filter(|v| v.time_us.abs_diff(frame.time_us) <= VIEWER_MATCH_US)
        {
            sample.head_position = Some(v3(v.pose.position));
        }
        let out = self.filter[h].push(&sample).ok()?;
        if out.state == TrackState::Idle {
            return None;
        }
        let (p, q) = (out.position, out.orientation);
        Some(FilteredPalm {
            pose: Pose {
                position: [p.x as f32, p.y as f32, p.z as f32],
                orientation: [q.i as f32, q.j as f32, q.k as f32, q.w as f32],
            },
            head: out.head_r2.map(|r2| (r2, out.flags.head_motion)),
            flags: out.flags,
        })
    }

    fn recognise(
        &mut self,
        frame: &HandFrame,
        now_us: u64,
        shape_out: &mut Option<crate::pipeline::ShapePrediction>,
    ) -> Option<GestureText> {
        let joints = frame.joints.as_ref()?;
        let model = shape_model()?;
        let h = usize::from(frame.hand == Hand::Right);
        let t = frame.time_us as f64 * 1e-6;
        let predict = self.shape_budget[h].available(now_us);
        let pred = match self.streams[h].push_frame(model, t, joints, predict) {
            Ok(Some(p)) => {
                self.shape_budget[h].spend();
                p
            }
            Ok(None) => return None,
            Err(_) => {
                self.streams[h].reset();
                return None;
            }
        };
        if frame.hand == Hand::Right {
            *shape_out = Some(crate::pipeline::ShapePrediction {
                t,
                probs: pred.probs.clone(),
            });
        }
        if pred.confidence < SHAPE_CONFIDENCE {
            self.candidate[h] = None;
            return None;
        }
        let c = match self.candidate[h] {
            Some((s, t0, n, conf)) if s == pred.shape => (s, t0, n + 1, conf.min(pred.confidence)),
            _ => (pred.shape, t, 1, pred.confidence),
        };
        self.candidate[h] = Some(c);
        let (shape, t0, n, conf) = c;
        if n < SHAPE_FRAMES || shape == Shape::None {
            return None;
        }
        // Report a shape when it changes, and a pointing ray on every stable frame.
        if self.reported[h] == Some(shape) && shape != Shape::Point {
            return None;
        }
        self.reported[h] = Some(shape);
        let dir = (shape == Shape::Point).then(|| {
            // Index finger ray: proximal joint to tip, mapped into the robot frame.
            let (a, b) = (v3(joints[6]), v3(joints[9]));
            let d = self.base.registration().rotation * (b - a);
            let n = d.norm().max(1e-9);
            [(d.x / n) as f32, (d.y / n) as f32, (d.z / n) as f32]
        });
        Some(GestureText {
            start_us: (t0 * 1e6) as u64,
            end_us: frame.time_us,
            label: shape_label(shape).to_owned(),
            confidence: conf,
            dir,
        })
    }
}

/// The time step the hand filter takes over a client's clock going back (s): one frame at
/// 90 Hz.
const CLOCK_STEP_S: f64 = 1.0 / 90.0;

/// Longest time between a hand frame and the headset pose used with it, microseconds.
pub const VIEWER_MATCH_US: u64 = 50_000;

impl OperatorPipeline for Perceived {
    fn on_viewer(&mut self, viewer: &farhand_protocol::message::ViewerPose) {
        self.viewer = Some(*viewer);
    }

    fn on_hand(&mut self, frame: &HandFrame, now_us: u64) -> PipelineOutput {
        let mut out = self.base.on_hand(frame, now_us);
        let mut shape = None;
        out.gesture = self.recognise(frame, now_us, &mut shape);
        out.shape = shape;
        let Some(FilteredPalm {
            pose: filtered,
            head,
            flags,
        }) = self.filter_palm(frame)
        else {
            // nothing filtered to follow (no track yet, a sample below the confidence
            // floor before one, a repeated capture): no target, never the raw palm
            out.target = None;
            return out;
        };
        out.filtered = Some(filtered);
        out.head_motion = head;
        out.gated = flags.rejected_jump;
        out.restarted = flags.reinitialized;
        let reg = self.base.registration();
        let p = reg.map_point(filtered.position);
        let q = reg.map_orientation(filtered.orientation);
        let gripper = out.target.map_or(1.0, |t| t.gripper);
        out.target = Some(MotionTarget {
            time_us: frame.time_us,
            pose: Pose {
                position: p.map(|v| v as f32),
                orientation: q.map(|v| v as f32),
            },
            gripper: gripper.clamp(0.0, 1.0),
        });
        out
    }

    fn on_calibration(&mut self, sample: &CalibrationSample) -> Option<CalibrationResult> {
        self.base.on_calibration(sample)
    }

    fn registration(&self) -> Registration {
        self.base.registration()
    }
}

/// The speech + gesture instruction stage: TF-IDF + maximum entropy, slots, safety limits
/// and rejection (`farhand_intent`), with the latest pointing gesture bound to deictic words.
#[derive(Clone)]
pub struct Understood {
    parser: Arc<IntentParser>,
}

impl std::fmt::Debug for Understood {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Understood").finish_non_exhaustive()
    }
}

impl Default for Understood {
    fn default() -> Self {
        Understood {
            parser: shared_parser(),
        }
    }
}

impl Understood {
    /// Parses `text` (with an optional pointing ray in the robot frame) into an instruction
    /// from `source`, or the reason it was not understood.
    pub fn instruction(
        &self,
        text: &str,
        pointing: Option<[f32; 3]>,
        source: Source,
    ) -> Result<Instruction, String> {
        let result = self.parser.parse(text, pointing);
        let source = if pointing.is_some() && matches!(result.dir, Some(Direction::Vector(_))) {
            Source::Fused
        } else {
            source
        };
        match result.to_instruction(source) {
            Some(i) if result.understood => Ok(i),
            _ => Err(format!(
                "not understood: {}",
                result
                    .reason
                    .as_deref()
                    .unwrap_or("no instruction recognised")
            )),
        }
    }
}

impl IntentStage for Understood {
    fn interpret(&mut self, speech: &SpeechText, gesture: Option<&GestureText>) -> Interpretation {
        let pointing = gesture.filter(|g| g.label == "point").and_then(|g| g.dir);
        match self.instruction(&speech.text, pointing, Source::Speech) {
            Ok(i) => Interpretation {
                reason: format!("understood: {}", describe(&i)),
                instruction: Some(i),
            },
            Err(reason) => Interpretation {
                instruction: None,
                reason,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use farhand_protocol::message::{Op, TranscriptSource};

    fn speech(text: &str) -> SpeechText {
        SpeechText {
            time_us: 0,
            text: text.into(),
            is_final: true,
            source: TranscriptSource::Typed,
            confidence: 1.0,
        }
    }

    #[test]
    fn the_hand_shape_model_runs_within_its_budget_however_the_frames_are_stamped() {
        let trials = farhand_gesture::synth::SynthParams {
            seed: 3,
            first_player: 900,
            players: 1,
            repeats: 1,
            targets: vec![Shape::Rock],
            pre_frames: 60,
            post_frames: 12,
            left_fraction: 0.0,
            relaxed_start: 0.0,
            ..farhand_gesture::synth::SynthParams::default()
        }
        .generate()
        .unwrap();
        let frames = &trials[0].frames;
        assert!(frames.len() >= 60);
        let frame = |k: usize, time_us: u64| HandFrame {
            hand: Hand::Right,
            time_us,
            confidence: 1.0,
            palm: Pose {
                position: frames[k][0],
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
            joints: Some(Box::new(frames[k])),
        };
        let runs = |p: &mut Perceived, arrival: &dyn Fn(usize) -> u64| {
            (0..60)
                .filter(|&k| {
                    let f = frame(k, 1_000_000 + k as u64 * 50_000);
                    p.on_hand(&f, arrival(k)).shape.is_some()
                })
                .count()
        };
        // An honest 20 Hz stream arriving as captured: the model runs on every frame once
        // its window is full.
        let honest = runs(&mut Perceived::default(), &|k| {
            1_000_000 + k as u64 * 50_000
        });
        // The same 60 frames, 3 s of capture time, arriving at once (a bundle and a fitted
        // gap): at most the burst.
        let at_once = runs(&mut Perceived::default(), &|_| 5_000_000);
        eprintln!("hand-shape model runs: honest stream {honest}, all at once {at_once}");
        assert!(honest >= 40, "{honest} runs of an honest stream");
        assert!(
            at_once <= SHAPE_RUNS_BURST as usize,
            "{at_once} runs at once"
        );
    }

    /// A frame of `hand` with the palm at `position`, neutral orientation, no joints.
    fn palm_frame(hand: Hand, time_us: u64, position: [f32; 3]) -> HandFrame {
        HandFrame::palm_only(hand, time_us, position)
    }

    /// Hand frames at 90 Hz with the palm still in the world but for a tracker error that
    /// follows the head (a third of the head's displacement), the head swaying at 0.5 Hz.
    fn head_sway(viewer: bool) -> Vec<Option<(f64, bool)>> {
        let mut p = Perceived::default();
        let mut out = Vec::new();
        for k in 0..450u64 {
            let t = k as f64 / 90.0;
            let head = 0.15 * (std::f64::consts::TAU * 0.5 * t).sin();
            let time_us = (t * 1e6) as u64 + 1_000_000;
            if viewer {
                p.on_viewer(&farhand_protocol::message::ViewerPose {
                    time_us,
                    pose: Pose {
                        position: [head as f32, 1.6, 0.0],
                        orientation: [0.0, 0.0, 0.0, 1.0],
                    },
                });
            }
            let f = palm_frame(Hand::Right, time_us, [(0.3 * head) as f32, 1.2, -0.4]);
            out.push(p.on_hand(&f, time_us).head_motion);
        }
        out
    }

    #[test]
    fn the_headset_pose_feeds_the_head_motion_test() {
        let with = head_sway(true);
        let ran = with.iter().filter(|h| h.is_some()).count();
        let flagged = with.iter().filter(|h| matches!(h, Some((_, true)))).count();
        assert!(ran > 300, "the test ran on {ran} of 450 frames");
        assert!(
            flagged > 50,
            "head-coupled motion flagged on {flagged} frames"
        );
        assert!(
            head_sway(false).iter().all(|h| h.is_none()),
            "no headset pose, no test"
        );
    }

    #[test]
    fn natural_speech_becomes_an_instruction() {
        let mut u = Understood::default();
        let i = u.interpret(
            &speech("uh could you move it like ten centimetres to the left"),
            None,
        );
        let ins = i.instruction.expect("understood");
        assert_eq!(ins.op, Op::Move);
        assert_eq!(ins.val, Some(10.0));
    }

    #[test]
    fn chit_chat_and_missing_gestures_do_not_move_the_robot() {
        let mut u = Understood::default();
        let i = u.interpret(&speech("what a nice day it is"), None);
        assert!(i.instruction.is_none());
        assert!(i.reason.starts_with("not understood"), "{}", i.reason);
        let i = u.interpret(&speech("move five centimetres that way"), None);
        assert!(i.instruction.is_none(), "{:?}", i.instruction);
    }

    #[test]
    fn a_pointing_gesture_gives_the_direction() {
        let mut u = Understood::default();
        let g = GestureText {
            start_us: 0,
            end_us: 1,
            label: "point".into(),
            confidence: 0.95,
            dir: Some([0.0, 1.0, 0.0]),
        };
        let i = u.interpret(&speech("move 5 cm in this direction"), Some(&g));
        let ins = i.instruction.expect("understood");
        assert_eq!(ins.source, Source::Fused);
        assert!(matches!(
            ins.dir,
            Some(farhand_protocol::message::Direction::Vector(_))
        ));
    }

    #[test]
    fn each_hand_has_its_own_filter() {
        // Both hands streamed, one frame each per capture time: the right hand's targets stay
        // filtered (a shared filter started over on every frame and mixed the hands).
        let mut p = Perceived::default();
        let frame = palm_frame;
        let mut right = Vec::new();
        for k in 0..200u64 {
            let t = 1_000_000 + k * 11_111;
            let jitter = if k % 2 == 0 { 0.0005 } else { -0.0005 };
            let r = p.on_hand(&frame(Hand::Right, t, [jitter, 1.2, -0.4]), 0);
            let l = p.on_hand(&frame(Hand::Left, t, [-0.4, 1.0, -0.2]), 0);
            right.push(r.target.expect("right target").pose.position);
            let lf = l.filtered.expect("left filtered").position;
            assert!(
                (lf[0] + 0.4).abs() < 1e-3 && (lf[1] - 1.0).abs() < 1e-3,
                "{lf:?}"
            );
        }
        let spread = right[100..]
            .windows(2)
            .map(|w| (w[1][1] - w[0][1]).abs())
            .fold(0.0f32, f32::max);
        assert!(spread < 0.0005, "right-hand target steps {spread} m");
    }

    #[test]
    fn the_filter_smooths_a_jittery_palm_and_keeps_targets_in_the_robot_frame() {
        let mut p = Perceived::default();
        let mut last = None;
        let mut spread = 0.0f32;
        for k in 0..200u64 {
            let jitter = if k % 2 == 0 { 0.0005 } else { -0.0005 };
            let frame = palm_frame(Hand::Right, 1_000_000 + k * 11_111, [jitter, 1.2, -0.4]);
            let out = p.on_hand(&frame, 0);
            let t = out.target.expect("target");
            if k > 100
                && let Some(prev) = last
            {
                let d: [f32; 3] = t.pose.position;
                let e: [f32; 3] = prev;
                spread = spread.max((d[1] - e[1]).abs());
            }
            last = Some(t.pose.position);
        }
        // Raw alternation is 1 mm peak to peak along client x (robot y); filtered far less.
        assert!(spread < 0.0005, "filtered step {spread} m");
        let end = last.unwrap();
        assert!(
            (end[0] - 0.42).abs() < 0.002 && (end[2] - 0.25).abs() < 0.002,
            "{end:?}"
        );
    }

    fn palm_at(time_us: u64, x: f32, confidence: f32) -> HandFrame {
        HandFrame {
            hand: Hand::Right,
            time_us,
            confidence,
            palm: Pose {
                position: [x, 1.2, -0.4],
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
            joints: None,
        }
    }

    fn target_x(p: &mut Perceived, f: &HandFrame) -> Option<f32> {
        p.on_hand(f, f.time_us).target.map(|t| t.pose.position[0])
    }

    #[test]
    fn repeated_or_earlier_capture_times_never_make_the_target_jump() {
        let step = 11_111u64;
        for back in [0u64, 2_000_000] {
            let mut p = Perceived::default();
            let mut last = None;
            for k in 0..100u64 {
                last = target_x(&mut p, &palm_at(1_000_000 + k * step, 0.0, 1.0)).or(last);
            }
            let still = last.unwrap();
            // a 10 cm glitch for four frames, the last one stamped like the one before
            // (back = 0) or a client whose clock went back 2 s (then the glitch goes on)
            let mut worst = 0.0f32;
            for k in 100..104u64 {
                let t = if k == 103 {
                    1_000_000 + 102 * step - back
                } else {
                    1_000_000 + k * step
                };
                if let Some(x) = target_x(&mut p, &palm_at(t, 0.1, 1.0)) {
                    worst = worst.max((x - still).abs());
                }
            }
            // (before: the filter started over and the target jumped 100 mm)
            assert!(worst < 0.005, "clock back {back} us: {worst} m");
        }
    }

    #[test]
    fn a_frame_below_the_confidence_floor_before_any_track_makes_no_target() {
        let mut p = Perceived::default();
        // (before: the raw palm went to the robot)
        assert_eq!(target_x(&mut p, &palm_at(1_000_000, 0.5, 0.0)), None);
        assert!(target_x(&mut p, &palm_at(1_011_111, 0.0, 1.0)).is_some());
    }
}
