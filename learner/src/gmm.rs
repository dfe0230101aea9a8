//! Gaussian mixture models on a joint space of any dimension: EM fitting, gating weights over an
//! input block, and Gaussian mixture regression (GMR).
//!
//! The paper (Sect. 2.4) models the joint density of `[x; ẋ]` (position) or `[ω; e]` and `ω̇`
//! (orientation) with a GMM; the dynamics use the *gating* weights
//! `h_k(x) = π_k N(x; μ_x^k, Σ_x^k) / Σ_i π_i N(x; μ_x^i, Σ_x^i)` of the input block and, for the
//! unconstrained baseline, the GMR conditional expectation
//! `E[y | x] = Σ_k h_k(x) (μ_y^k + Σ_yx^k (Σ_x^k)⁻¹ (x − μ_x^k))`.
//!
//! - [`Gmm`]: priors `π`, means `μ`, covariances `Σ` (public fields, validated by [`Gmm::new`]).
//! - [`fit_em`] with [`EmOptions`]: rows of a `samples × dim` matrix, k-means++ seeded from a
//!   ChaCha RNG, log-space E-step, covariance regularisation, restarts keeping the best
//!   log-likelihood. Degenerate data gives [`LearnerError::InvalidData`] (non-finite sample,
//!   zero variance in a dimension, fewer samples than parameters, K above the distinct points).
//! - [`Gating`]: `h(x)` over an input block, allocation-free ([`Gating::weights_into`]).
//! - [`Gmr`]: the conditional expectation, exposing the local linear maps `A_k`, `b_k`.
//!
//! ```
//! use learner::gmm::{fit_em, EmOptions};
//! use nalgebra::DMatrix;
//! // two clusters on the line y = 2x
//! let rows: Vec<f64> = (0..40)
//!     .flat_map(|i| { let x = if i < 20 { i as f64 * 0.01 } else { 5.0 + i as f64 * 0.01 }; [x, 2.0 * x + 0.001 * (i % 3) as f64] })
//!     .collect();
//! let data = DMatrix::from_row_slice(40, 2, &rows);
//! let fit = fit_em(&data, &EmOptions { k: 2, ..EmOptions::default() }).unwrap();
//! let gmr = fit.gmm.gmr(0..1, 1..2).unwrap();
//! assert!((gmr.predict(&[5.25])[0] - 10.5).abs() < 0.05);
//! let h = fit.gmm.gating(0..1).unwrap().weights(&[0.1]);
//! assert!(h.iter().any(|&w| w > 0.99));
//! ```

use crate::dim::{Dim, Dynamic, Fixed};
use crate::error::{LearnerError, Result};
use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::ops::Range;

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// A Gaussian mixture: `p(z) = Σ_k π_k N(z; μ_k, Σ_k)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Gmm {
    /// Priors `π_k ≥ 0`, summing to 1.
    pub priors: Vec<f64>,
    /// Means `μ_k` (each of length `dim`).
    pub means: Vec<DVector<f64>>,
    /// Covariances `Σ_k` (each `dim × dim`, symmetric positive definite).
    pub covs: Vec<DMatrix<f64>>,
}

/// Settings of [`fit_em`].
#[derive(Clone, Debug)]
pub struct EmOptions {
    /// Number of components K.
    pub k: usize,
    /// Independent k-means++ starts; the best final log-likelihood wins.
    pub restarts: usize,
    /// EM iteration limit per start.
    pub max_iter: usize,
    /// Stop when the mean log-likelihood per sample improves by less than this.
    pub tol: f64,
    /// Covariance regularisation: `reg · var_j` is added to diagonal entry `j`
    /// (relative to the data variance of dimension `j`, so it is unit-free).
    pub reg: f64,
    /// Seed of the ChaCha RNG driving initialisation.
    pub seed: u64,
}

impl Default for EmOptions {
    fn default() -> Self {
        EmOptions { k: 3, restarts: 3, max_iter: 200, tol: 1e-7, reg: 1e-4, seed: 1 }
    }
}

/// Result of [`fit_em`].
#[derive(Clone, Debug)]
pub struct EmFit {
    /// The fitted mixture.
    pub gmm: Gmm,
    /// Total log-likelihood of the data.
    pub log_likelihood: f64,
    /// EM iterations of the winning start.
    pub iterations: usize,
}

