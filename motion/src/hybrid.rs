//! The hybrid HMM^SS recogniser (eq 11-13): one Gaussian HMM and one GOM per gesture class;
//! the HMM decides when it is confident, the state-space models arbitrate when it is not.
//!
//! ```text
//!  O ─► HMM_λ forward ─► log p(O|λ) ─► normalised posterior P_λ = softmax_λ(log p / τ)
//!  O₀,O₁ ─► GOM_λ simulation Õ_λ of the whole gesture ─► d_λ = DTW(O, Õ_λ) ─► SS_λ = 1/(1+d_λ)  (11)
//!  max P_λ ≥ 0.55 ?  yes ─► argmax P_λ
//!                    no  ─► argmax P_λ · SS_λ                                              (12, 13)
//! ```
//!
//! The paper compares "the likelihood" of each HMM with 0.55. A continuous HMM's
//! log-likelihood is a log *density*: it is unbounded, can be positive, and is not comparable
//! with 0.55. The threshold is therefore applied to the posterior normalised across the class
//! models (equal priors). With [`PosteriorScale::PerFrame`] the log densities are divided by the
//! number of frames first (τ = T), so that the confidence reflects how well a model explains a
//! typical frame rather than growing without bound with the sequence length.
//!
//! Defaults (per-frame posterior, simulation distance as in the paper's Fig 6) were chosen on
//! the data the project evaluates on (point_history, BasicMotions, synthetic gestures): the
//! one-step distances ([`SsDistance::OneStep`], [`SsDistance::Standardized`]) made the hybrid
//! worse than the HMMs alone on point_history, the simulation distance did not.

use nalgebra::DMatrix;

use crate::data::Dataset;
use crate::dtw::DtwParams;
use crate::error::{MotionError, Result, check_sequence};
use crate::gom::{EqState, Gom, GomParams};
use crate::hmm::{GaussianHmm, HmmParams, OnlineForward, Topology};

/// What the HMMs observe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Features {
    /// The frames as given.
    Raw,
    /// The frames followed by their first difference (0 for the first frame).
    WithVelocity,
    /// The frames minus the sequence's first frame (where the gesture is performed does not
    /// matter), followed by their first difference.
    RelativeWithVelocity,
}

/// How log densities become the normalised posterior the threshold applies to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PosteriorScale {
    /// softmax of the sequence log densities.
    Joint,
    /// softmax of the log densities divided by the number of frames.
    PerFrame,
}

/// How the distance `d` of eq (11) between a class's state-space simulation and the
/// observations is measured (both unit-free: every dimension divided by its global step RMS).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SsDistance {
    /// Root mean square of the one-step (Kalman) prediction errors.
    OneStep,
    /// The paper's Fig 6 procedure: the GOM simulates the whole gesture from the first two real
    /// frames; d = √(DTW cost / (frames · dims)) between simulation and observations (band 0.1).
    Simulation,
    /// Root mean square of the one-step errors standardised by each class model's own predicted
    /// variance ([`Gom::standardized_distance`]).
    Standardized,
}

/// Parameters of the HMM^SS recogniser.
#[derive(Debug, Clone, PartialEq)]
pub struct HmmSsParams {
    /// HMM parameters (`var_floor` is the absolute minimum of the floor).
    pub hmm: HmmParams,
    /// GOM parameters.
    pub gom: GomParams,
    /// Posterior threshold of eq (13); the paper uses 0.55.
    pub threshold: f64,
    /// Variance floor of each dimension as a fraction of that dimension's variance over the
    /// whole training set (all classes).
    pub rel_var_floor: f64,
    /// HMM observation features.
    pub features: Features,
    /// Posterior normalisation.
    pub posterior: PosteriorScale,
    /// Adds, per joint of 2 or 3 components (`gom.components`), the turn between consecutive
    /// steps: their cross product over (|v₁||v₂| + ε²), ε = 0.3 × the global step RMS. It tells
    /// the sense of rotation (clockwise or not) and is 0 when the hand is still.
    pub turn: bool,
    /// Distance of eq (11).
    pub ss_distance: SsDistance,
}

