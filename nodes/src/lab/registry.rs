//! The channel registry: one table of every channel of a lab session.
//!
//! For each channel: its name, the message type it carries, who publishes it and who subscribes,
//! how often it is expected (a period, a period while something runs, or events) and its delivery
//! class: **reliable** (a lost message is lost work: demonstrations, models, requests and their
//! statuses, one-off commands) or **stream** (the next message supersedes it: state, commands,
//! heartbeats). Everything else derives from it: the typed constants nodes publish and subscribe
//! with ([`JOINT_STATE`] is a `Channel<cdsp::JointState>`), the session recorder's channel list
//! ([`recorded_channels`]), the table in the [`crate::lab`] docs ([`markdown_table`], checked by
//! a test) and `cdsp lcm channels`. The tests fail if a node publishes or subscribes a channel
//! this table does not list for it, or with another type.
//!
//! ```
//! use nodes::lab::registry::{self, Delivery, LabNode, POSE_COMMAND};
//! assert_eq!(POSE_COMMAND.type_name(), "cdsp.pose_command_t");
//! let info = registry::find("POSE_MODEL").unwrap();
//! assert_eq!(info.delivery, Delivery::Reliable);
//! assert_eq!(info.publishers, &[registry::Party::Node(LabNode::Trainer)]);
//! assert!(registry::subscriptions_of(LabNode::PoseGenerator).contains(&"POSE_MODEL".to_string()));
//! ```

use crate::runtime::delivery::DeliveryOptions;
use crate::runtime::receive::InboxPolicy;
use crate::runtime::{config_channel, heartbeat_channel, Channel};
use lcmtypes::cdsp;
use lcmtypes::LcmMessage;
use serde::{Deserialize, Serialize};

/// The lab's processes that are nodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LabNode {
    /// IK + emulator; the lockstep master.
    BaxterDriver,
    /// Records demonstrations.
    DemoLogger,
    /// Learns pose models.
    Trainer,
    /// Drives the arm with a learned model.
    PoseGenerator,
    /// The simulated person; runs the session.
    Demonstrator,
    /// Writes every recorded channel into a log (`cdsp lab --record`).
    SessionRecorder,
}

impl LabNode {
    /// Every node, in the order `cdsp lab` lists them.
    pub const ALL: [LabNode; 6] = [
        LabNode::BaxterDriver,
        LabNode::DemoLogger,
        LabNode::Trainer,
        LabNode::PoseGenerator,
        LabNode::Demonstrator,
        LabNode::SessionRecorder,
    ];
    /// The node's name (its binary, its heartbeat, its table in the session spec).
    pub const fn name(self) -> &'static str {
        match self {
            LabNode::BaxterDriver => "baxter_driver",
            LabNode::DemoLogger => "demo_logger",
            LabNode::Trainer => "trainer",
            LabNode::PoseGenerator => "pose_generator",
            LabNode::Demonstrator => "demonstrator",
            LabNode::SessionRecorder => "session_recorder",
        }
    }
    /// The node called `name`.
    pub fn from_name(name: &str) -> Option<LabNode> {
        Self::ALL.into_iter().find(|n| n.name() == name)
    }
}

impl std::fmt::Display for LabNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Who is at one end of a channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Party {
    /// A node.
    Node(LabNode),
    /// The lockstep master's executor, in the driver's process (the protocol's channels).
    Master,
    /// Every lockstep follower's executor.
    Followers,
    /// The `cdsp lab` supervisor (its logger probe; in live sessions it reads the demonstrator's
    /// heartbeat).
    Supervisor,
    /// `lcm-logger`, recording the session URL.
    LcmLogger,
    /// A person or a tool outside the session's nodes (an emergency-stop button).
    Operator,
    /// Every node of a live session that publishes or acknowledges a reliable channel (its
    /// executor, [`crate::runtime::delivery`]).
    LiveNodes,
}

