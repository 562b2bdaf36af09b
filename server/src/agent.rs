//! The robot agent: the simulated arm behind a real connection.
//!
//! ```text
//!   WebSocket /ws/robot, one protocol session (crate::wire::Wire) per connection
//!                        <-- Hello(robot, id, token) / Welcome
//!     MotionTarget (MOTION)  --> SimArm::push_target   (while following; refreshes dead-man)
//!     Instruction (COMMAND)  --> to_commands (units -> SI) --> SimArm::command, in order
//!                                (a batch is applied whole before the next step, so a stop
//!                                in it takes effect at once and nothing before it outlives it)
//!     every control period   --> SimArm::step(dt), set_operator_fresh(stream age <= deadman)
//!     at state_hz            --> RobotState (STATE)
//! ```
//!
//! `farhand serve` starts it in-process over a real local WebSocket (the same code path as
//! `farhand robot --connect URL --token T` in another process). On a lost connection the
//! arm leaves follow mode and pauses a move under way (nobody could stop it otherwise); the
//! agent reconnects with a back-off that starts over after a session that was welcomed,
//! with jitter. A WebSocket too counts as lost after [`WS_SILENCE`] without a byte from the
//! server (a half-open TCP connection would otherwise wait for the kernel's timeout), and
//! its datagrams go out through a writer task with a bounded queue: a socket backed up
//! never stops the arm's control loop (what does not fit is dropped, as a network drops
//! it, and the session recovers what must arrive).
//!
//! `udp://host:port` URLs go over sealed UDP ([`crate::udp_client`], [`crate::seal`]) to a
//! server started with `--udp`: no head-of-line blocking on a lossy link, every datagram
//! authenticated with a key derived from the token. UDP has no connection to lose, so the
//! link counts as lost when nothing authentic has come from the server for
//! [`UDP_SILENCE`] (the server sends link stats every second); the agent then starts over
//! with a new handshake, which also finds a server that restarted.
//!
//! `wss://` URLs go over TLS (rustls with ring), trusting the Mozilla roots of `webpki-roots`
//! and the certificates of [`AgentConfig::ca_file`] (a private CA or a self-signed proxy):
//! a robot reaches a server behind the same HTTPS reverse proxy as the headsets.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use farhand_protocol::message::{
    ByeReason, Direction, Feedback, Hello, Instruction, NamedDir, Op, Pose as WirePose, RobotState,
    Role, StatusFlags,
};
use farhand_protocol::session::Event;
use farhand_protocol::{Message, channel};
use farhand_robot::{Command, GripperCommand, Pose, SimArm};
use futures_util::{FutureExt, SinkExt, StreamExt};
use tokio::sync::watch;
use tokio::time::Instant;
use tokio_tungstenite::tungstenite::Message as WsMessage;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;

use crate::seal::Opened;
use crate::udp_client;
use crate::wire::{Wire, sleep_until_opt};

/// Without an authentic datagram from the server for this long, a UDP link is taken as
/// lost (five of the server's once-a-second link stats in a row).
pub const UDP_SILENCE: Duration = Duration::from_secs(5);

/// Without a byte from the server for this long, a WebSocket is taken as lost (ten of its
/// once-a-second link stats; TCP delivers what it can, so this is a dead path or peer, not
/// loss; below the server's own idle timeout of 15 s).
pub const WS_SILENCE: Duration = Duration::from_secs(10);

/// Datagrams waiting for a WebSocket's writer; past it they are dropped (a robot's uplink
/// too narrow for its state stream), never waited for.
pub const WS_WRITE_QUEUE: usize = 256;

/// How long connecting may take (the handshake, or the TCP/TLS/WebSocket setup, and the
/// hello until the welcome).
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);

/// How the agent runs.
#[derive(Debug, Clone)]
pub struct AgentConfig {
    /// `ws://host:port/ws/robot` or `wss://...` (the token is sent in the Hello), or
    /// `udp://host:port` (sealed UDP: the token keys the seal and is never sent).
    pub url: String,
    /// More trusted certificates (PEM) for a `wss://` URL, beside the built-in web roots.
    pub ca_file: Option<PathBuf>,
    /// For a `wss://` URL: accept exactly this server certificate instead of checking it
    /// against trusted roots and the URL's host (the built-in robot of a server that serves
    /// TLS itself, [`crate::tls::pinned_client`]).
    pub pinned_cert: Option<rustls_pki_types::CertificateDer<'static>>,
    /// Access token.
    pub token: String,
    /// Robot id.
    pub robot_id: String,
    /// Dead-man timeout while following.
    pub deadman: Duration,
    /// Robot state rate, Hz.
    pub state_hz: f64,
    /// Reconnect after a lost connection (else return).
    pub reconnect: bool,
    /// How a `udp://` link is sealed ([`crate::seal`]; unused over WebSocket).
    pub udp_seal: crate::seal::SealMode,
}

