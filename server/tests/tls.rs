//! TLS: the server serving HTTPS and `wss://` itself (`--tls-cert`, `--tls-key`), its
//! built-in robot connecting to it over TLS, and a robot agent over `wss://` through a
//! TLS-terminating proxy (an HTTPS reverse proxy): trusted by its CA file, refused without.

mod common;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use common::TOKEN;
use farhand_server::agent::{self, AgentConfig};
use farhand_server::tls;
use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, ServerName};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// A fresh directory with a self-signed `cert.pem` and `key.pem` for `localhost`.
fn cert_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("farhand-tls-test-{}-{name}", std::process::id()));
    farhand_server::cmd::cert::write_self_signed(&dir, &["localhost".into()], 2, true).unwrap();
    dir
}

/// A TLS terminator on 127.0.0.1:0 in front of `upstream`, serving the pair in `dir`.
async fn tls_proxy(upstream: SocketAddr, dir: &Path) -> SocketAddr {
    let acceptor = tls::load(&dir.join("cert.pem"), &dir.join("key.pem"))
        .unwrap()
        .acceptor;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move {
        while let Ok((tcp, _)) = listener.accept().await {
            let acceptor = acceptor.clone();
            tokio::spawn(async move {
                let Ok(mut tls) = acceptor.accept(tcp).await else {
                    return;
                };
                let Ok(mut up) = TcpStream::connect(upstream).await else {
                    return;
                };
                let _ = tokio::io::copy_bidirectional(&mut tls, &mut up).await;
            });
        }
    });
    addr
}

/// Runs a robot agent for `url` trusting `ca` until the server lists it as `id`, then
/// stops it and checks that it stopped cleanly.
async fn robot_joins(server: &common::TestServer, url: String, ca: PathBuf, id: &str) {
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let task = tokio::spawn(agent::run(agent_config(url, Some(ca), id), stop_rx));
    server.wait_robot(id).await;
    let _ = stop_tx.send(true);
    tokio::time::timeout(Duration::from_secs(5), task)
        .await
        .expect("the agent stops")
        .unwrap()
        .unwrap();
}

/// TLS client settings trusting only the certificate in `dir`.
fn client_trusting(dir: &Path) -> Arc<rustls::ClientConfig> {
    let mut roots = rustls::RootCertStore::empty();
    for c in CertificateDer::pem_file_iter(dir.join("cert.pem")).unwrap() {
        roots.add(c.unwrap()).unwrap();
    }
    Arc::new(
        rustls::ClientConfig::builder_with_provider(tls::provider())
            .with_safe_default_protocol_versions()
            .unwrap()
            .with_root_certificates(roots)
            .with_no_client_auth(),
    )
}

/// `GET path` over TLS to `localhost` at `addr`; the whole response as text.
async fn https_get(
    addr: SocketAddr,
    config: Arc<rustls::ClientConfig>,
    path: &str,
) -> std::io::Result<String> {
    let tcp = TcpStream::connect(addr).await?;
    let name = ServerName::try_from("localhost").unwrap();
    let mut s = tokio_rustls::TlsConnector::from(config)
        .connect(name, tcp)
        .await?;
    s.write_all(
        format!(
            "GET {path} HTTP/1.1\r\nhost: localhost:{}\r\nconnection: close\r\n\r\n",
            addr.port()
        )
        .as_bytes(),
    )
    .await?;
    let mut out = Vec::new();
    tokio::time::timeout(Duration::from_secs(5), s.read_to_end(&mut out))
        .await
        .map_err(|_| std::io::Error::other("no answer in 5 s"))??;
    Ok(String::from_utf8_lossy(&out).into_owned())
}

