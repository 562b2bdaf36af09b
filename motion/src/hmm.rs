//! Continuous Gaussian hidden Markov models with diagonal covariances, computed in log space.
//!
//! ```text
//!  log π ──► α₀ = log π + log b(x₀)
//!            αₜ(j) = logsumexp_i(αₜ₋₁(i) + log A(i,j)) + log b_j(xₜ)      forward
//!            δₜ(j) = max_i(δₜ₋₁(i) + log A(i,j)) + log b_j(xₜ)            Viterbi
//!            βₜ(i) = logsumexp_j(log A(i,j) + log b_j(xₜ₊₁) + βₜ₊₁(j))    backward
//!  Baum-Welch: γ = α+β−log L, ξ = α + log A + log b + β − log L, pooled over many sequences
//! ```
//!
//! Written here rather than taken from a crate: no maintained Rust crate offers continuous HMMs
//! with log-space Baum-Welch over many sequences and a variance floor; the maths follows
//! Rabiner (1989) and is checked against `hmmlearn` (`fixtures/make_hmm_fixture.py`).
//!
//! The M-step equals `hmmlearn`'s `GaussianHMM(covariance_type="diag")` with flat priors
//! (`startprob_prior = transmat_prior = 1`, `means_weight = 0`, `covars_prior = 0`), followed by
//! flooring each variance at the configured floor.
//!
//! Note: [`GaussianHmm::log_likelihood`] is a log *density* of the whole sequence, not a
//! probability: it is unbounded and can be positive. Confidence across several models must be
//! computed from the normalised posterior (see [`crate::hybrid`]).

use nalgebra::{DMatrix, DVector};

use crate::error::{MotionError, Result, check_sequence};

/// Largest number of hidden states accepted.
pub const MAX_STATES: usize = 64;
/// Largest number of Baum-Welch iterations accepted.
pub const MAX_ITER: usize = 10_000;

const LN_2PI: f64 = 1.837_877_066_409_345_3;

/// Allowed transitions between hidden states.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Topology {
    /// Bakis model: state `i` may stay or move to `i+1 ..= i+max_jump`; starts in state 0.
    LeftToRight {
        /// Largest forward jump (at least 1).
        max_jump: usize,
    },
    /// Every state may follow every state.
    Ergodic,
}

/// Parameters of a Gaussian HMM fit (linfa style: `params.check()` then `params.fit(..)`).
#[derive(Debug, Clone, PartialEq)]
pub struct HmmParams {
    /// Number of hidden states.
    pub n_states: usize,
    /// Allowed transitions.
    pub topology: Topology,
    /// Maximum number of Baum-Welch iterations.
    pub n_iter: usize,
    /// Stop when the total log-likelihood improves by less than this.
    pub tol: f64,
    /// Absolute floor applied to every variance after each M-step.
    pub var_floor: f64,
}

impl Default for HmmParams {
    fn default() -> Self {
        Self {
            n_states: 5,
            topology: Topology::LeftToRight { max_jump: 2 },
            n_iter: 30,
            tol: 1e-3,
            var_floor: 1e-6,
        }
    }
}

impl HmmParams {
    /// Validates the parameters.
    pub fn check(&self) -> Result<()> {
        if self.n_states == 0 || self.n_states > MAX_STATES {
            return Err(MotionError::InvalidParam(format!(
                "n_states must be in 1..={MAX_STATES}, got {}",
                self.n_states
            )));
        }
        if self.n_iter > MAX_ITER {
            return Err(MotionError::InvalidParam(format!(
                "n_iter must be at most {MAX_ITER}"
            )));
        }
        if !(self.tol.is_finite() && self.tol >= 0.0) {
            return Err(MotionError::InvalidParam(
                "tol must be finite and >= 0".into(),
            ));
        }
        if !(self.var_floor.is_finite() && self.var_floor > 0.0) {
            return Err(MotionError::InvalidParam(
                "var_floor must be finite and > 0".into(),
            ));
        }
        if let Topology::LeftToRight { max_jump } = self.topology
            && max_jump == 0
        {
            return Err(MotionError::InvalidParam(
                "left-to-right max_jump must be >= 1".into(),
            ));
        }
        Ok(())
    }

