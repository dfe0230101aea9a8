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
//! ([`LearnerError::Certificate`]).
//!
//! ```no_run
//! use learner::{demo, lasa, position};
//! use learner::position::VelocityField;
//! let dir = lasa::ensure_lasa(&lasa::data_dir()).unwrap();
//! let raw = lasa::load_shape(&dir, "Angle").unwrap().demos;
//! let set = demo::preprocess(raw).unwrap();
//! let fit = position::train(&set, &position::TrainOptions::default()).unwrap();
//! assert!(fit.certificate.ok);
//! let v = fit.model.velocity(&[-30.0, 10.0]);
//! ```

use crate::demo::DemoSet;
use crate::dim::{Dim, Dynamic, Fixed};
use crate::error::{LearnerError, Result};
use crate::gmm::{fit_em, EmOptions, Gating, Gmm, Gmr};
use crate::metrics;
use crate::sdp::{max_eig, min_eig, LinExpr, MatVar, SdpBuilder, SdpSettings, SymExpr};
use crate::warp::Warp;
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::Path;

/// A velocity field `ẋ = f(x)`.
pub trait VelocityField {
    /// State dimension.
    fn dim(&self) -> usize;
    /// `f(x)` into `out`.
    fn velocity_into(&self, x: &[f64], out: &mut [f64]);
    /// `f(x)` as a new vector.
    fn velocity(&self, x: &[f64]) -> Vec<f64> {
        let mut o = vec![0.0; self.dim()];
        self.velocity_into(x, &mut o);
        o
    }
}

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

/// Settings of [`train`].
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

/// Matrix as rows (the file format).
pub type Rows = Vec<Vec<f64>>;

fn to_rows(m: &DMatrix<f64>) -> Rows {
    (0..m.nrows()).map(|r| m.row(r).iter().copied().collect()).collect()
}
fn from_rows(r: &Rows) -> DMatrix<f64> {
    let n = r.len();
    let c = r.first().map_or(0, |x| x.len());
    DMatrix::from_fn(n, c, |i, j| r[i][j])
}

/// A trained CDSP position model (data units).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PositionModel {
    /// Goal `x*`.
    pub goal: Vec<f64>,
    /// Contraction rate `γ_p` (1/s).
    pub gamma: f64,
    /// Contraction metric `M_p` (d × d).
    pub m_p: Rows,
    /// Priors `π_k`.
    pub priors: Vec<f64>,
    /// Joint means `μ_k = [μ_x; μ_ẋ]` (2d).
    pub means: Vec<Vec<f64>>,
    /// Joint covariances `Σ_k` (2d × 2d).
    pub covariances: Vec<Rows>,
    /// `A_k` (d × d).
    pub a: Vec<Rows>,
    /// `b_k = −A_k x*`.
    pub b: Vec<Vec<f64>>,
    /// Optional warp `z = φ(x)` ([`crate::warp`]): when present, Eq. 8 holds in `z` (the GMM and
    /// `A_k` above live there) and `ẋ = Jφ(x)⁻¹ f(φ(x))`. Absent in paper-faithful models.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warp: Option<Warp>,
    #[serde(skip)]
    fast: Option<Fast>,
}

/// Flat copies for allocation-free evaluation.
#[derive(Clone, Debug)]
struct Fast {
    gating: Gating,
    /// `A_k` flat and transposed, k × d × d (`A_k[r][c]` at `k d² + c d + r`), so that the
    /// products of one column with `e_c` for every row are contiguous (SIMD lanes).
    a: Vec<f64>,
}

const STACK_K: usize = 64;

impl PositionModel {
    /// Build from parts; validates shapes and the GMM.
    pub fn from_parts(
        goal: Vec<f64>,
        gamma: f64,
        m_p: &DMatrix<f64>,
        gmm: &Gmm,
        a: &[DMatrix<f64>],
    ) -> Result<Self> {
        let mut m = PositionModel {
            b: a.iter()
                .map(|ak| (-(ak * DVector::from_row_slice(&goal))).iter().copied().collect())
                .collect(),
            goal,
            gamma,
            m_p: to_rows(m_p),
            priors: gmm.priors.clone(),
            means: gmm.means.iter().map(|v| v.iter().copied().collect()).collect(),
            covariances: gmm.covs.iter().map(to_rows).collect(),
            a: a.iter().map(to_rows).collect(),
            warp: None,
            fast: None,
        };
        m.rebuild()?;
        Ok(m)
    }

    /// Validate and rebuild the evaluation cache (after deserialising).
    pub fn rebuild(&mut self) -> Result<()> {
        let d = self.goal.len();
        let k = self.priors.len();
        let bad = |w: String| LearnerError::InvalidData { what: format!("position model: {w}") };
        if d == 0 || k == 0 {
            return Err(bad("empty goal or no components".into()));
        }
        if self.a.len() != k || self.b.len() != k || self.means.len() != k || self.covariances.len() != k {
            return Err(bad(format!("{k} priors but a/b/means/covariances of other lengths")));
        }
        if self.m_p.len() != d || self.m_p.iter().any(|r| r.len() != d) {
            return Err(bad(format!("M_p is not {d}×{d}")));
        }
        let gmm = self.gmm();
        if gmm.dim() != 2 * d {
            return Err(bad(format!("joint GMM has dimension {}, expected {}", gmm.dim(), 2 * d)));
        }
        gmm.validate()?;
        let gating = gmm.gating(0..d)?;
        let mut af = Vec::with_capacity(k * d * d);
        for ak in &self.a {
            if ak.len() != d || ak.iter().any(|r| r.len() != d) {
                return Err(bad(format!("an A_k is not {d}×{d}")));
            }
            for c in 0..d {
                af.extend(ak.iter().map(|r| r[c]));
            }
        }
        if af.iter().chain(self.goal.iter()).any(|v| !v.is_finite()) || !self.gamma.is_finite() {
            return Err(bad("non-finite parameter".into()));
        }
        if let Some(w) = &mut self.warp {
            w.prepare();
        }
        if let Some(w) = &self.warp {
            w.validate().map_err(bad)?;
            if w.d != d
                || w.centre.iter().zip(&self.goal).any(|(c, g)| (c - g).abs() > 1e-9 * (1.0 + g.abs()))
            {
                return Err(bad("the warp is not centred on the goal (it must fix x*)".into()));
            }
        }
        self.fast = Some(Fast { gating, a: af });
        Ok(())
    }

