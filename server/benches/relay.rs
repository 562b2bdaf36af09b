//! Relay latency: operator hand frame -> server pipeline + hub -> robot motion target,
//! against a loopback WebSocket echo round trip measured in the same run (both are two
//! WebSocket hops between tasks of one process). Both bench peers run protocol sessions
//! with Nagle off, as live peers do; a third row runs the relay with the server serving
//! TLS (`--tls-cert`), both hops `wss://`. Run: `cargo bench -p farhand-server --bench
//! relay` (add `-- --json` for JSON).

use std::time::{Duration, Instant};

use farhand_protocol::message::{Hand, HandFrame, Role};
use farhand_protocol::{Message, channel};
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message as WsMessage;

mod common;

use common::{Peer, hello};

const N: usize = 3000;
const WARMUP: usize = 200;
const GAP: Duration = Duration::from_micros(1500);

fn pct(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

async fn echo_baseline() -> Vec<f64> {
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = l.local_addr().unwrap();
    tokio::spawn(async move {
        let (s, _) = l.accept().await.unwrap();
        let mut ws = tokio_tungstenite::accept_async_with_config(s, Some(common::ws_config()))
            .await
            .unwrap();
        while let Some(Ok(m)) = ws.next().await {
            if m.is_binary() {
                ws.send(m).await.unwrap();
            }
        }
    });
    let mut ws = common::ws_connect(format!("ws://{addr}/")).await;
    let payload = vec![7u8; 50];
    let mut out = Vec::with_capacity(N);
    for i in 0..N + WARMUP {
        let t = Instant::now();
        ws.send(WsMessage::Binary(payload.clone().into()))
            .await
            .unwrap();
        let _ = ws.next().await.unwrap().unwrap();
        if i >= WARMUP {
            out.push(t.elapsed().as_secs_f64() * 1e6);
        }
        tokio::time::sleep(GAP).await;
    }
    out
}

async fn relay(tls: bool) -> Vec<f64> {
    let (addr, _server) = common::start_server_with(64, tls).await;
    let base = if tls {
        format!("wss://localhost:{}", addr.port())
    } else {
        format!("ws://{addr}")
    };
    let mut robot =
        Peer::welcomed(format!("{base}/ws/robot"), hello(Role::Robot, "bench-arm")).await;
    let st = common::following_state();
    robot
        .send(channel::STATE, Message::RobotState(st.clone()))
        .await;
    let mut op = Peer::welcomed(
        format!("{base}/ws/operator"),
        hello(Role::Operator, "bench-op"),
    )
    .await;
    op.claim("bench-arm").await;
    // The operator's incoming side (state, stats) is drained (and acknowledged) in the
    // background; hand frames go in through a queue.
    let (hand_tx, mut hand_rx) = tokio::sync::mpsc::channel::<Message>(16);
    tokio::spawn(async move {
        loop {
            tokio::select! {
                m = hand_rx.recv() => match m {
                    Some(m) => op.send(channel::HAND, m).await,
                    None => return,
                },
                _ = op.next() => {}
            }
        }
    });
    let mut out = Vec::with_capacity(N);
    for i in 0..N + WARMUP {
        // 90 Hz capture times (bundles code time deltas in 100 µs steps).
        let h = HandFrame::palm_only(Hand::Right, i as u64 * 11_111, [0.0, 1.2, -0.4]);
        if i % 100 == 0 {
            // A robot reports state continuously; it also keeps the session alive.
            robot
                .send(channel::STATE, Message::RobotState(st.clone()))
                .await;
        }
        let t = Instant::now();
        hand_tx.send(Message::HandFrame(h)).await.unwrap();
        'wait: loop {
            for m in robot.next().await {
                match m {
                    Message::Bye { reason, text } => {
                        panic!("robot got bye at sample {i}: {reason} {text}")
                    }
                    Message::MotionTarget(mt) if mt.time_us.abs_diff(i as u64 * 11_111) < 100 => {
                        break 'wait;
                    }
                    _ => {}
                }
            }
        }
        if i >= WARMUP {
            out.push(t.elapsed().as_secs_f64() * 1e6);
        }
        tokio::time::sleep(GAP).await;
    }
    out
}

fn main() {
    let json = std::env::args().any(|a| a == "--json");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let (mut echo, mut rel, mut tls) =
        rt.block_on(async { (echo_baseline().await, relay(false).await, relay(true).await) });
    let (e50, e99) = (pct(&mut echo, 0.5), pct(&mut echo, 0.99));
    let (r50, r99) = (pct(&mut rel, 0.5), pct(&mut rel, 0.99));
    let (t50, t99) = (pct(&mut tls, 0.5), pct(&mut tls, 0.99));
    if json {
        println!(
            "{}",
            serde_json::json!({
                "samples": N,
                "echo_rtt_us": {"p50": e50, "p99": e99},
                "relay_us": {"p50": r50, "p99": r99},
                "ratio_p50": r50 / e50,
                "ratio_p99": r99 / e99,
                "relay_tls_us": {"p50": t50, "p99": t99},
                "tls_added_p50_us": t50 - r50,
            })
        );
    } else {
        println!("{N} samples each, 50-byte echo vs hand frame -> motion target");
        println!("{:<38} {:>9} {:>9}", "", "p50 (us)", "p99 (us)");
        println!(
            "{:<38} {:>9.0} {:>9.0}",
            "loopback WS echo round trip", e50, e99
        );
        println!(
            "{:<38} {:>9.0} {:>9.0}",
            "relay operator -> server -> robot", r50, r99
        );
        println!("{:<38} {:>9.2} {:>9.2}", "ratio", r50 / e50, r99 / e99);
        println!(
            "{:<38} {:>9.0} {:>9.0}",
            "the same relay over TLS (wss://)", t50, t99
        );
    }
}
