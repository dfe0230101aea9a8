//! Kill tests: `cdsp lab` restarts a node killed with `kill -9` during a session and the session
//! completes with nothing accepted lost. One reduced lockstep session per node (one task, 3
//! demonstrations, 2 trials, seed 1): the trainer during its training, the demo logger during a
//! recording, the generator during a trial. The moment comes from the session's own progress
//! (the trainer's journal on disk holding the request it answered "queued"; the node's status
//! file, `OUT/logs/<node>.status`, naming the recording or the plan); the process is the child
//! whose command line is the node's binary with `--spec OUT/session.toml`. Each asserts every trial
//! accounted for, the demonstrations and model on disk, every acknowledged request answered, and
//! `report.json`'s `restarts` naming what was repeated. The trainer's test also runs live
//! (`--realtime`, acknowledged delivery: the restarted trainer answers over the same re-sending
//! channels). Ports 7941, 7943, 7945, 7947 (and their ack ports); run inside a network namespace
//! of its own like every udpm test.

mod common;

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

const REDUCED: [&str; 8] = ["--tasks", "wire-insertion", "--demos", "3", "--trials", "2", "--seed", "1"];

/// Starts the reduced session on `port` into `out`.
fn start(out: &Path, port: u16) -> Child {
    start_with(out, port, &[])
}

/// As [`start`], with more `cdsp lab` flags.
fn start_with(out: &Path, port: u16, extra: &[&str]) -> Child {
    common::cdsp()
        .arg("lab")
        .args(REDUCED)
        .args(extra)
        .args(["--port", &port.to_string(), "--out"])
        .arg(out)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap()
}

/// The pids of the processes running `node`'s binary with this session's spec.
fn node_pids(node: &str, out: &Path) -> Vec<i32> {
    let want = format!("/{node}\0--spec\0{}\0", out.join("session.toml").display());
    std::fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<i32>().ok())
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .is_ok_and(|c| String::from_utf8_lossy(&c).contains(&want))
        })
        .collect()
}

/// Waits (at most 60 s, while the session runs) until `ready` holds, then kills `node` with
/// SIGKILL; returns the pid killed.
fn kill_when(session: &mut Child, node: &str, out: &Path, ready: impl Fn() -> bool) -> i32 {
    let t0 = Instant::now();
    while !ready() {
        assert!(session.try_wait().unwrap().is_none(), "the session ended before the moment to kill {node}");
        assert!(t0.elapsed() < Duration::from_secs(60), "the moment to kill {node} never came");
        std::thread::sleep(Duration::from_millis(10));
    }
    let pids = node_pids(node, out);
    assert_eq!(pids.len(), 1, "one {node} process of this session: {pids:?}");
    // SAFETY: kill(2) with a pid read from /proc just now.
    assert_eq!(unsafe { libc::kill(pids[0], libc::SIGKILL) }, 0);
    pids[0]
}

