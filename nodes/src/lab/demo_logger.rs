//! The demo logger node: records kinesthetic demonstrations.
//!
//! On `DEMO_CONTROL` START it records the arm's `JOINT_STATE` stream; on STOP it converts the
//! joint trajectory with forward kinematics into gripper poses (quaternions on one hemisphere),
//! trims the still start and end, persists the demonstration through the executor (`<dir>/<task>/demo_<id>.json`, see
//! [`crate::runtime::persist`]) and, once it is on disk, publishes it on `DEMONSTRATION`.
//! DISCARD, or a START while recording, drops the recording with a message; a finished
//! demonstration is never lost.

use super::registry as reg;
use crate::runtime::{Context, Node};
use crate::NodeError;
use lcmtypes::cdsp;
use learner::quat::{align_hemisphere, Quat};
use nalgebra::Vector3;
use robot::{Arm, ArmModel, Baxter, JointVector};
use std::path::{Path, PathBuf};

struct Recording {
    task: String,
    demo_id: i64,
    samples: Vec<(i64, JointVector)>,
}

/// Demo logger settings (its table in the session spec, and what it publishes as its
/// configuration).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DemoLoggerConfig {
    /// The arm it records.
    pub arm: Arm,
    /// Dataset directory (demonstrations go to `DIR/<task>/demo_<id>.json`); none: publish only.
    pub dataset: Option<PathBuf>,
}

impl Default for DemoLoggerConfig {
    /// The lab's: the left arm, into `demos` (of the session's output directory).
    fn default() -> Self {
        Self { arm: Arm::Left, dataset: Some("demos".into()) }
    }
}

/// The demo logger. See the module docs.
pub struct DemoLogger {
    arm: Arm,
    model: ArmModel,
    dir: Option<PathBuf>,
    rec: Option<Recording>,
    saved: u64,
    dropped: u64,
    last_note: String,
}

/// Fewer samples than this is not a demonstration (0.2 s at 100 Hz).
pub const MIN_SAMPLES: usize = 20;

crate::node_input! {
    /// What the demo logger receives.
    pub enum DemoLoggerInput {
        /// Start, stop, discard.
        DemoControl(cdsp::DemoControl) = reg::DEMO_CONTROL,
        /// The arm's joint angles.
        JointState(cdsp::JointState) = reg::JOINT_STATE,
    }
}

impl DemoLogger {
    /// A logger as `cfg` says.
    pub fn from_config(cfg: &DemoLoggerConfig) -> Result<Self, NodeError> {
        Self::new(cfg.arm, cfg.dataset.clone())
    }

    /// A logger for `arm`, persisting into `dir` (None: publish only).
    pub fn new(arm: Arm, dir: Option<PathBuf>) -> Result<Self, NodeError> {
        Ok(Self {
            arm,
            model: Baxter::new()?.arm(arm).clone(),
            dir,
            rec: None,
            saved: 0,
            dropped: 0,
            last_note: String::new(),
        })
    }

    fn drop_recording(&mut self, why: &str) {
        if let Some(r) = self.rec.take() {
            self.dropped += 1;
            self.last_note = format!("dropped demo {} of {}: {why}", r.demo_id, r.task);
            tracing::warn!("{}", self.last_note);
        }
    }

    fn finish(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let rec = self
            .rec
            .take()
            .ok_or_else(|| NodeError::rejected("STOP", "no recording in progress (START first)"))?;
        let msg =
            build_demonstration(&self.model, self.arm, &rec.task, rec.demo_id, &rec.samples, ctx.now())?;
        if let Some(dir) = &self.dir {
            let path = demo_file(dir, &msg.task, msg.demo_id);
            let json = serde_json::to_vec(&lcmtypes::LcmMessage::to_json(&msg)).map_err(|e| {
                NodeError::rejected(format!("demo {} of {}", rec.demo_id, rec.task), e.to_string())
            })?;
            ctx.persist(path, json)?;
        }
        self.saved += 1;
        self.last_note = format!("saved demo {} of {} ({} samples)", rec.demo_id, rec.task, msg.num_samples);
        ctx.publish(&reg::DEMONSTRATION, &msg)
    }
}

/// Fields of demonstration files from before `demonstration_t` dropped its derivatives.
const OLD_DERIVATIVE_KEYS: [&str; 4] =
    ["linear_velocity", "angular_velocity", "linear_acceleration", "angular_acceleration"];

/// Where demonstration `id` of `task` is persisted under the dataset directory `dir`.
pub fn demo_file(dir: &Path, task: &str, id: i64) -> PathBuf {
    dir.join(task).join(format!("demo_{id}.json"))
}

