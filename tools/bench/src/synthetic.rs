//! The synthetic orientation data set of the paper's Sect. 5.2: minimum-jerk motions between
//! random start and goal quaternions.
//!
//! For trajectory `i` (RNG: ChaCha8 seeded with `seed`, drawing trajectories in order):
//! 1. start and goal: each of the four elements uniform in `[−1, 1]`, normalised (a draw with
//!    norm below 0.1 is redrawn, it has no reliable direction); if `q_0 · q_g < 0` the goal is
//!    replaced by `−q_g` (same rotation, on the start's hemisphere);
//! 2. `q(t) = normalise(q_0 + (q_g − q_0) s(t/T))`, `s(τ) = 10τ³ − 15τ⁴ + 6τ⁵` (the
//!    minimum-jerk polynomial, element-wise), at `samples` uniformly spaced times over `[0, T]`;
//! 3. `ω` from the quaternions and `ω̇` by forward differences with a third-order median
//!    filter ([`OrientationDemo::from_quaternions`]).
//!
//! Because the interpolation is a chord of S³ followed by normalisation, every trajectory runs
//! along one great circle: the rotation axis is fixed, only the speed profile changes.
//!
//! ```
//! use cdsp_bench::synthetic::{generate, SyntheticConfig};
//! let cfg = SyntheticConfig { n: 3, ..SyntheticConfig::default() };
//! let set = generate(&cfg).unwrap();
//! assert_eq!(set.len(), 3);
//! assert_eq!(set[0].len(), cfg.samples);
//! assert_eq!(set, generate(&cfg).unwrap()); // seeded
//! ```

use crate::error::{BenchError, Result};
use learner::orientation_demo::OrientationDemo;
use learner::quat::Quat;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Settings of the synthetic data set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SyntheticConfig {
    /// Number of trajectories (the paper: 200).
    pub n: usize,
    /// Duration `T` of each trajectory, s (not given in the paper).
    pub duration_s: f64,
    /// Samples per trajectory, including both ends (not given in the paper).
    pub samples: usize,
    /// RNG seed.
    pub seed: u64,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        SyntheticConfig { n: 200, duration_s: 1.0, samples: 1001, seed: 5 }
    }
}

/// The minimum-jerk polynomial `10τ³ − 15τ⁴ + 6τ⁵` on `τ ∈ [0, 1]`.
pub fn min_jerk(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    t * t * t * (10.0 + t * (-15.0 + 6.0 * t))
}

fn random_unit(rng: &mut ChaCha8Rng) -> Quat {
    loop {
        let q = Quat::new(
            rng.gen_range(-1.0..=1.0),
            rng.gen_range(-1.0..=1.0),
            rng.gen_range(-1.0..=1.0),
            rng.gen_range(-1.0..=1.0),
        );
        if q.norm() >= 0.1 {
            return q.normalized().expect("norm >= 0.1");
        }
    }
}

/// One minimum-jerk trajectory from `q0` to `qg` (goal taken on `q0`'s hemisphere).
pub fn min_jerk_trajectory(q0: &Quat, qg: &Quat, duration_s: f64, samples: usize) -> Result<OrientationDemo> {
    if samples < 3 {
        return Err(BenchError::Setting {
            setting: "synthetic samples",
            value: samples.to_string(),
            expected: "at least 3 samples per trajectory",
        });
    }
    if !(duration_s > 0.0) {
        return Err(BenchError::Setting {
            setting: "synthetic duration_s",
            value: duration_s.to_string(),
            expected: "a duration > 0 s",
        });
    }
    let qg = if q0.dot(qg) < 0.0 { -*qg } else { *qg };
    let times: Vec<f64> = (0..samples).map(|i| duration_s * i as f64 / (samples - 1) as f64).collect();
    let qs: Vec<Quat> = (0..samples)
        .map(|i| {
            let s = min_jerk(i as f64 / (samples - 1) as f64);
            let a = q0.to_array();
            let b = qg.to_array();
            let mut c = [0.0; 4];
            for j in 0..4 {
                c[j] = a[j] + (b[j] - a[j]) * s;
            }
            // on one hemisphere the chord never passes through 0
            Quat::from_array(c).normalized().expect("chord between same-hemisphere unit quaternions")
        })
        .collect();
    let (demo, _) = OrientationDemo::from_quaternions("synthetic", &times, &qs)?;
    Ok(demo)
}

/// The whole data set, seeded and reproducible.
pub fn generate(cfg: &SyntheticConfig) -> Result<Vec<OrientationDemo>> {
    if cfg.n == 0 {
        return Err(BenchError::Setting {
            setting: "synthetic n",
            value: "0".into(),
            expected: "at least 1 trajectory",
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut out = Vec::with_capacity(cfg.n);
    while out.len() < cfg.n {
        let q0 = random_unit(&mut rng);
        let qg = random_unit(&mut rng);
        // start and goal (nearly) the same rotation: nothing to learn; draw again
        if q0.dot(&qg).abs() > 1.0 - 1e-6 {
            continue;
        }
        out.push(min_jerk_trajectory(&q0, &qg, cfg.duration_s, cfg.samples)?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use learner::quat;

    #[test]
    fn trajectories_are_unit_and_end_at_goal_at_rest() {
        let set = generate(&SyntheticConfig { n: 20, ..Default::default() }).unwrap();
        for d in &set {
            assert!(d.q.iter().all(|q| (q.norm() - 1.0).abs() < 1e-15));
            assert!(d.q[0].dot(&d.goal()) >= 0.0);
            assert!(d.omega[0].norm() < 1e-2);
            assert!(d.omega.last().unwrap().norm() == 0.0);
            // one rotation axis: ω ∥ e all along
            for (q, w) in d.q.iter().zip(&d.omega).take(d.len() - 1) {
                let e = quat::error(&d.goal(), q);
                if w.norm() > 1e-6 && e.norm() > 1e-6 {
                    assert!(e.normalize().dot(&w.normalize()) > 1.0 - 1e-9);
                }
            }
        }
    }

    #[test]
    fn min_jerk_endpoints() {
        assert_eq!(min_jerk(0.0), 0.0);
        assert_eq!(min_jerk(1.0), 1.0);
        assert!((min_jerk(0.5) - 0.5).abs() < 1e-15);
    }
}
