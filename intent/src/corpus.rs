//! The deterministic training-corpus generator.
//!
//! ```text
//!  seed ──SplitMix64──> per class: pick a template ──fill slots──> "move it {N} {D}"
//!                                    │  {N}: value (digits | words | idioms) + unit (abbreviation,
//!                                    │       British/American spelling, recogniser confusion)
//!                                    │  {D}: direction phrase, {X}: deictic phrase, {A}: angle ...
//!                                    ▼
//!                        surface noise: polite prefixes/suffixes, fillers inside the sentence,
//!                        homophones ("write", "for", "to", "sent a meter", "paws"), punctuation,
//!                        capitals
//!  + data/handwritten.tsv (realistic utterances written by hand, label<TAB>text)
//!  = Vec<Example>  (data/train.jsonl is this output for the default seed)
//! ```
//!
//! The random numbers come from a 64-bit SplitMix generator written here (a few lines, fully
//! determined by the seed on every platform) rather than from `rand`, whose streams may change
//! between versions.

use crate::model::{Example, OOD};

/// The hand-written utterances (`label<TAB>text` per line, `#` comments).
pub const HANDWRITTEN: &str = include_str!("../data/handwritten.tsv");

/// SplitMix64: a tiny deterministic generator.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform index below `n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        ((self.unit() * n as f64) as usize).min(n.saturating_sub(1))
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }

    /// A random element of a non-empty slice.
    pub fn pick<T: Copy>(&mut self, xs: &[T]) -> T {
        xs[self.below(xs.len())]
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.unit().max(1e-12);
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (2.0 * core::f64::consts::PI * u2).cos()
    }
}

/// How many generated rows per class.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorpusParams {
    /// Seed of the generator.
    pub seed: u64,
    /// Rows of `move`.
    pub n_move: usize,
    /// Rows of `rotate`.
    pub n_rotate: usize,
    /// Rows of each other op.
    pub n_other: usize,
    /// Rows of out-of-domain text.
    pub n_ood: usize,
}

impl Default for CorpusParams {
    fn default() -> Self {
        CorpusParams {
            seed: 20_26,
            n_move: 2400,
            n_rotate: 1000,
            n_other: 320,
            n_ood: 2600,
        }
    }
}

const UNITS_WORDS: [&str; 20] = [
    "zero",
    "one",
    "two",
    "three",
    "four",
    "five",
    "six",
    "seven",
    "eight",
    "nine",
    "ten",
    "eleven",
    "twelve",
    "thirteen",
    "fourteen",
    "fifteen",
    "sixteen",
    "seventeen",
    "eighteen",
    "nineteen",
];
const TENS_WORDS: [&str; 10] = [
    "", "", "twenty", "thirty", "forty", "fifty", "sixty", "seventy", "eighty", "ninety",
];

/// An integer below 1000 in words.
pub fn int_words(n: u32) -> String {
    if n < 20 {
        return UNITS_WORDS[n as usize].to_string();
    }
    if n < 100 {
        let t = TENS_WORDS[(n / 10) as usize];
        return if n.is_multiple_of(10) {
            t.to_string()
        } else {
            format!("{t} {}", UNITS_WORDS[(n % 10) as usize])
        };
    }
    if n < 1000 {
        let h = format!("{} hundred", UNITS_WORDS[(n / 100) as usize]);
        return if n.is_multiple_of(100) {
            h
        } else {
            format!("{h} and {}", int_words(n % 100))
        };
    }
    n.to_string()
}

/// Renders a value as a speech recogniser or a typist might write it.
fn say_number(r: &mut SplitMix64, v: f64) -> String {
    let int = v.trunc() as u32;
    let frac = v - v.trunc();
    let digits = || {
        if frac.abs() < 1e-9 {
            format!("{int}")
        } else {
            format!("{v}")
        }
    };
    if r.chance(0.45) {
        return digits();
    }
    if frac.abs() < 1e-9 {
        if int == 1 && r.chance(0.5) {
            return (r.pick(&["a", "one", "a single"])).to_string();
        }
        if int == 2 && r.chance(0.3) {
            return (r.pick(&["a couple of", "a couple", "couple of"])).to_string();
        }
        return int_words(int);
    }
    if (frac - 0.5).abs() < 1e-9 {
        if int == 0 {
            return (r.pick(&["half a", "a half", "point five", "zero point five"])).to_string();
        }
        return if r.chance(0.6) {
            format!("{} and a half", int_words(int))
        } else {
            format!("{} point five", int_words(int))
        };
    }
    if (frac - 0.25).abs() < 1e-9 && int == 0 {
        return (r.pick(&["a quarter of a", "quarter of a", "point two five"])).to_string();
    }
    // other decimals digit by digit
    let s = format!("{v}");
    let mut out = String::new();
    for ch in s.chars() {
        if !out.is_empty() {
            out.push(' ');
        }
        match ch {
            '.' => out.push_str("point"),
            d => out.push_str(UNITS_WORDS[d.to_digit(10).unwrap_or(0) as usize]),
        }
    }
    if int == 0 && r.chance(0.5) {
        out = out.trim_start_matches("zero ").to_string();
    }
    out
}

