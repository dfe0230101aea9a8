//! The certificate of a trained position model: the LMI eigenvalues of Eq. 17, `M_p ≻ 0`, the
//! equilibrium residual of Eq. 18 (and `φ(x*) = x*` for a warp), and RK4 rollouts from a ring
//! (d = 2) or sphere (d ≥ 3) of starts at twice the data radius that must all reach the goal.
//!
//! ```no_run
//! # fn f(model: &learner::position::PositionModel, radius: f64) {
//! let cert = learner::position::certify(model, radius, 3.0, 16);
//! assert!(cert.ok, "{cert:?}");
//! # }
//! ```

use super::{PositionModel, VelocityField};
use crate::metrics;
use crate::sdp::{max_eig, min_eig};
use nalgebra::DVector;
use serde::{Deserialize, Serialize};

/// The certificate of a trained model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Certificate {
    /// Largest eigenvalue of `A_kᵀ M_p + M_p A_k + γ_p M_p`, per k (must be ≤ 0).
    pub lmi_max_eig: Vec<f64>,
    /// Smallest eigenvalue of `M_p` (must be > 0).
    pub m_p_min_eig: f64,
    /// `max_k ‖A_k x* + b_k‖`, and `‖φ(x*) − x*‖` for a warped model (must be ≈ 0).
    pub equilibrium_residual: f64,
    /// Radius of the far-start ring / sphere.
    pub far_radius: f64,
    /// Number of far starts.
    pub far_starts_total: usize,
    /// Far starts that reached the goal.
    pub far_starts_converged: usize,
    /// Everything holds.
    pub ok: bool,
}

/// Directions for far starts: a ring for d = 2, a sphere-ish set (±e_i and cube diagonals)
/// for d ≥ 3, ±e for d = 1.
fn far_directions(d: usize, n: usize) -> Vec<Vec<f64>> {
    match d {
        1 => vec![vec![1.0], vec![-1.0]],
        2 => (0..n.max(4))
            .map(|i| {
                let a = 2.0 * std::f64::consts::PI * i as f64 / n.max(4) as f64;
                vec![a.cos(), a.sin()]
            })
            .collect(),
        _ => {
            let mut v = Vec::new();
            for i in 0..d {
                for s in [-1.0, 1.0] {
                    let mut e = vec![0.0; d];
                    e[i] = s;
                    v.push(e);
                }
            }
            // cube diagonals (first three coordinates), normalised
            for m in 0..8u32 {
                let mut e = vec![0.0; d];
                for i in 0..3 {
                    e[i] = if m & (1 << i) != 0 { 1.0 } else { -1.0 } / 3f64.sqrt();
                }
                v.push(e);
            }
            v
        }
    }
}

/// Check a model: LMIs, `M_p`, equilibrium, and rollouts from far starts at `2 × radius`.
/// `duration` is a typical demo duration (sets the rollout step and horizon).
pub fn certify(model: &PositionModel, radius: f64, duration: f64, n_far: usize) -> Certificate {
    let d = model.goal.len();
    let m = model.m_p();
    let lmi: Vec<f64> =
        model.a_mats().iter().map(|a| max_eig(&(a.transpose() * &m + &m * a + &m * model.gamma))).collect();
    let mmin = min_eig(&m);
    let mut eq = model
        .a_mats()
        .iter()
        .zip(&model.b)
        .map(|(a, b)| (a * DVector::from_row_slice(&model.goal) + DVector::from_row_slice(b)).norm())
        .fold(0.0, f64::max);
    // A warp must fix the goal (φ(x*) = x*); it is a diffeomorphism by construction.
    if let Some(w) = &model.warp {
        let g = w.apply(&model.goal);
        eq = eq.max(g.iter().zip(&model.goal).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt());
    }
    let far_radius = 2.0 * radius;
    let dirs = far_directions(d, n_far);
    // Horizon from the guarantee ‖x̃‖_M ≤ e^{−γt/2} ‖x̃₀‖_M, with a margin; the step resolves
    // the demo time scale.
    let mmax = -min_eig(&(-&m));
    let cond = (mmax / mmin.max(1e-300)).sqrt();
    let tol = 1e-3 * radius.max(1e-9);
    let t_max = 3.0 * 2.0 / model.gamma.max(1e-12) * (far_radius * cond / tol).ln().max(1.0);
    let dt = duration / 200.0;
    let steps = ((t_max / dt).ceil() as usize).min(2_000_000);
    let f = |x: &[f64], o: &mut [f64]| model.velocity_into(x, o);
    let mut conv = 0;
    for dir in &dirs {
        let x0: Vec<f64> = model.goal.iter().zip(dir).map(|(g, e)| g + far_radius * e).collect();
        let r = metrics::rollout(&f, &x0, &model.goal, dt, steps, tol);
        if r.converged {
            conv += 1;
        }
    }
    let ok = lmi.iter().all(|&e| e <= 1e-9 * model.gamma.abs().max(1.0))
        && mmin > 0.0
        && eq <= 1e-9 * (1.0 + model.goal.iter().map(|g| g.abs()).fold(0.0, f64::max))
        && conv == dirs.len();
    Certificate {
        lmi_max_eig: lmi,
        m_p_min_eig: mmin,
        equilibrium_residual: eq,
        far_radius,
        far_starts_total: dirs.len(),
        far_starts_converged: conv,
        ok,
    }
}
