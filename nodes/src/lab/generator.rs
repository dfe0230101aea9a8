//! The pose-dynamics generator node: drives the arm with a task's learned dynamics.
//!
//! Holds the latest verified `POSE_MODEL` per task (the model JSON is re-checked: format, content
//! hash, certificates, and that the file is for the message's task). On `PLAN_REQUEST` (task,
//! arm, goal pose, optional start) it starts a plan that replaces any running one. The plan holds a *reference pose* and the generator's ω state,
//! started from the measured pose: on every `ENDPOINT_STATE` it integrates the learned dynamics
//! from the reference by the state period (Algorithm 1 steps 10–13: position translated to the
//! goal frame, orientation through `e = log(q_g ⊗ q̄)`), then a short look-ahead further, and
//! streams that as `POSE_COMMAND`. The arm's servo lag therefore never feeds back into the
//! dynamics: a learned field can be steep where its gating switches between components (gains of
//! 100/s and more, certified all the same), and closing the loop through 50 ms of lag there made
//! the arm circle the goal for the whole trial. When the measured pose is farther than
//! `resync` from the reference (a push, an arm held out of reach) the reference restarts from the
//! measured pose, so a pushed arm continues from where it is; a new goal mid-motion keeps the
//! reference and ω and is followed smoothly. `PLAN_STATUS` reports CONVERGED with the
//! final errors, or FAILED and why (no model for the task, bad goal, timeout); the running plan
//! (its id and task) is in the heartbeat's status, not on `PLAN_STATUS` (a reliable channel: every message
//! on it is acknowledged in live sessions).
//!
//! Restarted within a session ([`PoseGenerator::with_restart`]: the file in its state directory
//! that marks its start and names the plan it last accepted), it reloads the models the trainer
//! persisted and answers that plan FAILED with a message starting [`LOST_IN_RESTART`]: the
//! demonstrator repeats such a trial instead of counting it failed.

use super::registry as reg;
use super::{quat, vec3};
use crate::runtime::{Context, Node};
use crate::NodeError;
use lcmtypes::cdsp;
use learner::pose::PoseModel;
use learner::position::VelocityField;
use learner::quat::{self as lq, Quat};
use nalgebra::Vector3;
use std::collections::BTreeMap;

/// Generator settings (its table in the session spec, and what it publishes as its
/// configuration).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GeneratorConfig {
    /// Arm this generator commands.
    pub arm: String,
    /// Look-ahead of each command (s).
    pub horizon_s: f64,
    /// Integration sub-steps over the look-ahead.
    pub substeps: usize,
    /// Convergence: position (m) and angle (rad) thresholds, held for `settle_count` states.
    pub tol: (f64, f64),
    /// Consecutive states within tolerance needed.
    pub settle_count: u32,
    /// A plan that has not converged after this long fails (s).
    pub timeout_s: f64,
    /// Largest step between the measured pose and a command (m, rad): keeps the driver in
    /// tracking IK and the motion smooth.
    pub max_step: (f64, f64),
    /// The reference restarts from the measured pose when they are farther apart than this
    /// (m, rad): what a push does, never what tracking lag does.
    pub resync: (f64, f64),
    /// Largest integration step of the reference (s): small against the fastest time constant of
    /// a learned field (its steep switching regions).
    pub reference_step_s: f64,
}

impl Default for GeneratorConfig {
    fn default() -> Self {
        Self {
            arm: "left".into(),
            horizon_s: 0.06,
            substeps: 6,
            tol: (1.0e-3, 1.0f64.to_radians()),
            settle_count: 20,
            timeout_s: 40.0,
            max_step: (0.04, 0.4),
            resync: (0.03, 0.2),
            reference_step_s: 0.002,
        }
    }
}

