//! [`NodeHost`]: one node with its RNG, timers, persistence and counters; the core every executor
//! shares (see the module docs of [`crate::runtime`]).

use super::persist::{PersistRequest, Persistence};
use super::HEARTBEAT_TIMER;
use super::{config_channel, heartbeat_channel, Context, Input, Node, NodeStats, Outgoing, TimerId};
use crate::NodeError;
use lcmtypes::{cdsp, LcmMessage};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::panic::{catch_unwind, AssertUnwindSafe};

struct Timer {
    id: TimerId,
    period: i64,
    next: i64,
}

/// The executor-independent core: a node plus its RNG, timers, persistence and counters.
pub struct NodeHost<N: Node> {
    node: N,
    seed: u64,
    rng: ChaCha8Rng,
    timers: Vec<Timer>,
    heartbeat_us: i64,
    persistence: Persistence,
    started: bool,
    stop: bool,
    now: i64,
    stats: NodeStats,
    last_error: Option<String>,
    heartbeat_seq: i64,
    /// Refused + dropped at the previous heartbeat (the rate is over one heartbeat period).
    bad_at_last_heartbeat: u64,
    warnings: WarnLimiter,
    /// What the executor's transport adds to the heartbeat (live: messages awaiting an
    /// acknowledgement).
    transport_status: String,
}

/// At most [`WARN_BURST`] warning lines per [`WARN_PERIOD_US`] of node clock; the rest are
/// counted and summed up in one line when the next period starts (a flood must not fill a disk).
#[derive(Default)]
struct WarnLimiter {
    window: i64,
    logged: u32,
    suppressed: u64,
}

/// Warning lines a node logs per period at most.
pub const WARN_BURST: u32 = 5;
/// The period of [`WARN_BURST`] (µs of node clock).
pub const WARN_PERIOD_US: i64 = 1_000_000;
/// Refused plus dropped messages per second (over a heartbeat period) above which a node's
/// heartbeat says DEGRADED.
pub const DEGRADED_PER_S: f64 = 20.0;

impl WarnLimiter {
    /// Whether to log a line at `now`; first logs the summary of a finished period.
    fn allow(&mut self, node: &str, now: i64) -> bool {
        let w = now.div_euclid(WARN_PERIOD_US);
        if w != self.window {
            if self.suppressed > 0 {
                tracing::warn!(
                    node,
                    "{} more warnings not logged in the previous second(s)",
                    self.suppressed
                );
            }
            *self = WarnLimiter { window: w, logged: 0, suppressed: 0 };
        }
        if self.logged < WARN_BURST {
            self.logged += 1;
            true
        } else {
            self.suppressed += 1;
            false
        }
    }
}

impl<N: Node> NodeHost<N> {
    /// Wraps a node; `seed` seeds its RNG. Files it persists are written to disk
    /// ([`Persistence::Disk`]).
    pub fn new(node: N, seed: u64) -> Self {
        let timers = node
            .timers()
            .into_iter()
            .map(|(id, period)| Timer { id, period: period.max(1), next: i64::MIN })
            .collect();
        Self {
            node,
            seed,
            rng: ChaCha8Rng::seed_from_u64(seed),
            timers,
            heartbeat_us: 0,
            persistence: Persistence::Disk,
            started: false,
            stop: false,
            now: i64::MIN,
            stats: NodeStats::default(),
            last_error: None,
            heartbeat_seq: 0,
            bad_at_last_heartbeat: 0,
            warnings: WarnLimiter::default(),
            transport_status: String::new(),
        }
    }

    /// Also publish a `cdsp.heartbeat_t` on [`heartbeat_channel`] every `period` µs of node clock
    /// (deterministic, like any other timer).
    pub fn with_heartbeat(mut self, period: i64) -> Self {
        self.heartbeat_us = period.max(1);
        self.timers.push(Timer { id: HEARTBEAT_TIMER, period: self.heartbeat_us, next: i64::MIN });
        self
    }

    /// Apply the node's persist requests this way (the replay executor records them).
    pub fn with_persistence(mut self, p: Persistence) -> Self {
        self.persistence = p;
        self
    }

