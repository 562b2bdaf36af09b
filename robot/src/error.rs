//! Error types of the robot crate.

use thiserror::Error;

/// Errors building an [`ArmModel`](crate::ArmModel) from a URDF string.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ModelError {
    /// The URDF text exceeds the size limit.
    #[error("URDF is {bytes} bytes, at most {max} accepted")]
    TooLarge {
        /// Size given.
        bytes: usize,
        /// Size accepted.
        max: usize,
    },
    /// The XML could not be parsed as URDF.
    #[error("URDF parse error: {0}")]
    Parse(String),
    /// The requested tip link is not in the URDF.
    #[error("link `{0}` is not in the URDF")]
    UnknownLink(String),
    /// The chain to the tip does not have six movable joints.
    #[error("chain has {found} movable joints, expected {expected}")]
    Dof {
        /// Movable joints found.
        found: usize,
        /// Movable joints required.
        expected: usize,
    },
    /// Anything else wrong with the model (limits, axes, joint types).
    #[error("invalid URDF model: {0}")]
    Invalid(String),
}

/// Errors of the inverse-kinematics solver.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum IkError {
    /// A parameter of [`IkParams`](crate::IkParams) is out of range.
    #[error("invalid IK parameter: {0}")]
    InvalidParams(String),
    /// The target pose contains NaN or infinity.
    #[error("target pose is not finite")]
    NonFinite,
    /// No seed converged within the tolerances.
    #[error(
        "no IK solution within tolerance (best: {position_error_m:.6} m, {orientation_error_rad:.6} rad)"
    )]
    NotConverged {
        /// Best position error reached (m).
        position_error_m: f64,
        /// Best orientation error reached (rad).
        orientation_error_rad: f64,
    },
}

/// Errors of the simulated arm: rejected commands, targets and parameters.
#[derive(Debug, Clone, PartialEq, Error, serde::Serialize)]
pub enum SimError {
    /// A parameter of [`SimParams`](crate::SimParams) is out of range.
    #[error("invalid simulation parameter: {0}")]
    InvalidParams(String),
    /// `step` was called with a time step that is not finite, not positive or too long.
    #[error("time step {dt_s} s is outside (0, {max_s}] s")]
    InvalidDt {
        /// Step given (s).
        dt_s: f64,
        /// Longest step accepted (s).
        max_s: f64,
    },
    /// A number in the command is NaN or infinite, or a vector has zero length.
    #[error("invalid command: {0}")]
    InvalidCommand(String),
    /// The motion would end (or pass) outside the workspace box; nothing was executed.
    #[error(
        "target [{:.1}, {:.1}, {:.1}] mm is outside the workspace box",
        target_m[0] * 1e3, target_m[1] * 1e3, target_m[2] * 1e3
    )]
    OutsideWorkspace {
        /// The rejected position (m, base frame).
        target_m: [f64; 3],
    },
    /// The arm cannot reach the pose within its joint limits.
    #[error(
        "target [{:.1}, {:.1}, {:.1}] mm is not reachable: {reason}",
        target_m[0] * 1e3, target_m[1] * 1e3, target_m[2] * 1e3
    )]
    Unreachable {
        /// The rejected position (m, base frame).
        target_m: [f64; 3],
        /// Why (solver message).
        reason: String,
    },
    /// The emergency stop is latched; send `Reset` first.
    #[error("emergency stop is latched; send reset")]
    EStopLatched,
    /// Motion is paused; send `Resume` first.
    #[error("motion is paused; send resume")]
    Paused,
    /// A motion target arrived while not in follow mode.
    #[error("not following: send follow before streaming targets")]
    NotFollowing,
    /// `Undo` with no earlier move to return to.
    #[error("nothing to undo")]
    NothingToUndo,
    /// The tool touched the scene and the arm made a protective stop.
    #[error("collision of the {part} with `{object}` ({depth_mm:.2} mm deep): protective stop")]
    Collision {
        /// Tool part in contact.
        part: String,
        /// Scene object touched.
        object: String,
        /// Penetration depth (mm).
        depth_mm: f64,
    },
}