impl std::fmt::Display for Party {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Party::Node(n) => f.write_str(n.name()),
            Party::Master => f.write_str("lockstep master"),
            Party::Followers => f.write_str("lockstep followers"),
            Party::Supervisor => f.write_str("cdsp lab"),
            Party::LcmLogger => f.write_str("lcm-logger"),
            Party::Operator => f.write_str("operator"),
            Party::LiveNodes => f.write_str("live nodes"),
        }
    }
}

/// How often a channel carries a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Rate {
    /// Every `period_us` µs, all session long.
    Periodic { period_us: i64 },
    /// Every `period_us` µs while something runs (`while_`), silent otherwise.
    While { period_us: i64, while_: &'static str },
    /// Once, when the publisher starts.
    AtStart,
    /// On events (`when`).
    Event { when: &'static str },
}

impl std::fmt::Display for Rate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let period = |us: i64| {
            if us % 1_000_000 == 0 {
                format!("{} s", us / 1_000_000)
            } else {
                format!("{} ms", us as f64 / 1e3)
            }
        };
        match self {
            Rate::Periodic { period_us } => write!(f, "every {}", period(*period_us)),
            Rate::While { period_us, while_ } => write!(f, "every {} while {while_}", period(*period_us)),
            Rate::AtStart => f.write_str("once at start"),
            Rate::Event { when } => write!(f, "event: {when}"),
        }
    }
}

/// Whether a lost message must be re-sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Delivery {
    /// Every message counts (work that cannot be redone by waiting).
    Reliable,
    /// The next message supersedes this one.
    Stream,
}

/// Which LCM URL a channel travels on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Bus {
    /// The session URL (what `lcm-logger` records).
    Session,
    /// The lockstep acknowledgement URL (by default the session port + 1).
    Acks,
}

/// One row of the registry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct ChannelInfo {
    /// Channel name.
    pub name: &'static str,
    /// LCM type name (`cdsp.joint_state_t`).
    pub type_name: &'static str,
    /// The type's fingerprint.
    pub fingerprint: u64,
    /// Who publishes it (exactly one node for every data channel).
    pub publishers: &'static [Party],
    /// Who subscribes (the session recorder, which takes every recorded channel, aside).
    pub subscribers: &'static [Party],
    /// How often.
    pub rate: Rate,
    /// Reliable or stream.
    pub delivery: Delivery,
    /// Which URL.
    pub bus: Bus,
    /// Whether the session recorder writes it (every session-URL channel but the protocol's).
    pub recorded: bool,
    /// What it carries.
    pub about: &'static str,
}

use LabNode::*;
use Party::Node as N;

const STATE_PERIOD: i64 = 10_000;
const HEARTBEAT_PERIOD: i64 = 1_000_000;

macro_rules! registry {
    ($(
        $about:literal
        $name:ident: $ty:ty, from [$($p:expr),*], to [$($s:expr),*], $rate:expr, $delivery:ident,
        $bus:ident, recorded: $rec:expr;
    )*) => {
        $(
            #[doc = $about]
            pub const $name: Channel<$ty> = Channel::new(stringify!($name));
        )*
        /// The registry: every channel of a lab session, in this order.
        pub const CHANNELS: &[ChannelInfo] = &[$(
            ChannelInfo {
                name: stringify!($name),
                type_name: <$ty as LcmMessage>::TYPE_NAME,
                fingerprint: <$ty as LcmMessage>::FINGERPRINT,
                publishers: &[$($p),*],
                subscribers: &[$($s),*],
                rate: $rate,
                delivery: Delivery::$delivery,
                bus: Bus::$bus,
                recorded: $rec,
                about: $about,
            },
        )*];
    };
}

