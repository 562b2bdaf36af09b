//! Little-endian byte cursors and the quantizers every message encoding shares.
//!
//! `Reader` never panics: each read checks the remaining length and fails with a
//! [`Malformed`] reason instead. `Writer` appends to a caller-owned `Vec<u8>`.
//!
//! Quantizers (their error bounds are stated in `docs/PROTOCOL.md` and tested in
//! `tests/quantization.rs`):
//! - lengths in units of 0.1 mm as `i16` (±3.2767 m) or `i24` (±838.8607 m), rounded to nearest,
//!   saturating at the range ends;
//! - unit quaternions as "smallest three" in 48 bits (2-bit index of the dropped
//!   largest component, three 15-bit signed components scaled by 1/√2, 1 bit zero);
//! - fractions in `[0, 1]` as `u8` (1/255 steps);
//! - times as unsigned 48-bit microseconds (8.9 years).

/// Why a payload could not be decoded. Carried by [`crate::FrameError::MalformedPayload`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Malformed {
    /// The payload ended before a field was complete.
    Truncated,
    /// Bytes remained after the last field.
    TrailingBytes,
    /// A length prefix exceeds the message's documented limit.
    TooLong,
    /// A string field is not UTF-8.
    BadUtf8,
    /// An enumeration byte has no meaning.
    BadEnum,
    /// Reserved bits are set.
    ReservedBits,
    /// A float field is NaN or infinite.
    NonFinite,
}

impl Malformed {
    /// A short human description.
    pub fn describe(self) -> &'static str {
        match self {
            Malformed::Truncated => "payload truncated",
            Malformed::TrailingBytes => "trailing bytes after the last field",
            Malformed::TooLong => "a length prefix exceeds its limit",
            Malformed::BadUtf8 => "a text field is not valid UTF-8",
            Malformed::BadEnum => "an enumeration value is unknown",
            Malformed::ReservedBits => "reserved bits are set",
            Malformed::NonFinite => "a number is NaN or infinite",
        }
    }
}

impl core::fmt::Display for Malformed {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.describe())
    }
}

/// A bounds-checked little-endian reader over untrusted bytes.
#[derive(Debug)]
pub(crate) struct Reader<'a> {
    buf: &'a [u8],
}

impl<'a> Reader<'a> {
    pub(crate) fn new(buf: &'a [u8]) -> Self {
        Reader { buf }
    }

    pub(crate) fn bytes(&mut self, n: usize) -> Result<&'a [u8], Malformed> {
        if self.buf.len() < n {
            return Err(Malformed::Truncated);
        }
        let (head, tail) = self.buf.split_at(n);
        self.buf = tail;
        Ok(head)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], Malformed> {
        let b = self.bytes(N)?;
        let mut out = [0u8; N];
        out.copy_from_slice(b);
        Ok(out)
    }

    pub(crate) fn u8(&mut self) -> Result<u8, Malformed> {
        Ok(self.array::<1>()?[0])
    }

    pub(crate) fn u16(&mut self) -> Result<u16, Malformed> {
        Ok(u16::from_le_bytes(self.array()?))
    }

    pub(crate) fn i16(&mut self) -> Result<i16, Malformed> {
        Ok(i16::from_le_bytes(self.array()?))
    }

    pub(crate) fn u32(&mut self) -> Result<u32, Malformed> {
        Ok(u32::from_le_bytes(self.array()?))
    }

    pub(crate) fn u64(&mut self) -> Result<u64, Malformed> {
        Ok(u64::from_le_bytes(self.array()?))
    }

    pub(crate) fn i24(&mut self) -> Result<i32, Malformed> {
        let b = self.array::<3>()?;
        // Sign-extend from 24 bits.
        Ok(i32::from_le_bytes([b[0], b[1], b[2], 0]) << 8 >> 8)
    }

    pub(crate) fn u48(&mut self) -> Result<u64, Malformed> {
        let b = self.array::<6>()?;
        Ok(u64::from_le_bytes([
            b[0], b[1], b[2], b[3], b[4], b[5], 0, 0,
        ]))
    }

    pub(crate) fn f32(&mut self) -> Result<f32, Malformed> {
        let v = f32::from_le_bytes(self.array()?);
        if v.is_finite() {
            Ok(v)
        } else {
            Err(Malformed::NonFinite)
        }
    }

    pub(crate) fn vec3_f32(&mut self) -> Result<[f32; 3], Malformed> {
        Ok([self.f32()?, self.f32()?, self.f32()?])
    }

    pub(crate) fn bool(&mut self) -> Result<bool, Malformed> {
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            _ => Err(Malformed::BadEnum),
        }
    }

    /// A UTF-8 string with a `u16` length prefix, at most `max` bytes.
    pub(crate) fn str16(&mut self, max: usize) -> Result<String, Malformed> {
        let n = usize::from(self.u16()?);
        if n > max {
            return Err(Malformed::TooLong);
        }
        let b = self.bytes(n)?;
        core::str::from_utf8(b)
            .map(str::to_owned)
            .map_err(|_| Malformed::BadUtf8)
    }

    /// A UTF-8 string with a `u8` length prefix, at most `max` bytes.
    pub(crate) fn str8(&mut self, max: usize) -> Result<String, Malformed> {
        let n = usize::from(self.u8()?);
        if n > max {
            return Err(Malformed::TooLong);
        }
        let b = self.bytes(n)?;
        core::str::from_utf8(b)
            .map(str::to_owned)
            .map_err(|_| Malformed::BadUtf8)
    }

    pub(crate) fn quat48(&mut self) -> Result<[f32; 4], Malformed> {
        let raw = self.u48()?;
        quat_unpack(raw)
    }

    /// Whether every byte has been read (for a trailing field that earlier encoders omit).
    pub(crate) fn is_empty(&self) -> bool {
        self.buf.is_empty()
    }

    pub(crate) fn finish(self) -> Result<(), Malformed> {
        if self.buf.is_empty() {
            Ok(())
        } else {
            Err(Malformed::TrailingBytes)
        }
    }
}

