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
//! Units: training works in time scaled by the mean demo duration `τ` (`ω' = τω`,
//! `ω̇' = τ²ω̇`), so the solver sees unit-sized numbers; the model stores original units.
//!
//! ```no_run
//! use learner::orientation::{train, OrientationOptions};
//! use learner::synthetic::{generate, SyntheticConfig};
//! let demo = generate(&SyntheticConfig { n: 1, ..Default::default() }).unwrap().remove(0);
//! let model = train(std::slice::from_ref(&demo), &OrientationOptions::default()).unwrap();
//! assert!(model.certificate.ok);
//! let rep = model.rollout(&demo.q[0], &demo.omega[0], &demo.goal(), &demo.times);
//! assert!((rep.q.last().unwrap().norm() - 1.0).abs() < 1e-12);
//! ```

use crate::error::{LearnerError, Result};
use crate::gmm::{fit_em, EmOptions, Gating, Gmm};
use crate::orientation_demo::{OrientationDemo, OrientationTrajectory};
use crate::quat::{self, Quat};
use crate::sdp::{max_eig, min_eig, LinExpr, MatVar, SdpBuilder, SdpSettings, SymExpr, Var};
use nalgebra::{DMatrix, DVector, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Format tag of a serialised orientation model.
pub const FORMAT: &str = "cdsp-orientation";
/// Version of the serialised orientation model.
pub const VERSION: u32 = 1;

/// Settings of [`train`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrientationOptions {
    /// Number of Gaussians `K_o` (the paper's Sect. 5.2 uses 9).
    pub k: usize,
    /// EM restarts (k-means++ starts).
    pub em_restarts: usize,
    /// EM iteration limit.
    pub em_max_iter: usize,
    /// EM sees every `em_stride`-th sample (the fit and refinement see all of them).
    pub em_stride: usize,
    /// EM covariance regularisation (relative to each dimension's variance).
    pub em_reg: f64,
    /// Seed of every random choice (EM, certificate starts).
    pub seed: u64,
    /// Margin `ε` of `S_k ⪯ −εI`, in scaled units.
    pub epsilon: f64,
    /// `κ < 3/4` of the positivity condition (sets the certified basin, see module docs).
    pub kappa: f64,
    /// Alternations between the `A`-step and the metric step.
    pub alternations: usize,
    /// Ridge toward a nominal isotropic model, relative to the data term (directions of `z`
    /// the demos never visit are otherwise undetermined).
    pub prox: f64,
    /// Gauss–Newton iterations refining the `A_k` on the reproduction error of the demos
    /// (0 = the paper's Eq. 44 fit only). Every iterate satisfies the same LMIs.
    pub refine_iterations: usize,
    /// Enforce the contraction LMIs (always, except in ablation studies: without them the
    /// fit is plain least squares and the certificate usually fails).
    pub lmi: bool,
    /// Certificate rollouts.
    pub certificate: CertificateOptions,
}

impl Default for OrientationOptions {
    fn default() -> Self {
        OrientationOptions {
            k: 9,
            em_restarts: 1,
            em_max_iter: 60,
            em_stride: 2,
            em_reg: 1e-4,
            seed: 7,
            epsilon: 1e-3,
            kappa: 0.7,
            alternations: 2,
            prox: 1e-6,
            lmi: true,
            refine_iterations: 3,
            certificate: CertificateOptions::default(),
        }
    }
}

/// Largest `|‖q‖ − 1|` the certificate accepts over its rollouts. They run 60 mean demo durations
/// from up to 48 starts (tens of thousands of exact steps), so rounding accumulates past the
/// 1e-12 that a demo-length reproduction keeps; 1e-10 still proves the exponential-map integrator
/// never leaves S³ in any meaningful sense.
pub const CERT_NORM_TOLERANCE: f64 = 1e-10;

/// Settings of the rollout part of the certificate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CertificateOptions {
    /// Random starts (a quarter of them with errors between 170° and 179.9°).
    pub starts: usize,
    /// Largest initial error, degrees (< 180: at exactly 180° the goal's sign is ambiguous).
    pub max_angle_deg: f64,
    /// Initial angular velocities uniform in a ball of this radius × the demos' peak speed.
    pub omega_scale: f64,
    /// Horizon, in units of the mean demo duration.
    pub horizon: f64,
    /// Converged when the rotation angle to the goal is below this (rad) and
    /// `‖ω‖ τ` below it too.
    pub tol_rad: f64,
}

impl Default for CertificateOptions {
    fn default() -> Self {
        CertificateOptions {
            starts: 48,
            max_angle_deg: 179.9,
            omega_scale: 1.0,
            horizon: 60.0,
            tol_rad: 1e-3,
        }
    }
}

/// The checks a trained orientation model passed (or failed), in original units.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrientationCertificate {
    /// `λ_max(S_k)` of the coupled Lyapunov LMI, every `k` (must be < 0).
    pub lmi_max_eig: Vec<f64>,
    /// The paper's Eq. 37 with the reported `γ_o`: `λ_max(A_ωᵀM_o + M_oA_ω + γ_oM_o)` per `k`.
    pub paper_lmi_max_eig: Vec<f64>,
    /// `γ_o` (half the largest value for which Eq. 37 holds for every `k`).
    pub gamma_o: f64,
    /// `λ_min(M_o)` (must be > 0).
    pub m_o_min_eig: f64,
    /// `λ_min([[M_o, −σI], [−σI, κ p I]])` (must be ≥ 0).
    pub lyapunov_min_eig: f64,
    /// `λ_min(sym(A_q^k))` per `k` (> 0 implies `A_q^k` non-singular, Eq. 39).
    pub a_q_sym_min_eig: Vec<f64>,
    /// `det A_q^k` per `k`.
    pub a_q_det: Vec<f64>,
    /// `V* = π² p (1 − κ)`: starts with `V < V*` are certified to converge.
    pub basin_level: f64,
    /// Rollouts tried.
    pub starts_total: usize,
    /// Rollouts that reached the goal at rest.
    pub starts_converged: usize,
    /// Rollouts whose start lies in the certified basin `V < V*`.
    pub starts_in_basin: usize,
    /// Largest initial error among the starts, degrees.
    pub max_start_angle_deg: f64,
    /// Largest final rotation angle to the goal over the starts, rad.
    pub max_final_angle_rad: f64,
    /// Largest `|‖q‖ − 1|` seen in the certificate rollouts.
    pub max_norm_deviation: f64,
    /// Every check passed.
    pub ok: bool,
}

