//! Measures recognition and forecasting on real data and on synthetic gestures.
//!
//! ```text
//! cargo run --release -p farhand-motion --example eval -- ts ../shared/data/ucr-uea/BasicMotions
//! cargo run --release -p farhand-motion --example eval -- mediapipe-history ../shared/data/mediapipe-hand-gestures/point_history.csv
//! cargo run --release -p farhand-motion --example eval -- synth
//! ```
//! Prints JSON. Skips with a message when the data folder is absent.
use std::path::Path;

use farhand_motion::*;

fn main() -> std::result::Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let format = args.get(1).map(String::as_str).unwrap_or("synth");
    let path = args.get(2).cloned().unwrap_or_default();
    if format != "synth" && !Path::new(&path).exists() {
        println!("data not found at '{path}': skipped");
        return Ok(());
    }
    match format {
        "ts" => {
            let dir = Path::new(&path);
            let name = dir.file_name().and_then(|n| n.to_str()).ok_or("bad folder name")?;
            let mut train = parse_ts(&std::fs::read_to_string(dir.join(format!("{name}_TRAIN.ts")))?)?;
            let mut test = parse_ts(&std::fs::read_to_string(dir.join(format!("{name}_TEST.ts")))?)?;
            train.impute_missing();
            test.impute_missing();
            let params = EvalParams::for_ts(train.dim());
            let rows = evaluate(&train, &test, &params)?;
            println!("{}", serde_json::to_string(&rows)?);
        }
        "mediapipe-history" => {
            let text = std::fs::read_to_string(&path)?;
            let labels_path = Path::new(&path).with_file_name("point_history_labels.csv");
            let names = std::fs::read_to_string(labels_path).map(|t| parse_labels(&t)).unwrap_or_default();
            let ds = parse_point_history(&text, &names)?;
            let (train, test) = ds.stratified_split(0.3, 0)?;
            let rows = evaluate(&train, &test, &EvalParams::for_point_history())?;
            println!("{}", serde_json::to_string(&rows)?);
            let fp = ForecastParams { horizon: 8, origin_stride: 0, gom: GomParams { components: 2, ..GomParams::default() } };
            println!("{}", serde_json::to_string(&forecast_eval(&train, &test, &fp)?)?);
        }
        "synth" => {
            let train = generate(&SynthParams { persons: 8, reps: 3, ..SynthParams::default() }, 1)?;
            let test = generate(&SynthParams { persons: 4, reps: 3, ..SynthParams::default() }, 2)?;
            let rows = evaluate(&train, &test, &EvalParams::for_synth())?;
            println!("{}", serde_json::to_string(&rows)?);
            let fr = forecast_eval(&train, &test, &ForecastParams::default())?;
            println!("{}", serde_json::to_string(&fr)?);
        }
        other => return Err(format!("unknown format {other}").into()),
    }
    Ok(())
}
