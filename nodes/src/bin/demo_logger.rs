//! `demo_logger`: records demonstrations (joint states → FK poses, velocities) into a dataset.

#[path = "common/mod.rs"]
mod common;

use clap::Parser;
use nodes::lab::demo_logger::DemoLogger;
use nodes::lab::registry::LabNode;
use nodes::shell::Mode;
use std::path::PathBuf;

#[derive(Parser)]
#[command(about = "Demo logger node: records, converts and persists demonstrations")]
struct Args {
    #[command(flatten)]
    common: common::Common,
    /// Dataset directory (demonstrations go to DIR/<task>/demo_<id>.json); needed without --spec.
    #[arg(long)]
    dataset: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    common::init_logging();
    let a = Args::parse();
    if common::run_from_spec(&a.common, LabNode::DemoLogger, |s| {
        DemoLogger::from_config(&s.demo_logger_config())
    })?
    .is_some()
    {
        return Ok(());
    }
    let Some(dataset) = a.dataset else { anyhow::bail!("--dataset DIR is needed (or --spec FILE)") };
    let node = DemoLogger::new(robot::Arm::Left, Some(dataset))?;
    nodes::shell::run(node, &a.common.shell(Mode::Follower))?;
    Ok(())
}
