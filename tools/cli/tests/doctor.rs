//! `cdsp doctor` on real networks: a fresh network namespace (only `lo` up, no multicast route)
//! fails the route check, and the command it prints makes it pass; a second session publishing
//! on the same group and port (Python `lcm` from the workspace's `.venv`, real `heartbeat_t`
//! messages) is reported with its channels and clock; the receive-buffer check reads the real
//! `net.core.rmem_max`; doctors on two emulated hosts (`cdsp netns up`) tell both directions
//! apart and judge the TTL and clock against a peer on the other host. Needs root and iproute2
//! (as CI has); namespaces are named `cdspt-doc-*` / `cdspt-n*` and removed on drop. Ports:
//! 7881-7883, 7889.

mod common;

use lcmtypes::{cdsp, LcmMessage};
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};

/// A network namespace of this test, removed on drop.
struct Netns(String);

impl Netns {
    fn new(tag: &str) -> Self {
        let name = format!("cdspt-doc-{}-{tag}", std::process::id());
        let _ = Command::new("ip").args(["netns", "del", &name]).stderr(Stdio::null()).status();
        ip(&["netns", "add", &name]);
        ip(&["-n", &name, "link", "set", "lo", "up"]);
        Netns(name)
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = Command::new("ip").args(["netns", "del", &self.0]).status();
    }
}

fn ip(args: &[&str]) {
    let st = Command::new("ip").args(args).status().expect("iproute2's ip");
    assert!(st.success(), "ip {args:?} failed (the test needs root)");
}

fn doctor(ns: &str, args: &[&str]) -> (i32, Value) {
    let out = doctor_raw(ns, &[args, &["--json"]].concat());
    let v = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!("{e}: {}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
    });
    (out.status.code().unwrap(), v)
}

fn doctor_raw(ns: &str, args: &[&str]) -> Output {
    Command::new("ip")
        .args(["netns", "exec", ns, env!("CARGO_BIN_EXE_cdsp"), "doctor"])
        .args(args)
        .output()
        .unwrap()
}

fn check<'a>(v: &'a Value, id: &str) -> &'a Value {
    v["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["check"] == id)
        .unwrap_or_else(|| panic!("no {id}: {v}"))
}

fn rmem_max() -> u64 {
    std::fs::read_to_string("/proc/sys/net/core/rmem_max").unwrap().trim().parse().unwrap()
}

#[test]
fn a_namespace_without_a_multicast_route_fails_until_the_printed_command_runs() {
    let ns = Netns::new("route");
    let url = format!("udpm://239.255.76.67:7881?ttl=0&recv_buf_size={}", rmem_max());
    let args = ["--lcm-url", url.as_str(), "--listen", "0.3", "--timeout", "0.5"];
    let (code, v) = doctor(&ns.0, &args);
    assert_eq!(code, 1, "{v}");
    let route = check(&v, "route");
    assert_eq!(route["status"], "fail", "{v}");
    assert_eq!(route["fix"], "ip route add 224.0.0.0/4 dev lo");
    assert_eq!(check(&v, "self_test")["status"], "fail", "LCM could not be created here either: {v}");
    // The text report prints the same command.
    let text = String::from_utf8(doctor_raw(&ns.0, &args).stdout).unwrap();
    assert!(text.contains("FAIL  route") && text.contains("fix: ip route add 224.0.0.0/4 dev lo"), "{text}");

    let fix = route["fix"].as_str().unwrap();
    let st = Command::new("ip").args(["netns", "exec", &ns.0, "sh", "-c", fix]).status().unwrap();
    assert!(st.success(), "{fix}");

    let (code, v) = doctor(&ns.0, &args);
    assert_eq!(code, 0, "{v}");
    assert_eq!(v["pass"], true);
    for c in v["checks"].as_array().unwrap() {
        assert!(c["status"] == "ok" || c["status"] == "skip", "{c}");
    }
    assert!(check(&v, "route")["found"].as_str().unwrap().contains("dev lo (route 224.0.0.0/4"), "{v}");
    assert!(check(&v, "self_test")["found"].as_str().unwrap().contains("heard one back"), "{v}");
}

