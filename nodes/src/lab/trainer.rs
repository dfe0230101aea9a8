//! The trainer node: learns a task's pose model from its demonstrations.
//!
//! Collects `DEMONSTRATION`s per task (and reloads persisted ones from the dataset directory at
//! start). On a `TRAIN_REQUEST` it answers `TRAIN_STATUS` TRAINING at once, trains on its next
//! tick (position and orientation CDSP models, Algorithm 1 steps 3–8, via `learner::pose`; the
//! position model with the metric search, `Refine::Trajectory`), then persists the model through
//! the executor (`<models>/<task>.json`, [`crate::runtime::persist`]) and, once it is on disk,
//! publishes `POSE_MODEL` and `TRAIN_STATUS` DONE with the model's content hash and its certified
//! orientation settling bound ([`ORIENTATION_SETTLING`]: 5° to 1° within 4 s, required of every
//! model). A model whose certificate fails (its settling bound included), or whose file cannot be
//! written, is never published: the status is FAILED with the reason. Too few demonstrations, an unknown task or a bad request give FAILED with a
//! message; the node keeps running.
//!
//! With a journal ([`Trainer::with_journal`], what the lab's binaries use) an accepted request is
//! on disk before it is answered "queued", and a trainer restarted during a session resumes: it
//! re-reads its demo store and answers every journaled request ([`super::journal`]).

use super::journal::Journal;
use super::registry as reg;
use crate::runtime::{Context, Node, TimerId};
use crate::NodeError;
use lcmtypes::cdsp;
use learner::orientation::Settling;
use learner::pose::{PoseDemo, PoseModel, PoseOptions};
use learner::quat::Quat;
use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};

/// Fewer demonstrations than this cannot be trained on.
pub const MIN_DEMOS: usize = 2;
/// Requests waiting to be trained; one more is answered FAILED "busy".
pub const MAX_QUEUED: usize = 8;
/// Request ids one queued request answers (its own and the duplicates collapsed into it).
pub const MAX_WAITERS: usize = 16;
/// Demonstrations kept per task; more are refused.
pub const MAX_DEMOS_PER_TASK: usize = 64;
/// Tasks with demonstrations; a demonstration of one more task is refused.
pub const MAX_TASKS: usize = 16;

crate::node_input! {
    /// What the trainer receives.
    pub enum TrainerInput {
        /// A finished demonstration.
        Demonstration(cdsp::Demonstration) = reg::DEMONSTRATION,
        /// Train a task.
        TrainRequest(cdsp::TrainRequest) = reg::TRAIN_REQUEST,
    }
}

/// Trainer settings (its table in the session spec, and what it publishes as its configuration).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainerConfig {
    /// Where models are persisted (`DIR/<task>.json`); none: publish only.
    pub models: Option<PathBuf>,
    /// Load the demonstrations already persisted in this dataset directory at start …
    pub dataset: Option<PathBuf>,
    /// … for these tasks.
    pub tasks: Vec<String>,
    /// Where received demonstrations are kept (`DIR/<task>/demo_<id>.json`) until a request
    /// trains on them: the trainer holds only their index in memory. None: in memory (bounded
    /// by [`MAX_TASKS`] × [`MAX_DEMOS_PER_TASK`]).
    pub demo_store: Option<PathBuf>,
}

impl Default for TrainerConfig {
    /// The lab's: models into `models` and received demonstrations into `trainer_demos` (of the
    /// session's output directory), no dataset.
    fn default() -> Self {
        Self {
            models: Some("models".into()),
            dataset: None,
            tasks: Vec::new(),
            demo_store: Some("trainer_demos".into()),
        }
    }
}

impl TrainerConfig {
    /// Checks what the types cannot: task names, and a dataset only with tasks to load from it.
    pub fn check(&self) -> Result<(), NodeError> {
        for t in &self.tasks {
            crate::names::check_name("task", t)?;
        }
        if self.dataset.is_some() && self.tasks.is_empty() {
            return Err(NodeError::rejected(
                "trainer dataset",
                "a dataset directory but no tasks to load from it: name them (--tasks a,b or `tasks` in the spec)",
            ));
        }
        Ok(())
    }
}

/// Where one demonstration the trainer knows is.
enum Stored {
    /// On disk (the demo store, or the dataset it was loaded from at start).
    File(PathBuf),
    /// In memory (a trainer without a demo store).
    Memory(Box<cdsp::Demonstration>),
}

/// A queued request and the ids it answers.
struct Queued {
    req: cdsp::TrainRequest,
    waiters: Vec<i64>,
}

/// The trainer. See the module docs.
pub struct Trainer {
    demos: BTreeMap<String, BTreeMap<i64, Stored>>,
    queue: VecDeque<Queued>,
    cfg: TrainerConfig,
    models_dir: Option<PathBuf>,
    trained: u64,
    failed: u64,
    busy: u64,
    collapsed: u64,
    skipped_files: Vec<String>,
    last: String,
    /// The journal file of accepted requests (None: requests are kept in memory only).
    journal: Option<PathBuf>,
    /// Requests trained again after a restart (in the journal).
    retrained: u64,
    /// A request was answered since the journal was written.
    journal_stale: bool,
}

