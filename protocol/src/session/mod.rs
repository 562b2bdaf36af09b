//! Sans-IO sessions: one per connection, multiplexing channels with their own delivery
//! policy over a lossy, corrupting, reordering datagram link.
//!
//! ```text
//!            send(channel, Message)              poll_event() -> Event
//!                    |                                  ^
//!   +----------------v----------------------------------+-----------------+
//!   | Session                                                               |
//!   |  channel 0,1  Reliable : seq, retransmit (RTO, fast, NACK), in order  |
//!   |  channel 2,3  Fit{n0}  : bundles (+k redundant), Rule 1, NACK, fit    |
//!   |  channel 4,5  Latest   : newest wins                                  |
//!   |  acks: cumulative + 32-bit selective, piggybacked on every frame      |
//!   +----------------+----------------------------------^-----------------+
//!                    v                                  |
//!      poll_transmit(now) -> bytes          handle_input(now, bytes)
//!      poll_timeout() -> Time  ........>    handle_timeout(now)
//! ```
//!
//! # The contract
//!
//! The session never reads a clock and never touches a socket. Time is a [`Time`]
//! (microseconds on any monotonic clock the caller chooses). The caller:
//!
//! 1. feeds every received datagram to [`Session::handle_input`] with the current time;
//! 2. queues application messages with [`Session::send`] (which may refuse with
//!    [`SendError::Backpressure`] when a reliable channel's buffer is full: retry later);
//! 3. after each input, send or timer, drains [`Session::poll_transmit`] until it returns
//!    `None`, writing each returned buffer as one datagram / one WebSocket binary message,
//!    and drains [`Session::poll_event`] until it returns `None`;
//! 4. arms one timer at [`Session::poll_timeout`]; when it fires, calls
//!    [`Session::handle_timeout`] and drains again (step 3).
//!
//! [`Session::send`] stamps the message with the time of the latest call that carried a
//! time, so call `handle_timeout(now)` first when the session has been idle.
//!
//! # Delivery policies
//!
//! - [`Policy::Reliable`]: exactly once, in order. Frames are retransmitted on an RTO
//!   computed from the smoothed RTT and its variance (RFC 6298: `srtt + max(G, 4 rttvar)`,
//!   initial 1 s, doubled on every expiry up to a cap, reset by a fresh sample; Karn's rule
//!   for samples), on a selective ack that shows three later frames received, and on a
//!   NACK. Send buffers are bounded and apply back-pressure; receive buffers hold at most a
//!   window of frames ahead.
//! - [`Policy::Fit`]: trajectory samples under the paper's Rule 1. A gap of `N <= n0`
//!   samples is fitted (see [`crate::fit`]) as soon as a sample after it arrives. A longer
//!   gap is NACKed (at most once per RTT per sequence) and later samples are held until the
//!   retransmissions fill it ([`LongGap::Hold`], the paper's behaviour), or until a
//!   deadline after which what can be fitted is fitted and the rest skipped
//!   ([`LongGap::Deadline`]), or it is fitted at once ([`LongGap::Fit`]). Gaps longer than
//!   `max_gap` are never fitted: the receiver resumes from fresh data ([`Event::Skipped`]).
//!   Senders may batch several samples per frame and repeat the previous `redundancy`
//!   samples in every frame (quantized, delta-coded bundles, see [`BUNDLE_KIND`]), and/or
//!   follow every `parity` bundles with an XOR parity frame that rebuilds any one of them
//!   ([`PARITY_KIND`]).
//!   Full buffers drop the oldest samples.
//! - [`Policy::Latest`]: newest wins: an older or duplicate frame is dropped; never
//!   retransmitted; an unsent message is replaced by a newer one.
//!
//! Frames failing validation (CRC, length, version, kind, payload) are counted and
//! reported as [`Event::Corrupt`], never delivered. When a CRC failure claims a channel and
//! sequence inside the receive window of a reliable or NACKing fit channel, the sequence
//! is NACKed at once (the paper's check digit + resend). A slow or lost frame on one
//! channel never delays another channel.
//!
//! Sequence numbers are per channel and do not wrap: a session carries at most `2^32 - 1`
//! frames (reliable, latest) or samples (fit) per channel, 1.5 years of a 90 Hz stream.

mod bundle;
mod parity;

pub use bundle::{BUNDLE_KIND, MAX_BUNDLE_SAMPLES};
pub use parity::{MAX_PARITY_GROUP, PARITY_KIND};

use crate::fit::{FitMethod, Sample};
use crate::frame::{AckFields, FrameView, MAX_PAYLOAD, NO_ACK, field};
use crate::message::{HandFrame, Kind, Message, MotionTarget, Nack, Pose};
use crate::{Frame, FrameError, channel};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet, VecDeque};

/// A point in time, microseconds on the caller's monotonic clock.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize,
)]
pub struct Time(pub u64);

impl Time {
    /// Time zero.
    pub const ZERO: Time = Time(0);
    /// From microseconds.
    pub fn from_us(us: u64) -> Time {
        Time(us)
    }
    /// From milliseconds.
    pub fn from_ms(ms: u64) -> Time {
        Time(ms.saturating_mul(1000))
    }
    /// Microseconds.
    pub fn as_us(self) -> u64 {
        self.0
    }
    /// Seconds as a float.
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 * 1e-6
    }
    /// This time plus `us` microseconds (saturating).
    pub fn plus(self, us: u64) -> Time {
        Time(self.0.saturating_add(us))
    }
    /// Microseconds from `earlier` to `self`, zero when `earlier` is later.
    pub fn since(self, earlier: Time) -> u64 {
        self.0.saturating_sub(earlier.0)
    }
}

/// Configuration of a reliable channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReliableConfig {
    /// Most messages queued or unacknowledged; beyond this `send` applies back-pressure.
    pub max_buffered: usize,
    /// Most frames in flight, and most frames the receiver buffers ahead of a gap. The
    /// selective ack covers 32 frames above the cumulative ack; a larger window works
    /// but frames beyond that range are only acknowledged cumulatively.
    pub window: u32,
}

impl Default for ReliableConfig {
    fn default() -> Self {
        ReliableConfig {
            max_buffered: 1024,
            window: 32,
        }
    }
}

/// What a fit channel does with a gap longer than `n0`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LongGap {
    /// Fit it at once (up to `max_gap`), never NACK.
    Fit,
    /// NACK it and hold later samples until it is filled (the paper's Rule 1). A full
    /// hold buffer (`max_held`) gives up on the gap.
    Hold,
    /// NACK it and hold later samples for at most `after_us`, then fit what can be
    /// fitted and move on. When the RTT estimate exceeds `after_us` a resend cannot
    /// arrive in time, so the gap is fitted at once (the NACK still goes out).
    Deadline {
        /// Longest hold, microseconds.
        after_us: u64,
    },
}

/// Configuration of a gap-fitted channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitConfig {
    /// Longest gap (in samples) fitted without asking for a retransmission.
    pub n0: u32,
    /// How gaps are filled.
    pub method: FitMethod,
    /// What happens to gaps longer than `n0`.
    pub long_gap: LongGap,
    /// Longest gap ever fitted; longer gaps are skipped (resume from fresh data).
    pub max_gap: u32,
    /// Samples per frame (1 = one frame per sample).
    pub batch: u8,
    /// Longest wait for a batch to fill, microseconds.
    pub max_batch_delay_us: u64,
    /// Previous samples repeated in every frame.
    pub redundancy: u8,
    /// Most samples held behind a gap by the receiver, and most samples queued unsent.
    pub max_held: usize,
    /// Sent samples kept for retransmission on NACK.
    pub history: usize,
    /// XOR parity: one parity frame after every `parity` bundles (0 = off, else 2..=16).
    /// Every frame is then a bundle, even of one sample.
    #[serde(default)]
    pub parity: u8,
}

impl FitConfig {
    /// The paper's Rule 1: fit gaps of at most `n0` samples (cubic Hermite), NACK longer
    /// ones and hold later samples until they are filled; one sample per frame.
    pub fn rule1(n0: u32) -> FitConfig {
        FitConfig {
            n0,
            method: FitMethod::Hermite,
            long_gap: LongGap::Hold,
            max_gap: 450,
            batch: 1,
            max_batch_delay_us: 0,
            redundancy: 0,
            max_held: 1024,
            history: 1024,
            parity: 0,
        }
    }

    /// What Farhand uses by default on motion and hand channels: Rule 1 fitting with
    /// cubic Hermite, three samples per frame, each frame repeating the previous six,
    /// long gaps NACKed but held for at most 100 ms (not at all when the RTT is longer), gaps over 2 s skipped.
    pub fn recommended(n0: u32) -> FitConfig {
        FitConfig {
            n0,
            method: FitMethod::Hermite,
            long_gap: LongGap::Deadline { after_us: 100_000 },
            max_gap: 180,
            batch: 3,
            max_batch_delay_us: 40_000,
            redundancy: 6,
            max_held: 512,
            history: 512,
            parity: 0,
        }
    }
}

