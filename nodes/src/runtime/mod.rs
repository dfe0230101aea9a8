//! The node runtime: nodes are deterministic state machines, executors feed them.
//!
//! A [`Node`] reacts to decoded messages ([`Node::on_message`], its [`Node::Input`] type) and
//! periodic timers ([`Node::on_timer`]). It never reads the wall clock, sleeps, spawns threads or
//! writes files: the time it sees (`ctx.now()`), its random numbers (`ctx.rng()`, a ChaCha
//! generator seeded from configuration), its outputs (`ctx.publish(&CHANNEL, &msg)`) and its
//! files (`ctx.persist(path, bytes)`, see [`persist`]) all go through the [`Context`] an executor
//! hands it. That is what makes a node replayable: feed it the same timed inputs and it publishes
//! the same bytes and asks for the same files.
//!
//! Failures have one policy: every handler returns `Result<(), NodeError>`; an `Err` (a refused
//! input, a message that cannot be encoded, a file that cannot be written) is counted, logged and
//! shown in the next heartbeat, and the node keeps running. A message that does not decode never
//! reaches the node: the host counts it as undecodable. A panic is caught and counted too.
//!
//! [`NodeHost`] is the pure core shared by every executor: it owns a node, its RNG, its timers and
//! its persistence, and turns "time advanced to t" / "message m at time t" into outputs. Timers
//! have absolute phase (deadlines are multiples of the period since t = 0), so a replay needs no
//! start marker. Executors ([`live`], [`replay`], [`lockstep`]) only decide where inputs and time
//! come from and where outputs go.
//!
//! ```
//! use lcmtypes::cdsp::SimClock;
//! use nodes::runtime::{Channel, Context, Node, NodeHost, Typed};
//! use nodes::NodeError;
//! const OUT: Channel<SimClock> = Channel::new("OUT");
//! struct Echo;
//! impl Node for Echo {
//!     type Input = Typed<SimClock>;
//!     fn name(&self) -> &str { "echo" }
//!     fn subscriptions(&self) -> Vec<String> { vec!["IN".into()] }
//!     fn on_message(&mut self, ctx: &mut Context<'_>, m: Typed<SimClock>) -> Result<(), NodeError> {
//!         ctx.publish(&OUT, &m.msg)
//!     }
//! }
//! let mut host = NodeHost::new(Echo, 7);
//! let msg = OUT.encode(&SimClock::new(1, 2)).unwrap();
//! let out = host.deliver(1_000, "IN", &msg);
//! assert_eq!((out[0].channel.as_str(), out[0].utime), ("OUT", 1_000));
//! assert!(host.deliver(2_000, "IN", b"junk").is_empty());
//! assert_eq!(host.stats().undecodable, 1);
//! ```

pub mod channel;
pub mod delivery;
mod host;
pub mod live;
pub mod lockstep;
pub mod persist;
pub mod receive;
pub mod replay;

pub use channel::{Channel, Input, Raw, Typed};
pub use host::NodeHost;

use crate::NodeError;
use persist::{PersistRequest, Persistence};
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;

/// Identifies one of a node's timers.
pub type TimerId = u32;

/// A message a node published, stamped with the node's clock when it was published.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Outgoing {
    /// Clock value (µs) at publication.
    pub utime: i64,
    /// Channel.
    pub channel: String,
    /// Payload bytes.
    pub data: Vec<u8>,
}

/// What a node may touch while handling an event: the clock, its RNG, its outbox, its files.
pub struct Context<'a> {
    now: i64,
    rng: &'a mut ChaCha8Rng,
    out: &'a mut Vec<Outgoing>,
    stop: &'a mut bool,
    persistence: &'a mut Persistence,
}

