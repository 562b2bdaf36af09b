//! Scenario tests: two sessions, a simulated link between them, virtual time.

use farhand_protocol::message::{MotionTarget, Pose, SpeechText, TranscriptSource};
use farhand_protocol::netsim::{Link, LinkParams};
use farhand_protocol::pair::Pair;
use farhand_protocol::session::{
    Event, FitConfig, LongGap, Policy, ReliableConfig, SendError, Session, SessionConfig, Time,
};
use farhand_protocol::{Message, channel};

fn speech(i: u64) -> Message {
    Message::SpeechText(SpeechText {
        time_us: i,
        text: format!("move {i} mm left"),
        is_final: true,
        source: TranscriptSource::Typed,
        confidence: 1.0,
    })
}

fn target(i: u32) -> Message {
    let t = f64::from(i) / 90.0;
    Message::MotionTarget(MotionTarget {
        time_us: (t * 1e6) as u64,
        pose: Pose {
            position: [(0.1 * t.cos()) as f32, (0.1 * t.sin()) as f32, 0.2],
            orientation: [0.0, 0.0, (t * 0.3).sin() as f32, (t * 0.3).cos() as f32],
        },
        gripper: 0.5,
    })
}

fn pair(cfg: SessionConfig, ab: LinkParams, ba: LinkParams, seed: u64) -> Pair {
    Pair::new(
        Session::new(cfg.clone()).unwrap(),
        Session::new(cfg).unwrap(),
        Link::new(ab, seed).unwrap(),
        Link::new(ba, seed ^ 0xABCD).unwrap(),
    )
}

fn bad_link() -> LinkParams {
    LinkParams {
        loss: 0.2,
        burst: 2.0,
        duplicate: 0.05,
        reorder: 0.1,
        delay_ms: 20.0,
        jitter_ms: 10.0,
        ..LinkParams::default()
    }
}

fn received(events: &[(Time, Event)], ch: u8) -> Vec<(u32, Message)> {
    events
        .iter()
        .filter_map(|(_, e)| match e {
            Event::Message {
                channel,
                seq,
                message,
            } if *channel == ch => Some((*seq, message.clone())),
            _ => None,
        })
        .collect()
}

#[test]
fn reliable_delivers_every_instruction_exactly_once_in_order_over_a_bad_link() {
    let mut p = pair(SessionConfig::farhand(), bad_link(), bad_link(), 42);
    let n = 3_000u64;
    let mut sent = 0u64;
    let mut t = Time::ZERO;
    while sent < n {
        t = t.plus(2_000);
        p.drive_until(t);
        while sent < n {
            match p.a.send(channel::COMMAND, speech(sent)) {
                Ok(()) => sent += 1,
                Err(SendError::Backpressure { .. }) => break,
                Err(e) => panic!("{e}"),
            }
        }
    }
    p.drive_until(t.plus(60_000_000));
    let got = received(&p.b_events, channel::COMMAND);
    assert_eq!(got.len() as u64, n);
    for (i, (seq, m)) in got.iter().enumerate() {
        assert_eq!(*seq as usize, i);
        assert_eq!(*m, speech(i as u64));
    }
    let s = p.a.stats();
    assert!(s.retransmissions > 0);
    assert!(
        s.srtt_us > 20_000 && s.srtt_us < 400_000,
        "srtt {}",
        s.srtt_us
    );
    assert_eq!(p.a.buffered(channel::COMMAND), 0);
}

