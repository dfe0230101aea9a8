//! Shared helpers of the workspace-level integration tests (multi-process LCM, log replay,
//! cross-language checks): unique udpm URLs, child-process guards, waiting with a deadline.

use std::process::Child;
use std::time::{Duration, Instant};

/// A udpm URL on loopback for one test. Give every test its own `port` (see the port map in
/// each test file) so tests running in parallel never hear each other.
pub fn udpm_url(port: u16) -> String {
    format!("udpm://239.255.76.67:{port}?ttl=0&recv_buf_size=4194304")
}

/// Kills (SIGINT first, so loggers flush; then SIGKILL) a child process when dropped.
pub struct ChildGuard(pub Child);

impl ChildGuard {
    /// Sends SIGINT and waits up to `grace` for the process to exit.
    pub fn interrupt(&mut self, grace: Duration) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc_kill(self.0.id() as i32, 2) };
        let end = Instant::now() + grace;
        while Instant::now() < end {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            self.interrupt(Duration::from_secs(2));
        }
    }
}

extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

/// Polls `f` until it returns true or `timeout` passes; returns whether it succeeded.
pub fn wait_until(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    f()
}

/// `lcm-logger` recording `url` into `path`, started like `cdsp lab` starts it
/// ([`nodes::lcm::logger::logger_command`]: the queue shim preloaded, nice -15 as root). The shim
/// is looked up from this test binary's directory (`<target>/release/deps`), where
/// `cargo test --release --workspace` builds it; panics with how to build it if it is missing.
pub fn logger_command(url: &str, path: &std::path::Path) -> std::process::Command {
    nodes::lcm::logger::logger_command(url, path, &queue_shim())
}

/// The `liblcm_queue_shim.so` of the target directory this test binary was built in; panics
/// with how to build it if it is missing.
pub fn queue_shim() -> std::path::PathBuf {
    let exe = std::env::current_exe().expect("locating the test binary");
    let dir = exe.parent().expect("the test binary has a parent directory");
    nodes::lcm::logger::find_queue_shim(dir).unwrap_or_else(|e| panic!("{e}"))
}