    /// Fits one model to many sequences (rows = frames, columns = dimensions) with the scalar
    /// variance floor of the parameters. Deterministic: the start is a uniform segmentation.
    pub fn fit(&self, seqs: &[DMatrix<f64>]) -> Result<GaussianHmm> {
        let dim = seqs.first().map(|s| s.ncols()).unwrap_or(0);
        self.fit_with_floor(seqs, &vec![self.var_floor; dim])
    }

    /// Like [`HmmParams::fit`] with one variance floor per dimension (each at least `var_floor`).
    pub fn fit_with_floor(&self, seqs: &[DMatrix<f64>], floor: &[f64]) -> Result<GaussianHmm> {
        self.check()?;
        let first = seqs
            .first()
            .ok_or_else(|| MotionError::InvalidData("no training sequences".into()))?;
        let dim = first.ncols();
        if dim == 0 {
            return Err(MotionError::InvalidData(
                "sequences have no dimensions".into(),
            ));
        }
        if floor.len() != dim {
            return Err(MotionError::InvalidParam(format!(
                "floor has {} entries, data has {dim} dimensions",
                floor.len()
            )));
        }
        for s in seqs {
            check_sequence(s, dim, "HMM fit")?;
        }
        let floor: Vec<f64> = floor.iter().map(|f| f.max(self.var_floor)).collect();
        let mut model = self.initial_model(seqs, dim, &floor)?;
        let mut last = f64::NEG_INFINITY;
        for _ in 0..self.n_iter {
            let (next, ll) = model.baum_welch_step(seqs, &floor)?;
            let improved = ll - last;
            model = next;
            if improved.abs() < self.tol {
                break;
            }
            last = ll;
        }
        Ok(model)
    }

    /// Uniform segmentation start: frame `t` of a length-`T` sequence belongs to state
    /// `floor(t * S / T)`; means and variances are pooled per state.
    fn initial_model(
        &self,
        seqs: &[DMatrix<f64>],
        dim: usize,
        floor: &[f64],
    ) -> Result<GaussianHmm> {
        let s_n = self.n_states;
        let mut sum = DMatrix::<f64>::zeros(s_n, dim);
        let mut sq = DMatrix::<f64>::zeros(s_n, dim);
        let mut cnt = vec![0.0f64; s_n];
        let mut total_len = 0usize;
        for x in seqs {
            let t_n = x.nrows();
            total_len += t_n;
            for t in 0..t_n {
                let s = (t * s_n / t_n).min(s_n - 1);
                cnt[s] += 1.0;
                for d in 0..dim {
                    let v = x[(t, d)];
                    sum[(s, d)] += v;
                    sq[(s, d)] += v * v;
                }
            }
        }
        // Global statistics for states no frame was assigned to (sequences shorter than S).
        let n_all: f64 = cnt.iter().sum();
        let mut means = DMatrix::<f64>::zeros(s_n, dim);
        let mut vars = DMatrix::<f64>::zeros(s_n, dim);
        for d in 0..dim {
            let gm = sum.column(d).sum() / n_all;
            let gv = (sq.column(d).sum() / n_all - gm * gm).max(floor[d]);
            for s in 0..s_n {
                if cnt[s] > 0.0 {
                    let m = sum[(s, d)] / cnt[s];
                    means[(s, d)] = m;
                    vars[(s, d)] = (sq[(s, d)] / cnt[s] - m * m).max(floor[d]);
                } else {
                    means[(s, d)] = gm;
                    vars[(s, d)] = gv;
                }
            }
        }
        let mean_len = total_len as f64 / seqs.len() as f64;
        let stay = (1.0 - s_n as f64 / mean_len.max(1.0)).clamp(0.5, 0.95);
        let mut trans = DMatrix::<f64>::zeros(s_n, s_n);
        let mut start = DVector::<f64>::zeros(s_n);
        match self.topology {
            Topology::LeftToRight { max_jump } => {
                start[0] = 1.0;
                for i in 0..s_n {
                    let reach: Vec<usize> = (i + 1..=(i + max_jump).min(s_n - 1)).collect();
                    if reach.is_empty() {
                        trans[(i, i)] = 1.0;
                    } else {
                        trans[(i, i)] = stay;
                        // Nearer jumps more likely: weights 1/k.
                        let w: Vec<f64> = (1..=reach.len()).map(|k| 1.0 / k as f64).collect();
                        let wsum: f64 = w.iter().sum();
                        for (j, wk) in reach.iter().zip(w) {
                            trans[(i, *j)] = (1.0 - stay) * wk / wsum;
                        }
                    }
                }
            }
            Topology::Ergodic => {
                start.fill(1.0 / s_n as f64);
                for i in 0..s_n {
                    for j in 0..s_n {
                        trans[(i, j)] = if s_n == 1 {
                            1.0
                        } else if i == j {
                            stay
                        } else {
                            (1.0 - stay) / (s_n - 1) as f64
                        };
                    }
                }
            }
        }
        GaussianHmm::new(&start, &trans, &means, &vars)
    }
}

