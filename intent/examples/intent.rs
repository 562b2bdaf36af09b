//! Parses the utterances given as arguments (or one per stdin line) with the committed model and
//! prints one JSON result per line: `cargo run -p farhand-intent --example intent -- "move 10 cm left"`.

use std::io::BufRead;

use farhand_intent::IntentParser;

fn main() {
    let p = IntentParser::default();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let lines: Vec<String> = if args.is_empty() {
        std::io::stdin()
            .lock()
            .lines()
            .map_while(Result::ok)
            .collect()
    } else {
        args
    };
    for l in lines {
        let r = p.parse(&l, Some([0.0, 0.6, 0.8]));
        println!("{:60} {}", l, serde_json::to_string(&r).unwrap_or_default());
    }
}
