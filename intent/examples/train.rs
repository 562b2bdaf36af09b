//! Regenerates the committed corpus and model:
//!
//! ```text
//! cargo run --release -p farhand-intent --example train
//! ```
//!
//! writes `intent/data/train.jsonl` (corpus::generate with the default parameters, which also
//! appends data/handwritten.tsv) and `intent/models/intent.json` (model::train with the default
//! parameters: the same call `farhand train intent` makes).

use std::path::Path;

use farhand_intent::corpus::{CorpusParams, generate};
use farhand_intent::model::{TrainParams, corpus_to_jsonl, train};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let corpus = generate(&CorpusParams::default());
    std::fs::write(root.join("data/train.jsonl"), corpus_to_jsonl(&corpus))?;
    let model = train(&corpus, &TrainParams::default())?;
    std::fs::write(root.join("models/intent.json"), model.to_json() + "\n")?;
    println!(
        "{} rows -> {} features; train acc {:.4}, validation acc {:.4}, NLL {:.4} -> {:.4} at T = {:.3}",
        corpus.len(),
        model.stats.n_features,
        model.stats.train_accuracy,
        model.stats.validation_accuracy,
        model.stats.validation_nll_raw,
        model.stats.validation_nll,
        model.stats.temperature
    );
    Ok(())
}