/// A trained CDSP orientation model (original units).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct OrientationModel {
    /// [`FORMAT`].
    pub format: String,
    /// [`VERSION`].
    pub version: u32,
    /// The GMM on `[ω; e; ω̇]` (9-D), consistent with `A_k` and `b_k = 0`:
    /// `μ_ω̇ = A_k μ_z`, `Σ_ω̇z = A_k Σ_z` (so the paper's `A_k = Σ_ω̇z Σ_z⁻¹`).
    pub gmm: Gmm,
    /// `A_o^k = [A_ω^k  A_q^k]` (3 × 6).
    pub a: Vec<DMatrix<f64>>,
    /// The contraction metric `M_o` (3 × 3).
    pub m_o: DMatrix<f64>,
    /// `σ` of the Lyapunov function.
    pub sigma: f64,
    /// `p` of the Lyapunov function.
    pub p: f64,
    /// `κ` used in the positivity condition.
    pub kappa: f64,
    /// Time scale `τ` used in training (mean demo duration), s.
    pub time_scale: f64,
    /// Peak demo angular speed, rad/s (scales the certificate's initial velocities).
    pub peak_speed: f64,
    /// The goal of the training demos (rollouts may be given another).
    pub q_g: Quat,
    /// Training cost Eq. 44 (mean of ½‖ω̂̇ − ω̇‖², rad²/s⁴) of the final model.
    pub cost: f64,
    /// Eq. 44 at the end of the paper's fit, before the trajectory refinement.
    pub eq44_cost: f64,
    /// The certificate computed after training.
    pub certificate: OrientationCertificate,
    #[serde(skip)]
    gating: Option<Gating>,
}

/// Learn an orientation model from demonstrations (each with its own goal: the dynamics are
/// expressed relative to the goal). Fails with a clear error on bad settings or data, and with
/// [`LearnerError::Certificate`] if the trained model does not pass its certificate.
pub fn train(demos: &[OrientationDemo], opts: &OrientationOptions) -> Result<OrientationModel> {
    let model = train_unchecked(demos, opts)?;
    if !model.certificate.ok {
        return Err(LearnerError::Certificate { what: model.certificate_summary() });
    }
    Ok(model)
}

/// As [`train`], but returns the model even when its certificate fails (for ablations and
/// diagnostics: check `model.certificate.ok` before using it).
pub fn train_unchecked(demos: &[OrientationDemo], opts: &OrientationOptions) -> Result<OrientationModel> {
    check_options(opts)?;
    if demos.is_empty() {
        return Err(LearnerError::InvalidData { what: "orientation training: no demonstrations".into() });
    }
    for (i, d) in demos.iter().enumerate() {
        if d.len() < 3
            || d.q.len() != d.omega.len()
            || d.q.len() != d.omega_dot.len()
            || d.times.len() != d.q.len()
        {
            return Err(LearnerError::InvalidData {
                what: format!(
                    "orientation demo {i}: inconsistent lengths (use OrientationDemo::from_quaternions)"
                ),
            });
        }
    }
    let tau = demos.iter().map(|d| d.duration()).sum::<f64>() / demos.len() as f64;
    let peak_speed = demos.iter().flat_map(|d| d.omega.iter().map(|w| w.norm())).fold(0.0, f64::max);

    // Scaled data rows [ω'; e; ω̇'] (ω' = τω, ω̇' = τ²ω̇).
    let n: usize = demos.iter().map(|d| d.len()).sum();
    let mut data = DMatrix::zeros(n, 9);
    let mut r = 0;
    for d in demos {
        let g = d.goal();
        for t in 0..d.len() {
            // The forward differences put ω_t at the middle of [t, t+1] and ω̇_t at t+1; fit
            // all three at the middle so the model does not learn a half-sample lag.
            let (e, wd) = if t + 1 < d.len() {
                let dt = d.times[t + 1] - d.times[t];
                let q_mid = quat::step(&d.q[t], &d.omega[t], 0.5 * dt);
                let wd = if t > 0 { (d.omega_dot[t - 1] + d.omega_dot[t]) * 0.5 } else { d.omega_dot[t] };
                (quat::error(&g, &q_mid), wd)
            } else {
                (quat::error(&g, &d.q[t]), d.omega_dot[t])
            };
            for c in 0..3 {
                data[(r, c)] = tau * d.omega[t][c];
                data[(r, 3 + c)] = e[c];
                data[(r, 6 + c)] = tau * tau * wd[c];
            }
            r += 1;
        }
    }
    let stride = opts.em_stride.max(1);
    let em_rows: Vec<usize> = (0..n).step_by(stride).collect();
    let em_data = DMatrix::from_fn(em_rows.len(), 9, |i, c| data[(em_rows[i], c)]);
    let em = fit_em(
        &em_data,
        &EmOptions {
            k: opts.k,
            restarts: opts.em_restarts,
            max_iter: opts.em_max_iter,
            tol: 1e-7,
            reg: opts.em_reg,
            seed: opts.seed,
        },
    )
    .map_err(|e| match e {
        LearnerError::InvalidData { what } => LearnerError::InvalidData {
            what: format!("orientation GMM on [ω; e; ω̇] ({n} samples): {what}"),
        },
        other => other,
    })?;
    let gating = em.gmm.gating(0..6)?;
    let k = opts.k;
    let mut h = vec![0.0; k];
    let hs: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            let z: Vec<f64> = (0..6).map(|c| data[(i, c)]).collect();
            gating.weights_into(&z, &mut h);
            h.clone()
        })
        .collect();

    // Nominal isotropic model ω̇' = −c ω' + b e fitted by least squares, made feasible; the
    // ridge pulls unvisited directions of every A_k toward it.
    let (c0, b0) = nominal_gains(&data);
    let mut m = DMatrix::<f64>::identity(3, 3);
    let mut a_nom = DMatrix::zeros(3, 6);
    for i in 0..3 {
        a_nom[(i, i)] = -c0;
        a_nom[(i, 3 + i)] = b0;
    }
    // Initial feasible point for the alternation (every A_k = nominal).
    let mut a: Vec<DMatrix<f64>> = vec![a_nom.clone(); k];
    let mut cost = ls_cost(&data, &hs, &a);
    let mut p = 2.0 * (b0 + c0);
    let settings = SdpSettings::default();
    for _ in 0..opts.alternations {
        match a_step(&data, &hs, &m, &a_nom, opts) {
            Ok((a_new, p_new)) => {
                let c_new = ls_cost(&data, &hs, &a_new);
                if c_new <= cost {
                    a = a_new;
                    p = p_new;
                    cost = c_new;
                }
            }
            Err(e) => {
                if cost.is_finite() && a.iter().all(|x| x == &a_nom) {
                    return Err(e);
                }
                break;
            }
        }
        match metric_step(&a, opts, &settings) {
            Ok((m_new, p_new)) => {
                m = m_new;
                p = p_new;
            }
            Err(_) => break,
        }
    }

    let eq44_cost = cost;
    if opts.refine_iterations > 0 && opts.lmi {
        let (a_ref, p_ref) = refine(demos, &gating, &a, p, &m, tau, opts)?;
        a = a_ref;
        p = p_ref;
        cost = ls_cost(&data, &hs, &a);
    }
    // Back to original units: A_ω = A'_ω/τ, A_q = A'_q/τ²; V in original units has
    // M_o = τ²M, σ = τ, p unchanged.
    let a_orig: Vec<DMatrix<f64>> = a
        .iter()
        .map(|ak| {
            let mut o = ak.clone();
            for i in 0..3 {
                for j in 0..3 {
                    o[(i, j)] /= tau;
                    o[(i, 3 + j)] /= tau * tau;
                }
            }
            o
        })
        .collect();
    let m_o = &m * (tau * tau);
    let gmm = consistent_gmm(&em.gmm, &a, tau)?;
    let mut model = OrientationModel {
        format: FORMAT.into(),
        version: VERSION,
        gmm,
        a: a_orig,
        m_o,
        sigma: tau,
        p,
        kappa: opts.kappa,
        time_scale: tau,
        peak_speed,
        q_g: demos[0].goal(),
        cost: cost / (tau.powi(4)),
        eq44_cost: eq44_cost / (tau.powi(4)),
        certificate: empty_certificate(),
        gating: None,
    };
    model.rebuild()?;
    model.certificate = model.check(&opts.certificate, opts.seed);
    Ok(model)
}