    /// Number of Gaussians K.
    pub fn k(&self) -> usize {
        self.priors.len()
    }

    /// The joint GMM `(π, μ, Σ)` on `[x; ẋ]`.
    pub fn gmm(&self) -> Gmm {
        Gmm {
            priors: self.priors.clone(),
            means: self.means.iter().map(|m| DVector::from_row_slice(m)).collect(),
            covs: self.covariances.iter().map(from_rows).collect(),
        }
    }

    /// `M_p` as a matrix.
    pub fn m_p(&self) -> DMatrix<f64> {
        from_rows(&self.m_p)
    }

    /// `A_k` as matrices.
    pub fn a_mats(&self) -> Vec<DMatrix<f64>> {
        self.a.iter().map(from_rows).collect()
    }
}

impl VelocityField for PositionModel {
    fn dim(&self) -> usize {
        self.goal.len()
    }
    #[inline]
    fn velocity_into(&self, x: &[f64], out: &mut [f64]) {
        match &self.warp {
            None => self.field_into(x, out),
            Some(w) => w.pull_back(x, out, |z: &[f64], o: &mut [f64]| self.field_into(z, o)),
        }
    }
}

impl PositionModel {
    /// Eq. 8 itself, `Σ_k h_k(z) A_k (z − x*)` (in warped coordinates when there is a warp).
    #[inline]
    pub fn field_into(&self, x: &[f64], out: &mut [f64]) {
        match self.goal.len() {
            2 => self.field_into_d(Fixed::<2>, x, out),
            3 => self.field_into_d(Fixed::<3>, x, out),
            d => self.field_into_d(Dynamic(d), x, out),
        }
    }

    #[inline(always)]
    fn field_into_d<D: Dim>(&self, dim: D, x: &[f64], out: &mut [f64]) {
        let fast = self.fast.as_ref().expect("PositionModel used before rebuild()");
        let d = dim.get();
        let (x, out, goal) = (&x[..d], &mut out[..d], &self.goal[..d]);
        let k = fast.gating.k();
        // Zeroing a buffer for the largest K on every call cost more than some of the sums.
        let mut hsmall = [0.0f64; 16];
        let mut hbuf;
        let mut hvec;
        let h: &mut [f64] = if k <= hsmall.len() {
            &mut hsmall[..k]
        } else if k <= STACK_K {
            hbuf = [0.0f64; STACK_K];
            &mut hbuf[..k]
        } else {
            hvec = vec![0.0; k];
            &mut hvec
        };
        fast.gating.weights_into_d(dim, x, h);
        let mut e = [0.0f64; 16];
        for i in 0..d {
            e[i] = x[i] - goal[i];
            out[i] = 0.0;
        }
        for (&hk, a) in h.iter().zip(fast.a.chunks_exact(d * d)) {
            if hk < 1e-300 {
                continue;
            }
            // s_r = Σ_c A_k[r][c] e_c for all r at once; each s_r adds in the order c = 0, 1, …
            let mut s = [0.0f64; 16];
            for c in 0..d {
                for r in 0..d {
                    s[r] += a[c * d + r] * e[c];
                }
            }
            for r in 0..d {
                out[r] += hk * s[r];
            }
        }
    }
}

/// The unconstrained GMR baseline (paper Sect. 2.4, Fig. 1).
#[derive(Clone, Debug)]
pub struct GmrModel {
    /// The EM-fitted joint GMM.
    pub gmm: Gmm,
    gmr: Gmr,
}

impl VelocityField for GmrModel {
    fn dim(&self) -> usize {
        self.gmm.dim() / 2
    }
    fn velocity_into(&self, x: &[f64], out: &mut [f64]) {
        let y = self.gmr.predict(x);
        out.copy_from_slice(&y);
    }
}

/// The certificate of a trained model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Certificate {
    /// Largest eigenvalue of `A_kᵀ M_p + M_p A_k + γ_p M_p`, per k (must be ≤ 0).
    pub lmi_max_eig: Vec<f64>,
    /// Smallest eigenvalue of `M_p` (must be > 0).
    pub m_p_min_eig: f64,
    /// `max_k ‖A_k x* + b_k‖`, and `‖φ(x*) − x*‖` for a warped model (must be ≈ 0).
    pub equilibrium_residual: f64,
    /// Radius of the far-start ring / sphere.
    pub far_radius: f64,
    /// Number of far starts.
    pub far_starts_total: usize,
    /// Far starts that reached the goal.
    pub far_starts_converged: usize,
    /// Everything holds.
    pub ok: bool,
}

/// Directions for far starts: a ring for d = 2, a sphere-ish set (±e_i and cube diagonals)
/// for d ≥ 3, ±e for d = 1.
fn far_directions(d: usize, n: usize) -> Vec<Vec<f64>> {
    match d {
        1 => vec![vec![1.0], vec![-1.0]],
        2 => (0..n.max(4))
            .map(|i| {
                let a = 2.0 * std::f64::consts::PI * i as f64 / n.max(4) as f64;
                vec![a.cos(), a.sin()]
            })
            .collect(),
        _ => {
            let mut v = Vec::new();
            for i in 0..d {
                for s in [-1.0, 1.0] {
                    let mut e = vec![0.0; d];
                    e[i] = s;
                    v.push(e);
                }
            }
            // cube diagonals (first three coordinates), normalised
            for m in 0..8u32 {
                let mut e = vec![0.0; d];
                for i in 0..3 {
                    e[i] = if m & (1 << i) != 0 { 1.0 } else { -1.0 } / 3f64.sqrt();
                }
                v.push(e);
            }
            v
        }
    }
}

