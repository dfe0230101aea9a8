//! Live cross-language traffic over LCM udpm: Rust (the `nodes::lcm` binding) publishes a
//! populated message of every type and a Python subscriber (the `lcm` module of PyPI's
//! lcm==1.5.3 with lcm-gen's Python types) receives equal field values; and Python publishes,
//! Rust receives equal values. Each test has its own multicast port (a constant per test plus
//! the process id), so parallel tests and runs do not hear each other; ttl=0 keeps the traffic
//! on this host.

#[path = "lcm_types_support/mod.rs"]
mod support;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nodes::lcm::{Lcm, ReceivedMessage};
use serde_json::{json, Value};
use support::*;

fn url(test_offset: u32) -> String {
    let port = 20_000 + (std::process::id() % 2_000) * 10 + test_offset;
    format!("udpm://239.255.76.67:{port}?ttl=0")
}

/// One sample value per type: (channel, type, value).
fn cases(prefix: &str) -> Vec<(String, &'static str, Value)> {
    let set = type_set(&compiled_dirs());
    compiled_types()
        .into_iter()
        .enumerate()
        .map(|(i, (name, _))| {
            (
                format!("{prefix}{}", name.replace('.', "_")),
                name,
                Sampler::new(&set, 100 + i as u64).value(name),
            )
        })
        .collect()
}

#[test]
fn rust_publishes_python_receives_equal_values() {
    let url = url(1);
    let cases = cases("RUST_");
    let ppath = python_types();
    let mut child = Command::new(python())
        .arg(crosscheck_script())
        .args(["subscribe", &url, ppath.path().to_str().unwrap(), "RUST_.*", &cases.len().to_string(), "20"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start the Python subscriber");
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let ready = lines.next().expect("Python subscriber said nothing").unwrap();
    assert_eq!(ready, r#"{"ready": true}"#, "Python subscriber did not start: {ready}");

    let lcm = Lcm::new(&url).unwrap_or_else(|e| panic!("{e}"));
    for (channel, name, value) in &cases {
        lcm.publish(channel, &encode_json(name, value)).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    let mut got: BTreeMap<String, Value> = BTreeMap::new();
    for line in lines {
        let v: Value = serde_json::from_str(&line.unwrap()).unwrap();
        assert!(v.get("timeout").is_none(), "Python subscriber timed out: {v}");
        assert!(v["error"].is_null(), "Python could not decode: {v}");
        got.insert(v["channel"].as_str().unwrap().to_string(), v);
    }
    let status = child.wait().unwrap();
    assert!(status.success(), "Python subscriber exited with {status}");
    for (channel, name, value) in &cases {
        let v = got.get(channel).unwrap_or_else(|| panic!("Python did not receive {channel}"));
        assert_eq!(v["type"], json!(name), "{channel}");
        assert_eq!(&v["value"], value, "{channel}: Python received other values");
    }
}

#[test]
fn python_publishes_rust_receives_equal_values() {
    let url = url(2);
    let cases = cases("PY_");
    let ppath = python_types();
    let dir = tempfile::tempdir().unwrap();
    let cases_path = dir.path().join("cases.json");
    let list: Vec<Value> =
        cases.iter().map(|(c, n, v)| json!({"channel": c, "type": n, "value": v})).collect();
    std::fs::write(&cases_path, serde_json::to_string(&list).unwrap()).unwrap();

    let lcm = Lcm::new(&url).unwrap_or_else(|e| panic!("{e}"));
    let received: Arc<Mutex<Vec<ReceivedMessage>>> = Arc::default();
    let sink = received.clone();
    lcm.subscribe_pattern("PY_.*", move |m| sink.lock().unwrap().push(m.clone())).unwrap();
    let mut child = Command::new(python())
        .arg(crosscheck_script())
        .args(["publish", &url, ppath.path().to_str().unwrap(), cases_path.to_str().unwrap(), "0.3"])
        .stdout(Stdio::null())
        .spawn()
        .expect("start the Python publisher");
    let deadline = Instant::now() + Duration::from_secs(20);
    while received.lock().unwrap().len() < cases.len() && Instant::now() < deadline {
        lcm.handle_timeout(Duration::from_millis(100)).unwrap();
    }
    let status = child.wait().unwrap();
    assert!(status.success(), "Python publisher exited with {status}");
    let got: BTreeMap<String, Vec<u8>> =
        received.lock().unwrap().iter().map(|m| (m.channel.clone(), m.data.clone())).collect();
    assert_eq!(got.len(), cases.len(), "received {} of {} messages", got.len(), cases.len());
    for (channel, name, value) in &cases {
        let data = &got[channel];
        let (n, v) = decode_any(data).unwrap_or_else(|e| panic!("{channel}: {e}"));
        assert_eq!(n, *name);
        assert_eq!(&v, value, "{channel}: Rust received other values");
        assert_eq!(data, &encode_json(name, value), "{channel}: bytes differ");
    }
}
