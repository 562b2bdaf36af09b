//! (f) Robot state stays fresh for an operator behind a narrow downlink. The operator's
//! WebSocket goes through a relay that forwards the server's bytes at 12 kb/s and queues
//! the rest in the kernel's socket buffers (TCP never drops: `farhand_tests::throttle`),
//! less than the robot's 30 Hz states need with their framing. Without rate adaptation every
//! state waits behind all the earlier ones and the operator watches the arm seconds late;
//! the server's pacer on operator connections sees the session's RTT rise and sends fewer
//! states. After the queue had time to build, two instructed moves must show at the
//! operator within 2 s of the server seeing the arm arrive (measured: 0-0.93 s paced, with
//! two busy loops beside it on this 2-core machine; 4.8 s, then 8.0 s, unpaced).

use std::time::Duration;

use farhand_tests::operator::Operator;
use farhand_tests::rig::{ROBOT, Rig};
use farhand_tests::server::TOKEN;
use farhand_tests::throttle::Throttle;
use tokio::time::{Instant, sleep};

/// The downlink's rate, bytes per second (12 kb/s).
const DOWN_BYTES_PER_S: u32 = 1500;
/// Time for a queue to build before the moves (s).
const BUILD_S: u64 = 8;

fn near(a: [f32; 3], b: [f32; 3], tol_m: f32) -> bool {
    (0..3).all(|k| (a[k] - b[k]).abs() <= tol_m)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robot_states_stay_fresh_over_a_narrow_downlink() {
    let rig = Rig::start(500, 7).await.expect("rig");
    let throttle = Throttle::start(rig.server.http, DOWN_BYTES_PER_S)
        .await
        .expect("throttle");
    let op = Operator::connect(throttle.addr(), TOKEN, ROBOT)
        .await
        .expect("operator");
    let t_start = Instant::now();
    sleep(Duration::from_secs(BUILD_S)).await;
    let mut delays = Vec::new();
    for (text, dz) in [
        ("move 3 centimetres up", 0.03f32),
        ("move 3 centimetres down", -0.03),
    ] {
        rig.settled(Duration::from_secs(10)).await.expect("settled");
        let view = rig.server.robot_view(ROBOT).expect("robot view");
        let mut target = view.ee_mm.map(|c| c / 1000.0);
        target[2] += dz;
        let t0 = Instant::now();
        rig.server.instruct(ROBOT, text).await.expect("instruct");
        let (mut at_server, mut at_operator) = (None, None);
        while t0.elapsed() < Duration::from_secs(30) && at_operator.is_none() {
            if at_server.is_none()
                && rig
                    .server
                    .robot_view(ROBOT)
                    .is_some_and(|v| near(v.ee_mm.map(|c| c / 1000.0), target, 1e-3))
            {
                at_server = Some(Instant::now());
            }
            at_operator = op
                .inbox()
                .state_log
                .iter()
                .find(|(t, p)| *t >= t0 && near(*p, target, 1e-3))
                .map(|(t, _)| *t);
            sleep(Duration::from_millis(5)).await;
        }
        let at_server = at_server.expect("the server never saw the arm arrive");
        let at_operator = at_operator.expect("the operator never saw the arm arrive");
        delays.push(at_operator.saturating_duration_since(at_server));
    }
    let secs = t_start.elapsed().as_secs_f64();
    let inbox = op.inbox();
    let paced = rig
        .server
        .metric("farhand_paced_states_total")
        .await
        .unwrap_or(f64::NAN);
    eprintln!(
        "downlink {:.0} B/s for {secs:.1} s, {} states ({:.1}/s), {paced} states paced; \
         the operator saw the arm arrive {:?} after the server",
        throttle.down_bytes() as f64 / secs,
        inbox.states,
        inbox.states as f64 / secs,
        delays
    );
    for d in &delays {
        assert!(
            *d < Duration::from_secs(2),
            "the operator saw the arm {d:?} late: {delays:?}"
        );
    }
    assert!(paced > 0.0, "no state was paced");
}
