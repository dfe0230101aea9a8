//! Acknowledged delivery of reliable channels in live sessions: the pure core.
//!
//! LCM's udpm is best effort: a datagram (or one fragment of a large message) that is lost is
//! gone. Lockstep sessions repair losses in their own protocol ([`super::lockstep`]); live
//! sessions use this. A message on a channel that must be heard ([`DeliveryOptions::ackers`]:
//! the registry's reliable channels and their subscribers in the session) is kept by its
//! publisher's [`Sender`] and published again, with the same bytes, until every node that must
//! hear it has acknowledged it on [`ACK_CHANNEL`], at most [`DeliveryOptions::max_tries`] times
//! with the interval doubling from [`DeliveryOptions::first_resend_us`] up to
//! [`DeliveryOptions::max_interval_us`]. Then it gives up and says so ([`Event::GaveUp`]: the
//! live executor counts it as the node's error, so the heartbeat names the channel and the
//! silent peers).
//!
//! The receiving side, [`Receiver`], hands the node only the first copy that arrives and
//! acknowledges it once the node has handled it: an acknowledged message is one whose handler
//! ran, with whatever it persisted on disk, so a node killed between receiving and handling gets
//! the next copy after its restart. A copy of a message already handled is acknowledged at once
//! (the first acknowledgement was lost). A message is identified by its channel and the FNV-1a
//! hash of its bytes: every reliable message of the lab carries its id (demo id, request id, plan
//! id) and its publisher's clock, so equal bytes on one channel are one message and a re-sent
//! copy is recognised; the node sees it exactly once. The receiver remembers the last
//! [`DEDUP_WINDOW`] hashes per channel.
//!
//! Nothing here reads a clock or a socket: times are µs passed in, and the executor publishes
//! what the core returns ([`super::live`]).
//!
//! ```
//! use nodes::runtime::delivery::{DeliveryOptions, Event, Receiver, Sender, Received};
//! let opts = DeliveryOptions::new("trainer")
//!     .must_hear("TRAIN_STATUS", &["demonstrator"])
//!     .acknowledge("TRAIN_REQUEST");
//! let mut tx = Sender::new(&opts);
//! tx.sent(0, "TRAIN_STATUS", b"queued #1");
//! // Nothing came back: re-sent after 200 ms.
//! assert!(matches!(tx.due(200_000).as_slice(), [Event::Resend { .. }]));
//! // The demonstrator hears the copy, handles it and acknowledges; the trainer stops.
//! let mut rx = Receiver::new(&DeliveryOptions::new("demonstrator").acknowledge("TRAIN_STATUS"));
//! let Received { deliver, .. } = rx.receive(210_000, "TRAIN_STATUS", b"queued #1");
//! assert!(deliver);
//! let ack = rx.handled(211_000, "TRAIN_STATUS", b"queued #1").unwrap();
//! tx.acknowledged(&ack);
//! assert_eq!(tx.pending(), 0);
//! assert_eq!(tx.stats()["TRAIN_STATUS"].resent, 1);
//! // A later copy is acknowledged again but not delivered twice.
//! let again = rx.receive(400_000, "TRAIN_STATUS", b"queued #1");
//! assert!(!again.deliver && again.ack.is_some());
//! ```

use lcmtypes::cdsp::DeliveryAck;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};

/// The channel acknowledgements travel on (the session URL).
pub const ACK_CHANNEL: &str = "DELIVERY_ACK";
/// Hashes a receiver remembers per channel to recognise re-sent copies.
pub const DEDUP_WINDOW: usize = 4096;

