//! Pose models (Algorithm 1): a CDSP position model and a CDSP orientation model trained
//! together from pose demonstrations, saved as one versioned JSON file with both certificates
//! and a content hash, and rolled out together to give poses.
//!
//! Training follows Algorithm 1: step 2 (velocities, angular velocities and accelerations by
//! [`crate::derivatives::differentiate`], through [`crate::demo::preprocess`] and
//! [`OrientationDemo::from_quaternions`]: each cleans its own part of the samples first),
//! steps 3–5 ([`crate::position::train`]) and 6–8 ([`crate::orientation::train`]). A rollout
//! (steps 9–13) translates the position system to the requested goal, integrates it with RK4,
//! and integrates the orientation dynamics toward the requested goal orientation with the exact
//! exponential map (no renormalisation); both share the time grid.
//!
//! ```no_run
//! use learner::pose::{train, Pose, PoseDemo, PoseOptions};
//! # let demos: Vec<PoseDemo> = vec![];
//! let fit = train(&demos, &PoseOptions::default()).unwrap();
//! let start = Pose { position: [0.6, 0.2, 0.3], orientation: learner::quat::Quat::identity() };
//! let goal = fit.model.goal();
//! let path = fit.model.rollout(&start, &goal, 0.01, 5.0);
//! assert!((path.last().unwrap().orientation.norm() - 1.0).abs() < 1e-12);
//! ```

use crate::demo::{preprocess, RawDemo};
use crate::error::{DemoProblem, FileProblem, LearnerError, Result};
use crate::model_file::{self, Envelope};
use crate::orientation::{self, OrientationModel, OrientationOptions};
use crate::orientation_demo::OrientationDemo;
use crate::position::{self, Certificate, PositionModel, VelocityField};
use crate::quat::{self, Quat};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Format tag of a pose model file.
pub const FORMAT: &str = "cdsp-pose";
/// Newest version of the pose model file. Version 2 is written only when the position model's
/// warp has per-axis bump widths (position file version 3), so an older reader refuses such a
/// model instead of misreading it; every other model is written as version 1.
pub const VERSION: u32 = 2;

/// A pose: position (m) and orientation (unit quaternion, scalar first).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position, m.
    pub position: [f64; 3],
    /// Orientation.
    pub orientation: Quat,
}

/// One recorded pose demonstration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseDemo {
    /// Name used in messages.
    pub name: String,
    /// Sample times, s.
    pub times: Vec<f64>,
    /// Poses, one per sample.
    pub poses: Vec<Pose>,
}

/// Settings of [`train`].
#[derive(Clone, Debug, Default)]
pub struct PoseOptions {
    /// Position learner settings.
    pub position: position::TrainOptions,
    /// Orientation learner settings.
    pub orientation: OrientationOptions,
}

/// A trained, certified pose model.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PoseModel {
    /// Position dynamics.
    pub position: PositionModel,
    /// Position certificate.
    pub position_certificate: Certificate,
    /// Orientation dynamics (carries its own certificate).
    pub orientation: OrientationModel,
}

/// One sample of a pose rollout.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseSample {
    /// Time, s.
    pub t: f64,
    /// Position, m.
    pub position: [f64; 3],
    /// Linear velocity, m/s.
    pub velocity: [f64; 3],
    /// Orientation (never renormalised).
    pub orientation: Quat,
    /// World-frame angular velocity, rad/s.
    pub omega: [f64; 3],
}

/// Result of [`train`].
#[derive(Clone, Debug)]
pub struct PoseFit {
    /// The model.
    pub model: PoseModel,
    /// Warnings from preprocessing and training, each naming the demo.
    pub warnings: Vec<String>,
}

/// Train position and orientation dynamics from pose demonstrations (Algorithm 1).
pub fn train(demos: &[PoseDemo], opts: &PoseOptions) -> Result<PoseFit> {
    if demos.is_empty() {
        return Err(LearnerError::NoDemos { learner: "pose training" });
    }
    let mut warnings = Vec::new();
    let mut raw = Vec::with_capacity(demos.len());
    let mut odemos = Vec::with_capacity(demos.len());
    for d in demos {
        if d.times.len() != d.poses.len() {
            let problem = DemoProblem::Lengths {
                counted: "times",
                got: d.times.len(),
                per: "poses",
                expected: d.poses.len(),
            };
            return Err(LearnerError::demo(&d.name, None, problem));
        }
        raw.push(RawDemo {
            name: d.name.clone(),
            t: d.times.clone(),
            x: d.poses.iter().map(|p| p.position.to_vec()).collect(),
            xd: None,
        });
        let qs: Vec<Quat> = d.poses.iter().map(|p| p.orientation).collect();
        let (od, w) = OrientationDemo::from_quaternions(&d.name, &d.times, &qs)?;
        warnings.extend(w);
        odemos.push(od);
    }
    let set = preprocess(raw)?;
    warnings.extend(set.warnings.iter().cloned());
    // The two learners are independent (Algorithm 1 steps 3–5 and 6–8): run them side by side.
    // Each is deterministic on its own, so the result does not depend on the scheduling.
    let (pos, ori) = std::thread::scope(|s| {
        let ori = s.spawn(|| orientation::train(&odemos, &opts.orientation));
        let pos = position::train(&set, &opts.position);
        (pos, ori.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
    });
    let pos = pos?;
    warnings.extend(pos.warnings.iter().cloned());
    let ori = ori?;
    Ok(PoseFit {
        model: PoseModel { position: pos.model, position_certificate: pos.certificate, orientation: ori },
        warnings,
    })
}

const FILE: Envelope = Envelope { format: FORMAT, newest: VERSION, noun: "pose model" };

#[derive(Serialize)]
struct BodyRef<'a> {
    model: &'a PoseModel,
}

