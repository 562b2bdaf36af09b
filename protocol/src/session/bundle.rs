//! Sample bundles: several consecutive samples of a gap-fitted channel in one frame.
//!
//! A bundle is a session-level frame kind (`0x30`); it never reaches the application
//! as a [`Message`]: the receiving session unpacks it into samples. Payload layout:
//!
//! ```text
//!  first_seq u32 | count u8 | inner kind u8 | encoding u8 | samples...
//!  encoding 0 (plain): count x ( len u16 | payload of the inner kind )
//!  encoding 1 (motion delta, inner kind MotionTarget):
//!     first sample: MotionTarget payload (19 bytes)
//!     each next:    dt u8 (100 us units; 255 = escape, a full 19-byte sample follows)
//!                   dpos 3 x i8 (0.1 mm) | dquat 4 x i8 (1/2048) | dgripper i8 (1/255)
//! ```
//!
//! Deltas are taken against the previous *reconstructed* sample (closed loop), so the
//! quantization error never accumulates along a bundle: positions stay within 0.05 mm
//! of the plain `MotionTarget` quantization, times within 50 us.

use crate::message::{Kind, Message, MotionTarget, Pose};
use crate::wire::{
    Malformed, Reader, Writer, i16_to_m, m_to_i16, normalize_quat, u8_to_unit, unit_to_u8,
};

/// Header kind byte of a bundle frame.
pub const BUNDLE_KIND: u8 = 0x30;
/// Most samples in one bundle.
pub const MAX_BUNDLE_SAMPLES: usize = 64;
const HEADER: usize = 7;
const ENC_PLAIN: u8 = 0;
const ENC_MOTION: u8 = 1;
const ESCAPE: u8 = 255;
const DQ: f32 = 2048.0;

/// Quantized state of the previous sample, mirrored by encoder and decoder.
#[derive(Clone, Copy)]
struct Prev {
    t: u64,
    pos: [i16; 3],
    q: [f32; 4],
    grip: u8,
}

fn motion_prev(m: &MotionTarget) -> Prev {
    // The exact value the plain encoding decodes to.
    let mut v = Vec::with_capacity(19);
    m.encode(&mut Writer::new(&mut v));
    let mut r = Reader::new(&v);
    let d = MotionTarget::decode(&mut r).unwrap_or(*m);
    Prev {
        t: d.time_us,
        pos: d.pose.position.map(m_to_i16),
        q: d.pose.orientation,
        grip: unit_to_u8(d.gripper),
    }
}

fn prev_to_motion(p: &Prev) -> MotionTarget {
    MotionTarget {
        time_us: p.t,
        pose: Pose {
            position: p.pos.map(i16_to_m),
            orientation: p.q,
        },
        gripper: u8_to_unit(p.grip),
    }
}

fn i8_of(v: i64) -> Option<i8> {
    i8::try_from(v).ok().filter(|x| *x != i8::MIN)
}

/// Tries a delta step; returns the bytes and the new reconstruction.
fn delta(prev: &Prev, m: &MotionTarget) -> Option<([u8; 9], Prev)> {
    let dt = m.time_us.checked_sub(prev.t)?;
    let dt_units = (dt + 50) / 100;
    if dt_units >= u64::from(ESCAPE) {
        return None;
    }
    let mut out = [0u8; 9];
    out[0] = dt_units as u8;
    let mut pos = prev.pos;
    for a in 0..3 {
        let target = i64::from(m_to_i16(m.pose.position[a]));
        let d = i8_of(target - i64::from(prev.pos[a]))?;
        out[1 + a] = d as u8;
        pos[a] = (i64::from(prev.pos[a]) + i64::from(d)) as i16;
    }
    let mut q = normalize_quat(m.pose.orientation);
    let dot: f32 = (0..4).map(|i| q[i] * prev.q[i]).sum();
    if dot < 0.0 {
        q = q.map(|c| -c);
    }
    let mut rq = prev.q;
    for i in 0..4 {
        let d = i8_of(((q[i] - prev.q[i]) * DQ).round() as i64)?;
        out[4 + i] = d as u8;
        rq[i] = prev.q[i] + f32::from(d) / DQ;
    }
    let rq = normalize_quat(rq);
    let dg = i8_of(i64::from(unit_to_u8(m.gripper)) - i64::from(prev.grip))?;
    out[8] = dg as u8;
    let grip = (i64::from(prev.grip) + i64::from(dg)) as u8;
    Some((
        out,
        Prev {
            t: prev.t + dt_units * 100,
            pos,
            q: rq,
            grip,
        },
    ))
}

