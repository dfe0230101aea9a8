//! `cdsp log cat --types DIR`: types this binary was not built with decode from `.lcm` files
//! parsed at run time; bad definitions are refused with file, line and column; undecodable and
//! truncated events are listed with clear errors, never a crash.

use lcmtypes::wire::Writer;
use lcmtypes::{cdsp, LcmMessage};
use nodes::lcm::eventlog::{EventLog, LogEvent};
use serde_json::{json, Value};
use std::path::Path;
use std::process::{Command, Output};

const OTHER: &str = "// another project's types
package other.nav;

struct waypoint_t
{
    int64_t utime;
    string  frame;
    int16_t num_points;
    float   xy[num_points][2];
    other.nav.tag_t tags[2];
    const int32_t MAX_POINTS = 64;
}

struct tag_t
{
    boolean on;
    byte    raw[3];
}
";

fn cdsp_log(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cdsp")).arg("log").args(args).output().unwrap()
}

fn lines(out: &Output) -> Vec<Value> {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout.clone()).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn write_log(path: &Path, events: &[(&str, Vec<u8>)]) {
    let mut w = EventLog::create(path).unwrap();
    for (i, (ch, data)) in events.iter().enumerate() {
        w.write(&LogEvent {
            eventnum: 0,
            timestamp: 1_000 * (i as i64 + 1),
            channel: ch.to_string(),
            data: data.clone(),
        })
        .unwrap();
    }
}

/// A `waypoint_t` encoded by hand, byte by byte as lcm-gen lays it out.
fn waypoint(fp: u64) -> Vec<u8> {
    let mut w = Writer::new();
    w.u64(fp);
    w.i64(42);
    w.string("map").unwrap();
    w.i16(2);
    for v in [1.5f32, -2.0, 0.25, 8.0] {
        w.f32(v);
    }
    for (on, raw) in [(true, [1u8, 2, 3]), (false, [255, 0, 7])] {
        w.boolean(on);
        w.bytes(&raw);
    }
    w.into_bytes()
}

