//! The Gesture Operational Model (GOM): one AR(2) state-space equation per dimension of each
//! joint, with cross-joint terms, fitted by least squares and refined by maximum likelihood
//! through the Kalman filter.
//!
//! ```text
//!  per dimension j (joint p, component a) — eq (2), (5)-(7):
//!    xⱼ(t) = α₁ xⱼ(t-1) − α₂ xⱼ(t-2)                       transitioning (endogenous)
//!          + Σ_{b≠a} βⱼ,(p,b) Δx(p,b)(t-1)                  intra-joint association
//!          + Σ_{q≠p} βⱼ,(q,a) Δx(q,a)(t-1)                  inter-joint synergy / mediation
//!          + cⱼ + wⱼ(t),                 Δx(t-1) = x(t-1) − x(t-2)
//!    with α₁ = 1 + bⱼ, α₂ = bⱼ  (so xⱼ(t) − xⱼ(t-1) = bⱼ Δxⱼ(t-1) + …)
//!  state  sⱼ(t) = [xⱼ(t), xⱼ(t-1)]ᵀ,  observation yⱼ(t) = xⱼ(t) + eⱼ(t)
//!  least squares on Δy  ──►  start θ = (b, β, c, ln q, ln r)
//!  Kalman innovations log-likelihood, eq (10) ──► Nelder-Mead ──► θ̂ (MLE)
//! ```
//!
//! Choices and why:
//! * The paper writes the cross terms on levels (eq 7). Here they act on the previous step
//!   (Δx) and α₁ − α₂ = 1, the "transitioning" reading of eq (6). The model is then invariant
//!   to where the gesture is performed (people stand anywhere in the headset frame) and a
//!   rotation (a circle) is representable by cross terms between the components of one joint.
//! * Each equation is estimated on its own, treating the other dimensions' observed steps as
//!   exogenous inputs (the per-equation estimation the paper describes); simulation and
//!   forecasting run all equations jointly (see [`Ar2Predictor`]).
//! * The Nelder-Mead search is a few dozen lines written here instead of pulling an optimisation
//!   crate into a pure, wasm-built crate; it is started at the least-squares solution and keeps
//!   the best vertex, so the maximum-likelihood fit never has a lower likelihood than the start.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::error::{MotionError, Result, check_sequence};

/// Largest number of dimensions a GOM accepts.
pub const MAX_DIMS: usize = 256;
const LN_2PI: f64 = 1.837_877_066_409_345_3;

/// Which cross-joint terms each equation carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CrossTerms {
    /// Only the dimension's own past (a pure AR(2) per dimension).
    None,
    /// Plus the other components of the same joint (intra-joint association).
    IntraJoint,
    /// Plus the same component of every other joint (inter-joint synergy and mediation).
    IntraAndInterJoint,
}

/// Parameters of a GOM fit.
#[derive(Debug, Clone, PartialEq)]
pub struct GomParams {
    /// Components per joint (2 for image points, 3 for 3-D positions, 1 for unstructured
    /// channels). The data dimension must be a multiple of it.
    pub components: usize,
    /// Cross-joint terms.
    pub cross: CrossTerms,
    /// Whether each equation has a constant term `c` (a constant acceleration of the step).
    pub drift: bool,
    /// Ridge added to the least-squares normal equations, relative to their trace.
    pub ridge: f64,
    /// Nelder-Mead evaluations per equation for the maximum-likelihood refinement (0 = least
    /// squares only).
    pub mle_evals: usize,
    /// At most this many sequences (the first ones) enter the likelihood of the refinement.
    pub mle_max_sequences: usize,
}

impl Default for GomParams {
    fn default() -> Self {
        Self {
            components: 1,
            cross: CrossTerms::IntraAndInterJoint,
            drift: true,
            ridge: 1e-9,
            mle_evals: 300,
            mle_max_sequences: 64,
        }
    }
}

