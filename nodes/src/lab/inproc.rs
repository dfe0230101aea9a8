//! The whole lab in one process, on the lockstep protocol with an in-memory bus: the same nodes
//! and the same tick semantics as the multi-process lab over udpm, without sockets. Used by
//! tests and for quick experiments; `cdsp lab` runs the real multi-process deployment.
//!
//! Every message is logged with the node that published it ([`Published`]), which is what the
//! registry's tests check the nodes' traffic against.

use super::demo_logger::DemoLogger;
use super::demonstrator::{Demonstrator, SessionConfig, TaskReport};
use super::driver::{BaxterDriver, DriverConfig};
use super::generator::{GeneratorConfig, PoseGenerator};
use super::registry::LabNode;
use super::spec::derive_seed;
use super::trainer::Trainer;
use crate::runtime::lockstep::{Follower, Master, SIM_CLOCK_CHANNEL};
use crate::runtime::{Node, NodeHost, Outgoing};
use crate::NodeError;
use std::collections::BTreeSet;

/// One message of the session and the node that published it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Published {
    /// The publisher.
    pub node: LabNode,
    /// The message.
    pub msg: Outgoing,
}

/// What a session produced.
#[derive(Debug, Clone)]
pub struct Session {
    /// The demonstrator's per-task reports.
    pub reports: Vec<TaskReport>,
    /// Every message published, in publication order.
    pub log: Vec<Published>,
    /// Each node's subscriptions, as its executor subscribed them.
    pub subscriptions: Vec<(LabNode, Vec<String>)>,
}

impl Session {
    /// The messages of `channel`, in order.
    pub fn on(&self, channel: &str) -> impl Iterator<Item = &Outgoing> + '_ {
        let channel = channel.to_owned();
        self.log.iter().filter(move |p| p.msg.channel == channel).map(|p| &p.msg)
    }
}

/// Anything that can be a lockstep follower here (type-erased).
trait AnyFollower {
    fn node(&self) -> LabNode;
    fn subs(&self) -> &BTreeSet<String>;
    fn buffer(&mut self, ch: String, d: Vec<u8>);
    fn clock(&mut self, d: &[u8]) -> Vec<Outgoing>;
}

struct Hosted<N: Node> {
    node: LabNode,
    follower: Follower<N>,
    subs: BTreeSet<String>,
}

impl<N: Node> AnyFollower for Hosted<N> {
    fn node(&self) -> LabNode {
        self.node
    }
    fn subs(&self) -> &BTreeSet<String> {
        &self.subs
    }
    fn buffer(&mut self, ch: String, d: Vec<u8>) {
        self.follower.buffer(ch, d)
    }
    fn clock(&mut self, d: &[u8]) -> Vec<Outgoing> {
        self.follower.on_clock(d).into_iter().flat_map(|s| s.outputs).collect()
    }
}

fn follower<N: Node + 'static>(node: LabNode, n: N, seed: u64) -> Box<dyn AnyFollower> {
    let subs = n.subscriptions().into_iter().collect();
    Box::new(Hosted { node, follower: Follower::new(NodeHost::new(n, seed).with_heartbeat(1_000_000)), subs })
}

/// Runs a session in-process: the demonstrator's reports and every message published, or an
/// error if it did not finish within `max_ticks`. Node seeds derive from `seed` as in `cdsp lab`
/// ([`derive_seed`]). With `data_dir`, demonstrations and models are
/// persisted under it (`demos/`, `models/`).
pub fn run(
    session: SessionConfig,
    seed: u64,
    max_ticks: i64,
    data_dir: Option<std::path::PathBuf>,
) -> Result<Session, NodeError> {
    let driver = BaxterDriver::new(DriverConfig { test_channels: true, ..DriverConfig::default() })?;
    let driver_subs = driver.subscriptions();
    let seed_of = |n| derive_seed(seed, n);
    let mut master = Master::new(
        NodeHost::new(driver, seed_of(LabNode::BaxterDriver)).with_heartbeat(1_000_000),
        Vec::<String>::new(),
        0,
        10_000,
    );
    let demos_dir = data_dir.as_ref().map(|d| d.join("demos"));
    let models_dir = data_dir.as_ref().map(|d| d.join("models"));
    let mut fs: Vec<Box<dyn AnyFollower>> = vec![
        follower(
            LabNode::DemoLogger,
            DemoLogger::new(robot::Arm::Left, demos_dir)?,
            seed_of(LabNode::DemoLogger),
        ),
        follower(LabNode::Trainer, Trainer::new(models_dir, Vec::new()), seed_of(LabNode::Trainer)),
        follower(
            LabNode::PoseGenerator,
            PoseGenerator::new(GeneratorConfig::default()),
            seed_of(LabNode::PoseGenerator),
        ),
    ];
    // The demonstrator is a follower too, but we keep a handle to read its reports.
    let demo = Demonstrator::new(session)?;
    let demo_subs: BTreeSet<String> = demo.subscriptions().into_iter().collect();
    let mut dem =
        Follower::new(NodeHost::new(demo, seed_of(LabNode::Demonstrator)).with_heartbeat(1_000_000));
    let mut subscriptions = vec![(LabNode::BaxterDriver, driver_subs)];
    subscriptions.extend(fs.iter().map(|f| (f.node(), f.subs().iter().cloned().collect())));
    subscriptions.push((LabNode::Demonstrator, demo_subs.iter().cloned().collect()));
    let mut log = Vec::new();
    let mut pending: Vec<Published> = Vec::new();
    let deliver = |fs: &mut Vec<Box<dyn AnyFollower>>, dem: &mut Follower<Demonstrator>, o: &Outgoing| {
        for f in fs.iter_mut() {
            if f.subs().contains(&o.channel) {
                f.buffer(o.channel.clone(), o.data.clone());
            }
        }
        if demo_subs.contains(&o.channel) {
            dem.buffer(o.channel.clone(), o.data.clone());
        }
    };
    for _ in 0..max_ticks {
        // Messages followers published last tick reach the master's buffer and every follower.
        for p in pending.drain(..) {
            master.on_message(&p.msg.channel, &p.msg.data);
            deliver(&mut fs, &mut dem, &p.msg);
        }
        if master.host().stop_requested() || dem.host().node().done() {
            return Ok(Session { reports: dem.host().node().reports().to_vec(), log, subscriptions });
        }
        let out = master.begin_tick();
        let clock = out.iter().find(|o| o.channel == SIM_CLOCK_CHANNEL).expect("clock").data.clone();
        for o in out.iter().filter(|o| o.channel != SIM_CLOCK_CHANNEL) {
            deliver(&mut fs, &mut dem, o);
        }
        log.extend(out.into_iter().map(|msg| Published { node: LabNode::BaxterDriver, msg }));
        for f in fs.iter_mut() {
            let node = f.node();
            pending.extend(f.clock(&clock).into_iter().map(|msg| Published { node, msg }));
        }
        for s in dem.on_clock(&clock) {
            pending.extend(s.outputs.into_iter().map(|msg| Published { node: LabNode::Demonstrator, msg }));
        }
        log.extend(pending.iter().cloned());
    }
    Err(NodeError::rejected("the in-process session", format!("did not finish within {max_ticks} ticks")))
}
