//! Sealed UDP against a party on the path: frames with a correct CRC that nobody with the
//! token sealed, injected from the proxy's own sockets (so each side sees them come from
//! the address it expects), are counted and never executed or shown, and the streams they
//! tried to push ahead carry on. A robot with a wrong token is told why.

use std::time::Duration;

use farhand_protocol::message::{Instruction, Op, RobotState};
use farhand_protocol::{Frame, Message, channel};
use farhand_server::seal::{Dir as SealDir, SessionKey};
use farhand_tests::proxy::Dir;
use farhand_tests::rig::{ROBOT, Rig};
use farhand_tests::robot::{UdpRobot, UdpRobotConfig};
use farhand_tests::server::{TOKEN, TestServer, test_config, wait_for};

fn forged_state(seq: u32) -> Vec<u8> {
    Frame::new(
        channel::STATE,
        seq,
        Message::RobotState(RobotState {
            time_us: 666,
            joints: vec![0.0; 6],
            ee: Default::default(),
            gripper: 0.0,
            flags: Default::default(),
        }),
    )
    .to_bytes()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forged_datagrams_on_the_path_are_never_executed() {
    let rig = Rig::start(500, 3).await.expect("rig");
    let start = rig.settled(Duration::from_secs(5)).await.expect("settle");
    // Sealed with the right token but made-up nonces: a key of no session.
    let stranger = SessionKey::derive(TOKEN.as_bytes(), &[5; 16], &[6; 16]);
    let bad_tag0 = rig.server.hub.metrics.frame_errors("bad_tag");
    let mut to_robot = 0u64;
    let mut to_server = 0u64;
    // An emergency stop on every command sequence the robot might expect next, plain and
    // sealed under the stranger's key; robot states far ahead of the real ones.
    for seq in 0..40u32 {
        let stop = Frame::new(
            channel::COMMAND,
            seq,
            Message::Instruction(Instruction::simple(Op::Stop)),
        )
        .to_bytes();
        for d in [stop.clone(), stranger.seal(SealDir::ToRobot, &stop, false)] {
            assert!(rig.proxy.inject(Dir::ToClient, &d).await.expect("inject"));
            to_robot += 1;
        }
        let state = forged_state(1_000_000 + seq);
        for d in [
            state.clone(),
            stranger.seal(SealDir::ToServer, &state, false),
        ] {
            assert!(rig.proxy.inject(Dir::ToUpstream, &d).await.expect("inject"));
            to_server += 1;
        }
    }
    wait_for("the forgeries counted", Duration::from_secs(10), || {
        (rig.robot.log().forged >= to_robot).then_some(())
    })
    .await
    .expect("robot count");
    let server_bad = || rig.server.hub.metrics.frame_errors("bad_tag") - bad_tag0;
    wait_for("the forgeries counted", Duration::from_secs(10), || {
        (server_bad() >= to_server).then_some(())
    })
    .await
    .expect("server count");
    let log = rig.robot.snapshot();
    eprintln!(
        "forged to the robot {to_robot}: counted {}, executed {}; forged to the server {to_server}: counted {}",
        log.forged,
        log.instructions.len(),
        server_bad()
    );
    assert_eq!(log.forged, to_robot, "every forgery counted at the robot");
    assert!(
        log.instructions.is_empty(),
        "a forged instruction was executed"
    );
    assert!(!rig.robot.last().expect("sample").deadman);
    assert_eq!(
        server_bad(),
        to_server,
        "every forgery counted at the server"
    );
    // A flood from the robot's address, far over the session's frame rate limit (400/s,
    // burst 200): forgeries and garbage that fails its CRC too. Nothing anyone can send
    // from a forged address may end the session as a flood.
    let session = rig.server.robot_view(ROBOT).expect("robot").session;
    let noise = {
        let mut f = forged_state(5);
        f[12] ^= 0xff;
        stranger.seal(SealDir::ToServer, &f, false)
    };
    for _ in 0..1000 {
        for d in [&forged_state(2_000_000), &noise] {
            rig.proxy.inject(Dir::ToUpstream, d).await.expect("inject");
        }
    }
    // The real streams go on: fresh robot states (not the forged ones), and the next
    // real instruction is executed, once.
    let fresh = wait_for("a fresh robot state", Duration::from_secs(5), || {
        rig.server
            .robot_view(ROBOT)
            .filter(|r| r.state_age_ms.is_some_and(|a| a < 200))
    })
    .await
    .expect("fresh state");
    assert!(!fresh.flags.estop);
    assert_eq!(
        fresh.session, session,
        "the flood ended the robot's session"
    );
    assert!(rig.robot.log().bye.is_none(), "{:?}", rig.robot.log().bye);
    rig.server
        .instruct(ROBOT, "move 1 cm left")
        .await
        .expect("instruct");
    wait_for("the instruction", Duration::from_secs(10), || {
        (!rig.robot.log().instructions.is_empty()).then_some(())
    })
    .await
    .expect("executed");
    let end = rig.settled(Duration::from_secs(10)).await.expect("settle");
    let moved = end[1] - start[1];
    assert!(
        (moved - 0.01).abs() < 1e-4,
        "moved {moved} m left instead of 0.01"
    );
    assert_eq!(rig.robot.log().instructions.len(), 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_with_a_wrong_token_is_told_why() {
    let server = TestServer::start(test_config(500)).await.expect("server");
    let err = UdpRobot::connect(UdpRobotConfig {
        server: server.udp,
        token: "not the token".into(),
        robot_id: ROBOT.into(),
        deadman: Duration::from_millis(500),
        state_hz: 30.0,
    })
    .await
    .expect_err("connected with a wrong token");
    let text = format!("{err:#}");
    eprintln!("{text}");
    assert!(text.contains("bad_token"), "{text}");
    assert!(server.robot_view(ROBOT).is_none());
    server.shutdown().await;
}
