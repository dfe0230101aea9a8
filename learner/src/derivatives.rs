//! The one differentiation of demonstrations (Algorithm 1 step 2, Remark 2 of the paper):
//! times, positions and orientations in, velocities, accelerations, angular velocities and
//! angular accelerations out. The position learner ([`crate::demo::preprocess`]), the
//! orientation learner ([`crate::orientation_demo::OrientationDemo::from_quaternions`]) and the
//! lab's demo logger all call [`differentiate`], so a demonstration's derivatives are the same
//! numbers wherever they are computed.
//!
//! - velocity `ẋ` and acceleration `ẍ`: first-order forward differences
//!   `(x_{i+1} − x_i) / (t_{i+1} − t_i)` per coordinate, the last sample zero (the motion ends
//!   at rest), then a third-order median filter per coordinate ([`median3`], the end samples
//!   kept); `ẍ` is the same [`rate`] of the filtered `ẋ`;
//! - angular velocity `ω`: the forward difference on S³, [`quat::angular_velocity`] (world
//!   frame, last sample zero, not filtered);
//! - angular acceleration `ω̇`: the [`rate`] of `ω`.
//!
//! The inputs are taken as they are: times strictly increasing, quaternions unit and on one
//! hemisphere (`quat::align_hemisphere`); cleaning them (duplicates, sign flips, norms) is the
//! callers' job, which is why a pose's positions and orientations may be differentiated in two
//! calls over different samples.
//!
//! ```
//! use learner::derivatives::differentiate;
//! use learner::quat::{self, Quat};
//! use nalgebra::Vector3;
//! let t = [0.0, 0.1, 0.2, 0.3];
//! let x = [[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [0.3, 0.0]];
//! let q: Vec<Quat> = t.iter().map(|&s| quat::exp(&Vector3::new(0.0, 0.0, 0.25 * s))).collect();
//! let d = differentiate("demo 0", &t, &x, &q).unwrap();
//! assert!((d.velocity[1][0] - 1.0).abs() < 1e-12 && d.velocity[3] == vec![0.0, 0.0]);
//! assert!((d.omega[0].z - 0.5).abs() < 1e-12 && d.omega[3] == Vector3::zeros());
//! ```

use crate::error::{DemoProblem, LearnerError, Result};
use crate::quat::{self, Quat};
use nalgebra::Vector3;

/// The derivatives of one demonstration, one entry per sample (empty where the input was).
#[derive(Clone, Debug, PartialEq)]
pub struct Derivatives {
    /// Linear velocities `ẋ`.
    pub velocity: Vec<Vec<f64>>,
    /// Linear accelerations `ẍ`.
    pub acceleration: Vec<Vec<f64>>,
    /// World-frame angular velocities `ω`, rad/s.
    pub omega: Vec<Vector3<f64>>,
    /// Angular accelerations `ω̇`, rad/s².
    pub omega_dot: Vec<Vector3<f64>>,
}

/// Differentiate the demonstration `demo` (its name is used in errors) sampled at `times`:
/// `positions` (any dimension, or empty for none) and `orientations` (unit quaternions on one
/// hemisphere, or empty for none); see the module docs for the formulas.
///
/// Refuses non-finite or non-increasing times and sequences whose lengths differ from the
/// times' or whose position dimensions differ, with [`LearnerError::Demo`].
pub fn differentiate<P: AsRef<[f64]>>(
    demo: &str,
    times: &[f64],
    positions: &[P],
    orientations: &[Quat],
) -> Result<Derivatives> {
    let err = |sample, problem| Err(LearnerError::demo(demo, sample, problem));
    for (i, t) in times.iter().enumerate() {
        if !t.is_finite() {
            return err(Some(i), DemoProblem::NonFinite { quantity: "time".into(), value: t.to_string() });
        }
        if i > 0 && *t <= times[i - 1] {
            return err(Some(i), DemoProblem::TimeNotIncreasing { time: *t, previous: times[i - 1] });
        }
    }
    let n = times.len();
    if !positions.is_empty() && positions.len() != n {
        let problem =
            DemoProblem::Lengths { counted: "positions", got: positions.len(), per: "times", expected: n };
        return err(None, problem);
    }
    if !orientations.is_empty() && orientations.len() != n {
        let problem = DemoProblem::Lengths {
            counted: "orientations",
            got: orientations.len(),
            per: "times",
            expected: n,
        };
        return err(None, problem);
    }
    let d = positions.first().map_or(0, |p| p.as_ref().len());
    if let Some(i) = positions.iter().position(|p| p.as_ref().len() != d) {
        return err(Some(i), DemoProblem::Dimension { got: positions[i].as_ref().len(), expected: d });
    }
    let velocity = rate(times, positions);
    let acceleration = rate(times, &velocity);
    let omega =
        if orientations.is_empty() { Vec::new() } else { quat::angular_velocity(times, orientations) };
    let omega_dot = rate_3(times, &omega);
    Ok(Derivatives { velocity, acceleration, omega, omega_dot })
}

/// The filtered rate of change of sampled values (rows of equal length, one per time): forward
/// differences per coordinate, zero at the last sample, then [`median3`] per coordinate. The
/// building block of [`differentiate`], for values measured rather than derived (e.g. recorded
/// angular velocities). Lengths are not checked here: `times` must have one entry per row.
pub fn rate<P: AsRef<[f64]>>(times: &[f64], rows: &[P]) -> Vec<Vec<f64>> {
    let n = rows.len();
    let d = rows.first().map_or(0, |r| r.as_ref().len());
    let mut out = vec![vec![0.0; d]; n];
    let mut col = vec![0.0; n];
    for c in 0..d {
        for i in 0..n.saturating_sub(1) {
            col[i] = (rows[i + 1].as_ref()[c] - rows[i].as_ref()[c]) / (times[i + 1] - times[i]);
        }
        for (o, v) in out.iter_mut().zip(median3(&col)) {
            o[c] = v;
        }
    }
    out
}