fn check_options(o: &OrientationOptions) -> Result<()> {
    let bad = |what: String| Err(LearnerError::InvalidSetting { what });
    if o.k == 0 {
        return bad("orientation: k must be at least 1".into());
    }
    if !(o.kappa > 0.0 && o.kappa < 0.75) {
        return bad(format!(
            "orientation: kappa = {} must be in (0, 0.75) for 180° starts to be certified",
            o.kappa
        ));
    }
    if !(o.epsilon > 0.0 && o.epsilon.is_finite()) {
        return bad(format!("orientation: epsilon = {} must be positive", o.epsilon));
    }
    if !(o.prox >= 0.0) {
        return bad(format!("orientation: prox = {} must be >= 0", o.prox));
    }
    if o.certificate.starts == 0
        || !(o.certificate.max_angle_deg > 0.0 && o.certificate.max_angle_deg < 180.0)
    {
        return bad("orientation certificate: need starts >= 1 and 0 < max_angle_deg < 180".into());
    }
    Ok(())
}

/// Least-squares `ω̇' ≈ −c ω' + b e` over all samples and axes, then pushed into the
/// feasible region of the isotropic certificate (`c > ½`, `b > 0` with `M = I`, `p = 2(b+c)`).
fn nominal_gains(data: &DMatrix<f64>) -> (f64, f64) {
    let (mut sww, mut swe, mut see, mut swy, mut sey) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for i in 0..data.nrows() {
        for c in 0..3 {
            let (w, e, y) = (data[(i, c)], data[(i, 3 + c)], data[(i, 6 + c)]);
            sww += w * w;
            swe += w * e;
            see += e * e;
            swy += w * y;
            sey += e * y;
        }
    }
    let det = sww * see - swe * swe;
    let (mut c, mut b) = if det.abs() > 1e-12 * (sww * see).max(1e-300) {
        // y ≈ -c w + b e
        let aw = (swy * see - sey * swe) / det;
        let ae = (sey * sww - swy * swe) / det;
        (-aw, ae)
    } else {
        (1.0, 1.0)
    };
    if !(c.is_finite()) || c < 1.0 {
        c = 1.0;
    }
    if !(b.is_finite()) || b < 0.5 {
        b = 0.5;
    }
    (c, b)
}

/// Rollout in scaled units (`t' = t/τ`, `ω' = τω`) with flat `A_k` (row-major 3 × 6).
fn rollout_scaled(
    gating: &Gating,
    a: &[[f64; 18]],
    q0: &Quat,
    w0: &Vector3<f64>,
    q_g: &Quat,
    times: &[f64],
    hmax: f64,
) -> Vec<Quat> {
    let k = a.len();
    let mut h = vec![0.0; k];
    let mut f = |w: &Vector3<f64>, q: &Quat| -> Vector3<f64> {
        let e = quat::error(q_g, q);
        let z = [w.x, w.y, w.z, e.x, e.y, e.z];
        gating.weights_into(&z, &mut h);
        let mut out = Vector3::zeros();
        for kk in 0..k {
            if h[kk] == 0.0 {
                continue;
            }
            let ak = &a[kk];
            for r in 0..3 {
                let mut s = 0.0;
                for c in 0..6 {
                    s += ak[6 * r + c] * z[c];
                }
                out[r] += h[kk] * s;
            }
        }
        out
    };
    let mut q = *q0;
    let mut w = *w0;
    let mut out = Vec::with_capacity(times.len());
    for i in 0..times.len() {
        out.push(q);
        if i + 1 == times.len() {
            break;
        }
        let dt = times[i + 1] - times[i];
        let sub = (dt / hmax).ceil().max(1.0) as usize;
        let hs = dt / sub as f64;
        for _ in 0..sub {
            let k1 = f(&w, &q);
            let w_mid = w + k1 * (0.5 * hs);
            let q_mid = quat::step(&q, &w, 0.5 * hs);
            let k2 = f(&w_mid, &q_mid);
            let w_new = w + k2 * hs;
            q = quat::step(&q, &((w + w_new) * 0.5), hs);
            w = w_new;
        }
    }
    out
}

fn flat(a: &[DMatrix<f64>]) -> Vec<[f64; 18]> {
    a.iter()
        .map(|ak| {
            let mut f = [0.0; 18];
            for r in 0..3 {
                for c in 0..6 {
                    f[6 * r + c] = ak[(r, c)];
                }
            }
            f
        })
        .collect()
}

fn spectral_step(a: &[DMatrix<f64>]) -> f64 {
    let mut rho: f64 = 1e-12;
    for ak in a {
        let mut f = DMatrix::zeros(6, 6);
        f.slice_mut((0, 0), (3, 6)).copy_from(ak);
        for i in 0..3 {
            f[(3 + i, i)] = -0.5;
        }
        for v in f.complex_eigenvalues().iter() {
            rho = rho.max(v.re.hypot(v.im));
        }
    }
    0.2 / rho
}

