//! End-to-end parsing with the committed model: slots, conversions, rejection, JSON shape and
//! conversion to protocol messages.

use farhand_intent::{IntentParser, intent_jsonl};
use farhand_protocol::message::{Direction, NamedDir, Op, Source, Unit};

fn p() -> IntentParser {
    IntentParser::default()
}

#[test]
fn table_1_examples() {
    let p = p();
    let r = p.parse("Pause", None);
    assert!(r.understood && r.op == Some(Op::Pause) && r.val.is_none());
    let r = p.parse("Move 10 cm in the left", None);
    assert_eq!(
        (r.op, r.dir, r.val, r.unit),
        (
            Some(Op::Move),
            Some(Direction::Named(NamedDir::Left)),
            Some(10.0),
            Some(Unit::Cm)
        )
    );
    let r = p.parse("Move 5 cm in this direction", Some([0.0, 3.0, 4.0]));
    assert!(r.understood);
    assert_eq!(r.dir, Some(Direction::Vector([0.0, 0.6, 0.8])));
    let r = p.parse("Follow my hand", None);
    assert!(r.understood && r.op == Some(Op::Follow));
}

#[test]
fn messy_speech() {
    let p = p();
    let r = p.parse("uh, could you move it like ten centimetres left", None);
    assert!(r.understood);
    assert_eq!(
        (r.dir, r.val, r.unit),
        (
            Some(Direction::Named(NamedDir::Left)),
            Some(10.0),
            Some(Unit::Cm)
        )
    );
    let r = p.parse("move it write for sent a meters", None);
    assert_eq!(
        (r.dir, r.val, r.unit),
        (
            Some(Direction::Named(NamedDir::Right)),
            Some(4.0),
            Some(Unit::Cm)
        )
    );
    let r = p.parse("lift it half a foot", None);
    assert_eq!(
        (r.dir, r.val, r.unit),
        (
            Some(Direction::Named(NamedDir::Up)),
            Some(6.0),
            Some(Unit::In)
        )
    );
    let r = p.parse("give it a quarter turn anticlockwise", None);
    assert_eq!(
        (r.op, r.dir, r.val),
        (
            Some(Op::Rotate),
            Some(Direction::Named(NamedDir::Ccw)),
            Some(90.0)
        )
    );
}

#[test]
fn never_guesses() {
    let p = p();
    for (text, why) in [
        ("move it 3 metres forward", "beyond"),
        ("rotate 200 degrees clockwise", "beyond"),
        ("move 5 cm this way", "which direction"),
        ("move left", "how far"),
        ("move left five", "what?"),
        ("rotate 30 degrees", "which way"),
        ("what is the weather like", "question"),
        ("do not move left 5 cm", "negated"),
        ("move it 5 cm to the", "cut off"),
        ("", "nothing"),
        ("zxqv blorp", "no words"),
    ] {
        let r = p.parse(text, None);
        assert!(!r.understood, "{text:?} was understood");
        let reason = r.reason.clone().unwrap_or_default();
        assert!(
            reason.contains(why),
            "{text:?}: reason {reason:?}, wanted {why:?}"
        );
        assert!(r.to_instruction(Source::Speech).is_none());
    }
    // a safety command stays a command even when cut off or negated
    assert!(p.parse("stop, do not move", None).understood);
}