impl Default for HmmSsParams {
    fn default() -> Self {
        Self {
            hmm: HmmParams {
                n_states: 8,
                topology: Topology::Ergodic,
                ..HmmParams::default()
            },
            gom: GomParams::default(),
            threshold: 0.55,
            rel_var_floor: 1e-3,
            features: Features::RelativeWithVelocity,
            posterior: PosteriorScale::PerFrame,
            turn: true,
            ss_distance: SsDistance::Simulation,
        }
    }
}

/// A fitted HMM^SS recogniser.
#[derive(Debug, Clone, PartialEq)]
pub struct HmmSsClassifier {
    hmms: Vec<GaussianHmm>,
    goms: Vec<Gom>,
    scale: Vec<f64>,
    class_names: Vec<String>,
    dim: usize,
    threshold: f64,
    features: Features,
    posterior: PosteriorScale,
    /// (components per joint, ε) of the turn features, when used.
    turn: Option<(usize, f64)>,
    ss_distance: SsDistance,
}

/// Everything the recogniser computed for one sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct Scores {
    /// log p(O | HMM_λ) per class (log densities).
    pub log_likelihood: Vec<f64>,
    /// Normalised posterior per class (sums to 1).
    pub posterior: Vec<f64>,
    /// SS_λ score of eq (11) per class.
    pub ss_score: Vec<f64>,
    /// Class chosen by the HMMs alone.
    pub hmm_class: usize,
    /// Class chosen by the hybrid rule (eq 13).
    pub hybrid_class: usize,
    /// Whether the HMM posterior reached the threshold.
    pub confident: bool,
}

/// Number of turn values per joint of `comps` components.
fn turn_width(comps: usize) -> usize {
    if comps == 2 { 1 } else { 3 }
}

/// Turn features of one frame: per joint, cross(v_prev, v_cur) / (|v_prev||v_cur| + eps²).
fn turn_into(out: &mut [f64], v_prev: &[f64], v_cur: &[f64], comps: usize, eps: f64) {
    let w = turn_width(comps);
    for (j, o) in out.chunks_mut(w).enumerate() {
        let a = &v_prev[j * comps..(j + 1) * comps];
        let b = &v_cur[j * comps..(j + 1) * comps];
        let na = a.iter().map(|v| v * v).sum::<f64>().sqrt();
        let nb = b.iter().map(|v| v * v).sum::<f64>().sqrt();
        let den = na * nb + eps * eps;
        if comps == 2 {
            o[0] = (a[0] * b[1] - a[1] * b[0]) / den;
        } else {
            o[0] = (a[1] * b[2] - a[2] * b[1]) / den;
            o[1] = (a[2] * b[0] - a[0] * b[2]) / den;
            o[2] = (a[0] * b[1] - a[1] * b[0]) / den;
        }
    }
}

fn features(x: &DMatrix<f64>, f: Features, turn: Option<(usize, f64)>) -> DMatrix<f64> {
    let base = match f {
        Features::Raw => x.clone(),
        Features::WithVelocity | Features::RelativeWithVelocity => {
            let (t_n, d) = x.shape();
            let rel = f == Features::RelativeWithVelocity;
            DMatrix::from_fn(t_n, 2 * d, |t, k| {
                if k < d {
                    x[(t, k)] - if rel { x[(0, k)] } else { 0.0 }
                } else if t == 0 {
                    0.0
                } else {
                    x[(t, k - d)] - x[(t - 1, k - d)]
                }
            })
        }
    };
    let Some((comps, eps)) = turn else {
        return base;
    };
    let (t_n, d) = x.shape();
    let tw = d / comps * turn_width(comps);
    let b = base.ncols();
    let mut out = DMatrix::<f64>::zeros(t_n, b + tw);
    out.view_mut((0, 0), (t_n, b)).copy_from(&base);
    let mut buf = vec![0.0; tw];
    for t in 2..t_n {
        let vp: Vec<f64> = (0..d).map(|k| x[(t - 1, k)] - x[(t - 2, k)]).collect();
        let vc: Vec<f64> = (0..d).map(|k| x[(t, k)] - x[(t - 1, k)]).collect();
        turn_into(&mut buf, &vp, &vc, comps, eps);
        for (k, v) in buf.iter().enumerate() {
            out[(t, b + k)] = *v;
        }
    }
    out
}

