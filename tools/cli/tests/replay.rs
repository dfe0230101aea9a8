//! `cdsp replay` on the committed session fixture (`tests/fixtures/session`: a reduced lockstep
//! lab session recorded by `lcm-logger`, with the files its nodes wrote; `record` there re-makes
//! it). Every node must replay it identically wherever the test runs, which is what makes a CI
//! machine with another CPU check the same-bits claim of docs/replay.md on every run; edited
//! copies must diverge exactly where they were edited; bad input must exit 2 with the file and
//! the problem. No network: replay reads files only.

use lcmtypes::{cdsp, LcmMessage};
use nodes::lcm::eventlog::{EventLog, LogEvent};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const NODES: [&str; 5] = ["baxter_driver", "demo_logger", "trainer", "pose_generator", "demonstrator"];

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/session")
}

fn fixture_log() -> PathBuf {
    fixture().join("session.lcmlog")
}

fn cdsp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cdsp")).args(args).output().unwrap()
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// `cdsp replay LOG --node NODE ARGS --json`: the exit status and the report.
fn replay(log: &Path, node: &str, args: &[&str]) -> (i32, Value) {
    let mut all = vec!["replay", p(log), "--node", node, "--json"];
    all.extend_from_slice(args);
    let out = cdsp(&all);
    let code = out.status.code().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(code == 0 || code == 1, "cdsp {all:?}: exit {code}: {stderr}");
    (code, serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {stderr}")))
}

/// `cdsp ARGS` must fail with exit 2 and a message containing every one of `needles`.
fn fails_with(args: &[&str], needles: &[&str]) -> String {
    let out = cdsp(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "cdsp {args:?}: {err}");
    assert!(!err.contains("panicked"), "cdsp {args:?} panicked: {err}");
    for n in needles {
        assert!(err.contains(n), "cdsp {args:?}: {n:?} not in: {err}");
    }
    err
}

fn events(path: &Path) -> Vec<LogEvent> {
    EventLog::open(path).unwrap().read_all().unwrap()
}

fn write_log(path: &Path, events: &[LogEvent]) {
    let mut w = EventLog::create(path).unwrap();
    for e in events {
        w.write(e).unwrap();
    }
}

#[test]
fn every_node_replays_the_fixture_identically() {
    for node in NODES {
        let (code, r) = replay(&fixture_log(), node, &[]);
        assert_eq!((code, &r["identical"]), (0, &Value::Bool(true)), "{node}: {r}");
        assert_eq!(r["mode"], "lockstep");
        let (rec, rep) = (r["outputs_recorded"].as_u64().unwrap(), r["outputs_replayed"].as_u64().unwrap());
        assert!(rec > 0 && rec == rep, "{node}: {rec} recorded, {rep} replayed");
        assert!(r["inputs"].as_u64().unwrap() > 0, "{node}");
        assert!(r["first_divergence"].is_null());
        // The node's own messages, beyond the heartbeat and configuration every node sends.
        let own = r["channels"]
            .as_object()
            .unwrap()
            .iter()
            .filter(|(c, _)| !c.starts_with("HEARTBEAT_") && !c.starts_with("CONFIG_"))
            .map(|(_, v)| v["replayed"].as_u64().unwrap())
            .sum::<u64>();
        assert!(own > 0, "{node} replayed no message of its own: {r}");
        // What it would have written is what the recorded run wrote (the fixture keeps those
        // files), and nothing was written.
        for f in r["persisted"].as_array().unwrap() {
            assert_eq!(f["on_disk"], "identical", "{node}: {f}");
        }
        let wrote = r["persisted"].as_array().unwrap().len();
        match node {
            // The model, and the demonstrations it keeps on disk until it trains.
            "trainer" => assert!(wrote > 1, "the model and the demonstrations"),
            "demo_logger" => assert!(wrote >= 2, "the demonstrations"),
            "demonstrator" => assert_eq!(wrote, 1, "trials.json"),
            _ => assert_eq!(wrote, 0),
        }
    }
}

/// A copy of the fixture with one value of message `index` on `channel` changed by `delta`.
fn edited(dir: &Path, channel: &str, index: usize, delta: f64) -> (PathBuf, f64) {
    let mut evs = events(&fixture_log());
    let (mut k, mut old) = (0, 0.0);
    for e in evs.iter_mut().filter(|e| e.channel == channel) {
        if k == index {
            e.data = match channel {
                "POSE_COMMAND" => {
                    let mut m = cdsp::PoseCommand::decode(&e.data).unwrap();
                    old = m.position[1];
                    m.position[1] += delta;
                    m.encode().unwrap()
                }
                "ENDPOINT_STATE" => {
                    let mut m = cdsp::EndpointState::decode(&e.data).unwrap();
                    old = m.position[1];
                    m.position[1] += delta;
                    m.encode().unwrap()
                }
                _ => unreachable!(),
            };
        }
        k += 1;
    }
    assert!(k > index, "the fixture has only {k} {channel} messages");
    let out = dir.join(format!("{channel}_{index}.lcmlog"));
    write_log(&out, &evs);
    (out, old)
}

#[test]
fn an_edited_output_is_the_first_divergence_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let (log, old) = edited(dir.path(), "POSE_COMMAND", 300, 1e-6);
    let (code, r) = replay(&log, "pose_generator", &[]);
    assert_eq!(code, 1, "{r}");
    assert_eq!(r["identical"], false);
    let d = &r["first_divergence"];
    assert_eq!((d["channel"].as_str(), d["index"].as_u64()), (Some("POSE_COMMAND"), Some(300)), "{d}");
    assert_eq!(d["field"], "position[1]");
    assert_eq!(d["replayed"].as_f64(), Some(old));
    assert_eq!(d["recorded"].as_f64(), Some(old + 1e-6));
    assert!(!d["last_inputs"].as_array().unwrap().is_empty());
    // Only that one message differs.
    assert_eq!(r["channels"]["POSE_COMMAND"]["differing"], 1, "{r}");
    // The summary says the same.
    let text = String::from_utf8(cdsp(&["replay", p(&log), "--node", "pose_generator"]).stdout).unwrap();
    assert!(text.contains("first divergence: POSE_COMMAND #300") && text.contains("position[1]"), "{text}");
    // Other nodes that only receive POSE_COMMAND see a changed input, not a changed output of
    // theirs at that index; the driver's state follows the edited command.
    let (code, r) = replay(&log, "baxter_driver", &[]);
    assert_eq!(code, 1, "{r}");
    assert_ne!(r["first_divergence"]["channel"], "POSE_COMMAND");
}

