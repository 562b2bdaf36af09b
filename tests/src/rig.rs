//! Server + proxy + UDP robot, wired together:
//! `robot --udp--> proxy --udp--> server`, handshake over a clean link, then impairment.

use std::time::Duration;

use anyhow::Result;
use farhand_protocol::netsim::LinkParams;

use crate::proxy::{Proxy, ProxyConfig};
use crate::robot::{UdpRobot, UdpRobotConfig};
use crate::server::{TOKEN, TestServer, test_config, wait_for};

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
    /// and the robot, and waits until the server has the robot's first state.
    pub async fn start(deadman_ms: u64, seed: u64) -> Result<Rig> {
        let server = TestServer::start(test_config(deadman_ms)).await?;
        let proxy = Proxy::start(ProxyConfig {
            seed,
            ..ProxyConfig::new(server.udp)
        })
        .await?;
        let robot = UdpRobot::connect(UdpRobotConfig {
            server: proxy.addr(),
            token: TOKEN.into(),
            robot_id: ROBOT.into(),
            deadman: Duration::from_millis(deadman_ms),
            state_hz: 30.0,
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

    /// Applies the same impairment in both directions.
    pub fn impair(&self, p: LinkParams) -> Result<()> {
        Ok(self.proxy.set_both(p)?)
    }

    /// Waits until the arm has been still (not moving) for 200 ms, then returns its
    /// end-effector position (metres).
    pub async fn settled(&self, timeout: Duration) -> Result<[f64; 3]> {
        // The still window must lie after this call: an instruction executed just before
        // it starts moving the arm at the next control step, inside the window.
        let called = tokio::time::Instant::now();
        wait_for("arm to settle", timeout, || {
            let l = self.robot.log();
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
}