/// Residuals `log(q_demo ⊗ q̄_rollout)` at every `stride`-th sample of every demo.
fn reproduction_residuals(
    demos: &[OrientationDemo],
    gating: &Gating,
    a: &[[f64; 18]],
    tau: f64,
    stride: usize,
    hmax: f64,
) -> Vec<f64> {
    let mut r = Vec::new();
    for d in demos {
        let idx: Vec<usize> = (0..d.len()).step_by(stride).collect();
        let times: Vec<f64> = idx.iter().map(|&i| (d.times[i] - d.times[0]) / tau).collect();
        let qs = rollout_scaled(gating, a, &d.q[0], &(d.omega[0] * tau), &d.goal(), &times, hmax);
        for (j, &i) in idx.iter().enumerate() {
            let e = (d.q[i] * qs[j].conj()).log();
            r.extend_from_slice(e.as_slice());
        }
    }
    r
}

/// Levenberg–Marquardt on the reproduction error with the LMIs of the A-step as hard
/// constraints (metric fixed): each step is one convex program, every iterate is certified.
fn refine(
    demos: &[OrientationDemo],
    gating: &Gating,
    a0: &[DMatrix<f64>],
    p0: f64,
    m: &DMatrix<f64>,
    tau: f64,
    opts: &OrientationOptions,
) -> Result<(Vec<DMatrix<f64>>, f64)> {
    let k = a0.len();
    let samples = demos.iter().map(|d| d.len()).max().unwrap_or(1);
    let stride = (samples / 100).max(1);
    let mut a = a0.to_vec();
    let mut p = p0;
    let mut hmax = spectral_step(&a);
    let mut r = reproduction_residuals(demos, gating, &flat(&a), tau, stride, hmax);
    let mut err = r.iter().map(|x| x * x).sum::<f64>();
    let mut mu = 1e-3;
    for _ in 0..opts.refine_iterations {
        // Jacobian of the residuals w.r.t. the 18K entries of A, by forward differences
        let base = flat(&a);
        let nres = r.len();
        let nv = 18 * k;
        let mut jac = vec![0.0; nres * nv];
        for kk in 0..k {
            for j in 0..18 {
                let mut pert = base.clone();
                let delta = 1e-6 * (1.0 + base[kk][j].abs());
                pert[kk][j] += delta;
                let rp = reproduction_residuals(demos, gating, &pert, tau, stride, hmax);
                let col = 18 * kk + j;
                for i in 0..nres {
                    jac[i * nv + col] = (rp[i] - r[i]) / delta;
                }
            }
        }
        let mut accepted = false;
        for _ in 0..4 {
            let mut b = SdpBuilder::new();
            let avars: Vec<MatVar> = (0..k).map(|_| b.matrix_var(3, 6)).collect();
            let pv = b.scalar_var();
            // variable order: A_k row-major entries, matching `flat`
            let vars: Vec<Var> = (0..k)
                .flat_map(|kk| (0..3).flat_map(move |r| (0..6).map(move |c| (kk, r, c))))
                .map(|(kk, r, c)| avars[kk].var(r, c).unwrap())
                .collect();
            let theta: Vec<f64> = base.iter().flat_map(|x| x.iter().copied()).collect();
            let mut jtj_trace = 0.0;
            for i in 0..nres {
                let row = &jac[i * nv..(i + 1) * nv];
                let target = row.iter().zip(&theta).map(|(j, t)| j * t).sum::<f64>() - r[i];
                jtj_trace += row.iter().map(|x| x * x).sum::<f64>();
                b.add_ls_row_dense(&vars, row, target, 1.0);
            }
            b.add_prox(&vars, &theta, (mu * jtj_trace / nv as f64).max(1e-12));
            for av in &avars {
                let mut s = s_of_a(av, pv, m);
                s.add_identity(opts.epsilon);
                b.add_nsd(s);
            }
            let m_inv_max = 1.0 / min_eig(m);
            let mut e = LinExpr::var(pv, opts.kappa);
            e.constant = -m_inv_max * (1.0 + 1e-6);
            b.add_nonneg(e);
            let sol = match b.solve(&SdpSettings::default()) {
                Ok(s) => s,
                Err(_) => {
                    mu *= 10.0;
                    continue;
                }
            };
            let a_new: Vec<DMatrix<f64>> = avars.iter().map(|av| sol.mat(av)).collect();
            let h_new = spectral_step(&a_new);
            let r_new = reproduction_residuals(demos, gating, &flat(&a_new), tau, stride, h_new);
            let err_new = r_new.iter().map(|x| x * x).sum::<f64>();
            if err_new < err {
                a = a_new;
                p = sol.value(&LinExpr::var(pv, 1.0));
                r = r_new;
                err = err_new;
                hmax = h_new;
                mu = (mu * 0.3).max(1e-7);
                accepted = true;
                break;
            }
            mu *= 10.0;
        }
        if !accepted {
            break;
        }
    }
    Ok((a, p))
}

fn ls_cost(data: &DMatrix<f64>, hs: &[Vec<f64>], a: &[DMatrix<f64>]) -> f64 {
    let n = data.nrows();
    let mut s = 0.0;
    for i in 0..n {
        let z = DVector::from_iterator(6, (0..6).map(|c| data[(i, c)]));
        let mut y = DVector::zeros(3);
        for (kk, ak) in a.iter().enumerate() {
            y += (ak * &z) * hs[i][kk];
        }
        for c in 0..3 {
            s += 0.5 * (y[c] - data[(i, 6 + c)]).powi(2);
        }
    }
    s / n as f64
}

/// `S_k` as an affine expression of `A_k` (variables) and `p` (variable), `M` and `σ = 1` fixed.
fn s_of_a(ak: &MatVar, p: Var, m: &DMatrix<f64>) -> SymExpr {
    SymExpr::from_fn(6, |r, c| {
        let mut e = LinExpr::default();
        if c < 3 {
            // S11 = M Aω + Aωᵀ M + I
            for l in 0..3 {
                e.add_term(ak.var(l, c).unwrap(), m[(r, l)]);
                e.add_term(ak.var(l, r).unwrap(), m[(l, c)]);
            }
            if r == c {
                e.constant += 1.0;
            }
        } else if r < 3 {
            // S12 = M Aq − Aωᵀ − (p/2) I
            let j = c - 3;
            for l in 0..3 {
                e.add_term(ak.var(l, 3 + j).unwrap(), m[(r, l)]);
            }
            e.add_term(ak.var(j, r).unwrap(), -1.0);
            if r == j {
                e.add_term(p, -0.5);
            }
        } else {
            // S22 = −(Aq + Aqᵀ)
            let (i, j) = (r - 3, c - 3);
            e.add_term(ak.var(i, 3 + j).unwrap(), -1.0);
            e.add_term(ak.var(j, 3 + i).unwrap(), -1.0);
        }
        e
    })
}

