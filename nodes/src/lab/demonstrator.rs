//! The simulated demonstrator: stands in for the person in the lab, and runs the session.
//!
//! For each task it gives `demos_per_task` kinesthetic demonstrations (moves the arm to a varied
//! start with joint commands, starts the recording, pulls the gripper in teaching mode along a
//! human-like path from [`super::tasks::demo_path`], stops the recording), asks the trainer for a
//! model, then runs `trials` trials as in the paper: each from a random initial pose to a random
//! reachable target pose, asked of the pose-dynamics generator. It measures every trial itself
//! from the driver's state (final errors, time, joint-limit hits) and, at the end, writes the
//! session report and ends the session (`SESSION_END`). Every random choice comes from the
//! executor-seeded RNG, so a session is reproducible.
//!
//! What a node's restart costs is made good here (none of it happens in a session without one):
//! a demonstration whose recording never came back as a `DEMONSTRATION` (the demo logger died
//! during it) is recorded again, from the same start along the same path, before the task is
//! trained, or, if it was the last one, after, and the task trained again; a trial whose plan
//! the generator lost in a restart (its `PLAN_STATUS` FAILED begins
//! [`super::generator::LOST_IN_RESTART`]) is repeated from its start. (A trainer's restart costs
//! the demonstrator nothing: the trainer answers what it had accepted from its journal.) The
//! report counts each (`restart_costs`).

use super::driver::NEUTRAL;
use super::registry as reg;
use super::tasks::{self, Task};
use crate::runtime::{Channel, Context, Node, TimerId};
use crate::NodeError;
use lcmtypes::cdsp;
use lcmtypes::LcmMessage;
use nalgebra::Vector3;
use robot::{
    Arm, ArmModel, AttemptBudget, Baxter, FollowOptions, FollowOutcome, Follower, IkOptions, IkTarget,
    JointVector, Pose,
};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::PathBuf;

/// Session settings (built from the session spec; what the demonstrator publishes as its
/// configuration).
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SessionConfig {
    /// Tasks, by name.
    pub tasks: Vec<String>,
    /// Demonstrations per task (the paper: 6).
    pub demos_per_task: usize,
    /// Trials per task (the paper: 50).
    pub trials: usize,
    /// Success: final position error (m) and orientation error (rad).
    pub success_tol: (f64, f64),
    /// A trial fails if it has not converged after this long (s).
    pub trial_timeout_s: f64,
    /// Where the report goes (None: not written).
    pub report: Option<PathBuf>,
    /// Reactivity: push the arm (joint displacement, rad) this long into every trial (s).
    pub push: Option<(f64, JointVector)>,
    /// Reactivity: move the goal by this offset (m) this long into every trial (s).
    pub goal_change: Option<(f64, [f64; 3])>,
    /// The seed the session was started with (recorded in the report).
    pub seed: u64,
    /// Block assembly's goal yaw (rad) if not the task's own ([`tasks::BLOCK_GOAL_YAW`]), e.g.
    /// the earlier +π/2 ([`tasks::BLOCK_GOAL_YAW_EARLIER`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub block_goal_yaw: Option<f64>,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            tasks: tasks::all().iter().map(|t| t.name.to_string()).collect(),
            demos_per_task: 6,
            trials: 50,
            success_tol: (3.5e-3, 2f64.to_radians()),
            trial_timeout_s: 40.0,
            report: None,
            push: None,
            goal_change: None,
            seed: 1,
            block_goal_yaw: None,
        }
    }
}

/// One trial's outcome.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TrialResult {
    pub trial: usize,
    pub success: bool,
    pub final_pos_err_mm: f64,
    pub final_ori_err_deg: f64,
    pub time_to_converge_s: f64,
    pub joint_limit_hit: bool,
    /// The largest detour (mm): how far the gripper got from the target again after its closest
    /// approach so far. Near 0 for a direct motion; tens of cm when the arm swung through the
    /// workspace (an IK branch switch).
    pub max_detour_mm: f64,
    /// How many of the driver's states during the trial said a pose command was out of reach on
    /// the arm's IK branch (`ENDPOINT_STATE.out_of_reach`: the arm went to the closest reachable
    /// pose instead). 0 when every command was reached or approached.
    pub out_of_reach_states: usize,
    /// Empty on success; otherwise why it failed.
    pub reason: String,
    pub start: [f64; 7],
    pub target: [f64; 7],
}

/// Per-task results.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TaskReport {
    pub name: String,
    pub demos: usize,
    pub model_hash: String,
    pub training_message: String,
    pub results: Vec<TrialResult>,
}

