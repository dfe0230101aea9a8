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
//!   log-likelihood. Degenerate data gives [`LearnerError::Data`] (non-finite sample,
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
//!
//! One idea per file: this file (the mixture, its densities and the shared numerics),
//! `em` (fitting) and `gating` (the gating weights and GMR, evaluated on every `f(x)`).

mod em;
mod gating;

pub use em::{fit_em, EmFit, EmOptions};
pub use gating::{Gating, Gmr};

use crate::dim::{Dim, Dynamic};
use crate::error::{LearnerError, Result};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use std::ops::Range;

pub(super) const LN_2PI: f64 = 1.837_877_066_409_345_5;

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

/// Cholesky factor of a covariance with its log-determinant; `None` if not positive definite.
pub(super) fn chol(cov: &DMatrix<f64>) -> Option<(DMatrix<f64>, f64)> {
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

pub(super) fn log_sum_exp(v: &[f64]) -> f64 {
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
        let bad = |part: String, problem: String| Err(LearnerError::model("GMM", part, problem));
        if k == 0 {
            return bad("priors".into(), "no components".into());
        }
        if self.means.len() != k || self.covs.len() != k {
            return bad(
                "means, covariances".into(),
                format!("{} means and {} covariances for {k} priors", self.means.len(), self.covs.len()),
            );
        }
        let d = self.means[0].len();
        if self.priors.iter().any(|p| !(0.0..=1.0).contains(p)) {
            return bad("priors".into(), format!("{:?} must lie in [0, 1]", self.priors));
        }
        let s: f64 = self.priors.iter().sum();
        if (s - 1.0).abs() > 1e-6 {
            return bad("priors".into(), format!("sum to {s}, not 1"));
        }
        for (i, (m, c)) in self.means.iter().zip(&self.covs).enumerate() {
            if m.len() != d || c.nrows() != d || c.ncols() != d {
                return bad(format!("component {i}"), format!("dimension differs from component 0 ({d})"));
            }
            if m.iter().chain(c.iter()).any(|v| !v.is_finite()) {
                return bad(format!("component {i}"), "non-finite mean or covariance".into());
            }
            if chol(c).is_none() {
                return bad(format!("component {i}"), "covariance is not positive definite".into());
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
            return Err(LearnerError::setting(
                "gating input block",
                format!("{input:?}"),
                format!("a non-empty range within the GMM dimension {}", self.dim()),
            ));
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
            return Err(LearnerError::setting(
                "GMR output block",
                format!("{output:?}"),
                format!("a non-empty range within the GMM dimension {}", self.dim()),
            ));
        }
        let gating = self.gating(input.clone())?;
        let (di, dout) = (input.len(), output.len());
        let mut a = Vec::new();
        let mut b = Vec::new();
        for k in 0..self.k() {
            let c = &self.covs[k];
            let sxx = c.slice((input.start, input.start), (di, di)).into_owned();
            let syx = c.slice((output.start, input.start), (dout, di)).into_owned();
            let inv = sxx.try_inverse().ok_or_else(|| {
                LearnerError::model("GMR", format!("component {k}"), "input covariance is singular")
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

/// [`mahal`] for row-major `l` (`d × d`) and `v` (length `d`).
#[inline(always)]
pub(super) fn mahal_d<D: Dim>(dim: D, l: &[f64], v: &mut [f64]) -> f64 {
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

#[cfg(test)]
mod tests {
    use super::em::{check_data, kmeans_pp_init};
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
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
