//! Encode, decode and CRC cost for a motion frame and a full hand frame.

use criterion::{Criterion, criterion_group, criterion_main};
use farhand_protocol::message::{Hand, HandFrame, MotionTarget, Pose};
use farhand_protocol::{Frame, Message, channel};
use std::f32::consts::FRAC_1_SQRT_2;
use std::hint::black_box;

fn frames() -> [(&'static str, Frame); 2] {
    let mut joints = Box::new([[0.0f32; 3]; 25]);
    for (i, j) in joints.iter_mut().enumerate() {
        *j = [0.1 + 0.003 * i as f32, 1.2 - 0.002 * i as f32, -0.3];
    }
    let hand = HandFrame {
        hand: Hand::Right,
        time_us: 123_456_789,
        confidence: 0.95,
        palm: Pose {
            position: [0.1, 1.2, -0.3],
            orientation: [0.1, 0.2, 0.3, 0.927_361_8],
        },
        joints: Some(joints),
    };
    let motion = MotionTarget {
        time_us: 123_456_789,
        pose: Pose {
            position: [0.45, -0.1, 0.3],
            orientation: [0.0, FRAC_1_SQRT_2, 0.0, FRAC_1_SQRT_2],
        },
        gripper: 0.5,
    };
    [
        (
            "motion",
            Frame::new(channel::MOTION, 7, Message::MotionTarget(motion)),
        ),
        (
            "hand25",
            Frame::new(channel::HAND, 7, Message::HandFrame(hand)),
        ),
    ]
}

fn bench(c: &mut Criterion) {
    for (name, frame) in frames() {
        let bytes = frame.to_bytes();
        let mut buf = Vec::with_capacity(256);
        c.bench_function(&format!("encode/{name}"), |b| {
            b.iter(|| {
                buf.clear();
                black_box(black_box(&frame).emit(&mut buf));
            })
        });
        c.bench_function(&format!("decode/{name}"), |b| {
            b.iter(|| black_box(Frame::decode(black_box(&bytes)).is_ok()))
        });
        c.bench_function(&format!("crc32/{name}"), |b| {
            b.iter(|| black_box(crc32fast::hash(black_box(&bytes))))
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
