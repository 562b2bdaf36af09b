//! A seeded procedural 3-D hand generator for the finger-guessing game.
//!
//! ```text
//!   player (seed, index) ── hand size, bone proportions, style, preferred speed, tracker noise
//!        │
//!   trial: start shape (rock fist, or a relaxed hand) ── hold ── transition ── hold
//!                      original stage            intermediate        completion stage
//!        │             (pre-roll frames)         (2-6 frames: fast 2-3, medium 4, slow 5-6)
//!        │   target "none": no throw; the relaxed hand rests and drifts by <= 0.1 of a curl
//!   pose (finger curls, spreads, thumb curl) ─> local joints ─> random rigid placement + drift
//!        ─> tracker noise (Gaussian per joint, rare jumps) ─> 25 WebXR joints per frame
//! ```
//!
//! The hand is a kinematic sketch, written here because no maintained crate models a WebXR hand:
//! a local right-hand frame with x towards the thumb side, y along the fingers and z the palm
//! normal; each finger bends its three joints towards the palm in proportion to one curl value
//! (MCP 83°, PIP 100°, DIP 63° at full curl) after an abduction (spread) about z; the thumb
//! blends its three segment directions between an open and an across-the-palm pose. Left-handed
//! players are mirrored in x and reported as [`Handedness::Left`].
//!
//! # The "none" class
//!
//! The paper's data has no "none": every trial starts at the original stage (a fist) and is
//! labelled, from its first moving frame, by the gesture it completes. A relaxed, half-bent hand
//! is what the paper's Fig. 7(c)-(d) shows as the intermediate stage of rock -> paper ("the five
//! fingers clearly show different degrees of openness"), so a fist that opens half-way and
//! stops cannot be told from the start of a paper throw until the frame after it stops; labelling
//! such a window "none" would contradict the paper's labels for the same frames. Here "none"
//! therefore means *no throw*: a trial with target `None` starts from a relaxed hand and stays
//! relaxed, drifting by at most [`RELAXED_DRIFT`] per curl over its "transition"
//! ([`Player::relaxed_drift`]). A relaxed hand can still be the original stage of any throw
//! (`relaxed_start`), and those frames are labelled `None` until the throw starts.

use crate::features::{Handedness, Joints, joint};
use crate::{GestureError, Shape};
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

const FLEX_GAIN: [f32; 3] = [1.45, 1.75, 1.1];

/// Finger curls of a relaxed ("none") hand.
pub const RELAXED_CURL: std::ops::Range<f32> = 0.3..0.65;
/// Thumb curl of a relaxed hand.
pub const RELAXED_THUMB: std::ops::Range<f32> = 0.2..0.55;
/// Largest change of a curl while a relaxed hand drifts through one "none" trial.
pub const RELAXED_DRIFT: f32 = 0.1;

/// A standard normal sample (Box-Muller; the workspace's `rand` has no distributions).
pub(crate) fn normal<R: Rng>(rng: &mut R) -> f32 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random::<f64>();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

fn normalize(v: [f32; 3]) -> [f32; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    v.map(|x| x / n)
}

fn add_scaled(p: [f32; 3], d: [f32; 3], s: f32) -> [f32; 3] {
    [p[0] + d[0] * s, p[1] + d[1] * s, p[2] + d[2] * s]
}

/// Rotates `v` by the axis-angle vector `r` (Rodrigues).
fn rotate(r: [f32; 3], v: [f32; 3]) -> [f32; 3] {
    let th = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    if th < 1e-9 {
        return v;
    }
    let k = r.map(|x| x / th);
    let (s, c) = th.sin_cos();
    let kxv = [
        k[1] * v[2] - k[2] * v[1],
        k[2] * v[0] - k[0] * v[2],
        k[0] * v[1] - k[1] * v[0],
    ];
    let kv = k[0] * v[0] + k[1] * v[1] + k[2] * v[2];
    std::array::from_fn(|i| v[i] * c + kxv[i] * s + k[i] * kv * (1.0 - c))
}