/// The A-step: Eq. 44 over `A_k` and `p` with the metric `M` fixed (scaled units, σ = 1).
fn a_step(
    data: &DMatrix<f64>,
    hs: &[Vec<f64>],
    m: &DMatrix<f64>,
    a_nom: &DMatrix<f64>,
    opts: &OrientationOptions,
) -> Result<(Vec<DMatrix<f64>>, f64)> {
    let k = hs[0].len();
    let n = data.nrows();
    let mut b = SdpBuilder::new();
    let avars: Vec<MatVar> = (0..k).map(|_| b.matrix_var(3, 6)).collect();
    let p = b.scalar_var();
    let w = 1.0 / n as f64;
    let mut gram_trace = 0.0;
    for i in 0..n {
        for r in 0..3 {
            let mut vars = Vec::with_capacity(6 * k);
            let mut coefs = Vec::with_capacity(6 * k);
            for kk in 0..k {
                let hk = hs[i][kk];
                if hk < 1e-12 {
                    continue;
                }
                for c in 0..6 {
                    vars.push(avars[kk].var(r, c).unwrap());
                    coefs.push(hk * data[(i, c)]);
                }
            }
            gram_trace += w * coefs.iter().map(|x| x * x).sum::<f64>();
            b.add_ls_row_dense(&vars, &coefs, data[(i, 6 + r)], w);
        }
    }
    let nv = (18 * k) as f64;
    let lambda = opts.prox * gram_trace / nv;
    for av in &avars {
        let vars = av.free_vars();
        // free_vars is column-major, like a_nom's storage
        let center: Vec<f64> = a_nom.iter().copied().collect();
        b.add_prox(&vars, &center, lambda.max(1e-12));
    }
    for av in avars.iter().filter(|_| opts.lmi) {
        let mut s = s_of_a(av, p, m);
        s.add_identity(opts.epsilon);
        b.add_nsd(s);
    }
    // κ p ≥ λ_max(M⁻¹) (+ margin): the positivity / basin condition with M fixed
    let m_inv_max = 1.0 / min_eig(m);
    let mut e = LinExpr::var(p, opts.kappa);
    e.constant = -m_inv_max * (1.0 + 1e-6);
    b.add_nonneg(e);
    let sol = b.solve(&SdpSettings::default())?;
    let a: Vec<DMatrix<f64>> = avars.iter().map(|av| sol.mat(av)).collect();
    let p_val = sol.value(&LinExpr::var(p, 1.0));
    Ok((a, p_val))
}

/// The metric step: with `A_k` fixed, the `M ≻ 0`, `p` that maximise the margin of every
/// `S_k` (bounded so the program is compact). Keeps the current `A_k` feasible with room to
/// move in the next A-step.
fn metric_step(
    a: &[DMatrix<f64>],
    opts: &OrientationOptions,
    settings: &SdpSettings,
) -> Result<(DMatrix<f64>, f64)> {
    let mut b = SdpBuilder::new();
    let m = b.sym_var(3);
    let p = b.scalar_var();
    let t = b.scalar_var();
    for ak in a {
        let s = SymExpr::from_fn(6, |r, c| {
            let mut e = LinExpr::default();
            if c < 3 {
                for l in 0..3 {
                    // (M Aω)_{rc} = Σ_l M_{rl} Aω_{lc};  (Aωᵀ M)_{rc} = Σ_l Aω_{lr} M_{lc}
                    e.add_term(m.var(r, l), ak[(l, c)]);
                    e.add_term(m.var(l, c), ak[(l, r)]);
                }
                if r == c {
                    e.constant += 1.0 + opts.epsilon;
                    e.add_term(t, 1.0);
                }
            } else if r < 3 {
                let j = c - 3;
                for l in 0..3 {
                    e.add_term(m.var(r, l), ak[(l, 3 + j)]);
                }
                e.constant -= ak[(j, r)];
                if r == j {
                    e.add_term(p, -0.5);
                }
            } else {
                let (i, j) = (r - 3, c - 3);
                e.constant -= ak[(i, 3 + j)] + ak[(j, 3 + i)];
                if i == j {
                    e.constant += opts.epsilon;
                }
            }
            e
        });
        b.add_nsd(s);
    }
    // [[M, −I], [−I, κ p I]] ⪰ 0
    let pos = SymExpr::from_fn(6, |r, c| {
        if c < 3 {
            m.entry(r, c)
        } else if r < 3 {
            LinExpr::constant(if r == c - 3 { -1.0 } else { 0.0 })
        } else if r == c {
            LinExpr::var(p, opts.kappa)
        } else {
            LinExpr::default()
        }
    });
    b.add_psd(pos);
    // bounds: M ⪯ 1e3 I, p ≤ 1e4, t ≤ 1 (margins beyond 1 buy nothing)
    let mut upper = SymExpr::from_sym(&m).negated();
    upper.add_identity(1e3);
    b.add_psd(upper);
    b.add_nonneg(LinExpr { constant: 1e4, terms: vec![(p, -1.0)] });
    b.add_nonneg(LinExpr { constant: 1.0, terms: vec![(t, -1.0)] });
    b.add_linear_cost(&LinExpr::var(t, -1.0));
    let sol = b.solve(settings)?;
    let t_val = sol.value(&LinExpr::var(t, 1.0));
    if t_val < 0.0 {
        return Err(LearnerError::Solver {
            what: format!(
                "orientation metric step: no metric keeps the current A_k feasible (margin {t_val:e})"
            ),
        });
    }
    Ok((sol.sym(&m), sol.value(&LinExpr::var(p, 1.0))))
}

