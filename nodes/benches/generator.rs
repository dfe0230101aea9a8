//! Per-command compute time of the pose-dynamics generator: one `ENDPOINT_STATE` in, one
//! `POSE_COMMAND` out (decode, integrate the learned position and orientation dynamics over the
//! look-ahead, encode). The model comes from a short in-process lab session (3 demos of wire
//! insertion). Run: `cargo bench -p nodes --bench generator`.

use criterion::{criterion_group, criterion_main, Criterion};
use lcmtypes::{cdsp, LcmMessage};
use nodes::lab::demonstrator::SessionConfig;
use nodes::lab::generator::{GeneratorConfig, PoseGenerator};
use nodes::lab::registry::{ENDPOINT_STATE, PLAN_REQUEST, POSE_COMMAND};
use nodes::runtime::NodeHost;

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = SessionConfig {
        tasks: vec!["wire-insertion".into()],
        demos_per_task: 3,
        trials: 1,
        ..SessionConfig::default()
    };
    nodes::lab::inproc::run(cfg, 1, 200_000, Some(dir.path().into())).unwrap();
    let model =
        learner::pose::PoseModel::load(&dir.path().join("models/wire-insertion.json"), "wire-insertion")
            .unwrap();
    let goal = model.goal();
    let mut g = PoseGenerator::new(GeneratorConfig { timeout_s: 1e9, ..GeneratorConfig::default() });
    g.insert_model("wire-insertion", model);
    let mut h = NodeHost::new(g, 1);
    let req = cdsp::PlanRequest {
        plan_id: 1,
        task: "wire-insertion".into(),
        arm: "left".into(),
        goal_position: goal.position,
        goal_orientation: goal.orientation.to_array(),
        ..Default::default()
    };
    h.deliver(0, PLAN_REQUEST.name(), &req.encode().unwrap());
    // A pose 10 cm and ~30° from the goal: the dynamics are busy, the plan never converges.
    let q = learner::quat::step(&goal.orientation, &nalgebra::Vector3::new(0.3, -0.2, 0.4), 1.0);
    let es = cdsp::EndpointState {
        utime: 0,
        arm: "left".into(),
        position: [goal.position[0] + 0.06, goal.position[1] - 0.05, goal.position[2] + 0.06],
        orientation: q.normalized().unwrap().to_array(),
        ..Default::default()
    };
    let bytes = es.encode().unwrap();
    let mut t = 10_000;
    c.bench_function("generator: endpoint state -> pose command", |b| {
        b.iter(|| {
            t += 10_000;
            let out = h.deliver(t, ENDPOINT_STATE.name(), &bytes);
            assert!(out.iter().any(|o| o.channel == POSE_COMMAND.name()));
            out
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
