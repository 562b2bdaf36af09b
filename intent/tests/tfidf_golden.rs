//! The vectoriser agrees with scikit-learn's TfidfVectorizer (fixtures/make_tfidf_fixture.py).

use farhand_intent::tfidf::TfidfParams;
use serde::Deserialize;

#[derive(Deserialize)]
struct Case {
    ngram_max: usize,
    min_df: usize,
    terms: Vec<String>,
    idf: Vec<f64>,
    rows: Vec<Vec<(String, f64)>>,
}

#[derive(Deserialize)]
struct Golden {
    corpus: Vec<String>,
    queries: Vec<String>,
    cases: Vec<Case>,
}

fn toks(s: &str) -> Vec<String> {
    s.split_whitespace().map(str::to_string).collect()
}

#[test]
fn matches_scikit_learn_to_1e6() {
    let g: Golden = serde_json::from_str(include_str!("../fixtures/tfidf_golden.json")).unwrap();
    let docs: Vec<Vec<String>> = g.corpus.iter().map(|d| toks(d)).collect();
    assert_eq!(g.cases.len(), 4);
    for c in &g.cases {
        let t = TfidfParams {
            ngram_max: c.ngram_max,
            min_df: c.min_df,
        }
        .fit(&docs)
        .unwrap();
        assert_eq!(
            t.terms(),
            &c.terms[..],
            "vocabulary, ngram {} min_df {}",
            c.ngram_max,
            c.min_df
        );
        for (a, b) in t.idf().iter().zip(&c.idf) {
            assert!((a - b).abs() < 1e-6, "idf {a} vs {b}");
        }
        for (q, want) in g.queries.iter().zip(&c.rows) {
            let row = t.transform(&toks(q));
            let mut got: Vec<(String, f64)> = row
                .iter()
                .map(|&(i, v)| (t.terms()[i as usize].clone(), v))
                .collect();
            got.sort_by(|a, b| a.0.cmp(&b.0));
            assert_eq!(
                got.len(),
                want.len(),
                "non-zeros of {q:?} (ngram {})",
                c.ngram_max
            );
            for ((ta, va), (tb, vb)) in got.iter().zip(want) {
                assert_eq!(ta, tb, "term order in {q:?}");
                assert!((va - vb).abs() < 1e-6, "{q:?} {ta}: {va} vs {vb}");
            }
        }
    }
}
