//! The node runtime: nodes are deterministic state machines, executors feed them.
//!
//! A [`Node`] reacts to messages ([`Node::on_message`]) and periodic timers ([`Node::on_timer`]).
//! It never reads the wall clock, sleeps or spawns threads: the time it sees (`ctx.now()`), its
//! random numbers (`ctx.rng()`, a ChaCha generator seeded from configuration) and its outputs
//! (`ctx.publish_raw`) all go through the [`Context`] an executor hands it. That is what makes a
//! node replayable: feed it the same timed inputs and it publishes the same bytes.
//!
//! [`NodeHost`] is the pure core shared by every executor: it owns a node, its RNG and its timers,
//! and turns "time advanced to t" / "message m at time t" into outputs. Timers have absolute phase
//! (deadlines are multiples of the period since t = 0), so a replay needs no start marker.
//! Executors ([`live`], [`replay`], [`lockstep`]) only decide where inputs and time come from and
//! where outputs go.
//!
//! ```
//! use nodes::runtime::{Context, Node, NodeHost, TimerId};
//! struct Echo;
//! impl Node for Echo {
//!     fn name(&self) -> &str { "echo" }
//!     fn subscriptions(&self) -> Vec<String> { vec!["IN".into()] }
//!     fn on_message(&mut self, ctx: &mut Context<'_>, _ch: &str, data: &[u8]) -> Result<(), String> {
//!         ctx.publish_raw("OUT", data.to_vec());
//!         Ok(())
//!     }
//! }
//! let mut host = NodeHost::new(Echo, 7);
//! let out = host.deliver(1_000, "IN", b"hi");
//! assert_eq!(out[0].channel, "OUT");
//! assert_eq!(out[0].utime, 1_000);
//! ```

pub mod live;
pub mod lockstep;
pub mod replay;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::panic::{catch_unwind, AssertUnwindSafe};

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

/// What a node may touch while handling an event: the clock, its RNG, its outbox.
pub struct Context<'a> {
    now: i64,
    rng: &'a mut ChaCha8Rng,
    out: &'a mut Vec<Outgoing>,
    stop: &'a mut bool,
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
    /// Queues a message for publication.
    pub fn publish_raw(&mut self, channel: &str, data: Vec<u8>) {
        self.out.push(Outgoing { utime: self.now, channel: channel.to_owned(), data });
    }
    /// Asks the executor to stop after this event (e.g. a one-shot tool node).
    pub fn request_stop(&mut self) {
        *self.stop = true;
    }
}

