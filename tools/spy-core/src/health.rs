//! The node panel: every node's last heartbeat (`cdsp.heartbeat_t`, one channel per node,
//! `HEARTBEAT_<NODE>`), its age on the spy's clock and whether it is stale.
//!
//! A node is stale when its last heartbeat is [`STOPPED_PERIODS`] periods old. The period is
//! the node's own, measured from the node-clock times and sequence numbers of its last two
//! heartbeats (so a node started with `--heartbeat-ms 200` is stale after 0.6 s); until two
//! have arrived it is the expected period of the heartbeat channel, else one second.
//!
//! ```
//! use lcmtypes::cdsp::Heartbeat;
//! use spy_core::{expected::ExpectedRates, health::NodeHealth, Stamp};
//! let mut h = NodeHealth::default();
//! let hb = |seq: i64| Heartbeat { utime: seq * 200_000, node: "trainer".into(), state: 1, sequence: seq, ..Default::default() };
//! h.observe("HEARTBEAT_TRAINER", &hb(0), Stamp(0));
//! h.observe("HEARTBEAT_TRAINER", &hb(1), Stamp(200_000));
//! let table = ExpectedRates::lab();
//! assert!(!h.view(Stamp(799_999), &table)[0].stale);
//! let v = &h.view(Stamp(800_000), &table)[0];
//! assert_eq!((v.node.as_str(), v.state.as_str(), v.stale), ("trainer", "RUNNING", true));
//! ```

use crate::expected::{ExpectedRates, STOPPED_PERIODS};
use crate::Stamp;
use lcmtypes::cdsp::Heartbeat;
use std::collections::BTreeMap;

/// The period assumed before a node's own can be measured, when its channel has none expected.
pub const DEFAULT_PERIOD_US: i64 = 1_000_000;

#[derive(Debug, Clone)]
struct Node {
    channel: String,
    state: i32,
    status: String,
    at: Stamp,
    utime: i64,
    sequence: i64,
    period_us: Option<i64>,
    heartbeats: u64,
    counters: [i64; 3],
}

/// The nodes heard so far, by node name.
#[derive(Debug, Clone, Default)]
pub struct NodeHealth {
    nodes: BTreeMap<String, Node>,
}

/// One row of the node panel.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeView {
    pub node: String,
    pub channel: String,
    /// `RUNNING`, `FAILED`, … (or the number, for a state this build does not know).
    pub state: String,
    pub status: String,
    /// Seconds since its last heartbeat arrived.
    pub age_s: f64,
    /// The period staleness is judged by [s].
    pub period_s: f64,
    pub stale: bool,
    pub heartbeats: u64,
    /// The last heartbeat's received / published / errors counters.
    pub counters: [i64; 3],
}

/// The name of a `heartbeat_t.state`.
pub fn state_name(state: i32) -> String {
    match state {
        Heartbeat::STARTING => "STARTING".into(),
        Heartbeat::RUNNING => "RUNNING".into(),
        Heartbeat::DEGRADED => "DEGRADED".into(),
        Heartbeat::STOPPING => "STOPPING".into(),
        Heartbeat::FAILED => "FAILED".into(),
        other => format!("STATE {other}"),
    }
}

impl NodeHealth {
    /// A heartbeat `hb` that arrived on `channel` at `at`.
    pub fn observe(&mut self, channel: &str, hb: &Heartbeat, at: Stamp) {
        let name = if hb.node.is_empty() { channel.to_string() } else { hb.node.clone() };
        let counters = [hb.received, hb.published, hb.errors];
        match self.nodes.get_mut(&name) {
            Some(n) => {
                let (dseq, dt) = (hb.sequence - n.sequence, hb.utime - n.utime);
                if dseq > 0 && dt > 0 {
                    n.period_us = Some(dt / dseq);
                }
                n.channel = channel.to_string();
                (n.state, n.status, n.at, n.utime, n.sequence) =
                    (hb.state, hb.status.clone(), at, hb.utime, hb.sequence);
                n.heartbeats += 1;
                n.counters = counters;
            }
            None => {
                self.nodes.insert(
                    name,
                    Node {
                        channel: channel.to_string(),
                        state: hb.state,
                        status: hb.status.clone(),
                        at,
                        utime: hb.utime,
                        sequence: hb.sequence,
                        period_us: None,
                        heartbeats: 1,
                        counters,
                    },
                );
            }
        }
    }

    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// The panel at `now`, sorted by node name.
    pub fn view(&self, now: Stamp, expected: &ExpectedRates) -> Vec<NodeView> {
        self.nodes
            .iter()
            .map(|(name, n)| {
                let period_us = n
                    .period_us
                    .or_else(|| expected.get(&n.channel).map(|e| e.period.as_micros() as i64))
                    .unwrap_or(DEFAULT_PERIOD_US)
                    .max(1);
                NodeView {
                    node: name.clone(),
                    channel: n.channel.clone(),
                    state: state_name(n.state),
                    status: n.status.clone(),
                    age_s: now.secs_since(n.at),
                    period_s: period_us as f64 / 1e6,
                    stale: now.0 - n.at.0 >= STOPPED_PERIODS as i64 * period_us,
                    heartbeats: n.heartbeats,
                    counters: n.counters,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn hb(node: &str, seq: i64, period_us: i64, state: i32) -> Heartbeat {
        Heartbeat {
            utime: 5_000_000 + seq * period_us,
            node: node.into(),
            state,
            status: format!("beat {seq}"),
            sequence: seq,
            ..Default::default()
        }
    }

    #[test]
    fn stale_after_three_of_the_nodes_own_periods() {
        let mut h = NodeHealth::default();
        for seq in 0..5 {
            h.observe("HEARTBEAT_A", &hb("a", seq, 250_000, Heartbeat::RUNNING), Stamp(seq * 250_000));
        }
        let last = Stamp(4 * 250_000);
        let t = ExpectedRates::lab();
        let at = |us: i64| h.view(Stamp(last.0 + us), &t).remove(0);
        let v = at(749_999);
        assert_eq!((v.stale, v.period_s, v.status.as_str(), v.heartbeats), (false, 0.25, "beat 4", 5));
        assert!(at(750_000).stale);
        assert_eq!(at(1_000_000).age_s, 1.0);
    }

    #[test]
    fn before_two_heartbeats_the_expected_period_counts_then_one_second() {
        let mut h = NodeHealth::default();
        h.observe("HEARTBEAT_B", &hb("b", 0, 1, Heartbeat::STARTING), Stamp(0));
        h.observe("SOMEWHERE", &hb("c", 0, 1, Heartbeat::FAILED), Stamp(0));
        let mut t = ExpectedRates::new();
        t.insert("HEARTBEAT_*", Duration::from_millis(100));
        let v = h.view(Stamp(299_999), &t);
        assert_eq!((v[0].node.as_str(), v[0].stale, v[0].state.as_str()), ("b", false, "STARTING"));
        assert!(h.view(Stamp(300_000), &t)[0].stale);
        assert_eq!((v[1].period_s, v[1].stale, v[1].state.as_str()), (1.0, false, "FAILED"));
        assert!(h.view(Stamp(3_000_000), &t)[1].stale);
    }

    #[test]
    fn a_nameless_heartbeat_is_listed_by_its_channel_and_unknown_states_by_number() {
        let mut h = NodeHealth::default();
        h.observe("HEARTBEAT_X", &hb("", 0, 1, 9), Stamp(0));
        let v = h.view(Stamp(0), &ExpectedRates::new());
        assert_eq!((v[0].node.as_str(), v[0].state.as_str()), ("HEARTBEAT_X", "STATE 9"));
    }
}