enum Step {
    MoveTo {
        target: JointVector,
        deadline: i64,
        started: bool,
    },
    Demo {
        task: usize,
        id: i64,
        path: Vec<(f64, Pose)>,
        t0: Option<i64>,
    },
    Settle {
        until: i64,
        then_stop: Option<(usize, i64)>,
    },
    Train {
        task: usize,
        sent: bool,
        deadline: i64,
        /// 0, then 1, 2, … when the task is trained again after re-recorded demonstrations.
        attempt: i64,
    },
    Trial {
        task: usize,
        idx: usize,
        target: Pose,
        /// What a repetition starts from.
        planned: Box<Planned>,
        start: Pose,
        t0: Option<i64>,
        limit_hit: bool,
        pushed: bool,
        moved: bool,
        closest: f64,
        detour: f64,
        out_of_reach: usize,
    },
    Finish,
}

/// The demonstrator / session runner. See the module docs.
pub struct Demonstrator {
    cfg: SessionConfig,
    tasks: Vec<Task>,
    model: ArmModel,
    steps: VecDeque<Step>,
    planned: bool,
    q: Option<JointVector>,
    pose: Option<Pose>,
    clamped: bool,
    out_of_reach: usize,
    reports: Vec<TaskReport>,
    next_plan_id: i64,
    plan_status: Option<cdsp::PlanStatus>,
    train_status: Option<cdsp::TrainStatus>,
    /// The recordings it started (task, demo id), and those of them announced: a demonstration
    /// counts once, and only one it recorded (anyone may send `DEMONSTRATION`s).
    demos_started: BTreeSet<(String, i64)>,
    demos_received: BTreeSet<(String, i64)>,
    done: bool,
    note: String,
    /// Each demonstration's start joints and path, to record it again.
    demo_plans: BTreeMap<(usize, i64), DemoPlan>,
    /// Recordings stopped and when, until their `DEMONSTRATION` arrives.
    stopped: Vec<(usize, i64, i64)>,
    /// How often each demonstration was recorded.
    recordings: BTreeMap<(usize, i64), u32>,
    /// The generator lost the current trial's plan in a restart.
    generator_restarted: bool,
    costs: RestartCosts,
}

/// A demonstration as planned: the start joints and the hand's path.
type DemoPlan = (JointVector, Vec<(f64, Pose)>);

/// A trial as planned: its target (a goal change moves the step's), its start joints, and how
/// often it was repeated.
#[derive(Debug, Clone, Copy)]
struct Planned {
    target: Pose,
    q: JointVector,
    repeats: u32,
}

/// What restarts of other nodes cost the session (all zero without one).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct RestartCosts {
    /// Demonstrations recorded again (their recording was lost).
    pub re_recorded_demonstrations: u64,
    /// Trials repeated (the generator lost their plan).
    pub repeated_trials: u64,
    /// Trainings asked for again after re-recorded demonstrations.
    pub retrainings: u64,
}

impl RestartCosts {
    fn any(&self) -> bool {
        *self != Self::default()
    }
}

/// A demonstration stopped this long ago (µs of session time) that has not come back was lost.
pub const DEMO_GRACE_US: i64 = 1_000_000;
/// Recordings of one demonstration, and runs of one trial, at most.
pub const MAX_ATTEMPTS: u32 = 3;

const TICK: TimerId = 0;
const TICK_US: i64 = 10_000;
/// A deadline that never comes.
const FAR: i64 = i64::MAX / 4;

/// The id of a task's training request (the task's number from 1; a re-training adds 1000 per
/// attempt, so a late answer to an earlier attempt is not taken for the current one).
fn request_id(task: usize, attempt: i64) -> i64 {
    task as i64 + 1 + 1000 * attempt
}

impl Step {
    /// A trial not yet started.
    fn trial(task: usize, idx: usize, target: Pose, start: Pose, q: JointVector, repeats: u32) -> Self {
        Step::Trial {
            task,
            idx,
            target,
            planned: Box::new(Planned { target, q, repeats }),
            start,
            t0: None,
            limit_hit: false,
            pushed: false,
            moved: false,
            closest: f64::INFINITY,
            detour: 0.0,
            out_of_reach: 0,
        }
    }
}

