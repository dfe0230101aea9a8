//! `cdsp log merge` on real logs of two hosts: `cdsp netns up --hosts 2`, an `lcm-logger` on each
//! host, a Python `lcm` publisher of `heartbeat_t` on host 1 and one of a stream on host 2 (so
//! each log holds both, as on a LAN). The hosts share a kernel clock, so host 2's clock is made
//! 5 s fast by shifting its log (`cdsp log merge b --offset b=5`); the merge must find −5 s from
//! the heartbeats, write every message once on host 1's timeline, and refuse bad input without
//! leaving a file. Needs root, iproute2 and `lcm-logger` (liblcm-bin). Port 7887.

mod common;

use common::{cdsp, in_ns, prefix, up};
use lcmtypes::{cdsp as types, LcmMessage};
use nodes::lcm::eventlog::{EventLog, LogEvent};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

const URL: &str = "udpm://239.255.76.67:7887?ttl=1&recv_buf_size=2097152";
const N: usize = 30;

const PUBLISH: &str = r#"
import lcm, struct, sys, time
url, channel, template, n = sys.argv[1], sys.argv[2], bytearray(bytes.fromhex(sys.argv[3])), int(sys.argv[4])
lc = lcm.LCM(url)
for i in range(n):
    data = bytearray(template)
    if channel.startswith("HEARTBEAT_"):
        # utime, then the string node (int32 length + bytes + NUL), state, status, then sequence.
        data[8:16] = struct.pack(">q", int(time.time() * 1e6))
        at = 16 + 4 + struct.unpack(">i", data[16:20])[0] + 4
        at += 4 + struct.unpack(">i", data[at:at + 4])[0]
        data[at:at + 8] = struct.pack(">q", i)
    else:
        data = struct.pack(">i", i) + bytes(data)
    lc.publish(channel, bytes(data))
    time.sleep(0.05)
"#;

fn logger(ns: &str, path: &Path) -> Child {
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_cdsp"));
    let shim = nodes::lcm::logger::find_queue_shim(exe.parent().unwrap()).unwrap();
    Command::new("ip")
        .args(["netns", "exec", ns, "env"])
        .arg(format!("LD_PRELOAD={}", shim.display()))
        .args(["lcm-logger", &format!("--lcm-url={URL}"), "-f", "-q"])
        .arg(path)
        .stdout(Stdio::null())
        .spawn()
        .expect("lcm-logger (liblcm-bin)")
}

/// A child killed on drop if it still runs (a failed assertion must not leave loggers behind).
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn read(path: &Path) -> Vec<LogEvent> {
    EventLog::open(path).unwrap().read_all().unwrap()
}

fn on(events: &[LogEvent], channel: &str) -> Vec<LogEvent> {
    events.iter().filter(|e| e.channel == channel).cloned().collect()
}

fn merge(args: &[&str]) -> Output {
    cdsp().args(["log", "merge"]).args(args).output().unwrap()
}

