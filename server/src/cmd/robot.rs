//! `farhand robot --connect URL --token T`: the simulated arm as a separate process.

use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;

use crate::agent::{self, AgentConfig};

/// Arguments of `farhand robot`.
#[derive(Debug, Args, Clone)]
pub struct RobotArgs {
    /// Server robot endpoint, e.g. ws://127.0.0.1:8080/ws/robot, or wss://host/ws/robot
    /// through an HTTPS reverse proxy (a bare http(s):// or ws(s):// host:port gets
    /// /ws/robot appended), or udp://host:port for sealed UDP to a server started with
    /// --udp (the best choice on a lossy link: no head-of-line blocking).
    #[arg(long, env = "FARHAND_CONNECT")]
    pub connect: String,
    /// More trusted CA certificates (PEM file) for a wss:// endpoint whose certificate is
    /// not from a public CA (a private CA, a self-signed proxy).
    #[arg(long, env = "FARHAND_CA")]
    pub ca: Option<std::path::PathBuf>,
    /// Access token (printed by `farhand serve`).
    #[arg(long, env = "FARHAND_TOKEN")]
    pub token: String,
    /// Robot id.
    #[arg(long, env = "FARHAND_ROBOT_ID", default_value = "sim-2")]
    pub id: String,
    /// Dead-man timeout in ms while following (10..=60000).
    #[arg(long, env = "FARHAND_DEADMAN_MS", default_value_t = 500)]
    pub deadman_ms: u64,
    /// Robot state rate, Hz (1..=200).
    #[arg(long, default_value_t = 30.0)]
    pub state_hz: f64,
    /// Exit when the connection ends instead of reconnecting.
    #[arg(long)]
    pub once: bool,
    /// How a udp:// link is sealed: encrypted (ChaCha20-Poly1305, 20 bytes per datagram) or
    /// authenticated (an HMAC tag, 8 bytes; readable on the path, for the narrowest links).
    #[arg(long, env = "FARHAND_SEAL", value_enum, default_value_t = crate::seal::SealMode::Encrypted)]
    pub seal: crate::seal::SealMode,
}

/// Normalises a server address to its robot endpoint URL.
pub fn robot_url(connect: &str) -> Result<String> {
    let u = connect.trim();
    let u = if let Some(rest) = u.strip_prefix("http://") {
        format!("ws://{rest}")
    } else if let Some(rest) = u.strip_prefix("https://") {
        format!("wss://{rest}")
    } else if u.starts_with("ws://") || u.starts_with("wss://") {
        u.to_string()
    } else if u.starts_with("udp://") {
        // Resolved when connecting (a name may resolve later); its form is checked now.
        crate::udp_client::host_port(u)?;
        return Ok(u.to_string());
    } else {
        bail!("--connect must be a ws://, wss://, http://, https:// or udp:// URL, got {u:?}");
    };
    let (scheme, rest) = u.split_once("://").unwrap_or(("ws", &u));
    Ok(if rest.contains('/') && !rest.ends_with('/') {
        u.clone()
    } else {
        format!("{scheme}://{}/ws/robot", rest.trim_end_matches('/'))
    })
}

/// The agent's configuration from the command line, its values checked (`--state-hz NaN`
/// panicked once the server welcomed the robot; `--deadman-ms 0` and `--state-hz 0` were
/// quietly made 10 ms and 1 Hz, where `farhand serve` refuses a dead-man time out of range).
pub fn agent_config(args: RobotArgs) -> Result<AgentConfig> {
    if !crate::hub::valid_robot_id(&args.id) {
        bail!(
            "robot id {:?} must be 1-64 characters of [A-Za-z0-9_.-]",
            args.id
        );
    }
    if !(10..=60_000).contains(&args.deadman_ms) {
        bail!(
            "--deadman-ms must be in 10..=60000, got {}",
            args.deadman_ms
        );
    }
    if !(1.0..=200.0).contains(&args.state_hz) {
        bail!("--state-hz must be in 1..=200, got {}", args.state_hz);
    }
    Ok(AgentConfig {
        url: robot_url(&args.connect)?,
        ca_file: args.ca,
        pinned_cert: None,
        token: args.token,
        robot_id: args.id,
        deadman: Duration::from_millis(args.deadman_ms),
        state_hz: args.state_hz,
        reconnect: !args.once,
        udp_seal: args.seal,
    })
}

/// Runs `farhand robot`.
pub fn run(args: RobotArgs) -> Result<std::process::ExitCode> {
    crate::cmd::serve::init_logging();
    let cfg = agent_config(args)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("cannot start the runtime")?;
    rt.block_on(async move {
        let (tx, rx) = tokio::sync::watch::channel(false);
        let stop = super::stop_signal();
        tokio::spawn(async move {
            stop.await;
            let _ = tx.send(true);
        });
        super::print_banner(&format!(
            "robot {} connecting to {}\n",
            cfg.robot_id, cfg.url
        ));
        agent::run(cfg, rx).await
    })?;
    Ok(std::process::ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::robot_url;

    #[test]
    fn rates_and_timeouts_out_of_range_are_refused() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            robot: super::RobotArgs,
        }
        let config = |extra: &[&str]| {
            let mut argv = vec!["farhand", "--connect", "ws://127.0.0.1:1", "--token", "t"];
            argv.extend_from_slice(extra);
            super::agent_config(Cli::try_parse_from(argv).unwrap().robot)
        };
        assert!(config(&[]).is_ok());
        for (flags, message) in [
            (
                ["--state-hz", "NaN"],
                "--state-hz must be in 1..=200, got NaN",
            ),
            (["--state-hz", "0"], "--state-hz must be in 1..=200, got 0"),
            (
                ["--state-hz", "1000"],
                "--state-hz must be in 1..=200, got 1000",
            ),
            (
                ["--deadman-ms", "0"],
                "--deadman-ms must be in 10..=60000, got 0",
            ),
        ] {
            let e = config(&flags).unwrap_err();
            assert_eq!(e.to_string(), message);
        }
    }

    #[test]
    fn urls_are_normalised() {
        assert_eq!(
            robot_url("http://127.0.0.1:8080").unwrap(),
            "ws://127.0.0.1:8080/ws/robot"
        );
        assert_eq!(robot_url("ws://h:1/ws/robot").unwrap(), "ws://h:1/ws/robot");
        assert_eq!(robot_url("ws://h:1/").unwrap(), "ws://h:1/ws/robot");
        assert_eq!(
            robot_url("https://farhand.example").unwrap(),
            "wss://farhand.example/ws/robot"
        );
        assert_eq!(robot_url("wss://h/ws/robot").unwrap(), "wss://h/ws/robot");
        assert!(robot_url("h:1").is_err());
        assert_eq!(robot_url(" udp://h:9000 ").unwrap(), "udp://h:9000");
        assert!(robot_url("udp://h").is_err());
        assert!(robot_url("udp://h:9000/ws/robot").is_err());
    }
}
