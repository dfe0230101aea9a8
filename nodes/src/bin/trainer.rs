//! `trainer`: learns pose models (CDSP position + orientation) from a task's demonstrations.

#[path = "common/mod.rs"]
mod common;

use clap::Parser;
use nodes::lab::registry::LabNode;
use nodes::lab::trainer::{Trainer, TrainerConfig};
use nodes::shell::Mode;
use std::path::PathBuf;

#[derive(Parser)]
#[command(about = "Trainer node: learns, certifies, persists and publishes pose models")]
struct Args {
    #[command(flatten)]
    common: common::Common,
    /// Where models are written (DIR/<task>.json); needed without --spec.
    #[arg(long)]
    models: Option<PathBuf>,
    /// Also load the demonstrations already persisted in this dataset directory, for these tasks.
    #[arg(long)]
    dataset: Option<PathBuf>,
    /// The tasks of --dataset to load (needed with it).
    #[arg(long, value_delimiter = ',')]
    tasks: Vec<String>,
    /// Keep received demonstrations in this directory (DIR/<task>/demo_<id>.json) rather than
    /// in memory; they are read back when a request trains on them.
    #[arg(long)]
    demo_store: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    common::init_logging();
    let a = Args::parse();
    if common::run_from_spec(&a.common, LabNode::Trainer, |s| {
        Ok(Trainer::from_config(s.trainer_config())?.with_journal(&s.state_dir(LabNode::Trainer)))
    })?
    .is_some()
    {
        return Ok(());
    }
    let Some(models) = a.models else { anyhow::bail!("--models DIR is needed (or --spec FILE)") };
    let cfg =
        TrainerConfig { models: Some(models), dataset: a.dataset, tasks: a.tasks, demo_store: a.demo_store };
    let node = Trainer::from_config(cfg)?;
    nodes::shell::run(node, &a.common.shell(Mode::Follower))?;
    Ok(())
}