#[test]
fn json_names_and_protocol_conversion() {
    let p = p();
    let r = p.parse("move 10 cm to the left", None);
    let j = serde_json::to_value(&r).unwrap();
    assert_eq!(j["understood"], true);
    assert_eq!(j["op"], "move");
    assert_eq!(j["dir"], "left");
    assert_eq!(j["val"], 10.0);
    assert_eq!(j["unit"], "cm");
    assert!(j["reason"].is_null());
    assert!(j["confidence"].as_f64().unwrap() > 0.6);
    let keys: Vec<&String> = j.as_object().unwrap().keys().collect();
    assert_eq!(keys.len(), 7);
    let v = serde_json::to_value(p.parse("move 2 cm that way", Some([1.0, 0.0, 0.0]))).unwrap();
    assert_eq!(v["dir"], serde_json::json!([1.0, 0.0, 0.0]));
    let s = serde_json::to_value(p.parse("stop", None)).unwrap();
    assert!(s["dir"].is_null() && s["val"].is_null() && s["unit"].is_null());

    let ins = r.to_instruction(Source::Speech).unwrap();
    assert_eq!(ins.op, Op::Move);
    assert_eq!(ins.dir, Some(Direction::Named(NamedDir::Left)));
    assert_eq!(
        (ins.val, ins.unit, ins.source),
        (Some(10.0), Some(Unit::Cm), Source::Speech)
    );
    let fb = r.to_feedback(42, "move 10 cm to the left", None, Source::Speech);
    assert!(fb.understood && fb.instruction == Some(ins) && fb.reason == "move 10 cm left");
    let bad = p.parse("move it 3 metres forward", None);
    let fb = bad.to_feedback(43, "move it 3 metres forward", None, Source::Speech);
    assert!(!fb.understood && fb.instruction.is_none() && fb.reason.contains("0.5 m"));
}

#[test]
fn jsonl_lines() {
    let p = p();
    let out = intent_jsonl(
        &p,
        "{\"speech\": \"move 5 cm this way\", \"gesture\": {\"kind\": \"point\", \"dir\": [0, 0, 2]}}\n\
         \n\
         {\"speech\": null, \"gesture\": {\"kind\": \"fist\"}}\n\
         not json\n",
    );
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3);
    assert_eq!(lines[0]["dir"], serde_json::json!([0.0, 0.0, 1.0]));
    assert_eq!(lines[1]["op"], "close");
    assert_eq!(lines[2]["understood"], false);
    assert!(
        lines[2]["reason"]
            .as_str()
            .unwrap()
            .starts_with("bad input line")
    );
}

#[test]
fn arbitrary_text_never_panics_and_never_exceeds_the_limits() {
    use farhand_intent::corpus::SplitMix64;
    let p = p();
    let words = [
        "move",
        "10",
        "cm",
        "left",
        "rotate",
        "999999999999",
        "1e309",
        "point",
        "and",
        "a",
        "half",
        "degrees",
        "this",
        "way",
        "stop",
        "é",
        "日本",
        "-",
        ".",
        "'s",
        "don't",
        "°",
        "%",
        "inch",
        "minus",
        "hundred",
        "thousand",
        "there",
        "?",
        "meter",
        "turn",
        "clockwise",
        "up",
        "foot",
    ];
    let mut r = SplitMix64::new(99);
    for _ in 0..3000 {
        let n = r.below(14);
        let mut s = String::new();
        for _ in 0..n {
            s.push_str(r.pick(&words));
            if r.chance(0.8) {
                s.push(' ');
            }
        }
        let res = p.parse(
            &s,
            if r.chance(0.5) {
                Some([0.0, 0.0, 0.0])
            } else {
                Some([1.0, 2.0, 2.0])
            },
        );
        assert!((0.0..=1.0).contains(&res.confidence), "{s:?}");
        if res.understood {
            if let (Some(v), Some(u)) = (res.val, res.unit) {
                let si = f64::from(v) * u.to_si();
                if u == Unit::Deg {
                    assert!(v > 0.0 && v <= 180.0, "{s:?} -> {v} deg");
                } else {
                    assert!(si > 0.0 && si <= 0.5 + 1e-9, "{s:?} -> {si} m");
                }
            }
        } else {
            assert!(res.reason.is_some(), "{s:?}");
        }
    }
    // very long input is bounded
    let long = "move ten centimetres left ".repeat(2000);
    let _ = p.parse(&long, None);
}