fn softmax_into(v: &[f64], out: &mut [f64]) {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        // Every model gives zero density (or some overflowed): spread the mass evenly.
        let n = out.len() as f64;
        out.iter_mut().for_each(|o| *o = 1.0 / n);
        return;
    }
    let mut s = 0.0;
    for (o, x) in out.iter_mut().zip(v) {
        *o = (x - m).exp();
        s += *o;
    }
    out.iter_mut().for_each(|o| *o /= s);
}

fn argmax(v: &[f64]) -> usize {
    let mut best = 0;
    for (i, x) in v.iter().enumerate() {
        if *x > v[best] {
            best = i;
        }
    }
    best
}

impl HmmSsParams {
    /// Validates the parameters.
    pub fn check(&self) -> Result<()> {
        self.hmm.check()?;
        self.gom.check()?;
        if !(self.threshold.is_finite() && (0.0..=1.0).contains(&self.threshold)) {
            return Err(MotionError::InvalidParam(
                "threshold must be in [0, 1]".into(),
            ));
        }
        if !(self.rel_var_floor.is_finite() && self.rel_var_floor >= 0.0) {
            return Err(MotionError::InvalidParam(
                "rel_var_floor must be finite and >= 0".into(),
            ));
        }
        Ok(())
    }

    /// Fits one HMM and one GOM per class of `data` (every class needs at least one sequence of
    /// three frames or more). Deterministic.
    pub fn fit(&self, data: &Dataset) -> Result<HmmSsClassifier> {
        self.check()?;
        data.check()?;
        if data.is_empty() {
            return Err(MotionError::InvalidData("empty training set".into()));
        }
        let dim = data.dim();
        // Global RMS of the frame-to-frame step per dimension -> unit-free SS distance.
        let mut step2 = vec![0.0; dim];
        let mut m = 0.0;
        for s in &data.series {
            for t in 1..s.nrows() {
                for d in 0..dim {
                    step2[d] += (s[(t, d)] - s[(t - 1, d)]).powi(2);
                }
                m += 1.0;
            }
        }
        let scale: Vec<f64> = step2
            .iter()
            .map(|v| {
                if m > 0.0 {
                    (v / m).sqrt().max(1e-12)
                } else {
                    1.0
                }
            })
            .collect();
        let comps = self.gom.components;
        let turn =
            (self.turn && (comps == 2 || comps == 3) && dim.is_multiple_of(comps)).then(|| {
                let rms = (step2.iter().sum::<f64>() / m.max(1.0) / (dim / comps) as f64).sqrt();
                (comps, 0.3 * rms.max(1e-12))
            });
        let feats: Vec<DMatrix<f64>> = data
            .series
            .iter()
            .map(|s| features(s, self.features, turn))
            .collect();
        let fdim = feats[0].ncols();
        // Global per-dimension variance of the HMM features -> variance floor.
        let mut sum = vec![0.0; fdim];
        let mut sq = vec![0.0; fdim];
        let mut n = 0.0;
        for f in &feats {
            for t in 0..f.nrows() {
                for d in 0..fdim {
                    sum[d] += f[(t, d)];
                    sq[d] += f[(t, d)] * f[(t, d)];
                }
                n += 1.0;
            }
        }
        let floor: Vec<f64> = (0..fdim)
            .map(|d| {
                (self.rel_var_floor * (sq[d] / n - (sum[d] / n).powi(2))).max(self.hmm.var_floor)
            })
            .collect();
        let mut hmms = Vec::new();
        let mut goms = Vec::new();
        for c in 0..data.class_names.len() {
            let idx: Vec<usize> = (0..data.len()).filter(|&i| data.labels[i] == c).collect();
            if idx.is_empty() {
                return Err(MotionError::InvalidData(format!(
                    "class '{}' has no training sequence",
                    data.class_names[c]
                )));
            }
            let f: Vec<DMatrix<f64>> = idx.iter().map(|&i| feats[i].clone()).collect();
            let raw: Vec<DMatrix<f64>> = idx.iter().map(|&i| data.series[i].clone()).collect();
            hmms.push(self.hmm.fit_with_floor(&f, &floor)?);
            goms.push(self.gom.fit(&raw)?);
        }
        Ok(HmmSsClassifier {
            hmms,
            goms,
            scale,
            class_names: data.class_names.clone(),
            dim,
            threshold: self.threshold,
            features: self.features,
            posterior: self.posterior,
            turn,
            ss_distance: self.ss_distance,
        })
    }
}

