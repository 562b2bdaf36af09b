//! Simulated impairment of one leg (operator <-> server, server <-> robot).
//!
//! ```text
//!   bytes --submit(now)--> [ loss (Gilbert-Elliott) | corrupt | duplicate |
//!                            token bucket + bounded queue | delay + jitter | reorder ]
//!                          --pop_ready(now)--> bytes (maybe flipped, maybe twice)
//! ```
//!
//! [`LinkParams`] is the shape the REST API (`PUT /api/link/{leg}`) and the dashboard use;
//! [`Impairment`] applies it to the frames of one direction of one connection. The
//! connection task owns its impairments and drives them with its clock, so a change of
//! parameters applies live. The decisions are drawn from a seeded generator.
//!
//! The protocol crate does not ship a link simulator yet; this adapter is written here
//! (small, seeded, the same parameter names) so the REST shape is stable when the server
//! switches to the protocol's simulator.

use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};
use std::collections::BinaryHeap;
use std::time::Duration;
use tokio::time::Instant;

/// IPv4 + UDP header bytes counted by the rate limit for every frame.
pub const IP_UDP_OVERHEAD: usize = 28;
/// Bytes the rate limiter may hold in its queue before it drops at the tail.
pub const RATE_QUEUE_BYTES: usize = 16 * 1024;
/// Frames held at most (delay queue) per direction.
pub const MAX_HELD: usize = 4096;

/// The two legs whose impairment is settable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Leg {
    /// Between operators (and dashboards) and the server.
    Operator,
    /// Between the server and robots.
    Robot,
}

impl Leg {
    /// Both legs.
    pub const ALL: [Leg; 2] = [Leg::Operator, Leg::Robot];

    /// The name used in URLs and metrics.
    pub fn name(self) -> &'static str {
        match self {
            Leg::Operator => "operator",
            Leg::Robot => "robot",
        }
    }

    /// Parses `operator` or `robot`.
    pub fn parse(s: &str) -> Option<Leg> {
        match s {
            "operator" => Some(Leg::Operator),
            "robot" => Some(Leg::Robot),
            _ => None,
        }
    }

    /// Index into per-leg arrays.
    pub fn index(self) -> usize {
        self as usize
    }
}

/// Impairment of one leg, applied in both directions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkParams {
    /// Mean loss fraction in `[0, 1)`.
    pub loss: f64,
    /// Mean length of a loss burst in frames (`<= 1`: independent losses).
    pub burst: f64,
    /// Probability in `[0, 1]` that a frame gets one bit flipped.
    pub corrupt: f64,
    /// Fixed one-way delay, milliseconds.
    pub delay_ms: f64,
    /// Extra uniform random delay in `[0, jitter_ms]`, milliseconds.
    pub jitter_ms: f64,
    /// Probability in `[0, 1]` that a frame is held back behind later ones.
    pub reorder: f64,
    /// Probability in `[0, 1]` that a frame is delivered twice.
    pub duplicate: f64,
    /// Rate limit in bits per second, IP/UDP headers counted (`0`: unlimited).
    pub rate_bps: f64,
}

impl Default for LinkParams {
    fn default() -> Self {
        LinkParams::lan()
    }
}

/// A named preset.
pub const PRESETS: [&str; 5] = ["lan", "wifi", "cellular", "satellite", "paper"];

impl LinkParams {
    /// No impairment.
    pub fn lan() -> Self {
        LinkParams {
            loss: 0.0,
            burst: 1.0,
            corrupt: 0.0,
            delay_ms: 0.0,
            jitter_ms: 0.0,
            reorder: 0.0,
            duplicate: 0.0,
            rate_bps: 0.0,
        }
    }

    /// A preset by name: `lan`, `wifi`, `cellular`, `satellite`, `paper` (the paper's
    /// 45 kb/s link with loss and corruption).
    pub fn preset(name: &str) -> Option<Self> {
        let base = LinkParams::lan();
        Some(match name {
            "lan" => base,
            "wifi" => LinkParams {
                loss: 0.005,
                delay_ms: 3.0,
                jitter_ms: 4.0,
                duplicate: 0.001,
                ..base
            },
            "cellular" => LinkParams {
                loss: 0.01,
                burst: 3.0,
                delay_ms: 40.0,
                jitter_ms: 20.0,
                reorder: 0.01,
                rate_bps: 4_000_000.0,
                ..base
            },
            "satellite" => LinkParams {
                loss: 0.01,
                burst: 2.0,
                delay_ms: 300.0,
                jitter_ms: 30.0,
                rate_bps: 1_000_000.0,
                ..base
            },
            "paper" | "paper-45kbps" => LinkParams {
                loss: 0.05,
                burst: 2.0,
                corrupt: 0.01,
                delay_ms: 60.0,
                jitter_ms: 20.0,
                reorder: 0.01,
                duplicate: 0.005,
                rate_bps: 45_000.0,
            },
            _ => return None,
        })
    }

