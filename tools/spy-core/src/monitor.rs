//! Everything the spy knows, fed one datagram at a time: per sender (address and port) the
//! datagrams, refusals, lost and reordered messages; per channel the statistics, the type, the
//! last message decoded; per node its last heartbeat. The TUI reads [`Monitor::rows`],
//! [`Monitor::senders`] and [`Monitor::nodes`]; `--json` prints [`Monitor::report`].
//!
//! ```
//! use lcmtypes::{cdsp, LcmMessage};
//! use spy_core::datagram::craft;
//! use spy_core::{monitor::Monitor, Stamp};
//! let mut m = Monitor::with_defaults();
//! let from = "10.0.0.1:4000".parse().unwrap();
//! let clock = cdsp::SimClock::new(100, 7).encode().unwrap();
//! m.ingest(Stamp(0), from, &craft::short(0, "SIM_CLOCK", &clock));
//! let r = m.report(Stamp(1));
//! assert_eq!(r["channels"]["SIM_CLOCK"]["type"], "cdsp.sim_clock_t");
//! assert_eq!(r["channels"]["SIM_CLOCK"]["last"]["tick"], 7);
//! ```

use crate::datagram::{parse, Datagram};
use crate::decode::{CompiledTypes, Decoded, Decoder, TypeLabel};
use crate::error::DatagramError;
use crate::expected::{check, Expected, ExpectedRates, RateWarning};
use crate::fields::FieldPath;
use crate::health::{NodeHealth, NodeView};
use crate::reassembly::{Message, Reassembler};
use crate::sequence::SequenceTracker;
use crate::stats::{ChannelStats, WindowStats};
use crate::Stamp;
use lcmtypes::LcmMessage;
use serde_json::{json, Map, Value};
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::net::SocketAddr;
use std::sync::Arc;

/// Settings of a [`Monitor`].
#[derive(Debug, Clone)]
pub struct Options {
    /// The window of rates, percentiles, jitter and bandwidth [µs].
    pub window_us: i64,
    /// How far back a plotted field reaches [µs].
    pub history_us: i64,
    /// Messages kept per channel for a plot chosen later (the newest ones).
    pub history_messages: usize,
    /// Payload bytes kept per channel for a plot chosen later.
    pub history_bytes: usize,
    /// Fragment bytes held for unfinished messages over all senders.
    pub fragment_bytes: usize,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            window_us: 5_000_000,
            history_us: 10_000_000,
            history_messages: 4096,
            history_bytes: 16 << 20,
            fragment_bytes: 1 << 28,
        }
    }
}

/// One publishing socket.
#[derive(Debug, Clone, Default)]
pub struct SenderStats {
    /// Messages received, lost, reordered (whole messages).
    pub sequence: SequenceTracker,
    pub datagrams: u64,
    /// Datagrams refused (not LCM, truncated, inconsistent fragments).
    pub bad: u64,
    /// Fragmented messages given up unfinished (also counted in `lost`).
    pub abandoned: u64,
    pub last_error: Option<DatagramError>,
    pub last_at: Stamp,
    pub channels: BTreeSet<String>,
}

/// One channel.
#[derive(Debug, Clone)]
pub struct ChannelState {
    pub stats: ChannelStats,
    /// The type of its last message.
    pub label: TypeLabel,
    /// Its last message decoded, or `None` if that one could not be.
    pub last: Option<Value>,
    /// Why its last message could not be decoded.
    pub last_error: Option<String>,
    pub senders: BTreeSet<SocketAddr>,
    history: VecDeque<(Stamp, Arc<[u8]>)>,
    history_bytes: usize,
}

/// One row of the channel table.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelRow {
    pub name: String,
    pub label: TypeLabel,
    pub count: u64,
    pub bytes: u64,
    pub undecodable: u64,
    pub window: WindowStats,
    pub expected: Option<Expected>,
    pub warning: Option<RateWarning>,
    pub senders: usize,
}

