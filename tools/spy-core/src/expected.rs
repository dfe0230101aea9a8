//! The rate each channel is expected to keep, and the warning when it does not.
//!
//! [`ExpectedRates`] maps a channel name, or a prefix written `PREFIX*`, to its publication
//! period. [`ExpectedRates::lab`] holds the periods the lab's nodes keep today; a channel
//! registry can fill a table of its own with [`ExpectedRates::insert`]. A channel that is
//! heard runs *slow* when its rate over the spy's window falls below [`SLOW_FRACTION`] of the
//! expected rate (judged only once it has been heard for a whole window), and has *stopped*
//! when it has been silent for [`STOPPED_PERIODS`] periods. A channel that runs faster than
//! expected (the lockstep lab runs its simulated 100 Hz as fast as the machine allows) gets no
//! warning.
//!
//! ```
//! use spy_core::expected::ExpectedRates;
//! use std::time::Duration;
//! let t = ExpectedRates::lab();
//! assert_eq!(t.get("JOINT_STATE").unwrap().period, Duration::from_millis(10));
//! assert_eq!(t.get("HEARTBEAT_TRAINER").unwrap().period, Duration::from_secs(1));
//! assert!(t.get("POSE_MODEL").is_none());
//! ```

use crate::stats::WindowStats;
use crate::Stamp;
use std::collections::BTreeMap;
use std::time::Duration;

/// A stream below this fraction of its expected rate runs slow.
pub const SLOW_FRACTION: f64 = 0.8;
/// A stream silent for this many periods has stopped (and a node whose heartbeats are, stale).
pub const STOPPED_PERIODS: u32 = 3;

/// What is expected of one channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Expected {
    /// Time between two messages.
    pub period: Duration,
}

impl Expected {
    pub fn hz(&self) -> f64 {
        1.0 / self.period.as_secs_f64()
    }
}

/// Expected periods by channel name or `PREFIX*`; an exact name wins over a prefix, a longer
/// prefix over a shorter one.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExpectedRates {
    exact: BTreeMap<String, Expected>,
    prefixes: BTreeMap<String, Expected>,
}

impl ExpectedRates {
    /// An empty table: no channel has an expected rate.
    pub fn new() -> Self {
        Self::default()
    }

    /// The periods of the lab's nodes (`nodes/src/lab`): the driver publishes `JOINT_STATE` and
    /// `ENDPOINT_STATE` every 10 ms of its clock (`DriverConfig::state_period_us`), and every
    /// node a heartbeat on `HEARTBEAT_<NODE>` every second (`--heartbeat-ms 1000`).
    pub fn lab() -> Self {
        let mut t = Self::new();
        t.insert("JOINT_STATE", Duration::from_millis(10));
        t.insert("ENDPOINT_STATE", Duration::from_millis(10));
        t.insert("HEARTBEAT_*", Duration::from_secs(1));
        t
    }

    /// Expects `period` on the channel `pattern`, or on every channel starting with `PREFIX`
    /// when `pattern` is `PREFIX*`. A zero period is ignored (it would expect infinite rates).
    pub fn insert(&mut self, pattern: &str, period: Duration) {
        if period.is_zero() {
            return;
        }
        let e = Expected { period };
        match pattern.strip_suffix('*') {
            Some(prefix) => self.prefixes.insert(prefix.to_string(), e),
            None => self.exact.insert(pattern.to_string(), e),
        };
    }

    /// What is expected of `channel`, if anything.
    pub fn get(&self, channel: &str) -> Option<Expected> {
        if let Some(e) = self.exact.get(channel) {
            return Some(*e);
        }
        self.prefixes
            .iter()
            .filter(|(p, _)| channel.starts_with(p.as_str()))
            .max_by_key(|(p, _)| p.len())
            .map(|(_, e)| *e)
    }

    pub fn is_empty(&self) -> bool {
        self.exact.is_empty() && self.prefixes.is_empty()
    }
}

/// How a stream falls short of its expected rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RateWarning {
    /// Below [`SLOW_FRACTION`] of the expected rate over the window.
    Slow { hz: f64, expected_hz: f64 },
    /// Silent for at least [`STOPPED_PERIODS`] periods.
    Stopped { silent_s: f64 },
}

