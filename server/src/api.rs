//! The REST API (JSON) and `/metrics`.
//!
//! Reads are open; writes (`PUT /api/link/{leg}`, `POST /api/robots/{id}/instruction`)
//! need the token (`Authorization: Bearer T` or `?token=T`). Every error is a 4xx with
//! `{"error": "..."}`; bodies are parsed here (not by the extractor) so that invalid
//! JSON gets the same shape.

use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;

use axum::Json;
use axum::body::Bytes;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use farhand_protocol::message::Instruction;
use serde::Deserialize;

use crate::hub::{Hub, RouteError};
use crate::link::{Leg, LinkParams, PRESETS};
use crate::pipeline::{describe, validate_instruction};
use crate::ws::{TokenQuery, presented_token};

/// Largest request body accepted, bytes.
pub const MAX_BODY: usize = 16 * 1024;

/// An HTTP error with a JSON body `{"error": "..."}`.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    message: String,
}

impl ApiError {
    /// An error with a status and message.
    pub fn new(status: StatusCode, message: impl Into<String>) -> Self {
        ApiError {
            status,
            message: message.into(),
        }
    }

    fn bad(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, message)
    }
}

/// A JSON error response.
pub fn json_error(status: StatusCode, message: &str) -> Response {
    (status, Json(serde_json::json!({ "error": message }))).into_response()
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        json_error(self.status, &self.message)
    }
}

impl From<RouteError> for ApiError {
    fn from(e: RouteError) -> Self {
        let status = match e {
            RouteError::UnknownRobot(_) => StatusCode::NOT_FOUND,
            RouteError::NotController(_) => StatusCode::CONFLICT,
            RouteError::Busy(_) => StatusCode::SERVICE_UNAVAILABLE,
        };
        ApiError::new(status, e.to_string())
    }
}

/// Counts client errors for `/metrics`.
pub async fn count_errors(
    State(hub): State<Arc<Hub>>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let path = req.uri().path();
    let api = path.starts_with("/api/") || path.starts_with("/ws/");
    let resp = next.run(req).await;
    let status = resp.status();
    if status.is_client_error() {
        hub.metrics.http_client_errors.fetch_add(1, Relaxed);
    }
    let json = resp
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    if !api || json || !(status.is_client_error() || status.is_server_error()) {
        return resp;
    }
    // An error from the framework itself (a path that is not UTF-8, a repeated query
    // parameter, a WebSocket route asked without an upgrade) comes as plain text: the API's
    // errors are JSON, so it is wrapped, its text kept, its other headers too.
    let (mut parts, body) = resp.into_parts();
    let text = axum::body::to_bytes(body, 4096)
        .await
        .map(|b| String::from_utf8_lossy(&b).trim().to_string())
        .unwrap_or_default();
    let message = if text.is_empty() {
        status.canonical_reason().unwrap_or("error").to_string()
    } else {
        text
    };
    let body = serde_json::json!({ "error": message }).to_string();
    parts.headers.remove(header::CONTENT_LENGTH);
    parts.headers.insert(
        header::CONTENT_TYPE,
        header::HeaderValue::from_static("application/json"),
    );
    Response::from_parts(parts, axum::body::Body::from(body))
}

fn authorize(hub: &Hub, headers: &HeaderMap, query: &TokenQuery) -> Result<(), ApiError> {
    match presented_token(headers, query) {
        Some(t) if hub.token_ok(&t) => Ok(()),
        Some(_) => Err(ApiError::new(StatusCode::UNAUTHORIZED, "wrong token")),
        None => Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "token required (Authorization: Bearer T or ?token=T)",
        )),
    }
}

/// A request body of at most [`MAX_BODY`] bytes (the router's `DefaultBodyLimit`), read like
/// axum's `Bytes` but refused with the API's JSON error (413 for a larger body) instead of
/// axum's plain-text one. The body has the request head's deadline (`header_timeout_ms`)
/// to arrive whole: a body announced and then not sent is answered 408 and its connection
/// closed, so it cannot hold a connection place.
pub struct Body(Bytes);