/// Converts a wire instruction (with units) into arm commands (SI, base frame).
///
/// `resume` clears a latched emergency stop too (the protocol has no separate reset op:
/// resuming is the operator's explicit decision). `cw`/`ccw` turn about the tool axis
/// `tool_z`; a rotation without a direction is refused.
pub fn to_commands(i: &Instruction, estop: bool, tool_z: [f64; 3]) -> Result<Vec<Command>, String> {
    let dist = || -> Result<f64, String> {
        match (i.val, i.unit) {
            (Some(v), Some(u)) if u.is_length() && v.is_finite() => Ok(f64::from(v) * u.to_si()),
            _ => Err("move needs a finite value with a length unit".into()),
        }
    };
    Ok(match i.op {
        Op::Move => match i.dir {
            Some(Direction::Named(d)) => {
                let v = d
                    .vector()
                    .ok_or_else(|| format!("{d} is not a linear direction"))?;
                let s = dist()?;
                vec![Command::MoveBy {
                    delta: v.map(|c| f64::from(c) * s),
                }]
            }
            Some(Direction::Vector(v)) => vec![Command::MoveAlong {
                direction: v.map(f64::from),
                distance: dist()?,
            }],
            None => return Err("move needs a direction".into()),
        },
        Op::Rotate => {
            let angle = match (i.val, i.unit) {
                (Some(v), Some(u)) if !u.is_length() && v.is_finite() => f64::from(v) * u.to_si(),
                _ => return Err("rotate needs a finite value in deg".into()),
            };
            let (axis, sign) = match i.dir {
                Some(Direction::Named(NamedDir::Cw)) => (tool_z, -1.0),
                Some(Direction::Named(NamedDir::Ccw)) => (tool_z, 1.0),
                None => return Err("rotate needs a direction: cw, ccw or an axis".into()),
                Some(Direction::Named(d)) => {
                    (d.vector().unwrap_or([0.0, 0.0, 1.0]).map(f64::from), 1.0)
                }
                Some(Direction::Vector(v)) => (v.map(f64::from), 1.0),
            };
            vec![Command::Rotate {
                axis,
                angle: sign * angle,
            }]
        }
        Op::Follow => vec![Command::Follow],
        Op::StopFollow => vec![Command::StopFollow],
        Op::Pause => vec![Command::Pause],
        Op::Resume if estop => vec![Command::Reset],
        Op::Resume => vec![Command::Resume],
        Op::Stop => vec![Command::Stop],
        Op::Home => vec![Command::Home],
        Op::Open => vec![Command::Gripper(GripperCommand::Open)],
        Op::Close => vec![Command::Gripper(GripperCommand::Close)],
        Op::HalfOpen => vec![Command::Gripper(GripperCommand::Half)],
        Op::Faster => vec![Command::Faster],
        Op::Slower => vec![Command::Slower],
        Op::Undo => vec![Command::Undo],
        Op::Calibrate => Vec::new(),
    })
}

/// The arm's status as a wire robot state.
pub fn robot_state(arm: &SimArm) -> RobotState {
    let s = arm.status();
    let f = s.flags;
    let max_open = arm.params().gripper.max_opening;
    RobotState {
        time_us: (s.time * 1e6) as u64,
        joints: s.joints.iter().map(|j| *j as f32).collect(),
        ee: WirePose {
            position: s.ee.position.map(|v| v as f32),
            orientation: s.ee.quaternion.map(|v| v as f32),
        },
        gripper: (s.gripper.opening / max_open).clamp(0.0, 1.0) as f32,
        flags: StatusFlags {
            moving: f.moving,
            holding: f.holding,
            collision: f.collision,
            estop: f.estop,
            paused: f.paused,
            following: f.following,
            deadman: f.deadman_hold,
            error: f.protective_stop || s.last_error.is_some(),
        },
    }
}

/// An error with its causes, each once: some errors repeat their source in their own text
/// ("IO error: connection refused" caused by "connection refused").
fn error_chain(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if !out.contains(&text) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&text);
        }
    }
    out
}

fn gripper_command(opening: f32) -> GripperCommand {
    if opening < 1.0 / 3.0 {
        GripperCommand::Close
    } else if opening < 2.0 / 3.0 {
        GripperCommand::Half
    } else {
        GripperCommand::Open
    }
}

/// The arm plus the agent's bookkeeping, independent of the transport.
#[derive(Debug)]
pub struct ArmDriver {
    /// The simulated arm.
    pub arm: SimArm,
    deadman: Duration,
    last_target: Option<Instant>,
    was_following: bool,
    gripper: Option<GripperCommand>,
    /// Sessions the server welcomed (the back-off starts over after one).
    pub welcomed: u64,
    /// The motion targets' lateness (capture to arrival, less the quickest).
    lateness: farhand_protocol::lateness::Lateness,
    epoch: Instant,
    /// Targets not followed for being later than [`MAX_TARGET_LATENESS`].
    pub late_targets: u64,
    /// Why instructions were refused or the arm stopped, to tell the server (at most
    /// [`MAX_FEEDBACK`]; the oldest goes first).
    feedback: std::collections::VecDeque<Feedback>,
    /// The arm was in a protective stop at the last step.
    was_protective: bool,
}

/// Most refusals held for the server: a link down for long keeps the newest.
pub const MAX_FEEDBACK: usize = 16;

/// A motion target arriving later than this beyond the stream's quickest is not followed
/// (the server already holds hand frames late past its `max_hand_lateness_ms`, 2 s by
/// default; this catches what waited on the robot's own leg).
pub const MAX_TARGET_LATENESS: Duration = Duration::from_secs(3);

impl ArmDriver {
    /// A driver of the default FH-6 arm.
    pub fn new(deadman: Duration) -> Self {
        ArmDriver {
            arm: SimArm::farhand_default(),
            deadman,
            last_target: None,
            was_following: false,
            gripper: None,
            welcomed: 0,
            lateness: farhand_protocol::lateness::Lateness::new(),
            epoch: Instant::now(),
            late_targets: 0,
            feedback: Default::default(),
            was_protective: false,
        }
    }

    /// Keeps a refusal (or a stop) to tell the server: what, why.
    fn tell(&mut self, instruction: Option<&Instruction>, reason: String) {
        if self.feedback.len() >= MAX_FEEDBACK {
            self.feedback.pop_front();
        }
        self.feedback.push_back(Feedback {
            time_us: (self.arm.time() * 1e6) as u64,
            heard: String::new(),
            gesture: None,
            understood: false,
            instruction: instruction.cloned(),
            reason: reason.chars().take(crate::hub::MAX_ROBOT_REASON).collect(),
            confidence: 1.0,
        });
    }

