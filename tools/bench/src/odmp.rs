//! The orientation DMP of Ude, Nemec, Petrič & Morimoto (ICRA 2014), the paper's comparison
//! method in Sect. 5.2, written from its published equations:
//!
//! ```text
//! τ η̇ = α_z (β_z 2 log(q_g ⊗ q̄) − η) + f(x)
//! τ q̇ = ½ η ⊗ q                      (η = τ ω, world frame)
//! τ ẋ = −α_x x
//! f(x) = Σ_i w_i ψ_i(x) x / Σ_i ψ_i(x),   ψ_i(x) = exp(−h_i (x − c_i)²)
//! ```
//!
//! (`log` is the half-angle logarithm of Eq. 27, hence the factor 2.) The weights `w_i ∈ R³` are
//! learned by locally weighted regression per kernel and axis from one demonstration, with
//! `f_target = τ² ω̇ − α_z (β_z 2 log(q_g ⊗ q̄) − τ ω)`. The scaling matrix `D_o` of Ude et al.
//! (which only matters when the goal changes) is the identity here: training and testing use
//! the same trajectory, as in the paper's benchmark. Integration follows Ude et al.:
//! `η ← η + dt η̇`, `q ← exp(dt/2 · η/τ) ⊗ q` (so ODMP also stays on S³ to rounding).
//!
//! Parameters ([`OdmpParams::default`]): `α_z = 48`, `β_z = α_z/4 = 12` (critical damping),
//! `α_x = 2`, `N = 50` kernels at `c_i = exp(−α_x (i−1)/(N−1))`, `h_i = 1/(c_{i+1} − c_i)²`
//! (`h_N = h_{N−1}`), `τ` = the demonstration's duration.
//!
//! ```
//! use cdsp_bench::odmp::{Odmp, OdmpParams};
//! use cdsp_bench::synthetic::{generate, SyntheticConfig};
//! let demo = &generate(&SyntheticConfig { n: 1, ..Default::default() }).unwrap()[0];
//! let dmp = Odmp::train(demo, &OdmpParams::default()).unwrap();
//! let rep = dmp.rollout(&demo.q[0], &demo.omega[0], &demo.times);
//! let err = learner::quat::error(&demo.goal(), rep.q.last().unwrap()).norm();
//! assert!(err < 1e-2);
//! ```

use crate::error::{BenchError, Result};
use learner::orientation_demo::{OrientationDemo, OrientationTrajectory};
use learner::quat::{self, Quat};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Design parameters of the orientation DMP.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OdmpParams {
    /// Stiffness-like gain `α_z`.
    pub alpha_z: f64,
    /// `β_z` (critically damped at `α_z / 4`).
    pub beta_z: f64,
    /// Canonical system decay `α_x`.
    pub alpha_x: f64,
    /// Number of Gaussian kernels `N`.
    pub n_kernels: usize,
    /// Ridge added to each kernel's regression denominator (numerical safety only).
    pub ridge: f64,
}

impl Default for OdmpParams {
    fn default() -> Self {
        OdmpParams { alpha_z: 48.0, beta_z: 12.0, alpha_x: 2.0, n_kernels: 50, ridge: 1e-10 }
    }
}

/// A trained orientation DMP.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Odmp {
    /// Parameters it was trained with.
    pub params: OdmpParams,
    /// Temporal scaling `τ` (the demo's duration), s.
    pub tau: f64,
    /// Goal orientation.
    pub q_g: Quat,
    /// Kernel centres `c_i`.
    pub centers: Vec<f64>,
    /// Kernel widths `h_i`.
    pub widths: Vec<f64>,
    /// Kernel weights `w_i`.
    pub weights: Vec<Vector3<f64>>,
}

impl Odmp {
    /// Learn the forcing term from one demonstration.
    pub fn train(demo: &OrientationDemo, p: &OdmpParams) -> Result<Self> {
        if p.n_kernels < 2 {
            return Err(BenchError::Setting {
                setting: "ODMP n_kernels",
                value: p.n_kernels.to_string(),
                expected: "at least 2 kernels",
            });
        }
        for (setting, v) in
            [("ODMP alpha_z", p.alpha_z), ("ODMP beta_z", p.beta_z), ("ODMP alpha_x", p.alpha_x)]
        {
            if !(v > 0.0) {
                return Err(BenchError::Setting { setting, value: v.to_string(), expected: "a gain > 0" });
            }
        }
        let tau = demo.duration();
        let t0 = demo.times[0];
        let n = p.n_kernels;
        let centers: Vec<f64> = (0..n).map(|i| (-p.alpha_x * i as f64 / (n - 1) as f64).exp()).collect();
        let mut widths: Vec<f64> = (0..n - 1).map(|i| 1.0 / (centers[i + 1] - centers[i]).powi(2)).collect();
        widths.push(widths[n - 2]);
        let q_g = demo.goal();
        let xs: Vec<f64> = demo.times.iter().map(|t| (-p.alpha_x * (t - t0) / tau).exp()).collect();
        let targets: Vec<Vector3<f64>> = (0..demo.len())
            .map(|t| {
                let e2 = 2.0 * quat::error(&q_g, &demo.q[t]);
                tau * tau * demo.omega_dot[t] - p.alpha_z * (p.beta_z * e2 - tau * demo.omega[t])
            })
            .collect();
        let weights = (0..n)
            .map(|i| {
                let (mut num, mut den) = (Vector3::zeros(), p.ridge);
                for (x, f) in xs.iter().zip(&targets) {
                    let psi = (-widths[i] * (x - centers[i]).powi(2)).exp();
                    num += f * (psi * x);
                    den += psi * x * x;
                }
                num / den
            })
            .collect();
        Ok(Odmp { params: p.clone(), tau, q_g, centers, widths, weights })
    }

    /// The forcing term at phase `x`.
    pub fn forcing(&self, x: f64) -> Vector3<f64> {
        let (mut num, mut den) = (Vector3::zeros(), 0.0);
        for i in 0..self.centers.len() {
            let psi = (-self.widths[i] * (x - self.centers[i]).powi(2)).exp();
            num += self.weights[i] * psi;
            den += psi;
        }
        if den > 0.0 {
            num * (x / den)
        } else {
            Vector3::zeros()
        }
    }

    /// Reproduce from `q0`, `ω0`, reporting the state at `times` (integrated with Ude et al.'s
    /// explicit scheme at the spacing of `times`).
    pub fn rollout(&self, q0: &Quat, omega0: &Vector3<f64>, times: &[f64]) -> OrientationTrajectory {
        let p = &self.params;
        let mut q = *q0;
        let mut eta = omega0 * self.tau;
        let mut x = 1.0f64;
        let mut out = OrientationTrajectory { times: times.to_vec(), q: Vec::new(), omega: Vec::new() };
        for i in 0..times.len() {
            out.q.push(q);
            out.omega.push(eta / self.tau);
            if i + 1 == times.len() {
                break;
            }
            let dt = times[i + 1] - times[i];
            let e2 = 2.0 * quat::error(&self.q_g, &q);
            let eta_dot = (p.alpha_z * (p.beta_z * e2 - eta) + self.forcing(x)) / self.tau;
            q = quat::step(&q, &(eta / self.tau), dt);
            eta += eta_dot * dt;
            x += -p.alpha_x * x / self.tau * dt;
        }
        out
    }
}