/// Cholesky factor of a covariance with its log-determinant; `None` if not positive definite.
fn chol(cov: &DMatrix<f64>) -> Option<(DMatrix<f64>, f64)> {
    let c = nalgebra::Cholesky::new(cov.clone())?;
    let l = c.l();
    let logdet = 2.0 * (0..l.nrows()).map(|i| l[(i, i)].ln()).sum::<f64>();
    if !logdet.is_finite() {
        return None;
    }
    Some((l, logdet))
}

/// `‖L⁻¹ v‖²` by forward substitution; `l` is row-major `d × d` with `d = v.len()`.
fn mahal(l: &[f64], v: &mut [f64]) -> f64 {
    mahal_d(Dynamic(v.len()), l, v)
}

/// Below this, `exp` rounds to exactly 0 (the smallest subnormal is `e^−744.4`).
const EXP_ZERO_BELOW: f64 = -746.0;

/// `eˣ`, without the libm call where the result is exactly 0 or 1: the same value. The
/// softmax-style sums call it with `x − max`, so one argument of each sum is 0, and components
/// far from a sample give arguments below the underflow often.
#[inline]
pub(crate) fn exp_shortcut(x: f64) -> f64 {
    if x < EXP_ZERO_BELOW {
        0.0
    } else if x == 0.0 {
        1.0
    } else {
        x.exp()
    }
}

fn log_sum_exp(v: &[f64]) -> f64 {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return m;
    }
    m + v.iter().map(|x| exp_shortcut(x - m)).sum::<f64>().ln()
}

impl Gmm {
    /// A validated mixture (priors in [0,1] summing to 1, matching dimensions, Σ_k ≻ 0).
    pub fn new(priors: Vec<f64>, means: Vec<DVector<f64>>, covs: Vec<DMatrix<f64>>) -> Result<Self> {
        let g = Gmm { priors, means, covs };
        g.validate()?;
        Ok(g)
    }

    /// Check the constraints of the paper's Eqs. 20–22 and matching shapes.
    pub fn validate(&self) -> Result<()> {
        let k = self.priors.len();
        let bad = |what: String| Err(LearnerError::InvalidData { what });
        if k == 0 {
            return bad("GMM has no components".into());
        }
        if self.means.len() != k || self.covs.len() != k {
            return bad(format!(
                "GMM has {k} priors but {} means and {} covariances",
                self.means.len(),
                self.covs.len()
            ));
        }
        let d = self.means[0].len();
        if self.priors.iter().any(|p| !(0.0..=1.0).contains(p)) {
            return bad(format!("GMM priors must lie in [0, 1], got {:?}", self.priors));
        }
        let s: f64 = self.priors.iter().sum();
        if (s - 1.0).abs() > 1e-6 {
            return bad(format!("GMM priors sum to {s}, not 1"));
        }
        for (i, (m, c)) in self.means.iter().zip(&self.covs).enumerate() {
            if m.len() != d || c.nrows() != d || c.ncols() != d {
                return bad(format!("GMM component {i}: dimension differs from component 0 ({d})"));
            }
            if m.iter().chain(c.iter()).any(|v| !v.is_finite()) {
                return bad(format!("GMM component {i} has non-finite mean or covariance"));
            }
            if chol(c).is_none() {
                return bad(format!("GMM component {i}: covariance is not positive definite"));
            }
        }
        Ok(())
    }

    /// Number of components K.
    pub fn k(&self) -> usize {
        self.priors.len()
    }

    /// Dimension of the joint space.
    pub fn dim(&self) -> usize {
        self.means.first().map_or(0, |m| m.len())
    }

    /// `log(π_k N(z; μ_k, Σ_k))` for every k.
    pub fn log_joint(&self, z: &[f64]) -> Vec<f64> {
        let mut buf = vec![0.0; z.len()];
        (0..self.k())
            .map(|k| match chol(&self.covs[k]) {
                Some((l, logdet)) => {
                    for (b, (zi, mi)) in buf.iter_mut().zip(z.iter().zip(self.means[k].iter())) {
                        *b = zi - mi;
                    }
                    // row-major
                    let lf: Vec<f64> = l.transpose().iter().copied().collect();
                    self.priors[k].ln() - 0.5 * (mahal(&lf, &mut buf) + logdet + z.len() as f64 * LN_2PI)
                }
                None => f64::NEG_INFINITY,
            })
            .collect()
    }

