//! The robot's end of the UDP transport: resolve, bind, the sealed handshake
//! ([`crate::seal`]), then the hello until the welcome; afterwards a sealed
//! [`Wire`] on a connected socket. The robot agent (`farhand robot --connect udp://...`)
//! and the test suite's UDP robot both start their links here.
//!
//! ```text
//!   udp://host:port --lookup--> SocketAddr --bind (loopback for a loopback server)--> connect
//!   INIT --> CHALLENGE --> SealedPeer (key from the token, authenticated or encrypted)
//!   Hello (no token: the seal proves it) as frame 0 of CONTROL, retransmitted by the
//!   session until Welcome (or a sealed Bye), within the timeout
//! ```
//!
//! An unsealed bye (a plain-hello refusal or a wrong token, [`crate::udp`]) is no proof of
//! anything, since anyone can send one from the server's address, so it never ends the
//! attempt early; it only says why, if no welcome comes.

use std::net::SocketAddr;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use farhand_protocol::message::{Hello, Role, Welcome};
use farhand_protocol::session::Event;
use farhand_protocol::{Frame, Message};
use tokio::net::UdpSocket;
use tokio::time::Instant;

use crate::seal::{self, Opened, SealMode, SealedPeer};
use crate::wire::Wire;

/// Receive buffer of the robot's socket (larger than any sealed frame).
pub const RECV_BUFFER: usize = 4096;

/// A welcomed, sealed UDP link to a server.
#[derive(Debug)]
pub struct UdpLink {
    /// The socket, connected to the server.
    pub sock: UdpSocket,
    /// The seal of this session.
    pub peer: SealedPeer,
    /// The protocol session (its hello acknowledged by the welcome).
    pub wire: Wire,
    /// The server's welcome.
    pub welcome: Welcome,
    /// The socket's local address.
    pub local: SocketAddr,
}

/// The `host:port` of a `udp://host:port` URL (a path, query or user is refused: UDP
/// has no endpoints).
pub fn host_port(url: &str) -> Result<&str> {
    let rest = url
        .trim()
        .strip_prefix("udp://")
        .ok_or_else(|| anyhow!("{url:?} is not a udp:// URL"))?;
    let hostport = rest.trim_end_matches('/');
    if hostport.contains(['/', '?', '#', '@']) {
        bail!("a udp:// URL is udp://host:port, without a path, query or user, got {url:?}");
    }
    if !hostport
        .rsplit_once(':')
        .is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok_and(|p| p != 0))
    {
        bail!("a udp:// URL needs a host and a port (udp://host:port), got {url:?}");
    }
    Ok(hostport)
}

/// The address of a `udp://host:port` URL ([`host_port`]), resolved: the first address
/// the resolver gives.
pub async fn resolve(url: &str) -> Result<SocketAddr> {
    let hostport = host_port(url)?;
    // `[::1]:9000` and `host:9000` both resolve as they are.
    tokio::net::lookup_host(hostport)
        .await
        .with_context(|| format!("cannot resolve {hostport}"))?
        .next()
        .ok_or_else(|| anyhow!("{hostport} resolves to no address"))
}

