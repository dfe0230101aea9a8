//! The lockstep protocol's pure state machines: [`Follower`] (buffers messages, handles a tick
//! once the clock's counts are met) and [`Master`] (owns the clock, counts every channel, waits
//! for acknowledgements). No LCM, no threads, no clock: the transports and the in-process lab
//! feed them bytes. See the [module docs](super) for the protocol.

use super::repair::{fold, nack_msg, repair_messages, SIM_NACK_CHANNEL, SIM_REPAIR_CHANNEL};
use crate::runtime::{Node, NodeHost, Outgoing};
use lcmtypes::cdsp::{SimAck, SimClock, SimRepair};
use lcmtypes::LcmMessage;
use std::collections::{BTreeMap, BTreeSet, VecDeque};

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
    /// How many messages of each channel were delivered, in delivery order (channels with none
    /// left out).
    pub delivered: Vec<(String, usize)>,
}

/// Channels that are never counted nor buffered: the protocol's own (clock, acks, requests for
/// lost messages and their repairs) and LCM's start-up self-test (sent by every process when it
/// first subscribes, at a time of its own).
pub fn is_protocol_channel(channel: &str) -> bool {
    matches!(
        channel,
        SIM_CLOCK_CHANNEL | SIM_ACK_CHANNEL | SIM_NACK_CHANNEL | SIM_REPAIR_CHANNEL | LCM_SELF_TEST_CHANNEL
    )
}

/// The hash a clock carries of a channel's last message (FNV-1a, 64 bits, as an `int64_t`).
pub fn message_hash(data: &[u8]) -> i64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in data {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    h as i64
}

/// A decoded repair: its channel, the number of its first message, the messages.
fn decode_repair(data: &[u8]) -> Option<(String, i64, Vec<Vec<u8>>)> {
    let r = SimRepair::decode(data).map_err(|e| tracing::warn!("bad sim repair message: {e}")).ok()?;
    let msgs = repair_messages(&r);
    if msgs.is_none() {
        tracing::warn!(channel = r.channel, "sim repair message whose sizes do not add up: ignored");
    }
    Some((r.channel, r.first, msgs?))
}