registry! {
    "Joint angles, velocities, efforts and mode of the arm (Baxter's 100 Hz state)."
    JOINT_STATE: cdsp::JointState, from [N(BaxterDriver)], to [N(DemoLogger), N(Demonstrator)],
        Rate::Periodic { period_us: STATE_PERIOD }, Stream, Session, recorded: true;
    "Gripper pose and twist in the base frame."
    ENDPOINT_STATE: cdsp::EndpointState, from [N(BaxterDriver)], to [N(PoseGenerator), N(Demonstrator)],
        Rate::Periodic { period_us: STATE_PERIOD }, Stream, Session, recorded: true;
    "Joint-space commands (Baxter's modes): the demonstrator moving the arm to a start."
    JOINT_COMMAND: cdsp::JointCommand, from [N(Demonstrator)], to [N(BaxterDriver)],
        Rate::While { period_us: STATE_PERIOD, while_: "the arm moves to a start" }, Stream, Session, recorded: true;
    "Pose set-points integrated from the learned dynamics, solved by the driver's IK."
    POSE_COMMAND: cdsp::PoseCommand, from [N(PoseGenerator)], to [N(BaxterDriver)],
        Rate::While { period_us: STATE_PERIOD, while_: "a plan runs" }, Stream, Session, recorded: true;
    "Teaching mode: where the simulated hand pulls the gripper."
    TEACH_GUIDE: cdsp::TeachGuide, from [N(Demonstrator)], to [N(BaxterDriver)],
        Rate::While { period_us: STATE_PERIOD, while_: "a demonstration is given" }, Stream, Session, recorded: true;
    "A push: joint displacements (rad) applied at once (reactivity trials)."
    PERTURB: cdsp::JointCommand, from [N(Demonstrator)], to [N(BaxterDriver)],
        Rate::Event { when: "a push during a trial (--push-at)" }, Reliable, Session, recorded: true;
    "Emergency stop: engaged, the driver holds the arm and ignores every command until a reset."
    E_STOP: cdsp::EStop, from [Party::Operator], to [N(BaxterDriver)],
        Rate::Event { when: "an operator stops the arm or resets the stop" }, Reliable, Session, recorded: true;
    "Start, stop or discard a recording."
    DEMO_CONTROL: cdsp::DemoControl, from [N(Demonstrator)], to [N(DemoLogger)],
        Rate::Event { when: "a demonstration starts or ends" }, Reliable, Session, recorded: true;
    "A finished demonstration: times, gripper poses, joint angles."
    DEMONSTRATION: cdsp::Demonstration, from [N(DemoLogger)], to [N(Trainer), N(Demonstrator)],
        Rate::Event { when: "a recording is saved" }, Reliable, Session, recorded: true;
    "Learn a task's model from its demonstrations."
    TRAIN_REQUEST: cdsp::TrainRequest, from [N(Demonstrator)], to [N(Trainer)],
        Rate::Event { when: "a task's demonstrations are done" }, Reliable, Session, recorded: true;
    "Training accepted, done (with the model's hash) or failed (with why)."
    TRAIN_STATUS: cdsp::TrainStatus, from [N(Trainer)], to [N(Demonstrator)],
        Rate::Event { when: "a request is queued, trained or refused" }, Reliable, Session, recorded: true;
    "A trained, certified pose model."
    POSE_MODEL: cdsp::PoseModel, from [N(Trainer)], to [N(PoseGenerator)],
        Rate::Event { when: "a model is trained and persisted" }, Reliable, Session, recorded: true;
    "Drive the arm to a goal pose with a task's model."
    PLAN_REQUEST: cdsp::PlanRequest, from [N(Demonstrator)], to [N(PoseGenerator)],
        Rate::Event { when: "a trial starts or its goal moves" }, Reliable, Session, recorded: true;
    "A plan's convergence or failure (the running plan is in the generator's heartbeat)."
    PLAN_STATUS: cdsp::PlanStatus, from [N(PoseGenerator)], to [N(Demonstrator)],
        Rate::Event { when: "a plan converges or fails" }, Reliable, Session, recorded: true;
    "Ends a lockstep session (the driver stops the clock)."
    SESSION_END: cdsp::SimClock, from [N(Demonstrator)], to [N(BaxterDriver)],
        Rate::Event { when: "the session's last trial is done" }, Reliable, Session, recorded: true;
    "Health of the driver."
    HEARTBEAT_BAXTER_DRIVER: cdsp::Heartbeat, from [N(BaxterDriver)], to [],
        Rate::Periodic { period_us: HEARTBEAT_PERIOD }, Stream, Session, recorded: true;
    "Health of the demo logger."
    HEARTBEAT_DEMO_LOGGER: cdsp::Heartbeat, from [N(DemoLogger)], to [],
        Rate::Periodic { period_us: HEARTBEAT_PERIOD }, Stream, Session, recorded: true;
    "Health of the trainer."
    HEARTBEAT_TRAINER: cdsp::Heartbeat, from [N(Trainer)], to [],
        Rate::Periodic { period_us: HEARTBEAT_PERIOD }, Stream, Session, recorded: true;
    "Health of the generator."
    HEARTBEAT_POSE_GENERATOR: cdsp::Heartbeat, from [N(PoseGenerator)], to [],
        Rate::Periodic { period_us: HEARTBEAT_PERIOD }, Stream, Session, recorded: true;
    "Health and progress of the demonstrator (`cdsp lab --realtime` shows it)."
    HEARTBEAT_DEMONSTRATOR: cdsp::Heartbeat, from [N(Demonstrator)], to [Party::Supervisor],
        Rate::Periodic { period_us: HEARTBEAT_PERIOD }, Stream, Session, recorded: true;
    "Health of the session recorder."
    HEARTBEAT_SESSION_RECORDER: cdsp::Heartbeat, from [N(SessionRecorder)], to [],
        Rate::Periodic { period_us: HEARTBEAT_PERIOD }, Stream, Session, recorded: false;
    "Settings of the driver, for a replay."
    CONFIG_BAXTER_DRIVER: cdsp::NodeConfig, from [N(BaxterDriver)], to [],
        Rate::AtStart, Reliable, Session, recorded: true;
    "Settings of the demo logger."
    CONFIG_DEMO_LOGGER: cdsp::NodeConfig, from [N(DemoLogger)], to [],
        Rate::AtStart, Reliable, Session, recorded: true;
    "Settings of the trainer."
    CONFIG_TRAINER: cdsp::NodeConfig, from [N(Trainer)], to [],
        Rate::AtStart, Reliable, Session, recorded: true;
    "Settings of the generator."
    CONFIG_POSE_GENERATOR: cdsp::NodeConfig, from [N(PoseGenerator)], to [],
        Rate::AtStart, Reliable, Session, recorded: true;
    "Settings of the demonstrator (the session's tasks, demos, trials, seed)."
    CONFIG_DEMONSTRATOR: cdsp::NodeConfig, from [N(Demonstrator)], to [],
        Rate::AtStart, Reliable, Session, recorded: true;
    "Settings of the session recorder."
    CONFIG_SESSION_RECORDER: cdsp::NodeConfig, from [N(SessionRecorder)], to [],
        Rate::AtStart, Reliable, Session, recorded: false;
    "The lockstep world clock, with the per-channel message counts of the session so far."
    SIM_CLOCK: cdsp::SimClock, from [Party::Master], to [Party::Followers],
        Rate::While { period_us: STATE_PERIOD, while_: "a lockstep session runs" }, Reliable, Session,
        recorded: false;
    "Lockstep acknowledgements of a tick (with how many messages the follower published)."
    SIM_ACK: cdsp::SimAck, from [Party::Followers], to [Party::Master],
        Rate::While { period_us: STATE_PERIOD, while_: "a lockstep session runs" }, Reliable, Acks,
        recorded: false;
    "Lockstep: a request for lost messages (a follower's for a channel's range, the master's for
    every follower's outputs of a tick). Only on lossy links."
    SIM_NACK: cdsp::SimNack, from [Party::Master, Party::Followers], to [Party::Master, Party::Followers],
        Rate::Event { when: "a tick lacks messages for 20 ms" }, Stream, Session, recorded: false;
    "Lockstep: lost messages re-sent by their publisher, with their numbers on their channel."
    SIM_REPAIR: cdsp::SimRepair, from [Party::Master, Party::Followers], to [Party::Master, Party::Followers],
        Rate::Event { when: "a request for lost messages" }, Stream, Session, recorded: false;
    "Live sessions: a node acknowledges a copy of a reliable message (its channel and the hash of
    its bytes); the publisher re-sends until every subscriber has."
    DELIVERY_ACK: cdsp::DeliveryAck, from [Party::LiveNodes], to [Party::LiveNodes],
        Rate::Event { when: "a reliable message arrives (live sessions)" }, Stream, Session,
        recorded: false;
    "`cdsp lab`'s probe, repeated until `lcm-logger` records. In LCM's reserved `LCM_` namespace:
    how many are recorded depends on start-up timing, and `cdsp log diff` leaves LCM's channels
    out by rule."
    LCM_LOGGER_PROBE: cdsp::Heartbeat, from [Party::Supervisor], to [Party::LcmLogger],
        Rate::Event { when: "cdsp lab starts, until lcm-logger records" }, Stream, Session, recorded: false;
    "This build's message definitions (`lcmtypes::catalog`): published once by `cdsp lab` before
    any node starts, written first by the session recorder, so a log decodes itself."
    CDSP_TYPE_CATALOG: cdsp::TypeCatalog, from [Party::Supervisor, N(SessionRecorder)], to [Party::LcmLogger],
        Rate::AtStart, Reliable, Session, recorded: false;
}

