//! The gradient stage (step 5 of the module docs of [`crate::position`]): projected Adam on the
//! rollout error ([`crate::refine`]) over the gating, the `A_k` and an optional warp
//! ([`crate::warp`]) for a fixed metric, every iterate satisfying Eq. 17 exactly.
//!
//! The demos are resampled to about 100 points (the Euler steps of the loss); for d = 2 and 3
//! the warp starts as the identity with `warp_layers` coupling layers over the demos' extent
//! plus a margin of 0.1 (normalised units). Without layers the stage refines the gating and
//! the `A_k` only:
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
//! use learner::position::{train, TrainOptions};
//! let opts = TrainOptions { k: 2, warp_layers: 0, gradient_iterations: 30, ..TrainOptions::default() };
//! let fit = train(&set, &opts).unwrap();
//! assert!(fit.model.warp.is_none() && fit.certificate.ok);
//! ```

use super::options::TrainOptions;
use super::scaling::Norm;
use super::{PositionModel, VelocityField};
use crate::gmm::Gmm;
use crate::warp::Warp;
use nalgebra::DMatrix;

/// Eq. 23 cost of a normalised model with its own gating.
pub(super) fn cx_cost_with(n: &Norm, model: &PositionModel) -> f64 {
    let mut s = 0.0;
    let mut f = vec![0.0; n.d];
    for (x, xd) in n.x.iter().zip(&n.xd) {
        model.velocity_into(x, &mut f);
        s += f.iter().zip(xd).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
    }
    0.5 * s / n.x.len() as f64
}

/// Certified gradient refinement ([`crate::refine`]) of the gating and `A_k` for the metric
/// `m`; returns the refined joint GMM (x-marginal replaced, ẋ block kept) and `A_k`.
#[allow(clippy::type_complexity)]
pub(super) fn gradient_refine(
    n: &Norm,
    gmm: &Gmm,
    opts: &TrainOptions,
    m: &DMatrix<f64>,
    a: &[DMatrix<f64>],
) -> Option<(Gmm, Vec<DMatrix<f64>>, Option<Warp>)> {
    let d = n.d;
    let l = nalgebra::Cholesky::new(m.clone())?.l();
    let means: Vec<Vec<f64>> = gmm.means.iter().map(|mu| mu.rows(0, d).iter().copied().collect()).collect();
    let covs: Vec<DMatrix<f64>> = gmm.covs.iter().map(|c| c.slice((0, 0), (d, d)).into_owned()).collect();
    let start = crate::refine::Field::from_gating(&gmm.priors, &means, &covs, a)?;
    // Demos at about 100 points each (Euler steps of the loss).
    let mut demos = Vec::new();
    let mut dts = Vec::new();
    for (dm, &dt) in n.demos.iter().zip(&n.demo_dt) {
        let stride = dm.len().div_ceil(100).max(1);
        let mut pts: Vec<Vec<f64>> = dm.iter().step_by(stride).cloned().collect();
        if (dm.len() - 1) % stride != 0 {
            pts.push(dm[dm.len() - 1].clone());
        }
        demos.push(pts);
        dts.push(dt * stride as f64);
    }
    let mut start = start;
    if opts.warp_layers > 0 && (2..=3).contains(&d) {
        let mut range = vec![(f64::INFINITY, f64::NEG_INFINITY); d];
        for dm in &demos {
            for p in dm {
                for i in 0..d {
                    range[i].0 = range[i].0.min(p[i]);
                    range[i].1 = range[i].1.max(p[i]);
                }
            }
        }
        let range: Vec<(f64, f64)> = range.iter().map(|&(lo, hi)| (lo - 0.1, hi + 0.1)).collect();
        let per_axis = if d >= 3 { opts.warp_bumps.min(5) } else { opts.warp_bumps };
        start.warp =
            Some(crate::warp::Warp::identity(d, vec![0.0; d], 1.0, opts.warp_layers, per_axis, &range));
    }
    let target = crate::refine::Target { demos, dt: dts };
    let st = crate::refine::RefineSettings {
        margin: 0.5 * opts.eps,
        iterations: opts.gradient_iterations,
        ..Default::default()
    };
    let r = crate::refine::refine(&start, &l, opts.gamma, &target, &st);
    if !(r.loss < r.initial_loss) {
        return None;
    }
    let (priors, gm, gc) = r.field.to_gating();
    let mut g2 = gmm.clone();
    for kk in 0..gmm.k() {
        g2.priors[kk] = priors[kk];
        for i in 0..d {
            g2.means[kk][i] = gm[kk][i];
        }
        let syy = gmm.covs[kk].slice((d, d), (d, d)).into_owned();
        let mut c = DMatrix::zeros(2 * d, 2 * d);
        c.slice_mut((0, 0), (d, d)).copy_from(&gc[kk]);
        c.slice_mut((d, d), (d, d)).copy_from(&syy);
        g2.covs[kk] = c;
    }
    g2.validate().ok()?;
    Some((g2, r.field.a_mats(), r.field.warp))
}