    /// Total log-likelihood of the rows of `data`.
    pub fn log_likelihood(&self, data: &DMatrix<f64>) -> f64 {
        (0..data.nrows())
            .map(|r| {
                let z: Vec<f64> = data.row(r).iter().copied().collect();
                log_sum_exp(&self.log_joint(&z))
            })
            .sum()
    }

    /// Gating weights `h_k(x)` of the marginal over the `input` block of dimensions.
    pub fn gating(&self, input: Range<usize>) -> Result<Gating> {
        if input.end > self.dim() || input.is_empty() {
            return Err(LearnerError::InvalidSetting {
                what: format!("gating input block {input:?} outside the GMM dimension {}", self.dim()),
            });
        }
        let priors: Vec<f64> = self.priors.clone();
        let means: Vec<DVector<f64>> =
            self.means.iter().map(|m| m.rows(input.start, input.len()).into_owned()).collect();
        let covs: Vec<DMatrix<f64>> = self
            .covs
            .iter()
            .map(|c| c.slice((input.start, input.start), (input.len(), input.len())).into_owned())
            .collect();
        Gating::new(&priors, &means, &covs)
    }

    /// The GMR conditional expectation of the `output` block given the `input` block.
    pub fn gmr(&self, input: Range<usize>, output: Range<usize>) -> Result<Gmr> {
        if output.end > self.dim() || output.is_empty() {
            return Err(LearnerError::InvalidSetting {
                what: format!("GMR output block {output:?} outside the GMM dimension {}", self.dim()),
            });
        }
        let gating = self.gating(input.clone())?;
        let (di, dout) = (input.len(), output.len());
        let mut a = Vec::new();
        let mut b = Vec::new();
        for k in 0..self.k() {
            let c = &self.covs[k];
            let sxx = c.slice((input.start, input.start), (di, di)).into_owned();
            let syx = c.slice((output.start, input.start), (dout, di)).into_owned();
            let inv = sxx.try_inverse().ok_or_else(|| LearnerError::InvalidData {
                what: format!("GMR: input covariance of component {k} is singular"),
            })?;
            let ak = syx * inv;
            let mx = self.means[k].rows(input.start, di).into_owned();
            let my = self.means[k].rows(output.start, dout).into_owned();
            b.push(my - &ak * mx);
            a.push(ak);
        }
        Ok(Gmr { gating, a, b })
    }
}

/// Gating weights `h_k(x)` of a mixture's input marginal, precomputed for fast evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Gating {
    d: usize,
    k: usize,
    /// `ln π_k − ½ ln det Σ_k` (the common `d/2 ln 2π` cancels in `h`).
    log_c: Vec<f64>,
    /// Means, flat `k × d`.
    mu: Vec<f64>,
    /// Lower Cholesky factors `L_k` (Σ_k = L_k L_kᵀ), flat `k × d × d`, row-major.
    l: Vec<f64>,
}

impl Gating {
    /// From priors, input means and input covariances (validated).
    pub fn new(priors: &[f64], means: &[DVector<f64>], covs: &[DMatrix<f64>]) -> Result<Self> {
        let k = priors.len();
        if k == 0 || means.len() != k || covs.len() != k {
            return Err(LearnerError::InvalidData {
                what: format!("gating: {k} priors, {} means, {} covariances", means.len(), covs.len()),
            });
        }
        let d = means[0].len();
        let mut log_c = Vec::with_capacity(k);
        let mut mu = Vec::with_capacity(k * d);
        let mut l = Vec::with_capacity(k * d * d);
        for i in 0..k {
            if means[i].len() != d || covs[i].nrows() != d || covs[i].ncols() != d {
                return Err(LearnerError::InvalidData {
                    what: format!("gating component {i}: dimension differs from component 0 ({d})"),
                });
            }
            let (li, logdet) = chol(&covs[i]).ok_or_else(|| LearnerError::InvalidData {
                what: format!("gating component {i}: covariance is not positive definite"),
            })?;
            if !(priors[i] > 0.0) {
                return Err(LearnerError::InvalidData {
                    what: format!("gating component {i}: prior {} must be > 0", priors[i]),
                });
            }
            log_c.push(priors[i].ln() - 0.5 * logdet);
            mu.extend(means[i].iter());
            for r in 0..d {
                for c in 0..d {
                    l.push(li[(r, c)]);
                }
            }
        }
        Ok(Gating { d, k, log_c, mu, l })
    }