crate::node_input! {
    /// What the demonstrator receives.
    pub enum DemonstratorInput {
        /// The arm's joints (where a move to a start stands; limit hits).
        JointState(cdsp::JointState) = reg::JOINT_STATE,
        /// The gripper pose (trial errors, detours).
        EndpointState(cdsp::EndpointState) = reg::ENDPOINT_STATE,
        /// Training answers.
        TrainStatus(cdsp::TrainStatus) = reg::TRAIN_STATUS,
        /// Plan answers.
        PlanStatus(cdsp::PlanStatus) = reg::PLAN_STATUS,
        /// Saved demonstrations (counted in the report).
        Demonstration(cdsp::Demonstration) = reg::DEMONSTRATION,
    }
}

fn pose7(p: &Pose) -> [f64; 7] {
    let q = p.wxyz();
    [p.position.x, p.position.y, p.position.z, q[0], q[1], q[2], q[3]]
}

impl Demonstrator {
    /// A demonstrator for `cfg` (unknown task names are an error listing the known ones).
    pub fn new(cfg: SessionConfig) -> Result<Self, NodeError> {
        let mut ts = Vec::new();
        for n in &cfg.tasks {
            let task = tasks::by_name(n).ok_or_else(|| {
                NodeError::rejected(format!("task {n:?}"), format!("unknown; tasks are: {}", tasks::names()))
            })?;
            ts.push(match cfg.block_goal_yaw {
                Some(yaw) if task.name == "block-assembly" => {
                    if !yaw.is_finite() {
                        return Err(NodeError::rejected(
                            "block_goal_yaw",
                            format!("{yaw}: not a number of radians"),
                        ));
                    }
                    tasks::block_assembly(yaw)
                }
                _ => task,
            });
        }
        let model = Baxter::new()?.arm(Arm::Left).clone();
        let reports = ts
            .iter()
            .map(|t| TaskReport {
                name: t.name.into(),
                demos: 0,
                model_hash: String::new(),
                training_message: String::new(),
                results: vec![],
            })
            .collect();
        Ok(Self {
            cfg,
            tasks: ts,
            model,
            steps: VecDeque::new(),
            planned: false,
            q: None,
            pose: None,
            clamped: false,
            out_of_reach: 0,
            reports,
            next_plan_id: 1,
            plan_status: None,
            train_status: None,
            demos_started: BTreeSet::new(),
            demos_received: BTreeSet::new(),
            done: false,
            note: String::new(),
            demo_plans: BTreeMap::new(),
            stopped: Vec::new(),
            recordings: BTreeMap::new(),
            generator_restarted: false,
            costs: RestartCosts::default(),
        })
    }

    /// Per-task reports so far.
    pub fn reports(&self) -> &[TaskReport] {
        &self.reports
    }
    /// What restarts of other nodes cost so far.
    pub fn restart_costs(&self) -> RestartCosts {
        self.costs
    }
    /// Whether the session is over.
    pub fn done(&self) -> bool {
        self.done
    }

    fn ik(&self, p: &Pose, seed: Option<&JointVector>) -> Option<JointVector> {
        self.model
            .ik_global(
                &IkTarget::Pose(*p),
                seed.map(|s| &s[..]),
                &mut AttemptBudget::new(60),
                &IkOptions { limit_margin: 0.05, ..IkOptions::default() },
            )
            .ok()
            .map(|s| s.q)
    }

    /// Whether the driver's follower, streamed the straight path (position lerp, rotation slerp,
    /// smooth-step in 5 s at 100 Hz, then 2 s holding) from the configuration `q0` at `from` to
    /// `to`, ends at `to`: a check that `to` is in reach on `q0`'s IK branch.
    fn reaches(&self, q0: &JointVector, from: &Pose, to: &Pose) -> bool {
        const STEPS: usize = 500;
        const HOLD: usize = 200;
        let Ok(mut follower) = Follower::new(self.model.clone(), FollowOptions::default()) else {
            return false;
        };
        let mut q = *q0;
        for k in 1..=STEPS + HOLD {
            let s = k.min(STEPS) as f64 / STEPS as f64;
            let s = s * s * (3.0 - 2.0 * s);
            let p = Pose {
                position: from.position + (to.position - from.position) * s,
                orientation: from.orientation.slerp(&to.orientation, s),
            };
            let Ok(step) = follower.follow(&q, &IkTarget::Pose(p), 0.01) else { return false };
            q = step.q;
            if k >= STEPS && step.outcome == FollowOutcome::Reached {
                return true;
            }
        }
        false
    }

    /// A random pose around `center` that the arm can reach (IK from the neutral pose).
    fn reachable(&self, ctx: &mut Context<'_>, center: &Pose, spread: (f64, f64)) -> (Pose, JointVector) {
        for _ in 0..50 {
            let p = tasks::jitter(center, spread.0, spread.1, ctx.rng());
            if let Some(q) = self.ik(&p, Some(&NEUTRAL)) {
                return (p, q);
            }
        }
        let q = self.ik(center, Some(&NEUTRAL)).unwrap_or(NEUTRAL);
        (*center, q)
    }

