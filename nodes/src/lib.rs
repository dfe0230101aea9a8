//! The distributed side of the CDSP stack: the LCM binding ([`lcm`]), the deterministic node
//! runtime ([`runtime`]: clock, executor, live / replay / lockstep transports, typed channels,
//! persistence) and, on top of them, the lab ([`lab`]): its nodes, the channel registry
//! ([`lab::registry`], one table of every channel) and the session spec ([`lab::spec`], one
//! TOML file per session). Every failure is a [`NodeError`].
//!
//! Only this crate (and the tools that launch nodes) links the LCM C library; `learner` and
//! `robot` stay pure.

mod error;
pub mod lab;
pub mod lcm;
pub mod names;
pub mod runtime;
pub mod shell;

pub use error::NodeError;
