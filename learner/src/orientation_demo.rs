//! Orientation demonstrations: validated quaternion trajectories with the angular velocities
//! and accelerations the orientation learner fits (paper Sect. 4, Algorithm 1 step 2), and
//! their CSV form `t,qw,qx,qy,qz,wx,wy,wz`.
//!
//! [`OrientationDemo::from_quaternions`] is the one entry point for raw data. It refuses what
//! cannot be learned (NaN / infinite samples, quaternions far from unit norm, non-increasing
//! times, constant trajectories, a goal equal to the start) with an error naming the demo and
//! sample, and repairs what can be repaired with a warning returned beside the demo: slightly
//! non-unit quaternions are normalised, sign flips (`q` → `−q`, the same rotation) are
//! removed by hemisphere alignment. Angular velocities and accelerations come from
//! [`crate::derivatives::differentiate`]: `ω` by the forward difference on S³ (world frame),
//! `ω̇` by first-order forward differences followed by a third-order median filter, as in the
//! paper's Sect. 5.2.
//!
//! ```
//! use learner::orientation_demo::OrientationDemo;
//! use learner::quat::{self, Quat};
//! use nalgebra::Vector3;
//! let times: Vec<f64> = (0..50).map(|i| i as f64 * 0.02).collect();
//! let qs: Vec<Quat> = times.iter().map(|t| quat::exp(&Vector3::new(0.0, 0.0, 0.5 * t))).collect();
//! let (demo, warnings) = OrientationDemo::from_quaternions("spin", &times, &qs).unwrap();
//! assert!(warnings.is_empty());
//! assert!((demo.omega[10].z - 1.0).abs() < 1e-12);
//! ```

use crate::derivatives::{differentiate, rate_3};
use crate::error::{DemoProblem, FileProblem, LearnerError, Result};
use crate::quat::{self, Quat};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;

/// Quaternions whose norm is off by more than this are refused (not a unit quaternion at all).
pub const NORM_REFUSE: f64 = 0.1;
/// Quaternions whose norm is off by more than this (and at most [`NORM_REFUSE`]) are
/// normalised with a warning.
pub const NORM_WARN: f64 = 1e-9;
/// A trajectory that never turns by more than this (rad) from its start is constant.
pub const MIN_MOTION_RAD: f64 = 1e-6;
/// A goal closer than this (rad) to the start makes a point-to-point demo meaningless.
pub const MIN_START_GOAL_RAD: f64 = 1e-3;

/// One orientation demonstration `{t, q(t), ω(t), ω̇(t)}` with unit quaternions, no sign
/// flips, and the goal `q_g` = the last sample.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrientationDemo {
    /// Sample times, s, strictly increasing.
    pub times: Vec<f64>,
    /// Orientations (unit, scalar first).
    pub q: Vec<Quat>,
    /// World-frame angular velocities, rad/s.
    pub omega: Vec<Vector3<f64>>,
    /// Angular accelerations, rad/s².
    pub omega_dot: Vec<Vector3<f64>>,
}

