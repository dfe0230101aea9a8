//! Block assembly with its earlier goal turn (yaw +π/2, which puts the wrist roll on its limit on
//! the branch the demonstrations follow, and used to make every trial swing through the
//! workspace): a reduced multi-process session where every trial succeeds, none detours by more
//! than 50 mm and no joint hits its limit (issue 17; docs/lab.md, "IK branch switches"). Port
//! 7871 (and its ack port 7872).

mod common;

use std::f64::consts::FRAC_PI_2;

#[test]
fn block_assembly_at_the_earlier_goal_turn_succeeds_without_a_swing() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("spec.toml");
    std::fs::write(
        &spec,
        format!(
            "seed = 3\ntasks = [\"block-assembly\"]\ndemos = 6\ntrials = 10\n\n\
             [nodes.demonstrator.settings]\nblock_goal_yaw = {FRAC_PI_2:?}\n"
        ),
    )
    .unwrap();
    let out = dir.path().join("run");
    let st = common::cdsp()
        .args(["lab", "--spec"])
        .arg(&spec)
        .args(["--port", "7871", "--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success(), "cdsp lab failed; logs in {}", out.join("logs").display());
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let t = &r["tasks"][0];
    assert_eq!(t["name"], "block-assembly");
    let training = t["training"].as_str().unwrap();
    assert!(training.starts_with("certified"), "{training}");
    let trials: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("trials.json")).unwrap()).unwrap();
    let results = trials["tasks"][0]["results"].as_array().unwrap();
    assert_eq!(results.len(), 10);
    for x in results {
        assert!(x["success"].as_bool().unwrap(), "trial {}: {}", x["trial"], x["reason"]);
        let detour = x["max_detour_mm"].as_f64().unwrap();
        assert!(detour <= 50.0, "trial {} detoured by {detour:.0} mm", x["trial"]);
        assert!(!x["joint_limit_hit"].as_bool().unwrap(), "trial {} hit a joint limit", x["trial"]);
    }
    assert_eq!((t["successes"].as_u64(), t["trials_with_detour_over_50mm"].as_u64()), (Some(10), Some(0)));
}
