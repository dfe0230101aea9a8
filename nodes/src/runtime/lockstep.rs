//! Lockstep simulated time: the driver owns the world clock, every other node follows it.
//!
//! Protocol (channels [`SIM_CLOCK_CHANNEL`], [`SIM_ACK_CHANNEL`], types `cdsp.sim_clock_t`,
//! `cdsp.sim_ack_t`):
//! 1. The master (the driver) at tick `n`, time `t`: delivers the messages it buffered during the
//!    previous tick (canonical order), fires its timers due by `t`, publishes its outputs, then
//!    publishes `sim_clock_t { utime: t, tick: n }`.
//! 2. Each follower buffers every message it receives; on `sim_clock_t` it sets its clock to `t`,
//!    delivers the buffer in canonical order (by channel name, arrival order within a channel),
//!    fires its timers due by `t`, publishes its outputs, then `sim_ack_t { tick: n, node }`.
//! 3. The master waits until every expected follower acknowledged tick `n`, then goes to `n + 1`.
//!
//! Acknowledgements travel one of two ways ([`AckPath`]). [`AckPath::Shared`]: on the session's
//! own LCM, after the follower's outputs. [`AckPath::Separate`]: on a second LCM (by default the
//! session's port + 1, [`ack_url_for`]) that only the master listens to. Every datagram of a
//! session wakes every process on it, and half of a lab session's datagrams are acks (four
//! followers, one clock), so keeping them off the session URL halves the kernel's fan-out. The
//! master then also counts every message that reaches it on the session URL (it subscribes to
//! all channels; its own come back by multicast loop-back) and starts tick `n + 1` only when
//! that count has reached its own publications plus the `num_published` of every ack: the batch
//! is complete by count instead of by the ack's position in the same socket queue. A lost
//! datagram therefore stops the session with [`LockstepError::Lost`] instead of silently changing
//! it. `lcm-logger` on the session URL does not see the acks; record the ack URL with a second
//! logger to watch them.
//!
//! Why this is deterministic across processes: on one host, a multicast datagram is queued on
//! every receiving socket inside the sender's `sendmsg`, so anything a follower published before
//! its ack is queued at every other node before the master even sees the ack, hence before the
//! next clock message. Each channel has one publisher, so "arrival order within a channel" is the
//! publisher's order. Batches are therefore identical on every run. (On a LAN, datagrams from
//! different hosts are not ordered that way: use lockstep on one host, live mode across hosts.)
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
use std::collections::BTreeSet;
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

/// A follower's pure state: its node host plus the messages buffered since the last tick.
pub struct Follower<N: Node> {
    host: NodeHost<N>,
    buffer: Vec<(String, Vec<u8>)>,
    last_tick: Option<i64>,
    ended: bool,
}

/// Stable canonical order: by channel; within a channel, arrival (= the publisher's) order.
fn canonical(buffer: &mut [(String, Vec<u8>)]) {
    buffer.sort_by(|a, b| a.0.cmp(&b.0));
}

