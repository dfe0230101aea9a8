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

use super::registry as reg;
use crate::runtime::{Context, Node, TimerId};
use crate::NodeError;
use lcmtypes::cdsp;
use learner::orientation::Settling;
use learner::pose::{PoseDemo, PoseModel, PoseOptions};
use learner::quat::Quat;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Fewer demonstrations than this cannot be trained on.
pub const MIN_DEMOS: usize = 2;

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
}

impl Default for TrainerConfig {
    /// The lab's: models into `models` (of the session's output directory), no dataset.
    fn default() -> Self {
        Self { models: Some("models".into()), dataset: None, tasks: Vec::new() }
    }
}

/// The trainer. See the module docs.
pub struct Trainer {
    demos: BTreeMap<String, BTreeMap<i64, cdsp::Demonstration>>,
    queue: Vec<cdsp::TrainRequest>,
    cfg: TrainerConfig,
    models_dir: Option<PathBuf>,
    trained: u64,
    failed: u64,
    last: String,
}

impl Trainer {
    /// A trainer as `cfg` says, with the demonstrations of `cfg.tasks` already in `cfg.dataset`.
    pub fn from_config(cfg: TrainerConfig) -> Result<Self, NodeError> {
        let mut demos = Vec::new();
        if let Some(d) = &cfg.dataset {
            for t in &cfg.tasks {
                demos.extend(super::demo_logger::load_all(d, t)?);
            }
        }
        let mut t = Self::new(cfg.models.clone(), demos);
        t.cfg = cfg;
        Ok(t)
    }

    /// A trainer persisting models into `models_dir` (None: publish only), starting with `demos`.
    pub fn new(models_dir: Option<PathBuf>, demos: Vec<cdsp::Demonstration>) -> Self {
        let mut t = Self {
            demos: BTreeMap::new(),
            queue: Vec::new(),
            cfg: TrainerConfig { models: models_dir.clone(), dataset: None, tasks: Vec::new() },
            models_dir,
            trained: 0,
            failed: 0,
            last: String::new(),
        };
        for d in demos {
            t.demos.entry(d.task.clone()).or_default().insert(d.demo_id, d);
        }
        t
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

    fn train(&self, req: &cdsp::TrainRequest) -> Result<PoseModel, NodeError> {
        let task = || format!("task {:?}", req.task);
        let all =
            self.demos.get(&req.task).ok_or_else(|| NodeError::rejected(task(), "no demonstrations"))?;
        let chosen: Vec<&cdsp::Demonstration> = if req.demo_ids.is_empty() {
            all.values().collect()
        } else {
            req.demo_ids
                .iter()
                .map(|id| {
                    all.get(id).ok_or_else(|| NodeError::rejected(task(), format!("no demonstration {id}")))
                })
                .collect::<Result<_, _>>()?
        };
        if chosen.len() < MIN_DEMOS {
            return Err(NodeError::rejected(
                task(),
                format!("{} demonstration(s); at least {MIN_DEMOS} are needed", chosen.len()),
            ));
        }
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
        let fit = learner::pose::train(&demos, &Self::options(req))?;
        for w in &fit.warnings {
            tracing::warn!(task = req.task, "{w}");
        }
        if !fit.model.certified() {
            return Err(NodeError::rejected(
                format!("the trained model of {}", task()),
                "failed its certificate; not publishing it",
            ));
        }
        Ok(fit.model)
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
            model_json: m.to_json(),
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
        format!("{}; trained {} failed {}; {}", n.join(", "), self.trained, self.failed, self.last)
    }
    fn on_message(&mut self, ctx: &mut Context<'_>, input: TrainerInput) -> Result<(), NodeError> {
        match input {
            TrainerInput::Demonstration(d) => {
                if d.num_samples < 2 || d.task.is_empty() {
                    return Err(NodeError::rejected(
                        format!("demonstration {} of {:?}", d.demo_id, d.task),
                        "empty (no task, or fewer than 2 samples)",
                    ));
                }
                self.demos.entry(d.task.clone()).or_default().insert(d.demo_id, d);
                Ok(())
            }
            TrainerInput::TrainRequest(r) => {
                let msg = format!("queued: training {:?}", r.task);
                let st = Self::status(&r, ctx.now(), cdsp::TrainStatus::TRAINING, 0.0, msg, String::new());
                ctx.publish(&reg::TRAIN_STATUS, &st)?;
                self.queue.push(r);
                Ok(())
            }
        }
    }
    fn on_timer(&mut self, ctx: &mut Context<'_>, _id: TimerId) -> Result<(), NodeError> {
        if self.queue.is_empty() {
            return Ok(());
        }
        let req = self.queue.remove(0);
        let now = ctx.now();
        match self.train_persist_publish(ctx, &req) {
            Ok((model, hash)) => {
                self.trained += 1;
                self.last = format!("{} → {}", req.task, &hash[..12.min(hash.len())]);
                let note = format!("certified and published; {}", settling_note(&model));
                let st = Self::status(&req, now, cdsp::TrainStatus::DONE, 1.0, note, hash);
                ctx.publish(&reg::TRAIN_STATUS, &st)
            }
            Err(why) => {
                self.failed += 1;
                self.last = format!("{}: {why}", req.task);
                tracing::warn!("training {} failed: {why}", req.task);
                let st =
                    Self::status(&req, now, cdsp::TrainStatus::FAILED, 1.0, why.to_string(), String::new());
                ctx.publish(&reg::TRAIN_STATUS, &st)?;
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
    /// Trains `req`, persists the model (when the trainer has a models directory) and publishes
    /// it; returns the model and its content hash.
    fn train_persist_publish(
        &self,
        ctx: &mut Context<'_>,
        req: &cdsp::TrainRequest,
    ) -> Result<(PoseModel, String), NodeError> {
        let model = self.train(req)?;
        let msg = Self::model_message(req, &model, ctx.now());
        if let Some(dir) = &self.models_dir {
            ctx.persist(dir.join(format!("{}.json", req.task)), msg.model_json.clone().into_bytes())?;
        }
        ctx.publish(&reg::POSE_MODEL, &msg)?;
        Ok((model, msg.certificate.content_hash))
    }
}

/// What the trainer requires of every orientation model: from 5° off the goal at rest to within
/// 1° in 4 s (the generator reports a trial converged below 1°, and a pouring demonstration lasts
/// about 6 s). The learner imposes the decay-rate floor that guarantees it, and the model's
/// certificate checks the bound and six rollouts; a model that misses it is refused.
pub const ORIENTATION_SETTLING: Settling = Settling { from_deg: 5.0, to_deg: 1.0, within_s: 4.0 };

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
    use rand::SeedableRng;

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
}
