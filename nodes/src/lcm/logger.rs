//! Starting Debian's `lcm-logger` so that it does not drop messages: the one implementation
//! `cdsp lab` and the workspace tests share.
//!
//! `lcm-logger` 1.3.1 subscribes with LCM's default queue of 30 messages and has no option to
//! change it, so whenever its main thread is descheduled on a busy host LCM's receive thread
//! drops what does not fit. We preload `liblcm_queue_shim.so` (crate `tools/lcm-queue-shim`),
//! which wraps `lcm_subscribe` and gives the subscription a queue of 2^20 messages (the same
//! capacity [`super::Lcm`] sets on our own subscriptions). It runs at the default priority: with
//! that queue and the socket buffer it catches up after being descheduled, and raised above the
//! nodes (it used to run at nice −15 as root) it preempted the lockstep chain on every datagram,
//! which cost the default lab session about 15 % of its wall clock (an A/B measured with another
//! job loading the machine, see `docs/lab.md`).
//!
//! ```no_run
//! # use std::path::Path;
//! use nodes::lcm::logger::{find_queue_shim, logger_command};
//! let shim = find_queue_shim(Path::new("target/release")).unwrap();
//! let child = logger_command("udpm://239.255.76.67:7667?ttl=0", Path::new("s.lcmlog"), &shim).spawn();
//! ```

use super::LcmError;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// File name of the preload shim cargo builds from `tools/lcm-queue-shim`.
pub const QUEUE_SHIM_FILE: &str = "liblcm_queue_shim.so";

/// Finds the queue shim for binaries in `dir` (e.g. `target/release`): `dir/liblcm_queue_shim.so`,
/// else `dir/deps/...` (where `cargo test` leaves it: it builds the library there without copying
/// it up), else, if `dir` is itself a `deps` directory (a test binary's), its parent. The error
/// says how to build it; there is no fallback to an unpatched logger.
pub fn find_queue_shim(dir: &Path) -> Result<PathBuf, LcmError> {
    let mut candidates = vec![dir.join(QUEUE_SHIM_FILE), dir.join("deps").join(QUEUE_SHIM_FILE)];
    if dir.file_name().is_some_and(|n| n == "deps") {
        if let Some(p) = dir.parent() {
            candidates.push(p.join(QUEUE_SHIM_FILE));
        }
    }
    for c in &candidates {
        if c.is_file() {
            // LD_PRELOAD resolves relative paths against the logger's working directory.
            return Ok(std::fs::canonicalize(c).unwrap_or_else(|_| c.clone()));
        }
    }
    Err(LcmError::QueueShimMissing {
        looked: candidates.iter().map(|c| c.display().to_string()).collect::<Vec<_>>().join(", "),
    })
}

/// `lcm-logger` recording `url` into `path` (overwriting it, quiet, stdout discarded), with
/// `shim` (from [`find_queue_shim`]) preloaded ahead of any `LD_PRELOAD` already set. The caller
/// spawns it and stops it with SIGINT (which flushes the log).
pub fn logger_command(url: &str, path: &Path, shim: &Path) -> Command {
    let mut c = Command::new("lcm-logger");
    c.env("LD_PRELOAD", preload_value(shim, std::env::var_os("LD_PRELOAD")));
    c.arg(format!("--lcm-url={url}")).args(["-f", "-q"]).arg(path).stdout(Stdio::null());
    c
}

fn preload_value(shim: &Path, existing: Option<OsString>) -> OsString {
    let mut v = OsString::from(shim);
    if let Some(e) = existing.filter(|e| !e.is_empty()) {
        v.push(":");
        v.push(e);
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shim_is_found_next_to_binaries_or_in_deps_and_missing_is_explained() {
        let d = tempfile::tempdir().unwrap();
        let rel = d.path().join("release");
        let deps = rel.join("deps");
        std::fs::create_dir_all(&deps).unwrap();
        let e = find_queue_shim(&rel).unwrap_err().to_string();
        assert!(e.contains("cargo build --release") && e.contains(QUEUE_SHIM_FILE), "{e}");
        std::fs::write(deps.join(QUEUE_SHIM_FILE), b"").unwrap();
        assert_eq!(find_queue_shim(&rel).unwrap(), deps.join(QUEUE_SHIM_FILE).canonicalize().unwrap());
        assert_eq!(find_queue_shim(&deps).unwrap(), deps.join(QUEUE_SHIM_FILE).canonicalize().unwrap());
        std::fs::write(rel.join(QUEUE_SHIM_FILE), b"").unwrap();
        assert_eq!(find_queue_shim(&rel).unwrap(), rel.join(QUEUE_SHIM_FILE).canonicalize().unwrap());
    }

    #[test]
    fn preload_goes_first_and_keeps_the_rest() {
        let s = Path::new("/t/liblcm_queue_shim.so");
        assert_eq!(preload_value(s, None), OsString::from("/t/liblcm_queue_shim.so"));
        assert_eq!(preload_value(s, Some("".into())), OsString::from("/t/liblcm_queue_shim.so"));
        assert_eq!(preload_value(s, Some("/x.so".into())), OsString::from("/t/liblcm_queue_shim.so:/x.so"));
    }
}
