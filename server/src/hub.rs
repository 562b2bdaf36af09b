//! The hub: who is connected, who controls which robot, and where messages go.
//!
//! ```text
//!   operator conn --claim/motion/instruction--> Hub --MOTION/COMMAND--> robot conn
//!   robot conn ----------RobotState----------> Hub --STATE--> controller + watchers
//!                                               \--JSON--> dashboards (broadcast)
//! ```
//!
//! Connection tasks own their sockets and sessions; the hub only holds each one's
//! outbound queues ([`PeerTx`]) and a little state, behind one short-held lock (no
//! `.await` while it is held). Every peer has two queues: `urgent` (stop, pause, close)
//! is always drained before `normal`, so a safety command is never stuck behind motion.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering::Relaxed};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use farhand_protocol::Message;
use farhand_protocol::channel;
use farhand_protocol::message::{
    ByeReason, ClaimResult, Feedback, Instruction, MotionTarget, Op, RobotState, Role,
};
use serde::Serialize;
use tokio::sync::{broadcast, mpsc, watch};
use tokio::time::Instant;

use crate::config::ServerConfig;
use crate::link::{Leg, LinkParams};
use crate::metrics::{ConnGauge, Metrics};

/// Capacity of a peer's normal outbound queue, frames.
pub const QUEUE_NORMAL: usize = 256;
/// A resume takes a session over from a connection still open that has delivered nothing
/// for this long (a peer sends at least its link stats every second).
pub const RESUME_TAKEOVER_SILENCE: Duration = Duration::from_secs(5);
/// Capacity of a peer's urgent outbound queue, frames.
pub const QUEUE_URGENT: usize = 32;
/// Capacity of the dashboard broadcast, events.
pub const DASHBOARD_EVENTS: usize = 256;
/// Notable dashboard events (sessions, claims, instructions, robot status changes, link
/// changes, game rounds) kept for dashboards that connect later, newest last.
pub const RECENT_EVENTS: usize = 100;

/// Something for a connection task to send.
#[derive(Debug)]
pub enum Outgoing {
    /// A message on a channel; `ingress` is when the input that caused it arrived
    /// (for the relay-latency histogram).
    Msg {
        /// Channel id.
        channel: u8,
        /// The message.
        message: Message,
        /// Arrival time of the operator input this relays.
        ingress: Option<Instant>,
        /// The queues' stop count when it was queued ([`PeerRx::stale`]).
        epoch: u64,
    },
    /// Close the session with a bye.
    Close {
        /// Why.
        reason: ByeReason,
        /// Detail.
        text: String,
    },
}

/// The sending halves of a peer's queues.
#[derive(Debug, Clone)]
pub struct PeerTx {
    normal: mpsc::Sender<Outgoing>,
    urgent: mpsc::Sender<Outgoing>,
    /// Stops and pauses queued so far (shared with the [`PeerRx`]).
    stops: Arc<AtomicU64>,
}

/// The receiving halves, owned by the connection task.
#[derive(Debug)]
pub struct PeerRx {
    /// Normal queue.
    pub normal: mpsc::Receiver<Outgoing>,
    /// Urgent queue (drained first).
    pub urgent: mpsc::Receiver<Outgoing>,
    stops: Arc<AtomicU64>,
}

impl PeerRx {
    /// Whether `o` is an instruction queued on the normal lane before a stop or a pause
    /// that has gone out ahead of it on the urgent lane: it must not run after that stop
    /// (nor after a resume queued behind the stop, which would otherwise find it already
    /// waiting), so the connection drops it. A stop stops what was asked before it. This
    /// is the count of stops and pauses so far, which such an instruction was queued before.
    pub fn stale_since(&self) -> u64 {
        self.stops.load(Relaxed)
    }

    /// Whether `o` is such an instruction ([`Self::stale_since`]).
    pub fn stale(&self, o: &Outgoing) -> bool {
        matches!(o, Outgoing::Msg { message: Message::Instruction(_), epoch, .. }
            if *epoch < self.stops.load(Relaxed))
    }
}

/// A new pair of queues.
pub fn peer_queues() -> (PeerTx, PeerRx) {
    let (n_tx, n_rx) = mpsc::channel(QUEUE_NORMAL);
    let (u_tx, u_rx) = mpsc::channel(QUEUE_URGENT);
    let stops = Arc::new(AtomicU64::new(0));
    (
        PeerTx {
            normal: n_tx,
            urgent: u_tx,
            stops: stops.clone(),
        },
        PeerRx {
            normal: n_rx,
            urgent: u_rx,
            stops,
        },
    )
}

impl PeerTx {
    /// Queues a message; drops it (counted) when the queue is full.
    pub fn send(
        &self,
        metrics: &Metrics,
        channel: u8,
        message: Message,
        ingress: Option<Instant>,
    ) -> bool {
        let ok = self
            .normal
            .try_send(Outgoing::Msg {
                channel,
                message,
                ingress,
                epoch: self.stops.load(Relaxed),
            })
            .is_ok();
        if !ok {
            metrics.queue_drops.fetch_add(1, Relaxed);
        }
        ok
    }

    /// Queues on the urgent lane. A stop or a pause there makes the instructions still
    /// waiting on the normal lane stale ([`PeerRx::stale`]).
    pub fn send_urgent(&self, metrics: &Metrics, channel: u8, message: Message) -> bool {
        let stop =
            matches!(&message, Message::Instruction(i) if matches!(i.op, Op::Stop | Op::Pause));
        let epoch = if stop {
            self.stops.fetch_add(1, Relaxed) + 1
        } else {
            self.stops.load(Relaxed)
        };
        let ok = self
            .urgent
            .try_send(Outgoing::Msg {
                channel,
                message,
                ingress: None,
                epoch,
            })
            .is_ok();
        if stop && !ok {
            // (refused busy: the stop did not go, so neither does what waits become stale)
            self.stops.fetch_sub(1, Relaxed);
        }
        if !ok {
            metrics.queue_drops.fetch_add(1, Relaxed);
        }
        ok
    }

