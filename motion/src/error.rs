//! Errors of the motion crate.

use thiserror::Error;

/// Everything that can go wrong in this crate. Bad input is reported, never a panic.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum MotionError {
    /// A parameter set failed its `check()`.
    #[error("invalid parameter: {0}")]
    InvalidParam(String),
    /// The data given to a fit or predict call is unusable (empty, wrong dimension, too short, not finite).
    #[error("invalid data: {0}")]
    InvalidData(String),
    /// A text file (`.ts`, CSV) could not be parsed.
    #[error("parse error at line {line}: {msg}")]
    Parse {
        /// 1-based line number in the input text.
        line: usize,
        /// What was wrong.
        msg: String,
    },
    /// An explicit size limit was exceeded.
    #[error("limit exceeded: {0}")]
    Limit(String),
    /// A numerical step failed (singular system, non-finite likelihood).
    #[error("numerical failure: {0}")]
    Numerical(String),
}

/// Result alias of this crate.
pub type Result<T> = core::result::Result<T, MotionError>;

/// Checks that a sequence (rows = frames, columns = dimensions) is non-empty and finite.
pub(crate) fn check_sequence(x: &nalgebra::DMatrix<f64>, dim: usize, what: &str) -> Result<()> {
    if x.nrows() == 0 {
        return Err(MotionError::InvalidData(format!("{what}: empty sequence")));
    }
    if x.ncols() != dim {
        return Err(MotionError::InvalidData(format!(
            "{what}: sequence has {} dimensions, model expects {dim}",
            x.ncols()
        )));
    }
    if x.iter().any(|v| !v.is_finite()) {
        return Err(MotionError::InvalidData(format!(
            "{what}: sequence holds a non-finite value (impute missing values first)"
        )));
    }
    Ok(())
}
