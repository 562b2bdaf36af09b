//! The REST API through `app(hub)` with `tower::ServiceExt::oneshot`.

mod common;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use farhand_server::hub::Hub;
use farhand_server::link::Leg;
use farhand_server::server::app;
use tower::ServiceExt;

async fn call(
    hub: &std::sync::Arc<Hub>,
    method: &str,
    uri: &str,
    token: Option<&str>,
    body: &str,
) -> (StatusCode, serde_json::Value, String) {
    let mut req = Request::builder().method(method).uri(uri);
    if let Some(t) = token {
        req = req.header("authorization", format!("Bearer {t}"));
    }
    let resp = app(hub.clone())
        .oneshot(req.body(Body::from(body.to_string())).unwrap())
        .await
        .unwrap();
    let status = resp.status();
    let bytes = axum::body::to_bytes(resp.into_body(), 1 << 20)
        .await
        .unwrap();
    let text = String::from_utf8_lossy(&bytes).to_string();
    let json = serde_json::from_str(&text).unwrap_or(serde_json::Value::Null);
    (status, json, text)
}

fn hub() -> std::sync::Arc<Hub> {
    Hub::new(common::config(false), common::TOKEN.into())
}

fn error_of(v: &serde_json::Value) -> &str {
    v["error"]
        .as_str()
        .unwrap_or_else(|| panic!("no error field in {v}"))
}

#[tokio::test]
async fn health_version_sessions_robots() {
    let h = hub();
    let (s, v, _) = call(&h, "GET", "/api/health", None, "").await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["status"], "ok");
    assert_eq!(v["version"], env!("CARGO_PKG_VERSION"));
    let (s, v, _) = call(&h, "GET", "/api/version", None, "").await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["protocol_version"], 1);
    let (_, v, _) = call(&h, "GET", "/api/robots", None, "").await;
    assert_eq!(v, serde_json::json!([]));
    let (_, v, _) = call(&h, "GET", "/api/sessions", None, "").await;
    assert_eq!(v, serde_json::json!([]));
    let (s, v, _) = call(&h, "GET", "/api/robots/nope", None, "").await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert!(error_of(&v).contains("nope"));
    let (s, v, _) = call(&h, "GET", "/api/whatever", None, "").await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert_eq!(error_of(&v), "no such endpoint");
}

