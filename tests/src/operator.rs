//! A scripted operator over a real WebSocket (`/ws/operator`) with a protocol session (the
//! server crate's [`Wire`], as the headset client runs one): Hello, Claim, then hand
//! frames on the HAND channel, as the headset client sends them.
//!
//! ```text
//!   connect ws://addr/ws/operator?token=T --> Hello(operator) --> Welcome
//!   Claim{robot} --> ClaimResult (granted, controller)
//!   hand(palm) --> HandFrame (HAND) --> server pipeline --> MotionTarget --> robot
//!   reader task drains everything the server sends (state, stats, feedback)
//! ```

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use farhand_protocol::message::{Claim, ClaimResult, Hand, HandFrame, Hello, Role};
use farhand_protocol::session::Event;
use farhand_protocol::{Message, channel};
use farhand_server::wire::{Wire, sleep_until_opt};
use futures_util::{SinkExt, StreamExt};
use tokio::net::TcpStream;
use tokio::time::Instant;
use tokio_tungstenite::tungstenite::Message as WsMessage;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

type Ws = WebSocketStream<MaybeTlsStream<TcpStream>>;

/// What the operator received.
#[derive(Debug, Default, Clone)]
pub struct OperatorInbox {
    /// Frames received.
    pub frames: u64,
    /// Robot states received.
    pub states: u64,
    /// Feedback messages received.
    pub feedback: u64,
    /// The reasons of the last [`FEEDBACK_LOG`] feedback messages, with their arrival.
    pub feedback_log: std::collections::VecDeque<(Instant, String)>,
    /// The last claim result.
    pub claim: Option<ClaimResult>,
    /// When each of the last [`STATE_LOG`] robot states arrived, and its end-effector
    /// position (metres, base frame).
    pub state_log: std::collections::VecDeque<(Instant, [f32; 3])>,
}

/// The clock of a scripted hand stream: frames at a fixed rate (a late tick is skipped, as a
/// tracker drops a frame), each stamped with its capture time in microseconds since the
/// clock started.
#[derive(Debug)]
pub struct HandClock {
    /// When the clock started: capture times count from here.
    pub t0: Instant,
    tick: tokio::time::Interval,
}

impl HandClock {
    /// A clock of `hz` frames a second, starting now.
    pub fn new(hz: f64) -> HandClock {
        let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / hz));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        HandClock {
            t0: Instant::now(),
            tick,
        }
    }

    /// The capture time of `t` (microseconds since the start).
    pub fn us(&self, t: Instant) -> u64 {
        t.duration_since(self.t0).as_micros() as u64
    }

    /// Waits for the next frame's time and returns its capture time.
    pub async fn next(&mut self) -> u64 {
        self.tick.tick().await;
        self.us(Instant::now())
    }

    /// Sends `frames` frames with the palm held at `position`.
    pub async fn hold(
        &mut self,
        op: &mut Operator,
        position: [f32; 3],
        frames: usize,
    ) -> Result<()> {
        for _ in 0..frames {
            let t = self.next().await;
            op.hand(position, t).await?;
        }
        Ok(())
    }
}

/// Feedback reasons kept in [`OperatorInbox::feedback_log`].
pub const FEEDBACK_LOG: usize = 256;

/// Robot states kept in [`OperatorInbox::state_log`].
pub const STATE_LOG: usize = 4096;

/// A connected operator; closes when dropped.
#[derive(Debug)]
pub struct Operator {
    out: Option<tokio::sync::mpsc::Sender<Message>>,
    inbox: Arc<Mutex<OperatorInbox>>,
    task: Option<tokio::task::JoinHandle<()>>,
}

async fn flush(ws: &mut Ws, wire: &mut Wire) -> Result<()> {
    for b in wire.transmit() {
        ws.send(WsMessage::Binary(b.into())).await?;
    }
    Ok(())
}

/// The next message the session delivers, within 5 s.
async fn next_message(ws: &mut Ws, wire: &mut Wire) -> Result<Message> {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        for ev in wire.events() {
            if let Event::Message { message, .. } = ev {
                return Ok(message);
            }
        }
        flush(ws, wire).await?;
        let wake = wire.deadline().map_or(deadline, |t| t.min(deadline));
        match tokio::time::timeout_at(wake, ws.next()).await {
            Err(_) if wake >= deadline => bail!("no message from the server in 5 s"),
            Err(_) => wire.timeout(),
            Ok(None) => bail!("server closed"),
            Ok(Some(m)) => {
                if let WsMessage::Binary(b) = m? {
                    wire.input(&b);
                }
            }
        }
    }
}

