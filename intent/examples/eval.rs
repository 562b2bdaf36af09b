//! Evaluates the committed model on a JSON Lines file (default: the held-out split) and prints
//! the table, or JSON with `--json`:
//! `cargo run --release -p farhand-intent --example eval -- [FILE.jsonl] [--json]`.

use farhand_intent::{IntentParser, eval_jsonl};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let json = args.iter().any(|a| a == "--json");
    let path = args
        .iter()
        .find(|a| !a.starts_with("--"))
        .cloned()
        .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/data/heldout.jsonl").into());
    let data = std::fs::read_to_string(&path)?;
    let report = eval_jsonl(&IntentParser::default(), &data)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.to_table());
    }
    Ok(())
}
