//! Certified trajectory refinement of a CDSP position model: gradient descent on the distance
//! between rollouts and demonstrations, over the gating (`c_k`, `μ_k`, precision factors) and
//! the `A_k`, where **every iterate satisfies the contraction LMI (Eq. 17) exactly**.
//!
//! Why this keeps the guarantee: with `M_p = L Lᵀ` fixed and `Ã_k = Lᵀ A_k L⁻ᵀ`,
//! `A_kᵀ M_p + M_p A_k + γ_p M_p = L (Ã_k + Ã_kᵀ + γ_p I) Lᵀ`, so Eq. 17 holds iff the
//! symmetric part of `Ã_k` has every eigenvalue ≤ −γ_p / 2. After each step that symmetric part
//! is clamped (an exact projection in `Ã` coordinates; the skew part is untouched). The gating
//! never enters Eq. 17 (partial contraction holds for any weights `h_k ≥ 0` summing to one), so
//! its parameters are free. The equilibrium (Eq. 18) holds because the field is written in
//! `x − x*`.
//!
//! The loss is the time-aligned squared distance between an explicit-Euler rollout from each
//! demo's start and the demo (plus a tail that must sit at the goal), plus a small multiple of
//! Eq. 23 (velocity error at the training samples) so the field stays faithful near the data.
//! Gradients are exact: the discrete adjoint of the Euler recursion,
//! `λ_t = ∂ℓ/∂x_t + (I + dt J(x_t))ᵀ λ_{t+1}`, with the vector–Jacobian products of the field
//! written out below. Adam takes the steps; the best iterate is kept.
//!
//! Everything here is in the trainer's normalised units (goal at the origin, radius 1,
//! duration 1).
//!
//! ```
//! use learner::refine::{Field, Target, RefineSettings, refine};
//! // one component, ẋ = −x, one straight demo into the goal
//! let mut f = Field::new(1, 2, 0.0);
//! f.a.copy_from_slice(&[-0.5, 0.0, 0.0, -0.5]);
//! let demo: Vec<Vec<f64>> = (0..=50).map(|i| { let s = (-(i as f64) * 0.04).exp(); vec![s, 0.5 * s] }).collect();
//! let t = Target { demos: vec![demo], dt: vec![0.02] };
//! let l = nalgebra::DMatrix::identity(2, 2);
//! let before = f.loss(&t, &RefineSettings::default());
//! let r = refine(&f, &l, 0.25, &t, &RefineSettings::default());
//! assert!(r.loss <= before);
//! ```

use crate::dim::{Dim, Dynamic, Fixed};
use crate::gmm::exp_shortcut;
use crate::warp::Warp;
use nalgebra::DMatrix;

/// Precision floor `ρ` in `P_k = R_kᵀ R_k + ρ I` (keeps every gating covariance invertible).
const PRECISION_FLOOR: f64 = 1e-6;

/// The parametrised field `f(x) = Σ_k h_k(x) A_k x` (goal at the origin) with
/// `h = softmax(s)`, `s_k = c_k − ½ (x − μ_k)ᵀ P_k (x − μ_k)`, `P_k = R_kᵀ R_k + ρ I`.
#[derive(Clone, Debug)]
pub struct Field {
    /// Dimension.
    pub d: usize,
    /// Components.
    pub k: usize,
    /// Log-weights `c_k` (length K).
    pub c: Vec<f64>,
    /// Means `μ_k`, flat `K × d`.
    pub mu: Vec<f64>,
    /// Precision factors `R_k`, flat `K × d × d` row-major.
    pub r: Vec<f64>,
    /// `A_k`, flat `K × d × d` row-major.
    pub a: Vec<f64>,
    /// Optional warp `z = φ(x)` (normalised: centre 0, scale 1); the field acts on `z`.
    pub warp: Option<Warp>,
}