impl FitConfig {
    /// [`FitConfig::recommended`], with larger batches on a link slower than 200 kb/s so
    /// that a 90 Hz stream and its redundancy stay within the rate: nine samples per
    /// frame, each frame repeating the previous nine.
    pub fn for_link(n0: u32, link: &crate::netsim::LinkParams) -> FitConfig {
        let mut c = FitConfig::recommended(n0);
        if link.rate_bps > 0.0 && link.rate_bps < 200_000.0 {
            c.batch = 9;
            c.redundancy = 9;
            c.max_batch_delay_us = 120_000;
        }
        c
    }
}

impl FitConfig {
    /// What live peers send motion targets with: one target per frame, at once, each
    /// frame repeating the previous three; on a link slower than 200 kb/s,
    /// [`FitConfig::for_link`]'s larger batches instead. Gaps longer than
    /// [`LIVE_MAX_GAP`] samples are skipped, never filled.
    pub fn live_motion(link: &crate::netsim::LinkParams) -> FitConfig {
        if link.rate_bps > 0.0 && link.rate_bps < 200_000.0 {
            return FitConfig {
                max_gap: LIVE_MAX_GAP,
                ..FitConfig::for_link(3, link)
            };
        }
        FitConfig {
            batch: 1,
            max_batch_delay_us: 0,
            redundancy: 3,
            max_gap: LIVE_MAX_GAP,
            ..FitConfig::recommended(3)
        }
    }
}

/// Longest gap, in samples, live peers fill (fitting or retransmission): a third of a
/// second at 90 Hz. Teleoperation has no use for older poses: after a longer outage the
/// robot's dead-man has held it, and it must resume from fresh data rather than replay
/// (or interpolate through) where the hand was during the outage.
pub const LIVE_MAX_GAP: u32 = 30;

/// The delivery policy of a channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[allow(clippy::large_enum_variant)]
pub enum Policy {
    /// Exactly once, in order.
    Reliable(ReliableConfig),
    /// Gap-fitted trajectory samples.
    Fit(FitConfig),
    /// Newest wins.
    Latest,
}

/// Session configuration: the channel map and the retransmission timer bounds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionConfig {
    /// Channel id to policy. Frames on other channels are counted and dropped.
    pub channels: BTreeMap<u8, Policy>,
    /// RTO before the first RTT sample, microseconds (RFC 6298: 1 s).
    pub initial_rto_us: u64,
    /// Smallest RTO, microseconds.
    pub min_rto_us: u64,
    /// Largest RTO (backoff cap), microseconds.
    pub max_rto_us: u64,
    /// Longest delay before a standalone ack of reliable data, microseconds.
    pub ack_delay_us: u64,
}

/// An invalid configuration.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    /// Channel 255 is reserved.
    #[error("channel id 255 is reserved")]
    ReservedChannel,
    /// A numeric setting is out of range.
    #[error("channel {channel}: {what}")]
    OutOfRange {
        /// The channel.
        channel: u8,
        /// What is wrong.
        what: &'static str,
    },
    /// RTO bounds are inconsistent.
    #[error("need 0 < min_rto_us <= initial_rto_us <= max_rto_us")]
    RtoBounds,
}

impl SessionConfig {
    /// The Farhand channel map ([`crate::channel`]): control and command reliable, motion
    /// and hand [`FitConfig::recommended`] with `n0 = 3`, state, stats and viewer
    /// latest-wins.
    pub fn farhand() -> SessionConfig {
        let mut channels = BTreeMap::new();
        channels.insert(
            channel::CONTROL,
            Policy::Reliable(ReliableConfig::default()),
        );
        channels.insert(
            channel::COMMAND,
            Policy::Reliable(ReliableConfig::default()),
        );
        channels.insert(channel::MOTION, Policy::Fit(FitConfig::recommended(3)));
        channels.insert(channel::HAND, Policy::Fit(FitConfig::recommended(3)));
        channels.insert(channel::STATE, Policy::Latest);
        channels.insert(channel::STATS, Policy::Latest);
        channels.insert(channel::VIEWER, Policy::Latest);
        SessionConfig {
            channels,
            initial_rto_us: 1_000_000,
            min_rto_us: 100_000,
            max_rto_us: 10_000_000,
            ack_delay_us: 10_000,
        }
    }

    /// The channel map live peers (server, robot agents, the headset client) run over real
    /// sockets: [`SessionConfig::farhand`] tuned for latency first. Motion targets go out
    /// one per frame as soon as they exist, each frame repeating the previous three
    /// (delta-coded, about 9 bytes each), so one or two lost frames cost nothing; hand
    /// frames (up to 200 bytes with joints) go one per frame without redundancy and rely on
    /// fitting and NACKs; the left hand has its own channel ([`channel::HAND_LEFT`]). A
    /// sender on a slow link raises the batching with [`Session::set_batching`] (see
    /// [`FitConfig::for_link`]).
    pub fn live() -> SessionConfig {
        let motion = FitConfig::live_motion(&crate::netsim::LinkParams::default());
        let hand = FitConfig {
            batch: 1,
            max_batch_delay_us: 0,
            redundancy: 0,
            max_gap: LIVE_MAX_GAP,
            ..FitConfig::recommended(3)
        };
        SessionConfig::farhand()
            .with_channel(channel::MOTION, Policy::Fit(motion))
            .with_channel(channel::HAND, Policy::Fit(hand.clone()))
            .with_channel(channel::HAND_LEFT, Policy::Fit(hand))
    }

    /// This configuration with `channel` set to `policy`.
    pub fn with_channel(mut self, channel: u8, policy: Policy) -> SessionConfig {
        self.channels.insert(channel, policy);
        self
    }

    /// Validates the configuration.
    pub fn check(&self) -> Result<(), ConfigError> {
        if !(self.min_rto_us > 0
            && self.min_rto_us <= self.initial_rto_us
            && self.initial_rto_us <= self.max_rto_us)
        {
            return Err(ConfigError::RtoBounds);
        }
        for (&channel, p) in &self.channels {
            if channel == NO_ACK {
                return Err(ConfigError::ReservedChannel);
            }
            let bad = |what| Err(ConfigError::OutOfRange { channel, what });
            match p {
                Policy::Reliable(r) => {
                    if r.max_buffered == 0 {
                        return bad("max_buffered must be at least 1");
                    }
                    if r.window == 0 || r.window > 4096 {
                        return bad("window must be in 1..=4096");
                    }
                }
                Policy::Fit(f) => {
                    if f.batch == 0 {
                        return bad("batch must be at least 1");
                    }
                    if usize::from(f.batch) + usize::from(f.redundancy) > MAX_BUNDLE_SAMPLES {
                        return bad("batch + redundancy must be at most 64");
                    }
                    if f.history < usize::from(f.redundancy) || f.history > 65_536 {
                        return bad("history must be in redundancy..=65536");
                    }
                    if f.max_held == 0 || f.max_held > 65_536 {
                        return bad("max_held must be in 1..=65536");
                    }
                    if f.parity == 1 || usize::from(f.parity) > MAX_PARITY_GROUP {
                        return bad("parity must be 0 or in 2..=16");
                    }
                    if f.n0 > f.max_gap {
                        return bad("n0 must not exceed max_gap");
                    }
                    if let FitMethod::Ar2(a) = &f.method
                        && a.clone().check().is_err()
                    {
                        return bad("AR(2) coefficients must be finite with a positive period");
                    }
                }
                Policy::Latest => {}
            }
        }
        Ok(())
    }
}

impl Default for SessionConfig {
    fn default() -> Self {
        SessionConfig::farhand()
    }
}

/// What the session reports to the application.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A message received from the peer (reliable: exactly once, in order).
    Message {
        /// Channel id.
        channel: u8,
        /// Sequence within the channel (sample index on fit channels).
        seq: u32,
        /// The message.
        message: Message,
    },
    /// A sample the receiver fitted in a gap (fit channels only), in sequence order with
    /// the received ones.
    Fitted {
        /// Channel id.
        channel: u8,
        /// The missing sample's sequence.
        seq: u32,
        /// The fitted message.
        message: Message,
    },
    /// Samples that will never be delivered (a gap too long to fit, or a stream that
    /// cannot be fitted): the receiver resumed from fresh data.
    Skipped {
        /// Channel id.
        channel: u8,
        /// First missing sequence.
        first: u32,
        /// Number of samples skipped.
        count: u32,
    },
    /// A datagram failed validation and was dropped.
    Corrupt {
        /// Why.
        error: FrameError,
    },
}