    fn plan_session(&mut self, ctx: &mut Context<'_>) {
        let far = i64::MAX / 4;
        for (ti, task) in self.tasks.clone().iter().enumerate() {
            for d in 0..self.cfg.demos_per_task {
                let (start, q) = self.reachable(ctx, &task.start, task.start_spread);
                self.steps.push_back(Step::MoveTo { target: q, deadline: far, started: false });
                let path = tasks::demo_path(task, &start, ctx.rng(), 0.01);
                self.demo_plans.insert((ti, d as i64 + 1), (q, path.clone()));
                self.steps.push_back(Step::Demo { task: ti, id: d as i64 + 1, path, t0: None });
                self.steps.push_back(Step::Settle { until: 0, then_stop: Some((ti, d as i64 + 1)) });
            }
            self.steps.push_back(Step::Train { task: ti, sent: false, deadline: far, attempt: 0 });
            for j in 0..self.cfg.trials {
                let (start, q) =
                    self.reachable(ctx, &task.start, (task.start_spread.0 * 1.5, task.start_spread.1 * 1.5));
                let (target, q_target) = self.reachable(ctx, &task.goal, task.target_spread);
                // The arm is put at the start on a branch on which the target is in reach: the
                // joint-space move (arm stopped) is the one place a branch may be chosen, and the
                // driver then, rightly, never swings over to another one. The start solved from
                // the neutral pose is kept if the follower, streamed the straight path from it,
                // reaches the target ([`Self::reaches`]); else the start solved from the target's
                // own solution if that one does.
                let from_target = self.ik(&start, Some(&q_target));
                let q = [Some(q), from_target]
                    .into_iter()
                    .flatten()
                    .find(|c| self.reaches(c, &start, &target))
                    .unwrap_or(q);
                self.steps.push_back(Step::MoveTo { target: q, deadline: far, started: false });
                self.steps.push_back(Step::trial(ti, j, target, start, q, 0));
            }
        }
        self.steps.push_back(Step::Finish);
    }

    fn publish<M: LcmMessage>(ctx: &mut Context<'_>, channel: &Channel<M>, m: &M) -> Result<(), NodeError> {
        ctx.publish(channel, m)
    }

    fn guide(ctx: &mut Context<'_>, active: bool, p: &Pose) -> Result<(), NodeError> {
        let g = cdsp::TeachGuide {
            utime: ctx.now(),
            arm: "left".into(),
            active,
            position: p.xyz(),
            orientation: p.wxyz(),
            stiffness: 6.0,
        };
        Self::publish(ctx, &reg::TEACH_GUIDE, &g)
    }

    fn control(ctx: &mut Context<'_>, task: &str, action: i32, id: i64) -> Result<(), NodeError> {
        let c = cdsp::DemoControl {
            utime: ctx.now(),
            task: task.into(),
            arm: "left".into(),
            action,
            demo_id: id,
        };
        Self::publish(ctx, &reg::DEMO_CONTROL, &c)
    }

    fn plan_request(ctx: &mut Context<'_>, id: i64, task: &str, goal: &Pose) -> Result<(), NodeError> {
        let r = cdsp::PlanRequest {
            utime: ctx.now(),
            plan_id: id,
            task: task.into(),
            arm: "left".into(),
            goal_position: goal.xyz(),
            goal_orientation: goal.wxyz(),
            has_start: false,
            ..Default::default()
        };
        Self::publish(ctx, &reg::PLAN_REQUEST, &r)
    }

    fn write_report(&self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let Some(path) = &self.cfg.report else { return Ok(()) };
        let mut v = serde_json::json!({ "seed": self.cfg.seed, "tasks": self.reports });
        if self.costs.any() {
            v["restart_costs"] = serde_json::json!(self.costs);
        }
        let text = serde_json::to_string_pretty(&v)
            .map_err(|e| NodeError::rejected("the session report", e.to_string()))?;
        ctx.persist(path.clone(), text.into_bytes())
    }

    /// The demonstrations of `task` stopped at least `grace` µs before `now` that have not come
    /// back.
    fn lost_demos(&self, task: usize, grace: i64, now: i64) -> Vec<i64> {
        let name = self.tasks[task].name;
        self.stopped
            .iter()
            .filter(|&&(t, id, at)| {
                t == task
                    && at.saturating_add(grace) <= now
                    && !self.demos_received.contains(&(name.to_string(), id))
            })
            .map(|&(_, id, _)| id)
            .collect()
    }

