//! Inverse kinematics for one Baxter arm: full pose or position only, joint limits respected.
//!
//! The core is a projected Levenberg–Marquardt solver on the fast fixed-size kinematics: each step
//! solves `(JᵀWJ + λI) Δq = JᵀW e` (damped least squares, so singular configurations give short,
//! well-defined steps instead of the huge ones of an undamped pseudo-inverse), λ adapts to
//! whether the step reduced the residual, and joints pinned at a limit whose step points outward
//! are frozen for that step (an active set) so the free joints still make progress.
//!
//! Two modes:
//! - [`ArmModel::ik_tracking`]: the hot path while following a trajectory, one solve from the
//!   current angles plus a few deterministic local restarts; the LM step is minimal-norm, so the
//!   answer stays close to the seed.
//! - [`ArmModel::ik_global`]: for a pose far away: the seed (mid-range when none is given), then
//!   seeded uniform random restarts until the [`Budget`] is spent. With `extra_attempts` it keeps
//!   searching after the first solution and returns the one closest to the seed.
//!
//! Failure is an [`RobotError::Unreachable`] carrying the best residual found, never a wrong
//! answer reported as success. [`IkRequest`] is the Rethink-style request (seed mode auto / user /
//! current) the driver node answers.
//!
//! ```
//! use robot::{Arm, AttemptBudget, Baxter, IkOptions, IkTarget};
//! let baxter = Baxter::new().unwrap();
//! let arm = baxter.arm(Arm::Left);
//! let goal = arm.fk(&[0.1, -0.5, 0.2, 1.0, 0.0, 0.8, 0.1]).unwrap();
//! let sol = arm
//!     .ik_global(&IkTarget::Pose(goal), None, &mut AttemptBudget::new(50), &IkOptions::default())
//!     .unwrap();
//! let reached = arm.fk(&sol.q).unwrap();
//! assert!((reached.position - goal.position).norm() < 1e-5);
//! ```

use nalgebra::{Matrix3, SVector, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::arm::DOF;
use crate::budget::Budget;
use crate::error::{check_finite, RobotError};
use crate::linalg::solve_normal;
use crate::model::{ArmModel, FkFrames, Jacobian, JointVector};
use crate::pose::{checked_unit, rotation_log, Pose};

type Vec6 = SVector<f64, 6>;

/// What the gripper must reach.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum IkTarget {
    /// Position and orientation.
    Pose(Pose),
    /// Position only (orientation free).
    Position(Vector3<f64>),
}

impl IkTarget {
    /// Finite numbers, and a quaternion renormalised if close to unit, refused if not.
    pub(crate) fn checked(&self) -> Result<IkTarget, RobotError> {
        match self {
            IkTarget::Pose(p) => {
                check_finite("IK target position", p.position.as_slice())?;
                let orientation = checked_unit("IK target quaternion", &p.orientation)?;
                Ok(IkTarget::Pose(Pose { position: p.position, orientation }))
            }
            IkTarget::Position(p) => {
                check_finite("IK target position", p.as_slice())?;
                Ok(*self)
            }
        }
    }
}

/// Solver settings.
#[derive(Debug, Clone, PartialEq)]
pub struct IkOptions {
    /// Position tolerance (m).
    pub tol_position: f64,
    /// Orientation tolerance (rad), ignored for position-only targets.
    pub tol_rotation: f64,
    /// LM iterations per attempt before it counts as failed.
    pub max_iterations: usize,
    /// Seed of the restart generator (ChaCha8): same inputs and budget → same answer.
    pub rng_seed: u64,
    /// Tracking mode: local restarts (seed perturbed by up to `tracking_perturbation` rad) after
    /// the first attempt fails.
    pub tracking_restarts: usize,
    /// Tracking mode: perturbation half-width of a local restart (rad).
    pub tracking_perturbation: f64,
    /// Global mode: attempts to keep making after the first solution, returning the solution
    /// closest to the seed (0 = return the first solution, the fastest).
    pub extra_attempts: usize,
    /// Solutions stay this far (rad) inside every joint limit (0 = the limits themselves).
    pub limit_margin: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions {
            tol_position: 1e-5,
            tol_rotation: 1e-5,
            max_iterations: 80,
            rng_seed: 0x1c_5eed,
            tracking_restarts: 8,
            tracking_perturbation: 0.3,
            extra_attempts: 0,
            limit_margin: 0.0,
        }
    }
}

