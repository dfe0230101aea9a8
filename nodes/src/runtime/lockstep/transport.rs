//! The lockstep protocol on a live LCM: the follower and master loops, the ack path, the
//! start-up barrier and the errors that stop a session. The state machines are in
//! [`super::protocol`].

use super::protocol::{
    ack_msg, Follower, FollowerStep, Master, SIM_ACK_CHANNEL, SIM_CLOCK_CHANNEL, WARMUP_TICK,
};
use super::repair::{repair_msg, History, SIM_NACK_CHANNEL, SIM_REPAIR_CHANNEL};
use crate::lcm::{Lcm, LcmError, ReceivedMessage};
use crate::runtime::persist::{write_atomic, Durability};
use crate::runtime::receive::{next_message, publish_all, subscribe_into};
use crate::runtime::{heartbeat_channel, heartbeat_line, Node, NodeHost, NodeStats, Outgoing};
use crossbeam_channel::Receiver;
use lcmtypes::cdsp::{SimClock, SimNack};
use lcmtypes::LcmMessage;
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::os::fd::RawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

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

/// Writes the status of the last heartbeat among `outputs` to `path` (atomically, so readers
/// never see half a line; not fsynced: it is a progress display rewritten every heartbeat).
/// Failures are logged, never fatal.
fn write_status(path: &std::path::Path, node: &str, outputs: &[Outgoing]) {
    let channel = heartbeat_channel(node);
    let Some(hb) = outputs.iter().rev().find(|o| o.channel == channel) else { return };
    let Ok(h) = lcmtypes::cdsp::Heartbeat::decode(&hb.data) else { return };
    let line = format!("{}\n", heartbeat_line(&h));
    if let Err(e) = write_atomic(path, line.as_bytes(), Durability::Volatile) {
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
    channels.extend([SIM_CLOCK_CHANNEL, SIM_NACK_CHANNEL, SIM_REPAIR_CHANNEL].map(String::from));
    let mut f = Follower::new(host);
    let history = RefCell::new(History::new(HISTORY));
    let last_ack: RefCell<Option<(i64, Vec<u8>)>> = RefCell::new(None);
    let mut resent = Resent::default();
    let rx = subscribe_into(&lcm, &channels)?;
    // On the separate path the master's warm-up clocks come on the ack URL (see `run_master_host`),
    // heard through an LCM of their own that is dropped at tick 0: subscribing the ack LCM itself
    // would make its socket receive every other follower's acks for the whole session.
    let mut warmup = match acks {
        AckPath::Shared => None,
        AckPath::Separate(l) => {
            let wl = Lcm::new(l.url())?;
            let wrx = subscribe_into(&wl, &[SIM_CLOCK_CHANNEL.to_owned()])?;
            Some((wl, wrx))
        }
    };
    let finish = |s: FollowerStep| -> Result<(), LockstepError> {
        publish_all(&lcm, &s.outputs)?;
        let mut h = history.borrow_mut();
        for o in &s.outputs {
            h.record(s.tick, &o.channel, o.data.clone());
        }
        if let Some(p) = &hooks.status_file {
            write_status(p, &name, &s.outputs);
        }
        let ack = ack_msg(s.utime, s.tick, &name, s.outputs.len());
        ack_lcm.publish(SIM_ACK_CHANNEL, &ack)?;
        *last_ack.borrow_mut() = Some((s.tick, ack));
        Ok(())
    };
    let mut waiting_since: Option<Instant> = None;
    let mut asked_at: Option<Instant> = None;
    let result = (|| {
        while !stop.load(Ordering::Relaxed) && !f.ended() {
            if let Some((wl, wrx)) = &warmup {
                if let Some(m) = next_message(wl, wrx, Duration::from_millis(5))? {
                    if let Ok(c) = SimClock::decode(&m.data) {
                        if c.tick == WARMUP_TICK {
                            ack_lcm.publish(SIM_ACK_CHANNEL, &ack_msg(c.utime, WARMUP_TICK, &name, 0))?;
                        }
                    }
                }
            }
            // A tick still short of messages asks their publishers again every REPAIR_AFTER.
            if f.pending_tick().is_some() && asked_at.is_some_and(|t| t.elapsed() >= REPAIR_AFTER) {
                for r in f.request_msgs() {
                    lcm.publish(SIM_NACK_CHANNEL, &r)?;
                }
                asked_at = Some(Instant::now());
            }
            let wait = Duration::from_millis(20);
            let Some(m) = next_message(&lcm, &rx, wait)? else {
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
                if tick.is_some_and(|(t, _)| t >= 0) {
                    warmup = None;
                }
                let steps = f.on_clock(&m.data);
                let handled = !steps.is_empty();
                for s in steps {
                    finish(s)?;
                }
                // Answer the warm-up every time (the master may have missed an answer), and a
                // repeated clock of the tick already handled: the master lacks its ack.
                match tick {
                    Some((WARMUP_TICK, utime)) => {
                        ack_lcm.publish(SIM_ACK_CHANNEL, &ack_msg(utime, WARMUP_TICK, &name, 0))?;
                    }
                    Some((t, _)) if !handled && f.pending_tick().is_none() => {
                        if let Some((done, ack)) = &*last_ack.borrow() {
                            if *done == t {
                                ack_lcm.publish(SIM_ACK_CHANNEL, ack)?;
                                resent.add(SIM_ACK_CHANNEL, 1);
                            }
                        }
                    }
                    _ => {}
                }
            } else if m.channel == SIM_NACK_CHANNEL {
                if let Ok(n) = SimNack::decode(&m.data) {
                    serve(&lcm, &history.borrow(), &n, &name, f.host().now(), &mut resent)?;
                }
            } else if m.channel == SIM_REPAIR_CHANNEL {
                f.on_repair(&m.data);
                if let Some(s) = f.try_step() {
                    finish(s)?;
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
            asked_at = match (f.pending_tick(), asked_at) {
                (Some(_), Some(t)) => Some(t),
                (Some(_), None) => Some(Instant::now()),
                (None, _) => None,
            };
        }
        Ok(())
    })();
    stop.store(true, Ordering::Relaxed);
    resent.log(&name);
    result.map(|()| f.host().stats())
}

/// How many messages a node keeps per channel to re-send: a tick's lost messages are asked for
/// within the tick, so a few ticks' worth is plenty.
pub const HISTORY: usize = 256;

/// How long a node waits for a tick's messages or acknowledgements before it asks again.
pub const REPAIR_AFTER: Duration = Duration::from_millis(20);

/// What a node re-sent, per channel (logged when it stops).
#[derive(Debug, Default)]
struct Resent(BTreeMap<String, u64>);

impl Resent {
    fn add(&mut self, channel: &str, n: u64) {
        *self.0.entry(channel.to_owned()).or_default() += n;
    }
    fn log(&self, node: &str) {
        if !self.0.is_empty() {
            tracing::info!(node, "re-sent (channel: messages): {:?}", self.0);
        }
    }
}

/// Answers a request for lost messages from `history`: a channel's range, or (channel "") all
/// that was published while handling the tick. Requests for channels this node does not publish,
/// or for messages it no longer keeps, get no answer (the asker gives up after its timeout).
fn serve(
    lcm: &Lcm,
    history: &History,
    n: &SimNack,
    node: &str,
    utime: i64,
    resent: &mut Resent,
) -> Result<(), LcmError> {
    let mut send = |ch: &str, first: i64, msgs: &[Vec<u8>]| -> Result<(), LcmError> {
        resent.add(ch, msgs.len() as u64);
        lcm.publish(SIM_REPAIR_CHANNEL, &repair_msg(utime, node, ch, first, msgs))
    };
    if n.channel.is_empty() {
        for (ch, first, msgs) in history.of_tick(n.tick) {
            send(&ch, first, &msgs)?;
        }
    } else if let Some(msgs) = history.range(&n.channel, n.first, n.count) {
        send(&n.channel, n.first, &msgs)?;
    }
    Ok(())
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
    let history = RefCell::new(History::new(HISTORY));
    let resent = RefCell::new(Resent::default());
    let feed = |m: &mut Master<N>, (from, msg): (Source, ReceivedMessage)| -> Result<(), LcmError> {
        match from {
            Source::Session if msg.channel == SIM_NACK_CHANNEL => {
                // Followers' requests for the master's own messages ("" ones are the master's).
                if let Ok(n) = SimNack::decode(&msg.data) {
                    if !n.channel.is_empty() {
                        serve(
                            &lcm,
                            &history.borrow(),
                            &n,
                            m.host().node().name(),
                            m.utime(),
                            &mut resent.borrow_mut(),
                        )?;
                    }
                }
            }
            Source::Session => m.on_message(&msg.channel, &msg.data),
            Source::Acks => m.on_ack(&msg.data),
        }
        Ok(())
    };
    let wall0 = Instant::now();
    let result = (|| -> Result<(), LockstepError> {
        // Barrier: repeat the warm-up clock until everyone is listening. How many repeats that
        // takes depends on start-up timing, so on the separate path they go on the ack URL: the
        // session URL (what `lcm-logger` records) then carries the same messages on every run,
        // from tick 0 on.
        let w = m.warmup_clock();
        let warmup_lcm: &Lcm = match acks {
            AckPath::Shared => &lcm,
            AckPath::Separate(l) => l,
        };
        let deadline = Instant::now() + opts.ack_timeout;
        while !m.all_acked() {
            warmup_lcm.publish(&w.channel, &w.data)?;
            let until = Instant::now() + Duration::from_millis(50);
            while let Some(x) = inbox.next(until.saturating_duration_since(Instant::now()))? {
                feed(&mut m, x)?;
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
            feed(&mut m, x)?;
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
            let tick = m.tick();
            let clock = out.last().expect("begin_tick ends with the clock").clone();
            {
                let mut h = history.borrow_mut();
                for o in &out[..out.len() - 1] {
                    h.record(tick, &o.channel, o.data.clone());
                }
            }
            let deadline = Instant::now() + opts.ack_timeout;
            let mut asked = Instant::now();
            while !m.tick_complete() {
                // Late acks: the clock (or an ack) was lost, so the clock goes again; every
                // ack but messages missing: every follower re-sends what it published.
                if asked.elapsed() >= REPAIR_AFTER {
                    if !m.all_acked() {
                        lcm.publish(&clock.channel, &clock.data)?;
                        resent.borrow_mut().add(SIM_CLOCK_CHANNEL, 1);
                    } else {
                        lcm.publish(SIM_NACK_CHANNEL, &m.request_all_msg())?;
                    }
                    asked = Instant::now();
                }
                let slice = REPAIR_AFTER.min(deadline.saturating_duration_since(Instant::now()));
                match inbox.next(slice)? {
                    Some(x) => feed(&mut m, x)?,
                    None if Instant::now() < deadline => {}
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
    // Repeated: on a lossy link one copy may not arrive.
    let e = m.end_clock();
    for _ in 0..5 {
        let _ = lcm.publish(&e.channel, &e.data);
        std::thread::sleep(Duration::from_millis(5));
    }
    stop.store(true, Ordering::Relaxed);
    resent.borrow().log(m.host().node().name());
    result.map(|()| m.host().stats())
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
