//! `liblcm_queue_shim.so` (tools/lcm-queue-shim) keeps `lcm-logger` from dropping messages.
//!
//! The logger is frozen with SIGSTOP for about a second while Rust publishes into it; the
//! datagrams wait in its socket buffer. On SIGCONT its LCM receive thread drains that backlog
//! (and the rest of the burst, sent in bursts of 250) faster than its main thread takes messages
//! off the subscription queue. With LCM's default capacity of 30 the receive thread then drops;
//! with the shim preloaded the log must hold every message, in order. The same burst without the
//! shim is run too, as evidence that the test exercises the queue: it must lose messages beyond
//! the kernel's own drops (on the 2-core machines here it lost 6,386–19,749 and 9,754–13,707 of
//! the 20,000; how many depends on scheduling). Kernel socket-buffer drops (`/proc/net/udp`) are counted separately, so a
//! failure says whose drop it was. Ports: 7861, 7862.

use integration_tests::{queue_shim, udpm_url, wait_until, ChildGuard};
use nodes::lcm::eventlog::EventLog;
use nodes::lcm::Lcm;
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

/// Messages in the burst.
const BURST: u32 = 20_000;
const CHANNEL: &str = "SHIM_BURST";

/// How many of them are published while the logger is stopped: 2,000, or fewer if they would
/// not fit in half its socket buffer. LCM asks for 4 MiB (`recv_buf_size` in the URL), the
/// kernel grants twice the smaller of that and `net.core.rmem_max`, and each of our datagrams
/// costs about 830 bytes of it on loopback (measured; 1 KiB assumed).
fn while_stopped() -> u32 {
    let rmem_max = std::fs::read_to_string("/proc/sys/net/core/rmem_max")
        .ok()
        .and_then(|s| s.trim().parse::<u64>().ok())
        .unwrap_or(212_992);
    let fit = 2 * rmem_max.min(4_194_304) / 1024;
    (fit / 2).min(2_000) as u32
}

struct Outcome {
    logged: Vec<u32>,
    kernel_drops: u64,
    stderr: String,
    seconds: f64,
}

/// Kernel drop counters of the UDP sockets bound to `port` (the logger's; our publisher has none).
fn kernel_drops(port: u16) -> u64 {
    let mut n = 0;
    for f in ["/proc/net/udp", "/proc/net/udp6"] {
        let Ok(text) = std::fs::read_to_string(f) else { continue };
        for line in text.lines().skip(1) {
            let cols: Vec<&str> = line.split_whitespace().collect();
            let local_port =
                cols.get(1).and_then(|a| a.rsplit(':').next()).and_then(|p| u16::from_str_radix(p, 16).ok());
            if local_port == Some(port) {
                n += cols.last().and_then(|d| d.parse::<u64>().ok()).unwrap_or(0);
            }
        }
    }
    n
}

fn signal(child: &ChildGuard, sig: i32) {
    extern "C" {
        fn kill(pid: i32, sig: i32) -> i32;
    }
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { kill(child.0.id() as i32, sig) }, 0, "kill({sig})");
}

const SIGCONT: i32 = 18;
const SIGSTOP: i32 = 19;