    /// The node.
    pub fn node(&self) -> &N {
        &self.node
    }
    /// The node, mutably (for tests and shells that poke it between events).
    pub fn node_mut(&mut self) -> &mut N {
        &mut self.node
    }
    /// The seed of the node's RNG.
    pub fn seed(&self) -> u64 {
        self.seed
    }
    /// Counters so far.
    pub fn stats(&self) -> NodeStats {
        self.stats
    }
    /// The most recent handler error or undecodable message, as text.
    pub fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }
    /// The persist requests recorded so far ([`Persistence::Record`]; empty when writing to disk).
    pub fn persisted(&self) -> &[PersistRequest] {
        self.persistence.recorded()
    }
    /// Whether the node asked to stop.
    pub fn stop_requested(&self) -> bool {
        self.stop
    }
    /// The clock value of the last event.
    pub fn now(&self) -> i64 {
        self.now
    }
    /// The earliest pending timer deadline, if the node has timers.
    pub fn next_deadline(&self) -> Option<i64> {
        self.timers.iter().map(|t| t.next).min()
    }

    fn record_error(&mut self, e: &NodeError, what: &str) {
        if e.is_undecodable() {
            self.stats.undecodable += 1;
        } else {
            self.stats.errors += 1;
        }
        if self.warnings.allow(self.node.name(), self.now) {
            tracing::warn!(node = self.node.name(), "{what}: {e}");
        }
        self.last_error = Some(e.to_string());
    }

    /// Counts messages the executor did not deliver (the live inbox: stale commands, full
    /// queues, superseded stream messages); they show in the heartbeat.
    pub fn count_drops(&mut self, stale: u64, overflow: u64, superseded: u64) {
        self.stats.stale += stale;
        self.stats.overflow += overflow;
        self.stats.superseded += superseded;
    }

    /// A failure of the executor's transport on the node's behalf (live: a message no peer
    /// acknowledged): counted and shown like a handler's error.
    pub fn transport_error(&mut self, what: &str) {
        self.stats.errors += 1;
        if self.warnings.allow(self.node.name(), self.now) {
            tracing::warn!(node = self.node.name(), "{what}");
        }
        self.last_error = Some(what.to_owned());
    }

    /// What the next heartbeats say about the executor's transport ("" for nothing).
    pub fn set_transport_status(&mut self, status: String) {
        self.transport_status = status;
    }

    fn refused_and_dropped(&self) -> u64 {
        let s = self.stats;
        s.errors + s.undecodable + s.panics + s.stale + s.overflow + s.superseded
    }

    fn heartbeat(&mut self, now: i64, out: &mut Vec<Outgoing>) {
        let s = self.stats;
        let bad = self.refused_and_dropped();
        let recent = bad - self.bad_at_last_heartbeat;
        self.bad_at_last_heartbeat = bad;
        let rate = recent as f64 / (self.heartbeat_us.max(1) as f64 * 1e-6);
        let degraded = s.panics > 0 || rate > DEGRADED_PER_S;
        let state = if degraded { cdsp::Heartbeat::DEGRADED } else { cdsp::Heartbeat::RUNNING };
        let mut status = self.node.status();
        if s.undecodable > 0 {
            let sep = if status.is_empty() { "" } else { "; " };
            status = format!("{status}{sep}{} undecodable", s.undecodable);
        }
        if s.stale + s.overflow + s.superseded > 0 {
            let sep = if status.is_empty() { "" } else { "; " };
            status = format!(
                "{status}{sep}dropped {} stale, {} overflow, {} superseded",
                s.stale, s.overflow, s.superseded
            );
        }
        if !self.transport_status.is_empty() {
            let sep = if status.is_empty() { "" } else { "; " };
            status = format!("{status}{sep}{}", self.transport_status);
        }
        if degraded && s.panics == 0 {
            status = format!(
                "DEGRADED: {recent} refused or dropped in the last {:.1} s; {status}",
                self.heartbeat_us as f64 * 1e-6
            );
        }
        if let Some(e) = &self.last_error {
            status = if status.is_empty() {
                format!("last error: {e}")
            } else {
                format!("{status}; last error: {e}")
            };
        }
        let hb = cdsp::Heartbeat {
            utime: now,
            node: self.node.name().to_owned(),
            state,
            status,
            sequence: self.heartbeat_seq,
            received: s.received as i64,
            published: s.published as i64,
            errors: (s.errors + s.undecodable + s.panics) as i64,
        };
        self.heartbeat_seq += 1;
        self.publish_own(now, heartbeat_channel(self.node.name()), hb.encode(), out);
    }

    /// Publishes the node's configuration ([`Node::config`]) as a `cdsp.node_config_t`.
    fn config(&mut self, now: i64, out: &mut Vec<Outgoing>) {
        let Some(settings) = self.node.config() else { return };
        let msg = cdsp::NodeConfig {
            utime: now,
            node: self.node.name().to_owned(),
            seed: self.seed as i64,
            heartbeat_us: self.heartbeat_us,
            settings: settings.to_string(),
        };
        self.publish_own(now, config_channel(self.node.name()), msg.encode(), out);
    }

    /// A message the host publishes for the node (heartbeat, configuration): counted as the
    /// node's; an encode failure is counted as its error.
    fn publish_own(
        &mut self,
        now: i64,
        channel: String,
        data: Result<Vec<u8>, lcmtypes::EncodeError>,
        out: &mut Vec<Outgoing>,
    ) {
        match data {
            Ok(data) => {
                out.push(Outgoing { utime: now, channel, data });
                self.stats.published += 1;
            }
            Err(source) => {
                let e =
                    NodeError::Encode { channel, type_name: "the host's message", source: Box::new(source) };
                self.record_error(&e, "not published");
            }
        }
    }

    fn ctx_call(
        &mut self,
        now: i64,
        out: &mut Vec<Outgoing>,
        what: &str,
        f: impl FnOnce(&mut N, &mut Context<'_>) -> Result<(), NodeError>,
    ) {
        let before = out.len();
        let mut ctx = Context {
            now,
            rng: &mut self.rng,
            out,
            stop: &mut self.stop,
            persistence: &mut self.persistence,
        };
        let node = &mut self.node;
        let r = catch_unwind(AssertUnwindSafe(|| f(node, &mut ctx)));
        self.stats.published += (out.len() - before) as u64;
        match r {
            Ok(Ok(())) => {}
            Ok(Err(e)) => self.record_error(&e, what),
            Err(p) => {
                let msg = crate::lcm::panic_message(p.as_ref());
                tracing::error!(node = self.node.name(), "handler panicked: {msg}");
                self.stats.panics += 1;
                self.last_error = Some(format!("panic: {msg}"));
            }
        }
    }

    fn ensure_started(&mut self, now: i64, out: &mut Vec<Outgoing>) {
        if self.started {
            return;
        }
        self.started = true;
        self.now = now;
        for t in &mut self.timers {
            // First deadline: the first multiple of the period at or after the start time.
            t.next = now.div_euclid(t.period) * t.period;
            if t.next < now {
                t.next += t.period;
            }
        }
        self.config(now, out);
        self.ctx_call(now, out, "start failed", |n, ctx| n.on_start(ctx));
    }

    /// Advances the clock to `now`, firing every timer due at or before it, in deadline order
    /// (ties by timer id). Returns what the node published.
    pub fn advance_to(&mut self, now: i64) -> Vec<Outgoing> {
        let mut out = Vec::new();
        self.advance_into(now, &mut out);
        out
    }

    fn advance_into(&mut self, now: i64, out: &mut Vec<Outgoing>) {
        self.ensure_started(now, out);
        loop {
            let due = self
                .timers
                .iter()
                .enumerate()
                .filter(|(_, t)| t.next <= now)
                .min_by_key(|(_, t)| (t.next, t.id))
                .map(|(i, _)| i);
            let Some(i) = due else { break };
            let (id, at) = (self.timers[i].id, self.timers[i].next);
            self.timers[i].next += self.timers[i].period;
            self.now = at.max(self.now);
            let t = self.now;
            if id == HEARTBEAT_TIMER {
                self.heartbeat(t, out);
            } else {
                self.ctx_call(t, out, "timer failed", |n, ctx| n.on_timer(ctx, id));
            }
        }
        self.now = now.max(self.now);
    }

    /// Delivers one message at time `now` (after firing the timers due by then): decoded into
    /// the node's input, or counted as undecodable.
    pub fn deliver(&mut self, now: i64, channel: &str, data: &[u8]) -> Vec<Outgoing> {
        let mut out = Vec::new();
        self.advance_into(now, &mut out);
        self.stats.received += 1;
        let t = self.now;
        match N::Input::decode(channel, data) {
            Ok(input) => self.ctx_call(t, &mut out, "rejected message", |n, ctx| n.on_message(ctx, input)),
            Err(e) => self.record_error(&e, "undecodable message"),
        }
        out
    }
}
