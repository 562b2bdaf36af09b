//! Tokenisation and normalisation of transcripts.
//!
//! ```text
//!  "Uh, could you move it like 10cm to the lef, please?"
//!     │ lowercase, split digits from letters, drop punctuation, expand contractions
//!     ▼
//!  [uh] [could] [you] [move] [it] [like] [10] [cm] [to] [the] [lef] [please]
//!     │ phrase rewrites (recogniser confusions, spellings, multi-word fillers)
//!     │ word rewrites (British/American, misrecognitions), fillers dropped
//!     │ number-context fixes ("for" -> "four", "to" -> "two" before a unit)
//!     ▼
//!  [move] [it] [10] [centimeter] [to] [the] [left]
//! ```
//!
//! The rules are small hand-written tables: they encode what speech recognisers actually get
//! wrong on this vocabulary (homophones of "right", "four", "two", "centimetre") and the spelling
//! variants of the units. Rewrites never invent a number or a direction out of nothing: the
//! number-context fixes fire only directly before a unit word.

/// Longest input considered, in characters (longer text is cut before tokenising).
pub const MAX_CHARS: usize = 500;
/// Most tokens kept from one utterance.
pub const MAX_TOKENS: usize = 80;

/// Words dropped wherever they occur.
const FILLERS: &[&str] = &[
    "uh",
    "uhh",
    "um",
    "umm",
    "uhm",
    "er",
    "erm",
    "ah",
    "ahh",
    "eh",
    "hmm",
    "hm",
    "like",
    "please",
    "pls",
    "plz",
    "kindly",
    "just",
    "basically",
    "actually",
    "literally",
    "alright",
    "okay",
    "ok",
    "okey",
    "so",
    "well",
    "hey",
    "yo",
    "oh",
    "now",
    "maybe",
    "thanks",
    "thank",
    "cheers",
    "mate",
    "buddy",
    "sir",
];