fn burst_through_logger(port: u16, with_shim: bool, dir: &Path) -> Outcome {
    let url = udpm_url(port);
    let path = dir.join(format!("burst-{port}.lcmlog"));
    let shim = queue_shim();
    let mut cmd = nodes::lcm::logger::logger_command(&url, &path, &shim);
    if !with_shim {
        cmd.env_remove("LD_PRELOAD");
    }
    cmd.env("CDSP_LCM_QUEUE_SHIM_VERBOSE", "1").stderr(Stdio::piped());
    let mut logger =
        ChildGuard(cmd.spawn().expect("lcm-logger (apt-get install liblcm-bin; tools/test installs it)"));
    let lcm = Lcm::new(&url).unwrap();
    assert!(
        wait_until(Duration::from_secs(10), || {
            lcm.publish("PROBE", b"p").unwrap();
            std::fs::metadata(&path).map(|m| m.len() > 0).unwrap_or(false)
        }),
        "lcm-logger never recorded anything"
    );
    let payload = |i: u32| {
        let mut v = i.to_le_bytes().to_vec();
        v.extend_from_slice(&[0xA5; 12]);
        v
    };
    let t0 = Instant::now();
    signal(&logger, SIGSTOP);
    for i in 0..while_stopped() {
        lcm.publish(CHANNEL, &payload(i)).unwrap();
    }
    std::thread::sleep(Duration::from_secs(1).saturating_sub(t0.elapsed()));
    signal(&logger, SIGCONT);
    // The rest in bursts of 250 (each far more than LCM's 30-message queue) with 3 ms between
    // them: flat out, the publisher outran the logger's receive thread on a slow host and the
    // kernel dropped datagrams, which hides what this test is about.
    for i in while_stopped()..BURST {
        lcm.publish(CHANNEL, &payload(i)).unwrap();
        if i % 250 == 249 {
            std::thread::sleep(Duration::from_millis(3));
        }
    }
    let seconds = t0.elapsed().as_secs_f64();
    // Let it drain and flush (it flushes every 100 ms), then read the socket's drop counter
    // while the socket still exists, and stop it (SIGINT: it closes the log).
    let mut last = 0;
    wait_until(Duration::from_secs(10), || {
        std::thread::sleep(Duration::from_millis(300));
        let len = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        std::mem::replace(&mut last, len) == len
    });
    let kernel_drops = kernel_drops(port);
    logger.interrupt(Duration::from_secs(5));
    let mut stderr = String::new();
    if let Some(mut e) = logger.0.stderr.take() {
        use std::io::Read as _;
        let _ = e.read_to_string(&mut stderr);
    }
    let logged = EventLog::open(&path)
        .unwrap()
        .read_all()
        .unwrap()
        .into_iter()
        .filter(|e| e.channel == CHANNEL)
        .map(|e| u32::from_le_bytes(e.data[..4].try_into().unwrap()))
        .collect();
    Outcome { logged, kernel_drops, stderr, seconds }
}

#[test]
fn preloaded_shim_keeps_lcm_logger_from_dropping_a_burst() {
    let dir = tempfile::tempdir().unwrap();
    // One after the other: the two loggers must not compete for the CPU.
    let with = burst_through_logger(7861, true, dir.path());
    let without = burst_through_logger(7862, false, dir.path());
    let lost = |o: &Outcome| BURST as usize - o.logged.len();
    eprintln!(
        "burst of {BURST} ({} while lcm-logger was stopped for 1 s): with the shim {} logged ({} lost, {} kernel drops, {:.2} s); \
         without it {} logged ({} lost, {} kernel drops, {:.2} s)",
        while_stopped(),
        with.logged.len(),
        lost(&with),
        with.kernel_drops,
        with.seconds,
        without.logged.len(),
        lost(&without),
        without.kernel_drops,
        without.seconds
    );
    assert!(
        with.stderr.contains("subscription to \".*\": queue capacity 1048576"),
        "the shim was not loaded into lcm-logger; its stderr: {:?}",
        with.stderr
    );
    assert!(!without.stderr.contains("lcm-queue-shim"), "{:?}", without.stderr);
    assert_eq!(
        with.kernel_drops, 0,
        "the kernel dropped datagrams (socket buffer too small?): the test could not tell"
    );
    assert!(
        with.logged.iter().copied().eq(0..BURST),
        "with the shim lcm-logger must log all {BURST} messages in order; it logged {} (first gap at {:?})",
        with.logged.len(),
        with.logged.iter().enumerate().position(|(i, &v)| v != i as u32)
    );
    assert!(
        lost(&without) as u64 > without.kernel_drops,
        "without the shim lcm-logger lost no more than the kernel dropped ({} of {BURST}, {} kernel drops): \
         the burst did not overflow LCM's 30-message queue, so this test shows nothing about the shim",
        lost(&without),
        without.kernel_drops
    );
}
