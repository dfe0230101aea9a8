//! Training ([`train`]): scaled data rows `[τω; e; τ²ω̇]` from the demos, EM on them (the
//! gating), a nominal isotropic model, alternations of the A-step and the metric step
//! ([`super::lmi`]), the optional refinement ([`super::refine`]), and the model back in
//! original units with a GMM consistent with its `A_k` and its certificate.
//!
//! ```no_run
//! # fn f(demos: &[learner::orientation_demo::OrientationDemo]) {
//! use learner::orientation::{train, train_unchecked, OrientationOptions};
//! let model = train(demos, &OrientationOptions::default()).unwrap(); // certified or an error
//! let ablation = OrientationOptions { lmi: false, ..OrientationOptions::default() };
//! let plain = train_unchecked(demos, &ablation).unwrap(); // least squares: check `certificate.ok`
//! # }
//! ```

use super::certificate::empty_certificate;
use super::lmi::{a_step, metric_step};
use super::options::{check_options, scaled_rate};
use super::refine::refine;
use super::{OrientationModel, OrientationOptions, FORMAT, VERSION};
use crate::error::{DemoProblem, LearnerError, Result};
use crate::gmm::{fit_em, EmOptions, Gmm};
use crate::orientation_demo::OrientationDemo;
use crate::quat;
use crate::sdp::SdpSettings;
use nalgebra::{DMatrix, DVector};

/// Learn an orientation model from demonstrations (each with its own goal: the dynamics are
/// expressed relative to the goal). Fails with a clear error on bad settings or data, and with
/// [`LearnerError::OrientationCertificate`] if the trained model does not pass its certificate.
pub fn train(demos: &[OrientationDemo], opts: &OrientationOptions) -> Result<OrientationModel> {
    let model = train_unchecked(demos, opts)?;
    if !model.certificate.ok {
        return Err(LearnerError::OrientationCertificate(Box::new(model.certificate)));
    }
    Ok(model)
}

