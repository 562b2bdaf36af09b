//! Fusion of timed speech and gesture events (Du et al., section V and Table 1 rows 3-4).
//!
//! ```text
//!  push_speech(SpeechText @ t0) ── parser ──> Ready ───────────────────────────────> output queue
//!                                        └──> NeedsPoint: deictic word at t_d ≈ t0 + k · word_us
//!                                             pending until t_d + window
//!  push_gesture(GestureText [t_s, t_e]) ──> buffer (bounded); open palm held >= hold -> pause,
//!                                           fist -> close (gesture-only commands)
//!  bind: the unused pointing gesture nearest t_d, distance 0 inside [t_s, t_e], at most window:
//!        - at once when one contains t_d,
//!        - otherwise when poll(now) passes t_d + window (nearest one, or "which direction?")
//!  poll(now) -> Option<FusedOutput>        poll_timeout() -> next deadline
//! ```
//!
//! Sans-IO: every time is an argument in the sender's clock (the clock of `SpeechText::time_us`
//! and `GestureText::start_us`), nothing is read from a clock. A deictic command is never answered
//! with a guessed direction: it waits until the window has closed and then says which direction is
//! missing. "Follow my hand" produces a `follow` instruction and sets [`Fuser::is_following`]
//! until `stop_follow` or `stop`; the motion itself comes from the hand stream, not from here.

use std::collections::VecDeque;
use std::sync::Arc;

use farhand_protocol::message::{Feedback, GestureText, Instruction, Op, Source, SpeechText};
use serde::{Deserialize, Serialize};

use crate::IntentError;
use crate::corpus::SplitMix64;
use crate::parser::{IntentParser, IntentResult, Outcome, Pending, WHICH_DIRECTION};

/// Parameters of the fuser.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FusionParams {
    /// Half-width of the binding window around the deictic word, microseconds.
    pub window_us: u64,
    /// Assumed time per spoken word, used to place the deictic word inside the utterance.
    pub word_us: u64,
    /// Lowest confidence of a pointing gesture that may be bound.
    pub min_point_confidence: f32,
    /// Lowest confidence of a gesture-only command.
    pub min_command_confidence: f32,
    /// Lowest speech-recogniser confidence of a transcript that is parsed at all.
    pub min_speech_confidence: f32,
    /// How long an open palm must be held to pause, microseconds.
    pub palm_hold_us: u64,
    /// Labels of pointing gestures.
    pub point_labels: Vec<String>,
    /// Labels of the open palm (pause).
    pub palm_labels: Vec<String>,
    /// Labels of the fist (close the gripper).
    pub fist_labels: Vec<String>,
    /// Most gestures buffered.
    pub max_gestures: usize,
    /// Most utterances waiting for a gesture.
    pub max_pending: usize,
}

impl Default for FusionParams {
    fn default() -> Self {
        FusionParams {
            window_us: 1_500_000,
            word_us: 330_000,
            min_point_confidence: 0.5,
            min_command_confidence: 0.7,
            min_speech_confidence: 0.3,
            palm_hold_us: 500_000,
            point_labels: vec!["point".into(), "pointing".into()],
            palm_labels: vec!["open_palm".into(), "palm".into(), "paper".into()],
            fist_labels: vec!["fist".into(), "rock".into()],
            max_gestures: 64,
            max_pending: 16,
        }
    }
}

impl FusionParams {
    /// Checks the parameters.
    pub fn check(&self) -> Result<(), IntentError> {
        if self.window_us == 0 || self.window_us > 10_000_000 {
            return Err(IntentError::InvalidParam(
                "window_us must be 1 us to 10 s".into(),
            ));
        }
        if self.word_us > 2_000_000 {
            return Err(IntentError::InvalidParam(
                "word_us must be at most 2 s".into(),
            ));
        }
        if !(0.0..=1.0).contains(&self.min_point_confidence)
            || !(0.0..=1.0).contains(&self.min_command_confidence)
            || !(0.0..=1.0).contains(&self.min_speech_confidence)
        {
            return Err(IntentError::InvalidParam(
                "confidences must be in [0, 1]".into(),
            ));
        }
        if self.max_gestures == 0
            || self.max_gestures > 4096
            || self.max_pending == 0
            || self.max_pending > 1024
        {
            return Err(IntentError::InvalidParam(
                "buffer sizes must be 1 to 4096".into(),
            ));
        }
        Ok(())
    }
}

