//! Slots: quantities with units, directions, deictic words, and the cues that make an utterance
//! not a command (questions, negations, half sentences).
//!
//! ```text
//!  normalised words  [move] [it] [two] [and] [a] [half] [centimeter] [this] [way]
//!        │ numbers::parse_number + unit word            │ deictic phrase table
//!        ▼                                              ▼
//!  Tok   Word(move) Word(it) Quantity(2.5 cm)           Deictic
//!        │                                              │
//!        ├── features for the classifier: "move it <num> <len> <deictic>"
//!        └── slots: quantities [2.5 cm], dirs [], deictic at word 6, cues {question, negated, ...}
//! ```
//!
//! Numbers and directions are replaced by class tokens (`<num>`, `<len>`, `<ang>`, `<dir>`,
//! `<rot>`, `<deictic>`) in the classifier's input, so the classifier learns the shape of a
//! command rather than particular values. Conversions go into the protocol's units: feet become
//! inches (x 12), radians and turns become degrees; [`Limits`] are checked in SI units and a value
//! beyond them is refused with a reason, never clipped.

use farhand_protocol::message::{NamedDir, Unit};
use serde::{Deserialize, Serialize};

use crate::IntentError;
use crate::normalize::normalize;
use crate::numbers::parse_number;

/// A value with its unit, converted into one of the protocol's units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quantity {
    /// The value in `unit`.
    pub val: f64,
    /// The unit.
    pub unit: Unit,
}

impl Quantity {
    /// The value in metres (lengths) or radians (angles).
    pub fn si(&self) -> f64 {
        self.val * self.unit.to_si()
    }
}

/// A unit word: the protocol unit it maps to and the factor into that unit.
fn unit_of(w: &str) -> Option<(Unit, f64)> {
    Some(match w {
        "mm" | "millimeter" => (Unit::Mm, 1.0),
        "cm" | "centimeter" => (Unit::Cm, 1.0),
        "m" | "meter" => (Unit::M, 1.0),
        "in" | "inch" => (Unit::In, 1.0),
        "foot" => (Unit::In, 12.0),
        "deg" | "degree" => (Unit::Deg, 1.0),
        "radian" => (Unit::Deg, 180.0 / core::f64::consts::PI),
        "turn" => (Unit::Deg, 360.0),
        _ => return None,
    })
}

/// Linear direction words; the second field is true for verbs that carry a direction ("raise").
fn dir_of(w: &str) -> Option<(NamedDir, bool)> {
    Some(match w {
        "left" => (NamedDir::Left, false),
        "right" => (NamedDir::Right, false),
        "up" | "higher" => (NamedDir::Up, false),
        "raise" | "lift" | "elevate" => (NamedDir::Up, true),
        "down" => (NamedDir::Down, false),
        "lower" | "drop" | "descend" => (NamedDir::Down, true),
        "forward" | "forth" | "front" => (NamedDir::Forward, false),
        "advance" => (NamedDir::Forward, true),
        "back" | "rear" => (NamedDir::Back, false),
        "retract" | "withdraw" | "retreat" => (NamedDir::Back, true),
        _ => return None,
    })
}

fn rot_of(w: &str) -> Option<NamedDir> {
    match w {
        "clockwise" | "cw" => Some(NamedDir::Cw),
        "counterclockwise" | "ccw" => Some(NamedDir::Ccw),
        _ => None,
    }
}

/// Words after which "up"/"down" is part of a phrasal verb, not a direction.
const PHRASAL: &[&str] = &[
    "speed", "slow", "hurry", "hold", "hang", "calm", "shut", "wake", "set", "pick", "give",
    "open", "close", "power", "wind", "back", "turn", "sit", "let", "cool", "step",
];

/// Deictic phrases: the direction comes from a pointing gesture.
const DEICTIC: &[&[&str]] = &[
    &["in", "the", "direction", "i", "am", "pointing"],
    &["the", "direction", "i", "am", "pointing"],
    &["in", "the", "direction", "i", "am", "pointing", "at"],
    &["the", "way", "i", "am", "pointing"],
    &["where", "i", "am", "pointing"],
    &["where", "i", "am", "pointing", "at"],
    &["where", "i", "point"],
    &["where", "i", "pointed"],
    &["where", "my", "finger", "is", "pointing"],
    &["where", "my", "finger", "points"],
    &["along", "my", "finger"],
    &["toward", "my", "finger"],
    &["in", "this", "direction"],
    &["in", "that", "direction"],
    &["this", "direction"],
    &["that", "direction"],
    &["this", "way"],
    &["that", "way"],
    &["thataway"],
    &["over", "there"],
    &["over", "here"],
    &["toward", "there"],
    &["toward", "here"],
    &["there"],
    &["here"],
    &["yonder"],
];

/// Words a sentence does not end with unless it was cut off.
const DANGLING: &[&str] = &[
    "the", "a", "an", "to", "by", "in", "of", "into", "toward", "about", "and", "or", "my", "your",
    "some", "with", "at", "from", "but", "around", "its", "is", "are", "very", "then", "than",
    "minus",
];

/// Words that make a sentence a question when they start it.
const QUESTION_START: &[&str] = &[
    "what", "why", "where", "when", "who", "whom", "whose", "which", "how", "did", "does", "is",
    "are", "was", "were", "has", "have", "had", "am", "isnt", "arent", "whats",
];

/// Words that seem vague amounts ("a bit", "a few").
const VAGUE: &[&str] = &[
    "bit", "little", "few", "several", "tad", "smidge", "lot", "bunch", "slightly", "somewhat",
    "more", "further",
];

/// What a gripper's "open"/"close" may have for its object after "the", "my", ...: the
/// gripper's own names, and the words that qualify it ("the robot hand").
const GRIPPER_NOUNS: &[&str] = &[
    "gripper",
    "claw",
    "claws",
    "hand",
    "hands",
    "jaw",
    "jaws",
    "finger",
    "fingers",
    "grip",
    "pincer",
    "pincers",
    "pincher",
    "pinchers",
    "tongs",
    "tool",
    "end",
    "effector",
    "robot",
    "robots",
    "robotic",
    "arm",
    "arms",
    "clamp",
    "clamps",
    "vice",
    "vise",
    "ee",
    "tip",
    "tips",
    "em",
    "manipulator",
    "grasp",
];

