//! The joint-tracking emulator: stands in for one Baxter arm's joint controllers.
//!
//! It integrates the arm at an internal 1 kHz tick (configurable) whatever `step(dt)` the caller
//! uses, so results depend only on the command sequence, the step sizes and the seed:
//! - **POSITION** (mode 1): each joint settles first-order towards its target (time constant
//!   `settle_time_constant_s`), its speed capped at speed ratio × the joint's maximum speed
//!   (ratio default 0.3, clipped to [0, 1]) and its acceleration at `accel_limit`, braking early
//!   enough never to overshoot;
//! - **RAW_POSITION** (mode 4): the target passes through unfiltered by the speed ratio; only the
//!   hardware speed and acceleration limits and a short servo lag apply;
//! - **VELOCITY** (mode 2): joint velocities, clipped to the maximum speeds;
//! - TORQUE (mode 3) is refused: there is no dynamic model here.
//!
//! In every mode: position targets beyond the limits are clamped and flagged; joints brake
//! before their limits and are clamped there (counted as limit hits); with no command for
//! `command_timeout_s` (0.2 s) the arm falls back to holding: it brakes to a stop at the
//! acceleration limit and holds the angles where it stopped.
//! Optional measurement noise comes from a seeded ChaCha8 generator. In the gravity-compensated
//! **teaching mode** the joint commands are overridden: an external "hand" target pulls the
//! gripper through a Cartesian spring mapped by damped least squares into joint speeds (within
//! the speed and acceleration limits); releasing the hand leaves the arm where it is.
//!
//! Efforts are notional: each joint's effort is its maximum effort scaled by its acceleration over
//! the acceleration limit (the emulated arm is gravity compensated, so there is no load term).
//!
//! ```
//! use robot::{Arm, Baxter, Emulator, EmulatorConfig, JointCommand};
//! let baxter = Baxter::new().unwrap();
//! let mut emu = Emulator::new(baxter.arm(Arm::Left).clone(), &[0.0; 7], EmulatorConfig::default()).unwrap();
//! let goal = [0.2, -0.5, 0.1, 0.8, 0.0, 1.0, 0.0];
//! for _ in 0..400 {
//!     emu.command(&JointCommand::position_all(&goal)).unwrap(); // 100 Hz, under the timeout
//!     emu.step(0.01).unwrap();
//! }
//! let s = emu.state();
//! assert!(s.position.iter().zip(&goal).all(|(q, g)| (q - g).abs() < 0.008726646));
//! ```

use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::arm::DOF;
use crate::error::{check_finite, RobotError};
use crate::linalg::solve_normal;
use crate::model::{ArmModel, JointVector};
use crate::pose::{checked_unit, rotation_log, Pose};

/// Baxter's joint command modes (the numeric codes are Rethink's).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum JointMode {
    Position = 1,
    Velocity = 2,
    Torque = 3,
    RawPosition = 4,
}

impl JointMode {
    /// From Rethink's numeric code.
    pub fn from_code(code: i32) -> Result<Self, RobotError> {
        match code {
            1 => Ok(JointMode::Position),
            2 => Ok(JointMode::Velocity),
            3 => Ok(JointMode::Torque),
            4 => Ok(JointMode::RawPosition),
            other => Err(RobotError::UnsupportedMode {
                mode: other,
                reason: "known modes are POSITION=1, VELOCITY=2, TORQUE=3, RAW_POSITION=4".into(),
            }),
        }
    }
}

/// A joint command: a mode, joint names and one value per name (rad or rad/s).
/// Empty `names` means all seven joints in chain order.
#[derive(Debug, Clone, PartialEq)]
pub struct JointCommand {
    pub mode: JointMode,
    pub names: Vec<String>,
    pub values: Vec<f64>,
}

impl JointCommand {
    /// Position mode, all joints in chain order.
    pub fn position_all(q: &JointVector) -> Self {
        JointCommand { mode: JointMode::Position, names: Vec::new(), values: q.to_vec() }
    }
    /// Raw position mode, all joints in chain order.
    pub fn raw_position_all(q: &JointVector) -> Self {
        JointCommand { mode: JointMode::RawPosition, names: Vec::new(), values: q.to_vec() }
    }
    /// Velocity mode, all joints in chain order.
    pub fn velocity_all(v: &JointVector) -> Self {
        JointCommand { mode: JointMode::Velocity, names: Vec::new(), values: v.to_vec() }
    }
}

