//! Following a pose stream (`ArmModel::ik_follow`, `Follower`): a stream that runs out of reach on
//! the arm's IK branch (the wrist roll driven past its limit, the old block-assembly goal turn;
//! a target beyond the workspace) is followed with bounded, continuous joint steps to the closest
//! reachable pose, checked against an independent optimality test; a reachable stream is followed
//! as accurately as tracking IK; the null-space motion frees a joint from its limit zone without
//! moving the gripper; bad input is refused.

use std::f64::consts::PI;

use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robot::follow::NEED_DAMPING;
use robot::{
    Arm, ArmModel, AttemptBudget, Baxter, FollowOptions, FollowOutcome, FollowStep, Follower, IkOptions,
    IkTarget, JointVector, Pose, RobotError, DOF,
};

const NEUTRAL: JointVector = [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0];
const DT: f64 = 0.01;

/// Gripper pointing down, turned by `yaw` about the vertical (the lab's block-assembly poses).
fn down(yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(0.0, 0.0, yaw) * UnitQuaternion::from_euler_angles(PI, 0.0, 0.0)
}

fn max_abs_diff(a: &JointVector, b: &JointVector) -> f64 {
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
}

/// The follower's cost, computed from FK alone: ‖p* − p‖² + ρ² · angle(R*, R)².
fn cost(model: &ArmModel, q: &JointVector, target: &Pose, rho: f64) -> f64 {
    let (dp, da) = model.fk(q).unwrap().distance(target);
    dp * dp + rho * rho * da * da
}

/// The old block-assembly motion: from its start above the table to its goal, the block turned
/// from yaw 0.2 to `yaw_end` (minimum-jerk), then the last pose held.
fn block_assembly_stream(yaw_end: f64, steps: usize, hold: usize) -> (Pose, Vec<Pose>) {
    let start = Pose { position: Vector3::new(0.55, 0.62, 0.22), orientation: down(0.2) };
    let goal = Vector3::new(0.68, 0.30, -0.06);
    let mut path: Vec<Pose> = (1..=steps)
        .map(|k| {
            let s = k as f64 / steps as f64;
            let s = s * s * (3.0 - 2.0 * s);
            Pose {
                position: start.position + (goal - start.position) * s,
                orientation: down(0.2 + (yaw_end - 0.2) * s),
            }
        })
        .collect();
    let last = *path.last().unwrap();
    path.extend(std::iter::repeat_n(last, hold));
    (start, path)
}

/// The start the lab's demonstrator would move the arm to (global IK from the neutral pose).
fn start_joints(model: &ArmModel, start: &Pose) -> JointVector {
    model
        .ik_global(
            &IkTarget::Pose(*start),
            Some(&NEUTRAL),
            &mut AttemptBudget::new(60),
            &IkOptions { limit_margin: 0.05, ..IkOptions::default() },
        )
        .unwrap()
        .q
}

/// The largest joint motion of the first-order step that the Cartesian step from `from` to `to`
/// needs at `q`: the damped least-squares solution `(J_wᵀJ_w + λI)⁻¹J_wᵀΔx_w`, λ =
/// `NEED_DAMPING`, by nalgebra's Cholesky (independent of the follower's code).
fn first_order_need(model: &ArmModel, q: &JointVector, from: &Pose, to: &Pose, rho: f64) -> f64 {
    let dp = to.position - from.position;
    let dr = (to.orientation * from.orientation.inverse()).scaled_axis();
    let e = SVector::<f64, 6>::new(dp.x, dp.y, dp.z, rho * dr.x, rho * dr.y, rho * dr.z);
    let mut j: SMatrix<f64, 6, DOF> = model.jacobian(q).unwrap();
    j.fixed_rows_mut::<3>(3).scale_mut(rho);
    let mut h = j.transpose() * j;
    for i in 0..DOF {
        h[(i, i)] += NEED_DAMPING;
    }
    h.cholesky().unwrap().solve(&(j.transpose() * e)).amax()
}

