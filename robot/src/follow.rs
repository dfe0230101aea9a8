//! Following a stream of gripper poses without ever leaving the arm's IK branch.
//!
//! A driver that follows a pose stream must not let the arm swing: when the target is out of reach
//! from where the arm is, a global IK (random restarts) finds another branch of solutions and the
//! arm crosses the workspace to get there. [`ArmModel::ik_follow`] is the local alternative, one
//! call per command:
//!
//! 1. **Bounded step.** The joint motion of a step is confined to a box around the anchor (the
//!    previous command) of half-width `δᵢ = min(s·vᵢ·dt, α·n + ν·dt)`: `vᵢ` the joint's speed
//!    limit, `n = ‖(JᵀWJ + λI)⁻¹JᵀW Δx‖∞` the largest joint motion of the first-order step the
//!    stream's Cartesian step `Δx` needs (from the previous target; for a stream's first command,
//!    from the pose the arm is at), `α` a margin for the non-linearity and `ν·dt` the room for
//!    null-space motion and for catching up. So a residual left behind (a target out of reach, a
//!    jump in the stream) is worked off at most at `ν`, never by a sudden swing.
//! 2. **Local solve.** Projected Levenberg–Marquardt from the anchor, inside that box intersected
//!    with the joint limits less a margin, on the cost `‖p* − p‖² + ρ²‖log(R* Rᵀ)‖²`: `ρ` (metres
//!    per radian) says how much rotation error is worth a position error when the target cannot
//!    be reached. LM only ever goes downhill from the anchor; there are no restarts.
//! 3. **Null-space motion away from the limits.** A joint within `limit_zone` of a limit is pushed
//!    away from it along the self-motion (`(I − J⁺J) z`, the part of the push the gripper does not
//!    feel), at most `ν·dt` per step, before the solve: the 7th degree of freedom keeps the room
//!    of the branch, so a wrist about to run into its limit unwinds through the other joints while
//!    the gripper stays on target.
//! 4. **Honest outcome.** [`FollowOutcome::Reached`] (within tolerance),
//!    [`FollowOutcome::Approaching`] (the step bound stopped short, or the solve is still
//!    descending; the next call continues) or [`FollowOutcome::ClosestReachable`] (not reached, no
//!    joint held by the step bound, and the KKT conditions of the cost within the joint limits
//!    hold: the closest pose on this branch, with the residual and the joints on their limits).
//!
//! Global IK ([`ArmModel::ik_global`]) is for an explicit joint-space move with the arm stopped.
//! [`Follower`] keeps the anchor, the previous target and the outcome counters a driver reports.
//!
//! ```
//! use robot::{Arm, Baxter, FollowOptions, FollowOutcome, Follower, IkTarget, Pose};
//! let baxter = Baxter::new().unwrap();
//! let arm = baxter.arm(Arm::Left);
//! let mut q = [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0];
//! let start = arm.fk(&q).unwrap();
//! let mut follower = Follower::new(arm.clone(), FollowOptions::default()).unwrap();
//! // 100 commands at 100 Hz moving the gripper 5 cm down: every one reached, small steps.
//! for k in 1..=100 {
//!     let mut p = start;
//!     p.position.z -= 0.05 * k as f64 / 100.0;
//!     let step = follower.follow(&q, &IkTarget::Pose(p), 0.01).unwrap();
//!     assert_eq!(step.outcome, FollowOutcome::Reached);
//!     assert!(step.step_rad < 0.01);
//!     q = step.q; // the arm tracks the command
//! }
//! // A set-point 3 m away: the arm heads for it in bounded steps and says it is not there.
//! let far = Pose { position: nalgebra::Vector3::new(3.0, 1.0, 0.3), ..start };
//! let step = follower.follow(&q, &IkTarget::Pose(far), 0.01).unwrap();
//! assert!(matches!(step.outcome, FollowOutcome::Approaching { .. }));
//! assert!(step.step_rad <= 0.04 + 1e-12); // the wrist's 4 rad/s for 10 ms
//! assert_eq!(follower.counters().approaching, 1);
//! ```

