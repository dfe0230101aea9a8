//! The Baxter driver node: the emulated arm behind Baxter-like LCM messages.
//!
//! In: `JOINT_COMMAND` (Baxter's modes), `POSE_COMMAND` (solved by IK: tracking mode seeded from
//! the previous solution while following, global mode when the pose jumps), `TEACH_GUIDE` (the
//! gravity-compensated teaching mode: a hand pulls the gripper), `PERTURB` (a push: joint
//! displacements, for reactivity tests) and `SESSION_END`. Out, every `state_period_us`
//! (100 Hz by default): `JOINT_STATE` and `ENDPOINT_STATE` (gripper pose and twist in `base`).
//!
//! Safety no command can override: the emulator's joint-position and speed limits, the 0.2 s
//! command timeout (then it holds), and a workspace box that pose commands are clamped into.
//! In lockstep simulated time the driver is the master: its state timer is the world clock.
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
use robot::{
    Arm, ArmModel, AttemptBudget, Baxter, Emulator, EmulatorConfig, IkOptions, IkTarget, JointMode,
    JointVector, Pose, TeachTarget,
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
    /// A pose command farther than this from the current pose (m, rad) uses global IK.
    pub jump: (f64, f64),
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
            jump: (0.05, 0.5),
        }
    }
}

/// Counters of the driver's safety layer (published in its heartbeat status).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriverCounters {
    pub pose_commands: u64,
    pub joint_commands: u64,
    pub ik_failures: u64,
    /// Pose commands just out of reach, followed to the closest reachable pose.
    pub ik_approximate: u64,
    pub clamped_commands: u64,
    pub workspace_clamps: u64,
}

/// The driver node. See the module docs.
pub struct BaxterDriver {
    cfg: DriverConfig,
    model: ArmModel,
    emu: Emulator,
    last_step: Option<i64>,
    last_pose: Option<(i64, Pose)>,
    ik_seed: Option<JointVector>,
    clamped_since_state: bool,
    counters: DriverCounters,
    ik_opts: IkOptions,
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
        /// The end of a lockstep session.
        SessionEnd(cdsp::SimClock) = reg::SESSION_END,
    }
}

impl BaxterDriver {
    /// A driver with its arm at `cfg.initial`.
    pub fn new(cfg: DriverConfig) -> Result<Self, robot::RobotError> {
        let model = Baxter::new()?.arm(cfg.arm).clone();
        let emu = Emulator::new(model.clone(), &cfg.initial, cfg.emulator.clone())?;
        Ok(Self {
            cfg,
            model,
            emu,
            last_step: None,
            last_pose: None,
            ik_seed: None,
            clamped_since_state: false,
            counters: DriverCounters::default(),
            // 0.02 rad inside the limits: following a trajectory must never touch a hard limit.
            // Tolerances far below the command increments: with 1e-5 a set-point that moves less
            // than that per command would return the previous solution and stall near the goal.
            ik_opts: IkOptions {
                limit_margin: 0.02,
                tol_position: 1e-8,
                tol_rotation: 1e-8,
                ..IkOptions::default()
            },
        })
    }

    /// The emulated arm (for tests).
    pub fn emulator(&self) -> &Emulator {
        &self.emu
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

    fn measured_q(&self) -> JointVector {
        self.emu.state().position
    }

    fn publish_state(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let s = self.emu.state();
        let now = ctx.now();
        let mode = match s.control {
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
        };
        ctx.publish(&reg::ENDPOINT_STATE, &es)?;
        self.last_pose = Some((now, pose));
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
        let current_q = self.measured_q();
        let current = self.model.fk(&current_q)?;
        let (dp, da) = current.distance(&target);
        // Global IK (restarts, keeping the solution closest to the current angles) only when the
        // set-point jumps; otherwise tracking from the previous solution, and global only if
        // tracking fails. A random restart landing on another IK branch would swing the arm
        // through a large joint motion, so it is the last resort, never the default.
        let global = |seed: &JointVector| {
            let opts = IkOptions { extra_attempts: 8, ..self.ik_opts.clone() };
            self.model.ik_global(&IkTarget::Pose(target), Some(seed), &mut AttemptBudget::new(40), &opts)
        };
        let ik = if dp > self.cfg.jump.0 || da > self.cfg.jump.1 {
            global(&current_q)
        } else {
            let seed = self.ik_seed.unwrap_or(current_q);
            self.model
                .ik_tracking(&IkTarget::Pose(target), &seed, &self.ik_opts)
                .or_else(|_| global(&current_q))
        };
        match ik {
            Ok(sol) => {
                self.ik_seed = Some(sol.q);
                let r = self.emu.command(&robot::JointCommand::raw_position_all(&sol.q))?;
                if r.clamped {
                    self.counters.clamped_commands += 1;
                    self.clamped_since_state = true;
                }
                Ok(())
            }
            // Just outside the reachable set (e.g. a limit margin): go to the closest reachable
            // pose, so the closed-loop dynamics slide along the boundary instead of stalling.
            Err(robot::RobotError::Unreachable { best_pos_err_mm, best_rot_err_deg, best_q, .. })
                if best_pos_err_mm < 20.0 && best_rot_err_deg < 5.0 =>
            {
                self.counters.ik_approximate += 1;
                self.ik_seed = Some(best_q);
                self.emu.command(&robot::JointCommand::raw_position_all(&best_q))?;
                Ok(())
            }
            Err(e) => {
                self.counters.ik_failures += 1;
                self.ik_seed = None;
                Err(NodeError::Unreachable(Box::new(e)))
            }
        }
    }

    fn on_joint_command(&mut self, m: cdsp::JointCommand) -> Result<(), NodeError> {
        self.check_arm(&m.arm)?;
        self.counters.joint_commands += 1;
        self.ik_seed = None;
        let mode = JointMode::from_code(m.mode)?;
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

    fn on_teach_guide(&mut self, m: cdsp::TeachGuide) -> Result<(), NodeError> {
        self.check_arm(&m.arm)?;
        if !m.active {
            self.emu.set_teaching_target(None)?;
            self.emu.set_teaching(false);
            return Ok(());
        }
        let p = vec3("teach guide position", &m.position)?;
        let q = quat("teach guide orientation", &m.orientation)?;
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
        format!(
            "{:?}; pose cmds {} joint cmds {} ik failures {} approximate {} clamped {} workspace clamps {} limit hits {}",
            self.emu.control(),
            c.pose_commands,
            c.joint_commands,
            c.ik_failures,
            c.ik_approximate,
            c.clamped_commands,
            c.workspace_clamps,
            self.emu.state().limit_hits
        )
    }
    fn on_message(&mut self, ctx: &mut Context<'_>, input: DriverInput) -> Result<(), NodeError> {
        match input {
            DriverInput::PoseCommand(m) => self.on_pose_command(m),
            DriverInput::JointCommand(m) => self.on_joint_command(m),
            DriverInput::TeachGuide(m) => self.on_teach_guide(m),
            DriverInput::Perturb(m) => {
                self.check_arm(&m.arm)?;
                Ok(self.emu.displace(&m.command)?)
            }
            DriverInput::SessionEnd(_) => {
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
        // Unreachable: 3 m away (clamped into the workspace box, still out of reach).
        bad.arm = "left".into();
        bad.position = [5.0, 5.0, 5.0];
        h.deliver(6, reg::POSE_COMMAND.name(), &bad.encode().unwrap());
        assert_eq!((h.stats().errors, h.stats().undecodable), (5, 1), "{:?}", h.last_error());
        assert!(h.node().counters().workspace_clamps >= 1);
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
}