    /// Puts back a refusal that could not be sent (it is told first next time).
    fn keep_feedback(&mut self, f: Feedback) {
        if self.feedback.len() < MAX_FEEDBACK {
            self.feedback.push_front(f);
        }
    }

    /// The refusals not yet told, oldest first.
    pub fn take_feedback(&mut self) -> Vec<Feedback> {
        self.feedback.drain(..).collect()
    }

    /// Applies a batch of messages from the server in the order they were sent. The whole
    /// batch is applied before the arm's next step, so a stop in it takes effect at once;
    /// applying a stop ahead of what came before it once let an earlier `resume` clear it
    /// (a lost datagram delivers a resume and the stop after it together).
    pub fn apply(&mut self, batch: Vec<Message>, now: Instant) {
        for m in batch {
            match m {
                Message::Instruction(i) => self.instruction(&i, now),
                Message::MotionTarget(t) => self.target(&t, now),
                _ => {}
            }
        }
    }

    fn instruction(&mut self, i: &Instruction, now: Instant) {
        let estop = self.arm.status().flags.estop;
        let z = self.arm.tcp_pose().rotation * nalgebra::Vector3::z();
        match to_commands(i, estop, [z.x, z.y, z.z]) {
            Ok(cmds) => {
                for c in cmds {
                    if matches!(c, Command::Follow) {
                        // The stream gets one dead-man period to start, and its lateness
                        // is its own (another page's clock started elsewhere).
                        self.last_target = Some(now);
                        self.lateness = farhand_protocol::lateness::Lateness::new();
                    }
                    if matches!(
                        c,
                        Command::Stop | Command::Reset | Command::Resume | Command::Follow
                    ) {
                        // The fingers may have stopped short of the hand's last command:
                        // send the hand's gripper afresh.
                        self.gripper = None;
                    }
                    if let Err(e) = self.arm.command(c) {
                        tracing::debug!(error = %e, "command refused");
                        let why = match e {
                            farhand_robot::SimError::EStopLatched => {
                                "the emergency stop is latched: resume first".to_string()
                            }
                            farhand_robot::SimError::Paused => {
                                "the arm is paused: resume first".to_string()
                            }
                            e => e.to_string(),
                        };
                        let what = crate::pipeline::describe(i);
                        self.tell(Some(i), format!("the robot refused {what}: {why}"));
                        // (the rest of a refused instruction's commands would run half of it)
                        break;
                    }
                }
            }
            Err(e) => {
                tracing::debug!(error = %e, "instruction not converted");
                let what = crate::pipeline::describe(i);
                self.tell(Some(i), format!("the robot refused {what}: {e}"));
            }
        }
    }

    fn target(&mut self, t: &farhand_protocol::message::MotionTarget, now: Instant) {
        if !self.arm.status().flags.following {
            return;
        }
        // How late against the quickest target of the stream (capture time on the
        // operator's clock, arrival on this one): a stalled connection releases a backlog
        // of old targets at once, which would replay the hand's path seconds late. Those
        // are not followed (nor do they feed the dead-man, so the arm holds).
        let arrival = now.duration_since(self.epoch).as_micros() as u64;
        let late = Duration::from_micros(self.lateness.observe(t.time_us, arrival));
        if late > MAX_TARGET_LATENESS {
            self.late_targets += 1;
            return;
        }
        let pose = Pose::new(
            t.pose.position.map(f64::from),
            t.pose.orientation.map(f64::from),
        );
        self.last_target = Some(now);
        // An out-of-box target is refused by the arm; one it cannot reach (that pose, or the
        // way to it) leaves the tool where it could still go, with the error reported in the
        // state until the targets are in reach again.
        let _ = self.arm.push_target(&pose);
        let g = gripper_command(t.gripper);
        // Recorded only once the arm took it (it refuses the gripper while paused), so the
        // hand's gripper is sent again until it is.
        if self.gripper != Some(g) && self.arm.command(Command::Gripper(g)).is_ok() {
            self.gripper = Some(g);
        }
    }

    /// Advances the arm one control period at `now`.
    pub fn step(&mut self, now: Instant) {
        let following = self.arm.status().flags.following;
        if following && !self.was_following {
            self.last_target = Some(now);
        }
        self.was_following = following;
        let fresh = !following
            || self
                .last_target
                .is_some_and(|t| now.duration_since(t) <= self.deadman);
        self.arm.set_operator_fresh(fresh);
        let dt = self.arm.params().control_period();
        if let Err(e) = self.arm.step(dt) {
            tracing::warn!(error = %e, "arm step failed");
        }
        let st = self.arm.status();
        let protective = st.flags.protective_stop;
        if protective && !self.was_protective {
            let why = st
                .last_error
                .as_ref()
                .map_or_else(|| "protective stop".to_string(), ToString::to_string);
            self.tell(None, why);
        }
        self.was_protective = protective;
    }

    /// The connection is gone: leave follow mode, and pause a move under way (nobody could
    /// stop it; the operator resumes it once back).
    pub fn disconnected(&mut self) {
        let flags = self.arm.status().flags;
        if flags.following {
            let _ = self.arm.command(Command::StopFollow);
        } else if flags.moving && !flags.paused && !flags.estop {
            let _ = self.arm.command(Command::Pause);
        }
        self.gripper = None;
        self.lateness = farhand_protocol::lateness::Lateness::new();
    }
}