/// Words after "open the" / "close that" that are not an object ("open that up", "close
/// this gently", "open a little").
const NOT_AN_OBJECT: &[&str] = &[
    "up",
    "please",
    "now",
    "all",
    "fully",
    "wide",
    "halfway",
    "half",
    "again",
    "bit",
    "little",
    "tad",
    "way",
    "more",
    "quickly",
    "slowly",
    "gently",
    "right",
    "for",
    "tiny",
    "teeny",
    "wee",
    "touch",
    "smidge",
    "fraction",
    "hair",
    "rest",
    "whole",
    "last",
    "remaining",
    "lot",
    "crack",
    "notch",
    "sliver",
    "smidgen",
];

/// Words that may come straight after "open"/"close" (no determiner): the gripper's
/// objects, manners and amounts ("close it", "open up", "close on the cup", "open slowly");
/// any other word there is an object that is not the gripper ("open spotify", "close tab").
const AFTER_OPEN_CLOSE: &[&str] = &[
    "it",
    "them",
    "up",
    "please",
    "now",
    "fully",
    "wide",
    "halfway",
    "half",
    "all",
    "again",
    "slowly",
    "gently",
    "quickly",
    "completely",
    "partially",
    "partway",
    "slightly",
    "more",
    "back",
    "tight",
    "tightly",
    "firmly",
    "hard",
    "softly",
    "carefully",
    "on",
    "onto",
    "around",
    "over",
    "in",
    "to",
    "for",
    "and",
    "then",
    "ok",
    "okay",
    "right",
    "thanks",
    "thank",
    "down",
    "there",
    "here",
    "by",
    "some",
    "just",
    "immediately",
    "straight",
    "out",
    "off",
    "so",
    "if",
    "when",
    "while",
    "as",
    "till",
    "until",
    "with",
    "without",
    "yourself",
    "less",
    "little",
    "bit",
    "tad",
    "way",
    "shut",
    "open",
    "close",
    "enough",
    "very",
    "really",
    "quick",
    "fast",
    "is",
    "was",
    "wider",
    "tighter",
    "position",
    "together",
    "crack",
    "notch",
    "hair",
    "sliver",
    "em",
    "tiny",
];

/// Fraction words that, left before a quantity, make its value unclear.
const FRACTION_WORDS: &[(&str, f64)] = &[
    ("half", 0.5),
    ("quarter", 0.25),
    ("quarters", 0.25),
    ("third", 1.0 / 3.0),
    ("thirds", 1.0 / 3.0),
    ("fifth", 0.2),
    ("fifths", 0.2),
    ("sixth", 1.0 / 6.0),
    ("sixths", 1.0 / 6.0),
    ("eighth", 0.125),
    ("eighths", 0.125),
    ("tenth", 0.1),
    ("tenths", 0.1),
];

/// Things that open and close and are not the gripper: named within four words after
/// "open"/"close" they make its object foreign ("close the hand tracking window", "open all
/// the doors", "close the right tab").
const FOREIGN_NOUNS: &[&str] = &[
    "window",
    "windows",
    "tab",
    "tabs",
    "app",
    "apps",
    "application",
    "file",
    "files",
    "door",
    "doors",
    "settings",
    "dashboard",
    "menu",
    "page",
    "browser",
    "program",
    "drawer",
    "fridge",
    "account",
    "email",
    "mail",
    "document",
    "folder",
    "panel",
    "dialog",
    "popup",
    "session",
    "connection",
    "video",
    "stream",
    "gate",
    "valve",
    "curtains",
    "blinds",
    "eyes",
    "mouth",
    "book",
    "laptop",
    "terminal",
    "console",
    "chat",
    "meeting",
    "camera",
    "gap",
    "distance",
    "deal",
    "store",
    "shop",
];

/// Subjects that, before a past-tense motion verb, make a report of what happened.
const REPORT_SUBJECTS: &[&str] = &[
    "it",
    "that",
    "this",
    "he",
    "she",
    "they",
    "you",
    "we",
    "i",
    "arm",
    "robot",
    "gripper",
    "hand",
    "claw",
    "guy",
    "person",
    "operator",
    "someone",
    "somebody",
    "colleague",
    "one",
    "thing",
    "everything",
    "just",
    "has",
    "have",
    "had",
];

/// Command verbs that, after a report, start the command ("it moved too far, move back").
const IMPERATIVES: &[&str] = &[
    "move",
    "go",
    "rotate",
    "turn",
    "undo",
    "carry",
    "continue",
    "resume",
    "close",
    "open",
    "grab",
    "release",
    "lift",
    "raise",
    "lower",
    "bring",
    "shift",
    "slide",
    "push",
    "pull",
    "stop",
    "pause",
    "wait",
    "follow",
    "home",
    "calibrate",
    "nudge",
    "twist",
    "spin",
    "put",
    "take",
    "now",
];

/// Words that open a clause in which a past verb is no report ("where you stopped").
const CLAUSE_OPENERS: &[&str] = &[
    "where", "when", "after", "since", "before", "until", "till", "what", "as", "like", "how",
];

/// Past-tense motion verbs ("moved", "went", "rotated").
const PAST_MOTIONS: &[&str] = &[
    "moved", "went", "rotated", "turned", "shifted", "slid", "dropped", "lifted", "drifted",
    "jumped", "spun", "twisted", "opened", "stopped", "paused", "followed", "raised", "lowered",
    "pushed", "pulled", "nudged", "swung", "rolled", "tilted", "gone", "slipped",
];

/// Determiners that put an object after "open" or "close".
const DETERMINERS: &[&str] = &[
    "the", "a", "an", "that", "this", "those", "these", "my", "your", "its", "his", "her", "our",
    "their",
];

/// Whether "open"/"close"/"shut" at `i` has an object that is not the gripper ("open the
/// door", "close the window", "open a new tab"): within three words of the determiner no
/// gripper noun.
fn foreign_object(words: &[String], i: usize) -> bool {
    // (up to a preposition: "close it around the jar" names what it grasps)
    if words[i + 1..words.len().min(i + 5)]
        .iter()
        .take_while(|w| {
            !matches!(
                w.as_str(),
                "on" | "around" | "over" | "onto" | "at" | "in" | "above" | "into" | "round"
            )
        })
        .any(|w| FOREIGN_NOUNS.contains(&w.as_str()))
    {
        return true;
    }
    let mut j = i + 1;
    if words.get(j).is_some_and(|w| w == "up") {
        j += 1;
    }
    let Some(next) = words.get(j) else {
        return false;
    };
    if !DETERMINERS.contains(&next.as_str()) {
        // a word straight after: the gripper's own, a manner, an amount, or an object
        let known = AFTER_OPEN_CLOSE.contains(&next.as_str())
            || GRIPPER_NOUNS.contains(&next.as_str())
            || crate::numbers::is_number_word(next)
            || next.chars().all(|c| c.is_ascii_digit() || c == '.')
            || dir_of(next).is_some()
            || unit_of(next).is_some();
        return !known;
    }
    let Some(head) = words.get(j + 1) else {
        return false;
    };
    if NOT_AN_OBJECT.contains(&head.as_str()) {
        return false;
    }
    !words[j + 1..words.len().min(j + 4)]
        .iter()
        .any(|w| GRIPPER_NOUNS.contains(&w.as_str()))
}