impl IkOptions {
    fn check(&self) -> Result<(), RobotError> {
        for (name, v) in [("tol_position", self.tol_position), ("tol_rotation", self.tol_rotation)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(RobotError::InvalidParameter {
                    name: name.into(),
                    value: v,
                    reason: "must be a positive number".into(),
                });
            }
        }
        if !(self.tracking_perturbation.is_finite() && self.tracking_perturbation >= 0.0) {
            return Err(RobotError::InvalidParameter {
                name: "tracking_perturbation".into(),
                value: self.tracking_perturbation,
                reason: "must be finite and >= 0".into(),
            });
        }
        if !(self.limit_margin.is_finite() && self.limit_margin >= 0.0) {
            return Err(RobotError::InvalidParameter {
                name: "limit_margin".into(),
                value: self.limit_margin,
                reason: "must be finite and >= 0".into(),
            });
        }
        if self.max_iterations == 0 {
            return Err(RobotError::InvalidParameter {
                name: "max_iterations".into(),
                value: 0.0,
                reason: "must be at least 1".into(),
            });
        }
        Ok(())
    }
}

/// A solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// Joint angles, within the limits.
    pub q: JointVector,
    /// Remaining position error (m).
    pub pos_err_m: f64,
    /// Remaining rotation error (rad; 0 for position-only targets).
    pub rot_err_rad: f64,
    /// Attempts made (1 = the seed itself worked).
    pub attempts: usize,
    /// LM iterations over all attempts.
    pub iterations: usize,
}

/// Residual of one configuration.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Residual {
    /// Weighted error: position (m), then `w_rot` × rotation vector (rad).
    pub(crate) e: Vec6,
    /// Squared norm of `e`.
    pub(crate) cost: f64,
    /// Position error (m).
    pub(crate) pos: f64,
    /// Rotation error (rad), unweighted.
    pub(crate) rot: f64,
}

/// Outcome of one LM attempt.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Attempt {
    pub(crate) q: JointVector,
    pub(crate) res: Residual,
    pub(crate) converged: bool,
    pub(crate) iterations: usize,
}

/// One IK problem: a target, tolerances, the box the joints must stay in and the weight of the
/// rotation error against the position error.
pub(crate) struct Problem<'a> {
    pub(crate) model: &'a ArmModel,
    pub(crate) p_t: Vector3<f64>,
    pub(crate) r_t: Option<Matrix3<f64>>,
    pub(crate) tol_p: f64,
    pub(crate) tol_r: f64,
    pub(crate) lower: JointVector,
    pub(crate) upper: JointVector,
    /// Metres per radian of rotation error in the cost (1 for the solve-to-tolerance modes,
    /// where only the tolerances matter; it decides which pose is closest when none is reached).
    pub(crate) w_rot: f64,
    /// The LM damping an attempt starts from.
    pub(crate) lambda0: f64,
}

