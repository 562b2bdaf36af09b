//! (c) Corrupted datagrams are counted (the server's `farhand_crc_failures_total` rises
//! for corrupted robot states) and never executed (the robot drops corrupted
//! instructions; the arm does not move until clean copies arrive). Once the link is
//! clean, the session's retransmissions deliver every instruction exactly once, in order.

use std::time::Duration;

use farhand_protocol::netsim::LinkParams;
use farhand_tests::proxy::Dir;
use farhand_tests::rig::{ROBOT, Rig};
use farhand_tests::server::wait_for;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn corrupted_datagrams_are_counted_and_never_executed() {
    let rig = Rig::start(500, 11).await.expect("rig");
    let start = rig.settled(Duration::from_secs(5)).await.expect("settle");
    let crc0 = rig
        .server
        .metric("farhand_crc_failures_total")
        .await
        .expect("metric");
    let err0 = rig
        .server
        .metric("farhand_frame_errors_total")
        .await
        .unwrap_or(0.0);

    // Robot -> server: 30 % of robot states corrupted.
    let corrupt = |p| LinkParams {
        corrupt: p,
        ..LinkParams::default()
    };
    rig.proxy
        .set_params(Dir::ToUpstream, corrupt(0.3))
        .expect("impair");
    wait_for("20 corrupted states", Duration::from_secs(5), || {
        (rig.proxy.counters().to_upstream.corrupted >= 20).then_some(())
    })
    .await
    .expect("corruption");
    rig.proxy
        .set_params(Dir::ToUpstream, LinkParams::perfect())
        .expect("clear");
    let corrupted = rig.proxy.counters().to_upstream.corrupted;
    // Every corrupted datagram is rejected by the server: most by the CRC, the rest by
    // a header check the flipped bit hit first, or by the seal when it hit the tag (an
    // intact frame under a broken tag is counted as `bad_tag`).
    let mut crc = 0.0;
    let mut errors = 0.0;
    for _ in 0..100 {
        crc = rig
            .server
            .metric("farhand_crc_failures_total")
            .await
            .expect("metric")
            - crc0;
        errors = rig
            .server
            .metric("farhand_frame_errors_total")
            .await
            .unwrap_or(0.0)
            - err0;
        if errors >= corrupted as f64 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    eprintln!(
        "robot->server: corrupted {corrupted}, server crc failures {crc}, frame errors {errors}"
    );
    assert!(crc >= 1.0, "crc counter did not rise");
    assert!(crc <= corrupted as f64);
    assert_eq!(
        errors, corrupted as f64,
        "every corrupted frame rejected, no more"
    );
    // The robot is still connected and its state still arrives.
    assert!(rig.server.robot_view(ROBOT).is_some());

    // Server -> robot: every datagram corrupted; ten instructions sent (2 mm each).
    rig.proxy
        .set_params(Dir::ToClient, corrupt(1.0))
        .expect("impair");
    let bad0 = rig.robot.log().bad_frames;
    for _ in 0..10 {
        rig.server
            .instruct(ROBOT, "move 2 mm left")
            .await
            .expect("instruct");
    }
    wait_for(
        "ten corrupted frames at the robot",
        Duration::from_secs(5),
        || (rig.robot.log().bad_frames >= bad0 + 10).then_some(()),
    )
    .await
    .expect("frames");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let held = rig.settled(Duration::from_secs(3)).await.expect("settle");
    let executed = rig.robot.log().instructions.len();
    eprintln!(
        "server->robot: corrupted {}, robot bad frames {}, executed {executed}",
        rig.proxy.counters().to_client.corrupted,
        rig.robot.log().bad_frames - bad0
    );
    assert_eq!(executed, 0, "a corrupted instruction was executed");
    let moved = (0..3)
        .map(|k| (held[k] - start[k]).abs())
        .fold(0.0, f64::max);
    assert!(moved < 0.2e-3, "arm moved {moved} m on corrupted input");

    // A clean link: the ten are retransmitted and executed once each, in order, then the
    // next instruction (1 cm): 3 cm in all.
    rig.proxy
        .set_params(Dir::ToClient, LinkParams::perfect())
        .expect("clear");
    rig.server
        .instruct(ROBOT, "move 1 cm left")
        .await
        .expect("instruct");
    // The retransmission timer backed off while every copy was corrupted (at most
    // 10 s, the cap).
    wait_for("all eleven executed", Duration::from_secs(15), || {
        (rig.robot.log().instructions.len() >= 11).then_some(())
    })
    .await
    .expect("executed");
    tokio::time::sleep(Duration::from_millis(100)).await;
    let end = rig.settled(Duration::from_secs(3)).await.expect("settle");
    let vals: Vec<Option<f32>> = rig
        .robot
        .log()
        .instructions
        .iter()
        .map(|(_, _, i)| i.val)
        .collect();
    let mut want = vec![Some(2.0f32); 10];
    want.push(Some(1.0));
    assert_eq!(vals, want, "executed once each, in order");
    assert!(
        ((end[1] - held[1]) - 0.03).abs() < 0.5e-3,
        "moved {:?}",
        end
    );
}