/// What the emulator did with a command.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CommandReport {
    /// Some value was beyond a position or speed limit and was clamped.
    pub clamped: bool,
    /// The joints whose values were clamped.
    pub clamped_joints: Vec<String>,
    /// The arm is in teaching mode: the command is not acted on.
    pub overridden_by_teaching: bool,
}

/// A hand target in teaching mode: where the simulated person pulls the gripper.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeachTarget {
    pub position: Vector3<f64>,
    /// `None`: the hand pulls the position only and leaves the wrist free.
    pub orientation: Option<nalgebra::UnitQuaternion<f64>>,
}

impl TeachTarget {
    /// A full pose target.
    pub fn pose(p: &Pose) -> Self {
        TeachTarget { position: p.position, orientation: Some(p.orientation) }
    }
}

/// Emulator settings.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    /// Internal integration rate (Hz); Baxter's motor loop runs at 1 kHz.
    pub tick_hz: f64,
    /// Position-mode speed ratio (clipped to [0, 1]).
    pub speed_ratio: f64,
    /// Position-mode first-order settling time constant (s).
    pub settle_time_constant_s: f64,
    /// Raw-position servo lag (s).
    pub raw_time_constant_s: f64,
    /// Per-joint acceleration limits (rad/s²). Rethink does not publish them; the defaults are
    /// assumptions of this emulator (shoulder/elbow 4, wrist 8).
    pub accel_limit: JointVector,
    /// Without a command for this long the arm holds its current angles (s).
    pub command_timeout_s: f64,
    /// Standard deviation of the measured-position noise (rad); 0 = none.
    pub position_noise_std: f64,
    /// Standard deviation of the measured-velocity noise (rad/s); 0 = none.
    pub velocity_noise_std: f64,
    /// Seed of the noise generator.
    pub seed: u64,
    /// Teaching mode: Cartesian spring gain (1/s): gripper twist = gain × pose error.
    pub teach_gain: f64,
    /// Teaching mode: damping of the least-squares mapping (its λ, in m or rad).
    pub teach_damping: f64,
    /// Teaching mode: rate of the hand's Cartesian loop (Hz); the joints still integrate at
    /// `tick_hz`. A person's pull changes far slower than 1 kHz, and the mapping (FK, Jacobian,
    /// a 7×7 solve) is the emulator's only expensive part.
    pub teach_rate_hz: f64,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        EmulatorConfig {
            tick_hz: 1000.0,
            speed_ratio: 0.3,
            settle_time_constant_s: 0.05,
            raw_time_constant_s: 0.01,
            accel_limit: [4.0, 4.0, 4.0, 4.0, 8.0, 8.0, 8.0],
            command_timeout_s: 0.2,
            position_noise_std: 0.0,
            velocity_noise_std: 0.0,
            seed: 0,
            teach_gain: 6.0,
            teach_damping: 0.05,
            teach_rate_hz: 250.0,
        }
    }
}

impl EmulatorConfig {
    fn check(&self) -> Result<(), RobotError> {
        let bad = |name: &str, value: f64, reason: &str| {
            Err(RobotError::InvalidParameter { name: name.into(), value, reason: reason.into() })
        };
        if !(self.tick_hz.is_finite() && (10.0..=1e6).contains(&self.tick_hz)) {
            return bad("tick_hz", self.tick_hz, "must be within 10 Hz .. 1 MHz");
        }
        if !self.speed_ratio.is_finite() {
            return bad("speed_ratio", self.speed_ratio, "must be finite");
        }
        let dt = 1.0 / self.tick_hz;
        for (name, v) in [
            ("settle_time_constant_s", self.settle_time_constant_s),
            ("raw_time_constant_s", self.raw_time_constant_s),
        ] {
            if !(v.is_finite() && v >= dt) {
                return bad(
                    name,
                    v,
                    "must be finite and at least one tick (1/tick_hz), or the servo loop is unstable",
                );
            }
        }
        for (i, a) in self.accel_limit.iter().enumerate() {
            if !(a.is_finite() && *a > 0.0) {
                return bad(&format!("accel_limit[{i}]"), *a, "must be positive");
            }
        }
        if !(self.command_timeout_s.is_finite() && self.command_timeout_s > 0.0) {
            return bad("command_timeout_s", self.command_timeout_s, "must be positive");
        }
        for (name, v) in [
            ("position_noise_std", self.position_noise_std),
            ("velocity_noise_std", self.velocity_noise_std),
            ("teach_gain", self.teach_gain),
            ("teach_damping", self.teach_damping),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(name, v, "must be finite and >= 0");
            }
        }
        if !(self.teach_rate_hz.is_finite() && self.teach_rate_hz > 0.0 && self.teach_rate_hz <= self.tick_hz)
        {
            return bad("teach_rate_hz", self.teach_rate_hz, "must be positive and at most tick_hz");
        }
        Ok(())
    }
}