impl axum::extract::FromRequest<Arc<Hub>> for Body {
    type Rejection = ApiError;

    async fn from_request(req: axum::extract::Request, hub: &Arc<Hub>) -> Result<Self, ApiError> {
        let limit = std::time::Duration::from_millis(hub.config.header_timeout_ms);
        let Ok(read) = tokio::time::timeout(limit, Bytes::from_request(req, hub)).await else {
            hub.metrics.http_body_timeouts.fetch_add(1, Relaxed);
            return Err(ApiError::new(
                StatusCode::REQUEST_TIMEOUT,
                format!("body not received within {} ms", limit.as_millis()),
            ));
        };
        read.map(Body).map_err(|e| match e.status() {
            StatusCode::PAYLOAD_TOO_LARGE => ApiError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                format!("body larger than {MAX_BODY} bytes"),
            ),
            status => ApiError::new(status, e.body_text()),
        })
    }
}

/// A write's token check (`Authorization: Bearer T` or `?token=T`), as an extractor that
/// runs before [`Body`]: a request without the token is answered 401 at once, its body
/// never read.
pub struct Authorized;

impl axum::extract::FromRequestParts<Arc<Hub>> for Authorized {
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        hub: &Arc<Hub>,
    ) -> Result<Self, ApiError> {
        let query = Query::<TokenQuery>::try_from_uri(&parts.uri)
            .map_err(|e| ApiError::bad(format!("invalid query: {}", e.body_text())))?;
        authorize(hub, &parts.headers, &query).map(|()| Authorized)
    }
}

fn parse_json<T: serde::de::DeserializeOwned>(body: &[u8]) -> Result<T, ApiError> {
    serde_json::from_slice(body).map_err(|e| ApiError::bad(format!("invalid JSON: {e}")))
}

/// `GET /api/health`
pub async fn health(State(hub): State<Arc<Hub>>) -> Json<serde_json::Value> {
    Json(serde_json::json!({
        "status": if hub.shutting_down() { "shutting_down" } else { "ok" },
        "version": env!("CARGO_PKG_VERSION"),
        "protocol_version": farhand_protocol::VERSION,
        "uptime_s": hub.epoch.elapsed().as_secs_f64(),
        "robots": hub.robots().len(),
        "sessions": hub.sessions().len(),
    }))
}

/// `GET /api/version`
pub async fn version() -> Json<serde_json::Value> {
    Json(serde_json::json!({
        "version": env!("CARGO_PKG_VERSION"),
        "protocol_version": farhand_protocol::VERSION,
    }))
}

/// `GET /api/sessions`
pub async fn sessions(State(hub): State<Arc<Hub>>) -> Response {
    Json(hub.sessions()).into_response()
}

/// `GET /api/robots`
pub async fn robots(State(hub): State<Arc<Hub>>) -> Response {
    Json(hub.robots()).into_response()
}

/// `GET /api/robots/{id}`
pub async fn robot(
    State(hub): State<Arc<Hub>>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    hub.robots()
        .into_iter()
        .find(|r| r.id == id)
        .map(|r| Json(r).into_response())
        .ok_or_else(|| ApiError::new(StatusCode::NOT_FOUND, format!("unknown robot {id:?}")))
}

/// `GET /api/robots/{id}/game`: the finger-guessing game (`on`, `view`, `rounds`).
pub async fn get_game(
    State(hub): State<Arc<Hub>>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    if !hub.has_robot(&id) {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            format!("unknown robot {id:?}"),
        ));
    }
    Ok(Json(hub.game(&id)).into_response())
}

/// The body of `PUT /api/robots/{id}/game`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GameBody {
    on: bool,
}

/// `PUT /api/robots/{id}/game` with `{"on": true|false}` (token required): the robot's
/// gripper plays rock-paper-scissors against the hand of the operator who controls it.
pub async fn put_game(
    State(hub): State<Arc<Hub>>,
    Path(id): Path<String>,
    _: Authorized,
    Body(body): Body,
) -> Result<Response, ApiError> {
    let b: GameBody = parse_json(&body).map_err(|e| {
        ApiError::new(
            e.status,
            format!("{}; expected {{\"on\": true}}", e.message),
        )
    })?;
    let slot = hub.set_game(&id, b.on).map_err(|e| match e {
        RouteError::UnknownRobot(_) => ApiError::new(StatusCode::NOT_FOUND, e.to_string()),
        e => ApiError::from(e),
    })?;
    Ok(Json(slot).into_response())
}

