//! End to end over real sockets: the in-process server with its built-in simulated robot
//! (a real robot agent on a real local WebSocket), and a scripted operator on another
//! WebSocket streaming a semicircle of palm poses at 90 Hz.
//!
//! Asserted: the end effector follows the semicircle within 5 mm of the path and ends
//! within 3 mm of the last target; `pause` halts it within one control period (10 ms of
//! robot time) while the hand keeps moving; when the stream stops, the dead-man timeout
//! (500 ms) holds it and the state says so.

mod common;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use farhand_protocol::message::{Hand, HandFrame, Instruction, Op, RobotState};
use farhand_protocol::{Frame, Message, channel};
use farhand_server::pipeline::Registration;
use futures_util::{SinkExt, StreamExt};
use tokio::time::Instant;
use tokio_tungstenite::tungstenite::Message as WsMessage;

const R: f32 = 0.1;
const HZ: f64 = 90.0;

/// Client-space palm position on the semicircle at angle `theta` (horizontal plane
/// around the default anchor).
fn palm(theta: f32) -> [f32; 3] {
    [R * theta.cos(), 1.2, -0.4 - R * theta.sin()]
}

fn dist(a: [f32; 3], b: [f64; 3]) -> f64 {
    (0..3)
        .map(|k| (f64::from(a[k]) - b[k]).powi(2))
        .sum::<f64>()
        .sqrt()
}

struct Sender {
    sink: futures_util::stream::SplitSink<common::Ws, WsMessage>,
    seq: [u32; 8],
    t0: Instant,
}

impl Sender {
    async fn send(&mut self, ch: u8, m: Message) {
        let s = &mut self.seq[usize::from(ch)];
        let f = Frame::new(ch, *s, m);
        *s += 1;
        self.sink
            .send(WsMessage::Binary(f.to_bytes().into()))
            .await
            .unwrap();
    }

    async fn hand(&mut self, p: [f32; 3]) {
        let h = HandFrame::palm_only(Hand::Right, self.t0.elapsed().as_micros() as u64, p);
        self.send(channel::HAND, Message::HandFrame(h)).await;
    }

    /// Streams `theta(t)` for `secs` at 90 Hz.
    async fn stream(&mut self, secs: f64, theta: impl Fn(f64) -> f32) -> [f32; 3] {
        let start = Instant::now();
        let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / HZ));
        let mut last = palm(theta(0.0));
        loop {
            tick.tick().await;
            let t = start.elapsed().as_secs_f64();
            if t > secs {
                return last;
            }
            last = palm(theta(t / secs));
            self.hand(last).await;
        }
    }
}

type Log = Arc<Mutex<Vec<(Instant, RobotState)>>>;

