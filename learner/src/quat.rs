//! Unit quaternions for orientation dynamics (paper Sect. 2.3, Eq. 27), scalar first
//! `q = (w, x, y, z) = (cos φ/2, sin φ/2 · n)`.
//!
//! Conventions, used by every orientation module of the learner:
//! - the product `a * b` is the Hamilton product; `q_g = r * q` means "rotate frame `q` by `r`
//!   expressed in the base (world) frame";
//! - angular velocities `ω` are in the **world frame**: `q̇ = ½ (0, ω) ⊗ q`;
//! - [`Quat::log`] is the paper's half-angle logarithm (Eq. 27): `log q = arccos(w) u/‖u‖`, so
//!   `‖log q‖ = φ/2`, and [`exp`] is its inverse (`exp(v) = (cos‖v‖, sin‖v‖ v/‖v‖)`);
//! - the orientation error is [`error`]`(q_g, q) = log(q_g ⊗ q̄)`: half the world-frame rotation
//!   vector that carries `q` to `q_g`, hence `ω ∝ +e` turns `q` toward `q_g`;
//! - the exact integrator for a constant `ω` over `dt` is [`step`]: `q ← exp(ω dt / 2) ⊗ q`.
//!   It multiplies by a unit quaternion and never renormalises, so `‖q‖` stays 1 to rounding
//!   (drift of order 1e-16 per step).
//!
//! `log` is defined on all of S³ except `q = −1` (a full turn, where the axis is undefined);
//! there it returns zero as Eq. 27 says. `q` and `−q` are the same rotation but not the same
//! point of S³: [`align_hemisphere`] removes sign flips from sampled trajectories.
//!
//! ```
//! use learner::quat::{self, Quat};
//! use nalgebra::Vector3;
//! let q0 = Quat::identity();
//! let qg = quat::exp(&Vector3::new(0.0, 0.0, 0.4)); // 0.8 rad about z
//! let e = quat::error(&qg, &q0);
//! assert!((e.z - 0.4).abs() < 1e-15);
//! // turning at ω = 2e for 1 s lands exactly on the goal
//! let q1 = quat::step(&q0, &(2.0 * e), 1.0);
//! assert!(quat::error(&qg, &q1).norm() < 1e-15);
//! assert!((q1.norm() - 1.0).abs() < 1e-15);
//! ```

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// A quaternion `w + x i + y j + z k`, scalar first. Orientation code keeps it unit-norm.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quat {
    /// Scalar part `cos(φ/2)`.
    pub w: f64,
    /// Vector part, `sin(φ/2) n_x`.
    pub x: f64,
    /// Vector part, `sin(φ/2) n_y`.
    pub y: f64,
    /// Vector part, `sin(φ/2) n_z`.
    pub z: f64,
}