/// A GMM on `[ω; e; ω̇]` in original units whose regression is exactly `A_k z` (`b_k = 0`).
fn consistent_gmm(g: &Gmm, a_scaled: &[DMatrix<f64>], tau: f64) -> Result<Gmm> {
    // scaling of the 9 coordinates from scaled to original units
    let s: Vec<f64> = (0..9)
        .map(|i| {
            if i < 3 {
                1.0 / tau
            } else if i < 6 {
                1.0
            } else {
                1.0 / (tau * tau)
            }
        })
        .collect();
    let mut means = Vec::new();
    let mut covs = Vec::new();
    for (kk, ak) in a_scaled.iter().enumerate() {
        let mu = &g.means[kk];
        let cov = &g.covs[kk];
        let mu_z = mu.rows(0, 6).into_owned();
        let s_z = cov.slice((0, 0), (6, 6)).into_owned();
        // conditional covariance of ω̇ given z from EM, kept as the residual
        let s_yz = cov.slice((6, 0), (3, 6)).into_owned();
        let s_yy = cov.slice((6, 6), (3, 3)).into_owned();
        let s_z_inv = s_z.clone().try_inverse().ok_or_else(|| LearnerError::InvalidData {
            what: format!("orientation GMM component {kk}: Σ_z is singular"),
        })?;
        let mut resid = &s_yy - &s_yz * &s_z_inv * s_yz.transpose();
        resid = (&resid + resid.transpose()) * 0.5;
        let floor = 1e-9 * (1.0 + s_yy.trace());
        for i in 0..3 {
            resid[(i, i)] += floor;
        }
        let mut m9 = DVector::zeros(9);
        m9.rows_mut(0, 6).copy_from(&mu_z);
        m9.rows_mut(6, 3).copy_from(&(ak * &mu_z));
        let mut c9 = DMatrix::zeros(9, 9);
        c9.slice_mut((0, 0), (6, 6)).copy_from(&s_z);
        let cross = ak * &s_z;
        c9.slice_mut((6, 0), (3, 6)).copy_from(&cross);
        c9.slice_mut((0, 6), (6, 3)).copy_from(&cross.transpose());
        c9.slice_mut((6, 6), (3, 3)).copy_from(&(&cross * ak.transpose() + resid));
        for i in 0..9 {
            m9[i] *= s[i];
            for j in 0..9 {
                c9[(i, j)] *= s[i] * s[j];
            }
        }
        means.push(m9);
        covs.push((&c9 + c9.transpose()) * 0.5);
    }
    Gmm::new(g.priors.clone(), means, covs)
}

fn empty_certificate() -> OrientationCertificate {
    OrientationCertificate {
        lmi_max_eig: vec![],
        paper_lmi_max_eig: vec![],
        gamma_o: 0.0,
        m_o_min_eig: 0.0,
        lyapunov_min_eig: 0.0,
        a_q_sym_min_eig: vec![],
        a_q_det: vec![],
        basin_level: 0.0,
        starts_total: 0,
        starts_converged: 0,
        starts_in_basin: 0,
        max_start_angle_deg: 0.0,
        max_final_angle_rad: 0.0,
        max_norm_deviation: 0.0,
        ok: false,
    }
}

/// Result of a rollout run until convergence.
#[derive(Clone, Debug)]
pub struct ConvergenceRun {
    /// Reached the goal at rest within the horizon.
    pub converged: bool,
    /// Time taken (or the horizon), s.
    pub time: f64,
    /// Final rotation angle to the goal, rad.
    pub final_angle: f64,
    /// Largest `|‖q‖ − 1|` on the way.
    pub max_norm_deviation: f64,
    /// Largest relative increase of `V` between steps (numerical check of the certificate).
    pub max_v_increase: f64,
}

impl OrientationModel {
    /// Rebuild the fast gating from the stored GMM (after deserialising).
    pub fn rebuild(&mut self) -> Result<()> {
        // The gating lives in scaled units (as trained): z' = [τω; e].
        let tau = self.time_scale;
        let mut means = Vec::new();
        let mut covs = Vec::new();
        for kk in 0..self.gmm.priors.len() {
            let mut mu = self.gmm.means[kk].rows(0, 6).into_owned();
            let mut c = self.gmm.covs[kk].slice((0, 0), (6, 6)).into_owned();
            for i in 0..6 {
                let si = if i < 3 { tau } else { 1.0 };
                mu[i] *= si;
                for j in 0..6 {
                    let sj = if j < 3 { tau } else { 1.0 };
                    c[(i, j)] *= si * sj;
                }
            }
            means.push(mu);
            covs.push(c);
        }
        self.gating = Some(Gating::new(&self.gmm.priors, &means, &covs)?);
        Ok(())
    }

    /// Number of Gaussians.
    pub fn k(&self) -> usize {
        self.a.len()
    }

    /// `ω̇ = Σ_k h_k(z) A_k z` at angular velocity `ω` and error `e = log(q_g ⊗ q̄)`.
    pub fn omega_dot(&self, omega: &Vector3<f64>, e: &Vector3<f64>) -> Vector3<f64> {
        let mut h = [0.0f64; 64];
        let k = self.k();
        let tau = self.time_scale;
        let zs = [tau * omega.x, tau * omega.y, tau * omega.z, e.x, e.y, e.z];
        let gating = self.gating.as_ref().expect("gating built at construction / load");
        let mut hv;
        let hw: &mut [f64] = if k <= 64 {
            &mut h[..k]
        } else {
            hv = vec![0.0; k];
            &mut hv
        };
        gating.weights_into(&zs, hw);
        let z = [omega.x, omega.y, omega.z, e.x, e.y, e.z];
        let mut out = Vector3::zeros();
        for (kk, ak) in self.a.iter().enumerate() {
            let hk = hw[kk];
            if hk == 0.0 {
                continue;
            }
            for r in 0..3 {
                let mut s = 0.0;
                for c in 0..6 {
                    s += ak[(r, c)] * z[c];
                }
                out[r] += hk * s;
            }
        }
        out
    }

    /// The Lyapunov function `V = ωᵀM_oω − 2σωᵀe + p‖e‖²`.
    pub fn lyapunov(&self, omega: &Vector3<f64>, e: &Vector3<f64>) -> f64 {
        let w = DVector::from_column_slice(omega.as_slice());
        (w.transpose() * &self.m_o * &w)[0] - 2.0 * self.sigma * omega.dot(e) + self.p * e.norm_squared()
    }

    /// Largest stable step for the explicit midpoint integrator, from the linearisations.
    fn max_step(&self) -> f64 {
        let mut rho: f64 = 1e-12;
        for ak in &self.a {
            let mut f = DMatrix::zeros(6, 6);
            f.slice_mut((0, 0), (3, 6)).copy_from(ak);
            for i in 0..3 {
                f[(3 + i, i)] = -0.5;
            }
            let ev = f.complex_eigenvalues();
            for v in ev.iter() {
                rho = rho.max(v.re.hypot(v.im));
            }
        }
        0.2 / rho
    }