/// Rotates every joint by the axis-angle vector `rotation` (radians) then translates it.
pub fn rigid_transform(joints: &Joints, translation: [f32; 3], rotation: [f32; 3]) -> Joints {
    joints.map(|p| {
        let q = rotate(rotation, p);
        [
            q[0] + translation[0],
            q[1] + translation[1],
            q[2] + translation[2],
        ]
    })
}

/// A hand shape as the generator's few degrees of freedom.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Curl of index, middle, ring, pinky: 0 straight, 1 fully bent.
    pub curls: [f32; 4],
    /// Abduction of each finger about the palm normal, radians (positive towards the thumb).
    pub spreads: [f32; 4],
    /// Thumb: 0 open to the side, 1 folded across the palm.
    pub thumb: f32,
}

impl Pose {
    /// The noise-free pose of a class (`None` is a relaxed, half-bent hand).
    pub fn canonical(shape: Shape) -> Pose {
        let closed = 0.95;
        match shape {
            Shape::Rock => Pose {
                curls: [closed; 4],
                spreads: [0.03, 0.0, -0.03, -0.06],
                thumb: 0.92,
            },
            Shape::Paper => Pose {
                curls: [0.03; 4],
                spreads: [0.2, 0.03, -0.12, -0.26],
                thumb: 0.05,
            },
            Shape::Scissors => Pose {
                curls: [0.04, 0.04, closed, closed],
                spreads: [0.22, -0.12, -0.05, -0.08],
                thumb: 0.85,
            },
            Shape::Point => Pose {
                curls: [0.04, closed, closed, closed],
                spreads: [0.06, 0.0, -0.03, -0.06],
                thumb: 0.78,
            },
            Shape::None => Pose {
                curls: [0.42, 0.47, 0.5, 0.52],
                spreads: [0.08, 0.0, -0.06, -0.12],
                thumb: 0.35,
            },
        }
    }

    /// Linear blend `self -> other` at `t` in `[0, 1]`.
    pub fn lerp(&self, other: &Pose, t: f32) -> Pose {
        let l = |a: f32, b: f32| a + (b - a) * t;
        Pose {
            curls: std::array::from_fn(|k| l(self.curls[k], other.curls[k])),
            spreads: std::array::from_fn(|k| l(self.spreads[k], other.spreads[k])),
            thumb: l(self.thumb, other.thumb),
        }
    }
}

/// One player's hand geometry in the local right-hand frame, metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HandModel {
    /// Bases of the four finger metacarpals (WebXR `*-metacarpal` joints).
    pub metacarpal_bases: [[f32; 3]; 4],
    /// The four knuckles (WebXR `*-phalanx-proximal` joints).
    pub knuckles: [[f32; 3]; 4],
    /// Proximal, intermediate and distal(-to-tip) phalanx lengths per finger.
    pub phalanges: [[f32; 3]; 4],
    /// Thumb carpometacarpal joint (WebXR `thumb-metacarpal`).
    pub thumb_base: [f32; 3],
    /// Thumb metacarpal, proximal and distal(-to-tip) lengths.
    pub thumb_lengths: [f32; 3],
}

impl HandModel {
    /// An average adult hand (middle finger tip about 19 cm from the wrist).
    pub fn reference() -> HandModel {
        HandModel {
            metacarpal_bases: [
                [0.012, 0.02, 0.0],
                [0.004, 0.02, 0.0],
                [-0.006, 0.02, 0.0],
                [-0.014, 0.018, 0.0],
            ],
            knuckles: [
                [0.025, 0.085, 0.0],
                [0.008, 0.088, 0.0],
                [-0.01, 0.082, 0.0],
                [-0.027, 0.075, 0.0],
            ],
            phalanges: [
                [0.04, 0.024, 0.02],
                [0.045, 0.028, 0.021],
                [0.042, 0.026, 0.021],
                [0.033, 0.019, 0.019],
            ],
            thumb_base: [0.022, 0.028, 0.012],
            thumb_lengths: [0.042, 0.032, 0.026],
        }
    }

