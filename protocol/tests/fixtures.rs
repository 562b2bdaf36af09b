//! Known bytes -> known values, one fixture per message kind, so the format cannot drift
//! silently. Also the size budget.

mod common;

use common::sample_frames;
use farhand_protocol::message::{Hand, HandFrame, Kind, MotionTarget, Pose};
use farhand_protocol::{Frame, Message, channel};

const FIXTURES: &str = include_str!("fixtures/frames.txt");

fn fixtures() -> Vec<(String, Vec<u8>)> {
    FIXTURES
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let (name, hex) = l.split_once(' ').expect("name and hex");
            (name.to_owned(), hex::decode(hex.trim()).expect("hex"))
        })
        .collect()
}

/// Kinds whose encoding quantizes (their decoded value is compared with tolerance).
fn quantized(k: Kind) -> bool {
    matches!(
        k,
        Kind::HandFrame | Kind::MotionTarget | Kind::RobotState | Kind::ViewerPose
    )
}

/// Prints the fixture lines (`cargo test -p farhand-protocol --test fixtures print_fixtures
/// -- --ignored --nocapture`) for a deliberate wire-format change.
#[test]
#[ignore = "prints the fixture file for a deliberate format change"]
fn print_fixtures() {
    for f in sample_frames() {
        println!("{:?} {}", f.message.kind(), hex::encode(f.to_bytes()));
    }
}

#[test]
fn every_kind_has_a_fixture() {
    let names: Vec<String> = fixtures().into_iter().map(|(n, _)| n).collect();
    for k in Kind::ALL {
        assert!(names.contains(&format!("{k:?}")), "no fixture for {k:?}");
    }
}

#[test]
fn fixtures_decode_to_the_known_values_and_encode_back() {
    let samples = sample_frames();
    for ((name, bytes), sample) in fixtures().into_iter().zip(samples) {
        assert_eq!(name, format!("{:?}", sample.message.kind()));
        assert_eq!(sample.to_bytes(), bytes, "{name}: encoder output changed");
        let decoded = Frame::decode(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(decoded.to_bytes(), bytes, "{name}: re-encoding differs");
        assert_eq!(decoded.channel, sample.channel);
        assert_eq!(decoded.seq, sample.seq);
        assert_eq!(decoded.timestamp_us, sample.timestamp_us);
        assert_eq!(decoded.ack, sample.ack);
        if !quantized(sample.message.kind()) {
            assert_eq!(decoded.message, sample.message, "{name}");
        }
    }
}

#[test]
fn quantized_fixtures_decode_within_the_quantum() {
    let f = fixtures();
    let (_, motion) = f.iter().find(|(n, _)| n == "MotionTarget").unwrap();
    let Message::MotionTarget(m) = Frame::decode(motion).unwrap().message else {
        panic!()
    };
    let want = [0.45f32, -0.1, 0.3];
    for (a, b) in m.pose.position.iter().zip(want) {
        assert!((a - b).abs() <= 0.5e-4 + 1e-6);
    }
    assert_eq!(m.gripper, 1.0);
    assert_eq!(m.time_us, 2_000_000);
    let (_, hand) = f.iter().find(|(n, _)| n == "HandFrame").unwrap();
    let Message::HandFrame(h) = Frame::decode(hand).unwrap().message else {
        panic!()
    };
    assert_eq!(h.hand, Hand::Right);
    assert_eq!(h.confidence, 1.0);
    let joints = h.joints.expect("joints present");
    let want = common::sample_joints([0.1, 1.2, -0.3]);
    for (a, b) in joints.iter().zip(want.iter()) {
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() <= 0.5e-4 + 2e-6, "{a:?} vs {b:?}");
        }
    }
}

#[test]
fn size_budget_holds() {
    let motion = Frame::new(
        channel::MOTION,
        u32::MAX,
        Message::MotionTarget(MotionTarget {
            time_us: (1 << 48) - 1,
            pose: Pose::default(),
            gripper: 0.5,
        }),
    );
    assert!(motion.to_bytes().len() <= 48, "{}", motion.to_bytes().len());
    let hand = Frame::new(
        channel::HAND,
        u32::MAX,
        Message::HandFrame(HandFrame {
            hand: Hand::Left,
            time_us: 1,
            confidence: 0.5,
            palm: Pose::default(),
            joints: Some(common::sample_joints([0.0; 3])),
        }),
    );
    assert!(hand.to_bytes().len() <= 200, "{}", hand.to_bytes().len());
}

#[test]
fn largest_payload_of_every_kind_fits_the_limit() {
    use farhand_protocol::message::*;
    let long = "é".repeat(1000);
    let instruction = Instruction {
        op: Op::Follow,
        dir: Some(Direction::Vector([1.0; 3])),
        val: Some(1.0),
        unit: Some(Unit::Mm),
        source: Source::Fused,
        confidence: 1.0,
        path: vec![[0.5; 3]; 1000],
    };
    let biggest = [
        Message::Feedback(Feedback {
            time_us: 0,
            heard: long.clone(),
            gesture: Some(long.clone()),
            understood: true,
            instruction: Some(instruction.clone()),
            reason: long.clone(),
            confidence: 1.0,
        }),
        Message::Instruction(instruction),
        Message::RobotState(RobotState {
            time_us: 0,
            joints: vec![1.0; 100],
            ee: Pose::default(),
            gripper: 1.0,
            flags: StatusFlags::default(),
        }),
        Message::Nack(Nack {
            channel: 1,
            seqs: vec![7; 1000],
        }),
        Message::Hello(Hello {
            version: 1,
            role: Role::Robot,
            token: long.clone(),
            name: long.clone(),
            resume: Some(1),
        }),
    ];
    for m in biggest {
        let bytes = Frame::new(1, 0, m).to_bytes();
        assert!(
            bytes.len() <= farhand_protocol::frame::MAX_FRAME,
            "{}",
            bytes.len()
        );
        // Over-long parts are cut at their documented bound, and the result decodes.
        Frame::decode(&bytes).expect("decodes");
    }
}
