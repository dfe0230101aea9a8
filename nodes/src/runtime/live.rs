//! Live executor: a node on a real LCM, against the wall clock.
//!
//! A receive thread handles LCM and moves messages into a bounded inbox ([`super::receive`]):
//! each channel queued by its policy (`LiveOptions::policy`; the lab's from its registry), streams
//! latest-wins, requests in bounded FIFOs, and a command older than its age limit when its turn
//! comes is dropped. The calling thread runs the node; every drop is counted in the node's
//! stats and heartbeat. A message is delivered with clock = max(LCM's receive time, the node's
//! clock), timers at their deadlines. The executor can record exactly what it fed the node (each
//! input with the clock value the node saw) and what the node published, as two LCM logs: replaying
//! the input log with [`super::replay`] reproduces the output log byte for byte.
//!
//! With [`LiveOptions::delivery`] the reliable channels are acknowledged and re-sent
//! ([`super::delivery`]): the node's messages on channels peers must hear are published again
//! until acknowledged or given up (a give-up is the node's error, named in its heartbeat); a
//! message arriving on a channel it acknowledges is handed to the node once and acknowledged
//! when its handler has run, later copies dropped (and acknowledged). The
//! recordings hold what the node saw and published, never the copies.
//!
//! ```no_run
//! # use nodes::runtime::{live::{run_live, LiveOptions}, Node};
//! # fn f<N: Node>(node: N) {
//! let opts = LiveOptions { url: "udpm://239.255.76.67:7667?ttl=0".into(), ..LiveOptions::default() };
//! run_live(node, &opts, Default::default()).unwrap();
//! # }
//! ```

use super::delivery::{merge_counts, ChannelCounts, DeliveryOptions, Event};
use super::persist::{write_atomic, Durability};
use super::receive::{spawn_receiver_with, InboxPolicy, PolicyFn, SharedDelivery};
use super::{Node, NodeHost, NodeStats, Outgoing};
use crate::lcm::eventlog::{EventLog, LogEvent};
use crate::lcm::{Lcm, LcmError};
use lcmtypes::LcmMessage;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Options of [`run_live`].
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// LCM provider URL ("" = LCM's default / `LCM_DEFAULT_URL`).
    pub url: String,
    /// RNG seed of the node.
    pub seed: u64,
    /// Stop after this long (None: until the stop flag or the node asks).
    pub run_for: Option<Duration>,
    /// Write every input, stamped with the clock the node saw, to this LCM log.
    pub record_inputs: Option<PathBuf>,
    /// Write every output, stamped with the node's clock, to this LCM log.
    pub record_outputs: Option<PathBuf>,
    /// How each channel is queued ([`super::receive::default_policy`]: bounded FIFOs).
    pub policy: PolicyFn,
    /// Acknowledged delivery of reliable channels (None: every message sent once).
    pub delivery: Option<DeliveryOptions>,
    /// Keep the delivery counts per channel ([`DeliveryReport`]) in this JSON file, rewritten
    /// at most once a second while they change and at the end.
    pub delivery_report: Option<PathBuf>,
}

impl Default for LiveOptions {
    fn default() -> Self {
        Self {
            url: String::new(),
            seed: 0,
            run_for: None,
            record_inputs: None,
            record_outputs: None,
            policy: super::receive::default_policy,
            delivery: None,
            delivery_report: None,
        }
    }
}

/// Wall-clock time in µs since the Unix epoch.
pub fn wall_utime() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_micros() as i64).unwrap_or(0)
}

/// Channel of the clock markers the live executor writes into its input recording (start and end
/// of the run), so a replay fires the same timers. No node subscribes to it.
pub const REPLAY_CLOCK_CHANNEL: &str = "CDSP_REPLAY_CLOCK";

fn mark_clock(log: &mut Option<EventLog>, t: i64) -> Result<(), LcmError> {
    if let Some(l) = log.as_mut() {
        l.write(&LogEvent {
            eventnum: 0,
            timestamp: t,
            channel: REPLAY_CLOCK_CHANNEL.into(),
            data: Vec::new(),
        })?;
    }
    Ok(())
}

/// What [`LiveOptions::delivery_report`] holds: one run of one node.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct DeliveryReport {
    /// The node.
    pub node: String,
    /// Its process id.
    pub pid: u32,
    /// Counts per channel: what it sent and re-sent, what it received twice and acknowledged.
    pub channels: BTreeMap<String, ChannelCounts>,
}

/// The heartbeat's line for messages re-sent and still unacknowledged ("" when none).
fn overdue_line(overdue: &[(&str, Vec<&str>)]) -> String {
    let Some((ch, silent)) = overdue.first() else { return String::new() };
    let more = if overdue.len() > 1 { format!(" and {} more", overdue.len() - 1) } else { String::new() };
    format!("awaiting acknowledgement: {ch} from {}{more}", silent.join(", "))
}

/// Runs `node` live until `stop` is set, `run_for` elapses or the node requests a stop.
pub fn run_live<N: Node>(node: N, opts: &LiveOptions, stop: Arc<AtomicBool>) -> Result<NodeStats, LcmError> {
    let lcm = Arc::new(Lcm::new(&opts.url)?);
    run_live_on(node, opts, lcm, stop)
}

/// As [`run_live`], on an existing LCM instance (e.g. a shared `memq://`).
pub fn run_live_on<N: Node>(
    node: N,
    opts: &LiveOptions,
    lcm: Arc<Lcm>,
    stop: Arc<AtomicBool>,
) -> Result<NodeStats, LcmError> {
    run_live_host(NodeHost::new(node, opts.seed), opts, lcm, stop)
}