    /// Asks the connection to close with a bye.
    pub fn close(&self, reason: ByeReason, text: impl Into<String>) {
        let _ = self.urgent.try_send(Outgoing::Close {
            reason,
            text: text.into(),
        });
    }

    /// Frames waiting.
    pub fn depth(&self) -> usize {
        (self.normal.max_capacity() - self.normal.capacity())
            + (self.urgent.max_capacity() - self.urgent.capacity())
    }
}

/// True for ids of 1 to 64 characters from `[A-Za-z0-9_.-]`.
pub fn valid_robot_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= farhand_protocol::message::MAX_NAME
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
}

/// A connected robot.
#[derive(Debug)]
struct RobotEntry {
    session: u64,
    tx: PeerTx,
    state: Option<RobotState>,
    state_at: Option<Instant>,
    controller: Option<u64>,
    watchers: HashSet<u64>,
    /// Why the robot last refused an instruction or stopped, as it said (a feedback
    /// message); shown while its state says `error`, forgotten when it no longer does.
    refusal: Option<String>,
    /// Feedback messages of the robot's that may still be passed on now, and when that
    /// was counted ([`ROBOT_FEEDBACK_RATE`]).
    refusal_budget: (f64, Option<Instant>),
}

/// How many feedback messages of one robot are passed on to its operators and dashboards:
/// a burst of this many, then this many a second (a robot flooding them would push every
/// other event out of the dashboards' history and fill its operators' command channels); the
/// API's `error_reason` keeps the newest anyway.
pub const ROBOT_FEEDBACK_RATE: f64 = 5.0;

impl RobotEntry {
    /// The sessions that see what the robot says: its controller, then its watchers.
    fn audience(&self) -> Vec<u64> {
        self.controller
            .into_iter()
            .chain(self.watchers.iter().copied())
            .collect()
    }
}

/// Queues `message` on `channel` for each of `targets` still connected.
fn fan_out(
    sessions: &BTreeMap<u64, SessionEntry>,
    targets: &[u64],
    metrics: &Metrics,
    channel: u8,
    message: &Message,
) {
    for t in targets {
        if let Some(tx) = sessions.get(t).and_then(|s| s.tx.as_ref()) {
            tx.send(metrics, channel, message.clone(), None);
        }
    }
}

/// A session (operator, robot or dashboard).
#[derive(Debug)]
struct SessionEntry {
    role: Role,
    name: String,
    transport: &'static str,
    remote: String,
    tx: Option<PeerTx>,
    robot: Option<String>,
    controller: bool,
    opened: Instant,
    /// Set when the connection dropped; the session may be resumed until then + grace.
    detached_at: Option<Instant>,
    rtt: Option<Duration>,
    /// The pacing of the connection's paced stream (motion targets to a robot, robot
    /// states to an operator): every n-th sample sent (1: all).
    stride: u32,
    /// An operator's hand lateness and whether it is over the limit.
    hand_late: Option<(Duration, bool)>,
    /// Which connection has the session: counts up with every resume, so the connection a
    /// resume took it from does not detach it when it ends.
    attach: u64,
    /// When the connection last delivered new data (its connection task reports it once a
    /// second).
    heard: Instant,
}

#[derive(Debug, Default)]
struct Inner {
    robots: BTreeMap<String, RobotEntry>,
    sessions: BTreeMap<u64, SessionEntry>,
}

/// A robot as the API shows it.
#[derive(Debug, Clone, Serialize)]
pub struct RobotView {
    /// Robot id.
    pub id: String,
    /// `idle`, `moving`, `following`, `paused`, `deadman`, `estop`, `error`, `collision` or
    /// `connecting` (no state yet).
    pub status: &'static str,
    /// Joint positions, radians.
    pub joints: Vec<f32>,
    /// End-effector position, millimetres, base frame.
    pub ee_mm: [f32; 3],
    /// End-effector orientation `[x, y, z, w]`.
    pub ee_quat: [f32; 4],
    /// Gripper opening, 0 closed to 1 open.
    pub gripper: f32,
    /// All status flags.
    pub flags: farhand_protocol::message::StatusFlags,
    /// Session id of the robot's connection.
    pub session: u64,
    /// Session id of the controlling operator, if any.
    pub controller: Option<u64>,
    /// Session ids of watchers.
    pub watchers: Vec<u64>,
    /// Age of the last state, milliseconds.
    pub state_age_ms: Option<u64>,
    /// While the state says `error`: why, as the robot said it ("the robot refused move up
    /// 12 cm: target ... is outside the workspace box", "protective stop: ..."); `null`
    /// otherwise, or when the robot gave no reason.
    pub error_reason: Option<String>,
}

/// Longest reason a robot's feedback is kept and passed on with (characters).
pub const MAX_ROBOT_REASON: usize = 200;

/// The first `n` characters of `s`.
fn truncate_chars(s: &str, n: usize) -> String {
    s.chars().take(n).collect()
}