/// Whether "close" between the words `prev` and `next` means near ("that's close", "too
/// close", "close to the cup", "close enough"), not the gripper's action.
fn close_is_near(prev: Option<&str>, next: Option<&str>) -> bool {
    // "so close the gripper", "that is, close it": an object follows the action
    let object_follows = matches!(
        next,
        Some(
            "the"
                | "it"
                | "them"
                | "your"
                | "my"
                | "its"
                | "this"
                | "a"
                | "an"
                | "on"
                | "around"
                | "onto"
                | "up"
                | "gripper"
                | "claw"
                | "hand"
        )
    );
    let near = matches!(
        prev,
        Some(
            "is" | "that"
                | "so"
                | "too"
                | "very"
                | "pretty"
                | "really"
                | "quite"
                | "getting"
                | "are"
        )
    ) || matches!(next, Some("to" | "enough" | "by"));
    near && !object_follows
}

/// One token after slot tagging.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Tok {
    Word(String),
    Quantity(Quantity),
    Number(f64),
    UnitOnly(Unit, f64),
    Dir(NamedDir, Option<String>),
    Rot(NamedDir),
    Deictic,
}

/// Everything the parser needs from one utterance.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Analysis {
    /// Normalised words.
    pub words: Vec<String>,
    /// Classifier input tokens (words with slots replaced by class tokens).
    pub features: Vec<String>,
    /// Values with units, in order.
    pub quantities: Vec<Quantity>,
    /// Numbers without a unit.
    pub bare_numbers: Vec<f64>,
    /// Units without a number.
    pub bare_units: Vec<Unit>,
    /// What one of each bare unit is in its protocol unit (a foot: 12 inches).
    pub bare_unit_scales: Vec<f64>,
    /// Linear directions, in order.
    pub dirs: Vec<NamedDir>,
    /// Rotation senses (`cw`/`ccw`), in order.
    pub rots: Vec<NamedDir>,
    /// Index (in `words`) of the first word of a deictic phrase.
    pub deictic: Option<usize>,
    /// A vague amount ("a bit") was said.
    pub vague: bool,
    /// The sentence is a question.
    pub question: bool,
    /// The sentence is negated ("do not", "never", "avoid", "refrain from").
    pub negated: bool,
    /// The sentence takes a command back or says no ("no", "nope", "cancel that", "scratch
    /// that", "just kidding", "never mind", "forget it"): only the ops that themselves stop
    /// or take back (stop, pause, stop following, undo: "no more following", "cancel the
    /// last move") survive it.
    pub withdrawn: bool,
    /// The take-back follows a command it takes back ("move left no wait cancel that", "go
    /// home, no, forget it"): not an undo of the instruction before.
    pub withdraws_command: bool,
    /// The sentence asks for a repetition or a condition the instruction cannot carry
    /// ("twice", "repeatedly", "forever", "keep moving", "keep nudging it", "over and over",
    /// "every second", "until it touches").
    pub repeated: bool,
    /// The sentence names a gripper action ("open", "close", "grab", "release", "grip"):
    /// with a move or a rotation, two instructions in one ("move the gripper left" is one).
    pub gripper_words: bool,
    /// The sentence puts the action off ("later", "tomorrow", "eventually").
    pub not_now: bool,
    /// The sentence makes the action wait for something ("if it slips, move it up 2 cm",
    /// "once the gripper closes", "unless it is stuck", "as soon as it stops", "move left
    /// when it is free"): an instruction cannot carry a condition. Polite forms are none ("if
    /// you could", "if possible", "if that is ok", "when you are ready", "as soon as possible").
    pub conditional: bool,
    /// The words are someone else's, or meant for someone else ("he said move left 2 cm",
    /// "the manual says rotate it 90 degrees", "she told me to open it", "tell him to move
    /// left"): nothing for the robot to do now.
    pub relayed: bool,
    /// The sentence gives an example or a what-if ("imagine moving it left 2 cm", "for
    /// example move left 2 cm", "say move left 2 cm").
    pub hypothetical: bool,
    /// The speaker will do it with their own hands ("I'll move it left 2 cm myself", "by
    /// hand").
    pub by_hand: bool,
    /// "Undo" names something that is not the robot's ("undo my last email", "undo the
    /// typo").
    pub foreign_undo: bool,
    /// The sentence reports what happened ("it moved left about two centimetres", "the arm
    /// rotated 30 degrees"): a subject before a past-tense motion verb.
    pub reported: bool,
    /// Every "close" said means near ("close enough", "pretty close", "getting close").
    pub close_means_near: bool,
    /// "Open" or "close" has an object that is not the gripper ("open the door", "close the
    /// window"): nothing for the robot.
    pub foreign_object: bool,
    /// The sentence ends where a sentence cannot end ("move it to the").
    pub incomplete: bool,
}

/// What follows "if you", "when you", "as soon as you" in a polite form ("if you could",
/// "if you do not mind", "when you can", "as soon as you can"), not a condition ("if you see
/// it slip", "once you are above the box").
const POLITE_AFTER_YOU: &[&str] = &[
    "could", "can", "would", "will", "please", "like", "want", "wish", "do", "mind", "get", "have",
];

/// What ends "if you are" / "when you are" politely ("when you are ready").
const READY_WORDS: &[&str] = &["ready", "able", "free", "set", "done"];

/// Whether the words from `k` ("you ...") make a polite form, not a condition.
fn polite_you(words: &[String], k: usize) -> bool {
    let w = |i: usize| words.get(i).map(String::as_str);
    w(k) == Some("you")
        && (w(k + 1).is_some_and(|n| POLITE_AFTER_YOU.contains(&n))
            || (w(k + 1) == Some("are") && w(k + 2).is_some_and(|n| READY_WORDS.contains(&n))))
}

