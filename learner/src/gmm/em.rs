//! EM for a [`Gmm`] (module docs of [`crate::gmm`]): data checks, k-means++ seeding from a
//! ChaCha RNG, log-space E-steps, regularised M-steps, restarts keeping the best
//! log-likelihood.
//!
//! ```
//! use learner::gmm::{fit_em, EmOptions};
//! use nalgebra::DMatrix;
//! let rows: Vec<f64> = (0..30).flat_map(|i| [i as f64, (i % 7) as f64]).collect();
//! let data = DMatrix::from_row_slice(30, 2, &rows);
//! let a = fit_em(&data, &EmOptions { k: 2, ..EmOptions::default() }).unwrap();
//! let b = fit_em(&data, &EmOptions { k: 2, ..EmOptions::default() }).unwrap();
//! assert_eq!(a.gmm, b.gmm); // seeded
//! ```

use super::{chol, exp_shortcut, log_sum_exp, mahal_d, Gmm, LN_2PI};
use crate::dim::{Dim, Dynamic, Fixed};
use crate::error::{DataProblem, LearnerError, Result};
use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Settings of [`fit_em`].
#[derive(Clone, Debug)]
pub struct EmOptions {
    /// Number of components K.
    pub k: usize,
    /// Independent k-means++ starts; the best final log-likelihood wins.
    pub restarts: usize,
    /// EM iteration limit per start.
    pub max_iter: usize,
    /// Stop when the mean log-likelihood per sample improves by less than this.
    pub tol: f64,
    /// Covariance regularisation: `reg · var_j` is added to diagonal entry `j`
    /// (relative to the data variance of dimension `j`, so it is unit-free).
    pub reg: f64,
    /// Seed of the ChaCha RNG driving initialisation.
    pub seed: u64,
}

impl Default for EmOptions {
    fn default() -> Self {
        EmOptions { k: 3, restarts: 3, max_iter: 200, tol: 1e-7, reg: 1e-4, seed: 1 }
    }
}

/// Result of [`fit_em`].
#[derive(Clone, Debug)]
pub struct EmFit {
    /// The fitted mixture.
    pub gmm: Gmm,
    /// Total log-likelihood of the data.
    pub log_likelihood: f64,
    /// EM iterations of the winning start.
    pub iterations: usize,
}

/// A data error of EM itself (callers replace `fit` with what they fit).
fn em_data(problem: DataProblem) -> LearnerError {
    LearnerError::Data { fit: "EM".into(), problem }
}

/// Validate data for EM and return the per-dimension variance.
pub(super) fn check_data(data: &DMatrix<f64>, k: usize) -> Result<Vec<f64>> {
    let (n, d) = data.shape();
    if k == 0 {
        return Err(LearnerError::setting("EM k", k, "at least 1"));
    }
    if n == 0 || d == 0 {
        return Err(em_data(DataProblem::Empty { rows: n, cols: d }));
    }
    for r in 0..n {
        for c in 0..d {
            if !data[(r, c)].is_finite() {
                return Err(em_data(DataProblem::NonFinite { sample: r, dim: c, value: data[(r, c)] }));
            }
        }
    }
    let n_params = k * (d + d * (d + 1) / 2 + 1) - 1;
    if n < n_params {
        return Err(em_data(DataProblem::FewerSamplesThanParameters {
            samples: n,
            params: n_params,
            k,
            dim: d,
        }));
    }
    let mut var = vec![0.0; d];
    for c in 0..d {
        let col = data.column(c);
        let mean = col.mean();
        let v = col.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        let scale = col.iter().map(|x| x.abs()).fold(0.0, f64::max).max(1e-300);
        if v <= (1e-12 * scale).powi(2) {
            return Err(em_data(DataProblem::ZeroVariance { dim: c, value: mean }));
        }
        var[c] = v;
    }
    // Distinct points bound K.
    let mut rows: Vec<Vec<u64>> = (0..n).map(|r| data.row(r).iter().map(|x| x.to_bits()).collect()).collect();
    rows.sort();
    rows.dedup();
    if rows.len() < k {
        return Err(em_data(DataProblem::TooFewDistinct { k, distinct: rows.len() }));
    }
    Ok(var)
}

