//! `cdsp lab` end to end over udpm: every node its own process, `lcm-logger` recording, a reduced
//! session (one task, few demos and trials). Two runs with the same seed must write the same
//! report (wall-clock fields aside) and the same sequence of messages on every channel (LCM's
//! reserved `LCM_` ones aside) of both
//! session logs, lcm-logger's `session.lcmlog` and the lockstep recorder's
//! `session.recorded.lcmlog` (payloads compared, not receive times). The second run is started
//! from the first one's `--print-spec` output with `--spec`, so the spec path gives the same
//! session as the flags. Needs
//! `liblcm_queue_shim.so` in the target directory (`cargo test --workspace` builds it, and so
//! does this package's dev-dependency on `lcm-queue-shim`). Ports: 7851, 7853 (and their ack ports 7852, 7854).

mod common;

use common::channels;
use lcmtypes::LcmMessage;
use nodes::lcm::eventlog::EventLog;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

const REDUCED: [&str; 9] =
    ["--tasks", "wire-insertion", "--demos", "3", "--trials", "2", "--seed", "1", "--record"];

/// Runs `cdsp lab ARGS --port PORT --out OUT` and returns its report without the wall time.
fn lab(args: &[&str], out: &Path, port: u16) -> serde_json::Value {
    let st = Command::new(env!("CARGO_BIN_EXE_cdsp"))
        .arg("lab")
        .args(args)
        .args(["--port", &port.to_string(), "--out"])
        .arg(out)
        .status()
        .unwrap();
    assert!(st.success(), "cdsp lab failed; logs in {}", out.join("logs").display());
    let mut r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    r.as_object_mut().unwrap().remove("wall_seconds");
    r.as_object_mut().unwrap().remove("resent");
    r
}

#[test]
fn reduced_lab_session_is_deterministic_and_succeeds() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    // Both runs write into the same directory (then moved to a and b), as a user re-running a
    // session would: the nodes' configurations name it, so the logs can match byte for byte.
    let run = dir.path().join("run");
    let ra = lab(&REDUCED, &run, 7851);
    std::fs::rename(&run, &a).unwrap();
    let printed = Command::new(env!("CARGO_BIN_EXE_cdsp"))
        .arg("lab")
        .args(REDUCED)
        .arg("--print-spec")
        .output()
        .unwrap();
    assert!(printed.status.success());
    let spec = dir.path().join("s.toml");
    std::fs::write(&spec, &printed.stdout).unwrap();
    let rb = lab(&["--spec", spec.to_str().unwrap()], &run, 7853);
    std::fs::rename(&run, &b).unwrap();
    assert_eq!(ra, rb, "same seed, same report (flags and spec)");
    // The session ran from the spec it wrote, and every node said how it was set up.
    let ran = std::fs::read_to_string(a.join("session.toml")).unwrap();
    assert!(ran.contains("port = 7851") && ran.contains("demos = 3"), "{ran}");
    let configs: BTreeMap<String, serde_json::Value> = EventLog::open(a.join("session.lcmlog"))
        .unwrap()
        .read_all()
        .unwrap()
        .into_iter()
        .filter(|e| e.channel.starts_with("CONFIG_"))
        .map(|e| {
            let c = lcmtypes::cdsp::NodeConfig::decode(&e.data).unwrap();
            (c.node.clone(), serde_json::json!({"seed": c.seed, "settings": serde_json::from_str::<serde_json::Value>(&c.settings).unwrap()}))
        })
        .collect();
    assert_eq!(
        configs.keys().map(String::as_str).collect::<Vec<_>>(),
        ["baxter_driver", "demo_logger", "demonstrator", "pose_generator", "session_recorder", "trainer"]
    );
    assert_eq!(configs["trainer"]["seed"], 1002);
    assert_eq!(configs["demonstrator"]["seed"], 1);
    assert_eq!(configs["demonstrator"]["settings"]["demos_per_task"], 3);
    assert_eq!(configs["trainer"]["settings"]["models"], run.join("models").display().to_string());
    let t = &ra["tasks"][0];
    assert_eq!(t["trials"], 2);
    assert_eq!(t["successes"], 2, "{t}");
    assert!(t["model_hash"].as_str().unwrap().len() == 64);
    // Both logs must match exactly between the runs: lcm-logger's (session.lcmlog: every message
    // it received, the queue shim preloaded so it drops none) and the lockstep recorder's.
    for log in ["session.lcmlog", "session.recorded.lcmlog"] {
        let (ca, cb) = (channels(&a, log), channels(&b, log));
        let total = |c: &BTreeMap<String, Vec<Vec<u8>>>| c.values().map(Vec::len).sum::<usize>();
        eprintln!(
            "{log}: {} messages on {} channels in run a, {} in run b",
            total(&ca),
            ca.len(),
            total(&cb)
        );
        assert!(
            ca.get("ENDPOINT_STATE").is_some_and(|v| v.len() > 1000),
            "{log}: the session was not recorded"
        );
        for ch in [
            "JOINT_STATE",
            "ENDPOINT_STATE",
            "POSE_COMMAND",
            "DEMONSTRATION",
            "POSE_MODEL",
            "PLAN_STATUS",
            "HEARTBEAT_BAXTER_DRIVER",
        ] {
            assert!(ca.get(ch).is_some_and(|v| !v.is_empty()), "{log}: {ch} missing");
        }
        assert_eq!(ca.keys().collect::<Vec<_>>(), cb.keys().collect::<Vec<_>>(), "{log}: channels");
        for (ch, va) in &ca {
            let vb = &cb[ch];
            let first = va.iter().zip(vb).position(|(x, y)| x != y);
            assert!(
                va.len() == vb.len() && first.is_none(),
                "{log}, {ch}: {} vs {} messages, first difference at {first:?}",
                va.len(),
                vb.len()
            );
        }
    }
    // What a user runs: `cdsp log diff` finds the two same-seed sessions identical (LCM's own
    // channels are out by its rule), and every node replays its run's log identically.
    let diff = Command::new(env!("CARGO_BIN_EXE_cdsp"))
        .args(["log", "diff"])
        .args([a.join("session.lcmlog"), b.join("session.lcmlog")])
        .output()
        .unwrap();
    assert_eq!(diff.status.code(), Some(0), "{}", String::from_utf8_lossy(&diff.stdout));
    for node in ["baxter_driver", "demo_logger", "trainer", "pose_generator", "demonstrator"] {
        let out = Command::new(env!("CARGO_BIN_EXE_cdsp"))
            .args(["replay", a.join("session.lcmlog").to_str().unwrap(), "--node", node, "--json"])
            .output()
            .unwrap();
        let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_default();
        assert_eq!(out.status.code(), Some(0), "{node}: {r} {}", String::from_utf8_lossy(&out.stderr));
        assert!(
            r["outputs_replayed"].as_u64() > Some(0) && r["outputs_replayed"] == r["outputs_recorded"],
            "{r}"
        );
    }
    // Both logs describe their own types: the catalog comes before any node's message.
    for log in ["session.lcmlog", "session.recorded.lcmlog"] {
        let events = EventLog::open(a.join(log)).unwrap().read_all().unwrap();
        let first =
            events.iter().position(|e| !matches!(e.channel.as_str(), "LCM_LOGGER_PROBE" | "LCM_SELF_TEST"));
        let cat = &events[first.unwrap()];
        assert_eq!(cat.channel, lcmtypes::catalog::CHANNEL, "{log}: the first event is not the type catalog");
        assert_eq!(cat.data, lcmtypes::catalog::this_build_bytes(0), "{log}");
        assert_eq!(events.iter().filter(|e| e.channel == lcmtypes::catalog::CHANNEL).count(), 1, "{log}");
    }
    for f in [
        "report.md",
        "plots/wire-insertion_3d.svg",
        "plots/wire-insertion_quaternion.svg",
        "models/wire-insertion.json",
    ] {
        assert!(a.join(f).exists(), "{f} not written");
    }
}