fn stdout(o: &Output) -> String {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Two real logs a.lcmlog (host 1) and b.lcmlog (host 2) holding the same messages.
fn record(dir: &Path) -> (PathBuf, PathBuf) {
    let p = prefix("m");
    let topo = up(&p, &["--hosts", "2"]).unwrap();
    let (a, b) = (dir.join("a.lcmlog"), dir.join("b.lcmlog"));
    let mut loggers = [Proc(logger(&format!("{p}-h1"), &a)), Proc(logger(&format!("{p}-h2"), &b))];
    // Both loggers listen once a probe published from host 1 is in their files (lcm-logger
    // flushes every 100 ms).
    let probe = Proc(in_ns(&format!("{p}-h1"), PUBLISH, &[URL, "CDSPT_PROBE", "00", "600"]).spawn().unwrap());
    let t0 = std::time::Instant::now();
    while ![&a, &b].iter().all(|f| std::fs::metadata(f).is_ok_and(|m| m.len() > 0)) {
        assert!(t0.elapsed().as_secs() < 30, "the loggers did not start");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    drop(probe);
    let hb = types::Heartbeat { node: "driver".into(), status: "ok".into(), ..Default::default() };
    let hex = |d: &[u8]| d.iter().map(|b| format!("{b:02x}")).collect::<String>();
    let n = N.to_string();
    let mut pubs = [
        in_ns(&format!("{p}-h1"), PUBLISH, &[URL, "HEARTBEAT_DRIVER", &hex(&hb.encode().unwrap()), &n])
            .spawn()
            .unwrap(),
        in_ns(&format!("{p}-h2"), PUBLISH, &[URL, "STREAM_B", &hex(b"payload"), &n]).spawn().unwrap(),
    ];
    for c in &mut pubs {
        assert!(c.wait().unwrap().success());
    }
    std::thread::sleep(std::time::Duration::from_millis(300));
    for l in &mut loggers {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(l.0.id() as i32, libc::SIGINT) };
        l.0.wait().unwrap();
    }
    topo.stop();
    for f in [&a, &b] {
        let ev = read(f);
        assert_eq!((on(&ev, "HEARTBEAT_DRIVER").len(), on(&ev, "STREAM_B").len()), (N, N), "{}", f.display());
    }
    (a, b)
}

#[test]
fn logs_of_two_hosts_merge_onto_one_timeline_with_every_message_once() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let (a, b) = record(d);
    let s = |p: &Path| p.display().to_string();
    let b5 = d.join("b_fast.lcmlog");
    let said = stdout(&merge(&[&s(&b), "-o", &s(&b5), "--offset", &format!("{}=5", s(&b))]));
    assert!(said.contains("offset +5.000000 s (given)"), "{said}");
    let (eb, eb5) = (read(&b), read(&b5));
    assert_eq!(eb.len(), eb5.len());
    assert!(eb.iter().zip(&eb5).all(|(x, y)| y.timestamp == x.timestamp + 5_000_000 && x.data == y.data));

    let m = d.join("merged.lcmlog");
    let said = stdout(&merge(&[&s(&a), &s(&b5), "-o", &s(&m)]));
    eprintln!("{said}");
    let line = said.lines().find(|l| l.contains("b_fast.lcmlog: offset")).unwrap();
    assert!(line.contains(&format!("estimated from {N} heartbeats shared with {}", s(&a))), "{said}");
    let off: f64 = line.split("offset ").nth(1).unwrap().split(' ').next().unwrap().parse().unwrap();
    assert!((off + 5.0).abs() < 0.01, "estimated {off} s for a 5 s fast clock: {said}");

    let ea = read(&a);
    let em = read(&m);
    assert!(em.windows(2).all(|w| w[0].timestamp <= w[1].timestamp), "one timeline, in order");
    // Every message once, at (about) the time host 1 received it.
    let first_time: BTreeMap<&[u8], i64> = ea.iter().map(|e| (&e.data[..], e.timestamp)).collect();
    for ch in ["HEARTBEAT_DRIVER", "STREAM_B"] {
        let got = on(&em, ch);
        assert_eq!(got.len(), N, "{ch}");
        for e in &got {
            let ta = first_time[&e.data[..]];
            assert!((e.timestamp - ta).abs() < 10_000, "{ch}: {} vs host 1's {ta}", e.timestamp);
        }
    }
    let dups = ea.len() + eb5.len() - em.len();
    assert!(said.contains(&format!("{} events from 2 logs ({dups} duplicates", em.len())), "{said}");
    assert!(dups >= 2 * N, "host 2's copies of both streams are dropped: {said}");

    // Without deduplication both copies stay; without estimation host 2's events stay 5 s late.
    let all = d.join("all.lcmlog");
    stdout(&merge(&[&s(&a), &s(&b5), "-o", &s(&all), "--keep-duplicates"]));
    assert_eq!(read(&all).len(), ea.len() + eb.len());
    let raw = d.join("raw.lcmlog");
    let said = stdout(&merge(&[&s(&a), &s(&b5), "-o", &s(&raw), "--no-auto-offset"]));
    assert!(said.contains("not estimated"), "{said}");
    let er = read(&raw);
    assert_eq!(on(&er, "STREAM_B").len(), 2 * N, "5 s apart, the copies are not taken for one message");
}

#[test]
fn bad_input_is_refused_and_leaves_no_output() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let a = d.join("a.lcmlog");
    let mut w = EventLog::create(&a).unwrap();
    for i in 0..3 {
        w.write(&LogEvent { eventnum: 0, timestamp: i, channel: "X".into(), data: vec![i as u8; 8] })
            .unwrap();
    }
    drop(w);
    let bytes = std::fs::read(&a).unwrap();
    let cut = d.join("cut.lcmlog");
    std::fs::write(&cut, &bytes[..bytes.len() - 3]).unwrap();
    let s = |p: &Path| p.display().to_string();
    let out = d.join("out.lcmlog");
    for (args, why) in [
        (vec![s(&a), s(&cut), "-o".into(), s(&out)], format!("{}: truncated", s(&cut))),
        (vec![s(&a), "-o".into(), s(&a)], "would overwrite a log it reads".into()),
        (
            vec![s(&a), "-o".into(), s(&out), "--offset".into(), "nope.lcmlog=1".into()],
            "nope.lcmlog is not one of the logs".into(),
        ),
    ] {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = merge(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(&why), "{args:?}: {err}");
        assert!(!out.exists() && !d.join("out.lcmlog.partial").exists(), "{args:?} left a file");
    }
    assert_eq!(std::fs::read(&a).unwrap(), bytes, "the input is untouched");
    // --lenient merges what can be read.
    let said = stdout(&merge(&[&s(&a), &s(&cut), "-o", &s(&out), "--lenient", "--keep-duplicates"]));
    assert!(said.contains("5 events from 2 logs"), "{said}");
}
