//! The two kinds of LCM udpm datagram, parsed without copying.
//!
//! A short message (`LC02`) is one datagram: magic, sequence number, channel, NUL, payload. A
//! message too large for one datagram goes as fragments (`LC03`): magic, sequence number,
//! message size, fragment offset, fragment number, fragment count, then (first fragment only)
//! channel and NUL, then that fragment's share of the payload. All integers are big-endian. The
//! sequence number counts every message one LCM instance publishes, over all channels, and every
//! fragment of a message carries the message's number.
//!
//! ```
//! use spy_core::datagram::{parse, Datagram};
//! let mut d = b"LC02".to_vec();
//! d.extend(7u32.to_be_bytes());
//! d.extend(b"PING\0hello");
//! match parse(&d).unwrap() {
//!     Datagram::Short { seq, channel, payload } => {
//!         assert_eq!((seq, channel.as_ref(), payload), (7, "PING", &b"hello"[..]));
//!     }
//!     _ => unreachable!(),
//! }
//! ```

use crate::error::DatagramError;
use std::borrow::Cow;

/// "LC02" in ASCII: a whole message in one datagram.
pub const MAGIC_SHORT: u32 = 0x4c43_3032;
/// "LC03" in ASCII: one fragment of a larger message.
pub const MAGIC_FRAGMENT: u32 = 0x4c43_3033;
/// LCM's longest channel name.
pub const MAX_CHANNEL_LEN: usize = 63;
/// LCM's largest message (2^28 bytes).
pub const MAX_MESSAGE_SIZE: u32 = 1 << 28;

const SHORT_HEADER: usize = 8;
const FRAGMENT_HEADER: usize = 20;

/// One parsed datagram, borrowing from the received bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Datagram<'a> {
    /// A whole message.
    Short { seq: u32, channel: Cow<'a, str>, payload: &'a [u8] },
    /// One fragment of a message of `size` payload bytes in `count` fragments.
    Fragment(Fragment<'a>),
}

/// One LC03 fragment.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Fragment<'a> {
    pub seq: u32,
    /// Payload size of the whole message (channel name not included).
    pub size: u32,
    /// Where this fragment's data goes in the payload.
    pub offset: u32,
    pub index: u16,
    pub count: u16,
    /// Only the first fragment carries the channel.
    pub channel: Option<Cow<'a, str>>,
    pub data: &'a [u8],
}

fn be32(b: &[u8], at: usize) -> u32 {
    u32::from_be_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn be16(b: &[u8], at: usize) -> u16 {
    u16::from_be_bytes([b[at], b[at + 1]])
}

/// The channel name at the start of `rest` and what follows its NUL. A name that is not UTF-8
/// is shown with replacement characters rather than refused: its message still counts.
fn channel(rest: &[u8]) -> Result<(Cow<'_, str>, &[u8]), DatagramError> {
    let limit = rest.len().min(MAX_CHANNEL_LEN + 1);
    let nul = rest[..limit]
        .iter()
        .position(|&c| c == 0)
        .ok_or(DatagramError::NoChannelEnd { max: MAX_CHANNEL_LEN })?;
    if nul == 0 {
        return Err(DatagramError::EmptyChannel);
    }
    Ok((String::from_utf8_lossy(&rest[..nul]), &rest[nul + 1..]))
}

/// Parses one datagram as LCM's udpm provider sends it.
pub fn parse(buf: &[u8]) -> Result<Datagram<'_>, DatagramError> {
    if buf.len() < 4 {
        return Err(DatagramError::TooShort { len: buf.len(), needed: SHORT_HEADER });
    }
    match be32(buf, 0) {
        MAGIC_SHORT => {
            if buf.len() < SHORT_HEADER {
                return Err(DatagramError::TooShort { len: buf.len(), needed: SHORT_HEADER });
            }
            let (channel, payload) = channel(&buf[SHORT_HEADER..])?;
            Ok(Datagram::Short { seq: be32(buf, 4), channel, payload })
        }
        MAGIC_FRAGMENT => {
            if buf.len() < FRAGMENT_HEADER {
                return Err(DatagramError::TooShort { len: buf.len(), needed: FRAGMENT_HEADER });
            }
            let (seq, size, offset) = (be32(buf, 4), be32(buf, 8), be32(buf, 12));
            let (index, count) = (be16(buf, 16), be16(buf, 18));
            if size > MAX_MESSAGE_SIZE {
                return Err(DatagramError::MessageTooLarge { size });
            }
            if index >= count {
                return Err(DatagramError::FragmentIndex { index, count });
            }
            let rest = &buf[FRAGMENT_HEADER..];
            let (channel, data) = if index == 0 {
                let (c, d) = channel(rest)?;
                (Some(c), d)
            } else {
                (None, rest)
            };
            if offset as u64 + data.len() as u64 > size as u64 {
                return Err(DatagramError::FragmentOutOfBounds { offset, len: data.len(), size });
            }
            Ok(Datagram::Fragment(Fragment { seq, size, offset, index, count, channel, data }))
        }
        other => Err(DatagramError::BadMagic(other)),
    }
}

/// Encoders of both datagram kinds, as LCM 1.3.1's `lcm_udpm_publish` lays them out: for tests
/// and for crafting traffic (gaps in sequence numbers, broken fragments).
pub mod craft {
    use super::*;

    /// LCM's fragment payload size on Linux.
    pub const FRAGMENT_PAYLOAD: usize = 65487;
    /// The largest `channel + NUL + payload` LCM sends in one datagram on Linux.
    pub const SHORT_MAX: usize = 65499;