    /// Checks every field's range.
    pub fn check(&self) -> Result<(), String> {
        let prob = |name: &str, v: f64, max: f64| {
            if v.is_finite() && (0.0..=max).contains(&v) {
                Ok(())
            } else {
                Err(format!("{name} must be in [0, {max}], got {v}"))
            }
        };
        prob("loss", self.loss, 0.99)?;
        prob("corrupt", self.corrupt, 1.0)?;
        prob("reorder", self.reorder, 1.0)?;
        prob("duplicate", self.duplicate, 1.0)?;
        prob("delay_ms", self.delay_ms, 10_000.0)?;
        prob("jitter_ms", self.jitter_ms, 10_000.0)?;
        prob("burst", self.burst, 1000.0)?;
        prob("rate_bps", self.rate_bps, 1e10)?;
        if self.rate_bps > 0.0 && self.rate_bps < 1000.0 {
            return Err(format!(
                "rate_bps must be 0 or at least 1000, got {}",
                self.rate_bps
            ));
        }
        Ok(())
    }

    /// True when the parameters change nothing.
    pub fn is_clear(&self) -> bool {
        self.loss == 0.0
            && self.corrupt == 0.0
            && self.delay_ms == 0.0
            && self.jitter_ms == 0.0
            && self.reorder == 0.0
            && self.duplicate == 0.0
            && self.rate_bps == 0.0
    }
}

/// What happened to frames passing one impairment.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ImpairCounts {
    /// Frames dropped (loss or rate-limit queue overflow).
    pub dropped: u64,
    /// Frames with a bit flipped.
    pub corrupted: u64,
    /// Extra copies delivered.
    pub duplicated: u64,
}

#[derive(Debug, PartialEq, Eq)]
struct Held {
    at: Instant,
    order: u64,
    bytes: Vec<u8>,
}

impl Ord for Held {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        // Min-heap on (time, order).
        other
            .at
            .cmp(&self.at)
            .then_with(|| other.order.cmp(&self.order))
    }
}

impl PartialOrd for Held {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

/// One direction of one leg: frames go in with a time, come out when due.
#[derive(Debug)]
pub struct Impairment {
    params: LinkParams,
    rng: StdRng,
    bad_state: bool,
    held: BinaryHeap<Held>,
    order: u64,
    /// When the rate limiter's queue drains (serialisation of the frames queued so far).
    link_free_at: Option<Instant>,
    counts: ImpairCounts,
}

impl Impairment {
    /// An impairment with `params`, seeded.
    pub fn new(params: LinkParams, seed: u64) -> Self {
        Impairment {
            params,
            rng: StdRng::seed_from_u64(seed),
            bad_state: false,
            held: BinaryHeap::new(),
            order: 0,
            link_free_at: None,
            counts: ImpairCounts::default(),
        }
    }

    /// Replaces the parameters (frames already held keep their times).
    pub fn set_params(&mut self, params: LinkParams) {
        self.params = params;
    }

    /// The parameters in force.
    pub fn params(&self) -> &LinkParams {
        &self.params
    }

    /// Counts so far.
    pub fn counts(&self) -> ImpairCounts {
        self.counts
    }

    fn lost(&mut self) -> bool {
        let p = &self.params;
        if p.loss <= 0.0 {
            self.bad_state = false;
            return false;
        }
        if p.burst <= 1.0 {
            return self.rng.random_bool(p.loss);
        }
        // Gilbert-Elliott with a lossless good state and a lossy bad state: mean burst
        // length `burst`, stationary loss `loss`.
        let p_bg = (1.0 / p.burst).clamp(0.0, 1.0);
        let p_gb = (p.loss / (1.0 - p.loss) * p_bg).clamp(0.0, 1.0);
        self.bad_state = if self.bad_state {
            !self.rng.random_bool(p_bg)
        } else {
            self.rng.random_bool(p_gb)
        };
        self.bad_state
    }