/// Follows `path` from `q0` with the arm tracking every command exactly (measured = command),
/// checking every step against the stated bounds: |Δqᵢ| ≤ vᵢ·dt (the joint speed limits) and
/// max |Δqᵢ| ≤ α·n + ν·dt, n the largest joint motion of the first-order step the stream's
/// Cartesian step needs (from the previous target; for the first command, from the pose the arm
/// is at). Returns every step.
fn follow_checked(model: &ArmModel, q0: JointVector, path: &[Pose], opts: &FollowOptions) -> Vec<FollowStep> {
    let mut f = Follower::new(model.clone(), opts.clone()).unwrap();
    let vmax = model.max_velocity();
    let mut q = q0;
    let mut previous = model.fk(&q0).unwrap();
    let mut steps = Vec::new();
    for (k, p) in path.iter().enumerate() {
        let s = f.follow(&q, &IkTarget::Pose(*p), DT).unwrap();
        for i in 0..DOF {
            let d = (s.q[i] - q[i]).abs();
            assert!(d <= vmax[i] * DT + 1e-12, "step {k}: joint {i} moved {d} rad in {DT} s");
        }
        let need = first_order_need(model, &q, &previous, p, opts.rotation_weight);
        previous = *p;
        let bound = opts.step_gain * need + opts.nullspace_speed * DT + 1e-9;
        assert!(
            s.step_rad <= bound,
            "step {k}: moved {} rad, the Cartesian step needs {need} rad (bound {bound})",
            s.step_rad
        );
        assert!(model.within_limits(&s.q, 0.0), "step {k}: outside the limits");
        q = s.q;
        steps.push(s);
    }
    steps
}

/// No lower cost in the feasible neighbourhood of `q`: the projected gradient (central finite
/// differences of the FK-only cost) vanishes on the free joints and points out of the box on the
/// joints at a limit (the KKT conditions), and a pattern search from `q` over steps of 0.05 down
/// to 1e-5 rad in every coordinate direction and every pair of them finds nothing lower (by more
/// than 1e-8 of the cost).
fn assert_closest(model: &ArmModel, q: &JointVector, target: &Pose, opts: &FollowOptions) {
    let rho = opts.rotation_weight;
    let lo: JointVector = std::array::from_fn(|i| model.lower()[i] + opts.limit_margin);
    let hi: JointVector = std::array::from_fn(|i| model.upper()[i] - opts.limit_margin);
    let c0 = cost(model, q, target, rho);
    // A joint with a 1 m lever changes the cost at 2·sqrt(c) per radian: a gradient below 1e-5 of
    // that is zero for this check.
    let tol = 1e-5 * 2.0 * c0.sqrt();
    let h = 1e-6;
    for i in 0..DOF {
        let at_lo = q[i] <= lo[i] + 1e-9;
        let at_hi = q[i] >= hi[i] - 1e-9;
        let mut qp = *q;
        let mut qm = *q;
        qp[i] += h;
        qm[i] -= h;
        let g = (cost(model, &qp, target, rho) - cost(model, &qm, target, rho)) / (2.0 * h);
        if at_lo {
            assert!(g >= -tol, "joint {i} at its lower limit, but the cost falls going up ({g})");
        } else if at_hi {
            assert!(g <= tol, "joint {i} at its upper limit, but the cost falls going down ({g})");
        } else {
            assert!(g.abs() <= tol, "joint {i} free, cost gradient {g} (cost {c0})");
        }
    }
    let mut dirs: Vec<JointVector> = Vec::new();
    for i in 0..DOF {
        for si in [-1.0, 1.0] {
            let mut d = [0.0; DOF];
            d[i] = si;
            dirs.push(d);
            for k in i + 1..DOF {
                for sk in [-1.0, 1.0] {
                    let mut d2 = d;
                    d2[k] = sk;
                    dirs.push(d2);
                }
            }
        }
    }
    for step in [0.05, 0.01, 1e-3, 1e-4, 1e-5] {
        for d in &dirs {
            let qn: JointVector = std::array::from_fn(|i| (q[i] + step * d[i]).clamp(lo[i], hi[i]));
            let c = cost(model, &qn, target, rho);
            assert!(c >= c0 * (1.0 - 1e-8), "a lower cost {c} < {c0} at step {step} along {d:?}");
        }
    }
}

