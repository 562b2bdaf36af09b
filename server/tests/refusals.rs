//! A robot's refusals reach the people driving it: the built-in robot answers an
//! instruction it refuses with a feedback message (why, in its own words), which the server
//! passes to the robot's controller and shows in the API while the robot's state says
//! `error`.

mod common;

use farhand_protocol::Message;
use farhand_protocol::message::{Direction, Instruction, NamedDir, Op, Unit};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refused_instruction_is_explained_to_its_operator_and_in_the_api() {
    let server = common::start(common::config(true)).await;
    server.wait_robot("sim-1").await;
    let hub = server.hub.clone();
    let mut op = common::operator(&server, "sim-1").await;
    common::poll_until("the operator controls sim-1", 5, || {
        hub.robots().iter().any(|r| r.controller.is_some())
    })
    .await;
    let from = hub.robots()[0].controller;
    // 40 cm up from home leaves the workspace box: refused before anything moves
    hub.send_instruction(
        "sim-1",
        Instruction::move_by(Direction::Named(NamedDir::Up), 40.0, Unit::Cm),
        from,
    )
    .unwrap();
    let fb = op
        .wait_for(
            5.0,
            |m| matches!(m, Message::Feedback(f) if f.instruction.is_some()),
        )
        .await;
    let Some(Message::Feedback(f)) = fb else {
        panic!("no feedback from the robot: {fb:?}");
    };
    assert!(!f.understood);
    assert_eq!(f.instruction.as_ref().map(|i| i.op), Some(Op::Move));
    assert!(
        f.reason.starts_with("the robot refused move up 40 cm: ")
            && f.reason.contains("outside the workspace box"),
        "{}",
        f.reason
    );
    common::poll_until("the API's error reason", 5, || {
        hub.robots()[0]
            .error_reason
            .as_deref()
            .is_some_and(|r| r.contains("outside the workspace box"))
    })
    .await;
    // paused: the reason says what to do
    hub.send_instruction("sim-1", Instruction::simple(Op::Pause), from)
        .unwrap();
    hub.send_instruction(
        "sim-1",
        Instruction::move_by(Direction::Named(NamedDir::Left), 1.0, Unit::Cm),
        from,
    )
    .unwrap();
    let fb = op
        .wait_for(
            5.0,
            |m| matches!(m, Message::Feedback(f) if f.reason.contains("paused")),
        )
        .await;
    assert!(
        matches!(&fb, Some(Message::Feedback(f)) if f.reason == "the robot refused move left 1 cm: the arm is paused: resume first"),
        "{fb:?}"
    );
    // an accepted move clears the error, and the reason with it
    hub.send_instruction("sim-1", Instruction::simple(Op::Resume), from)
        .unwrap();
    hub.send_instruction(
        "sim-1",
        Instruction::move_by(Direction::Named(NamedDir::Left), 1.0, Unit::Cm),
        from,
    )
    .unwrap();
    common::poll_until("the error to clear", 5, || {
        let r = &hub.robots()[0];
        !r.flags.error && r.error_reason.is_none()
    })
    .await;
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robots_feedback_is_its_own_and_cannot_flood_its_operators() {
    use farhand_protocol::channel;
    use farhand_protocol::message::{Feedback, Role};
    let server = common::start(common::config(false)).await;
    let mut robot = common::Peer::connect(&server.url("/ws/robot")).await;
    assert!(matches!(
        robot.hello(Role::Robot, common::TOKEN, "arm-9").await,
        Message::Welcome(_)
    ));
    let mut op = common::operator(&server, "arm-9").await;
    common::poll_until("the operator controls arm-9", 5, || {
        server.hub.robots().iter().any(|r| r.controller.is_some())
    })
    .await;
    // 50 feedback messages at once, each posing as an answer to the operator's speech
    for k in 0..50 {
        robot
            .send(
                channel::COMMAND,
                Message::Feedback(Feedback {
                    time_us: k,
                    heard: "move left 10 cm".into(),
                    gesture: Some("point".into()),
                    understood: false,
                    instruction: None,
                    reason: format!("refusal {k}"),
                    confidence: 0.3,
                }),
            )
            .await;
    }
    let mut got = Vec::new();
    while let Some(m) = op
        .wait_for(1.0, |m| matches!(m, Message::Feedback(_)))
        .await
    {
        if let Message::Feedback(f) = m {
            got.push(f);
        }
    }
    // a burst passes on at most ROBOT_FEEDBACK_RATE (5) and a few more as the budget refills,
    // each as the robot's own word
    assert!(
        got.len() >= 5 && got.len() <= 10,
        "{} of 50 passed on",
        got.len()
    );
    for f in &got {
        assert!(
            f.heard.is_empty() && f.gesture.is_none() && f.confidence == 1.0,
            "{f:?}"
        );
    }
    server.shutdown().await;
}
