//! Golden values from hmmlearn 0.3.3 (`fixtures/make_hmm_fixture.py` made `fixtures/hmm_golden.json`).
use farhand_motion::GaussianHmm;
use nalgebra::{DMatrix, DVector};
use serde_json::Value;

fn mat(v: &Value) -> DMatrix<f64> {
    let rows: Vec<Vec<f64>> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        })
        .collect();
    DMatrix::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
}

fn vec(v: &Value) -> DVector<f64> {
    DVector::from_vec(
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect(),
    )
}

fn close(a: &DMatrix<f64>, b: &DMatrix<f64>, tol: f64) {
    assert_eq!(a.shape(), b.shape());
    for (x, y) in a.iter().zip(b.iter()) {
        assert!(
            (x - y).abs() <= tol * (1.0 + y.abs()),
            "{x} vs {y}\n{a}\n{b}"
        );
    }
}

fn fixture() -> (Value, GaussianHmm, Vec<DMatrix<f64>>) {
    let g: Value = serde_json::from_str(include_str!("../fixtures/hmm_golden.json")).unwrap();
    let m = GaussianHmm::new(
        &vec(&g["start"]),
        &mat(&g["trans"]),
        &mat(&g["means"]),
        &mat(&g["vars"]),
    )
    .unwrap();
    let seqs = g["sequences"].as_array().unwrap().iter().map(mat).collect();
    (g, m, seqs)
}

#[test]
fn forward_log_likelihood_matches_hmmlearn() {
    let (g, m, seqs) = fixture();
    for (s, want) in seqs.iter().zip(g["log_likelihood"].as_array().unwrap()) {
        let want = want.as_f64().unwrap();
        assert!((m.log_likelihood(s).unwrap() - want).abs() < 1e-9, "{want}");
    }
}

#[test]
fn viterbi_matches_hmmlearn() {
    let (g, m, seqs) = fixture();
    for (s, want) in seqs.iter().zip(g["viterbi"].as_array().unwrap()) {
        let (lp, path) = m.viterbi(s).unwrap();
        let want_path: Vec<usize> = want["path"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p.as_u64().unwrap() as usize)
            .collect();
        assert_eq!(path, want_path);
        assert!((lp - want["log_prob"].as_f64().unwrap()).abs() < 1e-9);
    }
}

#[test]
fn one_baum_welch_step_matches_hmmlearn() {
    let (g, m, seqs) = fixture();
    let (next, ll) = m.baum_welch_step(&seqs, &[1e-12, 1e-12]).unwrap();
    let total: f64 = g["log_likelihood"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .sum();
    assert!((ll - total).abs() < 1e-9);
    let a = &g["after_one_step"];
    close(
        &DMatrix::from_column_slice(3, 1, next.start_prob().as_slice()),
        &DMatrix::from_column_slice(3, 1, vec(&a["start"]).as_slice()),
        1e-8,
    );
    close(&next.trans_prob(), &mat(&a["trans"]), 1e-8);
    close(next.means(), &mat(&a["means"]), 1e-8);
    close(next.vars(), &mat(&a["vars"]), 1e-8);
}

#[test]
fn online_forward_matches_hmmlearn() {
    let (g, m, seqs) = fixture();
    for (s, want) in seqs.iter().zip(g["log_likelihood"].as_array().unwrap()) {
        let mut on = m.online();
        let mut ll = 0.0;
        for t in 0..s.nrows() {
            let row: Vec<f64> = s.row(t).iter().copied().collect();
            ll = on.update(&m, &row).unwrap();
        }
        assert!((ll - want.as_f64().unwrap()).abs() < 1e-9);
    }
}