fn length_unit(r: &mut SplitMix64, unit: &str, plural: bool) -> &'static str {
    match unit {
        "cm" => {
            if plural {
                r.pick(&[
                    "cm",
                    "cm",
                    "centimetres",
                    "centimeters",
                    "centimetres",
                    "centimeters",
                    "cms",
                    "sent a meters",
                    "centi meters",
                    "santa meters",
                    "centimetre",
                    "sentimeters",
                ])
            } else {
                r.pick(&["cm", "centimetre", "centimeter", "sent a meter"])
            }
        }
        "mm" => {
            if plural {
                r.pick(&[
                    "mm",
                    "mm",
                    "millimetres",
                    "millimeters",
                    "millimeters",
                    "mil",
                    "milli meters",
                    "millimetre",
                    "mils",
                ])
            } else {
                r.pick(&["mm", "millimetre", "millimeter"])
            }
        }
        "m" => {
            if plural {
                r.pick(&["m", "metres", "meters", "meter"])
            } else {
                r.pick(&["m", "metre", "meter"])
            }
        }
        "in" => {
            if plural {
                r.pick(&["inches", "inches", "in", "inch"])
            } else {
                r.pick(&["inch", "inch"])
            }
        }
        _ => {
            if plural {
                r.pick(&["feet", "foot", "ft"])
            } else {
                r.pick(&["foot"])
            }
        }
    }
}

/// A distance phrase like "ten centimetres", "2.5 cm", "half a metre".
fn distance(r: &mut SplitMix64) -> String {
    let (unit, vals): (&str, &[f64]) = r.pick(&[
        (
            "cm",
            &[
                1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0, 15.0, 20.0, 25.0, 30.0, 40.0,
                2.5, 1.5, 0.5, 7.5, 45.0, 60.0, 100.0,
            ][..],
        ),
        ("cm", &[1.0, 2.0, 3.0, 5.0, 10.0, 15.0, 20.0, 0.5, 3.5][..]),
        (
            "mm",
            &[
                1.0, 2.0, 3.0, 5.0, 8.0, 10.0, 15.0, 20.0, 25.0, 30.0, 50.0, 75.0, 100.0, 150.0,
                2.5, 0.5, 12.0, 40.0,
            ][..],
        ),
        (
            "m",
            &[0.1, 0.2, 0.25, 0.3, 0.5, 1.0, 2.0, 0.05, 0.4, 3.0][..],
        ),
        (
            "in",
            &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.5, 10.0, 1.5, 12.0][..],
        ),
        ("ft", &[1.0, 0.5, 2.0][..]),
    ]);
    let v = r.pick(vals);
    let num = say_number(r, v);
    let singular = (v - 1.0).abs() < 1e-9 || num.ends_with(" a") || num.ends_with(" an");
    let mut u = length_unit(r, unit, !singular).to_string();
    if num.ends_with(" a") && unit == "in" {
        return format!("{}n {u}", num);
    }
    if num == "a" && unit == "in" {
        return format!("an {u}");
    }
    if unit == "m" && num.chars().all(|c| !c.is_ascii_digit()) && u == "m" {
        u = "metres".into();
    }
    let glue = unit != "ft" && num.chars().all(|c| c.is_ascii_digit() || c == '.') && r.chance(0.2);
    if glue && u.len() <= 2 {
        format!("{num}{u}")
    } else {
        format!("{num} {u}")
    }
}

/// An angle phrase like "ninety degrees", "45°", "a quarter turn".
fn angle(r: &mut SplitMix64) -> String {
    if r.chance(0.12) {
        return (r.pick(&[
            "a quarter turn",
            "a quarter of a turn",
            "half a turn",
            "a half turn",
            "quarter turn",
        ]))
        .to_string();
    }
    let v = r.pick(&[
        5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 45.0, 60.0, 75.0, 90.0, 90.0, 120.0, 135.0, 180.0, 2.5,
        12.5, 270.0, 360.0, 1.0, 40.0,
    ]);
    let num = say_number(r, v);
    let u = if (v - 1.0).abs() < 1e-9 {
        r.pick(&["degree", "deg"])
    } else {
        r.pick(&[
            "degrees", "degrees", "degrees", "deg", "degree", "°", "degs",
        ])
    };
    if u == "°" {
        format!(
            "{}°",
            if num.contains(' ') {
                format!("{v}")
            } else {
                num
            }
        )
    } else {
        format!("{num} {u}")
    }
}

fn direction(r: &mut SplitMix64) -> String {
    let d = r.pick(&["left", "right", "up", "down", "forward", "back"]);
    let phr: &[&str] = match d {
        "left" => &[
            "left",
            "left",
            "to the left",
            "towards the left",
            "leftwards",
            "to your left",
            "on the left",
        ],
        "right" => &[
            "right",
            "right",
            "to the right",
            "towards the right",
            "rightwards",
            "to your right",
            "on the right",
        ],
        "up" => &[
            "up",
            "up",
            "upwards",
            "upward",
            "higher",
            "up a bit",
            "straight up",
        ],
        "down" => &[
            "down",
            "down",
            "downwards",
            "downward",
            "lower",
            "straight down",
        ],
        "forward" => &[
            "forward",
            "forward",
            "forwards",
            "ahead",
            "to the front",
            "straight ahead",
            "away from me",
        ],
        _ => &[
            "back",
            "back",
            "backwards",
            "backward",
            "to the back",
            "towards me",
            "straight back",
        ],
    };
    (r.pick(phr)).to_string()
}

fn deictic(r: &mut SplitMix64) -> &'static str {
    r.pick(&[
        "this way",
        "that way",
        "in this direction",
        "in that direction",
        "this direction",
        "that direction",
        "over there",
        "over here",
        "there",
        "here",
        "where i'm pointing",
        "where i am pointing",
        "the way i'm pointing",
        "in the direction i'm pointing",
        "where i point",
        "along my finger",
        "towards there",
        "that way there",
    ])
}

