//! `cdsp lcm channels` prints the channel registry, as a table and as JSON.

use std::process::Command;

#[test]
fn lcm_channels_prints_the_registry_as_json_and_as_a_table() {
    let out = Command::new(env!("CARGO_BIN_EXE_cdsp")).args(["lcm", "channels", "--json"]).output().unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = v.as_array().unwrap();
    assert_eq!(rows.len(), nodes::lab::registry::CHANNELS.len());
    let model = rows.iter().find(|r| r["name"] == "POSE_MODEL").unwrap();
    assert_eq!(model["type"], "cdsp.pose_model_t");
    assert_eq!(model["publishers"], serde_json::json!(["trainer"]));
    assert_eq!(model["subscribers"], serde_json::json!(["pose_generator"]));
    assert_eq!(model["delivery"], "reliable");
    let state = rows.iter().find(|r| r["name"] == "JOINT_STATE").unwrap();
    assert_eq!(state["delivery"], "stream");
    assert_eq!(state["rate"]["periodic"]["period_us"], 10_000);

    let out = Command::new(env!("CARGO_BIN_EXE_cdsp")).args(["lcm", "channels"]).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.lines().next().unwrap().starts_with("CHANNEL"));
    assert!(text.lines().any(|l| l.starts_with("DEMONSTRATION ") && l.contains("demo_logger")));
}