/// Waits for the session (at most 90 s more) and returns its report.
fn finish(mut session: Child, out: &Path, killed: (&str, i32)) -> Value {
    let t0 = Instant::now();
    let st = loop {
        if let Some(st) = session.try_wait().unwrap() {
            break st;
        }
        if t0.elapsed() > Duration::from_secs(90) {
            let _ = session.kill();
            panic!("the session did not end within 90 s of the kill; logs in {}", out.join("logs").display());
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(st.success(), "cdsp lab failed after the kill; logs in {}", out.join("logs").display());
    let (node, pid) = killed;
    let restarted = node_pids(node, out);
    assert!(!restarted.contains(&pid), "the killed {node} is gone");
    let log = std::fs::read_to_string(out.join("logs").join(format!("{node}.log"))).unwrap();
    assert!(log.contains(&format!("cdsp lab: {node} restarted")), "{node}.log:\n{log}");
    serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap()
}

/// Every trial accounted for and successful, the three demonstrations and the model on disk, and
/// the demonstrations the report counts.
fn complete(r: &Value, out: &Path) {
    let t = &r["tasks"][0];
    assert_eq!((t["trials"].as_u64(), t["successes"].as_u64()), (Some(2), Some(2)), "{r}");
    assert_eq!(t["demos"], 3, "{r}");
    let demos: Vec<PathBuf> =
        (1..=3).map(|i| out.join(format!("demos/wire-insertion/demo_{i}.json"))).collect();
    assert!(demos.iter().all(|d| d.is_file()), "the demonstrations are on disk");
    let stored = out.join("trainer_demos/wire-insertion");
    assert_eq!(std::fs::read_dir(stored).unwrap().count(), 3, "the trainer kept the three");
    let model = std::fs::read_to_string(out.join("models/wire-insertion.json")).unwrap();
    let hash = t["model_hash"].as_str().unwrap();
    assert!(hash.len() >= 12 && model.contains(hash), "the model on disk is the one reported ({hash})");
}

fn contains(path: &Path, text: &str) -> bool {
    std::fs::read_to_string(path).is_ok_and(|s| s.contains(text))
}

#[test]
fn a_trainer_killed_during_training_answers_the_request_it_had_accepted() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s");
    let mut session = start(&out, 7941);
    let journal = out.join("state/trainer/journal.json");
    // The journal holds the request once it is accepted (before the "queued" answer); training
    // begins at the trainer's next tick and lasts seconds.
    let pid = kill_when(&mut session, "trainer", &out, || {
        contains(&journal, "request_id") && !out.join("models/wire-insertion.json").exists()
    });
    let r = finish(session, &out, ("trainer", pid));
    complete(&r, &out);
    assert_eq!(r["restarts"]["trainer"]["restarts"], 1, "{r}");
    assert_eq!(r["restarts"]["trainer"]["retrained_requests"], 1, "{r}");
    let t = &r["tasks"][0];
    assert!(t["training"].as_str().unwrap().starts_with("certified and published"), "{r}");
    // Answered, so no longer owed.
    assert!(!contains(&journal, "request_id"), "{}", std::fs::read_to_string(&journal).unwrap());
}

#[test]
fn a_live_trainer_killed_during_training_answers_the_request_it_had_accepted() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s");
    let mut session = start_with(&out, 7947, &["--realtime"]);
    let journal = out.join("state/trainer/journal.json");
    let pid = kill_when(&mut session, "trainer", &out, || {
        contains(&journal, "request_id") && !out.join("models/wire-insertion.json").exists()
    });
    let r = finish(session, &out, ("trainer", pid));
    complete(&r, &out);
    assert_eq!(r["mode"], "realtime", "{r}");
    assert_eq!(r["restarts"]["trainer"]["restarts"], 1, "{r}");
    assert_eq!(r["restarts"]["trainer"]["retrained_requests"], 1, "{r}");
    assert!(r.get("unacknowledged").is_none(), "a message was given up: {r}");
}

#[test]
fn a_demo_logger_killed_during_a_recording_loses_only_that_recording() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s");
    let mut session = start(&out, 7943);
    let status = out.join("logs/demo_logger.status");
    let pid = kill_when(&mut session, "demo_logger", &out, || contains(&status, "recording demo 2 of"));
    let r = finish(session, &out, ("demo_logger", pid));
    complete(&r, &out);
    assert_eq!(r["restarts"]["demo_logger"]["restarts"], 1, "{r}");
    assert_eq!(r["restarts"]["demo_logger"]["re_recorded_demonstrations"], 1, "{r}");
    assert!(r["restarts"].get("trainer").is_none(), "{r}");
}

#[test]
fn a_generator_killed_during_a_trial_comes_back_with_its_model_and_the_trial_is_repeated() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s");
    let mut session = start(&out, 7945);
    let status = out.join("logs/pose_generator.status");
    let pid = kill_when(&mut session, "pose_generator", &out, || contains(&status, ": plan "));
    let r = finish(session, &out, ("pose_generator", pid));
    complete(&r, &out);
    assert_eq!(r["restarts"]["pose_generator"]["restarts"], 1, "{r}");
    assert_eq!(r["restarts"]["pose_generator"]["repeated_trials"], 1, "{r}");
    let log = std::fs::read_to_string(out.join("logs/pose_generator.log")).unwrap();
    assert!(log.contains("models reloaded from disk: [\"wire-insertion\"]"), "{log}");
}
