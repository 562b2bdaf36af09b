//! Prometheus metrics (`GET /metrics`, text exposition format 0.0.4).
//!
//! Counters are plain atomics updated on the hot path without locks; [`Metrics::render`]
//! writes the text format. Written here rather than with the `prometheus` crate: the set
//! is small and fixed, and that crate brings a protobuf stack this server does not need.
//!
//! Series (all `farhand_*`): frames in/out per channel, frame errors per reason (CRC
//! failures among them), byes sent per reason, the protocol sessions' retransmissions,
//! fitted and skipped samples, duplicates dropped and NACKs sent,
//! simulated-link drops/corruptions/duplicates per leg, relay latency histogram (hand
//! frame in -> motion target written to the robot's socket), RTT and queue depth per
//! connection (from the hub), connections per role.

use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::time::Duration;

use farhand_protocol::message::ByeReason;

/// Channels with their own series (the well-known ones); others are counted as `other`.
const CHANNELS: usize = 9;

/// Frame decode error names, as `FrameError::name`.
pub const FRAME_ERRORS: [&str; 16] = [
    "too_short",
    "bad_magic",
    "unsupported_version",
    "payload_too_large",
    "length_mismatch",
    "crc_mismatch",
    "unknown_kind",
    "malformed_payload",
    "oversized",
    "text_message",
    "unsolicited",
    // Sealed UDP ([`crate::seal`]): a frame whose tag fails, a plain frame where a sealed
    // one is due, a hello whose challenge nonce this server did not issue (or too long ago),
    // an authenticated-only hello where the server takes encrypted robots only, an
    // encrypted hello over the server's budget of key exchanges.
    "bad_tag",
    "unsealed",
    "bad_cookie",
    "unencrypted",
    "hello_rate",
];

/// Upper bounds of the relay latency histogram, seconds.
pub const LATENCY_BUCKETS: [f64; 14] = [
    25e-6, 50e-6, 100e-6, 200e-6, 400e-6, 800e-6, 1.6e-3, 3.2e-3, 6.4e-3, 12.8e-3, 25.6e-3,
    51.2e-3, 102.4e-3, 204.8e-3,
];

/// A fixed-bucket histogram.
#[derive(Debug, Default)]
pub struct Histogram {
    counts: [AtomicU64; LATENCY_BUCKETS.len() + 1],
    sum_ns: AtomicU64,
}

impl Histogram {
    /// Records one observation.
    pub fn observe(&self, d: Duration) {
        let s = d.as_secs_f64();
        let i = LATENCY_BUCKETS
            .iter()
            .position(|b| s <= *b)
            .unwrap_or(LATENCY_BUCKETS.len());
        self.counts[i].fetch_add(1, Relaxed);
        self.sum_ns
            .fetch_add(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX), Relaxed);
    }

    /// Observations so far.
    pub fn count(&self) -> u64 {
        self.counts.iter().map(|c| c.load(Relaxed)).sum()
    }

    /// The `q` quantile estimated as the upper bound of its bucket (seconds); `None` when
    /// empty or beyond the last bucket.
    pub fn quantile_upper_bound(&self, q: f64) -> Option<f64> {
        let total = self.count();
        if total == 0 {
            return None;
        }
        let want = (q * total as f64).ceil() as u64;
        let mut seen = 0;
        for (i, c) in self.counts.iter().enumerate() {
            seen += c.load(Relaxed);
            if seen >= want {
                return LATENCY_BUCKETS.get(i).copied();
            }
        }
        None
    }

    fn render(&self, out: &mut String, name: &str, help: &str) {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} histogram");
        let mut cum = 0;
        for (i, b) in LATENCY_BUCKETS.iter().enumerate() {
            cum += self.counts[i].load(Relaxed);
            let _ = writeln!(out, "{name}_bucket{{le=\"{b}\"}} {cum}");
        }
        cum += self.counts[LATENCY_BUCKETS.len()].load(Relaxed);
        let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {cum}");
        let sum = self.sum_ns.load(Relaxed) as f64 / 1e9;
        let _ = writeln!(out, "{name}_sum {sum}\n{name}_count {cum}");
    }
}

/// Per-connection gauges the hub reports at scrape time.
#[derive(Debug, Clone)]
pub struct ConnGauge {
    /// Session id.
    pub session: u64,
    /// Role name.
    pub role: &'static str,
    /// Peer name.
    pub name: String,
    /// Frames waiting in the outbound queue.
    pub queue_depth: usize,
    /// Smoothed round-trip time, if measured.
    pub rtt: Option<Duration>,
}