fn obj(r: &mut SplitMix64) -> &'static str {
    r.pick(&[
        "",
        "",
        "",
        "it",
        "it",
        "the arm",
        "the gripper",
        "the tool",
        "the hand",
        "the robot",
        "the end effector",
        "yourself",
        "the robot arm",
        "the tip",
        "that",
        "this",
    ])
}

fn move_verb(r: &mut SplitMix64) -> &'static str {
    r.pick(&[
        "move",
        "move",
        "move",
        "move",
        "go",
        "go",
        "shift",
        "slide",
        "nudge",
        "bring",
        "take",
        "push",
        "translate",
        "jog",
        "drive",
        "send",
        "step",
        "scoot",
        "displace",
        "put",
        "pull",
        "carry",
        "head",
        "travel",
    ])
}

fn rot_verb(r: &mut SplitMix64) -> &'static str {
    r.pick(&[
        "rotate", "rotate", "rotate", "turn", "turn", "twist", "spin", "swivel", "roll", "revolve",
        "pivot",
    ])
}

fn rot_obj(r: &mut SplitMix64) -> &'static str {
    r.pick(&[
        "",
        "",
        "it",
        "the wrist",
        "the gripper",
        "the tool",
        "the hand",
        "the end effector",
        "the head",
        "the last joint",
        "the claw",
    ])
}

fn sense(r: &mut SplitMix64) -> &'static str {
    r.pick(&[
        "clockwise",
        "clockwise",
        "counterclockwise",
        "counter clockwise",
        "counter-clockwise",
        "anticlockwise",
        "anti-clockwise",
        "cw",
        "ccw",
        "to the left",
        "to the right",
        "left",
        "right",
        "clock wise",
    ])
}

fn fill(template: &str, r: &mut SplitMix64) -> String {
    let mut out = String::new();
    for part in template.split(' ') {
        let s = match part {
            "{N}" => distance(r),
            "{A}" => angle(r),
            "{D}" => direction(r),
            "{X}" => deictic(r).to_string(),
            "{O}" => obj(r).to_string(),
            "{V}" => move_verb(r).to_string(),
            "{RV}" => rot_verb(r).to_string(),
            "{RO}" => rot_obj(r).to_string(),
            "{S}" => sense(r).to_string(),
            w => w.to_string(),
        };
        if !s.is_empty() {
            if !out.is_empty() {
                out.push(' ');
            }
            out.push_str(&s);
        }
    }
    out
}

const MOVE_TEMPLATES: &[&str] = &[
    "{V} {O} {N} {D}",
    "{V} {O} {N} {D}",
    "{V} {O} {D} {N}",
    "{V} {O} {D} {N}",
    "{V} {N} {D}",
    "{V} {D} {N}",
    "{V} {O} {D} by {N}",
    "{V} {O} {N} to the {D}",
    "{V} {O} about {N} {D}",
    "{V} {O} roughly {N} {D}",
    "{V} {O} another {N} {D}",
    "{V} {O} {N} further {D}",
    "{V} {O} {N} more {D}",
    "{D} {N}",
    "{N} {D}",
    "{D} by {N}",
    "{O} {N} {D}",
    "{N} {D} {V} {O}",
    "i want it {N} {D}",
    "i need it {N} {D}",
    "{V} {O} {D} for {N}",
    "{V} {O} {D} a distance of {N}",
    "{V} {O} over {N} {D}",
    "{V} {O} {D} about {N}",
    "give me {N} {D}",
    "{N} {D} please",
    "{V} {O} exactly {N} {D}",
    "{V} {O} by {N} {D}",
    "{V} {O} just {N} {D}",
    "raise {O} {N}",
    "lift {O} {N}",
    "lift {O} up {N}",
    "lower {O} {N}",
    "lower {O} by {N}",
    "raise {O} by {N}",
    "{V} {O} {N} {X}",
    "{V} {O} {N} {X}",
    "{V} {O} {X} {N}",
    "{V} {N} {X}",
    "{X} {N}",
    "{N} {X}",
    "{V} {O} {X} by {N}",
    "{V} {O} {N} {X} please",
    "{V} {O} about {N} {X}",
    "go {N} {X}",
    // incomplete moves: the classifier says move, the slots refuse
    "{V} {O} {D}",
    "{V} {O} {X}",
    "{V} {O} a bit {D}",
    "{V} {O} {D} a little",
    "{V} {O} a little {D}",
    "{V} {O} slightly {D}",
    "{V}",
    "{V} {O}",
    "{V} {O} {N}",
];

const ROTATE_TEMPLATES: &[&str] = &[
    "{RV} {RO} {A} {S}",
    "{RV} {RO} {A} {S}",
    "{RV} {RO} {S} {A}",
    "{RV} {RO} {S} {A}",
    "{RV} {S} {A}",
    "{RV} {A} {S}",
    "{RV} {RO} {S} by {A}",
    "{RV} {RO} by {A} {S}",
    "{A} {S}",
    "{S} {A}",
    "give it {A} {S}",
    "{RV} {RO} {A} to the {S}",
    "{RV} {RO} about {A} {S}",
    "{RV} {RO} another {A} {S}",
    "{RV} {RO} {S} for {A}",
    "{RV} {RO} {A} in the {S} direction",
    "{RV} {RO} {A}",
    "{RV} {RO} by {A}",
    "{RV} {RO} {S}",
    "{RV} {RO}",
    "{RV} {RO} {S} a little",
    "do a {A} rotation {S}",
    "{S} rotation of {A}",
    "rotation {A} {S}",
];

