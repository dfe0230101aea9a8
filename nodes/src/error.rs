//! The one error type of the `nodes` crate: [`NodeError`].
//!
//! Every failure a node, an executor or the session spec can report is a variant that names the
//! input (a channel, a field, a file, a spec key) and says what was wrong with it. Handlers return
//! `Result<(), NodeError>`; the node host counts an `Err`, keeps its text for the heartbeat's
//! status and keeps the node running (a malformed message is never a crash). Binaries wrap it in
//! `anyhow` at their edge.
//!
//! ```
//! use nodes::lab::registry::POSE_COMMAND;
//! use nodes::NodeError;
//! let err = POSE_COMMAND.decode(b"garbage").unwrap_err();
//! assert!(matches!(err, NodeError::Decode { ref channel, .. } if channel == "POSE_COMMAND"));
//! assert!(err.to_string().starts_with("POSE_COMMAND: cannot decode"));
//! ```

use std::path::PathBuf;

/// Errors of the node runtime, the lab's nodes and the session spec.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// A received message is not the type its channel carries (or is corrupt).
    #[error("{channel}: cannot decode the message: {source}")]
    Decode {
        channel: String,
        #[source]
        source: Box<lcmtypes::DecodeError>,
    },
    /// A message arrived on a channel the node has no input for (a subscription bug).
    #[error("{channel}: the node has no input for this channel")]
    UnexpectedChannel { channel: String },
    /// A message the node built cannot be encoded (an array length that disagrees with its
    /// count member, a NUL in a string, over 2^28 bytes). Nothing was published.
    #[error("{channel}: cannot encode the {type_name}, not published: {source}")]
    Encode {
        channel: String,
        type_name: &'static str,
        #[source]
        source: Box<lcmtypes::EncodeError>,
    },
    /// The input was understood but refused: `input` names it, `reason` says why and what
    /// would be accepted.
    #[error("{input}: {reason}")]
    Rejected { input: String, reason: String },
    /// A task, arm or node name that is not a name ([`crate::names`]): it never reaches a path.
    #[error("{kind} {name}: {problem}")]
    BadName { kind: &'static str, name: String, problem: String },
    /// A command for another arm than the one this node runs.
    #[error("{input} for arm {got:?}, but this {node} runs the {ours} arm")]
    WrongArm { input: &'static str, got: String, node: &'static str, ours: &'static str },
    /// A pose command no joint angles reach (the driver holds its position).
    #[error("pose command unreachable, holding: {0}")]
    Unreachable(#[source] Box<robot::RobotError>),
    /// The robot model, IK or emulator refused an input.
    #[error(transparent)]
    Robot(Box<robot::RobotError>),
    /// Training or a model check failed.
    #[error(transparent)]
    Learner(#[from] learner::LearnerError),
    /// A file the node asked the executor to persist could not be written.
    #[error("{}: not persisted: {source}", path.display())]
    Persist {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A persisted file could not be read back (a dataset at start): unreadable, not JSON, or
    /// not the message it should hold.
    #[error("{}: {source}", path.display())]
    Load {
        path: PathBuf,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The LCM transport failed.
    #[error(transparent)]
    Lcm(#[from] crate::lcm::LcmError),
    /// The lockstep protocol gave up (a silent follower, lost datagrams).
    #[error(transparent)]
    Lockstep(#[from] crate::runtime::lockstep::LockstepError),
    /// A session spec is malformed or inconsistent.
    #[error(transparent)]
    Spec(#[from] crate::lab::spec::SpecError),
}

// The large sources are boxed so that every `Result<_, NodeError>` stays small.
impl From<robot::RobotError> for NodeError {
    fn from(e: robot::RobotError) -> Self {
        Self::Robot(Box::new(e))
    }
}

impl NodeError {
    /// A refused input: `input` names it, `reason` says why.
    pub fn rejected(input: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Rejected { input: input.into(), reason: reason.into() }
    }

    /// Whether this is a message that could not be turned into a node input (counted as
    /// undecodable rather than as a handler error).
    pub fn is_undecodable(&self) -> bool {
        matches!(self, Self::Decode { .. } | Self::UnexpectedChannel { .. })
    }
}