/// Subjects that open a clause ("once it is done", "when the gripper closes", "once you are
/// above the box", "when a part falls").
const CLAUSE_SUBJECTS: &[&str] = &[
    "it",
    "the",
    "that",
    "this",
    "these",
    "those",
    "its",
    "we",
    "i",
    "he",
    "she",
    "they",
    "everything",
    "all",
    "my",
    "your",
    "our",
    "their",
    "his",
    "her",
    "you",
    "a",
    "an",
    "there",
];

/// What follows "if" in a polite form, not a condition ("if you could", "if possible").
const POLITE_AFTER_IF: &[&str] = &[
    "possible",
    "necessary",
    "needed",
    "required",
    "convenient",
    "ok",
    "okay",
    "alright",
    "please",
];

/// What "if that is" / "if it is" ends in when it asks leave ("if that is fine"; fillers such
/// as "ok" are gone by now, so "if that is" may also end the sentence).
const LEAVE_WORDS: &[&str] = &[
    "ok", "okay", "alright", "fine", "possible", "good", "cool", "allowed",
];

/// Whether word `k` opens a condition the instruction would have to wait for ("if it slips",
/// "unless it is stuck", "once the gripper closes", "as soon as it stops", "when it is
/// free", "after the gripper closes", "whenever", "in case"); polite forms open none ("if
/// you could", "if we could", "if possible", "if that is ok", "when you are ready", "as soon
/// as possible"; "move left once" is a count).
fn condition_at(words: &[String], k: usize) -> bool {
    let w = |i: usize| words.get(i).map(String::as_str);
    let next = w(k + 1);
    let subject = next.is_some_and(|n| CLAUSE_SUBJECTS.contains(&n));
    match words[k].as_str() {
        "if" => {
            let polite = next.is_some_and(|n| POLITE_AFTER_IF.contains(&n))
                || polite_you(words, k + 1)
                || (matches!(next, Some("we" | "i"))
                    && matches!(w(k + 2), Some("could" | "can" | "may" | "might" | "just")))
                || (matches!(next, Some("that" | "it" | "this"))
                    && w(k + 2) == Some("is")
                    && w(k + 3).is_none_or(|n| LEAVE_WORDS.contains(&n)));
            // ("what if it falls" is a question, refused as one)
            next.is_some() && !polite
        }
        "unless" | "whenever" => next.is_some(),
        // ("after that, move up" is what comes next; "once that is done" waits)
        "once" | "when" => subject && !polite_you(words, k + 1),
        "after" => subject && !matches!(next, Some("that" | "this")),
        "soon" => {
            k > 0
                && w(k - 1) == Some("as")
                && w(k + 1) == Some("as")
                && w(k + 2).is_some_and(|n| n != "possible")
                && !polite_you(words, k + 2)
        }
        "case" => k > 0 && w(k - 1) == Some("in") && next.is_some(),
        _ => false,
    }
}

/// Verbs that pass on words ("he said", "the manual says", "she told me to").
const RELAY_VERBS: &[&str] = &[
    "said", "says", "say", "told", "tells", "wrote", "writes", "asked", "asks", "wants", "wanted",
];

/// Speakers other than the operator and the robot ("he said", "the manual says").
const OTHER_SPEAKERS: &[&str] = &[
    "he",
    "she",
    "they",
    "someone",
    "somebody",
    "everyone",
    "everybody",
    "people",
    "manual",
    "instructions",
    "instruction",
    "guide",
    "sheet",
    "procedure",
    "documentation",
    "docs",
    "spec",
    "boss",
    "supervisor",
    "manager",
    "customer",
    "teacher",
    "colleague",
    "instructor",
    "sign",
    "label",
    "note",
    "book",
    "video",
    "tutorial",
];

/// People an instruction can be meant for who are not the robot ("tell him to").
const OTHER_LISTENERS: &[&str] = &[
    "him",
    "her",
    "them",
    "someone",
    "somebody",
    "everyone",
    "everybody",
];

/// Motion verbs in the third person ("he moves it left"): someone else's doing, told.
const PRESENT_MOTIONS: &[&str] = &[
    "moves", "rotates", "turns", "lifts", "raises", "lowers", "pushes", "pulls", "shifts",
    "slides", "drops", "opens", "closes", "spins", "twists", "nudges",
];

/// Whether the words are someone else's or meant for someone else ("he said move left",
/// "the manual says rotate it", "the test case says", "I was told to", "tell him to move
/// left", "in the video he moves it left"); "I said move left" and "tell it to move left"
/// are the operator's to the robot.
fn relayed(words: &[String]) -> bool {
    words.iter().enumerate().any(|(k, w)| {
        let before = &words[k.saturating_sub(3)..k];
        let relay = RELAY_VERBS.contains(&w.as_str());
        let other_speaker = before.iter().any(|s| OTHER_SPEAKERS.contains(&s.as_str()));
        // "the test case says": a thing that says, not the robot ("a bit lower, say 1 cm"
        // gives an amount)
        let a_thing = w != "say"
            && before.iter().any(|s| DETERMINERS.contains(&s.as_str()))
            && !before.iter().any(|s| {
                GRIPPER_NOUNS.contains(&s.as_str()) || matches!(s.as_str(), "robot" | "arm")
            });
        // "I was told to"
        let passive = w == "told"
            && k > 0
            && matches!(
                words[k - 1].as_str(),
                "was" | "were" | "been" | "am" | "are" | "is" | "get" | "got"
            );
        let quoted = relay && (other_speaker || a_thing || passive);
        let addressed = matches!(w.as_str(), "tell" | "ask" | "get")
            && words
                .get(k + 1)
                .is_some_and(|l| OTHER_LISTENERS.contains(&l.as_str()));
        let narrated = PRESENT_MOTIONS.contains(&w.as_str())
            && before
                .iter()
                .rev()
                .take(2)
                .any(|s| OTHER_SPEAKERS.contains(&s.as_str()));
        quoted || addressed || narrated
    })
}

/// Whether the sentence gives an example or a what-if ("imagine moving it left", "pretend to
/// move left", "for example move left 2 cm", "say move left", "repeat after me").
fn hypothetical(words: &[String]) -> bool {
    words.iter().any(|w| {
        matches!(
            w.as_str(),
            "imagine" | "pretend" | "suppose" | "supposing" | "hypothetically" | "theoretically"
        )
    }) || words
        .windows(2)
        .any(|w| w[0] == "for" && matches!(w[1].as_str(), "example" | "instance"))
        || words.first().is_some_and(|w| w == "say")
        || words.windows(3).any(|w| w == ["repeat", "after", "me"])
}

