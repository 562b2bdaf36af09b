//! The UDP transport for robots: one sealed frame per datagram, one connection task per
//! peer address (the same task as for WebSockets, see [`crate::conn`]).
//!
//! ```text
//!   UdpSocket --recv_from--> init? --> challenge (stateless, same size)
//!                            demux by address --mpsc--> conn task (UdpIo: open) --seal--> send_to peer
//! ```
//!
//! Every datagram is sealed ([`crate::seal`]): the token never crosses the network and a
//! datagram nobody with the token made is dropped. A new address gets a task only when its
//! datagram is a sealed hello (a frame that decodes, with the Hello as frame 0 of the
//! control channel, a challenge nonce this server issued to that address within the last
//! minute, and a tag under the key both ends derive from the token) and only while the
//! connection limit allows. Anything else from an address without a session is counted
//! (`farhand_frame_errors_total` by reason: `bad_cookie`, `bad_tag`, `unsealed`,
//! `unencrypted`, `hello_rate` for encrypted hellos over the budget of key exchanges,
//! `unsolicited` for a valid frame that is not a hello, or the frame error) and dropped
//! without an answer: a source address on UDP can be forged, so an answer to garbage would
//! make the server a reflector, and a task per forged address would hold connection
//! slots, which WebSocket operators share, for the hello timeout. Two answers go without a
//! session: a plain (unsealed) hello gets a bye saying that UDP peers seal their
//! datagrams, no larger than the hello (its text cut short; none if it cannot be), since
//! nothing has shown that its sender reads that address; and a hello with a good challenge
//! nonce but a bad tag (a wrong token: the nonce shows the sender reads that address) gets
//! a bad-token bye, at most about twice its size. Neither is sealed, so a robot takes them as a reason to
//! report, not as proof. Datagrams for a peer whose queue is full are dropped (UDP
//! semantics). Datagrams larger than a frame are read into a bounded buffer and reported
//! as oversized.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::Arc;

use farhand_protocol::message::{ByeReason, Role};
use farhand_protocol::{Frame, Message, channel, frame::MAX_FRAME};
use tokio::net::UdpSocket;
use tokio::sync::mpsc;

use crate::config::UdpSealPolicy;
use crate::conn::{self, ConnSlot, Inbound, PeerIo, Preauth};
use crate::hub::Hub;
use crate::seal::{self, CookieKey, Dir, Opened, SealMode, SessionKey};

/// Datagrams queued per peer.
pub const PEER_QUEUE: usize = 128;
/// Most datagrams per second that fail their tag and their CRC (line noise, or garbage sent
/// from the peer's address) handed to the session, which counts them and NACKs what they
/// claim to be; past it they are counted here and dropped. Far below the session's frame
/// rate limit: what anyone can send from a forged address must never end a session as a
/// flood. The same budget bounds the checks of datagrams that look like a new incarnation's
/// hello (an X25519 exchange each, when encrypted).
pub const NOISE_PER_SEC: f64 = 50.0;

/// Most encrypted hellos a second, from addresses without a session, whose X25519 exchange
/// the server computes (about 60 us each: what a sender without the token can make it do
/// with hellos from its own address); past it they are counted (`hello_rate`) and dropped,
/// and a real robot's session sends its hello again.
pub const HELLO_EXCHANGES_PER_SEC: f64 = 200.0;

/// A token bucket of `rate` a second, as deep as one second's worth.
#[derive(Debug)]
struct Bucket {
    tokens: f64,
    rate: f64,
    at: std::time::Instant,
}

impl Bucket {
    fn new(rate: f64) -> Bucket {
        Bucket {
            tokens: rate,
            rate,
            at: std::time::Instant::now(),
        }
    }

    fn take(&mut self, now: std::time::Instant) -> bool {
        self.tokens =
            (self.tokens + now.duration_since(self.at).as_secs_f64() * self.rate).min(self.rate);
        self.at = now;
        let ok = self.tokens >= 1.0;
        if ok {
            self.tokens -= 1.0;
        }
        ok
    }
}

/// Receive buffer: larger than any sealed frame so an oversized datagram is seen as such.
pub const RECV_BUFFER: usize = 2048;

/// The transport of one UDP peer.
#[derive(Debug)]
pub struct UdpIo {
    rx: mpsc::Receiver<Inbound>,
    socket: Arc<UdpSocket>,
    peer: SocketAddr,
    key: SessionKey,
    cookies: Arc<CookieKey>,
    hub: Arc<Hub>,
    /// Noise handed to the session (and new-incarnation checks), per second.
    noise: Bucket,
}

impl UdpIo {
    fn noise_allowed(&mut self) -> bool {
        self.noise.take(std::time::Instant::now())
    }

    /// A datagram that does not open under this session's key may be the sealed hello of
    /// a new incarnation of the peer (a robot restarted on the same address and port): its
    /// own nonces, a challenge this server issued to this address, a tag under its own key.
    /// The connection task decides what a hello after the welcome means.
    fn new_incarnation_hello(&self, d: &[u8]) -> Option<Vec<u8>> {
        let p = seal::hello_parts(d)?;
        let now_s = self.hub.epoch.elapsed().as_secs();
        let mut key = self
            .cookies
            .session_key(now_s, &self.peer, self.hub.token.as_bytes(), &p)?;
        match key.open(Dir::ToServer, d) {
            Opened::Authentic(frame) => Some(frame.into_owned()),
            _ => None,
        }
    }
}

