//! Cost of one HMM^SS update per frame (nine synthetic teleoperation gesture classes, default
//! synthetic configuration: 8-state ergodic HMMs over 18 features, 6 GOM equations per class),
//! against the HMM forward steps alone measured in the same run.
use criterion::{Criterion, criterion_group, criterion_main};
use farhand_motion::{EvalParams, SynthParams, generate};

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
    let clf = EvalParams::for_synth().classifier.fit(&train).expect("fit");
    let x = &train.series[0];
    let frames: Vec<Vec<f64>> = (0..x.nrows())
        .map(|t| x.row(t).iter().copied().collect())
        .collect();
    c.bench_function("hmm_ss_update_per_frame", |b| {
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
    // Baseline: the nine HMM forward steps on precomputed 18-value feature frames.
    let dim = clf.hmms()[0].dim();
    let feat: Vec<Vec<f64>> = frames
        .iter()
        .map(|f| f.iter().copied().cycle().take(dim).collect())
        .collect();
    c.bench_function("hmm_forward_only_per_frame", |b| {
        let mut st: Vec<_> = clf.hmms().iter().map(|h| h.online()).collect();
        let mut t = 0;
        b.iter(|| {
            if t == feat.len() {
                st = clf.hmms().iter().map(|h| h.online()).collect();
                t = 0;
            }
            let mut s = 0.0;
            for (h, o) in clf.hmms().iter().zip(st.iter_mut()) {
                s += o.update(h, &feat[t]).expect("forward");
            }
            t += 1;
            s
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
