//! Per-channel statistics: totals since the spy started, and over a sliding window the rate,
//! the inter-arrival median, 99th percentile and jitter (max − min, as lcm-spy shows it) and
//! the bandwidth. Times come from outside ([`Stamp`]), so the statistics are tested with made-up
//! arrivals.
//!
//! ```
//! use spy_core::{stats::ChannelStats, Stamp};
//! let mut s = ChannelStats::new(1_000_000);
//! for i in 0..=100 {
//!     s.record(Stamp(i * 10_000), 64, true); // 100 Hz for 1 s
//! }
//! let w = s.window(Stamp(1_000_000));
//! assert!((w.hz.unwrap() - 100.0).abs() < 1.5);
//! assert_eq!(w.p50_s, Some(0.01));
//! assert_eq!(s.mean_hz(), Some(100.0));
//! ```

use crate::Stamp;
use std::collections::VecDeque;

/// Arrivals kept per channel at most (a very fast channel gets a shorter window).
pub const MAX_RECENT: usize = 50_000;

/// Totals and the recent arrivals of one channel.
#[derive(Debug, Clone)]
pub struct ChannelStats {
    /// Messages seen.
    pub count: u64,
    /// Payload bytes seen (channel names and udpm headers not counted).
    pub bytes: u64,
    /// Messages that could not be decoded (unknown type or bad bytes).
    pub undecodable: u64,
    pub first: Option<Stamp>,
    pub last: Option<Stamp>,
    window_us: i64,
    recent: VecDeque<(Stamp, u32)>,
}

/// The statistics over the window ending now. `None` where too few messages fell in it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WindowStats {
    /// Messages in the window.
    pub n: usize,
    /// Messages per second over the window (or since the first message, if later).
    pub hz: Option<f64>,
    /// Median inter-arrival time [s].
    pub p50_s: Option<f64>,
    /// 99th percentile inter-arrival time [s].
    pub p99_s: Option<f64>,
    /// Largest minus smallest inter-arrival time [s].
    pub jitter_s: Option<f64>,
    /// Payload bytes per second.
    pub bytes_per_s: f64,
}

impl ChannelStats {
    /// Statistics over a window of `window_us` µs.
    pub fn new(window_us: i64) -> Self {
        Self {
            count: 0,
            bytes: 0,
            undecodable: 0,
            first: None,
            last: None,
            window_us: window_us.max(1),
            recent: VecDeque::new(),
        }
    }

    /// One message of `size` payload bytes at `at`; `decoded` says whether it could be decoded.
    pub fn record(&mut self, at: Stamp, size: usize, decoded: bool) {
        self.count += 1;
        self.bytes += size as u64;
        if !decoded {
            self.undecodable += 1;
        }
        self.first.get_or_insert(at);
        self.last = Some(at);
        self.recent.push_back((at, size.min(u32::MAX as usize) as u32));
        if self.recent.len() > MAX_RECENT {
            self.recent.pop_front();
        }
        self.forget_before(Stamp(at.0 - self.window_us));
    }

    fn forget_before(&mut self, t: Stamp) {
        while self.recent.front().is_some_and(|(a, _)| *a < t) {
            self.recent.pop_front();
        }
    }

    /// The mean rate between the first and the last message: (count − 1) / (last − first).
    pub fn mean_hz(&self) -> Option<f64> {
        let (first, last) = (self.first?, self.last?);
        if self.count < 2 || last <= first {
            return None;
        }
        Some((self.count - 1) as f64 / last.secs_since(first))
    }

    /// The statistics of the window that ends at `now`.
    pub fn window(&mut self, now: Stamp) -> WindowStats {
        self.forget_before(Stamp(now.0 - self.window_us));
        let Some(first) = self.first else { return WindowStats::default() };
        let mut start = Stamp(now.0 - self.window_us).max(first);
        if self.recent.len() == MAX_RECENT {
            start = start.max(self.recent[0].0);
        }
        let span = now.secs_since(start);
        let n = self.recent.len();
        let bytes: u64 = self.recent.iter().map(|(_, b)| *b as u64).sum();
        let mut w = WindowStats { n, ..WindowStats::default() };
        if span > 0.0 {
            w.bytes_per_s = bytes as f64 / span;
            if n >= 2 {
                w.hz = Some(n as f64 / span);
            }
        }
        let mut gaps: Vec<i64> =
            self.recent.iter().zip(self.recent.iter().skip(1)).map(|((a, _), (b, _))| b.0 - a.0).collect();
        if !gaps.is_empty() {
            gaps.sort_unstable();
            let rank = |p: f64| gaps[((p * gaps.len() as f64).ceil() as usize).clamp(1, gaps.len()) - 1];
            w.p50_s = Some(rank(0.50) as f64 / 1e6);
            w.p99_s = Some(rank(0.99) as f64 / 1e6);
            w.jitter_s = Some((gaps[gaps.len() - 1] - gaps[0]) as f64 / 1e6);
        }
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn totals_count_every_message_and_the_undecodable_ones() {
        let mut s = ChannelStats::new(1_000_000);
        s.record(Stamp(0), 10, true);
        s.record(Stamp(5), 20, false);
        assert_eq!((s.count, s.bytes, s.undecodable), (2, 30, 1));
        assert_eq!((s.first, s.last), (Some(Stamp(0)), Some(Stamp(5))));
    }

    #[test]
    fn percentiles_and_jitter_of_uneven_arrivals() {
        let mut s = ChannelStats::new(10_000_000);
        // 99 gaps of 10 ms and one of 50 ms
        let mut t = 0;
        for i in 0..=100 {
            s.record(Stamp(t), 100, true);
            t += if i == 50 { 50_000 } else { 10_000 };
        }
        let w = s.window(Stamp(t - 10_000));
        assert_eq!(w.n, 101);
        assert_eq!(w.p50_s, Some(0.010));
        assert_eq!(w.p99_s, Some(0.010));
        assert_eq!(w.jitter_s, Some(0.040));
        // 101 messages since the first one, 1.04 s ago
        assert!((w.hz.unwrap() - 101.0 / 1.04).abs() < 1e-9);
        assert!((w.bytes_per_s - 10_100.0 / 1.04).abs() < 1e-6);
    }

    #[test]
    fn a_stopped_stream_decays_to_nothing() {
        let mut s = ChannelStats::new(1_000_000);
        for i in 0..200 {
            s.record(Stamp(i * 10_000), 8, true);
        }
        let before = s.window(Stamp(2_000_000));
        assert!((before.hz.unwrap() - 100.0).abs() < 1.0, "{before:?}");
        let half = s.window(Stamp(2_500_000));
        assert!((half.hz.unwrap() - 50.0).abs() < 1.0, "{half:?}");
        let after = s.window(Stamp(3_100_000));
        assert_eq!((after.n, after.hz, after.p50_s), (0, None, None));
        assert_eq!(s.count, 200);
        assert_eq!(s.mean_hz(), Some(199.0 / 1.99));
    }

    #[test]
    fn a_single_message_has_no_rate() {
        let mut s = ChannelStats::new(1_000_000);
        s.record(Stamp(7), 8, true);
        assert_eq!(s.mean_hz(), None);
        let w = s.window(Stamp(500_000));
        assert_eq!((w.n, w.hz, w.jitter_s), (1, None, None));
    }
}