/// Multi-word sequences rewritten before the word rules (longest first within a start word).
/// The right side may be empty (dropped).
const PHRASES: &[(&[&str], &[&str])] = &[
    // polite frames and hedges
    (&["could", "you"], &[]),
    (&["can", "you"], &[]),
    (&["would", "you"], &[]),
    (&["will", "you"], &[]),
    (&["i", "want", "you", "to"], &[]),
    (&["i", "would", "want", "you", "to"], &[]),
    (&["i", "would", "you", "to"], &[]),
    (&["i", "need", "you", "to"], &[]),
    (&["i", "would", "love", "you", "to"], &[]),
    (&["i", "would", "love", "it", "if", "you"], &[]),
    (&["go", "ahead", "and"], &[]),
    (&["you", "know"], &[]),
    (&["i", "mean"], &[]),
    (&["all", "right"], &[]),
    (&["right", "now"], &[]),
    (&["right", "away"], &[]),
    (&["thank", "you"], &[]),
    (&["if", "you", "can"], &[]),
    (&["if", "you", "could"], &[]),
    (&["for", "me"], &[]),
    (&["a", "little", "bit"], &["bit"]),
    (&["kind", "of"], &[]),
    (&["or", "so"], &[]),
    (&["or", "something"], &[]),
    (&["or", "thereabouts"], &[]),
    (&["sort", "of"], &[]),
    // "right here/there" is an intensifier, not a direction
    (&["right", "here"], &["here"]),
    (&["right", "there"], &["there"]),
    (&["right", "over", "there"], &["over", "there"]),
    (&["right", "over", "here"], &["over", "here"]),
    // recogniser confusions of units
    (&["sent", "a", "meter"], &["centimeter"]),
    (&["sent", "a", "meters"], &["centimeter"]),
    (&["sent", "a", "metre"], &["centimeter"]),
    (&["sent", "a", "metres"], &["centimeter"]),
    (&["sent", "the", "meters"], &["centimeter"]),
    (&["sent", "the", "meter"], &["centimeter"]),
    (&["santa", "meter"], &["centimeter"]),
    (&["santa", "meters"], &["centimeter"]),
    (&["santa", "metres"], &["centimeter"]),
    (&["center", "meters"], &["centimeter"]),
    (&["center", "meter"], &["centimeter"]),
    (&["centre", "metres"], &["centimeter"]),
    (&["centi", "meter"], &["centimeter"]),
    (&["centi", "meters"], &["centimeter"]),
    (&["centi", "metre"], &["centimeter"]),
    (&["centi", "metres"], &["centimeter"]),
    (&["senti", "meters"], &["centimeter"]),
    (&["senti", "meter"], &["centimeter"]),
    (&["cent", "a", "meter"], &["centimeter"]),
    (&["cent", "a", "meters"], &["centimeter"]),
    (&["milli", "meter"], &["millimeter"]),
    (&["milli", "meters"], &["millimeter"]),
    (&["milli", "metre"], &["millimeter"]),
    (&["milli", "metres"], &["millimeter"]),
    (&["mili", "meters"], &["millimeter"]),
    (&["mili", "meter"], &["millimeter"]),
    (&["milly", "meters"], &["millimeter"]),
    (&["million", "meters"], &["millimeter"]),
    (&["in", "ches"], &["inch"]),
    (&["de", "grees"], &["degree"]),
    (&["clock", "wise"], &["clockwise"]),
    (&["counter", "clockwise"], &["counterclockwise"]),
    (&["counter", "clock", "wise"], &["counterclockwise"]),
    (&["anti", "clockwise"], &["counterclockwise"]),
    (&["anti", "clock", "wise"], &["counterclockwise"]),
    (&["row", "tate"], &["rotate"]),
    (&["roe", "tate"], &["rotate"]),
    (&["grip", "her"], &["gripper"]),
    (&["gripe", "her"], &["gripper"]),
    (&["cali", "brate"], &["calibrate"]),
    (&["re", "calibrate"], &["recalibrate"]),
    (&["un", "do"], &["undo"]),
    (&["re", "zoom"], &["resume"]),
    (&["for", "ward"], &["forward"]),
    (&["four", "ward"], &["forward"]),
    (&["up", "wards"], &["up"]),
    (&["down", "wards"], &["down"]),
    (&["back", "wards"], &["back"]),
    (&["to", "the", "front"], &["forward"]),
    (&["in", "front"], &["forward"]),
    (&["towards", "the", "front"], &["forward"]),
    (&["to", "the", "back"], &["back"]),
    (&["keep", "following"], &["follow"]),
    (&["continue", "following"], &["follow"]),
    (&["resume", "following"], &["follow"]),
    (&["keep", "tracking"], &["track"]),
    (&["continue", "tracking"], &["track"]),
    (&["go", "back", "to", "following"], &["follow"]),
    (&["towards", "the", "back"], &["back"]),
];