/// Loads every persisted demonstration of `task` from `dir`, in demo-id order.
pub fn load_all(dir: &Path, task: &str) -> Result<Vec<cdsp::Demonstration>, NodeError> {
    let d = dir.join(task);
    let mut out = Vec::new();
    let entries = match std::fs::read_dir(&d) {
        Ok(e) => e,
        Err(_) => return Ok(out),
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.extension().is_some_and(|x| x == "json")
            && !p.file_name().unwrap().to_string_lossy().starts_with('.')
        {
            let load =
                |e: Box<dyn std::error::Error + Send + Sync>| NodeError::Load { path: p.clone(), source: e };
            let text = std::fs::read_to_string(&p).map_err(|e| load(e.into()))?;
            let mut v: serde_json::Value = serde_json::from_str(&text).map_err(|e| load(e.into()))?;
            // Datasets written while demonstration_t carried derivatives: the trainer never used
            // them (it differentiates the poses itself), so they are dropped, not refused.
            if let Some(m) = v.as_object_mut() {
                for k in OLD_DERIVATIVE_KEYS {
                    m.remove(k);
                }
            }
            let d =
                <cdsp::Demonstration as lcmtypes::LcmMessage>::from_json(&v).map_err(|e| load(e.into()))?;
            out.push(d);
        }
    }
    out.sort_by_key(|d| d.demo_id);
    Ok(out)
}

/// Turns recorded joint samples into a `demonstration_t` (see the module docs).
pub fn build_demonstration(
    model: &ArmModel,
    arm: Arm,
    task: &str,
    demo_id: i64,
    samples: &[(i64, JointVector)],
    utime: i64,
) -> Result<cdsp::Demonstration, NodeError> {
    let what = || format!("demo {demo_id} of {task}");
    if samples.len() < MIN_SAMPLES {
        return Err(NodeError::rejected(
            what(),
            format!("only {} samples (need {MIN_SAMPLES})", samples.len()),
        ));
    }
    let poses: Vec<robot::Pose> = samples.iter().map(|(_, q)| model.fk(q)).collect::<Result<_, _>>()?;
    // Trim the still start (before the hand moved 1 mm) and the still end (after it came within
    // 0.5 mm of where it stopped): a still point away from the goal would teach a fixed point.
    let first = poses[0].position;
    let last = poses[poses.len() - 1].position;
    let s = poses.iter().position(|p| (p.position - first).norm() > 1e-3).unwrap_or(0).saturating_sub(1);
    let e = poses
        .iter()
        .rposition(|p| (p.position - last).norm() > 5e-4)
        .map_or(poses.len() - 1, |i| (i + 1).min(poses.len() - 1));
    if e <= s + MIN_SAMPLES {
        return Err(NodeError::rejected(what(), "the arm barely moved"));
    }
    let samples = &samples[s..=e];
    let poses = &poses[s..=e];
    let t0 = samples[0].0;
    let t: Vec<f64> = samples.iter().map(|(u, _)| (u - t0) as f64 * 1e-6).collect();
    let pos: Vec<Vector3<f64>> = poses.iter().map(|p| p.position).collect();
    let mut qs: Vec<Quat> = poses.iter().map(|p| Quat::from_nalgebra(&p.orientation)).collect();
    align_hemisphere(&mut qs);
    let arr3 = |v: &Vector3<f64>| [v.x, v.y, v.z];
    let n = t.len();
    Ok(cdsp::Demonstration {
        utime,
        task: task.into(),
        demo_id,
        arm: arm.name().into(),
        num_samples: n as i32,
        num_joints: 7,
        joint_names: arm.joint_names().to_vec(),
        t,
        position: pos.iter().map(arr3).collect(),
        orientation: qs.iter().map(|q| q.to_array()).collect(),
        joint_angles: samples.iter().map(|(_, q)| q.to_vec()).collect(),
    })
}

