//! Acknowledged delivery over a real lossy link: two emulated hosts (`cdsp netns up --hosts 2
//! --loss 5`: each host's nftables input chain drops 5 % of the datagrams from the other), a
//! live node on each (threads of this test moved into the namespaces with `setns`, so the
//! nodes' sockets live there), real udpm between them.
//!
//! The sender publishes ten 1 MB messages on a channel the receiver must acknowledge and ten on
//! one it does not. LCM splits a 1 MB message into 16 datagrams, so at 5 % loss a copy arrives
//! whole about 44 % of the time: the untracked channel loses most of its messages, the tracked
//! one must deliver every message exactly once, with re-sends. Needs root, `ip` and `nft`.
//! Port: 7761.

mod common;

use nodes::runtime::delivery::{fnv1a, DeliveryOptions};
use nodes::runtime::live::{run_live_on, DeliveryReport, LiveOptions};
use nodes::runtime::{Context, Node, Raw, TimerId};
use nodes::NodeError;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const N: usize = 10;
const SIZE: usize = 1 << 20;
const URL: &str = "udpm://239.255.76.67:7761?ttl=1&recv_buf_size=4194304";

/// Message `i` of `channel`: SIZE pseudo-random bytes (xorshift), different for every pair.
fn payload(channel: &str, i: usize) -> Vec<u8> {
    let mut x = fnv1a(format!("{channel}{i}").as_bytes()) | 1;
    (0..SIZE)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect()
}

/// Publishes message i of both channels at its i-th timer (every 300 ms).
struct Sender {
    next: usize,
}

impl Node for Sender {
    type Input = Raw;
    fn name(&self) -> &str {
        "tx"
    }
    fn subscriptions(&self) -> Vec<String> {
        Vec::new()
    }
    fn timers(&self) -> Vec<(TimerId, i64)> {
        vec![(1, 300_000)]
    }
    fn on_message(&mut self, _: &mut Context<'_>, _: Raw) -> Result<(), NodeError> {
        Ok(())
    }
    fn on_timer(&mut self, ctx: &mut Context<'_>, _: TimerId) -> Result<(), NodeError> {
        if self.next < N {
            for ch in ["BIG_ACKED", "BIG_ONCE"] {
                ctx.publish_raw(ch, payload(ch, self.next));
            }
            self.next += 1;
        }
        Ok(())
    }
}

/// Every message the node was handed: (channel, hash, length).
type Got = Arc<Mutex<Vec<(String, u64, usize)>>>;

struct Receiver {
    got: Got,
}

impl Node for Receiver {
    type Input = Raw;
    fn name(&self) -> &str {
        "rx"
    }
    fn subscriptions(&self) -> Vec<String> {
        vec!["BIG_ACKED".into(), "BIG_ONCE".into()]
    }
    fn on_message(&mut self, _: &mut Context<'_>, m: Raw) -> Result<(), NodeError> {
        self.got.lock().unwrap().push((m.channel, fnv1a(&m.data), m.data.len()));
        Ok(())
    }
}

/// Runs `node` live in network namespace `ns` on a thread of its own.
fn spawn_in<N: Node + Send + 'static>(
    ns: &str,
    node: N,
    opts: LiveOptions,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<()> {
    let path = format!("/run/netns/{ns}");
    std::thread::spawn(move || {
        let f = std::fs::File::open(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        // SAFETY: setns(2) on an open namespace file; it moves only this thread.
        let r = unsafe { libc::setns(f.as_raw_fd(), libc::CLONE_NEWNET) };
        assert_eq!(r, 0, "setns {path}: {}", std::io::Error::last_os_error());
        let lcm = Arc::new(nodes::lcm::Lcm::new(URL).expect("LCM in the namespace"));
        run_live_on(node, &opts, lcm, stop).expect("the node ran");
    })
}

fn report(path: &Path) -> Option<DeliveryReport> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

#[test]
fn one_megabyte_messages_over_a_lossy_link_arrive_exactly_once() {
    let prefix = common::prefix("rd");
    let up = common::up(&prefix, &["--hosts", "2", "--loss", "5"]).expect("cdsp netns up");
    let dir = tempfile::tempdir().unwrap();
    let (tx_report, rx_report): (PathBuf, PathBuf) = (dir.path().join("tx.json"), dir.path().join("rx.json"));
    let mut tx_delivery = DeliveryOptions::new("tx").must_hear("BIG_ACKED", &["rx"]);
    tx_delivery.max_tries = 20;
    let opts = |d: DeliveryOptions, report: &Path| LiveOptions {
        url: URL.into(),
        delivery: Some(d),
        delivery_report: Some(report.to_path_buf()),
        ..LiveOptions::default()
    };
    let got: Got = Arc::default();
    let stop = Arc::new(AtomicBool::new(false));
    let rx = spawn_in(
        &format!("{prefix}-h2"),
        Receiver { got: got.clone() },
        opts(DeliveryOptions::new("rx").acknowledge("BIG_ACKED"), &rx_report),
        stop.clone(),
    );
    std::thread::sleep(Duration::from_millis(300));
    let tx =
        spawn_in(&format!("{prefix}-h1"), Sender { next: 0 }, opts(tx_delivery, &tx_report), stop.clone());

    // Until the sender has every message acknowledged or given up (its counts file says so).
    let t0 = Instant::now();
    let settled = |r: &DeliveryReport| {
        r.channels.get("BIG_ACKED").is_some_and(|c| c["acknowledged"] + c["unacknowledged"] == N as u64)
    };
    while !report(&tx_report).is_some_and(|r| settled(&r)) && t0.elapsed() < Duration::from_secs(90) {
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_millis(500));
    stop.store(true, Ordering::Relaxed);
    tx.join().unwrap();
    rx.join().unwrap();
    drop(up);

    let got = got.lock().unwrap().clone();
    let of = |ch: &str| -> Vec<u64> { got.iter().filter(|g| g.0 == ch).map(|g| g.1).collect() };
    let want: Vec<u64> = (0..N).map(|i| fnv1a(&payload("BIG_ACKED", i))).collect();
    let mut acked = of("BIG_ACKED");
    let arrival = acked.clone();
    acked.sort();
    let mut sorted_want = want.clone();
    sorted_want.sort();
    assert_eq!(acked, sorted_want, "every tracked message exactly once (arrival order {arrival:x?})");
    assert!(got.iter().all(|g| g.2 == SIZE), "a message arrived cut");
    let tx_counts = report(&tx_report).expect("the sender's counts").channels["BIG_ACKED"].clone();
    let rx_counts = report(&rx_report).expect("the receiver's counts").channels["BIG_ACKED"].clone();
    eprintln!(
        "1 MB messages at 5 % datagram loss: tracked {N}/{N} delivered once, {} re-sent copies, {} \
         duplicates not delivered again; untracked {}/{N} arrived ({:.1} s)",
        tx_counts["resent"],
        rx_counts["duplicates"],
        of("BIG_ONCE").len(),
        t0.elapsed().as_secs_f64()
    );
    assert_eq!((tx_counts["acknowledged"], tx_counts["unacknowledged"]), (N as u64, 0), "{tx_counts:?}");
    assert!(
        tx_counts["resent"] > 0,
        "no copy was re-sent at 5 % loss: is the loss rule in place? {tx_counts:?}"
    );
    // The same messages sent once: each arrives whole with probability 0.95^16 ≈ 0.44.
    let once = of("BIG_ONCE").len();
    assert!(once < N, "all {N} untracked 1 MB messages arrived: the link lost nothing");
}