/// Single-word rewrites: spellings, inflections of units, common misrecognitions.
const WORDS: &[(&str, &str)] = &[
    // units, British and American, singular and plural
    ("centimetre", "centimeter"),
    ("centimetres", "centimeter"),
    ("centimeters", "centimeter"),
    ("centimeter", "centimeter"),
    ("cms", "cm"),
    ("centimetermeter", "centimeter"),
    ("sentimeter", "centimeter"),
    ("sentimeters", "centimeter"),
    ("sentimetres", "centimeter"),
    ("centimiters", "centimeter"),
    ("centimiter", "centimeter"),
    ("millimetre", "millimeter"),
    ("millimetres", "millimeter"),
    ("millimeters", "millimeter"),
    ("milimeter", "millimeter"),
    ("milimeters", "millimeter"),
    ("milimetres", "millimeter"),
    ("mil", "millimeter"),
    ("mils", "millimeter"),
    ("mills", "millimeter"),
    ("mms", "mm"),
    ("metre", "meter"),
    ("metres", "meter"),
    ("meters", "meter"),
    ("inches", "inch"),
    ("ins", "inch"),
    ("feet", "foot"),
    ("ft", "foot"),
    ("degrees", "degree"),
    ("degs", "degree"),
    ("degree's", "degree"),
    ("degrease", "degree"),
    ("degreess", "degree"),
    ("decrees", "degree"),
    ("radians", "radian"),
    ("rad", "radian"),
    ("turns", "turn"),
    // directions
    ("write", "right"),
    ("rite", "right"),
    ("wright", "right"),
    ("righ", "right"),
    ("lef", "left"),
    ("leftt", "left"),
    ("forwards", "forward"),
    ("foreword", "forward"),
    ("forword", "forward"),
    ("ahead", "forward"),
    ("frontward", "forward"),
    ("frontwards", "forward"),
    ("backward", "back"),
    ("backwards", "back"),
    ("rearward", "back"),
    ("rearwards", "back"),
    ("leftward", "left"),
    ("leftwards", "left"),
    ("rightward", "right"),
    ("rightwards", "right"),
    ("upward", "up"),
    ("upwards", "up"),
    ("downward", "down"),
    ("downwards", "down"),
    ("anticlockwise", "counterclockwise"),
    ("counterclock", "counterclockwise"),
    ("clockwize", "clockwise"),
    // spellings and misrecognitions of command words
    ("paws", "pause"),
    ("pours", "pause"),
    ("pores", "pause"),
    ("paus", "pause"),
    ("cloze", "close"),
    ("clothes", "close"),
    ("closed", "close"),
    ("cease", "stop"),
    ("griper", "gripper"),
    ("grippers", "gripper"),
    ("grabber", "gripper"),
    ("fallow", "follow"),
    ("folow", "follow"),
    ("calibrates", "calibrate"),
    ("callibrate", "calibrate"),
    ("calibration", "calibration"),
    ("callibration", "calibration"),
    ("rotates", "rotate"),
    ("rotation", "rotation"),
    ("undue", "undo"),
    ("andu", "undo"),
    ("stopp", "stop"),
    ("colour", "color"),
    ("realign", "realign"),
    ("half-open", "half open"),
    ("halfway", "halfway"),
    ("quicker", "faster"),
    ("speedier", "faster"),
    ("slowlier", "slower"),
    ("towards", "toward"),
];

/// Words that a recogniser writes for a number word, fixed only directly before a unit.
const NUMBER_HOMOPHONES: &[(&str, &str)] = &[
    ("to", "two"),
    ("too", "two"),
    ("for", "four"),
    ("fore", "four"),
    ("won", "one"),
    ("ate", "eight"),
    ("tree", "three"),
    ("free", "three"),
    ("then", "ten"),
    ("tin", "ten"),
    ("sicks", "six"),
    ("fife", "five"),
    ("nein", "nine"),
];

/// Words that, before the thing to move and a participle, ask for the motion ("I want it
/// moved", "I need the arm lifted", "I'd like it rotated": "like" is a filler, so "i would").
const WISHES: &[&str] = &[
    "want", "wants", "need", "needs", "would", "prefer", "prefers", "love",
];

/// Participles of command verbs and the verb they ask for after a wish ("I want it lowered
/// 5 mm" is "lower it 5 mm"); elsewhere they report what happened ("it lowered 5 mm").
const PARTICIPLES: &[(&str, &str)] = &[
    ("moved", "move"),
    ("shifted", "shift"),
    ("pushed", "push"),
    ("pulled", "pull"),
    ("nudged", "nudge"),
    ("slid", "slide"),
    ("brought", "bring"),
    ("lifted", "lift"),
    ("raised", "raise"),
    ("lowered", "lower"),
    ("dropped", "drop"),
    ("rotated", "rotate"),
    ("turned", "turn"),
    ("twisted", "twist"),
    ("spun", "spin"),
    ("opened", "open"),
    ("calibrated", "calibrate"),
];

