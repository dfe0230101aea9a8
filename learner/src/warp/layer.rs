//! One additive coupling layer of the warp ([`super::Warp`]) and its Gaussian bumps: the bump
//! factors per axis (two `exp` per axis on a uniform grid), `t(u)` with its gradient and the bump
//! values training needs, and the caches derived from the centres, widths and weights.
//!
//! ```
//! use learner::warp::Warp;
//! let w = Warp::identity(2, vec![0.0, 0.0], 1.0, 1, 8, &[(-1.0, 1.0), (-1.0, 1.0)]);
//! let layer = &w.layers[0];
//! assert_eq!((layer.j, layer.axes[0].len(), layer.weights().len()), (0, 8, 8));
//! ```

use super::MAX_PER_AXIS;
use crate::dim::{Dim, Dynamic, Fixed};
use serde::{Deserialize, Serialize};

/// One additive coupling layer: `x_j += Σ_m w_m (ψ_m(x_{−j}) − ψ_m(0))`; the bumps ψ_m are
/// Gaussians of width σ centred on the tensor grid of `axes`, so each is a product of
/// one-dimensional factors (one `exp` per axis point, not per bump).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Layer {
    /// The coordinate this layer moves.
    pub j: usize,
    /// Centres along each other coordinate (in coordinate order, skipping `j`); bump `m` sits at
    /// grid index `(m mod n₀, m div n₀)`.
    pub axes: Vec<Vec<f64>>,
    /// Bump width σ (normalised units), of every axis unless `axis_sigma` is given.
    pub sigma: f64,
    /// Bump width per axis (normalised units), when the axes' grid spacings differ (3-D data
    /// with unequal extents): each axis's factor is as wide as its own grid's spacing. Empty:
    /// `sigma` for every axis (all 2-D warps, and every file before version 3).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub axis_sigma: Vec<f64>,
    /// Weights `w_m` (set through [`Warp::set_weights`](super::Warp::set_weights), which keeps `t_goal` in step).
    pub(super) w: Vec<f64>,
    /// `Σ_m w_m ψ_m(0)`, cached by [`Warp::prepare`](super::Warp::prepare) and [`Warp::set_weights`](super::Warp::set_weights).
    #[serde(skip)]
    pub(super) t_goal: Option<f64>,
    /// The one-dimensional factors of `ψ_m(0)` (per axis, 1 beyond the axes), cached by
    /// [`Warp::prepare`](super::Warp::prepare) (derived from the centres and σ).
    #[serde(skip)]
    pub(super) goal: Option<Box<[[f64; MAX_PER_AXIS]; 2]>>,
    /// Per axis, `exp(−h²/σ²)` for centres on a uniform grid of spacing `h` (`None` otherwise),
    /// cached by [`Warp::prepare`](super::Warp::prepare): the factor of the recurrence in [`gauss_axis`].
    #[serde(skip)]
    pub(super) gamma: Vec<Option<f64>>,
    /// Per axis: the factors of this axis equal those the warp computed for the same
    /// coordinate in an earlier layer (same centres, same σ, coordinate not moved since), so an
    /// in-order pass reuses them instead of recomputing (set by [`Warp::prepare`](super::Warp::prepare)).
    #[serde(skip)]
    pub(super) reuse: [bool; 2],
}

/// Per coordinate (d ≤ 3), the one-dimensional Gaussian factors an in-order pass through the
/// layers computed last for it; see [`Layer::reuse`].
pub(super) type AxisFactors = [[f64; MAX_PER_AXIS]; 3];

/// The factors of the missing second axis of a 2-D warp's layers.
const ONES: [f64; MAX_PER_AXIS] = [1.0; MAX_PER_AXIS];

/// `exp(−h²/σ²)` for centres `c` evenly spaced by `h` (up to rounding; `inv_s2` = 1/σ²), or
/// `None` if they are not, or there are fewer than three.
pub(super) fn grid_gamma(c: &[f64], inv_s2: f64) -> Option<f64> {
    if c.len() < 3 {
        return None;
    }
    let h = c[1] - c[0];
    let tol = 1e-12 * h.abs().max(1.0);
    if c.iter().enumerate().all(|(a, &ca)| (ca - (c[0] + h * a as f64)).abs() <= tol) {
        Some((-h * h * inv_s2).exp()).filter(|g| g.is_finite())
    } else {
        None
    }
}

