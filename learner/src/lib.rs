//! Pure maths of CDSP (contracting dynamical system primitives): GMM + EM, position and
//! orientation dynamics learned under partial-contraction LMIs, data sets and metrics.
//! No LCM, no wall clock: every function here is deterministic given its inputs and seed.

pub mod error;
pub use error::{LearnerError, Result};

// Shared core (position issue owns these files).
mod dim;
pub mod gmm;
pub mod sdp;
pub mod demo;
pub mod position;
pub mod refine;
pub mod warp;
pub mod metrics;
pub mod lasa;
pub mod bench_lasa;
pub mod plot;

// Orientation (orientation issue owns these files).
pub mod quat;
pub mod orientation_demo;
pub mod orientation;
pub mod odmp;
pub mod synthetic;
pub mod pose;
pub mod bench_orientation;