/// Fitted coefficients of one equation (one dimension).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Equation {
    /// Regressor dimensions; the first is the equation's own dimension.
    pub regressors: Vec<usize>,
    /// Coefficients on the previous steps Δx of `regressors` (the first is `b`, giving the
    /// paper's α₁ = 1 + b and α₂ = b).
    pub coef: Vec<f64>,
    /// Constant term.
    pub drift: f64,
    /// Process (state) noise variance.
    pub q: f64,
    /// Measurement noise variance.
    pub r: f64,
}

impl Equation {
    /// The paper's α₁ (coefficient of x(t-1)).
    pub fn alpha1(&self) -> f64 {
        1.0 + self.coef[0]
    }
    /// The paper's α₂ (x(t-2) enters with −α₂).
    pub fn alpha2(&self) -> f64 {
        self.coef[0]
    }
}

/// A fitted Gesture Operational Model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Gom {
    /// One equation per dimension.
    pub equations: Vec<Equation>,
    /// Total Kalman log-likelihood (eq 10) of the refinement sequences at the least-squares start.
    pub ls_log_likelihood: f64,
    /// The same after the maximum-likelihood refinement (equal when `mle_evals` is 0).
    pub mle_log_likelihood: f64,
}

impl GomParams {
    /// Validates the parameters.
    pub fn check(&self) -> Result<()> {
        if self.components == 0 {
            return Err(MotionError::InvalidParam("components must be >= 1".into()));
        }
        if !(self.ridge.is_finite() && self.ridge >= 0.0) {
            return Err(MotionError::InvalidParam(
                "ridge must be finite and >= 0".into(),
            ));
        }
        if self.mle_evals > 100_000 {
            return Err(MotionError::InvalidParam(
                "mle_evals must be at most 100000".into(),
            ));
        }
        Ok(())
    }

    /// Regressor dimensions of equation `j` (own dimension first).
    fn regressors(&self, j: usize, dim: usize) -> Vec<usize> {
        let c = self.components;
        let (p, a) = (j / c, j % c);
        let mut r = vec![j];
        if matches!(
            self.cross,
            CrossTerms::IntraJoint | CrossTerms::IntraAndInterJoint
        ) {
            r.extend((0..c).filter(|b| *b != a).map(|b| p * c + b));
        }
        if self.cross == CrossTerms::IntraAndInterJoint {
            r.extend((0..dim / c).filter(|q| *q != p).map(|q| q * c + a));
        }
        r
    }

    /// Fits the model to sequences (rows = frames, columns = dimensions), each with at least
    /// three frames. Deterministic.
    pub fn fit(&self, seqs: &[DMatrix<f64>]) -> Result<Gom> {
        self.check()?;
        let dim = seqs
            .first()
            .map(|s| s.ncols())
            .ok_or_else(|| MotionError::InvalidData("no training sequences".into()))?;
        if dim == 0 || dim > MAX_DIMS || dim % self.components != 0 {
            return Err(MotionError::InvalidData(format!(
                "dimension {dim} must be in 1..={MAX_DIMS} and a multiple of components = {}",
                self.components
            )));
        }
        for s in seqs {
            check_sequence(s, dim, "GOM fit")?;
        }
        let usable: Vec<&DMatrix<f64>> = seqs.iter().filter(|s| s.nrows() >= 3).collect();
        if usable.is_empty() {
            return Err(MotionError::InvalidData(
                "GOM needs sequences of at least 3 frames".into(),
            ));
        }
        let refine: Vec<&DMatrix<f64>> = usable
            .iter()
            .take(self.mle_max_sequences.max(1))
            .copied()
            .collect();
        let mut equations = Vec::with_capacity(dim);
        let (mut ls_total, mut mle_total) = (0.0, 0.0);
        for j in 0..dim {
            let regs = self.regressors(j, dim);
            let eq = self.least_squares(&usable, j, &regs)?;
            let ll0 = kalman_equation_ll(&eq, j, &refine);
            ls_total += ll0;
            let eq = if self.mle_evals > 0 {
                self.refine(eq, j, &refine, ll0)
            } else {
                eq
            };
            mle_total += kalman_equation_ll(&eq, j, &refine);
            equations.push(eq);
        }
        Ok(Gom {
            equations,
            ls_log_likelihood: ls_total,
            mle_log_likelihood: mle_total,
        })
    }

