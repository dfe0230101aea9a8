//! Plots of a lab session, per task: demonstrations against reproductions of the learned model
//! in 3-D (the paper's Fig. 10) and quaternion components over time (Fig. 11). The figures are
//! drawn by `cdsp_bench::plot`; this reads the session's files.

use anyhow::Context as _;
use cdsp_bench::plot::{pose_3d, pose_quaternions};
use learner::pose::{Pose, PoseDemo, PoseModel};
use learner::quat::Quat;
use std::path::Path;

/// Writes `PLOTS/<task>_3d.svg` and `PLOTS/<task>_quaternion.svg` for every task that has a
/// model in `models` (`<task>.json`) and demonstrations in `demos` (`<task>/demo_<id>.json`).
pub fn plot_all(plots: &Path, models: &Path, demos: &Path, tasks: &[String]) -> anyhow::Result<()> {
    std::fs::create_dir_all(plots)?;
    for task in tasks {
        let model_path = models.join(format!("{task}.json"));
        if !model_path.exists() {
            continue;
        }
        let model = PoseModel::load(&model_path, task)
            .with_context(|| format!("loading {}", model_path.display()))?;
        let demos = nodes::lab::demo_logger::load_all(demos, task)?;
        let goal = model.goal();
        let mut pairs = Vec::new();
        for d in &demos {
            let poses: Vec<Pose> = d
                .position
                .iter()
                .zip(&d.orientation)
                .map(|(p, q)| Pose { position: *p, orientation: Quat::from_array(*q) })
                .collect();
            let dur = d.t.last().copied().unwrap_or(1.0) * 1.5;
            let rep = model.rollout(&poses[0], &goal, 0.01, dur);
            pairs.push((PoseDemo { name: format!("demo {}", d.demo_id), times: d.t.clone(), poses }, rep));
        }
        pose_3d(&plots.join(format!("{task}_3d.svg")), task, &pairs)?;
        pose_quaternions(&plots.join(format!("{task}_quaternion.svg")), task, &pairs)?;
    }
    Ok(())
}