const FOLLOW: &[&str] = &[
    "follow my hand",
    "follow me",
    "follow my hand please",
    "track my hand",
    "follow my movements",
    "follow my hand movements",
    "copy my hand",
    "mirror my hand",
    "mimic my movements",
    "follow along",
    "start following",
    "start following my hand",
    "follow the hand",
    "shadow my hand",
    "do what my hand does",
    "move with my hand",
    "follow my right hand",
    "follow my left hand",
    "track me",
    "start tracking my hand",
    "enable hand tracking",
    "follow mode",
    "go into follow mode",
    "switch to follow mode",
    "keep up with my hand",
    "stick to my hand",
    "follow my fingers",
    "copy what i do",
    "come with me",
    "go where my hand goes",
    "follow my palm",
    "mirror me",
    "track my movements",
    "follow",
    "hand tracking on",
    "follow my motion",
    "start copying me",
    "begin following",
    "turn on follow mode",
    "follow the motion of my hand",
];

const STOP_FOLLOW: &[&str] = &[
    "stop following",
    "stop following my hand",
    "stop following me",
    "stop tracking my hand",
    "stop tracking",
    "quit following",
    "stop copying me",
    "stop mirroring",
    "end follow mode",
    "leave follow mode",
    "exit follow mode",
    "that's enough following",
    "let go of my hand",
    "disable hand tracking",
    "hand tracking off",
    "follow mode off",
    "unfollow",
    "detach from my hand",
    "stop mimicking me",
    "no more following",
    "stop copying my hand",
    "turn off follow mode",
    "cancel follow mode",
    "quit tracking my hand",
    "stop shadowing me",
    "end tracking",
    "switch off follow mode",
    "stop following my movements",
    "release my hand",
    "you can stop following",
    "don't follow me anymore",
    "stop mirroring my hand",
];

const PAUSE: &[&str] = &[
    "pause",
    "pause",
    "hold on",
    "hold it",
    "wait",
    "wait a moment",
    "wait a second",
    "hang on",
    "one moment",
    "pause the robot",
    "pause motion",
    "pause everything",
    "hold there",
    "hold still",
    "hold position",
    "stay there",
    "stay put",
    "take a break",
    "give me a second",
    "just a moment",
    "hold your position",
    "pause for a moment",
    "wait up",
    "hold up",
    "pause it",
    "pause for now",
    "hang on a sec",
    "one sec",
    "wait there",
    "stay still",
    "pause the motion",
    "pause movement",
    "hold on a second",
    "just wait",
    "wait for me",
    "pause here",
    "keep still for a moment",
    "hold that position",
    "pause the arm",
    "stand by",
];

const RESUME: &[&str] = &[
    "resume",
    "resume",
    "continue",
    "carry on",
    "go on",
    "keep going",
    "resume motion",
    "unpause",
    "proceed",
    "you can continue",
    "go ahead",
    "continue moving",
    "start again",
    "restart motion",
    "pick up where you left off",
    "back to work",
    "continue please",
    "resume the task",
    "let's continue",
    "let's go again",
    "resume movement",
    "ok continue",
    "you may proceed",
    "continue where you stopped",
    "keep on going",
    "carry on moving",
    "resume please",
    "go on then",
    "resume operation",
    "unfreeze",
    "all clear continue",
    "continue the motion",
    "you can go on",
    "resume what you were doing",
    "play",
    "continue with the task",
];

const STOP: &[&str] = &[
    "stop",
    "stop",
    "stop",
    "stop now",
    "emergency stop",
    "halt",
    "freeze",
    "stop the robot",
    "stop everything",
    "abort",
    "stop stop stop",
    "stop immediately",
    "e-stop",
    "estop",
    "stop moving",
    "stop the arm",
    "shut it down",
    "abort mission",
    "whoa stop",
    "no stop",
    "stop right there",
    "halt immediately",
    "cease",
    "cease motion",
    "stop all motion",
    "panic stop",
    "emergency",
    "stop it",
    "stop right now",
    "freeze now",
    "halt the robot",
    "stop the motion",
    "abort abort",
    "kill the motion",
    "stop the movement",
    "no no no stop",
    "full stop",
    "stop that",
    "everything stop",
    "hard stop",
    "stop don't move",
    "stop do not move",
    "stop, don't do that",
    "stop stop don't move",
    "halt, don't move",
];

const HOME: &[&str] = &[
    "go home",
    "home",
    "return home",
    "go to home position",
    "back to home",
    "return to the home position",
    "home position",
    "reset the arm",
    "go back to the start position",
    "return to start",
    "park the arm",
    "go to the rest position",
    "move to home",
    "homing",
    "send it home",
    "home the robot",
    "back to the starting pose",
    "go to the default pose",
    "return to base",
    "go to the home pose",
    "move home",
    "take it home",
    "head home",
    "return to the initial position",
    "reset position",
    "go to the neutral position",
    "home the arm",
    "back to the origin",
    "go back home",
    "return to your home position",
    "move to the starting position",
    "go to zero position",
    "park it",
];

const OPEN: &[&str] = &[
    "open",
    "open the gripper",
    "open gripper",
    "open the claw",
    "open your hand",
    "release",
    "let go",
    "drop it",
    "release the object",
    "open the jaws",
    "open up",
    "open it",
    "let it go",
    "ungrip",
    "unclamp",
    "spread the fingers",
    "open fully",
    "open all the way",
    "fully open the gripper",
    "release the part",
    "let go of it",
    "open the fingers",
    "open the grip",
    "release it",
    "drop the object",
    "let go of the part",
    "gripper open",
    "open the gripper fully",
    "release your grip",
    "loosen the grip completely",
    "open the hand",
    "unclench",
    "put it down and let go",
];