    fn least_squares(&self, seqs: &[&DMatrix<f64>], j: usize, regs: &[usize]) -> Result<Equation> {
        let k = regs.len() + usize::from(self.drift);
        let mut xtx = DMatrix::<f64>::zeros(k, k);
        let mut xty = DVector::<f64>::zeros(k);
        let mut row = vec![0.0; k];
        let mut n = 0usize;
        for s in seqs {
            for t in 2..s.nrows() {
                for (i, &d) in regs.iter().enumerate() {
                    row[i] = s[(t - 1, d)] - s[(t - 2, d)];
                }
                if self.drift {
                    row[k - 1] = 1.0;
                }
                let y = s[(t, j)] - s[(t - 1, j)];
                for a in 0..k {
                    xty[a] += row[a] * y;
                    for b in 0..k {
                        xtx[(a, b)] += row[a] * row[b];
                    }
                }
                n += 1;
            }
        }
        let lam = self.ridge * (xtx.trace() / k as f64).max(1e-12);
        for a in 0..k {
            xtx[(a, a)] += lam;
        }
        let beta = match xtx.clone().cholesky() {
            Some(ch) => ch.solve(&xty),
            None => xtx
                .svd(true, true)
                .solve(&xty, 1e-12)
                .map_err(|e| MotionError::Numerical(format!("least squares failed: {e}")))?,
        };
        // Residual variance from the residuals themselves.
        let mut rss = 0.0;
        for s in seqs {
            for t in 2..s.nrows() {
                let mut pred = if self.drift { beta[k - 1] } else { 0.0 };
                for (i, &d) in regs.iter().enumerate() {
                    pred += beta[i] * (s[(t - 1, d)] - s[(t - 2, d)]);
                }
                let e = s[(t, j)] - s[(t - 1, j)] - pred;
                rss += e * e;
            }
        }
        let q = (rss / n.max(1) as f64).max(1e-14);
        Ok(Equation {
            regressors: regs.to_vec(),
            coef: beta.iter().take(regs.len()).copied().collect(),
            drift: if self.drift { beta[k - 1] } else { 0.0 },
            q,
            r: 0.1 * q,
        })
    }

    fn refine(&self, start: Equation, j: usize, seqs: &[&DMatrix<f64>], ll0: f64) -> Equation {
        let nc = start.coef.len();
        let pack = |e: &Equation| {
            let mut v = e.coef.clone();
            if self.drift {
                v.push(e.drift);
            }
            v.push(e.q.ln());
            v.push(e.r.ln());
            v
        };
        let unpack = |v: &[f64]| Equation {
            regressors: start.regressors.clone(),
            coef: v[..nc].to_vec(),
            drift: if self.drift { v[nc] } else { 0.0 },
            q: v[v.len() - 2].exp(),
            r: v[v.len() - 1].exp(),
        };
        let x0 = pack(&start);
        let drift_step = 0.1 * start.drift.abs() + 0.1 * start.q.sqrt();
        let steps: Vec<f64> = (0..x0.len())
            .map(|i| {
                if i < nc {
                    0.05
                } else if self.drift && i == nc {
                    drift_step
                } else {
                    0.7
                }
            })
            .collect();
        let f = |v: &[f64]| {
            let ll = kalman_equation_ll(&unpack(v), j, seqs);
            if ll.is_finite() { -ll } else { f64::INFINITY }
        };
        let (best, fbest) = nelder_mead(&f, &x0, &steps, self.mle_evals);
        if -fbest >= ll0 { unpack(&best) } else { start }
    }
}

