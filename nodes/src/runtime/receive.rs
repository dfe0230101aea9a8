//! Receiving from LCM: on a thread of its own into a bounded [`Inbox`] ([`spawn_receiver`], the
//! live executor), or dispatched on the caller's thread into an unbounded channel
//! ([`subscribe_into`] + [`next_message`], the lockstep executors, whose protocol bounds what a
//! tick can carry and must never drop).
//!
//! The live inbox queues each channel by its [`InboxPolicy`]: a stream keeps only its newest
//! message (latest-wins: an older one is superseded, counted), a queue keeps the newest messages
//! up to a number and a size (the oldest waiting one makes room, counted: a flood cannot lock
//! out the next legitimate request; what a node has handled is never lost). The receive
//! thread only moves messages into the inbox, so LCM's own queue stays short whatever arrives.
//!
//! ```
//! use nodes::runtime::receive::{Inbox, InboxPolicy};
//! use nodes::lcm::ReceivedMessage;
//! let inbox = Inbox::new(|ch| if ch == "STATE" {
//!     InboxPolicy::Latest { max_age_us: None }
//! } else {
//!     InboxPolicy::Queue { max: 2, max_bytes: 1 << 20 }
//! });
//! let m = |ch: &str, b: u8| ReceivedMessage { channel: ch.into(), data: vec![b], recv_utime: 0 };
//! for b in 0..5 { inbox.push(m("STATE", b)); inbox.push(m("REQ", b)); }
//! let got: Vec<(String, u8)> = std::iter::from_fn(|| inbox.try_pop()).map(|m| (m.channel, m.data[0])).collect();
//! assert_eq!(got, [("STATE".into(), 4), ("REQ".into(), 3), ("REQ".into(), 4)]);
//! let d = inbox.take_drops();
//! assert_eq!((d.superseded, d.overflow), (4, 3));
//! ```

use crate::lcm::{Lcm, LcmError, ReceivedMessage};
use crate::runtime::delivery::{DeliveryOptions, Receiver as DeliveryReceiver, Sender, ACK_CHANNEL};
use crate::runtime::Outgoing;
use crossbeam_channel::Receiver;
use lcmtypes::cdsp::DeliveryAck;
use lcmtypes::LcmMessage;
use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// A receive thread (see [`spawn_receiver`]): its result is LCM's last handling error.
pub type ReceiveThread = std::thread::JoinHandle<Result<(), LcmError>>;

/// How the live inbox queues one channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InboxPolicy {
    /// Only the newest message waits (a stream: state, commands, heartbeats). A command older
    /// than `max_age_us` when its turn comes is dropped as stale.
    Latest { max_age_us: Option<i64> },
    /// A FIFO of at most `max` messages and `max_bytes` bytes (requests, demonstrations,
    /// models): a message beyond either pushes out the oldest waiting one.
    Queue { max: usize, max_bytes: usize },
}

/// The policy of each channel (the lab's comes from its registry).
pub type PolicyFn = fn(&str) -> InboxPolicy;

/// Every channel a bounded FIFO of 1024 messages and 64 MiB (the runtime's default).
pub fn default_policy(_channel: &str) -> InboxPolicy {
    InboxPolicy::Queue { max: 1024, max_bytes: 64 << 20 }
}

/// Messages the inbox did not deliver, since the last [`Inbox::take_drops`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Drops {
    /// Stream messages replaced by a newer one before their turn.
    pub superseded: u64,
    /// Queue messages pushed out (oldest first) because their channel's queue was full.
    pub overflow: u64,
}

enum Slot {
    /// The newest message of a latest-wins channel (kept in `latest`).
    Latest(String),
    /// One message of a queue channel (the oldest waiting in `queues`).
    Queued(String),
}

#[derive(Default)]
struct State {
    order: VecDeque<Slot>,
    latest: HashMap<String, ReceivedMessage>,
    /// The waiting messages of each queue channel and their bytes.
    queues: HashMap<String, (VecDeque<ReceivedMessage>, usize)>,
    drops: Drops,
}

/// The live executor's bounded inbox: see the module docs.
pub struct Inbox {
    policy: PolicyFn,
    state: Mutex<State>,
    ready: Condvar,
}

