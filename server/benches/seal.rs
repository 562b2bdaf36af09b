//! What sealing a UDP datagram costs ([`farhand_server::seal`]), in both modes, against
//! checking the frame's CRC in the same run (what every received frame costs anyway). Run: `cargo bench
//! -p farhand-server --bench seal`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use farhand_protocol::message::MotionTarget;
use farhand_protocol::{Frame, FrameView, Message, channel};
use farhand_server::seal::{Dir, SealMode, SessionKey};

fn bench(c: &mut Criterion) {
    let frame = Frame::new(
        channel::MOTION,
        1234,
        Message::MotionTarget(MotionTarget {
            time_us: 1_000_000,
            pose: Default::default(),
            gripper: 0.5,
        }),
    )
    .to_bytes();
    let name = format!("{}B", frame.len());
    c.bench_function(&format!("crc_check/{name}"), |b| {
        b.iter(|| FrameView::new_checked(black_box(&frame)).is_ok())
    });
    for mode in SealMode::ALL {
        let mut key = SessionKey::derive(
            b"a token of 32 hex digits........",
            mode,
            &[1; 16],
            &[2; 16],
        );
        let sealed = key.seal(Dir::ToRobot, &frame, false);
        c.bench_function(&format!("seal/{mode}/{name}"), |b| {
            b.iter(|| key.seal(Dir::ToRobot, black_box(&frame), false))
        });
        // The same datagram each time: the seal opens a replay (the protocol session drops
        // it as a duplicate), so this measures the check and, encrypted, the decryption.
        c.bench_function(&format!("open/{mode}/{name}"), |b| {
            b.iter(|| {
                matches!(
                    key.open(Dir::ToRobot, black_box(&sealed)),
                    farhand_server::seal::Opened::Authentic(_)
                )
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
