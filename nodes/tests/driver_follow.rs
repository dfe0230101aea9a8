//! The driver following pose streams that run out of reach on the arm's IK branch, through the
//! node host and real messages (docs/ik.md, "The driver's call, each state period"): every
//! `POSE_COMMAND` answered by the next `JOINT_STATE` / `ENDPOINT_STATE`, checked from those alone.
//!
//! - the old block-assembly goal turn (+π/2 and a trial's extra turn) from its start: the wrist
//!   roll reaches its limit, the arm never swings, the out-of-reach commands are flagged;
//! - a stream that winds the forearm and wrist rolls onto their limits: the arm ends at the
//!   closest reachable pose on its branch (checked by the KKT conditions and a pattern search on
//!   the measured joints), while global IK reaches the target exactly more than 1 rad away;
//! - a `JOINT_COMMAND` in between resets the follower: the next stream starts from the measured
//!   joints.

use std::f64::consts::PI;

use lcmtypes::{cdsp, LcmMessage};
use nalgebra::{UnitQuaternion, Vector3};
use nodes::lab::driver::{BaxterDriver, DriverConfig};
use nodes::lab::registry as reg;
use nodes::runtime::{NodeHost, Outgoing};
use robot::{Arm, ArmModel, AttemptBudget, Baxter, IkOptions, IkTarget, JointVector, Pose, DOF};

const PERIOD_US: i64 = 10_000;
const DT: f64 = 0.01;
/// The follower's limit margin and rotation weight (robot::FollowOptions::default()).
const LIMIT_MARGIN: f64 = 0.02;
const RHO: f64 = 0.1;
/// How far the measured gripper may be from the commanded path: the follower's own residual on
/// these streams stays under 1 cm (robot/tests/follow.rs); joints that lag their commands by
/// different amounts add a little; a swing onto another branch is tens of cm.
const DETOUR: f64 = 0.03;

fn down(yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(0.0, 0.0, yaw) * UnitQuaternion::from_euler_angles(PI, 0.0, 0.0)
}

fn model() -> ArmModel {
    Baxter::new().unwrap().arm(Arm::Left).clone()
}

fn max_abs_diff(a: &JointVector, b: &JointVector) -> f64 {
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
}

fn pose_command(p: &Pose, t: i64) -> Vec<u8> {
    cdsp::PoseCommand {
        utime: t,
        source_utime: t,
        arm: "left".into(),
        plan_id: 1,
        position: p.xyz(),
        orientation: p.wxyz(),
        ..Default::default()
    }
    .encode()
    .unwrap()
}

/// One published state of the driver.
struct State {
    q: JointVector,
    pose: Pose,
    out_of_reach: bool,
    clamped: bool,
}

fn decode_states(out: &[Outgoing]) -> Vec<State> {
    let js: Vec<cdsp::JointState> = out
        .iter()
        .filter(|o| o.channel == reg::JOINT_STATE.name())
        .map(|o| cdsp::JointState::decode(&o.data).unwrap())
        .collect();
    let es: Vec<cdsp::EndpointState> = out
        .iter()
        .filter(|o| o.channel == reg::ENDPOINT_STATE.name())
        .map(|o| cdsp::EndpointState::decode(&o.data).unwrap())
        .collect();
    assert_eq!(js.len(), es.len());
    js.iter()
        .zip(&es)
        .map(|(j, e)| State {
            q: j.position.as_slice().try_into().unwrap(),
            pose: Pose::from_slices(&e.position, &e.orientation).unwrap(),
            out_of_reach: e.out_of_reach,
            clamped: j.clamped,
        })
        .collect()
}

/// A driver host whose arm starts at `q0`, with a heartbeat every second; `anywhere` widens the
/// workspace box that pose commands are clamped into to the whole reach of the arm.
fn driver_at(q0: JointVector, anywhere: bool) -> NodeHost<BaxterDriver> {
    let mut cfg = DriverConfig { initial: q0, ..DriverConfig::default() };
    if anywhere {
        cfg.workspace = ([-1.5; 3], [1.5; 3]);
    }
    NodeHost::new(BaxterDriver::new(cfg).unwrap(), 1).with_heartbeat(1_000_000)
}

