//! Acknowledged delivery over a real lossy link: two emulated hosts (`cdsp netns up --hosts 2
//! --loss 5`: each host's nftables input chain drops 5 % of the datagrams from the other), a
//! live node on each (threads of this test moved into the namespaces with `setns`, so the
//! nodes' sockets live there), real udpm between them.
//!
//! The sender publishes ten 1 MB messages on a channel the receiver must acknowledge and ten on
//! one it does not. LCM splits a 1 MB message into 16 datagrams, so at 5 % loss a copy arrives
//! whole about 44 % of the time: the untracked channel loses most of its messages, the tracked
//! one must deliver every message exactly once, with re-sends. Needs root, `ip` and `nft`.
//!
//! On one host, without any loss rule: a burst of 30 demonstration-sized (112 KB) messages
//! published back to back, and one 4 MB message, to a receiver whose socket buffer they
//! overflow (what the issue measured: 2 to 24 of 30 arrived, a 4 MB one never); and a receiver
//! that starts 3 s after the messages were first published. Ports 7761, 7765, 7767, 7769.

mod common;

use nodes::runtime::delivery::{fnv1a, ChannelCounts, DeliveryOptions};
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

/// Message `i` of `channel`: `size` pseudo-random bytes (xorshift), different for every pair.
fn payload(channel: &str, i: usize, size: usize) -> Vec<u8> {
    let mut x = fnv1a(format!("{channel}{i}").as_bytes()) | 1;
    (0..size)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect()
}

