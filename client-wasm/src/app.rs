//! The client's state without the browser: connection, hands, commands, calibration, what
//! the page shows. The wasm layer feeds it events and draws [`App::scene`].
//!
//! ```text
//!   tick(now) --> Link timers, server messages --> robot state / feedback / gesture / calib result
//!   hand_frame(now, HandFrame) --> commanded path, calibration dwell, cue, RateGate
//!                                  --> HAND (right hand) / HAND_LEFT (left hand, when streamed)
//!   say(now, Transcript) --> Transcripts --> SpeechText on COMMAND
//!   desktop: keys + mouse move the hand on a plane; a replay drives it from a recording
//! ```

use std::collections::VecDeque;

use farhand_protocol::Message;
use farhand_protocol::channel;
use farhand_protocol::message::{Feedback, Hand, HandFrame, Instruction, Op, RobotState};
use farhand_protocol::pacer::Pacer;
use glam::{Vec2, Vec3};

use crate::arm::ArmModel;
use crate::calib::{CalibState, Calibration};
use crate::camera::{Orbit, on_plane};
use crate::hand::{self, Cue, RateGate, Replay};
use crate::link::{Link, LinkConfig, LinkEvent, Phase};
use crate::scene::{self, Instance, Lamp, Placement, SceneInput};
use crate::transcript::{Transcript, TranscriptError, Transcripts};

/// Display mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Mode {
    /// A canvas with an orbit camera.
    #[serde(rename = "desktop")]
    Desktop,
    /// WebXR immersive VR.
    #[serde(rename = "immersive-vr")]
    ImmersiveVr,
    /// WebXR immersive AR.
    #[serde(rename = "immersive-ar")]
    ImmersiveAr,
}

impl Mode {
    /// From the page's name.
    pub fn parse(s: &str) -> Option<Mode> {
        match s {
            "desktop" => Some(Mode::Desktop),
            "immersive-vr" => Some(Mode::ImmersiveVr),
            "immersive-ar" => Some(Mode::ImmersiveAr),
            _ => None,
        }
    }
}

/// Points kept per path.
pub const PATH_POINTS: usize = 600;
/// RTT above which the forecast ghost is drawn.
pub const GHOST_RTT_MS: f32 = 80.0;
/// Hand frames per second sent per hand.
pub const HAND_RATE_HZ: f32 = 60.0;
/// A socket holding back more than this many bytes of earlier sends shows a narrow uplink
/// (a fast one passes each flush's few hundred bytes on within the event loop's next turn).
pub const SEND_BACKLOG_NARROW: u64 = 8 * 1024;
/// A session RTT this far above its lowest on this connection, beyond what the page's own
/// lateness explains ([`App::set_page_lag`]), shows a queue in the path (microseconds): on
/// a real narrow uplink the bytes wait in the network and the kernel, not in
/// `bufferedAmount` (measured in Chromium through a 1 kB/s link: the backlog never passed
/// 300 bytes while the RTT reached 13 s).
pub const RTT_QUEUE_NARROW_US: u64 = 250_000;
/// How long the page's lateness is remembered: the largest of this window counts
/// (microseconds).
pub const PAGE_LAG_WINDOW_US: u64 = 3_000_000;
/// On an uplink that queues them, hand frames go at least every this many (7.5 Hz: one
/// hand's frames and the viewer pose then need about 25 kb/s with TCP/IP framing), unless
/// the queue still grows there (see [`HAND_OVERLOAD`]).
pub const HAND_MAX_STRIDE: u32 = 8;
/// An uplink too slow even for every [`HAND_MAX_STRIDE`]-th frame with the joints thinned
/// (an immersive session behind 12 kb/s) gets every 16th frame (about 4 a second at 60 Hz)
/// while its queue grows, rather than a queue that grows by the second: the arm then moves
/// between poses a quarter of a second apart. Not fewer: every 32nd frame would come about
/// 480 ms apart, at the robot's 500 ms dead-man and the filter's track-lost time.
pub const HAND_OVERLOAD: u32 = 2;
/// At [`HAND_MAX_STRIDE`], when even every 8th frame is more than the uplink carries, only
/// every this many of the frames sent carry the 25 joints (200 bytes a frame with them, 50
/// without): the arm follows the palm, which every frame carries. Gestures then see joints
/// about twice a second, too seldom for the shape recogniser (it starts over after 0.2 s
/// without), and a pinch moves the gripper that much later.
pub const NARROW_JOINTS_EVERY: u32 = 4;
/// A robot state older than this (microseconds), or than three of the intervals the states
/// came at (a robot sending 2 a second, thinned by the server to every 8th: 4 s), up to
/// [`ROBOT_SILENT_MAX_US`], is no longer shown as the robot's status: its flags are cleared
/// and the lamp goes dark (a robot that left or a link that stalled).
pub const ROBOT_SILENT_US: u64 = 2_000_000;
/// The longest a robot state is shown for, however slowly they come (microseconds).
pub const ROBOT_SILENT_MAX_US: u64 = 15_000_000;
/// Most bytes of a WebSocket close reason (RFC 6455: 125 bytes of payload less the code).
pub const CLOSE_REASON_MAX: usize = 123;
/// Desktop hand speed under the keyboard, metres per second.
pub const KEY_SPEED: f32 = 0.25;
/// A left fingertip this close to the status lamp's surface touches it, metres.
pub const LAMP_TOUCH_M: f32 = 0.015;
/// ... and must move this far from it before the next touch counts, metres.
pub const LAMP_RELEASE_M: f32 = 0.05;

/// Link figures as `window.farhand.status().link` shows them: the server's view of the link
/// (its latest report) and the client's own session figures (`client_*`).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LinkView {
    /// Round-trip time, ms: the server's estimate, else the client's own, else the
    /// handshake's.
    pub rtt_ms: Option<f32>,
    /// Loss fraction the server sees.
    pub loss: Option<f32>,
    /// Hand frames the server fitted across gaps.
    pub fitted: u32,
    /// Frames retransmitted.
    pub retransmitted: u32,
    /// Wire rate, bits per second.
    pub wire_bps: Option<f32>,
    /// Sockets opened.
    pub connects: u32,
    /// Claims resumed after a reconnect.
    pub resumes: u32,
    /// Link phase.
    pub phase: Option<Phase>,
    /// Round-trip time the client's session measured, ms.
    pub client_rtt_ms: Option<f32>,
    /// Frames the client sent again.
    pub client_retransmitted: u64,
    /// Samples from the server the client fitted across gaps.
    pub client_fitted: u64,
    /// Datagrams from the server the client dropped for a bad CRC.
    pub client_corrupt: u64,
    /// Duplicate frames from the server the client dropped.
    pub client_duplicates: u64,
    /// Datagrams from the server the client dropped as invalid (CRC or otherwise).
    pub client_bad_frames: u64,
    /// The client's sending rate, bits per second.
    pub client_wire_bps: Option<f32>,
    /// The right hand's frame interval is stretched this many times (1: not paced; more
    /// while a narrow uplink queues them, [`farhand_protocol::pacer::Pacer`]).
    pub hand_stride: u32,
    /// Hand frames held back so far while the stream was paced.
    pub hand_frames_paced: u64,
    /// Hand frames sent without their joints so far, at the largest stride
    /// ([`NARROW_JOINTS_EVERY`]).
    pub hand_joints_thinned: u64,
    /// Headset poses not sent so far because they would have gone with frames whose joints
    /// were thinned ([`NARROW_JOINTS_EVERY`]).
    pub viewer_poses_thinned: u64,
    /// The largest backlog the socket has held of earlier sends on this connection, bytes
    /// (above [`SEND_BACKLOG_NARROW`], the uplink is taken as narrow).
    pub send_backlog_max: u64,
    /// The uplink is taken as narrow on this connection (by the backlog or by the RTT):
    /// the hand stream is paced.
    pub uplink_narrow: bool,
    /// The largest lateness of the page's timers over the last few seconds, ms.
    pub page_lag_ms: f32,
}

/// The fused instruction as shown.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FeedbackView {
    /// What the server heard.
    pub heard: String,
    /// The gesture it fused, if any.
    pub gesture: Option<String>,
    /// Whether an instruction came out.
    pub understood: bool,
    /// `[op, dir, val, unit]`, or "not understood".
    pub text: String,
    /// Confidence.
    pub confidence: f32,
}

/// Everything the page shows; `window.farhand.status()`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Status {
    /// Session ready and robot claimed.
    pub connected: bool,
    /// Display mode.
    pub mode: Mode,
    /// The claimed robot.
    pub robot: Option<String>,
    /// This session controls the robot (false: watching while another session controls it).
    pub controller: bool,
    /// Link figures.
    pub link: LinkView,
    /// Last transcript sent.
    pub heard: Option<String>,
    /// Last gesture the server reported, with confidence.
    pub gesture: Option<(String, f32)>,
    /// Last fused instruction.
    pub feedback: Option<FeedbackView>,
    /// Local hand cue.
    pub cue: Option<Cue>,
    /// Calibration flow state.
    pub calibration: CalibState,
    /// Robot end-effector in its base frame, millimetres.
    pub ee_mm: Option<[f32; 3]>,
    /// Robot status flags as names (none once its state is older than
    /// [`ROBOT_SILENT_US`]: the page shows nothing it does not know).
    pub robot_flags: Vec<&'static str>,
    /// No robot state for [`ROBOT_SILENT_US`] while connected, or none yet.
    pub robot_silent: bool,
    /// Why the last claim was refused or ended (`"robot disconnected"`, `"unknown robot
    /// ..."`, who controls it); none once a claim is granted.
    pub claim_refused: Option<String>,
    /// Hand frames sent.
    pub hand_frames_sent: u64,
    /// Desktop hand driving on.
    pub driving: bool,
    /// A replay is running.
    pub replaying: bool,
    /// Last error shown to the operator.
    pub error: Option<String>,
    /// The status lamp beside the robot (what a headset operator sees of all this).
    pub lamp: Lamp,
    /// Where the lamp is, client space (touched with the left index fingertip, it toggles
    /// following).
    pub lamp_center: [f32; 3],
    /// The left index fingertip, client space, while the left hand is tracked.
    pub left_index_tip: Option<[f32; 3]>,
    /// The right index fingertip, client space, while the right hand is tracked (what
    /// "record" takes during calibration).
    pub right_index_tip: Option<[f32; 3]>,
}