#[test]
fn a_full_reliable_buffer_pushes_back_and_drains_after_acks() {
    let cfg = SessionConfig::farhand().with_channel(
        channel::COMMAND,
        Policy::Reliable(ReliableConfig {
            max_buffered: 4,
            window: 2,
        }),
    );
    let mut p = pair(cfg, LinkParams::default(), LinkParams::default(), 1);
    for i in 0..4 {
        p.a.send(channel::COMMAND, speech(i)).unwrap();
    }
    assert!(matches!(
        p.a.send(channel::COMMAND, speech(4)),
        Err(SendError::Backpressure {
            channel: 1,
            buffered: 4
        })
    ));
    p.drive(Time::from_ms(10_000));
    assert!(
        p.now < Time::from_ms(100),
        "idle after the acks: {:?}",
        p.now
    );
    p.a.send(channel::COMMAND, speech(4)).unwrap();
    p.drive(Time::from_ms(10_000));
    assert_eq!(received(&p.b_events, channel::COMMAND).len(), 5);
    assert_eq!(p.next_event(), None);
}

#[test]
fn latest_wins_and_never_goes_back() {
    let link = LinkParams {
        reorder: 0.3,
        jitter_ms: 30.0,
        delay_ms: 5.0,
        duplicate: 0.2,
        ..LinkParams::default()
    };
    let mut p = pair(SessionConfig::farhand(), link.clone(), link, 3);
    for i in 0..500u64 {
        p.drive_until(Time::from_ms(i * 10));
        p.a.send(channel::STATE, speech(i)).unwrap();
    }
    p.drive_until(Time::from_ms(10_000));
    let got = received(&p.b_events, channel::STATE);
    assert!(got.windows(2).all(|w| w[0].0 < w[1].0));
    assert_eq!(got.last().unwrap().1, speech(499));
    assert!(p.b.stats().stale > 0);
}

fn fit_cfg(f: FitConfig) -> SessionConfig {
    SessionConfig::farhand().with_channel(channel::MOTION, Policy::Fit(f))
}

/// Sends samples 0..n at 90 Hz, dropping the frames whose sample index is in `drop`.
fn run_fit(cfg: SessionConfig, n: u32, drop: &[u32], delay_ms: f64) -> Pair {
    let link = LinkParams {
        delay_ms,
        ..LinkParams::default()
    };
    let mut p = pair(cfg, link.clone(), link, 9);
    let mut t = Time::ZERO;
    for i in 0..n {
        t = Time((u64::from(i) * 1_000_000) / 90);
        p.drive_until(t);
        p.a.send(channel::MOTION, target(i)).unwrap();
        while let Some(b) = p.a.poll_transmit(t) {
            let seq = u32::from_le_bytes(b[6..10].try_into().unwrap());
            if b[4] == channel::MOTION && drop.contains(&seq) && b[3] != 0x04 {
                continue;
            }
            p.ab.send(t, b);
        }
    }
    p.drive_until(t.plus(5_000_000));
    p
}

#[test]
fn a_short_gap_is_fitted_from_both_sides() {
    let p = run_fit(fit_cfg(FitConfig::rule1(3)), 40, &[10, 11, 12], 10.0);
    let mut seqs = Vec::new();
    for (_, e) in &p.b_events {
        match e {
            Event::Message {
                channel: 2, seq, ..
            } => seqs.push((*seq, false)),
            Event::Fitted {
                channel: 2,
                seq,
                message,
            } => {
                seqs.push((*seq, true));
                let (Message::MotionTarget(f), Message::MotionTarget(t)) = (message, target(*seq))
                else {
                    panic!()
                };
                let err: f32 = (0..3)
                    .map(|a| (f.pose.position[a] - t.pose.position[a]).powi(2))
                    .sum();
                assert!(err.sqrt() < 2e-4, "fitted {seq} off by {} m", err.sqrt());
            }
            _ => {}
        }
    }
    assert_eq!(
        seqs.iter().map(|s| s.0).collect::<Vec<_>>(),
        (0..40).collect::<Vec<_>>()
    );
    assert_eq!(seqs.iter().filter(|s| s.1).count(), 3);
    assert_eq!(p.b.stats().nacks_sent, 0);
}