use crate::arm::DOF;
use crate::error::RobotError;
use crate::ik::{IkTarget, Problem};
use crate::linalg::solve_normal;
use crate::model::{ArmModel, Jacobian, JointVector};
use crate::pose::rotation_log;
use nalgebra::SVector;

/// Settings of the follower. The defaults suit Baxter at 100 Hz.
#[derive(Debug, Clone, PartialEq)]
pub struct FollowOptions {
    /// Position tolerance of a reached target (m). Far below a command's increment, so a
    /// set-point creeping towards a goal is still followed.
    pub tol_position: f64,
    /// Rotation tolerance of a reached target (rad); ignored for position-only targets.
    pub tol_rotation: f64,
    /// Commands stay this far (rad) inside every joint limit.
    pub limit_margin: f64,
    /// ρ, metres of position error worth one radian of rotation error when the target is out of
    /// reach: 0.1 m/rad weighs a rotation by how far it moves a point 10 cm from the gripper frame.
    pub rotation_weight: f64,
    /// s: no joint moves faster than this fraction of its speed limit (1 = the URDF limits).
    pub speed_fraction: f64,
    /// α: a step may move a joint by up to α times the largest first-order joint step the
    /// Cartesian error needs (plus the null-space room).
    pub step_gain: f64,
    /// ν: speed (rad/s) of the null-space motion away from the limits; also the room every step
    /// gets beyond what the Cartesian error needs.
    pub nullspace_speed: f64,
    /// A joint closer than this (rad) to its limit (less the margin) is pushed away from it
    /// through the null space; 0 turns the null-space motion off.
    pub limit_zone: f64,
    /// [`Follower`]: when the measured joints are farther than this (rad, any joint) from the last
    /// command, the next step starts from the measured joints (the arm was pushed or held).
    pub reanchor: f64,
    /// [`Follower`]: the anchor is kept within this (rad, per joint) of the measured joints. A
    /// joint servo lags a moving set-point (the emulator's by about v²/2a at speed v), and
    /// commands running far ahead of joints that lag by different amounts take the gripper off
    /// the commanded path; bounding the lead keeps the arm on it (the joints then move more
    /// slowly, never faster). Infinite: no bound.
    pub max_lead: f64,
    /// LM iterations per solve.
    pub max_iterations: usize,
}

impl Default for FollowOptions {
    fn default() -> Self {
        FollowOptions {
            tol_position: 1e-8,
            tol_rotation: 1e-8,
            limit_margin: 0.02,
            rotation_weight: 0.1,
            speed_fraction: 1.0,
            step_gain: 2.0,
            nullspace_speed: 0.3,
            limit_zone: 0.35,
            reanchor: 0.2,
            max_lead: 0.05,
            max_iterations: 40,
        }
    }
}

impl FollowOptions {
    /// Refuses values the follower cannot work with, naming the option.
    pub fn check(&self) -> Result<(), RobotError> {
        let positive = [
            ("tol_position", self.tol_position),
            ("tol_rotation", self.tol_rotation),
            ("rotation_weight", self.rotation_weight),
            ("speed_fraction", self.speed_fraction),
            ("step_gain", self.step_gain),
            ("reanchor", self.reanchor),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(name, v, "must be a positive number"));
            }
        }
        for (name, v) in [
            ("limit_margin", self.limit_margin),
            ("nullspace_speed", self.nullspace_speed),
            ("limit_zone", self.limit_zone),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(name, v, "must be finite and >= 0"));
            }
        }
        if self.max_lead.is_nan() || self.max_lead <= 0.0 {
            return Err(invalid("max_lead", self.max_lead, "must be a positive number (infinite: no bound)"));
        }
        if self.speed_fraction > 1.0 {
            return Err(invalid(
                "speed_fraction",
                self.speed_fraction,
                "must be at most 1 (the URDF limits)",
            ));
        }
        if self.max_iterations == 0 {
            return Err(invalid("max_iterations", 0.0, "must be at least 1"));
        }
        Ok(())
    }
}