/// As [`train`], but returns the model even when its certificate fails (for ablations and
/// diagnostics: check `model.certificate.ok` before using it).
pub fn train_unchecked(demos: &[OrientationDemo], opts: &OrientationOptions) -> Result<OrientationModel> {
    check_options(opts)?;
    if demos.is_empty() {
        return Err(LearnerError::NoDemos { learner: "orientation training" });
    }
    for (i, d) in demos.iter().enumerate() {
        // Demos built by OrientationDemo::from_quaternions are consistent; these are hand-made.
        let name = format!("orientation demo {i}");
        let n = d.q.len();
        for (counted, got) in [
            ("angular velocities", d.omega.len()),
            ("accelerations", d.omega_dot.len()),
            ("times", d.times.len()),
        ] {
            if got != n {
                let problem = DemoProblem::Lengths { counted, got, per: "quaternions", expected: n };
                return Err(LearnerError::demo(&name, None, problem));
            }
        }
        if n < 3 {
            return Err(LearnerError::demo(&name, None, DemoProblem::TooFewSamples { got: n, need: 3 }));
        }
    }
    let tau = demos.iter().map(|d| d.duration()).sum::<f64>() / demos.len() as f64;
    let peak_speed = demos.iter().flat_map(|d| d.omega.iter().map(|w| w.norm())).fold(0.0, f64::max);

    // Scaled data rows [ω'; e; ω̇'] (ω' = τω, ω̇' = τ²ω̇).
    let n: usize = demos.iter().map(|d| d.len()).sum();
    let mut data = DMatrix::zeros(n, 9);
    let mut r = 0;
    for d in demos {
        let g = d.goal();
        for t in 0..d.len() {
            // The forward differences put ω_t at the middle of [t, t+1] and ω̇_t at t+1; fit
            // all three at the middle so the model does not learn a half-sample lag.
            let (e, wd) = if t + 1 < d.len() {
                let dt = d.times[t + 1] - d.times[t];
                let q_mid = quat::step(&d.q[t], &d.omega[t], 0.5 * dt);
                let wd = if t > 0 { (d.omega_dot[t - 1] + d.omega_dot[t]) * 0.5 } else { d.omega_dot[t] };
                (quat::error(&g, &q_mid), wd)
            } else {
                (quat::error(&g, &d.q[t]), d.omega_dot[t])
            };
            for c in 0..3 {
                data[(r, c)] = tau * d.omega[t][c];
                data[(r, 3 + c)] = e[c];
                data[(r, 6 + c)] = tau * tau * wd[c];
            }
            r += 1;
        }
    }
    let stride = opts.em_stride.max(1);
    let em_rows: Vec<usize> = (0..n).step_by(stride).collect();
    let em_data = DMatrix::from_fn(em_rows.len(), 9, |i, c| data[(em_rows[i], c)]);
    let em = fit_em(
        &em_data,
        &EmOptions {
            k: opts.k,
            restarts: opts.em_restarts,
            max_iter: opts.em_max_iter,
            tol: 1e-7,
            reg: opts.em_reg,
            seed: opts.seed,
        },
    )
    .map_err(|e| match e {
        LearnerError::Data { problem, .. } => {
            LearnerError::Data { fit: format!("orientation GMM on [ω; e; ω̇] ({n} samples)"), problem }
        }
        other => other,
    })?;
    let gating = em.gmm.gating(0..6)?;
    let k = opts.k;
    let mut h = vec![0.0; k];
    let hs: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            let z: Vec<f64> = (0..6).map(|c| data[(i, c)]).collect();
            gating.weights_into(&z, &mut h);
            h.clone()
        })
        .collect();

    // Nominal isotropic model ω̇' = −c ω' + b e fitted by least squares, made feasible with an
    // isotropic metric that certifies the decay-rate floor; the ridge pulls unvisited
    // directions of every A_k toward it.
    let rate = scaled_rate(opts, tau);
    let rates = vec![rate; k];
    let (c_ls, b_ls) = nominal_gains(&data);
    let nom = Isotropic::certified(c_ls, b_ls, rate, opts.kappa);
    let mut m = DMatrix::<f64>::identity(3, 3) * nom.m;
    let mut a_nom = DMatrix::zeros(3, 6);
    for i in 0..3 {
        a_nom[(i, i)] = -nom.c;
        a_nom[(i, 3 + i)] = nom.b;
    }
    // Initial feasible point for the alternation (every A_k = nominal).
    let mut a: Vec<DMatrix<f64>> = vec![a_nom.clone(); k];
    let mut cost = ls_cost(&data, &hs, &a);
    let mut p = nom.p;
    let settings = SdpSettings::default();
    for _ in 0..opts.alternations {
        match a_step(&data, &hs, &m, &a_nom, &rates, opts) {
            Ok((a_new, p_new)) => {
                let c_new = ls_cost(&data, &hs, &a_new);
                if c_new <= cost {
                    a = a_new;
                    p = p_new;
                    cost = c_new;
                }
            }
            Err(e) => {
                if cost.is_finite() && a.iter().all(|x| x == &a_nom) {
                    return Err(e);
                }
                break;
            }
        }
        match metric_step(&a, &rates, opts, &settings) {
            Ok((m_new, p_new)) => {
                m = m_new;
                p = p_new;
            }
            Err(_) => break,
        }
    }

    let eq44_cost = cost;
    if opts.refine_iterations > 0 && opts.lmi {
        let (a_ref, p_ref) = refine(demos, &gating, &a, p, &m, tau, &rates, opts)?;
        a = a_ref;
        p = p_ref;
        cost = ls_cost(&data, &hs, &a);
    }
    // Back to original units: A_ω = A'_ω/τ, A_q = A'_q/τ²; V in original units has
    // M_o = τ²M, σ = τ, p unchanged.
    let a_orig: Vec<DMatrix<f64>> = a
        .iter()
        .map(|ak| {
            let mut o = ak.clone();
            for i in 0..3 {
                for j in 0..3 {
                    o[(i, j)] /= tau;
                    o[(i, 3 + j)] /= tau * tau;
                }
            }
            o
        })
        .collect();
    let m_o = &m * (tau * tau);
    let gmm = consistent_gmm(&em.gmm, &a, tau)?;
    let mut model = OrientationModel {
        format: FORMAT.into(),
        version: VERSION,
        gmm,
        a: a_orig,
        m_o,
        sigma: tau,
        p,
        kappa: opts.kappa,
        time_scale: tau,
        peak_speed,
        q_g: demos[0].goal(),
        cost: cost / (tau.powi(4)),
        eq44_cost: eq44_cost / (tau.powi(4)),
        settling: opts.settling,
        certificate: empty_certificate(),
        gating: None,
    };
    model.rebuild()?;
    model.certificate = model.check(&opts.certificate, opts.seed);
    Ok(model)
}

