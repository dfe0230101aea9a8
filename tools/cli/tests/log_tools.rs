//! `cdsp log diff`, `cdsp log cat` selections, `cdsp log slice` and bad-input handling, on real
//! log files of real sessions: reduced lab sessions run in-process (`nodes::lab::inproc`, the
//! lockstep protocol on an in-memory bus) with every published message written as an LCM log.

use lcmtypes::{cdsp, LcmMessage};
use nodes::lab::demonstrator::SessionConfig;
use nodes::lab::inproc;
use nodes::lcm::eventlog::{EventLog, LogEvent};
use nodes::runtime::Outgoing;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// Log timestamps: a wall-clock-like origin plus the simulated time of publication.
const ORIGIN_US: i64 = 1_700_000_000_000_000;

struct Fixture {
    _dir: tempfile::TempDir,
    dir: PathBuf,
    /// The events of the seed-5 session, as written to `a.lcmlog`.
    events: Vec<LogEvent>,
}

fn session(seed: u64) -> Vec<Outgoing> {
    let cfg = SessionConfig {
        tasks: vec!["wire-insertion".into()],
        demos_per_task: 3,
        trials: 3,
        seed,
        ..SessionConfig::default()
    };
    let s = inproc::run(cfg, seed, 200_000, None).unwrap();
    assert_eq!(s.reports[0].results.len(), 3, "the session ran its trials");
    s.log.into_iter().map(|p| p.msg).collect()
}

fn to_events(log: &[Outgoing]) -> Vec<LogEvent> {
    log.iter()
        .enumerate()
        .map(|(i, o)| LogEvent {
            eventnum: i as i64,
            timestamp: ORIGIN_US + o.utime,
            channel: o.channel.clone(),
            data: o.data.clone(),
        })
        .collect()
}

fn write_log(path: &Path, events: &[LogEvent]) {
    let mut w = EventLog::create(path).unwrap();
    for e in events {
        w.write(e).unwrap();
    }
}

fn self_test(ts: i64) -> LogEvent {
    LogEvent { eventnum: 0, timestamp: ts, channel: "LCM_SELF_TEST".into(), data: b"lcm self test".to_vec() }
}

/// Byte offset of each event in a log written by LCM (28-byte header, channel, data).
fn offsets(events: &[LogEvent]) -> Vec<u64> {
    let mut at = 0u64;
    events
        .iter()
        .map(|e| {
            let o = at;
            at += 28 + e.channel.len() as u64 + e.data.len() as u64;
            o
        })
        .collect()
}

/// a.lcmlog and a2.lcmlog: two runs of seed 5 (a2 as another logger would have written it: LCM's
/// self-test messages at other places, and within each simulated instant the channels in another
/// order); b.lcmlog: seed 6.
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().to_path_buf();
        let t = std::time::Instant::now();
        let (a, a2, b) = (session(5), session(5), session(6));
        eprintln!("three sessions in {:?}: {} and {} messages", t.elapsed(), a.len(), b.len());
        let events = to_events(&a);
        let mut with_probe = events.clone();
        with_probe.insert(0, self_test(ORIGIN_US));
        write_log(&dir.join("a.lcmlog"), &with_probe);
        let mut other = to_events(&a2);
        // Stable sort: per channel the order stays, across channels it changes.
        other.sort_by(|x, y| {
            (x.timestamp, std::cmp::Reverse(&x.channel)).cmp(&(y.timestamp, std::cmp::Reverse(&y.channel)))
        });
        other.insert(10, self_test(ORIGIN_US));
        other.insert(20, self_test(ORIGIN_US));
        write_log(&dir.join("a2.lcmlog"), &other);
        write_log(&dir.join("b.lcmlog"), &to_events(&b));
        Fixture { _dir: tmp, dir, events: with_probe }
    })
}

