//! Load: N operators stream 90 Hz hand frames (palm and 25 joints) to N robots through one
//! server, against a minimal WebSocket relay that carries frames of the same size at the
//! same rate between N publishers and N subscribers, measured in the same run.
//!
//! Per level and system: frames sent, delivered (a motion target for a hand frame, a relayed
//! frame for the baseline), latency p50/p99 (sent -> received by the robot / subscriber), and
//! the server's CPU per hand frame: the time its runtime threads spent on a CPU
//! (`/proc/self/task/*/schedstat`) over the measured window, divided by the frames sent in
//! it. The server runs on a runtime of its own (one worker thread, as is the peers'
//! runtime), so on this 2-core machine each has a core; what the server does per frame
//! (decode, session, filters, hand-shape LSTM, hub, session, encode) is compared with what a
//! relay that only forwards bytes does.
//!
//! Run: `cargo bench -p farhand-server --bench load [-- --pairs 1,8,32 --seconds 5 --json]`.

mod common;

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::{Peer, hello};
use farhand_protocol::message::{HAND_JOINTS, Hand, HandFrame, Role};
use farhand_protocol::{Message, channel};
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message as WsMessage;

/// Hand frame period (90 Hz).
const PERIOD: Duration = Duration::from_micros(11_111);
/// Robot state period (30 Hz).
const STATE_PERIOD: Duration = Duration::from_micros(33_333);
/// Time from the last connection to the start of the measured window.
const WARMUP: Duration = Duration::from_secs(1);
/// Prefix of the server runtime's thread names.
const SERVER_THREADS: &str = "farhand-srv";

/// What one system did at one level.
#[derive(Debug, Clone, serde::Serialize)]
struct Run {
    system: &'static str,
    pairs: usize,
    sent: u64,
    delivered: u64,
    p50_us: f64,
    p99_us: f64,
    server_cpu_us_per_frame: f64,
}

/// The measured window and what was seen in it.
#[derive(Debug, Default)]
struct Samples {
    window: Mutex<Option<(Instant, Instant)>>,
    latencies_us: Mutex<Vec<f64>>,
    sent: std::sync::atomic::AtomicU64,
}

impl Samples {
    fn in_window(&self, t: Instant) -> bool {
        let w = *self.window.lock().unwrap();
        w.is_some_and(|(a, b)| t >= a && t < b)
    }
    fn sent(&self, at: Instant) {
        if self.in_window(at) {
            self.sent.fetch_add(1, Relaxed);
        }
    }
    fn received(&self, sent_at: Instant) {
        if self.in_window(sent_at) {
            let us = sent_at.elapsed().as_secs_f64() * 1e6;
            self.latencies_us.lock().unwrap().push(us);
        }
    }
}

/// CPU time of the server runtime's threads so far, nanoseconds (`None` without Linux's
/// per-thread schedstat).
fn server_cpu_ns() -> Option<u64> {
    let mut total = 0;
    let mut threads = 0;
    let tasks = std::fs::read_dir("/proc/self/task").ok()?;
    for t in tasks.flatten() {
        let comm = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default();
        if !comm.starts_with(SERVER_THREADS) {
            continue;
        }
        let stat = std::fs::read_to_string(t.path().join("schedstat")).ok()?;
        total += stat.split_whitespace().next()?.parse::<u64>().ok()?;
        threads += 1;
    }
    (threads > 0).then_some(total)
}

/// An open right hand around `palm` (25 joints in WebXR order: wrist, then each finger
/// from its metacarpal to its tip).
fn hand_frame(time_us: u64, palm: [f32; 3]) -> HandFrame {
    let mut joints = [[0.0f32; 3]; HAND_JOINTS];
    for (j, p) in joints.iter_mut().enumerate() {
        let (finger, k) = if j == 0 {
            (2, 0)
        } else {
            ((j - 1) / 5, (j - 1) % 5)
        };
        *p = [
            palm[0] + 0.02 * (finger as f32 - 2.0),
            palm[1] + 0.01 * k as f32,
            palm[2] - 0.02 * k as f32,
        ];
    }
    HandFrame {
        joints: Some(Box::new(joints)),
        ..HandFrame::palm_only(Hand::Right, time_us, palm)
    }
}

