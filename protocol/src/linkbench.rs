//! `farhand bench link`: recovery strategies against link impairments, in virtual time.
//!
//! ```text
//!  reference trajectory (semicircle r = 100 mm, 110 x 140 mm square, human pace,
//!  physiological tremor, 90 Hz) --send--> Session a --Link--> Session b (robot)
//!                                    state 30 Hz <--Link-- (acks, NACKs piggybacked)
//!  per (strategy, impairment): RMS / max error of what the robot follows, extra delay,
//!  retransmissions, fitted and undelivered samples, wire bit rate, corrupted payloads
//! ```
//!
//! Everything is computed here (pure, no clock): the binary only prints. Definitions:
//! - error: for every sample index the robot's current target (the delivered or fitted
//!   sample, or the last one before it when a sample never came) against the sent,
//!   unquantized trajectory, in mm;
//! - extra delay: delivery time minus the time the first frame carrying the sample
//!   arrived, or would have arrived had it not been lost (the simulator reports both), so
//!   link delay and jitter are excluded and only recovery (holding, waiting for a resend,
//!   waiting for the next frame to fit a gap) is counted;
//! - wire bit rate: every frame in both directions plus 28 bytes of IPv4 + UDP each,
//!   over the run's duration;
//! - corrupted payloads delivered: delivered (not fitted) samples that differ from every
//!   clean encoding the sender emitted for that sequence.

use crate::fit::FitMethod;
use crate::message::{MotionTarget, Pose, RobotState, SpeechText, StatusFlags, TranscriptSource};
use crate::netsim::{IPV4_UDP_HEADER, Link, LinkParams};
use crate::pair::Pair;
use crate::session::{
    Event, FitConfig, LongGap, Policy, Session, SessionConfig, Time, decode_datagram,
};
use crate::{Message, channel};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::f64::consts::PI;

/// Sample rate of the reference stream.
pub const RATE_HZ: f64 = 90.0;
/// Robot state rate on the reverse path.
pub const STATE_HZ: f64 = 30.0;

/// A recovery strategy on the motion channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Strategy {
    /// Hold the last sample over any gap.
    Hold,
    /// Linear interpolation over any gap.
    Linear,
    /// The paper's Rule 1: fit gaps of at most `n0`, NACK and wait for longer ones.
    Rule1,
    /// Rule 1 with batching, redundancy and a hold deadline (the goals are checked on it).
    Rule1Fec,
    /// Every gap waits for its retransmission, like TCP.
    RetransmitAll,
    /// Rule 1 with batching and XOR parity over groups of three frames instead of
    /// redundancy; gaps wait up to 120 ms for the parity frame.
    Rule1Xor,
    /// What the running server sends motion targets with ([`FitConfig::live_motion`]):
    /// one target per frame with the previous three repeated, gaps over
    /// [`crate::session::LIVE_MAX_GAP`] skipped; `rule1-fec`'s batches below 200 kb/s.
    Live,
}

impl Strategy {
    /// Every strategy, in table order.
    pub const ALL: [Strategy; 7] = [
        Strategy::Hold,
        Strategy::Linear,
        Strategy::Rule1,
        Strategy::Rule1Fec,
        Strategy::RetransmitAll,
        Strategy::Rule1Xor,
        Strategy::Live,
    ];
    /// The strategy the issue's goals are checked against (`recommended` in the table).
    pub const RECOMMENDED: Strategy = Strategy::Rule1Fec;

    /// The name in tables and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Strategy::Hold => "hold",
            Strategy::Linear => "linear",
            Strategy::Rule1 => "rule1",
            Strategy::Rule1Fec => "rule1-fec",
            Strategy::RetransmitAll => "retransmit-all",
            Strategy::Rule1Xor => "rule1-xor",
            Strategy::Live => "live",
        }
    }

    /// The motion channel configuration of this strategy on `link`.
    pub fn fit_config(self, n0: u32, link: &LinkParams) -> FitConfig {
        let any_gap = |method| FitConfig {
            n0: 450,
            method,
            long_gap: LongGap::Fit,
            max_gap: 450,
            ..FitConfig::rule1(n0)
        };
        match self {
            Strategy::Hold => any_gap(FitMethod::Hold),
            Strategy::Linear => any_gap(FitMethod::Linear),
            Strategy::Rule1 => FitConfig::rule1(n0),
            Strategy::Rule1Fec => FitConfig::for_link(n0, link),
            Strategy::Rule1Xor => FitConfig {
                redundancy: 0,
                parity: 3,
                long_gap: LongGap::Deadline { after_us: 120_000 },
                ..FitConfig::recommended(n0)
            },
            Strategy::Live => {
                let c = FitConfig::live_motion(link);
                FitConfig {
                    n0,
                    max_gap: c.max_gap.max(n0),
                    ..c
                }
            }
            Strategy::RetransmitAll => FitConfig {
                n0: 0,
                max_gap: 65_536,
                max_held: 8_192,
                history: 8_192,
                ..FitConfig::rule1(0)
            },
        }
    }
}