fn agent_config(url: String, ca_file: Option<std::path::PathBuf>, id: &str) -> AgentConfig {
    AgentConfig {
        url,
        ca_file,
        pinned_cert: None,
        token: TOKEN.into(),
        robot_id: id.into(),
        deadman: Duration::from_millis(500),
        state_hz: 30.0,
        reconnect: false,
        udp_seal: Default::default(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_connects_over_wss_with_its_ca_and_is_refused_without() {
    let server = common::start(common::config(false)).await;
    let dir = cert_dir("proxy");
    let proxy = tls_proxy(server.addr, &dir).await;
    let ca = dir.join("cert.pem");
    let url = format!("wss://localhost:{}/ws/robot", proxy.port());

    // Trusting the proxy's certificate: welcomed, and the server lists the robot.
    robot_joins(&server, url.clone(), ca.clone(), "arm-tls").await;

    // With only the web roots the self-signed proxy is refused, with the reason.
    let (_keep, stop_rx) = tokio::sync::watch::channel(false);
    let e = tokio::time::timeout(
        Duration::from_secs(5),
        agent::run(agent_config(url.clone(), None, "arm-untrusted"), stop_rx),
    )
    .await
    .expect("the agent gives up")
    .unwrap_err();
    let text = format!("{e:#}");
    assert!(text.contains("certificate"), "{text}");
    assert!(server.hub.robots().iter().all(|r| r.id != "arm-untrusted"));

    // A CA file that is not there, one without a certificate, or one for a ws:// URL.
    let empty = dir.join("empty.pem");
    std::fs::write(&empty, "not a certificate\n").unwrap();
    for (url, ca, why) in [
        (url.clone(), dir.join("none.pem"), "cannot read the CA file"),
        (url.clone(), empty, "holds no certificate"),
        (server.url("/ws/robot"), ca, "wss://"),
    ] {
        let (_keep, stop_rx) = tokio::sync::watch::channel(false);
        let e = agent::run(agent_config(url, Some(ca), "arm-x"), stop_rx)
            .await
            .unwrap_err();
        assert!(format!("{e:#}").contains(why), "{e:#}");
    }
    let _ = std::fs::remove_dir_all(&dir);
    server.shutdown().await;
}

/// What a headset needs: the server's own HTTPS and `wss://`. The built-in robot reaches
/// it over TLS, a page's `wss://` with its `https://` Origin opens a session, a robot
/// agent connects with the certificate as its CA, a client with only the web roots is
/// refused, and connections that do not speak TLS are closed and counted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_server_serves_https_and_wss_itself() {
    use farhand_protocol::Message;
    use farhand_protocol::message::Role;
    use std::sync::atomic::Ordering::Relaxed;
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;

    let dir = cert_dir("serve");
    let mut cfg = common::config(true);
    cfg.tls_cert = Some(dir.join("cert.pem"));
    cfg.tls_key = Some(dir.join("key.pem"));
    cfg.header_timeout_ms = 500;
    let server = common::start(cfg).await;
    let port = server.addr.port();
    server.wait_robot("sim-1").await;

    let r = https_get(server.addr, client_trusting(&dir), "/api/health")
        .await
        .unwrap();
    assert!(r.starts_with("HTTP/1.1 200"), "{r}");
    let e = https_get(server.addr, agent::tls_config(None).unwrap(), "/api/health")
        .await
        .unwrap_err();
    assert!(e.to_string().contains("certificate"), "{e}");

    // An operator page loaded from https://localhost:PORT opens its wss:// session.
    let mut req = format!("wss://localhost:{port}/ws/operator?token={TOKEN}")
        .into_client_request()
        .unwrap();
    req.headers_mut().insert(
        "origin",
        format!("https://localhost:{port}").parse().unwrap(),
    );
    let connector = tokio_tungstenite::Connector::Rustls(client_trusting(&dir));
    let (ws, resp) =
        tokio_tungstenite::connect_async_tls_with_config(req, None, true, Some(connector))
            .await
            .unwrap();
    assert_eq!(resp.status(), 101);
    let mut op = common::Peer::from_ws(ws);
    let welcome = op.hello(Role::Operator, TOKEN, "tls-operator").await;
    assert!(matches!(welcome, Message::Welcome(_)), "{welcome:?}");

    // A robot agent with the certificate as its CA, as `farhand robot --ca cert.pem`.
    let url = format!("wss://localhost:{port}/ws/robot");
    robot_joins(&server, url, dir.join("cert.pem"), "arm-wss").await;

    // Plain HTTP on the TLS port is told to use https://; a connection that sends nothing
    // is closed at the head deadline (0.5 s here). Both, and the refused client above, count.
    let mut plain = TcpStream::connect(server.addr).await.unwrap();
    plain
        .write_all(b"GET /api/health HTTP/1.1\r\nhost: localhost\r\n\r\n")
        .await
        .unwrap();
    let mut silent = TcpStream::connect(server.addr).await.unwrap();
    let mut answers = Vec::new();
    for s in [&mut plain, &mut silent] {
        let mut got = Vec::new();
        tokio::time::timeout(Duration::from_secs(5), s.read_to_end(&mut got))
            .await
            .expect("closed by the server")
            .unwrap();
        answers.push(String::from_utf8_lossy(&got).into_owned());
    }
    assert!(answers[0].starts_with("HTTP/1.1 400"), "{}", answers[0]);
    assert!(
        answers[0].ends_with("open it with https://\"}\n"),
        "{}",
        answers[0]
    );
    assert_eq!(answers[1], "");
    let failures = || server.hub.metrics.tls_handshake_failures.load(Relaxed);
    for _ in 0..200 {
        if failures() >= 3 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(failures(), 3);
    drop(op);
    let _ = std::fs::remove_dir_all(&dir);
    server.shutdown().await;
}

/// The server does not start with TLS files it cannot use, and says which and why.
#[tokio::test]
async fn unusable_tls_files_stop_the_server_with_the_reason() {
    let dir = cert_dir("bad");
    let other = cert_dir("other");
    for (cert, key, why) in [
        (
            dir.join("none.pem"),
            dir.join("key.pem"),
            "cannot read the TLS certificate",
        ),
        (
            dir.join("cert.pem"),
            other.join("key.pem"),
            "does not fit the certificate",
        ),
    ] {
        let mut cfg = common::config(false);
        cfg.tls_cert = Some(cert);
        cfg.tls_key = Some(key);
        let hub = farhand_server::hub::Hub::new(cfg, TOKEN.into());
        let e = farhand_server::server::bind(&hub).await.unwrap_err();
        assert!(format!("{e:#}").contains(why), "{e:#}");
    }
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&other);
}

/// `farhand cert` writes a pair the server loads (the key private to its owner), names the
/// headset's address in it, and does not overwrite without `--force`.
#[test]
fn farhand_cert_makes_a_pair_the_server_loads() {
    let dir = std::env::temp_dir().join(format!("farhand-cert-cmd-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = |extra: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_farhand"))
            .args(["cert", "--out"])
            .arg(&dir)
            .args(["--name", "192.168.1.20", "--days", "30"])
            .args(extra)
            .output()
            .unwrap()
    };
    let out = run(&[]);
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    let loaded = tls::load(&dir.join("cert.pem"), &dir.join("key.pem")).unwrap();
    assert!(text.contains(&tls::fingerprint(&loaded.cert)), "{text}");
    assert!(
        text.contains("192.168.1.20, localhost, 127.0.0.1, ::1"),
        "{text}"
    );
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(dir.join("key.pem"))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600);
    }
    let again = run(&[]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--force"));
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let loose = std::fs::Permissions::from_mode(0o644);
        std::fs::set_permissions(dir.join("key.pem"), loose).unwrap();
    }
    assert!(run(&["--force"]).status.success());
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(dir.join("key.pem"))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600, "a replaced key file is private too");
    }
    let refreshed = tls::load(&dir.join("cert.pem"), &dir.join("key.pem")).unwrap();
    assert_ne!(refreshed.cert, loaded.cert);
    let bad = run(&["--name", "not a host"]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("neither a host name"));
    let _ = std::fs::remove_dir_all(&dir);
}