/// What the arm is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum ControlState {
    /// Following commands of this mode.
    Commanded(JointMode),
    /// No (fresh) command: holding the angles it had.
    Holding,
    /// Gravity-compensated teaching mode.
    Teaching,
}

/// The arm's joint state as measured (noise included when configured).
#[derive(Debug, Clone, PartialEq)]
pub struct JointState {
    /// Emulator time (s) since construction.
    pub time_s: f64,
    pub names: [String; DOF],
    pub position: JointVector,
    pub velocity: JointVector,
    /// Notional efforts (N·m), see the module docs.
    pub effort: JointVector,
    pub control: ControlState,
    /// Joints clamped at a position limit during the last `step`.
    pub at_limit: [bool; DOF],
    /// Total ticks in which some joint was clamped at a limit.
    pub limit_hits: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Drive {
    Hold(JointVector),
    Position(JointVector),
    Raw(JointVector),
    Velocity(JointVector),
}

/// The emulated arm. See the module docs.
#[derive(Debug, Clone)]
pub struct Emulator {
    model: ArmModel,
    cfg: EmulatorConfig,
    speed_ratio: f64,
    tick_ns: u64,
    tick: u64,
    pending_ns: u64,
    q: JointVector,
    v: JointVector,
    acc: JointVector,
    drive: Drive,
    last_command_tick: Option<u64>,
    teaching: bool,
    teach_target: Option<TeachTarget>,
    /// Joint speeds the hand asks for, refreshed every `teach_every` ticks.
    teach_v: Option<JointVector>,
    teach_every: u64,
    at_limit: [bool; DOF],
    limit_hits: u64,
    rng: ChaCha8Rng,
    noise_q: JointVector,
    noise_v: JointVector,
    names: [String; DOF],
}

impl Emulator {
    /// An arm at rest at `initial` (clamped into the limits), holding it.
    pub fn new(model: ArmModel, initial: &[f64], cfg: EmulatorConfig) -> Result<Self, RobotError> {
        cfg.check()?;
        let q = model.clamp(&model.check_joints("emulator initial angles", initial)?);
        let names = model.arm().joint_names();
        Ok(Emulator {
            speed_ratio: cfg.speed_ratio.clamp(0.0, 1.0),
            tick_ns: (1e9 / cfg.tick_hz).round() as u64,
            tick: 0,
            pending_ns: 0,
            q,
            v: [0.0; DOF],
            acc: [0.0; DOF],
            drive: Drive::Hold(q),
            last_command_tick: None,
            teaching: false,
            teach_target: None,
            teach_v: None,
            teach_every: (cfg.tick_hz / cfg.teach_rate_hz).round().max(1.0) as u64,
            at_limit: [false; DOF],
            limit_hits: 0,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            noise_q: [0.0; DOF],
            noise_v: [0.0; DOF],
            names,
            model,
            cfg,
        })
    }

    /// The arm model.
    pub fn model(&self) -> &ArmModel {
        &self.model
    }

    /// Emulator time (s).
    pub fn time_s(&self) -> f64 {
        self.tick as f64 * self.tick_ns as f64 * 1e-9
    }

    /// Sets the position-mode speed ratio; returns the value used (clipped to [0, 1]).
    pub fn set_speed_ratio(&mut self, ratio: f64) -> Result<f64, RobotError> {
        check_finite("speed ratio", &[ratio])?;
        self.speed_ratio = ratio.clamp(0.0, 1.0);
        Ok(self.speed_ratio)
    }

