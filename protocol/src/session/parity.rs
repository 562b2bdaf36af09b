//! XOR parity over groups of bundle frames (forward error correction).
//!
//! After every `G` new bundles on a fit channel the sender emits one parity frame (kind
//! `0x31`, sequence 0). Payload:
//!
//! ```text
//!  n u8 | n x ( first_seq u32 | len u16 ) | XOR of the n bundle payloads, each zero-padded
//!                                           to the longest
//! ```
//!
//! A receiver that got all but one of the `n` bundles (matched by their `first_seq` and
//! length) recovers the missing payload by XOR and decodes it as a bundle.

use crate::frame::MAX_PAYLOAD;
use crate::wire::{Malformed, Reader};

/// Header kind byte of a parity frame.
pub const PARITY_KIND: u8 = 0x31;
/// Largest parity group.
pub const MAX_PARITY_GROUP: usize = 16;

fn first_seq(payload: &[u8]) -> Option<u32> {
    let b: [u8; 4] = payload.get(..4)?.try_into().ok()?;
    Some(u32::from_le_bytes(b))
}

/// Builds the parity payload over `group` (bundle payloads); `None` when it would not
/// fit in a frame.
pub(crate) fn encode(group: &[Vec<u8>]) -> Option<Vec<u8>> {
    if group.is_empty() || group.len() > MAX_PARITY_GROUP {
        return None;
    }
    let max = group.iter().map(Vec::len).max()?;
    let head = 1 + 6 * group.len();
    if head + max > MAX_PAYLOAD {
        return None;
    }
    let mut out = Vec::with_capacity(head + max);
    out.push(group.len() as u8);
    for p in group {
        out.extend_from_slice(&first_seq(p)?.to_le_bytes());
        out.extend_from_slice(&(p.len() as u16).to_le_bytes());
    }
    let start = out.len();
    out.resize(start + max, 0);
    for p in group {
        for (o, b) in out[start..].iter_mut().zip(p) {
            *o ^= b;
        }
    }
    Some(out)
}

/// A decoded parity frame.
#[derive(Debug)]
pub(crate) struct Parity<'a> {
    /// `(first_seq, len)` of every member.
    pub(crate) members: Vec<(u32, usize)>,
    /// The XOR bytes.
    pub(crate) xor: &'a [u8],
}

pub(crate) fn decode(payload: &[u8]) -> Result<Parity<'_>, Malformed> {
    let mut r = Reader::new(payload);
    let n = usize::from(r.u8()?);
    if n == 0 || n > MAX_PARITY_GROUP {
        return Err(Malformed::TooLong);
    }
    let mut members = Vec::with_capacity(n);
    for _ in 0..n {
        let s = r.u32()?;
        let len = usize::from(r.u16()?);
        members.push((s, len));
    }
    let xor = &payload[1 + 6 * n..];
    if members.iter().any(|(_, l)| *l > xor.len()) {
        return Err(Malformed::TooLong);
    }
    Ok(Parity { members, xor })
}

/// Recovers the one missing member, given a lookup of received payloads.
pub(crate) fn recover<'a>(
    p: &Parity<'_>,
    have: impl Fn(u32, usize) -> Option<&'a [u8]>,
) -> Option<Vec<u8>> {
    let mut missing = None;
    let mut acc = p.xor.to_vec();
    for &(s, len) in &p.members {
        match have(s, len) {
            Some(b) => {
                for (o, x) in acc.iter_mut().zip(b) {
                    *o ^= x;
                }
            }
            None if missing.is_none() => missing = Some(len),
            None => return None,
        }
    }
    let len = missing?;
    acc.truncate(len);
    Some(acc)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_missing_member_is_recovered_two_are_not() {
        let g: Vec<Vec<u8>> = (0..4u32)
            .map(|i| {
                let mut v = (i * 3).to_le_bytes().to_vec();
                v.extend((0..(10 + i as u8 * 3)).map(|k| k.wrapping_mul(7) ^ i as u8));
                v
            })
            .collect();
        let enc = encode(&g).unwrap();
        let p = decode(&enc).unwrap();
        for lost in 0..4 {
            let got = recover(&p, |s, len| {
                g.iter()
                    .position(|x| first_seq(x) == Some(s) && x.len() == len)
                    .filter(|k| *k != lost)
                    .map(|k| g[k].as_slice())
            });
            assert_eq!(got.as_deref(), Some(g[lost].as_slice()));
        }
        let none = recover(&p, |s, _| (s == 0).then_some(g[0].as_slice()));
        assert_eq!(none, None);
        for cut in 0..7 {
            assert!(decode(&enc[..cut]).is_err());
        }
    }
}