impl Trainer {
    /// A trainer as `cfg` says, indexing the demonstrations of `cfg.tasks` already in
    /// `cfg.dataset`. A file there that cannot be read is reported (logged, and in the status)
    /// and skipped: the trainer starts with the others.
    pub fn from_config(cfg: TrainerConfig) -> Result<Self, NodeError> {
        cfg.check()?;
        let mut t = Self::new(cfg.models.clone(), Vec::new());
        if let Some(d) = &cfg.dataset {
            for task in &cfg.tasks {
                let loaded = super::demo_logger::load_dir(d, task)?;
                for (path, demo) in loaded.demos {
                    if let Err(e) = t.index(demo, Some(path)) {
                        tracing::warn!("dataset: skipped: {e}");
                        t.skipped_files.push(e.to_string());
                    }
                }
                for e in loaded.skipped {
                    tracing::warn!("dataset: skipped {e}");
                    t.skipped_files.push(e.to_string());
                }
            }
        }
        t.cfg = cfg;
        Ok(t)
    }

    /// A trainer persisting models into `models_dir` (None: publish only), starting with `demos`
    /// (kept in memory, as every demonstration it receives: no demo store).
    pub fn new(models_dir: Option<PathBuf>, demos: Vec<cdsp::Demonstration>) -> Self {
        let mut t = Self {
            demos: BTreeMap::new(),
            queue: VecDeque::new(),
            cfg: TrainerConfig {
                models: models_dir.clone(),
                dataset: None,
                tasks: Vec::new(),
                demo_store: None,
            },
            models_dir,
            trained: 0,
            failed: 0,
            busy: 0,
            collapsed: 0,
            skipped_files: Vec::new(),
            last: String::new(),
            journal: None,
            retrained: 0,
            journal_stale: false,
        };
        for d in demos {
            if let Err(e) = t.index(d, None) {
                tracing::warn!("skipped: {e}");
            }
        }
        t
    }

    /// Journals accepted requests in `dir` ([`super::journal`]); finding a journal there at start
    /// makes this trainer resume the session it was restarted in.
    pub fn with_journal(mut self, dir: &Path) -> Self {
        self.journal = Some(dir.join(super::journal::JOURNAL_FILE));
        self
    }

    /// Writes the journal: the queue as it stands.
    fn write_journal(&self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let Some(path) = &self.journal else { return Ok(()) };
        let j = Journal {
            requests: self.queue.iter().map(|q| (q.req.clone(), q.waiters.clone())).collect(),
            retrained: self.retrained,
        };
        ctx.persist(path.clone(), j.to_bytes())
    }

