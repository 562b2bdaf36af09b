//! From one utterance (and optionally a pointing direction) to an [`IntentResult`]: the
//! classifier's decision, the rejection rules and the slots each op needs.
//!
//! ```text
//!  text ─> slots::analyse ─> nothing heard / too few known words / question ───────> rejected
//!                │           classify: ood, or confidence < min_confidence ─────────> rejected
//!                │           cut-off or negated sentence (unless stop/pause) ───────> rejected
//!                │           taken back, repeated, two ops in its clauses ("close the
//!                │           gripper and go home"), "open the door", follow without
//!                │           follow words, carry on with a direction ──────────────> rejected
//!                ▼
//!           op slots:  move   = one distance (limits) + one direction | deictic ─> NeedsPoint
//!                      rotate = one angle (limits) + cw/ccw (left = ccw, right = cw)
//!                      others = no slots
//!                ▼
//!          Outcome::Ready(result) | Outcome::NeedsPoint(Pending) ─bind(pointing ray)─> result
//! ```

use farhand_protocol::message::{
    Direction, Feedback, Instruction, MAX_REASON, MAX_TEXT, NamedDir, Op, Source, Unit,
};
use farhand_protocol::truncate_utf8;
use serde::{Deserialize, Serialize};

use crate::IntentError;
use crate::model::Model;
use crate::slots::{Analysis, Limits, Quantity, analyse, fmt_val};

/// Words that stop the robot even when the classifier is unsure (see [`IntentParser::parse`]).
pub const STOP_WORDS: &[&str] = &["stop", "halt", "freeze", "abort", "emergency", "estop"];

/// Words of which a follow instruction needs one ("follow", "track", "copy", "mirror"), or
/// else one of [`FOLLOW_PHRASES`].
const FOLLOW_CUES: &[&str] = &[
    "follow",
    "following",
    "track",
    "tracking",
    "copy",
    "copying",
    "mirror",
    "mirroring",
    "mimic",
    "mimicking",
    "imitate",
    "imitating",
    "shadow",
    "shadowing",
];

/// Phrases that ask to follow the hand without a follow word.
const FOLLOW_PHRASES: &[&[&str]] = &[
    &["come", "with", "me"],
    &["keep", "up", "with"],
    &["move", "with", "my"],
    &["move", "like", "my"],
    &["stick", "with", "my", "hand"],
    &["stick", "to", "my", "hand"],
    &["what", "my", "hand", "does"],
    &["where", "my", "hand", "goes"],
    &["go", "where", "i", "go"],
];

/// Words after a follow word that name what to follow: the operator or their hand.
const FOLLOW_OBJECTS: &[&str] = &[
    "me",
    "my",
    "hand",
    "hands",
    "finger",
    "fingers",
    "palm",
    "movements",
    "movement",
    "motion",
    "motions",
    "lead",
    "along",
    "it",
    "mode",
    "please",
    "now",
    "again",
    "ok",
    "okay",
    "then",
    "right",
    "left",
    "you",
    "closely",
    "carefully",
    "what",
    "where",
    "how",
    "whatever",
    "everything",
    "exactly",
];

/// A follow word followed by something other than the operator ("follow the recipe",
/// "track my package") asks for nothing the robot does.
fn follow_object_is_the_hand(words: &[String]) -> bool {
    let Some(k) = words.iter().position(|w| FOLLOW_CUES.contains(&w.as_str())) else {
        return true;
    };
    let after = &words[k + 1..words.len().min(k + 4)];
    match after.first().map(String::as_str) {
        None => true,
        Some("my" | "the" | "your") => after[1..].iter().any(|w| {
            matches!(
                w.as_str(),
                "hand"
                    | "hands"
                    | "finger"
                    | "fingers"
                    | "palm"
                    | "movements"
                    | "movement"
                    | "motion"
                    | "motions"
                    | "lead"
                    | "right"
                    | "left"
            )
        }),
        Some(w) => FOLLOW_OBJECTS.contains(&w),
    }
}

/// Words one of which a carry-on needs ("play the video" is none).
const RESUME_WORDS: &[&str] = &[
    "carry",
    "continue",
    "resume",
    "go",
    "keep",
    "proceed",
    "unpause",
    "restart",
    "ahead",
    "on",
    "back",
    "again",
    "resuming",
    "continuing",
];