/// Runs one level through Farhand: `pairs` robots and operators, one operator per robot.
async fn farhand(
    server: tokio::runtime::Handle,
    pairs: usize,
    seconds: f64,
    samples: Arc<Samples>,
    stop: Arc<AtomicBool>,
) {
    // The server's sockets and tasks belong to the server runtime.
    let (addr, _server) = server
        .spawn(common::start_server(2 * pairs + 8))
        .await
        .unwrap();
    let epoch = Instant::now();
    let mut tasks = Vec::new();
    for i in 0..pairs {
        let robot_id = format!("arm-{i}");
        let mut robot = Peer::welcomed(
            format!("ws://{addr}/ws/robot"),
            hello(Role::Robot, &robot_id),
        )
        .await;
        robot
            .send(
                channel::STATE,
                Message::RobotState(common::following_state()),
            )
            .await;
        let mut op = Peer::welcomed(
            format!("ws://{addr}/ws/operator"),
            hello(Role::Operator, &format!("op-{i}")),
        )
        .await;
        op.claim(&robot_id).await;
        // Capture times sent, for the robot to find the send time of each target.
        let sent_at: Arc<Mutex<VecDeque<(u64, Instant)>>> = Arc::default();
        let (s, st, log) = (samples.clone(), stop.clone(), sent_at.clone());
        tasks.push(tokio::spawn(async move {
            let mut tick = tokio::time::interval(PERIOD);
            let mut k = 0u64;
            while !st.load(Relaxed) {
                tokio::select! {
                    _ = tick.tick() => {
                        // Bundles code capture times in 100 us steps.
                        let t_us = epoch.elapsed().as_micros() as u64 / 100 * 100;
                        let a = k as f32 * 0.01 + i as f32;
                        let palm = [0.05 * a.cos(), 1.2, -0.4 + 0.05 * a.sin()];
                        let now = Instant::now();
                        {
                            let mut l = log.lock().unwrap();
                            l.push_back((t_us, now));
                            if l.len() > 512 {
                                l.pop_front();
                            }
                        }
                        s.sent(now);
                        op.send(channel::HAND, Message::HandFrame(hand_frame(t_us, palm))).await;
                        k += 1;
                    }
                    _ = op.next() => {}
                }
            }
        }));
        let (s, st) = (samples.clone(), stop.clone());
        tasks.push(tokio::spawn(async move {
            let mut tick = tokio::time::interval(STATE_PERIOD);
            while !st.load(Relaxed) {
                tokio::select! {
                    _ = tick.tick() => {
                        robot.send(channel::STATE, Message::RobotState(common::following_state())).await;
                    }
                    msgs = robot.next() => {
                        for m in msgs {
                            let Message::MotionTarget(mt) = m else { continue };
                            let at = {
                                let mut l = sent_at.lock().unwrap();
                                while l.front().is_some_and(|(t, _)| *t + 100 < mt.time_us) {
                                    l.pop_front();
                                }
                                l.front().filter(|(t, _)| t.abs_diff(mt.time_us) <= 100).map(|(_, at)| *at)
                            };
                            if let Some(at) = at {
                                s.received(at);
                            }
                        }
                    }
                }
            }
        }));
    }
    measure(seconds, &samples).await;
    stop.store(true, Relaxed);
    for t in tasks {
        let _ = tokio::time::timeout(Duration::from_secs(2), t).await;
    }
}

/// Opens the window after the warm-up, waits it out and a little more for the last frames.
async fn measure(seconds: f64, samples: &Samples) {
    tokio::time::sleep(WARMUP).await;
    let a = Instant::now();
    *samples.window.lock().unwrap() = Some((a, a + Duration::from_secs_f64(seconds)));
    tokio::time::sleep(Duration::from_secs_f64(seconds) + Duration::from_millis(300)).await;
}

type RelayMap = Arc<Mutex<std::collections::HashMap<String, tokio::sync::mpsc::Sender<Vec<u8>>>>>;

