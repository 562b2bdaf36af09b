//! Fusion on timed event scripts.

use std::sync::Arc;

use farhand_intent::IntentParser;
use farhand_intent::fusion::{Fuser, FusionParams, simulate};
use farhand_intent::parser::WHICH_DIRECTION;
use farhand_protocol::message::{Direction, GestureText, Op, Source, SpeechText, TranscriptSource};

const S: u64 = 1_000_000;

fn speech(t: u64, text: &str) -> SpeechText {
    SpeechText {
        time_us: t,
        text: text.into(),
        is_final: true,
        source: TranscriptSource::Speech,
        confidence: 0.9,
    }
}

fn gesture(label: &str, start: u64, end: u64, dir: Option<[f32; 3]>) -> GestureText {
    GestureText {
        start_us: start,
        end_us: end,
        label: label.into(),
        confidence: 0.9,
        dir,
    }
}

fn fuser() -> Fuser {
    Fuser::new(Arc::new(IntentParser::default()), FusionParams::default()).unwrap()
}

fn drain(f: &mut Fuser, now: u64) -> Vec<farhand_intent::fusion::FusedOutput> {
    std::iter::from_fn(|| f.poll(now)).collect()
}

#[test]
fn point_during_the_utterance_is_bound_at_once() {
    let mut f = fuser();
    // "move 5 cm in this direction" said at 10 s; the point covers the deictic word
    f.push_gesture(&gesture(
        "point",
        10 * S + 600_000,
        11 * S + 400_000,
        Some([0.0, 0.0, 2.0]),
    ));
    f.push_speech(&speech(10 * S, "move 5 cm in this direction"));
    let out = drain(&mut f, 12 * S);
    assert_eq!(out.len(), 1);
    let o = &out[0];
    assert!(o.result.understood);
    assert_eq!(o.source, Source::Fused);
    assert_eq!(o.result.dir, Some(Direction::Vector([0.0, 0.0, 1.0])));
    assert_eq!(o.gesture.as_deref(), Some("point"));
    let ins = o.instruction().unwrap();
    assert_eq!(
        (ins.op, ins.val, ins.source),
        (Op::Move, Some(5.0), Source::Fused)
    );
    assert!(o.feedback().understood);
}

#[test]
fn late_gesture_within_the_window_is_bound_when_it_arrives_or_the_window_closes() {
    let mut f = fuser();
    f.push_speech(&speech(10 * S, "move it three centimetres that way"));
    // nothing yet: the window is open
    assert!(drain(&mut f, 10 * S + 500_000).is_empty());
    let deadline = f.poll_timeout().unwrap();
    assert!(deadline > 11 * S && deadline < 13 * S);
    // a point that starts 1 s after the deictic word (not covering it)
    f.push_gesture(&gesture(
        "point",
        12 * S + 300_000,
        12 * S + 900_000,
        Some([1.0, 0.0, 0.0]),
    ));
    assert!(drain(&mut f, deadline - 1).is_empty());
    let out = drain(&mut f, deadline);
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].result.dir, Some(Direction::Vector([1.0, 0.0, 0.0])));
}

#[test]
fn no_gesture_means_which_direction_after_the_window() {
    let mut f = fuser();
    f.push_speech(&speech(10 * S, "move 5 cm in this direction"));
    // a pointing gesture far outside the window does not count
    f.push_gesture(&gesture("point", 20 * S, 21 * S, Some([1.0, 0.0, 0.0])));
    assert!(
        drain(&mut f, 11 * S).is_empty(),
        "answered before the window closed"
    );
    let out = drain(&mut f, 14 * S);
    assert_eq!(out.len(), 1);
    assert!(!out[0].result.understood);
    assert_eq!(out[0].result.reason.as_deref(), Some(WHICH_DIRECTION));
    assert!(out[0].instruction().is_none());
    assert_eq!(f.poll_timeout(), None);
}

