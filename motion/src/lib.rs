//! # farhand-motion
//!
//! Dynamic hand gestures and motion forecasting for Farhand: recognising teleoperation gestures
//! (swipes, circles, wave, stop, come here) from hand trajectories, answering frame by frame, and
//! forecasting the operator's hand where the link is slow.
//!
//! ```text
//!   frames (rows) × dims ──┬─► hmm::GaussianHmm (one per class) ─► log p(O|λ) ─► posterior ─┐
//!                          │                                                               ├─► hybrid: HMM^SS rule (eq 11-13)
//!                          ├─► gom::Gom (one per class): AR(2) state space ─► SS_λ score ──┘
//!                          │        └─► gom::Ar2Predictor ─► forecast from 2 frames ─► forecast::theil
//!                          └─► dtw::DtwParams::nearest (1-NN baseline)
//!   data::parse_ts / data::parse_point_history (&str) ─► data::Dataset ─► eval::evaluate ─► [EvalRow]
//!   synth::generate (seeded) ─► Dataset of 3-D palm + fingertip trajectories
//! ```
//!
//! Pure: no I/O, no clock, no printing; builds for `wasm32-unknown-unknown`. Algorithms follow
//! `Params -> check() -> fit -> predict`. Sequences are `nalgebra::DMatrix<f64>` with one row
//! per frame and one column per dimension.
//!
//! The method is the Gesture Operational Model with continuous HMMs (Manitsaris et al.,
//! "Human movement representation on multivariate time series for recognition of professional
//! gestures and forecasting their trajectories", 2020): equations (2)-(10) in [`gom`], (11)-(13)
//! in [`hybrid`], Table 8's measures in [`forecast`].
//!
//! ## Entry points for the server
//!
//! * `farhand eval gesture --format ts`: [`eval_ts`]`(train_text, test_text)`;
//!   `--format mediapipe-history`: [`eval_point_history`]`(csv_text, labels_text)`; both give
//!   rows serialising as `{"method", "accuracy", "macro_f1", "confusion"}` ([`EvalRow`]).
//!   Synthetic gestures: [`eval_synthetic`]`(seed)`.
//! * Recognition: [`HmmSsParams`]`::fit(&Dataset)` → [`HmmSsClassifier`] (`score`, `predict`,
//!   `stream().update(frame)` for answers before the gesture completes).
//! * Forecasting: [`GomParams`]`::fit(&sequences)` → [`Gom`]`::predictor()` → [`Ar2Predictor`]
//!   (plain numbers: `a1`, `a2`, `c`; `predict_next(prev2, prev1)`, `forecast(prev2, prev1, n)`).

#![warn(missing_docs)]
// Numeric kernels index several arrays with one loop variable; iterator chains would hide the maths.
#![allow(clippy::needless_range_loop)]

pub mod data;
pub mod dtw;
pub mod error;
pub mod eval;
pub mod forecast;
pub mod gom;
pub mod hmm;
pub mod hybrid;
pub mod synth;

pub use data::{Dataset, parse_labels, parse_point_history, parse_ts};
pub use dtw::DtwParams;
pub use error::{MotionError, Result};
pub use eval::{
    EvalParams, EvalRow, ForecastParams, ForecastRow, PointHistoryReport, SyntheticReport,
    eval_point_history, eval_synthetic, eval_ts, evaluate, forecast_eval, metrics,
};
pub use forecast::{ShockResponse, TheilStats, shock_response, theil};
pub use gom::{Ar2Predictor, CrossTerms, Gom, GomParams};
pub use hmm::{GaussianHmm, HmmParams, Topology};
pub use hybrid::{
    Features, HmmSsClassifier, HmmSsParams, HmmSsStream, PosteriorScale, Scores, SsDistance,
    StreamDecision,
};
pub use synth::{GESTURES, SynthParams, generate};
