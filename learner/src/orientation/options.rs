//! Settings of the orientation learner ([`OrientationOptions`]) and of the rollout part of
//! its certificate ([`CertificateOptions`]), with their validation.
//!
//! ```
//! use learner::orientation::OrientationOptions;
//! let o = OrientationOptions { k: 5, refine_iterations: 0, ..OrientationOptions::default() };
//! assert!(o.kappa < 0.75 && o.certificate.starts == 48);
//! ```

use crate::error::{LearnerError, Result};
use serde::{Deserialize, Serialize};

/// Settings of [`train`](super::train).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrientationOptions {
    /// Number of Gaussians `K_o` (the paper's Sect. 5.2 uses 9).
    pub k: usize,
    /// EM restarts (k-means++ starts).
    pub em_restarts: usize,
    /// EM iteration limit.
    pub em_max_iter: usize,
    /// EM sees every `em_stride`-th sample (the fit and refinement see all of them).
    pub em_stride: usize,
    /// EM covariance regularisation (relative to each dimension's variance).
    pub em_reg: f64,
    /// Seed of every random choice (EM, certificate starts).
    pub seed: u64,
    /// Margin `ε` of `S_k ⪯ −εI`, in scaled units.
    pub epsilon: f64,
    /// `κ < 3/4` of the positivity condition (sets the certified basin, see module docs).
    pub kappa: f64,
    /// Alternations between the `A`-step and the metric step.
    pub alternations: usize,
    /// Ridge toward a nominal isotropic model, relative to the data term (directions of `z`
    /// the demos never visit are otherwise undetermined).
    pub prox: f64,
    /// Gauss–Newton iterations refining the `A_k` on the reproduction error of the demos
    /// (0 = the paper's Eq. 44 fit only). Every iterate satisfies the same LMIs.
    pub refine_iterations: usize,
    /// Enforce the contraction LMIs (always, except in ablation studies: without them the
    /// fit is plain least squares and the certificate usually fails).
    pub lmi: bool,
    /// The settling requirement (a floor on the certified decay rate, see [`Settling`]); none
    /// (the default, the paper's Theorem 4): convergence is certified, not its speed. The lab's
    /// trainer always asks for one. On the synthetic benchmark of Sect. 5.2 (1 s demos)
    /// `Some(Settling::default())` raised the mean log error from 0.0011 to 0.031 rad (20 demos).
    pub settling: Option<Settling>,
    /// Certificate rollouts.
    pub certificate: CertificateOptions,
}

/// A certified settling time: from `from_deg` off the goal at rest, the rotation angle to the
/// goal is below `to_deg` after at most `within_s` seconds and stays below it.
///
/// Training imposes the decay-rate floor `S_k + 2 r P ⪯ −εI` on every component (module docs of
/// [`crate::orientation`]), so that `V̇ ≤ −2 r V` everywhere, with
/// `r = (ln(from/to) + ½ ln(1/(1−κ))) / within_s`: `V` at rest is `p‖e‖²` and, by the
/// κ-condition, `V ≥ (1−κ) p ‖e‖²`, so the angle is at most `from · e^{−rt} / √(1−κ)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Settling {
    /// Initial rotation angle to the goal, degrees (at rest).
    pub from_deg: f64,
    /// Rotation angle to reach and stay within, degrees.
    pub to_deg: f64,
    /// The time allowed, s.
    pub within_s: f64,
}

impl Default for Settling {
    /// 5° to 1° within 4 s (the lab's success tolerance is 2°, its convergence report 1°; a
    /// pouring demonstration lasts about 6 s).
    fn default() -> Self {
        Settling { from_deg: 5.0, to_deg: 1.0, within_s: 4.0 }
    }
}

impl Settling {
    /// The decay rate `r` (1/s) of `V̇ ≤ −2 r V` that guarantees this settling for any model
    /// meeting the κ-condition with `kappa`.
    pub fn required_rate(&self, kappa: f64) -> f64 {
        ((self.from_deg / self.to_deg).ln() + 0.5 * (1.0 / (1.0 - kappa)).ln()) / self.within_s
    }
}

impl Default for OrientationOptions {
    fn default() -> Self {
        OrientationOptions {
            k: 9,
            em_restarts: 1,
            em_max_iter: 60,
            em_stride: 2,
            em_reg: 1e-4,
            seed: 7,
            epsilon: 1e-3,
            kappa: 0.7,
            alternations: 2,
            prox: 1e-6,
            lmi: true,
            refine_iterations: 3,
            settling: None,
            certificate: CertificateOptions::default(),
        }
    }
}

/// Settings of the rollout part of the certificate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CertificateOptions {
    /// Random starts (a quarter of them with errors between 170° and 179.9°).
    pub starts: usize,
    /// Largest initial error, degrees (< 180: at exactly 180° the goal's sign is ambiguous).
    pub max_angle_deg: f64,
    /// Initial angular velocities uniform in a ball of this radius × the demos' peak speed.
    pub omega_scale: f64,
    /// Horizon, in units of the mean demo duration.
    pub horizon: f64,
    /// Converged when the rotation angle to the goal is below this (rad) and
    /// `‖ω‖ τ` below it too.
    pub tol_rad: f64,
}

impl Default for CertificateOptions {
    fn default() -> Self {
        CertificateOptions {
            starts: 48,
            max_angle_deg: 179.9,
            omega_scale: 1.0,
            horizon: 60.0,
            tol_rad: 1e-3,
        }
    }
}

/// The decay rate the LMIs impose in time scaled by `tau` (`r τ`; 0 without a settling
/// requirement).
pub(super) fn scaled_rate(o: &OrientationOptions, tau: f64) -> f64 {
    o.settling.map_or(0.0, |s| s.required_rate(o.kappa) * tau)
}

/// Refuse settings the learner or its certificate cannot work with.
pub(super) fn check_options(o: &OrientationOptions) -> Result<()> {
    let bad = |setting, value: &dyn std::fmt::Display, expected: &str| {
        Err(LearnerError::setting(setting, value, expected))
    };
    if o.k == 0 {
        return bad("orientation k", &o.k, "at least 1");
    }
    if !(o.kappa > 0.0 && o.kappa < 0.75) {
        return bad("orientation kappa", &o.kappa, "in (0, 0.75) for 180° starts to be certified");
    }
    if !(o.epsilon > 0.0 && o.epsilon.is_finite()) {
        return bad("orientation epsilon", &o.epsilon, "a finite margin > 0");
    }
    if !(o.prox >= 0.0) {
        return bad("orientation prox", &o.prox, "a ridge weight >= 0");
    }
    if let Some(st) = &o.settling {
        let expected = "0 < to_deg < from_deg < 180 and within_s > 0 (all finite)";
        if !(st.to_deg > 0.0 && st.from_deg > st.to_deg && st.from_deg < 180.0) {
            return bad(
                "orientation settling from_deg/to_deg",
                &format!("{}/{}", st.from_deg, st.to_deg),
                expected,
            );
        }
        if !(st.within_s > 0.0 && st.within_s.is_finite()) {
            return bad("orientation settling within_s", &st.within_s, expected);
        }
    }
    if o.certificate.starts == 0 {
        return bad("orientation certificate starts", &o.certificate.starts, "at least 1");
    }
    if !(o.certificate.max_angle_deg > 0.0 && o.certificate.max_angle_deg < 180.0) {
        return bad(
            "orientation certificate max_angle_deg",
            &o.certificate.max_angle_deg,
            "in (0, 180) (at 180° the goal's sign is ambiguous)",
        );
    }
    Ok(())
}
