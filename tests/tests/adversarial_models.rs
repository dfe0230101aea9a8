//! A model is accepted only for its own task (issue 18). Model files name the task they were
//! trained for; a model of one task offered for another is refused with the file (or message)
//! and both tasks named: on disk (`cdsp replay --model TASK=FILE`) and over udpm to a live
//! `pose_generator` (`POSE_MODEL`), which keeps the model it has and still plans with it.
//! Port: 7970.

use integration_tests::{udpm_url, wait_until, workspace_bin, ChildGuard, Listener};
use lcmtypes::{cdsp, LcmMessage};
use learner::pose::PoseModel;
use nodes::lcm::Lcm;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/session")
}

/// The fixture session's wire-insertion model, and another model (its goal moved, so another
/// content hash) filed for pouring.
fn models() -> (PoseModel, PoseModel) {
    let good = PoseModel::load(&fixture().join("models/wire-insertion.json"), "wire-insertion").unwrap();
    let mut other = good.clone();
    other.position.goal[0] += 0.05;
    assert_ne!(other.content_hash(), good.content_hash());
    (good, other)
}

fn model_message(task: &str, m: &PoseModel, filed_for: &str) -> Vec<u8> {
    cdsp::PoseModel {
        request_id: 1,
        task: task.into(),
        certificate: cdsp::Certificate { ok: true, content_hash: m.content_hash(), ..Default::default() },
        model_json: m.to_json(filed_for),
        ..Default::default()
    }
    .encode()
    .unwrap()
}

fn statuses(l: &Listener) -> Vec<String> {
    l.on("HEARTBEAT_POSE_GENERATOR")
        .iter()
        .map(|h| cdsp::Heartbeat::decode(&h.data).unwrap().status)
        .collect()
}

#[test]
fn a_live_generator_refuses_a_model_of_another_task_and_keeps_planning_with_its_own() {
    let url = udpm_url(7970);
    let (good, other) = models();
    let listen = Listener::new(&url, &["HEARTBEAT_POSE_GENERATOR", "POSE_COMMAND", "PLAN_STATUS"]);
    let _generator = ChildGuard(
        Command::new(workspace_bin("pose_generator"))
            .args(["--lcm-url", &url, "--heartbeat-ms", "200"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    assert!(wait_until(Duration::from_secs(10), || !statuses(&listen).is_empty()), "it starts");
    let lcm = Lcm::new(&url).unwrap();
    let held = format!("model for wire-insertion ({})", &good.content_hash()[..12]);
    lcm.publish("POSE_MODEL", &model_message("wire-insertion", &good, "wire-insertion")).unwrap();
    assert!(
        wait_until(Duration::from_secs(5), || statuses(&listen).last().is_some_and(|s| s.contains(&held))),
        "the right model is taken: {:?}",
        statuses(&listen).last()
    );
    // A pouring model offered as wire-insertion's, and a file that names no task.
    lcm.publish("POSE_MODEL", &model_message("wire-insertion", &other, "pouring")).unwrap();
    let refused =
        "last error: POSE_MODEL for wire-insertion: a model of task \"pouring\", not of \"wire-insertion\"";
    assert!(
        wait_until(Duration::from_secs(5), || statuses(&listen).last().is_some_and(|s| s.contains(refused))),
        "refused naming both tasks: {:?}",
        statuses(&listen).last()
    );
    let mut untasked: serde_json::Value = serde_json::from_str(&other.to_json("wire-insertion")).unwrap();
    untasked.as_object_mut().unwrap().remove("task");
    let msg = cdsp::PoseModel {
        task: "wire-insertion".into(),
        model_json: untasked.to_string(),
        certificate: cdsp::Certificate { ok: true, content_hash: other.content_hash(), ..Default::default() },
        ..Default::default()
    };
    lcm.publish("POSE_MODEL", &msg.encode().unwrap()).unwrap();
    assert!(
        wait_until(Duration::from_secs(5), || statuses(&listen)
            .last()
            .is_some_and(|s| s.contains("names no task"))),
        "{:?}",
        statuses(&listen).last()
    );
    let last = statuses(&listen).last().cloned().unwrap();
    assert!(
        last.contains(&held) && last.contains("models [\"wire-insertion\"]"),
        "its own model kept: {last}"
    );

    // It still plans with it: a plan toward the model's goal gives commands from the measured pose.
    let goal = good.goal();
    let req = cdsp::PlanRequest {
        plan_id: 77,
        task: "wire-insertion".into(),
        arm: "left".into(),
        goal_position: goal.position,
        goal_orientation: goal.orientation.to_array(),
        ..Default::default()
    };
    lcm.publish("PLAN_REQUEST", &req.encode().unwrap()).unwrap();
    std::thread::sleep(Duration::from_millis(100));
    let start = [goal.position[0] + 0.1, goal.position[1] - 0.05, goal.position[2] + 0.05];
    for k in 0..50 {
        let es = cdsp::EndpointState {
            utime: integration_tests::wall_utime(),
            arm: "left".into(),
            position: start,
            orientation: goal.orientation.to_array(),
            ..Default::default()
        };
        lcm.publish("ENDPOINT_STATE", &es.encode().unwrap()).unwrap();
        std::thread::sleep(Duration::from_millis(10 + (k % 2)));
    }
    let commands: Vec<cdsp::PoseCommand> = listen
        .on("POSE_COMMAND")
        .iter()
        .map(|h| cdsp::PoseCommand::decode(&h.data).unwrap())
        .filter(|c| c.plan_id == 77)
        .collect();
    assert!(commands.len() >= 25, "{} commands for the plan", commands.len());
    // Toward the goal: each command is closer to it than the measured start.
    let d = |p: &[f64; 3]| p.iter().zip(&goal.position).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
    assert!(commands.iter().all(|c| d(&c.position) < d(&start)), "{:?}", commands[0]);
    let failed = listen
        .on("PLAN_STATUS")
        .iter()
        .map(|h| cdsp::PlanStatus::decode(&h.data).unwrap())
        .any(|s| s.plan_id == 77 && s.state == cdsp::PlanStatus::FAILED);
    assert!(!failed, "the plan did not fail");
}

#[test]
fn a_model_file_of_another_task_is_refused_naming_the_file_and_both_tasks() {
    let dir = tempfile::tempdir().unwrap();
    let (_, other) = models();
    let file = dir.path().join("pouring.json");
    std::fs::write(&file, other.to_json("pouring")).unwrap();
    let out = Command::new(workspace_bin("cdsp"))
        .args(["replay", fixture().join("session.lcmlog").to_str().unwrap(), "--node", "pose_generator"])
        .args(["--model", &format!("wire-insertion={}", file.display())])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    let named = format!("{}: a model of task \"pouring\", not of \"wire-insertion\"", file.display());
    assert!(err.contains(&named), "{err}");
    // The learner's loaders refuse it the same way (what a node reading models/<task>.json uses).
    let e = PoseModel::load(&file, "wire-insertion").unwrap_err().to_string();
    assert!(e.contains(&named), "{e}");
    assert!(PoseModel::load(&file, "pouring").is_ok());
}