/// What "undo" may name: the robot's own steps ("undo that", "undo the last move").
const UNDO_OBJECTS: &[&str] = &[
    "that",
    "this",
    "it",
    "move",
    "moves",
    "motion",
    "movement",
    "step",
    "steps",
    "command",
    "instruction",
    "rotation",
    "turn",
    "one",
    "change",
    "action",
    "thing",
    "last",
    "previous",
    "everything",
    "all",
    "gripper",
    "arm",
    "robot",
    "lift",
    "shift",
    "nudge",
    "please",
    "now",
    "rotate",
    "close",
    "open",
    "grab",
    "grip",
    "release",
    "and",
    "then",
    "again",
    "too",
    "for",
];

/// Whether "undo" at `k` names something that is not the robot's ("undo my last email"):
/// after a determiner (and "last", "previous"), a word that is none of the robot's steps.
fn foreign_undo_object(words: &[String], k: usize) -> bool {
    // "undo that typo": a noun after "that" / "this"
    if words
        .get(k + 1)
        .is_some_and(|w| matches!(w.as_str(), "that" | "this"))
        && words.get(k + 2).is_some_and(|w| {
            !UNDO_OBJECTS.contains(&w.as_str())
                && dir_of(w).is_none()
                && !crate::numbers::is_number_word(w)
                && !matches!(w.as_str(), "latest" | "recent")
        })
    {
        return true;
    }
    let mut j = k + 1;
    if !words.get(j).is_some_and(|w| {
        DETERMINERS.contains(&w.as_str()) && !matches!(w.as_str(), "that" | "this")
    }) {
        return false;
    }
    j += 1;
    while words.get(j).is_some_and(|w| {
        matches!(
            w.as_str(),
            "last" | "previous" | "latest" | "recent" | "final"
        )
    }) {
        j += 1;
    }
    words.get(j).is_some_and(|w| {
        !UNDO_OBJECTS.contains(&w.as_str())
            && dir_of(w).is_none()
            && !crate::numbers::is_number_word(w)
    })
}

/// "and a half" / "and a quarter" after a quantity's unit ("a foot and a half", "40 cm and
/// a half"): the fraction of the unit it adds and the words it takes; (0, 0) otherwise.
fn and_a_fraction(rest: &[String]) -> (f64, usize) {
    let w = |k: usize| rest.get(k).map(String::as_str);
    if w(0) != Some("and") || !matches!(w(1), Some("a" | "an" | "one")) {
        return (0.0, 0);
    }
    match w(2) {
        Some("half") => (0.5, 3),
        Some("quarter") => (0.25, 3),
        Some("third") => (1.0 / 3.0, 3),
        _ => (0.0, 0),
    }
}

/// The words among the `n` tokens after token `k` (slot tokens are skipped).
fn words_after(toks: &[Tok], k: usize, n: usize) -> impl Iterator<Item = &str> {
    toks.iter().skip(k + 1).take(n).filter_map(|t| match t {
        Tok::Word(w) => Some(w.as_str()),
        _ => None,
    })
}

/// Tags normalised words into slot tokens. Also returns the word index of each token.
fn tag(words: &[String]) -> (Vec<Tok>, Option<usize>) {
    let mut toks = Vec::with_capacity(words.len());
    let mut deictic = None;
    let mut i = 0;
    while i < words.len() {
        // deictic phrases, longest first
        let mut best = 0;
        for pat in DEICTIC {
            if pat.len() > best
                && words.len() - i >= pat.len()
                && pat.iter().zip(&words[i..]).all(|(p, w)| p == w)
            {
                best = pat.len();
            }
        }
        if best > 0 {
            toks.push(Tok::Deictic);
            deictic.get_or_insert(i);
            i += best;
            continue;
        }
        // numbers (with an optional unit)
        let bare_article = matches!(words[i].as_str(), "a" | "an" | "one");
        let article_unit = bare_article
            && words
                .get(i + 1)
                .is_some_and(|w| unit_of(w).is_some() && w != "in" && w != "m");
        if article_unit {
            let (unit, f) = unit_of(&words[i + 1]).unwrap_or((Unit::Cm, 1.0));
            let (extra, m) = and_a_fraction(&words[i + 2..]);
            toks.push(Tok::Quantity(Quantity {
                val: f * (1.0 + extra),
                unit,
            }));
            i += 2 + m;
            continue;
        }
        if let Some((v, n)) = parse_number(words, i) {
            let next = words.get(i + n).map(String::as_str).unwrap_or("");
            if let Some((unit, f)) = unit_of(next) {
                let (extra, m) = and_a_fraction(&words[i + n + 1..]);
                toks.push(Tok::Quantity(Quantity {
                    val: (v + extra) * f,
                    unit,
                }));
                i += n + 1 + m;
                continue;
            }
            // fraction idioms without a unit stay words ("half open")
            let first = words[i].as_str();
            let idiomatic = matches!(
                first,
                "half"
                    | "quarter"
                    | "a"
                    | "an"
                    | "couple"
                    | "third"
                    | "fifth"
                    | "sixth"
                    | "eighth"
                    | "tenth"
            ) || (first == "three"
                && words
                    .get(i + 1)
                    .is_some_and(|w| w == "quarters" || w == "quarter"));
            if !idiomatic {
                toks.push(Tok::Number(v));
                i += n;
                continue;
            }
        }
        let w = words[i].as_str();
        if let Some((unit, f)) = unit_of(w) {
            // "in" and "m" alone are too ambiguous to be units
            if w != "in" && w != "m" {
                toks.push(Tok::UnitOnly(unit, f));
                i += 1;
                continue;
            }
        }
        if let Some(r) = rot_of(w) {
            toks.push(Tok::Rot(r));
            i += 1;
            continue;
        }
        // "where you left off" is no direction
        let left_off = w == "left" && words.get(i + 1).is_some_and(|n| n == "off");
        if let Some((d, verb)) = dir_of(w).filter(|_| !left_off) {
            let prev = if i > 0 { words[i - 1].as_str() } else { "" };
            let phrasal = matches!(d, NamedDir::Up | NamedDir::Down) && PHRASAL.contains(&prev);
            // "lower the speed": a verb form followed by speed words is not a direction
            let speedy = verb
                && words
                    .get(i + 1..(i + 3).min(words.len()))
                    .is_some_and(|r| r.iter().any(|w| w == "speed" || w == "velocity"));
            if !phrasal && !speedy {
                toks.push(Tok::Dir(d, verb.then(|| w.to_string())));
                i += 1;
                continue;
            }
        }
        toks.push(Tok::Word(w.to_string()));
        i += 1;
    }
    (toks, deictic)
}

