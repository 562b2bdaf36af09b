//! Coordinate registration (eq 1-6): the least-squares rigid transform between point
//! correspondences, and the one place where the frame chain is kept.
//!
//! The paper touches the four top corners of a calibration box with the index fingertip
//! (tracker frame) while the headset sees the same corners (headset frame), moves the box
//! and repeats, and solves eq 4 by least squares. [`register_rigid`] is the Kabsch/Umeyama
//! solution on `nalgebra`'s SVD (no scale), with the reflection fix, the RMS and largest
//! residual reported, and degenerate input rejected (fewer than 3 pairs, mismatched
//! lengths, non-finite values, collinear or coincident points).
//!
//! ```text
//!  src_i, dst_i --centre--> H = sum (src_i - cs)(dst_i - cd)'  --SVD--> U S V'
//!  R = V diag(1, 1, sign det(V U')) U' ;  t = cd - R cs ;  residual_i = |R src_i + t - dst_i|
//!
//!  TransformChain:  headset --world_from_headset--> world --base_from_world--> robot base
//! ```

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};

use crate::error::{PerceptionError, Result};
use crate::rng::SeededRng;

/// Largest number of point pairs [`register_rigid`] accepts.
pub const REGISTRATION_MAX_POINTS: usize = 100_000;

/// Below this ratio of second to first singular value the points count as collinear.
pub const COLLINEAR_RATIO: f64 = 1e-6;

/// Largest coordinate magnitude (m) [`register_rigid`] accepts: far beyond any room, and
/// where the sums of squares stay finite.
pub const REGISTRATION_MAX_COORD_M: f64 = 1e6;

/// A fitted rigid transform with its residuals.
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    /// `dst ≈ transform * src`.
    pub transform: Isometry3<f64>,
    /// Root-mean-square residual distance (m).
    pub rms_residual_m: f64,
    /// Largest residual distance (m).
    pub max_residual_m: f64,
    /// Number of point pairs used.
    pub points: usize,
    /// How far the points spread across their main line (m): the RMS distance along the
    /// second principal axis, the smaller of the source's and the target's. The rotation
    /// about that line is only as good as noise / spread (about 1 degree for 1 mm of noise
    /// over 6 cm), so a caller with nearly collinear points should require a spread: the
    /// collinearity check here only refuses what is degenerate numerically.
    pub spread_m: f64,
}

/// The ratio of the second to the first principal spread, and the second spread (RMS, m).
fn spread_ratio(pts: &[Vector3<f64>], c: &Vector3<f64>) -> Result<(f64, f64)> {
    let mut m = Matrix3::zeros();
    for p in pts {
        let d = p - c;
        m += d * d.transpose();
    }
    let svd = m
        .try_svd(false, false, 1e-15, 200)
        .ok_or(PerceptionError::SvdFailed)?;
    let mut s: Vec<f64> = svd.singular_values.iter().cloned().collect();
    s.sort_by(|a, b| b.total_cmp(a));
    let second = (s[1].max(0.0) / pts.len() as f64).sqrt();
    if s[0] <= 0.0 {
        return Ok((0.0, second));
    }
    // singular values of the scatter are squared spreads
    Ok(((s[1] / s[0]).sqrt(), second))
}

