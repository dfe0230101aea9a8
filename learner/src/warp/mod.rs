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
//!
//! One idea per file: `layer` (one coupling layer and its Gaussian bumps), `fast` (the
//! fixed-size copy of the trainer's layer shapes that [`Warp::pull_back`] runs on) and this
//! file (the composition: construction, φ, φ⁻¹, the pull-back of a field, training's taped pass).

mod fast;
mod layer;

pub use layer::Layer;

use crate::error::{LearnerError, Result};
use fast::{FastCache, FastWarp};
use serde::{Deserialize, Serialize};

/// Most bump centres per axis (d ≤ 3: at most two other axes, so 256 bumps per layer).
pub const MAX_PER_AXIS: usize = 16;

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

    /// Check shapes and finiteness ([`LearnerError::Model`] naming the layer).
    pub fn validate(&self) -> Result<()> {
        let bad = |part: String, problem: String| LearnerError::model("warp", part, problem);
        if !(2..=3).contains(&self.d) || self.centre.len() != self.d {
            return Err(bad(
                "dimension".into(),
                format!("{} (2 or 3 supported) with a centre of length {}", self.d, self.centre.len()),
            ));
        }
        if !(self.scale > 0.0 && self.scale.is_finite()) {
            return Err(bad("scale".into(), format!("{} must be > 0", self.scale)));
        }
        for (i, l) in self.layers.iter().enumerate() {
            let n: usize = l.axes.iter().map(|a| a.len()).product();
            if l.j >= self.d
                || l.axes.len() != self.d - 1
                || l.axes.iter().any(|a| a.is_empty() || a.len() > MAX_PER_AXIS)
                || n != l.w.len()
            {
                return Err(bad(
                    format!("layer {i}"),
                    format!(
                        "coordinate {}, {} axes of sizes {:?} (1..={MAX_PER_AXIS} each) for {} weights",
                        l.j,
                        l.axes.len(),
                        l.axes.iter().map(|a| a.len()).collect::<Vec<_>>(),
                        l.w.len()
                    ),
                ));
            }
            if !l.axis_sigma.is_empty() && l.axis_sigma.len() != l.axes.len() {
                return Err(bad(
                    format!("layer {i}"),
                    format!("{} bump widths for {} axes", l.axis_sigma.len(), l.axes.len()),
                ));
            }
            if !(l.sigma > 0.0)
                || l.axis_sigma.iter().any(|&s| !(s > 0.0))
                || l.w.iter().chain(l.axes.iter().flatten()).chain(&l.axis_sigma).any(|v| !v.is_finite())
            {
                return Err(bad(format!("layer {i}"), "non-finite or non-positive parameters".into()));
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
    use super::layer::{gauss_axis, grid_gamma};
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
