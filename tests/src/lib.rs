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

/// The release binary `name` of this workspace (a node binary of `nodes`, or `cdsp`), beside the
/// target directory this test binary was built in; panics with how to build it if missing.
pub fn workspace_bin(name: &str) -> std::path::PathBuf {
    let exe = std::env::current_exe().expect("locating the test binary");
    let deps = exe.parent().expect("the test binary has a parent directory");
    let bin = deps.parent().expect("deps has a parent").join(name);
    assert!(
        bin.exists(),
        "{} is missing: build it first (cargo build --release -p nodes -p cdsp --bins; tools/test does)",
        bin.display()
    );
    bin
}

/// Resident set size of process `pid` (kB), from /proc.
pub fn rss_kb(pid: u32) -> u64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0)
}

/// One message heard by a [`Listener`]: channel, payload and LCM's receive time (µs, wall).
#[derive(Debug, Clone)]
pub struct Heard {
    pub channel: String,
    pub data: Vec<u8>,
    pub recv_utime: i64,
}

/// Listens on `channels` of `url` on a thread of its own and keeps everything it hears.
pub struct Listener {
    heard: std::sync::Arc<std::sync::Mutex<Vec<Heard>>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Listener {
    pub fn new(url: &str, channels: &[&str]) -> Self {
        use std::sync::{atomic::AtomicBool, Arc, Mutex};
        let lcm = nodes::lcm::Lcm::new(url).expect("LCM for the listener");
        let heard = Arc::new(Mutex::new(Vec::new()));
        for ch in channels {
            let h = heard.clone();
            lcm.subscribe(ch, move |m| {
                h.lock().unwrap().push(Heard {
                    channel: m.channel.clone(),
                    data: m.data.clone(),
                    recv_utime: m.recv_utime,
                })
            })
            .expect("subscribe");
        }
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let thread = std::thread::spawn(move || {
            while !s.load(std::sync::atomic::Ordering::Relaxed) {
                let _ = lcm.handle_timeout(Duration::from_millis(20));
            }
        });
        Self { heard, stop, thread: Some(thread) }
    }

    /// Everything heard on `channel` so far.
    pub fn on(&self, channel: &str) -> Vec<Heard> {
        self.heard.lock().unwrap().iter().filter(|h| h.channel == channel).cloned().collect()
    }

    /// Forgets what was heard.
    pub fn clear(&self) {
        self.heard.lock().unwrap().clear();
    }
}

impl Drop for Listener {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Wall-clock time in µs since the Unix epoch.
pub fn wall_utime() -> i64 {
    nodes::runtime::live::wall_utime()
}