    /// Puts the recordings of `ids` of `task` in front of the script, as first planned (start
    /// joints and path); a demonstration recorded [`MAX_ATTEMPTS`] times is given up.
    fn re_record(&mut self, task: usize, ids: &[i64]) {
        for &id in ids.iter().rev() {
            self.stopped.retain(|&(t, i, _)| (t, i) != (task, id));
            let name = self.tasks[task].name;
            if self.recordings.get(&(task, id)).copied().unwrap_or(0) >= MAX_ATTEMPTS {
                self.note = format!("demo {id} of {name} lost {MAX_ATTEMPTS} times: given up");
                tracing::warn!("{}", self.note);
                continue;
            }
            let Some((q, path)) = self.demo_plans.get(&(task, id)).cloned() else { continue };
            self.steps.push_front(Step::Settle { until: 0, then_stop: Some((task, id)) });
            self.steps.push_front(Step::Demo { task, id, path, t0: None });
            self.steps.push_front(Step::MoveTo { target: q, deadline: FAR, started: false });
            self.costs.re_recorded_demonstrations += 1;
            self.note = format!("demo {id} of {} lost: recording it again", self.tasks[task].name);
            tracing::warn!("{}", self.note);
        }
    }

    /// What another node's restart costs, made good before the script goes on: lost recordings
    /// recorded again (and the task trained again), a trial repeated.
    /// Returns true when it changed the script (the new front step starts at the next tick).
    fn make_good(&mut self, ctx: &mut Context<'_>) -> Result<bool, NodeError> {
        let now = ctx.now();
        match self.steps.front() {
            Some(&Step::Train { task, sent: false, .. }) => {
                let lost = self.lost_demos(task, DEMO_GRACE_US, now);
                if !lost.is_empty() {
                    self.re_record(task, &lost);
                    return Ok(true);
                }
            }
            Some(&Step::Train { task, sent: true, attempt, .. }) => {
                let answered = self.train_status.as_ref().is_some_and(|s| {
                    s.state == cdsp::TrainStatus::DONE || s.state == cdsp::TrainStatus::FAILED
                });
                let lost = self.lost_demos(task, 0, now);
                if answered && !lost.is_empty() {
                    self.steps.pop_front();
                    self.steps.push_front(Step::Train {
                        task,
                        sent: false,
                        deadline: FAR,
                        attempt: attempt + 1,
                    });
                    self.re_record(task, &lost);
                    self.costs.retrainings += 1;
                    return Ok(true);
                }
            }
            Some(Step::Trial { task, idx, planned, start, t0: Some(_), .. })
                if std::mem::take(&mut self.generator_restarted) && planned.repeats + 1 < MAX_ATTEMPTS =>
            {
                let (task, idx, start) = (*task, *idx, *start);
                let Planned { target, q, repeats: n } = **planned;
                self.steps.pop_front();
                self.steps.push_front(Step::trial(task, idx, target, start, q, n + 1));
                self.steps.push_front(Step::MoveTo { target: q, deadline: FAR, started: false });
                self.costs.repeated_trials += 1;
                self.note =
                    format!("trial {idx} of {} repeated: the generator restarted", self.tasks[task].name);
                tracing::warn!("{}", self.note);
                return Ok(true);
            }
            _ => {}
        }
        Ok(false)
    }

    fn train_request(&self, now: i64, task: usize, attempt: i64) -> cdsp::TrainRequest {
        cdsp::TrainRequest {
            utime: now,
            request_id: request_id(task, attempt),
            task: self.tasks[task].name.into(),
            seed: self.cfg.seed as i64,
            ..Default::default()
        }
    }

