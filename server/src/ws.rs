//! WebSocket endpoints: `/ws/operator` and `/ws/robot` (binary protocol frames, one per
//! message) and `/ws/dashboard` (JSON events, read-only).
//!
//! Before the upgrade: the Origin header must be absent (non-browser peers), the server's
//! own origin, or one of the configured origins; a token given as `?token=` or
//! `Authorization: Bearer` must be right (refused with HTTP 401 JSON otherwise; without
//! one the Hello must carry it); the connection count must be under the limit (else the
//! peer gets a `Bye{too_many}`). Messages are bounded by [`WS_MESSAGE_LIMIT`]; frames
//! above the protocol's own limit get a `Bye{protocol_error}`.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::time::Duration;

use axum::Extension;
use axum::extract::ws::{Message as WsMessage, WebSocket, WebSocketUpgrade};
use axum::extract::{ConnectInfo, Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use farhand_protocol::message::{ByeReason, Role};
use serde::Deserialize;

use crate::api::{ApiError, json_error};
use crate::conn::{self, ConnSlot, Inbound, PeerIo, Preauth};
use crate::hub::Hub;

/// Largest WebSocket message read at all (frames are at most 1228 bytes; up to this size
/// an oversized one still gets a clear bye).
pub const WS_MESSAGE_LIMIT: usize = 64 * 1024;
/// Read buffer of a WebSocket connection (see DESIGN.md, performance notes).
pub const WS_READ_BUFFER: usize = 4 * 1024;
/// Largest message or frame a dashboard may send (it sends nothing but control frames;
/// anything larger closes it before its payload is buffered).
pub const DASHBOARD_MESSAGE_LIMIT: usize = 4 * 1024;
/// A dashboard that takes no event for this long (it stopped reading, or its link did) is
/// closed, so that it does not keep its place in the dashboards' pool.
pub const DASHBOARD_SEND_TIMEOUT: Duration = Duration::from_secs(10);

/// Messages a second a dashboard may send (it needs none; a browser's pongs, a page's
/// keepalives): beyond [`DASHBOARD_INPUT_BURST`] more than this rate, it is closed.
pub const DASHBOARD_INPUT_PER_S: f64 = 10.0;
/// See [`DASHBOARD_INPUT_PER_S`].
pub const DASHBOARD_INPUT_BURST: f64 = 50.0;

/// The query of an upgrade request.
#[derive(Debug, Deserialize, Default)]
pub struct TokenQuery {
    /// Access token.
    pub token: Option<String>,
}

/// The token presented with a request (`?token=` or `Authorization: Bearer`).
pub fn presented_token(headers: &HeaderMap, query: &TokenQuery) -> Option<String> {
    if let Some(t) = &query.token {
        return Some(t.clone());
    }
    let v = headers.get(header::AUTHORIZATION)?.to_str().ok()?;
    v.strip_prefix("Bearer ").map(|t| t.trim().to_string())
}

/// Whether the request's Origin is acceptable.
pub fn origin_ok(hub: &Hub, headers: &HeaderMap) -> bool {
    let Some(origin) = headers.get(header::ORIGIN) else {
        return true;
    };
    let Ok(origin) = origin.to_str() else {
        return false;
    };
    if hub
        .config
        .allowed_origins
        .iter()
        .any(|o| o.eq_ignore_ascii_case(origin) || o == "*")
    {
        return true;
    }
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok());
    match (host, origin.split_once("://")) {
        (Some(host), Some((scheme, rest))) => {
            (scheme == "http" || scheme == "https") && rest.eq_ignore_ascii_case(host)
        }
        _ => false,
    }
}

fn check_upgrade(hub: &Hub, headers: &HeaderMap, query: &TokenQuery) -> Result<Preauth, ApiError> {
    if !origin_ok(hub, headers) {
        hub.metrics.ws_refused.fetch_add(1, Relaxed);
        return Err(ApiError::new(StatusCode::FORBIDDEN, "origin not allowed"));
    }
    match presented_token(headers, query) {
        Some(t) if hub.token_ok(&t) => Ok(Preauth::Token),
        Some(_) => {
            hub.metrics.ws_refused.fetch_add(1, Relaxed);
            Err(ApiError::new(StatusCode::UNAUTHORIZED, "wrong token"))
        }
        None => Ok(Preauth::None),
    }
}

