//! The link simulator: a seeded, deterministic model of one direction of a bad link.
//!
//! ```text
//!  send(now, bytes) --> [token bucket + bounded queue] --> loss (Bernoulli / Gilbert-Elliott)
//!        |                 tail drop when full               --> bit flips --> delay + jitter
//!        v                                                  --> reorder / duplicate
//!     Fate (what will happen)                      poll_deliver(now) --> bytes at their time
//! ```
//!
//! Sans-IO like the sessions: packets go in with a time, decisions come out, the caller
//! owns the clock. Same parameters and seed give the same trace, bit for bit, on every
//! platform: the random generator is a local SplitMix64 (a few lines, fully specified,
//! so traces do not change when a dependency's algorithm does).
//!
//! Model, in the order a packet meets it:
//! 1. Rate limit: a token bucket of `rate_bps` (bits per second of wire size, i.e. frame
//!    plus `header_bytes` of IPv4 + UDP) with a burst of `bucket_bytes`; packets wait in a
//!    FIFO queue of at most `queue_packets` packets and `queue_bytes` bytes, beyond which
//!    they are tail-dropped. `rate_bps = 0` means unlimited.
//! 2. Loss: independent with probability `loss` when `burst <= 1`; otherwise a
//!    Gilbert-Elliott chain whose bad state loses every packet, with mean burst length
//!    `burst` and stationary loss `loss` (mean good run `burst (1 - loss) / loss`);
//!    `max_burst > 0` caps a burst's length.
//! 3. Corruption: with probability `corrupt` a packet has 1 to 3 distinct random bits
//!    flipped.
//! 4. Delay: `delay_ms` plus a uniform `[0, jitter_ms]`, delivered in FIFO order, except
//!    that with probability `reorder` a packet is held back a further 1 to
//!    `max(jitter_ms, 10)` ms and may be overtaken.
//! 5. Duplication: with probability `duplicate` a second copy follows 0-5 ms later.

use crate::session::Time;
use serde::{Deserialize, Serialize};
use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};

/// IPv4 (20) + UDP (8) header bytes per datagram.
pub const IPV4_UDP_HEADER: usize = 28;

/// Parameters of one link direction. Every field has a default (a perfect link), so a
/// JSON object may give only the fields it changes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinkParams {
    /// Loss probability in `[0, 1)`.
    pub loss: f64,
    /// Mean burst length in packets (1 = independent losses).
    pub burst: f64,
    /// Longest burst in packets (0 = unbounded).
    pub max_burst: u32,
    /// Probability in `[0, 1]` that a packet has bits flipped.
    pub corrupt: f64,
    /// Fixed one-way delay, milliseconds.
    pub delay_ms: f64,
    /// Extra uniform delay in `[0, jitter_ms]`, milliseconds.
    pub jitter_ms: f64,
    /// Probability that a packet is held back and overtaken.
    pub reorder: f64,
    /// Probability that a packet is delivered twice.
    pub duplicate: f64,
    /// Rate limit, bits per second of wire size (0 = unlimited).
    pub rate_bps: f64,
    /// Token bucket depth, bytes.
    pub bucket_bytes: usize,
    /// Most packets waiting for the rate limiter.
    pub queue_packets: usize,
    /// Most bytes waiting for the rate limiter.
    pub queue_bytes: usize,
    /// Per-packet header bytes counted against the rate (IPv4 + UDP by default).
    pub header_bytes: usize,
}

impl Default for LinkParams {
    fn default() -> Self {
        LinkParams {
            loss: 0.0,
            burst: 1.0,
            max_burst: 0,
            corrupt: 0.0,
            delay_ms: 0.0,
            jitter_ms: 0.0,
            reorder: 0.0,
            duplicate: 0.0,
            rate_bps: 0.0,
            bucket_bytes: 3_000,
            queue_packets: 1_000,
            queue_bytes: 1_000_000,
            header_bytes: IPV4_UDP_HEADER,
        }
    }
}

/// Invalid link parameters or preset names.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NetsimError {
    /// No preset of that name.
    #[error("unknown link preset {0:?} (known: lan, wifi, cellular, satellite, paper)")]
    UnknownPreset(String),
    /// A parameter is out of range.
    #[error("link parameter {name} = {value} is out of range ({range})")]
    OutOfRange {
        /// Field name.
        name: &'static str,
        /// The value.
        value: f64,
        /// The allowed range.
        range: &'static str,
    },
}