impl GeneratorConfig {
    /// Refuses settings the generator cannot run with, naming the setting: every time, distance
    /// and angle a positive number, at least one look-ahead sub-step. (A reference step of 0
    /// would make the integration loop endless.)
    pub fn check(&self) -> Result<(), NodeError> {
        crate::names::check_name("arm", &self.arm)?;
        let positive = [
            ("horizon_s", self.horizon_s),
            ("tol.0", self.tol.0),
            ("tol.1", self.tol.1),
            ("timeout_s", self.timeout_s),
            ("max_step.0", self.max_step.0),
            ("max_step.1", self.max_step.1),
            ("resync.0", self.resync.0),
            ("resync.1", self.resync.1),
            ("reference_step_s", self.reference_step_s),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(NodeError::rejected(
                    format!("generator setting {name} = {v}"),
                    "must be a positive number",
                ));
            }
        }
        if self.reference_step_s < 1e-5 {
            return Err(NodeError::rejected(
                format!("generator setting reference_step_s = {}", self.reference_step_s),
                "must be at least 1e-5 s (10 µs): smaller steps only cost time",
            ));
        }
        if self.substeps == 0 {
            return Err(NodeError::rejected("generator setting substeps = 0", "must be at least 1"));
        }
        Ok(())
    }
}

struct Plan {
    id: i64,
    task: String,
    goal_p: Vector3<f64>,
    goal_q: Quat,
    start: Option<(Vector3<f64>, Quat)>,
    omega: Vector3<f64>,
    /// The reference pose the dynamics are integrated from; `None` until the first state.
    reference: Option<(Vector3<f64>, Quat)>,
    t0: Option<i64>,
    last_t: Option<i64>,
    settled: u32,
}

/// The generator. See the module docs.
pub struct PoseGenerator {
    cfg: GeneratorConfig,
    models: BTreeMap<String, PoseModel>,
    plan: Option<Plan>,
    commands: u64,
    last: String,
    restart: Option<Restart>,
}

/// Where a restarted generator finds its way back: its start marker and the trainer's models.
struct Restart {
    marker: std::path::PathBuf,
    models: std::path::PathBuf,
    tasks: Vec<String>,
}

/// The start marker's file name in the generator's state directory (it also holds the id and
/// task of the last plan accepted).
pub const START_MARKER: &str = "started.json";

/// How the `PLAN_STATUS` FAILED message of a plan lost in a restart begins.
pub const LOST_IN_RESTART: &str = "lost: the generator restarted during this plan";

crate::node_input! {
    /// What the generator receives.
    pub enum GeneratorInput {
        /// A trained model.
        PoseModel(cdsp::PoseModel) = reg::POSE_MODEL,
        /// Start a plan.
        PlanRequest(cdsp::PlanRequest) = reg::PLAN_REQUEST,
        /// The measured gripper pose: one command per state.
        EndpointState(cdsp::EndpointState) = reg::ENDPOINT_STATE,
    }
}

fn status_msg(
    p: &Plan,
    arm: &str,
    now: i64,
    state: i32,
    pe: f64,
    oe: f64,
    message: String,
) -> cdsp::PlanStatus {
    cdsp::PlanStatus {
        utime: now,
        plan_id: p.id,
        task: p.task.clone(),
        arm: arm.into(),
        state,
        position_error: pe,
        orientation_error: oe,
        message,
    }
}

impl PoseGenerator {
    /// A generator with no models yet.
    pub fn new(cfg: GeneratorConfig) -> Self {
        Self { cfg, models: BTreeMap::new(), plan: None, commands: 0, last: String::new(), restart: None }
    }

    /// Marks its start in `state` ([`START_MARKER`]); started again with the marker there (a
    /// restart within the session), it loads the models of `tasks` persisted in `models`.
    pub fn with_restart(
        mut self,
        state: &std::path::Path,
        models: &std::path::Path,
        tasks: &[String],
    ) -> Self {
        self.restart =
            Some(Restart { marker: state.join(START_MARKER), models: models.into(), tasks: tasks.to_vec() });
        self
    }

