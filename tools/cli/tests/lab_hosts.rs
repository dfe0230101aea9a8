//! `cdsp lab --hosts 3`: the reduced session of `lab.rs` spread over three emulated hosts
//! (network namespaces `PREFIX-h1..h3` on one bridge, made and removed by the command) gives the
//! same report, the same models and demonstrations on disk, and the same recorded session as on
//! one host. Also: `cdsp lab --systemd` and `cdsp node`. Needs root (namespaces) and runs inside
//! the caller's namespace for the one-host run. Ports 7911, 7913 (and their ack ports).

mod common;

use common::channels;
use std::path::Path;

const REDUCED: [&str; 9] =
    ["--tasks", "wire-insertion", "--demos", "3", "--trials", "2", "--seed", "1", "--record"];

/// Runs `cdsp lab REDUCED EXTRA --port PORT --out OUT`; its report without the wall time and
/// the re-sent counts, and those counts.
fn lab(extra: &[&str], out: &Path, port: u16) -> (serde_json::Value, serde_json::Value) {
    let st = common::cdsp()
        .arg("lab")
        .args(REDUCED)
        .args(extra)
        .args(["--port", &port.to_string(), "--out"])
        .arg(out)
        .status()
        .unwrap();
    assert!(st.success(), "cdsp lab {extra:?} failed; logs in {}", out.join("logs").display());
    let mut r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    r.as_object_mut().unwrap().remove("wall_seconds");
    let resent = r.as_object_mut().unwrap().remove("resent").expect("report.json has a resent object");
    (r, resent)
}

/// Every file under `dir` (recursively) with its bytes, by relative path.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(root: &Path, d: &Path, v: &mut Vec<(String, Vec<u8>)>) {
        for e in std::fs::read_dir(d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, v);
            } else {
                v.push((p.strip_prefix(root).unwrap().display().to_string(), std::fs::read(&p).unwrap()));
            }
        }
    }
    let mut v = Vec::new();
    walk(dir, dir, &mut v);
    v.sort();
    v
}

