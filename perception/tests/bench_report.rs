//! The filter benchmark as a library call: shape of the report, the JSON field names the
//! `--json` contract fixes, config validation, and the orderings it must show.

use farhand_perception::{FilterBenchConfig, run_filter_bench};

fn small() -> FilterBenchConfig {
    FilterBenchConfig {
        duration_s: 8.0,
        timing_repeats: 1,
        particles: 50,
        registration_trials: 20,
        one_euro_min_cutoffs: vec![1.0, 4.0],
        one_euro_betas: vec![0.0, 20.0],
        ..FilterBenchConfig::default()
    }
}

#[test]
fn report_has_every_filter_and_the_json_contract() {
    let mut clock = 0u64;
    let mut now = move || {
        clock += 1000;
        clock
    };
    let r = run_filter_bench(&small(), &mut now).expect("bench");
    let names: Vec<&str> = r.rows.iter().map(|r| r.filter.as_str()).collect();
    for n in [
        "raw",
        "moving_average",
        "one_euro",
        "fingertip_kf",
        "ukf",
        "particle",
    ] {
        assert!(names.contains(&n), "missing row {n}");
    }
    let json = serde_json::to_value(&r.rows).expect("json");
    let first = json[0].as_object().expect("object");
    let mut keys: Vec<&str> = first.keys().map(String::as_str).collect();
    keys.sort();
    assert_eq!(
        keys,
        [
            "filter",
            "jitter_mm",
            "lag_ms",
            "ns_per_update",
            "orient_deg",
            "rms_mm"
        ]
    );
    let ukf = r.rows.iter().find(|r| r.filter == "ukf").expect("ukf");
    let raw = r.rows.iter().find(|r| r.filter == "raw").expect("raw");
    let pf = r
        .rows
        .iter()
        .find(|r| r.filter == "particle")
        .expect("particle");
    assert!(
        json.as_array()
            .expect("array")
            .iter()
            .any(|v| v["orient_deg"].is_null())
    );
    assert!(ukf.orient_deg.is_none());
    assert!(pf.orient_deg.is_some());
    // the UKF smooths a still hand far more than the raw stream, and costs time
    assert!(
        ukf.jitter_mm * 3.0 < raw.jitter_mm,
        "{} vs {}",
        ukf.jitter_mm,
        raw.jitter_mm
    );
    assert!(ukf.rms_mm < raw.rms_mm);
    assert!(pf.orient_deg.unwrap_or(f64::INFINITY) < raw.orient_deg.unwrap_or(0.0));
    assert!(ukf.ns_per_update > 0.0);
    assert_eq!(r.per_speed.len(), 3 * r.rows.len());
    assert!(!r.one_euro_sweep.is_empty());
    assert_eq!(r.head_motion.len(), 2);
    // the moving average lags by about two frames at 90 Hz with its 5-sample window
    let ma = r
        .rows
        .iter()
        .find(|r| r.filter == "moving_average")
        .expect("ma");
    assert!(ma.lag_ms > 15.0 && ma.lag_ms < 35.0, "{}", ma.lag_ms);
    // the pipeline's breakdown adds up to its row, speed by speed
    assert_eq!(r.pipeline_breakdown.len(), 3);
    for b in &r.pipeline_breakdown {
        let row = r
            .per_speed
            .iter()
            .find(|p| p.filter == "pipeline" && p.speed == b.speed)
            .expect("pipeline row");
        assert!(
            (b.rms_mm - row.rms_mm).abs() < 1e-9,
            "{} vs {}",
            b.rms_mm,
            row.rms_mm
        );
        let n = b.samples as f64;
        let k = b.reacquiring_samples as f64;
        let mixed =
            ((b.reacquiring_rms_mm.powi(2) * k + b.tracking_rms_mm.powi(2) * (n - k)) / n).sqrt();
        assert!(
            (mixed - b.rms_mm).abs() < 1e-9 * b.rms_mm.max(1.0),
            "{mixed} vs {}",
            b.rms_mm
        );
        assert!((0.0..=1.0).contains(&b.reacquiring_error_share));
    }
}

#[test]
fn bad_config_is_rejected_and_evaluations_are_deterministic() {
    let mut now = || 0u64;
    let bad = FilterBenchConfig {
        duration_s: f64::NAN,
        ..small()
    };
    assert!(run_filter_bench(&bad, &mut now).is_err());
    let no_sweep = FilterBenchConfig {
        one_euro_betas: vec![],
        ..small()
    };
    assert!(run_filter_bench(&no_sweep, &mut now).is_err());
    let cfg = farhand_perception::RegistrationEvalConfig {
        trials: 30,
        ..Default::default()
    };
    let a = farhand_perception::run_registration_eval(&cfg).expect("a");
    let b = farhand_perception::run_registration_eval(&cfg).expect("b");
    assert_eq!(a, b);
}
