//! TF-IDF over word n-grams, to scikit-learn's `TfidfVectorizer` formula.
//!
//! ```text
//!  fit(corpus of n token lists)            transform(one token list)
//!    n-grams 1..=ngram_max ("a", "a b")       same n-grams, raw counts tf(t)
//!    df(t) = documents containing t           w(t) = tf(t) * idf(t)   (terms not in the vocabulary
//!    keep t with df(t) >= min_df                                         are dropped)
//!    idf(t) = ln((1 + n) / (1 + df(t))) + 1   row / ||row||_2         (all-zero rows stay zero)
//! ```
//!
//! Written here rather than taken from linfa because linfa's TF-IDF computes the IDF from the
//! documents it is asked to transform, which cannot be applied to one utterance at a time. This
//! one is fitted once and then transforms single utterances with the stored IDF, exactly as
//! scikit-learn's `fit` + `transform` do (`smooth_idf=True`, `sublinear_tf=False`, `norm="l2"`);
//! `fixtures/make_tfidf_fixture.py` produces the golden vectors the tests compare against.
//! N-grams are joined by one space, the vocabulary is sorted like scikit-learn's.

use std::collections::{BTreeMap, HashMap};

use serde::{Deserialize, Serialize};

use crate::IntentError;

/// Most terms a vocabulary may hold.
pub const MAX_VOCAB: usize = 200_000;

/// Parameters of the vectoriser.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TfidfParams {
    /// Longest n-gram (1 = unigrams, 2 = unigrams and bigrams); 1 to 3.
    pub ngram_max: usize,
    /// Smallest document frequency a term needs to be kept (scikit-learn's integer `min_df`).
    pub min_df: usize,
}

impl Default for TfidfParams {
    fn default() -> Self {
        TfidfParams {
            ngram_max: 2,
            min_df: 1,
        }
    }
}

impl TfidfParams {
    /// Checks the parameters.
    pub fn check(&self) -> Result<(), IntentError> {
        if !(1..=3).contains(&self.ngram_max) {
            return Err(IntentError::InvalidParam(format!(
                "ngram_max must be 1 to 3, got {}",
                self.ngram_max
            )));
        }
        if self.min_df == 0 {
            return Err(IntentError::InvalidParam(
                "min_df must be at least 1".into(),
            ));
        }
        Ok(())
    }

    /// Fits the vocabulary and IDF on a corpus of token lists.
    pub fn fit<S: AsRef<str>>(&self, docs: &[Vec<S>]) -> Result<Tfidf, IntentError> {
        self.check()?;
        if docs.is_empty() {
            return Err(IntentError::Data(
                "cannot fit TF-IDF on an empty corpus".into(),
            ));
        }
        let mut df: BTreeMap<String, usize> = BTreeMap::new();
        let mut seen: Vec<String> = Vec::new();
        for d in docs {
            seen.clear();
            for_each_ngram(d, self.ngram_max, |g| seen.push(g.to_string()));
            seen.sort_unstable();
            seen.dedup();
            for g in &seen {
                *df.entry(g.clone()).or_insert(0) += 1;
            }
            if df.len() > MAX_VOCAB {
                return Err(IntentError::Data(format!(
                    "vocabulary exceeds {MAX_VOCAB} terms"
                )));
            }
        }
        let n = docs.len() as f64;
        let mut terms = Vec::new();
        let mut idf = Vec::new();
        for (t, c) in df {
            if c >= self.min_df {
                idf.push(((1.0 + n) / (1.0 + c as f64)).ln() + 1.0);
                terms.push(t);
            }
        }
        Ok(Tfidf::from_parts(terms, idf, self.ngram_max))
    }
}

/// Calls `f` with every n-gram (n = 1..=max) of `doc`, unigrams first, in scikit-learn's order.
fn for_each_ngram<S: AsRef<str>>(doc: &[S], max: usize, mut f: impl FnMut(&str)) {
    let mut buf = String::new();
    for n in 1..=max {
        if doc.len() < n {
            break;
        }
        for i in 0..=doc.len() - n {
            buf.clear();
            for (k, t) in doc[i..i + n].iter().enumerate() {
                if k > 0 {
                    buf.push(' ');
                }
                buf.push_str(t.as_ref());
            }
            f(&buf);
        }
    }
}

/// A fitted TF-IDF vectoriser.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "TfidfRepr", into = "TfidfRepr")]
pub struct Tfidf {
    terms: Vec<String>,
    idf: Vec<f64>,
    ngram_max: usize,
    index: HashMap<String, u32>,
}

#[derive(Serialize, Deserialize)]
struct TfidfRepr {
    ngram_max: usize,
    terms: Vec<String>,
    idf: Vec<f64>,
}

impl From<TfidfRepr> for Tfidf {
    fn from(r: TfidfRepr) -> Self {
        Tfidf::from_parts(r.terms, r.idf, r.ngram_max)
    }
}

impl From<Tfidf> for TfidfRepr {
    fn from(t: Tfidf) -> Self {
        TfidfRepr {
            ngram_max: t.ngram_max,
            terms: t.terms,
            idf: t.idf,
        }
    }
}

/// A sparse row: `(feature index, value)` sorted by index.
pub type SparseRow = Vec<(u32, f64)>;