/// FNV-1a, 64 bits: the identity of a message's bytes (the same on every host and build).
pub fn fnv1a(data: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in data {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// What a node's acknowledged delivery does: which of its channels must be heard by whom, which
/// channels it acknowledges, and the re-send schedule.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeliveryOptions {
    /// The node's name (what its acknowledgements say).
    pub node: String,
    /// Channels this node publishes that must be acknowledged, with the nodes that must.
    pub ackers: BTreeMap<String, BTreeSet<String>>,
    /// Channels this node acknowledges (and de-duplicates).
    pub acks: BTreeSet<String>,
    /// Channels this node de-duplicates without acknowledging (a session recorder: nobody waits
    /// for it, but it must write each message once).
    pub quiet: BTreeSet<String>,
    /// First re-send this long after the first publication (µs).
    pub first_resend_us: i64,
    /// The interval doubles after each re-send up to this (µs).
    pub max_interval_us: i64,
    /// Publications in all (the first one included) before giving up.
    pub max_tries: u32,
}

impl DeliveryOptions {
    /// Nothing to send or acknowledge yet; the default schedule: re-sent 200 ms after the first
    /// publication, the interval doubling to 1.6 s, 12 publications in all (the last 14.2 s after
    /// the first), given up 15.8 s after the first.
    pub fn new(node: &str) -> Self {
        Self {
            node: node.to_owned(),
            ackers: BTreeMap::new(),
            acks: BTreeSet::new(),
            quiet: BTreeSet::new(),
            first_resend_us: 200_000,
            max_interval_us: 1_600_000,
            max_tries: 12,
        }
    }
    /// `channel` must be acknowledged by every node in `by` (none: not tracked).
    pub fn must_hear(mut self, channel: &str, by: &[&str]) -> Self {
        if !by.is_empty() {
            self.ackers.entry(channel.to_owned()).or_default().extend(by.iter().map(|s| s.to_string()));
        }
        self
    }
    /// This node acknowledges `channel`.
    pub fn acknowledge(mut self, channel: &str) -> Self {
        self.acks.insert(channel.to_owned());
        self
    }
    /// This node de-duplicates `channel` but does not acknowledge it.
    pub fn deduplicate(mut self, channel: &str) -> Self {
        self.quiet.insert(channel.to_owned());
        self
    }
    /// Whether there is anything to do (a node with no reliable channel needs no ack channel).
    pub fn is_empty(&self) -> bool {
        self.ackers.is_empty() && self.acks.is_empty() && self.quiet.is_empty()
    }
    /// The schedule's first interval and tries must make sense.
    pub fn check(&self) -> Result<(), String> {
        if self.first_resend_us <= 0 || self.max_interval_us < self.first_resend_us {
            return Err(format!(
                "re-send interval {} µs up to {} µs: the first must be positive and not above the largest",
                self.first_resend_us, self.max_interval_us
            ));
        }
        if self.max_tries == 0 {
            return Err("max_tries must be at least 1 (the first publication)".into());
        }
        Ok(())
    }
    /// When a message nobody acknowledges is given up, counted from its first publication (µs).
    pub fn give_up_after_us(&self) -> i64 {
        let (mut t, mut step) = (0i64, self.first_resend_us);
        for _ in 1..self.max_tries {
            t += step;
            step = (step * 2).min(self.max_interval_us);
        }
        t + step
    }
}

/// Per-channel counts of one node's delivery (what `cdsp lab` sums into `report.json`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChannelCounts {
    /// Messages published that had to be acknowledged.
    pub sent: u64,
    /// Copies published again.
    pub resent: u64,
    /// Messages every acker acknowledged.
    pub acknowledged: u64,
    /// Messages given up (some acker never answered).
    pub unacknowledged: u64,
    /// Copies received of messages already delivered (not handed to the node again).
    pub duplicates: u64,
    /// Acknowledgements published.
    pub acks_sent: u64,
}

struct Pending {
    channel: String,
    hash: u64,
    data: Vec<u8>,
    first_us: i64,
    waiting: BTreeSet<String>,
    tries: u32,
    next_us: i64,
    interval_us: i64,
}

/// What [`Sender::due`] asks the executor to do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Event {
    /// Publish these bytes on this channel again.
    Resend { channel: String, data: Vec<u8> },
    /// The message was published `tries` times over `over_us` and these nodes never
    /// acknowledged it.
    GaveUp { channel: String, hash: u64, size: usize, silent: Vec<String>, tries: u32, over_us: i64 },
}