/// A command older than this when the driver's turn comes is dropped (half the driver's 0.2 s
/// command timeout: by then a newer one is due, or the arm holds anyway).
pub const COMMAND_MAX_AGE_US: i64 = 100_000;
/// Messages of one reliable channel waiting in a live node's inbox, at most …
pub const QUEUE_MAX: usize = 256;
/// … and bytes (a demonstration of 12,000 samples is about 1.6 MB).
pub const QUEUE_MAX_BYTES: usize = 64 << 20;

/// How a live node queues channel `name` ([`crate::runtime::receive`]): a stream latest-wins,
/// the streams the driver obeys (commands) also dropped when older than
/// [`COMMAND_MAX_AGE_US`]; a reliable channel (and any channel not in the registry) a FIFO of the
/// newest [`QUEUE_MAX`] messages within [`QUEUE_MAX_BYTES`].
pub fn inbox_policy(name: &str) -> InboxPolicy {
    match find(name) {
        Some(c) if c.delivery == Delivery::Stream => {
            let command = c.subscribers.contains(&N(BaxterDriver));
            InboxPolicy::Latest { max_age_us: command.then_some(COMMAND_MAX_AGE_US) }
        }
        _ => InboxPolicy::Queue { max: QUEUE_MAX, max_bytes: QUEUE_MAX_BYTES },
    }
}