/// Analyses an utterance: normalisation, slot tagging, classifier features and cues.
pub fn analyse(text: &str) -> Analysis {
    let words = normalize(text);
    let (toks, deictic) = tag(&words);
    let mut a = Analysis {
        deictic,
        ..Analysis::default()
    };
    // Whether a slot (a quantity or a direction) came before token `k`: "avoid" before the
    // command negates it ("avoid moving left"), after it states a purpose ("move up to
    // avoid the table").
    let mut slot_seen = false;
    // Whether a command came before token `k` (a slot or a command verb): a "no" or "cancel
    // that" after it takes that command back ("move left no wait cancel that", "undo, no,
    // cancel that"), it asks for no undo of the one before.
    let mut command_seen = false;
    let mut keep_state = false;
    for (k, t) in toks.iter().enumerate() {
        if matches!(t, Tok::Quantity(_) | Tok::Dir(..)) {
            slot_seen = true;
        }
        command_seen |= match t {
            Tok::Word(w) => IMPERATIVES.contains(&w.as_str()),
            _ => true,
        };
        let next = toks.get(k + 1).and_then(|t| match t {
            Tok::Word(w) => Some(w.as_str()),
            _ => None,
        });
        let prev = k
            .checked_sub(1)
            .and_then(|p| toks.get(p))
            .and_then(|t| match t {
                Tok::Word(w) => Some(w.as_str()),
                _ => None,
            });
        match t {
            Tok::Word(w) => {
                if VAGUE.contains(&w.as_str()) {
                    a.vague = true;
                }
                // a fraction before a quantity ("half a tenth of a metre", "three eighths of
                // a turn") is a second number, not one to drop
                // ("a quarter of a tenth of a metre": "of" and an article may stand between)
                let before_quantity = toks[k + 1..]
                    .iter()
                    .find(|t| !matches!(t, Tok::Word(w) if matches!(w.as_str(), "of" | "a" | "an")))
                    .is_some_and(|t| matches!(t, Tok::Quantity(_)));
                if let Some(&(_, f)) = FRACTION_WORDS.iter().find(|(n, _)| n == w)
                    && before_quantity
                {
                    a.bare_numbers.push(f);
                }
                let negation = match w.as_str() {
                    "not" | "never" | "nt" => true,
                    "avoid" | "avoiding" | "refrain" => !slot_seen,
                    _ => false,
                };
                if negation {
                    a.negated = true;
                }
                // "no problem", "no rush": politeness, not a no
                let polite = w == "no"
                    && matches!(
                        next,
                        Some("problem" | "rush" | "hurry" | "worries" | "worry")
                    );
                if !polite
                    && matches!(
                        w.as_str(),
                        "no" | "nope"
                            | "cancel"
                            | "scratch"
                            | "kidding"
                            | "nevermind"
                            | "forget"
                            | "ignore"
                    )
                {
                    a.withdrawn = true;
                    if command_seen {
                        a.withdraws_command = true;
                    }
                }
                // "keep moving", "keep nudging it": not "keep the gripper closed"
                let keep_on = w == "keep"
                    && next.is_some_and(|n| {
                        n == "on"
                            || (n.len() > 4
                                && n.ends_with("ing")
                                && !matches!(
                                    n,
                                    "something" | "nothing" | "anything" | "everything"
                                ))
                    });
                // "every second", "every 2 seconds", "each time"
                let every = matches!(w.as_str(), "every" | "each")
                    && words_after(&toks, k, 4).any(|n| {
                        matches!(
                            n,
                            "second" | "seconds" | "minute" | "minutes" | "time" | "times"
                        )
                    });
                // "over and over", "again and again"
                let over_again = matches!(w.as_str(), "over" | "again")
                    && next == Some("and")
                    && words_after(&toks, k, 2).nth(1) == Some(w.as_str());
                if keep_on
                    || every
                    || over_again
                    || matches!(
                        w.as_str(),
                        "twice"
                            | "thrice"
                            | "repeatedly"
                            | "forever"
                            | "continuously"
                            | "constantly"
                            | "nonstop"
                            | "endlessly"
                            | "indefinitely"
                            | "until"
                            | "till"
                    )
                {
                    a.repeated = true;
                }
                // "keep the gripper closed" states how it stays, asks for no action
                if w == "keep" && !keep_on {
                    keep_state = true;
                }
                if !keep_state
                    && matches!(w.as_str(), "open" | "close" | "grab" | "release" | "grip")
                    && !(w == "close" && close_is_near(prev, next))
                {
                    a.gripper_words = true;
                }
                a.features.push(w.clone());
            }
            Tok::Quantity(q) => {
                a.quantities.push(*q);
                a.features.push("<num>".into());
                a.features
                    .push(if q.unit.is_length() { "<len>" } else { "<ang>" }.into());
            }
            Tok::Number(v) => {
                a.bare_numbers.push(*v);
                a.features.push("<num>".into());
            }
            Tok::UnitOnly(u, f) => {
                a.bare_units.push(*u);
                a.bare_unit_scales.push(*f);
                a.features
                    .push(if u.is_length() { "<len>" } else { "<ang>" }.into());
            }
            Tok::Dir(d, verb) => {
                a.dirs.push(*d);
                a.features
                    .push(verb.clone().unwrap_or_else(|| "<dir>".into()));
            }
            Tok::Rot(r) => {
                a.rots.push(*r);
                a.features.push("<rot>".into());
            }
            Tok::Deictic => a.features.push("<deictic>".into()),
        }
    }
    let first = words.first().map(String::as_str).unwrap_or("");
    let second = words.get(1).map(String::as_str).unwrap_or("");
    // ("when you are ready, move left", "when you can, ..." are polite commands)
    let when_ready = first == "when" && second == "you" && polite_you(&words, 1);
    a.question = (QUESTION_START.contains(&first) && !when_ready)
        || (matches!(
            first,
            "do" | "can" | "could" | "would" | "will" | "shall" | "should" | "may" | "might"
        ) && matches!(second, "i" | "we" | "you" | "they" | "it" | "he" | "she"));
    // each "close" that means near ("close enough"), by word
    let near: Vec<bool> = (0..words.len())
        .map(|i| {
            words[i] == "close"
                && close_is_near(
                    i.checked_sub(1).map(|p| words[p].as_str()),
                    words.get(i + 1).map(String::as_str),
                )
        })
        .collect();
    a.foreign_object = words.iter().enumerate().any(|(i, w)| {
        matches!(w.as_str(), "open" | "close" | "shut") && !near[i] && foreign_object(&words, i)
    });
    let mut closes = words.iter().zip(&near).filter(|(w, _)| *w == "close");
    a.close_means_near = closes.next().is_some_and(|(_, n)| *n) && closes.all(|(_, n)| *n);
    // ("continue where you stopped" is a clause of the command, not a report; "it moved too
    // far, move back 2 cm" reports, then commands)
    let report_at = words.windows(2).enumerate().position(|(k, w)| {
        let clause = k
            .checked_sub(1)
            .is_some_and(|p| CLAUSE_OPENERS.contains(&words[p].as_str()));
        REPORT_SUBJECTS.contains(&w[0].as_str()) && PAST_MOTIONS.contains(&w[1].as_str()) && !clause
    });
    a.reported = report_at.is_some_and(|k| {
        !words[k + 2..]
            .iter()
            .any(|w| IMPERATIVES.contains(&w.as_str()))
    });
    a.conditional = (0..words.len()).any(|k| condition_at(&words, k));
    a.relayed = relayed(&words);
    a.hypothetical = hypothetical(&words);
    a.by_hand = words
        .iter()
        .any(|w| matches!(w.as_str(), "myself" | "ourselves"))
        || words.windows(2).any(|w| w[0] == "by" && w[1] == "hand");
    a.foreign_undo = words.iter().enumerate().any(|(k, w)| {
        matches!(w.as_str(), "undo" | "revert" | "reverse") && foreign_undo_object(&words, k)
    });
    a.not_now = words.iter().any(|w| {
        matches!(
            w.as_str(),
            "later" | "tomorrow" | "tonight" | "eventually" | "someday" | "yesterday"
        )
    });
    let n = words.len();
    // "go on then", "ok then" end a sentence; "move left and then" does not
    let closing_then =
        n >= 2 && words[n - 1] == "then" && !matches!(words[n - 2].as_str(), "and" | "but" | "or");
    // "..., if that is ok" ends there once its filler is gone
    let leave_asked = n >= 3
        && words[n - 3] == "if"
        && matches!(words[n - 2].as_str(), "that" | "it" | "this")
        && words[n - 1] == "is";
    a.incomplete = words.last().is_some_and(|w| DANGLING.contains(&w.as_str()))
        && !closing_then
        && !leave_asked
        && !matches!(toks.last(), Some(Tok::Deictic));
    a.words = words;
    a
}

