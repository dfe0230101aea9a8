//! Lockstep simulated time: the driver owns the world clock, every other node follows it.
//!
//! Protocol (channels [`SIM_CLOCK_CHANNEL`], [`SIM_ACK_CHANNEL`], types `cdsp.sim_clock_t`,
//! `cdsp.sim_ack_t`):
//! 1. The master (the driver) at tick `n`, time `t`: delivers the messages it buffered during the
//!    previous tick (canonical order), fires its timers due by `t`, publishes its outputs, then
//!    publishes `sim_clock_t { utime: t, tick: n, channels, counts }`: for every channel of the
//!    session, how many messages were published on it since tick 0, its own of tick `n` included.
//! 2. Each follower buffers what it receives. On `sim_clock_t` it waits until it holds as many
//!    messages of each channel it subscribes to as the clock counts, sets its clock to `t`,
//!    delivers exactly those in canonical order (by channel name, arrival order within a
//!    channel), fires its timers due by `t`, publishes its outputs, then
//!    `sim_ack_t { tick: n, node, num_published }`. Later messages wait for their own tick.
//! 3. The master waits until every follower acknowledged tick `n` *and* every message published
//!    for it has reached the master itself (it subscribes to every channel, its own come back by
//!    multicast loop-back; the count is its own publications plus the acks' `num_published`),
//!    then goes to `n + 1`, whose clock therefore counts all of tick `n`.
//!
//! Why this is deterministic across processes: a tick's batch is fixed by the counts in its
//! clock, not by the order in which datagrams from different senders reach a socket (which the
//! kernel does not promise: under load, loop-back delivery is deferred to `ksoftirqd` and a
//! sender migrating between CPUs can have two datagrams overtake each other). What remains
//! assumed is that one channel's messages, which all come from its one publisher, arrive in the
//! order they were sent. A lost datagram stops the session with an error
//! ([`LockstepError::Lost`] at the master, [`LockstepError::Incomplete`] at a follower, after
//! [`MESSAGE_WAIT`]) instead of silently changing it. A log replayed through [`Follower`] gets
//! the same batches wherever the logger put the messages.
//!
//! Acknowledgements travel one of two ways ([`AckPath`]). [`AckPath::Shared`]: on the session's
//! own LCM. [`AckPath::Separate`] (what the nodes use on udpm): on a second LCM (by default the
//! session's port + 1, [`ack_url_for`]) that only the master listens to. Every datagram of a
//! session wakes every process on it, and half of a lab session's datagrams would be acks (four
//! followers, one clock), so keeping them off the session URL halves the kernel's fan-out.
//! `lcm-logger` on the session URL then does not see the acks; record the ack URL with a second
//! logger to watch them.
//!
//! Start-up barrier: before tick 0 the master repeats a warm-up clock ([`WARMUP_TICK`]) until all
//! followers answered it, so no follower misses tick 0's messages. [`END_TICK`] tells followers
//! the session is over.
//!
//! [`Follower`] and [`Master`] are pure (no LCM); [`run_follower`] and [`run_master`] wire them to
//! a live [`Lcm`].

use super::{Node, NodeHost, NodeStats, Outgoing};
use crate::lcm::{Lcm, LcmError, ReceivedMessage};
use crossbeam_channel::Receiver;
use lcmtypes::cdsp::{SimAck, SimClock};
use lcmtypes::LcmMessage;
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::os::fd::RawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Channel of the world clock.
pub const SIM_CLOCK_CHANNEL: &str = "SIM_CLOCK";
/// Channel of the followers' acknowledgements.
pub const SIM_ACK_CHANNEL: &str = "SIM_ACK";
/// Tick number of the start-up barrier.
pub const WARMUP_TICK: i64 = -1;
/// Tick number that ends the session.
pub const END_TICK: i64 = -2;

/// What a follower did for one tick.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FollowerStep {
    /// The tick handled.
    pub tick: i64,
    /// Its simulated time.
    pub utime: i64,
    /// What the node published (the ack is not included).
    pub outputs: Vec<Outgoing>,
}

/// Channels that are never counted nor buffered: the protocol's own and LCM's start-up
/// self-test (sent by every process when it first subscribes, at a time of its own).
fn is_protocol_channel(channel: &str) -> bool {
    channel == SIM_CLOCK_CHANNEL || channel == SIM_ACK_CHANNEL || channel == LCM_SELF_TEST_CHANNEL
}

/// LCM's udpm self-test channel.
pub const LCM_SELF_TEST_CHANNEL: &str = "LCM_SELF_TEST";

/// A follower's pure state: its node host plus the messages received but not yet delivered.
///
/// A tick is handled once the inbox holds, for every subscribed channel, as many messages as the
/// clock says were published on it; exactly those are delivered (by channel name, then arrival
/// order), later ones wait for their own tick.
pub struct Follower<N: Node> {
    host: NodeHost<N>,
    subs: BTreeSet<String>,
    /// Received and not yet delivered, per channel, in arrival (= the publisher's) order.
    inbox: BTreeMap<String, VecDeque<Vec<u8>>>,
    /// Delivered since tick 0, per channel.
    delivered: BTreeMap<String, i64>,
    /// A clock whose messages have not all arrived yet.
    pending: Option<SimClock>,
    last_tick: Option<i64>,
    ended: bool,
}

