//! How late a sample stream arrives, from the sender's capture times alone: the server's
//! check that an operator's hand frames are fresh enough to be followed.
//!
//! Sender and receiver clocks are not synchronised, so a sample's one-way delay
//! `arrival - capture` carries an unknown offset. What the offset does not change is the
//! difference to the smallest delay seen, which is the path's own delay with nothing
//! queued: `lateness = (arrival - capture) - reference`. On a path too slow for the stream
//! every sample waits behind the earlier ones and the lateness grows by the second; a robot
//! following those samples would replay the operator's hand seconds after it moved.
//!
//! ```text
//!   observe(capture, arrival): d = arrival - capture
//!     reference = min(d, reference + DRIFT x (arrival - previous arrival))
//!     lateness  = d - reference
//! ```
//!
//! The reference may rise by at most [`DRIFT_PPM`] of the time that passes, which follows
//! any real drift between two clocks (crystals are within about 100 ppm) while a queue of a
//! second would take over an hour to be taken as the path's delay. A reference that only
//! ever fell would take a drift of 100 ppm for a second of lateness within three hours.
//!
//! Written here rather than taken from a crate: it is a minimum with a bounded rise, on
//! the session's microsecond times; it reads no clock.

/// How fast the reference may rise: parts per million of the time that passes.
pub const DRIFT_PPM: u64 = 200;

/// A capture time this far (microseconds) before the latest one seen starts the stream
/// over: the sender's clock stepped back (a restarted page), or the latest was no true
/// capture time (a sample stamped an hour ahead). Either would otherwise leave the
/// reference far below every later delay, and every later sample late for good. Samples of
/// an honest stream come in capture order within a frame or two (the two hands' channels).
pub const STEP_BACK_US: u64 = 1_000_000;

/// The lateness of one stream (one operator's hand frames).
#[derive(Debug, Clone, Default)]
pub struct Lateness {
    /// The smallest one-way delay, risen by the drift allowance since (microseconds,
    /// receiver clock minus sender clock).
    reference: Option<i128>,
    /// The previous arrival (receiver microseconds).
    last_arrival: u64,
    /// The latest capture time seen (sender microseconds).
    last_capture: u64,
    /// The last lateness computed (microseconds).
    last: u64,
}

impl Lateness {
    /// A stream with no sample yet.
    pub fn new() -> Lateness {
        Lateness::default()
    }

    /// Takes a sample captured at `capture_us` (sender clock) that arrived at `arrival_us`
    /// (receiver clock) and returns its lateness in microseconds: how much longer than the
    /// quickest sample of the stream it took. Any pair of times is accepted; a capture time
    /// more than [`STEP_BACK_US`] before the latest starts the stream over.
    pub fn observe(&mut self, capture_us: u64, arrival_us: u64) -> u64 {
        if capture_us.saturating_add(STEP_BACK_US) < self.last_capture {
            self.reference = None;
            self.last_capture = 0;
        }
        self.last_capture = self.last_capture.max(capture_us);
        let d = i128::from(arrival_us) - i128::from(capture_us);
        let reference = match self.reference {
            None => d,
            Some(r) => {
                let elapsed = arrival_us.saturating_sub(self.last_arrival);
                let rise = i128::from(elapsed) * i128::from(DRIFT_PPM) / 1_000_000;
                d.min(r + rise)
            }
        };
        self.reference = Some(reference);
        self.last_arrival = self.last_arrival.max(arrival_us);
        self.last = u64::try_from(d - reference).unwrap_or(u64::MAX);
        self.last
    }