#[test]
fn the_old_block_assembly_turn_is_followed_without_a_jump_or_a_detour() {
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Left);
    let opts = FollowOptions::default();
    // The old block-assembly goal turn (+π/2) plus 0.4 rad (a trial target adds up to 0.12):
    // 5 s of motion at 100 Hz, then 3 s holding the last target.
    let (start, path) = block_assembly_stream(PI / 2.0 + 0.4, 500, 300);
    let q0 = start_joints(model, &start);
    let steps = follow_checked(model, q0, &path, &opts);

    // The stream runs out of reach: the wrist roll w2 sits on its limit (less the margin) while
    // the target turns on, and the follower says so.
    let w2_floor = model.lower()[6] + opts.limit_margin;
    let blocked =
        steps.iter().filter(|s| s.outcome != FollowOutcome::Reached && s.q[6] <= w2_floor + 1e-9).count();
    assert!(blocked > 50, "only {blocked} steps held on the w2 limit");
    let clamped: Vec<(usize, &FollowStep)> =
        steps.iter().enumerate().filter(|(_, s)| s.outcome.is_clamped()).collect();
    assert!(clamped.len() > 20, "only {} clamped steps", clamped.len());
    // Whenever it reports the closest reachable pose, it is at one.
    for (k, s) in &clamped {
        assert_closest(model, &s.q, &path[*k], &opts);
    }
    // No swing: the gripper never strays 1 cm from the target (the lab's detour measure), and no
    // joint moves more than 0.04 rad (the wrist's 4 rad/s for 10 ms) in a step.
    let detour = steps.iter().map(|s| s.pos_err_m).fold(0.0, f64::max);
    assert!(detour < 0.01, "the gripper strayed {detour} m from the target");
    let jump = steps.windows(2).map(|w| max_abs_diff(&w[0].q, &w[1].q)).fold(0.0, f64::max);
    assert!(jump <= 0.04 + 1e-12, "largest joint step {jump} rad");
    // The wrist unwinds through the other joints (continuously, at the null-space speed once the
    // stream stops) and the held target is reached, w2 off its limit.
    let last = steps.last().unwrap();
    assert_eq!(last.outcome, FollowOutcome::Reached);
    assert!(last.q[6] > w2_floor + 0.1, "w2 ends at {}", last.q[6]);
}

#[test]
fn the_old_driver_logic_swings_on_the_same_stream() {
    // What the test above guards against, measured with the previous driver logic (tracking IK
    // from the last solution, global IK when it fails): one command moves a joint by more than
    // 0.5 rad.
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Left);
    let (start, path) = block_assembly_stream(PI / 2.0 + 0.4, 500, 300);
    let mut q = start_joints(model, &start);
    let io = IkOptions { limit_margin: 0.02, tol_position: 1e-8, tol_rotation: 1e-8, ..IkOptions::default() };
    let mut jump = 0.0f64;
    for p in &path {
        let t = IkTarget::Pose(*p);
        let r = model.ik_tracking(&t, &q, &io).or_else(|_| {
            model.ik_global(
                &t,
                Some(&q),
                &mut AttemptBudget::new(40),
                &IkOptions { extra_attempts: 8, ..io.clone() },
            )
        });
        let qn = match r {
            Ok(s) => s.q,
            Err(RobotError::Unreachable { best_q, .. }) => best_q,
            Err(e) => panic!("{e}"),
        };
        jump = jump.max(max_abs_diff(&qn, &q));
        q = qn;
    }
    assert!(jump > 0.5, "the old logic's largest step was {jump} rad");
}