/// The numeric field being plotted and its recent values.
#[derive(Debug, Clone)]
pub struct Watch {
    pub channel: String,
    pub path: FieldPath,
    pub points: VecDeque<(Stamp, f64)>,
}

/// Totals over all senders.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Totals {
    pub datagrams: u64,
    pub bad: u64,
    pub messages: u64,
}

/// The spy's whole state.
pub struct Monitor {
    decoder: Box<dyn Decoder>,
    expected: ExpectedRates,
    opts: Options,
    reassembler: Reassembler<SocketAddr>,
    senders: BTreeMap<SocketAddr, SenderStats>,
    channels: BTreeMap<String, ChannelState>,
    nodes: NodeHealth,
    totals: Totals,
    watch: Option<Watch>,
}

impl Monitor {
    pub fn new(decoder: Box<dyn Decoder>, expected: ExpectedRates, opts: Options) -> Self {
        Self {
            decoder,
            expected,
            reassembler: Reassembler::new(opts.fragment_bytes),
            opts,
            senders: BTreeMap::new(),
            channels: BTreeMap::new(),
            nodes: NodeHealth::default(),
            totals: Totals::default(),
            watch: None,
        }
    }

    /// The compiled types, the lab's expected rates, default options.
    pub fn with_defaults() -> Self {
        Self::new(Box::new(CompiledTypes), ExpectedRates::lab(), Options::default())
    }

    pub fn options(&self) -> &Options {
        &self.opts
    }

    pub fn expected(&self) -> &ExpectedRates {
        &self.expected
    }

    pub fn totals(&self) -> Totals {
        self.totals
    }

    /// One datagram from `from`, received at `at`. Bad datagrams are counted, never fatal.
    pub fn ingest(&mut self, at: Stamp, from: SocketAddr, datagram: &[u8]) {
        self.totals.datagrams += 1;
        let sender = self.senders.entry(from).or_default();
        sender.datagrams += 1;
        sender.last_at = at;
        let message = match parse(datagram) {
            Ok(Datagram::Short { seq, channel, payload }) => {
                Ok(Some(Message { seq, channel: channel.into_owned(), payload: payload.to_vec() }))
            }
            Ok(Datagram::Fragment(f)) => self.reassembler.push(&from, f).map(|step| {
                self.senders.get_mut(&from).expect("inserted above").abandoned += step.abandoned as u64;
                step.complete
            }),
            Err(e) => Err(e),
        };
        match message {
            Ok(Some(m)) => self.message(at, from, m),
            Ok(None) => {}
            Err(e) => {
                self.totals.bad += 1;
                let s = self.senders.get_mut(&from).expect("inserted above");
                s.bad += 1;
                s.last_error = Some(e);
            }
        }
    }

    fn message(&mut self, at: Stamp, from: SocketAddr, m: Message) {
        self.totals.messages += 1;
        let sender = self.senders.get_mut(&from).expect("a message has a sender");
        sender.sequence.observe(m.seq);
        if !sender.channels.contains(&m.channel) {
            sender.channels.insert(m.channel.clone());
        }
        let decoded = self.decoder.decode(&m.payload);
        if m.payload.starts_with(&lcmtypes::cdsp::Heartbeat::FINGERPRINT.to_be_bytes()) {
            if let Ok(hb) = lcmtypes::cdsp::Heartbeat::decode(&m.payload) {
                self.nodes.observe(&m.channel, &hb, at);
            }
        }
        let opts = &self.opts;
        let ch = self.channels.entry(m.channel.clone()).or_insert_with(|| ChannelState {
            stats: ChannelStats::new(opts.window_us),
            label: TypeLabel::NoFingerprint,
            last: None,
            last_error: None,
            senders: BTreeSet::new(),
            history: VecDeque::new(),
            history_bytes: 0,
        });
        ch.stats.record(at, m.payload.len(), decoded.is_message());
        ch.senders.insert(from);
        ch.label = decoded.label();
        let payload: Arc<[u8]> = m.payload.into();
        ch.history_bytes += payload.len();
        ch.history.push_back((at, payload));
        while ch.history.len() > opts.history_messages
            || ch.history_bytes > opts.history_bytes
            || ch.history.front().is_some_and(|(t, _)| t.0 < at.0 - opts.history_us)
        {
            let (_, p) = ch.history.pop_front().expect("not empty");
            ch.history_bytes -= p.len();
        }
        match decoded {
            Decoded::Message { value, .. } => {
                if let Some(w) = self.watch.as_mut().filter(|w| w.channel == m.channel) {
                    if let Some(x) = w.path.number(&value) {
                        w.points.push_back((at, x));
                    }
                    while w.points.front().is_some_and(|(t, _)| t.0 < at.0 - opts.history_us) {
                        w.points.pop_front();
                    }
                }
                ch.last = Some(value);
                ch.last_error = None;
            }
            Decoded::UnknownType { fingerprint } => {
                ch.last = None;
                ch.last_error = Some(format!(
                    "fingerprint 0x{fingerprint:016x} is none of the known types (see `cdsp lcm types`)"
                ));
            }
            Decoded::Invalid { error, .. } => {
                ch.last = None;
                ch.last_error = Some(error);
            }
        }
    }

