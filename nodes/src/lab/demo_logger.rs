//! The demo logger node: records kinesthetic demonstrations.
//!
//! On `DEMO_CONTROL` START it records the arm's `JOINT_STATE` stream; on STOP it converts the
//! joint trajectory with forward kinematics into gripper poses (quaternions on one hemisphere),
//! trims the still start and end, persists the demonstration through the executor (`<dir>/<task>/demo_<id>.json`, see
//! [`crate::runtime::persist`]) and, once it is on disk, publishes it on `DEMONSTRATION`.
//! DISCARD, or a START while recording, drops the recording with a message; a finished
//! demonstration is never lost.

use super::registry as reg;
use super::trainer::{MAX_DEMOS_PER_TASK, MAX_TASKS};
use crate::runtime::{Context, Node};
use crate::NodeError;
use lcmtypes::cdsp;
use learner::quat::{align_hemisphere, Quat};
use nalgebra::Vector3;
use robot::{Arm, ArmModel, Baxter, JointVector};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

struct Recording {
    task: String,
    demo_id: i64,
    samples: Vec<(i64, JointVector)>,
    /// The first sample refused (why): the demonstration is refused at STOP with it.
    problem: Option<String>,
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
    /// The ids already saved, per task (the dataset's files at start, then every save).
    saved_ids: BTreeMap<String, BTreeSet<i64>>,
    saved: u64,
    dropped: u64,
    last_note: String,
}

/// Fewer samples than this is not a demonstration (0.2 s at 100 Hz).
pub const MIN_SAMPLES: usize = 20;
/// A recording longer than this (120 s at 100 Hz) is dropped: no demonstration is that long,
/// and an endless one would hold the logger's memory.
pub const MAX_SAMPLES: usize = 12_000;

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
        let saved_ids = dir.as_deref().map(saved_ids_in).unwrap_or_default();
        Ok(Self {
            arm,
            model: Baxter::new()?.arm(arm).clone(),
            dir,
            rec: None,
            saved_ids,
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
        if let Some(why) = &rec.problem {
            self.dropped += 1;
            self.last_note = format!("refused demo {} of {}: {why}", rec.demo_id, rec.task);
            return Err(NodeError::rejected(format!("demo {} of {}", rec.demo_id, rec.task), why.clone()));
        }
        let msg =
            build_demonstration(&self.model, self.arm, &rec.task, rec.demo_id, &rec.samples, ctx.now())?;
        if let Some(dir) = &self.dir {
            let path = demo_file(dir, &msg.task, msg.demo_id)?;
            let json = serde_json::to_vec(&lcmtypes::LcmMessage::to_json(&msg)).map_err(|e| {
                NodeError::rejected(format!("demo {} of {}", rec.demo_id, rec.task), e.to_string())
            })?;
            ctx.persist(path, json)?;
        }
        self.saved += 1;
        self.saved_ids.entry(rec.task.clone()).or_default().insert(rec.demo_id);
        self.last_note = format!("saved demo {} of {} ({} samples)", rec.demo_id, rec.task, msg.num_samples);
        ctx.publish(&reg::DEMONSTRATION, &msg)
    }
}

/// Fields of demonstration files from before `demonstration_t` dropped its derivatives.
const OLD_DERIVATIVE_KEYS: [&str; 4] =
    ["linear_velocity", "angular_velocity", "linear_acceleration", "angular_acceleration"];

/// Where demonstration `id` of `task` is persisted under the dataset directory `dir`; an error
/// when `task` is not a name ([`crate::names`]).
pub fn demo_file(dir: &Path, task: &str, id: i64) -> Result<PathBuf, NodeError> {
    crate::names::file_under(dir, "task", task, &format!("demo_{id}.json"))
}

