//! (d) A blackout of a few seconds while the operator keeps moving: the robot holds
//! (dead-man) and, when the link returns, resumes from fresh data without replaying the
//! backlog of targets sent during the blackout.

use std::time::Duration;

use farhand_server::pipeline::{DEFAULT_CLIENT_ANCHOR, Registration};
use farhand_tests::operator::{HandClock, Operator};
use farhand_tests::rig::{ROBOT, Rig};
use farhand_tests::server::{TOKEN, wait_for};
use tokio::time::Instant;

const DEADMAN_MS: u64 = 300;
const BLACKOUT: Duration = Duration::from_millis(2500);
const HZ: f64 = 60.0;

fn at(dx: f64, dy: f64) -> [f32; 3] {
    let a = DEFAULT_CLIENT_ANCHOR;
    [(a[0] + dx) as f32, (a[1] + dy) as f32, a[2] as f32]
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn blackout_holds_then_resumes_from_fresh_data() {
    let rig = Rig::start(DEADMAN_MS, 5).await.expect("rig");
    let mut op = Operator::connect(rig.server.http, TOKEN, ROBOT)
        .await
        .expect("operator");
    rig.follow().await.expect("following");
    let reg = Registration::default();
    let p1 = at(0.0, 0.0);
    // Out of reach of the link, the hand goes to the operator's right (robot -y) ...
    let p2 = at(0.08, 0.0);
    // ... and then up (robot +z), where it is when the link returns.
    let p3 = at(0.0, 0.08);
    let (r1, r3) = (reg.map_point(p1), reg.map_point(p3));
    let mut clock = HandClock::new(HZ);
    clock
        .hold(&mut op, p1, (1.5 * HZ) as usize)
        .await
        .expect("send");
    let before = rig.robot.last().expect("sample");
    assert!(dist(before.ee, r1) < 2e-3, "not at p1: {:?}", before.ee);
    assert!(!before.deadman);

    rig.proxy.blackout(BLACKOUT);
    let b0 = Instant::now();
    let n = (BLACKOUT.as_secs_f64() * HZ) as usize;
    // During the blackout the hand goes out to p2, then over to p3 and rests there for
    // the last third (so the server's hand filter has settled on p3 when the link
    // returns). A robot replaying that backlog would swing out towards p2; a robot
    // resuming from fresh data goes straight from p1 up to p3. Frames are sent only
    // while the blackout surely lasts (a frame sent after it would be fresh data).
    let lerp = |a: [f32; 3], b: [f32; 3], s: f64| -> [f32; 3] {
        std::array::from_fn(|k| a[k] + (b[k] - a[k]) * s.clamp(0.0, 1.0) as f32)
    };
    let span = BLACKOUT - Duration::from_millis(40);
    let mut i = 0;
    while b0.elapsed() < span && i < 2 * n {
        let t = clock.next().await;
        let f = b0.elapsed().as_secs_f64() / span.as_secs_f64();
        let p = if f < 0.35 {
            lerp(p1, p2, f / 0.35)
        } else {
            lerp(p2, p3, (f - 0.35) / 0.3)
        };
        op.hand(p, t).await.expect("send");
        i += 1;
    }
    let last_stale_us = clock.us(Instant::now());
    wait_for("blackout end", BLACKOUT, || {
        (!rig.proxy.in_blackout()).then_some(())
    })
    .await
    .expect("blackout ends");
    let b1 = Instant::now();
    clock
        .hold(&mut op, p3, (1.5 * HZ) as usize)
        .await
        .expect("send");
    let log = rig.robot.snapshot();
    // Dead-man within its timeout plus slack, and a hold while it lasts.
    let trip = log
        .samples
        .iter()
        .find(|s| s.at >= b0 && s.deadman)
        .map(|s| s.at.duration_since(b0));
    let hold: Vec<farhand_tests::robot::Sample> = log
        .samples
        .iter()
        .filter(|s| s.at >= b0 + Duration::from_millis(DEADMAN_MS + 200) && s.at < b1)
        .copied()
        .collect();
    let drift = hold
        .iter()
        .map(|s| dist(s.ee, hold[0].ee))
        .fold(0.0, f64::max);
    let all_held = hold.iter().all(|s| s.deadman);
    // The proxy drops everything while the blackout lasts, so what the robot takes in
    // before it ends was past the proxy when it began (on a loaded machine the robot may
    // handle the last target from before the blackout a little after it started).
    // After it, no target from the blackout reaches the robot, except the last few: a
    // target sent just before the blackout ended may reach the proxy after it, and
    // carries redundant copies of the previous three (the live session repeats them in
    // every frame). Those are where the hand rested when the link returned; nothing from
    // the swing towards p2 (the first 1.6 s) may arrive.
    let link_back = b0 + BLACKOUT - Duration::from_millis(50);
    let in_flight = log
        .targets
        .iter()
        .filter(|(t, _)| *t >= b0 && *t < link_back)
        .count();
    let backlog = log
        .targets
        .iter()
        .filter(|(t, m)| *t >= link_back && m.time_us <= last_stale_us)
        .count();
    let old_backlog = log
        .targets
        .iter()
        .filter(|(t, m)| *t >= link_back && m.time_us + 500_000 <= last_stale_us)
        .count();
    let fresh = log.targets.iter().filter(|(t, _)| *t >= b1).count();
    let resume = log
        .samples
        .iter()
        .find(|s| s.at >= b1 && !s.deadman)
        .map(|s| s.at.duration_since(b1));
    // After recovery the arm goes from p1 towards p3 and never towards p2 (robot -y).
    let side = log
        .samples
        .iter()
        .filter(|s| s.at >= b1)
        .map(|s| (s.ee[1] - r1[1]).abs())
        .fold(0.0, f64::max);
    let end = log.samples.last().expect("sample").ee;
    eprintln!(
        "blackout {BLACKOUT:?}: dead-man after {trip:?}, hold drift {:.3} mm over {} samples, \
         targets taken in during it {in_flight}, backlog targets delivered after it {backlog} \
         ({old_backlog} older than 500 ms), fresh targets {fresh}, resumed after {resume:?}, \
         sideways {:.2} mm, end error {:.2} mm, proxy blackout drops {:?}",
        drift * 1e3,
        hold.len(),
        side * 1e3,
        dist(end, r3) * 1e3,
        (
            rig.proxy.counters().to_upstream.blackout_drops,
            rig.proxy.counters().to_client.blackout_drops
        )
    );
    let trip = trip.expect("dead-man never tripped");
    assert!(
        trip <= Duration::from_millis(DEADMAN_MS + 200),
        "dead-man after {trip:?}"
    );
    assert!(hold.len() > 100, "hold window too short: {}", hold.len());
    assert!(all_held, "dead-man flag cleared during the blackout");
    assert!(drift < 1e-3, "arm drifted {drift} m while holding");
    assert_eq!(old_backlog, 0, "targets from the blackout were replayed");
    assert!(fresh > 30, "too few fresh targets: {fresh}");
    let resume = resume.expect("never resumed");
    assert!(
        resume <= Duration::from_millis(500),
        "resumed after {resume:?}"
    );
    assert!(
        side < 5e-3,
        "arm moved {side} m sideways towards the stale path"
    );
    assert!(dist(end, r3) < 2e-3, "end {:?} vs {:?}", end, r3);
    op.close().await;
}
