//! Simulated impairment of one leg (operator <-> server, server <-> robot).
//!
//! ```text
//!   bytes --submit(now)--> farhand_protocol::netsim::Link (loss, bursts, corruption,
//!                          delay + jitter, reordering, duplication, rate limit + queue)
//!                          --pop_ready(now)--> bytes (maybe flipped, maybe twice;
//!                          pop_ready_marked says which were flipped)
//! ```
//!
//! The parameters are the protocol crate's [`LinkParams`] and presets (`lan`, `wifi`,
//! `cellular`, `satellite`, `paper`; the server adds `perfect`: no impairment at all);
//! the REST API (`PUT /api/link/{leg}`) and the dashboard set them per leg. Each
//! connection task owns one [`Impairment`] per direction and drives it with its clock, so
//! a change applies live (frames already in flight on the old link still arrive).

use std::time::Duration;

use farhand_protocol::netsim::Link;
pub use farhand_protocol::netsim::{LinkParams, NetsimError};
use farhand_protocol::session::Time;
use serde::{Deserialize, Serialize};
use tokio::time::Instant;

/// Presets the server accepts: the protocol's and `perfect`.
pub const PRESETS: [&str; 6] = ["perfect", "lan", "wifi", "cellular", "satellite", "paper"];

/// A preset by name (see [`PRESETS`]).
pub fn preset(name: &str) -> Result<LinkParams, NetsimError> {
    match name {
        "perfect" | "none" => Ok(LinkParams::perfect()),
        _ => LinkParams::preset(name),
    }
}

/// The name of the preset whose parameters are exactly `params`, if there is one (what the
/// dashboard marks as the leg's active preset).
pub fn preset_name(params: &LinkParams) -> Option<&'static str> {
    PRESETS
        .into_iter()
        .find(|name| preset(name).is_ok_and(|p| p == *params))
}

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

/// What happened to frames passing one impairment.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ImpairCounts {
    /// Frames dropped (loss or rate-limit queue overflow).
    pub dropped: u64,
    /// Frames with bits flipped.
    pub corrupted: u64,
    /// Extra copies delivered.
    pub duplicated: u64,
}

/// One direction of one leg: frames go in with a time, come out when due.
#[derive(Debug)]
pub struct Impairment {
    params: LinkParams,
    link: Link,
    /// The link before the last parameter change, until its frames are delivered.
    draining: Option<Link>,
    epoch: Instant,
    seed: u64,
    generation: u64,
    done: ImpairCounts,
}

fn counts_of(l: &Link) -> ImpairCounts {
    let c = l.counters();
    ImpairCounts {
        dropped: c.lost + c.queue_drops,
        corrupted: c.corrupted,
        duplicated: c.duplicated,
    }
}

fn new_link(params: &LinkParams, seed: u64) -> Link {
    Link::new(params.clone(), seed).unwrap_or_else(|_| {
        Link::new(LinkParams::perfect(), seed).expect("the perfect link is valid")
    })
}

impl Impairment {
    /// An impairment with `params` (checked by the caller; invalid ones act as perfect),
    /// seeded, with `epoch` as its time origin.
    pub fn new(params: LinkParams, seed: u64, epoch: Instant) -> Self {
        Impairment {
            link: new_link(&params, seed),
            params,
            draining: None,
            epoch,
            seed,
            generation: 0,
            done: ImpairCounts::default(),
        }
    }

    fn time(&self, now: Instant) -> Time {
        Time(
            u64::try_from(now.saturating_duration_since(self.epoch).as_micros())
                .unwrap_or(u64::MAX),
        )
    }

