//! The position learner's pipeline ([`train`]): EM, the convex stages, the metric search, the
//! gradient stage and the certificate, in that order, with the automatic choice of K; see the
//! module docs of [`crate::position`] for the steps.
//!
//! ```no_run
//! # fn f(set: &learner::demo::DemoSet) {
//! use learner::position::{train, TrainOptions};
//! let fit = train(set, &TrainOptions::default()).unwrap(); // K from AUTO_K
//! assert!(fit.certificate.ok);
//! # }
//! ```

use super::certificate::{certify, Certificate};
use super::convex::Convex;
use super::gradient::{cx_cost_with, gradient_refine};
use super::metric_search::{metric_candidates, trajectory_score};
use super::options::{check_opts, Refine, TrainOptions};
use super::scaling::{denormalise, norm_model, normalise, Norm};
use super::PositionModel;
use crate::demo::DemoSet;
use crate::error::{LearnerError, Result};
use crate::gmm::{fit_em, EmOptions, Gmm};
use crate::warp::Warp;
use nalgebra::DMatrix;

/// The result of [`train`].
#[derive(Clone, Debug)]
pub struct TrainReport {
    /// The certified model.
    pub model: PositionModel,
    /// Its certificate (`ok` is always true here).
    pub certificate: Certificate,
    /// Eq. 23 cost of the GMR (EM) initialisation (data units).
    pub cost_em: f64,
    /// Eq. 23 cost after the joint `Y = M A` SDP.
    pub cost_sdp: f64,
    /// Eq. 23 cost of the returned model.
    pub cost_final: f64,
    /// Which metric candidate won (0 = the SDP's `M_p`).
    pub chosen_candidate: usize,
    /// Number of SDPs solved.
    pub sdp_solves: usize,
    /// Preprocessing and training warnings.
    pub warnings: Vec<String>,
}

/// Step 1: EM on the normalised `[x; ẋ]`.
pub(super) fn em_on(n: &Norm, opts: &TrainOptions) -> Result<Gmm> {
    let d = n.d;
    let rows: Vec<f64> = n.x.iter().zip(&n.xd).flat_map(|(x, v)| x.iter().chain(v.iter()).copied()).collect();
    let data = DMatrix::from_row_slice(n.x.len(), 2 * d, &rows);
    let em = EmOptions {
        k: opts.k,
        restarts: opts.em_restarts,
        max_iter: 150,
        tol: 1e-5,
        reg: opts.em_reg,
        seed: opts.seed,
    };
    fit_em(&data, &em).map(|f| f.gmm).map_err(|e| match e {
        LearnerError::Data { problem, .. } => LearnerError::Data {
            fit: format!("GMM on [x; ẋ] (K = {}, {} training samples)", opts.k, n.x.len()),
            problem,
        },
        e => e,
    })
}

/// Candidate K values of the automatic choice (`TrainOptions::k == 0`).
pub const AUTO_K: [usize; 3] = [6, 8, 10];

/// Train a certified CDSP position model; see the module docs. With `opts.k == 0` K is chosen
/// automatically from [`AUTO_K`]: the candidate whose rollouts from the demo starts best follow
/// the training demos (candidates the data cannot support are skipped).
pub fn train(set: &DemoSet, opts: &TrainOptions) -> Result<TrainReport> {
    if opts.k != 0 {
        let mut st = convex_stage(set, opts, f64::INFINITY)?;
        if opts.refine == Refine::Gradient {
            gradient_stage(&mut st, opts)?;
        }
        return finish(st.into_uncertified(opts)?, set, opts);
    }
    // K is chosen on the convex-stage models; only the chosen K gets the (costlier) gradient
    // refinement.
    let mut best: Option<Staged> = None;
    let mut last_err = None;
    for k in AUTO_K {
        // A K can only win with a score below the best so far: its candidates are scored
        // against that bound.
        let bound = best.as_ref().map_or(f64::INFINITY, |b| b.score);
        match convex_stage(set, &TrainOptions { k, ..opts.clone() }, bound) {
            Ok(st) => {
                if best.as_ref().is_none_or(|b| st.score < b.score) {
                    best = Some(st);
                }
            }
            Err(e) => last_err = Some(e),
        }
    }
    match (best, last_err) {
        (Some(mut st), _) => {
            let o = TrainOptions { k: st.k, ..opts.clone() };
            if opts.refine == Refine::Gradient {
                gradient_stage(&mut st, &o)?;
            }
            finish(st.into_uncertified(&o)?, set, &o)
        }
        (None, Some(e)) => Err(e),
        (None, None) => unreachable!("AUTO_K is not empty"),
    }
}

/// The state between the convex stage and the gradient stage of one K (normalised units).
struct Staged {
    k: usize,
    n: Norm,
    gmm: Gmm,
    m: DMatrix<f64>,
    a: Vec<DMatrix<f64>>,
    warp: Option<Warp>,
    cost: f64,
    score: f64,
    chosen: usize,
    cost_em: f64,
    cost_sdp: f64,
    solves: usize,
}

