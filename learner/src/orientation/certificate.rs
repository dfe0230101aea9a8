//! The certificate of a trained orientation model (module docs of [`crate::orientation`]):
//! every `S_k ⪯ −εI` recomputed in f64, the paper's Eq. 37 with the implied `γ_o`, `M_o ≻ 0`,
//! the κ-condition of `V`, `sym(A_q) ≻ 0` (so `det A_q ≠ 0`, Eq. 39), and rollouts from random
//! far orientations (a quarter of them between 170° and 179.9°) and angular velocities that
//! must all reach the goal at rest without leaving S³.
//!
//! ```no_run
//! # fn f(model: &learner::orientation::OrientationModel) {
//! let cert = model.check(&learner::orientation::CertificateOptions::default(), 7);
//! assert_eq!(cert, model.certificate); // what training stored, recomputed
//! println!("{}", model.certificate_summary());
//! # }
//! ```

use super::{CertificateOptions, OrientationModel};
use crate::quat;
use crate::sdp::{max_eig, min_eig};
use nalgebra::{DMatrix, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Largest `|‖q‖ − 1|` the certificate accepts over its rollouts. They run 60 mean demo durations
/// from up to 48 starts (tens of thousands of exact steps), so rounding accumulates past the
/// 1e-12 that a demo-length reproduction keeps; 1e-10 still proves the exponential-map integrator
/// never leaves S³ in any meaningful sense.
pub const CERT_NORM_TOLERANCE: f64 = 1e-10;

/// The checks a trained orientation model passed (or failed), in original units.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrientationCertificate {
    /// `λ_max(S_k)` of the coupled Lyapunov LMI, every `k` (must be < 0).
    pub lmi_max_eig: Vec<f64>,
    /// The paper's Eq. 37 with the reported `γ_o`: `λ_max(A_ωᵀM_o + M_oA_ω + γ_oM_o)` per `k`.
    pub paper_lmi_max_eig: Vec<f64>,
    /// `γ_o` (half the largest value for which Eq. 37 holds for every `k`).
    pub gamma_o: f64,
    /// `λ_min(M_o)` (must be > 0).
    pub m_o_min_eig: f64,
    /// `λ_min([[M_o, −σI], [−σI, κ p I]])` (must be ≥ 0).
    pub lyapunov_min_eig: f64,
    /// `λ_min(sym(A_q^k))` per `k` (> 0 implies `A_q^k` non-singular, Eq. 39).
    pub a_q_sym_min_eig: Vec<f64>,
    /// `det A_q^k` per `k`.
    pub a_q_det: Vec<f64>,
    /// `V* = π² p (1 − κ)`: starts with `V < V*` are certified to converge.
    pub basin_level: f64,
    /// Rollouts tried.
    pub starts_total: usize,
    /// Rollouts that reached the goal at rest.
    pub starts_converged: usize,
    /// Rollouts whose start lies in the certified basin `V < V*`.
    pub starts_in_basin: usize,
    /// Largest initial error among the starts, degrees.
    pub max_start_angle_deg: f64,
    /// Largest final rotation angle to the goal over the starts, rad.
    pub max_final_angle_rad: f64,
    /// Largest `|‖q‖ − 1|` seen in the certificate rollouts.
    pub max_norm_deviation: f64,
    /// Every check passed.
    pub ok: bool,
}

impl OrientationCertificate {
    /// One line saying which certificate checks failed (or that all passed).
    pub fn summary(&self) -> String {
        let c = self;
        let mut fails = Vec::new();
        let worst = c.lmi_max_eig.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if !(worst < 0.0) {
            fails.push(format!("coupled LMI λ_max = {worst:e} ≥ 0"));
        }
        if !(c.gamma_o > 0.0) {
            fails.push(format!("γ_o = {:e} ≤ 0", c.gamma_o));
        }
        if !(c.m_o_min_eig > 0.0) {
            fails.push(format!("λ_min(M_o) = {:e}", c.m_o_min_eig));
        }
        if c.a_q_sym_min_eig.iter().any(|&v| !(v > 0.0)) {
            fails.push("sym(A_q) not positive definite".into());
        }
        if c.starts_converged != c.starts_total {
            fails.push(format!("{}/{} far starts converged", c.starts_converged, c.starts_total));
        }
        if !(c.max_norm_deviation < CERT_NORM_TOLERANCE) {
            fails.push(format!("norm drift {:e}", c.max_norm_deviation));
        }
        if fails.is_empty() {
            format!(
                "ok: max LMI eigenvalue {worst:.3e}, γ_o = {:.3e}, {}/{} starts converged ({} in the certified basin)",
                c.gamma_o, c.starts_converged, c.starts_total, c.starts_in_basin
            )
        } else {
            fails.join("; ")
        }
    }
}