fn states_since(log: &Log, since: Instant) -> Vec<(Instant, RobotState)> {
    log.lock()
        .unwrap()
        .iter()
        .filter(|(t, _)| *t >= since)
        .cloned()
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn operator_drives_the_simulated_arm() {
    let s = common::start(common::config(true)).await;
    s.wait_robot("sim-1").await;
    let mut op = common::operator(&s, "sim-1").await;
    assert!(
        op.wait_for(
            2.0,
            |m| matches!(m, Message::ClaimResult(r) if r.controller)
        )
        .await
        .is_some()
    );
    let (sink, mut stream) = op.ws.split();
    let log: Log = Arc::default();
    let l = log.clone();
    let reader = tokio::spawn(async move {
        while let Some(Ok(m)) = stream.next().await {
            if let WsMessage::Binary(b) = m
                && let Ok(Frame {
                    message: Message::RobotState(st),
                    ..
                }) = Frame::decode(&b)
            {
                l.lock().unwrap().push((Instant::now(), st));
            }
        }
    });
    let mut tx = Sender {
        sink,
        seq: [1, 0, 0, 0, 0, 0, 0, 0],
        t0: Instant::now(),
    };
    tx.send(
        channel::COMMAND,
        Message::Instruction(Instruction::simple(Op::Follow)),
    )
    .await;

    // Hold the start of the path, then sweep the semicircle in 3 s, then hold the end.
    let a = Instant::now();
    tx.stream(1.5, |_| 0.0).await;
    let b = Instant::now();
    tx.stream(3.0, |u| std::f32::consts::PI * u as f32).await;
    let c = Instant::now();
    let end = tx.stream(1.5, |_| std::f32::consts::PI).await;
    let d = Instant::now();

    let reg = Registration::default();
    let curve: Vec<[f64; 3]> = (0..=2000)
        .map(|i| reg.map_point(palm(std::f32::consts::PI * i as f32 / 2000.0)))
        .collect();
    let during: Vec<_> = states_since(&log, b + Duration::from_millis(200))
        .into_iter()
        .filter(|(t, _)| *t < c)
        .collect();
    assert!(
        during.len() > 10,
        "only {} states during the sweep",
        during.len()
    );
    assert!(
        during
            .iter()
            .all(|(_, st)| st.flags.following && !st.flags.deadman && !st.flags.error),
        "flags during the sweep"
    );
    let worst = during
        .iter()
        .map(|(_, st)| {
            curve
                .iter()
                .map(|p| dist(st.ee.position, *p))
                .fold(f64::MAX, f64::min)
        })
        .fold(0.0, f64::max);
    assert!(
        worst < 0.005,
        "end effector left the semicircle by {:.1} mm",
        worst * 1e3
    );
    // It actually went around: the y coordinate swept from -R to +R.
    let ys: Vec<f32> = states_since(&log, b)
        .iter()
        .filter(|(t, _)| *t < d)
        .map(|(_, st)| st.ee.position[1])
        .collect();
    let (lo, hi) = ys
        .iter()
        .fold((f32::MAX, f32::MIN), |(l, h), y| (l.min(*y), h.max(*y)));
    assert!(lo < -0.09 && hi > 0.09, "y went {lo} .. {hi}");
    let last = states_since(&log, c)
        .into_iter()
        .rfind(|(t, _)| *t < d)
        .unwrap()
        .1;
    let target = reg.map_point(end);
    assert!(
        dist(last.ee.position, target) < 0.003,
        "final error {:.1} mm",
        dist(last.ee.position, target) * 1e3
    );
    let _ = a;

    // Sweep back; pause half way through while the hand keeps moving.
    let sweep = tokio::spawn(async move {
        let t = tx
            .stream(1.0, |u| std::f32::consts::PI * (1.0 - 0.3 * u as f32))
            .await;
        (tx, t)
    });
    tokio::time::sleep(Duration::from_millis(1200)).await;
    let (mut tx, _) = sweep.await.unwrap();
    let moving_before = states_since(&log, d).iter().any(|(_, st)| st.flags.moving);
    assert!(moving_before, "the arm followed the way back");
    let p0 = Instant::now();
    tx.send(
        channel::COMMAND,
        Message::Instruction(Instruction::simple(Op::Pause)),
    )
    .await;
    let p1 = Instant::now();
    tx.stream(1.0, |u| std::f32::consts::PI * (0.7 - 0.5 * u as f32))
        .await;
    let after = states_since(&log, p0);
    let first_paused = after
        .iter()
        .find(|(_, st)| st.flags.paused)
        .expect("paused flag")
        .1
        .time_us;
    let settled: Vec<_> = after
        .iter()
        .filter(|(_, st)| st.time_us >= first_paused + 10_000)
        .map(|(_, st)| st.ee.position)
        .collect();
    assert!(
        settled.len() > 5,
        "states after the pause: {}",
        settled.len()
    );
    let spread = settled
        .iter()
        .map(|p| dist(*p, settled[0].map(f64::from)))
        .fold(0.0, f64::max);
    assert!(
        spread < 0.0005,
        "moved {:.2} mm after pause + one control period",
        spread * 1e3
    );
    let _ = p1;

    // Resume: it follows again; then the stream stops and the dead-man holds it.
    tx.send(
        channel::COMMAND,
        Message::Instruction(Instruction::simple(Op::Resume)),
    )
    .await;
    let r0 = Instant::now();
    tx.stream(1.0, |u| std::f32::consts::PI * (0.2 + 0.3 * u as f32))
        .await;
    let stop = Instant::now();
    let resumed = states_since(&log, r0);
    assert!(
        resumed
            .iter()
            .any(|(_, st)| st.flags.moving && !st.flags.paused),
        "moves again after resume"
    );
    assert!(
        resumed.iter().all(|(_, st)| !st.flags.deadman),
        "no dead-man while streaming"
    );
    tokio::time::sleep(Duration::from_millis(2300)).await;
    let held = states_since(&log, stop);
    let (t_dead, _) = held
        .iter()
        .find(|(_, st)| st.flags.deadman)
        .expect("dead-man flag after the stream stopped");
    let waited = t_dead.duration_since(stop);
    assert!(
        waited >= Duration::from_millis(400) && waited <= Duration::from_millis(2000),
        "dead-man after {waited:?}"
    );
    let tail: Vec<_> = held
        .iter()
        .filter(|(t, _)| *t > *t_dead + Duration::from_millis(50))
        .collect();
    assert!(
        tail.iter()
            .all(|(_, st)| st.flags.deadman && st.flags.holding)
    );
    let spread = tail
        .iter()
        .map(|(_, st)| dist(st.ee.position, tail[0].1.ee.position.map(f64::from)))
        .fold(0.0, f64::max);
    assert!(spread < 0.0005, "moved {:.2} mm while held", spread * 1e3);
    let api = s.hub.robots();
    assert_eq!(api[0].status, "deadman");
    assert!(
        s.hub
            .metrics
            .motion_targets
            .load(std::sync::atomic::Ordering::Relaxed)
            > 300
    );
    assert!(s.hub.metrics.relay_latency.count() > 300);
    reader.abort();
    s.shutdown().await;
}
