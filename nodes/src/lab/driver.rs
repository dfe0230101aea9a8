//! The Baxter driver node: the emulated arm behind Baxter-like LCM messages.
//!
//! In: `JOINT_COMMAND` (Baxter's modes), `POSE_COMMAND` (followed by [`robot::Follower`]: one
//! bounded IK step per command from the previous one, never leaving the arm's IK branch; a target
//! out of reach on the branch sends the arm to the closest reachable pose on it, flagged in
//! `ENDPOINT_STATE.out_of_reach` and counted), `TEACH_GUIDE` (the gravity-compensated teaching
//! mode: a hand pulls the gripper), `PERTURB` (a push: joint displacements, for reactivity tests),
//! `E_STOP` and `SESSION_END`. Out, every `state_period_us` (100 Hz by default): `JOINT_STATE` and
//! `ENDPOINT_STATE` (gripper pose and twist in `base`).
//!
//! The driver runs no global IK: a joint-space move (a trial's start) is the sender's
//! `JOINT_COMMAND`, solved with the arm stopped. Whatever else moves the arm (a joint command,
//! teaching, a push, the hold after the command timeout) resets the follower, so the next pose
//! stream starts from the measured joints.
//!
//! Safety no command can override: the emulator's joint-position and speed limits, the 0.2 s
//! command timeout (then it holds) for joint and pose commands and for teaching alike, and a
//! workspace box: pose commands and teaching targets are clamped into it, a position command
//! whose gripper pose would leave it is refused, and a velocity motion that leaves it is stopped.
//! Teaching overrides commands; a command that arrives while teaching is refused with a reason,
//! never ignored silently. An engaging `E_STOP` brakes the arm to zero velocity at the measured
//! joints and holds it there, whatever else arrives (pose, joint and teaching commands are ignored
//! and counted), until an `E_STOP` with `engage = false` resets it; meanwhile `JOINT_STATE.mode`
//! is `E_STOP` and the heartbeat status starts with `E_STOP engaged`. `PERTURB` and `SESSION_END` are test channels (anyone on the group
//! can send them): a driver acts on them only with `test_channels` set, which the session spec
//! does for lockstep sessions and for sessions that push the arm; otherwise they are refused
//! and counted. In lockstep simulated time the driver is the master: its state timer is the
//! world clock.
//!
//! ```
//! use nodes::lab::driver::{BaxterDriver, DriverConfig};
//! use nodes::runtime::NodeHost;
//! let mut host = NodeHost::new(BaxterDriver::new(DriverConfig::default()).unwrap(), 1);
//! let out = host.advance_to(0);
//! assert!(out.iter().any(|o| o.channel == "JOINT_STATE"));
//! ```

use super::registry as reg;
use super::{quat, vec3};
use crate::runtime::{Context, Node, TimerId};
use crate::NodeError;
use lcmtypes::cdsp;
use nalgebra::Vector3;
use robot::emulator::ControlState;
use robot::{
    Arm, ArmModel, Baxter, Emulator, EmulatorConfig, FollowOptions, FollowOutcome, Follower, IkTarget,
    JointMode, JointVector, Pose, TeachTarget,
};

/// Baxter's neutral pose (s0, s1, e0, e1, w0, w1, w2).
pub const NEUTRAL: JointVector = [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0];

/// Driver settings (its table in the session spec, and what it publishes as its configuration).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriverConfig {
    /// Which arm this driver runs.
    pub arm: Arm,
    /// Initial joint angles.
    pub initial: JointVector,
    /// State publication period (µs); 10 ms = Baxter's 100 Hz.
    pub state_period_us: i64,
    /// Emulator settings (its seed makes measurement noise reproducible).
    #[serde(with = "EmulatorSettings")]
    pub emulator: EmulatorConfig,
    /// Pose commands are clamped into this box of `base` (m): min, max.
    pub workspace: ([f64; 3], [f64; 3]),
    /// Act on `PERTURB` and `SESSION_END` (lockstep and test sessions): see the module docs.
    pub test_channels: bool,
}