#[test]
fn a_wound_up_wrist_ends_at_the_closest_pose_on_its_branch() {
    // A straight Cartesian stream (3 s, then 3 s holding) towards the pose of `goal_q`, a
    // configuration within 0.6 rad per joint of the start. Along it the forearm roll w0 and the
    // wrist roll w2 wind onto their limits: the target is out of reach on this branch, although
    // `goal_q` (another branch, 1.7 rad away at the elbow roll e0) reaches it exactly.
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Left);
    let opts = FollowOptions::default();
    let q0 = [0.713, -2.025, 0.479, 0.065, -2.201, 0.101, -2.889];
    let goal_q = [1.179, -2.097, 0.818, 0.441, -1.856, 0.406, -3.009];
    let (from, to) = (model.fk(&q0).unwrap(), model.fk(&goal_q).unwrap());
    let path: Vec<Pose> = (1..=600)
        .map(|k| {
            let s = k.min(300) as f64 / 300.0;
            Pose {
                position: from.position + (to.position - from.position) * s,
                orientation: from.orientation.slerp(&to.orientation, s),
            }
        })
        .collect();
    let steps = follow_checked(model, q0, &path, &opts);
    let jump = steps.windows(2).map(|w| max_abs_diff(&w[0].q, &w[1].q)).fold(0.0, f64::max);
    assert!(jump <= 0.04 + 1e-12, "largest joint step {jump} rad");

    let last = steps.last().unwrap();
    let FollowOutcome::ClosestReachable { pos_err_m, rot_err_rad, at_limit } = last.outcome else {
        panic!("the last step is {:?}", last.outcome)
    };
    assert_eq!((pos_err_m, rot_err_rad), (last.pos_err_m, last.rot_err_rad));
    assert!(rot_err_rad > 0.02 && pos_err_m < 0.005, "residual {pos_err_m} m / {rot_err_rad} rad");
    assert!(at_limit[4] && at_limit[6], "joints on a limit: {at_limit:?}");
    assert!(last.step_rad < 1e-9, "still moving {} rad per step", last.step_rad);
    assert_closest(model, &last.q, &to, &opts);
    let (dp, da) = model.fk(&goal_q).unwrap().distance(&to);
    assert!(dp < 1e-12 && da < 1e-12);
    assert!(
        max_abs_diff(&goal_q, &last.q) > 1.0,
        "the exact solution is only {} rad away",
        max_abs_diff(&goal_q, &last.q)
    );
}

#[test]
fn a_target_beyond_the_workspace_is_approached_in_bounded_steps_to_the_closest_pose() {
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Right);
    let opts = FollowOptions::default();
    let q0 = [0.2, -0.4, 0.3, 1.2, -0.2, 0.9, 0.4];
    let here = model.fk(&q0).unwrap();
    // The set-point moves away at 0.5 m/s for 5 s (2.5 m, far beyond the arm's 1.3 m reach),
    // then stays there for 4 s.
    let dir = Vector3::new(2.0, -1.5, 0.2).normalize();
    let path: Vec<Pose> = (1..=900)
        .map(|k| Pose {
            position: here.position + dir * (0.005 * k.min(500) as f64),
            orientation: here.orientation,
        })
        .collect();
    let steps = follow_checked(model, q0, &path, &opts);
    let jump = steps.windows(2).map(|w| max_abs_diff(&w[0].q, &w[1].q)).fold(0.0, f64::max);
    assert!(jump <= 0.04 + 1e-12, "largest joint step {jump} rad");
    let last = steps.last().unwrap();
    let FollowOutcome::ClosestReachable { pos_err_m, .. } = last.outcome else {
        panic!("the last step is {:?}", last.outcome)
    };
    // The arm reaches about 1.3 m from its shoulder: the target stays over a metre away.
    assert!(pos_err_m > 1.0, "position residual {pos_err_m} m");
    assert!(last.step_rad < 1e-9, "still moving {} rad per step at the end", last.step_rad);
    assert_closest(model, &last.q, path.last().unwrap(), &opts);
}

