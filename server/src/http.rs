//! The HTTP accept loop: hyper's HTTP/1 server with a deadline for request heads and caps
//! on open TCP connections, in total and per IP address.
//!
//! `axum::serve` installs no timer in hyper, so hyper's header-read timeout never fires
//! there, and it caps nothing: a client that opens connections and sends half a request
//! head (or nothing) holds each one, with its task and file descriptor, forever, and
//! enough of them starve every operator and robot of new connections. This loop does what
//! `axum::serve` does (one task per connection, upgrades for WebSockets, a graceful drain
//! on shutdown) and also:
//!
//! - **header deadline** ([`HttpLimits::header_timeout`]): a request head must arrive
//!   whole within it, counted from the connection's start or, on a kept-alive
//!   connection, from the end of the previous response, so it also closes idle
//!   kept-alive connections (browsers reopen them without the user noticing). Upgraded
//!   WebSockets are past it: their sessions have their own Hello and idle timeouts.
//! - **connection caps** ([`HttpLimits::max_connections`], [`HttpLimits::max_per_ip`]):
//!   a connection over either cap is answered `503` with `Retry-After` and closed; one
//!   host cannot take every place. An upgraded connection keeps its place until the
//!   WebSocket closes (the place travels with the stream).
//!
//! - **TLS** (optional, [`crate::tls`]): the handshake runs in the connection's task
//!   under the same deadline; a failed or slow one closes the connection, and plain HTTP
//!   gets a `400` that says to use `https://`.
//!
//! ```text
//!   accept --over a cap?--> 503, close            (farhand_http_refused_total)
//!      |
//!      +--> task: [TLS handshake --failed or slow--> closed (farhand_tls_handshake_failures_total)]
//!                 hyper http1 (timer, header deadline, upgrades) --> app router
//!                   head too slow --> closed      (farhand_http_header_timeouts_total)
//!                   API body too slow --> 408, closed (farhand_http_body_timeouts_total)
//! ```

use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::sync::atomic::Ordering::Relaxed;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::Router;
use axum::extract::ConnectInfo;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Semaphore, watch};
use tower::ServiceExt as _;

use crate::hub::Hub;
use crate::tls::Tls;

/// The limits of [`serve`] (from `ServerConfig::http_limits`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HttpLimits {
    /// Most open TCP connections (HTTP requests and WebSockets together).
    pub max_connections: usize,
    /// Most open TCP connections from one IP address.
    pub max_per_ip: usize,
    /// Time a request head has to arrive whole.
    pub header_timeout: Duration,
}

/// The answer to a connection over a cap (the connection closes after it).
const REFUSAL: &[u8] = b"HTTP/1.1 503 Service Unavailable\r\n\
content-type: application/json\r\n\
retry-after: 5\r\n\
connection: close\r\n\
content-length: 33\r\n\r\n\
{\"error\":\"too many connections\"}\n";

/// The answer to plain HTTP on a TLS listener (the connection closes after it).
const PLAIN_ON_TLS: &[u8] = b"HTTP/1.1 400 Bad Request\r\n\
content-type: application/json\r\n\
connection: close\r\n\
content-length: 60\r\n\r\n\
{\"error\":\"this server speaks HTTPS: open it with https://\"}\n";

/// The first byte of a TLS connection (a handshake record).
const TLS_HANDSHAKE: u8 = 0x16;

/// Refusals being written at once; beyond this a refused connection is closed unanswered.
const MAX_REFUSALS_IN_FLIGHT: usize = 64;

/// How long a refused connection may take to read its answer.
const REFUSAL_LINGER: Duration = Duration::from_secs(1);

/// How long the drain on shutdown waits for requests still being answered.
const DRAIN_TIMEOUT: Duration = Duration::from_secs(5);

/// Open connections, in total and per address.
#[derive(Debug, Default)]
struct Open {
    total: usize,
    per_ip: HashMap<IpAddr, usize>,
}

/// One open connection's place ([`Tracker::admit`]); dropping it frees the place.
#[derive(Debug)]
struct Place {
    tracker: Arc<Tracker>,
    ip: IpAddr,
}

impl Drop for Place {
    fn drop(&mut self) {
        let mut o = self.tracker.lock();
        o.total = o.total.saturating_sub(1);
        if let Some(n) = o.per_ip.get_mut(&self.ip) {
            *n = n.saturating_sub(1);
            if *n == 0 {
                o.per_ip.remove(&self.ip);
            }
        }
        self.tracker
            .hub
            .metrics
            .http_connections
            .store(o.total as u64, Relaxed);
    }
}

