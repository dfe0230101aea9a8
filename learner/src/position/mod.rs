//! CDSP position dynamics (paper Sect. 3): `ẋ = Σ_k h_k(x) (A_k x + b_k)` with
//! `A_k x* + b_k = 0` (Eq. 18) and `A_kᵀ M_p + M_p A_k + γ_p M_p ⪯ 0` (Eq. 17) for a learned
//! `M_p ≻ 0` (Eq. 19), valid GMM parameters (Eqs. 20–22), cost Eq. 23 initialised by EM; plus
//! the unconstrained GMR baseline, a certificate for every model, and versioned model files.
//!
//! # Training ([`train`])
//!
//! Data are normalised first (positions by the data radius around the goal, time by the mean
//! demo duration) so the convex programs are well scaled; the model is mapped back to data
//! units at the end (`M_p` is scale-free, `A_k` scales by 1 / duration, `γ_p` likewise).
//! 1. EM on `[x; ẋ]` (subsampled demos) gives the GMM; its input marginal is the gating `h`.
//! 2. With `h` fixed, the substitution `Y_k = M A_k` makes Eq. 17 linear:
//!    `Y_k + Y_kᵀ + γ M ⪯ −ε I`, `M ⪰ I`; the residual `Σ_n ‖Σ_k h_k Y_k (x_n − x*) − M ẋ_n‖²`
//!    is convex, so one SDP gives a globally optimal contracting model and a learned `M_p`.
//! 3. With that `M_p` fixed, the exact Eq. 23 (velocity MSE) is minimised over all `A_k`
//!    under Eq. 17 (a convex QP with PSD cones): the paper-faithful model.
//! 4. Optional trajectory refinement ([`Refine::Trajectory`]): candidate metrics `M_p` (the
//!    SDP one and a grid of shapes around it) each get their optimal Eq. 23 `A_k`; the
//!    candidate whose rollouts from the demo starts best follow the demos (swept area on the
//!    training data) wins. Every candidate is contracting by construction; the chosen one is
//!    still certified.
//! 5. Default ([`Refine::Gradient`]): step 4 chooses K; then, for that K, projected Adam on the
//!    rollout error refines the gating, the `A_k` and a warp `z = φ(x)` ([`crate::warp`], a
//!    composition of additive coupling layers, a diffeomorphism for any weights). Eq. 8 with
//!    Eq. 17 then holds in `z`, which lifts the constant-metric limit the paper names (its
//!    Sect. 6: `(x − x*)ᵀ M_p (x − x*)` must decrease) while every trajectory still converges to
//!    `x*`. Every iterate satisfies Eq. 17 exactly ([`crate::refine`]); the refined model is
//!    kept only if its rollouts follow the demos better, and it is certified like any other.
//!    `warp_layers: 0` keeps Eq. 8 in `x` (refined gating and `A_k` only).
//!
//! `b_k = −A_k x*` enforces Eq. 18 exactly. The joint GMM exposed by [`PositionModel::gmm`]
//! is made consistent with `A_k, b_k` (`μ_ẋ = A_k μ_x + b_k`, `Σ_ẋx = A_k Σ_x`), so the
//! paper's parametrisation `A_k = Σ_ẋx Σ_x⁻¹`, `b_k = μ_ẋ − A_k μ_x` holds.
//!
//! # Certificate ([`certify`])
//!
//! The largest eigenvalue of every `A_kᵀ M_p + M_p A_k + γ_p M_p` (must be ≤ 0), the smallest
//! eigenvalue of `M_p` (must be > 0), the equilibrium residual `max ‖A_k x* + b_k‖`, and RK4
//! rollouts from a ring (d = 2) or sphere (d ≥ 3) of starts at twice the data radius that must
//! all reach the goal. [`train`] never returns a model that fails it
//! ([`LearnerError::PositionCertificate`](crate::LearnerError::PositionCertificate)).
//!
//! ```no_run
//! use learner::{demo, position};
//! use learner::position::VelocityField;
//! use std::path::Path;
//! let files = ["demo_0.csv", "demo_1.csv", "demo_2.csv"]; // t,x,y each
//! let raw = files.iter().map(|f| demo::read_csv(Path::new(f))).collect::<Result<Vec<_>, _>>().unwrap();
//! let set = demo::preprocess(raw).unwrap();
//! let fit = position::train(&set, &position::TrainOptions::default()).unwrap();
//! assert!(fit.certificate.ok);
//! let v = fit.model.velocity(&[-30.0, 10.0]);
//! ```

//!
//! # Layout
//!
//! One idea per file: `model` (the field and its evaluation), `options` (settings),
//! `scaling` (normalised units), `convex` (steps 2–3), `metric_search` (step 4), `gradient`
//! (step 5), `pipeline` ([`train`]: the stages in order, the choice of K), `certificate`,
//! `gmr` (the unconstrained baseline) and `file` (model files in the shared envelope of
//! [`crate::model_file`]). Everything public is re-exported here.

mod certificate;
mod convex;
mod file;
mod gmr;
mod gradient;
mod metric_search;
mod model;
mod options;
mod pipeline;
mod scaling;

pub use certificate::{certify, Certificate};
pub use file::{content_hash, from_json, load, save, to_json};
pub use gmr::{train_gmr, GmrModel};
pub use model::{PositionModel, Rows, VelocityField};
pub use options::{Refine, TrainOptions};
pub use pipeline::{train, TrainReport, AUTO_K};