    /// A random player's hand: overall scale in `[0.85, 1.15]`, each bone within ±6 %.
    pub fn random<R: Rng>(rng: &mut R) -> HandModel {
        let base = HandModel::reference();
        let scale = rng.random_range(0.85f32..1.15);
        let mut jitter = |v: f32| v * scale * rng.random_range(0.94f32..1.06);
        HandModel {
            metacarpal_bases: base.metacarpal_bases.map(|p| p.map(&mut jitter)),
            knuckles: base.knuckles.map(|p| p.map(&mut jitter)),
            phalanges: base.phalanges.map(|p| p.map(&mut jitter)),
            thumb_base: base.thumb_base.map(&mut jitter),
            thumb_lengths: base.thumb_lengths.map(&mut jitter),
        }
    }

    /// The 25 WebXR joints of `pose`, local frame, right hand.
    pub fn joints(&self, pose: &Pose) -> Joints {
        let mut out = [[0.0f32; 3]; 25];
        out[joint::WRIST] = [0.0, 0.0, 0.0];
        // thumb
        let c = pose.thumb.clamp(0.0, 1.0);
        let open = [[0.55, 0.8, 0.2], [0.45, 0.88, 0.1], [0.4, 0.92, 0.0]];
        let closed = [[0.25, 0.65, 0.72], [-0.45, 0.6, 0.66], [-0.85, 0.15, 0.5]];
        let mut p = self.thumb_base;
        out[joint::THUMB_METACARPAL] = p;
        for seg in 0..3 {
            let d = normalize(std::array::from_fn(|k| {
                open[seg][k] + (closed[seg][k] - open[seg][k]) * c
            }));
            p = add_scaled(p, d, self.thumb_lengths[seg]);
            out[joint::THUMB_METACARPAL + 1 + seg] = p;
        }
        // fingers
        for f in 0..4 {
            let base = joint::INDEX_METACARPAL + 5 * f;
            out[base] = self.metacarpal_bases[f];
            let (sa, ca) = pose.spreads[f].sin_cos();
            let along = [sa, ca, 0.0];
            let mut p = self.knuckles[f];
            out[base + 1] = p;
            let curl = pose.curls[f].clamp(0.0, 1.05);
            let mut theta = 0.0f32;
            for seg in 0..3 {
                theta += curl * FLEX_GAIN[seg];
                let (s, c) = theta.sin_cos();
                let d = [along[0] * c, along[1] * c, s];
                p = add_scaled(p, d, self.phalanges[f][seg]);
                out[base + 2 + seg] = p;
            }
        }
        out
    }
}

/// How fast a player completes a transition (the paper's fast / medium / slow).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Speed {
    /// 2-3 frames.
    Fast,
    /// 4 frames.
    Medium,
    /// 5-6 frames.
    Slow,
}

impl Speed {
    /// All three speeds.
    pub const ALL: [Speed; 3] = [Speed::Fast, Speed::Medium, Speed::Slow];

    fn frames<R: Rng>(self, rng: &mut R) -> usize {
        match self {
            Speed::Fast => rng.random_range(2..=3),
            Speed::Medium => 4,
            Speed::Slow => rng.random_range(5..=6),
        }
    }
}

/// One player's persistent traits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Player {
    /// Hand geometry.
    pub hand: HandModel,
    /// Left or right hand.
    pub handedness: Handedness,
    /// How far the player closes the fist (curl at rock).
    pub fist_curl: f32,
    /// Residual curl of an open finger.
    pub open_curl: f32,
    /// Scale of finger spreads.
    pub spread_scale: f32,
    /// Tracker noise standard deviation, metres.
    pub noise_sd: f32,
}