impl Context<'_> {
    /// The current time in µs (simulated, replayed or wall-clock, as the executor decides).
    pub fn now(&self) -> i64 {
        self.now
    }
    /// The node's seeded random generator.
    pub fn rng(&mut self) -> &mut ChaCha8Rng {
        self.rng
    }
    /// Encodes `msg` and queues it for publication on `channel`. A message that cannot be
    /// encoded is not published and is a [`NodeError::Encode`] (which the handler returns).
    pub fn publish<M: lcmtypes::LcmMessage>(
        &mut self,
        channel: &Channel<M>,
        msg: &M,
    ) -> Result<(), NodeError> {
        let data = channel.encode(msg)?;
        self.publish_raw(channel.name(), data);
        Ok(())
    }
    /// Queues bytes for publication (the runtime's own tests and tools; the lab's nodes publish
    /// typed messages with [`Context::publish`]).
    pub fn publish_raw(&mut self, channel: &str, data: Vec<u8>) {
        self.out.push(Outgoing { utime: self.now, channel: channel.to_owned(), data });
    }
    /// Asks the executor to write `bytes` to `path` and returns when it is done: on disk
    /// ([`persist::write_atomic`]) in live and lockstep runs, recorded without writing in a
    /// replay. Announce what the file holds only after this returned `Ok`.
    pub fn persist(&mut self, path: impl Into<PathBuf>, bytes: Vec<u8>) -> Result<(), NodeError> {
        self.persistence.apply(PersistRequest { utime: self.now, path: path.into(), bytes })
    }
    /// Reads back a file the node persisted earlier (or one that was on disk before it started):
    /// from disk in live and lockstep runs; in a replay, what the node asked to persist, else the
    /// disk. A missing or unreadable file is a [`NodeError::Load`].
    pub fn load(&mut self, path: &std::path::Path) -> Result<Vec<u8>, NodeError> {
        self.persistence.load(path)
    }
    /// Asks the executor to stop after this event (e.g. a one-shot tool node).
    pub fn request_stop(&mut self) {
        *self.stop = true;
    }
}

/// A deterministic state machine driven by decoded messages and timers.
pub trait Node {
    /// What the node receives: usually an enum with one variant per channel
    /// ([`node_input!`](crate::node_input)); [`Raw`] or [`Typed`] for tools and tests.
    type Input: Input;
    /// Name used in logs, heartbeats and the lockstep protocol.
    fn name(&self) -> &str;
    /// Channels to subscribe to (exact names): by default those of [`Node::Input`].
    fn subscriptions(&self) -> Vec<String> {
        <Self::Input as Input>::channels()
    }
    /// Periodic timers: (id, period in µs). Deadlines are the multiples of the period.
    fn timers(&self) -> Vec<(TimerId, i64)> {
        Vec::new()
    }
    /// One line of status for the heartbeat (what the node is doing).
    fn status(&self) -> String {
        String::new()
    }
    /// The node's settings, published once at start on its configuration channel
    /// ([`config_channel`]) so that a log says how the node was set up. `None`: nothing is
    /// published (the runtime's test nodes).
    fn config(&self) -> Option<serde_json::Value> {
        None
    }
    /// Called once, before any other event, with the executor's start time.
    fn on_start(&mut self, _ctx: &mut Context<'_>) -> Result<(), NodeError> {
        Ok(())
    }
    /// A message arrived. An `Err` is logged and counted; the node keeps running.
    fn on_message(&mut self, ctx: &mut Context<'_>, input: Self::Input) -> Result<(), NodeError>;
    /// A timer fired (at its deadline: `ctx.now()` is the deadline, not the wall time). An `Err`
    /// is logged and counted like a handler's.
    fn on_timer(&mut self, _ctx: &mut Context<'_>, _id: TimerId) -> Result<(), NodeError> {
        Ok(())
    }
}

/// Counters an executor keeps per node (for heartbeats and reports).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NodeStats {
    /// Messages delivered (decodable or not).
    pub received: u64,
    /// Messages published.
    pub published: u64,
    /// Handler errors: refused inputs, encode and persist failures.
    pub errors: u64,
    /// Messages that did not decode into the node's input (never handed to the node).
    pub undecodable: u64,
    /// Handler panics caught.
    pub panics: u64,
    /// Live: commands older than their channel's age limit when their turn came (not handed
    /// to the node).
    pub stale: u64,
    /// Live: messages of a full queue channel, refused by the inbox.
    pub overflow: u64,
    /// Live: stream messages replaced by a newer one before the node saw them.
    pub superseded: u64,
}

/// The timer id the host reserves for heartbeats.
pub const HEARTBEAT_TIMER: TimerId = TimerId::MAX;

/// One line for a supervisor's progress display: `t = <node clock> s: <status>` (what `cdsp lab`
/// shows, whether it reads the heartbeat from LCM or from a follower's status file).
pub fn heartbeat_line(h: &lcmtypes::cdsp::Heartbeat) -> String {
    format!("t = {:.0} s: {}", h.utime as f64 * 1e-6, h.status)
}

/// The channel a node's heartbeats go to: one channel per node, so every channel has exactly one
/// publisher (which the lockstep ordering relies on). `lcm-spy` shows them side by side.
pub fn heartbeat_channel(node: &str) -> String {
    format!("HEARTBEAT_{}", node.to_ascii_uppercase())
}

/// The channel a node's configuration goes to at start ([`Node::config`]), one per node like
/// the heartbeats.
pub fn config_channel(node: &str) -> String {
    format!("CONFIG_{}", node.to_ascii_uppercase())
}

#[cfg(test)]
mod tests;
