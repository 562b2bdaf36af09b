//! A robot agent over UDP: the server crate's [`ArmDriver`] (the same arm driver the
//! WebSocket agent runs) behind a real UDP socket and a protocol session (the server
//! crate's [`Wire`], as every live peer runs), with a log of everything it executed.
//!
//! ```text
//!   init/challenge, hello/welcome (the server crate's `udp_client`), then every datagram sealed:
//!   UdpSocket --recv--> open (bad tag --> bad_frames += 1) --> Session
//!   Session --Message/Fitted--> ArmDriver::apply (Instruction, MotionTarget)
//!          | Corrupt --> bad_frames += 1 (never executed)
//!   every control period --> ArmDriver::step --> Sample (ee, flags) into the log
//!   at state_hz          --> RobotState (STATE) --Session--> server (or the proxy)
//!   session timers       --> retransmissions, acks
//! ```

use std::net::SocketAddr;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use anyhow::Result;
use farhand_protocol::Message;
use farhand_protocol::message::{Instruction, MotionTarget};
use farhand_protocol::session::Event;
use farhand_server::agent::{ArmDriver, CONNECT_TIMEOUT, Schedule, control_interval};
use farhand_server::seal::{Opened, SealMode};
use farhand_server::udp_client::{self, UdpLink};
use farhand_server::wire::sleep_until_opt;
use tokio::sync::watch;
use tokio::time::Instant;

/// Most samples kept in the log (100 Hz: ten minutes).
pub const MAX_SAMPLES: usize = 60_000;
/// Most instructions and targets kept in the log.
pub const MAX_EVENTS: usize = 100_000;

/// The arm at one control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// When.
    pub at: Instant,
    /// End-effector position, metres, base frame.
    pub ee: [f64; 3],
    /// Following streamed targets.
    pub following: bool,
    /// Holding for a stale operator stream.
    pub deadman: bool,
    /// Moving.
    pub moving: bool,
}

/// What the robot saw and did.
#[derive(Debug, Default, Clone)]
pub struct RobotLog {
    /// Instructions handed to the arm, in execution order, with their frame sequence.
    pub instructions: Vec<(Instant, u32, Instruction)>,
    /// Motion targets handed to the arm.
    pub targets: Vec<(Instant, MotionTarget)>,
    /// One sample per control step.
    pub samples: Vec<Sample>,
    /// Datagrams received.
    pub datagrams: u64,
    /// Datagrams that failed validation (counted, dropped, never executed): line noise the
    /// session caught by its CRC, and `forged`.
    pub bad_frames: u64,
    /// Datagrams whose frame passed its CRC but whose seal did not (a forgery, or a tag
    /// hit in transit), among `bad_frames`.
    pub forged: u64,
    /// Motion targets the session fitted into gaps (among `targets`).
    pub fitted: u64,
    /// Robot states sent.
    pub states_sent: u64,
    /// The server said bye.
    pub bye: Option<String>,
}

/// How the UDP robot runs.
#[derive(Debug, Clone)]
pub struct UdpRobotConfig {
    /// Where to send (the server's UDP address, or a proxy in front of it).
    pub server: SocketAddr,
    /// Access token.
    pub token: String,
    /// Robot id.
    pub robot_id: String,
    /// Dead-man timeout while following.
    pub deadman: Duration,
    /// Robot state rate, Hz.
    pub state_hz: f64,
    /// How the link is sealed.
    pub seal: SealMode,
}

/// A running UDP robot; stops when dropped.
#[derive(Debug)]
pub struct UdpRobot {
    log: Arc<Mutex<RobotLog>>,
    stop: watch::Sender<bool>,
    task: Option<tokio::task::JoinHandle<()>>,
    /// The robot's local address.
    pub local: SocketAddr,
}

