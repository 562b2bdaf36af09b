//! Server configuration: defaults, an optional TOML file, environment and flags.
//!
//! Precedence, lowest first: built-in defaults, the TOML file given by `--config`
//! (keys as the field names below), then environment variables `FARHAND_*` and flags
//! (clap reads both; a flag wins over its variable).

use serde::Deserialize;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

/// Largest configuration file read, bytes.
pub const MAX_CONFIG_BYTES: u64 = 256 * 1024;

/// Reads the file at `path`, at most `max` bytes of it: a longer one is refused with
/// [`std::io::ErrorKind::FileTooLarge`]. The bytes read are counted, not the length the file
/// system reports, which is 0 for `/dev/zero`, a FIFO or a `/proc` file (read whole, such a
/// file took memory until the allocator failed).
pub fn read_limited(path: &std::path::Path, max: u64) -> std::io::Result<Vec<u8>> {
    use std::io::Read;
    let file = std::fs::File::open(path)?;
    if file.metadata()?.len() > max {
        return Err(too_large(max));
    }
    let mut bytes = Vec::new();
    file.take(max.saturating_add(1)).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max {
        return Err(too_large(max));
    }
    Ok(bytes)
}

fn too_large(max: u64) -> std::io::Error {
    std::io::Error::new(
        std::io::ErrorKind::FileTooLarge,
        format!("over the {max}-byte limit"),
    )
}

/// `*`, or an origin as a browser's `Origin` header gives it: `http://` or `https://`, a
/// host, an optional port, nothing after.
fn valid_origin(o: &str) -> bool {
    if o == "*" {
        return true;
    }
    let Some((scheme, rest)) = o.split_once("://") else {
        return false;
    };
    let scheme_ok = scheme.eq_ignore_ascii_case("http") || scheme.eq_ignore_ascii_case("https");
    scheme_ok
        && !rest.is_empty()
        && !rest.starts_with(':')
        && rest
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | ':' | '[' | ']'))
}

/// Everything `farhand serve` can be told.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ServerConfig {
    /// HTTP/WebSocket listen address.
    pub addr: SocketAddr,
    /// Access token for operators and robots (generated when absent).
    pub token: Option<String>,
    /// Directory of static files (`index.html`, `dashboard.html`, `pkg/`, `vendor/`).
    pub web_dir: PathBuf,
    /// UDP address for robots (none: no UDP transport).
    pub udp: Option<SocketAddr>,
    /// Extra WebSocket origins allowed besides the server's own (e.g. `https://host:8443`).
    pub allowed_origins: Vec<String>,
    /// Start the built-in simulated robot.
    pub sim_robot: bool,
    /// Id of the built-in simulated robot.
    pub sim_robot_id: String,
    /// Dead-man timeout: no fresh operator data for this long while following -> hold.
    pub deadman_ms: u64,
    /// An operator's hand frame that reaches the server this much later than the stream's
    /// quickest ([`farhand_protocol::lateness`]) is not followed, milliseconds: on a path
    /// too slow for the hand stream the robot holds (dead-man) instead of replaying the
    /// hand seconds late, and the operator is told. 2 s by default: a page at its largest
    /// stride behind a 16 kb/s uplink (the browser test `narrow`) runs up to about 1.3 s
    /// late and is still followed; what this stops is a queue that keeps growing.
    pub max_hand_lateness_ms: u64,
    /// Link preset applied to the operator leg at start.
    pub link_operator: String,
    /// Link preset applied to the robot leg at start.
    pub link_robot: String,
    /// Most simultaneous operator and robot sessions (WebSocket and UDP).
    pub max_connections: usize,
    /// Most simultaneous dashboards, counted apart so that read-only pages (which need no
    /// token) can never take the sessions' places.
    pub max_dashboards: usize,
    /// Most WebSocket connections from one IP address that have not yet sent an accepted
    /// Hello (those that came without a valid token in the URL): one host cannot hold all
    /// the session places with connections that never authenticate.
    pub max_pending_per_ip: usize,
    /// Most open TCP connections of the HTTP listener (page loads, API calls and
    /// WebSockets together); over it a connection is answered 503 and closed.
    pub max_http_connections: usize,
    /// Most open TCP connections from one IP address.
    pub max_http_per_ip: usize,
    /// Time a request head has to arrive whole (also closes idle kept-alive
    /// connections), milliseconds.
    pub header_timeout_ms: u64,
    /// Sustained frames per second one peer may send.
    pub max_msgs_per_sec: f64,
    /// Burst of frames one peer may send above the sustained rate. Large enough for the
    /// backlog a narrow link releases at once when it widens (an operator's 60 Hz hand
    /// frames queued for several seconds, `tests/tests/late_hand_frames.rs`): a burst of
    /// 200 ended such a session as a flood.
    pub max_msgs_burst: f64,
    /// Time a new connection has to send its Hello, milliseconds (1..=60000).
    pub hello_timeout_ms: u64,
    /// A session that sends nothing for this long is closed, milliseconds (1..=3600000).
    pub idle_timeout_ms: u64,
    /// How long a disconnected operator keeps its claim for a resume, milliseconds
    /// (0..=600000).
    pub resume_grace_ms: u64,
    /// The head-motion test on XR operators' hands.
    pub head_motion: HeadMotionMode,
    /// Which sealed UDP robots are accepted.
    pub udp_seal: UdpSealPolicy,
    /// PEM certificate chain to serve HTTPS and `wss://` with (with [`Self::tls_key`]);
    /// none: plain HTTP.
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of [`Self::tls_cert`].
    pub tls_key: Option<PathBuf>,
}

