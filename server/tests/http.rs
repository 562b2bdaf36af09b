//! The HTTP listener's limits over real sockets: the request-head deadline and the caps on
//! open connections, in total and per address.

mod common;

use std::net::{IpAddr, SocketAddr};
use std::sync::atomic::Ordering::Relaxed;
use std::time::Duration;

use common::{Peer, TOKEN};
use farhand_protocol::message::Role;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpSocket, TcpStream};

const HEALTH: &str = "GET /api/health HTTP/1.1\r\nhost: farhand\r\nconnection: close\r\n\r\n";

/// A connection to `server` from the loopback address `src`.
async fn connect_from(server: SocketAddr, src: [u8; 4]) -> TcpStream {
    let s = TcpSocket::new_v4().unwrap();
    s.bind(SocketAddr::new(IpAddr::from(src), 0)).unwrap();
    s.connect(server).await.unwrap()
}

/// Everything the server sends until it closes (at most 3 s).
async fn read_all(tcp: &mut TcpStream) -> String {
    let mut out = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(3), tcp.read_to_end(&mut out)).await;
    String::from_utf8_lossy(&out).into_owned()
}

/// Sends `HEALTH` from `src` and returns the answer.
async fn health_from(server: SocketAddr, src: [u8; 4]) -> String {
    let mut tcp = connect_from(server, src).await;
    tcp.write_all(HEALTH.as_bytes()).await.unwrap();
    read_all(&mut tcp).await
}