fn cdsp(args: &[&str]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_cdsp")).args(args).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "cdsp {args:?} panicked: {err}");
    out
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

fn diff_json(args: &[&str]) -> (i32, Value) {
    let mut v = vec!["log", "diff", "--json"];
    v.extend_from_slice(args);
    let out = cdsp(&v);
    let code = out.status.code().unwrap();
    assert!(code == 0 || code == 1, "exit {code}: {}", String::from_utf8_lossy(&out.stderr));
    (code, serde_json::from_slice(&out.stdout).unwrap())
}

fn cat_lines(args: &[&str]) -> Vec<Value> {
    let mut v = vec!["log", "cat"];
    v.extend_from_slice(args);
    let out = cdsp(&v);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

#[test]
fn same_seed_sessions_are_identical_and_lcm_s_own_channels_stay_out_by_rule() {
    let f = fixture();
    let (a, a2) = (f.dir.join("a.lcmlog"), f.dir.join("a2.lcmlog"));
    let (code, r) = diff_json(&[p(&a), p(&a2)]);
    assert_eq!(code, 0, "{r:#}");
    assert_eq!(r["identical"], true);
    assert!(r["first_divergence"].is_null());
    let pose = &r["channels"]["POSE_COMMAND"];
    assert!(pose["a"].as_u64().unwrap() > 100 && pose["a"] == pose["b"] && pose["differing"] == 0, "{pose}");
    assert!(r["channels"].as_object().unwrap().len() >= 10);
    assert_eq!(r["not_compared"]["LCM_SELF_TEST"]["a"], 1);
    assert_eq!(r["not_compared"]["LCM_SELF_TEST"]["b"], 2);
    assert!(r["channels"].get("LCM_SELF_TEST").is_none());
    // The rule can be switched off: then LCM's self-test counts differ.
    let (code, r) = diff_json(&[p(&a), p(&a2), "--all-channels"]);
    assert_eq!(code, 1);
    assert_eq!(r["first_divergence"]["channel"], "LCM_SELF_TEST");
    assert_eq!(r["first_divergence"]["index"], 1, "b's second self-test has no partner in a");
    assert_eq!(r["first_divergence"]["only_in"], "b");
    assert!(r["first_divergence"]["field"].is_null());
    assert_eq!(r["first_divergence"]["b"], "(13 undecodable bytes)");
    // The table says the same.
    let out = cdsp(&["log", "diff", p(&a), p(&a2)]);
    assert_eq!(out.status.code(), Some(0));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.ends_with("identical\n") && text.contains("not compared: LCM_SELF_TEST"), "{text}");
}

#[test]
fn another_seed_diverges_and_the_divergence_is_the_first_on_its_channel() {
    let f = fixture();
    let (a, b) = (f.dir.join("a.lcmlog"), f.dir.join("b.lcmlog"));
    let (code, r) = diff_json(&[p(&a), p(&b)]);
    assert_eq!(code, 1);
    assert_eq!(r["identical"], false);
    let d = &r["first_divergence"];
    let ch = d["channel"].as_str().unwrap();
    let k = d["index"].as_u64().unwrap() as usize;
    eprintln!("seed 5 vs 6: first divergence {d}");
    assert_ne!(d["a"], d["b"]);
    // Check it against the logs: messages 0..k of that channel are equal, message k is not.
    let on = |path: &Path| -> Vec<Vec<u8>> {
        EventLog::open(path)
            .unwrap()
            .read_all()
            .unwrap()
            .into_iter()
            .filter(|e| e.channel == ch)
            .map(|e| e.data)
            .collect()
    };
    let (xa, xb) = (on(&a), on(&b));
    assert_eq!(xa[..k], xb[..k]);
    assert!(xa.get(k) != xb.get(k));
    assert_eq!(r["channels"][ch]["first_difference"]["index"], k as u64);
    assert!(r["channels"][ch]["first_difference"]["field"].is_string() || xa.len() != xb.len());
}

/// a.lcmlog with one value of one POSE_COMMAND changed: (path, index on the channel, old, new).
fn edited() -> (PathBuf, usize, f64, f64) {
    let f = fixture();
    let path = f.dir.join("edited.lcmlog");
    let mut events = f.events.clone();
    let k = 57;
    let (i, _) = events.iter().enumerate().filter(|(_, e)| e.channel == "POSE_COMMAND").nth(k).unwrap();
    let mut m = cdsp::PoseCommand::decode(&events[i].data).unwrap();
    let old = m.position[1];
    m.position[1] += 2e-4;
    let new = m.position[1];
    events[i].data = m.encode().unwrap();
    write_log(&path, &events);
    (path, k, old, new)
}

#[test]
fn a_one_value_edit_is_named_exactly_and_tolerance_and_ignored_fields_behave() {
    let f = fixture();
    let a = f.dir.join("a.lcmlog");
    let (e, k, old, new) = edited();
    let (code, r) = diff_json(&[p(&a), p(&e)]);
    assert_eq!(code, 1);
    let d = &r["first_divergence"];
    assert_eq!(d["channel"], "POSE_COMMAND");
    assert_eq!(d["index"], k as u64);
    assert_eq!(d["field"], "position[1]");
    assert_eq!(d["a"].as_f64().unwrap(), old);
    assert_eq!(d["b"].as_f64().unwrap(), new);
    let pose = &r["channels"]["POSE_COMMAND"];
    assert_eq!(pose["differing"], 1);
    assert_eq!(pose["first_difference"]["fields_differing"], 1);
    let max = &pose["max_abs_diff"]["position[*]"];
    assert!((max["value"].as_f64().unwrap() - (new - old).abs()).abs() < 1e-15, "{max}");
    assert_eq!(max["field"], "position[1]");
    let others: u64 =
        r["channels"].as_object().unwrap().values().map(|c| c["differing"].as_u64().unwrap()).sum();
    assert_eq!(others, 1, "only that message differs");
    // Tolerance: 2e-4 apart is equal within 1e-3, not within 1e-5.
    assert_eq!(diff_json(&[p(&a), p(&e), "--tolerance", "1e-3"]).0, 0);
    let (code, r) = diff_json(&[p(&a), p(&e), "--tolerance", "1e-5"]);
    assert_eq!((code, r["first_divergence"]["field"].as_str()), (1, Some("position[1]")));
    // Ignored fields: the field, or the whole array, but not another element.
    assert_eq!(diff_json(&[p(&a), p(&e), "--ignore-field", "position[1]"]).0, 0);
    assert_eq!(diff_json(&[p(&a), p(&e), "--ignore-field", "position"]).0, 0);
    assert_eq!(diff_json(&[p(&a), p(&e), "--ignore-field", "position[0]", "--ignore-field", "utime"]).0, 1);
    // Channel filters: leave POSE_COMMAND out and the logs are identical.
    let (code, r) = diff_json(&[p(&a), p(&e), "--channel", "JOINT_.*", "--channel", "SIM_CLOCK"]);
    assert_eq!(code, 0);
    assert_eq!(r["channels"].as_object().unwrap().len(), 3, "JOINT_STATE, JOINT_COMMAND, SIM_CLOCK");
    assert!(r["not_compared"]["POSE_COMMAND"]["why"].as_str().unwrap().contains("--channel"));
    // The table names the channel, the index and the field.
    let out = cdsp(&["log", "diff", p(&a), p(&e)]);
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains(&format!("first divergence: POSE_COMMAND #{k} ")), "{text}");
    assert!(text.contains("position[1]") && text.ends_with("different\n"), "{text}");
}