fn invalid(name: &str, value: f64, reason: &str) -> RobotError {
    RobotError::InvalidParameter { name: name.into(), value, reason: reason.into() }
}

/// How a follow step ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FollowOutcome {
    /// The target is reached within the tolerances.
    Reached,
    /// Not at the target yet and not at a closest pose either: the step bound stopped the arm
    /// short (a target moving faster than the arm may, a jump in the stream, a wrist unwinding
    /// through its self-motion) or the iteration budget ran out; the next call continues.
    Approaching {
        /// Remaining position error (m).
        pos_err_m: f64,
        /// Remaining rotation error (rad).
        rot_err_rad: f64,
    },
    /// The target is out of reach on this branch: the command is the closest reachable pose on
    /// it (a local minimum of the weighted error within the joint limits less the margin).
    ClosestReachable {
        /// Remaining position error (m).
        pos_err_m: f64,
        /// Remaining rotation error (rad).
        rot_err_rad: f64,
        /// The joints on a limit (less the margin) at the command.
        at_limit: [bool; DOF],
    },
}

impl FollowOutcome {
    /// True for [`FollowOutcome::ClosestReachable`]: the step a driver counts and flags.
    pub fn is_clamped(&self) -> bool {
        matches!(self, FollowOutcome::ClosestReachable { .. })
    }
}

/// One follow step's answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowStep {
    /// The joint command, within the limits less the margin (moved towards them by at most the
    /// step bound if the anchor was outside).
    pub q: JointVector,
    /// Reached, approaching or clamped to the closest reachable pose.
    pub outcome: FollowOutcome,
    /// Position error of `q` to the target (m).
    pub pos_err_m: f64,
    /// Rotation error of `q` to the target (rad; 0 for position-only targets).
    pub rot_err_rad: f64,
    /// max |qᵢ − anchorᵢ| (rad).
    pub step_rad: f64,
    /// The step bound δᵢ of each joint (rad).
    pub step_bound: JointVector,
    /// max |Δqᵢ| of the null-space motion taken in this step (rad; 0 if none).
    pub nullspace_rad: f64,
    /// LM iterations over all solves of this step.
    pub iterations: usize,
}

/// Damping λ of the first-order step `(JᵀWJ + λI)⁻¹JᵀW Δx` that measures what a Cartesian step
/// needs (W: the rotation rows weighted by ρ²).
pub const NEED_DAMPING: f64 = 1e-4;
/// The LM damping a follow solve starts from: the anchor is close to the answer, so the first
/// step may be nearly Gauss–Newton (the solver raises λ whenever a step fails to lower the cost).
const LAMBDA0: f64 = 1e-5;
/// Damping of the null-space projector `I − (JᵀWJ + λI)⁻¹JᵀWJ` (it only ever shrinks a vector).
const NULL_DAMPING: f64 = 1e-8;
/// A joint within this of a bound counts as on it (the LM clamps exactly onto bounds).
const ON_BOUND: f64 = 1e-12;
/// A point is stationary when no joint's share of the descent direction `J_wᵀe_w` exceeds this
/// fraction of the weighted error ‖e_w‖ (m): well below what a 1 m lever would give.
pub const KKT_TOLERANCE: f64 = 1e-6;