/// Waits until the listener counts `n` open connections.
async fn wait_open(server: &common::TestServer, n: u64) {
    for _ in 0..300 {
        if server.hub.metrics.http_connections.load(Relaxed) == n {
            return;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!(
        "open connections stayed at {}, expected {n}",
        server.hub.metrics.http_connections.load(Relaxed)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_head_that_does_not_arrive_in_time_is_closed_and_others_are_served() {
    let server = common::start(farhand_server::config::ServerConfig {
        header_timeout_ms: 500,
        ..common::config(false)
    })
    .await;
    // A session upgraded before the deadline lives on past it.
    let mut op = Peer::connect(&server.url("/ws/operator")).await;
    op.hello(Role::Operator, TOKEN, "op").await;

    // Half a request head, then nothing; and a connection that never sends a byte.
    let mut partial = connect_from(server.addr, [127, 0, 0, 1]).await;
    partial
        .write_all(b"GET /api/health HTTP/1.1\r\nhost: farh")
        .await
        .unwrap();
    let mut silent = connect_from(server.addr, [127, 0, 0, 1]).await;
    wait_open(&server, 3).await;
    let started = tokio::time::Instant::now();
    for tcp in [&mut partial, &mut silent] {
        let mut b = [0u8; 256];
        let n = tokio::time::timeout(Duration::from_secs(3), tcp.read(&mut b))
            .await
            .expect("the server closes a connection whose head is late")
            .unwrap_or(0);
        assert_eq!(n, 0, "closed without an answer");
    }
    assert!(
        started.elapsed() < Duration::from_millis(2500),
        "closed after {:?}",
        started.elapsed()
    );
    assert_eq!(server.hub.metrics.http_header_timeouts.load(Relaxed), 2);
    wait_open(&server, 1).await;

    // A whole request is answered, and the session still gets its link reports.
    let answer = health_from(server.addr, [127, 0, 0, 1]).await;
    assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");
    let report = op
        .wait_for(5.0, |m| {
            matches!(m, farhand_protocol::Message::LinkStats(_))
        })
        .await;
    assert!(report.is_some(), "the upgraded session is still served");
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_body_that_does_not_arrive_in_time_is_answered_408_and_closed() {
    let server = common::start(farhand_server::config::ServerConfig {
        header_timeout_ms: 500,
        ..common::config(false)
    })
    .await;
    let head = |token: &str| {
        format!(
            "POST /api/robots/sim-1/instruction HTTP/1.1\r\nhost: farhand\r\n{token}\
             content-type: application/json\r\ncontent-length: 100\r\n\r\n{{"
        )
    };
    // With the token: a whole head, one byte of the hundred announced, then nothing. The
    // head's deadline is over once it has arrived, so the body has one of its own.
    let mut slow = connect_from(server.addr, [127, 0, 0, 1]).await;
    let auth = format!("authorization: Bearer {TOKEN}\r\n");
    slow.write_all(head(&auth).as_bytes()).await.unwrap();
    // Without it: answered at once, the body never waited for.
    let mut anonymous = connect_from(server.addr, [127, 0, 0, 1]).await;
    anonymous.write_all(head("").as_bytes()).await.unwrap();
    let started = tokio::time::Instant::now();
    let answer = read_all(&mut anonymous).await;
    assert!(answer.starts_with("HTTP/1.1 401"), "{answer}");
    let answer = read_all(&mut slow).await;
    assert!(answer.starts_with("HTTP/1.1 408"), "{answer}");
    assert!(
        answer.contains("body not received within 500 ms"),
        "{answer}"
    );
    assert!(
        started.elapsed() < Duration::from_millis(2500),
        "answered after {:?}",
        started.elapsed()
    );
    assert_eq!(server.hub.metrics.http_body_timeouts.load(Relaxed), 1);
    // Both connections are closed: their places come back.
    wait_open(&server, 0).await;
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_over_the_caps_are_refused_with_503_and_places_come_back() {
    let server = common::start(farhand_server::config::ServerConfig {
        max_http_connections: 6,
        max_http_per_ip: 4,
        ..common::config(false)
    })
    .await;
    // One address takes its four places; the fifth connection from it is refused.
    let mut idle = Vec::new();
    for _ in 0..3 {
        idle.push(connect_from(server.addr, [127, 0, 0, 1]).await);
    }
    // An upgraded WebSocket keeps its place.
    let dashboard = common::connect_raw(&server.url("/ws/dashboard"), None)
        .await
        .expect("dashboard");
    wait_open(&server, 4).await;
    let refused = health_from(server.addr, [127, 0, 0, 1]).await;
    assert!(refused.starts_with("HTTP/1.1 503"), "{refused}");
    assert!(refused.contains("retry-after: 5"), "{refused}");
    assert!(refused.contains("too many connections"), "{refused}");
    assert_eq!(server.hub.metrics.http_refused.load(Relaxed), 1);

    // Another address is still served, up to the total cap.
    let answer = health_from(server.addr, [127, 0, 0, 2]).await;
    assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");
    wait_open(&server, 4).await;
    idle.push(connect_from(server.addr, [127, 0, 0, 2]).await);
    idle.push(connect_from(server.addr, [127, 0, 0, 2]).await);
    wait_open(&server, 6).await;
    let refused = health_from(server.addr, [127, 0, 0, 3]).await;
    assert!(refused.starts_with("HTTP/1.1 503"), "{refused}");
    assert_eq!(server.hub.metrics.http_refused.load(Relaxed), 2);
    let again = health_from(server.addr, [127, 0, 0, 3]).await;
    assert!(again.starts_with("HTTP/1.1 503"), "{again}");

    // Closing the WebSocket frees its place for a third address, which reads the counts.
    drop(dashboard);
    wait_open(&server, 5).await;
    let mut tcp = connect_from(server.addr, [127, 0, 0, 3]).await;
    tcp.write_all(b"GET /metrics HTTP/1.1\r\nhost: farhand\r\nconnection: close\r\n\r\n")
        .await
        .unwrap();
    let answer = read_all(&mut tcp).await;
    assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");
    assert!(
        answer.contains("farhand_http_refused_total 3\n"),
        "{answer}"
    );
    assert!(answer.contains("farhand_http_connections 6\n"), "{answer}");
    let summary = farhand_server::api::metrics_summary(&server.hub);
    assert_eq!(summary["http_refused"], 3);
    wait_open(&server, 5).await;

    // Shutdown does not wait for connections that never sent a request.
    let started = tokio::time::Instant::now();
    server.shutdown().await;
    assert!(started.elapsed() < Duration::from_secs(4));
    drop(idle);
}
