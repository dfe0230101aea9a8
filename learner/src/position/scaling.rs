//! Scaling between data units and the normalised units the convex programs see: positions by
//! the data radius `R` around the goal, time by the mean demo duration `T`. `M_p` is
//! scale-free; `A_k` and `γ_p` scale by `1 / T`; the joint GMM is mapped back consistently with
//! the `A_k` (`μ_ẋ = A_k μ_x + b_k`, `Σ_ẋx = A_k Σ_x`).
//!
//! For example, a demo of radius 40 mm and duration 4 s is trained on positions in `[−1, 1]`
//! and velocities `ẋ T / R`; a learned `A_k = −I` in normalised units becomes `−I / 4` per
//! second in data units. The contraction rate, given per mean demo duration, comes back per
//! second:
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
//! let fit = train(&set, &TrainOptions { k: 2, refine: Refine::None, ..TrainOptions::default() }).unwrap();
//! assert_eq!(fit.model.gamma, 0.25 / (59.0 * 0.05)); // γ_p = 0.25 / T, T = 2.95 s
//! ```

use super::PositionModel;
use crate::demo::DemoSet;
use crate::error::{DataProblem, LearnerError, Result};
use crate::gmm::Gmm;
use nalgebra::{DMatrix, DVector};

/// Normalised training data.
pub(super) struct Norm {
    pub(super) d: usize,
    pub(super) goal: Vec<f64>,
    pub(super) radius: f64,
    pub(super) duration: f64,
    /// Normalised positions relative to the goal (x − x*) / R.
    pub(super) x: Vec<Vec<f64>>,
    /// Normalised velocities ẋ T / R.
    pub(super) xd: Vec<Vec<f64>>,
    /// Full-resolution normalised demos for trajectory scoring (subsampled to ≤ 200 points).
    pub(super) demos: Vec<Vec<Vec<f64>>>,
    pub(super) demo_dt: Vec<f64>,
}

/// Normalise `set`, keeping `per_demo` evenly spaced training samples per demo.
pub(super) fn normalise(set: &DemoSet, per_demo: usize) -> Result<Norm> {
    let d = set.dim();
    let radius = set.radius();
    if !(radius > 0.0) {
        return Err(LearnerError::Data { fit: "position training".into(), problem: DataProblem::NoExtent });
    }
    let duration =
        set.demos.iter().map(|dm| dm.t[dm.len() - 1] - dm.t[0]).sum::<f64>() / set.demos.len() as f64;
    let mut x = Vec::new();
    let mut xd = Vec::new();
    let mut demos = Vec::new();
    let mut demo_dt = Vec::new();
    for dm in &set.demos {
        let n = dm.len();
        let m = per_demo.clamp(2, n);
        let idx: Vec<usize> = (0..m).map(|i| (i * (n - 1)) / (m - 1)).collect();
        for &i in &idx {
            x.push((0..d).map(|c| (dm.x[i][c] - set.goal[c]) / radius).collect());
            xd.push((0..d).map(|c| dm.xd[i][c] * duration / radius).collect());
        }
        let stride = n.div_ceil(200).max(1);
        let mut pts: Vec<Vec<f64>> = (0..n)
            .step_by(stride)
            .map(|i| (0..d).map(|c| (dm.x[i][c] - set.goal[c]) / radius).collect())
            .collect();
        if (n - 1) % stride != 0 {
            pts.push(vec![0.0; d]);
        }
        demo_dt.push(dm.dt() * stride as f64 / duration);
        demos.push(pts);
    }
    Ok(Norm { d, goal: set.goal.clone(), radius, duration, x, xd, demos, demo_dt })
}

/// Gating on normalised coordinates (goal at the origin).
pub(super) fn norm_model(
    n: &Norm,
    gmm_norm: &Gmm,
    gamma: f64,
    m: &DMatrix<f64>,
    a: &[DMatrix<f64>],
) -> Result<PositionModel> {
    PositionModel::from_parts(vec![0.0; n.d], gamma, m, gmm_norm, a)
}

/// Map a normalised model back to data units.
pub(super) fn denormalise(
    n: &Norm,
    gmm_norm: &Gmm,
    gamma: f64,
    m: &DMatrix<f64>,
    a: &[DMatrix<f64>],
) -> Result<PositionModel> {
    let d = n.d;
    let (r, t) = (n.radius, n.duration);
    let a_data: Vec<DMatrix<f64>> = a.iter().map(|ak| ak / t).collect();
    // joint GMM in data units, consistent with A_k: μ_ẋ = A μ̃ R / T, Σ_ẋx = A Σ_x.
    let mut means = Vec::new();
    let mut covs = Vec::new();
    for (kk, ak) in a_data.iter().enumerate() {
        let mx_n = gmm_norm.means[kk].rows(0, d).into_owned();
        let sx_n = gmm_norm.covs[kk].slice((0, 0), (d, d)).into_owned();
        let mx = mx_n.map(|v| v * r) + DVector::from_row_slice(&n.goal);
        let sx = sx_n * (r * r);
        let mxd = ak * (&mx - DVector::from_row_slice(&n.goal));
        let sxdx = ak * &sx;
        // residual spread of ẋ around the local linear map, from the EM fit
        let syy_n = gmm_norm.covs[kk].slice((d, d), (d, d)).into_owned();
        let floor = (syy_n.trace() / d as f64).max(1e-6) * (r / t).powi(2) * 1e-2;
        let syy =
            &sxdx * sx.clone().try_inverse().unwrap_or_else(|| DMatrix::identity(d, d)) * sxdx.transpose()
                + DMatrix::identity(d, d) * floor;
        let mut mean = DVector::zeros(2 * d);
        mean.rows_mut(0, d).copy_from(&mx);
        mean.rows_mut(d, d).copy_from(&mxd);
        let mut cov = DMatrix::zeros(2 * d, 2 * d);
        cov.slice_mut((0, 0), (d, d)).copy_from(&sx);
        cov.slice_mut((d, 0), (d, d)).copy_from(&sxdx);
        cov.slice_mut((0, d), (d, d)).copy_from(&sxdx.transpose());
        cov.slice_mut((d, d), (d, d)).copy_from(&((&syy + syy.transpose()) * 0.5));
        means.push(mean);
        covs.push(cov);
    }
    let gmm = Gmm { priors: gmm_norm.priors.clone(), means, covs };
    PositionModel::from_parts(n.goal.clone(), gamma / t, m, &gmm, &a_data)
}