#[test]
fn following_a_reachable_stream_is_as_accurate_as_tracking_ik() {
    // Smooth joint paths within the limits (every joint a sum of two sines, at most half its speed
    // limit), their FK poses as the stream. Both the follower and tracking IK seeded from its
    // previous solution (the old driver path, driver tolerances) must reach every target to 1e-8.
    let b = Baxter::new().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let io = IkOptions { limit_margin: 0.02, tol_position: 1e-8, tol_rotation: 1e-8, ..IkOptions::default() };
    let opts = FollowOptions::default();
    for arm in Arm::BOTH {
        let model = b.arm(arm);
        let (lo, hi) = (model.lower(), model.upper());
        let vmax = model.max_velocity();
        for _ in 0..10 {
            let centre: JointVector = std::array::from_fn(|i| {
                let m = 0.25 * (hi[i] - lo[i]);
                rng.gen_range(lo[i] + m..=hi[i] - m)
            });
            let amp: JointVector = std::array::from_fn(|i| rng.gen_range(0.05..0.2) * (hi[i] - lo[i]) * 0.5);
            let freq: JointVector =
                std::array::from_fn(|i| (0.5 * vmax[i] / amp[i]).min(2.0) * rng.gen_range(0.3..1.0));
            let phase: JointVector = std::array::from_fn(|_| rng.gen_range(0.0..2.0 * PI));
            let q_at = |t: f64| -> JointVector {
                std::array::from_fn(|i| {
                    centre[i]
                        + amp[i] * (0.7 * (freq[i] * t + phase[i]).sin() + 0.3 * (2.0 * freq[i] * t).sin())
                })
            };
            let path: Vec<Pose> = (1..=300).map(|k| model.fk(&q_at(k as f64 * DT)).unwrap()).collect();
            let steps = follow_checked(model, q_at(0.0), &path, &opts);
            for (k, s) in steps.iter().enumerate() {
                assert_eq!(s.outcome, FollowOutcome::Reached, "{arm} step {k}");
                assert!(
                    s.pos_err_m <= 1e-8 && s.rot_err_rad <= 1e-8,
                    "{arm} step {k}: {} m / {} rad",
                    s.pos_err_m,
                    s.rot_err_rad
                );
            }
            let mut q = q_at(0.0);
            for (k, p) in path.iter().enumerate() {
                let s = model
                    .ik_tracking(&IkTarget::Pose(*p), &q, &io)
                    .unwrap_or_else(|e| panic!("{arm} step {k}: {e}"));
                assert!(s.pos_err_m <= 1e-8 && s.rot_err_rad <= 1e-8);
                q = s.q;
            }
        }
    }
}

#[test]
fn the_null_space_frees_a_joint_from_its_limit_zone_and_the_gripper_stays() {
    // The wrist roll w2 0.1 rad above its lower limit (less the margin), the target the pose it
    // is at, held for 5 s: the follower turns the arm through its self-motion, at most ν·dt per
    // step, until w2 is out of the limit zone (0.35 rad), every step reaching the target.
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Left);
    let opts = FollowOptions::default();
    let floor = model.lower()[6] + opts.limit_margin;
    let q0 = [0.3, -0.5, -0.4, 1.2, 0.5, 1.0, floor + 0.1];
    let pose = model.fk(&q0).unwrap();
    let steps = follow_checked(model, q0, &vec![pose; 500], &opts);
    let mut clearance = 0.1;
    for (k, s) in steps.iter().enumerate() {
        assert_eq!(s.outcome, FollowOutcome::Reached, "step {k}");
        assert!(s.nullspace_rad <= opts.nullspace_speed * DT + 1e-12, "step {k}: {} rad", s.nullspace_rad);
        let c = s.q[6] - floor;
        assert!(c >= clearance - 1e-9 && c <= opts.limit_zone, "step {k}: w2 clearance {clearance} -> {c}");
        clearance = c;
    }
    assert!(clearance > 0.3, "w2 is {clearance} rad from its limit after 5 s");
    // Without the null-space motion the arm does not move.
    let still = FollowOptions { limit_zone: 0.0, ..opts.clone() };
    let steps = follow_checked(model, q0, &vec![pose; 50], &still);
    assert!(steps.iter().all(|s| s.step_rad < 1e-9));
}

#[test]
fn the_follower_restarts_from_the_measured_joints_after_a_push_or_a_reset() {
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Left);
    let mut f = Follower::new(model.clone(), FollowOptions::default()).unwrap();
    let target = IkTarget::Pose(model.fk(&NEUTRAL).unwrap());
    let s = f.follow(&NEUTRAL, &target, DT).unwrap();
    assert_eq!(s.outcome, FollowOutcome::Reached);
    assert_eq!(f.last_command(), Some(s.q));
    // Pushed by 0.5 rad at the elbow: the next step starts from where the arm is.
    let mut pushed = NEUTRAL;
    pushed[3] += 0.5;
    let s = f.follow(&pushed, &target, DT).unwrap();
    assert!(max_abs_diff(&s.q, &pushed) <= s.step_bound.iter().cloned().fold(0.0, f64::max) + 1e-12);
    assert_eq!(f.counters().reanchored, 1);
    f.reset();
    assert_eq!(f.last_command(), None);
    let c = f.counters();
    assert_eq!((c.steps, c.reached + c.approaching + c.clamped), (2, 2));
}

