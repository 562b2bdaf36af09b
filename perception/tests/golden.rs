//! Golden checks against reference implementations.
//!
//! - UKF vs filterpy 2.0's `UnscentedKalmanFilter` (fixture made by
//!   `fixtures/make_ukf_fixture.py`): state within 1e-10 m (+1e-8 relative) and covariance
//!   diagonal within 1e-9 relative (measured: about 2e-12 and 6e-13), over every step of two cases with variable time steps.
//! - One Euro vs the authors' `groundTruth.csv`, read from `../shared/data` when present
//!   (skipped with a message otherwise; the data are never copied into the repository).

use std::path::PathBuf;

use farhand_perception::{UkfParams, one_euro_reference_check};
use nalgebra::Vector3;
use serde_json::Value;

fn num(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

fn vecs(v: &Value) -> Vec<Vec<f64>> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|r| r.as_array().expect("row").iter().map(num).collect())
        .collect()
}

#[test]
fn ukf_matches_filterpy() {
    let text = include_str!("../fixtures/ukf_filterpy.json");
    let root: Value = serde_json::from_str(text).expect("fixture json");
    let cases = root["cases"].as_array().expect("cases");
    assert_eq!(cases.len(), 2);
    for (ci, c) in cases.iter().enumerate() {
        let params = UkfParams {
            alpha: num(&c["alpha"]),
            beta: num(&c["beta"]),
            kappa: num(&c["kappa"]),
            measurement_std_m: num(&c["measurement_std_m"]),
            jerk_density: num(&c["jerk_density"]),
            initial_velocity_std: num(&c["initial_velocity_std"]),
            initial_acceleration_std: num(&c["initial_acceleration_std"]),
            gate_chi2: None,
            maneuver_gain: 0.0,
            zupt_speed_m_s: 0.0,
            // filterpy's filter is the single-model UKF (no interacting-multiple-model bank)
            ..UkfParams::single_model()
        };
        let mut ukf = params.check().expect("params");
        let ts: Vec<f64> = c["t"].as_array().expect("t").iter().map(num).collect();
        let zs = vecs(&c["z"]);
        let xs = vecs(&c["x"]);
        let ps = vecs(&c["p_diag"]);
        let mut worst_x = 0.0f64;
        let mut worst_p = 0.0f64;
        for k in 0..ts.len() {
            let z = Vector3::new(zs[k][0], zs[k][1], zs[k][2]);
            let up = ukf.update(ts[k], &z).expect("update");
            assert!(up.accepted);
            let x = ukf.state();
            let p = ukf.covariance();
            for i in 0..9 {
                let ex = (x[i] - xs[k][i]).abs();
                let tol = 1e-10 + 1e-8 * xs[k][i].abs();
                assert!(
                    ex <= tol,
                    "case {ci} step {k} state {i}: {} vs {} (err {ex:e})",
                    x[i],
                    xs[k][i]
                );
                worst_x = worst_x.max(ex);
                let ep = (p[(i, i)] - ps[k][i]).abs() / ps[k][i].abs().max(1e-300);
                assert!(
                    ep <= 1e-9,
                    "case {ci} step {k} P[{i}{i}]: {} vs {} (rel {ep:e})",
                    p[(i, i)],
                    ps[k][i]
                );
                worst_p = worst_p.max(ep);
            }
        }
        println!("case {ci}: worst state error {worst_x:e}, worst relative P error {worst_p:e}");
    }
}

fn shared_data(rel: &str) -> Option<PathBuf> {
    let base = std::env::var_os("FARHAND_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data"));
    let p = base.join(rel);
    p.is_file().then_some(p)
}

#[test]
fn one_euro_matches_authors_reference_when_data_present() {
    let Some(path) = shared_data("one-euro-filter/groundTruth.csv") else {
        println!(
            "SKIP: ../shared/data/one-euro-filter/groundTruth.csv not found (set FARHAND_SHARED_DATA)"
        );
        return;
    };
    let text = std::fs::read_to_string(&path).expect("read groundTruth.csv");
    let check = one_euro_reference_check(&text).expect("check");
    println!(
        "One Euro vs reference: {} samples, max abs error {:e}, mean {:e}",
        check.samples, check.max_abs_error, check.mean_abs_error
    );
    assert!(check.samples >= 1000);
    assert!(check.pass, "max abs error {} >= 1e-3", check.max_abs_error);
}

#[test]
fn one_euro_check_rejects_bad_csv() {
    assert!(one_euro_reference_check("").is_err());
    assert!(one_euro_reference_check("timestamp,noisy\n0,1\n").is_err());
    assert!(one_euro_reference_check("timestamp,signal,noisy,filtered\n0,0,x,0\n").is_err());
    assert!(
        one_euro_reference_check("timestamp,signal,noisy,filtered\n1,0,0,0\n0.5,0,0,0\n").is_err()
    );
    // a reference that is not a number: its error was NaN, which the maximum skipped, and the
    // check passed (`farhand eval filter` exited 0) on references that were all NaN
    assert!(matches!(
        one_euro_reference_check("timestamp,signal,noisy,filtered\n0,0,0.5,nan\n0.01,0,0.6,NaN\n"),
        Err(farhand_perception::PerceptionError::Csv { line: 2, .. })
    ));
    // a tiny well-formed file: first output equals the input
    let ok =
        one_euro_reference_check("timestamp,signal,noisy,filtered\n0,0,0.5,0.5\n").expect("ok");
    assert_eq!(ok.samples, 1);
    assert!(ok.pass);
}
