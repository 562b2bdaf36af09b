//! Latency of one utterance through the whole parser (normalise, slots, TF-IDF, MaxEnt, rules).

use criterion::{Criterion, criterion_group, criterion_main};
use farhand_intent::IntentParser;

const UTTERANCES: &[&str] = &[
    "uh could you move it like ten centimetres left",
    "rotate the wrist forty five degrees anticlockwise please",
    "stop",
    "what's the weather like today",
    "move 5 cm in this direction",
    "open the gripper halfway",
    "okay so close the gripper and then go home and then calibrate it",
];

fn bench(c: &mut Criterion) {
    let p = IntentParser::default();
    for u in UTTERANCES {
        c.bench_function(&format!("parse {u:?}"), |b| {
            b.iter(|| p.parse(std::hint::black_box(u), Some([1.0, 0.0, 0.0])))
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
