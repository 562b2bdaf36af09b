//! Trains the committed models: the same call `farhand train gesture --seed S` makes.
//!
//! `cargo run --release -p farhand-gesture --example train_gesture -- --seed 0 \
//!    [--keypoint ../shared/data/mediapipe-hand-gestures/keypoint.csv] [--out gesture/models]`
//!
//! Writes the model files and `train-report.json` into the output folder.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut seed = 0u64;
    let mut keypoint: Option<PathBuf> = None;
    let mut out = PathBuf::from("gesture/models");
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--seed" => seed = args.next().ok_or("--seed needs a value")?.parse()?,
            "--keypoint" => keypoint = Some(args.next().ok_or("--keypoint needs a path")?.into()),
            "--out" => out = args.next().ok_or("--out needs a path")?.into(),
            other => return Err(format!("unknown argument {other}").into()),
        }
    }
    let csv = match &keypoint {
        Some(p) if p.exists() => Some(std::fs::read_to_string(p)?),
        Some(p) => {
            eprintln!("{} is absent: training the 3-D model only", p.display());
            None
        }
        None => None,
    };
    let output = farhand_gesture::train::train_gesture(seed, csv.as_deref())?;
    std::fs::create_dir_all(&out)?;
    for f in &output.files {
        std::fs::write(out.join(&f.name), &f.bytes)?;
        println!(
            "wrote {} ({} bytes)",
            out.join(&f.name).display(),
            f.bytes.len()
        );
    }
    let report = serde_json::to_string_pretty(&output.report)?;
    std::fs::write(out.join("train-report.json"), &report)?;
    println!("{report}");
    Ok(())
}
