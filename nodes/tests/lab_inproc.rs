//! The whole lab in one process (lockstep, in-memory bus): demonstrations, training and trials
//! of a reduced session, checked end to end.

use nodes::lab::demonstrator::{summarize, SessionConfig};
use nodes::lab::inproc;

fn session(task: &str, trials: usize) -> SessionConfig {
    SessionConfig { tasks: vec![task.into()], demos_per_task: 4, trials, ..SessionConfig::default() }
}

#[test]
fn reduced_session_succeeds_on_wire_insertion() {
    let dir = tempfile::tempdir().unwrap();
    let t = std::time::Instant::now();
    let (reports, _log) =
        inproc::run(session("wire-insertion", 3), 5, 200_000, Some(dir.path().into())).unwrap();
    eprintln!("session took {:?}", t.elapsed());
    let s = summarize(&reports[0]);
    eprintln!("{}", serde_json::to_string_pretty(&s).unwrap());
    assert_eq!(s["demos"], 4);
    assert_eq!(s["trials"], 3);
    assert_eq!(s["successes"], 3, "{s}");
    assert_eq!(std::fs::read_dir(dir.path().join("demos/wire-insertion")).unwrap().count(), 4);
    assert!(dir.path().join("models/wire-insertion.json").exists());
}

#[test]
fn a_pushed_arm_still_converges() {
    let cfg = SessionConfig {
        push: Some((1.5, [0.15, 0.0, 0.0, -0.15, 0.0, 0.0, 0.0])),
        ..session("wire-insertion", 2)
    };
    let (reports, log) = inproc::run(cfg, 7, 200_000, None).unwrap();
    assert_eq!(log.iter().filter(|o| o.channel == "PERTURB").count(), 2, "one push per trial");
    let s = summarize(&reports[0]);
    assert_eq!(s["successes"], 2, "{s}");
}

#[test]
fn a_goal_moved_mid_motion_is_reached() {
    let cfg = SessionConfig { goal_change: Some((1.5, [0.0, 0.03, 0.0])), ..session("block-assembly", 2) };
    let (reports, log) = inproc::run(cfg, 8, 200_000, None).unwrap();
    assert_eq!(
        log.iter().filter(|o| o.channel == "PLAN_REQUEST").count(),
        4,
        "each trial: a plan, then its moved goal"
    );
    let s = summarize(&reports[0]);
    assert_eq!(s["successes"], 2, "{s}");
    // The trial is judged against the moved target.
    for r in &reports[0].results {
        assert!(r.final_pos_err_mm < 3.5);
    }
}