#[tokio::test]
async fn link_get_and_put() {
    let h = hub();
    let (s, v, _) = call(&h, "GET", "/api/link", None, "").await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["operator"]["loss"], 0.0);
    assert_eq!(v["operator"]["delay_ms"], 0.5, "the lan preset at start");
    assert_eq!(v["active"]["operator"], "lan");
    assert!(
        v["presets"]
            .as_array()
            .unwrap()
            .iter()
            .any(|p| p == "paper")
    );

    let (s, v, _) = call(
        &h,
        "PUT",
        "/api/link/robot",
        Some(common::TOKEN),
        r#"{"preset":"paper"}"#,
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["params"]["rate_bps"], 45000.0);
    assert_eq!(h.link(Leg::Robot).rate_bps, 45000.0);
    assert_eq!(
        h.link(Leg::Operator),
        farhand_server::link::preset("lan").unwrap()
    );

    let (s, _, _) = call(
        &h,
        "PUT",
        "/api/link/operator",
        Some(common::TOKEN),
        r#"{"loss":0.1,"delay_ms":20}"#,
    )
    .await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(h.link(Leg::Operator).loss, 0.1);
    assert_eq!(h.link(Leg::Operator).delay_ms, 20.0);
    assert_eq!(h.link(Leg::Operator).corrupt, 0.0);
    let (_, v, _) = call(&h, "GET", "/api/link", None, "").await;
    assert_eq!(v["active"]["robot"], "paper");
    assert_eq!(
        v["active"]["operator"],
        serde_json::Value::Null,
        "custom: no preset"
    );

    // Bad input: each a 4xx with a JSON error, and nothing changed.
    for (uri, token, body, status, needle) in [
        (
            "/api/link/robot",
            None,
            r#"{"preset":"lan"}"#,
            StatusCode::UNAUTHORIZED,
            "token",
        ),
        (
            "/api/link/robot",
            Some("wrong"),
            r#"{"preset":"lan"}"#,
            StatusCode::UNAUTHORIZED,
            "wrong token",
        ),
        (
            "/api/link/moon",
            Some(common::TOKEN),
            r#"{"preset":"lan"}"#,
            StatusCode::NOT_FOUND,
            "unknown leg",
        ),
        (
            "/api/link/robot",
            Some(common::TOKEN),
            r#"{"preset":"mars"}"#,
            StatusCode::BAD_REQUEST,
            "unknown preset",
        ),
        (
            "/api/link/robot",
            Some(common::TOKEN),
            r#"{"loss":2}"#,
            StatusCode::BAD_REQUEST,
            "loss",
        ),
        (
            "/api/link/robot",
            Some(common::TOKEN),
            r#"{"los":0.1}"#,
            StatusCode::BAD_REQUEST,
            "los",
        ),
        (
            "/api/link/robot",
            Some(common::TOKEN),
            r#"{"loss":"#,
            StatusCode::BAD_REQUEST,
            "invalid JSON",
        ),
        (
            "/api/link/robot",
            Some(common::TOKEN),
            "\u{0}\u{1}garbage",
            StatusCode::BAD_REQUEST,
            "invalid JSON",
        ),
        // a rate that stops the link, sizes whose sums would wrap, an array for an object
        (
            "/api/link/robot",
            Some(common::TOKEN),
            r#"{"rate_bps":1e-300}"#,
            StatusCode::BAD_REQUEST,
            "rate_bps",
        ),
        (
            "/api/link/robot",
            Some(common::TOKEN),
            r#"{"queue_bytes":18446744073709551615}"#,
            StatusCode::BAD_REQUEST,
            "queue_bytes",
        ),
        (
            "/api/link/robot",
            Some(common::TOKEN),
            r#"{"header_bytes":18446744073709551615}"#,
            StatusCode::BAD_REQUEST,
            "header_bytes",
        ),
        (
            "/api/link/robot",
            Some(common::TOKEN),
            "[]",
            StatusCode::BAD_REQUEST,
            "JSON object",
        ),
    ] {
        let (s, v, _) = call(&h, "PUT", uri, token, body).await;
        assert_eq!(s, status, "{uri} {body}: {v}");
        assert!(error_of(&v).contains(needle), "{uri} {body}: {v}");
    }
    assert_eq!(h.link(Leg::Robot).rate_bps, 45000.0);
    let big = format!("{{\"preset\":\"{}\"}}", "x".repeat(40_000));
    let (s, v, _) = call(&h, "PUT", "/api/link/robot", Some(common::TOKEN), &big).await;
    assert_eq!(s, StatusCode::PAYLOAD_TOO_LARGE);
    assert!(error_of(&v).contains("larger than 16384 bytes"), "{v}");
    let big = format!("{{\"text\":\"{}\"}}", "a".repeat(40_000));
    let uri = "/api/robots/sim-1/instruction";
    let (s, v, _) = call(&h, "POST", uri, Some(common::TOKEN), &big).await;
    assert_eq!(s, StatusCode::PAYLOAD_TOO_LARGE);
    assert!(error_of(&v).contains("larger than"), "{v}");
}