    /// One step of length `h`: explicit midpoint for `ω`, the exact exponential map for `q`
    /// with the step's mean angular velocity. `q` is never renormalised.
    fn step(&self, q: &mut Quat, omega: &mut Vector3<f64>, q_g: &Quat, h: f64) {
        let e0 = quat::error(q_g, q);
        let k1 = self.omega_dot(omega, &e0);
        let w_mid = *omega + k1 * (0.5 * h);
        let q_mid = quat::step(q, &(*omega), 0.5 * h);
        let k2 = self.omega_dot(&w_mid, &quat::error(q_g, &q_mid));
        let w_new = *omega + k2 * h;
        *q = quat::step(q, &((*omega + w_new) * 0.5), h);
        *omega = w_new;
    }

    /// Integrate from `q0`, `ω0` toward `q_g`, reporting the state at `times` (substeps as
    /// needed for stability).
    pub fn rollout(
        &self,
        q0: &Quat,
        omega0: &Vector3<f64>,
        q_g: &Quat,
        times: &[f64],
    ) -> OrientationTrajectory {
        let hmax = self.max_step();
        let mut q = *q0;
        let mut w = *omega0;
        let mut out = OrientationTrajectory {
            times: times.to_vec(),
            q: Vec::with_capacity(times.len()),
            omega: Vec::with_capacity(times.len()),
        };
        for i in 0..times.len() {
            out.q.push(q);
            out.omega.push(w);
            if i + 1 == times.len() {
                break;
            }
            let dt = times[i + 1] - times[i];
            let sub = (dt / hmax).ceil().max(1.0) as usize;
            let h = dt / sub as f64;
            for _ in 0..sub {
                self.step(&mut q, &mut w, q_g, h);
            }
        }
        out
    }

    /// The slowest time (s) from `from` rad off `q_g`, at rest, to within `to` rad and at rest
    /// ([`OrientationModel::run_to_convergence`]), over starts turned about ± each axis;
    /// infinite if one takes longer than `horizon`. The certificate promises convergence, not a
    /// rate: this says how long the last degrees take.
    pub fn settling_time(&self, q_g: &Quat, from: f64, to: f64, horizon: f64) -> f64 {
        let mut worst: f64 = 0.0;
        for i in 0..6 {
            let mut axis = Vector3::zeros();
            axis[i / 2] = if i % 2 == 0 { 1.0 } else { -1.0 };
            // exp takes half the rotation angle.
            let q0 = quat::exp(&(axis * (0.5 * from))) * *q_g;
            let r = self.run_to_convergence(&q0, &Vector3::zeros(), q_g, horizon, to);
            worst = worst.max(if r.converged { r.time } else { f64::INFINITY });
        }
        worst
    }

    /// Integrate until the goal is reached at rest (angle < `tol`, `‖ω‖τ < tol`) or `horizon` s.
    pub fn run_to_convergence(
        &self,
        q0: &Quat,
        omega0: &Vector3<f64>,
        q_g: &Quat,
        horizon: f64,
        tol: f64,
    ) -> ConvergenceRun {
        let h = self.max_step().min(self.time_scale / 200.0);
        let mut q = *q0;
        let mut w = *omega0;
        let mut t = 0.0;
        let mut dev: f64 = 0.0;
        let mut v_prev = self.lyapunov(&w, &quat::error(q_g, &q));
        let mut v_inc: f64 = 0.0;
        let v0 = v_prev.max(1e-300);
        loop {
            let e = quat::error(q_g, &q);
            let angle = 2.0 * e.norm();
            if angle < tol && w.norm() * self.time_scale < tol {
                return ConvergenceRun {
                    converged: true,
                    time: t,
                    final_angle: angle,
                    max_norm_deviation: dev,
                    max_v_increase: v_inc,
                };
            }
            if t >= horizon {
                return ConvergenceRun {
                    converged: false,
                    time: t,
                    final_angle: angle,
                    max_norm_deviation: dev,
                    max_v_increase: v_inc,
                };
            }
            self.step(&mut q, &mut w, q_g, h);
            t += h;
            dev = dev.max((q.norm() - 1.0).abs());
            let v = self.lyapunov(&w, &quat::error(q_g, &q));
            v_inc = v_inc.max((v - v_prev) / v0);
            v_prev = v;
        }
    }