impl Player {
    /// Player `index` of the population drawn from `seed` (same arguments, same player).
    pub fn new(seed: u64, index: u32, left_fraction: f32) -> Player {
        let mut rng = ChaCha8Rng::seed_from_u64(
            seed ^ (u64::from(index) + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        Player {
            hand: HandModel::random(&mut rng),
            handedness: if rng.random::<f32>() < left_fraction {
                Handedness::Left
            } else {
                Handedness::Right
            },
            fist_curl: rng.random_range(0.82f32..1.0),
            open_curl: rng.random_range(0.0f32..0.1),
            spread_scale: rng.random_range(0.7f32..1.3),
            noise_sd: rng.random_range(0.001f32..0.004),
        }
    }

    /// Where a resting relaxed hand `from` drifts to: each curl and the thumb move by at most
    /// [`RELAXED_DRIFT`] within the relaxed ranges, each spread by at most a third of that.
    pub fn relaxed_drift<R: Rng>(&self, from: &Pose, rng: &mut R) -> Pose {
        let d = RELAXED_DRIFT;
        let mut p = *from;
        for k in 0..4 {
            p.curls[k] =
                (p.curls[k] + rng.random_range(-d..d)).clamp(RELAXED_CURL.start, RELAXED_CURL.end);
            p.spreads[k] += rng.random_range(-d..d) / 3.0;
        }
        p.thumb = (p.thumb + rng.random_range(-d..d)).clamp(RELAXED_THUMB.start, RELAXED_THUMB.end);
        p
    }

    /// A noisy instance of `shape` in this player's style.
    pub fn pose<R: Rng>(&self, shape: Shape, rng: &mut R) -> Pose {
        let mut p = Pose::canonical(shape);
        let jitter = |rng: &mut R, sd: f32| normal(rng) * sd;
        for k in 0..4 {
            p.curls[k] = match shape {
                Shape::None => rng.random_range(RELAXED_CURL),
                _ if p.curls[k] > 0.5 => self.fist_curl + jitter(rng, 0.04),
                _ => self.open_curl + jitter(rng, 0.03).abs(),
            };
            p.spreads[k] = p.spreads[k] * self.spread_scale + jitter(rng, 0.03);
        }
        p.thumb = match shape {
            Shape::None => rng.random_range(RELAXED_THUMB),
            _ => (p.thumb + jitter(rng, 0.05)).clamp(0.0, 1.0),
        };
        p
    }
}

/// Parameters of a synthetic data set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthParams {
    /// Population seed.
    pub seed: u64,
    /// First player index (held-out players use indices the training set does not).
    pub first_player: u32,
    /// Number of players.
    pub players: u32,
    /// Trials per player, target class and speed.
    pub repeats: u32,
    /// Target classes of the transitions.
    pub targets: Vec<Shape>,
    /// Frames of the original stage before the transition starts.
    pub pre_frames: usize,
    /// Frames held after completion.
    pub post_frames: usize,
    /// Fraction of left-handed players.
    pub left_fraction: f32,
    /// Probability that a trial starts from a relaxed hand instead of a fist.
    pub relaxed_start: f32,
    /// Draw of the throws: the same players (hands, styles, noise) with other throws for
    /// another value (0 is the original draw).
    #[serde(default)]
    pub draw: u64,
}

impl Default for SynthParams {
    fn default() -> Self {
        SynthParams {
            seed: 0,
            first_player: 0,
            players: 10,
            repeats: 8,
            targets: Shape::ALL.to_vec(),
            pre_frames: 6,
            post_frames: 3,
            left_fraction: 0.2,
            relaxed_start: 0.3,
            draw: 0,
        }
    }
}

/// Upper bound on generated trials (memory guard).
pub const MAX_TRIALS: usize = 200_000;

impl SynthParams {
    /// Validates the parameters.
    pub fn check(&self) -> Result<(), GestureError> {
        // (checked: huge counts overflowed here, and a first player near u32::MAX overflowed
        // the range of players in `generate`, both panics in debug builds)
        let n = (self.players as usize)
            .checked_mul(self.repeats as usize)
            .and_then(|n| n.checked_mul(self.targets.len()))
            .and_then(|n| n.checked_mul(3))
            .unwrap_or(usize::MAX);
        if self.first_player.checked_add(self.players).is_none() {
            return Err(GestureError::InvalidParam(
                "first_player + players must fit in 32 bits".into(),
            ));
        }
        if n == 0 {
            return Err(GestureError::InvalidParam(
                "synthetic set has no trials".into(),
            ));
        }
        if n > MAX_TRIALS {
            return Err(GestureError::InvalidParam(format!(
                "{n} trials exceed the limit of {MAX_TRIALS}"
            )));
        }
        if self.pre_frames < 2 || self.pre_frames > 64 || self.post_frames > 64 {
            return Err(GestureError::InvalidParam(
                "pre_frames must be in 2..=64 and post_frames at most 64".into(),
            ));
        }
        if !(0.0..=1.0).contains(&self.left_fraction) || !(0.0..=1.0).contains(&self.relaxed_start)
        {
            return Err(GestureError::InvalidParam(
                "left_fraction and relaxed_start must be in [0, 1]".into(),
            ));
        }
        Ok(())
    }

