//! The certificate of a trained orientation model (module docs of [`crate::orientation`]):
//! every `S_k ⪯ −εI` recomputed in f64, the paper's Eq. 37 with the implied `γ_o`, `M_o ≻ 0`,
//! the κ-condition of `V`, `sym(A_q) ≻ 0` (so `det A_q ≠ 0`, Eq. 39), and rollouts from random
//! far orientations (a quarter of them between 170° and 179.9°) and angular velocities that
//! must all reach the goal at rest without leaving S³; with a [`super::Settling`] requirement
//! also the certified decay rate, the settling bound it implies and six settling rollouts.
//!
//! ```no_run
//! # fn f(model: &learner::orientation::OrientationModel) {
//! let cert = model.check(&learner::orientation::CertificateOptions::default(), 7);
//! assert_eq!(cert, model.certificate); // what training stored, recomputed
//! println!("{}", model.certificate_summary());
//! # }
//! ```

use super::model::axis_starts;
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
    /// The certified decay rate `r` (1/s): the largest with `S_k + 2 r P ⪯ 0` for every `k`
    /// (`P` the matrix of `V`), so `V̇ ≤ −2 r V`; ≤ 0 when none is certified.
    #[serde(default)]
    pub decay_rate: f64,
    /// The certified settling time (s) of the model's [`Settling`](super::Settling) (5° to 1° without one):
    /// `(ln(from/to) + ½ ln(p / (p − σ² λ_max(M_o⁻¹)))) / r`; none without a positive rate.
    #[serde(default)]
    pub settling_bound_s: Option<f64>,
    /// The slowest of six rollouts from `from` off the goal at rest (turned about ± each axis)
    /// until the angle stays within `to` (s); none if one is not within it after three times
    /// the allowed time.
    #[serde(default)]
    pub settling_rollout_s: Option<f64>,
    /// The settling time required (s), when the model was trained for one.
    #[serde(default)]
    pub settling_required_s: Option<f64>,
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
        if let Some(req) = c.settling_required_s {
            match c.settling_bound_s {
                Some(b) if b <= req => {}
                Some(b) => fails.push(format!(
                    "certified settling bound {b:.2} s (decay rate {:.3}/s) exceeds the required {req} s",
                    c.decay_rate
                )),
                None => fails.push(format!(
                    "no positive decay rate certified ({:.3e}/s), so no settling bound; {req} s required",
                    c.decay_rate
                )),
            }
            match c.settling_rollout_s {
                Some(t) if t <= req => {}
                Some(t) => {
                    fails.push(format!("a settling rollout took {t:.2} s, more than the required {req} s"))
                }
                None => fails.push(format!("a settling rollout did not settle within {} s", 3.0 * req)),
            }
        }
        if fails.is_empty() {
            let settling = match (c.settling_bound_s, c.settling_rollout_s) {
                (Some(b), Some(t)) => format!("; settles within {b:.2} s (certified), {t:.2} s (rollouts)"),
                _ => String::new(),
            };
            format!(
                "ok: max LMI eigenvalue {worst:.3e}, γ_o = {:.3e}, {}/{} starts converged ({} in the certified basin){settling}",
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
        decay_rate: 0.0,
        settling_bound_s: None,
        settling_rollout_s: None,
        settling_required_s: None,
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
        let mut s_all = Vec::with_capacity(self.k());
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
            s_all.push(s);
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
        self.check_settling(&s_all, &mut c);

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
            && c.max_norm_deviation < CERT_NORM_TOLERANCE
            && c.settling_required_s.is_none_or(|req| {
                c.settling_bound_s.is_some_and(|b| b <= req) && c.settling_rollout_s.is_some_and(|t| t <= req)
            });
        c
    }

    /// The decay rate, the settling bound it certifies and the settling rollouts (fields of
    /// [`OrientationCertificate`]), from the `S_k` of the coupled LMI.
    fn check_settling(&self, s_all: &[DMatrix<f64>], c: &mut OrientationCertificate) {
        let st = self.settling.unwrap_or_default();
        c.settling_required_s = self.settling.map(|s| s.within_s);
        // P, the matrix of V = xᵀPx; the rate is the smallest generalised eigenvalue of
        // (−S_k, P), halved: λ_min(L⁻¹(−S_k)L⁻ᵀ) / 2 with P = LLᵀ.
        let mut p_mat = DMatrix::zeros(6, 6);
        p_mat.slice_mut((0, 0), (3, 3)).copy_from(&self.m_o);
        for i in 0..3 {
            p_mat[(i, 3 + i)] = -self.sigma;
            p_mat[(3 + i, i)] = -self.sigma;
            p_mat[(3 + i, 3 + i)] = self.p;
        }
        let from = st.from_deg.to_radians();
        c.decay_rate = match p_mat.cholesky() {
            Some(ch) => {
                let l_inv = ch.l().try_inverse().unwrap_or_else(|| DMatrix::from_element(6, 6, f64::NAN));
                let rates: Vec<f64> =
                    s_all.iter().map(|s| 0.5 * min_eig(&(-(&l_inv * s * l_inv.transpose())))).collect();
                // the settling region {V ≤ V0}, V0 = p‖e0‖² at rest: x = G u, ‖u‖ ≤ 1
                let v0 = self.p * (0.5 * from).powi(2);
                let g = l_inv.transpose() * v0.sqrt();
                self.region_rate(&rates, &g)
            }
            None => f64::NEG_INFINITY,
        };
        // V ≥ (p − σ² λ_max(M_o⁻¹)) ‖e‖² for every ω, and V = p‖e‖² at rest.
        let floor = self.p - self.sigma * self.sigma / min_eig(&self.m_o);
        c.settling_bound_s = (c.decay_rate > 0.0 && floor > 0.0)
            .then(|| ((st.from_deg / st.to_deg).ln() + 0.5 * (self.p / floor).ln()) / c.decay_rate);
        let horizon = 3.0 * st.within_s;
        let to = st.to_deg.to_radians();
        let mut worst: f64 = 0.0;
        for q0 in axis_starts(&self.q_g, from) {
            worst = worst.max(self.time_within(&q0, &Vector3::zeros(), &self.q_g, to, horizon));
        }
        c.settling_rollout_s = worst.is_finite().then_some(worst);
    }

    /// One line saying which certificate checks failed (or that all passed).
    pub fn certificate_summary(&self) -> String {
        self.certificate.summary()
    }
}