    /// Advances the script by one tick; returns true when the current step finished.
    fn run_step(&mut self, ctx: &mut Context<'_>) -> Result<bool, NodeError> {
        let now = ctx.now();
        let (Some(q), Some(pose)) = (self.q, self.pose) else { return Ok(false) };
        if self.make_good(ctx)? {
            return Ok(false);
        }
        let Some(step) = self.steps.front_mut() else { return Ok(false) };
        match step {
            Step::MoveTo { target, deadline, started } => {
                if !*started {
                    *started = true;
                    *deadline = now + 20_000_000;
                    Self::guide(ctx, false, &pose)?;
                }
                let err = q.iter().zip(target.iter()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
                if err < 0.008726646 * 0.5 || now > *deadline {
                    if now > *deadline {
                        self.note = format!("move to start timed out ({:.2} deg off)", err.to_degrees());
                    }
                    return Ok(true);
                }
                let c = cdsp::JointCommand {
                    utime: now,
                    arm: "left".into(),
                    mode: cdsp::JointCommand::POSITION,
                    num_joints: 7,
                    names: Arm::Left.joint_names().to_vec(),
                    command: target.to_vec(),
                    speed_ratio: 0.8,
                };
                Self::publish(ctx, &reg::JOINT_COMMAND, &c)?;
                Ok(false)
            }
            Step::Demo { task, id, path, t0 } => {
                let name = self.tasks[*task].name;
                let t0 = match *t0 {
                    Some(t) => t,
                    None => {
                        Self::control(ctx, name, cdsp::DemoControl::START, *id)?;
                        self.demos_started.insert((name.to_string(), *id));
                        *t0.insert(now)
                    }
                };
                let t = (now - t0) as f64 * 1e-6;
                let k = ((t / 0.01).round() as usize).min(path.len() - 1);
                Self::guide(ctx, true, &path[k].1)?;
                Ok(k + 1 >= path.len())
            }
            Step::Settle { until, then_stop } => {
                if *until == 0 {
                    *until = now + 1_000_000;
                }
                if let Some((ti, _)) = then_stop {
                    let goal = self.tasks[*ti].goal;
                    Self::guide(ctx, true, &goal)?;
                }
                if now >= *until {
                    if let Some((ti, id)) = then_stop.take() {
                        self.stopped.push((ti, id, now));
                        *self.recordings.entry((ti, id)).or_default() += 1;
                        Self::control(ctx, self.tasks[ti].name, cdsp::DemoControl::STOP, id)?;
                        Self::guide(ctx, false, &pose)?;
                    }
                    return Ok(true);
                }
                Ok(false)
            }
            Step::Train { task, sent, deadline, attempt } => {
                let name = self.tasks[*task].name;
                if !*sent {
                    *sent = true;
                    *deadline = now + 600_000_000;
                    self.train_status = None;
                    let (task, attempt) = (*task, *attempt);
                    let r = self.train_request(now, task, attempt);
                    Self::publish(ctx, &reg::TRAIN_REQUEST, &r)?;
                    return Ok(false);
                }
                let rep = &mut self.reports[*task];
                match &self.train_status {
                    Some(s) if s.task == name && s.state == cdsp::TrainStatus::DONE => {
                        rep.model_hash = s.model_hash.clone();
                        rep.training_message = s.message.clone();
                        Ok(true)
                    }
                    Some(s) if s.task == name && s.state == cdsp::TrainStatus::FAILED => {
                        rep.training_message = s.message.clone();
                        // Without a model every trial of this task fails: say so and skip them.
                        let ti = *task;
                        let msg = format!("training failed: {}", s.message);
                        self.steps.pop_front();
                        while let Some(Step::MoveTo { .. }) | Some(Step::Trial { .. }) = self.steps.front() {
                            if let Some(Step::Trial { idx, target, start, .. }) = self.steps.pop_front() {
                                self.reports[ti].results.push(TrialResult {
                                    trial: idx,
                                    success: false,
                                    final_pos_err_mm: f64::NAN,
                                    final_ori_err_deg: f64::NAN,
                                    time_to_converge_s: f64::NAN,
                                    joint_limit_hit: false,
                                    max_detour_mm: f64::NAN,
                                    out_of_reach_states: 0,
                                    reason: msg.clone(),
                                    start: pose7(&start),
                                    target: pose7(&target),
                                });
                            }
                        }
                        self.steps.push_front(Step::Settle { until: 0, then_stop: None });
                        Ok(true)
                    }
                    _ => Ok(now > *deadline),
                }
            }
            Step::Trial {
                task,
                idx,
                target,
                start,
                t0,
                planned: _,
                limit_hit,
                pushed,
                moved,
                closest,
                detour,
                out_of_reach,
            } => {
                let name = self.tasks[*task].name;
                let t0v = match *t0 {
                    Some(t) => t,
                    None => {
                        self.plan_status = None;
                        self.generator_restarted = false;
                        self.next_plan_id += 1;
                        Self::plan_request(ctx, self.next_plan_id, name, target)?;
                        self.clamped = false;
                        self.out_of_reach = 0;
                        *t0.insert(now)
                    }
                };
                *limit_hit |= self.clamped;
                self.clamped = false;
                *out_of_reach += std::mem::take(&mut self.out_of_reach);
                let t = (now - t0v) as f64 * 1e-6;
                if let Some((at, delta)) = self.cfg.push {
                    if !*pushed && t >= at {
                        *pushed = true;
                        let c = cdsp::JointCommand {
                            utime: now,
                            arm: "left".into(),
                            mode: 0,
                            num_joints: 7,
                            names: Arm::Left.joint_names().to_vec(),
                            command: delta.to_vec(),
                            speed_ratio: 0.0,
                        };
                        Self::publish(ctx, &reg::PERTURB, &c)?;
                    }
                }
                if let Some((at, off)) = self.cfg.goal_change {
                    if !*moved && t >= at {
                        *moved = true;
                        target.position += Vector3::from(off);
                        // A new goal: detours are measured from the approach to it.
                        *closest = f64::INFINITY;
                        self.plan_status = None;
                        Self::plan_request(ctx, self.next_plan_id, name, target)?;
                    }
                }
                let d = (pose.position - target.position).norm();
                *closest = closest.min(d);
                *detour = detour.max(d - *closest);
                let finished = match &self.plan_status {
                    Some(s) if s.plan_id == self.next_plan_id && s.state == cdsp::PlanStatus::CONVERGED => {
                        Some(String::new())
                    }
                    Some(s) if s.plan_id == self.next_plan_id && s.state == cdsp::PlanStatus::FAILED => {
                        Some(format!("generator: {}", s.message))
                    }
                    _ if t > self.cfg.trial_timeout_s => {
                        Some(format!("no convergence report within {} s", self.cfg.trial_timeout_s))
                    }
                    _ => None,
                };
                let Some(mut reason) = finished else { return Ok(false) };
                let (pe, oe) = pose.distance(target);
                let ok = reason.is_empty()
                    && pe <= self.cfg.success_tol.0
                    && oe <= self.cfg.success_tol.1
                    && !*limit_hit;
                if reason.is_empty() && !ok {
                    reason = if *limit_hit {
                        "joint limit hit".into()
                    } else {
                        format!("final error {:.2} mm / {:.2} deg over tolerance", pe * 1e3, oe.to_degrees())
                    };
                }
                self.reports[*task].results.push(TrialResult {
                    trial: *idx,
                    success: ok,
                    final_pos_err_mm: pe * 1e3,
                    final_ori_err_deg: oe.to_degrees(),
                    time_to_converge_s: t,
                    joint_limit_hit: *limit_hit,
                    max_detour_mm: *detour * 1e3,
                    out_of_reach_states: *out_of_reach,
                    reason,
                    start: pose7(start),
                    target: pose7(target),
                });
                Ok(true)
            }
            Step::Finish => {
                let written = self.write_report(ctx);
                if let Err(e) = &written {
                    self.note = format!("report not written: {e}");
                }
                // The session ends whatever happened to the report (the error is this step's).
                self.done = true;
                Self::publish(ctx, &reg::SESSION_END, &cdsp::SimClock::new(now, 0))?;
                ctx.request_stop();
                written.map(|()| true)
            }
        }
    }
}

impl Node for Demonstrator {
    type Input = DemonstratorInput;
    fn name(&self) -> &str {
        reg::LabNode::Demonstrator.name()
    }
    fn config(&self) -> Option<serde_json::Value> {
        serde_json::to_value(&self.cfg).ok()
    }
    fn timers(&self) -> Vec<(TimerId, i64)> {
        vec![(TICK, TICK_US)]
    }
    fn status(&self) -> String {
        let left = self.steps.len();
        let done: usize = self.reports.iter().map(|r| r.results.len()).sum();
        format!(
            "{left} steps left; {} demos recorded; {done} trials done; {}",
            self.demos_received.len(),
            self.note
        )
    }
    fn on_message(&mut self, _ctx: &mut Context<'_>, input: DemonstratorInput) -> Result<(), NodeError> {
        match input {
            DemonstratorInput::JointState(m) => {
                let q = <JointVector>::try_from(m.position.as_slice()).map_err(|_| {
                    NodeError::rejected("joint state", format!("{} joint angles, not 7", m.position.len()))
                })?;
                if let Some(x) = q.iter().find(|x| !x.is_finite()) {
                    // The last good angles stay: a NaN must never reach a trial's start or IK.
                    return Err(NodeError::rejected("joint state", format!("joint angle {x} is not finite")));
                }
                self.q = Some(q);
                self.clamped |= m.clamped;
            }
            DemonstratorInput::EndpointState(m) => {
                self.out_of_reach += m.out_of_reach as usize;
                self.pose = Some(Pose::from_slices(&m.position, &m.orientation)?);
            }
            // Only the answers to its own requests: a status of someone else's request (anyone on
            // the group may ask) must not replace the one it waits for.
            DemonstratorInput::TrainStatus(s) => {
                if self.steps.front().is_some_and(|st| {
                    matches!(st, Step::Train { task, attempt, .. } if s.request_id == request_id(*task, *attempt))
                }) {
                    self.train_status = Some(s);
                }
            }

            DemonstratorInput::PlanStatus(s) => {
                let lost = s.state == cdsp::PlanStatus::FAILED
                    && s.message.starts_with(super::generator::LOST_IN_RESTART);
                if lost {
                    if s.plan_id == self.next_plan_id
                        && matches!(self.steps.front(), Some(Step::Trial { t0: Some(_), .. }))
                    {
                        self.generator_restarted = true;
                    }
                } else if s.state != cdsp::PlanStatus::RUNNING && s.plan_id == self.next_plan_id {
                    self.plan_status = Some(s);
                }
            }
            DemonstratorInput::Demonstration(d) => {
                let key = (d.task.clone(), d.demo_id);
                if !self.demos_started.contains(&key) || !self.demos_received.insert(key) {
                    return Ok(());
                }
                if let Some(i) = self.tasks.iter().position(|t| t.name == d.task) {
                    self.reports[i].demos += 1;
                }
            }
        }
        Ok(())
    }
    fn on_timer(&mut self, ctx: &mut Context<'_>, _id: TimerId) -> Result<(), NodeError> {
        if self.done {
            return Ok(());
        }
        if !self.planned {
            self.planned = true;
            self.plan_session(ctx);
        }
        if self.run_step(ctx)? {
            self.steps.pop_front();
        }
        Ok(())
    }
}

/// Mean of finite values (NaN when none).
fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.filter(|x| x.is_finite()).fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        s / n as f64
    }
}

