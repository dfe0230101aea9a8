//! Budgets for the IK's random restarts, with time injected rather than read.
//!
//! The library never reads the wall clock: a solve stops restarting when its [`Budget`] says so.
//! [`AttemptBudget`] counts attempts and makes every result reproducible; [`ClockBudget`] runs
//! against any [`Clock`] the caller supplies (the benchmark passes a wall clock, tests a fake
//! one).
//!
//! ```
//! use robot::{AttemptBudget, Budget};
//! let mut b = AttemptBudget::new(2);
//! assert!(!b.exhausted()); b.spend_attempt();
//! assert!(!b.exhausted()); b.spend_attempt();
//! assert!(b.exhausted());
//! ```

/// Decides whether an IK solve may start another attempt (restart).
pub trait Budget {
    /// True once no further attempt may start.
    fn exhausted(&mut self) -> bool;
    /// Called when an attempt starts.
    fn spend_attempt(&mut self) {}
}

/// A fixed number of attempts: deterministic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AttemptBudget {
    remaining: usize,
}

impl AttemptBudget {
    pub fn new(attempts: usize) -> Self {
        AttemptBudget { remaining: attempts }
    }
}

impl Budget for AttemptBudget {
    fn exhausted(&mut self) -> bool {
        self.remaining == 0
    }
    fn spend_attempt(&mut self) {
        self.remaining = self.remaining.saturating_sub(1);
    }
}

/// A source of monotonic time in nanoseconds, supplied by the caller.
pub trait Clock {
    fn now_ns(&self) -> u64;
}

/// Runs until a deadline on a caller-supplied clock.
pub struct ClockBudget<'a, C: Clock + ?Sized> {
    clock: &'a C,
    deadline_ns: u64,
}

impl<'a, C: Clock + ?Sized> ClockBudget<'a, C> {
    /// A budget of `budget_ns` nanoseconds from now on `clock`.
    pub fn new(clock: &'a C, budget_ns: u64) -> Self {
        ClockBudget { clock, deadline_ns: clock.now_ns().saturating_add(budget_ns) }
    }
}

impl<C: Clock + ?Sized> Budget for ClockBudget<'_, C> {
    fn exhausted(&mut self) -> bool {
        self.clock.now_ns() >= self.deadline_ns
    }
}