    /// Records the plan accepted last in the start marker (nothing without one).
    fn mark_plan(&self, ctx: &mut Context<'_>, id: i64, task: &str) -> Result<(), NodeError> {
        let Some(r) = &self.restart else { return Ok(()) };
        let v = serde_json::json!({ "plan_id": id, "task": task, "arm": self.cfg.arm });
        ctx.persist(r.marker.clone(), v.to_string().into_bytes())
    }

    fn on_start_or_restart(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let Some(r) = &self.restart else { return Ok(()) };
        if !r.marker.exists() {
            return ctx.persist(r.marker.clone(), b"{}".to_vec());
        }
        let marker: serde_json::Value = serde_json::from_slice(&ctx.load(&r.marker)?).unwrap_or_default();
        if let (Some(id), Some(task)) = (marker["plan_id"].as_i64(), marker["task"].as_str()) {
            let st = cdsp::PlanStatus {
                utime: ctx.now(),
                plan_id: id,
                task: task.into(),
                arm: self.cfg.arm.clone(),
                state: cdsp::PlanStatus::FAILED,
                message: format!("{LOST_IN_RESTART} (if it was still running)"),
                ..Default::default()
            };
            ctx.publish(&reg::PLAN_STATUS, &st)?;
        }
        let mut loaded = Vec::new();
        for task in r.tasks.clone() {
            let path = crate::names::json_under(&r.models, "task", &task)?;
            if !path.exists() {
                continue;
            }
            let bytes = ctx.load(&path)?;
            let text = String::from_utf8_lossy(&bytes);
            let m = PoseModel::from_json(&path.display().to_string(), &text, &task)?;
            self.models.insert(task.clone(), m);
            loaded.push(task);
        }
        self.last = format!("restarted; models reloaded from disk: {loaded:?}");
        tracing::warn!("{}", self.last);
        Ok(())
    }

    /// Adds a model directly (tests, or models loaded from disk at start).
    pub fn insert_model(&mut self, task: &str, m: PoseModel) {
        self.models.insert(task.to_owned(), m);
    }

    /// Answers a plan request it cannot run with FAILED and why; the why is the handler's error.
    fn fail_request(
        &self,
        ctx: &mut Context<'_>,
        r: &cdsp::PlanRequest,
        why: NodeError,
    ) -> Result<(), NodeError> {
        let p = cdsp::PlanStatus {
            utime: ctx.now(),
            plan_id: r.plan_id,
            task: r.task.clone(),
            arm: r.arm.clone(),
            state: cdsp::PlanStatus::FAILED,
            message: why.to_string(),
            ..Default::default()
        };
        ctx.publish(&reg::PLAN_STATUS, &p)?;
        Err(why)
    }

    fn on_plan_request(&mut self, ctx: &mut Context<'_>, r: cdsp::PlanRequest) -> Result<(), NodeError> {
        if r.arm != self.cfg.arm {
            let why = NodeError::rejected(
                format!("plan for arm {:?}", r.arm),
                format!("this generator drives the {} arm", self.cfg.arm),
            );
            return self.fail_request(ctx, &r, why);
        }
        if let Err(e) = crate::names::check_name("task", &r.task) {
            return self.fail_request(ctx, &r, e);
        }
        if !self.models.contains_key(&r.task) {
            let known: Vec<&String> = self.models.keys().collect();
            let why = NodeError::rejected(
                format!("plan {}", r.plan_id),
                format!("no model for task {:?} (models: {known:?}); train it first", r.task),
            );
            return self.fail_request(ctx, &r, why);
        }
        let goal = vec3("goal position", &r.goal_position)
            .and_then(|p| quat("goal orientation", &r.goal_orientation).map(|q| (p, q)));
        let (goal_p, goal_q) = match goal {
            Ok(g) => g,
            Err(e) => return self.fail_request(ctx, &r, e),
        };
        let start = if r.has_start {
            match vec3("start position", &r.start_position)
                .and_then(|p| quat("start orientation", &r.start_orientation).map(|q| (p, q)))
            {
                Ok((p, q)) => Some((p, Quat::from_nalgebra(&q))),
                Err(e) => return self.fail_request(ctx, &r, e),
            }
        } else {
            None
        };
        if self.plan.as_ref().is_none_or(|p| p.id != r.plan_id) {
            self.mark_plan(ctx, r.plan_id, &r.task)?;
        }
        // A new goal mid-motion keeps the current angular velocity: the motion stays smooth.
        let (omega, reference) =
            self.plan.as_ref().map_or((Vector3::zeros(), None), |p| (p.omega, p.reference));
        self.plan = Some(Plan {
            id: r.plan_id,
            task: r.task,
            goal_p,
            goal_q: Quat::from_nalgebra(&goal_q),
            start,
            omega,
            reference,
            t0: None,
            last_t: None,
            settled: 0,
        });
        Ok(())
    }