/// A connection's stream with its place: the place is freed when the stream is dropped,
/// which for an upgraded connection is when its WebSocket closes.
#[derive(Debug)]
struct Counted {
    tcp: TcpStream,
    _place: Place,
}

impl AsyncRead for Counted {
    fn poll_read(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.tcp).poll_read(cx, buf)
    }
}

impl AsyncWrite for Counted {
    fn poll_write(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &[u8],
    ) -> std::task::Poll<std::io::Result<usize>> {
        std::pin::Pin::new(&mut self.tcp).poll_write(cx, buf)
    }
    fn poll_flush(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.tcp).poll_flush(cx)
    }
    fn poll_shutdown(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.tcp).poll_shutdown(cx)
    }
    fn poll_write_vectored(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> std::task::Poll<std::io::Result<usize>> {
        std::pin::Pin::new(&mut self.tcp).poll_write_vectored(cx, bufs)
    }
    fn is_write_vectored(&self) -> bool {
        self.tcp.is_write_vectored()
    }
}

/// The connection counts and the limits they are held to.
#[derive(Debug)]
struct Tracker {
    limits: HttpLimits,
    open: Mutex<Open>,
    hub: Arc<Hub>,
}

impl Tracker {
    fn lock(&self) -> std::sync::MutexGuard<'_, Open> {
        self.open.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A place for a connection from `ip`, or `None` when a cap is reached.
    fn admit(self: &Arc<Self>, ip: IpAddr) -> Option<Place> {
        let mut o = self.lock();
        let from_ip = o.per_ip.get(&ip).copied().unwrap_or(0);
        if o.total >= self.limits.max_connections || from_ip >= self.limits.max_per_ip {
            return None;
        }
        o.total += 1;
        *o.per_ip.entry(ip).or_insert(0) += 1;
        self.hub
            .metrics
            .http_connections
            .store(o.total as u64, Relaxed);
        Some(Place {
            tracker: self.clone(),
            ip,
        })
    }
}

/// Serves `app` on `listener` (over TLS when `tls` is given) within the hub's limits until
/// `shutdown` resolves, then stops accepting, lets requests in progress finish (up to five
/// seconds) and returns. Handlers see the peer's address as `ConnectInfo<SocketAddr>`.
pub async fn serve(
    listener: TcpListener,
    tls: Option<Tls>,
    app: Router,
    hub: Arc<Hub>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) {
    let limits = hub.config.http_limits();
    let tracker = Arc::new(Tracker {
        limits,
        open: Mutex::new(Open::default()),
        hub: hub.clone(),
    });
    let refusals = Arc::new(Semaphore::new(MAX_REFUSALS_IN_FLIGHT));
    // Connections hold a receiver of `stop` (told to finish when it changes) and of
    // `done` (the drain waits until every one is dropped).
    let (stop_tx, stop_rx) = watch::channel(false);
    let (done_tx, done_rx) = watch::channel(());
    let mut listener = listener;
    let mut shutdown = std::pin::pin!(shutdown);
    loop {
        let (tcp, addr) = tokio::select! {
            c = axum::serve::Listener::accept(&mut listener) => c,
            () = &mut shutdown => break,
        };
        let Some(place) = tracker.admit(addr.ip()) else {
            hub.metrics.http_refused.fetch_add(1, Relaxed);
            refuse(tcp, &refusals);
            continue;
        };
        // Small frames at 90 Hz: no Nagle delay (with delayed acks it holds frames ~40 ms).
        let _ = tcp.set_nodelay(true);
        let tcp = Counted { tcp, _place: place };
        let (app, hub, signals) = (app.clone(), hub.clone(), (stop_rx.clone(), done_rx.clone()));
        let deadline = limits.header_timeout;
        match &tls {
            None => {
                tokio::spawn(connection(tcp, addr, app, deadline, hub, signals));
            }
            Some(tls) => {
                let acceptor = tls.acceptor.clone();
                tokio::spawn(async move {
                    if let Some(tls) = handshake(tcp, acceptor, deadline, &hub, addr).await {
                        connection(tls, addr, app, deadline, hub, signals).await;
                    }
                });
            }
        }
    }
    drop(listener);
    let _ = stop_tx.send(true);
    drop(done_rx);
    let _ = tokio::time::timeout(DRAIN_TIMEOUT, done_tx.closed()).await;
}

