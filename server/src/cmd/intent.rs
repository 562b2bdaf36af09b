//! `farhand intent`: turn an utterance (and optionally a pointing gesture) into an
//! instruction, as the server does for every final transcript.
//!
//! - `farhand intent "move 10 cm to the left"` prints the result as JSON;
//! - `farhand intent --jsonl` reads lines `{"speech": "...", "gesture": {"kind": "point",
//!   "dir": [x, y, z]} | null}` on standard input and writes one result line per input:
//!   `{"understood", "op", "dir", "val", "unit", "confidence", "reason"}`.

use anyhow::{Context, Result, bail};
use clap::Args;
use std::io::{Read, Write};
use std::process::ExitCode;

/// Largest standard input read by `--jsonl`.
const MAX_INPUT: u64 = 64 * 1024 * 1024;

/// Arguments of `farhand intent`.
#[derive(Debug, Args)]
pub struct IntentArgs {
    /// The utterance (omit with --jsonl).
    pub text: Option<String>,
    /// A pointing direction [x, y, z] in the robot frame bound to the utterance, e.g. `--point 1 0 0`.
    #[arg(long, value_delimiter = ',', num_args = 3, allow_hyphen_values = true)]
    pub point: Option<Vec<f32>>,
    /// Read JSON Lines on standard input and write one result line per input line.
    #[arg(long, conflicts_with = "text")]
    pub jsonl: bool,
}

/// Runs `farhand intent`.
pub fn run(a: IntentArgs) -> Result<ExitCode> {
    let parser = farhand_intent::IntentParser::default();
    if a.jsonl {
        let mut input = String::new();
        std::io::stdin()
            .lock()
            .take(MAX_INPUT)
            .read_to_string(&mut input)
            .context("cannot read standard input as text")?;
        let out = farhand_intent::intent_jsonl(&parser, &input);
        let mut stdout = std::io::stdout().lock();
        stdout.write_all(out.as_bytes())?;
        stdout.flush()?;
        return Ok(ExitCode::SUCCESS);
    }
    let Some(text) = a.text else {
        bail!("give an utterance, e.g. farhand intent \"move 10 cm to the left\", or --jsonl");
    };
    let point = a.point.map(|v| [v[0], v[1], v[2]]);
    let result = parser.parse(&text, point);
    println!("{}", serde_json::to_string(&result)?);
    Ok(if result.understood {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}
