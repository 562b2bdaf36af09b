//! `farhand bench ...`: the benchmarks that back the project's figures.
//!
//! - `bench link`: recovery strategies × impairments through the link simulator in
//!   virtual time (`farhand_protocol::linkbench`).
//! - `bench filter`: every hand filter on synthetic operator data
//!   (`farhand_perception::bench`).
//!
//! Each prints a human table, or with `--json` the stable JSON array other tools read.
//! The measurement logic lives in the pure crates; this module only reads the clock (for
//! the per-update cost of the filters), formats and prints.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use farhand_perception::bench::{FilterBenchConfig, FilterBenchReport, run_filter_bench};
use farhand_protocol::linkbench::{
    Impairment, LinkBenchConfig, default_impairments, format_table, run_link_bench,
};
use farhand_protocol::netsim::LinkParams;
use std::process::ExitCode;
use std::time::Instant;

/// `farhand bench ...`
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Recovery strategies on impaired links: trajectory error, added delay, bandwidth.
    Link(LinkArgs),
    /// Hand filters on synthetic operator data: error, lag, jitter, cost per update.
    Filter(FilterArgs),
}

/// Arguments of `bench link`.
#[derive(Debug, Args)]
pub struct LinkArgs {
    /// Seed of the link simulators.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Seconds of 90 Hz trajectory per (strategy, impairment) run.
    #[arg(long, default_value_t = 60.0)]
    pub duration: f64,
    /// Run one impairment: a named preset (lan, wifi, cellular, satellite, paper).
    #[arg(long)]
    pub preset: Option<String>,
    /// Run one impairment with this loss fraction (0.1 = 10 %).
    #[arg(long)]
    pub loss: Option<f64>,
    /// Mean burst length in packets for --loss (1 = independent losses).
    #[arg(long)]
    pub burst: Option<f64>,
    /// Bit-flip corruption: fraction of frames damaged (0.01 = 1 %).
    #[arg(long)]
    pub corrupt: Option<f64>,
    /// Rule 1 threshold N0 (gaps of at most N0 samples are fitted).
    #[arg(long, default_value_t = 3)]
    pub n0: u32,
    /// Print one JSON array instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `bench filter`.
#[derive(Debug, Args)]
pub struct FilterArgs {
    /// Seed of the synthetic data.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Seconds of data per speed (each head-motion stream lasts at least as long).
    #[arg(long, default_value_t = 60.0)]
    pub duration: f64,
    /// Head-motion episodes each head-motion stream holds at least (0..=600; the streams
    /// grow to hold them: 100 take about 9 minutes of data, a few seconds to run).
    #[arg(long, default_value_t = 100)]
    pub head_episodes: usize,
    /// Print one JSON array of filter rows instead of the tables.
    #[arg(long)]
    pub json: bool,
    /// With --json, print the whole report (per speed, One Euro sweep, head motion,
    /// registration, goals) instead of the array of rows.
    #[arg(long, requires = "json")]
    pub full: bool,
}

/// Runs a `bench` subcommand.
pub fn run(cmd: BenchCommand) -> Result<ExitCode> {
    match cmd {
        BenchCommand::Link(a) => link(a),
        BenchCommand::Filter(a) => filter(a),
    }
}

fn check_fraction(name: &str, v: Option<f64>) -> Result<()> {
    if let Some(v) = v
        && !(0.0..1.0).contains(&v)
    {
        bail!("--{name} must be a fraction in [0, 1), got {v}");
    }
    Ok(())
}

/// The impairments a `bench link` command line asks for.
fn impairments(a: &LinkArgs) -> Result<Vec<Impairment>> {
    check_fraction("loss", a.loss)?;
    check_fraction("corrupt", a.corrupt)?;
    if let Some(b) = a.burst
        && !(1.0..=1000.0).contains(&b)
    {
        bail!("--burst must be a mean burst length in [1, 1000] packets, got {b}");
    }
    let custom = a.loss.is_some() || a.burst.is_some() || a.corrupt.is_some();
    if a.preset.is_none() && !custom {
        return Ok(default_impairments(a.n0));
    }
    let mut params = match &a.preset {
        Some(p) => LinkParams::preset(p).map_err(|e| anyhow::anyhow!("--preset {p}: {e}"))?,
        None => LinkParams {
            delay_ms: 50.0,
            ..LinkParams::default()
        },
    };
    let mut label = a.preset.clone().unwrap_or_default();
    if let Some(l) = a.loss {
        params.loss = l;
        label.push_str(&format!(" loss {}%", l * 100.0));
    }
    if let Some(b) = a.burst {
        params.burst = b;
        label.push_str(&format!(" burst {b}"));
    }
    if let Some(c) = a.corrupt {
        params.corrupt = c;
        label.push_str(&format!(" corrupt {}%", c * 100.0));
    }
    // the link simulator takes less than the fractions above (loss at most 0.99): a link it
    // refused ran as a row of NaN figures, and the command exited 0
    let params = params
        .check()
        .map_err(|e| anyhow::anyhow!("{} cannot be simulated: {e}", label.trim()))?;
    Ok(vec![Impairment {
        label: label.trim().to_owned(),
        params,
    }])
}

fn link(a: LinkArgs) -> Result<ExitCode> {
    if !(1.0..=3600.0).contains(&a.duration) {
        bail!(
            "--duration must be in [1, 3600] seconds, got {}",
            a.duration
        );
    }
    if a.n0 > 64 {
        bail!("--n0 must be at most 64, got {}", a.n0);
    }
    let cfg = LinkBenchConfig {
        seed: a.seed,
        duration_s: a.duration,
        n0: a.n0,
        impairments: impairments(&a)?,
        ..LinkBenchConfig::default()
    };
    let started = Instant::now();
    let report = run_link_bench(&cfg);
    let elapsed = started.elapsed();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report.rows)?);
    } else {
        print!("{}", format_table(&report));
        let simulated = cfg.duration_s * report.rows.len() as f64;
        println!(
            "simulated {simulated:.0} s of link time in {:.2} s of wall time ({:.0}x real time)",
            elapsed.as_secs_f64(),
            simulated / elapsed.as_secs_f64().max(1e-9)
        );
    }
    // Corrupted payloads delivered is the one figure that must be zero in any run.
    if report.rows.iter().any(|r| r.corrupt_delivered > 0) {
        eprintln!("error: corrupted payloads were delivered");
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}