/// A named impairment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Impairment {
    /// Label in tables and JSON.
    pub label: String,
    /// Link parameters (both directions).
    pub params: LinkParams,
}

/// The issue's impairment table: loss 0/1/5/10/20 %, bursts of mean 3/6/20 at 10 %,
/// bursts capped at `n0` at 10 %, corruption 1 %, and the `paper` preset. Links other
/// than `paper` have a 50 ms one-way delay.
pub fn default_impairments(n0: u32) -> Vec<Impairment> {
    let base = LinkParams {
        delay_ms: 50.0,
        ..LinkParams::default()
    };
    let mut v = Vec::new();
    for loss in [0.0, 0.01, 0.05, 0.1, 0.2] {
        v.push(Impairment {
            label: format!("loss {}%", loss * 100.0),
            params: LinkParams {
                loss,
                ..base.clone()
            },
        });
    }
    for burst in [3.0, 6.0, 20.0] {
        v.push(Impairment {
            label: format!("loss 10% burst {burst}"),
            params: LinkParams {
                loss: 0.1,
                burst,
                ..base.clone()
            },
        });
    }
    v.push(Impairment {
        label: format!("loss 10% burst<={n0}"),
        params: LinkParams {
            loss: 0.1,
            burst: 2.0,
            max_burst: n0.max(1),
            ..base.clone()
        },
    });
    v.push(Impairment {
        label: "corrupt 1%".into(),
        params: LinkParams {
            corrupt: 0.01,
            ..base
        },
    });
    if let Ok(params) = LinkParams::preset("paper") {
        v.push(Impairment {
            label: "paper".into(),
            params,
        });
    }
    v
}

/// Bench configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinkBenchConfig {
    /// Seed of the link simulators.
    pub seed: u64,
    /// Seconds of trajectory sent per run.
    pub duration_s: f64,
    /// Rule 1 threshold.
    pub n0: u32,
    /// Impairments (rows).
    pub impairments: Vec<Impairment>,
    /// Strategies (columns of rows).
    pub strategies: Vec<Strategy>,
}

impl Default for LinkBenchConfig {
    fn default() -> Self {
        LinkBenchConfig {
            seed: 1,
            duration_s: 60.0,
            n0: 3,
            impairments: default_impairments(3),
            strategies: Strategy::ALL.to_vec(),
        }
    }
}

/// Command-line style overrides of `farhand bench link` (`--preset`, `--loss`, `--burst`,
/// `--corrupt`, `--n0`, `--seed`, `--duration`). `None` keeps the default.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LinkBenchFlags {
    /// Run only this preset (one impairment row).
    pub preset: Option<String>,
    /// Run only this loss fraction (on the 50 ms link, or on the preset).
    pub loss: Option<f64>,
    /// Mean burst length for `loss`.
    pub burst: Option<f64>,
    /// Corruption fraction.
    pub corrupt: Option<f64>,
    /// Rule 1 threshold.
    pub n0: Option<u32>,
    /// Seed.
    pub seed: Option<u64>,
    /// Seconds per run.
    pub duration_s: Option<f64>,
}

impl LinkBenchConfig {
    /// The default table, or a single custom impairment when any of `preset`, `loss`,
    /// `burst`, `corrupt` is given.
    pub fn from_flags(f: &LinkBenchFlags) -> Result<LinkBenchConfig, crate::netsim::NetsimError> {
        let mut cfg = LinkBenchConfig::default();
        if let Some(n0) = f.n0 {
            cfg.n0 = n0;
            cfg.impairments = default_impairments(n0);
        }
        if let Some(s) = f.seed {
            cfg.seed = s;
        }
        if let Some(d) = f.duration_s {
            if !(d.is_finite() && d > 0.0 && d <= 86_400.0) {
                return Err(crate::netsim::NetsimError::OutOfRange {
                    name: "duration",
                    value: d,
                    range: "0 < duration <= 86400 s",
                });
            }
            cfg.duration_s = d;
        }
        if f.preset.is_some() || f.loss.is_some() || f.burst.is_some() || f.corrupt.is_some() {
            let mut p = match &f.preset {
                Some(name) => LinkParams::preset(name)?,
                None => LinkParams {
                    delay_ms: 50.0,
                    ..LinkParams::default()
                },
            };
            if let Some(l) = f.loss {
                p.loss = l;
            }
            if let Some(b) = f.burst {
                p.burst = b;
            }
            if let Some(c) = f.corrupt {
                p.corrupt = c;
            }
            let p = p.check()?;
            let label = match &f.preset {
                Some(name) => name.clone(),
                None => "custom".into(),
            };
            let label = format!(
                "{label} loss {}% burst {} corrupt {}%",
                p.loss * 100.0,
                p.burst.max(1.0),
                p.corrupt * 100.0
            );
            cfg.impairments = vec![Impairment { label, params: p }];
        }
        Ok(cfg)
    }
}

