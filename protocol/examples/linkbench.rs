//! Runs the link bench, the corruption soak and the reliable soak, and prints them with
//! their CPU time. `cargo run --release -p farhand-protocol --example linkbench [-- quick]`.
#![allow(clippy::disallowed_methods)] // the example measures its own wall time

use farhand_protocol::linkbench::*;
use std::time::Instant;

/// CPU seconds (user + system) of this process, from /proc/self/stat (Linux).
fn cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let rest = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<f64> = rest
        .split_whitespace()
        .map(|x| x.parse().unwrap_or(0.0))
        .collect();
    // Fields 14 and 15 of the file (utime, stime), in clock ticks of 1/100 s.
    (f.get(11).copied().unwrap_or(0.0) + f.get(12).copied().unwrap_or(0.0)) / 100.0
}

fn main() {
    let quick = std::env::args().any(|a| a == "quick");
    let cfg = LinkBenchConfig::default();
    let t0 = Instant::now();
    let c0 = cpu_s();
    let report = run_link_bench(&cfg);
    let el = t0.elapsed();
    let cpu = cpu_s() - c0;
    print!("{}", format_table(&report));
    let cells = cfg.impairments.len() * cfg.strategies.len();
    println!(
        "table: {cells} runs of {} s in {:.2} s wall, {:.2} s CPU = {:.1} ms CPU per 60 s run ({:.0}x real time)",
        cfg.duration_s,
        el.as_secs_f64(),
        cpu,
        cpu * 1000.0 / cells as f64 * 60.0 / cfg.duration_s,
        cfg.duration_s * cells as f64 / cpu.max(1e-9)
    );
    let imp = default_impairments(3)
        .into_iter()
        .find(|i| i.label == "paper")
        .unwrap();
    let c0 = cpu_s();
    let n = 50u32;
    for k in 0..n {
        std::hint::black_box(run_cell(Strategy::RECOMMENDED, &imp, 3, 60.0, u64::from(k)));
    }
    println!(
        "one 60 s session (recommended, paper preset): {:.1} ms CPU (mean of {n})",
        (cpu_s() - c0) * 1000.0 / f64::from(n)
    );
    let frames = if quick { 200_000 } else { 10_000_000 };
    for corrupt in [0.01, 0.1] {
        let t0 = Instant::now();
        let r = run_corruption_soak(&CorruptionSoakConfig {
            frames,
            corrupt,
            seed: 7,
        });
        println!(
            "corruption soak {corrupt}: {r:?} in {:.1} s",
            t0.elapsed().as_secs_f64()
        );
    }
    let count = if quick { 10_000 } else { 100_000 };
    let t0 = Instant::now();
    let r = run_reliable_soak(&ReliableSoakConfig {
        count,
        loss: 0.2,
        duplicate: 0.05,
        reorder: 0.1,
        seed: 3,
    });
    println!(
        "reliable soak: {r:?} in {:.1} s",
        t0.elapsed().as_secs_f64()
    );
}