#[test]
fn an_edited_input_moves_the_divergence_to_the_first_output_after_it() {
    let dir = tempfile::tempdir().unwrap();
    // A state during the trial, when the generator is driving (the last ~1000 states).
    let states = events(&fixture_log()).into_iter().filter(|e| e.channel == "ENDPOINT_STATE").count();
    let index = states - 300;
    // 5 cm: the generator integrates its own reference pose and restarts it from the measured
    // one only beyond `resync` (3 cm); a smaller edit changes nothing it publishes.
    let (log, _) = edited(dir.path(), "ENDPOINT_STATE", index, 0.05);
    let (code, r) = replay(&log, "pose_generator", &[]);
    assert_eq!(code, 1, "{r}");
    let d = &r["first_divergence"];
    assert_eq!(d["channel"], "POSE_COMMAND", "{d}");
    // The divergence comes right after the edited state was fed: it is the last input before.
    let last = d["last_inputs"].as_array().unwrap().last().unwrap().clone();
    assert_eq!(
        (last["channel"].as_str(), last["index"].as_u64()),
        (Some("ENDPOINT_STATE"), Some(index as u64)),
        "{d}"
    );
    // At the tick that state was fed, not before (every earlier command is the recorded one).
    let fed = events(&log).into_iter().filter(|e| e.channel == "ENDPOINT_STATE").nth(index).unwrap();
    let t = cdsp::EndpointState::decode(&fed.data).unwrap().utime;
    let at = d["utime"].as_i64().unwrap();
    assert!(at >= t && at <= t + 20_000, "divergence at {at}, edited state at {t}");
}

