//! Inverse kinematics: FK/IK round trips in both modes, position-only targets, singular
//! configurations, unreachable targets, seed preference, the Rethink-style request, bad input.

use std::cell::Cell;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robot::{
    Arm, ArmModel, AttemptBudget, Baxter, Clock, ClockBudget, IkOptions, IkRequest, IkTarget, JointVector,
    Pose, RobotError, SeedMode, SeedUsed,
};

fn random_q(model: &ArmModel, rng: &mut ChaCha8Rng) -> JointVector {
    let (lo, hi) = (model.lower(), model.upper());
    std::array::from_fn(|i| rng.gen_range(lo[i]..=hi[i]))
}

fn dist(a: &JointVector, b: &JointVector) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt()
}

fn assert_reaches(model: &ArmModel, q: &JointVector, goal: &Pose, tol: f64) {
    assert!(model.within_limits(q, 0.0), "solution outside the limits: {q:?}");
    let (dp, dr) = model.fk(q).unwrap().distance(goal);
    assert!(dp <= tol && dr <= tol, "residual {dp:e} m / {dr:e} rad");
}

#[test]
fn global_round_trip_both_arms() {
    let b = Baxter::new().unwrap();
    let opts = IkOptions::default();
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    for arm in Arm::BOTH {
        let model = b.arm(arm);
        for _ in 0..300 {
            let goal = model.fk(&random_q(model, &mut rng)).unwrap();
            let sol =
                model.ik_global(&IkTarget::Pose(goal), None, &mut AttemptBudget::new(500), &opts).unwrap();
            assert_reaches(model, &sol.q, &goal, 1e-5);
        }
    }
}

#[test]
fn tracking_round_trip_stays_near_the_seed() {
    let b = Baxter::new().unwrap();
    let opts = IkOptions::default();
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    for arm in Arm::BOTH {
        let model = b.arm(arm);
        for _ in 0..300 {
            let q_true = random_q(model, &mut rng);
            let seed = model.clamp(&std::array::from_fn(|i| q_true[i] + rng.gen_range(-0.1..=0.1)));
            let goal = model.fk(&q_true).unwrap();
            let sol = model.ik_tracking(&IkTarget::Pose(goal), &seed, &opts).unwrap();
            assert_reaches(model, &sol.q, &goal, 1e-5);
            // 7 joints, 6 constraints: a one-parameter family of solutions; we must land on the
            // nearby part of it, not on another branch.
            assert!(dist(&sol.q, &seed) < 0.5, "tracking jumped {} rad from the seed", dist(&sol.q, &seed));
        }
    }
}

#[test]
fn position_only_round_trip() {
    let b = Baxter::new().unwrap();
    let opts = IkOptions::default();
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let model = b.arm(Arm::Right);
    for _ in 0..200 {
        let p = model.fk(&random_q(model, &mut rng)).unwrap().position;
        let sol = model.ik_global(&IkTarget::Position(p), None, &mut AttemptBudget::new(200), &opts).unwrap();
        assert!((model.fk(&sol.q).unwrap().position - p).norm() <= 1e-5);
        assert_eq!(sol.rot_err_rad, 0.0);
    }
}

#[test]
fn singular_configurations_are_solved() {
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Left);
    let opts = IkOptions::default();
    // Elbow straight (e1 = 0) and wrist straight (w1 = 0): the Jacobian loses rank.
    for q in [
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.3, -0.4, 0.0, 0.0, 0.5, 0.0, -0.2],
        [-0.2, 0.5, 1.0, 0.0, 0.0, 1.0, 0.0],
    ] {
        let goal = model.fk(&q).unwrap();
        let sol = model.ik_global(&IkTarget::Pose(goal), None, &mut AttemptBudget::new(500), &opts).unwrap();
        assert_reaches(model, &sol.q, &goal, 1e-5);
        let seed: JointVector = std::array::from_fn(|i| q[i] + 0.05);
        let sol = model.ik_tracking(&IkTarget::Pose(goal), &model.clamp(&seed), &opts).unwrap();
        assert_reaches(model, &sol.q, &goal, 1e-5);
    }
}