#[test]
fn a_stop_word_stops_whatever_else_is_said() {
    let p = p();
    for text in [
        "move left 5 cm stop",
        "move left 5 cm, stop!",
        "stop, move left 5 cm",
        "halt move left 5 cm",
        "abort move left 5 cm",
        "move left 5 cm, emergency",
        "move left 5 cm freeze",
        "rotate 90 degrees clockwise stop",
        "open the gripper stop",
    ] {
        let r = p.parse(text, None);
        assert!(r.understood && r.op == Some(Op::Stop), "{text:?}: {r:?}");
    }
    // Pausing and ending follow mode stay what they are.
    let r = p.parse("stop following my hand", None);
    assert_eq!(r.op, Some(Op::StopFollow), "{r:?}");
    let r = p.parse("pause", None);
    assert_eq!(r.op, Some(Op::Pause), "{r:?}");
}

#[test]
fn a_command_negated_or_taken_back_is_not_executed() {
    let p = p();
    for text in [
        "under no circumstances move left 5 cm",
        "no need to move left 5 cm",
        "avoid moving left 5 cm",
        "refrain from moving left 5 cm",
        "move up 5 cm cancel that",
        "move up 5 cm scratch that",
        "move up 5 cm nope",
        "move up 5 cm just kidding",
        "move left 5 cm no wait",
        "open the gripper, no",
    ] {
        let r = p.parse(text, None);
        assert!(!r.understood, "{text:?} was executed: {r:?}");
    }
    // What takes back or stops survives its own words.
    for (text, op) in [
        ("cancel the last move", Op::Undo),
        ("no more following please", Op::StopFollow),
        ("no no stop", Op::Stop),
    ] {
        let r = p.parse(text, None);
        assert!(r.understood && r.op == Some(op), "{text:?}: {r:?}");
    }
}

#[test]
fn a_thousands_comma_is_not_a_decimal_point() {
    let p = p();
    for text in [
        "move up 1,000 mm",
        "move left 5,000 mm",
        "move up 12,345 mm",
    ] {
        let r = p.parse(text, None);
        assert!(!r.understood, "{text:?}: {r:?}");
        let why = r.reason.unwrap_or_default();
        assert!(why.contains("beyond the 0.5 m limit"), "{text:?}: {why}");
    }
    let r = p.parse("rotate 1,800 degrees clockwise", None);
    assert!(!r.understood, "{r:?}");
    // A decimal comma is still one.
    let r = p.parse("move left 2,5 cm", None);
    assert_eq!((r.val, r.unit), (Some(2.5), Some(Unit::Cm)), "{r:?}");
}

#[test]
fn a_fraction_after_the_unit_counts_and_nothing_said_is_dropped() {
    let p = p();
    for (text, val, unit) in [
        ("move up a foot and a half", 18.0, Unit::In),
        ("move up an inch and a half", 1.5, Unit::In),
        ("move up 4 cm and a half", 4.5, Unit::Cm),
        ("move the gripper 5 cm left", 5.0, Unit::Cm),
    ] {
        let r = p.parse(text, None);
        assert!(r.understood, "{text:?}: {r:?}");
        assert_eq!((r.val, r.unit), (Some(val), Some(unit)), "{text:?}");
    }
    let r = p.parse("rotate the gripper 90 degrees clockwise", None);
    assert!(r.understood && r.op == Some(Op::Rotate), "{r:?}");
    // Two instructions in one, or a repetition, are refused rather than half done.
    for text in [
        "close the gripper and move up 4 cm",
        "move left 5 cm and open the gripper",
        "move left 5 cm twice",
        "keep moving left 5 cm",
        "rotate 90 degrees clockwise repeatedly",
    ] {
        let r = p.parse(text, None);
        assert!(!r.understood, "{text:?} was executed: {r:?}");
    }
}

#[test]
fn politeness_purposes_and_decimal_commas_are_not_refusals() {
    let p = p();
    for (text, val, unit) in [
        ("no problem, move left 5 cm", 5.0, Unit::Cm),
        ("move left 5 cm, no rush", 5.0, Unit::Cm),
        ("move up 5 cm to avoid the table", 5.0, Unit::Cm),
        ("move left 5 cm, keep the gripper closed", 5.0, Unit::Cm),
        ("move left 0,125 m", 0.125, Unit::M),
        ("move up 1,5 cm", 1.5, Unit::Cm),
    ] {
        let r = p.parse(text, None);
        assert!(r.understood, "{text:?}: {r:?}");
        assert_eq!((r.val, r.unit), (Some(val), Some(unit)), "{text:?}");
    }
    // "0,200 mm" is 0.2 mm: too small, refused (not 200 mm).
    let r = p.parse("move left 0,200 mm", None);
    assert!(!r.understood, "{r:?}");
    assert!(r.reason.unwrap_or_default().contains("too small"));
}

