//! Lockstep over lossy links: what each node keeps to re-send, how re-sent messages are folded
//! into a channel without delivering one twice, and the session stream of a log.
//!
//! Every message of a session has a number: its place on its channel since tick 0 (each
//! channel has one publisher, so the number is the same for everyone). A publisher keeps its
//! recent messages by number ([`History`]); a node that lacks some asks on [`SIM_NACK_CHANNEL`]
//! and the publisher re-sends them, as published, on [`SIM_REPAIR_CHANNEL`]. The receiver does
//! not know the numbers of what it holds (LCM datagrams carry none), but a repair names the
//! numbers of the messages it carries, and messages from one publisher arrive in order: so
//! [`fold`] puts the repair's messages in their places and drops the copies already held.
//!
//! The master re-publishes a clock whose acknowledgements are late (a lost clock or ack), so a
//! log of the session URL may hold a tick's clock more than once, repairs, and requests. The
//! session's stream is the log with repeated clocks dropped, requests dropped and repairs folded
//! into their channels ([`session_stream`]); two runs of one seed, lossy or not, give the same
//! stream. [`session_stream`] also counts what was re-sent, per channel.
//!
//! ```
//! use nodes::runtime::lockstep::repair::{fold, History};
//! use std::collections::VecDeque;
//! let mut h = History::new(8);
//! for m in [b"a", b"b", b"c"] {
//!     h.record(0, "C", m.to_vec());
//! }
//! assert_eq!(h.range("C", 1, 2), Some(vec![b"b".to_vec(), b"c".to_vec()]));
//! // A receiver that lost "b" holds a, c; the repair of 1..3 puts b in its place.
//! let mut held: VecDeque<Vec<u8>> = [b"c".to_vec()].into();
//! fold(&mut held, &[b"b".to_vec(), b"c".to_vec()]);
//! assert_eq!(held, [b"b".to_vec(), b"c".to_vec()]);
//! ```

use super::protocol::{END_TICK, SIM_CLOCK_CHANNEL};
use crate::lcm::eventlog::LogEvent;
use lcmtypes::cdsp::{SimClock, SimNack, SimRepair};
use lcmtypes::LcmMessage;
use std::collections::{BTreeMap, BTreeSet, VecDeque};

/// Channel of the requests for lost messages.
pub const SIM_NACK_CHANNEL: &str = "SIM_NACK";
/// Channel of the re-sent messages.
pub const SIM_REPAIR_CHANNEL: &str = "SIM_REPAIR";

/// One channel's kept messages: the number of the oldest, and (tick, bytes) from it on.
type Kept = (i64, VecDeque<(i64, Vec<u8>)>);

/// A publisher's recent messages, by channel and number.
#[derive(Debug, Clone)]
pub struct History {
    keep: usize,
    channels: BTreeMap<String, Kept>,
}

impl History {
    /// Keeps the last `keep` messages of each channel.
    pub fn new(keep: usize) -> Self {
        Self { keep: keep.max(1), channels: BTreeMap::new() }
    }

    /// Records a message published on `channel` while handling `tick`; returns its number.
    pub fn record(&mut self, tick: i64, channel: &str, data: Vec<u8>) -> i64 {
        let (oldest, q) = self.channels.entry(channel.to_owned()).or_default();
        let number = *oldest + q.len() as i64;
        q.push_back((tick, data));
        if q.len() > self.keep {
            q.pop_front();
            *oldest += 1;
        }
        number
    }

    /// Messages `first .. first + count` of `channel`, if all are still kept.
    pub fn range(&self, channel: &str, first: i64, count: i64) -> Option<Vec<Vec<u8>>> {
        let (oldest, q) = self.channels.get(channel)?;
        let from = usize::try_from(first - oldest).ok()?;
        let to = from.checked_add(usize::try_from(count).ok()?)?;
        (to <= q.len()).then(|| q.range(from..to).map(|(_, d)| d.clone()).collect())
    }

    /// What was published while handling `tick`: per channel, the number of the first message
    /// and the messages.
    pub fn of_tick(&self, tick: i64) -> Vec<(String, i64, Vec<Vec<u8>>)> {
        let mut v = Vec::new();
        for (ch, (oldest, q)) in &self.channels {
            let Some(i) = q.iter().position(|(t, _)| *t == tick) else { continue };
            let msgs: Vec<Vec<u8>> =
                q.iter().skip(i).take_while(|(t, _)| *t == tick).map(|(_, d)| d.clone()).collect();
            v.push((ch.clone(), oldest + i as i64, msgs));
        }
        v
    }
}