/// One result row; the field names are the stable JSON of `farhand bench link --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinkBenchRow {
    /// Strategy name (`hold`, `linear`, `rule1`, `rule1-fec`, `retransmit-all`, `rule1-xor`,
    /// `recommended`).
    pub strategy: String,
    /// Impairment label.
    pub impairment: String,
    /// Loss fraction.
    pub loss: f64,
    /// Corruption fraction.
    pub corrupt: f64,
    /// Mean burst length in packets.
    pub burst: f64,
    /// RMS trajectory error, mm.
    pub rms_mm: f64,
    /// Largest trajectory error, mm.
    pub max_mm: f64,
    /// Median extra delay added by recovery, ms.
    pub delay_p50_ms: f64,
    /// 99th percentile extra delay added by recovery, ms.
    pub delay_p99_ms: f64,
    /// Frames retransmitted by the sender.
    pub retransmissions: u64,
    /// Samples the receiver fitted.
    pub fitted: u64,
    /// Samples never delivered.
    pub undelivered: u64,
    /// Wire bits per second, both directions, IPv4 + UDP headers included.
    pub wire_bps: f64,
    /// Corrupted payloads delivered (must be 0).
    pub corrupt_delivered: u64,
}

/// Figures of a row beyond the stable JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RowExtra {
    /// Wire bit rate of the motion direction (sender to robot).
    pub motion_wire_bps: f64,
    /// Wire bit rate of the state direction (robot to sender).
    pub state_wire_bps: f64,
    /// Application payload bit rate (motion samples and robot states as encoded alone).
    pub payload_bps: f64,
    /// `wire_bps / payload_bps - 1`: headers, acks, NACKs, redundancy, resends.
    pub overhead: f64,
}

/// The bench's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinkBenchReport {
    /// One row per (strategy, impairment), then the recommended strategy's rows again.
    pub rows: Vec<LinkBenchRow>,
    /// Extra figures, index-aligned with `rows`.
    pub extras: Vec<RowExtra>,
    /// Seconds of trajectory per run.
    pub duration_s: f64,
    /// Rule 1 threshold used.
    pub n0: u32,
}

fn min_jerk(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)
}

/// The reference hand trajectory at time `t` (seconds): position (m, robot base frame)
/// and orientation. A closed lap: a semicircle of radius 100 mm and its diameter, then a
/// 110 x 140 mm rectangle (with the short links between them), each segment traced with
/// a minimum-jerk profile at a mean 100 mm/s (so the hand slows into every corner, as a
/// person tracing a shape does), plus physiological tremor (8-11 Hz, about 0.15 mm).
pub fn reference_pose(t: f64) -> ([f64; 3], [f64; 4]) {
    const V: f64 = 0.1;
    let r = 0.1;
    let (cx, cy) = (0.45, 0.0);
    let start = [cx - r, cy];
    let corner = [0.40, -0.07];
    let (w, h) = (0.110, 0.140);
    let dist = |a: [f64; 2], b: [f64; 2]| ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
    // Straight segments after the arc: the diameter back to the start, over to the
    // rectangle, around it, and back to the start: a closed, continuous path.
    let lines = [
        ([cx + r, cy], start),
        (start, corner),
        (corner, [0.40 + w, -0.07]),
        ([0.40 + w, -0.07], [0.40 + w, -0.07 + h]),
        ([0.40 + w, -0.07 + h], [0.40, -0.07 + h]),
        ([0.40, -0.07 + h], corner),
        (corner, start),
    ];
    let arc = PI * r / V;
    let lap = arc + lines.iter().map(|(a, b)| dist(*a, *b) / V).sum::<f64>();
    let mut u = t.rem_euclid(lap);
    let xy = 'seg: {
        if u < arc {
            let a = PI * (1.0 - min_jerk(u / arc));
            break 'seg [cx + r * a.cos(), cy + r * a.sin()];
        }
        u -= arc;
        for (a, b) in lines {
            let d = dist(a, b) / V;
            if u < d {
                let f = min_jerk(u / d);
                break 'seg [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f];
            }
            u -= d;
        }
        start
    };
    let tw = 2.0 * PI * t;
    let trem = [
        0.15e-3 * (9.1 * tw).sin(),
        0.12e-3 * (10.7 * tw + 1.0).sin(),
        0.08e-3 * (8.3 * tw + 2.0).sin(),
    ];
    let p = [xy[0] + trem[0], xy[1] + trem[1], 0.20 + trem[2]];
    let yaw = 0.4 * (2.0 * PI * t / lap).sin() + 0.004 * (9.4 * tw).sin();
    let pitch = 0.1 * (2.0 * PI * t / lap * 2.0).sin();
    let (sy, cy2) = ((yaw / 2.0).sin(), (yaw / 2.0).cos());
    let (sp, cp) = ((pitch / 2.0).sin(), (pitch / 2.0).cos());
    // q = yaw(z) * pitch(y)
    let q = [-sy * sp, cy2 * sp, sy * cp, cy2 * cp];
    (p, q)
}