    /// Input dimension.
    pub fn dim(&self) -> usize {
        self.d
    }
    /// Number of components.
    pub fn k(&self) -> usize {
        self.k
    }

    /// Unnormalised log-weights `ln(π_k N(x; μ_k, Σ_k)) + const` into `out` (length K).
    /// `x` must have length [`Gating::dim`] and `d ≤ 16`.
    #[inline]
    pub fn log_weights_into(&self, x: &[f64], out: &mut [f64]) {
        match self.d {
            2 => self.log_weights_into_d(Fixed::<2>, x, out),
            3 => self.log_weights_into_d(Fixed::<3>, x, out),
            d => self.log_weights_into_d(Dynamic(d), x, out),
        }
    }

    #[inline(always)]
    fn log_weights_into_d<D: Dim>(&self, dim: D, x: &[f64], out: &mut [f64]) {
        let d = dim.get();
        let x = &x[..d];
        let mut v = [0.0f64; 16];
        debug_assert!(d <= 16);
        for ((lc, o), (mu, l)) in self
            .log_c
            .iter()
            .zip(&mut out[..self.k])
            .zip(self.mu.chunks_exact(d).zip(self.l.chunks_exact(d * d)))
        {
            let mut s = 0.0;
            for i in 0..d {
                let mut t = x[i] - mu[i];
                for j in 0..i {
                    t -= l[i * d + j] * v[j];
                }
                t /= l[i * d + i];
                v[i] = t;
                s += t * t;
            }
            *o = lc - 0.5 * s;
        }
    }

    /// Weights `h_k(x)` (non-negative, summing to 1) into `out` (length K). No allocation.
    #[inline]
    pub fn weights_into(&self, x: &[f64], out: &mut [f64]) {
        match self.d {
            2 => self.weights_into_d(Fixed::<2>, x, out),
            3 => self.weights_into_d(Fixed::<3>, x, out),
            d => self.weights_into_d(Dynamic(d), x, out),
        }
    }

    /// [`Gating::weights_into`] for a dimension `dim` equal to [`Gating::dim`].
    #[inline(always)]
    pub(crate) fn weights_into_d<D: Dim>(&self, dim: D, x: &[f64], out: &mut [f64]) {
        self.log_weights_into_d(dim, x, out);
        let out = &mut out[..self.k];
        let m = out.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let mut s = 0.0;
        for w in out.iter_mut() {
            *w = exp_shortcut(*w - m);
            s += *w;
        }
        let inv = 1.0 / s;
        for w in out.iter_mut() {
            *w *= inv;
        }
    }

    /// Weights `h_k(x)` as a new vector.
    pub fn weights(&self, x: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.k];
        self.weights_into(x, &mut out);
        out
    }

    /// Mean of component `k`.
    pub fn mean(&self, k: usize) -> &[f64] {
        &self.mu[k * self.d..(k + 1) * self.d]
    }
}

/// Gaussian mixture regression: `E[y | x] = Σ_k h_k(x) (A_k x + b_k)`.
#[derive(Clone, Debug)]
pub struct Gmr {
    /// Gating over the input block.
    pub gating: Gating,
    /// `A_k = Σ_yx^k (Σ_x^k)⁻¹`.
    pub a: Vec<DMatrix<f64>>,
    /// `b_k = μ_y^k − A_k μ_x^k`.
    pub b: Vec<DVector<f64>>,
}

impl Gmr {
    /// The conditional expectation at `x`.
    pub fn predict(&self, x: &[f64]) -> Vec<f64> {
        let h = self.gating.weights(x);
        let xv = DVector::from_row_slice(x);
        let mut y = DVector::zeros(self.b[0].len());
        for k in 0..h.len() {
            y += (&self.a[k] * &xv + &self.b[k]) * h[k];
        }
        y.iter().copied().collect()
    }
}