/// The baseline server: the first message of a connection is `pub N` or `sub N`; every
/// binary message of publisher N goes to subscriber N (dropped when its queue is full).
async fn minimal_relay() -> std::net::SocketAddr {
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = l.local_addr().unwrap();
    let subs: RelayMap = Arc::default();
    tokio::spawn(async move {
        while let Ok((s, _)) = l.accept().await {
            let _ = s.set_nodelay(true);
            let subs = subs.clone();
            tokio::spawn(async move {
                let Ok(mut ws) =
                    tokio_tungstenite::accept_async_with_config(s, Some(common::ws_config())).await
                else {
                    return;
                };
                let Some(Ok(WsMessage::Text(who))) = ws.next().await else {
                    return;
                };
                if let Some(id) = who.strip_prefix("sub ") {
                    let (tx, mut rx) = tokio::sync::mpsc::channel::<Vec<u8>>(256);
                    subs.lock().unwrap().insert(id.to_string(), tx);
                    while let Some(b) = rx.recv().await {
                        if ws.send(WsMessage::Binary(b.into())).await.is_err() {
                            return;
                        }
                    }
                } else if let Some(id) = who.strip_prefix("pub ") {
                    while let Some(Ok(m)) = ws.next().await {
                        if let WsMessage::Binary(b) = m {
                            let tx = subs.lock().unwrap().get(id).cloned();
                            if let Some(tx) = tx {
                                let _ = tx.try_send(b.to_vec());
                            }
                        }
                    }
                }
            });
        }
    });
    addr
}

/// A connection to the minimal relay that has said who it is (`pub N` or `sub N`).
async fn relay_peer(addr: std::net::SocketAddr, who: &str) -> common::Ws {
    let mut ws = common::ws_connect(format!("ws://{addr}/")).await;
    ws.send(WsMessage::Text(who.into())).await.unwrap();
    ws
}

/// Runs one level through the minimal relay with frames of `frame_bytes`.
async fn baseline(
    addr: std::net::SocketAddr,
    pairs: usize,
    frame_bytes: usize,
    seconds: f64,
    samples: Arc<Samples>,
    stop: Arc<AtomicBool>,
) {
    let epoch = Instant::now();
    let mut tasks = Vec::new();
    for i in 0..pairs {
        let mut sub = relay_peer(addr, &format!("sub {i}")).await;
        let mut publ = relay_peer(addr, &format!("pub {i}")).await;
        let (s, st) = (samples.clone(), stop.clone());
        tasks.push(tokio::spawn(async move {
            let mut tick = tokio::time::interval(PERIOD);
            let mut frame = vec![0u8; frame_bytes.max(8)];
            while !st.load(Relaxed) {
                tick.tick().await;
                let now = Instant::now();
                let ns = now.duration_since(epoch).as_nanos() as u64;
                frame[..8].copy_from_slice(&ns.to_le_bytes());
                s.sent(now);
                if publ
                    .send(WsMessage::Binary(frame.clone().into()))
                    .await
                    .is_err()
                {
                    return;
                }
            }
        }));
        let (s, st) = (samples.clone(), stop.clone());
        tasks.push(tokio::spawn(async move {
            while !st.load(Relaxed) {
                let Ok(Some(Ok(WsMessage::Binary(b)))) =
                    tokio::time::timeout(Duration::from_millis(200), sub.next()).await
                else {
                    continue;
                };
                let ns = u64::from_le_bytes(b[..8].try_into().unwrap());
                s.received(epoch + Duration::from_nanos(ns));
            }
        }));
    }
    measure(seconds, &samples).await;
    stop.store(true, Relaxed);
    for t in tasks {
        let _ = tokio::time::timeout(Duration::from_secs(2), t).await;
    }
}