#[test]
fn two_instructions_repetitions_and_foreign_objects_are_refused() {
    let p = p();
    for text in [
        // two ops in one utterance
        "close the gripper and go home",
        "slow down and follow my hand",
        "open the gripper and then close it",
        "go home then calibrate",
        // a repetition or a condition the instruction cannot carry
        "move right 1 cm over and over",
        "keep nudging it forward 2 mm every second",
        "move up 2 cm every 5 seconds",
        "move left 3 cm until it touches the box",
        // carrying on with a direction is a move without a distance
        "go left um",
        "keep going left",
        "keep rotating clockwise",
        // not the gripper, not the hand to follow
        "open the fridge",
        "close the window",
        "open spotify",
        "close tab",
        "open the 3d printer",
        "my hand is getting tired",
        "my hand goes numb after a while",
        "stay with me",
        // a place, not the floor or the ceiling
        "move it 2 cm closer to the table edge",
        "bring it 3 cm closer to the floor marker",
        "move 2 cm toward the ceiling light",
        // more repetitions and two ops
        "move left 3 cm till it touches",
        "move 2 cm left every couple of seconds",
        "keep going back",
        "close the gripper or go home",
        // forward is a direction too: carrying on might go another way
        "go forward",
        "keep going forward",
        "continue forward",
        "proceed forward",
    ] {
        let r = p.parse(text, None);
        assert!(!r.understood, "{text:?} was executed: {r:?}");
    }
    // one instruction, whatever the "and"
    for (text, op) in [
        ("move it two and a half centimetres left", Op::Move),
        ("right, carry on", Op::Resume),
        ("okay continue where you left off", Op::Resume),
        ("come with me", Op::Follow),
        ("do what my hand does", Op::Follow),
        ("cease following my hand", Op::StopFollow),
        ("stop and go home", Op::Stop),
        ("close the gripper gently and slowly", Op::Close),
        ("move left 2 cm nice and slowly", Op::Move),
        ("lift it 2 cm and hold it there", Op::Move),
        ("rotate 30 degrees clockwise and go slow", Op::Rotate),
        ("keep something in mind, move left 2 cm", Op::Move),
        ("keep up with my hand", Op::Follow),
        ("right carry on", Op::Resume),
        ("back to work", Op::Resume),
        ("go ahead", Op::Resume),
        ("ok go ahead now", Op::Resume),
        ("go ahead and continue", Op::Resume),
        ("open a tiny bit", Op::HalfOpen),
        ("close the rest of the way", Op::Close),
        ("open the clamp", Op::Open),
        ("close on the cup", Op::Close),
        ("open up", Op::Open),
    ] {
        let r = p.parse(text, None);
        assert!(r.understood && r.op == Some(op), "{text:?}: {r:?}");
    }
}

