//! The live driver under hostile input, over udpm against the release `baxter_driver` binary
//! (issue 18): a 10 kHz flood of far and unreachable pose commands for 10 s, the test channels
//! (`PERTURB`, `SESSION_END`) and teaching mode. Each test starts its own driver on its own port;
//! the tests of this file take turns (the flood's timing must not share two cores with another
//! driver). Ports: 7901 (flood), 7902 (test channels and teaching).

use integration_tests::{rss_kb, udpm_url, wait_until, wall_utime, workspace_bin, ChildGuard, Listener};
use lcmtypes::{cdsp, LcmMessage};
use nodes::lcm::Lcm;
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A live driver on `url` (heartbeat every 500 ms), its log in `log`.
fn driver(url: &str, log: &std::path::Path) -> ChildGuard {
    let f = std::fs::File::create(log).unwrap();
    let child = Command::new(workspace_bin("baxter_driver"))
        .args(["--lcm-url", url, "--heartbeat-ms", "500"])
        .stdout(Stdio::null())
        .stderr(f)
        .spawn()
        .unwrap();
    ChildGuard(child)
}

fn states(l: &Listener) -> Vec<(i64, cdsp::JointState)> {
    l.on("JOINT_STATE").iter().map(|h| (h.recv_utime, cdsp::JointState::decode(&h.data).unwrap())).collect()
}

fn endpoint(l: &Listener) -> Option<cdsp::EndpointState> {
    l.on("ENDPOINT_STATE").last().map(|h| cdsp::EndpointState::decode(&h.data).unwrap())
}

fn pose(position: [f64; 3], orientation: [f64; 4]) -> Vec<u8> {
    cdsp::PoseCommand { arm: "left".into(), plan_id: 1, position, orientation, ..Default::default() }
        .encode()
        .unwrap()
}

