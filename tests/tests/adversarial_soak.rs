//! Soak (issue 18, reduced to fit a CI run): the realtime lab (`cdsp lab --realtime`, one task,
//! 2 demonstrations, 2 trials, about 40 s) with seeded random hostile traffic beside it for the
//! whole session: garbage on every registry channel, names that are paths, requests for unknown
//! tasks, far-off plan ids, `PERTURB` and `SESSION_END`. Every trial still succeeds, every
//! demonstration and the model are kept, nothing is written outside the session's directory and
//! the nodes' RSS stays flat. Port: 7921.

use integration_tests::{rss_kb, udpm_url, workspace_bin};
use lcmtypes::{cdsp, LcmMessage};
use nodes::lcm::Lcm;
use rand::{Rng, SeedableRng};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// The pids of `pid`'s children (the lab's nodes and lcm-logger).
fn children(pid: u32) -> Vec<(u32, String)> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children")).unwrap_or_default();
    text.split_whitespace()
        .filter_map(|p| p.parse().ok())
        .map(|p: u32| {
            (p, std::fs::read_to_string(format!("/proc/{p}/comm")).unwrap_or_default().trim().to_string())
        })
        .collect()
}

fn hostile(rng: &mut impl Rng) -> (&'static str, Vec<u8>) {
    let channels = nodes::lab::registry::CHANNELS;
    match rng.gen_range(0..7) {
        0 => {
            let c = channels[rng.gen_range(0..channels.len())].name;
            let n = rng.gen_range(0..64);
            (c, (0..n).map(|_| rng.gen()).collect())
        }
        1 => {
            let m = cdsp::TrainRequest {
                request_id: rng.gen_range(1 << 40..1 << 41),
                task: "../../escape".into(),
                ..Default::default()
            };
            ("TRAIN_REQUEST", m.encode().unwrap())
        }
        2 => {
            let m = cdsp::TrainRequest {
                request_id: rng.gen_range(1 << 40..1 << 41),
                task: format!("nope-{}", rng.gen::<u16>()),
                ..Default::default()
            };
            ("TRAIN_REQUEST", m.encode().unwrap())
        }
        3 => {
            let m = cdsp::PlanRequest {
                plan_id: rng.gen_range(1 << 40..1 << 41),
                task: "../x".into(),
                arm: "left".into(),
                goal_orientation: [1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            };
            ("PLAN_REQUEST", m.encode().unwrap())
        }
        4 => {
            let m = cdsp::DemoControl {
                task: "../../escape".into(),
                arm: "left".into(),
                action: 1,
                demo_id: 1,
                ..Default::default()
            };
            ("DEMO_CONTROL", m.encode().unwrap())
        }
        5 => {
            let m = cdsp::JointCommand {
                arm: "left".into(),
                num_joints: 7,
                names: robot::Arm::Left.joint_names().to_vec(),
                command: vec![3.0; 7],
                ..Default::default()
            };
            ("PERTURB", m.encode().unwrap())
        }
        _ => ("SESSION_END", cdsp::SimClock::new(0, 0).encode().unwrap()),
    }
}

/// Stops the lab's nodes, then the lab, when the test ends early (a failed assertion): killing
/// `cdsp lab` alone would leave its nodes running on the port.
struct LabGuard(std::process::Child);

impl Drop for LabGuard {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            for (pid, _) in children(self.0.id()) {
                let _ = std::process::Command::new("kill").arg(pid.to_string()).status();
            }
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

#[test]
fn the_realtime_lab_succeeds_beside_hostile_traffic() {
    let port = 7921;
    let url = udpm_url(port);
    let root = tempfile::tempdir().unwrap();
    let out = root.path().join("lab");
    let lab = std::process::Command::new(workspace_bin("cdsp"))
        .args(["lab", "--realtime", "--tasks", "wire-insertion", "--demos", "2", "--trials", "2"])
        .args(["--port", &port.to_string(), "--out", out.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut lab = LabGuard(lab);
    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let attacker = {
        let (stop, sent, url) = (stop.clone(), sent.clone(), url.clone());
        std::thread::spawn(move || {
            let lcm = Lcm::new(&url).unwrap();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(18);
            // 200 messages a second, at most 20,000 in all.
            while !stop.load(Ordering::Relaxed) && sent.load(Ordering::Relaxed) < 20_000 {
                for _ in 0..10 {
                    let (c, m) = hostile(&mut rng);
                    let _ = lcm.publish(c, &m);
                    sent.fetch_add(1, Ordering::Relaxed);
                }
                std::thread::sleep(Duration::from_millis(50));
            }
        })
    };
    // RSS of every node 8 s in and at the end of the session.
    std::thread::sleep(Duration::from_secs(8));
    let early: Vec<(u32, String, u64)> =
        children(lab.0.id()).into_iter().map(|(p, n)| (p, n.clone(), rss_kb(p))).collect();
    let mut late = early.clone();
    let status = loop {
        if let Some(s) = lab.0.try_wait().unwrap() {
            break s;
        }
        for l in late.iter_mut() {
            let r = rss_kb(l.0);
            if r > 0 {
                l.2 = l.2.max(r);
            }
        }
        std::thread::sleep(Duration::from_millis(500));
        assert!(root.path().exists());
    };
    stop.store(true, Ordering::Relaxed);
    attacker.join().unwrap();
    assert!(status.success(), "cdsp lab failed: see {}", out.join("logs").display());
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("trials.json")).unwrap()).unwrap();
    let trials = report["tasks"][0]["results"].as_array().unwrap();
    eprintln!("soak: {} hostile messages; RSS (kB) {:?} → {:?}", sent.load(Ordering::Relaxed), early, late);
    assert_eq!(trials.len(), 2, "every trial ran");
    assert!(trials.iter().all(|t| t["success"] == true), "{trials:?}");
    let demos = std::fs::read_dir(out.join("demos/wire-insertion")).unwrap().count();
    assert_eq!(demos, 2, "every demonstration kept");
    assert!(out.join("models/wire-insertion.json").exists(), "the model kept");
    assert!(!root.path().join("escape").exists() && !out.join("escape").exists(), "nothing outside");
    assert!(sent.load(Ordering::Relaxed) > 1_000, "hostile traffic was sent");
    for ((_, name, a), (_, _, b)) in early.iter().zip(&late) {
        assert!(*b < a + 30_000, "{name}: RSS {a} → {b} kB");
    }
}
