//! A UDP impairment proxy over real sockets, driven by the protocol's link simulator.
//!
//! ```text
//!   client --udp--> [listen socket] --netsim::Link (to_upstream)--> [upstream socket] --udp--> upstream
//!   client <--udp-- [listen socket] <--netsim::Link (to_client)---- [upstream socket] <--udp-- upstream
//!                      blackout gate (both directions), bounded in-flight queue per direction
//! ```
//!
//! One client at a time: the last address that sent to the listen socket is the client
//! (a restarted client is picked up by its first datagram). The upstream sees the proxy's
//! own upstream socket, so the server treats the proxied peer as one UDP peer.
//!
//! Each direction owns a seeded [`Link`] fed with the proxy's clock (microseconds since
//! the proxy started), so loss, bursts, corruption, delay + jitter, reordering,
//! duplication and the rate limit are the same models the protocol's tests use in virtual
//! time. Parameters change live with [`Proxy::set_params`]: the old link keeps delivering
//! what it already holds while the new one takes new packets. A blackout
//! ([`Proxy::blackout`]) drops everything in both directions until it ends.
//!
//! The proxy is written here rather than taken from a crate because its whole point is to
//! run the project's own simulator over sockets; the event loop is a single tokio task.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use farhand_protocol::netsim::{DropReason, Link, LinkParams, NetsimError};
use farhand_protocol::session::Time;
use serde::Serialize;
use tokio::net::UdpSocket;
use tokio::sync::watch;
use tokio::time::Instant;

/// Largest datagram forwarded, bytes (larger ones are counted and dropped).
pub const MAX_DATAGRAM: usize = 65_507;
/// Default bound on packets held by one direction (in flight in the simulator).
pub const DEFAULT_MAX_IN_FLIGHT: usize = 4_096;

/// Errors of the proxy.
#[derive(Debug, thiserror::Error)]
pub enum ProxyError {
    /// Socket setup failed.
    #[error("proxy socket error: {0}")]
    Io(#[from] std::io::Error),
    /// Bad link parameters.
    #[error(transparent)]
    Link(#[from] NetsimError),
    /// Bad configuration.
    #[error("invalid proxy configuration: {0}")]
    Config(String),
}

/// The two directions through the proxy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Dir {
    /// Client -> upstream.
    ToUpstream,
    /// Upstream -> client.
    ToClient,
}

impl Dir {
    fn index(self) -> usize {
        self as usize
    }
}

/// How a proxy starts.
#[derive(Debug, Clone)]
pub struct ProxyConfig {
    /// Address to listen on for the client (`127.0.0.1:0` picks a port).
    pub listen: SocketAddr,
    /// Where datagrams from the client go.
    pub upstream: SocketAddr,
    /// Impairment client -> upstream.
    pub to_upstream: LinkParams,
    /// Impairment upstream -> client.
    pub to_client: LinkParams,
    /// Seed of the simulators (each direction derives its own).
    pub seed: u64,
    /// Most packets held by one direction; beyond it new packets are dropped and counted.
    pub max_in_flight: usize,
    /// Keep a copy of the first this many datagrams received in each direction (what a
    /// party on the path sees; [`Proxy::captured`]); at most [`MAX_CAPTURE`].
    pub capture: usize,
}

/// Most datagrams a proxy keeps per direction for [`Proxy::captured`].
pub const MAX_CAPTURE: usize = 100_000;

impl ProxyConfig {
    /// A transparent proxy on `127.0.0.1:0` in front of `upstream`.
    pub fn new(upstream: SocketAddr) -> Self {
        ProxyConfig {
            listen: SocketAddr::from(([127, 0, 0, 1], 0)),
            upstream,
            to_upstream: LinkParams::perfect(),
            to_client: LinkParams::perfect(),
            seed: 1,
            max_in_flight: DEFAULT_MAX_IN_FLIGHT,
            capture: 0,
        }
    }