/// The motion target for sample `i` of the reference stream.
pub fn reference_target(i: u32) -> MotionTarget {
    let t = f64::from(i) / RATE_HZ;
    let (p, q) = reference_pose(t);
    MotionTarget {
        time_us: (t * 1e6).round() as u64,
        pose: Pose {
            position: p.map(|v| v as f32),
            orientation: q.map(|v| v as f32),
        },
        gripper: 0.5,
    }
}

fn robot_state(i: u32) -> RobotState {
    let t = f64::from(i) / STATE_HZ;
    let (p, q) = reference_pose(t);
    RobotState {
        time_us: (t * 1e6) as u64,
        joints: (0..6)
            .map(|j| (0.3 * (t + f64::from(j)).sin()) as f32)
            .collect(),
        ee: Pose {
            position: p.map(|v| v as f32),
            orientation: q.map(|v| v as f32),
        },
        gripper: 0.5,
        flags: StatusFlags {
            following: true,
            ..StatusFlags::default()
        },
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn payload_len(m: &Message) -> usize {
    let mut v = Vec::new();
    m.encode(&mut v);
    v.len()
}

/// Runs one (strategy, impairment) cell. Invalid link parameters give a row of NaNs.
pub fn run_cell(
    strategy: Strategy,
    imp: &Impairment,
    n0: u32,
    duration_s: f64,
    seed: u64,
) -> (LinkBenchRow, RowExtra) {
    let fit = strategy.fit_config(n0, &imp.params);
    let cfg = SessionConfig::farhand().with_channel(channel::MOTION, Policy::Fit(fit));
    let (Ok(a), Ok(b), Ok(ab), Ok(ba)) = (
        Session::new(cfg.clone()),
        Session::new(cfg),
        Link::new(imp.params.clone(), seed),
        Link::new(imp.params.clone(), seed ^ 0x9E37_79B9_7F4A_7C15),
    ) else {
        return empty_row(strategy, imp);
    };
    let mut p = Pair::new(a, b, ab, ba);
    p.record_fates = true;
    let n = (duration_s * RATE_HZ).round().max(1.0) as u32;
    let mut acceptable: BTreeMap<u32, Vec<Message>> = BTreeMap::new();
    let mut first_arrival: BTreeMap<u32, Time> = BTreeMap::new();
    let mut payload_bytes = 0usize;
    let mut state_i = 0u32;
    let mut scan = |p: &mut Pair| {
        for (_, bytes, fate) in p.ab_fates.drain(..) {
            if let Ok((ch, samples)) = decode_datagram(&bytes) {
                if ch != channel::MOTION {
                    continue;
                }
                for (s, m) in samples {
                    first_arrival.entry(s).or_insert(fate.arrival);
                    let v = acceptable.entry(s).or_default();
                    if !v.contains(&m) {
                        v.push(m);
                    }
                }
            }
        }
    };
    for i in 0..n {
        let t = Time((f64::from(i) * 1e6 / RATE_HZ).round() as u64);
        p.drive_until(t);
        let m = Message::MotionTarget(reference_target(i));
        payload_bytes += payload_len(&m);
        let _ = p.a.send(channel::MOTION, m);
        while f64::from(state_i) / STATE_HZ <= t.as_secs_f64() {
            let s = Message::RobotState(robot_state(state_i));
            payload_bytes += payload_len(&s);
            let _ = p.b.send(channel::STATE, s);
            state_i += 1;
        }
        p.flush();
        scan(&mut p);
    }
    let end = Time((duration_s * 1e6) as u64);
    let drain = ((imp.params.delay_ms + imp.params.jitter_ms) * 4_000.0) as u64 + 3_000_000;
    p.drive_until(end.plus(drain));
    scan(&mut p);

    // What the robot got, per sample.
    let mut got: Vec<Option<(Time, MotionTarget, bool)>> = vec![None; n as usize];
    let mut corrupt_delivered = 0u64;
    for (t, e) in &p.b_events {
        let (seq, m, fitted) = match e {
            Event::Message {
                channel: channel::MOTION,
                seq,
                message,
            } => (*seq, message, false),
            Event::Fitted {
                channel: channel::MOTION,
                seq,
                message,
            } => (*seq, message, true),
            _ => continue,
        };
        if !fitted && !acceptable.get(&seq).is_some_and(|v| v.contains(m)) {
            corrupt_delivered += 1;
        }
        if let (Some(slot), Message::MotionTarget(mt)) = (got.get_mut(seq as usize), m)
            && slot.is_none()
        {
            *slot = Some((*t, *mt, fitted));
        }
    }
    let mut sq = 0.0f64;
    let mut count = 0usize;
    let mut max_mm = 0.0f64;
    let mut last: Option<MotionTarget> = None;
    let mut delays = Vec::with_capacity(n as usize);
    let mut undelivered = 0u64;
    for i in 0..n {
        let truth = reference_target(i);
        let cur = match got[i as usize] {
            Some((t, m, _)) => {
                if let Some(a) = first_arrival.get(&i) {
                    delays.push(t.since(*a) as f64 / 1000.0);
                }
                last = Some(m);
                Some(m)
            }
            None => {
                undelivered += 1;
                last
            }
        };
        if let Some(c) = cur {
            let e: f64 = (0..3)
                .map(|k| {
                    (f64::from(c.pose.position[k]) - f64::from(truth.pose.position[k])).powi(2)
                })
                .sum::<f64>()
                .sqrt()
                * 1000.0;
            sq += e * e;
            count += 1;
            max_mm = max_mm.max(e);
        }
    }
    delays.sort_by(f64::total_cmp);
    let sa = p.a.stats();
    let sb = p.b.stats();
    let bits =
        |s: &crate::Stats| (s.bytes_sent + s.frames_sent * IPV4_UDP_HEADER as u64) as f64 * 8.0;
    let motion_wire_bps = bits(&sa) / duration_s;
    let state_wire_bps = bits(&sb) / duration_s;
    let wire_bps = motion_wire_bps + state_wire_bps;
    let payload_bps = payload_bytes as f64 * 8.0 / duration_s;
    let row = LinkBenchRow {
        strategy: strategy.name().into(),
        impairment: imp.label.clone(),
        loss: imp.params.loss,
        corrupt: imp.params.corrupt,
        burst: imp.params.burst.max(1.0),
        rms_mm: if count > 0 {
            (sq / count as f64).sqrt()
        } else {
            0.0
        },
        max_mm,
        delay_p50_ms: percentile(&delays, 0.5),
        delay_p99_ms: percentile(&delays, 0.99),
        retransmissions: sa.retransmissions,
        fitted: sb.fitted,
        undelivered,
        wire_bps,
        corrupt_delivered,
    };
    let extra = RowExtra {
        motion_wire_bps,
        state_wire_bps,
        payload_bps,
        overhead: if payload_bps > 0.0 {
            wire_bps / payload_bps - 1.0
        } else {
            0.0
        },
    };
    (row, extra)
}

fn empty_row(strategy: Strategy, imp: &Impairment) -> (LinkBenchRow, RowExtra) {
    (
        LinkBenchRow {
            strategy: strategy.name().into(),
            impairment: imp.label.clone(),
            loss: imp.params.loss,
            corrupt: imp.params.corrupt,
            burst: imp.params.burst,
            rms_mm: f64::NAN,
            max_mm: f64::NAN,
            delay_p50_ms: f64::NAN,
            delay_p99_ms: f64::NAN,
            retransmissions: 0,
            fitted: 0,
            undelivered: 0,
            wire_bps: 0.0,
            corrupt_delivered: 0,
        },
        RowExtra {
            motion_wire_bps: 0.0,
            state_wire_bps: 0.0,
            payload_bps: 0.0,
            overhead: 0.0,
        },
    )
}

/// Runs the whole table.
pub fn run_link_bench(cfg: &LinkBenchConfig) -> LinkBenchReport {
    let mut rows = Vec::new();
    let mut extras = Vec::new();
    let mut rec = Vec::new();
    for (k, imp) in cfg.impairments.iter().enumerate() {
        let seed = cfg.seed.wrapping_add(k as u64 * 7919);
        for &s in &cfg.strategies {
            let (row, extra) = run_cell(s, imp, cfg.n0, cfg.duration_s, seed);
            if s == Strategy::RECOMMENDED {
                let mut r = row.clone();
                r.strategy = "recommended".into();
                rec.push((r, extra.clone()));
            }
            rows.push(row);
            extras.push(extra);
        }
    }
    for (r, e) in rec {
        rows.push(r);
        extras.push(e);
    }
    LinkBenchReport {
        rows,
        extras,
        duration_s: cfg.duration_s,
        n0: cfg.n0,
    }
}

/// The report as a human table.
pub fn format_table(report: &LinkBenchReport) -> String {
    let mut s = String::new();
    s.push_str(&format!(
        "{:<15} {:<20} {:>7} {:>7} {:>8} {:>8} {:>8} {:>6} {:>6} {:>6} {:>8} {:>6} {:>4}\n",
        "strategy",
        "impairment",
        "rms_mm",
        "max_mm",
        "p50_ms",
        "p99_ms",
        "retx",
        "fitted",
        "undel",
        "kb/s",
        "overhead",
        "motkb",
        "bad"
    ));
    for (r, e) in report.rows.iter().zip(&report.extras) {
        s.push_str(&format!(
            "{:<15} {:<20} {:>7.3} {:>7.2} {:>8.1} {:>8.1} {:>8} {:>6} {:>6} {:>6.1} {:>7.0}% {:>6.1} {:>4}\n",
            r.strategy,
            r.impairment,
            r.rms_mm,
            r.max_mm,
            r.delay_p50_ms,
            r.delay_p99_ms,
            r.retransmissions,
            r.fitted,
            r.undelivered,
            r.wire_bps / 1000.0,
            e.overhead * 100.0,
            e.motion_wire_bps / 1000.0,
            r.corrupt_delivered
        ));
    }
    s.push_str(&format!(
        "{} s of 90 Hz motion + 30 Hz state per row, n0 = {}; kb/s: both directions with IPv4+UDP; motkb: motion direction; bad: corrupted payloads delivered\n",
        report.duration_s, report.n0
    ));
    for g in check_goals(report) {
        s.push_str(&format!(
            "[{}] {}: {}\n",
            if g.pass { "pass" } else { "FAIL" },
            g.name,
            g.detail
        ));
    }
    s
}

/// One goal of the issue, checked on a report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalCheck {
    /// What is checked.
    pub name: String,
    /// Whether it holds.
    pub pass: bool,
    /// The numbers behind it.
    pub detail: String,
}

/// Checks the bench goals that the table itself can show.
pub fn check_goals(report: &LinkBenchReport) -> Vec<GoalCheck> {
    let find = |s: &str, imp: &str| {
        report
            .rows
            .iter()
            .find(|r| r.strategy == s && r.impairment == imp)
    };
    let mut out = Vec::new();
    let bad: u64 = report.rows.iter().map(|r| r.corrupt_delivered).sum();
    out.push(GoalCheck {
        name: "no corrupted payload delivered".into(),
        pass: bad == 0,
        detail: format!("{bad} in {} rows", report.rows.len()),
    });
    let burst_label = format!("loss 10% burst<={}", report.n0);
    if let (Some(r1), Some(h), Some(l)) = (
        find("rule1", &burst_label),
        find("hold", &burst_label),
        find("linear", &burst_label),
    ) {
        let period_ms = 1000.0 / RATE_HZ;
        let bound = f64::from(report.n0 + 1) * period_ms;
        out.push(GoalCheck {
            name: "bursts <= n0 at 10%: rule1 RMS 4x below hold, <= linear, p99 delay <= (n0+1) periods".to_string(),
            pass: r1.rms_mm * 4.0 <= h.rms_mm && r1.rms_mm <= l.rms_mm * 1.0001 && r1.delay_p99_ms <= bound,
            detail: format!(
                "rule1 {:.3} mm, hold {:.3} mm ({:.1}x), linear {:.3} mm; p99 {:.1} ms vs {:.1} ms",
                r1.rms_mm,
                h.rms_mm,
                h.rms_mm / r1.rms_mm.max(1e-9),
                l.rms_mm,
                r1.delay_p99_ms,
                bound
            ),
        });
    }
    let mut p99_ok = true;
    let mut rms_ok = true;
    let mut detail = Vec::new();
    for r in report
        .rows
        .iter()
        .filter(|r| r.strategy == "recommended" && r.loss > 0.0)
    {
        if let (Some(t), Some(h)) = (
            find("retransmit-all", &r.impairment),
            find("hold", &r.impairment),
        ) {
            p99_ok &= r.delay_p99_ms < t.delay_p99_ms;
            rms_ok &= r.rms_mm < h.rms_mm;
            detail.push(format!(
                "{}: p99 {:.0}/{:.0} ms, rms {:.3}/{:.3} mm",
                r.impairment, r.delay_p99_ms, t.delay_p99_ms, r.rms_mm, h.rms_mm
            ));
        }
    }
    // (a table without a lossy row, `--corrupt 0.5` alone, has nothing to judge this goal
    // by: it is left out, as the paper goal is without a paper row)
    if !detail.is_empty() {
        out.push(GoalCheck {
            name: "recommended: p99 below retransmit-all and RMS below hold at every loss rate"
                .into(),
            pass: p99_ok && rms_ok,
            detail: detail.join("; "),
        });
    }
    if let Some((r, e)) = report
        .rows
        .iter()
        .zip(&report.extras)
        .find(|(r, _)| r.strategy == "recommended" && r.impairment == "paper")
    {
        out.push(GoalCheck {
            name: "paper preset: 90 Hz motion + 30 Hz state within 45 kb/s".into(),
            pass: r.wire_bps <= 45_000.0,
            detail: format!(
                "{:.1} kb/s total ({:.1} motion, {:.1} state), overhead {:.0}% of {:.1} kb/s payload",
                r.wire_bps / 1000.0,
                e.motion_wire_bps / 1000.0,
                e.state_wire_bps / 1000.0,
                e.overhead * 100.0,
                e.payload_bps / 1000.0
            ),
        });
    }
    out
}

/// Configuration of the corruption soak.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CorruptionSoakConfig {
    /// Frames to push through the corrupting direction.
    pub frames: u64,
    /// Corruption probability per frame.
    pub corrupt: f64,
    /// Seed.
    pub seed: u64,
}