#[test]
fn a_long_gap_is_nacked_and_held_until_retransmitted() {
    let p = run_fit(
        fit_cfg(FitConfig::rule1(3)),
        60,
        &[20, 21, 22, 23, 24, 25],
        10.0,
    );
    let got = received(&p.b_events, channel::MOTION);
    assert_eq!(got.len(), 60, "all delivered as received, none fitted");
    assert!(got.iter().enumerate().all(|(i, (s, _))| *s as usize == i));
    assert!(p.b.stats().nacks_sent >= 1);
    assert!(p.a.stats().retransmissions >= 1);
    assert_eq!(p.b.stats().fitted, 0);
}

#[test]
fn with_a_deadline_a_long_gap_is_fitted_when_no_resend_comes() {
    let mut f = FitConfig::rule1(3);
    f.long_gap = LongGap::Deadline { after_us: 50_000 };
    // 2 s one-way: resends come far too late for the 50 ms deadline.
    let p = run_fit(fit_cfg(f), 80, &[20, 21, 22, 23, 24, 25], 2_000.0);
    let b = p.b.stats();
    assert_eq!(b.fitted, 6);
    assert_eq!(b.delivered, 74);
    let order: Vec<u32> = p
        .b_events
        .iter()
        .filter_map(|(_, e)| match e {
            Event::Message {
                channel: 2, seq, ..
            }
            | Event::Fitted {
                channel: 2, seq, ..
            } => Some(*seq),
            _ => None,
        })
        .collect();
    assert_eq!(order, (0..80).collect::<Vec<_>>());
}

#[test]
fn with_a_deadline_no_sample_is_held_longer_than_it_after_gaps_close_together() {
    // 40 samples at 90 Hz, 20 ms each way; samples 10-14 and 16-20 are lost with every
    // resend. Sample 15 waits behind the first gap and 21 on behind the second, which was
    // found (and NACKed) while the first was open: the second's deadline once started when
    // the first was fitted, and 21 was held 133 ms against the 100 ms deadline.
    let fit = FitConfig {
        long_gap: LongGap::Deadline { after_us: 100_000 },
        batch: 1,
        redundancy: 0,
        max_batch_delay_us: 0,
        ..FitConfig::recommended(3)
    };
    let cfg = SessionConfig {
        channels: [(2u8, Policy::Fit(fit)), (5u8, Policy::Latest)].into(),
        ..SessionConfig::default()
    };
    let mut a = Session::new(cfg.clone()).unwrap();
    let mut b = Session::new(cfg).unwrap();
    let lost = |q: u32| (10..15).contains(&q) || (16..21).contains(&q);
    let mut delivered: Vec<(u64, u32)> = Vec::new();
    let mut arrived = std::collections::BTreeMap::new();
    // (arrives at, datagram) each way
    let mut to_b: Vec<(u64, Vec<u8>)> = Vec::new();
    let mut to_a: Vec<(u64, Vec<u8>)> = Vec::new();
    let mut k = 0u32;
    for t in (0..2_000_000u64).step_by(1000) {
        let now = Time::from_us(t);
        if k < 40 && t >= 300_000 + u64::from(k) * 11_111 {
            a.send(2, target(k)).unwrap();
            k += 1;
        }
        a.handle_timeout(now);
        b.handle_timeout(now);
        // b sends on a channel of its own so that a has an RTT estimate, and acks ride on it
        if t % 10_000 == 0 {
            b.send(5, speech(t)).unwrap();
        }
        for (at, x) in std::mem::take(&mut to_b) {
            if at <= t {
                b.handle_input(now, &x);
            } else {
                to_b.push((at, x));
            }
        }
        while let Some(x) = a.poll_transmit(now) {
            let (_, samples) = farhand_protocol::session::decode_datagram(&x).unwrap();
            if samples.iter().any(|(q, _)| lost(*q)) {
                continue;
            }
            for (q, _) in &samples {
                arrived.entry(*q).or_insert(t + 20_000);
            }
            to_b.push((t + 20_000, x));
        }
        while let Some(x) = b.poll_transmit(now) {
            to_a.push((t + 20_000, x));
        }
        for (at, x) in std::mem::take(&mut to_a) {
            if at <= t {
                a.handle_input(now, &x);
            } else {
                to_a.push((at, x));
            }
        }
        while let Some(e) = b.poll_event() {
            if let Event::Message {
                channel: 2, seq, ..
            } = e
            {
                delivered.push((t, seq));
            }
        }
    }
    assert_eq!(
        delivered.len(),
        30,
        "every sample that arrived is delivered"
    );
    let (held, seq) = delivered
        .iter()
        .map(|(t, q)| (t - arrived[q], *q))
        .max()
        .unwrap();
    assert!(held <= 101_000, "sample {seq} held {held} us");
}