    /// The same impairment in both directions.
    pub fn both(mut self, p: LinkParams) -> Self {
        self.to_upstream = p.clone();
        self.to_client = p;
        self
    }

    /// Checks the configuration.
    pub fn check(self) -> Result<Self, ProxyError> {
        if self.max_in_flight == 0 || self.max_in_flight > 1_000_000 {
            return Err(ProxyError::Config(format!(
                "max_in_flight must be in 1..=1000000, got {}",
                self.max_in_flight
            )));
        }
        if self.capture > MAX_CAPTURE {
            return Err(ProxyError::Config(format!(
                "capture must be at most {MAX_CAPTURE}, got {}",
                self.capture
            )));
        }
        let to_upstream = self.to_upstream.clone().check()?;
        let to_client = self.to_client.clone().check()?;
        Ok(ProxyConfig {
            to_upstream,
            to_client,
            ..self
        })
    }
}

/// Counters of one direction.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct DirCounters {
    /// Datagrams received from the sender side.
    pub received: u64,
    /// Datagrams written to the receiver side (duplicates included).
    pub forwarded: u64,
    /// Lost by the simulated wire.
    pub lost: u64,
    /// Dropped by the simulated rate limiter's full queue.
    pub queue_drops: u64,
    /// Dropped because the direction already held `max_in_flight` packets.
    pub overflow_drops: u64,
    /// Dropped during a blackout.
    pub blackout_drops: u64,
    /// Forwarded with bits flipped.
    pub corrupted: u64,
    /// Extra copies made.
    pub duplicated: u64,
    /// Held back so that later packets may overtake them.
    pub reordered: u64,
    /// Dropped because no client address is known yet (upstream -> client only).
    pub no_client: u64,
    /// Larger than [`MAX_DATAGRAM`].
    pub oversized: u64,
    /// Socket send errors.
    pub send_errors: u64,
}

/// Counters of both directions.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ProxyCounters {
    /// Client -> upstream.
    pub to_upstream: DirCounters,
    /// Upstream -> client.
    pub to_client: DirCounters,
}

impl ProxyCounters {
    /// The counters of one direction.
    pub fn dir(&self, d: Dir) -> &DirCounters {
        match d {
            Dir::ToUpstream => &self.to_upstream,
            Dir::ToClient => &self.to_client,
        }
    }

    fn dir_mut(&mut self, d: Dir) -> &mut DirCounters {
        match d {
            Dir::ToUpstream => &mut self.to_upstream,
            Dir::ToClient => &mut self.to_client,
        }
    }
}

#[derive(Debug)]
struct Shared {
    counters: ProxyCounters,
    /// New parameters per direction, taken by the event loop.
    pending: [Option<LinkParams>; 2],
    blackout_until: Option<Instant>,
    client: Option<SocketAddr>,
    /// Copies of the first datagrams received, per direction, and how many to keep.
    captured: [Vec<Vec<u8>>; 2],
    capture: usize,
}

/// A running proxy; stops when dropped or on [`Proxy::shutdown`].
#[derive(Debug)]
pub struct Proxy {
    addr: SocketAddr,
    upstream_local: SocketAddr,
    inject_client: Arc<UdpSocket>,
    inject_up: Arc<UdpSocket>,
    shared: Arc<Mutex<Shared>>,
    wake: watch::Sender<u64>,
    stop: watch::Sender<bool>,
    task: Option<tokio::task::JoinHandle<()>>,
}