/// What the rollouts should follow (normalised units).
#[derive(Clone, Debug)]
pub struct Target {
    /// Demos as point sequences at a fixed step (relative to the goal).
    pub demos: Vec<Vec<Vec<f64>>>,
    /// Each demo's time step.
    pub dt: Vec<f64>,
}

/// Settings of [`refine`].
#[derive(Clone, Debug)]
pub struct RefineSettings {
    /// Adam iterations.
    pub iterations: usize,
    /// Adam step size.
    pub step: f64,
    /// Weight of the velocity (Eq. 23) term.
    pub velocity_weight: f64,
    /// Tail after each demo's end, as a fraction of its length, during which the rollout
    /// should sit at the goal.
    pub tail: f64,
    /// Strictness margin: the symmetric part of `Ã_k` is clamped to ≤ −γ/2 − margin.
    pub margin: f64,
    /// Ridge on the warp weights (keeps φ mild where the data say little).
    pub warp_ridge: f64,
}

impl Default for RefineSettings {
    fn default() -> Self {
        RefineSettings {
            iterations: 300,
            step: 0.02,
            velocity_weight: 0.01,
            tail: 0.5,
            margin: 5e-5,
            warp_ridge: 1e-5,
        }
    }
}

/// The result of [`refine`].
#[derive(Clone, Debug)]
pub struct Refined {
    /// The best field found (always satisfies Eq. 17 for `M_p = L Lᵀ`).
    pub field: Field,
    /// Its loss.
    pub loss: f64,
    /// The loss of the starting field.
    pub initial_loss: f64,
    /// Iterations run.
    pub iterations: usize,
}

/// Scratch buffers of one field evaluation, kept for the backward pass.
#[derive(Default)]
struct Eval {
    /// `x − μ_k`, flat K × d.
    u: Vec<f64>,
    /// `R_k u_k`, flat K × d.
    w: Vec<f64>,
    /// `P_k u_k`, flat K × d.
    pu: Vec<f64>,
    /// `h_k`.
    h: Vec<f64>,
    /// `A_k x`, flat K × d.
    y: Vec<f64>,
    /// `f(x)`.
    f: Vec<f64>,
}

impl Eval {
    fn new(k: usize, d: usize) -> Self {
        Eval {
            u: vec![0.0; k * d],
            w: vec![0.0; k * d],
            pu: vec![0.0; k * d],
            h: vec![0.0; k],
            y: vec![0.0; k * d],
            f: vec![0.0; d],
        }
    }
}

/// Buffers of [`Field::loss_grad`], kept across demos and Adam iterations so that a loss
/// evaluation allocates nothing once they have grown.
#[derive(Default)]
struct Work {
    /// The field evaluations along the current demo's rollout, one per Euler step: the backward
    /// pass differentiates through exactly these.
    evals: Vec<Eval>,
    /// The evaluation of the velocity term.
    e: Eval,
    /// Warped demo points, flat.
    tz: Vec<f64>,
    /// `∂ℓ/∂z` at the warped demo points, flat.
    gz: Vec<f64>,
    /// Rollout states, flat.
    zs: Vec<f64>,
    /// The warp's tape of every demo point ([`Warp::forward_norm_taped`]).
    tape: Vec<f64>,
    /// The adjoint `λ_t`.
    lam: Vec<f64>,
    /// The vector of a vector–Jacobian product, and its `Jᵀ v`.
    v: Vec<f64>,
    jt: Vec<f64>,
}

impl Field {
    /// A field with `k` components in dimension `d`, all parameters zero except unit
    /// precision factors and means at `spread · e_0 · i`.
    pub fn new(k: usize, d: usize, spread: f64) -> Self {
        let mut r = vec![0.0; k * d * d];
        for kk in 0..k {
            for i in 0..d {
                r[kk * d * d + i * d + i] = 1.0;
            }
        }
        let mut mu = vec![0.0; k * d];
        for kk in 0..k {
            mu[kk * d] = spread * kk as f64;
        }
        Field { d, k, c: vec![0.0; k], mu, r, a: vec![0.0; k * d * d], warp: None }
    }