#[test]
fn what_ifs_change_the_outputs_and_say_so() {
    let log = fixture_log();
    // A shorter plan timeout (the trial takes several seconds): the plan fails instead.
    let (code, r) = replay(&log, "pose_generator", &["--set", "timeout_s=1"]);
    assert_eq!((code, &r["settings_changed"]), (1, &Value::Bool(true)), "{r}");
    let d = &r["first_divergence"];
    assert!(d["channel"] == "PLAN_STATUS" || d["channel"] == "POSE_COMMAND", "{d}");
    // Another model for the generator: the fixture's own model, its goal moved, passes the
    // model checks and changes the commands.
    let model = std::fs::read_to_string(fixture().join("models/wire-insertion.json")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let same = dir.path().join("same.json");
    std::fs::write(&same, &model).unwrap();
    let (code, r) = replay(&log, "pose_generator", &["--model", &format!("wire-insertion={}", p(&same))]);
    assert_eq!(code, 0, "the model the log already has changes nothing: {r}");
    assert_eq!(r["models_replaced"].as_array().unwrap().len(), 1);
    let other = dir.path().join("other.json");
    std::fs::write(&other, train_other_model(dir.path())).unwrap();
    let (code, r) = replay(&log, "pose_generator", &["--model", p(&other)]);
    assert_eq!(code, 1, "{r}");
    assert_eq!(r["first_divergence"]["channel"], "POSE_COMMAND", "{r}");
    // Bad what-ifs.
    fails_with(
        &["replay", p(&log), "--node", "pose_generator", "--set", "timeout=3"],
        &["no setting \"timeout\"", "timeout_s"],
    );
    fails_with(&["replay", p(&log), "--node", "trainer", "--model", p(&same)], &["only the pose_generator"]);
    let junk = dir.path().join("junk.json");
    std::fs::write(&junk, "{\"not\": \"a model\"}").unwrap();
    fails_with(
        &["replay", p(&log), "--node", "pose_generator", "--model", p(&junk)],
        &["junk.json", "not a usable pose model"],
    );
    // A model is used only for its own task.
    fails_with(
        &["replay", p(&log), "--node", "pose_generator", "--model", &format!("pouring={}", p(&same))],
        &["same.json", "a model of task \"wire-insertion\", not of \"pouring\""],
    );
    let pouring = dir.path().join("pouring.json");
    let (m, _) = learner::pose::PoseModel::open("same", &model).unwrap();
    std::fs::write(&pouring, m.to_json("pouring")).unwrap();
    fails_with(
        &["replay", p(&log), "--node", "pose_generator", "--model", p(&pouring)],
        &["no POSE_MODEL of task \"pouring\""],
    );
}

/// A model trained on the fixture's demonstrations with another seed, through the CLI.
fn train_other_model(dir: &Path) -> String {
    // The request's seed decides the model (the trainer's own RNG does not): edit the request.
    let out = dir.join("trainer.lcmlog");
    let mut evs = events(&fixture_log());
    for e in evs.iter_mut().filter(|e| e.channel == "TRAIN_REQUEST") {
        let mut m = cdsp::TrainRequest::decode(&e.data).unwrap();
        m.seed += 1;
        e.data = m.encode().unwrap();
    }
    let edited = dir.join("request.lcmlog");
    write_log(&edited, &evs);
    let (code, r) = replay(&edited, "trainer", &["--out", p(&out)]);
    assert_eq!(code, 1, "another seed, another model: {r}");
    let model = events(&out).into_iter().find(|e| e.channel == "POSE_MODEL").expect("a model");
    cdsp::PoseModel::decode(&model.data).unwrap().model_json
}

#[test]
fn until_and_out() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("replayed.lcmlog");
    let (_, full) = replay(&fixture_log(), "baxter_driver", &[]);
    let (code, r) = replay(&fixture_log(), "baxter_driver", &["--until", "5", "--out", p(&out)]);
    assert_eq!(code, 0, "{r}");
    assert_eq!(r["stopped_at_until"], true);
    let n = r["outputs_replayed"].as_u64().unwrap();
    assert!(n > 0 && n < full["outputs_replayed"].as_u64().unwrap(), "{n}");
    assert!(r["last_utime"].as_i64().unwrap() <= 5_000_000);
    let written = events(&out);
    assert_eq!(written.len() as u64, n);
    assert!(written.iter().all(|e| e.timestamp <= 5_000_000));
    fails_with(&["replay", p(&fixture_log()), "--node", "trainer", "--until", "inf"], &["--until inf"]);
}