/// Runs the agent until shutdown (or until the connection ends, without `reconnect`).
pub async fn run(cfg: AgentConfig, mut shutdown: watch::Receiver<bool>) -> Result<()> {
    let tls = if cfg.url.starts_with("wss://") {
        Some(tokio_tungstenite::Connector::Rustls(
            match (&cfg.pinned_cert, &cfg.ca_file) {
                (Some(_), Some(_)) => {
                    bail!("a pinned certificate and a CA file exclude each other")
                }
                (Some(cert), None) => crate::tls::pinned_client(cert.clone())?,
                (None, ca) => tls_config(ca.as_deref())?,
            },
        ))
    } else {
        if cfg.ca_file.is_some() || cfg.pinned_cert.is_some() {
            bail!(
                "a CA file or a pinned certificate is for wss:// URLs, and {} is not one",
                cfg.url
            );
        }
        None
    };
    let udp = cfg.url.starts_with("udp://");
    let mut driver = ArmDriver::new(cfg.deadman);
    let mut backoff = BACKOFF_MIN;
    // The jitter's generator, seeded by the clock's nanoseconds and the process.
    let mut jitter = farhand_protocol::netsim::Rng::new(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| u64::from(d.subsec_nanos()))
            ^ (u64::from(std::process::id()) << 32),
    );
    loop {
        if *shutdown.borrow() {
            return Ok(());
        }
        let welcomed_before = driver.welcomed;
        let r = if udp {
            udp_session(&cfg, &mut driver, &mut shutdown).await
        } else {
            session(&cfg, tls.clone(), &mut driver, &mut shutdown).await
        };
        driver.disconnected();
        match r {
            Err(e) if e.downcast_ref::<Replaced>().is_some() => {
                tracing::error!(robot = %cfg.robot_id, error = %e, "stopping");
                return Err(e);
            }
            Ok(()) if !cfg.reconnect => return Ok(()),
            Err(e) if !cfg.reconnect => return Err(e),
            Ok(()) => tracing::info!(robot = %cfg.robot_id, "connection closed; reconnecting"),
            Err(e) => {
                tracing::warn!(robot = %cfg.robot_id, error = %error_chain(&e), "connection failed; reconnecting")
            }
        }
        if *shutdown.borrow() {
            return Ok(());
        }
        // A session that was welcomed starts the back-off over; failures in a row double it.
        if driver.welcomed > welcomed_before {
            backoff = BACKOFF_MIN;
        }
        // Up to a quarter more, so that robots cut off together do not come back together.
        let spread = backoff.mul_f64(jitter.f64() / 4.0);
        // Keep the arm stepping (holding) while disconnected.
        let until = Instant::now() + backoff + spread;
        let period = Duration::from_secs_f64(driver.arm.params().control_period());
        while Instant::now() < until {
            tokio::time::sleep(period).await;
            driver.step(Instant::now());
        }
        backoff = (backoff * 2).min(BACKOFF_MAX);
    }
}

/// First reconnect delay, and the delay after a session that was welcomed.
pub const BACKOFF_MIN: Duration = Duration::from_millis(200);
/// Longest reconnect delay.
pub const BACKOFF_MAX: Duration = Duration::from_secs(5);

/// The TLS client settings of a `wss://` connection: TLS 1.2 and 1.3 with ring, trusting
/// the web roots and the certificates in `ca_file`.
pub fn tls_config(ca_file: Option<&std::path::Path>) -> Result<Arc<rustls::ClientConfig>> {
    use rustls_pki_types::CertificateDer;
    use rustls_pki_types::pem::PemObject;
    let mut roots = rustls::RootCertStore {
        roots: webpki_roots::TLS_SERVER_ROOTS.to_vec(),
    };
    if let Some(path) = ca_file {
        let mut added = 0;
        // read to a limit: a device or FIFO (`--ca /dev/zero`) was read as one endless line
        // (a 4 GiB allocation failed and aborted the agent)
        let pem = crate::config::read_limited(path, crate::tls::MAX_PEM_BYTES)
            .with_context(|| format!("cannot read the CA file {}", path.display()))?;
        for cert in CertificateDer::pem_slice_iter(&pem) {
            let cert = cert.with_context(|| format!("CA file {}", path.display()))?;
            roots.add(cert).with_context(|| {
                format!("CA file {}: a certificate is not usable", path.display())
            })?;
            added += 1;
        }
        if added == 0 {
            bail!("CA file {} holds no certificate", path.display());
        }
    }
    let config = rustls::ClientConfig::builder_with_provider(crate::tls::provider())
        .with_safe_default_protocol_versions()
        .context("TLS settings")?
        .with_root_certificates(roots)
        .with_no_client_auth();
    Ok(Arc::new(config))
}

