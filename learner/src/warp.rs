//! A smooth global diffeomorphism `z = φ(x)` of `ℝ^d` that fixes the goal, used to widen the
//! class of motions a CDSP position model can represent while keeping its guarantee.
//!
//! Why: with a constant metric `M_p`, Eq. 8 under Eq. 17 makes `(x − x*)ᵀ M_p (x − x*)` decrease
//! along every trajectory, so a demonstration that moves away from the goal in every quadratic
//! norm (LASA's DoubleBendedLine, GShape, the Leaf shapes) cannot be reproduced. The paper names
//! this limit (Sect. 6) and proposes a state-dependent metric as future work. Here the CDSP
//! model is learned in warped coordinates instead: `ż = f(z)` is Eq. 8 with Eq. 17, and
//! `ẋ = Jφ(x)⁻¹ f(φ(x))`. Since `z(t) = φ(x(t))` and φ is a bijection with `φ(x*) = x*`,
//! every trajectory still converges to `x*` (the contraction metric in `x` is `Jφᵀ M_p Jφ`,
//! state dependent).
//!
//! φ is a composition of additive coupling layers: layer `ℓ` adds `t_ℓ(x_{−j})` to one
//! coordinate `j` using the others, `t_ℓ(u) = Σ_m w_m (ψ_m(u) − ψ_m(0_u*))` with Gaussian
//! bumps ψ_m. Each layer is invertible for **any** weights (its inverse subtracts the same
//! term), has unit-triangular Jacobian (so `Jφ` is never singular), and maps the goal to
//! itself. No constraint on the weights is needed for the guarantee.
//!
//! Coordinates: `φ(x) = c + s · φ̃((x − c) / s)` with centre `c` (the goal) and scale `s` (the
//! data radius); the layers act on the normalised `φ̃`.
//!
//! ```
//! use learner::warp::Warp;
//! let mut w = Warp::identity(2, vec![0.0, 0.0], 1.0, 4, 8, &[(-1.0, 1.0), (-1.0, 1.0)]);
//! let mut ws = w.weights();
//! ws[3] = 0.4;
//! w.set_weights(&ws);
//! let x = [0.3, -0.2];
//! let z = w.apply(&x);
//! let back = w.invert(&z);
//! assert!((back[0] - x[0]).abs() < 1e-12 && (back[1] - x[1]).abs() < 1e-12);
//! assert_eq!(w.apply(&[0.0, 0.0]), vec![0.0, 0.0]);
//! ```

use crate::dim::{Dim, Dynamic, Fixed};
use serde::{Deserialize, Serialize};

/// Most bump centres per axis (d ≤ 3: at most two other axes, so 256 bumps per layer).
pub const MAX_PER_AXIS: usize = 16;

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
    /// Weights `w_m` (set through [`Warp::set_weights`], which keeps `t_goal` in step).
    w: Vec<f64>,
    /// `Σ_m w_m ψ_m(0)`, cached by [`Warp::prepare`] and [`Warp::set_weights`].
    #[serde(skip)]
    t_goal: Option<f64>,
    /// The one-dimensional factors of `ψ_m(0)` (per axis, 1 beyond the axes), cached by
    /// [`Warp::prepare`] (derived from the centres and σ).
    #[serde(skip)]
    goal: Option<Box<[[f64; MAX_PER_AXIS]; 2]>>,
    /// Per axis, `exp(−h²/σ²)` for centres on a uniform grid of spacing `h` (`None` otherwise),
    /// cached by [`Warp::prepare`]: the factor of the recurrence in [`gauss_axis`].
    #[serde(skip)]
    gamma: Vec<Option<f64>>,
    /// Per axis: the factors of this axis equal those the warp computed for the same
    /// coordinate in an earlier layer (same centres, same σ, coordinate not moved since), so an
    /// in-order pass reuses them instead of recomputing (set by [`Warp::prepare`]).
    #[serde(skip)]
    reuse: [bool; 2],
}

/// Per coordinate (d ≤ 3), the one-dimensional Gaussian factors an in-order pass through the
/// layers computed last for it; see [`Layer::reuse`].
type AxisFactors = [[f64; MAX_PER_AXIS]; 3];

