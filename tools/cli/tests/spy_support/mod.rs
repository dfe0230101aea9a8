//! Shared by the `cdsp spy` tests: a headless spy child process, the Python publisher of known
//! traffic (PyPI `lcm`, a separate process on real udpm), and a guard that kills children.

#![allow(dead_code)]

use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap()
}

/// The test venv's Python (`CDSP_PYTHON`, else `<root>/.venv/bin/python`: tools/test makes it).
pub fn python() -> PathBuf {
    let p =
        std::env::var_os("CDSP_PYTHON").map(PathBuf::from).unwrap_or_else(|| root().join(".venv/bin/python"));
    assert!(p.exists(), "{} is missing: run tools/test (it creates the venv with lcm==1.5.3)", p.display());
    p
}

/// A udpm URL on this host for one test's own port.
pub fn url(port: u16) -> String {
    format!("udpm://239.255.76.67:{port}?ttl=0")
}

/// Kills a child process when dropped.
pub struct Guard(pub Child);

impl Drop for Guard {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// `cdsp spy --duration S --json` running, its socket bound.
pub struct JsonSpy {
    child: Guard,
    stderr: mpsc::Receiver<String>,
}

/// `program`, inside network namespace `ns` if given (`ip netns exec`, which execs it: the child
/// is the program itself).
pub fn command_in(ns: Option<&str>, program: impl AsRef<std::ffi::OsStr>) -> Command {
    match ns {
        None => Command::new(program),
        Some(ns) => {
            let mut c = Command::new("ip");
            c.args(["netns", "exec", ns]).arg(program);
            c
        }
    }
}

/// Starts the spy and waits until it listens.
pub fn spawn_spy(url: &str, duration: f64, extra: &[&str]) -> JsonSpy {
    spawn_spy_in(None, url, duration, extra)
}

/// [`spawn_spy`] inside network namespace `ns`.
pub fn spawn_spy_in(ns: Option<&str>, url: &str, duration: f64, extra: &[&str]) -> JsonSpy {
    let child = command_in(ns, env!("CARGO_BIN_EXE_cdsp"))
        .args(["spy", "--lcm-url", url, "--duration", &duration.to_string(), "--json"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start cdsp spy");
    let mut child = Guard(child);
    let (tx, stderr) = mpsc::channel();
    let err = child.0.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let first = stderr.recv_timeout(Duration::from_secs(20)).expect("cdsp spy said nothing within 20 s");
    assert!(first.starts_with("cdsp spy: listening on"), "cdsp spy did not start: {first}");
    JsonSpy { child, stderr }
}

impl JsonSpy {
    /// Sends SIGINT (the spy then stops listening and reports).
    pub fn interrupt(&self) {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(self.child.0.id() as i32, libc::SIGINT) };
    }

    /// Waits for the report: the JSON object and the spy's summary line.
    pub fn finish(mut self) -> (Value, String) {
        let mut out = String::new();
        std::io::Read::read_to_string(self.child.0.stdout.as_mut().unwrap(), &mut out).unwrap();
        let status = self.child.0.wait().unwrap();
        let rest: Vec<String> = self.stderr.iter().collect();
        assert!(status.success(), "cdsp spy failed ({status}): {rest:?}");
        assert_eq!(out.lines().count(), 1, "one JSON object on one line: {out}");
        let v: Value = serde_json::from_str(&out).unwrap_or_else(|e| panic!("not JSON ({e}): {out}"));
        (v, rest.join("\n"))
    }
}

/// One stream of the publisher: payloads published in order at `hz`.
pub struct Stream {
    pub channel: String,
    pub hz: f64,
    pub payloads: Vec<Vec<u8>>,
}

/// Starts the Python publisher of `streams` on `url`; the plan is written into `dir`.
pub fn publish(url: &str, streams: &[Stream], dir: &std::path::Path) -> Guard {
    publish_in(None, url, streams, dir)
}

/// [`publish`] inside network namespace `ns`.
pub fn publish_in(ns: Option<&str>, url: &str, streams: &[Stream], dir: &std::path::Path) -> Guard {
    let plan = serde_json::json!({
        "streams": streams.iter().map(|s| serde_json::json!({
            "channel": s.channel,
            "hz": s.hz,
            "payloads": s.payloads.iter().map(hex::encode).collect::<Vec<_>>(),
        })).collect::<Vec<_>>()
    });
    let file = dir.join("plan.json");
    std::fs::write(&file, plan.to_string()).unwrap();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/spy_support/publish.py");
    Guard(
        command_in(ns, python())
            .arg(script)
            .arg(url)
            .arg(&file)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start the Python publisher"),
    )
}

/// Waits for the publisher and returns its per-stream lines
/// `{"channel", "sent", "first", "last"}`.
pub fn published(mut p: Guard) -> Vec<Value> {
    let mut out = String::new();
    std::io::Read::read_to_string(p.0.stdout.as_mut().unwrap(), &mut out).unwrap();
    let status = p.0.wait().unwrap();
    assert!(status.success(), "the Python publisher failed ({status}): {out}");
    out.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// The report's entry for the sender whose port is `port`.
pub fn sender_by_port(report: &Value, port: u16) -> &Value {
    let senders = report["senders"].as_object().unwrap();
    let suffix = format!(":{port}");
    let hits: Vec<_> = senders.iter().filter(|(k, _)| k.ends_with(&suffix)).collect();
    assert_eq!(hits.len(), 1, "one sender on port {port}: {senders:?}");
    hits[0].1
}