    /// From gating means / covariances / priors and `A_k` matrices.
    pub fn from_gating(
        priors: &[f64],
        means: &[Vec<f64>],
        covs: &[DMatrix<f64>],
        a: &[DMatrix<f64>],
    ) -> Option<Self> {
        let k = priors.len();
        let d = means.first()?.len();
        let mut f = Field::new(k, d, 0.0);
        for kk in 0..k {
            let cov = &covs[kk];
            let prec = cov.clone().try_inverse()?;
            // R_k = upper Cholesky factor of P_k − ρI: P = RᵀR.
            let base = &prec - DMatrix::identity(d, d) * PRECISION_FLOOR;
            let ch =
                nalgebra::Cholesky::new(base.clone()).or_else(|| nalgebra::Cholesky::new(prec.clone()))?;
            let lo = ch.l();
            let logdet_cov = -2.0 * (0..d).map(|i| prec_chol_diag(&prec, i)).sum::<f64>();
            f.c[kk] = priors[kk].ln() - 0.5 * logdet_cov;
            for i in 0..d {
                f.mu[kk * d + i] = means[kk][i];
                for j in 0..d {
                    // R = Lᵀ
                    f.r[kk * d * d + i * d + j] = lo[(j, i)];
                }
            }
            for i in 0..d {
                for j in 0..d {
                    f.a[kk * d * d + i * d + j] = a[kk][(i, j)];
                }
            }
        }
        Some(f)
    }

    /// Gating as (priors, means, covariances) for a GMM; priors are normalised.
    pub fn to_gating(&self) -> (Vec<f64>, Vec<Vec<f64>>, Vec<DMatrix<f64>>) {
        let (k, d) = (self.k, self.d);
        let mut logp = Vec::with_capacity(k);
        let mut means = Vec::with_capacity(k);
        let mut covs = Vec::with_capacity(k);
        for kk in 0..k {
            let p = self.precision(kk);
            let logdet_p = 2.0 * (0..d).map(|i| prec_chol_diag(&p, i)).sum::<f64>();
            // s_k = c_k − ½ uᵀPu = ln π_k − ½ ln det Σ_k − ½ uᵀPu  ⇒  ln π_k = c_k − ½ ln det P_k
            logp.push(self.c[kk] - 0.5 * logdet_p);
            means.push(self.mu[kk * d..(kk + 1) * d].to_vec());
            let cov = p.try_inverse().unwrap_or_else(|| DMatrix::identity(d, d));
            covs.push((&cov + cov.transpose()) * 0.5);
        }
        let m = logp.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let z: f64 = logp.iter().map(|l| (l - m).exp()).sum();
        let priors = logp.iter().map(|l| ((l - m).exp() / z).max(1e-300)).collect();
        (priors, means, covs)
    }

    /// `A_k` as matrices.
    pub fn a_mats(&self) -> Vec<DMatrix<f64>> {
        let d = self.d;
        (0..self.k).map(|kk| DMatrix::from_row_slice(d, d, &self.a[kk * d * d..(kk + 1) * d * d])).collect()
    }

    fn precision(&self, kk: usize) -> DMatrix<f64> {
        let d = self.d;
        let r = DMatrix::from_row_slice(d, d, &self.r[kk * d * d..(kk + 1) * d * d]);
        r.transpose() * &r + DMatrix::identity(d, d) * PRECISION_FLOOR
    }

    fn n_field_params(&self) -> usize {
        self.k + self.k * self.d + 2 * self.k * self.d * self.d
    }

    fn n_params(&self) -> usize {
        self.n_field_params() + self.warp.as_ref().map_or(0, |w| w.n_weights())
    }

    fn to_vec(&self) -> Vec<f64> {
        let mut v = vec![0.0; self.n_params()];
        self.write_to(&mut v);
        v
    }

