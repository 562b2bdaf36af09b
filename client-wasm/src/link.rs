//! The operator side of the connection, sans-IO: datagrams in, datagrams out, timers as values.
//!
//! ```text
//!            on_open                 Welcome                 ClaimResult{granted}
//!   Waiting ---------> Handshake ------------> Claiming ----------------------> Ready
//!      ^   (fresh Session,       (Claim sent; confirmed even when     |  LinkStats on STATS
//!      |    Hello = CONTROL #0,   Welcome.robot names ours)           |  every second
//!      |    resume=session id)                                        |
//!      +------- on_close / Bye / handshake or idle timeout: backoff 250 ms .. 8 s -----+
//!
//!   Link::send ----> pending (socket down; reliable channels only, bounded)
//!        |                 | once Ready
//!        v                 v
//!   farhand_protocol::session::Session (one per socket; acks, RTO retransmission, fitting)
//!        | poll_transmit                        ^ handle_input
//!        v                                      |
//!   out queue --> Link::poll_transmit --> WebSocket binary messages --> Link::on_bytes
//! ```
//!
//! The browser shim owns the WebSocket: it asks [`Link::wants_socket`] whether to open one,
//! reports `on_open`/`on_close`, feeds every binary message to [`Link::on_bytes`] and sends
//! whatever [`Link::poll_transmit`] returns. Time is an argument (microseconds on the page's
//! monotonic clock), so the whole state machine is tested natively.
//!
//! Every WebSocket binary message is one datagram of a protocol [`Session`] (the same code
//! the server runs on its end of the socket), configured with [`SessionConfig::live`]. A
//! fresh session starts with every socket, so the Hello is always frame 0 of CONTROL. Inside
//! one socket the session does the reliable bookkeeping: sequence numbers, piggybacked and
//! selective acks, retransmission after the RTO (the server's simulated link may drop,
//! corrupt or reorder messages even though WebSocket itself runs over TCP). Reliable
//! messages (CONTROL, COMMAND) produced while no session is ready wait in a bounded queue
//! in the link and go into the next session once it is ready; high-rate hand frames are
//! dropped instead (stale hand poses are worse than none). Right-hand frames go on
//! [`channel::HAND`], left-hand frames on [`channel::HAND_LEFT`], so the receiver never fits
//! a gap between samples of two different hands.
//!
//! The keepalive is the link report: while ready, the link sends its session's
//! [`LinkStats`] on [`channel::STATS`] every [`HEARTBEAT_US`]; the server sends its own
//! each second, shown in [`LinkStatus::server`]. A ready link that hears nothing for
//! [`IDLE_TIMEOUT_US`] drops the socket and reconnects (a half-open socket never closes by
//! itself).

use std::collections::VecDeque;

use farhand_protocol::channel;
use farhand_protocol::message::{ByeReason, Claim, Hello, LinkStats, Role};
use farhand_protocol::session::{Event, SendError, Session, SessionConfig, Time};
use farhand_protocol::{FrameError, Message, VERSION};

/// Most reliable messages kept while disconnected.
pub const MAX_PENDING: usize = 64;
/// A command waiting for the link longer than this (microseconds) is dropped, never sent:
/// "move 10 cm left" typed while the link was down must not move the arm when it comes
/// back a minute later. The page says how many were dropped. A stop or a pause is never
/// dropped (sending one late is harmless; losing one is not).
pub const PENDING_MAX_AGE_US: u64 = 10_000_000;

/// Whether a queued message stops or pauses the robot: a stop or pause instruction, or a
/// transcript with a stop word (the server's parser makes it a stop; the words are
/// `farhand_intent::parser::STOP_WORDS` and "pause", written out here because the client
/// does not build the parser into its wasm).
fn stops(m: &Message) -> bool {
    match m {
        Message::Instruction(i) => matches!(
            i.op,
            farhand_protocol::message::Op::Stop | farhand_protocol::message::Op::Pause
        ),
        Message::SpeechText(t) => t.text.split(|c: char| !c.is_alphanumeric()).any(|w| {
            [
                "stop",
                "halt",
                "freeze",
                "abort",
                "emergency",
                "estop",
                "pause",
            ]
            .contains(&w.to_lowercase().as_str())
        }),
        _ => false,
    }
}
/// First reconnect delay.
pub const BACKOFF_MIN_US: u64 = 250_000;
/// Longest reconnect delay.
pub const BACKOFF_MAX_US: u64 = 8_000_000;
/// Interval between the link reports ([`LinkStats`] on STATS) that keep a ready link alive.
pub const HEARTBEAT_US: u64 = 1_000_000;
/// Interval between claim attempts while another session controls the robot.
pub const RECLAIM_US: u64 = 2_000_000;
/// Time allowed from socket open to a ready session before the socket is dropped.
pub const HANDSHAKE_TIMEOUT_US: u64 = 5_000_000;
/// Silence from the server (no datagram at all) after which a ready link drops the socket.
/// The server reports every second, so this is ten missed reports.
pub const IDLE_TIMEOUT_US: u64 = 10_000_000;

/// Configuration of a link.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkConfig {
    /// Access token (may be empty when the URL carries it).
    pub token: String,
    /// Display name of the operator.
    pub name: String,
    /// Robot to claim.
    pub robot_id: String,
}

/// Where the link is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// No socket; one will be opened at `reconnect_at`.
    Waiting,
    /// The shim is opening a socket.
    Connecting,
    /// Hello sent, waiting for Welcome.
    Handshake,
    /// Claim sent, waiting for the result.
    Claiming,
    /// The session is up and the robot is ours.
    Ready,
    /// The server refused us for good (bad token, version); no reconnects.
    Refused,
    /// The page said goodbye; no reconnects.
    Closed,
}

/// Something the page should know about.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkEvent {
    /// A message from the server (after session control is handled), received or fitted.
    Message(Message),
    /// The link became ready (`resumed`: the claim carried over from the last session).
    Ready {
        /// Whether the claim was resumed.
        resumed: bool,
    },
    /// The claim was refused.
    ClaimRefused(String),
    /// The server closed the session.
    Bye(ByeReason, String),
    /// The shim should close the socket (handshake or idle timeout, a protocol error).
    CloseSocket(String),
    /// A datagram failed validation and was dropped.
    BadFrame(FrameError),
    /// Commands waited for the link longer than [`PENDING_MAX_AGE_US`] and were dropped.
    Expired(usize),
}