    /// Plots `path` of `channel` from now on, starting with the messages still in its history.
    pub fn watch(&mut self, channel: &str, path: FieldPath) {
        let mut points = VecDeque::new();
        if let Some(ch) = self.channels.get(channel) {
            for (t, p) in &ch.history {
                if let Decoded::Message { value, .. } = self.decoder.decode(p) {
                    if let Some(x) = path.number(&value) {
                        points.push_back((*t, x));
                    }
                }
            }
        }
        self.watch = Some(Watch { channel: channel.to_string(), path, points });
    }

    pub fn unwatch(&mut self) {
        self.watch = None;
    }

    pub fn watched(&self) -> Option<&Watch> {
        self.watch.as_ref()
    }

    pub fn channel(&self, name: &str) -> Option<&ChannelState> {
        self.channels.get(name)
    }

    /// The channel table at `now`, sorted by channel name.
    pub fn rows(&mut self, now: Stamp) -> Vec<ChannelRow> {
        let window_s = self.opts.window_us as f64 / 1e6;
        let expected = &self.expected;
        self.channels
            .iter_mut()
            .map(|(name, ch)| {
                let window = ch.stats.window(now);
                let e = expected.get(name);
                let warning = match (e, ch.stats.first, ch.stats.last) {
                    (Some(e), Some(first), Some(last)) => check(&e, &window, first, last, now, window_s),
                    _ => None,
                };
                ChannelRow {
                    name: name.clone(),
                    label: ch.label.clone(),
                    count: ch.stats.count,
                    bytes: ch.stats.bytes,
                    undecodable: ch.stats.undecodable,
                    window,
                    expected: e,
                    warning,
                    senders: ch.senders.len(),
                }
            })
            .collect()
    }

    /// Every sender, by address.
    pub fn senders(&self) -> &BTreeMap<SocketAddr, SenderStats> {
        &self.senders
    }

    /// The node panel at `now`.
    pub fn nodes(&self, now: Stamp) -> Vec<NodeView> {
        self.nodes.view(now, &self.expected)
    }