async fn session(
    cfg: &AgentConfig,
    tls: Option<tokio_tungstenite::Connector>,
    driver: &mut ArmDriver,
    shutdown: &mut watch::Receiver<bool>,
) -> Result<()> {
    let mut wscfg = WebSocketConfig::default();
    wscfg.read_buffer_size = 4 * 1024;
    wscfg.max_message_size = Some(64 * 1024);
    // The token also goes in the upgrade's Authorization header: the server then knows the
    // connection is authenticated before its hello (it is not one of its address's pending
    // connections, which a reverse proxy in front of many peers shares) and refuses a wrong
    // token with an HTTP 401 at once.
    let mut request = cfg
        .url
        .as_str()
        .into_client_request()
        .with_context(|| format!("invalid robot endpoint {}", cfg.url))?;
    request.headers_mut().insert(
        "authorization",
        format!("Bearer {}", cfg.token)
            .parse()
            .context("the token cannot go in an HTTP header")?,
    );
    let deadline = Instant::now() + CONNECT_TIMEOUT;
    let connecting =
        tokio_tungstenite::connect_async_tls_with_config(request, Some(wscfg), true, tls);
    let (mut ws, _) = tokio::time::timeout_at(deadline, connecting)
        .await
        .map_err(|_| anyhow!("no answer within {CONNECT_TIMEOUT:?}"))
        .with_context(|| format!("cannot connect to {}", cfg.url))?
        .map_err(|e| match e {
            // The server's reason is in the body ({"error": "wrong token"}).
            tokio_tungstenite::tungstenite::Error::Http(resp) => {
                let body = resp.body().as_deref().map(String::from_utf8_lossy);
                anyhow!(
                    "the server refused the connection: {} {}",
                    resp.status(),
                    body.unwrap_or_default()
                )
            }
            e => anyhow::Error::new(e),
        })
        .with_context(|| format!("cannot connect to {}", cfg.url))?;
    let mut wire = Wire::hello(
        Instant::now(),
        Hello::new(Role::Robot, &cfg.token, &cfg.robot_id),
    );
    flush(&mut ws, &mut wire).await?;
    // The welcome (or a bye), within the connect timeout.
    'welcome: loop {
        let m = tokio::time::timeout_at(deadline, ws.next())
            .await
            .map_err(|_| anyhow!("no welcome within {CONNECT_TIMEOUT:?}"))?
            .ok_or_else(|| anyhow!("closed before welcome"))??;
        let WsMessage::Binary(b) = m else { continue };
        wire.input(&b);
        for ev in wire.events() {
            if let Event::Message { message, .. } = ev {
                match message {
                    Message::Welcome(w) => {
                        tracing::info!(robot = %cfg.robot_id, session = w.session_id, "robot connected");
                        driver.welcomed += 1;
                        break 'welcome;
                    }
                    Message::Bye { reason, text } => {
                        bail!("refused by the server: {reason}: {text}")
                    }
                    m => bail!("expected welcome, got {:?}", m.kind()),
                }
            }
        }
    }
    tokio::time::timeout_at(deadline, flush(&mut ws, &mut wire))
        .await
        .map_err(|_| anyhow!("the server took nothing within {CONNECT_TIMEOUT:?}"))??;
    let (sink, mut stream) = ws.split();
    let mut out = Writer::spawn(sink);
    let mut step = control_interval(driver);
    let mut sched = Schedule::new(cfg.state_hz);
    let mut heard = Instant::now();
    loop {
        let due = wire.deadline();
        tokio::select! {
            biased;
            m = stream.next() => {
                let now = Instant::now();
                heard = now;
                let mut item = m;
                let mut taken = 0;
                loop {
                    taken += 1;
                    match item {
                        None => return Ok(()),
                        Some(Err(e)) => return Err(e.into()),
                        Some(Ok(WsMessage::Binary(b))) => wire.input(&b),
                        Some(Ok(WsMessage::Close(_))) => return Ok(()),
                        Some(Ok(_)) => {}
                    }
                    if taken >= 64 {
                        break;
                    }
                    match stream.next().now_or_never() {
                        Some(next) => item = next,
                        None => break,
                    }
                }
                let (batch, bye) = take_events(&mut wire);
                driver.apply(batch, now);
                // Acks for what arrived.
                sched.sent_bytes += out.queue(&mut wire)?;
                if let Some((reason, text)) = bye {
                    return said_bye(&cfg.robot_id, reason, &text);
                }
            }
            _ = sleep_until_opt(due), if due.is_some() => {
                wire.timeout();
                sched.sent_bytes += out.queue(&mut wire)?;
            }
            _ = step.tick() => {
                let now = Instant::now();
                if now.duration_since(heard) > WS_SILENCE {
                    bail!("nothing from the server for {WS_SILENCE:?}: the link is lost");
                }
                sched.tick(now, driver, &mut wire);
                sched.sent_bytes += out.queue(&mut wire)?;
            }
            _ = shutdown.changed() => {
                send_bye(&mut wire);
                let _ = out.queue(&mut wire);
                out.close(Duration::from_secs(1)).await;
                return Ok(());
            }
        }
    }
}

/// A WebSocket's sending half in a task of its own, fed through a bounded queue, so that a
/// socket backed up never blocks the control loop. The task ends with the writer.
struct Writer {
    tx: Option<tokio::sync::mpsc::Sender<WsMessage>>,
    task: tokio::task::JoinHandle<()>,
    dropped: u64,
}

impl Writer {
    fn spawn<S>(mut sink: S) -> Writer
    where
        S: futures_util::Sink<WsMessage> + Unpin + Send + 'static,
    {
        let (tx, mut rx) = tokio::sync::mpsc::channel::<WsMessage>(WS_WRITE_QUEUE);
        let task = tokio::spawn(async move {
            while let Some(m) = rx.recv().await {
                let close = matches!(m, WsMessage::Close(_));
                if sink.send(m).await.is_err() || close {
                    break;
                }
            }
        });
        Writer {
            tx: Some(tx),
            task,
            dropped: 0,
        }
    }

    /// Queues what the session has to send; returns the bytes queued. A full queue drops
    /// the datagram (counted, as a network would); a writer that ended is an error.
    fn queue(&mut self, wire: &mut Wire) -> Result<u64> {
        let Some(tx) = &self.tx else {
            bail!("the connection's writer has stopped");
        };
        let mut n = 0;
        for b in wire.transmit() {
            let len = b.len() as u64;
            match tx.try_send(WsMessage::Binary(b.into())) {
                Ok(()) => n += len,
                Err(tokio::sync::mpsc::error::TrySendError::Full(_)) => {
                    self.dropped += 1;
                    if self.dropped.is_power_of_two() {
                        tracing::warn!(
                            dropped = self.dropped,
                            "the uplink is backed up: datagrams dropped"
                        );
                    }
                }
                Err(tokio::sync::mpsc::error::TrySendError::Closed(_)) => {
                    bail!("the connection's writer has stopped (the socket failed)");
                }
            }
        }
        Ok(n)
    }

