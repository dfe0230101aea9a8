//! `cdsp node NAME --spec FILE`: runs one node of a session on this machine, the per-host start
//! command of a multi-host lab (what `cdsp lab --systemd` units and `cdsp lab` itself run). It
//! replaces itself with the node's binary (next to `cdsp`) given `--spec FILE`, so the process's
//! command line names the node and signals reach it directly.
//!
//! ```text
//! robot-pc$ cdsp node demonstrator --spec lab.toml &
//! robot-pc$ cdsp node baxter_driver --spec lab.toml     # the lockstep master, last
//! ws$       cdsp node trainer --spec lab.toml
//! ```

use anyhow::{bail, Context as _};
use nodes::lab::registry::LabNode;
use nodes::lab::spec::SessionSpec;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct NodeArgs {
    /// The node: baxter_driver, demo_logger, trainer, pose_generator, demonstrator,
    /// session_recorder.
    pub name: String,
    /// The session spec (every host of the session uses the same file, with `lcm.port` set).
    #[arg(long)]
    pub spec: PathBuf,
}

pub fn run(a: NodeArgs) -> anyhow::Result<()> {
    let Some(node) = LabNode::from_name(&a.name) else {
        let names: Vec<&str> = LabNode::ALL.iter().map(|n| n.name()).collect();
        bail!("unknown node {:?}; nodes are: {}", a.name, names.join(", "));
    };
    // Refuse a bad spec here, with its key, rather than in the node's log.
    let spec = SessionSpec::load(&a.spec)?;
    spec.url()?;
    let exe = std::env::current_exe().context("locating the cdsp binary")?;
    let bin = exe.parent().context("cdsp has no parent directory")?.join(node.name());
    if !bin.exists() {
        bail!("node binary {} is missing: build it with `cargo build --release --workspace`", bin.display());
    }
    let err = std::process::Command::new(&bin).arg("--spec").arg(&a.spec).exec();
    Err(err).with_context(|| format!("starting {}", bin.display()))
}