/// The transport of one WebSocket connection.
#[derive(Debug)]
pub struct WsIo(pub WebSocket);

impl PeerIo for WsIo {
    async fn recv(&mut self) -> Inbound {
        match self.0.recv().await {
            None => Inbound::Closed,
            Some(Ok(WsMessage::Binary(b))) => Inbound::Binary(b.to_vec()),
            Some(Ok(WsMessage::Text(t))) => Inbound::Text(t.len()),
            Some(Ok(WsMessage::Close(_))) => Inbound::Closed,
            // pings and pongs (answered by the socket itself)
            Some(Ok(_)) => Inbound::Control,
            Some(Err(e)) => {
                use tokio_tungstenite::tungstenite::Error as TE;
                use tokio_tungstenite::tungstenite::error::CapacityError;
                let inner = e.into_inner();
                match inner.downcast_ref::<TE>() {
                    Some(TE::Capacity(CapacityError::MessageTooLong { size, .. })) => {
                        Inbound::Oversized(*size)
                    }
                    _ => Inbound::Closed,
                }
            }
        }
    }

    async fn send(&mut self, bytes: Vec<u8>) -> Result<(), ()> {
        self.0
            .send(WsMessage::Binary(bytes.into()))
            .await
            .map_err(|_| ())
    }

    async fn close(&mut self) {
        let _ = self.0.send(WsMessage::Close(None)).await;
    }

    fn transport(&self) -> &'static str {
        "websocket"
    }
}

fn remote_addr(r: Option<Extension<ConnectInfo<SocketAddr>>>) -> String {
    r.map_or_else(
        || "unknown".to_string(),
        |Extension(ConnectInfo(a))| a.to_string(),
    )
}

fn remote_ip(r: &Option<Extension<ConnectInfo<SocketAddr>>>) -> Option<std::net::IpAddr> {
    r.as_ref().map(|Extension(ConnectInfo(a))| a.ip())
}

fn upgrade(
    hub: Arc<Hub>,
    ws: WebSocketUpgrade,
    headers: HeaderMap,
    query: TokenQuery,
    remote: Option<Extension<ConnectInfo<SocketAddr>>>,
    role: Role,
) -> Response {
    let preauth = match check_upgrade(&hub, &headers, &query) {
        Ok(p) => p,
        Err(e) => return e.into_response(),
    };
    // Without a valid token in the URL the connection must still authenticate with its
    // Hello; until then it counts against its address's pending limit.
    let pending = match (preauth, remote_ip(&remote)) {
        (Preauth::None, Some(ip)) => match hub.pending_hello(ip) {
            Some(p) => Some(p),
            None => {
                hub.metrics.ws_refused.fetch_add(1, Relaxed);
                return json_error(
                    StatusCode::TOO_MANY_REQUESTS,
                    "too many connections from this address waiting for their hello",
                );
            }
        },
        _ => None,
    };
    let remote = remote_addr(remote);
    let slot = ConnSlot::acquire(&hub);
    ws.read_buffer_size(WS_READ_BUFFER)
        .max_message_size(WS_MESSAGE_LIMIT)
        .max_frame_size(WS_MESSAGE_LIMIT)
        .on_upgrade(move |socket| async move {
            let mut io = WsIo(socket);
            let Some(_slot) = slot else {
                hub.metrics.ws_refused.fetch_add(1, Relaxed);
                conn::bye(&hub, &mut io, ByeReason::TooMany, "too many connections").await;
                return;
            };
            conn::run(hub, io, role, preauth, pending, remote).await;
        })
}

/// `GET /ws/operator`
pub async fn operator(
    State(hub): State<Arc<Hub>>,
    remote: Option<Extension<ConnectInfo<SocketAddr>>>,
    headers: HeaderMap,
    Query(q): Query<TokenQuery>,
    ws: WebSocketUpgrade,
) -> Response {
    upgrade(hub, ws, headers, q, remote, Role::Operator)
}