    /// The speed ratio in use.
    pub fn speed_ratio(&self) -> f64 {
        self.speed_ratio
    }

    /// Accepts a joint command (it counts as fresh for `command_timeout_s`).
    pub fn command(&mut self, cmd: &JointCommand) -> Result<CommandReport, RobotError> {
        if cmd.mode == JointMode::Torque {
            return Err(RobotError::UnsupportedMode {
                mode: 3,
                reason: "the emulator has no dynamic model; use POSITION, VELOCITY or RAW_POSITION".into(),
            });
        }
        let indices: Vec<usize> = if cmd.names.is_empty() {
            if cmd.values.len() != DOF {
                return Err(RobotError::count(
                    "joint command without names (all joints)",
                    DOF,
                    cmd.values.len(),
                ));
            }
            (0..DOF).collect()
        } else {
            if cmd.values.len() != cmd.names.len() {
                return Err(RobotError::count(
                    "joint command values (one per name)",
                    cmd.names.len(),
                    cmd.values.len(),
                ));
            }
            let mut seen = [false; DOF];
            let mut idx = Vec::with_capacity(cmd.names.len());
            for n in &cmd.names {
                let i = self.model.joint_index(n)?;
                if seen[i] {
                    return Err(RobotError::DuplicateJoint { name: n.clone() });
                }
                seen[i] = true;
                idx.push(i);
            }
            idx
        };
        check_finite("joint command values", &cmd.values)?;

        let mut report = CommandReport::default();
        let joints = self.model.joints();
        // Joints the command does not name keep their target (position modes) or stop (velocity).
        let previous_target = match self.drive {
            Drive::Hold(t) | Drive::Position(t) | Drive::Raw(t) => t,
            Drive::Velocity(_) => self.q,
        };
        let mut values = match cmd.mode {
            JointMode::Velocity => [0.0; DOF],
            _ => previous_target,
        };
        for (k, &i) in indices.iter().enumerate() {
            let raw = cmd.values[k];
            let (lo, hi) = match cmd.mode {
                JointMode::Velocity => (-joints[i].max_velocity, joints[i].max_velocity),
                _ => (joints[i].lower, joints[i].upper),
            };
            let v = raw.clamp(lo, hi);
            if v != raw {
                report.clamped = true;
                report.clamped_joints.push(joints[i].name.clone());
            }
            values[i] = v;
        }
        report.overridden_by_teaching = self.teaching;
        if !self.teaching {
            self.drive = match cmd.mode {
                JointMode::Position => Drive::Position(values),
                JointMode::RawPosition => Drive::Raw(values),
                JointMode::Velocity => Drive::Velocity(values),
                JointMode::Torque => unreachable!("refused above"),
            };
            self.last_command_tick = Some(self.tick);
        }
        Ok(report)
    }

    /// Stops the arm whatever it was doing (an emergency stop): leaves teaching mode, drops the
    /// command, brakes every joint to zero velocity at its acceleration limit and holds where it
    /// stopped, as after the command timeout. A command sent afterwards is obeyed again.
    pub fn hold(&mut self) {
        self.teaching = false;
        self.teach_target = None;
        self.teach_v = None;
        self.drive = Drive::Hold(self.q);
        self.last_command_tick = None;
    }

    /// Enters or leaves the gravity-compensated teaching mode. Leaving it holds the angles the
    /// arm has; commands must then be sent afresh.
    pub fn set_teaching(&mut self, on: bool) {
        if self.teaching && !on {
            self.drive = Drive::Hold(self.q);
            self.last_command_tick = None;
            self.teach_target = None;
        }
        self.teach_v = None;
        self.teaching = on;
    }

    /// Whether teaching mode is on.
    pub fn teaching(&self) -> bool {
        self.teaching
    }

    /// Where the hand pulls the gripper (teaching mode); `None` releases it.
    pub fn set_teaching_target(&mut self, target: Option<TeachTarget>) -> Result<(), RobotError> {
        let target = match target {
            Some(t) => {
                check_finite("teaching target position", t.position.as_slice())?;
                let orientation =
                    t.orientation.map(|o| checked_unit("teaching target quaternion", &o)).transpose()?;
                Some(TeachTarget { position: t.position, orientation })
            }
            None => None,
        };
        self.teach_target = target;
        self.teach_v = None;
        Ok(())
    }