/// Link figures for the page. Counters run over the link's whole life (all sockets).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LinkStatus {
    /// Phase name.
    pub phase: Option<Phase>,
    /// Whether the session is ready.
    pub connected: bool,
    /// Claimed robot, once granted.
    pub robot: Option<String>,
    /// This session controls the robot (granted claims may only watch while another
    /// session holds control).
    pub controller: bool,
    /// Server-reported link figures (latest `LinkStats`).
    pub server: Option<LinkStats>,
    /// Round trip of the last handshake, milliseconds.
    pub handshake_rtt_ms: Option<f32>,
    /// Sockets opened so far.
    pub connects: u32,
    /// Sessions resumed with the claim intact.
    pub resumes: u32,
    /// Datagrams sent.
    pub frames_out: u64,
    /// Datagrams received.
    pub frames_in: u64,
    /// Datagrams dropped as invalid (CRC, length, version, kind, payload).
    pub bad_frames: u64,
    /// Smoothed round-trip time the client's session measured on the current socket,
    /// milliseconds (`None` before the first ack).
    pub rtt_ms: Option<f32>,
    /// Frames the client sent again (reliable retransmissions, fit resends on NACK).
    pub retransmissions: u64,
    /// Samples from the server the client fitted across gaps.
    pub fitted: u64,
    /// Samples from the server that were skipped (gaps too long to fit).
    pub skipped: u64,
    /// Datagrams from the server dropped for a CRC mismatch.
    pub corrupt: u64,
    /// Duplicate or too-late frames and samples from the server dropped.
    pub duplicates: u64,
    /// The client's sending rate in its last link report, bits per second.
    pub wire_bps: Option<f32>,
}

/// Counters of the client's session, summed over closed sockets.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Totals {
    retransmissions: u64,
    fitted: u64,
    corrupt: u64,
    duplicates: u64,
}

impl Totals {
    fn of(s: &Session) -> Totals {
        let st = s.stats();
        Totals {
            retransmissions: st.retransmissions,
            fitted: st.fitted,
            corrupt: st.corrupt,
            duplicates: st.duplicates,
        }
    }

    fn plus(self, o: Totals) -> Totals {
        Totals {
            retransmissions: self.retransmissions + o.retransmissions,
            fitted: self.fitted + o.fitted,
            corrupt: self.corrupt + o.corrupt,
            duplicates: self.duplicates + o.duplicates,
        }
    }
}

/// The client end of the connection.
#[derive(Debug)]
pub struct Link {
    cfg: LinkConfig,
    phase: Phase,
    reconnect_at: u64,
    backoff: u64,
    opened_at: u64,
    last_in: u64,
    session_id: Option<u64>,
    robot: Option<String>,
    controller: bool,
    resuming: bool,
    last_claim: u64,
    session: Option<Session>,
    report_at: u64,
    report_bytes: u64,
    /// The page's own lateness the link reports ([`LinkStats::host_delay_ms`]), ms.
    host_delay_ms: f32,
    out: VecDeque<Vec<u8>>,
    /// Reliable messages waiting for a ready session, with the time each was queued.
    pending: VecDeque<(u8, Message, u64)>,
    events: VecDeque<LinkEvent>,
    status: LinkStatus,
    past: Totals,
}

fn reliable(ch: u8) -> bool {
    ch == channel::CONTROL || ch == channel::COMMAND
}

fn push_bounded(q: &mut VecDeque<(u8, Message, u64)>, ch: u8, msg: Message, now_us: u64) {
    if q.len() >= MAX_PENDING {
        q.pop_front();
    }
    q.push_back((ch, msg, now_us));
}

