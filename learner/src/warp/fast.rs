//! The warp's fast path: layers with the trainer's shapes (8 bumps for d = 2, 5 × 5 for
//! d = 3, on uniform grids) copied into fixed-size arrays, and [`Warp::pull_back`] through them
//! with the same operations in the same order as the general code (the same values, bit for
//! bit).
//!
//! ```
//! use learner::warp::Warp;
//! // the trainer's 2-D shape: the fast path; the result equals φ's exact pull-back of ż = −z
//! let w = Warp::identity(2, vec![0.0, 0.0], 1.0, 4, 8, &[(-1.2, 1.2), (-1.2, 1.2)]);
//! let mut v = [0.0; 2];
//! w.pull_back(&[0.3, -0.2], &mut v, |z: &[f64], o: &mut [f64]| {
//!     o[0] = -z[0];
//!     o[1] = -z[1];
//! });
//! assert_eq!(v, [-0.3, 0.2]); // the identity warp
//! ```

use super::layer::{gauss_axis, Layer};
use super::Warp;

/// Layers with `N0 × N1` bumps on uniform grids, copied into arrays: [`FastLayer::eval`] does
/// the operations of [`Layer::eval_d`] in the same order (the same values, bit for bit) without
/// the slices, `Option`s and bounds checks of the general code, which were a third of a
/// warped `f(x)`.
#[derive(Clone, Debug)]
pub(super) enum FastWarp {
    /// d = 2, 8 bumps per layer (the trainer's 2-D warp).
    G8x1(Vec<FastLayer<8, 1>>),
    /// d = 3, 5 × 5 bumps per layer (the trainer's 3-D warp).
    G5x5(Vec<FastLayer<5, 5>>),
}

/// Derived data: equal whenever the parameters are, so it takes no part in comparisons.
#[derive(Clone, Debug, Default)]
pub(super) struct FastCache(pub(super) Option<FastWarp>);

impl PartialEq for FastCache {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// Most layers of the fast path (their gradients live on the stack).
pub(super) const FAST_MAX_LAYERS: usize = 8;

#[derive(Clone, Debug)]
pub(super) struct FastLayer<const N0: usize, const N1: usize> {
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

impl Warp {
    /// Copy the layers into [`FastWarp`] if they have one of its shapes.
    pub(super) fn build_fast(&mut self) {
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
    pub(super) fn pull_back_fast<
        const D: usize,
        const N0: usize,
        const N1: usize,
        F: FnMut(&[f64], &mut [f64]),
    >(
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
}