/// What a carry-on may not have for its object ("continue the presentation").
const NOT_MOTION: &[&str] = &[
    "video",
    "presentation",
    "slides",
    "slide",
    "talking",
    "talk",
    "story",
    "music",
    "song",
    "movie",
    "meeting",
    "email",
    "reading",
    "work",
    "typing",
    "writing",
    "tell",
    "explaining",
    "lecture",
    "show",
    "game",
    "recipe",
];

/// Whether `words` contain `phrase` as consecutive words.
fn contains_phrase(words: &[String], phrase: &[&str]) -> bool {
    words.windows(phrase.len()).enumerate().any(|(at, w)| {
        w.iter().zip(phrase).all(|(a, b)| a == b)
            // "come with me" ends the request ("come with me to lunch" is another)
            && (phrase != ["come", "with", "me"]
                || words.get(at + 3).is_none_or(|n| {
                    matches!(n.as_str(), "please" | "now" | "ok" | "okay" | "robot" | "then")
                }))
    })
}

/// Whether the utterance opens by naming its unit: "in millimetres, ...", "using
/// centimetres, ..." (not "inch it forward 2", not the filler "mm, move left 5").
fn unit_said_first(words: &[String]) -> bool {
    matches!(words.first().map(String::as_str), Some("in" | "using"))
        && words.get(1).is_some_and(|w| {
            matches!(
                w.as_str(),
                "millimeter" | "centimeter" | "meter" | "inch" | "foot" | "feet"
            )
        })
}

/// Words a plain "open" may have beside it ("open it", "could you open the gripper
/// please"): with no other word, a half open the classifier reads is an open.
const PLAIN_OPEN: &[&str] = &[
    "open", "it", "the", "gripper", "claw", "hand", "jaws", "fingers", "robot", "your", "please",
    "now", "up", "ok", "okay", "can", "could", "would", "you", "release", "go", "ahead", "and",
    "just",
];

/// Words that make an open a half open whatever the classifier read.
const STRONG_PARTIAL: &[&str] = &[
    "half",
    "halfway",
    "partway",
    "partially",
    "partly",
    "ajar",
    "semi",
    "crack",
];

/// Words that make a half open an open ("open it wide").
const FULL_OPEN: &[&str] = &["wide", "fully", "completely", "entirely", "all"];

/// Words that say part of the way, which a half open needs one of.
const PARTIAL_CUES: &[&str] = &[
    "half",
    "halfway",
    "halfways",
    "partway",
    "partially",
    "partly",
    "part",
    "bit",
    "little",
    "slightly",
    "tiny",
    "touch",
    "crack",
    "somewhat",
    "smidge",
    "tad",
    "middle",
    "mid",
    "semi",
    "some",
    "fraction",
    "quarter",
    "quarters",
    "third",
    "ajar",
    "somewhere",
    "between",
];

/// Clause words that only say how or where to stay ("nice and slowly", "hold it there"): such
/// a clause is no second instruction.
const MANNER: &[&str] = &[
    "slow",
    "slowly",
    "gently",
    "carefully",
    "smoothly",
    "steadily",
    "steady",
    "easy",
    "nice",
    "softly",
    "go",
    "hold",
    "stay",
    "keep",
    "it",
    "there",
    "please",
    "now",
    "still",
    "firmly",
    "<deictic>",
    "on",
    "tight",
    "tightly",
    "wait",
    "try",
    "again",
];

/// The reason given when a deictic command gets no pointing gesture.
pub const WHICH_DIRECTION: &str = "which direction? point while you speak";

/// The understood (or not) instruction, as printed by `farhand intent` and in JSON Lines:
/// `{"understood", "op", "dir", "val", "unit", "confidence", "reason"}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IntentResult {
    /// True when an instruction may be sent.
    pub understood: bool,
    /// The op (also set when a known op lacks a slot, e.g. a move without a direction).
    pub op: Option<Op>,
    /// A direction name or a vector from a gesture; null where the op takes none.
    pub dir: Option<Direction>,
    /// The value in `unit`; null where the op takes none.
    pub val: Option<f32>,
    /// Unit of `val`.
    pub unit: Option<Unit>,
    /// Calibrated confidence of the op in `[0, 1]`.
    pub confidence: f32,
    /// Why it was not understood (null when understood).
    pub reason: Option<String>,
}

