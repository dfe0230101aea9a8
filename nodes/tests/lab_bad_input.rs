//! Bad input to the trainer and the generator: a clear status or error, and the node keeps
//! running (the driver's and the logger's are unit tests beside their code).

use lcmtypes::{cdsp, LcmMessage};
use nodes::lab::generator::{GeneratorConfig, PoseGenerator};
use nodes::lab::trainer::Trainer;
use nodes::runtime::NodeHost;

#[test]
fn trainer_refuses_too_few_demos_and_garbage() {
    let mut h = NodeHost::new(Trainer::new(None, Vec::new()), 1);
    assert!(h.deliver(0, "DEMONSTRATION", b"\x00\x01garbage").is_empty());
    let req = cdsp::TrainRequest { task: "pouring".into(), request_id: 4, ..Default::default() };
    let out = h.deliver(1, "TRAIN_REQUEST", &req.encode().unwrap());
    assert_eq!(cdsp::TrainStatus::decode(&out[0].data).unwrap().state, cdsp::TrainStatus::TRAINING);
    let out = h.advance_to(20_000);
    let st = out
        .iter()
        .find(|o| o.channel == "TRAIN_STATUS")
        .map(|o| cdsp::TrainStatus::decode(&o.data).unwrap())
        .unwrap();
    assert_eq!(st.state, cdsp::TrainStatus::FAILED);
    assert!(st.message.contains("pouring"), "{}", st.message);
    assert!(!out.iter().any(|o| o.channel == "POSE_MODEL"), "no model without demonstrations");
    assert_eq!(h.stats().errors, 1);
}

#[test]
fn generator_answers_plans_it_cannot_run_with_failed_status() {
    let mut h = NodeHost::new(PoseGenerator::new(GeneratorConfig::default()), 1);
    let mut req = cdsp::PlanRequest {
        plan_id: 9,
        task: "pouring".into(),
        arm: "left".into(),
        goal_orientation: [1.0, 0.0, 0.0, 0.0],
        ..Default::default()
    };
    let out = h.deliver(0, "PLAN_REQUEST", &req.encode().unwrap());
    let st = cdsp::PlanStatus::decode(&out[0].data).unwrap();
    assert_eq!((st.state, st.plan_id), (cdsp::PlanStatus::FAILED, 9));
    assert!(st.message.contains("no model for task"), "{}", st.message);
    req.arm = "right".into();
    let out = h.deliver(1, "PLAN_REQUEST", &req.encode().unwrap());
    assert!(cdsp::PlanStatus::decode(&out[0].data).unwrap().message.contains("arm"));
    // A forged model message: refused (hash / format checks), node alive.
    let fake = cdsp::PoseModel {
        task: "pouring".into(),
        model_json: "{\"format\":\"cdsp-pose\"}".into(),
        ..Default::default()
    };
    h.deliver(2, "POSE_MODEL", &fake.encode().unwrap());
    h.deliver(3, "ENDPOINT_STATE", b"short");
    assert_eq!(h.stats().errors, 4, "{:?}", h.last_error());
}
