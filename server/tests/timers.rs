//! Timers in virtual time (tokio paused clock): hello and idle timeouts of a connection
//! task over an in-memory transport, live link delay, and the agent's dead-man.

use std::time::Duration;

use farhand_protocol::message::{ByeReason, Hello, Instruction, MotionTarget, Op, Pose, Role};
use farhand_protocol::{Frame, Message, channel};
use farhand_server::agent::ArmDriver;
use farhand_server::config::ServerConfig;
use farhand_server::conn::{self, Inbound, PeerIo, Preauth};
use farhand_server::hub::Hub;
use farhand_server::link::{Leg, LinkParams};
use tokio::sync::mpsc;
use tokio::time::Instant;

struct MockIo {
    rx: mpsc::UnboundedReceiver<Vec<u8>>,
    tx: mpsc::UnboundedSender<Vec<u8>>,
}

impl PeerIo for MockIo {
    async fn recv(&mut self) -> Inbound {
        match self.rx.recv().await {
            Some(b) => Inbound::Binary(b),
            None => Inbound::Closed,
        }
    }
    async fn send(&mut self, bytes: Vec<u8>) -> Result<(), ()> {
        self.tx.send(bytes).map_err(|_| ())
    }
    async fn close(&mut self) {}
    fn transport(&self) -> &'static str {
        "websocket"
    }
}

fn hub() -> std::sync::Arc<Hub> {
    Hub::new(
        ServerConfig {
            sim_robot: false,
            ..ServerConfig::default()
        },
        "t".into(),
    )
}

fn spawn(
    hub: &std::sync::Arc<Hub>,
) -> (
    mpsc::UnboundedSender<Vec<u8>>,
    mpsc::UnboundedReceiver<Vec<u8>>,
) {
    let (in_tx, in_rx) = mpsc::unbounded_channel();
    let (out_tx, out_rx) = mpsc::unbounded_channel();
    let io = MockIo {
        rx: in_rx,
        tx: out_tx,
    };
    tokio::spawn(conn::run(
        hub.clone(),
        io,
        Role::Operator,
        Preauth::None,
        None,
        "mock".into(),
    ));
    (in_tx, out_rx)
}

fn hello() -> Vec<u8> {
    Frame::new(
        channel::CONTROL,
        0,
        Message::Hello(Hello {
            version: 1,
            role: Role::Operator,
            token: "t".into(),
            name: "m".into(),
            resume: None,
        }),
    )
    .to_bytes()
}

async fn next(rx: &mut mpsc::UnboundedReceiver<Vec<u8>>) -> Message {
    Frame::decode(&rx.recv().await.expect("a frame"))
        .unwrap()
        .message
}

#[tokio::test(start_paused = true)]
async fn hello_timeout() {
    let h = hub();
    let t0 = Instant::now();
    let (_in, mut out) = spawn(&h);
    match next(&mut out).await {
        Message::Bye { reason, .. } => assert_eq!(reason, ByeReason::Timeout),
        m => panic!("{m:?}"),
    }
    assert_eq!(
        t0.elapsed().as_millis() / 100,
        50,
        "after the 5 s hello timeout"
    );
}

/// A peer whose datagrams bring nothing new (repeated hellos, as from a robot restarted on
/// the same UDP address, and bare heartbeats) is closed at the idle timeout like a silent one;
/// one that sends its link stats each second stays.
#[tokio::test(start_paused = true)]
async fn only_new_data_keeps_a_session_alive() {
    let h = hub();
    let (tx, mut out) = spawn(&h);
    tx.send(hello()).unwrap();
    assert!(matches!(next(&mut out).await, Message::Welcome(_)));
    let t0 = Instant::now();
    let heartbeat = Frame::new(channel::STATS, 0, Message::Heartbeat).to_bytes();
    let feeder = {
        let tx = tx.clone();
        tokio::spawn(async move {
            for _ in 0..100 {
                tokio::time::sleep(Duration::from_millis(300)).await;
                if tx.send(hello()).is_err() || tx.send(heartbeat.clone()).is_err() {
                    return;
                }
            }
        })
    };
    loop {
        match next(&mut out).await {
            Message::Bye { reason, text } => {
                assert_eq!(reason, ByeReason::Timeout, "{text}");
                break;
            }
            _ => continue,
        }
    }
    let waited = t0.elapsed();
    assert!(
        waited >= Duration::from_secs(15) && waited <= Duration::from_secs(17),
        "closed after {waited:?}"
    );
    feeder.abort();

    // Link stats once a second: alive well past the idle timeout.
    let (tx, mut out) = spawn(&h);
    tx.send(hello()).unwrap();
    assert!(matches!(next(&mut out).await, Message::Welcome(_)));
    let t0 = Instant::now();
    let feeder = tokio::spawn(async move {
        for seq in 0..40u32 {
            tokio::time::sleep(Duration::from_secs(1)).await;
            let ls = Message::LinkStats(Default::default());
            if tx
                .send(Frame::new(channel::STATS, seq, ls).to_bytes())
                .is_err()
            {
                return;
            }
        }
    });
    let deadline = t0 + Duration::from_secs(30);
    while Instant::now() < deadline {
        match tokio::time::timeout_at(deadline, out.recv()).await {
            Ok(Some(b)) => {
                if let Message::Bye { reason, text } = Frame::decode(&b).unwrap().message {
                    panic!("closed after {:?}: {reason:?} {text}", t0.elapsed());
                }
            }
            Ok(None) => panic!("closed after {:?}", t0.elapsed()),
            Err(_) => break,
        }
    }
    feeder.abort();
}