#[test]
fn unreachable_target_is_an_error_with_the_best_residual() {
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Left);
    let goal = Pose::from_slices(&[3.0, 0.0, 0.5], &[1.0, 0.0, 0.0, 0.0]).unwrap();
    let err = model
        .ik_global(&IkTarget::Pose(goal), None, &mut AttemptBudget::new(5), &IkOptions::default())
        .unwrap_err();
    match err {
        RobotError::Unreachable { best_pos_err_mm, attempts, best_q, .. } => {
            // The arm reaches ~1.3 m from its shoulder near y = 0.26 m: at least ~1.5 m short.
            assert!(best_pos_err_mm > 1000.0, "best residual {best_pos_err_mm} mm");
            assert_eq!(attempts, 5);
            assert!(model.within_limits(&best_q, 0.0));
            let msg = err.to_string();
            assert!(msg.contains("mm") && msg.contains("deg"), "{msg}");
        }
        other => panic!("expected Unreachable, got {other:?}"),
    }
    // Tracking mode likewise.
    let err =
        model.ik_tracking(&IkTarget::Position(Vector3::new(0.0, 3.0, 0.0)), &[0.0; 7], &IkOptions::default());
    assert!(matches!(err, Err(RobotError::Unreachable { .. })));
}

#[test]
fn a_wall_clock_style_budget_stops_the_restarts() {
    // A fake clock advancing 10 µs per reading: a 1 ms budget allows ~100 readings.
    struct Fake(Cell<u64>);
    impl Clock for Fake {
        fn now_ns(&self) -> u64 {
            let t = self.0.get() + 10_000;
            self.0.set(t);
            t
        }
    }
    let b = Baxter::new().unwrap();
    let clock = Fake(Cell::new(0));
    let goal = IkTarget::Position(Vector3::new(2.5, 0.0, 0.0));
    let mut budget = ClockBudget::new(&clock, 1_000_000);
    match b.arm(Arm::Left).ik_global(&goal, None, &mut budget, &IkOptions::default()) {
        Err(RobotError::Unreachable { attempts, .. }) => {
            assert!((50..=101).contains(&attempts), "{attempts} attempts")
        }
        other => panic!("expected Unreachable, got {other:?}"),
    }
}

#[test]
fn solves_are_deterministic() {
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Right);
    let mut rng = ChaCha8Rng::seed_from_u64(24);
    for _ in 0..20 {
        let goal = IkTarget::Pose(model.fk(&random_q(model, &mut rng)).unwrap());
        let a = model.ik_global(&goal, None, &mut AttemptBudget::new(100), &IkOptions::default()).unwrap();
        let c = model.ik_global(&goal, None, &mut AttemptBudget::new(100), &IkOptions::default()).unwrap();
        assert_eq!(a, c);
    }
}

#[test]
fn extra_attempts_prefer_the_solution_closest_to_the_seed() {
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Left);
    let mut rng = ChaCha8Rng::seed_from_u64(25);
    let mut strictly_better = 0;
    for _ in 0..30 {
        let goal = IkTarget::Pose(model.fk(&random_q(model, &mut rng)).unwrap());
        let seed = random_q(model, &mut rng);
        let first = model
            .ik_global(&goal, Some(&seed), &mut AttemptBudget::new(1000), &IkOptions::default())
            .unwrap();
        let opts = IkOptions { extra_attempts: 30, ..IkOptions::default() };
        let best = model.ik_global(&goal, Some(&seed), &mut AttemptBudget::new(1000), &opts).unwrap();
        assert!(dist(&best.q, &seed) <= dist(&first.q, &seed) + 1e-12);
        if dist(&best.q, &seed) < dist(&first.q, &seed) - 1e-6 {
            strictly_better += 1;
        }
    }
    assert!(strictly_better > 0, "the extra attempts never found a closer solution");
}

