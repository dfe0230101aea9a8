//! `demo_logger`: records demonstrations (joint states → FK poses, velocities) into a dataset.

#[path = "common/mod.rs"]
mod common;

use clap::Parser;
use nodes::shell::Mode;
use std::path::PathBuf;

#[derive(Parser)]
#[command(about = "Demo logger node: records, converts and persists demonstrations")]
struct Args {
    #[command(flatten)]
    common: common::Common,
    /// Dataset directory (demonstrations go to DIR/<task>/demo_<id>.json).
    #[arg(long)]
    dataset: PathBuf,
}

fn main() -> anyhow::Result<()> {
    common::init_logging();
    let a = Args::parse();
    let node = nodes::lab::demo_logger::DemoLogger::new(robot::Arm::Left, Some(a.dataset))?;
    nodes::shell::run(node, &a.common.shell(Mode::Follower))?;
    Ok(())
}