/// Folds `truth` (the messages from some number `n` on, as published) into `held` (what a
/// receiver holds from number `n` on: a subsequence of the channel, possibly with later messages
/// at its end): afterwards `held` starts with `truth`, followed by what it held beyond it.
/// Returns how many of `truth` were not held. Folding the same repair twice changes nothing.
pub fn fold(held: &mut VecDeque<Vec<u8>>, truth: &[Vec<u8>]) -> usize {
    let mut rest = std::mem::take(held);
    let mut missing = 0;
    for m in truth {
        // In publisher order, so the first copy is the one.
        match rest.iter().position(|h| h == m) {
            Some(i) => {
                rest.remove(i);
            }
            None => missing += 1,
        }
    }
    held.extend(truth.iter().cloned());
    held.extend(rest);
    missing
}

/// A repair message for messages `first …` of `channel`.
pub fn repair_msg(utime: i64, node: &str, channel: &str, first: i64, msgs: &[Vec<u8>]) -> Vec<u8> {
    let data: Vec<u8> = msgs.concat();
    SimRepair {
        utime,
        node: node.to_owned(),
        channel: channel.to_owned(),
        first,
        num_messages: msgs.len() as i32,
        sizes: msgs.iter().map(|m| m.len() as i32).collect(),
        num_bytes: data.len() as i32,
        data,
    }
    .encode()
    .expect("sim repair encodes")
}

/// The messages a repair carries, or `None` if its sizes do not add up.
pub fn repair_messages(r: &SimRepair) -> Option<Vec<Vec<u8>>> {
    let mut v = Vec::with_capacity(r.sizes.len());
    let mut at = 0usize;
    for &s in &r.sizes {
        let end = at.checked_add(usize::try_from(s).ok()?)?;
        v.push(r.data.get(at..end)?.to_vec());
        at = end;
    }
    (at == r.data.len()).then_some(v)
}

/// A request for messages `first .. first + count` of `channel` (`""`: every follower's
/// outputs of `tick`).
pub fn nack_msg(utime: i64, tick: i64, node: &str, channel: &str, first: i64, count: i64) -> Vec<u8> {
    SimNack { utime, tick, node: node.to_owned(), channel: channel.to_owned(), first, count }
        .encode()
        .expect("sim nack encodes")
}

/// A log of the session URL as the session's stream, and what was re-sent.
#[derive(Debug, Clone, Default)]
pub struct SessionStream {
    /// The events: each clock once, no requests, repairs folded into their channels (a repaired
    /// message takes the place, and time, of the first event of its channel after it).
    pub events: Vec<LogEvent>,
    /// Messages re-sent per channel (repairs' messages; repeated clocks under `SIM_CLOCK`).
    pub resent: BTreeMap<String, u64>,
    /// Requests for lost messages.
    pub requests: u64,
}

