//! The one error type of the `robot` crate.
//!
//! Every variant names the offending input and what is wrong with it, so a driver node can log
//! it as is and a command-line user knows what to change.
//!
//! ```
//! use robot::{Baxter, Arm, RobotError};
//! let baxter = Baxter::new().unwrap();
//! let err = baxter.arm(Arm::Left).fk(&[0.0; 6]).unwrap_err();
//! assert!(matches!(err, RobotError::WrongJointCount { expected: 7, got: 6, .. }));
//! ```

use crate::arm::{Arm, UnknownArm};

/// Errors of the robot model, kinematics and emulator.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RobotError {
    /// The URDF text could not be parsed by urdf-rs.
    #[error("URDF parse error: {0}")]
    UrdfParse(String),
    /// The URDF parsed but does not describe the Baxter arm this crate expects.
    #[error("URDF model error: {0}")]
    UrdfModel(String),
    /// The fast kinematics disagree with `k`'s reference kinematics on the same URDF.
    #[error("fast FK of the {arm} arm disagrees with k's FK by {pos_err_m:.3e} m / {rot_err_rad:.3e} rad at q = {q:?}")]
    KinematicsMismatch { arm: Arm, q: Vec<f64>, pos_err_m: f64, rot_err_rad: f64 },
    /// A joint vector of the wrong length.
    #[error("{what}: expected {expected} joint values, got {got}")]
    WrongJointCount { what: String, expected: usize, got: usize },
    /// A NaN or infinite number in an input.
    #[error("{what}: value #{index} is {value}, must be finite")]
    NonFinite { what: String, index: usize, value: f64 },
    /// A quaternion too far from unit norm to be a rounding artefact.
    #[error("{what}: quaternion norm {norm:.6} is not close to 1 (allowed |norm - 1| <= {tolerance}); give a unit quaternion w,x,y,z")]
    NonUnitQuaternion { what: String, norm: f64, tolerance: f64 },
    /// An arm name other than left / right.
    #[error(transparent)]
    UnknownArm(#[from] UnknownArm),
    /// A joint name that is not one of the arm's joints.
    #[error("unknown joint name {name:?} for the {arm} arm (expected one of {expected:?})")]
    UnknownJoint { name: String, arm: Arm, expected: Vec<String> },
    /// The same joint named twice in one command.
    #[error("joint {name:?} appears more than once in the command")]
    DuplicateJoint { name: String },
    /// A configuration parameter out of its allowed range.
    #[error("invalid parameter {name} = {value}: {reason}")]
    InvalidParameter { name: String, value: f64, reason: String },
    /// A joint control mode the emulator does not provide.
    #[error("unsupported joint command mode {mode} ({reason})")]
    UnsupportedMode { mode: i32, reason: String },
    /// An IK request that lacks something its seed mode needs.
    #[error("IK request: {0}")]
    BadRequest(String),
    /// No joint angles within the limits reach the target to tolerance.
    #[error("no IK solution for the {arm} arm within tolerance: best residual {best_pos_err_mm:.4} mm / {best_rot_err_deg:.4} deg after {attempts} attempt(s), {iterations} iteration(s)")]
    Unreachable {
        arm: Arm,
        best_pos_err_mm: f64,
        best_rot_err_deg: f64,
        attempts: usize,
        iterations: usize,
        /// The joint angles of the best residual (within the limits).
        best_q: [f64; 7],
    },
}

impl RobotError {
    pub(crate) fn count(what: &str, expected: usize, got: usize) -> Self {
        RobotError::WrongJointCount { what: what.to_string(), expected, got }
    }
}

/// Checks every value is finite, naming the first that is not.
pub(crate) fn check_finite(what: &str, values: &[f64]) -> Result<(), RobotError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(RobotError::NonFinite { what: what.to_string(), index, value: values[index] }),
        None => Ok(()),
    }
}
