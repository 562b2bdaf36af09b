//! One end of the kernel-impaired link test (`tests/tests/kernel_impaired_link.rs`), which
//! starts it inside a network namespace it created:
//!
//! ```text
//!   farhand-netns-peer server --bind IP      the in-process test server, UDP on IP:0
//!   farhand-netns-peer robot --server ADDR   the suite's UDP robot, connected to ADDR
//! ```
//!
//! It answers one JSON line on stdout when it is ready, then one JSON line per command read
//! from stdin (`{"error": "..."}` when a command fails). It exits on `quit`, at the end of its
//! input, or after `--max-s` seconds, whichever comes first.
//!
//! Server commands: `wait-robot` (until the robot's first state arrives, at most 10 s),
//! `instruct <text>` (the REST instruction path), `metrics` (a few `farhand_*` counters),
//! `lead-in` (a scripted WebSocket operator, the same one each time, says `follow` and holds
//! the palm at the start of the semicircle at 60 Hz, for at least 1.5 s and until the server
//! sees the arm following there; its answer says how long that took), `trace <seconds>` (it traces
//! the semicircle, then holds the end for 0.5 s). Robot commands: `settled` (the end effector once the arm has been still
//! for 200 ms, at most 10 s), `log` (the instructions executed, in order, and the frame
//! counters), `mark` (remembers now), `path-error` (RMS and largest distance of the end
//! effector from the semicircle since the mark, the end error, and the median and 95th
//! percentile of the motion targets' delay from the operator's capture to their arrival).

use std::net::{IpAddr, SocketAddr};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result, anyhow};
use clap::{Parser, Subcommand};
use farhand_server::seal::SealMode;
use farhand_tests::operator::{Operator, semicircle};
use farhand_tests::rig::ROBOT;
use farhand_tests::robot::{UdpRobot, UdpRobotConfig};
use farhand_tests::server::{TOKEN, TestServer, test_config, wait_for};
use serde_json::{Value, json};
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::time::{Instant, MissedTickBehavior, interval};

/// Dead-man timeout of the server and robot (ms).
const DEADMAN_MS: u64 = 500;

#[derive(Debug, Parser)]
#[command(about = "One end of the kernel-impaired link test")]
struct Cli {
    /// Exit after this many seconds whatever happens (1..=600).
    #[arg(long, default_value_t = 120)]
    max_s: u64,
    #[command(subcommand)]
    role: Role,
}

#[derive(Debug, Subcommand)]
enum Role {
    /// The test server (HTTP on 127.0.0.1, UDP robots on `--bind`).
    Server {
        /// Address of the UDP robot transport (port chosen by the system).
        #[arg(long)]
        bind: IpAddr,
    },
    /// The suite's UDP robot.
    Robot {
        /// The server's UDP address.
        #[arg(long)]
        server: SocketAddr,
    },
}

fn say(v: &Value) {
    println!("{v}");
}

fn answer(r: Result<Value>) {
    match r {
        Ok(v) => say(&v),
        Err(e) => say(&json!({ "error": format!("{e:#}") })),
    }
}

async fn lines(mut on_line: impl AsyncFnMut(&str, &str) -> Option<Result<Value>>) {
    let mut input = BufReader::new(tokio::io::stdin()).lines();
    while let Ok(Some(line)) = input.next_line().await {
        let line = line.trim();
        let (cmd, rest) = line.split_once(' ').unwrap_or((line, ""));
        if cmd == "quit" {
            break;
        }
        match on_line(cmd, rest).await {
            Some(r) => answer(r),
            None => answer(Err(anyhow!("unknown command {cmd:?}"))),
        }
    }
}

/// Microseconds since the Unix epoch, modulo 2^48 (the width of the wire's time fields).
/// Both peers run on one host, so this clock is shared: the operator stamps its hand frames
/// with it and the robot tells how long each motion target took from capture to arrival.
#[allow(clippy::disallowed_methods)]
fn wall_us() -> u64 {
    let d = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    u64::try_from(d.as_micros()).unwrap_or(0) & WIRE_TIME_MASK
}

/// The wire's time fields are 48 bits wide.
const WIRE_TIME_MASK: u64 = (1 << 48) - 1;

/// Hand frame rate of the scripted operator (Hz).
const HAND_HZ: f64 = 60.0;

