//! `parse(emit(m)) == m` for every message, up to the documented quantization.

mod common;

use common::*;
use farhand_protocol::message::*;
use farhand_protocol::{AckFields, Frame, Message};
use proptest::prelude::*;

/// Half of the 0.1 mm position quantum plus f32 rounding at the tested ranges.
const POS_TOL_M: f32 = 0.5e-4 + 2e-6;
/// Angle bound of the 48-bit smallest-three quaternion (docs/PROTOCOL.md).
const QUAT_TOL_RAD: f32 = 2.5e-4;

/// Rotation angle between two unit quaternions (q and -q are the same rotation), computed
/// in f64 with the numerically stable `2 atan2(|a - b|, |a + b|)`.
fn quat_angle(a: [f32; 4], b: [f32; 4]) -> f32 {
    let dot: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| f64::from(*x) * f64::from(y))
        .sum();
    let s = if dot < 0.0 { -1.0 } else { 1.0 };
    let (mut d, mut p) = (0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(b) {
        let (x, y) = (f64::from(*x), s * f64::from(y));
        d += (x - y) * (x - y);
        p += (x + y) * (x + y);
    }
    (2.0 * d.sqrt().atan2(p.sqrt())) as f32
}

fn close3(a: [f32; 3], b: [f32; 3], tol: f32) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

fn roundtrip(m: &Message) -> Message {
    let frame = Frame::new(1, 5, m.clone());
    let bytes = frame.to_bytes();
    let back = Frame::decode(&bytes).expect("a frame we emit decodes");
    assert_eq!(back.channel, 1);
    assert_eq!(back.seq, 5);
    back.message
}

fn pose_close(a: &Pose, b: &Pose) -> bool {
    close3(a.position, b.position, POS_TOL_M)
        && quat_angle(a.orientation, b.orientation) <= QUAT_TOL_RAD
}

fn hand_frame() -> impl Strategy<Value = HandFrame> {
    (
        any::<bool>(),
        0u64..(1 << 48),
        0.0f32..=1.0,
        pose(50.0),
        proptest::option::of(proptest::collection::vec(vec3(0.25), 25)),
    )
        .prop_map(|(right, time_us, confidence, palm, joints)| {
            let joints = joints.map(|v| {
                let mut j = Box::new([[0.0f32; 3]; HAND_JOINTS]);
                for (dst, rel) in j.iter_mut().zip(v) {
                    *dst = [
                        palm.position[0] + rel[0],
                        palm.position[1] + rel[1],
                        palm.position[2] + rel[2],
                    ];
                }
                j
            });
            HandFrame {
                hand: if right { Hand::Right } else { Hand::Left },
                time_us,
                confidence,
                palm,
                joints,
            }
        })
}

fn instruction() -> impl Strategy<Value = Instruction> {
    (
        proptest::sample::select(Op::ALL),
        prop_oneof![
            Just(None),
            proptest::sample::select(NamedDir::ALL).prop_map(|d| Some(Direction::Named(d))),
            vec3(10.0).prop_map(|v| Some(Direction::Vector(v))),
        ],
        proptest::option::of(finite(1e4)),
        proptest::option::of(proptest::sample::select(Unit::ALL)),
        proptest::sample::select(Source::ALL),
        0.0f32..=1.0,
        proptest::collection::vec(vec3(1.0), 0..=MAX_PATH),
    )
        .prop_map(
            |(op, dir, val, unit, source, confidence, path)| Instruction {
                op,
                dir,
                val,
                unit,
                source,
                confidence,
                path,
            },
        )
}