#[test]
fn rethink_style_requests() {
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Left);
    let current = [0.2, -0.6, 0.1, 1.0, -0.1, 0.9, 0.3];
    let near: JointVector = std::array::from_fn(|i| current[i] + 0.05);
    let target = IkTarget::Pose(model.fk(&near).unwrap());
    let opts = IkOptions::default();

    let req =
        IkRequest { target, seed_mode: SeedMode::Current, user_seed: None, current: Some(current.to_vec()) };
    let r = model.ik_request(&req, &mut AttemptBudget::new(100), &opts).unwrap();
    assert_eq!(r.seed_used, SeedUsed::Current);
    assert!(dist(&r.solution.q, &current) < 0.5);

    let req =
        IkRequest { target, seed_mode: SeedMode::Auto, user_seed: Some(current.to_vec()), current: None };
    assert_eq!(
        model.ik_request(&req, &mut AttemptBudget::new(100), &opts).unwrap().seed_used,
        SeedUsed::User
    );

    let req = IkRequest { target, seed_mode: SeedMode::Auto, user_seed: None, current: None };
    let used = model.ik_request(&req, &mut AttemptBudget::new(100), &opts).unwrap().seed_used;
    assert!(matches!(used, SeedUsed::MidRange | SeedUsed::Random));

    let req =
        IkRequest { target, seed_mode: SeedMode::User, user_seed: None, current: Some(current.to_vec()) };
    assert!(matches!(
        model.ik_request(&req, &mut AttemptBudget::new(10), &opts),
        Err(RobotError::BadRequest(_))
    ));
    let req =
        IkRequest { target, seed_mode: SeedMode::Current, user_seed: None, current: Some(vec![0.0; 5]) };
    assert!(matches!(
        model.ik_request(&req, &mut AttemptBudget::new(10), &opts),
        Err(RobotError::WrongJointCount { .. })
    ));
}

#[test]
fn bad_ik_input_is_refused_clearly() {
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Left);
    let opts = IkOptions::default();
    let good = model.fk(&[0.0; 7]).unwrap();

    // NaN / inf targets (built around the validating constructor, as a careless caller might).
    let mut nan = good;
    nan.position.y = f64::NAN;
    let e = model.ik_tracking(&IkTarget::Pose(nan), &[0.0; 7], &opts).unwrap_err();
    assert!(matches!(e, RobotError::NonFinite { .. }), "{e}");
    let e = model.ik_global(
        &IkTarget::Position(Vector3::new(f64::INFINITY, 0.0, 0.0)),
        None,
        &mut AttemptBudget::new(3),
        &opts,
    );
    assert!(matches!(e, Err(RobotError::NonFinite { .. })));
    assert!(matches!(
        Pose::from_slices(&[0.5, f64::NAN, 0.1], &[1.0, 0.0, 0.0, 0.0]),
        Err(RobotError::NonFinite { .. })
    ));

    // Non-unit quaternions: close → normalised, far → refused.
    let p = Pose::from_slices(&[0.5, 0.5, 0.1], &[1.004, 0.0, 0.0, 0.0]).unwrap();
    assert!((p.orientation.norm() - 1.0).abs() < 1e-12);
    let e = Pose::from_slices(&[0.5, 0.5, 0.1], &[0.5, 0.0, 0.0, 0.0]).unwrap_err();
    assert!(matches!(e, RobotError::NonUnitQuaternion { .. }));
    assert!(e.to_string().contains("0.5"), "{e}");
    assert!(Pose::from_slices(&[0.0; 3], &[0.0; 4]).is_err());

    // Wrong number of joints in a seed; a bad option.
    assert!(matches!(
        model.ik_tracking(&IkTarget::Pose(good), &[0.0; 8], &opts),
        Err(RobotError::WrongJointCount { got: 8, .. })
    ));
    let bad = IkOptions { tol_position: -1.0, ..IkOptions::default() };
    assert!(matches!(
        model.ik_tracking(&IkTarget::Pose(good), &[0.0; 7], &bad),
        Err(RobotError::InvalidParameter { .. })
    ));
}

#[test]
fn a_typed_but_non_unit_quaternion_is_normalised_or_refused() {
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Left);
    let goal = model.fk(&[0.1, -0.4, 0.2, 1.1, 0.0, 0.9, 0.0]).unwrap();
    let scaled = |s: f64| {
        let q = goal.orientation.into_inner() * s;
        IkTarget::Pose(Pose {
            position: goal.position,
            orientation: nalgebra::UnitQuaternion::new_unchecked(q),
        })
    };
    let sol =
        model.ik_global(&scaled(1.005), None, &mut AttemptBudget::new(200), &IkOptions::default()).unwrap();
    assert_reaches(model, &sol.q, &goal, 1e-5);
    let e =
        model.ik_global(&scaled(1.5), None, &mut AttemptBudget::new(200), &IkOptions::default()).unwrap_err();
    assert!(matches!(e, RobotError::NonUnitQuaternion { .. }), "{e}");
}