/// Validate data for EM and return the per-dimension variance.
fn check_data(data: &DMatrix<f64>, k: usize) -> Result<Vec<f64>> {
    let (n, d) = data.shape();
    if k == 0 {
        return Err(LearnerError::InvalidSetting { what: "EM: K must be at least 1".into() });
    }
    if n == 0 || d == 0 {
        return Err(LearnerError::InvalidData { what: format!("EM: empty data ({n} × {d})") });
    }
    for r in 0..n {
        for c in 0..d {
            if !data[(r, c)].is_finite() {
                return Err(LearnerError::InvalidData {
                    what: format!("EM: sample {r}, dimension {c} is {}", data[(r, c)]),
                });
            }
        }
    }
    let n_params = k * (d + d * (d + 1) / 2 + 1) - 1;
    if n < n_params {
        return Err(LearnerError::InvalidData {
            what: format!(
                "EM: {n} samples are fewer than the {n_params} parameters of a {k}-component \
                 GMM in {d} dimensions; use fewer components or more data"
            ),
        });
    }
    let mut var = vec![0.0; d];
    for c in 0..d {
        let col = data.column(c);
        let mean = col.mean();
        let v = col.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        let scale = col.iter().map(|x| x.abs()).fold(0.0, f64::max).max(1e-300);
        if v <= (1e-12 * scale).powi(2) {
            return Err(LearnerError::InvalidData {
                what: format!("EM: dimension {c} has zero variance (every sample is {mean})"),
            });
        }
        var[c] = v;
    }
    // Distinct points bound K.
    let mut rows: Vec<Vec<u64>> = (0..n).map(|r| data.row(r).iter().map(|x| x.to_bits()).collect()).collect();
    rows.sort();
    rows.dedup();
    if rows.len() < k {
        return Err(LearnerError::InvalidData {
            what: format!("EM: K = {k} exceeds the {} distinct samples", rows.len()),
        });
    }
    Ok(var)
}