/// Kalman innovations log-likelihood (eq 10) of one equation over sequences; the other
/// dimensions' observed steps enter as exogenous inputs. The first two frames initialise the
/// state `[x(1), x(0)]`.
fn kalman_equation_ll(eq: &Equation, j: usize, seqs: &[&DMatrix<f64>]) -> f64 {
    let mut ll = 0.0;
    for s in seqs {
        kalman_equation_pass(eq, j, s, |e, f| ll += -0.5 * (LN_2PI + f.ln() + e * e / f));
    }
    ll
}

/// Filter state of one equation: mean of `[x(t), x(t-1)]` and its covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct EqState {
    m1: f64,
    m2: f64,
    p11: f64,
    p12: f64,
    p22: f64,
}

impl Equation {
    /// State after the first two observations `y0`, `y1` of this equation's dimension.
    pub(crate) fn init_state(&self, y0: f64, y1: f64) -> EqState {
        let r = self.r.max(1e-300);
        EqState {
            m1: y1,
            m2: y0,
            p11: r,
            p12: 0.0,
            p22: r,
        }
    }

    /// One Kalman step: `y` is the new observation of this dimension, `step(d)` the observed
    /// previous step y_d(t-1) − y_d(t-2) of dimension `d`. Returns (innovation, its variance).
    #[inline]
    pub(crate) fn step(&self, st: &mut EqState, y: f64, step: impl Fn(usize) -> f64) -> (f64, f64) {
        let b = self.coef[0];
        let (q, r) = (self.q, self.r.max(1e-300));
        let mut u = self.drift;
        for (i, &d) in self.regressors.iter().enumerate().skip(1) {
            u += self.coef[i] * step(d);
        }
        // F = [[1+b, -b], [1, 0]].
        let f11 = 1.0 + b;
        let pm1 = f11 * st.m1 - b * st.m2 + u;
        let pm2 = st.m1;
        let a11 = f11 * st.p11 - b * st.p12;
        let a12 = f11 * st.p12 - b * st.p22;
        let n11 = a11 * f11 - a12 * b + q;
        let n12 = a11;
        let n22 = st.p11;
        let fvar = n11 + r;
        let e = y - pm1;
        let k1 = n11 / fvar;
        let k2 = n12 / fvar;
        st.m1 = pm1 + k1 * e;
        st.m2 = pm2 + k2 * e;
        st.p11 = n11 - k1 * n11;
        st.p12 = n12 - k1 * n12;
        st.p22 = n22 - k2 * n12;
        (e, fvar)
    }
}

/// Runs the scalar-observation Kalman filter of equation `eq` (dimension `j`) over `s`,
/// calling `on_innovation(innovation, innovation_variance)` for frames 2.. .
fn kalman_equation_pass(
    eq: &Equation,
    j: usize,
    s: &DMatrix<f64>,
    mut on_innovation: impl FnMut(f64, f64),
) {
    if s.nrows() < 3 {
        return;
    }
    let mut st = eq.init_state(s[(0, j)], s[(1, j)]);
    for t in 2..s.nrows() {
        let (e, f) = eq.step(&mut st, s[(t, j)], |d| s[(t - 1, d)] - s[(t - 2, d)]);
        on_innovation(e, f);
    }
}

impl Gom {
    /// Number of dimensions.
    pub fn dim(&self) -> usize {
        self.equations.len()
    }

    /// The joint AR(2) predictor of all equations.
    pub fn predictor(&self) -> Ar2Predictor {
        let d = self.dim();
        let mut a1 = vec![0.0; d * d];
        let mut a2 = vec![0.0; d * d];
        let mut c = vec![0.0; d];
        for (j, eq) in self.equations.iter().enumerate() {
            a1[j * d + j] += 1.0;
            for (&k, &coef) in eq.regressors.iter().zip(&eq.coef) {
                a1[j * d + k] += coef;
                a2[j * d + k] -= coef;
            }
            c[j] = eq.drift;
        }
        Ar2Predictor { dim: d, a1, a2, c }
    }

