//! The lab's nodes: the Baxter driver, the demo logger, the trainer, the pose-dynamics generator
//! and the simulated demonstrator that stands in for the person (and runs the trials).
//!
//! Each node is a plain [`crate::runtime::Node`]: pure logic, unit-tested without LCM; the
//! binaries in `src/bin/` only wire them to an executor ([`crate::shell`]).
//!
//! Channels (one publisher each):
//!
//! | channel | type | from → to |
//! |---|---|---|
//! | `JOINT_STATE` | joint_state_t | driver → logger, demonstrator |
//! | `ENDPOINT_STATE` | endpoint_state_t | driver → generator, demonstrator |
//! | `JOINT_COMMAND` | joint_command_t | demonstrator → driver |
//! | `POSE_COMMAND` | pose_command_t | generator → driver |
//! | `TEACH_GUIDE` | teach_guide_t | demonstrator → driver |
//! | `PERTURB` | joint_command_t (joint displacement) | demonstrator/tests → driver |
//! | `DEMO_CONTROL` | demo_control_t | demonstrator → logger |
//! | `DEMONSTRATION` | demonstration_t | logger → trainer |
//! | `TRAIN_REQUEST` / `TRAIN_STATUS` | train_request_t / train_status_t | demonstrator ↔ trainer |
//! | `POSE_MODEL` | pose_model_t | trainer → generator |
//! | `PLAN_REQUEST` / `PLAN_STATUS` | plan_request_t / plan_status_t | demonstrator ↔ generator |
//! | `SESSION_END` | sim_clock_t | demonstrator → driver (ends a lockstep session) |
//! | `HEARTBEAT_<NODE>` | heartbeat_t | every node |

pub mod demo_logger;
pub mod demonstrator;
pub mod driver;
pub mod generator;
pub mod inproc;
pub mod recorder;
pub mod tasks;
pub mod trainer;

/// Channel names of the lab.
pub mod channels {
    pub const JOINT_STATE: &str = "JOINT_STATE";
    pub const ENDPOINT_STATE: &str = "ENDPOINT_STATE";
    pub const JOINT_COMMAND: &str = "JOINT_COMMAND";
    pub const POSE_COMMAND: &str = "POSE_COMMAND";
    pub const TEACH_GUIDE: &str = "TEACH_GUIDE";
    pub const PERTURB: &str = "PERTURB";
    pub const DEMO_CONTROL: &str = "DEMO_CONTROL";
    pub const DEMONSTRATION: &str = "DEMONSTRATION";
    pub const TRAIN_REQUEST: &str = "TRAIN_REQUEST";
    pub const TRAIN_STATUS: &str = "TRAIN_STATUS";
    pub const POSE_MODEL: &str = "POSE_MODEL";
    pub const PLAN_REQUEST: &str = "PLAN_REQUEST";
    pub const PLAN_STATUS: &str = "PLAN_STATUS";
    pub const SESSION_END: &str = "SESSION_END";
}

use nalgebra::{UnitQuaternion, Vector3};

/// A finite 3-vector from a message field, or an error naming it.
pub fn vec3(what: &str, v: &[f64; 3]) -> Result<Vector3<f64>, String> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(Vector3::new(v[0], v[1], v[2]))
    } else {
        Err(format!("{what} is not finite: {v:?}"))
    }
}

/// A unit quaternion from a message's w,x,y,z: renormalised if within 1e-2 of unit norm,
/// refused otherwise (a far-from-unit quaternion is a sender bug, not a rotation).
pub fn quat(what: &str, q: &[f64; 4]) -> Result<UnitQuaternion<f64>, String> {
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    if !n.is_finite() || (n - 1.0).abs() > 1e-2 {
        return Err(format!("{what} is not a unit quaternion (norm {n}): {q:?}"));
    }
    Ok(UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3])))
}

/// w,x,y,z of a unit quaternion.
pub fn wxyz(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}
