//! The thin shell every node binary shares: pick the executor (live, lockstep master, lockstep
//! follower) from options, install a SIGINT/SIGTERM handler that stops it cleanly, run.
//!
//! ```no_run
//! # use nodes::shell::{run, Mode, ShellOptions};
//! # fn f<N: nodes::runtime::Node>(node: N) {
//! let opts = ShellOptions { url: String::new(), seed: 1, mode: Mode::Follower, ..ShellOptions::default() };
//! run(node, &opts).unwrap();
//! # }
//! ```

use crate::lcm::Lcm;
use crate::runtime::delivery::DeliveryOptions;
use crate::runtime::live::{run_live_host, LiveOptions};
use crate::runtime::lockstep::{
    ack_url_for, run_follower_host, run_master_host, AckPath, FollowerHooks, MasterOptions,
};
use crate::runtime::{Node, NodeHost, NodeStats};
use crate::NodeError;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// How a node is executed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Mode {
    /// Wall clock, messages delivered as they arrive.
    Live,
    /// Lockstep follower of the simulated clock.
    Follower,
    /// Lockstep master (the driver): owns the clock and waits for these followers each tick.
    Master { followers: Vec<String>, max_ticks: i64, realtime: bool },
}

/// Options of [`run`].
#[derive(Debug, Clone)]
pub struct ShellOptions {
    /// LCM URL ("" = `LCM_DEFAULT_URL` or LCM's default).
    pub url: String,
    /// RNG seed.
    pub seed: u64,
    /// Executor.
    pub mode: Mode,
    /// Heartbeat period (µs of node clock).
    pub heartbeat_us: i64,
    /// Live mode: record inputs / outputs to these logs.
    pub record_inputs: Option<PathBuf>,
    pub record_outputs: Option<PathBuf>,
    /// Lockstep master: give up when a follower is silent this long.
    pub ack_timeout: Duration,
    /// Lockstep: the URL the followers' acks travel on. `None`: the session URL's port + 1 for
    /// udpm ([`ack_url_for`]), the session URL itself for other providers. `Some("")`: the
    /// session URL (the shared path). Master and followers must agree.
    pub ack_url: Option<String>,
    /// Lockstep follower: keep the latest heartbeat status in this file.
    pub status_file: Option<PathBuf>,
    /// Live: acknowledged delivery of the reliable channels (see
    /// [`crate::runtime::delivery`]); None: every message sent once.
    pub delivery: Option<DeliveryOptions>,
    /// Live: keep the delivery counts in this file.
    pub delivery_report: Option<PathBuf>,
}

impl Default for ShellOptions {
    fn default() -> Self {
        Self {
            url: String::new(),
            seed: 1,
            mode: Mode::Live,
            heartbeat_us: 1_000_000,
            record_inputs: None,
            record_outputs: None,
            ack_timeout: Duration::from_secs(120),
            ack_url: None,
            status_file: None,
            delivery: None,
            delivery_report: None,
        }
    }
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    STOP.store(true, Ordering::SeqCst);
}

fn install_signal_handlers() -> Arc<AtomicBool> {
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    std::thread::spawn(move || loop {
        if STOP.load(Ordering::SeqCst) {
            f.store(true, Ordering::SeqCst);
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    });
    flag
}

/// Runs `node` as `opts` says until the session ends, the node stops, or a signal arrives.
pub fn run<N: Node>(node: N, opts: &ShellOptions) -> Result<NodeStats, NodeError> {
    let stop = install_signal_handlers();
    let url = if opts.url.is_empty() {
        std::env::var("LCM_DEFAULT_URL").unwrap_or_default()
    } else {
        opts.url.clone()
    };
    let lcm = Arc::new(Lcm::new(&url)?);
    let name = node.name().to_owned();
    let host = NodeHost::new(node, opts.seed).with_heartbeat(opts.heartbeat_us);
    let acks = || -> Result<AckPath, NodeError> {
        let ack_url = match &opts.ack_url {
            Some(u) if u.is_empty() => None,
            Some(u) => Some(u.clone()),
            None => ack_url_for(&url),
        };
        match ack_url {
            None => Ok(AckPath::Shared),
            Some(u) => Ok(AckPath::Separate(Arc::new(Lcm::new(&u)?))),
        }
    };
    let r = match &opts.mode {
        Mode::Live => {
            let lo = LiveOptions {
                url: url.clone(),
                seed: opts.seed,
                run_for: None,
                record_inputs: opts.record_inputs.clone(),
                record_outputs: opts.record_outputs.clone(),
                policy: crate::lab::registry::inbox_policy,
                delivery: opts.delivery.clone(),
                delivery_report: opts.delivery_report.clone(),
            };
            run_live_host(host, &lo, lcm, stop).map_err(NodeError::from)
        }
        Mode::Follower => {
            let hooks = FollowerHooks { status_file: opts.status_file.clone() };
            run_follower_host(host, lcm, &acks()?, &hooks, stop).map_err(NodeError::from)
        }
        Mode::Master { followers, max_ticks, realtime } => {
            let mo = MasterOptions {
                start_utime: 0,
                dt: 10_000,
                max_ticks: *max_ticks,
                ack_timeout: opts.ack_timeout,
                realtime: *realtime,
            };
            run_master_host(host, followers.clone(), lcm, &acks()?, &mo, stop).map_err(NodeError::from)
        }
    };
    match &r {
        Ok(s) => tracing::info!(
            node = name,
            "stopped: received {} published {} errors {} panics {}",
            s.received,
            s.published,
            s.errors,
            s.panics
        ),
        Err(e) => tracing::error!(node = name, "failed: {e}"),
    }
    r
}
