//! Real loss: a network namespace of the test's own whose nftables input chain drops 10 % of
//! one channel's datagrams at random (these kernels have no `sch_netem`), with the publisher and
//! `cdsp spy` inside it. The spy's `lost` for the publisher must equal the rule's own drop
//! counter. The first and the last message travel on a channel the rule spares, so that every
//! dropped number lies between two received ones (numbers before the first message heard, or
//! after the last, are invisible to any receiver). Needs root, `ip` and `nft` (tools/setup.sh
//! installs nftables). Port: 7867.

#[path = "spy_support/mod.rs"]
mod support;

use serde_json::json;
use std::process::{Command, Stdio};
use support::*;

/// A network namespace with `lo` up and a multicast route, deleted when dropped.
struct Netns(String);

impl Netns {
    fn new(name: String) -> Netns {
        let run = |args: &[&str]| {
            let o = Command::new("ip").args(args).output().expect("ip (iproute2)");
            assert!(o.status.success(), "ip {args:?}: {}", String::from_utf8_lossy(&o.stderr));
        };
        let _ = Command::new("ip").args(["netns", "del", &name]).stderr(Stdio::null()).status();
        run(&["netns", "add", &name]);
        let ns = Netns(name);
        run(&["-n", &ns.0, "link", "set", "lo", "up"]);
        run(&["-n", &ns.0, "route", "add", "224.0.0.0/4", "dev", "lo"]);
        ns
    }

    fn nft(&self, script: Option<&str>, args: &[&str]) -> String {
        let mut c = command_in(Some(&self.0), "nft");
        c.args(args).stdout(Stdio::piped()).stderr(Stdio::piped());
        if script.is_some() {
            c.stdin(Stdio::piped());
        }
        let mut child = c.spawn().expect("nft (apt-get install nftables; tools/setup.sh installs it)");
        if let Some(s) = script {
            std::io::Write::write_all(&mut child.stdin.take().unwrap(), s.as_bytes()).unwrap();
        }
        let o = child.wait_with_output().unwrap();
        assert!(o.status.success(), "nft {args:?}: {}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).into_owned()
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = Command::new("ip").args(["netns", "del", &self.0]).status();
    }
}

#[test]
fn datagrams_dropped_by_nftables_are_exactly_the_lost_messages() {
    let port = 7867;
    let dir = tempfile::tempdir().unwrap();
    let ns = Netns::new(format!("cdsp-spy-loss-{}", std::process::id()));
    // Match the channel name "DROPME" right after the LC02 header: transport header (8 bytes)
    // + magic and sequence number (8 bytes) = bit 128.
    let rules = format!(
        "table inet spyloss {{\n  chain input {{\n    type filter hook input priority 0; policy accept;\n    \
         udp dport {port} @th,128,48 0x{} numgen random mod 100 < 10 counter drop\n  }}\n}}\n",
        hex::encode("DROPME")
    );
    ns.nft(Some(&rules), &["-f", "-"]);
    let url = url(port);
    let spy = spawn_spy_in(Some(&ns.0), &url, 3.0, &[]);
    let n = 500;
    let streams = [
        // at 0 s and 1.25 s: before the first DROPME and after the last
        Stream { channel: "KEEP".into(), hz: 0.8, payloads: vec![b"keep".to_vec(); 2] },
        Stream {
            channel: "DROPME".into(),
            hz: 500.0,
            payloads: (0..n).map(|i: u32| i.to_be_bytes().to_vec()).collect(),
        },
    ];
    let sent = published(publish_in(Some(&ns.0), &url, &streams, dir.path()));
    assert_eq!(sent[1]["sent"], n);
    let (r, summary) = spy.finish();
    let ruleset = ns.nft(None, &["list", "ruleset"]);
    let dropped: u64 = ruleset
        .split("counter packets ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no counter in {ruleset}"));
    assert!(dropped > 0, "the rule dropped nothing: {ruleset}");
    let senders = r["senders"].as_object().unwrap();
    assert_eq!(senders.len(), 1, "{senders:?}");
    let received = n as u64 + 2 - dropped;
    assert_eq!(
        senders.values().next().unwrap(),
        &json!({"received": received, "lost": dropped, "reordered": 0})
    );
    assert_eq!(r["channels"]["DROPME"]["count"], n as u64 - dropped);
    assert!(summary.contains(" 0 dropped by the kernel"), "{summary}");
}