impl Inbox {
    /// An empty inbox queueing by `policy`.
    pub fn new(policy: PolicyFn) -> Self {
        Self { policy, state: Mutex::new(State::default()), ready: Condvar::new() }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The policy of `channel`.
    pub fn policy(&self, channel: &str) -> InboxPolicy {
        (self.policy)(channel)
    }

    /// Queues one message by its channel's policy; `false` when it was refused (a queue
    /// message larger than its channel's byte limit).
    pub fn push(&self, m: ReceivedMessage) -> bool {
        self.push_evicting(m).0
    }

    /// As [`Inbox::push`], also returning the queue messages it pushed out to make room (never
    /// handed to the node).
    pub fn push_evicting(&self, m: ReceivedMessage) -> (bool, Vec<ReceivedMessage>) {
        let mut evicted = Vec::new();
        let mut s = self.lock();
        match (self.policy)(&m.channel) {
            InboxPolicy::Latest { .. } => {
                let ch = m.channel.clone();
                if s.latest.insert(ch.clone(), m).is_some() {
                    s.drops.superseded += 1;
                } else {
                    s.order.push_back(Slot::Latest(ch));
                }
            }
            InboxPolicy::Queue { max, max_bytes } => {
                if m.data.len() > max_bytes {
                    s.drops.overflow += 1;
                    return (false, evicted);
                }
                let ch = m.channel.clone();
                let State { queues, drops, order, .. } = &mut *s;
                let (q, bytes) = queues.entry(ch.clone()).or_default();
                // Full: the oldest waiting message makes room (a flood must not lock out the
                // next legitimate message); its slot in `order` is skipped when it comes up.
                while !q.is_empty() && (q.len() >= max || *bytes + m.data.len() > max_bytes) {
                    let old = q.pop_front().expect("not empty");
                    *bytes -= old.data.len();
                    drops.overflow += 1;
                    evicted.push(old);
                }
                *bytes += m.data.len();
                q.push_back(m);
                order.push_back(Slot::Queued(ch));
            }
        }
        drop(s);
        self.ready.notify_one();
        (true, evicted)
    }

    fn pop_locked(s: &mut State) -> Option<ReceivedMessage> {
        while let Some(slot) = s.order.pop_front() {
            let m = match slot {
                Slot::Latest(ch) => s.latest.remove(&ch),
                Slot::Queued(ch) => s.queues.get_mut(&ch).and_then(|(q, bytes)| {
                    let m = q.pop_front()?;
                    *bytes -= m.data.len();
                    Some(m)
                }),
            };
            if m.is_some() {
                return m;
            }
        }
        None
    }

    /// The oldest waiting message, if any.
    pub fn try_pop(&self) -> Option<ReceivedMessage> {
        Self::pop_locked(&mut self.lock())
    }

    /// The oldest waiting message, waiting up to `timeout` for one.
    pub fn pop_timeout(&self, timeout: Duration) -> Option<ReceivedMessage> {
        let deadline = Instant::now() + timeout;
        let mut s = self.lock();
        loop {
            if let Some(m) = Self::pop_locked(&mut s) {
                return Some(m);
            }
            let now = Instant::now();
            if now >= deadline {
                return None;
            }
            s = self.ready.wait_timeout(s, deadline - now).unwrap_or_else(|e| e.into_inner()).0;
        }
    }

    /// The drops since the last call.
    pub fn take_drops(&self) -> Drops {
        std::mem::take(&mut self.lock().drops)
    }
}

/// LCM's own per-subscription queue on the live path: the receive thread empties it into the
/// inbox as fast as datagrams come, so this only bounds LCM's memory if that thread stalls.
const LIVE_LCM_QUEUE: i32 = 4096;

/// Subscribes `channels` on `lcm` and moves every message into a bounded [`Inbox`] queueing by
/// `policy`, from a receive thread that handles LCM until `stop` is set. Returns the inbox and
/// the thread.
pub fn spawn_receiver(
    lcm: Arc<Lcm>,
    channels: &[String],
    policy: PolicyFn,
    stop: Arc<AtomicBool>,
) -> Result<(Arc<Inbox>, ReceiveThread), LcmError> {
    spawn_receiver_with(lcm, channels, policy, stop, None)
}

/// The live executor's acknowledged delivery ([`super::delivery`]), shared by its two threads:
/// the receive thread de-duplicates copies as they arrive, answers copies of messages already
/// handled, and hands acknowledgements of the node's own messages to the sender; the node's
/// thread acknowledges each message once its handler has run, and publishes, re-sends and
/// gives up.
pub struct SharedDelivery {
    /// The publishing side.
    sender: Mutex<Sender>,
    /// The receiving side.
    receiver: Mutex<DeliveryReceiver>,
    /// Whether this node publishes a channel that must be acknowledged (then it subscribes to
    /// the acknowledgements).
    pub sends: bool,
}

impl SharedDelivery {
    /// Both sides for `opts`.
    pub fn new(opts: &DeliveryOptions) -> Self {
        Self {
            sender: Mutex::new(Sender::new(opts)),
            receiver: Mutex::new(DeliveryReceiver::new(opts)),
            sends: !opts.ackers.is_empty(),
        }
    }
    /// The sending side, locked.
    pub fn sender(&self) -> std::sync::MutexGuard<'_, Sender> {
        self.sender.lock().unwrap_or_else(|e| e.into_inner())
    }
    /// The receiving side, locked.
    pub fn receiver(&self) -> std::sync::MutexGuard<'_, DeliveryReceiver> {
        self.receiver.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// As [`spawn_receiver`], with acknowledged delivery: of the copies on a channel `delivery`
/// de-duplicates only the first goes into the inbox (the node's thread acknowledges it once
/// handled); a copy of a message already handled is acknowledged on [`ACK_CHANNEL`] by this
/// thread (between two `lcm_handle` calls, never from inside LCM's callback); acknowledgements
/// of this node's own messages go to its sender.
pub fn spawn_receiver_with(
    lcm: Arc<Lcm>,
    channels: &[String],
    policy: PolicyFn,
    stop: Arc<AtomicBool>,
    delivery: Option<Arc<SharedDelivery>>,
) -> Result<(Arc<Inbox>, ReceiveThread), LcmError> {
    let inbox = Arc::new(Inbox::new(policy));
    let acks_out: Arc<Mutex<Vec<DeliveryAck>>> = Arc::default();
    for ch in channels {
        let inbox = inbox.clone();
        let (delivery, acks_out) = (delivery.clone(), acks_out.clone());
        lcm.subscribe_with_queue(ch, LIVE_LCM_QUEUE, move |m| {
            let Some(d) = &delivery else {
                inbox.push(m.clone());
                return;
            };
            let now = super::live::wall_utime();
            let r = d.receiver().receive(now, &m.channel, &m.data);
            if r.deliver {
                // Refused or pushed out by the inbox, a message never reaches the node: it is
                // forgotten (not acknowledged), so that the publisher's next copy gets through.
                let (accepted, evicted) = inbox.push_evicting(m.clone());
                let mut rx = d.receiver();
                if !accepted {
                    rx.forget(&m.channel, &m.data);
                }
                for e in evicted {
                    rx.forget(&e.channel, &e.data);
                }
            }
            if let Some(a) = r.ack {
                acks_out.lock().unwrap_or_else(|e| e.into_inner()).push(a);
            }
        })?;
    }
    if let Some(d) = delivery.as_ref().filter(|d| d.sends) {
        let d = d.clone();
        lcm.subscribe_with_queue(ACK_CHANNEL, LIVE_LCM_QUEUE, move |m| {
            // Anyone may publish here: what does not decode is ignored.
            if let Ok(a) = DeliveryAck::decode(&m.data) {
                d.sender().acknowledged(&a);
            }
        })?;
    }
    let handle = std::thread::Builder::new()
        .name("lcm-recv".into())
        .spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                lcm.handle_timeout(Duration::from_millis(20))?;
                let acks = std::mem::take(&mut *acks_out.lock().unwrap_or_else(|e| e.into_inner()));
                for a in acks {
                    // An acknowledgement that cannot be encoded or sent is one the publisher
                    // will ask for again with its next copy.
                    if let Ok(data) = a.encode() {
                        let _ = lcm.publish(ACK_CHANNEL, &data);
                    }
                }
            }
            Ok(())
        })
        .expect("spawn receive thread");
    Ok((inbox, handle))
}

/// Subscribes `channels` on `lcm`, forwarding every message into the returned receiver; the
/// caller's own thread dispatches with [`next_message`]. The lockstep executors do this instead
/// of [`spawn_receiver`]: a receive thread of ours adds a second wake-up (and a context switch)
/// to every datagram on top of LCM's own receive thread, and in lockstep every node is woken by
/// every datagram of the session.
pub(crate) fn subscribe_into(lcm: &Lcm, channels: &[String]) -> Result<Receiver<ReceivedMessage>, LcmError> {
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
pub(crate) fn next_message(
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

pub(crate) fn publish_all(lcm: &Lcm, out: &[Outgoing]) -> Result<(), LcmError> {
    for o in out {
        lcm.publish(&o.channel, &o.data)?;
    }
    Ok(())
}