/// A fitted Gaussian HMM with diagonal covariances. Probabilities are stored as logarithms.
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianHmm {
    log_start: DVector<f64>,
    /// `log_trans[(i, j)]` = log P(next = j | now = i).
    log_trans: DMatrix<f64>,
    /// Rows = states, columns = dimensions.
    means: DMatrix<f64>,
    vars: DMatrix<f64>,
    inv_vars: DMatrix<f64>,
    /// `-0.5 * sum_d ln(2 pi var)` per state.
    log_norm: DVector<f64>,
    /// Probability-space copies for the online forward pass.
    start: DVector<f64>,
    trans: DMatrix<f64>,
}

/// Result of the forward-backward pass of one sequence.
struct Posteriors {
    ll: f64,
    /// `gamma[(t, s)]` in probability space.
    gamma: DMatrix<f64>,
    /// Expected transition counts, probability space.
    xi_sum: DMatrix<f64>,
}

impl GaussianHmm {
    /// Builds a model from probabilities (start, transition rows) and per-state means and variances
    /// (rows = states). Probabilities must be non-negative and sum to 1 (within 1e-6).
    pub fn new(
        start: &DVector<f64>,
        trans: &DMatrix<f64>,
        means: &DMatrix<f64>,
        vars: &DMatrix<f64>,
    ) -> Result<Self> {
        let s_n = start.len();
        if s_n == 0 || s_n > MAX_STATES {
            return Err(MotionError::InvalidParam(format!(
                "number of states must be in 1..={MAX_STATES}"
            )));
        }
        if trans.shape() != (s_n, s_n)
            || means.nrows() != s_n
            || vars.shape() != means.shape()
            || means.ncols() == 0
        {
            return Err(MotionError::InvalidParam(
                "inconsistent HMM parameter shapes".into(),
            ));
        }
        let prob_ok = |v: &[f64]| {
            v.iter().all(|p| p.is_finite() && *p >= 0.0)
                && (v.iter().sum::<f64>() - 1.0).abs() < 1e-6
        };
        if !prob_ok(start.as_slice()) {
            return Err(MotionError::InvalidParam(
                "start probabilities must be >= 0 and sum to 1".into(),
            ));
        }
        for i in 0..s_n {
            let row: Vec<f64> = trans.row(i).iter().copied().collect();
            if !prob_ok(&row) {
                return Err(MotionError::InvalidParam(format!(
                    "transition row {i} must be >= 0 and sum to 1"
                )));
            }
        }
        if means.iter().any(|m| !m.is_finite()) || vars.iter().any(|v| !(v.is_finite() && *v > 0.0))
        {
            return Err(MotionError::InvalidParam(
                "means must be finite and variances finite and > 0".into(),
            ));
        }
        let inv_vars = vars.map(|v| 1.0 / v);
        let log_norm = DVector::from_iterator(
            s_n,
            (0..s_n).map(|s| -0.5 * vars.row(s).iter().map(|v| LN_2PI + v.ln()).sum::<f64>()),
        );
        Ok(Self {
            log_start: start.map(f64::ln),
            log_trans: trans.map(f64::ln),
            means: means.clone(),
            vars: vars.clone(),
            inv_vars,
            log_norm,
            start: start.clone(),
            trans: trans.clone(),
        })
    }