#[test]
fn types_dir_decodes_types_this_build_lacks() {
    let dir = tempfile::tempdir().unwrap();
    let types = dir.path().join("types");
    std::fs::create_dir_all(types.join("nav")).unwrap();
    std::fs::write(types.join("nav/waypoint_t.lcm"), OTHER).unwrap();
    let fp = lcmgen::TypeSet::load_dirs(&[&types]).unwrap().fingerprint("other.nav.waypoint_t").unwrap();
    let log = dir.path().join("other.lcmlog");
    write_log(&log, &[("WAYPOINT", waypoint(fp)), ("HB", cdsp::Heartbeat::default().encode().unwrap())]);

    let without = lines(&cdsp_log(&["cat", log.to_str().unwrap()]));
    assert!(without[0]["type"].is_null());
    let err = without[0]["error"].as_str().unwrap();
    assert!(err.contains(&format!("0x{fp:016x}")) && err.contains("--types DIR"), "{err}");

    let with = lines(&cdsp_log(&["cat", log.to_str().unwrap(), "--types", types.to_str().unwrap()]));
    assert_eq!(with.len(), 2);
    assert_eq!(with[0]["type"], "other.nav.waypoint_t");
    assert_eq!(with[0]["definition"], "dir");
    assert_eq!(
        with[0]["msg"],
        json!({"utime": 42, "frame": "map", "num_points": 2, "xy": [[1.5, -2.0], [0.25, 8.0]],
               "tags": [{"on": true, "raw": [1, 2, 3]}, {"on": false, "raw": [255, 0, 7]}]})
    );
    // compiled types stay the default
    assert_eq!(with[1]["type"], "cdsp.heartbeat_t");
    assert!(with[1].get("definition").is_none());

    let info = cdsp_log(&["info", log.to_str().unwrap(), "--types", types.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&info.stdout);
    assert!(text.contains("other.nav.waypoint_t (dir)×1"), "{text}");
}

#[test]
fn bad_type_dirs_are_refused_with_file_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("x.lcmlog");
    write_log(&log, &[("HB", cdsp::Heartbeat::default().encode().unwrap())]);
    let bad = dir.path().join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::write(bad.join("a.lcm"), "package p;\nstruct a_t {\n  int32_t n;\n  double x[m];\n}\n").unwrap();
    let out = cdsp_log(&["cat", log.to_str().unwrap(), "--types", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("loading the LCM types under {}", bad.display())), "{err}");
    assert!(
        err.contains(&format!("{}:4:12: unknown array length `m`", bad.join("a.lcm").display())),
        "{err}"
    );

    let dup = dir.path().join("dup");
    std::fs::create_dir_all(dup.join("x")).unwrap();
    std::fs::write(dup.join("one.lcm"), "package p; struct a_t { int32_t n; }").unwrap();
    std::fs::write(dup.join("x/two.lcm"), "package p; struct a_t { int64_t n; }").unwrap();
    let out = cdsp_log(&["cat", log.to_str().unwrap(), "--types", dup.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&dup.join("one.lcm").display().to_string()), "{err}");
    assert!(err.contains(&dup.join("x/two.lcm").display().to_string()), "{err}");
    assert!(err.contains("`p.a_t` is defined twice"), "{err}");

    let out = cdsp_log(&["cat", log.to_str().unwrap(), "--types", "/no/such/dir"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/no/such/dir"));
}

#[test]
fn undecodable_and_truncated_events_are_listed_with_their_error() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("bad.lcmlog");
    let js = cdsp::JointState {
        num_joints: 2,
        name: vec!["a".into(), "b".into()],
        position: vec![0.0; 2],
        velocity: vec![0.0; 2],
        effort: vec![0.0; 2],
        ..Default::default()
    }
    .encode()
    .unwrap();
    let mut trailing = cdsp::Heartbeat::default().encode().unwrap();
    trailing.push(9);
    // the message of issue 15: three samples of an arm without joints
    let demo = cdsp::Demonstration {
        num_samples: 3,
        t: vec![0.0; 3],
        position: vec![[0.0; 3]; 3],
        orientation: vec![[1.0, 0.0, 0.0, 0.0]; 3],
        joint_angles: vec![vec![]; 3],
        ..Default::default()
    };
    write_log(
        &log,
        &[
            ("SHORT", vec![1, 2, 3]),
            ("UNKNOWN", vec![0xab; 40]),
            ("TRUNCATED", js[..js.len() - 5].to_vec()),
            ("TRAILING", trailing),
            ("DEMO", demo.encode().unwrap()),
        ],
    );
    let l = lines(&cdsp_log(&["cat", log.to_str().unwrap()]));
    let errors: Vec<&str> = l[..4].iter().map(|e| e["error"].as_str().unwrap()).collect();
    assert!(l[..4].iter().all(|e| e["type"].is_null()));
    assert_eq!(errors[0], "message of 3 bytes is too short to hold the 8-byte fingerprint");
    assert!(errors[1].starts_with("fingerprint 0xabababababababab is none of the"), "{}", errors[1]);
    assert_eq!(
        errors[2],
        "cdsp.joint_state_t.effort: array of 2 elements needs at least 16 bytes, only 11 left"
    );
    assert!(errors[3].starts_with("cdsp.heartbeat_t: 1 bytes left over"), "{}", errors[3]);
    assert_eq!(l[2]["size"], js.len() - 5);
    assert_eq!(l[4]["type"], "cdsp.demonstration_t");
    assert_eq!(l[4]["msg"]["joint_angles"], json!([[], [], []]));
}

/// The type catalog another build would write for the types of [`OTHER`].
fn other_catalog() -> cdsp::TypeCatalog {
    let set = lcmgen::TypeSet::from_sources(&[("nav/waypoint_t.lcm", OTHER)]).unwrap();
    let list = set.list();
    cdsp::TypeCatalog {
        utime: 0,
        build: "other 2.0".into(),
        num_files: 1,
        file_names: vec!["nav/waypoint_t.lcm".into()],
        sources: vec![OTHER.into()],
        num_types: list.len() as i32,
        type_names: list.iter().map(|(n, _)| n.clone()).collect(),
        fingerprints: list.iter().map(|(_, f)| *f as i64).collect(),
    }
}

#[test]
fn a_log_with_its_own_catalog_decodes_types_this_build_lacks() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("other.lcmlog");
    let cat = other_catalog();
    let fp =
        cat.fingerprints[cat.type_names.iter().position(|n| n == "other.nav.waypoint_t").unwrap()] as u64;
    write_log(&log, &[("CDSP_TYPE_CATALOG", cat.encode().unwrap()), ("WAYPOINT", waypoint(fp))]);
    let out = cdsp_log(&["cat", log.to_str().unwrap(), "--channel", "WAYPOINT"]);
    let l = lines(&out);
    assert_eq!(l.len(), 1, "--channel filters the catalog out of the listing, not out of the types");
    assert_eq!(l[0]["type"], "other.nav.waypoint_t");
    assert_eq!(l[0]["definition"], "catalog");
    assert_eq!(l[0]["msg"]["xy"], json!([[1.5, -2.0], [0.25, 8.0]]));
    assert_eq!(l[0]["msg"]["tags"][1]["raw"], json!([255, 0, 7]));

    // a broken catalog is reported and the listing goes on
    let mut bad = other_catalog();
    bad.sources[0] = bad.sources[0].replace("string  frame;", "string  frame");
    write_log(&log, &[("CDSP_TYPE_CATALOG", bad.encode().unwrap()), ("WAYPOINT", waypoint(fp))]);
    let out = cdsp_log(&["cat", log.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    let at = format!("{} (event 0, CDSP_TYPE_CATALOG)/nav/waypoint_t.lcm:8:5", log.display());
    assert!(
        err.starts_with(&format!("cdsp log: ignoring a type catalog: {at}: expected `;` or `,`")),
        "{err}"
    );
    let l = lines(&out);
    assert_eq!(l[0]["type"], "cdsp.type_catalog_t");
    assert!(l[1]["type"].is_null());
}
