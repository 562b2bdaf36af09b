//! Where the 3-D model goes wrong on held-out synthetic players: trains the model of
//! `farhand train gesture --seed S` (or takes the committed one with `--bundled`, or a model file
//! with `--model PATH`) and prints
//! [`farhand_gesture::report::error_report`] as JSON: completion confusion, errors by start and
//! target shape and by speed, predictions by stage, and every window of each missed throw.
//!
//! `cargo run --release -p farhand-gesture --example errors -- [--seed 0] [--bundled | --model PATH]
//!    [--players N] [--first-player N] [--repeats N]`
//!
//! Without `--first-player` the held-out players of the training experiment are scored; another
//! first player (e.g. 1000) scores a further population no model was trained or tested on.

use farhand_gesture::features::FeatureSet;
use farhand_gesture::lstm::LstmModel;
use farhand_gesture::report::{SynthExperiment, error_report};
use farhand_gesture::synth::SynthParams;
use farhand_gesture::train::bundled_hand_model;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut seed = 0u64;
    let mut bundled = false;
    let mut model_path: Option<String> = None;
    let mut players = None;
    let mut first = None;
    let mut repeats = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or(format!("{a} needs a value"));
        match a.as_str() {
            "--seed" => seed = value()?.parse()?,
            "--bundled" => bundled = true,
            "--model" => model_path = Some(value()?),
            "--players" => players = Some(value()?.parse()?),
            "--first-player" => first = Some(value()?.parse()?),
            "--repeats" => repeats = Some(value()?.parse()?),
            other => return Err(format!("unknown argument {other}").into()),
        }
    }
    let exp = SynthExperiment {
        seed,
        ..SynthExperiment::default()
    };
    let model = match (&model_path, bundled) {
        (Some(p), _) => LstmModel::from_bytes(&std::fs::read(p)?)?,
        (None, true) => bundled_hand_model()?,
        (None, false) => exp.train(FeatureSet::COORD_LENGTH_ANGLE)?.0,
    };
    let trials = SynthParams {
        seed,
        first_player: first.unwrap_or(exp.train_players),
        players: players.unwrap_or(exp.test_players),
        repeats: repeats.unwrap_or(exp.test_repeats),
        ..SynthParams::default()
    }
    .generate()?;
    let report = error_report(&model, &trials)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
