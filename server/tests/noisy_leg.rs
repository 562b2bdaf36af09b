//! The server's own simulated impairment on the built-in robot's leg: frames whose bits it
//! flips are that leg's noise, counted and dropped, whatever field the flips hit (magic,
//! version, length, CRC), so the robot's WebSocket session is never closed for them and
//! every instruction is executed exactly once, in order.

mod common;

use std::time::Duration;

use farhand_protocol::message::{Direction, Instruction, NamedDir, Unit};
use farhand_server::link::{Leg, LinkParams};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn flipped_bits_on_the_robot_leg_never_close_its_session() {
    let server = common::start(common::config(true)).await;
    server.wait_robot("sim-1").await;
    let hub = server.hub.clone();
    let robot_session = || {
        hub.sessions()
            .into_iter()
            .find(|s| s.role == "robot")
            .map(|s| s.id)
    };
    let first = robot_session().expect("the built-in robot is connected");
    let y0 = hub.robot_latest("sim-1").unwrap().ee.position[1];
    // every third frame in both directions has 1-3 bits flipped anywhere in it
    hub.set_link(
        Leg::Robot,
        LinkParams {
            corrupt: 0.33,
            ..LinkParams::perfect()
        },
    );
    let errors = || {
        farhand_server::metrics::FRAME_ERRORS
            .iter()
            .map(|n| hub.metrics.frame_errors(n))
            .sum::<u64>()
    };
    let errors_before = errors();
    for _ in 0..10 {
        hub.send_instruction(
            "sim-1",
            Instruction::move_by(Direction::Named(NamedDir::Left), 2.0, Unit::Mm),
            None,
        )
        .unwrap();
        tokio::time::sleep(Duration::from_millis(150)).await;
    }
    // 20 mm left in all, once each: wait until the arm is there and still
    let want = y0 + 0.020;
    common::poll_until("the arm 20 mm left", 20, || {
        hub.robot_latest("sim-1")
            .is_some_and(|s| (s.ee.position[1] - want).abs() < 2e-4 && !s.flags.moving)
    })
    .await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let s = hub.robot_latest("sim-1").unwrap();
    assert!(
        (s.ee.position[1] - want).abs() < 2e-4,
        "the arm ended at y {} for {want}",
        s.ee.position[1]
    );
    assert_eq!(
        robot_session(),
        Some(first),
        "the robot's session was replaced"
    );
    assert!(
        errors() > errors_before,
        "no flipped frame reached the server"
    );
    server.shutdown().await;
}