impl Quat {
    /// `w + x i + y j + z k`.
    pub const fn new(w: f64, x: f64, y: f64, z: f64) -> Self {
        Quat { w, x, y, z }
    }
    /// The identity rotation `(1, 0, 0, 0)`.
    pub const fn identity() -> Self {
        Quat::new(1.0, 0.0, 0.0, 0.0)
    }
    /// From `[w, x, y, z]`.
    pub fn from_array(a: [f64; 4]) -> Self {
        Quat::new(a[0], a[1], a[2], a[3])
    }
    /// As `[w, x, y, z]`.
    pub fn to_array(&self) -> [f64; 4] {
        [self.w, self.x, self.y, self.z]
    }
    /// From a scalar and a vector part.
    pub fn from_parts(w: f64, v: &Vector3<f64>) -> Self {
        Quat::new(w, v.x, v.y, v.z)
    }
    /// The vector part `u`.
    pub fn vec(&self) -> Vector3<f64> {
        Vector3::new(self.x, self.y, self.z)
    }
    /// Euclidean norm in R⁴.
    pub fn norm(&self) -> f64 {
        self.dot(self).sqrt()
    }
    /// Inner product in R⁴ (`cos` of the half angle between two unit quaternions, up to sign).
    pub fn dot(&self, o: &Quat) -> f64 {
        self.w * o.w + self.x * o.x + self.y * o.y + self.z * o.z
    }
    /// The conjugate `q̄ = (w, −u)` (the inverse of a unit quaternion).
    pub fn conj(&self) -> Self {
        Quat::new(self.w, -self.x, -self.y, -self.z)
    }
    /// `q / ‖q‖`, or `None` if the norm is zero or not finite.
    pub fn normalized(&self) -> Option<Self> {
        let n = self.norm();
        if n.is_finite() && n > 0.0 {
            Some(self.scale(1.0 / n))
        } else {
            None
        }
    }
    /// `s q`.
    pub fn scale(&self, s: f64) -> Self {
        Quat::new(s * self.w, s * self.x, s * self.y, s * self.z)
    }
    /// Every component finite.
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }
    /// The paper's logarithm (Eq. 27) of a unit quaternion: `arccos(w) u/‖u‖ ∈ R³`, norm in
    /// `[0, π]`. Computed as `atan2(‖u‖, w) u/‖u‖`, which equals `arccos(w)` on S³ but keeps full
    /// precision near the identity (where `arccos` loses half the digits).
    pub fn log(&self) -> Vector3<f64> {
        let u = self.vec();
        let s = u.norm();
        if s == 0.0 {
            // Eq. 27's "otherwise" branch; also q = -1, where the axis is undefined.
            return Vector3::zeros();
        }
        let angle = s.atan2(self.w);
        u * (angle / s)
    }
    /// Rotate a vector: `q (0, v) q̄`.
    pub fn rotate(&self, v: &Vector3<f64>) -> Vector3<f64> {
        (*self * Quat::from_parts(0.0, v) * self.conj()).vec()
    }
    /// Convert to nalgebra's unit quaternion (same rotation).
    pub fn to_nalgebra(&self) -> nalgebra::UnitQuaternion<f64> {
        nalgebra::UnitQuaternion::new_normalize(nalgebra::Quaternion::new(self.w, self.x, self.y, self.z))
    }
    /// Convert from nalgebra's unit quaternion.
    pub fn from_nalgebra(q: &nalgebra::UnitQuaternion<f64>) -> Self {
        Quat::new(q.w, q.i, q.j, q.k)
    }
}

impl std::ops::Mul for Quat {
    type Output = Quat;
    /// The Hamilton product `a ⊗ b` (Eq. 6, without the paper's typographical slips).
    fn mul(self, b: Quat) -> Quat {
        let a = self;
        Quat::new(
            a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z,
            a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
            a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
            a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w,
        )
    }
}

impl std::ops::Neg for Quat {
    type Output = Quat;
    fn neg(self) -> Quat {
        self.scale(-1.0)
    }
}

/// The quaternion exponential of a pure vector `v` (inverse of [`Quat::log`]):
/// `(cos‖v‖, sin‖v‖ v/‖v‖)`, always of unit norm.
pub fn exp(v: &Vector3<f64>) -> Quat {
    let a = v.norm();
    // sin(a)/a by its series below 1e-4 (error < a^4/120 < 1e-18): avoids 0/0.
    let sinc = if a < 1e-4 { 1.0 - a * a / 6.0 } else { a.sin() / a };
    Quat::from_parts(a.cos(), &(v * sinc))
}

/// The orientation error `e = log(q_g ⊗ q̄)` (Eq. 26's second half of `z`): zero iff `q = q_g`,
/// `‖e‖` is half the rotation angle from `q` to `q_g` when `q · q_g ≥ 0`.
pub fn error(q_g: &Quat, q: &Quat) -> Vector3<f64> {
    (*q_g * q.conj()).log()
}

/// One exact step of `q̇ = ½ (0, ω) ⊗ q` with `ω` (world frame, rad/s) held constant over `dt`:
/// `exp(ω dt / 2) ⊗ q`. No renormalisation.
pub fn step(q: &Quat, omega: &Vector3<f64>, dt: f64) -> Quat {
    exp(&(omega * (0.5 * dt))) * *q
}

/// Angle (rad, in `[0, π]`) of the rotation between two orientations, sign-blind.
pub fn angle_between(a: &Quat, b: &Quat) -> f64 {
    let e = error(a, b);
    let half = e.norm();
    // q and -q are the same rotation: the shorter way round.
    2.0 * half.min(std::f64::consts::PI - half)
}

/// Flip signs along a sampled trajectory so consecutive samples are on the same hemisphere
/// (`q_t · q_{t−1} ≥ 0`); the first sample keeps its sign. Returns the indices that were flipped.
pub fn align_hemisphere(qs: &mut [Quat]) -> Vec<usize> {
    let mut flipped = Vec::new();
    for t in 1..qs.len() {
        if qs[t].dot(&qs[t - 1]) < 0.0 {
            qs[t] = -qs[t];
            flipped.push(t);
        }
    }
    flipped
}