/// Result of the corruption soak.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CorruptionSoakReport {
    /// Frames offered to the link (both directions).
    pub frames: u64,
    /// Frames the link corrupted.
    pub corrupted: u64,
    /// Frames the receivers rejected.
    pub rejected: u64,
    /// Messages delivered (motion samples as received, commands).
    pub delivered: u64,
    /// Delivered messages that differ from what was sent.
    pub corrupt_delivered: u64,
}

/// Pushes at least `frames` frames of a 90 Hz motion stream (with redundancy) and a
/// command stream through a corrupting link and checks every delivered message against
/// what was sent, exactly.
pub fn run_corruption_soak(cfg: &CorruptionSoakConfig) -> CorruptionSoakReport {
    let link = LinkParams {
        corrupt: cfg.corrupt,
        delay_ms: 1.0,
        ..LinkParams::default()
    };
    let fit = FitConfig {
        batch: 1,
        redundancy: 2,
        ..FitConfig::recommended(3)
    };
    let scfg = SessionConfig::farhand().with_channel(channel::MOTION, Policy::Fit(fit));
    let (Ok(a), Ok(b), Ok(ab), Ok(ba)) = (
        Session::new(scfg.clone()),
        Session::new(scfg),
        Link::new(link.clone(), cfg.seed),
        Link::new(link, cfg.seed ^ 1),
    ) else {
        return CorruptionSoakReport {
            frames: 0,
            corrupted: 0,
            rejected: 0,
            delivered: 0,
            corrupt_delivered: 0,
        };
    };
    let mut p = Pair::new(a, b, ab, ba);
    p.record_fates = true;
    let mut acceptable: BTreeMap<u32, Vec<Message>> = BTreeMap::new();
    let mut commands: BTreeMap<u32, Message> = BTreeMap::new();
    let mut next_cmd = 0u32;
    let (mut delivered, mut bad) = (0u64, 0u64);
    let mut i = 0u32;
    while p.ab.counters().offered + p.ba.counters().offered < cfg.frames {
        let t = Time((f64::from(i) * 1e6 / RATE_HZ) as u64);
        p.drive_until(t);
        let _ =
            p.a.send(channel::MOTION, Message::MotionTarget(reference_target(i)));
        if i.is_multiple_of(9) {
            let m = Message::SpeechText(SpeechText {
                time_us: t.0,
                text: format!("move {} mm left", i / 9),
                is_final: true,
                source: TranscriptSource::Typed,
                confidence: 0.9,
            });
            if p.a.send(channel::COMMAND, m.clone()).is_ok() {
                commands.insert(next_cmd, m);
                next_cmd += 1;
            }
        }
        if i.is_multiple_of(3) {
            let _ =
                p.b.send(channel::STATE, Message::RobotState(robot_state(i / 3)));
        }
        p.flush();
        for (_, bytes, _) in p.ab_fates.drain(..) {
            if let Ok((channel::MOTION, samples)) = decode_datagram(&bytes) {
                for (s, m) in samples {
                    let v = acceptable.entry(s).or_default();
                    if !v.contains(&m) {
                        v.push(m);
                    }
                }
            }
        }
        let (d, b) = check_soak_events(&mut p, &acceptable, &mut commands);
        delivered += d;
        bad += b;
        p.a_events.clear();
        if i.is_multiple_of(1024) {
            let keep = i.saturating_sub(2048);
            acceptable = acceptable.split_off(&keep);
        }
        i = i.wrapping_add(1);
    }
    // Let everything in flight land, and check it too.
    let end = p.now.plus(2_000_000);
    p.drive_until(end);
    let (d, b) = check_soak_events(&mut p, &acceptable, &mut commands);
    delivered += d;
    bad += b;
    CorruptionSoakReport {
        frames: p.ab.counters().offered + p.ba.counters().offered,
        corrupted: p.ab.counters().corrupted + p.ba.counters().corrupted,
        rejected: {
            let (a, b) = (p.a.stats(), p.b.stats());
            a.corrupt + a.invalid + b.corrupt + b.invalid
        },
        delivered,
        corrupt_delivered: bad,
    }
}