/// One pacer per hand (left, right) for a new connection.
fn hand_pacers() -> [Pacer; 2] {
    [
        Pacer::with_max_stride(HAND_MAX_STRIDE).with_overload(HAND_OVERLOAD),
        Pacer::with_max_stride(HAND_MAX_STRIDE).with_overload(HAND_OVERLOAD),
    ]
}

/// `[op, dir, val, unit]` as text.
pub fn describe(i: &Instruction) -> String {
    let dir = match i.dir {
        None => "-".to_owned(),
        Some(farhand_protocol::message::Direction::Named(d)) => d.name().to_owned(),
        Some(farhand_protocol::message::Direction::Vector(v)) => {
            format!("({:.2}, {:.2}, {:.2})", v[0], v[1], v[2])
        }
    };
    let val = i.val.map_or("-".to_owned(), |v| format!("{v}"));
    let unit = i.unit.map_or("-", |u| u.name());
    format!("[{}, {dir}, {val}, {unit}]", i.op.name())
}

/// The desktop hand.
#[derive(Debug, Clone, Copy, PartialEq)]
struct DesktopHand {
    pos: Vec3,
    pinch: bool,
    driving: bool,
    keys: [bool; 6],
}

/// The client.
#[derive(Debug)]
pub struct App {
    link: Link,
    mode: Mode,
    transcripts: Transcripts,
    calib: Calibration,
    arm: ArmModel,
    placement: Placement,
    robot: Option<RobotState>,
    /// When the last robot state arrived (the tick's time), and the interval before it.
    robot_at: Option<u64>,
    robot_interval: u64,
    claim_refused: Option<String>,
    actual: VecDeque<Vec3>,
    commanded: VecDeque<(u64, Vec3)>,
    hands: [Option<HandFrame>; 2],
    gate: RateGate,
    heard: Option<String>,
    gesture: Option<(String, f32)>,
    feedback: Option<Feedback>,
    /// When the feedback arrived (the tick's time), for the lamp.
    feedback_at: Option<u64>,
    /// The left fingertip has left the lamp since its last touch (a touch toggles once).
    lamp_armed: bool,
    cue: Option<Cue>,
    desktop: DesktopHand,
    replay: Option<(Replay, u64)>,
    last_tick: Option<u64>,
    hand_frames_sent: u64,
    hand_frames_paced: u64,
    hand_joints_thinned: u64,
    viewer_poses_thinned: u64,
    /// Per hand (left, right): frames sent without joints since the last with them.
    joints_skipped: [u32; 2],
    /// Per hand (left, right): which frames go while the uplink queues them.
    pacers: [Pacer; 2],
    /// Pace the hand stream (on unless a test turns it off to compare).
    pacing: bool,
    /// Thin the joints at the largest stride (on unless a test turns it off to compare).
    thin_joints: bool,
    /// The socket has held back more than [`SEND_BACKLOG_NARROW`] on this connection, or
    /// the RTT rose more than [`RTT_QUEUE_NARROW_US`] above its lowest beyond the page's own
    /// lateness (the uplink is narrower than the stream): from then on the pacers' strides
    /// apply. Until then a high RTT is taken for what it then is, the page's own delays
    /// (slow rendering handles acks late), not a queue this stream could shorten.
    uplink_narrow: bool,
    /// The lowest session RTT on this connection (microseconds).
    rtt_floor_us: Option<u64>,
    /// The page's recent lateness: (when, how late its timers ran), microseconds, over
    /// [`PAGE_LAG_WINDOW_US`].
    page_lag: VecDeque<(u64, u64)>,
    send_backlog_max: u64,
    last_viewer_us: Option<u64>,
    error: Option<String>,
    close_requests: VecDeque<String>,
    /// The desktop camera.
    pub orbit: Orbit,
    /// Draw the tracked hands (defaults: on in VR and desktop, off in AR).
    pub show_hands: bool,
    /// Stream the left hand too. Off by default: the server drives the arm from every hand
    /// frame it receives, so only the right (driving) hand is streamed unless asked.
    pub stream_left: bool,
}

impl App {
    /// A client that will connect at `now_us`.
    pub fn new(cfg: LinkConfig, mode: Mode, now_us: u64) -> Result<Self, crate::arm::ArmError> {
        let placement = Placement::default();
        Ok(App {
            link: Link::new(cfg, now_us),
            mode,
            transcripts: Transcripts::new(),
            calib: Calibration::default(),
            arm: ArmModel::farhand_arm()?,
            placement,
            robot: None,
            robot_at: None,
            robot_interval: 0,
            claim_refused: None,
            actual: VecDeque::new(),
            commanded: VecDeque::new(),
            hands: [None, None],
            gate: RateGate::new(HAND_RATE_HZ),
            heard: None,
            gesture: None,
            feedback: None,
            feedback_at: None,
            lamp_armed: true,
            cue: None,
            desktop: DesktopHand {
                pos: placement.to_client(Vec3::new(0.45, 0.0, 0.30)),
                pinch: false,
                driving: false,
                keys: [false; 6],
            },
            replay: None,
            last_tick: None,
            hand_frames_sent: 0,
            hand_frames_paced: 0,
            hand_joints_thinned: 0,
            viewer_poses_thinned: 0,
            joints_skipped: [0; 2],
            pacers: hand_pacers(),
            pacing: true,
            thin_joints: true,
            uplink_narrow: false,
            rtt_floor_us: None,
            page_lag: VecDeque::new(),
            send_backlog_max: 0,
            last_viewer_us: None,
            error: None,
            close_requests: VecDeque::new(),
            orbit: Orbit::default(),
            show_hands: mode != Mode::ImmersiveAr,
            stream_left: false,
        })
    }

    /// The connection (the shim drives its socket from here).
    pub fn link(&mut self) -> &mut Link {
        &mut self.link
    }

    /// A socket close the shim should perform, if any, with its reason cut (on a character
    /// boundary) to the [`CLOSE_REASON_MAX`] bytes a WebSocket close frame holds: a longer
    /// one makes the browser's `close` throw, which once left the page without a socket and
    /// never reconnecting (a server's bye text may be 200 bytes).
    pub fn take_close_request(&mut self) -> Option<String> {
        let mut why = self.close_requests.pop_front()?;
        if why.len() > CLOSE_REASON_MAX {
            let mut end = CLOSE_REASON_MAX;
            while !why.is_char_boundary(end) {
                end -= 1;
            }
            why.truncate(end);
        }
        Some(why)
    }

    /// The display mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Switches the display mode (entering or leaving XR).
    pub fn set_mode(&mut self, mode: Mode) {
        self.mode = mode;
        self.show_hands = mode != Mode::ImmersiveAr;
    }

    /// Timers and server messages; call every animation frame.
    pub fn tick(&mut self, now_us: u64) {
        let dt = self
            .last_tick
            .map_or(0.0, |t| now_us.saturating_sub(t) as f32 / 1e6)
            .min(0.1);
        self.last_tick = Some(now_us);
        self.link.handle_timeout(now_us);
        while let Some(ev) = self.link.poll_event() {
            match ev {
                LinkEvent::Message(m) => self.on_message(m),
                LinkEvent::Ready { .. } => {
                    self.error = None;
                    // a new socket, perhaps over another network: no backlog seen on it yet,
                    // and the old path's RTT is no baseline for it
                    self.uplink_narrow = false;
                    self.rtt_floor_us = None;
                    self.send_backlog_max = 0;
                    self.pacers = hand_pacers();
                }
                LinkEvent::ClaimRefused(r) => self.error = Some(format!("claim refused: {r}")),
                LinkEvent::Bye(reason, text) => {
                    self.error = Some(format!("server closed: {} {text}", reason.name()));
                }
                LinkEvent::CloseSocket(why) => self.close_requests.push_back(why),
                LinkEvent::BadFrame(e) => self.error = Some(format!("bad frame: {e}")),
                LinkEvent::Expired(n) => {
                    self.error = Some(format!(
                        "{n} command{} typed while the link was down not sent: older than {} s",
                        if n == 1 { "" } else { "s" },
                        crate::link::PENDING_MAX_AGE_US / 1_000_000
                    ));
                }
            }
        }
        if self.mode == Mode::Desktop {
            self.desktop_tick(now_us, dt);
        }
    }

    fn on_message(&mut self, m: Message) {
        match m {
            Message::RobotState(s) => {
                let ee = Vec3::from_array(s.ee.position);
                if self.actual.back().is_none_or(|p| p.distance(ee) > 0.002) {
                    if self.actual.len() == PATH_POINTS {
                        self.actual.pop_front();
                    }
                    self.actual.push_back(ee);
                }
                self.robot = Some(s);
                if let (Some(prev), Some(now)) = (self.robot_at, self.last_tick) {
                    self.robot_interval = now.saturating_sub(prev);
                }
                self.robot_at = self.last_tick;
            }
            Message::ClaimResult(r) => {
                if r.granted {
                    self.claim_refused = None;
                    if self
                        .error
                        .as_deref()
                        .is_some_and(|e| e.starts_with("claim refused"))
                    {
                        self.error = None;
                    }
                } else {
                    self.claim_refused = Some(r.reason);
                }
            }
            Message::Feedback(f) => {
                self.feedback = Some(f);
                self.feedback_at = self.last_tick;
            }
            Message::GestureText(g) => self.gesture = Some((g.label, g.confidence)),
            Message::CalibrationResult(r) => {
                if let Some(p) =
                    Placement::from_client_to_robot(r.rotation, r.translation).filter(|_| r.ok)
                {
                    self.placement = p;
                }
                self.calib.on_result(r);
            }
            _ => {}
        }
    }