/// World-frame angular velocity of a sampled trajectory by the forward difference on S³:
/// `ω_t = 2 log(q_{t+1} ⊗ q̄_t) / (t_{t+1} − t_t)`, i.e. the constant `ω` whose exact step
/// ([`step`]) carries `q_t` to `q_{t+1}`. The last sample gets `ω = 0`: point-to-point motions
/// end at rest. `times` and `qs` must have the same length, strictly increasing times, and
/// consecutive samples on one hemisphere (see [`align_hemisphere`]); callers validate that.
pub fn angular_velocity(times: &[f64], qs: &[Quat]) -> Vec<Vector3<f64>> {
    let n = qs.len().min(times.len());
    let mut out = Vec::with_capacity(n);
    for t in 0..n {
        if t + 1 < n {
            let dt = times[t + 1] - times[t];
            out.push((qs[t + 1] * qs[t].conj()).log() * (2.0 / dt));
        } else {
            out.push(Vector3::zeros());
        }
    }
    out
}

/// The derivative of the error `e = log(q_g ⊗ q̄)` when `q̇ = ½ (0, ω) ⊗ q`:
/// `ė = −½ (P_e ω + α (I − P_e) ω + e × ω)`, with `P_e` the projection on `e` and
/// `α = (θ/2) cot(θ/2) ≤ 1`, `θ = 2‖e‖`. Two consequences carry the orientation certificate
/// (see `orientation`): `eᵀė = −½ eᵀω` exactly and `−ωᵀė ≤ ½ ‖ω‖²`.
pub fn error_rate(e: &Vector3<f64>, omega: &Vector3<f64>) -> Vector3<f64> {
    let h = e.norm();
    if h < 1e-12 {
        return -0.5 * omega;
    }
    let n = e / h;
    let par = n * n.dot(omega);
    let perp = omega - par;
    // θ/2 = h; α = h cot h, series near 0 avoids cancellation.
    let alpha = if h < 1e-4 { 1.0 - h * h / 3.0 } else { h / h.tan() };
    -0.5 * (par + perp * alpha + e.cross(omega))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn product_matches_nalgebra() {
        let a = Quat::new(0.3, -0.2, 0.9, 0.1).normalized().unwrap();
        let b = Quat::new(-0.5, 0.4, 0.2, -0.7).normalized().unwrap();
        let ours = a * b;
        let na = a.to_nalgebra() * b.to_nalgebra();
        let theirs = Quat::from_nalgebra(&na);
        // nalgebra may return either sign (it normalises); compare up to sign
        let d = ours.dot(&theirs).abs();
        assert!((d - 1.0).abs() < 1e-14, "{ours:?} vs {theirs:?}");
    }

    #[test]
    fn log_of_identity_and_minus_identity() {
        assert_eq!(Quat::identity().log(), Vector3::zeros());
        assert_eq!((-Quat::identity()).log(), Vector3::zeros());
        let q = exp(&Vector3::new(0.0, 3.0, 0.0));
        assert!((q.log() - Vector3::new(0.0, 3.0, 0.0)).norm() < 1e-14);
    }

    #[test]
    fn world_frame_convention() {
        // spinning about world z at 1 rad/s for pi/2 s from a frame tilted about x:
        // the result must be Rz(pi/2) * Rx(0.3) (left multiplication = world frame).
        let q0 = exp(&Vector3::new(0.15, 0.0, 0.0));
        let mut q = q0;
        for _ in 0..1000 {
            q = step(&q, &Vector3::new(0.0, 0.0, 1.0), std::f64::consts::FRAC_PI_2 / 1000.0);
        }
        let expect = exp(&Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_4)) * q0;
        assert!((q.dot(&expect) - 1.0).abs() < 1e-13);
    }

    #[test]
    fn angle_between_is_sign_blind() {
        let a = exp(&Vector3::new(0.1, 0.2, -0.3));
        let b = exp(&Vector3::new(-0.4, 0.0, 0.5));
        assert!((angle_between(&a, &b) - angle_between(&a, &(-b))).abs() < 1e-12);
        assert!(angle_between(&a, &a) < 1e-12);
    }
}