#[test]
fn bad_files_exit_2_naming_the_file_and_the_offset() {
    let f = fixture();
    let a = f.dir.join("a.lcmlog");
    let off = offsets(&f.events);
    let bytes = std::fs::read(&a).unwrap();
    let truncated = f.dir.join("truncated.lcmlog");
    std::fs::write(&truncated, &bytes[..bytes.len() - 7]).unwrap();
    let corrupt = f.dir.join("corrupt.lcmlog");
    let mid = off.len() / 2;
    let mut c = bytes.clone();
    c[off[mid] as usize..off[mid] as usize + 4].copy_from_slice(b"JUNK");
    std::fs::write(&corrupt, &c).unwrap();
    let not_log = f.dir.join("notes.txt");
    std::fs::write(&not_log, "these are not the events you are looking for\n").unwrap();
    let dir = f.dir.join("a-directory");
    std::fs::create_dir_all(&dir).unwrap();
    let cases: [(&Path, String); 4] = [
        (&truncated, format!("truncated: event #{} declares", off.len() - 1)),
        (&corrupt, format!("(at byte {})", off[mid])),
        (&not_log, "not an LCM log: it starts with bytes 74 68 65 73".into()),
        (&dir, "is a directory".into()),
    ];
    let out_log = f.dir.join("never.lcmlog");
    for (bad, why) in &cases {
        let runs: Vec<Vec<&str>> = vec![
            vec!["log", "cat", p(bad)],
            vec!["log", "info", p(bad)],
            vec!["log", "diff", p(&a), p(bad)],
            vec!["log", "diff", "--json", p(bad), p(&a)],
            vec!["log", "slice", p(bad), p(&out_log), "--trial", "0"],
        ];
        for args in runs {
            let out = cdsp(&args);
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
            assert!(err.contains(p(bad)) && err.contains(why.as_str()), "{args:?}: {err}");
        }
    }
    assert!(!out_log.exists() && !f.dir.join("never.lcmlog.partial").exists(), "no half-written slice");
    let err = String::from_utf8(cdsp(&["log", "cat", p(&truncated)]).stderr).unwrap();
    assert!(err.contains(&format!("(at byte {})", off[off.len() - 1])), "{err}");

    // --lenient lists what can be read, says what it skipped, and succeeds.
    let all = cat_lines(&[p(&a)]);
    let out = cdsp(&["log", "cat", "--lenient", p(&corrupt)]);
    assert!(out.status.success());
    let got = String::from_utf8(out.stdout).unwrap().lines().count();
    assert_eq!(got, all.len() - 1, "all but the damaged event");
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains(&format!("bytes {}..{} skipped", off[mid], off[mid + 1])), "{err}");
    let out = cdsp(&["log", "info", "--lenient", p(&truncated)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains(&format!("{} events", all.len() - 1)), "{text}");
    // A damaged log slices into a clean one with --lenient.
    let repaired = f.dir.join("repaired.lcmlog");
    assert!(cdsp(&["log", "slice", "--lenient", p(&corrupt), p(&repaired)]).status.success());
    assert_eq!(cat_lines(&[p(&repaired)]).len(), all.len() - 1);
}

