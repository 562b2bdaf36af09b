//! One connection = one task: the only place a peer's protocol session meets a socket and
//! a timer.
//!
//! ```text
//!   socket --recv--> rate limit --> impairment (in) --> Session::handle_input
//!                                     --> events (Message / Fitted) --> handle (by role) --> hub
//!   hub --urgent/normal queues--> Session::send --> poll_transmit --> impairment (out) --> socket
//!   timers: hello deadline, idle deadline, 1 Hz link stats, the session's poll_timeout
//!           (retransmissions, acks, hold deadlines), impairment release times
//! ```
//!
//! The task is generic over a [`PeerIo`] (WebSocket or UDP), so both transports share the
//! handshake, the limits and the routing. Every connection runs one
//! [`farhand_protocol::session::Session`] ([`SessionConfig::live`](farhand_protocol::session::SessionConfig::live)):
//! control and command messages are retransmitted until acknowledged and delivered exactly
//! once, in order; hand frames and motion targets are gap-fitted (Rule 1) and carry
//! redundant copies; state is latest-wins. The peer's first frame must be its `Hello`, as
//! frame 0 of the control channel. A frame that fails validation is counted and dropped
//! on UDP (line noise) and on a leg whose simulated impairment corrupts frames; on a clean
//! WebSocket (TCP does not corrupt) it closes the peer with a protocol `Bye`.

use std::sync::Arc;
use std::sync::atomic::AtomicUsize;
use std::sync::atomic::Ordering::Relaxed;
use std::time::Duration;

use farhand_protocol::lateness::Lateness;
use farhand_protocol::message::{
    ByeReason, Feedback, GestureText, Instruction, Op, Role, SpeechText, Welcome,
};
use farhand_protocol::pacer::Pacer;
use farhand_protocol::session::{Event, FitConfig, ReliableConfig, SendError};
use farhand_protocol::{Frame, FrameError, Message, VERSION, channel, frame::MAX_FRAME};
use tokio::time::{Instant, sleep_until};

/// Longest one write to a peer may wait (for a WebSocket peer that does not read, its
/// socket's buffer full); the connection is then closed.
pub const PEER_SEND_TIMEOUT: Duration = Duration::from_secs(5);

/// Room kept free in each reliable channel's buffer for the server's own messages (link
/// stats, claims, feedback, a bye): the hub's queue is not drained into the session beyond it.
const RELIABLE_HEADROOM: usize = 64;

/// Most instructions a robot's session holds unacknowledged: the hub's queue for the robot is
/// not drained further until the robot acknowledges them. A stop or a pause (the urgent lane)
/// goes into the session at once, so it waits behind at most these on the in-order command
/// channel, not behind a backlog (200 instructions in the session held a stop 14 s on a
/// 45 kb/s link with 1-2 s of delay); what waits in the hub's queue behind it is dropped
/// ([`crate::hub::PeerRx::stale`]).
pub const ROBOT_INSTRUCTIONS_IN_FLIGHT: usize = 8;

/// Longest wait, after the bye to a well-behaved peer, for the peer to acknowledge what is
/// still unacknowledged (a robot's last pause among it) and for frames the simulated link
/// still holds.
const LINGER: Duration = Duration::from_secs(1);

use crate::hub::{Hub, Outgoing, PeerRx, peer_queues};
use crate::link::{Impairment, Leg};
use crate::perceive::{Perceived, Understood};
use crate::pipeline::{IntentStage, OperatorPipeline, describe};
use crate::wire::{Wire, earliest, sleep_until_opt};

/// What a transport hands the connection task.
#[derive(Debug)]
pub enum Inbound {
    /// One binary message / datagram.
    Binary(Vec<u8>),
    /// A text message (not a frame), with its length.
    Text(usize),
    /// A message larger than the transport's limit, with its length if known.
    Oversized(usize),
    /// A transport-level control message (a WebSocket ping or pong): no frame, but it
    /// counts against the peer's frame rate like one.
    Control,
    /// The peer closed or the transport failed.
    Closed,
}

/// A transport under a connection task.
pub trait PeerIo: Send {
    /// The next message.
    fn recv(&mut self) -> impl Future<Output = Inbound> + Send;
    /// Sends one frame; `Err` when the transport is gone.
    fn send(&mut self, bytes: Vec<u8>) -> impl Future<Output = Result<(), ()>> + Send;
    /// Closes the transport (after a bye).
    fn close(&mut self) -> impl Future<Output = ()> + Send;
    /// `websocket`, or `udp (authenticated)` / `udp (encrypted)` (its seal): shown to
    /// dashboards.
    fn transport(&self) -> &'static str;
    /// A datagram transport (UDP): lossy, and a peer's address is its only identity.
    fn is_datagram(&self) -> bool {
        false
    }
}

/// How the upgrade request was authenticated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preauth {
    /// A valid token came with the upgrade (the Hello token may then be empty).
    Token,
    /// None came; the Hello must carry it.
    None,
}

/// A place in one of the connection pools; gives it back when dropped.
#[derive(Debug)]
pub struct ConnSlot {
    hub: Arc<Hub>,
    dashboard: bool,
}

impl ConnSlot {
    /// Takes an operator or robot place, or `None` when all
    /// [`crate::config::ServerConfig::max_connections`] are taken.
    pub fn acquire(hub: &Arc<Hub>) -> Option<ConnSlot> {
        Self::take(hub, false)
    }

    /// Takes a dashboard place (a pool of its own, so open read-only pages never take a
    /// session's), or `None` when all `max_dashboards` are taken.
    pub fn acquire_dashboard(hub: &Arc<Hub>) -> Option<ConnSlot> {
        Self::take(hub, true)
    }

    fn take(hub: &Arc<Hub>, dashboard: bool) -> Option<ConnSlot> {
        let (count, max) = Self::pool(hub, dashboard);
        if count.fetch_add(1, Relaxed) >= max {
            count.fetch_sub(1, Relaxed);
            return None;
        }
        Some(ConnSlot {
            hub: hub.clone(),
            dashboard,
        })
    }

    fn pool(hub: &Hub, dashboard: bool) -> (&AtomicUsize, usize) {
        if dashboard {
            (&hub.dashboard_connections, hub.config.max_dashboards)
        } else {
            (&hub.connections, hub.config.max_connections)
        }
    }
}

impl Drop for ConnSlot {
    fn drop(&mut self) {
        Self::pool(&self.hub, self.dashboard)
            .0
            .fetch_sub(1, Relaxed);
    }
}