    /// At start: a journal left by this trainer's previous run means a restart within the session:
    /// the demonstrations received before are re-read from the demo store and the journaled
    /// requests queued again. Otherwise the (empty) journal is written, to mark the start.
    fn resume(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let Some(path) = self.journal.clone() else { return Ok(()) };
        if !path.exists() {
            return self.write_journal(ctx);
        }
        let j = Journal::parse(&path, &ctx.load(&path)?)?;
        if let Some(store) = self.cfg.demo_store.clone() {
            let tasks = std::fs::read_dir(&store).into_iter().flatten().flatten();
            let mut names: Vec<String> = tasks
                .filter(|e| e.path().is_dir())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|t| crate::names::check_name("task", t).is_ok())
                .collect();
            names.sort();
            for task in names {
                let loaded = super::demo_logger::load_dir(&store, &task)?;
                for (file, demo) in loaded.demos {
                    if let Err(e) = self.index(demo, Some(file)) {
                        tracing::warn!("demo store: skipped: {e}");
                    }
                }
                for e in loaded.skipped {
                    tracing::warn!("demo store: skipped {e}");
                    self.skipped_files.push(e.to_string());
                }
            }
        }
        self.retrained = j.retrained + j.requests.len() as u64;
        for (req, waiters) in j.requests {
            self.queue.push_back(Queued { req, waiters });
        }
        self.last = format!("restarted: {} journaled request(s) to train again", self.queue.len());
        tracing::warn!("{}", self.last);
        self.write_journal(ctx)
    }

    /// Files of the dataset that could not be read at start (each with why).
    pub fn skipped_files(&self) -> &[String] {
        &self.skipped_files
    }

    /// Checks a demonstration and adds it to the index: kept at `file` (already on disk) or in
    /// memory. Refuses a repeated id (a saved demonstration is never replaced), an unusable
    /// demonstration, and one beyond the limits.
    fn index(&mut self, d: cdsp::Demonstration, file: Option<PathBuf>) -> Result<(), NodeError> {
        check_demonstration(&d)?;
        let what = || format!("demonstration {} of {}", d.demo_id, d.task);
        if !self.demos.contains_key(&d.task) && self.demos.len() >= MAX_TASKS {
            return Err(NodeError::rejected(what(), format!("already {MAX_TASKS} tasks (the limit)")));
        }
        let task = self.demos.entry(d.task.clone()).or_default();
        if task.contains_key(&d.demo_id) {
            return Err(NodeError::rejected(
                what(),
                "a demonstration with this id is already kept; ids are never reused",
            ));
        }
        if task.len() >= MAX_DEMOS_PER_TASK {
            return Err(NodeError::rejected(
                what(),
                format!("already {MAX_DEMOS_PER_TASK} of this task (the limit)"),
            ));
        }
        let stored = match file {
            Some(p) => Stored::File(p),
            None => Stored::Memory(Box::new(d.clone())),
        };
        task.insert(d.demo_id, stored);
        Ok(())
    }

    fn on_demonstration(&mut self, ctx: &mut Context<'_>, d: cdsp::Demonstration) -> Result<(), NodeError> {
        crate::names::check_name("task", &d.task)?;
        check_demonstration(&d)?;
        if self.demos.get(&d.task).is_some_and(|t| t.contains_key(&d.demo_id)) {
            // Checked before writing: a repeated id must not overwrite the kept file.
            return Err(NodeError::rejected(
                format!("demonstration {} of {}", d.demo_id, d.task),
                "a demonstration with this id is already kept; ids are never reused",
            ));
        }
        let file = match &self.cfg.demo_store {
            Some(dir) if self.index_has_room(&d) => {
                let path = super::demo_logger::demo_file(dir, &d.task, d.demo_id)?;
                let json = serde_json::to_vec(&lcmtypes::LcmMessage::to_json(&d)).map_err(|e| {
                    NodeError::rejected(format!("demonstration {} of {}", d.demo_id, d.task), e.to_string())
                })?;
                ctx.persist(&path, json)?;
                Some(path)
            }
            _ => None,
        };
        self.index(d, file)
    }

    fn index_has_room(&self, d: &cdsp::Demonstration) -> bool {
        match self.demos.get(&d.task) {
            Some(t) => t.len() < MAX_DEMOS_PER_TASK,
            None => self.demos.len() < MAX_TASKS,
        }
    }

    /// Answers a request at once when it can never train, collapses it into an identical queued
    /// one, queues it, or answers "busy" when [`MAX_QUEUED`] wait.
    fn on_request(&mut self, ctx: &mut Context<'_>, r: cdsp::TrainRequest) -> Result<(), NodeError> {
        let now = ctx.now();
        let refuse = |ctx: &mut Context<'_>, why: String| {
            let st = Self::status(&r, now, cdsp::TrainStatus::FAILED, 1.0, why, String::new());
            ctx.publish(&reg::TRAIN_STATUS, &st)
        };
        if let Err(e) = crate::names::check_name("task", &r.task) {
            self.failed += 1;
            refuse(ctx, e.to_string())?;
            return Err(e);
        }
        if let Err(e) = self.chosen_ids(&r) {
            self.failed += 1;
            return refuse(ctx, e.to_string());
        }
        if let Some(q) = self.queue.iter_mut().find(|q| same_training(&q.req, &r)) {
            if q.waiters.contains(&r.request_id) {
                self.collapsed += 1;
                return Ok(());
            }
            if q.waiters.len() < MAX_WAITERS {
                self.collapsed += 1;
                let msg = format!("queued: training {:?} (as request {})", r.task, q.req.request_id);
                q.waiters.push(r.request_id);
                if let Err(e) = self.write_journal(ctx) {
                    self.queue.iter_mut().for_each(|q| q.waiters.retain(|&w| w != r.request_id));
                    self.failed += 1;
                    return refuse(ctx, format!("not accepted: {e}"));
                }
                let st = Self::status(&r, now, cdsp::TrainStatus::TRAINING, 0.0, msg, String::new());
                return ctx.publish(&reg::TRAIN_STATUS, &st);
            }
        }
        if self.queue.len() >= MAX_QUEUED {
            self.busy += 1;
            return refuse(ctx, format!("busy: {MAX_QUEUED} requests are queued; ask again later"));
        }
        let msg = format!("queued: training {:?}", r.task);
        let st = Self::status(&r, now, cdsp::TrainStatus::TRAINING, 0.0, msg, String::new());
        // On disk before it is answered: an accepted request survives a restart.
        self.queue.push_back(Queued { waiters: vec![r.request_id], req: r.clone() });
        if let Err(e) = self.write_journal(ctx) {
            self.queue.pop_back();
            self.failed += 1;
            return refuse(ctx, format!("not accepted: {e}"));
        }
        ctx.publish(&reg::TRAIN_STATUS, &st)
    }

    /// The demonstration ids a request trains on, or why it cannot train.
    fn chosen_ids(&self, req: &cdsp::TrainRequest) -> Result<Vec<i64>, NodeError> {
        let task = || format!("task {:?}", req.task);
        let all =
            self.demos.get(&req.task).ok_or_else(|| NodeError::rejected(task(), "no demonstrations"))?;
        let ids: Vec<i64> = if req.demo_ids.is_empty() {
            all.keys().copied().collect()
        } else {
            req.demo_ids
                .iter()
                .map(|id| {
                    all.contains_key(id)
                        .then_some(*id)
                        .ok_or_else(|| NodeError::rejected(task(), format!("no demonstration {id}")))
                })
                .collect::<Result<_, _>>()?
        };
        if ids.len() < MIN_DEMOS {
            return Err(NodeError::rejected(
                task(),
                format!("{} demonstration(s); at least {MIN_DEMOS} are needed", ids.len()),
            ));
        }
        Ok(ids)
    }

    /// The demonstrations of a request, read back from where they are kept.
    fn chosen(
        &self,
        ctx: &mut Context<'_>,
        req: &cdsp::TrainRequest,
    ) -> Result<Vec<cdsp::Demonstration>, NodeError> {
        let ids = self.chosen_ids(req)?;
        let all = &self.demos[&req.task];
        ids.into_iter()
            .map(|id| match &all[&id] {
                Stored::Memory(d) => Ok((**d).clone()),
                Stored::File(p) => {
                    let bytes = ctx.load(p)?;
                    super::demo_logger::parse_demo(p, &bytes)
                }
            })
            .collect()
    }

    fn status(
        req: &cdsp::TrainRequest,
        now: i64,
        state: i32,
        progress: f64,
        message: String,
        hash: String,
    ) -> cdsp::TrainStatus {
        cdsp::TrainStatus {
            utime: now,
            request_id: req.request_id,
            task: req.task.clone(),
            state,
            progress,
            message,
            model_hash: hash,
        }
    }

    fn train(
        &self,
        ctx: &mut Context<'_>,
        req: &cdsp::TrainRequest,
    ) -> Result<(PoseModel, String), NodeError> {
        let task = || format!("task {:?}", req.task);
        let chosen = self.chosen(ctx, req)?;
        let demos: Vec<PoseDemo> = chosen
            .iter()
            .map(|d| PoseDemo {
                name: format!("{} demo {}", d.task, d.demo_id),
                times: d.t.clone(),
                poses: d
                    .position
                    .iter()
                    .zip(&d.orientation)
                    .map(|(p, q)| learner::pose::Pose { position: *p, orientation: Quat::from_array(*q) })
                    .collect(),
            })
            .collect();
        // The position model must settle as well as be certified: up the ladder of γ_p until it
        // does (the first rung is the learner's default, so a model that settles is unchanged).
        let base = Self::options(req);
        let mut last = None;
        for (rung, scale) in POSITION_GAMMA_LADDER.iter().enumerate() {
            let mut opts = base.clone();
            opts.position.gamma = base.position.gamma * scale;
            let fit = learner::pose::train(&demos, &opts)?;
            for w in &fit.warnings {
                tracing::warn!(task = req.task, "{w}");
            }
            if !fit.model.certified() {
                return Err(NodeError::rejected(
                    format!("the trained model of {}", task()),
                    "failed its certificate; not publishing it",
                ));
            }
            match position_settling_s(&fit.model, &demos) {
                Some(t) if t <= POSITION_SETTLING_S => {
                    let raised = if rung == 0 {
                        String::new()
                    } else {
                        format!(", γ_p raised to {scale} × the default")
                    };
                    let note = format!(
                        "position within 1 mm of the goal in {t:.2} s from every demonstration's start and 1.5× as far (required {POSITION_SETTLING_S} s{raised})"
                    );
                    return Ok((fit.model, note));
                }
                slowest => last = slowest,
            }
        }
        let found = match last {
            Some(t) => format!("{t:.1} s at the largest γ_p tried"),
            None => format!("not within {} s even at the largest γ_p tried", POSITION_SETTLING_LIMIT_S),
        };
        Err(NodeError::rejected(
            format!("the trained model of {}", task()),
            format!(
                "its position does not come within 1 mm of the goal in {POSITION_SETTLING_S} s from the demonstrations' starts ({found}); record demonstrations that start closer to where trials start"
            ),
        ))
    }

    /// The learner settings for a request.
    pub fn options(req: &cdsp::TrainRequest) -> PoseOptions {
        let mut opts = PoseOptions::default();
        opts.orientation.settling = Some(ORIENTATION_SETTLING);
        // The metric-search model (`Refine::Trajectory`), not the learner's default gradient +
        // warp: in the default lab session (with the block-assembly geometry before 2026-12-15)
        // the gradient-refined block-assembly model took two trials into the wrist-roll limit
        // region where they timed out (48/50), the metric-search model none (50/50; docs/lab.md;
        // not re-measured since). Both are certified the same way.
        opts.position.refine = learner::position::Refine::Trajectory;
        if req.k_position > 0 {
            opts.position.k = req.k_position as usize;
        }
        if req.k_orientation > 0 {
            opts.orientation.k = req.k_orientation as usize;
        }
        opts.position.seed = req.seed as u64;
        opts.orientation.seed = req.seed as u64;
        opts
    }

    fn model_message(req: &cdsp::TrainRequest, m: &PoseModel, now: i64) -> cdsp::PoseModel {
        let gmm = |g: &learner::gmm::Gmm| {
            let k = g.priors.len();
            let dim = g.means.first().map_or(0, |m| m.len());
            cdsp::Gmm {
                k: k as i32,
                dim: dim as i32,
                priors: g.priors.clone(),
                means: g.means.iter().map(|m| m.iter().copied().collect()).collect(),
                covariances: g
                    .covs
                    .iter()
                    .map(|c| (0..dim).map(|i| (0..dim).map(|j| c[(i, j)]).collect()).collect())
                    .collect(),
            }
        };
        let m3 = |m: &nalgebra::DMatrix<f64>| -> [[f64; 3]; 3] {
            std::array::from_fn(|i| {
                std::array::from_fn(|j| if i < m.nrows() && j < m.ncols() { m[(i, j)] } else { 0.0 })
            })
        };
        let goal = m.goal();
        let pc = &m.position_certificate;
        let oc = &m.orientation.certificate;
        let max_lmi = pc.lmi_max_eig.iter().chain(&oc.lmi_max_eig).copied().fold(f64::NEG_INFINITY, f64::max);
        cdsp::PoseModel {
            utime: now,
            request_id: req.request_id,
            task: req.task.clone(),
            position_gmm: gmm(&m.position.gmm()),
            orientation_gmm: gmm(&m.orientation.gmm),
            m_p: m3(&m.position.m_p()),
            m_o: m3(&m.orientation.m_o),
            gamma_p: m.position.gamma,
            gamma_o: oc.gamma_o,
            goal_position: goal.position,
            goal_orientation: goal.orientation.to_array(),
            certificate: cdsp::Certificate {
                ok: m.certified(),
                max_lmi_eigenvalue: max_lmi,
                min_m_eigenvalue: pc.m_p_min_eig.min(oc.m_o_min_eig),
                far_starts_converged: (pc.far_starts_converged + oc.starts_converged) as i32,
                far_starts_total: (pc.far_starts_total + oc.starts_total) as i32,
                content_hash: m.content_hash(),
            },
            model_json: m.to_json(&req.task),
        }
    }
}

