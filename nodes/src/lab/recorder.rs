//! The session recorder: a node that writes every lab channel into an LCM log.
//!
//! `lcm-logger` 1.3.1 keeps LCM's default queue of 30 messages per subscription and, unpatched,
//! drops messages when its thread is descheduled on a busy host (`cdsp lab` preloads the queue
//! shim into it to prevent that, see [`crate::lcm::logger`]), and it stamps events with wall-clock
//! receive times. The recorder is a lockstep follower like any node: the driver waits for it
//! every tick, so it never falls behind and never drops; and it stamps each event with the
//! simulated time it was delivered at, so two runs of a session give identical logs, timestamps
//! included. Its first event is this build's type catalog (`lcmtypes::catalog`, at time 0, the
//! session's start), so the log can be decoded by a build that lacks some of its types.
//!
//! Its channels are the registry's recorded ones ([`registry::recorded_channels`]). It is the
//! one node that writes a file itself: its output is the log, appended event by event, which the
//! executor's one-shot [`persist`](crate::runtime::Context::persist) is not made for.

use super::registry::{self, LabNode};
use crate::lcm::eventlog::{EventLog, LogEvent};
use crate::runtime::{Context, Node, Raw};
use crate::NodeError;

/// Every channel the recorder writes (the registry's recorded channels).
pub fn all_channels() -> Vec<String> {
    registry::subscriptions_of(LabNode::SessionRecorder)
}

/// The recorder. See the module docs.
pub struct Recorder {
    log: EventLog,
    written: u64,
}

impl Recorder {
    /// Records into a new log at `path`, whose first event is this build's type catalog.
    pub fn create(path: &std::path::Path) -> Result<Self, crate::lcm::LcmError> {
        let mut log = EventLog::create(path)?;
        log.write(&LogEvent {
            eventnum: 0,
            timestamp: 0,
            channel: lcmtypes::catalog::CHANNEL.to_owned(),
            data: lcmtypes::catalog::this_build_bytes(0),
        })?;
        Ok(Self { log, written: 1 })
    }
}

impl Node for Recorder {
    type Input = Raw;
    fn name(&self) -> &str {
        LabNode::SessionRecorder.name()
    }
    fn config(&self) -> Option<serde_json::Value> {
        Some(serde_json::json!({ "out": self.log.path() }))
    }
    fn subscriptions(&self) -> Vec<String> {
        all_channels()
    }
    fn status(&self) -> String {
        format!("{} events written to {}", self.written, self.log.path())
    }
    fn on_message(&mut self, ctx: &mut Context<'_>, m: Raw) -> Result<(), NodeError> {
        self.log.write(&LogEvent { eventnum: 0, timestamp: ctx.now(), channel: m.channel, data: m.data })?;
        self.written += 1;
        Ok(())
    }
}