fn check_soak_events(
    p: &mut Pair,
    acceptable: &BTreeMap<u32, Vec<Message>>,
    commands: &mut BTreeMap<u32, Message>,
) -> (u64, u64) {
    let (mut delivered, mut bad) = (0u64, 0u64);
    for (_, e) in p.b_events.drain(..) {
        if let Event::Message {
            channel: ch,
            seq,
            message,
        } = e
        {
            delivered += 1;
            let ok = match ch {
                channel::MOTION => acceptable.get(&seq).is_some_and(|v| v.contains(&message)),
                channel::COMMAND => commands.remove(&seq).is_some_and(|m| m == message),
                _ => true,
            };
            bad += u64::from(!ok);
        }
    }
    (delivered, bad)
}

/// Configuration of the reliable soak.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReliableSoakConfig {
    /// Instructions to send.
    pub count: u32,
    /// Loss fraction (both directions).
    pub loss: f64,
    /// Duplication probability.
    pub duplicate: f64,
    /// Reordering probability.
    pub reorder: f64,
    /// Seed.
    pub seed: u64,
}

/// Result of the reliable soak.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReliableSoakReport {
    /// Instructions sent.
    pub sent: u64,
    /// Instructions delivered.
    pub delivered: u64,
    /// Delivered ones that were out of order, duplicated or altered.
    pub wrong: u64,
    /// Retransmissions.
    pub retransmissions: u64,
    /// Virtual seconds the run took.
    pub virtual_s: f64,
}