/// A session as the API shows it.
#[derive(Debug, Clone, Serialize)]
pub struct SessionView {
    /// Session id.
    pub id: u64,
    /// `operator`, `robot` or `dashboard`.
    pub role: &'static str,
    /// Peer name.
    pub name: String,
    /// `websocket`, `udp (encrypted)` or `udp (authenticated)`.
    pub transport: &'static str,
    /// Remote address.
    pub remote: String,
    /// Claimed or watched robot.
    pub robot: Option<String>,
    /// Controls `robot`.
    pub controller: bool,
    /// Connected for, seconds.
    pub age_s: f64,
    /// Disconnected and waiting for a resume.
    pub detached: bool,
    /// Frames waiting in its outbound queue.
    pub queue_depth: usize,
    /// Smoothed round-trip time, milliseconds (including the peer's ack delay), once
    /// measured.
    pub rtt_ms: Option<f64>,
    /// Robots: the motion pacer sends every n-th target (1: all of them).
    pub motion_stride: Option<u32>,
    /// Operators: the state pacer sends every n-th robot state (1: all of them).
    pub state_stride: Option<u32>,
    /// Operators: how late their hand frames reach the server, milliseconds, once
    /// streaming (`farhand_protocol::lateness`).
    pub hand_late_ms: Option<f64>,
    /// Operators: their hand frames are too late to be followed (the arm holds).
    pub hand_too_late: bool,
}

/// What `register` hands back.
#[derive(Debug)]
pub struct Registered {
    /// Session id.
    pub session: u64,
    /// The robot still claimed after a resume.
    pub robot: Option<String>,
    /// Which connection of the session this is (pass it to [`Hub::unregister`]).
    pub attach: u64,
}

/// Why an instruction could not be delivered.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RouteError {
    /// No robot with that id is connected.
    #[error("unknown robot {0:?}")]
    UnknownRobot(String),
    /// The sender does not control the robot.
    #[error("not the controller of robot {0:?}")]
    NotController(String),
    /// The robot's queue is full.
    #[error("robot {0:?} is not keeping up (queue full)")]
    Busy(String),
}

/// A robot status name from its flags.
pub fn status_name(f: &farhand_protocol::message::StatusFlags) -> &'static str {
    // (paused before deadman: the operator's pause holds the arm whatever the stream does)
    if f.estop {
        "estop"
    } else if f.paused {
        "paused"
    } else if f.deadman {
        "deadman"
    } else if f.error {
        "error"
    } else if f.collision {
        "collision"
    } else if f.following {
        "following"
    } else if f.moving {
        "moving"
    } else {
        "idle"
    }
}

fn role_name(r: Role) -> &'static str {
    r.name()
}

/// The shared state of the server.
#[derive(Debug)]
pub struct Hub {
    /// Configuration in force.
    pub config: ServerConfig,
    /// The token operators and robots present.
    pub token: String,
    /// Counters.
    pub metrics: Metrics,
    /// Clock origin for frame timestamps.
    pub epoch: Instant,
    next_session: AtomicU64,
    /// Open operator and robot connections (WebSocket and UDP peers).
    pub connections: AtomicUsize,
    /// Open dashboard connections.
    pub dashboard_connections: AtomicUsize,
    /// WebSocket connections per IP address still waiting for an accepted Hello.
    pending_hellos: Mutex<HashMap<std::net::IpAddr, usize>>,
    inner: Mutex<Inner>,
    links: [watch::Sender<LinkParams>; 2],
    dashboards: broadcast::Sender<Arc<str>>,
    recent: Mutex<std::collections::VecDeque<Arc<str>>>,
    shutdown: watch::Sender<bool>,
    games: Mutex<BTreeMap<String, GameSlot>>,
}

/// One connection from an IP address still waiting for an accepted Hello
/// ([`Hub::pending_hello`]).
#[derive(Debug)]
pub struct PendingHello {
    hub: Arc<Hub>,
    ip: std::net::IpAddr,
}

impl Drop for PendingHello {
    fn drop(&mut self) {
        let mut p = self
            .hub
            .pending_hellos
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        if let Some(n) = p.get_mut(&self.ip) {
            *n = n.saturating_sub(1);
            if *n == 0 {
                p.remove(&self.ip);
            }
        }
    }
}

/// Most finished rounds kept per robot.
pub const GAME_ROUNDS_KEPT: usize = 20;

/// The finger-guessing game of one robot, as the API shows it.
#[derive(Debug, Clone, Default, Serialize)]
pub struct GameSlot {
    /// Whether the game mode is on.
    pub on: bool,
    /// The current state (phase, shapes, score), once the controlling operator's hand has
    /// been seen.
    pub view: Option<farhand_gesture::game::GameView>,
    /// The latest finished rounds, oldest first.
    pub rounds: std::collections::VecDeque<farhand_gesture::game::Round>,
}

impl Hub {
    /// A hub for `config` with `token`.
    pub fn new(config: ServerConfig, token: String) -> Arc<Hub> {
        let op = crate::link::preset(&config.link_operator).unwrap_or_default();
        let rb = crate::link::preset(&config.link_robot).unwrap_or_default();
        Arc::new(Hub {
            config,
            token,
            metrics: Metrics::default(),
            epoch: Instant::now(),
            next_session: AtomicU64::new(1),
            connections: AtomicUsize::new(0),
            dashboard_connections: AtomicUsize::new(0),
            pending_hellos: Mutex::new(HashMap::new()),
            inner: Mutex::new(Inner::default()),
            links: [watch::channel(op).0, watch::channel(rb).0],
            dashboards: broadcast::channel(DASHBOARD_EVENTS).0,
            recent: Mutex::new(std::collections::VecDeque::with_capacity(RECENT_EVENTS)),
            shutdown: watch::channel(false).0,
            games: Mutex::new(BTreeMap::new()),
        })
    }

    fn games(&self) -> MutexGuard<'_, BTreeMap<String, GameSlot>> {
        self.games.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Turns the finger-guessing game of `robot` on or off (a fresh score when turned on).
    pub fn set_game(&self, robot: &str, on: bool) -> Result<GameSlot, RouteError> {
        if !self.has_robot(robot) {
            return Err(RouteError::UnknownRobot(robot.to_string()));
        }
        let slot = {
            let mut g = self.games();
            let slot = g.entry(robot.to_string()).or_default();
            if on && !slot.on {
                *slot = GameSlot::default();
            }
            slot.on = on;
            slot.clone()
        };
        self.event(serde_json::json!({"type": "game", "robot": robot, "game": slot}));
        Ok(slot)
    }

