//! Settings of the position learner: which refinement follows the convex step ([`Refine`]) and
//! every number the pipeline uses ([`TrainOptions`]), with their validation.
//!
//! ```
//! use learner::position::{Refine, TrainOptions};
//! let paper = TrainOptions { k: 6, refine: Refine::Paper, ..TrainOptions::default() };
//! assert_eq!(paper.gamma, 0.25);
//! ```

use super::model::STACK_K;
use crate::error::{LearnerError, Result};
use serde::{Deserialize, Serialize};

/// What to do after the convex `Y = M A` step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Refine {
    /// Stop after the joint `(Y_k, M)` SDP (`A_k = M⁻¹ Y_k`).
    None,
    /// Re-solve Eq. 23 exactly over `A_k` with the SDP's `M_p` fixed (paper-faithful cost).
    Paper,
    /// [`Refine::Paper`] for several candidate metrics; keep the one whose rollouts best follow
    /// the training demos (see the module docs).
    Trajectory,
    /// [`Refine::Trajectory`], then certified gradient refinement of the gating and the `A_k`
    /// on the rollout error ([`crate::refine`]): every iterate satisfies Eq. 17 exactly.
    Gradient,
}

/// Settings of [`train`](super::train).
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Number of Gaussians K; 0 = automatic (see [`train`]).
    pub k: usize,
    /// Contraction rate `γ_p` in units of 1 / (mean demo duration).
    pub gamma: f64,
    /// Strictness margin ε of the LMIs (normalised units).
    pub eps: f64,
    /// Training samples kept per demo (evenly spaced, the last always kept).
    pub samples_per_demo: usize,
    /// EM restarts.
    pub em_restarts: usize,
    /// EM covariance regularisation (relative to each dimension's variance).
    pub em_reg: f64,
    /// Seed for everything random.
    pub seed: u64,
    /// Refinement after the convex step.
    pub refine: Refine,
    /// Far-start ring / sphere: number of starts (d = 2) or minimum number (d ≥ 3).
    pub far_starts: usize,
    /// Coupling layers of the warp learned by [`Refine::Gradient`] (0 = no warp: Eq. 8 in `x`;
    /// used for d = 2 and 3 only).
    pub warp_layers: usize,
    /// Bump centres per other coordinate in each warp layer (at most 5 for d ≥ 3).
    pub warp_bumps: usize,
    /// Adam iterations of [`Refine::Gradient`].
    pub gradient_iterations: usize,
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            k: 0,
            gamma: 0.25,
            eps: 1e-4,
            samples_per_demo: 100,
            em_restarts: 2,
            em_reg: 1e-3,
            seed: 1,
            refine: Refine::Gradient,
            far_starts: 16,
            warp_layers: 4,
            warp_bumps: 8,
            gradient_iterations: 300,
        }
    }
}

/// Refuse settings no stage can work with (K must be explicit here).
pub(super) fn check_opts(opts: &TrainOptions) -> Result<()> {
    let bad = |setting, value: &dyn std::fmt::Display, expected: String| {
        Err(LearnerError::setting(setting, value, expected))
    };
    if opts.k == 0 {
        return bad("position k", &opts.k, "at least 1 (k = 0 means automatic only in `train`)".into());
    }
    if opts.k > STACK_K * 4 {
        return bad("position k", &opts.k, format!("at most {}", STACK_K * 4));
    }
    if !(opts.gamma > 0.0 && opts.gamma.is_finite()) {
        return bad("position gamma", &opts.gamma, "a finite rate > 0".into());
    }
    if !(opts.eps > 0.0) {
        return bad("position eps", &opts.eps, "a margin > 0".into());
    }
    if opts.samples_per_demo < 3 {
        return bad("position samples_per_demo", &opts.samples_per_demo, "at least 3".into());
    }
    Ok(())
}