    /// The parameter vector into `v` (length [`Field::n_params`]).
    fn write_to(&self, v: &mut [f64]) {
        let mut off = 0;
        let warp = self.warp.iter().flat_map(|w| &w.layers).map(|l| l.weights());
        for part in [&self.c[..], &self.mu, &self.r, &self.a].into_iter().chain(warp) {
            v[off..off + part.len()].copy_from_slice(part);
            off += part.len();
        }
    }

    fn set_from(&mut self, v: &[f64]) {
        let (k, d) = (self.k, self.d);
        let (c, rest) = v.split_at(k);
        let (mu, rest) = rest.split_at(k * d);
        let (r, rest) = rest.split_at(k * d * d);
        let (a, wv) = rest.split_at(k * d * d);
        self.c.copy_from_slice(c);
        self.mu.copy_from_slice(mu);
        self.r.copy_from_slice(r);
        self.a.copy_from_slice(a);
        if let Some(w) = &mut self.warp {
            w.set_weights(wv);
        }
    }

    /// Evaluate `f(x)` keeping the intermediates (`dim` is `self.d`).
    #[inline(always)]
    fn eval<D: Dim>(&self, dim: D, x: &[f64], e: &mut Eval) {
        let d = dim.get();
        let x = &x[..d];
        let mut smax = f64::NEG_INFINITY;
        let per_k = self.mu.chunks_exact(d).zip(self.r.chunks_exact(d * d)).zip(self.c.iter());
        let out =
            e.u.chunks_exact_mut(d)
                .zip(e.w.chunks_exact_mut(d))
                .zip(e.pu.chunks_exact_mut(d))
                .zip(e.h.iter_mut());
        for (((mu, r), ck), (((u, w), pu), hk)) in per_k.zip(out) {
            for i in 0..d {
                u[i] = x[i] - mu[i];
            }
            for i in 0..d {
                let mut s = 0.0;
                for j in 0..d {
                    s += r[i * d + j] * u[j];
                }
                w[i] = s;
            }
            let mut q = 0.0;
            for j in 0..d {
                let mut s = PRECISION_FLOOR * u[j];
                for i in 0..d {
                    s += r[i * d + j] * w[i];
                }
                pu[j] = s;
                q += u[j] * s;
            }
            let s = ck - 0.5 * q;
            *hk = s;
            smax = smax.max(s);
        }
        let mut z = 0.0;
        for hk in e.h.iter_mut() {
            *hk = exp_shortcut(*hk - smax);
            z += *hk;
        }
        for hk in e.h.iter_mut() {
            *hk /= z;
        }
        let f = &mut e.f[..d];
        f.iter_mut().for_each(|v| *v = 0.0);
        for ((a, y), &hk) in self.a.chunks_exact(d * d).zip(e.y.chunks_exact_mut(d)).zip(&e.h) {
            for i in 0..d {
                let mut s = 0.0;
                for j in 0..d {
                    s += a[i * d + j] * x[j];
                }
                y[i] = s;
                f[i] += hk * s;
            }
        }
    }