    /// A transcript from speech, the text box or `farhand.say`.
    pub fn say(&mut self, now_us: u64, t: Transcript) -> Result<(), TranscriptError> {
        let msg = self.transcripts.accept(t, now_us)?;
        if msg.is_final {
            self.heard = Some(msg.text.clone());
        }
        self.link
            .send(now_us, channel::COMMAND, Message::SpeechText(msg));
        Ok(())
    }

    /// The left index fingertip touching the status lamp toggles following: in an
    /// immersive session there is no keyboard and often no speech recognition, and the
    /// left hand is not the one the arm follows. A touch toggles once; the fingertip must
    /// move [`LAMP_RELEASE_M`] away before the next.
    fn lamp_touch(&mut self, now_us: u64, tip: Vec3) {
        let d = tip.distance(scene::lamp_center(&self.placement)) - scene::LAMP_RADIUS_M;
        if d > LAMP_RELEASE_M {
            self.lamp_armed = true;
            return;
        }
        if d > LAMP_TOUCH_M || !self.lamp_armed || !self.link.is_ready() {
            return;
        }
        self.lamp_armed = false;
        let following = self.robot.as_ref().is_some_and(|r| r.flags.following);
        let op = if following {
            Op::StopFollow
        } else {
            Op::Follow
        };
        let mut i = Instruction::simple(op);
        i.source = farhand_protocol::message::Source::Gesture;
        self.heard = Some(format!("lamp touched: {}", op.name()));
        self.link
            .send(now_us, channel::COMMAND, Message::Instruction(i));
    }

    /// A tracked hand (XR, desktop or replay), client space.
    pub fn hand_frame(&mut self, now_us: u64, f: HandFrame) {
        let slot = usize::from(f.hand == Hand::Right);
        // Only a tracked hand in a headset session touches the lamp, never a replayed one.
        if let Some(j) = f
            .joints
            .as_ref()
            .filter(|_| f.hand == Hand::Left && self.mode != Mode::Desktop)
        {
            self.lamp_touch(now_us, Vec3::from_array(j[hand::INDEX_TIP]));
        }
        if let Some(j) = f.joints.as_ref().filter(|_| f.hand == Hand::Right) {
            self.cue = Some(hand::cue(j));
            let tip = j[hand::INDEX_TIP];
            if let Some(s) = self.calib.fingertip(now_us, tip) {
                self.link
                    .send(now_us, channel::COMMAND, Message::CalibrationSample(s));
            }
        }
        if f.hand == Hand::Right && self.link.is_ready() {
            let p = self.placement.to_base(Vec3::from_array(f.palm.position));
            if self
                .commanded
                .back()
                .is_none_or(|(_, q)| q.distance(p) > 0.002)
            {
                if self.commanded.len() == PATH_POINTS {
                    self.commanded.pop_front();
                }
                self.commanded.push_back((now_us, p));
            }
        }
        let streamed = f.hand == Hand::Right || self.stream_left;
        // Paced by rate, not by count: the gate's interval stretches by the pacer's stride,
        // so a page that makes few frames (slow rendering, whose own delays also show in
        // the RTT) keeps them all.
        if self.pacing {
            // The page's own lateness is no queue the stream could shorten.
            let lag = self.page_lag_us(now_us);
            let rtt = self.link.srtt_us().map(|r| r.saturating_sub(lag));
            self.pacers[slot].observe(now_us, rtt);
            self.judge_rtt(lag);
        }
        let stride = self.hand_stride(slot);
        let admitted =
            streamed && self.link.is_ready() && self.gate.admit_scaled(f.hand, now_us, stride);
        if streamed && !admitted && stride > 1 {
            self.hand_frames_paced += 1;
        }
        if admitted {
            self.hand_frames_sent += 1;
            // One channel per hand: the receiver fits gaps within one hand's stream.
            let ch = match f.hand {
                Hand::Right => channel::HAND,
                Hand::Left => channel::HAND_LEFT,
            };
            let mut out = f.clone();
            if self.thin_joints && stride >= HAND_MAX_STRIDE && out.joints.is_some() {
                // Even the largest stride is more than the uplink carries: thin the joints.
                if self.joints_skipped[slot] + 1 < NARROW_JOINTS_EVERY {
                    out.joints = None;
                    self.joints_skipped[slot] += 1;
                    self.hand_joints_thinned += 1;
                } else {
                    self.joints_skipped[slot] = 0;
                }
            } else {
                self.joints_skipped[slot] = 0;
            }
            self.link.send(now_us, ch, Message::HandFrame(out));
        }
        self.hands[slot] = Some(f);
    }

    /// The headset (WebXR viewer) pose of this frame, client space. Sent on
    /// [`channel::VIEWER`] at most at the hand rate, for the server's head-motion test;
    /// call it before the frame's hands.
    pub fn viewer(&mut self, now_us: u64, pose: farhand_protocol::message::Pose) {
        if !self.link.is_ready()
            || !pose
                .position
                .iter()
                .chain(&pose.orientation)
                .all(|v| v.is_finite())
        {
            return;
        }
        // The viewer pose goes with the (right) hand's frames, paced with them; where their
        // joints are thinned, only with the frames that keep them (the server's head-motion
        // test then runs on those). Without a tracked right hand it is not thinned.
        let stride = self.hand_stride(1);
        let period = (1e6 / HAND_RATE_HZ) as u64 * u64::from(stride);
        if self
            .last_viewer_us
            .is_some_and(|t| now_us < t.saturating_add(period * 9 / 10))
        {
            return;
        }
        self.last_viewer_us = Some(now_us);
        if self.thin_joints
            && stride >= HAND_MAX_STRIDE
            && self.hands[1].is_some()
            && self.joints_skipped[1] + 1 < NARROW_JOINTS_EVERY
        {
            self.viewer_poses_thinned += 1;
            return;
        }
        let v = farhand_protocol::message::ViewerPose {
            time_us: now_us,
            pose: pose.normalized(),
        };
        self.link
            .send(now_us, channel::VIEWER, Message::ViewerPose(v));
    }

    /// Bytes the socket holds unsent of earlier sends (`bufferedAmount` before a flush).
    pub fn set_send_backlog(&mut self, bytes: u64) {
        if !self.link.is_ready() {
            return;
        }
        self.send_backlog_max = self.send_backlog_max.max(bytes);
        if bytes > SEND_BACKLOG_NARROW {
            self.uplink_narrow = true;
        }
    }

    /// How late the page's timers ran just now (microseconds): a page busy rendering
    /// handles everything late, acks included, which raises the RTT without any queue in
    /// the path.
    pub fn set_page_lag(&mut self, now_us: u64, lag_us: u64) {
        while self
            .page_lag
            .front()
            .is_some_and(|(t, _)| now_us.saturating_sub(*t) > PAGE_LAG_WINDOW_US)
        {
            self.page_lag.pop_front();
        }
        if self.page_lag.len() >= 256 {
            self.page_lag.pop_front();
        }
        self.page_lag.push_back((now_us, lag_us));
        let lag_ms = self.page_lag_us(now_us) as f32 / 1000.0;
        self.link.set_host_delay_ms(lag_ms);
    }

    /// The largest lateness of the page's timers over the last [`PAGE_LAG_WINDOW_US`].
    fn page_lag_us(&self, now_us: u64) -> u64 {
        self.page_lag
            .iter()
            .filter(|(t, _)| now_us.saturating_sub(*t) <= PAGE_LAG_WINDOW_US)
            .map(|(_, l)| *l)
            .max()
            .unwrap_or(0)
    }

    /// Takes the uplink for narrow when the RTT stands far above its lowest on this
    /// connection and the page's own lateness (`lag_us`) does not explain it.
    fn judge_rtt(&mut self, lag_us: u64) {
        let Some(rtt) = self.link.srtt_us() else {
            return;
        };
        let floor = self.rtt_floor_us.map_or(rtt, |f| f.min(rtt));
        self.rtt_floor_us = Some(floor);
        let unexplained = rtt.saturating_sub(floor).saturating_sub(lag_us);
        if unexplained > RTT_QUEUE_NARROW_US {
            self.uplink_narrow = true;
        }
    }

    /// The factor on hand `slot`'s frame interval (1: not paced).
    fn hand_stride(&self, slot: usize) -> u32 {
        if self.pacing && self.uplink_narrow {
            self.pacers[slot].stride()
        } else {
            1
        }
    }

    /// Forgets a hand that lost tracking.
    pub fn hand_lost(&mut self, hand: Hand) {
        self.hands[usize::from(hand == Hand::Right)] = None;
    }

    /// Starts the calibration flow.
    pub fn calibrate(&mut self) {
        self.calib.start();
    }

    /// Records the current calibration point at the right index fingertip.
    pub fn calibrate_record(&mut self, now_us: u64) -> bool {
        let tip = self.hands[1]
            .as_ref()
            .and_then(|h| h.joints.as_ref())
            .map(|j| j[hand::INDEX_TIP]);
        match tip.and_then(|t| self.calib.record(now_us, t)) {
            Some(s) => {
                self.link
                    .send(now_us, channel::COMMAND, Message::CalibrationSample(s));
                true
            }
            None => false,
        }
    }

    /// Starts replaying a recording from `now_us`.
    pub fn start_replay(&mut self, now_us: u64, r: Replay) {
        self.replay = Some((r, now_us));
        self.desktop.driving = false;
    }

    /// Stops a replay.
    pub fn stop_replay(&mut self) {
        self.replay = None;
    }