    /// Whether the game mode of `robot` is on.
    pub fn game_on(&self, robot: &str) -> bool {
        self.games().get(robot).is_some_and(|s| s.on)
    }

    /// The game of `robot` (off when never started).
    pub fn game(&self, robot: &str) -> GameSlot {
        self.games().get(robot).cloned().unwrap_or_default()
    }

    /// Records the game's state after an update; a finished round is kept and, like every
    /// change of phase, announced to dashboards.
    pub fn game_update(
        &self,
        robot: &str,
        view: farhand_gesture::game::GameView,
        event: Option<&farhand_gesture::game::GameEvent>,
    ) {
        let mut g = self.games();
        let Some(slot) = g.get_mut(robot).filter(|s| s.on) else {
            return;
        };
        let changed = slot.view.as_ref().is_none_or(|v| {
            v.phase != view.phase
                || v.robot_shape != view.robot_shape
                || v.operator_shape != view.operator_shape
        });
        if let Some(farhand_gesture::game::GameEvent::RoundOver(r)) = event {
            if slot.rounds.len() == GAME_ROUNDS_KEPT {
                slot.rounds.pop_front();
            }
            slot.rounds.push_back(*r);
        }
        slot.view = Some(view);
        if changed || event.is_some() {
            let v =
                serde_json::json!({"type": "game", "robot": robot, "game": &*slot, "event": event});
            drop(g);
            // A finished round is kept for later dashboards; phase changes only stream.
            if event.is_some() {
                self.event(v);
            } else {
                self.stream_event(&v);
            }
        }
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panic while holding the lock would be a bug; keep serving with the data as is.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Server time in microseconds since start.
    pub fn now_us(&self) -> u64 {
        u64::try_from(self.epoch.elapsed().as_micros()).unwrap_or(u64::MAX)
    }

    /// Checks a presented token in constant time.
    pub fn token_ok(&self, presented: &str) -> bool {
        crate::seal::ct_eq(presented.as_bytes(), self.token.as_bytes())
    }

    /// Subscribes to a leg's impairment parameters.
    pub fn link_watch(&self, leg: Leg) -> watch::Receiver<LinkParams> {
        self.links[leg.index()].subscribe()
    }

    /// A leg's parameters.
    pub fn link(&self, leg: Leg) -> LinkParams {
        self.links[leg.index()].borrow().clone()
    }

    /// Sets a leg's parameters (applies live to every connection on the leg).
    pub fn set_link(&self, leg: Leg, params: LinkParams) {
        let json = serde_json::json!({
            "type": "link",
            "leg": leg.name(),
            "params": &params,
            "preset": crate::link::preset_name(&params),
        });
        self.links[leg.index()].send_replace(params);
        self.event(json);
    }

    fn recent(&self) -> MutexGuard<'_, std::collections::VecDeque<Arc<str>>> {
        self.recent.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Subscribes to dashboard events (JSON text), with the notable events kept so far
    /// (oldest first): an event is either in that list or comes through the receiver,
    /// never both, never neither.
    pub fn dashboard_events(&self) -> (Vec<Arc<str>>, broadcast::Receiver<Arc<str>>) {
        let recent = self.recent();
        (
            recent.iter().cloned().collect(),
            self.dashboards.subscribe(),
        )
    }

    /// Publishes a notable dashboard event: stamped with the wall-clock time (`at_ms`, Unix
    /// milliseconds) and kept among the last [`RECENT_EVENTS`] for dashboards that connect
    /// later.
    pub fn event(&self, mut v: serde_json::Value) {
        if let Some(o) = v.as_object_mut() {
            let at_ms = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| u64::try_from(d.as_millis()).unwrap_or(u64::MAX));
            o.insert("at_ms".into(), at_ms.into());
        }
        let json: Arc<str> = Arc::from(v.to_string());
        let mut recent = self.recent();
        if recent.len() == RECENT_EVENTS {
            recent.pop_front();
        }
        recent.push_back(json.clone());
        let _ = self.dashboards.send(json);
    }

    /// Publishes a streaming dashboard event (robot state, palm poses, game phases): sent
    /// to the dashboards connected now, not kept.
    pub fn stream_event(&self, v: &serde_json::Value) {
        if self.dashboards.receiver_count() > 0 {
            let _ = self.dashboards.send(Arc::from(v.to_string()));
        }
    }

    /// Counts a WebSocket connection from `ip` that has not yet sent an accepted Hello, or
    /// `None` when `ip` already has [`ServerConfig::max_pending_per_ip`] of them. The count
    /// falls when the guard is dropped (the Hello accepted, or the connection gone).
    pub fn pending_hello(self: &Arc<Self>, ip: std::net::IpAddr) -> Option<PendingHello> {
        let mut p = self
            .pending_hellos
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        let n = p.entry(ip).or_insert(0);
        if *n >= self.config.max_pending_per_ip {
            return None;
        }
        *n += 1;
        Some(PendingHello {
            hub: self.clone(),
            ip,
        })
    }

    /// Subscribes to the shutdown signal.
    pub fn shutdown_watch(&self) -> watch::Receiver<bool> {
        self.shutdown.subscribe()
    }

    /// Tells every session the server is going down: robots are told to pause (hold)
    /// first, then every session is closed with `shutdown`.
    pub fn begin_shutdown(&self) {
        {
            let inner = self.lock();
            for r in inner.robots.values() {
                r.tx.send_urgent(
                    &self.metrics,
                    channel::COMMAND,
                    Message::Instruction(Instruction::simple(Op::Pause)),
                );
            }
        }
        self.shutdown.send_replace(true);
    }