fn flags() -> impl Strategy<Value = StatusFlags> {
    (0u16..256).prop_map(|b| StatusFlags::from_bits(b).unwrap())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn hand_frame_round_trips(h in hand_frame()) {
        let Message::HandFrame(back) = roundtrip(&Message::HandFrame(h.clone())) else {
            panic!("kind changed")
        };
        prop_assert_eq!(back.hand, h.hand);
        prop_assert_eq!(back.time_us, h.time_us);
        prop_assert!((back.confidence - h.confidence).abs() <= 0.5 / 63.0 + 1e-6);
        prop_assert!(pose_close(&back.palm, &h.palm), "{:?} vs {:?}", back.palm, h.palm);
        prop_assert_eq!(back.joints.is_some(), h.joints.is_some());
        if let (Some(a), Some(b)) = (&back.joints, &h.joints) {
            for (x, y) in a.iter().zip(b.iter()) {
                // Joints are relative to the quantized palm: one quantum error, plus f32
                // rounding of an absolute coordinate up to 50 m.
                prop_assert!(close3(*x, *y, POS_TOL_M + 8e-6), "{:?} vs {:?}", x, y);
            }
        }
    }

    #[test]
    fn motion_target_round_trips(
        time_us in 0u64..(1 << 48), pose in pose(3.2), gripper in 0.0f32..=1.0
    ) {
        let m = MotionTarget { time_us, pose, gripper };
        let Message::MotionTarget(back) = roundtrip(&Message::MotionTarget(m)) else {
            panic!("kind changed")
        };
        prop_assert_eq!(back.time_us, m.time_us);
        prop_assert!(pose_close(&back.pose, &m.pose));
        prop_assert!((back.gripper - m.gripper).abs() <= 0.5 / 255.0 + 1e-6);
    }

    #[test]
    fn instruction_round_trips_exactly(i in instruction()) {
        prop_assert_eq!(roundtrip(&Message::Instruction(i.clone())), Message::Instruction(i));
    }

    #[test]
    fn robot_state_round_trips(
        time_us in 0u64..(1 << 48),
        joints in proptest::collection::vec(finite(6.3), 0..=MAX_JOINTS),
        ee in pose(5.0),
        gripper in 0.0f32..=1.0,
        flags in flags(),
    ) {
        let s = RobotState { time_us, joints, ee, gripper, flags };
        let Message::RobotState(back) = roundtrip(&Message::RobotState(s.clone())) else {
            panic!("kind changed")
        };
        prop_assert_eq!(back.time_us, s.time_us);
        prop_assert_eq!(back.flags, s.flags);
        prop_assert_eq!(back.joints.len(), s.joints.len());
        for (a, b) in back.joints.iter().zip(&s.joints) {
            prop_assert!((a - b).abs() <= 0.5e-6 + 1e-6);
        }
        prop_assert!(pose_close(&back.ee, &s.ee));
        prop_assert!((back.gripper - s.gripper).abs() <= 0.5 / 255.0 + 1e-6);
    }

    #[test]
    fn text_messages_round_trip_exactly(
        t in text(MAX_TEXT), label in text(MAX_LABEL), reason in text(MAX_REASON),
        time_us in 0u64..(1 << 48), conf in 0.0f32..=1.0, fin in any::<bool>(),
        dir in proptest::option::of(vec3(1.0)), i in proptest::option::of(instruction()),
        src in proptest::sample::select(TranscriptSource::ALL),
    ) {
        let msgs = [
            Message::SpeechText(SpeechText {
                time_us, text: t.clone(), is_final: fin, source: src, confidence: conf,
            }),
            Message::GestureText(GestureText {
                start_us: time_us, end_us: time_us, label: label.clone(), confidence: conf, dir,
            }),
            Message::Feedback(Feedback {
                time_us, heard: t, gesture: Some(label), understood: fin, instruction: i,
                reason, confidence: conf,
            }),
        ];
        for m in msgs {
            let bytes = Frame::new(1, 0, m.clone()).to_bytes();
            prop_assert!(bytes.len() <= farhand_protocol::frame::MAX_FRAME);
            prop_assert_eq!(Frame::decode(&bytes).unwrap().message, m);
        }
    }

    #[test]
    fn control_messages_round_trip_exactly(
        token in text(MAX_TOKEN), name in text(MAX_NAME), reason in text(MAX_REASON),
        id in any::<u64>(), resume in proptest::option::of(any::<u64>()),
        seqs in proptest::collection::vec(any::<u32>(), 0..=MAX_NACKS),
        role in proptest::sample::select(Role::ALL),
        bye in proptest::sample::select(ByeReason::ALL),
        b1 in any::<bool>(), b2 in any::<bool>(),
        v3 in vec3(10.0), v3b in vec3(10.0), q in unit_quat(), f in finite(1e6),
        counts in (any::<u32>(), any::<u32>(), any::<u32>()),
    ) {
        let msgs = [
            Message::Hello(Hello { version: 1, role, token, name: name.clone(), resume }),
            Message::Welcome(Welcome {
                version: 1, session_id: id, server_time_us: id >> 16, robot: resume.map(|_| name.clone()),
            }),
            Message::Nack(Nack { channel: 3, seqs }),
            Message::Bye { reason: bye, text: reason.clone() },
            Message::Claim(Claim { robot_id: name.clone(), watch: b1 }),
            Message::ClaimResult(ClaimResult {
                robot_id: name, granted: b1, controller: b2, reason: reason.clone(),
            }),
            Message::CalibrationSample(CalibrationSample {
                index: 1, total: 4, measured: v3, target: v3b,
            }),
            Message::CalibrationResult(CalibrationResult {
                ok: b1, points: 4, residual_mm: f, rotation: q, translation: v3, reason,
            }),
            Message::LinkStats(LinkStats {
                rtt_ms: f, loss: 0.5, wire_bps: f, fitted: counts.0, retransmitted: counts.1,
                corrupt: counts.2, host_delay_ms: f,
            }),
        ];
        for m in msgs {
            prop_assert_eq!(Frame::decode(&Frame::new(0, 1, m.clone()).to_bytes()).unwrap().message, m);
        }
    }

    #[test]
    fn header_fields_round_trip(
        channel in 0u8..255, seq in any::<u32>(), ts in any::<u32>(),
        ack in proptest::option::of((0u8..255, any::<u32>(), any::<u32>())),
    ) {
        let f = Frame {
            channel, seq, timestamp_us: ts,
            ack: ack.map(|(channel, cumulative, bits)| AckFields { channel, cumulative, bits }),
            message: Message::Heartbeat,
        };
        prop_assert_eq!(Frame::decode(&f.to_bytes()).unwrap(), f);
    }
}