/// Holds the palm at the start of the semicircle, at [`HAND_HZ`], for at least
/// [`LEAD_IN_MIN_S`] and until the server has seen the arm following, within
/// [`AT_START_M`] of the start, for [`AT_START_FOR`] hand frames in a row: the follow
/// instruction is reliable but may need retransmissions over a lossy link, and the arm may
/// start far from the path. Gives up after [`LEAD_IN_MAX_S`]. Returns the seconds it took.
async fn lead_in(s: &TestServer, op: &mut Operator) -> Result<f64> {
    let start = semicircle::path()[0];
    let began = Instant::now();
    let mut tick = interval(Duration::from_secs_f64(1.0 / HAND_HZ));
    tick.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut there = 0;
    let mut last = None;
    loop {
        tick.tick().await;
        op.hand(semicircle::palm(0.0), wall_us()).await?;
        let secs = began.elapsed().as_secs_f64();
        if let Some(r) = s.robot_view(ROBOT) {
            let ee = r.ee_mm.map(|v| f64::from(v) / 1e3);
            let off = semicircle::distance(&[start], ee);
            there = if r.status == "following" && off <= AT_START_M {
                there + 1
            } else {
                0
            };
            last = Some((r.status, off));
        }
        if there >= AT_START_FOR && secs >= LEAD_IN_MIN_S {
            return Ok(secs);
        }
        if secs >= LEAD_IN_MAX_S {
            return Err(anyhow!(
                "the arm did not reach the start in {LEAD_IN_MAX_S} s (last seen: {last:?})"
            ));
        }
    }
}

/// Shortest lead-in (s).
const LEAD_IN_MIN_S: f64 = 1.5;
/// Longest lead-in (s).
const LEAD_IN_MAX_S: f64 = 10.0;
/// How near the start the arm must be (m).
const AT_START_M: f64 = 0.5e-3;
/// For how many hand frames in a row (1/6 s at 60 Hz).
const AT_START_FOR: u32 = 10;

/// Streams `theta(u)` for `secs` at [`HAND_HZ`] (`u` from 0 to 1).
async fn stream(op: &mut Operator, secs: f64, theta: impl Fn(f64) -> f64) -> Result<()> {
    let mut tick = interval(Duration::from_secs_f64(1.0 / HAND_HZ));
    tick.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let n = (secs * HAND_HZ) as usize;
    for i in 0..=n {
        tick.tick().await;
        op.hand(
            semicircle::palm(theta(i as f64 / n.max(1) as f64)),
            wall_us(),
        )
        .await?;
    }
    Ok(())
}

async fn server(bind: IpAddr) -> Result<()> {
    let mut cfg = test_config(DEADMAN_MS);
    cfg.udp = Some(SocketAddr::new(bind, 0));
    let s = TestServer::start(cfg).await?;
    say(&json!({ "udp": s.udp.to_string() }));
    let mut op: Option<Operator> = None;
    lines(async |cmd: &str, rest: &str| -> Option<Result<Value>> {
        Some(match cmd {
            "lead-in" => {
                let r = async {
                    let mut o = match op.take() {
                        Some(o) => o,
                        None => Operator::connect(s.http, TOKEN, ROBOT).await?,
                    };
                    s.instruct(ROBOT, "follow").await?;
                    let took = lead_in(&s, &mut o).await;
                    op = Some(o);
                    took.map(|secs| json!({ "ok": true, "secs": secs }))
                };
                r.await
            }
            "trace" => match (op.as_mut(), rest.parse::<f64>()) {
                (Some(o), Ok(secs)) if (0.5..=30.0).contains(&secs) => {
                    let r = async {
                        stream(o, secs, |u| std::f64::consts::PI * u).await?;
                        stream(o, 0.5, |_| std::f64::consts::PI).await?;
                        Ok(json!({ "ok": true }))
                    };
                    r.await
                }
                (None, _) => Err(anyhow!("trace needs a lead-in first")),
                _ => Err(anyhow!("trace takes seconds in 0.5..=30, got {rest:?}")),
            },
            "wait-robot" => wait_for("robot state", Duration::from_secs(10), || {
                s.robot_view(ROBOT).filter(|r| r.state_age_ms.is_some())
            })
            .await
            .map(|_| json!({ "ok": true })),
            "instruct" => s
                .instruct(ROBOT, rest)
                .await
                .map(|()| json!({ "ok": true })),
            "metrics" => {
                let mut m = serde_json::Map::new();
                for name in [
                    "farhand_crc_failures_total",
                    "farhand_retransmissions_total",
                    "farhand_paced_motion_targets_total",
                ] {
                    match s.metric(name).await {
                        Ok(v) => {
                            m.insert(name.into(), json!(v));
                        }
                        Err(e) => return Some(Err(e)),
                    }
                }
                Ok(Value::Object(m))
            }
            _ => return None,
        })
    })
    .await;
    if let Some(o) = op {
        o.close().await;
    }
    s.shutdown().await;
    Ok(())
}