/// Contractions expanded into their words.
const CONTRACTIONS: &[(&str, &str)] = &[
    ("don't", "do not"),
    ("dont", "do not"),
    ("doesn't", "does not"),
    ("didn't", "did not"),
    ("can't", "can not"),
    ("cannot", "can not"),
    ("won't", "will not"),
    ("wouldn't", "would not"),
    ("shouldn't", "should not"),
    ("isn't", "is not"),
    ("aren't", "are not"),
    ("wasn't", "was not"),
    ("it's", "it is"),
    ("that's", "that is"),
    ("what's", "what is"),
    ("where's", "where is"),
    ("how's", "how is"),
    ("who's", "who is"),
    ("there's", "there is"),
    ("here's", "here is"),
    ("let's", "let us"),
    ("i'm", "i am"),
    ("you're", "you are"),
    ("we're", "we are"),
    ("they're", "they are"),
    ("i'd", "i would"),
    ("you'd", "you would"),
    ("i'll", "i will"),
    ("you'll", "you will"),
    ("we'll", "we will"),
    ("i've", "i have"),
    ("you've", "you have"),
    ("gonna", "going to"),
    ("wanna", "want to"),
    ("gotta", "got to"),
    ("lemme", "let me"),
];

/// Phrases that say down or up by naming the floor or the ceiling (normalised words).
const VERTICAL_PLACES: &[(&[&[&str]], &str)] = &[
    (
        &[
            &["closer", "to", "the", "ground"],
            &["closer", "to", "the", "floor"],
            &["nearer", "the", "ground"],
            &["nearer", "the", "floor"],
            &["nearer", "to", "the", "ground"],
            &["nearer", "to", "the", "floor"],
            &["toward", "the", "ground"],
            &["toward", "the", "floor"],
        ],
        "down",
    ),
    (
        &[
            &["closer", "to", "the", "ceiling"],
            &["nearer", "the", "ceiling"],
            &["toward", "the", "ceiling"],
        ],
        "up",
    ),
];

/// Words after such a phrase that leave it a direction ("closer to the ground please").
const PLACE_ENDS: &[&str] = &[
    "please", "now", "ok", "okay", "thanks", "thank", "slowly", "gently", "then", "and", "by",
];

/// Words after which a leading "right" is a discourse marker: the ops that take no direction
/// ("right carry on", "right open the gripper"); "right then down 2 cm" keeps its "right" (and
/// is refused for two directions).
const DISCOURSE_RIGHT_BEFORE: &[&str] = &[
    "carry",
    "continue",
    "pause",
    "wait",
    "stop",
    "open",
    "close",
    "undo",
    "calibrate",
    "resume",
    "follow",
];

/// Words after which a leading "right" set off by a comma is a discourse marker ("right,
/// carry on").
const COMMAND_RIGHT_BEFORE: &[&str] = &[
    "carry",
    "continue",
    "keep",
    "go",
    "move",
    "turn",
    "rotate",
    "twist",
    "spin",
    "open",
    "close",
    "shut",
    "grab",
    "release",
    "bring",
    "put",
    "push",
    "pull",
    "shift",
    "slide",
    "nudge",
    "lift",
    "raise",
    "lower",
    "drop",
    "stop",
    "pause",
    "wait",
    "hold",
    "follow",
    "track",
    "resume",
    "home",
    "undo",
    "calibrate",
    "slow",
    "speed",
    "could",
    "can",
    "would",
    "i",
    "we",
    "now",
];

/// Words after which "X's" reads "X is" rather than a possessive.
const IS_FOLLOWERS: &[&str] = &[
    "open",
    "opened",
    "closed",
    "close",
    "moving",
    "stopped",
    "paused",
    "done",
    "ready",
    "on",
    "off",
    "fine",
    "broken",
    "at",
    "in",
    "there",
    "here",
    "not",
    "too",
    "very",
    "still",
    "already",
    "going",
    "been",
    "stuck",
    "working",
    "up",
    "down",
    "over",
    "gone",
    "back",
    "empty",
    "full",
    "a",
    "an",
    "the",
    "so",
    "really",
    "slow",
    "fast",
    "turning",
    "rotating",
    "following",
];

