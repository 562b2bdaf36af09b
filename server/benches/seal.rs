//! What sealing a UDP datagram costs ([`farhand_server::seal`]), in both modes, against
//! checking the frame's CRC in the same run (what every received frame costs anyway). Run: `cargo bench
//! -p farhand-server --bench seal`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use farhand_protocol::message::MotionTarget;
use farhand_protocol::{Frame, FrameView, Message, channel};
use farhand_server::seal::{
    CookieKey, Dir, Ephemeral, Exchange, Init, SealMode, SessionKey, hello_parts, parse_challenge,
};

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
    let token: &[u8] = b"a token of 32 hex digits........";
    c.bench_function(&format!("crc_check/{name}"), |b| {
        b.iter(|| FrameView::new_checked(black_box(&frame)).is_ok())
    });
    // The server's side of an encrypted handshake, per hello: the cookie check, its
    // window's X25519 key, the exchange and the key derivation.
    let cookies = CookieKey::random().expect("random");
    let addr: std::net::SocketAddr = "127.0.0.1:4000".parse().expect("addr");
    let robot = Ephemeral::from_secret([7; 32]);
    let init = Init {
        mode: SealMode::Encrypted,
        cn: [1; 16],
        robot_public: Some(robot.public()),
    };
    let (sn, server) = parse_challenge(
        &cookies.challenge(0, &addr, &init).expect("challenge"),
        init.mode,
        &init.cn,
    )
    .expect("challenge");
    let server = server.expect("server key");
    let exchange = Exchange {
        shared: robot.shared(&server).expect("shared"),
        robot: robot.public(),
        server,
    };
    let hello = SessionKey::derive_with(token, init.mode, &init.cn, &sn, Some(&exchange)).seal(
        Dir::ToServer,
        &frame,
        true,
    );
    c.bench_function("session_key/encrypted", |b| {
        b.iter(|| {
            let parts = hello_parts(black_box(&hello)).expect("parts");
            cookies.session_key(0, &addr, token, &parts).is_some()
        })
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
