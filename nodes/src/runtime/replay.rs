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

use super::lockstep::{Follower, FollowerStep, SIM_CLOCK_CHANNEL, WARMUP_TICK};
use super::persist::{PersistRequest, Persistence};
use super::{Node, NodeHost, NodeStats, Outgoing};
use crate::lcm::eventlog::{EventLog, LogEvent};
use crate::lcm::LcmError;
use lcmtypes::cdsp::SimClock;
use lcmtypes::LcmMessage;
use std::collections::{BTreeMap, BTreeSet, VecDeque};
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
    let located = events.into_iter().enumerate().map(|(i, e)| e.map(|e| (i as u64, e)));
    let run = replay_traced(host, located, mode, TraceOptions::default())?;
    Ok(ReplayRun {
        outputs: run.outputs.into_iter().map(|o| o.out).collect(),
        persisted: run.persisted,
        stats: run.stats,
    })
}

/// One message the replay fed the node.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FedInput {
    /// Where it is in the log (what the caller numbered it).
    pub position: u64,
    /// Its channel …
    pub channel: String,
    /// … and its index among the messages of that channel the node was fed (0-based).
    pub index: u64,
    /// The node's clock when it got it (µs; simulated time in lockstep).
    pub utime: i64,
}

/// An output with where the replay produced it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TracedOutput {
    /// The position of the log event whose handling produced it (an input, or a clock tick).
    pub position: u64,
    /// How many inputs had been fed when it was published.
    pub inputs_before: usize,
    /// The message.
    pub out: Outgoing,
}

/// What [`replay_traced`] produced.
#[derive(Debug, Clone)]
pub struct TracedRun {
    /// Everything the node published, in order.
    pub outputs: Vec<TracedOutput>,
    /// Every message it was fed, in delivery order.
    pub inputs: Vec<FedInput>,
    /// Every file it asked to persist (none was written).
    pub persisted: Vec<PersistRequest>,
    /// Counters.
    pub stats: NodeStats,
    /// The node's clock at the end (µs).
    pub last_utime: i64,
    /// Whether the replay stopped at `until` (rather than at the end of the log or the session).
    pub stopped_at_until: bool,
}

/// Options of [`replay_traced`].
#[derive(Debug, Clone, Default)]
pub struct TraceOptions {
    /// Stop before the first clock tick (lockstep) or event (live) after this time (µs).
    pub until: Option<i64>,
    /// State from before the log's window (a log cut out of a session starts mid-session): these
    /// events are delivered first, in this order, at the first tick's time, outside the tick
    /// accounting (the models a generator drives with, carried into a slice).
    pub prelude: Vec<(u64, LogEvent)>,
    /// Live replay: the node's clock when it started (its configuration message's `utime`).
    /// It starts then, and events stamped earlier, which it cannot have received, are skipped.
    pub start: Option<i64>,
}