/// Which head-motion test the operators' pipelines run (`short`, `long` or `off` in the
/// file and on the command line).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum HeadMotionMode {
    /// The default window.
    #[default]
    Short,
    /// Also the long window: catches slow head moves, flags more real hand motion.
    Long,
    /// No test, for a runtime that compensates head motion well.
    Off,
}

impl HeadMotionMode {
    /// The test's parameters (`None`: off).
    pub fn params(self) -> Option<farhand_perception::HeadMotionParams> {
        use farhand_perception::HeadMotionParams as P;
        match self {
            HeadMotionMode::Short => Some(P::headset_velocity()),
            HeadMotionMode::Long => Some(P::headset_velocity_with_long_window()),
            HeadMotionMode::Off => None,
        }
    }
}

/// Which sealed UDP robots a server accepts (`any` or `encrypted` in the file and on the
/// command line; [`crate::seal`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum UdpSealPolicy {
    /// Authenticated or encrypted, as each robot chooses.
    #[default]
    Any,
    /// Encrypted only: an authenticated-only robot is refused with a bye saying so.
    Encrypted,
}

/// The workspace's `web/` directory as seen at build time.
pub fn default_web_dir() -> PathBuf {
    let built = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../web"));
    if built.is_dir() {
        built
    } else {
        PathBuf::from("web")
    }
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            addr: SocketAddr::from(([127, 0, 0, 1], 8080)),
            token: None,
            web_dir: default_web_dir(),
            udp: None,
            allowed_origins: Vec::new(),
            sim_robot: true,
            sim_robot_id: "sim-1".to_string(),
            deadman_ms: 500,
            max_hand_lateness_ms: 2000,
            link_operator: "lan".to_string(),
            link_robot: "lan".to_string(),
            max_connections: 64,
            max_dashboards: 16,
            max_pending_per_ip: 8,
            max_http_connections: 1024,
            max_http_per_ip: 256,
            header_timeout_ms: 10_000,
            max_msgs_per_sec: 400.0,
            max_msgs_burst: 1000.0,
            hello_timeout_ms: 5_000,
            idle_timeout_ms: 15_000,
            resume_grace_ms: 15_000,
            head_motion: HeadMotionMode::Short,
            udp_seal: UdpSealPolicy::Any,
            tls_cert: None,
            tls_key: None,
        }
    }
}

/// A configuration that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is larger than [`MAX_CONFIG_BYTES`].
    #[error("config file {0} is larger than {MAX_CONFIG_BYTES} bytes")]
    TooLarge(PathBuf),
    /// The file is not valid TOML for this configuration.
    #[error("config file {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A value is out of range.
    #[error("invalid configuration: {0}")]
    Invalid(String),
}