/// `cdsp lab --spec FILE` with FILE holding `text`: the exit status and stderr.
fn with_spec(text: &str) -> (bool, String) {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("bad.toml");
    std::fs::write(&spec, text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_cdsp"))
        .args(["lab", "--spec"])
        .arg(&spec)
        .args(["--out"])
        .arg(dir.path().join("out"))
        .output()
        .unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn lab_refuses_a_bad_spec_naming_the_key() {
    let (ok, err) = with_spec(
        "seed = 1
trails = 5
",
    );
    assert!(!ok && err.contains("bad.toml: key `trails`: unknown field `trails`"), "{err}");
    let (ok, err) = with_spec(
        "[nodes.trainer.settings]
models = 3
",
    );
    assert!(!ok && err.contains("key `nodes.trainer.settings.models`: invalid type: integer `3`"), "{err}");
    let (ok, err) = with_spec(
        "tasks = [\"wire-insertion\", \"juggling\"]
",
    );
    assert!(
        !ok && err.contains("key `tasks[1]`: unknown task \"juggling\"; tasks are: wire-insertion"),
        "{err}"
    );
    let (ok, err) = with_spec("this is not toml");
    assert!(!ok && err.contains("bad.toml"), "{err}");
}

#[test]
fn print_spec_prints_the_default_session_edited_by_the_flags() {
    let out = Command::new(env!("CARGO_BIN_EXE_cdsp")).args(["lab", "--print-spec"]).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let default = nodes::lab::spec::SessionSpec::from_toml(&text, "printed").unwrap();
    assert_eq!(default, nodes::lab::spec::SessionSpec::default());
    let out = Command::new(env!("CARGO_BIN_EXE_cdsp"))
        .args(["lab", "--print-spec", "--seed", "4", "--trials", "7", "--push-at", "1.5", "--realtime"])
        .output()
        .unwrap();
    let s =
        nodes::lab::spec::SessionSpec::from_toml(&String::from_utf8(out.stdout).unwrap(), "edited").unwrap();
    assert_eq!((s.seed, s.trials, s.mode), (4, 7, nodes::lab::spec::RunMode::Realtime));
    assert_eq!(s.nodes.demonstrator.settings.push.unwrap().at_s, 1.5);
}

#[test]
fn lab_rejects_bad_arguments_clearly() {
    let out = Command::new(env!("CARGO_BIN_EXE_cdsp"))
        .args(["lab", "--tasks", "juggling", "--out", "/tmp/never"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("juggling") && err.contains("wire-insertion"), "{err}");
}