    /// Backward through one evaluation at `x`: accumulate `vᵀ ∂f/∂θ` into `g` and `Jᵀ v` into
    /// `jt`.
    #[inline(always)]
    fn vjp<D: Dim>(&self, dim: D, x: &[f64], e: &Eval, v: &[f64], g: &mut [f64], jt: &mut [f64]) {
        let (k, d) = (self.k, dim.get());
        let (x, v, jt, f) = (&x[..d], &v[..d], &mut jt[..d], &e.f[..d]);
        let (gc, rest) = g.split_at_mut(k);
        let (gmu, rest) = rest.split_at_mut(k * d);
        let (gr, ga) = rest.split_at_mut(k * d * d);
        jt.iter_mut().for_each(|t| *t = 0.0);
        for kk in 0..k {
            let hk = e.h[kk];
            let y = &e.y[kk * d..(kk + 1) * d];
            // σ_k = h_k vᵀ(y_k − f)
            let mut sig = 0.0;
            for i in 0..d {
                sig += v[i] * (y[i] - f[i]);
            }
            sig *= hk;
            gc[kk] += sig;
            let u = &e.u[kk * d..(kk + 1) * d];
            let w = &e.w[kk * d..(kk + 1) * d];
            let pu = &e.pu[kk * d..(kk + 1) * d];
            let gmu = &mut gmu[kk * d..(kk + 1) * d];
            for i in 0..d {
                gmu[i] += sig * pu[i];
            }
            let gr = &mut gr[kk * d * d..(kk + 1) * d * d];
            let ga = &mut ga[kk * d * d..(kk + 1) * d * d];
            for i in 0..d {
                for j in 0..d {
                    gr[i * d + j] -= sig * w[i] * u[j];
                    ga[i * d + j] += hk * v[i] * x[j];
                }
            }
            let a = &self.a[kk * d * d..(kk + 1) * d * d];
            for j in 0..d {
                let mut s = 0.0;
                for i in 0..d {
                    s += a[i * d + j] * v[i];
                }
                // Σ h_k A_kᵀ v + Σ σ_k g_k with g_k = −P_k u_k
                jt[j] += hk * s - sig * pu[j];
            }
        }
    }

    /// The loss of [`refine`] (no gradient).
    pub fn loss(&self, t: &Target, s: &RefineSettings) -> f64 {
        let mut g = vec![0.0; self.n_params()];
        self.loss_grad(t, s, &mut g, false, &mut Work::default())
    }

    /// Loss, and its gradient into `g` when `want_grad`. With a warp the rollout runs in
    /// `z = φ(x)`: targets are the warped demo points, and gradients flow into φ through them.
    fn loss_grad(
        &self,
        t: &Target,
        s: &RefineSettings,
        g: &mut [f64],
        want_grad: bool,
        wk: &mut Work,
    ) -> f64 {
        match self.d {
            2 => self.loss_grad_d(Fixed::<2>, t, s, g, want_grad, wk),
            3 => self.loss_grad_d(Fixed::<3>, t, s, g, want_grad, wk),
            d => self.loss_grad_d(Dynamic(d), t, s, g, want_grad, wk),
        }
    }