impl Problem<'_> {
    /// The target as position and optional rotation matrix, from a checked target.
    pub(crate) fn target_parts(target: &IkTarget) -> (Vector3<f64>, Option<Matrix3<f64>>) {
        match target {
            IkTarget::Pose(p) => (p.position, Some(p.rotation_matrix())),
            IkTarget::Position(p) => (*p, None),
        }
    }

    /// Rows of the residual that count: 6 for a pose, 3 for a position.
    #[inline]
    pub(crate) fn rows(&self) -> usize {
        if self.r_t.is_some() {
            6
        } else {
            3
        }
    }

    #[inline]
    pub(crate) fn residual(&self, r: &Matrix3<f64>, p: &Vector3<f64>) -> Residual {
        let ep = self.p_t - p;
        let er = match &self.r_t {
            Some(rt) => rotation_log(&(rt * r.transpose())),
            None => Vector3::zeros(),
        };
        let w = self.w_rot;
        let e = if w == 1.0 {
            Vec6::new(ep.x, ep.y, ep.z, er.x, er.y, er.z)
        } else {
            Vec6::new(ep.x, ep.y, ep.z, w * er.x, w * er.y, w * er.z)
        };
        let pos = ep.norm();
        let rot = er.norm();
        Residual { e, cost: e.norm_squared(), pos, rot }
    }

    /// The Jacobian with its rotation rows weighted like the residual.
    #[inline]
    pub(crate) fn weighted(&self, mut jac: Jacobian) -> Jacobian {
        if self.w_rot != 1.0 {
            jac.fixed_rows_mut::<3>(3).scale_mut(self.w_rot);
        }
        jac
    }

    #[inline]
    pub(crate) fn converged(&self, r: &Residual) -> bool {
        r.pos <= self.tol_p && r.rot <= self.tol_r
    }

    /// One projected LM run from `q0`, given up early when it stalls (a restart does better).
    pub(crate) fn attempt(&self, q0: &JointVector, max_iterations: usize) -> Attempt {
        self.attempt_with(q0, None, max_iterations, true)
    }

    /// One projected LM run from `q0`; `frames0`, if given, are `q0`'s frames (`q0` within the
    /// limits). With `give_up_on_stall` false it runs until no step lowers the cost (λ past 1e6)
    /// or `max_iterations`, which locates a non-zero-residual minimum.
    pub(crate) fn attempt_with(
        &self,
        q0: &JointVector,
        frames0: Option<&FkFrames>,
        max_iterations: usize,
        give_up_on_stall: bool,
    ) -> Attempt {
        let (mut q, mut frames) = match frames0 {
            Some(f) => (*q0, *f),
            None => {
                let q = self.model.clamp(q0);
                (q, self.model.frames(&q))
            }
        };
        let mut res = self.residual(&frames.tip_r, &frames.tip_p);
        let mut lambda = self.lambda0;
        let mut iterations = 0;
        // Cost a few iterations back, to notice a stall (a local minimum or a limit corner).
        let mut cost_window = [res.cost; 8];
        while iterations < max_iterations {
            if self.converged(&res) {
                return Attempt { q, res, converged: true, iterations };
            }
            iterations += 1;
            let jac = self.weighted(frames.jacobian());
            let e: [f64; 6] = res.e.into();
            let mut accepted = false;
            // Inner loop: raise λ until a step lowers the cost.
            for _ in 0..12 {
                let Some(dq) = self.projected_step(&q, &jac, &e, lambda) else {
                    lambda *= 10.0;
                    continue;
                };
                let q_new: JointVector =
                    std::array::from_fn(|i| (q[i] + dq[i]).clamp(self.lower[i], self.upper[i]));
                let f_new = self.model.frames(&q_new);
                let r_new = self.residual(&f_new.tip_r, &f_new.tip_p);
                if r_new.cost < res.cost {
                    q = q_new;
                    frames = f_new;
                    res = r_new;
                    lambda = (lambda * 0.2).max(1e-12);
                    accepted = true;
                    break;
                }
                lambda *= 8.0;
                if lambda > 1e6 {
                    break;
                }
            }
            if !accepted {
                break;
            }
            let slot = iterations % cost_window.len();
            let old = cost_window[slot];
            cost_window[slot] = res.cost;
            // Over the last 8 accepted steps the cost fell by less than 1 %: a local minimum.
            if give_up_on_stall && iterations >= cost_window.len() && res.cost > 0.99 * old {
                break;
            }
        }
        let converged = self.converged(&res);
        Attempt { q, res, converged, iterations }
    }

    /// The damped step with joints at a limit (and pushed outward) frozen.
    #[inline]
    pub(crate) fn projected_step(
        &self,
        q: &JointVector,
        jac: &Jacobian,
        e: &[f64; 6],
        lambda: f64,
    ) -> Option<JointVector> {
        let rows = self.rows();
        let mut frozen = [false; DOF];
        for _pass in 0..3 {
            let dq = solve_normal(jac, e, rows, lambda, &frozen)?;
            let mut changed = false;
            for i in 0..DOF {
                let at_low = q[i] <= self.lower[i] + 1e-12 && dq[i] < 0.0;
                let at_high = q[i] >= self.upper[i] - 1e-12 && dq[i] > 0.0;
                if !frozen[i] && (at_low || at_high) {
                    frozen[i] = true;
                    changed = true;
                }
            }
            if !changed {
                return Some(dq);
            }
        }
        None
    }
}