/// A little-endian writer appending to a caller-owned buffer.
#[derive(Debug)]
pub(crate) struct Writer<'a> {
    buf: &'a mut Vec<u8>,
}

impl<'a> Writer<'a> {
    pub(crate) fn new(buf: &'a mut Vec<u8>) -> Self {
        Writer { buf }
    }

    pub(crate) fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    pub(crate) fn u16(&mut self, v: u16) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub(crate) fn i16(&mut self, v: i16) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub(crate) fn u32(&mut self, v: u32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub(crate) fn u64(&mut self, v: u64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub(crate) fn i24(&mut self, v: i32) {
        let v = v.clamp(I24_MIN, I24_MAX);
        self.buf.extend_from_slice(&v.to_le_bytes()[..3]);
    }

    pub(crate) fn u48(&mut self, v: u64) {
        let v = v.min(U48_MAX);
        self.buf.extend_from_slice(&v.to_le_bytes()[..6]);
    }

    /// Writes a finite `f32`; NaN and infinities are written as 0 so that a frame we emit
    /// always decodes.
    pub(crate) fn f32(&mut self, v: f32) {
        let v = if v.is_finite() { v } else { 0.0 };
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub(crate) fn vec3_f32(&mut self, v: [f32; 3]) {
        for c in v {
            self.f32(c);
        }
    }

    pub(crate) fn bool(&mut self, v: bool) {
        self.u8(u8::from(v));
    }

    /// Writes at most `max` bytes of `s` (cut at a character boundary) with a `u16` prefix.
    pub(crate) fn str16(&mut self, s: &str, max: usize) {
        let s = truncate_utf8(s, max.min(usize::from(u16::MAX)));
        // `truncate_utf8` bounds the length by u16::MAX.
        self.u16(u16::try_from(s.len()).unwrap_or(u16::MAX));
        self.buf.extend_from_slice(s.as_bytes());
    }

    /// Writes at most `max` bytes of `s` (cut at a character boundary) with a `u8` prefix.
    pub(crate) fn str8(&mut self, s: &str, max: usize) {
        let s = truncate_utf8(s, max.min(usize::from(u8::MAX)));
        self.u8(u8::try_from(s.len()).unwrap_or(u8::MAX));
        self.buf.extend_from_slice(s.as_bytes());
    }

    pub(crate) fn quat48(&mut self, q: [f32; 4]) {
        self.u48(quat_pack(q));
    }
}

/// Cuts `s` to at most `max` bytes without splitting a character.
pub fn truncate_utf8(s: &str, max: usize) -> &str {
    if s.len() <= max {
        return s;
    }
    let mut end = max;
    while end > 0 && !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

pub(crate) const I24_MIN: i32 = -(1 << 23);
pub(crate) const I24_MAX: i32 = (1 << 23) - 1;
pub(crate) const U48_MAX: u64 = (1 << 48) - 1;

/// Length quantum of positions on the wire: 0.1 mm, in metres.
pub const LENGTH_QUANTUM_M: f32 = 1e-4;

/// Metres to 0.1 mm units, rounded to nearest, saturating into `i16`.
pub(crate) fn m_to_i16(v: f32) -> i16 {
    let q = (v / LENGTH_QUANTUM_M).round();
    if q.is_nan() {
        0
    } else {
        q.clamp(f32::from(i16::MIN), f32::from(i16::MAX)) as i16
    }
}

/// Metres to 0.1 mm units, rounded to nearest, saturating into 24 bits.
pub(crate) fn m_to_i24(v: f32) -> i32 {
    let q = (f64::from(v) / f64::from(LENGTH_QUANTUM_M)).round();
    if q.is_nan() {
        0
    } else {
        q.clamp(f64::from(I24_MIN), f64::from(I24_MAX)) as i32
    }
}

pub(crate) fn i16_to_m(v: i16) -> f32 {
    f32::from(v) * LENGTH_QUANTUM_M
}

pub(crate) fn i24_to_m(v: i32) -> f32 {
    (f64::from(v) * f64::from(LENGTH_QUANTUM_M)) as f32
}

/// A fraction in `[0, 1]` to `u8` (1/255 steps), clamped.
pub(crate) fn unit_to_u8(v: f32) -> u8 {
    if v.is_nan() {
        0
    } else {
        (v.clamp(0.0, 1.0) * 255.0).round() as u8
    }
}

pub(crate) fn u8_to_unit(v: u8) -> f32 {
    f32::from(v) / 255.0
}

const QSCALE: f32 = 16383.0;
const INV_SQRT2: f32 = core::f32::consts::FRAC_1_SQRT_2;

/// Normalises `q` (`[x, y, z, w]`); a zero or non-finite quaternion becomes identity.
pub fn normalize_quat(q: [f32; 4]) -> [f32; 4] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if !n.is_finite() || n < 1e-12 {
        return [0.0, 0.0, 0.0, 1.0];
    }
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

/// Packs a quaternion `[x, y, z, w]` as "smallest three" in the low 47 bits of a `u64`.
///
/// Bits 0-1: index of the dropped (largest-magnitude) component; bits 2-16, 17-31, 32-46:
/// the other three components in order, as 15-bit two's complement of `c * √2 * 16383`.
/// The dropped component is made non-negative by negating the whole quaternion (q ≡ -q).
pub(crate) fn quat_pack(q: [f32; 4]) -> u64 {
    let mut q = normalize_quat(q);
    let mut largest = 0;
    for i in 1..4 {
        if q[i].abs() > q[largest].abs() {
            largest = i;
        }
    }
    if q[largest] < 0.0 {
        for c in &mut q {
            *c = -*c;
        }
    }
    let mut raw = largest as u64;
    let mut shift = 2;
    for (i, c) in q.iter().enumerate() {
        if i == largest {
            continue;
        }
        let v = (c / INV_SQRT2 * QSCALE).round().clamp(-QSCALE, QSCALE) as i32;
        raw |= ((v as u64) & 0x7fff) << shift;
        shift += 15;
    }
    raw
}

/// Inverse of [`quat_pack`]; rejects a set spare bit.
pub(crate) fn quat_unpack(raw: u64) -> Result<[f32; 4], Malformed> {
    if raw >> 47 != 0 {
        return Err(Malformed::ReservedBits);
    }
    let largest = (raw & 3) as usize;
    let mut q = [0.0f32; 4];
    let mut shift = 2;
    let mut sum = 0.0f32;
    for (i, slot) in q.iter_mut().enumerate() {
        if i == largest {
            continue;
        }
        let bits = ((raw >> shift) & 0x7fff) as i32;
        // Sign-extend 15 bits.
        let v = (bits << 17) >> 17;
        let c = v as f32 / QSCALE * INV_SQRT2;
        *slot = c;
        sum += c * c;
        shift += 15;
    }
    q[largest] = (1.0 - sum).max(0.0).sqrt();
    Ok(normalize_quat(q))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn i24_round_trips_sign() {
        let mut buf = Vec::new();
        let mut w = Writer::new(&mut buf);
        w.i24(-5);
        w.i24(I24_MAX);
        w.i24(I24_MIN);
        w.i24(i32::MAX); // saturates
        let mut r = Reader::new(&buf);
        assert_eq!(r.i24().unwrap(), -5);
        assert_eq!(r.i24().unwrap(), I24_MAX);
        assert_eq!(r.i24().unwrap(), I24_MIN);
        assert_eq!(r.i24().unwrap(), I24_MAX);
        r.finish().unwrap();
    }

    #[test]
    fn reader_reports_truncation() {
        let mut r = Reader::new(&[1, 2, 3]);
        assert_eq!(r.u32(), Err(Malformed::Truncated));
    }

    #[test]
    fn quaternion_sign_is_canonical() {
        let q = [0.1, -0.2, 0.3, -0.9];
        let a = quat_unpack(quat_pack(q)).unwrap();
        let b = quat_unpack(quat_pack([-q[0], -q[1], -q[2], -q[3]])).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn truncate_respects_char_boundaries() {
        assert_eq!(truncate_utf8("héllo", 2), "h");
        assert_eq!(truncate_utf8("héllo", 3), "hé");
        assert_eq!(truncate_utf8("abc", 10), "abc");
    }
}
