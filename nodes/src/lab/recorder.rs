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

use super::channels as ch;
use crate::lcm::eventlog::{EventLog, LogEvent};
use crate::runtime::{heartbeat_channel, Context, Node};

/// Every channel of the lab (heartbeats of the five nodes included).
pub fn all_channels() -> Vec<String> {
    let mut v: Vec<String> = [
        ch::JOINT_STATE,
        ch::ENDPOINT_STATE,
        ch::JOINT_COMMAND,
        ch::POSE_COMMAND,
        ch::TEACH_GUIDE,
        ch::PERTURB,
        ch::DEMO_CONTROL,
        ch::DEMONSTRATION,
        ch::TRAIN_REQUEST,
        ch::TRAIN_STATUS,
        ch::POSE_MODEL,
        ch::PLAN_REQUEST,
        ch::PLAN_STATUS,
        ch::SESSION_END,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for n in ["baxter_driver", "demo_logger", "trainer", "pose_generator", "demonstrator"] {
        v.push(heartbeat_channel(n));
    }
    v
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
    fn name(&self) -> &str {
        "session_recorder"
    }
    fn subscriptions(&self) -> Vec<String> {
        all_channels()
    }
    fn status(&self) -> String {
        format!("{} events written to {}", self.written, self.log.path())
    }
    fn on_message(&mut self, ctx: &mut Context<'_>, channel: &str, data: &[u8]) -> Result<(), String> {
        self.log
            .write(&LogEvent {
                eventnum: 0,
                timestamp: ctx.now(),
                channel: channel.to_owned(),
                data: data.to_vec(),
            })
            .map_err(|e| e.to_string())?;
        self.written += 1;
        Ok(())
    }
}
