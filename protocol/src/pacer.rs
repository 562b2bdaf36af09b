//! Delay-based rate adaptation of a latest-wins sample stream: the server's motion targets
//! to a robot and robot states to an operator, and the client's hand frames to the server.
//!
//! Motion targets go one per frame with redundant copies of the previous ones (the session's
//! live configuration): that rides out loss well, but needs about 50-80 kb/s at 60-90 Hz.
//! On a slower path the bottleneck's buffer fills and stays full, and every target waits in
//! it: measured over a 45 kb/s tbf link with a 2.2 kB buffer (`tests/kernel_impaired_link.rs`),
//! targets arrived 385 ms after capture instead of 18 ms. Sending larger batches to fit the
//! rate was measured too and is worse under loss (a lost batch takes many samples at once).
//!
//! The pacer watches the session's smoothed RTT, which the acks of motion frames keep
//! sampling, at its lowest over each 200 ms (so that one late ack does not count as a queue;
//! the minimum is taken over those values, from one second after the first sample on, so that
//! the handshake's RTT and a peer's usual ack delay are part of the baseline). When that rises
//! above the path's recent minimum by more than the queueing budget
//! (50 ms, or a quarter of the minimum on long paths, whose jitter is larger), it sends only
//! every n-th target (at most every fourth): the robot interpolates between the targets it
//! gets, and each frame still carries the previous targets it sent. When the queue has stayed
//! empty for a while it probes back towards every target, and each time a probe fills the
//! queue again it waits twice as long before the next (2 s up to 30 s; back to 2 s after 30 s
//! of calm at the full rate), so on a path that is too slow for the full rate the stream
//! settles at the stride that fits, with short probes.
//!
//! ```text
//!  admit(now, srtt) per target --> windowed min RTT (15-30 s) --> queue = srtt - min
//!     queue > budget, not draining -> stride x 2 (at most once per RTT); after a failed
//!                                     probe, wait x 2
//!     queue < budget / 3  -> after the probe wait: stride - 1
//!  a window spent queued at the largest stride keeps the older window's minimum
//!  with_overload(k): at the largest stride (from one RTT after reaching it), the queue
//!                    up by 2 budgets since then and still rising over the last 2 s ->
//!                    stride x 2 (up to k x the largest); overloaded, an RTT standing
//!                    within a budget for 10 s with a queue -> undone, none again for
//!                    30 s; probes back (with their own waits) halve it first
//!  send the target when count % stride == 0
//! ```
//!
//! The same holds for an operator's hand frames (60 Hz, about 200 bytes each, over 100 kb/s
//! with framing) on a slow uplink: a browser's WebSocket never refuses a send, so without
//! pacing every frame waits behind the earlier ones, in the browser and in the socket.
//! And for the robot states the server sends an operator (30 Hz) over a narrow downlink,
//! where TCP queues whatever the path cannot carry: measured through a 12 kb/s relay
//! (`tests/tests/narrow_downlink.rs`), the operator saw the arm arrive 4.8 s, then 8 s,
//! after the server did; paced, 0.13-0.58 s. The RTT there includes the page's own
//! lateness in answering (a busy page answers 150 ms late on loopback), so that stream
//! gets a larger budget ([`Pacer::with_queue_budget`]).
//!
//! Written here rather than taken from a congestion-control crate: the only knob is which
//! trajectory samples to send (the session's frames, acks and RTT estimate stay as they are),
//! and the signal is the RTT the session already measures. Times are microseconds on the
//! caller's clock (the session's); the pacer reads no clock.