/// Check a model: LMIs, `M_p`, equilibrium, and rollouts from far starts at `2 × radius`.
/// `duration` is a typical demo duration (sets the rollout step and horizon).
pub fn certify(model: &PositionModel, radius: f64, duration: f64, n_far: usize) -> Certificate {
    let d = model.goal.len();
    let m = model.m_p();
    let lmi: Vec<f64> =
        model.a_mats().iter().map(|a| max_eig(&(a.transpose() * &m + &m * a + &m * model.gamma))).collect();
    let mmin = min_eig(&m);
    let mut eq = model
        .a_mats()
        .iter()
        .zip(&model.b)
        .map(|(a, b)| (a * DVector::from_row_slice(&model.goal) + DVector::from_row_slice(b)).norm())
        .fold(0.0, f64::max);
    // A warp must fix the goal (φ(x*) = x*); it is a diffeomorphism by construction.
    if let Some(w) = &model.warp {
        let g = w.apply(&model.goal);
        eq = eq.max(g.iter().zip(&model.goal).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt());
    }
    let far_radius = 2.0 * radius;
    let dirs = far_directions(d, n_far);
    // Horizon from the guarantee ‖x̃‖_M ≤ e^{−γt/2} ‖x̃₀‖_M, with a margin; the step resolves
    // the demo time scale.
    let mmax = -min_eig(&(-&m));
    let cond = (mmax / mmin.max(1e-300)).sqrt();
    let tol = 1e-3 * radius.max(1e-9);
    let t_max = 3.0 * 2.0 / model.gamma.max(1e-12) * (far_radius * cond / tol).ln().max(1.0);
    let dt = duration / 200.0;
    let steps = ((t_max / dt).ceil() as usize).min(2_000_000);
    let f = |x: &[f64], o: &mut [f64]| model.velocity_into(x, o);
    let mut conv = 0;
    for dir in &dirs {
        let x0: Vec<f64> = model.goal.iter().zip(dir).map(|(g, e)| g + far_radius * e).collect();
        let r = metrics::rollout(&f, &x0, &model.goal, dt, steps, tol);
        if r.converged {
            conv += 1;
        }
    }
    let ok = lmi.iter().all(|&e| e <= 1e-9 * model.gamma.abs().max(1.0))
        && mmin > 0.0
        && eq <= 1e-9 * (1.0 + model.goal.iter().map(|g| g.abs()).fold(0.0, f64::max))
        && conv == dirs.len();
    Certificate {
        lmi_max_eig: lmi,
        m_p_min_eig: mmin,
        equilibrium_residual: eq,
        far_radius,
        far_starts_total: dirs.len(),
        far_starts_converged: conv,
        ok,
    }
}

/// The result of [`train`].
#[derive(Clone, Debug)]
pub struct TrainReport {
    /// The certified model.
    pub model: PositionModel,
    /// Its certificate (`ok` is always true here).
    pub certificate: Certificate,
    /// Eq. 23 cost of the GMR (EM) initialisation (data units).
    pub cost_em: f64,
    /// Eq. 23 cost after the joint `Y = M A` SDP.
    pub cost_sdp: f64,
    /// Eq. 23 cost of the returned model.
    pub cost_final: f64,
    /// Which metric candidate won (0 = the SDP's `M_p`).
    pub chosen_candidate: usize,
    /// Number of SDPs solved.
    pub sdp_solves: usize,
    /// Preprocessing and training warnings.
    pub warnings: Vec<String>,
}

/// Normalised training data.
struct Norm {
    d: usize,
    goal: Vec<f64>,
    radius: f64,
    duration: f64,
    /// Normalised positions relative to the goal (x − x*) / R.
    x: Vec<Vec<f64>>,
    /// Normalised velocities ẋ T / R.
    xd: Vec<Vec<f64>>,
    /// Full-resolution normalised demos for trajectory scoring (subsampled to ≤ 200 points).
    demos: Vec<Vec<Vec<f64>>>,
    demo_dt: Vec<f64>,
}

fn normalise(set: &DemoSet, per_demo: usize) -> Result<Norm> {
    let d = set.dim();
    let radius = set.radius();
    if !(radius > 0.0) {
        return Err(LearnerError::InvalidData { what: "demos never leave the goal".into() });
    }
    let duration =
        set.demos.iter().map(|dm| dm.t[dm.len() - 1] - dm.t[0]).sum::<f64>() / set.demos.len() as f64;
    let mut x = Vec::new();
    let mut xd = Vec::new();
    let mut demos = Vec::new();
    let mut demo_dt = Vec::new();
    for dm in &set.demos {
        let n = dm.len();
        let m = per_demo.clamp(2, n);
        let idx: Vec<usize> = (0..m).map(|i| (i * (n - 1)) / (m - 1)).collect();
        for &i in &idx {
            x.push((0..d).map(|c| (dm.x[i][c] - set.goal[c]) / radius).collect());
            xd.push((0..d).map(|c| dm.xd[i][c] * duration / radius).collect());
        }
        let stride = n.div_ceil(200).max(1);
        let mut pts: Vec<Vec<f64>> = (0..n)
            .step_by(stride)
            .map(|i| (0..d).map(|c| (dm.x[i][c] - set.goal[c]) / radius).collect())
            .collect();
        if (n - 1) % stride != 0 {
            pts.push(vec![0.0; d]);
        }
        demo_dt.push(dm.dt() * stride as f64 / duration);
        demos.push(pts);
    }
    Ok(Norm { d, goal: set.goal.clone(), radius, duration, x, xd, demos, demo_dt })
}

