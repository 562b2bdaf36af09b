//! Prints the feature-set comparison (the paper's Figs 10-11) as JSON: one model per feature set
//! trained on synthetic players and scored on held-out players.
//!
//! `cargo run --release -p farhand-gesture --example report -- [--seed 0] [--sets all|singles|NAME,NAME]`

use farhand_gesture::features::FeatureSet;
use farhand_gesture::report::{SynthExperiment, feature_set_report};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut seed = 0u64;
    let mut sets = FeatureSet::all_combinations();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--seed" => seed = args.next().ok_or("--seed needs a value")?.parse()?,
            "--sets" => {
                let v = args.next().ok_or("--sets needs a value")?;
                sets = match v.as_str() {
                    "all" => FeatureSet::all_combinations(),
                    "singles" => FeatureSet::all_combinations()
                        .into_iter()
                        .filter(|s| s.count() == 1)
                        .collect(),
                    list => list
                        .split(',')
                        .map(|n| FeatureSet::parse(n).ok_or(format!("unknown feature set {n}")))
                        .collect::<Result<_, _>>()?,
                };
            }
            other => return Err(format!("unknown argument {other}").into()),
        }
    }
    let experiment = SynthExperiment {
        seed,
        ..SynthExperiment::default()
    };
    let report = feature_set_report(&experiment, &sets)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