/// Streams `path` one command per state period from `t0` (each command answered by the state of
/// the same tick, as the generator does); returns the states (the first one is the state before
/// the first command) and everything published.
fn stream(h: &mut NodeHost<BaxterDriver>, t0: i64, path: &[Pose]) -> (Vec<State>, Vec<Outgoing>) {
    let mut out = h.advance_to(t0);
    for (k, p) in path.iter().enumerate() {
        let t = t0 + (k as i64 + 1) * PERIOD_US;
        out.extend(h.deliver(t - PERIOD_US / 2, reg::POSE_COMMAND.name(), &pose_command(p, t)));
        out.extend(h.advance_to(t));
    }
    (decode_states(&out), out)
}

/// The state after each command, paired with the command it answers (the first state is the
/// one before the stream).
fn answered<'a>(states: &'a [State], path: &'a [Pose]) -> impl Iterator<Item = (&'a State, &'a Pose)> {
    states[1..].iter().zip(path)
}

/// The distance (m) from `p` to the polyline through the positions of `path`.
fn distance_to_path(p: &Vector3<f64>, path: &[Pose]) -> f64 {
    path.windows(2)
        .map(|w| {
            let (a, b) = (w[0].position, w[1].position);
            let ab = b - a;
            let s = if ab.norm_squared() > 0.0 {
                ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
            } else {
                0.0
            };
            (p - (a + ab * s)).norm()
        })
        .fold(f64::INFINITY, f64::min)
}

/// (1) no joint faster than its speed limit between two states; (2) the gripper never farther
/// than `detour` m from the commanded path (a swing onto another branch leaves it by tens of cm;
/// an arm held back by the step bounds lags along it); no joint-limit hit. Returns the largest
/// distance (m).
fn assert_bounded(model: &ArmModel, states: &[State], path: &[Pose], detour: f64) -> f64 {
    let vmax = model.max_velocity();
    for (k, w) in states.windows(2).enumerate() {
        for i in 0..DOF {
            let d = (w[1].q[i] - w[0].q[i]).abs();
            assert!(d <= vmax[i] * DT + 1e-9, "state {k}: joint {i} moved {d} rad in {DT} s");
        }
    }
    let mut largest = 0.0f64;
    for (k, (s, _)) in answered(states, path).enumerate() {
        let d = distance_to_path(&s.pose.position, path);
        assert!(d < detour, "state {k}: the gripper is {d} m from the commanded path");
        assert!(!s.clamped, "state {k}: a joint was clamped at a limit");
        largest = largest.max(d);
    }
    largest
}

/// The heartbeat status of the last heartbeat in `out`.
fn last_status(out: &[Outgoing]) -> String {
    let hb = out.iter().rev().find(|o| o.channel == reg::heartbeat_of(reg::LabNode::BaxterDriver)).unwrap();
    cdsp::Heartbeat::decode(&hb.data).unwrap().status
}

/// The number after `label` in a heartbeat status.
fn status_count(status: &str, label: &str) -> u64 {
    let rest =
        &status[status.find(label).unwrap_or_else(|| panic!("no {label:?} in {status:?}")) + label.len()..];
    rest.split_whitespace().next().unwrap().trim_end_matches(';').parse().unwrap()
}

/// The follower's cost from FK alone: ‖p* − p‖² + ρ² · angle(R*, R)².
fn cost(model: &ArmModel, q: &JointVector, target: &Pose) -> f64 {
    let (dp, da) = model.fk(q).unwrap().distance(target);
    dp * dp + RHO * RHO * da * da
}

