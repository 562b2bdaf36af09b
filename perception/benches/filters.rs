//! Cost per update of the filters: `cargo bench -p farhand-perception --bench filters`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use farhand_perception::{
    FingertipKfParams, OneEuroParams, OrientationInput, PalmSample, ParticleParams, PipelineParams,
    UkfParams,
};
use nalgebra::{UnitQuaternion, Vector3};

const RATE: f64 = 90.0;

fn sample(k: u64) -> (f64, Vector3<f64>, UnitQuaternion<f64>) {
    let t = k as f64 / RATE;
    // a slow circle with small deterministic "noise"
    let n = ((k.wrapping_mul(2_654_435_761) % 1000) as f64 / 1000.0 - 0.5) * 0.0008;
    let p = Vector3::new(
        0.1 * (t * 1.3).cos() + n,
        1.0 + n,
        0.1 * (t * 1.3).sin() - n,
    );
    let q = UnitQuaternion::from_euler_angles(0.3 * (t * 0.7).sin() + n, 0.2, t * 0.5);
    (t, p, q)
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("update");

    let mut ukf = UkfParams::default().check().expect("params");
    let mut k = 0u64;
    g.bench_function("ukf", |b| {
        b.iter(|| {
            k += 1;
            let (t, p, _) = sample(k);
            black_box(ukf.update(t, &p).expect("update"))
        })
    });

    // The bank forms its mixture covariance only when it is read: the cost of a caller that
    // reads it after every update.
    let mut ukf = UkfParams::default().check().expect("params");
    let mut k = 0u64;
    g.bench_function("ukf_and_covariance", |b| {
        b.iter(|| {
            k += 1;
            let (t, p, _) = sample(k);
            black_box(ukf.update(t, &p).expect("update"));
            black_box(ukf.covariance())
        })
    });

    let mut ukf = UkfParams::single_model().check().expect("params");
    let mut k = 0u64;
    g.bench_function("ukf_single_model", |b| {
        b.iter(|| {
            k += 1;
            let (t, p, _) = sample(k);
            black_box(ukf.update(t, &p).expect("update"))
        })
    });

    for n in [100usize, 500] {
        let mut pf = ParticleParams {
            particles: n,
            ..ParticleParams::default()
        }
        .check()
        .expect("params");
        let mut k = 0u64;
        g.bench_function(format!("particle_{n}"), |b| {
            b.iter(|| {
                k += 1;
                let (t, _, q) = sample(k);
                let input = OrientationInput {
                    measured: Some(q),
                    ..OrientationInput::default()
                };
                black_box(pf.update(t, &input).expect("update"))
            })
        });
    }

    let mut kf = FingertipKfParams::default().check().expect("params");
    let mut k = 0u64;
    g.bench_function("fingertip_kf", |b| {
        b.iter(|| {
            k += 1;
            let (t, p, _) = sample(k);
            black_box(kf.update(t, &p).expect("update"))
        })
    });

    let mut oe = OneEuroParams::default().check_vec3().expect("params");
    let mut oq = OneEuroParams::default().check_quat().expect("params");
    let mut k = 0u64;
    g.bench_function("one_euro_pos_quat", |b| {
        b.iter(|| {
            k += 1;
            let (t, p, q) = sample(k);
            black_box((oe.filter(t, &p).expect("p"), oq.filter(t, &q).expect("q")))
        })
    });

    let mut pipe = PipelineParams::default().check().expect("params");
    let mut k = 0u64;
    g.bench_function("pipeline_500", |b| {
        b.iter(|| {
            k += 1;
            let (t, p, q) = sample(k);
            black_box(pipe.push(&PalmSample::new(t, p, q)).expect("push"))
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