    /// Displaces the arm (a push), clamped into the limits; velocities are kept.
    pub fn displace(&mut self, delta: &[f64]) -> Result<(), RobotError> {
        let d = self.model.check_joints("displacement", delta)?;
        self.q = self.model.clamp(&std::array::from_fn(|i| self.q[i] + d[i]));
        if let Drive::Hold(_) = self.drive {
            self.drive = Drive::Hold(self.q);
        }
        Ok(())
    }

    /// Advances the emulator by `dt_s` seconds (any size; integrated in whole internal ticks, the
    /// remainder carried to the next call).
    pub fn step(&mut self, dt_s: f64) -> Result<(), RobotError> {
        if !(dt_s.is_finite() && dt_s >= 0.0) {
            return Err(RobotError::InvalidParameter {
                name: "dt".into(),
                value: dt_s,
                reason: "must be finite and >= 0".into(),
            });
        }
        if dt_s > 3600.0 {
            return Err(RobotError::InvalidParameter {
                name: "dt".into(),
                value: dt_s,
                reason: "a single step is limited to one hour".into(),
            });
        }
        self.pending_ns += (dt_s * 1e9).round() as u64;
        let ticks = self.pending_ns / self.tick_ns;
        self.pending_ns %= self.tick_ns;
        self.step_ticks(ticks);
        Ok(())
    }

    /// Advances by whole internal ticks.
    pub fn step_ticks(&mut self, ticks: u64) {
        self.at_limit = [false; DOF];
        for _ in 0..ticks {
            self.tick_once();
        }
        self.draw_noise();
    }

    fn draw_noise(&mut self) {
        if self.cfg.position_noise_std > 0.0 {
            let n = Normal::new(0.0, self.cfg.position_noise_std).expect("checked std");
            self.noise_q = std::array::from_fn(|_| n.sample(&mut self.rng));
        }
        if self.cfg.velocity_noise_std > 0.0 {
            let n = Normal::new(0.0, self.cfg.velocity_noise_std).expect("checked std");
            self.noise_v = std::array::from_fn(|_| n.sample(&mut self.rng));
        }
    }

    fn tick_once(&mut self) {
        let dt = self.tick_ns as f64 * 1e-9;
        // The command timeout: fall back to holding where the arm is.
        if !self.teaching {
            if let Some(t) = self.last_command_tick {
                if (self.tick - t) as f64 * dt > self.cfg.command_timeout_s {
                    self.drive = Drive::Hold(self.q);
                    self.last_command_tick = None;
                }
            }
        }
        let joints = self.model.joints();
        let v_des: JointVector = if self.teaching {
            match self.teach_v {
                Some(v) if self.tick % self.teach_every != 0 => v,
                _ => {
                    let v = self.teach_velocity();
                    self.teach_v = Some(v);
                    v
                }
            }
        } else {
            let braking = matches!(self.drive, Drive::Hold(_)) && self.v.iter().any(|v| *v != 0.0);
            let (target, tau, ratio) = match self.drive {
                // Holding: first brake to a stop at the acceleration limit, then servo (stiffly,
                // not slowed by the speed ratio) to where the arm stopped.
                Drive::Hold(_) if braking => (None, 0.0, 1.0),
                Drive::Hold(t) => (Some(t), self.cfg.settle_time_constant_s, 1.0),
                Drive::Position(t) => (Some(t), self.cfg.settle_time_constant_s, self.speed_ratio),
                Drive::Raw(t) => (Some(t), self.cfg.raw_time_constant_s, 1.0),
                Drive::Velocity(_) => (None, 0.0, 1.0),
            };
            match (target, self.drive) {
                (Some(t), _) => std::array::from_fn(|i| {
                    let e = t[i] - self.q[i];
                    let cap = (ratio * joints[i].max_velocity)
                        .min((2.0 * self.cfg.accel_limit[i] * e.abs()).sqrt());
                    (e / tau).clamp(-cap, cap)
                }),
                (None, Drive::Velocity(v)) => v,
                (None, _) => [0.0; DOF],
            }
        };
        let mut clamped_any = false;
        for i in 0..DOF {
            let j = &joints[i];
            let a = self.cfg.accel_limit[i];
            // Brake so the joint can stop at its limits, and never exceed its maximum speed.
            let up = (2.0 * a * (j.upper - self.q[i]).max(0.0)).sqrt();
            let down = -(2.0 * a * (self.q[i] - j.lower).max(0.0)).sqrt();
            let vd = v_des[i].clamp(down, up).clamp(-j.max_velocity, j.max_velocity);
            let dv = (vd - self.v[i]).clamp(-a * dt, a * dt);
            let v = (self.v[i] + dv).clamp(-j.max_velocity, j.max_velocity);
            self.acc[i] = (v - self.v[i]) / dt;
            self.v[i] = v;
            let q = self.q[i] + v * dt;
            if q < j.lower || q > j.upper {
                self.q[i] = j.clamp(q);
                self.v[i] = 0.0;
                self.at_limit[i] = true;
                clamped_any = true;
            } else {
                self.q[i] = q;
            }
        }
        if clamped_any {
            self.limit_hits += 1;
        }
        if let Drive::Hold(_) = self.drive {
            if self.v.iter().any(|v| *v != 0.0) {
                self.drive = Drive::Hold(self.q);
            }
        }
        self.tick += 1;
    }