    /// Generates every trial (deterministic given the parameters).
    pub fn generate(&self) -> Result<Vec<Trial>, GestureError> {
        self.check()?;
        let mut trials = Vec::new();
        for pi in self.first_player..self.first_player + self.players {
            let player = Player::new(self.seed, pi, self.left_fraction);
            let mut rng = ChaCha8Rng::seed_from_u64(
                self.seed.wrapping_add(0x5151)
                    ^ u64::from(pi) << 20
                    ^ self.draw.wrapping_mul(0xD1B5_4A32_D192_ED03),
            );
            for &target in &self.targets {
                for speed in Speed::ALL {
                    for _ in 0..self.repeats {
                        trials.push(Trial::generate(&player, pi, target, speed, self, &mut rng));
                    }
                }
            }
        }
        Ok(trials)
    }
}

/// How far the pose has moved from the start shape to the target at frame `t` of a trial whose
/// transition starts at `start` and takes `len` frames: a smoothstep over the transition
/// (0 before it, 1 from its last frame on).
pub fn pose_progress(t: usize, start: usize, len: usize) -> f32 {
    let k = t as f32 - start as f32 + 1.0;
    let u = (k / len.max(1) as f32).clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// The paper's three stages of a transition (§II.E, Fig. 7), by how far the pose has moved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Close to the start shape: before the transition, or less than a third of the way.
    Original,
    /// A third to two thirds of the way: the fingers clearly show different degrees of openness.
    Intermediate,
    /// More than two thirds of the way, and the hold after it.
    Completion,
}

impl Stage {
    /// The stage of a pose `progress` in `[0, 1]` (thirds of the way, the paper's Fig. 7 shows
    /// two frames per stage).
    pub fn of_progress(progress: f32) -> Stage {
        if progress < 1.0 / 3.0 {
            Stage::Original
        } else if progress <= 2.0 / 3.0 {
            Stage::Intermediate
        } else {
            Stage::Completion
        }
    }
}

/// One recorded throw: frames at the model's frame interval.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    /// Player index.
    pub player: u32,
    /// Which hand.
    pub handedness: Handedness,
    /// Shape of the original stage.
    pub start: Shape,
    /// Shape the hand ends in (the label).
    pub target: Shape,
    /// Speed class.
    pub speed: Speed,
    /// First frame of the transition.
    pub transition_start: usize,
    /// Frames of the transition (2-6); frame `transition_start + transition_len - 1` completes it.
    pub transition_len: usize,
    /// World-frame WebXR joints per frame.
    pub frames: Vec<Joints>,
}

