//! (c) Corrupted datagrams are counted (on an authenticated link the server's
//! `farhand_crc_failures_total` rises for corrupted robot states; on an encrypted one the
//! CRC is under the cipher and they fail the seal, `bad_tag`) and never executed (the
//! robot drops corrupted instructions; the arm does not move until clean copies arrive).
//! Once the link is clean, the session's retransmissions deliver every instruction exactly
//! once, in order. Both seal modes.

use std::time::Duration;

use farhand_protocol::netsim::LinkParams;
use farhand_server::seal::SealMode;
use farhand_tests::proxy::Dir;
use farhand_tests::rig::{ROBOT, Rig};
use farhand_tests::server::wait_for;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn corrupted_datagrams_are_counted_and_never_executed_authenticated() {
    corrupted_datagrams_are_counted_and_never_executed(SealMode::Authenticated).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn corrupted_datagrams_are_counted_and_never_executed_encrypted() {
    corrupted_datagrams_are_counted_and_never_executed(SealMode::Encrypted).await;
}

async fn corrupted_datagrams_are_counted_and_never_executed(mode: SealMode) {
    let rig = Rig::start_sealed(500, 11, mode).await.expect("rig");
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
    // Every corrupted datagram is rejected by the server. Authenticated: most by the CRC,
    // the rest by a header check the flipped bit hit first, or by the seal when it hit the
    // tag (an intact frame under a broken tag is counted as `bad_tag`). Encrypted: all by
    // the seal.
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
        "{mode}: robot->server: corrupted {corrupted}, server crc failures {crc}, frame errors {errors}"
    );
    match mode {
        SealMode::Authenticated => {
            assert!(crc >= 1.0, "crc counter did not rise");
            assert!(crc <= corrupted as f64);
        }
        SealMode::Encrypted => {
            assert_eq!(crc, 0.0, "a CRC read under the cipher");
            assert_eq!(
                rig.server.hub.metrics.frame_errors("bad_tag") as f64,
                corrupted as f64
            );
        }
    }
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
        "{mode}: server->robot: corrupted {}, robot bad frames {}, executed {executed}",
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