async fn robot(server: SocketAddr) -> Result<()> {
    let r = UdpRobot::connect(UdpRobotConfig {
        server,
        token: TOKEN.into(),
        robot_id: ROBOT.into(),
        deadman: Duration::from_millis(DEADMAN_MS),
        state_hz: 30.0,
        // The test compares the kernel's rewrites with the CRC failures the server counts:
        // under encryption the CRC is not readable, so this link is authenticated only.
        seal: SealMode::Authenticated,
    })
    .await?;
    say(&json!({ "connected": r.local.to_string() }));
    let path = semicircle::path();
    let mut mark = Instant::now();
    let (clock_at, clock_us) = (Instant::now(), wall_us());
    lines(async |cmd: &str, _rest: &str| -> Option<Result<Value>> {
        Some(match cmd {
            "mark" => {
                mark = Instant::now();
                Ok(json!({ "ok": true }))
            }
            "path-error" => {
                let l = r.snapshot();
                let since: Vec<_> = l.samples.iter().filter(|s| s.at >= mark).collect();
                let errs: Vec<f64> = since
                    .iter()
                    .map(|s| semicircle::distance(&path, s.ee))
                    .collect();
                let n = errs.len().max(1) as f64;
                let end = since
                    .last()
                    .map(|s| semicircle::distance(&path[path.len() - 1..], s.ee));
                // capture (operator) to arrival (robot) of each motion target, ms
                let mut delay: Vec<f64> = l
                    .targets
                    .iter()
                    .filter(|(t, _)| *t >= mark)
                    .map(|(t, m)| {
                        let at = clock_us + t.duration_since(clock_at).as_micros() as u64;
                        (at.wrapping_sub(m.time_us) & WIRE_TIME_MASK) as f64 / 1e3
                    })
                    .collect();
                // Where the largest error was (s after the mark), and the longest wait
                // between two arriving targets (ms).
                let worst = errs
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1.total_cmp(b.1))
                    .map(|(i, _)| since[i].at.duration_since(mark).as_secs_f64());
                let arrivals: Vec<Instant> = l
                    .targets
                    .iter()
                    .filter(|(t, _)| *t >= mark)
                    .map(|(t, _)| *t)
                    .collect();
                let max_gap_ms = arrivals
                    .windows(2)
                    .map(|w| w[1].duration_since(w[0]).as_secs_f64() * 1e3)
                    .fold(0.0, f64::max);
                delay.sort_by(f64::total_cmp);
                let q = |f: f64| delay.get(((delay.len() as f64 - 1.0) * f).round() as usize);
                Ok(json!({
                    "delay_ms_p50": q(0.5),
                    "delay_ms_p95": q(0.95),
                    "samples": errs.len(),
                    "rms_m": (errs.iter().map(|e| e * e).sum::<f64>() / n).sqrt(),
                    "max_m": errs.iter().copied().fold(0.0, f64::max),
                    "max_at_s": worst,
                    "max_gap_ms": max_gap_ms,
                    "end_m": end,
                    "deadman": since.iter().any(|s| s.deadman),
                    "targets": l.targets.iter().filter(|(t, _)| *t >= mark).count(),
                }))
            }
            "settled" => r
                .settled(Duration::from_secs(10))
                .await
                .map(|ee| json!({ "ee": ee })),
            "log" => {
                let l = r.snapshot();
                let executed: Vec<Value> = l
                    .instructions
                    .iter()
                    .map(|(_, seq, i)| json!({ "seq": seq, "instruction": i }))
                    .collect();
                Ok(json!({
                    "executed": executed,
                    "datagrams": l.datagrams,
                    "bad_frames": l.bad_frames,
                }))
            }
            _ => return None,
        })
    })
    .await;
    r.shutdown().await;
    Ok(())
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> ExitCode {
    let cli = Cli::parse();
    if !(1..=600).contains(&cli.max_s) {
        eprintln!("error: --max-s must be in 1..=600, got {}", cli.max_s);
        return ExitCode::FAILURE;
    }
    let run = async {
        match cli.role {
            Role::Server { bind } => server(bind).await.context("server"),
            Role::Robot { server: addr } => robot(addr).await.context("robot"),
        }
    };
    match tokio::time::timeout(Duration::from_secs(cli.max_s), run).await {
        Ok(Ok(())) => ExitCode::SUCCESS,
        Ok(Err(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
        Err(_) => {
            eprintln!("error: still running after {} s", cli.max_s);
            ExitCode::FAILURE
        }
    }
}