impl PeerIo for UdpIo {
    async fn recv(&mut self) -> Inbound {
        loop {
            match self.rx.recv().await {
                None => return Inbound::Closed,
                Some(Inbound::Binary(d)) => {
                    let opened = self.key.open(Dir::ToServer, &d);
                    // Not this session's: it may be the hello of a new incarnation, in
                    // either mode (asked before noise: an encrypted hello does not pass its
                    // CRC as it stands). Checking one costs an X25519 exchange (about
                    // 0.1 ms), so such checks share the noise budget.
                    if !matches!(opened, Opened::Authentic(_))
                        && seal::hello_parts(&d).is_some()
                        && self.noise_allowed()
                        && let Some(hello) = self.new_incarnation_hello(&d)
                    {
                        return Inbound::Binary(hello);
                    }
                    match opened {
                        Opened::Authentic(frame) => return Inbound::Binary(frame.into_owned()),
                        // Longer than any frame: not the peer's (its frames are checked
                        // before they are sealed), and what fails the seal never ends the
                        // session, so it is counted and dropped.
                        Opened::Noise(frame) if frame.len() > MAX_FRAME => {
                            self.hub.metrics.frame_error("oversized");
                        }
                        // Line noise: the session counts it (and NACKs what it claims to be).
                        Opened::Noise(frame) if self.noise_allowed() => {
                            return Inbound::Binary(frame.to_vec());
                        }
                        Opened::Noise(frame) => {
                            let why = farhand_protocol::FrameView::new_checked(frame)
                                .err()
                                .map_or("crc_mismatch", |e| e.name());
                            self.hub.metrics.frame_error(why);
                        }
                        Opened::Forged => {
                            self.hub.metrics.frame_error("bad_tag");
                            tracing::debug!(peer = %self.peer, "udp datagram with a bad seal dropped");
                        }
                    }
                }
                // Anyone can send a datagram from the peer's address: one too long to
                // open is counted and dropped, never taken as the peer's protocol error.
                Some(Inbound::Oversized(n)) => {
                    self.hub.metrics.frame_error("oversized");
                    tracing::debug!(peer = %self.peer, bytes = n, "oversized udp datagram dropped");
                }
                Some(other) => return other,
            }
        }
    }

    async fn send(&mut self, bytes: Vec<u8>) -> Result<(), ()> {
        let d = self.key.seal(Dir::ToRobot, &bytes, false);
        // A full socket buffer drops the datagram, as the network would.
        let _ = self.socket.send_to(&d, self.peer).await;
        Ok(())
    }

    async fn close(&mut self) {
        self.rx.close();
    }

    fn is_datagram(&self) -> bool {
        true
    }

    fn transport(&self) -> &'static str {
        match self.key.mode() {
            SealMode::Authenticated => "udp (authenticated)",
            SealMode::Encrypted => "udp (encrypted)",
        }
    }
}

/// Serves robots on `socket` until shutdown.
pub async fn serve(hub: Arc<Hub>, socket: UdpSocket) {
    let socket = Arc::new(socket);
    let cookies = match CookieKey::random() {
        Ok(k) => Arc::new(k),
        Err(e) => {
            tracing::error!(error = %e, "no random source for UDP challenges: UDP robots are not served");
            return;
        }
    };
    let mut peers: HashMap<SocketAddr, mpsc::Sender<Inbound>> = HashMap::new();
    let mut exchanges = Bucket::new(HELLO_EXCHANGES_PER_SEC);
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
        let now_s = hub.epoch.elapsed().as_secs();
        // A challenge for every init, from any address: a robot restarted on the same
        // address and port needs one too. Stateless, and no larger than the init.
        if let Some(init) = seal::Init::parse(&buf[..n]) {
            let Some(challenge) = cookies.challenge(now_s, &from, &init) else {
                tracing::warn!("udp: no random key for this cookie window; init unanswered");
                continue;
            };
            let _ = socket.send_to(&challenge, from).await;
            hub.metrics
                .udp_challenges
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            continue;
        }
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
        let key = match judge_new_peer(&hub, &cookies, &mut exchanges, now_s, &from, &msg) {
            NewPeer::Open(key) => *key,
            NewPeer::Answer(bytes) => {
                let _ = socket.send_to(&bytes, from).await;
                continue;
            }
            NewPeer::Drop => continue,
        };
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
            key,
            cookies: cookies.clone(),
            hub: hub.clone(),
            noise: Bucket::new(NOISE_PER_SEC),
        };
        let hub = hub.clone();
        tokio::spawn(async move {
            let _slot = slot;
            // Only a sealed hello opens a UDP session, and it is judged at once: no pending
            // count. Its tag proved the token, so the hello's own token field may be empty.
            conn::run(hub, io, Role::Robot, Preauth::Token, None, from.to_string()).await;
        });
    }
}