/// Asserts that two runs recorded the same messages on every channel of `log`.
fn same_channels(a: &Path, b: &Path, log: &str) {
    let (ca, cb) = (channels(a, log), channels(b, log));
    assert!(ca.get("ENDPOINT_STATE").is_some_and(|v| v.len() > 1000), "{log}: the session was not recorded");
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

#[test]
fn a_session_over_three_emulated_hosts_matches_the_same_session_on_one() {
    let dir = tempfile::tempdir().unwrap();
    // Names of one length: the logs are compared with the run directory masked out.
    let (one, three) = (dir.path().join("a"), dir.path().join("b"));
    let prefix = common::prefix("lh");
    let (r1, _) = lab(&[], &one, 7911);
    let (r3, _) = lab(&["--hosts", "3", "--netns-prefix", &prefix], &three, 7913);
    assert_eq!(r1, r3, "one host and three hosts: the same report");
    assert_eq!(r3["tasks"][0]["successes"], 2, "{r3}");
    assert!(common::namespaces(&prefix).is_empty(), "the emulated hosts were not removed");
    // The placement ran as the default spread says, and every node found its peers.
    let ran = std::fs::read_to_string(three.join("session.toml")).unwrap();
    for (node, host) in [("trainer", 2), ("pose_generator", 3), ("demo_logger", 3), ("baxter_driver", 1)] {
        let key = format!("[nodes.{node}]\nhost = \"{prefix}-h{host}\"");
        assert!(ran.contains(&key), "{key} not in\n{ran}");
    }
    assert!(ran.contains("ttl = 1"), "{ran}");
    for d in ["models", "demos"] {
        let (a, b) = (files(&one.join(d)), files(&three.join(d)));
        assert!(!a.is_empty(), "{d} is empty");
        assert_eq!(a, b, "{d}: the same files with the same bytes");
    }
    // lcm-logger beside the driver heard every host; the recorder followed the same ticks.
    for log in ["session.lcmlog", "session.recorded.lcmlog"] {
        same_channels(&one, &three, log);
    }
}

#[test]
fn with_3_percent_loss_on_every_link_the_session_is_the_same_and_the_report_says_what_was_resent() {
    let dir = tempfile::tempdir().unwrap();
    let (one, lossy) = (dir.path().join("a"), dir.path().join("b"));
    let prefix = common::prefix("ll");
    let (r1, _) = lab(&[], &one, 7931);
    let (r3, resent) = lab(&["--hosts", "3", "--loss", "3", "--netns-prefix", &prefix], &lossy, 7933);
    assert_eq!(r1, r3, "lossless on one host and 3 % loss over three: the same report");
    assert!(common::namespaces(&prefix).is_empty(), "the emulated hosts were not removed");
    let resent = resent.as_object().unwrap();
    let messages: u64 =
        resent.iter().filter(|(k, _)| *k != "SIM_CLOCK").map(|(_, v)| v.as_u64().unwrap()).sum();
    eprintln!("re-sent: {resent:?}");
    assert!(messages > 0, "3 % loss and nothing re-sent: {resent:?}");
    for d in ["models", "demos"] {
        assert_eq!(files(&one.join(d)), files(&lossy.join(d)), "{d}: the same files with the same bytes");
    }
    // The session's stream (repeated clocks dropped, repairs folded in) is the lossless one.
    for log in ["session.lcmlog", "session.recorded.lcmlog"] {
        same_channels(&one, &lossy, log);
    }
}

#[test]
fn systemd_units_per_host_and_the_per_host_command() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("lab.toml");
    std::fs::write(
        &spec,
        "record = true\n[lcm]\nport = 7915\nttl = 1\n[nodes.trainer]\nhost = \"ws\"\n[nodes.baxter_driver]\nhost = \"robot\"\n\
         [nodes.demonstrator]\nhost = \"robot\"\n[nodes.session_recorder]\nhost = \"robot\"\n\
         [nodes.pose_generator]\nhost = \"robot\"\n[nodes.demo_logger]\nhost = \"robot\"\n",
    )
    .unwrap();
    let units = dir.path().join("units");
    let out =
        common::cdsp().args(["lab", "--spec"]).arg(&spec).arg("--systemd").arg(&units).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let names = |h: &str| {
        let mut v: Vec<String> = std::fs::read_dir(units.join(h))
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    assert_eq!(names("ws"), ["cdsp-trainer.service"]);
    assert_eq!(
        names("robot"),
        [
            "cdsp-baxter_driver.service",
            "cdsp-demo_logger.service",
            "cdsp-demonstrator.service",
            "cdsp-lcm-logger.service",
            "cdsp-pose_generator.service",
            "cdsp-session_recorder.service"
        ]
    );
    let trainer = std::fs::read_to_string(units.join("ws/cdsp-trainer.service")).unwrap();
    let written = units.join("session.toml");
    let bin = Path::new(env!("CARGO_BIN_EXE_cdsp")).parent().unwrap().canonicalize().unwrap();
    assert!(
        trainer.contains(&format!(
            "ExecStart={} --spec {}\n",
            bin.join("trainer").display(),
            written.display()
        )),
        "{trainer}"
    );
    let s = nodes::lab::spec::SessionSpec::load(&written).unwrap();
    assert_eq!((s.lcm.port, s.host(nodes::lab::registry::LabNode::Trainer)), (Some(7915), "ws"));
    assert!(s.out.is_absolute());
    // Without a port the hosts could not agree on one.
    std::fs::write(&spec, "").unwrap();
    let out =
        common::cdsp().args(["lab", "--spec"]).arg(&spec).arg("--systemd").arg(&units).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("fixed port"), "{err}");
    std::fs::write(&spec, "[lcm]\nttl = 1\nport = 7915\n[nodes.trainer]\nhost = \"ws\"\n").unwrap();
    // The per-host command: a node by name, refusing unknown names and bad specs.
    let out = common::cdsp().args(["node", "juggler", "--spec"]).arg(&spec).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("unknown node \"juggler\"") && err.contains("trainer"),
        "{err}"
    );
    std::fs::write(&spec, "trails = 1\n").unwrap();
    let out = common::cdsp().args(["node", "trainer", "--spec"]).arg(&spec).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("key `trails`"), "{err}");
}