/// One answer of the fuser.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FusedOutput {
    /// Time of the utterance (or gesture start) it answers, sender clock.
    pub time_us: u64,
    /// The transcript, for speech.
    pub heard: Option<String>,
    /// The gesture label bound or acted on.
    pub gesture: Option<String>,
    /// Speech, gesture or fused.
    pub source: Source,
    /// The result.
    pub result: IntentResult,
}

impl FusedOutput {
    /// The instruction to send to the robot, when understood.
    pub fn instruction(&self) -> Option<Instruction> {
        self.result.to_instruction(self.source)
    }

    /// The feedback for the operator.
    pub fn feedback(&self) -> Feedback {
        self.result.to_feedback(
            self.time_us,
            self.heard.as_deref().unwrap_or(""),
            self.gesture.as_deref(),
            self.source,
        )
    }
}

#[derive(Debug, Clone)]
struct Waiting {
    time_us: u64,
    heard: String,
    at_us: u64,
    pending: Pending,
}

#[derive(Debug, Clone)]
struct Buffered {
    g: GestureText,
    used: bool,
}

/// The speech + gesture fuser of one operator.
#[derive(Debug, Clone)]
pub struct Fuser {
    parser: Arc<IntentParser>,
    params: FusionParams,
    gestures: VecDeque<Buffered>,
    waiting: VecDeque<Waiting>,
    out: VecDeque<FusedOutput>,
    following: bool,
}

/// The op of a gesture-only command, if the gesture is one.
pub fn gesture_command(params: &FusionParams, g: &GestureText) -> Option<Op> {
    if g.confidence < params.min_command_confidence || g.end_us < g.start_us {
        return None;
    }
    if params.palm_labels.contains(&g.label) && g.end_us - g.start_us >= params.palm_hold_us {
        return Some(Op::Pause);
    }
    if params.fist_labels.contains(&g.label) {
        return Some(Op::Close);
    }
    None
}

