//! Writes a hand recording (JSON lines of `HandFrame`s with joints, the client's replay
//! format) of rock-paper-scissors throws by held-out synthetic players, 20 frames a second:
//! per throw a fist held for the game's countdown plus 0.3 s (the fist arms a round within a
//! few frames, so the throw comes just after the "shoot" beat), the throw, its final shape
//! held; each throw after a `# throw N` line, 1.5 s apart.
//!
//! `cargo run -p farhand-server --example throws -- [SEED] [THROWS] > throws.jsonl`
//! (the browser tests' `tests/browser/fixtures/throws.jsonl` was made with `7 3`).

use farhand_gesture::Shape;
use farhand_gesture::synth::{Speed, SynthParams};
use farhand_protocol::message::{Hand, HandFrame, Pose};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let seed: u64 = args.first().map_or(Ok(7), |s| s.parse())?;
    let throws: usize = args.get(1).map_or(Ok(3), |s| s.parse())?;
    let trials = SynthParams {
        seed,
        first_player: 900,
        players: 1,
        repeats: 1,
        targets: vec![Shape::Paper, Shape::Scissors, Shape::Rock],
        // Ready (3 frames) + countdown (1.5 s) + 0.3 s at 20 Hz.
        pre_frames: 36,
        post_frames: 12,
        left_fraction: 0.0,
        relaxed_start: 0.0,
        ..SynthParams::default()
    }
    .generate()?;
    let round = |v: f32| (v * 1e4).round() / 1e4;
    let mut t = 0.0f64;
    for (n, trial) in trials
        .iter()
        .filter(|t| t.speed == Speed::Medium)
        .take(throws)
        .enumerate()
    {
        println!("# throw {} ({})", n + 1, trial.target.name());
        for joints in &trial.frames {
            let joints = joints.map(|p| p.map(round));
            let f = HandFrame {
                hand: Hand::Right,
                time_us: (t * 1e6) as u64,
                confidence: 1.0,
                palm: Pose {
                    position: joints[0],
                    orientation: [0.0, 0.0, 0.0, 1.0],
                },
                joints: Some(Box::new(joints)),
            };
            println!("{}", serde_json::to_string(&f)?);
            t += 0.05;
        }
        t += 1.5;
    }
    Ok(())
}