/// Unit words after normalisation (used by the number-context rule).
pub(crate) fn is_unit_word(w: &str) -> bool {
    matches!(
        w,
        "mm" | "millimeter"
            | "cm"
            | "centimeter"
            | "m"
            | "meter"
            | "in"
            | "inch"
            | "foot"
            | "deg"
            | "degree"
            | "radian"
            | "turn"
    )
}

/// Splits text into raw lowercase word tokens (digits and letters separated, decimals kept).
fn split_raw(text: &str) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    let mut cur = String::new();
    let chars: Vec<char> = text.chars().take(MAX_CHARS).collect();
    let flush = |cur: &mut String, out: &mut Vec<String>| {
        if !cur.is_empty() {
            let t = std::mem::take(cur);
            let t = t.trim_matches('\'').to_string();
            if !t.is_empty() {
                out.push(t);
            }
        }
    };
    for (i, &c0) in chars.iter().enumerate() {
        let c = match c0 {
            '\u{2019}' | '\u{2018}' | '`' => '\'',
            _ => c0,
        };
        let prev = if i > 0 { chars[i - 1] } else { ' ' };
        let next = chars.get(i + 1).copied().unwrap_or(' ');
        if c == '°' {
            flush(&mut cur, &mut out);
            out.push("degree".into());
            continue;
        }
        if c == '%' {
            flush(&mut cur, &mut out);
            out.push("percent".into());
            continue;
        }
        if c == ',' && prev.is_ascii_digit() && next.is_ascii_digit() {
            // "1,000": a comma before exactly three digits, after a number that does not
            // start with 0, separates thousands (as speech recognisers write them); "2,5"
            // and "0,125" are decimal commas.
            let digits = chars[i + 1..]
                .iter()
                .take_while(|d| d.is_ascii_digit())
                .count();
            let thousands = digits == 3 && !cur.starts_with('0') && !cur.contains('.');
            if !thousands {
                cur.push('.');
            }
            continue;
        }
        if c == '.' && prev.is_ascii_digit() && next.is_ascii_digit() {
            cur.push('.');
            continue;
        }
        if c == '.' && next.is_ascii_digit() && !prev.is_alphanumeric() {
            // ".5 cm"
            flush(&mut cur, &mut out);
            cur.push_str("0.");
            continue;
        }
        if c == '-' && !prev.is_ascii_digit() && next.is_ascii_digit() && cur.is_empty() {
            // "-5" as a sign
            out.push("minus".into());
            continue;
        }
        if c.is_alphanumeric() || (c == '\'' && prev.is_alphabetic() && next.is_alphabetic()) {
            let boundary = !cur.is_empty()
                && ((c.is_ascii_digit() && prev.is_alphabetic())
                    || (c.is_alphabetic() && prev.is_ascii_digit()));
            if boundary {
                flush(&mut cur, &mut out);
            }
            for lc in c.to_lowercase() {
                cur.push(lc);
            }
        } else {
            flush(&mut cur, &mut out);
        }
        if out.len() > MAX_TOKENS * 2 {
            break;
        }
    }
    flush(&mut cur, &mut out);
    out
}

fn lookup<'a>(table: &'a [(&str, &str)], w: &str) -> Option<&'a str> {
    table.iter().find(|(k, _)| *k == w).map(|(_, v)| *v)
}

