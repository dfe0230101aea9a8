//! Bad input to the trainer and the generator: a clear status or error, and the node keeps
//! running (the driver's and the logger's are unit tests beside their code).

use lcmtypes::{cdsp, LcmMessage};
use nodes::lab::generator::{GeneratorConfig, PoseGenerator};
use nodes::lab::trainer::Trainer;
use nodes::runtime::{NodeHost, Outgoing};

/// The payloads published on `channel`.
fn on(out: &[Outgoing], channel: &str) -> Vec<Vec<u8>> {
    out.iter().filter(|o| o.channel == channel).map(|o| o.data.clone()).collect()
}

#[test]
fn trainer_refuses_too_few_demos_and_garbage() {
    let mut h = NodeHost::new(Trainer::new(None, Vec::new()), 1);
    let out = h.deliver(0, "DEMONSTRATION", b"\x00\x01garbage");
    assert_eq!(
        out.iter().map(|o| o.channel.as_str()).collect::<Vec<_>>(),
        ["CONFIG_TRAINER"],
        "only the start"
    );
    let req = cdsp::TrainRequest { task: "pouring".into(), request_id: 4, ..Default::default() };
    // A request that can never train is answered FAILED at once, never queued.
    let out = h.deliver(1, "TRAIN_REQUEST", &req.encode().unwrap());
    let st = cdsp::TrainStatus::decode(&on(&out, "TRAIN_STATUS")[0]).unwrap();
    assert!(h.advance_to(20_000).iter().all(|o| o.channel != "TRAIN_STATUS"), "nothing was queued");
    assert_eq!(st.state, cdsp::TrainStatus::FAILED);
    assert!(st.message.contains("pouring"), "{}", st.message);
    assert!(!out.iter().any(|o| o.channel == "POSE_MODEL"), "no model without demonstrations");
    assert_eq!(
        (h.stats().errors, h.stats().undecodable),
        (0, 1),
        "the garbage is undecodable; FAILED is an answer"
    );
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
    assert_eq!(on(&out, "CONFIG_POSE_GENERATOR").len(), 1, "the configuration goes out at start");
    let st = cdsp::PlanStatus::decode(&on(&out, "PLAN_STATUS")[0]).unwrap();
    assert_eq!((st.state, st.plan_id), (cdsp::PlanStatus::FAILED, 9));
    assert!(st.message.contains("no model for task"), "{}", st.message);
    req.arm = "right".into();
    let out = h.deliver(1, "PLAN_REQUEST", &req.encode().unwrap());
    assert!(cdsp::PlanStatus::decode(&on(&out, "PLAN_STATUS")[0]).unwrap().message.contains("arm"));
    // A forged model message: refused (hash / format checks), node alive.
    let fake = cdsp::PoseModel {
        task: "pouring".into(),
        model_json: "{\"format\":\"cdsp-pose\"}".into(),
        ..Default::default()
    };
    h.deliver(2, "POSE_MODEL", &fake.encode().unwrap());
    h.deliver(3, "ENDPOINT_STATE", b"short");
    assert_eq!((h.stats().errors, h.stats().undecodable), (3, 1), "{:?}", h.last_error());
}
