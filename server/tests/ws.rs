//! WebSocket and UDP endpoints over real sockets: handshake, claims, routing, bad input,
//! limits, shutdown. Each bad-input case also checks that a well-behaved operator on the
//! same server keeps receiving robot state.

mod common;

use std::time::Duration;

use common::{Peer, TOKEN, operator};
use farhand_protocol::message::{ByeReason, Claim, Hello, Instruction, Op, RobotState, Role};
use farhand_protocol::{Frame, Message, channel};
use farhand_server::seal::{self, Dir, Opened, SealMode, SealedPeer, SessionKey};
use futures_util::SinkExt;
use tokio_tungstenite::tungstenite::Message as WsMessage;

fn hello_bytes(role: Role, token: &str, name: &str) -> Vec<u8> {
    Frame::new(
        channel::CONTROL,
        0,
        Message::Hello(Hello {
            version: 1,
            role,
            token: token.into(),
            name: name.into(),
            resume: None,
        }),
    )
    .to_bytes()
}

async fn still_served(p: &mut Peer) {
    assert!(
        p.wait_for(10.0, |m| matches!(m, Message::RobotState(_)))
            .await
            .is_some(),
        "the well-behaved operator stopped getting robot state"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn claim_watch_and_state_fan_out() {
    let s = common::start(common::config(true)).await;
    s.wait_robot("sim-1").await;
    let mut a = operator(&s, "sim-1").await;
    match a
        .wait_for(10.0, |m| matches!(m, Message::ClaimResult(_)))
        .await
    {
        Some(Message::ClaimResult(r)) => assert!(r.granted && r.controller, "{r:?}"),
        m => panic!("{m:?}"),
    }
    let mut b = operator(&s, "sim-1").await;
    match b
        .wait_for(10.0, |m| matches!(m, Message::ClaimResult(_)))
        .await
    {
        Some(Message::ClaimResult(r)) => {
            assert!(!r.granted && !r.controller);
            assert!(r.reason.contains("controlled by"), "{}", r.reason);
        }
        m => panic!("{m:?}"),
    }
    still_served(&mut a).await;
    still_served(&mut b).await;
    // Unknown robot.
    b.send(
        channel::CONTROL,
        Message::Claim(Claim {
            robot_id: "nope".into(),
            watch: false,
        }),
    )
    .await;
    match b
        .wait_for(10.0, |m| matches!(m, Message::ClaimResult(_)))
        .await
    {
        Some(Message::ClaimResult(r)) => assert!(!r.granted && r.reason.contains("unknown robot")),
        m => panic!("{m:?}"),
    }
    // A watcher cannot move the robot; its instruction gets a feedback saying so.
    b.send(
        channel::CONTROL,
        Message::Claim(Claim {
            robot_id: "sim-1".into(),
            watch: true,
        }),
    )
    .await;
    b.send(
        channel::COMMAND,
        Message::Instruction(Instruction::simple(Op::Home)),
    )
    .await;
    match b
        .wait_for(10.0, |m| matches!(m, Message::Feedback(_)))
        .await
    {
        Some(Message::Feedback(f)) => assert!(
            !f.understood && f.reason.contains("not the controller"),
            "{f:?}"
        ),
        m => panic!("{m:?}"),
    }
    // Speech with a canonical command from the controller is understood and executed.
    a.send(
        channel::COMMAND,
        Message::SpeechText(farhand_protocol::message::SpeechText {
            time_us: 1,
            text: "move 2 cm up".into(),
            is_final: true,
            source: farhand_protocol::message::TranscriptSource::Typed,
            confidence: 1.0,
        }),
    )
    .await;
    match a
        .wait_for(10.0, |m| matches!(m, Message::Feedback(_)))
        .await
    {
        Some(Message::Feedback(f)) => assert!(f.understood, "{f:?}"),
        m => panic!("{m:?}"),
    }
    let z0 = s.hub.robot_latest("sim-1").unwrap().ee.position[2];
    // The move takes about a second; a loaded machine may take longer (at most 10 s).
    let mut z1 = z0;
    for _ in 0..200 {
        tokio::time::sleep(Duration::from_millis(50)).await;
        let st = s.hub.robot_latest("sim-1").unwrap();
        z1 = st.ee.position[2];
        if !st.flags.moving && (z1 - z0 - 0.02).abs() < 0.002 {
            break;
        }
    }
    // Still there a little later: the arm stopped at 2 cm, it did not pass through it.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let z2 = s.hub.robot_latest("sim-1").unwrap().ee.position[2];
    assert!((z1 - z0 - 0.02).abs() < 0.002, "moved {} m", z1 - z0);
    assert!((z2 - z1).abs() < 0.0005, "still moving: {} m more", z2 - z1);
    // Sessions are listed with their roles, and with the link figures the dashboard shows
    // once the robot's session has measured its RTT (within a second or so).
    let mut sessions = s.hub.sessions();
    for _ in 0..200 {
        let measured = sessions
            .iter()
            .any(|x| x.role == "robot" && x.rtt_ms.is_some());
        if measured {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
        sessions = s.hub.sessions();
    }
    assert_eq!(sessions.iter().filter(|x| x.role == "operator").count(), 2);
    let robot = sessions
        .iter()
        .find(|x| x.role == "robot" && x.name == "sim-1")
        .expect("the robot's session");
    assert_eq!(
        robot.motion_stride,
        Some(1),
        "a loopback robot is not paced"
    );
    assert!(
        robot.rtt_ms.is_some_and(|r| r > 0.0 && r < 1000.0),
        "{robot:?}"
    );
    assert!(
        sessions
            .iter()
            .filter(|x| x.role == "operator")
            .all(|x| x.motion_stride.is_none() && x.state_stride == Some(1)),
        "loopback operators get every state: {sessions:?}"
    );
    assert_eq!(robot.state_stride, None);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_gets_a_bye_and_others_are_unaffected() {
    let s = common::start(common::config(true)).await;
    s.wait_robot("sim-1").await;
    let mut good = operator(&s, "sim-1").await;
    still_served(&mut good).await;

    let valid = hello_bytes(Role::Operator, TOKEN, "x");
    let mut bad_crc = valid.clone();
    *bad_crc.last_mut().unwrap() ^= 0xFF;
    let mut bad_version = valid.clone();
    bad_version[2] = 9;
    let cases: Vec<(&str, &str, Vec<u8>, ByeReason, &str)> = vec![
        (
            "garbage",
            "/ws/operator",
            b"hello world, not a frame at all!".to_vec(),
            ByeReason::ProtocolError,
            "bad_magic",
        ),
        (
            "truncated",
            "/ws/operator",
            valid[..20].to_vec(),
            ByeReason::ProtocolError,
            "too_short",
        ),
        (
            "truncated payload",
            "/ws/operator",
            valid[..valid.len() - 6].to_vec(),
            ByeReason::ProtocolError,
            "length",
        ),
        (
            "bad crc",
            "/ws/operator",
            bad_crc,
            ByeReason::ProtocolError,
            "crc",
        ),
        (
            "wrong version",
            "/ws/operator",
            bad_version,
            ByeReason::BadVersion,
            "version",
        ),
        (
            "wrong token",
            "/ws/operator",
            hello_bytes(Role::Operator, "nope", "x"),
            ByeReason::BadToken,
            "token",
        ),
        (
            "empty token",
            "/ws/robot",
            hello_bytes(Role::Robot, "", "r"),
            ByeReason::BadToken,
            "token",
        ),
        (
            "wrong role",
            "/ws/operator",
            hello_bytes(Role::Robot, TOKEN, "x"),
            ByeReason::ProtocolError,
            "role",
        ),
        (
            "bad robot id",
            "/ws/robot",
            hello_bytes(Role::Robot, TOKEN, "no spaces allowed"),
            ByeReason::ProtocolError,
            "robot id",
        ),
        (
            "oversized",
            "/ws/operator",
            vec![0x46; 5000],
            ByeReason::ProtocolError,
            "exceeds",
        ),
        (
            "not a hello",
            "/ws/operator",
            Frame::new(channel::CONTROL, 0, Message::Heartbeat).to_bytes(),
            ByeReason::ProtocolError,
            "expected hello",
        ),
    ];
    for (name, path, bytes, reason, needle) in cases {
        let mut p = Peer::connect(&s.url(path)).await;
        p.send_raw(bytes).await;
        let (r, text) = p.expect_bye().await;
        assert_eq!(r, reason, "{name}: {text}");
        assert!(text.to_lowercase().contains(needle), "{name}: {text}");
        still_served(&mut good).await;
    }

    // A text message instead of frames.
    let mut p = Peer::connect(&s.url("/ws/operator")).await;
    p.ws.send(WsMessage::Text("{\"type\":\"hello\"}".into()))
        .await
        .unwrap();
    let (r, text) = p.expect_bye().await;
    assert_eq!(r, ByeReason::ProtocolError);
    assert!(text.contains("text message"));

    // Garbage after a good handshake.
    let mut p = Peer::connect(&s.url("/ws/operator")).await;
    assert!(matches!(
        p.hello(Role::Operator, TOKEN, "y").await,
        Message::Welcome(_)
    ));
    p.send_raw(vec![1, 2, 3, 4, 5]).await;
    assert_eq!(p.expect_bye().await.0, ByeReason::ProtocolError);
    still_served(&mut good).await;

    // A robot-only message from an operator.
    let mut p = Peer::connect(&s.url("/ws/operator")).await;
    assert!(matches!(
        p.hello(Role::Operator, TOKEN, "z").await,
        Message::Welcome(_)
    ));
    p.send(
        channel::STATE,
        Message::RobotState(s.hub.robot_latest("sim-1").unwrap()),
    )
    .await;
    let (r, text) = p.expect_bye().await;
    assert_eq!(r, ByeReason::ProtocolError);
    assert!(text.contains("unexpected"), "{text}");

    // Flood: far above the frame rate limit.
    let mut p = Peer::connect(&s.url("/ws/operator")).await;
    assert!(matches!(
        p.hello(Role::Operator, TOKEN, "flood").await,
        Message::Welcome(_)
    ));
    let hb = Frame::new(channel::CONTROL, 1, Message::Heartbeat).to_bytes();
    for _ in 0..2000 {
        if !p.send_raw(hb.clone()).await {
            break;
        }
    }
    let (r, text) = p.expect_bye().await;
    assert_eq!(r, ByeReason::Flood, "{text}");
    still_served(&mut good).await;

    // Wrong token or Origin on the upgrade: HTTP refusals.
    for (url, origin, code) in [
        (format!("{}?token=wrong", s.url("/ws/operator")), None, 401),
        (s.url("/ws/operator"), Some("http://evil.example"), 403),
        (s.url("/ws/robot"), Some("http://evil.example"), 403),
        (s.url("/ws/dashboard"), Some("http://evil.example"), 403),
    ] {
        match common::connect_raw(&url, origin).await {
            Err(tokio_tungstenite::tungstenite::Error::Http(resp)) => {
                assert_eq!(resp.status().as_u16(), code, "{url}");
                let body = resp
                    .body()
                    .as_ref()
                    .map(|b| String::from_utf8_lossy(b).to_string())
                    .unwrap_or_default();
                assert!(body.contains("\"error\""), "{body}");
            }
            other => panic!("{url}: expected HTTP {code}, got {other:?}"),
        }
    }
    // Same-origin and a valid query token are accepted (the Hello token may then be empty).
    let origin = format!("http://{}", s.addr);
    let ws = common::connect_raw(
        &format!("{}?token={TOKEN}", s.url("/ws/operator")),
        Some(&origin),
    )
    .await
    .unwrap();
    let mut p = Peer::from_ws(ws);
    assert!(matches!(
        p.hello(Role::Operator, "", "same-origin").await,
        Message::Welcome(_)
    ));

    still_served(&mut good).await;
    let m = s.hub.metrics.render(&[]);
    assert!(
        m.contains("farhand_frame_errors_total{reason=\"crc_mismatch\"} 1"),
        "crc not counted"
    );
    assert!(s.hub.metrics.byes(ByeReason::Flood) >= 1);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connection_limit_and_resume() {
    let mut cfg = common::config(false);
    cfg.max_connections = 2;
    let s = common::start(cfg).await;
    let mut a = Peer::connect(&s.url("/ws/operator")).await;
    let Message::Welcome(w) = a.hello(Role::Operator, TOKEN, "a").await else {
        panic!()
    };
    let mut b = Peer::connect(&s.url("/ws/operator")).await;
    assert!(matches!(
        b.hello(Role::Operator, TOKEN, "b").await,
        Message::Welcome(_)
    ));
    let mut c = Peer::connect(&s.url("/ws/operator")).await;
    let (r, _) = c.expect_bye().await;
    assert_eq!(r, ByeReason::TooMany);

    // A robot joins once a slot frees; a resumed operator gets its claim back.
    drop(b);
    s.wait_connections_at_most(1).await;
    let mut robot = Peer::connect(&s.url("/ws/robot")).await;
    assert!(matches!(
        robot.hello(Role::Robot, TOKEN, "arm-7").await,
        Message::Welcome(_)
    ));
    claim_control(&mut a, "arm-7").await;
    drop(a);
    s.wait_connections_at_most(1).await;
    let mut a2 = Peer::connect(&s.url("/ws/operator")).await;
    a2.send(
        channel::CONTROL,
        Message::Hello(Hello {
            version: 1,
            role: Role::Operator,
            token: TOKEN.into(),
            name: "a".into(),
            resume: Some(w.session_id),
        }),
    )
    .await;
    match a2.recv(5.0).await.unwrap().message {
        Message::Welcome(w2) => {
            assert_eq!(w2.session_id, w.session_id);
            assert_eq!(w2.robot.as_deref(), Some("arm-7"));
        }
        m => panic!("{m:?}"),
    }
    // The robot's state reaches the resumed controller.
    let st = RobotState {
        time_us: 5,
        joints: vec![0.1; 6],
        ee: Default::default(),
        gripper: 1.0,
        flags: Default::default(),
    };
    robot
        .send(channel::STATE, Message::RobotState(st.clone()))
        .await;
    match a2
        .wait_for(10.0, |m| matches!(m, Message::RobotState(_)))
        .await
    {
        Some(Message::RobotState(got)) => assert_eq!(got.time_us, 5),
        m => panic!("{m:?}"),
    }
    // Instructions from the API reach the robot; a stop queued behind motion commands
    // overtakes them (urgent lane), and those still waiting behind it are dropped: given
    // before the stop, none may run after it.
    for _ in 0..40 {
        s.hub
            .send_instruction("arm-7", Instruction::simple(Op::Home), None)
            .unwrap();
    }
    // (time for the connection to take what it will of them into the session: the robot
    // here reads nothing yet, so acknowledges nothing)
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    s.hub
        .send_instruction("arm-7", Instruction::simple(Op::Stop), None)
        .unwrap();
    let mut ops = Vec::new();
    loop {
        match robot.recv(2.0).await.map(|f| f.message) {
            Some(Message::Instruction(i)) => ops.push(i.op),
            Some(_) => {}
            None => break,
        }
    }
    let stop_at = ops.iter().position(|o| *o == Op::Stop);
    // (at most 8 instructions are in a robot's session unacknowledged: the stop waits behind
    // those, not behind the whole backlog)
    assert!(
        stop_at.is_some_and(
            |k| k <= farhand_server::conn::ROBOT_INSTRUCTIONS_IN_FLIGHT && k == ops.len() - 1
        ),
        "robot got {ops:?}"
    );
    let dropped = s
        .hub
        .metrics
        .stale_instructions
        .load(std::sync::atomic::Ordering::Relaxed);
    assert_eq!(dropped as usize + ops.len(), 41, "{ops:?}");
    // the controller, told each home was sent, hears that those were not (once for the stop)
    if dropped > 0 {
        let fb = a2
            .wait_for(5.0, |m| matches!(m, Message::Feedback(f) if f.reason.starts_with("not sent to the robot: home")))
            .await;
        assert!(fb.is_some(), "no word of the {dropped} dropped");
    }
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_tells_robots_to_hold_and_closes_sessions() {
    let s = common::start(common::config(false)).await;
    let mut robot = Peer::connect(&s.url("/ws/robot")).await;
    assert!(matches!(
        robot.hello(Role::Robot, TOKEN, "arm-1").await,
        Message::Welcome(_)
    ));
    let mut op = Peer::connect(&s.url("/ws/operator")).await;
    assert!(matches!(
        op.hello(Role::Operator, TOKEN, "o").await,
        Message::Welcome(_)
    ));
    let server = tokio::spawn(s.shutdown());
    // Link statistics (1 Hz) may arrive first; the first instruction must be the pause.
    let first = loop {
        let m = robot.recv(5.0).await.unwrap().message;
        if !matches!(m, Message::LinkStats(_) | Message::Heartbeat | Message::Ack) {
            break m;
        }
    };
    assert!(
        matches!(first, Message::Instruction(ref i) if i.op == Op::Pause),
        "{first:?}"
    );
    assert_eq!(robot.expect_bye().await.0, ByeReason::Shutdown);
    assert_eq!(op.expect_bye().await.0, ByeReason::Shutdown);
    server.await.unwrap();
}

/// The next datagram on `sock` (3 s at most).
async fn datagram(sock: &tokio::net::UdpSocket, buf: &mut [u8]) -> Vec<u8> {
    let n = tokio::time::timeout(Duration::from_secs(3), sock.recv(buf))
        .await
        .expect("datagram")
        .unwrap();
    buf[..n].to_vec()
}

/// The next message the server sealed for `peer`; panics on anything else.
async fn sealed_recv(sock: &tokio::net::UdpSocket, peer: &mut SealedPeer) -> Message {
    let mut buf = vec![0u8; 2048];
    let d = datagram(sock, &mut buf).await;
    match peer.open(&d) {
        Opened::Authentic(f) => Frame::decode(&f).unwrap().message,
        o => panic!("not sealed for this session: {o:?}"),
    }
}

/// No datagram within 500 ms.
async fn silent(sock: &tokio::net::UdpSocket) {
    let mut buf = vec![0u8; 2048];
    let answer = tokio::time::timeout(Duration::from_millis(500), sock.recv(&mut buf)).await;
    assert!(answer.is_err(), "answered: {answer:?}");
}

fn udp_state(time_us: u64) -> Message {
    Message::RobotState(RobotState {
        time_us,
        joints: vec![0.0; 6],
        ee: Default::default(),
        gripper: 0.5,
        flags: Default::default(),
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn udp_robot_transport() {
    let mut cfg = common::config(false);
    cfg.udp = Some("127.0.0.1:0".parse().unwrap());
    let s = common::start(cfg).await;
    let server_udp = s.udp.unwrap();
    let sock = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let mut buf = vec![0u8; 2048];
    sock.connect(server_udp).await.unwrap();
    // From an address without a session, anything but a hello is counted and dropped
    // unanswered (a forged source must not draw answers or hold connection slots).
    let before = s.hub.connections.load(std::sync::atomic::Ordering::Relaxed);
    sock.send(b"garbage").await.unwrap();
    sock.send(&Frame::new(channel::STATE, 0, Message::Heartbeat).to_bytes())
        .await
        .unwrap();
    sock.send(&vec![0x46; 1500]).await.unwrap();
    silent(&sock).await;
    assert_eq!(s.hub.metrics.frame_errors("too_short"), 1, "the garbage");
    assert_eq!(
        s.hub.metrics.frame_errors("unsolicited"),
        1,
        "the heartbeat"
    );
    let all = || -> u64 {
        farhand_server::metrics::FRAME_ERRORS
            .iter()
            .map(|r| s.hub.metrics.frame_errors(r))
            .sum()
    };
    assert_eq!(all(), 3, "the 1500 bytes of 0x46 are the third");
    // A plain hello, token and all: UDP datagrams are sealed; the answer says so, in no
    // more bytes than the hello (its source address is not verified).
    let plain = hello_bytes(Role::Robot, TOKEN, "udp-1");
    sock.send(&plain).await.unwrap();
    let answer = datagram(&sock, &mut buf).await;
    assert!(
        answer.len() <= plain.len(),
        "{} > {}",
        answer.len(),
        plain.len()
    );
    match Frame::decode(&answer).unwrap().message {
        Message::Bye { reason, text } => {
            assert_eq!(reason, ByeReason::ProtocolError);
            assert!(text.contains("sealed"), "{text}");
        }
        m => panic!("{m:?}"),
    }
    assert_eq!(s.hub.metrics.frame_errors("unsealed"), 1);
    // A hello sealed with nonces this server never issued: dropped, unanswered.
    // This test's robot seals in the authenticated mode, whose line noise the session
    // sees as corrupt frames (the encrypted mode is at its end).
    const A: SealMode = SealMode::Authenticated;
    let mut made_up = SessionKey::derive(TOKEN.as_bytes(), A, &[1; 16], &[2; 16]);
    let hello = hello_bytes(Role::Robot, "", "udp-1");
    sock.send(&made_up.seal(Dir::ToServer, &hello, true))
        .await
        .unwrap();
    silent(&sock).await;
    assert_eq!(s.hub.metrics.frame_errors("bad_cookie"), 1);
    assert_eq!(
        s.hub.connections.load(std::sync::atomic::Ordering::Relaxed),
        before,
        "no connection task for them"
    );
    // A challenge is the size of the init that drew it, in both modes.
    let robot_key = seal::Ephemeral::from_secret([9; 32]);
    for mode in SealMode::ALL {
        let init = seal::Init {
            mode,
            cn: [7; 16],
            robot_public: (mode == SealMode::Encrypted).then(|| robot_key.public()),
        }
        .to_bytes();
        sock.send(&init).await.unwrap();
        let challenge = datagram(&sock, &mut buf).await;
        assert_eq!(challenge.len(), init.len(), "{mode}");
        assert!(seal::parse_challenge(&challenge, mode, &[7; 16]).is_some());
    }
    let init = seal::Init {
        mode: A,
        cn: [7; 16],
        robot_public: None,
    };
    sock.send(&init.to_bytes()).await.unwrap();
    let (sn, _) =
        seal::parse_challenge(&datagram(&sock, &mut buf).await, A, &[7; 16]).expect("challenge");
    // A hello sealed with that challenge, from another address: the cookie is bound to
    // the address it was issued to.
    let elsewhere = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    elsewhere.connect(server_udp).await.unwrap();
    let mut k = SessionKey::derive(TOKEN.as_bytes(), A, &[7; 16], &sn);
    elsewhere
        .send(&k.seal(Dir::ToServer, &hello, true))
        .await
        .unwrap();
    silent(&elsewhere).await;
    assert_eq!(s.hub.metrics.frame_errors("bad_cookie"), 2);

    // The real thing: handshake, sealed hello, welcome, state.
    let mut peer = seal::handshake(&sock, TOKEN, A, Duration::from_secs(3))
        .await
        .expect("handshake");
    sock.send(&peer.seal(&hello)).await.unwrap();
    assert!(matches!(
        sealed_recv(&sock, &mut peer).await,
        Message::Welcome(_)
    ));
    sock.send(&peer.seal(&Frame::new(channel::STATE, 0, udp_state(9)).to_bytes()))
        .await
        .unwrap();
    // Line noise on UDP is counted and dropped, the session lives on.
    sock.send(&[0x46, 0x48, 1, 2, 3]).await.unwrap();
    let mut bad = peer.seal(&Frame::new(channel::STATE, 1, Message::Heartbeat).to_bytes());
    bad[8] ^= 1;
    sock.send(&bad).await.unwrap();
    let mut op = operator(&s, "udp-1").await;
    assert!(
        op.wait_for(
            2.0,
            |m| matches!(m, Message::ClaimResult(r) if r.controller)
        )
        .await
        .is_some()
    );
    // Forged states from the robot's own address: a plain frame with a good CRC, and one
    // sealed under another token's key. Far ahead in sequence, they would make every real
    // state stale if they were taken.
    let bad_tags = s.hub.metrics.frame_errors("bad_tag");
    sock.send(&Frame::new(channel::STATE, 1_000_000, udp_state(666)).to_bytes())
        .await
        .unwrap();
    let mut other = SessionKey::derive(b"another token", A, &[7; 16], &sn);
    sock.send(&other.seal(
        Dir::ToServer,
        &Frame::new(channel::STATE, 2_000_000, udp_state(667)).to_bytes(),
        false,
    ))
    .await
    .unwrap();
    sock.send(&peer.seal(&Frame::new(channel::STATE, 2, udp_state(10)).to_bytes()))
        .await
        .unwrap();
    match op
        .wait_for(10.0, |m| matches!(m, Message::RobotState(_)))
        .await
    {
        Some(Message::RobotState(r)) => assert_eq!(r.time_us, 10, "a forged state got through"),
        m => panic!("{m:?}"),
    }
    common::poll_until("the forgeries counted", 10, || {
        s.hub.metrics.frame_errors("bad_tag") == bad_tags + 2
    })
    .await;
    assert_eq!(s.hub.robots()[0].id, "udp-1");
    // Instructions reach the UDP robot, sealed.
    s.hub
        .send_instruction("udp-1", Instruction::simple(Op::Open), None)
        .unwrap();
    loop {
        if let Message::Instruction(i) = sealed_recv(&sock, &mut peer).await {
            assert_eq!(i.op, Op::Open);
            break;
        }
    }
    assert!(s.hub.metrics.frame_errors("crc_mismatch") >= 1);
    // A wrong token over UDP: the challenge nonce shows the sender reads its address, so it
    // is told (unsealed: a reason to report, not proof).
    let sock2 = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    sock2.connect(server_udp).await.unwrap();
    let mut wrong = seal::handshake(&sock2, "bad", A, Duration::from_secs(3))
        .await
        .expect("handshake");
    sock2
        .send(&wrong.seal(&hello_bytes(Role::Robot, "", "udp-2")))
        .await
        .unwrap();
    match Frame::decode(&datagram(&sock2, &mut buf).await)
        .unwrap()
        .message
    {
        Message::Bye { reason, .. } => assert_eq!(reason, ByeReason::BadToken),
        m => panic!("{m:?}"),
    }
    // The same in the encrypted mode: its hello cannot be read before it opens, so the bye
    // says that it did not.
    let sock3 = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    sock3.connect(server_udp).await.unwrap();
    let mut wrong = seal::handshake(&sock3, "bad", SealMode::Encrypted, Duration::from_secs(3))
        .await
        .expect("handshake");
    sock3
        .send(&wrong.seal(&hello_bytes(Role::Robot, "", "udp-3")))
        .await
        .unwrap();
    match Frame::decode(&datagram(&sock3, &mut buf).await)
        .unwrap()
        .message
    {
        Message::Bye { reason, text } => {
            assert_eq!(reason, ByeReason::BadToken);
            assert!(text.contains("does not open"), "{text}");
        }
        m => panic!("{m:?}"),
    }
    assert_eq!(s.hub.robots().len(), 1);
    s.shutdown().await;
}

/// An encrypted hello costs the server an X25519 exchange, and a sender without the token can
/// send as many as it likes from its own address (a good cookie, a wrong key): past the
/// budget they are counted and dropped, and a real robot gets in once the flood stops.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn encrypted_hellos_beyond_the_exchange_budget_are_dropped() {
    let mut cfg = common::config(false);
    cfg.udp = Some("127.0.0.1:0".parse().unwrap());
    let s = common::start(cfg).await;
    let server_udp = s.udp.unwrap();
    let sock = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    sock.connect(server_udp).await.unwrap();
    let mut wrong = seal::handshake(
        &sock,
        "not the token",
        SealMode::Encrypted,
        Duration::from_secs(3),
    )
    .await
    .expect("handshake");
    let hello = wrong.seal(&hello_bytes(Role::Robot, "", "udp-flood"));
    let n = 3 * farhand_server::udp::HELLO_EXCHANGES_PER_SEC as usize;
    for _ in 0..n {
        let _ = sock.send(&hello).await;
    }
    common::poll_until("the hellos judged", 10, || {
        s.hub.metrics.frame_errors("hello_rate") >= 1
    })
    .await;
    let (refused, dropped) = (
        s.hub.metrics.frame_errors("bad_tag"),
        s.hub.metrics.frame_errors("hello_rate"),
    );
    println!(
        "{n} hellos with a wrong key: {refused} exchanged and refused, {dropped} over the budget"
    );
    assert!(refused >= 1 && refused < n as u64, "{refused}");
    // The budget refills: a robot with the token is welcomed.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let mut peer = seal::handshake(&sock, TOKEN, SealMode::Encrypted, Duration::from_secs(3))
        .await
        .expect("handshake");
    sock.send(&peer.seal(&hello_bytes(Role::Robot, "", "udp-after")))
        .await
        .unwrap();
    loop {
        if let Message::Welcome(_) = sealed_recv(&sock, &mut peer).await {
            break;
        }
    }
    s.shutdown().await;
}

/// One address cannot hold the session places with connections that never authenticate,
/// and dashboards (read-only, no token needed) have a pool of their own.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unauthenticated_connections_and_dashboards_cannot_take_the_sessions_places() {
    let mut cfg = common::config(false);
    cfg.max_pending_per_ip = 2;
    cfg.max_dashboards = 2;
    cfg.max_connections = 5;
    let s = common::start(cfg).await;
    let refused = |r: Result<common::Ws, tokio_tungstenite::tungstenite::Error>| match r {
        Err(tokio_tungstenite::tungstenite::Error::Http(resp)) => resp.status().as_u16(),
        Err(e) => panic!("expected an HTTP refusal, got {e}"),
        Ok(_) => 0,
    };
    // Two connections that say nothing; the third from the same address is refused.
    let mut idle1 = Peer::connect(&s.url("/ws/operator")).await;
    let _idle2 = Peer::connect(&s.url("/ws/robot")).await;
    assert_eq!(
        refused(common::connect_raw(&s.url("/ws/operator"), None).await),
        429
    );
    // The robot agent sends its token in the upgrade's header: not pending either.
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let agent = tokio::spawn(farhand_server::agent::run(
        farhand_server::agent::AgentConfig {
            url: s.url("/ws/robot"),
            ca_file: None,
            pinned_cert: None,
            token: TOKEN.into(),
            robot_id: "arm-auth".into(),
            deadman: Duration::from_millis(500),
            state_hz: 30.0,
            reconnect: false,
            udp_seal: Default::default(),
        },
        stop_rx,
    ));
    s.wait_robot("arm-auth").await;
    // With the token in the URL a connection is not pending: accepted.
    let ws = common::connect_raw(&format!("{}?token={TOKEN}", s.url("/ws/operator")), None)
        .await
        .expect("a connection with the token");
    let mut good = Peer::from_ws(ws);
    assert!(matches!(
        good.hello(Role::Operator, "", "good").await,
        Message::Welcome(_)
    ));
    // A pending one that authenticates frees its address's place.
    assert!(matches!(
        idle1.hello(Role::Operator, TOKEN, "late").await,
        Message::Welcome(_)
    ));
    let _idle3 = Peer::connect(&s.url("/ws/operator")).await;
    assert_eq!(
        refused(common::connect_raw(&s.url("/ws/operator"), None).await),
        429
    );

    // Dashboards: two open, the third refused; operator places are untouched.
    let _d1 = common::connect_raw(&s.url("/ws/dashboard"), None)
        .await
        .unwrap();
    let _d2 = common::connect_raw(&s.url("/ws/dashboard"), None)
        .await
        .unwrap();
    assert_eq!(
        refused(common::connect_raw(&s.url("/ws/dashboard"), None).await),
        503
    );
    assert_eq!(
        s.hub
            .dashboard_connections
            .load(std::sync::atomic::Ordering::Relaxed),
        2
    );
    // Sessions: the robot, good, late and the two silent ones hold 5 of 5 places; the
    // dashboards none.
    assert_eq!(
        s.hub.connections.load(std::sync::atomic::Ordering::Relaxed),
        5
    );
    still_served_or_idle(&mut good).await;
    let _ = stop_tx.send(true);
    let _ = agent.await;
    s.shutdown().await;
}

/// A dashboard sends nothing but control frames: one that announces a large frame is closed
/// before its payload is read (the server once buffered up to 16 MiB of it per dashboard,
/// with no token needed), and its place in the dashboards' pool comes back.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dashboard_announcing_a_large_frame_is_closed_before_its_payload() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let s = common::start(common::config(false)).await;
    let mut tcp = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    tcp.write_all(
        b"GET /ws/dashboard HTTP/1.1\r\nhost: farhand\r\nupgrade: websocket\r\n\
          connection: upgrade\r\nsec-websocket-version: 13\r\n\
          sec-websocket-key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
    )
    .await
    .unwrap();
    let mut head = Vec::new();
    let mut b = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        tcp.read_exact(&mut b).await.unwrap();
        head.push(b[0]);
    }
    assert!(
        head.starts_with(b"HTTP/1.1 101"),
        "{}",
        String::from_utf8_lossy(&head)
    );
    let open = || {
        s.hub
            .dashboard_connections
            .load(std::sync::atomic::Ordering::Relaxed)
    };
    assert_eq!(open(), 1);
    // A masked binary frame of 1 MiB: its header, the mask and 100 bytes of the payload.
    let mut frame = vec![0x82u8, 0xff];
    frame.extend_from_slice(&(1u64 << 20).to_be_bytes());
    frame.extend_from_slice(&[1, 2, 3, 4]);
    frame.extend_from_slice(&[0u8; 100]);
    tcp.write_all(&frame).await.unwrap();
    // The server closes the connection (after the snapshot and perhaps a close frame).
    let mut rest = Vec::new();
    let ended = tokio::time::timeout(Duration::from_secs(3), tcp.read_to_end(&mut rest)).await;
    assert!(
        ended.is_ok(),
        "the dashboard was not closed; it waits for the payload"
    );
    common::poll_until("the dashboard's place to come back", 5, || open() == 0).await;
    s.shutdown().await;
}

/// The operator's session is alive (no bye) for a second.
async fn still_served_or_idle(p: &mut Peer) {
    assert!(
        p.wait_for(1.0, |m| matches!(m, Message::Bye { .. }))
            .await
            .is_none(),
        "the authenticated operator was closed"
    );
}

/// A UDP robot restarted on the same address and port (a robot with a fixed port) is
/// welcomed afresh: its hello, a second after the old incarnation acknowledged its welcome,
/// ends the old session (well before the 15 s idle timeout), without a bye, which the new
/// incarnation would take for one of its own.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_udp_robot_restarted_on_the_same_port_is_welcomed_again() {
    use farhand_protocol::session::Event;
    use farhand_server::wire::Wire;
    let mut cfg = common::config(false);
    cfg.udp = Some("127.0.0.1:0".parse().unwrap());
    let s = common::start(cfg).await;
    let sock = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    sock.connect(s.udp.unwrap()).await.unwrap();
    let state = || {
        Message::RobotState(RobotState {
            time_us: 1,
            joints: vec![0.0; 6],
            ee: Default::default(),
            gripper: 0.5,
            flags: Default::default(),
        })
    };
    // Runs one incarnation until it is welcomed (or `secs` pass), sending state at 20 Hz;
    // returns the messages it was delivered.
    async fn run(
        sock: &tokio::net::UdpSocket,
        peer: &mut SealedPeer,
        wire: &mut Wire,
        secs: f64,
        state: &dyn Fn() -> Message,
    ) -> Vec<Message> {
        let mut got = Vec::new();
        let end = tokio::time::Instant::now() + Duration::from_secs_f64(secs);
        let mut buf = vec![0u8; 2048];
        let mut tick = tokio::time::interval(Duration::from_millis(50));
        while tokio::time::Instant::now() < end {
            for b in wire.transmit() {
                let _ = sock.send(&peer.seal(&b)).await;
            }
            tokio::select! {
                r = sock.recv(&mut buf) => if let Ok(n) = r {
                    // The old incarnation's session may still send for a while: its
                    // datagrams do not open under this one's key.
                    if let Opened::Authentic(f) = peer.open(&buf[..n]) {
                        wire.input(&f);
                    }
                },
                _ = tick.tick() => {
                    wire.timeout();
                    let _ = wire.send(channel::STATE, state());
                }
            }
            for e in wire.events() {
                if let Event::Message { message, .. } = e {
                    let welcomed = matches!(message, Message::Welcome(_));
                    got.push(message);
                    if welcomed {
                        return got;
                    }
                }
            }
        }
        got
    }
    let hello = || Hello {
        version: 1,
        role: Role::Robot,
        token: String::new(),
        name: "udp-fixed".into(),
        resume: None,
    };
    let handshake = |mode| seal::handshake(&sock, TOKEN, mode, Duration::from_secs(3));
    // The first incarnation seals authenticated, the restarted one encrypted (as after an
    // upgrade): a new incarnation's hello is recognised in either mode.
    let mut p1 = handshake(SealMode::Authenticated).await.expect("handshake");
    let mut first = Wire::hello(tokio::time::Instant::now(), hello());
    let got = run(&sock, &mut p1, &mut first, 5.0, &state).await;
    assert!(matches!(got.last(), Some(Message::Welcome(_))), "{got:?}");
    // A second of normal work: the welcome is acknowledged, states flow.
    let _ = run(&sock, &mut p1, &mut first, 1.0, &state).await;
    s.wait_robot("udp-fixed").await;
    let old = s.hub.robots()[0].session;
    // The process restarts: a fresh session from the same socket.
    let t0 = tokio::time::Instant::now();
    let mut p2 = handshake(SealMode::Encrypted).await.expect("handshake");
    let mut second = Wire::hello(tokio::time::Instant::now(), hello());
    let got = run(&sock, &mut p2, &mut second, 10.0, &state).await;
    assert!(
        matches!(got.last(), Some(Message::Welcome(_))),
        "not welcomed again within 10 s: {got:?}"
    );
    assert!(
        !got.iter().any(|m| matches!(m, Message::Bye { .. })),
        "the new incarnation got a bye: {got:?}"
    );
    let _ = run(&sock, &mut p2, &mut second, 0.5, &state).await;
    let robots = s.hub.robots();
    assert_eq!(robots.len(), 1);
    assert_ne!(robots[0].session, old, "still the old session");
    println!("welcomed again after {:?}", t0.elapsed());
    s.shutdown().await;
}

/// A UDP relay in front of a server whose link can be cut (every datagram both ways
/// dropped while `cut` is set). The server sees one address, the relay's.
struct Relay {
    addr: std::net::SocketAddr,
    cut: std::sync::Arc<std::sync::atomic::AtomicBool>,
    task: tokio::task::JoinHandle<()>,
}

impl Relay {
    async fn start(server: std::net::SocketAddr) -> Relay {
        use std::sync::atomic::Ordering;
        let front = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let back = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
        back.connect(server).await.unwrap();
        let addr = front.local_addr().unwrap();
        let cut = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let c = cut.clone();
        let task = tokio::spawn(async move {
            let (mut a, mut b) = (vec![0u8; 4096], vec![0u8; 4096]);
            let mut client = None;
            loop {
                tokio::select! {
                    r = front.recv_from(&mut a) => if let Ok((n, from)) = r {
                        client = Some(from);
                        if !c.load(Ordering::Relaxed) {
                            let _ = back.send(&a[..n]).await;
                        }
                    },
                    r = back.recv(&mut b) => if let (Ok(n), Some(to)) = (r, client)
                        && !c.load(Ordering::Relaxed)
                    {
                        let _ = front.send_to(&b[..n], to).await;
                    },
                }
            }
        });
        Relay { addr, cut, task }
    }

    fn set_cut(&self, cut: bool) {
        self.cut.store(cut, std::sync::atomic::Ordering::Relaxed);
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.task.abort();
    }
}

fn agent_config(
    url: String,
    token: &str,
    id: &str,
    reconnect: bool,
) -> farhand_server::agent::AgentConfig {
    farhand_server::agent::AgentConfig {
        url,
        ca_file: None,
        pinned_cert: None,
        token: token.into(),
        robot_id: id.into(),
        deadman: Duration::from_millis(500),
        state_hz: 30.0,
        reconnect,
        udp_seal: Default::default(),
    }
}

/// `farhand robot --connect udp://...`: the shipped agent over sealed UDP executes
/// instructions, reports state, takes a link that fell silent as lost and starts over
/// with a new handshake (keeping its arm where it was), and says bye when stopped.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_robot_agent_runs_over_sealed_udp_and_starts_over_after_silence() {
    use farhand_protocol::message::{Direction, NamedDir, Unit};
    let mut cfg = common::config(false);
    cfg.udp = Some("127.0.0.1:0".parse().unwrap());
    let s = common::start(cfg).await;
    let relay = Relay::start(s.udp.unwrap()).await;
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let agent = tokio::spawn(farhand_server::agent::run(
        agent_config(format!("udp://{}", relay.addr), TOKEN, "udp-agent", true),
        stop_rx,
    ));
    s.wait_robot("udp-agent").await;
    let robot = || s.hub.robots().into_iter().find(|r| r.id == "udp-agent");
    let z = || robot().map(|r| r.ee_mm[2]);
    let first = robot().unwrap().session;
    let z0 = z().unwrap();
    // The agent's default seal, as the dashboard's session table shows it.
    let transport = s
        .hub
        .sessions()
        .into_iter()
        .find(|v| v.id == first)
        .map(|v| v.transport);
    assert_eq!(transport, Some("udp (encrypted)"));
    let up = Instruction::move_by(Direction::Named(NamedDir::Up), 2.0, Unit::Cm);
    s.hub.send_instruction("udp-agent", up, None).unwrap();
    common::poll_until("the arm 20 mm up", 10, || {
        z().is_some_and(|z| (z - (z0 + 20.0)).abs() < 0.5)
    })
    .await;
    // Cut the link: nothing reaches the agent, which gives the link up after its silence
    // limit and handshakes again through the same relay address once the link is back.
    relay.set_cut(true);
    tokio::time::sleep(farhand_server::agent::UDP_SILENCE + Duration::from_secs(1)).await;
    relay.set_cut(false);
    common::poll_until("a new session for the agent", 20, || {
        robot().is_some_and(|r| r.session != first && r.state_age_ms.is_some_and(|a| a < 500))
    })
    .await;
    let z1 = z().unwrap();
    assert!(
        (z1 - (z0 + 20.0)).abs() < 0.5,
        "the arm moved while away: {z1} vs {z0}"
    );
    let down = Instruction::move_by(Direction::Named(NamedDir::Down), 2.0, Unit::Cm);
    s.hub.send_instruction("udp-agent", down, None).unwrap();
    common::poll_until("the arm back down", 10, || {
        z().is_some_and(|z| (z - z0).abs() < 0.5)
    })
    .await;
    assert!(
        s.hub.metrics.frame_errors("bad_tag") == 0,
        "an authentic datagram was refused"
    );
    // Stopped, the agent says bye and the robot is gone at once (not after a timeout).
    stop_tx.send(true).unwrap();
    tokio::time::timeout(Duration::from_secs(5), agent)
        .await
        .expect("the agent stops")
        .unwrap()
        .expect("a clean stop");
    common::poll_until("the robot unlisted", 3, || robot().is_none()).await;
    s.shutdown().await;
}

/// A wrong token over UDP: the agent does not get in and says why.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_robot_agent_with_a_wrong_token_over_udp_says_why() {
    let mut cfg = common::config(false);
    cfg.udp = Some("127.0.0.1:0".parse().unwrap());
    let s = common::start(cfg).await;
    let (_stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let url = format!("udp://{}", s.udp.unwrap());
    let e = farhand_server::agent::run(
        agent_config(url, "not-the-token", "udp-bad", false),
        stop_rx,
    )
    .await
    .expect_err("refused");
    let text = format!("{e:#}");
    assert!(text.contains("bad_token"), "{text}");
    assert!(s.hub.robots().is_empty());
    // Nothing listening: the handshake gives up with a clear error.
    let silent = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let url = format!("udp://{}", silent.local_addr().unwrap());
    let (_stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let e = farhand_server::agent::run(agent_config(url, TOKEN, "udp-none", false), stop_rx)
        .await
        .expect_err("no server");
    let text = format!("{e:#}");
    assert!(text.contains("no challenge"), "{text}");
    s.shutdown().await;
}

/// A robot whose session ends takes its claims with it, and its controller and watchers
/// are told so (they once went on believing they held it, and the page claimed nothing
/// when the robot came back); claiming again once it is back gives control again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_operators_of_a_robot_that_leaves_are_told_and_can_claim_it_again() {
    let s = common::start(common::config(false)).await;
    let connect_robot = || async {
        let mut robot = Peer::connect(&s.url("/ws/robot")).await;
        assert!(matches!(
            robot.hello(Role::Robot, TOKEN, "arm-9").await,
            Message::Welcome(_)
        ));
        robot
    };
    let robot = connect_robot().await;
    let claimed = |controller: bool| move |m: &Message| matches!(m, Message::ClaimResult(r) if r.granted && r.controller == controller);
    let mut ctl = operator(&s, "arm-9").await;
    assert!(ctl.wait_for(2.0, claimed(true)).await.is_some());
    let mut watcher = Peer::connect(&s.url("/ws/operator")).await;
    watcher.hello(Role::Operator, TOKEN, "w").await;
    watcher
        .send(
            channel::CONTROL,
            Message::Claim(Claim {
                robot_id: "arm-9".into(),
                watch: true,
            }),
        )
        .await;
    assert!(watcher.wait_for(2.0, claimed(false)).await.is_some());
    drop(robot);
    let gone = |m: &Message| {
        matches!(m, Message::ClaimResult(r)
            if !r.granted && r.robot_id == "arm-9" && r.reason == "robot disconnected")
    };
    assert!(
        ctl.wait_for(5.0, gone).await.is_some(),
        "controller not told"
    );
    assert!(
        watcher.wait_for(5.0, gone).await.is_some(),
        "watcher not told"
    );
    let _robot = connect_robot().await;
    ctl.send(
        channel::CONTROL,
        Message::Claim(Claim {
            robot_id: "arm-9".into(),
            watch: false,
        }),
    )
    .await;
    assert!(ctl.wait_for(2.0, claimed(true)).await.is_some());
    s.shutdown().await;
}

/// A robot's WebSocket whose path goes silent both ways (a half-open TCP connection: no
/// reset, no bytes) is given up after `WS_SILENCE` rather than the kernel's TCP timeout of
/// many minutes, while the server closed its end at its idle timeout.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_whose_websocket_goes_silent_gives_it_up() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let s = common::start(common::config(false)).await;
    let frozen = Arc::new(AtomicBool::new(false));
    let relay = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let relay_addr = relay.local_addr().unwrap();
    let upstream = s.addr;
    let f = frozen.clone();
    tokio::spawn(async move {
        let (client, _) = relay.accept().await.unwrap();
        let server = tokio::net::TcpStream::connect(upstream).await.unwrap();
        let (cr, cw) = client.into_split();
        let (sr, sw) = server.into_split();
        // Copies until frozen; then holds both connections open and silent.
        let pipe = |mut r: tokio::net::tcp::OwnedReadHalf,
                    mut w: tokio::net::tcp::OwnedWriteHalf,
                    f: Arc<AtomicBool>| async move {
            let mut buf = vec![0u8; 4096];
            loop {
                let n = match r.read(&mut buf).await {
                    Ok(0) | Err(_) => break,
                    Ok(n) => n,
                };
                if f.load(Relaxed) {
                    tokio::time::sleep(Duration::from_secs(60)).await;
                    break;
                }
                if w.write_all(&buf[..n]).await.is_err() {
                    break;
                }
            }
            (r, w)
        };
        let a = tokio::spawn(pipe(cr, sw, f.clone()));
        let b = tokio::spawn(pipe(sr, cw, f));
        let _ = tokio::join!(a, b);
    });
    let (_stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let agent = tokio::spawn(farhand_server::agent::run(
        farhand_server::agent::AgentConfig {
            url: format!("ws://{relay_addr}/ws/robot"),
            ca_file: None,
            pinned_cert: None,
            token: TOKEN.into(),
            robot_id: "arm-quiet".into(),
            deadman: Duration::from_millis(500),
            state_hz: 30.0,
            reconnect: false,
            udp_seal: Default::default(),
        },
        stop_rx,
    ));
    s.wait_robot("arm-quiet").await;
    frozen.store(true, Relaxed);
    let t0 = tokio::time::Instant::now();
    let ended = tokio::time::timeout(Duration::from_secs(20), agent)
        .await
        .expect("the agent still waits on a silent connection")
        .unwrap();
    let e = ended.expect_err("a silent link is an error");
    assert!(
        format!("{e:#}").contains("nothing from the server"),
        "{e:#}"
    );
    let after = t0.elapsed();
    assert!(
        after >= farhand_server::agent::WS_SILENCE - Duration::from_secs(2),
        "gave up after {after:?}"
    );
    s.shutdown().await;
}

/// Two robots configured with the same id: the newer connection keeps it and the replaced
/// agent stops with a clear error instead of reconnecting (the two took the id from each
/// other every fraction of a second, for ever, before).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_replaced_by_another_with_its_id_stops_instead_of_taking_it_back() {
    let s = common::start(common::config(false)).await;
    let (_stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let first = tokio::spawn(farhand_server::agent::run(
        agent_config(s.url("/ws/robot"), TOKEN, "twin", true),
        stop_rx.clone(),
    ));
    s.wait_robot("twin").await;
    let session_of = || {
        s.hub
            .robots()
            .into_iter()
            .find(|r| r.id == "twin")
            .map(|r| r.session)
    };
    let one = session_of().unwrap();
    let second = tokio::spawn(farhand_server::agent::run(
        agent_config(s.url("/ws/robot"), TOKEN, "twin", true),
        stop_rx,
    ));
    common::poll_until("the second robot's session", 10, || {
        session_of().is_some_and(|id| id != one)
    })
    .await;
    let err = tokio::time::timeout(Duration::from_secs(10), first)
        .await
        .expect("the replaced agent stops")
        .unwrap()
        .unwrap_err();
    assert!(err.to_string().contains("replaced"), "{err}");
    let two = session_of().unwrap();
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert_eq!(session_of(), Some(two), "the id changed hands again");
    assert!(!second.is_finished());
    second.abort();
}

/// A page whose connection died without a close (it changed networks) comes back with a
/// resume: the server takes the session over from the silent connection once that has
/// delivered nothing for a few seconds, claim and all; before, the page was only watching
/// until the idle timeout and the resume grace had passed (about 30 s).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_resume_takes_the_session_over_from_a_connection_gone_silent() {
    let s = common::start(common::config(false)).await;
    let mut robot = Peer::connect(&s.url("/ws/robot")).await;
    assert!(matches!(
        robot.hello(Role::Robot, TOKEN, "arm-9").await,
        Message::Welcome(_)
    ));
    let mut a = Peer::connect(&s.url("/ws/operator")).await;
    let Message::Welcome(w) = a.hello(Role::Operator, TOKEN, "a").await else {
        panic!()
    };
    claim_control(&mut a, "arm-9").await;
    // `a` now sends nothing, its socket left open; a resume right away is a new session
    let hello = Message::Hello(Hello {
        version: 1,
        role: Role::Operator,
        token: TOKEN.into(),
        name: "a".into(),
        resume: Some(w.session_id),
    });
    let mut early = Peer::connect(&s.url("/ws/operator")).await;
    early.send(channel::CONTROL, hello.clone()).await;
    match early.recv(5.0).await.unwrap().message {
        Message::Welcome(w2) => assert_ne!(w2.session_id, w.session_id),
        m => panic!("{m:?}"),
    }
    drop(early);
    tokio::time::sleep(farhand_server::hub::RESUME_TAKEOVER_SILENCE + Duration::from_millis(1500))
        .await;
    let mut b = Peer::connect(&s.url("/ws/operator")).await;
    b.send(channel::CONTROL, hello).await;
    match b.recv(5.0).await.unwrap().message {
        Message::Welcome(w2) => {
            assert_eq!(w2.session_id, w.session_id);
            assert_eq!(w2.robot.as_deref(), Some("arm-9"));
        }
        m => panic!("{m:?}"),
    }
    let (reason, _) = a.expect_bye().await;
    assert_eq!(reason, ByeReason::Replaced);
    // the old connection's end leaves the session with the new one
    tokio::time::sleep(Duration::from_secs(2)).await;
    let view = s
        .hub
        .sessions()
        .into_iter()
        .find(|v| v.id == w.session_id)
        .expect("the session");
    assert!(!view.detached && view.controller, "{view:?}");
    assert_eq!(
        s.hub
            .robots()
            .into_iter()
            .find(|r| r.id == "arm-9")
            .and_then(|r| r.controller),
        Some(w.session_id)
    );
}

/// WebSocket pings count against a peer's frame rate like frames (a peer could make the
/// server answer millions of pongs without ever being over the limit before), and a ping
/// before the hello is refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pings_count_against_the_frame_rate() {
    use futures_util::SinkExt;
    use tokio_tungstenite::tungstenite::Message as WsMessage;
    let s = common::start(common::config(false)).await;
    let mut early = Peer::connect(&s.url("/ws/operator")).await;
    let _ = early.ws.send(WsMessage::Ping(vec![0u8; 8].into())).await;
    let (reason, _) = early.expect_bye().await;
    assert_eq!(reason, ByeReason::ProtocolError);
    let mut p = Peer::connect(&s.url("/ws/operator")).await;
    assert!(matches!(
        p.hello(Role::Operator, TOKEN, "pinger").await,
        Message::Welcome(_)
    ));
    // well over the burst of frames, in well under a second
    for _ in 0..3000 {
        if p.ws
            .send(WsMessage::Ping(vec![0u8; 8].into()))
            .await
            .is_err()
        {
            break;
        }
    }
    // The bye may not reach the peer: the server closes the socket with this peer's pings
    // still unread, and the reset that sends can discard the bye on its way (seen on a loaded
    // machine); the server's count of the byes it sent says what it did.
    match p.wait_for(5.0, |m| matches!(m, Message::Bye { .. })).await {
        Some(Message::Bye { reason, text }) => assert_eq!(reason, ByeReason::Flood, "{text}"),
        _ => assert_eq!(s.hub.metrics.byes(ByeReason::Flood), 1, "no flood bye sent"),
    }
}

/// More instructions than a robot acknowledges: once its reliable buffer is nearly full the
/// server stops taking more (busy, HTTP 503) and keeps the robot connected; before, the
/// buffer overflowed, the robot's session was closed and the instructions already accepted
/// were lost.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_that_acknowledges_too_slowly_makes_instructions_busy_not_lost() {
    let s = common::start(common::config(false)).await;
    let mut robot = Peer::connect(&s.url("/ws/robot")).await;
    assert!(matches!(
        robot.hello(Role::Robot, TOKEN, "slow-arm").await,
        Message::Welcome(_)
    ));
    // the robot reads nothing from here on, so nothing is acknowledged
    let (mut sent, mut busy) = (0, 0);
    for _ in 0..1500 {
        match s
            .hub
            .send_instruction("slow-arm", Instruction::simple(Op::Home), None)
        {
            Ok(_) => sent += 1,
            Err(farhand_server::hub::RouteError::Busy(_)) => busy += 1,
            Err(e) => panic!("after {sent} sent: {e:?}"),
        }
        if sent % 100 == 0 {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }
    assert!(busy > 0, "{sent} sent, none refused");
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert!(
        s.hub.robots().iter().any(|r| r.id == "slow-arm"),
        "the robot was disconnected"
    );
    // what was accepted arrives, in order, once the robot reads
    let mut got = 0;
    while got < sent {
        match robot.recv(10.0).await.map(|f| f.message) {
            Some(Message::Instruction(_)) => got += 1,
            Some(_) => {}
            None => panic!("{got} of {sent} arrived"),
        }
    }
}

/// Claims control of `robot` for `p` and waits (2 s at most) for the grant.
async fn claim_control(p: &mut Peer, robot: &str) {
    p.send(
        channel::CONTROL,
        Message::Claim(Claim {
            robot_id: robot.into(),
            watch: false,
        }),
    )
    .await;
    assert!(
        p.wait_for(
            2.0,
            |m| matches!(m, Message::ClaimResult(r) if r.controller)
        )
        .await
        .is_some(),
        "no control of {robot}"
    );
}
