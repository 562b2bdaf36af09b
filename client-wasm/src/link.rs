//! The operator side of the connection, sans-IO: frames in, frames out, timers as values.
//!
//! ```text
//!            on_open                 Welcome                 ClaimResult{granted}
//!   Waiting ---------> Handshake ------------> Claiming ----------------------> Ready
//!      ^   (Hello sent,          (Claim sent, or skipped when         |
//!      |    resume=session)       Welcome.robot already names ours)   |
//!      +------------------ on_close: backoff 250 ms .. 8 s -----------+
//! ```
//!
//! The browser shim owns the WebSocket: it asks [`Link::wants_socket`] whether to open one,
//! reports `on_open`/`on_close`, feeds every binary message to [`Link::on_bytes`] and sends
//! whatever [`Link::poll_transmit`] returns. Time is an argument (microseconds on the page's
//! monotonic clock), so the whole state machine is tested natively.
//!
//! Frame assembly: each channel has its own sequence counter; every outgoing frame carries
//! a cumulative ack for the reliable channel most recently heard from. Reliable messages
//! (CONTROL, COMMAND) produced while the socket is down wait in a bounded queue and go out
//! once the session is ready again; high-rate HAND frames are dropped instead (stale hand
//! poses are worse than none). WebSocket runs over TCP, so nothing is retransmitted within
//! one connection.

use std::collections::VecDeque;

use farhand_protocol::channel;
use farhand_protocol::message::{ByeReason, Claim, Hello, LinkStats, Role};
use farhand_protocol::{AckFields, Frame, FrameError, Message, VERSION};

/// Most reliable messages kept while disconnected.
pub const MAX_PENDING: usize = 64;
/// First reconnect delay.
pub const BACKOFF_MIN_US: u64 = 250_000;
/// Longest reconnect delay.
pub const BACKOFF_MAX_US: u64 = 8_000_000;
/// Heartbeat interval on an idle link.
pub const HEARTBEAT_US: u64 = 1_000_000;
/// Interval between claim attempts while another session controls the robot.
pub const RECLAIM_US: u64 = 2_000_000;
/// Time allowed from socket open to a ready session before the socket is dropped.
pub const HANDSHAKE_TIMEOUT_US: u64 = 5_000_000;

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
    /// A message from the server (after session control is handled).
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
    /// The shim should close the socket (handshake timeout or a protocol error).
    CloseSocket(String),
    /// A frame failed to decode and was dropped.
    BadFrame(FrameError),
}

/// Link figures for the page.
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
    /// Frames sent and received.
    pub frames_out: u64,
    /// Frames received.
    pub frames_in: u64,
    /// Frames dropped as undecodable.
    pub bad_frames: u64,
}

/// The client end of the connection.
#[derive(Debug)]
pub struct Link {
    cfg: LinkConfig,
    phase: Phase,
    reconnect_at: u64,
    backoff: u64,
    opened_at: u64,
    last_sent: u64,
    session: Option<u64>,
    robot: Option<String>,
    controller: bool,
    last_claim: u64,
    next_seq: [u32; 256],
    recv_next: [u32; 256],
    last_reliable_in: Option<u8>,
    out: VecDeque<Vec<u8>>,
    pending: VecDeque<(u8, Message)>,
    events: VecDeque<LinkEvent>,
    status: LinkStatus,
}