#[test]
fn a_trial_sliced_out_of_the_session_replays_for_the_generator() {
    let dir = tempfile::tempdir().unwrap();
    let slice = dir.path().join("trial0.lcmlog");
    let out = cdsp(&["log", "slice", p(&fixture_log()), p(&slice), "--trial", "0"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (code, r) = replay(&slice, "pose_generator", &[]);
    assert_eq!(code, 0, "{r}");
    assert!(r["from_tick"].as_i64().unwrap() > 0);
    assert!(r["channels"]["POSE_COMMAND"]["replayed"].as_u64().unwrap() > 100, "{r}");
    assert!(r["not_compared"]["HEARTBEAT_POSE_GENERATOR"].is_object(), "{r}");
}

#[test]
fn bad_input_exits_2_naming_the_file_and_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let log = fixture_log();
    fails_with(&["replay", p(&log), "--node", "planner"], &["--node \"planner\"", "pose_generator"]);
    fails_with(&["replay", p(&log), "--node", "session_recorder"], &["not a replayable"]);
    // Truncated: cut in the middle of an event.
    let bytes = std::fs::read(&log).unwrap();
    let cut = dir.path().join("cut.lcmlog");
    std::fs::write(&cut, &bytes[..bytes.len() / 2 + 7]).unwrap();
    fails_with(&["replay", p(&cut), "--node", "pose_generator"], &["cut.lcmlog", "truncated", "at byte"]);
    // ... which --lenient replays as far as it goes.
    let out = cdsp(&["replay", p(&cut), "--node", "baxter_driver", "--lenient", "--json"]);
    assert!(matches!(out.status.code(), Some(0) | Some(1)), "{}", String::from_utf8_lossy(&out.stderr));
    // Not a log at all.
    let json = fixture().join("report.json");
    fails_with(&["replay", p(&json), "--node", "trainer"], &["report.json", "not an LCM log"]);
    fails_with(
        &["replay", p(&dir.path().join("none.lcmlog")), "--node", "trainer"],
        &["none.lcmlog", "cannot read"],
    );
    // A log from another program: valid LCM, none of our nodes in it.
    let foreign = dir.path().join("foreign.lcmlog");
    write_log(
        &foreign,
        &[LogEvent { eventnum: 0, timestamp: 1, channel: "EXAMPLE".into(), data: vec![1, 2, 3] }],
    );
    fails_with(
        &["replay", p(&foreign), "--node", "trainer"],
        &["foreign.lcmlog", "no CONFIG_TRAINER", "none"],
    );
    // A log with the generator's configuration but without its inputs.
    let mut evs: Vec<LogEvent> =
        events(&log).into_iter().filter(|e| e.channel.starts_with("CONFIG_")).collect();
    for (i, e) in evs.iter_mut().enumerate() {
        e.eventnum = i as i64;
    }
    let bare = dir.path().join("bare.lcmlog");
    write_log(&bare, &evs);
    fails_with(
        &["replay", p(&bare), "--node", "pose_generator"],
        &["bare.lcmlog", "no input to replay", "ENDPOINT_STATE"],
    );
    // The node is named, the log lacks it: the nodes that are there are listed.
    let no_trainer: Vec<LogEvent> =
        events(&log).into_iter().filter(|e| e.channel != "CONFIG_TRAINER").collect();
    let nt = dir.path().join("no_trainer.lcmlog");
    write_log(&nt, &no_trainer);
    fails_with(&["replay", p(&nt), "--node", "trainer"], &["no CONFIG_TRAINER", "pose_generator"]);
}
