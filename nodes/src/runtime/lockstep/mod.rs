//! Lockstep simulated time: the driver owns the world clock, every other node follows it.
//!
//! Protocol (channels [`SIM_CLOCK_CHANNEL`], [`SIM_ACK_CHANNEL`], types `cdsp.sim_clock_t`,
//! `cdsp.sim_ack_t`):
//! 1. The master (the driver) at tick `n`, time `t`: delivers the messages it buffered during the
//!    previous tick (canonical order), fires its timers due by `t`, publishes its outputs, then
//!    publishes `sim_clock_t { utime: t, tick: n, channels, counts }`: for every channel of the
//!    session, how many messages were published on it since tick 0, its own of tick `n` included.
//! 2. Each follower buffers what it receives. On `sim_clock_t` it waits until it holds as many
//!    messages of each channel it subscribes to as the clock counts, sets its clock to `t`,
//!    delivers exactly those in canonical order (by channel name, arrival order within a
//!    channel), fires its timers due by `t`, publishes its outputs, then
//!    `sim_ack_t { tick: n, node, num_published }`. Later messages wait for their own tick.
//! 3. The master waits until every follower acknowledged tick `n` *and* every message published
//!    for it has reached the master itself (it subscribes to every channel, its own come back by
//!    multicast loop-back; the count is its own publications plus the acks' `num_published`),
//!    then goes to `n + 1`, whose clock therefore counts all of tick `n`.
//!
//! Why this is deterministic across processes: a tick's batch is fixed by the counts in its
//! clock, not by the order in which datagrams from different senders reach a socket (which the
//! kernel does not promise: under load, loop-back delivery is deferred to `ksoftirqd` and a
//! sender migrating between CPUs can have two datagrams overtake each other). What remains
//! assumed is that one channel's messages, which all come from its one publisher, arrive in the
//! order they were sent. A lost datagram stops the session with an error
//! ([`LockstepError::Lost`] at the master, [`LockstepError::Incomplete`] at a follower, after
//! [`MESSAGE_WAIT`]) instead of silently changing it. A log replayed through [`Follower`] gets
//! the same batches wherever the logger put the messages.
//!
//! Acknowledgements travel one of two ways ([`AckPath`]). [`AckPath::Shared`]: on the session's
//! own LCM. [`AckPath::Separate`] (what the nodes use on udpm): on a second LCM (by default the
//! session's port + 1, [`ack_url_for`]) that only the master listens to. Every datagram of a
//! session wakes every process on it, and half of a lab session's datagrams would be acks (four
//! followers, one clock), so keeping them off the session URL halves the kernel's fan-out.
//! `lcm-logger` on the session URL then does not see the acks; record the ack URL with a second
//! logger to watch them.
//!
//! Start-up barrier: before tick 0 the master repeats a warm-up clock ([`WARMUP_TICK`]) until all
//! followers answered it, so no follower misses tick 0's messages. How many repeats that takes
//! depends on start-up timing; on [`AckPath::Separate`] they therefore travel on the ack URL
//! (each follower listens there through a short-lived LCM of its own until tick 0), so what a
//! logger records on the session URL is the same on every run of a seed. [`END_TICK`] (sent
//! three times) tells followers the session is over.
//!
//! The protocol's two roles are pure state machines in [`protocol`] ([`Follower`], [`Master`]: no
//! LCM, no threads, no clock); [`transport`] wires them to a live [`Lcm`](crate::lcm::Lcm)
//! ([`run_follower`], [`run_master`]).

pub mod protocol;
pub mod repair;
pub mod transport;

pub use protocol::{
    is_protocol_channel, Follower, FollowerStep, Master, END_TICK, LCM_SELF_TEST_CHANNEL, SIM_ACK_CHANNEL,
    SIM_CLOCK_CHANNEL, WARMUP_TICK,
};
pub use transport::{
    ack_url_for, run_follower, run_follower_host, run_master, run_master_host, AckPath, FollowerHooks,
    LockstepError, MasterOptions, MESSAGE_WAIT,
};
