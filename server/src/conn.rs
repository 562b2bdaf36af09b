//! One connection = one task: the only place a peer's frames meet a socket and a timer.
//!
//! ```text
//!   socket --recv--> rate limit --> impairment (in) --> decode --> handle (by role) --> hub
//!   hub --urgent/normal queues--> encode (seq per channel) --> impairment (out) --> socket
//!   timers: hello deadline, idle deadline, 1 Hz link stats, impairment release times
//! ```
//!
//! The task is generic over a [`PeerIo`] (WebSocket or UDP), so both transports share the
//! handshake, the limits and the routing. Frames are exchanged directly (sequence numbers
//! per channel, no retransmission); a frame that fails to decode closes a WebSocket peer
//! with a protocol `Bye` (TCP does not corrupt, so it is a broken peer) unless the leg's
//! simulated impairment corrupts frames, and is counted and dropped on UDP (line noise).

use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::time::Duration;

use farhand_protocol::message::{
    ByeReason, Feedback, GestureText, Instruction, LinkStats, Op, Role, SpeechText, Welcome,
};
use farhand_protocol::{Frame, FrameError, Message, VERSION, channel, frame::MAX_FRAME};
use tokio::time::{Instant, sleep_until};

/// Longest wait at shutdown for frames the simulated link still holds.
const SHUTDOWN_FLUSH: std::time::Duration = std::time::Duration::from_secs(1);

use crate::hub::{Hub, Outgoing, PeerRx, peer_queues};
use crate::link::{Impairment, Leg};
use crate::perceive::{Perceived, Understood};
use crate::pipeline::{IntentStage, OperatorPipeline, describe};

/// What a transport hands the connection task.
#[derive(Debug)]
pub enum Inbound {
    /// One binary message / datagram.
    Binary(Vec<u8>),
    /// A text message (not a frame), with its length.
    Text(usize),
    /// A message larger than the transport's limit, with its length if known.
    Oversized(usize),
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
    /// `websocket` or `udp`.
    fn transport(&self) -> &'static str;
}

/// How the upgrade request was authenticated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preauth {
    /// A valid token came with the upgrade (the Hello token may then be empty).
    Token,
    /// None came; the Hello must carry it.
    None,
}

/// Decrements the connection count when dropped.
#[derive(Debug)]
pub struct ConnSlot(Arc<Hub>);

impl ConnSlot {
    /// Takes a slot, or `None` when the server is full.
    pub fn acquire(hub: &Arc<Hub>) -> Option<ConnSlot> {
        let n = hub.connections.fetch_add(1, Relaxed);
        if n >= hub.config.max_connections {
            hub.connections.fetch_sub(1, Relaxed);
            None
        } else {
            Some(ConnSlot(hub.clone()))
        }
    }
}

impl Drop for ConnSlot {
    fn drop(&mut self) {
        self.0.connections.fetch_sub(1, Relaxed);
    }
}

/// A token bucket over frames.
#[derive(Debug)]
struct RateLimit {
    tokens: f64,
    rate: f64,
    burst: f64,
    at: Instant,
}

impl RateLimit {
    fn new(rate: f64, burst: f64, now: Instant) -> Self {
        RateLimit {
            tokens: burst,
            rate,
            burst,
            at: now,
        }
    }