/// `q` is the closest pose to `target` in its neighbourhood within the limits less the margin:
/// the finite-difference gradient vanishes on the free joints and points out of the box on those
/// at a limit, and a pattern search over single and paired joint steps finds nothing lower.
fn assert_closest(model: &ArmModel, q: &JointVector, target: &Pose) {
    let lo: JointVector = std::array::from_fn(|i| model.lower()[i] + LIMIT_MARGIN);
    let hi: JointVector = std::array::from_fn(|i| model.upper()[i] - LIMIT_MARGIN);
    let c0 = cost(model, q, target);
    let tol = 1e-5 * 2.0 * c0.sqrt();
    let h = 1e-6;
    for i in 0..DOF {
        let (mut qp, mut qm) = (*q, *q);
        qp[i] += h;
        qm[i] -= h;
        let g = (cost(model, &qp, target) - cost(model, &qm, target)) / (2.0 * h);
        if q[i] <= lo[i] + 1e-6 {
            assert!(g >= -tol, "joint {i} at its lower limit, but the cost falls going up ({g})");
        } else if q[i] >= hi[i] - 1e-6 {
            assert!(g <= tol, "joint {i} at its upper limit, but the cost falls going down ({g})");
        } else {
            assert!(g.abs() <= tol, "joint {i} free, cost gradient {g} (cost {c0})");
        }
    }
    for step in [0.05, 0.01, 1e-3, 1e-4] {
        for i in 0..DOF {
            for k in i..DOF {
                for (si, sk) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                    let mut qn = *q;
                    qn[i] += si * step;
                    if k != i {
                        qn[k] += sk * step;
                    }
                    let qn: JointVector = std::array::from_fn(|j| qn[j].clamp(lo[j], hi[j]));
                    let c = cost(model, &qn, target);
                    assert!(c >= c0 * (1.0 - 1e-6), "a lower cost {c} < {c0} at step {step} ({i}, {k})");
                }
            }
        }
    }
}

#[test]
fn the_old_block_assembly_turn_is_followed_without_a_swing_and_flagged() {
    let model = model();
    // The old block-assembly motion (yaw 0.2 → π/2, and the 0.4 rad a far trial target adds):
    // 5 s of motion, then 2 s holding the last target.
    let start = Pose { position: Vector3::new(0.55, 0.62, 0.22), orientation: down(0.2) };
    let goal = Vector3::new(0.68, 0.30, -0.06);
    let yaw_end = PI / 2.0 + 0.4;
    let mut path: Vec<Pose> = (1..=500)
        .map(|k| {
            let s = k as f64 / 500.0;
            let s = s * s * (3.0 - 2.0 * s);
            Pose {
                position: start.position + (goal - start.position) * s,
                orientation: down(0.2 + (yaw_end - 0.2) * s),
            }
        })
        .collect();
    path.extend(std::iter::repeat_n(*path.last().unwrap(), 200));
    let q0 = model
        .ik_global(
            &IkTarget::Pose(start),
            Some(&nodes::lab::driver::NEUTRAL),
            &mut AttemptBudget::new(60),
            &IkOptions { limit_margin: 0.05, ..IkOptions::default() },
        )
        .unwrap()
        .q;
    let mut h = driver_at(q0, false);
    let (states, out) = stream(&mut h, 0, &path);
    assert_eq!(states.len(), path.len() + 1);
    let largest = assert_bounded(&model, &states, &path, DETOUR);
    eprintln!("block-assembly turn: the gripper at most {:.1} mm from the commanded path", largest * 1e3);

    // The wrist roll sits on its limit (less the margin) and the driver says the target is out
    // of reach, in its states and in its heartbeat; nothing failed.
    let w2_floor = model.lower()[6] + LIMIT_MARGIN;
    assert!(states.iter().any(|s| s.q[6] <= w2_floor + 1e-3), "w2 never reached its limit");
    let flagged = states.iter().filter(|s| s.out_of_reach).count();
    let c = h.node().counters();
    assert!(flagged > 0, "no state flagged out of reach");
    assert_eq!(flagged as u64, c.ik_clamped, "one flagged state per out-of-reach command here");
    assert_eq!((c.ik_failures, c.pose_commands), (0, path.len() as u64));
    let status = last_status(&out);
    assert!(status_count(&status, "out of reach") > 0, "{status}");
    assert_eq!(status_count(&status, "ik failures"), 0, "{status}");
    assert_eq!(status_count(&status, "limit hits"), 0, "{status}");
    assert_eq!(h.stats().errors, 0, "{:?}", h.last_error());
}

