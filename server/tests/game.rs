//! The finger-guessing game as a server mode: an operator's synthetic throws (held-out
//! players of the procedural hand generator, streamed as hand frames over a real operator
//! WebSocket) against the simulated robot's gripper, with the game turned on and read
//! through the REST API.

mod common;

use std::time::Duration;

use common::{TOKEN, operator};
use farhand_gesture::Shape;
use farhand_gesture::game::{Outcome, gripper_opening};
use farhand_gesture::synth::SynthParams;
use farhand_protocol::message::{Hand, HandFrame, Pose};
use farhand_protocol::{Message, channel};
use tower::ServiceExt;

async fn rest(
    s: &common::TestServer,
    method: &str,
    path: &str,
    body: &str,
) -> (u16, serde_json::Value) {
    let req = axum::http::Request::builder()
        .method(method)
        .uri(path)
        .header("authorization", format!("Bearer {TOKEN}"))
        .header("content-type", "application/json")
        .body(axum::body::Body::from(body.to_string()))
        .unwrap();
    let resp = farhand_server::server::app(s.hub.clone())
        .oneshot(req)
        .await
        .unwrap();
    let code = resp.status().as_u16();
    let bytes = axum::body::to_bytes(resp.into_body(), 1 << 20)
        .await
        .unwrap();
    (code, serde_json::from_slice(&bytes).unwrap_or_default())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_gripper_answers_the_predicted_throw() {
    let s = common::start(common::config(true)).await;
    s.wait_robot("sim-1").await;
    let mut op = operator(&s, "sim-1").await;
    assert!(
        op.wait_for(
            3.0,
            |m| matches!(m, Message::ClaimResult(r) if r.controller)
        )
        .await
        .is_some()
    );
    // Bad requests are refused with a reason.
    let (code, v) = rest(&s, "PUT", "/api/robots/sim-1/game", "{\"on\":1}").await;
    assert_eq!(code, 400, "{v}");
    let (code, _) = rest(&s, "PUT", "/api/robots/nope/game", "{\"on\":true}").await;
    assert_eq!(code, 404);
    let (code, v) = rest(&s, "PUT", "/api/robots/sim-1/game", "{\"on\":true}").await;
    assert_eq!(code, 200, "{v}");
    assert_eq!(v["on"], true);

    // Right-handed players the model never saw; each throw starts from a fist held
    // through the countdown, as the game asks.
    let trials = SynthParams {
        seed: 7,
        first_player: 900,
        players: 2,
        repeats: 1,
        targets: vec![Shape::Rock, Shape::Paper, Shape::Scissors],
        pre_frames: 40,
        post_frames: 12,
        left_fraction: 0.0,
        relaxed_start: 0.0,
        ..SynthParams::default()
    }
    .generate()
    .unwrap();
    let dt = 0.05;
    let mut t = 1.0;
    for trial in &trials {
        for joints in &trial.frames {
            let f = HandFrame {
                hand: Hand::Right,
                time_us: (t * 1e6) as u64,
                confidence: 1.0,
                palm: Pose {
                    position: joints[0],
                    orientation: [0.0, 0.0, 0.0, 1.0],
                },
                joints: Some(Box::new(*joints)),
            };
            op.send(channel::HAND, Message::HandFrame(f)).await;
            t += dt;
            // Twice the capture rate (20 Hz): within the server's budget of hand-shape model
            // runs by arrival time (50 a second, bursts of 20), which a faster sender would
            // exceed; drains what the server sends.
            tokio::time::sleep(Duration::from_millis(25)).await;
            while op.recv(0.0005).await.is_some() {}
        }
        // The cooldown between rounds, without a hand.
        t += 1.5;
    }
    // The connection handles its frames in order: once a claim sent after the last hand
    // frame is answered, every throw has reached the game (a loaded machine can be many
    // frames behind the sender).
    op.send(
        channel::CONTROL,
        Message::Claim(farhand_protocol::message::Claim {
            robot_id: "sim-1".into(),
            watch: false,
        }),
    )
    .await;
    assert!(
        op.wait_for(60.0, |m| matches!(m, Message::ClaimResult(_)))
            .await
            .is_some(),
        "no answer to the closing claim"
    );
    let (code, v) = rest(&s, "GET", "/api/robots/sim-1/game", "").await;
    assert_eq!(code, 200);
    let rounds: Vec<farhand_gesture::game::Round> =
        serde_json::from_value(v["rounds"].clone()).unwrap();
    let wins = rounds
        .iter()
        .filter(|r| r.outcome == Outcome::RobotWins)
        .count();
    let early = rounds.iter().filter(|r| r.early).count();
    eprintln!(
        "{} throws: {} rounds, robot won {wins}, {early} answered before the hand finished; score {}",
        trials.len(),
        rounds.len(),
        v["view"]["score"]
    );
    assert!(rounds.len() >= trials.len() - 2, "rounds {}", rounds.len());
    assert!(
        wins * 10 >= trials.len() * 8,
        "robot won {wins} of {}",
        trials.len()
    );
    assert!(
        early >= 1,
        "never answered before the operator's hand finished"
    );
    for r in &rounds {
        assert_eq!(Some(r.robot), farhand_gesture::game::beats(r.predicted));
    }
    // The gripper shows the last answer.
    let last = rounds.last().unwrap();
    let want = gripper_opening(last.robot).unwrap();
    let mut got = -1.0;
    for _ in 0..200 {
        got = s.hub.robot_latest("sim-1").unwrap().gripper;
        if (got - want).abs() < 0.05 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!((got - want).abs() < 0.05, "gripper {got}, answer {want}");
    // Off again: the score is kept for reading, hand frames move nothing.
    let (code, v) = rest(&s, "PUT", "/api/robots/sim-1/game", "{\"on\":false}").await;
    assert_eq!(code, 200);
    assert_eq!(v["on"], false);
    s.shutdown().await;
}