/// What to do with a datagram from an address without a session.
enum NewPeer {
    /// A sealed hello: open a session with this key (boxed: keys are large).
    Open(Box<SessionKey>),
    /// Answer this (a bye) and drop it.
    Answer(Vec<u8>),
    /// Drop it (counted).
    Drop,
}

/// [`unsealed_bye`] no larger than `limit` bytes (its text cut short), or none: the answer
/// to a datagram whose source address nothing has verified must not be larger than it (a
/// forged address would otherwise draw more traffic than it sent).
fn unsealed_bye_within(reason: ByeReason, text: &str, limit: usize) -> Option<Vec<u8>> {
    let overhead = unsealed_bye(reason, "").len();
    let mut end = limit.checked_sub(overhead)?.min(text.len());
    loop {
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let b = unsealed_bye(reason, &text[..end]);
        if b.len() <= limit {
            return Some(b);
        }
        end = end.checked_sub(1)?;
    }
}

fn unsealed_bye(reason: ByeReason, text: &str) -> Vec<u8> {
    Frame::new(
        channel::CONTROL,
        0,
        Message::Bye {
            reason,
            text: text.into(),
        },
    )
    .to_bytes()
}

/// Judges a datagram from an address without a session (see the module docs); counts why
/// it opens none.
fn judge_new_peer(
    hub: &Hub,
    cookies: &CookieKey,
    exchanges: &mut Bucket,
    now_s: u64,
    from: &SocketAddr,
    msg: &Inbound,
) -> NewPeer {
    let bytes = match msg {
        Inbound::Binary(b) => b,
        Inbound::Oversized(_) => return dropped(hub, "oversized"),
        Inbound::Text(_) | Inbound::Control | Inbound::Closed => {
            return dropped(hub, "unsolicited");
        }
    };
    if let Some(p) = seal::hello_parts(bytes) {
        let Some(window) =
            cookies.check(now_s, from, p.mode, &p.cn, p.robot_public.as_ref(), &p.sn)
        else {
            return dropped(hub, "bad_cookie");
        };
        // An authenticated hello is judged as a frame before its tag is computed; an
        // encrypted one can be read only once it has opened.
        if p.mode == SealMode::Authenticated
            && let Some(not_hello) = not_a_hello(hub, p.frame)
        {
            return not_hello;
        }
        let refuse = || {
            hub.metrics.frame_error("bad_tag");
            tracing::info!(peer = %from, seal = %p.mode, "udp hello sealed with another token: refused");
            NewPeer::Answer(unsealed_bye(
                ByeReason::BadToken,
                match p.mode {
                    SealMode::Authenticated => "the hello's tag does not match this server's token",
                    SealMode::Encrypted => {
                        "the hello does not open under this server's token (or it was damaged on the way)"
                    }
                },
            ))
        };
        if p.mode == SealMode::Encrypted && !exchanges.take(std::time::Instant::now()) {
            return dropped(hub, "hello_rate");
        }
        // The cookie holds; no key here is an encrypted hello whose public key makes no
        // exchange (a point of small order): as good as a wrong token.
        let Some(mut key) = cookies.session_key_in(window, hub.token.as_bytes(), &p) else {
            return refuse();
        };
        let Opened::Authentic(frame) = key.open(Dir::ToServer, bytes) else {
            return refuse();
        };
        if let Some(not_hello) = not_a_hello(hub, &frame) {
            return not_hello;
        }
        if p.mode == SealMode::Authenticated && hub.config.udp_seal == UdpSealPolicy::Encrypted {
            hub.metrics.frame_error("unencrypted");
            tracing::info!(peer = %from, "udp robot without encryption refused (udp_seal = encrypted)");
            return NewPeer::Answer(unsealed_bye(
                ByeReason::ProtocolError,
                "this server takes encrypted UDP robots only (farhand robot --seal encrypted)",
            ));
        }
        return NewPeer::Open(Box::new(key));
    }
    match Frame::decode(bytes) {
        Ok(f) if conn::opens_a_session(&f) => {
            hub.metrics.frame_error("unsealed");
            match unsealed_bye_within(
                ByeReason::ProtocolError,
                "sealed datagrams only (docs/PROTOCOL.md)",
                bytes.len(),
            ) {
                Some(b) => NewPeer::Answer(b),
                None => NewPeer::Drop,
            }
        }
        Ok(_) => dropped(hub, "unsolicited"),
        Err(e) => dropped(hub, e.name()),
    }
}

/// `None` when `frame` is a hello that may open a session; else what to do with it.
fn not_a_hello(hub: &Hub, frame: &[u8]) -> Option<NewPeer> {
    match Frame::decode(frame) {
        Ok(f) if conn::opens_a_session(&f) => None,
        Ok(_) => Some(dropped(hub, "unsolicited")),
        Err(e) => Some(dropped(hub, e.name())),
    }
}

fn dropped(hub: &Hub, why: &str) -> NewPeer {
    hub.metrics.frame_error(why);
    tracing::debug!(
        reason = why,
        "udp datagram from an address without a session dropped"
    );
    NewPeer::Drop
}
