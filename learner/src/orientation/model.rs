//! The CDSP orientation model (module docs of [`crate::orientation`]): its parameters in
//! original units, `ω̇ = Σ_k h_k(z) A_k z`, the Lyapunov function `V`, and rollouts with the
//! exact exponential map (explicit midpoint for `ω`, substeps from the linearisations'
//! spectral radius).
//!
//! ```no_run
//! # fn f(model: &learner::orientation::OrientationModel) {
//! use learner::quat::{self, Quat};
//! use nalgebra::Vector3;
//! let goal = Quat::identity();
//! let start = quat::exp(&Vector3::new(0.0, 0.0, 0.6)); // 1.2 rad about z
//! let run = model.run_to_convergence(&start, &Vector3::zeros(), &goal, 30.0, 1e-3);
//! assert!(run.converged && run.max_v_increase <= 1e-9);
//! # }
//! ```

use super::{OrientationCertificate, Settling};
use crate::error::Result;
use crate::gmm::{Gating, Gmm};
use crate::orientation_demo::OrientationTrajectory;
use crate::quat::{self, Quat};
use nalgebra::{DMatrix, DVector, Vector3};
use serde::{Deserialize, Serialize};

/// A trained CDSP orientation model (original units).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct OrientationModel {
    /// [`FORMAT`](super::FORMAT).
    pub format: String,
    /// [`VERSION`](super::VERSION).
    pub version: u32,
    /// The GMM on `[ω; e; ω̇]` (9-D), consistent with `A_k` and `b_k = 0`:
    /// `μ_ω̇ = A_k μ_z`, `Σ_ω̇z = A_k Σ_z` (so the paper's `A_k = Σ_ω̇z Σ_z⁻¹`).
    pub gmm: Gmm,
    /// `A_o^k = [A_ω^k  A_q^k]` (3 × 6).
    pub a: Vec<DMatrix<f64>>,
    /// The contraction metric `M_o` (3 × 3).
    pub m_o: DMatrix<f64>,
    /// `σ` of the Lyapunov function.
    pub sigma: f64,
    /// `p` of the Lyapunov function.
    pub p: f64,
    /// `κ` used in the positivity condition.
    pub kappa: f64,
    /// Time scale `τ` used in training (mean demo duration), s.
    pub time_scale: f64,
    /// Peak demo angular speed, rad/s (scales the certificate's initial velocities).
    pub peak_speed: f64,
    /// The goal of the training demos (rollouts may be given another).
    pub q_g: Quat,
    /// Training cost Eq. 44 (mean of ½‖ω̂̇ − ω̇‖², rad²/s⁴) of the final model.
    pub cost: f64,
    /// Eq. 44 at the end of the paper's fit, before the trajectory refinement.
    pub eq44_cost: f64,
    /// The settling requirement it was trained (and is certified) for; none in files written
    /// before it existed.
    #[serde(default)]
    pub settling: Option<Settling>,
    /// The certificate computed after training.
    pub certificate: OrientationCertificate,
    #[serde(skip)]
    pub(super) gating: Option<Gating>,
}

/// Result of a rollout run until convergence.
#[derive(Clone, Debug)]
pub struct ConvergenceRun {
    /// Reached the goal at rest within the horizon.
    pub converged: bool,
    /// Time taken (or the horizon), s.
    pub time: f64,
    /// Final rotation angle to the goal, rad.
    pub final_angle: f64,
    /// Largest `|‖q‖ − 1|` on the way.
    pub max_norm_deviation: f64,
    /// Largest relative increase of `V` between steps (numerical check of the certificate).
    pub max_v_increase: f64,
}
impl OrientationModel {
    /// Rebuild the fast gating from the stored GMM (after deserialising).
    pub fn rebuild(&mut self) -> Result<()> {
        // The gating lives in scaled units (as trained): z' = [τω; e].
        let tau = self.time_scale;
        let mut means = Vec::new();
        let mut covs = Vec::new();
        for kk in 0..self.gmm.priors.len() {
            let mut mu = self.gmm.means[kk].rows(0, 6).into_owned();
            let mut c = self.gmm.covs[kk].slice((0, 0), (6, 6)).into_owned();
            for i in 0..6 {
                let si = if i < 3 { tau } else { 1.0 };
                mu[i] *= si;
                for j in 0..6 {
                    let sj = if j < 3 { tau } else { 1.0 };
                    c[(i, j)] *= si * sj;
                }
            }
            means.push(mu);
            covs.push(c);
        }
        self.gating = Some(Gating::new(&self.gmm.priors, &means, &covs)?);
        Ok(())
    }