    fn on_endpoint(&mut self, ctx: &mut Context<'_>, es: cdsp::EndpointState) -> Result<(), NodeError> {
        if es.arm != self.cfg.arm {
            return Ok(());
        }
        let Some(plan) = self.plan.as_mut() else { return Ok(()) };
        let model = self
            .models
            .get(&plan.task)
            .ok_or_else(|| NodeError::rejected(format!("plan {}", plan.id), "its model disappeared"))?;
        let now = ctx.now();
        let x = vec3("measured position", &es.position)?;
        let mut q = Quat::from_nalgebra(&quat("measured orientation", &es.orientation)?);
        if q.dot(&plan.goal_q) < 0.0 {
            q = q.scale(-1.0);
        }
        // The reference: the plan's start if it gave one, else where the arm is; restarted from
        // the arm when the two are farther apart than `resync`.
        let (mut xr, mut qr) = match (plan.start.take(), plan.reference) {
            (Some(start), _) => start,
            (None, Some((xr, qr)))
                if (xr - x).norm() <= self.cfg.resync.0
                    && lq::angle_between(&qr, &q) <= self.cfg.resync.1 =>
            {
                (xr, qr)
            }
            (None, _) => (x, q),
        };
        if qr.dot(&plan.goal_q) < 0.0 {
            qr = qr.scale(-1.0);
        }
        let t0 = *plan.t0.get_or_insert(now);
        let dt_state = plan.last_t.map_or(0.01, |t| ((now - t) as f64 * 1e-6).clamp(1e-4, 0.1));
        plan.last_t = Some(now);
        let pe = (x - plan.goal_p).norm();
        let oe = lq::angle_between(&q, &plan.goal_q);
        let arm = self.cfg.arm.clone();
        if pe < self.cfg.tol.0 && oe < self.cfg.tol.1 {
            plan.settled += 1;
        } else {
            plan.settled = 0;
        }
        if plan.settled >= self.cfg.settle_count {
            let p = self.plan.take().expect("plan");
            let msg = format!("converged in {:.2} s", (now - t0) as f64 * 1e-6);
            return ctx.publish(
                &reg::PLAN_STATUS,
                &status_msg(&p, &arm, now, cdsp::PlanStatus::CONVERGED, pe, oe, msg),
            );
        }
        if (now - t0) as f64 * 1e-6 > self.cfg.timeout_s {
            let p = self.plan.take().expect("plan");
            let msg = format!(
                "did not converge within {} s (position error {:.1} mm, orientation error {:.2} deg)",
                self.cfg.timeout_s,
                pe * 1e3,
                oe.to_degrees()
            );
            return ctx.publish(
                &reg::PLAN_STATUS,
                &status_msg(&p, &arm, now, cdsp::PlanStatus::FAILED, pe, oe, msg),
            );
        }
        // Position: the model lives in the demonstrations' frame; translate the goal (step 10).
        let shift = Vector3::new(model.position.goal[0], model.position.goal[1], model.position.goal[2])
            - plan.goal_p;
        let f = |p: &Vector3<f64>| {
            let v = model.position.velocity(&[p.x + shift.x, p.y + shift.y, p.z + shift.z]);
            Vector3::new(v[0], v[1], v[2])
        };
        // RK4 for x, the exact exponential map for q, explicit Euler for ω, on one sub-step `h`.
        let step = |x: &mut Vector3<f64>, q: &mut Quat, w: &mut Vector3<f64>, h: f64| {
            let k1 = f(x);
            let k2 = f(&(*x + k1 * (0.5 * h)));
            let k3 = f(&(*x + k2 * (0.5 * h)));
            let k4 = f(&(*x + k3 * h));
            *x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
            let wd = model.orientation.omega_dot(w, &lq::error(&plan.goal_q, q));
            *q = lq::step(q, w, h);
            *w += wd * h;
        };
        // The reference advances by the state period, then the command looks ahead of it.
        let n = (dt_state / self.cfg.reference_step_s).ceil().max(1.0);
        for _ in 0..n as usize {
            step(&mut xr, &mut qr, &mut plan.omega, dt_state / n);
        }
        plan.reference = Some((xr, qr));
        let h = self.cfg.horizon_s / self.cfg.substeps as f64;
        let (mut xc, mut qc, mut w) = (xr, qr, plan.omega);
        for _ in 0..self.cfg.substeps {
            step(&mut xc, &mut qc, &mut w, h);
        }
        // Bound the step (the dynamics are fast far from the data; the arm is not).
        let d = xc - x;
        if d.norm() > self.cfg.max_step.0 {
            xc = x + d * (self.cfg.max_step.0 / d.norm());
        }
        let ang = lq::angle_between(&qc, &q);
        if ang > self.cfg.max_step.1 {
            let e = lq::error(&qc, &q);
            qc = lq::exp(&(e * (self.cfg.max_step.1 / ang))) * q;
        }
        let qn = qc.normalized().unwrap_or(q);
        let v = f(&xr);
        let cmd = cdsp::PoseCommand {
            utime: now,
            source_utime: es.utime,
            arm: arm.clone(),
            plan_id: plan.id,
            position: [xc.x, xc.y, xc.z],
            orientation: qn.to_array(),
            linear_velocity: [v.x, v.y, v.z],
            angular_velocity: [plan.omega.x, plan.omega.y, plan.omega.z],
        };
        ctx.publish(&reg::POSE_COMMAND, &cmd)?;
        self.commands += 1;
        Ok(())
    }
}

