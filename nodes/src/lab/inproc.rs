//! The whole lab in one process, on the lockstep protocol with an in-memory bus: the same nodes
//! and the same tick semantics as the multi-process lab over udpm, without sockets. Used by
//! tests and for quick experiments; `cdsp lab` runs the real multi-process deployment.

use super::demo_logger::DemoLogger;
use super::demonstrator::{Demonstrator, SessionConfig, TaskReport};
use super::driver::{BaxterDriver, DriverConfig};
use super::generator::{GeneratorConfig, PoseGenerator};
use super::trainer::Trainer;
use crate::runtime::lockstep::{Follower, Master, SIM_CLOCK_CHANNEL};
use crate::runtime::{Node, NodeHost, Outgoing};
use std::collections::BTreeSet;

/// Anything that can be a lockstep follower here (type-erased).
trait AnyFollower {
    fn subs(&self) -> BTreeSet<String>;
    fn buffer(&mut self, ch: String, d: Vec<u8>);
    fn clock(&mut self, d: &[u8]) -> Vec<Outgoing>;
}

impl<N: Node> AnyFollower for (Follower<N>, BTreeSet<String>) {
    fn subs(&self) -> BTreeSet<String> {
        self.1.clone()
    }
    fn buffer(&mut self, ch: String, d: Vec<u8>) {
        self.0.buffer(ch, d)
    }
    fn clock(&mut self, d: &[u8]) -> Vec<Outgoing> {
        self.0.on_clock(d).into_iter().flat_map(|s| s.outputs).collect()
    }
}

fn follower<N: Node + 'static>(n: N, seed: u64) -> Box<dyn AnyFollower> {
    let subs = n.subscriptions().into_iter().collect();
    Box::new((Follower::new(NodeHost::new(n, seed).with_heartbeat(1_000_000)), subs))
}

/// Runs a session in-process; returns the demonstrator's reports and every message published
/// (in publication order), or an error if it did not finish within `max_ticks`.
pub fn run(
    session: SessionConfig,
    seed: u64,
    max_ticks: i64,
    data_dir: Option<std::path::PathBuf>,
) -> Result<(Vec<TaskReport>, Vec<Outgoing>), String> {
    let driver = BaxterDriver::new(DriverConfig::default()).map_err(|e| e.to_string())?;
    let mut master =
        Master::new(NodeHost::new(driver, seed).with_heartbeat(1_000_000), Vec::<String>::new(), 0, 10_000);
    let demos_dir = data_dir.as_ref().map(|d| d.join("demos"));
    let models_dir = data_dir.as_ref().map(|d| d.join("models"));
    let mut fs: Vec<Box<dyn AnyFollower>> = vec![
        follower(DemoLogger::new(robot::Arm::Left, demos_dir).map_err(|e| e.to_string())?, seed + 1),
        follower(Trainer::new(models_dir, Vec::new()), seed + 2),
        follower(PoseGenerator::new(GeneratorConfig::default()), seed + 3),
    ];
    // The demonstrator is a follower too, but we keep a handle to read its reports.
    let demo = Demonstrator::new(session)?;
    let demo_subs: BTreeSet<String> = demo.subscriptions().into_iter().collect();
    let mut dem = Follower::new(NodeHost::new(demo, seed + 4).with_heartbeat(1_000_000));
    let mut log = Vec::new();
    let mut pending: Vec<Outgoing> = Vec::new();
    for _ in 0..max_ticks {
        // Messages followers published last tick reach the master's buffer and every follower.
        for o in pending.drain(..) {
            master.on_message(&o.channel, &o.data);
            for f in fs.iter_mut() {
                if f.subs().contains(&o.channel) {
                    f.buffer(o.channel.clone(), o.data.clone());
                }
            }
            if demo_subs.contains(&o.channel) {
                dem.buffer(o.channel.clone(), o.data.clone());
            }
        }
        if master.host().stop_requested() || dem.host().node().done() {
            return Ok((dem.host().node().reports().to_vec(), log));
        }
        let out = master.begin_tick();
        let clock = out.iter().find(|o| o.channel == SIM_CLOCK_CHANNEL).expect("clock").data.clone();
        for o in &out {
            if o.channel == SIM_CLOCK_CHANNEL {
                continue;
            }
            for f in fs.iter_mut() {
                if f.subs().contains(&o.channel) {
                    f.buffer(o.channel.clone(), o.data.clone());
                }
            }
            if demo_subs.contains(&o.channel) {
                dem.buffer(o.channel.clone(), o.data.clone());
            }
        }
        log.extend(out);
        for f in fs.iter_mut() {
            pending.extend(f.clock(&clock));
        }
        for s in dem.on_clock(&clock) {
            pending.extend(s.outputs);
        }
        log.extend(pending.iter().cloned());
    }
    Err(format!("session did not finish within {max_ticks} ticks"))
}