/// Replays located events (`(position, event)`, from any reader with its own error type) into a
/// prepared host, recording what the node was fed and where each output came from. This is
/// what `cdsp replay` runs.
pub fn replay_traced<N: Node, I, E>(
    host: NodeHost<N>,
    events: I,
    mode: ReplayMode,
    opts: TraceOptions,
) -> Result<TracedRun, E>
where
    I: IntoIterator<Item = Result<(u64, LogEvent), E>>,
{
    let until = opts.until;
    let mut prelude = Some(opts.prelude);
    let host = host.with_persistence(Persistence::Record(Vec::new()));
    let subs: BTreeSet<String> = host.node().subscriptions().into_iter().collect();
    let mut t = Trace::default();
    let after = |time: i64| until.is_some_and(|u| time > u);
    let mut stopped_at_until = false;
    match mode {
        ReplayMode::Live => {
            let mut host = host;
            if let Some(t0) = opts.start {
                let out = host.advance_to(t0);
                t.emit(0, out);
            }
            for ev in events {
                let (pos, ev) = ev?;
                if opts.start.is_some_and(|t0| ev.timestamp < t0) {
                    continue;
                }
                if after(ev.timestamp) {
                    stopped_at_until = true;
                    break;
                }
                // Events from before the node's clock (e.g. out-of-order logger stamps) are
                // delivered at the node's current time, as the live executor does.
                let time = ev.timestamp.max(host.now());
                for (p, e) in prelude.take().into_iter().flatten() {
                    let out = host.deliver(time, &e.channel, &e.data);
                    t.fed(p, e.channel, host.now());
                    t.emit(p, out);
                }
                let out = if subs.contains(&ev.channel) {
                    let out = host.deliver(time, &ev.channel, &ev.data);
                    t.fed(pos, ev.channel, host.now());
                    out
                } else {
                    host.advance_to(time)
                };
                t.emit(pos, out);
                if host.stop_requested() {
                    break;
                }
            }
            let last_utime = host.now();
            Ok(t.finish(host.persisted().to_vec(), host.stats(), last_utime, stopped_at_until))
        }
        ReplayMode::Lockstep => {
            let mut f = Follower::new(host);
            // Log positions of the buffered, not yet delivered messages, per channel.
            let mut waiting: BTreeMap<String, VecDeque<u64>> = BTreeMap::new();
            for ev in events {
                let (pos, ev) = ev?;
                if ev.channel == SIM_CLOCK_CHANNEL {
                    let clock = SimClock::decode(&ev.data).ok();
                    if let Some(c) = &clock {
                        if c.tick >= 0 && after(c.utime) {
                            stopped_at_until = true;
                            break;
                        }
                        if c.tick == WARMUP_TICK {
                            waiting.clear();
                        }
                        if c.tick >= 0 {
                            for (p, e) in prelude.take().into_iter().flatten() {
                                let out = f.host_mut().deliver(c.utime, &e.channel, &e.data);
                                t.fed(p, e.channel, c.utime);
                                t.emit(p, out);
                            }
                        }
                    }
                    for step in f.on_clock(&ev.data) {
                        t.step(pos, step, &mut waiting);
                    }
                } else if subs.contains(&ev.channel) {
                    // A tick waits for the messages its clock announced, wherever the logger
                    // put them.
                    waiting.entry(ev.channel.clone()).or_default().push_back(pos);
                    f.buffer(ev.channel, ev.data);
                    if let Some(step) = f.try_step() {
                        t.step(pos, step, &mut waiting);
                    }
                }
                if f.host().stop_requested() {
                    break;
                }
            }
            let h = f.host();
            Ok(t.finish(h.persisted().to_vec(), h.stats(), h.now(), stopped_at_until))
        }
    }
}

#[derive(Default)]
struct Trace {
    outputs: Vec<TracedOutput>,
    inputs: Vec<FedInput>,
    /// Inputs fed per channel (each input's index on its channel).
    per_channel: BTreeMap<String, u64>,
}

impl Trace {
    fn fed(&mut self, position: u64, channel: String, utime: i64) {
        let n = self.per_channel.entry(channel.clone()).or_default();
        self.inputs.push(FedInput { position, channel, index: *n, utime });
        *n += 1;
    }

    fn emit(&mut self, position: u64, out: Vec<Outgoing>) {
        let inputs_before = self.inputs.len();
        self.outputs.extend(out.into_iter().map(|out| TracedOutput { position, inputs_before, out }));
    }

    /// A lockstep tick: the follower delivered, channel by channel in the order of
    /// `step.delivered`, the oldest buffered messages.
    fn step(&mut self, position: u64, step: FollowerStep, waiting: &mut BTreeMap<String, VecDeque<u64>>) {
        for (ch, n) in &step.delivered {
            let q = waiting.entry(ch.clone()).or_default();
            for _ in 0..*n {
                let Some(p) = q.pop_front() else { break };
                self.fed(p, ch.clone(), step.utime);
            }
        }
        self.emit(position, step.outputs);
    }

    fn finish(
        self,
        persisted: Vec<PersistRequest>,
        stats: NodeStats,
        last_utime: i64,
        stopped_at_until: bool,
    ) -> TracedRun {
        TracedRun {
            outputs: self.outputs,
            inputs: self.inputs,
            persisted,
            stats,
            last_utime,
            stopped_at_until,
        }
    }
}