/// The convex steps on normalised data with fixed gating weights `h` (n × K).
struct Convex<'a> {
    n: &'a Norm,
    h: Vec<Vec<f64>>,
    k: usize,
    gamma: f64,
    eps: f64,
    ridge: f64,
    solves: usize,
    /// The `M`-independent part of [`Convex::a_step`], once built.
    a_ls: Option<(SdpBuilder, Vec<MatVar>)>,
}

impl Convex<'_> {
    /// Joint SDP over `(Y_k, M)`; returns `(M, A_k)`.
    fn joint(&mut self) -> Result<(DMatrix<f64>, Vec<DMatrix<f64>>)> {
        let d = self.n.d;
        let mut b = SdpBuilder::new();
        let ys: Vec<MatVar> = (0..self.k).map(|_| b.matrix_var(d, d)).collect();
        let m = b.sym_var(d);
        let mut vars = Vec::with_capacity(self.k * d + d);
        let mut coefs = Vec::with_capacity(self.k * d + d);
        for (p, (x, xd)) in self.n.x.iter().zip(&self.n.xd).enumerate() {
            for r in 0..d {
                vars.clear();
                coefs.clear();
                for (kk, y) in ys.iter().enumerate() {
                    let hk = self.h[p][kk];
                    for c in 0..d {
                        vars.push(y.var(r, c).expect("dense"));
                        coefs.push(hk * x[c]);
                    }
                }
                for c in 0..d {
                    vars.push(m.var(r, c));
                    coefs.push(-xd[c]);
                }
                // duplicate M vars (r,c) and (c,r) are the same variable: merge
                let mut e = LinExpr::default();
                for (&v, &cf) in vars.iter().zip(&coefs) {
                    e.add_term(v, cf);
                }
                b.add_ls_row(&e, 0.0, 1.0);
            }
        }
        let ridge_vars: Vec<usize> = ys.iter().flat_map(|y| y.free_vars()).collect();
        b.add_prox(&ridge_vars, &vec![0.0; ridge_vars.len()], self.ridge);
        for y in &ys {
            let mut lmi = SymExpr::sym_of(y);
            lmi.add_scaled(&SymExpr::from_sym(&m), self.gamma);
            lmi.add_identity(self.eps);
            b.add_nsd(lmi);
        }
        let mut lo = SymExpr::from_sym(&m);
        lo.add_identity(-1.0);
        b.add_psd(lo);
        let sol = b.solve(&SdpSettings::default())?;
        self.solves += 1;
        let mv = sol.sym(&m);
        let inv = mv
            .clone()
            .try_inverse()
            .ok_or_else(|| LearnerError::Solver { what: "learned M_p is singular".into() })?;
        let a = ys.iter().map(|y| &inv * sol.mat(y)).collect();
        Ok((mv, a))
    }

    /// Eq. 23 over `A_k` with `M` fixed.
    fn a_step(&mut self, m: &DMatrix<f64>) -> Result<Vec<DMatrix<f64>>> {
        // The least-squares part does not depend on `M`: built once, copied for every metric.
        if self.a_ls.is_none() {
            self.a_ls = Some(self.a_least_squares());
        }
        let (base, az) = self.a_ls.as_ref().expect("built above");
        let mut b = base.clone();
        for a in az {
            let mut lmi = SymExpr::lyapunov_fixed_metric(a, m);
            lmi.add_scaled(&SymExpr::constant(m), self.gamma);
            lmi.add_identity(self.eps);
            b.add_nsd(lmi);
        }
        let sol = b.solve(&SdpSettings::default())?;
        self.solves += 1;
        Ok(az.iter().map(|a| sol.mat(a)).collect())
    }

    /// The `A_k` variables and the Eq. 23 residual rows (plus the ridge) of [`Convex::a_step`].
    fn a_least_squares(&self) -> (SdpBuilder, Vec<MatVar>) {
        let d = self.n.d;
        let mut b = SdpBuilder::new();
        let az: Vec<MatVar> = (0..self.k).map(|_| b.matrix_var(d, d)).collect();
        let mut vars = Vec::with_capacity(self.k * d);
        let mut coefs = Vec::with_capacity(self.k * d);
        for (p, (x, xd)) in self.n.x.iter().zip(&self.n.xd).enumerate() {
            for r in 0..d {
                vars.clear();
                coefs.clear();
                for (kk, a) in az.iter().enumerate() {
                    let hk = self.h[p][kk];
                    for c in 0..d {
                        vars.push(a.var(r, c).expect("dense"));
                        coefs.push(hk * x[c]);
                    }
                }
                b.add_ls_row_dense(&vars, &coefs, xd[r], 1.0);
            }
        }
        let ridge_vars: Vec<usize> = az.iter().flat_map(|y| y.free_vars()).collect();
        b.add_prox(&ridge_vars, &vec![0.0; ridge_vars.len()], self.ridge);
        (b, az)
    }

    /// Eq. 23 cost (normalised units).
    fn cost(&self, a: &[DMatrix<f64>]) -> f64 {
        let d = self.n.d;
        let mut s = 0.0;
        for (p, (x, xd)) in self.n.x.iter().zip(&self.n.xd).enumerate() {
            for r in 0..d {
                let mut f = 0.0;
                for kk in 0..self.k {
                    for c in 0..d {
                        f += self.h[p][kk] * a[kk][(r, c)] * x[c];
                    }
                }
                s += (f - xd[r]).powi(2);
            }
        }
        0.5 * s / self.n.x.len() as f64
    }
}

/// Eq. 23 cost of a normalised model with its own gating.
fn cx_cost_with(n: &Norm, model: &PositionModel) -> f64 {
    let mut s = 0.0;
    let mut f = vec![0.0; n.d];
    for (x, xd) in n.x.iter().zip(&n.xd) {
        model.velocity_into(x, &mut f);
        s += f.iter().zip(xd).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
    }
    0.5 * s / n.x.len() as f64
}

