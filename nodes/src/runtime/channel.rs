//! Typed channels and typed node inputs.
//!
//! A [`Channel<M>`] is a channel name bound to the one message type it carries: nodes publish
//! with `ctx.publish(&CHANNEL, &msg)` and receive decoded messages, never bytes. A node's
//! [`Input`] is usually an enum with one variant per subscribed channel, written with
//! [`node_input!`](crate::node_input), which also lists the node's subscriptions. The host
//! decodes every message before the node sees it; a message that does not decode is counted
//! (`undecodable` in the node's stats and heartbeat) and never reaches the handler.
//!
//! ```
//! use lcmtypes::{cdsp, LcmMessage};
//! use nodes::runtime::{Channel, Input};
//! const TICKS: Channel<cdsp::SimClock> = Channel::new("TICKS");
//! nodes::node_input! {
//!     /// What the example node receives.
//!     pub enum Example {
//!         Tick(cdsp::SimClock) = TICKS,
//!     }
//! }
//! assert_eq!(Example::channels(), vec!["TICKS".to_string()]);
//! let bytes = TICKS.encode(&cdsp::SimClock::new(5, 1)).unwrap();
//! assert!(matches!(Example::decode("TICKS", &bytes), Ok(Example::Tick(c)) if c.utime == 5));
//! assert!(Example::decode("TICKS", b"junk").unwrap_err().is_undecodable());
//! ```

use crate::NodeError;
use lcmtypes::LcmMessage;
use std::marker::PhantomData;

/// A channel and the message type it carries.
pub struct Channel<M> {
    name: &'static str,
    _type: PhantomData<fn() -> M>,
}

// Not derived: the derives would require `M: Clone`/`Copy`.
impl<M> Clone for Channel<M> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<M> Copy for Channel<M> {}

impl<M> std::fmt::Debug for Channel<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Channel({})", self.name)
    }
}

impl<M: LcmMessage> Channel<M> {
    /// The channel `name`, carrying `M`.
    pub const fn new(name: &'static str) -> Self {
        Self { name, _type: PhantomData }
    }
    /// The channel name.
    pub const fn name(&self) -> &'static str {
        self.name
    }
    /// The LCM type name of its messages (`cdsp.joint_state_t`).
    pub fn type_name(&self) -> &'static str {
        M::TYPE_NAME
    }
    /// The fingerprint of its messages.
    pub fn fingerprint(&self) -> u64 {
        M::FINGERPRINT
    }
    /// Decodes a message received on this channel.
    pub fn decode(&self, data: &[u8]) -> Result<M, NodeError> {
        M::decode(data)
            .map_err(|source| NodeError::Decode { channel: self.name.to_owned(), source: Box::new(source) })
    }
    /// Encodes a message for this channel.
    pub fn encode(&self, msg: &M) -> Result<Vec<u8>, NodeError> {
        msg.encode().map_err(|source| NodeError::Encode {
            channel: self.name.to_owned(),
            type_name: M::TYPE_NAME,
            source: Box::new(source),
        })
    }
}

/// What a node receives: one decoded message and the channel it came on.
pub trait Input: Sized {
    /// The channels this input decodes (a node's subscriptions by default).
    fn channels() -> Vec<String>;
    /// Decodes a message of `channel`. A [`NodeError::Decode`] or
    /// [`NodeError::UnexpectedChannel`] is counted as undecodable by the host.
    fn decode(channel: &str, data: &[u8]) -> Result<Self, NodeError>;
}

/// Undecoded bytes, for nodes whose job is the bytes themselves (the session recorder) and for
/// tests of the runtime. Such a node lists its channels in [`crate::runtime::Node::subscriptions`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Raw {
    /// The channel.
    pub channel: String,
    /// The payload.
    pub data: Vec<u8>,
}

impl Input for Raw {
    fn channels() -> Vec<String> {
        Vec::new()
    }
    fn decode(channel: &str, data: &[u8]) -> Result<Self, NodeError> {
        Ok(Self { channel: channel.to_owned(), data: data.to_vec() })
    }
}

/// A message of type `M` on any of the node's subscribed channels (nodes whose channels all
/// carry one type, e.g. the runtime's test nodes).
#[derive(Debug, Clone, PartialEq)]
pub struct Typed<M> {
    /// The channel it came on.
    pub channel: String,
    /// The decoded message.
    pub msg: M,
}

impl<M: LcmMessage> Input for Typed<M> {
    fn channels() -> Vec<String> {
        Vec::new()
    }
    fn decode(channel: &str, data: &[u8]) -> Result<Self, NodeError> {
        let msg = M::decode(data)
            .map_err(|source| NodeError::Decode { channel: channel.to_owned(), source: Box::new(source) })?;
        Ok(Self { channel: channel.to_owned(), msg })
    }
}

/// Declares a node's input enum: one variant per channel, each holding that channel's message
/// type (checked at compile time against the [`Channel`] constant), plus its [`Input`]
/// implementation. See the module docs for an example.
#[macro_export]
macro_rules! node_input {
    (
        $(#[$meta:meta])*
        $vis:vis enum $name:ident {
            $( $(#[$vmeta:meta])* $variant:ident($ty:ty) = $channel:path ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        // Each input is decoded, moved into its handler once and dropped: boxing the large
        // messages (demonstrations, models) would only add an allocation per message.
        #[allow(clippy::large_enum_variant)]
        #[derive(Debug, Clone)]
        $vis enum $name {
            $( $(#[$vmeta])* $variant($ty) ),*
        }

        impl $crate::runtime::Input for $name {
            fn channels() -> Vec<String> {
                vec![$( $channel.name().to_owned() ),*]
            }
            fn decode(channel: &str, data: &[u8]) -> Result<Self, $crate::NodeError> {
                $(
                    if channel == $channel.name() {
                        let msg: $ty = $channel.decode(data)?;
                        return Ok(Self::$variant(msg));
                    }
                )*
                Err($crate::NodeError::UnexpectedChannel { channel: channel.to_owned() })
            }
        }
    };
}
