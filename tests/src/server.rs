//! The server under test, in-process on `127.0.0.1:0` (HTTP + UDP), through its library
//! API: `Hub::new`, `server::bind`, `server::run(hub, listeners, shutdown)`.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use farhand_server::config::ServerConfig;
use farhand_server::hub::{Hub, RobotView};
use tokio::sync::oneshot;

use crate::http::{self, HttpError, Response};

/// The token the test servers use.
pub const TOKEN: &str = "farhand-test-token";

/// A running server; shuts down when dropped.
#[derive(Debug)]
pub struct TestServer {
    /// The hub (for direct inspection).
    pub hub: Arc<Hub>,
    /// HTTP/WebSocket address.
    pub http: SocketAddr,
    /// UDP robot transport address.
    pub udp: SocketAddr,
    stop: Option<oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<anyhow::Result<()>>>,
}

/// The configuration the tests start from: loopback, UDP on, no built-in robot, no
/// simulated impairment inside the server (the proxy impairs the real sockets).
pub fn test_config(deadman_ms: u64) -> ServerConfig {
    ServerConfig {
        addr: SocketAddr::from(([127, 0, 0, 1], 0)),
        udp: Some(SocketAddr::from(([127, 0, 0, 1], 0))),
        token: Some(TOKEN.to_string()),
        sim_robot: false,
        deadman_ms,
        link_operator: "perfect".into(),
        link_robot: "perfect".into(),
        ..ServerConfig::default()
    }
}

impl TestServer {
    /// Starts a server with `config`.
    pub async fn start(config: ServerConfig) -> anyhow::Result<TestServer> {
        config.check()?;
        let hub = Hub::new(config, TOKEN.to_string());
        let listeners = farhand_server::server::bind(&hub).await?;
        let http = listeners.tcp.local_addr()?;
        let udp_addr = listeners
            .udp
            .as_ref()
            .ok_or_else(|| anyhow::anyhow!("config has no UDP address"))?
            .local_addr()?;
        let (stop, rx) = oneshot::channel();
        let task = tokio::spawn(farhand_server::server::run(
            hub.clone(),
            listeners,
            async move {
                let _ = rx.await;
            },
        ));
        Ok(TestServer {
            hub,
            http,
            udp: udp_addr,
            stop: Some(stop),
            task: Some(task),
        })
    }

    /// `GET path`.
    pub async fn get(&self, path: &str) -> Result<Response, HttpError> {
        http::request(self.http, "GET", path, None, None).await
    }

    /// `POST`/`PUT` with the token and a JSON body.
    pub async fn send(&self, method: &str, path: &str, body: &str) -> Result<Response, HttpError> {
        http::request(self.http, method, path, Some(TOKEN), Some(body)).await
    }

    /// `POST /api/robots/{id}/instruction` with `{"text": text}`; errors on a non-2xx.
    pub async fn instruct(&self, robot: &str, text: &str) -> anyhow::Result<()> {
        let body = serde_json::json!({ "text": text }).to_string();
        let r = self
            .send("POST", &format!("/api/robots/{robot}/instruction"), &body)
            .await?;
        if r.status / 100 != 2 {
            anyhow::bail!("instruction {text:?}: HTTP {}: {}", r.status, r.body);
        }
        Ok(())
    }

    /// One series of `/metrics`.
    pub async fn metric(&self, name: &str) -> anyhow::Result<f64> {
        let r = self.get("/metrics").await?;
        http::metric(&r.body, name).ok_or_else(|| anyhow::anyhow!("no series {name} in /metrics"))
    }

    /// The robot as `GET /api/robots` shows it.
    pub fn robot_view(&self, id: &str) -> Option<RobotView> {
        self.hub.robots().into_iter().find(|r| r.id == id)
    }

    /// Stops the server and waits (bounded) for it.
    pub async fn shutdown(mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.task.take() {
            let _ = tokio::time::timeout(Duration::from_secs(4), t).await;
        }
    }
}

impl Drop for TestServer {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.task.take() {
            t.abort();
        }
    }
}

/// Polls `f` every 10 ms until it returns `Some`, or fails after `timeout`.
pub async fn wait_for<T>(
    what: &str,
    timeout: Duration,
    mut f: impl FnMut() -> Option<T>,
) -> anyhow::Result<T> {
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Ok(v);
        }
        if tokio::time::Instant::now() >= deadline {
            anyhow::bail!("timed out after {timeout:?} waiting for {what}");
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}
