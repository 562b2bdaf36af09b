//! The trained intent model (TF-IDF + maximum entropy) and the deterministic training function.
//!
//! ```text
//!  corpus (text, label)  ──split: every k-th row of each source──>  train rows | validation rows
//!      │ slots::analyse(text).features                               │
//!      ▼                                                             ▼
//!  TfidfParams::fit(train) ──> Tfidf ──> rows ──> MaxEntParams::fit ──> MaxEnt ──calibrate(val)──> T
//!                                                                         │
//!  Model { classes: 15 ops + "ood", tfidf, maxent, params, stats }  <─────┘   JSON (to_json/from_json)
//! ```

use farhand_protocol::message::Op;
use serde::{Deserialize, Serialize};

use crate::IntentError;
use crate::maxent::{MaxEnt, MaxEntParams};
use crate::slots::analyse;
use crate::tfidf::{Tfidf, TfidfParams};

/// Format tag of model files.
pub const MODEL_FORMAT: &str = "farhand-intent/1";
/// The class name of out-of-domain input.
pub const OOD: &str = "ood";
/// Most corpus rows accepted by [`train`].
pub const MAX_CORPUS: usize = 500_000;

/// One labelled training utterance.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Example {
    /// The utterance.
    pub text: String,
    /// An op name (`move`, `rotate`, ...) or `ood`.
    pub label: String,
    /// Where it came from (`generated`, `handwritten`); the validation split takes rows of
    /// every source.
    #[serde(default)]
    pub source: String,
}

/// Parses a corpus in JSON Lines (`{"text": ..., "label": ..., "source": ...}`; blank lines
/// skipped).
pub fn parse_corpus(jsonl: &str) -> Result<Vec<Example>, IntentError> {
    let mut out = Vec::new();
    for (i, line) in jsonl.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let e: Example = serde_json::from_str(line)
            .map_err(|e| IntentError::Data(format!("corpus line {}: {e}", i + 1)))?;
        out.push(e);
        if out.len() > MAX_CORPUS {
            return Err(IntentError::Data(format!(
                "corpus exceeds {MAX_CORPUS} rows"
            )));
        }
    }
    Ok(out)
}

/// Writes a corpus as JSON Lines (one row per line, trailing newline).
pub fn corpus_to_jsonl(corpus: &[Example]) -> String {
    let mut s = String::new();
    for e in corpus {
        // serialising a struct of strings cannot fail
        s.push_str(&serde_json::to_string(e).unwrap_or_default());
        s.push('\n');
    }
    s
}

/// The class names in output order: the 15 ops in wire order, then `ood`.
pub fn class_names() -> Vec<String> {
    Op::ALL
        .iter()
        .map(|o| o.name().to_string())
        .chain(std::iter::once(OOD.to_string()))
        .collect()
}

/// Parameters of [`train`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrainParams {
    /// The vectoriser.
    pub tfidf: TfidfParams,
    /// The classifier.
    pub maxent: MaxEntParams,
    /// Every `validation_every`-th row of each source goes to the calibration split (>= 2).
    pub validation_every: usize,
}

impl Default for TrainParams {
    fn default() -> Self {
        TrainParams {
            tfidf: TfidfParams {
                ngram_max: 2,
                min_df: 2,
            },
            maxent: MaxEntParams::default(),
            validation_every: 5,
        }
    }
}

impl TrainParams {
    /// Checks the parameters.
    pub fn check(&self) -> Result<(), IntentError> {
        self.tfidf.check()?;
        self.maxent.check()?;
        if self.validation_every < 2 {
            return Err(IntentError::InvalidParam(
                "validation_every must be >= 2".into(),
            ));
        }
        Ok(())
    }
}

/// Figures recorded while training.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrainStats {
    /// Rows fitted on.
    pub n_train: usize,
    /// Rows calibrated on.
    pub n_validation: usize,
    /// Vocabulary size.
    pub n_features: usize,
    /// Accuracy on the training rows.
    pub train_accuracy: f64,
    /// Accuracy on the validation rows.
    pub validation_accuracy: f64,
    /// Validation NLL before temperature scaling.
    pub validation_nll_raw: f64,
    /// Validation NLL after temperature scaling.
    pub validation_nll: f64,
    /// The fitted temperature.
    pub temperature: f64,
}