fn reliable(ch: u8) -> bool {
    ch == channel::CONTROL || ch == channel::COMMAND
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
            last_sent: 0,
            session: None,
            robot: None,
            controller: false,
            last_claim: 0,
            next_seq: [0; 256],
            recv_next: [0; 256],
            last_reliable_in: None,
            out: VecDeque::new(),
            pending: VecDeque::new(),
            events: VecDeque::new(),
            status: LinkStatus::default(),
        }
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The session id from the last Welcome.
    pub fn session_id(&self) -> Option<u64> {
        self.session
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

    /// The socket opened: say Hello (resuming the last session if there was one).
    pub fn on_open(&mut self, now_us: u64) {
        self.next_seq = [0; 256];
        self.recv_next = [0; 256];
        self.last_reliable_in = None;
        self.out.clear();
        self.phase = Phase::Handshake;
        self.opened_at = now_us;
        self.status.connects += 1;
        let hello = Message::Hello(Hello {
            version: VERSION,
            role: Role::Operator,
            token: self.cfg.token.clone(),
            name: self.cfg.name.clone(),
            resume: self.session,
        });
        self.emit(now_us, channel::CONTROL, hello);
    }

    /// The socket closed (by either side): schedule a reconnect with exponential backoff.
    pub fn on_close(&mut self, now_us: u64) {
        self.out.clear();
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

    /// Queues a message. Reliable channels wait while the session is not ready; others are
    /// dropped then.
    pub fn send(&mut self, now_us: u64, ch: u8, msg: Message) {
        if self.phase == Phase::Ready {
            self.emit(now_us, ch, msg);
        } else if reliable(ch) {
            if self.pending.len() == MAX_PENDING {
                self.pending.pop_front();
            }
            self.pending.push_back((ch, msg));
        }
    }

    /// Whether messages on HAND would go out now.
    pub fn is_ready(&self) -> bool {
        self.phase == Phase::Ready
    }

    /// Timers: heartbeats when idle, the handshake deadline.
    pub fn handle_timeout(&mut self, now_us: u64) {
        match self.phase {
            Phase::Handshake | Phase::Claiming | Phase::Connecting
                if now_us.saturating_sub(self.opened_at) > HANDSHAKE_TIMEOUT_US =>
            {
                self.events
                    .push_back(LinkEvent::CloseSocket("handshake timed out".into()));
                self.on_close(now_us);
            }
            Phase::Ready
                if !self.controller && now_us.saturating_sub(self.last_claim) >= RECLAIM_US =>
            {
                self.send_claim(now_us);
            }
            Phase::Ready if now_us.saturating_sub(self.last_sent) >= HEARTBEAT_US => {
                self.emit(now_us, channel::CONTROL, Message::Heartbeat);
            }
            _ => {}
        }
    }

    /// One binary WebSocket message from the server.
    pub fn on_bytes(&mut self, now_us: u64, bytes: &[u8]) {
        let frame = match Frame::decode(bytes) {
            Ok(f) => f,
            Err(e) => {
                self.status.bad_frames += 1;
                self.events.push_back(LinkEvent::BadFrame(e));
                return;
            }
        };
        self.status.frames_in += 1;
        if reliable(frame.channel) {
            let next = &mut self.recv_next[usize::from(frame.channel)];
            if frame.seq.wrapping_add(1) > *next || *next == 0 {
                *next = frame.seq.wrapping_add(1);
            }
            self.last_reliable_in = Some(frame.channel);
        }
        match frame.message {
            Message::Welcome(w) if self.phase == Phase::Handshake => {
                self.status.handshake_rtt_ms =
                    Some(now_us.saturating_sub(self.opened_at) as f32 / 1000.0);
                // Welcome names the robot when a resumed session still holds its claim. The
                // claim is confirmed anyway (claiming again is idempotent for the holder), so
                // a stale answer cannot leave the page believing it controls the robot.
                if self.session.is_some() && w.robot.as_deref() == Some(self.cfg.robot_id.as_str())
                {
                    self.status.resumes += 1;
                }
                self.session = Some(w.session_id);
                self.phase = Phase::Claiming;
                self.send_claim(now_us);
            }
            Message::ClaimResult(r) if self.phase == Phase::Ready => {
                self.controller = r.granted && r.controller;
                self.events
                    .push_back(LinkEvent::Message(Message::ClaimResult(r)));
            }
            Message::ClaimResult(r) if self.phase == Phase::Claiming => {
                let resumed = self.status.resumes > 0 && self.status.connects > 1;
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
                        self.session = None;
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
            Message::Ack | Message::Heartbeat | Message::Nack(_) => {}
            m => self.events.push_back(LinkEvent::Message(m)),
        }
    }

    fn send_claim(&mut self, now_us: u64) {
        self.last_claim = now_us;
        let claim = Message::Claim(Claim {
            robot_id: self.cfg.robot_id.clone(),
            watch: false,
        });
        self.emit(now_us, channel::CONTROL, claim);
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
            self.emit(now_us, channel::CONTROL, bye);
        }
        self.phase = Phase::Closed;
    }

    fn become_ready(&mut self, now_us: u64, resumed: bool) {
        self.phase = Phase::Ready;
        self.controller = true;
        self.robot = Some(self.cfg.robot_id.clone());
        self.backoff = BACKOFF_MIN_US;
        self.events.push_back(LinkEvent::Ready { resumed });
        while let Some((ch, m)) = self.pending.pop_front() {
            self.emit(now_us, ch, m);
        }
    }

    fn emit(&mut self, now_us: u64, ch: u8, message: Message) {
        let seq = self.next_seq[usize::from(ch)];
        self.next_seq[usize::from(ch)] = seq.wrapping_add(1);
        let ack = self.last_reliable_in.map(|c| AckFields {
            channel: c,
            cumulative: self.recv_next[usize::from(c)],
            bits: 0,
        });
        let frame = Frame {
            channel: ch,
            seq,
            timestamp_us: now_us as u32,
            ack,
            message,
        };
        self.out.push_back(frame.to_bytes());
        self.last_sent = now_us;
        self.status.frames_out += 1;
    }

    /// The next frame to send on the socket.
    pub fn poll_transmit(&mut self) -> Option<Vec<u8>> {
        self.out.pop_front()
    }

    /// The next event for the page.
    pub fn poll_event(&mut self) -> Option<LinkEvent> {
        self.events.pop_front()
    }

    /// Figures for the page.
    pub fn status(&self) -> LinkStatus {
        LinkStatus {
            phase: Some(self.phase),
            connected: self.phase == Phase::Ready,
            robot: self.robot.clone().filter(|_| self.phase == Phase::Ready),
            controller: self.controller && self.phase == Phase::Ready,
            ..self.status.clone()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use farhand_protocol::message::{ClaimResult, SpeechText, TranscriptSource, Welcome};

    fn cfg() -> LinkConfig {
        LinkConfig {
            token: "t0k".into(),
            name: "op".into(),
            robot_id: "sim-1".into(),
        }
    }

    fn sent(link: &mut Link) -> Vec<Frame> {
        std::iter::from_fn(|| link.poll_transmit())
            .map(|b| Frame::decode(&b).expect("client emits valid frames"))
            .collect()
    }

    fn server(ch: u8, seq: u32, m: Message) -> Vec<u8> {
        Frame::new(ch, seq, m).to_bytes()
    }

    fn welcome(id: u64, robot: Option<&str>) -> Message {
        Message::Welcome(Welcome {
            version: 1,
            session_id: id,
            server_time_us: 5,
            robot: robot.map(str::to_owned),
        })
    }

    fn granted() -> Message {
        Message::ClaimResult(ClaimResult {
            robot_id: "sim-1".into(),
            granted: true,
            controller: true,
            reason: String::new(),
        })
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

    fn connect(link: &mut Link, now: u64, id: u64) {
        assert!(link.wants_socket(now));
        link.on_open(now);
        let hello = sent(link);
        assert_eq!(hello.len(), 1);
        link.on_bytes(now + 1000, &server(channel::CONTROL, 0, welcome(id, None)));
        let claim = sent(link);
        assert!(matches!(&claim[0].message, Message::Claim(c) if c.robot_id == "sim-1"));
        link.on_bytes(now + 2000, &server(channel::CONTROL, 1, granted()));
    }

    #[test]
    fn handshake_hello_welcome_claim_ready() {
        let mut link = Link::new(cfg(), 0);
        assert!(link.wants_socket(0));
        assert!(!link.wants_socket(1), "one socket at a time");
        link.on_open(10);
        let f = sent(&mut link);
        assert_eq!(f[0].channel, channel::CONTROL);
        let Message::Hello(h) = &f[0].message else {
            panic!("expected hello, got {:?}", f[0].message)
        };
        assert_eq!(
            (h.token.as_str(), h.role, h.resume),
            ("t0k", Role::Operator, None)
        );
        link.on_bytes(1_010, &server(channel::CONTROL, 0, welcome(42, None)));
        assert_eq!(link.phase(), Phase::Claiming);
        let f = sent(&mut link);
        assert_eq!(f[0].seq, 1, "CONTROL sequences count per channel");
        assert_eq!(f[0].ack.map(|a| a.cumulative), Some(1), "acks the Welcome");
        link.on_bytes(2_010, &server(channel::CONTROL, 1, granted()));
        assert_eq!(link.phase(), Phase::Ready);
        let st = link.status();
        assert!(st.connected);
        assert_eq!(st.robot.as_deref(), Some("sim-1"));
        assert_eq!(st.handshake_rtt_ms, Some(1.0));
        assert!(matches!(
            link.poll_event(),
            Some(LinkEvent::Ready { resumed: false })
        ));
    }

    #[test]
    fn reliable_messages_wait_for_the_session_hand_frames_do_not() {
        let mut link = Link::new(cfg(), 0);
        link.send(0, channel::COMMAND, typed("move 10 cm left"));
        link.send(0, channel::HAND, Message::Heartbeat);
        connect(&mut link, 0, 1);
        let f = sent(&mut link);
        assert_eq!(f.len(), 1, "only the queued command: {f:?}");
        assert_eq!(f[0].channel, channel::COMMAND);
        assert_eq!(f[0].seq, 0);
        assert_eq!(f[0].message, typed("move 10 cm left"));
        link.send(5, channel::COMMAND, typed("stop"));
        assert_eq!(sent(&mut link)[0].seq, 1);
    }

    #[test]
    fn pending_queue_is_bounded() {
        let mut link = Link::new(cfg(), 0);
        for i in 0..(MAX_PENDING + 10) {
            link.send(0, channel::COMMAND, typed(&format!("c{i}")));
        }
        connect(&mut link, 0, 1);
        let f = sent(&mut link);
        assert_eq!(f.len(), MAX_PENDING);
        assert_eq!(f[0].message, typed("c10"), "oldest dropped first");
    }

    #[test]
    fn reconnect_backs_off_and_resumes_the_claim() {
        let mut link = Link::new(cfg(), 0);
        connect(&mut link, 0, 7);
        sent(&mut link);
        link.on_close(1_000_000);
        assert_eq!(link.reconnect_at(), Some(1_000_000 + BACKOFF_MIN_US));
        assert!(!link.wants_socket(1_000_000 + BACKOFF_MIN_US - 1));
        // First attempt fails before the socket opens: the delay doubles.
        assert!(link.wants_socket(1_000_000 + BACKOFF_MIN_US));
        link.on_close(1_300_000);
        assert_eq!(link.reconnect_at(), Some(1_300_000 + 2 * BACKOFF_MIN_US));
        let t = 1_300_000 + 2 * BACKOFF_MIN_US;
        assert!(link.wants_socket(t));
        link.on_open(t);
        let hello = sent(&mut link);
        let Message::Hello(h) = &hello[0].message else {
            panic!()
        };
        assert_eq!(h.resume, Some(7));
        assert_eq!(hello[0].seq, 0, "sequences restart with the socket");
        link.on_bytes(
            t + 500,
            &server(channel::CONTROL, 0, welcome(7, Some("sim-1"))),
        );
        assert_eq!(link.status().resumes, 1);
        assert_eq!(link.phase(), Phase::Claiming, "the claim is confirmed");
        assert!(matches!(sent(&mut link)[0].message, Message::Claim(_)));
        link.on_bytes(t + 600, &server(channel::CONTROL, 1, granted()));
        assert_eq!(link.phase(), Phase::Ready);
        assert!(link.status().controller);
        assert!(matches!(
            std::iter::from_fn(|| link.poll_event()).last(),
            Some(LinkEvent::Message(Message::ClaimResult(_)))
        ));
        // Ready again: the next failure starts from the minimum delay.
        link.on_close(t + 1_000);
        assert_eq!(link.reconnect_at(), Some(t + 1_000 + BACKOFF_MIN_US));
    }

    #[test]
    fn refused_claim_stays_connected_and_retries() {
        let mut link = Link::new(cfg(), 0);
        link.wants_socket(0);
        link.on_open(0);
        link.on_bytes(1, &server(channel::CONTROL, 0, welcome(5, None)));
        let no = Message::ClaimResult(ClaimResult {
            robot_id: "sim-1".into(),
            granted: false,
            controller: false,
            reason: "held by session 3".into(),
        });
        link.on_bytes(2, &server(channel::CONTROL, 1, no));
        sent(&mut link);
        assert!(link.status().connected && !link.status().controller);
        assert!(
            std::iter::from_fn(|| link.poll_event())
                .any(|e| matches!(e, LinkEvent::ClaimRefused(_)))
        );
        link.handle_timeout(RECLAIM_US + 3);
        assert!(matches!(sent(&mut link)[0].message, Message::Claim(_)));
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
        link.on_close(10);
        let t = link.reconnect_at().unwrap();
        link.wants_socket(t);
        link.on_open(t);
        sent(&mut link);
        link.on_bytes(t + 1, &server(channel::CONTROL, 0, welcome(8, None)));
        assert_eq!(link.phase(), Phase::Claiming);
        assert!(matches!(sent(&mut link)[0].message, Message::Claim(_)));
    }

    #[test]
    fn bad_token_stops_reconnecting() {
        let mut link = Link::new(cfg(), 0);
        link.wants_socket(0);
        link.on_open(0);
        let bye = Message::Bye {
            reason: ByeReason::BadToken,
            text: "wrong token".into(),
        };
        link.on_bytes(5, &server(channel::CONTROL, 0, bye));
        link.on_close(6);
        assert_eq!(link.phase(), Phase::Refused);
        assert_eq!(link.reconnect_at(), None);
        assert!(!link.wants_socket(u64::MAX));
    }

    #[test]
    fn handshake_timeout_closes_and_retries() {
        let mut link = Link::new(cfg(), 0);
        link.wants_socket(0);
        link.on_open(0);
        link.handle_timeout(HANDSHAKE_TIMEOUT_US + 1);
        assert!(matches!(link.poll_event(), Some(LinkEvent::CloseSocket(_))));
        assert_eq!(link.phase(), Phase::Waiting);
    }

    #[test]
    fn watching_session_reclaims_until_it_controls() {
        let mut link = Link::new(cfg(), 0);
        link.wants_socket(0);
        link.on_open(0);
        link.on_bytes(1, &server(channel::CONTROL, 0, welcome(5, None)));
        let watch = Message::ClaimResult(ClaimResult {
            robot_id: "sim-1".into(),
            granted: true,
            controller: false,
            reason: "controlled by session 2".into(),
        });
        link.on_bytes(2, &server(channel::CONTROL, 1, watch));
        sent(&mut link);
        assert!(link.status().connected && !link.status().controller);
        link.handle_timeout(RECLAIM_US / 2);
        assert!(sent(&mut link).is_empty());
        link.handle_timeout(RECLAIM_US + 1);
        assert!(matches!(sent(&mut link)[0].message, Message::Claim(_)));
        link.on_bytes(RECLAIM_US + 5, &server(channel::CONTROL, 2, granted()));
        assert!(link.status().controller);
        link.handle_timeout(3 * RECLAIM_US);
        assert!(
            sent(&mut link)
                .iter()
                .all(|f| !matches!(f.message, Message::Claim(_)))
        );
    }

    #[test]
    fn goodbye_says_bye_and_stops_reconnecting() {
        let mut link = Link::new(cfg(), 0);
        connect(&mut link, 0, 1);
        sent(&mut link);
        link.goodbye(10);
        assert!(matches!(
            sent(&mut link)[0].message,
            Message::Bye {
                reason: ByeReason::Normal,
                ..
            }
        ));
        link.on_close(11);
        assert_eq!(link.reconnect_at(), None);
    }

    #[test]
    fn garbage_is_counted_not_delivered() {
        let mut link = Link::new(cfg(), 0);
        connect(&mut link, 0, 1);
        while link.poll_event().is_some() {}
        let mut b = server(channel::STATE, 0, Message::Heartbeat);
        b[10] ^= 0x40;
        link.on_bytes(10, &b);
        link.on_bytes(10, &[1, 2, 3]);
        assert_eq!(link.status().bad_frames, 2);
        assert!(matches!(link.poll_event(), Some(LinkEvent::BadFrame(_))));
    }

    #[test]
    fn idle_ready_link_sends_heartbeats() {
        let mut link = Link::new(cfg(), 0);
        connect(&mut link, 0, 1);
        sent(&mut link);
        link.handle_timeout(2_000 + HEARTBEAT_US / 2);
        assert!(sent(&mut link).is_empty());
        link.handle_timeout(2_000 + HEARTBEAT_US);
        assert_eq!(sent(&mut link)[0].message, Message::Heartbeat);
    }
}