/// `e[a] = exp(−½ (u − c_a)²/σ²)` for every centre `c_a` of one axis. On a uniform grid
/// (`gamma` from [`grid_gamma`]) two `exp` suffice: with `d_a = u − c_a`,
/// `e_{a+1} = e_a ρ_a`, `ρ_a = exp(h d_a/σ² − ½ h²/σ²)` and `ρ_{a+1} = ρ_a γ`. Each product
/// adds a rounding, so values differ from the direct `exp` by a few ulps; where the start value
/// underflows (u very far from the first centre) or ρ overflows, every value is computed directly.
/// The hot loop of the warp: `exp` was half of a warped `f(x)`.
#[inline]
pub(super) fn gauss_axis(u: f64, c: &[f64], inv_s2: f64, gamma: Option<f64>, e: &mut [f64]) {
    if let Some(gamma) = gamma {
        let h = c[1] - c[0];
        let d0 = u - c[0];
        let e0 = (-0.5 * d0 * d0 * inv_s2).exp();
        let mut rho = ((h * d0 - 0.5 * h * h) * inv_s2).exp();
        if e0 > 1e-200 && rho.is_finite() {
            let mut v = e0;
            e[0] = v;
            for ea in e.iter_mut().take(c.len()).skip(1) {
                v *= rho;
                rho *= gamma;
                *ea = v;
            }
            return;
        }
    }
    for (ea, &ca) in e.iter_mut().zip(c) {
        let dd = u - ca;
        *ea = (-0.5 * dd * dd * inv_s2).exp();
    }
}

impl Layer {
    /// `1/σ²` of axis `q`.
    #[inline]
    pub(super) fn inv_s2(&self, q: usize) -> f64 {
        let s = self.axis_sigma.get(q).copied().unwrap_or(self.sigma);
        1.0 / (s * s)
    }

    /// The cached recurrence factor of axis `q`, or computed now if not cached.
    #[inline]
    pub(super) fn gamma_of(&self, q: usize, inv_s2: f64) -> Option<f64> {
        match self.gamma.get(q) {
            Some(&g) if self.gamma.len() == self.axes.len() => g,
            _ => grid_gamma(&self.axes[q], inv_s2),
        }
    }

    /// The factors of `ψ_m(0)`: each axis evaluated at 0 by the same code as at any other
    /// point, so that `t(goal) = 0` exactly.
    pub(super) fn goal_factors(&self) -> [[f64; MAX_PER_AXIS]; 2] {
        let mut e = [[1.0f64; MAX_PER_AXIS]; 2];
        for (q, ax) in self.axes.iter().enumerate() {
            let inv_s2 = self.inv_s2(q);
            gauss_axis(0.0, ax, inv_s2, self.gamma_of(q, inv_s2), &mut e[q]);
        }
        e
    }

    /// The layer's weights.
    pub fn weights(&self) -> &[f64] {
        &self.w
    }

    /// `Σ_b e1_b Σ_a w_ab e0_a` at the goal, in exactly the order [`Layer::eval`] sums it at any
    /// point, so that `t(goal) = 0` bit for bit.
    pub(super) fn goal_sum(&self, eg: &[[f64; MAX_PER_AXIS]; 2]) -> f64 {
        let n0 = self.axes.first().map_or(1, |a| a.len());
        let n1 = self.axes.get(1).map_or(1, |a| a.len());
        let mut t0 = 0.0;
        for (b, wb) in self.w.chunks_exact(n0).enumerate().take(n1) {
            let mut s0 = 0.0;
            for a in 0..n0 {
                s0 += wb[a] * eg[0][a];
            }
            t0 += eg[1][b] * s0;
        }
        t0
    }

    /// Refreshes the caches derived from the centres, σ and the weights.
    pub(super) fn prepare(&mut self) {
        self.gamma = self.axes.iter().enumerate().map(|(q, ax)| grid_gamma(ax, self.inv_s2(q))).collect();
        let g = self.goal_factors();
        self.t_goal = Some(self.goal_sum(&g));
        self.goal = Some(Box::new(g));
    }

    /// `t(u)`; into `grad` (length d, zero at j), `∇_x t`; into `dpsi` (one per weight), the
    /// bump values `ψ_m(u) − ψ_m(0)`. The hot path of `f(x)`. Bump `m = (a, b)` is the product
    /// `e0_a e1_b` of one-dimensional Gaussians, so `t = Σ_b e1_b Σ_a w_ab e0_a − (the same at
    /// the goal)` and `∇t` share the inner sums: two multiply-adds per bump (the goal term is cached), no bump table
    /// (`dpsi` is for training's backward pass).
    ///
    /// `fac` holds, per coordinate, the factors of the axes; with `in_order` (every earlier
    /// layer of the warp was just evaluated, in order, with the same `fac`) the axes marked in
    /// [`Layer::reuse`] are taken from it instead of recomputed: the same values, bit for bit.
    #[inline]
    pub(super) fn eval(
        &self,
        x: &[f64],
        grad: Option<&mut [f64]>,
        dpsi: Option<&mut [f64]>,
        fac: &mut AxisFactors,
        in_order: bool,
    ) -> f64 {
        let n0 = self.axes.first().map_or(1, |a| a.len());
        let n1 = self.axes.get(1).map_or(1, |a| a.len());
        // The trainer's grids (8 bumps for d = 2, 5 × 5 for d = 3) get loops of constant length.
        match (n0, n1) {
            (8, 1) => self.eval_d(Fixed::<8>, Fixed::<1>, x, grad, dpsi, fac, in_order),
            (5, 5) => self.eval_d(Fixed::<5>, Fixed::<5>, x, grad, dpsi, fac, in_order),
            _ => self.eval_d(Dynamic(n0), Dynamic(n1), x, grad, dpsi, fac, in_order),
        }
    }