/// The factors of the missing second axis of a 2-D warp's layers.
const ONES: [f64; MAX_PER_AXIS] = [1.0; MAX_PER_AXIS];

/// `exp(−h²/σ²)` for centres `c` evenly spaced by `h` (up to rounding; `inv_s2` = 1/σ²), or
/// `None` if they are not, or there are fewer than three.
fn grid_gamma(c: &[f64], inv_s2: f64) -> Option<f64> {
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
fn gauss_axis(u: f64, c: &[f64], inv_s2: f64, gamma: Option<f64>, e: &mut [f64]) {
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

/// The warp φ; see the module docs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Warp {
    /// Dimension (2 or 3).
    pub d: usize,
    /// Centre `c` (the goal), data units.
    pub centre: Vec<f64>,
    /// Scale `s` (data units per normalised unit).
    pub scale: f64,
    /// Layers, applied in order.
    pub layers: Vec<Layer>,
    /// The layers as fixed-size arrays for [`Warp::pull_back`], when they have the trainer's
    /// shapes (built by [`Warp::prepare`] and [`Warp::set_weights`]).
    #[serde(skip)]
    fast: FastCache,
}

/// Layers with `N0 × N1` bumps on uniform grids, copied into arrays: [`FastLayer::eval`] does
/// the operations of [`Layer::eval_d`] in the same order (the same values, bit for bit) without
/// the slices, `Option`s and bounds checks of the general code, which were a third of a
/// warped `f(x)`.
#[derive(Clone, Debug)]
enum FastWarp {
    /// d = 2, 8 bumps per layer (the trainer's 2-D warp).
    G8x1(Vec<FastLayer<8, 1>>),
    /// d = 3, 5 × 5 bumps per layer (the trainer's 3-D warp).
    G5x5(Vec<FastLayer<5, 5>>),
}

/// Derived data: equal whenever the parameters are, so it takes no part in comparisons.
#[derive(Clone, Debug, Default)]
struct FastCache(Option<FastWarp>);

impl PartialEq for FastCache {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// Most layers of the fast path (their gradients live on the stack).
const FAST_MAX_LAYERS: usize = 8;

#[derive(Clone, Debug)]
struct FastLayer<const N0: usize, const N1: usize> {
    j: usize,
    /// The coordinates of the axes (the second is unused with one axis).
    coord: [usize; 2],
    /// Whether there is a second axis (d = 3).
    two_axes: bool,
    c0: [f64; N0],
    c1: [f64; N1],
    inv_s2: [f64; 2],
    gamma: [f64; 2],
    /// Weights transposed: `wt[a][b] = w_ab`.
    wt: [[f64; N1]; N0],
    t_goal: f64,
    reuse: [bool; 2],
}

impl<const N0: usize, const N1: usize> FastLayer<N0, N1> {
    /// The prepared `l` in arrays, if it has this shape on uniform grids.
    fn from_layer(l: &Layer, d: usize) -> Option<Self> {
        let two_axes = l.axes.len() == 2;
        if l.axes.len() != d - 1
            || l.axes[0].len() != N0
            || (two_axes && l.axes[1].len() != N1)
            || (!two_axes && N1 != 1)
        {
            return None;
        }
        let mut coord = [0usize; 2];
        for (q, i) in (0..d).filter(|&i| i != l.j).enumerate() {
            coord[q] = i;
        }
        let inv_s2 = [l.inv_s2(0), l.inv_s2(1)];
        let gamma = [l.gamma_of(0, inv_s2[0])?, if two_axes { l.gamma_of(1, inv_s2[1])? } else { 0.0 }];
        let mut wt = [[0.0; N1]; N0];
        for (b, wb) in l.w.chunks_exact(N0).enumerate() {
            for a in 0..N0 {
                wt[a][b] = wb[a];
            }
        }
        Some(FastLayer {
            j: l.j,
            coord,
            two_axes,
            c0: l.axes[0][..].try_into().ok()?,
            c1: if two_axes { l.axes[1][..].try_into().ok()? } else { [0.0; N1] },
            inv_s2,
            gamma,
            wt,
            t_goal: l.t_goal?,
            reuse: l.reuse,
        })
    }

    /// `t(y)`, and `∇t` into `grad`; `fac` as in [`Layer::eval`] for an in-order pass.
    #[inline(always)]
    fn eval<const D: usize>(&self, y: &[f64; D], grad: &mut [f64; D], fac: &mut [[f64; 8]; 3]) -> f64 {
        let u0 = y[self.coord[0]];
        let u1 = if self.two_axes { y[self.coord[1]] } else { 0.0 };
        if !self.reuse[0] {
            gauss_axis(u0, &self.c0, self.inv_s2[0], Some(self.gamma[0]), &mut fac[self.coord[0]][..N0]);
        }
        if self.two_axes && !self.reuse[1] {
            gauss_axis(u1, &self.c1, self.inv_s2[1], Some(self.gamma[1]), &mut fac[self.coord[1]][..N1]);
        }
        let e0: [f64; N0] = fac[self.coord[0]][..N0].try_into().expect("N0 ≤ 8");
        let e1: [f64; N1] =
            if self.two_axes { fac[self.coord[1]][..N1].try_into().expect("N1 ≤ 8") } else { [1.0; N1] };
        let mut er0 = [0.0f64; N0];
        for a in 0..N0 {
            er0[a] = -e0[a] * (u0 - self.c0[a]) * self.inv_s2[0];
        }
        // sw_b = Σ_a w_ab e0_a and sr_b = Σ_a w_ab er0_a for every b at once, over the
        // transposed weights: the loop over b is contiguous, so it runs in SIMD lanes; each lane
        // adds in the order a = 0, 1, …, as the scalar code does.
        let mut sw = [0.0f64; N1];
        let mut sr = [0.0f64; N1];
        for a in 0..N0 {
            let (e, r) = (e0[a], er0[a]);
            let wa = &self.wt[a];
            for b in 0..N1 {
                sw[b] += wa[b] * e;
                sr[b] += wa[b] * r;
            }
        }
        let (mut t1, mut g0, mut g1) = (0.0, 0.0, 0.0);
        for b in 0..N1 {
            t1 += e1[b] * sw[b];
            g0 += e1[b] * sr[b];
            if self.two_axes {
                g1 += -(u1 - self.c1[b]) * self.inv_s2[1] * e1[b] * sw[b];
            }
        }
        grad[self.j] = 0.0;
        grad[self.coord[0]] = g0;
        if self.two_axes {
            grad[self.coord[1]] = g1;
        }
        t1 - self.t_goal
    }
}

impl Layer {
    /// `1/σ²` of axis `q`.
    #[inline]
    fn inv_s2(&self, q: usize) -> f64 {
        let s = self.axis_sigma.get(q).copied().unwrap_or(self.sigma);
        1.0 / (s * s)
    }

    /// The cached recurrence factor of axis `q`, or computed now if not cached.
    #[inline]
    fn gamma_of(&self, q: usize, inv_s2: f64) -> Option<f64> {
        match self.gamma.get(q) {
            Some(&g) if self.gamma.len() == self.axes.len() => g,
            _ => grid_gamma(&self.axes[q], inv_s2),
        }
    }

    /// The factors of `ψ_m(0)`: each axis evaluated at 0 by the same code as at any other
    /// point, so that `t(goal) = 0` exactly.
    fn goal_factors(&self) -> [[f64; MAX_PER_AXIS]; 2] {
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
    fn goal_sum(&self, eg: &[[f64; MAX_PER_AXIS]; 2]) -> f64 {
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
    fn prepare(&mut self) {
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
    fn eval(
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
    fn eval_alone(&self, x: &[f64]) -> f64 {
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

impl Warp {
    /// The identity warp with `layers` coupling layers (cycling over the coordinates) and
    /// `per_axis` bump centres per other coordinate on a grid over `range` (normalised units,
    /// one `(lo, hi)` per coordinate). Each axis's bumps are as wide as its grid's spacing;
    /// where a layer's axes share one spacing that is its single `sigma`, otherwise `sigma` is
    /// the smallest and `axis_sigma` has one width per axis. Since an axis's grid and width then
    /// depend only on its coordinate, an in-order pass computes each coordinate's factors once
    /// per change of that coordinate (see [`Layer::reuse`]), not once per layer that reads it.
    pub fn identity(
        d: usize,
        centre: Vec<f64>,
        scale: f64,
        layers: usize,
        per_axis: usize,
        range: &[(f64, f64)],
    ) -> Self {
        let mut out = Vec::with_capacity(layers);
        let per_axis = per_axis.clamp(1, MAX_PER_AXIS);
        for l in 0..layers {
            let j = l % d;
            let mut axes = Vec::new();
            let mut widths = Vec::new();
            for (i, &(lo, hi)) in range.iter().enumerate().take(d) {
                if i == j {
                    continue;
                }
                let step = if per_axis > 1 { (hi - lo) / (per_axis - 1) as f64 } else { hi - lo };
                widths.push(step.abs().max(1e-6));
                axes.push((0..per_axis).map(|a| lo + step * a as f64).collect::<Vec<f64>>());
            }
            let n = axes.iter().map(|a| a.len()).product();
            let spacing = widths.iter().copied().fold(f64::INFINITY, f64::min);
            let sigma = if spacing.is_finite() { spacing } else { 1.0 };
            let axis_sigma =
                if widths.iter().all(|w| w.to_bits() == sigma.to_bits()) { Vec::new() } else { widths };
            out.push(Layer {
                j,
                axes,
                sigma,
                axis_sigma,
                w: vec![0.0; n],
                t_goal: None,
                goal: None,
                gamma: Vec::new(),
                reuse: [false; 2],
            });
        }
        let mut w = Warp { d, centre, scale, layers: out, fast: FastCache::default() };
        w.prepare();
        w
    }

    /// Cache what the centres, σ and the weights determine: the goal values, the grid recurrence
    /// factors and `t(goal)` (call after deserialising).
    pub fn prepare(&mut self) {
        for l in &mut self.layers {
            l.prepare();
        }
        // Which axes an in-order pass can take from the factors an earlier layer computed:
        // `last[i]` is the (layer, axis) that last computed coordinate i's factors, cleared when
        // a layer moves coordinate i.
        let mut last: [Option<(usize, usize)>; 3] = [None; 3];
        for li in 0..self.layers.len() {
            let mut reuse = [false; 2];
            let l = &self.layers[li];
            let coords = (0..self.d.min(3)).filter(|&i| i != l.j);
            for (q, i) in coords.enumerate().take(l.axes.len().min(2)) {
                reuse[q] = last[i].is_some_and(|(pl, pq)| {
                    let p = &self.layers[pl];
                    p.inv_s2(pq).to_bits() == l.inv_s2(q).to_bits()
                        && p.axes[pq].len() == l.axes[q].len()
                        && p.axes[pq].iter().zip(&l.axes[q]).all(|(a, b)| a.to_bits() == b.to_bits())
                });
                last[i] = Some((li, q));
            }
            if let Some(s) = last.get_mut(l.j) {
                *s = None;
            }
            self.layers[li].reuse = reuse;
        }
        self.build_fast();
    }

    /// Copy the layers into [`FastWarp`] if they have one of its shapes.
    fn build_fast(&mut self) {
        let d = self.d;
        let all = |ls: &[Layer]| ls.len() <= FAST_MAX_LAYERS && !ls.is_empty();
        self.fast = FastCache(match d {
            2 if all(&self.layers) => self
                .layers
                .iter()
                .map(|l| FastLayer::from_layer(l, d))
                .collect::<Option<Vec<_>>>()
                .map(FastWarp::G8x1),
            3 if all(&self.layers) => self
                .layers
                .iter()
                .map(|l| FastLayer::from_layer(l, d))
                .collect::<Option<Vec<_>>>()
                .map(FastWarp::G5x5),
            _ => None,
        });
    }

    /// [`Warp::pull_back`] through fixed-size layers (`D` = d); the same operations in the
    /// same order as the general code.
    #[inline(always)]
    fn pull_back_fast<const D: usize, const N0: usize, const N1: usize, F: FnMut(&[f64], &mut [f64])>(
        &self,
        layers: &[FastLayer<N0, N1>],
        x: &[f64],
        out: &mut [f64],
        mut field: F,
    ) {
        let mut y = [0.0f64; D];
        for i in 0..D {
            y[i] = (x[i] - self.centre[i]) / self.scale;
        }
        let mut fac = [[0.0f64; 8]; 3];
        let mut grads = [[0.0f64; D]; FAST_MAX_LAYERS];
        for (l, g) in layers.iter().zip(grads.iter_mut()) {
            let t = l.eval(&y, g, &mut fac);
            y[l.j] += t;
        }
        let mut z = [0.0f64; D];
        for i in 0..D {
            z[i] = self.centre[i] + self.scale * y[i];
        }
        let out = &mut out[..D];
        field(&z, out);
        for (l, g) in layers.iter().zip(grads.iter()).rev() {
            let mut s = 0.0;
            for i in 0..D {
                s += g[i] * out[i];
            }
            out[l.j] -= s;
        }
    }

    /// Number of weights.
    pub fn n_weights(&self) -> usize {
        self.layers.iter().map(|l| l.w.len()).sum()
    }

    /// Does any layer have per-axis bump widths (a model-file version 3 feature)?
    pub fn has_axis_widths(&self) -> bool {
        self.layers.iter().any(|l| !l.axis_sigma.is_empty())
    }

    /// Is every weight zero (φ = identity)?
    pub fn is_identity(&self) -> bool {
        self.layers.iter().all(|l| l.w.iter().all(|&w| w == 0.0))
    }

    /// Check shapes and finiteness; `what` names the problem.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if !(2..=3).contains(&self.d) || self.centre.len() != self.d {
            return Err(format!(
                "warp: dimension {} (2 or 3 supported) with a centre of length {}",
                self.d,
                self.centre.len()
            ));
        }
        if !(self.scale > 0.0 && self.scale.is_finite()) {
            return Err(format!("warp: scale {} must be > 0", self.scale));
        }
        for (i, l) in self.layers.iter().enumerate() {
            let n: usize = l.axes.iter().map(|a| a.len()).product();
            if l.j >= self.d
                || l.axes.len() != self.d - 1
                || l.axes.iter().any(|a| a.is_empty() || a.len() > MAX_PER_AXIS)
                || n != l.w.len()
            {
                return Err(format!(
                    "warp layer {i}: coordinate {}, {} axes of sizes {:?} (1..={MAX_PER_AXIS} each) for {} weights",
                    l.j,
                    l.axes.len(),
                    l.axes.iter().map(|a| a.len()).collect::<Vec<_>>(),
                    l.w.len()
                ));
            }
            if !l.axis_sigma.is_empty() && l.axis_sigma.len() != l.axes.len() {
                return Err(format!(
                    "warp layer {i}: {} bump widths for {} axes",
                    l.axis_sigma.len(),
                    l.axes.len()
                ));
            }
            if !(l.sigma > 0.0)
                || l.axis_sigma.iter().any(|&s| !(s > 0.0))
                || l.w.iter().chain(l.axes.iter().flatten()).chain(&l.axis_sigma).any(|v| !v.is_finite())
            {
                return Err(format!("warp layer {i}: non-finite or non-positive parameters"));
            }
        }
        Ok(())
    }

    /// `φ̃` on normalised coordinates, in place.
    pub fn forward_norm(&self, x: &mut [f64]) {
        let mut fac = [[0.0; MAX_PER_AXIS]; 3];
        for l in &self.layers {
            let t = l.eval(x, None, None, &mut fac, true);
            x[l.j] += t;
        }
    }

    /// `φ(x)` in data units.
    pub fn apply(&self, x: &[f64]) -> Vec<f64> {
        let mut y: Vec<f64> = x.iter().zip(&self.centre).map(|(a, c)| (a - c) / self.scale).collect();
        self.forward_norm(&mut y);
        y.iter().zip(&self.centre).map(|(a, c)| c + self.scale * a).collect()
    }

    /// `φ⁻¹(z)` in data units (exact: each layer subtracts its own term).
    pub fn invert(&self, z: &[f64]) -> Vec<f64> {
        let mut y: Vec<f64> = z.iter().zip(&self.centre).map(|(a, c)| (a - c) / self.scale).collect();
        for l in self.layers.iter().rev() {
            let t = l.eval_alone(&y);
            y[l.j] -= t;
        }
        y.iter().zip(&self.centre).map(|(a, c)| c + self.scale * a).collect()
    }

    /// `z = φ(x)` (data units) and `v = Jφ(x)⁻¹ f` for the `f` that `field` returns at `z`.
    /// `x` and `out` have length d ≤ 16.
    #[inline]
    pub fn pull_back<F: FnMut(&[f64], &mut [f64])>(&self, x: &[f64], out: &mut [f64], field: F) {
        match &self.fast.0 {
            Some(FastWarp::G8x1(ls)) => self.pull_back_fast::<2, 8, 1, F>(ls, x, out, field),
            Some(FastWarp::G5x5(ls)) => self.pull_back_fast::<3, 5, 5, F>(ls, x, out, field),
            None => self.pull_back_general(x, out, field),
        }
    }

    /// [`Warp::pull_back`] for any layer shapes.
    fn pull_back_general<F: FnMut(&[f64], &mut [f64])>(&self, x: &[f64], out: &mut [f64], mut field: F) {
        let d = self.d;
        let nl = self.layers.len();
        // Gradients of every layer at its input, for the inverse Jacobian (on the stack up to 64
        // values, e.g. 16 layers in 3-D, more on the heap: zeroing a bigger buffer on every call
        // cost more than the arithmetic of a layer).
        let mut gbuf = [0.0f64; 64];
        let mut gvec;
        let grads: &mut [f64] = if nl * d <= gbuf.len() {
            &mut gbuf[..nl * d]
        } else {
            gvec = vec![0.0; nl * d];
            &mut gvec
        };
        let mut y = [0.0f64; 16];
        for i in 0..d {
            y[i] = (x[i] - self.centre[i]) / self.scale;
        }
        let mut fac = [[0.0; MAX_PER_AXIS]; 3];
        for (li, l) in self.layers.iter().enumerate() {
            let t = l.eval(&y[..d], Some(&mut grads[li * d..(li + 1) * d]), None, &mut fac, true);
            y[l.j] += t;
        }
        let mut z = [0.0f64; 16];
        for i in 0..d {
            z[i] = self.centre[i] + self.scale * y[i];
        }
        field(&z[..d], out);
        // Jφ = J_L ⋯ J_1 with J_ℓ = I + e_j gᵀ (g_j = 0), so J_ℓ⁻¹ = I − e_j gᵀ.
        for (li, l) in self.layers.iter().enumerate().rev() {
            let g = &grads[li * d..(li + 1) * d];
            let mut s = 0.0;
            for i in 0..d {
                s += g[i] * out[i];
            }
            out[l.j] -= s;
        }
    }

    /// Length of one point's record in [`Warp::forward_norm_taped`].
    pub fn tape_len(&self) -> usize {
        self.layers.iter().map(|l| l.w.len() + self.d).sum()
    }

    /// [`Warp::forward_norm`], also recording into `tape` (length [`Warp::tape_len`]) what the
    /// backward pass needs of every layer at its input: the bump values `ψ_m − ψ_m(0)` and
    /// `∇t`. Training warps each demo point once per loss evaluation and differentiates through
    /// the same layer evaluations instead of recomputing them.
    pub fn forward_norm_taped(&self, x: &mut [f64], tape: &mut [f64]) {
        let d = self.d;
        let mut off = 0;
        let mut fac = [[0.0; MAX_PER_AXIS]; 3];
        for l in &self.layers {
            let nw = l.w.len();
            let (dpsi, rest) = tape[off..off + nw + d].split_at_mut(nw);
            let t = l.eval(x, Some(rest), Some(dpsi), &mut fac, true);
            x[l.j] += t;
            off += nw + d;
        }
    }

    /// Backward pass of `φ̃` through a point's `tape` from [`Warp::forward_norm_taped`]: given
    /// `∂L/∂z` in `gz` (destroyed), add `∂L/∂w` into `gw` (flat over layers, in order).
    pub fn vjp_weights_taped(&self, tape: &[f64], gz: &mut [f64], gw: &mut [f64]) {
        let d = self.d;
        let mut off = self.n_weights();
        let mut toff = tape.len();
        for l in self.layers.iter().rev() {
            let nw = l.w.len();
            off -= nw;
            toff -= nw + d;
            let (dpsi, g) = tape[toff..toff + nw + d].split_at(nw);
            let gj = gz[l.j];
            if gj != 0.0 {
                for m in 0..nw {
                    gw[off + m] += gj * dpsi[m];
                }
                for i in 0..d {
                    gz[i] += gj * g[i];
                }
            }
        }
    }

    /// All weights, flat over layers.
    pub fn weights(&self) -> Vec<f64> {
        self.layers.iter().flat_map(|l| l.w.iter().copied()).collect()
    }

    /// Set all weights from a flat slice.
    pub fn set_weights(&mut self, w: &[f64]) {
        let mut off = 0;
        for l in &mut self.layers {
            let n = l.w.len();
            l.w.copy_from_slice(&w[off..off + n]);
            // Without cached goal factors (not prepared) eval sums the goal term itself.
            l.t_goal = l.goal.as_deref().map(|g| l.goal_sum(g));
            off += n;
        }
        self.build_fast();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn warp(d: usize) -> Warp {
        let mut w = Warp::identity(d, vec![0.5; d], 2.0, 5, 4, &vec![(-1.0, 1.0); d]);
        let n = w.n_weights();
        let ws: Vec<f64> = (0..n).map(|i| 0.3 * ((i as f64) * 1.7).sin()).collect();
        w.set_weights(&ws);
        w
    }

    /// The trainer's shapes: 8 bumps in 2-D, 5 × 5 in 3-D, here with unequal extents per axis.
    fn trainer_shaped(d: usize) -> Warp {
        let range: Vec<(f64, f64)> = (0..d).map(|i| (-1.0 - 0.3 * i as f64, 0.8 + 0.45 * i as f64)).collect();
        let mut w = Warp::identity(d, vec![0.2; d], 1.5, 4, if d == 2 { 8 } else { 5 }, &range);
        let n = w.n_weights();
        w.set_weights(&(0..n).map(|i| 0.25 * ((i as f64) * 0.9).sin()).collect::<Vec<_>>());
        w
    }

    #[test]
    fn fast_path_and_factor_reuse_give_the_general_values_bit_for_bit() {
        for d in [2, 3] {
            let w = trainer_shaped(d);
            assert!(w.fast.0.is_some(), "d = {d}: the trainer's shapes take the fast path");
            assert_eq!(w.has_axis_widths(), d == 3, "unequal extents give per-axis widths in 3-D only");
            if d == 3 {
                // Layers move x0, x1, x2, x0: layer 1 reads x2 as layer 0 left it, layer 2
                // reads x0 as layer 1 did, layer 3 reads x1 as layer 2 did.
                let r: Vec<[bool; 2]> = w.layers.iter().map(|l| l.reuse).collect();
                assert_eq!(r, vec![[false, false], [false, true], [true, false], [true, false]]);
            }
            let field = |z: &[f64], o: &mut [f64]| {
                for i in 0..z.len() {
                    o[i] = -z[i] + 0.3 * z[(i + 1) % z.len()].sin();
                }
            };
            for s in 0..200 {
                let x: Vec<f64> = (0..d).map(|i| ((s * 7 + i * 3) as f64 * 0.37).sin() * 2.5).collect();
                let (mut a, mut b) = (vec![0.0; d], vec![0.0; d]);
                w.pull_back(&x, &mut a, field);
                w.pull_back_general(&x, &mut b, field);
                assert_eq!(
                    a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    b.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    "d = {d}, x = {x:?}"
                );
                // An in-order pass (reusing factors) against each layer on its own.
                let mut y = x.clone();
                w.forward_norm(&mut y);
                let mut y2 = x.clone();
                for l in &w.layers {
                    let t = l.eval_alone(&y2);
                    y2[l.j] += t;
                }
                assert_eq!(y, y2, "d = {d}");
            }
        }
    }

    #[test]
    fn gaussian_recurrence_matches_direct_exp() {
        let c: Vec<f64> = (0..8).map(|a| -1.2 + a as f64 * (2.4 / 7.0)).collect();
        let s = 2.4 / 7.0;
        let inv_s2 = 1.0 / (s * s);
        let g = grid_gamma(&c, inv_s2);
        assert!(g.is_some());
        assert!(grid_gamma(&[0.0, 0.1, 0.3], inv_s2).is_none(), "uneven centres use exp directly");
        for &u in &[-3.0, -1.2, -0.31, 0.0, 0.5, 1.2, 2.9, 40.0, -1e3] {
            let mut e = [0.0; MAX_PER_AXIS];
            gauss_axis(u, &c, inv_s2, g, &mut e);
            for (a, &ca) in c.iter().enumerate() {
                let direct = (-0.5 * (u - ca) * (u - ca) * inv_s2).exp();
                // Relative to the bump height 1 (what the weights multiply): a few ulps.
                assert!(
                    (e[a] - direct).abs() <= 1e-13 * direct + 1e-16,
                    "u {u}, centre {a}: {} vs {direct}",
                    e[a]
                );
            }
        }
    }

    #[test]
    fn inverse_and_goal_are_exact() {
        for d in [2, 3] {
            let w = warp(d);
            assert_eq!(w.apply(&vec![0.5; d]), vec![0.5; d]);
            for s in 0..20 {
                let x: Vec<f64> = (0..d).map(|i| ((s * 7 + i * 3) as f64).sin() * 3.0).collect();
                let back = w.invert(&w.apply(&x));
                for i in 0..d {
                    assert!((back[i] - x[i]).abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn pull_back_inverts_the_jacobian() {
        for d in [2, 3] {
            let w = warp(d);
            let x: Vec<f64> = (0..d).map(|i| 0.2 + 0.4 * i as f64).collect();
            let f: Vec<f64> = (0..d).map(|i| 1.0 - 0.7 * i as f64).collect();
            let mut v = vec![0.0; d];
            w.pull_back(&x, &mut v, |_: &[f64], o: &mut [f64]| o.copy_from_slice(&f));
            // Jφ v ≈ f by central differences of φ along v
            let h = 1e-6;
            let xp: Vec<f64> = x.iter().zip(&v).map(|(a, b)| a + h * b).collect();
            let xm: Vec<f64> = x.iter().zip(&v).map(|(a, b)| a - h * b).collect();
            let (zp, zm) = (w.apply(&xp), w.apply(&xm));
            for i in 0..d {
                let jv = (zp[i] - zm[i]) / (2.0 * h);
                assert!((jv - f[i]).abs() < 1e-6, "d={d} i={i}: {jv} vs {}", f[i]);
            }
        }
    }

    #[test]
    fn weight_gradient_matches_finite_differences() {
        let d = 2;
        let w = warp(d);
        let x = [0.3, -0.4];
        let c = [0.7, -1.1];
        let loss = |w: &Warp| {
            let mut y = x.to_vec();
            w.forward_norm(&mut y);
            y[0] * c[0] + y[1] * c[1]
        };
        let mut gw = vec![0.0; w.n_weights()];
        let mut gz = c.to_vec();
        let mut tape = vec![0.0; w.tape_len()];
        let mut y = x.to_vec();
        w.forward_norm_taped(&mut y, &mut tape);
        assert_eq!(y, {
            let mut f = x.to_vec();
            w.forward_norm(&mut f);
            f
        });
        w.vjp_weights_taped(&tape, &mut gz, &mut gw);
        let base = w.weights();
        for i in 0..base.len() {
            let mut p = w.clone();
            let mut b = base.clone();
            b[i] += 1e-6;
            p.set_weights(&b);
            let mut m = w.clone();
            let mut b2 = base.clone();
            b2[i] -= 1e-6;
            m.set_weights(&b2);
            let num = (loss(&p) - loss(&m)) / 2e-6;
            assert!((num - gw[i]).abs() < 1e-6, "weight {i}: {num} vs {}", gw[i]);
        }
    }
}