fn lock(m: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    // A panic elsewhere while holding the lock leaves plain counters: keep using them.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Proxy {
    /// Binds the sockets and starts forwarding (needs a tokio runtime).
    pub async fn start(config: ProxyConfig) -> Result<Proxy, ProxyError> {
        let config = config.check()?;
        let listen = Arc::new(UdpSocket::bind(config.listen).await?);
        let bind_any: SocketAddr = if config.upstream.is_ipv4() {
            SocketAddr::from(([0, 0, 0, 0], 0))
        } else {
            SocketAddr::from(([0u16; 8], 0))
        };
        let bind_up = if config.upstream.ip().is_loopback() {
            SocketAddr::new(config.upstream.ip(), 0)
        } else {
            bind_any
        };
        let up = Arc::new(UdpSocket::bind(bind_up).await?);
        up.connect(config.upstream).await?;
        let addr = listen.local_addr()?;
        let upstream_local = up.local_addr()?;
        let epoch = Instant::now();
        let links = [
            DirState::new(
                config.to_upstream.clone(),
                config.seed.wrapping_mul(2).wrapping_add(1),
            )?,
            DirState::new(
                config.to_client.clone(),
                config.seed.wrapping_mul(2).wrapping_add(2),
            )?,
        ];
        let shared = Arc::new(Mutex::new(Shared {
            counters: ProxyCounters::default(),
            pending: [None, None],
            blackout_until: None,
            client: None,
            captured: [Vec::new(), Vec::new()],
            capture: config.capture,
        }));
        let (wake, wake_rx) = watch::channel(0u64);
        let (stop, stop_rx) = watch::channel(false);
        let (inject_client, inject_up) = (listen.clone(), up.clone());
        let ev = EventLoop {
            listen,
            up,
            shared: shared.clone(),
            links,
            epoch,
            seed: config.seed,
            generation: 0,
            max_in_flight: config.max_in_flight,
        };
        let task = tokio::spawn(ev.run(wake_rx, stop_rx));
        Ok(Proxy {
            addr,
            upstream_local,
            inject_client,
            inject_up,
            shared,
            wake,
            stop,
            task: Some(task),
        })
    }

    /// The address clients send to.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The local address of the socket facing the upstream (what the upstream sees).
    pub fn upstream_local_addr(&self) -> SocketAddr {
        self.upstream_local
    }

    /// The current client address, once one has sent a datagram.
    pub fn client(&self) -> Option<SocketAddr> {
        lock(&self.shared).client
    }

    /// Sends `bytes` as one datagram in direction `dir` from the proxy's own socket, as a
    /// party on the path would (the receiver sees the address it expects): for tests of
    /// what a forged datagram does. Not counted, not impaired. `Ok(false)` when no client
    /// has sent yet, so there is none to send to.
    pub async fn inject(&self, dir: Dir, bytes: &[u8]) -> std::io::Result<bool> {
        match dir {
            Dir::ToUpstream => self.inject_up.send(bytes).await.map(|_| true),
            Dir::ToClient => match self.client() {
                Some(a) => self.inject_client.send_to(bytes, a).await.map(|_| true),
                None => Ok(false),
            },
        }
    }

    /// Copies of the first datagrams received in direction `dir`, as they came (before
    /// any impairment), up to [`ProxyConfig::capture`].
    pub fn captured(&self, dir: Dir) -> Vec<Vec<u8>> {
        lock(&self.shared).captured[dir.index()].clone()
    }

    /// A snapshot of the counters.
    pub fn counters(&self) -> ProxyCounters {
        lock(&self.shared).counters
    }

    /// Changes one direction's impairment (packets already held still arrive).
    pub fn set_params(&self, dir: Dir, params: LinkParams) -> Result<(), ProxyError> {
        let p = params.check()?;
        lock(&self.shared).pending[dir.index()] = Some(p);
        self.wake.send_modify(|g| *g += 1);
        Ok(())
    }

    /// Changes both directions' impairment.
    pub fn set_both(&self, params: LinkParams) -> Result<(), ProxyError> {
        self.set_params(Dir::ToUpstream, params.clone())?;
        self.set_params(Dir::ToClient, params)
    }

    /// Drops every datagram in both directions for `duration` from now (packets already
    /// held by the simulator are dropped too when their time comes).
    pub fn blackout(&self, duration: Duration) {
        lock(&self.shared).blackout_until = Some(Instant::now() + duration);
        self.wake.send_modify(|g| *g += 1);
    }

    /// Whether a blackout is in force now.
    pub fn in_blackout(&self) -> bool {
        lock(&self.shared)
            .blackout_until
            .is_some_and(|t| Instant::now() < t)
    }

    /// Stops forwarding and waits for the task to end.
    pub async fn shutdown(mut self) {
        let _ = self.stop.send(true);
        if let Some(t) = self.task.take() {
            let _ = t.await;
        }
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        let _ = self.stop.send(true);
        if let Some(t) = self.task.take() {
            t.abort();
        }
    }
}