    fn loss_grad_d<D: Dim>(
        &self,
        dim: D,
        t: &Target,
        s: &RefineSettings,
        g: &mut [f64],
        want_grad: bool,
        wk: &mut Work,
    ) -> f64 {
        let d = dim.get();
        g.iter_mut().for_each(|v| *v = 0.0);
        let nf = self.n_field_params();
        let tape_len = self.warp.as_ref().map_or(0, |w| w.tape_len());
        let Work { evals, e, tz, gz, zs, tape, lam, v, jt } = wk;
        for b in [&mut *lam, &mut *v, &mut *jt] {
            b.resize(d, 0.0);
        }
        if e.h.len() != self.k || e.f.len() != d {
            *e = Eval::new(self.k, d);
            evals.clear();
        }
        let mut total = 0.0;
        let nd = t.demos.len().max(1) as f64;
        for (demo, &dt) in t.demos.iter().zip(&t.dt) {
            let n = demo.len();
            if n < 2 {
                continue;
            }
            // warped demo points (and what the backward pass of φ needs)
            tz.clear();
            tape.resize(n * tape_len, 0.0);
            for (tt, p) in demo.iter().enumerate() {
                tz.extend_from_slice(p);
                if let Some(w) = &self.warp {
                    w.forward_norm_taped(
                        &mut tz[tt * d..(tt + 1) * d],
                        &mut tape[tt * tape_len..(tt + 1) * tape_len],
                    );
                }
            }
            gz.clear();
            gz.resize(n * d, 0.0);
            let steps = n - 1 + (s.tail * n as f64).round() as usize;
            let wgt = 1.0 / (nd * steps as f64);
            // Euler rollout; every step's evaluation is kept for the backward pass.
            while evals.len() < steps {
                evals.push(Eval::new(self.k, d));
            }
            zs.clear();
            zs.extend_from_slice(&tz[..d]);
            for tt in 0..steps {
                let ev = &mut evals[tt];
                self.eval(dim, &zs[tt * d..(tt + 1) * d], ev);
                zs.extend_from_within(tt * d..(tt + 1) * d);
                let z = &mut zs[(tt + 1) * d..];
                for i in 0..d {
                    z[i] += dt * ev.f[i];
                }
                if z.iter().any(|q| !q.is_finite() || q.abs() > 1e6) {
                    return f64::INFINITY;
                }
            }
            let target = |tt: usize, i: usize| if tt < n { tz[tt * d + i] } else { 0.0 };
            for tt in 1..=steps {
                for i in 0..d {
                    total += wgt * (zs[tt * d + i] - target(tt, i)).powi(2);
                }
            }
            // velocity term: f(φ(x_t)) against the finite-difference velocity of the warped demo
            let vw = s.velocity_weight / (nd * (n - 1) as f64);
            for tt in 0..n - 1 {
                let zt = &tz[tt * d..(tt + 1) * d];
                self.eval(dim, zt, e);
                for i in 0..d {
                    let r = e.f[i] - (tz[(tt + 1) * d + i] - zt[i]) / dt;
                    total += vw * r * r;
                    v[i] = 2.0 * vw * r;
                }
                if want_grad && vw > 0.0 {
                    self.vjp(dim, zt, e, v, &mut g[..nf], jt);
                    for i in 0..d {
                        gz[tt * d + i] += jt[i] + v[i] / dt;
                        gz[(tt + 1) * d + i] -= v[i] / dt;
                    }
                }
            }
            if !want_grad {
                continue;
            }
            // λ_T = ∂ℓ/∂z_T; walk back through the Euler recursion.
            for i in 0..d {
                lam[i] = 2.0 * wgt * (zs[steps * d + i] - target(steps, i));
            }
            if steps < n {
                for i in 0..d {
                    gz[steps * d + i] -= lam[i];
                }
            }
            for tt in (0..steps).rev() {
                let zt = &zs[tt * d..(tt + 1) * d];
                for i in 0..d {
                    v[i] = dt * lam[i];
                }
                self.vjp(dim, zt, &evals[tt], v, &mut g[..nf], jt);
                for i in 0..d {
                    lam[i] += jt[i];
                }
                if tt == 0 {
                    for i in 0..d {
                        gz[i] += lam[i];
                    }
                    break;
                }
                for i in 0..d {
                    let r = 2.0 * wgt * (zt[i] - target(tt, i));
                    lam[i] += r;
                    if tt < n {
                        gz[tt * d + i] -= r;
                    }
                }
            }
            if let Some(w) = &self.warp {
                for tt in 0..n {
                    w.vjp_weights_taped(
                        &tape[tt * tape_len..(tt + 1) * tape_len],
                        &mut gz[tt * d..(tt + 1) * d],
                        &mut g[nf..],
                    );
                }
            }
        }
        if let Some(w) = &self.warp {
            for (i, wi) in w.layers.iter().flat_map(|l| l.weights()).enumerate() {
                total += s.warp_ridge * wi * wi;
                g[nf + i] += 2.0 * s.warp_ridge * wi;
            }
        }
        total
    }