/// The events of trial `n` by the definition: from the first PLAN_REQUEST of its plan to the last
/// CONVERGED/FAILED status of that plan (plan ids as the demonstrator numbers them: 2, 3, …).
fn trial_window(events: &[LogEvent], n: usize) -> (i64, usize, usize) {
    let mut plans: Vec<(i64, usize)> = Vec::new();
    for (i, e) in events.iter().enumerate() {
        if e.channel == "PLAN_REQUEST" {
            let r = cdsp::PlanRequest::decode(&e.data).unwrap();
            if !plans.iter().any(|(id, _)| *id == r.plan_id) {
                plans.push((r.plan_id, i));
            }
        }
    }
    let (id, first) = plans[n];
    let last = events
        .iter()
        .enumerate()
        .rev()
        .filter(|(_, e)| e.channel == "PLAN_STATUS")
        .find(|(_, e)| {
            let s = cdsp::PlanStatus::decode(&e.data).unwrap();
            s.plan_id == id && s.state != cdsp::PlanStatus::RUNNING
        })
        .map(|(i, _)| i)
        .unwrap();
    (id, first, last)
}

#[test]
fn trial_selects_exactly_that_trial_s_messages() {
    let f = fixture();
    let a = f.dir.join("a.lcmlog");
    let (plan, first, last) = trial_window(&f.events, 1);
    let lines = cat_lines(&[p(&a), "--trial", "1"]);
    assert_eq!(lines.len(), last - first + 1);
    assert_eq!(lines[0]["channel"], "PLAN_REQUEST");
    assert_eq!(lines[0]["msg"]["plan_id"], plan);
    let end = lines.last().unwrap();
    assert_eq!(end["channel"], "PLAN_STATUS");
    assert_ne!(end["msg"]["state"], 1, "a final status, not RUNNING");
    // Every command of the trial's plan, and only those.
    let all_cmds = cat_lines(&[p(&a), "--channel", "POSE_COMMAND"])
        .into_iter()
        .filter(|l| l["msg"]["plan_id"] == plan)
        .count();
    let cmds = cat_lines(&[p(&a), "--trial", "1", "--channel", "POSE_COMMAND"]);
    assert!(cmds.len() > 50 && cmds.len() == all_cmds, "{} of {all_cmds}", cmds.len());
    assert!(cmds.iter().all(|l| l["msg"]["plan_id"] == plan));
    // Naming the task works; a trial or task that is not there is exit 2 saying what is.
    assert_eq!(cat_lines(&[p(&a), "--trial", "1", "--task", "wire-insertion"]).len(), lines.len());
    let out = cdsp(&["log", "cat", p(&a), "--trial", "3"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("has trials 0 to 2"), "{out:?}");
    let out = cdsp(&["log", "cat", p(&a), "--trial", "0", "--task", "pouring"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn time_windows_on_log_and_simulated_time() {
    let f = fixture();
    let a = f.dir.join("a.lcmlog");
    let sim = cat_lines(&[p(&a), "--sim-time", "--from", "2", "--to", "3", "--channel", "SIM_CLOCK"]);
    assert_eq!(sim.len(), 100, "ticks of 10 ms");
    assert_eq!(sim[0]["msg"]["utime"], 2_000_000);
    assert_eq!(sim[99]["msg"]["utime"], 2_990_000);
    // Log time counts from the first event (here the same origin as simulated time).
    let wall = cat_lines(&[p(&a), "--from", "2", "--to", "3"]);
    assert!(wall
        .iter()
        .all(|l| (ORIGIN_US + 2_000_000..ORIGIN_US + 3_000_000).contains(&l["utime"].as_i64().unwrap())));
    assert!(wall.len() > sim.len());
    // A log without ticks has no simulated time.
    let hb = f.dir.join("heartbeats.lcmlog");
    assert!(cdsp(&["log", "slice", p(&a), p(&hb), "--channel", "HEARTBEAT_.*"]).status.success());
    let out = cdsp(&["log", "cat", p(&hb), "--sim-time", "--to", "1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no SIM_CLOCK ticks"));
}

#[test]
fn a_slice_reads_back_as_the_selection_with_the_models_carried_over() {
    let f = fixture();
    let a = f.dir.join("a.lcmlog");
    let bare = f.dir.join("trial1.bare.lcmlog");
    let out = cdsp(&["log", "slice", p(&a), p(&bare), "--trial", "1", "--no-carry-over"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let want = cat_lines(&[p(&a), "--trial", "1"]);
    assert_eq!(cat_lines(&[p(&bare)]), want);
    // By default the models published before the window come first.
    let full = f.dir.join("trial1.lcmlog");
    assert!(cdsp(&["log", "slice", p(&a), p(&full), "--trial", "1"]).status.success());
    let got = cat_lines(&[p(&full)]);
    let (_, first, _) = trial_window(&f.events, 1);
    // Carried over: the models and what was said once at start (every node's configuration).
    let carried = |c: &str| c == "POSE_MODEL" || c.starts_with("CONFIG_") || c == "CDSP_TYPE_CATALOG";
    let models = f.events[..first].iter().filter(|e| carried(&e.channel)).count();
    assert_eq!(f.events[..first].iter().filter(|e| e.channel == "POSE_MODEL").count(), 1);
    assert_eq!(got.len(), want.len() + models);
    assert!(got[..models].iter().any(|e| e["channel"] == "POSE_MODEL"));
    assert!(got[..models].iter().all(|e| carried(e["channel"].as_str().unwrap())));
    assert_eq!(got[models..], want[..]);
    // Time windows and channels slice the same way; a slice diffs identical with its selection.
    let sel = ["--sim-time", "--from", "1.5", "--to", "4", "--channel", "POSE_COMMAND|ENDPOINT_STATE"];
    let w = f.dir.join("window.lcmlog");
    let mut args = vec!["log", "slice", p(&a), p(&w)];
    args.extend_from_slice(&sel);
    assert!(cdsp(&args).status.success());
    let mut cat = vec![p(&a)];
    cat.extend_from_slice(&sel);
    // The configurations said at start are carried over too (cdsp replay needs them).
    let sliced: Vec<Value> =
        cat_lines(&[p(&w)]).into_iter().filter(|e| !carried(e["channel"].as_str().unwrap())).collect();
    assert_eq!(sliced, cat_lines(&cat));
    assert_eq!(diff_json(&[p(&w), p(&w)]).0, 0);
    // The slice may not overwrite its input.
    let out = cdsp(&["log", "slice", p(&a), p(&a)]);
    assert_eq!(out.status.code(), Some(2));
}