fn distance2(a: &JointVector, b: &JointVector) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

impl ArmModel {
    fn problem(&self, target: &IkTarget, opts: &IkOptions) -> Result<Problem<'_>, RobotError> {
        let target = target.checked()?;
        opts.check()?;
        let (p_t, r_t) = Problem::target_parts(&target);
        Ok(Problem {
            model: self,
            p_t,
            r_t,
            tol_p: opts.tol_position,
            tol_r: opts.tol_rotation,
            // The margin keeps solutions off the hard limits (a driver wants room to move).
            lower: std::array::from_fn(|i| {
                let (lo, hi) = (self.lower()[i], self.upper()[i]);
                (lo + opts.limit_margin).min(0.5 * (lo + hi))
            }),
            upper: std::array::from_fn(|i| {
                let (lo, hi) = (self.lower()[i], self.upper()[i]);
                (hi - opts.limit_margin).max(0.5 * (lo + hi))
            }),
            w_rot: 1.0,
            lambda0: 1e-3,
        })
    }

    fn unreachable(&self, best: &Attempt, attempts: usize, iterations: usize) -> RobotError {
        RobotError::Unreachable {
            arm: self.arm(),
            best_pos_err_mm: best.res.pos * 1e3,
            best_rot_err_deg: best.res.rot.to_degrees(),
            attempts,
            iterations,
            best_q: best.q,
        }
    }

    /// Tracking IK: from `seed` (normally the current joint angles), then up to
    /// `tracking_restarts` local restarts around it. Deterministic for given inputs.
    pub fn ik_tracking(
        &self,
        target: &IkTarget,
        seed: &[f64],
        opts: &IkOptions,
    ) -> Result<IkSolution, RobotError> {
        let seed = self.check_joints("IK seed", seed)?;
        let prob = self.problem(target, opts)?;
        let mut best = prob.attempt(&seed, opts.max_iterations);
        let mut iterations = best.iterations;
        let mut attempts = 1;
        if !best.converged {
            let mut rng = ChaCha8Rng::seed_from_u64(opts.rng_seed);
            let w = opts.tracking_perturbation;
            for _ in 0..opts.tracking_restarts {
                let q0: JointVector =
                    std::array::from_fn(|i| seed[i] + if w > 0.0 { rng.gen_range(-w..=w) } else { 0.0 });
                let a = prob.attempt(&q0, opts.max_iterations);
                attempts += 1;
                iterations += a.iterations;
                if a.res.cost < best.res.cost || a.converged {
                    best = a;
                }
                if best.converged {
                    break;
                }
            }
        }
        if best.converged {
            Ok(IkSolution {
                q: best.q,
                pos_err_m: best.res.pos,
                rot_err_rad: best.res.rot,
                attempts,
                iterations,
            })
        } else {
            Err(self.unreachable(&best, attempts, iterations))
        }
    }

    /// Global IK: from `seed` (the middle of the joint ranges when `None`), then seeded uniform
    /// random restarts within the limits until `budget` is spent. At least one attempt is made.
    pub fn ik_global(
        &self,
        target: &IkTarget,
        seed: Option<&[f64]>,
        budget: &mut dyn Budget,
        opts: &IkOptions,
    ) -> Result<IkSolution, RobotError> {
        let seed = match seed {
            Some(s) => self.check_joints("IK seed", s)?,
            None => self.mid_range(),
        };
        self.ik_multi(target, &[seed], &seed, budget, opts).map(|(s, _)| s)
    }

    /// Tries `seeds` in order, then random restarts, until a solution (plus `extra_attempts`
    /// more, keeping the one nearest `reference`) or the end of the budget. Returns the solution
    /// and the index of the attempt that found it (attempts ≥ `seeds.len()` are random).
    pub(crate) fn ik_multi(
        &self,
        target: &IkTarget,
        seeds: &[JointVector],
        reference: &JointVector,
        budget: &mut dyn Budget,
        opts: &IkOptions,
    ) -> Result<(IkSolution, usize), RobotError> {
        let prob = self.problem(target, opts)?;
        let mut rng = ChaCha8Rng::seed_from_u64(opts.rng_seed);
        let (lo, hi) = (prob.lower, prob.upper);
        let mut best: Option<Attempt> = None;
        let mut found: Option<(Attempt, usize)> = None;
        let mut extra_left = opts.extra_attempts;
        let mut attempts = 0;
        let mut iterations = 0;
        loop {
            if attempts > 0 && budget.exhausted() {
                break;
            }
            budget.spend_attempt();
            let q0: JointVector = match seeds.get(attempts) {
                Some(s) => *s,
                None => std::array::from_fn(|i| rng.gen_range(lo[i]..=hi[i])),
            };
            let a = prob.attempt(&q0, opts.max_iterations);
            iterations += a.iterations;
            if best.as_ref().is_none_or(|b| a.res.cost < b.res.cost) {
                best = Some(a);
            }
            let had = found.is_some();
            if a.converged {
                let closer = found
                    .as_ref()
                    .is_none_or(|(f, _)| distance2(&a.q, reference) < distance2(&f.q, reference));
                if closer {
                    found = Some((a, attempts));
                }
            }
            attempts += 1;
            if had {
                extra_left = extra_left.saturating_sub(1);
            }
            if found.is_some() && (!had && opts.extra_attempts == 0 || had && extra_left == 0) {
                break;
            }
        }
        match found {
            Some((a, index)) => Ok((
                IkSolution { q: a.q, pos_err_m: a.res.pos, rot_err_rad: a.res.rot, attempts, iterations },
                index,
            )),
            None => Err(self.unreachable(best.as_ref().expect("at least one attempt"), attempts, iterations)),
        }
    }
}