/// Least-squares `ω̇' ≈ −c ω' + b e` over all samples and axes (scaled units); `(1, 1)` when
/// the data do not determine both.
fn nominal_gains(data: &DMatrix<f64>) -> (f64, f64) {
    let (mut sww, mut swe, mut see, mut swy, mut sey) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for i in 0..data.nrows() {
        for c in 0..3 {
            let (w, e, y) = (data[(i, c)], data[(i, 3 + c)], data[(i, 6 + c)]);
            sww += w * w;
            swe += w * e;
            see += e * e;
            swy += w * y;
            sey += e * y;
        }
    }
    let det = sww * see - swe * swe;
    if det.abs() > 1e-12 * (sww * see).max(1e-300) {
        // y ≈ -c w + b e
        let aw = (swy * see - sey * swe) / det;
        let ae = (sey * sww - swy * swe) / det;
        (-aw, ae)
    } else {
        (1.0, 1.0)
    }
}

/// An isotropic model `A = [−c I, b I]` with the metric `M = m I`, `p` (scaled units, `σ = 1`)
/// that satisfies the certificate with the decay-rate floor: `S + 2 r P ⪯ −εI` and the
/// κ-condition, for any rate `r ≥ 0`. It starts the alternation, so the programs are never
/// infeasible whatever the demonstrations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Isotropic {
    /// Damping `c` (`A_ω = −c I`).
    pub c: f64,
    /// Stiffness `b` (`A_q = b I`).
    pub b: f64,
    /// `M = m I`.
    pub m: f64,
    /// `p` of `V`.
    pub p: f64,
}

impl Isotropic {
    /// The least-squares gains `(c0, b0)` raised until the rate `r` is certified.
    ///
    /// Per axis, with `p = 2(m b + c − 2r)` the off-diagonal of `S + 2rP` vanishes and its
    /// diagonal is `(1 − 2m(c − r), −b(2 − 4rm) + 4r(c − 2r))`. With `m = min(1, 1/(4r))`,
    /// `c ≥ r + 1/m` makes the first ≤ −1; `b ≥ 8r(c − 2r)/(2 − 4rm)` makes the second
    /// ≤ −b/2 (and `b ≥ ½`); `c − 2r ≥ 3/(4m)` then gives `pm ≥ 3/2 + 2m²b`, and
    /// `b ≥ (1.1/κ − 3/2)/(2m²)` the κ-condition `κ p m ≥ 1.1`. At `r = 0` this is `m = 1`,
    /// `c ≥ 1`, `b ≥ ½`, `p = 2(b + c)`.
    pub fn certified(c0: f64, b0: f64, rate: f64, kappa: f64) -> Isotropic {
        let r = rate.max(0.0);
        let m = if r > 0.25 { 1.0 / (4.0 * r) } else { 1.0 };
        let finite = |x: f64, fallback: f64| if x.is_finite() { x } else { fallback };
        let c = finite(c0, 1.0).max(r + 1.0 / m);
        let b = finite(b0, 0.5)
            .max(0.5)
            .max(8.0 * r * (c - 2.0 * r) / (2.0 - 4.0 * r * m))
            .max((1.1 / kappa - 1.5) / (2.0 * m * m));
        Isotropic { c, b, m, p: 2.0 * (m * b + c - 2.0 * r) }
    }
}

fn ls_cost(data: &DMatrix<f64>, hs: &[Vec<f64>], a: &[DMatrix<f64>]) -> f64 {
    let n = data.nrows();
    let mut s = 0.0;
    for i in 0..n {
        let z = DVector::from_iterator(6, (0..6).map(|c| data[(i, c)]));
        let mut y = DVector::zeros(3);
        for (kk, ak) in a.iter().enumerate() {
            y += (ak * &z) * hs[i][kk];
        }
        for c in 0..3 {
            s += 0.5 * (y[c] - data[(i, 6 + c)]).powi(2);
        }
    }
    s / n as f64
}