/// Certified gradient refinement ([`crate::refine`]) of the gating and `A_k` for the metric
/// `m`; returns the refined joint GMM (x-marginal replaced, ẋ block kept) and `A_k`.
#[allow(clippy::type_complexity)]
fn gradient_refine(
    n: &Norm,
    gmm: &Gmm,
    opts: &TrainOptions,
    m: &DMatrix<f64>,
    a: &[DMatrix<f64>],
) -> Option<(Gmm, Vec<DMatrix<f64>>, Option<Warp>)> {
    let d = n.d;
    let l = nalgebra::Cholesky::new(m.clone())?.l();
    let means: Vec<Vec<f64>> = gmm.means.iter().map(|mu| mu.rows(0, d).iter().copied().collect()).collect();
    let covs: Vec<DMatrix<f64>> = gmm.covs.iter().map(|c| c.slice((0, 0), (d, d)).into_owned()).collect();
    let start = crate::refine::Field::from_gating(&gmm.priors, &means, &covs, a)?;
    // Demos at about 100 points each (Euler steps of the loss).
    let mut demos = Vec::new();
    let mut dts = Vec::new();
    for (dm, &dt) in n.demos.iter().zip(&n.demo_dt) {
        let stride = dm.len().div_ceil(100).max(1);
        let mut pts: Vec<Vec<f64>> = dm.iter().step_by(stride).cloned().collect();
        if (dm.len() - 1) % stride != 0 {
            pts.push(dm[dm.len() - 1].clone());
        }
        demos.push(pts);
        dts.push(dt * stride as f64);
    }
    let mut start = start;
    if opts.warp_layers > 0 && (2..=3).contains(&d) {
        let mut range = vec![(f64::INFINITY, f64::NEG_INFINITY); d];
        for dm in &demos {
            for p in dm {
                for i in 0..d {
                    range[i].0 = range[i].0.min(p[i]);
                    range[i].1 = range[i].1.max(p[i]);
                }
            }
        }
        let range: Vec<(f64, f64)> = range.iter().map(|&(lo, hi)| (lo - 0.1, hi + 0.1)).collect();
        let per_axis = if d >= 3 { opts.warp_bumps.min(5) } else { opts.warp_bumps };
        start.warp =
            Some(crate::warp::Warp::identity(d, vec![0.0; d], 1.0, opts.warp_layers, per_axis, &range));
    }
    let target = crate::refine::Target { demos, dt: dts };
    let st = crate::refine::RefineSettings {
        margin: 0.5 * opts.eps,
        iterations: opts.gradient_iterations,
        ..Default::default()
    };
    let r = crate::refine::refine(&start, &l, opts.gamma, &target, &st);
    if !(r.loss < r.initial_loss) {
        return None;
    }
    let (priors, gm, gc) = r.field.to_gating();
    let mut g2 = gmm.clone();
    for kk in 0..gmm.k() {
        g2.priors[kk] = priors[kk];
        for i in 0..d {
            g2.means[kk][i] = gm[kk][i];
        }
        let syy = gmm.covs[kk].slice((d, d), (d, d)).into_owned();
        let mut c = DMatrix::zeros(2 * d, 2 * d);
        c.slice_mut((0, 0), (d, d)).copy_from(&gc[kk]);
        c.slice_mut((d, d), (d, d)).copy_from(&syy);
        g2.covs[kk] = c;
    }
    g2.validate().ok()?;
    Some((g2, r.field.a_mats(), r.field.warp))
}

/// Gating on normalised coordinates (goal at the origin).
fn norm_model(
    n: &Norm,
    gmm_norm: &Gmm,
    gamma: f64,
    m: &DMatrix<f64>,
    a: &[DMatrix<f64>],
) -> Result<PositionModel> {
    PositionModel::from_parts(vec![0.0; n.d], gamma, m, gmm_norm, a)
}

/// Swept area of rollouts from the demo starts, normalised units (d = 2), or mean squared
/// distance between resampled paths for other d. Callers only compare the score against
/// `bound` (it must beat it to matter): once the demos rolled out so far already put it at
/// `bound` or above, the rest are skipped and the result is +∞ (every demo's term is ≥ 0, so the
/// comparison comes out the same; `f64::INFINITY` computes it in full).
fn trajectory_score(model: &PositionModel, n: &Norm, bound: f64) -> f64 {
    let f = |x: &[f64], o: &mut [f64]| model.velocity_into(x, o);
    let goal = vec![0.0; n.d];
    let nd = n.demos.len() as f64;
    let mut s = 0.0;
    for (demo, &dt) in n.demos.iter().zip(&n.demo_dt) {
        let r = metrics::rollout(&f, &demo[0], &goal, dt, 3 * demo.len(), 1e-4);
        if n.d == 2 {
            s += metrics::sea(&r.path, demo);
        } else {
            let rs = metrics::resample_arclength(&r.path, demo.len());
            s += rs
                .iter()
                .zip(demo)
                .map(|(p, q)| p.iter().zip(q).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt())
                .sum::<f64>()
                / demo.len() as f64;
        }
        if s / nd >= bound {
            return f64::INFINITY;
        }
    }
    s / nd
}

/// Candidate metrics around `m0` for the trajectory refinement: stretch `m0` along each of
/// its eigen-directions and along rotated directions (d = 2: a small grid of shapes).
fn metric_candidates(m0: &DMatrix<f64>) -> Vec<DMatrix<f64>> {
    let d = m0.nrows();
    let mut out = Vec::new();
    if d == 2 {
        for ti in 0..8 {
            let th = std::f64::consts::PI * ti as f64 / 8.0;
            let (c, s) = (th.cos(), th.sin());
            let u = DMatrix::from_row_slice(2, 2, &[c, -s, s, c]);
            for &ratio in &[1.5, 3.0, 8.0] {
                let dgn = DMatrix::from_diagonal(&DVector::from_row_slice(&[1.0, ratio]));
                out.push(&u * dgn * u.transpose());
            }
        }
        out.push(DMatrix::identity(2, 2));
    } else {
        let e = m0.clone().symmetric_eigen();
        for i in 0..d {
            for &f in &[0.33, 3.0] {
                let v = e.eigenvectors.column(i);
                out.push(m0 + (&v * v.transpose()) * (f - 1.0) * e.eigenvalues[i]);
            }
        }
        out.push(DMatrix::identity(d, d));
    }
    out
}

