//! Refinement of the orientation model on the reproduction error (`refine_iterations` of
//! [`super::OrientationOptions`]): Levenberg–Marquardt steps on `log(q_demo ⊗ q̄_rollout)` at
//! every `stride`-th sample (`stride` = the longest demo's length / 100), each step one convex
//! program with the A-step's LMIs as hard constraints (metric fixed), so every iterate is
//! certified like the Eq. 44 fit.
//!
//! The Jacobian is taken by forward differences over the `18 K` entries of the `A_k` (step
//! `1e-6 (1 + |a|)`); a step is accepted only if it lowers the error, otherwise the damping
//! grows tenfold (at most four tries per iteration). With no iterations the model is the
//! paper's Eq. 44 fit:
//!
//! ```no_run
//! # fn f(demos: &[learner::orientation_demo::OrientationDemo]) {
//! use learner::orientation::{train, OrientationOptions};
//! let m = train(demos, &OrientationOptions { refine_iterations: 0, ..OrientationOptions::default() }).unwrap();
//! assert_eq!(m.cost, m.eq44_cost);
//! # }
//! ```

use super::lmi::s_of_a;
use super::OrientationOptions;
use crate::error::Result;
use crate::gmm::Gating;
use crate::orientation_demo::OrientationDemo;
use crate::quat::{self, Quat};
use crate::sdp::{min_eig, LinExpr, MatVar, SdpBuilder, SdpSettings, Var};
use nalgebra::{DMatrix, Vector3};

/// Rollout in scaled units (`t' = t/τ`, `ω' = τω`) with flat `A_k` (row-major 3 × 6).
fn rollout_scaled(
    gating: &Gating,
    a: &[[f64; 18]],
    q0: &Quat,
    w0: &Vector3<f64>,
    q_g: &Quat,
    times: &[f64],
    hmax: f64,
) -> Vec<Quat> {
    let k = a.len();
    let mut h = vec![0.0; k];
    let mut f = |w: &Vector3<f64>, q: &Quat| -> Vector3<f64> {
        let e = quat::error(q_g, q);
        let z = [w.x, w.y, w.z, e.x, e.y, e.z];
        gating.weights_into(&z, &mut h);
        let mut out = Vector3::zeros();
        for kk in 0..k {
            if h[kk] == 0.0 {
                continue;
            }
            let ak = &a[kk];
            for r in 0..3 {
                let mut s = 0.0;
                for c in 0..6 {
                    s += ak[6 * r + c] * z[c];
                }
                out[r] += h[kk] * s;
            }
        }
        out
    };
    let mut q = *q0;
    let mut w = *w0;
    let mut out = Vec::with_capacity(times.len());
    for i in 0..times.len() {
        out.push(q);
        if i + 1 == times.len() {
            break;
        }
        let dt = times[i + 1] - times[i];
        let sub = (dt / hmax).ceil().max(1.0) as usize;
        let hs = dt / sub as f64;
        for _ in 0..sub {
            let k1 = f(&w, &q);
            let w_mid = w + k1 * (0.5 * hs);
            let q_mid = quat::step(&q, &w, 0.5 * hs);
            let k2 = f(&w_mid, &q_mid);
            let w_new = w + k2 * hs;
            q = quat::step(&q, &((w + w_new) * 0.5), hs);
            w = w_new;
        }
    }
    out
}

fn flat(a: &[DMatrix<f64>]) -> Vec<[f64; 18]> {
    a.iter()
        .map(|ak| {
            let mut f = [0.0; 18];
            for r in 0..3 {
                for c in 0..6 {
                    f[6 * r + c] = ak[(r, c)];
                }
            }
            f
        })
        .collect()
}

fn spectral_step(a: &[DMatrix<f64>]) -> f64 {
    let mut rho: f64 = 1e-12;
    for ak in a {
        let mut f = DMatrix::zeros(6, 6);
        f.slice_mut((0, 0), (3, 6)).copy_from(ak);
        for i in 0..3 {
            f[(3 + i, i)] = -0.5;
        }
        for v in f.complex_eigenvalues().iter() {
            rho = rho.max(v.re.hypot(v.im));
        }
    }
    0.2 / rho
}