/// [`EmulatorConfig`] (of the `robot` crate, which has no serde) as the spec and the
/// configuration message spell it: every field, by its name.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(remote = "EmulatorConfig", deny_unknown_fields)]
struct EmulatorSettings {
    tick_hz: f64,
    speed_ratio: f64,
    settle_time_constant_s: f64,
    raw_time_constant_s: f64,
    accel_limit: JointVector,
    command_timeout_s: f64,
    position_noise_std: f64,
    velocity_noise_std: f64,
    seed: u64,
    teach_gain: f64,
    teach_damping: f64,
    teach_rate_hz: f64,
}

impl Default for DriverConfig {
    fn default() -> Self {
        Self {
            arm: Arm::Left,
            initial: NEUTRAL,
            state_period_us: 10_000,
            emulator: EmulatorConfig::default(),
            workspace: ([0.2, -0.2, -0.35], [1.1, 1.2, 0.7]),
            test_channels: false,
        }
    }
}

/// Counters of the driver's safety layer (published in its heartbeat status).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriverCounters {
    pub pose_commands: u64,
    pub joint_commands: u64,
    /// Pose commands the follower refused (bad input; the arm keeps its last command).
    pub ik_failures: u64,
    /// Pose commands not reached yet: the step bound held the arm back (a target moving faster
    /// than the arm may, a jump in the stream); the next command continues.
    pub ik_approaching: u64,
    /// Pose commands out of reach on the arm's IK branch, followed to the closest reachable pose.
    pub ik_clamped: u64,
    /// Pose commands that started from the measured joints (a new stream, or the arm was pushed).
    pub ik_reanchored: u64,
    pub clamped_commands: u64,
    pub workspace_clamps: u64,
    /// Emergency stops engaged, and reset.
    pub e_stops: u64,
    pub e_stop_resets: u64,
    /// Pose, joint and teaching commands ignored while the emergency stop was engaged.
    pub ignored_while_stopped: u64,
    /// Commands refused: outside the workspace, while teaching, or test channels off.
    pub refused: u64,
    /// Teaching sessions ended because no `TEACH_GUIDE` came within the command timeout.
    pub teach_timeouts: u64,
    /// Velocity motions stopped at the workspace box.
    pub workspace_stops: u64,
}

/// The driver node. See the module docs.
pub struct BaxterDriver {
    cfg: DriverConfig,
    model: ArmModel,
    emu: Emulator,
    last_step: Option<i64>,
    last_pose: Option<(i64, Pose)>,
    follower: Follower,
    clamped_since_state: bool,
    out_of_reach_since_state: bool,
    /// The engaged emergency stop's source and reason.
    e_stop: Option<(String, String)>,
    counters: DriverCounters,
    /// When the last active `TEACH_GUIDE` came (teaching times out like any command).
    last_teach: Option<i64>,
}

const STATE_TIMER: TimerId = 0;

crate::node_input! {
    /// What the driver receives.
    pub enum DriverInput {
        /// Joint-space commands.
        JointCommand(cdsp::JointCommand) = reg::JOINT_COMMAND,
        /// Pose set-points.
        PoseCommand(cdsp::PoseCommand) = reg::POSE_COMMAND,
        /// Teaching mode.
        TeachGuide(cdsp::TeachGuide) = reg::TEACH_GUIDE,
        /// A push (joint displacements).
        Perturb(cdsp::JointCommand) = reg::PERTURB,
        /// Emergency stop and its reset.
        EStop(cdsp::EStop) = reg::E_STOP,
        /// The end of a lockstep session.
        SessionEnd(cdsp::SimClock) = reg::SESSION_END,
    }
}