impl OrientationModel {
    /// A decay rate certified on the region `{x = G u : ‖u‖ ≤ 1}` (`x = [ω; e]`), from the
    /// components' own rates `r_k` (`S_k + 2 r_k P ⪯ 0`): for a threshold `ρ` among them, the
    /// fast components `F = {k : r_k ≥ ρ}` have gating weight `H_F ≥ η` on the region, so
    /// `V̇ ≤ −2 Σ h_k r_k V ≤ −2 ρ η V`; the best `ρ η` (at least `min_k r_k`, where `η = 1`).
    ///
    /// `η = 1 / (1 + Σ_{j∉F} w̄_j / w_F)`, with the Gaussian weights `w = π N(x; μ, Σ)` bounded
    /// by the triangle inequality in each component's whitened coordinates: with `Σ = CCᵀ`,
    /// `B = C⁻¹G`, `c = C⁻¹μ`, the Mahalanobis distance on the region lies in
    /// `[‖c‖ − ‖B‖, ‖c‖ + ‖B‖]`; `w̄_j` uses the lower end, `w_F` (the largest lower bound of a
    /// fast component's weight) the upper. (The gating lives in scaled coordinates; weight
    /// ratios do not depend on the coordinates.)
    fn region_rate(&self, rates: &[f64], g: &DMatrix<f64>) -> f64 {
        let global = rates.iter().copied().fold(f64::INFINITY, f64::min);
        // per component: (ln π − ½ ln|Σ|, ‖c‖, ‖B‖)
        let mut comps = Vec::with_capacity(rates.len());
        for kk in 0..rates.len() {
            let mu = self.gmm.means[kk].rows(0, 6).into_owned();
            let cov = self.gmm.covs[kk].slice((0, 0), (6, 6)).into_owned();
            let Some(ch) = cov.cholesky() else { return global };
            let Some(c_inv) = ch.l().try_inverse() else { return global };
            let logdet = 2.0 * ch.l().diagonal().iter().map(|d| d.ln()).sum::<f64>();
            let b_norm = (&c_inv * g).singular_values().max();
            comps.push((self.gmm.priors[kk].ln() - 0.5 * logdet, (&c_inv * mu).norm(), b_norm));
        }
        let mut best = global;
        for &rho in rates {
            let fast: Vec<usize> = (0..rates.len()).filter(|&k| rates[k] >= rho).collect();
            let ln_wf = fast
                .iter()
                .map(|&k| comps[k].0 - 0.5 * (comps[k].1 + comps[k].2).powi(2))
                .fold(f64::NEG_INFINITY, f64::max);
            let ratio: f64 = (0..rates.len())
                .filter(|k| !fast.contains(k))
                .map(|j| (comps[j].0 - 0.5 * (comps[j].1 - comps[j].2).max(0.0).powi(2) - ln_wf).exp())
                .sum();
            best = best.max(rho / (1.0 + ratio));
        }
        best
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