    /// True once shutdown began.
    pub fn shutting_down(&self) -> bool {
        *self.shutdown.borrow()
    }

    /// Registers a session. A robot replaces an earlier connection with the same id; an
    /// operator with `resume` takes back a detached session and its claim.
    pub fn register(
        &self,
        role: Role,
        name: &str,
        resume: Option<u64>,
        transport: &'static str,
        remote: String,
        tx: PeerTx,
    ) -> Result<Registered, (ByeReason, String)> {
        let now = Instant::now();
        let grace = Duration::from_millis(self.config.resume_grace_ms);
        let mut inner = self.lock();
        Self::expire_detached(&mut inner, now, grace);
        if role == Role::Robot {
            if !valid_robot_id(name) {
                return Err((
                    ByeReason::ProtocolError,
                    format!("robot id {name:?} must be 1-64 characters of [A-Za-z0-9_.-]"),
                ));
            }
            let session = self.next_session.fetch_add(1, Relaxed);
            let (controller, watchers) = match inner.robots.remove(name) {
                Some(old) => {
                    old.tx.close(
                        ByeReason::Replaced,
                        "a newer connection of this robot took over",
                    );
                    inner.sessions.remove(&old.session);
                    (old.controller, old.watchers)
                }
                None => (None, HashSet::new()),
            };
            inner.robots.insert(
                name.to_string(),
                RobotEntry {
                    session,
                    tx: tx.clone(),
                    state: None,
                    state_at: None,
                    controller,
                    watchers,
                    refusal: None,
                    refusal_budget: (ROBOT_FEEDBACK_RATE, None),
                },
            );
            inner.sessions.insert(
                session,
                SessionEntry {
                    role,
                    name: name.to_string(),
                    transport,
                    remote,
                    tx: Some(tx),
                    robot: Some(name.to_string()),
                    controller: false,
                    opened: now,
                    detached_at: None,
                    rtt: None,
                    stride: 1,
                    hand_late: None,
                    attach: 0,
                    heard: now,
                },
            );
            drop(inner);
            self.event(serde_json::json!({"type": "session_open", "session": session, "role": "robot", "name": name}));
            return Ok(Registered {
                session,
                robot: Some(name.to_string()),
                attach: 0,
            });
        }
        // A session is resumed when its connection dropped, or when that connection has
        // delivered nothing for RESUME_TAKEOVER_SILENCE (it died without a close: a page
        // that changed networks comes back before the idle timeout would notice).
        if let Some(id) = resume
            && let Some(s) = inner.sessions.get_mut(&id)
            && s.role == role
            && (s.detached_at.is_some() || s.heard.elapsed() >= RESUME_TAKEOVER_SILENCE)
        {
            if let Some(old) = s.tx.take() {
                old.close(ByeReason::Replaced, "session resumed elsewhere");
            }
            s.tx = Some(tx);
            s.detached_at = None;
            s.remote = remote;
            s.attach += 1;
            s.heard = Instant::now();
            let (robot, attach) = (s.robot.clone(), s.attach);
            drop(inner);
            self.event(serde_json::json!({"type": "session_resume", "session": id}));
            return Ok(Registered {
                session: id,
                robot,
                attach,
            });
        }
        let session = self.next_session.fetch_add(1, Relaxed);
        inner.sessions.insert(
            session,
            SessionEntry {
                role,
                name: name.to_string(),
                transport,
                remote,
                tx: Some(tx),
                robot: None,
                controller: false,
                opened: now,
                detached_at: None,
                rtt: None,
                stride: 1,
                hand_late: None,
                attach: 0,
                heard: Instant::now(),
            },
        );
        drop(inner);
        self.event(serde_json::json!({"type": "session_open", "session": session, "role": role_name(role), "name": name}));
        Ok(Registered {
            session,
            robot: None,
            attach: 0,
        })
    }

    fn expire_detached(inner: &mut Inner, now: Instant, grace: Duration) {
        let expired: Vec<u64> = inner
            .sessions
            .iter()
            .filter(|(_, s)| {
                s.detached_at
                    .is_some_and(|t| now.duration_since(t) >= grace)
            })
            .map(|(id, _)| *id)
            .collect();
        for id in expired {
            inner.sessions.remove(&id);
            for r in inner.robots.values_mut() {
                if r.controller == Some(id) {
                    r.controller = None;
                }
                r.watchers.remove(&id);
            }
        }
    }

    /// The connection of `session` ended. Operators stay resumable for the grace period
    /// (their claim is kept; the robot's dead-man holds it meanwhile); robots are removed.
    pub fn unregister(&self, session: u64, attach: u64) {
        let mut inner = self.lock();
        let Some(s) = inner.sessions.get_mut(&session) else {
            return;
        };
        if s.attach != attach {
            // a resume moved the session to a newer connection: that one has it now
            return;
        }
        match s.role {
            Role::Robot => {
                let name = s.name.clone();
                inner.sessions.remove(&session);
                if inner
                    .robots
                    .get(&name)
                    .is_some_and(|r| r.session == session)
                    && let Some(gone) = inner.robots.remove(&name)
                {
                    // Its operators are told: their claim ended with the robot's session
                    // (a page claims again and gets it back when the robot returns).
                    let notice = ClaimResult {
                        robot_id: name.clone(),
                        granted: false,
                        controller: false,
                        reason: "robot disconnected".into(),
                    };
                    for op in gone.controller.iter().chain(gone.watchers.iter()) {
                        if let Some(tx) = inner.sessions.get(op).and_then(|e| e.tx.as_ref()) {
                            tx.send_urgent(
                                &self.metrics,
                                channel::CONTROL,
                                Message::ClaimResult(notice.clone()),
                            );
                        }
                    }
                }
            }
            Role::Operator if !self.shutting_down() => {
                s.tx = None;
                s.detached_at = Some(Instant::now());
            }
            _ => {
                inner.sessions.remove(&session);
                for r in inner.robots.values_mut() {
                    if r.controller == Some(session) {
                        r.controller = None;
                    }
                    r.watchers.remove(&session);
                }
            }
        }
        drop(inner);
        self.event(serde_json::json!({"type": "session_close", "session": session}));
    }

