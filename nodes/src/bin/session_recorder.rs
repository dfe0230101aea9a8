//! `session_recorder`: writes every lab channel into an LCM log, in lockstep with the session
//! (never drops, deterministic timestamps). See `nodes::lab::recorder`.

#[path = "common/mod.rs"]
mod common;

use clap::Parser;
use nodes::lab::recorder::Recorder;
use nodes::lab::registry::LabNode;
use nodes::shell::Mode;
use std::path::PathBuf;

#[derive(Parser)]
#[command(about = "Session recorder node: every lab channel into an LCM log")]
struct Args {
    #[command(flatten)]
    common: common::Common,
    /// The LCM log to write; needed without --spec.
    #[arg(long)]
    out: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    common::init_logging();
    let a = Args::parse();
    if common::run_from_spec(&a.common, LabNode::SessionRecorder, |s| {
        Ok(Recorder::create(&s.recorder_out())?)
    })?
    .is_some()
    {
        return Ok(());
    }
    let Some(out) = a.out else { anyhow::bail!("--out FILE is needed (or --spec FILE)") };
    let node = Recorder::create(&out)?;
    nodes::shell::run(node, &a.common.shell(Mode::Follower))?;
    Ok(())
}