fn pct(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Runs `level` on the peers' runtime (the server side runs on its own) and takes the
/// server's CPU time over the samples' window.
fn run_level(
    system: &'static str,
    pairs: usize,
    peers_rt: &tokio::runtime::Runtime,
    level: impl Future<Output = ()>,
    samples: &Samples,
) -> Run {
    let cpu0 = std::cell::Cell::new(None::<Option<u64>>);
    let cpu = std::cell::Cell::new(None::<u64>);
    peers_rt.block_on(async {
        // The CPU window follows the samples' window.
        let watch = async {
            loop {
                tokio::time::sleep(Duration::from_millis(5)).await;
                let w = *samples.window.lock().unwrap();
                if let Some((a, b)) = w {
                    if cpu0.get().is_none() && Instant::now() >= a {
                        cpu0.set(Some(server_cpu_ns()));
                    }
                    if Instant::now() >= b {
                        let start = cpu0.get().flatten();
                        cpu.set(start.zip(server_cpu_ns()).map(|(a, b)| b.saturating_sub(a)));
                        break;
                    }
                }
            }
        };
        tokio::join!(level, watch);
    });
    let mut lat = samples.latencies_us.lock().unwrap().clone();
    let sent = samples.sent.load(Relaxed);
    Run {
        system,
        pairs,
        sent,
        delivered: lat.len() as u64,
        p50_us: pct(&mut lat, 0.5),
        p99_us: pct(&mut lat, 0.99),
        // NaN (null in the JSON) where the CPU time could not be read.
        server_cpu_us_per_frame: cpu
            .get()
            .map_or(f64::NAN, |ns| ns as f64 / 1e3 / sent.max(1) as f64),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let json = args.iter().any(|a| a == "--json");
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let levels: Vec<usize> = value("--pairs")
        .unwrap_or_else(|| "1,8,32".into())
        .split(',')
        .map(|v| {
            v.trim()
                .parse()
                .expect("--pairs: numbers separated by commas")
        })
        .collect();
    let seconds: f64 = value("--seconds")
        .map(|v| v.parse().expect("--seconds: a number"))
        .unwrap_or(5.0);
    let server_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name(SERVER_THREADS)
        .enable_all()
        .build()
        .unwrap();
    let peers_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("bench-peers")
        .enable_all()
        .build()
        .unwrap();
    // One frame's size on the wire, for the baseline's frames.
    let frame_bytes = {
        let mut w = farhand_server::wire::Wire::new(tokio::time::Instant::now());
        w.send(
            channel::HAND,
            Message::HandFrame(hand_frame(0, [0.0, 1.2, -0.4])),
        )
        .unwrap();
        w.transmit().first().map_or(200, Vec::len)
    };
    let relay_addr = server_rt.block_on(minimal_relay());
    let mut runs = Vec::new();
    for &pairs in &levels {
        for system in ["minimal-relay", "farhand"] {
            let samples = Arc::new(Samples::default());
            let stop = Arc::new(AtomicBool::new(false));
            let run = if system == "farhand" {
                let (s, st) = (samples.clone(), stop.clone());
                run_level(
                    system,
                    pairs,
                    &peers_rt,
                    farhand(server_rt.handle().clone(), pairs, seconds, s, st),
                    &samples,
                )
            } else {
                let (s, st) = (samples.clone(), stop.clone());
                run_level(
                    system,
                    pairs,
                    &peers_rt,
                    baseline(relay_addr, pairs, frame_bytes, seconds, s, st),
                    &samples,
                )
            };
            if !json {
                eprintln!("{run:?}");
            }
            runs.push(run);
        }
    }
    if json {
        println!(
            "{}",
            serde_json::json!({
                "frame_bytes": frame_bytes,
                "hz": 90,
                "seconds": seconds,
                "runs": runs,
            })
        );
        return;
    }
    println!(
        "{seconds} s per level, 90 Hz per operator, {frame_bytes}-byte frames; the server on one core"
    );
    println!(
        "{:<14} {:>6} {:>8} {:>10} {:>9} {:>9} {:>14}",
        "system", "pairs", "sent", "delivered", "p50 (us)", "p99 (us)", "CPU/frame (us)"
    );
    for r in &runs {
        println!(
            "{:<14} {:>6} {:>8} {:>10} {:>9.0} {:>9.0} {:>14.1}",
            r.system, r.pairs, r.sent, r.delivered, r.p50_us, r.p99_us, r.server_cpu_us_per_frame
        );
    }
    for pair in runs.chunks(2) {
        if let [b, f] = pair {
            println!(
                "{} pairs: farhand / minimal relay: p50 {:.2}x, p99 {:.2}x, CPU per frame {:.1}x",
                f.pairs,
                f.p50_us / b.p50_us,
                f.p99_us / b.p99_us,
                f.server_cpu_us_per_frame / b.server_cpu_us_per_frame
            );
        }
    }
}
