//! The frame: a fixed 24-byte little-endian header, the payload, and a CRC32.
//!
//! ```text
//!  0      2   3   4   5   6       10      14      18      22  24        24+len   28+len
//!  +------+---+---+---+---+-------+-------+-------+-------+---+---------+--------+
//!  |magic |ver|kin|chn|ach|  seq  |  ts   |  ack  |ackbits|len| payload | crc32  |
//!  +------+---+---+---+---+-------+-------+-------+-------+---+---------+--------+
//! ```
//!
//! [`FrameView`] is a checked view over untrusted bytes (it validates everything before
//! any accessor is used); [`Frame`] is the plain representation with [`Frame::parse`] and
//! [`Frame::emit`]. Field offsets live in [`field`], in one place.

use crate::message::{Kind, Message};
use crate::wire::Malformed;

/// Byte ranges of the header fields.
pub mod field {
    use core::ops::Range;
    /// Magic number `0x46 0x48` (`"FH"`).
    pub const MAGIC: Range<usize> = 0..2;
    /// Protocol version.
    pub const VERSION: usize = 2;
    /// Message kind.
    pub const KIND: usize = 3;
    /// Channel the frame belongs to.
    pub const CHANNEL: usize = 4;
    /// Channel the ack fields refer to (`0xFF`: no ack).
    pub const ACK_CHANNEL: usize = 5;
    /// Sequence number within the frame's channel.
    pub const SEQ: Range<usize> = 6..10;
    /// Sender timestamp, microseconds, wrapping.
    pub const TIMESTAMP: Range<usize> = 10..14;
    /// Cumulative ack: every sequence below this on `ACK_CHANNEL` was received.
    pub const ACK: Range<usize> = 14..18;
    /// Selective ack: bit i set means `ACK + 1 + i` was received.
    pub const ACK_BITS: Range<usize> = 18..22;
    /// Payload length in bytes.
    pub const LEN: Range<usize> = 22..24;
    /// Header length; the payload starts here.
    pub const HEADER_LEN: usize = 24;
    /// Length of the trailing CRC32.
    pub const CRC_LEN: usize = 4;
}

/// The two magic bytes that start every frame (`"FH"`).
pub const MAGIC: [u8; 2] = [0x46, 0x48];
/// The protocol version this crate speaks.
pub const VERSION: u8 = 1;
/// Largest payload a frame may declare. Keeps a frame within one 1280-byte IPv6 MTU datagram.
pub const MAX_PAYLOAD: usize = 1200;
/// Header plus CRC: the fixed cost of a frame.
pub const FRAME_OVERHEAD: usize = field::HEADER_LEN + field::CRC_LEN;
/// Largest frame on the wire.
pub const MAX_FRAME: usize = FRAME_OVERHEAD + MAX_PAYLOAD;
/// `ack_channel` value meaning "this frame carries no ack".
pub const NO_ACK: u8 = 0xFF;

/// Every way a frame can be wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// Fewer bytes than a header and a CRC.
    #[error("frame too short: {len} bytes, need at least {min}")]
    TooShort {
        /// Bytes received.
        len: usize,
        /// Smallest possible frame.
        min: usize,
    },
    /// The first two bytes are not the magic number.
    #[error("bad magic {found:02x?}, expected {MAGIC:02x?}")]
    BadMagic {
        /// The bytes found.
        found: [u8; 2],
    },
    /// A version this crate does not speak.
    #[error("unsupported protocol version {found}, this peer speaks {VERSION}")]
    UnsupportedVersion {
        /// The version found.
        found: u8,
    },
    /// The declared payload is larger than [`MAX_PAYLOAD`].
    #[error("payload of {declared} bytes exceeds the limit of {max}")]
    PayloadTooLarge {
        /// Declared payload length.
        declared: usize,
        /// The limit.
        max: usize,
    },
    /// The declared payload length does not match the bytes received.
    #[error("length mismatch: header declares a {declared}-byte payload, frame holds {actual}")]
    LengthMismatch {
        /// Declared payload length.
        declared: usize,
        /// Payload bytes actually present.
        actual: usize,
    },
    /// The CRC32 over header and payload does not match. The claimed channel and sequence
    /// are untrusted; a session may use them to NACK when they fall inside its window.
    #[error(
        "CRC mismatch: frame says {expected:#010x}, computed {computed:#010x} (claimed channel {channel}, seq {seq})"
    )]
    CrcMismatch {
        /// CRC carried by the frame.
        expected: u32,
        /// CRC computed over the received bytes.
        computed: u32,
        /// Channel as claimed by the (corrupt) header.
        channel: u8,
        /// Sequence as claimed by the (corrupt) header.
        seq: u32,
    },
    /// The kind byte names no message.
    #[error("unknown message kind {0:#04x}")]
    UnknownKind(u8),
    /// The payload does not decode as its kind.
    #[error("malformed {kind:?} payload: {reason}")]
    MalformedPayload {
        /// The frame's kind.
        kind: Kind,
        /// What was wrong.
        reason: Malformed,
    },
}