/// All counters of the server.
#[derive(Debug, Default)]
pub struct Metrics {
    frames_in: [AtomicU64; CHANNELS],
    frames_out: [AtomicU64; CHANNELS],
    bytes_in: AtomicU64,
    bytes_out: AtomicU64,
    frame_errors: [AtomicU64; FRAME_ERRORS.len()],
    byes: [AtomicU64; 16],
    /// Frames retransmitted by sessions.
    pub retransmissions: AtomicU64,
    /// Samples filled by gap fitting.
    pub fitted_samples: AtomicU64,
    /// Samples given up on (gaps too long to fit): the receiver resumed from fresh data.
    pub skipped_samples: AtomicU64,
    /// Motion targets not sent to robots because their path was queueing them
    /// ([`farhand_protocol::pacer::Pacer`]).
    pub paced_targets: AtomicU64,
    /// Robot states not sent to operators because their path was queueing them.
    pub paced_states: AtomicU64,
    /// Operators' hand frames not followed because they arrived too late
    /// ([`crate::config::ServerConfig::max_hand_lateness_ms`]).
    pub late_hand_frames: AtomicU64,
    /// Palm positions the operators' hand filters refused as jumps.
    pub hand_samples_gated: AtomicU64,
    /// Times an operator's hand filter started over (a dropout, a relocation or a
    /// manoeuvre: `farhand_perception::pipeline`).
    pub hand_filter_restarts: AtomicU64,
    /// Duplicate or too-late frames and samples dropped by sessions.
    pub duplicates: AtomicU64,
    /// NACKs sent by sessions.
    pub nacks_sent: AtomicU64,
    link_dropped: [AtomicU64; 2],
    link_corrupted: [AtomicU64; 2],
    link_duplicated: [AtomicU64; 2],
    /// Outbound frames dropped because a peer's queue was full.
    pub queue_drops: AtomicU64,
    /// Hand frame in -> motion target out to the robot.
    pub relay_latency: Histogram,
    /// Motion targets sent to robots.
    pub motion_targets: AtomicU64,
    /// Instructions sent to robots.
    pub instructions: AtomicU64,
    /// Instructions dropped unsent because a stop or a pause went out ahead of them.
    pub stale_instructions: AtomicU64,
    /// HTTP API requests answered with a 4xx.
    pub http_client_errors: AtomicU64,
    /// WebSocket upgrades refused (token, origin, connection limit).
    pub ws_refused: AtomicU64,
    /// Open TCP connections of the HTTP listener (a gauge).
    pub http_connections: AtomicU64,
    /// TCP connections refused over a connection cap ([`crate::http`]).
    pub http_refused: AtomicU64,
    /// TCP connections closed because a request head did not arrive in time.
    pub http_header_timeouts: AtomicU64,
    /// API requests answered 408 because their body did not arrive in time.
    pub http_body_timeouts: AtomicU64,
    /// TLS handshakes that failed or did not finish in time ([`crate::tls`]).
    pub tls_handshake_failures: AtomicU64,
    /// Challenges sent to UDP inits ([`crate::seal`]).
    pub udp_challenges: AtomicU64,
}

fn ch(channel: u8) -> usize {
    usize::from(channel).min(CHANNELS - 1)
}

impl Metrics {
    /// Counts a frame received.
    pub fn frame_in(&self, channel: u8, bytes: usize) {
        self.frames_in[ch(channel)].fetch_add(1, Relaxed);
        self.bytes_in.fetch_add(bytes as u64, Relaxed);
    }

    /// Counts a frame sent.
    pub fn frame_out(&self, channel: u8, bytes: usize) {
        self.frames_out[ch(channel)].fetch_add(1, Relaxed);
        self.bytes_out.fetch_add(bytes as u64, Relaxed);
    }

    /// Counts a bad frame by its error name (see [`FRAME_ERRORS`]).
    pub fn frame_error(&self, name: &str) {
        if let Some(i) = FRAME_ERRORS.iter().position(|n| *n == name) {
            self.frame_errors[i].fetch_add(1, Relaxed);
        }
    }

    /// Bad frames of one error name so far.
    pub fn frame_errors(&self, name: &str) -> u64 {
        FRAME_ERRORS
            .iter()
            .position(|n| *n == name)
            .map_or(0, |i| self.frame_errors[i].load(Relaxed))
    }

    /// Frames received on `channel` so far.
    pub fn frames_in(&self, channel: u8) -> u64 {
        self.frames_in[ch(channel)].load(Relaxed)
    }

    /// Counts a bye sent.
    pub fn bye(&self, reason: ByeReason) {
        let i = usize::from(reason as u8).min(self.byes.len() - 1);
        self.byes[i].fetch_add(1, Relaxed);
    }

    /// Byes sent with `reason` so far.
    pub fn byes(&self, reason: ByeReason) -> u64 {
        self.byes[usize::from(reason as u8).min(self.byes.len() - 1)].load(Relaxed)
    }