impl<N: Node> Follower<N> {
    /// Wraps a node host.
    pub fn new(host: NodeHost<N>) -> Self {
        Self { host, buffer: Vec::new(), last_tick: None, ended: false }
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
    /// Buffers a message for the next tick.
    pub fn buffer(&mut self, channel: String, data: Vec<u8>) {
        self.buffer.push((channel, data));
    }

    /// Handles a clock message. Returns the step for a new tick, `None` for a repeated, warm-up
    /// or end tick (and for undecodable clock messages, which are logged).
    pub fn on_clock(&mut self, data: &[u8]) -> Option<FollowerStep> {
        let clock = match SimClock::decode(data) {
            Ok(c) => c,
            Err(e) => {
                tracing::warn!(node = self.host.node().name(), "bad sim clock message: {e}");
                return None;
            }
        };
        if clock.tick == END_TICK {
            self.ended = true;
            return None;
        }
        if clock.tick == WARMUP_TICK {
            // Nothing before the barrier counts: the run starts clean at tick 0.
            self.buffer.clear();
            return None;
        }
        if self.last_tick.is_some_and(|t| clock.tick <= t) {
            return None;
        }
        self.last_tick = Some(clock.tick);
        let mut batch = std::mem::take(&mut self.buffer);
        canonical(&mut batch);
        let mut outputs = self.host.advance_to(clock.utime);
        for (ch, data) in batch {
            outputs.extend(self.host.deliver(clock.utime, &ch, &data));
        }
        // Timers are due "at" t too; advance again in case delivery came first (no-op otherwise).
        outputs.extend(self.host.advance_to(clock.utime));
        Some(FollowerStep { tick: clock.tick, utime: clock.utime, outputs })
    }
}

/// The master's pure state: the clock-owning node, the follower set, acks and its buffer.
pub struct Master<N: Node> {
    host: NodeHost<N>,
    followers: BTreeSet<String>,
    acked: BTreeSet<String>,
    buffer: Vec<(String, Vec<u8>)>,
    subs: BTreeSet<String>,
    tick: i64,
    dt: i64,
    start: i64,
    /// Counting mode ([`AckPath::Separate`]): messages seen on the session URL since tick 0 …
    received: u64,
    /// … and how many the master and the acks of its followers say were published there.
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
            received: 0,
            expected: 0,
            counting: false,
        }
    }
    /// Acks come on their own path ([`AckPath::Separate`]): count every message of the session
    /// URL through [`Master::on_message`], acks through [`Master::on_ack`], and complete a tick
    /// only when the count is reached.
    pub fn with_counting(mut self) -> Self {
        self.counting = true;
        self
    }
    /// Counting mode: (messages received on the session URL, messages published there) since
    /// tick 0.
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
        clock_msg(self.start, WARMUP_TICK)
    }
    /// The end-of-session clock message.
    pub fn end_clock(&self) -> Outgoing {
        clock_msg(self.utime(), END_TICK)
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

    /// Feeds one message received on the session URL: subscribed messages are buffered for the
    /// next tick; acks (shared path) are recorded; in counting mode every message is counted and
    /// acks here are ignored (they belong on the ack path).
    pub fn on_message(&mut self, channel: &str, data: &[u8]) {
        if self.counting {
            // A follower acking on the session URL is misconfigured; its acks are in no count.
            if channel == SIM_ACK_CHANNEL {
                return;
            }
            self.received += 1;
        } else if channel == SIM_ACK_CHANNEL {
            self.on_ack(data);
            return;
        }
        if self.subs.contains(channel) {
            self.buffer.push((channel.to_owned(), data.to_vec()));
        }
    }

    /// Feeds one acknowledgement. The first ack of a node for the current tick counts (and, in
    /// counting mode, adds what it says it published); others are ignored.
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
            // Counting starts with the session; the barrier's clocks and self-tests do not count.
            self.received = 0;
            self.expected = 0;
        }
        self.tick = if self.tick < 0 { 0 } else { self.tick + 1 };
        self.acked.clear();
        let t = self.utime();
        let mut batch = std::mem::take(&mut self.buffer);
        canonical(&mut batch);
        let mut out = self.host.advance_to(t);
        for (ch, data) in batch {
            out.extend(self.host.deliver(t, &ch, &data));
        }
        out.extend(self.host.advance_to(t));
        out.push(clock_msg(t, self.tick));
        // All of it goes to the session URL and comes back to us by loop-back.
        self.expected += out.len() as u64;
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