/// Tokenises and normalises a transcript into canonical lowercase words.
///
/// Never fails: unknown characters are separators, input beyond [`MAX_CHARS`] is ignored and
/// at most [`MAX_TOKENS`] tokens are returned.
pub fn normalize(text: &str) -> Vec<String> {
    // 1. raw split + contractions
    let mut toks: Vec<String> = Vec::new();
    let raw = split_raw(text);
    for (k, t) in raw.iter().enumerate() {
        let t = t.clone();
        match lookup(CONTRACTIONS, &t) {
            Some(exp) => toks.extend(exp.split(' ').map(str::to_string)),
            None => {
                if let Some(stem) = t.strip_suffix("'s") {
                    // "the gripper's closed" is "is"; "the gripper's jaws" is a possessive
                    toks.push(stem.to_string());
                    let next = raw.get(k + 1).map(String::as_str);
                    if next.is_none_or(|n| IS_FOLLOWERS.contains(&n)) {
                        toks.push("is".into());
                    }
                } else {
                    toks.push(t.replace('\'', ""));
                }
            }
        }
    }
    // 1b. "go ahead" is carrying on ("go ahead", "ok go ahead now"), not the direction
    //     "ahead" (forward), unless a distance says it is one ("go ahead 5 cm"); "go ahead
    //     and ..." is a polite frame (a phrase below)
    let distance = toks.iter().any(|t| {
        let w = lookup(WORDS, t).unwrap_or(t);
        crate::numbers::is_number_word(w) || (is_unit_word(w) && w != "in")
    });
    if !distance {
        for k in 1..toks.len() {
            if toks[k] == "ahead"
                && toks[k - 1] == "go"
                && toks.get(k + 1).is_none_or(|n| n != "and")
            {
                toks[k] = "on".into();
            }
        }
    }
    // 2. phrase rewrites (applied left to right, first match wins, longest first)
    let mut out: Vec<String> = Vec::with_capacity(toks.len());
    let mut i = 0;
    'outer: while i < toks.len() {
        let mut best: Option<(&[&str], &[&str])> = None;
        for (pat, rep) in PHRASES {
            if toks.len() - i >= pat.len()
                && pat.iter().zip(&toks[i..]).all(|(p, t)| p == t)
                && best.is_none_or(|(b, _)| pat.len() > b.len())
            {
                best = Some((pat, rep));
            }
        }
        if let Some((pat, rep)) = best {
            out.extend(rep.iter().map(|s| s.to_string()));
            i += pat.len();
            continue 'outer;
        }
        out.push(std::mem::take(&mut toks[i]));
        i += 1;
    }
    // 3. word rewrites, fillers
    let mut words: Vec<String> = Vec::with_capacity(out.len());
    for w in out {
        let w = lookup(WORDS, &w).map(str::to_string).unwrap_or(w);
        if w.contains(' ') {
            words.extend(w.split(' ').map(str::to_string));
        } else if !FILLERS.contains(&w.as_str()) {
            words.push(w);
        }
    }
    // 3b. a wish, the thing to move, a participle: the command ("i want it moved left 6 mm"
    //     is "i want it move left 6 mm", "i need the arm lifted 2 cm" lifts it); the thing
    //     is a pronoun or a determiner and at most two words ("the robot arm")
    for k in 0..words.len() {
        if !WISHES.contains(&words[k].as_str()) {
            continue;
        }
        let at = match words.get(k + 1).map(String::as_str) {
            Some("it" | "them" | "this" | "that") => Some(k + 2),
            Some("the" | "my" | "your" | "its") => (k + 3..=k + 4)
                .take_while(|&j| j < words.len())
                .find(|&j| lookup(PARTICIPLES, &words[j]).is_some())
                .filter(|&j| {
                    words[k + 2..j].iter().all(|w| {
                        !crate::numbers::is_number_word(w)
                            && !is_unit_word(w)
                            && lookup(PARTICIPLES, w).is_none()
                    })
                }),
            _ => None,
        };
        if let Some(j) = at
            && let Some(verb) = words.get(j).and_then(|w| lookup(PARTICIPLES, w))
        {
            words[j] = verb.to_string();
        }
    }
    // 4. number-context fixes: a homophone of a number word directly before a unit, unless the
    //    word before it is already a number ("5 to 10 cm" stays a range).
    for k in 0..words.len() {
        let before_unit = words
            .get(k + 1)
            .is_some_and(|n| is_unit_word(n) && n != "in");
        if !before_unit {
            continue;
        }
        let prev_is_number = k > 0 && crate::numbers::is_number_word(&words[k - 1]);
        if prev_is_number {
            continue;
        }
        if let Some(r) = lookup(NUMBER_HOMOPHONES, &words[k]) {
            words[k] = r.to_string();
        }
    }
    // 5. "in" after a number means inches unless a phrase follows ("5 in this direction")
    for k in 1..words.len() {
        if words[k] == "in" && crate::numbers::is_number_word(&words[k - 1]) {
            let next = words.get(k + 1).map(String::as_str);
            let phrase_follows = matches!(
                next,
                Some(
                    "the"
                        | "this"
                        | "that"
                        | "a"
                        | "an"
                        | "my"
                        | "your"
                        | "which"
                        | "what"
                        | "its"
                        | "these"
                        | "those"
                        | "there"
                        | "here"
                )
            );
            if next.is_some_and(is_unit_word) && next != Some("in") {
                // "eighteen in millimetres": the unit is the next word, "in" a preposition
                words[k] = String::new();
            } else if !phrase_follows {
                words[k] = "inch".into();
            }
        }
    }
    words.retain(|w| !w.is_empty());
    // 6. "closer to the ground", "toward the floor", "toward the ceiling" say down or up
    //    where nothing follows that makes them a place ("closer to the floor marker")
    // (only beside a distance: without one the move is refused anyway, and "drop it closer
    // to the floor" is not to become "drop it down", the gripper's release)
    let has_number = words
        .iter()
        .any(|w| crate::numbers::is_number_word(w) || (is_unit_word(w) && w != "in"));
    for (pat, dir) in VERTICAL_PLACES
        .iter()
        .filter(|_| has_number)
        .flat_map(|(pats, d)| pats.iter().map(move |p| (p, *d)))
    {
        let n = pat.len();
        if let Some(at) = (0..words.len().saturating_sub(n - 1))
            .find(|&at| pat.iter().zip(&words[at..]).all(|(p, w)| p == w))
        {
            let after = words.get(at + n).map(String::as_str);
            if after.is_none_or(|w| PLACE_ENDS.contains(&w)) {
                words.splice(at..at + n, [dir.to_string()]);
            }
        }
    }
    // 7. a leading "right" set off by a comma before a command, or before a discourse word,
    //    is "all right", no direction ("right, carry on", "right then, go home"; "right 5
    //    cm" and "right lift it", which is refused for its two directions, keep it)
    let set_off = text
        .trim_start()
        .get(..6)
        .is_some_and(|h| h.eq_ignore_ascii_case("right,") || h.eq_ignore_ascii_case("right."));
    if words.len() >= 2
        && words[0] == "right"
        && (DISCOURSE_RIGHT_BEFORE.contains(&words[1].as_str())
            || (set_off && COMMAND_RIGHT_BEFORE.contains(&words[1].as_str())))
    {
        words.remove(0);
    }
    // 8. a hedge ending the utterance ("to the right like 8 mm I think")
    if words.len() > 2 {
        let n = words.len();
        if words[n - 2] == "i"
            && matches!(
                words[n - 1].as_str(),
                "think" | "guess" | "suppose" | "reckon" | "believe"
            )
        {
            words.truncate(n - 2);
        }
    }
    // 9. "inch is" ending an utterance is the recogniser's "inches" ("move right 2 inch is")
    if words.len() >= 2 && words[words.len() - 2] == "inch" && words[words.len() - 1] == "is" {
        words.pop();
    }
    words.truncate(MAX_TOKENS);
    words
}