fn lock(m: &Mutex<RobotLog>) -> MutexGuard<'_, RobotLog> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl UdpRobot {
    /// Connects (the sealed handshake, then Hello until Welcome, within the agent's
    /// connect timeout) and starts the arm loop.
    pub async fn connect(cfg: UdpRobotConfig) -> Result<UdpRobot> {
        let link = udp_client::connect(
            cfg.server,
            &cfg.token,
            cfg.seal,
            &cfg.robot_id,
            CONNECT_TIMEOUT,
        )
        .await?;
        let local = link.local;
        let log = Arc::new(Mutex::new(RobotLog::default()));
        let (stop, stop_rx) = watch::channel(false);
        let task = tokio::spawn(run(cfg, link, log.clone(), stop_rx));
        Ok(UdpRobot {
            log,
            stop,
            task: Some(task),
            local,
        })
    }

    /// Reads the log.
    pub fn log(&self) -> MutexGuard<'_, RobotLog> {
        lock(&self.log)
    }

    /// A copy of the log (to inspect across awaits).
    pub fn snapshot(&self) -> RobotLog {
        self.log().clone()
    }

    /// Waits until the arm has been still (not moving) for 200 ms, then returns its
    /// end-effector position (metres).
    pub async fn settled(&self, timeout: Duration) -> Result<[f64; 3]> {
        // The still window must lie after this call: an instruction executed just before
        // it starts moving the arm at the next control step, inside the window.
        let called = Instant::now();
        crate::server::wait_for("arm to settle", timeout, || {
            let l = self.log();
            let last = l.samples.last()?;
            let since = last.at.checked_sub(Duration::from_millis(200))?;
            if since < called {
                return None;
            }
            let recent = l.samples.iter().rev().take_while(|s| s.at >= since);
            let still = recent.clone().all(|s| !s.moving);
            (still && recent.count() >= 15).then_some(last.ee)
        })
        .await
    }

    /// The latest sample.
    pub fn last(&self) -> Option<Sample> {
        self.log().samples.last().copied()
    }

    /// Stops the robot.
    pub async fn shutdown(mut self) {
        let _ = self.stop.send(true);
        if let Some(t) = self.task.take() {
            let _ = tokio::time::timeout(Duration::from_secs(2), t).await;
        }
    }
}

impl Drop for UdpRobot {
    fn drop(&mut self) {
        let _ = self.stop.send(true);
        if let Some(t) = self.task.take() {
            t.abort();
        }
    }
}

async fn run(
    cfg: UdpRobotConfig,
    mut link: UdpLink,
    log: Arc<Mutex<RobotLog>>,
    mut stop: watch::Receiver<bool>,
) {
    let mut driver = ArmDriver::new(cfg.deadman);
    let mut step = control_interval(&driver);
    let mut sched = Schedule::new(cfg.state_hz);
    let mut buf = vec![0u8; udp_client::RECV_BUFFER];
    loop {
        let UdpLink {
            sock, peer, wire, ..
        } = &mut link;
        let due = wire.deadline();
        tokio::select! {
            biased;
            _ = stop.changed() => return,
            r = sock.recv(&mut buf) => {
                let Ok(n) = r else { continue };
                let now = Instant::now();
                lock(&log).datagrams += 1;
                match peer.open(&buf[..n]) {
                    Opened::Authentic(f) => wire.input(&f),
                    // Noise goes to the session, which counts it as the corrupt frame it is.
                    Opened::Noise(f) => wire.input(f),
                    Opened::Forged => {
                        let mut l = lock(&log);
                        l.bad_frames += 1;
                        l.forged += 1;
                        continue;
                    }
                }
                for ev in wire.events() {
                    let mut l = lock(&log);
                    match ev {
                        Event::Corrupt { .. } => l.bad_frames += 1,
                        Event::Message { seq, message: Message::Instruction(i), .. } => {
                            if l.instructions.len() < MAX_EVENTS {
                                l.instructions.push((now, seq, i.clone()));
                            }
                            drop(l);
                            driver.apply(vec![Message::Instruction(i)], now);
                        }
                        Event::Message { message: Message::MotionTarget(t), .. }
                        | Event::Fitted { message: Message::MotionTarget(t), .. } => {
                            if l.targets.len() < MAX_EVENTS {
                                l.targets.push((now, t));
                            }
                            drop(l);
                            driver.apply(vec![Message::MotionTarget(t)], now);
                        }
                        Event::Message { message: Message::Bye { text, .. }, .. } => {
                            l.bye = Some(text);
                            drop(l);
                            driver.disconnected();
                        }
                        _ => {}
                    }
                }
                let fitted = wire.stats().fitted;
                lock(&log).fitted = fitted;
            }
            _ = sleep_until_opt(due), if due.is_some() => wire.timeout(),
            _ = step.tick() => {
                let now = Instant::now();
                let state_sent = sched.tick(now, &mut driver, wire);
                let s = driver.arm.status();
                let mut l = lock(&log);
                if l.samples.len() < MAX_SAMPLES {
                    l.samples.push(Sample {
                        at: now,
                        ee: s.ee.position,
                        following: s.flags.following,
                        deadman: s.flags.deadman_hold,
                        moving: s.flags.moving,
                    });
                }
                l.states_sent += u64::from(state_sent);
            }
        }
        sched.sent_bytes += link.flush().await;
    }
}