/// Least-squares rigid transform with `dst_i ≈ T * src_i` (Kabsch/Umeyama, no scale).
pub fn register_rigid(src: &[Vector3<f64>], dst: &[Vector3<f64>]) -> Result<Registration> {
    if src.len() != dst.len() {
        return Err(PerceptionError::LengthMismatch {
            src: src.len(),
            dst: dst.len(),
        });
    }
    let n = src.len();
    if n < 3 {
        return Err(PerceptionError::TooFewPoints { got: n });
    }
    if n > REGISTRATION_MAX_POINTS {
        return Err(PerceptionError::TooManyPoints {
            got: n,
            limit: REGISTRATION_MAX_POINTS,
        });
    }
    if !src.iter().chain(dst).all(crate::quat::vec_finite) {
        return Err(PerceptionError::NonFinite {
            what: "registration point",
        });
    }
    if src
        .iter()
        .chain(dst)
        .any(|p| p.amax() > REGISTRATION_MAX_COORD_M)
    {
        return Err(PerceptionError::TooLarge {
            what: "registration point",
            limit: REGISTRATION_MAX_COORD_M,
        });
    }
    let nf = n as f64;
    let cs = src.iter().sum::<Vector3<f64>>() / nf;
    let cd = dst.iter().sum::<Vector3<f64>>() / nf;
    let mut spread_m = f64::INFINITY;
    for (which, pts, c) in [("source", src, &cs), ("target", dst, &cd)] {
        let (ratio, second) = spread_ratio(pts, c)?;
        if ratio.is_nan() || ratio <= COLLINEAR_RATIO {
            return Err(PerceptionError::Degenerate { which, ratio });
        }
        spread_m = spread_m.min(second);
    }
    let mut h = Matrix3::zeros();
    for (s, d) in src.iter().zip(dst) {
        h += (s - cs) * (d - cd).transpose();
    }
    let svd = h
        .try_svd(true, true, 1e-15, 500)
        .ok_or(PerceptionError::SvdFailed)?;
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(PerceptionError::SvdFailed);
    };
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let mut fix = Matrix3::identity();
    fix[(2, 2)] = if d == 0.0 { 1.0 } else { d };
    // The smallest singular value must carry the sign fix: nalgebra orders them descending
    // only after sorting, so find its index.
    let s = svd.singular_values;
    let mut kmin = 0;
    for k in 1..3 {
        if s[k] < s[kmin] {
            kmin = k;
        }
    }
    let mut fixk = Matrix3::identity();
    fixk[(kmin, kmin)] = fix[(2, 2)];
    let r = v * fixk * u.transpose();
    let rot = UnitQuaternion::from_matrix_eps(&r, 1e-12, 100, UnitQuaternion::identity());
    let t = cd - rot * cs;
    let transform = Isometry3::from_parts(Translation3::from(t), rot);
    let mut sum2 = 0.0f64;
    let mut max = 0.0f64;
    for (s, d) in src.iter().zip(dst) {
        let e = (transform * nalgebra::Point3::from(*s)).coords - d;
        sum2 += e.norm_squared();
        max = max.max(e.norm());
    }
    Ok(Registration {
        transform,
        rms_residual_m: (sum2 / nf).sqrt(),
        max_residual_m: max,
        points: n,
        spread_m,
    })
}

/// The frames the server deals with, in one place:
/// headset (where hand joints and the head pose arrive) -> world (the calibration
/// target's frame, eq 2-3) -> robot base.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransformChain {
    /// Pose of the headset frame in the world frame (`T_AR2W` / `T_L2W` of eq 2-3, 6).
    pub world_from_headset: Isometry3<f64>,
    /// Pose of the world frame in the robot base frame.
    pub base_from_world: Isometry3<f64>,
}

impl Default for TransformChain {
    fn default() -> Self {
        Self {
            world_from_headset: Isometry3::identity(),
            base_from_world: Isometry3::identity(),
        }
    }
}

impl TransformChain {
    /// Composition `base <- world <- headset` (eq 6 style chaining).
    pub fn base_from_headset(&self) -> Isometry3<f64> {
        self.base_from_world * self.world_from_headset
    }

    /// A headset-frame point in the robot base frame.
    pub fn point_to_base(&self, p_headset: &Vector3<f64>) -> Vector3<f64> {
        (self.base_from_headset() * nalgebra::Point3::from(*p_headset)).coords
    }

    /// A headset-frame pose in the robot base frame.
    pub fn pose_to_base(&self, pose_headset: &Isometry3<f64>) -> Isometry3<f64> {
        self.base_from_headset() * pose_headset
    }

    /// A robot-base point back in the headset frame (e.g. to draw the virtual robot).
    pub fn point_to_headset(&self, p_base: &Vector3<f64>) -> Vector3<f64> {
        (self.base_from_headset().inverse() * nalgebra::Point3::from(*p_base)).coords
    }

    /// Calibrates `world_from_headset` from corner correspondences (headset-frame touches,
    /// world-frame corners; all repetitions pooled) and returns the fit.
    pub fn calibrate_headset(
        &mut self,
        corners_headset: &[Vector3<f64>],
        corners_world: &[Vector3<f64>],
    ) -> Result<Registration> {
        let reg = register_rigid(corners_headset, corners_world)?;
        self.world_from_headset = reg.transform;
        Ok(reg)
    }

    /// Calibrates `base_from_world` from world-frame points and the same points in the robot
    /// base frame (e.g. touched with the tool tip).
    pub fn calibrate_base(
        &mut self,
        points_world: &[Vector3<f64>],
        points_base: &[Vector3<f64>],
    ) -> Result<Registration> {
        let reg = register_rigid(points_world, points_base)?;
        self.base_from_world = reg.transform;
        Ok(reg)
    }
}