impl Node for DemoLogger {
    type Input = DemoLoggerInput;
    fn name(&self) -> &str {
        reg::LabNode::DemoLogger.name()
    }
    fn config(&self) -> Option<serde_json::Value> {
        serde_json::to_value(DemoLoggerConfig { arm: self.arm, dataset: self.dir.clone() }).ok()
    }
    fn status(&self) -> String {
        let rec = self
            .rec
            .as_ref()
            .map_or("idle".to_string(), |r| format!("recording demo {} of {}", r.demo_id, r.task));
        format!("{rec}; saved {} dropped {}; {}", self.saved, self.dropped, self.last_note)
    }
    fn on_message(&mut self, ctx: &mut Context<'_>, input: DemoLoggerInput) -> Result<(), NodeError> {
        match input {
            DemoLoggerInput::JointState(m) => {
                if let Some(r) = self.rec.as_mut() {
                    if m.arm != self.arm.name() {
                        return Ok(());
                    }
                    let q: JointVector = m.position.as_slice().try_into().map_err(|_| {
                        NodeError::rejected("joint state", format!("{} joints, not 7", m.position.len()))
                    })?;
                    if q.iter().any(|x| !x.is_finite()) {
                        return Err(NodeError::rejected("joint state", "non-finite angles"));
                    }
                    r.samples.push((m.utime, q));
                }
                Ok(())
            }
            DemoLoggerInput::DemoControl(m) => match m.action {
                cdsp::DemoControl::START => {
                    if m.arm != self.arm.name() {
                        return Err(NodeError::WrongArm {
                            input: "demo",
                            got: m.arm,
                            node: "logger",
                            ours: self.arm.name(),
                        });
                    }
                    if m.task.is_empty() {
                        return Err(NodeError::rejected("demo START", "no task name"));
                    }
                    self.drop_recording("interrupted by a new START");
                    self.rec = Some(Recording { task: m.task, demo_id: m.demo_id, samples: Vec::new() });
                    Ok(())
                }
                cdsp::DemoControl::STOP => self.finish(ctx),
                cdsp::DemoControl::DISCARD => {
                    self.drop_recording("discarded");
                    Ok(())
                }
                other => Err(NodeError::rejected(
                    "demo control",
                    format!("unknown action {other} (START 1, STOP 2, DISCARD 3)"),
                )),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::NodeHost;
    use lcmtypes::LcmMessage;

    fn control(action: i32, id: i64) -> Vec<u8> {
        cdsp::DemoControl { utime: 0, task: "t".into(), arm: "left".into(), action, demo_id: id }
            .encode()
            .unwrap()
    }
    fn state(t: i64, q: JointVector) -> Vec<u8> {
        cdsp::JointState {
            utime: t,
            arm: "left".into(),
            num_joints: 7,
            name: vec![String::new(); 7],
            position: q.to_vec(),
            velocity: vec![0.0; 7],
            effort: vec![0.0; 7],
            ..Default::default()
        }
        .encode()
        .unwrap()
    }

    #[test]
    fn records_persists_and_publishes_a_demo_and_drops_discarded_ones() {
        let dir = tempfile::tempdir().unwrap();
        let mut h = NodeHost::new(DemoLogger::new(Arm::Left, Some(dir.path().into())).unwrap(), 1);
        h.deliver(0, reg::DEMO_CONTROL.name(), &control(cdsp::DemoControl::START, 1));
        for k in 0..200 {
            let s = (k as f64 / 199.0).min(1.0);
            let mut q = super::super::driver::NEUTRAL;
            q[0] += 0.3 * s * s * (3.0 - 2.0 * s);
            h.deliver(k * 10_000, reg::JOINT_STATE.name(), &state(k * 10_000, q));
        }
        let out = h.deliver(2_000_000, reg::DEMO_CONTROL.name(), &control(cdsp::DemoControl::STOP, 1));
        assert_eq!(out.iter().filter(|o| o.channel == reg::DEMONSTRATION.name()).count(), 1);
        let saved = load_all(dir.path(), "t").unwrap();
        assert_eq!(saved.len(), 1);
        let d = &saved[0];
        assert!(d.num_samples > 150);
        assert!(d.t.windows(2).all(|w| w[1] > w[0]) && d.t[0] == 0.0, "times from 0, increasing");
        let n = d.num_samples as usize;
        // The still end is trimmed to one sample after the hand stopped: the last two are close.
        let step = (0..3).map(|i| (d.position[n - 1][i] - d.position[n - 2][i]).powi(2)).sum::<f64>().sqrt();
        assert!(step < 5e-4, "last step {step} m");
        // A discarded demo leaves nothing behind; a STOP without START is an error.
        h.deliver(3_000_000, reg::DEMO_CONTROL.name(), &control(cdsp::DemoControl::START, 2));
        h.deliver(3_010_000, reg::DEMO_CONTROL.name(), &control(cdsp::DemoControl::DISCARD, 2));
        h.deliver(3_020_000, reg::DEMO_CONTROL.name(), &control(cdsp::DemoControl::STOP, 2));
        assert_eq!(h.stats().errors, 1);
        assert_eq!(load_all(dir.path(), "t").unwrap().len(), 1);
        // A file of the older format (with derivatives) still loads.
        let old = dir.path().join("t/demo_7.json");
        let mut v = serde_json::to_value(d.to_json()).unwrap();
        v["demo_id"] = 7.into();
        v["linear_velocity"] = serde_json::json!([[0.0, 0.0, 0.0]]);
        std::fs::write(&old, serde_json::to_vec(&v).unwrap()).unwrap();
        assert_eq!(load_all(dir.path(), "t").unwrap().iter().map(|d| d.demo_id).collect::<Vec<_>>(), [1, 7]);
        std::fs::remove_file(&old).unwrap();
        // A too-short demo is refused, and the saved one is still there.
        h.deliver(4_000_000, reg::DEMO_CONTROL.name(), &control(cdsp::DemoControl::START, 3));
        h.deliver(4_010_000, reg::JOINT_STATE.name(), &state(4_010_000, super::super::driver::NEUTRAL));
        h.deliver(4_020_000, reg::DEMO_CONTROL.name(), &control(cdsp::DemoControl::STOP, 3));
        assert_eq!(h.stats().errors, 2);
        assert_eq!(load_all(dir.path(), "t").unwrap().len(), 1);
    }
}
