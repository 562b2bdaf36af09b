//! Runs the filter benchmark and prints the filter rows and the rest of the report as JSON
//! (the `farhand bench filter` logic without the server; its text tables are the server's). Usage: `cargo run --release -p farhand-perception --example
//! filter_bench -- [seed] [duration_s]`.

use farhand_perception::{FilterBenchConfig, run_filter_bench};

fn main() {
    let mut args = std::env::args().skip(1);
    let seed = args.next().and_then(|s| s.parse().ok()).unwrap_or(1);
    let duration_s = args.next().and_then(|s| s.parse().ok()).unwrap_or(60.0);
    let cfg = FilterBenchConfig {
        seed,
        duration_s,
        ..FilterBenchConfig::default()
    };
    // The binary owns the clock; the library only receives it.
    #[allow(clippy::disallowed_methods)]
    let origin = std::time::Instant::now();
    let mut now = move || origin.elapsed().as_nanos() as u64;
    match run_filter_bench(&cfg, &mut now) {
        Ok(report) => {
            println!(
                "{:<16} {:>8} {:>8} {:>9} {:>10} {:>10}",
                "filter", "rms_mm", "lag_ms", "jitter_mm", "orient_deg", "ns/update"
            );
            for r in &report.rows {
                println!(
                    "{:<16} {:>8.3} {:>8.2} {:>9.4} {:>10} {:>10.0}",
                    r.filter,
                    r.rms_mm,
                    r.lag_ms,
                    r.jitter_mm,
                    r.orient_deg
                        .map(|d| format!("{d:.3}"))
                        .unwrap_or_else(|| "-".into()),
                    r.ns_per_update
                );
            }
            println!();
            for r in &report.per_speed {
                println!(
                    "{:<7} {:<16} rms {:>7.3} lag {:>7.2} jit {:>7.4} orient {:?}",
                    r.speed, r.filter, r.rms_mm, r.lag_ms, r.jitter_mm, r.orient_deg
                );
            }
            println!();
            match serde_json::to_string_pretty(&serde_json::json!({
                "one_euro_tuned": report.one_euro_tuned,
                "head_motion": report.head_motion,
                "registration": report.registration,
                "goals": report.goals,
                "ukf_bounds": report.ukf_bounds,
                "pipeline_breakdown": report.pipeline_breakdown,
            })) {
                Ok(s) => println!("{s}"),
                Err(e) => eprintln!("json: {e}"),
            }
            if std::env::var_os("SWEEP").is_some() {
                for p in &report.one_euro_sweep {
                    println!(
                        "sweep mc {:>5} beta {:>5} rms {:.3} lag {:.2} jit {:.4}",
                        p.min_cutoff_hz, p.beta, p.rms_mm, p.lag_ms, p.jitter_mm
                    );
                }
            }
        }
        Err(e) => {
            eprintln!("bench failed: {e}");
            std::process::exit(1);
        }
    }
}