/// A certificate with nothing checked yet (`ok` false).
pub(super) fn empty_certificate() -> OrientationCertificate {
    OrientationCertificate {
        lmi_max_eig: vec![],
        paper_lmi_max_eig: vec![],
        gamma_o: 0.0,
        m_o_min_eig: 0.0,
        lyapunov_min_eig: 0.0,
        a_q_sym_min_eig: vec![],
        a_q_det: vec![],
        basin_level: 0.0,
        starts_total: 0,
        starts_converged: 0,
        starts_in_basin: 0,
        max_start_angle_deg: 0.0,
        max_final_angle_rad: 0.0,
        max_norm_deviation: 0.0,
        ok: false,
    }
}

impl OrientationModel {
    /// Recompute the certificate: every LMI eigenvalue, `M_o`, `A_q`, and rollouts from
    /// random far orientations and angular velocities.
    pub fn check(&self, opts: &CertificateOptions, seed: u64) -> OrientationCertificate {
        let mut c = empty_certificate();
        let m = &self.m_o;
        let sig = self.sigma;
        c.m_o_min_eig = min_eig(m);
        let mut gamma_max = f64::INFINITY;
        let m_inv_sqrt = {
            let eig = m.clone().symmetric_eigen();
            let d = DMatrix::from_diagonal(&eig.eigenvalues.map(|v| 1.0 / v.max(1e-300).sqrt()));
            &eig.eigenvectors * d * eig.eigenvectors.transpose()
        };
        for ak in &self.a {
            let aw = ak.slice((0, 0), (3, 3)).into_owned();
            let aq = ak.slice((0, 3), (3, 3)).into_owned();
            let mut s = DMatrix::zeros(6, 6);
            let s11 = aw.transpose() * m + m * &aw + DMatrix::identity(3, 3) * sig;
            let s12 = m * &aq - aw.transpose() * sig - DMatrix::identity(3, 3) * (0.5 * self.p);
            let s22 = (&aq + aq.transpose()) * (-sig);
            s.slice_mut((0, 0), (3, 3)).copy_from(&s11);
            s.slice_mut((0, 3), (3, 3)).copy_from(&s12);
            s.slice_mut((3, 0), (3, 3)).copy_from(&s12.transpose());
            s.slice_mut((3, 3), (3, 3)).copy_from(&s22);
            c.lmi_max_eig.push(max_eig(&s));
            let lyap = aw.transpose() * m + m * &aw;
            // largest γ with lyap + γ M ⪯ 0: λ_min(−M^{-1/2} lyap M^{-1/2})
            let g = min_eig(&(-(&m_inv_sqrt * &lyap * &m_inv_sqrt)));
            gamma_max = gamma_max.min(g);
            c.a_q_sym_min_eig.push(min_eig(&((&aq + aq.transpose()) * 0.5)));
            c.a_q_det.push(aq.determinant());
        }
        c.gamma_o = 0.5 * gamma_max;
        for ak in &self.a {
            let aw = ak.slice((0, 0), (3, 3)).into_owned();
            c.paper_lmi_max_eig.push(max_eig(&(aw.transpose() * m + m * &aw + m * c.gamma_o)));
        }
        let mut pos = DMatrix::zeros(6, 6);
        pos.slice_mut((0, 0), (3, 3)).copy_from(m);
        for i in 0..3 {
            pos[(i, 3 + i)] = -sig;
            pos[(3 + i, i)] = -sig;
            pos[(3 + i, 3 + i)] = self.kappa * self.p;
        }
        c.lyapunov_min_eig = min_eig(&pos);
        c.basin_level = std::f64::consts::PI.powi(2) * self.p * (1.0 - self.kappa);

        // rollouts
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x00c0_ffee);
        let q_g = self.q_g;
        let horizon = opts.horizon * self.time_scale;
        let wmax = opts.omega_scale * self.peak_speed.max(1e-6);
        for i in 0..opts.starts {
            let axis = random_unit_vector(&mut rng);
            let angle_deg = if i < opts.starts / 4 {
                rng.gen_range(170.0..=opts.max_angle_deg.max(170.0))
            } else {
                rng.gen_range(0.0..=opts.max_angle_deg)
            };
            let v = axis * (0.5 * angle_deg.to_radians());
            let q0 = quat::exp(&v).conj() * q_g;
            let w0 = random_unit_vector(&mut rng) * (wmax * rng.gen_range(0.0f64..1.0).cbrt());
            let e0 = quat::error(&q_g, &q0);
            if self.lyapunov(&w0, &e0) < c.basin_level {
                c.starts_in_basin += 1;
            }
            c.max_start_angle_deg = c.max_start_angle_deg.max(2.0 * e0.norm().to_degrees());
            let run = self.run_to_convergence(&q0, &w0, &q_g, horizon, opts.tol_rad);
            c.starts_total += 1;
            if run.converged {
                c.starts_converged += 1;
            }
            c.max_final_angle_rad = c.max_final_angle_rad.max(run.final_angle);
            c.max_norm_deviation = c.max_norm_deviation.max(run.max_norm_deviation);
        }
        c.ok = c.lmi_max_eig.iter().all(|&v| v < 0.0)
            && c.paper_lmi_max_eig.iter().all(|&v| v < 0.0)
            && c.gamma_o > 0.0
            && c.m_o_min_eig > 0.0
            && c.lyapunov_min_eig >= -1e-9 * (1.0 + self.p)
            && c.a_q_sym_min_eig.iter().all(|&v| v > 0.0)
            && c.starts_converged == c.starts_total
            && c.max_norm_deviation < CERT_NORM_TOLERANCE;
        c
    }

    /// One line saying which certificate checks failed (or that all passed).
    pub fn certificate_summary(&self) -> String {
        self.certificate.summary()
    }
}