/// Most samples skipped between two sent ones, plus one, by default (motion targets to a
/// robot, which interpolates between the targets it gets).
pub const MAX_STRIDE: u32 = 4;
/// Queueing delay tolerated before the pacer slows the stream (microseconds).
pub const QUEUE_BUDGET_US: u64 = 50_000;
/// An RTT this much lower than at the previous check means the queue is draining
/// (microseconds).
const DRAIN_MARGIN_US: u64 = 2_000;
/// Time from the first RTT sample before the pacer judges the path (microseconds).
const WARM_UP: u64 = 1_000_000;
/// How often the RTT is compared with its minimum (microseconds).
const CHECK: u64 = 200_000;
/// Length of each of the two windows of the minimum RTT (microseconds).
const WINDOW: u64 = 15_000_000;
/// Span over which a queue that grows at the largest stride is measured (microseconds).
const GROWTH_SPAN: u64 = 2_000_000;
/// How long an RTT standing still with a queue undoes an overload step (microseconds).
const OVERLOAD_TRIAL: u64 = 10_000_000;
/// Wait after an overload step that did not shrink the queue (microseconds).
const OVERLOAD_BACKOFF: u64 = 30_000_000;
/// Shortest and longest wait on an empty queue before sending more again (microseconds).
const PROBE_MIN: u64 = 2_000_000;
const PROBE_MAX: u64 = 30_000_000;

/// The pacer of one stream (a robot connection's motion targets, one hand's frames).
#[derive(Debug, Clone)]
pub struct Pacer {
    stride: u32,
    max_stride: u32,
    /// Beyond the largest stride, a factor for a path that cannot carry even that (1: none).
    overload: u32,
    max_overload: u32,
    /// From when growth at the largest stride is judged, and the RTT then (taken at the
    /// first check from that time on).
    growth_from: Option<(u64, Option<u64>)>,
    /// The RTT at the last growth check.
    growth_last: Option<u64>,
    /// Since when, and around what RTT, the RTT has stood still while overloaded.
    overload_flat: Option<(u64, u64)>,
    /// Wait on an empty queue before undoing an overload step, and whether the last change
    /// was such an undoing (kept apart from the stride's own probes, so that probing
    /// between the overload strides does not slow the way back to the full rate).
    overload_probe_after: u64,
    overload_probing: bool,
    /// No overload step before this time (after one that did not help).
    overload_hold: Option<u64>,
    /// Queueing delay tolerated before the pacer slows the stream (microseconds).
    budget: u64,
    count: u64,
    skipped: u64,
    /// Minimum RTT of the previous and of the current window (microseconds).
    min: [Option<u64>; 2],
    window_start: Option<u64>,
    next_check: Option<u64>,
    calm_since: Option<u64>,
    probe_after: u64,
    /// The last change sent more (a probe): a queue now means the probe failed.
    probing: bool,
    hold_until: Option<u64>,
    /// The lowest RTT of the previous check interval.
    last_rtt: Option<u64>,
    /// The lowest RTT since the last check.
    lowest: Option<u64>,
    /// The RTT given last, and whether it changed since the last check (a new sample).
    seen: Option<u64>,
    sampled: bool,
    /// When the first RTT arrived.
    first_seen: Option<u64>,
}

impl Default for Pacer {
    fn default() -> Self {
        Pacer {
            stride: 1,
            max_stride: MAX_STRIDE,
            overload: 1,
            max_overload: 1,
            growth_from: None,
            growth_last: None,
            overload_flat: None,
            overload_probe_after: PROBE_MIN,
            overload_probing: false,
            overload_hold: None,
            budget: QUEUE_BUDGET_US,
            count: 0,
            skipped: 0,
            min: [None, None],
            window_start: None,
            next_check: None,
            calm_since: None,
            probe_after: PROBE_MIN,
            probing: false,
            hold_until: None,
            last_rtt: None,
            lowest: None,
            seen: None,
            sampled: false,
            first_seen: None,
        }
    }
}

impl Pacer {
    /// A pacer that sends at least every `max_stride`-th sample (at least 1).
    pub fn with_max_stride(max_stride: u32) -> Self {
        Pacer {
            max_stride: max_stride.max(1),
            ..Pacer::default()
        }
    }