/// Connects as robot `robot_id`: the sealed handshake (in `mode`), then the hello until
/// the welcome, all within `timeout`.
pub async fn connect(
    server: SocketAddr,
    token: &str,
    mode: SealMode,
    robot_id: &str,
    timeout: Duration,
) -> Result<UdpLink> {
    let bind: SocketAddr = match server {
        SocketAddr::V4(a) if a.ip().is_loopback() => SocketAddr::new(server.ip(), 0),
        SocketAddr::V4(_) => SocketAddr::from(([0, 0, 0, 0], 0)),
        SocketAddr::V6(_) => SocketAddr::from(([0u16; 8], 0)),
    };
    let sock = UdpSocket::bind(bind)
        .await
        .with_context(|| format!("cannot bind a UDP socket on {bind}"))?;
    sock.connect(server)
        .await
        .with_context(|| format!("cannot address {server}"))?;
    let local = sock.local_addr()?;
    let deadline = Instant::now() + timeout;
    let mut peer = seal::handshake(&sock, token, mode, timeout)
        .await
        .with_context(|| format!("sealed handshake with {server}"))?;
    // The seal proves the token: the hello does not carry it.
    let mut wire = Wire::hello(Instant::now(), Hello::new(Role::Robot, "", robot_id));
    let mut buf = vec![0u8; RECV_BUFFER];
    let mut hint = None;
    loop {
        for b in wire.transmit() {
            // Fails only with an ICMP error from an earlier datagram: the next try tells.
            let _ = sock.send(&peer.seal(&b)).await;
        }
        let wake = wire.deadline().map_or(deadline, |t| t.min(deadline));
        match tokio::time::timeout_at(wake, sock.recv(&mut buf)).await {
            Err(_) if wake >= deadline => {
                return Err(match hint {
                    Some(h) => anyhow!(
                        "no welcome from {server} within {timeout:?}; it said (unsealed): {h}"
                    ),
                    None => anyhow!("no welcome from {server} within {timeout:?}"),
                });
            }
            Err(_) => wire.timeout(),
            Ok(Ok(n)) => match peer.open(&buf[..n]) {
                Opened::Authentic(f) => wire.input(&f),
                Opened::Noise(f) => wire.input(f),
                Opened::Forged => {
                    if let Ok(Frame {
                        message: Message::Bye { reason, text },
                        ..
                    }) = Frame::decode(&buf[..n])
                    {
                        hint = Some(format!("{reason}: {text}"));
                    }
                }
            },
            // An ICMP error (nothing listens there yet): wait a little, the session retries.
            Ok(Err(_)) => tokio::time::sleep(Duration::from_millis(50)).await,
        }
        for ev in wire.events() {
            match ev {
                Event::Message {
                    message: Message::Welcome(welcome),
                    ..
                } => {
                    // The welcome's acknowledgement.
                    for b in wire.transmit() {
                        let _ = sock.send(&peer.seal(&b)).await;
                    }
                    return Ok(UdpLink {
                        sock,
                        peer,
                        wire,
                        welcome,
                        local,
                    });
                }
                Event::Message {
                    message: Message::Bye { reason, text },
                    ..
                } => bail!("refused by {server}: {reason}: {text}"),
                _ => {}
            }
        }
    }
}

impl UdpLink {
    /// Seals and sends what the session has ready; the bytes sent (frames and seals).
    /// A send that fails (an ICMP error while the server is away) loses that datagram,
    /// which the session treats as loss.
    pub async fn flush(&mut self) -> u64 {
        let mut n = 0;
        for b in self.wire.transmit() {
            let d = self.peer.seal(&b);
            if self.sock.send(&d).await.is_ok() {
                n += d.len() as u64;
            }
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::resolve;

    #[tokio::test]
    async fn udp_urls_resolve_or_say_what_is_wrong() {
        assert_eq!(
            resolve("udp://127.0.0.1:9000").await.unwrap(),
            "127.0.0.1:9000".parse().unwrap()
        );
        assert_eq!(
            resolve("udp://[::1]:9000/").await.unwrap(),
            "[::1]:9000".parse().unwrap()
        );
        assert!(resolve("udp://localhost:9000").await.is_ok());
        for (bad, says) in [
            ("ws://127.0.0.1:9000", "not a udp:// URL"),
            ("udp://127.0.0.1", "needs a host and a port"),
            ("udp://127.0.0.1:0", "needs a host and a port"),
            ("udp://:9000", "needs a host and a port"),
            ("udp://127.0.0.1:9000/ws/robot", "without a path"),
            ("udp://u@127.0.0.1:9000", "without a path"),
        ] {
            let e = resolve(bad).await.unwrap_err().to_string();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }
}
