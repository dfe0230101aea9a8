//! Pure maths of CDSP (contracting dynamical system primitives): GMM + EM, position and
//! orientation dynamics learned under partial-contraction LMIs, data sets and metrics.
//! No LCM, no wall clock: every function here is deterministic given its inputs and seed.

pub mod error;
pub use error::{LearnerError, Result};

// sin/exp/log/… from the libm crate for the whole program: the same bits on every x86-64 CPU.
use portable_math as _;

// Shared core (position issue owns these files).
pub mod bench_lasa;
pub mod demo;
mod dim;
pub mod gmm;
pub mod lasa;
pub mod metrics;
pub mod plot;
pub mod position;
pub mod refine;
pub mod sdp;
pub mod warp;

// Orientation (orientation issue owns these files).
pub mod bench_orientation;
pub mod odmp;
pub mod orientation;
pub mod orientation_demo;
pub mod pose;
pub mod quat;
pub mod synthetic;