/// What [`load_dir`] found: the demonstrations that read back (with their files), in demo-id
/// order, and why each other file was skipped.
#[derive(Debug, Default)]
pub struct Loaded {
    /// Each demonstration and the file it came from.
    pub demos: Vec<(PathBuf, cdsp::Demonstration)>,
    /// One error per file that could not be read (it names the file).
    pub skipped: Vec<NodeError>,
}

/// Parses one persisted demonstration (`path` names it in errors).
pub fn parse_demo(path: &Path, bytes: &[u8]) -> Result<cdsp::Demonstration, NodeError> {
    let load =
        |e: Box<dyn std::error::Error + Send + Sync>| NodeError::Load { path: path.to_path_buf(), source: e };
    let mut v: serde_json::Value = serde_json::from_slice(bytes).map_err(|e| load(e.into()))?;
    // Datasets written while demonstration_t carried derivatives: the trainer never used
    // them (it differentiates the poses itself), so they are dropped, not refused.
    if let Some(m) = v.as_object_mut() {
        for k in OLD_DERIVATIVE_KEYS {
            m.remove(k);
        }
    }
    <cdsp::Demonstration as lcmtypes::LcmMessage>::from_json(&v).map_err(|e| load(e.into()))
}

/// Reads every persisted demonstration of `task` under `dir` (`dir/<task>/*.json`); a file that
/// cannot be read or parsed is skipped with its error, not fatal. No directory: nothing.
pub fn load_dir(dir: &Path, task: &str) -> Result<Loaded, NodeError> {
    crate::names::check_name("task", task)?;
    let d = dir.join(task);
    let mut out = Loaded::default();
    let Ok(entries) = std::fs::read_dir(&d) else { return Ok(out) };
    let mut paths: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.extension().is_some_and(|x| x == "json")
                && !p.file_name().is_some_and(|n| n.to_string_lossy().starts_with('.'))
        })
        .collect();
    paths.sort();
    for p in paths {
        let read = std::fs::read(&p)
            .map_err(|e| NodeError::Load { path: p.clone(), source: Box::new(e) })
            .and_then(|b| parse_demo(&p, &b));
        match read {
            Ok(d) => out.demos.push((p, d)),
            Err(e) => out.skipped.push(e),
        }
    }
    out.demos.sort_by_key(|(_, d)| d.demo_id);
    Ok(out)
}

/// Loads every persisted demonstration of `task` from `dir`, in demo-id order; the first file
/// that cannot be read is an error (plots and tools; the trainer skips bad files, [`load_dir`]).
pub fn load_all(dir: &Path, task: &str) -> Result<Vec<cdsp::Demonstration>, NodeError> {
    let mut l = load_dir(dir, task)?;
    if !l.skipped.is_empty() {
        return Err(l.skipped.remove(0));
    }
    Ok(l.demos.into_iter().map(|(_, d)| d).collect())
}

/// The demonstration ids already saved under a dataset directory (`DIR/<task>/demo_<id>.json`).
fn saved_ids_in(dir: &Path) -> BTreeMap<String, BTreeSet<i64>> {
    let mut out: BTreeMap<String, BTreeSet<i64>> = BTreeMap::new();
    let Ok(tasks) = std::fs::read_dir(dir) else { return out };
    for t in tasks.flatten() {
        let task = t.file_name().to_string_lossy().into_owned();
        if crate::names::check_name("task", &task).is_err() {
            continue;
        }
        let Ok(files) = std::fs::read_dir(t.path()) else { continue };
        for f in files.flatten() {
            let name = f.file_name().to_string_lossy().into_owned();
            if let Some(id) = name.strip_prefix("demo_").and_then(|n| n.strip_suffix(".json")) {
                if let Ok(id) = id.parse() {
                    out.entry(task.clone()).or_default().insert(id);
                }
            }
        }
    }
    out
}