impl Node for Trainer {
    type Input = TrainerInput;
    fn name(&self) -> &str {
        reg::LabNode::Trainer.name()
    }
    fn config(&self) -> Option<serde_json::Value> {
        serde_json::to_value(&self.cfg).ok()
    }
    fn timers(&self) -> Vec<(TimerId, i64)> {
        vec![(0, 10_000)]
    }
    fn status(&self) -> String {
        let n: Vec<String> = self.demos.iter().map(|(t, d)| format!("{t}: {} demos", d.len())).collect();
        let mut s = format!("{}; trained {} failed {}", n.join(", "), self.trained, self.failed);
        if self.busy + self.collapsed > 0 || !self.queue.is_empty() {
            s += &format!("; queued {} busy {} collapsed {}", self.queue.len(), self.busy, self.collapsed);
        }
        if !self.skipped_files.is_empty() {
            s += &format!("; {} dataset file(s) skipped", self.skipped_files.len());
        }
        if self.retrained > 0 {
            s += &format!("; retrained {} after a restart", self.retrained);
        }
        format!("{s}; {}", self.last)
    }
    fn on_start(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        self.resume(ctx)
    }
    fn on_message(&mut self, ctx: &mut Context<'_>, input: TrainerInput) -> Result<(), NodeError> {
        match input {
            TrainerInput::Demonstration(d) => self.on_demonstration(ctx, d),
            TrainerInput::TrainRequest(r) => self.on_request(ctx, r),
        }
    }
    fn on_timer(&mut self, ctx: &mut Context<'_>, _id: TimerId) -> Result<(), NodeError> {
        if std::mem::take(&mut self.journal_stale) {
            if let Err(e) = self.write_journal(ctx) {
                tracing::warn!(
                    "the journal was not updated (a restart would train an answered request again): {e}"
                );
            }
        }
        if self.queue.is_empty() {
            return Ok(());
        }
        let Some(Queued { req, waiters }) = self.queue.pop_front() else { return Ok(()) };
        // The request stays in the journal until its answer has gone out: the journal is
        // rewritten at the next timer, after the executor published this handler's outputs.
        self.journal_stale = true;
        match self.train_persist_publish(ctx, &req) {
            Ok((model, hash, position_note)) => {
                self.trained += 1;
                self.last = format!("{} → {}", req.task, &hash[..12.min(hash.len())]);
                let note = format!("certified and published; {}; {position_note}", settling_note(&model));
                Self::answer(ctx, &req, &waiters, cdsp::TrainStatus::DONE, note, hash)
            }
            Err(why) => {
                self.failed += 1;
                self.last = format!("{}: {why}", req.task);
                tracing::warn!("training {} failed: {why}", req.task);
                Self::answer(ctx, &req, &waiters, cdsp::TrainStatus::FAILED, why.to_string(), String::new())?;
                // A bad request is answered by the status; a model that could not be written or
                // sent is the node's own failure, counted as its error too.
                match why {
                    NodeError::Persist { .. } | NodeError::Encode { .. } => Err(why),
                    _ => Ok(()),
                }
            }
        }
    }
}