/// A Python LCM process publishing `heartbeat_t` for `node` every 100 ms, its `utime` stamped with
/// Python's wall clock just before each publish; returns once the LCM instance exists.
fn python_heartbeats(ns: &str, url: &str, node: &str) -> Child {
    let hb = cdsp::Heartbeat { node: node.into(), state: cdsp::Heartbeat::RUNNING, ..Default::default() };
    let hex: String = hb.encode().unwrap().iter().map(|b| format!("{b:02x}")).collect();
    let script = r#"
import lcm, struct, sys, time
url, channel, data = sys.argv[1], sys.argv[2], bytearray(bytes.fromhex(sys.argv[3]))
lc = lcm.LCM(url)
print("ready", flush=True)
for i in range(300):
    data[8:16] = struct.pack(">q", int(time.time() * 1e6))
    lc.publish(channel, bytes(data))
    time.sleep(0.1)
"#;
    let py = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python");
    assert!(py.exists(), "{} is missing (tools/setup.sh makes the .venv with lcm)", py.display());
    let channel = format!("HEARTBEAT_{}", node.to_uppercase());
    let mut child = Command::new("ip")
        .args(["netns", "exec", ns])
        .arg(&py)
        .args(["-c", script, url, &channel, &hex])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.as_mut().unwrap()).read_line(&mut line).unwrap();
    assert_eq!(line.trim(), "ready", "the Python publisher did not start");
    child
}