impl std::fmt::Display for RateWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RateWarning::Slow { hz, expected_hz } => write!(f, "SLOW {hz:.1}/{expected_hz:.1} Hz"),
            RateWarning::Stopped { silent_s } => write!(f, "STOPPED {silent_s:.1} s"),
        }
    }
}

/// The warning for a channel first heard at `first`, last at `last`, with window statistics `w`
/// over a window of `window_s` seconds, at `now`.
pub fn check(
    e: &Expected,
    w: &WindowStats,
    first: Stamp,
    last: Stamp,
    now: Stamp,
    window_s: f64,
) -> Option<RateWarning> {
    if now.0 - last.0 >= STOPPED_PERIODS as i64 * e.period.as_micros() as i64 {
        return Some(RateWarning::Stopped { silent_s: now.secs_since(last) });
    }
    let heard_s = now.secs_since(first);
    let hz = w.hz.unwrap_or(0.0);
    if heard_s >= window_s && hz < SLOW_FRACTION * e.hz() {
        return Some(RateWarning::Slow { hz, expected_hz: e.hz() });
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::ChannelStats;

    #[test]
    fn exact_names_win_over_prefixes_and_long_prefixes_over_short() {
        let mut t = ExpectedRates::new();
        assert!(t.is_empty());
        t.insert("A*", Duration::from_secs(1));
        t.insert("AB*", Duration::from_secs(2));
        t.insert("ABC", Duration::from_secs(3));
        t.insert("ZERO", Duration::ZERO);
        let p = |c: &str| t.get(c).map(|e| e.period.as_secs());
        assert_eq!((p("ABC"), p("ABD"), p("AX"), p("B"), p("ZERO")), (Some(3), Some(2), Some(1), None, None));
    }

    fn stream(hz: f64, seconds: f64) -> ChannelStats {
        let mut s = ChannelStats::new(1_000_000);
        let n = (hz * seconds) as i64;
        for i in 0..n {
            s.record(Stamp((i as f64 * 1e6 / hz) as i64), 10, true);
        }
        s
    }

    #[test]
    fn a_stream_at_its_rate_or_faster_gets_no_warning() {
        let e = Expected { period: Duration::from_millis(10) };
        for hz in [100.0, 1000.0] {
            let mut s = stream(hz, 3.0);
            let now = s.last.unwrap();
            let w = s.window(now);
            assert_eq!(check(&e, &w, s.first.unwrap(), now, now, 1.0), None, "{hz} Hz");
        }
    }

    #[test]
    fn slow_and_stopped_streams_are_flagged() {
        let e = Expected { period: Duration::from_millis(10) };
        let mut s = stream(70.0, 3.0);
        let now = s.last.unwrap();
        let w = s.window(now);
        let Some(RateWarning::Slow { hz, expected_hz }) = check(&e, &w, s.first.unwrap(), now, now, 1.0)
        else {
            panic!("slow expected")
        };
        assert!((hz - 70.0).abs() < 1.5 && expected_hz == 100.0, "{hz}");
        // Not slow while it has not been heard for a whole window.
        let mut young = stream(70.0, 0.5);
        let now = young.last.unwrap();
        let w = young.window(now);
        assert_eq!(check(&e, &w, young.first.unwrap(), now, now, 1.0), None);
        // Stopped after three periods of silence, not before.
        let mut s = stream(100.0, 3.0);
        let last = s.last.unwrap();
        let at = |us: i64| Stamp(last.0 + us);
        let w = s.window(at(29_000));
        assert_eq!(check(&e, &w, s.first.unwrap(), last, at(29_000), 1.0), None);
        let w = s.window(at(30_000));
        assert_eq!(
            check(&e, &w, s.first.unwrap(), last, at(30_000), 1.0),
            Some(RateWarning::Stopped { silent_s: 0.03 })
        );
        assert_eq!(RateWarning::Stopped { silent_s: 0.03 }.to_string(), "STOPPED 0.0 s");
    }
}