    /// The lateness of the last sample (microseconds; 0 before the first).
    pub fn last(&self) -> u64 {
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_sample_stamped_far_ahead_or_a_clock_stepped_back_is_not_late_for_good() {
        for step in [3_600_000_000i64, -10_000_000] {
            let mut l = Lateness::new();
            let at = |k: u64| 20_000_000 + k * 11_111;
            for k in 0..100 {
                assert!(l.observe(at(k), at(k) + 30_000) < 1_000);
            }
            if step > 0 {
                // one sample stamped an hour ahead, then the stream as before
                l.observe(at(100) + step as u64, at(100) + 30_000);
                for k in 101..200 {
                    assert!(l.observe(at(k), at(k) + 30_000) < 1_000, "sample {k}");
                }
            } else {
                // the sender's clock goes back 10 s and runs on from there
                for k in 100..200 {
                    let capture = at(k) - 10_000_000;
                    assert!(l.observe(capture, at(k) + 30_000) < 1_000, "sample {k}");
                }
            }
        }
        // The two hands' streams a frame apart are no step back: a queue is still measured.
        let mut l = Lateness::new();
        l.observe(100_000, 130_000);
        l.observe(111_111, 141_111);
        // (less the reference's allowed rise over the half second: 0.1 ms)
        let late = l.observe(100_000, 630_000);
        assert!((499_000..=500_000).contains(&late), "{late}");
    }

    #[test]
    fn a_constant_offset_and_path_delay_are_not_lateness() {
        let mut l = Lateness::new();
        // Sender clock 5 s behind, 30 ms path, 90 Hz, some jitter.
        for k in 0..900u64 {
            let capture = k * 11_111;
            let jitter = (k * 7919) % 4_000;
            let late = l.observe(capture, capture + 5_000_000 + 30_000 + jitter);
            assert!(late <= 4_000, "sample {k}: {late} us");
        }
    }

    #[test]
    fn a_growing_queue_is_measured() {
        let mut l = Lateness::new();
        // A path that carries one sample per 20 ms while 90 a second are sent: every
        // sample waits behind the earlier ones.
        let mut free_at = 0u64;
        let mut last = 0;
        for k in 0..450u64 {
            let capture = k * 11_111;
            let arrival = capture.max(free_at) + 30_000;
            free_at = capture.max(free_at) + 20_000;
            last = l.observe(capture, arrival);
        }
        // After 5 s of capture the last sample arrives 4 s late (9 s to send 5 s of
        // samples), less the reference's allowed rise over those 9 s (1.8 ms).
        let expected = 449 * 20_000 - 449 * 11_111;
        assert!(
            (last as i64 - expected as i64).abs() < 3_000,
            "{last} vs {expected}"
        );
    }

    #[test]
    fn clock_drift_is_followed_but_a_lasting_queue_is_not_absorbed() {
        // The sender's clock runs 100 ppm slow: the delay grows 0.1 ms a second.
        let mut l = Lateness::new();
        let mut late = 0;
        for k in 0..3_600u64 {
            let capture = k * 1_000_000;
            let arrival = capture + capture / 10_000 + 20_000;
            late = l.observe(capture, arrival);
        }
        assert!(
            late <= 1_000,
            "an hour of drift taken for {late} us of lateness"
        );
        // A queue of a second that lasts ten minutes is still a second late at the end.
        for k in 3_600..4_200u64 {
            let capture = k * 1_000_000;
            late = l.observe(capture, capture + capture / 10_000 + 1_020_000);
        }
        assert!(late >= 850_000, "{late}");
    }

    #[test]
    fn a_quicker_sample_lowers_the_reference() {
        let mut l = Lateness::new();
        let near = |a: u64, b: u64| a.abs_diff(b) <= 100;
        assert_eq!(l.observe(0, 100_000), 0);
        // 50 ms slower, less the reference's rise over 60 ms (12 us).
        assert!(near(l.observe(10_000, 160_000), 50_000));
        // 10 ms quicker than the first: the new reference.
        assert_eq!(l.observe(40_000, 130_000), 0);
        assert!(near(l.observe(50_000, 190_000), 50_000));
        assert!(near(l.last(), 50_000));
    }

    proptest! {
        #[test]
        fn any_times_are_taken(pairs in proptest::collection::vec((any::<u64>(), any::<u64>()), 1..50)) {
            let mut l = Lateness::new();
            for (c, a) in pairs {
                let late = l.observe(c, a);
                prop_assert_eq!(late, l.last());
            }
        }
    }
}