struct Kill(Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn a_second_session_on_the_same_port_is_reported_with_its_channels_and_clock() {
    let ns = Netns::new("second");
    ip(&["-n", &ns.0, "route", "add", "224.0.0.0/4", "dev", "lo"]);
    let url = format!("udpm://239.255.76.67:7882?ttl=0&recv_buf_size={}", rmem_max());
    let url = url.as_str();
    let args = ["--lcm-url", url, "--listen", "1.5"];
    let (code, v) = doctor(&ns.0, &args);
    assert_eq!(check(&v, "traffic")["status"], "ok", "a quiet port before the other session starts: {v}");
    assert_eq!(code, 0, "{v}");

    let _other = Kill(python_heartbeats(&ns.0, url, "other"));
    let (code, v) = doctor(&ns.0, &args);
    let traffic = check(&v, "traffic");
    assert_eq!(traffic["status"], "warn", "{v}");
    assert!(traffic["found"].as_str().unwrap().contains("1 other sender(s)"), "{v}");
    assert!(
        traffic["fix"].as_str().unwrap().starts_with("--lcm-url 'udpm://239.255.76.67:7884?ttl=0&"),
        "{v}"
    );
    assert_eq!(code, 0, "a warning passes: {v}");
    let senders = v["senders"].as_array().unwrap();
    assert_eq!(senders.len(), 1, "{v}");
    let heard = senders[0]["channels"]["HEARTBEAT_OTHER"].as_u64().unwrap();
    assert!((5..=20).contains(&heard), "about 15 heartbeats in 1.5 s, heard {heard}: {v}");
    assert_eq!(senders[0]["missing"], 0, "{v}");
    // Same host, same clock: the estimate is minus the latency, so at most zero and small.
    let clock = v["clock"].as_array().unwrap();
    assert_eq!(clock.len(), 1, "{v}");
    assert_eq!((clock[0]["local"].as_bool(), clock[0]["nodes"][0].as_str()), (Some(true), Some("other")));
    let off = clock[0]["offset_ms"].as_f64().unwrap();
    assert!((-100.0..=0.0).contains(&off), "offset {off} ms: {v}");
    assert_eq!(check(&v, "clock")["status"], "ok", "{v}");
    let (code, _) = doctor(&ns.0, &[&args[..], &["--strict"]].concat());
    assert_eq!(code, 1, "--strict fails on the warning");

    // A third process heartbeating as the same node: two sessions on one port.
    let _twin = Kill(python_heartbeats(&ns.0, url, "other"));
    let (code, v) = doctor(&ns.0, &args);
    let traffic = check(&v, "traffic");
    assert_eq!((code, traffic["status"].as_str()), (1, Some("fail")), "{v}");
    assert!(traffic["found"].as_str().unwrap().contains("node \"other\" heartbeats from"), "{v}");
}

#[test]
fn the_receive_buffer_check_reads_the_real_sysctl() {
    let ns = Netns::new("rmem");
    ip(&["-n", &ns.0, "route", "add", "224.0.0.0/4", "dev", "lo"]);
    let max = rmem_max();
    let url = |b: u64| format!("udpm://239.255.76.67:7883?ttl=0&recv_buf_size={b}");
    let (code, v) = doctor(&ns.0, &["--lcm-url", &url(max), "--listen", "0.2"]);
    assert_eq!((code, v["rmem_max"].as_u64()), (0, Some(max)), "{v}");
    let c = check(&v, "recv_buffer");
    assert_eq!(c["status"], "ok");
    assert!(
        c["found"].as_str().unwrap().contains(&format!("got {max}")),
        "the socket got what it asked: {v}"
    );

    let (code, v) = doctor(&ns.0, &["--lcm-url", &url(2 * max), "--listen", "0.2"]);
    let c = check(&v, "recv_buffer");
    assert_eq!((code, c["status"].as_str()), (1, Some("fail")), "{v}");
    assert_eq!(c["fix"].as_str().unwrap(), format!("sysctl -w net.core.rmem_max={}", 2 * max));
    let found = c["found"].as_str().unwrap();
    assert!(
        found.contains(&format!("net.core.rmem_max is {max}")) && found.contains(&format!("got {max}")),
        "{v}"
    );
}

/// `cdsp doctor --json` in each namespace at once.
fn doctors(runs: &[(&str, &[&str])]) -> Vec<(i32, Value)> {
    let children: Vec<Child> = runs
        .iter()
        .map(|(ns, args)| {
            Command::new("ip")
                .args(["netns", "exec", ns, env!("CARGO_BIN_EXE_cdsp"), "doctor", "--json"])
                .args(*args)
                .stdout(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    children
        .into_iter()
        .map(|c| {
            let out = c.wait_with_output().unwrap();
            (out.status.code().unwrap(), serde_json::from_slice(&out.stdout).unwrap())
        })
        .collect()
}

#[test]
fn doctors_on_two_hosts_see_both_directions_and_judge_ttl_and_clock_against_the_peer() {
    let p = common::prefix("dr");
    let topo = common::up(&p, &["--hosts", "2"]).unwrap();
    let (h1, h2) = (format!("{p}-h1"), format!("{p}-h2"));
    let lan = format!("udpm://239.255.76.67:7889?ttl=1&recv_buf_size={}", rmem_max());
    let args: &[&str] = &["--lcm-url", &lan, "--listen", "2"];
    let r = doctors(&[(&h1, args), (&h2, args)]);
    for ((code, v), peer) in r.iter().zip(["10.76.0.2", "10.76.0.1"]) {
        assert_eq!(*code, 0, "{v}");
        assert_eq!(check(v, "reach")["found"], format!("both directions work with {peer}"), "{v}");
        assert_eq!(check(v, "ttl")["status"], "ok", "{v}");
        assert!(
            check(v, "ttl")["found"].as_str().unwrap().contains(&format!("peers heard from {peer}")),
            "{v}"
        );
        let traffic = check(v, "traffic");
        assert_eq!(traffic["status"], "ok", "another doctor is not another session: {v}");
        assert!(traffic["found"].as_str().unwrap().ends_with("(and 1 other cdsp doctor(s))"), "{v}");
    }

    // Host 2 on ttl=0 while host 1's nodes (here a heartbeat publisher) and doctor use the LAN.
    let _node = Kill(python_heartbeats(&h1, &lan, "driver"));
    let local = format!("udpm://239.255.76.67:7889?ttl=0&recv_buf_size={}", rmem_max());
    let r = doctors(&[(&h1, args), (&h2, &["--lcm-url", &local, "--listen", "2"])]);
    let (code, v) = &r[1];
    assert_eq!(*code, 1, "{v}");
    let ttl = check(v, "ttl");
    assert_eq!(ttl["status"], "fail", "{v}");
    assert!(
        ttl["found"].as_str().unwrap().contains("peers on other hosts are on the bus (10.76.0.1)"),
        "{v}"
    );
    let reach = check(v, "reach");
    assert_eq!(reach["status"], "fail", "{v}");
    assert!(
        reach["found"]
            .as_str()
            .unwrap()
            .contains("one way only: this host hears 10.76.0.1, but 10.76.0.1 does not hear this host"),
        "{v}"
    );
    assert_eq!(reach["fix"].as_str().unwrap(), format!("--lcm-url '{}'", local.replace("ttl=0", "ttl=1")));
    // Host 1's clock, seen from host 2 (one kernel clock: minus the link's latency).
    let clock = v["clock"].as_array().unwrap();
    let c1 = clock.iter().find(|c| c["host"] == "10.76.0.1").unwrap_or_else(|| panic!("{v}"));
    assert_eq!((c1["local"].as_bool(), c1["nodes"][0].as_str()), (Some(false), Some("driver")), "{v}");
    let off = c1["offset_ms"].as_f64().unwrap();
    assert!((-100.0..=0.0).contains(&off), "offset {off} ms: {v}");
    assert_eq!(check(v, "clock")["status"], "ok", "{v}");
    assert_eq!(check(&r[0].1, "reach")["status"], "skip", "host 1 hears nothing of host 2: {}", r[0].1);
    topo.stop();
}