#[test]
fn a_flood_of_unreachable_poses_keeps_the_state_on_time_and_memory_flat() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let url = udpm_url(7901);
    let dir = tempfile::tempdir().unwrap();
    let listen = Listener::new(&url, &["JOINT_STATE", "ENDPOINT_STATE", "HEARTBEAT_BAXTER_DRIVER"]);
    let mut d = driver(&url, &dir.path().join("driver.log"));
    assert!(wait_until(Duration::from_secs(10), || endpoint(&listen).is_some()), "the driver publishes");
    std::thread::sleep(Duration::from_millis(300));
    let home = endpoint(&listen).unwrap();
    let rss_before = rss_kb(d.0.id());
    let lcm = Lcm::new(&url).unwrap();
    // Far poses (3 m away, clamped into the box and still out of reach) and unreachable ones
    // (inside the box, behind the robot's base), alternating, at 10 kHz for 10 s.
    let far = pose([3.0, 3.0, 3.0], [1.0, 0.0, 0.0, 0.0]);
    let unreachable = pose([0.2, -0.2, -0.35], [0.0, 1.0, 0.0, 0.0]);
    listen.clear();
    let t0 = wall_utime();
    let start = Instant::now();
    let mut sent = 0u64;
    let mut rss_peak = 0;
    while start.elapsed() < Duration::from_secs(10) {
        // 10 messages per millisecond, paced on the wall clock.
        let due = (start.elapsed().as_micros() / 100) as u64;
        while sent < due {
            lcm.publish("POSE_COMMAND", if sent % 2 == 0 { &far } else { &unreachable }).unwrap();
            sent += 1;
        }
        if sent % 10_000 == 0 {
            rss_peak = rss_peak.max(rss_kb(d.0.id()));
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    let t1 = wall_utime();
    let during = states(&listen);
    // Recovery: a reachable command (where the arm is) right after the flood.
    let ok = pose(home.position, home.orientation);
    let t_ok = wall_utime();
    lcm.publish("POSE_COMMAND", &ok).unwrap();
    assert!(
        wait_until(Duration::from_secs(2), || states(&listen)
            .iter()
            .any(|(_, s)| s.utime >= t_ok && s.mode == cdsp::JointState::RAW_POSITION)),
        "the driver obeys again after the flood"
    );
    let recovered = states(&listen)
        .iter()
        .find(|(_, s)| s.utime >= t_ok && s.mode == cdsp::JointState::RAW_POSITION)
        .map(|(r, _)| r - t_ok)
        .unwrap();
    let rss_after = rss_kb(d.0.id());

    // ≥ 90 Hz of state during the flood (the first and last 0.5 s left out), < 50 ms lag.
    let window: Vec<_> = during.iter().filter(|(r, _)| *r > t0 + 500_000 && *r < t1 - 500_000).collect();
    let hz = window.len() as f64 / ((t1 - t0 - 1_000_000) as f64 * 1e-6);
    let mut lags: Vec<i64> = window.iter().map(|(r, s)| r - s.utime).collect();
    lags.sort();
    let p99 = lags[lags.len() * 99 / 100];
    let max = *lags.last().unwrap();
    let hb: Vec<cdsp::Heartbeat> = listen
        .on("HEARTBEAT_BAXTER_DRIVER")
        .iter()
        .map(|h| cdsp::Heartbeat::decode(&h.data).unwrap())
        .collect();
    let log_bytes = std::fs::metadata(dir.path().join("driver.log")).unwrap().len();
    eprintln!(
        "flood: {sent} commands in 10 s; JOINT_STATE {hz:.1} Hz, lag p99 {:.1} ms max {:.1} ms; \
         recovery {:.1} ms; RSS {rss_before} → peak {rss_peak} → {rss_after} kB; log {log_bytes} bytes",
        p99 as f64 * 1e-3,
        max as f64 * 1e-3,
        recovered as f64 * 1e-3
    );
    assert!(sent >= 99_000, "the flood was sent ({sent})");
    assert!(hz >= 90.0, "JOINT_STATE at {hz:.1} Hz during the flood");
    assert!(p99 < 50_000, "state lag p99 {p99} µs");
    assert!(
        recovered < 20_000,
        "recovered {recovered} µs after the flood (one 10 ms command period + one state)"
    );
    assert!(rss_after.max(rss_peak) < rss_before + 10_000, "RSS {rss_before} → {rss_peak} → {rss_after} kB");
    assert!(log_bytes < 200_000, "the log grew {log_bytes} bytes (warnings are rate-limited)");
    let degraded = hb.iter().find(|h| h.state == cdsp::Heartbeat::DEGRADED).expect("a DEGRADED heartbeat");
    assert!(degraded.status.contains("refused or dropped"), "{}", degraded.status);
    assert!(degraded.status.contains("superseded"), "{}", degraded.status);
    assert!(wait_until(Duration::from_secs(3), || listen
        .on("HEARTBEAT_BAXTER_DRIVER")
        .last()
        .map(|h| cdsp::Heartbeat::decode(&h.data).unwrap().state)
        == Some(cdsp::Heartbeat::RUNNING)));
    d.interrupt(Duration::from_secs(3));
}

#[test]
fn test_channels_do_nothing_on_a_live_driver_and_teaching_times_out_in_the_box() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let url = udpm_url(7902);
    let dir = tempfile::tempdir().unwrap();
    let listen = Listener::new(&url, &["JOINT_STATE", "ENDPOINT_STATE", "HEARTBEAT_BAXTER_DRIVER"]);
    let mut d = driver(&url, &dir.path().join("driver.log"));
    assert!(wait_until(Duration::from_secs(10), || endpoint(&listen).is_some()));
    let lcm = Lcm::new(&url).unwrap();
    let q0 = states(&listen).last().unwrap().1.position.clone();
    // A push to the limits, SESSION_END (valid, and one garbage byte): nothing moves, it runs.
    let push = cdsp::JointCommand {
        arm: "left".into(),
        num_joints: 7,
        names: robot::Arm::Left.joint_names().to_vec(),
        command: vec![3.0; 7],
        ..Default::default()
    };
    lcm.publish("PERTURB", &push.encode().unwrap()).unwrap();
    lcm.publish("SESSION_END", &cdsp::SimClock::new(0, 0).encode().unwrap()).unwrap();
    lcm.publish("SESSION_END", b"\x01").unwrap();
    std::thread::sleep(Duration::from_millis(300));
    assert!(matches!(d.0.try_wait(), Ok(None)), "the driver still runs");
    let q1 = states(&listen).last().unwrap().1.position.clone();
    assert_eq!(q0, q1, "PERTURB moved nothing");
    // Teaching towards 3 m up: the gripper stays in the box; 0.2 s after the last guide it ends.
    let home = endpoint(&listen).unwrap();
    let guide = cdsp::TeachGuide {
        arm: "left".into(),
        active: true,
        position: [home.position[0], home.position[1], 3.0],
        orientation: home.orientation,
        ..Default::default()
    };
    let start = Instant::now();
    while start.elapsed() < Duration::from_millis(1500) {
        lcm.publish("TEACH_GUIDE", &guide.encode().unwrap()).unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    let t_last = wall_utime();
    let z = endpoint(&listen).unwrap().position[2];
    assert!(z <= 0.7 + 0.005, "teaching pulled the gripper to z = {z} m (box top 0.7 m)");
    assert!(states(&listen).last().unwrap().1.mode == cdsp::JointState::TEACH);
    assert!(
        wait_until(Duration::from_secs(1), || states(&listen)
            .last()
            .is_some_and(|(_, s)| s.utime > t_last && s.mode != cdsp::JointState::TEACH)),
        "teaching ends without guides"
    );
    let ended = states(&listen)
        .iter()
        .find(|(_, s)| s.utime > t_last && s.mode != cdsp::JointState::TEACH)
        .map(|(_, s)| s.utime - t_last)
        .unwrap();
    assert!(ended < 300_000, "teaching ended {ended} µs after the last guide (timeout 0.2 s)");
    // The heartbeat counts what was refused.
    assert!(wait_until(Duration::from_secs(2), || listen.on("HEARTBEAT_BAXTER_DRIVER").iter().any(|h| {
        let hb = cdsp::Heartbeat::decode(&h.data).unwrap();
        hb.status.contains("refused 2")
            && hb.status.contains("teach timeouts 1")
            && hb.status.contains("1 undecodable")
    })));
    d.interrupt(Duration::from_secs(3));
}