impl ArmModel {
    /// One step of following a pose stream from `anchor` (the previous command; the measured
    /// joints for the first command of a stream), with `dt` (s) the time the command has to be
    /// reached (the command period). Pure and deterministic. See the module docs.
    pub fn ik_follow(
        &self,
        target: &IkTarget,
        previous: Option<&IkTarget>,
        anchor: &[f64],
        dt: f64,
        opts: &FollowOptions,
    ) -> Result<FollowStep, RobotError> {
        let anchor = self.check_joints("follow anchor", anchor)?;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(invalid("dt", dt, "the command period must be a positive number of seconds"));
        }
        opts.check()?;
        let target = target.checked()?;
        let previous = previous.map(IkTarget::checked).transpose()?;
        let (p_t, r_t) = Problem::target_parts(&target);
        let (lo_lim, hi_lim) = (self.lower(), self.upper());
        let limit_lo: JointVector =
            std::array::from_fn(|i| (lo_lim[i] + opts.limit_margin).min(0.5 * (lo_lim[i] + hi_lim[i])));
        let limit_hi: JointVector =
            std::array::from_fn(|i| (hi_lim[i] - opts.limit_margin).max(0.5 * (lo_lim[i] + hi_lim[i])));
        let mut prob = Problem {
            model: self,
            p_t,
            r_t,
            tol_p: opts.tol_position,
            tol_r: opts.tol_rotation,
            lower: limit_lo,
            upper: limit_hi,
            w_rot: opts.rotation_weight,
            lambda0: LAMBDA0,
        };

        // What the Cartesian step needs, to first order at the anchor: the stream's step from the
        // previous target, or for a stream's first command the error from the anchor.
        let frames = self.frames(&anchor);
        let jac = prob.weighted(frames.jacobian());
        let step: [f64; 6] = match previous.as_ref().and_then(|prev| target_step(&target, prev, opts)) {
            Some(d) => d,
            None => prob.residual(&frames.tip_r, &frames.tip_p).e.into(),
        };
        let need = solve_normal(&jac, &step, prob.rows(), NEED_DAMPING, &[false; DOF])
            .map(|dq| dq.iter().fold(0.0f64, |m, d| m.max(d.abs())))
            .unwrap_or(0.0);
        let vmax = self.max_velocity();
        let room = opts.nullspace_speed * dt;
        let step_bound: JointVector =
            std::array::from_fn(|i| (opts.speed_fraction * vmax[i] * dt).min(opts.step_gain * need + room));
        // The box: the step bound around the anchor, within the limits (an anchor outside the
        // limits moves towards them by at most the bound).
        prob.lower =
            std::array::from_fn(|i| limit_lo[i].clamp(anchor[i] - step_bound[i], anchor[i] + step_bound[i]));
        prob.upper =
            std::array::from_fn(|i| limit_hi[i].clamp(anchor[i] - step_bound[i], anchor[i] + step_bound[i]));
        let start: JointVector = std::array::from_fn(|i| anchor[i].clamp(prob.lower[i], prob.upper[i]));

        // The null-space push goes first, so one solve absorbs both it and the stream's step; if
        // the pushed start does not reach the target, the plain start is tried too.
        let pushed = if opts.limit_zone > 0.0 && room > 0.0 {
            nullspace_push(&prob, &jac, &start, &limit_lo, &limit_hi, opts.limit_zone, room)
        } else {
            None
        };
        // The anchor's frames serve the solve when it starts there (inside the limits, no push).
        let frames0 = (pushed.is_none() && start == anchor).then_some(&frames);
        let mut best =
            prob.attempt_with(pushed.as_ref().unwrap_or(&start), frames0, opts.max_iterations, false);
        let mut iterations = best.iterations;
        let mut nullspace_rad = pushed.map_or(0.0, |p| max_abs_diff(&p, &start));
        if pushed.is_some() && !best.converged {
            let plain = prob.attempt_with(&start, None, opts.max_iterations, false);
            iterations += plain.iterations;
            if plain.converged || plain.res.cost < best.res.cost {
                best = plain;
                nullspace_rad = 0.0;
            }
        }