#[test]
fn following_is_deterministic_and_bad_input_is_refused() {
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Left);
    let opts = FollowOptions::default();
    let (start, path) = block_assembly_stream(PI / 2.0, 200, 0);
    let q0 = start_joints(model, &start);
    let a = follow_checked(model, q0, &path, &opts);
    let c = follow_checked(model, q0, &path, &opts);
    assert_eq!(a, c);

    let t = IkTarget::Pose(start);
    let e = model.ik_follow(&t, None, &q0, 0.0, &opts).unwrap_err();
    assert!(matches!(e, RobotError::InvalidParameter { ref name, .. } if name == "dt"), "{e}");
    assert!(model.ik_follow(&t, None, &q0, f64::NAN, &opts).is_err());
    assert!(matches!(
        model.ik_follow(&t, None, &q0[..6], DT, &opts),
        Err(RobotError::WrongJointCount { got: 6, .. })
    ));
    let mut bad = q0;
    bad[2] = f64::INFINITY;
    assert!(matches!(
        model.ik_follow(&t, Some(&t), &bad, DT, &opts),
        Err(RobotError::NonFinite { index: 2, .. })
    ));
    let nan_target = IkTarget::Position(Vector3::new(0.5, f64::NAN, 0.1));
    assert!(matches!(
        model.ik_follow(&t, Some(&nan_target), &q0, DT, &opts),
        Err(RobotError::NonFinite { .. })
    ));
    for bad_opts in [
        FollowOptions { speed_fraction: 1.5, ..opts.clone() },
        FollowOptions { rotation_weight: 0.0, ..opts.clone() },
        FollowOptions { limit_zone: -1.0, ..opts.clone() },
        FollowOptions { max_iterations: 0, ..opts.clone() },
    ] {
        let e = Follower::new(model.clone(), bad_opts).unwrap_err();
        assert!(matches!(e, RobotError::InvalidParameter { .. }), "{e}");
    }
}

#[test]
fn a_position_only_stream_is_followed_with_the_orientation_free() {
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Right);
    let q0 = [-0.2, -0.5, 0.1, 1.0, 0.1, 1.0, -0.1];
    let p0 = model.fk(&q0).unwrap().position;
    let mut f = Follower::new(model.clone(), FollowOptions::default()).unwrap();
    let mut q = q0;
    for k in 1..=200 {
        let t = k as f64 * DT;
        let p = p0 + Vector3::new(0.05 * (2.0 * t).sin(), 0.04 * t, -0.03 * t);
        let s = f.follow(&q, &IkTarget::Position(p), DT).unwrap();
        assert_eq!(s.outcome, FollowOutcome::Reached, "step {k}");
        assert!(s.pos_err_m <= 1e-8 && s.rot_err_rad == 0.0);
        assert!(max_abs_diff(&s.q, &q) < 0.01, "step {k}: {} rad", max_abs_diff(&s.q, &q));
        q = s.q;
    }
}

#[test]
fn the_command_stays_within_max_lead_of_an_arm_that_lags() {
    // The arm does not move (a servo lagging far behind, or held): the commands of a 10 cm
    // stream go no farther from it than `max_lead` plus one step bound, while with no bound they
    // run the whole way ahead.
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Left);
    let start = model.fk(&NEUTRAL).unwrap();
    let path: Vec<Pose> = (1..=100)
        .map(|k| Pose { position: start.position - Vector3::new(0.0, 0.0, 0.001 * k as f64), ..start })
        .collect();
    let lead_of = |opts: FollowOptions| {
        let mut f = Follower::new(model.clone(), opts).unwrap();
        path.iter()
            .map(|p| max_abs_diff(&f.follow(&NEUTRAL, &IkTarget::Pose(*p), DT).unwrap().q, &NEUTRAL))
            .fold(0.0, f64::max)
    };
    let opts = FollowOptions::default();
    let bounded = lead_of(opts.clone());
    // One step bound at most: the wrist's 4 rad/s for a period.
    assert!(bounded <= opts.max_lead + 4.0 * DT + 1e-12, "commands {bounded} rad ahead of the arm");
    let unbounded = lead_of(FollowOptions { max_lead: f64::INFINITY, reanchor: 10.0, ..opts.clone() });
    assert!(unbounded > 2.0 * bounded, "without the bound the commands ran {unbounded} rad ahead");
    let e = Follower::new(model.clone(), FollowOptions { max_lead: 0.0, ..opts }).unwrap_err();
    assert!(e.to_string().contains("max_lead"), "{e}");
}
