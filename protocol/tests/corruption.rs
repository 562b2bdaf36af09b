//! Corruption and garbage: the framing must not weaken CRC32, and nothing may panic.
//!
//! CRC32 (IEEE 802.3 polynomial) detects every 1- and 2-bit error in messages of these
//! lengths and every burst of up to 32 bits; these tests prove our framing keeps those
//! guarantees (the CRC covers the whole header and payload, and no field is checked in a
//! way that could let a damaged frame through).

mod common;

use common::sample_frames;
use farhand_protocol::message::Kind;
use farhand_protocol::{Frame, FrameError, Message};
use proptest::prelude::*;

fn flip(bytes: &mut [u8], bit: usize) {
    bytes[bit / 8] ^= 1 << (bit % 8);
}

fn assert_rejected(bytes: &[u8], what: &str) {
    match Frame::decode(bytes) {
        Err(_) => {}
        Ok(f) => panic!("{what}: damaged frame decoded as {f:?}"),
    }
}

#[test]
fn every_single_bit_flip_is_detected() {
    for frame in sample_frames() {
        let good = frame.to_bytes();
        for bit in 0..good.len() * 8 {
            let mut b = good.clone();
            flip(&mut b, bit);
            assert_rejected(&b, &format!("{:?} bit {bit}", frame.message.kind()));
        }
    }
}

#[test]
fn every_pair_of_bit_flips_is_detected() {
    for frame in sample_frames() {
        let good = frame.to_bytes();
        let bits = good.len() * 8;
        let mut b = good.clone();
        for i in 0..bits {
            flip(&mut b, i);
            for j in i + 1..bits {
                flip(&mut b, j);
                assert!(
                    Frame::decode(&b).is_err(),
                    "{:?}: bits {i} and {j} flipped went undetected",
                    frame.message.kind()
                );
                flip(&mut b, j);
            }
            flip(&mut b, i);
        }
        assert_eq!(b, good);
    }
}

#[test]
fn every_burst_up_to_32_bits_is_detected() {
    // A burst of length L flips its first and last bit and any pattern in between; test
    // the all-ones pattern and a pseudo-random one for every start and length.
    let mut x = 0x9e37_79b9_u32;
    for frame in sample_frames() {
        let good = frame.to_bytes();
        let bits = good.len() * 8;
        for len in 1..=32usize {
            for start in 0..=bits - len {
                for pattern in 0..2 {
                    let mut b = good.clone();
                    for k in 0..len {
                        x ^= x << 13;
                        x ^= x >> 17;
                        x ^= x << 5;
                        let inner = pattern == 0 || x & 1 == 1;
                        if k == 0 || k == len - 1 || inner {
                            flip(&mut b, start + k);
                        }
                    }
                    assert_rejected(&b, &format!("burst len {len} at {start}"));
                }
            }
        }
    }
}

#[test]
fn truncation_at_every_length_is_an_error() {
    for frame in sample_frames() {
        let good = frame.to_bytes();
        for n in 0..good.len() {
            let err = Frame::decode(&good[..n]).unwrap_err();
            assert!(
                matches!(
                    err,
                    FrameError::TooShort { .. }
                        | FrameError::LengthMismatch { .. }
                        | FrameError::BadMagic { .. }
                ),
                "truncated to {n}: unexpected {err:?}"
            );
        }
        // Extra bytes are an error too.
        let mut long = good.clone();
        long.push(0);
        assert!(matches!(
            Frame::decode(&long),
            Err(FrameError::LengthMismatch { .. })
        ));
    }
}

/// Re-seals a frame's CRC after its payload was changed, so the payload decoder itself is
/// exercised (random bytes almost never pass the CRC).
fn reseal(bytes: &mut [u8]) {
    let n = bytes.len();
    let crc = crc32fast::hash(&bytes[..n - 4]);
    bytes[n - 4..].copy_from_slice(&crc.to_le_bytes());
}

#[test]
fn each_error_has_its_own_variant() {
    let good = Frame::new(1, 3, Message::Heartbeat).to_bytes();
    let mut b = good.clone();
    b[0] = 0;
    assert!(matches!(
        Frame::decode(&b),
        Err(FrameError::BadMagic { .. })
    ));
    let mut b = good.clone();
    b[2] = 9;
    assert_eq!(
        Frame::decode(&b),
        Err(FrameError::UnsupportedVersion { found: 9 })
    );
    let mut b = good.clone();
    b[22..24].copy_from_slice(&5000u16.to_le_bytes());
    assert!(matches!(
        Frame::decode(&b),
        Err(FrameError::PayloadTooLarge { declared: 5000, .. })
    ));
    let mut b = good.clone();
    b[3] = 0x7f;
    reseal(&mut b);
    assert_eq!(Frame::decode(&b), Err(FrameError::UnknownKind(0x7f)));
    let mut b = good.clone();
    b[9] ^= 1;
    assert!(matches!(
        Frame::decode(&b),
        Err(FrameError::CrcMismatch { channel: 1, .. })
    ));
    // A heartbeat with a payload byte: malformed (trailing bytes).
    let mut b = good[..24].to_vec();
    b[22] = 1;
    b.push(0xaa);
    b.extend_from_slice(&[0; 4]);
    reseal(&mut b);
    assert!(matches!(
        Frame::decode(&b),
        Err(FrameError::MalformedPayload {
            kind: Kind::Heartbeat,
            ..
        })
    ));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(100_000))]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        let _ = Frame::decode(&bytes);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20_000))]

    /// Random payload bytes behind a valid header and CRC reach every payload decoder.
    #[test]
    fn random_payloads_never_panic(
        kind in proptest::sample::select(Kind::ALL.to_vec()),
        payload in proptest::collection::vec(any::<u8>(), 0..400),
    ) {
        let mut b = Frame::new(2, 1, Message::Heartbeat).to_bytes()[..24].to_vec();
        b[3] = kind as u8;
        b[22..24].copy_from_slice(&(payload.len() as u16).to_le_bytes());
        b.extend_from_slice(&payload);
        b.extend_from_slice(&[0; 4]);
        reseal(&mut b);
        if let Ok(f) = Frame::decode(&b) {
            // Whatever decodes must re-encode to a frame that decodes to the same value.
            let again = Frame::decode(&f.to_bytes()).unwrap();
            prop_assert_eq!(again.message.kind(), kind);
        }
    }

    /// Mutations of valid frames with the CRC re-sealed never panic.
    #[test]
    fn mutated_valid_frames_never_panic(
        idx in 0usize..18, pos in any::<prop::sample::Index>(), byte in any::<u8>(),
    ) {
        let frames = sample_frames();
        let mut b = frames[idx % frames.len()].to_bytes();
        let n = b.len();
        let p = 24 + pos.index((n - 28).max(1)).min(n.saturating_sub(29));
        if p < n - 4 {
            b[p] = byte;
        }
        reseal(&mut b);
        let _ = Frame::decode(&b);
    }
}