impl<N: Node> Follower<N> {
    /// Wraps a node host.
    pub fn new(host: NodeHost<N>) -> Self {
        let subs = host.node().subscriptions().into_iter().collect();
        Self {
            host,
            subs,
            inbox: BTreeMap::new(),
            delivered: BTreeMap::new(),
            pending: None,
            last_tick: None,
            ended: false,
        }
    }
    /// The host.
    pub fn host(&self) -> &NodeHost<N> {
        &self.host
    }
    /// The host, mutably.
    pub fn host_mut(&mut self) -> &mut NodeHost<N> {
        &mut self.host
    }
    /// Whether the master ended the session.
    pub fn ended(&self) -> bool {
        self.ended
    }
    /// Last tick handled.
    pub fn last_tick(&self) -> Option<i64> {
        self.last_tick
    }
    /// The tick whose clock came but whose messages have not all arrived.
    pub fn pending_tick(&self) -> Option<i64> {
        self.pending.as_ref().map(|c| c.tick)
    }
    /// Buffers a message for the tick it belongs to (messages on channels the node does not
    /// subscribe to are dropped).
    pub fn buffer(&mut self, channel: String, data: Vec<u8>) {
        if self.subs.contains(&channel) {
            self.inbox.entry(channel).or_default().push_back(data);
        }
    }

    /// How many messages of each subscribed channel the clock asks for beyond those delivered.
    fn needed(&self, clock: &SimClock) -> Vec<(String, usize)> {
        clock
            .channels
            .iter()
            .zip(&clock.counts)
            .filter(|(ch, _)| self.subs.contains(*ch))
            .map(|(ch, &n)| {
                let done = self.delivered.get(ch).copied().unwrap_or(0);
                (ch.clone(), (n - done).max(0) as usize)
            })
            .collect()
    }

    /// For the pending tick: `(channel, arrived, needed)` of every channel still short.
    pub fn missing(&self) -> Vec<(String, usize, usize)> {
        let Some(c) = &self.pending else { return Vec::new() };
        self.needed(c)
            .into_iter()
            .filter_map(|(ch, need)| {
                let have = self.inbox.get(&ch).map_or(0, VecDeque::len);
                (have < need).then_some((ch, have, need))
            })
            .collect()
    }

    /// Handles a clock message. Returns the step of a new tick if its messages are all there
    /// (otherwise the tick waits: see [`Follower::try_step`]); nothing for a repeated, warm-up or
    /// end tick, or an undecodable clock (logged). A new clock while the previous one still
    /// waits (a replayed log that lost messages) first runs the waiting tick with what arrived,
    /// with a warning.
    pub fn on_clock(&mut self, data: &[u8]) -> Vec<FollowerStep> {
        let clock = match SimClock::decode(data) {
            Ok(c) => c,
            Err(e) => {
                tracing::warn!(node = self.host.node().name(), "bad sim clock message: {e}");
                return Vec::new();
            }
        };
        if clock.tick == END_TICK {
            self.ended = true;
            return Vec::new();
        }
        if clock.tick == WARMUP_TICK {
            // Nothing before the barrier counts: the run starts clean at tick 0.
            self.inbox.clear();
            self.delivered.clear();
            self.pending = None;
            return Vec::new();
        }
        let latest = self.pending_tick().or(self.last_tick);
        if latest.is_some_and(|t| clock.tick <= t) {
            return Vec::new();
        }
        let mut steps = Vec::new();
        if self.pending.is_some() {
            let missing = self.missing();
            let p = self.pending.take().expect("checked");
            tracing::warn!(
                node = self.host.node().name(),
                "tick {} still lacked messages ({missing:?}: channel, arrived, needed) when tick {} came; handling it with what arrived",
                p.tick,
                clock.tick
            );
            steps.push(self.step(p));
        }
        self.pending = Some(clock);
        steps.extend(self.try_step());
        steps
    }

    /// Handles the pending tick if all its messages have arrived.
    pub fn try_step(&mut self) -> Option<FollowerStep> {
        if !self.missing().is_empty() {
            return None;
        }
        let clock = self.pending.take()?;
        Some(self.step(clock))
    }

    /// Delivers the clock's messages (as many as arrived, up to its counts) and fires timers.
    fn step(&mut self, clock: SimClock) -> FollowerStep {
        let mut take = self.needed(&clock);
        // Canonical order: by channel name; within a channel, arrival (= the publisher's) order.
        take.sort();
        let mut batch = Vec::new();
        for (ch, n) in take {
            let Some(q) = self.inbox.get_mut(&ch) else { continue };
            let n = n.min(q.len());
            batch.extend(q.drain(..n).map(|d| (ch.clone(), d)));
            *self.delivered.entry(ch).or_default() += n as i64;
        }
        self.last_tick = Some(clock.tick);
        let mut outputs = self.host.advance_to(clock.utime);
        for (ch, data) in batch {
            outputs.extend(self.host.deliver(clock.utime, &ch, &data));
        }
        // Timers are due "at" t too; advance again in case delivery came first (no-op otherwise).
        outputs.extend(self.host.advance_to(clock.utime));
        FollowerStep { tick: clock.tick, utime: clock.utime, outputs }
    }
}

/// The master's pure state: the clock-owning node, the follower set, acks, its buffer and the
/// per-channel message counts the clock carries.
pub struct Master<N: Node> {
    host: NodeHost<N>,
    followers: BTreeSet<String>,
    acked: BTreeSet<String>,
    buffer: Vec<(String, Vec<u8>)>,
    subs: BTreeSet<String>,
    tick: i64,
    dt: i64,
    start: i64,
    /// Messages published on each channel since tick 0: the master's own when it publishes them,
    /// others' when they reach it. What the next clock carries.
    published: BTreeMap<String, i64>,
    /// Channels the master publishes on (their loop-back copies are not counted twice).
    own: BTreeSet<String>,
    /// Messages that reached the master since tick 0 …
    received: u64,
    /// … and how many the master and the acks of its followers say were published.
    expected: u64,
    counting: bool,
}