    /// The `--json` report at `now`:
    /// `{"channels": {NAME: {"type", "count", "hz", "bytes", "undecodable", "last"}},
    ///   "nodes": {NAME: {"state", "status", "age_s", "stale"}},
    ///   "senders": {"ADDR:PORT": {"received", "lost", "reordered"}}}`.
    pub fn report(&self, now: Stamp) -> Value {
        let channels: Map<String, Value> = self
            .channels
            .iter()
            .map(|(name, ch)| {
                let v = json!({
                    "type": ch.label.json(),
                    "count": ch.stats.count,
                    "hz": ch.stats.mean_hz(),
                    "bytes": ch.stats.bytes,
                    "undecodable": ch.stats.undecodable,
                    "last": ch.last.clone().unwrap_or(Value::Null),
                });
                (name.clone(), v)
            })
            .collect();
        let nodes: Map<String, Value> = self
            .nodes(now)
            .into_iter()
            .map(|n| {
                let v = json!({"state": n.state, "status": n.status, "age_s": n.age_s, "stale": n.stale});
                (n.node, v)
            })
            .collect();
        let senders: Map<String, Value> = self
            .senders
            .iter()
            .map(|(addr, s)| {
                let v = json!({
                    "received": s.sequence.received,
                    "lost": s.sequence.lost,
                    "reordered": s.sequence.reordered,
                });
                (addr.to_string(), v)
            })
            .collect();
        json!({"channels": channels, "nodes": nodes, "senders": senders})
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::datagram::craft;
    use lcmtypes::cdsp;

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    #[test]
    fn report_has_exactly_the_documented_keys() {
        let mut m = Monitor::with_defaults();
        let hb =
            cdsp::Heartbeat { node: "trainer".into(), state: 1, status: "idle".into(), ..Default::default() };
        m.ingest(Stamp(0), addr(1), &craft::short(0, "HEARTBEAT_TRAINER", &hb.encode().unwrap()));
        let r = m.report(Stamp(500_000));
        let keys = |v: &Value| v.as_object().unwrap().keys().cloned().collect::<Vec<_>>();
        assert_eq!(keys(&r), ["channels", "nodes", "senders"]);
        assert_eq!(
            keys(&r["channels"]["HEARTBEAT_TRAINER"]),
            ["bytes", "count", "hz", "last", "type", "undecodable"]
        );
        assert_eq!(keys(&r["nodes"]["trainer"]), ["age_s", "stale", "state", "status"]);
        assert_eq!(keys(&r["senders"]["127.0.0.1:1"]), ["lost", "received", "reordered"]);
        assert_eq!(
            r["nodes"]["trainer"],
            json!({"state": "RUNNING", "status": "idle", "age_s": 0.5, "stale": false})
        );
        assert_eq!(r["channels"]["HEARTBEAT_TRAINER"]["hz"], Value::Null);
        assert_eq!(r["channels"]["HEARTBEAT_TRAINER"]["last"]["node"], "trainer");
    }

    #[test]
    fn counts_rates_types_and_last_values_per_channel() {
        let mut m = Monitor::with_defaults();
        for i in 0..101i64 {
            let js = cdsp::JointState { utime: i, ..Default::default() }.encode().unwrap();
            m.ingest(Stamp(i * 10_000), addr(1), &craft::short(i as u32, "JOINT_STATE", &js));
        }
        let mut unknown = 0xfeed_0000_0000_0001u64.to_be_bytes().to_vec();
        unknown.extend([1, 2, 3]);
        m.ingest(Stamp(5), addr(2), &craft::short(0, "OTHER", &unknown));
        m.ingest(Stamp(6), addr(2), &craft::short(1, "OTHER", &unknown));
        let r = m.report(Stamp(1_000_000));
        let js = &r["channels"]["JOINT_STATE"];
        assert_eq!((js["count"].as_u64(), js["hz"].as_f64()), (Some(101), Some(100.0)));
        assert_eq!(
            (js["type"].as_str(), js["last"]["utime"].as_i64()),
            (Some("cdsp.joint_state_t"), Some(100))
        );
        assert_eq!(js["undecodable"], 0);
        let o = &r["channels"]["OTHER"];
        assert_eq!((o["type"].as_str(), o["undecodable"].as_u64()), (Some("0xfeed000000000001"), Some(2)));
        assert_eq!((o["last"].clone(), o["bytes"].as_u64()), (Value::Null, Some(22)));
        let rows = m.rows(Stamp(1_000_000));
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].label.to_string(), "cdsp.joint_state_t");
        assert_eq!(rows[0].warning, None);
        assert_eq!(rows[1].label.to_string(), "?? 0xfeed000000000001");
        assert!(m.channel("OTHER").unwrap().last_error.as_ref().unwrap().contains("0xfeed000000000001"));
        // The driver's state stream stops: a warning three periods later.
        let rows = m.rows(Stamp(1_030_000));
        assert!(matches!(rows[0].warning, Some(RateWarning::Stopped { .. })), "{:?}", rows[0].warning);
    }

    #[test]
    fn loss_counts_per_sender_with_fragments_and_bad_datagrams() {
        let mut m = Monitor::with_defaults();
        let big = vec![0u8; 200_000];
        let mut t = 0;
        let mut send = |m: &mut Monitor, from: u16, d: &[u8]| {
            t += 1;
            m.ingest(Stamp(t), addr(from), d);
        };
        for seq in 0..50u32 {
            if [7, 8, 30].contains(&seq) {
                continue;
            }
            send(&mut m, 2, &craft::short(seq, "B", b"y"));
            if seq == 20 {
                // A fragmented message missing its second fragment: lost too.
                let f = craft::message(seq, "BIG", &big);
                assert_eq!(f.len(), 4);
                for (i, d) in f.iter().enumerate() {
                    if i != 1 {
                        send(&mut m, 1, d);
                    }
                }
                continue;
            }
            if seq == 40 {
                for d in craft::message(seq, "BIG", &big) {
                    send(&mut m, 1, &d);
                }
                continue;
            }
            send(&mut m, 1, &craft::short(seq, "A", b"x"));
        }
        send(&mut m, 2, b"LC02");
        send(&mut m, 2, b"junk and more junk");
        let r = m.report(Stamp(t));
        assert_eq!(r["senders"]["127.0.0.1:1"], json!({"received": 46, "lost": 4, "reordered": 0}));
        assert_eq!(r["senders"]["127.0.0.1:2"], json!({"received": 47, "lost": 3, "reordered": 0}));
        let s1 = &m.senders()[&addr(1)];
        assert_eq!((s1.abandoned, s1.bad), (1, 0));
        let s2 = &m.senders()[&addr(2)];
        assert_eq!(s2.bad, 2);
        assert_eq!(s2.last_error, Some(DatagramError::BadMagic(0x6a75_6e6b)));
        assert_eq!(r["channels"]["BIG"]["count"], 1);
        assert_eq!(r["channels"]["BIG"]["bytes"], 200_000);
        assert_eq!(m.totals().bad, 2);
    }

    #[test]
    fn a_watched_field_is_backfilled_from_history_then_follows() {
        let mut m = Monitor::with_defaults();
        let es = |i: i64| {
            let e = cdsp::EndpointState {
                utime: i,
                position: [i as f64, 0.0, 0.0],
                orientation: [1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            };
            craft::short(i as u32, "ENDPOINT_STATE", &e.encode().unwrap())
        };
        for i in 0..5 {
            m.ingest(Stamp(i * 1000), addr(1), &es(i));
        }
        m.watch("ENDPOINT_STATE", "position[0]".parse().unwrap());
        for i in 5..8 {
            m.ingest(Stamp(i * 1000), addr(1), &es(i));
        }
        let w = m.watched().unwrap();
        let xs: Vec<f64> = w.points.iter().map(|p| p.1).collect();
        assert_eq!(xs, [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]);
        m.unwatch();
        assert!(m.watched().is_none());
    }

    #[test]
    fn history_is_bounded_by_count_bytes_and_age() {
        let opts =
            Options { history_messages: 3, history_bytes: 1000, history_us: 100, ..Options::default() };
        let mut m = Monitor::new(Box::new(CompiledTypes), ExpectedRates::new(), opts);
        for i in 0..10 {
            m.ingest(Stamp(i), addr(1), &craft::short(i as u32, "C", &[0u8; 100]));
        }
        assert_eq!(m.channel("C").unwrap().history.len(), 3);
        m.ingest(Stamp(20), addr(1), &craft::short(10, "C", &[0u8; 950]));
        assert_eq!(m.channel("C").unwrap().history.len(), 1);
        m.ingest(Stamp(500), addr(1), &craft::short(11, "C", &[0u8; 10]));
        assert_eq!(m.channel("C").unwrap().history.len(), 1);
    }
}