/// As [`run_live_on`], with a prepared host (e.g. with heartbeats); `opts.seed` is not used.
pub fn run_live_host<N: Node>(
    mut host: NodeHost<N>,
    opts: &LiveOptions,
    lcm: Arc<Lcm>,
    stop: Arc<AtomicBool>,
) -> Result<NodeStats, LcmError> {
    let mut inputs = opts.record_inputs.as_ref().map(EventLog::create).transpose()?;
    let mut outputs = opts.record_outputs.as_ref().map(EventLog::create).transpose()?;
    let channels = host.node().subscriptions();
    let recv_stop = Arc::new(AtomicBool::new(false));
    let delivery = opts.delivery.as_ref().filter(|d| !d.is_empty()).map(|d| Arc::new(SharedDelivery::new(d)));
    let (inbox, recv) =
        spawn_receiver_with(lcm.clone(), &channels, opts.policy, recv_stop.clone(), delivery.clone())?;
    let t_end = opts.run_for.map(|d| Instant::now() + d);
    let node_name = host.node().name().to_owned();
    let mut last_report: Option<(Instant, BTreeMap<String, ChannelCounts>)> = None;
    let mut write_report = |force: bool| {
        let (Some(d), Some(path)) = (&delivery, &opts.delivery_report) else { return };
        // Called on every turn of the loop: at most once a second past this point.
        if !force && last_report.as_ref().is_some_and(|(t, _)| t.elapsed() < Duration::from_secs(1)) {
            return;
        }
        let counts = merge_counts(d.sender().stats(), d.receiver().stats());
        if let Some((t, _)) = last_report.as_mut().filter(|(_, c)| *c == counts) {
            *t = Instant::now();
            return;
        }
        let r = DeliveryReport { node: node_name.clone(), pid: std::process::id(), channels: counts.clone() };
        let text = serde_json::to_vec_pretty(&r).unwrap_or_default();
        if let Err(e) = write_atomic(path, &text, Durability::Volatile) {
            tracing::warn!(node = node_name, "delivery counts not written to {}: {e}", path.display());
        }
        last_report = Some((Instant::now(), counts));
    };

    let emit = |out: Vec<Outgoing>, log: &mut Option<EventLog>| -> Result<(), LcmError> {
        for o in out {
            // Tracked before it goes out: on one host the acknowledgement can be back before
            // `publish` returns.
            if let Some(d) = &delivery {
                d.sender().sent(wall_utime(), &o.channel, &o.data);
            }
            lcm.publish(&o.channel, &o.data)?;
            if let Some(l) = log.as_mut() {
                l.write(&LogEvent { eventnum: 0, timestamp: o.utime, channel: o.channel, data: o.data })?;
            }
        }
        Ok(())
    };

    let result = (|| -> Result<(), LcmError> {
        let t0 = wall_utime();
        mark_clock(&mut inputs, t0)?;
        emit(host.advance_to(t0), &mut outputs)?;
        loop {
            if stop.load(Ordering::Relaxed)
                || host.stop_requested()
                || t_end.is_some_and(|t| Instant::now() >= t)
            {
                return Ok(());
            }
            let now = wall_utime();
            if let Some(d) = &delivery {
                let events = d.sender().due(now);
                for e in events {
                    match e {
                        // A copy that cannot go out now is one more try lost, not the node's end.
                        Event::Resend { channel, data } => {
                            if let Err(e) = lcm.publish(&channel, &data) {
                                host.transport_error(&format!("re-sending on {channel}: {e}"));
                            }
                        }
                        gave_up @ Event::GaveUp { .. } => host.transport_error(&gave_up.to_string()),
                    }
                }
                host.set_transport_status(overdue_line(&d.sender().overdue()));
                write_report(false);
            }
            let resend = delivery.as_ref().and_then(|d| d.sender().next_deadline());
            let deadline = [host.next_deadline(), resend].into_iter().flatten().min();
            let wait_us = deadline.map_or(50_000, |d| (d - now).clamp(0, 50_000));
            let got = inbox.pop_timeout(Duration::from_micros(wait_us as u64));
            let d = inbox.take_drops();
            host.count_drops(0, d.overflow, d.superseded);
            match got {
                Some(m) => {
                    if let InboxPolicy::Latest { max_age_us: Some(age) } = inbox.policy(&m.channel) {
                        if wall_utime() - m.recv_utime > age {
                            host.count_drops(1, 0, 0);
                            continue;
                        }
                    }
                    // Timers due by now first: a burst of messages never holds back the state.
                    emit(host.advance_to(wall_utime()), &mut outputs)?;
                    let t = m.recv_utime.max(host.now());
                    if let Some(l) = inputs.as_mut() {
                        l.write(&LogEvent {
                            eventnum: 0,
                            timestamp: t,
                            channel: m.channel.clone(),
                            data: m.data.clone(),
                        })?;
                    }
                    let out = host.deliver(t, &m.channel, &m.data);
                    // Handled (whatever the node decided, and with what it persisted on disk):
                    // now it is acknowledged.
                    let ack = delivery
                        .as_ref()
                        .and_then(|d| d.receiver().handled(wall_utime(), &m.channel, &m.data));
                    if let Some(a) = ack.and_then(|a| a.encode().ok()) {
                        // Lost or not sent, it is answered again with the publisher's next copy.
                        let _ = lcm.publish(super::delivery::ACK_CHANNEL, &a);
                    }
                    emit(out, &mut outputs)?;
                }
                None => {
                    let out = host.advance_to(wall_utime());
                    emit(out, &mut outputs)?;
                }
            }
        }
    })();
    // The end of the run is an input too: timers fired up to here.
    let end_mark = mark_clock(&mut inputs, host.now());
    recv_stop.store(true, Ordering::Relaxed);
    write_report(true);
    let recv_result = recv.join().unwrap_or(Ok(()));
    result?;
    end_mark?;
    recv_result?;
    Ok(host.stats())
}