    /// Replaces the parameters; frames in flight on the old link still arrive.
    pub fn set_params(&mut self, params: LinkParams) {
        self.generation += 1;
        let fresh = new_link(
            &params,
            self.seed ^ self.generation.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let old = std::mem::replace(&mut self.link, fresh);
        let c = counts_of(&old);
        self.done.dropped += c.dropped;
        self.done.corrupted += c.corrupted;
        self.done.duplicated += c.duplicated;
        if old.in_flight() > 0 && self.draining.as_ref().is_none_or(|d| d.in_flight() == 0) {
            self.draining = Some(old);
        }
        self.params = params;
    }

    /// The parameters in force.
    pub fn params(&self) -> &LinkParams {
        &self.params
    }

    /// Counts so far.
    pub fn counts(&self) -> ImpairCounts {
        let c = counts_of(&self.link);
        ImpairCounts {
            dropped: self.done.dropped + c.dropped,
            corrupted: self.done.corrupted + c.corrupted,
            duplicated: self.done.duplicated + c.duplicated,
        }
    }

    /// Offers a frame at `now`. With a perfect link and nothing in flight it is returned
    /// at once; otherwise it is dropped or held until due (see [`Self::pop_ready`]).
    pub fn submit(&mut self, now: Instant, bytes: Vec<u8>) -> Option<Vec<u8>> {
        if self.params == LinkParams::perfect() && self.held() == 0 {
            return Some(bytes);
        }
        let t = self.time(now);
        let _fate = self.link.send(t, bytes);
        None
    }

    /// The next time a held frame is due.
    pub fn next_due(&self) -> Option<Instant> {
        let a = self.link.next_delivery();
        let b = self.draining.as_ref().and_then(Link::next_delivery);
        let t = match (a, b) {
            (Some(a), Some(b)) => a.min(b),
            (a, b) => a.or(b)?,
        };
        Some(self.epoch + Duration::from_micros(t.0))
    }

    /// Takes the next frame due at or before `now`.
    pub fn pop_ready(&mut self, now: Instant) -> Option<Vec<u8>> {
        self.pop_ready_marked(now).map(|(b, _)| b)
    }

    /// [`Self::pop_ready`], with whether this impairment flipped bits of the frame (its own
    /// noise, to be counted and dropped, unlike a peer's bad frame; also for frames
    /// corrupted before a parameter change that arrive after it).
    pub fn pop_ready_marked(&mut self, now: Instant) -> Option<(Vec<u8>, bool)> {
        let t = self.time(now);
        if let Some(d) = &mut self.draining {
            if let Some(b) = d.poll_deliver_marked(t) {
                return Some(b);
            }
            if d.in_flight() == 0 {
                self.draining = None;
            }
        }
        self.link.poll_deliver_marked(t)
    }

    /// Frames held now.
    pub fn held(&self) -> usize {
        self.link.in_flight() + self.draining.as_ref().map_or(0, Link::in_flight)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_perfect_is_clear() {
        for name in PRESETS {
            preset(name).expect(name).check().expect(name);
        }
        assert!(preset("nonsense").is_err());
        assert_eq!(preset("paper").unwrap().rate_bps, 45_000.0);
    }

    #[test]
    fn each_preset_is_named_back_and_custom_parameters_are_not() {
        for name in PRESETS {
            assert_eq!(preset_name(&preset(name).unwrap()), Some(name));
        }
        let custom = LinkParams {
            loss: 0.03,
            ..preset("wifi").unwrap()
        };
        assert_eq!(preset_name(&custom), None);
    }

    #[test]
    fn perfect_passes_at_once_and_delay_holds() {
        let t0 = Instant::now();
        let mut imp = Impairment::new(LinkParams::perfect(), 1, t0);
        assert_eq!(imp.submit(t0, vec![1, 2]), Some(vec![1, 2]));
        imp.set_params(LinkParams {
            delay_ms: 50.0,
            ..LinkParams::perfect()
        });
        assert_eq!(imp.submit(t0, vec![3]), None);
        assert_eq!(imp.next_due(), Some(t0 + Duration::from_millis(50)));
        assert_eq!(imp.pop_ready(t0 + Duration::from_millis(49)), None);
        assert_eq!(imp.pop_ready(t0 + Duration::from_millis(50)), Some(vec![3]));
    }

    #[test]
    fn a_change_keeps_frames_in_flight_and_loss_is_counted() {
        let t0 = Instant::now();
        let slow = LinkParams {
            delay_ms: 100.0,
            ..LinkParams::perfect()
        };
        let mut imp = Impairment::new(slow, 2, t0);
        imp.submit(t0, vec![1]);
        imp.set_params(LinkParams::perfect());
        // Still held (in flight on the old link), so the perfect path waits its turn.
        assert_eq!(imp.submit(t0, vec![2]), None);
        assert_eq!(imp.pop_ready(t0 + Duration::from_millis(1)), Some(vec![2]));
        assert_eq!(
            imp.pop_ready(t0 + Duration::from_millis(100)),
            Some(vec![1])
        );
        let lossy = LinkParams {
            loss: 0.5,
            ..LinkParams::perfect()
        };
        imp.set_params(lossy);
        for i in 0..1000u64 {
            imp.submit(t0 + Duration::from_millis(200 + i), vec![0; 10]);
        }
        let d = imp.counts().dropped;
        assert!((400..600).contains(&d), "dropped {d}");
    }
}