    /// Sends a close after what is queued and waits up to `grace` for it to go.
    async fn close(mut self, grace: Duration) {
        if let Some(tx) = self.tx.take() {
            let _ = tx.try_send(WsMessage::Close(None));
        }
        let _ = tokio::time::timeout(grace, &mut self.task).await;
    }
}

impl Drop for Writer {
    fn drop(&mut self) {
        // A socket backed up for good would hold the task on its last send.
        self.task.abort();
    }
}

/// The agent's control loop period (the arm's), missed ticks caught up.
pub fn control_interval(driver: &ArmDriver) -> tokio::time::Interval {
    let period = Duration::from_secs_f64(driver.arm.params().control_period());
    let mut step = tokio::time::interval(period);
    step.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    step
}

/// What a robot sends on its own: a robot state at `state_hz`, link stats once a second
/// (with the bit rate it sent). The agent's transports and the test suite's UDP robot
/// share it.
#[derive(Debug)]
pub struct Schedule {
    state_period: Duration,
    next_state: Instant,
    next_stats: Instant,
    /// Bytes sent since the last link stats (the caller adds what it writes).
    pub sent_bytes: u64,
}

impl Schedule {
    /// States at `state_hz` (clamped to 1..=200; NaN is 1), the first at once.
    pub fn new(state_hz: f64) -> Schedule {
        let now = Instant::now();
        // NaN passes `clamp` and made `from_secs_f64` panic
        let hz = if state_hz.is_nan() {
            1.0
        } else {
            state_hz.clamp(1.0, 200.0)
        };
        Schedule {
            state_period: Duration::from_secs_f64(1.0 / hz),
            next_state: now,
            next_stats: now + Duration::from_secs(1),
            sent_bytes: 0,
        }
    }

    /// One control period at `now`: steps the arm and queues what is due; whether a robot
    /// state was queued.
    pub fn tick(&mut self, now: Instant, driver: &mut ArmDriver, wire: &mut Wire) -> bool {
        driver.step(now);
        let state_due = now >= self.next_state;
        if state_due {
            self.next_state += self.state_period;
            if self.next_state < now {
                self.next_state = now + self.state_period;
            }
            let st = Message::RobotState(robot_state(&driver.arm));
            let _ = wire.send(channel::STATE, st);
        }
        for f in driver.take_feedback() {
            // (a full buffer keeps it for the next tick, the newest MAX_FEEDBACK kept)
            if wire
                .send(channel::COMMAND, Message::Feedback(f.clone()))
                .is_err()
            {
                driver.keep_feedback(f);
                break;
            }
        }
        if now >= self.next_stats {
            self.next_stats = now + Duration::from_secs(1);
            let ls = wire.session().link_stats((self.sent_bytes * 8) as f32);
            self.sent_bytes = 0;
            let _ = wire.send(channel::STATS, Message::LinkStats(ls));
        }
        state_due
    }
}

/// The session's events: the messages for the arm (delivered and fitted), and the
/// server's bye if it said one. Corrupt frames were counted by the session and are
/// logged here.
fn take_events(wire: &mut Wire) -> (Vec<Message>, Option<(ByeReason, String)>) {
    let mut batch = Vec::new();
    let mut bye = None;
    for ev in wire.events() {
        match ev {
            Event::Message {
                message: Message::Bye { reason, text },
                ..
            } => bye = Some((reason, text)),
            Event::Message { message, .. } | Event::Fitted { message, .. } => batch.push(message),
            Event::Corrupt { error } => {
                tracing::debug!(error = %error, "bad frame from the server")
            }
            Event::Skipped { .. } => {}
        }
    }
    (batch, bye)
}

/// Another robot took this robot's id on the server (the newer connection keeps it).
#[derive(Debug)]
struct Replaced {
    robot_id: String,
    text: String,
}

impl std::fmt::Display for Replaced {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "another robot connected as {:?} and replaced this one ({}); not reconnecting, \
             or the two would take the id from each other for ever",
            self.robot_id, self.text
        )
    }
}

impl std::error::Error for Replaced {}

/// The end of a session the server closed: an error that stops the agent when another robot
/// replaced it, else a reason to reconnect.
fn said_bye(robot_id: &str, reason: ByeReason, text: &str) -> Result<()> {
    tracing::info!(%reason, %text, "server said bye");
    if reason == ByeReason::Replaced {
        return Err(Replaced {
            robot_id: robot_id.to_owned(),
            text: text.to_owned(),
        }
        .into());
    }
    Ok(())
}

fn send_bye(wire: &mut Wire) {
    let bye = Message::Bye {
        reason: ByeReason::Normal,
        text: "robot agent stopping".into(),
    };
    let _ = wire.send(channel::CONTROL, bye);
}