/// One direction: the current link and links being drained after a parameter change.
struct DirState {
    link: Link,
    retiring: Vec<Link>,
}

impl DirState {
    fn new(p: LinkParams, seed: u64) -> Result<Self, NetsimError> {
        Ok(DirState {
            link: Link::new(p, seed)?,
            retiring: Vec::new(),
        })
    }

    fn in_flight(&self) -> usize {
        self.link.in_flight() + self.retiring.iter().map(Link::in_flight).sum::<usize>()
    }

    fn next_delivery(&self) -> Option<Time> {
        std::iter::once(&self.link)
            .chain(self.retiring.iter())
            .filter_map(Link::next_delivery)
            .min()
    }

    fn poll(&mut self, now: Time) -> Option<Vec<u8>> {
        if let Some(p) = self.link.poll_deliver(now) {
            return Some(p);
        }
        for l in &mut self.retiring {
            if let Some(p) = l.poll_deliver(now) {
                return Some(p);
            }
        }
        self.retiring.retain(|l| l.in_flight() > 0);
        None
    }
}

struct EventLoop {
    listen: Arc<UdpSocket>,
    up: Arc<UdpSocket>,
    shared: Arc<Mutex<Shared>>,
    links: [DirState; 2],
    epoch: Instant,
    seed: u64,
    generation: u64,
    max_in_flight: usize,
}

impl EventLoop {
    fn now(&self) -> Time {
        Time(self.epoch.elapsed().as_micros() as u64)
    }

    fn at(&self, t: Time) -> Instant {
        self.epoch + Duration::from_micros(t.0)
    }

    fn apply_pending(&mut self) {
        let pending = {
            let mut s = lock(&self.shared);
            [s.pending[0].take(), s.pending[1].take()]
        };
        for (i, p) in pending.into_iter().enumerate() {
            if let Some(p) = p {
                self.generation += 1;
                let seed = self
                    .seed
                    .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                    .wrapping_add(self.generation * 2 + i as u64);
                // Parameters were checked by `set_params`.
                if let Ok(new) = Link::new(p, seed) {
                    let old = std::mem::replace(&mut self.links[i].link, new);
                    if old.in_flight() > 0 {
                        self.links[i].retiring.push(old);
                    }
                }
            }
        }
    }

    fn blacked_out(&self, now: Instant) -> bool {
        lock(&self.shared).blackout_until.is_some_and(|t| now < t)
    }

    fn offer(&mut self, dir: Dir, bytes: Vec<u8>) {
        let now_i = Instant::now();
        let now = self.now();
        let black = self.blacked_out(now_i);
        let st = &mut self.links[dir.index()];
        let full = st.in_flight() >= self.max_in_flight;
        let mut s = lock(&self.shared);
        if s.captured[dir.index()].len() < s.capture {
            s.captured[dir.index()].push(bytes.clone());
        }
        let c = s.counters.dir_mut(dir);
        c.received += 1;
        if bytes.len() > MAX_DATAGRAM {
            c.oversized += 1;
            return;
        }
        if black {
            c.blackout_drops += 1;
            return;
        }
        if full {
            c.overflow_drops += 1;
            return;
        }
        let fate = st.link.send(now, bytes);
        match fate.dropped {
            Some(DropReason::Lost) => c.lost += 1,
            Some(DropReason::QueueFull) => c.queue_drops += 1,
            None => {
                c.corrupted += u64::from(fate.corrupted);
                c.duplicated += u64::from(fate.duplicated);
                c.reordered += u64::from(fate.reordered);
            }
        }
    }