    /// Number of hidden states.
    pub fn n_states(&self) -> usize {
        self.log_start.len()
    }
    /// Number of observed dimensions.
    pub fn dim(&self) -> usize {
        self.means.ncols()
    }
    /// Start probabilities.
    pub fn start_prob(&self) -> DVector<f64> {
        self.log_start.map(f64::exp)
    }
    /// Transition probabilities (`[(i, j)]` = P(j | i)).
    pub fn trans_prob(&self) -> DMatrix<f64> {
        self.log_trans.map(f64::exp)
    }
    /// Per-state means (rows = states).
    pub fn means(&self) -> &DMatrix<f64> {
        &self.means
    }
    /// Per-state diagonal variances (rows = states).
    pub fn vars(&self) -> &DMatrix<f64> {
        &self.vars
    }

    /// Log density of one frame under state `s`. `frame` must have `dim()` entries.
    #[inline]
    fn log_emission_frame(&self, s: usize, frame: impl Iterator<Item = f64>) -> f64 {
        let mut q = 0.0;
        for (d, v) in frame.enumerate() {
            let e = v - self.means[(s, d)];
            q += e * e * self.inv_vars[(s, d)];
        }
        self.log_norm[s] - 0.5 * q
    }

    /// Log emission densities, rows = frames, columns = states.
    fn log_emissions(&self, x: &DMatrix<f64>) -> DMatrix<f64> {
        let s_n = self.n_states();
        DMatrix::from_fn(x.nrows(), s_n, |t, s| {
            self.log_emission_frame(s, x.row(t).iter().copied())
        })
    }

    fn forward_matrix(&self, b: &DMatrix<f64>) -> DMatrix<f64> {
        let (t_n, s_n) = b.shape();
        let mut alpha = DMatrix::<f64>::from_element(t_n, s_n, f64::NEG_INFINITY);
        for s in 0..s_n {
            alpha[(0, s)] = self.log_start[s] + b[(0, s)];
        }
        let mut buf = vec![0.0; s_n];
        for t in 1..t_n {
            for j in 0..s_n {
                for (i, bi) in buf.iter_mut().enumerate() {
                    *bi = alpha[(t - 1, i)] + self.log_trans[(i, j)];
                }
                alpha[(t, j)] = logsumexp(&buf) + b[(t, j)];
            }
        }
        alpha
    }

    /// Forward algorithm: log p(x | model), a log density (may be positive).
    pub fn log_likelihood(&self, x: &DMatrix<f64>) -> Result<f64> {
        check_sequence(x, self.dim(), "HMM forward")?;
        let alpha = self.forward_matrix(&self.log_emissions(x));
        let last: Vec<f64> = alpha.row(x.nrows() - 1).iter().copied().collect();
        Ok(logsumexp(&last))
    }

    /// Viterbi algorithm: the most likely state path and its joint log density.
    pub fn viterbi(&self, x: &DMatrix<f64>) -> Result<(f64, Vec<usize>)> {
        check_sequence(x, self.dim(), "HMM Viterbi")?;
        let b = self.log_emissions(x);
        let (t_n, s_n) = b.shape();
        let mut delta = DMatrix::<f64>::from_element(t_n, s_n, f64::NEG_INFINITY);
        let mut back = vec![0usize; t_n * s_n];
        for s in 0..s_n {
            delta[(0, s)] = self.log_start[s] + b[(0, s)];
        }
        for t in 1..t_n {
            for j in 0..s_n {
                let mut best = f64::NEG_INFINITY;
                let mut arg = 0;
                for i in 0..s_n {
                    let v = delta[(t - 1, i)] + self.log_trans[(i, j)];
                    if v > best {
                        best = v;
                        arg = i;
                    }
                }
                delta[(t, j)] = best + b[(t, j)];
                back[t * s_n + j] = arg;
            }
        }
        let mut state = 0;
        let mut best = f64::NEG_INFINITY;
        for s in 0..s_n {
            if delta[(t_n - 1, s)] > best {
                best = delta[(t_n - 1, s)];
                state = s;
            }
        }
        if !best.is_finite() {
            return Err(MotionError::Numerical(
                "no state path has a finite density".into(),
            ));
        }
        let mut path = vec![0usize; t_n];
        path[t_n - 1] = state;
        for t in (1..t_n).rev() {
            state = back[t * s_n + state];
            path[t - 1] = state;
        }
        Ok((best, path))
    }