    /// The same pacer going on past its largest stride, up to `limit` (rounded down to a
    /// power of two, at most 64) times it, on a path that cannot carry even that: while at
    /// the largest stride the queue still grows (its lowest RTT more than twice the budget
    /// above what it was one RTT after the stream got there, and still rising over the last
    /// two seconds), the stride doubles again. Overloaded, an RTT that stands within a
    /// budget for ten seconds with a queue (a path whose delay rose, not a queue the stream
    /// could shorten) undoes the step, and no other is taken for thirty; once the queue has
    /// gone, the probes back halve it first, with waits of their own.
    pub fn with_overload(self, limit: u32) -> Self {
        let limit = limit.clamp(1, 64);
        Pacer {
            max_overload: 1 << (31 - limit.leading_zeros()),
            ..self
        }
    }

    /// The same pacer tolerating `budget_us` of queueing delay (at least 1 ms) instead of
    /// [`QUEUE_BUDGET_US`], for a stream whose receiver can wait longer.
    pub fn with_queue_budget(self, budget_us: u64) -> Self {
        Pacer {
            budget: budget_us.max(1_000),
            ..self
        }
    }

    /// Sends every `stride`-th sample (1: all of them).
    pub fn stride(&self) -> u32 {
        self.stride.saturating_mul(self.overload)
    }

    /// Samples not sent so far.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// Whether to send the next sample at `now_us`, given the session's smoothed RTT
    /// (`None` before the first RTT sample): every [`Pacer::stride`]-th sample goes.
    pub fn admit(&mut self, now_us: u64, srtt_us: Option<u64>) -> bool {
        self.observe(now_us, srtt_us);
        let send = self.count.is_multiple_of(u64::from(self.stride()));
        self.count += 1;
        if !send {
            self.skipped += 1;
        }
        send
    }

    /// Takes the session's smoothed RTT at `now_us` into account without deciding about a
    /// sample: for a stream gated by rate rather than by count, which stretches its sample
    /// interval by [`Pacer::stride`] (a client whose own frame rate is already low then
    /// loses nothing).
    pub fn observe(&mut self, now_us: u64, srtt_us: Option<u64>) {
        if let Some(r) = srtt_us {
            self.judge(now_us, r);
        }
    }

    fn judge(&mut self, now: u64, rtt: u64) {
        // the lowest RTT since the last check: a standing queue keeps it high, a single late
        // ack (a peer that acks one channel only when it next sends) does not
        self.lowest = Some(self.lowest.map_or(rtt, |m| m.min(rtt)));
        self.sampled |= self.seen != Some(rtt);
        self.seen = Some(rtt);
        let first = *self.first_seen.get_or_insert(now);
        if self.next_check.is_some_and(|t| now < t) {
            return;
        }
        self.next_check = Some(now + CHECK);
        let rtt = self.lowest.take().unwrap_or(rtt);
        // an RTT that has not been sampled since the last check says nothing new
        let fresh = std::mem::take(&mut self.sampled);
        // the session's first RTT samples (the handshake) are not what the stream sees: the
        // minimum starts after a warm-up, from the per-check lowest values
        if now.saturating_sub(first) < WARM_UP {
            return;
        }
        let start = *self.window_start.get_or_insert(now);
        if now.saturating_sub(start) >= WINDOW {
            // A window spent queued at the largest stride says the stream still does not
            // fit, not that the path got slower: its minimum does not replace the older one
            // (else a queue standing longer than the windows becomes the floor, and the
            // stream probes back into it).
            let queued_throughout = self.stride >= self.max_stride
                && matches!(self.min, [Some(old), Some(cur)] if cur > old + self.budget.max(old / 4));
            self.min = if queued_throughout {
                [self.min[0], None]
            } else {
                [self.min[1], None]
            };
            self.window_start = Some(now);
        }
        self.min[1] = Some(self.min[1].map_or(rtt, |m| m.min(rtt)));
        let min = self.min.iter().flatten().min().copied().unwrap_or(rtt);
        let budget = self.budget.max(min / 4);
        let queue = rtt.saturating_sub(min);
        // a queue that is already draining needs no further slowing
        let draining = self.last_rtt.is_some_and(|l| rtt + DRAIN_MARGIN_US < l);
        self.last_rtt = Some(rtt);
        self.judge_overload(now, rtt, queue, budget);
        if queue > budget {
            self.calm_since = None;
            if fresh
                && !draining
                && self.hold_until.is_none_or(|t| now >= t)
                && self.stride < self.max_stride
            {
                self.stride = (self.stride * 2).min(self.max_stride);
                self.count = 0;
                if std::mem::take(&mut self.probing) {
                    self.probe_after = (self.probe_after * 2).min(PROBE_MAX);
                }
                // let the change reach the queue before judging it
                self.hold_until = Some(now + rtt + CHECK);
            }
        } else if queue < budget / 3 {
            let since = *self.calm_since.get_or_insert(now);
            let calm = now.saturating_sub(since);
            if self.overload > 1 && calm >= self.overload_probe_after {
                self.overload /= 2;
                self.count = 0;
                self.calm_since = None;
                self.overload_probing = true;
                self.growth_from = None;
                self.overload_flat = None;
            } else if self.overload == 1 && self.stride > 1 && calm >= self.probe_after {
                self.stride -= 1;
                self.count = 0;
                self.calm_since = None;
                self.probing = true;
            } else if self.stride == 1 && calm >= PROBE_MAX {
                // a long calm at the full rate: the path is fast again
                self.probe_after = PROBE_MIN;
                self.probing = false;
                self.overload_probe_after = PROBE_MIN;
                self.overload_probing = false;
            }
        } else {
            self.calm_since = None;
        }
    }
}