const CLOSE: &[&str] = &[
    "close",
    "close the gripper",
    "close gripper",
    "grab it",
    "grip",
    "grasp it",
    "grip it",
    "grab",
    "clamp",
    "close the claw",
    "close your hand",
    "squeeze",
    "take it",
    "seize it",
    "catch it",
    "shut the gripper",
    "clamp down",
    "close the jaws",
    "grab the object",
    "grasp the part",
    "close fully",
    "gripper close",
    "pick it",
    "grab that",
    "grasp",
    "close the fingers",
    "close the hand",
    "clench",
    "hold the object",
    "grab hold of it",
    "close it",
    "get a grip on it",
    "clamp it",
    "close the grip",
    "grab the part",
];

const HALF_OPEN: &[&str] = &[
    "half open",
    "open halfway",
    "open the gripper halfway",
    "half open the gripper",
    "open half way",
    "open it half",
    "partially open",
    "open a little",
    "open it partway",
    "set the gripper to half",
    "open fifty percent",
    "gripper half open",
    "open it part of the way",
    "half close",
    "close halfway",
    "open the claw halfway",
    "open the gripper half way",
    "half open the claw",
    "open to half",
    "open the jaws halfway",
    "partly open the gripper",
    "open it a bit",
    "loosen the grip",
    "relax the grip",
    "open slightly",
    "open the gripper partially",
    "half-open the gripper",
    "open it halfway please",
    "set gripper to half open",
];

const FASTER: &[&str] = &[
    "faster",
    "go faster",
    "speed up",
    "more speed",
    "quicker",
    "increase speed",
    "increase the speed",
    "hurry up",
    "move faster",
    "pick up the pace",
    "speed it up",
    "faster please",
    "a bit faster",
    "turn up the speed",
    "raise the speed",
    "higher speed",
    "double the speed",
    "go quicker",
    "you can go faster",
    "faster faster",
    "speed up a bit",
    "more quickly",
    "step on it",
    "increase velocity",
    "move quicker",
    "up the speed",
    "make it faster",
    "accelerate",
    "quicken the pace",
    "rotate faster",
    "higher velocity",
];

const SLOWER: &[&str] = &[
    "slower",
    "slow down",
    "go slower",
    "reduce speed",
    "decrease the speed",
    "lower the speed",
    "less speed",
    "take it slow",
    "easy",
    "easy now",
    "gently",
    "slow it down",
    "move slower",
    "careful slow down",
    "half speed",
    "turn down the speed",
    "slower please",
    "ease off",
    "steady",
    "reduce the speed",
    "decelerate",
    "a bit slower",
    "slow down a bit",
    "go slowly",
    "more slowly",
    "slow",
    "lower velocity",
    "decrease velocity",
    "make it slower",
    "take it easy",
    "slow down please",
    "slowly",
    "reduce velocity",
];

const CALIBRATE: &[&str] = &[
    "calibrate",
    "recalibrate",
    "run calibration",
    "start calibration",
    "calibrate the robot",
    "register the coordinates",
    "do the registration",
    "align the coordinate frames",
    "calibrate the headset",
    "redo the calibration",
    "start the registration",
    "calibration",
    "register",
    "calibrate again",
    "sync the coordinates",
    "align the frames",
    "zero the coordinates",
    "run the calibration",
    "calibrate the arm",
    "begin calibration",
    "do a calibration",
    "coordinate registration",
    "register the robot",
    "calibrate now",
    "perform calibration",
    "redo registration",
    "align the robot with the headset",
    "re-register",
    "calibrate coordinates",
    "reregister",
    "start calibrating",
];

const UNDO: &[&str] = &[
    "undo",
    "undo that",
    "undo the last move",
    "go back to where you were",
    "revert",
    "revert the last move",
    "take that back",
    "cancel the last move",
    "undo last",
    "reverse that",
    "reverse the last movement",
    "put it back",
    "that was wrong undo",
    "undo it",
    "rollback",
    "roll back",
    "return to the previous position",
    "previous position",
    "undo the move",
    "revert that",
    "undo last movement",
    "go back to the previous position",
    "cancel that move",
    "undo please",
    "reverse the last move",
    "back to where it was",
    "undo the last motion",
    "revert to the last position",
    "cancel the last motion",
    "undo that movement",
];

