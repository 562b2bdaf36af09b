//! `farhand serve`: the server with the built-in simulated robot (the default command).

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use crate::config::{ServerConfig, generate_token};
use crate::hub::Hub;

/// Arguments of `farhand serve`. Each may also come from the environment (`FARHAND_*`)
/// or from the TOML file given by `--config` (flags and environment win over the file).
#[derive(Debug, Args, Default, Clone)]
pub struct ServeArgs {
    /// TOML configuration file (keys: addr, token, web_dir, udp, allowed_origins, sim_robot,
    /// sim_robot_id, deadman_ms, max_hand_lateness_ms, link_operator, link_robot, max_connections, max_dashboards,
    /// max_pending_per_ip, max_http_connections, max_http_per_ip, header_timeout_ms,
    /// max_msgs_per_sec, max_msgs_burst, hello_timeout_ms, idle_timeout_ms,
    /// resume_grace_ms, head_motion, udp_seal, tls_cert, tls_key).
    #[arg(long, env = "FARHAND_CONFIG")]
    pub config: Option<PathBuf>,
    /// HTTP and WebSocket listen address [default: 127.0.0.1:8080].
    #[arg(long, env = "FARHAND_ADDR")]
    pub addr: Option<SocketAddr>,
    /// Access token for operators, robots and API writes [default: generated and printed].
    #[arg(long, env = "FARHAND_TOKEN")]
    pub token: Option<String>,
    /// Directory of the web pages [default: the workspace's web/].
    #[arg(long, env = "FARHAND_WEB_DIR")]
    pub web_dir: Option<PathBuf>,
    /// Also accept robots over UDP on this address (one frame per datagram).
    #[arg(long, env = "FARHAND_UDP")]
    pub udp: Option<SocketAddr>,
    /// Which UDP robots to accept: any (authenticated or encrypted, as each robot chooses)
    /// or encrypted (refuse robots started with --seal authenticated) [default: any].
    #[arg(long, env = "FARHAND_UDP_SEAL", value_enum)]
    pub udp_seal: Option<crate::config::UdpSealPolicy>,
    /// Extra allowed WebSocket Origin (repeatable), e.g. https://host:8443.
    #[arg(
        long = "allow-origin",
        env = "FARHAND_ALLOW_ORIGINS",
        value_delimiter = ','
    )]
    pub allowed_origins: Vec<String>,
    /// Do not start the built-in simulated robot.
    #[arg(long, env = "FARHAND_NO_SIM_ROBOT")]
    pub no_sim_robot: bool,
    /// Id of the built-in simulated robot [default: sim-1].
    #[arg(long, env = "FARHAND_SIM_ROBOT_ID")]
    pub sim_robot_id: Option<String>,
    /// Dead-man timeout in ms: no fresh operator data this long while following -> hold
    /// [default: 500].
    #[arg(long, env = "FARHAND_DEADMAN_MS")]
    pub deadman_ms: Option<u64>,
    /// A hand frame that reaches the server this many ms later than the operator's quickest
    /// is not followed (the arm holds and the operator is told) [default: 2000].
    #[arg(long, env = "FARHAND_MAX_HAND_LATENESS_MS")]
    pub max_hand_lateness_ms: Option<u64>,
    /// Link preset of the operator leg at start: lan, wifi, cellular, satellite, paper
    /// [default: lan].
    #[arg(long, env = "FARHAND_LINK_OPERATOR")]
    pub link_operator: Option<String>,
    /// Link preset of the robot leg at start [default: lan].
    #[arg(long, env = "FARHAND_LINK_ROBOT")]
    pub link_robot: Option<String>,
    /// Most simultaneous sessions [default: 64].
    #[arg(long, env = "FARHAND_MAX_CONNECTIONS")]
    pub max_connections: Option<usize>,
    /// Sustained frames per second a peer may send before it is closed as a flood
    /// [default: 400].
    #[arg(long, env = "FARHAND_MAX_MSGS_PER_SEC")]
    pub max_msgs_per_sec: Option<f64>,
    /// Head-motion test on XR operators' hands: short, long (also catches slow head moves,
    /// discards more real hand motion) or off [default: short].
    #[arg(long, env = "FARHAND_HEAD_MOTION", value_enum)]
    pub head_motion: Option<crate::config::HeadMotionMode>,
    /// Serve HTTPS and wss:// with this PEM certificate chain (with --tls-key); a headset
    /// needs https:// for WebXR. `farhand cert` makes a self-signed one.
    #[arg(long, env = "FARHAND_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, env = "FARHAND_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
}