#[test]
fn gesture_only_commands_and_follow_state() {
    let mut f = fuser();
    // a brief open palm is not a pause; a held one is
    f.push_gesture(&gesture("open_palm", S, S + 200_000, None));
    assert!(drain(&mut f, 2 * S).is_empty());
    f.push_gesture(&gesture("open_palm", 3 * S, 3 * S + 800_000, None));
    let out = drain(&mut f, 4 * S);
    assert_eq!(out.len(), 1);
    assert_eq!(
        (out[0].result.op, out[0].source),
        (Some(Op::Pause), Source::Gesture)
    );
    f.push_gesture(&gesture("fist", 5 * S, 5 * S + 300_000, None));
    assert_eq!(drain(&mut f, 6 * S)[0].result.op, Some(Op::Close));
    // follow my hand ... stop following
    f.push_speech(&speech(7 * S, "follow my hand"));
    assert_eq!(drain(&mut f, 8 * S)[0].result.op, Some(Op::Follow));
    assert!(f.is_following());
    f.push_speech(&speech(9 * S, "stop following my hand"));
    assert_eq!(drain(&mut f, 10 * S)[0].result.op, Some(Op::StopFollow));
    assert!(!f.is_following());
    // a transcript the recogniser itself doubts is not parsed
    let mut doubtful = speech(10 * S + 500_000, "move 5 cm left");
    doubtful.confidence = 0.1;
    f.push_speech(&doubtful);
    let out = drain(&mut f, 11 * S);
    assert!(!out[0].result.understood);
    assert_eq!(
        out[0].result.reason.as_deref(),
        Some("I did not hear that clearly")
    );
    // interim transcripts are ignored
    let mut interim = speech(11 * S, "stop");
    interim.is_final = false;
    f.push_speech(&interim);
    assert!(drain(&mut f, 12 * S).is_empty());
}

#[test]
fn two_utterances_get_their_own_gestures() {
    let mut f = fuser();
    f.push_speech(&speech(10 * S, "move 5 cm this way"));
    f.push_speech(&speech(12 * S, "move 2 cm that way"));
    f.push_gesture(&gesture(
        "point",
        12 * S + 100_000,
        12 * S + 900_000,
        Some([0.0, 1.0, 0.0]),
    ));
    f.push_gesture(&gesture(
        "point",
        10 * S + 200_000,
        11 * S,
        Some([1.0, 0.0, 0.0]),
    ));
    let mut out = drain(&mut f, 20 * S);
    out.sort_by_key(|o| o.time_us);
    assert_eq!(out.len(), 2);
    assert_eq!(out[0].result.dir, Some(Direction::Vector([1.0, 0.0, 0.0])));
    assert_eq!(out[1].result.dir, Some(Direction::Vector([0.0, 1.0, 0.0])));
}

#[test]
fn scripted_stream_with_jitter_binds_at_least_99_percent() {
    let p = Arc::new(IntentParser::default());
    let r = simulate(p, &FusionParams::default(), 7, 2000).unwrap();
    assert!(r.with_gesture > 1000 && r.without_gesture > 100, "{r:?}");
    assert!(r.binding_accuracy >= 0.99, "{r:?}");
    assert!(r.decoys_ignored as f64 >= 0.99 * r.decoys as f64, "{r:?}");
    assert_eq!(r.gesture_commands_right, r.gesture_commands, "{r:?}");
}

#[test]
fn bad_params_are_rejected() {
    let p = Arc::new(IntentParser::default());
    let bad = FusionParams {
        window_us: 0,
        ..FusionParams::default()
    };
    assert!(Fuser::new(p, bad).is_err());
}

#[test]
fn a_stop_cancels_a_move_waiting_for_its_gesture() {
    // "move it 5 cm this way" at 0 s, "stop" at 1.2 s, then a point at 1.4-1.6 s: the move
    // must not run after the stop
    let mut f = fuser();
    f.push_speech(&speech(0, "move it 5 cm this way"));
    f.push_speech(&speech(1_200_000, "stop"));
    f.push_gesture(&gesture(
        "point",
        1_400_000,
        1_600_000,
        Some([0.0, 0.6, 0.8]),
    ));
    let out = drain(&mut f, 4 * S);
    let understood: Vec<_> = out
        .iter()
        .filter(|o| o.result.understood)
        .map(|o| o.result.op)
        .collect();
    assert_eq!(understood, vec![Some(Op::Stop)], "{out:?}");
    assert!(
        out.iter().any(|o| !o.result.understood
            && o.result.op == Some(Op::Move)
            && o.result
                .reason
                .as_deref()
                .is_some_and(|r| r.starts_with("cancelled"))),
        "{out:?}"
    );
}

#[test]
fn a_deictic_utterance_stamped_at_the_end_of_the_clock_waits_without_overflow() {
    let mut f = fuser();
    // the deictic word's time, t + k * word_us, overflowed (a panic in debug builds)
    f.push_speech(&speech(u64::MAX - 1, "move 5 cm in this direction"));
    let out = drain(&mut f, u64::MAX);
    assert_eq!(out.len(), 1);
    assert!(!out[0].result.understood);
    assert_eq!(out[0].result.reason.as_deref(), Some(WHICH_DIRECTION));
}