/// Fit a GMM to the rows of `data` (samples × dim) by EM; see the module docs.
pub fn fit_em(data: &DMatrix<f64>, opts: &EmOptions) -> Result<EmFit> {
    let var = check_data(data, opts.k)?;
    if opts.restarts == 0 || opts.max_iter == 0 {
        return Err(LearnerError::InvalidSetting {
            what: "EM: restarts and max_iter must be at least 1".into(),
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut best: Option<EmFit> = None;
    let (n, d) = data.shape();
    let z: Vec<f64> = (0..n * d).map(|i| data[(i / d, i % d)]).collect();
    for _ in 0..opts.restarts {
        let init = kmeans_pp_init(data, opts.k, &var, opts.reg, &mut rng);
        let fit = em_from(data, &z, init, &var, opts)?;
        if best.as_ref().is_none_or(|b| fit.log_likelihood > b.log_likelihood) {
            best = Some(fit);
        }
    }
    Ok(best.expect("restarts >= 1"))
}

/// k-means++ seeding on standardised data, a few Lloyd steps, then moment estimates.
fn kmeans_pp_init(data: &DMatrix<f64>, k: usize, var: &[f64], reg: f64, rng: &mut ChaCha8Rng) -> Gmm {
    let (n, d) = data.shape();
    let inv_sd: Vec<f64> = var.iter().map(|v| 1.0 / v.sqrt()).collect();
    let dist2 =
        |r: usize, c: &[f64]| -> f64 { (0..d).map(|j| ((data[(r, j)] - c[j]) * inv_sd[j]).powi(2)).sum() };
    let mut centers: Vec<Vec<f64>> = Vec::with_capacity(k);
    centers.push(data.row(rng.gen_range(0..n)).iter().copied().collect());
    let mut dmin: Vec<f64> = (0..n).map(|r| dist2(r, &centers[0])).collect();
    while centers.len() < k {
        let total: f64 = dmin.iter().sum();
        let pick = if total > 0.0 {
            let mut u = rng.gen::<f64>() * total;
            let mut idx = n - 1;
            for (i, &w) in dmin.iter().enumerate() {
                if u < w {
                    idx = i;
                    break;
                }
                u -= w;
            }
            idx
        } else {
            rng.gen_range(0..n)
        };
        let c: Vec<f64> = data.row(pick).iter().copied().collect();
        for r in 0..n {
            dmin[r] = dmin[r].min(dist2(r, &c));
        }
        centers.push(c);
    }
    let mut assign = vec![0usize; n];
    for _ in 0..10 {
        for r in 0..n {
            let mut bi = 0;
            let mut bd = f64::INFINITY;
            for (i, c) in centers.iter().enumerate() {
                let dd = dist2(r, c);
                if dd < bd {
                    bd = dd;
                    bi = i;
                }
            }
            assign[r] = bi;
        }
        for (i, c) in centers.iter_mut().enumerate() {
            let members: Vec<usize> = (0..n).filter(|&r| assign[r] == i).collect();
            if members.is_empty() {
                continue;
            }
            for j in 0..d {
                c[j] = members.iter().map(|&r| data[(r, j)]).sum::<f64>() / members.len() as f64;
            }
        }
    }
    let mut priors = Vec::with_capacity(k);
    let mut means = Vec::with_capacity(k);
    let mut covs = Vec::with_capacity(k);
    for (i, c) in centers.iter().enumerate() {
        let members: Vec<usize> = (0..n).filter(|&r| assign[r] == i).collect();
        let m = DVector::from_row_slice(c);
        let mut cov = DMatrix::zeros(d, d);
        for &r in &members {
            let v = data.row(r).transpose() - &m;
            cov += &v * v.transpose();
        }
        if members.len() > 1 {
            cov /= members.len() as f64;
        } else {
            // An empty or singleton cluster starts wide; EM will shrink it.
            cov = DMatrix::from_diagonal(&DVector::from_row_slice(var)) * 0.1;
        }
        for j in 0..d {
            cov[(j, j)] += reg * var[j];
        }
        priors.push((members.len().max(1)) as f64);
        means.push(m);
        covs.push(cov);
    }
    let s: f64 = priors.iter().sum();
    priors.iter_mut().for_each(|p| *p /= s);
    Gmm { priors, means, covs }
}

/// [`mahal`] for row-major `l` (`d × d`) and `v` (length `d`).
#[inline(always)]
fn mahal_d<D: Dim>(dim: D, l: &[f64], v: &mut [f64]) -> f64 {
    let d = dim.get();
    let (l, v) = (&l[..d * d], &mut v[..d]);
    let mut s = 0.0;
    for i in 0..d {
        let mut t = v[i];
        for j in 0..i {
            t -= l[i * d + j] * v[j];
        }
        t /= l[i * d + i];
        v[i] = t;
        s += t * t;
    }
    s
}

/// EM on the rows of `data` (`z`: the same, row-major) in the joint dimension of the mixture
/// (the position trainer's 4 and 6, the orientation trainer's 9, or any other).
fn em_from(data: &DMatrix<f64>, z: &[f64], g: Gmm, var: &[f64], opts: &EmOptions) -> Result<EmFit> {
    match data.ncols() {
        4 => em_from_d(Fixed::<4>, data, z, g, var, opts),
        6 => em_from_d(Fixed::<6>, data, z, g, var, opts),
        9 => em_from_d(Fixed::<9>, data, z, g, var, opts),
        d => em_from_d(Dynamic(d), data, z, g, var, opts),
    }
}

fn em_from_d<D: Dim>(
    dim: D,
    data: &DMatrix<f64>,
    z: &[f64],
    mut g: Gmm,
    var: &[f64],
    opts: &EmOptions,
) -> Result<EmFit> {
    let d = dim.get();
    let n = data.nrows();
    let k = g.k();
    let z = &z[..n * d];
    // Flat, row-major working copies: the E-step walks one sample at a time over every component
    // and is the hot loop of training; indexing `DMatrix`es there cost more than the arithmetic.
    let mut resp = vec![0.0; n * k];
    let mut mu = vec![0.0; k * d];
    let mut lf = vec![0.0; k * d * d];
    let mut logdet = vec![0.0; k];
    // `ln π_k`, or `None` for a component that cannot be evaluated (Σ_k not positive definite or
    // π_k = 0).
    let mut ln_prior: Vec<Option<f64>> = vec![None; k];
    let mut cov = vec![0.0; d * d];
    let mut m = vec![0.0; d];
    let mut prev = f64::NEG_INFINITY;
    let mut ll = f64::NEG_INFINITY;
    let mut iters = 0;
    let mut buf = vec![0.0; d];
    let mut lj = vec![0.0; k];
    for it in 0..opts.max_iter {
        iters = it + 1;
        // E-step (log space).
        for j in 0..k {
            ln_prior[j] = None;
            if let Some((l, ld)) = chol(&g.covs[j]) {
                if g.priors[j] > 0.0 {
                    ln_prior[j] = Some(g.priors[j].ln());
                    logdet[j] = ld;
                    for r in 0..d {
                        for c in 0..d {
                            lf[j * d * d + r * d + c] = l[(r, c)];
                        }
                    }
                    mu[j * d..(j + 1) * d].copy_from_slice(g.means[j].as_slice());
                }
            }
        }
        ll = 0.0;
        for (zr, resp_r) in z.chunks_exact(d).zip(resp.chunks_exact_mut(k)) {
            for j in 0..k {
                lj[j] = match ln_prior[j] {
                    Some(lp) => {
                        let mj = &mu[j * d..(j + 1) * d];
                        for c in 0..d {
                            buf[c] = zr[c] - mj[c];
                        }
                        lp - 0.5
                            * (mahal_d(dim, &lf[j * d * d..(j + 1) * d * d], &mut buf)
                                + logdet[j]
                                + d as f64 * LN_2PI)
                    }
                    None => f64::NEG_INFINITY,
                };
            }
            let lse = log_sum_exp(&lj);
            ll += lse;
            for j in 0..k {
                resp_r[j] = exp_shortcut(lj[j] - lse);
            }
        }
        if !ll.is_finite() {
            return Err(LearnerError::InvalidData {
                what: "EM: log-likelihood became non-finite (data too degenerate for K)".into(),
            });
        }
        if (ll - prev) / (n as f64) < opts.tol && it > 0 {
            break;
        }
        prev = ll;
        // M-step.
        for j in 0..k {
            let nk: f64 = resp.chunks_exact(k).map(|rr| rr[j]).fold(0.0, |a, b| a + b);
            if nk < 1e-8 {
                // A dead component: re-seed it on the worst-explained sample, keeping EM going.
                let row_max =
                    |r: usize| resp[r * k..(r + 1) * k].iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let worst = (0..n)
                    .max_by(|&a, &b| row_max(b).partial_cmp(&row_max(a)).unwrap_or(std::cmp::Ordering::Equal))
                    .unwrap_or(0);
                g.means[j] = data.row(worst).transpose();
                g.covs[j] = DMatrix::from_diagonal(&DVector::from_row_slice(var)) * 0.01;
                g.priors[j] = 1.0 / n as f64;
                continue;
            }
            let m = &mut m[..d];
            m.iter_mut().for_each(|v| *v = 0.0);
            for (zr, rr) in z.chunks_exact(d).zip(resp.chunks_exact(k)) {
                let w = rr[j];
                // (adding a zero term would leave every sum as it is)
                if w == 0.0 {
                    continue;
                }
                for c in 0..d {
                    m[c] += zr[c] * w;
                }
            }
            m.iter_mut().for_each(|v| *v /= nk);
            let cov = &mut cov[..d * d];
            let buf = &mut buf[..d];
            cov.iter_mut().for_each(|v| *v = 0.0);
            for (zr, rr) in z.chunks_exact(d).zip(resp.chunks_exact(k)) {
                let w = rr[j];
                if w < 1e-300 {
                    continue;
                }
                for c in 0..d {
                    buf[c] = zr[c] - m[c];
                }
                for a in 0..d {
                    for b in 0..=a {
                        cov[a * d + b] += w * buf[a] * buf[b];
                    }
                }
            }
            let cj = &mut g.covs[j];
            for a in 0..d {
                for b in 0..=a {
                    let v = cov[a * d + b] / nk;
                    cj[(a, b)] = v;
                    cj[(b, a)] = v;
                }
                cj[(a, a)] += opts.reg * var[a];
            }
            g.means[j].copy_from_slice(m);
            g.priors[j] = nk / n as f64;
        }
        let s: f64 = g.priors.iter().sum();
        g.priors.iter_mut().for_each(|p| *p /= s);
    }
    g.validate()?;
    Ok(EmFit { gmm: g, log_likelihood: ll, iterations: iters })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, Normal};

    fn blobs(seed: u64) -> DMatrix<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let nrm = Normal::new(0.0, 1.0).unwrap();
        let centers = [[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]];
        let mut rows = Vec::new();
        for i in 0..300 {
            let c = centers[i % 3];
            rows.push(c[0] + 0.5 * nrm.sample(&mut rng));
            rows.push(c[1] + 1.5 * nrm.sample(&mut rng));
        }
        DMatrix::from_row_slice(300, 2, &rows)
    }

    #[test]
    fn em_recovers_blobs_and_is_deterministic() {
        let data = blobs(3);
        let o = EmOptions { k: 3, ..EmOptions::default() };
        let a = fit_em(&data, &o).unwrap();
        let b = fit_em(&data, &o).unwrap();
        assert_eq!(a.gmm, b.gmm);
        let mut mx: Vec<(f64, f64)> = a.gmm.means.iter().map(|m| (m[0], m[1])).collect();
        mx.sort_by(|x, y| (x.0 + 2.0 * x.1).partial_cmp(&(y.0 + 2.0 * y.1)).unwrap());
        assert!((mx[0].0).abs() < 0.3 && (mx[1].0 - 10.0).abs() < 0.3 && (mx[2].1 - 10.0).abs() < 0.5);
        for (p, c) in a.gmm.priors.iter().zip(&a.gmm.covs) {
            assert!((p - 1.0 / 3.0).abs() < 0.02);
            assert!((c[(0, 0)].sqrt() - 0.5).abs() < 0.15 && (c[(1, 1)].sqrt() - 1.5).abs() < 0.3);
        }
        // EM increases the likelihood over the k-means++ start.
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let var = check_data(&data, 3).unwrap();
        let init = kmeans_pp_init(&data, 3, &var, 1e-4, &mut rng);
        // (regularisation makes EM monotone only up to a tiny slack)
        assert!(a.log_likelihood >= init.log_likelihood(&data) - 1e-3);
        assert!((a.log_likelihood - a.gmm.log_likelihood(&data)).abs() < 1e-3 * a.log_likelihood.abs());
    }

    #[test]
    fn degenerate_data_errors() {
        let mut data = blobs(1);
        let o = EmOptions { k: 2, ..EmOptions::default() };
        data[(5, 1)] = f64::NAN;
        let e = fit_em(&data, &o).unwrap_err().to_string();
        assert!(e.contains("sample 5") && e.contains("NaN"), "{e}");
        let flat = DMatrix::from_fn(50, 2, |r, c| if c == 0 { r as f64 } else { 3.0 });
        let e = fit_em(&flat, &o).unwrap_err().to_string();
        assert!(e.contains("dimension 1 has zero variance"), "{e}");
        let few = DMatrix::from_fn(8, 2, |r, c| (r * (c + 1)) as f64);
        let e = fit_em(&few, &EmOptions { k: 3, ..o.clone() }).unwrap_err().to_string();
        assert!(e.contains("fewer than"), "{e}");
        let dup = DMatrix::from_fn(40, 2, |r, c| ((r % 2) * (c + 1)) as f64);
        let e = fit_em(&dup, &EmOptions { k: 3, ..o }).unwrap_err().to_string();
        assert!(e.contains("distinct"), "{e}");
    }

    #[test]
    fn gating_matches_joint_posterior() {
        let data = blobs(2);
        let g = fit_em(&data, &EmOptions { k: 3, ..EmOptions::default() }).unwrap().gmm;
        let gate = g.gating(0..2).unwrap();
        let x = [3.0, 4.0];
        let h = gate.weights(&x);
        let lj = g.log_joint(&x);
        let lse = log_sum_exp(&lj);
        for k in 0..3 {
            assert!((h[k] - (lj[k] - lse).exp()).abs() < 1e-12);
        }
        assert!((h.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }
}
