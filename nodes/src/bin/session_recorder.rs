//! `session_recorder`: writes every lab channel into an LCM log, in lockstep with the session
//! (never drops, deterministic timestamps). See `nodes::lab::recorder`.

#[path = "common/mod.rs"]
mod common;

use clap::Parser;
use nodes::shell::Mode;
use std::path::PathBuf;

#[derive(Parser)]
#[command(about = "Session recorder node: every lab channel into an LCM log")]
struct Args {
    #[command(flatten)]
    common: common::Common,
    /// The LCM log to write.
    #[arg(long)]
    out: PathBuf,
}

fn main() -> anyhow::Result<()> {
    common::init_logging();
    let a = Args::parse();
    let node = nodes::lab::recorder::Recorder::create(&a.out)?;
    nodes::shell::run(node, &a.common.shell(Mode::Follower))?;
    Ok(())
}