/// Names accepted by [`LinkParams::preset`].
pub const PRESETS: [&str; 5] = ["lan", "wifi", "cellular", "satellite", "paper"];

impl LinkParams {
    /// A perfect link: no loss, no delay, no limit.
    pub fn perfect() -> LinkParams {
        LinkParams::default()
    }

    /// A named preset:
    ///
    /// | name | delay | jitter | loss | burst | corrupt | reorder | dup | rate |
    /// |---|---|---|---|---|---|---|---|---|
    /// | `lan` | 0.5 ms | 0.2 ms | 0 | 1 | 0 | 0 | 0 | 1 Gb/s |
    /// | `wifi` | 3 ms | 6 ms | 1 % | 2 | 0 | 0.5 % | 0.1 % | 50 Mb/s |
    /// | `cellular` | 40 ms | 30 ms | 2 % | 3 | 0.01 % | 1 % | 0.5 % | 10 Mb/s |
    /// | `satellite` | 300 ms | 20 ms | 1 % | 4 | 0.1 % | 0 | 0 | 2 Mb/s |
    /// | `paper` | 1.5 s | 1.5 s | 1 % | 1 | 0.5 % | 0 | 0 | 45 kb/s, 16 kB queue |
    ///
    /// `paper` is the link of Du et al.: 45 kb/s and a one-way delay of 1.5 to 3 s.
    pub fn preset(name: &str) -> Result<LinkParams, NetsimError> {
        let d = LinkParams::default();
        Ok(match name {
            "lan" => LinkParams {
                delay_ms: 0.5,
                jitter_ms: 0.2,
                rate_bps: 1e9,
                ..d
            },
            "wifi" => LinkParams {
                delay_ms: 3.0,
                jitter_ms: 6.0,
                loss: 0.01,
                burst: 2.0,
                reorder: 0.005,
                duplicate: 0.001,
                rate_bps: 50e6,
                ..d
            },
            "cellular" => LinkParams {
                delay_ms: 40.0,
                jitter_ms: 30.0,
                loss: 0.02,
                burst: 3.0,
                corrupt: 0.0001,
                reorder: 0.01,
                duplicate: 0.005,
                rate_bps: 10e6,
                ..d
            },
            "satellite" => LinkParams {
                delay_ms: 300.0,
                jitter_ms: 20.0,
                loss: 0.01,
                burst: 4.0,
                corrupt: 0.001,
                rate_bps: 2e6,
                ..d
            },
            "paper" | "paper-45kbps" => LinkParams {
                delay_ms: 1500.0,
                jitter_ms: 1500.0,
                loss: 0.01,
                corrupt: 0.005,
                rate_bps: 45_000.0,
                bucket_bytes: 1_500,
                queue_bytes: 16_000,
                ..d
            },
            other => return Err(NetsimError::UnknownPreset(other.to_string())),
        })
    }

    /// Validates the parameters.
    pub fn check(self) -> Result<LinkParams, NetsimError> {
        let range = |name, value: f64, lo: f64, hi: f64, r| {
            if value.is_finite() && value >= lo && value <= hi {
                Ok(())
            } else {
                Err(NetsimError::OutOfRange {
                    name,
                    value,
                    range: r,
                })
            }
        };
        range("loss", self.loss, 0.0, 0.99, "0..=0.99")?;
        range("burst", self.burst, 0.0, 1e6, "0..=1e6")?;
        range("corrupt", self.corrupt, 0.0, 1.0, "0..=1")?;
        range("delay_ms", self.delay_ms, 0.0, 600_000.0, "0..=600000")?;
        range("jitter_ms", self.jitter_ms, 0.0, 600_000.0, "0..=600000")?;
        range("reorder", self.reorder, 0.0, 1.0, "0..=1")?;
        range("duplicate", self.duplicate, 0.0, 1.0, "0..=1")?;
        range("rate_bps", self.rate_bps, 0.0, 1e12, "0..=1e12")?;
        if self.rate_bps > 0.0 && self.rate_bps < MIN_RATE_BPS {
            // (1e-300 stopped the link for good while loss stays below 1)
            return Err(NetsimError::OutOfRange {
                name: "rate_bps",
                value: self.rate_bps,
                range: "0 (unlimited) or 100..=1e12",
            });
        }
        // sizes summed per packet: bounded so the sums cannot wrap
        for (name, value, hi, r) in [
            ("bucket_bytes", self.bucket_bytes, 1 << 30, "0..=2^30"),
            ("queue_packets", self.queue_packets, 1 << 20, "0..=2^20"),
            ("queue_bytes", self.queue_bytes, 1 << 30, "0..=2^30"),
            ("header_bytes", self.header_bytes, 1 << 16, "0..=65536"),
        ] {
            if value > hi {
                return Err(NetsimError::OutOfRange {
                    name,
                    value: value as f64,
                    range: r,
                });
            }
        }
        Ok(self)
    }
}

