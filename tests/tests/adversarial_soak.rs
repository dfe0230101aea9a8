//! Soak (issue 18): a minute of the realtime lab (`cdsp lab --realtime`, one task, 3
//! demonstrations, 7 trials: about 70 s) with seeded random hostile traffic beside it for the
//! whole session, bounded in count (60,000 messages) and time (the session, at most 150 s):
//! garbage on every registry channel, names that are paths, requests for unknown tasks, NaN
//! goals for the real task, NaN and wrong-arm pose commands, out-of-box joint commands, `PERTURB` and `SESSION_END`,
//! re-sent (and edited) copies of the session's own demonstrations and train requests, and every
//! 10 s a flood (5 kHz for 0.5 s) of `PERTURB`, `SESSION_END` or hopeless `TRAIN_REQUEST`s.
//!
//! It asserts: the session ran at least 60 s beside the traffic; every trial ran and succeeded;
//! every demonstration the logger announced is on disk (the logger's and the trainer's copy) as
//! it was first announced, and the model is on disk, for its task, with the announced hash;
//! nothing is written outside the session's directory; and each node's RSS is flat: after a 10 s
//! warm-up, the peak of the last quarter of the session is within 10 % (or 512 kB) of the peak
//! before it. Port: 7921.

use integration_tests::{rss_kb, udpm_url, workspace_bin, Listener};
use lcmtypes::{cdsp, LcmMessage};
use nodes::lcm::Lcm;
use rand::{Rng, SeedableRng};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const MAX_MESSAGES: u64 = 60_000;
const MAX_SECONDS: f64 = 150.0;
const TASK: &str = "wire-insertion";
/// Joint angles within the limits whose gripper pose is outside the driver's workspace box (the
/// shoulder turned to its limit: the gripper far to the right of the box; checked below).
const OUT_OF_BOX: [f64; 7] = [-1.7, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];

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

fn train_request(id: i64, task: &str) -> Vec<u8> {
    cdsp::TrainRequest { request_id: id, task: task.into(), ..Default::default() }.encode().unwrap()
}

fn perturb() -> Vec<u8> {
    cdsp::JointCommand {
        arm: "left".into(),
        num_joints: 7,
        names: robot::Arm::Left.joint_names().to_vec(),
        command: vec![3.0; 7],
        ..Default::default()
    }
    .encode()
    .unwrap()
}

