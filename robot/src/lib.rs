//! The Baxter robot model of the CDSP stack: pure maths, no LCM, no wall clock.
//!
//! - [`model`]: the shipped URDF (both arms, base to gripper frames), loaded through urdf-rs and
//!   `k`, joint limits, speeds and efforts, fast FK and Jacobian cross-checked against `k`;
//! - [`ik`]: inverse kinematics (tracking and global modes, full pose or position only, a
//!   Rethink-style request);
//! - [`follow`]: following a pose stream on the arm's IK branch (bounded steps, null-space motion
//!   away from the limits, the closest reachable pose when a target is out of reach);
//! - [`emulator`]: the joint-tracking emulator standing in for Baxter's joint controllers;
//! - [`bench`]: the TRAC-IK benchmark protocol with an injected clock.
//!
//! ```
//! use robot::{Arm, Baxter};
//! let baxter = Baxter::new().unwrap();
//! let p = baxter.arm(Arm::Left).fk(&[0.0; 7]).unwrap();
//! assert!((p.position - nalgebra::Vector3::new(0.8151, 1.0101, 0.3210)).norm() < 1e-3);
//! ```

pub mod arm;
pub mod bench;
pub mod budget;
pub mod emulator;
pub mod error;
pub mod follow;
pub mod ik;
mod linalg;
pub mod model;
pub mod pose;

pub use arm::{Arm, UnknownArm, DOF, JOINT_SUFFIXES};

// sin/cos/atan2/… from portable-math for the whole program: the same bits on every x86-64 CPU.
use portable_math as _;

pub use budget::{AttemptBudget, Budget, Clock, ClockBudget};
pub use emulator::{Emulator, EmulatorConfig, JointCommand, JointMode, JointState, TeachTarget};
pub use error::RobotError;
pub use follow::{FollowCounters, FollowOptions, FollowOutcome, FollowStep, Follower};
pub use ik::{IkOptions, IkRequest, IkResponse, IkSolution, IkTarget, SeedMode, SeedUsed};
pub use model::{ArmModel, Baxter, Jacobian, JointSpec, JointVector};
pub use nalgebra;
pub use pose::Pose;
