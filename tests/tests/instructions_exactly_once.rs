//! (a) Instructions sent through the REST API reach the UDP robot through a proxy with
//! 20 % loss, duplication, reordering and 1 % corruption, and are executed exactly once
//! and in order: the arm ends at the exact sum of the moves.

use std::time::Duration;

use farhand_protocol::message::Direction;
use farhand_protocol::netsim::LinkParams;
use farhand_tests::rig::{MOVES, ROBOT, Rig, moves_executed, moves_sum};
use farhand_tests::server::wait_for;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn instructions_execute_exactly_once_in_order_on_a_bad_link() {
    let rig = Rig::start(500, 7).await.expect("rig");
    let start = rig.settled(Duration::from_secs(5)).await.expect("settle");
    rig.impair(LinkParams {
        loss: 0.2,
        duplicate: 0.05,
        reorder: 0.05,
        corrupt: 0.01,
        delay_ms: 2.0,
        jitter_ms: 5.0,
        ..LinkParams::default()
    })
    .expect("impair");
    for (text, _, _) in MOVES {
        rig.server.instruct(ROBOT, text).await.expect("instruct");
        tokio::time::sleep(Duration::from_millis(30)).await;
    }
    let expect = moves_sum();
    // Everything sent must arrive; a lost instruction shows as a timeout here.
    let arrived = wait_for("all instructions executed", Duration::from_secs(8), || {
        let n = rig.robot.log().instructions.len();
        (n >= MOVES.len()).then_some(n)
    })
    .await;
    let end = rig.settled(Duration::from_secs(5)).await.expect("settle");
    let c = rig.proxy.counters();
    let log: Vec<(Option<Direction>, Option<f32>)> = rig
        .robot
        .log()
        .instructions
        .iter()
        .map(|(_, _, i)| (i.dir, i.val))
        .collect();
    eprintln!(
        "proxy to robot: received {} forwarded {} lost {} duplicated {} reordered {} corrupted {}; executed {} of {}",
        c.to_client.received,
        c.to_client.forwarded,
        c.to_client.lost,
        c.to_client.duplicated,
        c.to_client.reordered,
        c.to_client.corrupted,
        log.len(),
        MOVES.len()
    );
    let want = moves_executed();
    assert!(arrived.is_ok(), "instructions lost: executed {log:?}");
    assert_eq!(log, want, "executed sequence differs from the sent one");
    for (k, want) in expect.iter().enumerate() {
        let moved = end[k] - start[k];
        assert!(
            (moved - want).abs() < 0.5e-3,
            "axis {k}: moved {moved:.4} m, expected {want:.4} m"
        );
    }
}
