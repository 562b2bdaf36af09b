//! A scripted operator over a real WebSocket (`/ws/operator`): Hello, Claim, then hand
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
use farhand_protocol::message::{Claim, ClaimResult, Hand, HandFrame, Hello, Pose, Role};
use farhand_protocol::{Frame, Message, channel};
use futures_util::stream::{SplitSink, SplitStream};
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
    /// The last claim result.
    pub claim: Option<ClaimResult>,
}

/// A connected operator; closes when dropped.
#[derive(Debug)]
pub struct Operator {
    sink: SplitSink<Ws, WsMessage>,
    inbox: Arc<Mutex<OperatorInbox>>,
    reader: tokio::task::JoinHandle<()>,
    seqs: [u32; 8],
    epoch: Instant,
}

fn frame(seqs: &mut [u32; 8], ch: u8, m: Message, epoch: Instant) -> WsMessage {
    let s = &mut seqs[usize::from(ch).min(7)];
    let mut f = Frame::new(ch, *s, m);
    *s = s.wrapping_add(1);
    f.timestamp_us = epoch.elapsed().as_micros() as u32;
    WsMessage::Binary(f.to_bytes().into())
}

async fn next_frame(stream: &mut SplitStream<Ws>) -> Result<Frame> {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let m = tokio::time::timeout_at(deadline, stream.next())
            .await
            .map_err(|_| anyhow!("no frame from the server in 5 s"))?
            .ok_or_else(|| anyhow!("server closed"))??;
        if let WsMessage::Binary(b) = m {
            return Ok(Frame::decode(&b)?);
        }
    }
}

impl Operator {
    /// Connects, says hello and claims `robot` as controller.
    pub async fn connect(http: SocketAddr, token: &str, robot: &str) -> Result<Operator> {
        let url = format!("ws://{http}/ws/operator?token={token}");
        let (ws, _) = tokio_tungstenite::connect_async(url.as_str())
            .await
            .with_context(|| format!("connect {url}"))?;
        let (mut sink, mut stream) = ws.split();
        let epoch = Instant::now();
        let mut seqs = [0u32; 8];
        let hello = Message::Hello(Hello {
            version: farhand_protocol::VERSION,
            role: Role::Operator,
            token: token.to_string(),
            name: "scripted-operator".into(),
            resume: None,
        });
        sink.send(frame(&mut seqs, channel::CONTROL, hello, epoch))
            .await?;
        match next_frame(&mut stream).await?.message {
            Message::Welcome(_) => {}
            Message::Bye { reason, text } => bail!("refused: {reason}: {text}"),
            m => bail!("expected welcome, got {:?}", m.kind()),
        }
        let claim = Message::Claim(Claim {
            robot_id: robot.to_string(),
            watch: false,
        });
        sink.send(frame(&mut seqs, channel::CONTROL, claim, epoch))
            .await?;
        let result = loop {
            if let Message::ClaimResult(r) = next_frame(&mut stream).await?.message {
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
        let ib = inbox.clone();
        let reader = tokio::spawn(async move {
            while let Some(Ok(m)) = stream.next().await {
                let WsMessage::Binary(b) = m else { continue };
                let Ok(f) = Frame::decode(&b) else { continue };
                let mut i = ib.lock().unwrap_or_else(|e| e.into_inner());
                i.frames += 1;
                match f.message {
                    Message::RobotState(_) => i.states += 1,
                    Message::Feedback(_) => i.feedback += 1,
                    Message::ClaimResult(r) => i.claim = Some(r),
                    _ => {}
                }
            }
        });
        Ok(Operator {
            sink,
            inbox,
            reader,
            seqs,
            epoch,
        })
    }

    /// Sends one hand frame with the palm at `position` (client space, metres, y up),
    /// neutral orientation; `time_us` is the capture time the motion target carries.
    pub async fn hand(&mut self, position: [f32; 3], time_us: u64) -> Result<()> {
        let h = Message::HandFrame(HandFrame {
            hand: Hand::Right,
            time_us,
            confidence: 1.0,
            palm: Pose {
                position,
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
            joints: None,
        });
        let f = frame(&mut self.seqs, channel::HAND, h, self.epoch);
        self.sink.send(f).await?;
        Ok(())
    }

    /// A copy of what arrived so far.
    pub fn inbox(&self) -> OperatorInbox {
        self.inbox.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Closes the connection.
    pub async fn close(mut self) {
        let _ = self.sink.close().await;
        self.reader.abort();
    }
}

impl Drop for Operator {
    fn drop(&mut self) {
        self.reader.abort();
    }
}
