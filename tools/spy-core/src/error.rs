//! Why a udpm datagram was refused. Every refusal is counted against its sender; none stops the spy.

/// A datagram that is not a well-formed LCM udpm packet (LC02 short message or LC03 fragment).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DatagramError {
    #[error("datagram of {len} bytes is shorter than its {needed}-byte header")]
    TooShort { len: usize, needed: usize },
    #[error("magic 0x{0:08x} is neither LC02 (0x4c433032) nor LC03 (0x4c433033): not an LCM datagram")]
    BadMagic(u32),
    #[error("channel name is not NUL-terminated within {max} bytes")]
    NoChannelEnd { max: usize },
    #[error("empty channel name")]
    EmptyChannel,
    #[error("fragment {index} of a message of {count} fragments")]
    FragmentIndex { index: u16, count: u16 },
    #[error("fragment at offset {offset} with {len} bytes runs past the message size {size}")]
    FragmentOutOfBounds { offset: u32, len: usize, size: u32 },
    #[error("message size {size} is over LCM's maximum of 268435456 bytes (2^28)")]
    MessageTooLarge { size: u32 },
    #[error("fragment {index} of message {seq} disagrees with the earlier fragments ({what})")]
    FragmentMismatch { seq: u32, index: u16, what: &'static str },
    #[error("fragments of message {seq} do not tile its {size} bytes")]
    FragmentsDoNotTile { seq: u32, size: u32 },
}