/// Map a normalised model back to data units.
fn denormalise(
    n: &Norm,
    gmm_norm: &Gmm,
    gamma: f64,
    m: &DMatrix<f64>,
    a: &[DMatrix<f64>],
) -> Result<PositionModel> {
    let d = n.d;
    let (r, t) = (n.radius, n.duration);
    let a_data: Vec<DMatrix<f64>> = a.iter().map(|ak| ak / t).collect();
    // joint GMM in data units, consistent with A_k: μ_ẋ = A μ̃ R / T, Σ_ẋx = A Σ_x.
    let mut means = Vec::new();
    let mut covs = Vec::new();
    for (kk, ak) in a_data.iter().enumerate() {
        let mx_n = gmm_norm.means[kk].rows(0, d).into_owned();
        let sx_n = gmm_norm.covs[kk].slice((0, 0), (d, d)).into_owned();
        let mx = mx_n.map(|v| v * r) + DVector::from_row_slice(&n.goal);
        let sx = sx_n * (r * r);
        let mxd = ak * (&mx - DVector::from_row_slice(&n.goal));
        let sxdx = ak * &sx;
        // residual spread of ẋ around the local linear map, from the EM fit
        let syy_n = gmm_norm.covs[kk].slice((d, d), (d, d)).into_owned();
        let floor = (syy_n.trace() / d as f64).max(1e-6) * (r / t).powi(2) * 1e-2;
        let syy =
            &sxdx * sx.clone().try_inverse().unwrap_or_else(|| DMatrix::identity(d, d)) * sxdx.transpose()
                + DMatrix::identity(d, d) * floor;
        let mut mean = DVector::zeros(2 * d);
        mean.rows_mut(0, d).copy_from(&mx);
        mean.rows_mut(d, d).copy_from(&mxd);
        let mut cov = DMatrix::zeros(2 * d, 2 * d);
        cov.slice_mut((0, 0), (d, d)).copy_from(&sx);
        cov.slice_mut((d, 0), (d, d)).copy_from(&sxdx);
        cov.slice_mut((0, d), (d, d)).copy_from(&sxdx.transpose());
        cov.slice_mut((d, d), (d, d)).copy_from(&((&syy + syy.transpose()) * 0.5));
        means.push(mean);
        covs.push(cov);
    }
    let gmm = Gmm { priors: gmm_norm.priors.clone(), means, covs };
    PositionModel::from_parts(n.goal.clone(), gamma / t, m, &gmm, &a_data)
}

fn em_on(n: &Norm, opts: &TrainOptions) -> Result<Gmm> {
    let d = n.d;
    let rows: Vec<f64> = n.x.iter().zip(&n.xd).flat_map(|(x, v)| x.iter().chain(v.iter()).copied()).collect();
    let data = DMatrix::from_row_slice(n.x.len(), 2 * d, &rows);
    let em = EmOptions {
        k: opts.k,
        restarts: opts.em_restarts,
        max_iter: 150,
        tol: 1e-5,
        reg: opts.em_reg,
        seed: opts.seed,
    };
    fit_em(&data, &em).map(|f| f.gmm).map_err(|e| match e {
        LearnerError::InvalidData { what } => LearnerError::InvalidData {
            what: format!("{what} (K = {} on {} training samples)", opts.k, n.x.len()),
        },
        e => e,
    })
}

fn check_opts(opts: &TrainOptions) -> Result<()> {
    let bad = |w: String| Err(LearnerError::InvalidSetting { what: w });
    if opts.k == 0 {
        return bad("k must be at least 1 (k = 0 means automatic only in `train`)".into());
    }
    if opts.k > STACK_K * 4 {
        return bad(format!("k = {} is unreasonably large (at most {})", opts.k, STACK_K * 4));
    }
    if !(opts.gamma > 0.0 && opts.gamma.is_finite()) {
        return bad(format!("gamma must be > 0, got {}", opts.gamma));
    }
    if !(opts.eps > 0.0) {
        return bad(format!("eps must be > 0, got {}", opts.eps));
    }
    if opts.samples_per_demo < 3 {
        return bad("samples_per_demo must be at least 3".into());
    }
    Ok(())
}

/// Candidate K values of the automatic choice (`TrainOptions::k == 0`).
pub const AUTO_K: [usize; 3] = [6, 8, 10];

/// Train a certified CDSP position model; see the module docs. With `opts.k == 0` K is chosen
/// automatically from [`AUTO_K`]: the candidate whose rollouts from the demo starts best follow
/// the training demos (candidates the data cannot support are skipped).
pub fn train(set: &DemoSet, opts: &TrainOptions) -> Result<TrainReport> {
    if opts.k != 0 {
        let mut st = convex_stage(set, opts, f64::INFINITY)?;
        if opts.refine == Refine::Gradient {
            gradient_stage(&mut st, opts)?;
        }
        return finish(st.into_uncertified(opts)?, set, opts);
    }
    // K is chosen on the convex-stage models; only the chosen K gets the (costlier) gradient
    // refinement.
    let mut best: Option<Staged> = None;
    let mut last_err = None;
    for k in AUTO_K {
        // A K can only win with a score below the best so far: its candidates are scored
        // against that bound.
        let bound = best.as_ref().map_or(f64::INFINITY, |b| b.score);
        match convex_stage(set, &TrainOptions { k, ..opts.clone() }, bound) {
            Ok(st) => {
                if best.as_ref().is_none_or(|b| st.score < b.score) {
                    best = Some(st);
                }
            }
            Err(e) => last_err = Some(e),
        }
    }
    match (best, last_err) {
        (Some(mut st), _) => {
            let o = TrainOptions { k: st.k, ..opts.clone() };
            if opts.refine == Refine::Gradient {
                gradient_stage(&mut st, &o)?;
            }
            finish(st.into_uncertified(&o)?, set, &o)
        }
        (None, Some(e)) => Err(e),
        (None, None) => unreachable!("AUTO_K is not empty"),
    }
}