/// Slowest rate limit a link may have (b/s); 0 means none.
pub const MIN_RATE_BPS: f64 = 100.0;

/// A link given either as a preset name or as explicit parameters, e.g. the REST body
/// `{"preset":"paper"}` or `{"loss":0.1,"delay_ms":50}` (missing fields take the perfect
/// link's values). A preset combined with fields (`{"preset":"paper","loss":0.05}`) is
/// rejected rather than silently half-applied.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum LinkSpec {
    /// A named preset.
    Preset(PresetName),
    /// Explicit parameters.
    Params(LinkParams),
}

/// `{"preset": name}`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PresetName {
    /// One of [`PRESETS`].
    pub preset: String,
}

impl LinkSpec {
    /// The checked parameters.
    pub fn resolve(&self) -> Result<LinkParams, NetsimError> {
        match self {
            LinkSpec::Preset(p) => LinkParams::preset(&p.preset),
            LinkSpec::Params(p) => p.clone().check(),
        }
    }
}

/// SplitMix64: tiny, fast, and fully specified, so traces never change.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Rng {
        Rng(seed ^ 0x5DEE_CE66_D1CE_4E5B)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `[0, 1)`.
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        p > 0.0 && self.f64() < p
    }
    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n.max(1)
    }
}

/// Why a packet was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DropReason {
    /// The rate limiter's queue was full.
    QueueFull,
    /// Lost on the wire.
    Lost,
}

/// What the link decided for one packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fate {
    /// When the packet arrives, or would have arrived had it not been dropped.
    pub arrival: Time,
    /// Set when the packet is dropped.
    pub dropped: Option<DropReason>,
    /// Bits were flipped.
    pub corrupted: bool,
    /// A second copy is delivered too.
    pub duplicated: bool,
    /// Held back and possibly overtaken.
    pub reordered: bool,
}

/// Counters of a link.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LinkCounters {
    /// Packets offered.
    pub offered: u64,
    /// Wire bytes offered (packet plus header bytes).
    pub offered_wire_bytes: u64,
    /// Dropped by the full queue.
    pub queue_drops: u64,
    /// Lost on the wire.
    pub lost: u64,
    /// Corrupted.
    pub corrupted: u64,
    /// Duplicated.
    pub duplicated: u64,
    /// Reordered.
    pub reordered: u64,
    /// Packets delivered (copies included).
    pub delivered: u64,
}

/// A packet in flight: arrival, order sent, whether its bits were flipped, its bytes.
type InFlight = (Time, u64, bool, Vec<u8>);

/// One direction of a simulated link.
#[derive(Debug, Clone)]
pub struct Link {
    p: LinkParams,
    rng: Rng,
    bad: bool,
    run: u32,
    tokens: f64,
    tok_time: Time,
    last_depart: Time,
    queue: VecDeque<(Time, usize)>,
    queued_bytes: usize,
    last_arrival: Time,
    order: u64,
    flight: BinaryHeap<Reverse<InFlight>>,
    counters: LinkCounters,
}

impl Link {
    /// A link with checked parameters and a seed.
    pub fn new(params: LinkParams, seed: u64) -> Result<Link, NetsimError> {
        let p = params.check()?;
        Ok(Link {
            tokens: p.bucket_bytes as f64,
            p,
            rng: Rng::new(seed),
            bad: false,
            run: 0,
            tok_time: Time::ZERO,
            last_depart: Time::ZERO,
            queue: VecDeque::new(),
            queued_bytes: 0,
            last_arrival: Time::ZERO,
            order: 0,
            flight: BinaryHeap::new(),
            counters: LinkCounters::default(),
        })
    }

