//! `farhand train ...`: the commands that make the committed model files.
//!
//! - `train intent`: generates the instruction corpus (deterministic), trains the TF-IDF +
//!   maximum-entropy model, and writes both (`intent/data/train.jsonl`,
//!   `intent/models/intent.json`).
//! - `train gesture --seed S`: trains the hand-shape LSTMs (synthetic 3-D players, and the
//!   2-D MediaPipe variant when `--keypoint` is given) and writes `gesture/models/`.
//!
//! Training is deterministic: the same inputs and seed give the same bytes.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

use super::eval::read_text;

/// `farhand train ...`
#[derive(Debug, Subcommand)]
pub enum TrainCommand {
    /// Train the speech instruction classifier.
    Intent(IntentArgs),
    /// Train the hand-shape LSTMs.
    Gesture(GestureArgs),
}

/// Arguments of `train intent`.
#[derive(Debug, Args)]
pub struct IntentArgs {
    /// Train on this corpus (JSON Lines of {"text", "label"}) instead of generating it.
    #[arg(long)]
    pub corpus: Option<PathBuf>,
    /// Where to write the generated corpus (ignored with --corpus).
    #[arg(long, default_value = "intent/data/train.jsonl")]
    pub corpus_out: PathBuf,
    /// Where to write the model.
    #[arg(long, default_value = "intent/models/intent.json")]
    pub out: PathBuf,
}

/// Arguments of `train gesture`.
#[derive(Debug, Args)]
pub struct GestureArgs {
    /// Seed of the synthetic players, the split and the weight initialisation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// MediaPipe keypoint.csv for the 2-D model (e.g. ../shared/data/mediapipe-hand-gestures/keypoint.csv).
    #[arg(long)]
    pub keypoint: Option<PathBuf>,
    /// Folder for the model files and train-report.json.
    #[arg(long, default_value = "gesture/models")]
    pub out_dir: PathBuf,
}

/// Runs a `train` subcommand.
pub fn run(cmd: TrainCommand) -> Result<ExitCode> {
    match cmd {
        TrainCommand::Intent(a) => intent(a),
        TrainCommand::Gesture(a) => gesture(a),
    }
}

fn write(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent()
        && !dir.as_os_str().is_empty()
    {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    std::fs::write(path, bytes).with_context(|| format!("cannot write {}", path.display()))
}

fn intent(a: IntentArgs) -> Result<ExitCode> {
    use farhand_intent::corpus::{CorpusParams, generate};
    use farhand_intent::model::{TrainParams, corpus_to_jsonl, parse_corpus, train};
    let corpus = match &a.corpus {
        Some(p) => {
            parse_corpus(&read_text(p)?).with_context(|| format!("corpus {}", p.display()))?
        }
        None => {
            let c = generate(&CorpusParams::default());
            write(&a.corpus_out, corpus_to_jsonl(&c).as_bytes())?;
            println!("wrote {} ({} rows)", a.corpus_out.display(), c.len());
            c
        }
    };
    let model = train(&corpus, &TrainParams::default()).context("training")?;
    write(&a.out, (model.to_json() + "\n").as_bytes())?;
    let s = &model.stats;
    println!(
        "wrote {}: {} rows -> {} features; train accuracy {:.4}, validation accuracy {:.4}, validation NLL {:.4} -> {:.4} at temperature {:.3}",
        a.out.display(),
        corpus.len(),
        s.n_features,
        s.train_accuracy,
        s.validation_accuracy,
        s.validation_nll_raw,
        s.validation_nll,
        s.temperature
    );
    Ok(ExitCode::SUCCESS)
}

fn gesture(a: GestureArgs) -> Result<ExitCode> {
    let csv = a.keypoint.as_deref().map(read_text).transpose()?;
    let out = farhand_gesture::train::train_gesture(a.seed, csv.as_deref()).context("training")?;
    for f in &out.files {
        let p = a.out_dir.join(&f.name);
        write(&p, &f.bytes)?;
        println!("wrote {} ({} bytes)", p.display(), f.bytes.len());
    }
    let report = serde_json::to_string_pretty(&out.report)? + "\n";
    let p = a.out_dir.join("train-report.json");
    write(&p, report.as_bytes())?;
    println!("wrote {}", p.display());
    let h = &out.report.hand3d.held_out;
    println!("{}", serde_json::to_string(h)?);
    if let Some(k) = &out.report.keypoint2d {
        println!(
            "2-D MediaPipe model: held-out accuracy {:.4}, macro F1 {:.4} ({} train / {} test rows)",
            k.held_out.accuracy, k.held_out.macro_f1, k.train_rows, k.test_rows
        );
    }
    Ok(ExitCode::SUCCESS)
}