impl Trainer {
    /// The final status of a request, for its own id and every duplicate collapsed into it.
    fn answer(
        ctx: &mut Context<'_>,
        req: &cdsp::TrainRequest,
        waiters: &[i64],
        state: i32,
        message: String,
        hash: String,
    ) -> Result<(), NodeError> {
        for &id in waiters {
            let r = cdsp::TrainRequest { request_id: id, ..req.clone() };
            let st = Self::status(&r, ctx.now(), state, 1.0, message.clone(), hash.clone());
            ctx.publish(&reg::TRAIN_STATUS, &st)?;
        }
        Ok(())
    }

    /// Trains `req`, persists the model (when the trainer has a models directory) and publishes
    /// it; returns the model and its content hash.
    fn train_persist_publish(
        &self,
        ctx: &mut Context<'_>,
        req: &cdsp::TrainRequest,
    ) -> Result<(PoseModel, String, String), NodeError> {
        let (model, position_note) = self.train(ctx, req)?;
        let msg = Self::model_message(req, &model, ctx.now());
        if let Some(dir) = &self.models_dir {
            ctx.persist(
                crate::names::json_under(dir, "task", &req.task)?,
                msg.model_json.clone().into_bytes(),
            )?;
        }
        ctx.publish(&reg::POSE_MODEL, &msg)?;
        Ok((model, msg.certificate.content_hash, position_note))
    }
}