/// The session stream of a log of the session URL (see the module docs).
pub fn session_stream(events: Vec<LogEvent>) -> SessionStream {
    let mut out = SessionStream::default();
    let mut ticks = BTreeSet::new();
    // Per channel: the events kept so far, in order.
    let mut per: BTreeMap<String, VecDeque<Vec<u8>>> = BTreeMap::new();
    let mut kept: Vec<LogEvent> = Vec::new();
    for e in events {
        match e.channel.as_str() {
            SIM_NACK_CHANNEL => out.requests += 1,
            SIM_REPAIR_CHANNEL => {
                let Some((r, msgs)) =
                    SimRepair::decode(&e.data).ok().and_then(|r| repair_messages(&r).map(|m| (r, m)))
                else {
                    kept.push(e);
                    continue;
                };
                *out.resent.entry(r.channel.clone()).or_default() += msgs.len() as u64;
                let held = per.entry(r.channel.clone()).or_default();
                let Ok(skip) = usize::try_from(r.first) else { continue };
                if skip > held.len() {
                    // Earlier messages of the channel are missing from the log too: keep the
                    // repair's messages at the end rather than lose them.
                    held.extend(msgs);
                    continue;
                }
                let mut tail = held.split_off(skip);
                fold(&mut tail, &msgs);
                held.extend(tail);
            }
            SIM_CLOCK_CHANNEL => {
                let tick = SimClock::decode(&e.data).map(|c| c.tick).ok();
                match tick {
                    Some(t) if t != END_TICK && !ticks.insert(t) => {
                        *out.resent.entry(e.channel.clone()).or_default() += 1;
                    }
                    _ => kept.push(e),
                }
            }
            _ => {
                per.entry(e.channel.clone()).or_default().push_back(e.data.clone());
                kept.push(e);
            }
        }
    }
    // Rebuild: each channel's events take its folded messages in order; folded-in extras go
    // after the channel's last event.
    let mut next: BTreeMap<String, VecDeque<Vec<u8>>> = per;
    for mut e in kept {
        if let Some(q) = next.get_mut(&e.channel) {
            if let Some(d) = q.pop_front() {
                e.data = d;
            }
        }
        out.events.push(e);
    }
    for (ch, rest) in next {
        let t = out.events.iter().rev().find(|e| e.channel == ch).map_or(0, |e| e.timestamp);
        for d in rest {
            out.events.push(LogEvent { eventnum: 0, timestamp: t, channel: ch.clone(), data: d });
        }
    }
    for (i, e) in out.events.iter_mut().enumerate() {
        e.eventnum = i as i64;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(channel: &str, data: Vec<u8>) -> LogEvent {
        LogEvent { eventnum: 0, timestamp: 0, channel: channel.into(), data }
    }

    #[test]
    fn history_keeps_the_last_messages_by_number_and_by_tick() {
        let mut h = History::new(3);
        for (t, d) in [(0, 1u8), (0, 2), (1, 3), (2, 4)] {
            h.record(t, "C", vec![d]);
        }
        assert_eq!(h.record(2, "D", vec![9]), 0);
        assert_eq!(h.range("C", 0, 1), None, "evicted");
        assert_eq!(h.range("C", 1, 3), Some(vec![vec![2], vec![3], vec![4]]));
        assert_eq!(h.range("C", 3, 2), None, "not published yet");
        assert_eq!(h.of_tick(2), vec![("C".into(), 3, vec![vec![4]]), ("D".into(), 0, vec![vec![9]])]);
    }

    #[test]
    fn folding_puts_lost_messages_in_place_keeps_later_ones_and_is_idempotent() {
        let m = |b: u8| vec![b];
        let mut held: VecDeque<Vec<u8>> = [m(5), m(7), m(8)].into();
        assert_eq!(fold(&mut held, &[m(5), m(6), m(7)]), 1);
        assert_eq!(held, [m(5), m(6), m(7), m(8)]);
        assert_eq!(fold(&mut held, &[m(5), m(6), m(7)]), 0);
        assert_eq!(held, [m(5), m(6), m(7), m(8)]);
        // Two equal messages, the first lost: the one held is either, the result the same.
        let mut held: VecDeque<Vec<u8>> = [m(1)].into();
        fold(&mut held, &[m(1), m(1)]);
        assert_eq!(held, [m(1), m(1)]);
        let r = SimRepair::decode(&repair_msg(0, "n", "C", 4, &[m(1), vec![2, 3]])).unwrap();
        assert_eq!((r.first, repair_messages(&r).unwrap()), (4, vec![m(1), vec![2, 3]]));
    }

    #[test]
    fn the_session_stream_drops_repeated_clocks_and_requests_and_folds_repairs() {
        let clock = |t: i64| SimClock::new(t * 10, t).encode().unwrap();
        let lossless = vec![
            ev("SIM_CLOCK", clock(0)),
            ev("A", vec![1]),
            ev("A", vec![2]),
            ev("SIM_CLOCK", clock(1)),
            ev("A", vec![3]),
        ];
        // The logger lost A #1; a repeated clock, a request and its repair came instead.
        let lossy = vec![
            ev("SIM_CLOCK", clock(0)),
            ev("A", vec![1]),
            ev("SIM_CLOCK", clock(0)),
            ev("SIM_NACK", nack_msg(0, 0, "x", "A", 0, 2)),
            ev("SIM_REPAIR", repair_msg(0, "p", "A", 0, &[vec![1], vec![2]])),
            ev("SIM_CLOCK", clock(1)),
            ev("A", vec![3]),
        ];
        let (a, b) = (session_stream(lossless.clone()), session_stream(lossy));
        let key = |s: &SessionStream| {
            s.events.iter().map(|e| (e.channel.clone(), e.data.clone())).collect::<Vec<_>>()
        };
        let per_channel = |s: &SessionStream, ch: &str| {
            s.events.iter().filter(|e| e.channel == ch).map(|e| e.data.clone()).collect::<Vec<_>>()
        };
        assert_eq!(per_channel(&a, "A"), per_channel(&b, "A"));
        assert_eq!(per_channel(&a, "SIM_CLOCK"), per_channel(&b, "SIM_CLOCK"));
        assert_eq!(key(&a), key(&session_stream(lossless)));
        assert_eq!(b.resent, [("A".to_string(), 2), ("SIM_CLOCK".to_string(), 1)].into());
        assert_eq!((a.requests, b.requests), (0, 1));
    }
}