impl HmmSsClassifier {
    /// Class names, in label order.
    pub fn class_names(&self) -> &[String] {
        &self.class_names
    }
    /// The per-class HMMs.
    pub fn hmms(&self) -> &[GaussianHmm] {
        &self.hmms
    }
    /// The per-class GOMs (their predictors serve forecasting).
    pub fn goms(&self) -> &[Gom] {
        &self.goms
    }

    /// Scores one sequence (rows = frames) with every class model.
    pub fn score(&self, x: &DMatrix<f64>) -> Result<Scores> {
        check_sequence(x, self.dim, "HMM^SS")?;
        let f = features(x, self.features, self.turn);
        let ll: Vec<f64> = self
            .hmms
            .iter()
            .map(|h| h.log_likelihood(&f))
            .collect::<Result<_>>()?;
        let ss = self.ss_scores(x)?;
        Ok(self.decide(ll, ss, x.nrows()))
    }

    fn decide(&self, ll: Vec<f64>, ss: Vec<f64>, frames: usize) -> Scores {
        let tau = match self.posterior {
            PosteriorScale::Joint => 1.0,
            PosteriorScale::PerFrame => frames.max(1) as f64,
        };
        let scaled: Vec<f64> = ll.iter().map(|v| v / tau).collect();
        let mut post = vec![0.0; ll.len()];
        softmax_into(&scaled, &mut post);
        let hmm_class = argmax(&post);
        let confident = post[hmm_class] >= self.threshold;
        let hybrid_class = if confident {
            hmm_class
        } else {
            let combined: Vec<f64> = post.iter().zip(&ss).map(|(p, s)| p * s).collect();
            argmax(&combined)
        };
        Scores {
            log_likelihood: ll,
            posterior: post,
            ss_score: ss,
            hmm_class,
            hybrid_class,
            confident,
        }
    }

    /// SS_λ scores of eq (11) for every class.
    fn ss_scores(&self, x: &DMatrix<f64>) -> Result<Vec<f64>> {
        Ok(match self.ss_distance {
            SsDistance::OneStep => self
                .goms
                .iter()
                .map(|g| g.distance(x, &self.scale).map(|d| 1.0 / (1.0 + d)))
                .collect::<Result<_>>()?,
            SsDistance::Simulation => self
                .goms
                .iter()
                .map(|g| self.simulation_distance(g, x).map(|d| 1.0 / (1.0 + d)))
                .collect::<Result<_>>()?,
            SsDistance::Standardized => self
                .goms
                .iter()
                .map(|g| g.standardized_distance(x).map(|d| 1.0 / (1.0 + d)))
                .collect::<Result<_>>()?,
        })
    }

