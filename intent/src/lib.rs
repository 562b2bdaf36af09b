//! Speech + gesture instructions for Farhand: the multimodal instruction generation of Du et al.
//! (section V, Table 1): text -> TF-IDF -> maximum-entropy classifier -> `[op, dir, val, unit]`,
//! with the slots, rejection rules and gesture fusion a teleoperator needs.
//!
//! ```text
//!  SpeechText ("uh move it like ten centimetres this way", t)     GestureText (point, D, [t0, t1])
//!      │                                                                  │
//!      │ normalize: lowercase, fillers, spellings, recogniser confusions  │
//!      │ slots: numbers + units (converted, limits), directions, deixis   │
//!      │ model: TF-IDF (scikit-learn formula) -> MaxEnt -> temperature T  │
//!      ▼                                                                  ▼
//!  parser: IntentParser ── Outcome::Ready(result) ─────────────────> fusion::Fuser ── poll(now) ──>
//!                      └─ Outcome::NeedsPoint(pending) ── binds the pointing ray nearest the deictic
//!                         word within ±window, or after the window "which direction?"; gesture-only
//!                         commands: open palm held still -> pause, fist -> close
//!      ▼
//!  IntentResult {understood, op, dir, val, unit, confidence, reason}
//!      -> farhand_protocol Instruction (robot, reliable channel) + Feedback (operator)
//!  eval: op / slot / exact-match accuracy, OOD rejection, confusion matrix over JSON Lines
//! ```
//!
//! Modules: [`normalize`] (tokens), [`slots`] (quantities, directions, cues, limits),
//! [`tfidf`] (vectoriser), [`maxent`] (classifier + calibration), [`model`] (model file and
//! `train`), [`corpus`] (the deterministic corpus generator), [`parser`] (decision and slots per
//! op), [`fusion`] (timed speech + gesture binding), [`eval`] (held-out evaluation and JSON Lines
//! I/O as pure functions over text).
//!
//! The crate is pure: no files, no clock (times are arguments), no printing. A command it is
//! unsure of is never understood: out-of-domain text, low calibrated confidence, questions,
//! negations, cut-off sentences, reports of what happened, conditions ("if it slips, ..."),
//! someone else's words ("he said ..."), missing or conflicting slots and values beyond the
//! safety limits all come back as `understood: false` with a short reason. The one deliberate exception leans
//! the safe way: an unsure utterance that says "stop" (or "halt", "freeze", "abort", "emergency")
//! as a word of its own becomes `stop`.
//!
//! Data and model: `data/train.jsonl` is [`corpus::generate`] with default parameters (templates
//! plus `data/handwritten.tsv`); `models/intent.json` is [`train`] on it with default parameters
//! (`cargo run --release -p farhand-intent --example train` rewrites both, bit for bit);
//! [`IntentParser::default`] embeds that model at compile time. `data/heldout.jsonl`,
//! `data/heldout_blind.jsonl` and `data/heldout_blind2.jsonl` to `data/heldout_blind6.jsonl`
//! are evaluation splits written separately from the templates (the last five by sessions that
//! saw neither the parser nor its data; `tests/heldout.rs` records their first scores).

#![warn(missing_docs)]

pub mod corpus;
pub mod eval;
pub mod fusion;
pub mod maxent;
pub mod model;
pub mod normalize;
mod numbers;
pub mod parser;
pub mod slots;
pub mod tfidf;

pub use eval::{EvalReport, eval_jsonl, intent_jsonl};
pub use fusion::{Fuser, FusionParams};
pub use model::{Example, Model, TrainParams, train};
pub use parser::{IntentParser, IntentResult, Outcome, ParseParams};

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum IntentError {
    /// A parameter is out of range.
    #[error("invalid parameter: {0}")]
    InvalidParam(String),
    /// Input data is malformed.
    #[error("bad data: {0}")]
    Data(String),
    /// A model file is malformed.
    #[error("bad model: {0}")]
    Model(String),
}