    /// Kalman log-likelihood (eq 10) of one sequence, summed over the equations.
    pub fn log_likelihood(&self, x: &DMatrix<f64>) -> Result<f64> {
        check_sequence(x, self.dim(), "GOM likelihood")?;
        Ok(self
            .equations
            .iter()
            .enumerate()
            .map(|(j, eq)| kalman_equation_ll(eq, j, &[x]))
            .sum())
    }

    /// The model's one-step simulated values õₜ^{t-1} (Kalman predictions from the real
    /// observations before t) for frames 2.., as rows.
    pub fn one_step_predictions(&self, x: &DMatrix<f64>) -> Result<DMatrix<f64>> {
        check_sequence(x, self.dim(), "GOM prediction")?;
        let n = x.nrows().saturating_sub(2);
        let mut out = DMatrix::<f64>::zeros(n, self.dim());
        for (j, eq) in self.equations.iter().enumerate() {
            let mut t = 0;
            kalman_equation_pass(eq, j, x, |e, _| {
                out[(t, j)] = x[(t + 2, j)] - e;
                t += 1;
            });
        }
        Ok(out)
    }

    /// Distance `d` of eq (11): root mean square of (observation − one-step simulation) / scaleⱼ
    /// over frames 2.. and all dimensions. `scale` makes the distance unit-free (one entry per
    /// dimension, > 0). Sequences shorter than three frames have distance 0.
    pub fn distance(&self, x: &DMatrix<f64>, scale: &[f64]) -> Result<f64> {
        if scale.len() != self.dim() || scale.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(MotionError::InvalidParam(
                "scale must have one positive entry per dimension".into(),
            ));
        }
        let p = self.one_step_predictions(x)?;
        if p.nrows() == 0 {
            return Ok(0.0);
        }
        let mut acc = 0.0;
        for t in 0..p.nrows() {
            for j in 0..self.dim() {
                let e = (x[(t + 2, j)] - p[(t, j)]) / scale[j];
                acc += e * e;
            }
        }
        Ok((acc / (p.nrows() * self.dim()) as f64).sqrt())
    }
}

impl Gom {
    /// Root mean square of the Kalman innovations standardised by their own predicted standard
    /// deviation (√(mean e²/F)) over frames 2.. and all dimensions: about 1 when the sequence
    /// moves as this model expects, larger when not. 0 for sequences under three frames.
    pub fn standardized_distance(&self, x: &DMatrix<f64>) -> Result<f64> {
        check_sequence(x, self.dim(), "GOM distance")?;
        let mut acc = 0.0;
        let mut n = 0usize;
        for (j, eq) in self.equations.iter().enumerate() {
            kalman_equation_pass(eq, j, x, |e, f| {
                acc += e * e / f;
                n += 1;
            });
        }
        Ok(if n == 0 { 0.0 } else { (acc / n as f64).sqrt() })
    }
}

/// A plain AR(2) predictor over `dim` values: `next = A1·prev1 + A2·prev2 + c`.
///
/// `a1` and `a2` are row-major `dim × dim`. A GOM-fitted predictor has `A1 + A2 = I`, so it is
/// invariant to where the motion happens. It holds only numbers, so another crate (the protocol's
/// gap fitting) can carry the same coefficients without depending on this one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ar2Predictor {
    /// Number of values per frame.
    pub dim: usize,
    /// Coefficients on the previous frame (row-major, `dim × dim`).
    pub a1: Vec<f64>,
    /// Coefficients on the frame before it (row-major, `dim × dim`).
    pub a2: Vec<f64>,
    /// Constant term.
    pub c: Vec<f64>,
}