impl std::fmt::Display for Event {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Event::Resend { channel, data } => write!(f, "{channel}: re-sent {} bytes", data.len()),
            Event::GaveUp { channel, hash, size, silent, tries, over_us } => write!(
                f,
                "{channel} message {hash:016x} ({size} bytes) not acknowledged by {} after {tries} \
                 publications over {:.1} s: is it running, and does it hear this host (cdsp doctor)?",
                silent.join(", "),
                *over_us as f64 * 1e-6
            ),
        }
    }
}

/// The publishing side: keeps each message until it is acknowledged or given up.
pub struct Sender {
    opts: DeliveryOptions,
    pending: Vec<Pending>,
    stats: BTreeMap<String, ChannelCounts>,
}

impl Sender {
    /// A sender for `opts.ackers`.
    pub fn new(opts: &DeliveryOptions) -> Self {
        Self { opts: opts.clone(), pending: Vec::new(), stats: BTreeMap::new() }
    }

    /// The node published `data` on `channel` at `now`: track it if the channel must be heard.
    /// Bytes already waiting on that channel are the same message (its schedule goes on).
    pub fn sent(&mut self, now: i64, channel: &str, data: &[u8]) {
        let Some(ackers) = self.opts.ackers.get(channel) else { return };
        let hash = fnv1a(data);
        if self.pending.iter().any(|p| p.hash == hash && p.channel == channel && p.data == data) {
            return;
        }
        self.stats.entry(channel.to_owned()).or_default().sent += 1;
        self.pending.push(Pending {
            channel: channel.to_owned(),
            hash,
            data: data.to_vec(),
            first_us: now,
            waiting: ackers.clone(),
            tries: 1,
            next_us: now + self.opts.first_resend_us,
            interval_us: self.opts.first_resend_us,
        });
    }

    /// An acknowledgement arrived: the node it names has the message.
    pub fn acknowledged(&mut self, ack: &DeliveryAck) {
        let hash = ack.hash as u64;
        let Some(i) = self
            .pending
            .iter()
            .position(|p| p.hash == hash && p.channel == ack.channel && p.data.len() == ack.size as usize)
        else {
            return;
        };
        let p = &mut self.pending[i];
        p.waiting.remove(&ack.node);
        if p.waiting.is_empty() {
            let p = self.pending.remove(i);
            self.stats.entry(p.channel).or_default().acknowledged += 1;
        }
    }

    /// Re-sends and give-ups due by `now`, oldest first.
    pub fn due(&mut self, now: i64) -> Vec<Event> {
        let mut out = Vec::new();
        let mut i = 0;
        // `pending` stays in order of first publication (removals keep the order).
        while i < self.pending.len() {
            let p = &mut self.pending[i];
            if p.next_us > now {
                i += 1;
                continue;
            }
            if p.tries >= self.opts.max_tries {
                let p = self.pending.remove(i);
                self.stats.entry(p.channel.clone()).or_default().unacknowledged += 1;
                out.push(Event::GaveUp {
                    size: p.data.len(),
                    hash: p.hash,
                    silent: p.waiting.into_iter().collect(),
                    tries: p.tries,
                    over_us: now - p.first_us,
                    channel: p.channel,
                });
                continue;
            }
            p.tries += 1;
            p.interval_us = (p.interval_us * 2).min(self.opts.max_interval_us);
            p.next_us = now + p.interval_us;
            self.stats.entry(p.channel.clone()).or_default().resent += 1;
            out.push(Event::Resend { channel: p.channel.clone(), data: p.data.clone() });
            i += 1;
        }
        out
    }

    /// When the next re-send or give-up is due.
    pub fn next_deadline(&self) -> Option<i64> {
        self.pending.iter().map(|p| p.next_us).min()
    }
    /// Messages waiting for an acknowledgement.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }
    /// Messages waiting that have been re-sent at least once, with the nodes still silent (for
    /// the heartbeat).
    pub fn overdue(&self) -> Vec<(&str, Vec<&str>)> {
        self.pending
            .iter()
            .filter(|p| p.tries > 1)
            .map(|p| (p.channel.as_str(), p.waiting.iter().map(String::as_str).collect()))
            .collect()
    }
    /// Counts so far, per channel.
    pub fn stats(&self) -> &BTreeMap<String, ChannelCounts> {
        &self.stats
    }
}

