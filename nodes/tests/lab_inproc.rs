//! The whole lab in one process (lockstep, in-memory bus): demonstrations, training and trials
//! of a reduced session, checked end to end, and its traffic checked against the channel
//! registry.

use nodes::lab::demonstrator::{summarize, SessionConfig};
use nodes::lab::inproc;
use nodes::lab::registry::{self, Bus, LabNode, Party};
use std::collections::BTreeSet;

fn session(task: &str, trials: usize) -> SessionConfig {
    SessionConfig { tasks: vec![task.into()], demos_per_task: 4, trials, ..SessionConfig::default() }
}

#[test]
fn reduced_session_succeeds_on_wire_insertion() {
    let dir = tempfile::tempdir().unwrap();
    let t = std::time::Instant::now();
    let reports =
        inproc::run(session("wire-insertion", 3), 5, 200_000, Some(dir.path().into())).unwrap().reports;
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
    let session = inproc::run(cfg, 7, 200_000, None).unwrap();
    let reports = session.reports.clone();
    assert_eq!(session.on("PERTURB").count(), 2, "one push per trial");
    // This session has every kind of traffic (demonstrations, training, plans, a push).
    assert_session_matches_the_registry(&session);
    let s = summarize(&reports[0]);
    assert_eq!(s["successes"], 2, "{s}");
}

#[test]
fn a_goal_moved_mid_motion_is_reached() {
    let cfg = SessionConfig { goal_change: Some((1.5, [0.0, 0.03, 0.0])), ..session("block-assembly", 2) };
    let session = inproc::run(cfg, 8, 200_000, None).unwrap();
    let reports = session.reports.clone();
    assert_eq!(session.on("PLAN_REQUEST").count(), 4, "each trial: a plan, then its moved goal");
    let s = summarize(&reports[0]);
    assert_eq!(s["successes"], 2, "{s}");
    // The trial is judged against the moved target.
    for r in &reports[0].results {
        assert!(r.final_pos_err_mm < 3.5);
    }
}

/// The channel registry against what the nodes really did in `session`: every message on a
/// channel the registry lists, published by a node it names, with the registry's type; every
/// node's subscriptions the registry's; every channel the nodes publish on the session URL seen.
fn assert_session_matches_the_registry(session: &inproc::Session) {
    let mut seen = BTreeSet::new();
    for p in &session.log {
        let ch = &p.msg.channel;
        let info = registry::find(ch)
            .unwrap_or_else(|| panic!("{} published {ch}, which the registry lacks", p.node));
        // The in-process lab logs the lockstep master's clock as the driver's.
        let master = p.node == LabNode::BaxterDriver && info.publishers.contains(&Party::Master);
        assert!(
            info.publishers.contains(&Party::Node(p.node)) || master,
            "{} published {ch}; the registry says {:?} publish it",
            p.node,
            info.publishers
        );
        let fp = u64::from_be_bytes(p.msg.data[..8].try_into().unwrap());
        assert_eq!(
            fp,
            info.fingerprint,
            "{} published {ch} with fingerprint 0x{fp:016x} ({:?}); the registry says {}",
            p.node,
            lcmtypes::type_name_of(fp),
            info.type_name
        );
        seen.insert(ch.clone());
    }
    for (node, subs) in &session.subscriptions {
        let got: BTreeSet<&String> = subs.iter().collect();
        let want = registry::subscriptions_of(*node);
        assert_eq!(got, want.iter().collect(), "{node}: subscriptions differ from the registry's");
    }
    assert_eq!(session.subscriptions.len(), 5, "every in-process node was checked");
    // The session exercised every channel its nodes publish on the session URL.
    let in_session = [
        LabNode::BaxterDriver,
        LabNode::DemoLogger,
        LabNode::Trainer,
        LabNode::PoseGenerator,
        LabNode::Demonstrator,
    ];
    for c in registry::CHANNELS.iter().filter(|c| c.bus == Bus::Session) {
        if c.publishers.iter().any(|p| matches!(p, Party::Node(n) if in_session.contains(n))) {
            assert!(seen.contains(c.name), "{} was never published in the session", c.name);
        }
    }
}

#[test]
fn the_session_recorder_subscribes_what_the_registry_records() {
    use nodes::runtime::Node;
    let dir = tempfile::tempdir().unwrap();
    let rec = nodes::lab::recorder::Recorder::create(&dir.path().join("r.lcmlog")).unwrap();
    assert_eq!(rec.subscriptions(), registry::subscriptions_of(LabNode::SessionRecorder));
    assert!(rec.subscriptions().len() >= 19);
}