#[test]
fn fractions_and_places_are_read() {
    let p = p();
    for (text, dir, val, unit) in [
        ("up by a tenth of a metre", NamedDir::Up, 0.1, Unit::M),
        (
            "an eighth of a turn clockwise",
            NamedDir::Cw,
            45.0,
            Unit::Deg,
        ),
        ("retreat three inches", NamedDir::Back, 3.0, Unit::In),
        (
            "bring it a centimetre closer to the ground",
            NamedDir::Down,
            1.0,
            Unit::Cm,
        ),
        ("move right 2 inch is", NamedDir::Right, 2.0, Unit::In),
        (
            "move left one eighth of an inch",
            NamedDir::Left,
            0.125,
            Unit::In,
        ),
        // the unit said apart from its number, a closing hedge, "close" meaning near
        (
            "in millimetres, move down eighteen",
            NamedDir::Down,
            18.0,
            Unit::Mm,
        ),
        ("in feet, raise it one", NamedDir::Up, 12.0, Unit::In),
        (
            "ok um to the right like 8 mm I think",
            NamedDir::Right,
            8.0,
            Unit::Mm,
        ),
        (
            "okay that's close, nudge it right two millimetres",
            NamedDir::Right,
            2.0,
            Unit::Mm,
        ),
    ] {
        let r = p.parse(text, None);
        assert!(r.understood, "{text:?}: {r:?}");
        assert_eq!(r.dir, Some(Direction::Named(dir)), "{text:?}");
        assert_eq!(r.val, Some(val as f32), "{text:?}");
        assert_eq!(r.unit, Some(unit), "{text:?}");
    }
    // three quarters of a turn is beyond the limit, not a quarter turn
    let r = p.parse("three quarter turn clockwise", None);
    assert!(!r.understood && r.op == Some(Op::Rotate), "{r:?}");
    // a count or a fraction before a fraction is a second number, not one to drop
    for text in [
        "rotate three eighth of a turn clockwise",
        "move left half a tenth of a metre",
        "move up a quarter of a tenth of a metre",
        // the same distance twice is two moves, not a repair
        "move left 2 cm then another 2 cm",
        "move up 1 cm, 1 cm, 1 cm",
    ] {
        let r = p.parse(text, None);
        assert!(!r.understood, "{text:?}: {r:?}");
    }
    // "open it" alone opens all the way; half open needs a word that says so
    assert_eq!(p.parse("open it", None).op, Some(Op::Open));
    assert_eq!(p.parse("open it a bit", None).op, Some(Op::HalfOpen));
}

#[test]
fn a_second_review_of_the_new_rules() {
    let p = p();
    // never a move, an open or a close these do not say
    for text in [
        "in 5 seconds, move up a few millimetres",
        "set speed to 2, move left a few centimetres",
        "move up 2, wait, centimetres?",
        "inch it forward 2",
        "mm, move left 5",
        "drop it closer to the floor",
        "right then down 2 cm",
        "right please, then up 2 cm",
        "close the hand tracking window",
        "close the right tab",
        "close all tabs",
        "open all the doors",
        "close enough",
        "pretty close",
        "carry on back to the left",
        "keep going, in the direction I am pointing",
        "ignore what my hand does",
        "come with me to lunch",
        "stick with my plan",
    ] {
        let r = p.parse(text, None);
        assert!(!r.understood, "{text:?} was executed: {r:?}");
    }
    // "N in <unit>" is that unit, not inches
    for (text, val, unit) in [
        ("move down eighteen in millimetres", 18.0, Unit::Mm),
        ("move left 5 in centimetres", 5.0, Unit::Cm),
    ] {
        let r = p.parse(text, None);
        assert!(
            r.understood && r.val == Some(val) && r.unit == Some(unit),
            "{text:?}: {r:?}"
        );
    }
    // a partial open stays partial; a plain one opens
    for (text, op) in [
        ("open it a hair", Op::HalfOpen),
        ("open it 10 percent", Op::HalfOpen),
        ("open it most of the way", Op::HalfOpen),
        ("could you open the gripper please", Op::Open),
        ("grab it and hold on", Op::Close),
        ("undo that and try again", Op::Undo),
        ("close the manipulator", Op::Close),
        ("move left 2 cm and then wait", Op::Move),
    ] {
        let r = p.parse(text, None);
        assert!(r.understood && r.op == Some(op), "{text:?}: {r:?}");
    }
}

#[test]
fn reports_of_what_happened_are_not_commands() {
    let p = p();
    for text in [
        "it moved left about two centimetres",
        "the arm rotated 30 degrees clockwise",
        "you moved it 5 cm too far",
        "it has gone up 2 cm",
    ] {
        let r = p.parse(text, None);
        assert!(!r.understood, "{text:?} was executed: {r:?}");
    }
    for (text, op) in [
        ("continue where you stopped", Op::Resume),
        ("go on then", Op::Resume),
        ("open the jaws partway", Op::HalfOpen),
    ] {
        let r = p.parse(text, None);
        assert!(r.understood && r.op == Some(op), "{text:?}: {r:?}");
    }
    // "and then" at the end is still cut off
    assert!(!p.parse("move left 2 cm and then", None).understood);
}