    /// The parameters.
    pub fn params(&self) -> &LinkParams {
        &self.p
    }

    /// The counters.
    pub fn counters(&self) -> &LinkCounters {
        &self.counters
    }

    fn lose(&mut self) -> bool {
        let p = &self.p;
        if p.loss <= 0.0 {
            return false;
        }
        if p.burst <= 1.0 {
            return self.rng.chance(p.loss);
        }
        // Gilbert-Elliott: leave the bad state with 1/burst, enter it so that the
        // stationary loss is `loss`.
        let p_bg = 1.0 / p.burst;
        let p_gb = (p.loss * p_bg / (1.0 - p.loss)).min(1.0);
        if self.bad {
            let capped = p.max_burst > 0 && self.run >= p.max_burst;
            if capped || self.rng.chance(p_bg) {
                self.bad = false;
            }
        } else if self.rng.chance(p_gb) {
            self.bad = true;
            self.run = 0;
        }
        if self.bad {
            self.run += 1;
        }
        self.bad
    }

    /// Offers a packet at `now`; returns its fate. Delivered copies come out of
    /// [`Link::poll_deliver`].
    pub fn send(&mut self, now: Time, mut packet: Vec<u8>) -> Fate {
        let wire = packet.len() + self.p.header_bytes;
        self.counters.offered += 1;
        self.counters.offered_wire_bytes += wire as u64;
        // 1. Rate limit.
        while let Some(&(t, b)) = self.queue.front() {
            if t > now {
                break;
            }
            self.queue.pop_front();
            self.queued_bytes -= b;
        }
        let mut depart = now;
        let mut dropped = None;
        if self.p.rate_bps > 0.0 {
            if self.queue.len() >= self.p.queue_packets
                || self.queued_bytes + wire > self.p.queue_bytes
            {
                dropped = Some(DropReason::QueueFull);
            } else {
                let start = now.max(self.last_depart);
                let bps = self.p.rate_bps / 8.0;
                let elapsed = start.since(self.tok_time) as f64 * 1e-6;
                let mut tokens = (self.tokens + elapsed * bps).min(self.p.bucket_bytes as f64);
                let mut at = start;
                if tokens < wire as f64 {
                    let wait = (wire as f64 - tokens) / bps;
                    at = start.plus((wait * 1e6).ceil() as u64);
                    tokens = wire as f64;
                }
                self.tokens = tokens - wire as f64;
                self.tok_time = at;
                self.last_depart = at;
                depart = at;
                if at > now {
                    self.queue.push_back((at, wire));
                    self.queued_bytes += wire;
                }
            }
        }
        // 2-5. Loss, corruption, delay, reorder, duplication (all drawn, in this order,
        // for every packet so that one parameter does not shift another's draws).
        let lost = self.lose();
        let corrupt = self.rng.chance(self.p.corrupt);
        let jitter = self.rng.f64() * self.p.jitter_ms;
        let reorder = self.rng.chance(self.p.reorder);
        let extra = 1.0 + self.rng.f64() * (self.p.jitter_ms.max(10.0) - 1.0);
        let dup = self.rng.chance(self.p.duplicate);
        let dup_gap = self.rng.f64() * 5.0;
        let mut arrival = depart.plus(((self.p.delay_ms + jitter) * 1000.0).round() as u64);
        if reorder {
            arrival = arrival.plus((extra * 1000.0).round() as u64);
        } else {
            arrival = arrival.max(self.last_arrival);
        }
        if dropped.is_none() && lost {
            dropped = Some(DropReason::Lost);
        }
        let fate = Fate {
            arrival,
            dropped,
            corrupted: corrupt && dropped.is_none(),
            duplicated: dup && dropped.is_none(),
            reordered: reorder && dropped.is_none(),
        };
        match dropped {
            Some(DropReason::QueueFull) => {
                self.counters.queue_drops += 1;
                return fate;
            }
            Some(DropReason::Lost) => {
                self.counters.lost += 1;
                if !reorder {
                    self.last_arrival = arrival;
                }
                return fate;
            }
            None => {}
        }
        if !reorder {
            self.last_arrival = arrival;
        }
        let flipped = corrupt && !packet.is_empty();
        if flipped {
            self.counters.corrupted += 1;
            // 1 to 3 distinct bits, so a corrupted packet always differs.
            let flips = 1 + self.rng.below(3) as usize;
            let nbits = packet.len() as u64 * 8;
            let mut bits = [u64::MAX; 3];
            for k in 0..flips.min(nbits as usize) {
                let mut bit = self.rng.below(nbits);
                while bits[..k].contains(&bit) {
                    bit = self.rng.below(nbits);
                }
                bits[k] = bit;
                packet[(bit / 8) as usize] ^= 1 << (bit % 8);
            }
        }
        if dup {
            self.counters.duplicated += 1;
            let at = arrival.plus((dup_gap * 1000.0).round() as u64);
            self.push(at, flipped, packet.clone());
        }
        if reorder {
            self.counters.reordered += 1;
        }
        self.push(arrival, flipped, packet);
        fate
    }

