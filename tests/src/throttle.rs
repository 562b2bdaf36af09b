//! A TCP relay with a narrow, deep downlink: what a browser on a slow cellular or satellite
//! link sees of the server's WebSocket.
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
//! it comes. Written here rather than taken from a crate: it is a few lines over tokio,
//! and the point is exactly this queue.
//!
//! Every connection's tasks end when either side closes or when the [`Throttle`] is dropped.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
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
    task: tokio::task::JoinHandle<()>,
}

impl Throttle {
    /// Listens on 127.0.0.1 (a port of the system's choosing) and relays each connection
    /// to `upstream`, the downlink at `down_bytes_per_s`.
    pub async fn start(upstream: SocketAddr, down_bytes_per_s: u32) -> Result<Throttle> {
        let listener = TcpListener::bind(("127.0.0.1", 0)).await?;
        let addr = listener.local_addr()?;
        let down_bytes = Arc::new(AtomicU64::new(0));
        let counter = down_bytes.clone();
        let rate = f64::from(down_bytes_per_s.max(1));
        let task = tokio::spawn(async move {
            let mut conns = JoinSet::new();
            while let Ok((client, _)) = listener.accept().await {
                let counter = counter.clone();
                conns.spawn(async move {
                    if let Err(e) = relay(client, upstream, rate, counter).await {
                        tracing::debug!(error = %e, "throttled relay ended");
                    }
                });
                while conns.try_join_next().is_some() {}
            }
        });
        Ok(Throttle {
            addr,
            down_bytes,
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
}

impl Drop for Throttle {
    fn drop(&mut self) {
        self.task.abort();
    }
}

async fn relay(
    client: TcpStream,
    upstream: SocketAddr,
    rate: f64,
    counter: Arc<AtomicU64>,
) -> Result<()> {
    let server = TcpStream::connect(upstream)
        .await
        .with_context(|| format!("connect {upstream}"))?;
    client.set_nodelay(true)?;
    server.set_nodelay(true)?;
    let (mut c_rd, mut c_wr) = client.into_split();
    let (mut s_rd, mut s_wr) = server.into_split();
    let up = async move {
        let _ = tokio::io::copy(&mut c_rd, &mut s_wr).await;
        let _ = s_wr.shutdown().await;
    };
    let down = async move {
        let mut buf = [0u8; CHUNK];
        let mut tokens = BURST;
        let mut last = Instant::now();
        loop {
            let n = match s_rd.read(&mut buf).await {
                Ok(0) | Err(_) => break,
                Ok(n) => n,
            };
            let now = Instant::now();
            tokens = (tokens + now.duration_since(last).as_secs_f64() * rate).min(BURST);
            last = now;
            let need = n as f64 - tokens;
            if need > 0.0 {
                tokio::time::sleep(Duration::from_secs_f64(need / rate)).await;
                let now = Instant::now();
                tokens = (tokens + now.duration_since(last).as_secs_f64() * rate).min(BURST);
                last = now;
            }
            tokens -= n as f64;
            if c_wr.write_all(&buf[..n]).await.is_err() {
                break;
            }
            counter.fetch_add(n as u64, Relaxed);
        }
        let _ = c_wr.shutdown().await;
    };
    // Either direction ending ends the relay (the other half is dropped with it).
    tokio::select! {
        _ = up => {}
        _ = down => {}
    }
    Ok(())
}