    /// An operator claims (or watches) a robot.
    pub fn claim(&self, session: u64, robot_id: &str, watch: bool) -> ClaimResult {
        let now = Instant::now();
        let grace = Duration::from_millis(self.config.resume_grace_ms);
        let mut inner = self.lock();
        Self::expire_detached(&mut inner, now, grace);
        let deny = |reason: String| ClaimResult {
            robot_id: robot_id.to_string(),
            granted: false,
            controller: false,
            reason,
        };
        let Some(robot) = inner.robots.get_mut(robot_id) else {
            return deny(format!("unknown robot {robot_id:?}"));
        };
        let (granted, controller, reason) = if watch {
            robot.watchers.insert(session);
            if robot.controller == Some(session) {
                robot.controller = None;
            }
            (true, false, "watching".to_string())
        } else {
            match robot.controller {
                None => {
                    robot.controller = Some(session);
                    robot.watchers.remove(&session);
                    (true, true, "controller".to_string())
                }
                Some(c) if c == session => (true, true, "controller".to_string()),
                Some(c) => {
                    robot.watchers.insert(session);
                    (
                        false,
                        false,
                        format!("robot {robot_id:?} is controlled by session {c}; watching"),
                    )
                }
            }
        };
        let previous = inner
            .sessions
            .get(&session)
            .and_then(|s| s.robot.clone())
            .filter(|r| r != robot_id);
        if let Some(prev) = previous
            && let Some(r) = inner.robots.get_mut(&prev)
        {
            if r.controller == Some(session) {
                r.controller = None;
            }
            r.watchers.remove(&session);
        }
        if let Some(s) = inner.sessions.get_mut(&session) {
            s.robot = Some(robot_id.to_string());
            s.controller = controller;
        }
        drop(inner);
        self.event(serde_json::json!({"type": "claim", "session": session, "robot": robot_id, "controller": controller, "granted": granted}));
        ClaimResult {
            robot_id: robot_id.to_string(),
            granted,
            controller,
            reason,
        }
    }

    /// The robot `session` controls, if any.
    pub fn controlled_robot(&self, session: u64) -> Option<String> {
        let inner = self.lock();
        let s = inner.sessions.get(&session)?;
        let r = s.robot.as_ref()?;
        (inner.robots.get(r)?.controller == Some(session)).then(|| r.clone())
    }

    /// A robot reported its state: store it and fan it out.
    pub fn robot_state(&self, session: u64, state: RobotState) {
        let mut inner = self.lock();
        let Some(name) = inner.sessions.get(&session).map(|s| s.name.clone()) else {
            return;
        };
        let Some(robot) = inner.robots.get_mut(&name) else {
            return;
        };
        if robot.session != session {
            return;
        }
        let was = robot.state.as_ref().map(|s| status_name(&s.flags));
        let status = status_name(&state.flags);
        if !state.flags.error {
            // (a later error the robot gives no reason for must not show this one)
            robot.refusal = None;
        }
        robot.state = Some(state.clone());
        robot.state_at = Some(Instant::now());
        let controller = robot.controller;
        let audience = robot.audience();
        fan_out(
            &inner.sessions,
            &audience,
            &self.metrics,
            channel::STATE,
            &Message::RobotState(state.clone()),
        );
        drop(inner);
        if was != Some(status) {
            self.event(serde_json::json!({"type": "robot_status", "robot": &name, "from": was, "to": status}));
        }
        if self.dashboards.receiver_count() > 0 {
            let mut v = serde_json::to_value(&state).unwrap_or_default();
            if let Some(o) = v.as_object_mut() {
                o.insert("type".into(), "robot_state".into());
                o.insert("robot".into(), name.into());
                o.insert("status".into(), status.into());
                // the robot's session (a dashboard drops the row when it closes) and who
                // controls it now
                o.insert("session".into(), session.into());
                o.insert("controller".into(), controller.into());
            }
            self.stream_event(&v);
        }
    }

    /// A robot said why it refused an instruction or stopped: kept for the API while its
    /// state says `error`, passed on to its controller and watchers (a feedback message on
    /// their command channel, as the operator's own) and to dashboards.
    pub fn robot_feedback(&self, session: u64, mut f: Feedback) {
        let mut inner = self.lock();
        let Some(name) = inner.sessions.get(&session).map(|s| s.name.clone()) else {
            return;
        };
        let Some(robot) = inner.robots.get_mut(&name) else {
            return;
        };
        if robot.session != session || f.understood {
            return;
        }
        // the robot's word, as its own: it hears nothing and binds no gesture
        f.reason = truncate_chars(&f.reason, MAX_ROBOT_REASON);
        f.heard.clear();
        f.gesture = None;
        f.confidence = 1.0;
        robot.refusal = Some(f.reason.clone());
        let now = Instant::now();
        let (left, at) = robot.refusal_budget;
        let refill = at.map_or(0.0, |t| {
            now.duration_since(t).as_secs_f64() * ROBOT_FEEDBACK_RATE
        });
        let left = (left + refill).min(ROBOT_FEEDBACK_RATE);
        if left < 1.0 {
            robot.refusal_budget = (left, Some(now));
            return;
        }
        robot.refusal_budget = (left - 1.0, Some(now));
        let audience = robot.audience();
        fan_out(
            &inner.sessions,
            &audience,
            &self.metrics,
            channel::COMMAND,
            &Message::Feedback(f.clone()),
        );
        drop(inner);
        self.event(serde_json::json!({"type": "robot_refused", "robot": name, "reason": f.reason, "instruction": f.instruction}));
    }