impl OrientationDemo {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.q.len()
    }
    /// True when there are no samples (never for a validated demo).
    pub fn is_empty(&self) -> bool {
        self.q.is_empty()
    }
    /// The goal orientation (the last sample).
    pub fn goal(&self) -> Quat {
        *self.q.last().expect("validated demo is non-empty")
    }
    /// Duration, s.
    pub fn duration(&self) -> f64 {
        self.times.last().unwrap() - self.times[0]
    }

    /// Validate and complete a raw quaternion trajectory: see the module docs for what is
    /// refused and what is repaired. Returns the demo and human-readable warnings.
    pub fn from_quaternions(name: &str, times: &[f64], qs: &[Quat]) -> Result<(Self, Vec<String>)> {
        let (times, q, warnings) = clean(name, times, qs)?;
        let d = differentiate::<[f64; 3]>(name, &times, &[], &q)?;
        Ok((OrientationDemo { times, q, omega: d.omega, omega_dot: d.omega_dot }, warnings))
    }

    /// As [`from_quaternions`](Self::from_quaternions), but with measured angular velocities
    /// (e.g. from a CSV file); `ω̇` is still derived by forward differences + median filter.
    pub fn from_measured(
        name: &str,
        times: &[f64],
        qs: &[Quat],
        omega: &[Vector3<f64>],
    ) -> Result<(Self, Vec<String>)> {
        if omega.len() != qs.len() {
            let problem = DemoProblem::Lengths {
                counted: "angular velocities",
                got: omega.len(),
                per: "quaternions",
                expected: qs.len(),
            };
            return Err(LearnerError::demo(name, None, problem));
        }
        if let Some(i) = omega.iter().position(|w| !w.iter().all(|v| v.is_finite())) {
            let problem = DemoProblem::NonFinite {
                quantity: "angular velocity".into(),
                value: format!("{:?}", omega[i]),
            };
            return Err(LearnerError::demo(name, Some(i), problem));
        }
        let (times, q, warnings) = clean(name, times, qs)?;
        let omega = omega.to_vec();
        let omega_dot = rate_3(&times, &omega);
        Ok((OrientationDemo { times, q, omega, omega_dot }, warnings))
    }

    /// Write as CSV `t,qw,qx,qy,qz,wx,wy,wz`.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        write_csv(path, &self.times, &self.q, &self.omega)
    }

    /// Read a CSV `t,qw,qx,qy,qz[,wx,wy,wz]` (angular velocity columns optional) and validate.
    pub fn read_csv(path: &Path) -> Result<(Self, Vec<String>)> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|source| LearnerError::Io { path: name.clone(), source })?;
        let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
        let bad = |problem: FileProblem| LearnerError::file(name.clone(), problem);
        let (_, header) = lines.next().ok_or_else(|| bad(FileProblem::Empty))?;
        let cols: Vec<&str> = header.split(',').map(|s| s.trim()).collect();
        let with_omega = match cols.as_slice() {
            ["t", "qw", "qx", "qy", "qz"] => false,
            ["t", "qw", "qx", "qy", "qz", "wx", "wy", "wz"] => true,
            _ => {
                return Err(bad(FileProblem::CsvHeader {
                    header: header.into(),
                    expected: "t,qw,qx,qy,qz or t,qw,qx,qy,qz,wx,wy,wz",
                }))
            }
        };
        let (mut t, mut q, mut w) = (Vec::new(), Vec::new(), Vec::new());
        for (ln, line) in lines {
            let vals: std::result::Result<Vec<f64>, _> =
                line.split(',').map(|s| s.trim().parse::<f64>()).collect();
            let vals =
                vals.map_err(|e| bad(FileProblem::CsvLine { line: ln + 1, problem: e.to_string() }))?;
            if vals.len() != cols.len() {
                let problem = format!("{} columns, expected {}", vals.len(), cols.len());
                return Err(bad(FileProblem::CsvLine { line: ln + 1, problem }));
            }
            t.push(vals[0]);
            q.push(Quat::new(vals[1], vals[2], vals[3], vals[4]));
            if with_omega {
                w.push(Vector3::new(vals[5], vals[6], vals[7]));
            }
        }
        if with_omega {
            Self::from_measured(&name, &t, &q, &w)
        } else {
            Self::from_quaternions(&name, &t, &q)
        }
    }
}

/// A generated (reproduced) orientation trajectory, sampled at given times.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrientationTrajectory {
    /// Sample times, s.
    pub times: Vec<f64>,
    /// Orientations as integrated (never renormalised).
    pub q: Vec<Quat>,
    /// World-frame angular velocities, rad/s.
    pub omega: Vec<Vector3<f64>>,
}

impl OrientationTrajectory {
    /// Write as CSV `t,qw,qx,qy,qz,wx,wy,wz`.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        write_csv(path, &self.times, &self.q, &self.omega)
    }
    /// Largest `|‖q‖ − 1|` along the trajectory.
    pub fn max_norm_deviation(&self) -> f64 {
        self.q.iter().map(|q| (q.norm() - 1.0).abs()).fold(0.0, f64::max)
    }
}

/// Write `t,qw,qx,qy,qz,wx,wy,wz` rows (full round-trip precision).
pub fn write_csv(path: &Path, times: &[f64], q: &[Quat], omega: &[Vector3<f64>]) -> Result<()> {
    let io = |source| LearnerError::Io { path: path.display().to_string(), source };
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    writeln!(f, "t,qw,qx,qy,qz,wx,wy,wz").map_err(io)?;
    for i in 0..q.len() {
        let (qi, wi) = (q[i], omega[i]);
        writeln!(f, "{},{},{},{},{},{},{},{}", times[i], qi.w, qi.x, qi.y, qi.z, wi.x, wi.y, wi.z)
            .map_err(io)?;
    }
    f.flush().map_err(io)
}