#[test]
fn a_wound_up_wrist_ends_at_the_closest_reachable_pose_and_a_joint_command_resets_the_follower() {
    let model = model();
    // A straight stream (3 s, then 3 s holding) towards the pose of `goal_q`: the forearm and
    // wrist rolls wind onto their limits on the way (robot/tests/follow.rs).
    let q0 = [0.713, -2.025, 0.479, 0.065, -2.201, 0.101, -2.889];
    let goal_q = [1.179, -2.097, 0.818, 0.441, -1.856, 0.406, -3.009];
    let (from, to) = (model.fk(&q0).unwrap(), model.fk(&goal_q).unwrap());
    let path: Vec<Pose> = (1..=600)
        .map(|k| {
            let s = k.min(300) as f64 / 300.0;
            let s = s * s * (3.0 - 2.0 * s);
            Pose {
                position: from.position + (to.position - from.position) * s,
                orientation: from.orientation.slerp(&to.orientation, s),
            }
        })
        .collect();
    // The stream runs 1.3 m above the base, above the lab's workspace box.
    let mut h = driver_at(q0, true);
    let (states, out) = stream(&mut h, 0, &path);
    let largest = assert_bounded(&model, &states, &path, DETOUR);
    eprintln!("wound-up wrist: the gripper at most {:.1} mm from the commanded path", largest * 1e3);

    // Settled at the closest reachable pose on this branch, said so, while global IK reaches the
    // target exactly on another branch more than 1 rad away.
    let last = states.last().unwrap();
    let before_last = &states[states.len() - 2];
    assert!(max_abs_diff(&last.q, &before_last.q) < 1e-9, "still moving");
    assert!(last.out_of_reach, "the last state is not flagged out of reach");
    let (dp, da) = last.pose.distance(&to);
    assert!(dp < 0.005 && da > 0.02, "residual {dp} m / {da} rad");
    assert_closest(&model, &last.q, &to);
    let exact = model
        .ik_global(&IkTarget::Pose(to), Some(&last.q), &mut AttemptBudget::new(200), &IkOptions::default())
        .unwrap();
    let (dpx, dax) = model.fk(&exact.q).unwrap().distance(&to);
    assert!(dpx < 1e-5 && dax < 1e-5);
    assert!(
        max_abs_diff(&exact.q, &last.q) > 1.0,
        "the exact solution is {} rad away",
        max_abs_diff(&exact.q, &last.q)
    );
    let c = h.node().counters();
    assert!(c.ik_clamped > 0 && c.ik_failures == 0, "{c:?}");
    assert!(status_count(&last_status(&out), "out of reach") > 0);

    // A joint command moves the arm elsewhere (0.3 rad on the shoulder); a new stream then
    // starts from the measured joints, not from the follower's last command: its first state
    // stays where the joint command left the arm.
    let t = 600 * PERIOD_US;
    let mut moved = last.q;
    moved[0] -= 0.3;
    let jc = cdsp::JointCommand {
        utime: t,
        arm: "left".into(),
        mode: cdsp::JointCommand::POSITION,
        num_joints: 7,
        names: Arm::Left.joint_names().to_vec(),
        command: moved.to_vec(),
        speed_ratio: 0.8,
    };
    let mut out = Vec::new();
    for k in 1..=300 {
        out.extend(h.deliver(t + k * PERIOD_US - 1, reg::JOINT_COMMAND.name(), &jc.encode().unwrap()));
        out.extend(h.advance_to(t + k * PERIOD_US));
    }
    let at = decode_states(&out).last().unwrap().q;
    assert!(
        max_abs_diff(&at, &moved) < 1e-3,
        "the joint command left the arm {} rad off",
        max_abs_diff(&at, &moved)
    );
    let reanchored = h.node().counters().ik_reanchored;
    let here = model.fk(&at).unwrap();
    let (states, _) = stream(&mut h, t + 300 * PERIOD_US, &vec![here; 50]);
    assert_eq!(h.node().counters().ik_reanchored, reanchored + 1, "the stream did not restart");
    for s in &states {
        assert!(max_abs_diff(&s.q, &at) < 1e-3, "the arm moved {} rad back", max_abs_diff(&s.q, &at));
    }
}