/// A trained model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Model {
    /// Always [`MODEL_FORMAT`].
    pub format: String,
    /// Class names in output order ([`class_names`]).
    pub classes: Vec<String>,
    /// Parameters it was trained with.
    pub params: TrainParams,
    /// Training figures.
    pub stats: TrainStats,
    /// The vectoriser.
    pub tfidf: Tfidf,
    /// The classifier.
    pub maxent: MaxEnt,
}

/// What the classifier says about one utterance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Classification {
    /// The op, or `None` for out-of-domain.
    pub op: Option<Op>,
    /// Calibrated probability of that class.
    pub probability: f64,
    /// How many of the utterance's n-grams the vocabulary knows.
    pub known_ngrams: usize,
}

impl Model {
    /// Reads a model from JSON and checks it.
    pub fn from_json(json: &str) -> Result<Model, IntentError> {
        let m: Model =
            serde_json::from_str(json).map_err(|e| IntentError::Model(format!("{e}")))?;
        m.check()?;
        Ok(m)
    }

    /// The model as JSON.
    pub fn to_json(&self) -> String {
        // a struct of numbers and strings always serialises
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Checks the model's consistency.
    pub fn check(&self) -> Result<(), IntentError> {
        if self.format != MODEL_FORMAT {
            return Err(IntentError::Model(format!(
                "format {:?}, expected {MODEL_FORMAT:?}",
                self.format
            )));
        }
        if self.classes != class_names() {
            return Err(IntentError::Model("unexpected class list".into()));
        }
        self.tfidf.check()?;
        self.maxent.check()?;
        if self.maxent.n_features() != self.tfidf.len()
            || self.maxent.n_classes() != self.classes.len()
        {
            return Err(IntentError::Model(
                "vectoriser and classifier do not match".into(),
            ));
        }
        Ok(())
    }

    /// Calibrated probabilities of every class (in [`class_names`] order).
    pub fn probabilities(&self, features: &[String]) -> Vec<f64> {
        self.maxent.predict_proba(&self.tfidf.transform(features))
    }

    /// Classifies classifier features (from [`crate::slots::Analysis::features`]).
    pub fn classify(&self, features: &[String]) -> Classification {
        let (row, known) = self.tfidf.transform_counted(features);
        let p = self.maxent.predict_proba(&row);
        let (best, prob) =
            p.iter()
                .copied()
                .enumerate()
                .fold(
                    (0, f64::NEG_INFINITY),
                    |acc, (i, v)| if v > acc.1 { (i, v) } else { acc },
                );
        Classification {
            op: Op::ALL.get(best).copied(),
            probability: prob,
            known_ngrams: known,
        }
    }
}

fn class_index(label: &str) -> Option<usize> {
    if label == OOD {
        return Some(Op::ALL.len());
    }
    Op::ALL.iter().position(|o| o.name() == label)
}

/// Trains a model on a labelled corpus. Deterministic: the same corpus (in the same order) and
/// parameters give the same model.
pub fn train(corpus: &[Example], params: &TrainParams) -> Result<Model, IntentError> {
    params.check()?;
    if corpus.len() > MAX_CORPUS {
        return Err(IntentError::Data(format!(
            "corpus exceeds {MAX_CORPUS} rows"
        )));
    }
    let mut train_docs = Vec::new();
    let mut train_y = Vec::new();
    let mut val_docs = Vec::new();
    let mut val_y = Vec::new();
    let mut per_source: Vec<(&str, usize)> = Vec::new();
    for (i, e) in corpus.iter().enumerate() {
        let y = class_index(&e.label).ok_or_else(|| {
            IntentError::Data(format!("row {}: unknown label {:?}", i + 1, e.label))
        })?;
        let k = match per_source.iter_mut().find(|(s, _)| *s == e.source) {
            Some((_, k)) => {
                *k += 1;
                *k
            }
            None => {
                per_source.push((&e.source, 1));
                1
            }
        };
        let f = analyse(&e.text).features;
        if k % params.validation_every == 0 {
            val_docs.push(f);
            val_y.push(y);
        } else {
            train_docs.push(f);
            train_y.push(y);
        }
    }
    if train_docs.is_empty() || val_docs.is_empty() {
        return Err(IntentError::Data(
            "corpus too small for a validation split".into(),
        ));
    }
    let classes = class_names();
    let tfidf = params.tfidf.fit(&train_docs)?;
    let xt: Vec<_> = train_docs.iter().map(|d| tfidf.transform(d)).collect();
    let xv: Vec<_> = val_docs.iter().map(|d| tfidf.transform(d)).collect();
    let mut maxent = params
        .maxent
        .fit(&xt, &train_y, classes.len(), tfidf.len())?;
    let acc = |m: &MaxEnt, x: &[crate::tfidf::SparseRow], y: &[usize]| {
        let ok = x
            .iter()
            .zip(y)
            .filter(|(r, c)| {
                let p = m.predict_proba(r);
                let best = (0..p.len()).fold(0, |b, i| if p[i] > p[b] { i } else { b });
                best == **c
            })
            .count();
        ok as f64 / x.len().max(1) as f64
    };
    let validation_nll_raw = maxent.mean_nll(&xv, &val_y);
    let temperature = maxent.calibrate(&xv, &val_y)?;
    let stats = TrainStats {
        n_train: xt.len(),
        n_validation: xv.len(),
        n_features: tfidf.len(),
        train_accuracy: acc(&maxent, &xt, &train_y),
        validation_accuracy: acc(&maxent, &xv, &val_y),
        validation_nll_raw,
        validation_nll: maxent.mean_nll(&xv, &val_y),
        temperature,
    };
    Ok(Model {
        format: MODEL_FORMAT.into(),
        classes,
        params: *params,
        stats,
        tfidf,
        maxent,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ex(text: &str, label: &str) -> Example {
        Example {
            text: text.into(),
            label: label.into(),
            source: "test".into(),
        }
    }

    fn tiny() -> Vec<Example> {
        let mut c = Vec::new();
        for d in ["left", "right", "up", "down"] {
            for n in ["5 cm", "ten millimetres", "2 inches"] {
                c.push(ex(&format!("move {n} {d}"), "move"));
                c.push(ex(&format!("go {d} {n}"), "move"));
            }
        }
        for s in [
            "stop",
            "halt",
            "stop now",
            "emergency stop",
            "freeze",
            "stop stop",
        ] {
            c.push(ex(s, "stop"));
        }
        for s in ["pause", "wait", "hold on", "pause please", "wait a second"] {
            c.push(ex(s, "pause"));
        }
        for s in [
            "hello there",
            "what a nice day",
            "i like pizza",
            "good morning",
            "nice weather",
        ] {
            c.push(ex(s, "ood"));
        }
        c
    }

    #[test]
    fn trains_classifies_and_roundtrips() {
        let p = TrainParams {
            tfidf: TfidfParams {
                ngram_max: 2,
                min_df: 1,
            },
            maxent: MaxEntParams {
                iterations: 150,
                ..MaxEntParams::default()
            },
            validation_every: 4,
        };
        let m = train(&tiny(), &p).unwrap();
        m.check().unwrap();
        let c = m.classify(&analyse("move 3 cm left").features);
        assert_eq!(c.op, Some(Op::Move));
        assert_eq!(m.classify(&analyse("stop").features).op, Some(Op::Stop));
        assert_eq!(m.classify(&analyse("good morning").features).op, None);
        let back = Model::from_json(&m.to_json()).unwrap();
        assert_eq!(back.tfidf.terms(), m.tfidf.terms());
        for t in ["move 3 cm left", "stop", "hello there"] {
            let (a, b) = (
                m.classify(&analyse(t).features),
                back.classify(&analyse(t).features),
            );
            assert_eq!(a.op, b.op);
            assert!((a.probability - b.probability).abs() < 1e-9);
        }
        assert_eq!(train(&tiny(), &p).unwrap(), m, "training is deterministic");
    }

    #[test]
    fn corpus_jsonl_roundtrip_and_errors() {
        let c = tiny();
        assert_eq!(parse_corpus(&corpus_to_jsonl(&c)).unwrap(), c);
        assert!(parse_corpus("{\"text\": 1}").is_err());
        let bad = vec![ex("hello", "dance")];
        assert!(train(&bad, &TrainParams::default()).is_err());
        assert!(Model::from_json("{}").is_err());
    }
}