    /// Offers a frame at `now`. It is dropped, or held until due (see [`Self::pop_ready`]).
    /// With no impairment in force, the frame is returned at once.
    pub fn submit(&mut self, now: Instant, bytes: Vec<u8>) -> Option<Vec<u8>> {
        if self.params.is_clear() && self.held.is_empty() {
            return Some(bytes);
        }
        if self.lost() {
            self.counts.dropped += 1;
            return None;
        }
        let mut bytes = bytes;
        let p = self.params;
        if p.corrupt > 0.0 && !bytes.is_empty() && self.rng.random_bool(p.corrupt) {
            let bit = self.rng.random_range(0..bytes.len() * 8);
            bytes[bit / 8] ^= 1 << (bit % 8);
            self.counts.corrupted += 1;
        }
        // Rate limit: a serialising link with a bounded queue.
        let mut at = now;
        if p.rate_bps > 0.0 {
            let free = self.link_free_at.filter(|t| *t > now).unwrap_or(now);
            let queued_s = (free - now).as_secs_f64();
            if queued_s * p.rate_bps / 8.0 > RATE_QUEUE_BYTES as f64 {
                self.counts.dropped += 1;
                return None;
            }
            let tx_s = ((bytes.len() + IP_UDP_OVERHEAD) * 8) as f64 / p.rate_bps;
            let done = free + Duration::from_secs_f64(tx_s);
            self.link_free_at = Some(done);
            at = done;
        }
        let mut delay_ms = p.delay_ms;
        if p.jitter_ms > 0.0 {
            delay_ms += self.rng.random_range(0.0..=p.jitter_ms);
        }
        if p.reorder > 0.0 && self.rng.random_bool(p.reorder) {
            delay_ms += p.jitter_ms.max(10.0);
        }
        at += Duration::from_secs_f64(delay_ms / 1e3);
        let dup = p.duplicate > 0.0 && self.rng.random_bool(p.duplicate);
        if self.held.len() >= MAX_HELD {
            self.counts.dropped += 1;
            return None;
        }
        if dup {
            self.counts.duplicated += 1;
            self.push(at, bytes.clone());
        }
        self.push(at, bytes);
        None
    }

    fn push(&mut self, at: Instant, bytes: Vec<u8>) {
        self.order += 1;
        self.held.push(Held {
            at,
            order: self.order,
            bytes,
        });
    }

    /// The next time a held frame is due.
    pub fn next_due(&self) -> Option<Instant> {
        self.held.peek().map(|h| h.at)
    }

    /// Takes the next frame due at or before `now`.
    pub fn pop_ready(&mut self, now: Instant) -> Option<Vec<u8>> {
        if self.held.peek().is_some_and(|h| h.at <= now) {
            self.held.pop().map(|h| h.bytes)
        } else {
            None
        }
    }

    /// Frames held now.
    pub fn held(&self) -> usize {
        self.held.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_lan_is_clear() {
        for name in PRESETS {
            let p = LinkParams::preset(name).expect(name);
            p.check().expect(name);
        }
        assert!(LinkParams::lan().is_clear());
        assert!(LinkParams::preset("nonsense").is_none());
    }

    #[test]
    fn check_rejects_out_of_range() {
        let bad = LinkParams {
            loss: 1.5,
            ..LinkParams::lan()
        };
        assert!(bad.check().unwrap_err().contains("loss"));
        let bad = LinkParams {
            delay_ms: f64::NAN,
            ..LinkParams::lan()
        };
        assert!(bad.check().is_err());
    }

    #[test]
    fn loss_rate_and_delay_are_applied() {
        let t0 = Instant::now();
        let params = LinkParams {
            loss: 0.2,
            burst: 3.0,
            delay_ms: 50.0,
            ..LinkParams::lan()
        };
        let mut imp = Impairment::new(params, 7);
        assert!(imp.submit(t0, vec![0]).is_none() || imp.held() == 0);
        let n = 20_000u64;
        let mut delivered = 0;
        for i in 1..=n {
            let t = t0 + Duration::from_millis(i);
            assert!(imp.submit(t, vec![1, 2, 3]).is_none());
            while let Some(b) = imp.pop_ready(t) {
                delivered += 1;
                // Nothing comes out before its 50 ms delay.
                assert!(b.len() == 1 || i >= 50);
            }
        }
        let loss = 1.0 - (delivered + imp.held()) as f64 / (n + 1) as f64;
        assert!((loss - 0.2).abs() < 0.03, "loss {loss}");
        assert_eq!(imp.counts().corrupted, 0);
    }

    #[test]
    fn rate_limit_spaces_frames() {
        let t0 = Instant::now();
        let params = LinkParams {
            rate_bps: 45_000.0,
            ..LinkParams::lan()
        };
        let mut imp = Impairment::new(params, 1);
        // 100-byte frames + 28 = 1024 bits each: ~22.8 ms apart at 45 kb/s.
        for _ in 0..3 {
            imp.submit(t0, vec![0; 100]);
        }
        let due: Vec<_> = std::iter::from_fn(|| {
            let d = imp.next_due()?;
            imp.pop_ready(d)?;
            Some(d - t0)
        })
        .collect();
        assert_eq!(due.len(), 3);
        let gap = (due[2] - due[1]).as_secs_f64();
        assert!((gap - 1024.0 / 45_000.0).abs() < 1e-6, "gap {gap}");
    }
}