    fn posteriors(&self, x: &DMatrix<f64>) -> Result<Posteriors> {
        let b = self.log_emissions(x);
        let (t_n, s_n) = b.shape();
        let alpha = self.forward_matrix(&b);
        let last: Vec<f64> = alpha.row(t_n - 1).iter().copied().collect();
        let ll = logsumexp(&last);
        if !ll.is_finite() {
            return Err(MotionError::Numerical(
                "sequence has zero likelihood under the model".into(),
            ));
        }
        let mut beta = DMatrix::<f64>::zeros(t_n, s_n);
        let mut buf = vec![0.0; s_n];
        for t in (0..t_n.saturating_sub(1)).rev() {
            for i in 0..s_n {
                for (j, bj) in buf.iter_mut().enumerate() {
                    *bj = self.log_trans[(i, j)] + b[(t + 1, j)] + beta[(t + 1, j)];
                }
                beta[(t, i)] = logsumexp(&buf);
            }
        }
        let gamma = DMatrix::from_fn(t_n, s_n, |t, s| (alpha[(t, s)] + beta[(t, s)] - ll).exp());
        let mut xi_sum = DMatrix::<f64>::zeros(s_n, s_n);
        for t in 0..t_n.saturating_sub(1) {
            for i in 0..s_n {
                if alpha[(t, i)] == f64::NEG_INFINITY {
                    continue;
                }
                for j in 0..s_n {
                    let v =
                        alpha[(t, i)] + self.log_trans[(i, j)] + b[(t + 1, j)] + beta[(t + 1, j)]
                            - ll;
                    xi_sum[(i, j)] += v.exp();
                }
            }
        }
        Ok(Posteriors { ll, gamma, xi_sum })
    }

    /// One Baum-Welch (EM) iteration over many sequences. Returns the re-estimated model and the
    /// total log-likelihood of the sequences under `self` (before the update). Variances are
    /// floored at `floor` (one entry per dimension); states with no expected occupancy keep their
    /// emission parameters.
    pub fn baum_welch_step(
        &self,
        seqs: &[DMatrix<f64>],
        floor: &[f64],
    ) -> Result<(GaussianHmm, f64)> {
        let dim = self.dim();
        let s_n = self.n_states();
        if seqs.is_empty() {
            return Err(MotionError::InvalidData(
                "no sequences for Baum-Welch".into(),
            ));
        }
        if floor.len() != dim {
            return Err(MotionError::InvalidParam(
                "variance floor length differs from the model dimension".into(),
            ));
        }
        let mut start = DVector::<f64>::zeros(s_n);
        let mut trans = DMatrix::<f64>::zeros(s_n, s_n);
        let mut occ = vec![0.0f64; s_n];
        let mut sum = DMatrix::<f64>::zeros(s_n, dim);
        let mut sq = DMatrix::<f64>::zeros(s_n, dim);
        let mut total = 0.0;
        for x in seqs {
            check_sequence(x, dim, "Baum-Welch")?;
            let p = self.posteriors(x)?;
            total += p.ll;
            for s in 0..s_n {
                start[s] += p.gamma[(0, s)];
            }
            trans += &p.xi_sum;
            for t in 0..x.nrows() {
                for s in 0..s_n {
                    let g = p.gamma[(t, s)];
                    occ[s] += g;
                    for d in 0..dim {
                        let v = x[(t, d)];
                        sum[(s, d)] += g * v;
                        sq[(s, d)] += g * v * v;
                    }
                }
            }
        }
        let ssum = start.sum();
        start /= ssum;
        for i in 0..s_n {
            let rsum: f64 = trans.row(i).sum();
            if rsum > 0.0 {
                for j in 0..s_n {
                    trans[(i, j)] /= rsum;
                }
            } else {
                // Never left: keep the old row.
                for j in 0..s_n {
                    trans[(i, j)] = self.log_trans[(i, j)].exp();
                }
            }
        }
        let mut means = self.means.clone();
        let mut vars = self.vars.clone();
        for s in 0..s_n {
            if occ[s] > 1e-10 {
                for d in 0..dim {
                    let m = sum[(s, d)] / occ[s];
                    means[(s, d)] = m;
                    vars[(s, d)] = (sq[(s, d)] / occ[s] - m * m).max(floor[d]);
                }
            }
        }
        Ok((GaussianHmm::new(&start, &trans, &means, &vars)?, total))
    }