/// Sends `count` instructions on a reliable channel through a lossy, duplicating,
/// reordering link and checks exactly-once, in-order delivery.
pub fn run_reliable_soak(cfg: &ReliableSoakConfig) -> ReliableSoakReport {
    let link = LinkParams {
        loss: cfg.loss,
        duplicate: cfg.duplicate,
        reorder: cfg.reorder,
        delay_ms: 20.0,
        jitter_ms: 10.0,
        ..LinkParams::default()
    };
    let scfg = SessionConfig::farhand();
    let (Ok(a), Ok(b), Ok(ab), Ok(ba)) = (
        Session::new(scfg.clone()),
        Session::new(scfg),
        Link::new(link.clone(), cfg.seed),
        Link::new(link, cfg.seed ^ 1),
    ) else {
        return ReliableSoakReport {
            sent: 0,
            delivered: 0,
            wrong: 0,
            retransmissions: 0,
            virtual_s: 0.0,
        };
    };
    let mut p = Pair::new(a, b, ab, ba);
    let msg = |i: u32| {
        Message::SpeechText(SpeechText {
            time_us: u64::from(i),
            text: format!("instruction {i}"),
            is_final: true,
            source: TranscriptSource::Typed,
            confidence: 1.0,
        })
    };
    let (mut sent, mut expect, mut wrong) = (0u32, 0u32, 0u64);
    let mut t = Time::ZERO;
    let limit = Time::from_ms(u64::from(cfg.count) * 50 + 600_000);
    while (expect < cfg.count) && t < limit {
        while sent < cfg.count && p.a.send(channel::COMMAND, msg(sent)).is_ok() {
            sent += 1;
        }
        t = t.plus(5_000);
        p.drive_until(t);
        for (_, e) in p.b_events.drain(..) {
            if let Event::Message {
                channel: channel::COMMAND,
                seq,
                message,
            } = e
            {
                if seq != expect || message != msg(expect) {
                    wrong += 1;
                }
                expect = expect.max(seq + 1);
            }
        }
    }
    // Anything arriving after the last instruction would be a duplicate.
    p.drive_until(t.plus(30_000_000));
    wrong += p
        .b_events
        .iter()
        .filter(|(_, e)| {
            matches!(
                e,
                Event::Message {
                    channel: channel::COMMAND,
                    ..
                }
            )
        })
        .count() as u64;
    ReliableSoakReport {
        sent: u64::from(sent),
        delivered: u64::from(expect),
        wrong,
        retransmissions: p.a.stats().retransmissions,
        virtual_s: t.as_secs_f64(),
    }
}