/// Configuration of [`run_registration_eval`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RegistrationEvalConfig {
    /// Seed.
    pub seed: u64,
    /// Number of random trials.
    pub trials: usize,
    /// Target size (m): the paper-style 30 x 20 cm top face.
    pub size_m: [f64; 2],
    /// Per-axis Gaussian noise on the touched points (m).
    pub noise_m: f64,
    /// How many box placements are pooled per trial (the paper repeats with the box moved).
    pub placements: usize,
}

impl Default for RegistrationEvalConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            trials: 500,
            size_m: [0.30, 0.20],
            noise_m: 0.001,
            placements: 1,
        }
    }
}

/// Error statistics over the trials of [`run_registration_eval`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RegistrationEvalReport {
    /// The configuration run.
    pub config: RegistrationEvalConfig,
    /// Mean rotation error (deg).
    pub rot_err_deg_mean: f64,
    /// 95th percentile rotation error (deg).
    pub rot_err_deg_p95: f64,
    /// Mean translation error at the target's centre (mm).
    pub trans_err_mm_mean: f64,
    /// 95th percentile translation error at the target's centre (mm).
    pub trans_err_mm_p95: f64,
    /// Mean RMS residual reported by the fit (mm).
    pub rms_residual_mm_mean: f64,
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    let i = ((v.len() - 1) as f64 * p).round() as usize;
    v[i.min(v.len() - 1)]
}

/// Random rigid transforms, four corners of the target per placement (placements moved
/// and turned on the table), noisy touches; returns the error statistics. The translation
/// error is taken at the target centre, where the operator works.
pub fn run_registration_eval(cfg: &RegistrationEvalConfig) -> Result<RegistrationEvalReport> {
    if cfg.trials == 0 || cfg.trials > 1_000_000 {
        return Err(crate::error::param("trials", "must be in 1..=1000000"));
    }
    if cfg.placements == 0 || cfg.placements > 1000 {
        return Err(crate::error::param("placements", "must be in 1..=1000"));
    }
    crate::error::check_range("noise_m", cfg.noise_m, 0.0, 1.0)?;
    let mut rng = SeededRng::new(cfg.seed);
    let (w, h) = (cfg.size_m[0] * 0.5, cfg.size_m[1] * 0.5);
    let mut rot_err = Vec::with_capacity(cfg.trials);
    let mut tr_err = Vec::with_capacity(cfg.trials);
    let mut res = 0.0;
    for _ in 0..cfg.trials {
        let axis = Vector3::new(rng.normal(), rng.normal(), rng.normal());
        let truth = Isometry3::from_parts(
            Translation3::new(
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
            ),
            UnitQuaternion::from_scaled_axis(axis.normalize() * rng.range(0.0, 3.1)),
        );
        let mut src = Vec::new();
        let mut dst = Vec::new();
        for k in 0..cfg.placements {
            let yaw = if k == 0 { 0.0 } else { rng.range(-1.0, 1.0) };
            let off = if k == 0 {
                Vector3::zeros()
            } else {
                Vector3::new(rng.range(-0.2, 0.2), rng.range(-0.2, 0.2), 0.0)
            };
            let place = Isometry3::from_parts(
                Translation3::from(off),
                UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            );
            for (x, y) in [(-w, -h), (w, -h), (w, h), (-w, h)] {
                let world = (place * nalgebra::Point3::new(x, y, 0.0)).coords;
                let seen = (truth.inverse() * nalgebra::Point3::from(world)).coords;
                let noisy =
                    seen + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * cfg.noise_m;
                src.push(noisy);
                dst.push(world);
            }
        }
        let reg = register_rigid(&src, &dst)?;
        let dr = reg
            .transform
            .rotation
            .angle_to(&truth.rotation)
            .to_degrees();
        // error at the target centre (world origin): compare where each maps the point
        // that truth maps to the origin
        let p = truth.inverse() * nalgebra::Point3::origin();
        let e = (reg.transform * p).coords.norm();
        rot_err.push(dr);
        tr_err.push(e * 1000.0);
        res += reg.rms_residual_m * 1000.0;
    }
    let n = cfg.trials as f64;
    Ok(RegistrationEvalReport {
        config: cfg.clone(),
        rot_err_deg_mean: rot_err.iter().sum::<f64>() / n,
        rot_err_deg_p95: percentile(&mut rot_err, 0.95),
        trans_err_mm_mean: tr_err.iter().sum::<f64>() / n,
        trans_err_mm_p95: percentile(&mut tr_err, 0.95),
        rms_residual_mm_mean: res / n,
    })
}