impl ServerConfig {
    /// Reads a TOML file over the defaults.
    pub fn from_file(path: &std::path::Path) -> Result<Self, ConfigError> {
        let read_error = |source: std::io::Error| {
            if source.kind() == std::io::ErrorKind::FileTooLarge {
                ConfigError::TooLarge(path.to_owned())
            } else {
                ConfigError::Read {
                    path: path.to_owned(),
                    source,
                }
            }
        };
        let bytes = read_limited(path, MAX_CONFIG_BYTES).map_err(read_error)?;
        let text = String::from_utf8(bytes).map_err(|_| {
            read_error(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                "not UTF-8 text",
            ))
        })?;
        Self::from_toml(&text).map_err(|message| ConfigError::Parse {
            path: path.to_owned(),
            message,
        })
    }

    /// Parses TOML text over the defaults.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        toml::from_str(text).map_err(|e| e.to_string())
    }

    /// Checks ranges and presets.
    pub fn check(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        if !(10..=60_000).contains(&self.deadman_ms) {
            return bad(format!(
                "deadman_ms must be in 10..=60000, got {}",
                self.deadman_ms
            ));
        }
        if !(50..=60_000).contains(&self.max_hand_lateness_ms) {
            return bad(format!(
                "max_hand_lateness_ms must be in 50..=60000, got {}",
                self.max_hand_lateness_ms
            ));
        }
        for (leg, p) in [
            ("link_operator", &self.link_operator),
            ("link_robot", &self.link_robot),
        ] {
            if crate::link::preset(p).is_err() {
                return bad(format!(
                    "{leg}: unknown preset {p:?} (known: {})",
                    crate::link::PRESETS.join(", ")
                ));
            }
        }
        if self.max_connections == 0 || self.max_connections > 100_000 {
            return bad(format!(
                "max_connections must be in 1..=100000, got {}",
                self.max_connections
            ));
        }
        if self.max_dashboards == 0 || self.max_dashboards > 10_000 {
            return bad(format!(
                "max_dashboards must be in 1..=10000, got {}",
                self.max_dashboards
            ));
        }
        if self.max_http_connections == 0 || self.max_http_connections > 1_000_000 {
            return bad(format!(
                "max_http_connections must be in 1..=1000000, got {}",
                self.max_http_connections
            ));
        }
        if self.max_http_per_ip == 0 || self.max_http_per_ip > self.max_http_connections {
            return bad(format!(
                "max_http_per_ip must be in 1..=max_http_connections ({}), got {}",
                self.max_http_connections, self.max_http_per_ip
            ));
        }
        if !(100..=600_000).contains(&self.header_timeout_ms) {
            return bad(format!(
                "header_timeout_ms must be in 100..=600000, got {}",
                self.header_timeout_ms
            ));
        }
        if self.max_pending_per_ip == 0 {
            return bad("max_pending_per_ip must be at least 1".into());
        }
        if !(self.max_msgs_per_sec >= 1.0 && self.max_msgs_burst >= 1.0) {
            return bad("max_msgs_per_sec and max_msgs_burst must be at least 1".into());
        }
        if let Some(t) = &self.token
            && (t.is_empty() || t.len() > farhand_protocol::message::MAX_TOKEN)
        {
            return bad(format!(
                "token must be 1..={} bytes",
                farhand_protocol::message::MAX_TOKEN
            ));
        }
        if !crate::hub::valid_robot_id(&self.sim_robot_id) {
            return bad(format!(
                "sim_robot_id {:?} is not a valid robot id",
                self.sim_robot_id
            ));
        }
        for (name, v, max) in [
            ("hello_timeout_ms", self.hello_timeout_ms, 60_000),
            ("idle_timeout_ms", self.idle_timeout_ms, 3_600_000),
        ] {
            if !(1..=max).contains(&v) {
                return bad(format!("{name} must be in 1..={max}, got {v}"));
            }
        }
        // an origin is matched as the browser sends it: "host:8443" or a trailing slash
        // never matched, without a word
        if let Some(o) = self.allowed_origins.iter().find(|o| !valid_origin(o)) {
            return bad(format!(
                "allowed origin {o:?} is not an origin: give scheme://host[:port] as a browser \
                 sends it (http or https, no path, no trailing slash), or *"
            ));
        }
        // a claim kept longer than this for a page that is gone holds the robot from everyone
        // else for as long (there was no bound)
        if self.resume_grace_ms > 600_000 {
            return bad(format!(
                "resume_grace_ms must be in 0..=600000, got {}",
                self.resume_grace_ms
            ));
        }
        if self.tls_cert.is_some() != self.tls_key.is_some() {
            return bad("tls_cert and tls_key go together: give both or neither".into());
        }
        Ok(())
    }

    /// The limits of the HTTP listener.
    pub fn http_limits(&self) -> crate::http::HttpLimits {
        crate::http::HttpLimits {
            max_connections: self.max_http_connections,
            max_per_ip: self.max_http_per_ip,
            header_timeout: Duration::from_millis(self.header_timeout_ms),
        }
    }

    /// The most an operator's hand frame may be late and still be followed.
    pub fn max_hand_lateness(&self) -> Duration {
        Duration::from_millis(self.max_hand_lateness_ms)
    }

    /// The dead-man timeout.
    pub fn deadman(&self) -> Duration {
        Duration::from_millis(self.deadman_ms)
    }
}