impl Trial {
    fn generate<R: Rng>(
        player: &Player,
        index: u32,
        target: Shape,
        speed: Speed,
        params: &SynthParams,
        rng: &mut R,
    ) -> Trial {
        let relaxed = rng.random::<f32>() < params.relaxed_start;
        // "none" is a hand that does not throw: it rests relaxed and only drifts (see
        // `Player::relaxed_drift`); the other targets start from a fist or a relaxed hand.
        let start = if relaxed || target == Shape::None {
            Shape::None
        } else {
            Shape::Rock
        };
        let from = player.pose(start, rng);
        let to = if target == Shape::None {
            player.relaxed_drift(&from, rng)
        } else {
            player.pose(target, rng)
        };
        let n = speed.frames(rng);
        let total = params.pre_frames + n + params.post_frames;
        // placement: about 40 cm in front of the head, any yaw, moderate pitch and roll
        let yaw = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
        let tilt = [normal(rng) * 0.35, 0.0, normal(rng) * 0.35];
        let base_rot = [tilt[0], yaw, tilt[2]];
        let base_pos = [
            rng.random_range(-0.2f32..0.2),
            rng.random_range(1.0f32..1.5),
            rng.random_range(-0.55f32..-0.3),
        ];
        let drift: [f32; 3] = std::array::from_fn(|_| normal(rng) * 0.01);
        let spin: [f32; 3] = std::array::from_fn(|_| normal(rng) * 0.02);
        let mut frames = Vec::with_capacity(total);
        for t in 0..total {
            let progress = pose_progress(t, params.pre_frames, n);
            let pose = from.lerp(&to, progress);
            let mut local = player.hand.joints(&pose);
            if player.handedness == Handedness::Left {
                for p in &mut local {
                    p[0] = -p[0];
                }
            }
            let tf = t as f32;
            let rot = std::array::from_fn(|i| base_rot[i] + spin[i] * tf);
            let pos = std::array::from_fn(|i| base_pos[i] + drift[i] * tf);
            let mut world = rigid_transform(&local, pos, rot);
            for p in &mut world {
                for v in p.iter_mut() {
                    *v += normal(rng) * player.noise_sd;
                }
                if rng.random::<f32>() < 0.005 {
                    let axis = rng.random_range(0..3);
                    p[axis] += rng.random_range(-0.015f32..0.015);
                }
            }
            frames.push(world);
        }
        Trial {
            player: index,
            handedness: player.handedness,
            start,
            target,
            speed,
            transition_start: params.pre_frames,
            transition_len: n,
            frames,
        }
    }

    /// Fraction of the transition seen once frame `t` is in (0 before it starts, 1 at completion).
    pub fn progress_at(&self, t: usize) -> f32 {
        let seen = (t + 1).saturating_sub(self.transition_start);
        (seen as f32 / self.transition_len as f32).min(1.0)
    }

    /// Index of the frame that completes the transition.
    pub fn completion_frame(&self) -> usize {
        self.transition_start + self.transition_len - 1
    }

    /// How far the pose has moved towards the target at frame `t` ([`pose_progress`]).
    pub fn pose_progress_at(&self, t: usize) -> f32 {
        pose_progress(t, self.transition_start, self.transition_len)
    }

    /// The paper's stage at frame `t`.
    pub fn stage_at(&self, t: usize) -> Stage {
        Stage::of_progress(self.pose_progress_at(t))
    }

