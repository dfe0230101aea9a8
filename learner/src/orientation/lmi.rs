//! The convex programs of the orientation learner (scaled units, `σ = 1`): `S_k` as an affine
//! expression of `A_k` and `p`, the A-step (Eq. 44 over `A_k`, `p` under `S_k ⪯ −εI` and the
//! κ-condition, the metric `M` fixed) and the metric step (with `A_k` fixed, the `M`, `p` that
//! maximise the margin of every `S_k`).
//!
//! With `K` components the A-step has `18 K + 1` unknowns and `K` 6 × 6 LMIs; the metric step
//! has 8 unknowns (`M`, `p` and the margin `t`), `K` 6 × 6 LMIs, the 6 × 6 positivity
//! condition of `V` and the bounds `M ⪯ 10³ I`, `p ≤ 10⁴`, `t ≤ 1`. Without the LMIs (an
//! ablation) the A-step is plain least squares and nothing is certified:
//!
//! ```no_run
//! # fn f(demos: &[learner::orientation_demo::OrientationDemo]) {
//! use learner::orientation::{train_unchecked, OrientationOptions};
//! let plain = train_unchecked(demos, &OrientationOptions { lmi: false, ..OrientationOptions::default() });
//! println!("certified: {}", plain.unwrap().certificate.ok); // usually false
//! # }
//! ```

use super::OrientationOptions;
use crate::error::{LearnerError, Result, SolverProblem};
use crate::sdp::{min_eig, LinExpr, MatVar, SdpBuilder, SdpSettings, SymExpr, Var};
use nalgebra::DMatrix;

/// `S_k + 2 r P` as an affine expression of `A_k` (variables) and `p` (variable), `M`, `σ = 1`
/// and the scaled decay rate `rate` (`r τ`) fixed; `P = [[M, −I], [−I, p I]]` is the matrix of
/// `V`, so `S_k + 2 r P ⪯ −εI` for every `k` gives `V̇ ≤ −2 r V` (`rate = 0`: the plain `S_k`).
pub(super) fn s_of_a(ak: &MatVar, p: Var, m: &DMatrix<f64>, rate: f64) -> SymExpr {
    SymExpr::from_fn(6, |r, c| {
        let mut e = LinExpr::default();
        if c < 3 {
            // S11 = M Aω + Aωᵀ M + I  (+ 2r M)
            for l in 0..3 {
                e.add_term(ak.var(l, c).unwrap(), m[(r, l)]);
                e.add_term(ak.var(l, r).unwrap(), m[(l, c)]);
            }
            if r == c {
                e.constant += 1.0;
            }
            e.constant += 2.0 * rate * m[(r, c)];
        } else if r < 3 {
            // S12 = M Aq − Aωᵀ − (p/2) I  (− 2r I)
            let j = c - 3;
            for l in 0..3 {
                e.add_term(ak.var(l, 3 + j).unwrap(), m[(r, l)]);
            }
            e.add_term(ak.var(j, r).unwrap(), -1.0);
            if r == j {
                e.add_term(p, -0.5);
                e.constant -= 2.0 * rate;
            }
        } else {
            // S22 = −(Aq + Aqᵀ)  (+ 2r p I)
            let (i, j) = (r - 3, c - 3);
            e.add_term(ak.var(i, 3 + j).unwrap(), -1.0);
            e.add_term(ak.var(j, 3 + i).unwrap(), -1.0);
            if i == j && rate != 0.0 {
                e.add_term(p, 2.0 * rate);
            }
        }
        e
    })
}