/// Out-of-domain text: chit-chat, questions, statements, narration, noise.
const OOD_SENTENCES: &[&str] = &[
    "hello",
    "hi there",
    "good morning",
    "good afternoon",
    "how are you",
    "how are you doing",
    "thank you",
    "thanks a lot",
    "nice job",
    "well done",
    "good robot",
    "that's great",
    "what is your name",
    "who made you",
    "tell me a joke",
    "what time is it",
    "what's the weather like",
    "is it going to rain today",
    "i'm hungry",
    "let's get lunch",
    "can you hear me",
    "hear me",
    "do you understand",
    "what can you do",
    "what are you doing",
    "where is the gripper",
    "how far did it move",
    "is it moving",
    "why did it stop",
    "which way is left",
    "what is the speed",
    "how fast are you",
    "did you calibrate",
    "are you ready",
    "is the gripper open",
    "the gripper is open",
    "the gripper is closed",
    "i moved it left yesterday",
    "it went up",
    "the left one is broken",
    "my hand hurts",
    "i'm tired",
    "this is boring",
    "we need a coffee",
    "the meeting moved to tuesday",
    "i will move to berlin next year",
    "turn on the lights",
    "turn off the music",
    "open the door",
    "close the window",
    "play some music",
    "call my mother",
    "send an email to john",
    "set an alarm",
    "what's for dinner",
    "the robot looks cool",
    "i think it works",
    "that looks about right",
    "not bad",
    "oops",
    "sorry",
    "never mind",
    "forget it",
    "nothing",
    "no",
    "yes",
    "yeah",
    "maybe",
    "i guess",
    "hmm let me think",
    "so i was thinking",
    "the thing is",
    "wait what",
    "what",
    "huh",
    "ok",
    "okay",
    "sure",
    "right",
    "alright then",
    "cool",
    "awesome",
    "great",
    "perfect",
    "blue ship sails",
    "the cat sat on the mat",
    "banana phone",
    "purple monkey dishwasher",
    "moo ten sent",
    "lorem ipsum dolor",
    "testing testing",
    "one two three testing",
    "mic check",
    "can everyone see my screen",
    "let me share my screen",
    "who is speaking",
    "i have a question",
    "what does this button do",
    "how does this work",
    "where did you put it",
    "what did you just do",
    "why is it red",
    "the light is green",
    "the camera is blurry",
    "my headset is slipping",
    "the battery is low",
    "is this thing on",
    "are we recording",
    "start the recording",
    "stop the recording",
    "save the file",
    "load the scene",
    "show me the dashboard",
    "zoom in",
    "zoom out",
    "how many degrees is that",
    "how many centimetres was that",
    "what is ten plus five",
    "ten centimetres is a lot",
    "five degrees is not enough",
    "left or right",
    "up or down",
    "that was to the left",
    "it is on the right",
    "the box is over there",
    "look over there",
    "i'm over here",
    "come here",
    "what's over there",
    "is it there yet",
    "i was going to move it",
    "we moved the table yesterday",
    "he turned left at the corner",
    "she rotated the image",
    "i opened the box",
    "close call",
    "that was close",
    "open question",
    "the shop is open",
    "stop being silly",
    "don't stop me now",
    "follow the instructions",
    "i follow you",
    "i don't follow",
    "the follow up meeting",
    "home sweet home",
    "i want to go home",
    "i'm going home soon",
    "at home",
    "speed of light",
    "slow internet today",
    "the wifi is slow",
    "fast food",
    "undo the changes in the document",
    "calibrate my expectations",
    "rotate the pdf",
    "move on to the next topic",
    "let's move on",
    "turn the page",
    "give me a hand",
    "hand me the screwdriver",
    "pass the salt",
    "my left hand",
    "raise your hand if you agree",
    "lift weights",
    "high five",
    "thumbs up",
    "point taken",
    "good point",
    "i see",
    "got it",
    "understood",
    "roger",
    "copy that",
    "over and out",
    "one moment of silence",
    "the robot is fine",
    "everything is ok",
    "all good",
    "the arm is at home",
    "it is paused",
    "it is already closed",
    "it was faster before",
    "it's moving slowly",
    "the motion is smooth",
    "nice and slow",
    "the gripper opened",
    "the demo starts at five",
    "we have ten minutes",
    "it's two o'clock",
    "about five centimetres i think",
    "maybe ten",
    "like ten or so",
    "ten",
    "five centimetres",
    "left",
    "right",
    "up",
    "down",
    "to the left",
    "degrees",
    "centimetres",
    "i wonder if it can move",
    "could it go left",
    "should it go up",
    "would it be able to turn",
    "is it possible to rotate",
    "how do i make it move",
    "what happens if i say stop",
];

/// Fragments combined into more out-of-domain text.
const OOD_SUBJECTS: &[&str] = &[
    "i",
    "we",
    "you",
    "they",
    "my friend",
    "the robot",
    "the arm",
    "the gripper",
    "he",
    "she",
    "my boss",
    "the team",
    "the camera",
    "this",
    "that",
    "it",
];
const OOD_VERBS: &[&str] = &[
    "like",
    "liked",
    "moved",
    "turned",
    "saw",
    "think",
    "said",
    "wanted",
    "opened",
    "closed",
    "was",
    "is",
    "looks",
    "seems",
    "went",
    "stopped",
    "followed",
    "calibrated",
    "rotated",
    "lifted",
    "paused",
    "dropped",
    "grabbed",
    "need",
    "have",
    "had",
    "want",
    "love",
    "hate",
];
const OOD_OBJECTS: &[&str] = &[
    "the weather",
    "pizza",
    "the meeting",
    "the door",
    "the report",
    "a lot",
    "yesterday",
    "the left side",
    "the right answer",
    "ten minutes ago",
    "last week",
    "the box",
    "coffee",
    "the game",
    "my phone",
    "the lights",
    "a break",
    "the demo",
    "the screen",
    "tomorrow",
    "five times",
    "the car",
    "to the shop",
    "home",
    "the window",
    "fine",
    "really fast",
    "too slow",
    "very well",
    "the other day",
    "the code",
    "the table",
    "up there",
];
const OOD_QUESTIONS: &[&str] = &[
    "what", "why", "where", "when", "how", "who", "which", "is it", "are you", "did you",
    "does it", "do you", "was it", "how much", "how far", "how long", "what if",
];
const OOD_RANDOM_WORDS: &[&str] = &[
    "apple", "seven", "blue", "moving", "table", "the", "a", "and", "sent", "meter", "lift",
    "write", "for", "to", "open", "turn", "hand", "left", "ship", "car", "dog", "green", "door",
    "paper", "phone", "water", "music", "rain", "house", "tree", "fast", "slow", "home", "stop",
    "up", "down", "five", "ten", "degrees", "please", "could", "you", "yes", "no",
];

