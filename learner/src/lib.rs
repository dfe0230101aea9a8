//! Pure maths of CDSP (contracting dynamical system primitives): GMM + EM, position and
//! orientation dynamics learned under partial-contraction LMIs, demonstrations and their
//! preprocessing, metrics, and the model files the stack exchanges. No LCM, no wall clock, no
//! data set loaders, plots or benchmarks (those are in `tools/bench`, crate `cdsp-bench`):
//! every function here is deterministic given its inputs and seed.
//!
//! ```
//! use learner::quat::{self, Quat};
//! use nalgebra::Vector3;
//! let q = quat::exp(&Vector3::new(0.0, 0.0, 0.3));
//! assert!((quat::angle_between(&q, &Quat::identity()) - 0.6).abs() < 1e-15);
//! ```

// Range checks are written `!(x > 0.0)` on purpose: NaN fails them, as it must.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod error;
pub use error::{LearnerError, Result};

// sin/exp/log/… from portable-math for the whole program: the same bits on every x86-64 CPU.
use portable_math as _;

// Shared core.
pub mod demo;
pub mod derivatives;
mod dim;
pub mod gmm;
pub mod metrics;
pub mod model_file;
pub mod refine;
pub mod sdp;

// Position (paper Sect. 3).
pub mod position;
pub mod warp;

// Orientation (paper Sect. 4) and poses (Algorithm 1).
pub mod orientation;
pub mod orientation_demo;
pub mod pose;
pub mod quat;