impl Link {
    /// A link that will connect at `now_us`.
    pub fn new(cfg: LinkConfig, now_us: u64) -> Self {
        Link {
            cfg,
            phase: Phase::Waiting,
            reconnect_at: now_us,
            backoff: BACKOFF_MIN_US,
            opened_at: 0,
            last_in: 0,
            session_id: None,
            robot: None,
            controller: false,
            resuming: false,
            last_claim: 0,
            session: None,
            report_at: 0,
            report_bytes: 0,
            host_delay_ms: 0.0,
            out: VecDeque::new(),
            pending: VecDeque::new(),
            events: VecDeque::new(),
            status: LinkStatus::default(),
            past: Totals::default(),
        }
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The session id from the last Welcome.
    pub fn session_id(&self) -> Option<u64> {
        self.session_id
    }

    /// Whether the shim should open a socket now. Moves to `Connecting` when it returns true.
    pub fn wants_socket(&mut self, now_us: u64) -> bool {
        if self.phase == Phase::Waiting && now_us >= self.reconnect_at {
            self.phase = Phase::Connecting;
            self.opened_at = now_us;
            return true;
        }
        false
    }

    /// The socket opened: start a fresh protocol session and say Hello in it (resuming the
    /// last session if there was one); the Hello is frame 0 of CONTROL.
    pub fn on_open(&mut self, now_us: u64) {
        self.retire_session();
        self.out.clear();
        let mut session = match Session::new(SessionConfig::live()) {
            Ok(s) => s,
            Err(e) => {
                // The live configuration is a constant the protocol crate checks in its
                // tests; should it ever be invalid, say so instead of retrying forever.
                self.phase = Phase::Refused;
                self.events.push_back(LinkEvent::CloseSocket(format!(
                    "session configuration: {e}"
                )));
                return;
            }
        };
        session.handle_timeout(Time(now_us));
        self.session = Some(session);
        self.phase = Phase::Handshake;
        self.opened_at = now_us;
        self.last_in = now_us;
        self.report_at = now_us;
        self.report_bytes = 0;
        self.status.connects += 1;
        let hello = Message::Hello(Hello {
            version: VERSION,
            role: Role::Operator,
            token: self.cfg.token.clone(),
            name: self.cfg.name.clone(),
            resume: self.session_id,
        });
        self.control(now_us, channel::CONTROL, hello);
        self.flush(now_us);
    }

    /// The socket closed (by either side): drop its session and schedule a reconnect with
    /// exponential backoff.
    pub fn on_close(&mut self, now_us: u64) {
        self.retire_session();
        self.out.clear();
        // The server's figures were of the session that ended: not shown while offline.
        self.status.server = None;
        if matches!(self.phase, Phase::Refused | Phase::Closed) {
            return;
        }
        self.controller = false;
        // A session that reached Ready resets the backoff; failures in a row double it.
        if self.phase == Phase::Ready {
            self.backoff = BACKOFF_MIN_US;
        }
        self.phase = Phase::Waiting;
        self.reconnect_at = now_us + self.backoff;
        self.backoff = (self.backoff * 2).min(BACKOFF_MAX_US);
    }

    /// When the next reconnect attempt is due, while waiting.
    pub fn reconnect_at(&self) -> Option<u64> {
        (self.phase == Phase::Waiting).then_some(self.reconnect_at)
    }

    /// Queues a message. Reliable channels (CONTROL, COMMAND) wait while the session is not
    /// ready, or while the session's send buffer is full; other channels go out only while
    /// ready and are dropped otherwise. Messages the session generates itself (acks, NACKs,
    /// heartbeats) and unknown channels are dropped.
    pub fn send(&mut self, now_us: u64, ch: u8, msg: Message) {
        if reliable(ch) {
            push_bounded(&mut self.pending, ch, msg, now_us);
            if self.phase == Phase::Ready {
                self.flush(now_us);
            }
        } else if self.phase == Phase::Ready {
            // Fit channels drop their oldest unsent sample and latest-wins channels replace
            // the unsent message when full, so only misuse is refused: nothing to keep.
            let _ = self.push(now_us, ch, msg);
            self.flush(now_us);
        }
    }

    /// Whether messages on HAND would go out now.
    pub fn is_ready(&self) -> bool {
        self.phase == Phase::Ready
    }

    /// Timers: the session's retransmissions and acks, link reports, claim retries, the
    /// handshake and idle deadlines. Call at least at [`Link::poll_timeout`] (calling more
    /// often, e.g. every animation frame, is fine).
    pub fn handle_timeout(&mut self, now_us: u64) {
        if let Some(s) = self.session.as_mut() {
            s.handle_timeout(Time(now_us));
        }
        match self.phase {
            Phase::Handshake | Phase::Claiming | Phase::Connecting
                if now_us.saturating_sub(self.opened_at) > HANDSHAKE_TIMEOUT_US =>
            {
                self.events
                    .push_back(LinkEvent::CloseSocket("handshake timed out".into()));
                self.on_close(now_us);
                return;
            }
            Phase::Ready if now_us.saturating_sub(self.last_in) > IDLE_TIMEOUT_US => {
                self.events.push_back(LinkEvent::CloseSocket(format!(
                    "nothing heard from the server for {} ms",
                    IDLE_TIMEOUT_US / 1000
                )));
                self.on_close(now_us);
                return;
            }
            Phase::Ready => {
                if !self.controller && now_us.saturating_sub(self.last_claim) >= RECLAIM_US {
                    self.send_claim(now_us);
                }
                if now_us.saturating_sub(self.report_at) >= HEARTBEAT_US {
                    self.report(now_us);
                }
            }
            _ => {}
        }
        self.flush(now_us);
    }

    /// The next time [`Link::handle_timeout`] has work to do (the session's timers, the
    /// link report, a claim retry, the handshake or idle deadline), or, while waiting, when
    /// [`Link::wants_socket`] will say yes. `None` when nothing is scheduled.
    pub fn poll_timeout(&self) -> Option<u64> {
        let mut best = self
            .session
            .as_ref()
            .and_then(Session::poll_timeout)
            .map(Time::as_us);
        let mut at = |t: u64| best = Some(best.map_or(t, |b| b.min(t)));
        match self.phase {
            Phase::Waiting => at(self.reconnect_at),
            Phase::Connecting | Phase::Handshake | Phase::Claiming => {
                at(self.opened_at.saturating_add(HANDSHAKE_TIMEOUT_US + 1));
            }
            Phase::Ready => {
                at(self.report_at.saturating_add(HEARTBEAT_US));
                at(self.last_in.saturating_add(IDLE_TIMEOUT_US + 1));
                if !self.controller {
                    at(self.last_claim.saturating_add(RECLAIM_US));
                }
            }
            Phase::Refused | Phase::Closed => {}
        }
        best
    }

    /// One binary WebSocket message from the server: one datagram of the session.
    pub fn on_bytes(&mut self, now_us: u64, bytes: &[u8]) {
        let Some(s) = self.session.as_mut() else {
            // No session (the socket was already given up): nothing to feed.
            return;
        };
        s.handle_input(Time(now_us), bytes);
        self.status.frames_in += 1;
        self.last_in = now_us;
        self.flush(now_us);
    }

    fn on_event(&mut self, now_us: u64, ev: Event) {
        match ev {
            Event::Message { message, .. } | Event::Fitted { message, .. } => {
                self.on_message(now_us, message);
            }
            Event::Skipped { count, .. } => self.status.skipped += u64::from(count),
            Event::Corrupt { error } => {
                self.status.bad_frames += 1;
                self.events.push_back(LinkEvent::BadFrame(error));
            }
        }
    }

    fn on_message(&mut self, now_us: u64, message: Message) {
        match message {
            Message::Welcome(w) if self.phase == Phase::Handshake => {
                self.status.handshake_rtt_ms =
                    Some(now_us.saturating_sub(self.opened_at) as f32 / 1000.0);
                // Welcome names the robot when a resumed session still holds its claim. The
                // claim is confirmed anyway (claiming again is idempotent for the holder), so
                // a stale answer cannot leave the page believing it controls the robot.
                self.resuming = self.session_id.is_some()
                    && w.robot.as_deref() == Some(self.cfg.robot_id.as_str());
                if self.resuming {
                    self.status.resumes += 1;
                }
                self.session_id = Some(w.session_id);
                self.phase = Phase::Claiming;
                self.send_claim(now_us);
            }
            Message::ClaimResult(r) if self.phase == Phase::Ready => {
                self.controller = r.granted && r.controller;
                self.events
                    .push_back(LinkEvent::Message(Message::ClaimResult(r)));
            }
            Message::ClaimResult(r) if self.phase == Phase::Claiming => {
                let resumed = self.resuming;
                self.robot = Some(r.robot_id.clone());
                self.become_ready(now_us, resumed);
                // Refused or watch-only: stay connected (state still flows) and claim again
                // every RECLAIM_US.
                self.controller = r.granted && r.controller;
                if !r.granted {
                    self.events
                        .push_back(LinkEvent::ClaimRefused(r.reason.clone()));
                }
                self.events
                    .push_back(LinkEvent::Message(Message::ClaimResult(r)));
            }
            Message::Bye { reason, text } => {
                let permanent = matches!(reason, ByeReason::BadToken | ByeReason::BadVersion);
                self.events.push_back(LinkEvent::Bye(reason, text.clone()));
                if permanent {
                    self.phase = Phase::Refused;
                    self.events.push_back(LinkEvent::CloseSocket(text));
                } else {
                    if matches!(reason, ByeReason::UnknownRobot) {
                        self.session_id = None;
                    }
                    self.events.push_back(LinkEvent::CloseSocket(text));
                    self.on_close(now_us);
                }
            }
            Message::LinkStats(s) => {
                self.status.server = Some(s);
                self.events
                    .push_back(LinkEvent::Message(Message::LinkStats(s)));
            }
            m => self.events.push_back(LinkEvent::Message(m)),
        }
    }

    fn send_claim(&mut self, now_us: u64) {
        self.last_claim = now_us;
        let claim = Message::Claim(Claim {
            robot_id: self.cfg.robot_id.clone(),
            watch: false,
        });
        self.control(now_us, channel::CONTROL, claim);
    }

    /// How late the page has been handling what it receives, at most over its last few
    /// seconds (ms): reported to the server with the link figures, whose RTT includes it.
    pub fn set_host_delay_ms(&mut self, ms: f32) {
        self.host_delay_ms = if ms.is_finite() { ms.max(0.0) } else { 0.0 };
    }

    /// The link report: the session's figures, with the bytes sent since the last report
    /// as the wire rate.
    fn report(&mut self, now_us: u64) {
        let Some(s) = self.session.as_ref() else {
            return;
        };
        let elapsed = now_us.saturating_sub(self.report_at).max(1);
        let wire_bps = (self.report_bytes as f64 * 8.0 * 1e6 / elapsed as f64) as f32;
        let stats = LinkStats {
            host_delay_ms: self.host_delay_ms,
            ..s.link_stats(wire_bps)
        };
        self.report_at = now_us;
        self.report_bytes = 0;
        self.status.wire_bps = Some(wire_bps);
        self.control(now_us, channel::STATS, Message::LinkStats(stats));
    }

    /// The page is going away: say Bye so the server releases the claim now rather than
    /// after its resume grace. No reconnects afterwards.
    pub fn goodbye(&mut self, now_us: u64) {
        if matches!(
            self.phase,
            Phase::Handshake | Phase::Claiming | Phase::Ready
        ) {
            let bye = Message::Bye {
                reason: ByeReason::Normal,
                text: "page closed".into(),
            };
            self.control(now_us, channel::CONTROL, bye);
            self.flush(now_us);
        }
        self.phase = Phase::Closed;
    }

    fn become_ready(&mut self, now_us: u64, resumed: bool) {
        self.phase = Phase::Ready;
        self.controller = true;
        self.robot = Some(self.cfg.robot_id.clone());
        self.backoff = BACKOFF_MIN_US;
        self.last_in = now_us;
        self.events.push_back(LinkEvent::Ready { resumed });
    }

    /// Hands one message to the session (timestamped `now_us`).
    fn push(&mut self, now_us: u64, ch: u8, msg: Message) -> Result<(), SendError> {
        let Some(s) = self.session.as_mut() else {
            return Ok(());
        };
        s.handle_timeout(Time(now_us));
        s.send(ch, msg)
    }

    /// Hands a message of the link's own (Hello, Claim, Bye, link report) to the session.
    /// A refusal means the server has stopped acknowledging (a full CONTROL buffer): the
    /// socket is given up and a fresh one started.
    fn control(&mut self, now_us: u64, ch: u8, msg: Message) {
        if let Err(e) = self.push(now_us, ch, msg) {
            self.events.push_back(LinkEvent::CloseSocket(format!(
                "session refused a message: {e}"
            )));
            self.on_close(now_us);
        }
    }

    /// Moves waiting reliable messages into a ready session, in order, until its buffer is
    /// full.
    fn flush_pending(&mut self, now_us: u64) {
        if self.phase != Phase::Ready {
            return;
        }
        let before = self.pending.len();
        self.pending
            .retain(|(_, m, at)| now_us.saturating_sub(*at) <= PENDING_MAX_AGE_US || stops(m));
        let expired = before - self.pending.len();
        if expired > 0 {
            self.events.push_back(LinkEvent::Expired(expired));
        }
        while let Some((ch, m, _)) = self.pending.front() {
            match self.push(now_us, *ch, m.clone()) {
                Err(SendError::Backpressure { .. }) => break,
                // Sent, or refused for good (misuse of a reserved kind): either way done.
                Ok(()) | Err(_) => {
                    self.pending.pop_front();
                }
            }
        }
    }

    /// Drains the session: events first (they may answer, e.g. Welcome -> Claim), then
    /// waiting messages, then every datagram it wants to send.
    fn flush(&mut self, now_us: u64) {
        while let Some(ev) = self.session.as_mut().and_then(Session::poll_event) {
            self.on_event(now_us, ev);
        }
        self.flush_pending(now_us);
        let Some(s) = self.session.as_mut() else {
            return;
        };
        while let Some(b) = s.poll_transmit(Time(now_us)) {
            self.status.frames_out += 1;
            self.report_bytes += b.len() as u64;
            self.out.push_back(b);
        }
    }

    fn retire_session(&mut self) {
        if let Some(s) = self.session.take() {
            self.past = self.past.plus(Totals::of(&s));
        }
    }

    /// The next datagram to send on the socket (one WebSocket binary message).
    pub fn poll_transmit(&mut self) -> Option<Vec<u8>> {
        self.out.pop_front()
    }

    /// The next event for the page.
    pub fn poll_event(&mut self) -> Option<LinkEvent> {
        self.events.pop_front()
    }

    /// The session's smoothed round-trip time (microseconds), once measured.
    pub fn srtt_us(&self) -> Option<u64> {
        self.session.as_ref().and_then(Session::srtt_us)
    }

    /// Figures for the page.
    pub fn status(&self) -> LinkStatus {
        let totals = self
            .session
            .as_ref()
            .map_or(self.past, |s| self.past.plus(Totals::of(s)));
        LinkStatus {
            phase: Some(self.phase),
            connected: self.phase == Phase::Ready,
            robot: self.robot.clone().filter(|_| self.phase == Phase::Ready),
            controller: self.controller && self.phase == Phase::Ready,
            rtt_ms: self
                .session
                .as_ref()
                .and_then(Session::srtt_us)
                .map(|us| us as f32 / 1000.0),
            retransmissions: totals.retransmissions,
            fitted: totals.fitted,
            corrupt: totals.corrupt,
            duplicates: totals.duplicates,
            ..self.status.clone()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use farhand_protocol::Frame;
    use farhand_protocol::message::{
        ClaimResult, Hand, HandFrame, Pose, RobotState, SpeechText, StatusFlags, TranscriptSource,
        Welcome,
    };

    fn cfg() -> LinkConfig {
        LinkConfig {
            token: "t0k".into(),
            name: "op".into(),
            robot_id: "sim-1".into(),
        }
    }

    /// The server's end of one socket: a protocol session of its own.
    struct Server {
        s: Session,
    }

    impl Server {
        fn new() -> Server {
            Server {
                s: Session::new(SessionConfig::live()).unwrap(),
            }
        }

        /// Every datagram the client queued reaches the server; returns what it delivered.
        fn recv(&mut self, now: u64, link: &mut Link) -> Vec<(u8, u32, Message)> {
            while let Some(b) = link.poll_transmit() {
                self.s.handle_input(Time(now), &b);
            }
            self.events()
        }

        fn events(&mut self) -> Vec<(u8, u32, Message)> {
            std::iter::from_fn(|| self.s.poll_event())
                .filter_map(|e| match e {
                    Event::Message {
                        channel,
                        seq,
                        message,
                    } => Some((channel, seq, message)),
                    _ => None,
                })
                .collect()
        }

        /// The server's pending datagrams (answers, acks) reach the client.
        fn deliver(&mut self, now: u64, link: &mut Link) {
            self.s.handle_timeout(Time(now));
            while let Some(b) = self.s.poll_transmit(Time(now)) {
                link.on_bytes(now, &b);
            }
        }

        fn send(&mut self, now: u64, link: &mut Link, ch: u8, m: Message) {
            self.s.handle_timeout(Time(now));
            self.s.send(ch, m).unwrap();
            self.deliver(now, link);
        }
    }

    fn messages(got: &[(u8, u32, Message)]) -> Vec<&Message> {
        got.iter().map(|g| &g.2).collect()
    }

    fn welcome(id: u64, robot: Option<&str>) -> Message {
        Message::Welcome(Welcome {
            version: 1,
            session_id: id,
            server_time_us: 5,
            robot: robot.map(str::to_owned),
        })
    }

    fn claim_result(granted: bool, controller: bool) -> Message {
        Message::ClaimResult(ClaimResult {
            robot_id: "sim-1".into(),
            granted,
            controller,
            reason: if controller {
                String::new()
            } else {
                "controlled by session 2".into()
            },
        })
    }

    fn granted() -> Message {
        claim_result(true, true)
    }

    fn typed(text: &str) -> Message {
        Message::SpeechText(SpeechText {
            time_us: 1,
            text: text.into(),
            is_final: true,
            source: TranscriptSource::Typed,
            confidence: 1.0,
        })
    }

    fn state(k: u64) -> Message {
        Message::RobotState(RobotState {
            time_us: k,
            joints: vec![0.0; 6],
            ee: Pose {
                position: [0.4, 0.0, 0.3],
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
            gripper: 0.0,
            flags: StatusFlags::default(),
        })
    }

    fn is_claim(m: &Message) -> bool {
        matches!(m, Message::Claim(c) if c.robot_id == "sim-1")
    }

    /// Opens a socket at `now` and runs the handshake to Ready against a fresh server.
    fn connect(link: &mut Link, now: u64, id: u64) -> Server {
        assert!(link.wants_socket(now));
        link.on_open(now);
        let mut srv = Server::new();
        let got = srv.recv(now, link);
        assert!(matches!(got[0].2, Message::Hello(_)), "{got:?}");
        srv.send(now + 1000, link, channel::CONTROL, welcome(id, None));
        let got = srv.recv(now + 1000, link);
        assert!(messages(&got).iter().any(|m| is_claim(m)), "{got:?}");
        srv.send(now + 2000, link, channel::CONTROL, granted());
        assert_eq!(link.phase(), Phase::Ready);
        srv
    }

    #[test]
    fn the_live_configuration_is_valid() {
        assert!(SessionConfig::live().check().is_ok());
    }

    #[test]
    fn first_datagram_is_the_hello_on_control_seq_0() {
        let mut link = Link::new(cfg(), 0);
        assert!(link.wants_socket(0));
        assert!(!link.wants_socket(1), "one socket at a time");
        link.on_open(10);
        let b = link.poll_transmit().expect("the hello");
        let f = Frame::decode(&b).expect("a plain, valid frame");
        assert_eq!((f.channel, f.seq), (channel::CONTROL, 0));
        let Message::Hello(h) = &f.message else {
            panic!("expected hello, got {:?}", f.message)
        };
        assert_eq!(
            (h.token.as_str(), h.role, h.resume, h.version),
            ("t0k", Role::Operator, None, VERSION)
        );
        assert_eq!(link.poll_transmit(), None, "nothing before the Welcome");
        assert_eq!(link.phase(), Phase::Handshake);
    }

    #[test]
    fn handshake_and_claim_reach_ready() {
        let mut link = Link::new(cfg(), 0);
        assert!(link.wants_socket(0));
        link.on_open(10);
        let mut srv = Server::new();
        let got = srv.recv(10, &mut link);
        assert_eq!(got.len(), 1);
        assert_eq!((got[0].0, got[0].1), (channel::CONTROL, 0));
        srv.send(1_010, &mut link, channel::CONTROL, welcome(42, None));
        assert_eq!(link.phase(), Phase::Claiming);
        assert_eq!(link.session_id(), Some(42));
        let got = srv.recv(1_010, &mut link);
        assert_eq!(got.len(), 1, "{got:?}");
        assert_eq!((got[0].0, got[0].1), (channel::CONTROL, 1));
        assert!(is_claim(&got[0].2));
        srv.send(2_010, &mut link, channel::CONTROL, granted());
        assert_eq!(link.phase(), Phase::Ready);
        let st = link.status();
        assert!(st.connected && st.controller);
        assert_eq!(st.robot.as_deref(), Some("sim-1"));
        assert_eq!(st.handshake_rtt_ms, Some(1.0));
        assert_eq!(
            st.rtt_ms,
            Some(1.0),
            "the Welcome acked the Hello after 1 ms"
        );
        assert_eq!(st.connects, 1);
        assert!(matches!(
            link.poll_event(),
            Some(LinkEvent::Ready { resumed: false })
        ));
        // The server's session learns the round trip from the client's acks.
        srv.recv(2_500, &mut link);
        link.handle_timeout(20_000);
        srv.recv(20_000, &mut link);
        assert!(
            srv.s.srtt_us().is_some(),
            "the client acked the server's frames"
        );
    }

    #[test]
    fn a_lost_reliable_message_is_retransmitted_after_the_rto() {
        let mut link = Link::new(cfg(), 0);
        let mut srv = connect(&mut link, 0, 1);
        srv.recv(3_000, &mut link);
        let t = 10_000;
        link.send(t, channel::COMMAND, typed("move 10 cm left"));
        let first = link.poll_transmit().expect("the command goes out at once");
        assert_eq!(
            Frame::decode(&first).unwrap().message,
            typed("move 10 cm left")
        );
        // ... and is lost. Nothing is resent before the minimum RTO.
        link.handle_timeout(t + 50_000);
        assert!(srv.recv(t + 50_000, &mut link).is_empty());
        assert_eq!(link.status().retransmissions, 0);
        let due = link
            .poll_timeout()
            .expect("the retransmission timer is armed");
        assert!(due > t + 50_000 && due <= t + 1_000_000, "{due}");
        let mut got = Vec::new();
        let mut now = t + 50_000;
        while now < t + 2_000_000 && got.is_empty() {
            now += 10_000;
            link.handle_timeout(now);
            got = srv.recv(now, &mut link);
        }
        assert_eq!(messages(&got), vec![&typed("move 10 cm left")]);
        assert_eq!(got[0].0, channel::COMMAND);
        assert!(now >= due, "resent at {now}, timer due at {due}");
        assert_eq!(link.status().retransmissions, 1);
        // Once acknowledged it is never sent again.
        srv.deliver(now + 1_000, &mut link);
        for k in 1..50 {
            link.handle_timeout(now + k * 100_000);
            let again = srv.recv(now + k * 100_000, &mut link);
            assert!(
                again.iter().all(|g| !matches!(g.2, Message::SpeechText(_))),
                "{again:?}"
            );
            srv.deliver(now + k * 100_000 + 1_000, &mut link);
        }
        assert_eq!(link.status().retransmissions, 1);
    }

    #[test]
    fn a_lost_welcome_is_resent_by_the_server_session() {
        let mut link = Link::new(cfg(), 0);
        link.wants_socket(0);
        link.on_open(0);
        let mut srv = Server::new();
        srv.recv(0, &mut link);
        srv.s.send(channel::CONTROL, welcome(9, None)).unwrap();
        assert!(srv.s.poll_transmit(Time(1_000)).is_some(), "lost");
        let mut now = 1_000;
        while link.phase() == Phase::Handshake && now < 3_000_000 {
            now += 50_000;
            srv.deliver(now, &mut link);
        }
        assert_eq!(
            link.phase(),
            Phase::Claiming,
            "Welcome arrived at last ({now} us)"
        );
    }

    #[test]
    fn reliable_messages_wait_for_the_session_hand_frames_do_not() {
        let mut link = Link::new(cfg(), 0);
        link.send(0, channel::COMMAND, typed("move 10 cm left"));
        link.send(0, channel::HAND, typed("not a hand frame, dropped anyway"));
        let mut srv = connect(&mut link, 0, 1);
        let got = srv.recv(3_000, &mut link);
        assert_eq!(got.len(), 1, "only the queued command: {got:?}");
        assert_eq!((got[0].0, got[0].1), (channel::COMMAND, 0));
        assert_eq!(got[0].2, typed("move 10 cm left"));
        link.send(5_000, channel::COMMAND, typed("stop"));
        let got = srv.recv(5_000, &mut link);
        assert_eq!((got[0].0, got[0].1), (channel::COMMAND, 1));
    }

    #[test]
    fn pending_queue_is_bounded() {
        let mut link = Link::new(cfg(), 0);
        for i in 0..(MAX_PENDING + 10) {
            link.send(0, channel::COMMAND, typed(&format!("c{i}")));
        }
        let mut srv = connect(&mut link, 0, 1);
        // The session keeps at most a window of frames in flight; acks release the rest.
        let mut got = srv.recv(3_000, &mut link);
        assert!(!got.is_empty() && got.len() < MAX_PENDING, "{}", got.len());
        for k in 1..10 {
            srv.deliver(3_000 + k * 20_000, &mut link);
            got.extend(srv.recv(3_000 + k * 20_000, &mut link));
        }
        assert_eq!(got.len(), MAX_PENDING);
        assert_eq!(link.status().retransmissions, 0);
        assert_eq!(got[0].2, typed("c10"), "oldest dropped first");
        assert_eq!(
            got[MAX_PENDING - 1].2,
            typed(&format!("c{}", MAX_PENDING + 9))
        );
    }

    #[test]
    fn reconnect_backs_off_and_resumes_the_claim() {
        let mut link = Link::new(cfg(), 0);
        connect(&mut link, 0, 7);
        link.on_close(1_000_000);
        assert_eq!(
            link.poll_transmit(),
            None,
            "a closed socket's queue is dropped"
        );
        assert_eq!(link.reconnect_at(), Some(1_000_000 + BACKOFF_MIN_US));
        assert_eq!(link.poll_timeout(), Some(1_000_000 + BACKOFF_MIN_US));
        assert!(!link.wants_socket(1_000_000 + BACKOFF_MIN_US - 1));
        // First attempt fails before the socket opens: the delay doubles.
        assert!(link.wants_socket(1_000_000 + BACKOFF_MIN_US));
        link.on_close(1_300_000);
        assert_eq!(link.reconnect_at(), Some(1_300_000 + 2 * BACKOFF_MIN_US));
        let t = 1_300_000 + 2 * BACKOFF_MIN_US;
        assert!(link.wants_socket(t));
        link.on_open(t);
        let hello = link.poll_transmit().unwrap();
        let f = Frame::decode(&hello).unwrap();
        assert_eq!((f.channel, f.seq), (channel::CONTROL, 0), "a fresh session");
        let Message::Hello(h) = &f.message else {
            panic!("{:?}", f.message)
        };
        assert_eq!(h.resume, Some(7));
        let mut srv = Server::new();
        srv.s.handle_input(Time(t), &hello);
        assert!(matches!(&srv.events()[..], [(0, 0, Message::Hello(_))]));
        srv.send(
            t + 500,
            &mut link,
            channel::CONTROL,
            welcome(7, Some("sim-1")),
        );
        assert_eq!(link.status().resumes, 1);
        assert_eq!(link.phase(), Phase::Claiming, "the claim is confirmed");
        assert!(is_claim(&srv.recv(t + 500, &mut link)[0].2));
        srv.send(t + 600, &mut link, channel::CONTROL, granted());
        assert_eq!(link.phase(), Phase::Ready);
        assert!(link.status().controller);
        assert_eq!(link.status().connects, 2);
        let evs: Vec<_> = std::iter::from_fn(|| link.poll_event()).collect();
        assert!(evs.contains(&LinkEvent::Ready { resumed: true }), "{evs:?}");
        assert!(matches!(
            evs.last(),
            Some(LinkEvent::Message(Message::ClaimResult(_)))
        ));
        // Ready again: the next failure starts from the minimum delay.
        link.on_close(t + 1_000);
        assert_eq!(link.reconnect_at(), Some(t + 1_000 + BACKOFF_MIN_US));
    }

    #[test]
    fn commands_typed_while_down_go_into_the_next_session() {
        let mut link = Link::new(cfg(), 0);
        connect(&mut link, 0, 7);
        link.on_close(100_000);
        link.send(150_000, channel::COMMAND, typed("stop"));
        link.send(150_000, channel::HAND, typed("dropped while down"));
        let t = link.reconnect_at().unwrap();
        let mut srv = connect(&mut link, t, 7);
        let got = srv.recv(t + 3_000, &mut link);
        assert_eq!(messages(&got), vec![&typed("stop")]);
        assert_eq!((got[0].0, got[0].1), (channel::COMMAND, 0));
    }

    #[test]
    fn commands_that_waited_too_long_for_the_link_are_dropped_not_sent() {
        let mut link = Link::new(cfg(), 0);
        connect(&mut link, 0, 7);
        link.on_close(100_000);
        link.send(150_000, channel::COMMAND, typed("move 10 cm left"));
        link.send(150_000, channel::COMMAND, typed("Stop!"));
        let late = 150_000 + PENDING_MAX_AGE_US;
        link.send(
            late - 1_000_000,
            channel::COMMAND,
            typed("open the gripper"),
        );
        // The link comes back after the first waited longer than the limit.
        let mut srv = connect(&mut link, late + 1, 7);
        let got = srv.recv(late + 3_000, &mut link);
        // A stop is sent however long it waited.
        assert_eq!(
            messages(&got),
            vec![&typed("Stop!"), &typed("open the gripper")]
        );
        assert!(
            std::iter::from_fn(|| link.poll_event()).any(|e| e == LinkEvent::Expired(1)),
            "the page is told"
        );
    }

    #[test]
    fn refused_claim_stays_connected_and_retries() {
        let mut link = Link::new(cfg(), 0);
        link.wants_socket(0);
        link.on_open(0);
        let mut srv = Server::new();
        srv.recv(0, &mut link);
        srv.send(1, &mut link, channel::CONTROL, welcome(5, None));
        srv.recv(1, &mut link);
        let no = Message::ClaimResult(ClaimResult {
            robot_id: "sim-1".into(),
            granted: false,
            controller: false,
            reason: "held by session 3".into(),
        });
        srv.send(2, &mut link, channel::CONTROL, no);
        srv.recv(2, &mut link);
        assert!(link.status().connected && !link.status().controller);
        assert!(
            std::iter::from_fn(|| link.poll_event())
                .any(|e| matches!(e, LinkEvent::ClaimRefused(_)))
        );
        // Driven by its timer alone: the ack of the claim result, link reports every
        // second, then the claim retry.
        let mut claims_at = Vec::new();
        let mut timers = Vec::new();
        // The claim went out with the Welcome at 1 us.
        let retry = 1 + RECLAIM_US;
        while let Some(t) = link.poll_timeout().filter(|t| *t <= retry) {
            timers.push(t);
            link.handle_timeout(t);
            let got = srv.recv(t, &mut link);
            if got.iter().any(|g| is_claim(&g.2)) {
                claims_at.push(t);
            }
            assert!(timers.len() < 20, "{timers:?}");
        }
        assert_eq!(claims_at, vec![retry], "timers {timers:?}");
        assert!(timers.contains(&HEARTBEAT_US), "{timers:?}");
    }

    #[test]
    fn backoff_is_capped() {
        let mut link = Link::new(cfg(), 0);
        let mut now = 0;
        for _ in 0..20 {
            now = link.reconnect_at().unwrap();
            assert!(link.wants_socket(now));
            link.on_close(now);
        }
        assert_eq!(link.reconnect_at(), Some(now + BACKOFF_MAX_US));
    }

    #[test]
    fn new_session_without_the_robot_claims_again() {
        let mut link = Link::new(cfg(), 0);
        connect(&mut link, 0, 7);
        link.on_close(10_000);
        let t = link.reconnect_at().unwrap();
        link.wants_socket(t);
        link.on_open(t);
        let mut srv = Server::new();
        srv.recv(t, &mut link);
        srv.send(t + 1, &mut link, channel::CONTROL, welcome(8, None));
        assert_eq!(link.phase(), Phase::Claiming);
        assert_eq!(link.status().resumes, 0);
        assert!(is_claim(&srv.recv(t + 1, &mut link)[0].2));
        while link.poll_event().is_some() {}
        srv.send(t + 2, &mut link, channel::CONTROL, granted());
        assert_eq!(link.poll_event(), Some(LinkEvent::Ready { resumed: false }));
        assert_eq!(link.session_id(), Some(8));
    }

    #[test]
    fn bad_token_stops_reconnecting() {
        let mut link = Link::new(cfg(), 0);
        link.wants_socket(0);
        link.on_open(0);
        let mut srv = Server::new();
        srv.recv(0, &mut link);
        let bye = Message::Bye {
            reason: ByeReason::BadToken,
            text: "wrong token".into(),
        };
        srv.send(5, &mut link, channel::CONTROL, bye);
        let evs: Vec<_> = std::iter::from_fn(|| link.poll_event()).collect();
        assert!(evs.contains(&LinkEvent::CloseSocket("wrong token".into())));
        link.on_close(6);
        assert_eq!(link.phase(), Phase::Refused);
        assert_eq!(link.reconnect_at(), None);
        assert!(!link.wants_socket(u64::MAX));
    }

    #[test]
    fn a_bye_in_session_closes_and_reconnects() {
        let mut link = Link::new(cfg(), 0);
        let mut srv = connect(&mut link, 0, 3);
        let bye = Message::Bye {
            reason: ByeReason::Timeout,
            text: "idle".into(),
        };
        srv.send(50_000, &mut link, channel::CONTROL, bye);
        assert_eq!(link.phase(), Phase::Waiting);
        assert_eq!(link.reconnect_at(), Some(50_000 + BACKOFF_MIN_US));
        assert!(
            std::iter::from_fn(|| link.poll_event())
                .any(|e| e == LinkEvent::CloseSocket("idle".into()))
        );
    }

    #[test]
    fn handshake_timeout_closes_and_retries() {
        let mut link = Link::new(cfg(), 0);
        link.wants_socket(0);
        link.on_open(0);
        link.handle_timeout(HANDSHAKE_TIMEOUT_US);
        assert_eq!(link.phase(), Phase::Handshake);
        link.handle_timeout(HANDSHAKE_TIMEOUT_US + 1);
        assert!(matches!(link.poll_event(), Some(LinkEvent::CloseSocket(_))));
        assert_eq!(link.phase(), Phase::Waiting);
    }

    #[test]
    fn a_silent_server_is_given_up_after_the_idle_timeout() {
        let mut link = Link::new(cfg(), 0);
        let mut srv = connect(&mut link, 0, 1);
        while link.poll_event().is_some() {}
        // Robot state keeps the link alive.
        let mut now = 2_000;
        for k in 0..20 {
            now += 900_000;
            srv.send(now, &mut link, channel::STATE, state(k));
            link.handle_timeout(now);
            srv.recv(now, &mut link);
        }
        assert_eq!(link.phase(), Phase::Ready);
        let last = now;
        link.handle_timeout(last + IDLE_TIMEOUT_US);
        assert_eq!(link.phase(), Phase::Ready);
        link.handle_timeout(last + IDLE_TIMEOUT_US + 1);
        assert_eq!(link.phase(), Phase::Waiting);
        assert!(
            std::iter::from_fn(|| link.poll_event())
                .any(|e| matches!(e, LinkEvent::CloseSocket(_)))
        );
    }

    #[test]
    fn watching_session_reclaims_until_it_controls() {
        let mut link = Link::new(cfg(), 0);
        link.wants_socket(0);
        link.on_open(0);
        let mut srv = Server::new();
        srv.recv(0, &mut link);
        srv.send(1, &mut link, channel::CONTROL, welcome(5, None));
        srv.recv(1, &mut link);
        srv.send(2, &mut link, channel::CONTROL, claim_result(true, false));
        srv.recv(2, &mut link);
        assert!(link.status().connected && !link.status().controller);
        let claims = |got: Vec<(u8, u32, Message)>| got.iter().filter(|g| is_claim(&g.2)).count();
        link.handle_timeout(RECLAIM_US / 2);
        assert_eq!(claims(srv.recv(RECLAIM_US / 2, &mut link)), 0);
        link.handle_timeout(RECLAIM_US + 1);
        assert_eq!(claims(srv.recv(RECLAIM_US + 1, &mut link)), 1);
        srv.send(RECLAIM_US + 5, &mut link, channel::CONTROL, granted());
        assert!(link.status().controller);
        for k in 2..8 {
            link.handle_timeout(k * RECLAIM_US);
            assert_eq!(claims(srv.recv(k * RECLAIM_US, &mut link)), 0);
        }
    }

    #[test]
    fn goodbye_says_bye_and_stops_reconnecting() {
        let mut link = Link::new(cfg(), 0);
        let mut srv = connect(&mut link, 0, 1);
        srv.recv(3_000, &mut link);
        link.goodbye(10_000);
        let got = srv.recv(10_000, &mut link);
        assert_eq!(got.len(), 1, "{got:?}");
        assert_eq!(got[0].0, channel::CONTROL);
        assert!(matches!(
            got[0].2,
            Message::Bye {
                reason: ByeReason::Normal,
                ..
            }
        ));
        assert_eq!(link.phase(), Phase::Closed);
        link.on_close(11_000);
        assert_eq!(link.reconnect_at(), None);
        assert!(!link.wants_socket(u64::MAX));
    }

    #[test]
    fn garbage_is_counted_not_delivered() {
        let mut link = Link::new(cfg(), 0);
        let mut srv = connect(&mut link, 0, 1);
        while link.poll_event().is_some() {}
        srv.s.send(channel::STATE, state(1)).unwrap();
        let mut b = srv.s.poll_transmit(Time(10_000)).unwrap();
        let n = b.len();
        b[n - 3] ^= 0x40;
        link.on_bytes(10_000, &b);
        link.on_bytes(10_000, &[1, 2, 3]);
        let st = link.status();
        assert_eq!(st.bad_frames, 2);
        assert_eq!(st.corrupt, 1, "one CRC failure, one too short");
        assert_eq!(
            st.frames_in, 4,
            "welcome, claim result and the two bad ones"
        );
        let evs: Vec<_> = std::iter::from_fn(|| link.poll_event()).collect();
        assert_eq!(evs.len(), 2);
        assert!(evs.iter().all(|e| matches!(e, LinkEvent::BadFrame(_))));
        // The next good one is delivered.
        srv.send(20_000, &mut link, channel::STATE, state(2));
        assert!(matches!(
            link.poll_event(),
            Some(LinkEvent::Message(Message::RobotState(s))) if s.time_us == 2
        ));
    }

    #[test]
    fn link_stats_go_out_on_stats_every_second_while_ready() {
        let mut link = Link::new(cfg(), 0);
        let mut srv = connect(&mut link, 0, 1);
        srv.recv(2_000, &mut link);
        let mut reports = Vec::new();
        let mut now = 2_000;
        while now < 5_500_000 {
            now += 50_000;
            link.handle_timeout(now);
            for (ch, _, m) in srv.recv(now, &mut link) {
                if let Message::LinkStats(s) = m {
                    assert_eq!(ch, channel::STATS);
                    reports.push((now, s));
                }
            }
            srv.deliver(now + 2_000, &mut link);
        }
        assert_eq!(reports.len(), 5, "{reports:?}");
        for w in reports.windows(2) {
            assert_eq!(w[1].0 - w[0].0, HEARTBEAT_US);
        }
        let (_, last) = reports.last().unwrap();
        assert!(last.rtt_ms > 0.0, "{last:?}");
        assert!(last.wire_bps > 0.0, "{last:?}");
        assert_eq!(link.status().wire_bps, Some(last.wire_bps));
        // The server's report is shown as the server's.
        let theirs = LinkStats {
            rtt_ms: 12.5,
            loss: 0.01,
            wire_bps: 9_000.0,
            fitted: 3,
            retransmitted: 1,
            corrupt: 0,
            host_delay_ms: 0.0,
        };
        srv.send(
            now + 10_000,
            &mut link,
            channel::STATS,
            Message::LinkStats(theirs),
        );
        assert_eq!(link.status().server, Some(theirs));
        // No reports while not ready.
        link.on_close(now + 20_000);
        link.handle_timeout(now + 5_000_000);
        assert_eq!(link.poll_transmit(), None);
    }

    #[test]
    fn hand_frames_go_on_their_hands_channels() {
        let mut link = Link::new(cfg(), 0);
        let mut srv = connect(&mut link, 0, 1);
        srv.recv(2_000, &mut link);
        let hand = |hand, k: u64| {
            Message::HandFrame(HandFrame {
                hand,
                time_us: 10_000 + k * 16_667,
                confidence: 1.0,
                palm: Pose {
                    position: [0.1 * k as f32, 1.0, -0.4],
                    orientation: [0.0, 0.0, 0.0, 1.0],
                },
                joints: None,
            })
        };
        for k in 0..5 {
            link.send(10_000 + k * 16_667, channel::HAND, hand(Hand::Right, k));
            link.send(10_000 + k * 16_667, channel::HAND_LEFT, hand(Hand::Left, k));
        }
        let got = srv.recv(100_000, &mut link);
        let on = |ch| {
            got.iter()
                .filter(|g| g.0 == ch)
                .map(|g| match &g.2 {
                    Message::HandFrame(h) => (g.1, h.hand),
                    m => panic!("{m:?}"),
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(
            on(channel::HAND),
            (0..5).map(|k| (k, Hand::Right)).collect::<Vec<_>>()
        );
        assert_eq!(
            on(channel::HAND_LEFT),
            (0..5).map(|k| (k, Hand::Left)).collect::<Vec<_>>()
        );
    }

    #[test]
    fn status_keeps_its_field_names() {
        let mut link = Link::new(cfg(), 0);
        connect(&mut link, 0, 1);
        let v = serde_json::to_value(link.status()).unwrap();
        for k in [
            "phase",
            "connected",
            "robot",
            "controller",
            "server",
            "handshake_rtt_ms",
            "connects",
            "resumes",
            "frames_out",
            "frames_in",
            "bad_frames",
            "rtt_ms",
            "retransmissions",
            "fitted",
            "skipped",
            "corrupt",
            "duplicates",
            "wire_bps",
        ] {
            assert!(v.get(k).is_some(), "{k} missing from {v}");
        }
        assert_eq!(v["phase"], "ready");
        assert_eq!(v["frames_out"], 2, "hello and claim");
    }

    #[test]
    fn counters_add_up_over_sockets() {
        let mut link = Link::new(cfg(), 0);
        let mut srv = connect(&mut link, 0, 1);
        srv.recv(3_000, &mut link);
        link.send(10_000, channel::COMMAND, typed("a"));
        link.poll_transmit();
        link.handle_timeout(2_000_000);
        srv.recv(2_000_000, &mut link);
        assert_eq!(link.status().retransmissions, 1);
        link.on_close(2_100_000);
        assert_eq!(
            link.status().retransmissions,
            1,
            "kept after the socket closed"
        );
        assert_eq!(link.status().rtt_ms, None, "no session, no RTT");
        let t = link.reconnect_at().unwrap();
        connect(&mut link, t, 1);
        assert_eq!(link.status().retransmissions, 1);
        assert_eq!(link.status().connects, 2);
    }
}