/// Applies recogniser confusions and spelling noise to a sentence.
fn noise(r: &mut SplitMix64, s: &str) -> String {
    let mut words: Vec<String> = s.split(' ').map(str::to_string).collect();
    for w in &mut words {
        let p = r.unit();
        let rep: Option<&str> = match w.as_str() {
            "right" if p < 0.15 => Some("write"),
            "four" if p < 0.3 => Some("for"),
            "two" if p < 0.3 => Some(if p < 0.15 { "to" } else { "too" }),
            "pause" if p < 0.1 => Some("paws"),
            "close" if p < 0.06 => Some("clothes"),
            "rotate" if p < 0.04 => Some("row tate"),
            "gripper" if p < 0.05 => Some("griper"),
            "follow" if p < 0.04 => Some("fallow"),
            "left" if p < 0.03 => Some("lef"),
            "forward" if p < 0.08 => Some("forwards"),
            "centimetres" if p < 0.05 => Some("sent a meters"),
            "centimeters" if p < 0.05 => Some("centi meters"),
            "degrees" if p < 0.04 => Some("degrease"),
            _ => None,
        };
        if let Some(x) = rep {
            *w = x.to_string();
        }
    }
    // fillers inside the sentence
    let mut out: Vec<String> = Vec::new();
    for w in words {
        if r.chance(0.05) {
            out.push(
                (r.pick(&["uh", "um", "like", "er", "erm", "you know", "i mean"])).to_string(),
            );
        }
        out.push(w);
    }
    let mut s = out.join(" ");
    // polite or hesitant prefixes and suffixes
    if r.chance(0.45) {
        let pre = r.pick(&[
            "please",
            "could you",
            "can you",
            "would you",
            "uh",
            "um",
            "okay",
            "ok so",
            "now",
            "alright",
            "so",
            "i want you to",
            "i need you to",
            "go ahead and",
            "could you please",
            "can you please",
            "please could you",
            "uh could you",
            "er",
            "just",
            "hey robot",
            "robot",
            "okay robot",
            "um can you",
            "right now",
            "well",
            "uh please",
            "so um",
            "would you please",
            "if you could",
            "i'd like you to",
            "could you like",
            "um like",
        ]);
        s = format!("{pre} {s}");
    }
    if r.chance(0.25) {
        let suf = r.pick(&[
            "please",
            "thanks",
            "thank you",
            "now",
            "for me",
            "right now",
            "if you can",
            "okay",
            "please thanks",
            "cheers",
            "ok",
            "uh",
            "when you're ready",
        ]);
        s = format!("{s} {suf}");
    }
    // punctuation and capitals
    if r.chance(0.3) {
        s.push(r.pick(&['.', '!', '?', ',']));
    }
    if r.chance(0.3) {
        let mut c = s.chars();
        if let Some(f) = c.next() {
            s = f.to_uppercase().chain(c).collect();
        }
    }
    if r.chance(0.05) {
        s = s.to_uppercase();
    }
    s
}

/// Things on a table (tasks with objects are not instructions of this model).
const THINGS: &[&str] = &[
    "cup",
    "red block",
    "box",
    "plate",
    "bottle",
    "peg",
    "hole",
    "table",
    "screwdriver",
    "ball",
    "blue one",
    "green cube",
    "tray",
    "bin",
    "the other side",
    "shelf",
];
const PAST_SUBJECTS: &[&str] = &[
    "he",
    "she",
    "they",
    "we",
    "i",
    "it",
    "the robot",
    "the arm",
    "my colleague",
    "you",
];
const PAST_MOVES: &[&str] = &[
    "moved",
    "went",
    "shifted",
    "slid",
    "pushed",
    "dropped",
    "lifted",
    "was",
    "got",
    "has moved",
    "had gone",
    "drifted",
    "jumped",
];
const PAST_TURNS: &[&str] = &[
    "rotated",
    "turned",
    "twisted",
    "spun",
    "has rotated",
    "was turned",
];

fn ood(r: &mut SplitMix64) -> String {
    match r.below(13) {
        10 => {
            // narration with slots: "he moved five centimetres left"
            if r.chance(0.6) {
                format!(
                    "{} {} {} {}",
                    r.pick(PAST_SUBJECTS),
                    r.pick(PAST_MOVES),
                    distance(r),
                    direction(r)
                )
            } else {
                format!(
                    "{} {} {} {}",
                    r.pick(PAST_SUBJECTS),
                    r.pick(PAST_TURNS),
                    angle(r),
                    sense(r)
                )
            }
        }
        11 | 12 => {
            // object-directed tasks this model does not handle
            let t = r.pick(THINGS);
            let u = r.pick(THINGS);
            match r.below(6) {
                0 => format!(
                    "{} to the {t}",
                    r.pick(&["move", "go", "move over", "head", "drive", "get"])
                ),
                1 => format!("pick up the {t}"),
                2 => format!("put the {t} on the {u}"),
                3 => format!("place it in the {t}"),
                4 => format!("bring me the {t}"),
                _ => format!("{} towards the {t}", r.pick(&["move", "go", "reach"])),
            }
        }
        0..=3 => (r.pick(OOD_SENTENCES)).to_string(),
        4 | 5 => format!(
            "{} {} {}",
            r.pick(OOD_SUBJECTS),
            r.pick(OOD_VERBS),
            r.pick(OOD_OBJECTS)
        ),
        6 | 7 => {
            let q = r.pick(OOD_QUESTIONS);
            let rest = match r.below(3) {
                0 => format!("{} {}", r.pick(OOD_SUBJECTS), r.pick(OOD_VERBS)),
                1 => format!(
                    "{} {} {}",
                    r.pick(OOD_SUBJECTS),
                    r.pick(OOD_VERBS),
                    r.pick(OOD_OBJECTS)
                ),
                _ => format!(
                    "the robot {}",
                    r.pick(&["move", "moving", "doing", "going", "turn", "stop", "open"])
                ),
            };
            format!("{q} {rest}")
        }
        _ => {
            let n = 2 + r.below(5);
            (0..n)
                .map(|_| r.pick(OOD_RANDOM_WORDS))
                .collect::<Vec<_>>()
                .join(" ")
        }
    }
}

