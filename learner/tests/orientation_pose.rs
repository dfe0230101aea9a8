//! Pose models (Algorithm 1): position + orientation trained together, one file, one rollout.

use learner::error::FileProblem;
use learner::pose::{train, Pose, PoseDemo, PoseModel, PoseOptions};
use learner::quat::{self, Quat};
use learner::LearnerError;
use nalgebra::Vector3;

/// The minimum-jerk polynomial `10τ³ − 15τ⁴ + 6τ⁵` on `τ ∈ [0, 1]`.
fn min_jerk(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    t * t * t * (10.0 + t * (-15.0 + 6.0 * t))
}

fn demo(name: &str, p0: [f64; 3], q0: Quat, goal: &Pose) -> PoseDemo {
    let n = 301;
    let times: Vec<f64> = (0..n).map(|i| i as f64 * 0.01).collect();
    let e = quat::error(&goal.orientation, &q0);
    let poses = times
        .iter()
        .map(|t| {
            let s = min_jerk(t / 3.0);
            let position = [0, 1, 2].map(|i| p0[i] + (goal.position[i] - p0[i]) * s);
            // rotate along the geodesic from q0 to the goal
            let orientation = quat::exp(&(e * s)) * q0;
            Pose { position, orientation }
        })
        .collect();
    PoseDemo { name: name.into(), times, poses }
}

#[test]
fn pose_model_trains_saves_and_rolls_out() {
    let goal = Pose { position: [0.6, 0.0, 0.2], orientation: quat::exp(&Vector3::new(0.0, 0.7, 0.0)) };
    let demos = vec![
        demo("a", [0.9, 0.3, 0.5], quat::exp(&Vector3::new(0.4, 0.2, 0.1)), &goal),
        demo("b", [0.8, -0.3, 0.4], quat::exp(&Vector3::new(-0.3, 0.5, 0.2)), &goal),
        demo("c", [0.4, 0.25, 0.6], quat::exp(&Vector3::new(0.1, 0.1, -0.4)), &goal),
    ];
    let mut opts = PoseOptions::default();
    opts.position.k = 3;
    opts.orientation.k = 3;
    opts.orientation.refine_iterations = 1;
    let fit = train(&demos, &opts).unwrap();
    assert!(fit.model.certified());

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pose.json");
    fit.model.save(&path, "reach").unwrap();
    let back = PoseModel::load(&path, "reach").unwrap();
    assert_eq!(back.content_hash(), fit.model.content_hash());
    // The task is a label outside the content hash: the same model filed under another task
    // has the same hash, and is refused for any task but its own, naming both.
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(PoseModel::open("t", &fit.model.to_json("other")).unwrap().1, "other");
    let e = PoseModel::load(&path, "pour").unwrap_err();
    assert!(matches!(&e, LearnerError::BadFile { problem: FileProblem::WrongTask { .. }, .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("pose.json") && msg.contains("\"reach\"") && msg.contains("\"pour\""), "{msg}");
    let untasked = text.replacen("  \"task\": \"reach\",\n", "", 1);
    assert_ne!(untasked, text);
    assert!(matches!(
        PoseModel::from_json("t", &untasked, "reach"),
        Err(LearnerError::BadFile { problem: FileProblem::NoTask, .. })
    ));

    // a start outside the demos, a goal moved away from the training goal
    let start = Pose { position: [1.1, -0.5, 0.1], orientation: quat::exp(&Vector3::new(1.2, -0.4, 0.3)) };
    let new_goal = Pose {
        position: [0.5, 0.1, 0.3],
        orientation: quat::exp(&Vector3::new(0.1, 0.0, 0.2)) * goal.orientation,
    };
    let path = back.rollout(&start, &new_goal, 0.01, 30.0);
    let last = path.last().unwrap();
    let (ang, dist) =
        PoseModel::distance(&Pose { position: last.position, orientation: last.orientation }, &new_goal);
    assert!(dist < 5e-3, "position error {dist}");
    assert!(ang < 5e-3, "orientation error {ang}");
    assert!(path.iter().all(|s| (s.orientation.norm() - 1.0).abs() < 1e-12));

    // tampering is detected
    let text = std::fs::read_to_string(dir.path().join("pose.json")).unwrap();
    let tampered = text.replacen("\"kappa\": 0.7", "\"kappa\": 0.71", 1);
    assert_ne!(tampered, text);
    assert!(matches!(
        PoseModel::from_json("t", &tampered, "reach"),
        Err(LearnerError::BadFile { problem: FileProblem::HashMismatch { .. }, .. })
    ));
}

#[test]
fn pose_demo_with_mismatched_lengths_is_refused() {
    let goal = Pose { position: [0.6, 0.0, 0.2], orientation: Quat::identity() };
    let mut d = demo("bad", [0.9, 0.3, 0.5], quat::exp(&Vector3::new(0.4, 0.2, 0.1)), &goal);
    d.times.pop();
    match train(&[d], &PoseOptions::default()) {
        Err(e @ LearnerError::Demo { .. }) => assert!(e.to_string().contains("demo 'bad'"), "{e}"),
        other => panic!("{:?}", other.map(|_| ())),
    }
}