/// Publishes `n` messages of `size` bytes on both channels: `per_tick` of each at every timer
/// (every 300 ms).
struct Sender {
    next: usize,
    n: usize,
    size: usize,
    per_tick: usize,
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
        for _ in 0..self.per_tick {
            if self.next < self.n {
                for ch in ["BIG_ACKED", "BIG_ONCE"] {
                    ctx.publish_raw(ch, payload(ch, self.next, self.size));
                }
                self.next += 1;
            }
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
/// Runs `node` live in network namespace `ns` (None: this one) on a thread of its own.
fn spawn_in<N: Node + Send + 'static>(
    ns: Option<&str>,
    node: N,
    opts: LiveOptions,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<nodes::runtime::NodeStats> {
    let path = ns.map(|ns| format!("/run/netns/{ns}"));
    std::thread::spawn(move || {
        if let Some(path) = path {
            let f = std::fs::File::open(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
            // SAFETY: setns(2) on an open namespace file; it moves only this thread.
            let r = unsafe { libc::setns(f.as_raw_fd(), libc::CLONE_NEWNET) };
            assert_eq!(r, 0, "setns {path}: {}", std::io::Error::last_os_error());
        }
        let lcm = Arc::new(nodes::lcm::Lcm::new(&opts.url).expect("LCM"));
        run_live_on(node, &opts, lcm, stop).expect("the node ran")
    })
}

/// What one run of a sender and a receiver gave.
struct Outcome {
    /// Hashes handed to the receiver per channel, in arrival order, and whether all were whole.
    got: Vec<(String, u64, usize)>,
    tx: ChannelCounts,
    rx: ChannelCounts,
    /// The sender's errors (a message given up is one).
    tx_errors: u64,
    seconds: f64,
}

impl Outcome {
    fn of(&self, ch: &str) -> Vec<u64> {
        self.got.iter().filter(|g| g.0 == ch).map(|g| g.1).collect()
    }
    /// Every message of BIG_ACKED exactly once, whole.
    fn assert_exactly_once(&self, n: usize, size: usize) {
        let mut acked = self.of("BIG_ACKED");
        let arrival = acked.clone();
        acked.sort();
        let mut want: Vec<u64> = (0..n).map(|i| fnv1a(&payload("BIG_ACKED", i, size))).collect();
        want.sort();
        assert_eq!(acked, want, "every tracked message exactly once (arrival order {arrival:x?})");
        assert!(self.got.iter().all(|g| g.2 == size), "a message arrived cut");
        assert_eq!((self.tx.acknowledged, self.tx.unacknowledged), (n as u64, 0), "{:?}", self.tx);
    }
}

/// Runs a sender (in `hosts.0`) and a receiver (in `hosts.1`) on `url` until the sender has
/// every tracked message acknowledged or given up.
fn run(url: &str, hosts: (Option<&str>, Option<&str>), sender: Sender, max_tries: u32) -> Outcome {
    run_late(url, hosts, sender, max_tries, None)
}

/// As [`run`]; with `late`, the receiver starts that long after the sender (else 300 ms before).
fn run_late(
    url: &str,
    hosts: (Option<&str>, Option<&str>),
    sender: Sender,
    max_tries: u32,
    late: Option<Duration>,
) -> Outcome {
    let dir = tempfile::tempdir().unwrap();
    let (tx_report, rx_report): (PathBuf, PathBuf) = (dir.path().join("tx.json"), dir.path().join("rx.json"));
    let n = sender.n as u64;
    let mut tx_delivery = DeliveryOptions::new("tx").must_hear("BIG_ACKED", &["rx"]);
    tx_delivery.max_tries = max_tries;
    let opts = |d: DeliveryOptions, report: &Path| LiveOptions {
        url: url.into(),
        delivery: Some(d),
        delivery_report: Some(report.to_path_buf()),
        ..LiveOptions::default()
    };
    let got: Got = Arc::default();
    let stop = Arc::new(AtomicBool::new(false));
    let start_rx = || {
        spawn_in(
            hosts.1,
            Receiver { got: got.clone() },
            opts(DeliveryOptions::new("rx").acknowledge("BIG_ACKED"), &rx_report),
            stop.clone(),
        )
    };
    let t0 = Instant::now();
    let (rx, tx) = match late {
        None => {
            let rx = start_rx();
            std::thread::sleep(Duration::from_millis(300));
            (rx, spawn_in(hosts.0, sender, opts(tx_delivery, &tx_report), stop.clone()))
        }
        Some(d) => {
            let tx = spawn_in(hosts.0, sender, opts(tx_delivery, &tx_report), stop.clone());
            std::thread::sleep(d);
            (start_rx(), tx)
        }
    };
    let settled = |r: &DeliveryReport| {
        r.channels.get("BIG_ACKED").is_some_and(|c| c.acknowledged + c.unacknowledged == n)
    };
    while !report(&tx_report).is_some_and(|r| settled(&r)) && t0.elapsed() < Duration::from_secs(90) {
        std::thread::sleep(Duration::from_millis(200));
    }
    let seconds = t0.elapsed().as_secs_f64();
    std::thread::sleep(Duration::from_millis(500));
    stop.store(true, Ordering::Relaxed);
    let tx_errors = tx.join().unwrap().errors;
    rx.join().unwrap();
    let got = got.lock().unwrap().clone();
    let counts = |p: &Path| report(p).and_then(|r| r.channels.get("BIG_ACKED").copied()).unwrap_or_default();
    Outcome { got, tx: counts(&tx_report), rx: counts(&rx_report), tx_errors, seconds }
}

fn report(path: &Path) -> Option<DeliveryReport> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

#[test]
fn one_megabyte_messages_over_a_lossy_link_arrive_exactly_once() {
    let prefix = common::prefix("rd");
    let up = common::up(&prefix, &["--hosts", "2", "--loss", "5"]).expect("cdsp netns up");
    let (h1, h2) = (format!("{prefix}-h1"), format!("{prefix}-h2"));
    let sender = Sender { next: 0, n: N, size: SIZE, per_tick: 1 };
    let o = run(URL, (Some(&h1), Some(&h2)), sender, 20);
    drop(up);
    eprintln!(
        "1 MB messages at 5 % datagram loss: tracked {N}/{N} delivered once, {} re-sent copies, {} \
         duplicates not delivered again; untracked {}/{N} arrived ({:.1} s)",
        o.tx.resent,
        o.rx.duplicates,
        o.of("BIG_ONCE").len(),
        o.seconds
    );
    o.assert_exactly_once(N, SIZE);
    assert!(o.tx.resent > 0, "no copy was re-sent at 5 % loss: is the loss rule in place? {:?}", o.tx);
    // The same messages sent once: each arrives whole with probability 0.95^16 ≈ 0.44.
    assert!(o.of("BIG_ONCE").len() < N, "all {N} untracked 1 MB messages arrived: the link lost nothing");
}

/// One host, no loss rule: what overflows is the receiver's socket buffer. 30 messages of 112 KB
/// in one burst (twice, once per channel: 6.7 MB against a 256 KB buffer); a 4 MB message alone
/// against the lab's 4 MB buffer; and against the 256 KB one, where no copy can ever arrive whole: the
/// sender gives up after its tries and counts an error.
#[test]
fn a_burst_that_overflows_the_receive_buffer_is_delivered_exactly_once() {
    let small = "udpm://239.255.76.67:7765?ttl=0&recv_buf_size=262144";
    let o = run(small, (None, None), Sender { next: 0, n: 30, size: 112_000, per_tick: 30 }, 12);
    eprintln!(
        "30 x 112 KB in one burst, 256 KB buffer: tracked 30/30 once, {} re-sent; untracked {}/30 arrived ({:.1} s)",
        o.tx.resent,
        o.of("BIG_ONCE").len(),
        o.seconds
    );
    o.assert_exactly_once(30, 112_000);
    assert_eq!(o.tx_errors, 0);

    let url = "udpm://239.255.76.67:7767?ttl=0&recv_buf_size=4194304";
    let big = run(url, (None, None), Sender { next: 0, n: 1, size: 4 << 20, per_tick: 1 }, 12);
    eprintln!(
        "4 MB alone, 4 MB buffer: tracked 1/1 once, {} re-sent; untracked {}/1 arrived ({:.1} s)",
        big.tx.resent,
        big.of("BIG_ONCE").len(),
        big.seconds
    );
    big.assert_exactly_once(1, 4 << 20);

    let never = run(small, (None, None), Sender { next: 0, n: 1, size: 4 << 20, per_tick: 1 }, 3);
    eprintln!("4 MB alone, 256 KB buffer: {:?} after {:.1} s", never.tx, never.seconds);
    assert!(never.of("BIG_ACKED").is_empty(), "a 4 MB message through a 256 KB buffer");
    assert_eq!((never.tx.unacknowledged, never.tx.resent, never.tx_errors), (1, 2, 1), "{:?}", never.tx);
}

/// A subscriber that starts after the messages went out (a generator started after the model was
/// published) gets them from the re-sends, exactly once: the sender publishes three messages at
/// its first timer and the receiver starts 3 s later, within the default 15.8 s give-up time.
#[test]
fn a_receiver_started_late_gets_what_was_published_before_it() {
    let url = "udpm://239.255.76.67:7769?ttl=0&recv_buf_size=4194304";
    let o = run_late(
        url,
        (None, None),
        Sender { next: 0, n: 3, size: 1000, per_tick: 3 },
        12,
        Some(Duration::from_secs(3)),
    );
    eprintln!("receiver 3 s late: {:?}, untracked {}/3 ({:.1} s)", o.tx, o.of("BIG_ONCE").len(), o.seconds);
    o.assert_exactly_once(3, 1000);
    assert!(o.tx.resent >= 3, "every message needed a re-send: {:?}", o.tx);
    assert!(o.of("BIG_ONCE").is_empty(), "an untracked message sent before the receiver started arrived");
}