    /// Starts an online forward pass (one frame at a time).
    pub fn online(&self) -> OnlineForward {
        let n = self.n_states();
        OnlineForward {
            alpha: vec![0.0; n],
            buf: vec![0.0; n],
            emit: vec![0.0; n],
            log_scale: 0.0,
            frames: 0,
        }
    }
}

/// State of an online forward pass; see [`GaussianHmm::online`].
///
/// Per frame it keeps the forward variables normalised to sum 1 plus the log of the running
/// scale (Rabiner's scaling), with each frame's emission densities shifted by their maximum
/// log value before exponentiation: the same quantity as the log-space forward pass, with one
/// `exp` per state instead of one per transition.
#[derive(Debug, Clone, PartialEq)]
pub struct OnlineForward {
    alpha: Vec<f64>,
    buf: Vec<f64>,
    emit: Vec<f64>,
    log_scale: f64,
    frames: usize,
}

impl OnlineForward {
    /// Adds one frame (`frame.len()` must equal the model dimension) and returns
    /// log p(x₀..xₜ | model).
    pub fn update(&mut self, model: &GaussianHmm, frame: &[f64]) -> Result<f64> {
        let s_n = model.n_states();
        if frame.len() != model.dim() || self.alpha.len() != s_n {
            return Err(MotionError::InvalidData(
                "frame or state size differs from the model".into(),
            ));
        }
        if frame.iter().any(|v| !v.is_finite()) {
            return Err(MotionError::InvalidData(
                "frame holds a non-finite value".into(),
            ));
        }
        if self.log_scale == f64::NEG_INFINITY {
            self.frames += 1;
            return Ok(f64::NEG_INFINITY);
        }
        let mut emax = f64::NEG_INFINITY;
        for s in 0..s_n {
            let e = model.log_emission_frame(s, frame.iter().copied());
            self.emit[s] = e;
            emax = emax.max(e);
        }
        for e in self.emit.iter_mut() {
            *e = (*e - emax).exp();
        }
        if self.frames == 0 {
            for s in 0..s_n {
                self.buf[s] = model.start[s] * self.emit[s];
            }
        } else {
            for j in 0..s_n {
                let mut acc = 0.0;
                for i in 0..s_n {
                    acc += self.alpha[i] * model.trans[(i, j)];
                }
                self.buf[j] = acc * self.emit[j];
            }
        }
        let c: f64 = self.buf.iter().sum();
        self.frames += 1;
        if !(c > 0.0 && c.is_finite()) {
            self.log_scale = f64::NEG_INFINITY;
            return Ok(f64::NEG_INFINITY);
        }
        for (a, b) in self.alpha.iter_mut().zip(&self.buf) {
            *a = b / c;
        }
        self.log_scale += c.ln() + emax;
        Ok(self.log_scale)
    }

    /// Frames seen so far.
    pub fn frames(&self) -> usize {
        self.frames
    }
}

