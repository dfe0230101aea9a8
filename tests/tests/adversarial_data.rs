//! The demo logger and the trainer under hostile input, over udpm against the release binaries
//! (issue 18): names that are paths, repeated demo ids, two publishers of `JOINT_STATE`, a
//! `TRAIN_REQUEST` flood, a truncated dataset file, a model that cannot be written, `--dataset`
//! without `--tasks`. Ports: 7911 (logger), 7912 (trainer flood), 7913 (failed model write).

use integration_tests::{udpm_url, wait_until, workspace_bin, ChildGuard, Listener};
use lcmtypes::{cdsp, LcmMessage};
use nodes::lab::tasks;
use nodes::lcm::Lcm;
use rand::SeedableRng;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn node(bin: &str, args: &[&str]) -> ChildGuard {
    ChildGuard(
        Command::new(workspace_bin(bin))
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    )
}

fn control(task: &str, action: i32, id: i64) -> Vec<u8> {
    cdsp::DemoControl { task: task.into(), arm: "left".into(), action, demo_id: id, ..Default::default() }
        .encode()
        .unwrap()
}

fn joint_state(utime: i64, s0: f64) -> Vec<u8> {
    let mut q = nodes::lab::driver::NEUTRAL.to_vec();
    q[0] += s0;
    cdsp::JointState {
        utime,
        arm: "left".into(),
        num_joints: 7,
        name: vec![String::new(); 7],
        position: q,
        velocity: vec![0.0; 7],
        effort: vec![0.0; 7],
        ..Default::default()
    }
    .encode()
    .unwrap()
}

/// Every file under `root`, relative to it.
fn files(root: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            if e.path().is_dir() {
                stack.push(e.path());
            } else {
                out.push(e.path().strip_prefix(root).unwrap().display().to_string());
            }
        }
    }
    out.sort();
    out
}

/// One recording: START, 100 joint states (times from `times`), STOP.
fn record(lcm: &Lcm, task: &str, id: i64, times: impl Fn(i64) -> i64) {
    lcm.publish("DEMO_CONTROL", &control(task, cdsp::DemoControl::START, id)).unwrap();
    std::thread::sleep(Duration::from_millis(20));
    for k in 0..100 {
        lcm.publish("JOINT_STATE", &joint_state(times(1_000_000 + k * 10_000), 0.3 * k as f64 / 99.0))
            .unwrap();
        std::thread::sleep(Duration::from_millis(1));
    }
    std::thread::sleep(Duration::from_millis(20));
    lcm.publish("DEMO_CONTROL", &control(task, cdsp::DemoControl::STOP, id)).unwrap();
    std::thread::sleep(Duration::from_millis(100));
}

#[test]
fn the_logger_writes_only_under_its_dataset_and_never_overwrites() {
    let url = udpm_url(7911);
    let root = tempfile::tempdir().unwrap();
    let dataset = root.path().join("a/b/demos");
    std::fs::create_dir_all(&dataset).unwrap();
    let listen = Listener::new(&url, &["DEMONSTRATION", "HEARTBEAT_DEMO_LOGGER"]);
    let _logger = node(
        "demo_logger",
        &["--lcm-url", &url, "--dataset", dataset.to_str().unwrap(), "--heartbeat-ms", "200"],
    );
    let lcm = Lcm::new(&url).unwrap();
    assert!(wait_until(Duration::from_secs(10), || !listen.on("HEARTBEAT_DEMO_LOGGER").is_empty()));
    record(&lcm, "../../escape", 1, |t| t);
    record(&lcm, "t", 1, |t| t);
    let saved = std::fs::read(dataset.join("t/demo_1.json")).unwrap();
    record(&lcm, "t", 1, |t| t + 5); // the same id again
                                     // A second publisher of JOINT_STATE: times that go back every other sample.
    record(&lcm, "t", 2, |t| if (t / 10_000) % 2 == 0 { t } else { t - 15_000 });
    std::thread::sleep(Duration::from_millis(400));
    assert_eq!(
        files(root.path()),
        ["a/b/demos/t/demo_1.json"],
        "nothing outside the dataset, nothing overwritten"
    );
    assert_eq!(std::fs::read(dataset.join("t/demo_1.json")).unwrap(), saved);
    assert_eq!(listen.on("DEMONSTRATION").len(), 1, "one demonstration published");
    let hb: Vec<String> = listen
        .on("HEARTBEAT_DEMO_LOGGER")
        .iter()
        .map(|h| cdsp::Heartbeat::decode(&h.data).unwrap().status)
        .collect();
    let all = hb.join("\n");
    assert!(all.contains("refused demo 2 of t") && all.contains("does not increase"), "{all}");
    assert!(all.contains("saved 1 dropped 1"), "{all}");
}

