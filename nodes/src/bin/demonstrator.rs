//! `demonstrator`: the simulated person: gives the demonstrations, asks for training, runs the
//! trials and writes the session's trial results.

#[path = "common/mod.rs"]
mod common;

use clap::Parser;
use nodes::lab::demonstrator::{Demonstrator, SessionConfig};
use nodes::lab::registry::LabNode;
use nodes::lab::spec::{goal_offset, push_displacement};
use nodes::shell::Mode;
use std::path::PathBuf;

#[derive(Parser)]
#[command(about = "Simulated demonstrator node: demonstrations, training requests, trials")]
struct Args {
    #[command(flatten)]
    common: common::Common,
    #[arg(long, value_delimiter = ',', default_value = "wire-insertion,block-assembly,pouring")]
    tasks: Vec<String>,
    #[arg(long, default_value_t = 6)]
    demos: usize,
    #[arg(long, default_value_t = 50)]
    trials: usize,
    /// Where the trial results go (JSON); needed without --spec.
    #[arg(long)]
    results: Option<PathBuf>,
    /// Push the arm this many seconds into every trial (joint displacement of 0.15 rad on s0, e1).
    #[arg(long)]
    push_at: Option<f64>,
    /// Move the goal by 3 cm along y this many seconds into every trial.
    #[arg(long)]
    goal_change_at: Option<f64>,
}

fn main() -> anyhow::Result<()> {
    common::init_logging();
    let a = Args::parse();
    if common::run_from_spec(&a.common, LabNode::Demonstrator, |s| Demonstrator::new(s.session_config()))?
        .is_some()
    {
        return Ok(());
    }
    let Some(results) = a.results else { anyhow::bail!("--results FILE is needed (or --spec FILE)") };
    let cfg = SessionConfig {
        tasks: a.tasks,
        demos_per_task: a.demos,
        trials: a.trials,
        report: Some(results),
        push: a.push_at.map(|t| (t, push_displacement())),
        goal_change: a.goal_change_at.map(|t| (t, goal_offset())),
        seed: a.common.seed,
        ..SessionConfig::default()
    };
    let node = Demonstrator::new(cfg)?;
    nodes::shell::run(node, &a.common.shell(Mode::Follower))?;
    Ok(())
}
