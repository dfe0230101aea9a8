//! Lost and reordered messages of one sender, from the udpm sequence numbers.
//!
//! Every LCM instance numbers the messages it publishes, over all channels, from 0 (wrapping at
//! 2^32); all fragments of a message carry its number. So a jump from n to n + k means k − 1
//! messages did not arrive (or arrived incomplete: the tracker is fed whole messages only). A
//! number below the highest seen is a late arrival if it was missing (it leaves `lost` and
//! counts as `reordered`), otherwise a duplicate. Numbers before the first one heard are
//! unknown, not lost: the spy may start in the middle of a stream.
//!
//! ```
//! use spy_core::sequence::SequenceTracker;
//! let mut t = SequenceTracker::default();
//! for seq in [10, 11, 14, 12, 15] {
//!     t.observe(seq);
//! }
//! // 13 never came; 12 came late.
//! assert_eq!((t.received, t.lost, t.reordered), (5, 1, 1));
//! ```

use std::collections::BTreeSet;

/// Missing numbers remembered for late arrivals; older gaps stay counted as lost.
pub const TRACKED_GAPS: usize = 1 << 16;

/// Counters of one sender.
#[derive(Debug, Clone, Default)]
pub struct SequenceTracker {
    /// The highest number seen, unwrapped past 2^32.
    highest: Option<i64>,
    missing: BTreeSet<i64>,
    /// Whole messages received (duplicates included).
    pub received: u64,
    /// Numbers skipped and not (yet) received.
    pub lost: u64,
    /// Messages that arrived after a higher number.
    pub reordered: u64,
    /// Messages whose number was already received.
    pub duplicates: u64,
    /// Jumps back by more than [`TRACKED_GAPS`]: taken as a new LCM instance on the same
    /// address and port, counting afresh from its number.
    pub restarts: u64,
}

impl SequenceTracker {
    /// Accounts for one whole message numbered `seq`.
    pub fn observe(&mut self, seq: u32) {
        self.received += 1;
        let Some(high) = self.highest else {
            self.highest = Some(seq as i64);
            return;
        };
        let diff = seq.wrapping_sub(high as u32) as i32 as i64;
        let at = high + diff;
        if diff > 0 {
            let gap = (diff - 1) as u64;
            self.lost += gap;
            let from = (high + 1).max(at - TRACKED_GAPS as i64);
            self.missing.extend(from..at);
            while self.missing.len() > TRACKED_GAPS {
                self.missing.pop_first();
            }
            self.highest = Some(at);
        } else if diff == 0 {
            self.duplicates += 1;
        } else if self.missing.remove(&at) {
            self.lost -= 1;
            self.reordered += 1;
        } else if -diff > TRACKED_GAPS as i64 {
            self.restarts += 1;
            self.missing.clear();
            self.highest = Some(seq as i64);
        } else {
            self.duplicates += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(seqs: impl IntoIterator<Item = u32>) -> SequenceTracker {
        let mut t = SequenceTracker::default();
        for s in seqs {
            t.observe(s);
        }
        t
    }

    #[test]
    fn an_unbroken_stream_loses_nothing_and_starts_anywhere() {
        let t = run(1000..2000);
        assert_eq!((t.received, t.lost, t.reordered, t.duplicates), (1000, 0, 0, 0));
    }

    #[test]
    fn gaps_count_exactly_the_missing_numbers() {
        let seqs = (0..100u32).filter(|s| ![10, 20, 21, 22, 70].contains(s));
        let t = run(seqs);
        assert_eq!((t.received, t.lost, t.reordered), (95, 5, 0));
    }

    #[test]
    fn late_arrivals_are_reordered_not_lost_and_repeats_are_duplicates() {
        let t = run([0, 1, 3, 4, 2, 2, 4, 5, 9, 6]);
        assert_eq!((t.received, t.lost, t.reordered, t.duplicates), (10, 2, 2, 2));
    }

    #[test]
    fn numbers_wrap_at_two_to_the_32() {
        let t = run([u32::MAX - 2, u32::MAX - 1, u32::MAX, 0, 2, 1]);
        assert_eq!((t.received, t.lost, t.reordered, t.restarts), (6, 0, 1, 0));
    }

    #[test]
    fn a_huge_gap_is_counted_but_only_recent_numbers_are_remembered() {
        let mut t = run([0, 1_000_000]);
        assert_eq!(t.lost, 999_999);
        assert_eq!(t.missing.len(), TRACKED_GAPS);
        t.observe(999_999);
        t.observe(5);
        assert_eq!((t.lost, t.reordered, t.duplicates, t.restarts), (999_998, 1, 0, 1));
    }
}