fn apply_delta(prev: &Prev, b: &[u8]) -> Prev {
    let mut pos = prev.pos;
    for a in 0..3 {
        pos[a] = (i64::from(prev.pos[a]) + i64::from(b[1 + a] as i8)).clamp(-32767, 32767) as i16;
    }
    let mut q = prev.q;
    for i in 0..4 {
        q[i] = prev.q[i] + f32::from(b[4 + i] as i8) / DQ;
    }
    Prev {
        t: prev.t + u64::from(b[0]) * 100,
        pos,
        q: normalize_quat(q),
        grip: (i64::from(prev.grip) + i64::from(b[8] as i8)).clamp(0, 255) as u8,
    }
}

/// Encodes `samples` (consecutive sequences from `first_seq`, all of one kind) into a
/// bundle payload no larger than `max_len`. Returns how many samples were taken (at
/// least one when the first fits; zero means nothing could be encoded).
pub(crate) fn encode(
    first_seq: u32,
    samples: &[&Message],
    max_len: usize,
    out: &mut Vec<u8>,
) -> usize {
    let Some(first) = samples.first() else {
        return 0;
    };
    let kind = first.kind();
    let start = out.len();
    out.extend_from_slice(&first_seq.to_le_bytes());
    out.push(0);
    out.push(kind as u8);
    let mut taken = 0usize;
    if let Message::MotionTarget(m0) = first {
        out.push(ENC_MOTION);
        m0.encode(&mut Writer::new(out));
        let mut prev = motion_prev(m0);
        taken = 1;
        for s in samples.iter().skip(1).take(MAX_BUNDLE_SAMPLES - 1) {
            let Message::MotionTarget(m) = s else { break };
            let before = out.len();
            match delta(&prev, m) {
                Some((bytes, next)) => {
                    out.extend_from_slice(&bytes);
                    prev = next;
                }
                None => {
                    out.push(ESCAPE);
                    m.encode(&mut Writer::new(out));
                    prev = motion_prev(m);
                }
            }
            if out.len() - start > max_len {
                out.truncate(before);
                break;
            }
            taken += 1;
        }
    } else {
        out.push(ENC_PLAIN);
        for s in samples.iter().take(MAX_BUNDLE_SAMPLES) {
            if s.kind() != kind {
                break;
            }
            let before = out.len();
            out.extend_from_slice(&[0, 0]);
            s.encode(out);
            let len = out.len() - before - 2;
            out[before..before + 2].copy_from_slice(&(len as u16).to_le_bytes());
            if out.len() - start > max_len {
                out.truncate(before);
                break;
            }
            taken += 1;
        }
    }
    if taken == 0 {
        out.truncate(start);
        return 0;
    }
    out[start + 4] = taken as u8;
    taken
}