/// How `node`'s live executor acknowledges and re-sends ([`crate::runtime::delivery`]): each
/// reliable channel it publishes must be acknowledged by its subscribers among `session` (the
/// nodes that run), and it acknowledges each reliable channel the registry has it subscribe to.
/// The session recorder takes every channel and acknowledges none (nobody waits for it), but
/// de-duplicates the reliable ones, so that its log holds each message once.
pub fn delivery_options(node: LabNode, session: &[LabNode]) -> DeliveryOptions {
    let mut d = DeliveryOptions::new(node.name());
    for c in CHANNELS.iter().filter(|c| c.delivery == Delivery::Reliable && c.bus == Bus::Session) {
        if c.publishers.contains(&N(node)) {
            let by: Vec<&str> = c
                .subscribers
                .iter()
                .filter_map(|p| match p {
                    N(n) if session.contains(n) && *n != node => Some(n.name()),
                    _ => None,
                })
                .collect();
            d = d.must_hear(c.name, &by);
        }
        if c.subscribers.contains(&N(node)) {
            d = d.acknowledge(c.name);
        } else if node == SessionRecorder && c.recorded {
            d = d.deduplicate(c.name);
        }
    }
    d
}

/// The registry row of channel `name`.
pub fn find(name: &str) -> Option<&'static ChannelInfo> {
    CHANNELS.iter().find(|c| c.name == name)
}