impl Tfidf {
    fn from_parts(mut terms: Vec<String>, mut idf: Vec<f64>, ngram_max: usize) -> Self {
        let n = terms.len().min(idf.len()).min(MAX_VOCAB);
        terms.truncate(n);
        idf.truncate(n);
        let index = terms
            .iter()
            .enumerate()
            .map(|(i, t)| (t.clone(), i as u32))
            .collect();
        Tfidf {
            terms,
            idf,
            ngram_max: ngram_max.clamp(1, 3),
            index,
        }
    }

    /// Checks a deserialised vectoriser (equal lengths, finite positive IDF, sorted terms).
    pub fn check(&self) -> Result<(), IntentError> {
        if self.idf.iter().any(|v| !v.is_finite() || *v < 1.0) {
            return Err(IntentError::Model("TF-IDF idf values must be >= 1".into()));
        }
        if self.terms.windows(2).any(|w| w[0] >= w[1]) {
            return Err(IntentError::Model(
                "TF-IDF terms must be sorted and unique".into(),
            ));
        }
        Ok(())
    }

    /// Number of features (terms).
    pub fn len(&self) -> usize {
        self.terms.len()
    }

    /// True when the vocabulary is empty.
    pub fn is_empty(&self) -> bool {
        self.terms.is_empty()
    }

    /// The terms in feature order (sorted).
    pub fn terms(&self) -> &[String] {
        &self.terms
    }

    /// The IDF of each feature.
    pub fn idf(&self) -> &[f64] {
        &self.idf
    }

    /// Longest n-gram.
    pub fn ngram_max(&self) -> usize {
        self.ngram_max
    }

    /// Feature index of a term.
    pub fn index_of(&self, term: &str) -> Option<u32> {
        self.index.get(term).copied()
    }

    /// The L2-normalised TF-IDF row of one document, plus how many of its n-grams were known.
    pub fn transform_counted<S: AsRef<str>>(&self, doc: &[S]) -> (SparseRow, usize) {
        let mut row: SparseRow = Vec::with_capacity(doc.len() * self.ngram_max);
        let mut known = 0;
        for_each_ngram(doc, self.ngram_max, |g| {
            if let Some(&i) = self.index.get(g) {
                known += 1;
                row.push((i, 1.0));
            }
        });
        row.sort_unstable_by_key(|e| e.0);
        // merge duplicates into counts
        let mut merged: SparseRow = Vec::with_capacity(row.len());
        for (i, c) in row {
            match merged.last_mut() {
                Some(last) if last.0 == i => last.1 += c,
                _ => merged.push((i, c)),
            }
        }
        let mut norm = 0.0;
        for e in &mut merged {
            e.1 *= self.idf[e.0 as usize];
            norm += e.1 * e.1;
        }
        if norm > 0.0 {
            let inv = 1.0 / norm.sqrt();
            for e in &mut merged {
                e.1 *= inv;
            }
        }
        (merged, known)
    }

    /// The L2-normalised TF-IDF row of one document.
    pub fn transform<S: AsRef<str>>(&self, doc: &[S]) -> SparseRow {
        self.transform_counted(doc).0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn docs(s: &[&str]) -> Vec<Vec<String>> {
        s.iter()
            .map(|d| d.split_whitespace().map(str::to_string).collect())
            .collect()
    }

    #[test]
    fn idf_formula_and_l2_rows() {
        let d = docs(&["a b", "a c", "a"]);
        let t = TfidfParams {
            ngram_max: 1,
            min_df: 1,
        }
        .fit(&d)
        .unwrap();
        assert_eq!(t.terms(), &["a", "b", "c"]);
        // idf(a) = ln(4/4) + 1 = 1, idf(b) = ln(4/2) + 1
        assert!((t.idf()[0] - 1.0).abs() < 1e-12);
        assert!((t.idf()[1] - (2.0f64.ln() + 1.0)).abs() < 1e-12);
        let r = t.transform(&["a", "b", "b", "zzz"]);
        let norm: f64 = r.iter().map(|e| e.1 * e.1).sum();
        assert!((norm - 1.0).abs() < 1e-12);
        assert_eq!(r.len(), 2);
        let ratio = r[1].1 / r[0].1;
        assert!((ratio - 2.0 * (2.0f64.ln() + 1.0)).abs() < 1e-12);
        assert!(t.transform(&["zzz"]).is_empty());
        assert!(t.transform::<&str>(&[]).is_empty());
    }

    #[test]
    fn bigrams_min_df_and_roundtrip() {
        let d = docs(&["move it left", "move it right", "stop"]);
        let t = TfidfParams {
            ngram_max: 2,
            min_df: 2,
        }
        .fit(&d)
        .unwrap();
        assert_eq!(t.terms(), &["it", "move", "move it"]);
        let json = serde_json::to_string(&t).unwrap();
        let back: Tfidf = serde_json::from_str(&json).unwrap();
        assert_eq!(back, t);
        back.check().unwrap();
        assert_eq!(back.index_of("move it"), Some(2));
    }

    #[test]
    fn bad_params_are_errors() {
        let d = docs(&["a"]);
        assert!(
            TfidfParams {
                ngram_max: 0,
                min_df: 1
            }
            .fit(&d)
            .is_err()
        );
        assert!(
            TfidfParams {
                ngram_max: 2,
                min_df: 0
            }
            .fit(&d)
            .is_err()
        );
        assert!(TfidfParams::default().fit::<String>(&[]).is_err());
    }
}