/// Every message of `log` per channel, as recorded (no folding: a live session has no repairs).
fn raw_channels(log: &Path) -> std::collections::BTreeMap<String, Vec<Vec<u8>>> {
    let mut m: std::collections::BTreeMap<String, Vec<Vec<u8>>> = Default::default();
    for e in nodes::lcm::eventlog::EventLog::open(log).unwrap().read_all().unwrap() {
        m.entry(e.channel).or_default().push(e.data);
    }
    m
}

/// A live session (`--realtime`, every node on its host's wall clock) over three hosts with
/// 20 % loss on every link: the reliable channels are acknowledged and re-sent, so it completes
/// with nothing lost; the report counts the re-sent copies; the session recorder (de-duplicating)
/// wrote each reliable message once while lcm-logger's log of the bus holds the copies. (20 %,
/// not 3 %: the reduced session has about 20 reliable messages, and at 3 % a run with nothing
/// to re-send is likely.) Port 7763.
#[test]
fn a_live_session_over_three_lossy_hosts_re_sends_until_acknowledged_and_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("live");
    let prefix = common::prefix("lr");
    let (r, resent) =
        lab(&["--realtime", "--hosts", "3", "--loss", "20", "--netns-prefix", &prefix], &out, 7763);
    assert!(common::namespaces(&prefix).is_empty(), "the emulated hosts were not removed");
    eprintln!("live, 20 % loss: re-sent {resent}");
    let t = &r["tasks"][0];
    assert_eq!((t["demos"].as_u64(), t["successes"].as_u64()), (Some(3), Some(2)), "{r}");
    assert!(r.get("unacknowledged").is_none(), "a message was given up: {r}");
    let resent = resent.as_object().unwrap();
    assert!(resent.values().map(|v| v.as_u64().unwrap()).sum::<u64>() > 0, "nothing re-sent: {resent:?}");
    assert!(!resent.contains_key("SIM_CLOCK") && !resent.contains_key("JOINT_STATE"), "{resent:?}");
    // Nothing accepted is lost: three demonstrations on disk, the model the report names.
    let demos = files(&out.join("demos"));
    assert_eq!(
        demos.iter().filter(|(p, _)| p.ends_with(".json")).count(),
        3,
        "{:?}",
        demos.iter().map(|d| &d.0).collect::<Vec<_>>()
    );
    let hash = t["model_hash"].as_str().unwrap();
    let models = files(&out.join("models"));
    assert!(
        models.iter().any(|(_, b)| String::from_utf8_lossy(b).contains(hash)),
        "no model file with hash {hash}"
    );
    // Exactly once where it counts: the recorder (beside the demonstrator) wrote each reliable
    // message once; the bus carried more copies than that.
    let (recorded, bus) =
        (raw_channels(&out.join("session.recorded.lcmlog")), raw_channels(&out.join("session.lcmlog")));
    for (ch, msgs) in &recorded {
        let info = nodes::lab::registry::find(ch).unwrap();
        if info.delivery == nodes::lab::registry::Delivery::Reliable {
            let mut d = msgs.clone();
            d.sort();
            d.dedup();
            assert_eq!(d.len(), msgs.len(), "{ch}: the recorder wrote a message twice");
        }
    }
    assert_eq!(recorded["DEMONSTRATION"].len(), 3);
    let copies: usize = resent.keys().map(|ch| bus.get(ch).map_or(0, Vec::len)).sum();
    let once: usize = resent.keys().map(|ch| recorded.get(ch).map_or(0, Vec::len)).sum();
    assert!(copies > once, "lcm-logger saw no re-sent copy: {copies} vs {once}");
}