/// What [`Receiver::receive`] decided about one copy.
#[derive(Debug, Clone, PartialEq)]
pub struct Received {
    /// Hand it to the node (the first copy, or a channel that is not acknowledged).
    pub deliver: bool,
    /// Publish this acknowledgement.
    pub ack: Option<DeliveryAck>,
}

#[derive(Default)]
struct Seen {
    order: VecDeque<u64>,
    /// Copies received of each remembered message, and whether the node has handled it.
    state: HashMap<u64, (i32, bool)>,
}

/// The receiving side: delivers each message once, acknowledges it once the node has handled
/// it ([`Receiver::handled`]) and every copy after that.
pub struct Receiver {
    node: String,
    acks: BTreeSet<String>,
    quiet: BTreeSet<String>,
    seen: BTreeMap<String, Seen>,
    stats: BTreeMap<String, ChannelCounts>,
}

impl Receiver {
    /// A receiver acknowledging `opts.acks`, de-duplicating those and `opts.quiet`.
    pub fn new(opts: &DeliveryOptions) -> Self {
        Self {
            node: opts.node.clone(),
            acks: opts.acks.clone(),
            quiet: opts.quiet.clone(),
            seen: BTreeMap::new(),
            stats: BTreeMap::new(),
        }
    }

    fn ack(&mut self, now: i64, channel: &str, hash: u64, size: usize, copies: i32) -> DeliveryAck {
        self.stats.entry(channel.to_owned()).or_default().acks_sent += 1;
        DeliveryAck {
            utime: now,
            node: self.node.clone(),
            channel: channel.to_owned(),
            hash: hash as i64,
            size: size.min(i32::MAX as usize) as i32,
            copies,
        }
    }

    /// A copy of a message on `channel` arrived at `now`. The first copy is delivered (and
    /// acknowledged when [`Receiver::handled`] says the node is done with it); a later copy is
    /// not delivered, and acknowledged at once if the node has handled the message (its
    /// acknowledgement was lost), else left to that acknowledgement.
    pub fn receive(&mut self, now: i64, channel: &str, data: &[u8]) -> Received {
        let acknowledge = self.acks.contains(channel);
        if !acknowledge && !self.quiet.contains(channel) {
            return Received { deliver: true, ack: None };
        }
        let hash = fnv1a(data);
        let seen = self.seen.entry(channel.to_owned()).or_default();
        let first = !seen.state.contains_key(&hash);
        if first {
            seen.order.push_back(hash);
            if seen.order.len() > DEDUP_WINDOW {
                if let Some(old) = seen.order.pop_front() {
                    seen.state.remove(&old);
                }
            }
        }
        // A channel nobody acknowledges is "handled" on arrival: only duplicates matter there.
        let entry = seen.state.entry(hash).or_insert((0, !acknowledge));
        entry.0 = entry.0.saturating_add(1);
        let (copies, handled) = *entry;
        if !first {
            self.stats.entry(channel.to_owned()).or_default().duplicates += 1;
        }
        let ack =
            (acknowledge && !first && handled).then(|| self.ack(now, channel, hash, data.len(), copies));
        Received { deliver: first, ack }
    }

    /// The node has handled the message (its handler returned, whatever it decided): the
    /// acknowledgement to publish, if the channel is acknowledged.
    pub fn handled(&mut self, now: i64, channel: &str, data: &[u8]) -> Option<DeliveryAck> {
        if !self.acks.contains(channel) {
            return None;
        }
        let hash = fnv1a(data);
        let entry = self.seen.get_mut(channel)?.state.get_mut(&hash)?;
        entry.1 = true;
        let copies = entry.0;
        Some(self.ack(now, channel, hash, data.len(), copies))
    }