/// The channels `node` subscribes to: the rows that list it, and for the session recorder every
/// recorded channel.
pub fn subscriptions_of(node: LabNode) -> Vec<String> {
    if node == SessionRecorder {
        return recorded_channels();
    }
    CHANNELS.iter().filter(|c| c.subscribers.contains(&N(node))).map(|c| c.name.to_owned()).collect()
}

/// The channels `node` publishes.
pub fn publications_of(node: LabNode) -> Vec<String> {
    CHANNELS.iter().filter(|c| c.publishers.contains(&N(node))).map(|c| c.name.to_owned()).collect()
}

/// What the session recorder writes: every recorded channel, in registry order.
pub fn recorded_channels() -> Vec<String> {
    CHANNELS.iter().filter(|c| c.recorded).map(|c| c.name.to_owned()).collect()
}

/// The heartbeat channel of `node` in the registry (the runtime names it
/// [`heartbeat_channel`]; a test checks they agree).
pub fn heartbeat_of(node: LabNode) -> String {
    heartbeat_channel(node.name())
}

/// The configuration channel of `node` ([`config_channel`]).
pub fn config_of(node: LabNode) -> String {
    config_channel(node.name())
}

fn parties(p: &[Party]) -> String {
    if p.is_empty() {
        return "–".into();
    }
    p.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(", ")
}

/// The registry as a Markdown table (the [`crate::lab`] docs carry it; a test checks they agree).
pub fn markdown_table() -> String {
    let mut s = String::from("| channel | type | from | to | rate | delivery |\n|---|---|---|---|---|---|\n");
    for c in CHANNELS {
        let bus = if c.bus == Bus::Acks { " (ack URL)" } else { "" };
        let delivery = match c.delivery {
            Delivery::Reliable => "reliable",
            Delivery::Stream => "stream",
        };
        s += &format!(
            "| `{}`{bus} | {} | {} | {} | {} | {delivery} |\n",
            c.name,
            c.type_name.trim_start_matches("cdsp."),
            parties(c.publishers),
            parties(c.subscribers),
            c.rate
        );
    }
    s
}