/// Residuals `log(q_demo ⊗ q̄_rollout)` at every `stride`-th sample of every demo.
fn reproduction_residuals(
    demos: &[OrientationDemo],
    gating: &Gating,
    a: &[[f64; 18]],
    tau: f64,
    stride: usize,
    hmax: f64,
) -> Vec<f64> {
    let mut r = Vec::new();
    for d in demos {
        let idx: Vec<usize> = (0..d.len()).step_by(stride).collect();
        let times: Vec<f64> = idx.iter().map(|&i| (d.times[i] - d.times[0]) / tau).collect();
        let qs = rollout_scaled(gating, a, &d.q[0], &(d.omega[0] * tau), &d.goal(), &times, hmax);
        for (j, &i) in idx.iter().enumerate() {
            let e = (d.q[i] * qs[j].conj()).log();
            r.extend_from_slice(e.as_slice());
        }
    }
    r
}

/// Levenberg–Marquardt on the reproduction error with the LMIs of the A-step as hard
/// constraints (metric fixed): each step is one convex program, every iterate is certified.
pub(super) fn refine(
    demos: &[OrientationDemo],
    gating: &Gating,
    a0: &[DMatrix<f64>],
    p0: f64,
    m: &DMatrix<f64>,
    tau: f64,
    rates: &[f64],
    opts: &OrientationOptions,
) -> Result<(Vec<DMatrix<f64>>, f64)> {
    let k = a0.len();
    let samples = demos.iter().map(|d| d.len()).max().unwrap_or(1);
    let stride = (samples / 100).max(1);
    let mut a = a0.to_vec();
    let mut p = p0;
    let mut hmax = spectral_step(&a);
    let mut r = reproduction_residuals(demos, gating, &flat(&a), tau, stride, hmax);
    let mut err = r.iter().map(|x| x * x).sum::<f64>();
    let mut mu = 1e-3;
    for _ in 0..opts.refine_iterations {
        // Jacobian of the residuals w.r.t. the 18K entries of A, by forward differences
        let base = flat(&a);
        let nres = r.len();
        let nv = 18 * k;
        let mut jac = vec![0.0; nres * nv];
        for kk in 0..k {
            for j in 0..18 {
                let mut pert = base.clone();
                let delta = 1e-6 * (1.0 + base[kk][j].abs());
                pert[kk][j] += delta;
                let rp = reproduction_residuals(demos, gating, &pert, tau, stride, hmax);
                let col = 18 * kk + j;
                for i in 0..nres {
                    jac[i * nv + col] = (rp[i] - r[i]) / delta;
                }
            }
        }
        let mut accepted = false;
        for _ in 0..4 {
            let mut b = SdpBuilder::new();
            let avars: Vec<MatVar> = (0..k).map(|_| b.matrix_var(3, 6)).collect();
            let pv = b.scalar_var();
            // variable order: A_k row-major entries, matching `flat`
            let vars: Vec<Var> = (0..k)
                .flat_map(|kk| (0..3).flat_map(move |r| (0..6).map(move |c| (kk, r, c))))
                .map(|(kk, r, c)| avars[kk].var(r, c).unwrap())
                .collect();
            let theta: Vec<f64> = base.iter().flat_map(|x| x.iter().copied()).collect();
            let mut jtj_trace = 0.0;
            for i in 0..nres {
                let row = &jac[i * nv..(i + 1) * nv];
                let target = row.iter().zip(&theta).map(|(j, t)| j * t).sum::<f64>() - r[i];
                jtj_trace += row.iter().map(|x| x * x).sum::<f64>();
                b.add_ls_row_dense(&vars, row, target, 1.0);
            }
            b.add_prox(&vars, &theta, (mu * jtj_trace / nv as f64).max(1e-12));
            for (av, &rate) in avars.iter().zip(rates) {
                let mut s = s_of_a(av, pv, m, rate);
                s.add_identity(opts.epsilon);
                b.add_nsd(s);
            }
            let m_inv_max = 1.0 / min_eig(m);
            let mut e = LinExpr::var(pv, opts.kappa);
            e.constant = -m_inv_max * (1.0 + 1e-6);
            b.add_nonneg(e);
            let sol = match b.solve(&SdpSettings::default()) {
                Ok(s) => s,
                Err(_) => {
                    mu *= 10.0;
                    continue;
                }
            };
            let a_new: Vec<DMatrix<f64>> = avars.iter().map(|av| sol.mat(av)).collect();
            let h_new = spectral_step(&a_new);
            let r_new = reproduction_residuals(demos, gating, &flat(&a_new), tau, stride, h_new);
            let err_new = r_new.iter().map(|x| x * x).sum::<f64>();
            if err_new < err {
                a = a_new;
                p = sol.value(&LinExpr::var(pv, 1.0));
                r = r_new;
                err = err_new;
                hmax = h_new;
                mu = (mu * 0.3).max(1e-7);
                accepted = true;
                break;
            }
            mu *= 10.0;
        }
        if !accepted {
            break;
        }
    }
    Ok((a, p))
}