    /// [`Layer::eval`] on its own (no earlier layers evaluated), e.g. for the inverse.
    pub(super) fn eval_alone(&self, x: &[f64]) -> f64 {
        let mut fac = [[0.0; MAX_PER_AXIS]; 3];
        self.eval(x, None, None, &mut fac, false)
    }

    /// [`Layer::eval`] with the grid's sizes `n0 × n1` as loop dimensions.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn eval_d<D0: Dim, D1: Dim>(
        &self,
        n0: D0,
        n1: D1,
        x: &[f64],
        grad: Option<&mut [f64]>,
        dpsi: Option<&mut [f64]>,
        fac: &mut AxisFactors,
        in_order: bool,
    ) -> f64 {
        let (n0, n1) = (n0.get(), n1.get());
        let inv_s2 = [self.inv_s2(0), self.inv_s2(1)];
        let mut u = [0.0f64; 2];
        let mut coord = [0usize; 2];
        let mut q = 0;
        for (i, &xi) in x.iter().enumerate().take(3) {
            if i != self.j && q < 2 {
                u[q] = xi;
                coord[q] = i;
                q += 1;
            }
        }
        for (q, ax) in self.axes.iter().enumerate().take(2) {
            if !(in_order && self.reuse[q]) {
                let n = if q == 0 { n0 } else { n1 };
                gauss_axis(u[q], &ax[..n], inv_s2[q], self.gamma_of(q, inv_s2[q]), &mut fac[coord[q]][..n]);
            }
        }
        let e: [&[f64; MAX_PER_AXIS]; 2] =
            [&fac[coord[0]], if self.axes.len() > 1 { &fac[coord[1]] } else { &ONES }];
        let computed;
        let eg: &[[f64; MAX_PER_AXIS]; 2] = match &self.goal {
            Some(g) => g,
            None => {
                computed = self.goal_factors();
                &computed
            }
        };
        // e0_a ∂(log e0_a)/∂u0 = −e0_a (u0 − c_a)/σ².
        let mut er0 = [0.0f64; MAX_PER_AXIS];
        if let Some(ax) = self.axes.first() {
            for (a, &c) in ax[..n0].iter().enumerate() {
                er0[a] = -e[0][a] * (u[0] - c) * inv_s2[0];
            }
        }
        let (e0, g0f) = (&e[0][..n0], &eg[0][..n0]);
        let (mut t1, mut g0, mut g1) = (0.0, 0.0, 0.0);
        for (b, wb) in self.w.chunks_exact(n0).enumerate().take(n1) {
            let (mut sw, mut sr) = (0.0, 0.0);
            for a in 0..n0 {
                let w = wb[a];
                sw += w * e0[a];
                sr += w * er0[a];
            }
            let e1 = e[1][b];
            t1 += e1 * sw;
            g0 += e1 * sr;
            if let Some(ax) = self.axes.get(1) {
                g1 += -(u[1] - ax[b]) * inv_s2[1] * e1 * sw;
            }
        }
        let t0 = match self.t_goal {
            Some(t0) => t0,
            None => self.goal_sum(eg),
        };
        if let Some(out) = dpsi {
            for b in 0..n1 {
                for a in 0..n0 {
                    out[b * n0 + a] = e0[a] * e[1][b] - g0f[a] * eg[1][b];
                }
            }
        }
        if let Some(gr) = grad {
            let g = [g0, g1];
            let mut q = 0;
            for (i, gi) in gr.iter_mut().enumerate() {
                if i == self.j {
                    *gi = 0.0;
                } else {
                    *gi = if q < 2 { g[q] } else { 0.0 };
                    q += 1;
                }
            }
        }
        // At the goal every factor equals its goal value and t1 is summed as goal_sum sums t0,
        // so t1 == t0 bit for bit.
        t1 - t0
    }
}