/// Fit a GMM to the rows of `data` (samples × dim) by EM; see the module docs.
pub fn fit_em(data: &DMatrix<f64>, opts: &EmOptions) -> Result<EmFit> {
    let var = check_data(data, opts.k)?;
    if opts.restarts == 0 || opts.max_iter == 0 {
        let (setting, value) =
            if opts.restarts == 0 { ("EM restarts", opts.restarts) } else { ("EM max_iter", opts.max_iter) };
        return Err(LearnerError::setting(setting, value, "at least 1"));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut best: Option<EmFit> = None;
    let (n, d) = data.shape();
    let z: Vec<f64> = (0..n * d).map(|i| data[(i / d, i % d)]).collect();
    for _ in 0..opts.restarts {
        let init = kmeans_pp_init(data, opts.k, &var, opts.reg, &mut rng);
        let fit = em_from(data, &z, init, &var, opts)?;
        if best.as_ref().is_none_or(|b| fit.log_likelihood > b.log_likelihood) {
            best = Some(fit);
        }
    }
    Ok(best.expect("restarts >= 1"))
}

/// k-means++ seeding on standardised data, a few Lloyd steps, then moment estimates.
pub(super) fn kmeans_pp_init(
    data: &DMatrix<f64>,
    k: usize,
    var: &[f64],
    reg: f64,
    rng: &mut ChaCha8Rng,
) -> Gmm {
    let (n, d) = data.shape();
    let inv_sd: Vec<f64> = var.iter().map(|v| 1.0 / v.sqrt()).collect();
    let dist2 =
        |r: usize, c: &[f64]| -> f64 { (0..d).map(|j| ((data[(r, j)] - c[j]) * inv_sd[j]).powi(2)).sum() };
    let mut centers: Vec<Vec<f64>> = Vec::with_capacity(k);
    centers.push(data.row(rng.gen_range(0..n)).iter().copied().collect());
    let mut dmin: Vec<f64> = (0..n).map(|r| dist2(r, &centers[0])).collect();
    while centers.len() < k {
        let total: f64 = dmin.iter().sum();
        let pick = if total > 0.0 {
            let mut u = rng.gen::<f64>() * total;
            let mut idx = n - 1;
            for (i, &w) in dmin.iter().enumerate() {
                if u < w {
                    idx = i;
                    break;
                }
                u -= w;
            }
            idx
        } else {
            rng.gen_range(0..n)
        };
        let c: Vec<f64> = data.row(pick).iter().copied().collect();
        for r in 0..n {
            dmin[r] = dmin[r].min(dist2(r, &c));
        }
        centers.push(c);
    }
    let mut assign = vec![0usize; n];
    for _ in 0..10 {
        for r in 0..n {
            let mut bi = 0;
            let mut bd = f64::INFINITY;
            for (i, c) in centers.iter().enumerate() {
                let dd = dist2(r, c);
                if dd < bd {
                    bd = dd;
                    bi = i;
                }
            }
            assign[r] = bi;
        }
        for (i, c) in centers.iter_mut().enumerate() {
            let members: Vec<usize> = (0..n).filter(|&r| assign[r] == i).collect();
            if members.is_empty() {
                continue;
            }
            for j in 0..d {
                c[j] = members.iter().map(|&r| data[(r, j)]).sum::<f64>() / members.len() as f64;
            }
        }
    }
    let mut priors = Vec::with_capacity(k);
    let mut means = Vec::with_capacity(k);
    let mut covs = Vec::with_capacity(k);
    for (i, c) in centers.iter().enumerate() {
        let members: Vec<usize> = (0..n).filter(|&r| assign[r] == i).collect();
        let m = DVector::from_row_slice(c);
        let mut cov = DMatrix::zeros(d, d);
        for &r in &members {
            let v = data.row(r).transpose() - &m;
            cov += &v * v.transpose();
        }
        if members.len() > 1 {
            cov /= members.len() as f64;
        } else {
            // An empty or singleton cluster starts wide; EM will shrink it.
            cov = DMatrix::from_diagonal(&DVector::from_row_slice(var)) * 0.1;
        }
        for j in 0..d {
            cov[(j, j)] += reg * var[j];
        }
        priors.push((members.len().max(1)) as f64);
        means.push(m);
        covs.push(cov);
    }
    let s: f64 = priors.iter().sum();
    priors.iter_mut().for_each(|p| *p /= s);
    Gmm { priors, means, covs }
}

/// EM on the rows of `data` (`z`: the same, row-major) in the joint dimension of the mixture
/// (the position trainer's 4 and 6, the orientation trainer's 9, or any other).
fn em_from(data: &DMatrix<f64>, z: &[f64], g: Gmm, var: &[f64], opts: &EmOptions) -> Result<EmFit> {
    match data.ncols() {
        4 => em_from_d(Fixed::<4>, data, z, g, var, opts),
        6 => em_from_d(Fixed::<6>, data, z, g, var, opts),
        9 => em_from_d(Fixed::<9>, data, z, g, var, opts),
        d => em_from_d(Dynamic(d), data, z, g, var, opts),
    }
}

fn em_from_d<D: Dim>(
    dim: D,
    data: &DMatrix<f64>,
    z: &[f64],
    mut g: Gmm,
    var: &[f64],
    opts: &EmOptions,
) -> Result<EmFit> {
    let d = dim.get();
    let n = data.nrows();
    let k = g.k();
    let z = &z[..n * d];
    // Flat, row-major working copies: the E-step walks one sample at a time over every component
    // and is the hot loop of training; indexing `DMatrix`es there cost more than the arithmetic.
    let mut resp = vec![0.0; n * k];
    let mut mu = vec![0.0; k * d];
    let mut lf = vec![0.0; k * d * d];
    let mut logdet = vec![0.0; k];
    // `ln π_k`, or `None` for a component that cannot be evaluated (Σ_k not positive definite or
    // π_k = 0).
    let mut ln_prior: Vec<Option<f64>> = vec![None; k];
    let mut cov = vec![0.0; d * d];
    let mut m = vec![0.0; d];
    let mut prev = f64::NEG_INFINITY;
    let mut ll = f64::NEG_INFINITY;
    let mut iters = 0;
    let mut buf = vec![0.0; d];
    let mut lj = vec![0.0; k];
    for it in 0..opts.max_iter {
        iters = it + 1;
        // E-step (log space).
        for j in 0..k {
            ln_prior[j] = None;
            if let Some((l, ld)) = chol(&g.covs[j]) {
                if g.priors[j] > 0.0 {
                    ln_prior[j] = Some(g.priors[j].ln());
                    logdet[j] = ld;
                    for r in 0..d {
                        for c in 0..d {
                            lf[j * d * d + r * d + c] = l[(r, c)];
                        }
                    }
                    mu[j * d..(j + 1) * d].copy_from_slice(g.means[j].as_slice());
                }
            }
        }
        ll = 0.0;
        for (zr, resp_r) in z.chunks_exact(d).zip(resp.chunks_exact_mut(k)) {
            for j in 0..k {
                lj[j] = match ln_prior[j] {
                    Some(lp) => {
                        let mj = &mu[j * d..(j + 1) * d];
                        for c in 0..d {
                            buf[c] = zr[c] - mj[c];
                        }
                        lp - 0.5
                            * (mahal_d(dim, &lf[j * d * d..(j + 1) * d * d], &mut buf)
                                + logdet[j]
                                + d as f64 * LN_2PI)
                    }
                    None => f64::NEG_INFINITY,
                };
            }
            let lse = log_sum_exp(&lj);
            ll += lse;
            for j in 0..k {
                resp_r[j] = exp_shortcut(lj[j] - lse);
            }
        }
        if !ll.is_finite() {
            return Err(em_data(DataProblem::Degenerate));
        }
        if (ll - prev) / (n as f64) < opts.tol && it > 0 {
            break;
        }
        prev = ll;
        // M-step.
        for j in 0..k {
            let nk: f64 = resp.chunks_exact(k).map(|rr| rr[j]).fold(0.0, |a, b| a + b);
            if nk < 1e-8 {
                // A dead component: re-seed it on the worst-explained sample, keeping EM going.
                let row_max =
                    |r: usize| resp[r * k..(r + 1) * k].iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let worst = (0..n)
                    .max_by(|&a, &b| row_max(b).partial_cmp(&row_max(a)).unwrap_or(std::cmp::Ordering::Equal))
                    .unwrap_or(0);
                g.means[j] = data.row(worst).transpose();
                g.covs[j] = DMatrix::from_diagonal(&DVector::from_row_slice(var)) * 0.01;
                g.priors[j] = 1.0 / n as f64;
                continue;
            }
            let m = &mut m[..d];
            m.iter_mut().for_each(|v| *v = 0.0);
            for (zr, rr) in z.chunks_exact(d).zip(resp.chunks_exact(k)) {
                let w = rr[j];
                // (adding a zero term would leave every sum as it is)
                if w == 0.0 {
                    continue;
                }
                for c in 0..d {
                    m[c] += zr[c] * w;
                }
            }
            m.iter_mut().for_each(|v| *v /= nk);
            let cov = &mut cov[..d * d];
            let buf = &mut buf[..d];
            cov.iter_mut().for_each(|v| *v = 0.0);
            for (zr, rr) in z.chunks_exact(d).zip(resp.chunks_exact(k)) {
                let w = rr[j];
                if w < 1e-300 {
                    continue;
                }
                for c in 0..d {
                    buf[c] = zr[c] - m[c];
                }
                for a in 0..d {
                    for b in 0..=a {
                        cov[a * d + b] += w * buf[a] * buf[b];
                    }
                }
            }
            let cj = &mut g.covs[j];
            for a in 0..d {
                for b in 0..=a {
                    let v = cov[a * d + b] / nk;
                    cj[(a, b)] = v;
                    cj[(b, a)] = v;
                }
                cj[(a, a)] += opts.reg * var[a];
            }
            g.means[j].copy_from_slice(m);
            g.priors[j] = nk / n as f64;
        }
        let s: f64 = g.priors.iter().sum();
        g.priors.iter_mut().for_each(|p| *p /= s);
    }
    g.validate()?;
    Ok(EmFit { gmm: g, log_likelihood: ll, iterations: iters })
}