/// How a Rethink-style request picks its first seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SeedMode {
    /// The user seed if given, then the current angles if given, then mid-range, then random.
    Auto,
    /// The user seed (required), then random restarts.
    User,
    /// The current angles (required), then random restarts.
    Current,
}

/// Which seed produced the answer (Rethink's `result_type`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SeedUsed {
    User,
    Current,
    MidRange,
    Random,
}

/// A Rethink-style IK request.
#[derive(Debug, Clone, PartialEq)]
pub struct IkRequest {
    pub target: IkTarget,
    pub seed_mode: SeedMode,
    /// The user's seed angles (chain order).
    pub user_seed: Option<Vec<f64>>,
    /// The arm's current angles.
    pub current: Option<Vec<f64>>,
}

/// The answer to an [`IkRequest`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkResponse {
    pub solution: IkSolution,
    pub seed_used: SeedUsed,
}

impl ArmModel {
    /// Answers a Rethink-style request; among solutions prefers the one closest to the first seed.
    pub fn ik_request(
        &self,
        req: &IkRequest,
        budget: &mut dyn Budget,
        opts: &IkOptions,
    ) -> Result<IkResponse, RobotError> {
        let user = req.user_seed.as_deref().map(|s| self.check_joints("IK user seed", s)).transpose()?;
        let current =
            req.current.as_deref().map(|s| self.check_joints("IK current angles", s)).transpose()?;
        let mut seeds: Vec<(JointVector, SeedUsed)> = Vec::new();
        match req.seed_mode {
            SeedMode::Auto => {
                seeds.extend(user.map(|s| (s, SeedUsed::User)));
                seeds.extend(current.map(|s| (s, SeedUsed::Current)));
                seeds.push((self.mid_range(), SeedUsed::MidRange));
            }
            SeedMode::User => seeds.push((
                user.ok_or_else(|| RobotError::BadRequest("seed mode user needs user seed angles".into()))?,
                SeedUsed::User,
            )),
            SeedMode::Current => seeds.push((
                current.ok_or_else(|| {
                    RobotError::BadRequest("seed mode current needs the current joint angles".into())
                })?,
                SeedUsed::Current,
            )),
        }
        let list: Vec<JointVector> = seeds.iter().map(|s| s.0).collect();
        let (solution, index) = self.ik_multi(&req.target, &list, &list[0], budget, opts)?;
        let seed_used = seeds.get(index).map(|s| s.1).unwrap_or(SeedUsed::Random);
        Ok(IkResponse { solution, seed_used })
    }
}