    /// Number of Gaussians.
    pub fn k(&self) -> usize {
        self.a.len()
    }

    /// `ω̇ = Σ_k h_k(z) A_k z` at angular velocity `ω` and error `e = log(q_g ⊗ q̄)`.
    pub fn omega_dot(&self, omega: &Vector3<f64>, e: &Vector3<f64>) -> Vector3<f64> {
        let mut h = [0.0f64; 64];
        let k = self.k();
        let tau = self.time_scale;
        let zs = [tau * omega.x, tau * omega.y, tau * omega.z, e.x, e.y, e.z];
        let gating = self.gating.as_ref().expect("gating built at construction / load");
        let mut hv;
        let hw: &mut [f64] = if k <= 64 {
            &mut h[..k]
        } else {
            hv = vec![0.0; k];
            &mut hv
        };
        gating.weights_into(&zs, hw);
        let z = [omega.x, omega.y, omega.z, e.x, e.y, e.z];
        let mut out = Vector3::zeros();
        for (kk, ak) in self.a.iter().enumerate() {
            let hk = hw[kk];
            if hk == 0.0 {
                continue;
            }
            for r in 0..3 {
                let mut s = 0.0;
                for c in 0..6 {
                    s += ak[(r, c)] * z[c];
                }
                out[r] += hk * s;
            }
        }
        out
    }

    /// The Lyapunov function `V = ωᵀM_oω − 2σωᵀe + p‖e‖²`.
    pub fn lyapunov(&self, omega: &Vector3<f64>, e: &Vector3<f64>) -> f64 {
        let w = DVector::from_column_slice(omega.as_slice());
        (w.transpose() * &self.m_o * &w)[0] - 2.0 * self.sigma * omega.dot(e) + self.p * e.norm_squared()
    }

    /// Largest stable step for the explicit midpoint integrator, from the linearisations.
    pub(super) fn max_step(&self) -> f64 {
        let mut rho: f64 = 1e-12;
        for ak in &self.a {
            let mut f = DMatrix::zeros(6, 6);
            f.slice_mut((0, 0), (3, 6)).copy_from(ak);
            for i in 0..3 {
                f[(3 + i, i)] = -0.5;
            }
            let ev = f.complex_eigenvalues();
            for v in ev.iter() {
                rho = rho.max(v.re.hypot(v.im));
            }
        }
        0.2 / rho
    }

    /// One step of length `h`: explicit midpoint for `ω`, the exact exponential map for `q`
    /// with the step's mean angular velocity. `q` is never renormalised.
    fn step(&self, q: &mut Quat, omega: &mut Vector3<f64>, q_g: &Quat, h: f64) {
        let e0 = quat::error(q_g, q);
        let k1 = self.omega_dot(omega, &e0);
        let w_mid = *omega + k1 * (0.5 * h);
        let q_mid = quat::step(q, &(*omega), 0.5 * h);
        let k2 = self.omega_dot(&w_mid, &quat::error(q_g, &q_mid));
        let w_new = *omega + k2 * h;
        *q = quat::step(q, &((*omega + w_new) * 0.5), h);
        *omega = w_new;
    }

    /// Integrate from `q0`, `ω0` toward `q_g`, reporting the state at `times` (substeps as
    /// needed for stability).
    pub fn rollout(
        &self,
        q0: &Quat,
        omega0: &Vector3<f64>,
        q_g: &Quat,
        times: &[f64],
    ) -> OrientationTrajectory {
        let hmax = self.max_step();
        let mut q = *q0;
        let mut w = *omega0;
        let mut out = OrientationTrajectory {
            times: times.to_vec(),
            q: Vec::with_capacity(times.len()),
            omega: Vec::with_capacity(times.len()),
        };
        for i in 0..times.len() {
            out.q.push(q);
            out.omega.push(w);
            if i + 1 == times.len() {
                break;
            }
            let dt = times[i + 1] - times[i];
            let sub = (dt / hmax).ceil().max(1.0) as usize;
            let h = dt / sub as f64;
            for _ in 0..sub {
                self.step(&mut q, &mut w, q_g, h);
            }
        }
        out
    }