/// The TLS handshake of a new connection within `deadline` (a connection that never
/// finishes it cannot hold its place). Plain HTTP is answered [`PLAIN_ON_TLS`]; that, a
/// failed and a slow handshake close the connection and are counted.
async fn handshake(
    tcp: Counted,
    acceptor: tokio_rustls::TlsAcceptor,
    deadline: Duration,
    hub: &Hub,
    addr: SocketAddr,
) -> Option<tokio_rustls::server::TlsStream<Counted>> {
    let started = tokio::time::Instant::now();
    let mut first = [0u8; 1];
    let failure = if let Ok(Ok(1)) = tokio::time::timeout(deadline, tcp.tcp.peek(&mut first)).await
        && first[0] != TLS_HANDSHAKE
    {
        answer_and_close(tcp.tcp, PLAIN_ON_TLS).await;
        "plain HTTP".to_string()
    } else {
        let left = deadline.saturating_sub(started.elapsed());
        match tokio::time::timeout(left, acceptor.accept(tcp)).await {
            Ok(Ok(tls)) => return Some(tls),
            Ok(Err(e)) => e.to_string(),
            Err(_) => "not finished in time".to_string(),
        }
    };
    hub.metrics.tls_handshake_failures.fetch_add(1, Relaxed);
    tracing::debug!(%addr, %failure, "TLS handshake failed");
    None
}

/// Answers a connection over a cap with [`REFUSAL`] and closes it, in a task of its own
/// (at most [`MAX_REFUSALS_IN_FLIGHT`] at once, each at most [`REFUSAL_LINGER`]).
fn refuse(tcp: TcpStream, refusals: &Arc<Semaphore>) {
    let Ok(permit) = refusals.clone().try_acquire_owned() else {
        return;
    };
    tokio::spawn(async move {
        answer_and_close(tcp, REFUSAL).await;
        drop(permit);
    });
}

/// Writes `answer` and closes, within [`REFUSAL_LINGER`].
async fn answer_and_close(mut tcp: TcpStream, answer: &[u8]) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let _ = tokio::time::timeout(REFUSAL_LINGER, async {
        tcp.write_all(answer).await?;
        tcp.shutdown().await?;
        // Read what the client sent until it closes: closing with unread data would
        // reset the connection and could discard the answer before it is read.
        let mut sink = [0u8; 1024];
        while tcp.read(&mut sink).await? > 0 {}
        Ok::<_, std::io::Error>(())
    })
    .await;
}

/// One connection: hyper's HTTP/1 with the header deadline and upgrades, until it ends,
/// is upgraded (the WebSocket then owns the stream) or the server drains.
async fn connection<S>(
    stream: S,
    addr: SocketAddr,
    app: Router,
    header_timeout: Duration,
    hub: Arc<Hub>,
    (mut stop, done): (watch::Receiver<bool>, watch::Receiver<()>),
) where
    S: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    let svc = app.map_request(move |mut req: axum::http::Request<Incoming>| {
        req.extensions_mut().insert(ConnectInfo(addr));
        req
    });
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(header_timeout);
    let conn = builder
        .serve_connection(TokioIo::new(stream), TowerToHyperService::new(svc))
        .with_upgrades();
    let mut conn = std::pin::pin!(conn);
    let stopping = async move {
        let _ = stop.wait_for(|s| *s).await;
    };
    let result = tokio::select! {
        r = conn.as_mut() => r,
        () = stopping => {
            conn.as_mut().graceful_shutdown();
            conn.as_mut().await
        }
    };
    if let Err(e) = result
        && e.is_timeout()
    {
        hub.metrics.http_header_timeouts.fetch_add(1, Relaxed);
        tracing::debug!(%addr, "closed a connection whose request head did not arrive in time");
    }
    drop(done);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fixed_answers_state_their_body_length() {
        for answer in [REFUSAL, PLAIN_ON_TLS] {
            let text = std::str::from_utf8(answer).unwrap();
            let (head, body) = text.split_once("\r\n\r\n").unwrap();
            let len: usize = head
                .lines()
                .find_map(|l| l.strip_prefix("content-length: "))
                .unwrap()
                .parse()
                .unwrap();
            assert_eq!(len, body.len(), "{head}");
            assert!(serde_json::from_str::<serde_json::Value>(body).is_ok());
        }
    }
}
