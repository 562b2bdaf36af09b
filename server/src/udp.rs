//! The UDP transport for robots: one frame per datagram, one connection task per peer
//! address (the same task as for WebSockets, see [`crate::conn`]).
//!
//! ```text
//!   UdpSocket --recv_from--> demux by address --mpsc--> conn task (UdpIo) --send_to--> peer
//! ```
//!
//! A new address gets a task only when its datagram is a hello (a frame that decodes, with
//! the Hello as frame 0 of the control channel) and only while the connection limit allows.
//! Anything else from an address without a session is counted (`farhand_frame_errors_total`
//! by reason, `unsolicited` for a valid frame that is not a hello) and dropped without an
//! answer: a source address on UDP can be forged, so an answer to garbage would make the
//! server a reflector (a bye is several times the size of a few bytes of garbage), and a
//! task per forged address would hold connection slots, which WebSocket operators share,
//! for the hello timeout. The answers a hello can draw (welcome, or a bye for a wrong
//! token) are at most about twice its size. Datagrams for a peer whose queue is full are
//! dropped (UDP semantics). Datagrams larger than a frame are read into a bounded buffer
//! and reported as oversized.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::Arc;

use farhand_protocol::Frame;
use farhand_protocol::message::Role;
use tokio::net::UdpSocket;
use tokio::sync::mpsc;

use crate::conn::{self, ConnSlot, Inbound, PeerIo, Preauth};
use crate::hub::Hub;

/// Datagrams queued per peer.
pub const PEER_QUEUE: usize = 128;
/// Receive buffer: larger than any frame so an oversized datagram is seen as such.
pub const RECV_BUFFER: usize = 2048;

/// The transport of one UDP peer.
#[derive(Debug)]
pub struct UdpIo {
    rx: mpsc::Receiver<Inbound>,
    socket: Arc<UdpSocket>,
    peer: SocketAddr,
}

impl PeerIo for UdpIo {
    async fn recv(&mut self) -> Inbound {
        self.rx.recv().await.unwrap_or(Inbound::Closed)
    }

    async fn send(&mut self, bytes: Vec<u8>) -> Result<(), ()> {
        // A full socket buffer drops the datagram, as the network would.
        let _ = self.socket.send_to(&bytes, self.peer).await;
        Ok(())
    }

    async fn close(&mut self) {
        self.rx.close();
    }

    fn transport(&self) -> &'static str {
        "udp"
    }
}

/// Serves robots on `socket` until shutdown.
pub async fn serve(hub: Arc<Hub>, socket: UdpSocket) {
    let socket = Arc::new(socket);
    let mut peers: HashMap<SocketAddr, mpsc::Sender<Inbound>> = HashMap::new();
    let mut buf = vec![0u8; RECV_BUFFER];
    let mut shutdown = hub.shutdown_watch();
    loop {
        let (n, from) = tokio::select! {
            r = socket.recv_from(&mut buf) => match r {
                Ok(x) => x,
                Err(e) => {
                    // ICMP errors surface here on some systems; keep serving.
                    tracing::debug!(error = %e, "udp recv");
                    continue;
                }
            },
            _ = shutdown.changed() => {
                // Tasks see the shutdown themselves; dropping the senders ends the rest.
                tokio::time::sleep(std::time::Duration::from_millis(200)).await;
                return;
            }
        };
        let msg = if n >= RECV_BUFFER {
            Inbound::Oversized(n)
        } else {
            Inbound::Binary(buf[..n].to_vec())
        };
        if let Some(tx) = peers.get(&from) {
            if !tx.is_closed() {
                let _ = tx.try_send(msg);
                continue;
            }
            peers.remove(&from);
        }
        peers.retain(|_, tx| !tx.is_closed());
        if !may_open_session(&hub, &msg) {
            continue;
        }
        let Some(slot) = ConnSlot::acquire(&hub) else {
            hub.metrics
                .ws_refused
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            continue;
        };
        let (tx, rx) = mpsc::channel(PEER_QUEUE);
        let _ = tx.try_send(msg);
        peers.insert(from, tx);
        let io = UdpIo {
            rx,
            socket: socket.clone(),
            peer: from,
        };
        let hub = hub.clone();
        tokio::spawn(async move {
            let _slot = slot;
            // Only a hello opens a UDP session, and it is judged at once: no pending count.
            conn::run(hub, io, Role::Robot, Preauth::None, None, from.to_string()).await;
        });
    }
}

/// Whether a datagram from an address without a session may open one (see the module
/// docs); counts why not.
fn may_open_session(hub: &Hub, msg: &Inbound) -> bool {
    let why = match msg {
        Inbound::Binary(bytes) => match Frame::decode(bytes) {
            Ok(f) if conn::opens_a_session(&f) => return true,
            Ok(_) => "unsolicited",
            Err(e) => e.name(),
        },
        Inbound::Oversized(_) => "oversized",
        Inbound::Text(_) | Inbound::Closed => "unsolicited",
    };
    hub.metrics.frame_error(why);
    tracing::debug!(
        reason = why,
        "udp datagram from an address without a session dropped"
    );
    false
}
