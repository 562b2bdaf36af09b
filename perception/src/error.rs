//! Error type shared by every algorithm in the crate.

use thiserror::Error;

/// Everything that can go wrong in `farhand-perception`.
///
/// Bad input never panics: parameter checks, non-finite samples, time going backwards,
/// degenerate registration input and malformed reference CSV all end up here.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PerceptionError {
    /// A parameter is out of its documented range.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParam {
        /// Parameter name, as spelled in the `Params` struct.
        name: &'static str,
        /// What the valid range is.
        reason: String,
    },
    /// An input sample contains NaN or infinity.
    #[error("non-finite input: {what}")]
    NonFinite {
        /// Which input was not finite.
        what: &'static str,
    },
    /// An input value beyond the explicit range its computation stays exact in.
    #[error("{what} beyond {limit:e} in magnitude")]
    TooLarge {
        /// Which input.
        what: &'static str,
        /// The largest magnitude accepted.
        limit: f64,
    },
    /// A sample's time is earlier than the previous sample's.
    #[error("time went backwards: {t} s after {last} s")]
    TimeWentBackwards {
        /// The offending time (seconds).
        t: f64,
        /// The last accepted time (seconds).
        last: f64,
    },
    /// Registration needs at least three point pairs.
    #[error("registration needs at least 3 point pairs, got {got}")]
    TooFewPoints {
        /// Number of pairs supplied.
        got: usize,
    },
    /// Registration needs the same number of source and target points.
    #[error("registration got {src} source points but {dst} target points")]
    LengthMismatch {
        /// Source point count.
        src: usize,
        /// Target point count.
        dst: usize,
    },
    /// Registration input exceeds the explicit size limit.
    #[error("too many points: {got} (limit {limit})")]
    TooManyPoints {
        /// Number of pairs supplied.
        got: usize,
        /// The limit.
        limit: usize,
    },
    /// The points lie (numerically) on one line or coincide, so the rotation is undetermined.
    #[error(
        "degenerate point set ({which}): points are collinear or coincident (spread ratio {ratio:.3e})"
    )]
    Degenerate {
        /// `"source"` or `"target"`.
        which: &'static str,
        /// Second over first singular value of the centred points.
        ratio: f64,
    },
    /// The SVD did not converge.
    #[error("singular value decomposition did not converge")]
    SvdFailed,
    /// A reference CSV could not be parsed.
    #[error("csv line {line}: {reason}")]
    Csv {
        /// 1-based line number.
        line: usize,
        /// What was wrong.
        reason: String,
    },
}

/// Result alias for this crate.
pub type Result<T> = core::result::Result<T, PerceptionError>;

pub(crate) fn param(name: &'static str, reason: impl Into<String>) -> PerceptionError {
    PerceptionError::InvalidParam {
        name,
        reason: reason.into(),
    }
}

/// Checks `lo <= v <= hi` (and finiteness) for a parameter.
pub(crate) fn check_range(name: &'static str, v: f64, lo: f64, hi: f64) -> Result<()> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(param(
            name,
            format!("must be finite and within [{lo}, {hi}], got {v}"),
        ))
    }
}

/// Checks `v > 0` and finite.
pub(crate) fn check_positive(name: &'static str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(param(name, format!("must be finite and > 0, got {v}")))
    }
}