/// Why [`Session::send`] refused a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SendError {
    /// The reliable channel's buffer is full: retry after acks arrive.
    #[error("channel {channel} is full ({buffered} messages buffered)")]
    Backpressure {
        /// Channel id.
        channel: u8,
        /// Messages buffered.
        buffered: usize,
    },
    /// No such channel in the configuration.
    #[error("channel {0} is not configured")]
    UnknownChannel(u8),
    /// Acks, NACKs and heartbeats belong to the session.
    #[error("{0:?} messages are generated by the session itself")]
    Reserved(Kind),
}

/// Counters of a session.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    /// Datagrams emitted.
    pub frames_sent: u64,
    /// Bytes emitted (frames only; add 28 per frame for IPv4 + UDP).
    pub bytes_sent: u64,
    /// Datagrams handed to `handle_input`.
    pub frames_received: u64,
    /// Bytes handed to `handle_input`.
    pub bytes_received: u64,
    /// Frames sent again (reliable frames, fit resends).
    pub retransmissions: u64,
    /// Datagrams dropped for a CRC mismatch.
    pub corrupt: u64,
    /// Datagrams dropped for any other validation failure.
    pub invalid: u64,
    /// Frames for channels not in the configuration.
    pub unknown_channel: u64,
    /// Duplicate or too-late frames and samples dropped.
    pub duplicates: u64,
    /// Bundles rebuilt from XOR parity.
    pub fec_recovered: u64,
    /// Latest-wins frames dropped because a newer one was already delivered.
    pub stale: u64,
    /// Messages delivered as received.
    pub delivered: u64,
    /// Samples delivered as fitted.
    pub fitted: u64,
    /// Samples skipped (never delivered).
    pub skipped: u64,
    /// Sample or latest-wins messages dropped from a full send queue.
    pub dropped_send: u64,
    /// Reliable frames dropped beyond the receive window.
    pub beyond_window: u64,
    /// NACK frames sent.
    pub nacks_sent: u64,
    /// NACK frames received.
    pub nacks_received: u64,
    /// Standalone ack frames sent.
    pub acks_sent: u64,
    /// Smoothed RTT, microseconds (0 before the first sample).
    pub srtt_us: u64,
    /// RTT variance, microseconds.
    pub rttvar_us: u64,
    /// Current retransmission timeout, microseconds.
    pub rto_us: u64,
}

#[derive(Debug)]
struct Rtt {
    srtt: Option<u64>,
    rttvar: u64,
    backoff: u32,
    initial: u64,
    min: u64,
    max: u64,
}

impl Rtt {
    fn sample(&mut self, r: u64) {
        match self.srtt {
            None => {
                self.srtt = Some(r);
                self.rttvar = r / 2;
            }
            Some(s) => {
                self.rttvar = (3 * self.rttvar + s.abs_diff(r)) / 4;
                self.srtt = Some((7 * s + r) / 8);
            }
        }
        self.backoff = 0;
    }
    fn rto(&self) -> u64 {
        let base = match self.srtt {
            None => self.initial,
            Some(s) => s + (4 * self.rttvar).max(1_000),
        };
        let base = base.clamp(self.min, self.max);
        base.saturating_mul(1u64 << self.backoff.min(20))
            .min(self.max)
    }
    /// The RTT to rate-limit NACKs and resends with.
    fn rtt(&self) -> u64 {
        self.srtt.map_or(self.initial / 2, |s| s + self.rttvar)
    }
}

#[derive(Debug)]
struct Flight {
    msg: Message,
    last_sent: Time,
    sends: u32,
    retx: bool,
}

#[derive(Debug, Default)]
struct RelTx {
    next_seq: u32,
    queue: VecDeque<Message>,
    inflight: BTreeMap<u32, Flight>,
}

#[derive(Debug, Default)]
struct RelRx {
    next: u32,
    ooo: BTreeMap<u32, Message>,
    ack_dirty: bool,
    ack_due: Option<Time>,
    active: bool,
    nacked: BTreeMap<u32, Time>,
}

#[derive(Debug)]
struct Hist {
    seq: u32,
    msg: Message,
    first_sent: Time,
    last_sent: Time,
    sends: u32,
    rtt_sampled: bool,
}

#[derive(Debug, Default)]
struct FitTx {
    next_seq: u32,
    pending: VecDeque<(u32, Message)>,
    pending_since: Option<Time>,
    history: VecDeque<Hist>,
    resend: BTreeSet<u32>,
    parity_group: Vec<Vec<u8>>,
    parity_ready: Option<Vec<u8>>,
}

#[derive(Debug, Default)]
struct FitRx {
    next: Option<u32>,
    /// Held samples, with the time each arrived.
    buf: BTreeMap<u32, (Message, Time)>,
    hist: VecDeque<(u32, Message)>,
    /// When the samples held behind the open gap started waiting (its deadline's start).
    gap_since: Option<Time>,
    renack_at: Option<Time>,
    nacked: BTreeMap<u32, Time>,
    ack_dirty: bool,
    dirty: bool,
    recent: BTreeMap<u32, Vec<u8>>,
}

impl FitRx {
    /// Keeps a bundle payload for parity recovery; only the newest few are kept.
    fn remember(&mut self, first: u32, payload: Vec<u8>) {
        self.recent.insert(first, payload);
        while self.recent.len() > 4 * MAX_PARITY_GROUP {
            self.recent.pop_first();
        }
    }
}

#[derive(Debug, Default)]
struct LatestTx {
    next_seq: u32,
    pending: Option<Message>,
    sent: VecDeque<(u32, Time)>,
}

#[derive(Debug, Default)]
struct LatestRx {
    highest: Option<u32>,
    ack_dirty: bool,
}

#[derive(Debug)]
enum Chan {
    Reliable {
        cfg: ReliableConfig,
        tx: RelTx,
        rx: RelRx,
    },
    Fit {
        cfg: Box<FitConfig>,
        tx: FitTx,
        rx: FitRx,
    },
    Latest {
        tx: LatestTx,
        rx: LatestRx,
    },
}

/// One end of a Farhand connection. See the [module documentation](self) for the
/// calling contract.
#[derive(Debug)]
pub struct Session {
    ids: Vec<u8>,
    chans: Vec<Chan>,
    index: [u8; 256],
    rtt: Rtt,
    ack_delay: u64,
    events: VecDeque<Event>,
    nacks: VecDeque<(u8, Vec<u32>)>,
    now: Time,
    last_input: Option<Time>,
    stats: Stats,
    ack_rr: usize,
    tx_rr: usize,
}

const NONE: u8 = 0xFF;
/// Largest sample sequence a fit channel accepts.
const MAX_SAMPLE_SEQ: u32 = u32::MAX - 0x0010_0000;

fn ts32(now: Time) -> u32 {
    (now.0 & 0xFFFF_FFFF) as u32
}

