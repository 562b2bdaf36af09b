//! Measures recognition and forecasting on real data and on synthetic gestures.
//!
//! ```text
//! cargo run --release -p farhand-motion --example eval_motion -- ts ../shared/data/ucr-uea/BasicMotions
//! cargo run --release -p farhand-motion --example eval_motion -- mediapipe-history ../shared/data/mediapipe-hand-gestures/point_history.csv
//! cargo run --release -p farhand-motion --example eval_motion -- synth
//! ```
//! Prints JSON. Skips with a message when the data folder is absent. `mediapipe-history` takes
//! an optional split (`blocked`, the default, or the leaky `random`); experiments can override
//! the recogniser with `POST=perframe|joint`, `SS=one|sim|std`, `TOPO=ergodic`, `FEAT=raw|rel`,
//! `NOTURN=1`, `FLOOR=<relative variance floor>`; `SEED` picks the synthetic seed.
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
            let name = dir
                .file_name()
                .and_then(|n| n.to_str())
                .ok_or("bad folder name")?;
            let mut train = parse_ts(&std::fs::read_to_string(
                dir.join(format!("{name}_TRAIN.ts")),
            )?)?;
            let mut test = parse_ts(&std::fs::read_to_string(
                dir.join(format!("{name}_TEST.ts")),
            )?)?;
            train.impute_missing();
            test.impute_missing();
            let mut params = EvalParams::for_ts(train.dim());
            tweak(&mut params);
            let rows = evaluate(&train, &test, &params)?;
            println!("{}", serde_json::to_string(&rows)?);
            deferred(&params, &train, &test)?;
        }
        "mediapipe-history" => {
            let text = std::fs::read_to_string(&path)?;
            let labels_path = Path::new(&path).with_file_name("point_history_labels.csv");
            let names = std::fs::read_to_string(labels_path)
                .map(|t| parse_labels(&t))
                .unwrap_or_default();
            let ds = parse_point_history(&text, &names)?;
            let split = args.get(3).map(String::as_str).unwrap_or("blocked");
            let (train, test) = if split == "random" {
                ds.stratified_split(0.3, 0)?
            } else {
                ds.blocked_split(0.3, 15)?
            };
            let mut params = EvalParams::for_point_history();
            if let Some(n) = args.get(4) {
                params.classifier.hmm.n_states = n.parse()?;
            }
            match args.get(5).map(String::as_str) {
                Some("joint") => params.classifier.posterior = PosteriorScale::Joint,
                Some("perframe") => params.classifier.posterior = PosteriorScale::PerFrame,
                _ => {}
            }
            match args.get(6).map(String::as_str) {
                Some("sim") => params.classifier.ss_distance = SsDistance::Simulation,
                Some("std") => params.classifier.ss_distance = SsDistance::Standardized,
                _ => {}
            }
            match std::env::var("FEAT").as_deref() {
                Ok("raw") => params.classifier.features = Features::Raw,
                Ok("rel") => params.classifier.features = Features::RelativeWithVelocity,
                _ => {}
            }
            if std::env::var("TOPO").as_deref() == Ok("ergodic") {
                params.classifier.hmm.topology = Topology::Ergodic;
            }
            if std::env::var("NOTURN").is_ok() {
                params.classifier.turn = false;
            }
            if let Ok(f) = std::env::var("FLOOR") {
                params.classifier.rel_var_floor = f.parse()?;
            }
            let rows = evaluate(&train, &test, &params)?;
            println!("{split} split: train {} test {}", train.len(), test.len());
            println!("{}", serde_json::to_string(&rows)?);
            deferred(&params, &train, &test)?;
            let fp = ForecastParams {
                horizon: 8,
                origin_stride: 0,
                gom: GomParams {
                    components: 2,
                    ..GomParams::default()
                },
            };
            println!(
                "{}",
                serde_json::to_string(&forecast_eval(&train, &test, &fp)?)?
            );
        }
        "synth" => {
            let seed: u64 = std::env::var("SEED")
                .ok()
                .and_then(|s| s.parse().ok())
                .unwrap_or(1);
            let r = eval_synthetic(seed)?;
            println!("{}", serde_json::to_string(&r.rows)?);
            println!("{}", serde_json::to_string(&r.forecast_from_start)?);
            println!("{}", serde_json::to_string(&r.forecast_rolling)?);
            println!(
                "shock on dim 1 (+80%): peak {:?} settle_frames {:?}",
                r.shock.peak, r.shock.settle_frames
            );
            let train = generate(
                &SynthParams {
                    persons: 8,
                    reps: 3,
                    ..SynthParams::default()
                },
                1,
            )?;
            let test = generate(
                &SynthParams {
                    persons: 4,
                    reps: 3,
                    ..SynthParams::default()
                },
                2,
            )?;
            let mut params = EvalParams::for_synth();
            tweak(&mut params);
            deferred(&params, &train, &test)?;
            let ls_only = ForecastParams {
                gom: GomParams {
                    components: 3,
                    mle_evals: 0,
                    ..GomParams::default()
                },
                ..ForecastParams::default()
            };
            println!(
                "least squares only: {}",
                serde_json::to_string(&forecast_eval(&train, &test, &ls_only)?[0])?
            );
        }
        other => return Err(format!("unknown format {other}").into()),
    }
    Ok(())
}

/// Overrides from the environment for experiments: POST=perframe|joint, SS=one|sim|std.
fn tweak(p: &mut EvalParams) {
    match std::env::var("POST").as_deref() {
        Ok("perframe") => p.classifier.posterior = PosteriorScale::PerFrame,
        Ok("joint") => p.classifier.posterior = PosteriorScale::Joint,
        _ => {}
    }
    match std::env::var("SS").as_deref() {
        Ok("one") => p.classifier.ss_distance = SsDistance::OneStep,
        Ok("sim") => p.classifier.ss_distance = SsDistance::Simulation,
        Ok("std") => p.classifier.ss_distance = SsDistance::Standardized,
        _ => {}
    }
}

/// How often the hybrid rule deferred to the state-space scores, and what that changed.
fn deferred(
    params: &EvalParams,
    train: &Dataset,
    test: &Dataset,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let clf = params.classifier.fit(train)?;
    let (mut n, mut fixed, mut broke) = (0, 0, 0);
    let mut ll_gain = 0.0;
    for (x, &l) in test.series.iter().zip(&test.labels) {
        let s = clf.score(x)?;
        if !s.confident {
            n += 1;
            fixed += usize::from(s.hybrid_class == l && s.hmm_class != l);
            broke += usize::from(s.hybrid_class != l && s.hmm_class == l);
        }
    }
    for g in clf.goms() {
        ll_gain += g.mle_log_likelihood - g.ls_log_likelihood;
    }
    println!(
        "HMM posterior below threshold on {n}/{} test sequences; SS fixed {fixed}, broke {broke}; GOM MLE log-lik gain over LS start: {ll_gain:.1}",
        test.len()
    );
    Ok(())
}
