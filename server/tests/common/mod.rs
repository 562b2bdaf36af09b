//! Test helpers: an in-process server on 127.0.0.1:0 and a scripted WebSocket peer.
#![allow(dead_code, unreachable_pub)]

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use farhand_protocol::message::{ByeReason, Hello, Role};
use std::collections::VecDeque;

use farhand_protocol::session::Event;
use farhand_protocol::{Frame, Message, channel};
use farhand_server::config::ServerConfig;
use farhand_server::hub::Hub;
use farhand_server::wire::Wire;
use futures_util::{SinkExt, StreamExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message as WsMessage;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

pub const TOKEN: &str = "test-token";

pub struct TestServer {
    pub addr: SocketAddr,
    pub udp: Option<SocketAddr>,
    pub hub: Arc<Hub>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<anyhow::Result<()>>>,
}

pub fn config(sim_robot: bool) -> ServerConfig {
    ServerConfig {
        addr: "127.0.0.1:0".parse().unwrap(),
        token: Some(TOKEN.into()),
        web_dir: std::env::temp_dir(),
        sim_robot,
        ..ServerConfig::default()
    }
}

pub async fn start(config: ServerConfig) -> TestServer {
    let hub = Hub::new(config, TOKEN.to_string());
    let listeners = farhand_server::server::bind(&hub).await.unwrap();
    let addr = listeners.tcp.local_addr().unwrap();
    let udp_addr = listeners.udp.as_ref().map(|u| u.local_addr().unwrap());
    let (stop, rx) = tokio::sync::oneshot::channel::<()>();
    let h = hub.clone();
    let task = tokio::spawn(async move {
        farhand_server::server::run(h, listeners, async {
            let _ = rx.await;
        })
        .await
    });
    TestServer {
        addr,
        udp: udp_addr,
        hub,
        stop: Some(stop),
        task: Some(task),
    }
}

impl TestServer {
    pub async fn shutdown(mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.task.take() {
            tokio::time::timeout(Duration::from_secs(10), t)
                .await
                .expect("server stops")
                .unwrap()
                .unwrap();
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("ws://{}{path}", self.addr)
    }

    /// Waits until the hub lists `robot`.
    pub async fn wait_robot(&self, robot: &str) {
        poll_until(&format!("robot {robot} to appear"), 5, || {
            self.hub
                .robots()
                .iter()
                .any(|r| r.id == robot && r.state_age_ms.is_some())
        })
        .await;
    }
}

impl TestServer {
    /// Waits (at most 10 s) until the server counts `n` or fewer operator and robot
    /// connections: a closed peer's task may take a while to notice on a loaded machine.
    pub async fn wait_connections_at_most(&self, n: usize) {
        let count = || {
            self.hub
                .connections
                .load(std::sync::atomic::Ordering::Relaxed)
        };
        poll_until(&format!("at most {n} connections"), 10, || count() <= n).await;
    }
}

/// Polls `f` every 10 ms until it holds; panics after `secs` seconds.
pub async fn poll_until(what: &str, secs: u64, f: impl Fn() -> bool) {
    for _ in 0..secs * 100 {
        if f() {
            return;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!("{what}: not within {secs} s");
}

pub type Ws = WebSocketStream<MaybeTlsStream<TcpStream>>;

/// A scripted peer over a WebSocket, running a protocol session as real peers do
/// (`send_raw` bypasses it for bad input).
pub struct Peer {
    pub ws: Ws,
    pub wire: Wire,
    inbox: VecDeque<Frame>,
}

pub async fn connect_raw(
    url: &str,
    origin: Option<&str>,
) -> Result<Ws, tokio_tungstenite::tungstenite::Error> {
    let mut req = url.into_client_request().unwrap();
    if let Some(o) = origin {
        req.headers_mut().insert("origin", o.parse().unwrap());
    }
    tokio_tungstenite::connect_async(req)
        .await
        .map(|(ws, _)| ws)
}

impl Peer {
    pub fn from_ws(ws: Ws) -> Peer {
        Peer {
            ws,
            wire: Wire::new(tokio::time::Instant::now()),
            inbox: VecDeque::new(),
        }
    }

    pub async fn connect(url: &str) -> Peer {
        Peer::from_ws(connect_raw(url, None).await.expect("connect"))
    }

    async fn flush(&mut self) -> bool {
        for b in self.wire.transmit() {
            if self.ws.send(WsMessage::Binary(b.into())).await.is_err() {
                return false;
            }
        }
        true
    }

    /// Sends a message through the session.
    pub async fn send(&mut self, ch: u8, m: Message) {
        self.wire.send(ch, m).expect("session accepts the message");
        self.flush().await;
    }

    pub async fn send_raw(&mut self, bytes: Vec<u8>) -> bool {
        self.ws.send(WsMessage::Binary(bytes.into())).await.is_ok()
    }

    /// The next message the session delivers (as a frame: channel, sequence, message),
    /// or `None` when closed / after `secs`. Server frames must pass validation.
    pub async fn recv(&mut self, secs: f64) -> Option<Frame> {
        let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(secs);
        loop {
            if let Some(f) = self.inbox.pop_front() {
                return Some(f);
            }
            let wake = self.wire.deadline().map_or(deadline, |t| t.min(deadline));
            match tokio::time::timeout_at(wake, self.ws.next()).await {
                Err(_) if wake >= deadline => return None,
                Err(_) => self.wire.timeout(),
                Ok(None) | Ok(Some(Err(_))) | Ok(Some(Ok(WsMessage::Close(_)))) => return None,
                Ok(Some(Ok(WsMessage::Binary(b)))) => self.wire.input(&b),
                Ok(Some(Ok(_))) => continue,
            }
            for ev in self.wire.events() {
                match ev {
                    Event::Message {
                        channel,
                        seq,
                        message,
                    }
                    | Event::Fitted {
                        channel,
                        seq,
                        message,
                    } => self.inbox.push_back(Frame::new(channel, seq, message)),
                    Event::Corrupt { error } => panic!("server frames decode: {error}"),
                    Event::Skipped { .. } => {}
                }
            }
            self.flush().await;
        }
    }

    /// Waits for a message matching `pred`, skipping others.
    pub async fn wait_for(
        &mut self,
        secs: f64,
        mut pred: impl FnMut(&Message) -> bool,
    ) -> Option<Message> {
        let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(secs);
        loop {
            let left = deadline
                .saturating_duration_since(tokio::time::Instant::now())
                .as_secs_f64();
            if left <= 0.0 {
                return None;
            }
            let f = self.recv(left).await?;
            if pred(&f.message) {
                return Some(f.message);
            }
        }
    }

    /// Waits for the bye, returning its reason.
    pub async fn expect_bye(&mut self) -> (ByeReason, String) {
        match self
            .wait_for(5.0, |m| matches!(m, Message::Bye { .. }))
            .await
        {
            Some(Message::Bye { reason, text }) => (reason, text),
            other => panic!("expected a bye, got {other:?}"),
        }
    }

    pub async fn hello(&mut self, role: Role, token: &str, name: &str) -> Message {
        self.send(
            channel::CONTROL,
            Message::Hello(Hello {
                version: 1,
                role,
                token: token.into(),
                name: name.into(),
                resume: None,
            }),
        )
        .await;
        self.recv(5.0).await.expect("answer to hello").message
    }
}

/// An operator that said hello and claimed `robot`.
pub async fn operator(server: &TestServer, robot: &str) -> Peer {
    let mut p = Peer::connect(&server.url("/ws/operator")).await;
    let w = p.hello(Role::Operator, TOKEN, "op").await;
    assert!(matches!(w, Message::Welcome(_)), "{w:?}");
    p.send(
        channel::CONTROL,
        Message::Claim(farhand_protocol::message::Claim {
            robot_id: robot.into(),
            watch: false,
        }),
    )
    .await;
    p
}