    async fn deliver_ready(&mut self) {
        let now = self.now();
        for dir in [Dir::ToUpstream, Dir::ToClient] {
            while let Some(p) = self.links[dir.index()].poll(now) {
                let (black, client) = {
                    let s = lock(&self.shared);
                    (
                        s.blackout_until.is_some_and(|t| Instant::now() < t),
                        s.client,
                    )
                };
                let r = if black {
                    lock(&self.shared).counters.dir_mut(dir).blackout_drops += 1;
                    continue;
                } else {
                    match dir {
                        Dir::ToUpstream => self.up.send(&p).await.map(|_| ()),
                        Dir::ToClient => match client {
                            Some(a) => self.listen.send_to(&p, a).await.map(|_| ()),
                            None => {
                                lock(&self.shared).counters.to_client.no_client += 1;
                                continue;
                            }
                        },
                    }
                };
                let mut s = lock(&self.shared);
                let c = s.counters.dir_mut(dir);
                match r {
                    Ok(()) => c.forwarded += 1,
                    Err(_) => c.send_errors += 1,
                }
            }
        }
    }

    async fn run(mut self, mut wake: watch::Receiver<u64>, mut stop: watch::Receiver<bool>) {
        // One byte more than the largest datagram so oversize is seen.
        let mut buf_a = vec![0u8; MAX_DATAGRAM + 1];
        let mut buf_b = vec![0u8; MAX_DATAGRAM + 1];
        loop {
            if *stop.borrow() {
                return;
            }
            self.apply_pending();
            let due = [Dir::ToUpstream, Dir::ToClient]
                .iter()
                .filter_map(|d| self.links[d.index()].next_delivery())
                .min()
                .map(|t| self.at(t));
            tokio::select! {
                biased;
                _ = stop.changed() => return,
                _ = wake.changed() => {}
                _ = async { tokio::time::sleep_until(due.unwrap_or_else(Instant::now)).await }, if due.is_some() => {
                    self.deliver_ready().await;
                }
                r = self.listen.recv_from(&mut buf_a) => {
                    if let Ok((n, from)) = r {
                        lock(&self.shared).client = Some(from);
                        let mut b = buf_a[..n].to_vec();
                        if n > MAX_DATAGRAM {
                            b = vec![0; MAX_DATAGRAM + 1];
                        }
                        self.offer(Dir::ToUpstream, b);
                        self.deliver_ready().await;
                    }
                }
                r = self.up.recv(&mut buf_b) => {
                    // Errors here are ICMP "port unreachable" while the upstream is down.
                    if let Ok(n) = r {
                        let b = buf_b[..n].to_vec();
                        self.offer(Dir::ToClient, b);
                        self.deliver_ready().await;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    async fn echo() -> (SocketAddr, tokio::task::JoinHandle<()>) {
        let s = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let a = s.local_addr().unwrap();
        let t = tokio::spawn(async move {
            let mut b = [0u8; 2048];
            while let Ok((n, from)) = s.recv_from(&mut b).await {
                let _ = s.send_to(&b[..n], from).await;
            }
        });
        (a, t)
    }

    async fn exchange(proxy: &Proxy, n: u32) -> (Arc<UdpSocket>, Vec<u32>) {
        let c = Arc::new(UdpSocket::bind("127.0.0.1:0").await.unwrap());
        c.connect(proxy.addr()).await.unwrap();
        // Read while sending, so the socket's receive buffer never overflows.
        let rc = c.clone();
        let reader = tokio::spawn(async move {
            let mut got = Vec::new();
            let mut b = [0u8; 64];
            let deadline = Instant::now() + Duration::from_secs(5);
            while let Ok(Ok(k)) = tokio::time::timeout_at(
                deadline.min(Instant::now() + Duration::from_millis(300)),
                rc.recv(&mut b),
            )
            .await
            {
                if k == 4 {
                    got.push(u32::from_le_bytes(b[..4].try_into().unwrap()));
                }
            }
            got
        });
        for i in 0..n {
            c.send(&i.to_le_bytes()).await.unwrap();
            // Pace the sends a little so the loopback buffers never overflow.
            if i % 20 == 19 {
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        }
        let got = reader.await.unwrap();
        (c, got)
    }

    #[tokio::test]
    async fn transparent_proxy_forwards_everything_in_order() {
        let (up, _t) = echo().await;
        let proxy = Proxy::start(ProxyConfig::new(up)).await.unwrap();
        let (_c, got) = exchange(&proxy, 200).await;
        assert_eq!(got, (0..200).collect::<Vec<_>>());
        let c = proxy.counters();
        assert_eq!(c.to_upstream.forwarded, 200);
        assert_eq!(c.to_client.forwarded, 200);
        proxy.shutdown().await;
    }

    #[tokio::test]
    async fn loss_and_duplication_show_in_counters_and_traffic() {
        let (up, _t) = echo().await;
        let p = LinkParams {
            loss: 0.2,
            duplicate: 0.1,
            ..LinkParams::default()
        };
        let cfg = ProxyConfig {
            to_upstream: p,
            ..ProxyConfig::new(up)
        };
        let proxy = Proxy::start(cfg).await.unwrap();
        let (_c, got) = exchange(&proxy, 1000).await;
        let c = proxy.counters();
        assert_eq!(c.to_upstream.received, 1000);
        assert!((120..=280).contains(&c.to_upstream.lost), "{c:?}");
        assert!(c.to_upstream.duplicated > 30, "{c:?}");
        assert_eq!(
            c.to_upstream.forwarded,
            1000 - c.to_upstream.lost + c.to_upstream.duplicated
        );
        assert_eq!(got.len() as u64, c.to_client.forwarded);
        let mut uniq = got.clone();
        uniq.sort_unstable();
        uniq.dedup();
        assert_eq!(uniq.len() as u64, 1000 - c.to_upstream.lost);
    }

    #[tokio::test]
    async fn blackout_drops_then_recovers_and_params_change_live() {
        let (up, _t) = echo().await;
        let proxy = Proxy::start(ProxyConfig::new(up)).await.unwrap();
        proxy.blackout(Duration::from_millis(300));
        let (c, got) = exchange(&proxy, 20).await;
        assert!(got.is_empty(), "{got:?}");
        assert_eq!(proxy.counters().to_upstream.blackout_drops, 20);
        assert!(!proxy.in_blackout());
        proxy
            .set_both(LinkParams {
                delay_ms: 30.0,
                ..LinkParams::default()
            })
            .unwrap();
        let sent = Instant::now();
        c.send(&7u32.to_le_bytes()).await.unwrap();
        let mut b = [0u8; 8];
        let n = tokio::time::timeout(Duration::from_secs(2), c.recv(&mut b))
            .await
            .unwrap()
            .unwrap();
        assert_eq!(&b[..n], &7u32.to_le_bytes());
        assert!(
            sent.elapsed() >= Duration::from_millis(55),
            "{:?}",
            sent.elapsed()
        );
        assert!(
            proxy
                .set_both(LinkParams {
                    loss: 2.0,
                    ..LinkParams::default()
                })
                .is_err()
        );
    }

    #[tokio::test]
    async fn corruption_flips_bits() {
        let (up, _t) = echo().await;
        let cfg = ProxyConfig::new(up).both(LinkParams {
            corrupt: 1.0,
            ..LinkParams::default()
        });
        let proxy = Proxy::start(cfg).await.unwrap();
        let (_c, got) = exchange(&proxy, 50).await;
        let c = proxy.counters();
        assert_eq!(c.to_upstream.corrupted, 50);
        // Two flips of 1-3 bits each never restore all 50 values.
        assert!(got.iter().zip(0u32..).any(|(g, i)| *g != i));
    }
}
