//! Snapshot tests: small result tables and simulator traces, so regressions show.
//! Set `UPDATE_SNAPSHOTS=1` to rewrite the expected files after an intended change.

use farhand_protocol::linkbench::{
    CorruptionSoakConfig, Impairment, LinkBenchConfig, ReliableSoakConfig, Strategy,
    default_impairments, run_corruption_soak, run_link_bench, run_reliable_soak,
};
use farhand_protocol::netsim::{Link, LinkParams};
use farhand_protocol::session::Time;
use std::fmt::Write;

fn check(name: &str, expected: &str, actual: &str) {
    if std::env::var_os("UPDATE_SNAPSHOTS").is_some() {
        let path = format!("{}/tests/snapshots/{name}", env!("CARGO_MANIFEST_DIR"));
        std::fs::write(path, actual).unwrap();
        return;
    }
    assert_eq!(
        expected, actual,
        "snapshot {name} changed; actual:\n{actual}"
    );
}

#[test]
fn paper_link_trace_is_stable() {
    let mut l = Link::new(LinkParams::preset("paper").unwrap(), 1).unwrap();
    let mut s = String::new();
    for i in 0..40u64 {
        let f = l.send(Time(i * 11_111), vec![i as u8; 60]);
        writeln!(
            s,
            "{i:2} arrival_us={} dropped={:?} corrupted={} dup={} reordered={}",
            f.arrival.0, f.dropped, f.corrupted, f.duplicated, f.reordered
        )
        .unwrap();
    }
    check(
        "paper_trace.txt",
        include_str!("snapshots/paper_trace.txt"),
        &s,
    );
}

#[test]
fn small_bench_table_is_stable() {
    let imps: Vec<Impairment> = default_impairments(3)
        .into_iter()
        .filter(|i| i.label == "loss 10%" || i.label == "loss 10% burst<=3" || i.label == "paper")
        .collect();
    let cfg = LinkBenchConfig {
        seed: 5,
        duration_s: 8.0,
        n0: 3,
        impairments: imps,
        strategies: vec![Strategy::Hold, Strategy::Rule1, Strategy::Rule1Fec],
    };
    let r = run_link_bench(&cfg);
    let mut s = String::new();
    for row in &r.rows {
        writeln!(
            s,
            "{:<12} {:<18} rms={:.3} max={:.3} p50={:.1} p99={:.1} retx={} fitted={} undel={} bps={:.0} bad={}",
            row.strategy,
            row.impairment,
            row.rms_mm,
            row.max_mm,
            row.delay_p50_ms,
            row.delay_p99_ms,
            row.retransmissions,
            row.fitted,
            row.undelivered,
            row.wire_bps,
            row.corrupt_delivered
        )
        .unwrap();
    }
    check(
        "bench_small.txt",
        include_str!("snapshots/bench_small.txt"),
        &s,
    );
    // The JSON field names other tools read.
    let json = serde_json::to_value(&r.rows[0]).unwrap();
    let mut keys: Vec<&str> = json
        .as_object()
        .unwrap()
        .keys()
        .map(String::as_str)
        .collect();
    keys.sort_unstable();
    assert_eq!(
        keys,
        [
            "burst",
            "corrupt",
            "corrupt_delivered",
            "delay_p50_ms",
            "delay_p99_ms",
            "fitted",
            "impairment",
            "loss",
            "max_mm",
            "retransmissions",
            "rms_mm",
            "strategy",
            "undelivered",
            "wire_bps"
        ]
    );
    assert!(r.rows.iter().any(|r| r.strategy == "recommended"));
}

#[test]
fn reliable_soak_is_exactly_once_in_order() {
    let r = run_reliable_soak(&ReliableSoakConfig {
        count: 5_000,
        loss: 0.2,
        duplicate: 0.05,
        reorder: 0.1,
        seed: 9,
    });
    assert_eq!((r.sent, r.delivered, r.wrong), (5_000, 5_000, 0));
    assert!(r.retransmissions > 1_000);
}

#[test]
fn corruption_soak_delivers_nothing_corrupted() {
    let r = run_corruption_soak(&CorruptionSoakConfig {
        frames: 30_000,
        corrupt: 0.1,
        seed: 4,
    });
    assert!(r.corrupted > 2_000, "{r:?}");
    assert_eq!(r.corrupt_delivered, 0);
    // CRC32 catches every 1-3 bit flip: each corrupted frame is rejected.
    assert_eq!(r.rejected, r.corrupted);
}

#[test]
fn bench_flags_select_one_row() {
    use farhand_protocol::linkbench::LinkBenchFlags;
    let cfg = LinkBenchConfig::from_flags(&LinkBenchFlags {
        preset: Some("paper".into()),
        loss: Some(0.05),
        n0: Some(6),
        duration_s: Some(3.0),
        ..LinkBenchFlags::default()
    })
    .unwrap();
    assert_eq!(cfg.impairments.len(), 1);
    assert_eq!(cfg.impairments[0].params.loss, 0.05);
    assert_eq!(cfg.impairments[0].params.rate_bps, 45_000.0);
    assert_eq!(cfg.n0, 6);
    let r = run_link_bench(&cfg);
    assert_eq!(r.rows.len(), Strategy::ALL.len() + 1);
    assert!(
        LinkBenchConfig::from_flags(&LinkBenchFlags {
            preset: Some("moon".into()),
            ..LinkBenchFlags::default()
        })
        .is_err()
    );
    assert!(
        LinkBenchConfig::from_flags(&LinkBenchFlags {
            loss: Some(2.0),
            ..LinkBenchFlags::default()
        })
        .is_err()
    );
}

#[test]
fn a_table_without_loss_judges_no_loss_goal() {
    // `bench link --corrupt 0.5` alone has no lossy row: the goal "at every loss rate" was
    // printed as a failure with nothing after it; now it is left out, and the corruption
    // row's own figure (nothing corrupted delivered) stands
    use farhand_protocol::linkbench::{LinkBenchFlags, check_goals, format_table};
    let cfg = LinkBenchConfig::from_flags(&LinkBenchFlags {
        corrupt: Some(0.5),
        duration_s: Some(2.0),
        ..LinkBenchFlags::default()
    })
    .unwrap();
    let r = run_link_bench(&cfg);
    let goals = check_goals(&r);
    assert!(
        goals.iter().all(|g| !g.name.contains("every loss rate")),
        "{goals:?}"
    );
    assert!(goals.iter().all(|g| g.pass), "{goals:?}");
    assert!(!format_table(&r).contains("FAIL"), "{}", format_table(&r));
    assert!(r.rows.iter().all(|row| row.corrupt_delivered == 0));
    // with loss, it is judged
    let lossy = LinkBenchConfig::from_flags(&LinkBenchFlags {
        loss: Some(0.05),
        duration_s: Some(2.0),
        ..LinkBenchFlags::default()
    })
    .unwrap();
    let goals = check_goals(&run_link_bench(&lossy));
    assert!(
        goals.iter().any(|g| g.name.contains("every loss rate")),
        "{goals:?}"
    );
}