    /// Joint speeds the hand's pull asks for: a Cartesian spring mapped by damped least squares.
    fn teach_velocity(&self) -> JointVector {
        let Some(target) = self.teach_target else {
            return [0.0; DOF];
        };
        let f = self.model.frames(&self.q);
        let ep = target.position - f.tip_p;
        let er = match target.orientation {
            Some(o) => {
                let rt: Matrix3<f64> = o.to_rotation_matrix().into_inner();
                rotation_log(&(rt * f.tip_r.transpose()))
            }
            None => Vector3::zeros(),
        };
        let jac = f.jacobian();
        let g = self.cfg.teach_gain;
        let twist = [ep.x * g, ep.y * g, ep.z * g, er.x * g, er.y * g, er.z * g];
        let rows = if target.orientation.is_some() { 6 } else { 3 };
        let lambda2 = (self.cfg.teach_damping * self.cfg.teach_damping).max(1e-9);
        let Some(dq) = solve_normal(&jac, &twist, rows, lambda2, &[false; DOF]) else {
            return [0.0; DOF];
        };
        // Keep the direction, respect every joint's speed limit.
        let joints = self.model.joints();
        let scale = (0..DOF).map(|i| (dq[i].abs() / joints[i].max_velocity).max(1.0)).fold(1.0, f64::max);
        std::array::from_fn(|i| dq[i] / scale)
    }

    /// The measured joint state (with noise when configured).
    pub fn state(&self) -> JointState {
        let joints = self.model.joints();
        JointState {
            time_s: self.time_s(),
            names: self.names.clone(),
            position: std::array::from_fn(|i| self.q[i] + self.noise_q[i]),
            velocity: std::array::from_fn(|i| self.v[i] + self.noise_v[i]),
            effort: std::array::from_fn(|i| {
                joints[i].max_effort * (self.acc[i] / self.cfg.accel_limit[i]).clamp(-1.0, 1.0)
            }),
            control: self.control(),
            at_limit: self.at_limit,
            limit_hits: self.limit_hits,
        }
    }

    /// The true (noise-free) joint angles.
    pub fn true_position(&self) -> JointVector {
        self.q
    }

    /// The true (noise-free) joint velocities.
    pub fn true_velocity(&self) -> JointVector {
        self.v
    }

    /// What the arm is doing now.
    pub fn control(&self) -> ControlState {
        if self.teaching {
            return ControlState::Teaching;
        }
        match self.drive {
            Drive::Hold(_) => ControlState::Holding,
            Drive::Position(_) => ControlState::Commanded(JointMode::Position),
            Drive::Raw(_) => ControlState::Commanded(JointMode::RawPosition),
            Drive::Velocity(_) => ControlState::Commanded(JointMode::Velocity),
        }
    }

    /// The gripper pose from the true angles.
    pub fn gripper_pose(&self) -> Pose {
        let (r, p) = self.model.fk_rp(&self.q);
        Pose::from_matrix(&r, &p)
    }
}
