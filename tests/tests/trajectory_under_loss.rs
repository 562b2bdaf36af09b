//! (b) A streamed hand trajectory (the paper's semicircle, r = 100 mm) reaches the UDP
//! robot through 5 % loss in bursts of at most N0 = 3 packets, and the arm follows it
//! within a stated tolerance.

use std::time::Duration;

use farhand_protocol::netsim::LinkParams;
use farhand_tests::operator::semicircle::{self, palm};
use farhand_tests::operator::{HandClock, Operator};
use farhand_tests::rig::{ROBOT, Rig};
use farhand_tests::server::TOKEN;
use tokio::time::Instant;

/// Hand frame rate, Hz.
const HZ: f64 = 60.0;
/// Time to trace the semicircle, seconds (about 105 mm/s, a human pace).
const TRACE_S: f64 = 3.0;
/// Largest loss burst (the paper's N0 for trajectory tracking).
const N0: u32 = 3;
/// Tolerated RMS distance of the tool from the path while tracing, metres.
const RMS_TOL: f64 = 2e-3;
/// Tolerated largest distance from the path while tracing, metres.
const MAX_TOL: f64 = 8e-3;
/// Tolerated distance from the final point after a short hold, metres.
const END_TOL: f64 = 2e-3;

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    semicircle::distance(&[b], a)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn semicircle_is_followed_at_five_percent_bursty_loss() {
    let rig = Rig::start(500, 3).await.expect("rig");
    let mut op = Operator::connect(rig.server.http, TOKEN, ROBOT)
        .await
        .expect("operator");
    rig.follow().await.expect("following");
    // The path in the robot frame, densely sampled.
    let path = semicircle::path();
    rig.impair(LinkParams {
        loss: 0.05,
        burst: 2.0,
        max_burst: N0,
        ..LinkParams::default()
    })
    .expect("impair");
    let mut clock = HandClock::new(HZ);
    // Lead-in: hold at the start point until the arm is there (bounded).
    clock
        .hold(&mut op, palm(0.0), (1.5 * HZ) as usize)
        .await
        .expect("send");
    let start_err = dist(rig.robot.last().expect("sample").ee, path[0]);
    assert!(
        start_err < 3e-3,
        "arm not at the start point: {start_err} m"
    );
    let trace_start = Instant::now();
    // The hand is where it is at each frame's capture time (a tick the runtime skipped is a
    // longer step, as for a real hand); the trace ends at the end point.
    let mut start_us = None;
    let mut sent = 0usize;
    loop {
        let t = clock.next().await;
        sent += 1;
        let since = (t - *start_us.get_or_insert(t)) as f64 * 1e-6;
        let theta = std::f64::consts::PI * (since / TRACE_S).min(1.0);
        op.hand(palm(theta), t).await.expect("send");
        if since >= TRACE_S {
            break;
        }
    }
    let trace_end = Instant::now();
    clock
        .hold(&mut op, palm(std::f64::consts::PI), (0.5 * HZ) as usize)
        .await
        .expect("send");
    let log = rig.robot.snapshot();
    let errs: Vec<f64> = log
        .samples
        .iter()
        .filter(|s| s.at >= trace_start && s.at <= trace_end)
        .map(|s| semicircle::distance(&path, s.ee))
        .collect();
    let end_err = dist(log.samples.last().expect("sample").ee, path[path.len() - 1]);
    let targets = log
        .targets
        .iter()
        .filter(|(t, _)| *t >= trace_start && *t <= trace_end + Duration::from_millis(100))
        .count();
    let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len().max(1) as f64).sqrt();
    let max = errs.iter().copied().fold(0.0, f64::max);
    let c = rig.proxy.counters().to_client;
    eprintln!(
        "semicircle r=100 mm, {HZ} Hz, {TRACE_S} s, loss 5 % bursts <= {N0}: proxy lost {} of {} to the robot; \
         targets during trace {targets} of {}; path error rms {:.2} mm max {:.2} mm over {} samples; end error {:.2} mm",
        c.lost,
        c.received,
        sent,
        rms * 1e3,
        max * 1e3,
        errs.len(),
        end_err * 1e3
    );
    assert!(
        c.lost > 0,
        "the link lost nothing: the test did not test loss"
    );
    assert!(
        errs.len() as f64 >= TRACE_S * 80.0,
        "too few samples: {}",
        errs.len()
    );
    assert!(rms <= RMS_TOL, "rms {rms} m");
    assert!(max <= MAX_TOL, "max {max} m");
    assert!(end_err <= END_TOL, "end {end_err} m");
    assert!(
        !rig.robot.last().expect("sample").deadman,
        "dead-man tripped at 5 % loss"
    );
    op.close().await;
}