/// One random hostile message: its kind (for the counts), channel and bytes.
fn hostile(rng: &mut impl Rng) -> (&'static str, &'static str, Vec<u8>) {
    let channels = nodes::lab::registry::CHANNELS;
    let id = rng.gen_range(1i64 << 40..1 << 41);
    match rng.gen_range(0..10) {
        0 | 1 => {
            let c = channels[rng.gen_range(0..channels.len())].name;
            let n = rng.gen_range(0..64);
            ("garbage", c, (0..n).map(|_| rng.gen()).collect())
        }
        2 => ("path name", "TRAIN_REQUEST", train_request(id, "../../escape")),
        3 => ("unknown task", "TRAIN_REQUEST", train_request(id, &format!("nope-{}", rng.gen::<u16>()))),
        4 => {
            let task = if rng.gen() { "../x" } else { TASK };
            let m = cdsp::PlanRequest {
                plan_id: id,
                task: task.into(),
                arm: "left".into(),
                goal_position: [f64::NAN, 0.0, 0.0],
                goal_orientation: [1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            };
            ("bad plan", "PLAN_REQUEST", m.encode().unwrap())
        }
        5 => {
            let m = cdsp::DemoControl {
                task: "../../escape".into(),
                arm: "left".into(),
                action: cdsp::DemoControl::START,
                demo_id: 1,
                ..Default::default()
            };
            ("path name", "DEMO_CONTROL", m.encode().unwrap())
        }
        6 => {
            // A pose command out of the box would be clamped into it and executed (docs/
            // reliability.md: anyone may drive the arm); these are refused: NaN, or the other arm.
            let (arm, x) = if rng.gen() { ("left", f64::NAN) } else { ("right", 3.0) };
            let m = cdsp::PoseCommand {
                utime: integration_tests::wall_utime(),
                arm: arm.into(),
                plan_id: id,
                position: [x, -2.0, 2.5],
                orientation: [1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            };
            ("bad pose command", "POSE_COMMAND", m.encode().unwrap())
        }
        7 => {
            let m = cdsp::JointCommand {
                utime: integration_tests::wall_utime(),
                arm: "left".into(),
                mode: cdsp::JointCommand::POSITION,
                num_joints: 7,
                names: robot::Arm::Left.joint_names().to_vec(),
                command: OUT_OF_BOX.to_vec(),
                ..Default::default()
            };
            ("out of box", "JOINT_COMMAND", m.encode().unwrap())
        }
        8 => ("test channel", "PERTURB", perturb()),
        _ => ("test channel", "SESSION_END", cdsp::SimClock::new(0, 0).encode().unwrap()),
    }
}

fn flood(rng: &mut impl Rng) -> (&'static str, Vec<u8>) {
    match rng.gen_range(0..3) {
        0 => ("PERTURB", perturb()),
        1 => ("SESSION_END", cdsp::SimClock::new(0, 0).encode().unwrap()),
        _ => ("TRAIN_REQUEST", train_request(rng.gen_range(1i64 << 40..1 << 41), "../flood")),
    }
}

/// What the attacker sent, by kind.
#[derive(Default, Debug)]
struct Sent {
    total: u64,
    by_kind: BTreeMap<&'static str, u64>,
    seconds: f64,
}

impl Sent {
    fn add(&mut self, kind: &'static str) {
        self.total += 1;
        *self.by_kind.entry(kind).or_default() += 1;
    }
}

/// A message of the session as heard: channel and payload.
type Heard = (String, Vec<u8>);

/// The attacker: 200 random hostile messages a second, a flood every 10 s, and copies of the
/// session's own demonstrations (edited: same id, shifted times) and train requests.
fn attack(url: &str, stop: &AtomicBool) -> Sent {
    let lcm = Lcm::new(url).unwrap();
    // The session's messages, heard on a thread of their own (the attacker's floods would fill
    // LCM's queue of a subscription it handled itself), only the task's kept.
    let heard: Arc<Mutex<Vec<Heard>>> = Arc::default();
    let ears = {
        let (heard, url) = (heard.clone(), url.to_owned());
        let stop = Arc::new(AtomicBool::new(false));
        let done = stop.clone();
        let thread = std::thread::spawn(move || {
            let lcm = Lcm::new(&url).unwrap();
            for ch in ["DEMONSTRATION", "TRAIN_REQUEST"] {
                let h = heard.clone();
                lcm.subscribe(ch, move |m| {
                    let ours = cdsp::Demonstration::decode(&m.data).is_ok_and(|d| d.task == TASK)
                        || cdsp::TrainRequest::decode(&m.data).is_ok_and(|r| r.task == TASK);
                    if ours {
                        h.lock().unwrap().push((m.channel.clone(), m.data.clone()));
                    }
                })
                .unwrap();
            }
            while !done.load(Ordering::Relaxed) {
                let _ = lcm.handle_timeout(Duration::from_millis(20));
            }
        });
        (stop, thread)
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(18);
    let (mut sent, mut copied) = (Sent::default(), BTreeSet::new());
    let t0 = Instant::now();
    let mut next_flood = 3.0;
    while !stop.load(Ordering::Relaxed)
        && sent.total < MAX_MESSAGES
        && t0.elapsed().as_secs_f64() < MAX_SECONDS
    {
        for (ch, data) in std::mem::take(&mut *heard.lock().unwrap()) {
            if ch == "DEMONSTRATION" {
                let Ok(mut d) = cdsp::Demonstration::decode(&data) else { continue };
                if d.task == TASK && copied.insert((ch, d.demo_id)) {
                    let _ = lcm.publish("DEMONSTRATION", &data);
                    d.t.iter_mut().for_each(|t| *t += 0.5);
                    let _ = lcm.publish("DEMONSTRATION", &d.encode().unwrap());
                    (0..2).for_each(|_| sent.add("duplicate"));
                }
            } else if let Ok(r) = cdsp::TrainRequest::decode(&data) {
                if r.task == TASK && copied.insert((ch, r.request_id)) {
                    for _ in 0..3 {
                        let _ = lcm.publish("TRAIN_REQUEST", &data);
                        sent.add("duplicate");
                    }
                }
            }
        }
        if t0.elapsed().as_secs_f64() >= next_flood {
            next_flood += 10.0;
            let (ch, data) = flood(&mut rng);
            for _ in 0..500 {
                for _ in 0..5 {
                    let _ = lcm.publish(ch, &data);
                    sent.add("flood");
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        for _ in 0..2 {
            let (kind, ch, data) = hostile(&mut rng);
            let _ = lcm.publish(ch, &data);
            sent.add(kind);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    sent.seconds = t0.elapsed().as_secs_f64();
    ears.0.store(true, Ordering::Relaxed);
    ears.1.join().unwrap();
    sent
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

/// RSS samples of one process: (seconds since the start, kB).
type Samples = Vec<(f64, u64)>;

/// Flat: after `warmup` s, the last quarter's peak is within 10 % (or 512 kB) of the peak
/// before it. Gives (peak before, peak of the last quarter).
fn flat(samples: &Samples, warmup: f64) -> (u64, u64, bool) {
    let s: Vec<&(f64, u64)> = samples.iter().filter(|(t, kb)| *t >= warmup && *kb > 0).collect();
    let (Some(first), Some(last)) = (s.first(), s.last()) else { return (0, 0, false) };
    let cut = first.0 + 0.75 * (last.0 - first.0);
    let before = s.iter().filter(|(t, _)| *t < cut).map(|(_, kb)| *kb).max().unwrap_or(0);
    let end = s.iter().filter(|(t, _)| *t >= cut).map(|(_, kb)| *kb).max().unwrap_or(0);
    (before, end, end <= (before + before / 10).max(before + 512))
}

#[test]
fn a_minute_of_the_realtime_lab_succeeds_beside_hostile_traffic() {
    let (lo, hi) = nodes::lab::driver::DriverConfig::default().workspace;
    let arm = robot::model::Baxter::new().unwrap().arm(robot::Arm::Left).clone();
    let p = arm.fk(&OUT_OF_BOX).unwrap().position;
    assert!((0..3).any(|i| p[i] < lo[i] || p[i] > hi[i]), "{p:?} is out of the box {lo:?}..{hi:?}");
    let port = 7921;
    let url = udpm_url(port);
    let root = tempfile::tempdir().unwrap();
    let out = root.path().join("lab");
    let listen =
        Listener::new(&url, &["DEMONSTRATION", "TRAIN_STATUS", "POSE_MODEL", "HEARTBEAT_BAXTER_DRIVER"]);
    let started = Instant::now();
    let lab = std::process::Command::new(workspace_bin("cdsp"))
        .args(["lab", "--realtime", "--tasks", TASK, "--demos", "3", "--trials", "7"])
        .args(["--port", &port.to_string(), "--out", out.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut lab = LabGuard(lab);
    let stop = Arc::new(AtomicBool::new(false));
    let attacker = {
        let (stop, url) = (stop.clone(), url.clone());
        std::thread::spawn(move || attack(&url, &stop))
    };
    let mut rss: BTreeMap<String, Samples> = BTreeMap::new();
    let status = loop {
        if let Some(s) = lab.0.try_wait().unwrap() {
            break s;
        }
        let t = started.elapsed().as_secs_f64();
        for (pid, name) in children(lab.0.id()) {
            rss.entry(name).or_default().push((t, rss_kb(pid)));
        }
        assert!(t < MAX_SECONDS + 30.0, "the session did not end");
        std::thread::sleep(Duration::from_millis(250));
    };
    let session_s = started.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    let sent = attacker.join().unwrap();
    assert!(status.success(), "cdsp lab failed: see {}", out.join("logs").display());
    eprintln!(
        "soak: session {session_s:.1} s; hostile messages {} in {:.1} s: {:?}",
        sent.total, sent.seconds, sent.by_kind
    );
    assert!(session_s >= 60.0 && sent.seconds >= 60.0, "a minute beside the traffic: {session_s:.1} s");
    // Two copies of each of the 3 demonstrations, three of the train request.
    assert_eq!(sent.by_kind.get("duplicate").copied(), Some(9), "the session's messages were re-sent");

    // Every trial ran and succeeded.
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("trials.json")).unwrap()).unwrap();
    let trials = report["tasks"][0]["results"].as_array().unwrap();
    assert_eq!(trials.len(), 7, "every trial ran");
    assert!(trials.iter().all(|t| t["success"] == true), "{trials:?}");
    assert_eq!(report["tasks"][0]["demos"], 3, "the demonstrator counted each demonstration once");

    // Nothing accepted is lost: each demonstration as the logger first announced it, in the
    // logger's dataset and in the trainer's store; the model of the DONE answer.
    let mut announced: BTreeMap<i64, serde_json::Value> = BTreeMap::new();
    for h in listen.on("DEMONSTRATION") {
        // The attacker's garbage on the channel does not decode; its copies come after.
        let Ok(d) = cdsp::Demonstration::decode(&h.data) else { continue };
        announced.entry(d.demo_id).or_insert_with(|| d.to_json());
    }
    assert_eq!(announced.keys().copied().collect::<Vec<_>>(), [1, 2, 3], "three demonstrations");
    for dir in ["demos", "trainer_demos"] {
        let d = out.join(dir).join(TASK);
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 3, "{dir}: every demonstration kept, no other");
        for (id, first) in &announced {
            let p = d.join(format!("demo_{id}.json"));
            let on_disk = nodes::lab::demo_logger::parse_demo(&p, &std::fs::read(&p).unwrap()).unwrap();
            assert_eq!(&on_disk.to_json(), first, "{} is the demonstration first announced", p.display());
        }
    }
    let done: Vec<cdsp::TrainStatus> = listen
        .on("TRAIN_STATUS")
        .iter()
        .filter_map(|h| cdsp::TrainStatus::decode(&h.data).ok())
        .filter(|s| s.task == TASK && s.state == cdsp::TrainStatus::DONE)
        .collect();
    assert!(!done.is_empty(), "the task was trained");
    let model = learner::pose::PoseModel::load(&out.join(format!("models/{TASK}.json")), TASK).unwrap();
    assert!(
        done.iter().all(|s| s.model_hash == model.content_hash()),
        "the model on disk is the one announced"
    );
    assert!(listen.on("POSE_MODEL").iter().any(|h| cdsp::PoseModel::decode(&h.data).is_ok()));
    let entries: Vec<_> = std::fs::read_dir(root.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(entries, ["lab"], "nothing outside the session's directory");

    // RSS flat per node.
    let driver: Vec<cdsp::Heartbeat> = listen
        .on("HEARTBEAT_BAXTER_DRIVER")
        .iter()
        .filter_map(|h| cdsp::Heartbeat::decode(&h.data).ok())
        .collect();
    let degraded = driver.iter().filter(|h| h.state == cdsp::Heartbeat::DEGRADED).count();
    eprintln!(
        "soak: driver heartbeats {} ({degraded} DEGRADED); last: {:?}",
        driver.len(),
        driver.last().map(|h| &h.status)
    );
    for (name, samples) in &rss {
        let (before, end, ok) = flat(samples, 10.0);
        eprintln!("soak: {name} RSS peak {before} kB before the last quarter, {end} kB in it");
        assert!(ok, "{name}: RSS grew from a peak of {before} kB to {end} kB in the last quarter");
    }
    assert!(rss.len() >= 5, "every node sampled: {:?}", rss.keys().collect::<Vec<_>>());
}
