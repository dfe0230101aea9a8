//! Bad orientation input gives clear errors or warnings, never a panic.

use learner::error::FileProblem;
use learner::orientation_demo::OrientationDemo;
use learner::quat::{self, Quat};
use learner::LearnerError;
use nalgebra::Vector3;

fn clean() -> (Vec<f64>, Vec<Quat>) {
    let t: Vec<f64> = (0..60).map(|i| i as f64 * 0.01).collect();
    let q = t.iter().map(|t| quat::exp(&Vector3::new(0.4 * t, 0.1 * t, -0.3 * t))).collect();
    (t, q)
}

fn err_text(r: learner::Result<(OrientationDemo, Vec<String>)>) -> String {
    match r {
        Err(e @ LearnerError::Demo { .. }) => e.to_string(),
        Err(e) => panic!("unexpected error kind: {e}"),
        Ok(_) => panic!("expected an error"),
    }
}

#[test]
fn nan_is_refused_naming_the_sample() {
    let (t, mut q) = clean();
    q[17].y = f64::NAN;
    let what = err_text(OrientationDemo::from_quaternions("d1", &t, &q));
    assert!(what.contains("d1") && what.contains("sample 17"), "{what}");
    let (mut t2, q2) = clean();
    t2[5] = f64::INFINITY;
    assert!(err_text(OrientationDemo::from_quaternions("d1", &t2, &q2)).contains("sample 5"));
}

#[test]
fn far_from_unit_is_refused_and_near_unit_is_normalised_with_a_warning() {
    let (t, mut q) = clean();
    q[3] = q[3].scale(1.5);
    let what = err_text(OrientationDemo::from_quaternions("d", &t, &q));
    assert!(what.contains("sample 3") && what.contains("far from 1"), "{what}");
    let (t, mut q) = clean();
    q[3] = q[3].scale(1.001);
    q[9] = q[9].scale(0.999);
    let (d, w) = OrientationDemo::from_quaternions("d", &t, &q).unwrap();
    assert!(w.iter().any(|w| w.contains("2 quaternions were not unit")), "{w:?}");
    assert!(d.q.iter().all(|q| (q.norm() - 1.0).abs() < 1e-15));
}

#[test]
fn sign_flips_are_removed_with_a_warning() {
    let (t, q0) = clean();
    let mut q = q0.clone();
    for i in 20..35 {
        q[i] = -q[i];
    }
    let (d, w) = OrientationDemo::from_quaternions("d", &t, &q).unwrap();
    assert!(w.iter().any(|w| w.contains("sign flips")), "{w:?}");
    for (a, b) in d.q.iter().zip(&q0) {
        assert!((a.dot(b) - 1.0).abs() < 1e-15);
    }
    // angular velocity is continuous across the former flips
    let (clean_d, _) = OrientationDemo::from_quaternions("d", &t, &q0).unwrap();
    for (a, b) in d.omega.iter().zip(&clean_d.omega) {
        assert!((a - b).norm() < 1e-12);
    }
}

#[test]
fn constant_trajectories_and_goal_equal_to_start_are_refused() {
    let t: Vec<f64> = (0..20).map(|i| i as f64 * 0.1).collect();
    let q = vec![quat::exp(&Vector3::new(0.1, 0.2, 0.3)); 20];
    assert!(err_text(OrientationDemo::from_quaternions("still", &t, &q)).contains("constant"));
    // leaves and comes back
    let q: Vec<Quat> = t
        .iter()
        .map(|t| quat::exp(&Vector3::new(0.0, 0.0, 0.5 * (std::f64::consts::PI * t / 1.9).sin())))
        .collect();
    let what = err_text(OrientationDemo::from_quaternions("loop", &t, &q));
    assert!(what.contains("goal equals the start"), "{what}");
}

#[test]
fn structural_problems_are_refused() {
    let (t, q) = clean();
    assert!(err_text(OrientationDemo::from_quaternions("d", &t[..10], &q)).contains("10 times for 60"));
    assert!(err_text(OrientationDemo::from_quaternions("d", &t[..2], &q[..2])).contains("at least 3"));
    let mut t2 = t.clone();
    t2[8] = t2[7];
    assert!(err_text(OrientationDemo::from_quaternions("d", &t2, &q)).contains("does not increase"));
    let w = vec![Vector3::new(f64::NAN, 0.0, 0.0); q.len()];
    assert!(
        err_text(OrientationDemo::from_measured("d", &t, &q, &w)).contains("angular velocity is not finite")
    );
}

#[test]
fn bad_csv_files_name_the_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("x.csv");
    std::fs::write(&p, "t,qx,qy\n0,1,2\n").unwrap();
    assert!(matches!(
        OrientationDemo::read_csv(&p),
        Err(LearnerError::BadFile { problem: FileProblem::CsvHeader { .. }, .. })
    ));
    std::fs::write(&p, "t,qw,qx,qy,qz\n0,1,0,0,0\n0.1,1,0,zero,0\n").unwrap();
    match OrientationDemo::read_csv(&p) {
        Err(LearnerError::BadFile { problem: FileProblem::CsvLine { line, .. }, path }) => {
            assert_eq!(line, 3);
            assert!(path.ends_with("x.csv"));
        }
        other => panic!("{:?}", other.map(|_| ())),
    }
    assert!(matches!(
        OrientationDemo::read_csv(&dir.path().join("missing.csv")),
        Err(LearnerError::Io { .. })
    ));
}