    /// Forget a message that was delivered but never reached the node (the inbox refused it or
    /// pushed it out): the next copy must get through.
    pub fn forget(&mut self, channel: &str, data: &[u8]) {
        if let Some(s) = self.seen.get_mut(channel) {
            let h = fnv1a(data);
            if s.state.remove(&h).is_some() {
                s.order.retain(|x| *x != h);
            }
        }
    }

    /// Counts so far, per channel.
    pub fn stats(&self) -> &BTreeMap<String, ChannelCounts> {
        &self.stats
    }
}

/// A live session's log as its nodes saw it: on the channels `reliable` names, the first copy of
/// each message (channel and bytes) is kept and every later copy (a re-send) dropped, with the
/// same window as a [`Receiver`]. Logs without acknowledgements ([`ACK_CHANNEL`]) are returned
/// as they are: only acknowledged delivery makes equal bytes one message. Also returns how many
/// copies were dropped per channel.
pub fn first_copies(
    events: Vec<crate::lcm::eventlog::LogEvent>,
    reliable: impl Fn(&str) -> bool,
) -> (Vec<crate::lcm::eventlog::LogEvent>, BTreeMap<String, u64>) {
    let mut dropped = BTreeMap::new();
    if !events.iter().any(|e| e.channel == ACK_CHANNEL) {
        return (events, dropped);
    }
    let mut opts = DeliveryOptions::new("log");
    opts.quiet = events.iter().filter(|e| reliable(&e.channel)).map(|e| e.channel.clone()).collect();
    let mut rx = Receiver::new(&opts);
    let kept = events
        .into_iter()
        .filter(|e| {
            let first = rx.receive(e.timestamp, &e.channel, &e.data).deliver;
            if !first {
                *dropped.entry(e.channel.clone()).or_default() += 1;
            }
            first
        })
        .collect();
    (kept, dropped)
}

impl std::ops::AddAssign for ChannelCounts {
    fn add_assign(&mut self, c: Self) {
        self.sent += c.sent;
        self.resent += c.resent;
        self.acknowledged += c.acknowledged;
        self.unacknowledged += c.unacknowledged;
        self.duplicates += c.duplicates;
        self.acks_sent += c.acks_sent;
    }
}