fn random_unit_vector(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0));
        let n = v.norm();
        if n > 1e-3 && n <= 1.0 {
            return v / n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::quat::Quat;
    use nalgebra::DVector;

    /// The module docs' counterexample: the paper's conditions hold, the system diverges.
    #[test]
    fn paper_conditions_are_not_sufficient() {
        let (c, l) = (0.2, 40.0);
        let aw = DMatrix::<f64>::identity(3, 3) * -c;
        let mut aq = DMatrix::<f64>::identity(3, 3);
        aq[(0, 1)] = l;
        aq[(1, 0)] = -l;
        // Eq. 37 with M = I, γ = c: 2(−c) + c < 0; sym(A_q) = I ≻ 0
        assert!(max_eig(&(aw.transpose() + &aw + DMatrix::identity(3, 3) * c)) < 0.0);
        assert!(min_eig(&((&aq + aq.transpose()) * 0.5)) > 0.0);
        // simulate ω̇ = A_ω ω + A_q e from a small error
        let q_g = Quat::identity();
        let mut q = quat::exp(&Vector3::new(0.01, 0.0, 0.0)).conj();
        let mut w = Vector3::zeros();
        let h = 1e-3;
        let mut grew = false;
        for _ in 0..20_000 {
            let e = quat::error(&q_g, &q);
            let ez = DVector::from_column_slice(e.as_slice());
            let wz = DVector::from_column_slice(w.as_slice());
            let wd = &aw * wz + &aq * ez;
            w += Vector3::new(wd[0], wd[1], wd[2]) * h;
            q = quat::step(&q, &w, h);
            if quat::error(&q_g, &q).norm() > 0.5 {
                grew = true;
                break;
            }
        }
        assert!(grew, "expected the counterexample to move far from the goal");
    }
}
