//! (g) An operator's hand frames that reach the server too late are not followed. The
//! operator's WebSocket goes through a relay whose uplink carries 1 kB/s, less than its
//! 60 Hz hand stream needs (this operator does not pace itself, as a page at its largest
//! stride on a link narrower still would not), so every frame waits behind the earlier ones
//! and the queue grows by seconds. The server measures each frame's lateness from its
//! capture time (`farhand_protocol::lateness`) and stops following past
//! `max_hand_lateness_ms`: the robot holds on its dead-man instead of replaying the hand
//! seconds late, and the operator is told why; once the uplink is wide again, the arm
//! follows fresh frames. With the limit at 60 s (in effect none) the same run sends the
//! robot targets captured many seconds earlier: the control that makes this test able to
//! fail.

use farhand_server::seal::SealMode;
use farhand_tests::operator::{HandClock, Operator, semicircle};
use farhand_tests::rig::{ROBOT, Rig};
use farhand_tests::server::{TOKEN, test_config};
use farhand_tests::throttle::Throttle;
use tokio::time::Instant;

/// Hand frame rate.
const HZ: f64 = 60.0;
/// The narrow uplink, bytes per second.
const UP_BYTES_PER_S: u32 = 1000;
/// How long the operator moves its hand over the narrow uplink (s).
const NARROW_S: f64 = 5.0;
/// How long it holds its hand at the end once the uplink is wide again (s).
const WIDE_S: f64 = 3.0;

#[derive(Debug)]
struct Outcome {
    /// Of the motion targets the robot got after the uplink narrowed, the largest time
    /// from the hand frame's capture to the target's arrival at the robot (s).
    worst_s: f64,
    /// Targets the robot got after the uplink narrowed.
    targets: usize,
    /// The server's count of hand frames not followed.
    late_frames: f64,
    /// The server's count of hand filter restarts.
    restarts: f64,
    /// What the operator was told about its hand frames.
    told: Vec<String>,
    /// The arm's distance from the end of the path at the end (m).
    end_error_m: f64,
    /// The robot held on its dead-man at some point after the uplink narrowed.
    held: bool,
    /// Of the motion targets made from the hand frames sent while the uplink was narrow,
    /// the largest distance from the hand's path (m).
    off_path_m: f64,
}

async fn run(max_hand_lateness_ms: u64) -> Outcome {
    let mut cfg = test_config(500);
    cfg.max_hand_lateness_ms = max_hand_lateness_ms;
    let rig = Rig::start_with(cfg, 13, SealMode::Encrypted)
        .await
        .expect("rig");
    let throttle = Throttle::start_rates(rig.server.http, 0, 0)
        .await
        .expect("throttle");
    let mut op = Operator::connect(throttle.addr(), TOKEN, ROBOT)
        .await
        .expect("operator");
    rig.follow().await.expect("following");
    let mut clock = HandClock::new(HZ);
    let t0 = clock.t0;
    clock
        .hold(&mut op, semicircle::palm(0.0), (1.5 * HZ) as usize)
        .await
        .expect("send");
    throttle.set_up_rate(UP_BYTES_PER_S);
    let narrowed = Instant::now();
    let n = (NARROW_S * HZ) as usize;
    let mut start_us = None;
    let mut last_us = 0;
    for _ in 0..n {
        let t = clock.next().await;
        // Back and forth along the semicircle, once a second. The hand is where it is at the
        // frame's capture time (a tick the runtime skipped is a longer step, as for a real
        // hand), so the filter sees a hand that moves as one can.
        let since = (t - *start_us.get_or_insert(t)) as f64 * 1e-6;
        let theta = std::f64::consts::PI * (1.0 - (2.0 * since.fract() - 1.0).abs());
        op.hand(semicircle::palm(theta), t).await.expect("send");
        last_us = t;
    }
    throttle.set_up_rate(0);
    clock
        .hold(
            &mut op,
            semicircle::palm(std::f64::consts::PI),
            (WIDE_S * HZ) as usize,
        )
        .await
        .expect("send");
    let log = rig.robot.snapshot();
    let after: Vec<f64> = log
        .targets
        .iter()
        .filter(|(at, _)| *at > narrowed)
        .map(|(at, t)| at.duration_since(t0).as_secs_f64() - t.time_us as f64 * 1e-6)
        .collect();
    let path = semicircle::path();
    let narrow_us = start_us.unwrap_or(0)..=last_us;
    let off_path_m = log
        .targets
        .iter()
        .filter(|(_, t)| narrow_us.contains(&t.time_us))
        .map(|(_, t)| semicircle::distance(&path, t.pose.position.map(f64::from)))
        .fold(0.0, f64::max);
    let end = log.samples.last().expect("sample").ee;
    let goal = path[path.len() - 1];
    let end_error_m = (0..3)
        .map(|k| (end[k] - goal[k]).powi(2))
        .sum::<f64>()
        .sqrt();
    let held = log.samples.iter().any(|s| s.at > narrowed && s.deadman);
    let late_frames = rig
        .server
        .metric("farhand_late_hand_frames_total")
        .await
        .expect("metric");
    let restarts = rig
        .server
        .metric("farhand_hand_filter_restarts_total")
        .await
        .expect("metric");
    let told = op
        .inbox()
        .feedback_log
        .iter()
        .filter(|(at, _)| *at > narrowed)
        .map(|(_, r)| r.clone())
        .collect();
    op.close().await;
    Outcome {
        worst_s: after.iter().copied().fold(0.0, f64::max),
        targets: after.len(),
        late_frames,
        restarts,
        told,
        end_error_m,
        held,
        off_path_m,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hand_frames_too_late_are_not_followed() {
    let limited = run(1000).await;
    eprintln!("limit 1 s: {limited:?}");
    let control = run(60_000).await;
    eprintln!("limit 60 s: {control:?}");
    assert!(
        control.worst_s > 2.0,
        "the uplink did not queue the hand frames: {control:?}"
    );
    // The limit, plus the server -> robot leg and the robot's loop.
    assert!(
        limited.worst_s < 1.3,
        "the robot followed a hand frame {:.2} s old",
        limited.worst_s
    );
    assert!(limited.held, "the robot did not hold");
    assert!(limited.late_frames > 0.0);
    assert_eq!(control.late_frames, 0.0);
    // Late or not, what the robot is sent stays on the hand's path: the hand turns round
    // from one frame to the next, which the server's filter must follow, not extrapolate
    // (the fades after its turns are the margin).
    for o in [&limited, &control] {
        // ... by taking the gated samples after each turn for a manoeuvre
        assert!(o.restarts >= 4.0, "{o:?}");
        assert!(
            o.off_path_m < 0.05,
            "a motion target {:.0} mm off the hand's path",
            o.off_path_m * 1e3
        );
    }
    assert!(
        limited.told.iter().any(|r| r.contains("the arm holds")),
        "{:?}",
        limited.told
    );
    assert!(
        limited
            .told
            .last()
            .is_some_and(|r| r.contains("on time again")),
        "{:?}",
        limited.told
    );
    // Held once, then followed again once: no flapping at the limit.
    let resumed = limited
        .told
        .iter()
        .filter(|r| r.contains("on time again"))
        .count();
    assert_eq!(resumed, 1, "{:?}", limited.told);
    // Fresh frames are followed again once the uplink is wide.
    assert!(limited.targets > 0);
    assert!(
        limited.end_error_m < 5e-3,
        "the arm ended {:.1} mm from the hand",
        limited.end_error_m * 1e3
    );
}