    /// The slowest time (s) from `from` rad off `q_g`, at rest, to within `to` rad and at rest
    /// ([`OrientationModel::run_to_convergence`]), over starts turned about ± each axis;
    /// infinite if one takes longer than `horizon`.
    pub fn settling_time(&self, q_g: &Quat, from: f64, to: f64, horizon: f64) -> f64 {
        let mut worst: f64 = 0.0;
        for q0 in axis_starts(q_g, from) {
            let r = self.run_to_convergence(&q0, &Vector3::zeros(), q_g, horizon, to);
            worst = worst.max(if r.converged { r.time } else { f64::INFINITY });
        }
        worst
    }

    /// The time (s) after which the rotation angle to `q_g` stays below `to` (rad), integrating
    /// from `q0`, `ω0` for `horizon` s; infinite if it is not below `to` at the horizon. This is
    /// what [`Settling`] bounds (the angle only: the lab's convergence test looks at the pose).
    pub fn time_within(&self, q0: &Quat, omega0: &Vector3<f64>, q_g: &Quat, to: f64, horizon: f64) -> f64 {
        let h = self.max_step().min(self.time_scale / 200.0);
        let (mut q, mut w) = (*q0, *omega0);
        let (mut t, mut last_out) = (0.0, 0.0);
        while t < horizon {
            if 2.0 * quat::error(q_g, &q).norm() >= to {
                last_out = t;
            }
            self.step(&mut q, &mut w, q_g, h);
            t += h;
        }
        if 2.0 * quat::error(q_g, &q).norm() >= to {
            return f64::INFINITY;
        }
        // the crossing lies in the step after the last sample outside
        last_out + h
    }

    /// Integrate until the goal is reached at rest (angle < `tol`, `‖ω‖τ < tol`) or `horizon` s.
    pub fn run_to_convergence(
        &self,
        q0: &Quat,
        omega0: &Vector3<f64>,
        q_g: &Quat,
        horizon: f64,
        tol: f64,
    ) -> ConvergenceRun {
        let h = self.max_step().min(self.time_scale / 200.0);
        let mut q = *q0;
        let mut w = *omega0;
        let mut t = 0.0;
        let mut dev: f64 = 0.0;
        let mut v_prev = self.lyapunov(&w, &quat::error(q_g, &q));
        let mut v_inc: f64 = 0.0;
        let v0 = v_prev.max(1e-300);
        loop {
            let e = quat::error(q_g, &q);
            let angle = 2.0 * e.norm();
            if angle < tol && w.norm() * self.time_scale < tol {
                return ConvergenceRun {
                    converged: true,
                    time: t,
                    final_angle: angle,
                    max_norm_deviation: dev,
                    max_v_increase: v_inc,
                };
            }
            if t >= horizon {
                return ConvergenceRun {
                    converged: false,
                    time: t,
                    final_angle: angle,
                    max_norm_deviation: dev,
                    max_v_increase: v_inc,
                };
            }
            self.step(&mut q, &mut w, q_g, h);
            t += h;
            dev = dev.max((q.norm() - 1.0).abs());
            let v = self.lyapunov(&w, &quat::error(q_g, &q));
            v_inc = v_inc.max((v - v_prev) / v0);
            v_prev = v;
        }
    }
}

/// Starts `from` rad off `q_g` turned about ± each axis (the six rest starts of the settling
/// checks).
pub(super) fn axis_starts(q_g: &Quat, from: f64) -> Vec<Quat> {
    (0..6)
        .map(|i| {
            let mut axis = Vector3::zeros();
            axis[i / 2] = if i % 2 == 0 { 1.0 } else { -1.0 };
            // exp takes half the rotation angle.
            quat::exp(&(axis * (0.5 * from))) * *q_g
        })
        .collect()
}