    fn take(&mut self, now: Instant) -> bool {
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

/// Sequence numbers per channel and frame encoding.
#[derive(Debug)]
struct Seqs([u32; 256]);

impl Default for Seqs {
    fn default() -> Self {
        Seqs([0; 256])
    }
}

impl Seqs {
    fn frame(&mut self, hub: &Hub, channel: u8, message: Message) -> Vec<u8> {
        let s = &mut self.0[usize::from(channel)];
        let seq = *s;
        *s = s.wrapping_add(1);
        let mut f = Frame::new(channel, seq, message);
        f.timestamp_us = hub.now_us() as u32;
        f.to_bytes()
    }
}

/// Sends a bye and closes (used before a session exists too).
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
) -> Result<farhand_protocol::message::Hello, (ByeReason, String)> {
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
    Ok(hello)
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

    fn refresh(&mut self) {
        if self.watch.has_changed().unwrap_or(false) {
            let p = self.watch.borrow_and_update().clone();
            self.inbound.set_params(p.clone());
            self.outbound.set_params(p);
        }
    }

    fn next_due(&self) -> Option<Instant> {
        match (self.inbound.next_due(), self.outbound.next_due()) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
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
    hand_first_seq: Option<u32>,
    hand_max_seq: u32,
    hand_count: u64,
}

/// Counters for the peer's link statistics.
#[derive(Default)]
struct Tally {
    bytes: u64,
    bad: u32,
}

enum Flow {
    Continue,
    Bye(ByeReason, String),
}

/// Drives one connection from the first byte to the bye.
pub async fn run<I: PeerIo>(
    hub: Arc<Hub>,
    mut io: I,
    endpoint: Role,
    preauth: Preauth,
    remote: String,
) {
    let leg = if endpoint == Role::Robot {
        Leg::Robot
    } else {
        Leg::Operator
    };
    let hello = match handshake(&hub, &mut io, endpoint, preauth).await {
        Ok(h) => h,
        Err((ByeReason::Normal, _)) => return,
        Err((reason, text)) => {
            tracing::info!(%remote, reason = reason.name(), %text, "refused");
            bye(&hub, &mut io, reason, &text).await;
            return;
        }
    };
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
    let mut seqs = Seqs::default();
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
    let bytes = seqs.frame(&hub, channel::CONTROL, welcome);
    hub.metrics.frame_out(channel::CONTROL, bytes.len());
    if io.send(bytes).await.is_err() {
        hub.unregister(session);
        return;
    }
    let reason = drive(&hub, &mut io, &mut rx, &mut seqs, session, endpoint, leg).await;
    if let Some((reason, text)) = reason {
        tracing::info!(session, reason = reason.name(), %text, "session closed");
        let bytes = seqs.frame(
            &hub,
            channel::CONTROL,
            Message::Bye {
                reason,
                text: farhand_protocol::truncate_utf8(&text, 200).to_string(),
            },
        );
        hub.metrics.bye(reason);
        hub.metrics.frame_out(channel::CONTROL, bytes.len());
        let _ = io.send(bytes).await;
        io.close().await;
    } else {
        tracing::info!(session, "peer closed");
    }
    hub.unregister(session);
}

#[allow(clippy::too_many_arguments)]
async fn drive<I: PeerIo>(
    hub: &Arc<Hub>,
    io: &mut I,
    rx: &mut PeerRx,
    seqs: &mut Seqs,
    session: u64,
    role: Role,
    leg: Leg,
) -> Option<(ByeReason, String)> {
    let mut legs = Legs::new(hub, leg, session);
    let lossy = io.transport() == "udp";
    let mut limit = RateLimit::new(
        hub.config.max_msgs_per_sec,
        hub.config.max_msgs_burst,
        Instant::now(),
    );
    let idle = Duration::from_millis(hub.config.idle_timeout_ms);
    let mut last_heard = Instant::now();
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut shutdown = hub.shutdown_watch();
    if hub.shutting_down() {
        return Some((ByeReason::Shutdown, "server shutting down".into()));
    }
    let mut op = (role == Role::Operator).then(|| OperatorState {
        pipeline: Box::new(Perceived::default()),
        intent: Box::new(Understood::default()),
        last_gesture: None,
        hand_first_seq: None,
        hand_max_seq: 0,
        hand_count: 0,
    });
    let mut tally = Tally::default();
    // Outbound frames with the arrival time of what they relay, waiting for the link.
    let mut out_ingress: std::collections::VecDeque<(usize, Instant)> = Default::default();
    loop {
        legs.refresh();
        let due = legs.next_due();
        tokio::select! {
            biased;
            _ = shutdown.changed() => {
                // Frames the simulated link still holds (a pause taken from the urgent
                // queue a moment ago among them) go out before the bye, within a bound.
                let deadline = Instant::now() + SHUTDOWN_FLUSH;
                loop {
                    let now = Instant::now();
                    while let Some(b) = legs.outbound.pop_ready(now) {
                        if write(hub, io, &mut tally, b, &mut out_ingress).await.is_err() {
                            return None;
                        }
                    }
                    match legs.outbound.next_due() {
                        Some(t) if legs.outbound.held() > 0 && t <= deadline => sleep_until(t).await,
                        _ => break,
                    }
                }
                // Safety commands queued by the shutdown (robots: hold) go out first.
                while let Ok(o) = rx.urgent.try_recv() {
                    if let Outgoing::Msg { channel, message, .. } = o {
                        let bytes = seqs.frame(hub, channel, message);
                        hub.metrics.frame_out(channel, bytes.len());
                        if io.send(bytes).await.is_err() {
                            return None;
                        }
                    }
                }
                return Some((ByeReason::Shutdown, "server shutting down".into()));
            }
            Some(o) = rx.urgent.recv() => {
                if let Some(r) = send_out(hub, io, seqs, &mut legs, &mut tally, o, &mut out_ingress).await {
                    return r;
                }
            }
            inbound = io.recv() => {
                let now = Instant::now();
                let bytes = match inbound {
                    Inbound::Binary(b) => b,
                    Inbound::Text(_) => {
                        hub.metrics.frame_error("text_message");
                        return Some((ByeReason::ProtocolError, "text message: send binary protocol frames".into()));
                    }
                    Inbound::Oversized(n) => {
                        hub.metrics.frame_error("oversized");
                        return Some((ByeReason::ProtocolError, format!("message of {n} bytes exceeds the frame limit of {MAX_FRAME}")));
                    }
                    Inbound::Closed => return None,
                };
                last_heard = now;
                if !limit.take(now) {
                    return Some((ByeReason::Flood, format!(
                        "more than {} frames/s (burst {})",
                        hub.config.max_msgs_per_sec, hub.config.max_msgs_burst
                    )));
                }
                legs.refresh();
                if let Some(b) = legs.inbound.submit(now, bytes)
                    && let Flow::Bye(r, t) = handle_bytes(hub, session, role, &mut op, &legs, &mut tally, b, now, lossy)
                {
                    return Some((r, t));
                }
            }
            _ = async { sleep_until(due.unwrap_or_else(Instant::now)).await }, if due.is_some() => {
                let now = Instant::now();
                while let Some(b) = legs.inbound.pop_ready(now) {
                    if let Flow::Bye(r, t) = handle_bytes(hub, session, role, &mut op, &legs, &mut tally, b, now, lossy) {
                        return Some((r, t));
                    }
                }
                while let Some(b) = legs.outbound.pop_ready(now) {
                    if write(hub, io, &mut tally, b, &mut out_ingress).await.is_err() {
                        return None;
                    }
                }
            }
            Some(o) = rx.normal.recv() => {
                if let Some(r) = send_out(hub, io, seqs, &mut legs, &mut tally, o, &mut out_ingress).await {
                    return r;
                }
            }
            _ = tick.tick() => {
                legs.report(hub);
                if last_heard.elapsed() >= idle {
                    return Some((ByeReason::Timeout, format!("nothing heard for {} ms", idle.as_millis())));
                }
                if let Some(o) = &op {
                    let span = o.hand_first_seq.map_or(0, |f| u64::from(o.hand_max_seq.wrapping_sub(f)) + 1);
                    let loss = if span > 0 { 1.0 - (o.hand_count as f64 / span as f64).min(1.0) } else { 0.0 };
                    let stats = LinkStats {
                        rtt_ms: 0.0,
                        loss: loss as f32,
                        wire_bps: (tally.bytes * 8) as f32,
                        fitted: 0,
                        retransmitted: 0,
                        corrupt: tally.bad,
                    };
                    tally.bytes = 0;
                    let bytes = seqs.frame(hub, channel::STATS, Message::LinkStats(stats));
                    if let Some(b) = legs.outbound.submit(Instant::now(), bytes)
                        && write(hub, io, &mut tally, b, &mut out_ingress).await.is_err()
                    {
                        return None;
                    }
                }
            }
        }
    }
}

async fn write<I: PeerIo>(
    hub: &Hub,
    io: &mut I,
    tally: &mut Tally,
    bytes: Vec<u8>,
    ingress: &mut std::collections::VecDeque<(usize, Instant)>,
) -> Result<(), ()> {
    let ch = bytes.get(4).copied().unwrap_or(255);
    let len = bytes.len();
    let crc = u32::from_le_bytes(bytes[len - 4..].try_into().unwrap_or([0; 4]));
    io.send(bytes).await?;
    hub.metrics.frame_out(ch, len);
    tally.bytes += len as u64;
    // Match the relayed frame (by its CRC as an id) to its ingress time.
    if let Some(pos) = ingress.iter().position(|(id, _)| *id == crc as usize)
        && let Some((_, t)) = ingress.remove(pos)
    {
        hub.metrics.relay_latency.observe(t.elapsed());
    }
    while ingress.len() > 64 {
        ingress.pop_front();
    }
    Ok(())
}

async fn send_out<I: PeerIo>(
    hub: &Hub,
    io: &mut I,
    seqs: &mut Seqs,
    legs: &mut Legs,
    tally: &mut Tally,
    o: Outgoing,
    ingress: &mut std::collections::VecDeque<(usize, Instant)>,
) -> Option<Option<(ByeReason, String)>> {
    match o {
        Outgoing::Close { reason, text } => Some(Some((reason, text))),
        Outgoing::Msg {
            channel,
            message,
            ingress: ing,
        } => {
            legs.refresh();
            let bytes = seqs.frame(hub, channel, message);
            if let Some(t) = ing {
                let len = bytes.len();
                let crc = u32::from_le_bytes(bytes[len - 4..].try_into().unwrap_or([0; 4]));
                ingress.push_back((crc as usize, t));
            }
            if let Some(b) = legs.outbound.submit(Instant::now(), bytes)
                && write(hub, io, tally, b, ingress).await.is_err()
            {
                return Some(None);
            }
            None
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn handle_bytes(
    hub: &Arc<Hub>,
    session: u64,
    role: Role,
    op: &mut Option<OperatorState>,
    legs: &Legs,
    tally: &mut Tally,
    bytes: Vec<u8>,
    now: Instant,
    lossy: bool,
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
    let frame = match Frame::decode(&bytes) {
        Ok(f) => f,
        Err(e) => {
            hub.metrics.frame_error(e.name());
            tally.bad = tally.bad.saturating_add(1);
            // Datagrams meet real line noise; a simulated corrupting leg makes noise too.
            if lossy
                || (legs.inbound.params().corrupt > 0.0
                    && matches!(e, FrameError::CrcMismatch { .. }))
            {
                return Flow::Continue;
            }
            return Flow::Bye(bye_for(&e), format!("bad frame ({}): {e}", e.name()));
        }
    };
    match (role, frame.message) {
        (_, Message::Heartbeat | Message::Ack | Message::Nack(_)) => Flow::Continue,
        (_, Message::Bye { .. }) => Flow::Bye(ByeReason::Normal, "bye".into()),
        (_, Message::LinkStats(s)) => {
            if s.rtt_ms.is_finite() && s.rtt_ms > 0.0 && s.rtt_ms < 600_000.0 {
                hub.set_rtt(session, Duration::from_secs_f64(f64::from(s.rtt_ms) / 1e3));
            }
            Flow::Continue
        }
        (Role::Robot, Message::RobotState(s)) => {
            hub.robot_state(session, s);
            Flow::Continue
        }
        (Role::Operator, m) => match op {
            Some(o) => operator_message(hub, session, o, m, frame.seq, now),
            None => Flow::Continue,
        },
        (r, m) => Flow::Bye(
            ByeReason::ProtocolError,
            format!("unexpected {:?} from a {r}", m.kind()),
        ),
    }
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
    seq: u32,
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
            match o.hand_first_seq {
                None => {
                    o.hand_first_seq = Some(seq);
                    o.hand_max_seq = seq;
                }
                Some(_) => {
                    if seq.wrapping_sub(o.hand_max_seq) < u32::MAX / 2 {
                        o.hand_max_seq = seq;
                    }
                }
            }
            o.hand_count += 1;
            let out = o.pipeline.on_hand(&h, hub.now_us());
            // Raw and filtered palm to dashboards at a tenth of the hand rate.
            if o.hand_count.is_multiple_of(10)
                && let Some(f) = out.filtered
            {
                hub.event(&serde_json::json!({
                    "type": "palm",
                    "session": session,
                    "hand": h.hand,
                    "time_us": h.time_us,
                    "raw": h.palm,
                    "filtered": f,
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
            if let Some(t) = out.target {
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
        other => Flow::Bye(
            ByeReason::ProtocolError,
            format!("unexpected {:?} from an operator", other.kind()),
        ),
    }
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