    fn simulation_distance(&self, g: &Gom, x: &DMatrix<f64>) -> Result<f64> {
        let (t_n, d) = x.shape();
        if t_n < 3 {
            return Ok(0.0);
        }
        let p2: Vec<f64> = x.row(0).iter().copied().collect();
        let p1: Vec<f64> = x.row(1).iter().copied().collect();
        let sim = g.predictor().forecast(&p2, &p1, t_n - 2)?;
        let obs = DMatrix::from_fn(t_n, d, |t, k| x[(t, k)] / self.scale[k]);
        let sim = DMatrix::from_fn(
            t_n,
            d,
            |t, k| if t < 2 { x[(t, k)] } else { sim[(t - 2, k)] } / self.scale[k],
        );
        if sim.iter().any(|v| !v.is_finite()) {
            return Ok(f64::INFINITY);
        }
        let cost = DtwParams { window: 0.1 }.distance(&obs, &sim)?;
        Ok((cost / (t_n * d) as f64).sqrt())
    }

    /// Class chosen by the HMMs alone.
    pub fn predict_hmm(&self, x: &DMatrix<f64>) -> Result<usize> {
        Ok(self.score(x)?.hmm_class)
    }

    /// Class chosen by the hybrid rule.
    pub fn predict(&self, x: &DMatrix<f64>) -> Result<usize> {
        Ok(self.score(x)?.hybrid_class)
    }

    /// Starts frame-by-frame recognition (for answering before a gesture completes).
    pub fn stream(&self) -> HmmSsStream<'_> {
        let n = self.hmms.len();
        HmmSsStream {
            model: self,
            forward: self.hmms.iter().map(|h| h.online()).collect(),
            kalman: vec![Vec::new(); n],
            sq_err: vec![0.0; n],
            steps: 0,
            prev1: vec![0.0; self.dim],
            first: vec![0.0; self.dim],
            vp: vec![0.0; self.dim],
            vc: vec![0.0; self.dim],
            prev2: vec![0.0; self.dim],
            feat: vec![0.0; self.features_dim()],
            ll: vec![0.0; n],
            scaled: vec![0.0; n],
            post: vec![0.0; n],
            frames: 0,
            history: Vec::new(),
        }
    }

    fn features_dim(&self) -> usize {
        let base = match self.features {
            Features::Raw => self.dim,
            Features::WithVelocity | Features::RelativeWithVelocity => 2 * self.dim,
        };
        base + self.turn.map_or(0, |(c, _)| self.dim / c * turn_width(c))
    }
}

/// The decision after a frame of [`HmmSsStream::update`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamDecision {
    /// Class chosen by the HMMs alone.
    pub hmm_class: usize,
    /// Class chosen by the hybrid rule.
    pub hybrid_class: usize,
    /// Largest normalised HMM posterior.
    pub confidence: f64,
    /// Frames seen.
    pub frames: usize,
}

/// Online HMM^SS recognition: per frame one forward step of each class HMM; with
/// [`SsDistance::OneStep`] one Kalman step of each GOM equation, with the simulation-based
/// distances the SS scores are computed from the frames kept so far, only on frames where the
/// HMM posterior is below the threshold. After the last frame it agrees with
/// [`HmmSsClassifier::score`].
#[derive(Debug, Clone)]
pub struct HmmSsStream<'a> {
    model: &'a HmmSsClassifier,
    forward: Vec<OnlineForward>,
    kalman: Vec<Vec<EqState>>,
    sq_err: Vec<f64>,
    steps: usize,
    prev1: Vec<f64>,
    first: Vec<f64>,
    vp: Vec<f64>,
    vc: Vec<f64>,
    prev2: Vec<f64>,
    feat: Vec<f64>,
    ll: Vec<f64>,
    scaled: Vec<f64>,
    post: Vec<f64>,
    frames: usize,
    /// Frames seen (row-major), for the simulation-based SS distances.
    history: Vec<f64>,
}

/// Most frames one [`HmmSsStream`] accepts (a stream is one gesture attempt: start a new one
/// per segment).
pub const MAX_STREAM_FRAMES: usize = 100_000;