/// Safety limits on instruction values (checked in SI units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Limits {
    /// Longest move, metres.
    pub max_move_m: f64,
    /// Shortest move, metres (smaller values are refused as meaningless).
    pub min_move_m: f64,
    /// Largest rotation, degrees.
    pub max_rotate_deg: f64,
    /// Smallest rotation, degrees.
    pub min_rotate_deg: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_move_m: 0.5,
            min_move_m: 0.0005,
            max_rotate_deg: 180.0,
            min_rotate_deg: 0.5,
        }
    }
}

impl Limits {
    /// Checks that the limits are usable.
    pub fn check(&self) -> Result<(), IntentError> {
        let ok = self.min_move_m.is_finite()
            && self.max_move_m.is_finite()
            && self.min_move_m >= 0.0
            && self.min_move_m < self.max_move_m
            && self.min_rotate_deg.is_finite()
            && self.max_rotate_deg.is_finite()
            && self.min_rotate_deg >= 0.0
            && self.min_rotate_deg < self.max_rotate_deg;
        if ok {
            Ok(())
        } else {
            Err(IntentError::InvalidParam(format!("bad limits {self:?}")))
        }
    }

    /// Checks a move distance; `Err` carries the reason it is refused.
    pub fn check_move(&self, q: &Quantity) -> Result<(), String> {
        if !q.unit.is_length() {
            return Err("a move needs a distance, not an angle".into());
        }
        let m = q.si();
        if !m.is_finite() || m < 0.0 {
            return Err("a distance cannot be negative".into());
        }
        if m < self.min_move_m {
            return Err(format!(
                "{} {} is too small to move",
                fmt_val(q.val),
                q.unit
            ));
        }
        if m > self.max_move_m {
            return Err(format!(
                "{} {} is beyond the {} m limit",
                fmt_val(q.val),
                q.unit,
                fmt_val(self.max_move_m)
            ));
        }
        Ok(())
    }

    /// Checks a rotation angle; `Err` carries the reason it is refused.
    pub fn check_rotate(&self, q: &Quantity) -> Result<(), String> {
        if q.unit != Unit::Deg {
            return Err("a rotation needs an angle, not a distance".into());
        }
        if !q.val.is_finite() || q.val < 0.0 {
            return Err("an angle cannot be negative; say clockwise or counterclockwise".into());
        }
        if q.val < self.min_rotate_deg {
            return Err(format!("{} deg is too small to rotate", fmt_val(q.val)));
        }
        if q.val > self.max_rotate_deg {
            return Err(format!(
                "{} deg is beyond the {} deg limit",
                fmt_val(q.val),
                fmt_val(self.max_rotate_deg)
            ));
        }
        Ok(())
    }
}

