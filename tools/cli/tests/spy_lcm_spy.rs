//! lcm-spy as `tools/spy` starts it (Debian's lcm-spy 1.3.1 with the jar of our types on
//! CLASSPATH), under Xvfb, on live traffic from the Python publisher. A Java agent of the test
//! (`spy_support/SpyProbe.java`, passed in `JDK_JAVA_OPTIONS`, which `tools/spy` extends rather
//! than replaces) reads lcm-spy's own channel table and the messages it decoded, opens the
//! structure viewer as a double-click does, and takes a screenshot. lcm-spy must report every
//! one of our types ("Found N LCM types"), name the type of our channels, show the unknown one as
//! `?? <fingerprint>`, and hold, as its last decoded message, one we sent.
//! Set `CDSP_LCM_SPY_SCREENSHOT=FILE` to keep the screenshot (docs/monitoring). Port: 7865.

#[path = "spy_support/mod.rs"]
mod support;

use lcmtypes::{cdsp, LcmMessage};
use std::process::Command;
use support::*;

fn probe_jar(dir: &std::path::Path) -> std::path::PathBuf {
    let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/spy_support/SpyProbe.java");
    let classes = dir.join("classes");
    std::fs::create_dir_all(&classes).unwrap();
    let st = Command::new("javac")
        .arg("-d")
        .arg(&classes)
        .arg(&src)
        .status()
        .expect("javac (default-jdk-headless)");
    assert!(st.success(), "javac SpyProbe.java failed");
    std::fs::write(dir.join("manifest"), "Premain-Class: SpyProbe\n").unwrap();
    let jar = dir.join("probe.jar");
    let st = Command::new("jar")
        .arg("cfm")
        .arg(&jar)
        .arg(dir.join("manifest"))
        .arg("-C")
        .arg(&classes)
        .arg(".")
        .status()
        .unwrap();
    assert!(st.success(), "jar failed");
    jar
}

fn joint_state(i: usize) -> cdsp::JointState {
    cdsp::JointState {
        utime: 7_000_000 + i as i64,
        arm: "right".into(),
        mode: cdsp::JointState::VELOCITY,
        clamped: false,
        num_joints: 3,
        name: vec!["right_s0".into(), "right_s1".into(), "right_e0".into()],
        position: vec![0.5, i as f64, -0.5],
        velocity: vec![0.25, 0.0, 0.0],
        effort: vec![0.0, 0.0, 1.5],
    }
}

#[test]
fn lcm_spy_started_by_tools_spy_finds_all_our_types_and_decodes_a_live_channel() {
    let dir = tempfile::tempdir().unwrap();
    let url = url(7865);
    let jar = probe_jar(dir.path());
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    // 30 s of traffic, more than lcm-spy needs to start on a loaded machine; stopped at the end.
    let n = 1500;
    let js: Vec<_> = (0..n).map(joint_state).collect();
    let mut mystery = 0x0123_4567_89ab_cdefu64.to_be_bytes().to_vec();
    mystery.extend([0u8; 8]);
    let _publisher = publish(
        &url,
        &[
            Stream {
                channel: "JOINT_STATE".into(),
                hz: 50.0,
                payloads: js.iter().map(|m| m.encode().unwrap()).collect(),
            },
            Stream { channel: "MYSTERY".into(), hz: 5.0, payloads: vec![mystery; 150] },
        ],
        dir.path(),
    );
    let agent = format!("-javaagent:{}=delay=6,out={},open=JOINT_STATE", jar.display(), out.display());
    let o = Command::new("timeout")
        .args(["120", "xvfb-run", "-a", "-s", "-screen 0 1600x640x24"])
        .arg(root().join("tools/spy"))
        .arg(format!("--lcm-url={url}"))
        .env("JDK_JAVA_OPTIONS", agent)
        .output()
        .expect("xvfb-run (apt-get install xvfb xauth; tools/setup.sh installs them)");
    let stdout = String::from_utf8_lossy(&o.stdout);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "tools/spy under Xvfb failed ({}):\n{stdout}\n{stderr}", o.status);
    let found = format!("Found {} LCM types", lcmtypes::all_types().len());
    assert!(stdout.lines().any(|l| l == found), "lcm-spy did not say {found:?}:\n{stdout}\n{stderr}");

    let table = std::fs::read_to_string(out.join("table.tsv")).unwrap();
    let row = |ch: &str| -> Vec<String> {
        let line = table
            .lines()
            .find(|l| l.starts_with(&format!("{ch}\t")))
            .unwrap_or_else(|| panic!("{ch}: {table}"));
        line.split('\t').map(str::to_string).collect()
    };
    assert_eq!(table.lines().next().unwrap().split('\t').nth(7), Some("Undecodable"), "{table}");
    let js_row = row("JOINT_STATE");
    assert_eq!((js_row[1].as_str(), js_row[7].as_str()), ("joint_state_t", "0"), "{table}");
    assert!(js_row[2].parse::<u64>().unwrap() > 50, "{table}");
    let m = row("MYSTERY");
    assert_eq!(m[1], "?? 0123456789abcdef", "{table}");
    assert_eq!(m[7], m[2], "every unknown message is undecodable: {table}");

    // The message lcm-spy decoded last is one of those sent, field for field.
    let decoded = std::fs::read_to_string(out.join("decoded.txt")).unwrap();
    let line = decoded.lines().find(|l| l.starts_with("JOINT_STATE\t")).expect("JOINT_STATE decoded");
    let fields = line.split('\t').nth(2).unwrap();
    assert!(line.split('\t').nth(1) == Some("cdsp.joint_state_t"), "{line}");
    let utime: i64 = fields.split("utime=").nth(1).unwrap().split(' ').next().unwrap().parse().unwrap();
    let i = (utime - 7_000_000) as usize;
    assert!(i < n, "{line}");
    let expect = format!(
        "utime={utime} arm=\"right\" mode=2 clamped=false num_joints=3 \
         name=[\"right_s0\",\"right_s1\",\"right_e0\"] position=[0.5,{:?},-0.5] velocity=[0.25,0.0,0.0] \
         effort=[0.0,0.0,1.5] ",
        i as f64
    );
    assert_eq!(fields, expect);
    if let Some(path) = std::env::var_os("CDSP_LCM_SPY_SCREENSHOT") {
        std::fs::copy(out.join("screen.png"), path).unwrap();
    }
}
