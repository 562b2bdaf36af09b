//! The HTTP application and the server's run loop.
//!
//! ```text
//!   TcpListener --http::serve (TLS with --tls-cert)--> app(hub): /api/*, /metrics, /ws/{operator,robot,dashboard}, static web/
//!   UdpSocket (optional) --> udp::serve
//!   built-in robot: agent::run over ws://<addr>/ws/robot (a real local connection; wss://
//!     accepting exactly the server's certificate when it serves TLS)
//!   shutdown: robots told to pause (hold), sessions closed with bye(shutdown)
//! ```

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::time::Duration;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::routing::{get, post, put};
use tokio::net::{TcpListener, UdpSocket};
use tower_http::services::ServeDir;

use crate::agent::{self, AgentConfig};
use crate::api;
use crate::hub::Hub;
use crate::tls::Tls;
use crate::ws;

/// The application: API, metrics, WebSockets and static files.
pub fn app(hub: Arc<Hub>) -> Router {
    // The client's wasm is about 3 MB and 1 MB gzipped: `scripts/build-client.sh` writes a
    // `.gz` beside each large built file, sent to browsers that accept gzip (most of the
    // page load on a slow operator link); other files go as they are.
    let static_files = tower::Layer::layer(
        &axum::middleware::map_response(static_headers),
        ServeDir::new(&hub.config.web_dir).precompressed_gzip(),
    );
    Router::new()
        .route("/api/health", get(api::health))
        .route("/api/version", get(api::version))
        .route("/api/sessions", get(api::sessions))
        .route("/api/robots", get(api::robots))
        .route("/api/robots/{id}", get(api::robot))
        .route("/api/robots/{id}/instruction", post(api::instruction))
        .route(
            "/api/robots/{id}/game",
            get(api::get_game).put(api::put_game),
        )
        .route("/api/link", get(api::get_link))
        .route("/api/link/{leg}", put(api::put_link))
        .route("/api/{*rest}", axum::routing::any(api::not_found))
        .route("/metrics", get(api::metrics))
        .route("/ws/operator", get(ws::operator))
        .route("/ws/robot", get(ws::robot))
        .route("/ws/dashboard", get(ws::dashboard))
        .fallback_service(static_files)
        .method_not_allowed_fallback(api::method_not_allowed)
        .layer(DefaultBodyLimit::max(api::MAX_BODY))
        .layer(axum::middleware::from_fn_with_state(
            hub.clone(),
            api::count_errors,
        ))
        .with_state(hub)
}

/// Headers of every static file: caches keep the gzip and the plain copy apart, and a
/// browser revalidates (a 304 when unchanged) instead of running a cached wasm against the
/// JS glue of a newer build, both of which keep their names across builds.
async fn static_headers<B>(mut resp: axum::http::Response<B>) -> axum::http::Response<B> {
    use axum::http::{HeaderValue, header};
    let h = resp.headers_mut();
    h.insert(header::VARY, HeaderValue::from_static("accept-encoding"));
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    resp
}

/// What a running server bound to.
#[derive(Debug, Clone, Copy)]
pub struct Bound {
    /// HTTP address.
    pub http: SocketAddr,
    /// UDP address, if any.
    pub udp: Option<SocketAddr>,
}

/// The listeners of a server ([`bind`]) and its TLS settings.
#[derive(Debug)]
pub struct Listeners {
    /// HTTP (or, with [`Self::tls`], HTTPS) and WebSockets.
    pub tcp: TcpListener,
    /// UDP robots, if configured.
    pub udp: Option<UdpSocket>,
    /// The certificate and key from `tls_cert` and `tls_key`, if configured.
    pub tls: Option<Tls>,
}

/// Loads the TLS files of `hub.config` (if any) and binds its listeners (HTTP, optional
/// UDP).
pub async fn bind(hub: &Hub) -> anyhow::Result<Listeners> {
    let tls = match (&hub.config.tls_cert, &hub.config.tls_key) {
        (Some(cert), Some(key)) => Some(crate::tls::load(cert, key)?),
        (None, None) => None,
        _ => anyhow::bail!("tls_cert and tls_key go together: give both or neither"),
    };
    let tcp = TcpListener::bind(hub.config.addr)
        .await
        .map_err(|e| anyhow::anyhow!("cannot listen on {}: {e}", hub.config.addr))?;
    let udp = match hub.config.udp {
        Some(a) => Some(
            UdpSocket::bind(a)
                .await
                .map_err(|e| anyhow::anyhow!("cannot bind UDP {a}: {e}"))?,
        ),
        None => None,
    };
    Ok(Listeners { tcp, udp, tls })
}

/// Serves until `shutdown` resolves, then closes every session (robots hold first) and
/// waits up to two seconds for them to say bye.
pub async fn run(
    hub: Arc<Hub>,
    listeners: Listeners,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let Listeners { tcp, udp, tls } = listeners;
    let http = tcp.local_addr()?;
    if let Some(u) = udp {
        tokio::spawn(crate::udp::serve(hub.clone(), u));
    }
    let mut agent_task = None;
    if hub.config.sim_robot {
        let cfg = AgentConfig {
            url: format!(
                "{}://{http}/ws/robot",
                if tls.is_some() { "wss" } else { "ws" }
            ),
            ca_file: None,
            pinned_cert: tls.as_ref().map(|t| t.cert.clone()),
            token: hub.token.clone(),
            robot_id: hub.config.sim_robot_id.clone(),
            deadman: hub.config.deadman(),
            state_hz: 30.0,
            reconnect: true,
            udp_seal: Default::default(),
        };
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
        let task = tokio::spawn(async move {
            if let Err(e) = agent::run(cfg, stop_rx).await {
                tracing::error!(error = %format!("{e:#}"), "built-in robot stopped");
            }
        });
        agent_task = Some((stop_tx, task));
    }
    let h = hub.clone();
    let (done_tx, done_rx) = tokio::sync::oneshot::channel::<()>();
    let graceful = async move {
        shutdown.await;
        tracing::info!("shutting down: robots hold, sessions close");
        h.begin_shutdown();
        // Give sessions their byes before the listener stops.
        let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
        while h.connections.load(Relaxed) + h.dashboard_connections.load(Relaxed) > 0
            && tokio::time::Instant::now() < deadline
        {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let _ = done_tx.send(());
    };
    crate::http::serve(tcp, tls, app(hub.clone()), hub.clone(), graceful).await;
    let _ = done_rx.await;
    if let Some((stop, task)) = agent_task {
        let _ = stop.send(true);
        let _ = tokio::time::timeout(Duration::from_secs(1), task).await;
    }
    Ok(())
}
