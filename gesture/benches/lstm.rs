//! Inference cost of the committed hand-shape model: one LSTM step, one prediction (T = 4
//! frames + softmax head), and one streamed WebXR frame (features + prediction).

use criterion::{Criterion, criterion_group, criterion_main};
use farhand_gesture::Shape;
use farhand_gesture::features::{FrameConvention, Handedness, feature_vector, frame_features};
use farhand_gesture::stream::HandStream;
use farhand_gesture::synth::{HandModel, Pose};
use farhand_gesture::train::bundled_hand_model;
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let model = bundled_hand_model().expect("committed model loads");
    let dim = model.meta().dim;
    let hand = HandModel::reference().joints(&Pose::canonical(Shape::Paper));
    let f = frame_features(&hand, Handedness::Right, FrameConvention::Palm).expect("features");
    let set = match model.meta().input {
        farhand_gesture::lstm::InputKind::Hand3d { feature_set, .. } => feature_set,
        farhand_gesture::lstm::InputKind::Keypoint2d => unreachable!("3-D model"),
    };
    let frame = feature_vector(set, &f, None).expect("vector");
    assert_eq!(frame.len(), dim);
    let window: Vec<f32> = (0..model.meta().seq_len)
        .flat_map(|_| frame.clone())
        .collect();

    c.bench_function("lstm_step_h100", |b| {
        let mut state = model.zero_state();
        b.iter(|| {
            model
                .step(black_box(&mut state), black_box(&frame))
                .expect("step")
        })
    });
    c.bench_function("lstm_predict_t4", |b| {
        b.iter(|| model.predict_proba(black_box(&window)).expect("predict"))
    });
    c.bench_function("stream_push_frame", |b| {
        let mut stream = HandStream::new(Handedness::Right);
        let mut t = 0.0;
        b.iter(|| {
            t += 0.05;
            stream
                .push(&model, black_box(t), black_box(&hand))
                .expect("push")
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