    /// Clamp the symmetric part of every `Ã_k = Lᵀ A_k L⁻ᵀ` to eigenvalues ≤ `cap`.
    fn project(&mut self, l: &DMatrix<f64>, l_inv: &DMatrix<f64>, cap: f64) {
        let d = self.d;
        for kk in 0..self.k {
            let a = DMatrix::from_row_slice(d, d, &self.a[kk * d * d..(kk + 1) * d * d]);
            let at = l.transpose() * &a * l_inv.transpose();
            let sym = (&at + at.transpose()) * 0.5;
            let skew = (&at - at.transpose()) * 0.5;
            let eig = sym.symmetric_eigen();
            if eig.eigenvalues.iter().all(|&ev| ev <= cap) {
                continue;
            }
            let clamped = eig.eigenvalues.map(|ev| ev.min(cap));
            let sym2 = &eig.eigenvectors * DMatrix::from_diagonal(&clamped) * eig.eigenvectors.transpose();
            let back = l_inv.transpose() * (skew + sym2) * l.transpose();
            for i in 0..d {
                for j in 0..d {
                    self.a[kk * d * d + i * d + j] = back[(i, j)];
                }
            }
        }
    }
}

/// `ln` of the i-th diagonal entry of the Cholesky factor of `p` (so Σ_i = ½ ln det p).
fn prec_chol_diag(p: &DMatrix<f64>, i: usize) -> f64 {
    match nalgebra::Cholesky::new(p.clone()) {
        Some(c) => c.l()[(i, i)].ln(),
        None => 0.0,
    }
}