impl Operator {
    /// Connects, says hello and claims `robot` as controller.
    pub async fn connect(http: SocketAddr, token: &str, robot: &str) -> Result<Operator> {
        let url = format!("ws://{http}/ws/operator?token={token}");
        let (mut ws, _) = tokio_tungstenite::connect_async(url.as_str())
            .await
            .with_context(|| format!("connect {url}"))?;
        let mut wire = Wire::hello(
            Instant::now(),
            Hello {
                version: farhand_protocol::VERSION,
                role: Role::Operator,
                token: token.to_string(),
                name: "scripted-operator".into(),
                resume: None,
            },
        );
        flush(&mut ws, &mut wire).await?;
        match next_message(&mut ws, &mut wire).await? {
            Message::Welcome(_) => {}
            Message::Bye { reason, text } => bail!("refused: {reason}: {text}"),
            m => bail!("expected welcome, got {:?}", m.kind()),
        }
        let claim = Message::Claim(Claim {
            robot_id: robot.to_string(),
            watch: false,
        });
        wire.send(channel::CONTROL, claim)?;
        let result = loop {
            if let Message::ClaimResult(r) = next_message(&mut ws, &mut wire).await? {
                break r;
            }
        };
        if !(result.granted && result.controller) {
            bail!("claim of {robot} refused: {}", result.reason);
        }
        let inbox = Arc::new(Mutex::new(OperatorInbox {
            claim: Some(result),
            ..OperatorInbox::default()
        }));
        let (out, rx) = tokio::sync::mpsc::channel(1024);
        let task = tokio::spawn(drive(ws, wire, rx, inbox.clone()));
        Ok(Operator {
            out: Some(out),
            inbox,
            task: Some(task),
        })
    }

    /// Sends one hand frame with the palm at `position` (client space, metres, y up),
    /// neutral orientation; `time_us` is the capture time the motion target carries.
    pub async fn hand(&mut self, position: [f32; 3], time_us: u64) -> Result<()> {
        let h = Message::HandFrame(HandFrame::palm_only(Hand::Right, time_us, position));
        match &self.out {
            Some(out) => out
                .send(h)
                .await
                .map_err(|_| anyhow!("operator connection closed")),
            None => bail!("operator closed"),
        }
    }

    /// A copy of what arrived so far.
    pub fn inbox(&self) -> OperatorInbox {
        self.inbox.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Closes the connection.
    pub async fn close(mut self) {
        self.out = None;
        if let Some(t) = self.task.take() {
            let _ = tokio::time::timeout(Duration::from_secs(2), t).await;
        }
    }
}

impl Drop for Operator {
    fn drop(&mut self) {
        if let Some(t) = &self.task {
            t.abort();
        }
    }
}

/// The connection task: hand frames in from [`Operator::hand`], everything the server
/// sends into the inbox, the session's timers.
async fn drive(
    mut ws: Ws,
    mut wire: Wire,
    mut rx: tokio::sync::mpsc::Receiver<Message>,
    inbox: Arc<Mutex<OperatorInbox>>,
) {
    let mut next_stats = Instant::now() + Duration::from_secs(1);
    loop {
        let due = wire.deadline();
        tokio::select! {
            m = rx.recv() => match m {
                Some(m) => {
                    let _ = wire.send(channel::HAND, m);
                }
                None => {
                    let _ = ws.close(None).await;
                    return;
                }
            },
            m = ws.next() => match m {
                Some(Ok(WsMessage::Binary(b))) => wire.input(&b),
                Some(Ok(_)) => {}
                _ => return,
            },
            _ = sleep_until_opt(due), if due.is_some() => wire.timeout(),
            _ = tokio::time::sleep_until(next_stats) => {
                next_stats += Duration::from_secs(1);
                let ls = wire.session().link_stats(0.0);
                let _ = wire.send(channel::STATS, Message::LinkStats(ls));
            }
        }
        for ev in wire.events() {
            if let Event::Message { message, .. } = ev {
                let mut i = inbox.lock().unwrap_or_else(|e| e.into_inner());
                i.frames += 1;
                match message {
                    Message::RobotState(s) => {
                        i.states += 1;
                        if i.state_log.len() == STATE_LOG {
                            i.state_log.pop_front();
                        }
                        i.state_log.push_back((Instant::now(), s.ee.position));
                    }
                    Message::Feedback(f) => {
                        i.feedback += 1;
                        if i.feedback_log.len() == FEEDBACK_LOG {
                            i.feedback_log.pop_front();
                        }
                        i.feedback_log.push_back((Instant::now(), f.reason.clone()));
                    }
                    Message::ClaimResult(r) => i.claim = Some(r),
                    _ => {}
                }
            }
        }
        if flush(&mut ws, &mut wire).await.is_err() {
            return;
        }
    }
}

/// The paper's semicircle task path as the scenarios stream it: radius 100 mm in the
/// client's horizontal plane around the default anchor.
pub mod semicircle {
    use farhand_server::pipeline::{DEFAULT_CLIENT_ANCHOR, Registration};

    /// Radius, metres.
    pub const R: f64 = 0.1;

    /// The palm (client space) at angle `theta` (0 at the start, pi at the end).
    pub fn palm(theta: f64) -> [f32; 3] {
        let a = DEFAULT_CLIENT_ANCHOR;
        [
            (a[0] + R * theta.cos()) as f32,
            (a[1] + R * theta.sin()) as f32,
            a[2] as f32,
        ]
    }

    /// The path in the robot's base frame (the default registration), sampled at 2001
    /// points.
    pub fn path() -> Vec<[f64; 3]> {
        let reg = Registration::default();
        (0..=2000)
            .map(|i| reg.map_point(palm(std::f64::consts::PI * f64::from(i) / 2000.0)))
            .collect()
    }

    /// Distance (metres) from `p` to the nearest point of `path`.
    pub fn distance(path: &[[f64; 3]], p: [f64; 3]) -> f64 {
        path.iter()
            .map(|q| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt())
            .fold(f64::INFINITY, f64::min)
    }
}