#[test]
fn every_sample_round_trips_through_json() {
    for m in samples() {
        let json = serde_json::to_string(&m).unwrap();
        let back: Message = serde_json::from_str(&json).unwrap();
        assert_eq!(back, m, "{json}");
    }
}

#[test]
fn instruction_json_form_is_the_documented_one() {
    let i = Instruction {
        op: Op::Move,
        dir: Some(Direction::Named(NamedDir::Left)),
        val: Some(100.0),
        unit: Some(Unit::Mm),
        source: Source::Speech,
        confidence: 0.97,
        path: Vec::new(),
    };
    assert_eq!(
        serde_json::to_string(&i).unwrap(),
        r#"{"op":"move","dir":"left","val":100.0,"unit":"mm","source":"speech","confidence":0.97}"#
    );
    let v: Instruction = serde_json::from_str(
        r#"{"op":"half_open","dir":[0.0,1.0,0.5],"val":null,"unit":null,"source":"api","confidence":1}"#,
    )
    .unwrap();
    assert_eq!(v.op, Op::HalfOpen);
    assert_eq!(v.dir, Some(Direction::Vector([0.0, 1.0, 0.5])));
    let bad = serde_json::from_str::<Instruction>(
        r#"{"op":"fly","dir":null,"val":null,"unit":null,"source":"api","confidence":1}"#,
    );
    assert!(bad.is_err());
}

#[test]
fn canonical_names_parse_back() {
    for op in Op::ALL {
        assert_eq!(op.name().parse::<Op>().unwrap(), *op);
    }
    for d in NamedDir::ALL {
        assert_eq!(d.name().parse::<NamedDir>().unwrap(), *d);
    }
    for u in Unit::ALL {
        assert_eq!(u.name().parse::<Unit>().unwrap(), *u);
    }
    assert!("sideways".parse::<NamedDir>().is_err());
}

#[test]
fn quaternion_quantization_error_is_within_the_documented_bound() {
    // A dense deterministic sweep over the sphere of rotations.
    let mut worst = 0.0f32;
    let mut state = 0x1234_5678_u64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f32 / (1u64 << 53) as f32 * 2.0 - 1.0
    };
    for _ in 0..200_000 {
        let q = farhand_protocol::normalize_quat([next(), next(), next(), next()]);
        let m = Message::MotionTarget(MotionTarget {
            time_us: 0,
            pose: Pose {
                position: [0.0; 3],
                orientation: q,
            },
            gripper: 0.0,
        });
        let Message::MotionTarget(back) = roundtrip(&m) else {
            unreachable!()
        };
        worst = worst.max(quat_angle(q, back.pose.orientation));
    }
    println!("worst quaternion quantization angle over the sweep: {worst:e} rad");
    assert!(worst <= QUAT_TOL_RAD, "worst angle {worst} rad");
}

#[test]
fn link_stats_of_an_earlier_peer_decode_without_the_host_delay() {
    let s = sample_frames()
        .into_iter()
        .find_map(|f| match f.message {
            Message::LinkStats(s) => Some(s),
            _ => None,
        })
        .expect("a link stats sample");
    assert!(s.host_delay_ms > 0.0);
    let mut payload = Vec::new();
    Message::LinkStats(s).encode(&mut payload);
    assert_eq!(payload.len(), 28);
    assert_eq!(
        Message::decode(Kind::LinkStats, &payload),
        Ok(Message::LinkStats(s))
    );
    // the 24-byte form: no host delay measured
    assert_eq!(
        Message::decode(Kind::LinkStats, &payload[..24]),
        Ok(Message::LinkStats(LinkStats {
            host_delay_ms: 0.0,
            ..s
        }))
    );
    // anything between is malformed, and so is a non-finite delay
    assert!(Message::decode(Kind::LinkStats, &payload[..26]).is_err());
    payload[24..].copy_from_slice(&f32::NAN.to_le_bytes());
    assert!(Message::decode(Kind::LinkStats, &payload).is_err());
}
