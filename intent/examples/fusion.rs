//! Plays the scripted speech + gesture stream through the fuser and prints the report as JSON:
//! `cargo run --release -p farhand-intent --example fusion -- [EPISODES] [SEED]`.

use std::sync::Arc;

use farhand_intent::IntentParser;
use farhand_intent::fusion::{FusionParams, simulate};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let episodes = args.first().map_or(Ok(10_000), |a| a.parse())?;
    let seed = args.get(1).map_or(Ok(1), |a| a.parse())?;
    let r = simulate(
        Arc::new(IntentParser::default()),
        &FusionParams::default(),
        seed,
        episodes,
    )?;
    println!("{}", serde_json::to_string_pretty(&r)?);
    Ok(())
}
