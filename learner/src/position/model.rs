//! The CDSP position model itself (Eq. 8, optionally in warped coordinates): the
//! [`VelocityField`] trait every field implements, the stored parameters of a
//! [`PositionModel`] and its allocation-free evaluation.
//!
//! ```
//! use learner::gmm::Gmm;
//! use learner::position::{PositionModel, VelocityField};
//! use nalgebra::{DMatrix, DVector};
//! // one component, ẋ = −(x − x*)
//! let gmm = Gmm { priors: vec![1.0], means: vec![DVector::zeros(4)], covs: vec![DMatrix::identity(4, 4)] };
//! let m = PositionModel::from_parts(vec![1.0, 2.0], 0.5, &DMatrix::identity(2, 2), &gmm, &[-DMatrix::identity(2, 2)])
//!     .unwrap();
//! assert_eq!(m.velocity(&[2.0, 2.0]), vec![-1.0, 0.0]);
//! ```

use crate::dim::{Dim, Dynamic, Fixed};
use crate::error::{LearnerError, Result};
use crate::gmm::{Gating, Gmm};
use crate::warp::Warp;
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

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

/// Matrix as rows (the file format).
pub type Rows = Vec<Vec<f64>>;

pub(super) fn to_rows(m: &DMatrix<f64>) -> Rows {
    (0..m.nrows()).map(|r| m.row(r).iter().copied().collect()).collect()
}
pub(super) fn from_rows(r: &Rows) -> DMatrix<f64> {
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

/// Largest K whose gating weights live on the stack in [`PositionModel::field_into`].
pub(super) const STACK_K: usize = 64;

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
        let bad = |part: &str, problem: String| LearnerError::model("position model", part, problem);
        if d == 0 || k == 0 {
            return Err(bad(
                "goal and priors",
                format!("{d} goal coordinates and {k} components; need both ≥ 1"),
            ));
        }
        let lens = [self.a.len(), self.b.len(), self.means.len(), self.covariances.len()];
        if lens.iter().any(|&n| n != k) {
            return Err(bad("a, b, means, covariances", format!("lengths {lens:?} for {k} priors")));
        }
        if self.m_p.len() != d || self.m_p.iter().any(|r| r.len() != d) {
            return Err(bad("M_p", format!("is not {d}×{d}")));
        }
        let gmm = self.gmm();
        if gmm.dim() != 2 * d {
            return Err(bad("joint GMM", format!("has dimension {}, expected {}", gmm.dim(), 2 * d)));
        }
        gmm.validate()?;
        let gating = gmm.gating(0..d)?;
        let mut af = Vec::with_capacity(k * d * d);
        for ak in &self.a {
            if ak.len() != d || ak.iter().any(|r| r.len() != d) {
                return Err(bad("A_k", format!("is not {d}×{d}")));
            }
            for c in 0..d {
                af.extend(ak.iter().map(|r| r[c]));
            }
        }
        if af.iter().chain(self.goal.iter()).any(|v| !v.is_finite()) || !self.gamma.is_finite() {
            return Err(bad("goal, gamma, A_k", "a parameter is not finite".into()));
        }
        if let Some(w) = &mut self.warp {
            w.prepare();
        }
        if let Some(w) = &self.warp {
            w.validate()?;
            if w.d != d
                || w.centre.iter().zip(&self.goal).any(|(c, g)| (c - g).abs() > 1e-9 * (1.0 + g.abs()))
            {
                return Err(bad("warp", "not centred on the goal (it must fix x*)".into()));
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
