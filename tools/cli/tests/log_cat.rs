//! `cdsp log cat` prints every event of a log as a JSON line, decoding our types by fingerprint
//! and marking undecodable events instead of failing.

use lcmtypes::{cdsp, LcmMessage};
use nodes::lcm::eventlog::{EventLog, LogEvent};
use std::process::Command;

#[test]
fn log_cat_prints_json_lines_and_marks_undecodable_events() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cat.lcmlog");
    let hb = cdsp::Heartbeat {
        utime: 5,
        node: "driver".into(),
        state: cdsp::Heartbeat::RUNNING,
        status: "ok".into(),
        sequence: 3,
        received: 1,
        published: 2,
        errors: 0,
    };
    {
        let mut w = EventLog::create(&path).unwrap();
        w.write(&LogEvent {
            eventnum: 0,
            timestamp: 1_000,
            channel: "HEARTBEAT".into(),
            data: hb.encode().unwrap(),
        })
        .unwrap();
        w.write(&LogEvent { eventnum: 0, timestamp: 2_000, channel: "JUNK".into(), data: vec![1, 2, 3] })
            .unwrap();
        w.write(&LogEvent {
            eventnum: 0,
            timestamp: 3_000,
            channel: "SIM_CLOCK".into(),
            data: cdsp::SimClock::new(7, 8).encode().unwrap(),
        })
        .unwrap();
    }
    let out = Command::new(env!("CARGO_BIN_EXE_cdsp")).args(["log", "cat"]).arg(&path).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let lines: Vec<serde_json::Value> =
        String::from_utf8(out.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 3);
    assert_eq!(lines[0]["utime"], 1_000);
    assert_eq!(lines[0]["channel"], "HEARTBEAT");
    assert_eq!(lines[0]["type"], "cdsp.heartbeat_t");
    assert_eq!(lines[0]["msg"]["node"], "driver");
    assert_eq!(lines[0]["msg"]["sequence"], 3);
    assert!(lines[1]["type"].is_null());
    assert!(lines[1]["error"].as_str().unwrap().len() > 5);
    assert_eq!(lines[2]["msg"]["tick"], 8);

    // A missing file is a clear error naming it.
    let out =
        Command::new(env!("CARGO_BIN_EXE_cdsp")).args(["log", "cat", "/no/such.lcmlog"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/no/such.lcmlog"));
}