impl Pacer {
    /// At the largest stride, a queue that keeps growing doubles the overload factor; a
    /// step that did not shrink the queue is undone.
    fn judge_overload(&mut self, now: u64, rtt: u64, queue: u64, budget: u64) {
        if self.max_overload <= 1 || self.stride < self.max_stride {
            self.growth_from = None;
            self.growth_last = None;
            return;
        }
        // Overloaded, an RTT that rises says the stream still does not fit, one that falls
        // that the queue drains; one that stands still for ten seconds with a queue says the
        // path's delay rose (no queue the stream could shorten): the step is undone, and
        // none is taken for thirty seconds.
        if self.overload > 1 {
            match self.overload_flat {
                Some((since, level)) if rtt.abs_diff(level) <= budget => {
                    if queue > budget && now.saturating_sub(since) >= OVERLOAD_TRIAL {
                        self.overload /= 2;
                        self.count = 0;
                        self.overload_hold = Some(now.saturating_add(OVERLOAD_BACKOFF));
                        self.overload_flat = None;
                        self.growth_from = None;
                    }
                }
                _ => self.overload_flat = Some((now, rtt)),
            }
        } else {
            self.overload_flat = None;
        }
        // judged from one RTT after the largest stride (or the last step) took effect
        let (since, base) = *self.growth_from.get_or_insert((now + rtt, None));
        if now < since {
            return;
        }
        let base = match base {
            Some(b) => b,
            None => {
                self.growth_from = Some((since, Some(rtt)));
                self.growth_last = Some(rtt);
                return;
            }
        };
        if now.saturating_sub(since) < GROWTH_SPAN {
            return;
        }
        let last = self.growth_last.replace(rtt).unwrap_or(rtt);
        self.growth_from = Some((now, Some(base)));
        let growing = queue > budget && rtt > base + 2 * budget && rtt > last + budget / 10;
        let held = self.overload_hold.is_some_and(|t| now < t);
        if growing && !held && self.overload < self.max_overload {
            self.overload = (self.overload * 2).min(self.max_overload);
            self.count = 0;
            if std::mem::take(&mut self.overload_probing) {
                self.overload_probe_after = (self.overload_probe_after * 2).min(PROBE_MAX);
            }
            self.overload_flat = None;
            self.growth_from = None;
            self.growth_last = None;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Feeds `secs` of 60 Hz targets with the RTT `rtt(t)` (plus up to 0.6 ms of sampling
    /// noise, as a smoothed RTT moves with every sample); returns the targets sent.
    fn run(p: &mut Pacer, t0: u64, secs: f64, rtt: impl Fn(f64) -> u64) -> usize {
        let n = (secs * 60.0) as usize;
        (0..n)
            .filter(|i| {
                let t = *i as f64 / 60.0;
                let noise = (*i as u64 * 7919 % 7) * 100;
                p.admit(t0 + (t * 1e6) as u64, Some(rtt(t) + noise))
            })
            .count()
    }

    #[test]
    fn a_path_without_queueing_gets_every_target() {
        let mut p = Pacer::default();
        // jitter of 20 ms around 5 ms: below the budget
        let sent = run(&mut p, 1_000_000_000, 60.0, |t| {
            5_000 + (((t * 7.0).sin() + 1.0) * 10_000.0) as u64
        });
        assert_eq!(sent, 3600);
        assert_eq!(p.stride(), 1);
        assert_eq!(p.skipped(), 0);
    }

    #[test]
    fn a_standing_queue_slows_the_stream_and_an_empty_one_brings_it_back() {
        let mut p = Pacer::default();
        let t0 = 1_000_000_000;
        run(&mut p, t0, 5.0, |_| 4_000);
        // the queue fills: 385 ms of it
        let sent = run(&mut p, t0 + 5_000_000, 3.0, |_| 389_000);
        assert!(p.stride() > 1, "stride {}", p.stride());
        assert!(sent < 180, "sent {sent} of 180");
        // and drains: after the probe wait the pacer sends every target again
        run(&mut p, t0 + 8_000_000, 40.0, |_| 4_000);
        assert_eq!(p.stride(), 1);
    }

    /// Feeds `secs` of 60 Hz samples into a queue served at `capacity` samples a second
    /// behind a path of `base_us`, the RTT (the path plus the queue's delay) taken from the
    /// queue; returns the queue's delay at the end (microseconds), its largest and the
    /// largest stride.
    fn run_queue(p: &mut Pacer, q: &mut f64, t0: u64, secs: f64, capacity: f64) -> (u64, u64, u32) {
        let base_us = 20_000.0;
        let mut worst = 0u64;
        let mut stride = 0;
        for i in 0..(secs * 60.0) as usize {
            let t = t0 + (i as f64 / 60.0 * 1e6) as u64;
            let delay = (*q / capacity * 1e6) as u64;
            worst = worst.max(delay);
            stride = stride.max(p.stride());
            if p.admit(t, Some(base_us as u64 + delay)) {
                *q += 1.0;
            }
            *q = (*q - capacity / 60.0).max(0.0);
        }
        ((*q / capacity * 1e6) as u64, worst, stride)
    }

    /// A pacer of every 8th sample at most, overloadable to every 16th, already paced to
    /// every 8th (its queue empty).
    fn overloadable_at_every_8th() -> Pacer {
        let mut p = Pacer::with_max_stride(8).with_overload(2);
        p.stride = 8;
        p
    }

    #[test]
    fn a_queue_that_grows_at_the_largest_stride_is_met_with_fewer_samples_only_with_overload() {
        let t0 = 1_000_000_000;
        // every 8th of 60 samples a second is 7.5 a second; the path carries 6, then 7.2 (a
        // queue growing by 18 ms a second there, too slowly for two seconds to show it)
        // (both start paced to their largest stride, the queue empty)
        for capacity in [6.0, 7.2] {
            let (mut q_plain, mut q_over) = (0.0, 0.0);
            let mut plain = Pacer::with_max_stride(8);
            let mut over = overloadable_at_every_8th();
            plain.stride = 8;
            let (end_plain, _, _) = run_queue(&mut plain, &mut q_plain, t0, 240.0, capacity);
            let (end_over, _, _) = run_queue(&mut over, &mut q_over, t0, 240.0, capacity);
            assert_eq!(plain.stride(), 8);
            assert!(end_plain > 5_000_000, "{capacity}: {end_plain} us");
            assert!(
                end_over < 1_000_000,
                "{capacity}: {end_over} us, stride {}",
                over.stride()
            );
        }
        // a path that carries every 8th sample (and a sixth more) gets no overload
        let mut q = 0.0;
        let mut fits = overloadable_at_every_8th();
        let (end, worst, stride) = run_queue(&mut fits, &mut q, t0, 240.0, 8.75);
        assert!(end < 200_000 && worst < 400_000, "{end} {worst} us");
        assert!(stride <= 8, "stride {stride}");
    }

    #[test]
    fn an_overload_is_kept_while_the_queue_still_grows_and_undone_once_it_stands() {
        let t0 = 1_000_000_000;
        // a path carrying 3 samples a second: even every 16th (3.75) queues, more slowly
        // than every 8th; the overload stays while the queue grows
        let mut p = overloadable_at_every_8th();
        let mut q = 0.0;
        let mut at_16 = 0;
        for k in 0..30 {
            run_queue(&mut p, &mut q, t0 + k * 10_000_000, 10.0, 3.0);
            at_16 += usize::from(p.stride() == 16);
        }
        assert!(at_16 >= 28, "at every 16th {at_16} of 30 ten-second spans");
        // after the queue drained at a rate that fits, the path's delay steps up by 300 ms
        // for good: the overload is undone
        let mut p = overloadable_at_every_8th();
        let mut q = 0.0;
        run_queue(&mut p, &mut q, t0, 120.0, 6.0);
        assert_eq!(p.stride(), 16);
        run(&mut p, t0 + 120_000_000, 60.0, |_| 320_000);
        assert_eq!(p.stride(), 8);
    }

    #[test]
    fn probing_between_the_overload_strides_does_not_slow_the_way_back() {
        // two minutes on a path that carries 6 samples a second (probes between every 8th
        // and 16th), then a fast path: back to every sample within a minute
        let t0 = 1_000_000_000;
        let mut p = overloadable_at_every_8th();
        let mut q = 0.0;
        run_queue(&mut p, &mut q, t0, 120.0, 6.0);
        let mut back = None;
        for k in 0..120 {
            run_queue(
                &mut p,
                &mut q,
                t0 + 120_000_000 + k * 1_000_000,
                1.0,
                1000.0,
            );
            if p.stride() == 1 {
                back = Some(k + 1);
                break;
            }
        }
        assert!(
            back.is_some_and(|s| s <= 60),
            "back to every sample after {back:?} s"
        );
    }

    #[test]
    fn an_overload_that_does_not_shorten_the_queue_is_undone() {
        // the path's delay rises by 400 ms and stays (no queue the stream could shorten)
        let t0 = 1_000_000_000;
        let mut p = Pacer::with_max_stride(8).with_overload(4);
        let step = |t: f64| 20_000 + ((t - 5.0).clamp(0.0, 4.0) * 100_000.0) as u64;
        run(&mut p, t0, 12.0, step);
        let during = p.stride();
        run(&mut p, t0 + 12_000_000, 30.0, step);
        assert!(during <= 16, "stride {during}");
        assert_eq!(p.stride(), 8);
        // the limit is a power of two, and the stride never overflows
        assert_eq!(Pacer::with_max_stride(8).with_overload(3).max_overload, 2);
        assert_eq!(
            Pacer::with_max_stride(u32::MAX)
                .with_overload(64)
                .max_overload,
            64
        );
        let mut big = Pacer::with_max_stride(u32::MAX).with_overload(64);
        big.stride = u32::MAX;
        big.overload = 64;
        assert_eq!(big.stride(), u32::MAX);
    }

    #[test]
    fn a_larger_budget_tolerates_a_late_receiver_but_not_a_standing_queue() {
        let t0 = 1_000_000_000;
        // a receiver that answers 150 ms late from some point on: over the default
        // budget, within a 250 ms one
        let mut strict = Pacer::default();
        let mut lenient = Pacer::default().with_queue_budget(250_000);
        for p in [&mut strict, &mut lenient] {
            run(p, t0, 3.0, |_| 5_000);
            run(p, t0 + 3_000_000, 3.0, |_| 155_000);
        }
        assert!(strict.stride() > 1, "stride {}", strict.stride());
        assert_eq!(lenient.stride(), 1);
        assert_eq!(lenient.skipped(), 0);
        // a queue of 400 ms is over either
        run(&mut lenient, t0 + 6_000_000, 3.0, |_| 405_000);
        assert!(lenient.stride() > 1, "stride {}", lenient.stride());
    }

    #[test]
    fn the_stride_is_bounded_and_grows_at_most_once_per_rtt() {
        let mut p = Pacer::default();
        let t0 = 1_000_000_000;
        run(&mut p, t0, 2.0, |_| 10_000);
        run(&mut p, t0 + 2_000_000, 0.5, |_| 900_000);
        // one step within the first RTT (0.9 s) of the queue showing
        assert_eq!(p.stride(), 2);
        run(&mut p, t0 + 2_500_000, 20.0, |_| 900_000);
        assert_eq!(p.stride(), MAX_STRIDE);
    }

    #[test]
    fn a_draining_queue_is_not_slowed_further() {
        let mut p = Pacer::default();
        let t0 = 1_000_000_000;
        run(&mut p, t0, 2.0, |_| 5_000);
        run(&mut p, t0 + 2_000_000, 0.3, |_| 400_000);
        assert_eq!(p.stride(), 2);
        // the queue drains by 100 ms a second: above the budget for 3 s, but falling
        run(&mut p, t0 + 2_300_000, 3.0, |t| {
            400_000 - (t * 100_000.0) as u64
        });
        assert_eq!(p.stride(), 2);
    }

    #[test]
    fn an_rtt_without_new_samples_does_not_slow_the_stream_further() {
        let mut p = Pacer::default();
        let t0 = 1_000_000_000;
        run(&mut p, t0, 2.0, |_| 5_000);
        // samples showing a queue for 0.6 s, then none for 5 s
        run(&mut p, t0 + 2_000_000, 0.6, |_| 400_000);
        let stride = p.stride();
        assert!(stride > 1);
        for i in 0..300 {
            p.admit(t0 + 2_600_000 + i * 17_000, Some(400_000));
        }
        assert_eq!(p.stride(), stride);
    }

    #[test]
    fn a_late_ack_is_not_a_queue() {
        // a peer that acks a slow channel only when it next sends: the smoothed RTT jumps to
        // 77 ms and decays over the next samples, within one check interval
        let mut p = Pacer::default();
        let t0 = 1_000_000_000;
        run(&mut p, t0, 2.0, |_| 200);
        run(&mut p, t0 + 2_000_000, 10.0, |t| {
            let since = (t * 60.0) as u64 % 30;
            200 + 77_000 / (1 << since.min(16))
        });
        assert_eq!(p.stride(), 1);
        assert_eq!(p.skipped(), 0);
    }

    #[test]
    fn a_queue_standing_longer_than_the_windows_does_not_become_the_floor() {
        // a path too slow for even every fourth target: the queue stands at 500 ms for a
        // minute whatever the stride; the pacer stays at its largest stride instead of taking
        // the queued RTT for the path's (which, two windows on, made it probe back to every
        // target: stride 1 here before)
        let mut p = Pacer::default();
        let t0 = 1_000_000_000;
        run(&mut p, t0, 5.0, |_| 20_000);
        run(&mut p, t0 + 5_000_000, 60.0, |_| 520_000);
        assert_eq!(p.stride(), MAX_STRIDE);
        // once it drains, the older minimum still stands and the stream comes back
        run(&mut p, t0 + 65_000_000, 60.0, |_| 20_000);
        assert_eq!(p.stride(), 1);
    }

    #[test]
    fn long_paths_tolerate_more_jitter() {
        // a 600 ms path (satellite) jittering by 100 ms: a quarter of the minimum is the budget
        let mut p = Pacer::default();
        run(&mut p, 1_000_000_000, 30.0, |t| {
            600_000 + (((t * 3.0).sin() + 1.0) * 50_000.0) as u64
        });
        assert_eq!(p.stride(), 1);
    }
}