/// The part of a repair (messages `first …`) from number `base` on, if it reaches that far.
fn from_base(first: i64, msgs: &[Vec<u8>], base: i64) -> Option<&[Vec<u8>]> {
    let skip = usize::try_from(base - first).ok()?;
    (skip < msgs.len()).then(|| &msgs[skip..])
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
    ///
    /// A channel counts as short also when its count is made up but the message in the last
    /// counted place is not the one the clock names (`lasts`): one was lost and a later tick's
    /// message, arrived early, took its place; `arrived` then says one less than needed.
    pub fn missing(&self) -> Vec<(String, usize, usize)> {
        let Some(c) = &self.pending else { return Vec::new() };
        let lasts: BTreeMap<&str, i64> =
            c.channels.iter().map(String::as_str).zip(c.lasts.iter().copied()).collect();
        self.needed(c)
            .into_iter()
            .filter_map(|(ch, need)| {
                let q = self.inbox.get(&ch);
                let have = q.map_or(0, VecDeque::len);
                if have < need {
                    return Some((ch, have, need));
                }
                let wrong = need > 0
                    && lasts
                        .get(ch.as_str())
                        .is_some_and(|&h| q.is_some_and(|q| message_hash(&q[need - 1]) != h));
                wrong.then_some((ch, need - 1, need))
            })
            .collect()
    }

    /// Requests for what the pending tick still lacks: `(channel, first, count)`, from the
    /// first message not yet delivered up to the clock's count (the publisher re-sends them all;
    /// [`Follower::on_repair`] keeps one copy of each).
    pub fn requests(&self) -> Vec<(String, i64, i64)> {
        let Some(c) = &self.pending else { return Vec::new() };
        let needed: BTreeMap<String, usize> = self.needed(c).into_iter().collect();
        self.missing()
            .into_iter()
            .map(|(ch, _, need)| {
                let first = self.delivered.get(&ch).copied().unwrap_or(0);
                let n = needed.get(&ch).copied().unwrap_or(need);
                (ch, first, n as i64)
            })
            .collect()
    }

    /// A request message for each of [`Follower::requests`].
    pub fn request_msgs(&self) -> Vec<Vec<u8>> {
        let (utime, tick) = self.pending.as_ref().map_or((0, -1), |c| (c.utime, c.tick));
        let node = self.host.node().name();
        self.requests().into_iter().map(|(ch, first, n)| nack_msg(utime, tick, node, &ch, first, n)).collect()
    }

    /// Folds re-sent messages into the inbox (see [`super::repair`]): those already held are
    /// not kept twice, those delivered are ignored. Returns how many were new.
    pub fn on_repair(&mut self, data: &[u8]) -> usize {
        let Some((ch, first, msgs)) = decode_repair(data) else { return 0 };
        if !self.subs.contains(&ch) {
            return 0;
        }
        let base = self.delivered.get(&ch).copied().unwrap_or(0);
        let Some(truth) = from_base(first, &msgs, base) else { return 0 };
        fold(self.inbox.entry(ch).or_default(), truth)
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
        if latest.is_none() && clock.tick > 0 {
            // Joining mid-session (a log cut out of one, a late start): the messages the clock
            // counts beyond those already buffered were delivered before we came; the buffered
            // ones are this tick's.
            for (ch, &n) in clock.channels.iter().zip(&clock.counts) {
                if self.subs.contains(ch) {
                    let buffered = self.inbox.get(ch).map_or(0, VecDeque::len) as i64;
                    self.delivered.insert(ch.clone(), (n - buffered).max(0));
                }
            }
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
        let mut delivered = Vec::new();
        for (ch, n) in take {
            let Some(q) = self.inbox.get_mut(&ch) else { continue };
            let n = n.min(q.len());
            batch.extend(q.drain(..n).map(|d| (ch.clone(), d)));
            *self.delivered.entry(ch.clone()).or_default() += n as i64;
            if n > 0 {
                delivered.push((ch, n));
            }
        }
        self.last_tick = Some(clock.tick);
        let mut outputs = self.host.advance_to(clock.utime);
        for (ch, data) in batch {
            outputs.extend(self.host.deliver(clock.utime, &ch, &data));
        }
        // Timers are due "at" t too; advance again in case delivery came first (no-op otherwise).
        outputs.extend(self.host.advance_to(clock.utime));
        FollowerStep { tick: clock.tick, utime: clock.utime, outputs, delivered }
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
    /// The hash of the last message counted on each channel (what the next clock carries).
    lasts: BTreeMap<String, i64>,
    /// `published` when the current tick began: the number of each channel's first message of
    /// the tick.
    tick_base: BTreeMap<String, i64>,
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
            tick_base: BTreeMap::new(),
            lasts: BTreeMap::new(),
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
        if channel == SIM_REPAIR_CHANNEL {
            self.on_repair(data);
            return;
        }
        if is_protocol_channel(channel) {
            return;
        }
        self.received += 1;
        if !self.own.contains(channel) {
            *self.published.entry(channel.to_owned()).or_default() += 1;
            // One publisher per channel, in order: the latest arrival is the last published.
            self.lasts.insert(channel.to_owned(), message_hash(data));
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

    /// Folds re-sent messages of a follower's channel into the current tick: counts those that
    /// had not arrived and buffers them in their place (see [`super::repair`]). Returns how many
    /// were new.
    pub fn on_repair(&mut self, data: &[u8]) -> usize {
        let Some((ch, first, msgs)) = decode_repair(data) else { return 0 };
        if self.own.contains(&ch) || self.tick < 0 {
            return 0;
        }
        let base = self.tick_base.get(&ch).copied().unwrap_or(0);
        let Some(truth) = from_base(first, &msgs, base) else { return 0 };
        let count = self.published.entry(ch.clone()).or_default();
        let total = base + truth.len() as i64;
        let new = (total - *count).max(0);
        *count += new;
        if new > 0 {
            if let Some(last) = truth.last() {
                self.lasts.insert(ch.clone(), message_hash(last));
            }
        }
        self.received += new as u64;
        if self.subs.contains(&ch) {
            let (mine, others): (Vec<_>, Vec<_>) =
                std::mem::take(&mut self.buffer).into_iter().partition(|(c, _)| *c == ch);
            let mut held: VecDeque<Vec<u8>> = mine.into_iter().map(|(_, d)| d).collect();
            fold(&mut held, truth);
            self.buffer = others;
            self.buffer.extend(held.into_iter().map(|d| (ch.clone(), d)));
        }
        new as usize
    }

    /// The request that every follower re-send what it published for the current tick (when
    /// all acknowledged but not every message arrived).
    pub fn request_all_msg(&self) -> Vec<u8> {
        nack_msg(self.utime(), self.tick, self.host.node().name(), "", 0, 0)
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
            self.lasts.clear();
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
            self.lasts.insert(o.channel.clone(), message_hash(&o.data));
        }
        // All of it goes to the session URL and comes back to us by loop-back.
        self.expected += out.len() as u64;
        self.tick_base = self.published.clone();
        let (channels, counts): (Vec<String>, Vec<i64>) =
            self.published.iter().map(|(c, n)| (c.clone(), *n)).unzip();
        let lasts = channels.iter().map(|c| self.lasts.get(c).copied().unwrap_or(0)).collect();
        out.push(clock_msg(SimClock {
            utime: t,
            tick: self.tick,
            num_channels: channels.len() as i32,
            channels,
            counts,
            lasts,
        }));
        out
    }
}

pub(crate) fn clock_msg(clock: SimClock) -> Outgoing {
    let data = clock.encode().expect("sim clock encodes");
    Outgoing { utime: clock.utime, channel: SIM_CLOCK_CHANNEL.to_owned(), data }
}

pub(crate) fn ack_msg(utime: i64, tick: i64, node: &str, n: usize) -> Vec<u8> {
    SimAck { utime, tick, node: node.to_owned(), num_published: n as i32 }.encode().expect("sim ack encodes")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::{Context, Raw, TimerId};
    use crate::NodeError;

    /// Follower: answers each "STATE" with a "CMD" carrying the state's value + the clock.
    struct Responder;
    impl Node for Responder {
        type Input = Raw;
        fn name(&self) -> &str {
            "responder"
        }
        fn subscriptions(&self) -> Vec<String> {
            vec!["STATE".into()]
        }
        fn on_message(&mut self, ctx: &mut Context<'_>, m: Raw) -> Result<(), NodeError> {
            let mut v = m.data;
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
        type Input = Raw;
        fn name(&self) -> &str {
            "world"
        }
        fn subscriptions(&self) -> Vec<String> {
            vec!["CMD".into()]
        }
        fn timers(&self) -> Vec<(TimerId, i64)> {
            vec![(0, 10_000)]
        }
        fn on_message(&mut self, _ctx: &mut Context<'_>, m: Raw) -> Result<(), NodeError> {
            self.cmds.push(m.data);
            Ok(())
        }
        fn on_timer(&mut self, ctx: &mut Context<'_>, _id: TimerId) -> Result<(), NodeError> {
            self.n += 1;
            ctx.publish_raw("STATE", vec![self.n]);
            Ok(())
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
                lasts: vec![message_hash(&[n as u8])],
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

    #[test]
    fn a_lost_message_is_asked_for_and_folded_in_once() {
        use crate::runtime::lockstep::repair::repair_msg;
        let clock = |tick: i64, n: i64| {
            SimClock {
                utime: tick * 10_000,
                tick,
                num_channels: 1,
                channels: vec!["STATE".into()],
                counts: vec![n],
                lasts: vec![message_hash(&[n as u8 - 1])],
            }
            .encode()
            .unwrap()
        };
        let mut f = Follower::new(NodeHost::new(Responder, 2));
        // STATE #1 of #0..#2 was lost; #3 (a later tick's) came early.
        f.buffer("STATE".into(), vec![0]);
        f.buffer("STATE".into(), vec![2]);
        assert!(f.on_clock(&clock(0, 3)).is_empty(), "two of three: the tick waits");
        f.buffer("STATE".into(), vec![3]);
        assert!(f.try_step().is_none(), "the early #3 is not #1");
        assert_eq!(f.requests(), vec![("STATE".to_string(), 0, 3)]);
        let repair = repair_msg(0, "world", "STATE", 0, &[vec![0], vec![1], vec![2]]);
        assert_eq!(f.on_repair(&repair), 1);
        assert_eq!(f.on_repair(&repair), 0, "a second copy of the repair adds nothing");
        let s = f.try_step().expect("complete now");
        assert_eq!(s.outputs.iter().map(|o| o.data[0]).collect::<Vec<_>>(), vec![0, 1, 2]);
        assert_eq!(f.inbox["STATE"], [vec![3u8]], "#3 waits for its tick");
        // A repair of what was delivered is ignored.
        assert_eq!(f.on_repair(&repair), 0);
    }

    #[test]
    fn the_master_counts_and_buffers_a_repaired_message_in_its_place() {
        use crate::runtime::lockstep::repair::repair_msg;
        let mut m =
            Master::new(NodeHost::new(World { cmds: vec![], n: 0 }, 1), ["responder".to_string()], 0, 10_000)
                .with_counting();
        m.on_ack(&ack_msg(0, WARMUP_TICK, "responder", 0));
        let out = m.begin_tick();
        for o in &out {
            m.on_message(&o.channel, &o.data);
        }
        // The responder published CMD a, b, c; b was lost on the way to the master.
        m.on_ack(&ack_msg(0, 0, "responder", 3));
        m.on_message("CMD", b"a");
        m.on_message("CMD", b"c");
        assert!(m.all_acked() && !m.tick_complete());
        let ask = lcmtypes::cdsp::SimNack::decode(&m.request_all_msg()).unwrap();
        assert_eq!(ask.channel, "");
        let r = repair_msg(0, "responder", "CMD", 0, &[b"a".to_vec(), b"b".to_vec(), b"c".to_vec()]);
        assert_eq!(m.on_repair(&r), 1);
        m.on_message(SIM_REPAIR_CHANNEL, &r);
        assert!(m.tick_complete());
        assert_eq!(m.counts(), (4, 4));
        m.begin_tick();
        assert_eq!(m.host().node().cmds, vec![b"a".to_vec(), b"b".to_vec(), b"c".to_vec()]);
    }
}