/// The state between the convex stage and the gradient stage of one K (normalised units).
struct Staged {
    k: usize,
    n: Norm,
    gmm: Gmm,
    m: DMatrix<f64>,
    a: Vec<DMatrix<f64>>,
    warp: Option<Warp>,
    cost: f64,
    score: f64,
    chosen: usize,
    cost_em: f64,
    cost_sdp: f64,
    solves: usize,
}

/// Steps 1–4 of the module docs for `opts.k`. Only a score below `bound` is needed: the
/// result's `score` is exact when it is below `bound`, and +∞ or some value at or above
/// `bound` otherwise.
fn convex_stage(set: &DemoSet, opts: &TrainOptions, bound: f64) -> Result<Staged> {
    check_opts(opts)?;
    if set.dim() > 16 {
        return Err(LearnerError::InvalidSetting {
            what: format!("dimension {} > 16 is not supported", set.dim()),
        });
    }
    let n = normalise(set, opts.samples_per_demo)?;
    let gmm = em_on(&n, opts)?;
    let gating = gmm.gating(0..n.d)?;
    let h: Vec<Vec<f64>> = n.x.iter().map(|x| gating.weights(x)).collect();
    let mut cx =
        Convex { n: &n, h, k: opts.k, gamma: opts.gamma, eps: opts.eps, ridge: 1e-6, solves: 0, a_ls: None };
    let gmr = gmm.gmr(0..n.d, n.d..2 * n.d)?;
    // EM/GMR cost (affine maps b_k ≠ −A_k x*, so evaluate the GMR directly)
    let cost_em = {
        let mut s = 0.0;
        for (x, xd) in n.x.iter().zip(&n.xd) {
            let y = gmr.predict(x);
            s += y.iter().zip(xd).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
        }
        0.5 * s / n.x.len() as f64
    };
    let (m0, a0) = cx.joint()?;
    let cost_sdp = cx.cost(&a0);
    let (mut best_m, mut best_a, mut best_cost, mut chosen) = (m0.clone(), a0.clone(), cost_sdp, 0usize);
    if opts.refine != Refine::None {
        let a1 = cx.a_step(&m0)?;
        let c1 = cx.cost(&a1);
        if c1 <= best_cost {
            best_a = a1;
            best_cost = c1;
        }
    }
    let mut best_score = trajectory_score(&norm_model(&n, &gmm, opts.gamma, &best_m, &best_a)?, &n, bound);
    if matches!(opts.refine, Refine::Trajectory | Refine::Gradient) {
        for (i, mc) in metric_candidates(&m0).into_iter().enumerate() {
            let Ok(ac) = cx.a_step(&mc) else { continue };
            let model = norm_model(&n, &gmm, opts.gamma, &mc, &ac)?;
            let sc = trajectory_score(&model, &n, best_score.min(bound));
            if sc < best_score {
                best_score = sc;
                best_cost = cx.cost(&ac);
                best_m = mc;
                best_a = ac;
                chosen = i + 1;
            }
        }
    }
    let solves = cx.solves;
    Ok(Staged {
        k: opts.k,
        n,
        gmm,
        m: best_m,
        a: best_a,
        warp: None,
        cost: best_cost,
        score: best_score,
        chosen,
        cost_em,
        cost_sdp,
        solves,
    })
}

/// Step 5: certified gradient refinement, kept only if the rollouts follow the demos better.
fn gradient_stage(st: &mut Staged, opts: &TrainOptions) -> Result<()> {
    if let Some((g2, a2, w2)) = gradient_refine(&st.n, &st.gmm, opts, &st.m, &st.a) {
        let mut model = norm_model(&st.n, &g2, opts.gamma, &st.m, &a2)?;
        model.warp = w2.clone();
        model.rebuild()?;
        let sc = trajectory_score(&model, &st.n, f64::INFINITY);
        if sc < st.score {
            st.score = sc;
            st.cost = cx_cost_with(&st.n, &model);
            st.gmm = g2;
            st.a = a2;
            st.warp = w2;
        }
    }
    Ok(())
}

impl Staged {
    /// Back to data units.
    fn into_uncertified(self, opts: &TrainOptions) -> Result<Uncertified> {
        let n = &self.n;
        let mut model = denormalise(n, &self.gmm, opts.gamma, &self.m, &self.a)?;
        if let Some(mut w) = self.warp {
            w.centre = n.goal.clone();
            w.scale = n.radius;
            model.warp = Some(w);
            model.rebuild()?;
        }
        let scale = (n.radius / n.duration).powi(2);
        Ok(Uncertified {
            model,
            radius: n.radius,
            duration: n.duration,
            cost_em: self.cost_em * scale,
            cost_sdp: self.cost_sdp * scale,
            cost_final: self.cost * scale,
            chosen_candidate: self.chosen,
            sdp_solves: self.solves,
        })
    }
}

/// A trained model before its certificate.
struct Uncertified {
    model: PositionModel,
    radius: f64,
    duration: f64,
    cost_em: f64,
    cost_sdp: f64,
    cost_final: f64,
    chosen_candidate: usize,
    sdp_solves: usize,
}

