//! `farhand-impair`: a UDP impairment proxy to put in front of a real robot or server.
//!
//! ```text
//!   robot --udp--> farhand-impair --listen A --upstream B --> server (B)
//! ```
//!
//! Applies the protocol's link simulator (a preset and/or explicit fields) per direction
//! and prints the counters every `--report-secs` and on Ctrl-C (as JSON with `--json`).

use std::net::SocketAddr;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use farhand_protocol::netsim::LinkParams;
use farhand_tests::proxy::{Proxy, ProxyConfig, ProxyCounters};

/// UDP impairment proxy using Farhand's seeded link simulator.
#[derive(Debug, Parser)]
#[command(name = "farhand-impair", version)]
struct Args {
    /// Address to listen on for the client side (e.g. the robot sends here).
    #[arg(long, default_value = "127.0.0.1:9100")]
    listen: SocketAddr,
    /// Address datagrams from the client are forwarded to (e.g. the server's UDP port).
    #[arg(long)]
    upstream: SocketAddr,
    /// Starting preset: perfect, lan, wifi, cellular, satellite, paper. Explicit flags
    /// below override its fields.
    #[arg(long, default_value = "perfect")]
    preset: String,
    /// Loss probability in [0, 0.99].
    #[arg(long)]
    loss: Option<f64>,
    /// Mean burst length in packets (1 = independent losses).
    #[arg(long)]
    burst: Option<f64>,
    /// Longest burst in packets (0 = unbounded).
    #[arg(long)]
    max_burst: Option<u32>,
    /// Probability a datagram gets 1-3 bits flipped.
    #[arg(long)]
    corrupt: Option<f64>,
    /// Fixed one-way delay, ms.
    #[arg(long)]
    delay_ms: Option<f64>,
    /// Extra uniform delay in [0, jitter], ms.
    #[arg(long)]
    jitter_ms: Option<f64>,
    /// Probability a datagram is held back and overtaken.
    #[arg(long)]
    reorder: Option<f64>,
    /// Probability a datagram is delivered twice.
    #[arg(long)]
    duplicate: Option<f64>,
    /// Rate limit, bits per second of wire size (0 = unlimited).
    #[arg(long)]
    rate_bps: Option<f64>,
    /// Apply the impairment only in this direction: both, to-upstream, to-client.
    #[arg(long, default_value = "both")]
    direction: String,
    /// Seed of the simulators.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print counters every this many seconds (0 = only at exit).
    #[arg(long, default_value_t = 5)]
    report_secs: u64,
    /// Print counters as JSON lines.
    #[arg(long)]
    json: bool,
}

fn params(a: &Args) -> Result<LinkParams> {
    let mut p = match a.preset.as_str() {
        "perfect" | "none" => LinkParams::perfect(),
        name => LinkParams::preset(name)?,
    };
    let set = |dst: &mut f64, v: Option<f64>| {
        if let Some(v) = v {
            *dst = v;
        }
    };
    set(&mut p.loss, a.loss);
    set(&mut p.burst, a.burst);
    set(&mut p.corrupt, a.corrupt);
    set(&mut p.delay_ms, a.delay_ms);
    set(&mut p.jitter_ms, a.jitter_ms);
    set(&mut p.reorder, a.reorder);
    set(&mut p.duplicate, a.duplicate);
    set(&mut p.rate_bps, a.rate_bps);
    if let Some(m) = a.max_burst {
        p.max_burst = m;
    }
    Ok(p.check()?)
}

fn print(c: &ProxyCounters, json: bool) {
    if json {
        println!("{}", serde_json::to_string(c).unwrap_or_default());
        return;
    }
    println!(
        "{:<12} {:>9} {:>9} {:>7} {:>7} {:>8} {:>9} {:>7} {:>8}",
        "direction",
        "received",
        "forwarded",
        "lost",
        "queue",
        "blackout",
        "corrupted",
        "dup",
        "reorder"
    );
    for (name, d) in [("to-upstream", &c.to_upstream), ("to-client", &c.to_client)] {
        println!(
            "{:<12} {:>9} {:>9} {:>7} {:>7} {:>8} {:>9} {:>7} {:>8}",
            name,
            d.received,
            d.forwarded,
            d.lost,
            d.queue_drops + d.overflow_drops,
            d.blackout_drops,
            d.corrupted,
            d.duplicated,
            d.reordered
        );
    }
}

fn main() -> Result<()> {
    let a = Args::parse();
    let p = params(&a)?;
    let perfect = LinkParams::perfect();
    let (up, down) = match a.direction.as_str() {
        "both" => (p.clone(), p),
        "to-upstream" => (p, perfect),
        "to-client" => (perfect, p),
        d => anyhow::bail!("--direction must be both, to-upstream or to-client, got {d:?}"),
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("cannot start the runtime")?;
    rt.block_on(async move {
        let proxy = Proxy::start(ProxyConfig {
            listen: a.listen,
            upstream: a.upstream,
            to_upstream: up,
            to_client: down,
            seed: a.seed,
            ..ProxyConfig::new(a.upstream)
        })
        .await?;
        println!(
            "farhand-impair: {} -> {} (upstream side {})",
            proxy.addr(),
            a.upstream,
            proxy.upstream_local_addr()
        );
        let mut tick = tokio::time::interval(Duration::from_secs(a.report_secs.max(1)));
        tick.tick().await;
        loop {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => break,
                _ = tick.tick(), if a.report_secs > 0 => print(&proxy.counters(), a.json),
            }
        }
        print(&proxy.counters(), a.json);
        proxy.shutdown().await;
        Ok(())
    })
}
