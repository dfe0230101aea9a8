//! The pose generator integrates its plan's reference pose, not the measured one: the arm's
//! servo lag never feeds back into the learned dynamics (docs/lab.md, "The generator's reference
//! pose"), while a push (the arm farther than `resync` from the reference) restarts the reference
//! where the arm is. Checked through the node host with the lab's real wire-insertion model from
//! the session fixture.

use lcmtypes::{cdsp, LcmMessage};
use learner::pose::PoseModel;
use nalgebra::{UnitQuaternion, Vector3};
use nodes::lab::generator::{GeneratorConfig, PoseGenerator};
use nodes::runtime::NodeHost;
use std::collections::VecDeque;

const PERIOD_US: i64 = 10_000;

fn model() -> PoseModel {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures/session/models/wire-insertion.json");
    PoseModel::load(std::path::Path::new(path), "wire-insertion").expect("the fixture's model")
}

/// A generator with the model and a plan to its goal, fed nothing yet.
fn generator(model: &PoseModel) -> NodeHost<PoseGenerator> {
    let mut gen = PoseGenerator::new(GeneratorConfig::default());
    gen.insert_model("wire-insertion", model.clone());
    let mut h = NodeHost::new(gen, 1);
    let goal = model.goal();
    let req = cdsp::PlanRequest {
        plan_id: 1,
        task: "wire-insertion".into(),
        arm: "left".into(),
        goal_position: goal.position,
        goal_orientation: goal.orientation.to_array(),
        ..Default::default()
    };
    h.deliver(0, "PLAN_REQUEST", &req.encode().unwrap());
    h
}

fn state(now: i64, p: Vector3<f64>, q: &UnitQuaternion<f64>) -> Vec<u8> {
    cdsp::EndpointState {
        utime: now,
        arm: "left".into(),
        position: [p.x, p.y, p.z],
        orientation: [q.w, q.i, q.j, q.k],
        ..Default::default()
    }
    .encode()
    .unwrap()
}

/// Delivers one state at tick `k`; the pose command it answers with and any plan status.
fn tick(
    h: &mut NodeHost<PoseGenerator>,
    k: i64,
    p: Vector3<f64>,
    q: &UnitQuaternion<f64>,
) -> (Option<cdsp::PoseCommand>, Option<cdsp::PlanStatus>) {
    let now = PERIOD_US * k;
    let out = h.deliver(now, "ENDPOINT_STATE", &state(now, p, q));
    let cmd =
        out.iter().find(|o| o.channel == "POSE_COMMAND").map(|o| cdsp::PoseCommand::decode(&o.data).unwrap());
    let st =
        out.iter().find(|o| o.channel == "PLAN_STATUS").map(|o| cdsp::PlanStatus::decode(&o.data).unwrap());
    (cmd, st)
}

fn pose_of(c: &cdsp::PoseCommand) -> (Vector3<f64>, UnitQuaternion<f64>) {
    let o = c.orientation;
    (
        Vector3::from(c.position),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(o[0], o[1], o[2], o[3])),
    )
}

#[test]
fn a_lagging_arm_gets_the_same_commands_and_a_push_restarts_the_reference() {
    let model = model();
    // The start of the fixture session's first trial (tests/fixtures/session/trials.json).
    let start_p = Vector3::new(0.6292492950293291, 0.6212368186372971, 0.21195080431951363);
    let start_q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        0.18594256363039716,
        -0.9810572881635933,
        0.027712152309704828,
        0.04673325353552477,
    ));

    // Arm A tracks every command exactly by the next state; arm B follows 5 states (50 ms)
    // behind, the emulator's servo lag.
    let (mut a, mut b) = (generator(&model), generator(&model));
    let (mut pa, mut qa) = (start_p, start_q);
    let mut lagged: VecDeque<(Vector3<f64>, UnitQuaternion<f64>)> = VecDeque::new();
    let (mut pb, mut qb) = (start_p, start_q);
    let mut largest_lag = 0.0f64;
    for k in 1..=300 {
        let (ca, _) = tick(&mut a, k, pa, &qa);
        let (cb, _) = tick(&mut b, k, pb, &qb);
        let (ca, cb) = (ca.expect("a command"), cb.expect("a command"));
        for i in 0..3 {
            assert!(
                (ca.position[i] - cb.position[i]).abs() < 1e-12,
                "tick {k}: {:?} vs {:?}",
                ca.position,
                cb.position
            );
        }
        for i in 0..4 {
            assert!((ca.orientation[i] - cb.orientation[i]).abs() < 1e-12, "tick {k}");
        }
        (pa, qa) = pose_of(&ca);
        lagged.push_back(pose_of(&cb));
        if lagged.len() > 5 {
            (pb, qb) = lagged.pop_front().unwrap();
        }
        largest_lag = largest_lag.max((pb - pa).norm());
    }
    assert!(largest_lag > 0.005, "the lag was too small to test anything: {largest_lag} m");

    // A push of 6 cm (more than `resync`): the next command starts from the pushed pose, within
    // the generator's largest step of it, and no longer from the reference.
    let cfg = GeneratorConfig::default();
    let pushed = pa + Vector3::new(0.0, 0.06, 0.0);
    let (c, _) = tick(&mut a, 301, pushed, &qa);
    let (cp, _) = pose_of(&c.unwrap());
    assert!((cp - pushed).norm() <= cfg.max_step.0 + 1e-12, "{} m from the pushed arm", (cp - pushed).norm());
    assert!((cp - pa).norm() > 0.03, "the command ignored the push");

    // Tracked from there, the plan converges.
    let mut p = cp;
    let mut q = qa;
    for k in 302..4000 {
        let (c, st) = tick(&mut a, k, p, &q);
        if let Some(st) = st {
            assert_eq!(st.state, cdsp::PlanStatus::CONVERGED, "{}", st.message);
            return;
        }
        (p, q) = pose_of(&c.expect("a command until the plan ends"));
    }
    panic!("no convergence in 40 s");
}
