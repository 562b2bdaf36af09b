//! Two sessions joined by two simulated link directions, driven in virtual time.
//!
//! ```text
//!   a: Session --poll_transmit--> ab: Link --poll_deliver--> b.handle_input
//!   a.handle_input <--poll_deliver-- ba: Link <--poll_transmit-- b: Session
//! ```
//!
//! [`Pair::drive_until`] jumps from one event to the next (a timer, a packet arrival),
//! never sleeping; events of both sides are collected with their time.

use crate::netsim::{Fate, Link};
use crate::session::{Event, Session, Time};

/// Two sessions and the links between them.
#[derive(Debug)]
pub struct Pair {
    /// The first session.
    pub a: Session,
    /// The second session.
    pub b: Session,
    /// Link from `a` to `b`.
    pub ab: Link,
    /// Link from `b` to `a`.
    pub ba: Link,
    /// Virtual time.
    pub now: Time,
    /// Events of `a`, with the time they were polled.
    pub a_events: Vec<(Time, Event)>,
    /// Events of `b`, with the time they were polled.
    pub b_events: Vec<(Time, Event)>,
    /// Packets `a` sent (as emitted, before any impairment) with their fate, in order,
    /// when recording is on.
    pub ab_fates: Vec<(Time, Vec<u8>, Fate)>,
    /// Record fates of `a`'s packets.
    pub record_fates: bool,
}

impl Pair {
    /// Joins `a` and `b` with the two link directions.
    pub fn new(a: Session, b: Session, ab: Link, ba: Link) -> Pair {
        Pair {
            a,
            b,
            ab,
            ba,
            now: Time::ZERO,
            a_events: Vec::new(),
            b_events: Vec::new(),
            ab_fates: Vec::new(),
            record_fates: false,
        }
    }

    /// Drains both sessions' transmissions into the links and their events into the
    /// event lists.
    pub fn flush(&mut self) {
        let now = self.now;
        while let Some(p) = self.a.poll_transmit(now) {
            if self.record_fates {
                let copy = p.clone();
                let f = self.ab.send(now, p);
                self.ab_fates.push((now, copy, f));
            } else {
                self.ab.send(now, p);
            }
        }
        while let Some(p) = self.b.poll_transmit(now) {
            self.ba.send(now, p);
        }
        while let Some(e) = self.a.poll_event() {
            self.a_events.push((now, e));
        }
        while let Some(e) = self.b.poll_event() {
            self.b_events.push((now, e));
        }
    }

    /// The next instant something happens, if anything is pending.
    pub fn next_event(&self) -> Option<Time> {
        [
            self.a.poll_timeout(),
            self.b.poll_timeout(),
            self.ab.next_delivery(),
            self.ba.next_delivery(),
        ]
        .into_iter()
        .flatten()
        .min()
    }

    /// Runs every arrival and timer up to and including `until`, then sets the clock to
    /// `until`.
    pub fn drive_until(&mut self, until: Time) {
        self.flush();
        while let Some(t) = self.next_event() {
            if t > until {
                break;
            }
            // A timer already due is run now; time never goes backwards.
            let t = if t <= self.now { self.now } else { t };
            let before = (self.now, self.ab.in_flight(), self.ba.in_flight());
            self.step(t);
            let after = (self.now, self.ab.in_flight(), self.ba.in_flight());
            if before == after && self.next_event().is_some_and(|n| n <= self.now) {
                // A timer that stays due without effect: move on by a microsecond.
                if self.now.plus(1) > until {
                    break;
                }
                self.step(self.now.plus(1));
            }
        }
        if until > self.now {
            self.step(until);
        }
    }

    /// Runs until nothing is pending (no timer armed, nothing in flight) or the next
    /// event lies beyond `limit`; the clock stays at the last event.
    pub fn drive(&mut self, limit: Time) {
        self.flush();
        while let Some(t) = self.next_event() {
            if t > limit || t < self.now {
                break;
            }
            let before = self.now;
            self.drive_until(t);
            if self.now == before && self.next_event() == Some(t) {
                break;
            }
        }
    }

    fn step(&mut self, t: Time) {
        self.now = t;
        while let Some(p) = self.ab.poll_deliver(t) {
            self.b.handle_input(t, &p);
        }
        while let Some(p) = self.ba.poll_deliver(t) {
            self.a.handle_input(t, &p);
        }
        self.a.handle_timeout(t);
        self.b.handle_timeout(t);
        self.flush();
    }
}
