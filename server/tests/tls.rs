//! A robot agent over `wss://` through a TLS-terminating proxy, as behind the HTTPS reverse
//! proxy that headsets need: trusted by its CA file, refused without it.

mod common;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use common::TOKEN;
use farhand_server::agent::{self, AgentConfig};
use rustls_pki_types::{CertificateDer, PrivateKeyDer, PrivatePkcs8KeyDer};

/// A TLS terminator on 127.0.0.1:0 in front of `upstream`, with a self-signed certificate
/// for `localhost`; returns its address and the certificate (PEM).
async fn tls_proxy(upstream: SocketAddr) -> (SocketAddr, String) {
    let certified = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
    let pem = certified.cert.pem();
    let chain = vec![CertificateDer::from(certified.cert.der().to_vec())];
    let key = PrivateKeyDer::Pkcs8(PrivatePkcs8KeyDer::from(certified.key_pair.serialize_der()));
    #[allow(deprecated)]
    let provider = rustls::crypto::ring::default_provider();
    let config = rustls::ServerConfig::builder_with_provider(Arc::new(provider))
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_no_client_auth()
        .with_single_cert(chain, key)
        .unwrap();
    let acceptor = tokio_rustls::TlsAcceptor::from(Arc::new(config));
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move {
        while let Ok((tcp, _)) = listener.accept().await {
            let acceptor = acceptor.clone();
            tokio::spawn(async move {
                let Ok(mut tls) = acceptor.accept(tcp).await else {
                    return;
                };
                let Ok(mut up) = tokio::net::TcpStream::connect(upstream).await else {
                    return;
                };
                let _ = tokio::io::copy_bidirectional(&mut tls, &mut up).await;
            });
        }
    });
    (addr, pem)
}

fn agent_config(url: String, ca_file: Option<std::path::PathBuf>, id: &str) -> AgentConfig {
    AgentConfig {
        url,
        ca_file,
        token: TOKEN.into(),
        robot_id: id.into(),
        deadman: Duration::from_millis(500),
        state_hz: 30.0,
        reconnect: false,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_connects_over_wss_with_its_ca_and_is_refused_without() {
    let server = common::start(common::config(false)).await;
    let (proxy, pem) = tls_proxy(server.addr).await;
    let dir = std::env::temp_dir().join(format!("farhand-tls-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ca = dir.join("proxy.pem");
    std::fs::write(&ca, &pem).unwrap();
    let url = format!("wss://localhost:{}/ws/robot", proxy.port());

    // Trusting the proxy's certificate: welcomed, and the server lists the robot.
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let task = tokio::spawn(agent::run(
        agent_config(url.clone(), Some(ca.clone()), "arm-tls"),
        stop_rx,
    ));
    server.wait_robot("arm-tls").await;
    let _ = stop_tx.send(true);
    tokio::time::timeout(Duration::from_secs(5), task)
        .await
        .expect("the agent stops")
        .unwrap()
        .unwrap();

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