    /// Recompute the certificate: every LMI eigenvalue, `M_o`, `A_q`, and rollouts from
    /// random far orientations and angular velocities.
    pub fn check(&self, opts: &CertificateOptions, seed: u64) -> OrientationCertificate {
        let mut c = empty_certificate();
        let m = &self.m_o;
        let sig = self.sigma;
        c.m_o_min_eig = min_eig(m);
        let mut gamma_max = f64::INFINITY;
        let m_inv_sqrt = {
            let eig = m.clone().symmetric_eigen();
            let d = DMatrix::from_diagonal(&eig.eigenvalues.map(|v| 1.0 / v.max(1e-300).sqrt()));
            &eig.eigenvectors * d * eig.eigenvectors.transpose()
        };
        for ak in &self.a {
            let aw = ak.slice((0, 0), (3, 3)).into_owned();
            let aq = ak.slice((0, 3), (3, 3)).into_owned();
            let mut s = DMatrix::zeros(6, 6);
            let s11 = aw.transpose() * m + m * &aw + DMatrix::identity(3, 3) * sig;
            let s12 = m * &aq - aw.transpose() * sig - DMatrix::identity(3, 3) * (0.5 * self.p);
            let s22 = (&aq + aq.transpose()) * (-sig);
            s.slice_mut((0, 0), (3, 3)).copy_from(&s11);
            s.slice_mut((0, 3), (3, 3)).copy_from(&s12);
            s.slice_mut((3, 0), (3, 3)).copy_from(&s12.transpose());
            s.slice_mut((3, 3), (3, 3)).copy_from(&s22);
            c.lmi_max_eig.push(max_eig(&s));
            let lyap = aw.transpose() * m + m * &aw;
            // largest γ with lyap + γ M ⪯ 0: λ_min(−M^{-1/2} lyap M^{-1/2})
            let g = min_eig(&(-(&m_inv_sqrt * &lyap * &m_inv_sqrt)));
            gamma_max = gamma_max.min(g);
            c.a_q_sym_min_eig.push(min_eig(&((&aq + aq.transpose()) * 0.5)));
            c.a_q_det.push(aq.determinant());
        }
        c.gamma_o = 0.5 * gamma_max;
        for ak in &self.a {
            let aw = ak.slice((0, 0), (3, 3)).into_owned();
            c.paper_lmi_max_eig.push(max_eig(&(aw.transpose() * m + m * &aw + m * c.gamma_o)));
        }
        let mut pos = DMatrix::zeros(6, 6);
        pos.slice_mut((0, 0), (3, 3)).copy_from(m);
        for i in 0..3 {
            pos[(i, 3 + i)] = -sig;
            pos[(3 + i, i)] = -sig;
            pos[(3 + i, 3 + i)] = self.kappa * self.p;
        }
        c.lyapunov_min_eig = min_eig(&pos);
        c.basin_level = std::f64::consts::PI.powi(2) * self.p * (1.0 - self.kappa);

        // rollouts
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x00c0_ffee);
        let q_g = self.q_g;
        let horizon = opts.horizon * self.time_scale;
        let wmax = opts.omega_scale * self.peak_speed.max(1e-6);
        for i in 0..opts.starts {
            let axis = random_unit_vector(&mut rng);
            let angle_deg = if i < opts.starts / 4 {
                rng.gen_range(170.0..=opts.max_angle_deg.max(170.0))
            } else {
                rng.gen_range(0.0..=opts.max_angle_deg)
            };
            let v = axis * (0.5 * angle_deg.to_radians());
            let q0 = quat::exp(&v).conj() * q_g;
            let w0 = random_unit_vector(&mut rng) * (wmax * rng.gen_range(0.0f64..1.0).cbrt());
            let e0 = quat::error(&q_g, &q0);
            if self.lyapunov(&w0, &e0) < c.basin_level {
                c.starts_in_basin += 1;
            }
            c.max_start_angle_deg = c.max_start_angle_deg.max(2.0 * e0.norm().to_degrees());
            let run = self.run_to_convergence(&q0, &w0, &q_g, horizon, opts.tol_rad);
            c.starts_total += 1;
            if run.converged {
                c.starts_converged += 1;
            }
            c.max_final_angle_rad = c.max_final_angle_rad.max(run.final_angle);
            c.max_norm_deviation = c.max_norm_deviation.max(run.max_norm_deviation);
        }
        c.ok = c.lmi_max_eig.iter().all(|&v| v < 0.0)
            && c.paper_lmi_max_eig.iter().all(|&v| v < 0.0)
            && c.gamma_o > 0.0
            && c.m_o_min_eig > 0.0
            && c.lyapunov_min_eig >= -1e-9 * (1.0 + self.p)
            && c.a_q_sym_min_eig.iter().all(|&v| v > 0.0)
            && c.starts_converged == c.starts_total
            && c.max_norm_deviation < CERT_NORM_TOLERANCE;
        c
    }

    /// One line saying which certificate checks failed (or that all passed).
    pub fn certificate_summary(&self) -> String {
        let c = &self.certificate;
        let mut fails = Vec::new();
        let worst = c.lmi_max_eig.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if !(worst < 0.0) {
            fails.push(format!("coupled LMI λ_max = {worst:e} ≥ 0"));
        }
        if !(c.gamma_o > 0.0) {
            fails.push(format!("γ_o = {:e} ≤ 0", c.gamma_o));
        }
        if !(c.m_o_min_eig > 0.0) {
            fails.push(format!("λ_min(M_o) = {:e}", c.m_o_min_eig));
        }
        if c.a_q_sym_min_eig.iter().any(|&v| !(v > 0.0)) {
            fails.push("sym(A_q) not positive definite".into());
        }
        if c.starts_converged != c.starts_total {
            fails.push(format!("{}/{} far starts converged", c.starts_converged, c.starts_total));
        }
        if !(c.max_norm_deviation < CERT_NORM_TOLERANCE) {
            fails.push(format!("norm drift {:e}", c.max_norm_deviation));
        }
        if fails.is_empty() {
            format!(
                "ok: max LMI eigenvalue {worst:.3e}, γ_o = {:.3e}, {}/{} starts converged ({} in the certified basin)",
                c.gamma_o, c.starts_converged, c.starts_total, c.starts_in_basin
            )
        } else {
            fails.join("; ")
        }
    }

    /// Serialise to JSON.
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string_pretty(self)
            .map_err(|e| LearnerError::InvalidData { what: format!("orientation model: {e}") })
    }

    /// Parse from JSON (format and version checked, gating rebuilt).
    pub fn from_json(s: &str, path: &str) -> Result<Self> {
        let mut m: OrientationModel = serde_json::from_str(s)
            .map_err(|e| LearnerError::BadFile { path: path.into(), what: e.to_string() })?;
        if m.format != FORMAT || m.version != VERSION {
            return Err(LearnerError::BadFile {
                path: path.into(),
                what: format!("format {} v{} is not {FORMAT} v{VERSION}", m.format, m.version),
            });
        }
        m.rebuild()?;
        Ok(m)
    }
}

fn random_unit_vector(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0));
        let n = v.norm();
        if n > 1e-3 && n <= 1.0 {
            return v / n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The module docs' counterexample: the paper's conditions hold, the system diverges.
    #[test]
    fn paper_conditions_are_not_sufficient() {
        let (c, l) = (0.2, 40.0);
        let aw = DMatrix::<f64>::identity(3, 3) * -c;
        let mut aq = DMatrix::<f64>::identity(3, 3);
        aq[(0, 1)] = l;
        aq[(1, 0)] = -l;
        // Eq. 37 with M = I, γ = c: 2(−c) + c < 0; sym(A_q) = I ≻ 0
        assert!(max_eig(&(aw.transpose() + &aw + DMatrix::identity(3, 3) * c)) < 0.0);
        assert!(min_eig(&((&aq + aq.transpose()) * 0.5)) > 0.0);
        // simulate ω̇ = A_ω ω + A_q e from a small error
        let q_g = Quat::identity();
        let mut q = quat::exp(&Vector3::new(0.01, 0.0, 0.0)).conj();
        let mut w = Vector3::zeros();
        let h = 1e-3;
        let mut grew = false;
        for _ in 0..20_000 {
            let e = quat::error(&q_g, &q);
            let ez = DVector::from_column_slice(e.as_slice());
            let wz = DVector::from_column_slice(w.as_slice());
            let wd = &aw * wz + &aq * ez;
            w += Vector3::new(wd[0], wd[1], wd[2]) * h;
            q = quat::step(&q, &w, h);
            if quat::error(&q_g, &q).norm() > 0.5 {
                grew = true;
                break;
            }
        }
        assert!(grew, "expected the counterexample to move far from the goal");
    }
}