/// `ln(sum(exp(v)))`, stable; `-inf` for an empty slice or all `-inf`.
pub(crate) fn logsumexp(v: &[f64]) -> f64 {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return f64::NEG_INFINITY;
    }
    m + v.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn toy() -> GaussianHmm {
        let start = DVector::from_vec(vec![0.6, 0.4]);
        let trans = DMatrix::from_row_slice(2, 2, &[0.7, 0.3, 0.2, 0.8]);
        let means = DMatrix::from_row_slice(2, 1, &[0.0, 3.0]);
        let vars = DMatrix::from_row_slice(2, 1, &[1.0, 0.5]);
        GaussianHmm::new(&start, &trans, &means, &vars).unwrap()
    }

    #[test]
    fn forward_matches_brute_force_enumeration() {
        let m = toy();
        let x = DMatrix::from_row_slice(3, 1, &[0.1, 2.5, 3.2]);
        let p = m.start_prob();
        let a = m.trans_prob();
        let dens = |s: usize, v: f64| {
            let var = m.vars()[(s, 0)];
            (-(v - m.means()[(s, 0)]).powi(2) / (2.0 * var)).exp()
                / (2.0 * core::f64::consts::PI * var).sqrt()
        };
        let mut total = 0.0;
        for s0 in 0..2 {
            for s1 in 0..2 {
                for s2 in 0..2 {
                    total += p[s0]
                        * dens(s0, 0.1)
                        * a[(s0, s1)]
                        * dens(s1, 2.5)
                        * a[(s1, s2)]
                        * dens(s2, 3.2);
                }
            }
        }
        assert!((m.log_likelihood(&x).unwrap() - total.ln()).abs() < 1e-12);
        let (_, path) = m.viterbi(&x).unwrap();
        assert_eq!(path, vec![0, 1, 1]);
    }

    #[test]
    fn online_forward_equals_batch() {
        let m = toy();
        let x = DMatrix::from_row_slice(4, 1, &[0.1, 2.5, 3.2, -0.4]);
        let mut on = m.online();
        let mut last = 0.0;
        for t in 0..4 {
            last = on.update(&m, &[x[(t, 0)]]).unwrap();
        }
        assert!((last - m.log_likelihood(&x).unwrap()).abs() < 1e-10);
    }

    #[test]
    fn baum_welch_increases_likelihood_and_is_deterministic() {
        let seqs: Vec<DMatrix<f64>> = (0..5)
            .map(|k| {
                DMatrix::from_fn(20, 2, |t, d| {
                    if t < 10 {
                        d as f64 + 0.1 * ((t * 7 + k) % 5) as f64
                    } else {
                        4.0 - d as f64 + 0.1 * ((t * 3 + k) % 4) as f64
                    }
                })
            })
            .collect();
        let params = HmmParams {
            n_states: 2,
            n_iter: 1,
            ..HmmParams::default()
        };
        let m0 = params.fit(&seqs).unwrap();
        let (m1, ll0) = m0.baum_welch_step(&seqs, &[1e-6, 1e-6]).unwrap();
        let (_, ll1) = m1.baum_welch_step(&seqs, &[1e-6, 1e-6]).unwrap();
        assert!(ll1 >= ll0 - 1e-9, "{ll1} < {ll0}");
        let a = HmmParams::default().fit(&seqs).unwrap();
        let b = HmmParams::default().fit(&seqs).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn bad_input_is_an_error() {
        let m = toy();
        assert!(m.log_likelihood(&DMatrix::zeros(0, 1)).is_err());
        assert!(m.log_likelihood(&DMatrix::zeros(3, 2)).is_err());
        assert!(
            m.log_likelihood(&DMatrix::from_element(3, 1, f64::NAN))
                .is_err()
        );
        assert!(
            HmmParams {
                n_states: 0,
                ..HmmParams::default()
            }
            .check()
            .is_err()
        );
        assert!(HmmParams::default().fit(&[]).is_err());
    }

    #[test]
    fn variance_floor_holds_on_constant_data() {
        let seqs = vec![DMatrix::<f64>::zeros(10, 1); 3];
        let m = HmmParams {
            n_states: 2,
            var_floor: 1e-3,
            ..HmmParams::default()
        }
        .fit(&seqs)
        .unwrap();
        assert!(m.vars().iter().all(|v| *v >= 1e-3));
        // A log density, not a probability: it is positive here.
        assert!(m.log_likelihood(&seqs[0]).unwrap() > 0.0);
    }
}