    /// Adds the growth of one session's counters since its last report.
    pub fn session(
        &self,
        now: &farhand_protocol::session::Stats,
        before: &farhand_protocol::session::Stats,
    ) {
        let d = |a: u64, b: u64| a.saturating_sub(b);
        self.retransmissions
            .fetch_add(d(now.retransmissions, before.retransmissions), Relaxed);
        self.fitted_samples
            .fetch_add(d(now.fitted, before.fitted), Relaxed);
        self.skipped_samples
            .fetch_add(d(now.skipped, before.skipped), Relaxed);
        self.duplicates
            .fetch_add(d(now.duplicates, before.duplicates), Relaxed);
        self.nacks_sent
            .fetch_add(d(now.nacks_sent, before.nacks_sent), Relaxed);
    }

    /// Adds simulated-link counts of one leg.
    pub fn link(&self, leg: usize, dropped: u64, corrupted: u64, duplicated: u64) {
        self.link_dropped[leg].fetch_add(dropped, Relaxed);
        self.link_corrupted[leg].fetch_add(corrupted, Relaxed);
        self.link_duplicated[leg].fetch_add(duplicated, Relaxed);
    }

    /// The text exposition, with the hub's per-connection gauges.
    pub fn render(&self, conns: &[ConnGauge]) -> String {
        let mut o = String::with_capacity(8192);
        // The well-known channels by name, then everything else as `other`.
        let names: Vec<&str> = (0..CHANNELS as u8 - 1)
            .map(farhand_protocol::channel::name)
            .chain(["other"])
            .collect();
        for (metric, arr, help) in [
            (
                "farhand_frames_in_total",
                &self.frames_in,
                "Frames received, by channel.",
            ),
            (
                "farhand_frames_out_total",
                &self.frames_out,
                "Frames sent, by channel.",
            ),
        ] {
            let _ = writeln!(o, "# HELP {metric} {help}\n# TYPE {metric} counter");
            for (i, n) in names.iter().enumerate() {
                let _ = writeln!(o, "{metric}{{channel=\"{n}\"}} {}", arr[i].load(Relaxed));
            }
        }
        counter(
            &mut o,
            "farhand_bytes_in_total",
            "Frame bytes received.",
            self.bytes_in.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_bytes_out_total",
            "Frame bytes sent.",
            self.bytes_out.load(Relaxed),
        );
        let _ = writeln!(
            o,
            "# HELP farhand_frame_errors_total Frames dropped as invalid, by reason.\n# TYPE farhand_frame_errors_total counter"
        );
        for (i, n) in FRAME_ERRORS.iter().enumerate() {
            let _ = writeln!(
                o,
                "farhand_frame_errors_total{{reason=\"{n}\"}} {}",
                self.frame_errors[i].load(Relaxed)
            );
        }
        counter(
            &mut o,
            "farhand_crc_failures_total",
            "Frames dropped for a CRC mismatch.",
            self.frame_errors("crc_mismatch"),
        );
        counter(
            &mut o,
            "farhand_retransmissions_total",
            "Frames retransmitted by protocol sessions.",
            self.retransmissions.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_fitted_samples_total",
            "Samples filled by gap fitting (Rule 1).",
            self.fitted_samples.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_skipped_samples_total",
            "Samples never delivered (gaps too long to fit).",
            self.skipped_samples.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_paced_motion_targets_total",
            "Motion targets not sent to robots whose path was queueing them.",
            self.paced_targets.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_paced_states_total",
            "Robot states not sent to operators whose path was queueing them.",
            self.paced_states.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_late_hand_frames_total",
            "Operators' hand frames not followed because they reached the server too late.",
            self.late_hand_frames.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_hand_samples_gated_total",
            "Palm positions the operators' hand filters refused as jumps.",
            self.hand_samples_gated.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_hand_filter_restarts_total",
            "Times an operator's hand filter started over (dropout, relocation or manoeuvre).",
            self.hand_filter_restarts.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_duplicates_total",
            "Duplicate or too-late frames and samples dropped by protocol sessions.",
            self.duplicates.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_nacks_sent_total",
            "NACKs sent by protocol sessions.",
            self.nacks_sent.load(Relaxed),
        );
        let _ = writeln!(
            o,
            "# HELP farhand_byes_total Sessions closed by the server, by reason.\n# TYPE farhand_byes_total counter"
        );
        for r in ByeReason::ALL {
            let _ = writeln!(
                o,
                "farhand_byes_total{{reason=\"{}\"}} {}",
                r.name(),
                self.byes(*r)
            );
        }
        for (metric, arr, help) in [
            (
                "farhand_link_dropped_total",
                &self.link_dropped,
                "Frames dropped by the simulated link, by leg.",
            ),
            (
                "farhand_link_corrupted_total",
                &self.link_corrupted,
                "Frames corrupted by the simulated link, by leg.",
            ),
            (
                "farhand_link_duplicated_total",
                &self.link_duplicated,
                "Frames duplicated by the simulated link, by leg.",
            ),
        ] {
            let _ = writeln!(o, "# HELP {metric} {help}\n# TYPE {metric} counter");
            for (i, leg) in ["operator", "robot"].iter().enumerate() {
                let _ = writeln!(o, "{metric}{{leg=\"{leg}\"}} {}", arr[i].load(Relaxed));
            }
        }
        counter(
            &mut o,
            "farhand_queue_drops_total",
            "Outbound frames dropped because a peer's queue was full.",
            self.queue_drops.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_motion_targets_total",
            "Motion targets sent to robots.",
            self.motion_targets.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_instructions_total",
            "Instructions sent to robots.",
            self.instructions.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_stale_instructions_total",
            "Instructions dropped unsent: a stop or a pause given after them went out first.",
            self.stale_instructions.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_http_client_errors_total",
            "API requests answered with a 4xx.",
            self.http_client_errors.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_ws_refused_total",
            "WebSocket connections refused before a session.",
            self.ws_refused.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_http_refused_total",
            "TCP connections refused over the total or per-address connection cap.",
            self.http_refused.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_http_header_timeouts_total",
            "TCP connections closed because a request head did not arrive in time.",
            self.http_header_timeouts.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_http_body_timeouts_total",
            "API requests answered 408 because their body did not arrive in time.",
            self.http_body_timeouts.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_tls_handshake_failures_total",
            "TLS handshakes that failed or did not finish within the request-head deadline.",
            self.tls_handshake_failures.load(Relaxed),
        );
        counter(
            &mut o,
            "farhand_udp_challenges_total",
            "Challenges sent to sealed-UDP inits (the first step of a UDP robot's handshake).",
            self.udp_challenges.load(Relaxed),
        );
        let _ = writeln!(
            o,
            "# HELP farhand_http_connections Open TCP connections of the HTTP listener (requests and WebSockets).\n# TYPE farhand_http_connections gauge\nfarhand_http_connections {}",
            self.http_connections.load(Relaxed)
        );
        self.relay_latency.render(
            &mut o,
            "farhand_relay_latency_seconds",
            "Operator hand frame received -> motion target written to the robot's socket.",
        );
        let _ = writeln!(
            o,
            "# HELP farhand_queue_depth Frames waiting in a connection's outbound queue.\n# TYPE farhand_queue_depth gauge"
        );
        for c in conns {
            let _ = writeln!(
                o,
                "farhand_queue_depth{{session=\"{}\",role=\"{}\",name=\"{}\"}} {}",
                c.session,
                c.role,
                escape(&c.name),
                c.queue_depth
            );
        }
        let _ = writeln!(
            o,
            "# HELP farhand_rtt_seconds Smoothed round-trip time of a connection (includes the peer's ack delay).\n# TYPE farhand_rtt_seconds gauge"
        );
        for c in conns {
            if let Some(rtt) = c.rtt {
                let _ = writeln!(
                    o,
                    "farhand_rtt_seconds{{session=\"{}\",role=\"{}\",name=\"{}\"}} {}",
                    c.session,
                    c.role,
                    escape(&c.name),
                    rtt.as_secs_f64()
                );
            }
        }
        let _ = writeln!(
            o,
            "# HELP farhand_connections Open sessions, by role.\n# TYPE farhand_connections gauge"
        );
        for role in ["operator", "robot", "dashboard"] {
            let n = conns.iter().filter(|c| c.role == role).count();
            let _ = writeln!(o, "farhand_connections{{role=\"{role}\"}} {n}");
        }
        o
    }
}

fn counter(o: &mut String, name: &str, help: &str, v: u64) {
    let _ = writeln!(o, "# HELP {name} {help}\n# TYPE {name} counter\n{name} {v}");
}

fn escape(s: &str) -> String {
    s.chars()
        .flat_map(|c| match c {
            '\\' => vec!['\\', '\\'],
            '"' => vec!['\\', '"'],
            '\n' => vec!['\\', 'n'],
            c => vec![c],
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_buckets_and_render() {
        let m = Metrics::default();
        m.relay_latency.observe(Duration::from_micros(30));
        m.relay_latency.observe(Duration::from_micros(150));
        m.relay_latency.observe(Duration::from_secs(1));
        m.frame_in(3, 100);
        m.frame_error("crc_mismatch");
        let text = m.render(&[]);
        assert!(text.contains("farhand_relay_latency_seconds_bucket{le=\"0.00005\"} 1"));
        assert!(text.contains("farhand_relay_latency_seconds_bucket{le=\"+Inf\"} 3"));
        assert!(text.contains("farhand_frames_in_total{channel=\"hand\"} 1"));
        assert!(text.contains("farhand_crc_failures_total 1"));
        assert_eq!(m.relay_latency.quantile_upper_bound(0.5), Some(200e-6));
    }
}
