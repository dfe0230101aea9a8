//! Reassembly of fragmented (LC03) messages, one message in progress per sender, as LCM's own
//! receiver does: a fragment of a new message from a sender abandons that sender's unfinished
//! one (LCM sends a message's fragments back to back under a lock, so an unfinished message
//! whose successor has begun has lost a fragment for good).
//!
//! Fragments may arrive in any order. Memory is bounded by the bytes actually received, never
//! by the size a header claims, and in total by a limit over all senders (the oldest unfinished
//! messages are abandoned first).
//!
//! ```
//! use spy_core::datagram::{craft, parse, Datagram};
//! use spy_core::reassembly::Reassembler;
//! let mut r = Reassembler::new(1 << 20);
//! let payload = vec![7u8; 300];
//! let mut done = None;
//! for d in craft::message_with(4, "BIG", &payload, 100, 100) {
//!     let Datagram::Fragment(f) = parse(&d).unwrap() else { unreachable!() };
//!     done = r.push(&"sender", f).unwrap().complete.or(done);
//! }
//! let m = done.unwrap();
//! assert_eq!((m.seq, m.channel.as_str(), m.payload), (4, "BIG", payload));
//! ```

use crate::datagram::Fragment;
use crate::error::DatagramError;
use std::collections::BTreeMap;

/// A whole message, from one datagram or reassembled.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Message {
    pub seq: u32,
    pub channel: String,
    pub payload: Vec<u8>,
}

/// What one fragment did.
#[derive(Debug, Default, PartialEq, Eq)]
pub struct Step {
    /// The message this fragment completed.
    pub complete: Option<Message>,
    /// Unfinished messages given up because of this fragment (its sender began a new message,
    /// or the memory bound was reached).
    pub abandoned: u32,
}

struct Partial {
    seq: u32,
    size: u32,
    count: u16,
    channel: Option<String>,
    /// fragment number → (offset, data)
    pieces: BTreeMap<u16, (u32, Vec<u8>)>,
    bytes: usize,
    /// Arrival order of its first fragment, for evicting the oldest.
    started: u64,
}

/// Unfinished messages per sender `S` (an address, or anything ordered).
pub struct Reassembler<S> {
    partial: BTreeMap<S, Partial>,
    pending_bytes: usize,
    limit_bytes: usize,
    arrivals: u64,
}

impl<S: Ord + Clone> Reassembler<S> {
    /// At most `limit_bytes` of fragment data held over all unfinished messages.
    pub fn new(limit_bytes: usize) -> Self {
        Self { partial: BTreeMap::new(), pending_bytes: 0, limit_bytes, arrivals: 0 }
    }

    /// Bytes held for unfinished messages.
    pub fn pending_bytes(&self) -> usize {
        self.pending_bytes
    }

    /// Unfinished messages held.
    pub fn pending_messages(&self) -> usize {
        self.partial.len()
    }

    fn remove(&mut self, sender: &S) -> Option<Partial> {
        let p = self.partial.remove(sender)?;
        self.pending_bytes -= p.bytes;
        Some(p)
    }

    /// Adds one fragment from `sender`. A fragment that contradicts its message's earlier
    /// fragments (size or count) is refused and the message kept; one that repeats an earlier
    /// fragment number is ignored.
    pub fn push(&mut self, sender: &S, f: Fragment<'_>) -> Result<Step, DatagramError> {
        let mut step = Step::default();
        if self.partial.get(sender).is_some_and(|p| p.seq != f.seq) {
            self.remove(sender);
            step.abandoned += 1;
        }
        self.arrivals += 1;
        let started = self.arrivals;
        let p = self.partial.entry(sender.clone()).or_insert_with(|| Partial {
            seq: f.seq,
            size: f.size,
            count: f.count,
            channel: None,
            pieces: BTreeMap::new(),
            bytes: 0,
            started,
        });
        if p.size != f.size {
            return Err(DatagramError::FragmentMismatch { seq: f.seq, index: f.index, what: "message size" });
        }
        if p.count != f.count {
            return Err(DatagramError::FragmentMismatch {
                seq: f.seq,
                index: f.index,
                what: "fragment count",
            });
        }
        if p.pieces.contains_key(&f.index) {
            return Ok(step);
        }
        if let Some(c) = f.channel {
            p.channel = Some(c.into_owned());
        }
        p.pieces.insert(f.index, (f.offset, f.data.to_vec()));
        p.bytes += f.data.len();
        self.pending_bytes += f.data.len();
        let complete = p.pieces.len() == p.count as usize;
        if complete {
            let p = self.remove(sender).expect("just inserted");
            step.complete = Some(assemble(p)?);
        } else {
            step.abandoned += self.evict_over_limit(sender);
        }
        Ok(step)
    }

    /// Abandons the oldest unfinished messages (the current sender's last) until the held bytes
    /// are within the limit.
    fn evict_over_limit(&mut self, current: &S) -> u32 {
        let mut n = 0;
        while self.pending_bytes > self.limit_bytes {
            let oldest = self
                .partial
                .iter()
                .filter(|(s, _)| *s != current)
                .min_by_key(|(_, p)| p.started)
                .map(|(s, _)| s.clone())
                .unwrap_or_else(|| current.clone());
            self.remove(&oldest);
            n += 1;
        }
        n
    }
}