/// The body of `POST /api/robots/{id}/instruction` ([`instruction_body`]).
#[derive(Debug)]
enum InstructionBody {
    Text { text: String },
    Instruction(Instruction),
}

/// The body of an instruction request: `{"text": ...}` alone, or an instruction's fields,
/// with the error naming what is wrong (the field, the value), not only that neither form
/// matched; text beside an instruction's fields is refused rather than one of them ignored.
fn instruction_body(body: &[u8]) -> Result<InstructionBody, String> {
    let v: serde_json::Value =
        serde_json::from_slice(body).map_err(|e| format!("invalid JSON: {e}"))?;
    let Some(o) = v.as_object() else {
        return Err("the body is not a JSON object".into());
    };
    if o.contains_key("text") {
        if o.len() > 1 {
            return Err("give the text or an instruction's fields, not both".into());
        }
        return match o.get("text") {
            Some(serde_json::Value::String(t)) => Ok(InstructionBody::Text { text: t.clone() }),
            _ => Err("text must be a string".into()),
        };
    }
    // (from the bytes, not the value: a key given twice is refused, not the last one taken)
    serde_json::from_slice(body)
        .map(InstructionBody::Instruction)
        .map_err(|e| format!("invalid instruction: {e}"))
}

/// `POST /api/robots/{id}/instruction` with an Instruction as JSON or `{"text": "..."}`
/// (parsed like speech by the instruction parser, `perceive::Understood`; a text it is
/// unsure of is refused with 400 and the reason).
pub async fn instruction(
    State(hub): State<Arc<Hub>>,
    Path(id): Path<String>,
    _: Authorized,
    Body(body): Body,
) -> Result<Response, ApiError> {
    let parsed = instruction_body(&body).map_err(|e| {
        ApiError::bad(format!(
            "{e}; expected an instruction {{\"op\":\"move\",\"dir\":\"left\",\"val\":10,\"unit\":\"cm\",\"source\":\"api\",\"confidence\":1}} or {{\"text\":\"move 10 cm left\"}}"
        ))
    })?;
    let instr = match parsed {
        InstructionBody::Text { text } => crate::perceive::Understood::default()
            .instruction(&text, None, farhand_protocol::message::Source::Api)
            .map_err(ApiError::bad)?,
        InstructionBody::Instruction(i) => {
            validate_instruction(&i).map_err(ApiError::bad)?;
            i
        }
    };
    if !hub.has_robot(&id) {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            format!("unknown robot {id:?}"),
        ));
    }
    hub.send_instruction(&id, instr.clone(), None)?;
    Ok(Json(serde_json::json!({
        "robot": id,
        "sent": instr,
        "text": describe(&instr),
    }))
    .into_response())
}

/// The link state as JSON.
pub fn link_json(hub: &Hub) -> serde_json::Value {
    serde_json::json!({
        "operator": hub.link(Leg::Operator),
        "robot": hub.link(Leg::Robot),
        "presets": PRESETS,
        "active": {
            "operator": crate::link::preset_name(&hub.link(Leg::Operator)),
            "robot": crate::link::preset_name(&hub.link(Leg::Robot)),
        },
    })
}

/// `GET /api/link`
pub async fn get_link(State(hub): State<Arc<Hub>>) -> Json<serde_json::Value> {
    Json(link_json(&hub))
}

/// The body of `PUT /api/link/{leg}`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PresetBody {
    preset: String,
}