#[test]
fn redundancy_recovers_a_lost_bundle_without_fitting() {
    let p = run_fit(fit_cfg(FitConfig::recommended(3)), 90, &[29, 32], 10.0);
    let b = p.b.stats();
    assert_eq!(b.fitted, 0);
    assert_eq!(b.skipped, 0);
    let got = received(&p.b_events, channel::MOTION);
    assert_eq!(got.len(), 90);
    for (s, m) in got {
        let (Message::MotionTarget(a), Message::MotionTarget(t)) = (m, target(s)) else {
            panic!()
        };
        for k in 0..3 {
            assert!((a.pose.position[k] - t.pose.position[k]).abs() < 1e-4);
        }
    }
}

#[test]
fn a_blackout_resumes_from_fresh_data() {
    let mut f = FitConfig::recommended(3);
    f.max_gap = 30;
    let drop: Vec<u32> = (100..400).collect();
    let p = run_fit(fit_cfg(f), 500, &drop, 10.0);
    let b = p.b.stats();
    // Samples 100..=395 were carried only by dropped frames: skipped, not replayed.
    assert!(b.skipped >= 290, "{b:?}");
    assert_eq!(b.nacks_sent, 0);
    let last = received(&p.b_events, channel::MOTION).last().unwrap().0;
    assert_eq!(last, 499);
}

#[test]
fn corrupt_frames_are_counted_never_delivered_and_nacked() {
    let link = LinkParams {
        corrupt: 0.1,
        delay_ms: 5.0,
        ..LinkParams::default()
    };
    let mut p = pair(SessionConfig::farhand(), link.clone(), link, 11);
    for i in 0..1000u64 {
        p.drive_until(Time::from_ms(i * 3));
        p.a.send(channel::COMMAND, speech(i)).unwrap();
    }
    p.drive_until(Time::from_ms(30_000));
    let got = received(&p.b_events, channel::COMMAND);
    assert_eq!(got.len(), 1000);
    assert!(got.iter().all(|(s, m)| *m == speech(u64::from(*s))));
    let b = p.b.stats();
    assert!(b.corrupt > 50, "{b:?}");
    assert!(b.nacks_sent > 0);
    let corrupt_events = p
        .b_events
        .iter()
        .filter(|(_, e)| matches!(e, Event::Corrupt { .. }))
        .count();
    assert_eq!(corrupt_events as u64, b.corrupt + b.invalid);
}

#[test]
fn garbage_never_panics() {
    let mut s = Session::new(SessionConfig::farhand()).unwrap();
    let mut x = 1u64;
    for n in 0..2000usize {
        x = x
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let mut v: Vec<u8> = (0..(n % 80)).map(|i| (x >> (i % 56)) as u8).collect();
        if v.len() > 2 {
            v[0] = 0x46;
            v[1] = 0x48;
        }
        s.handle_input(Time(n as u64), &v);
    }
    while s.poll_transmit(Time(5000)).is_some() {}
    assert_eq!(s.stats().corrupt + s.stats().invalid, 2000);
    // Valid frames with extreme sequence numbers on every channel.
    for ch in 0..=6u8 {
        for seq in [u32::MAX, u32::MAX - 1, u32::MAX - 40, 0, 1 << 31] {
            let mut f = farhand_protocol::Frame::new(ch, seq, target(seq % 1000));
            f.ack = Some(farhand_protocol::AckFields {
                channel: ch,
                cumulative: seq,
                bits: u32::MAX,
            });
            s.handle_input(Time(6000), &f.to_bytes());
            while s.poll_transmit(Time(6000)).is_some() {}
            while s.poll_event().is_some() {}
        }
    }
    s.handle_timeout(Time(60_000_000));
    while s.poll_transmit(Time(60_000_000)).is_some() {}
}

