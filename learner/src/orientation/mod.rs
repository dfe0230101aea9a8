//! CDSP orientation dynamics (paper Sect. 4, Eqs. 24–44; Algorithm 1 steps 6–8 and 13):
//!
//! ```text
//! ω̇ = Σ_k h_k(z) A_k z,   z = [ω; e],   e = log(q_g ⊗ q̄)   (Eq. 26 with b_k = 0)
//! q̇ = ½ (0, ω) ⊗ q                                        (Eq. 25, ω in the world frame)
//! ```
//!
//! learned from demonstrations `{q, ω, ω̇}` by: EM on `[z; ω̇]` (the shared [`crate::gmm`]),
//! then, with the gating `h_k` fixed, the paper's cost Eq. 44 (the mean squared error of `ω̇`)
//! minimised over `A_k = [A_ω^k  A_q^k]` under linear matrix inequalities solved by clarabel
//! through the shared [`crate::sdp`] builder, alternating with an LMI step on the metric.
//! Rollouts use the exact exponential map `q ← exp(ω h/2) ⊗ q` and never renormalise.
//!
//! # Sign convention
//! `e = log(q_g ⊗ q̄)` is half the world-frame rotation vector from `q` to `q_g`; the rotation
//! angle `θ = 2‖e‖` obeys `θ̇ = −(e/‖e‖)·ω`, i.e. `eᵀė = −½ eᵀω`
//! ([`quat::error_rate`]). So `ω` along `+e` turns toward the goal, and a model that "pulls"
//! toward the goal has `A_q` positive (`sym(A_q) ≻ 0`) and `A_ω` damping (negative).
//!
//! # Why the paper's conditions are not enough, and what is enforced instead
//! Theorem 4 asks for `A_ωᵀM_o + M_oA_ω + γ_oM_o ⪯ 0` (Eq. 28/37), `b_k = 0` and
//! `det A_q ≠ 0`. Its proof treats `e(t)` as an input of the auxiliary `y`-system, whose
//! particular solution `y = 0` is then *not* a solution unless `e ≡ 0`: contraction in `ω`
//! only makes `ω` forget its initial value, not reach zero. A one-component counterexample:
//! `A_ω = −c I`, `A_q = [[1, L], [−L, 1]]` satisfies (37) with `M_o = I` and has
//! `sym(A_q) = I ≻ 0`, yet near the goal `ë + c ė + ½ A_q e = 0` has eigenvalues with real part
//! about `√L/2 − c/2 > 0` for large `L`: it spirals away (test `paper_conditions_are_not_sufficient`).
//! `sym(A_q) ⪰ εI` or `sym(M_oA_q) ⪰ εI` added to (37) do not fix this.
//!
//! This module therefore certifies the coupled `(ω, q)` system with the Lyapunov function
//!
//! ```text
//! V(ω, e) = ωᵀ M_o ω − 2 σ ωᵀe + p ‖e‖²,     [[M_o, −σI], [−σI, κ p I]] ⪰ 0,  σ > 0, κ < 1
//! ```
//!
//! Using the exact kinematics `eᵀė = −½eᵀω` and `−ωᵀė = ½(‖ω_∥‖² + α‖ω_⊥‖²) ≤ ½‖ω‖²`
//! (`α = (θ/2)cot(θ/2) ≤ 1`), one gets `V̇ ≤ xᵀ S(h) x` with `x = [ω; e]`, where `S` is affine
//! in `A = Σ_k h_k A_k`:
//!
//! ```text
//! S_k = [[ A_ωᵀM_o + M_oA_ω + σI ,  M_oA_q − σA_ωᵀ − (p/2) I ],
//!        [        ·               ,  −σ (A_q + A_qᵀ)           ]]
//! ```
//!
//! **Certificate:** `S_k ⪯ −εI` for every `k` (a convex LMI in `A_k` for fixed `M_o, σ, p`,
//! and in `M_o, p` for fixed `A_k`). Since the `h_k` are convex weights, `V̇ ≤ −ε(‖ω‖² + ‖e‖²)`
//! wherever `e` is continuous, i.e. away from the single point `q_g ⊗ q̄ = −1` (a full turn).
//! `V` is positive definite and, by the κ-condition, every point with `‖e‖ = π` has
//! `V ≥ V* = π² p (1 − κ)`; so every start with `V(x₀) < V*` converges exponentially to
//! `ω = 0, q = q_g` — in particular every start at rest with an error of up to 180°
//! (`V = p‖e‖² ≤ p π²/4`) when `κ < 3/4`. The certificate implies the paper's conditions: the
//! `(1,1)` block gives Eq. 37 with `γ_o = (σ+ε)/λ_max(M_o) > 0`, the `(2,2)` block gives
//! `sym(A_q) ≻ 0`, hence `det A_q ≠ 0` (Eq. 39). After training, [`OrientationCertificate`]
//! recomputes every eigenvalue in f64 and rolls out from random far orientations and
//! velocities; a model failing any check is an error, never a result.
//!
//! # A settling time, not only convergence
//! Convergence alone can be arbitrarily slow: a model fitted to the lab's pouring
//! demonstrations of one seed crept over its last degrees at 0.1–0.4°/s. With a [`Settling`]
//! requirement (`OrientationOptions::settling`; the lab's trainer asks for 5° at rest to within
//! 1° in 4 s, [`Settling::default`]) every component also gets a decay-rate floor
//!
//! ```text
//! S_k + 2 r P ⪯ −εI,   P = [[M_o, −σI], [−σI, p I]]   (V = xᵀPx)
//! ```
//!
//! (affine in `A_k`, `p` for fixed `M_o`, and in `M_o`, `p` for fixed `A_k`), so
//! `V̇ ≤ −2rV` and, from rest (`V = p‖e₀‖²`) with `V ≥ (p − σ²λ_max(M_o⁻¹))‖e‖² ≥ (1−κ)p‖e‖²`,
//! the angle obeys `θ(t) ≤ θ₀ e^{−rt} √(p / (p − σ²λ_max(M_o⁻¹)))`. Training asks for
//! `r = (ln(θ₀/θ₁) + ½ ln(1/(1−κ))) / T` ([`Settling::required_rate`]; 0.553/s for 5° → 1° in
//! 4 s with `κ = 0.7`); the certificate recomputes the largest rate the `S_k` allow, the bound it
//! gives with the model's own `p`, `M_o`, and six rollouts from 5° at rest, and fails the model
//! if either exceeds `T`. The alternation starts from an isotropic model and metric that meet the
//! floor for any `r` (`Isotropic::certified` in `train`), so the programs are feasible whatever
//! the demonstrations. The floor holds everywhere, so it also forbids a demonstration's pause at
//! rest far from the goal (pouring's bottle held upright before the tilt): there the fit gives
//! way (see docs/lab.md for what that costs in reproduction accuracy).
//!
//! Units: training works in time scaled by the mean demo duration `τ` (`ω' = τω`,
//! `ω̇' = τ²ω̇`), so the solver sees unit-sized numbers; the model stores original units.
//!
//! ```no_run
//! use learner::orientation::{train, OrientationOptions};
//! use learner::orientation_demo::OrientationDemo;
//! use learner::quat;
//! use nalgebra::Vector3;
//! // a minimum-jerk turn of 1.2 rad about z in 1 s
//! let times: Vec<f64> = (0..201).map(|i| i as f64 * 0.005).collect();
//! let s = |t: f64| t * t * t * (10.0 + t * (-15.0 + 6.0 * t));
//! let qs: Vec<_> = times.iter().map(|&t| quat::exp(&Vector3::new(0.0, 0.0, 0.6 * s(t)))).collect();
//! let (demo, _warnings) = OrientationDemo::from_quaternions("turn", &times, &qs).unwrap();
//! let model = train(std::slice::from_ref(&demo), &OrientationOptions::default()).unwrap();
//! assert!(model.certificate.ok);
//! let rep = model.rollout(&demo.q[0], &demo.omega[0], &demo.goal(), &demo.times);
//! assert!((rep.q.last().unwrap().norm() - 1.0).abs() < 1e-12);
//! ```
//!
//! # Layout
//!
//! One idea per file: `options` (settings, the settling requirement), `model` (the dynamics, rollouts and the Lyapunov
//! function), `train` ([`train`]: data rows, EM, the alternation, back to original units),
//! `lmi` (the A-step and the metric step, the convex programs of the certificate's LMIs),
//! `refine` (Gauss–Newton on the reproduction error under the same LMIs), `certificate`
//! ([`OrientationModel::check`]) and `file` (JSON). Everything public is re-exported here.

mod certificate;
mod file;
mod lmi;
mod model;
mod options;
mod refine;
mod train;

pub use certificate::{OrientationCertificate, CERT_NORM_TOLERANCE};
pub use file::{FORMAT, VERSION};
pub use model::{ConvergenceRun, OrientationModel};
pub use options::{CertificateOptions, OrientationOptions, Settling};
pub use train::{train, train_unchecked};