        let q = best.q;
        let (pos_err_m, rot_err_rad) = (best.res.pos, best.res.rot);
        let outcome = if best.converged {
            FollowOutcome::Reached
        } else {
            let held_by_bound = (0..DOF).any(|i| {
                (q[i] >= prob.upper[i] - ON_BOUND && prob.upper[i] < limit_hi[i] - ON_BOUND)
                    || (q[i] <= prob.lower[i] + ON_BOUND && prob.lower[i] > limit_lo[i] + ON_BOUND)
            });
            let at_limit: [bool; DOF] =
                std::array::from_fn(|i| q[i] <= limit_lo[i] + ON_BOUND || q[i] >= limit_hi[i] - ON_BOUND);
            if !held_by_bound && self.is_stationary(&prob, &q, &at_limit) {
                FollowOutcome::ClosestReachable { pos_err_m, rot_err_rad, at_limit }
            } else {
                FollowOutcome::Approaching { pos_err_m, rot_err_rad }
            }
        };
        Ok(FollowStep {
            q,
            outcome,
            pos_err_m,
            rot_err_rad,
            step_rad: max_abs_diff(&q, &anchor),
            step_bound,
            nullspace_rad,
            iterations,
        })
    }

    /// Whether `q` is a stationary point of the weighted cost within the limits (the KKT
    /// conditions): the descent direction `g = J_wᵀe_w` is zero on the free joints, up to
    /// [`KKT_TOLERANCE`] × ‖e_w‖, and points out of the box on the joints at a limit.
    fn is_stationary(&self, prob: &Problem<'_>, q: &JointVector, at_limit: &[bool; DOF]) -> bool {
        let frames = self.frames(q);
        let res = prob.residual(&frames.tip_r, &frames.tip_p);
        let jac = prob.weighted(frames.jacobian());
        let rows = prob.rows();
        let tol = KKT_TOLERANCE * res.cost.sqrt();
        (0..DOF).all(|i| {
            let g: f64 = (0..rows).map(|r| jac[(r, i)] * res.e[r]).sum();
            if at_limit[i] {
                // At the lower limit the cost must not fall going up (g ≤ 0), at the upper going
                // down (g ≥ 0).
                let outward = if q[i] <= prob.lower[i] + ON_BOUND { -g } else { g };
                outward >= -tol
            } else {
                g.abs() <= tol
            }
        })
    }
}

/// A self-motion step from `q` away from the limits that `q` is within `zone` of, at most `room`
/// per joint and inside the problem's box; `None` if no joint is in the zone. `jac` is the
/// weighted Jacobian at `q`.
fn nullspace_push(
    prob: &Problem<'_>,
    jac: &Jacobian,
    q: &JointVector,
    limit_lo: &JointVector,
    limit_hi: &JointVector,
    zone: f64,
    room: f64,
) -> Option<JointVector> {
    // The push: 0 outside the zone, rising linearly to 1 at the limit, pointing inward.
    let z: JointVector = std::array::from_fn(|i| {
        let from_lo = (zone - (q[i] - limit_lo[i])).max(0.0) / zone;
        let from_hi = (zone - (limit_hi[i] - q[i])).max(0.0) / zone;
        from_lo - from_hi
    });
    let depth = z.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if depth == 0.0 {
        return None;
    }
    // N z = z − (JᵀWJ + λI)⁻¹ JᵀW (J z): the part of the push the gripper does not feel.
    let jz: [f64; 6] = (jac * SVector::<f64, DOF>::from(z)).into();
    let felt = solve_normal(jac, &jz, prob.rows(), NULL_DAMPING, &[false; DOF])?;
    let nz: JointVector = std::array::from_fn(|i| z[i] - felt[i]);
    let largest = nz.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if largest < 1e-9 {
        return None;
    }
    // As fast as the deepest joint is into its zone: ν at the limit, 0 at the zone's edge.
    let scale = room * depth / largest;
    Some(std::array::from_fn(|i| (q[i] + scale * nz[i]).clamp(prob.lower[i], prob.upper[i])))
}