/// Two requests that would train the same model.
fn same_training(a: &cdsp::TrainRequest, b: &cdsp::TrainRequest) -> bool {
    (a.task.as_str(), a.k_position, a.k_orientation, a.seed, &a.demo_ids)
        == (b.task.as_str(), b.k_position, b.k_orientation, b.seed, &b.demo_ids)
}

/// What the trainer needs of a demonstration: a name, at least 2 and at most
/// [`super::demo_logger::MAX_SAMPLES`] samples, finite values and strictly increasing times.
pub fn check_demonstration(d: &cdsp::Demonstration) -> Result<(), NodeError> {
    crate::names::check_name("task", &d.task)?;
    let what = || format!("demonstration {} of {}", d.demo_id, d.task);
    let n = d.num_samples.max(0) as usize;
    if n < 2 {
        return Err(NodeError::rejected(what(), "fewer than 2 samples"));
    }
    if n > super::demo_logger::MAX_SAMPLES {
        return Err(NodeError::rejected(
            what(),
            format!("{n} samples; at most {} are kept", super::demo_logger::MAX_SAMPLES),
        ));
    }
    super::demo_logger::check_samples(&d.t, &d.position, &d.orientation)
        .map_err(|why| NodeError::rejected(what(), why))
}

/// What the trainer requires of every orientation model: from 5° off the goal at rest to within
/// 1° in 4 s (the generator reports a trial converged below 1°, and a pouring demonstration lasts
/// about 6 s). The learner imposes the decay-rate floor that guarantees it, and the model's
/// certificate checks the bound and six rollouts; a model that misses it is refused.
pub const ORIENTATION_SETTLING: Settling = Settling { from_deg: 5.0, to_deg: 1.0, within_s: 4.0 };

/// What the trainer requires of every position model: from the start of every demonstration, and
/// from 1.5 times as far from the goal in the same direction (a trial starts up to 1.5 times as
/// far out as a demonstration does), the learned dynamics come within 1 mm of the goal within
/// this many seconds (half the generator's plan timeout). A certified model converges from
/// everywhere, but how fast is not certified: far from its data a component with a decay rate of
/// 0.03/s can dominate (docs/lab.md, "Seeds 1–10").
pub const POSITION_SETTLING_S: f64 = 20.0;
/// How long a settling rollout runs before it counts as not settled (s).
const POSITION_SETTLING_LIMIT_S: f64 = 60.0;
/// The contraction rates `γ_p` tried, as multiples of the learner's default, until the position
/// model settles ([`POSITION_SETTLING_S`]). A larger `γ_p` is a decay-rate floor on every
/// component, bought with reproduction accuracy, so the default is tried first.
pub const POSITION_GAMMA_LADDER: [f64; 3] = [1.0, 4.0, 12.0];

/// The slowest time (s) for `m`'s position dynamics to come within 1 mm of the goal from each
/// demonstration's start and from 1.5 times as far; `None` if one takes longer than
/// [`POSITION_SETTLING_LIMIT_S`].
pub fn position_settling_s(m: &PoseModel, demos: &[PoseDemo]) -> Option<f64> {
    use learner::position::VelocityField as _;
    const DT: f64 = 0.01;
    let goal = &m.position.goal;
    let f = |x: &[f64], out: &mut [f64]| m.position.velocity_into(x, out);
    let mut slowest = 0.0f64;
    // Demonstrations end at the model's goal up to noise; their starts are taken relative to
    // their own last sample, so the check is about the model's goal frame.
    for d in demos {
        let (Some(first), Some(last)) = (d.poses.first(), d.poses.last()) else { continue };
        for scale in [1.0, 1.5] {
            let x0: Vec<f64> =
                (0..3).map(|i| goal[i] + scale * (first.position[i] - last.position[i])).collect();
            let r =
                learner::metrics::rollout(&f, &x0, goal, DT, (POSITION_SETTLING_LIMIT_S / DT) as usize, 1e-3);
            if !r.converged {
                return None;
            }
            slowest = slowest.max((r.path.len() - 1) as f64 * DT);
        }
    }
    Some(slowest)
}