/// The registry as JSON (`cdsp lcm channels --json`): one object per channel.
pub fn to_json() -> serde_json::Value {
    serde_json::Value::Array(
        CHANNELS
            .iter()
            .map(|c| {
                serde_json::json!({
                    "name": c.name,
                    "type": c.type_name,
                    "fingerprint": format!("0x{:016x}", c.fingerprint),
                    "publishers": c.publishers.iter().map(|p| p.to_string()).collect::<Vec<_>>(),
                    "subscribers": c.subscribers.iter().map(|p| p.to_string()).collect::<Vec<_>>(),
                    "rate": c.rate,
                    "rate_text": c.rate.to_string(),
                    "delivery": c.delivery,
                    "bus": c.bus,
                    "recorded": c.recorded,
                    "about": c.about,
                })
            })
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;

    #[test]
    fn names_are_unique_and_valid_lcm_channels() {
        let names: BTreeSet<_> = CHANNELS.iter().map(|c| c.name).collect();
        assert_eq!(names.len(), CHANNELS.len());
        for c in CHANNELS {
            crate::lcm::check_channel(c.name).unwrap();
            assert!(!c.publishers.is_empty(), "{}: no publisher", c.name);
        }
    }

    #[test]
    fn streams_are_latest_wins_and_the_drivers_commands_age() {
        let cmd = InboxPolicy::Latest { max_age_us: Some(COMMAND_MAX_AGE_US) };
        for c in ["POSE_COMMAND", "JOINT_COMMAND", "TEACH_GUIDE"] {
            assert_eq!(inbox_policy(c), cmd, "{c}");
        }
        assert_eq!(inbox_policy("JOINT_STATE"), InboxPolicy::Latest { max_age_us: None });
        let q = InboxPolicy::Queue { max: QUEUE_MAX, max_bytes: QUEUE_MAX_BYTES };
        for c in ["TRAIN_REQUEST", "DEMONSTRATION", "PERTURB", "SESSION_END", "NOT_IN_THE_REGISTRY"] {
            assert_eq!(inbox_policy(c), q, "{c}");
        }
    }

    #[test]
    fn every_data_channel_has_one_publisher() {
        // The lockstep ordering within a tick relies on it (arrival order = the publisher's); the
        // operator's emergency stop comes from outside the session's nodes.
        for c in CHANNELS.iter().filter(|c| c.recorded) {
            assert!(
                matches!(c.publishers, [Party::Node(_) | Party::Operator]),
                "{}: {:?}",
                c.name,
                c.publishers
            );
        }
    }

    #[test]
    fn heartbeat_and_config_channels_are_the_runtimes() {
        for n in LabNode::ALL {
            let hb = find(&heartbeat_of(n)).unwrap_or_else(|| panic!("{n}: no heartbeat channel"));
            assert_eq!((hb.type_name, hb.publishers), (cdsp::Heartbeat::TYPE_NAME, &[N(n)][..]));
            let cf = find(&config_of(n)).unwrap_or_else(|| panic!("{n}: no config channel"));
            assert_eq!((cf.type_name, cf.publishers), (cdsp::NodeConfig::TYPE_NAME, &[N(n)][..]));
        }
        use crate::runtime::lockstep::{SIM_ACK_CHANNEL, SIM_CLOCK_CHANNEL};
        assert_eq!(SIM_CLOCK.name(), SIM_CLOCK_CHANNEL);
        assert_eq!(SIM_ACK.name(), SIM_ACK_CHANNEL);
    }

    #[test]
    fn the_recorder_takes_every_recorded_channel_but_its_own() {
        let rec = subscriptions_of(SessionRecorder);
        assert!(rec.contains(&"POSE_MODEL".to_string()) && rec.contains(&"CONFIG_TRAINER".to_string()));
        for own in publications_of(SessionRecorder) {
            assert!(!rec.contains(&own), "{own}");
        }
        assert!(!rec.contains(&"SIM_CLOCK".to_string()));
    }

    #[test]
    fn live_delivery_follows_the_reliable_rows() {
        let all = LabNode::ALL;
        let d = delivery_options(DemoLogger, &all);
        assert_eq!(d.ackers["DEMONSTRATION"].iter().collect::<Vec<_>>(), ["demonstrator", "trainer"]);
        assert!(d.acks.contains("DEMO_CONTROL") && !d.acks.contains("JOINT_STATE"));
        assert!(!d.ackers.contains_key("CONFIG_DEMO_LOGGER"), "nobody subscribes to configurations");
        let g = delivery_options(PoseGenerator, &all);
        assert_eq!(g.ackers.keys().collect::<Vec<_>>(), ["PLAN_STATUS"]);
        assert_eq!(g.acks.iter().collect::<Vec<_>>(), ["PLAN_REQUEST", "POSE_MODEL"]);
        // A session without the demonstrator: nobody must hear its channels.
        let t = delivery_options(Trainer, &[Trainer, DemoLogger]);
        assert!(t.ackers.is_empty(), "{:?}", t.ackers);
        let r = delivery_options(SessionRecorder, &all);
        assert!(r.acks.is_empty() && r.ackers.is_empty(), "the recorder acknowledges nothing: {r:?}");
        assert!(r.quiet.contains("DEMONSTRATION") && !r.quiet.contains("JOINT_STATE"), "{r:?}");
        // The driver acknowledges what it must obey once (pushes, emergency stops).
        let b = delivery_options(BaxterDriver, &all);
        assert!(b.acks.contains("E_STOP") && b.acks.contains("PERTURB"));
    }

    #[test]
    fn the_lab_docs_carry_the_registry_table() {
        let docs: String = include_str!("mod.rs")
            .lines()
            .filter_map(|l| l.strip_prefix("//! ").or_else(|| l.strip_prefix("//!")))
            .map(|l| format!("{l}\n"))
            .collect();
        let table = markdown_table();
        assert!(
            docs.contains(&table),
            "the channel table in nodes/src/lab/mod.rs is out of date; replace it with:\n{table}"
        );
    }
}