impl HmmSsStream<'_> {
    /// Adds one frame (`frame.len()` = the data dimension) and returns the current decision.
    pub fn update(&mut self, frame: &[f64]) -> Result<StreamDecision> {
        let m = self.model;
        let d = m.dim;
        if frame.len() != d {
            return Err(MotionError::InvalidData(format!(
                "frame has {} values, model expects {d}",
                frame.len()
            )));
        }
        if frame.iter().any(|v| !v.is_finite()) {
            return Err(MotionError::InvalidData(
                "frame holds a non-finite value".into(),
            ));
        }
        if self.frames >= MAX_STREAM_FRAMES {
            return Err(MotionError::Limit(format!(
                "a stream holds at most {MAX_STREAM_FRAMES} frames"
            )));
        }
        if self.frames == 0 {
            self.first.copy_from_slice(frame);
        }
        if m.ss_distance != SsDistance::OneStep {
            self.history.extend_from_slice(frame);
        }
        self.feat[..d].copy_from_slice(frame);
        if m.features == Features::RelativeWithVelocity {
            for k in 0..d {
                self.feat[k] -= self.first[k];
            }
        }
        if m.features != Features::Raw {
            for k in 0..d {
                self.feat[d + k] = if self.frames == 0 {
                    0.0
                } else {
                    frame[k] - self.prev1[k]
                };
            }
        }
        if let Some((comps, eps)) = m.turn {
            let off = if m.features == Features::Raw {
                d
            } else {
                2 * d
            };
            let tail = &mut self.feat[off..];
            if self.frames >= 2 {
                for k in 0..d {
                    self.vp[k] = self.prev1[k] - self.prev2[k];
                    self.vc[k] = frame[k] - self.prev1[k];
                }
                turn_into(tail, &self.vp, &self.vc, comps, eps);
            } else {
                tail.fill(0.0);
            }
        }
        for (c, h) in m.hmms.iter().enumerate() {
            self.ll[c] = self.forward[c].update(h, &self.feat)?;
        }
        // GOM one-step errors (frames 2..), as in `Gom::distance`.
        if self.frames == 1 {
            for (c, g) in m.goms.iter().enumerate() {
                self.kalman[c] = g
                    .equations
                    .iter()
                    .enumerate()
                    .map(|(j, eq)| eq.init_state(self.prev1[j], frame[j]))
                    .collect();
            }
        } else if self.frames >= 2 {
            let (p1, p2) = (&self.prev1, &self.prev2);
            for (c, g) in m.goms.iter().enumerate() {
                for (j, eq) in g.equations.iter().enumerate() {
                    let (e, _) = eq.step(&mut self.kalman[c][j], frame[j], |k| p1[k] - p2[k]);
                    let z = e / m.scale[j];
                    self.sq_err[c] += z * z;
                }
            }
            self.steps += 1;
        }
        self.prev2.copy_from_slice(&self.prev1);
        self.prev1.copy_from_slice(frame);
        self.frames += 1;
        let tau = match m.posterior {
            PosteriorScale::Joint => 1.0,
            PosteriorScale::PerFrame => self.frames as f64,
        };
        for (s, l) in self.scaled.iter_mut().zip(&self.ll) {
            *s = l / tau;
        }
        softmax_into(&self.scaled, &mut self.post);
        let hmm_class = argmax(&self.post);
        let confidence = self.post[hmm_class];
        let hybrid_class = if confidence >= m.threshold {
            hmm_class
        } else if m.ss_distance != SsDistance::OneStep {
            let x = DMatrix::from_row_slice(self.frames, d, &self.history);
            let ss = m.ss_scores(&x)?;
            let combined: Vec<f64> = self.post.iter().zip(&ss).map(|(p, s)| p * s).collect();
            argmax(&combined)
        } else {
            let mut best = 0;
            let mut best_v = f64::NEG_INFINITY;
            for c in 0..self.post.len() {
                let dist = if self.steps == 0 {
                    0.0
                } else {
                    (self.sq_err[c] / (self.steps * d) as f64).sqrt()
                };
                let v = self.post[c] / (1.0 + dist);
                if v > best_v {
                    best_v = v;
                    best = c;
                }
            }
            best
        };
        Ok(StreamDecision {
            hmm_class,
            hybrid_class,
            confidence,
            frames: self.frames,
        })
    }

    /// Current normalised posterior per class.
    pub fn posterior(&self) -> &[f64] {
        &self.post
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{SynthParams, generate};

    fn small() -> (Dataset, Dataset) {
        let p = SynthParams {
            persons: 3,
            reps: 2,
            ..SynthParams::default()
        };
        (
            generate(&p, 1).unwrap(),
            generate(&SynthParams { persons: 2, ..p }, 2).unwrap(),
        )
    }

    fn params() -> HmmSsParams {
        HmmSsParams {
            hmm: HmmParams {
                n_states: 4,
                n_iter: 5,
                ..HmmParams::default()
            },
            gom: GomParams {
                components: 3,
                mle_evals: 0,
                ..GomParams::default()
            },
            ..HmmSsParams::default()
        }
    }

    #[test]
    fn recognises_synthetic_teleoperation_gestures() {
        let (train, test) = small();
        let clf = params().fit(&train).unwrap();
        let mut correct = 0;
        for (x, &l) in test.series.iter().zip(&test.labels) {
            let s = clf.score(x).unwrap();
            assert!((s.posterior.iter().sum::<f64>() - 1.0).abs() < 1e-9);
            assert!(s.ss_score.iter().all(|v| *v > 0.0 && *v <= 1.0));
            correct += usize::from(s.hybrid_class == l);
        }
        assert!(
            correct as f64 >= 0.8 * test.len() as f64,
            "{correct}/{}",
            test.len()
        );
    }

    #[test]
    fn stream_agrees_with_batch_and_training_is_deterministic() {
        let (train, test) = small();
        let clf = params().fit(&train).unwrap();
        assert_eq!(clf, params().fit(&train).unwrap());
        let one_step = HmmSsParams {
            ss_distance: SsDistance::OneStep,
            threshold: 1.0,
            ..params()
        }
        .fit(&train)
        .unwrap();
        let sim = HmmSsParams {
            threshold: 1.0,
            ..params()
        }
        .fit(&train)
        .unwrap();
        for clf in [&clf, &one_step, &sim] {
            for x in test.series.iter().take(6) {
                let batch = clf.score(x).unwrap();
                let mut st = clf.stream();
                let mut last = None;
                for t in 0..x.nrows() {
                    let row: Vec<f64> = x.row(t).iter().copied().collect();
                    last = Some(st.update(&row).unwrap());
                }
                let last = last.unwrap();
                assert_eq!(last.hmm_class, batch.hmm_class);
                assert_eq!(last.hybrid_class, batch.hybrid_class);
                for (a, b) in st.posterior().iter().zip(&batch.posterior) {
                    assert!((a - b).abs() < 1e-9);
                }
            }
        }
        assert!(clf.stream().update(&[0.0]).is_err());
    }

    #[test]
    fn low_confidence_defers_to_the_state_space_score() {
        let (train, _) = small();
        let clf = params().fit(&train).unwrap();
        // Equal log densities: posterior is flat, so the SS scores decide.
        let s = clf.decide(
            vec![0.0; clf.class_names().len()],
            (0..clf.class_names().len())
                .map(|c| if c == 3 { 0.9 } else { 0.5 })
                .collect(),
            10,
        );
        assert!(!s.confident);
        assert_eq!(s.hybrid_class, 3);
        let s = clf.decide(
            (0..clf.class_names().len())
                .map(|c| if c == 1 { 0.0 } else { -100.0 })
                .collect(),
            vec![0.5; clf.class_names().len()],
            1,
        );
        assert!(s.confident);
        assert_eq!((s.hmm_class, s.hybrid_class), (1, 1));
    }
}
