//! On-CPU cost of inference with the committed model, from the thread's scheduler statistics
//! (`/proc/thread-self/schedstat`: nanoseconds spent running), so that time spent waiting for a
//! core on a busy machine is not counted. The criterion bench (`benches/lstm.rs`) gives the
//! wall-clock figures.
//!
//! `cargo run --release -p farhand-gesture --example cost`

use farhand_gesture::Shape;
use farhand_gesture::features::{FrameConvention, Handedness, feature_vector, frame_features};
use farhand_gesture::lstm::InputKind;
use farhand_gesture::synth::{HandModel, Pose};
use farhand_gesture::train::bundled_hand_model;
use std::hint::black_box;

fn run_ns() -> Result<u64, Box<dyn std::error::Error>> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat")?;
    Ok(s.split_whitespace()
        .next()
        .ok_or("empty schedstat")?
        .parse()?)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let model = bundled_hand_model()?;
    let InputKind::Hand3d { feature_set, .. } = model.meta().input else {
        return Err("not a 3-D model".into());
    };
    let hand = HandModel::reference().joints(&Pose::canonical(Shape::Paper));
    let f = frame_features(&hand, Handedness::Right, FrameConvention::Palm)?;
    let frame = feature_vector(feature_set, &f, None)?;
    let window: Vec<f32> = (0..model.meta().seq_len)
        .flat_map(|_| frame.clone())
        .collect();
    let n = 20_000u64;
    let mut state = model.zero_state();
    let t0 = run_ns()?;
    for _ in 0..n {
        model.step(black_box(&mut state), black_box(&frame))?;
    }
    let t1 = run_ns()?;
    for _ in 0..n {
        black_box(model.predict_proba(black_box(&window))?);
    }
    let t2 = run_ns()?;
    println!(
        "{{\"lstm_step_us\": {:.2}, \"lstm_predict_t4_us\": {:.2}, \"iterations\": {n}}}",
        (t1 - t0) as f64 / n as f64 / 1e3,
        (t2 - t1) as f64 / n as f64 / 1e3
    );
    Ok(())
}