    fn push(&mut self, at: Time, flipped: bool, packet: Vec<u8>) {
        self.order += 1;
        self.flight.push(Reverse((at, self.order, flipped, packet)));
    }

    /// When the next packet arrives, if any is in flight.
    pub fn next_delivery(&self) -> Option<Time> {
        self.flight.peek().map(|Reverse((t, ..))| *t)
    }

    /// The next packet arriving at or before `now`.
    pub fn poll_deliver(&mut self, now: Time) -> Option<Vec<u8>> {
        self.poll_deliver_marked(now).map(|(p, _)| p)
    }

    /// [`Self::poll_deliver`], with whether this link flipped bits of the packet: a
    /// receiver that simulates the link can tell its own noise from a peer's bad frame.
    pub fn poll_deliver_marked(&mut self, now: Time) -> Option<(Vec<u8>, bool)> {
        if self.next_delivery()? > now {
            return None;
        }
        let Reverse((_, _, flipped, p)) = self.flight.pop()?;
        self.counters.delivered += 1;
        Some((p, flipped))
    }

    /// Packets in flight.
    pub fn in_flight(&self) -> usize {
        self.flight.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trace(p: &LinkParams, seed: u64) -> Vec<(u64, Vec<u8>)> {
        let mut l = Link::new(p.clone(), seed).unwrap();
        let mut out = Vec::new();
        for i in 0..2000u64 {
            let now = Time(i * 10_000);
            l.send(now, i.to_le_bytes().to_vec());
            while let Some(b) = l.poll_deliver(now) {
                out.push((now.0, b));
            }
        }
        while let Some(t) = l.next_delivery() {
            let b = l.poll_deliver(t).unwrap();
            out.push((t.0, b));
        }
        out
    }

    #[test]
    fn a_delivery_is_marked_when_its_bits_were_flipped() {
        let mut l = Link::new(
            LinkParams {
                corrupt: 0.3,
                duplicate: 0.1,
                reorder: 0.1,
                jitter_ms: 5.0,
                ..LinkParams::default()
            },
            3,
        )
        .unwrap();
        let (mut marked, mut clean) = (0, 0);
        // each packet carries its CRC32, which every flip of 1-3 bits breaks
        for i in 0..2000u64 {
            let mut p = i.to_le_bytes().to_vec();
            p.extend(crc32fast::hash(&p).to_le_bytes());
            l.send(Time(i * 1000), p);
        }
        while let Some(t) = l.next_delivery() {
            let (p, flipped) = l.poll_deliver_marked(t).unwrap();
            let intact = crc32fast::hash(&p[..8]).to_le_bytes() == p[8..];
            assert_eq!(flipped, !intact);
            if flipped {
                marked += 1;
            } else {
                clean += 1;
            }
        }
        assert!(marked > 400 && clean > 1000, "{marked} {clean}");
    }

    #[test]
    fn same_seed_same_trace() {
        let p = LinkParams::preset("cellular").unwrap();
        assert_eq!(trace(&p, 7), trace(&p, 7));
        assert_ne!(trace(&p, 7), trace(&p, 8));
    }

    #[test]
    fn loss_rate_and_burst_length_match_parameters() {
        for (loss, burst) in [(0.1, 1.0), (0.1, 3.0), (0.2, 6.0)] {
            let mut l = Link::new(
                LinkParams {
                    loss,
                    burst,
                    ..LinkParams::default()
                },
                1,
            )
            .unwrap();
            let n = 200_000;
            let (mut lost, mut bursts, mut prev) = (0u64, 0u64, false);
            for i in 0..n {
                let f = l.send(Time(i), vec![0]);
                let d = f.dropped.is_some();
                lost += u64::from(d);
                bursts += u64::from(d && !prev);
                prev = d;
            }
            let rate = lost as f64 / n as f64;
            let mean = lost as f64 / bursts as f64;
            assert!((rate - loss).abs() < 0.01, "loss {rate} vs {loss}");
            assert!(
                (mean - burst).abs() < 0.15 * burst,
                "burst {mean} vs {burst}"
            );
        }
    }

    #[test]
    fn max_burst_caps_runs() {
        let mut l = Link::new(
            LinkParams {
                loss: 0.1,
                burst: 3.0,
                max_burst: 3,
                ..LinkParams::default()
            },
            3,
        )
        .unwrap();
        let mut run = 0;
        for i in 0..100_000 {
            if l.send(Time(i), vec![0]).dropped.is_some() {
                run += 1;
                assert!(run <= 3);
            } else {
                run = 0;
            }
        }
    }

    #[test]
    fn rate_limit_paces_and_drops_when_the_queue_is_full() {
        let p = LinkParams {
            rate_bps: 80_000.0,
            bucket_bytes: 100,
            queue_bytes: 1_000,
            header_bytes: 0,
            ..LinkParams::default()
        };
        let mut l = Link::new(p, 1).unwrap();
        // 100-byte packets at 80 kb/s: one per 10 ms.
        let a = l.send(Time(0), vec![0; 100]);
        let b = l.send(Time(0), vec![0; 100]);
        assert_eq!(a.arrival, Time(0));
        assert_eq!(b.arrival, Time(10_000));
        let mut drops = 0;
        for _ in 0..20 {
            drops +=
                u64::from(l.send(Time(0), vec![0; 100]).dropped == Some(DropReason::QueueFull));
        }
        assert!(drops >= 10, "{drops}");
    }

    #[test]
    fn fifo_without_reorder_and_overtaking_with_it() {
        let mut p = LinkParams {
            delay_ms: 10.0,
            jitter_ms: 50.0,
            ..LinkParams::default()
        };
        let t = trace(&p, 5);
        let seqs: Vec<u64> = t
            .iter()
            .map(|(_, b)| u64::from_le_bytes(b[..8].try_into().unwrap()))
            .collect();
        assert!(seqs.windows(2).all(|w| w[0] < w[1]));
        p.reorder = 0.2;
        let t = trace(&p, 5);
        let seqs: Vec<u64> = t
            .iter()
            .map(|(_, b)| u64::from_le_bytes(b[..8].try_into().unwrap()))
            .collect();
        assert!(seqs.windows(2).any(|w| w[0] > w[1]));
    }

    #[test]
    fn presets_and_specs_resolve() {
        for name in PRESETS {
            LinkParams::preset(name).unwrap().check().unwrap();
        }
        assert!(LinkParams::preset("moon").is_err());
        let s: LinkSpec = serde_json::from_str(r#"{"preset":"paper"}"#).unwrap();
        assert_eq!(s.resolve().unwrap().rate_bps, 45_000.0);
        let s: LinkSpec = serde_json::from_str(r#"{"loss":0.1,"delay_ms":50}"#).unwrap();
        let p = s.resolve().unwrap();
        assert_eq!((p.loss, p.delay_ms, p.rate_bps), (0.1, 50.0, 0.0));
        assert!(serde_json::from_str::<LinkSpec>(r#"{"preset":"paper","loss":0.1}"#).is_err());
        assert!(serde_json::from_str::<LinkSpec>(r#"{"lossy":0.1}"#).is_err());
        let bad = LinkParams {
            loss: 1.5,
            ..LinkParams::default()
        };
        assert!(LinkSpec::Params(bad).resolve().is_err());
    }
}
