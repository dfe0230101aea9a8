//! Receiving from LCM into a crossbeam channel: on a thread of its own ([`spawn_receiver`], the
//! live executor) or dispatched on the caller's thread ([`subscribe_into`] + [`next_message`],
//! the lockstep executors).

use crate::lcm::{Lcm, LcmError, ReceivedMessage};
use crate::runtime::Outgoing;
use crossbeam_channel::Receiver;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A receive thread (see [`spawn_receiver`]): its result is LCM's last handling error.
pub type ReceiveThread = std::thread::JoinHandle<Result<(), LcmError>>;

/// Subscribes `channels` on `lcm` and forwards every message into a crossbeam channel, from a
/// receive thread that handles LCM until `stop` is set. Returns the receiver and the thread.
pub fn spawn_receiver(
    lcm: Arc<Lcm>,
    channels: &[String],
    stop: Arc<AtomicBool>,
) -> Result<(Receiver<ReceivedMessage>, ReceiveThread), LcmError> {
    let rx = subscribe_into(&lcm, channels)?;
    let handle = std::thread::Builder::new()
        .name("lcm-recv".into())
        .spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                lcm.handle_timeout(Duration::from_millis(20))?;
            }
            Ok(())
        })
        .expect("spawn receive thread");
    Ok((rx, handle))
}

/// Subscribes `channels` on `lcm`, forwarding every message into the returned receiver; the
/// caller's own thread dispatches with [`next_message`]. The lockstep executors do this instead
/// of [`spawn_receiver`]: a receive thread of ours adds a second wake-up (and a context switch)
/// to every datagram on top of LCM's own receive thread, and in lockstep every node is woken by
/// every datagram of the session.
pub(crate) fn subscribe_into(lcm: &Lcm, channels: &[String]) -> Result<Receiver<ReceivedMessage>, LcmError> {
    let (tx, rx) = crossbeam_channel::unbounded();
    for ch in channels {
        let tx = tx.clone();
        lcm.subscribe(ch, move |m| {
            let _ = tx.send(m.clone());
        })?;
    }
    Ok(rx)
}

/// The next message for the subscriptions of [`subscribe_into`], handling LCM on this thread for
/// at most `timeout`; `None` when nothing came.
pub(crate) fn next_message(
    lcm: &Lcm,
    rx: &Receiver<ReceivedMessage>,
    timeout: Duration,
) -> Result<Option<ReceivedMessage>, LcmError> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Ok(m) = rx.try_recv() {
            return Ok(Some(m));
        }
        let now = Instant::now();
        if now >= deadline {
            return Ok(None);
        }
        // At least 1 ms: LCM's timeout has millisecond resolution and 0 would spin.
        lcm.handle_timeout((deadline - now).max(Duration::from_millis(1)))?;
    }
}

pub(crate) fn publish_all(lcm: &Lcm, out: &[Outgoing]) -> Result<(), LcmError> {
    for o in out {
        lcm.publish(&o.channel, &o.data)?;
    }
    Ok(())
}
