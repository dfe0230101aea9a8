//! Shared by the tests that build emulated hosts with `cdsp netns up` and run Python `lcm`
//! (the workspace's `.venv`) inside them.

#![allow(dead_code)] // each test file uses a part

use lcmtypes::LcmMessage;
use nodes::lcm::eventlog::EventLog;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};

pub fn cdsp() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cdsp"))
}

pub fn prefix(tag: &str) -> String {
    format!("cdspt-n{}{tag}", std::process::id())
}

pub fn namespaces(prefix: &str) -> Vec<String> {
    let out = Command::new("ip").args(["netns", "list"]).output().unwrap();
    let mut v: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .filter(|n| n.starts_with(&format!("{prefix}-")))
        .map(String::from)
        .collect();
    v.sort();
    v
}

/// A running `cdsp netns up`; interrupted (and its names cleaned) on drop.
pub struct Up {
    pub child: Child,
    pub prefix: String,
    pub printed: Vec<String>,
}

pub fn up(prefix: &str, extra: &[&str]) -> Result<Up, String> {
    let mut child = cdsp()
        .args(["netns", "up", "--name", prefix])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut printed = Vec::new();
    for line in BufReader::new(child.stdout.take().unwrap()).lines() {
        let line = line.unwrap();
        let ready = line.starts_with("ready:");
        printed.push(line);
        if ready {
            return Ok(Up { child, prefix: prefix.into(), printed });
        }
    }
    let out = child.wait_with_output().unwrap();
    Err(format!("{}{}", printed.join("\n"), String::from_utf8_lossy(&out.stderr)))
}

impl Up {
    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, sig) };
    }

    /// SIGINT, then what it printed on stderr.
    pub fn stop(mut self) -> String {
        self.signal(libc::SIGINT);
        let st = self.child.wait().unwrap();
        let mut err = String::new();
        std::io::Read::read_to_string(self.child.stderr.as_mut().unwrap(), &mut err).unwrap();
        assert!(st.success(), "cdsp netns up after SIGINT: {st}: {err}");
        err
    }
}

impl Drop for Up {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            self.signal(libc::SIGINT);
            let _ = self.child.wait();
        }
        let _ = cdsp().args(["netns", "down", "--name", &self.prefix]).output();
    }
}

pub fn python() -> PathBuf {
    let py = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python");
    assert!(py.exists(), "{} is missing (tools/setup.sh makes the .venv with lcm)", py.display());
    py
}

/// `python -c script args…` inside namespace `ns`.
pub fn in_ns(ns: &str, script: &str, args: &[&str]) -> Command {
    let mut c = Command::new("ip");
    c.args(["netns", "exec", ns]).arg(python()).args(["-c", script]).args(args);
    c
}

/// Every channel's payloads in `out/log`, with the run's own directory `out` masked out (the
/// session recorder's heartbeat says where it writes: `.../a/...` in one run, `.../b/...` in the
/// other).
pub fn channels(out: &Path, log: &str) -> BTreeMap<String, Vec<Vec<u8>>> {
    let dir = out.display().to_string().into_bytes();
    let mask = |mut d: Vec<u8>| {
        let mut i = 0;
        while i + dir.len() <= d.len() {
            if d[i..i + dir.len()] == dir[..] {
                d[i..i + dir.len()].fill(b'#');
                i += dir.len();
            } else {
                i += 1;
            }
        }
        d
    };
    let mut m: BTreeMap<String, Vec<Vec<u8>>> = BTreeMap::new();
    // The session's stream: each clock once, repairs folded into their channels, no requests
    // (nodes::runtime::lockstep::repair).
    let events = EventLog::open(out.join(log)).unwrap().read_all().unwrap();
    for mut e in nodes::runtime::lockstep::repair::session_stream(events).events {
        // LCM's own traffic (its udpm self-test, the logger probe) is sent at times of each
        // process's own; the rule `cdsp log diff` uses keeps it out. Everything else counts,
        // the lockstep start-up included: its warm-up clocks travel on the ack URL.
        if e.channel == "SIM_CLOCK" {
            let c = lcmtypes::cdsp::SimClock::decode(&e.data).unwrap();
            assert_ne!(
                c.tick,
                nodes::runtime::lockstep::WARMUP_TICK,
                "{log}: a warm-up clock on the session URL"
            );
            // The clock's `lasts` hash the channels' last payloads, some of which name the run
            // directory masked below: compare the clock without them.
            let c = lcmtypes::cdsp::SimClock { lasts: vec![0; c.lasts.len()], ..c };
            e.data = c.encode().unwrap();
        }
        if !(e.channel.starts_with("LCM_") || e.channel.starts_with("#!")) {
            m.entry(e.channel).or_default().push(mask(e.data));
        }
    }
    m
}
