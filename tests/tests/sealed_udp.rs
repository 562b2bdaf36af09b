//! Sealed UDP against a party on the path, in both seal modes: frames with a correct CRC
//! that nobody with the token sealed, injected from the proxy's own sockets (so each side
//! sees them come from the address it expects), are counted and never executed or shown,
//! and the streams they tried to push ahead carry on. What the path sees of an encrypted
//! link (no robot id, no instruction, no frame that checks) against an authenticated one
//! (all of it). A robot with a wrong token, or without encryption where the server requires
//! it, is told why.

use std::time::Duration;

use farhand_protocol::message::{Instruction, Op, RobotState};
use farhand_protocol::{Frame, FrameView, Message, channel};
use farhand_server::config::UdpSealPolicy;
use farhand_server::seal::{self, Dir as SealDir, SealMode, SessionKey};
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
async fn forged_datagrams_on_the_path_are_never_executed_encrypted() {
    forged_datagrams_are_never_executed(SealMode::Encrypted).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forged_datagrams_on_the_path_are_never_executed_authenticated() {
    forged_datagrams_are_never_executed(SealMode::Authenticated).await;
}

async fn forged_datagrams_are_never_executed(mode: SealMode) {
    let rig = Rig::start_sealed(500, 3, mode).await.expect("rig");
    let start = rig.settled(Duration::from_secs(5)).await.expect("settle");
    // Sealed with the right token but made-up nonces: a key of no session.
    let mut stranger = SessionKey::derive(TOKEN.as_bytes(), mode, &[5; 16], &[6; 16]);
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
        "{mode}: forged to the robot {to_robot}: counted {}, executed {}; forged to the server {to_server}: counted {}",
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
    let session = rig.server.robot_view(ROBOT).expect("robot").session;
    // Datagrams longer than any frame: over the server's receive buffer (2048 bytes), and
    // longer than a frame once a tag is taken off (in authenticated mode such garbage fails
    // both its tag and its CRC: line noise). Either once ended the session with a protocol
    // error. Sent before the flood below, which may fill the peer's queue.
    let oversized0 = rig.server.hub.metrics.frame_errors("oversized");
    for len in [3000, 1500, 2048, 1237] {
        rig.proxy
            .inject(Dir::ToUpstream, &vec![0u8; len])
            .await
            .expect("inject");
    }
    wait_for(
        "the oversized datagrams counted",
        Duration::from_secs(5),
        || (rig.server.hub.metrics.frame_errors("oversized") >= oversized0 + 2).then_some(()),
    )
    .await
    .expect("oversized count");
    // A flood from the robot's address, far over the session's frame rate limit (400/s,
    // burst 1000): forgeries and garbage that fails its CRC too. Nothing anyone can send
    // from a forged address may end the session as a flood.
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
        seal: SealMode::Encrypted,
    })
    .await
    .expect_err("connected with a wrong token");
    let text = format!("{err:#}");
    eprintln!("{text}");
    assert!(text.contains("bad_token"), "{text}");
    assert!(server.robot_view(ROBOT).is_none());
    server.shutdown().await;
}

/// What a party on the path reads of a link sealed in `mode`, after an instruction with a
/// value of its own (3.7 cm) went to the robot.
#[derive(Debug)]
struct OnThePath {
    /// Sealed datagrams seen (both directions, the handshake's init and challenge aside).
    sealed: usize,
    /// Of those, datagrams whose frame passes its CRC as it stands: readable frames.
    readable: usize,
    /// The robot's id (in its hello) seen in a datagram to the server.
    robot_id_seen: bool,
    /// The instruction's value (its f32) seen in a datagram to the robot.
    value_seen: bool,
    /// Every sealed datagram starts with a frame header (channel, sequence and acks are
    /// readable in both modes).
    headers_readable: bool,
}

async fn on_the_path(mode: SealMode) -> OnThePath {
    let rig = Rig::start_sealed(500, 9, mode).await.expect("rig");
    rig.settled(Duration::from_secs(5)).await.expect("settle");
    rig.server
        .instruct(ROBOT, "move 3.7 cm left")
        .await
        .expect("instruct");
    let i = wait_for("the instruction", Duration::from_secs(10), || {
        rig.robot
            .log()
            .instructions
            .first()
            .map(|(_, _, i)| i.clone())
    })
    .await
    .expect("executed");
    assert_eq!(i.val, Some(3.7), "{i:?}");
    // The move and the states that report it.
    rig.settled(Duration::from_secs(10)).await.expect("settle");
    let value = 3.7f32.to_le_bytes();
    let contains = |d: &[u8], pat: &[u8]| d.windows(pat.len()).any(|w| w == pat);
    let handshake = seal::is_handshake;
    let up = rig.proxy.captured(Dir::ToUpstream);
    let down = rig.proxy.captured(Dir::ToClient);
    let sealed: Vec<&Vec<u8>> = up.iter().chain(&down).filter(|d| !handshake(d)).collect();
    let readable = sealed
        .iter()
        .filter(|d| seal::split_frame(d).is_some_and(|(f, _)| FrameView::new_checked(f).is_ok()))
        .count();
    let headers_readable = sealed
        .iter()
        .all(|d| d.starts_with(&farhand_protocol::frame::MAGIC));
    OnThePath {
        sealed: sealed.len(),
        readable,
        robot_id_seen: up.iter().any(|d| contains(d, ROBOT.as_bytes())),
        value_seen: down.iter().any(|d| contains(d, &value)),
        headers_readable,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_encrypted_link_shows_the_path_no_frame_it_carries() {
    let auth = on_the_path(SealMode::Authenticated).await;
    eprintln!("authenticated: {auth:?}");
    assert!(auth.sealed > 20, "{auth:?}");
    assert_eq!(
        auth.readable, auth.sealed,
        "authenticated frames are readable"
    );
    assert!(auth.robot_id_seen && auth.value_seen, "{auth:?}");
    assert!(auth.headers_readable);
    let enc = on_the_path(SealMode::Encrypted).await;
    eprintln!("encrypted: {enc:?}");
    assert!(enc.sealed > 20, "{enc:?}");
    assert_eq!(enc.readable, 0, "a frame readable on an encrypted link");
    assert!(!enc.robot_id_seen, "the robot's id on the path");
    assert!(!enc.value_seen, "the instruction's value on the path");
    assert!(enc.headers_readable);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_server_that_requires_encryption_tells_an_authenticated_robot_why() {
    let mut cfg = test_config(500);
    cfg.udp_seal = UdpSealPolicy::Encrypted;
    let server = TestServer::start(cfg).await.expect("server");
    let robot = |seal| UdpRobotConfig {
        server: server.udp,
        token: TOKEN.into(),
        robot_id: ROBOT.into(),
        deadman: Duration::from_millis(500),
        state_hz: 30.0,
        seal,
    };
    let err = UdpRobot::connect(robot(SealMode::Authenticated))
        .await
        .expect_err("connected without encryption");
    let text = format!("{err:#}");
    eprintln!("{text}");
    assert!(text.contains("encrypted UDP robots only"), "{text}");
    assert!(server.robot_view(ROBOT).is_none());
    // One for each copy of the hello the robot's session sent before it gave up.
    assert!(server.hub.metrics.frame_errors("unencrypted") >= 1);
    let r = UdpRobot::connect(robot(SealMode::Encrypted))
        .await
        .expect("an encrypted robot");
    wait_for("the robot's state", Duration::from_secs(5), || {
        server
            .robot_view(ROBOT)
            .filter(|v| v.state_age_ms.is_some())
    })
    .await
    .expect("state");
    r.shutdown().await;
    server.shutdown().await;
}