impl BaxterDriver {
    /// A driver with its arm at `cfg.initial`.
    pub fn new(cfg: DriverConfig) -> Result<Self, robot::RobotError> {
        let model = Baxter::new()?.arm(cfg.arm).clone();
        let emu = Emulator::new(model.clone(), &cfg.initial, cfg.emulator.clone())?;
        // The defaults: 0.02 rad inside the limits (following a trajectory never touches a hard
        // limit), tolerances far below a command's increment (a set-point creeping towards its
        // goal is still followed), the URDF speed limits as the step bound.
        let follower = Follower::new(model.clone(), FollowOptions::default())?;
        Ok(Self {
            cfg,
            model,
            emu,
            last_step: None,
            last_pose: None,
            follower,
            clamped_since_state: false,
            out_of_reach_since_state: false,
            e_stop: None,
            counters: DriverCounters::default(),
            last_teach: None,
        })
    }

    /// The emulated arm (for tests).
    pub fn emulator(&self) -> &Emulator {
        &self.emu
    }
    /// The pose-stream follower (its last command, its counters).
    pub fn follower(&self) -> &Follower {
        &self.follower
    }
    /// Safety counters.
    pub fn counters(&self) -> DriverCounters {
        self.counters
    }

    fn arm_name(&self) -> &'static str {
        self.cfg.arm.name()
    }

    fn check_arm(&self, arm: &str) -> Result<(), NodeError> {
        if arm == self.arm_name() {
            Ok(())
        } else {
            Err(NodeError::WrongArm {
                input: "command",
                got: arm.into(),
                node: "driver",
                ours: self.arm_name(),
            })
        }
    }

    /// Whether the emergency stop is engaged.
    pub fn e_stopped(&self) -> bool {
        self.e_stop.is_some()
    }

    fn on_e_stop(&mut self, m: cdsp::EStop) {
        if m.engage {
            if self.e_stop.is_none() {
                self.counters.e_stops += 1;
            }
            self.e_stop = Some((m.source, m.reason));
            self.emu.hold();
        } else if self.e_stop.take().is_some() {
            // The arm stays where the stop held it until a command comes.
            self.counters.e_stop_resets += 1;
        }
        self.follower.reset();
    }

    fn measured_q(&self) -> JointVector {
        self.emu.state().position
    }

    fn publish_state(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let s = self.emu.state();
        let now = ctx.now();
        let mode = match s.control {
            _ if self.e_stop.is_some() => cdsp::JointState::E_STOP,
            robot::emulator::ControlState::Holding => cdsp::JointState::HOLD,
            robot::emulator::ControlState::Teaching => cdsp::JointState::TEACH,
            robot::emulator::ControlState::Commanded(m) => m as i32,
        };
        let clamped = self.clamped_since_state || s.at_limit.iter().any(|&b| b);
        self.clamped_since_state = false;
        let js = cdsp::JointState {
            utime: now,
            arm: self.arm_name().into(),
            mode,
            clamped,
            num_joints: 7,
            name: s.names.to_vec(),
            position: s.position.to_vec(),
            velocity: s.velocity.to_vec(),
            effort: s.effort.to_vec(),
        };
        ctx.publish(&reg::JOINT_STATE, &js)?;
        let pose = self
            .model
            .fk(&s.position)
            .unwrap_or(Pose { position: Vector3::zeros(), orientation: Default::default() });
        // Twist from the Jacobian and the measured joint velocities (base frame).
        let jac = self.model.jacobian(&s.position).ok();
        let (lin, ang) = match jac {
            Some(j) => {
                let qd = nalgebra::SVector::<f64, 7>::from_column_slice(&s.velocity);
                let tw = j * qd;
                ([tw[0], tw[1], tw[2]], [tw[3], tw[4], tw[5]])
            }
            None => ([0.0; 3], [0.0; 3]),
        };
        let es = cdsp::EndpointState {
            utime: now,
            arm: self.arm_name().into(),
            position: pose.xyz(),
            orientation: pose.wxyz(),
            linear_velocity: lin,
            angular_velocity: ang,
            out_of_reach: self.out_of_reach_since_state,
        };
        self.out_of_reach_since_state = false;
        ctx.publish(&reg::ENDPOINT_STATE, &es)?;
        self.last_pose = Some((now, pose));
        Ok(())
    }

    /// Teaching ends when no `TEACH_GUIDE` came within the command timeout; a velocity motion
    /// that took the gripper out of the workspace box is stopped where it is.
    fn enforce_timeouts_and_box(&mut self, now: i64) -> Result<(), NodeError> {
        let timeout_us = (self.cfg.emulator.command_timeout_s * 1e6) as i64;
        if self.emu.teaching() && self.last_teach.is_none_or(|t| now - t > timeout_us) {
            self.counters.teach_timeouts += 1;
            self.last_teach = None;
            self.emu.set_teaching_target(None)?;
            self.emu.set_teaching(false);
            self.follower.reset();
        }
        if let robot::emulator::ControlState::Commanded(JointMode::Velocity) = self.emu.control() {
            let q = self.measured_q();
            if !self.in_workspace(&self.model.fk(&q)?.position) {
                self.counters.workspace_stops += 1;
                self.emu.command(&robot::JointCommand::raw_position_all(&q))?;
            }
        }
        Ok(())
    }

    fn on_pose_command(&mut self, m: cdsp::PoseCommand) -> Result<(), NodeError> {
        self.check_arm(&m.arm)?;
        self.counters.pose_commands += 1;
        let mut p = vec3("pose command position", &m.position)?;
        let q = quat("pose command orientation", &m.orientation)?;
        let (lo, hi) = self.cfg.workspace;
        let clamped = Vector3::new(p.x.clamp(lo[0], hi[0]), p.y.clamp(lo[1], hi[1]), p.z.clamp(lo[2], hi[2]));
        if clamped != p {
            self.counters.workspace_clamps += 1;
            p = clamped;
        }
        let target = Pose { position: p, orientation: q };
        let measured = self.measured_q();
        let dt = self.cfg.state_period_us as f64 * 1e-6;
        let reanchored = self.follower.counters().reanchored;
        let fresh = self.follower.last_command().is_none();
        let step = match self.follower.follow(&measured, &IkTarget::Pose(target), dt) {
            Ok(step) => step,
            Err(e) => {
                // Only bad input fails (checked above); the arm keeps its last command.
                self.counters.ik_failures += 1;
                self.follower.reset();
                return Err(e.into());
            }
        };
        if fresh || self.follower.counters().reanchored > reanchored {
            self.counters.ik_reanchored += 1;
        }
        match step.outcome {
            FollowOutcome::Reached => {}
            FollowOutcome::Approaching { .. } => self.counters.ik_approaching += 1,
            FollowOutcome::ClosestReachable { .. } => {
                self.counters.ik_clamped += 1;
                self.out_of_reach_since_state = true;
            }
        }
        let r = self.emu.command(&robot::JointCommand::raw_position_all(&step.q))?;
        if r.clamped {
            self.counters.clamped_commands += 1;
            self.clamped_since_state = true;
        }
        Ok(())
    }

    fn test_channel(&mut self, channel: &str) -> Result<(), NodeError> {
        if self.cfg.test_channels {
            return Ok(());
        }
        Err(self.refuse(
            channel,
            "a test channel: this driver acts on it only in lockstep or test sessions (test_channels)".into(),
        ))
    }

    fn in_workspace(&self, p: &Vector3<f64>) -> bool {
        let (lo, hi) = self.cfg.workspace;
        (0..3).all(|i| p[i] >= lo[i] && p[i] <= hi[i])
    }

    fn refuse(&mut self, input: &str, reason: String) -> NodeError {
        self.counters.refused += 1;
        NodeError::rejected(input, reason)
    }

    /// Teaching overrides commands: say so rather than ignore one.
    fn refuse_while_teaching(&mut self, input: &str) -> Result<(), NodeError> {
        if self.emu.teaching() {
            return Err(self.refuse(
                input,
                "not acted on while teaching (TEACH_GUIDE active = false ends it, or it times out)".into(),
            ));
        }
        Ok(())
    }

    fn on_joint_command(&mut self, m: cdsp::JointCommand) -> Result<(), NodeError> {
        self.check_arm(&m.arm)?;
        self.counters.joint_commands += 1;
        let mode = JointMode::from_code(m.mode)?;
        if !m.speed_ratio.is_finite() {
            return Err(self
                .refuse("joint command", format!("speed_ratio {} is not a number in 0..1", m.speed_ratio)));
        }
        self.refuse_while_teaching("joint command")?;
        if matches!(mode, JointMode::Position | JointMode::RawPosition) {
            // Where the gripper would end: the named joints at their (limit-clamped) targets,
            // the others where they are.
            let mut q = self.measured_q();
            let joints = self.model.joints();
            let idx: Vec<usize> = if m.names.is_empty() {
                (0..q.len()).collect()
            } else {
                m.names.iter().map(|n| self.model.joint_index(n)).collect::<Result<_, _>>()?
            };
            if idx.len() == m.command.len() && m.command.iter().all(|v| v.is_finite()) {
                for (k, &i) in idx.iter().enumerate() {
                    q[i] = m.command[k].clamp(joints[i].lower, joints[i].upper);
                }
                let p = self.model.fk(&q)?.position;
                if !self.in_workspace(&p) {
                    return Err(self.refuse(
                        "joint command",
                        format!(
                            "the gripper would be at {:.3?} m, outside the workspace box {:?}",
                            [p.x, p.y, p.z],
                            self.cfg.workspace
                        ),
                    ));
                }
            }
        }
        // Something other than the pose stream moves the arm: a later stream starts from it.
        self.follower.reset();
        if mode == JointMode::Position && m.speed_ratio > 0.0 {
            self.emu.set_speed_ratio(m.speed_ratio)?;
        }
        let cmd = robot::JointCommand { mode, names: m.names, values: m.command };
        let r = self.emu.command(&cmd)?;
        if r.clamped {
            self.counters.clamped_commands += 1;
            self.clamped_since_state = true;
        }
        Ok(())
    }

    fn on_teach_guide(&mut self, now: i64, m: cdsp::TeachGuide) -> Result<(), NodeError> {
        self.check_arm(&m.arm)?;
        self.follower.reset();
        if !m.active {
            self.last_teach = None;
            self.emu.set_teaching_target(None)?;
            self.emu.set_teaching(false);
            return Ok(());
        }
        let mut p = vec3("teach guide position", &m.position)?;
        let q = quat("teach guide orientation", &m.orientation)?;
        let (lo, hi) = self.cfg.workspace;
        let inside = Vector3::new(p.x.clamp(lo[0], hi[0]), p.y.clamp(lo[1], hi[1]), p.z.clamp(lo[2], hi[2]));
        if inside != p {
            self.counters.workspace_clamps += 1;
            p = inside;
        }
        self.last_teach = Some(now);
        self.emu.set_teaching(true);
        Ok(self.emu.set_teaching_target(Some(TeachTarget::pose(&Pose { position: p, orientation: q })))?)
    }
}