/// Refine `start` (which must already satisfy Eq. 17 for `M_p = L Lᵀ` and rate `gamma`) by
/// projected Adam on the loss; see the module docs. Deterministic.
pub fn refine(start: &Field, l: &DMatrix<f64>, gamma: f64, t: &Target, s: &RefineSettings) -> Refined {
    let l_inv = l.clone().try_inverse().unwrap_or_else(|| DMatrix::identity(l.nrows(), l.ncols()));
    let cap = -0.5 * gamma - s.margin;
    let mut cur = start.clone();
    cur.project(l, &l_inv, cap);
    let np = cur.n_params();
    let mut g = vec![0.0; np];
    let mut wk = Work::default();
    let initial_loss = cur.loss_grad(t, s, &mut g, true, &mut wk);
    let (b1, b2, eps) = (0.9, 0.999, 1e-12);
    let mut m1 = vec![0.0; np];
    let mut m2 = vec![0.0; np];
    let mut theta = cur.to_vec();
    // The best iterate, as its parameter vector (`theta` always holds `cur`'s).
    let mut best = (theta.clone(), initial_loss);
    let mut loss = initial_loss;
    let mut it = 0;
    let mut step = s.step;
    while it < s.iterations {
        it += 1;
        if !loss.is_finite() {
            // Diverged (the Euler rollout left the data region): back to the best, smaller steps.
            theta.copy_from_slice(&best.0);
            cur.set_from(&theta);
            step *= 0.5;
            m1.iter_mut().for_each(|v| *v = 0.0);
            m2.iter_mut().for_each(|v| *v = 0.0);
            loss = cur.loss_grad(t, s, &mut g, true, &mut wk);
            continue;
        }
        for i in 0..np {
            m1[i] = b1 * m1[i] + (1.0 - b1) * g[i];
            m2[i] = b2 * m2[i] + (1.0 - b2) * g[i] * g[i];
            let mh = m1[i] / (1.0 - b1.powi(it as i32));
            let vh = m2[i] / (1.0 - b2.powi(it as i32));
            theta[i] -= step * mh / (vh.sqrt() + eps);
        }
        cur.set_from(&theta);
        cur.project(l, &l_inv, cap);
        cur.write_to(&mut theta);
        loss = cur.loss_grad(t, s, &mut g, true, &mut wk);
        if loss < best.1 {
            best.0.copy_from_slice(&theta);
            best.1 = loss;
        }
    }
    cur.set_from(&best.0);
    Refined { field: cur, loss: best.1, initial_loss, iterations: it }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn demo_target() -> Target {
        // an arc into the goal
        let demo: Vec<Vec<f64>> = (0..=60)
            .map(|i| {
                let s = 1.0 - i as f64 / 60.0;
                let th = 1.5 * s;
                vec![s * th.cos(), s * th.sin()]
            })
            .collect();
        Target { demos: vec![demo], dt: vec![1.0 / 60.0] }
    }

    fn warped() -> Field {
        let mut f = field();
        let mut w = Warp::identity(2, vec![0.0, 0.0], 1.0, 3, 4, &[(-1.0, 1.0), (-1.0, 1.0)]);
        let n = w.n_weights();
        w.set_weights(&(0..n).map(|i| 0.1 * (i as f64).cos()).collect::<Vec<_>>());
        f.warp = Some(w);
        f
    }

    fn field() -> Field {
        let mut f = Field::new(3, 2, 0.4);
        for kk in 0..3 {
            f.c[kk] = 0.1 * kk as f64;
            f.mu[kk * 2 + 1] = 0.2 - 0.1 * kk as f64;
            f.r[kk * 4 + 1] = 0.3;
            f.a[kk * 4..kk * 4 + 4].copy_from_slice(&[-1.0 - kk as f64, 0.5, -0.7, -2.0]);
        }
        f
    }

    #[test]
    fn gradient_matches_finite_differences() {
        for f in [field(), warped()] {
            check_gradient(&f);
        }
    }

    fn check_gradient(f: &Field) {
        let f = f.clone();
        let t = demo_target();
        let s = RefineSettings::default();
        let mut g = vec![0.0; f.n_params()];
        f.loss_grad(&t, &s, &mut g, true, &mut Work::default());
        let theta = f.to_vec();
        for i in 0..theta.len() {
            let h = 1e-6;
            let mut fp = f.clone();
            let mut tp = theta.clone();
            tp[i] += h;
            fp.set_from(&tp);
            let mut fm = f.clone();
            let mut tm = theta.clone();
            tm[i] -= h;
            fm.set_from(&tm);
            let num = (fp.loss(&t, &s) - fm.loss(&t, &s)) / (2.0 * h);
            assert!(
                (num - g[i]).abs() <= 1e-6 * (1.0 + num.abs()),
                "param {i}: analytic {} vs numeric {num}",
                g[i]
            );
        }
    }

    #[test]
    fn every_iterate_satisfies_the_lmi_and_the_loss_drops() {
        let f = field();
        let t = demo_target();
        let m = DMatrix::from_row_slice(2, 2, &[2.0, 0.5, 0.5, 1.0]);
        let l = nalgebra::Cholesky::new(m.clone()).unwrap().l();
        let gamma = 0.25;
        let r = refine(&f, &l, gamma, &t, &RefineSettings { iterations: 60, ..RefineSettings::default() });
        assert!(r.loss < r.initial_loss, "{} !< {}", r.loss, r.initial_loss);
        for a in r.field.a_mats() {
            let lmi = a.transpose() * &m + &m * &a + &m * gamma;
            let ev = lmi.symmetric_eigen().eigenvalues.max();
            assert!(ev < 0.0, "LMI eigenvalue {ev}");
        }
    }

    #[test]
    fn gating_round_trips_through_priors_and_covariances() {
        let f = field();
        let (p, mu, cov) = f.to_gating();
        let a = f.a_mats();
        let g = Field::from_gating(&p, &mu, &cov, &a).unwrap();
        let mut e1 = Eval::new(3, 2);
        let mut e2 = Eval::new(3, 2);
        for x in [[0.3, -0.2], [1.0, 0.5], [-0.4, 0.9]] {
            f.eval(Dynamic(2), &x, &mut e1);
            g.eval(Dynamic(2), &x, &mut e2);
            for i in 0..2 {
                assert!((e1.f[i] - e2.f[i]).abs() < 1e-9, "{:?} vs {:?}", e1.f, e2.f);
            }
        }
    }
}
