//! Random interleavings of send / drop / duplicate / reorder / corrupt / advance-time
//! between two sessions, checking the delivery invariants of every policy.

use farhand_protocol::message::{MotionTarget, Pose, SpeechText, TranscriptSource};
use farhand_protocol::session::{Event, FitConfig, Policy, Session, SessionConfig, Time};
use farhand_protocol::{Message, channel};
use proptest::prelude::*;

#[derive(Debug, Clone)]
enum Op {
    SendCommand,
    SendMotion,
    SendState,
    Deliver(usize),
    Drop(usize),
    Duplicate(usize),
    Swap(usize, usize),
    Corrupt(usize, usize),
    Advance(u64),
    Reply,
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        3 => Just(Op::SendCommand),
        3 => Just(Op::SendMotion),
        1 => Just(Op::SendState),
        6 => (0usize..8).prop_map(Op::Deliver),
        2 => (0usize..8).prop_map(Op::Drop),
        1 => (0usize..8).prop_map(Op::Duplicate),
        1 => (0usize..8, 0usize..8).prop_map(|(a, b)| Op::Swap(a, b)),
        1 => (0usize..8, 0usize..4000).prop_map(|(a, b)| Op::Corrupt(a, b)),
        3 => (0u64..300_000).prop_map(Op::Advance),
        3 => Just(Op::Reply),
    ]
}

fn command(i: u32) -> Message {
    Message::SpeechText(SpeechText {
        time_us: u64::from(i),
        text: format!("command {i}"),
        is_final: true,
        source: TranscriptSource::Typed,
        confidence: 1.0,
    })
}

fn motion(i: u32) -> Message {
    let t = f64::from(i) * 0.011;
    Message::MotionTarget(MotionTarget {
        time_us: (t * 1e6) as u64,
        pose: Pose {
            position: [(0.3 + 0.1 * t.cos()) as f32, (0.1 * t.sin()) as f32, 0.2],
            orientation: [0.0, 0.0, 0.0, 1.0],
        },
        gripper: 0.5,
    })
}

struct World {
    a: Session,
    b: Session,
    ab: Vec<Vec<u8>>,
    ba: Vec<Vec<u8>>,
    now: Time,
    commands: u32,
    motions: u32,
    events: Vec<Event>,
}

impl World {
    fn drain(&mut self) {
        while let Some(p) = self.a.poll_transmit(self.now) {
            self.ab.push(p);
        }
        while let Some(p) = self.b.poll_transmit(self.now) {
            self.ba.push(p);
        }
        while self.a.poll_event().is_some() {}
        while let Some(e) = self.b.poll_event() {
            self.events.push(e);
        }
    }

    fn pick(&self, i: usize) -> Option<usize> {
        (!self.ab.is_empty()).then(|| i % self.ab.len())
    }

    fn apply(&mut self, op: &Op) {
        match *op {
            Op::SendCommand => {
                if self
                    .a
                    .send(channel::COMMAND, command(self.commands))
                    .is_ok()
                {
                    self.commands += 1;
                }
            }
            Op::SendMotion => {
                self.a.send(channel::MOTION, motion(self.motions)).unwrap();
                self.motions += 1;
            }
            Op::SendState => self.a.send(channel::STATE, command(self.motions)).unwrap(),
            Op::Deliver(i) => {
                if let Some(k) = self.pick(i) {
                    let p = self.ab.remove(k);
                    self.b.handle_input(self.now, &p);
                }
            }
            Op::Drop(i) => {
                if let Some(k) = self.pick(i) {
                    self.ab.remove(k);
                }
            }
            Op::Duplicate(i) => {
                if let Some(k) = self.pick(i) {
                    let p = self.ab[k].clone();
                    self.ab.push(p);
                }
            }
            Op::Swap(i, j) => {
                if let (Some(x), Some(y)) = (self.pick(i), self.pick(j)) {
                    self.ab.swap(x, y);
                }
            }
            Op::Corrupt(i, bit) => {
                if let Some(k) = self.pick(i) {
                    let p = &mut self.ab[k];
                    let bit = bit % (p.len() * 8);
                    p[bit / 8] ^= 1 << (bit % 8);
                }
            }
            Op::Advance(us) => {
                self.now = self.now.plus(us);
                self.a.handle_timeout(self.now);
                self.b.handle_timeout(self.now);
            }
            Op::Reply => {
                for p in std::mem::take(&mut self.ba) {
                    self.a.handle_input(self.now, &p);
                }
            }
        }
        self.drain();
    }

    /// Delivers everything on a perfect link for a while.
    fn heal(&mut self) {
        for _ in 0..400 {
            self.now = self.now.plus(50_000);
            self.a.handle_timeout(self.now);
            self.b.handle_timeout(self.now);
            self.drain();
            for p in std::mem::take(&mut self.ab) {
                self.b.handle_input(self.now, &p);
            }
            self.drain();
            for p in std::mem::take(&mut self.ba) {
                self.a.handle_input(self.now, &p);
            }
            self.drain();
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn invariants_hold_under_any_interleaving(
        ops in proptest::collection::vec(op(), 1..400),
        variant in 0u8..3,
    ) {
        // The default channels, XOR parity instead of redundancy, or the paper's Rule 1.
        let motion_cfg = match variant {
            0 => FitConfig::recommended(3),
            1 => FitConfig { redundancy: 0, parity: 3, ..FitConfig::recommended(3) },
            _ => FitConfig::rule1(3),
        };
        let cfg = SessionConfig::farhand().with_channel(channel::MOTION, Policy::Fit(motion_cfg));
        let mut w = World {
            a: Session::new(cfg.clone()).unwrap(),
            b: Session::new(cfg).unwrap(),
            ab: Vec::new(),
            ba: Vec::new(),
            now: Time::ZERO,
            commands: 0,
            motions: 0,
            events: Vec::new(),
        };
        for op in &ops {
            w.apply(op);
        }
        w.heal();
        let mut next_cmd = 0u32;
        let mut last_motion: Option<u32> = None;
        let mut last_state: Option<u32> = None;
        for e in &w.events {
            match e {
                Event::Message { channel: channel::COMMAND, seq, message } => {
                    // Exactly once, in order, unaltered.
                    prop_assert_eq!(*seq, next_cmd);
                    prop_assert_eq!(message, &command(next_cmd));
                    next_cmd += 1;
                }
                Event::Message { channel: channel::MOTION, seq, message }
                | Event::Fitted { channel: channel::MOTION, seq, message } => {
                    prop_assert!(last_motion.is_none_or(|l| *seq > l), "motion out of order");
                    last_motion = Some(*seq);
                    prop_assert!(*seq < w.motions);
                    if let (Event::Message { .. }, Message::MotionTarget(m), Message::MotionTarget(t)) =
                        (e, message, motion(*seq))
                    {
                        for k in 0..3 {
                            prop_assert!((m.pose.position[k] - t.pose.position[k]).abs() < 1.2e-4);
                        }
                    }
                }
                Event::Skipped { channel: channel::MOTION, first, count } => {
                    prop_assert!(last_motion.is_none_or(|l| *first > l));
                    last_motion = Some(first + count - 1);
                }
                Event::Message { channel: channel::STATE, seq, .. } => {
                    prop_assert!(last_state.is_none_or(|l| *seq > l), "latest went back");
                    last_state = Some(*seq);
                }
                Event::Corrupt { .. } => {}
                other => prop_assert!(false, "unexpected event {:?}", other),
            }
        }
        // After healing, every command arrived.
        prop_assert_eq!(next_cmd, w.commands);
        prop_assert_eq!(w.a.buffered(channel::COMMAND), 0);
    }
}