/// The settling part of a DONE message: the certified bound, its decay rate and the rollouts.
pub fn settling_note(m: &PoseModel) -> String {
    let c = &m.orientation.certificate;
    let st = m.orientation.settling.unwrap_or_default();
    let fmt = |x: Option<f64>| x.map_or("—".to_string(), |v| format!("{v:.2} s"));
    format!(
        "orientation settles from {}° to {}° within {} (certified: decay rate {:.3}/s; required {} s; rollouts {})",
        st.from_deg,
        st.to_deg,
        fmt(c.settling_bound_s),
        c.decay_rate,
        st.within_s,
        fmt(c.settling_rollout_s)
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lab::tasks;
    use crate::runtime::NodeHost;
    use lcmtypes::LcmMessage;
    use rand::SeedableRng;

    fn demo(task: &str, id: i64) -> cdsp::Demonstration {
        let n = 30;
        cdsp::Demonstration {
            task: task.into(),
            demo_id: id,
            arm: "left".into(),
            num_samples: n,
            t: (0..n).map(|i| i as f64 * 0.01).collect(),
            position: (0..n).map(|i| [0.5 + i as f64 * 1e-3, 0.1, 0.2]).collect(),
            orientation: vec![[1.0, 0.0, 0.0, 0.0]; n as usize],
            joint_angles: vec![Vec::new(); n as usize],
            ..Default::default()
        }
    }

    fn statuses(out: &[crate::runtime::Outgoing]) -> Vec<cdsp::TrainStatus> {
        out.iter()
            .filter(|o| o.channel == reg::TRAIN_STATUS.name())
            .map(|o| cdsp::TrainStatus::decode(&o.data).unwrap())
            .collect()
    }

    #[test]
    fn demos_go_to_the_store_repeats_are_refused_and_requests_are_bounded() {
        let dir = tempfile::tempdir().unwrap();
        let cfg =
            TrainerConfig { models: None, demo_store: Some(dir.path().into()), ..TrainerConfig::default() };
        let mut h = NodeHost::new(Trainer::from_config(cfg).unwrap(), 1);
        for id in [1, 2] {
            h.deliver(0, reg::DEMONSTRATION.name(), &demo("pouring", id).encode().unwrap());
        }
        assert!(dir.path().join("pouring/demo_2.json").exists(), "kept on disk");
        assert_eq!(h.stats().errors, 0, "{:?}", h.last_error());
        // A repeated id is refused and the kept file is untouched.
        let before = std::fs::read(dir.path().join("pouring/demo_1.json")).unwrap();
        let mut again = demo("pouring", 1);
        again.position[0][0] = 9.0;
        h.deliver(1, reg::DEMONSTRATION.name(), &again.encode().unwrap());
        assert!(h.last_error().unwrap().contains("already kept"), "{:?}", h.last_error());
        assert_eq!(std::fs::read(dir.path().join("pouring/demo_1.json")).unwrap(), before);
        // Non-increasing times, NaN and a path for a task are refused with the reason.
        let mut back = demo("pouring", 3);
        back.t[5] = back.t[4];
        h.deliver(2, reg::DEMONSTRATION.name(), &back.encode().unwrap());
        assert!(h.last_error().unwrap().contains("sample 5: time"), "{:?}", h.last_error());
        let mut nan = demo("pouring", 4);
        nan.position[3][1] = f64::NAN;
        h.deliver(3, reg::DEMONSTRATION.name(), &nan.encode().unwrap());
        assert!(h.last_error().unwrap().contains("not finite"), "{:?}", h.last_error());
        h.deliver(4, reg::DEMONSTRATION.name(), &demo("../../escape", 1).encode().unwrap());
        assert!(h.last_error().unwrap().starts_with("task \"../../escape\""), "{:?}", h.last_error());
        assert!(!dir.path().parent().unwrap().join("escape").exists());
        // Duplicates collapse into the queued request; beyond MAX_QUEUED the answer is "busy".
        let req = |id: i64, seed: i64| {
            cdsp::TrainRequest { request_id: id, task: "pouring".into(), seed, ..Default::default() }
                .encode()
                .unwrap()
        };
        let mut answers = Vec::new();
        for id in 0..5 {
            answers.extend(statuses(&h.deliver(10, reg::TRAIN_REQUEST.name(), &req(id, 0))));
        }
        for id in 5..5 + MAX_QUEUED as i64 {
            answers.extend(statuses(&h.deliver(10, reg::TRAIN_REQUEST.name(), &req(id, id))));
        }
        assert_eq!(answers.len(), 5 + MAX_QUEUED, "every request is answered at once");
        assert!(answers[1].message.contains("as request 0"), "{}", answers[1].message);
        let busy: Vec<_> = answers.iter().filter(|a| a.message.starts_with("busy")).collect();
        assert_eq!(busy.len(), 1, "{answers:?}");
        assert_eq!(busy[0].state, cdsp::TrainStatus::FAILED);
        assert!(h.node().status().contains("queued 8 busy 1 collapsed 4"), "{}", h.node().status());
    }

    #[test]
    fn an_accepted_request_is_journaled_before_its_answer_and_resumed_after_a_restart() {
        let dir = tempfile::tempdir().unwrap();
        let (store, state) = (dir.path().join("store"), dir.path().join("state"));
        let cfg = TrainerConfig { models: None, demo_store: Some(store.clone()), ..TrainerConfig::default() };
        let trainer = || Trainer::from_config(cfg.clone()).unwrap().with_journal(&state);
        let journal = || Journal::parse(Path::new("j"), &std::fs::read(state.join("journal.json")).unwrap());
        let mut h = NodeHost::new(trainer(), 1);
        h.advance_to(0);
        assert_eq!(journal().unwrap(), Journal::default(), "the start is marked");
        for id in [1, 2] {
            h.deliver(0, reg::DEMONSTRATION.name(), &demo("pouring", id).encode().unwrap());
        }
        let req = cdsp::TrainRequest { request_id: 5, task: "pouring".into(), ..Default::default() };
        let out = h.deliver(1, reg::TRAIN_REQUEST.name(), &req.encode().unwrap());
        assert_eq!(statuses(&out)[0].state, cdsp::TrainStatus::TRAINING);
        assert_eq!(journal().unwrap().requests, vec![(req.clone(), vec![5])], "on disk with its answer");
        // Killed before it trained: a new trainer finds the journal, the demos and the request.
        drop(h);
        let mut again = NodeHost::new(trainer(), 1);
        again.advance_to(5);
        let status = again.node().status();
        assert!(status.contains("pouring: 2 demos") && status.contains("queued 1"), "{status}");
        assert!(status.contains("retrained 1 after a restart"), "{status}");
        assert_eq!(journal().unwrap().retrained, 1);
        // Its duplicate (the requester asking again) collapses into the journaled one.
        let dup = again.deliver(6, reg::TRAIN_REQUEST.name(), &req.encode().unwrap());
        assert!(statuses(&dup).is_empty(), "{:?}", statuses(&dup));
        // A damaged journal is an error naming it, not a silent fresh start.
        drop(again);
        std::fs::write(state.join("journal.json"), b"{").unwrap();
        let mut broken = NodeHost::new(trainer(), 1);
        broken.advance_to(0);
        assert!(broken.last_error().unwrap().contains("journal.json"), "{:?}", broken.last_error());
    }

    #[test]
    fn a_bad_dataset_file_is_skipped_and_a_dataset_needs_tasks() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().join("pouring");
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("demo_1.json"), demo("pouring", 1).to_json().to_string()).unwrap();
        std::fs::write(d.join("demo_2.json"), b"{\"task\": \"pour").unwrap();
        let cfg = |tasks: Vec<String>| TrainerConfig {
            models: None,
            dataset: Some(dir.path().into()),
            tasks,
            demo_store: None,
        };
        let t = Trainer::from_config(cfg(vec!["pouring".into()])).unwrap();
        assert_eq!(t.skipped_files().len(), 1);
        assert!(t.skipped_files()[0].contains("demo_2.json"), "{:?}", t.skipped_files());
        assert!(t.status().contains("pouring: 1 demos") && t.status().contains("1 dataset file(s) skipped"));
        let e = Trainer::from_config(cfg(Vec::new())).err().unwrap().to_string();
        assert!(e.contains("no tasks to load"), "{e}");
    }

    #[test]
    fn wire_insertion_orientation_settles_within_the_required_bound() {
        let task = tasks::by_name("wire-insertion").unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let demos: Vec<PoseDemo> = (0..4)
            .map(|i| {
                let start = tasks::jitter(&task.start, 0.03, 0.1, &mut rng);
                let path = tasks::demo_path(&task, &start, &mut rng, 0.01);
                PoseDemo {
                    name: format!("demo {i}"),
                    times: path.iter().map(|(t, _)| *t).collect(),
                    poses: path
                        .iter()
                        .map(|(_, p)| learner::pose::Pose {
                            position: [p.position.x, p.position.y, p.position.z],
                            orientation: Quat::from_nalgebra(&p.orientation),
                        })
                        .collect(),
                }
            })
            .collect();
        // The settings the trainer uses for a request with defaults.
        let opts = Trainer::options(&cdsp::TrainRequest { task: task.name.into(), ..Default::default() });
        let model = learner::pose::train(&demos, &opts).unwrap().model;
        assert!(model.certified());
        let c = &model.orientation.certificate;
        let bound = c.settling_bound_s.unwrap();
        assert!(bound > 0.0 && bound <= ORIENTATION_SETTLING.within_s, "{}", settling_note(&model));
        assert!(c.settling_rollout_s.unwrap() <= bound, "{}", settling_note(&model));
        assert_eq!(c.settling_required_s, Some(ORIENTATION_SETTLING.within_s));
    }

    #[test]
    fn position_settling_is_timed_from_the_demonstration_starts_and_beyond() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/session");
        let model = PoseModel::load(&root.join("models/wire-insertion.json"), "wire-insertion").unwrap();
        let demo = |file: &str| {
            let v: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(root.join(file)).unwrap()).unwrap();
            let t: Vec<f64> = serde_json::from_value(v["t"].clone()).unwrap();
            let p: Vec<[f64; 3]> = serde_json::from_value(v["position"].clone()).unwrap();
            let q: Vec<[f64; 4]> = serde_json::from_value(v["orientation"].clone()).unwrap();
            PoseDemo {
                name: file.into(),
                times: t,
                poses: p
                    .iter()
                    .zip(&q)
                    .map(|(p, q)| learner::pose::Pose { position: *p, orientation: Quat::from_array(*q) })
                    .collect(),
            }
        };
        let demos = [
            demo("trainer_demos/wire-insertion/demo_1.json"),
            demo("trainer_demos/wire-insertion/demo_2.json"),
        ];
        let t = position_settling_s(&model, &demos).expect("the fixture's model settles");
        assert!(t > 1.0 && t <= POSITION_SETTLING_S, "{t} s");
        // The slowest over two demonstrations is at least that of one of them; a demonstration
        // that starts at its goal (from 1.5 times as far too) takes no time at all.
        let own = position_settling_s(&model, &demos[..1]).unwrap();
        let mut at_goal = demos[0].clone();
        at_goal.poses = vec![*demos[0].poses.last().unwrap(); 2];
        assert_eq!(position_settling_s(&model, std::slice::from_ref(&at_goal)), Some(0.0));
        assert!(own > 0.0 && own <= t, "{own} vs {t}");
        assert_eq!(position_settling_s(&model, &[]), Some(0.0));
    }
}