/// Checks shared by both constructors; returns (times, unit aligned quaternions, warnings).
fn clean(name: &str, times: &[f64], qs: &[Quat]) -> Result<(Vec<f64>, Vec<Quat>, Vec<String>)> {
    let mut warnings = Vec::new();
    if times.len() != qs.len() {
        let problem = DemoProblem::Lengths {
            counted: "times",
            got: times.len(),
            per: "quaternions",
            expected: qs.len(),
        };
        return Err(LearnerError::demo(name, None, problem));
    }
    if qs.len() < 3 {
        return Err(LearnerError::demo(name, None, DemoProblem::TooFewSamples { got: qs.len(), need: 3 }));
    }
    for (i, t) in times.iter().enumerate() {
        if !t.is_finite() {
            let problem = DemoProblem::NonFinite { quantity: "time".into(), value: t.to_string() };
            return Err(LearnerError::demo(name, Some(i), problem));
        }
        if i > 0 && *t <= times[i - 1] {
            let problem = DemoProblem::TimeNotIncreasing { time: *t, previous: times[i - 1] };
            return Err(LearnerError::demo(name, Some(i), problem));
        }
    }
    let mut q = Vec::with_capacity(qs.len());
    let mut renormalised = 0usize;
    let mut worst = 0.0f64;
    for (i, qi) in qs.iter().enumerate() {
        if !qi.is_finite() {
            let problem = DemoProblem::NonFinite { quantity: "quaternion".into(), value: format!("{qi:?}") };
            return Err(LearnerError::demo(name, Some(i), problem));
        }
        let dev = (qi.norm() - 1.0).abs();
        if dev > NORM_REFUSE {
            let problem = DemoProblem::NotUnit { norm: qi.norm(), tolerance: NORM_REFUSE };
            return Err(LearnerError::demo(name, Some(i), problem));
        }
        if dev > NORM_WARN {
            renormalised += 1;
            worst = worst.max(dev);
            q.push(qi.normalized().expect("norm within 0.1 of 1"));
        } else {
            // already unit to rounding: keep the data bit for bit
            q.push(*qi);
        }
    }
    if renormalised > 0 {
        warnings.push(format!(
            "demo '{name}': {renormalised} quaternions were not unit (worst |‖q‖−1| = {worst:.2e}); normalised"
        ));
    }
    let flips = quat::align_hemisphere(&mut q);
    if !flips.is_empty() {
        let first: Vec<String> = flips.iter().take(5).map(|i| i.to_string()).collect();
        warnings.push(format!(
            "demo '{name}': {} sign flips (q → −q) removed by hemisphere alignment, at samples {}{}",
            flips.len(),
            first.join(", "),
            if flips.len() > 5 { ", …" } else { "" }
        ));
    }
    // large jumps between samples after alignment mean the sampling is too coarse to
    // differentiate
    for i in 1..q.len() {
        let a = quat::angle_between(&q[i], &q[i - 1]);
        if a > std::f64::consts::FRAC_PI_2 {
            warnings.push(format!(
                "demo '{name}' sample {i}: turns {:.1}° in one sample; angular velocity is unreliable",
                a.to_degrees()
            ));
            break;
        }
    }
    let max_motion = q.iter().map(|qi| quat::angle_between(qi, &q[0])).fold(0.0, f64::max);
    if max_motion < MIN_MOTION_RAD {
        return Err(LearnerError::demo(
            name,
            None,
            DemoProblem::ConstantOrientation { max_turn_rad: max_motion },
        ));
    }
    let goal = *q.last().unwrap();
    let sg = quat::angle_between(&q[0], &goal);
    if sg < MIN_START_GOAL_RAD {
        return Err(LearnerError::demo(name, None, DemoProblem::GoalIsStart { angle_rad: sg }));
    }
    if quat::error(&goal, &q[0]).norm() > std::f64::consts::FRAC_PI_2 {
        warnings.push(format!(
            "demo '{name}': the demo turns more than 180° from start to goal (the long way round)"
        ));
    }
    Ok((times.to_vec(), q, warnings))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(n: usize) -> (Vec<f64>, Vec<Quat>) {
        let t: Vec<f64> = (0..n).map(|i| i as f64 * 0.01).collect();
        let q = t.iter().map(|t| quat::exp(&Vector3::new(0.3 * t, -0.2 * t, 0.1))).collect();
        (t, q)
    }

    #[test]
    fn csv_round_trip() {
        let (t, q) = ramp(40);
        let (d, _) = OrientationDemo::from_quaternions("r", &t, &q).unwrap();
        let dir = std::env::temp_dir().join(format!("ori-demo-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("d.csv");
        d.write_csv(&p).unwrap();
        let (back, w) = OrientationDemo::read_csv(&p).unwrap();
        assert!(w.is_empty());
        assert_eq!(back.q, d.q);
        assert_eq!(back.omega, d.omega);
        std::fs::remove_dir_all(&dir).ok();
    }
}