/// Formats a value with at most 3 decimals and no trailing zeros.
pub(crate) fn fmt_val(v: f64) -> String {
    let s = format!("{v:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s.is_empty() || s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn q(text: &str) -> Vec<(f64, Unit)> {
        analyse(text)
            .quantities
            .iter()
            .map(|q| ((q.val * 1e6).round() / 1e6, q.unit))
            .collect()
    }

    #[test]
    fn numbers_with_units() {
        assert_eq!(q("move 10 cm left"), vec![(10.0, Unit::Cm)]);
        assert_eq!(q("move ten centimetres left"), vec![(10.0, Unit::Cm)]);
        assert_eq!(q("two and a half centimeters"), vec![(2.5, Unit::Cm)]);
        assert_eq!(q("a couple of millimetres"), vec![(2.0, Unit::Mm)]);
        assert_eq!(q("fifteen point five mm"), vec![(15.5, Unit::Mm)]);
        assert_eq!(q("half a metre"), vec![(0.5, Unit::M)]);
        assert_eq!(q("an inch up"), vec![(1.0, Unit::In)]);
        assert_eq!(q("a centimetre"), vec![(1.0, Unit::Cm)]);
        assert_eq!(q("3 in left"), vec![(3.0, Unit::In)]);
        assert_eq!(q("twenty five mm"), vec![(25.0, Unit::Mm)]);
        assert_eq!(q("5 sent a meters"), vec![(5.0, Unit::Cm)]);
        assert_eq!(q("move for centimetres"), vec![(4.0, Unit::Cm)]);
    }

    #[test]
    fn unit_conversions() {
        assert_eq!(q("one foot"), vec![(12.0, Unit::In)]);
        assert_eq!(q("half a foot"), vec![(6.0, Unit::In)]);
        assert_eq!(q("a quarter turn"), vec![(90.0, Unit::Deg)]);
        assert_eq!(q("an eighth of a turn"), vec![(45.0, Unit::Deg)]);
        assert_eq!(q("three quarter turn"), vec![(270.0, Unit::Deg)]);
        assert_eq!(q("up by a tenth of a meter"), vec![(0.1, Unit::M)]);
        assert_eq!(q("half a turn"), vec![(180.0, Unit::Deg)]);
        let r = q("1.5 radians");
        assert!((r[0].0 - 85.943669).abs() < 1e-5 && r[0].1 == Unit::Deg);
        let m = Quantity {
            val: 10.0,
            unit: Unit::Cm,
        };
        assert!((m.si() - 0.1).abs() < 1e-12);
        let i = Quantity {
            val: 2.0,
            unit: Unit::In,
        };
        assert!((i.si() - 0.0508).abs() < 1e-12);
    }

    #[test]
    fn directions_and_deixis() {
        let a = analyse("move it up 5 cm");
        assert_eq!(a.dirs, vec![NamedDir::Up]);
        assert_eq!(analyse("speed up").dirs, vec![]);
        assert_eq!(analyse("slow down a bit").dirs, vec![]);
        assert_eq!(analyse("raise it 2 cm").dirs, vec![NamedDir::Up]);
        assert_eq!(analyse("lower the speed").dirs, vec![]);
        assert_eq!(analyse("advance 2 cm").dirs, vec![NamedDir::Forward]);
        assert_eq!(analyse("retract 2 cm").dirs, vec![NamedDir::Back]);
        assert_eq!(analyse("drop one centimetre").dirs, vec![NamedDir::Down]);
        assert_eq!(
            analyse("ten centimetres rightwards").dirs,
            vec![NamedDir::Right]
        );
        assert_eq!(analyse("turn anticlockwise").rots, vec![NamedDir::Ccw]);
        let d = analyse("move 5 cm in this direction");
        assert_eq!(d.deictic, Some(3));
        assert!(d.dirs.is_empty());
        assert_eq!(d.features.join(" "), "move <num> <len> <deictic>");
        assert_eq!(analyse("go over there").deictic, Some(1));
        assert_eq!(analyse("all right move left").dirs, vec![NamedDir::Left]);
    }

    #[test]
    fn an_object_other_than_the_gripper_is_foreign() {
        for s in [
            "open the fridge",
            "close the window please",
            "open up the door",
            "shut the door",
            "open a new tab",
            "close my email",
        ] {
            assert!(analyse(s).foreign_object, "{s}");
        }
        for s in [
            "open the gripper",
            "close the claw on it",
            "open your hand",
            "open the robot's hand",
            "close the gripper around the cup",
            "open that up",
            "open it",
            "close on the block",
            "open a little",
            "open the gripper half way",
            "close the end effector",
            "close",
        ] {
            assert!(!analyse(s).foreign_object, "{s}");
        }
    }

    #[test]
    fn close_meaning_near_is_no_gripper_action() {
        let a = analyse("okay that's close, nudge it right two millimetres");
        assert!(!a.gripper_words, "{:?}", a.words);
        assert!(!analyse("it is getting close to the cup").gripper_words);
        assert!(analyse("close the gripper").gripper_words);
        assert!(analyse("okay so close the gripper and move up 2 cm").gripper_words);
    }

    #[test]
    fn cues() {
        assert!(analyse("what is the weather like").question);
        assert!(analyse("how far did it move").question);
        assert!(analyse("do you like robots").question);
        assert!(!analyse("could you move it left 5 cm").question);
        assert!(analyse("don't move").negated);
        assert!(analyse("never open the gripper").negated);
        assert!(analyse("move it to the").incomplete);
        assert!(analyse("rotate by").incomplete);
        assert!(!analyse("undo the last move").incomplete);
        assert!(!analyse("calibrate the robot").incomplete);
        assert!(!analyse("move it 5 cm that way").incomplete);
        assert!(analyse("move a bit left").vague);
        assert_eq!(analyse("move left five").bare_numbers, vec![5.0]);
        assert!(analyse("half open the gripper").quantities.is_empty());
    }

    #[test]
    fn limits_refuse_never_clip() {
        let l = Limits::default();
        l.check().unwrap();
        let ok = Quantity {
            val: 50.0,
            unit: Unit::Cm,
        };
        assert!(l.check_move(&ok).is_ok());
        let far = Quantity {
            val: 3.0,
            unit: Unit::M,
        };
        let e = l.check_move(&far).unwrap_err();
        assert!(e.contains("beyond") && e.contains("0.5 m"), "{e}");
        assert!(
            l.check_move(&Quantity {
                val: 51.0,
                unit: Unit::Cm
            })
            .is_err()
        );
        assert!(
            l.check_move(&Quantity {
                val: 20.0,
                unit: Unit::In
            })
            .is_err()
        );
        assert!(
            l.check_move(&Quantity {
                val: 19.0,
                unit: Unit::In
            })
            .is_ok()
        );
        assert!(
            l.check_move(&Quantity {
                val: -5.0,
                unit: Unit::Cm
            })
            .is_err()
        );
        assert!(
            l.check_move(&Quantity {
                val: 0.0,
                unit: Unit::Mm
            })
            .is_err()
        );
        assert!(
            l.check_move(&Quantity {
                val: 90.0,
                unit: Unit::Deg
            })
            .is_err()
        );
        assert!(
            l.check_rotate(&Quantity {
                val: 180.0,
                unit: Unit::Deg
            })
            .is_ok()
        );
        assert!(
            l.check_rotate(&Quantity {
                val: 181.0,
                unit: Unit::Deg
            })
            .is_err()
        );
        assert!(
            l.check_rotate(&Quantity {
                val: 5.0,
                unit: Unit::Cm
            })
            .is_err()
        );
        let bad = Limits {
            max_move_m: -1.0,
            ..l
        };
        assert!(bad.check().is_err());
    }

    #[test]
    fn fmt_val_trims() {
        assert_eq!(fmt_val(10.0), "10");
        assert_eq!(fmt_val(2.5), "2.5");
        assert_eq!(fmt_val(0.3333333), "0.333");
    }
}