#[derive(Serialize, Deserialize)]
struct Body {
    model: PoseModel,
}

impl PoseModel {
    /// The goal pose of the training demonstrations.
    pub fn goal(&self) -> Pose {
        let g = &self.position.goal;
        Pose { position: [g[0], g[1], g[2]], orientation: self.orientation.q_g }
    }

    /// Both certificates hold.
    pub fn certified(&self) -> bool {
        self.position_certificate.ok && self.orientation.certificate.ok
    }

    /// The file version this model is written with (see [`VERSION`]).
    pub fn file_version(&self) -> u32 {
        if self.position.warp.as_ref().is_some_and(|w| w.has_axis_widths()) {
            2
        } else {
            1
        }
    }

    /// sha256 (hex) over the canonical (compact JSON) serialisation of the model.
    pub fn content_hash(&self) -> String {
        FILE.content_hash(self.file_version(), &BodyRef { model: self })
    }

    /// The model file's text, labelled with the `task` it was trained for (outside the content
    /// hash: [`crate::model_file`]).
    pub fn to_json(&self, task: &str) -> String {
        FILE.to_json_for(self.file_version(), task, &BodyRef { model: self })
    }

    /// Parse a model file for `task` (format, version, content hash, certificates and task
    /// checked): a model of another task, or a file that names none, is refused.
    pub fn from_json(name: &str, text: &str, task: &str) -> Result<Self> {
        let (model, found) = Self::open(name, text)?;
        if found != task {
            return Err(LearnerError::file(name, FileProblem::WrongTask { found, wanted: task.into() }));
        }
        Ok(model)
    }

    /// Parse a model file and give the task it is for (a file that names none is refused).
    pub fn open(name: &str, text: &str) -> Result<(Self, String)> {
        let bf = |problem: FileProblem| LearnerError::file(name, problem);
        let (body, task): (Body, _) = FILE.open(name, text, |version, b: &Body| {
            let needed = b.model.file_version();
            if version != needed {
                return Err(FileProblem::VersionMismatch { version, needed });
            }
            Ok(())
        })?;
        let task = task.filter(|t| !t.is_empty()).ok_or_else(|| bf(FileProblem::NoTask))?;
        let mut model = body.model;
        model.position.rebuild().map_err(|e| bf(FileProblem::InvalidModel(Box::new(e))))?;
        model.orientation.rebuild().map_err(|e| bf(FileProblem::InvalidModel(Box::new(e))))?;
        if !model.certified() {
            return Err(bf(FileProblem::Uncertified));
        }
        Ok((model, task))
    }

    /// Write the model file for `task`.
    pub fn save(&self, path: &Path, task: &str) -> Result<()> {
        model_file::write(path, &self.to_json(task))
    }

    /// Read and verify a model file for `task` ([`PoseModel::from_json`]).
    pub fn load(path: &Path, task: &str) -> Result<Self> {
        Self::from_json(&path.display().to_string(), &model_file::read(path)?, task)
    }

    /// Read and verify a model file; gives the task it is for ([`PoseModel::open`]).
    pub fn open_file(path: &Path) -> Result<(Self, String)> {
        Self::open(&path.display().to_string(), &model_file::read(path)?)
    }

    /// Roll out from `start` (at rest) to `goal` with step `dt` for `duration` s (Algorithm 1
    /// steps 9–13): the position system is translated to the goal and integrated with RK4, the
    /// orientation with the exact exponential map.
    pub fn rollout(&self, start: &Pose, goal: &Pose, dt: f64, duration: f64) -> Vec<PoseSample> {
        let steps = if dt > 0.0 && duration > 0.0 { (duration / dt).ceil() as usize } else { 0 };
        let times: Vec<f64> = (0..=steps).map(|i| i as f64 * dt).collect();
        let ori = self.orientation.rollout(
            &start.orientation,
            &nalgebra::Vector3::zeros(),
            &goal.orientation,
            &times,
        );
        let shift: Vec<f64> = (0..3).map(|i| self.position.goal[i] - goal.position[i]).collect();
        let f = |x: &[f64; 3]| -> [f64; 3] {
            let xm = [x[0] + shift[0], x[1] + shift[1], x[2] + shift[2]];
            let v = self.position.velocity(&xm);
            [v[0], v[1], v[2]]
        };
        let mut x = start.position;
        let mut out = Vec::with_capacity(times.len());
        for (i, &t) in times.iter().enumerate() {
            let v = f(&x);
            let w = ori.omega[i];
            out.push(PoseSample {
                t,
                position: x,
                velocity: v,
                orientation: ori.q[i],
                omega: [w.x, w.y, w.z],
            });
            let add =
                |a: &[f64; 3], b: &[f64; 3], s: f64| [a[0] + s * b[0], a[1] + s * b[1], a[2] + s * b[2]];
            let k1 = v;
            let k2 = f(&add(&x, &k1, 0.5 * dt));
            let k3 = f(&add(&x, &k2, 0.5 * dt));
            let k4 = f(&add(&x, &k3, dt));
            for j in 0..3 {
                x[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
            }
        }
        out
    }

    /// Rotation angle (rad) and distance (m) from a pose to the goal.
    pub fn distance(a: &Pose, b: &Pose) -> (f64, f64) {
        let d = (0..3).map(|i| (a.position[i] - b.position[i]).powi(2)).sum::<f64>().sqrt();
        (quat::angle_between(&a.orientation, &b.orientation), d)
    }
}
