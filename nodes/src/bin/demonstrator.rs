//! `demonstrator`: the simulated person: gives the demonstrations, asks for training, runs the
//! trials and writes the session's trial results.

#[path = "common/mod.rs"]
mod common;

use clap::Parser;
use nodes::lab::demonstrator::{Demonstrator, SessionConfig};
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
    /// Where the trial results go (JSON).
    #[arg(long)]
    results: PathBuf,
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
    let cfg = SessionConfig {
        tasks: a.tasks,
        demos_per_task: a.demos,
        trials: a.trials,
        report: Some(a.results),
        push: a.push_at.map(|t| (t, [0.15, 0.0, 0.0, -0.15, 0.0, 0.0, 0.0])),
        goal_change: a.goal_change_at.map(|t| (t, [0.0, 0.03, 0.0])),
        seed: a.common.seed,
        ..SessionConfig::default()
    };
    let node = Demonstrator::new(cfg)?;
    nodes::shell::run(node, &a.common.shell(Mode::Follower))?;
    Ok(())
}
