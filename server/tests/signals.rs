//! The `farhand serve` process stops gracefully on SIGTERM (what `kill`, systemd and
//! container runtimes send) as it does on Ctrl-C: a connected robot gets a Bye with the
//! reason `shutdown`, and the process exits with success. The tests read only the first
//! line of the banner and close stdout, so they also check that a closed stdout does not
//! stop the server.
#![cfg(unix)]

mod common;

use std::io::BufRead;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use common::{Peer, TOKEN};
use farhand_protocol::Message;
use farhand_protocol::message::{ByeReason, Role};

/// Starts `farhand serve` on a free port; returns the child and its `127.0.0.1:PORT`.
async fn serve() -> (Child, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_farhand"))
        .args(["serve", "--addr", "127.0.0.1:0", "--token", TOKEN])
        .args(["--no-sim-robot", "--web-dir", env!("CARGO_MANIFEST_DIR")])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start farhand serve");
    let stdout = child.stdout.take().expect("stdout");
    // The first line names the address: "farhand X serving on http://127.0.0.1:PORT".
    let first = tokio::task::spawn_blocking(move || {
        let mut line = String::new();
        std::io::BufReader::new(stdout)
            .read_line(&mut line)
            .map(|_| line)
    });
    let line = tokio::time::timeout(Duration::from_secs(30), first)
        .await
        .expect("the server printed its address in time")
        .expect("reader")
        .expect("read stdout");
    let addr = line
        .trim()
        .rsplit("http://")
        .next()
        .filter(|a| a.starts_with("127.0.0.1:"))
        .unwrap_or_else(|| panic!("no address in {line:?}"))
        .to_string();
    (child, addr)
}

fn sigterm(child: &Child) {
    let kill = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("run kill");
    assert!(kill.success());
}

/// Waits up to 10 s for the exit and asserts it was a clean one (not death by the signal).
async fn exits_cleanly(mut child: Child) {
    let status = tokio::task::spawn_blocking(move || {
        for _ in 0..100 {
            if let Some(s) = child.try_wait().expect("wait") {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = child.kill();
        None
    })
    .await
    .expect("waiter");
    let status = status.expect("the server exited within 10 s of SIGTERM");
    assert!(status.success(), "exit status {status}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_says_bye_to_peers_and_exits_cleanly() {
    let (child, addr) = serve().await;
    let mut robot = Peer::connect(&format!("ws://{addr}/ws/robot")).await;
    let welcome = robot.hello(Role::Robot, TOKEN, "arm-term").await;
    assert!(matches!(welcome, Message::Welcome(_)), "{welcome:?}");
    sigterm(&child);
    let (reason, text) = robot.expect_bye().await;
    assert_eq!(reason, ByeReason::Shutdown, "{text}");
    exits_cleanly(child).await;
}

/// The handler is in place once the address is printed: a SIGTERM at once (a supervisor
/// stopping a server it has just started) is still a graceful stop.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_right_after_start_is_graceful() {
    let (child, _) = serve().await;
    sigterm(&child);
    exits_cleanly(child).await;
}