/// `GET /ws/robot`
pub async fn robot(
    State(hub): State<Arc<Hub>>,
    remote: Option<Extension<ConnectInfo<SocketAddr>>>,
    headers: HeaderMap,
    Query(q): Query<TokenQuery>,
    ws: WebSocketUpgrade,
) -> Response {
    upgrade(hub, ws, headers, q, remote, Role::Robot)
}

/// `GET /ws/dashboard`: read-only JSON events. First a `snapshot` event, then hub events
/// (`robot_state`, `session_open`, `claim`, `link`, `instruction`, ...) and a `metrics`
/// event every second.
pub async fn dashboard(
    State(hub): State<Arc<Hub>>,
    remote: Option<Extension<ConnectInfo<SocketAddr>>>,
    headers: HeaderMap,
    ws: WebSocketUpgrade,
) -> Response {
    let remote = remote_addr(remote);
    if !origin_ok(&hub, &headers) {
        hub.metrics.ws_refused.fetch_add(1, Relaxed);
        return json_error(StatusCode::FORBIDDEN, "origin not allowed");
    }
    let Some(slot) = ConnSlot::acquire_dashboard(&hub) else {
        hub.metrics.ws_refused.fetch_add(1, Relaxed);
        return json_error(StatusCode::SERVICE_UNAVAILABLE, "too many dashboards");
    };
    ws.read_buffer_size(WS_READ_BUFFER)
        .max_message_size(DASHBOARD_MESSAGE_LIMIT)
        .max_frame_size(DASHBOARD_MESSAGE_LIMIT)
        .on_upgrade(move |socket| async move {
            let _slot = slot;
            run_dashboard(hub, socket, remote).await;
        })
}

async fn run_dashboard(hub: Arc<Hub>, mut socket: WebSocket, remote: String) {
    let session = hub.register_dashboard(remote);
    let (recent, mut events) = hub.dashboard_events();
    let mut shutdown = hub.shutdown_watch();
    let recent: Vec<serde_json::Value> = recent
        .iter()
        .filter_map(|e| serde_json::from_str(e).ok())
        .collect();
    let snapshot = serde_json::json!({
        "type": "snapshot",
        "session": session,
        "robots": hub.robots(),
        "sessions": hub.sessions(),
        "link": crate::api::link_json(&hub),
        "recent_events": recent,
    });
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    // A dashboard only listens: what it sends (pings included) is limited, and more closes it.
    let mut input = crate::conn::RateLimit::new(
        DASHBOARD_INPUT_PER_S,
        DASHBOARD_INPUT_BURST,
        tokio::time::Instant::now(),
    );
    if send_dashboard(&mut socket, snapshot.to_string()).await {
        loop {
            let msg = tokio::select! {
                _ = shutdown.changed() => {
                    send_dashboard(&mut socket, serde_json::json!({"type": "bye", "reason": "shutdown"}).to_string()).await;
                    break;
                }
                ev = events.recv() => match ev {
                    Ok(e) => e.to_string(),
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                        serde_json::json!({"type": "lagged", "missed": n}).to_string()
                    }
                    Err(_) => break,
                },
                _ = tick.tick() => crate::api::metrics_summary(&hub).to_string(),
                m = socket.recv() => match m {
                    Some(Ok(WsMessage::Close(_))) | None | Some(Err(_)) => break,
                    Some(Ok(_)) if input.take(tokio::time::Instant::now()) => continue,
                    Some(Ok(_)) => {
                        hub.metrics.frame_error("unsolicited");
                        break;
                    }
                },
            };
            if !send_dashboard(&mut socket, msg).await {
                break;
            }
        }
    }
    let _ = tokio::time::timeout(Duration::from_secs(1), socket.send(WsMessage::Close(None))).await;
    hub.unregister(session, 0);
}

/// Sends one event to a dashboard within [`DASHBOARD_SEND_TIMEOUT`]; false when it failed
/// or took longer (the dashboard is then closed).
async fn send_dashboard(socket: &mut WebSocket, text: String) -> bool {
    matches!(
        tokio::time::timeout(
            DASHBOARD_SEND_TIMEOUT,
            socket.send(WsMessage::Text(text.into()))
        )
        .await,
        Ok(Ok(()))
    )
}