#[test]
fn a_third_review_of_the_new_rules() {
    let p = p();
    for text in [
        "play the video",
        "continue the presentation",
        "carry on talking",
        "follow the recipe",
        "track my package",
        "we should move it 2 cm left later",
        "it moved left about two centimetres",
        "open the box",
    ] {
        let r = p.parse(text, None);
        assert!(!r.understood, "{text:?} was executed: {r:?}");
    }
    for (text, op) in [
        // a stop word beyond "stop following" stops
        ("stop following, stop!", Op::Stop),
        ("stop following my hand", Op::StopFollow),
        // a report, then the command
        ("it moved too far, move back 2 cm", Op::Move),
        ("it stopped, carry on", Op::Resume),
        ("that went too far undo it", Op::Undo),
        ("keep following me", Op::Follow),
        ("continue following my hand", Op::Follow),
        ("now copy what my hand does", Op::Follow),
        ("open it wide", Op::Open),
        ("open it gently", Op::Open),
        ("semi open the gripper", Op::HalfOpen),
        ("open it a notch", Op::HalfOpen),
        ("close it around the jar", Op::Close),
        ("close on the box", Op::Close),
        ("carry on from there", Op::Resume),
        ("no worries carry on", Op::Resume),
    ] {
        let r = p.parse(text, None);
        assert!(r.understood && r.op == Some(op), "{text:?}: {r:?}");
    }
}

#[test]
fn a_take_back_after_a_command_is_no_undo() {
    // "cancel that" after a command takes that command back (it never ran): undoing the
    // instruction before it would move the arm
    let p = p();
    for text in [
        "move left no wait cancel that",
        "move left sorry cancel that",
        "go home, no, cancel that",
        "rotate clockwise 20 degrees, scratch that",
        "undo, no wait, cancel that",
    ] {
        let r = p.parse(text, None);
        assert!(!r.understood, "{text:?} was executed: {r:?}");
    }
    for text in [
        "cancel the last move",
        "cancel that",
        "no undo that",
        "no no undo the last move please",
    ] {
        let r = p.parse(text, None);
        assert!(r.understood && r.op == Some(Op::Undo), "{text:?}: {r:?}");
    }
}

#[test]
fn a_wish_with_a_participle_is_a_request_not_a_report() {
    let p = p();
    for (text, op, dir, val, unit) in [
        (
            "i want it moved left 6 mm",
            Op::Move,
            NamedDir::Left,
            6.0,
            Unit::Mm,
        ),
        (
            "I need the arm lifted 2 cm",
            Op::Move,
            NamedDir::Up,
            2.0,
            Unit::Cm,
        ),
        (
            "i'd like the gripper lowered 5 millimetres",
            Op::Move,
            NamedDir::Down,
            5.0,
            Unit::Mm,
        ),
        (
            "i'd like it rotated clockwise 15 degrees",
            Op::Rotate,
            NamedDir::Cw,
            15.0,
            Unit::Deg,
        ),
        (
            "we need it turned anticlockwise 30 degrees",
            Op::Rotate,
            NamedDir::Ccw,
            30.0,
            Unit::Deg,
        ),
    ] {
        let r = p.parse(text, None);
        assert!(
            r.understood
                && r.op == Some(op)
                && r.dir == Some(Direction::Named(dir))
                && r.val == Some(val)
                && r.unit == Some(unit),
            "{text:?}: {r:?}"
        );
    }
    for text in [
        "it moved left 2 cm",
        "i think it rotated 30 degrees clockwise",
        "i would have moved it left 2 cm",
        "i wanted it moved left but it went right",
        "i want the door opened",
        "i want it moved 2 metres left",
        "i don't want it moved left",
    ] {
        let r = p.parse(text, None);
        assert!(!r.understood, "{text:?} was executed: {r:?}");
    }
}