#[cfg(test)]
mod tests {
    use super::*;

    fn n(s: &str) -> String {
        normalize(s).join(" ")
    }

    #[test]
    fn lowercases_splits_and_drops_fillers() {
        assert_eq!(
            n("Uh, could you move it like 10cm to the LEFT, please?"),
            "move it 10 cm to the left"
        );
        assert_eq!(n("um   erm... PAUSE!!"), "pause");
    }

    #[test]
    fn go_ahead_carries_on_unless_a_distance_says_it_is_forward() {
        assert_eq!(n("go ahead"), "go on");
        assert_eq!(n("ok go ahead now"), "go on");
        assert_eq!(n("go ahead and open the gripper"), "open the gripper");
        assert_eq!(n("go ahead 5 cm"), "go forward 5 cm");
        assert_eq!(
            n("move ahead five centimetres"),
            "move forward five centimeter"
        );
    }

    #[test]
    fn spellings_are_unified() {
        assert_eq!(n("ten centimetres"), "ten centimeter");
        assert_eq!(n("ten centimeters"), "ten centimeter");
        assert_eq!(n("half a metre"), "half a meter");
        assert_eq!(n("5 millimetres"), "5 millimeter");
        assert_eq!(n("turn anti-clockwise"), "turn counterclockwise");
        assert_eq!(n("turn counter clockwise"), "turn counterclockwise");
    }