/// Parses the hand-written list (`label<TAB>text`, `#` comments, blank lines skipped).
pub fn parse_handwritten(tsv: &str) -> Vec<Example> {
    tsv.lines()
        .filter_map(|l| {
            let l = l.trim_end();
            if l.trim().is_empty() || l.starts_with('#') {
                return None;
            }
            let (label, text) = l.split_once('\t')?;
            Some(Example {
                text: text.trim().to_string(),
                label: label.trim().to_string(),
                source: "handwritten".into(),
            })
        })
        .collect()
}

/// Generates the training corpus: templated rows of every class (with noise) followed by the
/// hand-written list. The same parameters always give the same rows in the same order.
pub fn generate(p: &CorpusParams) -> Vec<Example> {
    let mut r = SplitMix64::new(p.seed);
    let mut out = Vec::new();
    let mut push = |text: String, label: &str| {
        out.push(Example {
            text,
            label: label.to_string(),
            source: "generated".into(),
        })
    };
    let fixed: &[(&str, &[&str])] = &[
        ("follow", FOLLOW),
        ("stop_follow", STOP_FOLLOW),
        ("pause", PAUSE),
        ("resume", RESUME),
        ("stop", STOP),
        ("home", HOME),
        ("open", OPEN),
        ("close", CLOSE),
        ("half_open", HALF_OPEN),
        ("faster", FASTER),
        ("slower", SLOWER),
        ("calibrate", CALIBRATE),
        ("undo", UNDO),
    ];
    // interleave classes so that the validation split samples each of them
    let total = p.n_move + p.n_rotate + p.n_other * fixed.len() + p.n_ood;
    let mut left = vec![p.n_move, p.n_rotate, p.n_ood];
    left.extend(std::iter::repeat_n(p.n_other, fixed.len()));
    for _ in 0..total {
        let remaining: usize = left.iter().sum();
        if remaining == 0 {
            break;
        }
        let mut k = r.below(remaining);
        let mut c = 0;
        while k >= left[c] {
            k -= left[c];
            c += 1;
        }
        left[c] -= 1;
        match c {
            0 => {
                let t = r.pick(MOVE_TEMPLATES);
                let s = fill(t, &mut r);
                let s = noise(&mut r, &s);
                push(s, "move");
            }
            1 => {
                let t = r.pick(ROTATE_TEMPLATES);
                let s = fill(t, &mut r);
                let s = noise(&mut r, &s);
                push(s, "rotate");
            }
            2 => {
                let s = ood(&mut r);
                let s = noise(&mut r, &s);
                push(s, OOD);
            }
            k => {
                let (label, list) = fixed[k - 3];
                let mut s = r.pick(list).to_string();
                // objects: "grab the cup", "send the robot home"
                if (label == "close" || label == "open") && r.chance(0.25) {
                    let v = if label == "close" {
                        r.pick(&[
                            "grab the",
                            "grip the",
                            "grasp the",
                            "close on the",
                            "take hold of the",
                            "clamp the",
                        ])
                    } else {
                        r.pick(&[
                            "release the",
                            "let go of the",
                            "drop the",
                            "open and release the",
                        ])
                    };
                    s = format!("{v} {}", r.pick(THINGS));
                } else if r.chance(0.3) && (s.ends_with(" it") || s.contains(" it ")) {
                    let o = r.pick(&[
                        "the robot",
                        "the arm",
                        "the gripper",
                        "the tool",
                        "the robot arm",
                    ]);
                    s = s.replacen(" it", &format!(" {o}"), 1);
                }
                let s = noise(&mut r, &s);
                push(s, label);
            }
        }
    }
    out.extend(parse_handwritten(HANDWRITTEN));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::class_names;

    #[test]
    fn generator_is_deterministic_and_covers_every_class() {
        let p = CorpusParams {
            n_move: 200,
            n_rotate: 100,
            n_other: 20,
            n_ood: 200,
            ..CorpusParams::default()
        };
        let a = generate(&p);
        let b = generate(&p);
        assert_eq!(a, b);
        for c in class_names() {
            assert!(a.iter().any(|e| e.label == c), "no rows of {c}");
        }
        let other = generate(&CorpusParams { seed: 1, ..p });
        assert_ne!(a, other);
    }

    #[test]
    fn handwritten_rows_have_known_labels() {
        let names = class_names();
        let rows = parse_handwritten(HANDWRITTEN);
        assert!(rows.len() >= 150, "only {} hand-written rows", rows.len());
        for r in rows {
            assert!(
                names.contains(&r.label),
                "bad label {:?} for {:?}",
                r.label,
                r.text
            );
        }
    }

    #[test]
    fn number_words() {
        assert_eq!(int_words(7), "seven");
        assert_eq!(int_words(45), "forty five");
        assert_eq!(int_words(120), "one hundred and twenty");
        assert_eq!(int_words(300), "three hundred");
    }
}