#[test]
fn conditions_relayed_words_examples_and_other_peoples_undos_are_not_commands() {
    // each of these moved the arm (or undid its last move) before
    let p = p();
    for text in [
        // a condition the instruction cannot carry: it would run at once
        "if it slips move it up 2 cm",
        "move it up 2 cm if it slips",
        "unless it's stuck move left 2 cm",
        "as soon as the gripper closes move up 2 cm",
        "once the gripper is closed lift it 2 cm",
        "move left 2 cm in case it's blocked",
        "open the gripper when it is over the tray",
        "whenever it drifts move it back 5 mm",
        "if you see it slip move it up 2 cm",
        "if you feel resistance move up 2 cm",
        "once you are above the box move down 5 cm",
        "as soon as you touch the part close the gripper",
        "move left 2 cm when a part falls",
        "move down 5 cm if that is safe",
        // someone else's words, or words for someone else
        "he said move left 2 cm",
        "the manual says rotate it 90 degrees clockwise",
        "she told me to move it left 2 cm",
        "tell him to move left 2 cm",
        "he wants it moved up 2 cm",
        "the test case says move left 2 cm",
        "the instructions say close the gripper",
        "they say rotate it 90 degrees clockwise",
        "i was told to move it left 2 cm",
        "in the video he moves it left 2 cm",
        "the last guy moved it left 2 cm",
        // an example or a what-if
        "imagine moving it left 2 cm",
        "pretend to move left 2 cm",
        "for example move left 2 cm",
        "say move left 2 cm",
        // the speaker's own hands
        "i'll move it left 2 cm myself",
        "i'll open it by hand",
        // an undo of something else
        "undo my last email",
        "undo the typo",
        "undo that typo",
    ] {
        let r = p.parse(text, None);
        assert!(!r.understood, "{text:?} was executed: {r:?}");
        assert!(r.reason.is_some(), "{text:?}: no reason");
    }
    for (text, op) in [
        // polite forms are no condition
        ("if you could move it left 2 cm", Op::Move),
        ("if possible move up 2 cm", Op::Move),
        ("move up 2 cm if that's ok", Op::Move),
        ("if we could move it up a centimetre", Op::Move),
        ("when you're ready move left 2 cm", Op::Move),
        ("as soon as possible move up 2 cm", Op::Move),
        ("move left 2 cm once", Op::Move),
        ("after that move up 2 cm", Op::Move),
        // the operator's own words, and words for the robot
        ("i said move left 2 cm", Op::Move),
        ("tell it to move left 2 cm", Op::Move),
        ("ask the robot to move left 2 cm", Op::Move),
        ("the robot should move left 2 cm", Op::Move),
        ("let's move it left 2 cm", Op::Move),
        ("try moving left 2 cm", Op::Move),
        ("a bit lower, say 1 cm", Op::Move),
        // the robot's own steps
        ("undo the last move", Op::Undo),
        ("undo the rotation", Op::Undo),
        ("undo the last rotate", Op::Undo),
        ("undo that please", Op::Undo),
        ("if you would move it left 2 cm", Op::Move),
        ("as soon as you can move up 2 cm", Op::Move),
        ("when you can move left 2 cm", Op::Move),
        ("undo that", Op::Undo),
        // a stop leans safe whatever else is said
        ("if it slips stop", Op::Stop),
        ("he said stop", Op::Stop),
    ] {
        let r = p.parse(text, None);
        assert!(r.understood && r.op == Some(op), "{text:?}: {r:?}");
    }
}

#[test]
fn a_bare_reset_is_not_a_drive_home() {
    // after a stop, "reset" means clear it to many operators: it drove the arm home
    let p = p();
    for text in [
        "reset",
        "reset please",
        "ok reset",
        "reset the error",
        "reset it",
    ] {
        let r = p.parse(text, None);
        assert!(!r.understood, "{text:?} was executed: {r:?}");
    }
    for text in ["reset the arm", "reset position", "please reset the robot"] {
        let r = p.parse(text, None);
        assert!(r.understood && r.op == Some(Op::Home), "{text:?}: {r:?}");
    }
}