/// Decodes a bundle payload into `(first_seq, samples)`.
pub(crate) fn decode(payload: &[u8]) -> Result<(u32, Vec<Message>), Malformed> {
    if payload.len() < HEADER {
        return Err(Malformed::Truncated);
    }
    let mut r = Reader::new(payload);
    let first_seq = r.u32()?;
    let count = usize::from(r.u8()?);
    if count == 0 || count > MAX_BUNDLE_SAMPLES {
        return Err(Malformed::TooLong);
    }
    let kind = Kind::from_u8(r.u8()?).ok_or(Malformed::BadEnum)?;
    // Acks, heartbeats and NACKs belong to the session and are never delivered.
    if matches!(kind, Kind::Ack | Kind::Heartbeat | Kind::Nack) {
        return Err(Malformed::BadEnum);
    }
    let enc = r.u8()?;
    let mut out = Vec::with_capacity(count);
    match enc {
        ENC_MOTION if kind == Kind::MotionTarget => {
            let m0 = MotionTarget::decode(&mut r)?;
            let mut prev = motion_prev(&m0);
            out.push(Message::MotionTarget(m0));
            for _ in 1..count {
                let b0 = r.u8()?;
                if b0 == ESCAPE {
                    let m = MotionTarget::decode(&mut r)?;
                    prev = motion_prev(&m);
                    out.push(Message::MotionTarget(m));
                } else {
                    let rest = r.bytes(8)?;
                    let mut b = [0u8; 9];
                    b[0] = b0;
                    b[1..].copy_from_slice(rest);
                    prev = apply_delta(&prev, &b);
                    out.push(Message::MotionTarget(prev_to_motion(&prev)));
                }
            }
        }
        ENC_PLAIN => {
            for _ in 0..count {
                let n = usize::from(r.u16()?);
                let body = r.bytes(n)?;
                out.push(Message::decode(kind, body)?);
            }
        }
        _ => return Err(Malformed::BadEnum),
    }
    r.finish()?;
    if u64::from(first_seq) + count as u64 > u64::from(u32::MAX) {
        return Err(Malformed::TooLong);
    }
    Ok((first_seq, out))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::{Hand, HandFrame};

    fn mt(i: u32, jump: bool) -> Message {
        let x = f64::from(i) * 0.001 + if jump { 0.5 } else { 0.0 };
        Message::MotionTarget(MotionTarget {
            time_us: u64::from(i) * 11_111,
            pose: Pose {
                position: [x as f32, 0.1, -0.2],
                orientation: normalize_quat([0.0, 0.0, (x * 0.5).sin() as f32, 1.0]),
            },
            gripper: 0.3,
        })
    }

    #[test]
    fn motion_bundles_round_trip_within_the_quantum() {
        // Sample 5 jumps by 0.5 m: it is escaped as a full sample.
        let msgs: Vec<Message> = (0..12).map(|i| mt(i, i >= 5)).collect();
        let refs: Vec<&Message> = msgs.iter().collect();
        let mut out = Vec::new();
        assert_eq!(encode(100, &refs, 1200, &mut out), 12);
        assert!(
            out.len() < 12 * 19,
            "delta coding saves space: {} bytes",
            out.len()
        );
        let (first, got) = decode(&out).unwrap();
        assert_eq!(first, 100);
        assert_eq!(got.len(), 12);
        for (g, m) in got.iter().zip(&msgs) {
            let (Message::MotionTarget(g), Message::MotionTarget(m)) = (g, m) else {
                panic!("kind changed")
            };
            for k in 0..3 {
                assert!((g.pose.position[k] - m.pose.position[k]).abs() <= 1.01e-4);
            }
            assert!(g.time_us.abs_diff(m.time_us) <= 50);
            let dot: f32 = (0..4)
                .map(|k| g.pose.orientation[k] * m.pose.orientation[k])
                .sum();
            assert!(dot.abs() > 0.9999);
        }
    }

    #[test]
    fn other_kinds_use_the_plain_encoding_and_respect_the_size_limit() {
        let h = Message::HandFrame(HandFrame {
            hand: Hand::Left,
            time_us: 5,
            confidence: 1.0,
            palm: Pose::default(),
            joints: Some(Box::new([[0.01; 3]; crate::message::HAND_JOINTS])),
        });
        let msgs = vec![h; 10];
        let refs: Vec<&Message> = msgs.iter().collect();
        let mut out = Vec::new();
        let n = encode(7, &refs, 600, &mut out);
        assert_eq!(n, 3, "172-byte hand frames: three fit in 600 bytes");
        assert!(out.len() <= 600);
        let (_, got) = decode(&out).unwrap();
        assert_eq!(got, msgs[..3].to_vec());
    }

    #[test]
    fn malformed_bundles_are_errors() {
        let msgs: Vec<Message> = (0..4).map(|i| mt(i, false)).collect();
        let refs: Vec<&Message> = msgs.iter().collect();
        let mut out = Vec::new();
        encode(u32::MAX - 1, &refs, 1200, &mut out);
        assert_eq!(decode(&out), Err(Malformed::TooLong), "sequence would wrap");
        for cut in 0..out.len() {
            assert!(decode(&out[..cut]).is_err());
        }
        let mut bad = out.clone();
        bad[4] = 0;
        assert!(decode(&bad).is_err());
    }

    #[test]
    fn session_kinds_are_no_samples() {
        // Before: a bundle of acks, heartbeats or NACKs decoded, and the session handed
        // them to the application as messages of the fit channel.
        let nack = Message::Nack(crate::message::Nack {
            channel: 1,
            seqs: vec![1],
        });
        for m in [Message::Ack, Message::Heartbeat, nack] {
            let msgs = vec![m; 3];
            let refs: Vec<&Message> = msgs.iter().collect();
            let mut out = Vec::new();
            assert_eq!(encode(0, &refs, 1200, &mut out), 3);
            assert_eq!(
                decode(&out),
                Err(Malformed::BadEnum),
                "{:?}",
                msgs[0].kind()
            );
        }
    }
}