    /// The class a window ending at frame `t` is trained with: the target (the completed
    /// gesture, as the paper labels its samples) once the hand has left the original stage, else
    /// the start shape. A window that ends in the original stage shows a hand still "similar to"
    /// the start shape (the first frame of a slow throw moves a finger by less than the tracker
    /// noise), so it carries no evidence of the target; labelling it with the target would teach
    /// the network to call a held fist with a twitching finger "point".
    pub fn label_at(&self, t: usize) -> Shape {
        if self.stage_at(t) == Stage::Original {
            self.start
        } else {
            self.target
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_that_overflow_are_refused() {
        // `players * repeats * targets * 3`, and `first_player + players`, overflowed: panics
        // in debug builds (in release the first wrapped, the second gave no trials at all)
        for p in [
            SynthParams {
                players: u32::MAX,
                repeats: u32::MAX,
                targets: vec![Shape::Rock; 3],
                ..SynthParams::default()
            },
            SynthParams {
                first_player: u32::MAX,
                players: 1,
                repeats: 1,
                ..SynthParams::default()
            },
        ] {
            assert!(
                matches!(p.generate(), Err(GestureError::InvalidParam(_))),
                "{p:?}"
            );
        }
        // the last players there are are still there
        let p = SynthParams {
            first_player: u32::MAX - 1,
            players: 1,
            repeats: 1,
            targets: vec![Shape::Rock],
            ..SynthParams::default()
        };
        assert_eq!(p.generate().map(|t| t.len()).ok(), Some(3));
    }

    #[test]
    fn same_seed_same_trials_and_players_differ() {
        let p = SynthParams {
            players: 2,
            repeats: 1,
            ..SynthParams::default()
        };
        let a = p.generate().unwrap();
        let b = p.generate().unwrap();
        assert_eq!(a, b);
        assert_eq!(a.len(), 2 * 5 * 3);
        let p0 = Player::new(0, 0, 0.2);
        let p1 = Player::new(0, 1, 0.2);
        assert_ne!(p0.hand, p1.hand);
        // another draw: the same players, other throws
        let c = SynthParams {
            draw: 1,
            ..p.clone()
        }
        .generate()
        .unwrap();
        assert_eq!(c.len(), a.len());
        assert!(a.iter().zip(&c).all(|(x, y)| x.player == y.player
            && x.handedness == y.handedness
            && x.target == y.target));
        assert!(a.iter().zip(&c).any(|(x, y)| x.frames != y.frames));
    }

    #[test]
    fn transitions_take_two_to_six_frames_by_speed() {
        let p = SynthParams {
            players: 3,
            repeats: 4,
            ..SynthParams::default()
        };
        for t in p.generate().unwrap() {
            let ok = match t.speed {
                Speed::Fast => (2..=3).contains(&t.transition_len),
                Speed::Medium => t.transition_len == 4,
                Speed::Slow => (5..=6).contains(&t.transition_len),
            };
            assert!(ok);
            assert_eq!(t.frames.len(), 6 + t.transition_len + 3);
            assert_eq!(t.progress_at(t.transition_start - 1), 0.0);
            assert_eq!(t.progress_at(t.completion_frame()), 1.0);
            assert_eq!(t.label_at(t.completion_frame()), t.target);
            assert_eq!(t.stage_at(t.completion_frame()), Stage::Completion);
            assert_eq!(t.label_at(t.transition_start - 1), t.start);
            // the original stage ends before a third of the way, whatever the speed
            let stages: Vec<Stage> = (0..t.frames.len()).map(|f| t.stage_at(f)).collect();
            assert!(stages.windows(2).all(|w| w[0] as u8 <= w[1] as u8));
        }
    }

    #[test]
    fn stages_split_the_way_in_thirds() {
        // frames of the transition (start 6): the stage of each, by speed
        let stages = |len: usize| -> Vec<Stage> {
            (6..6 + len)
                .map(|t| Stage::of_progress(pose_progress(t, 6, len)))
                .collect()
        };
        use Stage::{Completion as C, Intermediate as I, Original as O};
        assert_eq!(stages(2), [I, C]);
        assert_eq!(stages(3), [O, C, C]);
        assert_eq!(stages(4), [O, I, C, C]);
        assert_eq!(stages(5), [O, I, I, C, C]);
        assert_eq!(stages(6), [O, O, I, C, C, C]);
        assert_eq!(pose_progress(5, 6, 4), 0.0);
        assert_eq!(pose_progress(20, 6, 4), 1.0);
    }

    #[test]
    fn none_trials_rest_relaxed_and_drift_little() {
        let p = SynthParams {
            players: 3,
            repeats: 4,
            ..SynthParams::default()
        };
        let trials = p.generate().unwrap();
        let none: Vec<&Trial> = trials.iter().filter(|t| t.target == Shape::None).collect();
        assert_eq!(none.len(), 3 * 3 * 4);
        assert!(none.iter().all(|t| t.start == Shape::None));
        // other throws still start from a fist or, sometimes, a relaxed hand
        assert!(
            trials
                .iter()
                .any(|t| t.target != Shape::None && t.start == Shape::None)
        );
        assert!(trials.iter().any(|t| t.start == Shape::Rock));
        let player = Player::new(0, 0, 0.2);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..200 {
            let from = player.pose(Shape::None, &mut rng);
            let to = player.relaxed_drift(&from, &mut rng);
            for k in 0..4 {
                assert!((to.curls[k] - from.curls[k]).abs() <= RELAXED_DRIFT);
                assert!(RELAXED_CURL.contains(&to.curls[k]) || to.curls[k] == RELAXED_CURL.end);
            }
            assert!((to.thumb - from.thumb).abs() <= RELAXED_DRIFT);
        }
    }

    #[test]
    fn bad_params_are_rejected() {
        let p = SynthParams {
            players: 0,
            ..SynthParams::default()
        };
        assert!(p.generate().is_err());
        let p = SynthParams {
            left_fraction: 2.0,
            ..SynthParams::default()
        };
        assert!(p.check().is_err());
    }
}