/// One connection over sealed UDP, until the server says bye, falls silent for
/// [`UDP_SILENCE`], or shutdown.
async fn udp_session(
    cfg: &AgentConfig,
    driver: &mut ArmDriver,
    shutdown: &mut watch::Receiver<bool>,
) -> Result<()> {
    let server = udp_client::resolve(&cfg.url).await?;
    let mut link = udp_client::connect(
        server,
        &cfg.token,
        cfg.udp_seal,
        &cfg.robot_id,
        CONNECT_TIMEOUT,
    )
    .await
    .with_context(|| format!("cannot connect to {}", cfg.url))?;
    driver.welcomed += 1;
    tracing::info!(
        robot = %cfg.robot_id,
        session = link.welcome.session_id,
        %server,
        local = %link.local,
        seal = %link.peer.mode(),
        "robot connected over sealed UDP"
    );
    let mut step = control_interval(driver);
    let mut sched = Schedule::new(cfg.state_hz);
    let mut buf = vec![0u8; udp_client::RECV_BUFFER];
    let mut heard = Instant::now();
    let mut forged = 0u64;
    loop {
        let due = link.wire.deadline();
        tokio::select! {
            biased;
            r = link.sock.recv(&mut buf) => {
                let now = Instant::now();
                match r {
                    Ok(n) => match link.peer.open(&buf[..n]) {
                        Opened::Authentic(f) => {
                            heard = now;
                            link.wire.input(&f);
                        }
                        // Line noise: the session counts it (and NACKs what it claims to be).
                        Opened::Noise(f) => link.wire.input(f),
                        Opened::Forged => {
                            forged += 1;
                            if forged.is_power_of_two() {
                                tracing::warn!(robot = %cfg.robot_id, forged, "datagrams with a bad seal dropped");
                            }
                        }
                    },
                    // An ICMP error for an earlier datagram: the server is away (the
                    // silence check decides when to start over).
                    Err(e) => tracing::debug!(error = %e, "UDP receive"),
                }
                let (batch, bye) = take_events(&mut link.wire);
                driver.apply(batch, now);
                sched.sent_bytes += link.flush().await;
                if let Some((reason, text)) = bye {
                    return said_bye(&cfg.robot_id, reason, &text);
                }
            }
            _ = sleep_until_opt(due), if due.is_some() => {
                link.wire.timeout();
                sched.sent_bytes += link.flush().await;
            }
            _ = step.tick() => {
                let now = Instant::now();
                if now.duration_since(heard) > UDP_SILENCE {
                    bail!("nothing authentic from {server} for {UDP_SILENCE:?}");
                }
                sched.tick(now, driver, &mut link.wire);
                sched.sent_bytes += link.flush().await;
            }
            _ = shutdown.changed() => {
                send_bye(&mut link.wire);
                link.flush().await;
                return Ok(());
            }
        }
    }
}