impl Ar2Predictor {
    /// The constant-velocity predictor `next = 2·prev1 − prev2`.
    pub fn constant_velocity(dim: usize) -> Self {
        let mut a1 = vec![0.0; dim * dim];
        let mut a2 = vec![0.0; dim * dim];
        for j in 0..dim {
            a1[j * dim + j] = 2.0;
            a2[j * dim + j] = -1.0;
        }
        Self {
            dim,
            a1,
            a2,
            c: vec![0.0; dim],
        }
    }

    /// Checks the shapes and that every coefficient is finite.
    pub fn check(&self) -> Result<()> {
        // (the square only once the dimension is in range: a `dim` of 2^32, read from a file,
        // overflowed it, a panic in debug builds)
        if self.dim == 0 || self.dim > MAX_DIMS {
            return Err(MotionError::InvalidParam(
                "AR(2) predictor shapes are inconsistent".into(),
            ));
        }
        let d2 = self.dim * self.dim;
        if self.a1.len() != d2 || self.a2.len() != d2 || self.c.len() != self.dim {
            return Err(MotionError::InvalidParam(
                "AR(2) predictor shapes are inconsistent".into(),
            ));
        }
        if self
            .a1
            .iter()
            .chain(&self.a2)
            .chain(&self.c)
            .any(|v| !v.is_finite())
        {
            return Err(MotionError::InvalidParam(
                "AR(2) coefficients must be finite".into(),
            ));
        }
        Ok(())
    }

    /// Writes the next frame predicted from the two previous ones into `out`.
    pub fn predict_next_into(&self, prev2: &[f64], prev1: &[f64], out: &mut [f64]) -> Result<()> {
        let d = self.dim;
        if prev2.len() != d
            || prev1.len() != d
            || out.len() != d
            || self.a1.len() != d * d
            || self.a2.len() != d * d
            || self.c.len() != d
        {
            return Err(MotionError::InvalidData(format!(
                "AR(2) predictor expects frames of {d} values"
            )));
        }
        for (j, o) in out.iter_mut().enumerate() {
            let mut v = self.c[j];
            for k in 0..d {
                v += self.a1[j * d + k] * prev1[k] + self.a2[j * d + k] * prev2[k];
            }
            *o = v;
        }
        Ok(())
    }

    /// The next frame predicted from the two previous ones.
    pub fn predict_next(&self, prev2: &[f64], prev1: &[f64]) -> Result<Vec<f64>> {
        let mut out = vec![0.0; self.dim];
        self.predict_next_into(prev2, prev1, &mut out)?;
        Ok(out)
    }

    /// Simulates `steps` frames after the two observations `prev2`, `prev1` (rows = frames).
    pub fn forecast(&self, prev2: &[f64], prev1: &[f64], steps: usize) -> Result<DMatrix<f64>> {
        if steps > 1_000_000 {
            return Err(MotionError::Limit(
                "forecast horizon above 1e6 frames".into(),
            ));
        }
        let d = self.dim;
        let mut out = DMatrix::<f64>::zeros(steps, d);
        let (mut a, mut b) = (prev2.to_vec(), prev1.to_vec());
        let mut next = vec![0.0; d];
        for t in 0..steps {
            self.predict_next_into(&a, &b, &mut next)?;
            for k in 0..d {
                out[(t, k)] = next[k];
            }
            core::mem::swap(&mut a, &mut b);
            b.copy_from_slice(&next);
        }
        Ok(out)
    }
}

