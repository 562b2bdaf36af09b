//! What the server benches share: a peer that runs a protocol session over a WebSocket
//! with Nagle off, as every live peer does.
#![allow(dead_code, unreachable_pub)]

use farhand_protocol::Message;
use farhand_protocol::message::{Hello, Role};
use farhand_protocol::session::Event;
use farhand_server::wire::{Wire, sleep_until_opt};
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message as WsMessage;

/// The WebSocket settings of every bench peer: a 4 KiB read buffer, as the server's and
/// the robot agent's (tungstenite's default 128 KiB is zeroed on every read).
pub fn ws_config() -> tokio_tungstenite::tungstenite::protocol::WebSocketConfig {
    let mut c = tokio_tungstenite::tungstenite::protocol::WebSocketConfig::default();
    c.read_buffer_size = 4096;
    c
}

/// A WebSocket to `url` with [`ws_config`] and Nagle off; a `wss://` URL accepts exactly
/// the certificate of [`bench_tls`].
pub async fn ws_connect(url: String) -> Ws {
    let tls = url.starts_with("wss://").then(|| {
        let cert =
            farhand_server::tls::load(&bench_tls().join("cert.pem"), &bench_tls().join("key.pem"))
                .unwrap()
                .cert;
        tokio_tungstenite::Connector::Rustls(farhand_server::tls::pinned_client(cert).unwrap())
    });
    let (ws, _) =
        tokio_tungstenite::connect_async_tls_with_config(url, Some(ws_config()), true, tls)
            .await
            .unwrap();
    ws
}

/// A directory with a self-signed `cert.pem` and `key.pem` for the TLS rows (made once
/// per process).
pub fn bench_tls() -> std::path::PathBuf {
    static DIR: std::sync::OnceLock<std::path::PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("farhand-bench-tls-{}", std::process::id()));
        farhand_server::cmd::cert::write_self_signed(&dir, &["localhost".into()], 2, true).unwrap();
        dir
    })
    .clone()
}

/// A hello with the bench's token.
pub fn hello(role: Role, name: &str) -> Hello {
    Hello {
        version: 1,
        role,
        token: "bench".into(),
        name: name.into(),
        resume: None,
    }
}

pub type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A bench peer: a WebSocket (Nagle off, as the server's sockets) with a protocol
/// session, as every live peer runs.
pub struct Peer {
    pub ws: Ws,
    pub wire: Wire,
}

impl Peer {
    pub async fn connect(url: String, hello: Hello) -> Peer {
        let ws = ws_connect(url).await;
        let mut p = Peer {
            ws,
            wire: Wire::hello(tokio::time::Instant::now(), hello),
        };
        p.flush().await;
        p
    }

    pub async fn flush(&mut self) {
        for b in self.wire.transmit() {
            self.ws.send(WsMessage::Binary(b.into())).await.unwrap();
        }
    }

    pub async fn send(&mut self, ch: u8, m: Message) {
        self.wire.send(ch, m).unwrap();
        self.flush().await;
    }

    /// The messages delivered by the next WebSocket message (the session's timers, its
    /// acks among them, run while it waits, as in every live peer).
    pub async fn next(&mut self) -> Vec<Message> {
        loop {
            let due = self.wire.deadline();
            tokio::select! {
                m = self.ws.next() => {
                    let Some(Ok(m)) = m else {
                        panic!("connection closed");
                    };
                    if let WsMessage::Binary(b) = m {
                        self.wire.input(&b);
                    }
                    break;
                }
                _ = sleep_until_opt(due), if due.is_some() => {
                    self.wire.timeout();
                    self.flush().await;
                }
            }
        }
        let out = self
            .wire
            .events()
            .into_iter()
            .filter_map(|e| match e {
                Event::Message { message, .. } | Event::Fitted { message, .. } => Some(message),
                _ => None,
            })
            .collect();
        self.flush().await;
        out
    }
}

/// A server on 127.0.0.1:0 without the built-in robot, links perfect, frame-rate limits
/// out of the way, at most `max_connections` sessions; returns its address and a sender
/// whose drop shuts it down.
pub async fn start_server(
    max_connections: usize,
) -> (std::net::SocketAddr, tokio::sync::oneshot::Sender<()>) {
    start_server_with(max_connections, false).await
}

/// [`start_server`], serving TLS with [`bench_tls`]'s pair when `tls`.
pub async fn start_server_with(
    max_connections: usize,
    tls: bool,
) -> (std::net::SocketAddr, tokio::sync::oneshot::Sender<()>) {
    let cfg = farhand_server::config::ServerConfig {
        addr: "127.0.0.1:0".parse().unwrap(),
        sim_robot: false,
        link_operator: "perfect".into(),
        link_robot: "perfect".into(),
        max_connections,
        max_msgs_per_sec: 10_000.0,
        max_msgs_burst: 10_000.0,
        web_dir: std::env::temp_dir(),
        tls_cert: tls.then(|| bench_tls().join("cert.pem")),
        tls_key: tls.then(|| bench_tls().join("key.pem")),
        ..farhand_server::config::ServerConfig::default()
    };
    let hub = farhand_server::hub::Hub::new(cfg, "bench".into());
    let listeners = farhand_server::server::bind(&hub).await.unwrap();
    let addr = listeners.tcp.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(farhand_server::server::run(hub, listeners, async {
        let _ = stopped.await;
    }));
    (addr, stop)
}

impl Peer {
    /// Connects to `url`, says `hello` and waits for the welcome.
    pub async fn welcomed(url: String, hello: Hello) -> Peer {
        let mut p = Peer::connect(url, hello).await;
        while !p
            .next()
            .await
            .iter()
            .any(|m| matches!(m, Message::Welcome(_)))
        {}
        p
    }

    /// Claims `robot` for this operator and waits for the answer.
    pub async fn claim(&mut self, robot: &str) {
        self.send(
            farhand_protocol::channel::CONTROL,
            Message::Claim(farhand_protocol::message::Claim {
                robot_id: robot.into(),
                watch: false,
            }),
        )
        .await;
        while !self
            .next()
            .await
            .iter()
            .any(|m| matches!(m, Message::ClaimResult(_)))
        {}
    }
}

/// The state a bench robot reports: at rest, following.
pub fn following_state() -> farhand_protocol::message::RobotState {
    farhand_protocol::message::RobotState {
        time_us: 0,
        joints: vec![0.0; 6],
        ee: farhand_protocol::message::Pose::default(),
        gripper: 1.0,
        flags: farhand_protocol::message::StatusFlags {
            following: true,
            ..Default::default()
        },
    }
}
