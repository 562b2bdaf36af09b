//! Cost of one HMM^SS update per frame (nine synthetic teleoperation gesture classes).
use criterion::{Criterion, criterion_group, criterion_main};
use farhand_motion::{GomParams, HmmParams, HmmSsParams, SynthParams, generate};

fn bench(c: &mut Criterion) {
    let train = generate(
        &SynthParams {
            persons: 4,
            reps: 2,
            ..SynthParams::default()
        },
        1,
    )
    .expect("synthetic data");
    let params = HmmSsParams {
        hmm: HmmParams {
            n_states: 5,
            ..HmmParams::default()
        },
        gom: GomParams {
            components: 3,
            mle_evals: 100,
            ..GomParams::default()
        },
        ..HmmSsParams::default()
    };
    let clf = params.fit(&train).expect("fit");
    let x = &train.series[0];
    let frames: Vec<Vec<f64>> = (0..x.nrows())
        .map(|t| x.row(t).iter().copied().collect())
        .collect();
    c.bench_function("hmm_ss_update_per_frame_9_classes_6d", |b| {
        let mut st = clf.stream();
        let mut t = 0;
        b.iter(|| {
            if t == frames.len() {
                st = clf.stream();
                t = 0;
            }
            let d = st.update(&frames[t]).expect("update");
            t += 1;
            d
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