#[test]
fn hand_frames_are_fitted_with_their_joints_by_the_ar2_predictor() {
    use farhand_protocol::fit::{Ar2, FitMethod};
    use farhand_protocol::message::{HAND_JOINTS, Hand, HandFrame};
    let mut f = FitConfig::rule1(3);
    f.method = FitMethod::Ar2(Ar2::constant_velocity(1.0 / 90.0));
    let cfg = SessionConfig::farhand().with_channel(channel::HAND, Policy::Fit(f));
    let mut p = pair(cfg, LinkParams::default(), LinkParams::default(), 2);
    let hand = |i: u32| {
        let x = 0.001 * f32::from(i as u16);
        Message::HandFrame(HandFrame {
            hand: Hand::Right,
            time_us: u64::from(i) * 11_111,
            confidence: 1.0,
            palm: Pose {
                position: [x, 0.0, 0.3],
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
            joints: Some(Box::new([[x + 0.01, 0.02, 0.3]; HAND_JOINTS])),
        })
    };
    for i in 0..20u32 {
        let t = Time(u64::from(i) * 11_111);
        p.drive_until(t);
        p.a.send(channel::HAND, hand(i)).unwrap();
        while let Some(b) = p.a.poll_transmit(t) {
            let seq = u32::from_le_bytes(b[6..10].try_into().unwrap());
            if !(b[4] == channel::HAND && (8..10).contains(&seq)) {
                p.ab.send(t, b);
            }
        }
    }
    p.drive_until(Time::from_ms(1_000));
    let fitted: Vec<(u32, Message)> = p
        .b_events
        .iter()
        .filter_map(|(_, e)| match e {
            Event::Fitted {
                channel: 3,
                seq,
                message,
            } => Some((*seq, message.clone())),
            _ => None,
        })
        .collect();
    assert_eq!(fitted.iter().map(|f| f.0).collect::<Vec<_>>(), [8, 9]);
    for (seq, m) in fitted {
        let Message::HandFrame(h) = m else {
            panic!("not a hand frame")
        };
        let x = 0.001 * seq as f32;
        assert!(
            (h.palm.position[0] - x).abs() < 2e-4,
            "{} vs {x}",
            h.palm.position[0]
        );
        let j = h.joints.expect("joints carried along");
        assert!((j[0][0] - (x + 0.01)).abs() < 3e-4);
        assert_eq!(h.hand, Hand::Right);
    }
    let ls = p.b.link_stats(0.0);
    assert_eq!(ls.fitted, 2);
    assert!(ls.loss > 0.05 && ls.loss < 0.15);
    assert!(p.b.last_input().is_some());
}

#[test]
fn a_stalled_reliable_channel_never_delays_motion() {
    let link = LinkParams {
        delay_ms: 20.0,
        ..LinkParams::default()
    };
    let mut p = pair(SessionConfig::farhand(), link.clone(), link, 4);
    let mut arrival = std::collections::BTreeMap::new();
    for i in 0..270u32 {
        let t = Time((u64::from(i) * 1_000_000) / 90);
        p.drive_until(t);
        p.a.send(channel::MOTION, target(i)).unwrap();
        if i % 10 == 0 {
            p.a.send(channel::COMMAND, speech(u64::from(i))).unwrap();
        }
        while let Some(b) = p.a.poll_transmit(t) {
            // Every command frame of the first two seconds is lost.
            if b[4] == channel::COMMAND && b[3] != 0x00 && t < Time::from_ms(2_000) {
                continue;
            }
            if b[4] == channel::MOTION {
                arrival.insert(u32::from_le_bytes(b[6..10].try_into().unwrap()), t);
            }
            p.ab.send(t, b);
        }
    }
    p.drive_until(Time::from_ms(8_000));
    // Motion: every sample delivered, none later than batching + link delay.
    let mut n = 0;
    for (t, e) in &p.b_events {
        if let Event::Message {
            channel: channel::MOTION,
            seq,
            ..
        } = e
        {
            n += 1;
            let sent = arrival.range(*seq..).next().map(|(_, t)| *t).unwrap();
            assert!(
                t.since(sent) <= 21_000,
                "sample {seq} delayed {} us",
                t.since(sent)
            );
        }
    }
    assert_eq!(n, 270);
    // Commands: all delivered in order once the channel recovers.
    let got = received(&p.b_events, channel::COMMAND);
    assert_eq!(got.len(), 27);
    assert!(p.a.stats().retransmissions > 0);
}

#[test]
fn xor_parity_rebuilds_one_lost_frame_per_group() {
    let mut f = FitConfig::recommended(3);
    f.redundancy = 0;
    f.parity = 4;
    // Frames end at samples 2, 5, 8, ...: drop one frame in the first group (rebuilt from
    // parity, no NACK) and two in the third (parity cannot help: the 6-sample gap is
    // NACKed and resent within the 100 ms deadline on this 10 ms link).
    let p = run_fit(fit_cfg(f), 60, &[5, 26, 29], 10.0);
    let a = p.a.stats();
    let b = p.b.stats();
    assert_eq!(b.fec_recovered, 1, "{b:?}");
    assert_eq!(b.fitted, 0, "{b:?}");
    assert_eq!(b.delivered, 60);
    assert_eq!(b.nacks_sent, 1);
    assert!(a.retransmissions >= 1);
    let order: Vec<u32> = p
        .b_events
        .iter()
        .filter_map(|(_, e)| match e {
            Event::Message {
                channel: 2, seq, ..
            }
            | Event::Fitted {
                channel: 2, seq, ..
            } => Some(*seq),
            _ => None,
        })
        .collect();
    assert_eq!(order, (0..60).collect::<Vec<_>>());
}

/// The live configuration: two lost frames in a row cost nothing (each frame repeats the
/// previous three targets), and raising the batching mid-stream changes only the sender.
#[test]
fn live_config_recovers_short_losses_from_redundancy_and_rebatches_mid_stream() {
    let mut p = pair(
        SessionConfig::live(),
        LinkParams::default(),
        LinkParams::default(),
        5,
    );
    let mut t = Time::ZERO;
    let mut frames = 0;
    for i in 0..180u32 {
        t = Time((u64::from(i) * 1_000_000) / 90);
        p.drive_until(t);
        if i == 90 {
            p.a.set_batching(channel::MOTION, 9, 120_000, 9).unwrap();
        }
        p.a.send(channel::MOTION, target(i)).unwrap();
        while let Some(b) = p.a.poll_transmit(t) {
            frames += 1;
            // Lose frames 20 and 21 of the stream (the first half sends one per target).
            if b[4] == channel::MOTION && (frames == 21 || frames == 22) {
                continue;
            }
            p.ab.send(t, b);
        }
    }
    p.drive_until(t.plus(2_000_000));
    let got = received(&p.b_events, channel::MOTION);
    let seqs: Vec<u32> = got.iter().map(|(s, _)| *s).collect();
    assert_eq!(seqs, (0..180).collect::<Vec<_>>(), "every target, as sent");
    assert_eq!(
        p.b.stats().fitted,
        0,
        "recovered from redundancy, not fitted"
    );
    // 90 frames for the first half, about 10 for the second.
    assert!(
        frames < 105,
        "{frames} frames: the second half was not batched"
    );
    assert!(
        p.a.set_batching(channel::STATE, 2, 0, 0).is_err(),
        "latest-wins channels have no batching"
    );
    assert!(p.a.set_batching(channel::MOTION, 60, 0, 9).is_err());
}