fn clock_msg(utime: i64, tick: i64) -> Outgoing {
    let data = SimClock { utime, tick }.encode().expect("sim clock encodes");
    Outgoing { utime, channel: SIM_CLOCK_CHANNEL.to_owned(), data }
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
fn next_message(lcm: &Lcm, rx: &Receiver<ReceivedMessage>, timeout: Duration) -> Result<Option<ReceivedMessage>, LcmError> {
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
}

/// Runs a follower on a live LCM until the master ends the session (or `stop` is set), acking
/// on the same LCM. Returns the node's counters.
pub fn run_follower<N: Node>(node: N, seed: u64, lcm: Arc<Lcm>, stop: Arc<AtomicBool>) -> Result<NodeStats, LockstepError> {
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
    let result = (|| {
        while !stop.load(Ordering::Relaxed) && !f.ended() {
            let Some(m) = next_message(&lcm, &rx, Duration::from_millis(100))? else { continue };
            if m.channel == SIM_CLOCK_CHANNEL {
                let tick = SimClock::decode(&m.data).map(|c| (c.tick, c.utime)).ok();
                let step = f.on_clock(&m.data);
                let n = step.as_ref().map_or(0, |s| s.outputs.len());
                if let Some(s) = &step {
                    publish_all(&lcm, &s.outputs)?;
                    if let Some(p) = &hooks.status_file {
                        write_status(p, &name, &s.outputs);
                    }
                }
                // Answer new ticks, repeats and the warm-up alike (the master may have missed it).
                if let Some((tick, utime)) = tick {
                    if tick != END_TICK {
                        ack_lcm.publish(SIM_ACK_CHANNEL, &ack_msg(utime, tick, &name, n))?;
                    }
                }
            } else {
                f.buffer(m.channel, m.data);
            }
        }
        Ok(())
    })();
    stop.store(true, Ordering::Relaxed);
    result.map(|()| f.host().stats())
}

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
    let mut m = Master::new(host, followers, opts.start_utime, opts.dt);
    let inbox = match acks {
        AckPath::Shared => {
            let mut channels = m.host().node().subscriptions();
            channels.push(SIM_ACK_CHANNEL.to_owned());
            Inbox { lcm: &lcm, rx: subscribe_into(&lcm, &channels)?, acks: None }
        }
        AckPath::Separate(ack_lcm) => {
            m = m.with_counting();
            // Every channel, to count them; Master::on_message buffers only the subscribed ones.
            let (tx, rx) = crossbeam_channel::unbounded();
            lcm.subscribe_pattern(".*", move |msg| {
                let _ = tx.send(msg.clone());
            })?;
            Inbox { lcm: &lcm, rx, acks: Some((ack_lcm, subscribe_into(ack_lcm, &[SIM_ACK_CHANNEL.to_owned()])?)) }
        }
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
                return Err(LockstepError::AckTimeout { tick: m.tick(), missing: m.missing(), timeout: opts.ack_timeout });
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
                        return Err(LockstepError::AckTimeout { tick: m.tick(), missing: m.missing(), timeout: opts.ack_timeout })
                    }
                    None => {
                        let (received, expected) = m.counts();
                        return Err(LockstepError::Lost { tick: m.tick(), received, expected, timeout: opts.ack_timeout });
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
        let mut m = Master::new(NodeHost::new(World { cmds: vec![], n: 0 }, 1), ["responder".to_string()], 0, 10_000);
        let mut f = Follower::new(NodeHost::new(Responder, 2));
        let mut follower_out = Vec::new();
        for _ in 0..ticks {
            for o in m.begin_tick() {
                if o.channel == SIM_CLOCK_CHANNEL {
                    let step = f.on_clock(&o.data).unwrap();
                    for fo in &step.outputs {
                        m.on_message(&fo.channel, &fo.data);
                    }
                    m.on_message(SIM_ACK_CHANNEL, &ack_msg(step.utime, step.tick, "responder", step.outputs.len()));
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

    #[test]
    fn counting_master_waits_for_every_published_message() {
        let mut m = Master::new(NodeHost::new(World { cmds: vec![], n: 0 }, 1), ["responder".to_string()], 0, 10_000).with_counting();
        let mut f = Follower::new(NodeHost::new(Responder, 2));
        // Barrier traffic is not counted.
        m.on_message(SIM_CLOCK_CHANNEL, &m.warmup_clock().data);
        m.on_ack(&ack_msg(0, WARMUP_TICK, "responder", 0));
        let out = m.begin_tick();
        assert_eq!(m.counts(), (0, out.len() as u64), "the master expects its own outputs back");
        let mut step = None;
        for o in &out {
            m.on_message(&o.channel, &o.data);
            if o.channel == SIM_CLOCK_CHANNEL {
                step = f.on_clock(&o.data);
            } else {
                f.buffer(o.channel.clone(), o.data.clone());
            }
        }
        let step = step.unwrap();
        assert_eq!(step.outputs.len(), 1);
        // The ack overtakes the follower's output (different sockets): not complete yet.
        m.on_ack(&ack_msg(step.utime, step.tick, "responder", 1));
        assert!(m.all_acked() && !m.tick_complete(), "the CMD is still on its way");
        // A duplicate ack does not raise the count; an ack on the session URL is ignored.
        m.on_ack(&ack_msg(step.utime, step.tick, "responder", 1));
        m.on_message(SIM_ACK_CHANNEL, &ack_msg(step.utime, step.tick, "responder", 1));
        assert!(!m.tick_complete());
        assert_eq!(m.counts(), (out.len() as u64, out.len() as u64 + 1));
        m.on_message(&step.outputs[0].channel, &step.outputs[0].data);
        assert!(m.tick_complete());
        let next = m.begin_tick();
        assert!(next.len() >= 2, "the CMD was delivered and the next tick published");
    }

    #[test]
    fn ack_urls() {
        assert_eq!(ack_url_for("").as_deref(), Some("udpm://239.255.76.67:7668"));
        assert_eq!(ack_url_for("udpm://239.255.76.67:29656?ttl=0&recv_buf_size=4194304").as_deref(), Some("udpm://239.255.76.67:29657?ttl=0&recv_buf_size=4194304"));
        assert_eq!(ack_url_for("udpm://239.255.76.67:65535"), None);
        assert_eq!(ack_url_for("udpm://239.255.76.67"), None);
        assert_eq!(ack_url_for("memq://"), None);
        assert_eq!(ack_url_for("file:///tmp/x.lcmlog"), None);
    }

    #[test]
    fn repeated_warmup_and_end_ticks() {
        let mut f = Follower::new(NodeHost::new(Responder, 2));
        f.buffer("STATE".into(), vec![9]);
        assert!(f.on_clock(&clock_msg(0, WARMUP_TICK).data).is_none());
        let s = f.on_clock(&clock_msg(0, 0).data).unwrap();
        assert!(s.outputs.is_empty(), "pre-barrier messages are dropped");
        assert!(f.on_clock(&clock_msg(0, 0).data).is_none(), "a repeated tick is not handled twice");
        assert!(f.on_clock(b"garbage").is_none());
        assert!(f.on_clock(&clock_msg(10, END_TICK).data).is_none());
        assert!(f.ended());
    }
}
