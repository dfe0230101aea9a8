//! The metric search of step 4 (module docs of [`crate::position`]): candidate metrics `M_p`
//! around the SDP's, and the trajectory score (how well rollouts from the demo starts follow
//! the demos) that picks among them and among the automatic K.
//!
//! For d = 2 the candidates are 8 rotations × 3 aspect ratios (1.5, 3, 8) and the identity,
//! 25 metrics; for d ≥ 3 each eigen-direction of the SDP's `M_p` is shrunk (× 0.33) and
//! stretched (× 3), plus the identity. Each candidate costs one Eq. 23 solve:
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
//! let fit = train(&set, &TrainOptions { k: 2, refine: Refine::Trajectory, ..TrainOptions::default() }).unwrap();
//! assert!(fit.chosen_candidate <= 25); // 0: the SDP's own metric won
//! assert!(fit.sdp_solves <= 2 + 25);
//! ```

use super::scaling::Norm;
use super::{PositionModel, VelocityField};
use crate::metrics;
use nalgebra::{DMatrix, DVector};

/// Swept area of rollouts from the demo starts, normalised units (d = 2), or mean squared
/// distance between resampled paths for other d. Callers only compare the score against
/// `bound` (it must beat it to matter): once the demos rolled out so far already put it at
/// `bound` or above, the rest are skipped and the result is +∞ (every demo's term is ≥ 0, so the
/// comparison comes out the same; `f64::INFINITY` computes it in full).
pub(super) fn trajectory_score(model: &PositionModel, n: &Norm, bound: f64) -> f64 {
    let f = |x: &[f64], o: &mut [f64]| model.velocity_into(x, o);
    let goal = vec![0.0; n.d];
    let nd = n.demos.len() as f64;
    let mut s = 0.0;
    for (demo, &dt) in n.demos.iter().zip(&n.demo_dt) {
        let r = metrics::rollout(&f, &demo[0], &goal, dt, 3 * demo.len(), 1e-4);
        if n.d == 2 {
            s += metrics::sea(&r.path, demo);
        } else {
            let rs = metrics::resample_arclength(&r.path, demo.len());
            s += rs
                .iter()
                .zip(demo)
                .map(|(p, q)| p.iter().zip(q).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt())
                .sum::<f64>()
                / demo.len() as f64;
        }
        if s / nd >= bound {
            return f64::INFINITY;
        }
    }
    s / nd
}

/// Candidate metrics around `m0` for the trajectory refinement: stretch `m0` along each of
/// its eigen-directions and along rotated directions (d = 2: a small grid of shapes).
pub(super) fn metric_candidates(m0: &DMatrix<f64>) -> Vec<DMatrix<f64>> {
    let d = m0.nrows();
    let mut out = Vec::new();
    if d == 2 {
        for ti in 0..8 {
            let th = std::f64::consts::PI * ti as f64 / 8.0;
            let (c, s) = (th.cos(), th.sin());
            let u = DMatrix::from_row_slice(2, 2, &[c, -s, s, c]);
            for &ratio in &[1.5, 3.0, 8.0] {
                let dgn = DMatrix::from_diagonal(&DVector::from_row_slice(&[1.0, ratio]));
                out.push(&u * dgn * u.transpose());
            }
        }
        out.push(DMatrix::identity(2, 2));
    } else {
        let e = m0.clone().symmetric_eigen();
        for i in 0..d {
            for &f in &[0.33, 3.0] {
                let v = e.eigenvectors.column(i);
                out.push(m0 + (v * v.transpose()) * (f - 1.0) * e.eigenvalues[i]);
            }
        }
        out.push(DMatrix::identity(d, d));
    }
    out
}
