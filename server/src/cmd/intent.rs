//! `farhand intent`: turn an utterance (and optionally a pointing gesture) into an
//! instruction, as the server does for every final transcript.
//!
//! - `farhand intent "move 10 cm to the left"` prints the result as JSON;
//! - `farhand intent --jsonl` reads lines `{"speech": "...", "gesture": {"kind": "point",
//!   "dir": [x, y, z]} | null}` on standard input and writes one result line per input:
//!   `{"understood", "op", "dir", "val", "unit", "confidence", "reason"}`.

use anyhow::{Result, bail};
use clap::Args;
use std::io::Write;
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

/// One result line per non-blank input line, or an error when there are more lines than
/// [`farhand_intent::eval::MAX_LINES`] (the parser's `intent_jsonl` answers only that many:
/// 100 005 lines got 100 000 results and exit 0).
fn jsonl(parser: &farhand_intent::IntentParser, input: &str) -> Result<String> {
    let max = farhand_intent::eval::MAX_LINES;
    let lines = input.lines().filter(|l| !l.trim().is_empty()).count();
    if lines > max {
        bail!("{lines} input lines, at most {max} accepted: give them in parts");
    }
    Ok(farhand_intent::intent_jsonl(parser, input))
}

/// Runs `farhand intent`.
pub fn run(a: IntentArgs) -> Result<ExitCode> {
    let parser = farhand_intent::IntentParser::default();
    if a.jsonl {
        let input =
            super::frame::read_bounded(std::io::stdin().lock(), MAX_INPUT, "standard input")?;
        let out = jsonl(&parser, &input)?;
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

#[cfg(test)]
mod tests {
    #[test]
    fn every_line_is_answered_or_the_input_refused() {
        let parser = farhand_intent::IntentParser::default();
        let max = farhand_intent::eval::MAX_LINES;
        let line = "{\"speech\":\"stop\"}\n";
        let out = super::jsonl(&parser, &line.repeat(3)).unwrap();
        assert_eq!(out.lines().count(), 3);
        let e = super::jsonl(&parser, &line.repeat(max + 5)).unwrap_err();
        assert!(e.to_string().contains("at most 100000"), "{e}");
    }
}