fn emit_raw(
    kind: u8,
    channel: u8,
    seq: u32,
    now: Time,
    ack: Option<AckFields>,
    payload: &[u8],
) -> Vec<u8> {
    let mut out = vec![0u8; field::HEADER_LEN];
    out[field::MAGIC].copy_from_slice(&crate::frame::MAGIC);
    out[field::VERSION] = crate::frame::VERSION;
    out[field::KIND] = kind;
    out[field::CHANNEL] = channel;
    let a = ack.unwrap_or_default();
    out[field::ACK_CHANNEL] = if ack.is_some() { a.channel } else { NO_ACK };
    out[field::SEQ].copy_from_slice(&seq.to_le_bytes());
    out[field::TIMESTAMP].copy_from_slice(&ts32(now).to_le_bytes());
    out[field::ACK].copy_from_slice(&a.cumulative.to_le_bytes());
    out[field::ACK_BITS].copy_from_slice(&a.bits.to_le_bytes());
    out[field::LEN].copy_from_slice(&(payload.len() as u16).to_le_bytes());
    out.extend_from_slice(payload);
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

fn to_sample(m: &Message) -> Option<Sample> {
    let (t, pose, g) = match m {
        Message::MotionTarget(m) => (m.time_us, m.pose, m.gripper),
        Message::HandFrame(h) => (h.time_us, h.palm, h.confidence),
        _ => return None,
    };
    Some(Sample {
        t: t as f64 * 1e-6,
        p: pose.position.map(f64::from),
        q: pose.orientation.map(f64::from),
        g: f64::from(g),
    })
}

fn from_sample(template: &Message, s: &Sample) -> Option<Message> {
    let pose = Pose {
        position: s.p.map(|v| v as f32),
        orientation: crate::wire::normalize_quat(s.q.map(|v| v as f32)),
    };
    let time_us = (s.t * 1e6).round().max(0.0) as u64;
    match template {
        Message::MotionTarget(_) => Some(Message::MotionTarget(MotionTarget {
            time_us,
            pose,
            gripper: s.g.clamp(0.0, 1.0) as f32,
        })),
        Message::HandFrame(h) => {
            let d = [0, 1, 2].map(|i| pose.position[i] - h.palm.position[i]);
            Some(Message::HandFrame(HandFrame {
                hand: h.hand,
                time_us,
                confidence: s.g.clamp(0.0, 1.0) as f32,
                palm: pose,
                joints: h
                    .joints
                    .as_ref()
                    .map(|j| Box::new(j.map(|p| [0, 1, 2].map(|i| p[i] + d[i])))),
            }))
        }
        _ => None,
    }
}

/// Decodes one datagram into its channel and the `(sequence, message)` pairs it carries:
/// one for a plain frame, one per sample for a bundle. For tools and tests that watch a
/// link; sessions do this internally.
pub fn decode_datagram(bytes: &[u8]) -> Result<(u8, Vec<(u32, Message)>), FrameError> {
    let view = FrameView::new_checked(bytes)?;
    if view.kind_byte() == PARITY_KIND {
        return Ok((view.channel(), Vec::new()));
    }
    if view.kind_byte() == BUNDLE_KIND {
        let (first, samples) =
            bundle::decode(view.payload()).map_err(|_| FrameError::UnknownKind(BUNDLE_KIND))?;
        let v = samples
            .into_iter()
            .enumerate()
            .map(|(k, m)| (first + k as u32, m))
            .collect();
        return Ok((view.channel(), v));
    }
    let f = Frame::parse(&view)?;
    Ok((f.channel, vec![(f.seq, f.message)]))
}

impl Session {
    /// A session with the given configuration.
    pub fn new(cfg: SessionConfig) -> Result<Session, ConfigError> {
        cfg.check()?;
        let mut index = [NONE; 256];
        let mut ids = Vec::new();
        let mut chans = Vec::new();
        for (id, p) in cfg.channels {
            index[usize::from(id)] = chans.len() as u8;
            ids.push(id);
            chans.push(match p {
                Policy::Reliable(cfg) => Chan::Reliable {
                    cfg,
                    tx: RelTx::default(),
                    rx: RelRx::default(),
                },
                Policy::Fit(cfg) => Chan::Fit {
                    cfg: Box::new(cfg),
                    tx: FitTx::default(),
                    rx: FitRx::default(),
                },
                Policy::Latest => Chan::Latest {
                    tx: LatestTx::default(),
                    rx: LatestRx::default(),
                },
            });
        }
        Ok(Session {
            ids,
            chans,
            index,
            rtt: Rtt {
                srtt: None,
                rttvar: 0,
                backoff: 0,
                initial: cfg.initial_rto_us,
                min: cfg.min_rto_us,
                max: cfg.max_rto_us,
            },
            ack_delay: cfg.ack_delay_us,
            events: VecDeque::new(),
            nacks: VecDeque::new(),
            now: Time::ZERO,
            last_input: None,
            stats: Stats::default(),
            ack_rr: 0,
            tx_rr: 0,
        })
    }

    /// The counters.
    pub fn stats(&self) -> Stats {
        let mut s = self.stats.clone();
        s.srtt_us = self.rtt.srtt.unwrap_or(0);
        s.rttvar_us = self.rtt.rttvar;
        s.rto_us = self.rtt.rto();
        s
    }

    /// Smoothed RTT in microseconds, once measured.
    pub fn srtt_us(&self) -> Option<u64> {
        self.rtt.srtt
    }

    /// The latest time the session was given.
    pub fn now(&self) -> Time {
        self.now
    }

    /// When the last datagram arrived (valid or not), for idle timeouts.
    pub fn last_input(&self) -> Option<Time> {
        self.last_input
    }

    /// The counters as a [`LinkStats`](crate::message::LinkStats) message for the stats
    /// channel. `loss` is the fraction of fit samples that did not arrive as sent (fitted
    /// or skipped); `wire_bps` is the caller's measurement over its reporting interval.
    pub fn link_stats(&self, wire_bps: f32) -> crate::message::LinkStats {
        let s = &self.stats;
        let missing = s.fitted + s.skipped;
        let total = missing + s.delivered;
        crate::message::LinkStats {
            rtt_ms: self.rtt.srtt.map_or(0.0, |r| r as f32 / 1000.0),
            loss: if total > 0 {
                missing as f32 / total as f32
            } else {
                0.0
            },
            wire_bps,
            fitted: u32::try_from(s.fitted).unwrap_or(u32::MAX),
            retransmitted: u32::try_from(s.retransmissions).unwrap_or(u32::MAX),
            corrupt: u32::try_from(s.corrupt).unwrap_or(u32::MAX),
            host_delay_ms: 0.0,
        }
    }

    fn chan_index(&self, channel: u8) -> Option<usize> {
        let i = self.index[usize::from(channel)];
        (i != NONE).then_some(usize::from(i))
    }

    /// Messages buffered (queued or unacknowledged) on a channel.
    pub fn buffered(&self, channel: u8) -> usize {
        match self.chan_index(channel).map(|i| &self.chans[i]) {
            Some(Chan::Reliable { tx, .. }) => tx.queue.len() + tx.inflight.len(),
            Some(Chan::Fit { tx, .. }) => tx.pending.len(),
            Some(Chan::Latest { tx, .. }) => usize::from(tx.pending.is_some()),
            None => 0,
        }
    }

    /// Queues `message` on `channel`.
    pub fn send(&mut self, channel: u8, message: Message) -> Result<(), SendError> {
        let kind = message.kind();
        if matches!(kind, Kind::Ack | Kind::Nack | Kind::Heartbeat) {
            return Err(SendError::Reserved(kind));
        }
        let i = self
            .chan_index(channel)
            .ok_or(SendError::UnknownChannel(channel))?;
        let now = self.now;
        match &mut self.chans[i] {
            Chan::Reliable { cfg, tx, .. } => {
                let buffered = tx.queue.len() + tx.inflight.len();
                if buffered >= cfg.max_buffered {
                    return Err(SendError::Backpressure { channel, buffered });
                }
                tx.queue.push_back(message);
            }
            Chan::Fit { cfg, tx, .. } => {
                if tx.pending.len() >= cfg.max_held {
                    tx.pending.pop_front();
                    self.stats.dropped_send += 1;
                }
                let seq = tx.next_seq;
                tx.next_seq = tx.next_seq.saturating_add(1);
                tx.pending.push_back((seq, message));
                tx.pending_since.get_or_insert(now);
            }
            Chan::Latest { tx, .. } => {
                if tx.pending.replace(message).is_some() {
                    self.stats.dropped_send += 1;
                }
            }
        }
        Ok(())
    }

    /// Changes how a fit channel batches what it sends: samples per frame, longest wait
    /// for a batch, and previous samples repeated per frame. Only the sending side uses
    /// these, so the peer needs no change; the receive side of the channel is untouched.
    pub fn set_batching(
        &mut self,
        channel: u8,
        batch: u8,
        max_batch_delay_us: u64,
        redundancy: u8,
    ) -> Result<(), ConfigError> {
        let bad = |what| ConfigError::OutOfRange { channel, what };
        let i = self
            .chan_index(channel)
            .ok_or(bad("not a configured channel"))?;
        let Chan::Fit { cfg, .. } = &mut self.chans[i] else {
            return Err(bad("not a fit channel"));
        };
        if batch == 0 {
            return Err(bad("batch must be at least 1"));
        }
        if usize::from(batch) + usize::from(redundancy) > MAX_BUNDLE_SAMPLES {
            return Err(bad("batch + redundancy must be at most 64"));
        }
        if cfg.history < usize::from(redundancy) {
            return Err(bad("history must be in redundancy..=65536"));
        }
        cfg.batch = batch;
        cfg.max_batch_delay_us = max_batch_delay_us;
        cfg.redundancy = redundancy;
        Ok(())
    }

    /// Advances timers to `now` (retransmission timeouts, hold deadlines, NACK repeats).
    pub fn handle_timeout(&mut self, now: Time) {
        self.advance(now);
    }

    fn advance(&mut self, now: Time) {
        if now > self.now {
            self.now = now;
        }
        let now = self.now;
        let rto = self.rtt.rto();
        let mut expired = false;
        for c in &mut self.chans {
            if let Chan::Reliable { tx, .. } = c {
                for f in tx.inflight.values_mut() {
                    if !f.retx && f.last_sent.plus(rto) <= now {
                        f.retx = true;
                        expired = true;
                    }
                }
            }
        }
        if expired {
            self.rtt.backoff = self.rtt.backoff.saturating_add(1);
        }
        for i in 0..self.chans.len() {
            let due = match &self.chans[i] {
                Chan::Fit { cfg, rx, .. } => {
                    rx.dirty
                        || rx.renack_at.is_some_and(|t| t <= now)
                        || match (cfg.long_gap, rx.gap_since) {
                            (LongGap::Deadline { after_us }, Some(since)) => {
                                since.plus(after_us) <= now
                            }
                            _ => false,
                        }
                }
                _ => false,
            };
            if due {
                self.process_fit(i);
            }
        }
    }

    /// The next time [`Session::handle_timeout`] must be called, if any timer is armed.
    pub fn poll_timeout(&self) -> Option<Time> {
        let rto = self.rtt.rto();
        let mut best: Option<Time> = None;
        let mut at = |t: Time| best = Some(best.map_or(t, |b| b.min(t)));
        for c in &self.chans {
            match c {
                Chan::Reliable { tx, rx, .. } => {
                    if let Some(t) = tx
                        .inflight
                        .values()
                        .filter(|f| !f.retx)
                        .map(|f| f.last_sent.plus(rto))
                        .min()
                    {
                        at(t);
                    }
                    if let Some(t) = rx.ack_due {
                        at(t);
                    }
                }
                Chan::Fit { cfg, tx, rx } => {
                    if let Some(s) = tx.pending_since {
                        at(s.plus(cfg.max_batch_delay_us));
                    }
                    if let Some(since) = rx.gap_since {
                        if let LongGap::Deadline { after_us } = cfg.long_gap {
                            at(since.plus(after_us));
                        }
                        if let Some(t) = rx.renack_at {
                            at(t);
                        }
                    }
                }
                Chan::Latest { .. } => {}
            }
        }
        best
    }

    /// The next event, if any.
    pub fn poll_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    /// Handles one received datagram.
    pub fn handle_input(&mut self, now: Time, bytes: &[u8]) {
        self.advance(now);
        self.last_input = Some(self.now);
        self.stats.frames_received += 1;
        self.stats.bytes_received += bytes.len() as u64;
        let view = match FrameView::new_checked(bytes) {
            Ok(v) => v,
            Err(error) => {
                if let FrameError::CrcMismatch { channel, seq, .. } = error {
                    self.stats.corrupt += 1;
                    self.nack_corrupt(channel, seq);
                } else {
                    self.stats.invalid += 1;
                }
                self.events.push_back(Event::Corrupt { error });
                return;
            }
        };
        if let Some(ack) = view.ack() {
            self.on_ack(ack);
        }
        let channel = view.channel();
        let seq = view.seq();
        if view.kind_byte() == BUNDLE_KIND {
            match bundle::decode(view.payload()) {
                Ok((first, samples)) => {
                    if let Some(i) = self.chan_index(channel)
                        && matches!(self.chans[i], Chan::Fit { .. })
                    {
                        if let Chan::Fit { cfg, rx, .. } = &mut self.chans[i]
                            && cfg.parity > 0
                        {
                            rx.remember(first, view.payload().to_vec());
                        }
                        for (k, m) in samples.into_iter().enumerate() {
                            self.on_sample(i, first + k as u32, m);
                        }
                        self.process_fit(i);
                        return;
                    }
                    self.stats.unknown_channel += 1;
                }
                Err(reason) => {
                    self.stats.invalid += 1;
                    let error = match view.payload().get(5).and_then(|b| Kind::from_u8(*b)) {
                        Some(kind) => FrameError::MalformedPayload { kind, reason },
                        None => FrameError::UnknownKind(BUNDLE_KIND),
                    };
                    self.events.push_back(Event::Corrupt { error });
                }
            }
            return;
        }
        if view.kind_byte() == PARITY_KIND {
            self.on_parity(channel, view.payload());
            return;
        }
        let frame = match Frame::parse(&view) {
            Ok(f) => f,
            Err(error) => {
                self.stats.invalid += 1;
                self.events.push_back(Event::Corrupt { error });
                return;
            }
        };
        match frame.message {
            Message::Ack | Message::Heartbeat => {}
            Message::Nack(n) => {
                self.stats.nacks_received += 1;
                self.on_nack(&n);
            }
            message => self.on_data(channel, seq, message),
        }
    }

    fn on_parity(&mut self, channel: u8, payload: &[u8]) {
        let p = match parity::decode(payload) {
            Ok(p) => p,
            Err(reason) => {
                self.stats.invalid += 1;
                self.events.push_back(Event::Corrupt {
                    error: FrameError::MalformedPayload {
                        kind: Kind::Nack,
                        reason,
                    },
                });
                return;
            }
        };
        let Some(i) = self.chan_index(channel) else {
            self.stats.unknown_channel += 1;
            return;
        };
        let Chan::Fit { cfg, rx, .. } = &mut self.chans[i] else {
            self.stats.unknown_channel += 1;
            return;
        };
        // A channel without parity keeps no bundles to rebuild from: its sender never
        // sends parity, and one that does gets nothing from it.
        if cfg.parity == 0 {
            self.stats.unknown_channel += 1;
            return;
        }
        // Nothing to do when every member arrived.
        if p.members.iter().all(|(s, _)| rx.recent.contains_key(s)) {
            return;
        }
        let next = rx.next.unwrap_or(0);
        let recent = &rx.recent;
        let Some(bytes) = parity::recover(&p, |s, len| {
            recent.get(&s).filter(|b| b.len() == len).map(Vec::as_slice)
        }) else {
            return;
        };
        let Ok((first, samples)) = bundle::decode(&bytes) else {
            self.stats.invalid += 1;
            return;
        };
        if u64::from(first) + samples.len() as u64 <= u64::from(next) {
            // Too late: that part of the stream was already delivered or fitted.
            return;
        }
        rx.remember(first, bytes);
        self.stats.fec_recovered += 1;
        for (k, m) in samples.into_iter().enumerate() {
            self.on_sample(i, first + k as u32, m);
        }
        self.process_fit(i);
    }

    fn on_data(&mut self, channel: u8, seq: u32, message: Message) {
        let Some(i) = self.chan_index(channel) else {
            self.stats.unknown_channel += 1;
            return;
        };
        let now = self.now;
        let ack_delay = self.ack_delay;
        match &mut self.chans[i] {
            Chan::Reliable { cfg, rx, .. } => {
                rx.active = true;
                rx.ack_dirty = true;
                if seq < rx.next || rx.ooo.contains_key(&seq) {
                    self.stats.duplicates += 1;
                    rx.ack_due = Some(now);
                    return;
                }
                if u64::from(seq) >= u64::from(rx.next) + u64::from(cfg.window) {
                    self.stats.beyond_window += 1;
                    return;
                }
                let in_order = seq == rx.next;
                rx.ooo.insert(seq, message);
                while let Some(m) = rx.ooo.remove(&rx.next) {
                    self.events.push_back(Event::Message {
                        channel,
                        seq: rx.next,
                        message: m,
                    });
                    self.stats.delivered += 1;
                    rx.next = rx.next.saturating_add(1);
                }
                let n = rx.next;
                rx.nacked.retain(|s, _| *s >= n);
                let due = if in_order && rx.ooo.is_empty() {
                    now.plus(ack_delay)
                } else {
                    now
                };
                rx.ack_due = Some(rx.ack_due.map_or(due, |d| d.min(due)));
            }
            Chan::Fit { .. } => {
                self.on_sample(i, seq, message);
                self.process_fit(i);
            }
            Chan::Latest { rx, .. } => {
                rx.ack_dirty = true;
                if rx.highest.is_none_or(|h| seq > h) {
                    rx.highest = Some(seq);
                    self.stats.delivered += 1;
                    self.events.push_back(Event::Message {
                        channel,
                        seq,
                        message,
                    });
                } else {
                    self.stats.stale += 1;
                }
            }
        }
    }

    fn on_sample(&mut self, i: usize, seq: u32, m: Message) {
        let now = self.now;
        let Chan::Fit { rx, .. } = &mut self.chans[i] else {
            return;
        };
        if seq > MAX_SAMPLE_SEQ {
            // Only a broken or hostile peer gets here; keep the arithmetic far from wrapping.
            self.stats.invalid += 1;
            return;
        }
        rx.ack_dirty = true;
        rx.dirty = true;
        let next = *rx.next.get_or_insert(seq);
        if seq < next || rx.buf.contains_key(&seq) {
            self.stats.duplicates += 1;
            return;
        }
        rx.buf.insert(seq, (m, now));
    }

    fn process_fit(&mut self, i: usize) {
        let now = self.now;
        let rtt = self.rtt.rtt();
        let channel = self.ids[i];
        let Chan::Fit { cfg, rx, .. } = &mut self.chans[i] else {
            return;
        };
        let Some(mut next) = rx.next else { return };
        rx.renack_at = None;
        rx.dirty = false;
        loop {
            if let Some((m, _)) = rx.buf.remove(&next) {
                rx.hist.push_back((next, m.clone()));
                if rx.hist.len() > 3 {
                    rx.hist.pop_front();
                }
                self.events.push_back(Event::Message {
                    channel,
                    seq: next,
                    message: m,
                });
                self.stats.delivered += 1;
                next += 1;
                rx.gap_since = None;
                continue;
            }
            let Some(&b) = rx.buf.keys().next() else {
                break;
            };
            let n = b - next;
            // The deadline runs from the arrival of the oldest sample held behind the gap:
            // a gap found while an earlier one was still open has had its samples waiting
            // since then, and none may wait longer than the deadline.
            let since = rx.buf.values().map(|(_, t)| *t).min().unwrap_or(now);
            // With XOR parity on a deadline, a gap waits (up to the deadline) for the
            // parity frame that can rebuild it, even when it is short enough to fit.
            let deadline_passed = match cfg.long_gap {
                LongGap::Deadline { after_us } => since.plus(after_us) <= now,
                _ => true,
            };
            let parity_wait = cfg.parity > 0
                && matches!(cfg.long_gap, LongGap::Deadline { .. })
                && !deadline_passed;
            let resolve = (n <= cfg.n0 && !parity_wait)
                || n > cfg.max_gap
                || rx.buf.len() > cfg.max_held
                || match cfg.long_gap {
                    LongGap::Fit => true,
                    LongGap::Hold => false,
                    // A resend cannot beat the deadline when the RTT exceeds it: fit now
                    // (unless parity may still rebuild the gap).
                    LongGap::Deadline { after_us } => {
                        deadline_passed || (rtt > after_us && cfg.parity == 0)
                    }
                };
            if resolve {
                Self::fill_gap(cfg, rx, channel, next, b, &mut self.events, &mut self.stats);
                next = b;
                rx.gap_since = None;
                continue;
            }
            rx.gap_since = Some(since);
            if n <= cfg.n0 {
                // Short gap held only for parity: no NACK.
                break;
            }
            // NACK every missing sample up to the newest held one (not only the first
            // gap), so that gaps recover in parallel, each at most once per RTT.
            let last = rx.buf.keys().next_back().copied().unwrap_or(b);
            // Bounded scan: never further than the hold buffer could reach.
            let last = last.min(next.saturating_add(cfg.max_held as u32 + 64));
            let mut seqs = Vec::new();
            let mut renack: Option<Time> = None;
            for s in next..last {
                if seqs.len() >= 2 * crate::message::MAX_NACKS {
                    break;
                }
                if rx.buf.contains_key(&s) {
                    continue;
                }
                match rx.nacked.get(&s) {
                    Some(t) if t.plus(rtt) > now => {
                        let at = t.plus(rtt);
                        renack = Some(renack.map_or(at, |r| r.min(at)));
                    }
                    _ => {
                        rx.nacked.insert(s, now);
                        seqs.push(s);
                    }
                }
            }
            if !seqs.is_empty() {
                let at = now.plus(rtt);
                renack = Some(renack.map_or(at, |r| r.min(at)));
            }
            for chunk in seqs.chunks(crate::message::MAX_NACKS) {
                self.nacks.push_back((channel, chunk.to_vec()));
            }
            rx.renack_at = renack;
            break;
        }
        rx.next = Some(next);
        rx.nacked.retain(|s, _| *s >= next);
    }

    fn fill_gap(
        cfg: &FitConfig,
        rx: &mut FitRx,
        channel: u8,
        a: u32,
        b: u32,
        events: &mut VecDeque<Event>,
        stats: &mut Stats,
    ) {
        let n = b - a;
        let before: Vec<Sample> = rx.hist.iter().filter_map(|(_, m)| to_sample(m)).collect();
        let after_msgs: Vec<&Message> = rx.buf.range(b..).take(2).map(|(_, (m, _))| m).collect();
        let after: Vec<Sample> = after_msgs.iter().filter_map(|m| to_sample(m)).collect();
        let template = rx
            .hist
            .back()
            .map(|(_, m)| m)
            .or(after_msgs.first().copied());
        let fittable = n <= cfg.max_gap
            && template.is_some_and(|t| to_sample(t).is_some())
            && (before.len() == rx.hist.len() && after.len() == after_msgs.len())
            && !(before.is_empty() && after.is_empty());
        if !fittable {
            events.push_back(Event::Skipped {
                channel,
                first: a,
                count: n,
            });
            stats.skipped += u64::from(n);
            return;
        }
        let Some(template) = template.cloned() else {
            return;
        };
        // Sample times from the sequence numbers, interpolated between the neighbours.
        let last = rx
            .hist
            .back()
            .map(|(s, _)| *s)
            .zip(before.last().map(|s| s.t));
        let first_after = after.first().map(|s| (b, s.t));
        let period = if before.len() >= 2 {
            let (s1, s0) = (rx.hist[rx.hist.len() - 1].0, rx.hist[rx.hist.len() - 2].0);
            (before[before.len() - 1].t - before[before.len() - 2].t) / f64::from((s1 - s0).max(1))
        } else {
            0.0
        };
        let times: Vec<f64> = (a..b)
            .map(|s| match (last, first_after) {
                (Some((sa, ta)), Some((sb, tb))) => {
                    ta + (tb - ta) * f64::from(s - sa) / f64::from((sb - sa).max(1))
                }
                (Some((sa, ta)), None) => ta + period * f64::from(s - sa),
                (None, Some((_, tb))) => tb,
                (None, None) => 0.0,
            })
            .collect();
        let mut out = Vec::with_capacity(times.len());
        cfg.method.fitter().fill(&before, &after, &times, &mut out);
        for (k, s) in out.iter().enumerate() {
            let seq = a + k as u32;
            if let Some(m) = from_sample(&template, s) {
                rx.hist.push_back((seq, m.clone()));
                if rx.hist.len() > 3 {
                    rx.hist.pop_front();
                }
                events.push_back(Event::Fitted {
                    channel,
                    seq,
                    message: m,
                });
                stats.fitted += 1;
            }
        }
    }

    fn nack_corrupt(&mut self, channel: u8, seq: u32) {
        let Some(i) = self.chan_index(channel) else {
            return;
        };
        let now = self.now;
        let rtt = self.rtt.rtt();
        let plausible = match &mut self.chans[i] {
            Chan::Reliable { cfg, rx, .. } => {
                let ok = seq >= rx.next
                    && u64::from(seq) < u64::from(rx.next) + u64::from(cfg.window)
                    && !rx.ooo.contains_key(&seq)
                    && rx.nacked.get(&seq).is_none_or(|t| t.plus(rtt) <= now);
                if ok {
                    rx.nacked.insert(seq, now);
                }
                ok
            }
            Chan::Fit { cfg, rx, .. } => {
                let window = cfg.max_held as u64 + 64;
                let ok = cfg.long_gap != LongGap::Fit
                    && rx
                        .next
                        .is_some_and(|n| seq >= n && u64::from(seq) < u64::from(n) + window)
                    && !rx.buf.contains_key(&seq)
                    && rx.nacked.get(&seq).is_none_or(|t| t.plus(rtt) <= now);
                if ok {
                    rx.nacked.insert(seq, now);
                }
                ok
            }
            Chan::Latest { .. } => false,
        };
        if plausible {
            self.nacks.push_back((channel, vec![seq]));
        }
    }

    fn on_nack(&mut self, n: &Nack) {
        let Some(i) = self.chan_index(n.channel) else {
            return;
        };
        let now = self.now;
        let half = self.rtt.rtt() / 2;
        match &mut self.chans[i] {
            Chan::Reliable { tx, .. } => {
                for s in &n.seqs {
                    if let Some(f) = tx.inflight.get_mut(s)
                        && f.last_sent.plus(half) <= now
                    {
                        f.retx = true;
                    }
                }
            }
            Chan::Fit { tx, .. } => {
                let Some(front) = tx.history.front().map(|h| h.seq) else {
                    return;
                };
                for &s in &n.seqs {
                    let Some(k) = s.checked_sub(front) else {
                        continue;
                    };
                    if let Some(h) = tx.history.get(k as usize)
                        && h.seq == s
                        && h.last_sent.plus(half) <= now
                    {
                        tx.resend.insert(s);
                    }
                }
            }
            Chan::Latest { .. } => {}
        }
    }

    fn on_ack(&mut self, ack: AckFields) {
        let Some(i) = self.chan_index(ack.channel) else {
            return;
        };
        let now = self.now;
        let mut sample = None;
        match &mut self.chans[i] {
            Chan::Reliable { tx, .. } => {
                // An ack of a frame never sent is no ack: believed, it would drop frames
                // the peer may never have received (TCP drops such acks too).
                if ack.cumulative > tx.next_seq {
                    return;
                }
                // RTT sample (Karn): only from the newest frame this ack covers, and only
                // if it was sent once, so a frame stuck behind a gap never inflates it.
                let newest = (0..32u32)
                    .rev()
                    .find(|b| ack.bits >> b & 1 == 1)
                    .map(|b| ack.cumulative.saturating_add(1 + b))
                    .or(ack.cumulative.checked_sub(1));
                if let Some(f) = newest.and_then(|s| tx.inflight.get(&s))
                    && f.sends == 1
                {
                    sample = Some(now.since(f.last_sent));
                }
                let done: Vec<u32> = tx
                    .inflight
                    .range(..ack.cumulative)
                    .map(|(s, _)| *s)
                    .collect();
                for s in done {
                    tx.inflight.remove(&s);
                }
                let mut highest = None;
                for b in 0..32u32 {
                    let s = ack.cumulative.saturating_add(1 + b);
                    if ack.bits >> b & 1 == 1 && s < tx.next_seq {
                        highest = Some(s);
                        tx.inflight.remove(&s);
                    }
                }
                // Fast retransmit: three later frames arrived, and none resent for an RTT.
                if let Some(h) = highest {
                    let srtt = self.rtt.srtt.unwrap_or(self.rtt.initial);
                    for (s, f) in tx.inflight.range_mut(..h.saturating_sub(2)) {
                        let _ = s;
                        if !f.retx && f.last_sent.plus(srtt) <= now {
                            f.retx = true;
                        }
                    }
                }
            }
            Chan::Fit { tx, .. } => {
                let newest = (0..32u32)
                    .rev()
                    .find(|b| ack.bits >> b & 1 == 1)
                    .map(|b| ack.cumulative.saturating_add(1 + b))
                    .or(ack.cumulative.checked_sub(1));
                if let (Some(s), Some(front)) = (newest, tx.history.front().map(|h| h.seq))
                    && let Some(h) = s
                        .checked_sub(front)
                        .and_then(|k| tx.history.get_mut(k as usize))
                    && h.seq == s
                    && h.sends == 1
                    && !h.rtt_sampled
                {
                    h.rtt_sampled = true;
                    sample = Some(now.since(h.first_sent));
                }
            }
            Chan::Latest { tx, .. } => {
                if let Some(s) = ack.cumulative.checked_sub(1)
                    && let Some(pos) = tx.sent.iter().position(|(q, _)| *q == s)
                {
                    sample = Some(now.since(tx.sent[pos].1));
                    tx.sent.drain(..=pos);
                }
            }
        }
        if let Some(r) = sample {
            self.rtt.sample(r);
        }
    }

    fn pick_ack(&mut self) -> Option<AckFields> {
        let n = self.chans.len();
        for pass in 0..3 {
            for k in 0..n {
                let i = (self.ack_rr + k) % n;
                let ok = match &self.chans[i] {
                    Chan::Reliable { rx, .. } => match pass {
                        0 | 1 => rx.ack_dirty,
                        _ => rx.active,
                    },
                    Chan::Fit { rx, .. } => pass == 1 && rx.ack_dirty,
                    Chan::Latest { rx, .. } => pass == 1 && rx.ack_dirty,
                };
                if !ok {
                    continue;
                }
                self.ack_rr = (i + 1) % n;
                let channel = self.ids[i];
                return Some(match &mut self.chans[i] {
                    Chan::Reliable { rx, .. } => {
                        rx.ack_dirty = false;
                        rx.ack_due = None;
                        let mut bits = 0u32;
                        for s in rx
                            .ooo
                            .range(rx.next + 1..rx.next.saturating_add(33))
                            .map(|(s, _)| *s)
                        {
                            bits |= 1 << (s - rx.next - 1);
                        }
                        AckFields {
                            channel,
                            cumulative: rx.next,
                            bits,
                        }
                    }
                    Chan::Fit { rx, .. } => {
                        rx.ack_dirty = false;
                        let cum = rx.next.unwrap_or(0);
                        let mut bits = 0u32;
                        for s in rx
                            .buf
                            .range(cum + 1..cum.saturating_add(33))
                            .map(|(s, _)| *s)
                        {
                            bits |= 1 << (s - cum - 1);
                        }
                        AckFields {
                            channel,
                            cumulative: cum,
                            bits,
                        }
                    }
                    Chan::Latest { rx, .. } => {
                        rx.ack_dirty = false;
                        AckFields {
                            channel,
                            cumulative: rx.highest.map_or(0, |h| h.saturating_add(1)),
                            bits: 0,
                        }
                    }
                });
            }
        }
        None
    }

    fn finish(&mut self, bytes: Vec<u8>) -> Option<Vec<u8>> {
        self.stats.frames_sent += 1;
        self.stats.bytes_sent += bytes.len() as u64;
        Some(bytes)
    }

    fn frame(&mut self, channel: u8, seq: u32, message: Message) -> Vec<u8> {
        let ack = self.pick_ack();
        let f = Frame {
            channel,
            seq,
            timestamp_us: ts32(self.now),
            ack,
            message,
        };
        f.to_bytes()
    }

    /// The next datagram to send, if any.
    pub fn poll_transmit(&mut self, now: Time) -> Option<Vec<u8>> {
        self.advance(now);
        let now = self.now;
        // 1. NACKs.
        if let Some((channel, seqs)) = self.nacks.pop_front() {
            self.stats.nacks_sent += 1;
            let b = self.frame(channel, 0, Message::Nack(Nack { channel, seqs }));
            return self.finish(b);
        }
        // 2. Reliable retransmissions and fit resends.
        for i in 0..self.chans.len() {
            let channel = self.ids[i];
            match &mut self.chans[i] {
                Chan::Reliable { tx, .. } => {
                    let Some((&seq, f)) = tx.inflight.iter_mut().find(|(_, f)| f.retx) else {
                        continue;
                    };
                    f.retx = false;
                    f.sends += 1;
                    f.last_sent = now;
                    let m = f.msg.clone();
                    self.stats.retransmissions += 1;
                    let b = self.frame(channel, seq, m);
                    return self.finish(b);
                }
                Chan::Fit { .. } => {
                    if let Some(b) = self.fit_resend(i) {
                        self.stats.retransmissions += 1;
                        return self.finish(b);
                    }
                }
                Chan::Latest { .. } => {}
            }
        }
        // 3. New data, round-robin over channels.
        let n = self.chans.len();
        for k in 0..n {
            let i = (self.tx_rr + k) % n;
            let channel = self.ids[i];
            let out = match &mut self.chans[i] {
                Chan::Reliable { cfg, tx, .. } => {
                    let base = tx.inflight.keys().next().copied().unwrap_or(tx.next_seq);
                    if tx.queue.is_empty() || tx.next_seq - base >= cfg.window {
                        None
                    } else {
                        let m = tx.queue.pop_front()?;
                        let seq = tx.next_seq;
                        tx.next_seq += 1;
                        tx.inflight.insert(
                            seq,
                            Flight {
                                msg: m.clone(),
                                last_sent: now,
                                sends: 1,
                                retx: false,
                            },
                        );
                        Some(self.frame(channel, seq, m))
                    }
                }
                Chan::Fit { .. } => self.fit_new(i),
                Chan::Latest { tx, .. } => match tx.pending.take() {
                    None => None,
                    Some(m) => {
                        let seq = tx.next_seq;
                        tx.next_seq = tx.next_seq.saturating_add(1);
                        tx.sent.push_back((seq, now));
                        if tx.sent.len() > 64 {
                            tx.sent.pop_front();
                        }
                        Some(self.frame(channel, seq, m))
                    }
                },
            };
            if let Some(b) = out {
                self.tx_rr = (i + 1) % n;
                return self.finish(b);
            }
        }
        // 4. Standalone acks.
        for i in 0..self.chans.len() {
            if let Chan::Reliable { rx, .. } = &self.chans[i]
                && rx.ack_due.is_some_and(|t| t <= now)
            {
                self.ack_rr = i;
                let ack = self.pick_ack();
                if let Some(a) = ack {
                    self.stats.acks_sent += 1;
                    let b = emit_raw(Kind::Ack as u8, a.channel, 0, now, Some(a), &[]);
                    return self.finish(b);
                }
            }
        }
        None
    }

    /// Emits samples `seqs` (consecutive, from history or fresh) as one frame.
    fn fit_frame(
        &mut self,
        channel: u8,
        first: u32,
        msgs: &[&Message],
        force_bundle: bool,
    ) -> (Vec<u8>, usize, Option<Vec<u8>>) {
        let ack = self.pick_ack();
        let now = self.now;
        if msgs.len() == 1 && !force_bundle {
            let f = Frame {
                channel,
                seq: first,
                timestamp_us: ts32(now),
                ack,
                message: msgs[0].clone(),
            };
            return (f.to_bytes(), 1, None);
        }
        let mut payload = Vec::with_capacity(128);
        let taken = bundle::encode(first, msgs, MAX_PAYLOAD, &mut payload);
        let last = first + taken.saturating_sub(1) as u32;
        (
            emit_raw(BUNDLE_KIND, channel, last, now, ack, &payload),
            taken,
            Some(payload),
        )
    }

    fn fit_resend(&mut self, i: usize) -> Option<Vec<u8>> {
        let channel = self.ids[i];
        let now = self.now;
        let (first, msgs) = {
            let Chan::Fit { tx, .. } = &mut self.chans[i] else {
                return None;
            };
            let front = tx.history.front()?.seq;
            let mut run: Vec<u32> = Vec::new();
            while let Some(&s) = tx.resend.iter().next() {
                if run.last().is_some_and(|l| *l + 1 != s) || run.len() >= MAX_BUNDLE_SAMPLES {
                    break;
                }
                tx.resend.remove(&s);
                if s >= front
                    && tx
                        .history
                        .get((s - front) as usize)
                        .is_some_and(|h| h.seq == s)
                {
                    run.push(s);
                } else if !run.is_empty() {
                    break;
                }
            }
            let first = *run.first()?;
            let msgs: Vec<Message> = run
                .iter()
                .map(|s| tx.history[(s - front) as usize].msg.clone())
                .collect();
            (first, msgs)
        };
        let refs: Vec<&Message> = msgs.iter().collect();
        let (bytes, taken, _) = self.fit_frame(channel, first, &refs, false);
        if let Chan::Fit { tx, .. } = &mut self.chans[i] {
            let front = tx.history.front().map_or(0, |h| h.seq);
            for s in first..first + taken as u32 {
                if let Some(h) = tx.history.get_mut((s - front) as usize) {
                    h.sends += 1;
                    h.last_sent = now;
                }
            }
            // Samples that did not fit in this frame go out in the next.
            for s in first + taken as u32..first + msgs.len() as u32 {
                tx.resend.insert(s);
            }
        }
        Some(bytes)
    }

    fn fit_new(&mut self, i: usize) -> Option<Vec<u8>> {
        let channel = self.ids[i];
        let now = self.now;
        let (first, msgs, n_new, parity) = {
            let Chan::Fit { cfg, tx, .. } = &mut self.chans[i] else {
                return None;
            };
            if let Some(p) = tx.parity_ready.take() {
                let payload = p;
                let ack = None;
                return Some(emit_raw(PARITY_KIND, channel, 0, now, ack, &payload));
            }
            let batch = usize::from(cfg.batch);
            let due = tx.pending.len() >= batch
                || tx
                    .pending_since
                    .is_some_and(|s| s.plus(cfg.max_batch_delay_us) <= now);
            if tx.pending.is_empty() || !due {
                return None;
            }
            let n_new = tx.pending.len().min(batch);
            let first_new = tx.pending[0].0;
            // Redundant copies: the previous samples, if contiguous with the new ones.
            let mut red: Vec<Message> = Vec::new();
            let k = usize::from(cfg.redundancy);
            for h in tx.history.iter().rev().take(k) {
                let expect = first_new.checked_sub(red.len() as u32 + 1);
                if Some(h.seq) != expect {
                    break;
                }
                red.push(h.msg.clone());
            }
            red.reverse();
            let first = first_new - red.len() as u32;
            let mut msgs = red;
            msgs.extend(tx.pending.iter().take(n_new).map(|(_, m)| m.clone()));
            (first, msgs, n_new, cfg.parity)
        };
        let refs: Vec<&Message> = msgs.iter().collect();
        let (bytes, taken, payload) = self.fit_frame(channel, first, &refs, parity > 0);
        let n_red = msgs.len() - n_new;
        let sent_new = taken.saturating_sub(n_red);
        if let Chan::Fit { cfg, tx, .. } = &mut self.chans[i] {
            for _ in 0..sent_new {
                if let Some((seq, msg)) = tx.pending.pop_front() {
                    tx.history.push_back(Hist {
                        seq,
                        msg,
                        first_sent: now,
                        last_sent: now,
                        sends: 1,
                        rtt_sampled: false,
                    });
                }
            }
            while tx.history.len() > cfg.history.max(1) {
                tx.history.pop_front();
            }
            tx.pending_since = if tx.pending.is_empty() {
                None
            } else {
                Some(now)
            };
            if let Some(p) = payload.filter(|_| parity > 0 && sent_new > 0) {
                tx.parity_group.push(p);
                if tx.parity_group.len() >= usize::from(parity) {
                    tx.parity_ready = parity::encode(&tx.parity_group);
                    tx.parity_group.clear();
                }
            }
        }
        if sent_new == 0 {
            // Nothing new fitted (an oversized sample): drop it rather than stall.
            if let Chan::Fit { tx, .. } = &mut self.chans[i] {
                tx.pending.pop_front();
                self.stats.dropped_send += 1;
            }
        }
        Some(bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::Hand;

    fn hand(seq: u32) -> Message {
        Message::HandFrame(HandFrame {
            hand: Hand::Right,
            time_us: u64::from(seq) * 11_111,
            confidence: 1.0,
            palm: Pose::default(),
            joints: Some(Box::new([[0.1; 3]; crate::message::HAND_JOINTS])),
        })
    }

    /// A parity frame naming one bundle, the bundle itself as the XOR: a receiver that
    /// lacks it "recovers" it.
    fn parity_of_one(first: u32) -> Vec<u8> {
        let msgs: Vec<Message> = (first..first + 6).map(hand).collect();
        let refs: Vec<&Message> = msgs.iter().collect();
        let mut b = Vec::new();
        assert_eq!(bundle::encode(first, &refs, MAX_PAYLOAD, &mut b), 6);
        let p = parity::encode(&[b]).unwrap();
        emit_raw(PARITY_KIND, channel::HAND, 0, Time::ZERO, None, &p)
    }

    fn recent(s: &Session, ch: u8) -> usize {
        match &s.chans[s.chan_index(ch).unwrap()] {
            Chan::Fit { rx, .. } => rx.recent.len(),
            _ => unreachable!(),
        }
    }

    #[test]
    fn acks_of_reliable_frames_never_sent_are_ignored() {
        // Before: an ack of 1 000 000 with five frames sent dropped all five from the
        // send buffer; a lost one was never sent again.
        let mut a = Session::new(SessionConfig::live()).unwrap();
        a.handle_timeout(Time::from_ms(1));
        for i in 0..5u32 {
            let m = Message::Bye {
                reason: crate::message::ByeReason::Normal,
                text: i.to_string(),
            };
            a.send(channel::COMMAND, m).unwrap();
        }
        while a.poll_transmit(Time::from_ms(1)).is_some() {}
        let ack = |cumulative, bits| {
            let ack = Some(AckFields {
                channel: channel::COMMAND,
                cumulative,
                bits,
            });
            emit_raw(
                Kind::Heartbeat as u8,
                channel::STATS,
                0,
                Time::ZERO,
                ack,
                &[],
            )
        };
        a.handle_input(Time::from_ms(2), &ack(1_000_000, 0));
        assert_eq!(a.buffered(channel::COMMAND), 5);
        // Within what was sent, acks count (a selective bit beyond it is ignored).
        a.handle_input(Time::from_ms(3), &ack(2, 0b1000_0011));
        assert_eq!(
            a.buffered(channel::COMMAND),
            1,
            "0, 1, 3 and 4 acknowledged"
        );
        a.handle_input(Time::from_ms(4), &ack(5, 0));
        assert_eq!(a.buffered(channel::COMMAND), 0);
    }

    #[test]
    fn parity_frames_alone_keep_only_a_few_bundles() {
        // Before: every parity frame that "recovered" a bundle kept it, on a channel
        // without parity too (20 000 frames held 22 MB).
        let mut live = Session::new(SessionConfig::live()).unwrap();
        let mut xor = Session::new(SessionConfig::live().with_channel(
            channel::HAND,
            Policy::Fit(FitConfig {
                parity: 3,
                ..FitConfig::recommended(3)
            }),
        ))
        .unwrap();
        for k in 0..2_000u32 {
            let f = parity_of_one(6 * k);
            for s in [&mut live, &mut xor] {
                s.handle_input(Time::from_us(u64::from(k) * 66_666), &f);
                while s.poll_event().is_some() {}
            }
        }
        assert_eq!(recent(&live, channel::HAND), 0);
        assert_eq!(live.stats().fec_recovered, 0, "no parity on a live channel");
        assert_eq!(live.stats().unknown_channel, 2_000);
        assert!(recent(&xor, channel::HAND) <= 4 * MAX_PARITY_GROUP);
        assert_eq!(xor.stats().fec_recovered, 2_000);
    }
}