/// A GMM on `[ω; e; ω̇]` in original units whose regression is exactly `A_k z` (`b_k = 0`).
fn consistent_gmm(g: &Gmm, a_scaled: &[DMatrix<f64>], tau: f64) -> Result<Gmm> {
    // scaling of the 9 coordinates from scaled to original units
    let s: Vec<f64> = (0..9)
        .map(|i| {
            if i < 3 {
                1.0 / tau
            } else if i < 6 {
                1.0
            } else {
                1.0 / (tau * tau)
            }
        })
        .collect();
    let mut means = Vec::new();
    let mut covs = Vec::new();
    for (kk, ak) in a_scaled.iter().enumerate() {
        let mu = &g.means[kk];
        let cov = &g.covs[kk];
        let mu_z = mu.rows(0, 6).into_owned();
        let s_z = cov.slice((0, 0), (6, 6)).into_owned();
        // conditional covariance of ω̇ given z from EM, kept as the residual
        let s_yz = cov.slice((6, 0), (3, 6)).into_owned();
        let s_yy = cov.slice((6, 6), (3, 3)).into_owned();
        let s_z_inv = s_z.clone().try_inverse().ok_or_else(|| {
            LearnerError::model("orientation GMM", format!("component {kk}"), "Σ_z is singular")
        })?;
        let mut resid = &s_yy - &s_yz * &s_z_inv * s_yz.transpose();
        resid = (&resid + resid.transpose()) * 0.5;
        let floor = 1e-9 * (1.0 + s_yy.trace());
        for i in 0..3 {
            resid[(i, i)] += floor;
        }
        let mut m9 = DVector::zeros(9);
        m9.rows_mut(0, 6).copy_from(&mu_z);
        m9.rows_mut(6, 3).copy_from(&(ak * &mu_z));
        let mut c9 = DMatrix::zeros(9, 9);
        c9.slice_mut((0, 0), (6, 6)).copy_from(&s_z);
        let cross = ak * &s_z;
        c9.slice_mut((6, 0), (3, 6)).copy_from(&cross);
        c9.slice_mut((0, 6), (6, 3)).copy_from(&cross.transpose());
        c9.slice_mut((6, 6), (3, 3)).copy_from(&(&cross * ak.transpose() + resid));
        for i in 0..9 {
            m9[i] *= s[i];
            for j in 0..9 {
                c9[(i, j)] *= s[i] * s[j];
            }
        }
        means.push(m9);
        covs.push((&c9 + c9.transpose()) * 0.5);
    }
    Gmm::new(g.priors.clone(), means, covs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sdp::{max_eig, min_eig};

    /// `S + 2rP` and `P` of one axis of an isotropic model (scaled units, σ = 1).
    fn lmi_of(n: &Isotropic, r: f64) -> (DMatrix<f64>, DMatrix<f64>) {
        let s = DMatrix::from_row_slice(
            2,
            2,
            &[1.0 - 2.0 * n.m * n.c, n.m * n.b + n.c - 0.5 * n.p, 0.0, -2.0 * n.b],
        );
        let s = DMatrix::from_row_slice(2, 2, &[s[(0, 0)], s[(0, 1)], s[(0, 1)], s[(1, 1)]]);
        let p = DMatrix::from_row_slice(2, 2, &[n.m, -1.0, -1.0, n.p]);
        (&s + &p * (2.0 * r), p)
    }

    #[test]
    fn the_isotropic_start_certifies_any_rate() {
        for &r in &[0.0, 0.1, 0.25, 0.3, 1.0, 3.4, 10.0, 50.0] {
            for &(c0, b0) in &[(0.0, 0.0), (1.0, 1.0), (40.0, 0.01), (0.01, 400.0), (f64::NAN, f64::INFINITY)]
            {
                for &kappa in &[0.05, 0.3, 0.7, 0.74] {
                    let n = Isotropic::certified(c0, b0, r, kappa);
                    let (lmi, p) = lmi_of(&n, r);
                    assert!(max_eig(&lmi) <= -0.25, "r {r} c0 {c0} b0 {b0}: {n:?} λ_max {}", max_eig(&lmi));
                    // [[M, −I], [−I, κpI]] ⪰ 0 ⇔ κ p m ≥ 1
                    assert!(kappa * n.p * n.m >= 1.0, "κ-condition, r {r}: {n:?}");
                    assert!(min_eig(&p) > 0.0);
                }
            }
        }
        // at r = 0 it is the plain least-squares start pushed to c ≥ 1, b ≥ ½, p = 2(b + c)
        assert_eq!(Isotropic::certified(3.0, 2.0, 0.0, 0.7), Isotropic { c: 3.0, b: 2.0, m: 1.0, p: 10.0 });
    }
}
