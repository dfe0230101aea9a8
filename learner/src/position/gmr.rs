//! The unconstrained GMR baseline (paper Sect. 2.4, Fig. 1): EM on `[x; ẋ]` and the
//! conditional expectation `E[ẋ | x]`, with no stability constraint, for comparison with the
//! certified model.
//!
//! ```no_run
//! # fn f(set: &learner::demo::DemoSet) {
//! use learner::position::{train_gmr, TrainOptions, VelocityField};
//! let gmr = train_gmr(set, &TrainOptions { k: 6, ..TrainOptions::default() }).unwrap();
//! let v = gmr.velocity(&[-30.0, 10.0]);
//! # }
//! ```

use super::options::{check_opts, TrainOptions};
use super::pipeline::em_on;
use super::scaling::normalise;
use super::VelocityField;
use crate::demo::DemoSet;
use crate::error::Result;
use crate::gmm::{Gmm, Gmr};
use nalgebra::{DMatrix, DVector};

/// The unconstrained GMR baseline (paper Sect. 2.4, Fig. 1).
#[derive(Clone, Debug)]
pub struct GmrModel {
    /// The EM-fitted joint GMM.
    pub gmm: Gmm,
    gmr: Gmr,
}

impl VelocityField for GmrModel {
    fn dim(&self) -> usize {
        self.gmm.dim() / 2
    }
    fn velocity_into(&self, x: &[f64], out: &mut [f64]) {
        let y = self.gmr.predict(x);
        out.copy_from_slice(&y);
    }
}

/// Fit the unconstrained GMR baseline (EM on `[x; ẋ]`, no stability constraints).
pub fn train_gmr(set: &DemoSet, opts: &TrainOptions) -> Result<GmrModel> {
    check_opts(opts)?;
    let n = normalise(set, opts.samples_per_demo)?;
    let g = em_on(&n, opts)?;
    // back to data units: x = x* + R x̃, ẋ = R/T ẋ̃
    let d = n.d;
    let mut s = DVector::from_element(2 * d, n.radius);
    for i in d..2 * d {
        s[i] = n.radius / n.duration;
    }
    let sm = DMatrix::from_diagonal(&s);
    let mut off = DVector::zeros(2 * d);
    off.rows_mut(0, d).copy_from(&DVector::from_row_slice(&n.goal));
    let gmm = Gmm {
        priors: g.priors.clone(),
        means: g.means.iter().map(|m| &sm * m + &off).collect(),
        covs: g.covs.iter().map(|c| &sm * c * &sm).collect(),
    };
    let gmr = gmm.gmr(0..d, d..2 * d)?;
    Ok(GmrModel { gmm, gmr })
}