    /// The connection of robot session `session` dropped `instruction` (and perhaps more),
    /// given before a stop or a pause that went out first: its controller is told, once a
    /// stop, since it was told the instruction was sent.
    pub fn stale_dropped(&self, session: u64, instruction: &Instruction) {
        let inner = self.lock();
        let Some(name) = inner.sessions.get(&session).map(|s| s.name.clone()) else {
            return;
        };
        let Some(robot) = inner.robots.get(&name).filter(|r| r.session == session) else {
            return;
        };
        let Some(tx) = robot
            .controller
            .and_then(|c| inner.sessions.get(&c))
            .and_then(|s| s.tx.as_ref())
        else {
            return;
        };
        let what = crate::pipeline::describe(instruction);
        tx.send(
            &self.metrics,
            channel::COMMAND,
            Message::Feedback(Feedback {
                time_us: self.now_us(),
                heard: String::new(),
                gesture: None,
                understood: false,
                instruction: Some(instruction.clone()),
                reason: format!(
                    "not sent to the robot: {what}, and what waited with it, was given before the stop or pause that went first"
                ),
                confidence: 1.0,
            }),
            None,
        );
    }

    /// Sends a motion target from `session` to the robot it controls, when that robot
    /// is following. Returns whether it was sent.
    pub fn send_motion(&self, session: u64, target: MotionTarget, ingress: Instant) -> bool {
        let inner = self.lock();
        let Some(robot_id) = inner.sessions.get(&session).and_then(|s| s.robot.as_ref()) else {
            return false;
        };
        let Some(robot) = inner.robots.get(robot_id) else {
            return false;
        };
        let following = robot.state.as_ref().is_some_and(|s| s.flags.following);
        if robot.controller != Some(session) || !following {
            return false;
        }
        let ok = robot.tx.send(
            &self.metrics,
            channel::MOTION,
            Message::MotionTarget(target),
            Some(ingress),
        );
        if ok {
            self.metrics.motion_targets.fetch_add(1, Relaxed);
        }
        ok
    }

    /// Sends an instruction to a robot. `from` is the operator session (it must be the
    /// controller, except for `stop` and `pause` which anyone connected may send); `None`
    /// is the API. `stop` and `pause` use the urgent lane (ahead of what waits; what waits of
    /// the instructions is dropped, [`PeerRx::stale`]); `resume` goes in turn, so it never
    /// overtakes an instruction given before it.
    pub fn send_instruction(
        &self,
        robot_id: &str,
        instr: Instruction,
        from: Option<u64>,
    ) -> Result<(), RouteError> {
        let inner = self.lock();
        let robot = inner
            .robots
            .get(robot_id)
            .ok_or_else(|| RouteError::UnknownRobot(robot_id.to_string()))?;
        let safety = matches!(instr.op, Op::Stop | Op::Pause);
        if let Some(s) = from
            && robot.controller != Some(s)
            && !safety
        {
            return Err(RouteError::NotController(robot_id.to_string()));
        }
        let urgent = matches!(instr.op, Op::Stop | Op::Pause);
        let msg = Message::Instruction(instr.clone());
        let ok = if urgent {
            robot.tx.send_urgent(&self.metrics, channel::COMMAND, msg)
        } else {
            robot.tx.send(&self.metrics, channel::COMMAND, msg, None)
        };
        drop(inner);
        if !ok {
            return Err(RouteError::Busy(robot_id.to_string()));
        }
        self.metrics.instructions.fetch_add(1, Relaxed);
        self.event(serde_json::json!({"type": "instruction", "robot": robot_id, "from": from, "instruction": instr}));
        Ok(())
    }

    /// The outbound queues of a connected session.
    pub fn session_tx(&self, session: u64) -> Option<PeerTx> {
        self.lock().sessions.get(&session)?.tx.clone()
    }

    /// The robot a session claimed or watches.
    pub fn session_robot(&self, session: u64) -> Option<String> {
        self.lock().sessions.get(&session)?.robot.clone()
    }

    /// Records a connection's round-trip time.
    /// Records when a session's connection last delivered new data.
    pub fn set_heard(&self, session: u64, at: Instant) {
        if let Some(s) = self.lock().sessions.get_mut(&session) {
            s.heard = at;
        }
    }

    /// Records a session's smoothed round-trip time.
    pub fn set_rtt(&self, session: u64, rtt: Duration) {
        if let Some(s) = self.lock().sessions.get_mut(&session) {
            s.rtt = Some(rtt);
        }
    }

    /// Records how late an operator's hand frames arrive ([`SessionView::hand_late_ms`]).
    pub fn set_hand_lateness(&self, session: u64, late: Duration, too_late: bool) {
        if let Some(s) = self.lock().sessions.get_mut(&session) {
            s.hand_late = Some((late, too_late));
        }
    }

    /// Records a connection's pacing (see [`SessionView::motion_stride`] and
    /// [`SessionView::state_stride`]).
    pub fn set_stride(&self, session: u64, stride: u32) {
        if let Some(s) = self.lock().sessions.get_mut(&session) {
            s.stride = stride;
        }
    }

    /// Whether a robot with this id is connected.
    pub fn has_robot(&self, id: &str) -> bool {
        self.lock().robots.contains_key(id)
    }