fn assemble(p: Partial) -> Result<Message, DatagramError> {
    let bad = DatagramError::FragmentsDoNotTile { seq: p.seq, size: p.size };
    let mut pieces: Vec<(u32, Vec<u8>)> = p.pieces.into_values().collect();
    pieces.sort_by_key(|(offset, _)| *offset);
    let mut payload = Vec::with_capacity(p.bytes);
    for (offset, data) in pieces {
        if offset as usize != payload.len() {
            return Err(bad);
        }
        payload.extend(data);
    }
    if payload.len() != p.size as usize {
        return Err(bad);
    }
    let channel = p.channel.ok_or(bad)?;
    Ok(Message { seq: p.seq, channel, payload })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::datagram::{craft, parse, Datagram};

    fn frags(seq: u32, payload: &[u8]) -> Vec<Vec<u8>> {
        craft::message_with(seq, "BIG", payload, 100, 100)
    }

    fn push(r: &mut Reassembler<u8>, s: u8, d: &[u8]) -> Result<Step, DatagramError> {
        let Datagram::Fragment(f) = parse(d).unwrap() else { panic!("fragment expected") };
        r.push(&s, f)
    }

    fn payload(n: usize) -> Vec<u8> {
        (0..n).map(|i| (i * 7 % 251) as u8).collect()
    }

    #[test]
    fn out_of_order_and_repeated_fragments_reassemble_once() {
        let p = payload(450);
        let ds = frags(3, &p);
        assert_eq!(ds.len(), 5);
        let mut r = Reassembler::new(1 << 20);
        let mut done = vec![];
        for i in [4, 2, 2, 0, 3, 1] {
            let s = push(&mut r, 1, &ds[i]).unwrap();
            assert_eq!(s.abandoned, 0);
            done.extend(s.complete);
        }
        assert_eq!(done, vec![Message { seq: 3, channel: "BIG".into(), payload: p }]);
        assert_eq!((r.pending_bytes(), r.pending_messages()), (0, 0));
    }

    #[test]
    fn senders_are_reassembled_apart() {
        let (a, b) = (frags(1, &payload(250)), frags(1, &payload(300)));
        let mut r = Reassembler::new(1 << 20);
        let mut done = vec![];
        for i in 0..4 {
            if let Some(d) = a.get(i) {
                done.extend(push(&mut r, 1, d).unwrap().complete.map(|m| (1, m.payload.len())));
            }
            done.extend(push(&mut r, 2, &b[i]).unwrap().complete.map(|m| (2, m.payload.len())));
        }
        assert_eq!(done, vec![(1, 250), (2, 300)]);
    }

    #[test]
    fn a_new_message_abandons_the_unfinished_one() {
        let (a, b) = (frags(1, &payload(250)), frags(2, &payload(250)));
        let mut r = Reassembler::new(1 << 20);
        push(&mut r, 1, &a[0]).unwrap();
        push(&mut r, 1, &a[1]).unwrap(); // a[2] is lost
        let s = push(&mut r, 1, &b[0]).unwrap();
        assert_eq!(s, Step { complete: None, abandoned: 1 });
        push(&mut r, 1, &b[1]).unwrap();
        let m = push(&mut r, 1, &b[2]).unwrap().complete.unwrap();
        assert_eq!(m.seq, 2);
    }

    #[test]
    fn contradicting_fragments_are_refused_and_the_message_kept() {
        let a = frags(1, &payload(250));
        let mut r = Reassembler::new(1 << 20);
        push(&mut r, 1, &a[0]).unwrap();
        let mut other = frags(1, &payload(350))[1].clone(); // same seq, other size
        assert!(matches!(
            push(&mut r, 1, &other).unwrap_err(),
            DatagramError::FragmentMismatch { what: "message size", .. }
        ));
        other = a[1].clone();
        other[18..20].copy_from_slice(&9u16.to_be_bytes());
        assert!(matches!(
            push(&mut r, 1, &other).unwrap_err(),
            DatagramError::FragmentMismatch { what: "fragment count", .. }
        ));
        push(&mut r, 1, &a[1]).unwrap();
        assert!(push(&mut r, 1, &a[2]).unwrap().complete.is_some());
    }

    #[test]
    fn fragments_that_leave_a_hole_are_refused() {
        let mut a = frags(1, &payload(250));
        a[2][12..16].copy_from_slice(&200u32.to_be_bytes()); // 196..200 never written
        a[2].truncate(20 + 50);
        let mut r = Reassembler::new(1 << 20);
        push(&mut r, 1, &a[0]).unwrap();
        push(&mut r, 1, &a[1]).unwrap();
        assert_eq!(
            push(&mut r, 1, &a[2]).unwrap_err(),
            DatagramError::FragmentsDoNotTile { seq: 1, size: 250 }
        );
        assert_eq!(r.pending_messages(), 0);
    }

    #[test]
    fn memory_is_bounded_by_abandoning_the_oldest() {
        let mut r = Reassembler::new(250);
        let mut abandoned = 0;
        for s in 0..4u8 {
            let a = frags(s as u32, &payload(400));
            abandoned += push(&mut r, s, &a[0]).unwrap().abandoned;
            abandoned += push(&mut r, s, &a[1]).unwrap().abandoned;
            assert!(r.pending_bytes() <= 250, "{}", r.pending_bytes());
        }
        // 196 bytes held per sender: each newer sender pushes the older one out.
        assert_eq!((abandoned, r.pending_messages()), (3, 1));
        // A claimed size costs nothing until its bytes arrive.
        let mut huge = frags(9, &payload(250))[1].clone();
        huge[8..12].copy_from_slice(&(1u32 << 28).to_be_bytes());
        let mut r = Reassembler::new(1 << 20);
        push(&mut r, 1, &huge).unwrap();
        assert_eq!(r.pending_bytes(), 100);
    }
}