impl<N: Node> Master<N> {
    /// A master stepping `dt` µs per tick from `start`, waiting for `followers` each tick.
    pub fn new(host: NodeHost<N>, followers: impl IntoIterator<Item = String>, start: i64, dt: i64) -> Self {
        let subs = host.node().subscriptions().into_iter().collect();
        Self {
            host,
            followers: followers.into_iter().collect(),
            acked: BTreeSet::new(),
            buffer: Vec::new(),
            subs,
            tick: WARMUP_TICK,
            dt: dt.max(1),
            start,
            published: BTreeMap::new(),
            own: BTreeSet::new(),
            received: 0,
            expected: 0,
            counting: false,
        }
    }
    /// Complete a tick only when every message published for it has reached the master (every
    /// message of the session URL goes through [`Master::on_message`], the master's own coming
    /// back by loop-back), not merely when every follower acknowledged it.
    pub fn with_counting(mut self) -> Self {
        self.counting = true;
        self
    }
    /// (messages received, messages published) since tick 0.
    pub fn counts(&self) -> (u64, u64) {
        (self.received, self.expected)
    }
    /// The host.
    pub fn host(&self) -> &NodeHost<N> {
        &self.host
    }
    /// The host, mutably.
    pub fn host_mut(&mut self) -> &mut NodeHost<N> {
        &mut self.host
    }
    /// Current tick.
    pub fn tick(&self) -> i64 {
        self.tick
    }
    /// Simulated time of the current tick.
    pub fn utime(&self) -> i64 {
        self.start + self.tick.max(0) * self.dt
    }
    /// The warm-up clock message (repeat until [`Master::all_acked`]).
    pub fn warmup_clock(&self) -> Outgoing {
        clock_msg(SimClock::new(self.start, WARMUP_TICK))
    }
    /// The end-of-session clock message.
    pub fn end_clock(&self) -> Outgoing {
        clock_msg(SimClock::new(self.utime(), END_TICK))
    }
    /// Followers that have not acknowledged the current tick.
    pub fn missing(&self) -> Vec<String> {
        self.followers.difference(&self.acked).cloned().collect()
    }
    /// Whether every follower acknowledged the current tick.
    pub fn all_acked(&self) -> bool {
        self.followers.is_subset(&self.acked)
    }
    /// Whether the current tick is complete: every follower acknowledged it and (counting mode)
    /// every message published for it has arrived.
    pub fn tick_complete(&self) -> bool {
        self.all_acked() && (!self.counting || self.received >= self.expected)
    }

    /// Feeds one message received on the session URL: acks are recorded, clocks and LCM's
    /// self-tests ignored; everything else is counted, and buffered for the next tick if the
    /// node subscribes to it.
    pub fn on_message(&mut self, channel: &str, data: &[u8]) {
        if channel == SIM_ACK_CHANNEL {
            self.on_ack(data);
            return;
        }
        if is_protocol_channel(channel) {
            return;
        }
        self.received += 1;
        if !self.own.contains(channel) {
            *self.published.entry(channel.to_owned()).or_default() += 1;
        }
        if self.subs.contains(channel) {
            self.buffer.push((channel.to_owned(), data.to_vec()));
        }
    }

    /// Feeds one acknowledgement. The first ack of a node for the current tick counts (and adds
    /// what it says it published); others are ignored.
    pub fn on_ack(&mut self, data: &[u8]) {
        match SimAck::decode(data) {
            Ok(a) if a.tick == self.tick => {
                let n = a.num_published.max(0) as u64;
                if self.acked.insert(a.node) && self.tick >= 0 {
                    self.expected += n;
                }
            }
            Ok(_) => {}
            Err(e) => tracing::warn!("bad sim ack message: {e}"),
        }
    }

    /// Starts the next tick: delivers the buffer, fires timers, and returns the outputs followed
    /// by the clock message to publish.
    pub fn begin_tick(&mut self) -> Vec<Outgoing> {
        if self.tick < 0 {
            // Counting starts with the session; the barrier's traffic does not count.
            self.received = 0;
            self.expected = 0;
            self.published.clear();
            self.own.clear();
        }
        self.tick = if self.tick < 0 { 0 } else { self.tick + 1 };
        self.acked.clear();
        let t = self.utime();
        let mut batch = std::mem::take(&mut self.buffer);
        batch.sort_by(|a, b| a.0.cmp(&b.0));
        let mut out = self.host.advance_to(t);
        for (ch, data) in batch {
            out.extend(self.host.deliver(t, &ch, &data));
        }
        out.extend(self.host.advance_to(t));
        out.retain(|o| {
            let ok = !is_protocol_channel(&o.channel);
            if !ok {
                tracing::warn!("the master node published on the protocol channel {}: dropped", o.channel);
            }
            ok
        });
        for o in &out {
            self.own.insert(o.channel.clone());
            *self.published.entry(o.channel.clone()).or_default() += 1;
        }
        // All of it goes to the session URL and comes back to us by loop-back.
        self.expected += out.len() as u64;
        let (channels, counts): (Vec<String>, Vec<i64>) =
            self.published.iter().map(|(c, n)| (c.clone(), *n)).unzip();
        out.push(clock_msg(SimClock {
            utime: t,
            tick: self.tick,
            num_channels: channels.len() as i32,
            channels,
            counts,
        }));
        out
    }
}