/// A token bucket over frames.
#[derive(Debug)]
pub(crate) struct RateLimit {
    tokens: f64,
    rate: f64,
    burst: f64,
    at: Instant,
}

impl RateLimit {
    pub(crate) fn new(rate: f64, burst: f64, now: Instant) -> Self {
        RateLimit {
            tokens: burst,
            rate,
            burst,
            at: now,
        }
    }

    pub(crate) fn take(&mut self, now: Instant) -> bool {
        let dt = now.duration_since(self.at).as_secs_f64();
        self.at = now;
        self.tokens = (self.tokens + dt * self.rate).min(self.burst);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// Sends a bye as a plain frame and closes: for peers refused before a session exists.
pub async fn bye<I: PeerIo>(hub: &Hub, io: &mut I, reason: ByeReason, text: &str) {
    hub.metrics.bye(reason);
    let text = farhand_protocol::truncate_utf8(text, farhand_protocol::message::MAX_BYE_TEXT);
    let bytes = Frame::new(
        channel::CONTROL,
        0,
        Message::Bye {
            reason,
            text: text.to_string(),
        },
    )
    .to_bytes();
    hub.metrics.frame_out(channel::CONTROL, bytes.len());
    let _ = io.send(bytes).await;
    io.close().await;
}

fn bye_for(e: &FrameError) -> ByeReason {
    match e {
        FrameError::UnsupportedVersion { .. } => ByeReason::BadVersion,
        _ => ByeReason::ProtocolError,
    }
}

/// Waits for the Hello. `Ok(hello)` or the bye to send.
async fn handshake<I: PeerIo>(
    hub: &Hub,
    io: &mut I,
    endpoint: Role,
    preauth: Preauth,
) -> Result<(farhand_protocol::message::Hello, Vec<u8>), (ByeReason, String)> {
    let deadline = Instant::now() + Duration::from_millis(hub.config.hello_timeout_ms);
    let inbound = tokio::select! {
        m = io.recv() => m,
        _ = sleep_until(deadline) => return Err((ByeReason::Timeout, "no hello in time".into())),
    };
    let bytes = match inbound {
        Inbound::Binary(b) => b,
        Inbound::Text(_) => {
            hub.metrics.frame_error("text_message");
            return Err((
                ByeReason::ProtocolError,
                "text message: send binary protocol frames".into(),
            ));
        }
        Inbound::Oversized(n) => {
            hub.metrics.frame_error("oversized");
            return Err((
                ByeReason::ProtocolError,
                format!("message of {n} bytes exceeds the frame limit of {MAX_FRAME}"),
            ));
        }
        Inbound::Closed => return Err((ByeReason::Normal, String::new())),
        // (nothing before the hello: a peer pinging before it says who it is is refused)
        Inbound::Control => {
            hub.metrics.frame_error("unsolicited");
            return Err((
                ByeReason::ProtocolError,
                "a ping before the hello: send the hello first".into(),
            ));
        }
    };
    hub.metrics
        .frame_in(bytes.get(4).copied().unwrap_or(255), bytes.len());
    if bytes.len() > MAX_FRAME {
        hub.metrics.frame_error("oversized");
        return Err((
            ByeReason::ProtocolError,
            format!("frame of {} bytes exceeds {MAX_FRAME}", bytes.len()),
        ));
    }
    let frame = Frame::decode(&bytes).map_err(|e| {
        hub.metrics.frame_error(e.name());
        (bye_for(&e), format!("bad first frame ({}): {e}", e.name()))
    })?;
    let Message::Hello(hello) = frame.message else {
        return Err((
            ByeReason::ProtocolError,
            format!("expected hello, got {:?}", frame.message.kind()),
        ));
    };
    if frame.channel != channel::CONTROL || frame.seq != 0 {
        return Err((
            ByeReason::ProtocolError,
            format!(
                "the hello must be frame 0 of the control channel (got channel {} seq {})",
                frame.channel, frame.seq
            ),
        ));
    }
    if hello.version < VERSION {
        return Err((
            ByeReason::BadVersion,
            format!("hello version {}, server speaks {VERSION}", hello.version),
        ));
    }
    if hello.role != endpoint {
        return Err((
            ByeReason::ProtocolError,
            format!("role {} on the {} endpoint", hello.role, endpoint),
        ));
    }
    let token_ok = match preauth {
        Preauth::Token => hello.token.is_empty() || hub.token_ok(&hello.token),
        Preauth::None => hub.token_ok(&hello.token),
    };
    if !token_ok {
        return Err((ByeReason::BadToken, "missing or wrong token".into()));
    }
    Ok((hello, bytes))
}

/// Per-direction impairment plus the leg's live parameters.
struct Legs {
    leg: Leg,
    watch: tokio::sync::watch::Receiver<crate::link::LinkParams>,
    inbound: Impairment,
    outbound: Impairment,
    reported: crate::link::ImpairCounts,
}

impl Legs {
    fn new(hub: &Hub, leg: Leg, seed: u64) -> Self {
        let watch = hub.link_watch(leg);
        let p = watch.borrow().clone();
        Legs {
            leg,
            watch,
            inbound: Impairment::new(
                p.clone(),
                seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 1,
                hub.epoch,
            ),
            outbound: Impairment::new(p, seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 2, hub.epoch),
            reported: Default::default(),
        }
    }

    /// Picks up changed parameters; `true` when they changed.
    fn refresh(&mut self) -> bool {
        if self.watch.has_changed().unwrap_or(false) {
            let p = self.watch.borrow_and_update().clone();
            self.inbound.set_params(p.clone());
            self.outbound.set_params(p);
            return true;
        }
        false
    }

    fn next_due(&self) -> Option<Instant> {
        earliest(self.inbound.next_due(), self.outbound.next_due())
    }

    fn report(&mut self, hub: &Hub) {
        let a = self.inbound.counts();
        let b = self.outbound.counts();
        let now = crate::link::ImpairCounts {
            dropped: a.dropped + b.dropped,
            corrupted: a.corrupted + b.corrupted,
            duplicated: a.duplicated + b.duplicated,
        };
        hub.metrics.link(
            self.leg.index(),
            now.dropped - self.reported.dropped,
            now.corrupted - self.reported.corrupted,
            now.duplicated - self.reported.duplicated,
        );
        self.reported = now;
    }
}

/// Role-specific state of a session.
struct OperatorState {
    pipeline: Box<dyn OperatorPipeline>,
    intent: Box<dyn IntentStage>,
    last_gesture: Option<GestureText>,
    hand_count: u64,
    /// The finger-guessing game while the controlled robot's game mode is on.
    game: Option<(String, farhand_gesture::game::Game)>,
    /// How late the hand frames arrive, from their capture times.
    lateness: Lateness,
    /// Hand frames are arriving too late to be followed.
    too_late: bool,
    /// When the operator was last told about it.
    late_told: Option<Instant>,
}

/// How often an operator whose hand frames stay too late is told again.
pub const LATE_FEEDBACK_EVERY: Duration = Duration::from_secs(3);

/// Counters for the peer's link statistics.
#[derive(Default)]
struct Tally {
    bytes: u64,
}

/// Most robot states skipped between two sent to an operator, plus one: at 30 Hz, at least
/// about 4 states a second still reach an operator behind the narrowest downlink.
pub const STATE_MAX_STRIDE: u32 = 8;

/// Queueing delay of robot states to an operator before the server thins them
/// (microseconds). Larger than the motion pacer's because the RTT an operator's session
/// measures includes the page's own lateness in answering, which is no queue in the path and
/// which thinning cannot shorten: the emulated headset page of the browser tests answers
/// 150-160 ms late on this 2-core machine while it renders, and up to 0.8 s with the machine
/// loaded. The page reports that lateness (`LinkStats::host_delay_ms`, the largest over 3 s)
/// and the pacer takes it off the RTT; the budget covers what that estimate misses. A person
/// watching the arm notices a quarter of a second; seconds (a narrow downlink unpaced) are
/// what this stops.
pub const STATE_QUEUE_BUDGET_US: u64 = 250_000;

/// The stream the server thins when a connection's path queues it: motion targets to a
/// robot (which interpolates between the targets it gets), robot states to an operator
/// (latest wins: a state that waits behind older ones only shows the arm late). Measured
/// without it through a 12 kb/s downlink that queues in TCP's buffers
/// (`tests/tests/narrow_downlink.rs`): the operator saw the arm arrive 4.8 s, then 8.0 s, after the
/// server did. Other streams are never thinned: reliable messages are few, and link stats
/// go once a second.
fn paced_channel(role: Role) -> Option<u8> {
    match role {
        Role::Robot => Some(channel::MOTION),
        Role::Operator => Some(channel::STATE),
        _ => None,
    }
}

enum Flow {
    Continue,
    Bye(ByeReason, String),
}

/// The session of one connection with everything between it and the socket.
struct Conn {
    session: u64,
    role: Role,
    lossy: bool,
    wire: Wire,
    legs: Legs,
    tally: Tally,
    /// Sequence the session gives the next motion target, and the arrival times of the
    /// operator input behind the targets not yet written (relay latency).
    motion_seq: u32,
    motion_ingress: std::collections::VecDeque<(u32, Instant)>,
    reported: farhand_protocol::session::Stats,
    /// Which samples of the connection's paced stream ([`paced_channel`]: motion targets
    /// to a robot, robot states to an operator) go out when its path queues them
    /// ([`farhand_protocol::pacer::Pacer`]).
    pacer: Pacer,
    /// `pacer.skipped()` already added to the metrics.
    paced_reported: u64,
    /// How late the peer says it handles what it receives
    /// ([`farhand_protocol::message::LinkStats::host_delay_ms`]; a busy browser page),
    /// microseconds: the pacer takes it off the RTT, as no queue in the path explains it.
    peer_host_delay_us: u64,
    /// When the peer was first seen to have acknowledged every control message, the
    /// welcome among them (see [`restarted_peer`]).
    welcome_acked_at: Option<Instant>,
    /// The frame given to the session last had its bits flipped by the simulated inbound
    /// leg: a frame error it causes is that leg's noise, counted and dropped, not the
    /// peer's (whatever field the flips hit: magic, version, length or CRC).
    flipped_input: bool,
}

impl Conn {
    /// Applies changed link parameters: a robot leg slower than 200 kb/s gets larger
    /// motion batches (the receiver needs no change).
    fn refresh(&mut self) {
        if self.legs.refresh() && self.role == Role::Robot {
            let p = self.legs.watch.borrow().clone();
            let c = FitConfig::live_motion(&p);
            if let Err(e) = self.wire.session_mut().set_batching(
                channel::MOTION,
                c.batch,
                c.max_batch_delay_us,
                c.redundancy,
            ) {
                tracing::warn!(error = %e, "motion batching unchanged");
            }
        }
    }

    /// Queues a message for the peer.
    fn queue(
        &mut self,
        channel: u8,
        message: Message,
        ingress: Option<Instant>,
    ) -> Result<(), (ByeReason, String)> {
        if Some(channel) == paced_channel(self.role) {
            let before = self.pacer.stride();
            let rtt = self
                .wire
                .session()
                .srtt_us()
                .map(|r| r.saturating_sub(self.peer_host_delay_us));
            let send = self.pacer.admit(self.wire.now().0, rtt);
            let stride = self.pacer.stride();
            if stride != before {
                let srtt_ms = self.wire.session().srtt_us().unwrap_or(0) / 1000;
                tracing::info!(
                    session = self.session,
                    stride,
                    srtt_ms,
                    "{} to the {} paced {}",
                    channel::name(channel),
                    self.role.name(),
                    if stride > before { "down" } else { "up" }
                );
            }
            if !send {
                return Ok(());
            }
        }
        match self.wire.send(channel, message) {
            Ok(()) => {
                if channel == channel::MOTION {
                    if let Some(t) = ingress {
                        self.motion_ingress.push_back((self.motion_seq, t));
                        while self.motion_ingress.len() > 512 {
                            self.motion_ingress.pop_front();
                        }
                    }
                    self.motion_seq = self.motion_seq.wrapping_add(1);
                }
                Ok(())
            }
            Err(e @ SendError::Backpressure { .. }) => Err((
                ByeReason::Timeout,
                format!("the peer does not acknowledge reliable data: {e}"),
            )),
            Err(e) => {
                tracing::warn!(session = self.session, error = %e, "message not sent");
                Ok(())
            }
        }
    }

    /// Whether the reliable channels can take the hub's next messages. While one is within
    /// [`RELIABLE_HEADROOM`] of its buffer (a peer acknowledging more slowly than instructions
    /// come), the hub's queue for this peer is left to fill instead, so that new instructions
    /// are refused at once (503, the robot is not keeping up) rather than accepted and then
    /// lost with a session closed for a full buffer. A robot's session holds at most
    /// [`ROBOT_INSTRUCTIONS_IN_FLIGHT`] instructions unacknowledged.
    fn reliable_room(&self) -> bool {
        // (every live session's reliable channels have the default buffer: SessionConfig::live)
        let max = ReliableConfig::default().max_buffered;
        let room = [channel::CONTROL, channel::COMMAND]
            .iter()
            .all(|&c| self.wire.session().buffered(c) + RELIABLE_HEADROOM < max);
        room && (self.role != Role::Robot
            || self.wire.session().buffered(channel::COMMAND) < ROBOT_INSTRUCTIONS_IN_FLIGHT)
    }

    /// Takes one message from the hub's queues: a close, or a message to queue.
    fn outgoing(&mut self, o: Outgoing) -> Result<(), (ByeReason, String)> {
        match o {
            Outgoing::Close { reason, text } => Err((reason, text)),
            Outgoing::Msg {
                channel,
                message,
                ingress,
                ..
            } => self.queue(channel, message, ingress),
        }
    }

    /// Writes what the session and the simulated link have ready. `Err` when the
    /// transport is gone.
    async fn pump<I: PeerIo>(&mut self, hub: &Hub, io: &mut I) -> Result<(), ()> {
        self.refresh();
        let now = Instant::now();
        for b in self.wire.transmit() {
            if let Some(b) = self.legs.outbound.submit(now, b) {
                self.write(hub, io, b).await?;
            }
        }
        while let Some(b) = self.legs.outbound.pop_ready(now) {
            self.write(hub, io, b).await?;
        }
        Ok(())
    }

    async fn write<I: PeerIo>(&mut self, hub: &Hub, io: &mut I, bytes: Vec<u8>) -> Result<(), ()> {
        let ch = bytes.get(4).copied().unwrap_or(255);
        let len = bytes.len();
        // The newest sample a motion frame carries is its header sequence (plain frames
        // and bundles alike).
        let newest = (ch == channel::MOTION)
            .then(|| bytes.get(6..10).and_then(|b| b.try_into().ok()))
            .flatten()
            .map(u32::from_le_bytes);
        // A peer that stops reading (its socket's buffer full) must not hold the session,
        // and the robot it may control, beyond the send timeout.
        tokio::time::timeout(PEER_SEND_TIMEOUT, io.send(bytes))
            .await
            .map_err(|_| {
                tracing::info!(session = self.session, "the peer stopped reading; closing");
            })??;
        hub.metrics.frame_out(ch, len);
        self.tally.bytes += len as u64;
        if let Some(newest) = newest {
            while let Some(&(seq, t)) = self.motion_ingress.front() {
                if seq.wrapping_sub(newest) < u32::MAX / 2 && seq != newest {
                    break;
                }
                self.motion_ingress.pop_front();
                hub.metrics.relay_latency.observe(t.elapsed());
            }
        }
        Ok(())
    }

    /// Writes the frames the simulated link still holds, waiting for them until
    /// `deadline` at most.
    async fn drain_link<I: PeerIo>(&mut self, hub: &Hub, io: &mut I, deadline: Instant) {
        while self.legs.outbound.held() > 0 {
            match self.legs.outbound.next_due() {
                Some(t) if t <= deadline => sleep_until(t).await,
                _ => return,
            }
            let now = Instant::now();
            while let Some(b) = self.legs.outbound.pop_ready(now) {
                if self.write(hub, io, b).await.is_err() {
                    return;
                }
            }
        }
    }

    /// Adds the session's counters to the server metrics.
    fn report(&mut self, hub: &Hub) {
        let s = self.wire.stats();
        hub.metrics.session(&s, &self.reported);
        self.reported = s;
        let paced = self.pacer.skipped();
        let counter = if self.role == Role::Robot {
            &hub.metrics.paced_targets
        } else {
            &hub.metrics.paced_states
        };
        counter.fetch_add(paced - self.paced_reported, Relaxed);
        self.paced_reported = paced;
        self.legs.report(hub);
    }
}

/// Drives one connection from the first byte to the bye.
pub async fn run<I: PeerIo>(
    hub: Arc<Hub>,
    mut io: I,
    endpoint: Role,
    preauth: Preauth,
    pending: Option<crate::hub::PendingHello>,
    remote: String,
) {
    let leg = if endpoint == Role::Robot {
        Leg::Robot
    } else {
        Leg::Operator
    };
    let handshake = handshake(&hub, &mut io, endpoint, preauth).await;
    // Authenticated (or refused): no longer a pending hello of its address.
    drop(pending);
    let (hello, hello_bytes) = match handshake {
        Ok(h) => h,
        Err((ByeReason::Normal, _)) => return,
        Err((reason, text)) => {
            tracing::info!(%remote, reason = reason.name(), %text, "refused");
            bye(&hub, &mut io, reason, &text).await;
            return;
        }
    };
    if hub.shutting_down() {
        // no new sessions while the server drains: a robot that reconnects at once is told
        // before a welcome, so it backs off instead of being welcomed and sent away again
        bye(&hub, &mut io, ByeReason::Shutdown, "server shutting down").await;
        return;
    }
    let (tx, mut rx) = peer_queues();
    let reg = match hub.register(
        endpoint,
        &hello.name,
        hello.resume,
        io.transport(),
        remote.clone(),
        tx,
    ) {
        Ok(r) => r,
        Err((reason, text)) => {
            bye(&hub, &mut io, reason, &text).await;
            return;
        }
    };
    let session = reg.session;
    tracing::info!(session, role = endpoint.name(), name = %hello.name, %remote, transport = io.transport(), "session open");
    let mut conn = Conn {
        session,
        role: endpoint,
        lossy: io.is_datagram(),
        welcome_acked_at: None,
        wire: Wire::new(hub.epoch),
        legs: Legs::new(&hub, leg, session),
        tally: Tally::default(),
        motion_seq: 0,
        motion_ingress: Default::default(),
        reported: Default::default(),
        pacer: if endpoint == Role::Robot {
            Pacer::default()
        } else {
            Pacer::with_max_stride(STATE_MAX_STRIDE).with_queue_budget(STATE_QUEUE_BUDGET_US)
        },
        paced_reported: 0,
        peer_host_delay_us: 0,
        flipped_input: false,
    };
    // The hello opens the session's control channel (so a retransmitted copy is a
    // duplicate); it was handled above.
    conn.wire.input(&hello_bytes);
    let _ = conn.wire.events();
    conn.legs.refresh();
    conn.legs.watch.mark_changed();
    conn.refresh();
    let welcome = Message::Welcome(Welcome {
        version: VERSION,
        session_id: session,
        server_time_us: hub.now_us(),
        robot: if endpoint == Role::Operator {
            reg.robot.clone()
        } else {
            None
        },
    });
    if conn.queue(channel::CONTROL, welcome, None).is_err()
        || conn.pump(&hub, &mut io).await.is_err()
    {
        hub.unregister(session, reg.attach);
        return;
    }
    let reason = drive(&hub, &mut io, &mut rx, &mut conn).await;
    if let Some((reason, text)) = reason {
        tracing::info!(session, reason = reason.name(), %text, "session closed");
        hub.metrics.bye(reason);
        let bye = Message::Bye {
            reason,
            text: farhand_protocol::truncate_utf8(&text, 200).to_string(),
        };
        // A UDP peer silent this long, or replaced, is gone or is a new incarnation on the
        // same address and port (a restarted robot), which would take this session's bye
        // for one of its own: it goes without one, and the address is free for the next
        // hello.
        let silent_udp =
            matches!(reason, ByeReason::Timeout | ByeReason::Replaced) && io.is_datagram();
        if !silent_udp
            && conn.queue(channel::CONTROL, bye, None).is_ok()
            && conn.pump(&hub, &mut io).await.is_ok()
        {
            // A well-behaved peer gets its last reliable messages (the bye, a robot's
            // pause) retransmitted until acknowledged, within a bound.
            let well_behaved = matches!(
                reason,
                ByeReason::Normal
                    | ByeReason::Shutdown
                    | ByeReason::Replaced
                    | ByeReason::UnknownRobot
            );
            if well_behaved {
                linger(&hub, &mut io, &mut conn).await;
            } else {
                conn.drain_link(&hub, &mut io, Instant::now() + LINGER)
                    .await;
            }
        }
        conn.report(&hub);
        io.close().await;
    } else {
        conn.report(&hub);
        tracing::info!(session, "peer closed");
    }
    hub.unregister(session, reg.attach);
}

/// After the bye: keeps the session running until the peer has acknowledged every
/// reliable message and the simulated link is empty, or [`LINGER`] has passed.
async fn linger<I: PeerIo>(hub: &Hub, io: &mut I, conn: &mut Conn) {
    let deadline = Instant::now() + LINGER;
    loop {
        let settled = conn.wire.buffered(channel::CONTROL) == 0
            && conn.wire.buffered(channel::COMMAND) == 0
            && conn.legs.outbound.held() == 0;
        if settled || Instant::now() >= deadline {
            return;
        }
        let due = earliest(conn.wire.deadline(), conn.legs.next_due()).map(|t| t.min(deadline));
        tokio::select! {
            inbound = io.recv() => match inbound {
                Inbound::Binary(b) => {
                    let now = Instant::now();
                    if let Some(b) = conn.legs.inbound.submit(now, b) {
                        conn.wire.input(&b);
                    }
                    while let Some(b) = conn.legs.inbound.pop_ready(now) {
                        conn.wire.input(&b);
                    }
                    // Everything but acks is ignored now.
                    let _ = conn.wire.events();
                }
                Inbound::Closed => return,
                _ => {}
            },
            _ = sleep_until(due.unwrap_or(deadline)) => conn.wire.timeout(),
        }
        if conn.pump(hub, io).await.is_err() {
            return;
        }
    }
}

async fn drive<I: PeerIo>(
    hub: &Arc<Hub>,
    io: &mut I,
    rx: &mut PeerRx,
    conn: &mut Conn,
) -> Option<(ByeReason, String)> {
    let session = conn.session;
    let role = conn.role;
    let mut limit = RateLimit::new(
        hub.config.max_msgs_per_sec,
        hub.config.max_msgs_burst,
        Instant::now(),
    );
    let idle = Duration::from_millis(hub.config.idle_timeout_ms);
    // "Heard" means new data delivered (every live peer sends at least its link stats each
    // second), not any datagram: repeated frames and bare heartbeats keep nothing alive.
    let mut last_heard = Instant::now();
    let mut delivered = 0;
    // the stop count the controller was last told of instructions dropped before (hub.stale_dropped)
    let mut stale_told = 0u64;
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut shutdown = hub.shutdown_watch();
    if hub.shutting_down() {
        return Some((ByeReason::Shutdown, "server shutting down".into()));
    }
    let mut op = (role == Role::Operator).then(|| OperatorState {
        pipeline: Box::new(
            Perceived::with_head_motion(hub.config.head_motion.params()).unwrap_or_else(|e| {
                tracing::error!(%e, "head-motion parameters rejected; using the defaults");
                Perceived::default()
            }),
        ),
        intent: Box::new(Understood::default()),
        last_gesture: None,
        hand_count: 0,
        game: None,
        lateness: Lateness::new(),
        too_late: false,
        late_told: None,
    });
    macro_rules! pump {
        () => {
            if conn.pump(hub, io).await.is_err() {
                return None;
            }
        };
    }
    loop {
        conn.refresh();
        let due = earliest(conn.legs.next_due(), conn.wire.deadline());
        tokio::select! {
            biased;
            _ = shutdown.changed() => {
                // Safety commands queued by the shutdown (robots: hold) go out before the
                // bye; the linger after it retransmits them until acknowledged.
                while let Ok(o) = rx.urgent.try_recv() {
                    if let Outgoing::Msg { channel, message, ingress, .. } = o
                        && let Err(r) = conn.queue(channel, message, ingress)
                    {
                        return Some(r);
                    }
                }
                pump!();
                return Some((ByeReason::Shutdown, "server shutting down".into()));
            }
            Some(o) = rx.urgent.recv() => {
                if let Err(r) = conn.outgoing(o) {
                    return Some(r);
                }
                pump!();
            }
            inbound = io.recv() => {
                let now = Instant::now();
                let bytes = match inbound {
                    Inbound::Binary(b) => Some(b),
                    Inbound::Text(_) => {
                        hub.metrics.frame_error("text_message");
                        return Some((ByeReason::ProtocolError, "text message: send binary protocol frames".into()));
                    }
                    Inbound::Oversized(n) => {
                        hub.metrics.frame_error("oversized");
                        return Some((ByeReason::ProtocolError, format!("message of {n} bytes exceeds the frame limit of {MAX_FRAME}")));
                    }
                    Inbound::Closed => return None,
                    Inbound::Control => None,
                };
                if !limit.take(now) {
                    return Some((ByeReason::Flood, format!(
                        "more than {} frames/s (burst {}), pings included",
                        hub.config.max_msgs_per_sec, hub.config.max_msgs_burst
                    )));
                }
                // a ping or pong: counted, nothing to deliver
                let Some(bytes) = bytes else { continue };
                conn.refresh();
                if let Some(b) = conn.legs.inbound.submit(now, bytes)
                    && let Flow::Bye(r, t) = on_datagram(hub, conn, &mut op, b, false, now)
                {
                    return Some((r, t));
                }
                pump!();
            }
            _ = sleep_until_opt(due), if due.is_some() => {
                let now = Instant::now();
                while let Some((b, flipped)) = conn.legs.inbound.pop_ready_marked(now) {
                    if let Flow::Bye(r, t) = on_datagram(hub, conn, &mut op, b, flipped, now) {
                        return Some((r, t));
                    }
                }
                conn.wire.timeout();
                if let Flow::Bye(r, t) = on_events(hub, conn, &mut op, now) {
                    return Some((r, t));
                }
                pump!();
            }
            Some(o) = rx.normal.recv(), if conn.reliable_room() => {
                if rx.stale(&o) {
                    hub.metrics.stale_instructions.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if stale_told != rx.stale_since()
                        && let Outgoing::Msg { message: Message::Instruction(i), .. } = &o
                    {
                        stale_told = rx.stale_since();
                        hub.stale_dropped(session, i);
                    }
                    continue;
                }
                if let Err(r) = conn.outgoing(o) {
                    return Some(r);
                }
                pump!();
            }
            _ = tick.tick() => {
                conn.report(hub);
                let st = conn.wire.stats();
                if st.delivered + st.fitted != delivered {
                    delivered = st.delivered + st.fitted;
                    last_heard = Instant::now();
                }
                hub.set_heard(session, last_heard);
                if last_heard.elapsed() >= idle {
                    return Some((ByeReason::Timeout, format!("no new data for {} ms", idle.as_millis())));
                }
                if let Some(rtt) = conn.wire.session().srtt_us() {
                    hub.set_rtt(session, Duration::from_micros(rtt));
                }
                hub.set_stride(session, conn.pacer.stride());
                // Every peer gets the link figures once a second (for operators: the
                // page's link quality; for all: a keepalive).
                let stats = conn.wire.session().link_stats((conn.tally.bytes * 8) as f32);
                conn.tally.bytes = 0;
                if let Err(r) = conn.queue(channel::STATS, Message::LinkStats(stats), None) {
                    return Some(r);
                }
                pump!();
            }
        }
    }
}

/// One datagram from the peer (after the simulated link): into the session, then the
/// events it produced.
fn on_datagram(
    hub: &Arc<Hub>,
    conn: &mut Conn,
    op: &mut Option<OperatorState>,
    bytes: Vec<u8>,
    flipped: bool,
    now: Instant,
) -> Flow {
    hub.metrics
        .frame_in(bytes.get(4).copied().unwrap_or(255), bytes.len());
    if bytes.len() > MAX_FRAME {
        hub.metrics.frame_error("oversized");
        return Flow::Bye(
            ByeReason::ProtocolError,
            format!("frame of {} bytes exceeds {MAX_FRAME}", bytes.len()),
        );
    }
    match late_hello(conn, &bytes, now) {
        Some(true) => {
            return Flow::Bye(
                ByeReason::Replaced,
                "a new hello from this address after the welcome: the peer restarted".into(),
            );
        }
        // A copy the network held back: dropped unacknowledged (the original was).
        Some(false) => return Flow::Continue,
        None => {}
    }
    conn.flipped_input = flipped;
    conn.wire.input(&bytes);
    on_events(hub, conn, op, now)
}

/// A hello on a UDP session after the peer acknowledged the welcome: `Some(true)` when it
/// is the hello of a new incarnation of the peer (a robot restarted on the same address and
/// port), `Some(false)` for a late copy of the first one, `None` for anything else.
///
/// A peer retransmits its hello only until that is acknowledged, and the acknowledgement
/// comes with the welcome; so a hello more than [`RESTART_AFTER`] (or four RTTs, if longer)
/// after the peer acknowledged the welcome is older than any copy the network may still
/// hold back or duplicate: the peer has forgotten this session. Earlier hellos are dropped
/// unacknowledged, so a restarted peer keeps retransmitting until one counts. On a WebSocket
/// a repeated hello is only a duplicate (a new process is a new connection).
fn late_hello(conn: &mut Conn, bytes: &[u8], now: Instant) -> Option<bool> {
    if !conn.lossy {
        return None;
    }
    let Some(acked_at) = conn.welcome_acked_at else {
        if conn.wire.buffered(channel::CONTROL) == 0 {
            conn.welcome_acked_at = Some(now);
        }
        return None;
    };
    // The kind byte first (offset 3): a full decode only for what claims to be a hello.
    let claims_hello = bytes.get(3) == Some(&(farhand_protocol::message::Kind::Hello as u8));
    let hello = claims_hello && Frame::decode(bytes).is_ok_and(|f| opens_a_session(&f));
    let rtt = Duration::from_micros(conn.wire.session().srtt_us().unwrap_or(0));
    hello.then(|| now.duration_since(acked_at) > RESTART_AFTER.max(rtt * 4))
}

/// Whether `f` is what opens a session: a hello as frame 0 of the control channel.
pub fn opens_a_session(f: &Frame) -> bool {
    f.channel == channel::CONTROL && f.seq == 0 && matches!(f.message, Message::Hello(_))
}

/// How long after the welcome was acknowledged a hello means the peer restarted.
pub const RESTART_AFTER: Duration = Duration::from_secs(1);

/// Most host delay a peer's report is taken for (microseconds).
pub const MAX_HOST_DELAY_US: u64 = 10_000_000;

/// A peer's reported host delay (ms) in microseconds, within 0..=[`MAX_HOST_DELAY_US`].
fn host_delay_us(ms: f32) -> u64 {
    if ms.is_finite() && ms > 0.0 {
        ((f64::from(ms) * 1000.0) as u64).min(MAX_HOST_DELAY_US)
    } else {
        0
    }
}

/// Handles what the session delivered.
fn on_events(
    hub: &Arc<Hub>,
    conn: &mut Conn,
    op: &mut Option<OperatorState>,
    now: Instant,
) -> Flow {
    let flipped = std::mem::take(&mut conn.flipped_input);
    for ev in conn.wire.events() {
        let flow = match ev {
            Event::Message {
                channel: ch,
                seq,
                message,
            }
            | Event::Fitted {
                channel: ch,
                seq,
                message,
            } => {
                if let Message::LinkStats(s) = &message {
                    conn.peer_host_delay_us = host_delay_us(s.host_delay_ms);
                }
                let measured = conn.wire.session().srtt_us().is_some();
                on_message(
                    hub,
                    conn.session,
                    conn.role,
                    measured,
                    op,
                    ch,
                    seq,
                    message,
                    now,
                )
            }
            Event::Skipped { .. } => Flow::Continue,
            Event::Corrupt { error } => {
                hub.metrics.frame_error(error.name());
                // Datagrams meet real line noise; the simulated leg makes its own.
                if conn.lossy || flipped {
                    Flow::Continue
                } else {
                    Flow::Bye(
                        bye_for(&error),
                        format!("bad frame ({}): {error}", error.name()),
                    )
                }
            }
        };
        if let Flow::Bye(..) = flow {
            return flow;
        }
    }
    Flow::Continue
}

#[allow(clippy::too_many_arguments)]
fn on_message(
    hub: &Arc<Hub>,
    session: u64,
    role: Role,
    rtt_measured: bool,
    op: &mut Option<OperatorState>,
    ch: u8,
    seq: u32,
    message: Message,
    now: Instant,
) -> Flow {
    match (role, message) {
        (_, Message::Bye { .. }) => Flow::Bye(ByeReason::Normal, "bye".into()),
        (_, Message::LinkStats(s)) => {
            // The peer's own measurement, until this session has one.
            if !rtt_measured && s.rtt_ms.is_finite() && s.rtt_ms > 0.0 && s.rtt_ms < 600_000.0 {
                hub.set_rtt(session, Duration::from_secs_f64(f64::from(s.rtt_ms) / 1e3));
            }
            Flow::Continue
        }
        (Role::Robot, Message::RobotState(s)) => {
            hub.robot_state(session, s);
            Flow::Continue
        }
        (Role::Robot, Message::Feedback(f)) => {
            hub.robot_feedback(session, f);
            Flow::Continue
        }
        (Role::Operator, m) => match op {
            Some(o) => operator_message(hub, session, o, m, ch, seq, now),
            None => Flow::Continue,
        },
        (r, m) => Flow::Bye(
            ByeReason::ProtocolError,
            format!("unexpected {:?} from a {r}", m.kind()),
        ),
    }
}

/// Whether a hand frame captured at `capture_us` (the operator's clock) and arriving now is
/// fresh enough to be followed ([`crate::config::ServerConfig::max_hand_lateness_ms`]; after
/// a hold, half of it);
/// tells the operator when its frames turn too late (again every
/// [`LATE_FEEDBACK_EVERY`] while they stay so) and when they are followed again.
fn timely(
    hub: &Hub,
    session: u64,
    o: &mut OperatorState,
    capture_us: u64,
    arrival_us: u64,
    now: Instant,
) -> bool {
    let late = Duration::from_micros(o.lateness.observe(capture_us, arrival_us));
    let limit = hub.config.max_hand_lateness();
    // Once held, the frames must come back under half the limit: no flapping at the edge,
    // and following starts again from frames that are fresh.
    let too_late = late > if o.too_late { limit / 2 } else { limit };
    if too_late {
        hub.metrics.late_hand_frames.fetch_add(1, Relaxed);
    }
    let changed = too_late != o.too_late;
    o.too_late = too_late;
    // For dashboards, at a tenth of the hand rate (and whenever it changes).
    if changed || o.hand_count.is_multiple_of(10) {
        hub.set_hand_lateness(session, late, too_late);
    }
    let due = o
        .late_told
        .is_none_or(|t| now.duration_since(t) >= LATE_FEEDBACK_EVERY);
    // Told only to an operator that drives a robot: the arm is what holds.
    if (changed || (too_late && due)) && hub.controlled_robot(session).is_some() {
        o.late_told = Some(now);
        let reason = if too_late {
            format!(
                "the arm holds: your hand frames reach the server {:.1} s late (limit {:.1} s); \
                 the link is too slow for them",
                late.as_secs_f64(),
                limit.as_secs_f64()
            )
        } else {
            format!(
                "hand frames on time again ({:.2} s late): following",
                late.as_secs_f64()
            )
        };
        if too_late {
            tracing::info!(
                session,
                late_ms = late.as_millis() as u64,
                "hand frames too late to follow"
            );
        }
        feedback(
            hub,
            session,
            Feedback {
                time_us: hub.now_us(),
                heard: "hand following".into(),
                gesture: None,
                understood: false,
                instruction: None,
                reason,
                confidence: 1.0,
            },
        );
    }
    !too_late
}

fn feedback(hub: &Hub, session: u64, f: Feedback) {
    if let Some(tx) = hub_tx(hub, session) {
        tx.send(&hub.metrics, channel::COMMAND, Message::Feedback(f), None);
    }
}

fn hub_tx(hub: &Hub, session: u64) -> Option<crate::hub::PeerTx> {
    hub.session_tx(session)
}

fn operator_message(
    hub: &Arc<Hub>,
    session: u64,
    o: &mut OperatorState,
    m: Message,
    ch: u8,
    _seq: u32,
    now: Instant,
) -> Flow {
    match m {
        Message::Claim(c) => {
            let r = hub.claim(session, &c.robot_id, c.watch);
            if let Some(tx) = hub_tx(hub, session) {
                tx.send_urgent(&hub.metrics, channel::CONTROL, Message::ClaimResult(r));
            }
            Flow::Continue
        }
        Message::HandFrame(h) => {
            if ch != channel::HAND && ch != channel::HAND_LEFT {
                return Flow::Bye(
                    ByeReason::ProtocolError,
                    format!(
                        "hand frame on channel {ch}: hands go on channels 3 (right) and 6 (left)"
                    ),
                );
            }
            o.hand_count += 1;
            let arrival = hub.now_us();
            let follow = timely(hub, session, o, h.time_us, arrival, now);
            let out = o.pipeline.on_hand(&h, arrival);
            if out.gated {
                hub.metrics.hand_samples_gated.fetch_add(1, Relaxed);
            }
            if out.restarted {
                hub.metrics.hand_filter_restarts.fetch_add(1, Relaxed);
            }
            // Raw and filtered palm to dashboards at a tenth of the hand rate.
            if o.hand_count.is_multiple_of(10)
                && let Some(f) = out.filtered
            {
                hub.stream_event(&serde_json::json!({
                    "type": "palm",
                    "session": session,
                    "hand": h.hand,
                    "time_us": h.time_us,
                    "raw": h.palm,
                    "filtered": f,
                    "head_r2": out.head_motion.map(|(r2, _)| r2),
                    "head_motion": out.head_motion.map(|(_, m)| m),
                    "gated": out.gated,
                }));
            }
            if let Some(g) = out.gesture {
                o.last_gesture = Some(g.clone());
                if let Some(tx) = hub_tx(hub, session) {
                    tx.send(
                        &hub.metrics,
                        channel::COMMAND,
                        Message::GestureText(g),
                        None,
                    );
                }
            }
            let playing = play(hub, session, o, out.shape.as_ref());
            // While the game is on, the gripper shows the robot's throw: no motion targets.
            // A frame too late is filtered but not followed: the robot holds on its dead-man.
            if let Some(t) = out.target.filter(|_| !playing && follow) {
                hub.send_motion(session, t, now);
            }
            Flow::Continue
        }
        Message::SpeechText(s) => {
            if s.is_final {
                speech(hub, session, o, &s);
            }
            Flow::Continue
        }
        Message::Instruction(i) => {
            let robot = hub
                .controlled_robot(session)
                .or_else(|| hub.session_robot(session));
            let (understood, reason) = match robot {
                Some(r) => match crate::pipeline::validate_instruction(&i) {
                    Err(e) => (false, e),
                    Ok(()) => match hub.send_instruction(&r, i.clone(), Some(session)) {
                        Ok(()) => (true, format!("sent: {}", describe(&i))),
                        Err(e) => (false, e.to_string()),
                    },
                },
                None => (false, "no robot claimed".into()),
            };
            feedback(
                hub,
                session,
                Feedback {
                    time_us: hub.now_us(),
                    heard: describe(&i),
                    gesture: None,
                    understood,
                    instruction: understood.then_some(i),
                    reason,
                    confidence: 1.0,
                },
            );
            Flow::Continue
        }
        Message::CalibrationSample(s) => {
            if let Some(r) = o.pipeline.on_calibration(&s)
                && let Some(tx) = hub_tx(hub, session)
            {
                tx.send(
                    &hub.metrics,
                    channel::COMMAND,
                    Message::CalibrationResult(r),
                    None,
                );
            }
            Flow::Continue
        }
        Message::GestureText(g) => {
            o.last_gesture = Some(g);
            Flow::Continue
        }
        Message::ViewerPose(v) => {
            o.pipeline.on_viewer(&v);
            Flow::Continue
        }
        other => Flow::Bye(
            ByeReason::ProtocolError,
            format!("unexpected {:?} from an operator", other.kind()),
        ),
    }
}

/// The finger-guessing game (the gesture paper's application): while the controlled
/// robot's game mode is on, every hand-shape prediction of the operator's right hand feeds
/// a [`farhand_gesture::game::Game`]; when it commits (the operator's throw predicted from
/// its first frames) the robot's gripper is told the winning shape: closed for rock, half
/// open for scissors, open for paper. Returns whether the game is on.
fn play(
    hub: &Hub,
    session: u64,
    o: &mut OperatorState,
    shape: Option<&crate::pipeline::ShapePrediction>,
) -> bool {
    use farhand_gesture::Shape;
    use farhand_gesture::game::{Game, GameEvent, GameParams};
    let robot = hub.controlled_robot(session).filter(|r| hub.game_on(r));
    let Some(robot) = robot else {
        o.game = None;
        return false;
    };
    if o.game.as_ref().is_none_or(|(r, _)| *r != robot) {
        match Game::new(GameParams::default()) {
            Ok(g) => o.game = Some((robot.clone(), g)),
            Err(e) => {
                tracing::warn!(error = %e, "game parameters");
                return false;
            }
        }
    }
    let (Some((_, game)), Some(p)) = (o.game.as_mut(), shape) else {
        return true;
    };
    let event = match game.update(p.t, &p.probs) {
        Ok(e) => e,
        Err(e) => {
            // The predictions' times went back (a client's clock restarted, or one frame
            // stamped far ahead): the game starts over on the new times, as the hand filter
            // does, instead of refusing every prediction from then on.
            tracing::debug!(error = %e, "game update refused; the game starts over");
            let Ok(fresh) = Game::new(GameParams::default()) else {
                return true;
            };
            *game = fresh;
            match game.update(p.t, &p.probs) {
                Ok(e) => e,
                Err(_) => return true,
            }
        }
    };
    if let Some(GameEvent::Committed { robot: answer, .. }) = &event {
        let op = match answer {
            Shape::Rock => Some(Op::Close),
            Shape::Scissors => Some(Op::HalfOpen),
            Shape::Paper => Some(Op::Open),
            Shape::Point | Shape::None => None,
        };
        if let Some(op) = op
            && let Err(e) = hub.send_instruction(&robot, Instruction::simple(op), Some(session))
        {
            tracing::warn!(error = %e, "game answer not sent");
        }
    }
    hub.game_update(&robot, game.view(), event.as_ref());
    true
}

/// Seconds a gesture stays eligible for fusion with a transcript.
pub const GESTURE_WINDOW_US: u64 = 3_000_000;

fn speech(hub: &Hub, session: u64, o: &mut OperatorState, s: &SpeechText) {
    let gesture = o
        .last_gesture
        .as_ref()
        .filter(|g| s.time_us.abs_diff(g.end_us) <= GESTURE_WINDOW_US);
    let interp = o.intent.interpret(s, gesture);
    let mut understood = false;
    let mut reason = interp.reason.clone();
    if let Some(i) = &interp.instruction {
        let robot = hub.controlled_robot(session).or_else(|| {
            matches!(i.op, Op::Stop | Op::Pause)
                .then(|| hub.session_robot(session))
                .flatten()
        });
        match robot {
            Some(r) => match hub.send_instruction(&r, i.clone(), Some(session)) {
                Ok(()) => understood = true,
                Err(e) => reason = e.to_string(),
            },
            None => reason = format!("{}; but no robot is claimed", interp.reason),
        }
    }
    feedback(
        hub,
        session,
        Feedback {
            time_us: s.time_us,
            heard: s.text.clone(),
            gesture: gesture.map(|g| g.label.clone()),
            understood,
            instruction: if understood {
                interp.instruction.clone()
            } else {
                None
            },
            reason,
            confidence: if understood {
                interp
                    .instruction
                    .as_ref()
                    .map_or(0.0, |i: &Instruction| i.confidence)
            } else {
                0.0
            },
        },
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reported_host_delay_is_bounded() {
        assert_eq!(host_delay_us(150.0), 150_000);
        assert_eq!(host_delay_us(0.0), 0);
        assert_eq!(host_delay_us(-5.0), 0);
        assert_eq!(host_delay_us(f32::NAN), 0);
        assert_eq!(host_delay_us(f32::INFINITY), 0);
        assert_eq!(host_delay_us(1e9), MAX_HOST_DELAY_US);
    }
}