/// A node's counts, sender's and receiver's merged per channel.
pub fn merge_counts(
    a: &BTreeMap<String, ChannelCounts>,
    b: &BTreeMap<String, ChannelCounts>,
) -> BTreeMap<String, ChannelCounts> {
    let mut out = a.clone();
    for (ch, c) in b {
        *out.entry(ch.clone()).or_default() += *c;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn opts() -> DeliveryOptions {
        DeliveryOptions::new("logger").must_hear("DEMO", &["trainer", "demonstrator"])
    }

    #[test]
    fn fnv_matches_the_published_test_vectors() {
        assert_eq!(fnv1a(b""), 0xcbf29ce484222325);
        assert_eq!(fnv1a(b"a"), 0xaf63dc4c8601ec8c);
        assert_eq!(fnv1a(b"foobar"), 0x85944171f73967e8);
    }

    #[test]
    fn the_schedule_doubles_then_gives_up_naming_the_silent_node() {
        let o = opts();
        assert_eq!(o.give_up_after_us(), 200_000 + 400_000 + 800_000 + 1_600_000 * 9);
        let mut tx = Sender::new(&o);
        tx.sent(1_000, "DEMO", b"demo 1");
        tx.sent(1_000, "OTHER", b"not tracked");
        assert_eq!(tx.pending(), 1);
        // The trainer answers, the demonstrator never does.
        let ack = |node: &str| DeliveryAck {
            node: node.into(),
            channel: "DEMO".into(),
            hash: fnv1a(b"demo 1") as i64,
            size: 6,
            ..Default::default()
        };
        tx.acknowledged(&ack("trainer"));
        let mut resend_at = Vec::new();
        let mut gave_up = None;
        let mut t = 1_000;
        while gave_up.is_none() {
            t = tx.next_deadline().unwrap();
            for e in tx.due(t) {
                match e {
                    Event::Resend { .. } => resend_at.push(t - 1_000),
                    g @ Event::GaveUp { .. } => gave_up = Some(g),
                }
            }
        }
        assert_eq!(&resend_at[..4], &[200_000, 600_000, 1_400_000, 3_000_000]);
        assert_eq!(resend_at.len(), 11, "12 publications in all");
        let Some(Event::GaveUp { silent, tries, over_us, .. }) = &gave_up else { unreachable!() };
        assert_eq!((silent.as_slice(), *tries, *over_us), (&["demonstrator".to_string()][..], 12, t - 1_000));
        assert_eq!(*over_us, o.give_up_after_us());
        let text = gave_up.unwrap().to_string();
        assert!(
            text.contains("DEMO") && text.contains("demonstrator") && text.contains("cdsp doctor"),
            "{text}"
        );
        assert_eq!(tx.pending(), 0);
        let c = tx.stats()["DEMO"];
        assert_eq!((c.sent, c.resent, c.acknowledged, c.unacknowledged), (1, 11, 0, 1));
    }

    #[test]
    fn an_ack_for_other_bytes_or_another_channel_changes_nothing() {
        let mut tx = Sender::new(&opts());
        tx.sent(0, "DEMO", b"demo 1");
        for (ch, h, size) in
            [("DEMO", fnv1a(b"demo 2"), 6), ("OTHER", fnv1a(b"demo 1"), 6), ("DEMO", fnv1a(b"demo 1"), 7)]
        {
            let a = DeliveryAck {
                node: "trainer".into(),
                channel: ch.into(),
                hash: h as i64,
                size,
                ..Default::default()
            };
            tx.acknowledged(&a);
        }
        assert_eq!(tx.overdue().len(), 0);
        tx.due(200_000);
        assert_eq!(tx.overdue(), vec![("DEMO", vec!["demonstrator", "trainer"])]);
    }

    #[test]
    fn the_same_bytes_published_twice_are_one_message() {
        let mut tx = Sender::new(&opts());
        tx.sent(0, "DEMO", b"x");
        tx.sent(5, "DEMO", b"x");
        assert_eq!((tx.pending(), tx.stats()["DEMO"].sent), (1, 1));
    }

    /// Over a link that loses `loss` of the copies each way, every message is delivered exactly
    /// once to both receivers, in at most the schedule's time, or given up (never twice).
    #[test]
    fn over_a_lossy_link_each_message_arrives_exactly_once() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let o = opts();
        let mut tx = Sender::new(&o);
        let mut rxs: Vec<(Receiver, Vec<Vec<u8>>)> = ["trainer", "demonstrator"]
            .iter()
            .map(|n| (Receiver::new(&DeliveryOptions::new(n).acknowledge("DEMO")), Vec::new()))
            .collect();
        let loss = 0.3;
        let msgs: Vec<Vec<u8>> = (0..200u32).map(|i| format!("demo {i}").into_bytes()).collect();
        let mut wire: Vec<(String, Vec<u8>)> = Vec::new();
        let mut t = 0;
        for m in &msgs {
            tx.sent(t, "DEMO", m);
            wire.push(("DEMO".into(), m.clone()));
            t += 10_000;
        }
        for step in 0..2_000 {
            let now = step * 10_000;
            for e in tx.due(now) {
                if let Event::Resend { channel, data } = e {
                    wire.push((channel, data));
                }
            }
            for (ch, data) in std::mem::take(&mut wire) {
                for (rx, got) in rxs.iter_mut() {
                    if rng.gen::<f64>() < loss {
                        continue;
                    }
                    let r = rx.receive(now, &ch, &data);
                    // The node handles the first copy at once; its acknowledgement, or that
                    // of a later copy, travels back over the same lossy link.
                    let ack = if r.deliver {
                        got.push(data.clone());
                        rx.handled(now, &ch, &data)
                    } else {
                        r.ack
                    };
                    if rng.gen::<f64>() >= loss {
                        tx.acknowledged(&ack.unwrap());
                    }
                }
            }
        }
        let c = tx.stats()["DEMO"];
        assert_eq!(c.acknowledged + c.unacknowledged, 200);
        // 30 % loss each way over 12 tries: a message fails only if every round trip to one
        // receiver fails, (1 - 0.49)^12 ≈ 3e-4 per receiver.
        assert!(c.unacknowledged <= 1, "{c:?}");
        assert!(c.resent > 100, "{c:?}");
        for (rx, got) in &rxs {
            let mut sorted = got.clone();
            sorted.sort();
            sorted.dedup();
            assert_eq!(sorted.len(), got.len(), "delivered twice");
            assert!(got.len() >= 199, "{}", got.len());
            assert!(rx.stats()["DEMO"].duplicates > 0);
        }
    }

    #[test]
    fn a_receiver_acknowledges_what_was_handled_and_forgets_what_it_is_told_to() {
        let mut rx = Receiver::new(&DeliveryOptions::new("t").acknowledge("A"));
        let first = rx.receive(0, "A", b"m");
        assert!(first.deliver && first.ack.is_none(), "not acknowledged before it is handled");
        // A copy while the first waits in the inbox: neither delivered nor acknowledged.
        assert_eq!(rx.receive(0, "A", b"m"), Received { deliver: false, ack: None });
        assert_eq!(rx.handled(1, "A", b"m").unwrap().copies, 2);
        // A copy after that: its acknowledgement was lost, so acknowledged again at once.
        let late = rx.receive(2, "A", b"m");
        assert_eq!((late.deliver, late.ack.unwrap().copies), (false, 3));
        assert_eq!(rx.stats()["A"].acks_sent, 2);
        assert_eq!(rx.handled(3, "A", b"never received"), None);
        // Pushed out of the inbox unhandled: the next copy is delivered.
        rx.forget("A", b"m");
        assert!(rx.receive(0, "A", b"m").deliver);
        assert!(rx.receive(0, "B", b"m").ack.is_none());
        for i in 0..DEDUP_WINDOW as u32 {
            rx.receive(0, "A", &i.to_le_bytes());
        }
        assert!(rx.receive(0, "A", b"m").deliver, "pushed out of the window");
        let mut quiet = Receiver::new(&DeliveryOptions::new("rec").deduplicate("A"));
        let (a, b) = (quiet.receive(0, "A", b"m"), quiet.receive(0, "A", b"m"));
        assert_eq!((a.deliver, b.deliver, a.ack.is_none(), b.ack.is_none()), (true, false, true, true));
    }

    #[test]
    fn a_live_log_keeps_the_first_copy_of_each_reliable_message() {
        use crate::lcm::eventlog::LogEvent;
        let ev = |t: i64, ch: &str, d: &[u8]| LogEvent {
            eventnum: 0,
            timestamp: t,
            channel: ch.into(),
            data: d.to_vec(),
        };
        let log = vec![
            ev(0, "DEMO", b"a"),
            ev(1, "STATE", b"s"),
            ev(2, "STATE", b"s"),
            ev(3, "DEMO", b"a"),
            ev(4, "DEMO", b"b"),
        ];
        let reliable = |c: &str| c == "DEMO";
        // Without acknowledgements in the log, equal bytes may be two messages: nothing dropped.
        let (kept, dropped) = first_copies(log.clone(), reliable);
        assert_eq!((kept.len(), dropped.len()), (5, 0));
        let mut acked = log;
        acked.push(ev(5, ACK_CHANNEL, b"ack"));
        let (kept, dropped) = first_copies(acked, reliable);
        assert_eq!(kept.iter().map(|e| e.timestamp).collect::<Vec<_>>(), [0, 1, 2, 4, 5]);
        assert_eq!(dropped, [("DEMO".to_string(), 1)].into());
    }

    #[test]
    fn a_bad_schedule_is_refused() {
        let mut o = opts();
        assert!(o.check().is_ok());
        o.max_tries = 0;
        assert!(o.check().unwrap_err().contains("max_tries"));
        let mut o = opts();
        o.first_resend_us = 0;
        assert!(o.check().is_err());
    }
}