#[tokio::test]
async fn instruction_errors() {
    let h = hub();
    let t = Some(common::TOKEN);
    for (body, token, status, needle) in [
        (
            r#"{"text":"pause"}"#,
            None,
            StatusCode::UNAUTHORIZED,
            "token",
        ),
        (
            r#"{"text":"pause"}"#,
            t,
            StatusCode::NOT_FOUND,
            "unknown robot",
        ),
        (
            r#"{"text":"dance please"}"#,
            t,
            StatusCode::BAD_REQUEST,
            "not understood",
        ),
        (
            r#"{"op":"move","dir":"left","source":"api","confidence":1}"#,
            t,
            StatusCode::BAD_REQUEST,
            "value",
        ),
        (
            r#"{"op":"teleport","source":"api","confidence":1}"#,
            t,
            StatusCode::BAD_REQUEST,
            "unknown variant `teleport`",
        ),
        // the error names the field or value that is wrong
        (
            r#"{"op":"move","dir":"leftt","val":1,"unit":"cm","source":"api","confidence":1}"#,
            t,
            StatusCode::BAD_REQUEST,
            "invalid instruction: unknown direction \"leftt\": a direction is left, right",
        ),
        (
            r#"{"op":"move","dir":"left","val":1,"unit":"cm","confidence":1}"#,
            t,
            StatusCode::BAD_REQUEST,
            "missing field `source`",
        ),
        (
            r#"{"op":"move","dir":"left","val":"10","unit":"cm","source":"api","confidence":1}"#,
            t,
            StatusCode::BAD_REQUEST,
            "invalid type: string \"10\", expected f32",
        ),
        // text beside an instruction's fields: one of them would be ignored
        (
            r#"{"text":"move 10 cm right","op":"move","dir":"left","val":10,"unit":"cm","source":"api","confidence":1}"#,
            t,
            StatusCode::BAD_REQUEST,
            "not both",
        ),
        // a key given twice is refused, not the last one taken
        (
            r#"{"op":"move","dir":"left","val":1,"unit":"cm","source":"api","confidence":1,"op":"stop"}"#,
            t,
            StatusCode::BAD_REQUEST,
            "duplicate field `op`",
        ),
        (
            r#"{"text":5}"#,
            t,
            StatusCode::BAD_REQUEST,
            "text must be a string",
        ),
        ("[1]", t, StatusCode::BAD_REQUEST, "not a JSON object"),
        // a rotation without a sense (the spoken one asks "which way?")
        (
            r#"{"op":"rotate","val":90,"unit":"deg","source":"api","confidence":1}"#,
            t,
            StatusCode::BAD_REQUEST,
            "rotate needs a direction",
        ),
        ("not json", t, StatusCode::BAD_REQUEST, "invalid JSON"),
        ("", t, StatusCode::BAD_REQUEST, "invalid JSON"),
        // A structured instruction is held to the limits the spoken one is.
        (
            r#"{"op":"move","dir":"left","val":100,"unit":"m","source":"api","confidence":1}"#,
            t,
            StatusCode::BAD_REQUEST,
            "100 m is beyond the 0.5 m limit",
        ),
        (
            r#"{"op":"move","dir":"up","val":-5,"unit":"cm","source":"api","confidence":1}"#,
            t,
            StatusCode::BAD_REQUEST,
            "cannot be negative",
        ),
        (
            r#"{"op":"move","dir":"up","val":0.1,"unit":"mm","source":"api","confidence":1}"#,
            t,
            StatusCode::BAD_REQUEST,
            "too small to move",
        ),
        (
            r#"{"op":"rotate","dir":"cw","val":720,"unit":"deg","source":"api","confidence":1}"#,
            t,
            StatusCode::BAD_REQUEST,
            "720 deg is beyond the 180 deg limit",
        ),
        (
            r#"{"op":"move","dir":"left","val":2,"unit":"cm","source":"api","confidence":7}"#,
            t,
            StatusCode::BAD_REQUEST,
            "confidence 7 is outside [0, 1]",
        ),
        (
            r#"{"op":"follow","source":"api","confidence":1,"path":[[0.0,0.0,0.9]]}"#,
            t,
            StatusCode::BAD_REQUEST,
            "beyond the 0.5 m limit",
        ),
    ] {
        let (s, v, _) = call(&h, "POST", "/api/robots/sim-1/instruction", token, body).await;
        assert_eq!(s, status, "{body}: {v}");
        assert!(error_of(&v).contains(needle), "{body}: {v}");
    }
}

#[tokio::test]
async fn a_method_a_path_does_not_take_gets_the_json_error() {
    let h = hub();
    for (method, uri) in [
        ("DELETE", "/api/robots"),
        ("GET", "/api/robots/sim-1/instruction"),
        ("POST", "/metrics"),
    ] {
        let (s, v, _) = call(&h, method, uri, None, "").await;
        assert_eq!(s, StatusCode::METHOD_NOT_ALLOWED, "{method} {uri}");
        assert!(
            error_of(&v).contains("is not allowed here"),
            "{method} {uri}: {v}"
        );
    }
}

#[tokio::test]
async fn metrics_text() {
    let h = hub();
    h.metrics.frame_in(3, 50);
    h.metrics.frame_error("crc_mismatch");
    let (s, _, text) = call(&h, "GET", "/metrics", None, "").await;
    assert_eq!(s, StatusCode::OK);
    for series in [
        "farhand_frames_in_total{channel=\"hand\"} 1",
        "farhand_frames_out_total{channel=\"motion\"} 0",
        "farhand_crc_failures_total 1",
        "farhand_retransmissions_total 0",
        "farhand_fitted_samples_total 0",
        "farhand_relay_latency_seconds_count 0",
        "# TYPE farhand_queue_depth gauge",
        "# TYPE farhand_rtt_seconds gauge",
    ] {
        assert!(text.contains(series), "missing {series}");
    }
    // The 4xx counter counts API errors.
    call(&h, "GET", "/api/robots/none", None, "").await;
    let (_, _, text) = call(&h, "GET", "/metrics", None, "").await;
    assert!(text.contains("farhand_http_client_errors_total 1"));
}

