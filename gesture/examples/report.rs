//! Prints the feature-set comparison (the paper's Figs 10-11) as JSON: one model per feature set
//! trained on synthetic players and scored on held-out players.
//!
//! `cargo run --release -p farhand-gesture --example report -- [--seed 0] [--sets all|singles|NAME,NAME]
//!    [--train-players N] [--train-repeats N] [--epochs N]`
//!
//! With `--game`, plays the finger-guessing game with the committed model (or the model file
//! given by `--model PATH`) against the held-out synthetic players instead and prints that
//! report.

use farhand_gesture::features::FeatureSet;
use farhand_gesture::game::GameParams;
use farhand_gesture::lstm::LstmModel;
use farhand_gesture::report::{SynthExperiment, feature_set_report, game_report};
use farhand_gesture::train::bundled_hand_model;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut seed = 0u64;
    let mut sets = FeatureSet::all_combinations();
    let mut game = false;
    let mut model_path: Option<String> = None;
    let mut experiment = SynthExperiment::default();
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
            "--game" => game = true,
            "--model" => model_path = Some(args.next().ok_or("--model needs a path")?),
            "--train-players" => {
                experiment.train_players = args
                    .next()
                    .ok_or("--train-players needs a value")?
                    .parse()?
            }
            "--train-repeats" => {
                experiment.train_repeats = args
                    .next()
                    .ok_or("--train-repeats needs a value")?
                    .parse()?
            }
            "--epochs" => {
                experiment.lstm.epochs = args.next().ok_or("--epochs needs a value")?.parse()?
            }
            other => return Err(format!("unknown argument {other}").into()),
        }
    }
    experiment.seed = seed;
    if game {
        let model = match &model_path {
            Some(p) => LstmModel::from_bytes(&std::fs::read(p)?)?,
            None => bundled_hand_model()?,
        };
        let r = game_report(&model, &experiment, &GameParams::default())?;
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    let report = feature_set_report(&experiment, &sets)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
