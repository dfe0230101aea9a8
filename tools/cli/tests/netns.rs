//! `cdsp netns` on this machine: three emulated hosts where a udpm message published in one is
//! received in the other two (and by a receiver beside the sender), 30 % loss measured over 1000
//! datagrams, teardown on SIGINT, on a failed set-up and by `cdsp netns down` after a kill.
//! Sender and receivers are Python `lcm` (the workspace's `.venv`), run with `ip netns exec`.
//! Needs root and iproute2/nftables (as CI has); namespaces are named `cdspt-n<pid><tag>-*`.

mod common;

use common::{cdsp, in_ns, namespaces, prefix, up};
use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdout, Stdio};

const URL: &str = "udpm://239.255.76.67:7885?ttl=1&recv_buf_size=2097152";
const N: usize = 1000;

const RECEIVER: &str = r#"
import lcm, struct, sys, time
got = set()
lc = lcm.LCM(sys.argv[1])
lc.subscribe("CDSPT_PING", lambda ch, data: got.add(struct.unpack(">i", data[:4])[0]))
print("ready", flush=True)
start, last = time.time(), None
while time.time() - start < 60:
    if lc.handle_timeout(100) > 0:
        last = time.time()
    elif last is not None and time.time() - last > 1.5:
        break
print(len(got), flush=True)
"#;

const SENDER: &str = r#"
import lcm, struct, sys, time
lc = lcm.LCM(sys.argv[1])
for i in range(int(sys.argv[2])):
    lc.publish("CDSPT_PING", struct.pack(">i", i) + b"x" * 100)
    time.sleep(0.001)
"#;

/// Receivers on every host, then `N` messages published on host 1: how many each host got.
fn exchange(prefix: &str, hosts: usize) -> Vec<usize> {
    let mut rx: Vec<(Child, BufReader<ChildStdout>)> = (1..=hosts)
        .map(|i| {
            let mut c =
                in_ns(&format!("{prefix}-h{i}"), RECEIVER, &[URL]).stdout(Stdio::piped()).spawn().unwrap();
            let mut out = BufReader::new(c.stdout.take().unwrap());
            let mut line = String::new();
            out.read_line(&mut line).unwrap();
            assert_eq!(line.trim(), "ready", "receiver on h{i} did not start");
            (c, out)
        })
        .collect();
    let st = in_ns(&format!("{prefix}-h1"), SENDER, &[URL, &N.to_string()]).status().unwrap();
    assert!(st.success());
    rx.iter_mut()
        .map(|(c, out)| {
            let mut line = String::new();
            out.read_line(&mut line).unwrap();
            assert!(c.wait().unwrap().success());
            line.trim().parse().unwrap()
        })
        .collect()
}

#[test]
fn three_hosts_hear_each_other_and_a_lossy_link_drops_what_was_asked() {
    let p = prefix("a");
    let topo = up(&p, &["--hosts", "3"]).unwrap();
    assert!(
        topo.printed[0].contains("3 hosts on bridge br0") && topo.printed[0].contains("no loss"),
        "{:?}",
        topo.printed
    );
    assert_eq!(namespaces(&p), [format!("{p}-h1"), format!("{p}-h2"), format!("{p}-h3"), format!("{p}-sw")]);
    let got = exchange(&p, 3);
    assert_eq!(got, [N, N, N], "h1 (beside the sender), h2, h3");
    let err = topo.stop();
    assert!(err.contains("signal SIGINT"), "{err}");
    assert!(namespaces(&p).is_empty(), "SIGINT removes every namespace");

    let p = prefix("b");
    let topo = up(&p, &["--hosts", "3", "--loss", "30"]).unwrap();
    assert!(topo.printed[0].contains("30% loss"), "{:?}", topo.printed);
    let got = exchange(&p, 3);
    topo.stop();
    assert_eq!(got[0], N, "the sender's own host loses nothing: {got:?}");
    for (i, &g) in got.iter().enumerate().skip(1) {
        let loss = 1.0 - g as f64 / N as f64;
        eprintln!("h{}: {g} of {N} received, loss {:.1} %", i + 1, 100.0 * loss);
        // Binomial(1000, 0.3): standard deviation 1.45 points; five of them either side.
        assert!((0.3 - 0.0725..=0.3 + 0.0725).contains(&loss), "h{}: loss {loss} for 30 %", i + 1);
    }
    assert!(namespaces(&p).is_empty());
}

#[test]
fn a_delay_needs_netem_and_a_failed_set_up_leaves_nothing() {
    let p = prefix("d");
    match up(&p, &["--hosts", "2", "--delay", "10"]) {
        Err(msg) => {
            assert!(msg.contains("sch_netem") && msg.contains("run without --delay"), "{msg}");
            assert!(msg.contains("tc qdisc add dev eth0 root netem delay 10ms"), "{msg}");
        }
        // A kernel with netem: the delay is made, and the topology is up.
        Ok(topo) => {
            assert!(topo.printed[0].contains("10 ms delay"), "{:?}", topo.printed);
            topo.stop();
        }
    }
    assert!(namespaces(&p).is_empty(), "{:?}", namespaces(&p));
}

#[test]
fn down_removes_what_a_killed_up_left_and_up_refuses_a_taken_name() {
    let p = prefix("k");
    let topo = up(&p, &["--hosts", "2"]).unwrap();
    topo.signal(libc::SIGKILL);
    assert_eq!(namespaces(&p).len(), 3, "a killed `up` cannot clean up");
    let e = up(&p, &["--hosts", "2"]).err().unwrap();
    assert!(
        e.contains(&format!("{p}-sw already exists")) && e.contains(&format!("cdsp netns down --name {p}")),
        "{e}"
    );
    let out = cdsp().args(["netns", "down", "--name", &p]).output().unwrap();
    assert!(out.status.success());
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains(&format!("removed {p}-h1, {p}-h2, {p}-sw")), "{said}");
    assert!(namespaces(&p).is_empty());
    drop(topo);
}