impl IntentResult {
    /// A rejection.
    pub fn rejected(op: Option<Op>, confidence: f64, reason: impl Into<String>) -> Self {
        IntentResult {
            understood: false,
            op,
            dir: None,
            val: None,
            unit: None,
            confidence: confidence as f32,
            reason: Some(reason.into()),
        }
    }

    /// The instruction to send, when understood.
    pub fn to_instruction(&self, source: Source) -> Option<Instruction> {
        if !self.understood {
            return None;
        }
        Some(Instruction {
            op: self.op?,
            dir: self.dir,
            val: self.val,
            unit: self.unit,
            source,
            confidence: self.confidence,
            path: Vec::new(),
        })
    }

    /// A short human description: "move 10 cm left", or the reason it was not understood.
    pub fn describe(&self) -> String {
        match (self.understood, self.op) {
            (true, Some(op)) => {
                let mut s = op.name().to_string();
                if let (Some(v), Some(u)) = (self.val, self.unit) {
                    s.push_str(&format!(" {} {}", fmt_val(f64::from(v)), u));
                }
                match self.dir {
                    Some(Direction::Named(d)) => s.push_str(&format!(" {d}")),
                    Some(Direction::Vector(v)) => {
                        s.push_str(&format!(" [{:.2}, {:.2}, {:.2}]", v[0], v[1], v[2]))
                    }
                    None => {}
                }
                s
            }
            _ => format!(
                "not understood: {}",
                self.reason.as_deref().unwrap_or("no reason")
            ),
        }
    }

    /// The feedback message for the operator (texts truncated to the wire limits).
    pub fn to_feedback(
        &self,
        time_us: u64,
        heard: &str,
        gesture: Option<&str>,
        source: Source,
    ) -> Feedback {
        Feedback {
            time_us,
            heard: truncate_utf8(heard, MAX_TEXT).to_string(),
            gesture: gesture
                .map(|g| truncate_utf8(g, farhand_protocol::message::MAX_LABEL).to_string()),
            understood: self.understood && self.op.is_some(),
            instruction: self.to_instruction(source),
            reason: truncate_utf8(&self.describe(), MAX_REASON).to_string(),
            confidence: self.confidence,
        }
    }
}

/// Parameters of the parser.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ParseParams {
    /// Lowest calibrated confidence accepted.
    pub min_confidence: f64,
    /// Smallest share of the utterance's words (classifier tokens) the vocabulary must know.
    pub min_known_fraction: f64,
    /// Safety limits.
    pub limits: Limits,
}

impl Default for ParseParams {
    fn default() -> Self {
        ParseParams {
            min_confidence: 0.6,
            min_known_fraction: 0.5,
            limits: Limits::default(),
        }
    }
}

impl ParseParams {
    /// Checks the parameters.
    pub fn check(&self) -> Result<(), IntentError> {
        if !(0.0..=1.0).contains(&self.min_confidence)
            || !(0.0..=1.0).contains(&self.min_known_fraction)
        {
            return Err(IntentError::InvalidParam(
                "min_confidence and min_known_fraction must be in [0, 1]".into(),
            ));
        }
        self.limits.check()
    }
}

/// A command that needs a pointing gesture for its direction.
#[derive(Debug, Clone, PartialEq)]
pub struct Pending {
    /// The result with everything but the direction.
    pub partial: IntentResult,
    /// Position of the deictic word as a fraction of the utterance (0 = first word, 1 = last).
    pub deictic_at: f64,
}

impl Pending {
    /// Completes the command with a pointing direction (robot base frame), or rejects it with
    /// "which direction?" when there is none or it is not a usable vector.
    pub fn bind(&self, pointing: Option<[f32; 3]>) -> IntentResult {
        let unit = pointing.and_then(|v| {
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            (n.is_finite() && n > 1e-6).then(|| [v[0] / n, v[1] / n, v[2] / n])
        });
        match unit {
            Some(u) => IntentResult {
                understood: true,
                dir: Some(Direction::Vector(u)),
                reason: None,
                ..self.partial.clone()
            },
            None => IntentResult {
                understood: false,
                reason: Some(WHICH_DIRECTION.into()),
                ..self.partial.clone()
            },
        }
    }
}

/// The parser's answer to one utterance.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Complete (understood or rejected).
    Ready(IntentResult),
    /// Needs a pointing gesture.
    NeedsPoint(Pending),
}