/// How followers' acknowledgements travel (see the module doc).
#[derive(Clone, Default)]
pub enum AckPath {
    /// On the session's own LCM.
    #[default]
    Shared,
    /// On a second LCM that only the master subscribes to.
    Separate(Arc<Lcm>),
}

/// The default ack URL of a udpm session URL: the same group and options, port + 1 (a udpm
/// socket hears every group joined on its port, so a different port is what keeps acks away).
/// `None` for other providers (memq, file) and malformed URLs: use [`AckPath::Shared`] there.
/// An empty URL means LCM's default, `udpm://239.255.76.67:7667`.
///
/// ```
/// use nodes::runtime::lockstep::ack_url_for;
/// assert_eq!(ack_url_for("udpm://239.255.76.67:7667?ttl=0").as_deref(), Some("udpm://239.255.76.67:7668?ttl=0"));
/// assert_eq!(ack_url_for("memq://"), None);
/// ```
pub fn ack_url_for(url: &str) -> Option<String> {
    let url = if url.is_empty() { "udpm://239.255.76.67:7667" } else { url };
    let rest = url.strip_prefix("udpm://")?;
    let (addr, query) = match rest.find('?') {
        Some(i) => (&rest[..i], &rest[i..]),
        None => (rest, ""),
    };
    let (host, port) = addr.rsplit_once(':')?;
    let port: u16 = port.parse().ok()?;
    Some(format!("udpm://{host}:{}{query}", port.checked_add(1)?))
}

fn clock_msg(clock: SimClock) -> Outgoing {
    let data = clock.encode().expect("sim clock encodes");
    Outgoing { utime: clock.utime, channel: SIM_CLOCK_CHANNEL.to_owned(), data }
}

fn ack_msg(utime: i64, tick: i64, node: &str, n: usize) -> Vec<u8> {
    SimAck { utime, tick, node: node.to_owned(), num_published: n as i32 }.encode().expect("sim ack encodes")
}

/// Subscribes `channels` on `lcm` and forwards every message into a crossbeam channel, from a
/// receive thread that handles LCM until `stop` is set. Returns the receiver and the thread.
pub fn spawn_receiver(
    lcm: Arc<Lcm>,
    channels: &[String],
    stop: Arc<AtomicBool>,
) -> Result<(Receiver<ReceivedMessage>, std::thread::JoinHandle<Result<(), LcmError>>), LcmError> {
    let rx = subscribe_into(&lcm, channels)?;
    let handle = std::thread::Builder::new()
        .name("lcm-recv".into())
        .spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                lcm.handle_timeout(Duration::from_millis(20))?;
            }
            Ok(())
        })
        .expect("spawn receive thread");
    Ok((rx, handle))
}

/// Subscribes `channels` on `lcm`, forwarding every message into the returned receiver; the
/// caller's own thread dispatches with [`next_message`]. The lockstep executors do this instead
/// of [`spawn_receiver`]: a receive thread of ours adds a second wake-up (and a context switch)
/// to every datagram on top of LCM's own receive thread, and in lockstep every node is woken by
/// every datagram of the session.
fn subscribe_into(lcm: &Lcm, channels: &[String]) -> Result<Receiver<ReceivedMessage>, LcmError> {
    let (tx, rx) = crossbeam_channel::unbounded();
    for ch in channels {
        let tx = tx.clone();
        lcm.subscribe(ch, move |m| {
            let _ = tx.send(m.clone());
        })?;
    }
    Ok(rx)
}

/// The next message for the subscriptions of [`subscribe_into`], handling LCM on this thread for
/// at most `timeout`; `None` when nothing came.
fn next_message(
    lcm: &Lcm,
    rx: &Receiver<ReceivedMessage>,
    timeout: Duration,
) -> Result<Option<ReceivedMessage>, LcmError> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Ok(m) = rx.try_recv() {
            return Ok(Some(m));
        }
        let now = Instant::now();
        if now >= deadline {
            return Ok(None);
        }
        // At least 1 ms: LCM's timeout has millisecond resolution and 0 would spin.
        lcm.handle_timeout((deadline - now).max(Duration::from_millis(1)))?;
    }
}

fn publish_all(lcm: &Lcm, out: &[Outgoing]) -> Result<(), LcmError> {
    for o in out {
        lcm.publish(&o.channel, &o.data)?;
    }
    Ok(())
}

