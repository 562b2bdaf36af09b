//! `farhand eval ...`: evaluations on data sets, including real ones nobody on the team made.
//!
//! - `eval filter --data groundTruth.csv`: the One Euro filter against its authors'
//!   reference output (must agree within 1e-3).
//! - `eval gesture --data PATH --format {ts,mediapipe-keypoint,mediapipe-history}`:
//!   recognizers on UCR/UEA `.ts` folders or the MediaPipe hand-gesture CSVs.
//! - `eval intent --data FILE.jsonl`: the speech + gesture instruction parser on lines with
//!   an `expect` object.
//!
//! File reading happens here; parsing and evaluation are pure functions of the crates.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Largest data file read, in bytes.
const MAX_DATA_FILE: u64 = 256 * 1024 * 1024;

/// `farhand eval ...`
#[derive(Debug, Subcommand)]
pub enum EvalCommand {
    /// Check the One Euro filter against the authors' reference output (groundTruth.csv).
    Filter(FilterArgs),
    /// Evaluate the gesture recognizers on a labelled data set.
    Gesture(GestureArgs),
    /// Evaluate the instruction parser on JSON Lines with `expect` objects.
    Intent(IntentArgs),
}

/// Arguments of `eval filter`.
#[derive(Debug, Args)]
pub struct FilterArgs {
    /// The authors' groundTruth.csv (columns timestamp, signal, noisy, filtered).
    #[arg(long)]
    pub data: PathBuf,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Data formats of `eval gesture`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum GestureFormat {
    /// A UCR/UEA folder holding NAME_TRAIN.ts and NAME_TEST.ts.
    Ts,
    /// MediaPipe keypoint.csv: label, then 21 (x, y) landmarks (static hand shapes).
    MediapipeKeypoint,
    /// MediaPipe point_history.csv: label, then 16 fingertip (x, y) points (dynamic gestures).
    MediapipeHistory,
}

/// Arguments of `eval gesture`.
#[derive(Debug, Args)]
pub struct GestureArgs {
    /// The data: a folder (ts) or a CSV file (mediapipe-*).
    #[arg(long)]
    pub data: PathBuf,
    /// The data's format.
    #[arg(long, value_enum)]
    pub format: GestureFormat,
    /// Print one JSON array of {method, accuracy, macro_f1, confusion}.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `eval intent`.
#[derive(Debug, Args)]
pub struct IntentArgs {
    /// JSON Lines: {"speech": ..., "gesture": {...} | null, "expect": {...}}.
    #[arg(long)]
    pub data: PathBuf,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs an `eval` subcommand.
pub fn run(cmd: EvalCommand) -> Result<ExitCode> {
    match cmd {
        EvalCommand::Filter(a) => filter(a),
        EvalCommand::Gesture(a) => gesture(a),
        EvalCommand::Intent(a) => intent(a),
    }
}

/// Reads a bounded text file with a clear error (the bytes read are counted: `/dev/zero` or a
/// FIFO reports a length of 0).
pub(crate) fn read_text(path: &Path) -> Result<String> {
    let bytes = crate::config::read_limited(path, MAX_DATA_FILE).map_err(|e| {
        if e.kind() == std::io::ErrorKind::FileTooLarge {
            anyhow::anyhow!("{} is over the {MAX_DATA_FILE} byte limit", path.display())
        } else {
            anyhow::Error::new(e).context(format!("cannot read {}", path.display()))
        }
    })?;
    String::from_utf8(bytes)
        .with_context(|| format!("cannot read {} as UTF-8 text", path.display()))
}

fn filter(a: FilterArgs) -> Result<ExitCode> {
    let text = read_text(&a.data)?;
    let check = farhand_perception::one_euro::one_euro_reference_check(&text)
        .with_context(|| format!("evaluating {}", a.data.display()))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&check)?);
    } else {
        println!(
            "One Euro filter vs the reference output: {} samples, max |error| {:.3e}, mean {:.3e}, tolerance {:.0e}: {}",
            check.samples,
            check.max_abs_error,
            check.mean_abs_error,
            check.tolerance,
            if check.pass { "pass" } else { "FAIL" }
        );
    }
    Ok(if check.pass {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// One row of `eval gesture` (the stable JSON shape).
#[derive(Debug, Clone, Serialize)]
pub struct GestureRow {
    /// `lstm`, `hmm`, `hmm_ss` or `dtw_1nn`.
    pub method: String,
    /// Fraction correct.
    pub accuracy: f64,
    /// Macro-averaged F1.
    pub macro_f1: f64,
    /// `confusion[true][predicted]`.
    pub confusion: Vec<Vec<u64>>,
}

fn find_ts_pair(dir: &Path) -> Result<(PathBuf, PathBuf)> {
    let mut stems = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))? {
        let p = entry?.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if let Some(stem) = name.strip_suffix("_TRAIN.ts") {
            stems.push(stem.to_owned());
        }
    }
    // one data set a folder: of several, whichever the listing gave last was evaluated, and
    // the output does not name it
    stems.sort();
    if stems.len() > 1 {
        bail!(
            "{} holds {} data sets ({}): give the folder of one",
            dir.display(),
            stems.len(),
            stems.join(", ")
        );
    }
    let stem = stems
        .pop()
        .with_context(|| format!("no NAME_TRAIN.ts in {}", dir.display()))?;
    let (train, test) = (
        dir.join(format!("{stem}_TRAIN.ts")),
        dir.join(format!("{stem}_TEST.ts")),
    );
    if !test.exists() {
        bail!("{} has no matching {}", train.display(), test.display());
    }
    Ok((train, test))
}

fn gesture(a: GestureArgs) -> Result<ExitCode> {
    let mut extra = String::new();
    let rows: Vec<GestureRow> = match a.format {
        GestureFormat::Ts => {
            let (train, test) = find_ts_pair(&a.data)?;
            let rows = farhand_motion::eval::eval_ts(&read_text(&train)?, &read_text(&test)?)
                .context("evaluating the .ts data set")?;
            motion_rows(rows)
        }
        GestureFormat::MediapipeHistory => {
            let labels = a.data.with_file_name("point_history_labels.csv");
            let labels = if labels.exists() {
                read_text(&labels)?
            } else {
                String::new()
            };
            let report = farhand_motion::eval::eval_point_history(&read_text(&a.data)?, &labels)
                .context("evaluating point_history")?;
            extra.push_str(&format!(
                "held-out split: {} training and {} test sequences\n",
                report.train, report.test
            ));
            for f in &report.forecast {
                extra.push_str(&format!(
                    "forecast {}: Theil's U {:.4} (bias {:.3}, variance {:.3}, covariance {:.3}), RMSE {:.4}, {} windows\n",
                    f.method,
                    f.theil.u,
                    f.theil.bias,
                    f.theil.variance,
                    f.theil.covariance,
                    f.theil.rmse,
                    f.windows
                ));
            }
            motion_rows(report.rows)
        }
        GestureFormat::MediapipeKeypoint => {
            let csv = read_text(&a.data)?;
            let rows = farhand_gesture::report::eval_mediapipe_keypoint(
                &csv,
                &farhand_gesture::report::KeypointExperiment::default(),
            )
            .context("evaluating keypoint.csv")?;
            rows.into_iter()
                .map(|r| GestureRow {
                    method: r.method,
                    accuracy: r.accuracy,
                    macro_f1: r.macro_f1,
                    confusion: r
                        .confusion
                        .into_iter()
                        .map(|row| row.into_iter().map(u64::from).collect())
                        .collect(),
                })
                .collect()
        }
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        println!(
            "{:<10} {:>9} {:>9}  confusion[true][predicted]",
            "method", "accuracy", "macro_f1"
        );
        for r in &rows {
            println!(
                "{:<10} {:>9.4} {:>9.4}  {:?}",
                r.method, r.accuracy, r.macro_f1, r.confusion
            );
        }
        print!("{extra}");
    }
    Ok(ExitCode::SUCCESS)
}

fn motion_rows(rows: Vec<farhand_motion::eval::EvalRow>) -> Vec<GestureRow> {
    rows.into_iter()
        .map(|r| GestureRow {
            method: r.method,
            accuracy: r.accuracy,
            macro_f1: r.macro_f1,
            confusion: r
                .confusion
                .into_iter()
                .map(|row| row.into_iter().map(|c| c as u64).collect())
                .collect(),
        })
        .collect()
}

fn intent(a: IntentArgs) -> Result<ExitCode> {
    let text = read_text(&a.data)?;
    let parser = farhand_intent::IntentParser::default();
    let r = farhand_intent::eval_jsonl(&parser, &text)
        .with_context(|| format!("evaluating {}", a.data.display()))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{} lines: {} in domain, {} refusals, {} out of domain",
        r.lines, r.in_domain, r.refusals, r.out_of_domain
    );
    println!("op accuracy          {:.4}", r.op_accuracy);
    println!("slot accuracy        {:.4}", r.slot_accuracy);
    println!("exact match          {:.4}", r.exact_match);
    println!("refusals refused     {:.4}", r.refusal_rate);
    println!("out-of-domain reject {:.4}", r.ood_rejection);
    println!("false accepts        {}", r.false_accepts);
    println!("\nconfusion[expected][got]:");
    let w = r.labels.iter().map(String::len).max().unwrap_or(4).max(4);
    print!("{:>w$}", "", w = w + 1);
    for l in &r.labels {
        print!(" {:>4}", l.chars().take(4).collect::<String>());
    }
    println!();
    for (l, row) in r.labels.iter().zip(&r.confusion) {
        print!("{l:>w$} ", w = w);
        for c in row {
            print!(" {c:>4}");
        }
        println!();
    }
    if !r.failures.is_empty() {
        println!("\nfirst mismatches:");
        for f in r.failures.iter().take(20) {
            println!("  line {}: {:?} -> {}", f.line, f.speech, f.got.describe());
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_folder_of_two_data_sets_is_refused() {
        let dir = std::env::temp_dir().join(format!("farhand-ts-pair-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for f in ["A_TRAIN.ts", "A_TEST.ts"] {
            std::fs::write(dir.join(f), "").unwrap();
        }
        assert_eq!(super::find_ts_pair(&dir).unwrap().0, dir.join("A_TRAIN.ts"));
        for f in ["B_TRAIN.ts", "B_TEST.ts"] {
            std::fs::write(dir.join(f), "").unwrap();
        }
        let e = super::find_ts_pair(&dir).map_err(|e| e.to_string());
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(
            e.as_ref()
                .is_err_and(|e| e.ends_with("holds 2 data sets (A, B): give the folder of one")),
            "{e:?}"
        );
    }

    #[cfg(unix)]
    #[test]
    fn a_device_is_read_to_the_limit_only() {
        // /dev/zero reports 0 bytes: read whole, it took 2.1 GB before "out of memory"
        let e = super::read_text(std::path::Path::new("/dev/zero")).unwrap_err();
        assert!(
            e.to_string().contains("over the 268435456 byte limit"),
            "{e:#}"
        );
    }
}