/// Certify; a failing model is an error, never a success.
fn finish(u: Uncertified, set: &DemoSet, opts: &TrainOptions) -> Result<TrainReport> {
    let certificate = certify(&u.model, u.radius, u.duration, opts.far_starts);
    if !certificate.ok {
        return Err(LearnerError::Certificate {
            what: format!(
                "LMI max eigenvalues {:?}, min eig M_p {:.3e}, equilibrium residual {:.3e}, \
                 far starts converged {}/{}",
                certificate.lmi_max_eig,
                certificate.m_p_min_eig,
                certificate.equilibrium_residual,
                certificate.far_starts_converged,
                certificate.far_starts_total
            ),
        });
    }
    Ok(TrainReport {
        model: u.model,
        certificate,
        cost_em: u.cost_em,
        cost_sdp: u.cost_sdp,
        cost_final: u.cost_final,
        chosen_candidate: u.chosen_candidate,
        sdp_solves: u.sdp_solves,
        warnings: set.warnings.clone(),
    })
}

/// Fit the unconstrained GMR baseline (EM on `[x; ẋ]`, no stability constraints).
pub fn train_gmr(set: &DemoSet, opts: &TrainOptions) -> Result<GmrModel> {
    check_opts(opts)?;
    let n = normalise(set, opts.samples_per_demo)?;
    let g = em_on(&n, opts)?;
    // back to data units: x = x* + R x̃, ẋ = R/T ẋ̃
    let d = n.d;
    let mut s = DVector::from_element(2 * d, n.radius);
    for i in d..2 * d {
        s[i] = n.radius / n.duration;
    }
    let sm = DMatrix::from_diagonal(&s);
    let mut off = DVector::zeros(2 * d);
    off.rows_mut(0, d).copy_from(&DVector::from_row_slice(&n.goal));
    let gmm = Gmm {
        priors: g.priors.clone(),
        means: g.means.iter().map(|m| &sm * m + &off).collect(),
        covs: g.covs.iter().map(|c| &sm * c * &sm).collect(),
    };
    let gmr = gmm.gmr(0..d, d..2 * d)?;
    Ok(GmrModel { gmm, gmr })
}

// ---------------------------------------------------------------------------------------------
// Model files

const FORMAT: &str = "cdsp.position_model";
/// Version 1: Eq. 8 in `x`. Version 2 adds the optional warp; version 3 its per-axis bump
/// widths (3-D data of unequal extents). A file is written with the lowest version that holds
/// the model, so older readers keep reading what they can, and never silently drop (or
/// misread) a feature they do not know.
const VERSION: u32 = 3;

fn file_version(model: &PositionModel) -> u32 {
    match &model.warp {
        None => 1,
        Some(w) if w.has_axis_widths() => 3,
        Some(_) => 2,
    }
}

#[derive(Serialize, Deserialize)]
struct Body {
    format: String,
    version: u32,
    model: PositionModel,
    certificate: Certificate,
}

#[derive(Serialize, Deserialize)]
struct FileRepr {
    format: String,
    version: u32,
    model: PositionModel,
    certificate: Certificate,
    /// sha256 (hex) of the canonical (compact serde_json) serialisation of the other fields.
    sha256: String,
}

/// sha256 over the canonical serialisation of model + certificate.
pub fn content_hash(model: &PositionModel, cert: &Certificate) -> String {
    let body = Body {
        format: FORMAT.into(),
        version: file_version(model),
        model: model.clone(),
        certificate: cert.clone(),
    };
    let bytes = serde_json::to_vec(&body).expect("model serialises");
    hex::encode(Sha256::digest(&bytes))
}

/// Serialise a model and its certificate to JSON text.
pub fn to_json(model: &PositionModel, cert: &Certificate) -> String {
    let f = FileRepr {
        format: FORMAT.into(),
        version: file_version(model),
        model: model.clone(),
        certificate: cert.clone(),
        sha256: content_hash(model, cert),
    };
    serde_json::to_string_pretty(&f).expect("model serialises")
}

/// Parse a model file's text; `name` is used in errors.
pub fn from_json(name: &str, text: &str) -> Result<(PositionModel, Certificate)> {
    let bf = |w: String| LearnerError::BadFile { path: name.into(), what: w };
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| bf(format!("not JSON: {e}")))?;
    if v.get("format").and_then(|f| f.as_str()) != Some(FORMAT) {
        return Err(bf(format!("not a {FORMAT} file")));
    }
    let ver = v.get("version").and_then(|f| f.as_u64()).unwrap_or(0);
    if ver == 0 || ver > VERSION as u64 {
        return Err(bf(format!("version {ver} is not supported (this build reads versions 1 to {VERSION})")));
    }
    let f: FileRepr = serde_json::from_value(v).map_err(|e| bf(format!("malformed model: {e}")))?;
    let mut model = f.model;
    if ver == 1 && model.warp.is_some() {
        return Err(bf("a version 1 file cannot carry a warp".into()));
    }
    if ver < 3 && model.warp.as_ref().is_some_and(|w| w.has_axis_widths()) {
        return Err(bf(format!("a version {ver} file cannot carry per-axis warp widths (axis_sigma)")));
    }
    let h = content_hash(&model, &f.certificate);
    if h != f.sha256 {
        return Err(bf(format!(
            "content hash mismatch (file says {}, content is {h}): edited or corrupt",
            f.sha256
        )));
    }
    model.rebuild().map_err(|e| bf(e.to_string()))?;
    if !f.certificate.ok {
        return Err(bf("the stored certificate is not ok; refusing to load an unverified model".into()));
    }
    Ok((model, f.certificate))
}

/// Write a model file.
pub fn save(path: &Path, model: &PositionModel, cert: &Certificate) -> Result<()> {
    std::fs::write(path, to_json(model, cert))
        .map_err(|e| LearnerError::Io { path: path.display().to_string(), source: e })
}

/// Read and verify a model file.
pub fn load(path: &Path) -> Result<(PositionModel, Certificate)> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| LearnerError::Io { path: path.display().to_string(), source: e })?;
    from_json(&path.display().to_string(), &text)
}
