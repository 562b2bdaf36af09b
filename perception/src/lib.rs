//! Hand-pose perception for Farhand: the filters of Du et al. (IEEE Access) and Wu et al.
//! (IEEE/CAA JAS), the One Euro and moving-average baselines, the head-motion test,
//! registration, the per-operator pipeline the server runs, and the filter benchmark.
//!
//! ```text
//!                 raw palm pose (t, p, q, confidence, head pose/velocity, IMU velocity)
//!                                        |
//!                             pipeline::OperatorPipeline
//!      +-------------------+-------------+--------------+----------------------+
//!      | head_motion (R^2, |  ukf (9-state UKF, eq 7- |  particle (quaternion  |
//!      | eq 38-42, detrend)|  30; IMM bank of modes = |  particles, eq 31-37) |
//!      |        ---------->|  adaptive process noise, |                       |
//!      |                   |  gated jumps)            |                       |
//!      +-------------------+-------------+--------------+----------------------+
//!                                        |  hold / blend on track loss
//!                                        v
//!                    filtered pose + raw pose + TrackState + PoseFlags
//!                                        |
//!                  registration::TransformChain (headset -> world -> robot base, eq 1-6)
//!
//!  baselines: one_euro (positions, quaternions), moving_average, fingertip_kf (Wu eq 1-22)
//!  bench: synthetic task paths -> every filter -> FilterBenchReport (rms, lag, jitter, cost,
//!         head-motion rates with a no-coupling control, oracle causal-linear bounds)
//! ```
//!
//! The crate is pure: time is an argument everywhere (seconds, `f64`, variable steps), it
//! does no I/O, reads no clock (the benchmark takes a clock closure from the caller) and
//! builds for `wasm32-unknown-unknown`. Every algorithm follows `Params -> check() ->
//! filter`; bad parameters and bad input return [`PerceptionError`], never a panic.
//! Linear algebra is `nalgebra` (Cholesky, SVD); randomness is a seeded xoshiro256++.

#![warn(missing_docs)]

pub mod bench;
pub mod error;
pub mod fingertip_kf;
pub mod head_motion;
pub mod moving_average;
pub mod one_euro;
pub mod outlier;
pub mod particle;
pub mod pipeline;
mod quat;
pub mod registration;
mod rng;
pub mod ukf;

pub use bench::{
    CausalBoundRow, FilterBenchConfig, FilterBenchReport, FilterBenchRow, HeadMotionRates,
    OneEuroSweepPoint, PipelineBreakdownRow, causal_linear_bounds, run_filter_bench,
};
pub use error::{PerceptionError, Result};
pub use fingertip_kf::{FingertipKf, FingertipKfParams};
pub use head_motion::{
    HeadMotionDetector, HeadMotionParams, HeadMotionReference, HeadMotionState, LongWindowSignal,
};
pub use moving_average::{MovingAverageParams, MovingAverageQuat, MovingAverageVec3};
pub use one_euro::{
    OneEuro, OneEuroCheck, OneEuroParams, OneEuroQuat, OneEuroVec3, one_euro_reference_check,
};
pub use outlier::{GateDecision, JumpGate, JumpGateParams};
pub use particle::{
    ImuEvidence, OrientationInput, ParticleFilter, ParticleParams, propagate_quaternion,
    quaternion_from_euler,
};
pub use pipeline::{
    OperatorPipeline, PalmSample, PipelineOutput, PipelineParams, PoseFlags, TrackState,
};
pub use registration::{
    Registration, RegistrationEvalConfig, RegistrationEvalReport, TransformChain, register_rigid,
    run_registration_eval,
};
pub use ukf::{Ukf, UkfParams, UkfUpdate};

/// Largest position coordinate (m) the position filters take: far beyond any tracker's
/// range, and where their covariances and sums stay finite (larger ones are refused with
/// [`PerceptionError::TooLarge`]; 1e170 m made the UKF's covariance overflow to NaN).
pub const MAX_POSITION_M: f64 = 1e6;