    #[test]
    fn recogniser_confusions_are_fixed() {
        assert_eq!(
            n("move write five sent a meter"),
            "move right five centimeter"
        );
        assert_eq!(n("move for centimetres left"), "move four centimeter left");
        assert_eq!(n("go to inches up"), "go two inch up");
        assert_eq!(n("go too cm up"), "go two cm up");
        // not before a unit: left alone
        assert_eq!(n("go to the left"), "go to the left");
        assert_eq!(n("wait for me"), "wait");
        // a range keeps its "to"
        assert_eq!(n("5 to 10 cm"), "5 to 10 cm");
    }

    #[test]
    fn decimals_signs_and_symbols() {
        assert_eq!(n("2.5cm"), "2.5 cm");
        assert_eq!(n("2,5 cm"), "2.5 cm");
        assert_eq!(n("turn 90° cw"), "turn 90 degree cw");
        assert_eq!(n("move -5 cm"), "move minus 5 cm");
        assert_eq!(n("move .5 cm"), "move 0.5 cm");
    }

    #[test]
    fn inches_versus_preposition() {
        assert_eq!(n("move 3 in left"), "move 3 inch left");
        assert_eq!(n("move 3 in this direction"), "move 3 in this direction");
    }

    #[test]
    fn contractions_expand() {
        assert_eq!(n("don't move"), "do not move");
        assert_eq!(n("what's that"), "what is that");
        assert_eq!(n("the gripper's closed"), "the gripper is close");
        assert_eq!(n("the gripper's jaws"), "the gripper jaws");
        assert_eq!(n("right, carry on"), "carry on");
        assert_eq!(n("right 5 cm"), "right 5 cm");
        assert_eq!(n("right then down 2 cm"), "right then down 2 cm");
        assert_eq!(
            n("move down eighteen in millimetres"),
            "move down eighteen millimeter"
        );
        assert_eq!(n("right lift it"), "right lift it");
        assert_eq!(n("move right 2 inch is"), "move right 2 inch");
        assert_eq!(n("to the right 8 mm I think"), "to the right 8 mm");
        assert_eq!(n("a centimetre closer to the ground"), "a centimeter down");
        assert_eq!(n("up four centimetres or so"), "up four centimeter");
    }

    #[test]
    fn a_participle_after_a_wish_is_the_command() {
        assert_eq!(n("i want it moved left 6 mm"), "i want it move left 6 mm");
        assert_eq!(
            n("I'd like it rotated clockwise 15 degrees"),
            "i would it rotate clockwise 15 degree"
        );
        assert_eq!(
            n("we need the robot arm lifted 2 cm"),
            "we need the robot arm lift 2 cm"
        );
        // a report keeps its past tense
        assert_eq!(n("it moved left 2 cm"), "it moved left 2 cm");
        assert_eq!(
            n("i think it rotated 30 degrees"),
            "i think it rotated 30 degree"
        );
        assert_eq!(
            n("i would have moved it left"),
            "i would have moved it left"
        );
    }

    #[test]
    fn long_input_is_bounded() {
        let long = "move ".repeat(10_000);
        assert!(normalize(&long).len() <= MAX_TOKENS);
    }
}