#[tokio::test]
async fn static_files_are_served() {
    let dir = std::env::temp_dir().join(format!("farhand-web-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("index.html"), "<h1>client</h1>").unwrap();
    std::fs::write(dir.join("dashboard.html"), "<h1>dash</h1>").unwrap();
    let h = Hub::new(
        farhand_server::config::ServerConfig {
            web_dir: dir.clone(),
            ..common::config(false)
        },
        common::TOKEN.into(),
    );
    let (s, _, text) = call(&h, "GET", "/", None, "").await;
    assert_eq!(s, StatusCode::OK);
    assert!(text.contains("client"));
    let (_, _, text) = call(&h, "GET", "/dashboard.html", None, "").await;
    assert!(text.contains("dash"));
    let (s, _, _) = call(&h, "GET", "/missing.js", None, "").await;
    assert_eq!(s, StatusCode::NOT_FOUND);

    // A precompressed copy goes to a browser that accepts gzip, the file itself to others.
    std::fs::write(dir.join("client.wasm"), b"plain wasm bytes").unwrap();
    std::fs::write(dir.join("client.wasm.gz"), b"gzip bytes").unwrap();
    for (accept, body, encoding) in [
        (Some("gzip, deflate, br"), &b"gzip bytes"[..], Some("gzip")),
        (None, &b"plain wasm bytes"[..], None),
    ] {
        let mut req = Request::builder().uri("/client.wasm");
        if let Some(a) = accept {
            req = req.header("accept-encoding", a);
        }
        let resp = app(h.clone())
            .oneshot(req.body(Body::empty()).unwrap())
            .await
            .unwrap();
        assert_eq!(resp.status(), StatusCode::OK);
        let enc = resp
            .headers()
            .get("content-encoding")
            .map(|v| v.to_str().unwrap().to_owned());
        assert_eq!(enc.as_deref(), encoding, "accept-encoding {accept:?}");
        let header = |name: &str| resp.headers()[name].to_str().unwrap().to_owned();
        assert_eq!(header("content-type"), "application/wasm");
        assert_eq!(header("vary"), "accept-encoding");
        assert_eq!(header("cache-control"), "no-cache");
        let got = axum::body::to_bytes(resp.into_body(), 1 << 20)
            .await
            .unwrap();
        assert_eq!(&got[..], body);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn repository_web_dir_has_the_dashboard() {
    let d = farhand_server::config::default_web_dir();
    assert!(d.join("dashboard.html").is_file(), "{}", d.display());
}

#[tokio::test]
async fn dashboard_events_keep_the_notable_and_stream_the_rest() {
    let h = hub();
    let n = farhand_server::hub::RECENT_EVENTS;
    for i in 0..n + 5 {
        h.event(serde_json::json!({"type": "test", "i": i}));
    }
    h.stream_event(&serde_json::json!({"type": "palm"}));
    let (kept, mut rx) = h.dashboard_events();
    assert_eq!(kept.len(), n, "at most RECENT_EVENTS kept");
    let first: serde_json::Value = serde_json::from_str(&kept[0]).unwrap();
    let last: serde_json::Value = serde_json::from_str(&kept[n - 1]).unwrap();
    assert_eq!(first["i"], 5, "the oldest go first");
    assert_eq!(last["i"], n + 4);
    assert!(
        last["at_ms"].as_u64().unwrap() > 1_700_000_000_000,
        "{last}"
    );
    assert!(
        kept.iter().all(|e| !e.contains("palm")),
        "a stream event was kept"
    );
    assert!(
        rx.try_recv().is_err(),
        "an event before the subscription came twice"
    );

    h.stream_event(&serde_json::json!({"type": "palm"}));
    h.set_link(Leg::Robot, farhand_server::link::preset("wifi").unwrap());
    let palm: serde_json::Value = serde_json::from_str(&rx.try_recv().unwrap()).unwrap();
    assert_eq!(palm["type"], "palm");
    assert!(
        palm.get("at_ms").is_none(),
        "stream events carry no wall time"
    );
    let link: serde_json::Value = serde_json::from_str(&rx.try_recv().unwrap()).unwrap();
    assert_eq!(
        (&link["type"], &link["preset"]),
        (&"link".into(), &"wifi".into())
    );
    let (kept, _) = h.dashboard_events();
    assert!(kept.last().unwrap().contains("\"preset\":\"wifi\""));
}

/// Errors the framework raises before a handler runs are JSON too, like the API's own.
#[tokio::test]
async fn framework_errors_are_json() {
    let h = hub();
    for (method, uri, status) in [
        ("GET", "/api/robots/%FF", StatusCode::BAD_REQUEST),
        ("GET", "/api/robots/%FF/game", StatusCode::BAD_REQUEST),
        (
            "GET",
            "/ws/operator?token=a&token=b",
            StatusCode::BAD_REQUEST,
        ),
        ("GET", "/ws/robot", StatusCode::BAD_REQUEST),
    ] {
        let (s, v, text) = call(&h, method, uri, None, "").await;
        assert_eq!(s, status, "{uri}: {text}");
        // (before: text/plain "Invalid URL: ...", "Failed to deserialize query string ...")
        assert!(!error_of(&v).is_empty(), "{uri}: {text}");
    }
}