/// A deterministic state machine driven by messages and timers.
pub trait Node {
    /// Name used in logs, heartbeats and the lockstep protocol.
    fn name(&self) -> &str;
    /// Channels to subscribe to (exact names).
    fn subscriptions(&self) -> Vec<String>;
    /// Periodic timers: (id, period in µs). Deadlines are the multiples of the period.
    fn timers(&self) -> Vec<(TimerId, i64)> {
        Vec::new()
    }
    /// One line of status for the heartbeat (what the node is doing, or its last error).
    fn status(&self) -> String {
        String::new()
    }
    /// Called once, before any other event, with the executor's start time.
    fn on_start(&mut self, _ctx: &mut Context<'_>) {}
    /// A message arrived. An `Err` is logged and counted; the node keeps running.
    fn on_message(&mut self, ctx: &mut Context<'_>, channel: &str, data: &[u8]) -> Result<(), String>;
    /// A timer fired (at its deadline: `ctx.now()` is the deadline, not the wall time).
    fn on_timer(&mut self, _ctx: &mut Context<'_>, _id: TimerId) {}
}

/// Counters an executor keeps per node (for heartbeats and reports).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NodeStats {
    /// Messages delivered.
    pub received: u64,
    /// Messages published.
    pub published: u64,
    /// Handler errors (malformed input etc.).
    pub errors: u64,
    /// Handler panics caught.
    pub panics: u64,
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

struct Timer {
    id: TimerId,
    period: i64,
    next: i64,
}

/// The executor-independent core: a node plus its RNG, timers and counters.
pub struct NodeHost<N: Node> {
    node: N,
    rng: ChaCha8Rng,
    timers: Vec<Timer>,
    started: bool,
    stop: bool,
    now: i64,
    stats: NodeStats,
    last_error: Option<String>,
    heartbeat_seq: i64,
}

impl<N: Node> NodeHost<N> {
    /// Also publish a `cdsp.heartbeat_t` on [`heartbeat_channel`] every `period` µs of node clock
    /// (deterministic, like any other timer).
    pub fn with_heartbeat(mut self, period: i64) -> Self {
        self.timers.push(Timer { id: HEARTBEAT_TIMER, period: period.max(1), next: i64::MIN });
        self
    }

    fn heartbeat(&mut self, now: i64, out: &mut Vec<Outgoing>) {
        let s = self.stats;
        let state = if self.stats.panics > 0 {
            lcmtypes::cdsp::Heartbeat::DEGRADED
        } else {
            lcmtypes::cdsp::Heartbeat::RUNNING
        };
        let status = match (&self.last_error, self.node.status()) {
            (Some(e), st) if st.is_empty() => format!("last error: {e}"),
            (Some(e), st) => format!("{st}; last error: {e}"),
            (None, st) => st,
        };
        let hb = lcmtypes::cdsp::Heartbeat {
            utime: now,
            node: self.node.name().to_owned(),
            state,
            status,
            sequence: self.heartbeat_seq,
            received: s.received as i64,
            published: s.published as i64,
            errors: (s.errors + s.panics) as i64,
        };
        self.heartbeat_seq += 1;
        use lcmtypes::LcmMessage;
        if let Ok(data) = hb.encode() {
            out.push(Outgoing { utime: now, channel: heartbeat_channel(self.node.name()), data });
            self.stats.published += 1;
        }
    }
    /// Wraps a node; `seed` seeds its RNG.
    pub fn new(node: N, seed: u64) -> Self {
        let timers = node
            .timers()
            .into_iter()
            .map(|(id, period)| Timer { id, period: period.max(1), next: i64::MIN })
            .collect();
        Self {
            node,
            rng: ChaCha8Rng::seed_from_u64(seed),
            timers,
            started: false,
            stop: false,
            now: i64::MIN,
            stats: NodeStats::default(),
            last_error: None,
            heartbeat_seq: 0,
        }
    }

    /// The node.
    pub fn node(&self) -> &N {
        &self.node
    }
    /// The node, mutably (for tests and shells that poke it between events).
    pub fn node_mut(&mut self) -> &mut N {
        &mut self.node
    }
    /// Counters so far.
    pub fn stats(&self) -> NodeStats {
        self.stats
    }
    /// The most recent handler error, if any.
    pub fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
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

    fn ctx_call<R>(
        &mut self,
        now: i64,
        out: &mut Vec<Outgoing>,
        f: impl FnOnce(&mut N, &mut Context<'_>) -> R,
    ) -> Option<R> {
        let before = out.len();
        let mut ctx = Context { now, rng: &mut self.rng, out, stop: &mut self.stop };
        let node = &mut self.node;
        let r = catch_unwind(AssertUnwindSafe(|| f(node, &mut ctx)));
        self.stats.published += (out.len() - before) as u64;
        match r {
            Ok(v) => Some(v),
            Err(p) => {
                let msg = crate::lcm::panic_message(p.as_ref());
                tracing::error!(node = self.node.name(), "handler panicked: {msg}");
                self.stats.panics += 1;
                self.last_error = Some(format!("panic: {msg}"));
                None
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
        self.ctx_call(now, out, |n, ctx| n.on_start(ctx));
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
                self.ctx_call(t, out, |n, ctx| n.on_timer(ctx, id));
            }
        }
        self.now = now.max(self.now);
    }

    /// Delivers one message at time `now` (after firing the timers due by then).
    pub fn deliver(&mut self, now: i64, channel: &str, data: &[u8]) -> Vec<Outgoing> {
        let mut out = Vec::new();
        self.advance_into(now, &mut out);
        self.stats.received += 1;
        let t = self.now;
        if let Some(Err(e)) = self.ctx_call(t, &mut out, |n, ctx| n.on_message(ctx, channel, data)) {
            tracing::warn!(node = self.node.name(), channel, "rejected message: {e}");
            self.stats.errors += 1;
            self.last_error = Some(e);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    /// Publishes a random number on every tick and echoes inputs with the time.
    struct Ticker;
    impl Node for Ticker {
        fn name(&self) -> &str {
            "ticker"
        }
        fn subscriptions(&self) -> Vec<String> {
            vec!["IN".into()]
        }
        fn timers(&self) -> Vec<(TimerId, i64)> {
            vec![(1, 10_000), (2, 25_000)]
        }
        fn on_message(&mut self, ctx: &mut Context<'_>, _ch: &str, data: &[u8]) -> Result<(), String> {
            if data.is_empty() {
                return Err("empty message".into());
            }
            if data == b"panic" {
                panic!("boom");
            }
            let t = ctx.now();
            ctx.publish_raw("ECHO", t.to_le_bytes().to_vec());
            Ok(())
        }
        fn on_timer(&mut self, ctx: &mut Context<'_>, id: TimerId) {
            let r: u32 = ctx.rng().gen();
            ctx.publish_raw(&format!("T{id}"), r.to_le_bytes().to_vec());
        }
    }

    #[test]
    fn timers_have_absolute_phase_and_fire_in_order() {
        let mut h = NodeHost::new(Ticker, 1);
        let out = h.advance_to(55_000);
        // Start at 55 ms: T1 at 60, T2 at 75 not yet; nothing fired at start.
        assert!(out.is_empty());
        let out = h.advance_to(80_000);
        let chans: Vec<_> = out.iter().map(|o| (o.channel.as_str(), o.utime)).collect();
        assert_eq!(chans, vec![("T1", 60_000), ("T1", 70_000), ("T2", 75_000), ("T1", 80_000)]);
    }

    #[test]
    fn same_seed_same_outputs() {
        let run = |seed| {
            let mut h = NodeHost::new(Ticker, seed);
            let mut all = h.advance_to(0);
            all.extend(h.deliver(12_345, "IN", b"x"));
            all.extend(h.advance_to(100_000));
            all
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5), run(6));
    }

    #[test]
    fn heartbeats_carry_counters() {
        use lcmtypes::LcmMessage;
        let mut h = NodeHost::new(Ticker, 1).with_heartbeat(1_000_000);
        h.deliver(1, "IN", b"x");
        let out = h.advance_to(1_000_000);
        let hb: Vec<_> = out.iter().filter(|o| o.channel == "HEARTBEAT_TICKER").collect();
        assert_eq!(hb.len(), 1);
        let m = lcmtypes::cdsp::Heartbeat::decode(&hb[0].data).unwrap();
        assert_eq!((m.node.as_str(), m.received, m.sequence, m.utime), ("ticker", 1, 0, 1_000_000));
    }

    #[test]
    fn errors_and_panics_are_counted_not_fatal() {
        let mut h = NodeHost::new(Ticker, 1);
        // Times 1..3 µs: no timer is due yet (first deadlines 10 ms and 25 ms).
        assert!(h.deliver(1, "IN", b"").is_empty());
        assert!(h.deliver(2, "IN", b"panic").is_empty());
        let out = h.deliver(3, "IN", b"ok");
        assert_eq!(out.len(), 1);
        let s = h.stats();
        assert_eq!((s.received, s.errors, s.panics, s.published), (3, 1, 1, 1));
        assert!(h.last_error().unwrap().contains("boom"));
    }
}
