//! A TCP relay with a narrow, deep downlink (and optionally uplink): what a browser on a slow
//! cellular or satellite link sees of the server's WebSocket.
//!
//! ```text
//!   client --tcp--> [listen socket] ----------------- copy ----------------> server
//!   client <--tcp-- [listen socket] <-- token bucket (bytes/s, 1500 B burst) -- server
//!                                        reads 512 B at a time: the queue stays in the
//!                                        kernel's socket buffers, as in a bloated bottleneck
//! ```
//!
//! TCP never drops, so a sender faster than the bottleneck fills the buffers in front of
//! it, and everything it sends later waits behind them: the relay reads from the server
//! only as fast as it may forward, and the kernel's send and receive buffers on loopback
//! (hundreds of kilobytes) hold the rest, seconds at these rates. The uplink is copied as
//! it comes unless it has a rate too ([`Throttle::start_rates`], changeable while running). Written here rather than taken from a crate: it is a few lines over tokio,
//! and the point is exactly this queue.
//!
//! Every connection's tasks end when either side closes or when the [`Throttle`] is dropped.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering::Relaxed};
use std::time::Duration;

use anyhow::{Context, Result};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::task::JoinSet;
use tokio::time::Instant;

/// Largest burst the bucket forwards at once (bytes).
const BURST: f64 = 1500.0;
/// Bytes read from the server per step.
const CHUNK: usize = 512;

/// A running relay; stops (closing every relayed connection) when dropped.
#[derive(Debug)]
pub struct Throttle {
    addr: SocketAddr,
    down_bytes: Arc<AtomicU64>,
    up_rate: Arc<AtomicU32>,
    task: tokio::task::JoinHandle<()>,
}

impl Throttle {
    /// Listens on 127.0.0.1 (a port of the system's choosing) and relays each connection
    /// to `upstream`, the downlink at `down_bytes_per_s` (0: as it comes).
    pub async fn start(upstream: SocketAddr, down_bytes_per_s: u32) -> Result<Throttle> {
        Throttle::start_rates(upstream, 0, down_bytes_per_s).await
    }

    /// [`Throttle::start`] with the uplink (client to server) at `up_bytes_per_s` too,
    /// through the same kind of bucket; 0 copies that direction as it comes.
    pub async fn start_rates(
        upstream: SocketAddr,
        up_bytes_per_s: u32,
        down_bytes_per_s: u32,
    ) -> Result<Throttle> {
        let listener = TcpListener::bind(("127.0.0.1", 0)).await?;
        let addr = listener.local_addr()?;
        let down_bytes = Arc::new(AtomicU64::new(0));
        let counter = down_bytes.clone();
        let up_rate = Arc::new(AtomicU32::new(up_bytes_per_s));
        let down_rate = Arc::new(AtomicU32::new(down_bytes_per_s));
        let up = up_rate.clone();
        let task = tokio::spawn(async move {
            let mut conns = JoinSet::new();
            while let Ok((client, _)) = listener.accept().await {
                let counter = counter.clone();
                let rates = (up.clone(), down_rate.clone());
                conns.spawn(async move {
                    if let Err(e) = relay(client, upstream, rates, counter).await {
                        tracing::debug!(error = %e, "throttled relay ended");
                    }
                });
                while conns.try_join_next().is_some() {}
            }
        });
        Ok(Throttle {
            addr,
            down_bytes,
            up_rate,
            task,
        })
    }

    /// The address clients connect to.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Bytes forwarded to clients so far.
    pub fn down_bytes(&self) -> u64 {
        self.down_bytes.load(Relaxed)
    }

    /// Sets the uplink's rate from now on (bytes per second; 0: as it comes).
    pub fn set_up_rate(&self, up_bytes_per_s: u32) {
        self.up_rate.store(up_bytes_per_s, Relaxed);
    }
}

impl Drop for Throttle {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// Copies `rd` to `wr` through a token bucket at `rate` bytes per second (read at every
/// step; 0: no limit), `CHUNK` bytes at a time, counting what it forwards.
async fn paced_copy(
    mut rd: tokio::net::tcp::OwnedReadHalf,
    mut wr: tokio::net::tcp::OwnedWriteHalf,
    rate: Arc<AtomicU32>,
    counter: Option<Arc<AtomicU64>>,
) {
    let mut buf = [0u8; CHUNK];
    let mut tokens = BURST;
    let mut last = Instant::now();
    loop {
        let n = match rd.read(&mut buf).await {
            Ok(0) | Err(_) => break,
            Ok(n) => n,
        };
        let r = f64::from(rate.load(Relaxed));
        if r > 0.0 {
            let now = Instant::now();
            tokens = (tokens + now.duration_since(last).as_secs_f64() * r).min(BURST);
            last = now;
            let need = n as f64 - tokens;
            if need > 0.0 {
                tokio::time::sleep(Duration::from_secs_f64(need / r)).await;
                let now = Instant::now();
                tokens = (tokens + now.duration_since(last).as_secs_f64() * r).min(BURST);
                last = now;
            }
            tokens -= n as f64;
        }
        if wr.write_all(&buf[..n]).await.is_err() {
            break;
        }
        if let Some(c) = &counter {
            c.fetch_add(n as u64, Relaxed);
        }
    }
    let _ = wr.shutdown().await;
}

async fn relay(
    client: TcpStream,
    upstream: SocketAddr,
    (up_rate, down_rate): (Arc<AtomicU32>, Arc<AtomicU32>),
    counter: Arc<AtomicU64>,
) -> Result<()> {
    let server = TcpStream::connect(upstream)
        .await
        .with_context(|| format!("connect {upstream}"))?;
    client.set_nodelay(true)?;
    server.set_nodelay(true)?;
    let (c_rd, c_wr) = client.into_split();
    let (s_rd, s_wr) = server.into_split();
    // Either direction ending ends the relay (the other half is dropped with it).
    tokio::select! {
        _ = paced_copy(c_rd, s_wr, up_rate, None) => {}
        _ = paced_copy(s_rd, c_wr, down_rate, Some(counter)) => {}
    }
    Ok(())
}