    /// The robots.
    pub fn robots(&self) -> Vec<RobotView> {
        let inner = self.lock();
        let now = Instant::now();
        inner
            .robots
            .iter()
            .map(|(id, r)| {
                let st = r.state.as_ref();
                RobotView {
                    id: id.clone(),
                    status: st.map_or("connecting", |s| status_name(&s.flags)),
                    joints: st.map(|s| s.joints.clone()).unwrap_or_default(),
                    ee_mm: st.map_or([0.0; 3], |s| s.ee.position.map(|v| v * 1000.0)),
                    ee_quat: st.map_or([0.0, 0.0, 0.0, 1.0], |s| s.ee.orientation),
                    gripper: st.map_or(0.0, |s| s.gripper),
                    flags: st.map(|s| s.flags).unwrap_or_default(),
                    session: r.session,
                    controller: r.controller,
                    watchers: r.watchers.iter().copied().collect(),
                    state_age_ms: r.state_at.map(|t| {
                        u64::try_from(now.duration_since(t).as_millis()).unwrap_or(u64::MAX)
                    }),
                    error_reason: r
                        .refusal
                        .clone()
                        .filter(|_| st.is_some_and(|s| s.flags.error)),
                }
            })
            .collect()
    }

    /// The latest state of a robot.
    pub fn robot_latest(&self, id: &str) -> Option<RobotState> {
        self.lock().robots.get(id)?.state.clone()
    }

    /// The sessions.
    pub fn sessions(&self) -> Vec<SessionView> {
        let inner = self.lock();
        let now = Instant::now();
        inner
            .sessions
            .iter()
            .map(|(id, s)| SessionView {
                id: *id,
                role: role_name(s.role),
                name: s.name.clone(),
                transport: s.transport,
                remote: s.remote.clone(),
                robot: s.robot.clone(),
                controller: s.robot.as_ref().is_some_and(|r| {
                    inner
                        .robots
                        .get(r)
                        .is_some_and(|e| e.controller == Some(*id))
                }) || (s.controller && s.detached_at.is_some()),
                age_s: now.duration_since(s.opened).as_secs_f64(),
                detached: s.detached_at.is_some(),
                queue_depth: s.tx.as_ref().map_or(0, PeerTx::depth),
                rtt_ms: s.rtt.map(|r| r.as_secs_f64() * 1e3),
                motion_stride: (s.role == Role::Robot).then_some(s.stride),
                state_stride: (s.role == Role::Operator).then_some(s.stride),
                hand_late_ms: s.hand_late.map(|(l, _)| l.as_secs_f64() * 1e3),
                hand_too_late: s.hand_late.is_some_and(|(_, t)| t),
            })
            .collect()
    }

    /// Gauges for `/metrics`.
    pub fn gauges(&self) -> Vec<ConnGauge> {
        let inner = self.lock();
        inner
            .sessions
            .iter()
            .filter(|(_, s)| s.detached_at.is_none())
            .map(|(id, s)| ConnGauge {
                session: *id,
                role: role_name(s.role),
                name: s.name.clone(),
                queue_depth: s.tx.as_ref().map_or(0, PeerTx::depth),
                rtt: s.rtt,
            })
            .collect()
    }

    /// Registers a dashboard session (read-only, JSON).
    pub fn register_dashboard(&self, remote: String) -> u64 {
        let session = self.next_session.fetch_add(1, Relaxed);
        self.lock().sessions.insert(
            session,
            SessionEntry {
                role: Role::Dashboard,
                name: "dashboard".into(),
                transport: "websocket",
                remote,
                tx: None,
                robot: None,
                controller: false,
                opened: Instant::now(),
                detached_at: None,
                rtt: None,
                stride: 1,
                hand_late: None,
                attach: 0,
                heard: Instant::now(),
            },
        );
        session
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use farhand_protocol::message::{Direction, NamedDir, Unit};

    fn instr(op: Op) -> Message {
        Message::Instruction(Instruction::simple(op))
    }

    #[test]
    fn a_stop_makes_the_instructions_waiting_before_it_stale() {
        let m = Metrics::default();
        let (tx, mut rx) = peer_queues();
        let mv = Message::Instruction(Instruction::move_by(
            Direction::Named(NamedDir::Left),
            5.0,
            Unit::Cm,
        ));
        // a backlog: a move waits on the normal lane when the stop goes out ahead of it,
        // and the resume is given after the stop
        assert!(tx.send(&m, channel::COMMAND, mv, None));
        assert!(tx.send(&m, channel::STATE, Message::Heartbeat, None));
        assert!(tx.send_urgent(&m, channel::COMMAND, instr(Op::Stop)));
        assert!(tx.send(&m, channel::COMMAND, instr(Op::Resume), None));
        let stop = rx.urgent.try_recv().unwrap();
        assert!(!rx.stale(&stop));
        let mut order = Vec::new();
        while let Ok(o) = rx.normal.try_recv() {
            let resume = matches!(&o, Outgoing::Msg { message: Message::Instruction(i), .. } if i.op == Op::Resume);
            order.push((resume, rx.stale(&o)));
        }
        // the move is dropped (it ran after the stop and the resume before), other messages
        // and the resume given after the stop go
        assert_eq!(order, vec![(false, true), (false, false), (true, false)]);
        // a pause too; a resume on the urgent lane would not count
        assert!(tx.send(&m, channel::COMMAND, instr(Op::Home), None));
        assert!(tx.send_urgent(&m, channel::COMMAND, instr(Op::Pause)));
        let home = rx.normal.try_recv().unwrap();
        assert!(rx.stale(&home));
        assert!(tx.send_urgent(&m, channel::COMMAND, instr(Op::Resume)));
        assert!(tx.send(&m, channel::COMMAND, instr(Op::Home), None));
        let home = rx.normal.try_recv().unwrap();
        assert!(!rx.stale(&home));
    }
}