impl Node for BaxterDriver {
    type Input = DriverInput;
    fn name(&self) -> &str {
        reg::LabNode::BaxterDriver.name()
    }
    fn timers(&self) -> Vec<(TimerId, i64)> {
        vec![(STATE_TIMER, self.cfg.state_period_us)]
    }
    fn config(&self) -> Option<serde_json::Value> {
        serde_json::to_value(&self.cfg).ok()
    }
    fn status(&self) -> String {
        let c = self.counters;
        let stop = match &self.e_stop {
            Some((source, reason)) => format!("E_STOP engaged by {source:?}: {reason:?}; "),
            None => String::new(),
        };
        format!(
            "{stop}{:?}; pose cmds {} joint cmds {} ik failures {} approaching {} out of reach {} reanchored {} clamped {} workspace clamps {} limit hits {} e-stops {} resets {} ignored while stopped {} refused {} teach timeouts {} workspace stops {}",
            self.emu.control(),
            c.pose_commands,
            c.joint_commands,
            c.ik_failures,
            c.ik_approaching,
            c.ik_clamped,
            c.ik_reanchored,
            c.clamped_commands,
            c.workspace_clamps,
            self.emu.state().limit_hits,
            c.e_stops,
            c.e_stop_resets,
            c.ignored_while_stopped,
            c.refused,
            c.teach_timeouts,
            c.workspace_stops
        )
    }
    fn on_message(&mut self, ctx: &mut Context<'_>, input: DriverInput) -> Result<(), NodeError> {
        if self.e_stop.is_some()
            && matches!(
                input,
                DriverInput::PoseCommand(_) | DriverInput::JointCommand(_) | DriverInput::TeachGuide(_)
            )
        {
            self.counters.ignored_while_stopped += 1;
            return Ok(());
        }
        match input {
            DriverInput::PoseCommand(m) => {
                self.refuse_while_teaching("pose command")?;
                self.on_pose_command(m)
            }
            DriverInput::JointCommand(m) => self.on_joint_command(m),
            DriverInput::TeachGuide(m) => self.on_teach_guide(ctx.now(), m),
            DriverInput::Perturb(m) => {
                self.test_channel("PERTURB")?;
                self.check_arm(&m.arm)?;
                self.emu.displace(&m.command)?;
                self.follower.reset();
                Ok(())
            }
            DriverInput::EStop(m) => {
                self.on_e_stop(m);
                Ok(())
            }
            DriverInput::SessionEnd(_) => {
                self.test_channel("SESSION_END")?;
                ctx.request_stop();
                Ok(())
            }
        }
    }
    fn on_timer(&mut self, ctx: &mut Context<'_>, _id: TimerId) -> Result<(), NodeError> {
        let now = ctx.now();
        let mut stepped = Ok(());
        if let Some(prev) = self.last_step {
            let dt = (now - prev) as f64 * 1e-6;
            if dt > 0.0 {
                stepped = self.emu.step(dt);
            }
        }
        self.last_step = Some(now);
        self.enforce_timeouts_and_box(now)?;
        // After the command timeout the arm holds where it is: a later stream starts from there.
        if self.emu.control() == ControlState::Holding {
            self.follower.reset();
        }
        // The state goes out even when the step failed (it says where the arm is); the failure is
        // the timer's error.
        self.publish_state(ctx)?;
        Ok(stepped?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::NodeHost;
    use lcmtypes::LcmMessage;

    fn pose_cmd(p: &Pose) -> Vec<u8> {
        cdsp::PoseCommand {
            utime: 0,
            source_utime: 0,
            arm: "left".into(),
            plan_id: 1,
            position: p.xyz(),
            orientation: p.wxyz(),
            linear_velocity: [0.0; 3],
            angular_velocity: [0.0; 3],
        }
        .encode()
        .unwrap()
    }

    fn last_endpoint(out: &[crate::runtime::Outgoing]) -> cdsp::EndpointState {
        cdsp::EndpointState::decode(
            &out.iter().rev().find(|o| o.channel == reg::ENDPOINT_STATE.name()).unwrap().data,
        )
        .unwrap()
    }

    #[test]
    fn follows_a_held_pose_command_to_within_a_millimetre() {
        let d = BaxterDriver::new(DriverConfig::default()).unwrap();
        let start = d.model.fk(&NEUTRAL).unwrap();
        let target = Pose {
            position: start.position + Vector3::new(0.03, -0.04, -0.05),
            orientation: start.orientation,
        };
        let mut h = NodeHost::new(d, 1);
        let mut out = Vec::new();
        for k in 0..300 {
            let t = k * 10_000;
            out = h.deliver(t, reg::POSE_COMMAND.name(), &pose_cmd(&target));
            out.extend(h.advance_to(t));
        }
        let es = last_endpoint(&out);
        let err = (Vector3::from(es.position) - target.position).norm();
        assert!(err < 1e-3, "position error {err} m");
        assert_eq!(h.stats().errors, 0);
    }

    #[test]
    fn the_published_configuration_rebuilds_the_driver() {
        let cfg = DriverConfig { state_period_us: 20_000, ..DriverConfig::default() };
        let d = BaxterDriver::new(cfg.clone()).unwrap();
        let back: DriverConfig = serde_json::from_value(d.config().unwrap()).unwrap();
        assert_eq!(back, cfg);
    }

    #[test]
    fn bad_commands_are_rejected_and_the_driver_keeps_running() {
        let mut h = NodeHost::new(BaxterDriver::new(DriverConfig::default()).unwrap(), 1);
        h.advance_to(0);
        let mut bad =
            cdsp::PoseCommand { arm: "left".into(), orientation: [1.0, 0.0, 0.0, 0.0], ..Default::default() };
        bad.position = [f64::NAN, 0.0, 0.0];
        h.deliver(1, reg::POSE_COMMAND.name(), &bad.encode().unwrap());
        bad.position = [0.7, 0.5, 0.0];
        bad.orientation = [2.0, 0.0, 0.0, 0.0];
        h.deliver(2, reg::POSE_COMMAND.name(), &bad.encode().unwrap());
        bad.orientation = [1.0, 0.0, 0.0, 0.0];
        bad.arm = "right".into();
        h.deliver(3, reg::POSE_COMMAND.name(), &bad.encode().unwrap());
        h.deliver(4, reg::JOINT_COMMAND.name(), b"garbage");
        let jc = cdsp::JointCommand {
            arm: "left".into(),
            mode: 1,
            num_joints: 1,
            names: vec!["left_nope".into()],
            command: vec![0.0],
            ..Default::default()
        };
        h.deliver(5, reg::JOINT_COMMAND.name(), &jc.encode().unwrap());
        // Far out of reach (clamped into the workspace box, still out of reach): not an error,
        // the arm heads for it in bounded steps.
        bad.arm = "left".into();
        bad.position = [5.0, 5.0, 5.0];
        h.deliver(6, reg::POSE_COMMAND.name(), &bad.encode().unwrap());
        assert_eq!((h.stats().errors, h.stats().undecodable), (4, 1), "{:?}", h.last_error());
        let c = h.node().counters();
        assert!(c.workspace_clamps >= 1);
        assert_eq!((c.ik_failures, c.ik_approaching, c.pose_commands), (0, 1, 3), "{c:?}");
        let out = h.advance_to(20_000);
        assert!(out.iter().any(|o| o.channel == reg::JOINT_STATE.name()), "still publishing");
    }

    #[test]
    fn teaching_mode_lets_a_hand_pull_the_arm() {
        let d = BaxterDriver::new(DriverConfig::default()).unwrap();
        let start = d.model.fk(&NEUTRAL).unwrap();
        let goal = Pose {
            position: start.position + Vector3::new(0.0, -0.08, -0.04),
            orientation: start.orientation,
        };
        let mut h = NodeHost::new(d, 1);
        let guide = cdsp::TeachGuide {
            utime: 0,
            arm: "left".into(),
            active: true,
            position: goal.xyz(),
            orientation: goal.wxyz(),
            stiffness: 6.0,
        };
        let mut out = Vec::new();
        for k in 0..300 {
            out = h.deliver(k * 10_000, reg::TEACH_GUIDE.name(), &guide.encode().unwrap());
            out.extend(h.advance_to(k * 10_000));
        }
        let js = cdsp::JointState::decode(
            &out.iter().find(|o| o.channel == reg::JOINT_STATE.name()).unwrap().data,
        )
        .unwrap();
        assert_eq!(js.mode, cdsp::JointState::TEACH);
        let err = (Vector3::from(last_endpoint(&out).position) - goal.position).norm();
        assert!(err < 0.005, "teaching error {err}");
    }

    #[test]
    fn test_channels_teach_timeout_and_the_box_hold_on_a_live_driver() {
        let d = BaxterDriver::new(DriverConfig::default()).unwrap();
        let start = d.model.fk(&NEUTRAL).unwrap();
        let mut h = NodeHost::new(d, 1);
        h.advance_to(0);
        let push = cdsp::JointCommand {
            arm: "left".into(),
            num_joints: 7,
            names: Arm::Left.joint_names().to_vec(),
            command: vec![3.0; 7],
            ..Default::default()
        };
        h.deliver(1, reg::PERTURB.name(), &push.encode().unwrap());
        assert_eq!(h.node().emulator().state().position, NEUTRAL, "PERTURB refused");
        h.deliver(2, reg::SESSION_END.name(), &cdsp::SimClock::new(0, 0).encode().unwrap());
        h.deliver(3, reg::SESSION_END.name(), b"\x01");
        assert!(!h.stop_requested(), "SESSION_END refused, garbage undecodable");
        assert!(h.last_error().unwrap().contains("test channel") || h.stats().undecodable == 1);
        // NaN speed ratio: refused with a reason.
        let mut jc = cdsp::JointCommand {
            arm: "left".into(),
            mode: cdsp::JointCommand::POSITION,
            num_joints: 7,
            names: Arm::Left.joint_names().to_vec(),
            command: NEUTRAL.to_vec(),
            speed_ratio: f64::NAN,
            utime: 0,
        };
        h.deliver(4, reg::JOINT_COMMAND.name(), &jc.encode().unwrap());
        assert!(h.last_error().unwrap().contains("speed_ratio NaN"), "{:?}", h.last_error());
        // A joint command whose gripper pose leaves the box (s1 far down) is refused.
        jc.speed_ratio = 0.5;
        jc.command[1] = 1.0;
        jc.command[3] = 0.0;
        h.deliver(5, reg::JOINT_COMMAND.name(), &jc.encode().unwrap());
        assert!(h.last_error().unwrap().contains("outside the workspace box"), "{:?}", h.last_error());
        // Teaching towards a target far outside the box: pulled only to the box; it times out
        // 0.2 s after the last guide, and commands while teaching are refused, not ignored.
        let guide = cdsp::TeachGuide {
            arm: "left".into(),
            active: true,
            position: [start.position.x, start.position.y, 3.0],
            orientation: start.wxyz(),
            ..Default::default()
        };
        let mut t = 10_000;
        for _ in 0..300 {
            h.deliver(t, reg::TEACH_GUIDE.name(), &guide.encode().unwrap());
            h.advance_to(t);
            t += 10_000;
        }
        let z = h.node().model.fk(&h.node().emulator().state().position).unwrap().position.z;
        assert!(z <= DriverConfig::default().workspace.1[2] + 0.005, "pulled to z = {z}");
        h.deliver(t, reg::POSE_COMMAND.name(), &pose_cmd(&start));
        assert!(h.last_error().unwrap().contains("while teaching"), "{:?}", h.last_error());
        h.advance_to(t + 300_000);
        assert_eq!(h.node().counters().teach_timeouts, 1);
        assert_ne!(h.node().emulator().control(), robot::emulator::ControlState::Teaching);
        let errors = h.stats().errors;
        h.deliver(t + 310_000, reg::POSE_COMMAND.name(), &pose_cmd(&start));
        assert_eq!(h.stats().errors, errors, "commands obeyed again: {:?}", h.last_error());
        // With test channels on (lockstep, tests) PERTURB and SESSION_END work.
        let cfg = DriverConfig { test_channels: true, ..DriverConfig::default() };
        let mut h = NodeHost::new(BaxterDriver::new(cfg).unwrap(), 1);
        h.deliver(0, reg::SESSION_END.name(), &cdsp::SimClock::new(0, 0).encode().unwrap());
        assert!(h.stop_requested());
    }
}