    /// Desktop: a key went down or up (`KeyboardEvent.code`). Returns whether it was used.
    pub fn key(&mut self, code: &str, down: bool) -> bool {
        let idx = match code {
            "KeyA" => 0,
            "KeyD" => 1,
            "KeyW" => 2,
            "KeyS" => 3,
            "KeyE" => 4,
            "KeyQ" => 5,
            "Space" => {
                self.desktop.pinch = down;
                return true;
            }
            "KeyH" if down => {
                self.desktop.driving = !self.desktop.driving;
                return true;
            }
            _ => return false,
        };
        self.desktop.keys[idx] = down;
        if down {
            self.desktop.driving = true;
            self.replay = None;
        }
        true
    }

    /// Desktop: turns hand driving on or off.
    pub fn set_driving(&mut self, on: bool) {
        self.desktop.driving = on;
    }

    /// Desktop: the mouse at pixel `p` of a `size` canvas with the hand modifier held:
    /// the hand goes where the ray meets its horizontal plane.
    pub fn mouse_hand(&mut self, p: Vec2, size: Vec2) {
        let (o, d) = self.orbit.ray(p, size);
        if let Some(hit) = on_plane(o, d, self.desktop.pos.y) {
            self.desktop.pos = hit;
            self.desktop.driving = true;
            self.replay = None;
        }
    }

    /// Desktop: moves the hand so that its index fingertip is at `tip` (client space) and
    /// drives it; the mouse moves it only on a plane. For scripted calibration and tests.
    pub fn place_fingertip(&mut self, tip: Vec3) {
        let rest = hand::synthetic_hand(0, [0.0; 3], self.desktop.pinch);
        let offset = rest
            .joints
            .map_or(Vec3::ZERO, |j| Vec3::from_array(j[hand::INDEX_TIP]));
        self.desktop.pos = tip - offset;
        self.desktop.driving = true;
        self.replay = None;
    }

    /// The calibration targets (the task plate's corners) where the scene draws them,
    /// client space, in the order the flow asks for them.
    pub fn calibration_targets(&self) -> Vec<[f32; 3]> {
        scene::plate_corners()
            .iter()
            .map(|c| self.placement.to_client(Vec3::from_array(*c)).to_array())
            .collect()
    }

    fn desktop_tick(&mut self, now_us: u64, dt: f32) {
        if let Some((r, start)) = &self.replay {
            let t = now_us.saturating_sub(*start);
            let done = t > r.duration_us();
            let f = r.frame_at(t, now_us);
            self.hand_frame(now_us, f);
            if done {
                self.replay = None;
            }
            return;
        }
        let k = self.desktop.keys;
        let axis = |a: bool, b: bool| f32::from(u8::from(b)) - f32::from(u8::from(a));
        let v = Vec3::new(axis(k[0], k[1]), axis(k[5], k[4]), axis(k[2], k[3]));
        // Keys move in the camera's ground frame: W away from the camera.
        let (s, c) = self.orbit.yaw.sin_cos();
        let world = Vec3::new(v.x * c + v.z * s, v.y, -v.x * s + v.z * c);
        self.desktop.pos += world * KEY_SPEED * dt;
        self.desktop.pos.y = self.desktop.pos.y.clamp(0.0, 2.5);
        if self.desktop.driving {
            let f = hand::synthetic_hand(now_us, self.desktop.pos.to_array(), self.desktop.pinch);
            self.hand_frame(now_us, f);
        }
    }

    /// The instances to draw this frame.
    pub fn scene(&self, out: &mut Vec<Instance>) {
        let joints = self.robot.as_ref().map_or(&[][..], |r| &r.joints[..]);
        let hands: Vec<[[f32; 3]; 25]> = self
            .hands
            .iter()
            .flatten()
            .filter_map(|h| h.joints.as_deref().copied())
            .collect();
        let commanded: Vec<Vec3> = self.commanded.iter().map(|c| c.1).collect();
        let actual: Vec<Vec3> = self.actual.iter().copied().collect();
        let rtt = self.rtt_ms().unwrap_or(0.0);
        let recent: Vec<(u64, Vec3)> = self.commanded.iter().rev().take(2).rev().copied().collect();
        let ghost = (rtt > GHOST_RTT_MS)
            .then(|| scene::forecast(&recent, (rtt * 1000.0) as u64, 0.2))
            .flatten();
        let input = SceneInput {
            arm: &self.arm,
            joints,
            placement: &self.placement,
            hands: &hands,
            show_hands: self.show_hands,
            commanded: &commanded,
            actual: &actual,
            ghost,
            tool_collision: self.robot.as_ref().is_some_and(|r| r.flags.collision),
            show_room: self.mode != Mode::ImmersiveAr,
            lamp: self.lamp(),
        };
        scene::build(&input, out);
    }

    /// The status lamp's state now.
    fn lamp(&self) -> Lamp {
        let st = self.link.status();
        let not_understood = self.feedback.as_ref().is_some_and(|f| !f.understood)
            && self
                .feedback_at
                .zip(self.last_tick)
                .is_some_and(|(at, now)| now.saturating_sub(at) < scene::NOT_UNDERSTOOD_SHOWN_US);
        // Dark, as offline, while no state comes from the robot: the lamp claims nothing of
        // a robot it does not hear.
        let robot = self.fresh_robot();
        Lamp::of(
            st.connected && robot.is_some(),
            st.controller,
            robot.map(|r| &r.flags),
            not_understood,
        )
    }

    /// The last robot state, while it is younger than [`ROBOT_SILENT_US`].
    fn fresh_robot(&self) -> Option<&RobotState> {
        let now = self.last_tick?;
        let at = self.robot_at?;
        let limit = self
            .robot_interval
            .saturating_mul(3)
            .clamp(ROBOT_SILENT_US, ROBOT_SILENT_MAX_US);
        self.robot
            .as_ref()
            .filter(|_| now.saturating_sub(at) <= limit)
    }

    fn rtt_ms(&self) -> Option<f32> {
        let st = self.link.status();
        st.server
            .map(|s| s.rtt_ms)
            .filter(|r| *r > 0.0)
            .or(st.rtt_ms)
            .or(st.handshake_rtt_ms)
    }

