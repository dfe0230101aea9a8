//! The pure parts of `cdsp spy`, the terminal monitor of an LCM udpm session: no sockets, no
//! wall clock, so everything here is tested with crafted datagrams and made-up times.
//!
//! - [`datagram`]: LC02 short messages and LC03 fragments, parsed without copying;
//! - [`reassembly`]: fragments back into messages, one unfinished message per sender;
//! - [`sequence`]: lost, reordered and duplicate messages from the udpm sequence numbers;
//! - [`stats`]: per-channel counts, rate, inter-arrival percentiles, jitter, bandwidth;
//! - [`expected`]: expected periods by channel and the slow / stopped warnings;
//! - [`health`]: the node panel, from `cdsp.heartbeat_t` messages;
//! - [`decode`]: the [`decode::Decoder`] trait that turns payloads into JSON (the compiled
//!   `lcmtypes` by default; a run-time type database plugs in the same way);
//! - [`fields`]: a decoded message as field paths and values, for the field view and plots;
//! - [`monitor`]: all of it fed one datagram at a time, and the `--json` report.
//!
//! ```
//! use spy_core::datagram::craft;
//! use spy_core::{monitor::Monitor, Stamp};
//! let mut m = Monitor::with_defaults();
//! let from = "127.0.0.1:5000".parse().unwrap();
//! for seq in [0, 1, 3] {
//!     m.ingest(Stamp(seq as i64 * 1000), from, &craft::short(seq, "X", b"not a message"));
//! }
//! let r = m.report(Stamp(10_000));
//! assert_eq!(r["senders"]["127.0.0.1:5000"]["lost"], 1);
//! assert_eq!(r["channels"]["X"]["count"], 3);
//! assert_eq!(r["channels"]["X"]["undecodable"], 3);
//! ```

pub mod datagram;
pub mod decode;
mod error;
pub mod expected;
pub mod fields;
pub mod health;
pub mod monitor;
pub mod reassembly;
pub mod sequence;
pub mod stats;

pub use error::DatagramError;

/// A receive time: microseconds on the spy's own monotonic clock (from any origin).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Stamp(pub i64);

impl Stamp {
    /// Seconds from `earlier` to `self` (negative if `earlier` is later).
    pub fn secs_since(self, earlier: Stamp) -> f64 {
        (self.0 - earlier.0) as f64 / 1e6
    }

    pub fn from_secs(s: f64) -> Stamp {
        Stamp((s * 1e6).round() as i64)
    }
}