impl FrameError {
    /// A stable snake_case name for metrics and logs.
    pub fn name(&self) -> &'static str {
        match self {
            FrameError::TooShort { .. } => "too_short",
            FrameError::BadMagic { .. } => "bad_magic",
            FrameError::UnsupportedVersion { .. } => "unsupported_version",
            FrameError::PayloadTooLarge { .. } => "payload_too_large",
            FrameError::LengthMismatch { .. } => "length_mismatch",
            FrameError::CrcMismatch { .. } => "crc_mismatch",
            FrameError::UnknownKind(_) => "unknown_kind",
            FrameError::MalformedPayload { .. } => "malformed_payload",
        }
    }
}

/// The ack fields of a header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct AckFields {
    /// Channel these acks refer to.
    pub channel: u8,
    /// Every sequence below `cumulative` was received.
    pub cumulative: u32,
    /// Bit i set: `cumulative + 1 + i` was received.
    pub bits: u32,
}

/// The plain header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Header {
    /// Message kind of the payload.
    pub kind: Kind,
    /// Channel id.
    pub channel: u8,
    /// Sequence number within the channel.
    pub seq: u32,
    /// Sender timestamp in microseconds (wrapping `u32`).
    pub timestamp_us: u32,
    /// Piggybacked acks, if any.
    pub ack: Option<AckFields>,
}

/// A checked view over the bytes of one frame.
///
/// Construction validates magic, version, lengths and the CRC; the kind byte and the
/// payload are validated by [`Frame::parse`].
#[derive(Debug, Clone, Copy)]
pub struct FrameView<'a> {
    buf: &'a [u8],
}

fn le_u32(b: &[u8]) -> u32 {
    let mut a = [0u8; 4];
    a.copy_from_slice(&b[..4]);
    u32::from_le_bytes(a)
}

impl<'a> FrameView<'a> {
    /// Validates `buf` as exactly one frame.
    pub fn new_checked(buf: &'a [u8]) -> Result<Self, FrameError> {
        if buf.len() < FRAME_OVERHEAD {
            return Err(FrameError::TooShort {
                len: buf.len(),
                min: FRAME_OVERHEAD,
            });
        }
        if buf[field::MAGIC] != MAGIC {
            return Err(FrameError::BadMagic {
                found: [buf[0], buf[1]],
            });
        }
        if buf[field::VERSION] != VERSION {
            return Err(FrameError::UnsupportedVersion {
                found: buf[field::VERSION],
            });
        }
        let declared = usize::from(u16::from_le_bytes([buf[22], buf[23]]));
        if declared > MAX_PAYLOAD {
            return Err(FrameError::PayloadTooLarge {
                declared,
                max: MAX_PAYLOAD,
            });
        }
        let actual = buf.len() - FRAME_OVERHEAD;
        if declared != actual {
            return Err(FrameError::LengthMismatch { declared, actual });
        }
        let body = &buf[..buf.len() - field::CRC_LEN];
        let expected = le_u32(&buf[buf.len() - field::CRC_LEN..]);
        let computed = crc32fast::hash(body);
        if expected != computed {
            return Err(FrameError::CrcMismatch {
                expected,
                computed,
                channel: buf[field::CHANNEL],
                seq: le_u32(&buf[field::SEQ]),
            });
        }
        Ok(FrameView { buf })
    }

    /// The raw kind byte.
    pub fn kind_byte(&self) -> u8 {
        self.buf[field::KIND]
    }

    /// Channel id.
    pub fn channel(&self) -> u8 {
        self.buf[field::CHANNEL]
    }

    /// Sequence number.
    pub fn seq(&self) -> u32 {
        le_u32(&self.buf[field::SEQ])
    }

    /// Sender timestamp.
    pub fn timestamp_us(&self) -> u32 {
        le_u32(&self.buf[field::TIMESTAMP])
    }