fn filter(a: FilterArgs) -> Result<ExitCode> {
    let cfg = FilterBenchConfig {
        seed: a.seed,
        duration_s: a.duration,
        head_motion_min_episodes: a.head_episodes,
        ..FilterBenchConfig::default()
    };
    let origin = Instant::now();
    let mut clock = || u64::try_from(origin.elapsed().as_nanos()).unwrap_or(u64::MAX);
    let report = run_filter_bench(&cfg, &mut clock).context("filter bench")?;
    if a.json {
        if a.full {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            println!("{}", serde_json::to_string_pretty(&report.rows)?);
        }
    } else {
        print!("{}", filter_tables(&report));
    }
    Ok(ExitCode::SUCCESS)
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_owned(), |v| format!("{v:.2}"))
}

/// The filter report as human tables.
fn filter_tables(r: &FilterBenchReport) -> String {
    let mut s = String::new();
    s.push_str(&format!(
        "{:<16} {:>8} {:>8} {:>10} {:>10} {:>12}\n",
        "filter", "rms_mm", "lag_ms", "jitter_mm", "orient_deg", "ns/update"
    ));
    for row in &r.rows {
        s.push_str(&format!(
            "{:<16} {:>8.3} {:>8.2} {:>10.4} {:>10} {:>12.0}\n",
            row.filter,
            row.rms_mm,
            row.lag_ms,
            row.jitter_mm,
            opt(row.orient_deg),
            row.ns_per_update
        ));
    }
    s.push_str("\nper speed:\n");
    s.push_str(&format!(
        "{:<8} {:<16} {:>8} {:>8} {:>10} {:>10}\n",
        "speed", "filter", "rms_mm", "lag_ms", "jitter_mm", "orient_deg"
    ));
    for row in &r.per_speed {
        s.push_str(&format!(
            "{:<8} {:<16} {:>8.3} {:>8.2} {:>10.4} {:>10}\n",
            row.speed,
            row.filter,
            row.rms_mm,
            row.lag_ms,
            row.jitter_mm,
            opt(row.orient_deg)
        ));
    }
    s.push_str("\nOne Euro sweep (jitter-lag plane):\n");
    s.push_str(&format!(
        "{:>10} {:>8} {:>8} {:>8} {:>10}\n",
        "min_cutoff", "beta", "rms_mm", "lag_ms", "jitter_mm"
    ));
    for p in &r.one_euro_sweep {
        s.push_str(&format!(
            "{:>10.3} {:>8.3} {:>8.3} {:>8.2} {:>10.4}\n",
            p.min_cutoff_hz, p.beta, p.rms_mm, p.lag_ms, p.jitter_mm
        ));
    }
    s.push_str("\nhead-motion test:\n");
    for h in &r.head_motion {
        s.push_str(&format!(
            "{:<10} caught {}/{} ({:.1} %, 95 % interval {:.1}-{:.1} %), still windows flagged {:.2} % of {}, median delay {:.0} ms\n",
            h.reference,
            h.caught,
            h.episodes,
            h.caught_rate * 100.0,
            h.caught_rate_ci95[0] * 100.0,
            h.caught_rate_ci95[1] * 100.0,
            h.false_flag_rate * 100.0,
            h.still_windows,
            h.median_delay_ms
        ));
        if let Some(c) = h.control_flag_rate {
            s.push_str(&format!(
                "{:<10} control stream (head motion fully compensated): {:.1} % of head-moving samples flagged\n",
                "", c * 100.0
            ));
        }
        if let (Some(a), Some(b)) = (h.pipeline_rms_mm, h.pipeline_rms_mm_without_test) {
            s.push_str(&format!(
                "{:<10} pipeline error during head motion: {a:.2} mm RMS with the test, {b:.2} mm without\n",
                ""
            ));
        }
        if let (Some(a), Some(b)) = (
            h.control_pipeline_rms_mm,
            h.control_pipeline_rms_mm_without_test,
        ) {
            s.push_str(&format!(
                "{:<10} the same on the control stream: {a:.2} mm with the test, {b:.2} mm without\n",
                ""
            ));
        }
        if let (Some(f), Some(a), Some(b)) = (
            h.eye_hand_flag_rate,
            h.eye_hand_pipeline_rms_mm,
            h.eye_hand_pipeline_rms_mm_without_test,
        ) {
            s.push_str(&format!(
                "{:<10} head following the hand's strokes: {:.1} % flagged, {a:.2} mm with the test, {b:.2} mm without\n",
                "",
                f * 100.0
            ));
        }
    }
    s.push_str(&format!(
        "\nUKF against oracle causal linear filters fitted to the truth ({}-sample history, jitter-free copies of the streams), RMS error / raw:\n",
        r.ukf_bounds.first().map_or(0, |b| b.history)
    ));
    s.push_str(&format!(
        "{:<8} {:>8} {:>8} {:>8} {:>12} {:>12}\n",
        "speed", "samples", "raw_mm", "ukf", "rest/moving", "stroke-phase"
    ));
    for b in &r.ukf_bounds {
        s.push_str(&format!(
            "{:<8} {:>8} {:>8.3} {:>8.3} {:>12.3} {:>12.3}\n",
            b.speed,
            b.samples,
            b.raw_rms_mm,
            b.ukf_ratio,
            b.rest_or_moving_ratio,
            b.phase_scheduled_ratio
        ));
    }
    s.push_str(
        "\npipeline error: re-acquiring (blending from the held pose after a dropout or relocation) and tracking:\n",
    );
    s.push_str(&format!(
        "{:<8} {:>8} {:>8} {:>12} {:>12} {:>8} {:>12}\n",
        "speed", "samples", "rms_mm", "reacquiring", "reacq_mm", "share", "tracking_mm"
    ));
    for b in &r.pipeline_breakdown {
        s.push_str(&format!(
            "{:<8} {:>8} {:>8.3} {:>12} {:>12.3} {:>7.1}% {:>12.3}\n",
            b.speed,
            b.samples,
            b.rms_mm,
            b.reacquiring_samples,
            b.reacquiring_rms_mm,
            b.reacquiring_error_share * 100.0,
            b.tracking_rms_mm
        ));
    }
    let reg = &r.registration;
    s.push_str(&format!(
        "\nregistration (4 corners of 30 x 20 cm, 1 mm noise): rotation error mean {:.3} deg (p95 {:.3}), translation error mean {:.3} mm (p95 {:.3})\n",
        reg.rot_err_deg_mean, reg.rot_err_deg_p95, reg.trans_err_mm_mean, reg.trans_err_mm_p95
    ));
    let g = &r.goals;
    // the UKF's RMS error over the raw measurement's, per speed, beside its goal
    let ratios: Vec<String> = r
        .per_speed
        .iter()
        .filter(|u| u.filter == "ukf")
        .filter_map(|u| {
            let raw = r
                .per_speed
                .iter()
                .find(|w| w.filter == "raw" && w.speed == u.speed)?;
            Some(format!("{} {:.3}", u.speed, u.rms_mm / raw.rms_mm))
        })
        .collect();
    let rms_goal = format!(
        "UKF RMS <= half of raw at every speed ({})",
        ratios.join(", ")
    );
    let goals = [
        (rms_goal.as_str(), g.ukf_rms_half_of_raw_every_speed),
        ("UKF lag <= one frame at 90 Hz", g.ukf_lag_within_one_frame),
        (
            "UKF jitter at rest >= 5x lower than raw",
            g.ukf_jitter_5x_lower,
        ),
        (
            "UKF not dominated by the One Euro sweep",
            g.ukf_not_dominated_by_one_euro,
        ),
        ("head motion caught >= 95 %", g.head_motion_caught_95),
        ("still windows flagged <= 2 %", g.head_motion_false_flags_2),
        ("registration within 1 deg / 1.5 mm", g.registration_within),
    ];
    s.push('\n');
    for (name, pass) in goals {
        s.push_str(&format!(
            "[{}] {name}\n",
            if pass { "pass" } else { "FAIL" }
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_impairment_the_link_simulator_refuses_is_an_error() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            link: LinkArgs,
        }
        let args = |argv: &[&str]| {
            let mut v = vec!["farhand"];
            v.extend_from_slice(argv);
            Cli::try_parse_from(v).unwrap().link
        };
        assert_eq!(impairments(&args(&["--loss", "0.99"])).unwrap().len(), 1);
        let e = impairments(&args(&["--loss", "0.995"])).unwrap_err();
        assert_eq!(
            e.to_string(),
            "loss 99.5% cannot be simulated: link parameter loss = 0.995 is out of range (0..=0.99)"
        );
    }

    #[test]
    fn filter_tables_show_every_section_and_the_ratios_beside_the_rms_goal() {
        let cfg = FilterBenchConfig {
            duration_s: 8.0,
            head_motion_min_episodes: 2,
            timing_repeats: 1,
            particles: 50,
            registration_trials: 20,
            one_euro_min_cutoffs: vec![1.0],
            one_euro_betas: vec![0.0, 20.0],
            ..FilterBenchConfig::default()
        };
        let mut clock = 0u64;
        let mut now = move || {
            clock += 1000;
            clock
        };
        let report = run_filter_bench(&cfg, &mut now).expect("bench");
        let t = filter_tables(&report);
        for row in &report.rows {
            assert!(t.contains(&row.filter), "{} missing:\n{t}", row.filter);
        }
        assert!(t.contains("oracle causal linear filters"), "{t}");
        assert!(t.contains("pipeline error: re-acquiring"), "{t}");
        let goal = t
            .lines()
            .find(|l| l.contains("UKF RMS <= half of raw"))
            .expect("the RMS goal line");
        // one ratio per speed, each the per-speed rows' quotient
        for s in ["slow", "medium", "fast"] {
            let rms = |f: &str| {
                report
                    .per_speed
                    .iter()
                    .find(|r| r.filter == f && r.speed == s)
                    .map(|r| r.rms_mm)
                    .expect("row")
            };
            let want = format!("{s} {:.3}", rms("ukf") / rms("raw"));
            assert!(goal.contains(&want), "{want} not in {goal}");
        }
        let pass = report.goals.ukf_rms_half_of_raw_every_speed;
        assert_eq!(goal.starts_with("[pass]"), pass, "{goal}");
    }
}