    /// What the page shows.
    pub fn status(&self) -> Status {
        let st = self.link.status();
        let flags = self.fresh_robot().map_or(Vec::new(), |r| {
            let f = r.flags;
            [
                (f.moving, "moving"),
                (f.holding, "holding"),
                (f.collision, "collision"),
                (f.estop, "estop"),
                (f.paused, "paused"),
                (f.following, "following"),
                (f.deadman, "deadman"),
                (f.error, "error"),
            ]
            .into_iter()
            .filter_map(|(on, n)| on.then_some(n))
            .collect()
        });
        Status {
            connected: st.connected,
            mode: self.mode,
            robot: st.robot.clone(),
            controller: st.controller,
            link: LinkView {
                rtt_ms: self.rtt_ms(),
                loss: st.server.as_ref().map(|s| s.loss),
                fitted: st.server.as_ref().map_or(0, |s| s.fitted),
                retransmitted: st.server.as_ref().map_or(0, |s| s.retransmitted),
                wire_bps: st.server.as_ref().map(|s| s.wire_bps),
                connects: st.connects,
                resumes: st.resumes,
                phase: st.phase,
                client_rtt_ms: st.rtt_ms,
                client_retransmitted: st.retransmissions,
                client_fitted: st.fitted,
                client_corrupt: st.corrupt,
                client_duplicates: st.duplicates,
                client_bad_frames: st.bad_frames,
                client_wire_bps: st.wire_bps,
                hand_stride: self.hand_stride(1),
                hand_frames_paced: self.hand_frames_paced,
                hand_joints_thinned: self.hand_joints_thinned,
                viewer_poses_thinned: self.viewer_poses_thinned,
                send_backlog_max: self.send_backlog_max,
                uplink_narrow: self.uplink_narrow,
                page_lag_ms: self.page_lag_us(self.last_tick.unwrap_or(0)) as f32 / 1000.0,
            },
            heard: self.heard.clone(),
            gesture: self.gesture.clone(),
            feedback: self.feedback.as_ref().map(|f| FeedbackView {
                heard: f.heard.clone(),
                gesture: f.gesture.clone(),
                understood: f.understood,
                text: match (&f.instruction, f.understood) {
                    (Some(i), true) => describe(i),
                    // the robot's own word (a refusal, a protective stop) hears nothing
                    _ if f.heard.is_empty() && !f.reason.is_empty() => f.reason.clone(),
                    _ if f.reason.is_empty() => "not understood".to_owned(),
                    _ => format!("not understood: {}", f.reason),
                },
                confidence: f.confidence,
            }),
            cue: self.cue,
            calibration: self.calib.state().clone(),
            ee_mm: self
                .robot
                .as_ref()
                .map(|r| r.ee.position.map(|c| c * 1000.0)),
            robot_flags: flags,
            robot_silent: self.fresh_robot().is_none(),
            claim_refused: self.claim_refused.clone(),
            hand_frames_sent: self.hand_frames_sent,
            driving: self.desktop.driving,
            replaying: self.replay.is_some(),
            error: self.error.clone(),
            lamp: self.lamp(),
            lamp_center: scene::lamp_center(&self.placement).to_array(),
            left_index_tip: self.hands[0]
                .as_ref()
                .and_then(|h| h.joints.as_ref())
                .map(|j| j[hand::INDEX_TIP]),
            right_index_tip: self.hands[1]
                .as_ref()
                .and_then(|h| h.joints.as_ref())
                .map(|j| j[hand::INDEX_TIP]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use farhand_protocol::message::{
        ByeReason, ClaimResult, Direction, NamedDir, Op, Pose, StatusFlags, TranscriptSource, Unit,
        Welcome,
    };
    use farhand_protocol::session::{Session, SessionConfig, Time, decode_datagram};

    /// A client connected to a server played by a protocol session of its own.
    fn ready() -> (App, Session) {
        let cfg = LinkConfig {
            token: "t".into(),
            name: "op".into(),
            robot_id: "sim-1".into(),
        };
        let mut app = App::new(cfg, Mode::Desktop, 0).unwrap();
        let mut srv = Session::new(SessionConfig::live()).unwrap();
        assert!(app.link().wants_socket(0));
        app.link().on_open(0);
        while let Some(b) = app.link().poll_transmit() {
            srv.handle_input(Time(0), &b);
        }
        let w = Message::Welcome(Welcome {
            version: 1,
            session_id: 3,
            server_time_us: 0,
            robot: None,
        });
        serve(&mut app, &mut srv, 1, channel::CONTROL, w);
        let c = Message::ClaimResult(ClaimResult {
            robot_id: "sim-1".into(),
            granted: true,
            controller: true,
            reason: String::new(),
        });
        serve(&mut app, &mut srv, 2, channel::CONTROL, c);
        app.tick(3);
        assert!(app.status().connected);
        while app.link().poll_transmit().is_some() {}
        (app, srv)
    }

    fn ready_app() -> App {
        ready().0
    }

    /// The messages the client's datagrams deliver to the server's session.
    fn delivered(app: &mut App, srv: &mut Session, now: u64) -> Vec<Message> {
        while let Some(b) = app.link().poll_transmit() {
            srv.handle_input(Time(now), &b);
        }
        std::iter::from_fn(|| srv.poll_event())
            .filter_map(|e| match e {
                farhand_protocol::session::Event::Message { message, .. } => Some(message),
                _ => None,
            })
            .collect()
    }

    /// A hand of `side` whose index fingertip is at `tip` (client space).
    fn hand_with_tip(side: Hand, t: u64, tip: Vec3) -> HandFrame {
        let mut f = hand::synthetic_hand(t, [0.0, 1.0, -0.3], false);
        f.hand = side;
        let j = f.joints.as_mut().unwrap();
        let d = tip - Vec3::from_array(j[hand::INDEX_TIP]);
        for p in j.iter_mut() {
            *p = (Vec3::from_array(*p) + d).to_array();
        }
        f.palm.position = (Vec3::from_array(f.palm.position) + d).to_array();
        f
    }

    #[test]
    fn a_placed_fingertip_records_each_drawn_calibration_target() {
        let (mut app, mut srv) = ready();
        app.calibrate();
        let targets = app.calibration_targets();
        assert_eq!(targets.len(), 4);
        for (k, t) in targets.iter().enumerate() {
            let now = 10 + k as u64 * 50_000;
            app.place_fingertip(Vec3::from_array(*t));
            app.tick(now);
            assert!(app.calibrate_record(now), "corner {k}");
            let samples: Vec<_> = delivered(&mut app, &mut srv, now)
                .into_iter()
                .filter_map(|m| match m {
                    Message::CalibrationSample(s) => Some(s),
                    _ => None,
                })
                .collect();
            assert_eq!(samples.len(), 1, "corner {k}");
            let s = &samples[0];
            assert_eq!(usize::from(s.index), k);
            assert!(Vec3::from_array(s.measured).distance(Vec3::from_array(*t)) < 1e-5);
            // The drawn target is the robot-frame mark under the current placement.
            let drawn = app.placement.to_client(Vec3::from_array(s.target));
            assert!(drawn.distance(Vec3::from_array(*t)) < 1e-5);
        }
    }

    #[test]
    fn touching_the_lamp_with_the_left_hand_toggles_following_once_per_touch() {
        let (mut app, mut srv) = ready();
        let lamp = scene::lamp_center(&app.placement);
        let ops = |ms: Vec<Message>| -> Vec<(Op, farhand_protocol::message::Source)> {
            ms.into_iter()
                .filter_map(|m| match m {
                    Message::Instruction(i) => Some((i.op, i.source)),
                    _ => None,
                })
                .collect()
        };
        let gesture = farhand_protocol::message::Source::Gesture;
        // On the desktop (a replayed recording's left hand) the lamp is not touched.
        app.hand_frame(5, hand_with_tip(Hand::Left, 5, lamp));
        assert_eq!(ops(delivered(&mut app, &mut srv, 5)), vec![]);
        app.set_mode(Mode::ImmersiveVr);
        // The right hand (the one the arm follows) at the lamp does nothing.
        app.hand_frame(10, hand_with_tip(Hand::Right, 10, lamp));
        assert_eq!(ops(delivered(&mut app, &mut srv, 10)), vec![]);
        // The left fingertip touches it: follow, once, however long it stays.
        app.hand_frame(20, hand_with_tip(Hand::Left, 20, lamp + Vec3::X * 0.03));
        app.hand_frame(30, hand_with_tip(Hand::Left, 30, lamp));
        app.hand_frame(40, hand_with_tip(Hand::Left, 40, lamp + Vec3::Y * 0.04));
        assert_eq!(
            ops(delivered(&mut app, &mut srv, 40)),
            vec![(Op::Follow, gesture)]
        );
        // Away and back while the robot follows: stop following.
        let mut st = RobotState {
            time_us: 1,
            joints: vec![0.0; 6],
            ee: Pose::default(),
            gripper: 1.0,
            flags: StatusFlags::default(),
        };
        st.flags.following = true;
        serve(
            &mut app,
            &mut srv,
            50,
            channel::STATE,
            Message::RobotState(st),
        );
        app.tick(50);
        app.hand_frame(60, hand_with_tip(Hand::Left, 60, lamp + Vec3::Z * 0.2));
        app.hand_frame(70, hand_with_tip(Hand::Left, 70, lamp));
        assert_eq!(
            ops(delivered(&mut app, &mut srv, 70)),
            vec![(Op::StopFollow, gesture)]
        );
        assert_eq!(
            app.status().heard.as_deref(),
            Some("lamp touched: stop_follow")
        );
    }

    #[test]
    fn a_robot_that_goes_quiet_or_leaves_is_not_shown_as_it_was() {
        let (mut app, mut srv) = ready();
        let mut st = RobotState {
            time_us: 1,
            joints: vec![0.0; 6],
            ee: Pose::default(),
            gripper: 1.0,
            flags: StatusFlags::default(),
        };
        st.flags.following = true;
        serve(
            &mut app,
            &mut srv,
            10_000,
            channel::STATE,
            Message::RobotState(st),
        );
        app.tick(10_000);
        let s = app.status();
        assert_eq!(s.robot_flags, vec!["following"]);
        assert!(!s.robot_silent);
        assert_eq!(s.lamp, Lamp::Following);
        // No state for longer than ROBOT_SILENT_US: nothing is claimed of the robot.
        app.tick(10_000 + ROBOT_SILENT_US + 1);
        let s = app.status();
        assert!(s.robot_flags.is_empty(), "{:?}", s.robot_flags);
        assert!(s.robot_silent);
        assert_eq!(s.lamp, Lamp::Offline);
        // The server says the robot left: not the controller, and why.
        let gone = Message::ClaimResult(ClaimResult {
            robot_id: "sim-1".into(),
            granted: false,
            controller: false,
            reason: "robot disconnected".into(),
        });
        serve(&mut app, &mut srv, 2_100_000, channel::CONTROL, gone);
        app.tick(2_100_000);
        let s = app.status();
        assert!(!s.controller);
        assert_eq!(s.claim_refused.as_deref(), Some("robot disconnected"));
        // A later claim granted clears it (and a "claim refused" error with it).
        app.error = Some("claim refused: unknown robot \"sim-1\"".into());
        let back = Message::ClaimResult(ClaimResult {
            robot_id: "sim-1".into(),
            granted: true,
            controller: true,
            reason: String::new(),
        });
        serve(&mut app, &mut srv, 2_200_000, channel::CONTROL, back);
        app.tick(2_200_000);
        let s = app.status();
        assert!(s.controller);
        assert_eq!(s.claim_refused, None);
        assert_eq!(s.error, None);
    }

    #[test]
    fn slow_robot_states_are_not_taken_for_silence() {
        // A robot sending 2 states a second, thinned by the server to every 8th: one every
        // 4 s. Between two of them the robot is still shown.
        let (mut app, mut srv) = ready();
        let mut st = RobotState {
            time_us: 1,
            joints: vec![0.0; 6],
            ee: Pose::default(),
            gripper: 1.0,
            flags: StatusFlags::default(),
        };
        st.flags.following = true;
        for k in 0..3u64 {
            let t = 10_000 + k * 4_000_000;
            serve(
                &mut app,
                &mut srv,
                t,
                channel::STATE,
                Message::RobotState(st.clone()),
            );
            app.tick(t);
        }
        let last = 10_000 + 8_000_000;
        app.tick(last + 3_500_000);
        assert!(!app.status().robot_silent);
        assert_eq!(app.status().robot_flags, vec!["following"]);
        app.tick(last + 12_500_000);
        assert!(app.status().robot_silent);
    }

    #[test]
    fn a_long_bye_text_is_cut_to_what_a_close_frame_holds() {
        let (mut app, mut srv) = ready();
        let text = "é".repeat(66); // 132 bytes
        let bye = Message::Bye {
            reason: ByeReason::Timeout,
            text: text.clone(),
        };
        serve(&mut app, &mut srv, 10_000, channel::CONTROL, bye);
        app.tick(10_000);
        let why = app.take_close_request().expect("a close request");
        assert!(why.len() <= CLOSE_REASON_MAX, "{} bytes", why.len());
        assert_eq!(why, "é".repeat(61));
        // And the server's link figures go with the session.
        assert_eq!(app.status().link.loss, None);
    }

    /// The server sends `m` on `ch`; its datagrams reach the client.
    fn serve(app: &mut App, srv: &mut Session, now: u64, ch: u8, m: Message) {
        srv.handle_timeout(Time(now));
        srv.send(ch, m).unwrap();
        while let Some(b) = srv.poll_transmit(Time(now)) {
            app.link().on_bytes(now, &b);
        }
    }

    /// One message the client sent.
    #[derive(Debug)]
    struct Sent {
        channel: u8,
        message: Message,
    }

    /// Every message in the datagrams the client queued (bundles unpacked, bare acks left out).
    fn drain(app: &mut App) -> Vec<Sent> {
        std::iter::from_fn(|| app.link().poll_transmit())
            .flat_map(|b| {
                let (channel, msgs) =
                    decode_datagram(&b).expect("the client sends valid datagrams");
                msgs.into_iter()
                    .map(move |(_, message)| Sent { channel, message })
            })
            .filter(|s| !matches!(s.message, Message::Ack | Message::Nack(_)))
            .collect()
    }

    /// Streams the right hand at 60 Hz (and the viewer pose) for `secs` through an uplink of
    /// `rate_bps` that queues without loss (TCP: a browser's WebSocket never refuses a
    /// send), 10 ms each way; returns, for the hand frames the server received in the last
    /// half of the run, their age on arrival (ms) and how many arrived.
    fn through_a_slow_uplink(pacing: bool, rate_bps: f64, secs: u64) -> (Vec<f64>, usize) {
        let (ages, n, _) = through_a_link(&Run::new(pacing, rate_bps, secs));
        (ages, n)
    }

    /// One run of [`through_a_link`].
    struct Run {
        pacing: bool,
        rate_bps: f64,
        secs: u64,
        /// Hand frames every this many microseconds.
        hand_period_us: u64,
        /// The server's datagrams reach the client this long after they leave (a page
        /// busy rendering handles them late).
        down_delay_us: fn(u64) -> u64,
        /// The page then reports its timers that late (less the path's 10 ms).
        lag_reported: bool,
        /// The socket has held bytes back before the run.
        narrow: bool,
        /// Bytes the kernel takes from the socket before the rest shows in
        /// `bufferedAmount` (`usize::MAX`: the queue is all in the network).
        kernel_buffer: usize,
        /// Thin the joints at the largest stride.
        thin_joints: bool,
        /// Send the viewer pose with the hand frames (an immersive session; a desktop
        /// page has none).
        viewer: bool,
    }

    impl Run {
        /// Hand frames at 60 Hz, 10 ms each way, a 16 KB send buffer in the kernel.
        fn new(pacing: bool, rate_bps: f64, secs: u64) -> Run {
            Run {
                pacing,
                rate_bps,
                secs,
                hand_period_us: 16_667,
                down_delay_us: |_| 10_000,
                lag_reported: false,
                narrow: false,
                kernel_buffer: 16 * 1024,
                thin_joints: true,
                viewer: true,
            }
        }
    }

    /// The `q` quantile of sorted `a` (nearest rank below).
    fn pct(a: &[f64], q: f64) -> f64 {
        a[((a.len() - 1) as f64 * q) as usize]
    }

    /// An immersive session ([`Run::new`], paced) behind `rate_bps` for `secs`: the hand
    /// frames' ages in the second half (sorted), their count and the link's figures, printed.
    fn immersive(rate_bps: f64, secs: u64) -> (Vec<f64>, usize, LinkView) {
        let (ages, n, app) = through_a_link(&Run::new(true, rate_bps, secs));
        let st = app.status().link;
        eprintln!(
            "XR {:.0} kb/s, {secs} s: {n} frames in the second half, p50 {:.0} ms, p95 {:.0} ms; {st:?}",
            rate_bps / 1e3,
            pct(&ages, 0.5),
            pct(&ages, 0.95)
        );
        (ages, n, st)
    }

    /// [`through_a_slow_uplink`] as `run` says; also returns the client.
    fn through_a_link(run: &Run) -> (Vec<f64>, usize, App) {
        let &Run {
            pacing,
            rate_bps,
            secs,
            hand_period_us,
            down_delay_us,
            lag_reported,
            narrow,
            kernel_buffer,
            thin_joints,
            viewer,
        } = run;
        let state = |t: u64| RobotState {
            time_us: t,
            joints: vec![0.0; 6],
            ee: Pose {
                position: [0.4, 0.0, 0.3],
                orientation: [0.0, 1.0, 0.0, 0.0],
            },
            gripper: 1.0,
            flags: StatusFlags::default(),
        };
        let (mut app, mut srv) = ready();
        app.pacing = pacing;
        app.thin_joints = thin_joints;
        if narrow {
            // the socket has held bytes back before: the uplink is known to be narrow
            app.set_send_backlog(SEND_BACKLOG_NARROW + 1);
        }
        // (leaves the bottleneck, arrives, bytes)
        let mut up: VecDeque<(u64, u64, Vec<u8>)> = VecDeque::new();
        let mut down: VecDeque<(u64, Vec<u8>)> = VecDeque::new();
        let mut free_at = 0u64;
        let mut ages = Vec::new();
        let end = secs * 1_000_000;
        let mut next_hand = 10_000u64;
        let mut t = 10_000u64;
        while t < end {
            if t >= next_hand {
                next_hand += hand_period_us;
                let pose = farhand_protocol::message::Pose {
                    position: [0.0, 1.6, 0.0],
                    orientation: [0.0, 0.0, 0.0, 1.0],
                };
                if viewer {
                    app.viewer(t, pose);
                }
                let x = (t as f32 / 1e6).sin() * 0.1;
                app.hand_frame(t, hand::synthetic_hand(t, [x, 1.0, -0.3], false));
            }
            app.tick(t);
            while let Some(b) = app.link().poll_transmit() {
                // 66 bytes of TCP/IP and WebSocket framing per message
                let start = free_at.max(t);
                free_at = start + ((b.len() + 66) as f64 * 8.0 / rate_bps * 1e6) as u64;
                up.push_back((free_at, free_at + 10_000, b));
            }
            let queued: usize = up
                .iter()
                .filter(|(leaves, _, _)| *leaves > t)
                .map(|(_, _, b)| b.len() + 66)
                .sum();
            app.set_send_backlog(queued.saturating_sub(kernel_buffer) as u64);
            if lag_reported && t.is_multiple_of(100_000) {
                app.set_page_lag(t, down_delay_us(t).saturating_sub(10_000));
            }
            while up.front().is_some_and(|(_, at, _)| *at <= t) {
                let (_, _, b) = up.pop_front().unwrap();
                srv.handle_input(Time(t), &b);
            }
            srv.handle_timeout(Time(t));
            if t.is_multiple_of(1_000_000) {
                // the server's link figures once a second (its keepalive)
                let ls = srv.link_stats(0.0);
                srv.send(channel::STATS, Message::LinkStats(ls)).unwrap();
            }
            if t.is_multiple_of(33_000) {
                // the claimed robot's state at 30 Hz (which carries the acks)
                srv.send(channel::STATE, Message::RobotState(state(t)))
                    .unwrap();
            }
            while let Some(e) = srv.poll_event() {
                if let farhand_protocol::session::Event::Message {
                    message: Message::HandFrame(f),
                    ..
                } = e
                    && t >= end / 2
                {
                    ages.push((t - f.time_us) as f64 / 1000.0);
                }
            }
            while let Some(b) = srv.poll_transmit(Time(t)) {
                down.push_back((t + down_delay_us(t), b));
            }
            while down.front().is_some_and(|(at, _)| *at <= t) {
                let (_, b) = down.pop_front().unwrap();
                app.link().on_bytes(t, &b);
            }
            t += 1_000;
        }
        let n = ages.len();
        ages.sort_by(f64::total_cmp);
        (ages, n, app)
    }

    #[test]
    fn hand_frames_are_thinned_when_the_uplink_queues_them() {
        let mut figures = Vec::new();
        for rate in [1e6, 100e3, 45e3] {
            let (plain, n_plain) = through_a_slow_uplink(false, rate, 30);
            let (paced, n_paced) = through_a_slow_uplink(true, rate, 30);
            eprintln!(
                "{:.0} kb/s: unpaced {n_plain} frames, age p50 {:.0} p95 {:.0} ms; paced {n_paced}, p50 {:.0} p95 {:.0} ms",
                rate / 1e3,
                pct(&plain, 0.5),
                pct(&plain, 0.95),
                pct(&paced, 0.5),
                pct(&paced, 0.95)
            );
            figures.push((n_plain, pct(&plain, 0.5), n_paced, pct(&paced, 0.95)));
        }
        // A fast path keeps every frame (measured 900 of 900 in the last 15 s, 14 ms).
        let (n_plain, _, n_paced, p95) = figures[0];
        assert_eq!(n_paced, n_plain);
        assert!(p95 < 30.0, "{p95} ms");
        // Slow paths: unpaced, every frame waits behind the earlier ones (measured 10 s at
        // 100 kb/s, 17 s at 45 kb/s); paced, fewer frames arrive fresh (measured 225 at 32 ms,
        // 149 at p95 114 ms).
        for (i, bound) in [(1, 150.0), (2, 250.0)] {
            let (_, plain_p50, n_paced, p95) = figures[i];
            assert!(plain_p50 > 5_000.0, "{i}: unpaced p50 {plain_p50} ms");
            assert!(p95 < bound, "{i}: paced p95 {p95} ms");
            assert!(n_paced >= 100, "{i}: {n_paced} frames");
        }
    }

    #[test]
    fn joints_are_thinned_when_even_the_largest_stride_queues() {
        // A desktop page (about 17 frames a second, joints and all, no viewer pose) behind
        // 16 kb/s: at every 8th frame the stream still needs about what the link carries,
        // so the queue only grows (it did, to a p50 of 10 s, before the overload stride) and
        // only fewer frames drain it; with the joints on every 4th frame sent it drains at
        // every 8th frame, and more frames arrive fresh.
        let desktop = |rate_bps, thin_joints| Run {
            hand_period_us: 59_000,
            viewer: false,
            thin_joints,
            ..Run::new(true, rate_bps, 60)
        };
        let (whole, n_whole, _) = through_a_link(&desktop(16e3, false));
        let (thinned, n, app) = through_a_link(&desktop(16e3, true));
        let st = app.status();
        eprintln!(
            "16 kb/s: joints on every frame {n_whole} frames in the last 30 s, p50 {:.0} ms; thinned {n}, p50 {:.0} p95 {:.0} ms, {:?}",
            pct(&whole, 0.5),
            pct(&thinned, 0.5),
            pct(&thinned, 0.95),
            st.link
        );
        // measured: 147 frames, p50 143 ms; thinned 255, p50 83 ms, p95 177 ms
        assert!(n > n_whole * 3 / 2, "{n} against {n_whole} frames");
        assert!(
            pct(&thinned, 0.95) < 500.0,
            "p95 {} ms",
            pct(&thinned, 0.95)
        );
        assert!(n >= 200, "{n} frames");
        let thin = st.link.hand_joints_thinned;
        assert!(
            thin > 0 && thin < st.hand_frames_sent,
            "{thin} of {}",
            st.hand_frames_sent
        );
        // where the largest stride is not reached, every frame keeps its joints
        let (_, _, app) = through_a_link(&desktop(45e3, true));
        assert_eq!(
            app.status().link.hand_joints_thinned,
            0,
            "{:?}",
            app.status().link
        );
    }

    #[test]
    fn viewer_poses_are_thinned_with_the_joints() {
        // An immersive session (60 Hz, joints and the headset pose) behind 24 kb/s: at the
        // largest stride with the joints thinned, the headset pose on every frame sent still
        // kept the queue growing (measured: p50 5.2 s, p95 7.5 s in the last 30 s); sent only
        // with the frames that keep their joints, it drains.
        let (ages, n, st) = immersive(24e3, 60);
        // measured: 242 frames, p50 49 ms, p95 136-170 ms; 299 headset poses not sent
        assert!(pct(&ages, 0.95) < 500.0, "p95 {} ms", pct(&ages, 0.95));
        assert!(n >= 150, "{n} frames");
        assert!(st.viewer_poses_thinned > 0, "{st:?}");
        assert!(st.hand_joints_thinned > 0, "{st:?}");
        // where the largest stride is not reached, every period's headset pose goes
        let (_, _, app) = through_a_link(&Run::new(true, 1e6, 10));
        assert_eq!(app.status().link.viewer_poses_thinned, 0);
    }

    #[test]
    fn an_uplink_too_slow_for_the_largest_stride_is_not_probed_into() {
        // An immersive session behind 16 kb/s for two minutes: the first seconds, before the
        // stream is paced, leave a queue that drains for a minute or more; the pacer's
        // minimum RTT windows (15-30 s) once took that queue for the path's delay and probed
        // back to every frame into it (measured: p50 38 s in the last minute, stride 1 at 60
        // s); now it stays at the largest stride until the queue is gone.
        let (ages, _, st) = immersive(16e3, 120);
        // measured: 480 frames, p50 84 ms, p95 199 ms (546, 616 ms and 7.4 s, the queue's
        // last seconds, before the overload stride drained the first seconds' backlog)
        assert!(pct(&ages, 0.5) < 2_000.0, "p50 {} ms", pct(&ages, 0.5));
        assert_eq!(st.hand_stride, HAND_MAX_STRIDE, "{st:?}");
    }

    #[test]
    fn an_uplink_too_slow_for_thinned_frames_gets_fewer_rather_than_a_growing_queue() {
        // An immersive session behind 12 kb/s for two minutes: every 8th frame with the
        // joints and headset pose thinned is still more than the link carries, and the queue
        // grew for as long as the session ran (measured: p50 27.8 s, p95 28.9 s in the last
        // minute); past that stride the pacer halves the rate again while the queue grows.
        let (ages, n, _) = immersive(12e3, 120);
        // measured: 301 frames, p50 177 ms, p95 2.5 s (the pacer's probes back to every 8th
        // frame, each of which queues a few seconds before it is undone)
        assert!(pct(&ages, 0.5) < 1_000.0, "p50 {} ms", pct(&ages, 0.5));
        assert!(pct(&ages, 0.95) < 5_000.0, "p95 {} ms", pct(&ages, 0.95));
        assert!(n >= 100, "{n} frames");
    }

    #[test]
    fn a_slow_page_on_a_fast_link_is_not_paced() {
        // A page rendering slowly handles the server's acks late: its RTT rises from 20 ms
        // to 300 ms after 3 s, but its socket never holds bytes back and its timers run as
        // late as the acks are handled, so nothing is paced, at 60 Hz nor at 6 Hz.
        for (period, frames) in [(16_667, 1200), (166_667, 120)] {
            let (_, _, app) = through_a_link(&Run {
                hand_period_us: period,
                down_delay_us: |t| if t < 3_000_000 { 10_000 } else { 290_000 },
                lag_reported: true,
                ..Run::new(true, 1e6, 20)
            });
            let st = app.status();
            assert_eq!(st.link.hand_stride, 1, "{:?}", st.link);
            assert_eq!(st.link.hand_frames_paced, 0, "{:?}", st.link);
            assert!(!st.link.uplink_narrow, "{:?}", st.link);
            assert!(st.link.page_lag_ms >= 270.0, "{:?}", st.link);
            assert_eq!(st.hand_frames_sent, frames);
        }
        // Nor once the uplink has been seen narrow: the pacer judges the RTT less the
        // page's lateness.
        let (_, _, app) = through_a_link(&Run {
            down_delay_us: |t| if t < 3_000_000 { 10_000 } else { 290_000 },
            lag_reported: true,
            narrow: true,
            ..Run::new(true, 1e6, 20)
        });
        let st = app.status();
        assert_eq!(st.link.hand_stride, 1, "{:?}", st.link);
        assert_eq!(st.link.hand_frames_paced, 0, "{:?}", st.link);
        // Without its lateness the RTT alone would have been taken for a queue.
        let (_, _, app) = through_a_link(&Run {
            down_delay_us: |t| if t < 3_000_000 { 10_000 } else { 290_000 },
            ..Run::new(true, 1e6, 20)
        });
        assert!(app.status().link.uplink_narrow);
    }

    #[test]
    fn a_queue_in_the_network_is_found_by_the_rtt() {
        // The bytes wait in the network and the kernel, never in `bufferedAmount` (as
        // measured in Chromium behind a narrow link): the RTT beyond the page's lateness
        // arms the pacer.
        let deep = |pacing| Run {
            kernel_buffer: usize::MAX,
            lag_reported: true,
            ..Run::new(pacing, 45e3, 30)
        };
        let (plain, _, _) = through_a_link(&deep(false));
        let (paced, n, app) = through_a_link(&deep(true));
        let st = app.status();
        eprintln!(
            "45 kb/s, queue in the network: unpaced p50 {:.0} ms; paced {n} frames, p50 {:.0} p95 {:.0} ms, {:?}",
            pct(&plain, 0.5),
            pct(&paced, 0.5),
            pct(&paced, 0.95),
            st.link
        );
        assert!(
            pct(&plain, 0.5) > 5_000.0,
            "unpaced p50 {}",
            pct(&plain, 0.5)
        );
        assert!(
            st.link.uplink_narrow && st.link.send_backlog_max == 0,
            "{:?}",
            st.link
        );
        assert!(
            pct(&paced, 0.95) < 500.0,
            "paced p95 {} ms",
            pct(&paced, 0.95)
        );
        assert!(n >= 100, "{n} frames");
    }

    #[test]
    fn a_paced_page_that_makes_few_frames_keeps_them_all() {
        // 6 hand frames a second over an uplink that has held bytes back once, the RTT then
        // rising to 300 ms: the pacer stretches the frame interval, and a page making frames
        // slower than the stretched rate still sends every one (counting frames would
        // send every n-th of them).
        let (_, n, app) = through_a_link(&Run {
            hand_period_us: 166_667,
            down_delay_us: |t| if t < 3_000_000 { 10_000 } else { 290_000 },
            narrow: true,
            ..Run::new(true, 1e6, 20)
        });
        let st = app.status();
        assert!(
            st.link.hand_stride > 1,
            "the pacer did not react: {:?}",
            st.link
        );
        assert_eq!(st.hand_frames_sent, 120, "{:?}", st.link);
        // the last 10 s at 6 Hz (a frame either way at the window's edge)
        assert!((59..=61).contains(&n), "{n} frames");
    }

    #[test]
    fn viewer_poses_go_on_their_channel_at_most_at_the_hand_rate() {
        let mut app = ready_app();
        let pose = |x: f32| farhand_protocol::message::Pose {
            position: [x, 1.6, 0.0],
            orientation: [0.0, 0.0, 0.0, 1.0],
        };
        // 120 Hz for half a second: about 30 go out at 60 Hz.
        for k in 0..60u64 {
            app.viewer(10_000 + k * 8_333, pose(k as f32 * 0.001));
        }
        app.viewer(600_000, pose(f32::NAN));
        let sent: Vec<Sent> = drain(&mut app)
            .into_iter()
            .filter(|s| matches!(s.message, Message::ViewerPose(_)))
            .collect();
        assert!(
            (28..=31).contains(&sent.len()),
            "{} viewer poses",
            sent.len()
        );
        assert!(sent.iter().all(|s| s.channel == channel::VIEWER));
        let Message::ViewerPose(v) = &sent[1].message else {
            panic!()
        };
        assert!((v.pose.position[1] - 1.6).abs() < 1e-4);
        assert!(v.time_us > 10_000);
    }

    #[test]
    fn typed_command_goes_out_and_feedback_is_shown() {
        let (mut app, mut srv) = ready();
        app.say(
            10,
            Transcript {
                text: "move 10 cm left".into(),
                is_final: true,
                source: TranscriptSource::Typed,
                confidence: 1.0,
            },
        )
        .unwrap();
        let f = drain(&mut app);
        assert!(matches!(&f[0].message, Message::SpeechText(s) if s.text == "move 10 cm left"));
        assert_eq!(f[0].channel, channel::COMMAND);
        let fb = Feedback {
            time_us: 0,
            heard: "move 10 cm left".into(),
            gesture: None,
            understood: true,
            instruction: Some(Instruction::move_by(
                Direction::Named(NamedDir::Left),
                10.0,
                Unit::Cm,
            )),
            reason: String::new(),
            confidence: 0.93,
        };
        serve(
            &mut app,
            &mut srv,
            20,
            channel::COMMAND,
            Message::Feedback(fb),
        );
        app.tick(21);
        let st = app.status();
        assert!(st.connected);
        assert_eq!(st.robot.as_deref(), Some("sim-1"));
        assert_eq!(st.heard.as_deref(), Some("move 10 cm left"));
        let fv = st.feedback.unwrap();
        assert_eq!(fv.text, "[move, left, 10, cm]");
        assert_eq!(fv.confidence, 0.93);
    }

    #[test]
    fn not_understood_is_said_so() {
        let (mut app, mut srv) = ready();
        let fb = Feedback {
            time_us: 0,
            heard: "blah".into(),
            gesture: None,
            understood: false,
            instruction: None,
            reason: String::new(),
            confidence: 0.2,
        };
        serve(
            &mut app,
            &mut srv,
            20,
            channel::COMMAND,
            Message::Feedback(fb),
        );
        app.tick(21);
        assert_eq!(app.status().feedback.unwrap().text, "not understood");
        assert_eq!(describe(&Instruction::simple(Op::Stop)), "[stop, -, -, -]");
    }

    #[test]
    fn the_robots_refusal_is_shown_as_it_said_it() {
        let (mut app, mut srv) = ready();
        let reason = "the robot refused move up 40 cm: target [394.0, 0.0, 689.9] mm is outside the workspace box";
        let fb = Feedback {
            time_us: 0,
            heard: String::new(),
            gesture: None,
            understood: false,
            instruction: Some(Instruction::move_by(
                Direction::Named(NamedDir::Up),
                40.0,
                Unit::Cm,
            )),
            reason: reason.into(),
            confidence: 1.0,
        };
        serve(
            &mut app,
            &mut srv,
            20,
            channel::COMMAND,
            Message::Feedback(fb),
        );
        app.tick(21);
        let fv = app.status().feedback.unwrap();
        assert!(!fv.understood);
        assert_eq!(fv.text, reason);
    }

    #[test]
    fn robot_state_updates_pose_path_and_flags() {
        let (mut app, mut srv) = ready();
        for (k, y) in [0.0f32, 0.05, 0.10].iter().enumerate() {
            let s = RobotState {
                time_us: k as u64,
                joints: vec![0.1; 6],
                ee: Pose {
                    position: [0.45, *y, 0.3],
                    orientation: [0.0, 0.0, 0.0, 1.0],
                },
                gripper: 1.0,
                flags: StatusFlags {
                    following: true,
                    ..Default::default()
                },
            };
            serve(
                &mut app,
                &mut srv,
                30 + k as u64,
                channel::STATE,
                Message::RobotState(s),
            );
        }
        app.tick(31);
        let st = app.status();
        let ee = st.ee_mm.unwrap();
        assert!((ee[1] - 100.0).abs() < 0.2, "{ee:?}");
        assert_eq!(st.robot_flags, vec!["following"]);
        let mut out = Vec::new();
        app.scene(&mut out);
        let actual = out
            .iter()
            .filter(|i| i.color == crate::scene::colors::ACTUAL)
            .count();
        assert_eq!(actual, 2);
    }

    #[test]
    fn desktop_keys_drive_the_hand_and_stream_hand_frames() {
        let mut app = ready_app();
        app.tick(1_000_000);
        assert!(
            drain(&mut app).iter().all(|f| f.channel != channel::HAND),
            "idle hand is silent"
        );
        let before = app.desktop.pos;
        app.key("KeyA", true);
        for i in 1..=30 {
            app.tick(1_000_000 + i * 16_667);
        }
        app.key("KeyA", false);
        let after = app.desktop.pos;
        assert!(after.distance(before) > 0.1, "{before} -> {after}");
        let hands = drain(&mut app)
            .into_iter()
            .filter(|f| f.channel == channel::HAND)
            .count();
        assert!((25..=31).contains(&hands), "{hands}");
        assert!(app.status().driving);
        let mut out = Vec::new();
        app.scene(&mut out);
        assert!(
            out.iter()
                .any(|i| i.color == crate::scene::colors::COMMANDED)
        );
    }

    #[test]
    fn replay_drives_the_hand_then_stops() {
        let mut app = ready_app();
        let r = Replay::parse("0,0,1.0,-0.8\n0.5,0.1,1.0,-0.8\n").unwrap();
        app.start_replay(0, r);
        app.tick(250_000);
        let palm = app.hands[1].as_ref().unwrap().palm.position;
        // synthetic hand palm sits a little ahead of the given point; x follows the replay
        assert!((palm[0] - 0.05).abs() < 0.02, "{palm:?}");
        assert!(app.status().replaying);
        app.tick(700_000);
        assert!(!app.status().replaying);
    }

    #[test]
    fn calibration_by_record_sends_four_samples() {
        let mut app = ready_app();
        app.calibrate();
        assert!(!app.calibrate_record(0), "no hand yet");
        for k in 0..4 {
            let f = hand::synthetic_hand(k, [k as f32 * 0.1, 1.0, -0.5], false);
            app.hand_frame(k, f);
            assert!(app.calibrate_record(k));
        }
        let samples: Vec<_> = drain(&mut app)
            .into_iter()
            .filter_map(|f| match f.message {
                Message::CalibrationSample(s) => Some(s),
                _ => None,
            })
            .collect();
        assert_eq!(samples.len(), 4);
        assert_eq!(app.status().calibration, CalibState::Waiting);
    }

    #[test]
    fn modes_parse_and_ar_hides_hands() {
        assert_eq!(Mode::parse("immersive-ar"), Some(Mode::ImmersiveAr));
        assert_eq!(Mode::parse("vr"), None);
        let mut app = ready_app();
        app.set_mode(Mode::ImmersiveAr);
        assert!(!app.show_hands);
        let json = serde_json::to_value(app.status()).unwrap();
        assert_eq!(json["mode"], "immersive-ar");
        assert!(json["link"].get("rtt_ms").is_some());
    }

    #[test]
    fn each_hand_streams_on_its_own_channel() {
        let mut app = ready_app();
        let left = |t| HandFrame {
            hand: Hand::Left,
            ..hand::synthetic_hand(t, [-0.2, 1.0, -0.5], false)
        };
        for k in 0..10u64 {
            let t = 100_000 + k * 20_000;
            app.hand_frame(t, hand::synthetic_hand(t, [0.2, 1.0, -0.5], false));
            app.hand_frame(t, left(t));
        }
        let sent = drain(&mut app);
        assert!(
            sent.iter()
                .all(|s| !matches!(&s.message, Message::HandFrame(h) if h.hand == Hand::Left)),
            "the left hand is not streamed unless asked"
        );
        app.stream_left = true;
        for k in 10..20u64 {
            let t = 100_000 + k * 20_000;
            app.hand_frame(t, hand::synthetic_hand(t, [0.2, 1.0, -0.5], false));
            app.hand_frame(t, left(t));
        }
        let hands: Vec<(u8, Hand)> = drain(&mut app)
            .into_iter()
            .filter_map(|s| match s.message {
                Message::HandFrame(h) => Some((s.channel, h.hand)),
                _ => None,
            })
            .collect();
        let on = |ch| hands.iter().filter(|h| h.0 == ch).count();
        assert_eq!(on(channel::HAND), 10, "{hands:?}");
        assert_eq!(on(channel::HAND_LEFT), 10, "{hands:?}");
        assert!(
            hands
                .iter()
                .all(|&(ch, h)| (ch == channel::HAND) == (h == Hand::Right))
        );
    }

    #[test]
    fn link_figures_from_both_ends() {
        let (mut app, mut srv) = ready();
        let st = app.status();
        assert_eq!(
            st.link.client_rtt_ms,
            Some(0.001),
            "the Welcome acked the Hello after 1 us"
        );
        assert_eq!(
            st.link.rtt_ms,
            Some(0.001),
            "the client's own until the server reports"
        );
        let theirs = farhand_protocol::message::LinkStats {
            rtt_ms: 40.0,
            loss: 0.02,
            wire_bps: 8_000.0,
            fitted: 4,
            retransmitted: 2,
            corrupt: 1,
            host_delay_ms: 0.0,
        };
        serve(
            &mut app,
            &mut srv,
            50,
            channel::STATS,
            Message::LinkStats(theirs),
        );
        app.tick(1_000_000);
        let st = app.status();
        assert_eq!(st.link.rtt_ms, Some(40.0));
        assert_eq!((st.link.fitted, st.link.retransmitted), (4, 2));
        assert_eq!(st.link.loss, Some(0.02));
        assert!(
            st.link.client_wire_bps.is_some_and(|b| b > 0.0),
            "{:?}",
            st.link
        );
        let json = serde_json::to_value(&st).unwrap();
        for k in [
            "rtt_ms",
            "loss",
            "fitted",
            "retransmitted",
            "wire_bps",
            "connects",
            "resumes",
            "phase",
            "client_rtt_ms",
            "client_retransmitted",
            "client_fitted",
            "client_corrupt",
            "client_duplicates",
            "client_bad_frames",
            "client_wire_bps",
        ] {
            assert!(
                json["link"].get(k).is_some(),
                "{k} missing from {}",
                json["link"]
            );
        }
    }
}
