//! The convex stages (module docs of [`crate::position`], steps 2 and 3) on normalised data with
//! the gating `h` fixed: the joint SDP over `(Y_k = M A_k, M)` that makes Eq. 17 linear, and
//! Eq. 23 over the `A_k` alone for a fixed metric `M` (a QP with PSD cones).
//!
//! For `d = 2`, `K = 6` the joint SDP has `6 · 4 + 3` unknowns and seven 2 × 2 LMIs
//! (`Y_k + Y_kᵀ + γ M ⪯ −ε I` for each `k`, and `M ⪰ I`); its solution is contracting by
//! construction and `A_k = M⁻¹ Y_k`. [`Refine::None`](super::Refine::None) stops there; every
//! other setting also solves Eq. 23 for that `M`, which can only lower the cost:
//!
//! ```
//! # use learner::demo::{preprocess, RawDemo};
//! # let demo = |y0: f64| RawDemo {
//! #     name: format!("from y = {y0}"),
//! #     t: (0..60).map(|i| i as f64 * 0.05).collect(),
//! #     x: (0..60).map(|i| (-0.1 * i as f64).exp()).map(|s| vec![2.0 * s, y0 * s]).collect(),
//! #     xd: None,
//! # };
//! # let set = preprocess(vec![demo(1.0), demo(-1.0)]).unwrap();
//! use learner::position::{train, Refine, TrainOptions};
//! let opts = |refine| TrainOptions { k: 2, refine, ..TrainOptions::default() };
//! let joint = train(&set, &opts(Refine::None)).unwrap();
//! let paper = train(&set, &opts(Refine::Paper)).unwrap();
//! assert_eq!((joint.sdp_solves, paper.sdp_solves), (1, 2));
//! assert!(paper.cost_final <= joint.cost_final);
//! ```

use super::scaling::Norm;
use crate::error::{LearnerError, Result, SolverProblem};
use crate::sdp::{LinExpr, MatVar, SdpBuilder, SdpSettings, SymExpr};
use nalgebra::DMatrix;

/// The convex steps on normalised data with fixed gating weights `h` (n × K).
pub(super) struct Convex<'a> {
    n: &'a Norm,
    h: Vec<Vec<f64>>,
    k: usize,
    gamma: f64,
    eps: f64,
    ridge: f64,
    /// Number of SDPs solved so far.
    pub(super) solves: usize,
    /// The `M`-independent part of [`Convex::a_step`], once built.
    a_ls: Option<(SdpBuilder, Vec<MatVar>)>,
}

impl<'a> Convex<'a> {
    /// The convex steps for `k` components with gating weights `h` (one row per sample of `n`).
    pub(super) fn new(n: &'a Norm, h: Vec<Vec<f64>>, k: usize, gamma: f64, eps: f64) -> Self {
        Convex { n, h, k, gamma, eps, ridge: 1e-6, solves: 0, a_ls: None }
    }

    /// Joint SDP over `(Y_k, M)`; returns `(M, A_k)`.
    pub(super) fn joint(&mut self) -> Result<(DMatrix<f64>, Vec<DMatrix<f64>>)> {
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
            .ok_or(LearnerError::Solver { problem: SolverProblem::SingularMetric })?;
        let a = ys.iter().map(|y| &inv * sol.mat(y)).collect();
        Ok((mv, a))
    }

    /// Eq. 23 over `A_k` with `M` fixed.
    pub(super) fn a_step(&mut self, m: &DMatrix<f64>) -> Result<Vec<DMatrix<f64>>> {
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
    pub(super) fn cost(&self, a: &[DMatrix<f64>]) -> f64 {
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
