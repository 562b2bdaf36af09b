//! Server + proxy + UDP robot, wired together:
//! `robot --udp--> proxy --udp--> server`, handshake over a clean link, then impairment.

use std::time::Duration;

use anyhow::Result;
use farhand_protocol::message::{Direction, NamedDir};
use farhand_protocol::netsim::LinkParams;
use farhand_server::config::ServerConfig;
use farhand_server::seal::SealMode;

use crate::proxy::{Proxy, ProxyConfig};
use crate::robot::{UdpRobot, UdpRobotConfig};
use crate::server::{TOKEN, TestServer, test_config, wait_for};

/// The instructions of the exactly-once scenarios: (text, direction, centimetres).
pub const MOVES: [(&str, NamedDir, f64); 12] = [
    ("move 1 cm left", NamedDir::Left, 1.0),
    ("move 2 cm up", NamedDir::Up, 2.0),
    ("move 1 cm forward", NamedDir::Forward, 1.0),
    ("move 1 cm right", NamedDir::Right, 1.0),
    ("move 3 cm left", NamedDir::Left, 3.0),
    ("move 1 cm down", NamedDir::Down, 1.0),
    ("move 2 cm back", NamedDir::Back, 2.0),
    ("move 1 cm up", NamedDir::Up, 1.0),
    ("move 2 cm forward", NamedDir::Forward, 2.0),
    ("move 1 cm left", NamedDir::Left, 1.0),
    ("move 1 cm down", NamedDir::Down, 1.0),
    ("move 1 cm right", NamedDir::Right, 1.0),
];

/// Where [`MOVES`] take the end effector, relative to where it starts (metres).
pub fn moves_sum() -> [f64; 3] {
    let mut sum = [0.0f64; 3];
    for (_, dir, cm) in MOVES {
        if let Some(v) = dir.vector() {
            for (e, c) in sum.iter_mut().zip(v) {
                *e += f64::from(c) * cm * 0.01;
            }
        }
    }
    sum
}

/// [`MOVES`] as the robot's log shows them executed: (direction, value in cm).
pub fn moves_executed() -> Vec<(Option<Direction>, Option<f32>)> {
    MOVES
        .iter()
        .map(|(_, d, cm)| (Some(Direction::Named(*d)), Some(*cm as f32)))
        .collect()
}

/// Datagrams the rig's proxy keeps a copy of per direction, from the first
/// ([`Proxy::captured`]): the handshake and some seconds of traffic.
pub const CAPTURE: usize = 2000;

/// Id of the robot the rig connects.
pub const ROBOT: &str = "udp-1";

/// A running rig.
#[derive(Debug)]
pub struct Rig {
    /// The server.
    pub server: TestServer,
    /// The proxy between the robot and the server's UDP port.
    pub proxy: Proxy,
    /// The robot.
    pub robot: UdpRobot,
}

impl Rig {
    /// Starts the server (dead-man `deadman_ms`), the proxy (transparent, seed `seed`)
    /// and the robot with the default (encrypted) seal, and waits until the server has the
    /// robot's first state.
    pub async fn start(deadman_ms: u64, seed: u64) -> Result<Rig> {
        Rig::start_sealed(deadman_ms, seed, SealMode::default()).await
    }

    /// [`Rig::start`] with the robot's link sealed in `seal`.
    pub async fn start_sealed(deadman_ms: u64, seed: u64, seal: SealMode) -> Result<Rig> {
        Rig::start_with(test_config(deadman_ms), seed, seal).await
    }

    /// [`Rig::start_sealed`] with the server's configuration `config` (the robot's dead-man
    /// is the server's).
    pub async fn start_with(config: ServerConfig, seed: u64, seal: SealMode) -> Result<Rig> {
        let deadman_ms = config.deadman_ms;
        let server = TestServer::start(config).await?;
        let proxy = Proxy::start(ProxyConfig {
            seed,
            capture: CAPTURE,
            ..ProxyConfig::new(server.udp)
        })
        .await?;
        let robot = UdpRobot::connect(UdpRobotConfig {
            server: proxy.addr(),
            token: TOKEN.into(),
            robot_id: ROBOT.into(),
            deadman: Duration::from_millis(deadman_ms),
            state_hz: 30.0,
            seal,
        })
        .await?;
        wait_for("robot state at the server", Duration::from_secs(5), || {
            server
                .robot_view(ROBOT)
                .filter(|r| r.state_age_ms.is_some())
        })
        .await?;
        Ok(Rig {
            server,
            proxy,
            robot,
        })
    }

    /// Puts the robot in follow mode and waits until it reports following (3 s at most).
    pub async fn follow(&self) -> Result<()> {
        self.server.instruct(ROBOT, "follow").await?;
        wait_for("follow mode", Duration::from_secs(3), || {
            self.robot.last().filter(|s| s.following)
        })
        .await?;
        Ok(())
    }

    /// Applies the same impairment in both directions.
    pub fn impair(&self, p: LinkParams) -> Result<()> {
        Ok(self.proxy.set_both(p)?)
    }

    /// Waits until the arm has been still (not moving) for 200 ms, then returns its
    /// end-effector position (metres).
    pub async fn settled(&self, timeout: Duration) -> Result<[f64; 3]> {
        self.robot.settled(timeout).await
    }
}
