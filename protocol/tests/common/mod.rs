//! Sample messages and proptest strategies shared by the protocol's integration tests.
#![allow(dead_code, unreachable_pub)]

use core::f32::consts::FRAC_1_SQRT_2;
use farhand_protocol::message::*;
use farhand_protocol::{Frame, Message};
use proptest::prelude::*;

/// A plausible 25-joint right hand around `palm`.
pub fn sample_joints(palm: [f32; 3]) -> Box<[[f32; 3]; HAND_JOINTS]> {
    let mut j = Box::new([[0.0f32; 3]; HAND_JOINTS]);
    for (i, p) in j.iter_mut().enumerate() {
        let f = i as f32;
        *p = [
            palm[0] + 0.004 * f - 0.05,
            palm[1] + 0.0031 * (f * 0.7).sin(),
            palm[2] - 0.002 * f + 0.01,
        ];
    }
    j
}

/// One sample of every message kind.
pub fn samples() -> Vec<Message> {
    let instruction = Instruction {
        op: Op::Move,
        dir: Some(Direction::Named(NamedDir::Left)),
        val: Some(10.0),
        unit: Some(Unit::Cm),
        source: Source::Speech,
        confidence: 0.97,
        path: Vec::new(),
    };
    vec![
        Message::Ack,
        Message::Hello(Hello {
            version: 1,
            role: Role::Operator,
            token: "s3cret".into(),
            name: "quest-3".into(),
            resume: Some(42),
        }),
        Message::Welcome(Welcome {
            version: 1,
            session_id: 7,
            server_time_us: 123_456,
            robot: Some("sim-1".into()),
        }),
        Message::Heartbeat,
        Message::Nack(Nack {
            channel: 1,
            seqs: vec![3, 4, 9],
        }),
        Message::Bye {
            reason: ByeReason::BadToken,
            text: "token rejected".into(),
        },
        Message::HandFrame(HandFrame {
            hand: Hand::Right,
            time_us: 1_000_000,
            confidence: 1.0,
            palm: Pose {
                position: [0.1, 1.2, -0.3],
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
            joints: Some(sample_joints([0.1, 1.2, -0.3])),
        }),
        Message::MotionTarget(MotionTarget {
            time_us: 2_000_000,
            pose: Pose {
                position: [0.45, -0.1, 0.3],
                orientation: [0.0, FRAC_1_SQRT_2, 0.0, FRAC_1_SQRT_2],
            },
            gripper: 1.0,
        }),
        Message::Instruction(instruction.clone()),
        Message::SpeechText(SpeechText {
            time_us: 5,
            text: "move 10 cm left".into(),
            is_final: true,
            source: TranscriptSource::Typed,
            confidence: 1.0,
        }),
        Message::GestureText(GestureText {
            start_us: 10,
            end_us: 20,
            label: "point".into(),
            confidence: 0.9,
            dir: Some([1.0, 0.0, 0.0]),
        }),
        Message::RobotState(RobotState {
            time_us: 99,
            joints: vec![0.0, -0.5, 1.0, 0.0, 0.5, 3.0],
            ee: Pose {
                position: [0.5, 0.0, 0.4],
                orientation: [0.0, 1.0, 0.0, 0.0],
            },
            gripper: 0.0,
            flags: StatusFlags {
                moving: true,
                estop: true,
                ..StatusFlags::default()
            },
        }),
        Message::Feedback(Feedback {
            time_us: 5,
            heard: "move 10 cm left".into(),
            gesture: None,
            understood: true,
            instruction: Some(instruction),
            reason: String::new(),
            confidence: 0.97,
        }),
        Message::Claim(Claim {
            robot_id: "sim-1".into(),
            watch: false,
        }),
        Message::ClaimResult(ClaimResult {
            robot_id: "sim-1".into(),
            granted: true,
            controller: true,
            reason: String::new(),
        }),
        Message::CalibrationSample(CalibrationSample {
            index: 2,
            total: 4,
            measured: [0.1, 0.2, 0.3],
            target: [0.4, 0.5, 0.6],
        }),
        Message::CalibrationResult(CalibrationResult {
            ok: true,
            points: 4,
            residual_mm: 0.8,
            rotation: [0.0, 0.0, 0.0, 1.0],
            translation: [0.1, 0.0, -0.2],
            reason: String::new(),
        }),
        Message::LinkStats(LinkStats {
            rtt_ms: 12.5,
            loss: 0.01,
            wire_bps: 41_000.0,
            fitted: 3,
            retransmitted: 2,
            corrupt: 1,
            host_delay_ms: 120.0,
        }),
        Message::ViewerPose(ViewerPose {
            time_us: 1_700_000_123_456,
            pose: Pose {
                position: [0.05, 1.6, 0.1],
                orientation: [0.0, FRAC_1_SQRT_2, 0.0, FRAC_1_SQRT_2],
            },
        }),
    ]
}

/// Sample frames, one per kind, with varied header fields.
pub fn sample_frames() -> Vec<Frame> {
    samples()
        .into_iter()
        .enumerate()
        .map(|(i, m)| Frame {
            channel: (i % 6) as u8,
            seq: 1000 + i as u32,
            timestamp_us: 0xdead_0000 + i as u32,
            ack: (i % 2 == 0).then_some(farhand_protocol::AckFields {
                channel: 1,
                cumulative: 77,
                bits: 0b1011,
            }),
            message: m,
        })
        .collect()
}

pub fn finite(range: f32) -> impl Strategy<Value = f32> {
    -range..range
}

pub fn vec3(range: f32) -> impl Strategy<Value = [f32; 3]> {
    [finite(range), finite(range), finite(range)]
}

pub fn unit_quat() -> impl Strategy<Value = [f32; 4]> {
    [finite(1.0), finite(1.0), finite(1.0), finite(1.0)]
        .prop_filter("non-degenerate", |q| {
            q.iter().map(|c| c * c).sum::<f32>() > 1e-3
        })
        .prop_map(farhand_protocol::normalize_quat)
}

pub fn text(max: usize) -> impl Strategy<Value = String> {
    proptest::collection::vec(any::<char>(), 0..max).prop_map(move |v| {
        let s: String = v.into_iter().collect();
        farhand_protocol::truncate_utf8(&s, max).to_owned()
    })
}

pub fn pose(range: f32) -> impl Strategy<Value = Pose> {
    (vec3(range), unit_quat()).prop_map(|(position, orientation)| Pose {
        position,
        orientation,
    })
}