/// [`rate`] of 3-vectors.
pub fn rate_3(times: &[f64], v: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
    let rows: Vec<[f64; 3]> = v.iter().map(|w| [w.x, w.y, w.z]).collect();
    rate(times, &rows).into_iter().map(|r| Vector3::new(r[0], r[1], r[2])).collect()
}

/// Third-order (window 3) median filter, ends kept.
pub fn median3(v: &[f64]) -> Vec<f64> {
    let mut out = v.to_vec();
    for i in 1..v.len().saturating_sub(1) {
        let mut w = [v[i - 1], v[i], v[i + 1]];
        w.sort_by(|a, b| a.total_cmp(b));
        out[i] = w[1];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The preprocessing's velocities as `demo::preprocess` computed them before this module
    /// (columns of forward differences, median-filtered, the last sample set to zero).
    fn old_position_velocity(t: &[f64], x: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let (m, d) = (x.len(), x[0].len());
        let mut cols: Vec<Vec<f64>> = vec![vec![0.0; m]; d];
        for i in 0..m - 1 {
            let h = t[i + 1] - t[i];
            for c in 0..d {
                cols[c][i] = (x[i + 1][c] - x[i][c]) / h;
            }
        }
        let cols: Vec<Vec<f64>> = cols.iter().map(|c| median3(c)).collect();
        (0..m).map(|i| (0..d).map(|c| if i + 1 == m { 0.0 } else { cols[c][i] }).collect()).collect()
    }

    /// `orientation_demo::acceleration` before this module (Vector3 arithmetic, then a
    /// component-wise median filter).
    fn old_acceleration(times: &[f64], omega: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
        let n = omega.len();
        let raw: Vec<Vector3<f64>> = (0..n)
            .map(|t| {
                if t + 1 < n {
                    (omega[t + 1] - omega[t]) / (times[t + 1] - times[t])
                } else {
                    Vector3::zeros()
                }
            })
            .collect();
        let mut out = raw.clone();
        for t in 1..n.saturating_sub(1) {
            for c in 0..3 {
                let mut w = [raw[t - 1][c], raw[t][c], raw[t + 1][c]];
                w.sort_by(|a, b| a.total_cmp(b));
                out[t][c] = w[1];
            }
        }
        out
    }

    fn bits(v: &[Vec<f64>]) -> Vec<u64> {
        v.iter().flatten().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn same_bits_as_the_learners_computed_before() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for d in [1usize, 2, 3] {
            let n = 200;
            let mut t = vec![0.0];
            for _ in 1..n {
                let last = *t.last().unwrap();
                t.push(last + rng.gen_range(0.001..0.02));
            }
            let x: Vec<Vec<f64>> =
                (0..n).map(|_| (0..d).map(|_| rng.gen_range(-2.0..2.0)).collect()).collect();
            let q: Vec<Quat> = (0..n)
                .map(|i| {
                    quat::exp(&Vector3::new(0.3 * t[i], -0.2 * t[i].sin(), 0.1 * rng.gen_range(0.0..1.0)))
                })
                .collect();
            let got = differentiate("r", &t, &x, &q).unwrap();
            assert_eq!(bits(&got.velocity), bits(&old_position_velocity(&t, &x)));
            let w = quat::angular_velocity(&t, &q);
            assert_eq!(got.omega, w);
            let old = old_acceleration(&t, &w);
            let bits3 =
                |v: &[Vector3<f64>]| v.iter().flat_map(|w| w.iter().map(|x| x.to_bits())).collect::<Vec<_>>();
            assert_eq!(bits3(&got.omega_dot), bits3(&old));
            assert_eq!(bits(&got.acceleration), bits(&old_position_velocity(&t, &got.velocity)));
        }
    }

    #[test]
    fn bad_times_and_lengths_are_refused() {
        let x = [[0.0], [1.0], [2.0]];
        let e = differentiate("a", &[0.0, 0.1, 0.1], &x, &[]).unwrap_err();
        assert!(matches!(
            e,
            LearnerError::Demo { sample: Some(2), problem: DemoProblem::TimeNotIncreasing { .. }, .. }
        ));
        let e = differentiate("b", &[0.0, 0.1], &x, &[]).unwrap_err();
        assert!(matches!(
            e,
            LearnerError::Demo { problem: DemoProblem::Lengths { got: 3, expected: 2, .. }, .. }
        ));
        let e = differentiate("c", &[0.0, f64::NAN, 0.2], &x, &[]).unwrap_err();
        assert!(e.to_string().contains("demo 'c', sample 1: time is not finite"), "{e}");
        let mixed: Vec<Vec<f64>> = vec![vec![0.0], vec![1.0, 2.0], vec![3.0]];
        let e = differentiate("d", &[0.0, 0.1, 0.2], &mixed, &[]).unwrap_err();
        assert!(matches!(
            e,
            LearnerError::Demo {
                sample: Some(1),
                problem: DemoProblem::Dimension { got: 2, expected: 1 },
                ..
            }
        ));
        let none: [[f64; 3]; 0] = [];
        let only_q = differentiate("e", &[0.0, 0.1, 0.2], &none, &[Quat::identity(); 3]).unwrap();
        assert!(only_q.velocity.is_empty() && only_q.omega.len() == 3);
    }

    #[test]
    fn median_filter_removes_a_spike() {
        let mut x = vec![1.0; 7];
        x[3] = 100.0;
        assert_eq!(median3(&x), vec![1.0; 7]);
    }
}
