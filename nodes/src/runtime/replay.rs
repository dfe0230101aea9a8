//! Replay executor: feed a node from an LCM log, with the clock set from each event's timestamp.
//!
//! Reads through LCM's event-log API (not the `file://` provider, which paces by wall clock and
//! invents receive times). Events on channels the node subscribes to are delivered; every event
//! advances the clock (so timers fire where they fired in the recorded run). In
//! [`ReplayMode::Lockstep`] messages are buffered and delivered in canonical order at each
//! simulated-clock tick, exactly as the lockstep executor does live. Files the node asks to
//! persist are recorded, not written ([`ReplayRun::persisted`]): a replay touches no disk.
//!
//! ```no_run
//! # use nodes::runtime::{replay::{replay_log, ReplayMode}, Node};
//! # fn f<N: Node>(node: N) {
//! let run = replay_log(node, "session.lcmlog".as_ref(), 42, ReplayMode::Live).unwrap();
//! println!("{} messages out", run.outputs.len());
//! # }
//! ```

use super::lockstep::{Follower, SIM_CLOCK_CHANNEL};
use super::persist::{PersistRequest, Persistence};
use super::{Node, NodeHost, NodeStats, Outgoing};
use crate::lcm::eventlog::{EventLog, LogEvent};
use crate::lcm::LcmError;
use std::collections::BTreeSet;
use std::path::Path;

/// How inputs are turned into deliveries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplayMode {
    /// Deliver each event at its timestamp (the live executor's semantics).
    Live,
    /// Buffer events and deliver them at simulated-clock ticks (the lockstep executor's).
    Lockstep,
}

/// What a replay produced.
#[derive(Debug, Clone)]
pub struct ReplayRun {
    /// Everything the node published, in order, stamped with its clock.
    pub outputs: Vec<Outgoing>,
    /// Every file the node asked to persist, in order (none was written).
    pub persisted: Vec<PersistRequest>,
    /// Counters.
    pub stats: NodeStats,
}

/// Replays a log into `node` (RNG seeded with `seed`).
pub fn replay_log<N: Node>(node: N, log: &Path, seed: u64, mode: ReplayMode) -> Result<ReplayRun, LcmError> {
    let mut reader = EventLog::open(log)?;
    let events = std::iter::from_fn(move || reader.read_next().transpose());
    replay_events(node, events, seed, mode)
}

/// Replays a sequence of events (from a log or built in memory).
pub fn replay_events<N: Node, I>(
    node: N,
    events: I,
    seed: u64,
    mode: ReplayMode,
) -> Result<ReplayRun, LcmError>
where
    I: IntoIterator<Item = Result<LogEvent, LcmError>>,
{
    replay_host(NodeHost::new(node, seed), events, mode)
}

/// As [`replay_events`], with a prepared host (e.g. with the heartbeat period of the recorded
/// run). Its persistence is replaced by a record.
pub fn replay_host<N: Node, I>(host: NodeHost<N>, events: I, mode: ReplayMode) -> Result<ReplayRun, LcmError>
where
    I: IntoIterator<Item = Result<LogEvent, LcmError>>,
{
    let host = host.with_persistence(Persistence::Record(Vec::new()));
    let subs: BTreeSet<String> = host.node().subscriptions().into_iter().collect();
    let mut outputs = Vec::new();
    match mode {
        ReplayMode::Live => {
            let mut host = host;
            for ev in events {
                let ev = ev?;
                // Events from before the node's clock (e.g. out-of-order logger stamps) are
                // delivered at the node's current time, as the live executor does.
                let t = ev.timestamp.max(host.now());
                if subs.contains(&ev.channel) {
                    outputs.extend(host.deliver(t, &ev.channel, &ev.data));
                } else {
                    outputs.extend(host.advance_to(t));
                }
                if host.stop_requested() {
                    break;
                }
            }
            Ok(ReplayRun { outputs, persisted: host.persisted().to_vec(), stats: host.stats() })
        }
        ReplayMode::Lockstep => {
            let mut f = Follower::new(host);
            for ev in events {
                let ev = ev?;
                if ev.channel == SIM_CLOCK_CHANNEL {
                    for step in f.on_clock(&ev.data) {
                        outputs.extend(step.outputs);
                    }
                } else if subs.contains(&ev.channel) {
                    // A tick waits for the messages its clock announced, wherever the logger
                    // put them.
                    f.buffer(ev.channel, ev.data);
                    if let Some(step) = f.try_step() {
                        outputs.extend(step.outputs);
                    }
                }
                if f.host().stop_requested() {
                    break;
                }
            }
            let h = f.host();
            Ok(ReplayRun { outputs, persisted: h.persisted().to_vec(), stats: h.stats() })
        }
    }
}
