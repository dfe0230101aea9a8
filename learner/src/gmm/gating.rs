//! The evaluation side of a mixture: gating weights `h_k(x)` of its input marginal
//! (allocation-free, every call of a model's `f(x)`) and Gaussian mixture regression.
//!
//! ```
//! use learner::gmm::Gating;
//! use nalgebra::{DMatrix, DVector};
//! let means = [DVector::from_vec(vec![-1.0]), DVector::from_vec(vec![1.0])];
//! let covs = [DMatrix::identity(1, 1), DMatrix::identity(1, 1)];
//! let g = Gating::new(&[0.5, 0.5], &means, &covs).unwrap();
//! let h = g.weights(&[0.0]);
//! assert!((h[0] - 0.5).abs() < 1e-15 && (h[0] + h[1] - 1.0).abs() < 1e-15);
//! ```

use super::{chol, exp_shortcut};
use crate::dim::{Dim, Dynamic, Fixed};
use crate::error::{LearnerError, Result};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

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
            return Err(LearnerError::model(
                "gating",
                "priors, means, covariances",
                format!(
                    "{k} priors, {} means, {} covariances (need as many, at least 1)",
                    means.len(),
                    covs.len()
                ),
            ));
        }
        let d = means[0].len();
        let mut log_c = Vec::with_capacity(k);
        let mut mu = Vec::with_capacity(k * d);
        let mut l = Vec::with_capacity(k * d * d);
        for i in 0..k {
            if means[i].len() != d || covs[i].nrows() != d || covs[i].ncols() != d {
                return Err(LearnerError::model(
                    "gating",
                    format!("component {i}"),
                    format!("dimension differs from component 0 ({d})"),
                ));
            }
            let (li, logdet) = chol(&covs[i]).ok_or_else(|| {
                LearnerError::model("gating", format!("component {i}"), "covariance is not positive definite")
            })?;
            if !(priors[i] > 0.0) {
                return Err(LearnerError::model(
                    "gating",
                    format!("component {i}"),
                    format!("prior {} must be > 0", priors[i]),
                ));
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