/// The weighted Cartesian step from `previous` to `target` (position, then ρ × rotation vector);
/// `None` if one is a pose and the other a position.
fn target_step(target: &IkTarget, previous: &IkTarget, opts: &FollowOptions) -> Option<[f64; 6]> {
    match (target, previous) {
        (IkTarget::Pose(t), IkTarget::Pose(p)) => {
            let dp = t.position - p.position;
            let dr =
                rotation_log(&(t.rotation_matrix() * p.rotation_matrix().transpose())) * opts.rotation_weight;
            Some([dp.x, dp.y, dp.z, dr.x, dr.y, dr.z])
        }
        (IkTarget::Position(t), IkTarget::Position(p)) => {
            let dp = t - p;
            Some([dp.x, dp.y, dp.z, 0.0, 0.0, 0.0])
        }
        _ => None,
    }
}

fn max_abs_diff(a: &JointVector, b: &JointVector) -> f64 {
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
}

/// Outcome counts of a [`Follower`], for a driver's heartbeat.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FollowCounters {
    /// Follow steps made.
    pub steps: u64,
    pub reached: u64,
    pub approaching: u64,
    /// Steps clamped to the closest reachable pose (target out of reach on the branch).
    pub clamped: u64,
    /// Steps that started from the measured joints because the arm was far from the last command.
    pub reanchored: u64,
}

/// The follower a driver holds: the anchor (last command) between calls and the counters.
///
/// Call [`Follower::follow`] once per pose command with the measured joints; call
/// [`Follower::reset`] whenever something else moved the arm (a joint-space move, teaching, a
/// hold after a command timeout), so the next stream starts from the measured joints.
#[derive(Debug, Clone)]
pub struct Follower {
    model: ArmModel,
    opts: FollowOptions,
    last: Option<JointVector>,
    previous_target: Option<IkTarget>,
    counters: FollowCounters,
}

impl Follower {
    /// A follower for one arm; the options are checked here.
    pub fn new(model: ArmModel, opts: FollowOptions) -> Result<Self, RobotError> {
        opts.check()?;
        Ok(Follower { model, opts, last: None, previous_target: None, counters: FollowCounters::default() })
    }

    /// One step towards `target`: from the last command, or from `measured` after a reset or when
    /// the arm is more than `reanchor` from the last command. `dt` is the command period (s).
    pub fn follow(&mut self, measured: &[f64], target: &IkTarget, dt: f64) -> Result<FollowStep, RobotError> {
        let measured = self.model.check_joints("measured joints", measured)?;
        let (anchor, previous) = match self.last {
            Some(last) if max_abs_diff(&last, &measured) <= self.opts.reanchor => {
                let lead = self.opts.max_lead;
                let anchor = std::array::from_fn(|i| last[i].clamp(measured[i] - lead, measured[i] + lead));
                (anchor, self.previous_target.as_ref())
            }
            Some(_) => {
                self.counters.reanchored += 1;
                (measured, None)
            }
            None => (measured, None),
        };
        let step = self.model.ik_follow(target, previous, &anchor, dt, &self.opts)?;
        self.last = Some(step.q);
        self.previous_target = Some(*target);
        self.counters.steps += 1;
        match step.outcome {
            FollowOutcome::Reached => self.counters.reached += 1,
            FollowOutcome::Approaching { .. } => self.counters.approaching += 1,
            FollowOutcome::ClosestReachable { .. } => self.counters.clamped += 1,
        }
        Ok(step)
    }

    /// Forgets the last command: the next step starts from the measured joints.
    pub fn reset(&mut self) {
        self.last = None;
        self.previous_target = None;
    }

    /// The last command, if a stream is being followed.
    pub fn last_command(&self) -> Option<JointVector> {
        self.last
    }

    /// Outcome counts so far.
    pub fn counters(&self) -> FollowCounters {
        self.counters
    }

    /// The options in use.
    pub fn options(&self) -> &FollowOptions {
        &self.opts
    }
}