    /// One LC02 datagram.
    pub fn short(seq: u32, channel: &str, payload: &[u8]) -> Vec<u8> {
        let mut d = Vec::with_capacity(SHORT_HEADER + channel.len() + 1 + payload.len());
        d.extend(MAGIC_SHORT.to_be_bytes());
        d.extend(seq.to_be_bytes());
        d.extend(channel.as_bytes());
        d.push(0);
        d.extend(payload);
        d
    }

    /// The datagrams LCM 1.3.1 sends for one message on Linux.
    pub fn message(seq: u32, channel: &str, payload: &[u8]) -> Vec<Vec<u8>> {
        message_with(seq, channel, payload, SHORT_MAX, FRAGMENT_PAYLOAD)
    }

    /// One LC02 datagram if `channel + NUL + payload` fits in `short_max` bytes, else LC03
    /// fragments of `fragment` bytes each, the first one carrying the channel within its share.
    pub fn message_with(
        seq: u32,
        channel: &str,
        payload: &[u8],
        short_max: usize,
        fragment: usize,
    ) -> Vec<Vec<u8>> {
        if channel.len() + 1 + payload.len() <= short_max {
            return vec![short(seq, channel, payload)];
        }
        let total = channel.len() + 1 + payload.len();
        let count = total.div_ceil(fragment);
        let mut out = Vec::with_capacity(count);
        let mut offset = 0usize;
        for index in 0..count {
            let mut d = Vec::with_capacity(FRAGMENT_HEADER + fragment);
            d.extend(MAGIC_FRAGMENT.to_be_bytes());
            d.extend(seq.to_be_bytes());
            d.extend((payload.len() as u32).to_be_bytes());
            d.extend((offset as u32).to_be_bytes());
            d.extend((index as u16).to_be_bytes());
            d.extend((count as u16).to_be_bytes());
            let share = if index == 0 {
                d.extend(channel.as_bytes());
                d.push(0);
                fragment - (channel.len() + 1)
            } else {
                fragment
            };
            let end = (offset + share).min(payload.len());
            d.extend(&payload[offset..end]);
            offset = end;
            out.push(d);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::craft::*;
    use super::*;

    #[test]
    fn short_message_round_trips() {
        let d = short(42, "JOINT_STATE", &[1, 2, 3]);
        assert_eq!(
            parse(&d).unwrap(),
            Datagram::Short { seq: 42, channel: "JOINT_STATE".into(), payload: &[1, 2, 3] }
        );
        // An empty payload is a valid message.
        assert!(matches!(parse(&short(0, "X", &[])).unwrap(), Datagram::Short { payload: [], .. }));
    }

    #[test]
    fn fragments_carry_the_channel_once_and_tile_the_payload() {
        let payload: Vec<u8> = (0..250u32).map(|i| i as u8).collect();
        let ds = message_with(9, "BIG", &payload, 100, 100);
        assert_eq!(ds.len(), 3); // 4 + 250 bytes in 100-byte shares
        let mut got = vec![0u8; payload.len()];
        for (i, d) in ds.iter().enumerate() {
            let Datagram::Fragment(f) = parse(d).unwrap() else { panic!("fragment expected") };
            assert_eq!((f.seq, f.size, f.index, f.count), (9, 250, i as u16, 3));
            assert_eq!(f.channel.is_some(), i == 0);
            got[f.offset as usize..f.offset as usize + f.data.len()].copy_from_slice(f.data);
        }
        assert_eq!(got, payload);
    }

    #[test]
    fn bad_datagrams_are_refused_with_a_reason() {
        assert_eq!(parse(b"LC0").unwrap_err(), DatagramError::TooShort { len: 3, needed: 8 });
        assert_eq!(parse(b"LC02\0\0\0").unwrap_err(), DatagramError::TooShort { len: 7, needed: 8 });
        assert_eq!(parse(b"XXXX\0\0\0\0A\0").unwrap_err(), DatagramError::BadMagic(0x5858_5858));
        assert_eq!(parse(b"LC02\0\0\0\x01\0abc").unwrap_err(), DatagramError::EmptyChannel);
        assert!(matches!(parse(b"LC02\0\0\0\x01NOEND").unwrap_err(), DatagramError::NoChannelEnd { .. }));
        let long = short(1, &"C".repeat(64), b"x");
        assert!(matches!(parse(&long).unwrap_err(), DatagramError::NoChannelEnd { .. }));
        let ok63 = short(1, &"C".repeat(63), b"x");
        assert!(parse(&ok63).is_ok());

        let mut f = message_with(1, "BIG", &[0u8; 300], 100, 100);
        // A truncated fragment header.
        assert_eq!(parse(&f[1][..19]).unwrap_err(), DatagramError::TooShort { len: 19, needed: 20 });
        // fragment number not below the count
        f[1][16..18].copy_from_slice(&4u16.to_be_bytes());
        assert_eq!(parse(&f[1]).unwrap_err(), DatagramError::FragmentIndex { index: 4, count: 4 });
        // data beyond the message size
        let mut g = message_with(1, "BIG", &[0u8; 300], 100, 100);
        g[2][12..16].copy_from_slice(&290u32.to_be_bytes());
        assert!(matches!(parse(&g[2]).unwrap_err(), DatagramError::FragmentOutOfBounds { offset: 290, .. }));
        g[2][8..12].copy_from_slice(&(MAX_MESSAGE_SIZE + 1).to_be_bytes());
        assert!(matches!(parse(&g[2]).unwrap_err(), DatagramError::MessageTooLarge { .. }));
    }

    #[test]
    fn a_channel_that_is_not_utf8_is_shown_not_refused() {
        let mut d = b"LC02\0\0\0\x05".to_vec();
        d.extend([b'A', 0xff, 0, 7]);
        let Datagram::Short { channel, payload, .. } = parse(&d).unwrap() else { panic!() };
        assert_eq!((channel.as_ref(), payload), ("A\u{fffd}", &[7u8][..]));
    }
}
