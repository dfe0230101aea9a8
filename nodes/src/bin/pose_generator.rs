//! `pose_generator`: streams pose commands by integrating a task's learned dynamics closed-loop.

#[path = "common/mod.rs"]
mod common;

use clap::Parser;
use nodes::lab::generator::{GeneratorConfig, PoseGenerator};
use nodes::lab::registry::LabNode;
use nodes::shell::Mode;

#[derive(Parser)]
#[command(about = "Pose-dynamics generator node: plan requests in, pose commands out")]
struct Args {
    #[command(flatten)]
    common: common::Common,
    /// A plan that has not converged after this long fails (s).
    #[arg(long, default_value_t = 40.0)]
    timeout_s: f64,
}

fn main() -> anyhow::Result<()> {
    common::init_logging();
    let a = Args::parse();
    let spec_run = common::run_from_spec(&a.common, LabNode::PoseGenerator, |s| {
        let g = PoseGenerator::new(s.generator_config());
        Ok(match s.trainer_config().models {
            Some(models) => g.with_restart(&s.state_dir(LabNode::PoseGenerator), &models, &s.tasks),
            None => g,
        })
    });
    if spec_run?.is_some() {
        return Ok(());
    }
    let cfg = GeneratorConfig { timeout_s: a.timeout_s, ..GeneratorConfig::default() };
    cfg.check().map_err(|e| anyhow::anyhow!("--timeout-s {}: {e}", a.timeout_s))?;
    nodes::shell::run(PoseGenerator::new(cfg), &a.common.shell(Mode::Follower))?;
    Ok(())
}