impl Fuser {
    /// A fuser over a shared parser.
    pub fn new(parser: Arc<IntentParser>, params: FusionParams) -> Result<Self, IntentError> {
        params.check()?;
        Ok(Fuser {
            parser,
            params,
            gestures: VecDeque::new(),
            waiting: VecDeque::new(),
            out: VecDeque::new(),
            following: false,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &FusionParams {
        &self.params
    }

    /// True between a `follow` and a `stop_follow` (or `stop`).
    pub fn is_following(&self) -> bool {
        self.following
    }

    fn emit(&mut self, o: FusedOutput) {
        if o.result.understood {
            match o.result.op {
                Some(Op::Follow) => self.following = true,
                Some(Op::StopFollow | Op::Stop) => self.following = false,
                _ => {}
            }
        }
        // An instruction understood while a move waits for its pointing gesture goes first,
        // so the waiting move is cancelled, never run after it ("move it 5 cm this way",
        // "stop", then a point: the move must not follow the stop).
        let superseding = o.result.understood && o.result.op.is_some() && o.source != Source::Fused;
        let cancelled: Vec<Waiting> = if superseding {
            self.waiting.drain(..).collect()
        } else {
            Vec::new()
        };
        let op = o.result.op;
        self.out.push_back(o);
        for w in cancelled {
            let mut result = w.pending.bind(None);
            result.understood = false;
            result.dir = None;
            result.reason = Some(match op {
                Some(op) => format!("cancelled: {op} came before the pointing gesture"),
                None => "cancelled".into(),
            });
            self.out.push_back(FusedOutput {
                time_us: w.time_us,
                heard: Some(w.heard),
                gesture: None,
                source: Source::Speech,
                result,
            });
        }
    }

    /// Feeds a transcript. Interim (non-final) transcripts are ignored.
    pub fn push_speech(&mut self, s: &SpeechText) {
        if !s.is_final {
            return;
        }
        if s.confidence.is_nan() || s.confidence < self.params.min_speech_confidence {
            let c = if s.confidence.is_nan() {
                0.0
            } else {
                f64::from(s.confidence)
            };
            self.emit(FusedOutput {
                time_us: s.time_us,
                heard: Some(s.text.clone()),
                gesture: None,
                source: Source::Speech,
                result: IntentResult::rejected(None, c, "I did not hear that clearly"),
            });
            return;
        }
        match self.parser.analyse_text(&s.text) {
            Outcome::Ready(result) => self.emit(FusedOutput {
                time_us: s.time_us,
                heard: Some(s.text.clone()),
                gesture: None,
                source: Source::Speech,
                result,
            }),
            Outcome::NeedsPoint(pending) => {
                let words = s.text.split_whitespace().count().max(1);
                let k = pending.deictic_at * (words - 1) as f64;
                // (saturating: a transcript stamped near the end of the clock overflowed)
                let at_us = s
                    .time_us
                    .saturating_add((k * self.params.word_us as f64) as u64);
                if self.waiting.len() >= self.params.max_pending
                    && let Some(old) = self.waiting.pop_front()
                {
                    self.finish(old, None);
                }
                let w = Waiting {
                    time_us: s.time_us,
                    heard: s.text.clone(),
                    at_us,
                    pending,
                };
                self.waiting.push_back(w);
                self.try_bind_now();
            }
        }
    }

    /// Feeds a recognised gesture.
    pub fn push_gesture(&mut self, g: &GestureText) {
        if let Some(op) = gesture_command(&self.params, g) {
            let mut r = IntentResult::rejected(Some(op), f64::from(g.confidence), "");
            r.understood = true;
            r.reason = None;
            self.emit(FusedOutput {
                time_us: g.start_us,
                heard: None,
                gesture: Some(g.label.clone()),
                source: Source::Gesture,
                result: r,
            });
        }
        if self.is_point(g) {
            if self.gestures.len() >= self.params.max_gestures {
                self.gestures.pop_front();
            }
            self.gestures.push_back(Buffered {
                g: g.clone(),
                used: false,
            });
            self.try_bind_now();
        }
    }

    fn is_point(&self, g: &GestureText) -> bool {
        g.dir.is_some()
            && g.confidence >= self.params.min_point_confidence
            && g.end_us >= g.start_us
            && self.params.point_labels.contains(&g.label)
    }

    /// Distance from time `t` to a gesture's interval (0 inside).
    fn distance(g: &GestureText, t: u64) -> u64 {
        if t < g.start_us {
            g.start_us - t
        } else {
            t.saturating_sub(g.end_us)
        }
    }

    /// The nearest unused pointing gesture within the window of `t`.
    fn nearest(&self, t: u64) -> Option<(usize, u64)> {
        self.gestures
            .iter()
            .enumerate()
            .filter(|(_, b)| !b.used)
            .map(|(i, b)| (i, Self::distance(&b.g, t)))
            .filter(|&(_, d)| d <= self.params.window_us)
            .min_by_key(|&(i, d)| (d, i))
    }

    fn try_bind_now(&mut self) {
        let mut k = 0;
        while k < self.waiting.len() {
            let t = self.waiting[k].at_us;
            match self.nearest(t) {
                Some((gi, 0)) => {
                    let w = self.waiting.remove(k).expect("index checked");
                    self.finish(w, Some(gi));
                }
                _ => k += 1,
            }
        }
    }

    fn finish(&mut self, w: Waiting, gesture: Option<usize>) {
        let (dir, label) = match gesture.and_then(|i| self.gestures.get_mut(i)) {
            Some(b) => {
                b.used = true;
                (b.g.dir, Some(b.g.label.clone()))
            }
            None => (None, None),
        };
        let result = w.pending.bind(dir);
        let source = if label.is_some() {
            Source::Fused
        } else {
            Source::Speech
        };
        debug_assert!(label.is_some() || result.reason.as_deref() == Some(WHICH_DIRECTION));
        self.emit(FusedOutput {
            time_us: w.time_us,
            heard: Some(w.heard),
            gesture: label,
            source,
            result,
        });
    }

    /// Advances to `now`: answers utterances whose window has closed, then returns the next
    /// output. Call until `None`.
    pub fn poll(&mut self, now: u64) -> Option<FusedOutput> {
        let mut k = 0;
        while k < self.waiting.len() {
            let w = &self.waiting[k];
            if now >= w.at_us.saturating_add(self.params.window_us) {
                let best = self.nearest(w.at_us).map(|(i, _)| i);
                let w = self.waiting.remove(k).expect("index checked");
                self.finish(w, best);
            } else {
                k += 1;
            }
        }
        // forget gestures too old to be bound to anything still to come
        let horizon = now.saturating_sub(self.params.window_us.saturating_mul(8));
        while self.gestures.front().is_some_and(|b| b.g.end_us < horizon) {
            self.gestures.pop_front();
        }
        self.out.pop_front()
    }

    /// The earliest time at which [`Fuser::poll`] has something new to do, if any.
    pub fn poll_timeout(&self) -> Option<u64> {
        self.waiting
            .iter()
            .map(|w| w.at_us.saturating_add(self.params.window_us))
            .min()
    }
}

/// Figures of a scripted fusion run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FusionReport {
    /// Episodes played.
    pub episodes: usize,
    /// Deictic utterances with a pointing gesture.
    pub with_gesture: usize,
    /// ... of which bound to their own gesture.
    pub bound_right: usize,
    /// ... bound to another episode's gesture.
    pub bound_wrong: usize,
    /// ... answered without a gesture.
    pub missed: usize,
    /// Deictic utterances without a gesture.
    pub without_gesture: usize,
    /// ... answered "which direction?".
    pub asked_direction: usize,
    /// Named-direction moves with a decoy pointing gesture, answered with the named direction.
    pub decoys_ignored: usize,
    /// Named-direction moves with a decoy.
    pub decoys: usize,
    /// Gesture-only commands (palm, fist) answered with the right op.
    pub gesture_commands_right: usize,
    /// Gesture-only commands played.
    pub gesture_commands: usize,
    /// Share of deictic utterances (with or without a gesture) given the right binding.
    pub binding_accuracy: f64,
}

const DEICTIC_SAYINGS: &[&str] = &[
    "move 5 cm in this direction",
    "move it ten centimetres this way",
    "go that way about 3 cm",
    "uh could you move it like two centimetres over there",
    "push it 4 cm in that direction please",
    "move two inches where I'm pointing",
    "slide it 15 millimetres this way",
    "okay move the gripper three centimetres that way",
];

const NAMED_SAYINGS: &[(&str, farhand_protocol::message::NamedDir)] = &[
    (
        "move 5 cm to the left",
        farhand_protocol::message::NamedDir::Left,
    ),
    (
        "move it up two centimetres",
        farhand_protocol::message::NamedDir::Up,
    ),
    (
        "go forward 10 mm",
        farhand_protocol::message::NamedDir::Forward,
    ),
];

/// Plays a scripted stream of speech and gesture events with realistic timing jitter through a
/// [`Fuser`] and counts how often the right gesture is bound to the right utterance.
///
/// Timing model per episode: speaking rate 0.22-0.45 s per word; the pointing gesture is centred
/// on the deictic word with N(0, 350 ms) jitter (clipped to ±1.2 s) and lasts 0.3-1.5 s; the
/// gesture message arrives 30-150 ms after the gesture ends, the final transcript 0.3-1.2 s
/// after the utterance ends; the next episode starts 0.8-4 s after the previous one ended.
/// Events are delivered in arrival order and the fuser is polled every 50 ms.
pub fn simulate(
    parser: Arc<IntentParser>,
    params: &FusionParams,
    seed: u64,
    episodes: usize,
) -> Result<FusionReport, IntentError> {
    use farhand_protocol::message::{Direction, TranscriptSource};
    if episodes > 1_000_000 {
        return Err(IntentError::InvalidParam(
            "at most 1,000,000 episodes".into(),
        ));
    }
    let mut r = SplitMix64::new(seed);
    #[derive(Clone)]
    enum Kind {
        Pointed([f32; 3]),
        Unpointed,
        Decoy(farhand_protocol::message::NamedDir),
        Palm,
        Fist,
    }
    enum Ev {
        S(SpeechText),
        G(GestureText),
    }
    let mut events: Vec<(u64, usize, Ev)> = Vec::new();
    let mut kinds: Vec<(u64, Kind)> = Vec::new();
    let mut t: u64 = 1_000_000;
    for e in 0..episodes {
        let roll = r.unit();
        let rate = 0.22 + r.unit() * 0.23;
        let point_dir = |r: &mut SplitMix64| {
            let v = [r.normal() as f32, r.normal() as f32, r.normal() as f32];
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-6);
            [v[0] / n, v[1] / n, v[2] / n]
        };
        let (text, kind) = if roll < 0.65 {
            (r.pick(DEICTIC_SAYINGS), Kind::Pointed(point_dir(&mut r)))
        } else if roll < 0.75 {
            (r.pick(DEICTIC_SAYINGS), Kind::Unpointed)
        } else if roll < 0.87 {
            let (s, d) = r.pick(NAMED_SAYINGS);
            (s, Kind::Decoy(d))
        } else if roll < 0.94 {
            ("", Kind::Palm)
        } else {
            ("", Kind::Fist)
        };
        let id = t;
        kinds.push((id, kind.clone()));
        let words: Vec<&str> = text.split_whitespace().collect();
        let speech_end = t + (words.len() as f64 * rate * 1e6) as u64;
        let deictic_word = words
            .iter()
            .position(|w| matches!(*w, "this" | "that" | "over" | "where"))
            .unwrap_or(words.len() / 2);
        let t_d = t + (deictic_word as f64 * rate * 1e6) as u64;
        let gesture = |label: &str, dir: Option<[f32; 3]>, centre: u64, r: &mut SplitMix64| {
            let dur = (0.3 + r.unit() * 1.2) * 1e6;
            let jitter = (r.normal() * 0.35).clamp(-1.2, 1.2) * 1e6;
            let c = centre as f64 + jitter;
            let start = (c - dur / 2.0).max(0.0) as u64;
            let end = (c + dur / 2.0).max(0.0) as u64;
            let g = GestureText {
                start_us: start,
                end_us: end,
                label: label.into(),
                confidence: 0.8 + 0.2 * r.unit() as f32,
                dir,
            };
            let arrive = end + 30_000 + (r.unit() * 120_000.0) as u64;
            (arrive, g)
        };
        match &kind {
            Kind::Pointed(d) => {
                let (a, g) = gesture("point", Some(*d), t_d, &mut r);
                events.push((a, e, Ev::G(g)));
            }
            Kind::Decoy(_) => {
                let d = point_dir(&mut r);
                let (a, g) = gesture("point", Some(d), t_d, &mut r);
                events.push((a, e, Ev::G(g)));
            }
            Kind::Palm => {
                let (a, mut g) = gesture("open_palm", None, t, &mut r);
                g.end_us =
                    g.start_us + params.palm_hold_us + 100_000 + (r.unit() * 500_000.0) as u64;
                events.push((a.max(g.end_us + 30_000), e, Ev::G(g)));
            }
            Kind::Fist => {
                let (a, g) = gesture("fist", None, t, &mut r);
                events.push((a, e, Ev::G(g)));
            }
            Kind::Unpointed => {}
        }
        if !text.is_empty() {
            let arrive = speech_end + 300_000 + (r.unit() * 900_000.0) as u64;
            events.push((
                arrive,
                e,
                Ev::S(SpeechText {
                    time_us: t,
                    text: text.into(),
                    is_final: true,
                    source: TranscriptSource::Speech,
                    confidence: 0.9,
                }),
            ));
        }
        t = speech_end.max(t + 1_500_000) + 800_000 + (r.unit() * 3_200_000.0) as u64;
    }
    events.sort_by_key(|(a, e, _)| (*a, *e));
    let mut f = Fuser::new(parser, params.clone())?;
    let mut outs: Vec<FusedOutput> = Vec::new();
    let mut now = 0u64;
    let end = events.last().map_or(0, |e| e.0) + params.window_us * 4;
    let mut it = events.into_iter().peekable();
    while now <= end {
        while let Some((a, _, _)) = it.peek() {
            if *a > now {
                break;
            }
            if let Some((_, _, ev)) = it.next() {
                match ev {
                    Ev::S(s) => f.push_speech(&s),
                    Ev::G(g) => f.push_gesture(&g),
                }
            }
        }
        while let Some(o) = f.poll(now) {
            outs.push(o);
        }
        now += 50_000;
    }
    let mut rep = FusionReport {
        episodes,
        with_gesture: 0,
        bound_right: 0,
        bound_wrong: 0,
        missed: 0,
        without_gesture: 0,
        asked_direction: 0,
        decoys_ignored: 0,
        decoys: 0,
        gesture_commands_right: 0,
        gesture_commands: 0,
        binding_accuracy: 0.0,
    };
    let close = |a: [f32; 3], b: [f32; 3]| {
        (a[0] - b[0]).abs() < 1e-4 && (a[1] - b[1]).abs() < 1e-4 && (a[2] - b[2]).abs() < 1e-4
    };
    for (id, kind) in &kinds {
        let speech = outs.iter().find(|o| o.time_us == *id && o.heard.is_some());
        let gest = outs
            .iter()
            .find(|o| o.source == Source::Gesture && o.time_us.abs_diff(*id) < 2_000_000);
        match kind {
            Kind::Pointed(d) => {
                rep.with_gesture += 1;
                match speech.map(|o| (o.result.understood, o.result.dir)) {
                    Some((true, Some(Direction::Vector(v)))) if close(v, *d) => {
                        rep.bound_right += 1
                    }
                    Some((true, Some(Direction::Vector(_)))) => rep.bound_wrong += 1,
                    _ => rep.missed += 1,
                }
            }
            Kind::Unpointed => {
                rep.without_gesture += 1;
                if speech.is_some_and(|o| {
                    !o.result.understood && o.result.reason.as_deref() == Some(WHICH_DIRECTION)
                }) {
                    rep.asked_direction += 1;
                }
            }
            Kind::Decoy(nd) => {
                rep.decoys += 1;
                if speech.is_some_and(|o| {
                    o.result.understood && o.result.dir == Some(Direction::Named(*nd))
                }) {
                    rep.decoys_ignored += 1;
                }
            }
            Kind::Palm | Kind::Fist => {
                rep.gesture_commands += 1;
                let want = if matches!(kind, Kind::Palm) {
                    Op::Pause
                } else {
                    Op::Close
                };
                if gest.is_some_and(|o| o.result.understood && o.result.op == Some(want)) {
                    rep.gesture_commands_right += 1;
                }
            }
        }
    }
    let deictic = rep.with_gesture + rep.without_gesture;
    rep.binding_accuracy = (rep.bound_right + rep.asked_direction) as f64 / deictic.max(1) as f64;
    Ok(rep)
}
