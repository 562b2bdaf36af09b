//! A protocol session on the tokio clock: the glue between a socket and
//! [`farhand_protocol::session::Session`] that every live peer shares (the server's
//! connection tasks, the robot agent, the test robots and operators, the relay bench).
//!
//! ```text
//!   socket bytes --input()--> Session --events()--> Event::{Message, Fitted, Skipped, Corrupt}
//!   send(ch, msg) ----------> Session --transmit()--> datagrams for the socket
//!   deadline() = Session::poll_timeout as an Instant  --> timeout() when it passes
//! ```
//!
//! Times are microseconds since the wire's epoch (any `Instant`: the server uses its hub's
//! start). The session itself never reads a clock; this type is where the clock is read.

use farhand_protocol::Message;
use farhand_protocol::message::Hello;
use farhand_protocol::session::{Event, SendError, Session, SessionConfig, Stats, Time};
use tokio::time::Instant;

/// One protocol session and its clock.
#[derive(Debug)]
pub struct Wire {
    session: Session,
    epoch: Instant,
}

impl Wire {
    /// A session with [`SessionConfig::live`], times measured from `epoch`.
    pub fn new(epoch: Instant) -> Wire {
        Wire::with_config(SessionConfig::live(), epoch)
            .expect("the live session configuration is valid")
    }

    /// A session with `cfg`.
    pub fn with_config(
        cfg: SessionConfig,
        epoch: Instant,
    ) -> Result<Wire, farhand_protocol::session::ConfigError> {
        Ok(Wire {
            session: Session::new(cfg)?,
            epoch,
        })
    }

    /// A session whose first message is `hello` (channel CONTROL, sequence 0, as the
    /// server requires).
    pub fn hello(epoch: Instant, hello: Hello) -> Wire {
        let mut w = Wire::new(epoch);
        w.send(farhand_protocol::channel::CONTROL, Message::Hello(hello))
            .expect("a fresh session accepts its hello");
        w
    }

    /// `at` on the session's clock.
    pub fn time(&self, at: Instant) -> Time {
        Time(at.saturating_duration_since(self.epoch).as_micros() as u64)
    }

    /// Now on the session's clock.
    pub fn now(&self) -> Time {
        self.time(Instant::now())
    }

    /// Queues a message (the session's clock is advanced to now first).
    pub fn send(&mut self, channel: u8, message: Message) -> Result<(), SendError> {
        let now = self.now();
        self.session.handle_timeout(now);
        self.session.send(channel, message)
    }

    /// Hands one received datagram to the session.
    pub fn input(&mut self, bytes: &[u8]) {
        let now = self.now();
        self.session.handle_input(now, bytes);
    }

    /// Runs the session's timers (call when [`Wire::deadline`] has passed).
    pub fn timeout(&mut self) {
        let now = self.now();
        self.session.handle_timeout(now);
    }

    /// Datagrams ready to go out now.
    pub fn transmit(&mut self) -> Vec<Vec<u8>> {
        let now = self.now();
        let mut out = Vec::new();
        while let Some(b) = self.session.poll_transmit(now) {
            out.push(b);
        }
        out
    }

    /// Events ready for the application.
    pub fn events(&mut self) -> Vec<Event> {
        let mut out = Vec::new();
        while let Some(e) = self.session.poll_event() {
            out.push(e);
        }
        out
    }

    /// When [`Wire::timeout`] must next run, if a timer is armed.
    pub fn deadline(&self) -> Option<Instant> {
        self.session
            .poll_timeout()
            .map(|t| self.epoch + std::time::Duration::from_micros(t.as_us()))
    }

    /// Messages queued or unacknowledged on `channel`.
    pub fn buffered(&self, channel: u8) -> usize {
        self.session.buffered(channel)
    }

    /// The session's counters.
    pub fn stats(&self) -> Stats {
        self.session.stats()
    }

    /// The session (for its figures).
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// The session, to change how it sends (e.g. [`Session::set_batching`]).
    pub fn session_mut(&mut self) -> &mut Session {
        &mut self.session
    }
}

/// Sleeps until `at`, or forever when `None` (for `select!` branches).
pub async fn sleep_until_opt(at: Option<Instant>) {
    match at {
        Some(t) => tokio::time::sleep_until(t).await,
        None => std::future::pending().await,
    }
}

/// The earlier of two optional instants.
pub fn earliest(a: Option<Instant>, b: Option<Instant>) -> Option<Instant> {
    match (a, b) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}