/// Why a demonstration's samples are unusable: a non-finite time, position or orientation, or a
/// time that does not increase (two publishers of `JOINT_STATE`, a clock that jumped back).
pub fn check_samples(t: &[f64], position: &[[f64; 3]], orientation: &[[f64; 4]]) -> Result<(), String> {
    if let Some(i) = t.iter().position(|x| !x.is_finite()) {
        return Err(format!("sample {i}: time {} is not finite", t[i]));
    }
    if let Some(i) = t.windows(2).position(|w| w[1] <= w[0]) {
        return Err(format!("sample {}: time {} s does not increase (previous {} s)", i + 1, t[i + 1], t[i]));
    }
    if let Some(i) = position.iter().position(|p| p.iter().any(|x| !x.is_finite())) {
        return Err(format!("sample {i}: position {:?} is not finite", position[i]));
    }
    if let Some(i) = orientation.iter().position(|q| q.iter().any(|x| !x.is_finite())) {
        return Err(format!("sample {i}: orientation {:?} is not finite", orientation[i]));
    }
    Ok(())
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
    let position: Vec<[f64; 3]> = pos.iter().map(arr3).collect();
    let orientation: Vec<[f64; 4]> = qs.iter().map(|q| q.to_array()).collect();
    check_samples(&t, &position, &orientation).map_err(|why| NodeError::rejected(what(), why))?;
    Ok(cdsp::Demonstration {
        utime,
        task: task.into(),
        demo_id,
        arm: arm.name().into(),
        num_samples: n as i32,
        num_joints: 7,
        joint_names: arm.joint_names().to_vec(),
        t,
        position,
        orientation,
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
                    let q = match <JointVector>::try_from(m.position.as_slice()) {
                        Err(_) => Err(format!("{} joints, not 7", m.position.len())),
                        Ok(q) if q.iter().any(|x| !x.is_finite()) => Err(format!("non-finite angles {q:?}")),
                        Ok(q) => match r.samples.last() {
                            Some(&(t, _)) if m.utime <= t => Err(format!(
                                "time {} µs does not increase (previous {t} µs): two publishers of JOINT_STATE?",
                                m.utime
                            )),
                            _ => Ok(q),
                        },
                    };
                    let q = match q {
                        Ok(q) => q,
                        Err(why) => {
                            let why = format!("joint state {}: {why}", r.samples.len());
                            let e =
                                NodeError::rejected(format!("demo {} of {}", r.demo_id, r.task), why.clone());
                            r.problem.get_or_insert(why);
                            return Err(e);
                        }
                    };
                    if r.samples.len() >= MAX_SAMPLES {
                        self.drop_recording(&format!("longer than {MAX_SAMPLES} samples"));
                        return Err(NodeError::rejected(
                            "recording",
                            format!("over {MAX_SAMPLES} samples; dropped"),
                        ));
                    }
                    r.samples.push((m.utime, q));
                }
                Ok(())
            }
            DemoLoggerInput::DemoControl(m) => {
                match m.action {
                    cdsp::DemoControl::START => {
                        if m.arm != self.arm.name() {
                            return Err(NodeError::WrongArm {
                                input: "demo",
                                got: m.arm,
                                node: "logger",
                                ours: self.arm.name(),
                            });
                        }
                        crate::names::check_name("task", &m.task)?;
                        if self.saved_ids.get(&m.task).is_some_and(|ids| ids.contains(&m.demo_id)) {
                            return Err(NodeError::rejected(
                                format!("demo START {} of {}", m.demo_id, m.task),
                                "a demonstration with this id is already saved; ids are never reused",
                            ));
                        }
                        let full = match self.saved_ids.get(&m.task) {
                            Some(ids) => ids.len() >= MAX_DEMOS_PER_TASK,
                            None => self.saved_ids.len() >= MAX_TASKS,
                        };
                        if full {
                            return Err(NodeError::rejected(
                            format!("demo START {} of {}", m.demo_id, m.task),
                            format!("at most {MAX_TASKS} tasks of {MAX_DEMOS_PER_TASK} demonstrations are kept"),
                        ));
                        }
                        self.drop_recording("interrupted by a new START");
                        self.rec = Some(Recording {
                            task: m.task,
                            demo_id: m.demo_id,
                            samples: Vec::new(),
                            problem: None,
                        });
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
                }
            }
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
        crate::lab::joint_state_bytes(t, &q)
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

    fn record(h: &mut NodeHost<DemoLogger>, t0: i64, id: i64, times: impl Fn(i64) -> i64) {
        h.deliver(t0, reg::DEMO_CONTROL.name(), &control(cdsp::DemoControl::START, id));
        for k in 0..100 {
            let mut q = super::super::driver::NEUTRAL;
            q[0] += 0.3 * (k as f64 / 99.0);
            h.deliver(t0 + k * 10_000, reg::JOINT_STATE.name(), &state(times(t0 + k * 10_000), q));
        }
        h.deliver(t0 + 1_500_000, reg::DEMO_CONTROL.name(), &control(cdsp::DemoControl::STOP, id));
    }

    #[test]
    fn repeated_ids_bad_times_and_paths_are_refused_with_the_reason() {
        let dir = tempfile::tempdir().unwrap();
        let mut h = NodeHost::new(DemoLogger::new(Arm::Left, Some(dir.path().into())).unwrap(), 1);
        record(&mut h, 0, 1, |t| t);
        let saved = std::fs::read(dir.path().join("t/demo_1.json")).unwrap();
        // The same id again: refused at START, the saved file untouched.
        record(&mut h, 2_000_000, 1, |t| t + 7);
        assert!(h.last_error().unwrap().contains("no recording in progress"), "{:?}", h.last_error());
        assert_eq!(std::fs::read(dir.path().join("t/demo_1.json")).unwrap(), saved);
        assert!(h.node().status().contains("saved 1"), "{}", h.node().status());
        // A second publisher of JOINT_STATE: times go back; refused at STOP with the reason.
        record(&mut h, 4_000_000, 2, |t| if (t / 10_000) % 2 == 0 { t } else { t - 15_000 });
        assert!(h.last_error().unwrap().contains("does not increase"), "{:?}", h.last_error());
        assert!(!dir.path().join("t/demo_2.json").exists());
        // A task that is a path is refused at START.
        let esc = cdsp::DemoControl {
            task: "../../escape".into(),
            arm: "left".into(),
            action: cdsp::DemoControl::START,
            demo_id: 3,
            ..Default::default()
        };
        h.deliver(6_000_000, reg::DEMO_CONTROL.name(), &esc.encode().unwrap());
        assert!(h.last_error().unwrap().starts_with("task \"../../escape\""), "{:?}", h.last_error());
        // A restarted logger knows the saved ids.
        let mut h2 = NodeHost::new(DemoLogger::new(Arm::Left, Some(dir.path().into())).unwrap(), 1);
        record(&mut h2, 0, 1, |t| t);
        assert_eq!(std::fs::read(dir.path().join("t/demo_1.json")).unwrap(), saved);
    }

    #[test]
    fn a_recording_longer_than_the_limit_is_dropped_and_nothing_is_saved() {
        let dir = tempfile::tempdir().unwrap();
        let mut h = NodeHost::new(DemoLogger::new(Arm::Left, Some(dir.path().into())).unwrap(), 1);
        h.deliver(0, reg::DEMO_CONTROL.name(), &control(cdsp::DemoControl::START, 1));
        for k in 0..=MAX_SAMPLES as i64 {
            h.deliver(k * 10_000, reg::JOINT_STATE.name(), &state(k * 10_000, super::super::driver::NEUTRAL));
        }
        assert!(h.last_error().unwrap().contains("over 12000 samples; dropped"), "{:?}", h.last_error());
        h.deliver(200_000_000, reg::DEMO_CONTROL.name(), &control(cdsp::DemoControl::STOP, 1));
        assert!(!dir.path().join("t/demo_1.json").exists(), "nothing saved");
        assert!(h.node().status().contains("saved 0"), "{}", h.node().status());
    }
}