/// A fresh random token: 16 bytes as 32 hex digits.
pub fn generate_token() -> Result<String, getrandom::Error> {
    let mut b = [0u8; 16];
    getrandom::fill(&mut b)?;
    Ok(hex::encode(b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn files_are_read_to_their_limit_whatever_size_they_report() {
        let dir = std::env::temp_dir().join(format!("farhand-read-limited-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let small = dir.join("small.toml");
        std::fs::write(&small, "deadman_ms = 250\n").unwrap();
        assert_eq!(read_limited(&small, 17).unwrap().len(), 17);
        assert_eq!(
            read_limited(&small, 16).unwrap_err().kind(),
            std::io::ErrorKind::FileTooLarge
        );
        assert_eq!(ServerConfig::from_file(&small).unwrap().deadman_ms, 250);
        std::fs::remove_dir_all(&dir).unwrap();
        // a device reports a length of 0: it was read whole (2.1 GB, then "out of memory")
        #[cfg(unix)]
        {
            let zero = std::path::Path::new("/dev/zero");
            assert_eq!(zero.metadata().unwrap().len(), 0);
            assert_eq!(
                read_limited(zero, 1024).unwrap_err().kind(),
                std::io::ErrorKind::FileTooLarge
            );
            assert!(matches!(
                ServerConfig::from_file(zero),
                Err(ConfigError::TooLarge(_))
            ));
        }
    }

    #[test]
    fn toml_overrides_defaults_and_rejects_unknown_keys() {
        let c = ServerConfig::from_toml("addr = \"127.0.0.1:9000\"\ndeadman_ms = 250\n").unwrap();
        assert_eq!(c.addr.port(), 9000);
        assert_eq!(c.deadman_ms, 250);
        assert_eq!(c.sim_robot_id, "sim-1");
        assert!(
            ServerConfig::from_toml("adr = 1")
                .unwrap_err()
                .contains("adr")
        );
        c.check().unwrap();
        let bad = ServerConfig {
            link_robot: "moon".into(),
            ..ServerConfig::default()
        };
        assert!(bad.check().is_err());
    }

    #[test]
    fn http_limits_come_from_the_file_and_are_checked() {
        let c = ServerConfig::from_toml(
            "max_http_connections = 100\nmax_http_per_ip = 10\nheader_timeout_ms = 2000\n",
        )
        .unwrap();
        c.check().unwrap();
        let l = c.http_limits();
        assert_eq!((l.max_connections, l.max_per_ip), (100, 10));
        assert_eq!(l.header_timeout, Duration::from_secs(2));
        for bad in [
            "max_http_connections = 0",
            "max_http_connections = 10\nmax_http_per_ip = 11",
            "max_http_per_ip = 0",
            "header_timeout_ms = 50",
            "header_timeout_ms = 600001",
        ] {
            let c = ServerConfig::from_toml(bad).unwrap();
            let e = c.check().unwrap_err().to_string();
            assert!(
                e.contains("max_http") || e.contains("header_timeout"),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn tls_files_go_together() {
        let both = ServerConfig::from_toml("tls_cert = \"c.pem\"\ntls_key = \"k.pem\"").unwrap();
        both.check().unwrap();
        assert_eq!(both.tls_key.as_deref(), Some(std::path::Path::new("k.pem")));
        for one in ["tls_cert = \"c.pem\"", "tls_key = \"k.pem\""] {
            let e = ServerConfig::from_toml(one).unwrap().check().unwrap_err();
            assert!(e.to_string().contains("give both"), "{one}: {e}");
        }
    }

    #[test]
    fn hand_lateness_limit() {
        assert_eq!(
            ServerConfig::default().max_hand_lateness(),
            Duration::from_secs(2)
        );
        let c = ServerConfig::from_toml("max_hand_lateness_ms = 500").unwrap();
        assert!(c.check().is_ok());
        for bad in ["max_hand_lateness_ms = 10", "max_hand_lateness_ms = 600000"] {
            let e = ServerConfig::from_toml(bad).unwrap().check().unwrap_err();
            assert!(e.to_string().contains("max_hand_lateness_ms"), "{e}");
        }
    }

    #[test]
    fn allowed_origins_must_be_origins() {
        for good in [
            "*",
            "https://host:8443",
            "http://192.168.1.20:8080",
            "https://[::1]:8443",
        ] {
            let c = ServerConfig {
                allowed_origins: vec![good.into()],
                ..ServerConfig::default()
            };
            c.check().unwrap();
        }
        for bad in [
            "notaurl",
            "host:8443",
            "https://host:8443/",
            "https://",
            "ftp://host",
            "https://a b",
        ] {
            let c = ServerConfig {
                allowed_origins: vec![bad.into()],
                ..ServerConfig::default()
            };
            let e = c.check().unwrap_err().to_string();
            assert!(e.contains("is not an origin"), "{bad}: {e}");
        }
    }

    #[test]
    fn timeouts_and_the_resume_grace_are_bounded() {
        for good in [
            "hello_timeout_ms = 60000",
            "idle_timeout_ms = 3600000",
            "resume_grace_ms = 0",
            "resume_grace_ms = 600000",
        ] {
            ServerConfig::from_toml(good).unwrap().check().unwrap();
        }
        for (bad, name) in [
            ("hello_timeout_ms = 0", "hello_timeout_ms"),
            ("hello_timeout_ms = 60001", "hello_timeout_ms"),
            ("idle_timeout_ms = 0", "idle_timeout_ms"),
            ("idle_timeout_ms = 18446744073709551615", "idle_timeout_ms"),
            ("resume_grace_ms = 600001", "resume_grace_ms"),
        ] {
            let e = ServerConfig::from_toml(bad).unwrap().check().unwrap_err();
            assert!(e.to_string().contains(name), "{bad}: {e}");
        }
    }

    #[test]
    fn udp_seal_policies() {
        assert_eq!(ServerConfig::default().udp_seal, UdpSealPolicy::Any);
        let c = ServerConfig::from_toml("udp_seal = \"encrypted\"").unwrap();
        assert_eq!(c.udp_seal, UdpSealPolicy::Encrypted);
        let bad = ServerConfig::from_toml("udp_seal = \"plain\"").unwrap_err();
        assert!(bad.to_string().contains("udp_seal"), "{bad}");
    }

    #[test]
    fn head_motion_modes() {
        let c = ServerConfig::from_toml("head_motion = \"off\"").unwrap();
        c.check().unwrap();
        assert!(c.head_motion.params().is_none());
        let long = ServerConfig::from_toml("head_motion = \"long\"").unwrap();
        assert!(long.head_motion.params().unwrap().long_window_s > 0.0);
        let short = ServerConfig::default().head_motion.params().unwrap();
        assert_eq!(short.long_window_s, 0.0);
        for p in [short, long.head_motion.params().unwrap()] {
            assert!(p.check().is_ok());
        }
        let bad = ServerConfig::from_toml("head_motion = \"sometimes\"").unwrap_err();
        assert!(bad.contains("sometimes"), "{bad}");
    }

    #[test]
    fn tokens_are_random_hex() {
        let a = generate_token().unwrap();
        let b = generate_token().unwrap();
        assert_eq!(a.len(), 32);
        assert_ne!(a, b);
    }
}