/// The A-step: Eq. 44 over `A_k` and `p` with the metric `M` fixed (scaled units, σ = 1).
pub(super) fn a_step(
    data: &DMatrix<f64>,
    hs: &[Vec<f64>],
    m: &DMatrix<f64>,
    a_nom: &DMatrix<f64>,
    rates: &[f64],
    opts: &OrientationOptions,
) -> Result<(Vec<DMatrix<f64>>, f64)> {
    let k = hs[0].len();
    let n = data.nrows();
    let mut b = SdpBuilder::new();
    let avars: Vec<MatVar> = (0..k).map(|_| b.matrix_var(3, 6)).collect();
    let p = b.scalar_var();
    let w = 1.0 / n as f64;
    let mut gram_trace = 0.0;
    for i in 0..n {
        for r in 0..3 {
            let mut vars = Vec::with_capacity(6 * k);
            let mut coefs = Vec::with_capacity(6 * k);
            for kk in 0..k {
                let hk = hs[i][kk];
                if hk < 1e-12 {
                    continue;
                }
                for c in 0..6 {
                    vars.push(avars[kk].var(r, c).unwrap());
                    coefs.push(hk * data[(i, c)]);
                }
            }
            gram_trace += w * coefs.iter().map(|x| x * x).sum::<f64>();
            b.add_ls_row_dense(&vars, &coefs, data[(i, 6 + r)], w);
        }
    }
    let nv = (18 * k) as f64;
    let lambda = opts.prox * gram_trace / nv;
    for av in &avars {
        let vars = av.free_vars();
        // free_vars is column-major, like a_nom's storage
        let center: Vec<f64> = a_nom.iter().copied().collect();
        b.add_prox(&vars, &center, lambda.max(1e-12));
    }
    for (av, &rate) in avars.iter().zip(rates).filter(|_| opts.lmi) {
        let mut s = s_of_a(av, p, m, rate);
        s.add_identity(opts.epsilon);
        b.add_nsd(s);
    }
    // κ p ≥ λ_max(M⁻¹) (+ margin): the positivity / basin condition with M fixed
    let m_inv_max = 1.0 / min_eig(m);
    let mut e = LinExpr::var(p, opts.kappa);
    e.constant = -m_inv_max * (1.0 + 1e-6);
    b.add_nonneg(e);
    let sol = b.solve(&SdpSettings::default())?;
    let a: Vec<DMatrix<f64>> = avars.iter().map(|av| sol.mat(av)).collect();
    let p_val = sol.value(&LinExpr::var(p, 1.0));
    Ok((a, p_val))
}

/// The metric step: with `A_k` fixed, the `M ≻ 0`, `p` that maximise the margin of every
/// `S_k + 2 r P` (bounded so the program is compact; `rate` = `r τ`). Keeps the current `A_k`
/// feasible with room to move in the next A-step.
pub(super) fn metric_step(
    a: &[DMatrix<f64>],
    rates: &[f64],
    opts: &OrientationOptions,
    settings: &SdpSettings,
) -> Result<(DMatrix<f64>, f64)> {
    let mut b = SdpBuilder::new();
    let m = b.sym_var(3);
    let p = b.scalar_var();
    let t = b.scalar_var();
    for (ak, &rate) in a.iter().zip(rates) {
        let s = SymExpr::from_fn(6, |r, c| {
            let mut e = LinExpr::default();
            if c < 3 {
                for l in 0..3 {
                    // (M Aω)_{rc} = Σ_l M_{rl} Aω_{lc};  (Aωᵀ M)_{rc} = Σ_l Aω_{lr} M_{lc}
                    e.add_term(m.var(r, l), ak[(l, c)]);
                    e.add_term(m.var(l, c), ak[(l, r)]);
                }
                if rate != 0.0 {
                    e.add_term(m.var(r, c), 2.0 * rate);
                }
                if r == c {
                    e.constant += 1.0 + opts.epsilon;
                    e.add_term(t, 1.0);
                }
            } else if r < 3 {
                let j = c - 3;
                for l in 0..3 {
                    e.add_term(m.var(r, l), ak[(l, 3 + j)]);
                }
                e.constant -= ak[(j, r)];
                if r == j {
                    e.add_term(p, -0.5);
                    e.constant -= 2.0 * rate;
                }
            } else {
                let (i, j) = (r - 3, c - 3);
                e.constant -= ak[(i, 3 + j)] + ak[(j, 3 + i)];
                if i == j {
                    e.constant += opts.epsilon;
                    if rate != 0.0 {
                        e.add_term(p, 2.0 * rate);
                    }
                }
            }
            e
        });
        b.add_nsd(s);
    }
    // [[M, −I], [−I, κ p I]] ⪰ 0
    let pos = SymExpr::from_fn(6, |r, c| {
        if c < 3 {
            m.entry(r, c)
        } else if r < 3 {
            LinExpr::constant(if r == c - 3 { -1.0 } else { 0.0 })
        } else if r == c {
            LinExpr::var(p, opts.kappa)
        } else {
            LinExpr::default()
        }
    });
    b.add_psd(pos);
    // bounds: M ⪯ 1e3 I, p ≤ 1e4, t ≤ 1 (margins beyond 1 buy nothing)
    let mut upper = SymExpr::from_sym(&m).negated();
    upper.add_identity(1e3);
    b.add_psd(upper);
    b.add_nonneg(LinExpr { constant: 1e4, terms: vec![(p, -1.0)] });
    b.add_nonneg(LinExpr { constant: 1.0, terms: vec![(t, -1.0)] });
    b.add_linear_cost(&LinExpr::var(t, -1.0));
    let sol = b.solve(settings)?;
    let t_val = sol.value(&LinExpr::var(t, 1.0));
    if t_val < 0.0 {
        return Err(LearnerError::Solver { problem: SolverProblem::NoFeasibleMetric { margin: t_val } });
    }
    Ok((sol.sym(&m), sol.value(&LinExpr::var(p, 1.0))))
}