impl Node for PoseGenerator {
    type Input = GeneratorInput;
    fn name(&self) -> &str {
        reg::LabNode::PoseGenerator.name()
    }
    fn config(&self) -> Option<serde_json::Value> {
        serde_json::to_value(&self.cfg).ok()
    }
    fn status(&self) -> String {
        let plan = self.plan.as_ref().map_or("idle".to_string(), |p| format!("plan {} ({})", p.id, p.task));
        format!(
            "{plan}; models {:?}; commands {}; {}",
            self.models.keys().collect::<Vec<_>>(),
            self.commands,
            self.last
        )
    }
    fn on_start(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        self.on_start_or_restart(ctx)
    }
    fn on_message(&mut self, ctx: &mut Context<'_>, input: GeneratorInput) -> Result<(), NodeError> {
        match input {
            GeneratorInput::EndpointState(es) => self.on_endpoint(ctx, es),
            GeneratorInput::PlanRequest(r) => self.on_plan_request(ctx, r),
            GeneratorInput::PoseModel(m) => {
                crate::names::check_name("task", &m.task)?;
                // A model of another task is refused (the file names its task); the model this
                // task already has stays.
                let model =
                    PoseModel::from_json(&format!("POSE_MODEL for {}", m.task), &m.model_json, &m.task)?;
                self.last = format!(
                    "model for {} ({})",
                    m.task,
                    &m.certificate.content_hash[..12.min(m.certificate.content_hash.len())]
                );
                self.models.insert(m.task, model);
                Ok(())
            }
        }
    }
}
