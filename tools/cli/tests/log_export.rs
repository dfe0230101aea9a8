//! `cdsp log export LOG --mcap OUT`: an independent MCAP reader (the PyPI `mcap` package in the
//! test venv, `tests/python/mcap_dump.py`) reads back the same channels, counts, timestamps and
//! values as `cdsp log cat` prints, with a JSON schema per type; undecodable events are left out
//! and counted. Python is `$CDSP_PYTHON`, else `<workspace>/.venv/bin/python` (tools/setup.sh
//! installs `mcap` there); a missing one fails the test with what to run.

use lcmtypes::{cdsp, LcmMessage};
use nodes::lcm::eventlog::{EventLog, LogEvent};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn mcap_dump(file: &Path) -> Value {
    let py = std::env::var_os("CDSP_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace().join(".venv/bin/python"));
    let out = Command::new(&py)
        .arg(workspace().join("tests/python/mcap_dump.py"))
        .arg(file)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {} (run tools/test, which creates .venv): {e}", py.display()));
    assert!(
        out.status.success(),
        "mcap_dump.py failed (is PyPI `mcap` installed in {}? tools/setup.sh installs it):\n{}",
        py.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn events() -> Vec<LogEvent> {
    let mut v = Vec::new();
    let mut push = |t: i64, ch: &str, data: Vec<u8>| {
        v.push(LogEvent { eventnum: 0, timestamp: t, channel: ch.into(), data });
    };
    push(1_000, lcmtypes::catalog::CHANNEL, lcmtypes::catalog::this_build_bytes(0));
    for i in 0..5i64 {
        let js = cdsp::JointState {
            utime: 1_000_000 + i,
            arm: "left".into(),
            num_joints: 2,
            name: vec!["s0".into(), "é1".into()],
            position: vec![0.5 * i as f64, f64::NAN],
            velocity: vec![-1e-300, 3.0],
            effort: vec![0.0, f64::INFINITY],
            ..Default::default()
        };
        push(2_000_000 + 10_000 * i, "JOINT_STATE", js.encode().unwrap());
        if i % 2 == 0 {
            let hb = cdsp::Heartbeat { utime: i, node: "driver".into(), sequence: i, ..Default::default() };
            push(2_000_001 + 10_000 * i, "HEARTBEAT_BAXTER_DRIVER", hb.encode().unwrap());
        }
    }
    // one channel carrying two types: two MCAP channels of one topic
    push(3_000_000, "MIXED", cdsp::SimClock::new(5, 6).encode().unwrap());
    push(3_000_001, "MIXED", cdsp::Heartbeat::default().encode().unwrap());
    push(3_000_002, "JUNK", vec![0xde, 0xad, 0xbe, 0xef, 0, 0, 0, 0, 1]);
    push(4_000_000, "POSE_MODEL", cdsp::PoseModel::default().encode().unwrap());
    v
}

#[test]
fn mcap_export_reads_back_as_cdsp_log_cat_prints() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("s.lcmlog");
    let mcap = dir.path().join("s.mcap");
    {
        let mut w = EventLog::create(&log).unwrap();
        for e in events() {
            w.write(&e).unwrap();
        }
    }
    let out = Command::new(env!("CARGO_BIN_EXE_cdsp"))
        .args(["log", "export"])
        .arg(&log)
        .arg("--mcap")
        .arg(&mcap)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("12 messages on 6 channels with 5 schemas"), "{stderr}");
    assert!(
        stderr.contains("1 events on JUNK not exported (undecodable: fingerprint 0xdeadbeef00000000"),
        "{stderr}"
    );

    let cat = Command::new(env!("CARGO_BIN_EXE_cdsp")).args(["log", "cat"]).arg(&log).output().unwrap();
    let cat: Vec<Value> =
        String::from_utf8(cat.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let decodable: Vec<&Value> = cat.iter().filter(|l| !l["type"].is_null()).collect();

    let dump = mcap_dump(&mcap);
    let msgs = dump["messages"].as_array().unwrap();
    assert_eq!(msgs.len(), decodable.len());
    let mut seq: BTreeMap<(String, String), u64> = BTreeMap::new();
    for (m, c) in msgs.iter().zip(&decodable) {
        assert_eq!(m["topic"], c["channel"]);
        assert_eq!(m["schema"], c["type"]);
        assert_eq!(m["msg"], c["msg"], "{}: values differ", c["channel"]);
        assert_eq!(m["log_time"], json!(c["utime"].as_u64().unwrap() * 1000), "timestamps in ns");
        assert_eq!(m["publish_time"], m["log_time"]);
        let k = (m["topic"].as_str().unwrap().to_string(), m["schema"].as_str().unwrap().to_string());
        let n = seq.entry(k).or_default();
        assert_eq!(m["sequence"], json!(*n));
        *n += 1;
        let fp = lcmtypes::all_types().iter().find(|(t, _)| *t == m["schema"]).unwrap().1;
        assert_eq!(m["metadata"]["lcm_fingerprint"], json!(format!("0x{fp:016x}")));
        assert_eq!(m["metadata"]["lcm_definition"], "compiled");
    }
    // non-finite floats are null, as in `cdsp log cat`
    assert_eq!(msgs[1]["msg"]["position"], json!([0.0, null]));
    assert_eq!(msgs[1]["msg"]["effort"], json!([0.0, null]));
    // counts per channel as in the log (the undecodable JUNK aside), from the MCAP summary
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    for c in &decodable {
        *counts.entry(c["channel"].as_str().unwrap().to_string()).or_default() += 1;
    }
    assert_eq!(dump["channel_counts"], json!(counts));
    assert_eq!(counts["JOINT_STATE"], 5);
    assert_eq!(counts["MIXED"], 2);
    // a schema per type, describing its fields
    let s = &dump["schemas"]["cdsp.joint_state_t"];
    assert_eq!(s["type"], "object");
    assert_eq!(s["properties"]["position"]["items"]["type"], json!(["number", "null"]));
    assert_eq!(s["properties"]["num_joints"]["type"], "integer");
    assert!(
        dump["schemas"]["cdsp.pose_model_t"]["properties"]["position_gmm"]["properties"]["means"].is_object()
    );
    assert_eq!(dump["schemas"].as_object().unwrap().len(), 5);
}

#[test]
fn mcap_export_uses_type_dirs_and_reports_a_bad_output_path() {
    let dir = tempfile::tempdir().unwrap();
    let types = dir.path().join("types");
    std::fs::create_dir_all(&types).unwrap();
    std::fs::write(types.join("p.lcm"), "package ext; struct point_t { double x, y; int8_t id; }").unwrap();
    let fp = lcmgen::TypeSet::load_dirs(&[&types]).unwrap().fingerprint("ext.point_t").unwrap();
    let mut point = fp.to_be_bytes().to_vec();
    for v in [1.25f64, -3.5] {
        point.extend_from_slice(&v.to_be_bytes());
    }
    point.push(0xff);
    let log = dir.path().join("x.lcmlog");
    {
        let mut w = EventLog::create(&log).unwrap();
        w.write(&LogEvent { eventnum: 0, timestamp: 10, channel: "POINT".into(), data: point }).unwrap();
    }
    let mcap = dir.path().join("x.mcap");
    let run = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_cdsp"))
            .args(["log", "export"])
            .arg(&log)
            .arg("--mcap")
            .arg(&mcap)
            .args(extra)
            .output()
            .unwrap()
    };
    let out = run(&["--types", types.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let dump = mcap_dump(&mcap);
    assert_eq!(dump["messages"][0]["msg"], json!({"x": 1.25, "y": -3.5, "id": -1}));
    assert_eq!(dump["messages"][0]["metadata"]["lcm_definition"], "dir");
    assert_eq!(dump["messages"][0]["log_time"], 10_000);
    assert_eq!(dump["schemas"]["ext.point_t"]["properties"]["id"]["minimum"], -128);

    let out = Command::new(env!("CARGO_BIN_EXE_cdsp"))
        .args(["log", "export"])
        .arg(&log)
        .args(["--mcap", "/no/such/dir/x.mcap"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/no/such/dir/x.mcap"));
}