#[tokio::test(start_paused = true)]
async fn idle_timeout_after_welcome() {
    let h = hub();
    let (tx, mut out) = spawn(&h);
    tx.send(hello()).unwrap();
    assert!(matches!(next(&mut out).await, Message::Welcome(_)));
    let t0 = Instant::now();
    let mut stats = 0;
    let mut welcomes = 0;
    loop {
        match next(&mut out).await {
            Message::LinkStats(_) => stats += 1,
            // Retransmitted: this peer never acknowledges (RTO 1 s, doubling).
            Message::Welcome(_) => welcomes += 1,
            Message::Bye { reason, .. } => {
                assert_eq!(reason, ByeReason::Timeout);
                break;
            }
            m => panic!("{m:?}"),
        }
    }
    let waited = t0.elapsed();
    assert!(
        waited >= Duration::from_secs(15) && waited <= Duration::from_secs(17),
        "{waited:?}"
    );
    assert!(stats >= 13, "1 Hz link stats while idle: {stats}");
    assert!(
        (3..=4).contains(&welcomes),
        "welcome resent at 1, 3, 7 (and 15) s: {welcomes}"
    );
}

#[tokio::test(start_paused = true)]
async fn link_delay_applies_both_ways_and_live() {
    let h = hub();
    h.set_link(
        Leg::Operator,
        LinkParams {
            delay_ms: 100.0,
            ..LinkParams::perfect()
        },
    );
    let (tx, mut out) = spawn(&h);
    let t0 = Instant::now();
    tx.send(hello()).unwrap();
    // The hello is delayed on the way in; the welcome is sent at once (the handshake
    // precedes the session's impairment); the next frames are delayed on the way out.
    assert!(matches!(next(&mut out).await, Message::Welcome(_)));
    let claim = Frame::new(
        channel::CONTROL,
        1,
        Message::Claim(farhand_protocol::message::Claim {
            robot_id: "none".into(),
            watch: false,
        }),
    )
    .to_bytes();
    let t1 = Instant::now();
    tx.send(claim).unwrap();
    loop {
        if let Message::ClaimResult(r) = next(&mut out).await {
            assert!(!r.granted);
            break;
        }
    }
    let rtt = t1.elapsed();
    assert!(
        rtt >= Duration::from_millis(200) && rtt < Duration::from_millis(210),
        "{rtt:?}"
    );
    // Cleared live: the next round trip is immediate.
    h.set_link(Leg::Operator, LinkParams::perfect());
    tokio::time::sleep(Duration::from_millis(300)).await;
    while out.try_recv().is_ok() {}
    let claim = Frame::new(
        channel::CONTROL,
        2,
        Message::Claim(farhand_protocol::message::Claim {
            robot_id: "none".into(),
            watch: false,
        }),
    )
    .to_bytes();
    let t2 = Instant::now();
    tx.send(claim).unwrap();
    loop {
        if let Message::ClaimResult(_) = next(&mut out).await {
            break;
        }
    }
    assert!(
        t2.elapsed() < Duration::from_millis(5),
        "{:?}",
        t2.elapsed()
    );
    let _ = t0;
}

#[tokio::test(start_paused = true)]
async fn deadman_holds_after_the_timeout() {
    let mut d = ArmDriver::new(Duration::from_millis(500));
    let now = Instant::now();
    d.apply(
        vec![Message::Instruction(Instruction::simple(Op::Follow))],
        now,
    );
    let home = d.arm.status().ee;
    let period = Duration::from_millis(10);
    let target = |k: u32| MotionTarget {
        time_us: u64::from(k) * 10_000,
        pose: Pose {
            position: [
                home.position[0] as f32,
                (home.position[1] + 0.0005 * f64::from(k)) as f32,
                home.position[2] as f32,
            ],
            orientation: home.quaternion.map(|v| v as f32),
        },
        gripper: 1.0,
    };
    // Streaming: never held.
    for k in 0..60 {
        tokio::time::advance(period).await;
        d.apply(vec![Message::MotionTarget(target(k))], Instant::now());
        d.step(Instant::now());
        assert!(
            !d.arm.status().flags.deadman_hold,
            "held while streaming at step {k}"
        );
    }
    // Stream stops: fresh until 500 ms, held after.
    let stopped = Instant::now();
    let mut held_at = None;
    for _ in 0..80 {
        tokio::time::advance(period).await;
        d.step(Instant::now());
        if d.arm.status().flags.deadman_hold && held_at.is_none() {
            held_at = Some(Instant::now().duration_since(stopped));
        }
    }
    let held_at = held_at.expect("dead-man hold");
    assert!(
        held_at > Duration::from_millis(490) && held_at <= Duration::from_millis(520),
        "{held_at:?}"
    );
    let st = farhand_server::agent::robot_state(&d.arm);
    assert!(st.flags.deadman && st.flags.holding);
    // Pause before anything else: a batch with a target and a pause applies the pause first.
    let mut d = ArmDriver::new(Duration::from_millis(500));
    d.apply(
        vec![Message::Instruction(Instruction::simple(Op::Follow))],
        Instant::now(),
    );
    d.apply(
        vec![
            Message::MotionTarget(target(5)),
            Message::Instruction(Instruction::simple(Op::Pause)),
        ],
        Instant::now(),
    );
    assert!(d.arm.status().flags.paused);
}