/// Minimises `f` from `x0` with the Nelder-Mead simplex (standard coefficients 1, 2, 0.5, 0.5),
/// using at most `max_evals` evaluations. Returns the best point and its value.
fn nelder_mead(
    f: &impl Fn(&[f64]) -> f64,
    x0: &[f64],
    steps: &[f64],
    max_evals: usize,
) -> (Vec<f64>, f64) {
    let n = x0.len();
    let mut pts: Vec<Vec<f64>> = vec![x0.to_vec()];
    for i in 0..n {
        let mut p = x0.to_vec();
        p[i] += steps[i];
        pts.push(p);
    }
    let mut vals: Vec<f64> = pts.iter().map(|p| f(p)).collect();
    let mut evals = n + 1;
    while evals + 2 <= max_evals {
        let mut idx: Vec<usize> = (0..=n).collect();
        idx.sort_by(|a, b| vals[*a].total_cmp(&vals[*b]));
        pts = idx.iter().map(|i| pts[*i].clone()).collect();
        vals = idx.iter().map(|i| vals[*i]).collect();
        if (vals[n] - vals[0]).abs() <= 1e-10 * (1.0 + vals[0].abs()) {
            break;
        }
        let centroid: Vec<f64> = (0..n)
            .map(|k| pts[..n].iter().map(|p| p[k]).sum::<f64>() / n as f64)
            .collect();
        let along = |t: f64| -> Vec<f64> {
            (0..n)
                .map(|k| centroid[k] + t * (pts[n][k] - centroid[k]))
                .collect()
        };
        let xr = along(-1.0);
        let fr = f(&xr);
        evals += 1;
        if fr < vals[0] {
            let xe = along(-2.0);
            let fe = f(&xe);
            evals += 1;
            if fe < fr {
                pts[n] = xe;
                vals[n] = fe;
            } else {
                pts[n] = xr;
                vals[n] = fr;
            }
        } else if fr < vals[n - 1] {
            pts[n] = xr;
            vals[n] = fr;
        } else {
            let xc = if fr < vals[n] {
                along(-0.5)
            } else {
                along(0.5)
            };
            let fc = f(&xc);
            evals += 1;
            if fc < vals[n].min(fr) {
                pts[n] = xc;
                vals[n] = fc;
            } else {
                for i in 1..=n {
                    for k in 0..n {
                        pts[i][k] = pts[0][k] + 0.5 * (pts[i][k] - pts[0][k]);
                    }
                    vals[i] = f(&pts[i]);
                }
                evals += n;
            }
        }
    }
    let best = (0..=n)
        .min_by(|a, b| vals[*a].total_cmp(&vals[*b]))
        .unwrap_or(0);
    (pts[best].clone(), vals[best])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_predictor_of_a_huge_dimension_is_refused() {
        let json = format!(r#"{{"dim":{},"a1":[],"a2":[],"c":[]}}"#, 1u64 << 32);
        let p: Ar2Predictor = serde_json::from_str(&json).unwrap();
        assert!(matches!(p.check(), Err(MotionError::InvalidParam(_))));
    }
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn gauss(rng: &mut ChaCha8Rng) -> f64 {
        let u1: f64 = rng.random::<f64>().max(1e-300);
        let u2: f64 = rng.random();
        (-2.0 * u1.ln()).sqrt() * (2.0 * core::f64::consts::PI * u2).cos()
    }

    /// Two coupled components rotating (a circle) with small process noise.
    fn circles(n: usize, noise: f64, seed: u64) -> Vec<DMatrix<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|k| {
                let r = 0.5 + 0.1 * k as f64;
                let w = 0.2;
                DMatrix::from_fn(40, 2, |t, d| {
                    let a = w * t as f64 + k as f64;
                    let v = if d == 0 {
                        r * a.cos() + 3.0
                    } else {
                        r * a.sin() - 1.0
                    };
                    v + noise * gauss(&mut rng)
                })
            })
            .collect()
    }

    #[test]
    fn exact_circle_is_recovered_and_forecast_from_two_frames() {
        let seqs = circles(4, 0.0, 1);
        let gom = GomParams {
            components: 2,
            cross: CrossTerms::IntraJoint,
            drift: false,
            mle_evals: 0,
            ..GomParams::default()
        }
        .fit(&seqs)
        .unwrap();
        let p = gom.predictor();
        let x = &seqs[0];
        let f = p
            .forecast(&[x[(0, 0)], x[(0, 1)]], &[x[(1, 0)], x[(1, 1)]], 30)
            .unwrap();
        for t in 0..30 {
            for d in 0..2 {
                assert!((f[(t, d)] - x[(t + 2, d)]).abs() < 1e-6, "t={t} d={d}");
            }
        }
        // A1 + A2 = I: the predictor ignores where the motion is.
        for j in 0..2 {
            for k in 0..2 {
                let s = p.a1[j * 2 + k] + p.a2[j * 2 + k];
                assert!((s - if j == k { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn without_cross_terms_a_circle_cannot_be_forecast_exactly() {
        let seqs = circles(4, 0.0, 1);
        let gom = GomParams {
            components: 2,
            cross: CrossTerms::None,
            drift: false,
            mle_evals: 0,
            ..GomParams::default()
        }
        .fit(&seqs)
        .unwrap();
        let x = &seqs[0];
        let f = gom
            .predictor()
            .forecast(&[x[(0, 0)], x[(0, 1)]], &[x[(1, 0)], x[(1, 1)]], 30)
            .unwrap();
        let err: f64 = (0..30)
            .map(|t| (f[(t, 0)] - x[(t + 2, 0)]).abs())
            .fold(0.0, f64::max);
        assert!(err > 0.05, "{err}");
    }

    #[test]
    fn mle_refinement_never_lowers_the_likelihood_and_finds_measurement_noise() {
        let seqs = circles(6, 0.02, 7);
        let params = GomParams {
            components: 2,
            cross: CrossTerms::IntraJoint,
            drift: false,
            mle_evals: 200,
            ..GomParams::default()
        };
        let gom = params.fit(&seqs).unwrap();
        assert!(gom.mle_log_likelihood >= gom.ls_log_likelihood);
        assert!(
            gom.mle_log_likelihood > gom.ls_log_likelihood + 1.0,
            "{} vs {}",
            gom.mle_log_likelihood,
            gom.ls_log_likelihood
        );
        // White measurement noise of sd 0.02 dominates the tiny process noise of this data.
        for eq in &gom.equations {
            assert!(eq.r > eq.q, "r = {} q = {}", eq.r, eq.q);
            assert!(
                (eq.r.sqrt() - 0.02).abs() < 0.01,
                "measurement sd {}",
                eq.r.sqrt()
            );
        }
        assert_eq!(gom, params.fit(&seqs).unwrap());
    }

    #[test]
    fn distance_prefers_the_right_model() {
        let circ = circles(4, 0.0, 1);
        let lines: Vec<DMatrix<f64>> = (0..4)
            .map(|k| DMatrix::from_fn(40, 2, |t, d| (t as f64) * 0.1 * (d as f64 + 1.0) + k as f64))
            .collect();
        let p = GomParams {
            components: 2,
            mle_evals: 0,
            ..GomParams::default()
        };
        let g_c = p.fit(&circ).unwrap();
        let g_l = p.fit(&lines).unwrap();
        let scale = [0.1, 0.1];
        assert!(g_c.distance(&circ[1], &scale).unwrap() < g_l.distance(&circ[1], &scale).unwrap());
        assert!(
            g_l.distance(&lines[1], &scale).unwrap() < g_c.distance(&lines[1], &scale).unwrap()
        );
    }

    #[test]
    fn bad_input_is_an_error() {
        let p = GomParams {
            components: 2,
            ..GomParams::default()
        };
        assert!(p.fit(&[]).is_err());
        assert!(p.fit(&[DMatrix::zeros(10, 3)]).is_err());
        assert!(p.fit(&[DMatrix::zeros(2, 2)]).is_err());
        let ar = Ar2Predictor::constant_velocity(2);
        assert!(ar.predict_next(&[0.0], &[1.0, 2.0]).is_err());
        assert_eq!(
            ar.predict_next(&[0.0, 1.0], &[1.0, 3.0]).unwrap(),
            vec![2.0, 5.0]
        );
    }
}