/// Writes what the session has ready; the bytes written.
async fn flush<S>(ws: &mut S, wire: &mut Wire) -> Result<u64>
where
    S: futures_util::Sink<WsMessage, Error = tokio_tungstenite::tungstenite::Error> + Unpin,
{
    let mut n = 0;
    for b in wire.transmit() {
        n += b.len() as u64;
        ws.feed(WsMessage::Binary(b.into())).await?;
    }
    if n > 0 {
        ws.flush().await?;
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_schedule_takes_any_state_rate() {
        // `farhand robot --state-hz NaN` panicked once welcomed
        for hz in [f64::NAN, f64::INFINITY, -1.0, 0.0, 1e300] {
            let s = Schedule::new(hz);
            assert!(s.state_period >= Duration::from_millis(5), "{hz}: {s:?}");
        }
    }

    fn instr(op: Op) -> Message {
        Message::Instruction(Instruction::simple(op))
    }

    fn move_up_5cm() -> Message {
        Message::Instruction(Instruction::move_by(
            farhand_protocol::message::Direction::Named(NamedDir::Up),
            5.0,
            farhand_protocol::message::Unit::Cm,
        ))
    }

    fn run_for(d: &mut ArmDriver, now: &mut Instant, secs: f64) {
        let period = Duration::from_secs_f64(d.arm.params().control_period());
        for _ in 0..(secs / period.as_secs_f64()) as usize {
            *now += period;
            d.step(*now);
        }
    }

    fn hold_target(d: &ArmDriver, time_us: u64, gripper: f32) -> Message {
        let tcp = d.arm.tcp_pose();
        Message::MotionTarget(farhand_protocol::message::MotionTarget {
            time_us,
            pose: farhand_protocol::message::Pose {
                position: tcp.translation.vector.map(|v| v as f32).into(),
                orientation: tcp.rotation.coords.map(|v| v as f32).into(),
            },
            gripper,
        })
    }

    #[test]
    fn a_batch_is_applied_in_order_so_nothing_before_a_stop_outlives_it() {
        let mut now = Instant::now();
        // A resume and a stop delivered together (the resume's datagram was lost): stopped.
        let mut d = ArmDriver::new(Duration::from_millis(300));
        d.apply(vec![instr(Op::Resume), instr(Op::Stop)], now);
        assert!(d.arm.status().flags.estop);
        // From a latched stop: resume, a move, and a stop again: latched, and still.
        let start = d.arm.tcp_pose().translation.vector;
        d.apply(vec![instr(Op::Resume), move_up_5cm(), instr(Op::Stop)], now);
        run_for(&mut d, &mut now, 3.0);
        assert!(d.arm.status().flags.estop);
        let moved = (d.arm.tcp_pose().translation.vector - start).norm();
        assert!(moved < 1e-6, "moved {moved} m after the stop");
        // A pause last holds a move sent before it in the same batch, which resume finishes.
        let mut d = ArmDriver::new(Duration::from_millis(300));
        let start = d.arm.tcp_pose().translation.vector;
        d.apply(vec![move_up_5cm(), instr(Op::Pause)], now);
        run_for(&mut d, &mut now, 2.0);
        assert!(d.arm.status().flags.paused);
        assert!((d.arm.tcp_pose().translation.vector - start).norm() < 1e-6);
        d.apply(vec![instr(Op::Resume)], now);
        run_for(&mut d, &mut now, 3.0);
        let up = d.arm.tcp_pose().translation.vector.z - start.z;
        assert!((up - 0.05).abs() < 1e-3, "moved up {up} m");
    }

    #[test]
    fn the_hands_gripper_is_sent_again_after_a_pause_refused_it() {
        let mut now = Instant::now();
        let mut d = ArmDriver::new(Duration::from_millis(300));
        d.apply(vec![instr(Op::Follow)], now);
        d.apply(vec![hold_target(&d, 1, 1.0)], now);
        d.apply(vec![instr(Op::Pause)], now);
        // The hand closes while paused: refused by the arm.
        for k in 0..10 {
            d.apply(vec![hold_target(&d, 2 + k, 0.0)], now);
            run_for(&mut d, &mut now, 0.05);
        }
        d.apply(vec![instr(Op::Resume)], now);
        for k in 0..40 {
            d.apply(vec![hold_target(&d, 20 + k, 0.0)], now);
            run_for(&mut d, &mut now, 0.05);
        }
        let opening = d.arm.status().gripper.opening;
        assert!(opening < 1e-6, "gripper still open: {opening} m");
    }

    #[test]
    fn targets_released_late_by_a_stalled_connection_are_not_followed() {
        let t0 = Instant::now();
        let mut d = ArmDriver::new(Duration::from_millis(300));
        d.apply(vec![instr(Op::Follow)], t0);
        // A second of targets at 90 Hz arriving 20 ms after capture (operator clock 7 s ahead).
        let capture = |k: u64| 7_000_000 + k * 11_111;
        for k in 0..90 {
            let at = t0 + Duration::from_micros(k * 11_111 + 20_000);
            let m = hold_target(&d, capture(k), 1.0);
            d.apply(vec![m], at);
        }
        assert_eq!(d.late_targets, 0);
        // Then four seconds of targets held back and released together.
        let released = t0 + Duration::from_micros(90 * 11_111 + 4_000_000 + 20_000);
        let held: Vec<Message> = (90..450)
            .map(|k| hold_target(&d, capture(k), 1.0))
            .collect();
        d.apply(held, released);
        // Those more than 3 s late are not followed (about the first second's 90); the rest are.
        assert!(
            (80..=100).contains(&d.late_targets),
            "{} late",
            d.late_targets
        );
        assert_eq!(d.last_target, Some(released));
    }

    #[test]
    fn a_second_page_with_its_own_clock_is_followed() {
        let t0 = Instant::now();
        let mut d = ArmDriver::new(Duration::from_millis(300));
        // Page A: capture times from its load, as the arm's clock sees them.
        d.apply(vec![instr(Op::Follow)], t0);
        for k in 0..90u64 {
            let m = hold_target(&d, 10_000_000 + k * 11_111, 1.0);
            d.apply(vec![m], t0 + Duration::from_micros(k * 11_111));
        }
        d.apply(vec![instr(Op::StopFollow)], t0 + Duration::from_secs(2));
        // Page B, loaded 100 s later: its capture times are 100 s "behind", yet ahead of
        // A's last, so they do not look like a clock stepped back.
        let later = t0 + Duration::from_secs(200);
        d.apply(vec![instr(Op::Follow)], later);
        for k in 0..90u64 {
            let m = hold_target(&d, 100_000_000 + k * 11_111, 1.0);
            d.apply(vec![m], later + Duration::from_micros(k * 11_111));
        }
        assert_eq!(d.late_targets, 0);
        assert_eq!(
            d.last_target,
            Some(later + Duration::from_micros(89 * 11_111))
        );
    }

    #[test]
    fn after_a_stop_the_hands_gripper_is_sent_afresh() {
        let mut now = Instant::now();
        let mut d = ArmDriver::new(Duration::from_millis(300));
        d.apply(vec![instr(Op::Follow)], now);
        let m = hold_target(&d, 1, 0.0);
        d.apply(vec![m], now);
        run_for(&mut d, &mut now, 0.1);
        // Stopped while the fingers travel: they stand half-way.
        d.apply(vec![instr(Op::Stop)], now);
        let stood = d.arm.status().gripper.opening;
        assert!(stood > 0.01, "{stood}");
        d.apply(vec![instr(Op::Resume), instr(Op::Follow)], now);
        for k in 0..40 {
            let m = hold_target(&d, 10 + k, 0.0);
            d.apply(vec![m], now);
            run_for(&mut d, &mut now, 0.05);
        }
        let opening = d.arm.status().gripper.opening;
        assert!(
            opening < 1e-6,
            "the hand still pinches, the gripper at {opening} m"
        );
    }

    #[test]
    fn a_lost_connection_pauses_a_move_under_way() {
        let mut now = Instant::now();
        let mut d = ArmDriver::new(Duration::from_millis(300));
        let start = d.arm.tcp_pose().translation.vector;
        d.apply(vec![move_up_5cm()], now);
        run_for(&mut d, &mut now, 0.1);
        d.disconnected();
        let at = d.arm.tcp_pose().translation.vector;
        run_for(&mut d, &mut now, 3.0);
        let after = (d.arm.tcp_pose().translation.vector - at).norm();
        assert!(after < 5e-3, "moved {after} m after the link was lost");
        assert!(d.arm.status().flags.paused);
        assert!((at - start).norm() < 0.05);
    }

    #[test]
    fn an_error_chain_names_each_cause_once() {
        let io = std::io::Error::new(std::io::ErrorKind::ConnectionRefused, "refused");
        #[derive(Debug)]
        struct Wrap(std::io::Error);
        impl std::fmt::Display for Wrap {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                write!(f, "IO error: {}", self.0)
            }
        }
        impl std::error::Error for Wrap {
            fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
                Some(&self.0)
            }
        }
        let e = anyhow::Error::new(Wrap(io)).context("cannot connect to ws://x");
        assert_eq!(
            error_chain(&e),
            "cannot connect to ws://x: IO error: refused"
        );
        assert_eq!(
            format!("{e:#}"),
            "cannot connect to ws://x: IO error: refused: refused"
        );
    }
}