/// The `report.json` summary of one task (issue 6's schema).
pub fn summarize(t: &TaskReport) -> serde_json::Value {
    let r = &t.results;
    let max = |f: fn(&TrialResult) -> f64| r.iter().map(f).filter(|x| x.is_finite()).fold(f64::NAN, f64::max);
    let failed: Vec<serde_json::Value> = r
        .iter()
        .filter(|x| !x.success)
        .map(|x| serde_json::json!({"trial": x.trial, "reason": x.reason}))
        .collect();
    serde_json::json!({
        "name": t.name,
        "demos": t.demos,
        "trials": r.len(),
        "successes": r.iter().filter(|x| x.success).count(),
        "final_pos_err_mm": {"mean": mean(r.iter().map(|x| x.final_pos_err_mm)), "max": max(|x| x.final_pos_err_mm)},
        "final_ori_err_deg": {"mean": mean(r.iter().map(|x| x.final_ori_err_deg)), "max": max(|x| x.final_ori_err_deg)},
        "mean_time_to_converge_s": mean(r.iter().filter(|x| x.success).map(|x| x.time_to_converge_s)),
        "joint_limit_hits": r.iter().filter(|x| x.joint_limit_hit).count(),
        "max_detour_mm": max(|x| x.max_detour_mm),
        "trials_with_detour_over_50mm": r.iter().filter(|x| x.max_detour_mm > 50.0).count(),
        "trials_out_of_reach": r.iter().filter(|x| x.out_of_reach_states > 0).count(),
        "model_hash": t.model_hash,
        "training": t.training_message,
        "failures": failed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::NodeHost;

    fn joint_state(q: [f64; 7]) -> Vec<u8> {
        crate::lab::joint_state_bytes(0, &q)
    }

    #[test]
    fn a_joint_state_with_a_non_finite_angle_is_refused_and_the_node_goes_on() {
        let mut h = NodeHost::new(Demonstrator::new(SessionConfig::default()).unwrap(), 1);
        h.deliver(0, reg::JOINT_STATE.name(), &joint_state(crate::lab::driver::NEUTRAL));
        assert_eq!(h.stats().errors, 0, "{:?}", h.last_error());
        for (k, bad) in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY].into_iter().enumerate() {
            let mut q = crate::lab::driver::NEUTRAL;
            q[3] = bad;
            h.deliver(10_000 * (k as i64 + 1), reg::JOINT_STATE.name(), &joint_state(q));
            assert_eq!(h.stats().errors, k as u64 + 1);
            let e = h.last_error().unwrap_or_default();
            assert!(e.contains("joint state") && e.contains("not finite"), "{e}");
        }
        // A good state after them is taken again.
        h.deliver(50_000, reg::JOINT_STATE.name(), &joint_state(crate::lab::driver::NEUTRAL));
        assert_eq!(h.stats().errors, 3);
    }
}