/// Errors of the lockstep executors.
#[derive(Debug, thiserror::Error)]
pub enum LockstepError {
    /// Transport failure.
    #[error(transparent)]
    Lcm(#[from] LcmError),
    /// Followers did not answer in time.
    #[error("tick {tick}: no acknowledgement from {missing:?} within {timeout:?}; are those nodes running on the same LCM URL and ack URL?")]
    AckTimeout { tick: i64, missing: Vec<String>, timeout: Duration },
    /// Every follower answered, but not every message published on the session URL arrived.
    #[error("tick {tick}: every follower acknowledged, but only {received} of the {expected} messages published on the session URL since tick 0 arrived within {timeout:?}: datagrams were lost (raise recv_buf_size in the URL, or check for another process on this port)")]
    Lost { tick: i64, received: u64, expected: u64, timeout: Duration },
    /// A follower got a clock but not all the messages it announced.
    #[error("{node}, tick {tick}: the clock announced messages that did not arrive within {timeout:?} ((channel, arrived, announced): {missing:?}): datagrams were lost (raise recv_buf_size in the URL)")]
    Incomplete { tick: i64, node: String, missing: Vec<(String, usize, usize)>, timeout: Duration },
}

/// Runs a follower on a live LCM until the master ends the session (or `stop` is set), acking
/// on the same LCM. Returns the node's counters.
pub fn run_follower<N: Node>(
    node: N,
    seed: u64,
    lcm: Arc<Lcm>,
    stop: Arc<AtomicBool>,
) -> Result<NodeStats, LockstepError> {
    run_follower_host(NodeHost::new(node, seed), lcm, &AckPath::Shared, &FollowerHooks::default(), stop)
}

/// What a follower does besides the protocol.
#[derive(Debug, Clone, Default)]
pub struct FollowerHooks {
    /// Write the node's latest heartbeat status (`t = … s: …`) to this file, replaced atomically
    /// at every heartbeat: a supervisor can show progress without joining the session URL.
    pub status_file: Option<std::path::PathBuf>,
}

/// Writes the status of the last heartbeat among `outputs` to `path` (through a temporary file
/// and a rename, so readers never see half a line). Failures are logged, never fatal.
fn write_status(path: &std::path::Path, node: &str, outputs: &[Outgoing]) {
    let channel = super::heartbeat_channel(node);
    let Some(hb) = outputs.iter().rev().find(|o| o.channel == channel) else { return };
    let Ok(h) = lcmtypes::cdsp::Heartbeat::decode(&hb.data) else { return };
    let tmp = path.with_extension("tmp");
    let line = format!("{}\n", super::heartbeat_line(&h));
    if let Err(e) = std::fs::write(&tmp, line).and_then(|()| std::fs::rename(&tmp, path)) {
        tracing::warn!(node, "cannot write the status file {}: {e}", path.display());
    }
}

/// As [`run_follower`], with a prepared host (e.g. with heartbeats), an ack path and hooks.
pub fn run_follower_host<N: Node>(
    host: NodeHost<N>,
    lcm: Arc<Lcm>,
    acks: &AckPath,
    hooks: &FollowerHooks,
    stop: Arc<AtomicBool>,
) -> Result<NodeStats, LockstepError> {
    let ack_lcm: &Lcm = match acks {
        AckPath::Shared => &lcm,
        AckPath::Separate(l) => l,
    };
    let name = host.node().name().to_owned();
    let mut channels = host.node().subscriptions();
    channels.push(SIM_CLOCK_CHANNEL.to_owned());
    let mut f = Follower::new(host);
    let rx = subscribe_into(&lcm, &channels)?;
    let finish = |s: FollowerStep| -> Result<(), LockstepError> {
        publish_all(&lcm, &s.outputs)?;
        if let Some(p) = &hooks.status_file {
            write_status(p, &name, &s.outputs);
        }
        ack_lcm.publish(SIM_ACK_CHANNEL, &ack_msg(s.utime, s.tick, &name, s.outputs.len()))?;
        Ok(())
    };
    let mut waiting_since: Option<Instant> = None;
    let result = (|| {
        while !stop.load(Ordering::Relaxed) && !f.ended() {
            let Some(m) = next_message(&lcm, &rx, Duration::from_millis(100))? else {
                if let (Some(t0), Some(tick)) = (waiting_since, f.pending_tick()) {
                    if t0.elapsed() > MESSAGE_WAIT {
                        return Err(LockstepError::Incomplete {
                            tick,
                            node: name.clone(),
                            missing: f.missing(),
                            timeout: MESSAGE_WAIT,
                        });
                    }
                }
                continue;
            };
            if m.channel == SIM_CLOCK_CHANNEL {
                let tick = SimClock::decode(&m.data).map(|c| (c.tick, c.utime)).ok();
                for s in f.on_clock(&m.data) {
                    finish(s)?;
                }
                // Answer the warm-up every time (the master may have missed an answer).
                if let Some((WARMUP_TICK, utime)) = tick {
                    ack_lcm.publish(SIM_ACK_CHANNEL, &ack_msg(utime, WARMUP_TICK, &name, 0))?;
                }
            } else {
                f.buffer(m.channel, m.data);
                if let Some(s) = f.try_step() {
                    finish(s)?;
                }
            }
            waiting_since = match (f.pending_tick(), waiting_since) {
                (Some(_), Some(t0)) => Some(t0),
                (Some(_), None) => Some(Instant::now()),
                (None, _) => None,
            };
        }
        Ok(())
    })();
    stop.store(true, Ordering::Relaxed);
    result.map(|()| f.host().stats())
}

/// How long a follower waits for the messages a clock announced before it gives up: they were
/// all published before the clock (the master counted them), so only a lost datagram delays them.
pub const MESSAGE_WAIT: Duration = Duration::from_secs(10);

/// Options of [`run_master`].
#[derive(Debug, Clone)]
pub struct MasterOptions {
    /// Simulated start time (µs).
    pub start_utime: i64,
    /// Tick length (µs).
    pub dt: i64,
    /// Run this many ticks at most (the node may also stop earlier via `ctx.request_stop()`).
    pub max_ticks: i64,
    /// Give up if a follower does not answer within this long.
    pub ack_timeout: Duration,
    /// Pace ticks to the wall clock (`--realtime`) instead of running as fast as possible.
    pub realtime: bool,
}

/// Runs the clock-owning node as lockstep master on a live LCM.
pub fn run_master<N: Node>(
    node: N,
    seed: u64,
    followers: Vec<String>,
    lcm: Arc<Lcm>,
    opts: &MasterOptions,
    stop: Arc<AtomicBool>,
) -> Result<NodeStats, LockstepError> {
    run_master_host(NodeHost::new(node, seed), followers, lcm, &AckPath::Shared, opts, stop)
}

/// Where the master's next message came from.
enum Source {
    Session,
    Acks,
}

/// The master's inbox: the session URL and, on the separate path, the ack URL.
struct Inbox<'a> {
    lcm: &'a Lcm,
    rx: Receiver<ReceivedMessage>,
    acks: Option<(&'a Lcm, Receiver<ReceivedMessage>)>,
}

impl Inbox<'_> {
    /// The next message from either URL within `timeout`.
    fn next(&self, timeout: Duration) -> Result<Option<(Source, ReceivedMessage)>, LcmError> {
        let Some((ack_lcm, ack_rx)) = &self.acks else {
            return Ok(next_message(self.lcm, &self.rx, timeout)?.map(|m| (Source::Session, m)));
        };
        let deadline = Instant::now() + timeout;
        loop {
            if let Ok(m) = self.rx.try_recv() {
                return Ok(Some((Source::Session, m)));
            }
            if let Ok(m) = ack_rx.try_recv() {
                return Ok(Some((Source::Acks, m)));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let ms = (deadline - now).as_millis().clamp(1, i32::MAX as u128) as i32;
            let ready = poll_readable(&[self.lcm.fileno(), ack_lcm.fileno()], ms);
            // poll said readable, so a zero timeout dispatches without blocking.
            if ready[0] {
                self.lcm.handle_timeout(Duration::ZERO)?;
            }
            if ready[1] {
                ack_lcm.handle_timeout(Duration::ZERO)?;
            }
        }
    }
}

/// Which of `fds` are readable within `timeout_ms` (all false on timeout or EINTR).
fn poll_readable(fds: &[RawFd; 2], timeout_ms: i32) -> [bool; 2] {
    let mut p = fds.map(|fd| libc::pollfd { fd, events: libc::POLLIN, revents: 0 });
    // SAFETY: p is a valid array of pollfd for the duration of the call.
    let n = unsafe { libc::poll(p.as_mut_ptr(), p.len() as libc::nfds_t, timeout_ms) };
    if n <= 0 {
        return [false; 2];
    }
    p.map(|q| q.revents & (libc::POLLIN | libc::POLLERR | libc::POLLHUP) != 0)
}

/// As [`run_master`], with a prepared host (e.g. with heartbeats) and the followers' ack path.
pub fn run_master_host<N: Node>(
    host: NodeHost<N>,
    followers: Vec<String>,
    lcm: Arc<Lcm>,
    acks: &AckPath,
    opts: &MasterOptions,
    stop: Arc<AtomicBool>,
) -> Result<NodeStats, LockstepError> {
    // Every channel, to count them (Master::on_message buffers only the subscribed ones).
    let mut m = Master::new(host, followers, opts.start_utime, opts.dt).with_counting();
    let (tx, rx) = crossbeam_channel::unbounded();
    lcm.subscribe_pattern(".*", move |msg| {
        let _ = tx.send(msg.clone());
    })?;
    let inbox = match acks {
        AckPath::Shared => Inbox { lcm: &lcm, rx, acks: None },
        AckPath::Separate(ack_lcm) => Inbox {
            lcm: &lcm,
            rx,
            acks: Some((ack_lcm, subscribe_into(ack_lcm, &[SIM_ACK_CHANNEL.to_owned()])?)),
        },
    };
    let feed = |m: &mut Master<N>, (from, msg): (Source, ReceivedMessage)| match from {
        Source::Session => m.on_message(&msg.channel, &msg.data),
        Source::Acks => m.on_ack(&msg.data),
    };
    let wall0 = Instant::now();
    let result = (|| -> Result<(), LockstepError> {
        // Barrier: repeat the warm-up clock until everyone is listening.
        let w = m.warmup_clock();
        let deadline = Instant::now() + opts.ack_timeout;
        while !m.all_acked() {
            lcm.publish(&w.channel, &w.data)?;
            let until = Instant::now() + Duration::from_millis(50);
            while let Some(x) = inbox.next(until.saturating_duration_since(Instant::now()))? {
                feed(&mut m, x);
            }
            if Instant::now() > deadline {
                return Err(LockstepError::AckTimeout {
                    tick: m.tick(),
                    missing: m.missing(),
                    timeout: opts.ack_timeout,
                });
            }
        }
        // Let the barrier's stragglers (repeated clocks, late acks) arrive before counting starts.
        while let Some(x) = inbox.next(Duration::from_millis(30))? {
            feed(&mut m, x);
        }
        for _ in 0..opts.max_ticks {
            if stop.load(Ordering::Relaxed) || m.host().stop_requested() {
                break;
            }
            let out = m.begin_tick();
            if opts.realtime {
                let due = wall0 + Duration::from_micros((m.utime() - opts.start_utime).max(0) as u64);
                if let Some(wait) = due.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
            }
            publish_all(&lcm, &out)?;
            let deadline = Instant::now() + opts.ack_timeout;
            while !m.tick_complete() {
                match inbox.next(deadline.saturating_duration_since(Instant::now()))? {
                    Some(x) => feed(&mut m, x),
                    None if !m.all_acked() => {
                        return Err(LockstepError::AckTimeout {
                            tick: m.tick(),
                            missing: m.missing(),
                            timeout: opts.ack_timeout,
                        })
                    }
                    None => {
                        let (received, expected) = m.counts();
                        return Err(LockstepError::Lost {
                            tick: m.tick(),
                            received,
                            expected,
                            timeout: opts.ack_timeout,
                        });
                    }
                }
            }
        }
        Ok(())
    })();
    // Tell followers we are done, whatever happened.
    let e = m.end_clock();
    for _ in 0..3 {
        let _ = lcm.publish(&e.channel, &e.data);
    }
    stop.store(true, Ordering::Relaxed);
    result.map(|()| m.host().stats())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::{Context, TimerId};

    /// Follower: answers each "STATE" with a "CMD" carrying the state's value + the clock.
    struct Responder;
    impl Node for Responder {
        fn name(&self) -> &str {
            "responder"
        }
        fn subscriptions(&self) -> Vec<String> {
            vec!["STATE".into()]
        }
        fn on_message(&mut self, ctx: &mut Context<'_>, _c: &str, d: &[u8]) -> Result<(), String> {
            let mut v = d.to_vec();
            v.extend(ctx.now().to_le_bytes());
            ctx.publish_raw("CMD", v);
            Ok(())
        }
    }
    /// Master: publishes STATE every tick via a timer, counts CMDs received.
    struct World {
        cmds: Vec<Vec<u8>>,
        n: u8,
    }
    impl Node for World {
        fn name(&self) -> &str {
            "world"
        }
        fn subscriptions(&self) -> Vec<String> {
            vec!["CMD".into()]
        }
        fn timers(&self) -> Vec<(TimerId, i64)> {
            vec![(0, 10_000)]
        }
        fn on_message(&mut self, _ctx: &mut Context<'_>, _c: &str, d: &[u8]) -> Result<(), String> {
            self.cmds.push(d.to_vec());
            Ok(())
        }
        fn on_timer(&mut self, ctx: &mut Context<'_>, _id: TimerId) {
            self.n += 1;
            ctx.publish_raw("STATE", vec![self.n]);
        }
    }

    /// Runs master and follower in memory, passing messages by hand as the network would.
    fn simulate(ticks: usize) -> (Vec<Vec<u8>>, Vec<Outgoing>) {
        let mut m =
            Master::new(NodeHost::new(World { cmds: vec![], n: 0 }, 1), ["responder".to_string()], 0, 10_000);
        let mut f = Follower::new(NodeHost::new(Responder, 2));
        let mut follower_out = Vec::new();
        for _ in 0..ticks {
            for o in m.begin_tick() {
                if o.channel == SIM_CLOCK_CHANNEL {
                    let mut steps = f.on_clock(&o.data);
                    assert_eq!(steps.len(), 1, "the STATE came before the clock");
                    let step = steps.pop().unwrap();
                    for fo in &step.outputs {
                        m.on_message(&fo.channel, &fo.data);
                    }
                    m.on_message(
                        SIM_ACK_CHANNEL,
                        &ack_msg(step.utime, step.tick, "responder", step.outputs.len()),
                    );
                    follower_out.extend(step.outputs);
                } else {
                    f.buffer(o.channel, o.data);
                }
            }
            assert!(m.all_acked());
        }
        (m.host().node().cmds.clone(), follower_out)
    }

    #[test]
    fn state_at_tick_n_is_answered_and_applied_at_tick_n_plus_1() {
        let (cmds, out) = simulate(5);
        // The responder saw STATE n at tick n-1's time (n-1)*10ms; the world got it one tick later.
        assert_eq!(out.len(), 5);
        assert_eq!(out[0].data[0], 1);
        assert_eq!(i64::from_le_bytes(out[2].data[1..9].try_into().unwrap()), 20_000);
        assert_eq!(cmds.len(), 4, "the last CMD is still in flight");
        assert_eq!(simulate(5), simulate(5));
    }

    fn clock_of(o: &[Outgoing]) -> SimClock {
        SimClock::decode(&o.iter().find(|o| o.channel == SIM_CLOCK_CHANNEL).unwrap().data).unwrap()
    }

    #[test]
    fn the_clock_counts_every_channel_and_the_follower_waits_for_its_messages() {
        let mut m =
            Master::new(NodeHost::new(World { cmds: vec![], n: 0 }, 1), ["responder".to_string()], 0, 10_000);
        let mut f = Follower::new(NodeHost::new(Responder, 2));
        // Barrier traffic and LCM's self-test are not counted.
        m.on_message(SIM_CLOCK_CHANNEL, &m.warmup_clock().data);
        m.on_message(LCM_SELF_TEST_CHANNEL, b"lcm self test");
        let out0 = m.begin_tick();
        let c0 = clock_of(&out0);
        assert_eq!((c0.channels.clone(), c0.counts.clone()), (vec!["STATE".to_string()], vec![1]));
        // The clock overtakes the STATE it announces: the tick waits for it.
        assert!(f.on_clock(&out0[1].data).is_empty());
        assert_eq!(f.pending_tick(), Some(0));
        assert_eq!(f.missing(), vec![("STATE".to_string(), 0, 1)]);
        f.buffer("STATE".into(), out0[0].data.clone());
        let s0 = f.try_step().expect("complete now");
        assert_eq!((s0.tick, s0.outputs.len()), (0, 1));
        // The CMD reaches the master, which counts it for the next clock.
        m.on_message(&s0.outputs[0].channel, &s0.outputs[0].data);
        let out1 = m.begin_tick();
        let c1 = clock_of(&out1);
        assert_eq!(c1.channels, vec!["CMD".to_string(), "STATE".to_string()]);
        assert_eq!(c1.counts, vec![1, 2]);
        // A message of a later tick that arrives early is kept for its own tick.
        let out2_state = vec![99u8];
        f.buffer("STATE".into(), out1[0].data.clone());
        f.buffer("STATE".into(), out2_state.clone());
        let s1 = f.on_clock(&out1[1].data);
        assert_eq!(s1.len(), 1);
        assert_eq!(s1[0].outputs[0].data[0], out1[0].data[0], "tick 1 answers tick 1's STATE only");
        assert_eq!(f.inbox["STATE"].len(), 1, "the early STATE waits");
    }

    #[test]
    fn a_clock_after_an_incomplete_tick_handles_it_with_what_arrived() {
        let mut f = Follower::new(NodeHost::new(Responder, 2));
        let clock = |tick: i64, n: i64| {
            SimClock {
                utime: tick * 10_000,
                tick,
                num_channels: 1,
                channels: vec!["STATE".into()],
                counts: vec![n],
            }
            .encode()
            .unwrap()
        };
        f.buffer("STATE".into(), vec![1]);
        assert!(f.on_clock(&clock(0, 2)).is_empty(), "one STATE of two");
        let steps = f.on_clock(&clock(1, 3));
        assert_eq!(
            steps.iter().map(|s| s.tick).collect::<Vec<_>>(),
            vec![0],
            "tick 0 runs with what it had; tick 1 waits"
        );
        assert_eq!(steps[0].outputs.len(), 1);
        assert_eq!(f.pending_tick(), Some(1));
        f.buffer("STATE".into(), vec![2]);
        f.buffer("STATE".into(), vec![3]);
        assert_eq!(f.try_step().map(|s| s.outputs.len()), Some(2));
    }

    #[test]
    fn counting_master_waits_for_every_published_message() {
        let mut m =
            Master::new(NodeHost::new(World { cmds: vec![], n: 0 }, 1), ["responder".to_string()], 0, 10_000)
                .with_counting();
        let mut f = Follower::new(NodeHost::new(Responder, 2));
        m.on_message(SIM_CLOCK_CHANNEL, &m.warmup_clock().data);
        m.on_ack(&ack_msg(0, WARMUP_TICK, "responder", 0));
        let out = m.begin_tick();
        assert_eq!(m.counts(), (0, 1), "the master expects its own STATE back (the clock is not counted)");
        let mut steps = Vec::new();
        for o in &out {
            m.on_message(&o.channel, &o.data);
            if o.channel == SIM_CLOCK_CHANNEL {
                steps = f.on_clock(&o.data);
            } else {
                f.buffer(o.channel.clone(), o.data.clone());
            }
        }
        let step = steps.pop().unwrap();
        assert_eq!(step.outputs.len(), 1);
        // The ack overtakes the follower's output (different sockets): not complete yet.
        m.on_ack(&ack_msg(step.utime, step.tick, "responder", 1));
        assert!(m.all_acked() && !m.tick_complete(), "the CMD is still on its way");
        // A duplicate ack does not raise the count.
        m.on_ack(&ack_msg(step.utime, step.tick, "responder", 1));
        m.on_message(SIM_ACK_CHANNEL, &ack_msg(step.utime, step.tick, "responder", 1));
        assert!(!m.tick_complete());
        assert_eq!(m.counts(), (1, 2));
        m.on_message(&step.outputs[0].channel, &step.outputs[0].data);
        assert!(m.tick_complete());
        let next = m.begin_tick();
        assert!(next.len() >= 2, "the CMD was delivered and the next tick published");
    }

    #[test]
    fn ack_urls() {
        assert_eq!(ack_url_for("").as_deref(), Some("udpm://239.255.76.67:7668"));
        assert_eq!(
            ack_url_for("udpm://239.255.76.67:29656?ttl=0&recv_buf_size=4194304").as_deref(),
            Some("udpm://239.255.76.67:29657?ttl=0&recv_buf_size=4194304")
        );
        assert_eq!(ack_url_for("udpm://239.255.76.67:65535"), None);
        assert_eq!(ack_url_for("udpm://239.255.76.67"), None);
        assert_eq!(ack_url_for("memq://"), None);
        assert_eq!(ack_url_for("file:///tmp/x.lcmlog"), None);
    }

    #[test]
    fn repeated_warmup_and_end_ticks() {
        let mut f = Follower::new(NodeHost::new(Responder, 2));
        f.buffer("STATE".into(), vec![9]);
        assert!(f.on_clock(&clock_msg(SimClock::new(0, WARMUP_TICK)).data).is_empty());
        let s = f.on_clock(&clock_msg(SimClock::new(0, 0)).data);
        assert!(s.len() == 1 && s[0].outputs.is_empty(), "pre-barrier messages are dropped");
        assert!(
            f.on_clock(&clock_msg(SimClock::new(0, 0)).data).is_empty(),
            "a repeated tick is not handled twice"
        );
        assert!(f.on_clock(b"garbage").is_empty());
        assert!(f.on_clock(&clock_msg(SimClock::new(10, END_TICK)).data).is_empty());
        assert!(f.ended());
    }
}