/// `PUT /api/link/{leg}` with `{"preset": "paper"}` or explicit fields (absent fields are
/// those of `lan`: no impairment).
pub async fn put_link(
    State(hub): State<Arc<Hub>>,
    Path(leg): Path<String>,
    _: Authorized,
    Body(body): Body,
) -> Result<Response, ApiError> {
    let leg = Leg::parse(&leg).ok_or_else(|| {
        ApiError::new(
            StatusCode::NOT_FOUND,
            format!("unknown leg {leg:?} (operator or robot)"),
        )
    })?;
    let value: serde_json::Value = parse_json(&body)?;
    if !value.is_object() {
        // (an array was taken as the fields in order: `[]` reset the leg to perfect)
        return Err(ApiError::bad(
            "the body must be a JSON object: {\"preset\": ...} or named fields",
        ));
    }
    let params = if value.get("preset").is_some() {
        let p: PresetBody = serde_json::from_value(value)
            .map_err(|e| ApiError::bad(format!("invalid preset body: {e}")))?;
        crate::link::preset(&p.preset).map_err(|_| {
            ApiError::bad(format!(
                "unknown preset {:?} (known: {})",
                p.preset,
                PRESETS.join(", ")
            ))
        })?
    } else {
        let p: LinkParams = serde_json::from_value(value)
            .map_err(|e| ApiError::bad(format!("invalid link parameters: {e}")))?;
        p.check().map_err(|e| ApiError::bad(e.to_string()))?
    };
    hub.set_link(leg, params.clone());
    Ok(Json(serde_json::json!({ "leg": leg.name(), "params": params })).into_response())
}

/// `GET /metrics`
pub async fn metrics(State(hub): State<Arc<Hub>>) -> Response {
    let body = hub.metrics.render(&hub.gauges());
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        body,
    )
        .into_response()
}

/// A short metrics summary for dashboards.
pub fn metrics_summary(hub: &Hub) -> serde_json::Value {
    let m = &hub.metrics;
    let frames_in: serde_json::Map<_, _> = (0..=farhand_protocol::channel::VIEWER)
        .map(|c| {
            (
                farhand_protocol::channel::name(c).to_string(),
                m.frames_in(c).into(),
            )
        })
        .collect();
    serde_json::json!({
        "type": "metrics",
        "uptime_s": hub.epoch.elapsed().as_secs_f64(),
        "frames_in": frames_in,
        "crc_failures": m.frame_errors("crc_mismatch"),
        "udp_auth_failures": m.frame_errors("bad_tag") + m.frame_errors("unsealed") + m.frame_errors("bad_cookie") + m.frame_errors("unencrypted"),
        "late_hand_frames": m.late_hand_frames.load(Relaxed),
        "hand_samples_gated": m.hand_samples_gated.load(Relaxed),
        "hand_filter_restarts": m.hand_filter_restarts.load(Relaxed),
        "retransmissions": m.retransmissions.load(Relaxed),
        "fitted_samples": m.fitted_samples.load(Relaxed),
        "skipped_samples": m.skipped_samples.load(Relaxed),
        "motion_targets": m.motion_targets.load(Relaxed),
        "instructions": m.instructions.load(Relaxed),
        "relay_latency_count": m.relay_latency.count(),
        "relay_latency_p50_le_s": m.relay_latency.quantile_upper_bound(0.5),
        "relay_latency_p99_le_s": m.relay_latency.quantile_upper_bound(0.99),
        "connections": hub.connections.load(Relaxed),
        "dashboards": hub.dashboard_connections.load(Relaxed),
        "http_connections": m.http_connections.load(Relaxed),
        "http_refused": m.http_refused.load(Relaxed),
        "http_header_timeouts": m.http_header_timeouts.load(Relaxed),
        "http_body_timeouts": m.http_body_timeouts.load(Relaxed),
        "tls_handshake_failures": m.tls_handshake_failures.load(Relaxed),
        "ws_refused": m.ws_refused.load(Relaxed),
        "sessions": hub.sessions(),
    })
}

/// Unknown `/api/*` paths.
pub async fn not_found() -> ApiError {
    ApiError::new(StatusCode::NOT_FOUND, "no such endpoint")
}

/// A known path with a method it does not take (`DELETE /api/robots`): 405 with the same
/// JSON error as every other.
pub async fn method_not_allowed(method: axum::http::Method) -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        format!("{method} is not allowed here"),
    )
}