/// The speech parser: a trained [`Model`] plus rejection rules and limits.
#[derive(Debug, Clone)]
pub struct IntentParser {
    model: Model,
    params: ParseParams,
}

/// The committed model, embedded at compile time.
pub const EMBEDDED_MODEL: &str = include_str!("../models/intent.json");

impl Default for IntentParser {
    /// The committed model with default parameters (parses the embedded JSON: build it once).
    fn default() -> Self {
        IntentParser::embedded()
    }
}

impl IntentParser {
    /// A parser over `model`.
    pub fn new(model: Model, params: ParseParams) -> Result<Self, IntentError> {
        model.check()?;
        params.check()?;
        Ok(IntentParser { model, params })
    }

    /// The committed model (`models/intent.json`) with default parameters.
    pub fn embedded() -> Self {
        // the embedded file is produced by examples/train.rs and checked by the tests
        let model = Model::from_json(EMBEDDED_MODEL)
            .unwrap_or_else(|e| panic!("the embedded intent model is invalid: {e}"));
        IntentParser {
            model,
            params: ParseParams::default(),
        }
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The parameters.
    pub fn params(&self) -> &ParseParams {
        &self.params
    }

    /// Parses one utterance; a deictic command comes back as [`Outcome::NeedsPoint`].
    pub fn analyse_text(&self, text: &str) -> Outcome {
        let a = analyse(text);
        self.decide(&a)
    }

    /// Parses one utterance with an optional simultaneous pointing direction.
    ///
    /// Rejections come first (nothing heard, no known words, a question, out of domain, low
    /// confidence, cut off, negated or taken back, missing or conflicting slots, two
    /// instructions in one, a repetition, beyond the limits) with one exception: an utterance
    /// (not a question) with a word of [`STOP_WORDS`] becomes `stop` unless the classifier
    /// surely reads it as stop, pause or stop following (with the classifier's probability
    /// of `stop` as its confidence).
    pub fn parse(&self, text: &str, pointing: Option<[f32; 3]>) -> IntentResult {
        match self.analyse_text(text) {
            Outcome::Ready(r) => r,
            Outcome::NeedsPoint(p) => p.bind(pointing),
        }
    }

    /// Two different ops in the clauses of one utterance ("close the gripper and go home",
    /// "slow down, then follow my hand"): each clause between "and", "then", "also", "plus",
    /// "or", "before" and "after" is classified on its own, and two that are each surely an
    /// op, different ones, make two instructions in one. Quantities are single tokens by now,
    /// so "two and a half centimetres" is one clause; a clause that only says how ("nice and
    /// slowly") or where to stay ("and hold it there") is none.
    fn clause_ops(&self, features: &[String]) -> Option<(Op, Op)> {
        let mut ops: Vec<Op> = Vec::new();
        let separator = |f: &String| {
            matches!(
                f.as_str(),
                "and" | "then" | "also" | "plus" | "or" | "before" | "after"
            )
        };
        for clause in features.split(separator) {
            if clause.iter().all(|w| MANNER.contains(&w.as_str())) {
                continue;
            }
            let c = self.model.classify(clause);
            if let Some(op) = c.op
                && c.known_ngrams > 0
                && c.probability >= self.params.min_confidence
                && !ops.contains(&op)
            {
                ops.push(op);
            }
        }
        match ops.as_slice() {
            [first, second, ..] => Some((*first, *second)),
            _ => None,
        }
    }

    fn decide(&self, a: &Analysis) -> Outcome {
        use Outcome::Ready;
        if a.words.is_empty() {
            return Ready(IntentResult::rejected(None, 0.0, "nothing heard"));
        }
        let c = self.model.classify(&a.features);
        let p = c.probability;
        if c.known_ngrams == 0 {
            return Ready(IntentResult::rejected(None, 0.0, "no words I know"));
        }
        let known = a
            .features
            .iter()
            .filter(|f| self.model.tfidf.index_of(f).is_some())
            .count();
        if (known as f64) < self.params.min_known_fraction * a.features.len() as f64 {
            return Ready(IntentResult::rejected(
                None,
                p,
                "I only understood part of that",
            ));
        }
        if a.question {
            return Ready(IntentResult::rejected(
                None,
                p,
                "that sounds like a question, not a command",
            ));
        }
        // Safety net: an utterance that says "stop" (or "halt", "freeze", "abort",
        // "emergency") as a word of its own stops the robot, whatever else it says ("move
        // left 5 cm, stop!", "halt, move left"; a question is none: "why did you stop"), unless it is read, surely,
        // as pausing or ending follow mode ("stop following"). A false stop is harmless; a
        // missed one is not.
        let unsure = c.op.is_none() || p < self.params.min_confidence;
        // ("stop following" itself is no stop word; "stop following, stop!" has one)
        let free_stop = a.words.iter().enumerate().any(|(k, w)| {
            STOP_WORDS.contains(&w.as_str())
                && !a
                    .words
                    .get(k + 1)
                    .is_some_and(|n| FOLLOW_CUES.contains(&n.as_str()))
        });
        let stopping = match c.op {
            Some(Op::Stop | Op::Pause) => !unsure,
            Some(Op::StopFollow) => !unsure && !free_stop,
            _ => false,
        };
        if !stopping && free_stop {
            let p_stop = self.model.probabilities(&a.features)[Op::Stop as usize - 1];
            return Ready(IntentResult {
                understood: true,
                op: Some(Op::Stop),
                dir: None,
                val: None,
                unit: None,
                confidence: p_stop as f32,
                reason: None,
            });
        }
        let Some(op) = c.op else {
            return Ready(IntentResult::rejected(None, p, "not a robot command"));
        };
        // Open and half open split the classifier's belief on "open it gently": together
        // they are sure it opens, and the words say how far (below).
        let mut jointly = false;
        let (op, p) = match op {
            Op::Open | Op::HalfOpen if p < self.params.min_confidence => {
                let probs = self.model.probabilities(&a.features);
                let both = probs[Op::Open as usize - 1] + probs[Op::HalfOpen as usize - 1];
                jointly = both >= self.params.min_confidence;
                (op, if jointly { both } else { p })
            }
            _ => (op, p),
        };
        if p < self.params.min_confidence {
            return Ready(IntentResult::rejected(
                None,
                p,
                format!("not sure what you mean ({op}? {:.0}%)", p * 100.0),
            ));
        }
        // half open needs a word that says part of the way ("open it" alone is open: the
        // classifier reads it as half open for the many "open it a bit" it was trained on)
        let partial = a.words.iter().any(|w| PARTIAL_CUES.contains(&w.as_str()));
        let op = match op {
            Op::HalfOpen if !partial => {
                // a plain open, a wide one, or one only sure jointly ("open it gently")
                if a.words.iter().all(|w| PLAIN_OPEN.contains(&w.as_str()))
                    || a.words.iter().any(|w| FULL_OPEN.contains(&w.as_str()))
                    || jointly
                {
                    Op::Open
                } else if a
                    .words
                    .iter()
                    .any(|w| matches!(w.as_str(), "open" | "release"))
                {
                    // "open it a notch", "open it 10 percent": the classifier's reading stands
                    Op::HalfOpen
                } else {
                    return Ready(IntentResult::rejected(
                        Some(op),
                        p,
                        "how far open? say half open",
                    ));
                }
            }
            // "open the jaws partway": the classifier read open, the words say part of it
            Op::Open if a.words.iter().any(|w| STRONG_PARTIAL.contains(&w.as_str())) => {
                Op::HalfOpen
            }
            op => op,
        };
        if a.not_now && !matches!(op, Op::Stop | Op::Pause | Op::StopFollow) {
            return Ready(IntentResult::rejected(
                Some(op),
                p,
                "that sounds like later, not now: say it when it is to happen",
            ));
        }
        if a.reported && !matches!(op, Op::Stop | Op::Pause | Op::StopFollow) {
            return Ready(IntentResult::rejected(
                Some(op),
                p,
                "that sounds like what happened, not a command",
            ));
        }
        // "reset" alone, after a stop, means clear it to many operators, not drive home:
        // only a reset of the arm or its position is a home
        if op == Op::Home
            && a.words.iter().any(|w| w == "reset")
            && !a.words.iter().any(|w| {
                matches!(
                    w.as_str(),
                    "arm" | "robot" | "position" | "pose" | "home" | "start" | "origin"
                )
            })
        {
            return Ready(IntentResult::rejected(
                Some(op),
                p,
                "reset what? say resume to clear a stop, or go home",
            ));
        }
        if !matches!(op, Op::Stop | Op::Pause | Op::StopFollow) {
            let why = if a.relayed {
                Some("that sounds like someone else's words, not a command to the robot")
            } else if a.hypothetical {
                Some("that sounds like an example or a what-if, not a command")
            } else if a.by_hand {
                Some("that sounds like you will do it yourself")
            } else if a.conditional {
                Some(
                    "that sounds like a condition the robot cannot wait for: say it when it is to happen",
                )
            } else if a.foreign_undo && op == Op::Undo {
                Some("undo undoes the robot's last move, not that")
            } else {
                None
            };
            if let Some(why) = why {
                return Ready(IntentResult::rejected(Some(op), p, why));
            }
        }
        if op == Op::Close && a.close_means_near {
            return Ready(IntentResult::rejected(
                Some(op),
                p,
                "\"close\" as in near? say \"close the gripper\"",
            ));
        }
        let safety = matches!(op, Op::Stop | Op::Pause);
        if !safety && a.incomplete {
            return Ready(IntentResult::rejected(
                Some(op),
                p,
                "the sentence seems cut off",
            ));
        }
        if !safety && a.negated {
            return Ready(IntentResult::rejected(
                Some(op),
                p,
                "a negated command is not executed",
            ));
        }
        // ("cancel the last move" undoes; "move left, no wait, cancel that" takes back the
        // move, which never ran: undoing the instruction before it would move the arm)
        let takes_back = match op {
            Op::Stop | Op::Pause | Op::StopFollow => false,
            Op::Undo => a.withdraws_command,
            _ => true,
        };
        if a.withdrawn && takes_back {
            return Ready(IntentResult::rejected(
                Some(op),
                p,
                "that sounds taken back (no, cancel, scratch that): not executed",
            ));
        }
        if a.repeated && matches!(op, Op::Move | Op::Rotate) {
            return Ready(IntentResult::rejected(
                Some(op),
                p,
                "one move at a time: say it again to repeat it",
            ));
        }
        let two = match op {
            Op::Move | Op::Rotate => a.gripper_words,
            // a distance or an angle is a motion's ("drop it" alone is the gripper's)
            Op::Open | Op::Close | Op::HalfOpen => !a.quantities.is_empty(),
            _ => false,
        };
        if two {
            return Ready(IntentResult::rejected(
                Some(op),
                p,
                "one instruction at a time: I heard the gripper and a motion",
            ));
        }
        if !matches!(op, Op::Stop | Op::Pause | Op::StopFollow)
            && let Some((first, second)) = self.clause_ops(&a.features)
        {
            return Ready(IntentResult::rejected(
                Some(op),
                p,
                format!("one instruction at a time: I heard {first} and {second}"),
            ));
        }
        // "keep going left", "go forward", "keep going back": a move without a distance, not
        // carrying on, which could go some other way ("go ahead", normalised to "go on", and
        // "back to work" are carrying on)
        let idioms = a
            .words
            .windows(2)
            .filter(|w| w[0] == "back" && matches!(w[1].as_str(), "to" | "on" | "at" | "in"))
            .count();
        let directed = a.dirs.len() > idioms
            || a.deictic.is_some_and(|k| {
                !matches!(
                    a.words.get(k).map(String::as_str),
                    Some("there" | "here" | "over")
                )
            });
        let not_a_resume = !a.words.iter().any(|w| RESUME_WORDS.contains(&w.as_str()))
            || (a.words.iter().any(|w| NOT_MOTION.contains(&w.as_str()))
                && !a
                    .words
                    .windows(3)
                    .any(|w| w[0] == "back" && w[1] == "to" && w[2] == "work"));
        if op == Op::Resume && not_a_resume {
            return Ready(IntentResult::rejected(
                Some(op),
                p,
                "carry on with what? say \"carry on\"",
            ));
        }
        if op == Op::Resume && (directed || !a.rots.is_empty() || !a.quantities.is_empty()) {
            return Ready(IntentResult::rejected(
                Some(op),
                p,
                "carry on takes no direction: to move, say how far",
            ));
        }
        // following the hand needs words that say so ("my hand is getting tired" does not)
        let follow_words = a.words.iter().any(|w| FOLLOW_CUES.contains(&w.as_str()))
            || FOLLOW_PHRASES
                .iter()
                .any(|ph| contains_phrase(&a.words, ph));
        if op == Op::Follow && !(follow_words && follow_object_is_the_hand(&a.words)) {
            return Ready(IntentResult::rejected(
                Some(op),
                p,
                "to follow your hand, say \"follow my hand\"",
            ));
        }
        if a.foreign_object && matches!(op, Op::Open | Op::Close | Op::HalfOpen) {
            return Ready(IntentResult::rejected(
                Some(op),
                p,
                "only the gripper opens and closes here",
            ));
        }
        let ok = |dir, val: Option<f64>, unit| IntentResult {
            understood: true,
            op: Some(op),
            dir,
            val: val.map(|v| v as f32),
            unit,
            confidence: p as f32,
            reason: None,
        };
        let no = |reason: String| Ready(IntentResult::rejected(Some(op), p, reason));
        match op {
            Op::Move => {
                let q = match a.quantities.as_slice() {
                    [q] => *q,
                    // the unit said first, apart from its number ("in millimetres, move down
                    // 18"), and nothing vague
                    [] if a.bare_numbers.len() == 1
                        && a.bare_units.len() == 1
                        && a.bare_units[0].is_length()
                        && unit_said_first(&a.words)
                        && !a.vague =>
                    {
                        Quantity {
                            val: a.bare_numbers[0] * a.bare_unit_scales[0],
                            unit: a.bare_units[0],
                        }
                    }
                    [] if !a.bare_numbers.is_empty() => {
                        return no(format!(
                            "{} what? say mm, cm, m or inches",
                            fmt_val(a.bare_numbers[0])
                        ));
                    }
                    [] if a.vague => return no("how far exactly?".into()),
                    [] => return no("how far?".into()),
                    _ => return no("one move at a time, please".into()),
                };
                if !a.bare_numbers.is_empty() && !a.quantities.is_empty() {
                    return no("which distance? I heard more than one number".into());
                }
                if let Err(e) = self.params.limits.check_move(&q) {
                    return no(e);
                }
                let mut dirs = a.dirs.clone();
                dirs.dedup();
                match dirs.as_slice() {
                    [d] => Ready(ok(Some(Direction::Named(*d)), Some(q.val), Some(q.unit))),
                    [] if a.deictic.is_some() => {
                        let at = a.deictic.unwrap_or(0) as f64
                            / (a.words.len().saturating_sub(1)).max(1) as f64;
                        Outcome::NeedsPoint(Pending {
                            partial: IntentResult {
                                understood: false,
                                op: Some(op),
                                dir: None,
                                val: Some(q.val as f32),
                                unit: Some(q.unit),
                                confidence: p as f32,
                                reason: Some(WHICH_DIRECTION.into()),
                            },
                            deictic_at: at.clamp(0.0, 1.0),
                        })
                    }
                    [] if !a.rots.is_empty() => {
                        no("clockwise is for rotations: which direction?".into())
                    }
                    [] => no("which direction?".into()),
                    _ => no("one direction at a time, please".into()),
                }
            }
            Op::Rotate => {
                let q = match a.quantities.as_slice() {
                    [q] => *q,
                    [] if !a.bare_numbers.is_empty() => {
                        return no(format!("{} what? say degrees", fmt_val(a.bare_numbers[0])));
                    }
                    [] => return no("by how many degrees?".into()),
                    _ => return no("one rotation at a time, please".into()),
                };
                if !a.bare_numbers.is_empty() {
                    return no("which angle? I heard more than one number".into());
                }
                if let Err(e) = self.params.limits.check_rotate(&q) {
                    return no(e);
                }
                let mut rots = a.rots.clone();
                rots.dedup();
                let mut lr: Vec<NamedDir> = a
                    .dirs
                    .iter()
                    .filter_map(|d| match d {
                        NamedDir::Left => Some(NamedDir::Ccw),
                        NamedDir::Right => Some(NamedDir::Cw),
                        _ => None,
                    })
                    .collect();
                lr.dedup();
                let sense = match (rots.as_slice(), lr.as_slice()) {
                    ([r], []) => *r,
                    ([], [r]) => *r,
                    ([r], [s]) if r == s => *r,
                    ([], []) => return no("which way, clockwise or counterclockwise?".into()),
                    _ => return no("one rotation at a time, please".into()),
                };
                Ready(ok(
                    Some(Direction::Named(sense)),
                    Some(q.val),
                    Some(Unit::Deg),
                ))
            }
            _ => Ready(ok(None, None, None)),
        }
    }
}