impl ServeArgs {
    /// Builds the configuration: defaults, then the file, then flags/environment.
    pub fn to_config(&self) -> Result<ServerConfig> {
        let mut c = match &self.config {
            Some(p) => ServerConfig::from_file(p)?,
            None => ServerConfig::default(),
        };
        if let Some(v) = self.addr {
            c.addr = v;
        }
        if let Some(v) = &self.token {
            c.token = Some(v.clone());
        }
        if let Some(v) = &self.web_dir {
            c.web_dir = v.clone();
        }
        if let Some(v) = self.udp {
            c.udp = Some(v);
        }
        if let Some(v) = self.udp_seal {
            c.udp_seal = v;
        }
        c.allowed_origins
            .extend(self.allowed_origins.iter().cloned());
        if self.no_sim_robot {
            c.sim_robot = false;
        }
        if let Some(v) = &self.sim_robot_id {
            c.sim_robot_id = v.clone();
        }
        if let Some(v) = self.deadman_ms {
            c.deadman_ms = v;
        }
        if let Some(v) = self.max_hand_lateness_ms {
            c.max_hand_lateness_ms = v;
        }
        if let Some(v) = &self.link_operator {
            c.link_operator = v.clone();
        }
        if let Some(v) = &self.link_robot {
            c.link_robot = v.clone();
        }
        if let Some(v) = self.max_connections {
            c.max_connections = v;
        }
        if let Some(v) = self.max_msgs_per_sec {
            c.max_msgs_per_sec = v;
        }
        if let Some(v) = self.head_motion {
            c.head_motion = v;
        }
        if let Some(v) = &self.tls_cert {
            c.tls_cert = Some(v.clone());
        }
        if let Some(v) = &self.tls_key {
            c.tls_key = Some(v.clone());
        }
        c.check()?;
        Ok(c)
    }
}

/// Runs `farhand serve`.
pub fn run(args: ServeArgs) -> Result<std::process::ExitCode> {
    init_logging();
    let config = args.to_config()?;
    let token = match &config.token {
        Some(t) => t.clone(),
        None => generate_token().context("cannot generate a token")?,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the runtime")?;
    rt.block_on(async move {
        let hub = Hub::new(config, token.clone());
        let stop = super::stop_signal();
        let listeners = crate::server::bind(&hub).await?;
        let http = listeners.tcp.local_addr()?;
        if !hub.config.web_dir.join("index.html").is_file() {
            tracing::warn!(dir = %hub.config.web_dir.display(), "web directory has no index.html");
        }
        let (web, ws, curl) = match (&listeners.tls, &hub.config.tls_cert) {
            (Some(_), Some(cert)) => ("https", "wss", format!("curl --cacert {}", cert.display())),
            _ => ("http", "ws", "curl".to_string()),
        };
        let mut banner = format!(
            "farhand {} serving on {web}://{http}\n",
            env!("CARGO_PKG_VERSION")
        );
        banner += &format!("  client:    {web}://{http}/?token={token}\n");
        banner += &format!("  dashboard: {web}://{http}/dashboard.html?token={token}\n");
        banner += &format!("  robots:    {ws}://{http}/ws/robot (token {token})\n");
        if let Some(u) = listeners.udp.as_ref().and_then(|u| u.local_addr().ok()) {
            let seal = match hub.config.udp_seal {
                crate::config::UdpSealPolicy::Any => "sealed UDP",
                crate::config::UdpSealPolicy::Encrypted => "sealed UDP, encrypted only",
            };
            banner += &format!("  robots:    udp://{u} ({seal}, token {token})\n");
        }
        if let Some(tls) = &listeners.tls {
            banner += &format!(
                "  TLS:       certificate SHA-256 {}\n",
                crate::tls::fingerprint(&tls.cert)
            );
            match crate::tls::validity(&tls.cert) {
                Ok((from, until)) => {
                    let (line, warning) =
                        crate::tls::validity_note(from, until, time::OffsetDateTime::now_utc());
                    banner += &format!("             {line}\n");
                    if let Some(w) = warning {
                        tracing::warn!("{w}");
                    }
                }
                Err(e) => tracing::warn!(error = %e, "cannot read the TLS certificate's validity"),
            }
        }
        banner +=
            &format!("  api:       {curl} {web}://{http}/api/robots   (Ctrl-C or SIGTERM stops)\n");
        // Not println!: a closed stdout (`farhand serve | head -1`, a supervisor that stopped
        // reading) must not stop the server.
        super::print_banner(&banner);
        crate::server::run(hub, listeners, stop).await
    })?;
    Ok(std::process::ExitCode::SUCCESS)
}

/// Logs to standard error; `RUST_LOG` filters (default `info`). Colours only on a terminal,
/// so a log file or a journal gets plain text.
pub fn init_logging() {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr)
        .try_init();
}