/// Writes `n` synthetic wire-insertion demonstrations into `dir/wire-insertion/`.
fn dataset(dir: &Path, n: i64) {
    let task = tasks::by_name("wire-insertion").unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let d = dir.join("wire-insertion");
    std::fs::create_dir_all(&d).unwrap();
    for id in 1..=n {
        let start = tasks::jitter(&task.start, 0.03, 0.1, &mut rng);
        let path = tasks::demo_path(&task, &start, &mut rng, 0.01);
        let demo = cdsp::Demonstration {
            task: "wire-insertion".into(),
            demo_id: id,
            arm: "left".into(),
            num_samples: path.len() as i32,
            t: path.iter().map(|(t, _)| *t).collect(),
            position: path.iter().map(|(_, p)| p.xyz()).collect(),
            orientation: path.iter().map(|(_, p)| p.wxyz()).collect(),
            joint_angles: vec![Vec::new(); path.len()],
            ..Default::default()
        };
        std::fs::write(d.join(format!("demo_{id}.json")), demo.to_json().to_string()).unwrap();
    }
}

fn statuses(l: &Listener) -> Vec<cdsp::TrainStatus> {
    l.on("TRAIN_STATUS").iter().map(|h| cdsp::TrainStatus::decode(&h.data).unwrap()).collect()
}

fn request(id: i64, task: &str) -> Vec<u8> {
    cdsp::TrainRequest { request_id: id, task: task.into(), seed: 1, ..Default::default() }.encode().unwrap()
}

#[test]
fn a_train_request_flood_leaves_a_valid_request_answered_within_2_s() {
    let url = udpm_url(7912);
    let root = tempfile::tempdir().unwrap();
    let data = root.path().join("dataset");
    dataset(&data, 4);
    // A truncated file in the dataset: reported and skipped, the trainer starts.
    std::fs::write(data.join("wire-insertion/demo_9.json"), b"{\"utime\": 0, \"task\": \"wire-ins").unwrap();
    let models = root.path().join("models");
    let listen = Listener::new(&url, &["TRAIN_STATUS", "POSE_MODEL", "HEARTBEAT_TRAINER"]);
    let _trainer = node(
        "trainer",
        &[
            "--lcm-url",
            &url,
            "--models",
            models.to_str().unwrap(),
            "--dataset",
            data.to_str().unwrap(),
            "--tasks",
            "wire-insertion",
            "--demo-store",
            root.path().join("store").to_str().unwrap(),
            "--heartbeat-ms",
            "200",
        ],
    );
    assert!(wait_until(Duration::from_secs(10), || !listen.on("HEARTBEAT_TRAINER").is_empty()), "it starts");
    let hb = cdsp::Heartbeat::decode(&listen.on("HEARTBEAT_TRAINER")[0].data).unwrap();
    assert!(
        hb.status.contains("wire-insertion: 4 demos") && hb.status.contains("1 dataset file(s) skipped"),
        "{}",
        hb.status
    );
    // 100,000 requests that can never train: names that are paths, unknown tasks, garbage.
    let lcm = Lcm::new(&url).unwrap();
    let t = Instant::now();
    for i in 0..100_000i64 {
        let m = match i % 4 {
            0 => request(i, "../../escape"),
            1 => request(i, &format!("task-{i}")),
            2 => request(i, "wire-insertion/../../x"),
            _ => b"\x00garbage".to_vec(),
        };
        lcm.publish("TRAIN_REQUEST", &m).unwrap();
    }
    let flood_s = t.elapsed().as_secs_f64();
    // What the kernel still holds of the flood when it ends is the trainer's to drain (datagrams
    // beyond its socket buffer are lost before any node sees them, valid or not): wait until two
    // heartbeats 200 ms apart count the same messages received, at most 10 s.
    let received = || {
        listen
            .on("HEARTBEAT_TRAINER")
            .last()
            .and_then(|m| cdsp::Heartbeat::decode(&m.data).ok())
            .map(|h| h.received)
    };
    let drain = Instant::now();
    let mut last = received();
    while drain.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(450));
        let now = received();
        if now == last {
            break;
        }
        last = now;
    }
    let drain_s = drain.elapsed().as_secs_f64();
    // A valid request, sent 5 times (duplicates collapse into one training).
    let end = Instant::now();
    for id in 0..5 {
        lcm.publish("TRAIN_REQUEST", &request(1_000_000 + id, "wire-insertion")).unwrap();
    }
    // The request is answered (queued, then trained) within 2 s of the flood's drain. Its
    // duplicates may wait behind the training itself (the trainer trains on its own thread of
    // control, a few seconds under load): they are checked below, all DONE by one training.
    let answered = |id: i64| statuses(&listen).iter().any(|s| s.request_id == id);
    assert!(wait_until(Duration::from_secs(2), || answered(1_000_000)), "answered within 2 s");
    let answer_s = end.elapsed().as_secs_f64();
    assert!(
        wait_until(Duration::from_secs(60), || (0..5).all(|id| statuses(&listen)
            .iter()
            .any(|s| s.request_id == 1_000_000 + id && s.state == cdsp::TrainStatus::DONE))),
        "every id DONE: {:?}",
        statuses(&listen).iter().filter(|s| s.request_id >= 1_000_000).collect::<Vec<_>>()
    );
    eprintln!(
        "flood of 100000 sent in {flood_s:.2} s, drained {drain_s:.2} s later; valid requests answered \
         {answer_s:.3} s after that"
    );
    assert_eq!(listen.on("POSE_MODEL").len(), 1, "one training for the five duplicates");
    assert!(models.join("wire-insertion.json").exists());
    assert_eq!(files(&models), ["wire-insertion.json"]);
    assert!(!root.path().join("x").exists() && !root.path().parent().unwrap().join("escape.json").exists());
}

