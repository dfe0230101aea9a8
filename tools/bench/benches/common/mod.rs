//! The models the `position` bench and the `field_cost` example evaluate (shared so that both
//! measure the same thing).
use learner::gmm::Gmm;
use learner::position::PositionModel;
use nalgebra::{DMatrix, DVector};

/// A CDSP position model with K components in d dimensions, Eq. 8 in x (no warp).
pub fn model(d: usize, k: usize) -> PositionModel {
    let mut means = Vec::new();
    let mut covs = Vec::new();
    let mut a = Vec::new();
    for i in 0..k {
        let mut m = DVector::zeros(2 * d);
        for j in 0..d {
            m[j] = ((i * 7 + j * 3) % 11) as f64 - 5.0;
        }
        means.push(m);
        covs.push(DMatrix::identity(2 * d, 2 * d) * (1.0 + 0.1 * i as f64));
        let mut ak = -DMatrix::identity(d, d);
        ak[(0, d - 1)] = 0.3 * i as f64 / k as f64;
        a.push(ak);
    }
    let g = Gmm { priors: vec![1.0 / k as f64; k], means, covs };
    PositionModel::from_parts(vec![0.0; d], 0.5, &DMatrix::identity(d, d), &g, &a).unwrap()
}

/// The default warp of the trainer: 4 coupling layers, 8 bumps per other axis for d = 2 and
/// 5 per axis (25) for d = 3, with non-zero weights.
pub fn warped(d: usize, k: usize) -> PositionModel {
    let mut m = model(d, k);
    let per_axis = if d == 2 { 8 } else { 5 };
    let mut w = learner::warp::Warp::identity(d, vec![0.0; d], 3.0, 4, per_axis, &vec![(-1.2, 1.2); d]);
    let n = w.n_weights();
    w.set_weights(&(0..n).map(|i| 0.2 * (i as f64 * 0.7).sin()).collect::<Vec<_>>());
    m.warp = Some(w);
    m.rebuild().unwrap();
    m
}