    /// The ack fields, or `None` when `ack_channel` is [`NO_ACK`].
    pub fn ack(&self) -> Option<AckFields> {
        let channel = self.buf[field::ACK_CHANNEL];
        (channel != NO_ACK).then(|| AckFields {
            channel,
            cumulative: le_u32(&self.buf[field::ACK]),
            bits: le_u32(&self.buf[field::ACK_BITS]),
        })
    }

    /// The payload bytes.
    pub fn payload(&self) -> &'a [u8] {
        &self.buf[field::HEADER_LEN..self.buf.len() - field::CRC_LEN]
    }

    /// The whole frame.
    pub fn as_bytes(&self) -> &'a [u8] {
        self.buf
    }

    /// The header, with the kind checked.
    pub fn header(&self) -> Result<Header, FrameError> {
        let kind =
            Kind::from_u8(self.kind_byte()).ok_or(FrameError::UnknownKind(self.kind_byte()))?;
        Ok(Header {
            kind,
            channel: self.channel(),
            seq: self.seq(),
            timestamp_us: self.timestamp_us(),
            ack: self.ack(),
        })
    }
}

/// A decoded frame: header plus message.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Frame {
    /// Channel id.
    pub channel: u8,
    /// Sequence number within the channel.
    pub seq: u32,
    /// Sender timestamp in microseconds (wrapping `u32`).
    pub timestamp_us: u32,
    /// Piggybacked acks, if any.
    pub ack: Option<AckFields>,
    /// The message.
    pub message: Message,
}

impl Frame {
    /// A frame carrying `message` on `channel` with sequence `seq`, no ack, timestamp 0.
    pub fn new(channel: u8, seq: u32, message: Message) -> Self {
        Frame {
            channel,
            seq,
            timestamp_us: 0,
            ack: None,
            message,
        }
    }

    /// Validates and decodes one frame from untrusted bytes. Never panics; allocates at
    /// most what the bounded payload declares.
    pub fn decode(bytes: &[u8]) -> Result<Frame, FrameError> {
        Frame::parse(&FrameView::new_checked(bytes)?)
    }

    /// Decodes the message of a checked view.
    pub fn parse(view: &FrameView<'_>) -> Result<Frame, FrameError> {
        let header = view.header()?;
        let message = Message::decode(header.kind, view.payload()).map_err(|reason| {
            FrameError::MalformedPayload {
                kind: header.kind,
                reason,
            }
        })?;
        Ok(Frame {
            channel: header.channel,
            seq: header.seq,
            timestamp_us: header.timestamp_us,
            ack: header.ack,
            message,
        })
    }

    /// Appends the encoded frame to `out` and returns its length.
    ///
    /// A payload that would exceed [`MAX_PAYLOAD`] cannot be produced by the message
    /// encoders (every variable part has a documented bound under the limit).
    pub fn emit(&self, out: &mut Vec<u8>) -> usize {
        let start = out.len();
        out.extend_from_slice(&[0u8; field::HEADER_LEN]);
        self.message.encode(out);
        let payload_len = out.len() - start - field::HEADER_LEN;
        debug_assert!(payload_len <= MAX_PAYLOAD, "encoder exceeded MAX_PAYLOAD");
        let hdr = &mut out[start..start + field::HEADER_LEN];
        hdr[field::MAGIC].copy_from_slice(&MAGIC);
        hdr[field::VERSION] = VERSION;
        hdr[field::KIND] = self.message.kind() as u8;
        hdr[field::CHANNEL] = self.channel;
        let ack = self.ack.unwrap_or_default();
        hdr[field::ACK_CHANNEL] = if self.ack.is_some() {
            ack.channel
        } else {
            NO_ACK
        };
        hdr[field::SEQ].copy_from_slice(&self.seq.to_le_bytes());
        hdr[field::TIMESTAMP].copy_from_slice(&self.timestamp_us.to_le_bytes());
        hdr[field::ACK].copy_from_slice(&ack.cumulative.to_le_bytes());
        hdr[field::ACK_BITS].copy_from_slice(&ack.bits.to_le_bytes());
        let len = u16::try_from(payload_len).unwrap_or(u16::MAX);
        hdr[field::LEN].copy_from_slice(&len.to_le_bytes());
        let crc = crc32fast::hash(&out[start..]);
        out.extend_from_slice(&crc.to_le_bytes());
        out.len() - start
    }

    /// The encoded frame as a new vector.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut v = Vec::with_capacity(FRAME_OVERHEAD + 64);
        self.emit(&mut v);
        v
    }
}