#[test]
fn a_model_that_cannot_be_written_is_failed_and_never_published() {
    let url = udpm_url(7913);
    let root = tempfile::tempdir().unwrap();
    let data = root.path().join("dataset");
    dataset(&data, 3);
    // The models "directory" is a file: the write fails.
    let models = root.path().join("models");
    std::fs::write(&models, b"not a directory").unwrap();
    let listen = Listener::new(&url, &["TRAIN_STATUS", "POSE_MODEL", "HEARTBEAT_TRAINER"]);
    let _trainer = node(
        "trainer",
        &[
            "--lcm-url",
            &url,
            "--models",
            models.to_str().unwrap(),
            "--dataset",
            data.to_str().unwrap(),
            "--tasks",
            "wire-insertion",
        ],
    );
    assert!(wait_until(Duration::from_secs(10), || !listen.on("HEARTBEAT_TRAINER").is_empty()));
    let lcm = Lcm::new(&url).unwrap();
    lcm.publish("TRAIN_REQUEST", &request(7, "wire-insertion")).unwrap();
    assert!(wait_until(Duration::from_secs(60), || statuses(&listen)
        .iter()
        .any(|s| s.request_id == 7 && s.state == cdsp::TrainStatus::FAILED)));
    let failed = statuses(&listen).into_iter().find(|s| s.state == cdsp::TrainStatus::FAILED).unwrap();
    assert!(failed.message.contains("not persisted"), "{}", failed.message);
    assert!(!statuses(&listen).iter().any(|s| s.state == cdsp::TrainStatus::DONE));
    assert!(listen.on("POSE_MODEL").is_empty(), "never published");
}

#[test]
fn a_dataset_without_tasks_is_refused_with_why() {
    let out = Command::new(workspace_bin("trainer"))
        .args(["--lcm-url", &udpm_url(7914), "--models", "/tmp/unused", "--dataset", "/tmp/unused"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no tasks to load"), "{err}");
}

#[test]
fn rollout_refuses_an_infinite_step() {
    let out = Command::new(workspace_bin("cdsp"))
        .args(["rollout", "--model", "/nonexistent.json", "--start", "0,0", "--dt", "inf"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--dt inf"), "{err}");
}
