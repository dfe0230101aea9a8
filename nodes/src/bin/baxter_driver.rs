//! `baxter_driver`: the Baxter driver node (IK + the joint-tracking emulator). In lockstep mode it
//! owns the simulated world clock and waits for the named followers every tick.

#[path = "common/mod.rs"]
mod common;

use clap::Parser;
use nodes::lab::driver::{BaxterDriver, DriverConfig};
use nodes::lab::registry::LabNode;
use nodes::shell::Mode;

#[derive(Parser)]
#[command(about = "Baxter driver node: joint/pose commands in, joint and endpoint state out")]
struct Args {
    #[command(flatten)]
    common: common::Common,
    /// Lockstep: the follower nodes to wait for each tick (comma separated).
    #[arg(long, value_delimiter = ',')]
    followers: Vec<String>,
    /// Lockstep: stop after this many ticks (10 ms each).
    #[arg(long, default_value_t = i64::MAX)]
    max_ticks: i64,
    /// Lockstep: pace the simulated clock to the wall clock.
    #[arg(long)]
    realtime: bool,
    /// Seed of the emulator's measurement noise.
    #[arg(long, default_value_t = 0)]
    noise_seed: u64,
    /// Standard deviation of the joint-angle measurement noise (rad).
    #[arg(long, default_value_t = 0.0)]
    noise_rad: f64,
    /// Act on PERTURB and SESSION_END, which anyone on the group can send (on by itself with
    /// --lockstep; off otherwise: a live driver refuses them).
    #[arg(long)]
    test_channels: bool,
}

fn main() -> anyhow::Result<()> {
    common::init_logging();
    let a = Args::parse();
    let spec_run = common::run_from_spec(&a.common, LabNode::BaxterDriver, |s| {
        Ok(BaxterDriver::new(s.driver_config())?)
    });
    if spec_run?.is_some() {
        return Ok(());
    }
    let mut cfg = DriverConfig::default();
    cfg.emulator.seed = a.noise_seed;
    cfg.emulator.position_noise_std = a.noise_rad;
    cfg.test_channels = a.test_channels || a.common.lockstep;
    let node = BaxterDriver::new(cfg)?;
    let opts = a.common.shell(Mode::Master {
        followers: a.followers.clone(),
        max_ticks: a.max_ticks,
        realtime: a.realtime,
    });
    nodes::shell::run(node, &opts)?;
    Ok(())
}