/// Steps 1–4 of the module docs for `opts.k`. Only a score below `bound` is needed: the
/// result's `score` is exact when it is below `bound`, and +∞ or some value at or above
/// `bound` otherwise.
fn convex_stage(set: &DemoSet, opts: &TrainOptions, bound: f64) -> Result<Staged> {
    check_opts(opts)?;
    if set.dim() > 16 {
        return Err(LearnerError::setting("position dimension", set.dim(), "at most 16"));
    }
    let n = normalise(set, opts.samples_per_demo)?;
    let gmm = em_on(&n, opts)?;
    let gating = gmm.gating(0..n.d)?;
    let h: Vec<Vec<f64>> = n.x.iter().map(|x| gating.weights(x)).collect();
    let mut cx = Convex::new(&n, h, opts.k, opts.gamma, opts.eps);
    let gmr = gmm.gmr(0..n.d, n.d..2 * n.d)?;
    // EM/GMR cost (affine maps b_k ≠ −A_k x*, so evaluate the GMR directly)
    let cost_em = {
        let mut s = 0.0;
        for (x, xd) in n.x.iter().zip(&n.xd) {
            let y = gmr.predict(x);
            s += y.iter().zip(xd).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
        }
        0.5 * s / n.x.len() as f64
    };
    let (m0, a0) = cx.joint()?;
    let cost_sdp = cx.cost(&a0);
    let (mut best_m, mut best_a, mut best_cost, mut chosen) = (m0.clone(), a0.clone(), cost_sdp, 0usize);
    if opts.refine != Refine::None {
        let a1 = cx.a_step(&m0)?;
        let c1 = cx.cost(&a1);
        if c1 <= best_cost {
            best_a = a1;
            best_cost = c1;
        }
    }
    let mut best_score = trajectory_score(&norm_model(&n, &gmm, opts.gamma, &best_m, &best_a)?, &n, bound);
    if matches!(opts.refine, Refine::Trajectory | Refine::Gradient) {
        for (i, mc) in metric_candidates(&m0).into_iter().enumerate() {
            let Ok(ac) = cx.a_step(&mc) else { continue };
            let model = norm_model(&n, &gmm, opts.gamma, &mc, &ac)?;
            let sc = trajectory_score(&model, &n, best_score.min(bound));
            if sc < best_score {
                best_score = sc;
                best_cost = cx.cost(&ac);
                best_m = mc;
                best_a = ac;
                chosen = i + 1;
            }
        }
    }
    let solves = cx.solves;
    Ok(Staged {
        k: opts.k,
        n,
        gmm,
        m: best_m,
        a: best_a,
        warp: None,
        cost: best_cost,
        score: best_score,
        chosen,
        cost_em,
        cost_sdp,
        solves,
    })
}

/// Step 5: certified gradient refinement, kept only if the rollouts follow the demos better.
fn gradient_stage(st: &mut Staged, opts: &TrainOptions) -> Result<()> {
    if let Some((g2, a2, w2)) = gradient_refine(&st.n, &st.gmm, opts, &st.m, &st.a) {
        let mut model = norm_model(&st.n, &g2, opts.gamma, &st.m, &a2)?;
        model.warp = w2.clone();
        model.rebuild()?;
        let sc = trajectory_score(&model, &st.n, f64::INFINITY);
        if sc < st.score {
            st.score = sc;
            st.cost = cx_cost_with(&st.n, &model);
            st.gmm = g2;
            st.a = a2;
            st.warp = w2;
        }
    }
    Ok(())
}

impl Staged {
    /// Back to data units.
    fn into_uncertified(self, opts: &TrainOptions) -> Result<Uncertified> {
        let n = &self.n;
        let mut model = denormalise(n, &self.gmm, opts.gamma, &self.m, &self.a)?;
        if let Some(mut w) = self.warp {
            w.centre = n.goal.clone();
            w.scale = n.radius;
            model.warp = Some(w);
            model.rebuild()?;
        }
        let scale = (n.radius / n.duration).powi(2);
        Ok(Uncertified {
            model,
            radius: n.radius,
            duration: n.duration,
            cost_em: self.cost_em * scale,
            cost_sdp: self.cost_sdp * scale,
            cost_final: self.cost * scale,
            chosen_candidate: self.chosen,
            sdp_solves: self.solves,
        })
    }
}

/// A trained model before its certificate.
struct Uncertified {
    model: PositionModel,
    radius: f64,
    duration: f64,
    cost_em: f64,
    cost_sdp: f64,
    cost_final: f64,
    chosen_candidate: usize,
    sdp_solves: usize,
}

/// Certify; a failing model is an error, never a success.
fn finish(u: Uncertified, set: &DemoSet, opts: &TrainOptions) -> Result<TrainReport> {
    let certificate = certify(&u.model, u.radius, u.duration, opts.far_starts);
    if !certificate.ok {
        return Err(LearnerError::PositionCertificate(Box::new(certificate)));
    }
    Ok(TrainReport {
        model: u.model,
        certificate,
        cost_em: u.cost_em,
        cost_sdp: u.cost_sdp,
        cost_final: u.cost_final,
        chosen_candidate: u.chosen_candidate,
        sdp_solves: u.sdp_solves,
        warnings: set.warnings.clone(),
    })
}
